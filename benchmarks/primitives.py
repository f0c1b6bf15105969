"""Benchmark jaxquat's primitives against its peers, in one run, on this machine.

    pip install -e ".[bench]"
    python benchmarks/primitives.py                      # N = 1e3, 1e5, 1e6; float32, float64
    python benchmarks/primitives.py --sizes 1000000 --dtypes float32

Prints median milliseconds after compilation (compile time in its own table), the memory floor
(bytes read + written / measured copy bandwidth) and jaxquat's speed-up over the fastest JAX
peer. Peers that are not installed, or fail on an op, show "—".
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("SCIPY_ARRAY_API", "1")  # lets SciPy's Rotation run on JAX arrays too

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64 rows; float32 rows use float32 inputs

from _harness import copy_bandwidth, fmt_ms, load_peer, machine, measure_op, print_table  # noqa: E402

import jaxquat as jq  # noqa: E402

OPS = ["multiply", "rotate", "rotate_one", "slerp", "log", "exp", "grad_slerp"]
# floats read + written per element, for the memory floor
TRAFFIC = {"multiply": 12, "rotate": 10, "rotate_one": 6, "slerp": 13, "log": 8, "exp": 8, "grad_slerp": 26}


def make_data(n, dtype, seed=0):
    rng = np.random.default_rng(seed)
    q0 = rng.normal(size=(n, 4))
    q1 = rng.normal(size=(n, 4))
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    cast = lambda x: np.asarray(x, dtype)  # noqa: E731
    return dict(q0=cast(q0), q1=cast(q1), v=cast(rng.normal(size=(n, 3))), t=cast(rng.random(n)),
                w=cast(rng.normal(size=(n, 4))), p=cast(0.5 * rng.normal(size=(n, 4)) * [0, 1, 1, 1]))


# --- each library: op -> (function, argument names); JAX ones are jitted ------------------------
def jaxquat_ops():
    def loss(a, b, t, w):
        return jnp.sum(jq.slerp(a, b, t) * w)

    return {
        "multiply": (jq.multiply, "q0 q1"),
        "rotate": (jq.rotate, "q0 v"),
        "rotate_one": (lambda a, v: jq.rotate(a[0], v), "q0 v"),
        "slerp": (jq.slerp, "q0 q1 t"),
        "log": (jq.log, "q0"),
        "exp": (jq.exp, "p"),
        "grad_slerp": (jax.grad(loss, argnums=(0, 1, 2)), "q0 q1 t w"),
    }


def jaxlie_ops():
    import jaxlie

    S = jaxlie.SO3

    def slerp(a, b, t):
        a, b = S(a), S(b)
        return (a @ S.exp(t[:, None] * (a.inverse() @ b).log())).wxyz

    def loss(a, b, t, w):
        return jnp.sum(slerp(a, b, t) * w)

    return {
        "multiply": (lambda a, b: (S(a) @ S(b)).wxyz, "q0 q1"),
        "rotate": (lambda a, v: S(a).apply(v), "q0 v"),
        "rotate_one": (lambda a, v: S(a[0]).apply(v), "q0 v"),
        "slerp": (slerp, "q0 q1 t"),
        "log": (lambda a: S(a).log(), "q0"),
        "exp": (lambda p: S.exp(2.0 * p[:, 1:]).wxyz, "p"),
        "grad_slerp": (jax.grad(loss, argnums=(0, 1, 2)), "q0 q1 t w"),
    }


def fastquat_ops():
    from fastquat import Quaternion as Q

    arr = lambda q: jnp.stack([q.w, q.x, q.y, q.z], -1)  # noqa: E731

    def loss(a, b, t, w):
        return jnp.sum(arr(Q.from_array(a).slerp(Q.from_array(b), t)) * w)

    return {
        "multiply": (lambda a, b: Q.from_array(a) * Q.from_array(b), "q0 q1"),
        "rotate": (lambda a, v: Q.from_array(a).rotate_vector(v), "q0 v"),
        "rotate_one": (lambda a, v: Q.from_array(a[0]).rotate_vector(v), "q0 v"),
        "slerp": (lambda a, b, t: Q.from_array(a).slerp(Q.from_array(b), t), "q0 q1 t"),
        "log": (lambda a: Q.from_array(a).log(), "q0"),
        "exp": (lambda p: Q.from_array(p).exp(), "p"),
        "grad_slerp": (jax.grad(loss, argnums=(0, 1, 2)), "q0 q1 t w"),
    }


def scipy_ops(xp_name):
    """SciPy's Rotation, eager, on NumPy arrays or (array API mode) on JAX arrays."""
    from scipy.spatial.transform import Rotation as R

    conv = (lambda x: np.asarray(x)) if xp_name == "numpy" else (lambda x: jnp.asarray(x))  # noqa: E731
    xyzw = lambda q: conv(q[:, [1, 2, 3, 0]])  # noqa: E731

    def prep(names, data):  # Rotation objects are built outside the timed call
        out = []
        for n in names.split():
            out.append(R.from_quat(xyzw(data[n])) if n in ("q0", "q1") else conv(data[n]))
        return out

    ops = {
        "multiply": (lambda a, b: a * b, "q0 q1"),
        "rotate": (lambda a, v: a.apply(v), "q0 v"),
        "rotate_one": (lambda a, v: a[0].apply(v), "q0 v"),
        "slerp": (lambda a, b, t: R.from_rotvec(t[:, None] * (b * a.inv()).as_rotvec()) * a, "q0 q1 t"),
        "log": (lambda a: a.as_rotvec(), "q0"),
        "exp": (lambda p: R.from_rotvec(2.0 * p[:, 1:]), "p"),
    }
    return ops, prep


