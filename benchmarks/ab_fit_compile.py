"""The fits' programs under XLA:CPU's default fusion emitters and its loop emitters, in one process.

    python benchmarks/ab_fit_compile.py [--dtype float32] [--solvers closed,levenberg-marquardt]

Each `fit.pose` program (B = 10⁴ problems, M = 100 and 1000 points) is traced and lowered once,
then compiled twice, with the default options and with `jaxquat._compile.CPU_COMPILER_OPTIONS`;
the two executables run alternately and the minimum of 7 runs of each is shown, beside each
compile time. This is the measurement behind `jaxquat._compile` (issue #11, compile time).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--dtype", default="float32")
    p.add_argument("--solvers", default="closed,levenberg-marquardt,dogleg,bfgs")
    a = p.parse_args()
    if a.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jaxquat as jq
    from jaxquat._compile import CPU_COMPILER_OPTIONS

    rng = np.random.default_rng(1)

    def problem(b, m):
        src = rng.normal(size=(b, m, 3))
        q = rng.normal(size=(b, 1, 4))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        tgt = np.asarray(jq.rotate(jnp.asarray(q), jnp.asarray(src))) + 0.01 * rng.normal(size=src.shape)
        return jnp.asarray(src, a.dtype), jnp.asarray(tgt, a.dtype)

    print(f"{a.dtype}, B = 10^4, fit.pose; ms (min of 7, interleaved) and compile s\n")
    print("| M | solver | default ms | default compile s | loop emitters ms | loop emitters compile s |")
    print("|---|---|---|---|---|---|")
    for m in (100, 1000):
        src, tgt = problem(10_000, m)
        for solver in a.solvers.split(","):
            lowered = jax.jit(lambda s, t, solver=solver: jq.fit.pose(s, t, solver=solver)).trace(src, tgt).lower()
            compiled, compile_s = {}, {}
            for name, options in (("default", None), ("loop", CPU_COMPILER_OPTIONS)):
                t0 = time.perf_counter()
                compiled[name] = lowered.compile(options)
                compile_s[name] = time.perf_counter() - t0
            times = {k: [] for k in compiled}
            for _ in range(7):
                for k, c in compiled.items():
                    t0 = time.perf_counter()
                    jax.block_until_ready(c(src, tgt))
                    times[k].append(time.perf_counter() - t0)
            ms = {k: 1e3 * min(v) for k, v in times.items()}
            print(f"| {m} | {solver} | {ms['default']:.1f} | {compile_s['default']:.2f} | {ms['loop']:.1f} | "
                  f"{compile_s['loop']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
