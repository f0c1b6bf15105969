"""Per-program XLA:CPU compiler options for top-level calls: the loop emitters, for large programs and small calls.

XLA:CPU's default fusion emitters compile large programs slowly. Its loop emitters
(`xla_cpu_use_fusion_emitters=False`) compile a fit's program (an eigen-solver, optimistix's
loop, the Newton polish) 23–36 % faster and run it as fast or 3–11 % faster
(`benchmarks/ab_fit_compile.py`), and the eigen-solver's other users likewise: `mean` compiles
1.11 -> 0.46 s, `from_9d` 1.15 -> 0.64 s, `from_matrix` off SO(3) 1.52 -> 0.95 s, each running
as fast or faster at 10⁶ rows (a fresh process each, 2-core host). Small elementwise kernels
run slower with them at large batches (rotate's gradient, `angle_between`, `to_euler`, `log` up to
2.5× at 10⁶ rows), so the other public functions take them only for small top-level calls
(`small_call`: every array ≤ `SMALL_CALL_SIZE` elements), where compiling is the whole cost of a
first call and the kernels run as fast. First eager calls at 10³ rows, a fresh process each,
medians of three, default options -> loop emitters: slerp 0.77 -> 0.57 s, power 0.77 -> 0.71 s,
to_euler 0.58 -> 0.48 s, angle_between 0.50 -> 0.33 s, exp 0.54 -> 0.29 s, log 0.44 -> 0.40 s,
from_euler 0.49 -> 0.32 s, to_rotvec 0.33 -> 0.26 s (2-core host, 2026-12-24, about half as fast
as the host of the README's earlier numbers). The price is the choice itself, made on every
top-level call: 5–12 µs on a ~25 µs eager dispatch. Only on the CPU backend.

JAX accepts compiler options only on a top-level program: under a user's `jit`, `grad` or
`hessian` (a `ValueError` there) the function is part of the caller's program and compiles with
the caller's options, so the options are given only to calls made outside every transformation.

Small calls of the programs that compile slowly (the eigen-solver's users and the fits) also skip
LLVM's optimisations (`CPU_QUICK_COMPILE_OPTIONS`, measured beside it).
"""

from __future__ import annotations

import functools

import jax

try:  # private: whether no trace is active
    from jax._src.core import trace_state_clean as _trace_state_clean
except ImportError:  # a JAX without it: the default options, which are always valid
    _trace_state_clean = None

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}

# Small calls of the programs that are slow to compile (the eigen-solver's users, the fits) also
# skip LLVM's optimisations: the test suite's settings (conftest.py), under which every result of
# the suite is checked. Compile time, loop emitters -> these, 16 problems x 30 points, float32:
# fit.pose Levenberg-Marquardt 2.35 -> 0.90 s, dogleg 2.18 -> 0.83, Gauss-Newton 1.50 -> 0.70,
# BFGS 1.73 -> 0.91, jaxopt Gauss-Newton 3.39 -> 1.20, jaxopt L-BFGS 5.47 -> 3.33, the closed form
# 0.65 -> 0.27; from_matrix at 10^3 rows 0.77 -> 0.24 s, mean 0.25 -> 0.16 s. The fits then run
# 0.1-0.2 ms slower per call (0.20 -> 0.36 ms for LM), from_matrix 30 -> 107 µs, the same steps and
# answers to float32 rounding. At 10^4 x 100 the LM program ran 8x slower (20 -> 165 ms), why only
# small calls take them. The other primitives save 0.03-0.09 s of a 0.1-0.2 s compile and would
# run 30-130 µs slower per call: they keep `CPU_COMPILER_OPTIONS` (2-core host, 2026-12-24).
CPU_QUICK_COMPILE_OPTIONS = {
    **CPU_COMPILER_OPTIONS,
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
}

# A call is small at or below this many elements in every array argument (1024 quaternions).
# Measured per call at 1024 quaternions, loop emitters against the default: log 260 vs 331 µs,
# to_euler 211 vs 225, slerp 208 vs 268, angle_between 222 vs 263, power 326 vs 368 (level within
# the noise); at 4096 quaternions the loop emitters ran 15-40 % slower (2-core host, 2026-12-24).
SMALL_CALL_SIZE = 2**12


