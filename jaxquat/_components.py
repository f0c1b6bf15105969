"""Component-wise arithmetic: the layout trick that makes XLA:CPU fast.

The public layout is `(..., 4)`.  Arithmetic written on slices such as `q[..., 1:]` with
`jnp.cross` and `jnp.concatenate` defeats XLA:CPU's vectorisation; unstacking the components
once, computing on whole `(...)` arrays, and stacking once at the end runs 2-4x faster
(measured in `benchmarks/primitives.py`).
"""

from __future__ import annotations

import jax.numpy as jnp


def unstack(x):
    """Split the trailing axis into a tuple of `(...)` arrays.

    `moveaxis` first: XLA:CPU then reads each component as a contiguous row of a `(4, ...)`
    array, which measured 1.5-2x faster than strided `x[..., i]` slices (benchmarks/).
    """
    return tuple(jnp.moveaxis(x, -1, 0))


def stack(*components):
    """Inverse of `unstack`; broadcasts the components first."""
    return jnp.moveaxis(jnp.stack(jnp.broadcast_arrays(*components), axis=0), 0, -1)


def hamilton(a, b):
    """Hamilton product on component tuples `(w, x, y, z)`."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def relative(a, b):
    """Components of `b a*` grouped so that `a == b` gives an exactly zero vector part.

    `vec(b a*) = (a_w b_v − b_w a_v) − b_v × a_v`: each difference pairs the same two products,
    so identical inputs cancel exactly (the plain Hamilton product leaves ~1e-17 of rounding,
    which a cone such as the geodesic angle turns into an O(1) gradient at a perfect match).
    """
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw + ax * bx + ay * by + az * bz,
        (aw * bx - bw * ax) - (by * az - bz * ay),
        (aw * by - bw * ay) - (bz * ax - bx * az),
        (aw * bz - bw * az) - (bx * ay - by * ax),
    )


def cross(a, b):
    """Cross product on component tuples `(x, y, z)`."""
    ax, ay, az = a
    bx, by, bz = b
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


def sumsq(*components):
    out = components[0] * components[0]
    for c in components[1:]:
        out = out + c * c
    return out
