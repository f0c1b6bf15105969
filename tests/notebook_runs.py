"""Each notebook is executed once per test run, and the executed copy is shared.

Two tests need an executed notebook: tests/test_notebooks.py (it ran without errors and drew a
figure) and tests/test_docs_build.py (the API reference renders it, outputs included). Executing
is the expensive part — the notebooks are minutes of the suite's CI time — so it must happen
once, not once per consumer, whichever test comes first and on whichever pytest-xdist worker.

The executed notebook is cached in the directory that all workers of one run share (the parent
of each worker's base temporary directory, the pattern pytest-xdist documents for session data),
under a per-notebook lock: the first test to want a notebook executes it, a test on another
worker waits for that run and then reads the result. A notebook that failed is cached too
(partially executed, with the error in its outputs or in its metadata), so that both tests report
the same failure instead of running it again.
"""

from __future__ import annotations

import fcntl
import importlib.util
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

from helpers import compile_speed_flags

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
# Metadata key of an error that no cell holds as its output (a timeout, a dead kernel).
_FAILURE = "jaxquat_execution_failure"

# docs/make_figures.py defines which cells draw the README's figures (tags `figure:NAME`).
_spec = importlib.util.spec_from_file_location("make_figures", ROOT / "docs" / "make_figures.py")
make_figures = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_figures)


def cache_dir(tmp_path_factory) -> Path:
    """The directory shared by every worker of this run (not by earlier runs)."""
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = shared / "executed-notebooks"
    path.mkdir(exist_ok=True)
    return path


@contextmanager
def _locked(path: Path, blocking: bool = True):
    """An exclusive lock on `path` (flock: released if the holder dies); yields False if busy."""
    with open(path, "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _execute(path: Path) -> nbformat.NotebookNode:
    """Run the notebook top to bottom in a fresh kernel, as a reader's would run it."""
    env = {
        # The kernel is started as `python`: make that this interpreter (the test environment).
        "PATH": os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""),
        "MPLBACKEND": "module://matplotlib_inline.backend_inline",
        # The suite's compile-speed flags as conftest.py set them (none under
        # JAXQUAT_DEFAULT_COMPILER=1) and nothing else a test may have put in XLA_FLAGS (a device
        # count): they change how XLA:CPU optimises, not which code the notebook runs, and took
        # the six notebooks from ~200 s to ~150 s on 2 cores. (A reader's kernel has XLA's
        # defaults, as `python docs/make_figures.py` does.)
        "XLA_FLAGS": " ".join(compile_speed_flags(os.environ.get("XLA_FLAGS", ""))),
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    nb = nbformat.read(path, as_version=4)
    try:
        resources = {"metadata": {"path": str(path.parent)}}
        NotebookClient(nb, timeout=600, kernel_name="python3", resources=resources).execute()
    except CellExecutionError:
        pass  # the failing cell holds the error as its output, and problems() reports it
    except Exception as error:  # a timeout or a dead kernel: no cell holds it
        nb.metadata[_FAILURE] = f"{type(error).__name__}: {str(error)[-2000:]}"
    finally:
        for k, v in saved.items():
            if v is None:
                del os.environ[k]
            else:
                os.environ[k] = v
    return nb


def executed(path: Path, tmp_path_factory, blocking: bool = True) -> nbformat.NotebookNode | None:
    """The executed notebook, running it now unless this run has already done so.

    With `blocking=False`, returns None at once if another worker is executing it right now.
    """
    cache = cache_dir(tmp_path_factory)
    done = cache / path.name
    with _locked(cache / f"{path.stem}.lock", blocking) as acquired:
        if not acquired:
            return None
        if not done.exists():
            nb = _execute(path)
            nbformat.write(nb, done.with_suffix(".tmp"))
            done.with_suffix(".tmp").replace(done)
        return nbformat.read(done, as_version=4)


def all_executed(tmp_path_factory) -> dict[str, nbformat.NotebookNode]:
    """Every notebook, executed: runs those nobody is running, then waits for the others."""
    results: dict[str, nbformat.NotebookNode] = {}
    for blocking in (False, True):  # first take the free ones, then wait for the busy ones
        for path in NOTEBOOKS:
            if path.name in results:
                continue
            if (nb := executed(path, tmp_path_factory, blocking)) is not None:
                results[path.name] = nb
    return results


def problems(name: str, nb: nbformat.NotebookNode) -> list[str]:
    """Why an executed notebook is not acceptable: errors, no figure, or a cell tagged
    `figure:NAME` (a README figure) that drew none. Empty if it is."""
    found = []
    if _FAILURE in nb.metadata:
        found.append(f"{name}: {nb.metadata[_FAILURE]}")
    for i, cell in enumerate(nb.cells):
        for out in cell.get("outputs", []):
            if out.output_type == "error":
                found.append(f"{name}, cell {i}: {out.ename}: {out.evalue}")
    if not any("image/png" in o.get("data", {}) for c in nb.cells for o in c.get("outputs", [])):
        found.append(f"{name}: no figure was drawn")
    # checked here, on the run test_notebooks.py makes, not by a test of its own that would wait
    # for another worker's run of the same notebook
    silent = sorted(set(make_figures.tagged_cells(nb)) - set(make_figures.figures_in(nb)))
    if silent:
        found.append(f"{name}: the cells tagged {silent} drew no figure (docs/make_figures.py)")
    return found
