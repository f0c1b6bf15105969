"""The README's tour and the `python -m jaxquat` demo run, so that they never rot."""

import re
import subprocess
import sys
from pathlib import Path

import jaxquat as jq

ROOT = Path(__file__).resolve().parents[1]


def test_readme_tour_runs():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no python tour"
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {})


def test_slerp_demo_prints_finite_gradient_at_equal_endpoints():
    out = subprocess.run([sys.executable, "-m", "jaxquat", "slerp"], capture_output=True, text=True, timeout=300, check=True).stdout
    assert "d slerp / d t       = [0. 0. 0. 0.]" in out
    assert "nan" in out.split("naive")[1]  # the naive formula is shown failing ...
    assert "jaxquat: value [1. 0. 0. 0.]" in out  # ... and jaxquat not
    assert "2.0000 rad" in out


def test_version_and_public_names():
    assert isinstance(jq.__version__, str)
    for name in ["identity", "from_axis_angle", "to_axis_angle", "norm", "normalize", "conjugate", "inverse",
                 "multiply", "dot", "rotate", "difference", "log", "exp", "power", "slerp", "angle",
                 "angle_between", "canonicalize", "to_matrix", "from_matrix", "to_rotvec", "from_rotvec",
                 "to_euler", "from_euler", "from_xyzw", "to_xyzw", "random", "mean", "interpolate"]:
        assert callable(getattr(jq, name)), name
