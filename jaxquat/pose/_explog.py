"""SE(3) exponential and logarithm, twist `ξ = [ω, v]` (`[rx, ry, rz, vx, vy, vz]`, SciPy's order).

    exp(ξ) = [exp_q(ω), V(ω) v],   V = I + B [ω]× + C [ω]×²,
    B = (1 − cos θ)/θ² = ½ sinc²(θ/2),   C = (θ − sin θ)/θ³,            θ = ‖ω‖,
    log(T) = [ω, V⁻¹ t],           V⁻¹ = I − ½ [ω]× + D [ω]×²,   D = (1 − (θ/2) cot(θ/2))/θ².

> Barfoot, "State Estimation for Robotics" (2017), eqs. 7.86 and 7.95; SciPy's
> `RigidTransform.from_exp_coords` / `as_exp_coords` use the same coordinates.

Every coefficient is a smooth function of `s = θ²` (never of θ), so the map and its first and
second derivatives are exact at ω = 0. B needs no series (`sinc_cos_sq` of `_safe` handles it).
C and D cancel catastrophically as θ → 0, so they switch (double `where`, as `_safe`) to their
Taylor polynomials in `s`, six terms each. The switch `s0 = (1e9 eps)^(1/7)` balances, at second
order, autodiff's cancellation error in the closed forms (about `eps/θ⁴`) against the
truncation error of the six-term series (about `θ¹⁰/1e9`): `s0` = 1.98 in float32 (θ = 1.41),
0.11 in float64 (θ = 0.33), second-derivative errors of a few `eps^(5/7)` on both sides.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .. import _components as C
from .._public import public
from .._safe import _horner, half_angle_ratio, power_of_two_scale, rescale, sinc_cos_sq, unit_scale_at_zero
from .._shapes import prepare
from ._algebra import Pose, pack, split

Twist = Float[Array, "*batch 6"]

# Taylor coefficients in s = θ².
_C = (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800, -1 / 6227020800)  # (θ − sin θ)/θ³
# (1 − x cot x)/θ², x = θ/2: from x cot x = Σ (−1)ⁿ B₂ₙ (2x)²ⁿ/(2n)! (Bernoulli numbers B₂ₙ).
_D = (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160, 691 / 1307674368000)


def v_threshold(dtype) -> float:
    """Switch `s0 = (1e9 eps)^(1/7)` of the C and D series, in `s = θ²` (module docstring)."""
    return (1e9 * float(jnp.finfo(dtype).eps)) ** (1 / 7)


def _switched(s, series, closed_numerator):
    """`series(s)` below the switch, `closed_numerator / s` above (double `where`: no 0/0)."""
    small = s < v_threshold(s.dtype)
    s_series = jnp.where(small, s, jnp.zeros_like(s))
    s_closed = jnp.where(small, jnp.ones_like(s), s)
    return jnp.where(small, _horner(s_series, series), closed_numerator / s_closed)


@public()
def exp(xi: ArrayLike) -> Pose:
    """SE(3) exponential of a twist `ξ = [ω, v]` `(..., 6)`: the pose `[exp_q(ω), V(ω) v]` `(..., 7)`.

    `ω` is a rotation vector (`exp_q(ω) = jaxquat.from_rotvec(ω)`), `v` the translational part,
    `V = I + (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×²` (the module docstring). The order is
    SciPy's `RigidTransform.from_exp_coords`. Smooth everywhere; values, first and second
    derivatives are exact at and near ξ = 0 (series in θ² below the switch).

    Examples:
        >>> import jaxquat as jq, jax, jax.numpy as jnp
        >>> T = jq.pose.exp(jnp.array([0.0, 0.0, jnp.pi, 1.0, 0.0, 0.0]))  # half a screw turn
        >>> print(T.round(6) + 0.0)
        [0.       0.       0.       1.       0.       0.63662  0.      ]
        >>> print(jax.jacfwd(jq.pose.exp)(jnp.zeros(6))[4:, 3:])  # dt/dv = I at ξ = 0, not NaN
        [[1. 0. 0.]
         [0. 1. 0.]
         [0. 0. 1.]]
    """
    xi = prepare("pose.exp", xi=(xi, 6))
    c = C.unstack(xi)
    w, v = c[:3], c[3:]
    s = C.sumsq(*w)
    sinc_h, cos_h = sinc_cos_sq(0.25 * s)  # sin(θ/2)/(θ/2), cos(θ/2)
    k = 0.5 * sinc_h
    b = k * sinc_h  # (1 − cos θ)/θ² = ½ sinc²(θ/2)
    cc = _switched(s, _C, 1.0 - sinc_h * cos_h)  # (θ − sin θ)/θ³ with sin θ = θ sinc(θ/2) cos(θ/2)
    t = _linear_in_translation(lambda v: tuple(vi + b * x + cc * y for vi, x, y in zip(v, *_crosses(w, v))), v)
    return pack((cos_h, *(k * wi for wi in w)), t)


def _crosses(w, v):
    """`(ω × v, ω × (ω × v))`."""
    wv = C.cross(w, v)
    return wv, C.cross(w, wv)


def _linear_in_translation(f, v):
    """`f(v)` for `f` linear in the vector `v` (components), evaluated on `v · 2^-k` and scaled back.

    `ω × (ω × v)` reaches `θ²‖v‖` (π² ≈ 10 times ‖v‖): the translation part of `exp` and `log`
    overflowed float32 for ‖v‖ above ~max/20 although the result is of the size of `v`. A power of
    two is exact, so nothing changes elsewhere; `v = 0` keeps the scale 1 (`unit_scale_at_zero`)."""
    # the float maximum, not `rescale`'s integer one on the bit patterns: that split exp's loop (4x slower)
    scale, unscale = unit_scale_at_zero(*power_of_two_scale(functools.reduce(jnp.maximum, map(jnp.abs, v))))
    return tuple(c * unscale for c in f([c * scale for c in v]))


@public()
def log(T: ArrayLike) -> Twist:
    """SE(3) logarithm: the twist `[ω, V(ω)⁻¹ t]` `(..., 6)` of a pose `(..., 7)`, with `exp(log(T)) == T`.

    `ω = jaxquat.to_rotvec(q)`, angle in `[0, π]`; `q` and `−q` give the same twist (SciPy's
    `as_exp_coords`). At exactly θ = π the two rotation vectors `±π n̂` are the same rotation;
    the one from the sign-canonical `q` (`jaxquat.canonicalize`) is returned, so the choice does
    not depend on the sign of the input. `V⁻¹ = I − ½ [ω]× + (1 − (θ/2) cot(θ/2))/θ² [ω]×²`.
    Invariant to the scale of `q`; the zero quaternion gives NaN. Values, first and second
    derivatives are exact at and near the identity and up to (not across) θ = π.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> xi = jnp.array([0.0, 0.0, 1.0, 0.5, 0.0, 0.0])
        >>> print(jq.pose.log(jq.pose.exp(xi)).round(6) + 0.0)
        [0.  0.  1.  0.5 0.  0. ]
    """
    T = prepare("pose.log", T=(T, 7))
    q, t = split(T)
    w, *u, _ = rescale(*q)  # the rotation is scale-invariant; squares of 1e20 overflow float32
    x, y, z = u
    lead = jnp.where(w != 0, w, jnp.where(x != 0, x, jnp.where(y != 0, y, z)))
    sign = jnp.where(lead < 0, -1.0, 1.0).astype(T.dtype)
    n2 = C.sumsq(*u)
    aw = jnp.abs(w)
    r = half_angle_ratio(n2, aw)  # (θ/2) / ‖u‖ (float32: a polynomial, no atan2; float64: atan2)
    k = 2.0 * sign * r
    omega = tuple(k * c for c in u)
    s = 4.0 * r * r * n2  # θ², smooth at the identity
    d = _switched(s, _D, 1.0 - aw * r)  # (θ/2) cot(θ/2) = |w| (θ/2)/‖u‖
    v = _linear_in_translation(lambda t: tuple(ti - 0.5 * a + d * b for ti, a, b in zip(t, *_crosses(omega, t))), t)
    out = C.stack(*omega, *v)
    return jnp.where((w * w + n2 > 0)[..., None], out, jnp.nan)
