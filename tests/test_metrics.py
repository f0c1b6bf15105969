"""jaxquat.metrics against evo (the reference implementation of evo_ape / evo_rpe --all_pairs).

Real data: the TUM fr1/xyz ground truth with a drifting, moved, rescaled estimate, and a
kilometre-long KITTI-style drive read back from 3×4 pose files. evo works on 4×4 matrices in
float64; jaxquat on quaternions, so agreement to 1e-9 checks the formulas, not shared code.
"""

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PosePath3D
from evo.tools import file_interface
from jax.test_util import check_grads

import jaxquat as jq

from helpers import assert_close
from trajectories import kitti_drive, perturbed, tum_reference, write_kitti

RELATIONS = {
    "translation": evo_metrics.PoseRelation.translation_part,
    "rotation_angle": evo_metrics.PoseRelation.rotation_angle_rad,
    "full": evo_metrics.PoseRelation.full_transformation,
}


def _path(poses):
    return PosePath3D(positions_xyz=poses[:, 4:], orientations_quat_wxyz=poses[:, :4])


def evo_ape(est, ref, align, relation, paths=None):
    """evo's per-pose APE errors and statistics (evo_ape with -a / -as)."""
    e, r = copy.deepcopy(paths) if paths else (_path(est), _path(ref))
    if align:
        e.align(r, correct_scale=align == "sim3")
    metric = evo_metrics.APE(RELATIONS[relation])
    metric.process_data((r, e))
    return metric.error, metric.get_all_statistics()


def evo_rpe(est, ref, delta, relation, paths=None):
    e, r = paths if paths else (_path(est), _path(ref))
    metric = evo_metrics.RPE(RELATIONS[relation], delta=delta, all_pairs=True)
    metric.process_data((r, e))
    return metric.error, metric.get_all_statistics()


def _assert_stats(ours, theirs, atol):
    assert list(ours) == ["rmse", "mean", "median", "std", "min", "max", "sse"]
    assert sorted(ours) == sorted(theirs)
    for k in theirs:
        assert_close(ours[k], theirs[k], atol=atol, rtol=1e-12)


@pytest.fixture(scope="module")
def tum():
    _, ref = tum_reference()
    ref = ref.copy()
    ref[::3, :4] *= -1.0
    return perturbed(ref), ref  # ref quaternions partly negated too


@pytest.mark.parametrize("align", [None, "se3", "sim3"])
def test_ape_matches_evo_on_tum(x64, tum, align):
    est, ref = tum
    for relation in RELATIONS:
        ours = jq.metrics.ape(est, ref, align=align, relation=relation)
        theirs, theirs_stats = evo_ape(est, ref, align, relation)
        assert ours.dtype == jnp.float64 and ours.shape == (len(ref),)
        assert_close(ours, theirs, atol=1e-9)
        _assert_stats(jq.metrics.stats(ours), theirs_stats, atol=1e-9)
    # alignment matters here: the estimate is rotated, moved and scaled by 1.3
    assert float(jnp.mean(jq.metrics.ape(est, ref))) > 10 * float(
        jnp.mean(jq.metrics.ape(est, ref, align="sim3"))
    )


def test_rpe_matches_evo_on_tum(x64, tum):
    est, ref = tum
    for delta in (1, 7):
        for relation in RELATIONS:
            ours = jq.metrics.rpe(est, ref, delta=delta, relation=relation)
            theirs, theirs_stats = evo_rpe(est, ref, delta, relation)
            assert ours.shape == (len(ref) - delta,)
            assert_close(ours, theirs, atol=1e-9)
            _assert_stats(jq.metrics.stats(ours), theirs_stats, atol=1e-9)


def test_large_errors_up_to_pi_match_evo(x64):
    """Unrelated random poses: rotation errors spread over [0, π], both signs of ⟨q_est, q_ref⟩,
    and exactly π (a half turn: the branch between the two arcs of the double cover)."""
    est, ref = (
        np.array(jq.pose.random(jax.random.key(k), (200,), translation_scale=3.0)) for k in (1, 2)
    )
    half_turn = np.asarray(
        jq.pose.compose(jq.pose.from_parts(jnp.array([0.0, 0.6, 0.0, 0.8]), jnp.zeros(3)), ref[0])
    )
    est[0] = half_turn
    for relation in ("rotation_angle", "full"):
        ours, theirs = (
            jq.metrics.ape(est, ref, relation=relation),
            evo_ape(est, ref, None, relation)[0],
        )
        assert_close(ours, theirs, atol=1e-9)
        assert_close(
            jq.metrics.rpe(est, ref, delta=3, relation=relation),
            evo_rpe(est, ref, 3, relation)[0],
            atol=1e-9,
        )
    angles = np.asarray(jq.metrics.ape(est, ref, relation="rotation_angle"))
    assert abs(angles[0] - np.pi) < 1e-12 and angles.max() > 3.0 and np.median(angles) > 1.5


