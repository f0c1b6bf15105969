"""Rotations drawn uniformly (Haar measure) from SO(3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._algebra import Quat, batch_tuple
from ._shapes import float_dtype


def random(key: jax.Array, shape: int | tuple[int, ...] = (), dtype=None) -> Quat:
    """Unit quaternions uniform over SO(3), shape `shape + (4,)`, canonical sign (`w ≥ 0`).

    A standard normal 4-vector, normalised, is uniform on the 3-sphere (the Gaussian is
    rotation-invariant), and the double cover maps that to the Haar measure on SO(3): rotation
    angles then have density `(1 − cos θ)/π` on `[0, π]`. The chance of a vector too short to
    normalise in float32 is below 1e-30; it is resampled-free by construction (norm clamped).

    Args:
        key: a `jax.random` key.
        shape: leading (batch) shape; an int `n` means `(n,)`, as in NumPy.
        dtype: floating dtype (default float dtype when None).

    Examples:
        >>> import jax, jaxquat as jq
        >>> q = jq.random(jax.random.key(0), (1000,))
        >>> print(q.shape, bool(abs(float(jq.norm(q).mean()) - 1.0) < 1e-6))
        (1000, 4) True
    """
    dtype = float_dtype(0.0) if dtype is None else jnp.dtype(dtype)
    g = jax.random.normal(key, batch_tuple(shape, "random") + (4,), dtype=dtype)
    n = jnp.sqrt(jnp.sum(g * g, axis=-1, keepdims=True))
    q = g / jnp.maximum(n, jnp.finfo(dtype).tiny)
    return jnp.where(q[..., :1] < 0, -q, q)
