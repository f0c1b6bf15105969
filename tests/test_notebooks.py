"""Every notebook in notebooks/ runs top to bottom in a fresh kernel (nbclient), draws a figure,
and is committed with its outputs stripped.

The execution itself lives in notebook_runs.py: each notebook runs once per test run, and the
API reference build (test_docs_build.py) renders the same executed copy instead of running it again.
"""

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_notebook, new_output

from notebook_runs import NOTEBOOKS, executed, problems


def test_the_six_notebooks_exist():
    assert [p.stem[:2] for p in NOTEBOOKS] == ["01", "02", "03", "04", "05", "06"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            stripped = cell.outputs == [] and cell.execution_count is None
            assert stripped, f"{path.name}: strip the outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, tmp_path_factory):
    found = problems(path.name, executed(path, tmp_path_factory))
    assert not found, "\n".join(found)


def test_a_failing_notebook_is_reported_by_name_cell_and_error():
    error = new_output("error", ename="ZeroDivisionError", evalue="division by zero", traceback=[])
    failed = new_notebook(cells=[new_code_cell("x = 1"), new_code_cell("1 / 0", outputs=[error])])
    assert problems("09_broken.ipynb", failed) == [
        "09_broken.ipynb, cell 1: ZeroDivisionError: division by zero",
        "09_broken.ipynb: no figure was drawn",
    ]
    failed.metadata["jaxquat_execution_failure"] = "DeadKernelError: Kernel died"
    assert problems("09_broken.ipynb", failed)[0] == "09_broken.ipynb: DeadKernelError: Kernel died"
    figure = new_output("display_data", data={"image/png": "iVBO"})
    drew = new_notebook(cells=[new_code_cell("plot()", outputs=[figure])])
    assert problems("10_fine.ipynb", drew) == []
