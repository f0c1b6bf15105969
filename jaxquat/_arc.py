"""The shortest-arc rotation between two directions."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from . import _components as C
from ._algebra import Quat
from ._public import public
from ._safe import rescale
from ._shapes import in_float32_if_half, prepare


def _perpendicular(u):
    """A vector perpendicular to u: u × e, with e the basis axis least aligned with u."""
    ax, ay, az = (jnp.abs(c) for c in u)
    ex = (ax <= ay) & (ax <= az)
    ey = ~ex & (ay <= az)
    e = (ex.astype(u[0].dtype), ey.astype(u[0].dtype), (~ex & ~ey).astype(u[0].dtype))
    return C.cross(u, e)


@public()
def shortest_arc(u: ArrayLike, v: ArrayLike) -> Quat:
    """Unit quaternion of the smallest rotation taking direction `u` onto direction `v`.

    `normalize([‖u‖‖v‖ + u·v, u × v])`: the rotation about `u × v` by the angle between them.
    Lengths are ignored. For antiparallel `u`, `v` every axis perpendicular to `u` is a
    shortest arc (of angle π); one is chosen by a fixed rule (the derivative there is
    undefined). Zero vectors give NaN (policy), as do NaN and inf components; lengths from the
    smallest normal number to the largest finite one are exact (each vector is rescaled by a
    power of two before squaring). Alias: `from_two_vectors`.

    Args:
        u: `(..., 3)` from-directions.
        v: `(..., 3)` to-directions; leading axes broadcast.

    Examples:
        >>> import jaxquat as jq
        >>> q = jq.shortest_arc([1.0, 0.0, 0.0], [0.0, 2.0, 0.0])
        >>> print(jq.rotate(q, [1.0, 0.0, 0.0]))
        [0. 1. 0.]
    """
    return _shortest_arc("shortest_arc", u, v)


@public()
def from_two_vectors(u: ArrayLike, v: ArrayLike) -> Quat:
    """Alias of `shortest_arc` (errors name `from_two_vectors`): the rotation taking `u` onto `v`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.from_two_vectors([0.0, 0.0, 3.0], [0.0, 0.0, 1.0]))
        [1. 0. 0. 0.]
    """
    return _shortest_arc("from_two_vectors", u, v)


def _shortest_arc(fn, u, v):
    return in_float32_if_half(_arc_kernel, *prepare(fn, u=(u, 3), v=(v, 3)))


def _arc_kernel(u, v):
    *cu, _ = rescale(*C.unstack(u))
    *cv, _ = rescale(*C.unstack(v))
    k = jnp.sqrt(C.sumsq(*cu) * C.sumsq(*cv))
    w = k + C.dot(cu, cv)
    axis = C.cross(cu, cv)
    anti = w <= 8 * jnp.finfo(u.dtype).eps * k
    axis = tuple(jnp.where(anti, p, a) for p, a in zip(_perpendicular(cu), axis))
    q = C.stack(jnp.where(anti, 0.0, w), *axis)
    q = jnp.where((k > 0)[..., None], q, jnp.nan)
    return q / jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))

