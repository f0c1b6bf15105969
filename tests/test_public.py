"""Public functions compile as one program, eager or under a transformation (issue #11, item 4)."""

import inspect
import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxquat as jq


class _Compiles(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.names = []

    def emit(self, record):
        message = record.getMessage()
        if message.startswith("Compiling "):
            self.names.append(message.split()[1])


def _compiled_during(fn):
    handler = _Compiles()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            jax.block_until_ready(fn())
    finally:
        logger.removeHandler(handler)
    return handler.names


# (call on fresh shapes, public name) for functions with and without static options
_CALLS = [
    (lambda x: jq.pose.exp(x), "exp", lambda n: np.linspace(-1, 1, 6 * n).reshape(n, 6)),
    (lambda x: jq.pose.interpolate(x, x[::-1], 0.3, method="decoupled"), "interpolate",
     lambda n: np.asarray(jq.pose.random(jax.random.key(n), n))),
    (lambda x: jq.interpolate(np.arange(float(len(x))), x, 0.7, method="squad"), "interpolate",
     lambda n: np.asarray(jq.random(jax.random.key(n), n))),
    (lambda x: jq.from_6d(x), "from_6d", lambda n: np.linspace(0.1, 1, 6 * n).reshape(n, 6)),
]


@pytest.mark.parametrize("call, name, data", _CALLS, ids=["pose.exp", "pose.interpolate", "interpolate", "from_6d"])
def test_an_eager_call_compiles_one_program_and_new_values_none(call, name, data):
    x = data(13)  # a shape no other test uses
    assert _compiled_during(lambda: call(x)) == [f"jit({name})"]
    assert _compiled_during(lambda: call(x + 0.01)) == []  # new values, same shapes: no compile


def _optimised_hlo(fn, *args):
    """The compiled program's text with what may differ between equal programs taken out: source
    metadata, and instruction names (numbered by first appearance instead)."""
    text = jax.jit(fn).lower(*args).compile().as_text()
    text = text[text.index("\n%"):]  # from the first computation (before it: source file tables)
    text = re.sub(r", metadata=\{[^}]*\}|stack_frame_id=\d+", "", text)
    text = re.sub(r"\b(\w+)\.\d+:", r"\1:", text)
    names = {}
    return re.sub(r"%[\w.\-]+", lambda m: f"%{names.setdefault(m.group(0), len(names))}", text)


def test_under_a_users_jit_the_compiled_program_is_the_unwrapped_functions():
    # the wrapper is a nested jit there: XLA inlines it before optimising, so nothing changes
    x, q = jnp.linspace(0.1, 1.0, 18).reshape(3, 6), jnp.linspace(-1.0, 1.0, 20).reshape(5, 4)
    cases = [(jq.pose.exp, (x,)), (jq.from_6d, (x,)), (jq.shortest_arc, (x[:, :3], x[:, 3:])),
             (jq.slerp, (q, q[::-1], 0.3)), (jq.angle_between, (q, q[::-1])), (jq.log, (q,))]
    for fn, args in cases:
        wrapped, plain = _optimised_hlo(fn, *args), _optimised_hlo(inspect.unwrap(fn), *args)
        assert wrapped == plain, fn.__name__


def test_an_eager_gradient_compiles_a_few_programs_not_one_per_op():
    # before: jax.grad of an eager angle_between ran its ~60 ops one by one, each compiled alone
    a, b = jnp.asarray([0.9, 0.1, -0.3, 0.2]), jnp.asarray([0.5, -0.5, 0.5, 0.4])
    grad = jax.grad(jq.angle_between, argnums=(0, 1))
    names = _compiled_during(lambda: grad(a, b))
    assert 0 < len(names) <= 6 and all("angle_between" in n for n in names), names
    a2, ab, ba = a + 0.01, jnp.stack([a, b]), jnp.stack([b, a])
    assert _compiled_during(lambda: grad(a2, b)) == []  # new values: no compile
    assert _compiled_during(lambda: jax.vmap(grad)(ab, ba)) != []  # a batch: new programs...
    assert _compiled_during(lambda: jax.vmap(grad)(ba, ab)) == []  # ...compiled once


@pytest.mark.compiled_rounding
def test_eager_equals_traced_and_gradients_flow():
    x = jnp.asarray(np.linspace(-1, 1, 18).reshape(3, 6))
    np.testing.assert_array_equal(np.asarray(jq.pose.exp(x)), np.asarray(jax.jit(jq.pose.exp)(x)))
    g = jax.grad(lambda x: jnp.sum(jq.pose.exp(x)))(x)
    assert np.all(np.isfinite(np.asarray(g)))


def test_wrapped_functions_keep_name_signature_and_docstring():
    for fn in (jq.pose.exp, jq.interpolate, jq.mean, jq.shortest_arc):
        raw = inspect.unwrap(fn)
        assert fn is not raw and fn.__name__ == raw.__name__ and fn.__doc__ == raw.__doc__
        assert inspect.signature(fn) == inspect.signature(raw)


def test_concrete_value_checks_still_raise_before_tracing():
    keys = jq.random(jax.random.key(0), 3)
    with pytest.raises(ValueError, match=r"jaxquat\.angular_velocity: `times` must be strictly increasing"):
        jq.angular_velocity(jnp.array([0.0, 2.0, 1.0]), keys, 0.5)
    with pytest.raises(ValueError, match=r"jaxquat\.mean: `weights` must be non-negative"):
        jq.mean(keys, jnp.array([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match=r"jaxquat\.pose\.resample: `times` must be strictly increasing"):
        jq.pose.resample(jnp.array([0.0, 0.0]), jq.pose.identity(2), 0.5)
