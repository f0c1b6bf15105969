"""Rotation matrices <-> quaternions."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._algebra import Quat
from ._shapes import prepare, quats

Matrix = Float[Array, "*batch 3 3"]


def to_matrix(q: ArrayLike) -> Matrix:
    """3×3 rotation matrix `R` with `R v = rotate(q, v)`, shape `(..., 3, 3)`.

    `R = I + 2w [u]× + 2 [u]×²` for unit `q = [w, u]`; computed with `2/‖q‖²` in place of 2,
    so a non-unit (non-zero) `q` gives the matrix of `normalize(q)`.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> print(jq.to_matrix(jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi / 2)).round(6) + 0.0)
        [[ 0. -1.  0.]
         [ 1.  0.  0.]
         [ 0.  0.  1.]]
    """
    q = quats("to_matrix", q=q)
    w, x, y, z = C.unstack(q)
    s = 2.0 / C.sumsq(w, x, y, z)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    rows = (
        (1.0 - yy - zz, xy - wz, xz + wy),
        (xy + wz, 1.0 - xx - zz, yz - wx),
        (xz - wy, yz + wx, 1.0 - xx - yy),
    )
    return jnp.stack([C.stack(*r) for r in rows], axis=-2)


def from_matrix(m: ArrayLike) -> Quat:
    """Unit quaternion (canonical, `w ≥ 0`) of a 3×3 rotation matrix, shape `(..., 4)`.

    Shepperd's method: the four vectors `4 q_k q` (k = w, x, y, z) are formed from sums and
    differences of entries, and the one with the largest diagonal term `4 q_k²` (the largest of
    `1 + tr`, `1 + 2 m00 − tr`, …) is normalised; it is never small (≥ 1 for a rotation), so the
    result is exact at and near 180°, where `(m21 − m12)/(4w)` formulas divide by ~0. The
    choice between branches is a `where`, so the output and its gradient are finite everywhere;
    for a rotation matrix all four candidates agree, so the function is smooth across switches.
    The sign is then canonicalised (`w ≥ 0`), as SciPy does, so smooth paths away from 180°
    never flip sign (jaxlie returns `w < 0` for 37.5 % of rotations).
    > S. W. Shepperd, "Quaternion from rotation matrix", J. Guidance and Control 1(3), 1978.

    Non-orthonormal input: the result is the normalised candidate, close to the quaternion of
    the nearest rotation when `m` is close to orthonormal; it is not a projection. For a matrix
    far from SO(3) (e.g. a noisy estimate), project first (`jaxquat.fit.rotation` or SVD).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> m = jnp.diag(jnp.array([1.0, -1.0, -1.0]))  # 180° about x
        >>> print(jq.from_matrix(m))
        [0. 1. 0. 0.]
    """
    m = prepare("from_matrix", m=(m, (3, 3)))
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = ([m[..., i, j] for j in range(3)] for i in range(3))
    candidates = (
        (1.0 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01),
        (m21 - m12, 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20),
        (m02 - m20, m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21),
        (m10 - m01, m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22),
    )
    diag = [c[k] for k, c in enumerate(candidates)]
    best = jnp.argmax(jnp.stack(diag, axis=0), axis=0)
    q = tuple(
        jnp.select([best == k for k in range(3)], [candidates[k][i] for k in range(3)], candidates[3][i])
        for i in range(4)
    )
    q = jnp.stack(q, axis=-1)
    q = q / jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))
    return jnp.where(q[..., :1] < 0, -q, q)
