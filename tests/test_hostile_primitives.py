"""Hostile input for the primitives (issue #10): extreme magnitudes, NaN, zero, exact-match
gradients in every evaluation mode, int shapes, from_matrix off SO(3), error messages.

Oracles are the same call on the normalised input (scale invariance), SciPy (nearest rotation,
its `test_from_matrix_normalize` cases), and exact zeros where the mathematics says so.
"""

import ast
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, from_scipy, random_quats, scipy_rotation, unit_quats

rng = np.random.default_rng(10)


def _bounded_quats(n):
    """Unit quaternions with every |component| >= 0.04, so that (64 tiny) q stays a normal number."""
    q = random_quats(rng, n)
    q = np.where(np.abs(q) < 0.05, np.where(q < 0, -0.05, 0.05), q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


Q, P = _bounded_quats(8), _bounded_quats(8)
V = rng.normal(size=(8, 3))
A1, A2 = np.where(np.abs(A := rng.normal(size=(2, 8, 3))) < 0.05, 0.05, A)


def magnitudes(dtype):
    """Norms from (64 ×) the smallest normal number to the largest finite one / 8."""
    fi = jnp.finfo(dtype)
    extra = [1e-300, 1e-150, 1e150, 1e300] if fi.bits == 64 else []
    return np.array(sorted([64 * float(fi.tiny), 1e-30, 1e-19, 1e-10, 1.0, 1e10, 1e19, 1e30, float(fi.max) / 8] + extra))


def _eps(dtype):
    return float(jnp.finfo(dtype).eps)


# --- functions invariant to the scale of their quaternion (or vector) inputs --------------------
def _invariant_outputs(q, p, a1, a2, v):
    """Every output that must not change when q, p (and a1, a2) are scaled by any positive factor."""
    axis, angle = jq.to_axis_angle(q)
    return {
        "normalize": jq.normalize(q),
        "rotate": jq.rotate(q, v),
        "to_matrix": jq.to_matrix(q),
        "to_rotvec": jq.to_rotvec(q),
        "to_euler xyz": jq.to_euler(q, "xyz"),
        "to_euler ZXZ": jq.to_euler(q, "ZXZ"),
        "angle": jq.angle(q),
        "angle_squared": jq.angle_squared(q),
        "to_axis_angle axis": axis,
        "to_axis_angle angle": angle,
        "log vector": jq.log(q)[..., 1:],
        "angle_between": jq.angle_between(q, p),
        "angle_between_squared": jq.angle_between_squared(q, p),
        "geodesic": jq.losses.geodesic(q, p),
        "geodesic_squared": jq.losses.geodesic_squared(q, p),
        "chordal": jq.losses.chordal(q, p),
        "chordal_squared": jq.losses.chordal_squared(q, p),
        "quaternion_distance": jq.losses.quaternion_distance(q, p),
        "point_transfer": jq.losses.point_transfer(q, v, p, 2 * v, v[..., None, :]),
        "to_6d": jq.to_6d(q),
        "to_9d": jq.to_9d(q),
        "from_axis_angle": jq.from_axis_angle(a1, 0.7),
        "shortest_arc": jq.shortest_arc(a1, a2),
        "from_two_vectors": jq.from_two_vectors(a2, a1),
        "matrix_from_6d": jq.matrix_from_6d(jnp.concatenate([a1, a2], -1)),
        "from_6d": jq.from_6d(jnp.concatenate([a1, a2], -1)),
    }


_battery = jax.jit(_invariant_outputs)


@pytest.mark.parametrize("same_scale", [True, False], ids=["same", "crossed"])
def test_extreme_magnitudes_scale_invariance(dtype, same_scale):
    # issue #10 item 1: rotate(1e20 q, v) returned v unrotated (squares overflow float32 above 1.8e19)
    s = magnitudes(dtype)
    s2 = s if same_scale else s[::-1]
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    shape = (len(s), 1, 1)
    big = _battery(cast(s.reshape(shape) * Q), cast(s2.reshape(shape) * P), cast(s.reshape(shape) * A1),
                   cast(s2.reshape(shape) * A2), cast(np.broadcast_to(V, (len(s),) + V.shape)))
    ref = _battery(cast(Q), cast(P), cast(A1), cast(A2), cast(V))
    for name, out in big.items():
        expected = np.broadcast_to(np.asarray(ref[name], np.float64), out.shape)
        assert out.dtype == dtype, name
        assert_close(out, expected, atol=64 * _eps(dtype), rtol=64 * _eps(dtype)), name


@pytest.mark.parametrize("seq", ["xyz", "XZY", "zyx", "YXZ", "zxz", "XYX"])
def test_to_euler_values_and_gradients_at_extreme_magnitudes(dtype, seq):
    # Regression: the Tait–Bryan sums of raw components fell below the smallest normal number near
    # 64 × it and were flushed to zero (angles wrong by up to 2.3 rad in ~6 % of rows), and the
    # atan2 derivative squared raw values (a zero gradient below ~2^-59 and above ~2^62 in float32)
    q = _bounded_quats(256)
    s = magnitudes(dtype)
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    fn = jax.jit(jax.vmap(jax.vmap(lambda x: jq.to_euler(x, seq))))
    angles = np.asarray(fn(cast(s[:, None, None] * q)), np.float64)
    ref = np.asarray(jq.to_euler(cast(q), seq), np.float64)
    wrapped = np.angle(np.exp(1j * (angles - ref)))
    assert np.abs(wrapped).max() <= 64 * _eps(dtype)
    # gradients scale as 1/s (the angles are scale-invariant), away from gimbal lock, wherever
    # they are normal numbers (at max/8 they are about the smallest normal number)
    second = ref[:, 1] if seq[0] == seq[2] or seq[0].upper() == seq[2].upper() else ref[:, 1] + np.pi / 2
    away = np.abs(np.sin(second)) > 0.1
    grad = jax.jit(jax.vmap(jax.grad(lambda x: jnp.sum(jq.to_euler(x, seq) * jnp.array([0.3, -0.5, 0.7], dtype)))))
    g1 = np.asarray(grad(cast(q)), np.float64)[away]
    for c in s[s < float(jnp.finfo(dtype).max) / 1e3]:
        gc = np.asarray(grad(cast(c * q)), np.float64)[away] * c
        assert_close(gc, g1, atol=1e-3 * np.abs(g1).max(), rtol=1e-3)


@pytest.mark.parametrize("half", [jnp.float16, jnp.bfloat16], ids=["float16", "bfloat16"])
def test_to_euler_in_half_precision_round_trips(half):
    # Regression: the gimbal-lock test used bfloat16's eps (8e-3), so rows ~0.1 rad from lock took
    # the locked branch: from_euler(to_euler(q)) was off by up to 0.28 rad. Now computed in float32.
    q = jnp.asarray(random_quats(np.random.default_rng(5), 500), half)
    for seq in ("xyz", "ZXZ"):
        angles = jq.to_euler(q, seq)
        assert angles.dtype == half
        back = jq.from_euler(angles.astype(jnp.float32), seq)
        assert float(jnp.max(jq.angle_between(back, q.astype(jnp.float32)))) < 4 * float(jnp.finfo(half).eps)


@pytest.mark.parametrize("half", [jnp.float16, jnp.bfloat16], ids=["float16", "bfloat16"])
def test_eps_relative_branches_in_half_precision(half):
    # Regression: tests relative to the dtype's eps sent ordinary half-precision inputs down the
    # wrong branch. shortest_arc took 3 % of random bfloat16 pairs for antiparallel (1 + u·v ≤ 8
    # eps) and returned a half-turn about an arbitrary axis (up to 1 rad off); from_matrix passed
    # matrices 50 % off orthogonal as rotations (0.65 rad off the nearest one); from_9d and
    # from_6d lost 5-7 eps. Now computed in float32 and rounded back. Oracles: SciPy in float64
    # on the same rounded inputs.
    rng = np.random.default_rng(9)
    eps = float(jnp.finfo(half).eps)
    rounded = lambda x: np.asarray(jnp.asarray(x, half), np.float64)  # noqa: E731
    err = lambda q, ref: np.max(np.asarray(jq.angle_between(jnp.asarray(q, jnp.float32), jnp.asarray(ref, jnp.float32))))  # noqa: E731
    u, v = rounded(rng.normal(size=(2000, 3))), rounded(rng.normal(size=(2000, 3)))
    cross = np.cross(u, v)
    angle = np.arccos(np.clip(np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1), -1, 1))
    arc = from_scipy(Rotation.from_rotvec(cross / np.linalg.norm(cross, axis=-1, keepdims=True) * angle[:, None]))
    out = jq.shortest_arc(jnp.asarray(u, half), jnp.asarray(v, half))
    assert out.dtype == half
    assert err(out, arc) < 2 * eps
    m = rounded(np.asarray(scipy_rotation(random_quats(rng, 500)).as_matrix()) @ (np.eye(3) + 0.2 * rng.normal(size=(500, 3, 3))))
    m = m[np.linalg.det(m) > 0.05]
    nearest = from_scipy(Rotation.from_matrix(m))  # SciPy: the nearest rotation (polar factor)
    assert err(jq.from_matrix(jnp.asarray(m, half)), nearest) < 2 * eps
    assert err(jq.from_9d(jnp.asarray(m.reshape(-1, 9), half)), nearest) < 2 * eps
    x6 = rounded(rng.normal(size=(500, 6)))
    a, b = x6[:, :3], x6[:, 3:]
    e1 = a / np.linalg.norm(a, axis=-1, keepdims=True)
    e2 = b - np.sum(e1 * b, -1, keepdims=True) * e1
    e2 /= np.linalg.norm(e2, axis=-1, keepdims=True)
    gram_schmidt = from_scipy(Rotation.from_matrix(np.stack([e1, e2, np.cross(e1, e2)], axis=-1)))
    assert err(jq.from_6d(jnp.asarray(x6, half)), gram_schmidt) < 2 * eps


