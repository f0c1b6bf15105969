"""`jaxquat.pose`: rigid poses against SciPy's `RigidTransform` (NumPy, float64), group laws over
broadcast batch shapes, dtypes, jit/vmap, and the shape errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import RigidTransform, Rotation, Slerp

import jaxquat as jq

from helpers import assert_close, assert_quat_close, random_quats

P = jq.pose


def _poses(rng, n, scale=2.0):
    return np.concatenate([random_quats(rng, n), scale * rng.normal(size=(n, 3))], -1)


def _scipy(T):
    T = np.asarray(T, np.float64)
    rot = Rotation.from_quat(np.concatenate([T[..., 1:4], T[..., :1]], -1))
    return RigidTransform.from_components(T[..., 4:], rot)


def _from_scipy(rt):
    xyzw = rt.rotation.as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3], rt.translation], -1)


def _assert_pose_close(actual, expected, atol):
    """Same rigid motion: q up to sign, translations equal."""
    actual, expected = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    assert_quat_close(actual[..., :4], expected[..., :4], atol)
    assert_close(actual[..., 4:], expected[..., 4:], atol)


RNG = np.random.default_rng(0)
A, B, X = _poses(RNG, 50), _poses(RNG, 50), RNG.normal(size=(50, 3))


def test_algebra_matches_scipy(x64):
    a, b = _scipy(A), _scipy(B)
    _assert_pose_close(P.compose(B, A), _from_scipy(b * a), 1e-13)
    _assert_pose_close(P.inverse(A), _from_scipy(a.inv()), 1e-13)
    _assert_pose_close(P.difference(A, B), _from_scipy(b * a.inv()), 1e-13)
    assert_close(P.apply(A, X), a.apply(X), 1e-13)
    assert_close(P.apply(A[0], X), a[0].apply(X), 1e-13)  # the one-pose fast path
    assert_close(P.to_matrix(A), a.as_matrix(), 1e-14)
    _assert_pose_close(P.from_matrix(a.as_matrix()), A, 1e-14)
    _assert_pose_close(P.from_matrix(a.as_matrix()[..., :3, :]), A, 1e-14)  # (3, 4) blocks too
    assert np.all(np.asarray(P.from_matrix(a.as_matrix()))[:, 0] >= 0)  # canonical sign


def test_from_matrix_near_half_turn(x64):
    rot = Rotation.from_rotvec(np.array([[np.pi, 0, 0], [0, np.pi - 1e-9, 0], [1.0, 2.0, 2.0]]) * [[1], [1], [np.pi / 3]])
    rt = RigidTransform.from_components(RNG.normal(size=(3, 3)), rot)
    _assert_pose_close(P.from_matrix(rt.as_matrix()), _from_scipy(rt), 1e-12)


def test_group_laws_broadcast(dtype):
    """Identity, inverse, associativity and the action law over broadcast batch shapes."""
    tol = 5e-6 if dtype == jnp.float32 else 1e-13
    rng = np.random.default_rng(1)
    a = jnp.asarray(_poses(rng, 4).reshape(4, 1, 7), dtype)
    b = jnp.asarray(_poses(rng, 3).reshape(1, 3, 7), dtype)
    c = jnp.asarray(_poses(rng, 1)[0], dtype)
    x = jnp.asarray(rng.normal(size=(3, 3)), dtype)
    e = P.identity((4, 3), dtype)
    ab = P.compose(a, b)
    assert ab.shape == (4, 3, 7) and ab.dtype == dtype
    _assert_pose_close(P.compose(P.compose(c, a), b), P.compose(c, P.compose(a, b)), tol)
    _assert_pose_close(P.compose(ab, P.inverse(ab)), e, tol)
    _assert_pose_close(P.compose(P.inverse(ab), ab), e, tol)
    _assert_pose_close(P.compose(e, ab), ab, tol)
    _assert_pose_close(P.compose(P.difference(a, b), a), jnp.broadcast_to(b, (4, 3, 7)), tol)
    assert_close(P.apply(ab, x), P.apply(a, P.apply(b, x)), 4 * tol)
    for f in (P.apply(ab, x), P.inverse(a), P.difference(a, b), P.to_matrix(a), P.from_matrix(P.to_matrix(a))):
        assert f.dtype == dtype


def test_non_unit_quaternion_policy(x64):
    """apply/to_matrix use normalize(q); inverse is the true inverse (compose(T, T⁻¹) = identity)."""
    T = A[:5] * np.concatenate([np.full((5, 4), 3.0), np.ones((5, 3))], -1)
    assert_close(P.apply(T, X[:5]), P.apply(A[:5], X[:5]), 1e-13)
    assert_close(P.to_matrix(T), P.to_matrix(A[:5]), 1e-13)
    assert_close(P.compose(T, P.inverse(T)), P.identity(5), 1e-13)


def test_difference_is_exact_at_a_match_under_jit(dtype):
    """Computed from differences: exactly the identity for identical inputs, whatever XLA fuses."""
    T = jnp.asarray(_poses(np.random.default_rng(2), 1000), dtype)
    d = jax.jit(P.difference)(T, T)
    assert np.array_equal(np.asarray(d), np.asarray(P.identity(1000, dtype)))


def test_parts_identity_random(dtype):
    q, t = P.to_parts(P.from_parts(jq.identity(dtype=dtype), jnp.ones((5, 3), dtype)))
    assert q.shape == (5, 4) and t.shape == (5, 3) and q.dtype == dtype
    assert P.identity(3, dtype).shape == (3, 7) and P.identity((2, 1)).shape == (2, 1, 7)
    T = P.random(jax.random.key(0), (2000,), dtype, translation_scale=3.0)
    assert T.dtype == dtype and T.shape == (2000, 7)
    assert_close(jq.norm(T[:, :4]), np.ones(2000), 1e-6)
    assert abs(float(jnp.std(T[:, 4:])) - 3.0) < 0.15


def test_jit_vmap_consistency():
    T, U = jnp.asarray(A, jnp.float32), jnp.asarray(B, jnp.float32)
    x = jnp.asarray(X, jnp.float32)
    for f, args in [(P.compose, (T, U)), (P.apply, (T, x)), (P.inverse, (T,)), (P.to_matrix, (T,)),
                    (P.difference, (T, U))]:
        assert_close(jax.jit(f)(*args), f(*args), 1e-6)
        assert_close(jax.vmap(f)(*args), f(*args), 1e-6)


@pytest.mark.parametrize(
    "call, fn, arg, shape",
    [
        (lambda: P.compose(jnp.zeros(7), jnp.zeros(6)), "pose.compose", "a", "(6,)"),
        (lambda: P.apply(jnp.zeros((2, 7)), jnp.zeros((2, 4))), "pose.apply", "p", "(2, 4)"),
        (lambda: P.apply(jnp.zeros(4), jnp.zeros((5, 3))), "pose.apply", "T", "(4,)"),
        (lambda: P.inverse(jnp.zeros((3, 4))), "pose.inverse", "T", "(3, 4)"),
        (lambda: P.from_matrix(jnp.zeros((3, 3))), "pose.from_matrix", "m", "(3, 3)"),
        (lambda: P.from_parts(jnp.zeros(4), jnp.zeros(4)), "pose.from_parts", "t", "(4,)"),
        (lambda: P.to_matrix(jnp.zeros(8)), "pose.to_matrix", "T", "(8,)"),
        (lambda: P.compose(jnp.zeros((2, 7)), jnp.zeros((3, 7))), "pose.compose", "a", "(3,)"),
    ],
)
def test_bad_shapes(call, fn, arg, shape):
    with pytest.raises(ValueError, match=rf"jaxquat\.{fn}.*`{arg}`.*{shape}".replace("(", r"\(").replace(")", r"\)")):
        call()


def test_exp_log_match_scipy(x64):
    rng = np.random.default_rng(3)
    xi = np.concatenate([rng.normal(size=(40, 3)), 3 * rng.normal(size=(40, 3))], -1)
    xi[:5, :3] *= [[0.0], [1e-12], [1e-8], [1e-4], [1e-2]]
    xi[5:10, :3] *= (np.pi - np.array([1e-9, 1e-6, 1e-3, 0.1, 0.5]))[:, None] / np.linalg.norm(xi[5:10, :3], axis=-1, keepdims=True)
    _assert_pose_close(P.exp(xi), _from_scipy(RigidTransform.from_exp_coords(xi)), 1e-13)
    T = _from_scipy(RigidTransform.from_exp_coords(xi))
    assert_close(P.log(T), RigidTransform.from_exp_coords(xi).as_exp_coords(), 1e-9)
    short = np.linalg.norm(xi[:, :3], axis=-1) < np.pi  # longer rotation vectors wrap to [0, π]
    assert_close(P.log(T)[short], xi[short], 1e-9)
    neg = T * np.r_[-np.ones(4), np.ones(3)]
    assert np.array_equal(np.asarray(P.log(neg)), np.asarray(P.log(T)))  # q and −q: same twist
    assert_close(P.log(T * np.r_[2.5 * np.ones(4), np.ones(3)]), P.log(T), 1e-12)  # scale-invariant


def test_dual_quaternions_match_scipy(dtype):
    tol = 2e-6 if dtype == jnp.float32 else 1e-14
    dq = P.to_dual_quaternion(jnp.asarray(A, dtype))
    assert dq.shape == (50, 8) and dq.dtype == dtype
    expected = _scipy(A).as_dual_quat(scalar_first=True)
    sign = np.sign(np.sum(np.asarray(dq[:, :4], np.float64) * expected[:, :4], -1, keepdims=True))
    assert_close(dq, sign * expected, 4 * tol)
    _assert_pose_close(P.from_dual_quaternion(expected), A, 4 * tol)
    scaled = P.from_dual_quaternion(-3.0 * expected)  # the real part is kept as given, t is invariant
    assert_close(scaled[:, 4:], A[:, 4:], 4 * tol)
    assert_close(scaled[:, :4], -3.0 * expected[:, :4], 4 * tol)
    assert P.from_dual_quaternion(dq).dtype == dtype


def _screw_oracle(a, b, t):
    """exp(t log(b a⁻¹)) a, with SciPy's exponential coordinates."""
    d = (_scipy(b) * _scipy(a).inv()).as_exp_coords()
    return _from_scipy(RigidTransform.from_exp_coords(t[:, None] * d) * _scipy(a))


