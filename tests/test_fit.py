"""jaxquat.fit: closed form against SciPy and a hand-written Umeyama, iterative solvers, robust
losses, degeneracy, gradients through the fit, covariance, batching, real data."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, from_scipy, random_quats
from tum import load_tum

ITERATIVE = ["levenberg-marquardt", "gauss-newton", "dogleg", "bfgs",
             "jaxopt-gauss-newton", "jaxopt-levenberg-marquardt", "jaxopt-lbfgs"]


def _problem(rng, b=(), m=40, noise=0.0, scale=1.0, translation=(0.0, 0.0, 0.0)):
    src = rng.normal(size=b + (m, 3))
    q = random_quats(rng, int(np.prod(b)) or 1).reshape(b + (4,))
    r = [Rotation.from_quat(qq[[1, 2, 3, 0]]) for qq in q.reshape(-1, 4)]
    tgt = np.stack([scale * ri.apply(s) for ri, s in zip(r, src.reshape(-1, m, 3))]).reshape(src.shape)
    tgt = tgt + np.asarray(translation) + noise * rng.normal(size=src.shape)
    return src, tgt, q


def umeyama(src, tgt, w, with_scale):
    """Hand-written weighted Umeyama (SVD) in float64 NumPy: the independent oracle."""
    w = w / w.sum()
    mu_a, mu_b = w @ src, w @ tgt
    a, b = src - mu_a, tgt - mu_b
    cov = (w[:, None] * b).T @ a
    u, d, vt = np.linalg.svd(cov)
    s_fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ s_fix @ vt
    s = np.trace(np.diag(d) @ s_fix) / np.sum(w * np.sum(a * a, axis=1)) if with_scale else 1.0
    return r, mu_b - s * r @ mu_a, s


def test_rotation_matches_scipy_align_vectors(dtype):
    rng = np.random.default_rng(0)
    src, tgt, _ = _problem(rng, m=30, noise=0.05)
    w = rng.random(30)
    res = jq.fit.rotation(jnp.asarray(src, dtype), jnp.asarray(tgt, dtype), jnp.asarray(w, dtype))
    ref, _ = Rotation.align_vectors(tgt, src, weights=w)
    assert res.quaternion.dtype == dtype
    assert_quat_close(res.quaternion, from_scipy(ref), 1e-5 if dtype == jnp.float32 else 1e-12)
    assert bool(res.converged) and not bool(res.degenerate)
    assert_close(res.translation, np.zeros(3), 0.0)
    assert_close(res.scale, 1.0, 0.0)


@pytest.mark.parametrize("with_scale", [False, True])
def test_pose_matches_hand_written_umeyama_on_tum_positions(x64, with_scale):
    _, pos, _ = load_tum()
    rng = np.random.default_rng(1)
    q_true = random_quats(rng, 1)[0]
    tgt = (1.7 if with_scale else 1.0) * Rotation.from_quat(q_true[[1, 2, 3, 0]]).apply(pos) + [0.4, -2.0, 1.1]
    tgt = tgt + 0.002 * rng.normal(size=tgt.shape)
    w = rng.random(len(pos))
    res = jq.fit.pose(jnp.asarray(pos), jnp.asarray(tgt), jnp.asarray(w), scale=with_scale)
    r, t, s = umeyama(pos, tgt, w, with_scale)
    assert_close(jq.to_matrix(res.quaternion), r, 1e-9)
    assert_close(res.translation, t, 1e-9)
    assert_close(res.scale, s, 1e-9)
    assert float(jq.angle_between(res.quaternion, q_true)) < 1e-3


@pytest.mark.parametrize("solver", ITERATIVE)
def test_iterative_solvers_agree_with_closed_form(x64, solver):
    rng = np.random.default_rng(2)
    src, tgt, _ = _problem(rng, b=(4,), m=25, scale=1.3, translation=(1.0, -1.0, 0.5))
    tgt[2:] += 0.05 * rng.normal(size=tgt[2:].shape)  # two noise-free problems, two noisy ones
    closed = jq.fit.pose(src, tgt, scale=True)
    # the closed-form start, and a start 60° away from it
    start = jq.multiply(jq.from_axis_angle(jnp.array([1.0, 1.0, 0.0]), jnp.array([0.0, 0.0, 1.0, 1.0])), closed.quaternion)
    it = jq.fit.pose(src, tgt, scale=True, solver=solver, init=start, max_steps=200)
    # On the noisy problems a solver can stall at the rounding floor of its objective without
    # meeting its own stopping test; `converged` must be True at least on the noise-free ones.
    assert np.all(np.asarray(it.converged)[:2])
    # Least squares iterate on 9 residuals from the moments and end with one Newton step on
    # the exact objective (measured, jax 0.10.2 / optimistix 0.1.0: LM alone reaches 4e-16 rad
    # here, Dogleg alone 1.1e-10 and BFGS 6e-10 on one noisy problem, every solver 5e-16 with
    # the step). Before, per-point residuals under vmap stalled LM at 8.5e-10 rad.
    assert float(jnp.max(jq.angle_between(it.quaternion, closed.quaternion))) < 1e-10
    assert_close(it.translation, closed.translation, 1e-10)
    assert_close(it.scale, closed.scale, 1e-10)


def test_zero_weights_drop_points_so_batches_can_be_padded(dtype):
    rng = np.random.default_rng(3)
    src, tgt, _ = _problem(rng, m=20, noise=0.01)
    pad_src = np.concatenate([src, 100 * rng.normal(size=(5, 3))])
    pad_tgt = np.concatenate([tgt, 100 * rng.normal(size=(5, 3))])
    w = np.r_[np.ones(20), np.zeros(5)]
    a = jq.fit.pose(jnp.asarray(pad_src, dtype), jnp.asarray(pad_tgt, dtype), jnp.asarray(w, dtype))
    b = jq.fit.pose(jnp.asarray(src, dtype), jnp.asarray(tgt, dtype))
    tol = 1e-5 if dtype == jnp.float32 else 1e-12
    assert_quat_close(a.quaternion, b.quaternion, tol)
    assert_close(a.translation, b.translation, 10 * tol)
    assert_close(a.rms, b.rms, 10 * tol)


def test_degenerate_data_are_flagged_and_finite(x64):
    line = np.outer(np.linspace(-1, 1, 10), [0.3, 0.5, -0.2])
    q = jq.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), 0.7)
    tgt = jq.rotate(q, line)
    for res in (jq.fit.pose(line, tgt), jq.fit.pose(line + 1.0, tgt + 2.0, scale=True),
                jq.fit.rotation(line, tgt), jq.fit.rotation(line, tgt, solver="levenberg-marquardt")):
        assert bool(res.degenerate)
        for x in (res.quaternion, res.translation, res.scale, res.rms):
            assert np.all(np.isfinite(np.asarray(x)))
    # all weights zero
    res = jq.fit.pose(line, tgt, jnp.zeros(10))
    assert bool(res.degenerate) and np.all(np.isfinite(np.asarray(res.quaternion)))
    # a rotation from two non-parallel vectors is determined; a plane of points too
    assert not bool(jq.fit.rotation(np.eye(3)[:2], np.asarray(jq.rotate(q, np.eye(3)[:2]))).degenerate)
    plane = np.random.default_rng(0).normal(size=(10, 3)) * [1, 1, 0]
    assert not bool(jq.fit.pose(plane, np.asarray(jq.rotate(q, plane))).degenerate)


def test_coplanar_noisy_data_give_rotations_never_reflections(x64):
    rng = np.random.default_rng(4)
    src = rng.normal(size=(200, 6, 3)) * [1, 1, 0]
    tgt = src * [1, 1, -1] + 0.05 * rng.normal(size=src.shape)  # a reflection plus noise
    q = jq.fit.pose(src, tgt).quaternion
    det = np.linalg.det(np.asarray(jq.to_matrix(q)))
    assert_close(det, np.ones(200), 1e-12)


@pytest.mark.parametrize("loss", ["huber", "cauchy", "geman-mcclure"])
def test_robust_fit_recovers_rotation_with_30_percent_outliers(x64, loss):
    rng = np.random.default_rng(5)
    b, m, sigma = 50, 40, 0.01
    src, tgt, q_true = _problem(rng, b=(b,), m=m, noise=sigma, translation=(0.5, 0.2, -0.3))
    outlier = rng.random((b, m)) < 0.3
    tgt = np.where(outlier[..., None], tgt + rng.normal(size=tgt.shape) * 3.0, tgt)
    plain = jq.fit.pose(src, tgt)
    inliers = jq.fit.pose(src, tgt, (~outlier).astype(float))  # the oracle that knows the outliers
    robust = jq.fit.pose(src, tgt, loss=loss, loss_scale=3 * sigma, irls_steps=20)
    err = lambda r: np.asarray(jq.angle_between(r.quaternion, q_true))  # noqa: E731
    assert np.median(err(plain)) > 20 * np.median(err(inliers))  # outliers ruin the plain fit
    if loss == "huber":  # convex: it bounds the outliers' pull but does not reject them
        assert np.median(err(robust)) < 0.2 * np.median(err(plain))
        return
    assert np.median(err(robust)) < 1.5 * np.median(err(inliers))  # redescending: within the noise
    assert np.max(np.asarray(jq.angle_between(robust.quaternion, inliers.quaternion))) < 5e-3
    if loss == "cauchy":  # robust residuals in an iterative solver, started from the IRLS fit
        it = jq.fit.pose(src, tgt, loss=loss, loss_scale=3 * sigma, irls_steps=20, solver="levenberg-marquardt")
        assert np.median(err(it)) < 1.5 * np.median(err(inliers))


def _grad_problem():
    rng = np.random.default_rng(6)
    src, tgt, _ = _problem(rng, m=12, noise=0.05, scale=1.2, translation=(0.3, 0.1, 0.2))
    return jnp.asarray(src), jnp.asarray(tgt), jnp.asarray(rng.random(12) + 0.5)


def _fit_outputs(solver, scale=True):
    def f(src, tgt, w):
        r = jq.fit.pose(src, tgt, w, scale=scale, solver=solver)
        return jnp.concatenate([r.quaternion, r.translation, r.scale[None]])

    return f


def test_closed_form_gradients_match_finite_differences(x64):
    check_grads(jax.jit(_fit_outputs("closed")), _grad_problem(), order=2, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-6)


def test_gradient_finite_and_correct_for_isotropic_cube(x64):
    cube = jnp.asarray(np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float))
    q = jq.from_axis_angle(jnp.array([0.2, 0.3, 0.9]), 0.8)
    tgt = jq.rotate(q, cube)
    f = jax.jit(lambda t: jq.fit.rotation(cube, t).quaternion)
    jac = jax.jacfwd(f)(tgt)
    assert np.all(np.isfinite(np.asarray(jac)))
    check_grads(f, (tgt,), order=2, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("solver", ["levenberg-marquardt", "jaxopt-gauss-newton"])
def test_implicit_gradients_of_iterative_fit_equal_closed_form_under_vmap(x64, solver):
    src, tgt, w = _grad_problem()
    batch = lambda x: jnp.stack([x, 1.01 * x])  # noqa: E731
    if solver == "levenberg-marquardt":  # optimistix's ImplicitAdjoint under vmap
        closed = jax.vmap(jax.jacrev(_fit_outputs("closed"), argnums=(0, 1, 2)))(batch(src), batch(tgt), batch(w))
        it = jax.vmap(jax.jacrev(_fit_outputs(solver), argnums=(0, 1, 2)))(batch(src), batch(tgt), batch(w))
    else:  # jaxopt's implicit differentiation, one problem (its vmap compile alone took 100 s)
        closed = jax.jacrev(_fit_outputs("closed"), argnums=(0, 1, 2))(src, tgt, w)
        it = jax.jit(jax.jacrev(_fit_outputs(solver), argnums=(0, 1, 2)))(src, tgt, w)
    for a, b in zip(jax.tree_util.tree_leaves(it), jax.tree_util.tree_leaves(closed)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-7, rtol=1e-6)


def test_iterative_gradients_on_noise_free_padded_isotropic_data_equal_closed_form(x64):
    # The iterative fits differentiate by one Newton step on the moments (no factorisation): on
    # noise-free data (a rank-deficient joint scatter), with zero-weight padding and an isotropic
    # cloud (repeated scatter eigenvalues) both modes must be finite and equal the closed form's
    # (itself checked against finite differences above).
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    src = jnp.asarray(np.concatenate([cube, [[5.0, -3.0, 2.0], [0.0, 0.0, 0.0]]]))
    w = jnp.asarray(np.r_[np.ones(8), 0.0, 0.0])
    q = jq.from_axis_angle(jnp.array([0.2, 0.3, 0.9]), 0.8)
    tgt = 1.5 * jq.rotate(q, src) + jnp.array([[0.3, -0.2, 1.0]])
    for kind, opts in (("rotation", {}), ("pose", {"scale": True})):
        fit = getattr(jq.fit, kind)
        out = lambda t, solver: jnp.concatenate([(r := fit(src, t, w, solver=solver, **opts)).quaternion,  # noqa: E731
                                                 r.translation, r.scale[None]])
        closed = jax.jacfwd(lambda t: out(t, "closed"))(tgt)
        for jac in (jax.jacfwd, jax.jacrev):
            got = jac(lambda t: out(t, "levenberg-marquardt"))(tgt)
            assert np.all(np.isfinite(np.asarray(got))), (kind, jac)
            np.testing.assert_allclose(np.asarray(got), np.asarray(closed), atol=1e-9, err_msg=f"{kind} {jac.__name__}")


def test_iterative_fit_from_the_closed_form_takes_one_solve_of_few_steps(x64):
    # Regression: from the closed form (the optimum) the trust-region solvers rejected
    # rounding-level steps until max_steps on some problems, and under vmap every problem then ran
    # 100 steps; the start was also solved twice (a restart). Now one solve, which confirms the
    # stationary start at once.
    rng = np.random.default_rng(11)
    src, tgt, _ = _problem(rng, b=(64,), m=30, noise=0.3, scale=1.3)
    for solver in ("levenberg-marquardt", "dogleg"):
        res = jq.fit.pose(src, tgt, solver=solver)
        assert np.all(np.asarray(res.converged))
        assert int(np.max(np.asarray(res.steps))) <= 2, (solver, np.asarray(res.steps))


def test_trust_region_solvers_do_not_stall_at_the_rounding_floor_of_the_loss(x64):
    # Regression: from a start 0.5 rad off, Levenberg–Marquardt and Dogleg reached the optimum
    # in ~5 steps and then rejected noise-level steps (their loss cannot resolve steps below
    # ~3e-11 rad) until the trust region fell below atol: up to 52 steps per problem at
    # 10⁴ × 100, and under vmap the whole batch waited. Now 8 (LM) and 5 (Dogleg) on every problem.
    rng = np.random.default_rng(12)
    src, tgt, _ = _problem(rng, b=(512,), m=100, noise=0.01, translation=(1.0, 2.0, 3.0))
    closed = jq.fit.pose(src, tgt)
    start = jq.multiply(jq.from_axis_angle(jnp.array([1.0, 1.0, 0.0]), 0.5), closed.quaternion)
    for solver in ("levenberg-marquardt", "dogleg"):
        res = jq.fit.pose(src, tgt, solver=solver, init=start)
        assert np.all(np.asarray(res.converged))
        assert int(np.max(np.asarray(res.steps))) <= 10, (solver, np.bincount(np.asarray(res.steps)))
        assert float(jnp.max(jq.angle_between(res.quaternion, closed.quaternion))) < 1e-10


def test_float32_fit_from_the_closed_form_is_recognised_as_stationary():
    # Regression: the stationarity test compared the gradient with atol, but the gradient's
    # rounding grows with the number and spread of the points (3-30x atol in float32), so the
    # float32 solvers ran 2 steps (13 on some problems) from the optimum; the Newton step is 1e-7 rad.
    rng = np.random.default_rng(13)
    src, tgt, _ = _problem(rng, b=(256,), m=1000, noise=0.01)
    res = jq.fit.pose(jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32), solver="levenberg-marquardt")
    assert np.all(np.asarray(res.converged)) and int(np.max(np.asarray(res.steps))) == 1


def test_unconverged_iterative_fit_is_reported(x64):
    src, tgt, w = _grad_problem()
    start = jq.from_axis_angle(jnp.array([1.0, 0.0, 0.0]), 2.5)
    res = jq.fit.pose(src, tgt, w, solver="gauss-newton", init=start, max_steps=2)
    assert not bool(res.converged)
    assert int(res.steps) == 2  # one solve from `init` (no re-centred second solve: the Newton polish ends it)


def test_throw_raises_on_degenerate(x64):
    line = np.outer(np.linspace(-1, 1, 10), [0.3, 0.5, -0.2])
    with pytest.raises(Exception, match="degenerate"):
        jq.fit.pose(line, line, throw=True).quaternion.block_until_ready()


@pytest.mark.parametrize("kind", ["rotation", "pose"])
def test_covariance_matches_spread_of_resampled_fits(x64, kind):
    rng = np.random.default_rng(7)
    m, sigma, trials = 30, 0.02, 3000
    src = rng.normal(size=(m, 3)) * [1.0, 0.6, 0.3]
    q_true = random_quats(rng, 1)[0]
    clean = Rotation.from_quat(q_true[[1, 2, 3, 0]]).apply(src) + (0.3 if kind == "pose" else 0.0)
    tgt = clean + sigma * rng.normal(size=(trials, m, 3))
    fit = getattr(jq.fit, kind)
    res = fit(np.broadcast_to(src, tgt.shape), tgt, covariance=True)
    delta = np.asarray(jq.to_rotvec(jq.multiply(res.quaternion, jq.conjugate(jnp.asarray(q_true)))))
    spread = np.cov(delta.T)
    predicted = np.mean(np.asarray(res.covariance)[:, :3, :3], axis=0)
    assert res.covariance.shape == (trials, 3, 3) if kind == "rotation" else (trials, 6, 6)
    rel = np.abs(np.diag(spread) - np.diag(predicted)) / np.diag(spread)
    assert np.all(rel < 0.15), (np.diag(spread), np.diag(predicted))


def test_batch_equals_loop_and_vmap_and_residuals(dtype):
    rng = np.random.default_rng(8)
    src, tgt, _ = _problem(rng, b=(3, 2), m=15, noise=0.02, translation=(1.0, 0, 0))
    src, tgt = jnp.asarray(src, dtype), jnp.asarray(tgt, dtype)
    res = jq.fit.pose(src, tgt, residuals=True)
    assert res.quaternion.shape == (3, 2, 4) and res.residuals.shape == (3, 2, 15, 3)
    one = jq.fit.pose(src[1, 0], tgt[1, 0])
    tol = 1e-5 if dtype == jnp.float32 else 1e-12
    assert_quat_close(res.quaternion[1, 0], one.quaternion, tol)
    mapped = jax.vmap(jax.vmap(lambda a, b: jq.fit.pose(a, b).quaternion))(src, tgt)
    assert_quat_close(res.quaternion, mapped, tol)
    rms = np.sqrt(np.mean(np.sum(np.asarray(res.residuals, np.float64) ** 2, -1), -1))
    assert_close(res.rms, rms, 10 * tol)
    jitted = jax.jit(lambda a, b: jq.fit.pose(a, b, solver="levenberg-marquardt"))(src, tgt)
    assert_quat_close(jitted.quaternion, res.quaternion, 1e-4 if dtype == jnp.float32 else 1e-10)


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"fit\.pose: `source` must have shape \(\.\.\., 3\)"):
        jq.fit.pose(jnp.ones((5, 4)), jnp.ones((5, 3)))
    with pytest.raises(ValueError, match=r"fit\.rotation: batch shapes do not broadcast"):
        jq.fit.rotation(jnp.ones((5, 3)), jnp.ones((4, 3)))
    with pytest.raises(ValueError, match="fit.pose: solver must be"):
        jq.fit.pose(jnp.ones((5, 3)), jnp.ones((5, 3)), solver="newton")
    with pytest.raises(ValueError, match="fit.pose: loss must be"):
        jq.fit.pose(jnp.ones((5, 3)), jnp.ones((5, 3)), loss="l1")


def _trajectory_problem(method):
    rng = np.random.default_rng(9)
    key_times = jnp.linspace(0.0, 5.0, 6)
    keys = [random_quats(rng, 1)[0]]
    for _ in range(5):
        step = Rotation.from_rotvec(rng.normal(size=3) * 0.4).as_quat()[[3, 0, 1, 2]]
        keys.append(np.asarray(jq.multiply(jnp.asarray(step), jnp.asarray(keys[-1]))))
    keys = jnp.asarray(np.array(keys))
    n = 300
    times = jnp.asarray(np.sort(rng.uniform(0, 5, n)))
    source = rng.normal(size=(n, 3))
    true = jq.interpolate(key_times, keys, times, method=method)
    target = np.asarray(jq.rotate(true, source)) + 0.01 * rng.normal(size=(n, 3))
    return key_times, keys, times, source, target


@pytest.mark.parametrize("method", ["slerp", "spline"])
def test_trajectory_fit_recovers_known_keyframes(x64, method):
    key_times, keys, times, source, target = _trajectory_problem(method)
    res = jq.fit.trajectory(key_times, times, source, target, method=method, smoothness=1e-4)
    assert bool(res.converged)
    err = np.asarray(jq.angle_between(res.keys, keys))
    assert np.max(err) < 0.02, err  # noise 0.01 on ~50 observations per key
    assert float(res.rms) < 0.02


def test_gradient_through_the_trajectory_fit_is_finite(x64):
    # the fitted keys' gradient with respect to the observations flows (implicit) and is finite
    key_times, _, times, source, target = _trajectory_problem("slerp")
    g = jax.grad(lambda tg: jnp.sum(jq.fit.trajectory(key_times, times, source, tg).keys[:, 1]))(jnp.asarray(target))
    assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)


@pytest.mark.parametrize("loss", [None, "cauchy"])
def test_gradient_through_the_trajectory_fit_matches_central_differences(x64, loss):
    # the implicit derivative of the fitted keys, against central differences of fits run to 1e-13
    key_times, _, times, source, target = _trajectory_problem("slerp")
    weight = jnp.asarray(np.random.default_rng(3).normal(size=(6, 4)))

    def f(tg):
        keys = jq.fit.trajectory(key_times, times, source, tg, loss=loss, loss_scale=0.1, smoothness=1e-3,
                                 rtol=1e-13, atol=1e-13, max_steps=500).keys
        return jnp.sum(weight * keys)

    target = jnp.asarray(target)
    g = np.asarray(jax.grad(f)(target))
    for direction in np.random.default_rng(4).normal(size=(3,) + target.shape):
        eps = 1e-5
        numeric = (float(f(target + eps * direction)) - float(f(target - eps * direction))) / (2 * eps)
        assert abs(float(np.sum(g * direction)) - numeric) < 1e-6 * max(1.0, abs(numeric)), (np.sum(g * direction),
                                                                                             numeric)


def test_float32_iterative_fit_with_x64_enabled(x64):
    """Regression: float32 data under jax_enable_x64 (optimistix's damping came out float64)."""
    rng = np.random.default_rng(10)
    src, tgt, _ = _problem(rng, b=(3,), m=10, noise=0.01)
    res = jq.fit.pose(jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32), solver="levenberg-marquardt")
    assert res.quaternion.dtype == jnp.float32 and np.all(np.asarray(res.converged))
    closed = jq.fit.pose(jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32))
    assert float(jnp.max(jq.angle_between(res.quaternion, closed.quaternion))) < 1e-5


