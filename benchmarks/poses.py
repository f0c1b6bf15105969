"""Benchmark jaxquat.pose against jaxlie's SE3 and SciPy's RigidTransform, in one run.

    pip install -e ".[bench]"
    python benchmarks/poses.py                              # N = 1e3, 1e6; float32
    python benchmarks/poses.py --sizes 1000000 --dtypes float32 float64

Prints median milliseconds after compilation (compile time in its own table) and jaxquat's
speed-up over jaxlie. Peers that are not installed, or fail on an op, show "—". Inputs are
built outside the timed calls in each library's own layout (jaxlie's twists are `[v, ω]`,
SciPy's objects are constructed beforehand).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("SCIPY_ARRAY_API", "1")  # lets SciPy's RigidTransform run on JAX arrays too

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64 rows; float32 rows use float32 inputs

from _harness import fmt_ms, load_peer, machine, measure_op, print_table  # noqa: E402

import jaxquat as jq  # noqa: E402

P = jq.pose
OPS = ["compose", "apply", "apply_one", "inverse", "exp", "log", "interpolate"]


def make_data(n, dtype, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(2, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(2, n, 3))
    xi = np.concatenate([rng.uniform(-1, 1, (n, 3)), rng.normal(size=(n, 3))], -1)
    cast = lambda x: np.asarray(x, dtype)  # noqa: E731
    a, b = (np.concatenate([q[i], t[i]], -1) for i in range(2))
    return dict(a=cast(a), b=cast(b), p=cast(rng.normal(size=(n, 3))), xi=cast(xi),
                xi_vw=cast(np.concatenate([xi[:, 3:], xi[:, :3]], -1)), s=cast(rng.random(n)))


# --- each library: op -> (function, argument names); JAX ones are jitted ------------------------
def jaxquat_ops():
    return {
        "compose": (P.compose, "a b"),
        "apply": (P.apply, "a p"),
        "apply_one": (lambda a, p: P.apply(a[0], p), "a p"),
        "inverse": (P.inverse, "a"),
        "exp": (P.exp, "xi"),
        "log": (P.log, "a"),
        "interpolate": (P.interpolate, "a b s"),
    }


def jaxlie_ops():
    import jaxlie

    S = jaxlie.SE3

    def sclerp(a, b, s):  # exp(s log(b a⁻¹)) a, the same screw motion
        a, b = S(a), S(b)
        return (S.exp(s[:, None] * (b @ a.inverse()).log()) @ a).wxyz_xyz

    return {
        "compose": (lambda a, b: (S(a) @ S(b)).wxyz_xyz, "a b"),
        "apply": (lambda a, p: S(a).apply(p), "a p"),
        "apply_one": (lambda a, p: S(a[0]).apply(p), "a p"),
        "inverse": (lambda a: S(a).inverse().wxyz_xyz, "a"),
        "exp": (lambda xi: S.exp(xi).wxyz_xyz, "xi_vw"),  # jaxlie's tangent is [v, ω]
        "log": (lambda a: S(a).log(), "a"),
        "interpolate": (sclerp, "a b s"),
    }


def scipy_ops(xp_name):
    """SciPy's RigidTransform, eager, on NumPy arrays or (array API mode) on JAX arrays."""
    from scipy.spatial.transform import RigidTransform as RT
    from scipy.spatial.transform import Rotation as R

    conv = (lambda x: np.asarray(x)) if xp_name == "numpy" else (lambda x: jnp.asarray(x))  # noqa: E731

    def rigid(T):
        return RT.from_components(conv(T[:, 4:]), R.from_quat(conv(T[:, [1, 2, 3, 0]])))

    def prep(names, data):  # RigidTransform objects are built outside the timed call
        return [rigid(data[n]) if n in ("a", "b") else conv(data[n]) for n in names.split()]

    ops = {
        "compose": (lambda a, b: a * b, "a b"),
        "apply": (lambda a, p: a.apply(p), "a p"),
        "apply_one": (lambda a, p: a[0].apply(p), "a p"),
        "inverse": (lambda a: a.inv(), "a"),
        "exp": (lambda xi: RT.from_exp_coords(xi), "xi"),
        "log": (lambda a: a.as_exp_coords(), "a"),
        "interpolate": (lambda a, b, s: RT.from_exp_coords(s[:, None] * (b * a.inv()).as_exp_coords()) * a, "a b s"),
    }
    return ops, prep


JAX_LIBS = {"jaxquat": jaxquat_ops, "jaxlie": jaxlie_ops}
EAGER_LIBS = {"scipy": lambda: scipy_ops("numpy"), "scipy-jax": lambda: scipy_ops("jax")}


def metrics_rows(sizes, dtypes, budget):
    """METRICS: rows for ape/rpe against evo's `metrics.APE` / `metrics.RPE` (benchmarks/metrics.py).

    N = 10⁵ poses (or the largest of `sizes` when smaller: a smoke run); evo runs once per case
    in float64, jaxquat in each of `dtypes`.
    """
    import metrics as metrics_benchmark  # benchmarks/metrics.py

    return metrics_benchmark.rows(min(max(sizes), 100_000), dtypes, budget)


def run(sizes, dtypes, ops, budget):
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
                speedup = f"{times['jaxlie'] / times['jaxquat']:.1f}×" if {"jaxlie", "jaxquat"} <= times.keys() else "—"
                rows.append([op, f"{n:.0e}", dtype, *(fmt_ms(times.get(k)) for k in libs), speedup])
                if n == max(sizes):
                    compile_rows.append([op, dtype, *(f"{compiles[k]:.2f}" if k in compiles else "—" for k in JAX_LIBS)])
    print(f"\nMachine: {machine()}\n")
    print("Median ms per call after compilation:\n")
    print_table(["op", "N", "dtype", *libs, "jaxquat speed-up vs jaxlie"], rows)
    print(f"\nCompile time, s (N = {max(sizes):.0e}):\n")
    print_table(["op", "dtype", *JAX_LIBS], compile_rows)
    extra = metrics_rows(sizes, dtypes, budget)
    if extra:
        print("\nTrajectory metrics, median ms after compilation (compile apart), evo once:\n")
        from metrics import HEADERS as METRICS_HEADERS

        print_table(METRICS_HEADERS, extra)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 1_000_000])
    parser.add_argument("--dtypes", nargs="+", default=["float32"])
    parser.add_argument("--ops", nargs="+", default=OPS, choices=OPS)
    parser.add_argument("--budget", type=float, default=0.5, help="seconds of repeats per cell")
    args = parser.parse_args()
    run(args.sizes, args.dtypes, args.ops, args.budget)


if __name__ == "__main__":
    main()
