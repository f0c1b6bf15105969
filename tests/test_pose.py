"""`jaxquat.pose`: rigid poses against SciPy's `RigidTransform` (NumPy, float64), group laws over
broadcast batch shapes, dtypes, jit/vmap, and the shape errors."""

import numpy as np
import jax
import jax.numpy as jnp
import pytest
from scipy.spatial.transform import RigidTransform, Rotation

import jaxquat as jq
from helpers import assert_close, assert_quat_close, random_quats

P = jq.pose


def _poses(rng, n, scale=2.0):
    return np.concatenate([random_quats(rng, n), scale * rng.normal(size=(n, 3))], -1)


def _scipy(T):
    T = np.asarray(T, np.float64)
    rot = Rotation.from_quat(np.concatenate([T[..., 1:4], T[..., :1]], -1))
    return RigidTransform.from_components(T[..., 4:], rot)


def _from_scipy(rt):
    xyzw = rt.rotation.as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3], rt.translation], -1)


def _assert_pose_close(actual, expected, atol):
    """Same rigid motion: q up to sign, translations equal."""
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    assert_quat_close(actual[..., :4], expected[..., :4], atol)
    assert_close(actual[..., 4:], expected[..., 4:], atol)


RNG = np.random.default_rng(0)
A, B, X = _poses(RNG, 50), _poses(RNG, 50), RNG.normal(size=(50, 3))


def test_algebra_matches_scipy(x64):
    a, b = _scipy(A), _scipy(B)
    _assert_pose_close(P.compose(B, A), _from_scipy(b * a), 1e-13)
    _assert_pose_close(P.inverse(A), _from_scipy(a.inv()), 1e-13)
    _assert_pose_close(P.difference(A, B), _from_scipy(b * a.inv()), 1e-13)
    assert_close(P.apply(A, X), a.apply(X), 1e-13)
    assert_close(P.apply(A[0], X), a[0].apply(X), 1e-13)  # the one-pose fast path
    assert_close(P.to_matrix(A), a.as_matrix(), 1e-14)
    _assert_pose_close(P.from_matrix(a.as_matrix()), A, 1e-14)
    _assert_pose_close(P.from_matrix(a.as_matrix()[..., :3, :]), A, 1e-14)  # (3, 4) blocks too
    assert np.all(np.asarray(P.from_matrix(a.as_matrix()))[:, 0] >= 0)  # canonical sign


def test_from_matrix_near_half_turn(x64):
    rot = Rotation.from_rotvec(np.array([[np.pi, 0, 0], [0, np.pi - 1e-9, 0], [1.0, 2.0, 2.0]]) * [[1], [1], [np.pi / 3]])
    rt = RigidTransform.from_components(RNG.normal(size=(3, 3)), rot)
    _assert_pose_close(P.from_matrix(rt.as_matrix()), _from_scipy(rt), 1e-12)


def test_group_laws_broadcast(dtype):
    """Identity, inverse, associativity and the action law over broadcast batch shapes."""
    tol = 5e-6 if dtype == jnp.float32 else 1e-13
    rng = np.random.default_rng(1)
    a = jnp.asarray(_poses(rng, 4).reshape(4, 1, 7), dtype)
    b = jnp.asarray(_poses(rng, 3).reshape(1, 3, 7), dtype)
    c = jnp.asarray(_poses(rng, 1)[0], dtype)
    x = jnp.asarray(rng.normal(size=(3, 3)), dtype)
    e = P.identity((4, 3), dtype)
    ab = P.compose(a, b)
    assert ab.shape == (4, 3, 7) and ab.dtype == dtype
    _assert_pose_close(P.compose(P.compose(c, a), b), P.compose(c, P.compose(a, b)), tol)
    _assert_pose_close(P.compose(ab, P.inverse(ab)), e, tol)
    _assert_pose_close(P.compose(P.inverse(ab), ab), e, tol)
    _assert_pose_close(P.compose(e, ab), ab, tol)
    _assert_pose_close(P.compose(P.difference(a, b), a), jnp.broadcast_to(b, (4, 3, 7)), tol)
    assert_close(P.apply(ab, x), P.apply(a, P.apply(b, x)), 4 * tol)
    for f in (P.apply(ab, x), P.inverse(a), P.difference(a, b), P.to_matrix(a), P.from_matrix(P.to_matrix(a))):
        assert f.dtype == dtype


def test_non_unit_quaternion_policy(x64):
    """apply/to_matrix use normalize(q); inverse is the true inverse (compose(T, T⁻¹) = identity)."""
    T = A[:5] * np.concatenate([np.full((5, 4), 3.0), np.ones((5, 3))], -1)
    assert_close(P.apply(T, X[:5]), P.apply(A[:5], X[:5]), 1e-13)
    assert_close(P.to_matrix(T), P.to_matrix(A[:5]), 1e-13)
    assert_close(P.compose(T, P.inverse(T)), P.identity(5), 1e-13)