def test_tum_similarity_with_noise_and_outliers_is_recovered(x64):
    _, pos, _ = load_tum()
    rng = np.random.default_rng(12)
    q_true = jq.from_axis_angle(jnp.array([0.3, 0.9, -0.2]), 1.2)
    s_true, t_true = 0.7, np.array([2.0, -1.0, 0.5])
    tgt = s_true * np.asarray(jq.rotate(q_true, pos)) + t_true + 0.002 * rng.normal(size=pos.shape)
    outlier = rng.random(len(pos)) < 0.2
    tgt[outlier] += rng.normal(size=(outlier.sum(), 3)) * 0.5
    plain = jq.fit.pose(pos, tgt, scale=True)
    robust = jq.fit.pose(pos, tgt, scale=True, loss="geman-mcclure", loss_scale=0.01, irls_steps=20)
    oracle = jq.fit.pose(pos, tgt, (~outlier).astype(float), scale=True)
    assert float(jq.angle_between(plain.quaternion, q_true)) > 10 * float(jq.angle_between(oracle.quaternion, q_true))
    assert float(jq.angle_between(robust.quaternion, oracle.quaternion)) < 1e-3
    assert abs(float(robust.scale) - s_true) < 2e-3
    assert np.linalg.norm(np.asarray(robust.translation) - t_true) < 5e-3


