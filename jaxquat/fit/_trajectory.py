"""Fitting keyframe orientations to time-stamped observations, through the interpolant."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._algebra import conjugate, multiply, normalize, rotate
from .._checks import check_increasing, check_nonnegative, check_positive, increasing, is_concrete
from .._interpolate import METHODS, interpolate
from .._rotvec import to_rotvec
from .._shapes import as_arrays, float_dtype
from . import _robust
from ._api import rotation
from ._closed import coordinate_unit, power_of_two
from ._compile import fit_jit
from ._iterative import _chart_quat, _exp_chart, _hessian_solver, _sqrt_weight, gauss_newton_polish


class TrajectoryResult(eqx.Module):
    """Result of `jaxquat.fit.trajectory`: `keys` `(K, 4)`, `rms`, `converged`, `steps`, and
    `degenerate`: the observations (with the smoothness term) do not determine every key — a key
    no weighted observation reaches, or one that turns freely about some axis — so that the keys
    returned are one of many optima (the Gauss–Newton matrix JᵀJ at the answer is singular to
    rounding). False for a NaN answer (`converged` is False there)."""

    keys: Float[Array, "K 4"]
    rms: Float[Array, ""]
    converged: Bool[Array, ""]
    steps: Int[Array, ""]
    degenerate: Bool[Array, ""]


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

    Hostile input: unsorted (or repeated, or NaN) key times, negative weights, `loss_scale` ≤ 0
    and `smoothness` < 0 are a `ValueError` when concrete; traced, `keys` and `rms` are NaN and
    `converged` False. Zero-weight observations are ignored even if they hold NaN or inf.
    Shapes are checked against `times` and `key_times` (N ≥ 1, K ≥ 2), naming this function.
    float16/bfloat16 are fitted in float32 and rounded back.

    Args:
        key_times: `(K,)` strictly increasing key times.
        times: `(N,)` observation times, N ≥ 1.
        source: `(N, 3)` a vector in the moving frame.
        target: `(N, 3)` its measurement in the fixed frame.
        weights: `(N,)` non-negative weights.
        init: `(K, 4)` starting keys (default: a closed-form fit of the observations near each key).
        method: the interpolant, as in `jaxquat.interpolate`.
        smoothness: λ ≥ 0.
        loss: optional robust loss, as in `jaxquat.fit.pose`.
        loss_scale: its scale, as in `jaxquat.fit.pose`.

    Returns:
        `TrajectoryResult(keys, rms, converged, steps, degenerate)`; differentiable in the
        observations by implicit differentiation (valid where `converged`). The keys are polished by
        Gauss–Newton steps at the solver's answer; `converged` means the last step is ≤ `atol`,
        or ≤ √atol where Levenberg–Marquardt converged too (where JᵀJ is positive definite;
        elsewhere, Levenberg–Marquardt's own test). With `init` given, also that the
        objective's Hessian there has no negative curvature (central differences of its
        gradient): a start at a saddle or a maximum (keys 180° off about a principal axis of
        their observations) stays there, and is unconverged. The default start, each key's
        closed-form fit (the minimum of its own observations), skips the test, which adds a
        reverse-mode program (first call +25–45 % at K = 10 and 50). Float32 data
        with x64 enabled are solved in float64 (float64 tolerances) and rounded back.
    """
    key_times, times, source, target, weights, init = as_arrays(key_times, times, source, target, weights, init)
    if method not in METHODS:
        raise ValueError(f"jaxquat.fit.trajectory: method must be one of {METHODS}, got {method!r}.")
    _robust.check_loss("trajectory", loss)
    check_increasing("fit.trajectory", "key_times", key_times)
    check_nonnegative("fit.trajectory", "weights", weights)
    check_positive("fit.trajectory", "loss_scale", loss_scale)
    if is_concrete(smoothness) and not np.all(np.asarray(smoothness) >= 0):
        raise ValueError(f"jaxquat.fit.trajectory: `smoothness` must be >= 0 (and not NaN), got {smoothness!r}.")
    # arrays, not static floats: one compiled program for every value (a sweep compiled once per value)
    loss_scale, smoothness = as_arrays(loss_scale, smoothness)
    return _trajectory_jit(key_times, times, source, target, weights, init=init, method=method, smoothness=smoothness,
                           loss=loss, loss_scale=loss_scale, max_steps=max_steps, rtol=rtol, atol=atol)