@pytest.fixture(scope="module")
def kitti(tmp_path_factory):
    """A 1 km drive and its drifting odometry, written as KITTI files and read back both ways."""
    ref, est = kitti_drive()
    folder = tmp_path_factory.mktemp("kitti")
    write_kitti(folder / "gt.txt", ref)
    write_kitti(folder / "est.txt", est)
    ours = []
    for name in ("est.txt", "gt.txt"):
        index, positions, quats = jq.io.read_kitti(folder / name)
        assert np.array_equal(index, np.arange(len(ref)))
        ours.append(np.concatenate([quats, positions], axis=1))
    paths = tuple(
        file_interface.read_kitti_poses_file(str(folder / n)) for n in ("est.txt", "gt.txt")
    )
    return ours[0], ours[1], paths


def test_read_kitti_round_trips_the_poses(kitti):
    est, ref, _ = kitti
    truth_ref, truth_est = kitti_drive()
    for ours, truth in ((ref, truth_ref), (est, truth_est)):
        assert_close(ours[:, 4:], truth[:, 4:], atol=1e-9)
        sign = np.sign(np.sum(ours[:, :4] * truth[:, :4], axis=1, keepdims=True))
        assert_close(ours[:, :4], sign * truth[:, :4], atol=1e-11)
    assert 200 < np.abs(ref[:, 4:6]).max() < 1300  # coordinates in the hundreds of metres


def test_kitti_drive_matches_evo_and_float32_stays_sensible(kitti):
    est, ref, paths = kitti
    cases = [("ape", a, r) for a in (None, "se3", "sim3") for r in RELATIONS]
    cases += [("rpe", d, r) for d in (1, 100) for r in RELATIONS]

    def ours(kind, arg, relation, e, f):
        if kind == "ape":
            return jq.metrics.ape(e, f, align=arg, relation=relation)
        return jq.metrics.rpe(e, f, delta=arg, relation=relation)

    with jax.enable_x64(True):
        results64 = {}
        for kind, arg, relation in cases:
            theirs = (evo_ape if kind == "ape" else evo_rpe)(
                None, None, arg, relation, paths=paths
            )[0]
            results64[kind, arg, relation] = got = np.asarray(ours(kind, arg, relation, est, ref))
            assert_close(got, theirs, atol=1e-9, rtol=1e-12)
    # float32: the inputs alone are rounded to 2^-24 relative, up to 3e-5 m for coordinates near
    # 500 m, so positions and steps between them carry ~5e-5 m before any arithmetic (against
    # drifts of metres); a rotation fitted to the whole drive rounds to ~2e-7 rad, which moves a
    # point up to 1 km from the centroid by 2e-4 m. Angles: a few float32 rounding errors.
    e32, r32 = jnp.asarray(est, jnp.float32), jnp.asarray(ref, jnp.float32)
    for kind, arg, relation in cases:
        got = ours(kind, arg, relation, e32, r32)
        assert got.dtype == jnp.float32
        tol = 1e-6 if relation == "rotation_angle" else 5e-4 if kind == "ape" and arg else 1e-4
        assert_close(got, results64[kind, arg, relation], atol=tol)
    ape64 = results64["ape", None, "translation"]
    assert 1.0 < ape64.max() < 200.0  # the odometry drifts by metres over the kilometre


def test_leading_axes_broadcast_and_match_one_by_one(x64, tum):
    est, ref = tum
    est, ref = est[:60], ref[:60]
    batch = np.stack([est, perturbed(ref, seed=1), perturbed(ref, seed=2, scale=0.7)])
    for fn, kw in (
        (jq.metrics.ape, {"align": "sim3"}),
        (jq.metrics.ape, {"relation": "full"}),
        (jq.metrics.rpe, {"delta": 3, "relation": "rotation_angle"}),
    ):
        together = fn(batch, ref, **kw)
        assert together.shape == (3, 60 - kw.get("delta", 0))
        for k in range(3):
            assert_close(together[k], fn(batch[k], ref, **kw), atol=1e-13)
        if "align" not in kw:  # (vmap of the fit compiles it once more: covered by fit's own tests)
            assert_close(jax.vmap(lambda e: fn(e, ref, **kw))(batch), together, atol=1e-13)
    s = jq.metrics.stats(
        jq.metrics.ape(batch[:, None], np.stack([ref, ref]))
    )  # (3, 1) × (2,) → (3, 2)
    assert s["rmse"].shape == (3, 2)