def test_eager_calls_compile_once_per_configuration(caplog):
    # Called outside jit (a notebook, a script), each configuration compiles once; repeated calls
    # reuse it. Before the fits were jitted, optimistix's loops over fresh closures compiled again
    # on every call, and an eager Jacobi loop did too, until a kernel ran out of memory maps.
    from jaxquat._eig import jacobi_eigh

    src = jax.random.normal(jax.random.key(0), (30, 3))
    tgt = jq.rotate(jq.random(jax.random.key(1)), src)
    times = jnp.linspace(0.0, 1.0, 30)
    sym = jax.random.normal(jax.random.key(2), (5, 4, 4))
    # Regression: a Python float `loss_scale` (and `smoothness`) was a static argument of the
    # jitted fit, so every new value compiled a new program (~8 s for a robust LM fit).
    calls = {
        "closed": lambda k: jq.fit.pose(src, tgt),
        "robust": lambda k: jq.fit.rotation(src, tgt, loss="cauchy", loss_scale=0.1 * (k + 1)),
        "robust-levenberg-marquardt": lambda k: jq.fit.pose(src, tgt, loss="huber", loss_scale=0.1 + k,
                                                            solver="levenberg-marquardt"),
        "levenberg-marquardt": lambda k: jq.fit.pose(src, tgt, solver="levenberg-marquardt"),
        "jaxopt-gauss-newton": lambda k: jq.fit.rotation(src, tgt, solver="jaxopt-gauss-newton"),
        "trajectory": lambda k: jq.fit.trajectory(jnp.linspace(0.0, 1.0, 3), times, src, tgt, smoothness=0.1 * k,
                                                  loss="cauchy", loss_scale=1.0 + k),
        "jacobi": lambda k: jacobi_eigh(sym + jnp.swapaxes(sym, -1, -2)),
    }
    for name, call in calls.items():
        jax.block_until_ready(call(0))
        caplog.clear()
        with jax.log_compiles(True), caplog.at_level(logging.WARNING, logger="jax"):
            jax.block_until_ready((call(1), call(2)))
        compiled = [r.getMessage()[:100] for r in caplog.records if "Compiling" in r.getMessage()]
        assert not compiled, (name, compiled)


