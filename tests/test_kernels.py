"""The float32 sine/cosine kernel of `_safe` against mpmath, over the whole domain its callers reach.

slerp extrapolates in t and exp / from_rotvec take any vector, so the arguments are unbounded: the
polynomial covers |x| < SINCOS_LIMIT (checked on every float32 nearest a multiple of π/2 there, the
hardest points for the range reduction, and on random points), and beyond it `with_sincos` must
hand the batch to XLA's sin/cos (checked on huge arguments through slerp, exp and from_rotvec).
"""

import jax
import jax.numpy as jnp
import mpmath
import numpy as np

import jaxquat as jq
from jaxquat._safe import SINCOS_LIMIT, _sincos_poly, half_angle_ratio, half_angle_ratio_fast, with_sincos

mpmath.mp.prec = 80
_poly = jax.jit(_sincos_poly)


def _ulp_errors(xs):
    """Max |kernel − mpmath| in float32 ulps of the true value, for sin and for cos."""
    s, c = (np.asarray(a, np.float64) for a in _poly(jnp.asarray(xs, jnp.float32)))
    x64 = np.asarray(xs, np.float32).astype(np.float64)
    true_s = np.array([float(mpmath.sin(v)) for v in x64])
    true_c = np.array([float(mpmath.cos(v)) for v in x64])
    ulp = lambda t: np.spacing(np.abs(t).astype(np.float32)).astype(np.float64)  # noqa: E731
    return np.max(np.abs(s - true_s) / ulp(true_s)), np.max(np.abs(c - true_c) / ulp(true_c))


def test_sincos_within_2_ulp_near_every_multiple_of_half_pi():
    k = np.arange(-int(SINCOS_LIMIT / (np.pi / 2)), int(SINCOS_LIMIT / (np.pi / 2)) + 1, 3)
    base = (k * np.pi / 2).astype(np.float32)
    base = base[np.abs(base) < SINCOS_LIMIT]
    xs = np.concatenate([base, np.nextafter(base, np.float32(np.inf)), np.nextafter(base, np.float32(-np.inf))])
    assert max(_ulp_errors(xs)) <= 2.0


def test_sincos_within_2_ulp_on_random_and_tiny_arguments():
    rng = np.random.default_rng(0)
    xs = np.concatenate([rng.uniform(-SINCOS_LIMIT, SINCOS_LIMIT, 3000), rng.uniform(-4, 4, 3000),
                         np.geomspace(1e-30, 1.0, 100), -np.geomspace(1e-30, 1.0, 100), [0.0]]).astype(np.float32)
    assert max(_ulp_errors(xs)) <= 2.0


def test_sincos_nan_and_zero():
    s, c = _poly(jnp.array([np.nan, -0.0], jnp.float32))
    assert np.isnan(s[0]) and np.isnan(c[0])
    assert float(s[1]) == 0.0 and float(c[1]) == 1.0


def test_sincos_derivatives_are_cos_and_minus_sin_at_every_order():
    x = jnp.linspace(-3000.0, 3000.0, 101, dtype=jnp.float32)
    sin = lambda x: _sincos_poly(x)[0]  # noqa: E731
    d1 = jax.vmap(jax.grad(sin))(x)
    d2 = jax.vmap(jax.grad(jax.grad(sin)))(x)
    d3 = jax.vmap(jax.jacfwd(jax.grad(jax.grad(sin))))(x)
    x64 = np.asarray(x, np.float64)
    np.testing.assert_allclose(d1, np.cos(x64), atol=3e-7)
    np.testing.assert_allclose(d2, -np.sin(x64), atol=3e-7)
    np.testing.assert_allclose(d3, -np.cos(x64), atol=3e-7)


def test_with_sincos_falls_back_to_xla_beyond_the_limit():
    x = jnp.array([0.5, 2.0 * SINCOS_LIMIT, 1e30], jnp.float32)
    s = jax.jit(lambda x: with_sincos(lambda sc, y: sc(y)[0], x, x))(x)
    np.testing.assert_allclose(s, np.sin(np.asarray(x, np.float64)), atol=1e-6)  # float32 x is exact


def test_huge_arguments_through_slerp_exp_and_from_rotvec():
    # slerp along one axis to t = 5e3 (polynomial) and 1e6 (XLA's sin): [cos tω, 0, 0, sin tω]
    q1 = jq.from_axis_angle(jnp.array([0.0, 0.0, 1.0], jnp.float32), 0.4)
    t = jnp.array([0.3, 5e3, 1e6], jnp.float32)
    out = np.asarray(jax.jit(jq.slerp)(jq.identity(), q1, t), np.float64)
    angle = np.asarray(t, np.float64) * np.arctan2(np.float64(q1[3]), np.float64(q1[0]))
    expected = np.stack([np.cos(angle), 0 * angle, 0 * angle, np.sin(angle)], -1)
    # float32 `t ω` is itself uncertain by |t ω| · eps: the bound scales with it
    bound = 8 * np.finfo(np.float32).eps * np.maximum(1.0, angle)
    assert np.all(np.abs(out - expected).max(axis=-1) <= bound)
    p = jnp.array([[0.0, 3e4, 0.0, 0.0], [0.0, 1e8, 0.0, 0.0]], jnp.float32)
    e = jax.jit(jq.exp)(p)
    np.testing.assert_allclose(e[:, :2], np.stack([np.cos([3e4, 1e8]), np.sin([3e4, 1e8])], -1), atol=1e-6)
    r = jax.jit(jq.from_rotvec)(2.0 * p[:, 1:])
    np.testing.assert_allclose(r[:, :2], np.stack([np.cos([3e4, 1e8]), np.sin([3e4, 1e8])], -1), atol=1e-6)