def _no_negative_curvature(residual, y0, args):
    """Whether `½ ‖r(y)‖²` has no negative curvature at `y0` (values only).

    The Gauss–Newton certificate's `JᵀJ` is positive semi-definite everywhere, so a saddle or a
    maximum of the objective (keys 180° off about a principal axis of their observations) passed
    it with `converged=True`. The Hessian here is central differences of the reverse-mode gradient
    (`2·3K` gradients in one `vmap`, step `eps^⅓` in the chart: error ~`eps^⅔`, far below the
    test's `3K √eps max |λ|` margin), tested as the Gauss–Newton matrix is (`_hessian_solver`). One
    reverse pass per direction: the exact Hessian's forward-over-reverse program through
    `interpolate` compiled 3x the fit (`gauss_newton_polish`).
    """
    y0, args = jax.lax.stop_gradient((y0, args))
    grad = jax.grad(lambda y: 0.5 * jnp.sum(residual(y, args) ** 2))
    h = float(jnp.finfo(y0.dtype).eps) ** (1 / 3)
    eye = jnp.eye(y0.shape[0], dtype=y0.dtype)
    g = jax.vmap(grad)(y0[None, :] + h * jnp.concatenate([eye, -eye]))
    half = y0.shape[0]
    hess = (g[:half] - g[half:]) / (2 * h)
    return _hessian_solver(0.5 * (hess + hess.T))[2]


def _shaped(key_times, times, source, target, weights, init):
    """Convert and check every argument against `times` `(N,)` and `key_times` `(K,)`, naming
    `fit.trajectory` (not the functions it calls) in each message."""
    fn = "jaxquat.fit.trajectory"
    arrays = [x for x in (key_times, times, source, target, weights, init) if x is not None]
    dtype = float_dtype(*arrays)
    key_times, times, source, target = (jnp.asarray(x, dtype) for x in (key_times, times, source, target))
    if key_times.ndim != 1 or key_times.shape[0] < 2:
        raise ValueError(f"{fn}: `key_times` must have shape (K,) with K >= 2, got shape {tuple(key_times.shape)}.")
    if times.ndim != 1 or times.shape[0] == 0:
        raise ValueError(
            f"{fn}: `times` must have shape (N,) with N >= 1 observations, got shape {tuple(times.shape)}."
        )
    n, k = times.shape[0], key_times.shape[0]
    weights = jnp.ones(times.shape, dtype) if weights is None else jnp.asarray(weights, dtype)
    init = None if init is None else jnp.asarray(init, dtype)
    for name, x, shape in (("source", source, (n, 3)), ("target", target, (n, 3)), ("weights", weights, (n,)),
                           ("init", init, (k, 4))):
        if x is not None and tuple(x.shape) != shape:
            against = f"`key_times` {(k,)}" if name == "init" else f"`times` {(n,)}"
            raise ValueError(f"{fn}: `{name}` must have shape {shape} to match {against}, got shape {tuple(x.shape)}.")
    return key_times, times, source, target, weights, init


