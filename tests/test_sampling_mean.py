"""Uniform sampling (statistical tests) and the chordal mean (SciPy oracle, gradients)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy import stats

import jaxquat as jq

from helpers import assert_close, assert_quat_close, axis_angle_np, from_scipy, random_quats, scipy_rotation, tol


def test_random_is_haar_uniform(dtype):
    q = np.asarray(jq.random(jax.random.key(0), (200_000,), dtype), np.float64)
    assert q.shape == (200_000, 4) and q.dtype == np.float64
    assert_close(np.linalg.norm(q, axis=-1), np.ones(len(q)), 1e-6)
    # second moment of the uniform distribution on S³ (sign-invariant): E[q qᵀ] = I/4
    assert_close(q.T @ q / len(q), np.eye(4) / 4, 5e-3)
    # rotation angles have density (1 − cos θ)/π, CDF (θ − sin θ)/π
    theta = 2 * np.arctan2(np.linalg.norm(q[:, 1:], axis=-1), np.abs(q[:, 0]))
    ks = stats.kstest(theta, lambda x: (x - np.sin(x)) / np.pi)
    assert ks.pvalue > 1e-3, ks
    # and the axis is uniform on S²: each component of the axis is uniform on [-1, 1]
    axis = q[:, 1:] / np.linalg.norm(q[:, 1:], axis=-1, keepdims=True)
    assert stats.kstest(axis[:, 2], "uniform", args=(-1, 2)).pvalue > 1e-3


def test_random_rejects_a_wrong_distribution():
    """The same statistics must fail for a non-uniform sampler (the test has power)."""
    q = np.asarray(jq.random(jax.random.key(1), (200_000,), jnp.float32), np.float64)
    biased = q + np.array([0.3, 0, 0, 0])
    biased /= np.linalg.norm(biased, axis=-1, keepdims=True)
    theta = 2 * np.arctan2(np.linalg.norm(biased[:, 1:], axis=-1), np.abs(biased[:, 0]))
    assert stats.kstest(theta, lambda x: (x - np.sin(x)) / np.pi).pvalue < 1e-6


def test_random_shape_and_keys():
    a = jq.random(jax.random.key(0), (3, 5))
    assert a.shape == (3, 5, 4)
    assert not np.allclose(a, jq.random(jax.random.key(1), (3, 5)))


def test_mean_matches_scipy(dtype):
    rng = np.random.default_rng(0)
    center = random_quats(rng, 1)[0]
    offsets = axis_angle_np(rng.normal(size=(50, 3)), rng.uniform(0, 1.0, 50))
    qs = np.array(jq.multiply(jnp.asarray(offsets), jnp.asarray(center)), np.float64)
    qs *= np.where(rng.random(50) < 0.5, -1, 1)[:, None]  # sign-invariant
    w = rng.random(50)
    out = jq.mean(jnp.asarray(qs, dtype), jnp.asarray(w, dtype))
    ref = from_scipy(scipy_rotation(qs).mean(weights=w))
    assert_quat_close(out, ref, tol(dtype, 50) if dtype == jnp.float64 else 1e-5)
    assert float(out[0]) >= 0


def test_mean_batched_and_weights_ignore_points(dtype):
    rng = np.random.default_rng(1)
    qs = jnp.asarray(random_quats(rng, 3 * 8).reshape(3, 8, 4), dtype)
    w = jnp.asarray(rng.random((3, 8)), dtype).at[:, -2:].set(0.0)
    out = jq.mean(qs, w)
    assert out.shape == (3, 4)
    assert_quat_close(out, jq.mean(qs[:, :-2], w[:, :-2]), 1e-5 if dtype == jnp.float32 else 1e-12)
    assert_close(out, jax.vmap(jq.mean)(qs, w), 1e-5 if dtype == jnp.float32 else 1e-12)


def test_mean_gradient_finite_with_repeated_lower_eigenvalues(x64):
    # 4 rotations symmetric about the identity: A = diag(λ, μ, μ, μ)-like, lower eigenvalues repeat
    z = 0.3
    qs = jnp.asarray(axis_angle_np(np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]), z))
    a = jnp.einsum("mi,mj->ij", qs, qs)
    assert np.allclose(np.linalg.eigvalsh(np.asarray(a))[:3], np.linalg.eigvalsh(np.asarray(a))[0])
    jac = jax.jacfwd(jq.mean)(qs)
    assert np.all(np.isfinite(np.asarray(jac)))
    check_grads(jq.mean, (qs,), order=2, modes=("fwd", "rev"), eps=1e-6)


def test_mean_gradient_matches_finite_differences(x64):
    rng = np.random.default_rng(2)
    qs = jnp.asarray(np.asarray(jq.multiply(jnp.asarray(axis_angle_np(rng.normal(size=(7, 3)), rng.uniform(0, 0.8, 7))), jnp.asarray(random_quats(rng, 1)[0]))))
    w = jnp.asarray(rng.random(7))
    check_grads(jq.mean, (qs, w), order=2, modes=("fwd", "rev"), eps=1e-6)


def test_mean_shape_errors():
    with pytest.raises(ValueError, match=r"jaxquat\.mean: `q` must have shape \(\.\.\., M, 4\)"):
        jq.mean(jnp.ones(4))
    with pytest.raises(ValueError, match="jaxquat.mean: batch shapes"):
        jq.mean(jnp.ones((5, 4)), jnp.ones(3))
