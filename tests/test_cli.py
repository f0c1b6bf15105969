"""`python -m jaxquat` (fit demo) and `python -m jaxquat align`: files, association, errors."""

import re
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxquat.__main__ import main
from jaxquat._trajectory_io import TrajectoryFileError, associate, read_trajectory

from tum import load_tum


def _run(*args):
    return subprocess.run([sys.executable, "-m", "jaxquat", *args], capture_output=True, text=True, timeout=300)


def _write(path, stamps, pos, wxyz, fmt="tum"):
    xyzw = wxyz[:, [1, 2, 3, 0]]
    sep = "," if fmt == "csv" else " "
    lines = ["timestamp,tx,ty,tz,qx,qy,qz,qw"] if fmt == "csv" else ["# est"]
    lines += [sep.join(f"{v:.9f}" for v in row) for row in np.column_stack([stamps, pos, xyzw])]
    path.write_text("\n".join(lines) + "\n")


def test_default_demo_recovers_the_similarity():
    out = _run()
    assert out.returncode == 0, out.stderr
    err = re.search(r"Errors: rotation ([0-9.]+)°, translation ([0-9.e+-]+) m, scale ([0-9.e+-]+)", out.stdout)
    assert err, out.stdout
    assert float(err.group(1)) < 0.2 and float(err.group(2)) < 0.01 and float(err.group(3)) < 1e-3
    assert "converged: True" in out.stdout


@pytest.mark.parametrize("fmt", ["tum", "csv"])
def test_align_recovers_a_known_similarity_from_files(tmp_path, fmt):
    t, pos, q = load_tum()
    t, pos, q = t[::5] + 1000.0, pos[::5], q[::5]
    rot = Rotation.from_rotvec([0.1, -0.4, 0.3])
    est = (rot.apply(pos) * 0.5 + [1.0, 2.0, 3.0])  # est = s R gt + t: a scaled, moved estimate
    rng = np.random.default_rng(0)
    jitter = rng.uniform(-0.003, 0.003, len(t))  # estimate stamps jitter by up to 3 ms
    _write(tmp_path / "gt.txt", t, pos, q, fmt)
    _write(tmp_path / "est.txt", t + jitter, est, q, fmt)
    out = _run("align", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt"), "--scale", "--format", fmt)
    assert out.returncode == 0, out.stderr
    assert f"matched {len(t)} of {len(t)} poses" in out.stdout
    scale = float(re.search(r"scale\s+([0-9.]+)", out.stdout).group(1))
    assert abs(scale - 2.0) < 1e-6  # gt = (1/0.5) R⁻¹ (est − t)
    rmse = float(re.search(r"([0-9.]+) after alignment", out.stdout).group(1))
    assert rmse < 1e-6
    angle = float(re.search(r"([0-9.]+)° about", out.stdout).group(1))
    assert abs(angle - np.degrees(np.linalg.norm([0.1, -0.4, 0.3]))) < 1e-3


@pytest.mark.parametrize(
    "content, message",
    [
        ("0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0\n", r"bad\.txt:2: expected 8 values"),
        ("0 1 2 3 0 0 0 1\n1 1 2 x 0 0 0 1\n", r"bad\.txt:2: not a number: 'x'"),
        ("# c\n0 1 2 3 0 0 0 1\n1 1 2 3 0 0 0 0\n", r"bad\.txt:3: zero quaternion"),
        ("0 1 2 3 0 0 0 1\n1 1 2 nan 0 0 0 1\n", r"bad\.txt:2: non-finite value"),
        ("0 1 2 3 0 0 0 1\n", r"need at least 3 poses"),
    ],
)
def test_malformed_files_give_line_and_reason(tmp_path, capsys, content, message):
    (tmp_path / "bad.txt").write_text(content)
    with pytest.raises(TrajectoryFileError, match=message):
        read_trajectory(tmp_path / "bad.txt")
    good = tmp_path / "good.txt"
    good.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 0 1 0 0 0 0 1\n")
    assert main(["align", str(tmp_path / "bad.txt"), str(good)]) == 2  # in-process: same code path
    assert re.search(message, capsys.readouterr().err)


def test_in_process_cli_leaves_the_global_x64_setting_alone(tmp_path, capsys):
    import jax

    before = jax.config.jax_enable_x64
    main(["align", str(tmp_path / "nope.txt"), str(tmp_path / "nope.txt")])
    assert jax.config.jax_enable_x64 == before


def test_missing_file_and_no_matches(tmp_path, capsys):
    assert main(["align", str(tmp_path / "nope.txt"), str(tmp_path / "nope.txt")]) == 2
    assert "cannot read" in capsys.readouterr().err
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 0 1 0 0 0 0 1\n")
    b.write_text("100 0 0 0 0 0 0 1\n101 1 0 0 0 0 0 1\n102 0 1 0 0 0 0 1\n")
    out = _run("align", str(a), str(b))  # the real command line: exit code 2, message, no traceback
    assert out.returncode == 2 and "matched within" in out.stderr and "Traceback" not in out.stderr


def test_associate_is_one_to_one_and_respects_max_diff():
    first = np.array([0.0, 0.1, 0.2, 0.3, 5.0])
    second = np.array([0.001, 0.099, 0.1005, 0.31, 9.0])
    i, j = associate(first, second, max_diff=0.02)
    assert list(zip(i, j)) == [(0, 0), (1, 2), (3, 3)]  # nearest wins; 0.2 and 5.0 have no partner within 0.02
    assert len(set(j)) == len(j)
