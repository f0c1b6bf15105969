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
import lineax as lx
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
    starts at (nearly) the optimum and costs a few steps. For the trust-region solvers (optimistix
    Levenberg–Marquardt, Dogleg) that second solve is plain Gauss–Newton (see `_POLISHED`).
    """
    dtype = source.dtype
    if jax.config.jax_enable_x64 and dtype != jnp.float64:
        # optimistix 0.1.0 builds Levenberg–Marquardt's damping in float64 whenever x64 is on,
        # which breaks its linear solve for float32 data: solve in float64, return float32.
        up = tuple(jnp.asarray(x, jnp.float64) for x in (source, target, w, q0, t0, s0))
        q, t, s, converged, steps = solve_one(*up, **opts)
        return q.astype(dtype), t.astype(dtype), s.astype(dtype), converged, steps
    first = _solve_in_chart(source, target, w, q0, t0, s0, **opts)
    if not (isinstance(opts["solver"], str) and opts["solver"] in _POLISHED):
        q, t, s, converged, steps2 = _solve_in_chart(source, target, w, *first[:3], **opts)
        return q, t, s, converged, first[4] + steps2
    polish = optx.GaussNewton(rtol=opts["rtol"], atol=opts["atol"], linear_solver=lx.AutoLinearSolver(well_posed=False))
    second = _solve_in_chart(source, target, w, *first[:3], **dict(opts, solver=polish))
    # Gauss–Newton takes every step, good or bad: keep the polished answer only where it is
    # finite and no worse than the first (to rounding), so that a first solve that stopped far
    # from the optimum (max_steps) is never made worse by an undamped step.
    c1, c2 = (_cost(x[:3], source, target, w, opts) for x in (first, second))
    eps = jnp.finfo(dtype).eps
    take = jnp.isfinite(c2) & (c2 <= c1 * (1 + 64 * eps) + eps)
    q, t, s, converged = (jnp.where(take, b, a) for a, b in zip(first[:4], second[:4]))
    return q, t, s, converged, first[4] + second[4]


def _cost(qts, source, target, w, opts):
    """‖r‖² of the solvers' own residual (robust loss included) at the rotation (q, t, s)."""
    residual = _residual_fn(opts["translation"], opts["scale"], opts["loss"], opts["loss_scale"])
    p = 3 + 3 * opts["translation"] + opts["scale"]
    r = residual(jnp.zeros(p, source.dtype), tuple(qts) + (source, target, w))
    return jnp.sum(r * r)


# The second solve for the trust-region solvers. They accept a step by the decrease of ½‖r‖²
# it achieves; on a noisy problem (‖r‖ ≠ 0) that decrease drowns in the rounding of ½‖r‖² within
# ~sqrt(eps·‖r‖²/λ_min(JᵀJ)) of the optimum, every step is rejected, and the solve stalls there or
# declares success. Measured (tests/test_fit.py, noisy problem, 60° start, float64, under vmap):
# Levenberg–Marquardt stopped 8.5e-10 rad short, its predicted decrease 2.9e-17 against
# eps·½‖r‖² = 2.2e-17, and its re-centred restart ran to max_steps without moving; Dogleg stopped
# 1-2e-10 rad short. Gauss–Newton has no acceptance test: from there it reaches 7e-16 rad in 4
# steps. Its linear solve is rank-revealing (SVD), so degenerate data (JᵀJ singular) stay finite.
_POLISHED = ("levenberg-marquardt", "dogleg")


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
