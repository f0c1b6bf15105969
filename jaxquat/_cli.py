"""`python -m jaxquat align EST GT` and the built-in fit demo."""

from __future__ import annotations

from importlib.resources import files

import numpy as np

from ._trajectory_io import associate, check_association, read_trajectory


def _in_float64(fn):
    """Run `fn` with float64 enabled for its duration only (never flip the global config:
    in-process callers, such as tests, must not see it change)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import jax

        with jax.enable_x64(True):
            return fn(*args, **kwargs)

    return wrapper


def _describe(result, print_):
    import jaxquat as jq

    q = np.asarray(result.quaternion)
    axis, angle = (np.asarray(x) for x in jq.to_axis_angle(result.quaternion))
    print_(f"  rotation    q = [w x y z] = [{q[0]:+.6f} {q[1]:+.6f} {q[2]:+.6f} {q[3]:+.6f}]")
    print_(f"              {np.degrees(angle):.4f}° about [{axis[0]:+.4f} {axis[1]:+.4f} {axis[2]:+.4f}]")
    t = np.asarray(result.translation)
    print_(f"  translation [{t[0]:+.6f} {t[1]:+.6f} {t[2]:+.6f}]")
    print_(f"  scale       {float(result.scale):.6f}")


@_in_float64
def align(
    est_path, gt_path, *, scale=False, fmt="tum", max_diff=0.01, offset=0.0, association="tum", print_=print
):
    """Associate two trajectories by timestamp, fit est -> gt, print the transform and the RMSE."""
    import jaxquat as jq

    check_association(max_diff, offset)  # before reading: a bad option is reported at once
    t_est, p_est, _ = read_trajectory(est_path, fmt)
    t_gt, p_gt, _ = read_trajectory(gt_path, fmt)
    i, j = associate(t_est, t_gt, max_diff, offset, association)
    if len(i) < 3:
        raise ValueError(f"only {len(i)} poses matched within {max_diff} s: check --max-diff and --offset")
    src, tgt = p_est[i], p_gt[j]
    result = jq.fit.pose(src, tgt, scale=scale)
    before = float(np.sqrt(np.mean(np.sum((src - tgt) ** 2, axis=1))))
    print_(f"matched {len(i)} of {len(t_est)} poses (max time difference {max_diff} s)")
    print_(f"{'similarity' if scale else 'rigid'} alignment of {est_path} onto {gt_path}:")
    _describe(result, print_)
    print_(f"position RMSE: {before:.6f} before, {float(result.rms):.6f} after alignment")
    if bool(result.degenerate):
        print_("warning: the matched positions lie on a line: the rotation about it is undetermined")
    return result


@_in_float64
def demo(print_=print, seed=0):
    """Fit back a known similarity transform applied to the built-in TUM trajectory."""
    import jax.numpy as jnp

    import jaxquat as jq

    path = files("jaxquat").joinpath("data/tum_fr1_xyz_subset.txt")
    stamps, positions, _ = read_trajectory(path)
    rng = np.random.default_rng(seed)
    q_true = jq.from_axis_angle(jnp.array([0.2, -0.5, 0.8]), 0.9)
    t_true, s_true, noise = np.array([1.5, -0.3, 2.0]), 1.8, 0.002
    target = s_true * np.asarray(jq.rotate(q_true, positions)) + t_true + noise * rng.normal(size=positions.shape)
    print_(f"TUM fr1/xyz ground truth (CC BY 4.0, Sturm et al. 2012): {len(stamps)} positions.")
    print_(f"Applied: 0.9 rad about (0.2, -0.5, 0.8), translation {t_true}, scale {s_true}, noise {noise} m.")
    result = jq.fit.pose(positions, target, scale=True)
    print_("Recovered (closed form, Horn + Umeyama):")
    _describe(result, print_)
    err = float(jq.angle_between(result.quaternion, q_true))
    print_(f"Errors: rotation {np.degrees(err):.5f}°, translation {np.linalg.norm(result.translation - t_true):.2e} m, "
           f"scale {abs(float(result.scale) - s_true):.2e}; rms residual {float(result.rms):.5f} m.")
    robust = jq.fit.pose(positions, target, scale=True, solver="levenberg-marquardt")
    gap = float(jq.angle_between(robust.quaternion, result.quaternion))
    print_(f"Levenberg–Marquardt (optimistix) agrees to {gap:.1e} rad,"
           f" converged: {bool(robust.converged)}.")
    return result
