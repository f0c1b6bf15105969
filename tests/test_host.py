"""`tune_host_allocator`: glibc keeps XLA:CPU's freed temporaries, so calls stop page-faulting.

Run in subprocesses: the setting is process-wide and would change the test workers' allocator.
"""

import json
import os
import subprocess
import sys

import pytest

from jaxquat._host import _glibc

# A program with ~80 MiB of temporaries and 23 MiB of output (to_euler at 2·10⁶ float32 rows),
# called as a loop would (each output alive while the next call runs) until glibc's heap has
# grown to fit the pattern (~10 calls), then its minor page faults per call counted over eight
# windows of three calls, the quietest window reported: on a loaded host the order in which a
# call's buffers are freed varies, and the heap may grow once more (one window in four, under
# two busy processes on 2 cores), while by default every window faults on every fresh page.
_SCRIPT = """
import json, resource, sys
import jaxquat as jq
tuned = jq.tune_host_allocator() if sys.argv[1] == "tuned" else None
import jax, jax.numpy as jnp, numpy as np
q = jnp.asarray(np.random.default_rng(0).normal(size=(2_000_000, 4)).astype(np.float32))
f = jax.jit(lambda q: jq.to_euler(q, "xyz"))
temp = f.lower(q).compile().memory_analysis().temp_size_in_bytes
first = np.asarray(f(q))
for _ in range(15):
    out = jax.block_until_ready(f(q))
windows = []
for _ in range(8):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(3):
        out = jax.block_until_ready(f(q))
    windows.append((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 3)
same = bool(np.array_equal(first, np.asarray(out), equal_nan=True))
print(json.dumps(dict(tuned=tuned, faults=min(windows), windows=windows, temp=temp, same=same)))
"""


def _run(mode):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("GLIBC_TUNABLES", None)
    done = subprocess.run([sys.executable, "-c", _SCRIPT, mode], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(_glibc() is None, reason="mallopt is glibc's (Linux)")
def test_tuned_allocator_stops_the_per_call_page_faults_and_changes_no_result():
    tuned = _run("tuned")
    assert tuned["tuned"] is True
    if tuned["temp"] <= 64 * 2**20:  # XLA fused the program tighter: not the case this tests
        pytest.skip(f"to_euler's temporaries are {tuned['temp']} bytes, not above 2 x 32 MiB")
    # 4 KiB pages of 80 MiB of temporaries alone would be ~2·10⁴ faults per call; reused memory
    # takes none (measured: 0-100 per call, the rest of the process)
    assert tuned["faults"] < 1000, tuned
    assert tuned["same"]


@pytest.mark.skipif(_glibc() is None, reason="mallopt is glibc's (Linux)")
def test_default_allocator_is_untouched_by_importing_jaxquat():
    # jaxquat never changes the allocator by itself: without the call, the program's
    # temporaries are mapped afresh (unless the host's transparent huge pages are "always",
    # which makes each fault cover 2 MiB)
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            thp = f.read()
    except OSError:
        pytest.skip("no transparent-huge-page setting to read")
    if "[always]" in thp:
        pytest.skip("THP always: few faults either way")
    default = _run("default")
    assert default["tuned"] is None and default["faults"] > 1000, default  # even the quietest window


def test_elsewhere_it_does_nothing_and_says_so(monkeypatch):
    import jaxquat as jq

    monkeypatch.setattr(sys, "platform", "darwin")
    assert jq.tune_host_allocator() is False


def test_the_documented_environment_line_is_the_one_applied():
    import jaxquat as jq
    from jaxquat import _host

    assert f"GLIBC_TUNABLES={_host.GLIBC_TUNABLES}" in " ".join(jq.tune_host_allocator.__doc__.split())
    names = {"mmap_max": _host._M_MMAP_MAX, "trim_threshold": _host._M_TRIM_THRESHOLD, "arena_max": _host._M_ARENA_MAX}
    tunables = dict(item.removeprefix("glibc.malloc.").split("=") for item in _host.GLIBC_TUNABLES.split(":"))
    assert {names[k]: int(v) for k, v in tunables.items()} == dict(_host._SETTINGS)
