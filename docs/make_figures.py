"""Regenerate the README's figures, docs/figures/*.png, from the notebooks that draw them.

A code cell tagged `figure:NAME` in a notebook (cell metadata `tags`) draws the figure saved as
docs/figures/NAME.png: its last image/png output. The figures are the notebooks' own outputs,
so the README shows exactly what the notebooks plot and there is no second copy of the plotting
code. Run after changing a tagged cell, and commit the PNGs:

    python docs/make_figures.py                # executes the notebooks that have tagged cells
    python docs/make_figures.py --from DIR     # or takes already executed copies from DIR

The tests check (cheaply, without re-rendering) that every tagged figure exists here, that the
README links it, and that the tagged cells still draw a figure (tests/test_figures.py).
"""

from __future__ import annotations

import argparse
import base64
import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
FIGURE_DIR = ROOT / "docs" / "figures"
TAG = "figure:"


def tagged_cells(nb) -> dict[str, int]:
    """{figure name: cell index} of the cells tagged `figure:NAME`."""
    tags = ((i, t) for i, c in enumerate(nb.cells) for t in c.metadata.get("tags", []))
    return {t[len(TAG):]: i for i, t in tags if t.startswith(TAG)}


def figures_in(nb) -> dict[str, bytes]:
    """{figure name: PNG bytes} of an executed notebook's tagged cells (those that drew one)."""
    found = {}
    for name, i in tagged_cells(nb).items():
        outputs = nb.cells[i].get("outputs", [])
        pngs = [o.data["image/png"] for o in outputs if "image/png" in o.get("data", {})]
        if pngs:
            found[name] = base64.b64decode(pngs[-1])
    return found


def execute(path: Path):
    """Run a notebook top to bottom in a fresh kernel (this interpreter, inline figures)."""
    os.environ["PATH"] = os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", "")
    os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    nb = nbformat.read(path, as_version=4)
    resources = {"metadata": {"path": str(path.parent)}}
    NotebookClient(nb, timeout=600, kernel_name="python3", resources=resources).execute()
    return nb


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="executed", type=Path,
                        help="folder of already executed notebooks")
    args = parser.parse_args(argv)
    FIGURE_DIR.mkdir(exist_ok=True)
    for path in sorted(NOTEBOOK_DIR.glob("*.ipynb")):
        wanted = tagged_cells(nbformat.read(path, as_version=4))
        if not wanted:
            continue
        if args.executed:
            nb = nbformat.read(args.executed / path.name, as_version=4)
        else:
            nb = execute(path)
        drawn = figures_in(nb)
        if missing := sorted(set(wanted) - set(drawn)):
            print(f"{path.name}: the cells tagged {missing} drew no figure", file=sys.stderr)
            return 1
        for name, png in drawn.items():
            (FIGURE_DIR / f"{name}.png").write_bytes(png)
            print(f"docs/figures/{name}.png  <- {path.name}, cell {wanted[name]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
