"""`python -m jaxquat ape EST GT` and `python -m jaxquat rpe EST GT`: evo's metrics from files.

The statistics table, `--plot` and `--save` follow evo_ape / evo_rpe (all pairs, delta in frames).
Compiled programs go to a persistent compilation cache in the user's cache directory, so a second
run skips XLA compilation (tracing still runs); `--no-cache` or `JAXQUAT_NO_COMPILATION_CACHE=1`
switch it off.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ._cli import _in_float64

RELATION_TITLES = {
    "translation": "translation part (m)",
    "rotation_angle": "rotation angle in radians (rad)",
    "full": "full transformation (unit-less)",
}
_ALIGN_TITLES = {
    None: "(not aligned)",
    "se3": "(with SE(3) Umeyama alignment)",
    "sim3": "(with Sim(3) Umeyama alignment)",
}
NO_CACHE_ENV = "JAXQUAT_NO_COMPILATION_CACHE"


def add_parsers(sub) -> None:
    """Register the `ape` and `rpe` verbs on an argparse subparsers object."""
    for verb, text in (
        ("ape", "absolute pose error of an estimate against ground truth (evo_ape)"),
        ("rpe", "relative pose error over all pairs DELTA frames apart (evo_rpe --all_pairs)"),
    ):
        p = sub.add_parser(verb, help=text, description=text + ". Prints evo's statistics table.")
        p.add_argument("est", help="estimated trajectory file")
        p.add_argument("gt", help="ground-truth (reference) trajectory file")
        if verb == "rpe":
            p.add_argument(
                "--delta", type=int, default=1, help="frame distance of the pairs (default 1)"
            )
        p.add_argument(
            "--relation",
            choices=list(RELATION_TITLES),
            default="translation",
            help="translation (m, default), rotation_angle (rad) or full (‖E − I‖ of the 4×4)",
        )
        p.add_argument(
            "--align",
            action="store_true",
            help="Umeyama SE(3) alignment of est to gt first (evo's -a)",
        )
        p.add_argument(
            "--scale",
            action="store_true",
            help="with --align: also correct the scale, Sim(3) (evo's -as)",
        )
        p.add_argument(
            "--format",
            choices=["tum", "csv", "kitti"],
            default="tum",
            help="tum/csv: timestamp tx ty tz qx qy qz qw, associated by timestamp; "
            "kitti: 12 numbers (3×4 [R|t]) per row, associated by index",
        )
        p.add_argument(
            "--max-diff",
            type=float,
            default=0.01,
            help="max timestamp difference, s (default 0.01)",
        )
        p.add_argument(
            "--offset", type=float, default=0.0, help="time offset added to GT stamps, s"
        )
        p.add_argument(
            "--association",
            choices=["tum", "evo"],
            default="tum",
            help="tum: one to one, closest pairs first (TUM's associate.py, default); "
            "evo: each stamp of the shorter file to its nearest (evo's rule)",
        )
        p.add_argument(
            "--plot",
            metavar="PNG",
            help="write a plot: top view coloured by error, error over time",
        )
        p.add_argument(
            "--save", metavar="JSON", help="write the statistics and per-pose errors as JSON"
        )
        p.add_argument(
            "--no-cache",
            action="store_true",
            help=f"do not use the persistent compilation cache (also: {NO_CACHE_ENV}=1)",
        )


def compilation_cache_dir(no_cache: bool = False, environ=None) -> Path | None:
    """Where the CLI keeps compiled programs: `$XDG_CACHE_HOME/jaxquat/jax` (default `~/.cache`).

    None when switched off (`--no-cache`, or `JAXQUAT_NO_COMPILATION_CACHE` set to anything but
    `""`/`"0"`).
    """
    environ = os.environ if environ is None else environ
    if no_cache or environ.get(NO_CACHE_ENV, "") not in ("", "0"):
        return None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxquat" / "jax"


def _enable_cache(path: Path | None) -> None:
    import jax

    if path is None or jax.config.jax_compilation_cache_dir:  # off, or the user configured one
        return
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs", 0.0
    )  # our programs compile fast


def run(args, print_=print) -> dict:
    """Run the `ape`/`rpe` verb from parsed arguments; returns what `--save` writes."""
    if args.scale and not args.align:
        raise ValueError(
            "--scale needs --align (a Sim(3) alignment); evo's scale-only correction is not offered"
        )
    _enable_cache(compilation_cache_dir(args.no_cache))
    return _evaluate(args, print_)


@_in_float64
def _evaluate(args, print_):
    import jaxquat as jq

    est, ref, times, label = _load_pair(args, print_)
    align = ("sim3" if args.scale else "se3") if args.align else None
    out = {
        "command": args.command,
        "est": str(args.est),
        "gt": str(args.gt),
        "relation": args.relation,
        "align": align,
    }
    if align:
        est, fit = jq.metrics.align_trajectory(est, ref, scale=align == "sim3")
        out["alignment"] = {
            "quaternion": np.asarray(fit.quaternion).tolist(),
            "translation": np.asarray(fit.translation).tolist(),
            "scale": float(fit.scale),
        }
        if bool(fit.degenerate):
            raise ValueError("the estimated positions lie on a line: the alignment is undetermined")
    if args.command == "ape":
        errors, at = jq.metrics.ape(est, ref, relation=args.relation), np.arange(len(ref))
        title = f"APE w.r.t. {RELATION_TITLES[args.relation]}"
    else:
        errors = jq.metrics.rpe(est, ref, delta=args.delta, relation=args.relation)
        at = np.arange(
            args.delta, len(ref)
        )  # each pair (i, i + delta) is reported at i + delta, as evo
        title = f"RPE w.r.t. {RELATION_TITLES[args.relation]}\n"
        title += f"for delta = {args.delta} (frames) using all pairs"
        out["delta"] = args.delta
    stats = {k: float(v) for k, v in jq.metrics.stats(errors).items()}
    title += "\n" + _ALIGN_TITLES[align]
    print_(title + "\n")
    for name, value in sorted(
        stats.items()
    ):  # evo's table: sorted names, right-aligned, 6 decimals
        print_(f"{name:>10}\t{value:.6f}")
    out.update(stats=stats, errors=np.asarray(errors).tolist(), **{label: times[at].tolist()})
    if args.save:
        Path(args.save).write_text(json.dumps(out, indent=1) + "\n")
    if args.plot:
        _plot(
            args.plot,
            title,
            np.asarray(ref)[:, 4:],
            np.asarray(est)[:, 4:],
            at,
            times[at],
            label,
            np.asarray(errors),
            stats,
        )
    return out


def _load_pair(args, print_):
    """`(est (N, 7), ref (N, 7), times (N,), label)`, associated by stamp (tum, csv) or index."""
    from ._kitti_io import read_kitti
    from ._trajectory_io import associate, check_association, read_trajectory

    # every format: KITTI ignores --max-diff and --offset (it pairs by index), but a NaN given
    # there is still a mistake to report, not to pass over in silence
    check_association(args.max_diff, args.offset)
    if args.format == "kitti":
        (_, p_est, q_est), (t, p_gt, q_gt) = read_kitti(args.est), read_kitti(args.gt)
        if len(p_est) != len(p_gt):
            raise ValueError(
                f"KITTI files are associated by index and must have as many poses: "
                f"{args.est} has {len(p_est)}, {args.gt} has {len(p_gt)}"
            )
        i = j = np.arange(len(p_gt))
        label = "index"
    else:
        t_est, p_est, q_est = read_trajectory(args.est, args.format)
        t, p_gt, q_gt = read_trajectory(args.gt, args.format)
        i, j = associate(t_est, t, args.max_diff, args.offset, args.association)
        if len(i) < 2:
            raise ValueError(
                f"only {len(i)} poses matched within {args.max_diff} s: "
                "check --max-diff and --offset"
            )
        print_(f"matched {len(i)} of {len(t_est)} poses (max time difference {args.max_diff} s)")
        label = "timestamps"
    est = np.concatenate([q_est[i], p_est[i]], axis=1)
    ref = np.concatenate([q_gt[j], p_gt[j]], axis=1)
    return est, ref, np.asarray(t, float)[j], label


def _plot(path, title, ref_xyz, est_xyz, at, times, label, errors, stats):
    """evo-style figure: the top view (x, y) with the estimate coloured by error, and the error
    over time with its rmse, mean, median and a ±std band. A bare Agg canvas: no pyplot state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 5), layout="constrained")
    FigureCanvasAgg(fig)
    top, over_time = fig.subplots(1, 2)
    top.plot(ref_xyz[:, 0], ref_xyz[:, 1], "--", color="0.5", label="reference")
    top.plot(est_xyz[:, 0], est_xyz[:, 1], color="0.8", lw=0.8, zorder=1)
    xy = est_xyz[at, :2]  # RPE: each pair's error drawn at its second pose, as evo
    dots = top.scatter(xy[:, 0], xy[:, 1], c=errors, cmap="jet", s=6, zorder=2, label="estimate")
    top.set(
        aspect="equal",
        xlabel="x (m)",
        ylabel="y (m)",
        title="estimate coloured by error (top view)",
    )
    top.legend(loc="best")
    fig.colorbar(dots, ax=top, label=title.splitlines()[0])
    times = times - times[0] if label == "timestamps" else times
    over_time.plot(times, errors, color="0.3", lw=1, label="error")
    for name, style in (("rmse", "-"), ("median", ":"), ("mean", "--")):
        over_time.axhline(
            stats[name],
            ls=style,
            color={"rmse": "C0", "median": "C1", "mean": "C2"}[name],
            label=name,
        )
    over_time.axhspan(
        stats["mean"] - stats["std"],
        stats["mean"] + stats["std"],
        color="C2",
        alpha=0.15,
        label="std",
    )
    over_time.set(xlabel="t − t₀ (s)" if label == "timestamps" else "index", ylabel="error")
    over_time.set_title(title, fontsize="medium")
    over_time.legend(loc="best")
    fig.savefig(path, dpi=90)
