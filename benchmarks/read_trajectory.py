"""10⁶-line TUM read: jaxquat.io.read_trajectory against numpy.loadtxt in the same process
(interleaved, best of 3; peak memory by tracemalloc, which sees NumPy's buffers).

    python benchmarks/read_trajectory.py [lines]

Both sides share the machine, so contention inflates them alike; compare the ratio.
"""

import os
import sys
import tempfile
import time
import tracemalloc

import numpy as np

from jaxquat.io import read_trajectory


def _seconds(fn):
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _peak(fn):
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def main(n: int) -> None:
    rng = np.random.default_rng(0)
    path = os.path.join(tempfile.mkdtemp(), "big.txt")
    rows = np.column_stack([1305031102.0 + 0.01 * np.arange(n), rng.normal(size=(n, 7))])
    np.savetxt(path, rows, fmt=["%.6f"] + ["%.4f"] * 7, header="timestamp tx ty tz qx qy qz qw")
    size = os.path.getsize(path)
    ref = lambda: np.loadtxt(path, comments="#")  # noqa: E731
    ours = lambda: read_trajectory(path)  # noqa: E731
    t_ref, t_ours = [], []
    for _ in range(3):
        t_ref.append(_seconds(ref))
        t_ours.append(_seconds(ours))
    p_ref, p_ours = _peak(ref), _peak(ours)
    print(f"{n} lines, {size / 1e6:.1f} MB: loadtxt {min(t_ref):.3f} s, read_trajectory {min(t_ours):.3f} s "
          f"(ratio {min(t_ours) / min(t_ref):.2f}); peak memory loadtxt {p_ref / 1e6:.0f} MB, "
          f"read_trajectory {p_ours / 1e6:.0f} MB ({p_ours / size:.2f}x the file)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10**6)