def test_extreme_magnitudes_homogeneous_functions(dtype):
    s = magnitudes(dtype)[:, None]
    q = jnp.asarray(s[..., None] * Q, dtype)
    assert_close(jq.norm(q) / jnp.asarray(s, dtype), np.ones((len(s), 8)), 8 * _eps(dtype))
    assert_close(jq.log(q)[..., 0], np.log(s) * np.ones((1, 8)), 8 * _eps(dtype), rtol=8 * _eps(dtype))
    # inverse and difference: where the answer itself is a normal number
    mid = s[(s >= 1e-30) & (s <= 1e30)][:, None]
    qm = jnp.asarray(mid[..., None] * Q, dtype)
    assert_close(jq.inverse(qm) * jnp.asarray(mid, dtype)[..., None],
                 np.broadcast_to(jq.conjugate(jnp.asarray(Q, dtype)), qm.shape), 8 * _eps(dtype))
    # difference(s a, s b) = difference(a, b), of order one, at every magnitude (it went through
    # a⁻¹, subnormal and flushed to 0 beyond ~2^126 in float32: the rotation was lost)
    p = jnp.asarray(s[..., None] * P, dtype)
    unit = np.broadcast_to(jq.difference(jnp.asarray(Q, dtype), jnp.asarray(P, dtype)), q.shape)
    assert_quat_close(jq.difference(q, p), unit, 16 * _eps(dtype))
    assert_quat_close(jax.jit(jq.difference)(q, p), unit, 16 * _eps(dtype))
    assert_quat_close(jq.difference(qm, jnp.asarray(P, dtype)) * jnp.asarray(mid, dtype)[..., None],
                      np.broadcast_to(unit[:1], qm.shape), 16 * _eps(dtype))


