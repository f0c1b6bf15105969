"""Pose interpolation: screw motion (ScLERP) or decoupled slerp + lerp, and keyframe resampling."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from .._checks import check_increasing, increasing
from .._interpolate import _segments, _times_check
from .._public import public
from .._shapes import as_floats, check_last, prepare
from .._slerp import slerp
from ._algebra import Pose, compose_c, difference_c, pack, split
from ._explog import exp, log

METHODS = ("screw", "decoupled")


def _check_method(fn, method):
    if method not in METHODS:
        raise ValueError(f"jaxquat.pose.{fn}: method must be one of {METHODS}, got {method!r}.")


def _interpolate(a, b, t, method):
    """`interpolate` on prepared (broadcast, same dtype) arrays."""
    if method == "screw":
        xi = log(pack(*difference_c(split(a), split(b))))
        return pack(*compose_c(split(exp(t[..., None] * xi)), split(a)))
    q = slerp(a[..., :4], b[..., :4], t)
    u = (1.0 - t)[..., None]
    return jnp.concatenate([q, u * a[..., 4:] + t[..., None] * b[..., 4:]], axis=-1)


@public(static=("method",))
def interpolate(a: ArrayLike, b: ArrayLike, t: ArrayLike, *, method: str = "screw") -> Pose:
    """Pose between `a` (t = 0) and `b` (t = 1); `t` outside [0, 1] extrapolates.

    * `"screw"` (default): ScLERP, the constant-twist screw motion `exp(t · log(b a⁻¹)) a`
      (a rotation about and a translation along one fixed axis, at constant speed; the same
      curve as dual-quaternion ScLERP). `log` takes the rotation angle in [0, π], the shortest arc.
    * `"decoupled"`: `slerp` of the rotations (shortest arc) and linear interpolation of the
      translations, `(1 − t) ta + t tb`: the translation moves on a straight line.

    Both pass through `a` at t = 0 and `b` at t = 1 (its `q` possibly as `−q`, the same
    rotation). Smooth in `a`, `b` and `t`, with finite exact gradients as the two poses
    coincide (`b a⁻¹` is computed from differences, then the series branches of `log`/`exp`).
    At a relative rotation of exactly π the screw axis is ambiguous; `log`'s canonical choice
    is taken.

    Args:
        a: `(..., 7)` start poses.
        b: `(..., 7)` end poses.
        t: `(...)` parameters, broadcast against the leading axes of `a` and `b` (poses `(7,)`
            and `t` `(5,)` give `(5, 7)`).
        method: `"screw"` or `"decoupled"`.

    Returns:
        `(..., 7)` poses, shape `broadcast(a, b, t) + (7,)`.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> a = jq.pose.identity()
        >>> b = jq.pose.from_parts(jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi / 2), [1.0, 1.0, 0.0])
        >>> T = jq.pose.interpolate(a, b, jnp.array([0.0, 0.5, 1.0]))
        >>> print(T.shape, jq.angle(T[1, :4]).round(6))
        (3, 7) 0.785398
        >>> print(jq.pose.interpolate(a, b, 0.5, method="decoupled")[4:])  # straight line
        [0.5 0.5 0. ]
    """
    _check_method("interpolate", method)
    a, b, t = prepare("pose.interpolate", a=(a, 7), b=(b, 7), t=(t, ()))
    return _interpolate(a, b, t, method)


@public(static=("method", "outside"), check=_times_check("pose.resample"))
def resample(
    times: ArrayLike,
    poses: ArrayLike,
    query: ArrayLike,
    *,
    method: str = "decoupled",
    outside: str = "clamp",
) -> Pose:
    """Pose at each `query` time from keyframes `poses` at increasing `times` (a trajectory resampled).

    Piecewise `interpolate` between neighbouring keyframes, with the conventions of
    `jaxquat.interpolate`: within segment i, `u = (query − tᵢ)/(tᵢ₊₁ − tᵢ)`.

    Args:
        times: `(K,)` strictly increasing key times, K ≥ 2 (unsorted, repeated or NaN times:
            `ValueError` when concrete, NaN poses when traced).
        poses: `(..., K, 7)` keyframes; leading axes are independent trajectories.
        query: query times, any shape `Q`.
        method: `"decoupled"` (default: slerp + linear translation, as most trajectory tools
            resample) or `"screw"`.
        outside: `"clamp"` (default) holds the first/last keyframe for queries before/after
            the key range; `"extrapolate"` continues the first/last segment's motion.

    Returns:
        `(..., *Q, 7)` poses. Differentiable in `poses`, `times` and `query` (the segment
        lookup is piecewise constant, as it must be).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> keys = jq.pose.from_parts(jq.identity(), jnp.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]]))
        >>> print(jq.pose.resample(jnp.array([0.0, 1.0, 2.0]), keys, jnp.array([0.5, 1.5]))[:, 4:])
        [[0.5 0.  0. ]
         [1.  1.  0. ]]
    """
    _check_method("resample", method)
    if outside not in ("clamp", "extrapolate"):
        raise ValueError(f"jaxquat.pose.resample: outside must be 'clamp' or 'extrapolate', got {outside!r}.")
    times, poses, query = as_floats(times, poses, query)
    check_last("pose.resample", "poses", poses, 7)
    if times.ndim != 1 or times.shape[0] < 2 or poses.ndim < 2 or poses.shape[-2] != times.shape[0]:
        raise ValueError(
            "jaxquat.pose.resample: need `times` (K,) with K >= 2 and `poses` (..., K, 7); "
            f"got times {tuple(times.shape)} and poses {tuple(poses.shape)}."
        )
    check_increasing("pose.resample", "times", times)  # concrete times; traced ones give NaN below
    i, u, _ = _segments(times, query, outside)
    a, b = jnp.take(poses, i, axis=-2), jnp.take(poses, i + 1, axis=-2)
    u = jnp.broadcast_to(u, a.shape[:-1])
    # unsorted (or NaN) key times have no meaning: NaN, never a finite wrong pose (as jq.interpolate)
    return jnp.where(increasing(times), _interpolate(a, b, u, method), jnp.nan)
