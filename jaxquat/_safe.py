"""Gradient-safe helpers: every removable singularity in jaxquat goes through this module.

Each helper is a smooth function of a *squared* quantity `s` (never of `sqrt(s)`), computed with
the double-`where` pattern: below a threshold it evaluates a Taylor polynomial in `s`, above it the
closed form at a sanitised argument, so that neither branch can produce an `inf` or `NaN` whose
zero cotangent would still poison the gradient (`0 * inf = NaN`).
> https://jax.readthedocs.io/en/latest/faq.html#gradients-contain-nan-where-using-where

Threshold.  The polynomials keep the terms up to `s**3`, so their truncation error is O(s**4) in
value and O(s**3) in the second derivative.  The closed form, differentiated twice by autodiff,
loses O(eps / s) to cancellation.  Balancing the two at second order gives a switch at
`s0 = eps**(1/4)`: float32 switches at s = 0.0186 (|x| = 0.136), float64 at s = 1.2e-4
(|x| = 0.011), with second-derivative errors of about `eps**(3/4)` on both sides (6e-6 and 2e-12).
A shorter series (as `jnp.sinc` effectively uses) gives second derivatives that are off by O(1)
near zero: `jnp.sinc''` is -128 instead of -1/3 at x = 1e-9.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax import lax


def series_threshold(dtype) -> float:
    """Switch point `s0 = eps**(1/4)` of the Taylor branches, in the squared variable."""
    return float(jnp.finfo(dtype).eps) ** 0.25


# Cephes `atanf` minimax polynomial on |x| <= tan(π/8), relative error ~1e-7.
# > https://github.com/jeremybarnes/cephes/blob/master/single/atanf.c
_ATANF = (-3.33329491539e-1, 1.99777106478e-1, -1.38776856032e-1, 8.05374449538e-2)
_TAN_PI_8 = 0.41421356237309503


def _atan_unit(x):
    """`atan(x)` for 0 <= x <= 1 in float32 arithmetic (XLA:CPU's atan2 is ~20x slower)."""
    reduce = x > _TAN_PI_8
    xr = jnp.where(reduce, (x - 1.0) / (x + 1.0), x)  # atan(x) = π/4 + atan((x-1)/(x+1))
    z = xr * xr
    return jnp.where(reduce, jnp.pi / 4, 0.0) + xr + xr * z * _horner(z, _ATANF)


def atan2_nonneg(n, w):
    """`atan2(n, w)` for `n >= 0`, in `[0, π]`.

    Float64 uses `jnp.arctan2`; narrower floats use the Cephes float32 polynomial on an argument
    folded into [0, 1] (`atan(n/|w|)` or `π/2 − atan(|w|/n)`), accurate to float32 rounding and
    smooth (its derivatives are those of the polynomial, accurate to a few ulp).
    """
    if jnp.finfo(n.dtype).bits > 32:
        return jnp.arctan2(n, w)
    aw = jnp.abs(w)
    steep = n > aw
    num, den = jnp.where(steep, aw, n), jnp.where(steep, n, aw)
    ratio = num / jnp.where(den == 0, jnp.ones_like(den), den)  # `den > 0` would turn NaN into 1
    first = _atan_unit(ratio.astype(jnp.float32)).astype(n.dtype)
    folded = jnp.where(steep, jnp.pi / 2 - first, first)
    return jnp.where(w < 0, jnp.pi - folded, folded)


# --- float32 sine and cosine --------------------------------------------------------------------
# XLA:CPU's sin and cos call a scalar libm routine per element (6-7 ms per 1e6 float32, where a
# fused elementwise pass costs ~0.4): slerp, exp and from_rotvec spent most of their time there.
# Cody–Waite reduction `r = x − k π/2` with π/2 split into parts of at most 11 significant bits
# (so `k · part` is exact for |k| < 2^13 in float32 arithmetic, FMA or not) and a last part
# rounded to float32 (its error, 8e-20 · k, is far below float32 resolution); then Cephes' sinf and
# cosf minimax polynomials on |r| <= π/4. Measured against mpmath: <= 1.5 ulp on every float32
# below the limit, including the points nearest the multiples of π/2 (a 3-part split as in
# Cephes' sinf lost 5.8 ulp there already at |x| ~ 100, and 600 ulp past 1e3).
# > https://github.com/jeremybarnes/cephes/blob/master/single/sinf.c
_SINF = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COSF = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)
_PIO2_PARTS = (1.5703125, 4.837512969970703125e-4, 7.549533620476723e-08, 2.5633440682570896e-12)
SINCOS_LIMIT = 12800.0  # |x| below which the float32 reduction is exact (|k| < 2^13)


