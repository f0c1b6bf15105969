"""Hostile input to the fits, the mean and interpolation (issue #10, items 4-7 and 9): a regression
test per item, and hypothesis strategies of hostile data with property oracles (padded == dropped,
scale equivariance, NaN ⇒ converged False). Iterative solvers are costly to compile, so each one
is tested in two programs: one jitted batch of every hostile case, and the zero-point problem."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, examples, from_scipy, random_quats

ITERATIVE = ["levenberg-marquardt", "gauss-newton", "dogleg", "bfgs",
             "jaxopt-gauss-newton", "jaxopt-levenberg-marquardt", "jaxopt-lbfgs"]
HALF = [jnp.float16, jnp.bfloat16]
RNG = np.random.default_rng(10)
SRC = RNG.normal(size=(12, 3))
Q_TRUE = random_quats(RNG, 1)[0]
TGT = Rotation.from_quat(Q_TRUE[[1, 2, 3, 0]]).apply(SRC) + [0.3, -0.2, 0.1] + 0.01 * RNG.normal(size=(12, 3))


def _finite(x):
    return bool(np.all(np.isfinite(np.asarray(x, np.float64))))


# --- item 4: scale-free eigen-gradients ------------------------------------------------------
SCALES = {jnp.dtype("float32"): [1e-6, 1e-3, 1.0, 1e3, 1e6], jnp.dtype("float64"): [1e-12, 1e-6, 1.0, 1e6, 1e12]}


def _scaled_jacobians(fn, x, dtype):
    """`s · J(s x)` for every scale s (one compiled program), and the float64 truth `J(x)`."""
    jac = jax.jit(jax.jacobian(fn))
    with jax.enable_x64(True):
        truth = np.asarray(jax.jacobian(fn)(jnp.asarray(x)))
    return truth, [s * np.asarray(jac(jnp.asarray(s * x, dtype)), np.float64) for s in SCALES[dtype]]


@pytest.mark.parametrize("name", ["fit.rotation", "fit.pose", "mean weights", "mean quaternions", "from_9d"])
def test_eigen_gradients_are_scale_equivariant(dtype, name):
    # Regression: the top-eigenpair derivative tested its gap against max(|λ|, 1), so gradients of
    # fits, mean and from_9d were exactly 0 for coordinates ≤ 1e-5 (float32) or ≤ 1e-10 (float64).
    # Each function is invariant to a positive scale s of its argument, so ∂f(s x) = ∂f(x) / s.
    qs = np.asarray(jq.multiply(jnp.asarray(random_quats(RNG, 6) * [1, 0.3, 0.3, 0.3]), jnp.asarray(Q_TRUE)))
    w = RNG.random(6) + 0.2
    fns = {
        "fit.rotation": (lambda t: jq.fit.rotation(jnp.asarray(SRC, t.dtype), t).quaternion, TGT),
        "fit.pose": (lambda t: jq.fit.pose(jnp.asarray(SRC, t.dtype) * t[0, 0] / TGT[0, 0], t).quaternion, TGT),
        "mean weights": (lambda v: jq.mean(jnp.asarray(qs, v.dtype), v), w),
        "mean quaternions": (lambda q: jq.mean(q, jnp.asarray(w, q.dtype)), qs),
        "from_9d": (jq.from_9d, np.asarray(jq.to_matrix(jnp.asarray(Q_TRUE))).reshape(9) + 0.1 * RNG.normal(size=9)),
    }
    fn, x = fns[name]
    truth, scaled = _scaled_jacobians(fn, x, dtype)
    assert np.max(np.abs(truth)) > 1e-3  # a real derivative, not the old exact zero
    for s, got in zip(SCALES[dtype], scaled):
        rel = np.max(np.abs(got - truth)) / np.max(np.abs(truth))
        assert rel < (5e-5 if dtype == jnp.float32 else 1e-9), (name, s, rel)


def test_fit_gradient_at_tiny_scale_matches_finite_differences(x64):
    # the data live at 1e-12 inside; the derivative is taken in unit-size coordinates so that
    # one tolerance fits first and second derivatives
    for s in (1e-12,):  # 1e12 and the float32 range: test_eigen_gradients_are_scale_equivariant
        f = lambda t, s=s: jq.fit.pose(s * jnp.asarray(SRC), s * t, scale=True).quaternion  # noqa: E731
        check_grads(f, (jnp.asarray(TGT),), order=2, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-6)


def test_degenerate_flag_is_scale_free(dtype):
    line = np.outer(np.linspace(-1, 1, 10), [0.3, 0.5, -0.2])
    fit = jax.jit(lambda a, b: (jq.fit.pose(a, b).degenerate, jq.fit.rotation(a, b).degenerate))
    for s in SCALES[dtype]:
        good = fit(jnp.asarray(s * SRC, dtype), jnp.asarray(s * TGT, dtype))
        bad = fit(jnp.asarray(s * line, dtype), jnp.asarray(s * line, dtype))
        assert not any(bool(x) for x in good), s
        assert bool(bad[0]), s  # a line: the rotation about it is undetermined at any scale


# --- item 5: fit options and data -------------------------------------------------------------
def test_init_with_the_closed_form_is_an_error():
    # Regression: fit.pose(src, tgt, init=identity) returned init itself (0.7 rad off), converged=True.
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.pose: `init` is the start of an iterative solver"):
        jq.fit.pose(SRC, TGT, init=jq.identity())
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.rotation: `init`"):
        jq.fit.rotation(SRC, TGT, init=jq.identity())


def test_non_unit_init_is_normalised_and_wrong_init_shapes_are_named(x64):
    # Regression: iterative fits started from 2·q returned a quaternion of norm 2.
    lm = jax.jit(lambda s, t, i: jq.fit.pose(s, t, solver="levenberg-marquardt", init=i).quaternion)
    closed = jq.fit.pose(SRC, TGT).quaternion
    out = lm(jnp.asarray(SRC), jnp.asarray(TGT), 2.0 * jq.from_axis_angle(jnp.array([1.0, 0.0, 0.0]), 0.3))
    assert_close(jq.norm(out), 1.0, 1e-12)
    assert_quat_close(out, closed, 1e-9)
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.pose: `init` must have shape \(\.\.\., 4\), got shape \(3,\)"):
        jq.fit.pose(SRC, TGT, solver="levenberg-marquardt", init=jnp.ones(3))
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.rotation: .*`init` batch shape \(5,\)"):
        jq.fit.rotation(np.stack([SRC, SRC]), np.stack([TGT, TGT]), solver="gauss-newton", init=jnp.ones((5, 4)))


def test_invalid_options_raise_when_concrete():
    for kwargs, message in [
        (dict(weights=-np.ones(12)), r"`weights` must be non-negative, got -1\.0"),
        (dict(loss="cauchy", loss_scale=0.0), r"`loss_scale` must be > 0"),
        (dict(loss="cauchy", loss_scale=float("nan")), r"`loss_scale` must be > 0 \(and not NaN\), got nan"),
        (dict(loss="huber", irls_steps=-1), r"`irls_steps` must be an int >= 0, got -1"),
    ]:
        with pytest.raises(ValueError, match=rf"jaxquat\.fit\.pose: {message}"):
            jq.fit.pose(SRC, TGT, **kwargs)


def test_irls_steps_takes_numpy_integers_but_not_floats_or_bools():
    # Regression: `irls_steps=np.int64(3)` (read from a config array) was rejected
    a = jq.fit.pose(SRC, TGT, loss="huber", irls_steps=np.int64(3))
    b = jq.fit.pose(SRC, TGT, loss="huber", irls_steps=3)
    np.testing.assert_array_equal(np.asarray(a.quaternion), np.asarray(b.quaternion))
    for bad in (3.0, True, np.float32(3)):
        with pytest.raises(ValueError, match=r"`irls_steps` must be an int >= 0"):
            jq.fit.pose(SRC, TGT, loss="huber", irls_steps=bad)


# Levenberg–Marquardt had a second leak of its own (jaxopt's `__post_init__` builds its damping
# bounds with `jnp.asarray`, a tracer inside our trace), before robust jaxopt fits took their
# derivative from a Newton step instead of jaxopt's `custom_vjp` (fit/_iterative.py).
@pytest.mark.parametrize("solver", ["jaxopt-gauss-newton", "jaxopt-levenberg-marquardt", "jaxopt-lbfgs"])
def test_gradient_in_the_weights_through_jaxopt_robust_fits(x64, solver):
    # Regression: jaxopt's implicit differentiation met the loss scale as a closed-over tracer and
    # raised "No constant handler for type DynamicJaxprTracer", and forward mode raised (a
    # custom_vjp). Oracle: central differences of the fitted optimum in every weight (one
    # batched forward fit), in reverse and forward mode.
    src, tgt = jnp.asarray(SRC, jnp.float64), jnp.asarray(TGT, jnp.float64)
    w = jnp.linspace(0.5, 2.0, len(SRC))
    probe = jnp.arange(1.0, 5.0)

    def f(v):
        return (jq.fit.pose(src, tgt, v, solver=solver, loss="geman-mcclure", loss_scale=0.5,
                            atol=1e-13, rtol=1e-13).quaternion @ probe)

    g = np.asarray(jax.jit(jax.grad(f))(w))
    # step 1e-4: the solvers stop at a gradient norm of ~1e-11 (Levenberg–Marquardt close to it),
    # noise of ~1e-7 in the differences; truncation error ~1e-9
    h = 1e-4 * np.eye(len(SRC))
    both = np.asarray(f(jnp.concatenate([w[None] + h, w[None] - h])))
    fd = (both[: len(SRC)] - both[len(SRC):]) / 2e-4
    assert np.abs(g).max() > 1e-3  # the weights matter: a zero gradient would be wrong
    np.testing.assert_allclose(g, fd, atol=1e-6, rtol=1e-4)
    u = np.cos(np.arange(len(SRC)))  # forward mode along one direction: the same derivative
    tangent = float(jax.jit(lambda v, d: jax.jvp(f, (v,), (d,))[1])(w, jnp.asarray(u)))
    np.testing.assert_allclose(tangent, fd @ u, atol=1e-6, rtol=1e-4)


def test_invalid_values_under_jit_are_nan_and_unconverged():
    fit = jax.jit(lambda w, c: jq.fit.pose(SRC, TGT, w, loss="cauchy", loss_scale=c, covariance=True))
    ok = np.ones(12)
    for w, c in [(ok * np.r_[1.0, -1.0, [1.0] * 10], 1.0), (ok, -1.0), (ok, float("nan")), (ok, 0.0)]:
        res = fit(jnp.asarray(w, jnp.float32), jnp.asarray(c, jnp.float32))
        assert not bool(res.converged)
        for x in (res.quaternion, res.translation, res.scale, res.rms, res.covariance):
            assert np.all(np.isnan(np.asarray(x)))
    assert bool(fit(jnp.asarray(ok, jnp.float32), jnp.asarray(1.0, jnp.float32)).converged)


def _hostile_batch(dtype):
    """One batch of every hostile case for an iterative solver, (5, 16) points:
    0 NaN/inf padding (zero weight), 1 finite padding (zero weight), 2 no weight at all,
    3 a NaN in a weighted point, 4 a negative weight (traced: cannot raise)."""
    pad = np.array([[np.nan, 1.0, 2.0], [np.inf, -np.inf, 0.0], [np.nan] * 3, [1e30, 0.0, np.nan]])
    src = np.stack([np.concatenate([SRC, pad])] * 5)
    tgt = np.stack([np.concatenate([TGT, pad[::-1]])] * 5)
    src[1, 12:], tgt[1, 12:] = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    src[2], tgt[2] = np.concatenate([SRC, RNG.normal(size=(4, 3))]), np.concatenate([TGT, RNG.normal(size=(4, 3))])
    src[3:, 12:], tgt[3:, 12:] = src[1, 12:], tgt[1, 12:]
    w = np.stack([np.r_[np.ones(12), np.zeros(4)]] * 5)
    w[2] = 0.0
    src[3, 5, 1] = np.nan
    w[4, 3] = -1.0
    return (jnp.asarray(x, dtype) for x in (src, tgt, w))


def _check_hostile(res, dropped, tol):
    q = np.asarray(res.quaternion, np.float64)
    assert_quat_close(q[0], q[1], tol)  # NaN padding is ignored exactly as finite padding is
    assert_quat_close(q[0], dropped.quaternion, 10 * tol)  # ... and as if the rows were dropped
    assert_close(res.translation[0], dropped.translation, 100 * tol)
    assert_close(res.rms[0], dropped.rms, 100 * tol)
    assert np.all(np.asarray(res.converged)[[0, 1]])
    assert bool(res.degenerate[2]) and _finite(res.quaternion[2]) and _finite(res.translation[2])
    for k in (3, 4):  # NaN data, a negative weight: NaN, and never converged=True beside it
        assert not bool(res.converged[k])
        assert np.all(np.isnan(q[k])), k


def test_closed_form_and_robust_fits_on_hostile_batches(dtype):
    src, tgt, w = _hostile_batch(dtype)
    dropped = jq.fit.pose(jnp.asarray(SRC, dtype), jnp.asarray(TGT, dtype))
    tol = 2e-6 if dtype == jnp.float32 else 1e-13
    _check_hostile(jax.jit(jq.fit.pose)(src, tgt, w), dropped, tol)
    res = jax.jit(lambda a, b, v: jq.fit.pose(a, b, v, covariance=True, residuals=True))(src, tgt, w)
    _check_hostile(res, dropped, tol)
    assert np.all(np.isnan(np.asarray(res.residuals[0, 12:])))  # reported as given, never made up
    robust = jax.jit(lambda a, b, v: jq.fit.pose(a, b, v, loss="cauchy", loss_scale=0.1))(src, tgt, w)
    _check_hostile(robust, jq.fit.pose(jnp.asarray(SRC, dtype), jnp.asarray(TGT, dtype), loss="cauchy", loss_scale=0.1),
                   tol)


@pytest.mark.parametrize("solver", ITERATIVE)
def test_iterative_solver_on_hostile_batch_and_zero_points(x64, solver):
    # Regressions: NaN-padded rows made the whole fit NaN with converged=True; zero points raised
    # ZeroDivisionError; jaxopt's Gauss-Newton reported converged=True on an all-NaN answer.
    src, tgt, w = _hostile_batch(jnp.float64)
    res = jax.jit(lambda a, b, v: jq.fit.pose(a, b, v, solver=solver))(src, tgt, w)
    dropped = jq.fit.pose(jnp.asarray(SRC), jnp.asarray(TGT))
    _check_hostile(res, dropped, 1e-9 if solver not in ("bfgs", "jaxopt-lbfgs") else 2e-8)
    empty = jq.fit.rotation(jnp.zeros((0, 3)), jnp.zeros((0, 3)), solver=solver)
    assert bool(empty.degenerate) and _finite(empty.quaternion)


@pytest.mark.parametrize("solver", ITERATIVE)
def test_nan_data_with_an_init_is_nan_not_the_init(solver):
    # Regression: from a finite `init`, every iterative solver stopped at once on NaN data and
    # returned the (normalised) init: a finite wrong rotation. One batch: clean, a NaN point, a
    # NaN target, a NaN weight, and a NaN point padded with zero weight (ignored).
    src, tgt, w = (np.stack([x] * 5) for x in (SRC, TGT, np.ones(len(SRC))))
    src[1, 3, 1] = tgt[2, 3, 1] = w[3, 3] = np.nan
    src[4, 3, 1], w[4, 3] = np.nan, 0.0
    init = jnp.asarray([0.6, 0.6, -0.4, -0.05])
    res = jax.jit(lambda a, b, v: jq.fit.pose(a, b, v, solver=solver, init=init))(src, tgt, w)
    q, converged = np.asarray(res.quaternion), np.asarray(res.converged)
    assert np.all(np.isnan(q[1:4])) and not np.any(converged[1:4])
    assert np.all(np.isnan(np.asarray(res.translation)[1:4]))
    for k in (0, 4):  # the clean fit and the padded one agree with the closed form
        assert converged[k] and float(jq.angle_between(q[k], Q_TRUE)) < 0.05


@pytest.mark.parametrize("solver, scale", [("bfgs", False), ("jaxopt-lbfgs", False), ("bfgs", True)])
def test_a_fit_stopped_away_from_the_minimum_is_never_converged(solver, scale):
    # Started 3.1 rad from the optimum, these minimisers sometimes meet their own stopping tests
    # far from it: where the objective's Hessian has a negative eigenvalue, or, fitting a scale,
    # after collapsing to s = 0 (the best positive scale for a rotation over 90° off), where
    # H = 0. Regression: the fallback meant for degenerate data (H singular: the solver's own
    # test) took every H that was not positive definite and reported such answers converged
    # (float32, 4000 problems: 9 for BFGS, 145 for jaxopt L-BFGS; with a scale, 2198 of 3000
    # for BFGS). The closed form is the global optimum here.
    rng = np.random.default_rng(21)
    src = jnp.asarray(rng.normal(size=(400, 20, 3)), jnp.float32)
    q = jq.random(jax.random.key(21), (400,))
    tgt = jq.rotate(q[:, None], src) + jnp.asarray(0.01 * rng.normal(size=src.shape), jnp.float32)
    fit = functools.partial(jq.fit.pose, scale=True) if scale else jq.fit.rotation
    if scale:
        tgt = 1.7 * tgt + 0.5
    closed = fit(src, tgt)
    axis = jnp.asarray(rng.normal(size=(400, 3)), jnp.float32)
    init = jq.multiply(jq.from_rotvec(3.1 * axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)), closed.quaternion)
    res = fit(src, tgt, solver=solver, init=init)
    off = np.asarray(jq.angle_between(res.quaternion, closed.quaternion)) > 1e-3
    converged = np.asarray(res.converged)
    assert off.any() and converged.any()  # both cases arise in this batch
    assert not np.any(converged & off), np.flatnonzero(converged & off)
    assert not np.any(np.asarray(res.degenerate))


def _collinear_batch(rng, n, m, offset=True, noise=0.0):
    """`n` problems of `m` points on one line each (through the origin unless `offset`), and
    their images under a random pose (NumPy float64)."""
    d = rng.normal(size=(n, 1, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    src = rng.normal(size=(n, m, 1)) * d + (rng.normal(size=(n, 1, 3)) if offset else 0.0)
    rot = Rotation.random(n, random_state=rng)
    tgt = np.stack([r.apply(x) for r, x in zip(rot, src)]) + (rng.normal(size=(n, 1, 3)) if offset else 0.0)
    return src, tgt + noise * rng.normal(size=tgt.shape)


@pytest.mark.parametrize("solver", ITERATIVE)
def test_perfect_fits_of_collinear_points_are_converged_at_every_scale(dtype, solver):
    # Regression: H is singular for collinear points (rotating about their line moves none), and
    # `converged` hung on a Newton step along that direction (rounding over rounding) or on the
    # solver's own scale-dependent test: on these data, noise-free collinear fits with residuals at
    # rounding were reported unconverged by every solver at coordinate scale 1 in float64 and, with
    # x64 on (float32 data are solved in float64), at 1 and 1e6 in float32; 1e±6 in float64 were
    # converged. The data's scale must not change the answer.
    rng = np.random.default_rng(1)
    dtypes = [jnp.float64, jnp.float32] if dtype == jnp.float64 else [jnp.float32]
    for data_dtype in dtypes:
        eps = float(jnp.finfo(data_dtype).eps)
        for c in (1e-6, 1.0, 1e6):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            line = rng.normal(size=(20, 1)) * d
            rot = Rotation.random(random_state=rng)
            cases = [(jq.fit.pose, {}, line + rng.normal(size=3)), (jq.fit.pose, {"scale": True}, line + rng.normal(size=3)),
                     (jq.fit.rotation, {}, line)]
            for fit, kw, a in cases:
                b = rot.apply(a) + (rng.normal(size=3) if fit is jq.fit.pose else 0.0)
                a, b = c * a, c * b
                res = fit(jnp.asarray(a, data_dtype), jnp.asarray(b, data_dtype), solver=solver, **kw)
                assert bool(res.degenerate), (fit, kw, c)
                assert bool(res.converged), (data_dtype, fit, kw, c)
                pred = float(res.scale) * Rotation.from_quat(np.asarray(res.quaternion, np.float64)[[1, 2, 3, 0]]).apply(a)
                err = np.abs(pred + np.asarray(res.translation, np.float64) - b).max()
                assert err <= 100 * eps * np.abs(b).max(), (data_dtype, fit, kw, c, err)


@pytest.mark.parametrize("solver", ITERATIVE)
def test_collinear_fits_from_far_starts_are_converged_only_at_the_optimum(solver):
    # Regression: for degenerate data `converged` fell back on the solver's own test where H had
    # no negative curvature, and collinear pose fits with a scale, started 2-3.1 rad off, were
    # reported converged with the scale underflowed to 0 or 0.6 % above the optimal cost (float32,
    # 2000 problems: 276 for Gauss-Newton, 217 for jaxopt Gauss-Newton, 17 for Dogleg; without a
    # scale, 144 for jaxopt L-BFGS from 3.1 rad). The closed form is the global optimum.
    rng = np.random.default_rng(32)
    src, tgt = (jnp.asarray(x, jnp.float32) for x in _collinear_batch(rng, 300, 15, noise=0.05))
    for kw in ({}, {"scale": True}):
        closed = jq.fit.pose(src, tgt, **kw)
        best = np.asarray(closed.rms, np.float64)
        axis = rng.normal(size=(300, 3))
        angle = rng.choice([0.5, 2.0, 3.1], size=(300, 1))
        init = jq.multiply(jq.from_rotvec(jnp.asarray(angle * axis / np.linalg.norm(axis, axis=-1, keepdims=True),
                                                      jnp.float32)), closed.quaternion)
        res = jq.fit.pose(src, tgt, solver=solver, init=init, **kw)
        converged = np.asarray(res.converged)
        above = np.asarray(res.rms, np.float64) > best * (1 + 1e-4) + 1e-6
        assert np.all(np.asarray(res.degenerate))
        assert converged.mean() > 0.3, converged.mean()  # the certificate is not vacuous
        assert not np.any(converged & above), (kw, np.flatnonzero(converged & above))
        if kw:
            assert np.all(np.asarray(res.scale)[converged] > 0)


def _outlier_batch(rng, n, m):
    src = rng.normal(size=(n, m, 3))
    rot = Rotation.random(n, random_state=rng)
    tgt = np.stack([r.apply(x) for r, x in zip(rot, src)]) + 0.3 + 0.02 * rng.normal(size=(n, m, 3))
    tgt[:, :3] += 3 * rng.normal(size=(n, 3, 3))  # three outliers per problem
    return src, tgt


@pytest.mark.parametrize("solver", ["levenberg-marquardt", "gauss-newton", "jaxopt-levenberg-marquardt"])
def test_robust_fits_mean_the_same_at_every_coordinate_scale(solver):
    # Regressions: the robust fits iterated in the points' own units, so the solvers' absolute
    # tolerances and the gradient test depended on the coordinates' scale. Scaled by 1e-6 (with
    # the loss scale), every fit was "converged" where it started, 2.5 rad off (200 of 200, every
    # solver); scaled by 1e6, fits at the optimum were not (Cauchy, float32: 0.23 converged for
    # jaxopt Levenberg-Marquardt, 1.00 at scale 1). And Gauss-Newton ran from 2.5 rad off to
    # translations of ~1e10 in the loss's flat tail and reported 53 of 200 converged there.
    rng = np.random.default_rng(41)
    src, tgt = _outlier_batch(rng, 100, 30)
    fit = functools.partial(jq.fit.pose, loss="cauchy")
    ref = fit(jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32), solver="levenberg-marquardt",
              loss_scale=0.1)
    assert np.all(np.asarray(ref.converged))
    axis = rng.normal(size=(100, 3))
    far = jq.multiply(jq.from_rotvec(jnp.asarray(2.5 * axis / np.linalg.norm(axis, axis=-1, keepdims=True),
                                                 jnp.float32)), ref.quaternion)
    for c in (1e-6, 1.0, 1e6):
        a, b = jnp.asarray(c * src, jnp.float32), jnp.asarray(c * tgt, jnp.float32)
        near = fit(a, b, solver=solver, loss_scale=0.1 * c)
        assert np.all(np.asarray(near.converged)), (c, np.asarray(near.converged).mean())
        assert float(jnp.max(jq.angle_between(near.quaternion, ref.quaternion))) < 1e-4, c
        res = fit(a, b, solver=solver, loss_scale=0.1 * c, init=far)
        converged = np.asarray(res.converged)
        runaway = np.abs(np.asarray(res.translation) / c).max(axis=-1) > 1e3
        off = np.asarray(jq.angle_between(res.quaternion, ref.quaternion)) > 1e-3
        assert converged.any(), c
        assert not np.any(converged & runaway), (c, np.flatnonzero(converged & runaway))
        # a non-convex loss has other local minima, but not at most starts (all 100 before)
        assert np.mean(converged & off) <= 0.2, (c, np.mean(converged & off))


@pytest.mark.parametrize("loss", [None, "cauchy"])
@pytest.mark.parametrize("solver", ["closed", "levenberg-marquardt"])
def test_fits_are_the_same_at_extreme_coordinate_scales(solver, loss):
    # Regression: the fits ran in the points' own units. In float32 the second moments and the
    # squared residuals overflow at coordinates of ~1e20 (every fit NaN, unconverged) and flush to
    # zero at ~1e-20 (least squares "degenerate" with a wrong rotation; robust fits NaN).
    rng = np.random.default_rng(43)
    src, tgt = _outlier_batch(rng, 20, 20)
    n = len(src)
    # one batch: each problem has its own units (and its own loss scale); not powers of two, as
    # the rescaling inside is (exact). Scales 1 and 1e6 need no rescaling, the others do.
    c = np.repeat([1.0, 1e6, 2e-30, 3e-20, 1e20, 3e30], n)
    kw = dict(solver=solver, loss=loss, loss_scale=jnp.asarray(0.1 * c, jnp.float32))
    for fit, d, shift in ((functools.partial(jq.fit.pose, scale=True, covariance=True), np.array([1, 1, 1, 0, 0, 0, 1]),
                           0.0), (jq.fit.rotation, None, 0.3)):  # the rotation's data without their translation
        a, b = (jnp.asarray(c[:, None, None] * np.tile(x, (6, 1, 1)), jnp.float32) for x in (src, tgt - shift))
        res = fit(a, b, **kw)
        assert np.all(np.asarray(res.converged)) and not np.any(np.asarray(res.degenerate))
        ref = jax.tree.map(lambda x: x[:n], res)  # scale 1
        ref = jax.tree.map(lambda x: jnp.concatenate([x] * 6), ref)
        assert float(jnp.max(jq.angle_between(res.quaternion, ref.quaternion))) < 1e-5
        assert_close(np.asarray(res.scale), np.asarray(ref.scale), atol=0, rtol=1e-5)
        for got, want in ((res.translation, ref.translation), (res.rms, ref.rms)):
            unit = c.reshape((-1,) + (1,) * (got.ndim - 1))
            assert_close(np.asarray(got, np.float64) / unit, np.asarray(want), rtol=1e-4, atol=1e-5)
        if d is None:
            continue
        # σ² (JᵀJ)⁻¹: the translation's rows and columns in the caller's units. Its own 3×3 block
        # is in units² (c² is not a float32 at the extreme scales); the other entries are checked
        power = d[:, None] + d[None, :]  # 0, 1 or 2 powers of 1/c
        cov = np.asarray(res.covariance, np.float64) * (1 / c[:, None, None]) ** (2 - power)[None]
        want = np.asarray(ref.covariance, np.float64)
        keep = power > 0
        assert_close(cov[:, keep], want[:, keep], rtol=1e-3, atol=1e-4 * float(np.max(np.abs(want))))


@functools.cache
def _flat_objective():
    """Rotations fitted to data with an unmodelled translation (Cauchy): every residual sits in
    the loss's tail, where the objective is flat. With the minimum, from a float64 solve run to
    1e-14 (the oracle: another solver's answer at tolerances no default reaches)."""
    src, tgt = _outlier_batch(np.random.default_rng(43), 200, 20)
    with jax.enable_x64(True):
        best = jq.fit.rotation(jnp.asarray(src), jnp.asarray(tgt), loss="cauchy", loss_scale=0.1,
                               solver="levenberg-marquardt", rtol=1e-14, atol=1e-14, max_steps=1000)
        assert np.all(np.asarray(best.converged))
        return src, tgt, np.asarray(best.quaternion)


@pytest.mark.parametrize("solver", ["levenberg-marquardt", "bfgs", "jaxopt-levenberg-marquardt"])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_robust_fits_on_a_flat_objective_are_converged_only_near_its_minimum(solver, dtype):
    # Regressions: on a flat objective the solvers' relative tests stopped early and the robust fits
    # had no Newton polish: float32 fits were "converged" up to 0.11 rad from the minimum (63 of
    # 200), then up to 3.7e-3 with a √atol Newton-step test (119 of 200 beyond 1e-4 rad,
    # Levenberg–Marquardt); and float64 BFGS called 59 % of its accurate answers unconverged.
    # Now Newton and chord steps at the answer polish it, and their last step certifies it.
    src, tgt, best = _flat_objective()
    with jax.enable_x64(dtype == "float64"):
        res = jq.fit.rotation(jnp.asarray(src, dtype), jnp.asarray(tgt, dtype), loss="cauchy", loss_scale=0.1,
                              solver=solver)
        q = np.asarray(res.quaternion, np.float64)
        converged = np.asarray(res.converged)
    scalar_last = lambda x: Rotation.from_quat(np.roll(x, -1, axis=-1))  # noqa: E731
    err = (scalar_last(best).inv() * scalar_last(q)).magnitude()
    tight, loose = (1e-5, 1e-4) if dtype == "float32" else (1e-12, 1e-9)
    assert np.all(err[converged] < tight), (err[converged].max(), np.sum(converged & (err >= tight)))
    assert converged.mean() > (0.5 if dtype == "float32" else 0.9), converged.mean()
    accurate = err < loose
    assert np.mean(converged[accurate]) > 0.97, np.mean(converged[accurate])  # and accurate answers are certified


def _repeated_points(rng, n, m):
    """Problems with outliers and integer weights, and the same problems with each point repeated
    its weight's number of times (padded with zero-weight rows to one length: one batch)."""
    src, tgt = _outlier_batch(rng, n, m)
    w = rng.integers(1, 4, size=(n, m))
    rows = [np.repeat(np.arange(m), w[k]) for k in range(n)]
    index = np.stack([np.pad(r, (0, 3 * m - len(r))) for r in rows])
    ones = np.stack([np.pad(np.ones(len(r)), (0, 3 * m - len(r))) for r in rows])
    return src, tgt, w, index, ones


@pytest.mark.parametrize("solver", ["closed", "levenberg-marquardt", "jaxopt-gauss-newton"])
def test_a_robust_fits_weight_counts_as_repeating_the_point(solver):
    # Regression: the iterative robust fits minimised Σ ρ(wᵢ eᵢ), not the documented
    # Σ wᵢ ρ(eᵢ) that IRLS minimises, so the solvers disagreed wherever w ≠ 1 (1e-3 rad for
    # weights in [0.5, 1.5]; ~1e-2 here) and the answer moved when all weights were scaled, every
    # fit still "converged". Oracle: an integer weight is the point repeated that many times.
    src, tgt, w, index, ones = _repeated_points(np.random.default_rng(44), 8, 24)
    take = lambda x: np.take_along_axis(x, index[..., None], axis=1)  # noqa: E731
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    fit = functools.partial(jq.fit.pose, loss="cauchy", loss_scale=0.1, solver=solver, irls_steps=40)
    weighted = fit(f32(src), f32(tgt), f32(w))
    repeated = fit(f32(take(src)), f32(take(tgt)), f32(ones))
    scaled = fit(f32(src), f32(tgt), f32(1e20 * w))
    for res in (weighted, repeated, scaled):
        assert np.all(np.asarray(res.converged))
    assert float(jnp.max(jq.angle_between(weighted.quaternion, repeated.quaternion))) < 2e-5
    assert float(jnp.max(jq.angle_between(weighted.quaternion, scaled.quaternion))) < 2e-5
    assert_close(weighted.translation, repeated.translation, atol=2e-5)


@pytest.mark.parametrize("fit", ["closed", "levenberg-marquardt", "robust-levenberg-marquardt", "trajectory"])
def test_weights_and_coordinates_up_to_the_largest_float32_fit_as_at_unit_scale(fit):
    # Regression: units were powers of two 2ᵏ > big, so 2^128 = inf above 2^127 (and 1/2^127, a
    # subnormal, flushed to 0): weights of 3e38 gave NaN poses (least squares: Σ w overflowed) and
    # a trajectory of identity keys with rms 0, "converged"; coordinates of 2e38 the same (and
    # least-squares poses NaN: the centroids' sums overflowed). Weights of 1e-37 (fitted before
    # too) guard the other end.
    rng = np.random.default_rng(45)
    src = np.clip(rng.normal(size=(3, 30, 3)), -3.0, 3.0)
    truth = jq.random(jax.random.key(5), (3, 1))
    tgt = np.asarray(jq.rotate(truth, jnp.asarray(src))) + 0.3 + 0.01 * rng.normal(size=src.shape)
    w = rng.uniform(0.5, 1.0, size=src.shape[:-1])
    big = float(np.finfo(np.float32).max)
    if fit == "trajectory":
        key_times, times = jnp.asarray([0.0, 1.0]), jnp.linspace(0.0, 1.0, 30)
        tgt = tgt - 0.3

        def run(src, tgt, w, unit):
            res = jax.vmap(lambda a, b, w: jq.fit.trajectory(key_times, times, a, b, w, loss="cauchy",
                                                             loss_scale=0.1 * unit))(src, tgt, w)
            return res.keys, res
    else:
        kw = {"solver": fit.removeprefix("robust-")}
        if fit.startswith("robust"):
            kw.update(loss="cauchy")

        def run(src, tgt, w, unit):
            res = jq.fit.pose(src, tgt, w, loss_scale=0.1 * unit, **kw) if "loss" in kw else jq.fit.pose(src, tgt, w, **kw)
            return res.quaternion, res

    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    reference, _ = run(f32(src), f32(tgt), f32(w), 1.0)
    cases = [(src, tgt, big * w, 1.0), (src, tgt, 3e38 * w, 1.0), (src, tgt, 1e-37 * w, 1.0)]
    cases.append((5e37 * src, 5e37 * tgt, w, 5e37))  # coordinates up to 1.7e38 > 2^127
    for a, b, weights, unit in cases:
        q, res = run(f32(a), f32(b), f32(weights), unit)
        assert np.all(np.asarray(res.converged)), (fit, unit)
        assert not np.any(np.asarray(res.degenerate))
        assert float(jnp.max(jq.angle_between(q, reference))) < 2e-6, (fit, unit)


def test_a_trajectory_fits_weight_counts_as_repeating_the_observation(x64):
    # Regression: as above (Σ ρ(wᵢ eᵢ) for Σ wᵢ ρ(eᵢ): ~1e-2 rad apart), and weights times 1e-20
    # stopped at the start, keys 0.47 rad off, "converged" (the solver's tests are absolute).
    # float64: without a Newton certificate, float32 keys stop ~1e-4 rad from the optimum.
    n, m = 8, 24
    src, tgt, w, index, ones = _repeated_points(np.random.default_rng(44), n, m)
    tgt = tgt - 0.3  # one rotation observed over time, without the batch's translation: both keys are it
    take = lambda x: np.take_along_axis(x, index[..., None], axis=1)  # noqa: E731
    times = np.tile(np.linspace(0.0, 1.0, m), (n, 1))
    fit = jax.vmap(lambda t, a, b, wt, c: jq.fit.trajectory(jnp.array([0.0, 1.0]), t, a, b, wt, loss="cauchy",
                                                            loss_scale=c))
    c = np.full(n, 0.3)
    weighted = fit(times, src, tgt, w.astype(float), c)
    repeated = fit(np.take_along_axis(times, index, axis=1), take(src), take(tgt), ones, c)
    scaled = fit(times, src, tgt, 1e-20 * w, c)
    far = fit(times, 1e160 * src, 1e160 * tgt, w.astype(float), 1e160 * c)  # squares beyond float64's range
    for res in (weighted, repeated, scaled, far):
        assert np.all(np.asarray(res.converged))
    for res in (repeated, scaled, far):
        assert float(jnp.max(jq.angle_between(weighted.keys, res.keys))) < 1e-8
    assert_close(far.rms / 1e160, weighted.rms, atol=0, rtol=1e-9)


def test_zero_points_and_covariance():
    # Regressions: fit.rotation on (0, 3) points raised IndexError; covariance=True raised
    # ZeroDivisionError.
    for fit in (jq.fit.rotation, jq.fit.pose):
        res = fit(jnp.zeros((0, 3)), jnp.zeros((0, 3)), covariance=True, residuals=True)
        assert bool(res.degenerate) and _finite(res.quaternion) and _finite(res.rms)
        assert np.all(np.isnan(np.asarray(res.covariance))) and res.residuals.shape == (0, 3)
    batch = jq.fit.pose(jnp.zeros((3, 0, 3)), jnp.zeros((3, 0, 3)))
    assert batch.quaternion.shape == (3, 4) and np.all(np.asarray(batch.degenerate))


def test_covariance_is_symmetric_psd_or_nan_where_degenerate(x64):
    # Regression: `inv(JᵀJ)` of a nearly singular normal matrix gave negative variances.
    line = np.outer(np.linspace(-1, 1, 12), [0.3, 0.5, -0.2])
    near = line + 1e-9 * RNG.normal(size=line.shape)  # nearly, not exactly, degenerate
    src = np.stack([SRC, line, near])
    tgt = np.stack([TGT, line + 1.0, near + 1.0])
    for fit in (jq.fit.rotation, jq.fit.pose):
        res = fit(src, tgt, covariance=True)
        cov, degenerate = np.asarray(res.covariance), np.asarray(res.degenerate)
        assert degenerate[1]
        for c, d in zip(cov, degenerate):
            if d:
                assert np.all(np.isnan(c))
                continue
            assert np.array_equal(c, c.T)
            eig = np.linalg.eigvalsh(c)
            assert np.min(eig) >= -1e-12 * np.max(np.abs(eig)), eig


@pytest.mark.parametrize("half", HALF)
def test_half_precision_fits_compute_in_float32(half):
    # Regression: float16 coordinates ~300 overflowed to NaN with converged=True, and every
    # half-precision fit reported degenerate=True.
    src, tgt = 300 * SRC, 300 * TGT
    ref = jq.fit.pose(jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32), scale=True)
    for solver in ("closed", "levenberg-marquardt"):
        res = jq.fit.pose(jnp.asarray(src, half), jnp.asarray(tgt, half), scale=True, solver=solver, covariance=True)
        assert res.quaternion.dtype == half and res.covariance.dtype == half
        assert not bool(res.degenerate)
        # LM's absolute step tolerance (eps^(3/4) of float32) is at the rounding floor of a
        # translation ~90: it may stop unconverged (conservative), but never with a wrong answer
        assert bool(res.converged) or solver != "closed"
        assert _finite(res.quaternion) and _finite(res.rms)
        assert float(jq.angle_between(res.quaternion.astype(jnp.float32), ref.quaternion)) < 2e-2
    robust = jq.fit.rotation(jnp.asarray(src, half), jnp.asarray(tgt, half), loss="huber", loss_scale=3.0)
    assert robust.quaternion.dtype == half and not bool(robust.degenerate) and _finite(robust.quaternion)


