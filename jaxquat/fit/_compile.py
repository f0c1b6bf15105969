"""How the fits' programs are compiled: one program per configuration (`eqx.filter_jit`), with
XLA:CPU's loop emitters for top-level CPU calls (`jaxquat._compile`: a fit's program compiles
23–36 % faster that way; first calls of the optimistix fits fell from 2.9–4.2 s to 2.0–3.7 s),
and for small calls without LLVM's optimisations."""

from __future__ import annotations

import equinox as eqx

from .._compile import small_call, with_cpu_loop_emitters


def fit_jit(fn):
    """`eqx.filter_jit(fn)`, with XLA:CPU's loop emitters for top-level calls on the CPU backend, and
    for small ones (`small_call`) no LLVM optimisations either (`CPU_QUICK_COMPILE_OPTIONS`: a
    Levenberg–Marquardt fit of 16 × 30 points compiles 2.35 -> 0.90 s and runs 0.2 ms slower)."""
    return with_cpu_loop_emitters(fn, jit=eqx.filter_jit, quick_when=small_call)