@jax.custom_jvp
def _sincos_poly(x):
    """`(sin x, cos x)` for float32 `|x| < SINCOS_LIMIT` (polynomial, vectorises)."""
    k = jnp.round(x * (2 / jnp.pi))
    r = x
    for part in _PIO2_PARTS:
        r = r - k * part
    z = r * r
    sin_r = r + r * z * _horner(z, _SINF)
    # fdlibm's compensated form: `(1 − w) − hz` is the rounding error of `w = 1 − hz` exactly
    # (Sterbenz), so the sum rounds once. `1 − z/2 + ...` alone was not correctly rounded for 26 %
    # of |r| ≤ π/4 (3.6 % now), cos(π/4) among them: from_axis_angle(z, π/2) rotated x to 0.99999994 y
    hz = 0.5 * z
    w = 1.0 - hz
    cos_r = w + (((1.0 - w) - hz) + z * z * _horner(z, _COSF))
    quadrant = k.astype(jnp.int32) & 3  # sin x = (sin r, cos r, −sin r, −cos r)[quadrant]
    odd = (quadrant & 1) == 1
    sin_x, cos_x = jnp.where(odd, cos_r, sin_r), jnp.where(odd, sin_r, cos_r)
    return jnp.where(quadrant >= 2, -sin_x, sin_x), jnp.where((quadrant == 1) | (quadrant == 2), -cos_x, cos_x)


@_sincos_poly.defjvp
def _sincos_poly_jvp(primals, tangents):
    # the polynomial's own derivative is only a few ulp off cos; this rule is exact to the kernel's
    # accuracy at every order (it calls the kernel again) and costs two multiplies
    (x,), (dx,) = primals, tangents
    s, c = _sincos_poly(x)
    return (s, c), (c * dx, -s * dx)


def sincos_xla(x):
    """XLA's `(sin x, cos x)` (exact at any |x|; a scalar libm call per element on CPU)."""
    return jnp.sin(x), jnp.cos(x)


def sincos_poly(x):
    """`_sincos_poly` in float32 for a float32-or-narrower `x`, cast back; |x| < SINCOS_LIMIT."""
    s, c = _sincos_poly(x.astype(jnp.float32))
    return s.astype(x.dtype), c.astype(x.dtype)


def fast_sincos(dtype) -> bool:
    """Whether `with_sincos` uses the float32 polynomial for this dtype (float64 keeps XLA's)."""
    return jnp.finfo(dtype).bits <= 32


def with_sincos(fn, reach, *operands, staged=False):
    """`fn(sincos, *operands)` with `sincos(x) -> (sin x, cos x)` the fastest exact choice.

    Float64 gets XLA's `sin`/`cos` (exact), behind the same cond if `staged`. Narrower floats get
    the float32 polynomial (`_sincos_poly`, computed in float32 and cast back) when every
    `|reach| < SINCOS_LIMIT`, where `reach` bounds every argument `fn` passes to `sincos` (e.g. `|t| · π/2` for slerp);
    otherwise the whole batch takes XLA's functions, through a `lax.cond` on that one scalar
    predicate (an elementwise select would evaluate XLA's sin for every element: it measured 3 ms
    per 1e6, 4x the polynomial). Under `vmap` the cond becomes a select: both run, still exact.
    The cond materialises its operands and results: pass the kernel's raw inputs and wrap the
    whole kernel, so that the polynomial branch stays one fused loop.
    """
    dtype = jnp.result_type(*operands)
    if not (fast_sincos(dtype) or staged):
        return fn(sincos_xla, *operands)
    near = sincos_poly if fast_sincos(dtype) else sincos_xla
    # `staged` float64 runs XLA's functions on both sides and keeps the cond for its boundary:
    # without it XLA:CPU fused power's kernel into the `(..., 4)` output and evaluated it once
    # per output component (2.2x the tree before the hostile-input fixes); exp and from_rotvec
    # ran 1.5x slower with the boundary than without (benchmarks/ab_hostile.py --dtype float64)
    far = jnp.any(jnp.abs(reach) >= SINCOS_LIMIT)
    return lax.cond(far, lambda *a: fn(sincos_xla, *a), lambda *a: fn(near, *a), *operands)


