"""Interleaved A/B timing of the primitives: other jaxquat trees against this one.

    git archive db38425 jaxquat | tar -x -C /tmp/pre && mv /tmp/pre/jaxquat /tmp/pre/jaxquat_old
    git archive main jaxquat | tar -x -C /tmp/main && mv /tmp/main/jaxquat /tmp/main/jaxquat_main
    PYTHONPATH=.:/tmp/pre:/tmp/main python benchmarks/ab_hostile.py --against jaxquat_old,jaxquat_main [--n 1000000] [--repeats 25]

(db38425 is the tree before the hostile-input fixes, the baseline of issue #10's 10 % budget;
`--against` defaults to `jaxquat_old` alone. `--jaxlie` adds jaxlie's from_matrix and to_matrix.)

Both versions are jitted and run alternately in one process (the machine is shared, so only
the minimum over the repeats of each is compared; `--cpu` adds rows with the minimum process CPU
time, which other jobs on the machine disturb less than wall time); float32 (`--dtype float64`), N rows. Written for
issue #10 (the cost of the power-of-two rescale and of from_matrix's orthogonality test).
"""

from __future__ import annotations

import argparse
import importlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxquat as new


def _data(n, dtype=np.float32):
    rng = np.random.default_rng(0)
    q0, q1 = rng.normal(size=(2, n, 4)).astype(dtype)
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    v = rng.normal(size=(n, 3)).astype(dtype)
    t = rng.random(n).astype(dtype)
    m = np.asarray(new.to_matrix(q0))
    w, w4, w33 = rng.normal(size=n).astype(dtype), rng.normal(size=(n, 4)).astype(dtype), rng.normal(size=(n, 3, 3)).astype(dtype)
    w3 = rng.normal(size=(n, 3)).astype(dtype)
    p = np.concatenate([np.zeros((n, 1), dtype), 0.5 * v], axis=1)  # pure quaternions, as primitives.py's exp
    return {k: jnp.asarray(x) for k, x in dict(q0=q0, q1=q1, v=v, t=t, m=m, w=w, w3=w3, w4=w4, w33=w33, p=p).items()}


def _grad(fn):
    """The gradient of `sum(fn(*xs) * w)` in every x (as benchmarks/gradients.py)."""
    return lambda *a: jax.grad(lambda *a: jnp.sum(fn(*a[:-1]) * a[-1]), argnums=tuple(range(len(a) - 1)))(*a)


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
    "exp": (lambda jq: jq.exp, "p"),
    "power": (lambda jq: jq.power, "q0 t"),
    "from_rotvec": (lambda jq: jq.from_rotvec, "v"),
    "to_rotvec": (lambda jq: jq.to_rotvec, "q0"),
    "grad rotate": (lambda jq: _grad(jq.rotate), "q0 v w3"),
    "grad losses.chordal": (lambda jq: _grad(jq.losses.chordal), "q0 q1 w"),
    "grad to_matrix": (lambda jq: _grad(jq.to_matrix), "q0 w33"),
    "grad from_matrix": (lambda jq: _grad(jq.from_matrix), "m w4"),
    "grad multiply": (lambda jq: _grad(jq.multiply), "q0 q1 w4"),
    "grad angle_between": (lambda jq: _grad(jq.angle_between), "q0 q1 w"),
    "grad losses.geodesic": (lambda jq: _grad(jq.losses.geodesic), "q0 q1 w"),
    "grad log": (lambda jq: _grad(jq.log), "q0 w4"),
    "grad exp": (lambda jq: _grad(jq.exp), "q0 w4"),
    "grad power": (lambda jq: _grad(jq.power), "q0 t w4"),
    "grad to_rotvec": (lambda jq: _grad(jq.to_rotvec), "q0 w3"),
    "grad slerp": (lambda jq: _grad(jq.slerp), "q0 q1 t w4"),
    "difference": (lambda jq: jq.difference, "q0 q1"),
    "grad difference": (lambda jq: _grad(jq.difference), "q0 q1 w4"),
    "angle": (lambda jq: jq.angle, "q0"),
    "grad angle": (lambda jq: _grad(jq.angle), "q0 w"),
    "angle_squared": (lambda jq: jq.angle_squared, "q0"),
    "grad angle_squared": (lambda jq: _grad(jq.angle_squared), "q0 w"),
    "angle_between_squared": (lambda jq: jq.angle_between_squared, "q0 q1"),
    "grad angle_between_squared": (lambda jq: _grad(jq.angle_between_squared), "q0 q1 w"),
    "losses.geodesic": (lambda jq: jq.losses.geodesic, "q0 q1"),
    "to_axis_angle angle": (lambda jq: lambda a: jq.to_axis_angle(a)[1], "q0"),
    "grad to_axis_angle angle": (lambda jq: _grad(lambda a: jq.to_axis_angle(a)[1]), "q0 w"),
    "grad to_euler xyz": (lambda jq: _grad(lambda a: jq.to_euler(a, "xyz")), "q0 w3"),
    "to_euler ZXZ": (lambda jq: lambda a: jq.to_euler(a, "ZXZ"), "q0"),
    "grad to_euler ZXZ": (lambda jq: _grad(lambda a: jq.to_euler(a, "ZXZ")), "q0 w3"),
    "losses.quaternion_distance": (lambda jq: jq.losses.quaternion_distance, "q0 q1"),
    "grad losses.quaternion_distance": (lambda jq: _grad(jq.losses.quaternion_distance), "q0 q1 w"),
}