def small_call(args, kwargs) -> bool:
    """Whether every array among the call's arguments has at most `SMALL_CALL_SIZE` elements.

    Arguments are read one by one (a `tree_leaves` of the whole call cost 12 µs per call, most of
    an eager dispatch); only a container argument is flattened.
    """
    for x in (*args, *kwargs.values()) if kwargs else args:
        size = getattr(x, "size", None)
        if size is None:
            if x is None or isinstance(x, (bool, int, float, complex, str)):
                continue
            if any(getattr(leaf, "size", 1) > SMALL_CALL_SIZE for leaf in jax.tree_util.tree_leaves(x)):
                return False
        elif size > SMALL_CALL_SIZE:
            return False
    return True


def _top_level() -> bool:
    """Whether this call runs outside every JAX transformation (no trace active)."""
    return _trace_state_clean is not None and _trace_state_clean()


def runs_at_top_level(args, kwargs) -> bool:
    """Whether a jit called with these arguments runs as a top-level program: outside every
    transformation, or with only concrete arguments under transformations that hand concrete
    values on to the enclosing evaluation (a `custom_jvp` rule inside an eager `jax.grad`,
    `jax.jvp` or `jax.jacfwd`: its primals are concrete, the trace is the partial evaluator's,
    batcher's or JVP's, and each binds a primitive with no tracer among its inputs one level
    up). Not under a staging trace (a user's `jit`), where even concrete arguments are staged."""
    if _top_level():
        return True
    if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves((args, kwargs))):
        return False
    return evaluated_context()


def evaluated_context() -> bool:
    """Whether the traces active here all end in evaluation: no staging trace (a `jit`'s) among
    them, and no named axes (eager `grad`, `jvp`, `vmap` and the like, outside every `jit`)."""
    try:  # private: the chain of traces below this one, and the axis environment
        from jax._src import core
        from jax._src.interpreters.partial_eval import DynamicJaxprTrace
    except ImportError:
        return False
    trace = core.trace_ctx.trace
    while trace is not core.eval_trace:
        if isinstance(trace, DynamicJaxprTrace) or not hasattr(trace, "parent_trace"):
            return False  # staged (a jit's trace), or a trace of unknown kind
        trace = trace.parent_trace
    return core.trace_ctx.axis_env is core.top_axis_env


_options_known = True  # until XLA says otherwise (a future XLA:CPU may drop the option)


def _unknown_option(error: Exception) -> bool:
    return "No such compile option" in str(error)


def with_cpu_loop_emitters(fn, jit=jax.jit, when=None, quick_when=None, **jit_kwargs):
    """`jit(fn, **jit_kwargs)`, compiled with `CPU_COMPILER_OPTIONS` for top-level calls on the CPU backend.

    `when(args, kwargs)`, if given, must also hold (e.g. `small_call`). Calls for which
    `quick_when(args, kwargs)` holds compile with `CPU_QUICK_COMPILE_OPTIONS` instead. If XLA
    rejects the options as unknown, every later call takes the default options.
    """
    variants = {
        "cpu_loop_emitters": jit(fn, compiler_options=CPU_COMPILER_OPTIONS, **jit_kwargs),
        "cpu_quick_compile": jit(fn, compiler_options=CPU_QUICK_COMPILE_OPTIONS, **jit_kwargs),
        "default": jit(fn, **jit_kwargs),
    }

    def choose(*args, _evaluated_call=False, **kwargs) -> str:
        """The name of the variant that this call takes."""
        top = runs_at_top_level(args, kwargs) if _evaluated_call else _top_level()
        if not (_options_known and top and jax.default_backend() == "cpu"):
            return "default"
        if quick_when is not None and quick_when(args, kwargs):
            return "cpu_quick_compile"
        return "cpu_loop_emitters" if when is None or when(args, kwargs) else "default"

    def run(chosen, args, kwargs):
        global _options_known
        if chosen != "default":
            try:
                return variants[chosen](*args, **kwargs)
            except jax.errors.JaxRuntimeError as error:
                if not _unknown_option(error):
                    raise
                _options_known = False
        return variants["default"](*args, **kwargs)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        return run(choose(*args, **kwargs), args, kwargs)

    def evaluated(*args, **kwargs):
        """`call`, taking the options also where concrete arguments are evaluated under a
        transformation (`runs_at_top_level`: inside a `custom_jvp` rule of an eager derivative)."""
        return run(choose(*args, _evaluated_call=True, **kwargs), args, kwargs)

    call.variants, call.choose, call.evaluated = variants, choose, evaluated  # `choose` for tests
    return call
