"""Robust losses ρ(e) of the squared residual e = ‖r‖², with scale c.

All satisfy ρ(e) ≈ e for e ≪ c², so the scale is the residual size at which a point starts to
count less. IRLS weights are ρ'(e); least-squares solvers get rescaled residuals
`r · sqrt(ρ(e)/e)`, whose squares sum to Σ ρ(eᵢ) exactly.

| name | ρ(e) | weight ρ'(e) | curvature ρ''(e) |
|---|---|---|---|
| "huber" | e if e ≤ c², else 2c√e − c² | 1, else c/√e | 0, else −c/(2 e^{3/2}) |
| "cauchy" | c² ln(1 + e/c²) | 1/(1 + e/c²) | −1/(c² (1 + e/c²)²) |
| "geman-mcclure" | e/(1 + e/c²) | 1/(1 + e/c²)² | −2/(c² (1 + e/c²)³) |
"""

from __future__ import annotations

import jax.numpy as jnp

from .._safe import _horner, series_threshold

LOSSES = ("huber", "cauchy", "geman-mcclure")


def check_loss(fn: str, loss):
    if loss is not None and loss not in LOSSES:
        raise ValueError(f"jaxquat.fit.{fn}: loss must be None or one of {LOSSES}, got {loss!r}.")


def weight(loss: str, e, c):
    """IRLS weight ρ'(e)."""
    x = e / (c * c)
    if loss == "huber":
        big = x > 1.0
        return jnp.where(big, 1.0 / jnp.sqrt(jnp.where(big, x, 1.0)), 1.0)
    if loss == "cauchy":
        return 1.0 / (1.0 + x)
    return 1.0 / ((1.0 + x) * (1.0 + x))


def curvature(loss: str, e, c):
    """ρ''(e), for the Newton polish's Hessian (`_iterative.robust_derivatives`): Huber's is 0
    up to its switch, where `weight` is 1 (the branch `jax.hessian` takes at e = c² exactly)."""
    x = e / (c * c)
    if loss == "huber":
        big = x > 1.0
        xs = jnp.where(big, x, 1.0)
        return jnp.where(big, -0.5 / (c * c * xs * jnp.sqrt(xs)), 0.0)
    if loss == "cauchy":
        return -1.0 / (c * c * (1.0 + x) * (1.0 + x))
    return -2.0 / (c * c * (1.0 + x) * (1.0 + x) * (1.0 + x))


def ratio(loss: str, e, c):
    """ρ(e)/e, smooth at e = 0 (≈ 1 there)."""
    x = e / (c * c)
    if loss == "huber":
        big = x > 1.0
        xs = jnp.where(big, x, 1.0)
        return jnp.where(big, 2.0 / jnp.sqrt(xs) - 1.0 / xs, 1.0)
    if loss == "cauchy":  # log1p(x)/x, with its series below the threshold
        small = x < series_threshold(x.dtype)
        xs = jnp.where(small, 1.0, x)
        series = _horner(jnp.where(small, x, 0.0), (1.0, -1.0 / 2, 1.0 / 3, -1.0 / 4))
        return jnp.where(small, series, jnp.log1p(xs) / xs)
    return 1.0 / (1.0 + x)
