"""Reading trajectory files and associating them by timestamp (for the command line's verbs).

Reading is two-speed. The fast path reads the file's bytes once, checks that they are text
(no NUL byte, UTF-8), and parses them with NumPy's C `loadtxt`; the result is validated with
array operations (finite values, bounded coordinates, non-zero quaternions). Only when that
fails does a precise line-by-line parser run, to name the file, the line and the reason; it is
slow (pure Python), but it runs on files that are wrong anyway. A 10⁶-line TUM file reads in
about `loadtxt`'s own time and memory (see README, "Numerical policies").
"""

from __future__ import annotations

import io
import os
import stat
import warnings
from pathlib import Path

import numpy as np

COLUMNS = "timestamp tx ty tz qx qy qz qw"
# Larger coordinates overflow float64 when squared and summed (a fit, an RMSE): rejected, with
# the line, rather than returned as an infinite error.
MAX_COORDINATE = 1e100
# Trajectory files are read whole; a regular file above this size is refused (10⁸ poses).
MAX_BYTES = 1 << 33


class TrajectoryFileError(ValueError):
    """A malformed trajectory file; the message names the file, the line and the reason."""


def read_trajectory(path, fmt: str = "tum"):
    """`(stamps (N,), positions (N, 3), quaternions (N, 4) scalar-first, unit)` from a file.

    `fmt="tum"`: whitespace-separated `timestamp tx ty tz qx qy qz qw`, `#` comments.
    `fmt="csv"`: the same eight columns separated by commas; a non-numeric first line is a header.
    Poses come back sorted by time (stable). Errors are `TrajectoryFileError` naming the file,
    the line and the reason: not a regular file (devices, pipes and directories are refused), not
    text (a NUL byte, UTF-16, invalid UTF-8), a field that is not a number, a line without 8
    values, a non-finite value, a coordinate beyond ±1e100, a zero quaternion, fewer than 3 poses.
    """
    if fmt not in ("tum", "csv"):
        raise ValueError(f"unknown format {fmt!r} (use 'tum' or 'csv')")
    path = Path(path)
    data = _read_bytes(path)
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte-order mark (Windows editors): not data
        data = data[3:]
    _check_text(path, data)
    values = _parse_fast(data, fmt)
    if values is None or not _valid(values):
        values = _parse_precise(path, data.decode("utf-8"), fmt)  # raises with the line, or agrees
    del data
    if len(values) < 3:
        raise TrajectoryFileError(f"{path}: need at least 3 poses, found {len(values)}")
    if np.any(values[1:, 0] < values[:-1, 0]):
        values = values[np.argsort(values[:, 0], kind="stable")]
    q = values[:, [7, 4, 5, 6]]
    q /= np.abs(q).max(axis=1, keepdims=True)  # first: the norm of components above 1e154 overflows
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return values[:, 0].copy(), values[:, 1:4].copy(), q


def _read_bytes(path: Path) -> bytes:
    try:
        info = os.stat(path)  # before opening: opening a FIFO would block until a writer comes
    except OSError as e:
        raise TrajectoryFileError(f"{path}: cannot read: {e.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        kind = ("a directory" if stat.S_ISDIR(info.st_mode) else "a pipe" if stat.S_ISFIFO(info.st_mode)
                else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else "not a file")
        raise TrajectoryFileError(f"{path}: cannot read: not a regular file ({kind})")
    if info.st_size > MAX_BYTES:
        raise TrajectoryFileError(f"{path}: cannot read: larger than {MAX_BYTES} bytes")
    try:
        with open(path, "rb") as f:
            return f.read()  # sized by the file (a read(limit) would allocate the whole limit)
    except OSError as e:
        raise TrajectoryFileError(f"{path}: cannot read: {e.strerror}") from None


def _where(data: bytes, offset: int) -> tuple[int, int]:
    """1-based (line, column) of byte `offset`."""
    line_start = data.rfind(b"\n", 0, offset) + 1
    return data.count(b"\n", 0, offset) + 1, offset - line_start + 1


