"""First call of an eager `jax.grad` through a fit, two source trees side by side, a fresh process per call.

    python benchmarks/ab_eager_grad.py OLD_TREE NEW_TREE [--rounds 2] [--cases levenberg-marquardt:none,...]

Each tree is a directory holding a `jaxquat/` package (e.g. `git archive <commit> jaxquat | tar -x -C
/tmp/old`). For every round and case the two trees run alternately, each in a fresh Python process
with `PYTHONPATH=<tree>`, so that host drift hits both alike (this host's speed varies ~2x over
minutes). Each process times, after JAX's own start, the first `jax.grad` of
`sum(fit.pose(source, target, solver=..., loss=...).quaternion[..., 1])` in the target (16 problems
x 30 points, float32, x64 on as in `fit.py`, whose problem it is), then a second call on new data.
Prints a markdown table: min - max over the rounds.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys

_CHILD = r"""
import sys, time
import jax, jax.numpy as jnp
import jaxquat as jq
assert jq.__file__.startswith(sys.argv[4]), (jq.__file__, sys.argv[4])
sys.path.insert(0, sys.argv[3])
from fit import make_problem
src, tgt, _ = make_problem(16, 30, "float32", seed=1)
js, jt = jnp.asarray(src), jnp.asarray(tgt)
solver, loss = sys.argv[1], None if sys.argv[2] == "none" else sys.argv[2]
objective = lambda t: jnp.sum(jq.fit.pose(js, t, solver=solver, loss=loss).quaternion[..., 1])
later = jax.block_until_ready(jt + 1e-3)
t0 = time.perf_counter(); jax.block_until_ready(jax.grad(objective)(jt)); first = time.perf_counter() - t0
t0 = time.perf_counter(); jax.block_until_ready(jax.grad(objective)(later)); again = time.perf_counter() - t0
print(f"{first} {again}")
"""


def _run(tree, solver, loss):
    env = dict(os.environ, PYTHONPATH=str(tree), JAX_PLATFORMS="cpu")
    here = pathlib.Path(__file__).resolve().parent
    # cwd: `python -c` puts the working directory first on sys.path, before PYTHONPATH
    out = subprocess.run([sys.executable, "-c", _CHILD, solver, loss, str(here), str(pathlib.Path(tree).resolve())], env=env, cwd=tree,
                         capture_output=True, text=True, check=True)
    first, again = map(float, out.stdout.split()[-2:])
    return first, again


def main():
    p = argparse.ArgumentParser()
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--cases", default="levenberg-marquardt:none,levenberg-marquardt:huber,jaxopt-lbfgs:none")
    a = p.parse_args()
    cases = [tuple(c.split(":")) for c in a.cases.split(",")]
    times = {(tree, case): [] for tree in (a.old, a.new) for case in cases}
    for _ in range(a.rounds):
        for case in cases:
            for tree in (a.old, a.new):
                times[tree, case].append(_run(tree, *case))
    span = lambda xs, k, unit: f"{min(x[k] for x in xs) * unit:.{1 if unit == 1 else 0}f}–{max(x[k] for x in xs) * unit:.{1 if unit == 1 else 0}f}"  # noqa: E731
    print(f"\n`jax.grad` through an eager `fit.pose`, 16 x 30 float32, fresh processes, {a.rounds} rounds alternating:\n")
    print("| solver | loss | old: first call, s | new: first call, s | old: second call, ms | new: second call, ms |")
    print("|---|---|---|---|---|---|")
    for case in cases:
        old, new = times[a.old, case], times[a.new, case]
        print(f"| {case[0]} | {case[1]} | {span(old, 0, 1)} | {span(new, 0, 1)} | {span(old, 1, 1e3)} | "
              f"{span(new, 1, 1e3)} |")


if __name__ == "__main__":
    main()
