"""Rigid poses (SE(3)) as plain `(..., 7)` arrays `[w, x, y, z, tx, ty, tz]`: the group algebra.

A pose `T = [q, t]` maps a point `p` to `rotate(q, p) + t`. The arithmetic runs on unstacked
components (`jaxquat._components`): on XLA:CPU slicing `T[..., :4]` and concatenating defeats
vectorisation, while one `moveaxis` in and one stack out keeps every op a flat elementwise loop
(FINDINGS.md, "Layout decides speed").

Non-unit `q`: `apply`, `to_matrix` and `log` use the rotation of `normalize(q)` (rotation is
scale-invariant, as `jaxquat.rotate`); `compose` multiplies the quaternions as they are and
`inverse` is the true inverse `q⁻¹ = q*/‖q‖²`, so `compose(T, inverse(T))` is the identity for
any non-zero `q`. The zero quaternion gives NaN wherever a rotation is needed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import _components as C
from .._algebra import batch_tuple
from .._matrix import from_matrix as _quat_from_matrix
from .._matrix import to_matrix as _quat_to_matrix
from .._public import public
from .._random import random as _random_quat
from .._safe import rescale
from .._shapes import as_floats, float_dtype, prepare

Pose = Float[Array, "*batch 7"]
Vec3 = Float[Array, "*batch 3"]
Matrix4 = Float[Array, "*batch 4 4"]


# --- component helpers (tuples of `(...)` arrays) -------------------------------------------------
def split(T):
    """`(q, t)` component tuples of a `(..., 7)` pose: 4 quaternion and 3 translation arrays."""
    c = C.unstack(T)
    return c[:4], c[4:]


def pack(q, t):
    """`(..., 7)` pose from component tuples."""
    return C.stack(*q, *t)


def conj(q):
    w, x, y, z = q
    return (w, -x, -y, -z)


def rotation_offset(q, p):
    """`rotate(q, p) − p` on components: `w s + u × s`, `s = 2 (u × p)/‖q‖²` (scale-invariant).

    Exactly zero when the vector part `u` of `q` is exactly zero, whatever the compiler fuses.
    `q` is rescaled by a power of two first (`_safe.rescale`): `‖q‖²` overflows float32 above
    1.8e19, which left points unrotated.
    """
    w, *u, _ = rescale(*q)
    k = 2.0 / C.sumsq(w, *u)
    s = tuple(k * c for c in C.cross(u, p))
    us = C.cross(u, s)
    return tuple(w * si + ci for si, ci in zip(s, us))


def rotate(q, p):
    """`rotate(q, p)` on components (the formula of `jaxquat.rotate`)."""
    return tuple(pi + di for pi, di in zip(p, rotation_offset(q, p)))


def compose_c(b, a):
    """`compose(b, a)` on component pairs `(q, t)`."""
    (qb, tb), (qa, ta) = b, a
    return C.hamilton(qb, qa), tuple(r + s for r, s in zip(rotate(qb, ta), tb))


def difference_c(a, b):
    """`b a⁻¹` on component pairs, computed from the differences `qb ∓ qa` and `tb − ta`.

    `vec(qb qa*)` comes from `_components.relative_vector` on the rescaled quaternions (exactly 0
    at `qb = ±qa · 2^k`, whatever XLA fuses under `jit`) and `tb − R_d ta = (tb − ta) − (R_d ta −
    ta)`: for a perfect match every term is a product with an exact zero, so the rotation part of
    the result is exactly ±the identity even under `jit`. That makes losses of `difference`
    safe at a perfect match. Rescaling (`_safe.rescale`) keeps `‖qa‖²` finite at any magnitude;
    the result is `(cb ca*)/‖ca‖² · 2^(kb − ka)` with `q = c · 2^k`. A zero `qa` or `qb` gives NaN.
    """
    (qa, ta), (qb, tb) = a, b
    *ca, ua = rescale(*qa)
    *cb, ub = rescale(*qb)
    dot, vec = C.relative_vector(ca, cb)
    k = jnp.where((ua > 0) & (ub > 0), ub / ua, jnp.nan) / C.sumsq(*ca)  # zero q: NaN, not rounding
    q = (k * dot, *(k * v for v in vec))
    off = rotation_offset(q, ta)
    return q, tuple((y - x) - o for x, y, o in zip(ta, tb, off))


# --- public functions ---------------------------------------------------------------------------
def identity(shape: int | tuple[int, ...] = (), dtype=None) -> Pose:
    """The identity pose `[1, 0, 0, 0, 0, 0, 0]`, broadcast to `shape + (7,)`.

    Args:
        shape: leading (batch) shape; an int `n` means `(n,)`.
        dtype: floating dtype; the default float dtype when None.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.pose.identity())
        [1. 0. 0. 0. 0. 0. 0.]
        >>> jq.pose.identity(3).shape
        (3, 7)
    """
    shape = batch_tuple(shape, "pose.identity")
    dtype = float_dtype(0.0) if dtype is None else dtype
    return jnp.broadcast_to(jnp.array([1, 0, 0, 0, 0, 0, 0], dtype=dtype), shape + (7,))


@public()
def from_parts(q: ArrayLike, t: ArrayLike) -> Pose:
    """Pack a rotation `q` `(..., 4)` and a translation `t` `(..., 3)` into a pose `(..., 7)`.

    Leading axes broadcast (one rotation with many translations, and so on); `q` is stored as
    given (not normalised).

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.pose.from_parts(jq.identity(), [1.0, 2.0, 3.0]))
        [1. 0. 0. 0. 1. 2. 3.]
    """
    q, t = prepare("pose.from_parts", q=(q, 4), t=(t, 3))
    return jnp.concatenate([q, t], axis=-1)


@public()
def to_parts(T: ArrayLike) -> tuple[Float[Array, "*batch 4"], Vec3]:
    """Unpack a pose `(..., 7)` into `(q, t)`: the quaternion `(..., 4)` and translation `(..., 3)`.

    Examples:
        >>> import jaxquat as jq
        >>> q, t = jq.pose.to_parts(jq.pose.from_parts(jq.identity(), [1.0, 2.0, 3.0]))
        >>> print(q, t)
        [1. 0. 0. 0.] [1. 2. 3.]
    """
    T = prepare("pose.to_parts", T=(T, 7))
    return T[..., :4], T[..., 4:]


@public()
def apply(T: ArrayLike, p: ArrayLike) -> Vec3:
    """Move points by the pose: `rotate(q, p) + t`, shape `broadcast(T, p)[:-1] + (3,)`.

    One pose applied to many points forms its 3×4 matrix once (9 multiply-adds per point).

    Args:
        T: `(..., 7)` poses.
        p: `(..., 3)` points; leading axes broadcast against `T`'s.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> T = jq.pose.from_parts(jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi / 2), [0.0, 0.0, 1.0])
        >>> print(jq.pose.apply(T, [1.0, 0.0, 0.0]).round(6) + 0.0)  # x -> y, then up by 1
        [0. 1. 1.]
    """
    if np.ndim(T) == 1 and np.ndim(p) > 1:
        return _apply_one(T, p)
    T, p = prepare("pose.apply", T=(T, 7), p=(p, 3))
    q, t = split(T)
    return C.stack(*(r + s for r, s in zip(rotate(q, C.unstack(p)), t)))


def _apply_one(T, p):
    """One pose, many points: the rotation matrix once, then `R p + t` per point."""
    T, p = as_floats(T, p)
    T, p = prepare("pose.apply", T=(T, 7)), prepare("pose.apply", p=(p, 3))
    m = _quat_to_matrix(T[:4])
    x = C.unstack(p)
    return C.stack(*(m[i, 0] * x[0] + m[i, 1] * x[1] + m[i, 2] * x[2] + T[4 + i] for i in range(3)))


@public()
def compose(b: ArrayLike, a: ArrayLike) -> Pose:
    """The pose that applies `a` then `b`: `[qb qa, rotate(qb, ta) + tb]` (matrix order `T_b T_a`).

    As `jaxquat.multiply(b, a)` for rotations: `apply(compose(b, a), p) == apply(b, apply(a, p))`.
    Shape `broadcast(a, b)`.

    Examples:
        >>> import jaxquat as jq
        >>> a = jq.pose.from_parts(jq.identity(), [1.0, 0.0, 0.0])
        >>> b = jq.pose.from_parts(jq.from_axis_angle([0.0, 0.0, 1.0], 3.14159265), [0.0, 0.0, 0.0])
        >>> print(jq.pose.compose(b, a)[4:].round(5) + 0.0)  # translate, then turn half-way round
        [-1.  0.  0.]
    """
    b, a = prepare("pose.compose", b=(b, 7), a=(a, 7))
    return pack(*compose_c(split(b), split(a)))


@public()
def inverse(T: ArrayLike) -> Pose:
    """Inverse pose `[q⁻¹, −rotate(q⁻¹, t)]`, with the true quaternion inverse `q*/‖q‖²`.

    `compose(T, inverse(T)) == compose(inverse(T), T) == identity()` for any non-zero `q`.

    Examples:
        >>> import jaxquat as jq
        >>> T = jq.pose.from_parts(jq.from_axis_angle([0.0, 0.0, 1.0], 1.0), [1.0, 2.0, 3.0])
        >>> print(jq.pose.compose(T, jq.pose.inverse(T)).round(6) + 0.0)
        [1. 0. 0. 0. 0. 0. 0.]
    """
    T = prepare("pose.inverse", T=(T, 7))
    q, t = split(T)
    w, x, y, z, unscale = rescale(*q)
    den = C.sumsq(w, x, y, z) * unscale  # q = unscale · c: q*/‖q‖² = c*/(unscale ‖c‖²), any magnitude
    qc = conj(q)
    return pack(tuple(c / den for c in (w, -x, -y, -z)), tuple(-c for c in rotate(qc, t)))


@public()
def difference(a: ArrayLike, b: ArrayLike) -> Pose:
    """The pose `d = b a⁻¹` with `compose(d, a) == b`, shape `broadcast(a, b)`.

    Computed from the differences `qb − qa` and `tb − ta`, so `difference(a, a)` is *exactly*
    the identity (also under `jit`): losses built on it (`jaxquat.losses.pose_geodesic`) have
    exact zero gradients at a perfect match.

    Examples:
        >>> import jaxquat as jq
        >>> a = jq.pose.from_parts(jq.from_axis_angle([1.0, 0.0, 0.0], 0.5), [1.0, 2.0, 3.0])
        >>> print(jq.pose.difference(a, a))
        [1. 0. 0. 0. 0. 0. 0.]
    """
    a, b = prepare("pose.difference", a=(a, 7), b=(b, 7))
    return pack(*difference_c(split(a), split(b)))


@public()
def to_matrix(T: ArrayLike) -> Matrix4:
    """Homogeneous 4×4 matrix `[[R, t], [0, 1]]`, shape `(..., 4, 4)`; `R = jaxquat.to_matrix(q)`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.pose.to_matrix(jq.pose.from_parts(jq.identity(), [1.0, 2.0, 3.0])))
        [[1. 0. 0. 1.]
         [0. 1. 0. 2.]
         [0. 0. 1. 3.]
         [0. 0. 0. 1.]]
    """
    T = prepare("pose.to_matrix", T=(T, 7))
    top = jnp.concatenate([_quat_to_matrix(T[..., :4]), T[..., 4:, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0, 0, 0, 1], dtype=T.dtype), T.shape[:-1] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


@public(loop_emitters=True)
def from_matrix(m: ArrayLike) -> Pose:
    """Pose of a homogeneous matrix `(..., 4, 4)` (or its top `(..., 3, 4)` block), shape `(..., 7)`.

    The rotation block goes through `jaxquat.from_matrix` (Shepperd's method, canonical sign
    `w ≥ 0`, exact near 180°); the translation is the last column. The bottom row is not read
    (it is assumed to be `[0, 0, 0, 1]`); a rotation block off SO(3) with `det > 0` gives the
    nearest rotation, `det ≤ 0` gives NaN (see `jaxquat.from_matrix`).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> m = jnp.eye(4).at[:3, 3].set(jnp.array([1.0, 2.0, 3.0]))
        >>> print(jq.pose.from_matrix(m))
        [1. 0. 0. 0. 1. 2. 3.]
    """
    m = jnp.asarray(m)
    if m.ndim >= 2 and m.shape[-2:] == (3, 4):
        m = prepare("pose.from_matrix", m=(m, (3, 4)))
    else:
        m = prepare("pose.from_matrix", m=(m, (4, 4)))
    return jnp.concatenate([_quat_from_matrix(m[..., :3, :3]), m[..., :3, 3]], axis=-1)


def random(key: jax.Array, shape: int | tuple[int, ...] = (), dtype=None, *,
           translation_scale: float = 1.0) -> Pose:
    """Random poses: Haar-uniform rotations (`jaxquat.random`) and Gaussian translations.

    Args:
        key: a `jax.random` key.
        shape: leading (batch) shape; an int `n` means `(n,)`.
        dtype: floating dtype (default float dtype when None).
        translation_scale: standard deviation of each translation component.

    Returns:
        `shape + (7,)` poses, unit `q` with `w ≥ 0`.

    Examples:
        >>> import jax, jaxquat as jq
        >>> T = jq.pose.random(jax.random.key(0), 1000, translation_scale=10.0)
        >>> print(T.shape, bool(abs(float(T[:, 4:].std()) - 10.0) < 1.0))
        (1000, 7) True
    """
    shape = batch_tuple(shape, "pose.random")
    dtype = float_dtype(0.0) if dtype is None else jnp.dtype(dtype)
    kq, kt = jax.random.split(key)
    t = jnp.asarray(translation_scale, dtype) * jax.random.normal(kt, shape + (3,), dtype=dtype)
    return jnp.concatenate([_random_quat(kq, shape, dtype), t], axis=-1)

