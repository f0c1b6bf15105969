"""10⁶-line TUM read: jaxquat.io.read_trajectory against numpy.loadtxt in the same process
(interleaved, best of 3; peak memory by tracemalloc, which sees NumPy's buffers).

    python benchmarks/read_trajectory.py [lines]
"""
import os, sys, tempfile, time, tracemalloc
import numpy as np
from jaxquat._trajectory_io import read_trajectory
n = int(sys.argv[1]) if len(sys.argv) > 1 else 10**6
rng = np.random.default_rng(0)
path = os.path.join(tempfile.mkdtemp(), "big.txt")
t = 1305031102.0 + np.arange(n) * 0.01
rows = np.column_stack([t, rng.normal(size=(n, 3)), rng.normal(size=(n, 4))])
np.savetxt(path, rows, fmt=["%.6f"] + ["%.4f"] * 7, header="timestamp tx ty tz qx qy qz qw")
size = os.path.getsize(path)
ours, ref = [], []
for _ in range(3):
    a = time.perf_counter(); np.loadtxt(path, comments="#"); ref.append(time.perf_counter() - a)
    a = time.perf_counter(); read_trajectory(path); ours.append(time.perf_counter() - a)
tracemalloc.start(); np.loadtxt(path, comments="#"); ref_peak = tracemalloc.get_traced_memory()[1]; tracemalloc.stop()
tracemalloc.start(); out = read_trajectory(path); our_peak = tracemalloc.get_traced_memory()[1]; tracemalloc.stop()
print(f"{n} lines, {size/1e6:.1f} MB: loadtxt {min(ref):.3f} s, read_trajectory {min(ours):.3f} s "
      f"(ratio {min(ours)/min(ref):.2f}); peak memory loadtxt {ref_peak/1e6:.0f} MB, ours {our_peak/1e6:.0f} MB "
      f"({our_peak/size:.2f}x the file)")