def test_interpolate_against_scipy(x64):
    t = np.linspace(-0.5, 1.5, 50)
    _assert_pose_close(P.interpolate(A, B, t), _screw_oracle(A, B, t), 1e-12)
    rot = Rotation.from_quat(np.concatenate([A[:, 1:4], A[:, :1]], -1))
    rot_b = Rotation.from_quat(np.concatenate([B[:, 1:4], B[:, :1]], -1))
    inside = (t >= 0) & (t <= 1)
    slerped = [Slerp([0, 1], Rotation.concatenate([r, s]))(u) for r, s, u in zip(rot[inside], rot_b[inside], t[inside])]
    got = P.interpolate(A, B, t, method="decoupled")
    assert_quat_close(got[inside, :4], np.array([np.r_[r.as_quat()[3], r.as_quat()[:3]] for r in slerped]), 1e-12)
    assert_close(got[:, 4:], (1 - t)[:, None] * A[:, 4:] + t[:, None] * B[:, 4:], 1e-12)


def test_screw_laws_and_broadcasting(dtype):
    tol = 1e-5 if dtype == jnp.float32 else 1e-12
    a, b = jnp.asarray(A[0], dtype), jnp.asarray(B[0], dtype)
    t = jnp.asarray([0.0, 0.5, 1.0, 2.0, -1.0], dtype)
    T = P.interpolate(a, b, t)
    assert T.shape == (5, 7) and T.dtype == dtype
    d = P.difference(a, b)
    _assert_pose_close(T[0], a, tol)
    _assert_pose_close(T[2], b, tol)
    _assert_pose_close(T[3], P.compose(d, b), 4 * tol)  # extrapolation continues the same screw
    _assert_pose_close(T[4], P.compose(P.inverse(d), a), 4 * tol)  # t = −1: d⁻¹ a
    _assert_pose_close(P.difference(T[0], T[1]), P.difference(T[1], T[2]), tol)  # constant twist
    # shortest arc: b with its q negated gives the same curve
    _assert_pose_close(P.interpolate(a, b * jnp.asarray([-1, -1, -1, -1, 1, 1, 1], dtype), t), T, tol)
    assert P.interpolate(a, b, t, method="decoupled").shape == (5, 7)
    same = P.interpolate(a, a, t)
    _assert_pose_close(same, jnp.broadcast_to(a, (5, 7)), tol)
    with pytest.raises(ValueError, match="jaxquat.pose.interpolate: method"):
        P.interpolate(a, b, t, method="linear")


