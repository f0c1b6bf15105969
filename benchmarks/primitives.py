"""Benchmark jaxquat's primitives against its peers, in one run, on this machine.

    pip install -e ".[bench]"
    python benchmarks/primitives.py                      # N = 1e3, 1e5, 1e6; float32, float64
    python benchmarks/primitives.py --sizes 1000000 --dtypes float32

Prints median milliseconds after compilation (compile time in its own table), the floor (a fused
elementwise XLA loop over the same bytes as jaxquat's op, `_harness.floor_fn`, timed in the same
run), jaxquat's time over it, and its speed-up over the fastest JAX peer; then a gradient table:
`jax.grad` of `sum(op(x) * w)` for jaxquat beside its forward and beside jaxlie's and fastquat's
gradients. Peers that are not installed, or fail on an op, show "—".
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("SCIPY_ARRAY_API", "1")  # lets SciPy's Rotation run on JAX arrays too

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64 rows; float32 rows use float32 inputs

from _harness import fmt_ms, load_peer, machine, measure_op, print_table, time_floor  # noqa: E402

import jaxquat as jq  # noqa: E402

FORWARD = ["multiply", "rotate", "rotate_one", "slerp", "log", "exp", "power", "from_rotvec", "to_rotvec"]
# gradients of sum(op(...) * w) with respect to every floating input: "grad_" + op
GRADIENT = ["slerp", "log", "exp", "power", "from_rotvec", "to_rotvec"]
OPS = FORWARD + ["grad_" + op for op in GRADIENT]


def make_data(n, dtype, seed=0):
    rng = np.random.default_rng(seed)
    q0 = rng.normal(size=(n, 4))
    q1 = rng.normal(size=(n, 4))
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    cast = lambda x: np.asarray(x, dtype)  # noqa: E731
    return dict(q0=cast(q0), q1=cast(q1), v=cast(rng.normal(size=(n, 3))), t=cast(rng.random(n)),
                w=cast(rng.normal(size=(n, 4))), w3=cast(rng.normal(size=(n, 3))),
                p=cast(0.5 * rng.normal(size=(n, 4)) * [0, 1, 1, 1]))


def with_gradients(ops):
    """Add `grad_<op>` = grad of `sum(op(*args) * w)` in every argument, for the ops in GRADIENT."""
    for op in GRADIENT:
        if op not in ops:
            continue
        fn, names = ops[op]
        weight = "w3" if op == "to_rotvec" else "w"

        def loss(*args, fn=fn):
            out = fn(*args[:-1])
            return jnp.sum(jnp.stack([out.w, out.x, out.y, out.z], -1) * args[-1]) if hasattr(out, "w") else jnp.sum(out * args[-1])

        ops["grad_" + op] = (jax.grad(loss, argnums=tuple(range(len(names.split())))), f"{names} {weight}")
    return ops


# --- each library: op -> (function, argument names); JAX ones are jitted ------------------------
def jaxquat_ops():
    return with_gradients({
        "multiply": (jq.multiply, "q0 q1"),
        "rotate": (jq.rotate, "q0 v"),
        "rotate_one": (lambda a, v: jq.rotate(a[0], v), "q0 v"),
        "slerp": (jq.slerp, "q0 q1 t"),
        "log": (jq.log, "q0"),
        "exp": (jq.exp, "p"),
        "power": (jq.power, "q0 t"),
        "from_rotvec": (jq.from_rotvec, "v"),
        "to_rotvec": (jq.to_rotvec, "q0"),
    })


def jaxlie_ops():
    import jaxlie

    S = jaxlie.SO3

    def slerp(a, b, t):
        a, b = S(a), S(b)
        return (a @ S.exp(t[:, None] * (a.inverse() @ b).log())).wxyz

    return with_gradients({
        "multiply": (lambda a, b: (S(a) @ S(b)).wxyz, "q0 q1"),
        "rotate": (lambda a, v: S(a).apply(v), "q0 v"),
        "rotate_one": (lambda a, v: S(a[0]).apply(v), "q0 v"),
        "slerp": (slerp, "q0 q1 t"),
        "log": (lambda a: jnp.pad(0.5 * S(a).log(), ((0, 0), (1, 0))), "q0"),  # as a quaternion log
        "exp": (lambda p: S.exp(2.0 * p[:, 1:]).wxyz, "p"),
        "power": (lambda a, t: S.exp(t[:, None] * S(a).log()).wxyz, "q0 t"),
        "from_rotvec": (lambda v: S.exp(v).wxyz, "v"),
        "to_rotvec": (lambda a: S(a).log(), "q0"),
    })


def fastquat_ops():
    from fastquat import Quaternion as Q

    arr = lambda q: jnp.stack([q.w, q.x, q.y, q.z], -1)  # noqa: E731

    return with_gradients({
        "multiply": (lambda a, b: Q.from_array(a) * Q.from_array(b), "q0 q1"),
        "rotate": (lambda a, v: Q.from_array(a).rotate_vector(v), "q0 v"),
        "rotate_one": (lambda a, v: Q.from_array(a[0]).rotate_vector(v), "q0 v"),
        "slerp": (lambda a, b, t: arr(Q.from_array(a).slerp(Q.from_array(b), t)), "q0 q1 t"),
        "log": (lambda a: arr(Q.from_array(a).log()), "q0"),
        "exp": (lambda p: arr(Q.from_array(p).exp()), "p"),
        "power": (lambda a, t: arr(Q.from_array(a) ** t), "q0 t"),
    })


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
    jax_libs = {k: load_peer(f) for k, f in JAX_LIBS.items()}
    eager_libs = {k: load_peer(f) for k, f in EAGER_LIBS.items()}
    libs = [k for k, v in {**jax_libs, **eager_libs}.items() if v is not None]
    rows, compile_rows, grad_rows = [], [], []
    for dtype in dtypes:
        for n in sizes:
            data = make_data(n, dtype)
            jdata = {k: jnp.asarray(v) for k, v in data.items()}
            forward = {}
            for op in ops:
                times, compiles = measure_op(op, jax_libs, eager_libs, data, jdata, budget)
                fn, names = jax_libs["jaxquat"][op]
                floor = time_floor(fn, *(jdata[k] for k in names.split()), budget=budget)
                peers = [times[k] for k in ("jaxlie", "fastquat") if k in times]
                speedup = f"{min(peers) / times['jaxquat']:.1f}×" if peers and "jaxquat" in times else "—"
                ratio = f"{times['jaxquat'] / floor:.1f}×" if "jaxquat" in times else "—"
                rows.append([op, f"{n:.0e}", dtype, *(fmt_ms(times.get(k)) for k in libs), fmt_ms(floor), ratio, speedup])
                if n == max(sizes):
                    compile_rows.append([op, dtype, *(f"{compiles[k]:.2f}" if k in compiles else "—" for k in JAX_LIBS)])
                forward[op] = times
                if op.startswith("grad_") and op[5:] in forward and "jaxquat" in times:
                    fwd, peer_grads = forward[op[5:]].get("jaxquat"), [times.get(k) for k in ("jaxlie", "fastquat")]
                    best = min((g for g in peer_grads if g), default=None)
                    grad_rows.append([op[5:], f"{n:.0e}", dtype, fmt_ms(fwd), fmt_ms(times["jaxquat"]),
                                      f"{times['jaxquat'] / fwd:.1f}×" if fwd else "—", *(fmt_ms(g) for g in peer_grads),
                                      f"{best / times['jaxquat']:.1f}×" if best else "—"])
    print(f"\nMachine: {machine()}\n")
    print("Median ms per call after compilation (floor: a fused elementwise loop over the same bytes, same run):\n")
    print_table(["op", "N", "dtype", *libs, "floor", "jq/floor", "jq speed-up vs best JAX peer"], rows)
    if grad_rows:
        print("\nGradients, jax.grad of sum(op(x) * w) in every input, median ms:\n")
        print_table(["op", "N", "dtype", "jq forward", "jq grad", "grad/forward", "jaxlie grad", "fastquat grad",
                     "jq speed-up vs best peer grad"], grad_rows)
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