@fit_jit  # one program per configuration (see fit._api._fit_jit)
def _trajectory_jit(key_times, times, source, target, weights, *, init, method, smoothness, loss, loss_scale,
                    max_steps, rtol, atol):
    key_times, times, source, target, weights, init = _shaped(key_times, times, source, target, weights, init)
    dtype = times.dtype
    # half precision: solve in float32, round the keys back; float32 with x64 on: in float64
    # (optimistix builds Levenberg–Marquardt's damping in float64 whenever x64 is on, and its linear
    # solve raised "Vector and operator structures do not match" for float32 data, as `solve_one`)
    wide = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    if dtype != wide and (jnp.finfo(dtype).bits < 32 or jax.config.jax_enable_x64):
        up = lambda x: None if x is None else x.astype(wide)  # noqa: E731
        res = _trajectory_jit(*(up(x) for x in (key_times, times, source, target, weights)), init=up(init),
                              method=method, smoothness=smoothness, loss=loss, loss_scale=loss_scale,
                              max_steps=max_steps, rtol=rtol, atol=atol)
        return eqx.tree_at(lambda r: (r.keys, r.rms), res, (res.keys.astype(dtype), res.rms.astype(dtype)))
    # zero-weight rows are padding (as in fit.pose): replaced, so no 0 · NaN reaches a sum
    drop = weights == 0
    times = jnp.where(drop, key_times[0], times)
    source, target = (jnp.where(drop[:, None], 0.0, x) for x in (source, target))
    weights = jnp.where(drop, 0.0, weights)
    loss_scale, smoothness = jnp.asarray(loss_scale, dtype), jnp.asarray(smoothness, dtype)
    raw = (weights, loss_scale, smoothness)
    # In units of the largest coordinate and the largest weight (powers of two: exact), as fit.pose:
    # the solver's tolerances are absolute (weights times 1e-20 stopped at the start, keys 0.47 rad
    # off, "converged"). The smoothness term is in rotation units, so √λ is divided by both.
    unit = coordinate_unit(source, target, axis=None)
    heavy = power_of_two(jnp.max(weights, initial=0.0))
    source, target, weights, loss_scale = source / unit, target / unit, weights / heavy, loss_scale / unit
    root_smoothness = jnp.sqrt(jnp.where(smoothness >= 0, smoothness, 0.0)) / unit / jnp.sqrt(heavy)
    tol = float(jnp.finfo(dtype).eps) ** 0.75
    q0 = _initial_keys(key_times, times, source, target, weights) if init is None else normalize(init)
    q0 = jax.lax.stop_gradient(q0)

    def residual_at(base, chart):
        def residual(y, args):
            src, tgt, w = args
            k = chart(y.reshape(-1, 3), base)
            r = rotate(interpolate(key_times, k, times, method=method), src) - tgt
            factor = _sqrt_weight(w)  # squares summing to Σ wᵢ ρ(eᵢ), eᵢ unweighted (not ρ(wᵢ eᵢ))
            if loss is not None:
                factor = factor * jnp.sqrt(_robust.ratio(loss, jnp.sum(r * r, axis=-1), loss_scale))
            r = factor[:, None] * r
            steps = to_rotvec(multiply(k[1:], conjugate(k[:-1])))
            smooth = root_smoothness * (steps[1:] - steps[:-1])
            return jnp.concatenate([r.reshape(-1), smooth.reshape(-1)])

        return residual

    atol = tol if atol is None else atol
    solver = optx.LevenbergMarquardt(rtol=tol if rtol is None else rtol, atol=atol)
    y0 = jnp.zeros(q0.shape[0] * 3, times.dtype)
    args = (source, target, weights)
    sol = optx.least_squares(residual_at(q0, _exp_chart), solver, y0, args, max_steps=max_steps, throw=False)
    # polished and certified by Gauss–Newton steps in the Gibbs chart at the answer (values only;
    # the derivative is optimistix's implicit one): without them float32 keys stopped ~1e-4 rad
    # from the optimum, "converged" (Cauchy: 2.5e-5 -> 1.2e-7 rad)
    found = _exp_chart(sol.value.reshape(-1, 3), q0)
    d, converged, determined = gauss_newton_polish(residual_at(jax.lax.stop_gradient(found), _chart_quat),
                                                   jnp.zeros_like(y0), args, sol.result == optx.RESULTS.successful,
                                                   atol)
    keys = found + jax.lax.stop_gradient(_chart_quat(d.reshape(-1, 3), found) - found)
    # A stationary point that is no minimum passes the Gauss–Newton certificate (JᵀJ is never
    # indefinite). The solver stays at one only if it starts there, which a given `init` can (keys
    # 180° off about a principal axis of their observations); the default start (each key's
    # closed-form fit) is none, and the test costs a reverse-mode program through `interpolate`
    # (first call +25-45 %, K = 10 and 50): only given starts take it.
    if init is not None:
        converged = converged & _no_negative_curvature(residual_at(jax.lax.stop_gradient(keys), _chart_quat), y0,
                                                       args)
    q = interpolate(key_times, keys, times, method=method)
    e = jnp.sum((rotate(q, source) - target) ** 2, axis=-1)
    wsum = jnp.sum(weights)
    rms = unit * jnp.sqrt(jnp.sum(weights * e) / jnp.where(wsum > 0, wsum, 1.0))
    weights, loss_scale, smoothness = raw
    # Values that could not raise here (traced): unsorted or NaN key times, negative weights,
    # loss_scale <= 0, smoothness < 0. No answer then, and never converged=True beside a NaN.
    valid = increasing(key_times) & ~jnp.any(weights < 0) & (loss_scale > 0) & (smoothness >= 0)
    keys = jnp.where(valid, jnp.where(keys[..., :1] < 0, -keys, keys), jnp.nan)
    rms = jnp.where(valid, rms, jnp.nan)
    answered = jnp.all(jnp.isfinite(keys)) & jnp.isfinite(rms)
    # before this flag, all-zero observations gave identity keys with converged=True and no sign
    # that any other keys fitted them as well
    return TrajectoryResult(keys=keys, rms=rms, converged=converged & answered,
                            steps=jnp.asarray(sol.stats["num_steps"], jnp.int32), degenerate=answered & ~determined)
