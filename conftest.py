"""Strict JAX settings for every test and doctest (optimistix does the same).

Strict dtype promotion catches constants written in the wrong dtype; rank promotion "raise"
catches reliance on implicit broadcasting. x64 is *not* enabled globally: the float32 code paths
(thresholds, series branches) are the ones most likely to be wrong, so tests opt in to float64
through the `dtype` fixture.

Compile time. The suite compiles thousands of small programs (check_grads, solvers) and runs each
on tiny inputs, so LLVM's optimisation passes dominate its time on 2 cores. The tests therefore
compile with `--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true`
(measured ~40 % less wall time on the heaviest tests) unless XLA_FLAGS already names them. This
changes how XLA:CPU schedules and vectorises, not the arithmetic the programs specify; tolerances
cover the rounding differences (FMA contraction). Subprocesses (notebooks, the sharding check,
the CLI) inherit the setting. Benchmarks never use it.
"""

import os

_FAST_COMPILE = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FAST_COMPILE).strip()

import jax  # noqa: E402  (XLA_FLAGS must be set before JAX starts)

jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_platforms", "cpu")
