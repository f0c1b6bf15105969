"""Benchmark conversions and keyframe interpolation against peers, in one run.

    pip install -e ".[bench]"
    python benchmarks/conversions.py                 # N = 1e3, 1e5, 1e6; float32, float64

Ops: to_matrix, from_matrix, to_euler("xyz"), from_euler("xyz") on N rotations, and
interpolate (N query times on 1,000 keyframes; slerp for all, "spline" beside SciPy's
RotationSpline). Median ms after compilation; compile time apart.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("SCIPY_ARRAY_API", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

from _harness import fmt_ms, load_peer, machine, measure_op, print_table  # noqa: E402

import jaxquat as jq  # noqa: E402

OPS = ["to_matrix", "from_matrix", "to_euler", "from_euler", "interp_slerp", "interp_spline"]
KEYS = 1000


def make_data(n, dtype):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    from scipy.spatial.transform import Rotation as R

    r = R.from_quat(q[:, [1, 2, 3, 0]])
    steps = rng.normal(size=(KEYS, 3)) * 0.1
    keys = R.from_rotvec(np.cumsum(steps, axis=0)).as_quat()[:, [3, 0, 1, 2]]
    cast = lambda x: np.asarray(x, dtype)  # noqa: E731
    return dict(q=cast(q), m=cast(r.as_matrix()), e=cast(r.as_euler("xyz")), kt=cast(np.arange(KEYS, dtype=float)),
                kq=cast(keys), query=cast(rng.uniform(0, KEYS - 1, n)))


def jaxquat_ops():
    return {
        "to_matrix": (jq.to_matrix, "q"),
        "from_matrix": (jq.from_matrix, "m"),
        "to_euler": (lambda q: jq.to_euler(q, "xyz"), "q"),
        "from_euler": (lambda e: jq.from_euler(e, "xyz"), "e"),
        "interp_slerp": (lambda t, k, x: jq.interpolate(t, k, x), "kt kq query"),
        "interp_spline": (lambda t, k, x: jq.interpolate(t, k, x, method="spline"), "kt kq query"),
    }


def jaxlie_ops():
    import jaxlie

    S = jaxlie.SO3
    return {
        "to_matrix": (lambda q: S(q).as_matrix(), "q"),
        "from_matrix": (lambda m: S.from_matrix(m).wxyz, "m"),
        "to_euler": (lambda q: S(q).as_rpy_radians(), "q"),
        "from_euler": (lambda e: S.from_rpy_radians(e[:, 0], e[:, 1], e[:, 2]).wxyz, "e"),
    }


def fastquat_ops():
    from fastquat import Quaternion as Q

    return {
        "to_matrix": (lambda q: Q.from_array(q).to_rotation_matrix(), "q"),
        "from_matrix": (lambda m: Q.from_rotation_matrix(m), "m"),
    }


def scipy_ops(kind):
    from scipy.spatial.transform import Rotation as R
    from scipy.spatial.transform import RotationSpline, Slerp

    conv = np.asarray if kind == "numpy" else jnp.asarray

    def prep(names, data):
        out = []
        for n in names.split():
            x = data[n]
            out.append(R.from_quat(conv(x[:, [1, 2, 3, 0]])) if n in ("q", "kq") else conv(x))
        return out

    ops = {
        "to_matrix": (lambda r: r.as_matrix(), "q"),
        "from_matrix": (lambda m: R.from_matrix(m), "m"),
        "to_euler": (lambda r: r.as_euler("xyz"), "q"),
        "from_euler": (lambda e: R.from_euler("xyz", e), "e"),
    }
    if kind == "numpy":  # SciPy's interpolators are NumPy-only
        ops["interp_slerp"] = (lambda t, k, x: Slerp(t, k)(x), "kt kq query")
        ops["interp_spline"] = (lambda t, k, x: RotationSpline(t, k)(x), "kt kq query")
    return ops, prep


JAX_LIBS = {"jaxquat": jaxquat_ops, "jaxlie": jaxlie_ops, "fastquat": fastquat_ops}
EAGER_LIBS = {"scipy": lambda: scipy_ops("numpy"), "scipy-jax": lambda: scipy_ops("jax")}


def run(sizes, dtypes, ops, budget):
    jax_libs = {k: load_peer(f) for k, f in JAX_LIBS.items()}
    eager = {k: load_peer(f) for k, f in EAGER_LIBS.items()}
    libs = [k for k, v in {**jax_libs, **eager}.items() if v is not None]
    rows, compile_rows = [], []
    for dtype in dtypes:
        for n in sizes:
            data = make_data(n, dtype)
            jdata = {k: jnp.asarray(v) for k, v in data.items()}
            for op in ops:
                times, compiles = measure_op(op, jax_libs, eager, data, jdata, budget)
                others = [v for k, v in times.items() if k != "jaxquat"]
                speedup = f"{min(others) / times['jaxquat']:.1f}×" if others and "jaxquat" in times else "—"
                rows.append([op, f"{n:.0e}", dtype, *(fmt_ms(times.get(k)) for k in libs), speedup])
                if n == max(sizes):
                    compile_rows.append([op, dtype, *(f"{compiles[k]:.2f}" if k in compiles else "—" for k in JAX_LIBS)])
    print(f"\nMachine: {machine()}\n\nMedian ms per call after compilation (interp_*: N queries on {KEYS} keyframes):\n")
    print_table(["op", "N", "dtype", *libs, "jq speed-up vs best peer"], rows)
    print(f"\nCompile time, s (N = {max(sizes):.0e}):\n")
    print_table(["op", "dtype", *JAX_LIBS], compile_rows)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 100_000, 1_000_000])
    parser.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    parser.add_argument("--ops", nargs="+", default=OPS, choices=OPS)
    parser.add_argument("--budget", type=float, default=0.5)
    args = parser.parse_args()
    run(args.sizes, args.dtypes, args.ops, args.budget)


if __name__ == "__main__":
    main()