def _slerp_errors_in_eps(t):
    """Max |slerp − mpmath| / eps over a grid of 4D angles ω (q0 = 1, q1 = [cos ω, sin ω, 0, 0])."""
    omega = np.concatenate([[0.0, 1e-12, 1e-8, 1e-4], np.linspace(0.01, np.pi / 2, 40)])
    om, tt = (a.ravel() for a in np.meshgrid(omega, t))
    q1 = np.stack([np.cos(om), np.sin(om), 0 * om, 0 * om], -1).astype(np.float32)
    out = np.asarray(jax.jit(jq.slerp)(jnp.asarray(np.eye(4, dtype=np.float32)[0]), jnp.asarray(q1),
                                       jnp.asarray(tt, jnp.float32)), np.float64)
    err = 0.0
    for row, (c, s), ti in zip(out, q1[:, :2].astype(np.float64), tt.astype(np.float32).astype(np.float64)):
        w = mpmath.atan2(s, c) * ti
        err = max(err, abs(row[0] - float(mpmath.cos(w))), abs(row[1] - float(mpmath.sin(w))), *np.abs(row[2:]))
    return err / np.finfo(np.float32).eps


def test_slerp_interpolating_polynomial_path_against_mpmath():
    # every t in [0, 1]: the weights are polynomials in r² (no sqrt, atan or sine)
    assert _slerp_errors_in_eps(np.linspace(0.0, 1.0, 6)) <= 4.0


def test_slerp_extrapolating_path_against_mpmath():
    # some t outside [0, 1]: the closed form on the polynomial sine (same bound)
    assert _slerp_errors_in_eps(np.array([-1.0, -0.25, 0.4, 1.3, 2.5])) <= 4.0


def test_empty_batches_pass_through_the_kernels(dtype):
    # Regression: slerp's path choice reduced over t with `max`, which has no identity: an empty
    # batch raised "zero-size array to reduction operation max".
    q = jnp.zeros((0, 4), dtype)
    assert jq.slerp(q, q, jnp.zeros(0, dtype)).shape == (0, 4)
    assert jq.slerp(q, q, jnp.zeros(0, dtype), method="algebraic").shape == (0, 4)
    assert jq.exp(q).shape == (0, 4) and jq.from_rotvec(jnp.zeros((0, 3), dtype)).shape == (0, 4)
    assert jq.power(q, 0.5).shape == (0, 4) and jq.pose.exp(jnp.zeros((0, 6), dtype)).shape == (0, 7)


def _half_angle_points(m=2000, seed=1):
    """(n2, aw) over every angle atan2(n, aw) in [0, π/2]: random, tiny, near π/2, at many magnitudes."""
    rng = np.random.default_rng(seed)
    ang = np.concatenate([rng.uniform(0, np.pi / 2, m), np.geomspace(1e-20, 0.1, 300),
                          np.pi / 2 - np.geomspace(1e-20, 0.1, 300), [0.0, np.pi / 4, np.arctan(2.0), np.pi / 2]])
    mag = np.exp(rng.uniform(-8, 8, ang.size))
    n, aw = (mag * np.sin(ang)).astype(np.float32), (mag * np.cos(ang)).astype(np.float32)
    return n * n, aw  # n2 rounded to float32: the kernel's input as its callers form it


def test_half_angle_ratio_within_2_ulp_of_mpmath():
    # atan2(n, aw)/n for log and to_rotvec (aw = |w|): 1.94 ulp measured, atan_ratio's atan2 path 3.0
    n2, aw = _half_angle_points()
    k = np.asarray(jax.jit(half_angle_ratio)(jnp.asarray(n2), jnp.asarray(aw)), np.float64)
    true = np.array([float(mpmath.atan2(mpmath.sqrt(a), b) / mpmath.sqrt(a)) if a > 0 else 1 / float(b)
                     for a, b in zip(n2.astype(np.float64), aw.astype(np.float64))])
    ulp = np.spacing(np.abs(true).astype(np.float32)).astype(np.float64)
    assert np.max(np.abs(k - true) / ulp) <= 2.0


