"""`jaxquat.losses`: values against SciPy/NumPy oracles, invariances, and the gradient contract
at a perfect match, next to it, at 180° and for antipodal pairs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxquat as jq

from helpers import assert_close, axis_angle_np, np_multiply, random_quats, scipy_rotation

AXIS = np.array([0.3, -0.5, 0.8])
Q0 = axis_angle_np([0.2, 0.9, -0.1], 1.3)


def _pair(theta):
    """(q, p) float64 NumPy with p = exp(θ AXIS) q: the rotation error is exactly θ."""
    return Q0, np_multiply(axis_angle_np(AXIS, theta), Q0)


SMOOTH = {
    "geodesic_squared": jq.losses.geodesic_squared,
    "chordal_squared": jq.losses.chordal_squared,
    "quaternion_distance": jq.losses.quaternion_distance,
}
CONE_AT_ZERO = {"geodesic": jq.losses.geodesic, "chordal": jq.losses.chordal}


def _scipy_values(q, p):
    ra, rb = scipy_rotation(q), scipy_rotation(p)
    theta = (ra.inv() * rb).magnitude()
    chord2 = np.sum((ra.as_matrix() - rb.as_matrix()) ** 2, axis=(-2, -1))
    return {
        "geodesic": theta,
        "geodesic_squared": theta**2,
        "chordal": np.sqrt(chord2),
        "chordal_squared": chord2,
        "quaternion_distance": np.sin(theta / 2) ** 2,
    }


@pytest.mark.parametrize("name", [*SMOOTH, *CONE_AT_ZERO])
def test_values_match_scipy_and_are_sign_and_scale_invariant(name, x64):
    rng = np.random.default_rng(0)
    q, p = random_quats(rng, 200), random_quats(rng, 200)
    fn = getattr(jq.losses, name)
    expected = _scipy_values(q, p)[name]
    assert_close(fn(q, p), expected, atol=1e-12)
    scale = rng.uniform(0.2, 5.0, size=(200, 1))
    assert_close(fn(-scale * q, p * 3.0), expected, atol=1e-12)


@pytest.mark.parametrize("name", [*SMOOTH, *CONE_AT_ZERO])
def test_float32_values(name):
    rng = np.random.default_rng(1)
    q, p = random_quats(rng, 100), random_quats(rng, 100)
    out = getattr(jq.losses, name)(jnp.asarray(q, jnp.float32), jnp.asarray(p, jnp.float32))
    assert out.dtype == jnp.float32
    assert_close(out, _scipy_values(q, p)[name], atol=2e-5)


_SMOOTH_POINTS = [
    (name, theta)
    for name in SMOOTH
    for theta in (0.0, 1e-12, 1e-8, 0.5, np.pi - 1e-3, np.pi)
    if not (name == "geodesic_squared" and theta == np.pi)  # a kink: test_subgradients_at_kinks
]
_JIT = {name: jax.jit(fn) for name, fn in SMOOTH.items()}


@pytest.mark.parametrize("name, theta", _SMOOTH_POINTS)
def test_smooth_losses_check_grads_order2(name, theta, x64):
    """Both signs of the target: the loss must not care, nor must its derivatives."""
    q, p = (jnp.asarray(x) for x in _pair(theta))
    eps = 1e-5 if theta < 3.0 else 1e-7  # a small step near π keeps θ² on one side of its kink
    for target in (p, -p):
        check_grads(_JIT[name], (q, target), order=2, modes=("fwd", "rev"), eps=eps)


@pytest.mark.parametrize("name", SMOOTH)
def test_smooth_losses_hessian_at_a_perfect_match(name, x64):
    """In the tangent chart δ ↦ loss(exp(δ) q, q) the Hessian at 0 is c·I: θ² → 2, 8 sin²(θ/2) → 4,
    sin²(θ/2) → 1/2."""
    q = jnp.asarray(Q0)
    fn = SMOOTH[name]
    h = jax.hessian(lambda d: fn(jq.multiply(jq.from_rotvec(d), q), q))(jnp.zeros(3))
    c = {"geodesic_squared": 2.0, "chordal_squared": 4.0, "quaternion_distance": 0.5}[name]
    assert_close(h, c * np.eye(3), atol=1e-12)


_JIT_CONE = {name: jax.jit(fn) for name, fn in CONE_AT_ZERO.items()}


@pytest.mark.parametrize("name", CONE_AT_ZERO)
@pytest.mark.parametrize("theta", [1e-3, 0.5, 2.0])
def test_cone_losses_check_grads_away_from_zero(name, theta, x64):
    q, p = (jnp.asarray(x) for x in _pair(theta))
    check_grads(_JIT_CONE[name], (q, p), order=2, modes=("fwd", "rev"), eps=min(1e-5, 1e-4 * theta))


_SPECIAL = [0.0, 1e-12, 1e-8, np.pi]


@pytest.mark.parametrize("dtype_name", ["float32", "float64"])
@pytest.mark.parametrize("name", [*SMOOTH, *CONE_AT_ZERO])
def test_gradients_finite_at_special_points(name, dtype_name):
    """Gradient and Hessian finite at every special angle and sign pairing: one jitted program per
    loss and dtype, the (angle, sign) cases as its rows (eager, each case ran op by op: ~3 s)."""
    with jax.enable_x64(dtype_name == "float64"):
        dt = jnp.dtype(dtype_name)
        fn = getattr(jq.losses, name)
        rows = [args for theta in _SPECIAL for q, p in [_pair(theta)] for args in ((q, p), (q, -p), (-q, p))]
        q, p = (jnp.asarray(np.stack(column), dt) for column in zip(*rows))
        g = jax.jit(jax.vmap(jax.grad(fn, argnums=(0, 1))))(q, p)
        h = jax.jit(jax.vmap(jax.hessian(fn)))(q, p)
        for k, values in enumerate(zip(*g, h)):
            assert all(np.all(np.isfinite(x)) for x in values), (name, _SPECIAL[k // 3], values)


@pytest.mark.compiled_rounding
@pytest.mark.parametrize("name", ["geodesic", "chordal"])
def test_cone_gradient_at_a_perfect_match(name, x64):
    """θ and ‖R − R̂‖ are cones at θ = 0 (slopes 1 and √2 per radian, i.e. 2 and 2√2 per unit
    of the quaternion). Where the relative rotation is exactly the identity the minimal-norm
    subgradient, 0, is returned; where it is rounding noise away (q == p after a jitted product
    with FMA contraction) the gradient is that of a point 1e-16 away: finite, bounded by the slope."""
    fn = getattr(jq.losses, name)
    cone = {"geodesic": 2.0, "chordal": 2.0 * np.sqrt(2.0)}[name]
    e = jq.identity(dtype=jnp.float64)
    assert_close(jax.grad(fn)(e, e), np.zeros(4), atol=0.0)
    q = jnp.asarray(random_quats(np.random.default_rng(5), 1000))
    g = jax.jit(jax.vmap(jax.grad(fn)))(q, q + 0.0)
    assert np.all(np.isfinite(g)) and np.max(np.linalg.norm(g, axis=-1)) <= cone * (1 + 1e-12)
    # next to the match, the one-sided derivative along a geodesic is the cone's slope (1 and √2)
    unit = AXIS / np.linalg.norm(AXIS)
    along = jax.grad(lambda s: fn(jq.multiply(jq.from_rotvec(s * unit), q[0]), q[0]))
    assert_close(along(1e-6), cone / 2, atol=1e-9)


@pytest.mark.parametrize("name", ["geodesic", "geodesic_squared"])
def test_subgradients_at_kinks(name, x64):
    """At θ = π the geodesic loss is a maximum over the double cover: along the geodesic the
    one-sided derivatives are ±(dθ/dδ) and the returned gradient is finite; just below π it is
    the smooth derivative (check_grads with a step that stays on one side)."""
    q, p = (jnp.asarray(x) for x in _pair(np.pi))
    fn = getattr(jq.losses, name)
    along = lambda s: fn(jq.multiply(jq.from_rotvec(s * AXIS / np.linalg.norm(AXIS)), q), p)
    g0 = jax.grad(along)(0.0)
    assert np.isfinite(g0)
    # θ(s) = π − |s| for the rotation exp(s n̂) q against p = exp(π n̂) q
    expected = 1.0 if name == "geodesic" else 2 * (np.pi - 1e-4)
    assert_close(jax.grad(along)(-1e-4), expected, atol=1e-6)
    assert_close(jax.grad(along)(1e-4), -expected, atol=1e-6)


def _point_transfer_problem(seed, batch, m, w_range):
    """Random pose pairs, points and weights, and the squared distances `(batch, m)` between the
    points moved by each pair, from SciPy's rotation matrices (the oracle)."""
    rng = np.random.default_rng(seed)
    q, qt = random_quats(rng, batch), random_quats(rng, batch)
    t, tt = rng.normal(size=(batch, 3)), rng.normal(size=(batch, 3))
    x = rng.normal(size=(m, 3))
    w = rng.uniform(*w_range, size=(batch, m))
    moved = np.einsum("bij,mj->bmi", scipy_rotation(q).as_matrix(), x) + t[:, None]
    moved_t = np.einsum("bij,mj->bmi", scipy_rotation(qt).as_matrix(), x) + tt[:, None]
    return q, t, qt, tt, x, w, np.sum((moved - moved_t) ** 2, -1)


