"""Rotation and pose losses for gradient-based fitting, `(..., 4)` in, `(...)` out.

Every loss is sign-invariant (`q` and `−q` are the same orientation), batched by broadcasting,
and keeps float32/float64. Which to choose, by the behaviour of the gradient:

| loss | value for a rotation error θ | at θ = 0 | at θ = π |
|---|---|---|---|
| `geodesic` | θ | cone: gradient 0 (a subgradient) | kink: gradient 0 across it |
| `geodesic_squared` | θ² | smooth, exact Hessian `2·I` in the rotation vector | kink |
| `chordal` | `‖R − R̂‖_F = 2√2 sin(θ/2)` | cone: gradient 0 | smooth |
| `chordal_squared` | `8 sin²(θ/2)` | smooth | smooth |
| `quaternion_distance` | `1 − ⟨q̂, p̂⟩² = sin²(θ/2)` | smooth | smooth |
| `point_transfer` | mean `‖(R x + t) − (R̂ x + t̂)‖²` | smooth | smooth |

"Cone" and "kink" are properties of the function, not of the code: θ is not differentiable at
θ = 0 (it behaves as `|δ|`), and at θ = π it is a maximum reached from both sides of the
double cover. There jaxquat returns the minimal-norm subgradient, exactly 0, never NaN: at
θ = 0 whenever `p` is bit-identical to `q`, `−q` or `q` times a power of two (the relative
rotation is computed from the difference `p ∓ q`, exactly 0 there whatever XLA contracts into
fused multiply-adds, eager, under `jit` and under `vmap`), and at θ = π wherever the computed
`⟨q, p⟩` is exactly 0 (`jaxquat.angle_between` says when it is not). Inputs equal
only up to rounding are a point 1e-16 away, where the gradient of a cone has its full slope in
some direction. For Hessians, Gauss–Newton, or a gradient that vanishes smoothly at a perfect
match, use a squared loss. All losses are invariant to the scale of non-zero inputs at any
magnitude, from the smallest normal number to the largest finite one (unnormalised network
outputs are fine); a zero quaternion or a NaN component gives NaN (never a perfect score).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._algebra import angle_between, angle_between_squared, rotate
from ._public import public
from ._safe import power_of_two_scale, relative_weights, rescale, sqrt0
from ._shapes import batch_shape, prepare, quats

Scalar = Float[Array, "*batch"]

_CHORDAL_SQ_PER_SIN_SQ = 8.0  # ‖R(a) − R(b)‖²_F = 6 − 2 tr(Rᵀ R̂) = 4 − 4 cos θ = 8 sin²(θ/2)


@public()
def geodesic(q: ArrayLike, p: ArrayLike) -> Scalar:
    """Geodesic angle θ between the orientations, in `[0, π]` (`jaxquat.angle_between`).

    Examples:
        >>> import jaxquat as jq
        >>> a, b = jq.from_axis_angle([1.0, 0.0, 0.0], 0.3), jq.identity()
        >>> print(jq.losses.geodesic(a, b).round(6))
        0.3
    """
    return angle_between(*quats("losses.geodesic", q=q, p=p))


@public()
def geodesic_squared(q: ArrayLike, p: ArrayLike) -> Scalar:
    """θ², smooth at a perfect match (exact Hessian; `jaxquat.angle_between_squared`).

    Examples:
        >>> import jaxquat as jq
        >>> a, b = jq.from_axis_angle([1.0, 0.0, 0.0], 0.3), jq.identity()
        >>> print(jq.losses.geodesic_squared(a, b).round(6))
        0.09
    """
    return angle_between_squared(*quats("losses.geodesic_squared", q=q, p=p))


@public()
def quaternion_distance(q: ArrayLike, p: ArrayLike) -> Scalar:
    """`1 − ⟨q̂, p̂⟩²` with `q̂ = q/‖q‖`: equal to `sin²(θ/2)`, in `[0, 1]`, smooth everywhere.

    Computed as `‖vec(p q*)‖² / (‖q‖²‖p‖²)` (Lagrange's identity), which keeps full relative
    precision for small θ, where `1 − ⟨q, p⟩²` would cancel. A rational function of the inputs,
    so its gradient and Hessian are exact at θ = 0 and θ = π alike.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> a = jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi / 2)
        >>> print(jq.losses.quaternion_distance(a, -jq.identity()).round(6))  # sin²(45°)
        0.5
    """
    return _sin_sq_half(*quats("losses.quaternion_distance", q=q, p=p))


def _sin_sq_parts(q, p):
    # ‖q‖²‖p‖² − ⟨q, p⟩² = ‖vec(p q*)‖² (Lagrange's identity): summing squares of the vector part
    # keeps full relative precision as θ → 0, where `1 − ⟨q̂, p̂⟩²` cancels to ~eps/θ². Rescaled
    # inputs keep the squares finite; `relative_vector` makes the vector exactly 0 at a match.
    *qc, _ = rescale(*C.unstack(q))
    *pc, _ = rescale(*C.unstack(p))
    return _sin_sq_scaled(qc, pc, C.sumsq(*qc) * C.sumsq(*pc))


def _sin_sq_scaled(qc, pc, den):
    """`‖vec(p q*)‖² / den` on rescaled components, `den = ‖qc‖²‖pc‖²`; NaN where `den` is 0."""
    return _sin_sq_ratio(_vec_sq(qc, pc), den)


def _vec_sq(qc, pc):
    return C.sumsq(*C.relative_vector(qc, pc)[1])


def _sin_sq_ratio(v2, den):
    # a zero `p` left `vec((p ∓ q) q*)` non-zero: `v²/0` was inf (chordal(q, 0) = inf), not NaN
    return jnp.where(den == 0, jnp.nan, v2 / den)


@jax.custom_jvp
def _sin_sq_half(q, p):
    return _sin_sq_parts(q, p)


@_sin_sq_half.defjvp
def _sin_sq_half_jvp(primals, tangents):
    s, _, grad_q, grad_p = _sin_sq_and_gradients(*primals)
    return s, _contract(grad_q, grad_p, *tangents)


@jax.custom_jvp
def _chordal(q, p):
    return sqrt0(_CHORDAL_SQ_PER_SIN_SQ * _sin_sq_parts(q, p))


@_chordal.defjvp
def _chordal_jvp(primals, tangents):
    # `√(8 s)` composed into the rule: `d√(8 s) = 4 ds / √(8 s)`, and 0 at the cone's apex s = 0
    # (sqrt0's subgradient). Composing `sqrt0` with `_sin_sq_half`'s rule added a loop over the
    # inputs for the value and one for its reciprocal root (the slope takes `s` as a product with
    # the rule's one reciprocal, so reverse mode, which drops the value, divides once per row).
    s, s_for_slope, grad_q, grad_p = _sin_sq_and_gradients(*primals)
    zero = s_for_slope == 0
    slope = jnp.where(zero, 0.0, 4.0 * lax.rsqrt(jnp.where(zero, 1.0, _CHORDAL_SQ_PER_SIN_SQ * s_for_slope)))
    return sqrt0(_CHORDAL_SQ_PER_SIN_SQ * s), slope * _contract(grad_q, grad_p, *tangents)


def _contract(grad_q, grad_p, dq, dp):
    # whole rows: reverse mode transposes this into one broadcast product per cotangent, written
    # row by row (per-component coefficients transposed into pads summed over column slices)
    return jnp.sum(grad_q * dq, axis=-1) + jnp.sum(grad_p * dp, axis=-1)


def _sin_sq_and_gradients(q, p):
    """`(s, s', ∂s/∂q, ∂s/∂p)` for `s = 1 − ⟨q, p⟩²/(‖q‖²‖p‖²)`, the gradients as `(..., 4)` rows.

    `s` is `_sin_sq_parts`'s value bit for bit; `s'` the same up to one rounding, a product with
    the rule's reciprocal instead of a divide (for factors that reverse mode needs, where the
    value itself is dropped).

    With `d = q − c p` (`c = sign⟨q, p⟩`) and `g = 2⟨q, p⟩/(‖q‖²‖p‖²)`,
    `∂s/∂q = |g| (d − ⟨d, q⟩ q/‖q‖²)` and `∂s/∂p = −g (d − ⟨d, p⟩ p/‖p‖²)`, on the rescaled
    components `q·2^-kq`, `p·2^-kp` (times their scale `2^-k`).

    `d` is exactly 0 at a match (`p` bit-identical to `±q` after the rescale, which makes `2q`
    identical to `q`), and with it both gradients, whatever XLA contracts into fused
    multiply-adds. Per row: two dot products, one divide, six factors, then `a d − b x` on
    whole rows, `d` rebuilt from the `(..., 4)` inputs as `q·2^-kq − c·2^-kp·p` (both products
    exact, so a fused multiply-add rounds nothing and `d` stays exactly 0). Autodiff of the
    value ran chordal's gradient at ~30x its forward, a rule built on `vec(p q*)` at ~20x, the
    rule on components at ~13x, this one at ~4-6x (0.4-0.5x the rule on components in
    interleaved runs, benchmarks/results/ab_hostile_cpu.md). Differentiable again (Hessians).
    """
    qr, pr = C.unstack(q), C.unstack(p)
    (sq, _), (sp, _) = (power_of_two_scale(functools.reduce(jnp.maximum, [jnp.abs(x) for x in r])) for r in (qr, pr))
    qc, pc = [x * sq for x in qr], [x * sp for x in pr]
    dot = C.dot(qc, pc)
    c = jnp.where(dot < 0, -1.0, 1.0).astype(dot.dtype)
    d = [x - c * y for x, y in zip(qc, pc)]
    nq, np_ = C.sumsq(*qc), C.sumsq(*pc)
    r = 1.0 / (nq * np_)  # the one divide: XLA:CPU gives each divide its own loop over the inputs
    g = 2.0 * dot * r
    # `2^-k` is `1/2^k` exactly, so multiplying by it is dividing by the unscale
    # (the factors carry one 2^-k each: 2^-2k overflows float32 for inputs below ~1e-19)
    aq, bq = jnp.abs(g) * sq, jnp.abs(g) * C.dot(d, qc) * np_ * r * sq
    ap, bp = -g * sp, -g * C.dot(d, pc) * nq * r * sp
    col = lambda x: x[..., None]  # noqa: E731
    q_row, p_row = q * col(sq), p * col(sp)
    d_row = q_row - col(c) * p_row
    grad_q = col(aq) * d_row - col(bq) * q_row
    grad_p = col(ap) * d_row - col(bp) * p_row
    # the value from these scaled components (the same numbers as `_sin_sq_parts`): calling
    # `_sin_sq_half` again rescaled both inputs a second time, and with its zero test the
    # gradient ran 2x slower (benchmarks/ab_hostile.py)
    v2 = _vec_sq(qc, pc)
    s_product = jnp.where(r == jnp.inf, jnp.nan, v2 * r)
    return _sin_sq_ratio(v2, nq * np_), s_product, grad_q, grad_p


@public()
def chordal_squared(q: ArrayLike, p: ArrayLike) -> Scalar:
    """`‖R(q) − R(p)‖²_F = 8 sin²(θ/2)`, in `[0, 8]`, smooth everywhere.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> a = jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi)
        >>> m = jq.to_matrix(a) - jq.to_matrix(jq.identity())
        >>> print(jq.losses.chordal_squared(a, jq.identity()).round(5), (m * m).sum().round(5))
        8.0 8.0
    """
    return _CHORDAL_SQ_PER_SIN_SQ * _sin_sq_half(*quats("losses.chordal_squared", q=q, p=p))


@public()
def chordal(q: ArrayLike, p: ArrayLike) -> Scalar:
    """Chordal distance `‖R(q) − R(p)‖_F = 2√2 sin(θ/2)`, in `[0, 2√2]`; gradient 0 at θ = 0.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> a = jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi)
        >>> print(jq.losses.chordal(a, jq.identity()).round(5))  # 2√2
        2.82843
    """
    return _chordal(*quats("losses.chordal", q=q, p=p))


@public()
def point_transfer(
    q: ArrayLike,
    t: ArrayLike,
    q_target: ArrayLike,
    t_target: ArrayLike,
    points: ArrayLike,
    weights: ArrayLike | None = None,
) -> Scalar:
    """Weighted mean squared distance between the points moved by two poses, shape `(...)`.

    `Σᵢ wᵢ ‖(R(q) xᵢ + t) − (R(q_target) xᵢ + t_target)‖² / Σᵢ wᵢ` over the points
    `xᵢ` (axis −2), with `wᵢ = 1` by default. It weighs the rotation error by the extent of the
    object (a rotation about an axis the points lie on costs nothing, as it should for a
    symmetric object) and is smooth everywhere (quadratic in the matrices).

    Args:
        q: `(..., 4)` the rotation of the pose (scale-invariant).
        t: `(..., 3)` its translation.
        q_target: `(..., 4)` the target rotation.
        t_target: `(..., 3)` the target translation.
        points: `(..., M, 3)` points in the object frame.
        weights: `(..., M)` non-negative, or None.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> x = jnp.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        >>> q = jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi)
        >>> print(jq.losses.point_transfer(q, jnp.zeros(3), jq.identity(), jnp.zeros(3), x))
        4.0
    """
    q, t, q_target, t_target = prepare(
        "losses.point_transfer", q=(q, 4), t=(t, 3), q_target=(q_target, 4), t_target=(t_target, 3)
    )
    points = jnp.asarray(points, q.dtype)
    if points.ndim < 2 or points.shape[-1] != 3:
        raise ValueError(
            f"jaxquat.losses.point_transfer: `points` must have shape (..., M, 3), got shape {points.shape}."
        )
    if weights is None:
        weights = jnp.ones(points.shape[:-1], q.dtype)
    weights = jnp.asarray(weights, q.dtype)
    if weights.shape[-1:] != points.shape[-2:-1]:
        raise ValueError(
            f"jaxquat.losses.point_transfer: `weights` must have shape (..., {points.shape[-2]}), "
            f"got shape {weights.shape}."
        )
    batch = batch_shape(
        "losses.point_transfer", poses=q.shape[:-1], points=points.shape[:-2], weights=weights.shape[:-1]
    )
    m = points.shape[-2]
    points = jnp.broadcast_to(points, batch + (m, 3))
    weights = jnp.broadcast_to(weights, batch + (m,))
    q, t, q_target, t_target = (
        jnp.broadcast_to(x[..., None, :], batch + (1, x.shape[-1])) for x in (q, t, q_target, t_target)
    )
    moved = rotate(q, points) + t
    moved_target = rotate(q_target, points) + t_target
    err = jnp.sum((moved - moved_target) ** 2, axis=-1)
    weights = relative_weights(weights)  # Σ w overflowed for weights near finfo.max (NaN)
    return jnp.sum(weights * err, axis=-1) / jnp.sum(weights, axis=-1)


# Pose losses on `(..., 7)` poses live with the pose algebra (jaxquat/pose/_losses.py).
from .pose._losses import pose_geodesic as pose_geodesic  # noqa: E402
from .pose._losses import pose_geodesic_squared as pose_geodesic_squared  # noqa: E402
from .pose._losses import pose_point_transfer as pose_point_transfer  # noqa: E402
