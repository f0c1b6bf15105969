"""Rotation matrices <-> quaternions."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._shapes import quats

Matrix = Float[Array, "*batch 3 3"]


def to_matrix(q: ArrayLike) -> Matrix:
    """3×3 rotation matrix `R` with `R v = rotate(q, v)`, shape `(..., 3, 3)`.

    `R = I + 2w [u]× + 2 [u]×²` for unit `q = [w, u]`; computed with `2/‖q‖²` in place of 2,
    so a non-unit (non-zero) `q` gives the matrix of `normalize(q)`.

    Example:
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
