"""Benchmark jaxquat.metrics (ape, rpe) against evo (the reference implementation), in one run.

    pip install -e ".[test]"                 # evo is a test extra
    python benchmarks/metrics.py             # N = 10^5 poses, float64 (evo's precision)
    python benchmarks/metrics.py --n 1000    # a smoke run
    python benchmarks/poses.py               # includes these rows at N = 10^5

A synthetic drive of N poses (1 m steps, random-walk heading) and a drifting estimate. jaxquat:
median ms per call after compilation (compile time apart), the whole metric in one jitted call
(alignment included). evo: `APE`/`RPE(all_pairs=True)` `.process_data` on `PosePath3D` objects
whose 4×4 matrices are built beforehand (not timed, in evo's favour); with alignment, the
`align` of a copy is timed too. The last column is the largest per-pose difference to evo.
"""

from __future__ import annotations

import argparse
import copy
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _harness import fmt_ms, machine, print_table, time_jax  # noqa: E402

import jaxquat as jq  # noqa: E402


def make_drive(n, seed=0):
    """(ref, est) `(n, 7)` float64: a drive with random-walk heading and a drifting estimate."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(scale=0.02, size=n))
    r = Rotation.from_euler("z", yaw[:, None])
    pos = np.cumsum(r.apply(np.array([1.0, 0.0, 0.0])), axis=0) + [300.0, -200.0, 15.0]
    ref = np.concatenate([r.as_quat()[:, [3, 0, 1, 2]], pos], axis=1)
    wobble = Rotation.from_rotvec(np.cumsum(rng.normal(scale=1e-3, size=(n, 3)), axis=0))
    est_pos = pos + np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)
    est = np.concatenate([(wobble * r).as_quat()[:, [3, 0, 1, 2]], est_pos], axis=1)
    return ref, est


def evo_cases():
    from evo.core import metrics as m

    rel = {
        "translation": m.PoseRelation.translation_part,
        "rotation_angle": m.PoseRelation.rotation_angle_rad,
        "full": m.PoseRelation.full_transformation,
    }

    def ape(relation, align):
        def run(e, r):
            if align:
                e = copy.deepcopy(e)
                e.align(r, correct_scale=align == "sim3")
            metric = m.APE(rel[relation])
            metric.process_data((r, e))
            return metric.error

        return run

    def rpe(relation, delta):
        def run(e, r):
            metric = m.RPE(rel[relation], delta=delta, all_pairs=True)
            metric.process_data((r, e))
            return metric.error

        return run

    return ape, rpe


CASES = [
    ("ape", "translation", None),
    ("ape", "rotation_angle", None),
    ("ape", "full", None),
    ("ape", "translation", "se3"),
    ("ape", "full", "sim3"),
    ("rpe", "translation", 1),
    ("rpe", "rotation_angle", 1),
    ("rpe", "full", 10),
]


HEADERS = [
    "metric",
    "N",
    "dtype",
    "jaxquat ms",
    "compile s",
    "evo ms",
    "speed-up",
    "max |Δ| to evo",
]


def _case(kind, relation, arg, with_evo=True):
    """(label, jaxquat function, evo function or None) of one benchmark case."""
    evo_ape, evo_rpe = evo_cases() if with_evo else (lambda *a: None, lambda *a: None)
    if kind == "ape":
        label = f"ape {relation}" + (f", {arg}" if arg else "")
        return (
            label,
            lambda e, r: jq.metrics.ape(e, r, relation=relation, align=arg),
            evo_ape(relation, arg),
        )
    label = f"rpe {relation}, delta {arg}"
    return (
        label,
        lambda e, r: jq.metrics.rpe(e, r, relation=relation, delta=arg),
        evo_rpe(relation, arg),
    )


def rows(n, dtypes=("float64",), budget=2.0, skip_evo=False):
    """Table rows (`HEADERS`) for every case: jaxquat in each dtype, evo once (float64)."""
    ref, est = make_drive(n)
    paths = ()
    if not skip_evo:  # evo is optional (absent on an accelerator image)
        from evo.core.trajectory import PosePath3D

        paths = tuple(
            PosePath3D(positions_xyz=x[:, 4:], orientations_quat_wxyz=x[:, :4]) for x in (est, ref)
        )
        for p in paths:
            _ = p.poses_se3  # build evo's matrices outside the timed calls
    out = []
    for case in CASES:
        label, ours, theirs = _case(*case, with_evo=not skip_evo)
        evo_s = reference = None
        if not skip_evo:
            t0 = time.perf_counter()
            reference = theirs(*paths)
            evo_s = time.perf_counter() - t0  # one call: evo takes seconds at 10^5
        for dtype in dtypes:
            jest, jref = jnp.asarray(est, dtype), jnp.asarray(ref, dtype)
            ms, compile_s = time_jax(ours, jest, jref, budget=budget)
            speedup = f"{evo_s / ms:.0f}×" if evo_s else "—"
            diff = (
                "—"
                if reference is None
                else f"{np.max(np.abs(np.asarray(ours(jest, jref)) - reference)):.1e}"
            )
            out.append(
                [
                    label,
                    f"{n:.0e}",
                    dtype,
                    fmt_ms(ms),
                    f"{compile_s:.2f}",
                    fmt_ms(evo_s),
                    speedup,
                    diff,
                ]
            )
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument(
        "--budget", type=float, default=2.0, help="seconds of repeats per jaxquat case"
    )
    parser.add_argument("--dtypes", nargs="+", default=["float64"])
    parser.add_argument("--skip-evo", action="store_true")
    args = parser.parse_args()
    table = rows(args.n, args.dtypes, args.budget, args.skip_evo)
    print(f"\nMachine: {machine()}\n")
    print_table(HEADERS, table)
