"""The API reference builds without warnings (`mkdocs build --strict`) and covers the public API."""

import re
import subprocess
import sys
from pathlib import Path

import jaxquat as jq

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


def test_mkdocs_build_strict(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    page = (tmp_path / "api" / "slerp" / "index.html").read_text()
    assert "jaxquat.slerp" in page and "algebraic" in page  # the docstring text, not just a heading
    assert (tmp_path / "api" / "manifold" / "index.html").read_text().count("riemannian") >= 2