def sin_cos(x):
    """`(sin x, cos x)` on the fastest exact choice (`with_sincos`, one cond whose only operand is `x`).

    For kernels whose sines are of their raw inputs (`from_axis_angle`, `from_euler`): the pair
    comes out of the cond stacked and the kernel is assembled outside it (the whole kernel inside
    the cond made `from_euler` 5x slower than XLA's sines: the cond materialised its pieces).
    """
    out = with_sincos(lambda sincos, x: jnp.stack(sincos(x)), x, x)
    return out[0], out[1]


def _horner(s, coefficients):
    out = jnp.full_like(s, coefficients[-1])
    for c in coefficients[-2::-1]:
        out = out * s + c
    return out


# Taylor coefficients in s = x**2.
_SINC = (1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040)  # sin(x) / x
_COS = (1.0, -1.0 / 2, 1.0 / 24, -1.0 / 720)  # cos(x)
_ATAN = (1.0, -1.0 / 3, 1.0 / 5, -1.0 / 7)  # atan(x) / x


def sinc_cos_sq(s, sincos=None):
    """`(sin(x)/x, cos(x))` as smooth functions of `s = x**2`, sharing one branch decision.

    `sincos` is the sine/cosine pair to use (as handed out by `with_sincos`); by default this call
    picks one itself. Callers that can wrap their whole kernel in `with_sincos` should (exp does):
    the `lax.cond` here materialises its operand and both results.
    """
    if sincos is None:
        return with_sincos(lambda sincos, s: sinc_cos_sq(s, sincos), s * (1 / SINCOS_LIMIT), s)
    small = s < series_threshold(s.dtype)
    s_closed = jnp.where(small, jnp.ones_like(s), s)
    s_series = jnp.where(small, s, jnp.zeros_like(s))
    x = jnp.sqrt(s_closed)
    sin, cos = sincos(x)
    return jnp.where(small, _horner(s_series, _SINC), sin / x), jnp.where(small, _horner(s_series, _COS), cos)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def scaled_sinc_cos(scaled, staged, s, a):
    """`(e^a cos x, e^a sin(x)/x)`, with `x = sqrt(s)`; without `e^a` if not `scaled`.

    The per-row factors of `exp` (`[e^a cos‖v‖, e^a sinc‖v‖ v]`) and `from_rotvec`, on the fastest
    exact sine (`with_sincos`, one cond whose operands are just `s` and `a`), smooth in `s` at 0
    (`sinc_cos_sq`). Handing the kernel's per-row factors out of the cond, not its `(..., 4)`
    output, keeps the output in the row layout (a stacked output came back column-major and
    cost a copy), and the derivative rule below keeps autodiff out of the cond. `staged` keeps the
    cond in float64 too (`with_sincos`).
    """
    out = with_sincos(functools.partial(_scaled_sinc_cos, scaled), s * (1 / SINCOS_LIMIT), s, a, staged=staged)
    return out[0], out[1]


def _scaled_sinc_cos(scaled, sincos, s, a):
    sinc, cos = sinc_cos_sq(s, sincos)
    if scaled:
        scale = jnp.exp(a)
        cos, sinc = scale * cos, scale * sinc
    return jnp.stack([cos, sinc])