def test_a_new_loss_scale_runs_the_same_program(caplog):
    # Regression: a Python float `loss_scale` was a static argument of the jitted fit, so each new
    # value compiled the fit again (a robust Levenberg-Marquardt fit: ~8 s per value). It may also
    # be one per problem now. (The slow tier's compile-once test covers the iterative fits.)
    src = jax.random.normal(jax.random.key(0), (2, 10, 3))
    tgt = jq.rotate(jq.random(jax.random.key(1), (2, 1)), src).at[:, 0].add(1.0)  # an outlier each
    fit = lambda c: jq.fit.rotation(src, tgt, loss="cauchy", loss_scale=c, irls_steps=1)  # noqa: E731
    first = jax.block_until_ready(fit(0.5))
    caplog.clear()
    with jax.log_compiles(True), caplog.at_level(logging.WARNING, logger="jax"):
        second = jax.block_until_ready(fit(2.0))
    assert not [r.getMessage() for r in caplog.records if "Compiling" in r.getMessage()]
    per_problem = fit(np.array([0.5, 2.0]))  # a (2,) array: its own program, each problem its own scale
    assert_quat_close(per_problem.quaternion[0], first.quaternion[0], atol=1e-7)
    assert_quat_close(per_problem.quaternion[1], second.quaternion[1], atol=1e-7)
    assert float(jq.angle_between(first.quaternion[1], second.quaternion[1])) > 0  # the scale mattered
    with pytest.raises(ValueError, match="fit.rotation.*loss_scale"):
        fit(np.ones(3))


