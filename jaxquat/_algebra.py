"""Quaternion algebra: products, inverses, rotation of points, distances.

Quaternions are `(..., 4)` arrays, scalar-first `[w, x, y, z]`, Hamilton convention
(`i j = k`), acting on points actively: `rotate(q, p) = q [0, p] q^-1`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._public import public
from ._safe import (
    abs0,
    atan2_nonneg,
    atan_ratio_series,
    rescale,
    rescale_split,
    series_threshold,
    sin_cos,
    sqrt0,
    written_out,
)
from ._shapes import as_floats, float_dtype, prepare, quats

Quat = Float[Array, "*batch 4"]
Vec3 = Float[Array, "*batch 3"]
Scalar = Float[Array, "*batch"]


def identity(shape: int | tuple[int, ...] = (), dtype=None) -> Quat:
    """The identity rotation `[1, 0, 0, 0]`, broadcast to `shape + (4,)`.

    Args:
        shape: leading (batch) shape; an int `n` means `(n,)`, as in NumPy.
        dtype: floating dtype; the default float dtype when None.

    Examples:
        >>> import jaxquat as jq
        >>> jq.identity((2,)).shape, jq.identity(5).shape
        ((2, 4), (5, 4))
    """
    dtype = float_dtype(0.0) if dtype is None else dtype
    one = jnp.array([1, 0, 0, 0], dtype=dtype)
    return jnp.broadcast_to(one, batch_tuple(shape) + (4,))


def batch_tuple(shape, name: str = "identity") -> tuple[int, ...]:
    """A batch shape as a tuple: an int `n` is `(n,)`, as NumPy's `zeros(n)` reads it.

    Raises:
        ValueError: naming `jaxquat.<name>`, for a negative or non-integer size.
    """
    try:
        out = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
    except TypeError:
        out = (shape,)  # a float or another scalar: reported below
    if not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 0 for n in out):
        raise ValueError(f"jaxquat.{name}: `shape` must be a non-negative int or a tuple of them, got {shape!r}")
    return tuple(int(n) for n in out)


@public()
def norm(q: ArrayLike) -> Scalar:
    """Euclidean norm `sqrt(w² + x² + y² + z²)`, shape `(...)`.

    The gradient at the zero quaternion is 0 (the minimal-norm subgradient), not NaN. Exact at
    any magnitude (components are rescaled by a power of two before squaring, as `hypot` does);
    a NaN component gives NaN, an infinite one inf.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.norm([1.0, 2.0, 2.0, 4.0]))
        5.0
    """
    q = quats("norm", q=q)
    *c, unscale = rescale(*C.unstack(q))
    return sqrt0(C.sumsq(*c)) * unscale


@public()
def normalize(q: ArrayLike) -> Quat:
    """Unit quaternion `q / ‖q‖`, shape `(..., 4)`. The zero quaternion gives NaN (policy).

    Exact for every finite non-zero norm, from the smallest normal number to the largest finite
    one (rescaled by a power of two before squaring); NaN or inf components give NaN.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.normalize([0.0, 0.0, 0.0, 2.0]))
        [0. 0. 0. 1.]
    """
    q = quats("normalize", q=q)
    # The rescaled components divided by their norm. The raw ones times `1/‖q‖` gave 0 for
    # float32 norms above 2^126 (that reciprocal is subnormal, flushed by XLA:CPU); a product
    # with `1/sqrt` ran 3x slower (XLA:CPU made it an `rsqrt` recomputed per output component).
    c, for_norm, _, _ = rescale_split(*C.unstack(q))
    n = jnp.sqrt(C.sumsq(*for_norm))
    return C.stack(*(ci / n for ci in c))


@public()
def conjugate(q: ArrayLike) -> Quat:
    """Conjugate `q* = [w, -x, -y, -z]`, shape `(..., 4)`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.conjugate([1.0, 2.0, 3.0, 4.0]))
        [ 1. -2. -3. -4.]
    """
    q = quats("conjugate", q=q)
    w, x, y, z = C.unstack(q)
    return C.stack(w, -x, -y, -z)


@public()
def inverse(q: ArrayLike) -> Quat:
    """True multiplicative inverse `q⁻¹ = q* / ‖q‖²`, shape `(..., 4)`.

    Valid for every non-zero `q`, unit or not: `multiply(q, inverse(q)) == identity()`.
    (The design notes misprint this as `q*/‖q‖`, which is the inverse only for unit q.)
    The zero quaternion gives NaN (policy); exact wherever `q⁻¹` is a normal number (squares
    are taken of components rescaled by a power of two).

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.inverse([0.0, 0.0, 0.0, 2.0]))
        [ 0.  0.  0. -0.5]
    """
    q = quats("inverse", q=q)
    w, x, y, z, unscale = rescale(*C.unstack(q))
    den = C.sumsq(w, x, y, z) * unscale  # q = unscale · c, so q*/‖q‖² = c*/(unscale ‖c‖²)
    return C.stack(w / den, -x / den, -y / den, -z / den)


@public()
def multiply(a: ArrayLike, b: ArrayLike) -> Quat:
    """Hamilton product `a b`, shape `broadcast(a, b)`.

    `[aw bw - a·b, aw b + bw a + a × b]` for `a = [aw, a]`, `b = [bw, b]`.  Rotating by `b`
    after `a` is `multiply(b, a)`.  `‖a b‖ = ‖a‖ ‖b‖`.

    Examples:
        >>> import jaxquat as jq
        >>> i, j = [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]
        >>> print(jq.multiply(i, j))  # i j = k
        [0. 0. 0. 1.]
    """
    a, b = quats("multiply", a=a, b=b)
    return C.stack(*C.hamilton(C.unstack(a), C.unstack(b)))


@public()
def dot(a: ArrayLike, b: ArrayLike) -> Scalar:
    """4D dot product `aw bw + ax bx + ay by + az bz`, shape `broadcast(a, b)[:-1]`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.dot([1.0, 2.0, 0.0, 0.0], [3.0, 4.0, 5.0, 6.0]))
        11.0
    """
    a, b = quats("dot", a=a, b=b)
    return jnp.sum(a * b, axis=-1)


@public()
def rotate(q: ArrayLike, v: ArrayLike) -> Vec3:
    """Rotate points actively: the vector part of `q [0, v] q⁻¹`, shape `broadcast(q, v)`.

    Computed as `v + w t + u × t` with `t = 2 (u × v) / ‖q‖²` for `q = [w, u]`, which is
    invariant to the scale of a non-zero `q`, exactly so from the smallest normal norm to the
    largest finite one (`q` is rescaled by a power of two before squaring). The zero quaternion
    and NaN or inf components give NaN. When a single quaternion rotates a batch of points, its
    3×3 matrix is formed once and applied (faster).

    Args:
        q: `(..., 4)` quaternions.
        v: `(..., 3)` points; leading axes broadcast against `q`'s.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> q = jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi / 2)
        >>> print(jq.rotate(q, [1.0, 0.0, 0.0]))  # x -> y about z
        [0. 1. 0.]
    """
    if np.ndim(q) == 1 and np.ndim(v) > 1:
        return _rotate_by_one(q, v)
    q, v = prepare("rotate", q=(q, 4), v=(v, 3))
    return _rotate(q, v)


@jax.custom_jvp
def _rotate(q, v):
    (w, *u), for_norm, _, _ = rescale_split(*C.unstack(q))  # one fused loop (see rescale_split)
    p = C.unstack(v)
    scale = 2.0 / C.sumsq(*for_norm)
    t = tuple(scale * c for c in C.cross(u, p))
    ut = C.cross(u, t)
    return C.stack(*(pi + w * ti + ci for pi, ti, ci in zip(p, t, ut)))


@_rotate.defjvp
def _rotate_jvp(primals, tangents):
    # d(R v) = R dv + ω × (R v), with ω the spatial angular velocity of q/‖q‖ along dq: a few
    # tangent-linear products on the rescaled components (both copies, so XLA keeps each pass one
    # loop). Autodiff through the kernel ran the gradient 1.4x slower (benchmarks/gradients.py)
    (q, v), (dq, dv) = primals, tangents
    out = _rotate(q, v)
    (w, *u), _, s, omega = spin_of(q, dq)
    dv = C.tangent_components(dv)
    t = tuple(s * c for c in C.cross(u, dv))
    rotated_dv = (dvi + w * ti + ci for dvi, ti, ci in zip(dv, t, C.cross(u, t)))
    spin = C.cross(omega, C.unstack(out))
    return out, C.stack(*(a + b for a, b in zip(rotated_dv, spin)))


def spin_of(q, dq):
    """`(c, c_norm, 2/‖c‖², ω)` for rotate's and to_matrix's rules: `c`, `c_norm` the two copies
    of `q`'s rescaled components (`rescale_split`), `ω` the angular velocity of `q/‖q‖` along
    `dq` (`C.angular_velocity`, with `dq` rescaled by the same power of two)."""
    c, for_norm, _, scale = rescale_split(*C.unstack(q))
    s = 2.0 / C.sumsq(*for_norm)
    dw, *du = (x * scale for x in C.tangent_components(dq))
    return c, for_norm, s, C.angular_velocity(c[0], c[1:], dw, du, s)


def _rotate_by_one(q, v):
    """One rotation, many points: the 9 matrix entries once, then 9 multiply-adds per point."""
    q, v = as_floats(q, v)
    q, v = quats("rotate", q=q), prepare("rotate", v=(v, 3))
    *c, _ = rescale(*C.unstack(q))
    m = C.matrix_entries(*c)
    p = C.unstack(v)
    return C.stack(*(m[i][0] * p[0] + m[i][1] * p[1] + m[i][2] * p[2] for i in range(3)))


@public()
def difference(a: ArrayLike, b: ArrayLike) -> Quat:
    """Angular displacement `d = b a⁻¹`, the rotation with `d a = b`, shape `broadcast(a, b)`.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> a = jq.from_axis_angle([0.0, 0.0, 1.0], 0.25)
        >>> b = jq.from_axis_angle([0.0, 0.0, 1.0], 1.0)
        >>> print(jq.angle(jq.difference(a, b)))
        0.75
    """
    a, b = quats("difference", a=a, b=b)
    ac, for_norm, _, scale_a = rescale_split(*C.unstack(a))  # one fused loop (see rescale_split)
    *bc, ub = rescale(*C.unstack(b))
    # b a⁻¹ = (bc ac⁻¹) · 2^(kb − ka) on the rescaled components: a⁻¹ itself is subnormal, which
    # XLA:CPU flushes to 0, for float32 ‖a‖ > 2^126 (the rotation was lost). `ac⁻¹` keeps the
    # form `ac* (1/‖ac‖²)`: a product formed as `(bc ac*)/‖ac‖²` is exactly 0 in its vector part
    # at a == b, which changed which values reach power's series there, and a jitted Hessian of
    # the algebraic slerp at q0 == q1 came out wrong when compiled at XLA's optimisation level 0
    # (the test suite's setting; right at the default level). One reciprocal, not four divides:
    # XLA:CPU gives each divide its own loop over the input.
    r = 1.0 / C.sumsq(*for_norm)
    aw, ax, ay, az = ac
    inv = (aw * r, -ax * r, -ay * r, -az * r)
    return C.stack(*C.hamilton(bc, inv)) * (ub * scale_a)[..., None]


@public()
def canonicalize(q: ArrayLike) -> Quat:
    """The one of `q`, `-q` whose first non-zero component is positive (so `w ≥ 0`).

    Both represent the same rotation; ties at `w = 0` are broken by x, then y, then z, so the
    representative is unique.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.canonicalize([-0.5, 0.5, -0.5, 0.5]))
        [ 0.5 -0.5  0.5 -0.5]
    """
    q = quats("canonicalize", q=q)
    w, x, y, z = C.unstack(q)
    lead = jnp.where(w != 0, w, jnp.where(x != 0, x, jnp.where(y != 0, y, z)))
    return jnp.where((lead < 0)[..., None], -q, q)


def _half_angle_parts(w, n2):
    """The pieces of `α = atan2(‖v‖, |w|)` (`n2 = ‖v‖²`) shared by `_half_angle(_sq)`.

    Returns `(series, n2s, k, alpha)`: where `series` (small angles, `n2 < s₀ w²`), `α = √n2 · k`
    with `k = atan(r)/r / |w|` a Taylor polynomial in `r² = n2/w²` (smooth, exact derivatives at
    the identity); elsewhere `α = atan2(√n2, |w|)` directly, not `√n2 · (atan2/√n2)`, so that at
    θ = π (`w = 0`) the derivative is exactly 0 (`abs0`'s derivative at 0 is 0, and
    `∂atan2(n, 0)/∂n = 0`): the minimal-norm subgradient of the ridge of the double cover, not the
    one-sided slope ±2/‖v‖ of one sheet. The zero quaternion (and NaN) gives NaN.
    """
    aw = abs0(w)
    series = (aw > 0) & (n2 < series_threshold(n2.dtype) * aw * aw)
    ws = jnp.where(series, aw, jnp.ones_like(aw))
    n2s = jnp.where(series, n2, jnp.zeros_like(n2))
    k = atan_ratio_series(n2s / (ws * ws)) / ws
    n = jnp.sqrt(jnp.where(series, jnp.ones_like(n2), n2))
    alpha = jnp.where(aw + n2 > 0, atan2_nonneg(n, aw), jnp.nan)  # zero or NaN input: NaN
    return series, n2s, k, alpha


def _half_angle(w, n2):
    """`atan2(‖v‖, |w|)`: smooth away from 0 and π, gradient 0 at the identity and at θ = π."""
    series, n2s, k, alpha = _half_angle_parts(w, n2)
    return jnp.where(series, sqrt0(n2s) * k, alpha)


def _half_angle_sq(w, n2):
    """`atan2(‖v‖, |w|)²`, smooth at the identity (no square root taken there: exact Hessian)."""
    series, n2s, k, alpha = _half_angle_parts(w, n2)
    return jnp.where(series, n2s * k * k, alpha * alpha)


@public()
def angle_squared(q: ArrayLike) -> Scalar:
    """Squared rotation angle `θ²`, shape `(...)`: smooth at the identity, unlike `angle(q)**2`.

    `angle(q) ** 2` has the right value and gradient but a zero Hessian at θ = 0, because the
    derivative of the cone `θ` at its tip cannot be represented linearly; this function computes
    `4 ‖v‖² (atan2(‖v‖, |w|)/‖v‖)²` directly, so its Hessian there is exact.

    Examples:
        >>> import jax, jaxquat as jq
        >>> print(jax.hessian(jq.angle_squared)(jq.identity()).diagonal())  # 8 = 2 · 2²
        [0. 8. 8. 8.]
    """
    q = quats("angle_squared", q=q)
    w, x, y, z, _ = rescale(*C.unstack(q))
    return 4.0 * _half_angle_sq(*written_out(w, C.sumsq(x, y, z)))


@public()
def angle(q: ArrayLike) -> Scalar:
    """Rotation angle `θ = 2 atan2(‖v‖, |w|)` in `[0, π]`, shape `(...)`.

    `q` and `-q` give the same angle; invariant to the scale of `q` at any magnitude. At the
    identity the angle has a cone (like `|x|`) and at θ = π a ridge (the two sheets `±q` meet);
    the gradient at both is exactly 0, the minimal-norm subgradient. Zero or NaN input: NaN.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.angle(jq.from_axis_angle([1.0, 0.0, 0.0], 3.0)))
        3.0
    """
    q = quats("angle", q=q)
    w, x, y, z, _ = rescale(*C.unstack(q))
    return 2.0 * _half_angle(*written_out(w, C.sumsq(x, y, z)))  # read once by the kernel's stages


@public()
def angle_between(a: ArrayLike, b: ArrayLike) -> Scalar:
    """Geodesic distance `angle(b a*)` between two orientations, in `[0, π]`, shape `(...)`.

    Sign-invariant (`a` and `-a` are the same orientation) and scale-invariant at any magnitude.
    Its gradient is exactly 0 at a perfect match — `b` bit-identical to `a`, `−a`, or `a` times
    a power of two (`2a`) — eager, under `jit` and under `vmap`: `vec(b a*)` is computed from
    the difference `b ∓ a`, which is exactly 0 there whatever the compiler contracts. At
    θ = π the gradient is exactly 0 too (the minimal-norm subgradient of the ridge) wherever the
    computed `⟨a, b⟩` is exactly 0 (e.g. `a = [1, 0, 0, 0]`, `b = [0, 1, 0, 0]`). A pair
    orthogonal only in exact arithmetic, such as `[.6, .8, 0, 0]` and `[−.8, .6, 0, 0]`, can
    compute `⟨a, b⟩ = ±1e-8` (a fused multiply-add keeps one product's rounding): that is a
    point on one sheet, 1e-8 from the ridge, and gets that sheet's one-sided slope, as `|x|` at
    `x = 1e-8` has slope 1. A zero or NaN input gives NaN.

    Examples:
        >>> import jaxquat as jq
        >>> a = jq.from_axis_angle([0.0, 1.0, 0.0], 0.5)
        >>> b = jq.from_axis_angle([0.0, 1.0, 0.0], -0.5)
        >>> print(jq.angle_between(a, b))
        1.0
    """
    a, b = quats("angle_between", a=a, b=b)
    return _angle_between(a, b)


@jax.custom_jvp
def _angle_between(a, b):
    return 2.0 * _half_angle(*_relative_w_n2(a, b))


@_angle_between.defjvp
def _angle_between_jvp(primals, tangents):
    """`dθ = 2 (|w| v̂·dv − sign(w) ‖v‖ dw) / (‖v‖² + w²)` for `(w, v) = b a*` (rescaled).

    Autodiff of the value's branches (series, float32 atan polynomial, selects) ran the gradient
    at ~9x the forward; this rule is a few products of the forward's intermediates, contracted
    with the tangents by `row_dot`. In components: `∂θ/∂b = k₁ [0, v̂] a − k₂ a` and
    `∂θ/∂a = −k₁ [0, v̂] b − k₂ b` (`k₁ = 2|w|/den`, `k₂ = 2 sign(w) ‖v‖/den`; the scaled
    components' gradients times the scale `2^-k`). Exactly 0 at a match (`v = 0`: `v̂` is taken
    as 0) and at θ = π (`w = 0`), as documented; differentiable again for Hessians.
    """
    (a, b), (da, db) = primals, tangents
    ca, ua, cb, ub, w, v = _relative_parts(a, b)
    w, n2 = written_out(w, C.sumsq(*v))
    has_v = n2 != 0
    n = jnp.sqrt(jnp.where(has_v, n2, jnp.ones_like(n2)))
    vh = tuple(jnp.where(has_v, c / n, jnp.zeros_like(c)) for c in v)
    den = n2 + w * w
    k1 = 2.0 * abs0(w) / den
    k2 = jnp.where(has_v, 2.0 * jnp.sign(w) * n, jnp.zeros_like(n)) / den
    xa, xb = C.pure_times(vh, ca), C.pure_times(vh, cb)
    grad_b = tuple((k1 * x - k2 * c) / ub for x, c in zip(xa, ca))
    grad_a = tuple((-k1 * x - k2 * c) / ua for x, c in zip(xb, cb))
    return _angle_between(a, b), C.row_dot(grad_a, da) + C.row_dot(grad_b, db)


def _relative_parts(a, b):
    """`(a 2^-j, 2^j, b 2^-k, 2^k, w, vec)` with `(w, vec)` of `b a*` from the rescaled inputs.

    Exact zeros at `b = ±a·2^k`. `w` is NaN if `a` or `b` is zero (their rescale factor is 0):
    `vec((0 − a) a*)` is only rounding, which the angle would read as θ = π; and if `⟨a, b⟩` is
    infinite.
    """
    *ca, ua = rescale(*C.unstack(a))
    *cb, ub = rescale(*C.unstack(b))
    w, v = C.relative_vector(ca, cb)
    # infinite `⟨a, b⟩`: NaN (atan2(inf, inf) would read as a finite angle)
    return ca, ua, cb, ub, jnp.where((ua > 0) & (ub > 0) & (jnp.abs(w) < jnp.inf), w, jnp.nan), v


def _relative(a, b):
    """`(w, vec)` of `b a*` for `a`, `b` each rescaled (see `_relative_parts`)."""
    return _relative_parts(a, b)[4:]


def _relative_w_n2(a, b):
    """`(w, ‖vec‖²)` of `b a*` (`_relative`), each written out once for the angle kernel.

    (`_safe.written_out`): the kernel's stages (series test, square root, atan polynomial,
    selects) then read two per-row values instead of re-reading both inputs and recomputing
    `b a*` in each of its ~7 loops.
    """
    w, v = _relative(a, b)
    return written_out(w, C.sumsq(*v))


@public()
def angle_between_squared(a: ArrayLike, b: ArrayLike) -> Scalar:
    """Squared geodesic distance `angle_between(a, b)²`, smooth (exact Hessian) at `a == b`.

    The loss to use for second-order methods or Hessians at a perfect match. Same formulation
    as `angle_between` (gradient exactly 0 at a match and at θ = π, any magnitude).

    Examples:
        >>> import jaxquat as jq
        >>> a = jq.from_axis_angle([0.0, 1.0, 0.0], 0.5)
        >>> print(jq.angle_between_squared(a, jq.identity()))
        0.25
    """
    a, b = quats("angle_between_squared", a=a, b=b)
    return 4.0 * _half_angle_sq(*_relative_w_n2(a, b))


@public()
def from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> Quat:
    """`[cos(θ/2), sin(θ/2) n̂]` with `n̂ = axis / ‖axis‖`, shape `broadcast(axis, angle)`.

    Args:
        axis: `(..., 3)` rotation axis, normalised inside at any magnitude (a zero, NaN or
            inf axis gives NaN, by policy).
        angle: `(...)` angle θ in radians, right-hand rule about the axis.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> print(jq.from_axis_angle([0.0, 0.0, 2.0], jnp.pi))
        [0. 0. 0. 1.]
    """
    axis, angle = prepare("from_axis_angle", axis=(axis, 3), angle=(angle, ()))
    # float32: the polynomial sin/cos for |θ/2| < SINCOS_LIMIT (XLA's do not vectorise); larger
    # angles, and float64, take XLA's. 11.5 -> 3.4 ms per 1e6 rows (a fused copy: 0.6 ms)
    sin_h, cos_h = sin_cos(0.5 * angle)
    a, for_norm, _, _ = rescale_split(*C.unstack(axis))  # `rescale`'s values; one loop (6.6 -> 3.4 ms)
    n2 = C.sumsq(*for_norm)
    k = sin_h / jnp.sqrt(n2)
    w = jnp.where(n2 > 0, cos_h, jnp.nan)  # zero axis: NaN in every component
    return C.stack(w, *(k * c for c in a))


@public()
def to_axis_angle(q: ArrayLike) -> tuple[Vec3, Scalar]:
    """`(axis, angle)` of the rotation: unit axis `(..., 3)`, angle `(...)` in `[0, π]`.

    `q` is canonicalised to `w ≥ 0` first, so the angle is the shortest. At θ = 0 the axis is
    undefined; `[1, 0, 0]` is returned there, with zero (finite) gradient. Scale-invariant at
    any magnitude; the zero quaternion and NaN components give NaN in both outputs. The angle has a cone
    at θ = 0 like `|x|`, so neither output is differentiable there: use `to_rotvec`, which is
    smooth at the identity, when a derivative through θ = 0 is needed.

    Examples:
        >>> import jaxquat as jq
        >>> axis, angle = jq.to_axis_angle(jq.from_axis_angle([0.0, 3.0, 4.0], 0.5))
        >>> print(axis.round(4), angle)
        [0.  0.6 0.8] 0.5
    """
    q = quats("to_axis_angle", q=q)
    w, x, y, z, _ = rescale(*C.unstack(q))
    w, n2 = written_out(w, C.sumsq(x, y, z))  # read once by the angle's stages and the axis
    sign = jnp.where(w < 0, -1.0, 1.0).astype(q.dtype) + 0.0 * w  # a NaN w leaves the sign unknown: NaN
    has_axis = n2 != 0  # not `n2 > 0`: NaN must reach the axis
    inv_n = 1.0 / jnp.sqrt(jnp.where(has_axis, n2, jnp.ones_like(n2)))
    default = jnp.where(jnp.abs(w) > 0, 1.0, jnp.nan).astype(q.dtype)  # identity: x; zero, NaN: NaN
    axis = C.stack(*(jnp.where(has_axis, sign * c * inv_n, d * default) for c, d in zip((x, y, z), (1, 0, 0))))
    return axis, 2.0 * _half_angle(w, n2)
