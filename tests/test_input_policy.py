"""Shapes, dtypes, batching and the documented policy for bad values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxquat as jq

from helpers import random_quats

rng = np.random.default_rng(3)
QA = random_quats(rng, 6)
QB = random_quats(rng, 6)
VV = rng.normal(size=(6, 3))

# every public function of the algebra, with arguments for a batch
UNARY = [jq.norm, jq.normalize, jq.conjugate, jq.inverse, jq.log, jq.exp, jq.angle, jq.angle_squared,
         jq.canonicalize, jq.to_matrix, jq.to_rotvec, jq.to_axis_angle]
BINARY = [jq.multiply, jq.dot, jq.difference, jq.angle_between, jq.angle_between_squared]


@pytest.mark.parametrize("fn", UNARY, ids=lambda f: f.__name__)
def test_unary_wrong_trailing_dimension_names_function_and_shape(fn):
    with pytest.raises(ValueError, match=rf"jaxquat\.{fn.__name__}: `q|p` must have shape \(\.\.\., 4\), got shape \(5, 3\)") as info:
        fn(jnp.zeros((5, 3)))
    assert fn.__name__ in str(info.value)


@pytest.mark.parametrize("fn", BINARY, ids=lambda f: f.__name__)
def test_binary_shapes_that_do_not_broadcast(fn):
    with pytest.raises(ValueError, match=rf"jaxquat\.{fn.__name__}: batch shapes do not broadcast.*\(5,\).*\(3,\)"):
        fn(jnp.ones((5, 4)), jnp.ones((3, 4)))
    with pytest.raises(ValueError, match=rf"jaxquat\.{fn.__name__}: `b` must have shape \(\.\.\., 4\), got shape \(4, 2\)"):
        fn(jnp.ones(4), jnp.ones((4, 2)))


def test_other_shape_errors():
    with pytest.raises(ValueError, match=r"jaxquat\.rotate: `v` must have shape \(\.\.\., 3\), got shape \(4,\)"):
        jq.rotate(jnp.ones(4), jnp.ones(4))
    with pytest.raises(ValueError, match=r"jaxquat\.slerp: batch shapes do not broadcast.*`t` batch shape \(3,\)"):
        jq.slerp(jnp.ones((2, 4)), jnp.ones((2, 4)), jnp.ones(3))
    with pytest.raises(ValueError, match=r"jaxquat\.from_axis_angle: `axis`"):
        jq.from_axis_angle(jnp.ones(4), 1.0)
    with pytest.raises(ValueError, match=r"jaxquat\.power: batch shapes"):
        jq.power(jnp.ones((2, 4)), jnp.ones(5))


def test_errors_are_raised_at_trace_time_under_jit():
    with pytest.raises(ValueError, match="jaxquat.multiply"):
        jax.jit(jq.multiply)(jnp.ones((2, 4)), jnp.ones((2, 5)))


@pytest.mark.parametrize("fn", UNARY, ids=lambda f: f.__name__)
def test_unary_batch_equals_vmap_and_jit(dtype, fn):
    q = jnp.asarray(QA, dtype)
    batched = fn(q)
    mapped = jax.vmap(fn)(q)
    jitted = jax.jit(fn)(q)
    for a, b, c in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(mapped), jax.tree_util.tree_leaves(jitted)):
        assert a.dtype == dtype
        np.testing.assert_allclose(a, b, atol=1e-6 if dtype == jnp.float32 else 1e-14)
        np.testing.assert_allclose(a, c, atol=1e-6 if dtype == jnp.float32 else 1e-14)


@pytest.mark.parametrize("fn", BINARY, ids=lambda f: f.__name__)
def test_binary_broadcasting_equals_vmap(dtype, fn):
    a, b = jnp.asarray(QA, dtype), jnp.asarray(QB[0], dtype)
    out = fn(a, b)  # (6, 4) against (4,)
    assert out.dtype == dtype and out.shape[0] == 6
    np.testing.assert_allclose(out, jax.vmap(fn, (0, None))(a, b), atol=1e-6 if dtype == jnp.float32 else 1e-14)
    grid = fn(a[:, None], jnp.asarray(QB, dtype)[None, :])  # (6, 1, 4) against (1, 6, 4)
    assert grid.shape[:2] == (6, 6)


def test_rotate_broadcasting_and_vmap(dtype):
    q, v = jnp.asarray(QA, dtype), jnp.asarray(VV, dtype)
    np.testing.assert_allclose(jq.rotate(q, v), jax.vmap(jq.rotate)(q, v), atol=1e-5)
    one = jq.rotate(q[0], v)  # matrix path
    np.testing.assert_allclose(one, jax.vmap(jq.rotate, (None, 0))(q[0], v), atol=1e-5)
    assert jq.rotate(q[:, None], v[None]).shape == (6, 6, 3)


def test_integer_inputs_become_default_float():
    assert jq.multiply([1, 0, 0, 0], [0, 1, 0, 0]).dtype == jnp.float32
    assert jq.from_axis_angle([0, 0, 1], 1).dtype == jnp.float32
    with jax.enable_x64(True):
        assert jq.multiply([1, 0, 0, 0], [0, 1, 0, 0]).dtype == jnp.float64


def test_python_scalars_do_not_promote_float32():
    with jax.enable_x64(True):
        q = jnp.asarray(QA, jnp.float32)
        assert jq.slerp(q, q, 0.5).dtype == jnp.float32
        assert jq.power(q, 2.0).dtype == jnp.float32


@pytest.mark.parametrize("half", [jnp.float16, jnp.bfloat16])
def test_half_precision_runs(half):
    """float16/bfloat16 are supported at their precision (thresholds come from finfo)."""
    q, p = jnp.asarray(QA, half), jnp.asarray(QB, half)
    for out in (jq.multiply(q, p), jq.slerp(q, p, 0.3), jq.log(q), jq.exp(jq.log(q)), jq.rotate(q, jnp.asarray(VV, half))):
        assert out.dtype == half
        assert np.all(np.isfinite(np.asarray(out, np.float32)))
    np.testing.assert_allclose(np.asarray(jq.exp(jq.log(q)), np.float32), QA, atol=2e-2)
    g = jax.grad(lambda t: jq.slerp(q[0], q[0], t)[0])(jnp.asarray(0.5, half))
    assert np.isfinite(float(g))


def test_zero_quaternion_policy_is_nan_never_finite_garbage():
    z = jnp.zeros(4)
    for out in (jq.normalize(z), jq.inverse(z), jq.rotate(z, jnp.ones(3)), jq.log(z), jq.angle(z),
                jq.to_rotvec(z), jq.to_axis_angle(z)[1], jq.difference(z, jq.identity()), jq.to_matrix(z)):
        assert np.all(np.isnan(np.asarray(out))), out
    assert float(jq.norm(z)) == 0.0
    assert np.all(np.asarray(jax.grad(jq.norm)(z)) == 0.0)  # minimal-norm subgradient, not NaN


def test_zero_axis_policy():
    assert np.all(np.isnan(np.asarray(jq.from_axis_angle(jnp.zeros(3), 1.0))))


def test_log_on_negative_real_axis_returns_a_valid_branch():
    q = jnp.array([-2.0, 0.0, 0.0, 0.0])
    out = jq.log(q)
    np.testing.assert_allclose(out, [np.log(2.0), np.pi, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(jq.exp(out), q, atol=1e-6)


def test_identity_shape_and_dtype():
    assert jq.identity((2, 3)).shape == (2, 3, 4)
    assert jq.identity(dtype=jnp.float16).dtype == jnp.float16
