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
    from jaxquat._compile import CPU_COMPILER_OPTIONS

    x = jnp.asarray(np.linspace(-1, 1, 18).reshape(3, 6))
    # a small eager call compiles with the loop emitters (`_compile.small_call`): bit for bit the
    # program a user's jit with those options gives; with the caller's default options, the same
    # to rounding
    eager = np.asarray(jq.pose.exp(x))
    options = {"compiler_options": CPU_COMPILER_OPTIONS} if jax.default_backend() == "cpu" else {}
    np.testing.assert_array_equal(eager, np.asarray(jax.jit(jq.pose.exp, **options)(x)))
    np.testing.assert_allclose(eager, np.asarray(jax.jit(jq.pose.exp)(x)), rtol=1e-6, atol=1e-7)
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


def test_concrete_weights_closed_over_inside_a_jit_are_checked_not_staged():
    # a concrete JAX array of weights captured by a user's jit: the check once reduced it with jnp,
    # which stages inside the jit, and bool() of the tracer raised TracerBoolConversionError
    keys = jq.random(jax.random.key(0), 3)
    src = jnp.asarray(np.random.default_rng(0).normal(size=(6, 3)), jnp.float32)
    good, bad = jnp.ones(6).at[2].set(0.0), jnp.ones(6).at[2].set(-1.0)
    good3, bad3 = good[:3], bad[:3]  # sliced outside the jit: concrete inside it
    assert bool(jnp.all(jnp.isfinite(jax.jit(lambda t: jq.fit.pose(src, t, good).quaternion)(src))))
    assert bool(jnp.all(jnp.isfinite(jax.jit(lambda k: jq.mean(k, good3))(keys))))
    with pytest.raises(ValueError, match=r"jaxquat\.fit\.pose: `weights` must be non-negative"):
        jax.jit(lambda t: jq.fit.pose(src, t, bad).quaternion)(src)
    with pytest.raises(ValueError, match=r"jaxquat\.mean: `weights` must be non-negative"):
        jax.jit(lambda k: jq.mean(k, bad3))(keys)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the options are XLA:CPU's")