JAXLIE = {
    "to_matrix": (lambda a: __import__("jaxlie").SO3(a).as_matrix(), "q0"),
    "from_matrix of rotations": (lambda m: __import__("jaxlie").SO3.from_matrix(m).wxyz, "m"),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=25)
    ap.add_argument("--ops", default=",".join(OPS), help="comma-separated names from OPS (default: all)")
    ap.add_argument("--against", default="jaxquat_old", help="comma-separated module names of other trees")
    ap.add_argument("--jaxlie", action="store_true", help="add jaxlie's to_matrix and from_matrix")
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    ap.add_argument("--cpu", action="store_true", help="also the minimum process CPU time of each (steadier on a loaded machine)")
    args = ap.parse_args()
    others = [(name, importlib.import_module(name)) for name in args.against.split(",")]
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    data = _data(args.n, np.dtype(args.dtype))
    print(f"N = {args.n}, {args.dtype}, min of {args.repeats} interleaved repeats, ms")
    cols = [name for name, _ in others] + ["this branch"] + (["jaxlie"] if args.jaxlie else [])
    ratios = [f"ratio vs {name}" for name, _ in others] + (["ratio vs jaxlie"] if args.jaxlie else [])
    print("| op | " + " | ".join(cols + ratios) + " |\n|" + "---|" * (1 + len(cols) + len(ratios)))
    for name in args.ops.split(","):
        make, names = OPS[name]
        xs = [data[k] for k in names.split()]
        fs = [jax.jit(make(jq)) for _, jq in others] + [jax.jit(make(new))]
        if args.jaxlie:
            fs.append(jax.jit(JAXLIE[name][0]) if name in JAXLIE else None)
        for f in fs:
            if f is not None:
                jax.block_until_ready(f(*xs))
        best, cpu = [np.inf] * len(fs), [np.inf] * len(fs)
        for _ in range(args.repeats):
            for i, f in enumerate(fs):
                if f is None:
                    continue
                c0, t0 = time.process_time(), time.perf_counter()
                jax.block_until_ready(f(*xs))
                best[i] = min(best[i], time.perf_counter() - t0)
                cpu[i] = min(cpu[i], time.process_time() - c0)
        for label, ts in (("", best), (" (CPU)", cpu)) if args.cpu else (("", best),):
            mine = ts[len(others)]
            shown = [f"{1e3 * b:.2f}" if np.isfinite(b) else "—" for b in ts]
            rs = [f"{mine / b:.2f}" if np.isfinite(b) else "—" for i, b in enumerate(ts) if i != len(others)]
            print(f"| {name}{label} | " + " | ".join(shown + rs) + " |", flush=True)


if __name__ == "__main__":
    main()
