"""Pose losses: twist norms of the relative pose and point transfer, safe at a perfect match.

Re-exported from `jaxquat.losses`. The relative pose is `jaxquat.pose.difference(a, b)`, which is
computed from the differences `qb − qa`, `tb − ta` and is therefore exactly the identity for
identical inputs under `jit` too: the squared loss then has an exactly zero gradient and its
exact Hessian, the plain one its minimal-norm subgradient 0.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from .. import _components as C
from .._public import public
from .._safe import relative_weights, rescale, rescale_nonzero, sqrt0
from .._shapes import batch_shape, prepare
from ._algebra import difference_c, pack, rotate, rotation_offset, split
from ._explog import log

Scalar = Float[Array, "*batch"]


@public()
def pose_geodesic_squared(a: ArrayLike, b: ArrayLike, *, rotation_weight: ArrayLike = 1.0,
                          translation_weight: ArrayLike = 1.0) -> Scalar:
    """Weighted squared twist norm `wr ‖ω‖² + wt ‖v‖²` of `[ω, v] = log(b a⁻¹)`, shape `(...)`.

    `‖ω‖` is the rotation angle between `a` and `b` (in [0, π]); `v` the translational part of
    the relative twist (`pose.log`), so the loss is the squared geodesic distance of SE(3) under
    the left-invariant metric with weights `wr`, `wt`. Smooth at a perfect match, where the
    gradient is exactly 0 and the Hessian exact (`2 diag(wr, wt)` in twist coordinates), also
    under `jit`. Sign-invariant in `q`, invariant to the scale of non-zero `q`.

    Args:
        a: `(..., 7)` predicted poses.
        b: `(..., 7)` target poses.
        rotation_weight: `wr`, broadcast against the batch (rad⁻²).
        translation_weight: `wt`, broadcast against the batch (length⁻²).

    Examples:
        >>> import jaxquat as jq
        >>> a = jq.pose.from_parts(jq.from_axis_angle([1.0, 0.0, 0.0], 0.3), [0.0, 0.0, 0.0])
        >>> b = jq.pose.from_parts(jq.identity(), [0.0, 0.4, 0.0])
        >>> print(jq.losses.pose_geodesic_squared(a, b, translation_weight=0.0).round(6))
        0.09
    """
    a, b = prepare("losses.pose_geodesic_squared", a=(a, 7), b=(b, 7))
    return _twist_sq(a, b, rotation_weight, translation_weight)[0].astype(a.dtype)


def _twist_sq(a, b, rotation_weight, translation_weight, *, rescaled=False):
    """`(wr ‖ω‖² + wt ‖v‖², 1)` of the twist `[ω, v] = log(b a⁻¹)`; with `rescaled`,
    `(wr ‖ω c‖² + wt ‖v c‖², 1/c)` for the power of two `c` that brings the largest weighted
    component `√w·|ξᵢ|` to [1, 2), so that `pose_geodesic` can take the root at any magnitude (as
    `hypot` does): the squares of a twist above 1.8e19 overflow float32 and below 1e-19 underflow.
    The weights choose `c` (constants for autodiff), so a zero weight cannot let the other part's
    squares underflow, and `(w·ξc)·ξc` keeps a huge unweighted `ξc` from overflowing."""
    # float16/bfloat16 in float32 (as `jaxquat.fit`), rounded back: ‖v‖² of a 300 m twist overflows float16
    work = jnp.float32 if jnp.finfo(a.dtype).bits < 32 else a.dtype
    a, b = a.astype(work), b.astype(work)
    xi = C.unstack(log(pack(*difference_c(split(a), split(b)))))
    wr, wt = (jnp.asarray(w, work) for w in (rotation_weight, translation_weight))
    unscale = 1.0
    if rescaled:
        # |w|: a negative or NaN weight must reach the sum as it did unscaled (sqrt(−1) = NaN only
        # picked a scale, and the result came out 0)
        rw, tw = (jnp.sqrt(jnp.abs(lax.stop_gradient(w))) for w in (wr, wt))
        *_, unscale, scale = rescale_nonzero(*(rw * x for x in xi[:3]), *(tw * x for x in xi[3:]))  # 0 at a match: 1
        xi = [x * scale for x in xi]
    return sum((wr * x) * x for x in xi[:3]) + sum((wt * x) * x for x in xi[3:]), unscale  # callers round back


@public()
def pose_geodesic(a: ArrayLike, b: ArrayLike, *, rotation_weight: ArrayLike = 1.0,
                  translation_weight: ArrayLike = 1.0) -> Scalar:
    """Weighted twist norm `sqrt(wr ‖ω‖² + wt ‖v‖²)` of `log(b a⁻¹)`, shape `(...)`.

    The square root of `pose_geodesic_squared`. Like `geodesic`, it has a cone at a perfect
    match: its gradient there is 0 (the minimal-norm subgradient), exactly, under `jit` too;
    use the squared loss for Hessians or Gauss–Newton. The root is taken of the twist rescaled by
    a power of two (as `hypot`), so translations from 1e-30 to 1e35 in float32 give the right
    distance (the squares overflowed above 1.8e19 and underflowed below 1e-19).

    Examples:
        >>> import jaxquat as jq
        >>> a = jq.pose.from_parts(jq.identity(), [3.0, 0.0, 0.0])
        >>> b = jq.pose.from_parts(jq.identity(), [0.0, 4.0, 0.0])
        >>> print(jq.losses.pose_geodesic(a, b))
        5.0
    """
    a, b = prepare("losses.pose_geodesic", a=(a, 7), b=(b, 7))
    sq, unscale = _twist_sq(a, b, rotation_weight, translation_weight, rescaled=True)
    return (sqrt0(sq) * unscale).astype(a.dtype)


@public()
def pose_point_transfer(a: ArrayLike, b: ArrayLike, points: ArrayLike, weights: ArrayLike | None = None) -> Scalar:
    """Weighted mean `Σᵢ wᵢ ‖apply(a, xᵢ) − apply(b, xᵢ)‖² / Σᵢ wᵢ` over points `(..., M, 3)`.

    `jaxquat.losses.point_transfer` for `(..., 7)` poses: smooth everywhere, it weighs the
    rotation error by the extent of the object.

    Args:
        a: `(..., 7)` predicted poses.
        b: `(..., 7)` target poses.
        points: `(..., M, 3)` points in the object frame.
        weights: `(..., M)` non-negative, or None (all 1).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> x = jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        >>> a = jq.pose.from_parts(jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi), jnp.zeros(3))
        >>> print(jq.losses.pose_point_transfer(a, jq.pose.identity(), x).round(6))
        4.0
    """
    fn = "losses.pose_point_transfer"
    a, b = prepare(fn, a=(a, 7), b=(b, 7))
    points = prepare(fn, points=(jnp.asarray(points, a.dtype), 3))
    if points.ndim < 2:
        raise ValueError(f"jaxquat.{fn}: `points` must have shape (..., M, 3), got shape {points.shape}.")
    m = points.shape[-2]
    weights = jnp.ones(points.shape[:-1], a.dtype) if weights is None else jnp.asarray(weights, a.dtype)
    if weights.shape[-1:] != (m,):
        raise ValueError(f"jaxquat.{fn}: `weights` must have shape (..., {m}), got shape {weights.shape}.")
    batch = batch_shape(fn, poses=a.shape[:-1], points=points.shape[:-2], weights=weights.shape[:-1])
    a, b = (jnp.broadcast_to(x[..., None, :], batch + (m, 7)) for x in (a, b))
    x = C.unstack(jnp.broadcast_to(points, batch + (m, 3)))
    dtype = a.dtype  # float16/bfloat16 in float32 (squared distances of 300 m overflow float16)
    work = jnp.float32 if jnp.finfo(dtype).bits < 32 else dtype
    (qa, ta), (qb, tb) = split(a.astype(work)), split(b.astype(work))
    x = tuple(c.astype(work) for c in x)
    # `T_b x − T_a x = (R_d − I) R_a x + (t_b − t_a)` with `d = b a*` up to a positive factor
    # (`rotation_offset` is scale-invariant), its vector part from the difference `b ∓ a` of the
    # rescaled quaternions (`C.relative_vector`): exactly 0 at bit-identical poses (also
    # `q_b = −q_a` or `2 q_a`) whatever XLA contracts into fused multiply-adds, so the gradient
    # there is exactly 0 too (the two moved copies subtracted gave 4e-7 under `jit`). Not
    # `difference_c`: its `2^(kb − ka)` factor underflows for `q_a`, `q_b` of very different norms.
    *ca, ua = rescale(*qa)
    *cb, ub = rescale(*qb)
    dot, vec = C.relative_vector(ca, cb)
    dot = jnp.where((ua > 0) & (ub > 0), dot, jnp.nan)  # a zero q_b has no rotation (vec is rounding)
    turn = rotation_offset((dot, *vec), rotate(qa, x))
    err = C.sumsq(*(o + (sb - sa) for o, sa, sb in zip(turn, ta, tb)))
    # relative to the largest (exact): weights of 3e38 gave 0 in float32 (Σ w overflowed to inf)
    weights = relative_weights(jnp.broadcast_to(weights, batch + (m,)).astype(work))
    return (jnp.sum(weights * err, axis=-1) / jnp.sum(weights, axis=-1)).astype(dtype)
