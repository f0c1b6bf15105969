"""Sharded inputs: results equal the unsharded call, outputs stay sharded, nothing is gathered.

The check runs in a subprocess because the number of host devices
(`XLA_FLAGS=--xla_force_host_platform_device_count=4`) is fixed when JAX starts.
"""

import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).with_name("sharding_check.py")


def test_the_suite_itself_runs_on_one_host_device():
    # Regression: the check script once set the 4-device flag at import, and --doctest-modules
    # imported it into every worker, so the whole suite (and the notebook kernels) ran on 4 devices.
    import jax

    assert "device_count" not in os.environ.get("XLA_FLAGS", "")
    assert jax.local_device_count() == 1


def test_batched_functions_on_four_host_devices():
    # the mesh types (Explicit and Auto sharding) in one subprocess: the references are shared
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    env = {**os.environ, "XLA_FLAGS": flags.strip(), "JAX_PLATFORMS": "cpu"}
    # the quick tier checks Explicit sharding (the default of jax.make_mesh); --all both
    types = ("Explicit", "Auto") if os.environ.get("JAXQUAT_ALL_TESTS") == "1" else ("Explicit",)
    run = subprocess.run([sys.executable, str(SCRIPT), *types], capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr
    for axis_type in types:
        lines = [line for line in run.stdout.splitlines() if line.startswith(axis_type + " ")]
        assert len(lines) == 12, run.stdout  # every case reported "equal, sharded, no all-gather"
