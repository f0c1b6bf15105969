"""Fitting keyframe orientations to time-stamped observations, through the interpolant."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._algebra import conjugate, multiply, rotate
from .._interpolate import interpolate
from .._rotvec import from_rotvec, to_rotvec
from .._shapes import as_arrays, as_floats, check_last
from . import _robust
from ._api import rotation


class TrajectoryResult(eqx.Module):
    """Result of `jaxquat.fit.trajectory`: `keys` `(K, 4)`, `rms`, `converged`, `steps`."""

    keys: Float[Array, "K 4"]
    rms: Float[Array, ""]
    converged: Bool[Array, ""]
    steps: Int[Array, ""]


def _initial_keys(key_times, times, source, target, weights):
    """Per key, the closed-form rotation of the observations near it (hat weights)."""
    spacing = jnp.concatenate([jnp.diff(key_times)[:1], jnp.diff(key_times)])
    hat = jnp.maximum(0.0, 1.0 - jnp.abs(times[None, :] - key_times[:, None]) / spacing[:, None])
    return rotation(source, target, weights[None, :] * hat).quaternion


def trajectory(key_times: ArrayLike, times: ArrayLike, source: ArrayLike, target: ArrayLike,
               weights: ArrayLike | None = None, *, init: ArrayLike | None = None, method: str = "slerp",
               smoothness: float = 0.0, loss: str | None = None, loss_scale: float = 1.0, max_steps: int = 200,
               rtol: float | None = None, atol: float | None = None) -> TrajectoryResult:
    """Keyframes `q_k` at `key_times` such that `interpolate(key_times, q, tᵢ)` rotates `sourceᵢ` onto `targetᵢ`.

    Minimises `Σ wᵢ ρ(‖rotate(q(tᵢ), sourceᵢ) − targetᵢ‖²) + λ Σ_k ‖log(q_{k+1} q_k*) − log(q_k q_{k−1}*)‖²`
    (rotation-vector second differences; `λ = smoothness`) with optimistix Levenberg–Marquardt in
    a tangent chart per key, gradients flowing through `interpolate` (slerp, squad or spline).

    Args:
        key_times: `(K,)` increasing key times.
        times: `(N,)` observation times.
        source: `(N, 3)` a vector in the moving frame.
        target: `(N, 3)` its measurement in the fixed frame.
        weights: `(N,)` non-negative weights.
        init: `(K, 4)` starting keys (default: a closed-form fit of the observations near each key).
        method: the interpolant, as in `jaxquat.interpolate`.
        smoothness: λ ≥ 0.
        loss: optional robust loss, as in `jaxquat.fit.pose`.
        loss_scale: its scale, as in `jaxquat.fit.pose`.

    Returns:
        `TrajectoryResult(keys, rms, converged, steps)`; differentiable in the observations by
        implicit differentiation (valid where `converged`).
    """
    key_times, times, source, target, weights, init = as_arrays(key_times, times, source, target, weights, init)
    return _trajectory_jit(key_times, times, source, target, weights, init=init, method=method, smoothness=smoothness,
                           loss=loss, loss_scale=loss_scale, max_steps=max_steps, rtol=rtol, atol=atol)


@eqx.filter_jit  # one program per configuration (see fit._api._fit_jit)
def _trajectory_jit(key_times, times, source, target, weights, *, init, method, smoothness, loss, loss_scale,
                    max_steps, rtol, atol):
    key_times, times, source, target = as_floats(key_times, times, source, target)
    check_last("fit.trajectory", "source", source, 3)
    check_last("fit.trajectory", "target", target, 3)
    weights = jnp.ones(times.shape, times.dtype) if weights is None else jnp.asarray(weights, times.dtype)
    _robust.check_loss("trajectory", loss)
    tol = float(jnp.finfo(times.dtype).eps) ** 0.75
    q0 = _initial_keys(key_times, times, source, target, weights) if init is None else jnp.asarray(init, times.dtype)
    q0 = jax.lax.stop_gradient(q0)

    def keys_of(y):
        return multiply(from_rotvec(y.reshape(-1, 3)), q0)

    def residual(y, args):
        src, tgt, w = args
        q = interpolate(key_times, keys_of(y), times, method=method)
        r = jnp.sqrt(w)[:, None] * (rotate(q, src) - tgt)
        if loss is not None:
            r = r * jnp.sqrt(_robust.ratio(loss, jnp.sum(r * r, axis=-1), loss_scale))[:, None]
        k = keys_of(y)
        steps = to_rotvec(multiply(k[1:], conjugate(k[:-1])))
        smooth = jnp.sqrt(smoothness) * (steps[1:] - steps[:-1])
        return jnp.concatenate([r.reshape(-1), smooth.reshape(-1)])

    solver = optx.LevenbergMarquardt(rtol=tol if rtol is None else rtol, atol=tol if atol is None else atol)
    y0 = jnp.zeros(q0.shape[0] * 3, times.dtype)
    sol = optx.least_squares(residual, solver, y0, (source, target, weights), max_steps=max_steps, throw=False)
    keys = keys_of(sol.value)
    q = interpolate(key_times, keys, times, method=method)
    e = jnp.sum((rotate(q, source) - target) ** 2, axis=-1)
    rms = jnp.sqrt(jnp.sum(weights * e) / jnp.sum(weights))
    return TrajectoryResult(keys=jnp.where(keys[..., :1] < 0, -keys, keys), rms=rms,
                            converged=sol.result == optx.RESULTS.successful,
                            steps=jnp.asarray(sol.stats["num_steps"], jnp.int32))