@scaled_sinc_cos.defjvp
def _scaled_sinc_cos_jvp(scaled, staged, primals, tangents):
    # ∂/∂a is the factor itself; ∂/∂s comes out of the same cond by forward-mode autodiff of
    # the smooth kernel (series below the switch), so the rule is exact and differentiable again
    (s, a), (ds, da) = primals, tangents

    def with_partial(sincos, s, a):
        f = lambda s: _scaled_sinc_cos(scaled, sincos, s, a)  # noqa: E731
        out, d_out = jax.jvp(f, (s,), (jnp.ones_like(s),))
        return jnp.concatenate([out, d_out])

    # a tuple, not a stack, and per-row products: their transpose is elementwise (a stacked tangent
    # transposed into pads and a reduction over the stacked axis, two more (2, ...) arrays)
    stacked = with_sincos(with_partial, s * (1 / SINCOS_LIMIT), s, a, staged=staged)
    cos, sinc, d_cos, d_sinc = (x[0] for x in jnp.split(stacked, 4))
    if scaled:
        return (cos, sinc), (d_cos * ds + cos * da, d_sinc * ds + sinc * da)
    return (cos, sinc), (d_cos * ds, d_sinc * ds)


def sinc_series(s):
    """The Taylor polynomial of `sin(x)/x` in `s = x**2` (valid for s below the threshold)."""
    return _horner(s, _SINC)


def atan_ratio_series(r2):
    """The Taylor polynomial of `atan(r)/r` in `r2 = r**2` (valid for r2 below the threshold)."""
    return _horner(r2, _ATAN)


def atan_ratio(n2, w):
    """`atan2(n, w) / n` with `n = sqrt(n2)`: smooth at n = 0 wherever w > 0.

    For w > 0 this is `atan(r)/r / w` with `r**2 = n2 / w**2`, a series in `r**2` near zero.
    For w <= 0 and n -> 0 the ratio diverges (the angle tends to pi while n -> 0): that is the
    genuine singularity of the quaternion logarithm at the negative real axis: it returns `inf`
    at n2 == 0, w <= 0 exactly (with zero, not NaN, gradient); callers decide what to do there.
    """
    w_pos = w > 0
    # Compare without dividing: n2 / w**2 overflows, and so do its derivatives, as w -> 0.
    use_series = w_pos & (n2 < series_threshold(n2.dtype) * w * w)
    w_series = jnp.where(use_series, w, jnp.ones_like(w))
    r2 = jnp.where(use_series, n2, jnp.zeros_like(n2)) / (w_series * w_series)
    series = _horner(r2, _ATAN) / w_series
    singular = (n2 == 0) & (w <= 0)  # not `~w_pos`: a NaN w must stay NaN, not become inf
    n = jnp.sqrt(jnp.where(use_series | singular, jnp.ones_like(n2), n2))
    closed = jnp.where(singular, jnp.inf, atan2_nonneg(n, w) / n)
    return jnp.where(use_series, series, closed)


@jax.custom_jvp
def abs0(x):
    """`|x|` whose derivative at 0 is 0 (the minimal-norm subgradient; `jnp.abs` gives 1 there).

    Used where `|w|` folds the double cover (`q` and `−q`): at `w = 0` (θ = π) the angle has a
    ridge, and the derivative 1 would return the one-sided slope of one sheet only.
    """
    return jnp.abs(x)


@abs0.defjvp
def _abs0_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return jnp.abs(x), jnp.sign(x) * t


def sqrt0(s):
    """`sqrt(s)` whose derivative at s = 0 is 0 (the minimal-norm subgradient), not inf.

    The guard is `s == 0`, not `s > 0`: a NaN `s` must give NaN (`NaN > 0` is False, which would
    return 0: `norm([nan, 0, 0, 0])` was 0 and a NaN network output scored a perfect loss).
    """
    zero = s == 0
    return jnp.where(zero, jnp.zeros_like(s), jnp.sqrt(jnp.where(zero, jnp.ones_like(s), s)))


def safe_norm(x, axis=-1):
    """Euclidean norm along `axis` with gradient 0 (not NaN) at the origin, at any magnitude."""
    *scaled, unscale, _ = rescale_nonzero(*jnp.moveaxis(x, axis, 0))
    return sqrt0(functools.reduce(jnp.add, (c * c for c in scaled))) * unscale


