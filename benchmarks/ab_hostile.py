"""Interleaved A/B timing of the primitives: another jaxquat tree (`jaxquat_old`) against this one.

    git archive main jaxquat | tar -x -C /tmp/old && mv /tmp/old/jaxquat /tmp/old/jaxquat_old
    PYTHONPATH=.:/tmp/old python benchmarks/ab_hostile.py [--n 1000000] [--repeats 25]

(`git archive db38425 jaxquat` instead of main gives the tree before the hostile-input fixes, the
baseline of issue #10's 10 % budget.)

Both versions are jitted and run alternately in one process (the machine is shared, so only
the minimum over the repeats of each is compared); float32, N rows. Written for issue #10 (the
cost of the power-of-two rescale and of from_matrix's orthogonality test).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import jaxquat_old as old
import numpy as np

import jaxquat as new


def _data(n):
    rng = np.random.default_rng(0)
    q0, q1 = rng.normal(size=(2, n, 4)).astype(np.float32)
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    v = rng.normal(size=(n, 3)).astype(np.float32)
    t = rng.random(n).astype(np.float32)
    m = np.asarray(new.to_matrix(q0))
    return {k: jnp.asarray(x) for k, x in dict(q0=q0, q1=q1, v=v, t=t, m=m).items()}


OPS = {
    "normalize": (lambda jq: jq.normalize, "q0"),
    "rotate": (lambda jq: jq.rotate, "q0 v"),
    "rotate one by N": (lambda jq: lambda a, v: jq.rotate(a[0], v), "q0 v"),
    "multiply": (lambda jq: jq.multiply, "q0 q1"),
    "to_matrix": (lambda jq: jq.to_matrix, "q0"),
    "angle_between": (lambda jq: jq.angle_between, "q0 q1"),
    "slerp": (lambda jq: jq.slerp, "q0 q1 t"),
    "from_matrix of rotations": (lambda jq: jq.from_matrix, "m"),
    "to_euler xyz": (lambda jq: lambda a: jq.to_euler(a, "xyz"), "q0"),
    "losses.chordal": (lambda jq: jq.losses.chordal, "q0 q1"),
    "log": (lambda jq: jq.log, "q0"),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=25)
    ap.add_argument("--ops", default=",".join(OPS))
    args = ap.parse_args()
    data = _data(args.n)
    print(f"N = {args.n}, float32, min of {args.repeats} interleaved repeats, ms")
    print("| op | main | this branch | ratio |\n|---|---|---|---|")
    for name in args.ops.split(","):
        make, names = OPS[name]
        xs = [data[k] for k in names.split()]
        fs = [jax.jit(make(jq)) for jq in (old, new)]
        for f in fs:
            jax.block_until_ready(f(*xs))
        best = [np.inf, np.inf]
        for _ in range(args.repeats):
            for i, f in enumerate(fs):
                t0 = time.perf_counter()
                jax.block_until_ready(f(*xs))
                best[i] = min(best[i], time.perf_counter() - t0)
        print(f"| {name} | {1e3 * best[0]:.2f} | {1e3 * best[1]:.2f} | {best[1] / best[0]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
