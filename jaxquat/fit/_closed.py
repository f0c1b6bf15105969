"""Closed-form fits: Horn's quaternion method with centroids and Umeyama's scale, plus IRLS.

Horn (1987): with centred source `a` and target `b` and the weighted cross-covariance
`S = Σ wᵢ aᵢ bᵢᵀ`, the unit q maximising `Σ wᵢ bᵢ · rotate(q, aᵢ)` is the top eigenvector of
the symmetric 4×4 matrix

    N = [[Sxx+Syy+Szz, Syz−Szy,      Szx−Sxz,      Sxy−Syx    ],
         [Syz−Szy,     Sxx−Syy−Szz,  Sxy+Syx,      Szx+Sxz    ],
         [Szx−Sxz,     Sxy+Syx,     −Sxx+Syy−Szz,  Syz+Szy    ],
         [Sxy−Syx,     Szx+Sxz,      Syz+Szy,     −Sxx−Syy+Szz]]

and its eigenvalue λ is that maximum, so Umeyama's least-squares scale is `λ / Σ wᵢ ‖aᵢ‖²` and
the translation `b̄ − s R ā`. It always returns a rotation (never a reflection, unlike plain
Kabsch). Weights enter the centroids and S linearly (not w², which moves the optimum).
The derivative goes through the top eigenpair only (`jaxquat._eig`), so it is finite and
correct for isotropic point sets, where autodiff through `eigh`/`svd` is NaN.
> B. K. P. Horn, "Closed-form solution of absolute orientation using unit quaternions",
> JOSA A 4(4), 1987. S. Umeyama, IEEE TPAMI 13(4), 1991.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._algebra import rotate
from .._eig import top_eigh
from .._procrustes import horn_matrix
from . import _robust


def _centroid(x, w, wsum):
    return jnp.einsum("...m,...mi->...i", w, x) / wsum[..., None]


def _is_degenerate(a, w, wsum, lam, gap):
    """Rank < 2 of the weighted source scatter C, no weight, or a repeated top eigenvalue of N.

    Rank < 2 ⇔ e₁e₂ + e₁e₃ + e₂e₃ = (tr(C)² − tr(C²))/2 ≈ 0 relative to tr(C)²: the second
    invariant of C, which costs no eigendecomposition (it lies within 3× of e₁e₂).
    """
    c = jnp.einsum("...m,...mi,...mj->...ij", w, a, a)
    # divided by its largest entry: the invariants are quartic in the coordinates, and overflowed
    # (float32 above ~1e9, float64 above ~1e77) or underflowed where the fit itself is fine
    big = jnp.max(jnp.abs(c), axis=(-2, -1), keepdims=True)
    c = c / jnp.where(big > 0, big, 1.0)
    tr = jnp.trace(c, axis1=-2, axis2=-1)
    c2 = 0.5 * (tr * tr - jnp.sum(c * c, axis=(-2, -1)))
    eps = jnp.finfo(a.dtype).eps
    tiny = jnp.finfo(a.dtype).tiny
    flat = c2 <= 1e3 * eps * jnp.maximum(tr * tr, tiny)
    not_unique = gap <= 1e3 * eps * jnp.maximum(jnp.abs(lam), tiny)
    return flat | not_unique | (wsum <= 0)


def solve(source, target, w, *, translation: bool, scale: bool):
    """Weighted closed-form fit. Returns (q, t, s, degenerate)."""
    wsum = jnp.sum(w, axis=-1)
    wsafe = jnp.where(wsum > 0, wsum, 1.0)
    if translation:
        mu_a, mu_b = _centroid(source, w, wsafe), _centroid(target, w, wsafe)
        a, b = source - mu_a[..., None, :], target - mu_b[..., None, :]
    else:
        mu_a = mu_b = jnp.zeros_like(source[..., 0, :])
        a, b = source, target
    n_matrix = horn_matrix(jnp.einsum("...m,...mi,...mj->...ij", w, a, b))
    lam, q, gap = top_eigh(n_matrix)
    q = jnp.where(q[..., :1] < 0, -q, q)
    if scale:
        spread = jnp.einsum("...m,...mi,...mi->...", w, a, a)
        s = lam / jnp.where(spread > 0, spread, 1.0)
    else:
        s = jnp.ones_like(q[..., 0])
    t = mu_b - s[..., None] * rotate(q, mu_a) if translation else mu_b
    return q, t, s, _is_degenerate(a, w, wsum, lam, gap)


def residuals(q, t, s, source, target):
    """`s · rotate(q, sourceᵢ) + t − targetᵢ`, shape (..., M, 3)."""
    return s[..., None, None] * rotate(q[..., None, :], source) + t[..., None, :] - target


def irls(source, target, w, *, translation, scale, loss, loss_scale, rounds):
    """Iteratively reweighted closed form: `rounds` fixed re-solves with weights w·ρ'(e)."""
    q, t, s, degenerate = solve(source, target, w, translation=translation, scale=scale)
    for _ in range(rounds):  # a fixed, small number of rounds: unrolled, jit/vmap friendly
        e = jnp.sum(residuals(q, t, s, source, target) ** 2, axis=-1)
        q, t, s, degenerate = solve(source, target, w * _robust.weight(loss, e, loss_scale),
                                    translation=translation, scale=scale)
    return q, t, s, degenerate
