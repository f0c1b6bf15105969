"""Reading trajectories: TUM/CSV and KITTI files, time association, and the shipped TUM sample.

The sample is every 10th ground-truth pose of the TUM RGB-D sequence `freiburg1_xyz`
(J. Sturm et al., IROS 2012; CC BY 4.0, attribution in `jaxquat/data/README.md`).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from ._kitti_io import read_kitti as read_kitti
from ._trajectory_io import TrajectoryFileError as TrajectoryFileError
from ._trajectory_io import associate as associate
from ._trajectory_io import read_trajectory as read_trajectory


def sample_trajectory_path() -> Path:
    """Path of the shipped TUM sample (`timestamp tx ty tz qx qy qz qw`, 300 poses, 30 s).

    Examples:
        >>> import jaxquat as jq
        >>> stamps, positions, quats = jq.io.read_trajectory(jq.io.sample_trajectory_path())
        >>> quats.shape
        (300, 4)
    """
    return Path(str(files("jaxquat").joinpath("data/tum_fr1_xyz_subset.txt")))
