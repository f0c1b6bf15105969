"""`jaxquat.fit.rotation` and `jaxquat.fit.pose`."""

from __future__ import annotations

import numbers

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P
from jaxtyping import ArrayLike

from .._checks import check_nonnegative, check_positive
from .._compile import evaluated_context, runs_at_top_level
from .._safe import relative_weights
from .._shapes import as_arrays, as_floats, batch_shape, check_last
from .._sharding import batch_parallel, explicit_mesh_in_context, explicit_spec
from . import _closed, _iterative, _robust
from ._compile import fit_jit
from ._result import FitResult


def _inputs(fn, source, target, weights):
    if weights is None:
        source, target = as_floats(source, target)
        # `*_like` constructors inherit the batch sharding of the inputs (see README, "Sharding").
        weights = jnp.ones_like(source[..., 0]) if source.ndim else source
    source, target, weights = as_floats(source, target, weights)
    check_last(fn, "source", source, 3)
    check_last(fn, "target", target, 3)
    if source.ndim < 2:
        raise ValueError(f"jaxquat.{fn}: `source` must have shape (..., M, 3), got shape {tuple(source.shape)}.")
    shape = batch_shape(fn, source=source.shape[:-1], target=target.shape[:-1], weights=weights.shape)
    b = lambda x, tail: jnp.broadcast_to(x, shape + tail)  # noqa: E731
    return b(source, (3,)), b(target, (3,)), b(weights, ())


def _drop_padding(source, target, w):
    """Zero-weight rows are padding: replaced by zeros, so that neither `0 · NaN` nor `0 · ∞`
    (a finite 1e30 squared in float32) enters a sum, and given no derivative at all.

    The fit is then exactly the one with those rows dropped, in value and in derivative (the
    derivative with respect to a zero weight is 0, as for a dropped row). A problem with no
    points (M = 0) gets one zero-weight row: the solvers need a non-empty residual, and the fit
    is `degenerate`.
    """
    if source.shape[-2] == 0:
        pad = lambda x: jnp.zeros(x.shape[:-2] + (1,) + x.shape[-1:], x.dtype)  # noqa: E731
        return pad(source), pad(target), jnp.zeros(w.shape[:-1] + (1,), w.dtype)
    drop = w == 0
    clean = lambda x: jnp.where(drop[..., None], 0.0, x)  # noqa: E731
    return clean(source), clean(target), jnp.where(drop, 0.0, w)


