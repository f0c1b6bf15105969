"""How the fits' programs are compiled: one program per configuration, with XLA:CPU's loop emitters.

A fit's program is large (an eigen-solver, optimistix's loop, the Newton polish, the diagnostics).
XLA:CPU's default fusion emitters compiled it in 0.7–3.3 s; its loop emitters compile the same
program 23–36 % faster and run it 3–11 % faster in float32, level in float64 (B = 10⁴ problems,
M = 100 and 1000, closed form and the optimistix solvers: `benchmarks/ab_fit_compile.py`,
`benchmarks/results/fit_compile_cpu.md`). First calls of the optimistix fits fell from
2.9–4.2 s to 2.0–3.7 s. Top-level calls on the CPU backend only (`jaxquat._compile`).
"""

from __future__ import annotations

import equinox as eqx

from .._compile import CPU_COMPILER_OPTIONS, _top_level, with_cpu_loop_emitters

__all__ = ["CPU_COMPILER_OPTIONS", "_top_level", "fit_jit"]


def fit_jit(fn):
    """`eqx.filter_jit(fn)`, compiled with `CPU_COMPILER_OPTIONS` for top-level calls on the CPU backend."""
    return with_cpu_loop_emitters(fn, jit=eqx.filter_jit)