def _check_text(path: Path, data: bytes) -> None:
    """Text or a clear error: NUL bytes and encodings are reported by position, never echoed."""
    if data.startswith((b"\xff\xfe\0\0", b"\0\0\xfe\xff")):  # before UTF-16's, which it begins with
        raise TrajectoryFileError(f"{path}:1: UTF-32 text (byte-order mark): save the file as UTF-8 or ASCII")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise TrajectoryFileError(f"{path}:1: UTF-16 text (byte-order mark): save the file as UTF-8 or ASCII")
    nul = data.find(b"\0")
    if nul >= 0:
        line, col = _where(data, nul)
        raise TrajectoryFileError(f"{path}:{line}: NUL byte at column {col}: a binary or UTF-16 file, not text")
    if data.isascii():
        return
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as e:
        line, col = _where(data, e.start)
        raise TrajectoryFileError(f"{path}:{line}: not UTF-8 text: byte 0x{data[e.start]:02x} at column {col} "
                                  "(save the file as UTF-8)") from None


def _parse_fast(data: bytes, fmt: str):
    """NumPy's C parser on the whole file; None if it refuses (the precise parser then says why)."""
    delimiter = "," if fmt == "csv" else None
    skip = 0
    if fmt == "csv":  # a non-numeric first line is a header
        first = data.split(b"\n", 1)[0].split(b"#", 1)[0].strip()
        skip = int(bool(first) and not all(_is_float(f.decode("utf-8", "replace")) for f in first.split(b",")))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" for an empty file
            values = np.loadtxt(io.BytesIO(data), dtype=np.float64, comments="#", delimiter=delimiter,
                                skiprows=skip, ndmin=2)
    except ValueError:
        return None
    return values if values.shape[1:] == (8,) else None


def _valid(values) -> bool:
    finite = np.isfinite(values).all()
    small = np.abs(values[:, 1:4]).max(initial=0.0) <= MAX_COORDINATE
    return bool(finite and small and np.all(np.any(values[:, 4:] != 0, axis=1)))


def _parse_precise(path: Path, text: str, fmt: str):
    """Line by line, with the first problem reported by line; the rows if there is none."""
    rows = []
    for number, line in enumerate(text.split("\n"), start=1):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        fields = content.split(",") if fmt == "csv" else content.split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if fmt == "csv" and not rows and number == 1:
                continue  # header
            raise not_a_number(path, number, fields) from None
        if len(values) != 8:
            raise TrajectoryFileError(f"{path}:{number}: expected 8 values ({COLUMNS}), got {len(values)}")
        if not np.all(np.isfinite(values)):
            raise TrajectoryFileError(f"{path}:{number}: non-finite value")
        check_position(path, number, values[1:4])
        if not any(values[4:]):
            raise TrajectoryFileError(f"{path}:{number}: zero quaternion")
        rows.append(values)
    return np.array(rows, dtype=np.float64).reshape(-1, 8)


def not_a_number(path, number, fields) -> TrajectoryFileError:
    """The error for a line with a field that is not a number, echoing at most 40 characters of it."""
    bad = next(f for f in fields if not _is_float(f)).strip()
    shown = repr(bad[:40]) + ("..." if len(bad) > 40 else "")
    return TrajectoryFileError(f"{path}:{number}: not a number: {shown}")


def check_position(path, number, xyz) -> None:
    """Positions beyond ±MAX_COORDINATE are an error (their squares overflow in the metrics)."""
    if np.max(np.abs(xyz)) > MAX_COORDINATE:
        raise TrajectoryFileError(f"{path}:{number}: position beyond ±{MAX_COORDINATE:g} "
                                  "(it would overflow when squared)")


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def check_association(max_diff, offset) -> None:
    """ValueError unless `max_diff >= 0` (`inf` allowed) and `offset` is finite: a NaN `max_diff`
    made every comparison False, which switched the time test off (298 of 300 poses "matched")."""
    if not max_diff >= 0:
        raise ValueError(f"max_diff (--max-diff) must be a number of seconds >= 0, got {max_diff!r}")
    if not np.isfinite(offset):
        raise ValueError(f"offset (--offset) must be a finite number of seconds, got {offset!r}")