# --- item 7: empty and degenerate reductions -------------------------------------------------
def test_mean_of_nothing_is_nan():
    # Regression: the mean of an empty set (or of all-zero weights) was the identity.
    assert np.all(np.isnan(np.asarray(jq.mean(jnp.zeros((0, 4))))))
    assert np.all(np.isnan(np.asarray(jq.mean(jnp.asarray(random_quats(RNG, 5)), jnp.zeros(5)))))
    batch = jq.mean(jnp.asarray(random_quats(RNG, 6).reshape(2, 3, 4)), jnp.asarray([[1.0, 0, 0], [0, 0, 0]]))
    assert _finite(batch[0]) and np.all(np.isnan(np.asarray(batch[1])))
    with pytest.raises(ValueError, match=r"jaxquat\.mean: `weights` must be non-negative"):
        jq.mean(jnp.asarray(random_quats(RNG, 3)), jnp.asarray([1.0, -1.0, 1.0]))
    assert np.all(np.isnan(np.asarray(jax.jit(jq.mean)(jnp.asarray(random_quats(RNG, 3)), jnp.asarray([1.0, -1.0, 1.0])))))


def test_mean_is_scale_invariant_over_the_whole_float32_range():
    qs = random_quats(RNG, 7)
    ref = from_scipy(Rotation.from_quat(qs[:, [1, 2, 3, 0]]).mean())
    scales = np.array([1e-30, 1e-25, 1e-19, 1.0, 1e19, 1e30, 1e36])  # components stay normal numbers
    out = jax.jit(jq.mean)(jnp.asarray(qs * scales[:, None], jnp.float32))  # each key its own scale
    assert_quat_close(out, ref, 1e-5)
    # gradients scale as 1/c wherever they stay well inside the normal range (through frexp and
    # ldexp they were 3e-6 off at 2^±110 and 6 % at 2^120; within ~2^4 of the range's ends the
    # gradient itself nears the smallest normal number and loses digits, as every function's)
    # (own generator: with the module's shared one the data depended on which tests ran first, and
    # at 2^116 some draws put a gradient entry below the smallest normal number, which XLA:CPU
    # flushes to 0 by policy; such entries are left out below, every other one is checked)
    near = jnp.asarray(0.3 * random_quats(np.random.default_rng(8), 7) + [1.0, 0.0, 0.0, 0.0], jnp.float32)
    grad = jax.jit(jax.grad(lambda x: jnp.sum(jq.mean(x) * jnp.array([0.1, 0.7, -0.4, 0.2]))))
    g1 = np.asarray(grad(near))
    tiny = np.finfo(np.float32).tiny
    for k in (-110, -60, 60, 110, 116):  # components stay normal numbers
        c = np.float32(2.0**k)
        normal = np.abs(g1 / np.float64(c)) >= 16 * tiny  # the gradient's own entries stay normal
        assert normal.mean() > 0.75  # (the w entries are small: the keys are near the identity)
        assert_close((np.asarray(grad(near * c)) * c)[normal], g1[normal], 2e-6 * np.abs(g1).max())