def test_resample_against_scipy_and_piecewise(x64):
    rng = np.random.default_rng(4)
    times = np.sort(rng.uniform(0, 10, 6))
    keys = _poses(rng, 6)
    query = np.linspace(times[0] - 1, times[-1] + 1, 40)
    got = P.resample(times, keys, query)
    clamped = np.clip(query, times[0], times[-1])
    slerp = Slerp(times, Rotation.from_quat(np.concatenate([keys[:, 1:4], keys[:, :1]], -1)))(clamped).as_quat()
    assert_quat_close(got[:, :4], np.concatenate([slerp[:, 3:], slerp[:, :3]], -1), 1e-12)
    assert_close(got[:, 4:], np.stack([np.interp(query, times, keys[:, k]) for k in range(4, 7)], -1), 1e-12)
    # screw: segment by segment, the oracle above; batched trajectories broadcast
    i = np.clip(np.searchsorted(times, query, side="right") - 1, 0, 4)
    u = (query - times[i]) / (times[i + 1] - times[i])
    screw = P.resample(times, np.stack([keys, keys]), query, method="screw", outside="extrapolate")
    assert screw.shape == (2, 40, 7)
    _assert_pose_close(screw[1], _screw_oracle(keys[i], keys[i + 1], u), 1e-12)
    with pytest.raises(ValueError, match=r"jaxquat\.pose\.resample: need"):
        P.resample(times[:5], keys, query)
    with pytest.raises(ValueError, match=r"jaxquat\.pose\.resample: `poses`"):
        P.resample(times, keys[:, :6], query)


