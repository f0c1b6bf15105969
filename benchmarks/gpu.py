"""Every benchmark table on the default JAX device (a GPU where one is present), in one run.

    PYTHONPATH=. python benchmarks/gpu.py                # writes benchmarks/results/gpu.md
    PYTHONPATH=. python benchmarks/gpu.py --out -        # print only

Needs only jax, equinox, optimistix, optax and scipy (jaxopt optional: its rows show "—"), so
it runs on an accelerator image with no install. Peers that live on the host (NumPy, SciPy,
numpy-quaternion, roma on CPU torch) are skipped (`JAXQUAT_BENCH_PEERS=jax`): their times would
measure the host, not the device. JAX peers (jaxlie, fastquat) run when installed.

Each script runs in its own process with a time limit, so one slow table cannot eat the rest;
the whole run stays under five minutes on one H100-class card.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (script, arguments, seconds allowed): sizes where a device is busy enough to be measured
TABLES = [
    ("primitives.py", ["--sizes", "1000000", "10000000", "--dtypes", "float32", "float64"], 75),
    ("gradients.py", ["--sizes", "1000000,10000000", "--repeats", "7"], 50),
    ("conversions.py", ["--sizes", "1000000", "--dtypes", "float32", "float64"], 40),
    ("poses.py", ["--sizes", "1000000", "--dtypes", "float32", "float64"], 30),
    ("fit.py", ["--batches", "10000", "--points", "100", "1000", "--dtypes", "float32", "float64"], 60),
    ("metrics.py", ["--n", "100000", "--skip-evo", "--dtypes", "float32", "float64"], 30),
]


def device_name() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}: {getattr(d, 'device_kind', d)} (jax {jax.__version__}, {jax.device_count()} device(s))"


def run_table(script, args, limit):
    """(seconds, stdout or the reason there is none) of one benchmark script."""
    path = HERE / script
    if not path.exists():
        return 0.0, f"({script} is not in this checkout)"
    env = dict(os.environ, JAXQUAT_BENCH_PEERS="jax")
    env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent), str(HERE), env.get("PYTHONPATH", "")])
    t0 = time.perf_counter()
    try:
        out = subprocess.run([sys.executable, str(path), *args], env=env, capture_output=True, text=True,
                             timeout=limit)
    except subprocess.TimeoutExpired as e:
        partial = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        return time.perf_counter() - t0, partial + f"\n(stopped after the {limit} s allowed to this table)"
    text = out.stdout if out.returncode == 0 else out.stdout + "\n" + out.stderr[-3000:]
    return time.perf_counter() - t0, text


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(HERE / "results" / "gpu.md"), help="markdown file, or - for stdout")
    parser.add_argument("--only", nargs="+", help="script names to run (default: all)")
    args = parser.parse_args()
    sections = [f"# jaxquat benchmarks on {device_name()}\n",
                f"`PYTHONPATH=. python benchmarks/gpu.py`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
                "Host-side peers skipped; compile time reported apart by each table.\n"]
    for script, extra, limit in TABLES:
        if args.only and script not in args.only:
            continue
        seconds, text = run_table(script, extra, limit)
        print(f"{script}: {seconds:.0f} s", file=sys.stderr)
        sections.append(f"## {script} {' '.join(extra)}  ({seconds:.0f} s)\n\n{text.strip()}\n")
    report = "\n".join(sections)
    if args.out == "-":
        print(report)
    else:
        Path(args.out).write_text(report)
        print(report)


if __name__ == "__main__":
    main()