def test_normalize_in_the_top_binades(dtype):
    # 1/‖q‖ is subnormal above 2^126 in float32 (flushed to 0 by XLA:CPU): normalize returned 0
    fi = jnp.finfo(dtype)
    s = np.array([float(fi.max) / 2.5, 2.0 ** (fi.maxexp - 1)])[:, None, None]
    q = jnp.asarray(s * Q, dtype)
    unit = np.broadcast_to(Q / np.linalg.norm(Q, axis=-1, keepdims=True), q.shape)
    for out in (jq.normalize(q), jax.jit(jq.normalize)(q)):
        assert_close(out, unit, 4 * _eps(dtype))


def test_extreme_magnitudes_matrices(dtype):
    # a positive multiple of a rotation is not a rotation: its nearest rotation is the rotation
    s = magnitudes(dtype)[1:]  # 64 tiny times an entry of a rotation matrix may be subnormal (flushed)
    m = scipy_rotation(Q).as_matrix()
    out = jq.from_matrix(jnp.asarray(s[:, None, None, None] * m, dtype))
    assert_quat_close(out, np.broadcast_to(Q * np.sign(Q[:, :1]), out.shape), 256 * _eps(dtype))
    out9 = jq.from_9d(jnp.asarray((s[:, None, None, None] * m).reshape(len(s), 8, 9), dtype))
    assert_quat_close(out9, np.broadcast_to(Q, out9.shape), 256 * _eps(dtype))