def test_mean_weights_mean_the_same_up_to_the_largest_float32():
    # Regression: float32 weights of 3e38 gave NaN (their sum overflowed) and weights of 1e-37 a
    # mean 0.32 rad from SciPy's (the eigen-solver's products flushed to zero), with no flag.
    qs = random_quats(np.random.default_rng(9), 50)
    w = np.random.default_rng(10).uniform(0.5, 1.0, 50)
    ref = from_scipy(Rotation.from_quat(qs[:, [1, 2, 3, 0]]).mean(weights=w))
    big = float(np.finfo(np.float32).max)
    for c in (1.0, 1e-37, 1e-20, 1e20, 3e38, big / w.max()):
        out = jax.jit(jq.mean)(jnp.asarray(qs, jnp.float32), jnp.asarray(c * w, jnp.float32))
        assert_quat_close(out, ref, 2e-5)
    # the derivative in the weights does not change with their scale where it stays normal
    grad = jax.jit(jax.grad(lambda w: jnp.sum(jq.mean(jnp.asarray(qs, jnp.float32), w) * jnp.array([0.1, 0.7, -0.4, 0.2]))))
    g1 = np.asarray(grad(jnp.asarray(w, jnp.float32)))
    for k in (-120, -60, 60):
        c = np.float32(2.0**k)
        assert_close(np.asarray(grad(jnp.asarray(w * c, jnp.float32))) * c, g1, 1e-5 * np.abs(g1).max())


