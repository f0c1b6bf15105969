"""Scalar-last `[x, y, z, w]` layouts (SciPy, ROS, Eigen's coeffs(), TUM trajectory files)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from ._algebra import Quat
from ._public import public
from ._shapes import quats


@public()
def from_xyzw(q: ArrayLike) -> Quat:
    """Scalar-last `[x, y, z, w]` -> jaxquat's scalar-first `[w, x, y, z]`, shape `(..., 4)`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.from_xyzw([0.0, 0.0, 0.0, 1.0]))
        [1. 0. 0. 0.]
    """
    q = quats("from_xyzw", q=q)
    return jnp.roll(q, 1, axis=-1)


@public()
def to_xyzw(q: ArrayLike) -> Quat:
    """Scalar-first `[w, x, y, z]` -> scalar-last `[x, y, z, w]` (e.g. for SciPy's `from_quat`).

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.to_xyzw(jq.identity()))
        [0. 0. 0. 1.]
    """
    q = quats("to_xyzw", q=q)
    return jnp.roll(q, -1, axis=-1)
