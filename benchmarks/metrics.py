"""Benchmark jaxquat.metrics (ape, rpe) against evo (the reference implementation), in one run.

    pip install -e ".[test]"                 # evo is a test extra
    python benchmarks/metrics.py             # N = 10^5 poses, float64 (evo's precision)
    python benchmarks/metrics.py --n 1000    # a smoke run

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


def run(n, budget, skip_evo):
    from evo.core.trajectory import PosePath3D

    ref, est = make_drive(n)
    jref, jest = jnp.asarray(ref), jnp.asarray(est)
    paths = tuple(
        PosePath3D(positions_xyz=x[:, 4:], orientations_quat_wxyz=x[:, :4]) for x in (est, ref)
    )
    for p in paths:
        _ = p.poses_se3  # build evo's matrices outside the timed calls
    evo_ape, evo_rpe = evo_cases()
    rows = []
    for kind, relation, arg in CASES:
        if kind == "ape":
            ours = lambda e, r, rel=relation, a=arg: jq.metrics.ape(e, r, relation=rel, align=a)  # noqa: E731
            theirs = evo_ape(relation, arg)
            label = f"ape {relation}" + (f", {arg}" if arg else "")
        else:
            ours = lambda e, r, rel=relation, d=arg: jq.metrics.rpe(e, r, relation=rel, delta=d)  # noqa: E731
            theirs = evo_rpe(relation, arg)
            label = f"rpe {relation}, delta {arg}"
        ms, compile_s = time_jax(ours, jest, jref, budget=budget)
        if skip_evo:
            rows.append([label, fmt_ms(ms), f"{compile_s:.2f}", "—", "—", "—"])
            continue
        t0 = time.perf_counter()
        reference = theirs(*paths)
        evo_s = time.perf_counter() - t0  # one call: evo takes seconds at 10^5
        diff = float(np.max(np.abs(np.asarray(ours(jest, jref)) - reference)))
        rows.append(
            [
                label,
                fmt_ms(ms),
                f"{compile_s:.2f}",
                fmt_ms(evo_s),
                f"{evo_s / ms:.0f}×",
                f"{diff:.1e}",
            ]
        )
    print(f"\nN = {n} poses, float64, {machine()}")
    print_table(["metric", "jaxquat ms", "compile s", "evo ms", "speed-up", "max |Δ| to evo"], rows)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument(
        "--budget", type=float, default=2.0, help="seconds of repeats per jaxquat case"
    )
    parser.add_argument("--skip-evo", action="store_true")
    args = parser.parse_args()
    run(args.n, args.budget, args.skip_evo)