# --- item 6: interpolation --------------------------------------------------------------------
KT = np.array([0.0, 1.0, 2.5, 3.0])
KQ = np.asarray(jq.multiply(jq.from_axis_angle(jnp.array([0.2, 1.0, -0.4]), jnp.asarray([0.0, 0.8, 1.5, 2.4])),
                            jnp.asarray(Q_TRUE)))
QUERY = np.array([0.3, 1.7, 2.9])


@pytest.mark.parametrize("times", [[0.0, 2.5, 1.0, 3.0], [0.0, 1.0, 1.0, 3.0], [0.0, np.nan, 2.5, 3.0]])
def test_unsorted_key_times_raise_when_concrete_and_are_nan_under_jit(times):
    # Regression: interpolate(unsorted times, ...) returned wrong angles without an error.
    times = np.asarray(times)
    for method in ("slerp", "squad", "spline"):
        with pytest.raises(ValueError, match=r"jaxquat\.interpolate: `times` must be strictly increasing"):
            jq.interpolate(times, KQ, QUERY, method=method)
        traced = jax.jit(lambda t, m=method: jq.interpolate(t, KQ, QUERY, method=m))(times)
        assert np.all(np.isnan(np.asarray(traced)))
    for fn in (jq.angular_velocity, jq.angular_acceleration):
        with pytest.raises(ValueError, match=rf"jaxquat\.{fn.__name__}: `times` must be strictly increasing"):
            fn(times, KQ, QUERY)
        assert np.all(np.isnan(np.asarray(jax.jit(lambda t, f=fn: f(t, KQ, QUERY))(times))))


