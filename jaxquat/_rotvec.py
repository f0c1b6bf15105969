"""Rotation vectors (axis × angle) <-> quaternions."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from . import _components as C
from ._algebra import Quat, Vec3
from ._public import public
from ._safe import homogeneous_factor, rescale, scaled_sinc_cos
from ._shapes import prepare, quats


@public()
def from_rotvec(r: ArrayLike) -> Quat:
    """Quaternion of the rotation vector `r = θ n̂`: `[cos(θ/2), sinc(θ/2) r/2]`, shape `(..., 4)`.

    Equal to `exp([0, r/2])`; smooth everywhere with exact first and second derivatives at
    `r = 0` (series in `‖r‖²`).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> print(jq.from_rotvec(jnp.array([0.0, 0.0, jnp.pi])))
        [0. 0. 0. 1.]
    """
    r = prepare("from_rotvec", r=(r, 3))
    half = tuple(0.5 * c for c in C.unstack(r))
    s = C.sumsq(*half)
    cos, k = scaled_sinc_cos(False, False, s, s)  # (cos, sinc) of ‖r‖/2 (the second s is unused)
    return C.stack(cos, *(k * c for c in half))


@public()
def to_rotvec(q: ArrayLike) -> Vec3:
    """Rotation vector `θ n̂` with θ ∈ [0, π] (the shortest representative), shape `(..., 3)`.

    `2 atan2(‖v‖, |w|) / ‖v‖ · sign(w) v` for `q = [w, v]`, scale-invariant in `q`. Smooth at
    the identity (derivative `2 I` with respect to `v`); at θ = π the vector's sign is that of
    the input's `v` (both `±π n̂` are the same rotation). Exact at any magnitude of `q`
    (rescaled by a power of two before squaring); the zero quaternion, NaN and inf give NaN.
    Float32 computes `atan2(‖v‖, |w|)/‖v‖` by the half-angle polynomial of
    `jaxquat._safe.half_angle_ratio` (within 2 ulp, no atan2); float64 by XLA's `atan2`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.to_rotvec(jq.from_axis_angle([0.0, 1.0, 0.0], 2.0)).round(6))  # float32: within an ulp or two
        [0. 2. 0.]
    """
    q = quats("to_rotvec", q=q)
    _, *v_s, _ = rescale(*C.unstack(q))
    k = _rotvec_factor(q)  # one loop; each output column reads it and the raw components
    return C.stack(*(k * c for c in v_s))


@homogeneous_factor
def _rotvec_factor(n2, w, ratio):
    """`2 sign(w) atan2(n, |w|)/n`, NaN for the zero quaternion."""
    sign = jnp.where(w < 0, -1.0, 1.0).astype(w.dtype)
    k = 2.0 * sign * ratio(n2, jnp.abs(w))
    # the NaN guard as a divide (by 1 or NaN): XLA:CPU then writes the factor out once instead of
    # recomputing the kernel in each output column
    return k / jnp.where(w * w + n2 > 0, 1.0, jnp.nan).astype(w.dtype)