def test_dtypes_are_kept(dtype):
    ref = jq.pose.random(jax.random.key(0), (20,), dtype=dtype, translation_scale=3.0)
    est = ref.at[:, 4].add(jnp.asarray(0.1, dtype))
    for out in (
        jq.metrics.ape(est, ref, align="se3"),
        jq.metrics.rpe(est, ref, relation="full"),
        jq.metrics.stats(jq.metrics.ape(est, ref))["std"],
    ):
        assert out.dtype == dtype


def _small(seed=0, n=6):
    rng = np.random.default_rng(seed)
    ref = np.concatenate([rng.normal(size=(n, 4)), rng.normal(size=(n, 3))], axis=1)
    est = ref + 0.3 * rng.normal(size=(n, 7))
    return jnp.asarray(est), jnp.asarray(ref)


def test_gradients_match_finite_differences(x64):
    """check_grads on one jitted function of every relation (one compile per derivative order,
    not one per relation: keeps the suite fast)."""
    est, ref = _small()

    @jax.jit
    def smooth(e):
        parts = [jq.metrics.ape(e, ref, relation=r) for r in RELATIONS]
        parts += [jq.metrics.rpe(e, ref, delta=2, relation=r) for r in RELATIONS]
        s = jq.metrics.stats(jq.metrics.rpe(e, ref, relation="full"))
        return jnp.concatenate(parts + [jnp.stack([s[k] for k in ("rmse", "mean", "std", "sse")])])

    @jax.jit
    def aligned(e):
        return jnp.concatenate(
            [
                jq.metrics.ape(e, ref, relation="full", align="sim3"),
                jq.metrics.ape(e, ref, relation="rotation_angle", align="se3")[::2],
            ]
        )

    @jax.jit
    def order_statistics(e):
        s = jq.metrics.stats(jq.metrics.ape(e, ref))
        return jnp.stack([s["median"], s["min"], s["max"]])

    # Second order forward-over-forward (reverse-over-reverse costs 3× the compile time and checks
    # the same second derivatives); first order in reverse mode, what training uses.
    check_grads(smooth, (est,), order=2, modes=("fwd",))
    check_grads(smooth, (est,), order=1, modes=("rev",))
    check_grads(aligned, (est,), order=1, modes=("rev",))
    check_grads(order_statistics, (est,), order=1, modes=("rev",))


def test_float32_gradients_match_float64(tum):
    est, ref = (x[::4] for x in tum)

    # (no alignment here: the float32 gradients of fit.pose are fit's own tests, and compiling its
    # derivative twice more would cost this suite ~10 s)
    def loss(e, r):
        out = 0.0
        for relation in RELATIONS:
            out = out + jq.metrics.stats(jq.metrics.ape(e, r, relation=relation))["rmse"]
            out = out + jq.metrics.stats(jq.metrics.rpe(e, r, delta=5, relation=relation))["rmse"]
        return out

    grad = jax.jit(jax.grad(loss))
    with jax.enable_x64(True):
        g64 = np.asarray(grad(jnp.asarray(est), jnp.asarray(ref)))
    g32 = grad(jnp.asarray(est, jnp.float32), jnp.asarray(ref, jnp.float32))
    assert g32.dtype == jnp.float32
    assert_close(g32, g64, atol=2e-5 * np.abs(g64).max())  # measured 1e-5 of the largest entry


@pytest.mark.compiled_rounding
def test_gradient_at_est_equal_ref_is_exactly_zero_under_jit(dtype):
    """Regression guard for the cone at a perfect match: XLA contracts products into FMAs, so an
    error computed as `‖f(est) − f(ref)‖` is ~1e-17 rather than 0 under jit and its gradient a
    random unit vector; the metrics build every error from exact differences instead."""
    _, ref = tum_reference(step=20)
    ref = jnp.asarray(ref[:80], dtype)

    def exact(e):
        out = 0.0
        for relation in RELATIONS:
            out = out + jnp.sum(jq.metrics.ape(e, ref, relation=relation))
            out = out + jnp.sum(jq.metrics.rpe(e, ref, delta=3, relation=relation))
            out = out + jq.metrics.stats(jq.metrics.ape(e, ref, relation=relation))["rmse"]
        return out

    value, grad = jax.jit(jax.value_and_grad(exact))(ref)
    assert grad.dtype == dtype and float(value) == 0.0 and np.all(np.asarray(grad) == 0.0)
    if dtype != jnp.float32:
        return
    # aligned: the fitted transform is the identity only to rounding; the gradient stays finite
    aligned = jax.jit(
        jax.grad(
            lambda e: jq.metrics.stats(jq.metrics.ape(e, ref, align="sim3", relation="full"))[
                "rmse"
            ]
        )
    )
    assert np.all(np.isfinite(np.asarray(aligned(ref))))