def test_spline_with_two_keys_and_in_half_precision():
    # Regression: method="spline" raised IndexError for K = 2 (documented as supported). With two
    # keys the natural cubic spline is the straight line: the normalised lerp of the keys.
    a, b = KQ[0], KQ[1]
    u = np.array([0.0, 0.25, 0.5, 1.0])
    lerp = (1 - u)[:, None] * a + u[:, None] * b
    out = jq.interpolate(jnp.asarray([0.0, 2.0]), jnp.asarray(KQ[:2]), jnp.asarray(2 * u), method="spline")
    assert_quat_close(out, lerp / np.linalg.norm(lerp, axis=1, keepdims=True), 1e-6)
    ref = np.asarray(jq.interpolate(jnp.asarray(KT), jnp.asarray(KQ), jnp.asarray(QUERY), method="spline"))
    for half in HALF:
        out = jq.interpolate(jnp.asarray(KT, half), jnp.asarray(KQ, half), jnp.asarray(QUERY, half), method="spline")
        assert out.dtype == half
        assert_quat_close(np.asarray(out, np.float32), ref, 3e-2)


def test_squad_and_spline_of_non_unit_keys_equal_those_of_the_unit_keys():
    scaled = KQ * np.array([1e-3, 2.0, 0.5, 1e3])[:, None]
    for method in ("squad", "spline", "slerp"):
        a = jq.interpolate(KT, jnp.asarray(scaled, jnp.float32), QUERY, method=method)
        b = jq.interpolate(KT, jnp.asarray(KQ, jnp.float32), QUERY, method=method)
        assert_quat_close(a, b, 2e-6)


