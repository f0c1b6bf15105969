"""slerp, log, exp against mpmath at 50 significant digits.

Tolerances: <= 1e-14 absolute in float64, <= 1e-6 in float32; the oracle is evaluated on the
exact (rounded) inputs the dtype under test receives.
"""

import jax.numpy as jnp
import mpmath as mp
import numpy as np
import pytest

import jaxquat as jq

from helpers import axis_angle_np

mp.mp.dps = 50
ATOL = {np.dtype("float32"): 1e-6, np.dtype("float64"): 1e-14}


def _mpv(x):
    return [mp.mpf(float(c)) for c in np.asarray(x, np.float64)]


def mp_norm(v):
    return mp.sqrt(sum(c * c for c in v))


def mp_slerp(q0, q1, t):
    q0, q1, t = _mpv(q0), _mpv(q1), mp.mpf(float(t))
    if sum(a * b for a, b in zip(q0, q1)) < 0:
        q1 = [-c for c in q1]
    omega = 2 * mp.atan2(mp_norm([a - b for a, b in zip(q0, q1)]), mp_norm([a + b for a, b in zip(q0, q1)]))
    if omega == 0:
        return [(1 - t) * a + t * b for a, b in zip(q0, q1)]
    k0, k1 = mp.sin((1 - t) * omega) / mp.sin(omega), mp.sin(t * omega) / mp.sin(omega)
    return [k0 * a + k1 * b for a, b in zip(q0, q1)]


def mp_log(q):
    w, *v = _mpv(q)
    n = mp_norm(v)
    k = mp.atan2(n, w) / n if n != 0 else 1 / w
    return [mp.log(mp_norm([w, *v]))] + [k * c for c in v]


def mp_exp(p):
    a, *v = _mpv(p)
    n = mp_norm(v)
    k = mp.sin(n) / n if n != 0 else mp.mpf(1)
    return [mp.exp(a) * mp.cos(n)] + [mp.exp(a) * k * c for c in v]


def _check(out, expected, dtype):
    out = np.asarray(out, np.float64)
    err = np.max(np.abs(out - np.array([float(c) for c in expected])))
    assert np.all(np.isfinite(out)) and err <= ATOL[np.dtype(dtype)], err


OMEGAS = [0.0, 1e-12, 1e-8, 1e-5, 0.01, 0.3, 1.5, np.pi - 1e-3, np.pi - 1e-6]


@pytest.mark.parametrize("theta", OMEGAS)
@pytest.mark.parametrize("t", [0.0, 0.3, 0.5, 1.0, -0.5, 1.7])
def test_slerp_against_mpmath(dtype, theta, t):
    q0 = jnp.asarray(axis_angle_np([0.2, -0.7, 0.4], 0.9), dtype)
    d = axis_angle_np([0.5, 0.1, -0.3], theta)
    q1 = jnp.asarray(jq.multiply(jnp.asarray(d, dtype), q0), dtype)
    _check(jq.slerp(q0, q1, jnp.asarray(t, dtype)), mp_slerp(q0, q1, t), dtype)


@pytest.mark.parametrize("theta", OMEGAS + [np.pi])
@pytest.mark.parametrize("scale", [1.0, 0.3, 4.0])
def test_log_against_mpmath(dtype, theta, scale):
    q = jnp.asarray(scale * axis_angle_np([0.5, 0.1, -0.3], theta), dtype)
    _check(jq.log(q), mp_log(q), dtype)


@pytest.mark.parametrize("half", [0.0, 1e-12, 1e-8, 1e-4, 0.05, 0.2, 1.0, 3.0, 7.0])
@pytest.mark.parametrize("a", [0.0, -0.7, 0.4])
def test_exp_against_mpmath(dtype, half, a):
    v = half * np.array([0.6, 0.0, -0.8])
    p = jnp.asarray(np.r_[a, v], dtype)
    _check(jq.exp(p), mp_exp(p), dtype)
