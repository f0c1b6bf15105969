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
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from . import _components as C
from ._algebra import Quat, difference, multiply
from ._explog import power
from ._safe import atan_ratio, sinc_sq
from ._shapes import prepare


def _omega_sq(c0, c1):
    """ω² for component tuples, smooth at q0 == q1: ω = 2 atan2(‖q0 − q1‖, ‖q0 + q1‖)."""
    d2 = C.sumsq(*(a - b for a, b in zip(c0, c1)))
    s = jnp.sqrt(C.sumsq(*(a + b for a, b in zip(c0, c1))))
    half_over_norm = atan_ratio(d2, s)
    return 4.0 * d2 * half_over_norm * half_over_norm


def _slerp_weights(omega_sq, t):
    """`sin((1 − t) ω) / sin ω` and `sin(t ω) / sin ω` as smooth functions of ω²."""
    u = 1.0 - t
    denominator = sinc_sq(omega_sq)
    return u * sinc_sq(u * u * omega_sq) / denominator, t * sinc_sq(t * t * omega_sq) / denominator


def slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike, *, method: str = "geometric") -> Quat:
    """Shortest-arc spherical linear interpolation from `q0` (t = 0) to `q1` (t = 1).

    `sin((1 − t) ω)/sin ω · q0 + sin(t ω)/sin ω · q1'`, `q1' = ±q1` with `⟨q0, q1'⟩ ≥ 0`.
    Constant angular speed; `t` outside [0, 1] extrapolates along the same great circle.
    Inputs are expected to be unit quaternions (the result then is unit).

    Args:
        q0: `(..., 4)` start orientations.
        q1: `(..., 4)` end orientations.
        t: `(...)` interpolation parameters; broadcast against the leading axes of q0, q1.
        method: `"geometric"` (default, the sine-weight form above) or `"algebraic"`,
            `(q1' q0⁻¹)^t q0` (equal up to rounding, slower).

    Returns:
        `(..., 4)` interpolated quaternions, shape `broadcast(q0, q1, t) + (4,)`.

    Example:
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
    c0, c1 = C.unstack(q0), C.unstack(q1)
    flip = jnp.where(sum(a * b for a, b in zip(c0, c1)) < 0, -1.0, 1.0)
    c1 = tuple(flip.astype(q0.dtype) * c for c in c1)
    k0, k1 = _slerp_weights(_omega_sq(c0, c1), t)
    return C.stack(*(k0 * a + k1 * b for a, b in zip(c0, c1)))


def _slerp_algebraic(q0, q1, t):
    """`(q1' q0⁻¹)^t q0` (the design notes' algebraic form, with its misprint corrected)."""
    flip = jnp.sum(q0 * q1, axis=-1, keepdims=True) < 0
    q1 = jnp.where(flip, -q1, q1)
    return multiply(power(difference(q0, q1), t), q0)
