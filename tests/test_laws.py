"""Algebraic laws as hypothesis properties, biased to θ near 0 and π and antipodal pairs."""

import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import jaxquat as jq

from helpers import assert_close, assert_quat_close, quat_pairs, unit_quats

f64 = jnp.float64
ATOL = 1e-12


def _q(x):
    return jnp.asarray(x, f64)


@given(unit_quats(), unit_quats(), unit_quats())
def test_associativity(x64, a, b, c):
    a, b, c = _q(a), _q(b), _q(c)
    assert_close(jq.multiply(jq.multiply(a, b), c), jq.multiply(a, jq.multiply(b, c)), ATOL)


@given(st.floats(0.1, 3), st.floats(0.1, 3), unit_quats(), unit_quats())
def test_norm_is_multiplicative(x64, sa, sb, a, b):
    a, b = _q(sa * a), _q(sb * b)
    assert_close(jq.norm(jq.multiply(a, b)), jq.norm(a) * jq.norm(b), ATOL, 1e-14)


@given(st.floats(0.1, 3), st.floats(0.1, 3), unit_quats(), unit_quats())
def test_inverse_of_product(x64, sa, sb, a, b):
    a, b = _q(sa * a), _q(sb * b)
    lhs = jq.inverse(jq.multiply(a, b))
    assert_close(lhs, jq.multiply(jq.inverse(b), jq.inverse(a)), ATOL, 1e-13)


@given(unit_quats(), st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_rotate_sign_invariant(x64, q, p):
    q, p = _q(q), _q(p)
    assert_close(jq.rotate(q, p), jq.rotate(-q, p), 1e-12)
    assert_close(jq.norm(jnp.concatenate([jnp.zeros(1, f64), jq.rotate(q, p)])), np.linalg.norm(p), 1e-12)


@given(unit_quats(), unit_quats(), st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_rotate_composition(x64, a, b, p):
    a, b, p = _q(a), _q(b), _q(p)
    assert_close(jq.rotate(b, jq.rotate(a, p)), jq.rotate(jq.multiply(b, a), p), 1e-12)


@given(st.floats(0.01, 10), unit_quats())
def test_exp_log_round_trip(x64, scale, q):
    q = _q(scale * q)
    assert_close(jq.exp(jq.log(q)), q, 1e-13 * max(scale, 1.0))


@given(unit_quats())
def test_power_two_is_square(x64, q):
    q = _q(q)
    assert_close(jq.power(q, 2.0), jq.multiply(q, q), 1e-12)
    assert_close(jq.power(q, -1.0), jq.conjugate(q), 1e-12)
    assert_close(jq.power(q, 0.0), jq.identity(dtype=f64), 1e-14)


@given(quat_pairs())
def test_difference_law(x64, pair):
    a, b = _q(pair[0]), _q(pair[1])
    assert_quat_close(jq.multiply(jq.difference(a, b), a), b, 1e-12)


@given(quat_pairs())
def test_angle_between_symmetric_and_sign_invariant(x64, pair):
    a, b = _q(pair[0]), _q(pair[1])
    d = jq.angle_between(a, b)
    assert 0.0 <= float(d) <= np.pi
    assert_close(jq.angle_between(b, a), d, 1e-12)
    assert_close(jq.angle_between(-a, b), d, 1e-12)


@given(unit_quats())
def test_canonicalize(x64, q):
    c = jq.canonicalize(_q(q))
    assert float(c[0]) >= 0.0
    assert_quat_close(c, q, 0.0)
    assert_close(jq.canonicalize(-c), c, 0.0)
