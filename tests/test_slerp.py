"""slerp: endpoints, constant speed, symmetry, both forms, extrapolation, shortest arc."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

import jaxquat as jq

from helpers import assert_close, assert_quat_close, from_scipy, quat_pairs, random_quats, tol

f64 = jnp.float64


@given(quat_pairs())
def test_endpoints(x64, pair):
    q0, q1 = jnp.asarray(pair[0], f64), jnp.asarray(pair[1], f64)
    assert_close(jq.slerp(q0, q1, 0.0), q0, 1e-14)
    assert_quat_close(jq.slerp(q0, q1, 1.0), q1, 1e-13)


@given(quat_pairs(), st.floats(-1.5, 2.5))
def test_reversal_symmetry(x64, pair, t):
    q0, q1 = jnp.asarray(pair[0], f64), jnp.asarray(pair[1], f64)
    assert_quat_close(jq.slerp(q0, q1, t), jq.slerp(q1, q0, 1.0 - t), 1e-12)


@given(quat_pairs(), st.floats(-1.0, 2.0))
def test_algebraic_form_equals_geometric_form(x64, pair, t):
    q0, q1 = jnp.asarray(pair[0], f64), jnp.asarray(pair[1], f64)
    geometric = jq.slerp(q0, q1, t)
    algebraic = jq.slerp(q0, q1, t, method="algebraic")
    assert_close(algebraic, geometric, 1e-12)
    # and the API contract spelled out: (q1' q0^-1)^t q0 with q1' on q0's hemisphere
    q1s = jnp.where(jq.dot(q0, q1) < 0, -q1, q1)
    assert_close(jq.multiply(jq.power(jq.difference(q0, q1s), t), q0), geometric, 1e-12)


def test_misprinted_algebraic_form_is_wrong(x64):
    q0 = jq.from_axis_angle(jnp.array([0.0, 0, 1], f64), 0.3)
    q1 = jq.from_axis_angle(jnp.array([1.0, 1, 0], f64), 1.1)
    misprint = jq.multiply(jq.power(jq.multiply(q0, jq.inverse(q1)), 1.0), q0)
    assert float(jq.angle_between(misprint, q1)) > 0.1  # it does not reach q1 at t = 1
    assert float(jq.angle_between(jq.slerp(q0, q1, 1.0), q1)) < 1e-12


@given(quat_pairs())
def test_constant_angular_speed(x64, pair):
    q0, q1 = jnp.asarray(pair[0], f64), jnp.asarray(pair[1], f64)
    t = jnp.linspace(0.0, 1.0, 9, dtype=f64)
    path = jq.slerp(q0, q1, t)
    steps = jq.angle_between(path[:-1], path[1:])
    total = jq.angle_between(q0, q1)
    assert_close(steps, jnp.full(8, total / 8), 1e-9)


def test_extrapolation_stays_on_great_circle(x64):
    q0 = jq.from_axis_angle(jnp.array([0.0, 0, 1], f64), 0.0)
    q1 = jq.from_axis_angle(jnp.array([0.0, 0, 1], f64), 0.4)
    for t in (-1.0, 2.0, 3.5):
        assert_quat_close(jq.slerp(q0, q1, t), jq.from_axis_angle(jnp.array([0.0, 0, 1], f64), 0.4 * t), 1e-14)


def test_shortest_arc_for_antipodal_input(x64):
    q0 = jq.identity(dtype=f64)
    q1 = -jq.from_axis_angle(jnp.array([1.0, 0, 0], f64), 0.2)  # same orientation as +q1
    mid = jq.slerp(q0, q1, 0.5)
    assert_close(jq.angle(mid), 0.1, 1e-14)
    assert_close(jq.norm(mid), 1.0, 1e-15)


def test_matches_scipy_slerp(dtype):
    rng = np.random.default_rng(1)
    q = random_quats(rng, 2)
    t = np.linspace(0, 1, 11)
    expected = from_scipy(Slerp([0, 1], Rotation.from_quat(q[:, [1, 2, 3, 0]]))(t))
    out = jq.slerp(jnp.asarray(q[0], dtype), jnp.asarray(q[1], dtype), jnp.asarray(t, dtype))
    assert out.dtype == dtype
    assert_quat_close(out, expected, tol(dtype, 8))


def test_broadcasting_of_t_and_batch(dtype):
    rng = np.random.default_rng(2)
    q0 = jnp.asarray(random_quats(rng, 5), dtype)
    q1 = jnp.asarray(random_quats(rng, 5), dtype)
    t = jnp.linspace(0, 1, 3, dtype=dtype)[:, None]  # (3, 1) against batch (5,)
    out = jq.slerp(q0, q1, t)
    assert out.shape == (3, 5, 4)
    loop = jax.vmap(lambda tt: jax.vmap(jq.slerp, (0, 0, None))(q0, q1, tt[0]))(t)
    assert_close(out, loop, tol(dtype, 4))


def test_unknown_method_raises():
    with pytest.raises(ValueError, match="slerp.*method"):
        jq.slerp(jq.identity(), jq.identity(), 0.5, method="nlerp")
