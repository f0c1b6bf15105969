"""Per-program XLA:CPU compiler options for top-level calls: the loop emitters, for large programs.

XLA:CPU's default fusion emitters compile large programs slowly. Its loop emitters
(`xla_cpu_use_fusion_emitters=False`) compile a fit's program (an eigen-solver, optimistix's
loop, the Newton polish) 23–36 % faster and run it as fast or 3–11 % faster
(`benchmarks/ab_fit_compile.py`), and the eigen-solver's other users likewise: `mean` compiles
1.11 -> 0.46 s, `from_9d` 1.15 -> 0.64 s, `from_matrix` off SO(3) 1.52 -> 0.95 s, each running
as fast or faster at 10⁶ rows (a fresh process each, 2-core host). Small elementwise kernels
run slower with them (rotate's gradient, `angle_between`, `to_euler`, `log` up to 2.5×), so only
those programs take them, and only on the CPU backend.

JAX accepts compiler options only on a top-level program: under a user's `jit`, `grad` or
`hessian` (a `ValueError` there) the function is part of the caller's program and compiles with
the caller's options, so the options are given only to calls made outside every transformation.
"""

from __future__ import annotations

import functools

import jax

try:  # private: whether no trace is active
    from jax._src.core import trace_state_clean as _trace_state_clean
except ImportError:  # a JAX without it: the default options, which are always valid
    _trace_state_clean = None

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def _top_level() -> bool:
    """Whether this call runs outside every JAX transformation (no trace active)."""
    return _trace_state_clean is not None and _trace_state_clean()


_options_known = True  # until XLA says otherwise (a future XLA:CPU may drop the option)


def _unknown_option(error: Exception) -> bool:
    return "No such compile option" in str(error)


def with_cpu_loop_emitters(fn, jit=jax.jit, **jit_kwargs):
    """`jit(fn, **jit_kwargs)`, compiled with `CPU_COMPILER_OPTIONS` for top-level calls on the CPU backend.

    If XLA rejects the options as unknown, every later call takes the default options.
    """
    on_cpu = jit(fn, compiler_options=CPU_COMPILER_OPTIONS, **jit_kwargs)
    default = jit(fn, **jit_kwargs)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        global _options_known
        if _options_known and _top_level() and jax.default_backend() == "cpu":
            try:
                return on_cpu(*args, **kwargs)
            except jax.errors.JaxRuntimeError as error:
                if not _unknown_option(error):
                    raise
                _options_known = False
        return default(*args, **kwargs)

    call.variants = {"cpu_loop_emitters": on_cpu, "default": default}  # for tests
    return call
