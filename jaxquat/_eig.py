"""The top eigenpair of a symmetric matrix, with a derivative that ignores the other pairs.

`jnp.linalg.eigh`'s derivative divides by every eigenvalue gap `λᵢ − λⱼ`, so it is NaN when
*lower* eigenvalues repeat (an isotropic point cloud, a mean of few rotations), although the top
eigenvector is perfectly smooth there. The rule below needs only the gaps to the top eigenvalue:

    dλ = vᵀ dA v,    dv = Σ_{k ≠ top} (u_kᵀ dA v) / (λ − λ_k) u_k

(first-order perturbation theory; it is exactly `(λI − A)⁺ dA v`). Written with JAX ops, it is
itself differentiable, so Hessians work too. A gap that is zero (the top eigenvalue repeated:
the problem has no unique answer) contributes 0 instead of inf; callers flag that case.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.custom_jvp
def top_eigh(a):
    """`(λ_max, v)` of symmetric `a` `(..., n, n)`; `v` is unit, its sign unspecified."""
    w, u = jnp.linalg.eigh(a)
    return w[..., -1], u[..., :, -1]


@top_eigh.defjvp
def _top_eigh_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    w, u = jnp.linalg.eigh(a)
    lam, v = w[..., -1], u[..., :, -1]
    da = 0.5 * (da + jnp.swapaxes(da, -1, -2))
    dav = jnp.einsum("...ij,...j->...i", da, v)
    dlam = jnp.einsum("...i,...i->...", v, dav)
    gaps = lam[..., None] - w  # (..., n); the last one is 0 (the top pair itself)
    safe = gaps > jnp.finfo(a.dtype).eps * jnp.maximum(jnp.abs(lam[..., None]), 1.0)
    inv_gap = jnp.where(safe, 1.0 / jnp.where(safe, gaps, 1.0), 0.0)
    coeff = jnp.einsum("...ik,...i->...k", u, dav) * inv_gap
    dv = jnp.einsum("...ik,...k->...i", u, coeff)
    return (lam, v), (dlam, dv)
