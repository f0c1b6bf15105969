"""The `compiled_rounding` tests, compiled as users' programs are.

The suite compiles with fast flags that skip LLVM's optimisation passes (conftest.py); with them go
changes of rounding that users' programs see: fused multiply-adds, reordered reductions. A test
asserting an exact result that holds only if a formulation survives such changes (a gradient
exactly 0 at bit-identical inputs, under jit) would pass under the fast flags on code that fails
it for users. Those tests carry the marker `compiled_rounding`; the main run skips them and this
test runs them all in one subprocess under XLA's default flags (JAXQUAT_DEFAULT_COMPILER=1).
"""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.skipif(bool(os.environ.get("JAXQUAT_DEFAULT_COMPILER")),
                    reason="already under the default compiler: the marked tests run in this process")
def test_exact_results_under_the_default_compiler(request):
    env = dict(os.environ, JAXQUAT_DEFAULT_COMPILER="1")
    env.pop("PYTEST_XDIST_WORKER", None)  # a run of its own (conftest.py: its compilation cache is reused)
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if "optimization_level" not in f and "expensive_passes" not in f)
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-m", "compiled_rounding", "-o", "addopts=",
            "-p", "no:cacheprovider", "tests"]
    if request.config.getoption("--all"):
        args.append("--all")
    run = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-3000:]
    assert " passed" in run.stdout and " failed" not in run.stdout, run.stdout[-2000:]
