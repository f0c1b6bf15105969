"""6D (Gram–Schmidt) and 9D (nearest rotation) representations: NumPy/SciPy oracles, round
trips, and finite, correct gradients — in particular at repeated singular values, where autodiff
through `svd` is NaN."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, from_scipy, random_quats, scipy_rotation


def _gram_schmidt_np(x):
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, -1, keepdims=True) * b1
    b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def _nearest_rotation_np(m):
    """The SVD oracle: U diag(1, 1, det(U Vᵀ)) Vᵀ."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ (np.concatenate([np.ones(m.shape[:-2] + (2,)), d[..., None]], -1)[..., :, None] * vt)


def test_6d_round_trip_and_layout_match_scipy(x64):
    q = random_quats(np.random.default_rng(0), 300)
    m = scipy_rotation(q).as_matrix()
    x = jq.to_6d(q)
    assert_close(x, np.concatenate([m[..., :, 0], m[..., :, 1]], -1), atol=1e-14)  # columns, Zhou et al.
    assert_quat_close(jq.from_6d(x), q, atol=1e-14)
    assert_close(jq.matrix_from_6d(x), m, atol=1e-14)
    assert_close(jq.matrix_to_6d(m), x, atol=1e-15)


def test_6d_of_arbitrary_vectors_is_gram_schmidt(dtype):
    x = np.random.default_rng(1).normal(size=(500, 6))
    r = jq.matrix_from_6d(jnp.asarray(x, dtype))
    assert r.dtype == dtype
    tol = 1e-5 if dtype == jnp.float32 else 1e-13
    assert_close(r, _gram_schmidt_np(x), atol=tol)
    assert_close(np.linalg.det(np.asarray(r, np.float64)), np.ones(500), atol=tol)
    assert_quat_close(jq.from_6d(jnp.asarray(x, dtype)), from_scipy(Rotation.from_matrix(_gram_schmidt_np(x))), atol=10 * tol)


def test_9d_is_the_nearest_rotation(dtype):
    m = np.random.default_rng(2).normal(size=(500, 3, 3))
    m[:10] = -m[:10]  # some with det < 0: the projection must still be a rotation
    r = jq.matrix_from_9d(jnp.asarray(m.reshape(500, 9), dtype))
    assert r.dtype == dtype
    tol = 1e-4 if dtype == jnp.float32 else 1e-11
    assert_close(r, _nearest_rotation_np(m), atol=tol)
    assert_close(np.linalg.det(np.asarray(r, np.float64)), np.ones(500), atol=tol)


def test_9d_round_trip_and_scale_invariance(x64):
    q = random_quats(np.random.default_rng(3), 200)
    x = jq.to_9d(q)
    assert_close(x, scipy_rotation(q).as_matrix().reshape(200, 9), atol=1e-15)
    assert_quat_close(jq.from_9d(x), q, atol=1e-14)
    assert_quat_close(jq.from_9d(7.5 * x), q, atol=1e-14)


_REPEATED = {
    "identity": np.eye(3),
    "2I": 2 * np.eye(3),
    "rotation": scipy_rotation(random_quats(np.random.default_rng(4), 1)[0]).as_matrix(),
    "diag(3,1,1)": np.diag([3.0, 1.0, 1.0]),
    "generic": np.random.default_rng(5).normal(size=(3, 3)),
}


@pytest.mark.parametrize("name", _REPEATED)
def test_9d_gradients_at_repeated_singular_values(name, x64):
    """check_grads (order 2, both modes) of the projection; `svd`'s own derivative is NaN at the
    first four, which have repeated singular values."""
    x = jnp.asarray(_REPEATED[name].reshape(9))
    check_grads(jax.jit(jq.matrix_from_9d), (x,), order=2, modes=("fwd", "rev"), eps=1e-6)
    g = jax.jacrev(jq.from_9d)(x)
    assert np.all(np.isfinite(g))


def test_svd_derivative_is_nan_where_from_9d_is_finite(x64):
    """The trap the 9D projection avoids (so the test above tests something)."""
    def svd_projection(x):
        u, _, vt = jnp.linalg.svd(x.reshape(3, 3))
        return (u @ vt).reshape(9)

    x = jnp.eye(3).reshape(9)
    assert not np.all(np.isfinite(jax.jacrev(svd_projection)(x)))
    assert np.all(np.isfinite(jax.jacrev(jq.matrix_from_9d)(x)))


def test_9d_derivative_matches_the_procrustes_formula(x64):
    """At M = R₀ S with S symmetric positive definite, the projection's derivative is
    dR = R₀ Ω with Ω skew, (Ω S + S Ω) = R₀ᵀ dM − dMᵀ R₀ (polar decomposition): an independent
    oracle for the eigenvector rule."""
    rng = np.random.default_rng(6)
    r0 = scipy_rotation(random_quats(rng, 1)[0]).as_matrix()
    s = np.diag([2.0, 2.0, 0.5])  # repeated singular values
    dm = rng.normal(size=(3, 3))
    rhs = r0.T @ dm - dm.T @ r0
    # solve the Sylvester equation Ω S + S Ω = rhs for skew Ω: Ωᵢⱼ (sᵢ + sⱼ) = rhsᵢⱼ (S diagonal)
    d = np.diag(s)
    omega = rhs / (d[:, None] + d[None, :])
    expected = r0 @ omega
    _, got = jax.jvp(jq.matrix_from_9d, (jnp.asarray((r0 @ s).reshape(9)),), (jnp.asarray(dm.reshape(9)),))
    assert_close(got.reshape(3, 3), expected, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_6d_check_grads(seed, x64):
    x = jnp.asarray(np.random.default_rng(seed).normal(size=6))
    check_grads(jax.jit(jq.matrix_from_6d), (x,), order=2, modes=("fwd", "rev"), eps=1e-6)
    check_grads(jax.jit(jq.from_6d), (x,), order=2, modes=("fwd", "rev"), eps=1e-6)


@pytest.mark.parametrize(
    "fn, bad",
    [("from_6d", (5,)), ("matrix_from_6d", (3, 3)), ("matrix_to_6d", (3, 2)), ("from_9d", (3, 3)), ("matrix_from_9d", (8,))],
)
def test_bad_shapes_raise(fn, bad):
    with pytest.raises(ValueError, match=rf"jaxquat\.{fn}: .*{bad}".replace("(", r"\(").replace(")", r"\)")):
        getattr(jq, fn)(jnp.zeros(bad))
