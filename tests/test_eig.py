"""The cyclic Jacobi eigen-solver behind every top eigenpair (Horn's fit, Markley's mean, the 9D
projection), against NumPy's LAPACK `eigh`."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxquat._eig import _spd_solve, jacobi_eigh, top_eigh


def _spectra(rng, batch):
    q, _ = np.linalg.qr(rng.normal(size=batch + (4, 4)))
    conj = lambda d: q @ (d[..., None] * np.swapaxes(q, -1, -2))  # noqa: E731
    a = rng.normal(size=batch + (4, 4))
    return {
        "random": a + np.swapaxes(a, -1, -2),
        "clustered": conj(np.stack([np.ones(batch), 1 + 1e-7 * rng.random(batch), -np.ones(batch), np.zeros(batch)], -1)),
        "repeated pairs": conj(np.stack([np.ones(batch), np.ones(batch), -np.ones(batch), -np.ones(batch)], -1)),
        "badly scaled": conj(10.0 ** rng.uniform(-6, 6, batch + (4,)) * np.sign(rng.normal(size=batch + (4,)))),
        "diagonal": np.broadcast_to(np.diag([3.0, -1.0, 2.0, 0.5]), batch + (4, 4)),
        "zero": np.zeros(batch + (4, 4)),
    }


@pytest.mark.parametrize("batch", [(), (500,), (3, 7)])
def test_jacobi_matches_lapack(dtype, batch):
    eps = float(jnp.finfo(dtype).eps)
    for name, a in _spectra(np.random.default_rng(0), batch).items():
        w, v = jacobi_eigh(jnp.asarray(a, dtype))
        assert w.shape == batch + (4,) and v.shape == batch + (4, 4), name
        w, v = np.asarray(w, np.float64), np.asarray(v, np.float64)
        scale = np.maximum(np.max(np.abs(a), axis=(-1, -2)), np.finfo(np.float64).tiny)
        expected = np.linalg.eigvalsh(a)
        assert np.all(np.abs(np.sort(w, -1) - expected) <= 20 * eps * scale[..., None]), name
        residual = np.max(np.abs(a @ v - v * w[..., None, :]), axis=(-1, -2))
        assert np.all(residual <= 100 * eps * scale), (name, np.max(residual / scale) / eps)
        assert np.allclose(np.swapaxes(v, -1, -2) @ v, np.eye(4), atol=20 * eps), name


def test_top_eigenpair_and_gap(dtype):
    a = _spectra(np.random.default_rng(1), (200,))["random"]
    lam, v, gap = top_eigh(jnp.asarray(a, dtype))
    expected = np.linalg.eigvalsh(a)
    eps = float(jnp.finfo(dtype).eps)
    scale = np.max(np.abs(a), axis=(-1, -2))
    assert np.all(np.abs(np.asarray(lam) - expected[:, -1]) <= 20 * eps * scale)
    assert np.all(np.abs(np.asarray(gap) - (expected[:, -1] - expected[:, -2])) <= 40 * eps * scale)
    top = np.linalg.eigh(a)[1][..., -1]
    assert np.all(np.abs(np.abs(np.sum(np.asarray(v, np.float64) * top, -1)) - 1) <= 1e3 * eps)  # sign free


@pytest.mark.parametrize("condition", [1.0, 1e3, 1e6])
def test_spd_solve_matches_lapack(dtype, condition):
    # The top-eigenpair derivative solves (λI − A + vvᵀ) x = r: positive definite, with condition
    # number λ₁/(λ₁ − λ₂) — large when the top gap is small.
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.normal(size=(300, 4, 4)))
    d = np.geomspace(1.0, 1.0 / condition, 4) * rng.uniform(0.5, 2.0, (300, 1))
    b = q @ (d[..., None] * np.swapaxes(q, -1, -2))
    r = rng.normal(size=(300, 4))
    x = np.asarray(_spd_solve(jnp.asarray(b, dtype), jnp.asarray(r, dtype)), np.float64)
    expected = np.linalg.solve(b, r[..., None])[..., 0]
    eps = float(jnp.finfo(dtype).eps)
    err = np.linalg.norm(x - expected, axis=-1) / np.linalg.norm(expected, axis=-1)
    assert np.all(err <= 50 * eps * condition), np.max(err) / (eps * condition)


@pytest.mark.parametrize("n", [3, 4])
def test_no_negative_curvature_matches_the_eigenvalues(n):
    # True for positive semi-definite matrices up to rounding (singular ones and 0 included), False
    # with an eigenvalue clearly below 0 (`fit`'s test that a solver did not stop at a saddle)
    from jaxquat._eig import no_negative_curvature

    rng = np.random.default_rng(30 + n)
    basis = np.linalg.qr(rng.normal(size=(200, n, n)))[0]
    lam = rng.uniform(0.1, 10.0, size=(200, n))
    lam[50:100, 0] = 0.0  # singular
    rest = np.linalg.norm(lam[:, 1:], axis=-1)
    lam[100:150, 0] = -1e-9 * rest[100:150]  # negative at rounding level
    lam[150:, 0] = -rng.uniform(1e-2, 1.0, size=50) * rest[150:]  # indefinite, far above float32 rounding
    a = np.einsum("bij,bj,bkj->bik", basis, lam, basis)
    got = np.asarray(no_negative_curvature(jnp.asarray(a)))
    expected = np.linalg.eigvalsh(a)[:, 0] >= -1e-6 * np.linalg.norm(a, axis=(-2, -1))
    assert expected[:150].all() and not expected[150:].any()
    np.testing.assert_array_equal(got, expected)
    for scale in (1e-30, 1e30):  # float32: no squared entries to underflow or overflow
        np.testing.assert_array_equal(np.asarray(no_negative_curvature(jnp.asarray(scale * a, jnp.float32))), expected)
    assert bool(no_negative_curvature(jnp.zeros((n, n)))) and not bool(no_negative_curvature(jnp.full((n, n), jnp.nan)))
