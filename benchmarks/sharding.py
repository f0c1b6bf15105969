"""Throughput of `jaxquat.fit.pose` with the batch sharded over 1, 2 and 4 host devices.

    python benchmarks/sharding.py                    # B = 10^5 problems of M = 100 points, float32
    python benchmarks/sharding.py --batch 20000 --devices 1 2

Each device count runs in its own process (XLA fixes the number of host devices at start-up,
`XLA_FLAGS=--xla_force_host_platform_device_count=N`), with the batch placed by
`NamedSharding(mesh, P("batch"))` and the fit jitted; compile time is reported apart. On a
machine with C cores, N host devices share those C cores: beyond N = C the extra devices only
add scheduling, which this table shows rather than hides. On GPUs or several hosts the same
code runs with a mesh over real devices (README, "Sharding").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import json, sys
import jax, jax.numpy as jnp
from jax.sharding import NamedSharding, PartitionSpec as P
sys.path.insert(0, {here!r})
from _harness import time_jax
import jaxquat as jq
b, m, solver = {batch}, {points}, {solver!r}
mesh = jax.make_mesh((jax.device_count(),), ("batch",))
k = jax.random.split(jax.random.key(0), 3)
src = jax.random.normal(k[0], (b, m, 3))
tgt = jq.rotate(jq.random(k[1], (b,))[:, None], src) + 0.01 * jax.random.normal(k[2], (b, m, 3))
with jax.set_mesh(mesh):
    src, tgt = (jax.device_put(x, NamedSharding(mesh, P("batch"))) for x in (src, tgt))
    fit = lambda s, t: jq.fit.pose(s, t, solver=solver).quaternion
    run_s, compile_s = time_jax(fit, src, tgt, budget=3.0)
print(json.dumps(dict(devices=jax.device_count(), run_s=run_s, compile_s=compile_s)))
"""


def measure(devices, batch, points, solver):
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu"}
    here = os.path.dirname(os.path.abspath(__file__))
    code = CHILD.format(here=here, batch=batch, points=points, solver=solver)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _harness import fmt_ms, machine, print_table

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=100_000)
    parser.add_argument("--points", type=int, default=100)
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--solvers", nargs="+", default=["closed"])
    args = parser.parse_args()
    print(f"# fit.pose sharded over host devices: B = {args.batch}, M = {args.points}, float32 — {machine()}")
    rows = []
    for solver in args.solvers:
        for n in args.devices:
            r = measure(n, args.batch, args.points, solver)
            rows.append([solver, n, fmt_ms(r["run_s"]), f"{args.batch / r['run_s']:,.0f}", f"{r['compile_s']:.2f}"])
    print_table(["solver", "devices", "ms per call", "problems / s", "compile s"], rows)


if __name__ == "__main__":
    main()