def test_eigen_solver_users_compile_top_level_calls_with_loop_emitters_and_run_in_every_context():
    # mean, from_matrix, from_9d, matrix_from_9d and pose.from_matrix compile top-level CPU calls
    # with XLA:CPU's loop emitters (`jaxquat._compile`: half the compile time, the same speed);
    # JAX refuses compiler options on a nested program, so under jit, vmap, grad and hessian the
    # caller's program (and options) must be used, and every context must agree
    rng = np.random.default_rng(11)
    q = jnp.asarray(rng.normal(size=(5, 4)), jnp.float32)
    m = 1.3 * jq.to_matrix(q) + jnp.asarray(0.01 * rng.normal(size=(5, 3, 3)), jnp.float32)  # off SO(3), det > 0
    assert np.all(np.linalg.det(np.asarray(m)) > 0)
    poses = jnp.zeros((5, 4, 4), jnp.float32).at[:, :3, :3].set(jq.to_matrix(q)).at[:, :3, 3].set(1.0).at[:, 3, 3].set(1.0)
    cases = [(jq.mean, q), (jq.from_matrix, m), (jq.from_9d, m.reshape(5, 9)), (jq.matrix_from_9d, m.reshape(5, 9)),
             (jq.pose.from_matrix, poses)]
    for fn, x in cases:
        variants = fn.jitted.variants
        before = {k: v._cache_size() for k, v in variants.items()}
        top = fn(x)  # small: without LLVM's optimisations too (`_compile.CPU_QUICK_COMPILE_OPTIONS`)
        after = {k: v._cache_size() for k, v in variants.items()}
        assert after == {k: before[k] + (k == "cpu_quick_compile") for k in before}, fn.__name__
        np.testing.assert_allclose(jax.jit(fn)(x), top, atol=2e-6, err_msg=fn.__name__)
        # nested, the call is the default variant, bound into the caller's program without options
        (eqn,) = jax.make_jaxpr(fn)(x).jaxpr.eqns
        assert eqn.params["compiler_options_kvs"] == (), fn.__name__
        if fn is not jq.mean:
            np.testing.assert_allclose(jax.vmap(fn)(x), top, atol=2e-6, err_msg=fn.__name__)
        grad = jax.grad(lambda x, fn=fn: jnp.sum(fn(x)[..., 1]))(x)
        assert np.all(np.isfinite(np.asarray(grad))) and np.any(np.asarray(grad) != 0), fn.__name__
    hess = jax.hessian(lambda x: jq.from_matrix(x)[1])(m[0])
    assert hess.shape == (3, 3, 3, 3) and np.all(np.isfinite(np.asarray(hess)))
    # above the small-call limit, the loop emitters with LLVM's optimisations; the two agree
    from jaxquat import _compile

    n = _compile.SMALL_CALL_SIZE // 9 + 1
    big = 1.3 * jq.to_matrix(jnp.asarray(rng.normal(size=(n, 4)), jnp.float32))
    assert jq.from_matrix.jitted.choose(big) == "cpu_loop_emitters"
    assert jq.from_matrix.jitted.choose(big[: n - 1]) == "cpu_quick_compile"
    np.testing.assert_allclose(jq.from_matrix(big)[: n - 1], jq.from_matrix(big[: n - 1]), rtol=0, atol=4e-7)


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the options are XLA:CPU's")
def test_small_top_level_fits_compile_quickly_and_agree_with_the_optimised_program():
    # a small fit's first call is all compile time: it skips LLVM's optimisations
    # (`_compile.CPU_QUICK_COMPILE_OPTIONS`); large fits keep them (the LM program ran 8x slower
    # without); nested calls take the caller's options. All give the same fit to rounding.
    from jaxquat import _compile
    from jaxquat.fit._api import _fit_jit

    rng = np.random.default_rng(13)
    m = _compile.SMALL_CALL_SIZE // (3 * 8)  # points per problem at the limit, for 8 problems
    src = jnp.asarray(rng.normal(size=(9, m, 3)), jnp.float32)
    q = jq.random(jax.random.key(3), (9,))
    tgt = jq.rotate(q[:, None], src) + jnp.asarray(0.01 * rng.normal(size=src.shape), jnp.float32)
    kw = dict(translation=True, scale=False, solver="levenberg-marquardt", loss=None, loss_scale=1.0, irls_steps=10,
              init=None, max_steps=100, rtol=None, atol=None, covariance=False, residuals=False, throw=False)
    w = jnp.ones(src.shape[:-1], jnp.float32)
    assert _fit_jit.choose("pose", src[:8], tgt[:8], w[:8], **kw) == "cpu_quick_compile"
    assert _fit_jit.choose("pose", src, tgt, w, **kw) == "cpu_loop_emitters"
    small = jq.fit.pose(src[:8], tgt[:8], solver="levenberg-marquardt")
    large = jq.fit.pose(src, tgt, solver="levenberg-marquardt")
    nested = jax.jit(lambda a, b: jq.fit.pose(a, b, solver="levenberg-marquardt"))(src[:8], tgt[:8])
    for other in (large, nested):
        assert float(jnp.max(jq.angle_between(small.quaternion, other.quaternion[:8]))) < 1e-6
        np.testing.assert_array_equal(small.steps, other.steps[:8])
    assert bool(jnp.all(small.converged)) and float(jnp.max(jq.angle_between(small.quaternion, q[:8]))) < 1e-2


def test_an_xla_without_the_loop_emitter_option_falls_back_to_the_default_options(monkeypatch):
    # a future XLA:CPU may drop `xla_cpu_use_fusion_emitters`: XLA then rejects the option at
    # compile time, and every top-level call must go on with the default options
    from jaxquat import _compile

    monkeypatch.setattr(_compile, "CPU_COMPILER_OPTIONS", {"xla_cpu_no_such_option_here": False})
    monkeypatch.setattr(_compile, "_options_known", True)
    double = _compile.with_cpu_loop_emitters(lambda x: 2.0 * x)
    assert float(double(jnp.float32(1.5))) == 3.0
    assert _compile._options_known is False
    assert float(double(jnp.float32(2.0))) == 4.0


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the options are XLA:CPU's")
def test_small_top_level_calls_take_the_loop_emitters_and_large_ones_the_default():
    # the other public functions compile small top-level calls with the loop emitters (a first
    # call is all compile time) and large ones with the default options (faster kernels)
    from jaxquat import _compile

    rng = np.random.default_rng(12)
    limit = _compile.SMALL_CALL_SIZE // 4  # quaternions per array at the limit
    for n, variant in ((7, "cpu_loop_emitters"), (limit, "cpu_loop_emitters"), (limit + 1, "default")):
        q0, q1 = (jnp.asarray(rng.normal(size=(n, 4)), jnp.float32) for _ in range(2))
        variants = jq.slerp.jitted.variants
        before = {k: v._cache_size() for k, v in variants.items()}
        top = jq.slerp(q0, q1, 0.3)
        after = {k: v._cache_size() for k, v in variants.items()}
        assert after == {k: before[k] + (k == variant) for k in before}, n  # never the quick one
        # the two programs agree to rounding (they need not be bit-identical)
        np.testing.assert_allclose(jax.jit(jq.slerp)(q0, q1, 0.3), top, rtol=0, atol=4e-7)
    # a static option and a Python scalar count as one element each; nested calls: no options
    assert _compile.small_call((np.zeros((limit, 4)), "xyz", 0.5), {})
    assert not _compile.small_call((np.zeros(3),), {"points": np.zeros((limit + 1, 4))})
    (eqn,) = jax.make_jaxpr(jq.to_euler, static_argnums=1)(jnp.ones((3, 4)), "xyz").jaxpr.eqns
    assert eqn.params["compiler_options_kvs"] == ()


