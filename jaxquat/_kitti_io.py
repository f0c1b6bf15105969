"""Reading KITTI-style pose files: one pose per line, the 12 numbers of its 3×4 matrix `[R | t]`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._trajectory_io import TrajectoryFileError, _check_text, _read_bytes, check_position, not_a_number

# KITTI's ground truth prints 7 significant digits, so its rotation blocks are orthonormal to
# ~1e-6; anything much further off is not a rotation (a transposed file, a scaled estimate).
_ORTHONORMAL_TOL = 1e-3


def read_kitti(path):
    """`(index (N,), positions (N, 3), quaternions (N, 4) scalar-first, unit)` from a KITTI file.

    Each non-empty line holds `r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz` (the first three
    rows of the 4×4 pose, row-major; `#` starts a comment). There are no timestamps: the first
    output is the pose index `0, 1, …`, so two files are associated pose by pose. The rotation
    block goes through `jaxquat.pose.from_matrix` (Shepperd's method) in float64.

    Raises:
        TrajectoryFileError: (a `ValueError`) naming the file, the line and the reason: not 12
            numbers, a non-finite value, a position beyond ±1e100, not a regular file, not UTF-8
            text (NUL bytes, UTF-16, UTF-32), a block that is not a rotation, or fewer than 3 poses.

    Examples:
        >>> import tempfile, pathlib, jaxquat as jq
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "poses.txt"
        >>> rows = ["1 0 0 0 0 1 0 0 0 0 1 0", "1 0 0 1 0 1 0 0 0 0 1 0"]
        >>> rows.append("0 -1 0 2 1 0 0 0 0 0 1 0")  # 90° about z, at x = 2
        >>> _ = path.write_text("\\n".join(rows))
        >>> index, positions, quats = jq.io.read_kitti(path)
        >>> print(index, positions[2], quats[2].round(4))
        [0. 1. 2.] [2. 0. 0.] [0.7071 0.     0.     0.7071]
    """
    path = Path(path)
    # the TUM reader's checks: regular files only (a FIFO or /dev/zero would block or fill memory),
    # a size bound, NUL bytes / UTF-16 / invalid UTF-8 reported by line and never echoed
    data = _read_bytes(path)
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    _check_text(path, data)
    # "\n" only, as the TUM reader: `splitlines` also ends lines at form feeds, \x1c-\x1e, \x85 and
    # U+2028/2029, which split a comment into a bogus line and shifted every later line number
    lines = data.decode("utf-8").split("\n")
    rows = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if text:
            rows.append(_parse_row(path, number, text))
    if len(rows) < 3:
        raise TrajectoryFileError(f"{path}: need at least 3 poses, found {len(rows)}")
    mats = np.array(rows).reshape(-1, 3, 4)
    poses = _poses(mats)
    return np.arange(len(mats), dtype=float), poses[:, 4:], poses[:, :4]


def _parse_row(path, number, text):
    fields = text.split()
    try:
        values = np.array([float(f) for f in fields])
    except ValueError:
        raise not_a_number(path, number, fields) from None  # as the TUM reader: never a whole line
    if len(values) != 12:
        raise TrajectoryFileError(
            f"{path}:{number}: expected 12 values (a 3×4 pose matrix, row-major), got {len(values)}"
        )
    if not np.all(np.isfinite(values)):
        raise TrajectoryFileError(f"{path}:{number}: non-finite value")
    check_position(path, number, values.reshape(3, 4)[:, 3])
    r = values.reshape(3, 4)[:, :3]
    off = np.abs(r.T @ r - np.eye(3)).max()
    if off > _ORTHONORMAL_TOL or np.linalg.det(r) <= 0:
        raise TrajectoryFileError(
            f"{path}:{number}: the 3×3 block is not a rotation matrix "
            f"(|RᵀR − I| = {off:.2g}, det = {np.linalg.det(r):.3g})"
        )
    return values


def _poses(mats):
    import jax

    from .pose import from_matrix

    with jax.enable_x64(True):  # float64 whatever the caller's setting (file values are float64)
        return np.asarray(from_matrix(mats), np.float64)
