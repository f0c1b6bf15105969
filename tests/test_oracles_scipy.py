"""rotate / multiply / to_matrix / angle / axis-angle against SciPy's Rotation (scalar-last)."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, from_scipy, random_quats, scipy_rotation, tol

rng = np.random.default_rng(0)
Q = random_quats(rng, 64)
P = random_quats(rng, 64)
V = rng.normal(size=(64, 3))


def test_rotate_matches_scipy(dtype):
    out = jq.rotate(jnp.asarray(Q, dtype), jnp.asarray(V, dtype))
    assert out.dtype == dtype
    assert_close(out, scipy_rotation(Q).apply(V), tol(dtype, 4))


def test_rotate_one_quaternion_many_points_matches_scipy(dtype):
    out = jq.rotate(jnp.asarray(Q[0], dtype), jnp.asarray(V, dtype))
    assert_close(out, scipy_rotation(Q[0]).apply(V), tol(dtype, 4))


def test_rotate_is_scale_invariant(dtype):
    out = jq.rotate(jnp.asarray(3.7 * Q, dtype), jnp.asarray(V, dtype))
    assert_close(out, scipy_rotation(Q).apply(V), tol(dtype, 8))


def test_multiply_is_composition_as_in_scipy(dtype):
    # Rotating by a then by b is multiply(b, a); SciPy writes it b * a.
    out = jq.multiply(jnp.asarray(P, dtype), jnp.asarray(Q, dtype))
    assert_quat_close(out, from_scipy(scipy_rotation(P) * scipy_rotation(Q)), tol(dtype, 2))


def test_to_matrix_matches_scipy(dtype):
    assert_close(jq.to_matrix(jnp.asarray(Q, dtype)), scipy_rotation(Q).as_matrix(), tol(dtype, 4))


def test_angle_and_angle_between_match_scipy(dtype):
    assert_close(jq.angle(jnp.asarray(Q, dtype)), scipy_rotation(Q).magnitude(), tol(dtype, 4))
    expected = (scipy_rotation(P) * scipy_rotation(Q).inv()).magnitude()
    assert_close(jq.angle_between(jnp.asarray(Q, dtype), jnp.asarray(P, dtype)), expected, tol(dtype, 8))


def test_axis_angle_round_trip_matches_scipy(dtype):
    axis, theta = jq.to_axis_angle(jnp.asarray(Q, dtype))
    assert_close(axis * theta[..., None], scipy_rotation(Q).as_rotvec(), tol(dtype, 8))
    assert_quat_close(jq.from_axis_angle(axis, theta), Q, tol(dtype, 4))


def test_difference_composes_back(dtype):
    a, b = jnp.asarray(Q, dtype), jnp.asarray(P, dtype)
    d = jq.difference(a, b)
    assert_quat_close(jq.multiply(d, a), b, tol(dtype, 4))
    expected = from_scipy(scipy_rotation(P) * scipy_rotation(Q).inv())
    assert_quat_close(d, expected, tol(dtype, 4))


def test_inverse_is_true_inverse_for_non_unit(dtype):
    q = jnp.asarray(2.5 * Q, dtype)
    assert_close(jq.multiply(q, jq.inverse(q)), np.tile([1.0, 0, 0, 0], (64, 1)), tol(dtype, 4))
    assert_close(jq.multiply(jq.inverse(q), q), np.tile([1.0, 0, 0, 0], (64, 1)), tol(dtype, 4))
    # The misprinted q*/|q| of the design notes is not an inverse for |q| != 1:
    wrong = jq.conjugate(q) / jq.norm(q)[..., None]
    assert not np.allclose(jq.multiply(q, wrong), np.tile([1.0, 0, 0, 0], (64, 1)), atol=0.1)


@pytest.mark.parametrize("theta", [0.0, 1e-8, 1.0, np.pi - 1e-6, np.pi])
def test_from_axis_angle_matches_scipy(dtype, theta):
    axis = np.array([0.3, -0.5, 0.8])
    out = jq.from_axis_angle(jnp.asarray(7 * axis, dtype), jnp.asarray(theta, dtype))
    expected = from_scipy(Rotation.from_rotvec(axis / np.linalg.norm(axis) * theta))
    assert_quat_close(out, expected, tol(dtype, 4))


@pytest.mark.parametrize("case", ["random", "parallel", "antiparallel", "near_antiparallel", "axis_aligned_anti"])
def test_shortest_arc_maps_u_onto_v(dtype, case):
    u = rng.normal(size=(16, 3))
    v = {
        "random": rng.normal(size=(16, 3)),
        "parallel": 2.0 * u,
        "antiparallel": -3.0 * u,
        "near_antiparallel": -u + 1e-6 * rng.normal(size=(16, 3)),
        "axis_aligned_anti": None,
    }[case]
    if case == "axis_aligned_anti":
        u = np.tile([0.0, 0.0, 1.0], (16, 1))
        v = -u
    q = jq.shortest_arc(jnp.asarray(u, dtype), jnp.asarray(v, dtype))
    un, vn = (x / np.linalg.norm(x, axis=-1, keepdims=True) for x in (u, v))
    assert_close(jq.norm(q), np.ones(16), tol(dtype, 4))
    assert_close(jq.rotate(q, jnp.asarray(un, dtype)), vn, 1e-5 if dtype == jnp.float32 else 1e-9)
    # shortest: the rotation angle is the angle between the directions
    expected = np.arccos(np.clip(np.sum(un * vn, -1), -1, 1))
    assert_close(jq.angle(q), expected, 2e-3 if dtype == jnp.float32 else 1e-7)


def test_shortest_arc_gradient_finite_at_parallel(x64):
    import jax

    u = jnp.array([0.3, -0.2, 0.9])
    jac = jax.jacfwd(jq.shortest_arc, argnums=(0, 1))(u, 2.0 * u)
    assert all(np.all(np.isfinite(np.asarray(j))) for j in jac)
    from jax.test_util import check_grads

    check_grads(jq.shortest_arc, (u, 2.0 * u), order=2, modes=("fwd", "rev"), eps=1e-6)