# --- NaN, zero and inf ------------------------------------------------------------------------
def _all_outputs(q, p, t, v):
    """Every function of the primitives, on quaternions q, p (and t, v): tuple of outputs."""
    a3, b3 = q[..., 1:], p[..., 1:]
    m = jnp.broadcast_to(jq.to_matrix(jnp.asarray(P[0], q.dtype)), q.shape[:-1] + (3, 3))  # a rotation per row...
    m = m.at[..., 0, 0].add(q[..., 0] - jnp.nan_to_num(q[..., 0]))  # ... carrying q's NaN into one entry
    return {
        "norm": jq.norm(q), "normalize": jq.normalize(q), "inverse": jq.inverse(q), "rotate": jq.rotate(q, v),
        "rotate q": jq.rotate(q, v), "rotate v": jq.rotate(p, a3), "to_matrix": jq.to_matrix(q), "to_rotvec": jq.to_rotvec(q),
        "to_euler": jq.to_euler(q, "xyz"), "to_euler ZYZ": jq.to_euler(q, "ZYZ"), "angle": jq.angle(q),
        "angle_squared": jq.angle_squared(q), "angle_between a": jq.angle_between(q, p), "angle_between b": jq.angle_between(p, q),
        "angle_between_squared": jq.angle_between_squared(q, p), "difference a": jq.difference(q, p),
        "difference b": jq.difference(p, q), "log": jq.log(q), "power": jq.power(q, t), "power t": jq.power(p, q[..., 0]),
        "exp": jq.exp(q), "multiply": jq.multiply(q, p), "dot": jq.dot(q, p), "to_axis_angle axis": jq.to_axis_angle(q)[0],
        "to_axis_angle angle": jq.to_axis_angle(q)[1], "slerp q0": jq.slerp(q, p, t), "slerp q1": jq.slerp(p, q, t),
        "slerp t": jq.slerp(p, jnp.roll(p, 1, -1), q[..., 0]), "slerp algebraic": jq.slerp(q, p, t, method="algebraic"),
        "from_axis_angle": jq.from_axis_angle(a3, t), "from_axis_angle angle": jq.from_axis_angle(b3, q[..., 0]),
        "shortest_arc u": jq.shortest_arc(a3, b3), "shortest_arc v": jq.shortest_arc(b3, a3), "from_rotvec": jq.from_rotvec(a3),
        "from_euler": jq.from_euler(a3, "zyx"), "from_matrix": jq.from_matrix(m), "to_6d": jq.to_6d(q), "to_9d": jq.to_9d(q),
        "from_6d": jq.from_6d(jnp.concatenate([a3, b3], -1)), "from_9d": jq.from_9d(jnp.concatenate([q, p, t[..., None]], -1)),
        "matrix_from_9d": jq.matrix_from_9d(jnp.concatenate([q, p, t[..., None]], -1)),
        "geodesic": jq.losses.geodesic(q, p), "geodesic_squared": jq.losses.geodesic_squared(q, p),
        "chordal": jq.losses.chordal(q, p), "chordal_squared": jq.losses.chordal_squared(q, p),
        "quaternion_distance": jq.losses.quaternion_distance(q, p),
        "point_transfer": jq.losses.point_transfer(q, b3, p, b3, v[..., None, :]),
        # the quaternion as the second argument (a zero `p` gave inf: `v²/0`)
        "geodesic b": jq.losses.geodesic(p, q), "chordal b": jq.losses.chordal(p, q),
        "chordal_squared b": jq.losses.chordal_squared(p, q), "quaternion_distance b": jq.losses.quaternion_distance(p, q),
    }


_everything = jax.jit(_all_outputs)
# functions of a quaternion whose value at the zero quaternion is undefined (NaN by policy)
_ZERO_NAN = ["normalize", "inverse", "rotate q", "to_matrix", "to_rotvec", "to_euler", "to_euler ZYZ", "angle",
             "angle_squared", "angle_between a", "angle_between b", "angle_between_squared", "difference a", "log",
             "power", "to_axis_angle axis", "to_axis_angle angle", "slerp q0", "slerp q1", "slerp algebraic", "to_6d",
             "to_9d", "geodesic", "geodesic_squared", "chordal", "chordal_squared", "quaternion_distance", "point_transfer",
             "geodesic b", "chordal b", "chordal_squared b", "quaternion_distance b"]


def _rows(dtype, bad):
    """Row i of q has `bad` in component i % 4 (4 rows), the rest a unit quaternion."""
    q = np.array(Q[:4])
    q[np.arange(4), np.arange(4)] = bad
    return (jnp.asarray(q, dtype), jnp.asarray(P[:4], dtype), jnp.asarray([0.3, 0.5, 0.9, 1.2], dtype),
            jnp.asarray(V[:4], dtype))


# the rows (NaN in component w, x, y, z) whose NaN an output depends on, where not all four
_DEPENDS = {"from_6d": [1, 2, 3], "rotate v": [1, 2, 3], "from_axis_angle": [1, 2, 3], "shortest_arc u": [1, 2, 3],
            "shortest_arc v": [1, 2, 3], "from_rotvec": [1, 2, 3], "from_euler": [1, 2, 3], "power t": [0],
            "slerp t": [0], "from_axis_angle angle": [0], "from_matrix": [0]}


def test_nan_in_any_component_propagates_to_every_dependent_output(dtype):
    # issue #10 item 2: norm([nan, 0, 0, 0]) was 0, chordal(nan, p) 0, to_euler and slerp finite
    out = _everything(*_rows(dtype, np.nan))
    for name, x in out.items():
        x = np.asarray(x).reshape(4, -1)
        assert np.isnan(x[_DEPENDS.get(name, [0, 1, 2, 3])]).all(), name


def test_zero_quaternion_is_nan_everywhere_except_norm(dtype):
    q, p, t, v = _rows(dtype, 0.0)
    zero = jnp.zeros_like(q)
    out = _everything(zero, p, t, v)
    for name in _ZERO_NAN:
        assert np.isnan(np.asarray(out[name])).all(), name
    assert np.all(np.asarray(out["norm"]) == 0)
    assert np.all(np.asarray(jax.grad(jq.norm)(zero[0])) == 0)
    # a zero axis, zero vectors, a zero 6D pair and a zero matrix have no rotation either
    z3 = jnp.zeros(3, dtype)
    for x in (jq.from_axis_angle(z3, 0.3), jq.shortest_arc(z3, v[0]), jq.from_6d(jnp.zeros(6, dtype)),
              jq.from_matrix(jnp.zeros((3, 3), dtype)), jq.from_9d(jnp.zeros(9, dtype))):
        assert np.isnan(np.asarray(x)).all()


