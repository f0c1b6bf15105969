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

from helpers import compile_speed_flags

ROOT = pathlib.Path(__file__).resolve().parents[1]


# Two subprocesses, which the pytest-xdist workers share out (each is a work unit of its own,
# conftest.py), each collecting only its modules: one per module cost ~15 s of start-up apiece.
GROUPS = {
    "primitives": ["test_hostile_primitives.py", "test_losses.py", "test_public.py"],
    "metrics-and-contract": ["test_hostile_pose_metrics.py", "test_metrics.py", "test_gradient_contract.py"],
}


def test_every_module_with_marked_tests_is_run_here(request):
    grouped = {m for modules in GROUPS.values() for m in modules}
    marking = {p.name for p in (ROOT / "tests").glob("test_*.py")
               if p.name != "test_compiled_rounding.py" and "mark.compiled_rounding" in p.read_text()}
    collected = {item.nodeid.partition("::")[0].rpartition("/")[2] for item in request.session.items
                 if item.get_closest_marker("compiled_rounding")}
    assert marking | collected <= grouped, f"add {sorted((marking | collected) - grouped)} to GROUPS"


@pytest.mark.skipif(bool(os.environ.get("JAXQUAT_DEFAULT_COMPILER")),
                    reason="already under the default compiler: the marked tests run in this process")
@pytest.mark.parametrize("group", GROUPS)
def test_exact_results_under_the_default_compiler(request, group):
    env = dict(os.environ, JAXQUAT_DEFAULT_COMPILER="1")
    env.pop("PYTEST_XDIST_WORKER", None)  # a run of its own (conftest.py: its compilation cache is reused)
    speed = compile_speed_flags(env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split() if f not in speed)
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-m", "compiled_rounding", "-o", "addopts=",
            "-p", "no:cacheprovider", *(f"tests/{m}" for m in GROUPS[group])]
    if request.config.getoption("--all"):
        args.append("--all")
    run = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-3000:]
    assert " passed" in run.stdout and " failed" not in run.stdout, run.stdout[-2000:]