def associate(first, second, max_diff: float = 0.01, offset: float = 0.0, rule: str = "tum"):
    """Index pairs `(i, j)` matching stamps `first[i]` and `second[j] + offset` within `max_diff`.

    `rule="tum"` (default), one to one: the rule of the TUM RGB-D benchmark's `associate.py`.
    Every pair within `max_diff` is a candidate; candidates are taken closest first (ties: lower
    `i`, then lower `j`) and a pair whose stamp is already used is skipped, so a stamp whose
    nearest partner went to a closer stamp takes its next-nearest free one. (`associate.py`
    keeps pairs strictly closer than `max_diff`; here `≤`, as evo.) Returned sorted by `i`.

    `rule="evo"`: the rule of evo's `associate_trajectories`. Each stamp of the shorter side
    (`first` on a tie, evo's second trajectory) is matched to its nearest stamp on the other side
    if that is within `max_diff`; a stamp of the longer side may be matched twice. Returned in
    the order of the shorter side.

    The rules agree whenever no stamp is the nearest of two stamps of the other side within
    `max_diff`. Both inputs are strictly increasing stamps (ties between equal stamps are broken
    by position). An empty side gives no pairs. `max_diff` must be ≥ 0 (`inf`: any distance)
    and `offset` finite; NaN in either is a `ValueError`. The TUM rule costs one vectorised pass
    when no stamp is the nearest of two; otherwise a heap over the merged stamps,
    `O((N + M) log(N + M))`.

    Examples:
        >>> import jaxquat as jq
        >>> jq.io.associate([0.0, 0.004], [0.001, 0.0095])  # 0.004 loses 0.001, takes 0.0095
        (array([0, 1]), array([0, 1]))
        >>> jq.io.associate([0.0, 0.004], [0.001, 0.0095], rule="evo")  # 0.001 is used twice
        (array([0, 1]), array([0, 0]))
    """
    if rule not in ("tum", "evo"):
        raise ValueError(f"jaxquat.io.associate: `rule` must be 'tum' or 'evo', got {rule!r}")
    check_association(max_diff, offset)
    first, second = np.asarray(first, float), np.asarray(second, float) + offset
    none = np.zeros(0, int)
    if len(first) == 0 or len(second) == 0:
        return none, none.copy()
    if rule == "evo":
        if len(second) < len(first):
            j, i = _nearest_within(second, first, max_diff)
            return i, j
        return _nearest_within(first, second, max_diff)
    i, j = _nearest_within(first, second, max_diff)
    if len(np.unique(j)) == len(j):
        # no stamp is the nearest of two: the closest-first greedy takes exactly these pairs
        return i, j
    return _closest_first(first, second, max_diff)


def _nearest_within(first, second, max_diff):
    """`(i, j)`: each `first[i]` and its nearest `second[j]` (the lower `j` on a tie), if within."""
    j = np.clip(np.searchsorted(second, first), 1, max(len(second) - 1, 1))
    j = np.minimum(j, len(second) - 1)
    left = np.maximum(j - 1, 0)
    j = np.where(np.abs(second[left] - first) <= np.abs(second[j] - first), left, j)
    i = np.flatnonzero(np.abs(second[j] - first) <= max_diff)
    return i, j[i]


def _closest_first(first, second, max_diff):
    """The TUM rule by a heap: the closest free pair is always adjacent in the merged order of
    the free stamps (a stamp between them would be closer to one of them), so only adjacent
    pairs of different sides are candidates, and removing a matched pair makes one new one."""
    import heapq

    n = len(first)
    values = np.concatenate([first, second])
    order = np.argsort(values, kind="stable").tolist()
    values = values.tolist()
    size = len(order)
    prev, nxt = list(range(-1, size - 1)), list(range(1, size + 1))
    free = [True] * size

    def candidate(a, b):  # positions a < b in the merged order
        ka, kb = order[a], order[b]
        if (ka < n) == (kb < n):
            return None
        i, j = (ka, kb - n) if ka < n else (kb, ka - n)
        d = abs(values[ka] - values[kb])
        return (d, i, j, a, b) if d <= max_diff else None

    heap = [c for c in (candidate(a, a + 1) for a in range(size - 1)) if c is not None]
    heapq.heapify(heap)
    pairs = []
    while heap:
        _, i, j, a, b = heapq.heappop(heap)
        if not (free[a] and free[b] and nxt[a] == b):
            continue
        pairs.append((i, j))
        free[a] = free[b] = False
        left, right = prev[a], nxt[b]
        if left >= 0:
            nxt[left] = right
        if right < size:
            prev[right] = left
        if left >= 0 and right < size and (c := candidate(left, right)) is not None:
            heapq.heappush(heap, c)
    pairs.sort()
    i, j = (np.array(x, int) for x in zip(*pairs)) if pairs else (np.zeros(0, int), np.zeros(0, int))
    return i, j
