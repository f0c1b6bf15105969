"""The top eigenpair of a symmetric matrix, with a derivative that ignores the other pairs.

`jnp.linalg.eigh`'s derivative divides by every eigenvalue gap `λᵢ − λⱼ`, so it is NaN or huge
when *lower* eigenvalues repeat (an isotropic point cloud, a mean of symmetric rotations),
although the top eigenvector is perfectly smooth there. First-order perturbation theory needs
only the top pair:

    dλ = vᵀ dA v,    dv = (λI − A)⁺ dA v = (λI − A + v vᵀ)⁻¹ (I − v vᵀ) dA v

(the added `v vᵀ` makes the matrix invertible without changing its action on the complement of
v). The rule calls `top_eigh` and `solve` again, so it is itself differentiable: Hessians go
through the same rule and never touch the lower eigenvectors. When the top eigenvalue repeats
(the problem has no unique answer) the derivative of v is set to 0; callers flag that case.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.custom_jvp
def top_eigh(a):
    """`(λ_max, v, gap)` of symmetric `a` `(..., n, n)`: `v` unit (sign unspecified) and
    `gap = λ₁ − λ₂` (no derivative; it tells whether the top pair is unique)."""
    w, u = jnp.linalg.eigh(a)
    return w[..., -1], u[..., :, -1], w[..., -1] - w[..., -2]


@top_eigh.defjvp
def _top_eigh_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    lam, v, gap = top_eigh(a)
    da = 0.5 * (da + jnp.swapaxes(da, -1, -2))
    dav = jnp.einsum("...ij,...j->...i", da, v)
    dlam = jnp.einsum("...i,...i->...", v, dav)
    n = a.shape[-1]
    simple = jax.lax.stop_gradient(gap) > n * jnp.finfo(a.dtype).eps * jnp.maximum(jnp.abs(lam), 1.0)
    eye = jnp.ones_like(a) * jnp.broadcast_to(jnp.eye(n, dtype=a.dtype), a.shape)  # keeps a's sharding
    b = lam[..., None, None] * eye - a + v[..., :, None] * v[..., None, :]
    b = jnp.where(simple[..., None, None], b, eye)
    dv = jnp.linalg.solve(b, (dav - v * dlam[..., None])[..., None])[..., 0]
    return (lam, v, gap), (dlam, jnp.where(simple[..., None], dv, 0.0), jnp.zeros_like(gap))