def unit_scale_at_zero(scale, unscale):
    """`(1, 1)` where the scaled values are all zero (`rescale` gives `2^bias`, `0` there).

    For results that are legitimately 0 at 0 (norms, distances at a perfect match): an exact 0
    times `2^127` is 0, but XLA may fold two multiplications by the scale, or one by a constant
    such as 4, into one product that overflows to inf, and 0 · inf is NaN (measured: `stats` of
    all-zero rotation angles under `jit`).
    """
    zero = unscale == 0
    return jnp.where(zero, jnp.ones_like(scale), scale), jnp.where(zero, jnp.ones_like(unscale), unscale)


def rescale_nonzero(*components):
    """`rescale_with_scale`'s `(*scaled, unscale, scale)` with `unit_scale_at_zero` applied."""
    *_, unscale, scale = rescale_with_scale(*components)
    scale, unscale = unit_scale_at_zero(scale, unscale)
    return (*(c * scale for c in components), unscale, scale)


_INT = {16: jnp.int16, 32: jnp.int32, 64: jnp.int64}


def rescale(*components):
    """`(*components · 2^-k, 2^k)` with `2^k` the power of two that brings the largest `|c|` to [1, 2).

    The one shared remedy for squares that overflow or underflow (float32 squares overflow
    above 1.8e19 and underflow below 1e-19; `rotate(1e20 q, v)` returned `v` unrotated): every
    function that squares components of an input it is invariant (or homogeneous) to the scale
    of calls this first, as `hypot` does. Multiplying by a power of two is exact, so the scaled
    components carry the same bits of mantissa, and `q` and `2q` scale to bit-identical values
    (which keeps distances from the difference `b − a` exactly 0 at `(q, 2q)`). The scale is a
    constant for autodiff (`stop_gradient`): a scale-invariant `f(q · c)` has exactly the
    gradient of `f` at `q`, and a homogeneous one (`norm = 2^k ‖q 2^-k‖`) too.

    The scale is built from the exponent bits of `max |c|` (integer arithmetic, no `log2`,
    `frexp` or divide): `2^-k` has exponent field `2·bias − e`, `2^k` has `e`, with `e` clipped to
    `[0, 2·bias − 1]` so both stay normal numbers (XLA:CPU flushes subnormals to zero): the
    largest finite inputs scale to [2, 4) instead of [1, 2), zero and subnormal maxima keep a
    scale of `2^bias`, and inf/NaN maxima keep inf/NaN (NaN propagates).

    Args:
        components: arrays of one floating dtype, broadcast against each other.

    Returns:
        The scaled components, then `unscale = 2^k` (multiply a homogeneous result by it).
    """
    *scaled, unscale, _ = rescale_with_scale(*components)
    return (*scaled, unscale)


def rescale_with_scale(*components):
    """`rescale`'s `(*scaled, 2^k)` and also `2^-k`, for derivative rules that divide by `2^k`.

    Multiplying by `2^-k` is that divide exactly (wherever `q` is non-zero; the zero quaternion
    is NaN either way), and XLA:CPU gave each divide by `2^k` its own loop over the input.
    """
    info = jnp.finfo(components[0].dtype)
    itype = _INT[info.bits]
    # max |c| on the bit patterns (sign bit cleared): integer max is one instruction, where a float
    # maximum with NaN semantics is a compare-and-select chain (measured 4x slower in rotate)
    bits = (lax.bitcast_convert_type(lax.stop_gradient(c), itype) & ((1 << (info.bits - 1)) - 1) for c in components)
    scale, unscale = _scale_from_bits(functools.reduce(jnp.maximum, bits), info)
    return (*(c * scale for c in components), unscale, scale)


def power_of_two_scale(big):
    """`(2^-k, 2^k)` bringing `big ≥ 0` to [1, 2) (see `rescale`); constants for autodiff."""
    info = jnp.finfo(big.dtype)
    return _scale_from_bits(lax.bitcast_convert_type(lax.stop_gradient(big), _INT[info.bits]), info)


def relative_weights(w):
    """`w` `(..., M)` times the power of two that brings its largest positive entry to [1, 2):
    exact, and a constant for autodiff. For functions invariant to the weights' overall scale
    (weighted means `Σ wᵢ xᵢ / Σ wᵢ`, the chordal mean's matrix), whose sums overflowed near
    `finfo.max` (float32 weights of 3e38 gave NaN, or 0 for `losses.pose_point_transfer`) and
    whose products flushed to zero near the smallest normal number."""
    scale, _ = power_of_two_scale(jnp.max(jnp.where(w > 0, w, 0.0), axis=-1, initial=0.0))
    return w * scale[..., None]


