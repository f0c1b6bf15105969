"""Timing harness shared by the benchmark scripts (not part of the library).

* JAX functions are jitted; the first call (trace + compile + run) is reported apart as the
  compile time, then the median of repeats with `block_until_ready`.
* Eager peers (NumPy, SciPy, numpy-quaternion) get the same median of repeats.
* The floor of an op is a fused elementwise XLA loop over the same bytes: it reads every element
  of the op's inputs once and writes as many elements as the op's outputs (`floor_fn`), timed in
  the same run as the op, so `op / floor` is a ratio measured under the same machine load.
* `JAXQUAT_BENCH_ALLOCATOR=tuned` in the environment calls `jaxquat.tune_host_allocator()` when
  the harness is imported (before any JAX computation), and `machine()` says so.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxquat

ALLOCATOR_TUNED = os.environ.get("JAXQUAT_BENCH_ALLOCATOR") == "tuned" and jaxquat.tune_host_allocator()


def median_seconds(fn, *args, repeats=None, budget=1.0):
    """Median wall time of `fn(*args)` (results blocked on), after one warm-up call."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    if repeats is None:  # at least 3 repeats, unless one call alone exceeds the budget
        repeats = int(np.clip(budget / max(first, 1e-6), 1 if first > budget else 3, 50))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), first


def time_jax(fn, *args, **kw):
    """(median seconds, compile seconds) of a jitted function."""
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    run, _ = median_seconds(compiled, *args, **kw)
    return run, compile_s


def copy_bandwidth(nbytes=256 * 2**20):
    """Best streaming bandwidth (read + write bytes per second) of NumPy and XLA copies."""
    x = np.random.default_rng(0).random(nbytes // 8)
    y = np.empty_like(x)
    np_s, _ = median_seconds(lambda: np.copyto(y, x), repeats=5)
    xj = jax.device_put(x.astype(np.float32))
    jax_s, _ = time_jax(lambda a: a * 2.0, xj, repeats=5)
    return max(2 * x.nbytes / np_s, 2 * xj.nbytes / jax_s)


def floor_fn(n_out):
    """A jitted fused elementwise loop reading its (flat) inputs once and writing `n_out` elements.

    Each input is cut into chunks of `n_out` elements (the last one zero-padded, which XLA fuses
    as an index-range select) and the chunks are summed: one loop fusion, every input element read
    once, one `(n_out,)` output written; no transcendental work, so it is the memory floor that an
    elementwise op over the same bytes can reach on this machine.
    """

    def fn(*flat):
        acc = None
        for x in flat:
            for start in range(0, x.size, n_out):
                chunk = x[start:start + n_out]
                chunk = jnp.pad(chunk, (0, n_out - chunk.size))
                acc = chunk if acc is None else acc + chunk
        return acc * 2

    return jax.jit(fn)


def time_floor(fn, *args, **kw):
    """Median seconds of the floor loop over the bytes `fn(*args)` reads and writes."""
    n_out = sum(int(np.prod(o.shape)) for o in jax.tree.leaves(jax.eval_shape(fn, *args)))
    flat = [jax.numpy.ravel(a) for a in jax.tree.leaves(args)]
    run, _ = median_seconds(floor_fn(n_out), *flat, **kw)
    return run


def memory_setting() -> str:
    """The host's transparent-huge-page mode and `GLIBC_TUNABLES`: they decide what a large
    temporary costs. XLA:CPU allocates a program's temporaries and outputs on every call; above
    glibc's mmap threshold (at most 32 MiB) each call maps fresh pages and faults on each 4 KiB
    page (~10⁴ faults, 15–20 ms, for a kernel of ~20 passes over 10⁶ float32 rows on this
    project's VM). With `GLIBC_TUNABLES=glibc.malloc.hugetlb=1` (glibc ≥ 2.35; THP mode
    `madvise` or `always`) glibc asks for huge pages and the faults all but vanish; with
    `jaxquat.tune_host_allocator()` (`JAXQUAT_BENCH_ALLOCATOR=tuned`) it reuses freed memory."""
    try:
        with open("/sys/kernel/mm/transparent_hugepage/enabled") as f:
            thp = f.read().split("[")[1].split("]")[0]
    except (OSError, IndexError):
        thp = "unknown"
    tuned = ", malloc tuned (jaxquat.tune_host_allocator)" if ALLOCATOR_TUNED else ""
    return f"THP {thp}, GLIBC_TUNABLES={os.environ.get('GLIBC_TUNABLES', '(unset)')}{tuned}"


def machine() -> str:
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, "
            f"{platform.python_version()}, {memory_setting()}")


def fmt_ms(seconds) -> str:
    if seconds is None:
        return "—"
    ms = seconds * 1e3
    return f"{ms:.3g}" if ms < 100 else f"{ms:.0f}"


def print_table(headers, rows):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(headers)]
    line = lambda cells: "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    print(line(headers))
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print(line(r))


def load_peer(factory):
    """Call a peer's table factory; None (and a note) when the peer is not installed."""
    try:
        return factory()
    except Exception as e:
        print(f"(skipping a peer: {type(e).__name__}: {e})")
        return None


def host_peers_skipped() -> bool:
    """True under `JAXQUAT_BENCH_PEERS=jax` (benchmarks/gpu.py): host-side peers would time the host."""
    import os

    return os.environ.get("JAXQUAT_BENCH_PEERS") == "jax"


def measure_op(op, jax_libs, eager_libs, data, jdata, budget):
    """Time one op for every library that has it: ({lib: seconds}, {lib: compile seconds}).

    `jax_libs[lib][op] = (fn, "arg names")` is jitted; `eager_libs[lib] = (table, prep)` runs
    `fn(*prep(names, data))` with inputs built outside the timed call. Failures are printed.
    """
    times, compiles = {}, {}
    for lib, table in jax_libs.items():
        if table and op in table:
            fn, names = table[op]
            try:
                times[lib], compiles[lib] = time_jax(fn, *(jdata[k] for k in names.split()), budget=budget)
            except Exception as e:
                print(f"({lib} {op}: {type(e).__name__}: {str(e)[:80]})")
    for lib, pair in eager_libs.items():
        if host_peers_skipped():
            break
        if pair and op in pair[0]:
            (fn, names), prep = pair[0][op], pair[1]
            try:
                times[lib], _ = median_seconds(fn, *prep(names, data), budget=budget)
            except Exception as e:
                print(f"({lib} {op}: {type(e).__name__}: {str(e)[:80]})")
    return times, compiles