@pytest.mark.parametrize("scale", [1e-4, 1e2, 1e4, 1e6])
def test_closed_form_gradient_is_exact_at_any_coordinate_scale(dtype, scale):
    # q(s·source, s·target) = q(source, target), so ∂q/∂target at scale s is (1/s) times the one
    # at scale 1. Regression: the top-eigenpair derivative solved (λI − A + vvᵀ) x = r, whose
    # condition number grows like λ ∝ s²; float32 gradients were 1 % off for points in
    # millimetres (s = 100), 16 % at s = 10⁴, and float64 ones 1 % at s = 10⁶.
    rng = np.random.default_rng(5)
    src = rng.normal(size=(50, 3))
    tgt = np.asarray(jq.rotate(jnp.asarray(random_quats(rng, 1)[0]), jnp.asarray(src))) + 0.01 * rng.normal(size=(50, 3))
    f = lambda t, s: jq.fit.rotation(s, t).quaternion  # noqa: E731
    with jax.enable_x64(True):
        truth = np.asarray(jax.jacobian(f)(jnp.asarray(tgt), jnp.asarray(src)))
    got = scale * np.asarray(jax.jacobian(f)(jnp.asarray(scale * tgt, dtype), jnp.asarray(scale * src, dtype)))
    rel = np.max(np.abs(got - truth)) / np.max(np.abs(truth))
    assert rel < (2e-5 if dtype == jnp.float32 else 1e-12), rel


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1e2, 1e6])
def test_similarity_fit_gradient_is_exact_at_any_coordinate_scale(dtype, scale):
    # fit.pose(scale=True): the rotation and Umeyama's scale factor are invariant to a common
    # coordinate scale s of source and target, so their Jacobians in the target scale as 1/s
    # (the rotation-only fit's test above; measured 2e-7 in float32 and 7e-16 in float64 over
    # s = 1e-6 .. 1e6)
    rng = np.random.default_rng(5)
    src = rng.normal(size=(50, 3))
    rot = jnp.asarray(random_quats(rng, 1)[0])
    tgt = 1.7 * np.asarray(jq.rotate(rot, jnp.asarray(src))) + 0.3 + 0.01 * rng.normal(size=(50, 3))

    def f(t, s):
        r = jq.fit.pose(s, t, scale=True)
        return jnp.concatenate([r.quaternion, r.scale[None]])

    with jax.enable_x64(True):
        truth = np.asarray(jax.jacobian(f)(jnp.asarray(tgt), jnp.asarray(src)))
    got = scale * np.asarray(jax.jacobian(f)(jnp.asarray(scale * tgt, dtype), jnp.asarray(scale * src, dtype)))
    rel = np.max(np.abs(got - truth)) / np.max(np.abs(truth))
    assert rel < (2e-5 if dtype == jnp.float32 else 1e-12), rel