def _exponent_bias(info):
    """The exponent bias of a float type: 127 for float32, 1023 for float64."""
    return (1 << (info.bits - info.nmant - 2)) - 1


def _scale_from_bits(bits, info):
    """The scale pair from the bit pattern of a non-negative float (see `rescale`)."""
    itype, nmant, dtype = bits.dtype, info.nmant, info.dtype
    bias = _exponent_bias(info)
    e = jnp.minimum(bits & ((2 * bias + 1) << nmant), (2 * bias - 1) << nmant)  # exponent field
    scale = lax.bitcast_convert_type(jnp.asarray(2 * bias << nmant, itype) - e, dtype)
    return scale, lax.bitcast_convert_type(e, dtype)



def rescale_split(*components):
    """`rescale`'s scaled components twice, `(for_products, for_norm, unscale)`: equal values, distinct expressions.

    For kernels that multiply scaled components *and* divide by their sum of squares (rotate,
    to_matrix). XLA:CPU materialises a value that reaches one consumer both directly and through
    an expensive op such as that divide (its fusion pass will not duplicate it there): with
    `rescale`, each scaled component became its own fusion and rotate ran at 2-3x the unscaled
    kernel. Here the sum of squares reads a second copy, scaled by the same `2^-k` built from the
    exponent with shifts instead of masks (XLA's CSE does not see they are equal), so no value feeds
    both paths and the whole kernel fuses into one loop. `max |c|` is a float maximum: with
    `rescale`'s integer maximum of the bit patterns on the product path the fused loop ran ~8x
    slower (benchmarks/results/ab_hostile_cpu.md). The scale is `rescale`'s (an exact power of
    two, a constant for autodiff, NaN propagating), so the results are bit-identical to it.

    Returns:
        `(tuple of components · 2^-k, a second tuple of the same values, 2^k, 2^-k)`.
    """
    info = jnp.finfo(components[0].dtype)
    bits = lax.bitcast_convert_type(
        functools.reduce(jnp.maximum, [jnp.abs(lax.stop_gradient(c)) for c in components]), _INT[info.bits]
    )
    scale, unscale = _scale_from_bits(bits, info)
    bias = _exponent_bias(info)
    exponent = jnp.minimum((bits >> info.nmant) & (2 * bias + 1), 2 * bias - 1)  # as `_scale_from_bits`, unshifted
    scale_b = lax.bitcast_convert_type((2 * bias - exponent) << info.nmant, info.dtype)
    return tuple(c * scale for c in components), tuple(c * scale_b for c in components), unscale, scale


# --- float32 atan2(n, w) / n without atan2 ------------------------------------------------------
# atan(r)/r = 1 + r² H(2r² − 1) on r² ∈ [0, 1]: a Chebyshev fit (degree 10) of H, within 1.2
# float32 ulp of mpmath over the whole range (the Taylor series converges too slowly near r = 1)
_ATAN_RATIO_H = (-0.25916048884391785, 0.05540741607546806, -0.013703713193535805, 0.0036419215612113476,
                 -0.0010107739362865686, 0.00028918380849063396, -8.444878039881587e-05, 2.4245116946985945e-05,
                 -7.213642675196752e-06, 2.9818902476108633e-06, -9.38029245389771e-07)


def atan_ratio_unit(r2):
    """`atan(r)/r` for `r² ∈ [0, 1]`, a float32-accurate polynomial in `r²` (no branch, no divide)."""
    return 1.0 + r2 * _horner(2.0 * r2 - 1.0, _ATAN_RATIO_H)


