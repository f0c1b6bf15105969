"""Hostile files and options for `python -m jaxquat align` and `jaxquat.io` (issue #10, items 7 and
10): encodings, binary data, NUL bytes, devices and pipes, overflowing values, bad options, empty
association; a hypothesis strategy of hostile file contents with the precise parser as oracle."""

import os
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxquat.__main__ import main
from jaxquat._kitti_io import read_kitti
from jaxquat._trajectory_io import TrajectoryFileError, _parse_precise, associate, read_trajectory

GOOD = "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 0 1 0 0 0 0 1\n3 0 0 1 0 0 0 1\n"


def _bad_cases():
    return {
        "latin1": (("# mesur\xe9 \xe0 Paris\n" + GOOD).encode("latin-1"), r"latin1:1: not UTF-8 text: byte 0xe9 at column 8"),
        "utf16": (GOOD.encode("utf-16"), r"utf16:1: UTF-16 text \(byte-order mark\)"),
        "utf32": (GOOD.encode("utf-32"), r"utf32:1: UTF-32 text \(byte-order mark\)"),
        "utf16le": (GOOD.encode("utf-16-le"), r"utf16le:1: NUL byte at column 2"),
        "binary": (bytes(range(256)) * 8, r"binary:1: NUL byte at column 1"),
        "nul": ((GOOD + "4 0 0\x000 0 0 0 1\n").encode(), r"nul:5: NUL byte at column 6"),
        "inf": ((GOOD + "4 inf 0 0 0 0 0 1\n").encode(), r"inf:5: non-finite value"),
        "overflow": ((GOOD + "4 1e400 0 0 0 0 0 1\n").encode(), r"overflow:5: non-finite value"),
        "huge": ((GOOD + "4 3e200 0 0 0 0 0 1\n").encode(), r"huge:5: position beyond ±1e\+100"),
        "long": ((GOOD + "4 " + "7x" * 5000 + "\n").encode(), r"long:5: not a number: '7x7x.{36}'\.\.\.$"),
    }


