"""Iterative fits on the rotation manifold, with optimistix (primary) or jaxopt.

Unknowns live in a tangent chart at the starting rotation q̂: `y = [δ (3), t (3)?, log s (1)?]`
with `q = exp(δ/2) q̂ = from_rotvec(δ) q̂`. A raw 4-vector quaternion has a gauge direction
(its norm) that makes Gauss–Newton's normal matrix singular (optimistix hits a NaN linear
solve); the 3-dimensional chart has none. The chart is centred on a constant (stop-gradient)
start, so implicit differentiation of the optimum gives the true derivative of the fit.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import optimistix as optx

from .._algebra import _rotate, multiply
from .._eig import no_negative_curvature, psd_factor_solve, psd_factored_solve, psd_pivots, psd_solve
from .._matrix import to_matrix
from .._rotvec import from_rotvec
from . import _closed, _robust
from ._closed import is_collinear
from ._linear import NormalCholesky

OPTIMISTIX = ("levenberg-marquardt", "gauss-newton", "dogleg", "bfgs")
JAXOPT = ("jaxopt-gauss-newton", "jaxopt-levenberg-marquardt", "jaxopt-lbfgs")
SOLVERS = ("closed",) + OPTIMISTIX + JAXOPT


def check_solver(fn, solver):
    if not (solver in SOLVERS or isinstance(solver, (optx.AbstractLeastSquaresSolver, optx.AbstractMinimiser))):
        raise ValueError(f"jaxquat.fit.{fn}: solver must be one of {SOLVERS} or an optimistix solver, got {solver!r}.")


def _exp_chart(d, q0):
    return multiply(from_rotvec(d), q0)


def _unpack(y, q0, t0, s0, translation, scale, chart=_exp_chart):
    q = chart(y[:3], q0)
    t = t0 + y[3:6] if translation else t0
    s = s0 * jnp.exp(y[-1]) if scale else s0
    return q, t, s


def _sqrt_weight(w):
    """√w with a zero (not infinite) derivative at w = 0: a zero-weight (padding) row must not
    turn the implicit gradient into `0 · ∞ = NaN`."""
    positive = w > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, w, 1.0)), 0.0)


def _residual_fn(translation, scale, loss):
    """The per-point residuals in the exponential chart, `residual(y, (q0, t0, s0, source, target, w[, loss_scale]))`,
    for the solvers (on constants), the stationarity test, the cost and the covariance.

    Every array the residual depends on, `loss_scale` included, travels in `args`, never in the
    closure: a traced `loss_scale` closed over (the default scale is estimated from the data)
    leaked into optimistix's and jaxopt's derivative programs when they were traced ("No constant
    handler for DynamicJaxprTracer"; the derivative is now `newton_polish`'s).
    """
    def residual(y, args):
        q0, t0, s0, source, target, w, *loss_scale = args
        q, t, s = _unpack(y, q0, t0, s0, translation, scale)
        r = _closed.residuals(q, t, s, source, target)
        # squares summing to Σ wᵢ ρ(eᵢ), with eᵢ the unweighted ‖rᵢ‖² (ρ of the weighted square,
        # ρ(wᵢ eᵢ), was a different objective: IRLS and the docs weight the loss, not its argument)
        factor = _sqrt_weight(w)
        if loss is not None:
            factor = factor * jnp.sqrt(_robust.ratio(loss, jnp.sum(r * r, axis=-1), loss_scale[0]))
        return (factor[:, None] * r).reshape(-1)

    return residual


def _optimistix_solver(solver, rtol, atol):
    if not isinstance(solver, str):
        return solver
    if solver == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    cls = {"levenberg-marquardt": optx.LevenbergMarquardt, "gauss-newton": optx.GaussNewton, "dogleg": optx.Dogleg}
    # normal equations on batch-shaped entries instead of lineax's QR (`_linear`)
    return cls[solver](rtol=rtol, atol=atol, linear_solver=NormalCholesky())


def _run_optimistix(residual, y0, args, solver, rtol, atol, max_steps):
    sol = optx.least_squares(residual, _optimistix_solver(solver, rtol, atol), y0, args,
                             max_steps=max_steps, throw=False)
    # return plain arrays: a whole Solution cannot leave vmap (optimistix#63)
    return sol.value, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


def _dense_solve(matvec, b, ridge=0.0, init=None):
    """`(A + ridge I)⁻¹ b` for jaxopt's Levenberg–Marquardt, A = JᵀJ given as `matvec`: A is
    3×3 or 4×4 here, so materialise it and solve by the unrolled Cholesky (`psd_solve`) instead
    of jaxopt's default conjugate gradients, a nested while loop in every step's program."""
    del init
    eye = jnp.eye(b.shape[-1], dtype=b.dtype)
    return psd_solve(jax.vmap(matvec)(eye) + ridge * eye, b)  # A is symmetric: rows = columns


def _run_jaxopt(residual, y0, args, solver, tol, max_steps, xtol):
    import warnings

    with warnings.catch_warnings():  # "JAXopt is no longer maintained" (DeprecationWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        import jaxopt
    # implicit_diff=False: the arguments are constants, the derivative comes from a Newton step at
    # the answer (`_polish`, `newton_polish`), so there is no custom_root wrapper to trace.
    # unroll=False: jaxopt's "auto" unrolls whenever implicit_diff is off, i.e. runs all
    # `max_steps` iterations as a masked scan (jaxopt Gauss–Newton at 10³ × 100 ran 9x slower
    # for its one step; LBFGS ~25 s per call at 10⁴ × 100)
    common = dict(maxiter=max_steps, tol=tol, implicit_diff=False, unroll=False)
    if solver == "jaxopt-lbfgs":
        opt = jaxopt.LBFGS(fun=lambda y, *a: 0.5 * jnp.sum(residual(y, a) ** 2), **common)
    elif solver == "jaxopt-gauss-newton":
        opt = jaxopt.GaussNewton(residual_fun=lambda y, *a: residual(y, a), **common)
    else:
        # Madsen–Nielsen's test also stops on a step below about `xtol ‖y‖`: on the gradient alone,
        # 38 of 10⁴ float64 problems started 0.5 rad off ran all 100 steps, rejecting steps whose
        # gain ½‖r‖² before and after was rounding noise (the gradient stalls at ~1e-10, the
        # accept test's floor √(eps f H)) while damping doubled; the Newton polish then certified
        # the answer, at 8x the batch's time
        opt = jaxopt.LevenbergMarquardt(residual_fun=lambda y, *a: residual(y, a), solver=_dense_solve,
                                        stop_criterion="madsen-nielsen", xtol=xtol, gtol=tol, **common)
    with jax.numpy_dtype_promotion("standard"):  # jaxopt itself mixes bool and float arrays
        y, state = opt.run(y0, *args)
    return y, state.error <= tol, state.iter_num


def solve_one(source, target, w, q0, t0, s0, solved=None, **opts):
    """One problem (no batch axes), robust loss, per-point residuals: returns (q, t, s, converged,
    steps, solved), `solved` the solver's answer before the polish (given: not solved again).

    The chart is re-centred once at the first solution and the solve repeated (a two-trip loop:
    one copy of the solver's program): the second solve starts at (nearly) the optimum, costs a few
    steps, and removes early stops of some solvers (optimistix Dogleg stopped 2e-10 rad short,
    whatever its tolerances, from a 60° start). Values only; the value's last digits, its
    derivative (the implicit one, for every solver) and `converged` come from `newton_polish`.
    """
    dtype = source.dtype
    if jax.config.jax_enable_x64 and dtype != jnp.float64:
        # optimistix 0.1.0 builds Levenberg–Marquardt's damping in float64 whenever x64 is on,
        # which breaks its linear solve for float32 data: solve in float64, return float32.
        up = tuple(jnp.asarray(x, jnp.float64) for x in (source, target, w, q0, t0, s0))
        opts = dict(opts, loss_scale=jnp.asarray(opts["loss_scale"], jnp.float64))  # an array now, not a weak float
        q, t, s, converged, steps, solved = solve_one(*up, solved=solved, **opts)
        return q.astype(dtype), t.astype(dtype), s.astype(dtype), converged, steps, solved
    # in units of the points' spread, so that the solvers' tolerances and the certificate mean the
    # same at every coordinate scale (as the compressed problem's residuals, `_solve_compressed`)
    unit = jax.lax.stop_gradient(_unit_length(source, target, w, opts["translation"]))
    opts = dict(opts, loss_scale=opts["loss_scale"] / unit)
    source, target, t0 = source / unit, target / unit, t0 / unit
    # and weights relative to the largest (a power of two, exact): the objective Σ wᵢ ρᵢ scales with
    # them, its optimum does not, and the tolerances are absolute (Cauchy, float32: weights times
    # 1e20 left every fit unconverged; times 1e-20, fits 8e-4 rad off were converged)
    w = w / _closed.power_of_two(jnp.max(jnp.where(w > 0, w, 0.0), initial=0.0))
    data = (source, target, w, jnp.asarray(opts.pop("loss_scale"), source.dtype))
    fixed = jax.lax.stop_gradient(data)

    def solve(_, carry):  # a loop, not two calls: one copy of the solver's program (~0.2 MB of HLO)
        q, t, s, _, steps = carry
        q, t, s, converged, more = _solve_in_chart(*fixed, q, t, s, **opts)
        return q, t, s, converged, steps + more

    if solved is None:
        first = jax.lax.stop_gradient((q0, t0, s0)) + (jnp.zeros((), bool), jnp.zeros((), jnp.int32))
        solved = jax.lax.fori_loop(0, 2, solve, first)
    q, t, s, converged, steps = solved
    (q, t, s), converged = newton_polish((q, t, s), data, converged, opts["atol"], translation=opts["translation"],
                                         scale=opts["scale"], loss=opts["loss"])
    # a minimiser that ended above its start's cost (beyond rounding) did not find the minimum it started in
    # (Gauss–Newton, which has no line search, ran from 2.5 rad off to translations of ~1e10 in the
    # flat tail of a Cauchy loss, where the Hessian underflows to 0 and passes every local test)
    cost = functools.partial(_cost, source=source, target=target, w=w, loss_scale=data[3], **opts)
    start = cost(q0, t0, s0)  # to rounding: a start at the optimum ends level with it
    converged = converged & (cost(q, t, s) <= start + _cost_rounding(start, w))
    return q, t * unit, s, converged, steps, solved


def _cost_rounding(cost, w):
    """How far two evaluations of the robust cost at equally good answers may differ by rounding:
    √eps of the cost, and at least the cost of residuals of `16 eps` in every point (coordinates
    are ≲ 2 in the units `solve_one` works in, so each residual's components round at a few eps).
    Without the floor, perfect fits (costs of ~1e-14 in float32, all rounding) were unconverged
    wherever the answer's cost rounded above the start's: 2 of 3 Huber Dogleg fits of exact data,
    depending on the compiler's options (a fit and the same fit under `jax.grad` disagreed)."""
    eps = jnp.finfo(cost.dtype).eps
    return jnp.maximum(jnp.sqrt(eps) * jnp.abs(cost), jnp.sum(w) * (16 * eps) ** 2)


def _cost(q, t, s, *, source, target, w, translation, scale, loss, loss_scale, **_):
    """The robust objective ½ Σ ρ at `(q, t, s)` (a constant: for the `converged` flag only)."""
    args = jax.lax.stop_gradient((q, t, s, source, target, w, jnp.asarray(loss_scale, source.dtype)))
    return _objective(_residual_fn(translation, scale, loss), args)(jnp.zeros(3 + 3 * translation + scale,
                                                                               source.dtype))


def _objective(residual, args):
    """`y ↦ ½‖r(y; args)‖²`, the objective every solver minimises (the robust ½ Σ ρ with a loss)."""
    return lambda y: 0.5 * jnp.sum(residual(y, args) ** 2)


def _unit_length(source, target, w, translation):
    """A power of two (an exact rescaling) within 2× of the weighted points' largest coordinate,
    about their weighted centroids for a pose; 1 if there is none (no weight, all points equal).

    The robust fits iterate on per-point residuals in the points' own units, where the solvers'
    absolute tolerances and the stationarity test asked for more digits than exist at coordinates
    of 1e6 and fewer than wanted at 1e-6: on the same problems, scaled, the share reported
    converged went 1.00 -> 0.23 (jaxopt Levenberg–Marquardt, Cauchy loss, float32, 1 -> 1e6) and
    1.00 -> 0.29 (jaxopt Gauss–Newton, 1 -> 1e-6). The largest coordinate, not an RMS: no squares
    to overflow.
    """
    keep = w > 0
    weight = jnp.where(keep, w, 0.0)
    total = jnp.sum(weight)

    def centred(x):
        x = jnp.where(keep[:, None], x, 0.0)
        if translation:
            centre = jnp.sum(weight[:, None] * x, axis=0) / jnp.where(total > 0, total, 1.0)
            x = jnp.where(keep[:, None], x - centre[None, :], 0.0)
        return x

    return _closed.coordinate_unit(centred(source), centred(target), axis=None)


def _run(residual, y0, args, solver, rtol, atol, max_steps):
    if isinstance(solver, str) and solver.startswith("jaxopt"):
        # jaxopt's stopping measure is a gradient norm, not a step size: 100·atol reaches the
        # same 1e-10 rad as optimistix on the tests' problems without running to max_steps
        # (a step test, for Levenberg–Marquardt: √atol, as the optimistix solvers' `_iteration_tol`;
        # the Newton polish squares what is left)
        return _run_jaxopt(residual, y0, args, solver, 100 * atol, max_steps, _iteration_tol(atol))
    return _run_optimistix(residual, y0, args, solver, rtol, atol, max_steps)


def _solve_in_chart(source, target, w, loss_scale, q0, t0, s0, *, translation, scale, loss, solver, rtol, atol,
                    max_steps):
    """One solve in the chart at `(q0, t0, s0)`, on constants (values only): returns (q, t, s, converged, steps)."""
    p = 3 + 3 * translation + scale
    args = (q0, t0, s0, source, target, w, loss_scale)
    residual = _residual_fn(translation, scale, loss)
    # every solver iterates on constants: optimistix's implicit adjoint and jaxopt's `custom_root`
    # (reverse mode only, ~40 s to compile per solver) are never traced; the derivative is the
    # Newton polish's (`newton_polish`)
    y, converged, steps = _run(residual, jnp.zeros(p, source.dtype), args, solver, rtol, atol, max_steps)
    converged = converged | _stationary(residual, y, args, atol)
    return *_unpack(y, q0, t0, s0, translation, scale), converged, steps.astype(jnp.int32)


def newton_polish(centre, data, converged, atol, *, translation, scale, loss):
    """`((q*, t*, s*), converged)` -> the (constant) answer of f = ½ Σ wᵢ ρ(‖rᵢ‖²) polished by one
    Newton step and `_CHORD_STEPS` chord steps in the Gibbs chart at it (`_chart_quat`), and
    whether that answer is certified a minimum. `data = (source, target, w, loss_scale)`, live.

    At a minimum the gradient g(0; data) is 0, so `y = −H⁻¹ g` has the value 0 (a polish: the
    step squares the error the solver's tolerance left) and, by the implicit function theorem,
    the minimiser's first derivative `−H⁻¹ ∂g/∂data`, in plain jnp, forward and reverse. g and H
    are point sums in closed form (`robust_derivatives`), not autodiff of the residuals: H is held
    constant (its derivative multiplies g = 0; differentiating it took the gradient through a
    robust fit's third derivatives), and `jax.hessian` of the residuals made the polish most of
    the fit's program (0.72 -> 1.08 MB of HLO). The chord steps (`−H⁻¹ g'` with the same H, g' the
    gradient in the chart at the point reached, values only) finish what one Newton step leaves on
    a flat objective, where f is far from quadratic; they end where g' = 0, the same optimum. Each
    step moves the value only if it is ≤ √atol with H positive definite (`_derivative_step`):
    away from the optimum a Newton step may go anywhere.

    Certified as the least-squares fits are: H positive definite and the last step ≤ atol (on a
    flat objective, Cauchy, every residual in the tail, float32, the solvers' own tests had passed
    answers up to 3.7e-3 rad from the minimum; now ≤ 1.3e-6 rad for every solver). Where H is
    singular (degenerate data) the solver's own test stands, provided H has no negative
    curvature: first-order tests alone passed answers that ran away to the flat tail of a robust
    loss (from 2.5 rad starts, Gauss–Newton stopped with the translation at ~1e10, the gradient
    there ~1/‖t‖, the curvature negative, and reported 53 of 200 float32 problems converged).
    """
    options = dict(translation=translation, scale=scale, loss=loss)
    centre, fixed = jax.lax.stop_gradient((centre, data))
    g, h = robust_derivatives(centre, data, **options)
    solve, definite, curved_up = _hessian_solver(jax.lax.stop_gradient(h))
    y = _derivative_step(-solve(g), definite, _iteration_tol(atol))

    def chord(_, carry):  # a loop, not unrolled: one copy of the gradient's program
        moved, _ = carry
        at = _unpack(jax.lax.stop_gradient(y) + moved, *centre, translation, scale, _chart_quat)
        step = -solve(robust_derivatives(at, fixed, hessian=False, **options))
        size = jnp.max(jnp.abs(step))
        return moved + jnp.where(definite & (size <= _iteration_tol(atol)), step, 0.0), size

    moved, size = jax.lax.fori_loop(0, _CHORD_STEPS + 1, chord, (jnp.zeros_like(y), jnp.zeros((), y.dtype)))
    # the last step measured is the certificate; the value keeps the derivative of the Newton step
    y = y + jax.lax.stop_gradient(moved)
    return _unpack(y, *centre, translation, scale, _chart_quat), jnp.where(definite, size <= atol,
                                                                           converged & curved_up)


def robust_derivatives(centre, data, *, translation, scale, loss, hessian=True):
    """Gradient g (and Hessian H) of f = ½ Σ wᵢ ρ(eᵢ), eᵢ = ‖rᵢ‖², rᵢ = s R aᵢ + t − bᵢ, at y = 0
    in the chart at `centre = (q̂, t̂, ŝ)`: q = normalize([1, δ/2]) ⊗ q̂, t = t̂ + τ, s = ŝ e^σ,
    y = [δ, τ?, σ?]. `data = (source a, target b, w, loss_scale c)`.

    With pᵢ = ŝ R̂ aᵢ the residual's Jacobian is Jᵢ = [−[pᵢ]×, I, pᵢ], and R(δ) p = p + δ × p +
    ½ δ × (δ × p) + O(δ³) (the same to second order as the exponential chart), so

        uᵢ = Jᵢᵀ rᵢ = [pᵢ × rᵢ, rᵢ, pᵢ · rᵢ],   g = Σ wᵢ ρ'ᵢ uᵢ,
        H = Σ wᵢ (2 ρ''ᵢ uᵢ uᵢᵀ + ρ'ᵢ (Jᵢᵀ Jᵢ + Σₖ rᵢₖ ∇² rᵢₖ)),

    whose second part has the blocks δδ: (‖p‖² − p·r) I − p pᵀ + ½ (r pᵀ + p rᵀ); δτ: [p]×;
    δσ: p × r; ττ: I; τσ: p; σσ: ‖p‖² + p·r. Sums over points of products, each one fused
    reduction: equal to `jax.hessian` of the residuals to rounding (tests), at a fraction of its
    program.
    """
    q, t, s = centre
    source, target, w, c = data
    p = s * _rotate(q, source)
    r = p + t[None, :] - target
    e = jnp.sum(r * r, axis=-1)
    d1 = w * _robust.weight(loss, e, c)
    pr = jnp.sum(p * r, axis=-1, keepdims=True)
    u = jnp.concatenate([jnp.cross(p, r)] + [r] * translation + [pr] * scale, axis=-1)
    g = jnp.sum(d1[:, None] * u, axis=0)
    if not hessian:
        return g
    total = lambda x: jnp.sum(d1.reshape(d1.shape + (1,) * (x.ndim - 1)) * x, axis=0)  # noqa: E731
    pp = jnp.sum(p * p, axis=-1, keepdims=True)
    rp = total(r[:, :, None] * p[:, None, :])
    eye = jnp.eye(3, dtype=p.dtype)
    blocks = [[total(pp - pr)[0] * eye - total(p[:, :, None] * p[:, None, :]) + 0.5 * (rp + rp.T)]]
    if translation:
        sp = total(p)
        blocks[0].append(_skew(sp))
        blocks.append([_skew(sp).T, jnp.sum(d1) * eye])
    if scale:
        column = [total(jnp.cross(p, r))] + [total(p)] * translation
        for row, x in zip(blocks, column):
            row.append(x[:, None])
        blocks.append([x[None, :] for x in column] + [total(pp + pr)[None, :]])
    d2 = w * _robust.curvature(loss, e, c)
    h = jnp.block(blocks) + 2.0 * jnp.sum((d2[:, None] * u)[:, :, None] * u[:, None, :], axis=0)
    return g, h


def _skew(v):
    """[v]×, the matrix of `x ↦ v × x`."""
    zero = jnp.zeros_like(v[0])
    return jnp.stack([jnp.stack([zero, -v[2], v[1]]), jnp.stack([v[2], zero, -v[0]]),
                      jnp.stack([-v[1], v[0], zero])])


_CHORD_STEPS = 3  # float32, flat objective: the converged stayed ≤ 7e-6, ≤ 2e-6, ≤ 5e-7 rad off for 0, 1, 3


def gauss_newton_polish(residual, y, args, converged, atol, steps=6):
    """`(y*, converged)` -> `(y, certified, definite)`: y* after `steps` Gauss–Newton steps on the
    constant residuals `r(y; args)`, values only; whether it is certified: where JᵀJ is positive
    definite, the last step is ≤ atol, or ≤ √atol where the solver converged too (elsewhere the
    solver's flag stands); and whether JᵀJ at the last step is positive definite (the data, with
    any regulariser, determine every unknown). Each step moves only if it is ≤ √atol.

    For `fit.trajectory`, whose exact Hessian runs through `interpolate` twice: with it
    (`newton_polish`), one fit compiled 3x the program (6 s -> 16-20 s). The Gauss–Newton
    matrix needs one forward-mode Jacobian, the program the solver already runs; its step
    vanishes where the gradient does, so it polishes and certifies the same optimum (a saddle
    is not told apart: `fit.trajectory` tests the curvature apart, `_no_negative_curvature`).
    It converges linearly where residuals are large (robust fits with outliers: ~0.15 per step,
    so the last step of a converged solve can sit just above atol, hence √atol there).
    Derivatives stay the solver's.
    """
    y, args = jax.lax.stop_gradient((y, args))

    def polish(_, carry):  # one copy of the Jacobian's program: the certificate rides in the loop
        y, _, _ = carry
        jac = jax.jacfwd(residual)(y, args)
        solve, definite, _ = _hessian_solver(jac.T @ jac)
        step = -solve(jac.T @ residual(y, args))
        size = jnp.max(jnp.abs(step))
        near = size <= _iteration_tol(atol)
        return y + jnp.where(definite & near, step, 0.0), definite, (size <= atol) | (converged & near)

    y, definite, certified = jax.lax.fori_loop(0, steps, polish, (y, jnp.zeros((), bool), jnp.zeros((), bool)))
    return y, jnp.where(definite, certified, converged), definite


def _hessian_solver(h):
    """`(g ↦ H⁻¹ g, H positive definite, H has no negative curvature)` for a constant symmetric H.

    The fits' 3-7 unknowns: unrolled semi-definite Cholesky (`psd_solve`; no LAPACK call, so it
    partitions along a sharded batch). A trajectory's 3K: an eigendecomposition, the inverse on
    the eigenvalues above rounding (`p eps max |λ|`), and the same `p √eps max |λ|` margin for
    negative curvature as `no_negative_curvature`.
    """
    p = h.shape[-1]
    if p <= 8:  # factored once: every solve and the definiteness test share it
        factor = psd_pivots(h)
        return functools.partial(psd_factored_solve, factor), jnp.all(jnp.stack(factor[1])), no_negative_curvature(h)
    values, vectors = jnp.linalg.eigh(h)
    big = jnp.max(jnp.abs(values))
    kept = values > p * jnp.finfo(h.dtype).eps * big
    inverse = jnp.where(kept, 1.0 / jnp.where(kept, values, 1.0), 0.0)
    return ((lambda g: vectors @ (inverse * (vectors.T @ g))), jnp.all(kept),
            values[0] >= -p * jnp.sqrt(jnp.finfo(h.dtype).eps) * big)


def _derivative_step(step, definite, tol, converged=False):
    """`step` where it may move the answer (the solver converged, or the step is ≤ tol with H
    definite: away from the optimum a Newton step may go anywhere); elsewhere a step whose value is
    0 and whose derivative is the step's (the implicit derivative, correct at the optimum only)."""
    near = definite & (jnp.max(jnp.abs(jax.lax.stop_gradient(step))) <= tol)
    return jnp.where(converged | near, step, step - jax.lax.stop_gradient(step))


def _stationary(residual, y, args, atol):
    """First-order optimality at `y`: some solvers (optimistix BFGS) never declare success when
    started exactly at the optimum (a zero-residual fit)."""
    r, vjp = jax.vjp(lambda y: residual(y, args), y)
    gradient = vjp(r)[0]
    return jnp.max(jnp.abs(gradient)) <= atol * jnp.maximum(1.0, jnp.sum(r * r))


# Least squares without a robust loss: the compressed problem.
#
# With the points centred on their weighted centroids (a pose; about the origin for a rotation),
# Σ wᵢ ‖s R aᵢ + t' − bᵢ‖² = Σ wᵢ ‖s R aᵢ − bᵢ‖² + Σwᵢ ‖t'‖², t' = t + sR ā − b̄ (the cross
# term vanishes because Σ wᵢ aᵢ = Σ wᵢ bᵢ = 0): t' = 0 at the optimum for every (R, s), so the
# translation t = b̄ − sR ā is exact, not an unknown. The rest, s² tr Caa − 2s tr(R Cab) + tr Cbb
# with Caa = Σ wᵢ aᵢ aᵢᵀ and Cab = Σ wᵢ aᵢ bᵢᵀ, equals ‖s R L − Xᵀ‖²_F + const for any L, X with
# L Lᵀ = Caa and L X = Cab (a semi-definite Cholesky factor and a triangular solve: the leading
# columns of the joint scatter's factor; the constant is tr of its Schur complement). So the
# solver iterates on the 9 residuals vec(s R L − Xᵀ) in (δ, log s): the same minimiser and the
# same JᵀJ as the M per-point residuals, at O(1) cost per step after one O(M) pass over the points.
#
# The chart is q = normalize([1, δ/2]) ⊗ q̂ (Gibbs/Rodrigues): it agrees with exp(δ/2) ⊗ q̂ to
# second order at δ = 0 (so the Newton step below is the same in either) and its rotation
# matrix is a rational function of δ, with no branches: a far smaller program to compile and
# differentiate than `from_rotvec`.


def _chart_quat(d, q0):
    u = jnp.concatenate([jnp.ones_like(d[..., :1]), 0.5 * d], axis=-1)
    return multiply(u / jnp.sqrt(jnp.sum(u * u, axis=-1, keepdims=True)), q0)


def _chart_rotate(d, x):
    """R(δ) x for the columns of `x` (3, k): R = ((1 − n/4) I + ½ δδᵀ + [δ]×) / (1 + n/4), n = ‖δ‖²."""
    n = jnp.sum(d * d)
    dx = jnp.sum(d[:, None] * x, axis=0)
    cross = jnp.stack([d[1] * x[2] - d[2] * x[1], d[2] * x[0] - d[0] * x[2], d[0] * x[1] - d[1] * x[0]])
    return ((1.0 - 0.25 * n) * x + 0.5 * d[:, None] * dx[None, :] + cross) / (1.0 + 0.25 * n)


def _compressed_residual(scale):
    def residual(y, args):
        skip, s0, pa, xt = args  # pa = R(q̂) L
        s = s0 * jnp.exp(y[3]) if scale else s0
        r = (s * _chart_rotate(y[:3], pa) - xt).reshape(-1)
        return jnp.where(skip, jnp.concatenate([y, jnp.zeros(r.shape[0] - y.shape[0], y.dtype)]), r)

    return residual


def _derivatives(q, s, m, scale):
    """Gradient g and Hessian H of f = ½ Σ wᵢ ‖s R aᵢ − bᵢ‖² in the chart at (q, s), and tr(R Cab).

    f = ½ (s² tr Caa − 2s tr(R Cab)) + const, linear in the moments. With K = R Cab, τ = tr K,
    v = (K₁₂ − K₂₁, K₂₀ − K₀₂, K₀₁ − K₁₀) and tr(R(δ) K) = τ + v·δ + ½ δᵀ(sym K − τI)δ + O(δ³):

        g = [−s v, s² tr Caa − s τ],   H = [[s (τI − sym K), −s v], [−s vᵀ, 2 s² tr Caa − s τ]]

    (the last row and column with `scale` only).
    """
    k = to_matrix(q) @ m.cab
    tau = jnp.trace(k)
    v = jnp.stack([k[1, 2] - k[2, 1], k[2, 0] - k[0, 2], k[0, 1] - k[1, 0]])
    h = s * (tau * jnp.eye(3, dtype=k.dtype) - 0.5 * (k + k.T))
    g = -s * v
    if scale:
        a = jnp.trace(m.caa)
        h = jnp.block([[h, g[:, None]], [g[None, :], (2.0 * s * s * a - s * tau)[None, None]]])
        g = jnp.concatenate([g, (s * s * a - s * tau)[None]])
    return g, h, tau


def _newton(q, s, m, scale, collinear=False):
    """The Newton step `−H⁻¹g` on f (`_derivatives`) at `(q, s)`, whether it certifies a minimum's curvature, and H.

    `definite`: H is positive definite. For `collinear` data (`_closed.is_collinear`) rotating
    about the line of the centred source points leaves f unchanged, so H is singular at every
    answer and the step along that direction is rounding divided by rounding (random: perfect fits
    of collinear points were reported unconverged at some coordinate scales and not at others).
    There the direction is projected out of g and H (`_without_line`), and `definite` means no
    negative curvature and a scale that has not underflowed to 0 (where f is flat in every
    direction: a collapsed fit, not a minimum).
    """
    g, h, _ = _derivatives(q, s, m, scale)
    line_h, line_g = _without_line(q, m, h, g, scale)
    h, g = jnp.where(collinear, line_h, h), jnp.where(collinear, line_g, g)
    factor = psd_pivots(h)  # one factorisation for the test and the step
    definite = jnp.where(collinear, no_negative_curvature(h) & (s > 0), jnp.all(jnp.stack(factor[1])))
    return -psd_factored_solve(factor, g), definite, h


def _without_line(q, m, h, g, scale):
    """`(H, g)` with the line's direction `n = R(q) d` projected out, and `tr(H) n nᵀ` added to H.

    In the chart (left perturbations) rotating about the target-side line `R d` moves no point;
    `d` is the source scatter's largest column, normalised (0 when all points coincide, where H
    and g are 0 anyway). A constant to autodiff: at the optimum g is 0, so the polish's implicit
    derivative `−H⁻¹ dg` is the projected one (zero along the line, as for any singular H).
    """
    column = m.caa[:, jnp.argmax(jnp.diagonal(m.caa))]
    length = jnp.sqrt(jnp.sum(column * column))
    n = jax.lax.stop_gradient(_rotate(q, column / jnp.where(length > 0, length, 1.0)))
    if scale:
        n = jnp.concatenate([n, jnp.zeros_like(n[:1])])
    # (I − n nᵀ) H (I − n nᵀ) without matrix products (batched 4×4 dots ran as calls of their own)
    hn = jnp.sum(h * n[None, :], axis=-1)
    nhn = jnp.sum(hn * n)
    nn = n[:, None] * n[None, :]
    h = h - hn[:, None] * n[None, :] - n[:, None] * hn[None, :] + (nhn + jax.lax.stop_gradient(jnp.trace(h))) * nn
    return h, g - jnp.sum(g * n) * n


def _stationary_at(q, s, m, scale, atol, collinear=False):
    """Whether `(q, s)` is a minimum up to the tolerance: the Newton step on the exact objective
    has max-norm ≤ atol — the solvers' own step test `|Δy| ≤ atol` at the chart's centre — and H
    is positive definite (not a saddle or a maximum).

    Scale-free, unlike a test on the gradient (which grows with the number and spread of the
    points: at the closed form in float32 the gradient was 3–30× atol from rounding alone, so
    the solvers ran 2 steps, where the Newton step was 1e-7 rad). Some solvers (optimistix BFGS)
    never declare success when started exactly at the optimum.
    """
    step, definite, _ = _newton(q, s, m, scale, collinear)
    return definite & (jnp.max(jnp.abs(step)) <= atol)


def _polish(q, s, m, scale, converged, tol, collinear=False):
    """One Newton step on f at the solver's (constant) answer.

    At the optimum y* the gradient g(y*; G) is 0, so `y = y* − H⁻¹ g(y*; G)` has the value y*
    (up to a polish: the solvers stop at `_iteration_tol`) and, by the implicit function
    theorem, the derivative of the minimiser: dy = −H⁻¹ ∂g/∂G dG. Plain `jnp`, so forward and
    reverse mode work and the solver's loop is never differentiated. Degenerate data (H
    singular) get a zero step along the null directions (`psd_solve`). The value moves only
    where the solver converged or the step is ≤ tol with H definite (away from the optimum a
    Newton step may go anywhere); the derivative is there either way (correct at the optimum
    only, like any implicit derivative).
    """
    step, definite, _ = _newton(q, s, m, scale, collinear)
    step = _derivative_step(step, definite, tol, converged)
    return _chart_quat(step[:3], q), s * jnp.exp(step[3]) if scale else s


def _iteration_tol(tol):
    """The optimistix solvers' own tolerance on the compressed problem, √tol (1.3e-6 rad by
    default in float64, 2.5e-3 in float32): the Newton polish then squares the remaining error.

    Trust-region and line-search solvers accept a step by comparing ½‖r‖² before and after it,
    which resolves steps down to about √(eps f / H) only (3e-11 rad in float64 on 10⁴ × 100
    noisy problems); below that the comparison is rounding noise, and a solver stops only after
    an accepted step below its tolerance. At the default eps^(3/4) (1.8e-12 rad) Levenberg–
    Marquardt and Dogleg reached the optimum in ~5 steps from a 0.5 rad start and then rejected
    noise-level steps for up to 45 more (52 steps on some of 10⁴ problems, 109 for Dogleg in
    float32; Gauss–Newton, which accepts every step, took 8): the tolerance must lie well above
    that floor, more than one step's contraction (~10³ for Levenberg–Marquardt near the optimum).
    """
    return tol ** 0.5 if tol < 1 else tol


def solve_compressed(m, q0, s0, degenerate, *, scale, solver, rtol, atol, max_steps, solved=None):
    """One problem from its moments `m` (no batch axes): returns (q, s, converged, steps, solved),
    `solved` the solver's answer before the polish (given: not solved again).

    One solve from `q0` (the closed form, the optimum, or the user's `init`) at the iteration
    tolerance `_iteration_tol`, then the Newton polish (`_polish`). `converged`: the polished
    answer is stationary to `atol` (`_stationary_at`; for collinear data, along the directions the
    data determine: `_newton`); for other `degenerate` data (the closed form's flag: H is singular
    at every answer), the solver met its test where H has no negative curvature.
    """
    # in the data's precision: points collinear to float32 rounding are not collinear in float64
    collinear = degenerate & is_collinear(m.caa)
    dtype = q0.dtype
    if jax.config.jax_enable_x64 and dtype != jnp.float64:
        # optimistix 0.1.0 builds Levenberg–Marquardt's damping in float64 whenever x64 is on,
        # which breaks its linear solve for float32 data: solve in float64, return float32.
        up = lambda x: None if x is None else jnp.asarray(x, jnp.float64)  # noqa: E731
        q, s, converged, steps, solved = _solve_compressed(
            jax.tree.map(up, m), up(q0), up(s0), degenerate, collinear, scale=scale, solver=solver, rtol=rtol,
            atol=atol, max_steps=max_steps, solved=solved)
        return q.astype(dtype), s.astype(dtype), converged, steps, solved
    return _solve_compressed(m, q0, s0, degenerate, collinear, scale=scale, solver=solver, rtol=rtol, atol=atol,
                             max_steps=max_steps, solved=solved)


def _solve_compressed(m, q0, s0, degenerate, collinear, *, scale, solver, rtol, atol, max_steps, solved=None):
    fixed = jax.lax.stop_gradient(m)
    if solved is None:
        solved = _search_compressed(fixed, q0, s0, collinear, scale=scale, solver=solver, rtol=rtol, atol=atol,
                                    max_steps=max_steps)
    q, s, ok, steps = solved
    q, s = _polish(q, s, m, scale, ok, _iteration_tol(atol), collinear)
    # the answer is certified where it is stationary to atol (collinear data: along the directions
    # the data determine, `_newton`). The other degenerate data (a repeated top eigenvalue of Horn's
    # matrix: optima along directions not known here) fall back on the solver's own test where H has
    # no negative curvature. That fallback once took every H that was not positive definite: started
    # 3.1 rad off, optimistix BFGS and jaxopt L-BFGS met their own tests 1.6-2.8 rad from the
    # optimum, where H had an eigenvalue of -0.2 to -4 times its largest (9 and 145 of 4000 float32
    # problems reported converged), and scale fits collapsed to s = 0, where H = 0 (780 of 3000
    # float64 problems); collinear data took it too, reporting fits whose scale had underflowed to 0
    # and fits 0.6 % above the optimal cost as converged (264 of 2000 float32 Gauss-Newton scale
    # fits from 2 rad)
    point = jax.lax.stop_gradient((q, s))
    step, definite, h = _newton(*point, fixed, scale, collinear)
    fallback = ok & degenerate & ~collinear & ~definite & no_negative_curvature(h) & (point[1] > 0)
    converged = (definite & (jnp.max(jnp.abs(step)) <= atol)) | fallback
    return q, s, converged, steps, solved


def _search_compressed(m, q0, s0, collinear, *, scale, solver, rtol, atol, max_steps):
    """The solver's run on the compressed problem from `(q0, s0)`, on constants: `(q, s, ok, steps)`."""
    dtype = q0.dtype
    low, x = psd_factor_solve(m.caa, m.cab)  # constants to the solver; see _polish
    q, s = jax.lax.stop_gradient((q0, s0))
    # a start that is already stationary gets the trivial problem r = y (solved at once)
    skip = _stationary_at(q, s, m, scale, atol, collinear)
    # residuals in units of the points' spread √(s² tr Caa): the Jacobian is O(1), so the
    # solvers' test on the change of the residuals `|Δr| ≤ atol + rtol |r|` means what their
    # test on the step means, at any coordinate scale. In the points' units (|J| ≈ 10 at
    # M = 100) it asked for 10× smaller steps and Levenberg–Marquardt still took up to 29 steps
    # (see `_iteration_tol`); scaled, 8 on every problem, Dogleg and Gauss–Newton 5, BFGS ≤ 10.
    spread = s * jnp.sqrt(jnp.trace(m.caa))
    unit = 1.0 / jnp.where(spread > 0, spread, 1.0)
    args = (skip, s, unit * (to_matrix(q) @ low), unit * x.T)
    tols = (rtol, atol) if isinstance(solver, str) and solver.startswith("jaxopt") else (  # a gradient test
        _iteration_tol(rtol), _iteration_tol(atol))
    y, ok, steps = _run(_compressed_residual(scale), jnp.zeros(3 + scale, dtype), args, solver, *tols, max_steps)
    return _chart_quat(y[:3], q), s * jnp.exp(y[3]) if scale else s, ok, steps


def covariance_one(q, t, s, source, target, w, *, translation, scale):
    """`σ² (JᵀJ)⁻¹` in the chart at the solution, σ² = Σ wᵢ‖rᵢ‖² / (3 M_eff − p).

    The inverse is `L⁻ᵀ L⁻¹` from the Cholesky factor `JᵀJ = L Lᵀ`, symmetrised: a Gram matrix,
    so it is symmetric positive semi-definite by construction (`inv` of a nearly singular JᵀJ
    gave negative variances). A JᵀJ that is not positive definite, or no residual degree of
    freedom left (3 M_eff ≤ p), gives NaN: the covariance is undefined there.
    """
    p = 3 + 3 * translation + scale
    residual = _residual_fn(translation, scale, None)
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