def half_angle_ratio(n2, aw):
    """`atan2(n, aw) / n` for `aw >= 0`, `n = sqrt(n2)`, smooth in `n2` at 0 (wherever `aw > 0`).

    Float64 is `atan_ratio` (XLA's atan2 and a Taylor branch). Narrower floats use the half-angle
    identity in float32: with `m = sqrt(n2 + aw²)` and `r = n / (m + aw) = tan(α/2) ∈ [0, 1]`
    (`α = atan2(n, aw) ∈ [0, π/2]`), `α / n = 2 F(r²) / (m + aw)`, `F(r²) = atan(r)/r` the
    polynomial of `atan_ratio_unit`. No branch of the function, no atan2 and no series switch: its
    derivatives of every order are those of the closed expression (exact at n = 0, where
    `m + aw = 2 aw > 0`). Within 1.94 float32 ulp of mpmath (tests/test_kernels.py).

    Accuracy: below 63° (`4 aw² > n2`) the denominator is refined as `2 aw + n2 / (m + aw)`
    (its error then comes from a term at most r² of it; `sqrt(m2) + aw` alone gave 2.1 ulp).
    Speed: only the square root and the final divide count as expensive for XLA:CPU; the two
    reciprocals are `rsqrt` of squares (cheap for its fusion heuristics, ~1 ulp, and the
    polynomial is insensitive to its argument's last bits), so the whole factor is one loop where
    a divide used twice made XLA write out each intermediate (4 more arrays per call).
    `n2 = aw = 0` gives NaN (0/0), as do NaN inputs; callers guard `inf`.
    """
    if jnp.finfo(n2.dtype).bits > 32:
        return atan_ratio(n2, aw)
    n2_, aw_ = n2.astype(jnp.float32), aw.astype(jnp.float32)
    den = jnp.sqrt(n2_ + aw_ * aw_) + aw_
    den = jnp.where(4.0 * aw_ * aw_ > n2_, 2.0 * aw_ + n2_ * lax.rsqrt(den * den), den)
    inv = lax.rsqrt(den * den)
    return (2.0 * atan_ratio_unit(n2_ * inv * inv) / den).astype(n2.dtype)


def written_out(*values):
    """The values unchanged, each divided by exactly 1 (NaN stays NaN): a boundary for XLA:CPU.

    Its fusion pass copies a cheap value into every loop that reads it, so a per-row value
    computed from a kernel's inputs (`w` and `‖v‖²` of `b a*`, say) is recomputed, re-reading the
    inputs, in each stage of a kernel that has several (each square root or divide with several
    users ends one). A divide is not copied: the value is written out once and the stages read
    it. `optimization_barrier` does not do this (it is removed before fusion on CPU). The divisor
    is `NaN` where the value is NaN, so no constant folding can remove it.
    """
    return tuple(v / jnp.where(jnp.isnan(v), jnp.nan, 1.0).astype(v.dtype) for v in values)


@jax.custom_jvp
def rsqrt(x):
    """`1/sqrt(x)` whose derivative `−r³/2` is multiply-only (JAX's rule divides by x)."""
    return lax.rsqrt(x)


@rsqrt.defjvp
def _rsqrt_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    r = rsqrt(x)
    return r, -0.5 * r * r * r * dx


def half_angle_ratio_fast(n2, aw):
    """`half_angle_ratio` by reciprocal square roots only (float32; float64 is `atan_ratio`).

    The same analytic function, 2.5 ulp instead of 1.94, and every operation of it and of its
    derivatives is a multiply, add or `rsqrt`: XLA:CPU fuses it, and its derivative rules, into
    the consumers' loops. For derivative rules (their partials need no last-ulp accuracy).
    """
    if jnp.finfo(n2.dtype).bits > 32:
        return atan_ratio(n2, aw)
    n2_, aw_ = n2.astype(jnp.float32), aw.astype(jnp.float32)
    m2 = n2_ + aw_ * aw_
    den = m2 * rsqrt(m2) + aw_
    inv = rsqrt(den * den)
    return (2.0 * atan_ratio_unit(n2_ * inv * inv) * inv).astype(n2.dtype)


