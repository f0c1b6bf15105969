"""Benchmark jaxquat.fit against SciPy, roma and a hand-written SVD Kabsch, in one run.

    pip install -e ".[bench]" && pip install torch==2.13.0 roma   # CPU torch for roma
    python benchmarks/fit.py                                     # B = 1, 100, 10^4; M = 10, 100, 1000
    python benchmarks/fit.py --batches 10000 --points 100 --dtypes float32

B independent problems of M points each (rotation + translation, noise 0.01). Median ms per
call after compilation (compile time apart) and the median rotation error against the truth.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _harness import fmt_ms, machine, median_seconds, print_table, time_jax  # noqa: E402

import jaxquat as jq  # noqa: E402

COLUMNS = ["jaxquat closed", "jaxquat LM", "SVD Kabsch (jit+vmap)", "SciPy loop", "roma"]


def make_problem(b, m, dtype, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(b, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    src = rng.normal(size=(b, m, 3))
    tgt = np.asarray(jq.rotate(jnp.asarray(q)[:, None], jnp.asarray(src))) + rng.normal(size=(b, 1, 3)) + 0.01 * rng.normal(size=src.shape)
    return src.astype(dtype), tgt.astype(dtype), q


def kabsch_svd(src, tgt):
    """Plain jit+vmap Kabsch with the determinant fix (the 'hand-written' baseline)."""
    def one(a, b):
        ma, mb = a.mean(0), b.mean(0)
        u, _, vt = jnp.linalg.svd((b - mb).T @ (a - ma))
        d = jnp.sign(jnp.linalg.det(u @ vt))
        r = u @ jnp.diag(jnp.array([1.0, 1.0, 1.0], a.dtype).at[2].set(d)) @ vt
        return r, mb - r @ ma
    return jax.vmap(one)(src, tgt)


def angle_errors(quats, q_true):
    return np.asarray(jq.angle_between(jnp.asarray(quats, jnp.float64), jnp.asarray(q_true)))


def run(batches, points, dtypes, budget, iterative_max_points):
    try:
        import roma
        import torch

        torch.set_num_threads(1)  # measured: steadier and faster than 2 on 2 vCPUs
    except Exception as e:
        roma = None
        print(f"(skipping roma: {type(e).__name__}: {e})")
    from scipy.spatial.transform import Rotation

    rows, compile_rows = [], []
    for dtype in dtypes:
        for b in batches:
            for m in points:
                src, tgt, q_true = make_problem(b, m, dtype)
                js, jt = jnp.asarray(src), jnp.asarray(tgt)
                cells, errs, comp = {}, {}, {}
                fn = lambda a, c: jq.fit.pose(a, c).quaternion  # noqa: E731
                cells["jaxquat closed"], comp["closed"] = time_jax(fn, js, jt, budget=budget)
                errs["jaxquat closed"] = np.median(angle_errors(jax.jit(fn)(js, jt), q_true))
                if m <= iterative_max_points:
                    fi = lambda a, c: jq.fit.pose(a, c, solver="levenberg-marquardt").quaternion  # noqa: E731
                    cells["jaxquat LM"], comp["LM"] = time_jax(fi, js, jt, budget=budget)
                    errs["jaxquat LM"] = np.median(angle_errors(jax.jit(fi)(js, jt), q_true))
                cells["SVD Kabsch (jit+vmap)"], comp["svd"] = time_jax(kabsch_svd, js, jt, budget=budget)
                r, _ = jax.jit(kabsch_svd)(js, jt)
                errs["SVD Kabsch (jit+vmap)"] = np.median(angle_errors(jq.from_matrix(r), q_true))

                def scipy_loop():  # align_vectors has no translation: centre first
                    out = []
                    for a, c in zip(src, tgt):
                        rot, _ = Rotation.align_vectors(c - c.mean(0), a - a.mean(0))
                        out.append(rot.as_quat())
                    return np.array(out)

                cells["SciPy loop"], _ = median_seconds(scipy_loop, budget=budget)
                errs["SciPy loop"] = np.median(angle_errors(scipy_loop()[:, [3, 0, 1, 2]], q_true))
                if roma is not None:
                    ts, tt = torch.from_numpy(src), torch.from_numpy(tgt)
                    cells["roma"], _ = median_seconds(lambda: roma.rigid_points_registration(ts, tt), budget=budget)
                    rr = roma.rigid_points_registration(ts, tt)[0].numpy()
                    errs["roma"] = np.median(angle_errors(jq.from_matrix(jnp.asarray(rr, jnp.float64)), q_true))
                names = COLUMNS
                rows.append([f"{b}", f"{m}", dtype] + [f"{fmt_ms(cells[k])} ({errs[k]:.1e})" if k in cells else "—" for k in names])
                compile_rows.append([f"{b}", f"{m}", dtype] + [(f"{comp[k]:.2f}" if k in comp else "—") for k in ("closed", "LM", "svd")])
    print(f"\nMachine: {machine()}\n\nMedian ms per call (median rotation error, rad), B problems × M points:\n")
    print_table(["B", "M", "dtype", *COLUMNS], rows)
    print("\nCompile time, s:\n")
    print_table(["B", "M", "dtype", "closed", "LM", "SVD"], compile_rows)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 100, 10_000])
    p.add_argument("--points", type=int, nargs="+", default=[10, 100, 1000])
    p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    p.add_argument("--budget", type=float, default=1.0)
    p.add_argument("--iterative-max-points", type=int, default=100, help="LM rows only up to this M (it is slow)")
    a = p.parse_args()
    run(a.batches, a.points, a.dtypes, a.budget, a.iterative_max_points)


if __name__ == "__main__":
    main()
