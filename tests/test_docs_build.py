"""The API reference builds without warnings (`mkdocs build --strict`), covers the public API,
and renders every notebook with its outputs (figures included)."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import nbformat

import jaxquat as jq

from notebook_runs import NOTEBOOKS, all_executed, problems

ROOT = Path(__file__).resolve().parents[1]


def _public(module, prefix):
    return {f"{prefix}.{n}" for n in dir(module) if not n.startswith("_") and callable(getattr(module, n))}


def test_every_public_function_is_in_the_reference():
    pages = "\n".join(p.read_text() for p in (ROOT / "docs").rglob("*.md"))
    documented = set(re.findall(r"^::: (jaxquat[\w.]*)", pages, flags=re.M))
    public = _public(jq, "jaxquat") - {"jaxquat.fit", "jaxquat.losses", "jaxquat.manifold"}
    public |= _public(jq.fit, "jaxquat.fit") - {"jaxquat.fit.SOLVERS", "jaxquat.fit.LOSSES"}
    public |= _public(jq.pose, "jaxquat.pose")
    whole_modules = {"jaxquat.losses", "jaxquat.manifold"} & documented
    missing = {n for n in public if n not in documented} - {n for n in public if n.rsplit(".", 1)[0] in whole_modules}
    assert not missing, f"public functions missing from docs/: {sorted(missing)}"


def test_every_notebook_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    missing = [p.name for p in NOTEBOOKS if f"notebooks/{p.name}" not in nav]
    assert not missing, f"notebooks missing from mkdocs.yml's nav: {missing}"


def test_mkdocs_build_strict(tmp_path, tmp_path_factory):
    # CI time: the notebooks are the expensive part of this build, and test_notebooks.py needs
    # them executed too, so each is executed once per test run (notebook_runs.py, shared across
    # pytest-xdist workers) and this build renders those executed copies with mkdocs-jupyter's
    # execution off. Measured on the CI machine's 2 cores: rendering the six executed notebooks
    # adds ~2.5 s of CPU to the build (0.9 s -> 3.4 s); executing them at build time instead
    # (execute: true, what a plain `mkdocs build` does) would add the notebooks' whole run a
    # second time: a plain build took 183 s of CPU against 3.4 s here — or, with
    # test_notebooks.py reading the build's output, run all six serially inside this one test
    # instead of spread over the two workers.
    notebooks = all_executed(tmp_path_factory)
    found = [msg for name, nb in notebooks.items() for msg in problems(name, nb)]
    assert not found, "a notebook failed; the reference would show it broken:\n" + "\n".join(found)
    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", docs, ignore=shutil.ignore_patterns("notebooks"))
    (docs / "notebooks").mkdir()
    for name, nb in notebooks.items():
        nbformat.write(nb, docs / "notebooks" / name)
    site = tmp_path / "site"
    env = dict(os.environ, JAXQUAT_DOCS_DIR=str(docs), JAXQUAT_DOCS_EXECUTE="false")
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q",
         "-f", str(ROOT / "mkdocs.yml"), "-d", str(site)],
        capture_output=True, text=True, cwd=ROOT, timeout=600, env=env,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    page = (site / "api" / "slerp" / "index.html").read_text()
    assert "jaxquat.slerp" in page and "algebraic" in page  # the docstring text, not just a heading
    assert (site / "api" / "manifold" / "index.html").read_text().count("riemannian") >= 2
    for path in NOTEBOOKS:
        html = (site / "notebooks" / path.stem / "index.html").read_text()
        # an <img> per figure (the stylesheet has data:image/png URLs of its own: not those)
        shown = len(re.findall(r'<img [^>]*src="data:image/png;base64,', html))
        drawn = sum("image/png" in o.get("data", {}) for c in notebooks[path.name].cells
                    for o in c.get("outputs", []))
        assert shown == drawn >= 1, f"{path.name}: {drawn} figures drawn, {shown} on the rendered page"
