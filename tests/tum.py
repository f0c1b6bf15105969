"""Loader for the TUM RGB-D ground-truth file shipped in tests/data (CC BY 4.0, see its README)."""

from pathlib import Path

import numpy as np

TUM_FILE = Path(__file__).parent / "data" / "tum_fr1_xyz_groundtruth.txt"


def load_tum(path=TUM_FILE):
    """(times (N,), positions (N, 3), quaternions (N, 4) scalar-first, unit)."""
    data = np.loadtxt(path, comments="#")
    times, pos, xyzw = data[:, 0], data[:, 1:4], data[:, 4:8]
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=-1)
    return times - times[0], pos, wxyz / np.linalg.norm(wxyz, axis=-1, keepdims=True)
