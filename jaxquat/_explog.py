"""Quaternion exponential, logarithm and power.

For a unit quaternion `q = [cos α, sin α n̂]` (α = θ/2 is the *half* rotation angle),
`log q = [0, α n̂]` and `exp [0, α n̂] = q`.  In general `exp [a, v] = e^a [cos‖v‖, sinc‖v‖ v]`
and `log q = [ln‖q‖, atan2(‖v‖, w) v/‖v‖]`.  The removable singularity at `v = 0` is handled by
`_safe` (series in `‖v‖²`; in float32, log's factor `atan2(n, |w|)/n` is `_safe.half_angle_ratio`,
a polynomial in `tan²(α/2)` with no switch at all), so first and second derivatives stay exact there.

Speed (float32 on XLA:CPU): log's per-row factor and `ln‖q‖` each run as one loop with a
row-layout derivative rule (`_safe.homogeneous_factor`, `_safe.log_norm`), and `power` forms
`exp(t log q)` from those per-row parts without writing `log q` out.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from . import _components as C
from ._algebra import Quat
from ._public import public
from ._safe import homogeneous_factor, log_norm, rescale, rsqrt, scaled_sinc_cos
from ._shapes import prepare, quats


@public()
def exp(p: ArrayLike) -> Quat:
    """Quaternion exponential `exp [a, v] = e^a [cos‖v‖, sinc(‖v‖) v]`, shape `(..., 4)`.

    Smooth everywhere; at `v = 0` (exactly, or 1e-12) the gradient and Hessian are exact
    (Taylor series in `‖v‖²` below the switch threshold of `jaxquat._safe`).

    Examples:
        >>> import jaxquat as jq, jax, jax.numpy as jnp
        >>> print(jq.exp(jnp.array([0.0, jnp.pi / 2, 0.0, 0.0])))  # 180° about x
        [0. 1. 0. 0.]
        >>> jax.jacobian(jq.exp)(jnp.zeros(4))[1:, 1:]  # naive sin(‖v‖)/‖v‖ gives NaN here
        Array([[1., 0., 0.],
               [0., 1., 0.],
               [0., 0., 1.]], dtype=float32)
    """
    p = quats("exp", p=p)
    a, *v = C.unstack(p)
    cos, sinc = scaled_sinc_cos(True, False, C.sumsq(*v), a)  # e^a cos‖v‖, e^a sinc‖v‖
    return C.stack(cos, *(sinc * c for c in v))


@public()
def log(q: ArrayLike) -> Quat:
    """Quaternion logarithm `[ln‖q‖, atan2(‖v‖, w) v/‖v‖]`, shape `(..., 4)`.

    For unit `q = [cos α, sin α n̂]` this is `[0, α n̂]` with α = θ/2 ∈ [0, π]: the principal
    branch, so `exp(log q) == q` for every non-zero q. On the negative real axis
    (`q = [-r, 0, 0, 0]`) the axis is undefined; the branch `[ln r, π, 0, 0]` is returned.
    The zero quaternion gives NaN (policy). Smooth, with exact derivatives, at `v = 0`, `w > 0`.
    Exact at any magnitude: `q` is rescaled by a power of two `2^-k` before squaring, and
    `ln‖q‖ = ½ ln‖q 2^-k‖² + ln 2^k`; NaN or inf components give NaN.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.log(jq.from_axis_angle([0.0, 1.0, 0.0], 1.0)))  # [0, θ/2 n̂]
        [0.  0.  0.5 0. ]
    """
    q = quats("log", q=q)
    a, v = _log_parts(q)
    return C.stack(a, *v)


def _log_parts(q):
    """`(ln‖q‖, v_log)`: the components of `log q`, each one loop over the raw components.

    Each output column reads the raw components and one per-row value: `k v_s` with `k` computed
    in one loop (`homogeneous_factor`), and the zero-quaternion
    NaN rides on `k` and `ln‖q‖` (a select on the whole `(..., 4)` output made every column
    recompute the rescale: log ran at 7x the floor).
    """
    raw = C.unstack(q)
    w, *v, _ = rescale(*raw)  # `v 2^-k`, recomputed from the raw components in each output column
    k = _log_factor(q)  # `atan2(n, w)/n` on the rescaled components; NaN for the zero quaternion
    on_negative_axis = (C.sumsq(*v) == 0) & (w < 0)
    pi_x = jnp.where(on_negative_axis, jnp.pi, 0.0).astype(q.dtype)
    return log_norm(q), (k * v[0] + pi_x, k * v[1], k * v[2])


@homogeneous_factor
def _log_factor(n2, w, ratio):
    """`atan2(n, w)/n` for the vector part of `log` (0 on the negative real axis, NaN past inf).

    `h = atan2(n, |w|)/n` by the half-angle kernel; for `w < 0` the angle is `π − n h`, so the
    factor is `π/n − h` (the genuine singularity of the logarithm at the negative real axis).
    """
    negative = w < 0
    h = ratio(n2, jnp.abs(w))
    inv_n = rsqrt(jnp.where(n2 == 0, jnp.ones_like(n2), n2))
    k = jnp.where(negative, jnp.pi * inv_n - h, h)
    k = jnp.where((n2 == 0) & negative, 0.0, k)
    r2 = w * w + n2  # zero: NaN (policy); inf components: ln‖q‖ = inf, the angle NaN
    # the NaN guard as a divide (by 1 or NaN): XLA:CPU then writes the factor out once instead of
    # recomputing the kernel in each output column
    return k / jnp.where((r2 > 0) & (r2 < jnp.inf), 1.0, jnp.nan).astype(w.dtype)


@public()
def power(q: ArrayLike, t: ArrayLike) -> Quat:
    """Power `q^t = exp(t log q)` of a unit quaternion, shape `broadcast(q, t)`.

    Rotates by `t` times the angle of `q` about its axis (the long way round if `w < 0`;
    canonicalise first for the shortest). `power(q, 2) == q q`, `power(q, -1) == q*`.

    Args:
        q: `(..., 4)` unit quaternions.
        t: `(...)` exponents; broadcast against `q`'s leading axes.

    Examples:
        >>> import jaxquat as jq
        >>> q = jq.from_axis_angle([0.0, 0.0, 1.0], 1.2)
        >>> print(jq.angle(jq.power(q, 0.5)))
        0.6
    """
    q, t = prepare("power", q=(q, 4), t=(t, ()))
    # exp of `t log q` from log's per-row parts, without writing `log q` out and reading it back
    a, v = _log_parts(q)
    v = tuple(t * c for c in v)
    cos, sinc = scaled_sinc_cos(True, True, C.sumsq(*v), t * a)  # e^{ta} cos‖t v‖, e^{ta} sinc‖t v‖
    return C.stack(cos, *(sinc * c for c in v))