def test_inf_gives_nan_or_the_limit_never_a_wrong_finite_answer(dtype):
    # q = [0.3, inf, 0.2, 0.1] points exactly along x: an output is NaN, or that of the limit [0, 1, 0, 0]
    q, p, t, v = _rows(dtype, np.inf)
    out, limit = _everything(q, p, t, v), _everything(jnp.eye(4, dtype=dtype), p, t, v)
    assert np.all(np.isinf(np.asarray(out["norm"])))
    assert np.all(np.asarray(out["log"])[:, 0] == np.inf)  # ln‖q‖ = inf is the right answer
    for name in set(_ZERO_NAN) - {"log"}:
        x, lim = np.asarray(out[name], np.float64).reshape(4, -1), np.asarray(limit[name], np.float64).reshape(4, -1)
        assert np.all(np.isnan(x).any(axis=-1) | np.isclose(x, lim, atol=1e-5).all(axis=-1)), name


# --- exact-match gradients ----------------------------------------------------------------------
_CONES = {"angle_between": jq.angle_between, "angle_between_squared": jq.angle_between_squared,
          "geodesic": jq.losses.geodesic, "geodesic_squared": jq.losses.geodesic_squared,
          "chordal": jq.losses.chordal, "chordal_squared": jq.losses.chordal_squared,
          "quaternion_distance": jq.losses.quaternion_distance}


def _grads(f):
    """Gradient functions by evaluation mode; "eager" and "jit" take one pair, the others a batch."""
    g = jax.grad(f, argnums=(0, 1))
    return {"eager": g, "jit": jax.jit(g), "vmap": jax.vmap(g), "jit vmap": jax.jit(jax.vmap(g))}


def _apply(mode, g, a, b):
    if mode in ("eager", "jit"):
        return tuple(zip(*(g(x, y) for x, y in zip(a[:2], b[:2]))))
    return g(a, b)


@pytest.mark.compiled_rounding
@pytest.mark.parametrize("name", list(_CONES))
def test_gradient_is_exactly_zero_at_a_match_in_every_mode(dtype, name):
    # issue #10 item 3: jit(grad(geodesic))(q, q) was a random vector of norm ~2
    q = jnp.asarray(random_quats(rng, 64), dtype)
    for partner in (q, -q, 2 * q, -0.25 * q):
        for mode, g in _grads(_CONES[name]).items():
            ga, gb = _apply(mode, g, q, partner)
            assert np.all(np.asarray(ga) == 0) and np.all(np.asarray(gb) == 0), (mode, name)


@pytest.mark.compiled_rounding
@pytest.mark.parametrize("name", ["angle_between", "geodesic", "angle_between_squared", "geodesic_squared"])
def test_subgradient_at_exactly_pi_is_zero(dtype, name):
    # θ = π is a ridge where the sheets q and −q meet; the documented subgradient is 0 (minimal norm)
    a = jnp.asarray([[1.0, 2.0, 3.0, 4.0], [0.0, 1.0, 0.0, 0.0], [3.0, 0.0, 4.0, 0.0]], dtype)
    b = jnp.asarray([[-2.0, 1.0, -4.0, 3.0], [0.0, 0.0, 0.0, 5.0], [0.0, 1.0, 0.0, 0.0]], dtype)  # ⟨a, b⟩ = 0 exactly
    f = _CONES[name]
    assert_close(f(a, b), np.full(3, np.pi if "squared" not in name else np.pi**2), 8 * _eps(dtype) * 10)
    for mode, g in _grads(f).items():
        ga, gb = _apply(mode, g, a, b)
        assert np.all(np.asarray(ga) == 0) and np.all(np.asarray(gb) == 0), mode


@pytest.mark.compiled_rounding
@pytest.mark.parametrize("name", ["angle_between", "geodesic"])
def test_near_pi_pairs_get_zero_or_their_sheets_slope(dtype, name):
    # What the docs say at θ = π for pairs orthogonal only in exact arithmetic (b = a·i and the
    # like): in each row the gradient is exactly 0 (the computed ⟨a, b⟩ was 0) or the one-sided
    # slope of one sheet (the gradient at a point moved 1e-3 onto that sheet, to O(1e-3)); the
    # computed ⟨a, b⟩ inside the function is not observable, so either sheet is accepted
    a = jnp.asarray(_bounded_quats(64), dtype)
    b = jnp.stack([-a[:, 1], a[:, 0], -a[:, 3], a[:, 2]], axis=-1)  # ⟨a, b⟩ = 0 in exact arithmetic
    grads = _grads(_CONES[name])
    sheets = [np.asarray(grads["vmap"](a, b + side * 1e-3 * a)[0], np.float64) for side in (1.0, -1.0)]
    for mode, g in grads.items():
        ga, gb = (np.asarray(x, np.float64) for x in _apply(mode, g, a, b))
        n = len(ga)
        zero = np.all(ga == 0, axis=1) & np.all(gb == 0, axis=1)
        near = [np.max(np.abs(ga - sheet[:n]), axis=1) < 2e-2 for sheet in sheets]
        assert np.all(zero | near[0] | near[1]), (mode, ga[~(zero | near[0] | near[1])])


