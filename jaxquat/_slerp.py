"""Spherical linear interpolation, in both forms of the design notes.

Geometric form (the fast path)::

    slerp(q0, q1, t) = sin((1 - t) ω) / sin ω · q0 + sin(t ω) / sin ω · q1'

with `q1' = ±q1` chosen so that `⟨q0, q1'⟩ ≥ 0` (shortest arc) and ω the 4D angle between
q0 and q1'.  Algebraic form::

    slerp(q0, q1, t) = (q1' q0⁻¹)^t q0

The design notes print the algebraic form as `(q0 q1⁻¹)^t q0`; that is a misprint (it moves
away from q1): the order used here, `(q1 q0⁻¹)^t q0`, is the one their derivation implies.

Numerics.  ω is `2 atan2(‖q0 − q1'‖, ‖q0 + q1'‖)`, accurate to the last bit at tiny angles, where
`arccos(⟨q0, q1⟩)` returns exactly 0 at ω = 1e-8.  The weights are rewritten as
`(1 − t) sinc((1 − t) ω) / sinc ω` and `t sinc(t ω) / sinc ω`, and every sinc and ω² itself are
smooth functions of squared quantities (`_safe`), so there is no lerp fallback and no switch on
`⟨q0, q1⟩ > 1 − 1e-9` (which never fires in float32): values, gradients and Hessians with respect
to q0, q1 and t are exact as ω → 0, ω = 0 included.

Speed (float32 on XLA:CPU).  The kernel runs as three loops: one reads q0, q1 and ends in the
divide `± d2/s2` (the shortest-arc sign rides on its sign bit), one computes both weights from
`(± r2, t)`, one forms `k0 q0 + k1 q1`.  When every t is in [0, 1] the weights are polynomials in
`r²` (`_weights_interpolating`); otherwise the closed form runs on `_safe`'s polynomial sine, or
on XLA's beyond its reduction limit (a `lax.switch` on one reduction over t).  Derivatives go
through `custom_jvp` rules whose tangents are linear and elementwise (partials computed in the
weights' loop), so reverse mode transposes them into per-row multiply-adds; forward mode,
`jacfwd` and Hessians keep working (the rules are differentiable again).  Float64 keeps XLA's
sine and the series/closed branches.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import ArrayLike

from . import _components as C
from ._algebra import Quat, difference, multiply
from ._explog import power
from ._public import public
from ._safe import (
    SINCOS_LIMIT,
    _horner,
    atan2_nonneg,
    atan_ratio_series,
    atan_ratio_unit,
    fast_sincos,
    series_threshold,
    sinc_series,
    sincos_poly,
    sincos_xla,
)
from ._shapes import prepare


def _weights_closed(sincos, signed_r2, t):
    """`sin((1 − t) ω)/sin ω` and `± sin(t ω)/sin ω` from `signed_r2 = ± ‖q0 − q1'‖² / ‖q0 + q1'‖²`.

    The sign of `signed_r2` (its sign bit: −0 is negative) is the shortest-arc flip of q1; it is
    returned on the second weight, so the output fusion reads the raw q1 (`q1' = ± q1`).
    With `r = tan(ω/2) = ‖q0 − q1'‖ / ‖q0 + q1'‖ ∈ [0, 1]` every quantity is a function of `r`:
    `ω = 2 atan r`, `sin ω = 2r/(1 + r²)`, so the two branches below are the same analytic
    function of the inputs (also off the unit sphere, which keeps finite-difference checks
    honest).  Small branch (all sinc arguments below the threshold): `ω² = 4 r² (atan(r)/r)²` and
    `(1 − t) sinc((1 − t) ω)/sinc ω` by Taylor polynomials.  Otherwise `sin(v ω) (1 + r²)/(2r)`
    for v = 1 − t and v = t: float32 takes `_safe`'s polynomial sine (XLA:CPU's sin is a scalar
    libm call, 6-7 ms per 1e6) while `(|t| + 1) π/2` stays below its reduction limit.
    Each weight ends in a real divide and only `(signed_r2, t)` enter: XLA:CPU then materialises
    the two weights once instead of recomputing this chain inside every output component's fusion
    (FINDINGS: 11x -> 2.2x the floor).
    """
    flip = jnp.where(jnp.signbit(signed_r2), -1.0, 1.0).astype(t.dtype)
    r2 = flip * signed_r2
    u = 1.0 - t
    k = atan_ratio_series(jnp.minimum(r2, 1.0))
    omega2 = 4.0 * r2 * k * k
    small = omega2 * jnp.maximum(1.0, jnp.maximum(t * t, u * u)) < series_threshold(r2.dtype)
    o2 = jnp.where(small, omega2, jnp.zeros_like(omega2))
    r2c = jnp.where(small, jnp.ones_like(r2), r2)
    r = jnp.sqrt(r2c)
    omega = 2.0 * atan2_nonneg(r, jnp.ones_like(r))
    out = []
    for v, sign in ((u, 1.0), (t, flip)):
        series = sign * v * sinc_series(v * v * o2) / sinc_series(o2)
        closed = sign * sincos(v * omega)[0] * (1.0 + r2c) / (2.0 * r)
        out.append(jnp.where(small, series, closed))
    # one (2, ...) output: XLA:CPU fuses both weights into one loop, where two outputs made it
    # materialise every divide and sqrt the two share (5 more arrays written and re-read)
    return jnp.stack(out)


# sin(x)/x in y = x², Taylor to y⁶: truncation 4e-10 at x = π/2
_SINC_Y = (1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880, -1.0 / 39916800, 1.0 / 6227020800)


def _weights_interpolating(signed_r2, t):
    """The weights for `0 <= t <= 1` (float32): polynomials in `r²` and `t` only, no branch.

    `k_v = sin(v ω)/sin ω = v (1 + r²) F sinc(v ω)` with `F = atan(r)/r`, `ω = 2 r F`, so
    `(v ω)² = 4 v² r² F²` and, for `|v| <= 1`, `v ω <= π/2`: every factor is a polynomial in `r²`,
    with no square root, no divide, no range reduction and no series switch; its derivatives
    of every order are those of the polynomials, exact at ω = 0 (a third of the general path's
    cost: the interpolating case is the common one).
    """
    flip = jnp.where(jnp.signbit(signed_r2), -1.0, 1.0).astype(t.dtype)
    r2 = flip * signed_r2
    f = atan_ratio_unit(r2)
    common = (1.0 + r2) * f
    y = 4.0 * r2 * f * f
    return jnp.stack([sign * v * common * _horner(v * v * y, _SINC_Y) for v, sign in ((1.0 - t, 1.0), (t, flip))])


def _reach(t):
    return (jnp.abs(t) + 1.0) * 1.6  # bounds |v ω| <= (|t| + 1) π/2 for the sine kernel


def _dispatch(fn, signed_r2, t):
    """`fn(weights, signed_r2, t)` with `weights(signed_r2, t)` the fastest exact path for this batch.

    Float64: `_weights_closed` on XLA's sine (behind a cond all the same, see below). Float32:
    one `lax.switch` on a single reduction over t picks the polynomial `_weights_interpolating`
    when every t is in [0, 1], the closed form on `_safe`'s polynomial sine while
    `(|t| + 1) π/2 < SINCOS_LIMIT`, else on XLA's sine (NaN t lands there too). Under `vmap` the
    switch becomes a select: all run, still exact.
    """
    closed_xla = functools.partial(_weights_closed, sincos_xla)
    if not fast_sincos(t.dtype):
        # one path, still behind a cond: the cond is the boundary that makes XLA:CPU write the
        # weights out once; fused into the `(..., 4)` output they were evaluated once per output
        # component (float64 slerp ran 3.9x the tree before the hostile-input fixes)
        far = jnp.any(_reach(t) >= SINCOS_LIMIT)
        return lax.cond(far, functools.partial(fn, closed_xla), functools.partial(fn, closed_xla), signed_r2, t)
    # initial=0: an empty batch (no t at all) takes the interpolating path instead of raising
    # (a float maximum, then the index: one vectorised reduction, where an integer maximum compiled
    # to a tree of reduce-windows; NaN t gives 2, the comparisons being False)
    code = jnp.max(jnp.where((t >= 0) & (t <= 1), 0.0, jnp.where(_reach(t) < SINCOS_LIMIT, 1.0, 2.0)), initial=0.0)
    code = code.astype(jnp.int32)
    paths = (_weights_interpolating, functools.partial(_weights_closed, sincos_poly), closed_xla)
    return lax.switch(code, [functools.partial(fn, w) for w in paths], signed_r2, t)


@jax.custom_jvp
def _slerp_weights(signed_r2, t):
    """`(k0, ± k1)` on the fastest exact path (`_dispatch`)."""
    w = _dispatch(lambda weights, signed_r2, t: weights(signed_r2, t), signed_r2, t)
    return w[0], w[1]


@_slerp_weights.defjvp
def _slerp_weights_jvp(primals, tangents):
    """Tangent `∂W/∂r2 · d r2 + ∂W/∂t · dt`, linear and elementwise in the tangents.

    The four partial derivatives come out of the same staged loop as the weights (a `(6, ...)`
    stack, by forward-mode autodiff of the chosen path, so they are exact at every order of the
    series and closed branches), and the transpose of this rule is two multiply-adds per row:
    autodiff's own reverse pass through the weight chain (and its `lax.cond`) ran the gradient at
    ~20x the forward.  The rule is differentiable again (Hessians, jacfwd of jacrev).
    """
    signed_r2, t = primals
    d_r2, d_t = tangents

    def with_partials(weights, signed_r2, t):
        signed_r2, t = jnp.broadcast_arrays(signed_r2, t)
        one, zero = jnp.ones_like(t), jnp.zeros_like(t)
        w, dw_dr2 = jax.jvp(weights, (signed_r2, t), (one, zero))
        dw_dt = jax.jvp(weights, (signed_r2, t), (zero, one))[1]
        return jnp.concatenate([w, dw_dr2, dw_dt])

    k0, k1, a0, a1, b0, b1 = (x[0] for x in jnp.split(_dispatch(with_partials, signed_r2, t), 6))
    # per-row products of a tuple, not a (2, ...) stack: the transpose stays elementwise (a stack
    # transposed into pads and a reduction over the stacked axis)
    return (k0, k1), (a0 * d_r2 + b0 * d_t, a1 * d_r2 + b1 * d_t)


def _r2_parts(c0, c1):
    """Flip, `q0 ∓ q1` and `q0 ± q1` components, `r2 = ‖q0 − q1'‖² / ‖q0 + q1'‖²` and `‖q0 + q1'‖²`."""
    flip = jnp.where(C.dot(c0, c1) < 0, -1.0, 1.0).astype(c0[0].dtype)
    d = tuple(a - flip * b for a, b in zip(c0, c1))
    s = tuple(a + flip * b for a, b in zip(c0, c1))
    # A zero endpoint leaves d2 = s2 (ω = π/2) and a finite, wrong result: NaN instead (NaN
    # endpoints are NaN through d2 already). The NaN goes into d2, before the weights, which it
    # turns into NaN both: a select on k0 made XLA:CPU recompute the weight chain per output
    # component (slerp 1.6-1.9x main's time; this costs ~3 %).
    nonzero = [functools.reduce(jnp.logical_or, [x != 0 for x in c]) for c in (c0, c1)]
    s2 = C.sumsq(*s)
    r2 = jnp.where(nonzero[0] & nonzero[1], C.sumsq(*d), jnp.nan) / s2
    return flip, d, s, r2, s2


@jax.custom_jvp
def _signed_r2(c0, c1):
    """`± r2`, the sign that of the shortest-arc flip: one fusion reads q0, q1 and ends in the divide."""
    flip, _, _, r2, _ = _r2_parts(c0, c1)
    return flip * r2


@_signed_r2.defjvp
def _signed_r2_jvp(primals, tangents):
    """`d(± r2) = p (⟨q0, dq0⟩ + ⟨q1, dq1⟩) − m (⟨q1, dq0⟩ + ⟨q0, dq1⟩)`, per-row `p`, `m`.

    From `d r2 = (2/s2) (⟨d − r2 s, dq0⟩ − flip ⟨d + r2 s, dq1⟩)` with `d, s = q0 ∓ q1'`:
    `p = ± 2 (1 − r2)/s2`, `m = 2 (1 + r2)/s2`. Written on the raw components and two per-row
    scalars, reverse mode keeps only those two scalars (autodiff, or this rule on `d` and `s`,
    saved all eight `q0 ∓ q1'` components as residuals), and its transpose is elementwise.
    """
    (c0, c1), (dc0, dc1) = primals, tangents
    flip, _, _, r2, s2 = _r2_parts(c0, c1)
    # one reciprocal for both: XLA:CPU gives every divide its own loop over the inputs
    two_over_s2 = 2.0 / s2
    p, m = flip * (1.0 - r2) * two_over_s2, (1.0 + r2) * two_over_s2
    return flip * r2, p * (C.dot(c0, dc0) + C.dot(c1, dc1)) - m * (C.dot(c1, dc0) + C.dot(c0, dc1))


@public(static=("method",))
def slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike, *, method: str = "geometric") -> Quat:
    """Shortest-arc spherical linear interpolation from `q0` (t = 0) to `q1` (t = 1).

    `sin((1 − t) ω)/sin ω · q0 + sin(t ω)/sin ω · q1'`, `q1' = ±q1` with `⟨q0, q1'⟩ ≥ 0`.
    Constant angular speed; `t` outside [0, 1] extrapolates along the same great circle.
    Inputs are expected to be unit quaternions (the result then is unit). A zero quaternion,
    or NaN in any input (`t` included), gives NaN in every component; so do inputs whose
    squared norms overflow (slerp does not rescale: it is not scale-invariant).

    Args:
        q0: `(..., 4)` start orientations.
        q1: `(..., 4)` end orientations.
        t: `(...)` interpolation parameters; broadcast against the leading axes of q0, q1.
        method: `"geometric"` (default, the sine-weight form above) or `"algebraic"`,
            `(q1' q0⁻¹)^t q0` (equal up to rounding, slower).

    Returns:
        `(..., 4)` interpolated quaternions, shape `broadcast(q0, q1, t) + (4,)`.

    Examples:
        >>> import jaxquat as jq, jax, jax.numpy as jnp
        >>> q0 = jq.identity()
        >>> q1 = jq.from_axis_angle([0.0, 0.0, 1.0], 1.0)
        >>> print(jq.angle(jq.slerp(q0, q1, 0.25)))
        0.25
        >>> # At q0 == q1 the naive sin(tω)/sin ω is 0/0; jaxquat's derivative is exact:
        >>> print(jax.grad(lambda t: jq.slerp(q1, q1, t)[0])(0.5))
        0.0
    """
    q0, q1, t = prepare("slerp", q0=(q0, 4), q1=(q1, 4), t=(t, ()))
    if method == "algebraic":
        return _slerp_algebraic(q0, q1, t)
    if method != "geometric":
        raise ValueError(f"jaxquat.slerp: method must be 'geometric' or 'algebraic', got {method!r}.")
    # strided slices, not `C.unstack`'s moveaxis: the forward is as fast (measured 14.9 vs 15.5 ms
    # at N = 1e6), and the cotangents of slices transpose into one row-layout fusion per input,
    # where moveaxis's transpose wrote them column-major and copied (the gradient 60 vs 87 ms)
    c0, c1 = (tuple(q[..., i] for i in range(4)) for q in (q0, q1))
    k0, k1 = _slerp_weights(_signed_r2(c0, c1), t)
    return C.stack(*(k0 * a + k1 * b for a, b in zip(c0, c1)))


def _slerp_algebraic(q0, q1, t):
    """`(q1' q0⁻¹)^t q0` (the design notes' algebraic form, with its misprint corrected)."""
    flip = jnp.sum(q0 * q1, axis=-1, keepdims=True) < 0
    q1 = jnp.where(flip, -q1, q1)
    return multiply(power(difference(q0, q1), t), q0)
