"""jaxquat command line.

    python -m jaxquat                       # demo: fit a known similarity on built-in TUM data
    python -m jaxquat slerp                 # demo: slerp path and its gradient at ω = 0
    python -m jaxquat align EST GT [--scale] [--format tum|csv] [--max-diff S] [--offset S] [--association tum|evo]
    python -m jaxquat ape EST GT [--align [--scale]] [--relation R] [--format tum|csv|kitti] [--plot PNG] [--save JSON]
    python -m jaxquat rpe EST GT [--delta N] (the same options)
"""

from __future__ import annotations

import argparse
import sys

from . import _cli_metrics


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxquat", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("demo", help="fit a known similarity transform on built-in data (the default)")
    sub.add_parser("slerp", help="interpolate two orientations; gradients at ω = 0")
    al = sub.add_parser("align", help="align an estimated trajectory to ground truth")
    al.add_argument("est", help="estimated trajectory file")
    al.add_argument("gt", help="ground-truth trajectory file")
    al.add_argument("--scale", action="store_true", help="also fit a scale (Umeyama similarity)")
    al.add_argument("--format", choices=["tum", "csv"], default="tum", help="timestamp tx ty tz qx qy qz qw")
    al.add_argument("--max-diff", type=float, default=0.01, help="max timestamp difference, s (default 0.01)")
    al.add_argument("--offset", type=float, default=0.0, help="time offset added to GT stamps, s")
    al.add_argument("--association", choices=["tum", "evo"], default="tum",
                    help="tum: one to one, closest pairs first (default); evo: evo's nearest-stamp rule")
    _cli_metrics.add_parsers(sub)  # ape, rpe
    args = parser.parse_args(argv)
    from . import _cli, _demo

    try:
        if args.command in ("ape", "rpe"):
            _cli_metrics.run(args)
        elif args.command == "align":
            _cli.align(args.est, args.gt, scale=args.scale, fmt=args.format, max_diff=args.max_diff, offset=args.offset,
                       association=args.association)
        elif args.command == "slerp":
            _demo.slerp_demo()
        else:
            _cli.demo()
    except ValueError as e:  # malformed files, too few matches: a clear message, no traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