def homogeneous_factor(factor):
    """A per-row factor `K(‖v_s‖², w_s)` of the rescaled `q_s = q 2^-k` (`rescale`), `q` `(..., 4)`.

    `factor(n2, w, ratio)` is `K`, with `ratio` the `half_angle_ratio` kernel to use; for a `K`
    of degree −1 the factor of the raw `q` is `K_s 2^-k`, and callers multiply `K_s` by the
    scaled components `v 2^-k` (never `K_s 2^-k` by `v`: that product of two per-row values is
    subnormal, flushed to zero, for components above ~1e37). The derivative rule is
    `dK_s = ⟨G, dq⟩`, `G = [B, A v_s]` with per-row `A = 2 ∂K/∂n2 · 2^-k`, `B = ∂K/∂w · 2^-k`, the
    partials by forward-mode autodiff of `K` on `half_angle_ratio_fast` (the same function,
    multiply-only derivatives) times `2^-k` (`rescale_with_scale`: a divide by `2^k` was a loop
    of its own). `G` is built in the row layout
    from broadcasts of `A` and `B`, so XLA:CPU writes `A` and `B` out once and the transpose
    `G · ct` is one elementwise loop over the `(..., 4)` cotangent (autodiff through the kernel,
    and a rule stacking `fn`'s partials per input, recomputed the whole kernel inside the cotangent's
    per-column pads: the gradient ran at ~30x the floor). The rule is differentiable again
    (Hessians, jacfwd of jacrev).
    """

    def _parts(q):
        ws, *vs, unscale, scale = rescale_with_scale(*(q[..., i] for i in range(4)))
        return functools.reduce(jnp.add, (c * c for c in vs)), ws, unscale, scale

    @jax.custom_jvp
    def k_of(q):
        n2, ws, _, _ = _parts(q)
        return factor(n2, ws, half_angle_ratio)

    @k_of.defjvp
    def _k_jvp(primals, tangents):
        (q,), (dq,) = primals, tangents
        n2, ws, _, scale = _parts(q)
        fast = lambda n2, w: factor(n2, w, half_angle_ratio_fast)  # noqa: E731
        one, zero = jnp.ones_like(n2), jnp.zeros_like(n2)
        k_n2 = jax.jvp(fast, (n2, ws), (one, zero))[1]
        k_w = jax.jvp(fast, (n2, ws), (zero, one))[1]
        a, b = 2.0 * k_n2 * scale, k_w * scale  # `· 2^-k`: see rescale_with_scale
        first = jnp.arange(4) == 0
        g = jnp.where(first, b[..., None], a[..., None] * (q * scale[..., None]))  # [B, A v_s]
        return k_of(q), jnp.sum(g * dq, axis=-1)

    return functools.wraps(factor)(k_of)


@jax.custom_jvp
def log_norm(q):
    """`ln‖q‖` of `q` `(..., 4)` at any magnitude: `½ ln‖q 2^-k‖² + ln 2^k` (`rescale`), NaN at 0.

    The derivative rule `d ln‖q‖ = ⟨q/‖q‖², dq⟩` is written in the row layout with one per-row
    scale `1/(‖q_s‖² 2^k)` (a divide, so XLA:CPU writes it out once) times `q_s = q 2^-k`:
    autodiff of the rescaled form wrote out the four scaled components for the transpose.
    """
    w, x, y, z, unscale = rescale(*(q[..., i] for i in range(4)))
    r2 = w * w + x * x + y * y + z * z
    return jnp.where(r2 > 0, 0.5 * jnp.log(r2) + _log_power_of_two(unscale), jnp.nan)


def _log_power_of_two(p):
    """`ln p` for `p` a finite normal power of two (`rescale`'s `unscale`): its exponent times ln 2.

    Integer arithmetic on the exponent field vectorises where XLA:CPU's `log` does not: a second
    `log` per row cost log ~6 % of its time.
    """
    info = jnp.finfo(p.dtype)
    bias = _exponent_bias(info)
    exponent = (lax.bitcast_convert_type(p, _INT[info.bits]) >> info.nmant) - bias
    return exponent.astype(p.dtype) * jnp.asarray(math.log(2.0), p.dtype)


@log_norm.defjvp
def _log_norm_jvp(primals, tangents):
    (q,), (dq,) = primals, tangents
    *qs, unscale, scale = rescale_with_scale(*(q[..., i] for i in range(4)))
    c = 1.0 / (functools.reduce(jnp.add, (c * c for c in qs)) * unscale)
    return log_norm(q), jnp.sum(c[..., None] * (q * scale[..., None]) * dq, axis=-1)
