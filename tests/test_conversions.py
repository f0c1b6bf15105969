"""Matrices, rotation vectors, Euler angles and layouts against SciPy; their gradients."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

import jaxquat as jq

from helpers import assert_close, assert_quat_close, axis_angle_np, from_scipy, random_quats, scipy_rotation, tol

rng = np.random.default_rng(7)
Q = random_quats(rng, 200)
SEQS = [a + b + c for a in "xyz" for b in "xyz" for c in "xyz" if a != b and b != c]
SEQS += [s.upper() for s in SEQS]


def _near_pi_and_identity():
    axes = rng.normal(size=(12, 3))
    angles = np.array([0.0, 1e-12, 1e-8, 1e-4, 0.5, np.pi / 2, np.pi - 1e-4, np.pi - 1e-7, np.pi, np.pi, np.pi, np.pi])
    axes[-3:] = np.eye(3)  # exact 180° about x, y, z
    return axis_angle_np(axes, angles)


def test_from_matrix_matches_scipy_and_is_canonical(dtype):
    qs = np.concatenate([Q, _near_pi_and_identity()])
    m = scipy_rotation(qs).as_matrix()
    out = jq.from_matrix(jnp.asarray(m, dtype))
    assert out.dtype == dtype
    assert_quat_close(out, qs, tol(dtype, 20))
    assert np.all(np.asarray(out[..., 0]) >= 0)


def test_matrix_round_trip(dtype):
    q = jnp.asarray(np.concatenate([Q, _near_pi_and_identity()]), dtype)
    assert_quat_close(jq.from_matrix(jq.to_matrix(q)), q, tol(dtype, 20))
    m = jq.to_matrix(q)
    assert_close(m @ jnp.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), tol(dtype, 8))


@pytest.mark.parametrize("theta", [0.0, 1e-8, 0.3, 2.0, np.pi - 1e-6])
@pytest.mark.parametrize("axis", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.3, -0.4, 0.5]])
def test_from_matrix_gradients(x64, theta, axis):
    # at every Shepperd branch (trace, x, y, z largest) and near the switches and 180°
    m = jnp.asarray(scipy_rotation(axis_angle_np(axis, theta)).as_matrix())
    jac = jax.jacfwd(jq.from_matrix)(m)
    assert np.all(np.isfinite(np.asarray(jac)))
    check_grads(jq.from_matrix, (m,), order=2, modes=("fwd", "rev"), eps=1e-7, atol=1e-5, rtol=1e-5)


def test_from_matrix_gradient_along_a_rotation_path_is_the_true_derivative(x64):
    # d/dθ from_matrix(R(θ)) must equal d/dθ q(θ) (no sign flips, no branch artefacts)
    axis = np.array([0.6, 0.0, 0.8])
    for theta in (1e-9, 0.7, 1.9, 3.0):
        path = lambda th: jq.from_matrix(jq.to_matrix(jq.from_axis_angle(jnp.asarray(axis), th)))
        direct = lambda th: jq.from_axis_angle(jnp.asarray(axis), th)
        assert_close(jax.jacfwd(path)(theta), jax.jacfwd(direct)(theta), 1e-9)


def test_from_matrix_derivatives_equal_the_eigen_solvers_on_and_off_so3(x64):
    # from_matrix's rule (the polar factor's derivative) against autodiff through a different
    # algorithm for the same map: the top eigenvector of Horn's matrix (nearest_quaternion)
    from jaxquat._matrix import nearest_quaternion

    rng = np.random.default_rng(3)
    rotations = jq.to_matrix(jnp.asarray(random_quats(rng, 4)))
    off = rotations * rng.uniform(0.5, 2.0, (4, 1, 1)) + 0.1 * rng.normal(size=(4, 3, 3))  # det > 0 here
    for m in (rotations, off):
        assert np.all(np.linalg.det(np.asarray(m)) > 0)
        mine, eig = (jax.vmap(jax.jacfwd(f))(m) for f in (jq.from_matrix, nearest_quaternion))
        assert_close(mine, eig, 1e-12)
        h_mine, h_eig = (jax.hessian(lambda x, f=f: f(x)[1])(m[0]) for f in (jq.from_matrix, nearest_quaternion))
        assert_close(h_mine, h_eig, 1e-10)


def test_from_matrix_gradient_under_vmap_takes_each_rows_branch(x64):
    # Each branch of from_matrix's batch test (all rotations: Shepperd; otherwise the eigen-solver)
    # has its own derivative rule; under vmap the test is per row and both branches run as a
    # select. Rows of each kind, extreme scales and a reflection: the vmapped gradients must equal
    # the row-by-row ones, be finite wherever the output is, and be 0 on the NaN (det < 0) row.
    rng = np.random.default_rng(8)
    m = jq.to_matrix(jnp.asarray(random_quats(rng, 6)))
    m = m.at[1].multiply(1e30).at[2].multiply(1e-30).at[3].add(0.05).at[4].multiply(-1.0)
    f = lambda m: jnp.nansum(jq.from_matrix(m) @ jnp.arange(1.0, 5.0))  # noqa: E731
    vmapped = np.asarray(jax.vmap(jax.grad(f))(m))
    rows = np.stack([np.asarray(jax.grad(f)(x)) for x in m])
    assert np.all(np.isfinite(vmapped)) and np.all(vmapped[4] == 0)
    assert_close(vmapped, rows, 1e-12)
    assert_close(np.asarray(jax.grad(f)(m)), rows, 1e-12)  # the whole batch: the eigen-solver's rule


def test_from_matrix_gradient_is_finite_beside_a_reflection_masked_out(x64):
    # a det <= 0 row gives NaN, and a zero cotangent there must not turn into 0 · NaN
    m = jnp.stack([jq.to_matrix(jq.from_axis_angle(jnp.array([0.0, 0.6, 0.8]), 0.4)), jnp.diag(jnp.array([1.0, 1.0, -1.0]))])
    grad = jax.grad(lambda m: jnp.sum(jnp.where(jnp.arange(2)[:, None] == 0, jq.from_matrix(m), 0.0)))(m)
    assert np.all(np.isfinite(np.asarray(grad))) and np.all(np.asarray(grad[1]) == 0)
    assert np.any(np.asarray(grad[0]) != 0)


def test_rotvec_matches_scipy(dtype):
    qs = np.concatenate([Q, _near_pi_and_identity()])
    out = jq.to_rotvec(jnp.asarray(qs, dtype))
    ref = scipy_rotation(qs).as_rotvec()
    # at exactly π both ±π n̂ are correct; compare rotations there, vectors elsewhere
    angle = np.linalg.norm(ref, axis=-1)
    regular = angle < np.pi - 1e-3
    assert_close(np.asarray(out)[regular], ref[regular], tol(dtype, 20))
    assert_quat_close(jq.from_rotvec(out), qs, tol(dtype, 20))
    assert np.all(np.linalg.norm(np.asarray(out, np.float64), axis=-1) <= np.pi + 1e-6)  # shortest
    assert_quat_close(jq.from_rotvec(jnp.asarray(ref, dtype)), from_scipy(Rotation.from_rotvec(ref)), tol(dtype, 8))


def test_rotvec_is_shortest_for_long_way_quaternions(x64):
    q = -jnp.asarray(axis_angle_np([0, 0, 1.0], 0.4))  # w < 0: "3π−" the long way
    assert_close(jq.to_rotvec(q), [0, 0, 0.4], 1e-15)


def test_rotvec_jacobian_at_identity_is_two(x64):
    jac = jax.jacfwd(jq.to_rotvec)(jq.identity(dtype=jnp.float64))
    assert_close(jac[:, 1:], 2 * np.eye(3), 1e-15)
    jac = jax.jacfwd(jq.from_rotvec)(jnp.zeros(3))
    assert_close(jac[1:], 0.5 * np.eye(3), 1e-15)


@pytest.mark.parametrize("seq", SEQS)
def test_euler_matches_scipy(dtype, seq):
    ref = Rotation.from_quat(Q[:, [1, 2, 3, 0]]).as_euler(seq)
    out = jq.to_euler(jnp.asarray(Q, dtype), seq)
    assert out.dtype == dtype
    diff = (np.asarray(out, np.float64) - ref + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(diff)) < (2e-5 if dtype == jnp.float32 else 1e-11)
    q = jq.from_euler(jnp.asarray(ref, dtype), seq)
    assert_quat_close(q, from_scipy(Rotation.from_euler(seq, ref)), tol(dtype, 8))


@pytest.mark.parametrize("seq", SEQS)
def test_euler_gimbal_lock_convention_and_exact_round_trip(x64, seq):
    symmetric = seq[0].lower() == seq[2].lower()
    middle = [0.0, np.pi] if symmetric else [np.pi / 2, -np.pi / 2]
    angles = np.array([[0.7, b, -0.4] for b in middle] + [[2.5, b, 1.0] for b in middle])
    q = from_scipy(Rotation.from_euler(seq, angles))
    out = np.asarray(jq.to_euler(jnp.asarray(q), seq))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler(seq)
    assert np.all(np.abs(out[:, 2]) < 1e-12)  # the last angle of seq is set to zero, as SciPy does
    assert_close(np.cos(out), np.cos(ref), 1e-7)  # SciPy's convention (up to its 1e-7 switch)
    assert_quat_close(jq.from_euler(jnp.asarray(out), seq), q, 1e-14)  # exact round trip


@pytest.mark.parametrize("seq", SEQS)
def test_euler_angles_lie_in_the_documented_ranges(x64, seq):
    # half-turns about axes in the plane of the first and third axes (second angle exactly π for a
    # proper Euler sequence: the previous wrap `(x + π) % 2π − π` returned −π, outside [0, π] and
    # of the opposite sign to SciPy's), plus random rotations and both gimbal locks
    symmetric = seq[0].lower() == seq[2].lower()
    half_turns = from_scipy(Rotation.from_rotvec(np.pi * np.eye(3)))
    locks = from_scipy(Rotation.from_euler(seq, [[0.7, b, -0.4] for b in ([0.0, np.pi] if symmetric else [np.pi / 2, -np.pi / 2])]))
    q = np.concatenate([Q, half_turns, locks])
    out = np.asarray(jq.to_euler(jnp.asarray(q), seq))
    outer = out[:, [0, 2]]
    assert np.all((outer >= -np.pi) & (outer < np.pi))
    low, high = (0.0, np.pi) if symmetric else (-np.pi / 2, np.pi / 2)
    assert np.all((out[:, 1] >= low) & (out[:, 1] <= high))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler(seq)
    assert_close(out[:, 1], ref[:, 1], 1e-7)  # the middle angle is unique: no wrap to compare modulo


@pytest.mark.parametrize("seq", ["xyz", "ZYX", "zxz", "YXY"])
def test_euler_gradients_away_from_gimbal_lock(x64, seq):
    angles = jnp.array([0.3, 1.0 if seq[0].lower() == seq[2].lower() else 0.4, -0.8])
    check_grads(lambda a: jq.to_euler(jq.from_euler(a, seq), seq), (angles,), order=2, modes=("fwd", "rev"), eps=1e-6)
    jac = jax.jacfwd(lambda a: jq.to_euler(jq.from_euler(a, seq), seq))(angles)
    assert_close(jac, np.eye(3), 1e-12)


def test_euler_gradient_finite_at_gimbal_lock():
    q = jq.from_euler(jnp.array([0.5, jnp.pi / 2, 0.0]), "xyz")
    assert np.all(np.isfinite(np.asarray(jax.jacfwd(jq.to_euler)(q, "xyz"))))


def test_euler_bad_sequences():
    with pytest.raises(ValueError, match="to_euler: seq must be"):
        jq.to_euler(jq.identity(), "xYz")
    with pytest.raises(ValueError, match="from_euler: consecutive axes"):
        jq.from_euler(jnp.zeros(3), "xxz")
    with pytest.raises(ValueError, match=r"from_euler: `angles` must have shape \(\.\.\., 3\)"):
        jq.from_euler(jnp.zeros(2), "xyz")


def test_xyzw_layouts_match_scipy(dtype):
    xyzw = Rotation.from_quat(Q[:, [1, 2, 3, 0]]).as_quat()
    assert_close(jq.from_xyzw(jnp.asarray(xyzw, dtype)), Q, tol(dtype))
    assert_close(jq.to_xyzw(jnp.asarray(Q, dtype)), xyzw, tol(dtype))
    with pytest.raises(ValueError, match="from_xyzw"):
        jq.from_xyzw(jnp.zeros(3))


def test_matrix_shape_errors():
    with pytest.raises(ValueError, match=r"from_matrix: `m` must have shape \(\.\.\., 3, 3\), got shape \(3, 4\)"):
        jq.from_matrix(jnp.zeros((3, 4)))
