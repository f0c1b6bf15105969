"""The gradient contract of `jaxquat.pose`: exp/log/interpolate/resample/apply/compose.

Special points: rotation angle 0 exactly, 1e-12, 1e-8, both sides of every switch (`_safe`'s
and the V-matrix series' `v_threshold`), 1e-3, 1, π − 1e-3, π − 1e-6. Checks: `check_grads`
(order 2, fwd and rev) in float64; first and second directional derivatives against 100-digit
mpmath evaluations of the textbook formulas (an independent implementation); float32
derivatives against float64 at the same input.
"""

import functools

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
from jax.test_util import check_grads

import jaxquat as jq
from jaxquat.pose._explog import v_threshold

from helpers import check_grads_as_used, special_angles

P = jq.pose
AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
V = np.array([0.7, -1.2, 0.4])


def _angles(dtype):
    r = np.sqrt(v_threshold(dtype))
    pts = special_angles(dtype) + [r * (1 - 1e-3), r * (1 + 1e-3), 1.0, np.pi - 1e-3]
    return np.array(sorted(set(pts)))


def _twists(dtype):
    th = _angles(dtype)
    return np.concatenate([th[:, None] * AXIS, np.broadcast_to(V, (len(th), 3))], -1)


def _check_grads(f, args, eps=1e-7, order=2, full=False):
    """check_grads, first order in both modes; second order as `jax.hessian` takes it
    (`helpers.check_grads_as_used`) for these composites: pose exp/log, where the removable
    singularities are, get the full order-2 check in both modes (`full=True`,
    test_exp_log_check_grads_float64). Compiled, not op by op (`jax.disable_jit`): since the
    public functions compile as one program under transformations too (`jaxquat/_public.py`),
    this module took 47 s instead of 78 s on 2 cores."""
    if order == 2 and not full:
        check_grads_as_used(f, args, eps=eps, atol=1e-5, rtol=1e-5)
    else:
        check_grads(f, args, order=order, modes=("fwd", "rev"), eps=eps, atol=1e-5, rtol=1e-5)


# --- mpmath reference: the textbook closed forms at 100 digits ---------------------------------
mpmath.mp.dps = 100  # θ − sin θ at the differencing steps (θ ~ 1e-20) needs ~60 digits


def _mp_exp(xi):
    w, v = [mpmath.mpf(x) for x in xi[:3]], [mpmath.mpf(x) for x in xi[3:]]
    th = mpmath.sqrt(sum(x * x for x in w))
    if th == 0:
        return [1, 0, 0, 0, *v]
    b, c = (1 - mpmath.cos(th)) / th**2, (th - mpmath.sin(th)) / th**3
    wv = np.cross(np.array(w, object), np.array(v, object))
    wwv = np.cross(np.array(w, object), wv)
    q = [mpmath.cos(th / 2), *(mpmath.sin(th / 2) / th * x for x in w)]
    return q + [v[i] + b * wv[i] + c * wwv[i] for i in range(3)]


def _mp_log(T):
    T = [mpmath.mpf(x) for x in T]
    w, u, t = T[0], T[1:4], T[4:]
    n = mpmath.sqrt(sum(x * x for x in u))
    if n == 0:
        return [0, 0, 0, *t]
    half = mpmath.atan2(n, abs(w))
    om = np.array([2 * mpmath.sign(w) * half / n * x for x in u], object)
    d = (1 - half * abs(w) / n) / (4 * half * half)
    wt = np.cross(om, np.array(t, object))
    wwt = np.cross(om, wt)
    return list(om) + [t[i] - wt[i] / 2 + d * wwt[i] for i in range(3)]


_STEP = {1: mpmath.mpf("1e-20"), 2: mpmath.mpf("1e-15")}  # mpmath's default step is far too large


def _mp_directional(f, x0, d, order):
    return np.array([
        float(mpmath.diff(lambda h, i=i: f([a + h * b for a, b in zip(x0, d)])[i], 0, order, h=_STEP[order]))
        for i in range(len(f(list(x0))))
    ])


@functools.cache
def _jvps(name):
    fn = {"exp": P.exp, "log": P.log}[name]

    @jax.jit
    def both(x, d):
        first = lambda x: jax.jvp(fn, (x,), (d,))[1]  # noqa: E731
        return first(x), jax.jvp(first, (x,), (d,))[1]

    return both


def _check_against_mpmath(name, mp_fn, points, d):
    first, second = _jvps(name)(jnp.asarray(points), jnp.broadcast_to(jnp.asarray(d), points.shape))
    for k, x0 in enumerate(points):
        x0 = [mpmath.mpf(float(x)) for x in x0]
        dd = [mpmath.mpf(float(x)) for x in d]
        np.testing.assert_allclose(first[k], _mp_directional(mp_fn, x0, dd, 1), atol=1e-9, err_msg=f"{name} row {k}")
        np.testing.assert_allclose(second[k], _mp_directional(mp_fn, x0, dd, 2), atol=1e-7, err_msg=f"{name} row {k}")


def test_exp_derivatives_match_mpmath(x64):
    _check_against_mpmath("exp", _mp_exp, _twists(np.float64), np.array([0.4, -0.3, 0.9, 0.2, 0.5, -0.6]))


