"""Gradients beside their forwards: jaxquat, jaxlie and fastquat, in one process (issue #11).

    python benchmarks/gradients.py                       # N = 1e6 and 1e3, float32
    python benchmarks/gradients.py --sizes 1000000 --ops multiply,rotate --repeats 15

For each op, the forward `f(x)` and the gradient of `sum(f(x) · w)` with respect to every
input (`w` a fixed random cotangent, so XLA cannot fold a constant one away) are jitted and
compiled first (compile seconds reported apart), then run alternately, library after library,
`--repeats` times; the table shows the minimum of each (the machine is shared: minima of
interleaved repeats are what compares). Peers that lack an op, or are not installed, show "—".
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from _harness import machine, print_table

import jaxquat as jq


def make_data(n, seed=0):
    rng = np.random.default_rng(seed)
    unit = lambda x: x / np.linalg.norm(x, axis=-1, keepdims=True)  # noqa: E731
    q0, q1 = unit(rng.normal(size=(2, n, 4))).astype(np.float32)
    data = dict(q0=q0, q1=q1, v=rng.normal(size=(n, 3)).astype(np.float32))
    data["m"] = np.asarray(jq.to_matrix(q0))
    for name, shape in {"w4": (4,), "w3": (3,), "w33": (3, 3), "w": ()}.items():
        data[name] = rng.normal(size=(n, *shape)).astype(np.float32)
    return {k: jnp.asarray(x) for k, x in data.items()}


# op -> (function, argument names, cotangent name)
def jaxquat_ops():
    return {
        "multiply": (jq.multiply, "q0 q1", "w4"),
        "rotate": (jq.rotate, "q0 v", "w3"),
        "to_matrix": (jq.to_matrix, "q0", "w33"),
        "from_matrix": (jq.from_matrix, "m", "w4"),
        "to_euler": (lambda q: jq.to_euler(q, "xyz"), "q0", "w3"),
        "angle_between": (jq.angle_between, "q0 q1", "w"),
        "losses.geodesic": (jq.losses.geodesic, "q0 q1", "w"),
        "losses.chordal": (jq.losses.chordal, "q0 q1", "w"),
    }


def jaxlie_ops():
    import jaxlie

    S = jaxlie.SO3

    def geodesic(a, b):
        return jnp.linalg.norm((S(a).inverse() @ S(b)).log(), axis=-1)

    def chordal(a, b):
        return jnp.linalg.norm(S(a).as_matrix() - S(b).as_matrix(), axis=(-2, -1))

    return {
        "multiply": (lambda a, b: (S(a) @ S(b)).wxyz, "q0 q1", "w4"),
        "rotate": (lambda a, v: S(a).apply(v), "q0 v", "w3"),
        "to_matrix": (lambda a: S(a).as_matrix(), "q0", "w33"),
        "from_matrix": (lambda m: S.from_matrix(m).wxyz, "m", "w4"),
        # roll, pitch, yaw = SciPy's extrinsic "xyz"
        "to_euler": (lambda a: jnp.stack(S(a).as_rpy_radians(), axis=-1), "q0", "w3"),
        "angle_between": (geodesic, "q0 q1", "w"),
        "losses.geodesic": (geodesic, "q0 q1", "w"),
        "losses.chordal": (chordal, "q0 q1", "w"),
    }


def fastquat_ops():
    from fastquat import Quaternion as Q

    return {
        "multiply": (lambda a, b: (Q.from_array(a) * Q.from_array(b)).wxyz, "q0 q1", "w4"),
        "rotate": (lambda a, v: Q.from_array(a).rotate_vector(v), "q0 v", "w3"),
        "to_matrix": (lambda a: Q.from_array(a).to_rotation_matrix(), "q0", "w33"),
        "from_matrix": (lambda m: Q.from_rotation_matrix(m).wxyz, "m", "w4"),
    }


def grad_of(fn, nargs):
    def loss(*args):
        *xs, w = args
        return jnp.sum(fn(*xs) * w)

    return jax.grad(loss, argnums=tuple(range(nargs)))


def compiled(fn, args):
    t0 = time.perf_counter()
    c = jax.jit(fn).lower(*args).compile()
    return c, time.perf_counter() - t0


def run_op(op, libs, data, repeats):
    """{(lib, 'fwd'|'grad'): (min seconds, compile seconds)} for one op, interleaved."""
    progs = {}
    for lib, table in libs.items():
        if table is None or op not in table:
            continue
        fn, names, wname = table[op]
        xs = [data[k] for k in names.split()]
        try:
            progs[lib, "fwd"] = (*compiled(fn, xs), xs)
            gxs = xs + [data[wname]]
            progs[lib, "grad"] = (*compiled(grad_of(fn, len(xs)), gxs), gxs)
        except Exception as e:  # a peer failing on an op is a "—", not a crash
            print(f"({lib} {op}: {type(e).__name__}: {str(e)[:100]})")
    for c, _, xs in progs.values():
        jax.block_until_ready(c(*xs))
    best = dict.fromkeys(progs, np.inf)
    for _ in range(repeats):
        for key, (c, _, xs) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(c(*xs))
            best[key] = min(best[key], time.perf_counter() - t0)
    return {k: (best[k], progs[k][1]) for k in progs}


def ms(x):
    return "—" if x is None else (f"{1e3 * x:.3g}" if x < 0.1 else f"{1e3 * x:.0f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000000,1000")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--ops", default=",".join(jaxquat_ops()))
    args = ap.parse_args()
    libs = {"jaxquat": jaxquat_ops()}
    for name, factory in (("jaxlie", jaxlie_ops), ("fastquat", fastquat_ops)):
        try:
            libs[name] = factory()
        except ImportError as e:
            print(f"({name} not installed: {e})")
    print(f"{machine()}; float32; min of {args.repeats} interleaved repeats, ms; gradient of sum(f · w)")
    for n in map(int, args.sizes.split(",")):
        data = make_data(n)
        rows, comp = [], []
        for op in args.ops.split(","):
            r = run_op(op, libs, data, args.repeats if n > 10_000 else 10 * args.repeats)
            get = lambda lib, kind: r.get((lib, kind), (None, None))  # noqa: E731
            fwd, grad = get("jaxquat", "fwd")[0], get("jaxquat", "grad")[0]
            row = [op, ms(fwd), ms(grad), f"{grad / fwd:.2f}"]
            for lib in ("jaxlie", "fastquat"):
                row += [ms(get(lib, "fwd")[0]), ms(get(lib, "grad")[0])]
            rows.append(row)
            comp.append([op] + [f"{get(lib, k)[1]:.2f}" if get(lib, k)[1] else "—"
                                for lib in ("jaxquat", "jaxlie") for k in ("fwd", "grad")])
        print(f"\nN = {n}")
        print_table(["op", "jaxquat fwd", "jaxquat grad", "grad/fwd", "jaxlie fwd", "jaxlie grad",
                     "fastquat fwd", "fastquat grad"], rows)
        print(f"\ncompile seconds, N = {n}")
        print_table(["op", "jaxquat fwd", "jaxquat grad", "jaxlie fwd", "jaxlie grad"], comp)


if __name__ == "__main__":
    main()
