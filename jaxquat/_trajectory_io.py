"""Reading trajectory files and associating them by timestamp (for `python -m jaxquat align`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLUMNS = "timestamp tx ty tz qx qy qz qw"


class TrajectoryFileError(ValueError):
    """A malformed trajectory file; the message names the file, the line and the reason."""


def read_trajectory(path, fmt: str = "tum"):
    """`(stamps (N,), positions (N, 3), quaternions (N, 4) scalar-first, unit)` from a file.

    `fmt="tum"`: whitespace-separated `timestamp tx ty tz qx qy qz qw`, `#` comments.
    `fmt="csv"`: the same eight columns separated by commas; a non-numeric first line is a header.
    """
    if fmt not in ("tum", "csv"):
        raise ValueError(f"unknown format {fmt!r} (use 'tum' or 'csv')")
    rows, path = [], Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise TrajectoryFileError(f"{path}: cannot read: {e.strerror}") from None
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        fields = text.split(",") if fmt == "csv" else text.split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if fmt == "csv" and not rows and number == 1:
                continue  # header
            bad = next(f for f in fields if not _is_float(f))
            raise TrajectoryFileError(f"{path}:{number}: not a number: {bad.strip()!r}") from None
        if len(values) != 8:
            raise TrajectoryFileError(f"{path}:{number}: expected 8 values ({COLUMNS}), got {len(values)}")
        if not np.all(np.isfinite(values)):
            raise TrajectoryFileError(f"{path}:{number}: non-finite value")
        if np.linalg.norm(values[4:]) == 0:
            raise TrajectoryFileError(f"{path}:{number}: zero quaternion")
        rows.append(values)
    if len(rows) < 3:
        raise TrajectoryFileError(f"{path}: need at least 3 poses, found {len(rows)}")
    data = np.array(rows)
    data = data[np.argsort(data[:, 0], kind="stable")]
    q = np.concatenate([data[:, 7:8], data[:, 4:7]], axis=1)
    return data[:, 0], data[:, 1:4], q / np.linalg.norm(q, axis=1, keepdims=True)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def associate(first, second, max_diff: float = 0.01, offset: float = 0.0):
    """Index pairs `(i, j)` matching stamps `first[i]` and `second[j] + offset` within `max_diff`.

    Each stamp is used once; closer pairs win (the rule of the TUM tools and evo). Both inputs
    are sorted stamps.
    """
    first, second = np.asarray(first, float), np.asarray(second, float) + offset
    j = np.clip(np.searchsorted(second, first), 1, len(second) - 1)
    j = np.where(np.abs(second[j - 1] - first) <= np.abs(second[j] - first), j - 1, j)
    diff = np.abs(second[j] - first)
    order = np.argsort(diff, kind="stable")
    used, pairs = set(), []
    for i in order:
        if diff[i] > max_diff:
            break
        if j[i] not in used:
            used.add(j[i])
            pairs.append((i, j[i]))
    pairs.sort()
    return np.array([p[0] for p in pairs], int), np.array([p[1] for p in pairs], int)