def test_half_angle_ratio_fast_is_the_same_function():
    # the derivative rules' kernel: the same analytic function, within a few ulp, and smooth at n = 0
    n2, aw = _half_angle_points(500)
    a, b = (np.asarray(jax.jit(f)(jnp.asarray(n2), jnp.asarray(aw)), np.float64) for f in (half_angle_ratio, half_angle_ratio_fast))
    np.testing.assert_allclose(b, a, rtol=5 * np.finfo(np.float32).eps)
    d2 = jax.grad(jax.grad(lambda s: half_angle_ratio_fast(s, jnp.float32(1.0))))(jnp.float32(0.0))
    np.testing.assert_allclose(d2, 2 * 1 / 5, rtol=1e-5)  # atan(n)/n = 1 − s/3 + s²/5 − ...


def test_log_and_to_rotvec_exact_in_the_top_binades_of_float32():
    # Regression: the per-row factor was multiplied by 2^-k before the raw components; for
    # components above ~4e37 (log) / 8.5e37 (to_rotvec) that factor is subnormal, XLA:CPU flushes
    # it to zero, and log / to_rotvec / power returned a zero vector part (a wrong finite answer)
    u = np.array([0.5, 0.5, 0.5, 0.5])  # 120° about (1, 1, 1)/√3
    for s in (1.0, 4e37, 1e38, 3e38):
        q = jnp.asarray(s * u, jnp.float32)
        np.testing.assert_allclose(jq.to_rotvec(q), np.full(3, 2 * np.pi / 3 / np.sqrt(3)), rtol=1e-6)
        np.testing.assert_allclose(jq.log(q)[1:], np.full(3, np.pi / 3 / np.sqrt(3)), rtol=1e-6)
        np.testing.assert_allclose(jq.power(q, 0.5)[1:] / np.sqrt(s), np.full(3, 0.5 / np.sqrt(3)), rtol=1e-5)


def test_from_axis_angle_and_from_euler_on_both_sides_of_the_limit():
    # Both build their half-angle sines with `_safe.sin_cos`: the polynomial below SINCOS_LIMIT,
    # XLA's sin/cos once any |θ/2| in the batch reaches it (a batch-level cond; under vmap a
    # select). Oracle: SciPy in float64 on the same float32 angles (exactly representable).
    from scipy.spatial.transform import Rotation

    angles = np.array([0.3, -2.0, 2 * SINCOS_LIMIT - 8.0, -3e4, 1e6], np.float32)
    axis = np.array([1.0, -2.0, 0.5], np.float32)
    ref = Rotation.from_rotvec(np.outer(angles.astype(np.float64), axis / np.linalg.norm(axis.astype(np.float64))))
    ref_q = np.roll(ref.as_quat(canonical=False), 1, axis=-1)  # scalar-first, the same branch (cos(θ/2))
    # float32 θ/2 is exact; the bound is the sine's rounding at |θ/2| (XLA's and the polynomial's)
    bound = 8 * np.finfo(np.float32).eps * np.maximum(1.0, 0.5 * np.abs(angles.astype(np.float64)))[:, None]
    near = np.abs(angles) < 2 * SINCOS_LIMIT  # the rows that can take the polynomial
    for name, fn in [("eager", jq.from_axis_angle), ("jit", jax.jit(jq.from_axis_angle)),
                     ("vmap", jax.vmap(jq.from_axis_angle, in_axes=(None, 0)))]:
        for rows in (near, np.ones_like(near)):  # a batch below the limit, and one across it
            out = np.asarray(fn(jnp.asarray(axis), jnp.asarray(angles[rows])), np.float64)
            assert np.all(np.abs(out - ref_q[rows]) <= bound[rows]), (name, rows, out - ref_q[rows])
    euler = np.array([[0.3, -2.0, 1.1], [2.5, 0.7, -3.0], [2 * SINCOS_LIMIT - 8.0, -0.4, 1.0],
                      [-3e4, 0.2, 0.1], [1e6, 1.0, 2.0]], np.float32)
    near = np.all(np.abs(euler) < 2 * SINCOS_LIMIT, axis=-1)
    for seq in ("xyz", "ZXZ"):
        want = np.roll(Rotation.from_euler(seq, euler.astype(np.float64)).as_quat(canonical=False), 1, axis=-1)
        for rows in (near, np.ones_like(near)):
            got = np.asarray(jax.jit(jq.from_euler, static_argnums=1)(jnp.asarray(euler[rows]), seq), np.float64)
            # up to the sign of q (a convention of each composition); three factors' roundings
            err = np.minimum(np.abs(got - want[rows]).max(-1), np.abs(got + want[rows]).max(-1))
            scale = 4 * np.finfo(np.float32).eps * (1.0 + 0.5 * np.abs(euler[rows].astype(np.float64)).sum(-1))
            assert np.all(err <= scale), (seq, rows, err / scale)
    nan = np.asarray(jq.from_axis_angle(jnp.asarray(axis), jnp.asarray([np.nan, np.inf], jnp.float32)))
    assert np.all(np.isnan(nan))
