"""`jaxquat.manifold`: tangent gradients, the exponential retraction, and optax on the manifold.

Oracles: the tangent gradient equals the derivative of the loss through the chart
`δ ↦ L(from_rotvec(δ) q)` (autodiff of a different function) and central differences; the
retraction equals SciPy's composition; Adam on the manifold reaches the closed-form fit.
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, from_scipy, random_quats, scipy_rotation

X = np.random.default_rng(0).normal(size=(20, 3))


def _pose_loss(p, y):
    return jnp.mean(jnp.sum((jq.rotate(p["q"], X) + p["t"][None] - y) ** 2, axis=-1))


def test_project_equals_derivative_through_the_chart(x64):
    rng = np.random.default_rng(1)
    q = jnp.asarray(random_quats(rng, 5) * rng.uniform(0.5, 2.0, (5, 1)))  # non-unit too
    target = jnp.asarray(random_quats(rng, 5))
    loss = lambda q: jnp.sum(jq.losses.geodesic_squared(q, target) * jnp.arange(1.0, 6.0))
    got = jq.manifold.project(jax.grad(loss)(q), q)
    through_chart = jax.grad(lambda d: loss(jq.multiply(jq.from_rotvec(d), q)))(jnp.zeros((5, 3)))
    assert got.shape == (5, 3)
    assert_close(got, through_chart, atol=1e-12)
    # central differences in the chart, one coordinate at a time
    h = 1e-6
    fd = np.stack([
        (loss(jq.multiply(jq.from_rotvec(h * e), q)) - loss(jq.multiply(jq.from_rotvec(-h * e), q))) / (2 * h)
        for e in np.eye(3)
    ], -1)
    assert_close(np.sum(got, axis=0), fd, atol=1e-7)


def test_retract_matches_scipy_and_stays_unit(dtype):
    rng = np.random.default_rng(2)
    q, d = random_quats(rng, 100), rng.normal(size=(100, 3))
    out = jq.manifold.retract(jnp.asarray(q, dtype), jnp.asarray(d, dtype))
    assert out.dtype == dtype
    tol = 1e-6 if dtype == jnp.float32 else 1e-14
    assert_quat_close(out, from_scipy(Rotation.from_rotvec(d) * scipy_rotation(q)), atol=tol)
    # many small steps in float32: the norm does not drift
    step = jax.jit(lambda q, d: jq.manifold.retract(q, d))
    qq = jnp.asarray(q, dtype)
    for i in range(200):
        qq = step(qq, jnp.asarray(1e-3 * d, dtype))
    assert_close(jq.norm(qq), np.ones(100), atol=2 * tol)


def test_masks_pytrees_and_errors(x64):
    y = jq.rotate(jq.from_axis_angle([0.0, 1.0, 0.0], 0.4), X) + 1.0
    params = {"q": jq.identity(dtype=jnp.float64), "t": jnp.zeros(3)}
    g = jax.grad(_pose_loss)(params, y)
    full = jq.manifold.project(g, params, {"q": True, "t": False})
    assert full["q"].shape == (3,) and full["t"].shape == (3,)
    assert_close(full["t"], g["t"], atol=0.0)
    callable_mask = jq.manifold.project(g, params, lambda p: {"q": True, "t": False})
    assert_close(callable_mask["q"], full["q"], atol=0.0)
    nested = {"pose": params, "other": jnp.ones(2)}
    prefix = jq.manifold.project({"pose": g, "other": jnp.ones(2)}, nested, {"pose": {"q": True, "t": False}, "other": False})
    assert_close(prefix["pose"]["q"], full["q"], atol=0.0)
    with pytest.raises(ValueError, match=r"manifold\.project.*\(\.\.\., 4\).*\(3,\)"):
        jq.manifold.project(g, params)  # mask=None: "t" would be a quaternion
    with pytest.raises(ValueError, match=r"manifold\.retract.*tangent.*\(4,\)"):
        jq.manifold.retract(jq.identity(), jnp.zeros(4))
    opt = jq.manifold.riemannian(optax.sgd(0.1))
    with pytest.raises(ValueError, match=r"manifold\.riemannian.*params"):
        opt.update(jnp.zeros(4), opt.init(jq.identity()))


def test_tangent_grad_and_has_aux(x64):
    q = jq.from_axis_angle([1.0, 0.0, 0.0], 0.25)
    g = jq.manifold.tangent_grad(lambda q: jq.angle_between_squared(q, jq.identity()))(q)
    assert_close(g, [0.5, 0.0, 0.0], atol=1e-12)  # ∂θ²/∂δ = 2θ n̂
    g, aux = jq.manifold.tangent_grad(lambda q: (jq.angle_squared(q), 7), has_aux=True)(q)
    assert aux == 7 and g.shape == (3,)


# --- optimisation: Adam on the manifold vs naive Euclidean steps + renormalisation ----------
def _problems(n):
    """n noisy pose problems and their closed-form fits (the optimum Adam must reach)."""
    keys = jax.random.split(jax.random.key(7), 3)
    q_true = jq.random(keys[0], (n,), dtype=jnp.float64)
    t_true = jax.random.normal(keys[1], (n, 3), jnp.float64)
    y = jq.rotate(q_true[:, None], X) + t_true[:, None] + 0.05 * jax.random.normal(keys[2], (n,) + X.shape, jnp.float64)
    return y, jq.fit.pose(jnp.broadcast_to(X, y.shape), y)


def _unit_assuming_rotate(q, v):
    """`q v q*` written for unit q (as user code often is): scales points by ‖q‖² otherwise."""
    qv = jq.multiply(q, jnp.concatenate([jnp.zeros(v.shape[:-1] + (1,), v.dtype), v], -1))
    return jq.multiply(qv, jq.conjugate(q))[..., 1:]


def _run(opt, y, *, renormalise, rotate, steps=1500):
    """Final angle error of each problem after `steps` optimiser steps from the identity."""

    def loss(p, y):
        q = jnp.broadcast_to(p["q"], X.shape[:-1] + (4,))
        return jnp.mean(jnp.sum((rotate(q, X) + p["t"][None] - y) ** 2, axis=-1))

    def solve(y):
        p = {"q": jq.identity(dtype=jnp.float64), "t": jnp.zeros(3)}

        def body(carry, _):
            p, s = carry
            u, s = opt.update(jax.grad(loss)(p, y), s, p)
            p = optax.apply_updates(p, u)
            if renormalise:
                p = {"q": jq.normalize(p["q"]), "t": p["t"]}
            return (p, s), None

        (p, _), _ = jax.lax.scan(body, (p, opt.init(p)), None, length=steps)
        return p

    return jax.jit(jax.vmap(solve))(y)


MASK = {"q": True, "t": False}


@pytest.mark.parametrize("rotate", [jq.rotate, _unit_assuming_rotate], ids=["scale-invariant", "unit-assuming"])
def test_adam_on_the_manifold_reaches_the_closed_form_fit(rotate, x64):
    y, ref = _problems(6)
    p = _run(jq.manifold.riemannian(optax.adam(0.05), MASK), y, renormalise=False, rotate=rotate)
    assert np.max(jq.angle_between(p["q"], ref.quaternion)) < 1e-9
    assert_close(p["t"], ref.translation, atol=1e-8)
    assert_close(jq.norm(p["q"]), np.ones(6), atol=1e-14)


def test_naive_euclidean_adam_with_renormalisation_stalls_off_the_optimum(x64):
    """Measured, not assumed. With the scale-invariant `jq.rotate` the naive scheme also converges
    (its gradient is tangent to the sphere already); with a loss written for unit quaternions
    (`q v q*`) its gradient has a radial part, which Adam's per-coordinate scaling turns into a
    tangential bias: at a fixed point of "Adam step + normalise", the error stays ~3e-3 rad on some
    problems at any learning rate, where the manifold version reaches 1e-9 (test above)."""
    y, ref = _problems(6)
    with jax.numpy_dtype_promotion("standard"):  # plain optax is not clean under "strict"
        naive = _run(optax.adam(0.05), y, renormalise=True, rotate=_unit_assuming_rotate)
        also_converges = _run(optax.adam(0.05), y, renormalise=True, rotate=jq.rotate)
    err = np.asarray(jq.angle_between(naive["q"], ref.quaternion))
    assert np.max(err) > 1e-4, err
    assert np.max(jq.angle_between(also_converges["q"], ref.quaternion)) < 1e-8


def test_riemannian_wraps_chains_and_float32():
    """A chain with gradient clipping (which reads the tangent gradients) runs in float32 under
    jit, keeps quaternions unit and reduces the loss."""
    opt = jq.manifold.riemannian(optax.chain(optax.clip_by_global_norm(1.0), optax.sgd(0.1, momentum=0.9)), MASK)
    y = jnp.asarray(jq.rotate(jq.from_axis_angle([0.0, 0.0, 1.0], 2.5), X) + 1.0, jnp.float32)
    p = {"q": jq.identity(dtype=jnp.float32), "t": jnp.zeros(3, jnp.float32)}
    s = opt.init(p)
    before = _pose_loss(p, y)

    @jax.jit
    def step(p, s):
        u, s = opt.update(jax.grad(_pose_loss)(p, y), s, p)
        return optax.apply_updates(p, u), s

    for _ in range(300):
        p, s = step(p, s)
    assert p["q"].dtype == jnp.float32
    assert abs(float(jq.norm(p["q"])) - 1.0) < 1e-6
    assert _pose_loss(p, y) < 1e-6 * before