def test_fits_run_in_every_calling_context():
    # top-level fits compile with XLA:CPU's loop emitters (`jaxquat._compile`), and JAX refuses
    # compiler options on a nested program (a ValueError under jit, grad or hessian): each context
    # must take the caller's options, run, and agree with the top-level call
    from jaxquat import _compile

    rng = np.random.default_rng(5)
    src, tgt, _ = _problem(rng, b=(3,), m=12, noise=0.01)
    src, tgt = jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32)
    seen = []
    jax.jit(lambda x: (seen.append(_compile._top_level()), x)[1])(src)
    assert seen == [False] and _compile._top_level()
    for solver in ("closed", "gauss-newton"):
        top = jq.fit.pose(src, tgt, solver=solver).quaternion
        fit = lambda s, t, solver=solver: jq.fit.pose(s, t, solver=solver).quaternion  # noqa: E731
        np.testing.assert_allclose(jax.jit(fit)(src, tgt), top, atol=1e-5)
        np.testing.assert_allclose(jax.jit(lambda: fit(src, tgt))(), top, atol=1e-5)  # closed-over inputs
        np.testing.assert_allclose(jax.vmap(fit)(src, tgt), top, atol=1e-5)
        assert np.all(np.isfinite(jax.grad(lambda t: jnp.sum(fit(src, t)[..., 1]))(tgt)))
    hess = jax.hessian(lambda t: jnp.sum(jq.fit.rotation(src[0], t).quaternion[1:]))(tgt[0])
    assert hess.shape == (12, 3, 12, 3) and np.all(np.isfinite(hess))
    traj = jq.fit.trajectory(jnp.linspace(0.0, 1.0, 3), jnp.linspace(0.0, 1.0, 12), src[0], tgt[0])
    assert np.all(np.isfinite(traj.keys))


