"""Iterative fits on the rotation manifold, with optimistix (primary) or jaxopt.

Unknowns live in a tangent chart at the starting rotation q̂: `y = [δ (3), t (3)?, log s (1)?]`
with `q = exp(δ/2) q̂ = from_rotvec(δ) q̂`. A raw 4-vector quaternion has a gauge direction
(its norm) that makes Gauss–Newton's normal matrix singular (optimistix hits a NaN linear
solve); the 3-dimensional chart has none. The chart is centred on a constant (stop-gradient)
start, so implicit differentiation of the optimum gives the true derivative of the fit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import optimistix as optx

from .._algebra import multiply
from .._rotvec import from_rotvec
from . import _closed, _robust

OPTIMISTIX = ("levenberg-marquardt", "gauss-newton", "dogleg", "bfgs")
JAXOPT = ("jaxopt-gauss-newton", "jaxopt-levenberg-marquardt", "jaxopt-lbfgs")
SOLVERS = ("closed",) + OPTIMISTIX + JAXOPT


def check_solver(fn, solver):
    if not (solver in SOLVERS or isinstance(solver, (optx.AbstractLeastSquaresSolver, optx.AbstractMinimiser))):
        raise ValueError(f"jaxquat.fit.{fn}: solver must be one of {SOLVERS} or an optimistix solver, got {solver!r}.")


def _unpack(y, q0, t0, s0, translation, scale):
    q = multiply(from_rotvec(y[:3]), q0)
    t = t0 + y[3:6] if translation else t0
    s = s0 * jnp.exp(y[-1]) if scale else s0
    return q, t, s


def _sqrt_weight(w):
    """√w with a zero (not infinite) derivative at w = 0: a zero-weight (padding) row must not
    turn the implicit gradient into `0 · ∞ = NaN`."""
    positive = w > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, w, 1.0)), 0.0)


def _residual_fn(translation, scale, loss, loss_scale):
    def residual(y, args):
        q0, t0, s0, source, target, w = args
        q, t, s = _unpack(y, q0, t0, s0, translation, scale)
        r = _sqrt_weight(w)[:, None] * _closed.residuals(q, t, s, source, target)
        if loss is not None:
            e = jnp.sum(r * r, axis=-1)
            r = r * jnp.sqrt(_robust.ratio(loss, e, loss_scale))[:, None]
        return r.reshape(-1)

    return residual


def _optimistix_solver(solver, rtol, atol):
    if not isinstance(solver, str):
        return solver
    return {
        "levenberg-marquardt": optx.LevenbergMarquardt,
        "gauss-newton": optx.GaussNewton,
        "dogleg": optx.Dogleg,
        "bfgs": optx.BFGS,
    }[solver](rtol=rtol, atol=atol)


def _run_optimistix(residual, y0, args, solver, rtol, atol, max_steps):
    sol = optx.least_squares(residual, _optimistix_solver(solver, rtol, atol), y0, args,
                             max_steps=max_steps, throw=False)
    # return plain arrays: a whole Solution cannot leave vmap (optimistix#63)
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


def _run_jaxopt(residual, y0, args, solver, tol, max_steps):
    import warnings

    with warnings.catch_warnings():  # "JAXopt is no longer maintained" (DeprecationWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        import jaxopt
    if solver == "jaxopt-lbfgs":
        opt = jaxopt.LBFGS(fun=lambda y, *a: 0.5 * jnp.sum(residual(y, a) ** 2), maxiter=max_steps, tol=tol)
    else:
        cls = jaxopt.GaussNewton if solver == "jaxopt-gauss-newton" else jaxopt.LevenbergMarquardt
        opt = cls(residual_fun=lambda y, *a: residual(y, a), maxiter=max_steps, tol=tol)
    with jax.numpy_dtype_promotion("standard"):  # jaxopt itself mixes bool and float arrays
        y, state = opt.run(y0, *args)
    return y, state.error <= tol, state.iter_num


def solve_one(source, target, w, q0, t0, s0, **opts):
    """One problem (no batch axes): returns (q, t, s, converged, steps).

    The chart is re-centred once at the first solution and the solve repeated: the second solve
    starts at (nearly) the optimum, costs a few steps, and removes early stops of some solvers
    (optimistix Dogleg stopped 2e-10 rad short, whatever its tolerances, from a 60° start).
    """
    dtype = source.dtype
    if jax.config.jax_enable_x64 and dtype != jnp.float64:
        # optimistix 0.1.0 builds Levenberg–Marquardt's damping in float64 whenever x64 is on,
        # which breaks its linear solve for float32 data: solve in float64, return float32.
        up = tuple(jnp.asarray(x, jnp.float64) for x in (source, target, w, q0, t0, s0))
        q, t, s, converged, steps = solve_one(*up, **opts)
        return q.astype(dtype), t.astype(dtype), s.astype(dtype), converged, steps
    q, t, s, _, steps1 = _solve_in_chart(source, target, w, q0, t0, s0, **opts)
    q, t, s, converged, steps2 = _solve_in_chart(source, target, w, q, t, s, **opts)
    return q, t, s, converged, steps1 + steps2


def _solve_in_chart(source, target, w, q0, t0, s0, *, translation, scale, loss, loss_scale, solver, rtol, atol,
                    max_steps):
    p = 3 + 3 * translation + scale
    args = jax.lax.stop_gradient((q0, t0, s0)) + (source, target, w)
    residual = _residual_fn(translation, scale, loss, loss_scale)
    y0 = jnp.zeros(p, source.dtype)
    if isinstance(solver, str) and solver.startswith("jaxopt"):
        # jaxopt's stopping measure is a gradient norm, not a step size: 100·atol reaches the
        # same 1e-10 rad as optimistix on the tests' problems without running to max_steps
        y, converged, steps = _run_jaxopt(residual, y0, args, solver, 100 * atol, max_steps)
    else:
        y, converged, steps = _run_optimistix(residual, y0, args, solver, rtol, atol, max_steps)
    # Some solvers (optimistix BFGS) never declare success when started exactly at the optimum
    # (a zero-residual fit): accept first-order optimality at the returned point as well.
    r, vjp = jax.vjp(lambda y: residual(y, args), y)
    gradient = vjp(r)[0]
    stationary = jnp.max(jnp.abs(gradient)) <= atol * jnp.maximum(1.0, jnp.sum(r * r))
    q, t, s = _unpack(y, *args[:3], translation, scale)
    return q, t, s, converged | stationary, steps


def covariance_one(q, t, s, source, target, w, *, translation, scale):
    """`σ² (JᵀJ)⁻¹` in the chart at the solution, σ² = Σ wᵢ‖rᵢ‖² / (3 M_eff − p).

    The inverse is `L⁻ᵀ L⁻¹` from the Cholesky factor `JᵀJ = L Lᵀ`, symmetrised: a Gram matrix,
    so it is symmetric positive semi-definite by construction (`inv` of a nearly singular JᵀJ
    gave negative variances). A JᵀJ that is not positive definite, or no residual degree of
    freedom left (3 M_eff ≤ p), gives NaN: the covariance is undefined there.
    """
    p = 3 + 3 * translation + scale
    residual = _residual_fn(translation, scale, None, 1.0)
    args = (q, t, s, source, target, w)
    y = jnp.zeros(p, source.dtype)
    jac = jax.jacfwd(residual)(y, args)
    r = residual(y, args)
    dof = (3 * jnp.sum(w > 0) - p).astype(r.dtype)
    sigma2 = jnp.where(dof > 0, jnp.sum(r * r) / jnp.maximum(dof, 1.0), jnp.nan)
    low = jnp.linalg.cholesky(jac.T @ jac)  # NaN unless positive definite
    inv_low = jax.scipy.linalg.solve_triangular(low, jnp.eye(p, dtype=low.dtype), lower=True)
    cov = sigma2 * (inv_low.T @ inv_low)
    return 0.5 * (cov + cov.T)