def test_log_derivatives_match_mpmath(x64):
    poses = np.asarray(P.exp(_twists(np.float64)))
    _check_against_mpmath("log", _mp_log, poses, np.array([0.1, -0.2, 0.3, 0.25, 0.3, -0.1, 0.2]))


def test_exp_log_check_grads_float64(x64):
    xi = jnp.asarray(_twists(np.float64))
    _check_grads(P.exp, (xi,), full=True)
    _check_grads(P.log, (P.exp(xi),), eps=1e-8, full=True)  # a step must not cross θ = π (from π − 1e-6)


@functools.cache
def _derivatives(name):
    fn = {"exp": P.exp, "log": P.log}[name]
    row = lambda x: (fn(x), jax.jacfwd(fn)(x), jax.jacfwd(jax.jacrev(fn))(x))  # noqa: E731
    return jax.jit(jax.vmap(row))


def test_float32_derivatives_match_float64():
    xi32 = jnp.asarray(_twists(np.float32), jnp.float32)
    for name, x32 in (("exp", xi32), ("log", P.exp(xi32))):
        out32 = _derivatives(name)(x32)
        with jax.enable_x64(True):
            out64 = _derivatives(name)(jnp.asarray(x32, jnp.float64))
        for order, (a, b) in enumerate(zip(out32, out64)):
            assert a.dtype == jnp.float32
            a, b = np.asarray(a, np.float64), np.asarray(b)
            scale = max(1.0, float(np.max(np.abs(b))))
            np.testing.assert_allclose(a, b, atol=3e-4 * scale, err_msg=f"{name} derivative {order}")


def test_jacobians_at_zero_are_exact(dtype):
    """d exp/dξ at 0: ½ on the quaternion's vector part, I on the translation; log is its inverse."""
    _jacobians_at_zero(dtype)


def _jacobians_at_zero(dtype):
    j = np.asarray(jax.jacfwd(P.exp)(jnp.zeros(6, dtype)), np.float64)
    expected = np.zeros((7, 6))
    expected[1:4, :3] = 0.5 * np.eye(3)
    expected[4:, 3:] = np.eye(3)
    np.testing.assert_array_equal(j, expected)
    jl = np.asarray(jax.jacfwd(P.log)(P.identity(dtype=dtype)), np.float64)
    np.testing.assert_array_equal(jl[:, 1:], np.linalg.pinv(expected[1:]))
    # second derivative of exp's translation at 0: ½ (dω × v + v ... ) is linear in v, 0 at v = 0
    h = jax.hessian(lambda x: P.exp(x)[4])(jnp.zeros(6, dtype))
    expected_h = np.zeros((6, 6))
    expected_h[1, 5], expected_h[5, 1], expected_h[2, 4], expected_h[4, 2] = 0.5, 0.5, -0.5, -0.5  # (½ ω × v)_x
    np.testing.assert_allclose(np.asarray(h, np.float64), expected_h, atol=1e-6)


def _pair_rows(angles, dtype=np.float64):
    """Pose pairs (a, b) with b = exp(ξ) a at the given relative rotation angles."""
    a = np.asarray(P.exp(jnp.asarray([0.4, -1.1, 0.3, 1.0, 2.0, -0.5], dtype)))
    xi = np.concatenate([np.asarray(angles)[:, None] * AXIS, 1e-3 * np.asarray(angles)[:, None] * V], -1)
    b = np.asarray(P.compose(P.exp(jnp.asarray(xi, dtype)), a))
    return np.broadcast_to(a, b.shape).copy(), b


def test_interpolate_check_grads_and_coincident_poses(x64):
    angles = np.array([0.0, 1e-12, 1e-8, 1e-3, 1.0, np.pi - 1e-3])
    a, b = _pair_rows(angles)
    t = np.linspace(-0.5, 1.5, len(angles))
    for method in ("screw", "decoupled"):
        f = functools.partial(P.interpolate, method=method)
        # order 2 where the removable singularities are (the screw's log/exp and V series);
        # "decoupled" is jq.slerp (order 2 in test_gradient_contract.py) beside a linear lerp
        _check_grads(f, (a, b, t), order=2 if method == "screw" else 1)
        # at a == b exactly: the pose stays put, d/dt = 0, d/da + d/db = I (finite, exact)
        ja, jb, jt = jax.jit(jax.jacfwd(f, argnums=(0, 1, 2)))(a[0], a[0], 0.3)
        np.testing.assert_allclose(np.asarray(jt), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(ja + jb), np.eye(7), atol=1e-12)


def test_apply_compose_resample_check_grads(x64):
    a, b = _pair_rows(np.array([0.0, 1e-8, 1.0]))
    x = np.array([[1.0, -2.0, 0.5], [0.0, 0.0, 0.0], [3.0, 1.0, -1.0]])
    # rational maps, smooth wherever q ≠ 0 (no removable singularity): first order, both modes
    _check_grads(lambda a, b, x: (P.apply(b, x), P.compose(a, b), P.inverse(b)), (a, b, x), order=1)
    times = np.array([0.0, 1.0, 2.5, 3.0])
    keys = np.concatenate([a[:1], b], 0)  # a stationary first segment: keys 0 and 1 coincide
    query = np.array([0.3, 1.7, 2.9, 3.4])
    # screw only: "decoupled" is the same gather around `interpolate`'s slerp, checked above
    _check_grads(functools.partial(P.resample, method="screw", outside="extrapolate"), (times, keys, query))