def test_concrete_arguments_are_evaluated_inside_derivative_rules_but_not_under_a_staging_trace():
    # `_compile.runs_at_top_level`: a jit called with these arguments runs as a top-level program, so it
    # may take compiler options (JAX raises ValueError for them on a staged, nested program)
    from jaxquat._compile import runs_at_top_level

    seen = []

    @jax.custom_jvp
    def f(x):
        return 2.0 * x

    @f.defjvp
    def rule(primals, tangents):
        seen.append(runs_at_top_level(primals, {}))
        return f(*primals), 2.0 * tangents[0]

    x = jnp.arange(3.0)
    assert runs_at_top_level((x,), {})
    cases = [("grad", lambda: jax.grad(lambda x: f(x).sum())(x), True),
             ("jvp", lambda: jax.jvp(f, (x,), (x,)), True),
             ("jacfwd", lambda: jax.jacfwd(f)(x), True),
             ("jacrev", lambda: jax.jacrev(f)(x), True),
             ("jit(grad)", lambda: jax.jit(jax.grad(lambda x: f(x).sum()))(x), False),
             ("vmap(grad), batched", lambda: jax.vmap(jax.grad(lambda x: f(x).sum()))(x[:, None]), False),
             # a concrete constant under a user's jit is staged all the same
             ("grad of a constant under jit", lambda: jax.jit(lambda: jax.grad(lambda x: f(x).sum())(x))(), False)]
    for name, call, expected in cases:
        seen.clear()
        jax.block_until_ready(call())
        assert seen == [expected], name
    inside = []  # concrete arguments inside a user's jit
    jax.jit(lambda x: inside.append(runs_at_top_level((jnp.ones(2),), {})) or x)(1.0)
    assert inside == [False]


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the options are XLA:CPU's")
@pytest.mark.parametrize("loss", [None, "cauchy"])
def test_an_eager_gradient_through_an_iterative_fit_finds_the_answer_in_a_top_level_program(loss, monkeypatch):
    # the derivative rule (`fit._api._fit_iterative`) runs the solver in a program of its own with
    # the fits' compiler options (before: the whole fit compiled under the transformation with
    # XLA's defaults, most of the first call), and differentiates the fit given that answer: the
    # same derivatives as central differences, in both modes.
    from jaxquat.fit import _api

    rng = np.random.default_rng(5)
    src = rng.normal(size=(3, 12, 3))
    q = np.asarray(jq.random(jax.random.key(4), (3,)))
    tgt = np.asarray(jq.rotate(q[:, None], src)) + 0.05 * rng.normal(size=src.shape) + 0.3
    src, tgt = jnp.asarray(src, jnp.float32), jnp.asarray(tgt, jnp.float32)
    opts = dict(solver="levenberg-marquardt", loss=loss, loss_scale=0.1)

    def objective(t):
        r = jq.fit.pose(src, t, **opts)
        return jnp.sum(r.quaternion[..., 1:] * jnp.arange(1.0, 4.0)[None, :]) + jnp.sum(r.translation) + jnp.sum(r.rms)

    calls = []
    quick = _api._linearized_jit.variants["cpu_quick_compile"]
    monkeypatch.setitem(_api._linearized_jit.variants, "cpu_quick_compile",
                        lambda *a, **k: calls.append(1) or quick(*a, **k))
    eager = jax.grad(objective)(tgt)
    assert calls == [1]  # the search and the pullback's residuals: one program, the fits' options
    # forward mode, eager: the same rule (traced, the rule is the one every jitted test checks)
    direction = jnp.asarray(rng.normal(size=src.shape), jnp.float32)
    _, tangent = jax.jvp(objective, (tgt,), (direction,))
    np.testing.assert_allclose(float(tangent), float(jnp.sum(eager * direction)), rtol=1e-4)
    # against central differences, in float64 arithmetic on the float32 fit's answer: the fit's
    # answer is exact to ~1e-7, steps of 1e-3 resolve the derivative to ~1e-4
    h = 1e-3
    central = (objective(tgt + h * direction) - objective(tgt - h * direction)) / (2 * h)
    np.testing.assert_allclose(float(tangent), float(central), rtol=2e-2, atol=1e-3)
