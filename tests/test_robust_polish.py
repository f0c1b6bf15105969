"""The robust fits' Newton polish: its closed-form gradient and Hessian (`robust_derivatives`)
against `jax.hessian` of the objective written out here from its definition, and ρ'' against
autodiff of ρ'."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxquat as jq
from jaxquat.fit import _iterative, _robust

LOSSES = ("huber", "cauchy", "geman-mcclure")


def _rho(loss, e, c):
    """ρ(e) from the table in `jaxquat.fit._robust`, written independently of its code."""
    x = e / c**2
    if loss == "huber":
        return jnp.where(x <= 1, e, 2 * c * jnp.sqrt(jnp.maximum(e, c**2)) - c**2)
    if loss == "cauchy":
        return c**2 * jnp.log1p(x)
    return e / (1 + x)


def _objective(loss, centre, data, translation, scale):
    """y ↦ ½ Σ wᵢ ρ(‖s R aᵢ + t − bᵢ‖²) with q = normalize([1, δ/2]) ⊗ q̂, t = t̂ + τ, s = ŝ e^σ."""
    q0, t0, s0 = centre
    a, b, w, c = data

    def f(y):
        u = jnp.concatenate([jnp.ones(1, y.dtype), 0.5 * y[:3]])
        q = jq.multiply(u / jnp.linalg.norm(u), q0)
        t = t0 + y[3:6] if translation else t0
        s = s0 * jnp.exp(y[-1]) if scale else s0
        r = s * jq.rotate(q, a) + t[None, :] - b
        return 0.5 * jnp.sum(w * _rho(loss, jnp.sum(r * r, axis=-1), c))

    return f


@pytest.mark.parametrize("loss", LOSSES)
def test_curvature_is_the_derivative_of_the_weight_on_both_sides_of_every_switch(x64, loss):
    c = jnp.asarray(0.7)
    x = np.array([0.0, 1e-12, 0.3, 1 - 1e-9, 1 + 1e-9, 2.0, 1e3, 1e12])
    e = jnp.asarray(x) * c**2
    expected = jax.vmap(jax.grad(lambda e: _robust.weight(loss, e, c)))(e)
    np.testing.assert_allclose(_robust.curvature(loss, e, c), expected, rtol=1e-12, atol=0)
    # and ρ' is the derivative of ρ (the table's ρ, not the code's; up to x = 1e3, where autodiff of
    # Geman–McClure's e/(1 + x) still has its digits: 1/(1 + x) − x/(1 + x)² cancels beyond)
    e = e[x <= 1e3]
    np.testing.assert_allclose(_robust.weight(loss, e, c), jax.vmap(jax.grad(lambda e: _rho(loss, e, c)))(e),
                               rtol=1e-12)


@pytest.mark.parametrize("loss", LOSSES)
@pytest.mark.parametrize("translation, scale", [(False, False), (True, False), (False, True), (True, True)])
def test_closed_form_gradient_and_hessian_equal_autodiff_of_the_objective(x64, loss, translation, scale):
    rng = np.random.default_rng(7)
    m = 40
    a = rng.normal(size=(m, 3))
    b = 0.8 * a + rng.normal(size=(m, 3))
    w = rng.uniform(0.2, 3.0, size=m)
    w[:3] = 0.0  # padding rows count for nothing
    c = 0.9  # residuals on both sides of every loss's switch
    centre = (jq.random(jax.random.key(3)), jnp.asarray(rng.normal(size=3)), jnp.asarray(1.4))
    data = tuple(jnp.asarray(x) for x in (a, b, w, c))
    y = jnp.zeros(3 + 3 * translation + scale)
    f = _objective(loss, centre, data, translation, scale)
    g, h = _iterative.robust_derivatives(centre, data, translation=translation, scale=scale, loss=loss)
    scale_h = float(jnp.max(jnp.abs(jax.hessian(f)(y))))
    np.testing.assert_allclose(g, jax.grad(f)(y), rtol=0, atol=1e-13 * scale_h)
    np.testing.assert_allclose(h, jax.hessian(f)(y), rtol=0, atol=1e-13 * scale_h)
    # the gradient alone (the chord steps' call) is the same
    np.testing.assert_array_equal(
        _iterative.robust_derivatives(centre, data, translation=translation, scale=scale, loss=loss, hessian=False), g)


def test_closed_form_gradient_has_the_derivative_of_autodiffs_gradient_in_the_data(x64):
    """The polish's implicit derivative is −H⁻¹ ∂g/∂data: g's own derivative in the points,
    weights and scale must be the objective's mixed second derivative."""
    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(25, 3)), rng.normal(size=(25, 3))
    w, c = rng.uniform(0.5, 2.0, size=25), 1.1
    centre = (jq.random(jax.random.key(4)), jnp.asarray(rng.normal(size=3)), jnp.asarray(0.8))
    data = tuple(jnp.asarray(x) for x in (a, b, w, c))

    def closed(data):
        return _iterative.robust_derivatives(centre, data, translation=True, scale=True, loss="cauchy",
                                             hessian=False)

    def autodiff(data):
        return jax.grad(_objective("cauchy", centre, data, True, True))(jnp.zeros(7))

    for got, want in zip(jax.jacfwd(closed)(data), jax.jacfwd(autodiff)(data)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(want))))


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_equally_good_answers_of_a_perfect_fit_are_level_in_the_cost_to_its_rounding(loss):
    # `solve_one` reports a robust fit converged only if its answer costs no more than its start,
    # to rounding (`_iterative._cost_rounding`). On exact data both cost ~1e-14 in float32, all of
    # it rounding: answers one float32 rounding apart cost more than √eps of the cost apart (the
    # old allowance alone), and 2 of 3 perfect Huber Dogleg fits were unconverged when called
    # eagerly, converged under `jit` (other compiler options, other roundings).
    rng = np.random.default_rng(0)
    src = jnp.asarray(rng.integers(-5, 5, size=(10, 3)) / 4.0, jnp.float32)  # ≲ 2: `solve_one`'s units
    q = jq.random(jax.random.key(1))
    t = jnp.asarray([0.01, -0.02, 0.03], jnp.float32)
    tgt = jq.rotate(q, src) + t[None, :]
    w = jnp.ones(10, jnp.float32)
    ulp = np.finfo(np.float32).eps
    nearby = [q] + [jq.normalize(q * (1 + ulp * jnp.asarray(d, jnp.float32)))
                    for d in np.random.default_rng(1).choice([-2.0, -1.0, 1.0, 2.0], size=(16, 4))]
    cost = lambda q: _iterative._cost(q, t, jnp.float32(1.0), source=src, target=tgt, w=w, translation=True,  # noqa: E731
                                      scale=False, loss=loss, loss_scale=jnp.float32(0.5))
    costs = np.array([float(cost(x)) for x in nearby])
    spread = costs.max() - costs.min()
    assert spread > np.sqrt(ulp) * costs.max()  # what the old allowance missed
    assert spread <= float(_iterative._cost_rounding(jnp.float32(costs.min()), w))
