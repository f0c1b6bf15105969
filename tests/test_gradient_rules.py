"""The derivative rules written for speed (issue #11) against autodiff-free oracles.

`unstack`'s slice rule (every primitive), the custom_jvp rules of `angle_between` and of the
chordal family's sin²(θ/2), and `to_euler`'s whole-kernel rule: first and second derivatives against
finite differences (float64, both modes), float32 gradients against float64 ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

import jaxquat as jq

from helpers import random_quats

rng = np.random.default_rng(11)

_PAIRS = {
    "multiply": lambda a, b: jnp.sum(jq.multiply(a, b) * jnp.array([0.3, -1.0, 0.7, 0.2], a.dtype)),
    "angle_between": jq.angle_between,
    "chordal": jq.losses.chordal,
    "chordal_squared": jq.losses.chordal_squared,
    "quaternion_distance": jq.losses.quaternion_distance,
}
_SINGLE = {
    "to_euler xyz": lambda q: jnp.sum(jq.to_euler(q, "xyz") * jnp.array([1.0, -0.5, 0.25], q.dtype)),
    "to_euler ZXZ": lambda q: jnp.sum(jq.to_euler(q, "ZXZ") * jnp.array([1.0, -0.5, 0.25], q.dtype)),
    # the rule's four layouts: extrinsic/intrinsic × Tait–Bryan/proper (with xyz and ZXZ above)
    "to_euler YXZ": lambda q: jnp.sum(jq.to_euler(q, "YXZ") * jnp.array([1.0, -0.5, 0.25], q.dtype)),
    "to_euler zyz": lambda q: jnp.sum(jq.to_euler(q, "zyz") * jnp.array([1.0, -0.5, 0.25], q.dtype)),
    "to_matrix": lambda q: jnp.sum(jq.to_matrix(q) * jnp.arange(9.0, dtype=q.dtype).reshape(3, 3)),
    "rotate": lambda q: jnp.sum(jq.rotate(q, jnp.array([0.3, -1.0, 2.0], q.dtype))),
}


def _pairs(n):
    a = random_quats(rng, n) * rng.uniform(0.5, 2.0, (n, 1))
    b = random_quats(rng, n) * rng.uniform(0.5, 2.0, (n, 1))
    return jnp.asarray(a), jnp.asarray(b)


def test_rules_match_finite_differences_to_second_order(x64):
    a, b = _pairs(3)
    for name, f in _PAIRS.items():
        g = jax.jit(jax.vmap(f))
        check_grads(lambda x, y: jnp.sum(g(x, y)), (a, b), order=2, modes=("fwd", "rev"), eps=1e-6)
    for name, f in _SINGLE.items():
        g = jax.jit(jax.vmap(f))
        check_grads(lambda x: jnp.sum(g(x)), (a,), order=2, modes=("fwd", "rev"), eps=1e-6)


def test_float32_gradients_agree_with_float64(x64):
    a, b = _pairs(64)
    for name, f in {**_PAIRS, **{k: (lambda f: lambda x, y: f(x))(v) for k, v in _SINGLE.items()}}.items():
        grad = jax.jit(jax.vmap(jax.grad(f, argnums=(0, 1))))
        g64 = grad(a, b)
        g32 = grad(a.astype(jnp.float32), b.astype(jnp.float32))
        for x32, x64_ in zip(g32, g64):
            assert x32.dtype == jnp.float32
            np.testing.assert_allclose(np.asarray(x32), np.asarray(x64_), rtol=2e-4, atol=2e-4, err_msg=name)


def test_to_euler_gradient_where_an_atan2_argument_is_zero(dtype):
    # the float32 atan2 folds y to |y|: its derivative in y at y = 0 must be 1/x, not jnp.abs's 0.
    # The first angle of a rotation about x through the identity: d(angle)/dθ = 1 at θ = 0.
    f = jax.grad(lambda t: jq.to_euler(jq.from_axis_angle(jnp.array([1.0, 0.0, 0.0], dtype), t), "xyz")[0])
    for theta in (0.0, 0.3, -0.3):
        np.testing.assert_allclose(float(f(jnp.asarray(theta, dtype))), 1.0, rtol=1e-5)


def _all_sequences():
    axes = [a + b + c for a in "xyz" for b in "xyz" for c in "xyz" if a != b and b != c]
    return axes + [s.upper() for s in axes]


def test_to_euler_rule_matches_central_differences_for_every_sequence(x64):
    # the rule derives each angle's tangent from the sequence's (a, b, c, d): all 24 sequences
    # (Tait–Bryan and proper, extrinsic and intrinsic), non-unit q, against central differences
    q = jnp.asarray(random_quats(rng, 16) * rng.uniform(0.5, 2.0, (16, 1)))
    eps = 1e-6
    for seq in _all_sequences():
        f = jax.jit(lambda q, seq=seq: jq.to_euler(q, seq))
        jac = jax.jit(jax.vmap(jax.jacrev(lambda x, seq=seq: jq.to_euler(x, seq))))(q)
        fwd = jax.jit(jax.vmap(jax.jacfwd(lambda x, seq=seq: jq.to_euler(x, seq))))(q)
        cols = []
        for m in range(4):
            e = jnp.zeros((1, 4), q.dtype).at[0, m].set(eps)
            diff = f(q + e) - f(q - e)
            diff = jnp.where(diff > np.pi, diff - 2 * np.pi, jnp.where(diff < -np.pi, diff + 2 * np.pi, diff))
            cols.append(diff / (2 * eps))
        numeric = np.stack([np.asarray(c) for c in cols], axis=-1)
        np.testing.assert_allclose(np.asarray(jac), numeric, rtol=1e-6, atol=1e-6, err_msg=seq)
        np.testing.assert_array_equal(np.asarray(fwd), np.asarray(jac), err_msg=seq)


def test_to_euler_rule_is_finite_and_mode_consistent_at_lock_and_on_invalid_input(dtype):
    # reverse mode multiplies each factor by a cotangent, 0 for the branches a select drops: a
    # dropped factor that is inf or NaN (invalid input; 1/r at the lock) would make it NaN
    f = lambda q: jq.to_euler(q, "xyz")  # noqa: E731
    lock = jq.from_euler(jnp.array([0.3, np.pi / 2, 0.2], dtype), "xyz")  # second angle at +π/2
    rows = {"lock": lock, "nan": jnp.array([np.nan, 0, 0, 0], dtype), "inf": jnp.array([np.inf, 0, 0, 0], dtype),
            "zero": jnp.zeros(4, dtype)}
    for name, q in rows.items():
        rev, fwd = jax.jacrev(f)(q), jax.jacfwd(f)(q)
        assert np.all(np.isfinite(np.asarray(rev))), name
        np.testing.assert_array_equal(np.asarray(rev), np.asarray(fwd), err_msg=name)
        if name != "lock":  # no angle: no derivative either
            np.testing.assert_array_equal(np.asarray(rev), 0.0, err_msg=name)