def test_jaxopt_levenberg_marquardt_stops_on_a_rounding_noise_plateau(x64):
    # On the gradient test alone, jaxopt's Levenberg-Marquardt ran all max_steps on ~0.4 % of
    # noisy float64 problems started 0.5 rad off: near the optimum the gain of a step is rounding
    # noise, steps are rejected and the damping doubles while the gradient stays at ~1e-10.
    # Madsen-Nielsen's step test stops it. (Before it, at least one of these 700 problems ran 100 steps.)
    rng = np.random.default_rng(0)
    b, m = 700, 100
    q = rng.normal(size=(b, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    src = rng.normal(size=(b, m, 3))
    tgt = np.asarray(jq.rotate(jnp.asarray(q)[:, None], jnp.asarray(src))) + rng.normal(size=(b, 1, 3))
    tgt = tgt + 0.01 * rng.normal(size=src.shape)
    closed = jq.fit.pose(src, tgt)
    off = jq.multiply(jq.from_axis_angle(jnp.array([1.0, 1.0, 0.0]), 0.5), closed.quaternion)
    res = jq.fit.pose(src, tgt, solver="jaxopt-levenberg-marquardt", init=off)
    assert int(jnp.max(res.steps)) <= 10
    assert bool(jnp.all(res.converged))
    assert float(jnp.max(jq.angle_between(res.quaternion, closed.quaternion))) < 1e-10
