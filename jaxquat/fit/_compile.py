"""How the fits' programs are compiled: one program per configuration, with XLA:CPU's loop emitters.

A fit's program is large (an eigen-solver, optimistix's loop, the Newton polish, the diagnostics).
XLA:CPU's default fusion emitters compiled it in 0.7–3.3 s; its loop emitters
(`xla_cpu_use_fusion_emitters=False`) compile the same program 23–36 % faster and run it 3–11 %
faster in float32, level in float64 (B = 10⁴ problems, M = 100 and 1000, closed form and the
optimistix solvers: `benchmarks/ab_fit_compile.py`, `benchmarks/results/fit_compile_cpu.md`).
First calls of the optimistix fits fell from 2.9–4.2 s to 2.0–3.7 s. The option is per
program, so only the fits' own programs get it, and only on the CPU backend; the primitives keep
the default (the loop emitters ran rotate's gradient, angle_between and to_euler up to 2.5x
slower).

JAX accepts compiler options only on a top-level program: under a user's `jit`, `grad` or
`hessian` (a `ValueError` there), the fit is part of the caller's program and compiles with the
caller's options, so the options are given only to calls made outside every transformation.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax

try:  # private: whether no trace is active
    from jax._src.core import trace_state_clean as _trace_state_clean
except ImportError:  # a JAX without it: the default options, which are always valid
    _trace_state_clean = None

CPU_COMPILER_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


def _top_level() -> bool:
    """Whether this call runs outside every JAX transformation (no trace active)."""
    return _trace_state_clean is not None and _trace_state_clean()


def fit_jit(fn):
    """`eqx.filter_jit(fn)`, compiled with `CPU_COMPILER_OPTIONS` for top-level calls on the CPU backend."""
    on_cpu = eqx.filter_jit(fn, compiler_options=CPU_COMPILER_OPTIONS)
    default = eqx.filter_jit(fn)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        top_level_cpu = _top_level() and jax.default_backend() == "cpu"
        return (on_cpu if top_level_cpu else default)(*args, **kwargs)

    return call