def _moderate_weights(w):
    """Each problem's weights relative to their largest (`_safe.relative_weights`: a power of two,
    exact) where that lies outside `2^±(maxexp/2)` (1.8e19 in float32): the fit, its rms and
    covariance do not change, and no sum of weights overflows (float32 weights of 3e38 gave NaN
    fits where the answer is well defined) or flushes to zero. Moderate weights are left as
    given, so the solvers see the same numbers as before (rescaling them all flipped a
    rounding-sensitive jaxopt L-BFGS far start in the tests)."""
    heaviest = jnp.max(jnp.where(w > 0, w, 0.0), axis=-1, initial=0.0)
    bound = 2.0 ** (jnp.finfo(w.dtype).maxexp // 2)
    extreme = (heaviest > bound) | ((heaviest > 0) & (heaviest < 1 / bound))
    return jnp.where(extreme[..., None], relative_weights(w), w)


def _start(fn, init, batch, dtype):
    """`init` checked against the batch shape, normalised (a non-unit start is a rotation too)."""
    (init,) = as_floats(init)
    check_last(fn, "init", init, 4)
    if batch_shape(fn, source=batch, init=init.shape[:-1]) != tuple(batch):
        raise ValueError(f"jaxquat.{fn}: `init` must have shape (4,) or a batch shape that broadcasts to the "
                         f"problems' {tuple(batch)}, got shape {tuple(init.shape)}.")
    init = jnp.broadcast_to(init.astype(dtype), tuple(batch) + (4,))
    return init / jnp.sqrt(jnp.sum(init * init, axis=-1, keepdims=True))


def _loss_scale(fn, loss_scale, batch, dtype):
    """`loss_scale`, a scalar or one per problem (its shape broadcasts to the batch shape)."""
    loss_scale = jnp.asarray(loss_scale, dtype)
    if batch_shape(fn, source=batch, loss_scale=loss_scale.shape) != tuple(batch):
        raise ValueError(f"jaxquat.{fn}: `loss_scale` must be a scalar or have a shape that broadcasts to the "
                         f"problems' {tuple(batch)}, got shape {tuple(loss_scale.shape)}.")
    return loss_scale


def _upcast(dtype):
    """float16/bfloat16 fits compute in float32 (their eps makes every tolerance and degeneracy
    test meaningless, and coordinates of a few hundred overflow their squares)."""
    return jnp.float32 if jnp.finfo(dtype).bits < 32 else dtype


def _default_tol(dtype):
    return float(jnp.finfo(dtype).eps) ** 0.75  # 1.8e-12 in float64, 6.4e-6 in float32


def _batched(fn, spec_of, *args):
    """vmap a single-problem function over the flattened batch of `spec_of` (under Auto axes, if sharded)."""
    batch = spec_of.shape[:-2]

    def local(*args):
        lead = jax.tree.leaves(args)[0].shape[:len(batch)]
        flat = lambda x: x.reshape((-1,) + x.shape[len(lead):])  # noqa: E731
        out = jax.vmap(fn)(*jax.tree.map(flat, args))
        return jax.tree.map(lambda x: x.reshape(lead + x.shape[1:]), out)

    if explicit_mesh_in_context():  # optimistix/lineax do not trace under Explicit axes
        local = batch_parallel(local, out_spec=P(*(explicit_spec(spec_of, len(batch)) or ())))
    return local(*args)


def _iterate(source, target, w, q, t, s, loss_scale, solved, opts):
    """Robust losses: vmap the per-point single-problem solver over the flattened batch."""
    one = lambda *a: _iterative.solve_one(*a[:-2], loss_scale=a[-2], solved=a[-1], **opts)  # noqa: E731
    return _batched(one, source, source, target, w, q, t, s, loss_scale, solved)


def _fit(fn, source, target, weights, *, translation, scale, solver, loss, loss_scale, irls_steps, init,
         max_steps, rtol, atol, covariance, residuals, throw, found=None):
    """The fit, and what its solvers found (`_solve`): `(FitResult, found)`."""
    _iterative.check_solver(fn, solver)
    _robust.check_loss(fn, loss)
    source, target, w = _inputs(f"fit.{fn}", source, target, weights)
    dtype = source.dtype
    work = _upcast(dtype)
    raw = (source, target)
    source, target, w = (x.astype(work) for x in _drop_padding(source, target, w))
    if weights is not None:
        w = _moderate_weights(w)
    if init is not None:
        init = _start(f"fit.{fn}", init, source.shape[:-2], work)
    loss_scale = _loss_scale(f"fit.{fn}", loss_scale, source.shape[:-2], work)
    result = _solve(source, target, w, translation=translation, scale=scale, solver=solver, loss=loss,
                    loss_scale=loss_scale, irls_steps=irls_steps, init=init, max_steps=max_steps,
                    rtol=rtol, atol=atol, covariance=covariance, weighted=weights is not None, found=found)
    result, found = result[:-1], result[-1]
    if residuals:  # from the inputs as given: a NaN-padded row shows NaN here, never a made-up value
        q, t, s = (x.astype(dtype) for x in result[:3])
        result = result + (_closed.residuals(q, t, s, *raw),)
    names = ("quaternion", "translation", "scale", "rms", "converged", "degenerate", "steps", "covariance",
             "residuals")
    out = dict(zip(names, result))
    for k in ("quaternion", "translation", "scale", "rms", "covariance"):
        if out.get(k) is not None:
            out[k] = out[k].astype(dtype)
    result = FitResult(**out)
    if throw:
        result = eqx.error_if(result, ~result.converged | result.degenerate,
                              f"jaxquat.fit.{fn}: the fit did not converge or the data are degenerate "
                              "(pass throw=False and read result.converged / result.degenerate per problem).")
    return result, found


def _solve(source, target, w, *, translation, scale, solver, loss, loss_scale, irls_steps, init, max_steps,
           rtol, atol, covariance, weighted=True, found=None):
    """The fit on clean inputs in the working dtype: (q, t, s, rms, converged, degenerate, steps, cov, found).

    `found`: what the closed form and the iterative solver found, `{"start", "solved"}`
    (constants to the fit: an iterative fit's derivative is the polish's), returned, and when
    given used instead of solving again: the derivative program at a known answer
    (`_fit_iterative`).
    """
    dtype = source.dtype
    rtol = _default_tol(dtype) if rtol is None else rtol
    atol = _default_tol(dtype) if atol is None else atol
    iterative = solver != "closed"
    # Every solver runs on the points times 1/unit (a power of two near their largest coordinate:
    # exact), so that no second moment or squared residual overflows or flushes to zero; t, rms
    # and the covariance are scaled back. Least squares: the unit comes out of the moments' pass.
    if loss is None:
        m = _closed.moments(source, target, w, translation=translation, weighted=weighted)
        unit = m.unit
        start = _closed.solve_moments(m, translation=translation, scale=scale) if found is None else found["start"]
        q, t, s, degenerate = start
        steps = jnp.zeros_like(q[..., 0], jnp.int32)
    else:
        unit = _closed.coordinate_unit(source, target)
    inv = 1 / unit
    scaled = lambda x: x * inv[..., None, None]  # noqa: E731
    if loss is not None:
        start = found["start"] if found is not None else _closed.irls(
            scaled(source), scaled(target), w, translation=translation, scale=scale, loss=loss,
            loss_scale=loss_scale * inv, rounds=irls_steps)
        q, t, s, degenerate = start
        t = t * unit[..., None]
        steps = jnp.full_like(q[..., 0], irls_steps, jnp.int32)
    converged = jnp.ones_like(q[..., 0], bool)
    poisoned = jnp.zeros(q.shape[:-1], bool)
    if init is not None:
        # The closed form is NaN exactly where a weighted point, target or weight is NaN (padding
        # with zero weight is masked). From a finite `init` the iterations stopped at once and
        # returned `init`: a finite wrong rotation (with rms NaN). The closed form's verdict holds.
        poisoned = ~jnp.all(jnp.isfinite(q), axis=-1)
        q = init
    solved = None if found is None else found["solved"]
    if iterative and loss is None:  # least squares: the compressed problem, from the moments
        one = lambda m, q, s, d, solved: _iterative.solve_compressed(  # noqa: E731
            m, q, s, d, scale=scale, solver=solver, rtol=rtol, atol=atol, max_steps=max_steps, solved=solved)
        q, s, converged, steps, solved = _batched(one, source, m, q, s, degenerate, solved)
        q = jnp.where(q[..., :1] < 0, -q, q)
        t = _closed.translation_of(q, s, m) if translation else t
    elif iterative:
        opts = dict(translation=translation, scale=scale, loss=loss, solver=solver, rtol=rtol, atol=atol,
                    max_steps=max_steps)
        q, t, s, converged, steps, solved = _iterate(scaled(source), scaled(target), w, q, t * inv[..., None], s,
                                                     loss_scale * inv, solved, opts)
        t = t * unit[..., None]
        q = jnp.where(q[..., :1] < 0, -q, q)
    found = jax.lax.stop_gradient({"start": start, "solved": solved})
    r = _closed.residuals(q, t * inv[..., None], s, scaled(source), scaled(target))
    wsum = jnp.sum(w, axis=-1)
    rms = unit * jnp.sqrt(jnp.sum(w * jnp.sum(r * r, axis=-1), axis=-1) / jnp.where(wsum > 0, wsum, 1.0))
    # Invalid options or data that could not raise (traced): negative weights, loss_scale <= 0 or NaN.
    # Without weights, `w` is a constant of ones and XLA constant-folds `any(w < 0)` over the whole
    # batch at compile time (1.4 s at 10⁴ × 100, 6.5 s at 10⁵): skip the test it cannot fail.
    negative = jnp.any(w < 0, axis=-1) if weighted else jnp.zeros(w.shape[:-1], bool)
    invalid = negative | ~(loss_scale > 0) | poisoned
    nan = lambda x: jnp.where(invalid.reshape(invalid.shape + (1,) * (x.ndim - invalid.ndim)), jnp.nan, x)  # noqa: E731
    q, t, s, rms = nan(q), nan(t), nan(s), nan(rms)
    cov = None
    if covariance:
        batch = q.shape[:-1]
        flat = lambda x: x.reshape((-1,) + x.shape[len(batch):])  # noqa: E731
        one = lambda *a: _iterative.covariance_one(*a, translation=translation, scale=scale)  # noqa: E731
        cov = jax.vmap(one)(*(flat(x) for x in (q, t * inv[..., None], s, scaled(source), scaled(target), w)))
        cov = cov.reshape(batch + cov.shape[1:])
        if translation:  # back to the caller's units: the translation's rows and columns times the unit
            d = jnp.where(jnp.arange(cov.shape[-1]) // 3 == 1, unit[..., None], jnp.ones_like(unit)[..., None])
            cov = d[..., :, None] * cov * d[..., None, :]
        cov = nan(jnp.where(degenerate[..., None, None], jnp.nan, cov))
    # Never converged=True beside a NaN answer (jaxopt's Gauss-Newton reported success on NaN).
    finite = lambda x, k: jnp.all(jnp.isfinite(x), axis=tuple(range(x.ndim - k, x.ndim)))  # noqa: E731
    converged = converged & finite(q, 1) & finite(t, 1) & finite(s, 0) & finite(rms, 0)
    return q, t, s, rms, converged, degenerate, steps.astype(jnp.int32), cov, found


# One compiled program per configuration (solver, loss, flags, shapes): called eagerly, the fit
# would otherwise dispatch op by op, and the solvers' loops over fresh closures would compile
# again on every call. Options that are not arrays (solver, loss, tolerances) are static.
# On the CPU with XLA's loop emitters (`_compile`).
# The program returns what the solvers found too (`_fit_iterative`'s rule needs it; a few numbers per
# problem, and under a user's jit XLA drops them).
_fit_jit = fit_jit(_fit)


def _given(fn, found, options):
    """The fit as a function of its data, given what its solvers found (`_solve(found=...)`): its
    derivative is the fit's (the polish's implicit one), its program has no solver loop and no
    eigen-solver."""
    def fit(source, target, weights, init, loss_scale):
        return _fit(fn, source, target, weights, init=init, loss_scale=loss_scale, found=found, **options)[0]

    return fit


def _linearized(fn, data, options):
    """`(fit, pullback)` in one program: the solvers' search, and `jax.vjp` of the fit given its
    answer (a nested jit: the pullback is one program, not one per op)."""
    source, target, weights, init, loss_scale = data
    result, found = _fit(fn, source, target, weights, init=init, loss_scale=loss_scale, **options)
    given = _given(fn, found, options)
    # in the data's and results' floats only: integer data and the flags have no tangent
    live, rest = eqx.partition(data, eqx.is_inexact_array)
    floats = lambda live: eqx.filter(given(*eqx.combine(live, rest)), eqx.is_inexact_array)  # noqa: E731
    _, pullback = jax.vjp(jax.jit(floats), live)
    return result, pullback


@jax.jit
def _transposed(pullback, floats, tangents):
    """The pullback's transpose, the pushforward, at `tangents` (one program, traced once per
    compiled fit: the pullback is a pytree of its residuals)."""
    return jax.linear_transpose(pullback, floats)((tangents,))[0]


def _pushforward(pullback, data, result, tangents):
    """The fit's tangent: the pushforward at the float data's `tangents`, `float0` zeros for the
    flags and step counts."""
    live = eqx.filter(tangents, jax.tree.map(eqx.is_inexact_array, data))
    floats, flags = eqx.partition(result, eqx.is_inexact_array)
    zeros = jax.tree.map(lambda x: np.zeros(x.shape, jax.dtypes.float0), flags)
    return eqx.combine(_transposed(pullback, floats, live), zeros)


_linearized_jit = fit_jit(_linearized)


def _fit_iterative(fn, source, target, weights, init, loss_scale, **options):
    """An iterative fit whose derivative rule finds the answer in a top-level program.

    The derivative of an iterative fit is the polish's at the solver's (constant) answer. An
    eager `jax.grad` or `jax.jvp` through `_fit_jit` traced the whole fit under the
    transformation, so its forward program (solver loop included) compiled with XLA's default
    options, which JAX refuses to change for a program under a transformation (and for any
    program differentiated: `jax.vjp` of a jit with options raises): most of the first call
    (4.5 of 7.2 s for Levenberg–Marquardt). With concrete data (`_compile.runs_at_top_level`) the rule
    runs one top-level program with the fits' options (`_linearized`: the search, the fit given
    its answer, and its pullback's residuals), and returns the pullback's transpose applied to the
    tangents (a linear program, compiled with the defaults). Traced (under `jit`, `vmap` of
    batched data, or a second derivative), the rule is the fit's own derivative, as before. The
    same values and derivatives either way (the polish's, at the same answer); forward and
    reverse mode. Inside a user's `jit` the fit is called without the rule (its jvp-and-partial-
    evaluation path traced 0.3-0.5 s slower under `jit(grad)` than JAX's direct linearisation).
    """
    @jax.custom_jvp
    def fit(source, target, weights, init, loss_scale):
        return _fit_jit(fn, source, target, weights, init=init, loss_scale=loss_scale, **options)[0]

    @fit.defjvp
    def derivative(data, tangents):
        if runs_at_top_level(data, {}):
            result, pullback = _linearized_jit.evaluated(fn, data, options)
            return result, _pushforward(pullback, data, result, tangents)
        # traced: the fit's own derivative, through its stop-gradients (one copy of the program:
        # the fit and its answer-given twin, both traced, took 0.4-1.0 s longer to trace)
        whole = lambda s, t, w, i, c: _fit_jit(fn, s, t, w, init=i, loss_scale=c, **options)[0]  # noqa: E731
        return jax.jvp(whole, data, tangents)

    return fit(source, target, weights, init, loss_scale)


def _call(fn, source, target, weights, init, loss_scale, options):
    """The fit's program; for an iterative solver under an eager transformation (a tracer among the
    data, outside every `jit`), behind the eager derivative rule (`_fit_iterative`). A plain call
    skips the rule: building and binding it cost ~0.25 ms of a ~0.7 ms eager 16 x 30 fit."""
    data = (source, target, weights, init, loss_scale)
    closed = isinstance(options["solver"], str) and options["solver"] == "closed"
    if closed or not any(isinstance(x, jax.core.Tracer) for x in data) or not evaluated_context():
        return _fit_jit(fn, *data[:3], init=init, loss_scale=loss_scale, **options)[0]
    return _fit_iterative(fn, *data, **options)


def _check_options(fn, solver, weights, loss_scale, irls_steps, init):
    """The checks that need values: raised here, outside the jitted fit, when the values are known.

    Returns `irls_steps` as an `int` (a static argument: one compiled program for 3 and
    `np.int64(3)`)."""
    fn = f"fit.{fn}"
    if init is not None and isinstance(solver, str) and solver == "closed":
        raise ValueError(f"jaxquat.{fn}: `init` is the start of an iterative solver; the closed form "
                         "(solver='closed') needs none and would ignore it. Pass solver=... as well.")
    # NumPy integers too (`np.int64(3)` from a config array), never bools or floats
    if isinstance(irls_steps, (bool, np.bool_)) or not isinstance(irls_steps, numbers.Integral) or irls_steps < 0:
        raise ValueError(f"jaxquat.{fn}: `irls_steps` must be an int >= 0, got {irls_steps!r}.")
    check_positive(fn, "loss_scale", loss_scale)
    check_nonnegative(fn, "weights", weights)
    return int(irls_steps)


_COMMON_DOC = """
    Args:
        source: `(..., M, 3)` points in the source frame.
        target: `(..., M, 3)` the same points measured in the target frame.
        weights: `(..., M)` non-negative weights (None: all ones). Zero weight ignores a point,
            so ragged batches can be padded: a zero-weight row may hold NaN or inf and the
            result is the one with the row dropped (values, and finite gradients). Weights
            enter linearly (not squared). A negative weight is a `ValueError` when the weights
            are concrete; traced, that problem's outputs are NaN with `converged=False`.
            M = 0 (no points) gives `degenerate=True`.
        solver: `"closed"` (default; Horn's closed form), an optimistix solver
            (`"levenberg-marquardt"`, `"gauss-newton"`, `"dogleg"`, `"bfgs"`, or any optimistix
            least-squares solver or minimiser instance), or a jaxopt one (`"jaxopt-gauss-newton"`,
            `"jaxopt-levenberg-marquardt"`, `"jaxopt-lbfgs"`). Iterative solvers work in a 3D
            tangent chart and start from the closed form (or `init`). Least squares (no
            `loss`) iterates on 9 residuals built from the weighted moments (the same
            minimiser as the per-point problem, O(1) work per step) and ends with one Newton
            step on the exact objective (a polish, and the implicit derivative).
        loss: None (least squares) or a robust loss `"huber"`, `"cauchy"`, `"geman-mcclure"`
            with scale `loss_scale` (residual length where points start to count less).
            Closed form: `irls_steps` rounds of reweighting; iterative: robust residuals.
            `loss_scale` is a scalar or an array of one per problem (its shape broadcasts to the
            batch shape); it is traced, not static, so every value runs the same compiled
            program. It must be > 0 and `irls_steps` an int ≥ 0 (`ValueError`; a traced
            `loss_scale` ≤ 0 or NaN gives NaN outputs and `converged=False`).
        init: optional `(..., 4)` starting rotation for an iterative solver (normalised first;
            its batch shape must broadcast to the problems'). With `solver="closed"` it is a
            `ValueError`: the closed form has no start and would ignore it.
        max_steps, rtol, atol: iterative-solver limits; tolerances default to eps^(3/4). Least
            squares: optimistix solvers iterate to √tol (a trust region cannot verify smaller
            steps on ½‖r‖²) and the Newton step finishes; `converged` then means the Newton
            step at the answer is ≤ atol (H positive definite); for collinear points, the same
            test on the directions the data determine (rotating about the line, which moves no
            point, projected out) with no negative curvature; for other degenerate data, that the
            solver met its test and H has no negative curvature (an answer away from the
            optimum, e.g. a scale fit collapsed to s = 0 from a start over 90° off, is never
            converged).
            Every solver works on the points times `2⁻ᵏ`, a power of two near their largest
            coordinate (exact; undone for t, rms and the covariance), so the answer and its
            flags are the same at every coordinate scale, 1e±30 in float32 included.
        covariance: also return the tangent-space covariance (see `FitResult`).
        residuals: also return the `(..., M, 3)` residual vectors.
        throw: raise (via `eqx.error_if`) if any problem is degenerate or unconverged. Under
            `vmap` this aborts the whole batch: the default False reports per problem instead.

    Returns:
        A `FitResult` with `quaternion`, `translation`, `scale`, `rms`, `converged`,
        `degenerate`, `steps` (and `covariance`, `residuals` on request), in the input dtype;
        float16/bfloat16 inputs are fitted in float32 and rounded back. `converged` is False
        wherever an output is NaN, for every solver. Differentiable with
        respect to source, target and weights: the closed form through its top eigenpair, the
        iterative solvers by implicit differentiation at the optimum (one Newton step at the
        answer, on the moments for least squares, on the per-point robust objective otherwise;
        forward and reverse mode, first derivatives; correct only where `converged`).
"""


def rotation(source: ArrayLike, target: ArrayLike, weights: ArrayLike | None = None, *, solver="closed",
             loss: str | None = None, loss_scale: float = 1.0, irls_steps: int = 10, init=None,
             max_steps: int = 100, rtol: float | None = None, atol: float | None = None,
             covariance: bool = False, residuals: bool = False, throw: bool = False) -> FitResult:
    """The rotation that best maps `source` onto `target`: unit q minimising `Σ wᵢ ‖rotate(q, sourceᵢ) − targetᵢ‖²`.

    (SciPy's `Rotation.align_vectors(target, source, weights)` solves the same problem.)
    `degenerate` is set when all weighted source vectors are parallel or zero.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> q = jq.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), 0.5)
        >>> src = jnp.eye(3)
        >>> res = jq.fit.rotation(src, jq.rotate(q, src))
        >>> print(jq.angle(res.quaternion), res.converged, res.degenerate)
        0.5 True False
    """
    irls_steps = _check_options("rotation", solver, weights, loss_scale, irls_steps, init)
    # `loss_scale` an array, not a static float: one compiled program for every value
    source, target, weights, init, loss_scale = as_arrays(source, target, weights, init, loss_scale)
    options = dict(translation=False, scale=False, solver=solver, loss=loss, irls_steps=irls_steps,
                   max_steps=max_steps, rtol=rtol, atol=atol, covariance=covariance, residuals=residuals, throw=throw)
    return _call("rotation", source, target, weights, init, loss_scale, options)


def pose(source: ArrayLike, target: ArrayLike, weights: ArrayLike | None = None, *, scale: bool = False,
         solver="closed", loss: str | None = None, loss_scale: float = 1.0, irls_steps: int = 10, init=None,
         max_steps: int = 100, rtol: float | None = None, atol: float | None = None, covariance: bool = False,
         residuals: bool = False, throw: bool = False) -> FitResult:
    """Rotation q, translation t (and scale s if `scale=True`) minimising `Σ wᵢ ‖s·rotate(q, sourceᵢ) + t − targetᵢ‖²`.

    With `scale=True` this is Umeyama's similarity alignment (as used to align trajectories).
    `degenerate` is set when all weighted points lie on one line.

    Examples:
        >>> import jax, jaxquat as jq, jax.numpy as jnp
        >>> src = jax.random.normal(jax.random.key(0), (1000, 20, 3))  # 1000 problems at once
        >>> q = jq.random(jax.random.key(1), (1000,))
        >>> tgt = 2.0 * jq.rotate(q[:, None], src) + jnp.array([[[1.0, 2.0, 3.0]]])
        >>> res = jq.fit.pose(src, tgt, scale=True)
        >>> print(res.quaternion.shape, bool(jnp.allclose(res.scale, 2.0, atol=1e-4)))
        (1000, 4) True
    """
    irls_steps = _check_options("pose", solver, weights, loss_scale, irls_steps, init)
    # `loss_scale` an array, not a static float: one compiled program for every value
    source, target, weights, init, loss_scale = as_arrays(source, target, weights, init, loss_scale)
    options = dict(translation=True, scale=scale, solver=solver, loss=loss, irls_steps=irls_steps,
                   max_steps=max_steps, rtol=rtol, atol=atol, covariance=covariance, residuals=residuals, throw=throw)
    return _call("pose", source, target, weights, init, loss_scale, options)


rotation.__doc__ += _COMMON_DOC
pose.__doc__ += _COMMON_DOC