@pytest.mark.compiled_rounding
def test_angle_gradient_at_identity_and_pi_is_zero(dtype):
    q = jnp.asarray([[2.0, 0, 0, 0], [0.0, 0, 3.0, 0], [0.0, 1.0, 1.0, 0.0]], dtype)
    for g in (jax.vmap(jax.grad(jq.angle)), jax.jit(jax.vmap(jax.grad(jq.angle)))):
        assert np.all(np.asarray(g(q)) == 0)


def test_cone_gradients_still_match_finite_differences_near_the_special_points(x64):
    # the difference formulation is the same polynomial as the Hamilton product: smooth elsewhere
    a = jnp.asarray(random_quats(rng, 1)[0])
    for theta in (0.05, 0.5, np.pi - 0.05):  # (the cone's curvature 1/θ spoils finite differences nearer)
        for sign in (1.0, -1.0):
            d = jq.from_axis_angle(jnp.asarray([0.3, -0.2, 0.9]), theta)
            b = sign * jq.multiply(d, a)
            for f in (jq.angle_between, jq.losses.chordal, jq.angle_between_squared):
                check_grads(f, (a, b), order=2, modes=("fwd", "rev"), eps=1e-6)


def test_angle_between_squared_hessian_at_a_match_is_exact(x64):
    q = jnp.asarray(random_quats(rng, 1)[0])
    h = jax.hessian(lambda d: jq.angle_between_squared(q, jq.multiply(jq.from_rotvec(d), q)))(jnp.zeros(3))
    assert_close(h, 2 * np.eye(3), 1e-12)


# --- int shapes, from_matrix off SO(3), error names, module layering ----------------------------
def test_identity_and_random_accept_an_int_shape():
    # issue #10 item 7: identity(5) and random(key, 5) raised TypeError
    assert jq.identity(5).shape == (5, 4)
    assert jq.identity(np.int64(2)).shape == (2, 4)
    q = jq.random(jax.random.key(0), 5)
    assert q.shape == (5, 4)
    assert_close(jq.norm(q), np.ones(5), 1e-6)
    assert jq.identity(0).shape == (0, 4) and jq.pose.identity((2, 0)).shape == (2, 0, 7)
    # a negative or non-integer size names the function (it was JAX's own TypeError)
    for fn, call in [("identity", lambda s: jq.identity(s)), ("random", lambda s: jq.random(jax.random.key(0), s)),
                     ("pose.identity", lambda s: jq.pose.identity(s)),
                     ("pose.random", lambda s: jq.pose.random(jax.random.key(0), s))]:
        for bad in (-1, (3, -1), 2.5):
            with pytest.raises(ValueError, match=rf"^jaxquat\.{fn}: `shape` must be a non-negative int"):
                call(bad)


def test_from_matrix_normalize_as_scipy(dtype):
    # scipy's test_from_matrix_normalize: a shear, a rotation scaled by 0.5, and a mixed batch
    shear = np.array([[1.0, 1, 0], [0, 1, 0], [0, 0, 1]])
    half = np.array([[0, -0.5, 0], [0.5, 0, 0], [0, 0, 0.5]])
    mats = np.stack([shear, half, np.eye(3)])
    out = jq.from_matrix(jnp.asarray(mats, dtype))
    assert_quat_close(out, from_scipy(Rotation.from_matrix(mats)), 16 * _eps(dtype) * 10)
    assert_close(jq.to_matrix(out[0]), [[0.894427, 0.447214, 0.0], [-0.447214, 0.894427, 0.0], [0.0, 0.0, 1.0]], 1e-6)


def test_from_matrix_nearest_rotation_matches_scipy(x64):
    m = rng.normal(size=(50, 3, 3))
    m = m * np.sign(np.linalg.det(m))[:, None, None]  # det > 0
    assert_quat_close(jq.from_matrix(jnp.asarray(m)), from_scipy(Rotation.from_matrix(m)), 1e-12)
    mixed = np.concatenate([m[:3], scipy_rotation(Q).as_matrix()])  # rotations in a mixed batch stay exact
    out = jq.from_matrix(jnp.asarray(mixed))
    assert_quat_close(out[3:], Q, 1e-15)
    assert np.all(np.asarray(out[..., 0]) >= 0)


