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

import jax.numpy as jnp


def series_threshold(dtype) -> float:
    """Switch point `s0 = eps**(1/4)` of the Taylor branches, in the squared variable."""
    return float(jnp.finfo(dtype).eps) ** 0.25


def _horner(s, coefficients):
    out = jnp.full_like(s, coefficients[-1])
    for c in coefficients[-2::-1]:
        out = out * s + c
    return out


def _series_or(s, coefficients, closed_form, *, use_series=None):
    """`where(small, series(s), closed_form(s))` with the closed form kept away from s = 0."""
    small = s < series_threshold(s.dtype) if use_series is None else use_series
    s_closed = jnp.where(small, jnp.ones_like(s), s)
    s_series = jnp.where(small, s, jnp.zeros_like(s))  # large s would overflow s**3 in float32
    return jnp.where(small, _horner(s_series, coefficients), closed_form(s_closed))


# Taylor coefficients in s = x**2.
_SINC = (1.0, -1.0 / 6, 1.0 / 120, -1.0 / 5040)  # sin(x) / x
_COS = (1.0, -1.0 / 2, 1.0 / 24, -1.0 / 720)  # cos(x)
_ATAN = (1.0, -1.0 / 3, 1.0 / 5, -1.0 / 7)  # atan(x) / x


def sinc_sq(s):
    """`sin(x) / x` as a smooth function of `s = x**2` (s >= 0)."""
    return _series_or(s, _SINC, lambda s: jnp.sin(jnp.sqrt(s)) / jnp.sqrt(s))


def cos_sq(s):
    """`cos(x)` as a smooth function of `s = x**2` (s >= 0)."""
    return _series_or(s, _COS, lambda s: jnp.cos(jnp.sqrt(s)))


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
    singular = (n2 == 0) & ~w_pos
    n = jnp.sqrt(jnp.where(use_series | singular, jnp.ones_like(n2), n2))
    closed = jnp.where(singular, jnp.inf, jnp.arctan2(n, w) / n)
    return jnp.where(use_series, series, closed)


def sqrt0(s):
    """`sqrt(s)` whose derivative at s = 0 is 0 (the minimal-norm subgradient), not inf."""
    positive = s > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, s, jnp.ones_like(s))), 0.0)


def safe_norm(x, axis=-1):
    """Euclidean norm along `axis` with gradient 0 (not NaN) at the origin."""
    return sqrt0(jnp.sum(x * x, axis=axis))