def test_point_transfer_matches_numpy_and_broadcasts(x64):
    q, t, qt, tt, x, w, err = _point_transfer_problem(3, 5, 7, (0.0, 2.0))
    assert_close(jq.losses.point_transfer(q, t, qt, tt, x, w), np.sum(w * err, -1) / np.sum(w, -1), atol=1e-12)
    assert_close(jq.losses.point_transfer(q, t, qt, tt, x), err.mean(-1), atol=1e-12)
    assert_close(jq.losses.point_transfer(-2.0 * q, t, qt, tt, x), err.mean(-1), atol=1e-12)


def test_point_transfer_weights_mean_the_same_up_to_the_largest_float32():
    # Regression: Σ w overflowed for float32 weights near finfo.max: point_transfer gave NaN and
    # pose_point_transfer 0 (a perfect score for poses that differ).
    q, t, qt, tt, x, w, err = _point_transfer_problem(5, 4, 9, (0.5, 1.0))
    expected = np.sum(w * err, -1) / np.sum(w, -1)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    a, b = jq.pose.from_parts(f32(q), f32(t)), jq.pose.from_parts(f32(qt), f32(tt))
    for c in (1.0, 1e-37, 3e38, float(np.finfo(np.float32).max) / w.max()):
        assert_close(jq.losses.point_transfer(f32(q), f32(t), f32(qt), f32(tt), f32(x), f32(c * w)), expected, atol=0, rtol=1e-5)
        assert_close(jq.losses.pose_point_transfer(b, a, f32(x), f32(c * w)), expected, atol=0, rtol=1e-5)