def test_from_matrix_non_positive_determinant_is_nan(dtype):
    mats = np.stack([np.diag([1.0, 1, -1]), np.zeros((3, 3)), np.diag([2.0, 1, 0]), -scipy_rotation(Q[0]).as_matrix(),
                     np.diag([1.0, -2, 3])])
    assert np.isnan(np.asarray(jq.from_matrix(jnp.asarray(mats, dtype)))).all()
    nan = np.eye(3)
    nan[1, 2] = np.nan
    inf = np.diag([np.inf, 1.0, 1.0])
    assert np.isnan(np.asarray(jq.from_matrix(jnp.asarray(np.stack([nan, inf]), dtype)))).all()


def test_from_matrix_rotations_take_the_fast_path_bit_for_bit(dtype):
    from jaxquat._matrix import _shepperd

    m = jq.to_matrix(jnp.asarray(random_quats(rng, 100), dtype))
    assert_close(jq.from_matrix(m), jax.jit(_shepperd)(m), 2 * _eps(dtype))


def test_from_matrix_gradients_off_rotations_are_finite_and_correct(x64):
    shear = jnp.asarray([[1.0, 0.3, 0.1], [-0.2, 0.9, 0.0], [0.1, 0.2, 1.4]])
    check_grads(jq.from_matrix, (shear,), order=2, modes=("fwd", "rev"), eps=1e-6)
    g = jax.jacrev(jq.from_matrix)(jnp.diag(jnp.asarray([1.0, 1.0, -1.0])))  # NaN output: finite (zero) gradient
    assert np.all(np.isfinite(np.asarray(g)))


_SHAPE_ERRORS = [
    ("to_6d", lambda x: jq.to_6d(x), "q"), ("to_9d", lambda x: jq.to_9d(x), "q"),
    ("to_matrix", jq.to_matrix, "q"), ("to_rotvec", jq.to_rotvec, "q"), ("to_axis_angle", jq.to_axis_angle, "q"),
    ("to_euler", lambda x: jq.to_euler(x, "xyz"), "q"), ("log", jq.log, "q"), ("exp", jq.exp, "p"),
    ("from_rotvec", jq.from_rotvec, "r"), ("from_euler", lambda x: jq.from_euler(x, "xyz"), "angles"),
    ("from_matrix", jq.from_matrix, "m"), ("from_6d", jq.from_6d, "x"), ("from_9d", jq.from_9d, "x"),
    ("matrix_from_6d", jq.matrix_from_6d, "x"), ("matrix_from_9d", jq.matrix_from_9d, "x"),
    ("matrix_to_6d", jq.matrix_to_6d, "m"), ("from_xyzw", jq.from_xyzw, "q"), ("to_xyzw", jq.to_xyzw, "q"),
    ("shortest_arc", lambda x: jq.shortest_arc(x, jnp.ones(3)), "u"), ("from_two_vectors", lambda x: jq.from_two_vectors(x, jnp.ones(3)), "u"),
    ("from_axis_angle", lambda x: jq.from_axis_angle(x, 1.0), "axis"), ("slerp", lambda x: jq.slerp(x, jnp.ones(4), 0.5), "q0"),
    ("power", lambda x: jq.power(x, 0.5), "q"), ("rotate", lambda x: jq.rotate(x, jnp.ones((2, 3))), "q"),
    ("losses.geodesic", lambda x: jq.losses.geodesic(x, jnp.ones(4)), "q"),
    ("losses.chordal", lambda x: jq.losses.chordal(jnp.ones(4), x), "p"),
    ("losses.quaternion_distance", lambda x: jq.losses.quaternion_distance(x, jnp.ones(4)), "q"),
    ("losses.point_transfer", lambda x: jq.losses.point_transfer(x, jnp.ones(3), jnp.ones(4), jnp.ones(3), jnp.ones((2, 3))), "q"),
]


@pytest.mark.parametrize("fn, call, arg", _SHAPE_ERRORS, ids=[e[0] for e in _SHAPE_ERRORS])
def test_wrong_shape_names_the_public_function_argument_and_shape(fn, call, arg):
    # issue #10 item 9: to_6d / to_9d reported `jaxquat.to_matrix`
    bad = jnp.ones((2, 5))
    with pytest.raises(ValueError, match=rf"^jaxquat\.{fn}: `{arg}` must have shape .*got shape \(2, 5\)"):
        call(bad)


def test_algebra_does_not_import_the_matrix_module():
    # issue #12: _algebra.rotate imported _matrix.to_matrix inside a function (an import circle)
    src = pathlib.Path(jq.__file__).with_name("_algebra.py").read_text()
    imported = {n.module for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom)}
    assert "_matrix" not in imported and "_representations" not in imported


