"""Horn's 4×4 matrix: the quaternion form of the orthogonal Procrustes problem.

For a 3×3 matrix `S`, the unit quaternion maximising `tr(R(q) S)` over all rotations is the top
eigenvector of the symmetric matrix `horn_matrix(S)` below, and the maximum is its eigenvalue
(Horn 1987). With `S = Σ wᵢ aᵢ bᵢᵀ` this is the point-set fit of `jaxquat.fit`; with `S = Mᵀ` it
is the rotation nearest to `M` in the Frobenius norm (`jaxquat.from_9d`), which is how
`jaxquat` projects onto SO(3) without an SVD (Bar-Itzhack 2000).
> B. K. P. Horn, JOSA A 4(4), 1987. I. Y. Bar-Itzhack, J. Guidance 23(6), 2000.
"""

from __future__ import annotations

import jax.numpy as jnp


def horn_matrix(s):
    """The symmetric `(..., 4, 4)` matrix `N(S)` with `qᵀ N(S) q = tr(R(q) S)` for unit q."""
    sxx, sxy, sxz = s[..., 0, 0], s[..., 0, 1], s[..., 0, 2]
    syx, syy, syz = s[..., 1, 0], s[..., 1, 1], s[..., 1, 2]
    szx, szy, szz = s[..., 2, 0], s[..., 2, 1], s[..., 2, 2]
    rows = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)