@pytest.mark.parametrize("theta", [0.0, 1e-8, 0.5, np.pi])
def test_point_transfer_check_grads_order2(theta, x64):
    q, p = (jnp.asarray(x) for x in _pair(theta))
    x = jnp.asarray(np.random.default_rng(4).normal(size=(6, 3)))
    t = jnp.array([0.1, -0.2, 0.3])
    check_grads(lambda q, t: _POINT_TRANSFER(q, t, p, x), (q, t), order=2, modes=("fwd", "rev"), eps=1e-6)


# one program for every angle (a jitted lambda per test traced and compiled it anew: ~10 s each)
_POINT_TRANSFER = jax.jit(lambda q, t, p, x: jq.losses.point_transfer(q, t, p, jnp.zeros_like(t), x))


def test_point_transfer_rejects_bad_shapes():
    z = jnp.zeros(3)
    with pytest.raises(ValueError, match=r"losses.point_transfer.*points.*\(4,\)"):
        jq.losses.point_transfer(jq.identity(), z, jq.identity(), z, jnp.zeros(4))
    with pytest.raises(ValueError, match=r"losses.point_transfer.*weights"):
        jq.losses.point_transfer(jq.identity(), z, jq.identity(), z, jnp.zeros((5, 3)), jnp.ones(4))
    with pytest.raises(ValueError, match=r"losses.point_transfer.*`t`"):
        jq.losses.point_transfer(jq.identity(), jnp.zeros(4), jq.identity(), z, jnp.zeros((5, 3)))


@pytest.mark.parametrize("name", [*SMOOTH, *CONE_AT_ZERO])
def test_losses_reject_bad_shapes(name):
    with pytest.raises(ValueError, match=rf"jaxquat\.losses\.{name}: `q`.*\(3,\)"):
        getattr(jq.losses, name)(jnp.zeros(3), jq.identity())