def test_difference_is_exact_at_a_match_under_jit(dtype):
    """Computed from differences: exactly the identity for identical inputs, whatever XLA fuses."""
    T = jnp.asarray(_poses(np.random.default_rng(2), 1000), dtype)
    d = jax.jit(P.difference)(T, T)
    assert np.array_equal(np.asarray(d), np.asarray(P.identity(1000, dtype)))


def test_parts_identity_random(dtype):
    q, t = P.to_parts(P.from_parts(jq.identity(dtype=dtype), jnp.ones((5, 3), dtype)))
    assert q.shape == (5, 4) and t.shape == (5, 3) and q.dtype == dtype
    assert P.identity(3, dtype).shape == (3, 7) and P.identity((2, 1)).shape == (2, 1, 7)
    T = P.random(jax.random.key(0), (2000,), dtype, translation_scale=3.0)
    assert T.dtype == dtype and T.shape == (2000, 7)
    assert_close(jq.norm(T[:, :4]), np.ones(2000), 1e-6)
    assert abs(float(jnp.std(T[:, 4:])) - 3.0) < 0.15


def test_jit_vmap_consistency():
    T, U = jnp.asarray(A, jnp.float32), jnp.asarray(B, jnp.float32)
    x = jnp.asarray(X, jnp.float32)
    for f, args in [(P.compose, (T, U)), (P.apply, (T, x)), (P.inverse, (T,)), (P.to_matrix, (T,)),
                    (P.difference, (T, U))]:
        assert_close(jax.jit(f)(*args), f(*args), 1e-6)
        assert_close(jax.vmap(f)(*args), f(*args), 1e-6)


@pytest.mark.parametrize(
    "call, fn, arg, shape",
    [
        (lambda: P.compose(jnp.zeros(7), jnp.zeros(6)), "pose.compose", "a", "(6,)"),
        (lambda: P.apply(jnp.zeros((2, 7)), jnp.zeros((2, 4))), "pose.apply", "p", "(2, 4)"),
        (lambda: P.apply(jnp.zeros(4), jnp.zeros((5, 3))), "pose.apply", "T", "(4,)"),
        (lambda: P.inverse(jnp.zeros((3, 4))), "pose.inverse", "T", "(3, 4)"),
        (lambda: P.from_matrix(jnp.zeros((3, 3))), "pose.from_matrix", "m", "(3, 3)"),
        (lambda: P.from_parts(jnp.zeros(4), jnp.zeros(4)), "pose.from_parts", "t", "(4,)"),
        (lambda: P.to_matrix(jnp.zeros(8)), "pose.to_matrix", "T", "(8,)"),
        (lambda: P.compose(jnp.zeros((2, 7)), jnp.zeros((3, 7))), "pose.compose", "a", "(3,)"),
    ],
)
def test_bad_shapes(call, fn, arg, shape):
    with pytest.raises(ValueError, match=rf"jaxquat\.{fn}.*`{arg}`.*{shape}".replace("(", r"\(").replace(")", r"\)")):
        call()


def test_exp_log_match_scipy(x64):
    rng = np.random.default_rng(3)
    xi = np.concatenate([rng.normal(size=(40, 3)), 3 * rng.normal(size=(40, 3))], -1)
    xi[:5, :3] *= [[0.0], [1e-12], [1e-8], [1e-4], [1e-2]]
    xi[5:10, :3] *= (np.pi - np.array([1e-9, 1e-6, 1e-3, 0.1, 0.5]))[:, None] / np.linalg.norm(xi[5:10, :3], axis=-1, keepdims=True)
    _assert_pose_close(P.exp(xi), _from_scipy(RigidTransform.from_exp_coords(xi)), 1e-13)
    T = _from_scipy(RigidTransform.from_exp_coords(xi))
    assert_close(P.log(T), RigidTransform.from_exp_coords(xi).as_exp_coords(), 1e-9)
    short = np.linalg.norm(xi[:, :3], axis=-1) < np.pi  # longer rotation vectors wrap to [0, π]
    assert_close(P.log(T)[short], xi[short], 1e-9)
    neg = T * np.r_[-np.ones(4), np.ones(3)]
    assert np.array_equal(np.asarray(P.log(neg)), np.asarray(P.log(T)))  # q and −q: same twist
    assert_close(P.log(T * np.r_[2.5 * np.ones(4), np.ones(3)]), P.log(T), 1e-12)  # scale-invariant
