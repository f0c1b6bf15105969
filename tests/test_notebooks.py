"""Every notebook in notebooks/ runs top to bottom in a fresh kernel (nbclient), draws a figure,
and is committed with its outputs stripped.

The execution itself lives in notebook_runs.py: each notebook runs once per test run, and the
API reference build (test_docs_build.py) renders the same executed copy instead of running it again.
"""

import nbformat
import pytest

from notebook_runs import NOTEBOOKS, executed, problems


def test_the_six_notebooks_exist():
    assert [p.stem[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04", "05", "06"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: strip the outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, tmp_path_factory):
    found = problems(path.name, executed(path, tmp_path_factory))
    assert not found, "\n".join(found)
