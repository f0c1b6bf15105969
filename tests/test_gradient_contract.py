"""The gradient contract: first and second derivatives, finite and correct, at every special point.

Special points (θ = rotation angle, or the angle between q0 and q1 for slerp): 0 exactly, 1e-12,
1e-8, just below and just above every switch threshold of `jaxquat._safe` (per dtype), 1e-3,
0.5 and π − 1e-6.  Three independent checks:

1. float64: `jax.test_util.check_grads(order=2, modes=("fwd", "rev"))` against central
   differences (steps kept small near π, where slerp's shortest-arc sign choice and the |w| in
   the angle are genuine discontinuities a large step would straddle);
2. float32: first and second derivatives equal the float64 ones at the same input, which
   catches float32-only branch bugs that a float32 finite difference is too noisy to see;
3. the derivative *at* the singular point equals the limit of derivatives next to it.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import jaxquat as jq

from helpers import axis_angle_np, special_angles

AXIS = np.array([0.3, -0.5, 0.8])
Q0 = axis_angle_np([0.2, 0.9, -0.1], 1.3)


def _quat(theta, dtype):
    return jnp.asarray(axis_angle_np(AXIS, theta), dtype)


def _pair(theta, dtype):
    d = axis_angle_np(AXIS, theta)
    q1 = np.array([d[0] * Q0[0] - d[1:] @ Q0[1:], *(d[0] * Q0[1:] + Q0[0] * d[1:] + np.cross(d[1:], Q0[1:]))])
    return jnp.asarray(Q0, dtype), jnp.asarray(q1, dtype)


# name -> (function, build args from (theta, dtype))
_CASES = {
    "slerp": (jq.slerp, lambda th, dt: (*_pair(th, dt), jnp.asarray(0.3, dt))),
    "slerp_t_outside": (jq.slerp, lambda th, dt: (*_pair(th, dt), jnp.asarray(-0.6, dt))),
    "slerp_algebraic": (
        lambda a, b, t: jq.slerp(a, b, t, method="algebraic"),
        lambda th, dt: (*_pair(th, dt), jnp.asarray(0.7, dt)),
    ),
    "log": (jq.log, lambda th, dt: (_quat(th, dt),)),
    "log_nonunit": (jq.log, lambda th, dt: (2.5 * _quat(th, dt),)),
    "exp": (jq.exp, lambda th, dt: (jnp.asarray(np.r_[0.1, 0.5 * th * AXIS / np.linalg.norm(AXIS)], dt),)),
    "power": (jq.power, lambda th, dt: (_quat(th, dt), jnp.asarray(0.3, dt))),
    "to_rotvec": (jq.to_rotvec, lambda th, dt: (_quat(th, dt),)),
    "from_rotvec": (jq.from_rotvec, lambda th, dt: (jnp.asarray(th * AXIS / np.linalg.norm(AXIS), dt),)),
    "angle_between_squared": (jq.angle_between_squared, lambda th, dt: _pair(th, dt)),
    "angle_squared": (jq.angle_squared, lambda th, dt: (_quat(th, dt),)),
}


CASES = {name: (jax.jit(fn), build) for name, (fn, build) in _CASES.items()}


def _step(theta):
    return 1e-8 if theta > 3.0 else 1e-5


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("theta", special_angles(np.float64))
def test_check_grads_float64(x64, name, theta):
    fn, build = CASES[name]
    args = build(theta, jnp.float64)
    check_grads(fn, args, order=2, modes=("fwd", "rev"), eps=_step(theta), atol=1e-6, rtol=1e-6)


@functools.cache
def _derivative_fn(name):
    fn = _CASES[name][0]

    @jax.jit
    def derivatives(*args):
        n = tuple(range(len(args)))
        jac = jax.jacfwd(fn, argnums=n)(*args)
        hess = jax.jacfwd(jax.jacrev(fn, argnums=n), argnums=n)(*args)
        return jax.tree_util.tree_leaves((fn(*args), jac, hess))

    return derivatives


def _derivatives(name, args):
    return _derivative_fn(name)(*args)


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("theta", special_angles(np.float32))
def test_float32_derivatives_match_float64(name, theta):
    fn, build = CASES[name]
    args32 = build(theta, jnp.float32)
    out32 = _derivatives(name, args32)
    with jax.enable_x64(True):
        args64 = tuple(jnp.asarray(a, jnp.float64) for a in args32)  # the same (rounded) input
        out64 = _derivatives(name, args64)
    for order, (a, b) in enumerate(zip(out32, out64)):
        a, b = np.asarray(a, np.float64), np.asarray(b)
        assert np.all(np.isfinite(a)), (name, theta, order)
        scale = max(1.0, float(np.max(np.abs(b))))
        np.testing.assert_allclose(a, b, atol=2e-4 * scale, err_msg=f"{name} θ={theta} leaf {order}")


@pytest.mark.parametrize("name", CASES)
def test_derivative_at_singularity_is_the_limit(x64, name):
    fn, build = CASES[name]
    at = _derivatives(name, build(0.0, jnp.float64))
    near = _derivatives(name, build(1e-7, jnp.float64))
    for a, b in zip(at, near):
        np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.compiled_rounding
@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-8, 1e-5])
def test_angle_between_gradient_finite_at_and_near_a_equal_b(dtype, theta):
    a, b = _pair(theta, dtype)
    g = jax.grad(jq.angle_between, argnums=(0, 1))(a, b)
    g2 = jax.grad(lambda a, b: jq.angle_between(a, b) ** 2, argnums=(0, 1))(a, b)
    g3 = jax.grad(jq.angle_between_squared, argnums=(0, 1))(a, b)
    for x in (*g, *g2, *g3):
        assert np.all(np.isfinite(np.asarray(x)))
    norm = np.linalg.norm(np.asarray(g[1], np.float64))
    # the angle is a cone (slope 2) at a == b: every gradient is a subgradient of norm <= 2
    assert norm <= 2.0 + 1e-3
    if np.array_equal(np.asarray(a), np.asarray(b)):  # float32 rounds the 1e-8 rotation away: a match
        assert norm == 0  # issue #10: exactly 0 at a bit-identical pair (was the norm-2 slope of rounding)
    elif theta >= 1e-8:
        np.testing.assert_allclose(norm, 2.0, rtol=1e-3)
    # the square is smooth: its gradient 2 θ ∇θ vanishes at a perfect match
    assert np.linalg.norm(np.asarray(g2[1], np.float64)) <= 4.0 * theta * 1.001 + 1e-6
    np.testing.assert_allclose(np.asarray(g3[1], np.float64), np.asarray(g2[1], np.float64), atol=1e-6)


@pytest.mark.compiled_rounding
def test_angle_between_gradient_is_zero_at_exact_identity(dtype):
    e = jq.identity(dtype=dtype)
    g = jax.grad(jq.angle_between, argnums=(0, 1))(e, e)
    np.testing.assert_array_equal(np.asarray(g[0]), 0.0)
    np.testing.assert_array_equal(np.asarray(g[1]), 0.0)
    h = jax.hessian(jq.angle_between_squared, argnums=1)(e, e)
    np.testing.assert_allclose(np.asarray(h, np.float64), np.diag([0.0, 8, 8, 8]), atol=1e-5)


@pytest.mark.parametrize("theta", [1e-3, 0.5, 2.0, np.pi - 1e-3])
def test_angle_between_check_grads_away_from_zero(x64, theta):
    check_grads(jq.angle_between, _pair(theta, jnp.float64), order=2, modes=("fwd", "rev"), eps=1e-7, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("theta", [1e-3, 0.5, 2.0, np.pi - 1e-3])
def test_to_axis_angle_outputs_check_grads(x64, theta):
    # the axis curves like 1/θ near 0, so the central difference needs a looser rtol at 1e-3
    check_grads(jq.to_axis_angle, (_quat(theta, jnp.float64),), order=2, modes=("fwd", "rev"), eps=1e-7, atol=1e-4, rtol=1e-4)


def test_to_axis_angle_gradient_finite_at_identity(dtype):
    jac = jax.jacfwd(jq.to_axis_angle)(jq.identity(dtype=dtype))
    for x in jax.tree_util.tree_leaves(jac):
        assert np.all(np.isfinite(np.asarray(x)))


def test_slerp_gradient_in_t_at_equal_endpoints_is_zero(dtype):
    q = _quat(0.7, dtype)
    g = jax.jacfwd(jq.slerp, argnums=2)(q, q, jnp.asarray(0.4, dtype))
    np.testing.assert_allclose(np.asarray(g, np.float64), 0.0, atol=1e-6)
    # and d/dq1 at q0 == q1 is t * I (the limit of the lerp weights)
    j1 = jax.jacfwd(jq.slerp, argnums=1)(q, q, jnp.asarray(0.4, dtype))
    j0 = jax.jacfwd(jq.slerp, argnums=0)(q, q, jnp.asarray(0.4, dtype))
    np.testing.assert_allclose(np.asarray(j0 + j1, np.float64), np.eye(4), atol=1e-5)


def test_exp_hessian_at_zero_matches_series():
    # exp(v)_w = cos|v|: Hessian -I at 0.  jnp.sinc-style formulas get such values wrong.
    h = jax.hessian(lambda v: jq.exp(jnp.concatenate([jnp.zeros(1), v]))[0])(jnp.zeros(3))
    np.testing.assert_allclose(np.asarray(h), -np.eye(3), atol=1e-6)
    # and sinc part: d²/dv² of sin|v|/|v| * v_x ... third-order term: Hessian of x-component is 0 at 0
    h1 = jax.hessian(lambda v: jq.exp(jnp.concatenate([jnp.zeros(1), v]))[1])(jnp.zeros(3))
    np.testing.assert_allclose(np.asarray(h1), 0.0, atol=1e-6)
