"""Command line: `python -m jaxquat` runs the built-in demo."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxquat", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("demo", help="interpolate two orientations; gradients at ω = 0 (the default)")
    args = parser.parse_args(argv)
    from ._demo import slerp_demo

    if args.command in (None, "demo"):
        slerp_demo()
    return 0


if __name__ == "__main__":
    sys.exit(main())