# --- property tests: a hypothesis strategy of hostile inputs ------------------------------------
@st.composite
def hostile_pairs(draw, dtype):
    """Rows (q, p, q_unit, kind): q a unit quaternion times a magnitude anywhere in the float range,
    or with a NaN, an inf or all zeros; p bit-identical, antipodal, 2×, or another hostile row."""
    mags = magnitudes(dtype)
    rows = []
    for _ in range(6):
        u = draw(unit_quats())
        s = draw(st.one_of(st.sampled_from(list(mags)), st.floats(-30, 30).map(lambda e: 10.0**e)))
        kind = draw(st.sampled_from(["finite"] * 4 + ["nan", "inf", "zero"]))
        q = s * u
        if kind in ("nan", "inf"):
            q[draw(st.integers(0, 3))] = np.nan if kind == "nan" else -np.inf
        elif kind == "zero":
            q = 0.0 * u
        rel = draw(st.sampled_from(["same", "anti", "double", "other"]))
        p = {"same": q, "anti": -q, "double": 2 * q, "other": draw(st.floats(-30, 30).map(lambda e: 10.0**e)) * draw(unit_quats())}[rel]
        rows.append((q, p, u, kind, rel))
    return rows


def _finite_floor(x, dtype):
    """Components below the smallest normal number flush to zero on XLA:CPU: keep rows above it."""
    x = np.asarray(x)
    return np.all((np.abs(x) >= float(jnp.finfo(dtype).tiny)) | (x == 0), axis=-1) & np.all(np.abs(x) <= float(jnp.finfo(dtype).max) / 4, axis=-1)


_INVARIANT_Q = {
    "rotate": lambda q: jq.rotate(q, jnp.asarray([0.3, -1.0, 2.0], q.dtype)),
    "to_matrix": jq.to_matrix, "to_rotvec": jq.to_rotvec, "angle": jq.angle, "normalize": jq.normalize, "log vector": lambda q: jq.log(q)[..., 1:], "to_axis_angle": lambda q: jq.to_axis_angle(q)[0],
}
_on_rows = jax.jit(lambda q: {k: f(q) for k, f in _INVARIANT_Q.items()})
_match_grads = jax.jit(jax.vmap(jax.grad(lambda a, b: sum(f(a, b) for f in _CONES.values()), argnums=(0, 1))))


@pytest.mark.compiled_rounding
@given(data=st.data())
def test_property_hostile_inputs(dtype, data):
    rows = data.draw(hostile_pairs(dtype))
    q = np.array([r[0] for r in rows])
    p = np.array([r[1] for r in rows])
    u = np.array([r[2] for r in rows])
    kind = np.array([r[3] for r in rows])
    rel = np.array([r[4] for r in rows])
    with np.errstate(over="ignore", invalid="ignore"):
        qd, pd = q.astype(dtype), p.astype(dtype)
    # the limit of a row with an infinite component is ±(that axis); others: the unit quaternion
    lim = np.array(u)
    for i, row in enumerate(q):
        if kind[i] == "inf":
            lim[i] = np.where(np.isinf(row), -1.0, 0.0)
    # the oracle: the same call on the normalised input actually passed (the cast may underflow parts)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        q64 = qd.astype(np.float64)
        unit = q64 / np.linalg.norm(q64 / np.max(np.abs(q64), -1, keepdims=True), axis=-1, keepdims=True) / np.max(np.abs(q64), -1, keepdims=True)
    unit = np.where(np.isfinite(unit), unit, u)
    out, ref, ref_lim = _on_rows(jnp.asarray(qd)), _on_rows(jnp.asarray(unit, dtype)), _on_rows(jnp.asarray(lim, dtype))
    ok = (kind == "finite") & _finite_floor(qd, dtype)
    eps = _eps(dtype)
    for name in out:
        o, r, rl = (np.asarray(x[name], np.float64).reshape(len(rows), -1) for x in (out, ref, ref_lim))
        # scale invariance: the same answer as for the unit quaternion (θ = π: ±rotvec, ±axis are one rotation)
        near_pi = np.abs(unit[:, 0]) < 1e-4
        cmp = ok & ~(near_pi & (name in ("to_rotvec", "to_axis_angle", "log vector")))
        if name == "log vector":  # log's branch cut, the negative real axis: flushed tiny v lands on it
            cmp &= ~((unit[:, 0] < 0) & (np.linalg.norm(unit[:, 1:], axis=-1) < 1e-3))
        np.testing.assert_allclose(o[cmp], r[cmp], atol=1e3 * eps, err_msg=name)
        nan_or_zero = (kind == "nan") | (kind == "zero")
        assert np.isnan(o[nan_or_zero]).all(), name  # NaN and zero: NaN, never a finite answer
        inf = kind == "inf"
        assert np.all(np.isnan(o[inf]).any(-1) | np.isclose(o[inf], rl[inf], atol=1e-5).all(-1)), name
    # a match (bit-identical, antipodal, 2×) has gradient exactly 0 for every cone-shaped distance
    ga, gb = _match_grads(jnp.asarray(qd), jnp.asarray(pd))
    match = (rel != "other") & (kind == "finite") & _finite_floor(2 * qd.astype(np.float64), dtype)
    assert np.all(np.asarray(ga)[match] == 0) and np.all(np.asarray(gb)[match] == 0)