def npquat_ops():
    import quaternion as nq

    def prep(names, data):
        return [nq.as_quat_array(data[n]) if n in ("q0", "q1", "p") else data[n] for n in names.split()]

    ops = {
        "multiply": (lambda a, b: a * b, "q0 q1"),
        "rotate": (lambda a, v: nq.as_vector_part(a * nq.from_vector_part(v) * a.conj()), "q0 v"),
        "rotate_one": (lambda a, v: nq.rotate_vectors(a[0], v), "q0 v"),
        "slerp": (lambda a, b, t: nq.slerp_evaluate(a, b, t), "q0 q1 t"),
        "log": (lambda a: np.log(a), "q0"),
        "exp": (lambda p: np.exp(p), "p"),
    }
    return ops, prep


JAX_LIBS = {"jaxquat": jaxquat_ops, "jaxlie": jaxlie_ops, "fastquat": fastquat_ops}
EAGER_LIBS = {"scipy": lambda: scipy_ops("numpy"), "scipy-jax": lambda: scipy_ops("jax"), "numpy-quaternion": npquat_ops}


def run(sizes, dtypes, ops, budget):
    bandwidth = copy_bandwidth()
    jax_libs = {k: load_peer(f) for k, f in JAX_LIBS.items()}
    eager_libs = {k: load_peer(f) for k, f in EAGER_LIBS.items()}
    libs = [k for k, v in {**jax_libs, **eager_libs}.items() if v is not None]
    rows, compile_rows = [], []
    for dtype in dtypes:
        for n in sizes:
            data = make_data(n, dtype)
            jdata = {k: jnp.asarray(v) for k, v in data.items()}
            for op in ops:
                times, compiles = measure_op(op, jax_libs, eager_libs, data, jdata, budget)
                floor = TRAFFIC[op] * n * np.dtype(dtype).itemsize / bandwidth
                peers = [times[k] for k in ("jaxlie", "fastquat") if k in times]
                speedup = f"{min(peers) / times['jaxquat']:.1f}×" if peers and "jaxquat" in times else "—"
                ratio = f"{times['jaxquat'] / floor:.1f}×" if "jaxquat" in times else "—"
                rows.append([op, f"{n:.0e}", dtype, *(fmt_ms(times.get(k)) for k in libs), fmt_ms(floor), ratio, speedup])
                if n == max(sizes):
                    compile_rows.append([op, dtype, *(f"{compiles[k]:.2f}" if k in compiles else "—" for k in JAX_LIBS)])
    print(f"\nMachine: {machine()}; copy bandwidth {bandwidth / 1e9:.1f} GB/s\n")
    print("Median ms per call after compilation:\n")
    print_table(["op", "N", "dtype", *libs, "floor", "jq/floor", "jq speed-up vs best JAX peer"], rows)
    print(f"\nCompile time, s (N = {max(sizes):.0e}):\n")
    print_table(["op", "dtype", *JAX_LIBS], compile_rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 100_000, 1_000_000])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    parser.add_argument("--ops", nargs="+", default=OPS, choices=OPS)
    parser.add_argument("--budget", type=float, default=0.5, help="seconds of repeats per cell")
    args = parser.parse_args()
    run(args.sizes, args.dtypes, args.ops, args.budget)


if __name__ == "__main__":
    main()