def test_degenerate_alignment_is_nan():
    ref = jq.pose.from_parts(
        jq.identity((5,)), jnp.stack([jnp.arange(5.0)] * 3, axis=1)
    )  # on a line
    assert np.all(np.isnan(jq.metrics.ape(ref, ref, align="se3")))
    assert np.all(np.isfinite(jq.metrics.ape(ref, ref)))


def test_nan_input_is_never_a_perfect_score():
    """Regression: `_safe.sqrt0` maps NaN to 0, which scored a NaN estimate as a perfect match."""
    ref = jq.pose.random(jax.random.key(0), (6,))
    # (a NaN quaternion leaves APE's translation error finite: it reads the positions only, as evo)
    for column, relations in ((0, ("rotation_angle", "full")), (5, ("translation", "full"))):
        est = ref.at[2, column].set(jnp.nan)
        for relation in RELATIONS:
            ape = np.asarray(jq.metrics.ape(est, ref, relation=relation))
            assert np.isnan(ape[2]) == (relation in relations) and np.all(
                np.isfinite(np.delete(ape, 2))
            )
        for relation in relations:  # pairs (1, 2) and (2, 3)
            rpe = np.asarray(jq.metrics.rpe(est, ref, relation=relation))
            assert np.all(np.isnan(rpe[1:3])) and np.all(np.isfinite(rpe[[0, 3, 4]]))


@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda e, r: jq.metrics.ape(e[:, :6], r),
            r"metrics\.ape: `est` must have shape \(\.\.\., N, 7\)",
        ),
        (lambda e, r: jq.metrics.ape(e[0], r), r"metrics\.ape: `est` must have shape"),
        (
            lambda e, r: jq.metrics.rpe(e[:9], r),
            r"metrics\.rpe: .*same number of poses N .* got 9 and 10",
        ),
        (
            lambda e, r: jq.metrics.ape(e[:0], r[:0]),
            r"metrics\.ape: needs at least 1 poses, got N = 0",
        ),
        (
            lambda e, r: jq.metrics.ape(e[:2], r[:2], align="se3"),
            r"metrics\.ape: needs at least 3 poses",
        ),
        (
            lambda e, r: jq.metrics.ape(e, r, align="umeyama"),
            r"metrics\.ape: `align` must be one of",
        ),
        (
            lambda e, r: jq.metrics.ape(e, r, relation="rotation"),
            r"metrics\.ape: `relation` must be one of",
        ),
        (
            lambda e, r: jq.metrics.rpe(e, r, delta=10),
            r"metrics\.rpe: `delta` = 10 must be less than .* N = 10",
        ),
        (lambda e, r: jq.metrics.rpe(e, r, delta=0), r"metrics\.rpe: `delta` must be ≥ 1"),
        (
            lambda e, r: jq.metrics.rpe(e, r, delta=1.5),
            r"metrics\.rpe: `delta` must be a Python int",
        ),
        (lambda e, r: jq.metrics.rpe(e[:1], r[:1]), r"metrics\.rpe: needs at least 2 poses"),
        (
            lambda e, r: jq.metrics.ape(np.stack([e] * 2), np.stack([r] * 3)),
            r"metrics\.ape: batch shapes",
        ),
        (
            lambda e, r: jq.metrics.stats(np.zeros((3, 0))),
            r"metrics\.stats: `errors` must have shape",
        ),
        (
            lambda e, r: jq.metrics.align_trajectory(e[:, :4], r),
            r"metrics\.align_trajectory: `est`",
        ),
    ],
)
def test_bad_arguments_raise_naming_the_function(call, message):
    ref = jq.pose.random(jax.random.key(0), (10,))
    with pytest.raises(ValueError, match=message):
        call(ref, ref)


def test_align_trajectory_recovers_a_known_similarity(x64):
    _, ref = tum_reference(step=30)
    move = jq.pose.from_parts(
        jq.from_axis_angle(jnp.array([1.0, 2.0, 3.0]), 0.7), jnp.array([4.0, -5.0, 6.0])
    )
    est = jq.pose.compose(jq.pose.inverse(move), jq.pose.from_parts(ref[:, :4], ref[:, 4:] / 2.5))
    aligned, fit = jq.metrics.align_trajectory(est, ref, scale=True)
    assert_close(fit.scale, 2.5, atol=1e-10)
    assert_close(aligned[:, 4:], ref[:, 4:], atol=1e-10)
    assert float(jnp.max(jq.metrics.ape(est, ref, align="sim3", relation="full"))) < 1e-9
