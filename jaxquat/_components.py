"""Component-wise arithmetic: the layout trick that makes XLA:CPU fast.

The public layout is `(..., 4)`.  Arithmetic written on slices such as `q[..., 1:]` with
`jnp.cross` and `jnp.concatenate` defeats XLA:CPU's vectorisation; unstacking the components
once, computing on whole `(...)` arrays, and stacking once at the end runs 2-4x faster
(measured in `benchmarks/primitives.py`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


@jax.custom_jvp
def unstack(x):
    """Split the trailing axis into a tuple of `(...)` arrays.

    `moveaxis` first: XLA:CPU then reads each component as a contiguous row of a `(4, ...)`
    array, which measured 1.5-2x faster than strided `x[..., i]` slices (benchmarks/).

    The derivative rule takes strided slices instead (the same values): reverse mode transposes
    them into pads that write the `(..., 4)` cotangent in place, where the transposed `moveaxis`
    left each cotangent column-major, and with two of them (a gradient in `a` and `b`) XLA:CPU
    added a transposing copy per output (multiply's gradient ran 16x its forward; 4x with this).
    """
    return tuple(jnp.moveaxis(x, -1, 0))


@unstack.defjvp
def _unstack_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return unstack(x), tuple(dx[..., i] for i in range(x.shape[-1]))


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


def relative_vector(a, b):
    """`(⟨a, b⟩, vec(b a*))`, the vector part exactly zero whenever `b == ±a` bit for bit.

    `vec(b a*) = vec((b − c a) a*)` for every real `c` (because `a a* = ‖a‖²` is real); with
    `c = sign⟨a, b⟩` the difference `d = b ∓ a` is exactly 0 for identical or antipodal inputs,
    whatever the compiler does with the products (XLA contracts `x*y − z*w` into fused
    multiply-adds under `jit`, which defeated an earlier grouping of the products and gave
    `jit(grad(geodesic))(q, q)` a random O(1) gradient). Both choices of `c` are the same
    polynomial in `(a, b)`, so the switch at `⟨a, b⟩ = 0` is seamless, derivatives included.
    Inputs rescaled by `_safe.rescale` first make `(q, 2q)` bit-identical too.

    `vec(d a*) = a_w d_v − d_w a_v − d_v × a_v`.
    """
    aw, ax, ay, az = a
    dot = aw * b[0] + ax * b[1] + ay * b[2] + az * b[3]
    c = jnp.where(dot < 0, -1.0, 1.0).astype(dot.dtype)
    dw, dx, dy, dz = (bi - c * ai for ai, bi in zip(a, b))
    cx, cy, cz = cross((dx, dy, dz), (ax, ay, az))
    return dot, (aw * dx - dw * ax - cx, aw * dy - dw * ay - cy, aw * dz - dw * az - cz)


def pure_times(v, c):
    """Hamilton product `[0, v] c` of a pure quaternion and a component tuple `(w, x, y, z)`.

    The adjoint of `x ↦ vec(x c*)` applied to `v` (`⟨v, vec(x c*)⟩ = ⟨[0, v] c, x⟩`), which the
    distance derivative rules use: `[−v·c_v, c_w v + v × c_v]`.
    """
    cw, *cv = c
    vxc = cross(v, cv)
    return (-(v[0] * cv[0] + v[1] * cv[1] + v[2] * cv[2]), *(cw * vi + ci for vi, ci in zip(v, vxc)))


def row_dot(coefficients, dx):
    """`Σᵢ coefficients[i] · dx[..., i]`: a tangent rule's contraction with an `(..., 4)` tangent.

    Strided slices of the tangent, not `unstack`: reverse mode transposes them into one fusion
    writing the `(..., 4)` cotangent row by row (see `unstack`).
    """
    out = coefficients[0] * dx[..., 0]
    for i in range(1, len(coefficients)):
        out = out + coefficients[i] * dx[..., i]
    return out


def matrix_entries(w, x, y, z, for_norm=None):
    """The 9 entries `((m00, m01, m02), …)` of the rotation matrix of `q = [w, x, y, z]`.

    `R = I + 2w [u]× + 2 [u]×²` for unit `q = [w, u]`, with `2/‖q‖²` in place of 2 so that a
    non-zero `q` of any norm gives the matrix of `q/‖q‖` (pass components rescaled by
    `_safe.rescale`: `‖q‖²` overflows float32 above 1.8e19). `‖q‖²` is taken of `for_norm`
    when given (the second copy from `_safe.rescale_split`, which keeps the kernel one fused
    loop). Shared by `to_matrix` and by `rotate` of many points by one quaternion, which forms
    the matrix once.
    """
    s = 2.0 / sumsq(*((w, x, y, z) if for_norm is None else for_norm))
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    return (
        (1.0 - yy - zz, xy - wz, xz + wy),
        (xy + wz, 1.0 - xx - zz, yz - wx),
        (xz - wy, yz + wx, 1.0 - xx - yy),
    )


def cross(a, b):
    """Cross product on component tuples `(x, y, z)`."""
    ax, ay, az = a
    bx, by, bz = b
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


def dot(a, b):
    """Dot product of two component tuples, `Σ aᵢ bᵢ`."""
    out = a[0] * b[0]
    for x, y in zip(a[1:], b[1:]):
        out = out + x * y
    return out


def sumsq(*components):
    out = components[0] * components[0]
    for c in components[1:]:
        out = out + c * c
    return out


def tangent_components(tangent):
    """A tangent's components, for derivative rules: one `split`, not `unstack`'s `moveaxis`.

    Reverse mode transposes the split into one concatenate that writes the cotangent in the
    row layout; the transposed `moveaxis` wrote it column-major and added a transposing copy
    (rotate's gradient ran 2.4x slower that way; strided slices, which transpose into pads
    summed, 5x).
    """
    return tuple(c[..., 0] for c in jnp.split(tangent, tangent.shape[-1], axis=-1))


def angular_velocity(w, u, dw, du, s):
    """`ω = 2 vec(dq q*)/‖q‖² = s (w du − dw u + u × du)` with `s = 2/‖q‖²`.

    The spatial angular velocity of `q/‖q‖` along `dq`: `d/dt R(q/‖q‖) = [ω]× R` (the radial
    part of `dq` drops out). Pass `q` and `dq` rescaled by the same power of two
    (`_safe.rescale_split`): `2/‖q‖²` itself underflows float32 for ‖q‖ > 1.8e19.
    """
    return tuple(s * (w * dui - dw * ui + ci) for ui, dui, ci in zip(u, du, cross(u, du)))