@pytest.mark.parametrize("name", list(_bad_cases()))
def test_hostile_files_report_file_line_and_reason(tmp_path, capsys, name):
    # Regression: a non-UTF-8 file gave a bare codec error; NUL bytes were echoed; a position of
    # 3e200 gave an infinite RMSE and a leaked RuntimeWarning.
    content, message = _bad_cases()[name]
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(TrajectoryFileError, match=message):
        read_trajectory(path)
    good = tmp_path / "good.txt"
    good.write_text(GOOD)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may leak
        assert main(["align", str(path), str(good)]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and str(path) in err
    assert "\x00" not in err and len(err) < 300


KITTI = "".join(f"1 0 0 {i} 0 1 0 0 0 0 1 0\n" for i in range(4))


def _bad_kitti_cases():
    return {
        "huge": (KITTI + "1 0 0 3e200 0 1 0 0 0 0 1 0\n", r"huge:5: position beyond ±1e\+100"),
        "inf": (KITTI + "1 0 0 inf 0 1 0 0 0 0 1 0\n", r"inf:5: non-finite value"),
        "long": (KITTI + "1 0 0 " + "7x" * 5000 + " 0 1 0 0 0 0 1 0\n", r"long:5: not a number: '7x7x.{36}'\.\.\.$"),
        "latin1": ("# mesur\xe9\n" + KITTI, r"latin1:1: not UTF-8 text: byte 0xe9 at column 8"),
        "utf32": (KITTI, r"utf32:1: UTF-32 text \(byte-order mark\)"),
    }


@pytest.mark.parametrize("name", list(_bad_kitti_cases()))
def test_hostile_kitti_files_report_file_line_and_reason(tmp_path, capsys, name):
    # Regression: the KITTI reader had no position bound (3e200 gave `rmse inf` and exit 0) and
    # echoed a 10,000-character field whole; UTF-32 was reported as UTF-16.
    text, message = _bad_kitti_cases()[name]
    path = tmp_path / name
    path.write_bytes(text.encode("utf-32" if name == "utf32" else "latin-1" if name == "latin1" else "utf-8"))
    with pytest.raises(TrajectoryFileError, match=message):
        read_kitti(path)
    good = tmp_path / "good.txt"
    good.write_text(KITTI + "1 0 0 9 0 1 0 0 0 0 1 0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["ape", str(path), str(good), "--format", "kitti"]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and str(path) in err and len(err) < 300


@pytest.mark.parametrize("separator", ["\x0c", "\x0b", "\x1c", "\x1e", "\x85", "\u2028", "\u2029"])
def test_kitti_lines_end_at_newlines_only(tmp_path, separator):
    # Regression: `str.splitlines` also ended lines at these characters, so a comment holding one
    # became a bogus line (a valid file was rejected) and later line numbers were off by one.
    path = tmp_path / "k.txt"
    rows = KITTI.splitlines()
    rows[1] += f" # page{separator}break"
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    index, positions, _ = read_kitti(path)
    np.testing.assert_array_equal(positions[:, 0], np.arange(4.0))
    path.write_text(f"# end{separator}\n" + "\n".join(rows) + "\n1 0 0 x 0 1 0 0 0 0 1 0\n", encoding="utf-8")
    with pytest.raises(TrajectoryFileError, match=r"k\.txt:6: not a number: 'x'"):
        read_kitti(path)


@pytest.mark.parametrize("option", [["--max-diff", "nan"], ["--max-diff", "-1"], ["--offset", "nan"]])
def test_bad_matching_options_are_rejected_for_kitti_too(tmp_path, capsys, option):
    # Regression: KITTI pairs by index and never looked at --max-diff, so `--max-diff nan` passed.
    path = tmp_path / "a.txt"
    path.write_text(KITTI)
    assert main(["ape", str(path), str(path), "--format", "kitti", *option]) == 2
    assert re.search(r"(max_diff|offset) \(--(max-diff|offset)\) must be", capsys.readouterr().err)


def test_utf8_comments_and_byte_order_mark_are_fine(tmp_path):
    path = tmp_path / "ok.txt"
    path.write_bytes(("\ufeff# mesuré à Paris\n" + GOOD).encode())
    t, p, q = read_trajectory(path)
    np.testing.assert_array_equal(t, [0, 1, 2, 3])
    np.testing.assert_array_equal(q, np.tile([1.0, 0, 0, 0], (4, 1)))


def test_devices_pipes_and_directories_are_refused(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)  # opening it would block until a writer came: it must not be opened
    for path, kind in [("/dev/zero", "a device"), (fifo, "a pipe"), (tmp_path, "a directory")]:
        with pytest.raises(TrajectoryFileError, match=rf"cannot read: not a regular file \({kind}\)"):
            read_trajectory(path)
    out = subprocess.run([sys.executable, "-m", "jaxquat", "align", "/dev/zero", "/dev/zero"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "not a regular file" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize("option", [["--max-diff", "nan"], ["--max-diff", "-0.5"], ["--offset", "nan"],
                                    ["--offset", "inf"]])
def test_bad_matching_options_are_rejected(tmp_path, capsys, option):
    # Regression: --max-diff nan switched matching off (298 of 300 poses "matched" far beyond 0.01 s).
    path = tmp_path / "a.txt"
    path.write_text(GOOD)
    assert main(["align", str(path), str(path), *option]) == 2
    assert re.search(r"(max_diff|offset) \(--(max-diff|offset)\) must be", capsys.readouterr().err)


def _tum_associate(first, second, max_diff, offset):
    """The TUM benchmark's `associate.py`, literally (with `<=` for its `<`, as jaxquat and evo)."""
    candidates = sorted(
        (abs(a - (b + offset)), i, j)
        for i, a in enumerate(first) for j, b in enumerate(second) if abs(a - (b + offset)) <= max_diff
    )
    pairs, used_i, used_j = [], set(), set()
    for _, i, j in candidates:
        if i not in used_i and j not in used_j:
            used_i.add(i), used_j.add(j), pairs.append((i, j))
    return sorted(pairs)


def _evo_associate(first, second, max_diff, offset):
    """evo's `associate_trajectories` (traj_1 = second, traj_2 = first, `offset_2` on first):
    the shorter side's stamps to their nearest (np.argmin) on the longer side, within max_diff."""
    first, second = np.asarray(first, float), np.asarray(second, float) + offset
    if len(first) <= len(second):
        short, long_, swap = first, second, False
    else:
        short, long_, swap = second, first, True
    pairs = []
    for k, stamp in enumerate(short):
        diffs = np.abs(long_ - stamp)
        m = int(np.argmin(diffs))
        if diffs[m] <= max_diff:
            pairs.append((m, k) if swap else (k, m))
    return pairs


@pytest.mark.parametrize("rule", ["tum", "evo"])
def test_associate_edge_cases_against_the_reference_algorithms(rule):
    # Regression: an empty side raised (np.clip with bounds (1, -1)). And the rule was neither
    # TUM's nor evo's (a stamp whose nearest partner was taken stayed unmatched).
    none = np.zeros(0)
    for a, b in [(none, np.arange(3.0)), (np.arange(3.0), none), (none, none)]:
        i, j = associate(a, b, rule=rule)
        assert i.shape == j.shape == (0,) and i.dtype.kind == "i"
    oracle = _tum_associate if rule == "tum" else _evo_associate
    assert list(zip(*associate([0.0, 0.004], [0.001, 0.0095], rule=rule))) == oracle(
        [0.0, 0.004], [0.001, 0.0095], 0.01, 0.0
    )
    rng = np.random.default_rng(0)
    for trial in range(120):
        # dense against sparse (many stamps share a nearest partner), equal rates, and stamps on
        # a grid of halves (exact distance ties); the offset shifts `second`
        n, m = rng.integers(1, 14, size=2)
        if trial % 3 == 2:
            first = np.sort(rng.choice(np.arange(40) / 2, n, replace=False))
            second = np.sort(rng.choice(np.arange(40) / 2, m, replace=False))
            max_diff, offset = rng.choice([0.5, 1.0, 2.0, np.inf]), rng.choice([0.0, 0.5])
        else:
            first, second = (np.sort(rng.uniform(0, 1, k)) for k in (n, m))
            max_diff, offset = rng.choice([0.02, 0.05, 0.2, np.inf]), rng.uniform(-0.05, 0.05)
        i, j = associate(first, second, max_diff=max_diff, offset=offset, rule=rule)
        assert list(zip(i.tolist(), j.tolist())) == oracle(first, second, max_diff, offset), trial
        if rule == "tum":
            assert len(set(i.tolist())) == len(i) and len(set(j.tolist())) == len(j)
    with pytest.raises(ValueError, match="max_diff"):
        associate(first, second, max_diff=float("nan"), rule=rule)
    with pytest.raises(ValueError, match="jaxquat.io.associate: `rule`"):
        associate(first, second, rule="nearest")


def test_a_million_line_file_reads_near_loadtxt_speed(tmp_path):
    """≤ 2× numpy.loadtxt's time (measured in the same process, best of 2 interleaved) on a
    10⁵-line file here, to keep the suite fast; README reports the 10⁶-line measurement."""
    import time

    n = 100_000
    rng = np.random.default_rng(1)
    rows = np.column_stack([1.3e9 + 0.01 * np.arange(n), rng.normal(size=(n, 7))])
    path = tmp_path / "big.txt"
    np.savetxt(path, rows, fmt=["%.6f"] + ["%.4f"] * 7)
    ours, ref = [], []
    for _ in range(2):
        start = time.perf_counter()
        np.loadtxt(path)
        ref.append(time.perf_counter() - start)
        start = time.perf_counter()
        t, p, q = read_trajectory(path)
        ours.append(time.perf_counter() - start)
    assert min(ours) < 2.0 * min(ref) + 0.05, (ours, ref)
    np.testing.assert_allclose(p, np.round(rows[:, 1:4], 4))
    assert t.shape == (n,) and q.shape == (n, 4)


# --- hypothesis: hostile file contents, the precise line parser as the oracle -------------------
_LINES = st.one_of(
    st.just("0 1 2 3 0 0 0 1"), st.just("# comment"), st.just(""), st.just("   "),
    st.lists(st.sampled_from(["1", "-2.5", "1e3", "nan", "inf", "1e400", "x", "0", "1_0", "+4"]),
             min_size=0, max_size=10).map(" ".join),
    st.text(st.characters(codec="utf-8", exclude_characters="\n\x00"), max_size=20),  # NUL: its own test
)


@settings(max_examples=60)
@given(st.lists(_LINES, min_size=0, max_size=8), st.integers(0, 1000))
def test_property_reader_agrees_with_the_precise_parser_or_names_the_line(tmp_path_factory, lines, stamp):
    path = tmp_path_factory.mktemp("h") / "f.txt"
    good = [f"{stamp + k} {k} 0 0 0 0 0 1" for k in range(3)]
    text = "\n".join(good + lines) + "\n"
    path.write_bytes(text.encode("utf-8"))
    try:
        oracle = _parse_precise(path, text, "tum")
    except TrajectoryFileError as e:
        expected = str(e)
        with pytest.raises(TrajectoryFileError) as info:
            read_trajectory(path)
        assert str(info.value) == expected  # the same file, line and reason
        assert re.match(rf"{re.escape(str(path))}:\d+: ", expected)
        return
    t, p, q = read_trajectory(path)
    order = np.argsort(oracle[:, 0], kind="stable")
    np.testing.assert_array_equal(t, oracle[order, 0])
    np.testing.assert_array_equal(p, oracle[order, 1:4])
    assert np.all(np.isfinite(q))
