"""The host process's memory allocator, as XLA:CPU sees it."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX, _M_ARENA_MAX = -1, -4, -8
_SETTINGS = ((_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, 2**31 - 1), (_M_ARENA_MAX, 1))

# The same, for a process's environment (read by glibc at start-up).
GLIBC_TUNABLES = "glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=2147483647:glibc.malloc.arena_max=1"


def _glibc():
    """The C library if it is glibc (it has `gnu_get_libc_version`), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "gnu_get_libc_version") and hasattr(libc, "mallopt") else None


def tune_host_allocator() -> bool:
    """Make glibc's `malloc` keep freed memory for reuse, so XLA:CPU stops page-faulting on every call.

    XLA:CPU allocates a program's temporaries and outputs afresh on every call. glibc serves
    an allocation above its mmap threshold (at most 32 MiB) with a fresh mapping and unmaps it on
    `free`, so the next call faults on each of its 4 KiB pages again; freed heap memory above the
    trim threshold is returned to the system the same way. For a program with ~40 MiB of
    temporaries (10⁶ float32 rows) that is ~10⁴ page faults and 15–20 ms per call on a 2-core
    VM: `to_euler` ran 21.5 -> 7.6 ms and slerp's gradient 46 -> 26 ms with this setting
    (`benchmarks/results/*_cpu_tuned.md`), and JAX programs from any library gain alike.

    What it sets, with `mallopt` (process-wide, from then on): no mmap for large blocks
    (`M_MMAP_MAX = 0`), no trimming of the heap's free top below 2 GiB (`M_TRIM_THRESHOLD`), and
    one arena for all threads (`M_ARENA_MAX = 1`: XLA's worker threads' arenas are mapped heaps,
    which glibc shrinks). Call it at start-up, before the first JAX computation, so that XLA's
    threads share that arena. The same from the environment, read by glibc at process start:
    `GLIBC_TUNABLES=glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=2147483647:glibc.malloc.arena_max=1`.
    jaxquat never calls it by itself.

    The cost is memory. Freed memory stays with the process, and the heap grows until the
    pattern of a loop's calls fits in it: a loop calling `to_euler` on 2·10⁶ rows (107 MB per
    call) settled after ~10 calls at 950 MiB resident, against 450 MiB by default, and took no
    page fault after that (on a loaded host the heap now and then grows once more: the order in
    which a call's buffers are freed varies). jemalloc or tcmalloc (`LD_PRELOAD`), which ML frameworks recommend on
    CPU for the same reason, are the alternative.

    Returns:
        True if glibc accepted every setting; False elsewhere (macOS, Windows, musl), where it
        does nothing. With jemalloc or tcmalloc preloaded, glibc still accepts the settings,
        but the preloaded allocator serves `malloc`: they then change nothing.

    Examples:
        At the top of a script (not run here: it would change the test process's allocator;
        `tests/test_host.py` runs it in a subprocess):

        >>> import jaxquat as jq
        >>> jq.tune_host_allocator()  # doctest: +SKIP
        True
    """
    libc = _glibc()
    if libc is None:
        return False
    accepted = [libc.mallopt(param, value) == 1 for param, value in _SETTINGS]  # every one, then the verdict
    return all(accepted)
