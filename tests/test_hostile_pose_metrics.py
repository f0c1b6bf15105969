"""Hostile input for `jaxquat.pose`, `jaxquat.metrics` and the KITTI reader (issue #10): extreme
magnitudes, NaN and zero quaternions, exact-match gradients in every evaluation mode, half
precision, empty/degenerate inputs, unsorted resample times, hostile files.

Oracles: the same call on the normalised input (scale invariance), SciPy's `RigidTransform`
(scalar-last conversion) for the pose values, float32 for half precision, exact zeros where
the mathematics says so.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import RigidTransform, Rotation

import jaxquat as jq

from helpers import assert_close, random_quats

rng = np.random.default_rng(1010)
K = 6
Q = random_quats(rng, K)
Q = np.where(np.abs(Q) < 0.05, np.where(Q < 0, -0.05, 0.05), Q)
Q /= np.linalg.norm(Q, axis=-1, keepdims=True)
TR = rng.normal(size=(K, 3))
POSES = np.concatenate([Q, TR], axis=-1)
POSES_B = np.concatenate([np.roll(Q, 1, 0), rng.normal(size=(K, 3))], axis=-1)
PTS = rng.normal(size=(K, 3))


def _scales(dtype):
    return [1e20, 1e-20] if dtype == jnp.float32 else [1e20, 1e-20, 1e150, 1e-150]


def _pose_outputs(T, B):
    """Every pose output that must equal its value at normalize(q) (quaternion parts normalised)."""
    n = lambda X: jnp.concatenate([jq.normalize(X[..., :4]), X[..., 4:]], axis=-1)
    return jnp.concatenate([
        jq.pose.apply(T, PTS.astype(T.dtype)), jq.pose.apply(T[0], PTS.astype(T.dtype)),
        jq.pose.to_matrix(T).reshape(K, 16), jq.pose.log(T), n(jq.pose.inverse(T)),
        n(jq.pose.compose(T, B)), n(jq.pose.compose(B, T)), n(jq.pose.difference(T, B)),
        n(jq.pose.difference(B, T)), jq.losses.pose_geodesic(T, B)[:, None],
    ], axis=-1)


def test_extreme_magnitudes_match_normalised(dtype):
    """`rotation_offset`'s `2/‖q‖²` (and `inverse`'s, `difference`'s `‖q‖²`, `log`'s) overflowed
    float32 above 1.8e19: 1e20 q left points unrotated and the log at the identity."""
    T, B = jnp.asarray(POSES, dtype), jnp.asarray(POSES_B, dtype)
    ref = _pose_outputs(T, B)
    expected = RigidTransform.from_components(TR, Rotation.from_quat(Q[:, [1, 2, 3, 0]])).apply(PTS)
    np.testing.assert_allclose(ref[:, :3], expected, atol=1e-5 if dtype == jnp.float32 else 1e-12)
    for s in _scales(dtype):
        Ts = T.at[:, :4].multiply(jnp.asarray(s, dtype))
        np.testing.assert_allclose(_pose_outputs(Ts, B), ref, atol=2e-5 if dtype == jnp.float32 else 1e-12,
                                   err_msg=f"scale {s}")


def _metric_outputs(E, R):
    rel = ("translation", "rotation_angle", "full")
    return jnp.concatenate([jq.metrics.ape(E, R, relation=r) for r in rel]
                           + [jq.metrics.rpe(E, R, relation=r) for r in rel])


def test_metrics_extreme_magnitudes(dtype):
    E, R = jnp.asarray(POSES, dtype), jnp.asarray(POSES_B, dtype)
    ref = _metric_outputs(E, R)
    for s in _scales(dtype):
        out = _metric_outputs(E.at[:, :4].multiply(jnp.asarray(s, dtype)), R)
        np.testing.assert_allclose(out, ref, atol=2e-5 if dtype == jnp.float32 else 1e-12, err_msg=f"scale {s}")


def _translation_scales(dtype):
    return [1e20, 1e-20, 1e35, 1e-30] if dtype == jnp.float32 else [1e20, 1e-20, 1e300, 1e-300]


def _homogeneous_outputs(T, B, pts):
    """Outputs linear in the translations and points: `f(s·t, s·p) = s·f(t, p)` for any s > 0."""
    e = jq.metrics.ape(T, B)
    return jnp.concatenate([
        jq.pose.apply(T, pts), jq.pose.apply(T[0], pts), jq.pose.inverse(T)[:, 4:],
        jq.pose.compose(T, B)[:, 4:], jq.pose.difference(T, B)[:, 4:], jq.pose.log(T)[:, 3:],
        jq.pose.exp(jq.pose.log(T))[:, 4:], jq.pose.interpolate(T, B, 0.3)[:, 4:],
        jq.pose.from_dual_quaternion(jq.pose.to_dual_quaternion(T))[:, 4:],
        jq.losses.pose_geodesic(T, B, rotation_weight=0.0)[:, None], e[:, None],
        jnp.concatenate([jq.metrics.rpe(T, B), jnp.zeros(1, T.dtype)])[:, None],  # K − 1 pairs
        jnp.broadcast_to(jnp.stack([jq.metrics.stats(e)[k] for k in ("rmse", "std", "mean")]), (K, 3)),
    ], axis=-1)


def test_extreme_translations(dtype):
    """Translations (and points) from 1e-30 to 1e35 (float32), 1e±300 (float64): what is linear in
    them scales exactly (`pose_geodesic` with the rotation weighted 0, beside its rotation); the norms among them (`pose_geodesic`, `ape`, `rpe`, `stats`' rmse and std)
    returned inf above 1.8e19 and 0 below 1e-19 in float32, where their squares overflowed or
    underflowed. `"full"` errors `sqrt(r² + ‖u‖²)` keep both parts."""
    T, B, pts = (jnp.asarray(x, dtype) for x in (POSES, POSES_B, PTS))
    ref = np.asarray(_homogeneous_outputs(T, B, pts), np.float64)
    rot = {f.__name__: np.asarray(f(T, B, relation="rotation_angle"), np.float64) for f in (jq.metrics.ape, jq.metrics.rpe)}
    full = {f.__name__: np.asarray(f(T, B, relation="full"), np.float64) for f in (jq.metrics.ape, jq.metrics.rpe)}
    tra = {"ape": ref[:, -5], "rpe": ref[:-1, -4]}
    tol = 2e-5 if dtype == jnp.float32 else 1e-12
    for s in _translation_scales(dtype):
        S = jnp.asarray(s, dtype)
        Ts, Bs = T.at[:, 4:].multiply(S), B.at[:, 4:].multiply(S)
        out = np.asarray(_homogeneous_outputs(Ts, Bs, pts * S), np.float64)
        np.testing.assert_allclose(out / s, ref, rtol=tol, atol=tol, err_msg=f"scale {s}")
        for f in (jq.metrics.ape, jq.metrics.rpe):
            name = f.__name__
            np.testing.assert_allclose(np.asarray(f(Ts, Bs, relation="rotation_angle")), rot[name], rtol=tol, atol=tol)
            r2 = full[name] ** 2 - tra[name] ** 2  # the rotation part ‖R_E − I‖², kept beside s·‖u‖
            expected = np.hypot(np.sqrt(np.maximum(r2, 0.0)), s * tra[name])
            np.testing.assert_allclose(np.asarray(f(Ts, Bs, relation="full")), expected, rtol=tol, err_msg=f"{name} {s}")
    # the weights only choose the power of two: a negative or NaN weight gives what the unscaled root gives
    for w in (-1.0, np.nan):
        sq = np.asarray(jq.losses.pose_geodesic_squared(T, B, rotation_weight=w), np.float64)
        np.testing.assert_allclose(np.asarray(jq.losses.pose_geodesic(T, B, rotation_weight=w)),
                                   np.sqrt(np.where(sq >= 0, sq, np.nan)), rtol=tol)  # was 0 for w = −1


def test_exp_and_log_translations_up_to_a_quarter_of_the_largest_float(dtype):
    """`ω × (ω × v)` reaches θ²‖v‖: `pose.exp` and `pose.log` overflowed for ‖v‖ above ~max/20,
    where their translations are of the size of `v` (now: `v` rescaled by a power of two)."""
    xi = jnp.concatenate([jnp.asarray(rng.normal(size=(K, 3)), dtype).at[0].set(0.0), jnp.asarray(TR, dtype)], axis=-1)
    T, twist = jq.pose.exp(xi), jq.pose.log(jnp.asarray(POSES, dtype))
    tol = 1e-6 if dtype == jnp.float32 else 1e-14
    for s in (float(jnp.finfo(dtype).max) / 4, float(jnp.finfo(dtype).tiny) * 1e6):
        S = jnp.asarray(s, dtype)
        out = jq.pose.exp(xi.at[:, 3:].multiply(S))
        np.testing.assert_array_equal(np.asarray(out[:, :4]), np.asarray(T[:, :4]))
        np.testing.assert_allclose(np.asarray(out[:, 4:], np.float64) / s, T[:, 4:], rtol=tol, atol=tol, err_msg=f"exp {s}")
        back = jq.pose.log(jnp.asarray(POSES, dtype).at[:, 4:].multiply(S))
        np.testing.assert_allclose(np.asarray(back[:, 3:], np.float64) / s, twist[:, 3:], rtol=tol, atol=tol, err_msg=f"log {s}")


def test_nan_and_zero_quaternion_propagate():
    """A NaN component (or a zero q) reaches every output that depends on it; none reads as 0."""
    T, B = jnp.asarray(POSES, jnp.float32), jnp.asarray(POSES_B, jnp.float32)
    for c in range(7):
        bad = T.at[:, c].set(jnp.nan)
        out = _pose_outputs(bad, B)
        cols = slice(0, 3) if c < 4 else slice(c - 4, c - 3)  # apply: a NaN q spoils all, a NaN t its axis
        assert np.all(np.isnan(np.asarray(out)[:, cols])), c
        assert np.all(np.isnan(np.asarray(jq.losses.pose_geodesic(bad, B)))), c
        interp = np.asarray(jq.pose.interpolate(bad, B, 0.3))  # the rotation does not depend on t
        assert np.all(np.isnan(interp if c < 4 else interp[:, 4:])), c
        for r in ("translation", "rotation_angle", "full"):
            e = np.asarray(jq.metrics.rpe(bad, B, relation=r))  # every pair's E_ij needs R_i
            assert np.all(np.isnan(e)) or (c >= 4 and r == "rotation_angle"), (c, r)
            assert np.isnan(np.asarray(jq.metrics.stats(jq.metrics.ape(bad, B, relation="full"))["rmse"]))
        if c < 4:
            assert np.all(np.isnan(np.asarray(jq.metrics.ape(bad, B, relation="rotation_angle"))))
    zero = T.at[:, :4].set(0.0)
    out = np.asarray(_pose_outputs(zero, B))
    # to_matrix's t column and bottom row, compose(B, T)'s translation R_B t_T + t_B
    rotation_free = np.r_[6 + np.array([3, 7, 11, 12, 13, 14, 15]), 46, 47, 48]
    assert np.all(np.isnan(np.delete(out, rotation_free, axis=1))), "zero q: NaN wherever a rotation is needed"
    assert not np.any(np.isnan(out[:, rotation_free]))
    assert np.all(np.isnan(np.asarray(jq.metrics.ape(zero, B, relation="rotation_angle"))))
    st = jq.metrics.stats(jnp.array([1.0, jnp.nan, 2.0]))
    assert all(np.isnan(float(v)) for v in st.values()), st


def _metric_loss(E, R):
    # The two relation formulas (atan2 of ‖d‖, ‖s‖; the norm of [d ⊗ s, u]) over the two
    # difference constructions (APE's, RPE's): each piece once, for CI time
    return (jnp.sum(jq.metrics.ape(E, R, relation="rotation_angle")) + jnp.sum(jq.metrics.ape(E, R, relation="full"))
            + jnp.sum(jq.metrics.rpe(E, R, relation="full")))


def _pose_loss(A, B):
    return jnp.sum(jq.losses.pose_geodesic(A, B))


def _transfer_loss(A, B):
    # smooth, so 0 at a match only up to rounding unless formed from differences (it gave 4e-7:
    # `ra + ta − rb − tb` kept the rounding of `ra + ta`)
    return jnp.sum(jq.losses.pose_point_transfer(A, B, jnp.asarray([[1.0, -2.0, 0.5], [0.3, 0.2, 3.0]], A.dtype)))


@pytest.mark.compiled_rounding
def test_pose_point_transfer_hostile_quaternions(dtype):
    # Regressions of its difference-based form (526d86f): a zero q_b gave a finite loss (the
    # relative vector of (0, q_a) is rounding); via `difference_c`, q_a and q_b of very different
    # norms underflowed to NaN. Scale-invariant in each quaternion, crossed magnitudes included.
    # (compiled_rounding: under the suite's fast flags that rounding happened to be exactly 0)
    A, B = jnp.asarray(POSES, dtype), jnp.asarray(POSES_B, dtype)
    x = jnp.asarray([[1.0, -2.0, 0.5], [0.3, 0.2, 3.0]], dtype)
    loss = jax.jit(jax.vmap(jq.losses.pose_point_transfer, (0, 0, None)))
    ref = np.asarray(loss(A, B, x), np.float64)
    for c in (1e-30, 1e-19, 1e19, 1e30):
        big = np.asarray(loss(A.at[:, :4].multiply(c), B.at[:, :4].multiply(1 / c), x), np.float64)
        assert_close(big, ref, 0.0, rtol=64 * float(jnp.finfo(dtype).eps))
    for bad in (0.0, jnp.nan):
        for i in (0, 1):
            args = [A, B]
            args[i] = args[i].at[:-1, :4].set(bad)  # every row but the last
            out = np.asarray(loss(*args, x))
            assert np.all(np.isnan(out[:-1])) and np.isfinite(out[-1]), (bad, i)


@pytest.mark.compiled_rounding
@pytest.mark.parametrize("fn", [_pose_loss, _metric_loss, _transfer_loss], ids=["pose_geodesic", "metrics", "transfer"])
def test_exact_match_gradient_zero(dtype, fn):
    """Gradient exactly 0 (finite) at bit-identical partners (q, q), (q, −q), (q, 2q), eager, jit, vmap.

    The partners are one batch of trajectories `(4, 2K, 7)` (one compile per mode); the fourth
    flips every third pose only. Random poses too: the fixture poses alone hid an antipodal pair
    whose normalisations rounded differently (an APE of 2e-16 with a gradient of norm 2)."""
    A = jnp.concatenate([jnp.asarray(POSES, dtype), jq.pose.random(jax.random.key(3), (K,)).astype(dtype)])
    flip = jnp.where(jnp.arange(2 * K) % 3 == 0, -1, 1).astype(dtype)[:, None]
    As = jnp.stack([A, A, A, A])
    Bs = jnp.stack([A, A.at[:, :4].multiply(-1), A.at[:, :4].multiply(2), A.at[:, :4].multiply(flip)])
    g = jax.grad(fn)
    for mode, grads in (("eager", g(As, Bs)), ("jit", jax.jit(g)(As, Bs)), ("vmap", jax.jit(jax.vmap(g))(As, Bs))):
        np.testing.assert_array_equal(np.asarray(grads), 0.0, err_msg=mode)


def test_screw_interpolate_finite_gradient_at_match(dtype):
    A = jnp.asarray(POSES, dtype)
    f = jax.jit(jax.grad(lambda a, b: jnp.sum(jq.pose.interpolate(a, b, 0.3) ** 2), argnums=(0, 1)))
    ga, gb = f(A, A)
    assert np.all(np.isfinite(np.asarray(ga))) and np.all(np.isfinite(np.asarray(gb)))


@pytest.mark.parametrize("half", [jnp.float16, jnp.bfloat16], ids=["float16", "bfloat16"])
def test_half_precision(half):
    """Half-precision inputs give the float32 answer to their precision, in their dtype."""
    T, B = jnp.asarray(POSES, jnp.float32), jnp.asarray(POSES_B, jnp.float32)
    Th, Bh = T.astype(half), B.astype(half)
    T, B = Th.astype(jnp.float32), Bh.astype(jnp.float32)  # the same (rounded) inputs
    tol = 2e-2 if half == jnp.bfloat16 else 4e-3
    for out, ref in ((_pose_outputs(Th, Bh), _pose_outputs(T, B)), (_metric_outputs(Th, Bh), _metric_outputs(T, B))):
        assert out.dtype == half
        np.testing.assert_allclose(np.asarray(out, np.float32), ref, atol=tol * 10, rtol=tol)
    big = jnp.asarray(rng.normal(size=(K, 3)) * 300, half)  # squares of ~300 overflow float16
    E = jnp.concatenate([Th[:, :4], big], axis=-1)
    A = jnp.concatenate([Th[:, :4], jnp.zeros((K, 3), half)], axis=-1)
    loss = jq.losses.pose_geodesic(A, A.at[:, 4].set(256))  # ‖v‖² = 65536 overflowed float16: inf
    assert loss.dtype == half
    np.testing.assert_allclose(np.asarray(loss, np.float32), 256.0, rtol=tol)
    out = jq.metrics.stats(jq.metrics.ape(E, E.at[:, 4].add(8)))  # 8: exact at these magnitudes
    assert out["rmse"].dtype == half and float(out["rmse"]) == 8.0, out


def test_empty_and_degenerate():
    T = jnp.asarray(POSES, jnp.float32)
    with pytest.raises(ValueError, match="metrics.ape.*N = 0"):
        jq.metrics.ape(T[:0], T[:0])
    with pytest.raises(ValueError, match="metrics.rpe"):
        jq.metrics.rpe(T[:1], T[:1])
    with pytest.raises(ValueError, match="delta"):
        jq.metrics.rpe(T, T, delta=K)
    with pytest.raises(ValueError, match="metrics.stats"):
        jq.metrics.stats(jnp.zeros((0,)))
    assert jq.metrics.ape(T[:1], T[:1]).shape == (1,)  # one pose: one (valid) error
    assert float(jq.metrics.stats(jnp.array([2.0]))["std"]) == 0.0


def test_resample_unsorted_times():
    """Unsorted key times gave a finite wrong pose: ValueError when concrete, NaN when traced."""
    times = jnp.array([0.0, 2.0, 1.0, 3.0, 4.0, 5.0])
    with pytest.raises(ValueError, match="pose.resample.*strictly increasing"):
        jq.pose.resample(times, POSES, jnp.array([0.5]))
    out = jax.jit(jq.pose.resample)(times, POSES, jnp.array([0.5, 4.5]))
    assert np.all(np.isnan(np.asarray(out)))
    ok = jax.jit(jq.pose.resample)(jnp.arange(6.0), POSES, jnp.array([0.5]))
    assert np.all(np.isfinite(np.asarray(ok)))


@pytest.fixture
def kitti_files(tmp_path):
    row = "1 0 0 0 0 1 0 0 0 0 1 0\n"
    files = {
        "latin1": (row * 2 + "# caf\xe9\n" + row).encode("latin-1"),
        "utf16": (row * 3).encode("utf-16"),
        "nul": (row * 2 + "1 0 0 0 0 1\0 0 0 0 0 1 0\n").encode(),
        "inf": (row * 2 + "1 0 0 inf 0 1 0 0 0 0 1 0\n").encode(),
    }
    paths = {}
    for name, data in files.items():
        paths[name] = tmp_path / f"{name}.txt"
        paths[name].write_bytes(data)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    paths["fifo"] = fifo
    paths["dir"] = tmp_path
    return paths


def test_kitti_hostile_files(kitti_files):
    """read_kitti used `read_text()`: a bare codec error, a FIFO blocked; now the TUM reader's checks."""
    from jaxquat._kitti_io import read_kitti

    expect = {"latin1": r":3: not UTF-8", "utf16": r":1: UTF-16", "nul": r":3: NUL byte", "inf": r":3: non-finite",
              "fifo": "not a regular file", "dir": "not a regular file"}
    for name, pattern in expect.items():
        with pytest.raises(ValueError, match=pattern):
            read_kitti(kitti_files[name])


def test_cli_kitti_hostile_exit_2(kitti_files, capsys):
    from jaxquat.__main__ import main

    good = kitti_files["inf"].parent / "good.txt"
    good.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 4)
    for name in ("latin1", "nul", "fifo"):
        assert main(["ape", str(kitti_files[name]), str(good), "--format", "kitti", "--no-cache"]) == 2, name
        err = capsys.readouterr().err
        assert str(kitti_files[name]) in err and "\0" not in err and "Traceback" not in err, err