@pytest.mark.parametrize("bad", [np.nan, 0.0])
def test_a_nan_or_zero_key_gives_nan_where_it_is_used(bad):
    keys = KQ.copy()
    keys[2] = bad
    q = np.array([0.5, 1.7, 2.7])  # segments 0 (keys 0, 1), 1 (keys 1, 2), 2 (keys 2, 3)
    slerp = np.asarray(jq.interpolate(KT, keys, q))
    assert _finite(slerp[0]) and np.all(np.isnan(slerp[1:]))
    for method in ("squad", "spline"):
        out = np.asarray(jq.interpolate(KT, keys, q, method=method))
        assert np.all(np.isnan(out[1:])), method


def test_trajectory_fit_flags_keys_the_observations_do_not_determine():
    # Regression: all-zero observations gave identity keys, converged=True, and nothing said that
    # any other keys fitted them as well. `degenerate` is checked here against the data: where it
    # is set, other keys fit exactly as well (the residuals do not change).
    key_times = jnp.asarray([0.0, 1.0, 2.0])
    keys = jq.random(jax.random.key(1), (3,))
    src = jnp.asarray(RNG.normal(size=(60, 3)), jnp.float32)

    def fit(times, src, **kw):
        times = jnp.asarray(times, jnp.float32)
        tgt = jq.rotate(jq.interpolate(key_times, keys, times), src)
        res = jax.jit(functools.partial(jq.fit.trajectory, **kw))(key_times, times, src, tgt)
        rotated = jq.rotate(jq.interpolate(key_times, res.keys, times), src)
        return res, lambda other: float(jnp.max(jnp.abs(jq.rotate(jq.interpolate(key_times, other, times), src)
                                                        - rotated)))

    res, _ = fit(np.linspace(0.0, 2.0, 60), src)
    assert bool(res.converged) and not bool(res.degenerate)
    assert float(jnp.max(jq.angle_between(res.keys, keys))) < 1e-5
    # no observation after t = 0.9: the last key is free (any key there fits as well) ...
    res, moved = fit(np.linspace(0.0, 0.9, 60), src)
    assert bool(res.degenerate)
    assert moved(res.keys.at[2].set(jq.identity())) < 1e-5
    # ... unless the smoothness term determines it
    res, _ = fit(np.linspace(0.0, 0.9, 60), src, smoothness=1.0)
    assert bool(res.converged) and not bool(res.degenerate)
    # every source vector along one axis: each key turns freely about it
    axis = jnp.asarray([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    res, moved = fit(np.linspace(0.0, 2.0, 60), jnp.tile(axis, (60, 1)))
    assert bool(res.degenerate)
    assert moved(jq.multiply(res.keys, jq.from_axis_angle(axis, 0.7))) < 1e-5
    res, _ = fit(np.linspace(0.0, 2.0, 60), jnp.zeros((60, 3)))
    assert bool(res.degenerate)
    # a NaN observation: no answer (NaN for the keys it reaches) and nothing said about degeneracy
    res, _ = fit(np.linspace(0.0, 2.0, 60), src.at[3, 0].set(jnp.nan))
    assert not bool(res.converged) and not bool(res.degenerate)
    assert np.isnan(float(res.rms)) and np.all(np.isnan(np.asarray(res.keys[:2])))


@pytest.mark.parametrize("method, loss, keys", [("slerp", None, 2), ("spline", "cauchy", 3)])
def test_a_trajectory_fit_started_at_a_saddle_is_not_converged(dtype, method, loss, keys):
    # Regression: keys started 180° off about a principal axis of their observations sit at a
    # stationary point that is no minimum (Wahba's saddles and maximum); the Gauss–Newton
    # certificate (JᵀJ is never indefinite) reported converged=True there, rms 4 on exact data.
    # (A given start takes the curvature test; the default one, each key's closed-form fit, skips it.)
    # Observations at the key times only: each key is the interpolant there, so the problem splits
    # into one Wahba problem per key, whose stationary points are known.
    axes = np.diag([1.0, 2.0, 3.0])  # the points' second moment is diagonal, distinct entries
    src = np.tile(np.concatenate([axes, -axes]), (keys, 1))
    key_times = jnp.arange(keys, dtype=dtype)
    times = jnp.asarray(np.repeat(np.arange(keys), 6), dtype)
    truth = jq.from_axis_angle(jnp.asarray([0.3, -0.5, 0.8], dtype), jnp.asarray(0.7, dtype))
    tgt = jq.rotate(truth, jnp.asarray(src, dtype))
    fit = jax.jit(functools.partial(jq.fit.trajectory, method=method, loss=loss))
    good = fit(key_times, times, src, tgt)
    assert bool(good.converged) and float(jnp.max(jq.angle_between(good.keys, truth))) < 1e-5
    # a given start 0.4 rad off: the curvature test passes at the minimum it reaches
    near = jq.multiply(truth, jq.from_axis_angle(jnp.asarray([0.2, 0.1, -0.3], dtype), jnp.asarray(0.4, dtype)))
    good = fit(key_times, times, src, tgt, init=jnp.tile(near, (keys, 1)))
    assert bool(good.converged) and float(jnp.max(jq.angle_between(good.keys, truth))) < 1e-5
    for axis in np.eye(3):
        flipped = jq.multiply(truth, jq.from_axis_angle(jnp.asarray(axis, dtype), jnp.asarray(np.pi, dtype)))
        res = fit(key_times, times, src, tgt, init=jnp.tile(flipped, (keys, 1)))
        assert float(res.rms) > 1.0, axis  # the solver stayed at the stationary point: not the optimum (rms 0) ...
        assert not bool(res.converged), axis  # ... and says so


def test_trajectory_fit_unsorted_keys_and_shape_errors():
    # Regressions: fit.trajectory reported converged=True on unsorted key times; zero
    # observations raised IndexError; a length mismatch named fit.rotation and internal shapes.
    times = np.linspace(0.0, 3.0, 20)
    src = RNG.normal(size=(20, 3))
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.trajectory: `key_times` must be strictly increasing"):
        jq.fit.trajectory(np.array([0.0, 2.0, 1.0]), times, src, src)
    res = jax.jit(jq.fit.trajectory)(jnp.asarray([0.0, 2.0, 1.0]), times, src, src)
    assert not bool(res.converged) and np.all(np.isnan(np.asarray(res.keys)))
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.trajectory: `times` must have shape \(N,\) with N >= 1 observations, got shape \(0,\)"):
        jq.fit.trajectory(np.array([0.0, 1.0]), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.trajectory: `target` must have shape \(20, 3\) to match `times` \(20,\), got shape \(19, 3\)"):
        jq.fit.trajectory(np.array([0.0, 3.0]), times, src, src[:-1])
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.trajectory: `init` must have shape \(2, 4\)"):
        jq.fit.trajectory(np.array([0.0, 3.0]), times, src, src, init=np.ones((3, 4)))
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.trajectory: `weights` must be non-negative"):
        jq.fit.trajectory(np.array([0.0, 3.0]), times, src, src, -np.ones(20))


# --- hypothesis: hostile data with property oracles -----------------------------------------
DTYPES = ["float32", "float64", "float16", "bfloat16"]


@st.composite
def hostile_fits(draw):
    """A fit problem at a random scale, with zero-weight padding rows of NaN/inf/garbage."""
    dtype = draw(st.sampled_from(DTYPES))
    lo, hi = {"float32": (-6, 6), "float64": (-12, 12), "float16": (-1, 2), "bfloat16": (-1, 2)}[dtype]
    exponent = draw(st.integers(lo, hi))
    fill = draw(st.sampled_from([np.nan, np.inf, -np.inf, 1e30, 0.0]))
    rows = draw(st.lists(st.integers(0, 11), min_size=4, max_size=4))  # where the padding goes
    return dtype, 10.0**exponent, fill, rows


def _pad(x, rows, fill):
    out = np.array(x, np.float64)
    out[rows] = fill
    return out


_FITS = {}


def _fit_fn(kind, dtype):
    key = (kind, dtype)
    if key not in _FITS:
        _FITS[key] = jax.jit(lambda a, b, w: getattr(jq.fit, kind)(a, b, w))
    return _FITS[key]


@settings(max_examples=examples(20))
@given(hostile_fits(), st.sampled_from(["rotation", "pose"]))
def test_property_padded_equals_dropped_at_any_scale(case, kind):
    dtype, s, fill, rows = case
    with jax.enable_x64(dtype == "float64"):
        keep = np.setdiff1d(np.arange(12), rows)
        w = np.ones(12)
        w[rows] = 0.0
        src, tgt = s * SRC, s * (TGT if kind == "pose" else TGT - [0.3, -0.2, 0.1])
        padded = _fit_fn(kind, dtype)(*(jnp.asarray(x, dtype) for x in (_pad(src, rows, fill), _pad(tgt, rows, fill), w)))
        dropped = getattr(jq.fit, kind)(jnp.asarray(src[keep], dtype), jnp.asarray(tgt[keep], dtype))
        unscaled = getattr(jq.fit, kind)(jnp.asarray(SRC[keep], dtype), jnp.asarray((tgt / s)[keep], dtype))
        assert padded.quaternion.dtype == dtype
        tol = {"float32": 1e-5, "float64": 1e-11, "float16": 1e-2, "bfloat16": 1e-2}[dtype]
        assert bool(padded.converged) and not bool(padded.degenerate)
        assert_quat_close(np.asarray(padded.quaternion, np.float64), np.asarray(dropped.quaternion, np.float64), tol)
        assert_quat_close(np.asarray(padded.quaternion, np.float64), np.asarray(unscaled.quaternion, np.float64),
                          20 * tol)  # scale equivariance: the rotation does not depend on units
        assert_close(np.asarray(padded.rms, np.float64) / s, np.asarray(unscaled.rms, np.float64), 0.0, 200 * tol)


@settings(max_examples=examples(15))
@given(st.sampled_from(DTYPES), st.integers(0, 11), st.sampled_from([np.nan, np.inf]))
def test_property_nan_data_is_never_converged(dtype, row, fill):
    with jax.enable_x64(dtype == "float64"):
        src = _pad(SRC, [row], fill)
        res = _fit_fn("pose", dtype)(jnp.asarray(src, dtype), jnp.asarray(TGT, dtype), jnp.ones(12, dtype))
        if not _finite(res.quaternion) or not _finite(res.rms):
            assert not bool(res.converged)
        assert not bool(res.converged) or _finite(res.quaternion)


@settings(max_examples=examples(20))
@given(st.sampled_from(["float32", "float64", "float16"]), st.lists(st.floats(-40, 40), min_size=5, max_size=5),
       st.lists(st.integers(0, 4), min_size=2, max_size=2), st.sampled_from([np.nan, np.inf, 0.0]))
def test_property_mean_padded_equals_dropped_and_is_scale_invariant(dtype, exponents, rows, fill):
    with jax.enable_x64(dtype == "float64"):
        qs = np.asarray(jq.multiply(jq.from_axis_angle(jnp.asarray(RNG.normal(size=(5, 3))), 0.4), jnp.asarray(Q_TRUE)))
        info = jnp.finfo(dtype)
        lo, hi = np.log10(float(info.tiny)) + 2, np.log10(float(info.max)) - 2
        scale = 10.0 ** np.clip(np.asarray(exponents), lo, hi)
        w = np.ones(5)
        w[rows] = 0.0
        padded = _pad(qs * scale[:, None], rows, fill)
        keep = np.setdiff1d(np.arange(5), rows)
        out = jq.mean(jnp.asarray(padded, dtype), jnp.asarray(w, dtype))
        ref = from_scipy(Rotation.from_quat(qs[keep][:, [1, 2, 3, 0]]).mean())
        assert out.dtype == dtype
        assert_quat_close(np.asarray(out, np.float64), ref, 2e-2 if dtype == "float16" else 1e-5)


@functools.cache
def _interpolation_fn(method):
    # one compiled program per method, not per example (a fresh jit per example compiled 20 times)
    return jax.jit(lambda t: (jq.interpolate(t, KQ, QUERY, method=method), jq.angular_velocity(t, KQ, QUERY, method=method)))


@settings(max_examples=examples(20))
@given(st.lists(st.floats(0.05, 2.0), min_size=4, max_size=4), st.permutations(range(4)),
       st.sampled_from(["slerp", "squad", "spline"]))
def test_property_interpolation_is_nan_or_raises_for_unsorted_times(gaps, order, method):
    times = np.cumsum(gaps)[list(order)]
    out, omega = _interpolation_fn(method)(jnp.asarray(times, jnp.float32))
    if list(order) == sorted(order):
        assert _finite(out) and _finite(omega)
        assert_quat_close(out, jq.interpolate(times, KQ, QUERY, method=method), 1e-6)
    else:
        assert np.all(np.isnan(np.asarray(out))) and np.all(np.isnan(np.asarray(omega)))
        with pytest.raises(ValueError, match="strictly increasing"):
            jq.interpolate(times, KQ, QUERY, method=method)


@settings(max_examples=examples(8))
@given(st.sampled_from(["float32", "float16"]), st.lists(st.integers(0, 29), min_size=3, max_size=3),
       st.sampled_from([np.nan, np.inf]), st.booleans())
def test_property_trajectory_ignores_padding_and_unsorted_keys_are_nan(dtype, rows, fill, shuffle_keys):
    times = np.linspace(0.0, 2.0, 30)
    key_times = np.array([0.0, 1.0, 2.0])
    src = RNG.normal(size=(30, 3))
    truth = jq.interpolate(key_times, KQ[:3], times)
    tgt = np.asarray(jq.rotate(truth, jnp.asarray(src, jnp.float32)), np.float64)
    w = np.ones(30)
    w[rows] = 0.0
    kt = key_times[[0, 2, 1]] if shuffle_keys else key_times
    args = [jnp.asarray(x, dtype) for x in (kt, _pad(times, rows, fill), _pad(src, rows, fill), _pad(tgt, rows, fill), w)]
    res = _trajectory(dtype)(*args)
    if shuffle_keys:
        assert not bool(res.converged) and np.all(np.isnan(np.asarray(res.keys, np.float32)))
        return
    assert res.keys.dtype == dtype and bool(res.converged)
    assert float(jnp.max(jq.angle_between(res.keys.astype(jnp.float32), jnp.asarray(KQ[:3], jnp.float32)))) < (
        1e-3 if dtype == "float32" else 3e-2)


_TRAJ = {}


def _trajectory(dtype):
    if dtype not in _TRAJ:
        _TRAJ[dtype] = jax.jit(jq.fit.trajectory)
    return _TRAJ[dtype]


def _trajectory_with_outliers():
    rng = np.random.default_rng(9)
    steps = Rotation.from_rotvec(0.4 * rng.normal(size=(5, 3)))
    keys = [Rotation.identity()]
    for step in steps:
        keys.append(step * keys[-1])
    key_times, times = np.linspace(0.0, 5.0, 6), np.sort(rng.uniform(0, 5, 300))
    source = rng.normal(size=(300, 3))
    true = jq.interpolate(jnp.asarray(key_times, jnp.float32),
                          jnp.asarray(np.roll(Rotation.concatenate(keys).as_quat(), 1, axis=-1), jnp.float32),
                          jnp.asarray(times, jnp.float32))
    target = np.asarray(jq.rotate(true, jnp.asarray(source, jnp.float32)), np.float64)
    target = target + 0.05 * rng.normal(size=(300, 3))
    target[::10] += 2 * rng.normal(size=(30, 3))  # gross outliers
    return key_times, times, source, target


@pytest.mark.parametrize("loss", [None, "cauchy"])
def test_float32_trajectory_fits_end_at_the_optimum_with_or_without_x64(loss):
    # Regressions: float32 keys stopped up to 2.8e-6 rad (least squares) and 2.5e-5 rad (Cauchy)
    # from the optimum, "converged" (Levenberg–Marquardt's absolute tests); now Gauss–Newton steps
    # polish and certify them. And float32 data with x64 on raised "Vector and operator structures
    # do not match" (optimistix's damping in float64): they are now solved in float64.
    problem = _trajectory_with_outliers()
    fit = functools.partial(jq.fit.trajectory, loss=loss, loss_scale=0.1, smoothness=1e-3)
    f32 = lambda: fit(*(jnp.asarray(x, jnp.float32) for x in problem))  # noqa: E731
    with jax.enable_x64(True):
        best = fit(*problem, rtol=1e-14, atol=1e-14, max_steps=1000)  # the oracle: run to 1e-14
        wide = f32()
        assert bool(best.converged) and bool(wide.converged) and wide.keys.dtype == jnp.float32
        best, wide = np.asarray(best.keys), np.asarray(wide.keys, np.float64)
    narrow = f32()
    assert bool(narrow.converged) and narrow.keys.dtype == jnp.float32
    scalar_last = lambda x: Rotation.from_quat(np.roll(x, -1, axis=-1))  # noqa: E731
    for keys, tol in ((np.asarray(narrow.keys, np.float64), 1.5e-6), (wide, 1e-6)):
        err = (scalar_last(best).inv() * scalar_last(keys)).magnitude()
        assert err.max() < tol, err