def test_pose_losses_against_scipy(x64):
    coords = (_scipy(B) * _scipy(A).inv()).as_exp_coords()
    wr, wt = 2.0, 0.5
    expected = wr * np.sum(coords[:, :3] ** 2, -1) + wt * np.sum(coords[:, 3:] ** 2, -1)
    L = jq.losses
    assert_close(L.pose_geodesic_squared(A, B, rotation_weight=wr, translation_weight=wt), expected, 1e-10)
    assert_close(L.pose_geodesic(A, B, rotation_weight=wr, translation_weight=wt), np.sqrt(expected), 1e-10)
    pts = RNG.normal(size=(50, 8, 3))
    qa, ta = P.to_parts(A)
    qb, tb = P.to_parts(B)
    assert_close(L.pose_point_transfer(A, B, pts), L.point_transfer(qa, ta, qb, tb, pts), 1e-12)
    # numpy oracle: the points moved by both poses (scipy rotations), weighted mean of squares
    w = RNG.uniform(0.1, 2.0, size=(50, 8))
    ra = np.stack([_scipy(A[k]).apply(pts[k]) for k in range(50)])  # rotated and translated
    rb = np.stack([_scipy(B[k]).apply(pts[k]) for k in range(50)])
    err = np.sum((ra - rb) ** 2, -1)
    assert_close(L.pose_point_transfer(A, B, pts, w), np.sum(w * err, -1) / np.sum(w, -1), 1e-10)
    # smooth: check_grads away from a match; at a match (the relative rotation's sign switch)
    # the Hessian equals that of the plain formula (check_grads' VJP-of-VJP check fails there
    # for the plain formula too: the first VJP vanishes at a zero residual)
    x = jnp.asarray(pts[0, :3])
    f = lambda a, b: L.pose_point_transfer(a, b, x)  # noqa: E731
    check_grads(f, (A[0], B[0]), order=2, modes=["fwd", "rev"])

    def plain(a, b):
        return jnp.mean(jnp.sum((jq.rotate(a[:4], x) + a[None, 4:] - jq.rotate(b[:4], x) - b[None, 4:]) ** 2, -1))

    for hess, ref in zip(jax.tree.leaves(jax.hessian(f, (0, 1))(A[0], A[0])),
                         jax.tree.leaves(jax.hessian(plain, (0, 1))(A[0], A[0]))):
        assert_close(hess, ref, 1e-10)


def test_pose_losses_exact_at_a_perfect_match_under_jit(dtype):
    """Zero gradient (both losses) and the exact Hessian (squared) at a == b, with XLA's FMAs."""
    L = jq.losses
    T = jnp.asarray(_poses(np.random.default_rng(5), 20), dtype)
    for loss in (L.pose_geodesic, L.pose_geodesic_squared):
        g = jax.jit(jax.grad(lambda a, b: jnp.sum(loss(a, b)), argnums=(0, 1)))(T, T)
        assert np.array_equal(np.asarray(g[0]), np.zeros((20, 7))) and np.array_equal(np.asarray(g[1]), np.zeros((20, 7)))
    if dtype != jnp.float64:
        return  # float32 second derivatives at ξ = 0 are checked against float64 in test_pose_grads
    # Hessian in the twist chart of the prediction: exactly 2 diag(wr, wr, wr, wt, wt, wt). Smooth,
    # so FMA rounding cannot change it: run op by op (compiling this second-order program is slow).
    chart = lambda xi, b: L.pose_geodesic_squared(P.compose(P.exp(xi), b), b, rotation_weight=3.0, translation_weight=0.5)
    with jax.disable_jit():
        h = jax.vmap(jax.hessian(chart))(jnp.zeros((20, 6), dtype), T)
    assert_close(h, np.broadcast_to(np.diag([6.0, 6, 6, 1, 1, 1]), (20, 6, 6)), 1e-10)


