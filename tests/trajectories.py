"""Deterministic test trajectories (NumPy and SciPy only, independent of jaxquat) and their files.

Poses are `(N, 7)` float64 `[w, x, y, z, tx, ty, tz]`.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from tum import load_tum


def _wxyz(r: Rotation):
    return r.as_quat()[..., [3, 0, 1, 2]]


def _rot(q):
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def tum_reference(step=3):
    """Every `step`-th pose of the shipped TUM fr1/xyz ground truth: (stamps (N,), poses (N, 7))."""
    t, pos, q = load_tum()
    return t[::step], np.concatenate([q[::step], pos[::step]], axis=1)


def perturbed(ref, seed=0, scale=1.3):
    """An estimate of `ref`: random-walk drift in position and orientation, then moved by a fixed
    similarity (rotation 0.46 rad, translation, `scale`), quaternions randomly negated and scaled
    (the same orientations: the metrics normalise them, as evo does)."""
    rng = np.random.default_rng(seed)
    n = len(ref)
    drift = np.cumsum(rng.normal(scale=0.002, size=(n, 3)), axis=0)
    wobble = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.002, size=(n, 3)), axis=0))
    g = Rotation.from_rotvec([0.2, -0.1, 0.4])
    q = _wxyz(g * wobble * _rot(ref[:, :4]))
    q = q * rng.choice([-1.0, 1.0], size=(n, 1)) * rng.uniform(0.5, 2.0, size=(n, 1))
    return np.concatenate([q, scale * g.apply(ref[:, 4:] + drift) + [1.0, 2.0, 3.0]], axis=1)


def kitti_drive(n=1000, seed=0):
    """A kilometre-long car drive (1 m steps, gentle turns and slopes) starting at (300, −200, 15)
    m, and a drifting odometry estimate of it (every step perturbed): `(ref, est)`, `(n, 7)`."""
    rng = np.random.default_rng(seed)
    yaw_rate = np.convolve(rng.normal(scale=0.03, size=n), np.ones(25) / 5, mode="same")
    angles = np.stack(
        [0.01 * np.sin(np.arange(n) / 40), 0.02 * np.sin(np.arange(n) / 90), yaw_rate], 1
    )
    steps = Rotation.from_rotvec(angles)
    noise_r = Rotation.from_rotvec(rng.normal(scale=2e-3, size=(n, 3)))
    noise_t = rng.normal(scale=0.01, size=(n, 3))
    poses = []
    for truth in (True, False):
        r, p, out = Rotation.identity(), np.array([300.0, -200.0, 15.0]), []
        for k in range(n):
            out.append(np.concatenate([_wxyz(r), p]))
            move = np.array([1.0, 0.0, 0.0]) + (0 if truth else noise_t[k])
            p = p + r.apply(move)
            r = r * steps[k] * (Rotation.identity() if truth else noise_r[k])
        poses.append(np.array(out))
    return poses[0], poses[1]


def write_kitti(path, poses):
    """Write `(N, 7)` poses as KITTI rows (the 3×4 matrix, row-major, 12 significant digits)."""
    m = _rot(poses[:, :4] / np.linalg.norm(poses[:, :4], axis=1, keepdims=True)).as_matrix()
    rows = np.concatenate([m, poses[:, 4:, None]], axis=2).reshape(len(poses), 12)
    path.write_text("\n".join(" ".join(f"{v:.12e}" for v in row) for row in rows) + "\n")


def write_tum(path, stamps, poses, sep=" "):
    """Write `timestamp tx ty tz qx qy qz qw` rows (a header line for CSV)."""
    rows = np.column_stack([stamps, poses[:, 4:], poses[:, 1:4], poses[:, :1]])
    header = (
        "timestamp,tx,ty,tz,qx,qy,qz,qw\n" if sep == "," else "# timestamp tx ty tz qx qy qz qw\n"
    )
    path.write_text(header + "\n".join(sep.join(f"{v:.12f}" for v in row) for row in rows) + "\n")
