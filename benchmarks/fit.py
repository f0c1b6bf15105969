"""Benchmark jaxquat.fit against SciPy, roma and a hand-written SVD Kabsch, in one run.

    pip install -e ".[bench]" && pip install torch==2.13.0 roma   # CPU torch for roma
    python benchmarks/fit.py                                     # B = 10^4; M = 100, 1000
    python benchmarks/fit.py --batches 100 10000 --points 10 100 --dtypes float32

B independent problems of M points each (rotation + translation, noise 0.01). Three tables:

1. Closed forms: median ms per call after compilation and the median rotation error against
   the truth; roma (PyTorch) with 1 thread and with all threads.
2. Iterative solvers (`fit.pose(..., solver=...)`), from the closed form (the default start:
   it is the optimum) and from a start 0.5 rad away (`init=`, where they really iterate):
   ms per call and the ratio to the closed form with the same outputs (the quaternion alone,
   and the whole `FitResult`), steps per problem (min/median/max: under `vmap` every problem
   runs as many steps as the slowest) and ms per step, (call − closed) / max steps ("noise"
   where the call timed below the closed form: the difference of two medians, not a cost).
3. Compile time: the first call (trace + compile) of each fit and of `jax.grad` through a
   Levenberg–Marquardt fit. In one process, jaxquat's own jitted helpers (the Jacobi
   eigensolver) are traced once and reused; run `--compile-only` in a fresh process for
   cold numbers (no persistent compilation cache is configured here).
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _harness import fmt_ms, host_peers_skipped, machine, median_seconds, print_table, time_jax  # noqa: E402

import jaxquat as jq  # noqa: E402

SOLVERS = ["levenberg-marquardt", "gauss-newton", "dogleg", "bfgs", "jaxopt-gauss-newton",
           "jaxopt-levenberg-marquardt", "jaxopt-lbfgs"]
CLOSED = ["jaxquat closed", "SVD Kabsch (jit+vmap)", "roma 1 thread", "roma all threads", "SciPy loop"]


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


def _roma():
    try:
        import roma
        import torch
        return roma, torch
    except Exception as e:
        print(f"(skipping roma: {type(e).__name__}: {e})")
        return None, None


def closed_row(src, tgt, q_true, budget, roma, torch):
    js, jt = jnp.asarray(src), jnp.asarray(tgt)
    cells, errs = {}, {}
    fn = lambda a, c: jq.fit.pose(a, c).quaternion  # noqa: E731
    cells["jaxquat closed"], _ = time_jax(fn, js, jt, budget=budget)
    errs["jaxquat closed"] = np.median(angle_errors(jax.jit(fn)(js, jt), q_true))
    cells["SVD Kabsch (jit+vmap)"], _ = time_jax(kabsch_svd, js, jt, budget=budget)
    r, _ = jax.jit(kabsch_svd)(js, jt)
    errs["SVD Kabsch (jit+vmap)"] = np.median(angle_errors(jq.from_matrix(r), q_true))
    if roma is not None:
        ts, tt = torch.from_numpy(src), torch.from_numpy(tgt)
        for name, threads in (("roma 1 thread", 1), ("roma all threads", os.cpu_count())):
            torch.set_num_threads(threads)
            cells[name], _ = median_seconds(lambda: roma.rigid_points_registration(ts, tt), budget=budget)
            rr = roma.rigid_points_registration(ts, tt)[0].numpy()
            errs[name] = np.median(angle_errors(jq.from_matrix(jnp.asarray(rr, jnp.float64)), q_true))
    if len(src) <= 10_000 and not host_peers_skipped():
        from scipy.spatial.transform import Rotation

        def scipy_loop():  # align_vectors has no translation: centre first
            return np.array([Rotation.align_vectors(c - c.mean(0), a - a.mean(0))[0].as_quat() for a, c in zip(src, tgt)])

        cells["SciPy loop"], _ = median_seconds(scipy_loop, budget=budget)
        errs["SciPy loop"] = np.median(angle_errors(scipy_loop()[:, [3, 0, 1, 2]], q_true))
    return cells, errs


def iterative_rows(src, tgt, solvers, budget, closed_q_s):
    """One row per solver and start. Each ratio compares like with like: `× closed` times the
    quaternion alone for both (as the closed-form table does), `× closed, full` the whole
    `FitResult` for both (rms, converged, … cost a pass over the points of their own; an earlier
    version divided the full iterative result by the quaternion-only closed form)."""
    js, jt = jnp.asarray(src), jnp.asarray(tgt)
    closed = jax.jit(jq.fit.pose)(js, jt)
    closed_full_s, _ = time_jax(jq.fit.pose, js, jt, budget=budget)
    off = jq.multiply(jq.from_axis_angle(jnp.asarray([1.0, 1.0, 0.0], js.dtype), jnp.asarray(0.5, js.dtype)),
                      closed.quaternion)
    rows = []
    for solver in solvers:
        for start, init in (("closed form", None), ("0.5 rad off", off)):
            fn = lambda a, c, i, solver=solver: jq.fit.pose(a, c, solver=solver, init=i)  # noqa: E731
            run, compile_s = time_jax(fn, js, jt, init, budget=budget)
            run_q, _ = time_jax(lambda a, c, i, fn=fn: fn(a, c, i).quaternion, js, jt, init, budget=budget)
            res = jax.jit(fn)(js, jt, init)
            steps = np.asarray(res.steps)
            diff = float(jnp.max(jq.angle_between(res.quaternion, closed.quaternion)))
            per_step = (run - closed_full_s) / max(int(steps.max()), 1)
            rows.append([solver, start, fmt_ms(run_q), f"{run_q / closed_q_s:.1f}", fmt_ms(run),
                         f"{run / closed_full_s:.1f}", f"{steps.min()}/{np.median(steps):g}/{steps.max()}",
                         f"{per_step * 1e3:.2g}" if per_step > 0 else "noise", f"{np.mean(np.asarray(res.converged)):.3f}", f"{diff:.1e}",
                         f"{compile_s:.1f}"])
    return rows, closed_full_s


def compile_times(dtype, solvers):
    """First call (trace + compile + run) of each fit on small data, and of grad through LM."""
    src, tgt, _ = make_problem(16, 30, dtype, seed=1)
    js, jt = jnp.asarray(src), jnp.asarray(tgt)
    rows = []
    for solver in ["closed"] + solvers:
        for kind in ("rotation", "pose"):
            f = getattr(jq.fit, kind)
            t0 = time.perf_counter()
            jax.block_until_ready(f(js, jt, solver=solver))
            rows.append([f"fit.{kind}", solver, f"{time.perf_counter() - t0:.2f}"])
    t0 = time.perf_counter()  # the closed form's IRLS rounds (a lax.scan: one copy of the solve)
    jax.block_until_ready(jq.fit.pose(js, jt, loss="huber"))
    rows.append(["fit.pose(loss=\"huber\")", "closed", f"{time.perf_counter() - t0:.2f}"])
    t0 = time.perf_counter()  # per-point robust residuals, the Newton polish
    jax.block_until_ready(jq.fit.pose(js, jt, loss="huber", solver="levenberg-marquardt"))
    rows.append(["fit.pose(loss=\"huber\")", "levenberg-marquardt", f"{time.perf_counter() - t0:.2f}"])
    for solver, loss in (("closed", None), ("levenberg-marquardt", None), ("levenberg-marquardt", "huber")):
        def objective(t, solver=solver, loss=loss):
            return jnp.sum(jq.fit.pose(js, t, solver=solver, loss=loss).quaternion[..., 1])

        t0 = time.perf_counter()
        jax.block_until_ready(jax.grad(objective)(jt))
        call = "jax.grad(fit.pose)" if loss is None else f"jax.grad(fit.pose(loss=\"{loss}\"))"
        rows.append([call, solver, f"{time.perf_counter() - t0:.2f}"])
    return rows


def run(batches, points, dtypes, budget, solvers, iterative_max_points):
    roma, torch = (None, None) if host_peers_skipped() else _roma()
    closed_rows, iter_rows = [], []
    for dtype in dtypes:
        for b in batches:
            for m in points:
                src, tgt, q_true = make_problem(b, m, dtype)
                cells, errs = closed_row(src, tgt, q_true, budget, roma, torch)
                closed_rows.append([f"{b}", f"{m}", dtype] + [f"{fmt_ms(cells[k])} ({errs[k]:.1e})" if k in cells else "—"
                                                             for k in CLOSED])
                if m <= iterative_max_points and solvers:
                    rows, closed_full_s = iterative_rows(src, tgt, solvers, budget, cells["jaxquat closed"])
                    for row in rows:
                        iter_rows.append([f"{b}", f"{m}", dtype, fmt_ms(closed_full_s)] + row)
    print(f"\nMachine: {machine()}\n\nClosed forms: median ms per call (median rotation error, rad), B problems × M points:\n")
    print_table(["B", "M", "dtype", *CLOSED], closed_rows)
    if iter_rows:
        print("\nIterative solvers (fit.pose): ms per call returning the quaternion and × the closed form's "
              "(the table above), ms per call returning the whole FitResult and × the closed form's whole "
              "FitResult (`closed, full`), steps per problem min/median/max, ms per step (full − closed full) / "
              "max steps, fraction converged, max angle to the closed form (rad), compile s:\n")
        print_table(["B", "M", "dtype", "closed, full", "solver", "start", "ms", "× closed", "ms, full",
                     "× closed, full", "steps", "ms/step", "converged", "Δ closed", "compile s"], iter_rows)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[10_000])
    p.add_argument("--points", type=int, nargs="+", default=[100, 1000])
    p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    p.add_argument("--budget", type=float, default=1.0)
    p.add_argument("--solvers", nargs="*", default=SOLVERS, help="iterative solvers to time (none: skip the table)")
    p.add_argument("--iterative-max-points", type=int, default=1000, help="iterative rows only up to this M")
    p.add_argument("--compile-only", action="store_true", help="only the compile-time table (run in a fresh process)")
    a = p.parse_args()
    if not a.compile_only:
        run(a.batches, a.points, a.dtypes, a.budget, a.solvers, a.iterative_max_points)
    print("\nCompile time: first call in this process (trace + compile + run), s, 16 problems × 30 points:\n")
    rows = [[dtype] + r for dtype in a.dtypes for r in compile_times(dtype, a.solvers)]
    print_table(["dtype", "call", "solver", "first call s"], rows)


if __name__ == "__main__":
    main()