def test_fit_result_pose():
    rng = np.random.default_rng(6)
    src = jnp.asarray(rng.normal(size=(3, 30, 3)), jnp.float32)
    truth = P.random(jax.random.key(3), 3, translation_scale=5.0)
    tgt = P.apply(truth[:, None, :], src)
    res = jq.fit.pose(src, tgt)
    assert res.pose.shape == (3, 7) and res.pose.dtype == jnp.float32
    assert_close(P.apply(res.pose[:, None, :], src), tgt, 1e-4)
    res_s = jq.fit.pose(src, 2.0 * tgt, scale=True)
    assert_close(P.apply(res_s.pose[:, None, :], res_s.scale[:, None, None] * src), 2.0 * tgt, 2e-4)


def test_manifold_pose_leaves():
    """Tangent gradient = derivative through the twist chart; Adam reaches fit.pose's closed form."""
    import optax

    rng = np.random.default_rng(7)
    src = jnp.asarray(rng.normal(size=(40, 3)), jnp.float32)
    truth = P.from_parts(jq.from_axis_angle([0.2, -0.4, 1.0], 2.5), [1.0, -2.0, 0.5])
    tgt = P.apply(truth, src) + 0.01 * jnp.asarray(rng.normal(size=(40, 3)), jnp.float32)
    loss = lambda p: jnp.mean(jnp.sum((P.apply(p["T"], src) + p["b"][None] - tgt) ** 2, -1))
    params = {"T": P.identity(dtype=jnp.float32), "b": jnp.zeros(3, jnp.float32)}
    mask = {"T": "pose", "b": False}  # a pose leaf beside a Euclidean one
    T0 = P.from_parts(jq.from_axis_angle([1.0, 0.0, 0.0], 0.7), [0.3, 0.2, 0.1])
    g = jq.manifold.project(jax.grad(loss)({"T": T0, "b": params["b"]}), {"T": T0, "b": params["b"]}, mask)
    chart = jax.grad(lambda xi: loss({"T": P.compose(P.exp(xi), T0), "b": params["b"]}))(jnp.zeros(6, jnp.float32))
    assert g["T"].shape == (6,)
    assert_close(g["T"], chart, 1e-5)
    retracted = jq.manifold.retract(T0, jnp.ones(6, jnp.float32) * 0.1, "pose")
    assert_close(retracted, P.compose(P.exp(jnp.full(6, 0.1, jnp.float32)), T0), 1e-6)
    params = {"T": P.identity(dtype=jnp.float32)}
    opt = jq.manifold.riemannian(optax.adam(0.05), mask={"T": "pose"})
    loss = lambda p: jnp.mean(jnp.sum((P.apply(p["T"], src) - tgt) ** 2, -1))
    state = opt.init(params)

    @jax.jit
    def step(params, state):
        updates, state = opt.update(jax.grad(loss)(params), state, params)
        return optax.apply_updates(params, updates), state

    for _ in range(400):
        params, state = step(params, state)
    closed = jq.fit.pose(src, tgt).pose
    _assert_pose_close(params["T"], closed, 2e-3)
    assert abs(float(jq.norm(params["T"][:4])) - 1.0) < 1e-6
    with pytest.raises(ValueError, match="jaxquat.manifold.project: a leaf marked as a pose"):
        jq.manifold.project(jnp.zeros(4), jnp.zeros(4), "pose")


def test_zero_and_nan_quaternion_give_nan():
    """Policy: NaN wherever a rotation is needed, never a finite wrong value."""
    zero = jnp.array([0.0, 0, 0, 0, 1.0, 2.0, 3.0])
    nan = jnp.array([jnp.nan, 0, 0, 0, 1.0, 2.0, 3.0])
    for T in (zero, nan):
        for out in (P.apply(T, jnp.ones((2, 3))), P.inverse(T), P.log(T), P.to_matrix(T)[:3, :3],
                    P.difference(T, P.identity()), P.from_dual_quaternion(jnp.concatenate([T[:4], T[:4]]))[4:]):
            assert np.all(np.isnan(np.asarray(out))), out
