"""Keyframe interpolation of orientations: piecewise slerp, squad (C¹), natural cubic (C²)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.lax.linalg import tridiagonal_solve
from jax.sharding import PartitionSpec as P
from jaxtyping import Array, ArrayLike, Float

from ._algebra import Quat, conjugate, multiply, normalize
from ._checks import check_increasing, increasing
from ._explog import exp, log
from ._public import public
from ._shapes import as_floats, check_last
from ._sharding import batch_parallel, explicit_spec
from ._slerp import slerp

METHODS = ("slerp", "squad", "spline")


def _inputs(times, quats, query, method, outside, fn="interpolate"):
    if method not in METHODS:
        raise ValueError(f"jaxquat.{fn}: method must be one of {METHODS}, got {method!r}.")
    if outside not in ("clamp", "extrapolate"):
        raise ValueError(f"jaxquat.{fn}: outside must be 'clamp' or 'extrapolate', got {outside!r}.")
    times, quats, query = as_floats(times, quats, query)
    check_last(fn, "quats", quats, 4)
    if times.ndim != 1 or times.shape[0] < 2 or quats.ndim < 2 or quats.shape[-2] != times.shape[0]:
        raise ValueError(
            f"jaxquat.{fn}: need `times` (K,) with K >= 2 and `quats` (..., K, 4); "
            f"got times {tuple(times.shape)} and quats {tuple(quats.shape)}."
        )
    check_increasing(fn, "times", times)  # concrete times; traced ones give NaN (see _interpolate)
    return times, quats, query


def _same_hemisphere(quats):
    """Flip keyframes so that consecutive ones have a non-negative dot product (shortest arcs)."""
    d = jnp.sum(quats[..., 1:, :] * quats[..., :-1, :], axis=-1)
    signs = jnp.where(d < 0, -1.0, 1.0).astype(quats.dtype)
    signs = jnp.concatenate([jnp.ones_like(signs[..., :1]), jnp.cumprod(signs, axis=-1)], axis=-1)
    return quats * signs[..., None]


def _segments(times, query, outside):
    """Segment index `i` (query in [t_i, t_{i+1}]), local parameter `u` and segment length."""
    k = times.shape[0]
    i = jnp.clip(jnp.searchsorted(times, query, side="right") - 1, 0, k - 2)
    h = times[i + 1] - times[i]
    u = (query - times[i]) / h
    if outside == "clamp":
        u = jnp.clip(u, 0.0, 1.0)
    return i, u, h


def _take(quats, i):
    """quats[..., i, :] for an index array i of any shape: (...) + i.shape + (4,)."""
    return jnp.take(quats, i, axis=-2)


def _squad_controls(q):
    """Shoemake's inner quadrangle points s_i = q_i exp(−(log(q_i* q_{i+1}) + log(q_i* q_{i−1}))/4)."""
    qc = conjugate(q[..., 1:-1, :])
    inner = log(multiply(qc, q[..., 2:, :])) + log(multiply(qc, q[..., :-2, :]))
    s = multiply(q[..., 1:-1, :], exp(-0.25 * inner))
    return jnp.concatenate([q[..., :1, :], s, q[..., -1:, :]], axis=-2)


def _spline_second_derivatives(times, q):
    """Natural cubic spline through the keyframe components: second derivatives (..., K, 4).

    K = 2 has no interior knot: the natural spline is the straight line (all zero). Half
    precision solves in float32 (the tridiagonal solve has no float16 kernel, and its pivots
    lose every digit there) and rounds the result back.
    """
    if times.shape[0] == 2:
        return jnp.zeros_like(q)
    if jnp.finfo(q.dtype).bits < 32:
        return _spline_second_derivatives(times.astype(jnp.float32), q.astype(jnp.float32)).astype(q.dtype)
    h = jnp.diff(times)
    slopes = jnp.diff(q, axis=-2) / h.reshape((1,) * (q.ndim - 2) + (-1, 1))
    rhs = 6.0 * (slopes[..., 1:, :] - slopes[..., :-1, :])  # (..., K-2, 4)
    d = 2.0 * (h[:-1] + h[1:])
    dl = jnp.concatenate([jnp.zeros_like(h[:1]), h[1:-1]])
    du = jnp.concatenate([h[1:-1], jnp.zeros_like(h[:1])])
    # The batch stays a batch axis of the solve (not folded into right-hand-side columns), so a
    # sharded batch of trajectories is solved where it lies.
    diagonals = (jnp.broadcast_to(x, rhs.shape[:-1]) for x in (dl, d, du))
    m = tridiagonal_solve(*diagonals, rhs)
    zero = jnp.zeros_like(m[..., :1, :])
    return jnp.concatenate([zero, m, zero], axis=-2)


def _spline_eval(q, m, i, u, h):
    a, b = _take(q, i), _take(q, i + 1)
    ma, mb = _take(m, i), _take(m, i + 1)
    u, h = (jnp.broadcast_to(x, a.shape[:-1])[..., None] for x in (u, h))
    v = 1.0 - u
    c = v * a + u * b + (h * h / 6.0) * ((v**3 - v) * ma + (u**3 - u) * mb)
    return c / jnp.sqrt(jnp.sum(c * c, axis=-1, keepdims=True))


def _times_check(fn):
    """Concrete key times are checked before tracing; traced ones give NaN (see `_interpolate`)."""
    return lambda times, *args, **kwargs: check_increasing(fn, "times", times)


@public(static=("method", "outside"), check=_times_check("interpolate"))
def interpolate(
    times: ArrayLike,
    quats: ArrayLike,
    query: ArrayLike,
    *,
    method: str = "slerp",
    outside: str = "clamp",
) -> Quat:
    """Orientation at each `query` time from keyframes `quats` at increasing `times`.

    The methods:

    * `"slerp"`: piecewise slerp between neighbouring keyframes (continuous, C⁰; equal to
      SciPy's `Slerp`).
    * `"squad"`: Shoemake's spherical quadrangle interpolation, C¹ for evenly spaced keys:
      `slerp(slerp(qᵢ, qᵢ₊₁, u), slerp(sᵢ, sᵢ₊₁, u), 2u(1 − u))` with
      `sᵢ = qᵢ exp(−(log(qᵢ*qᵢ₊₁) + log(qᵢ*qᵢ₋₁))/4)`.
    * `"spline"`: C² interpolating spline: a natural cubic spline (zero second derivative at
      the ends) through the sign-aligned keyframe quaternions in R⁴, projected to the unit
      sphere, `q(t) = c(t)/‖c(t)‖`. Projection is smooth, so orientation, angular velocity
      and angular acceleration are continuous. (SciPy's `RotationSpline` splines rotation
      vectors instead; on dense data both agree closely, see the README.)

    Keyframes are first normalised and made sign-consistent (each on the hemisphere of its
    predecessor), so `c·q` (c > 0) and `−q` keys give the same curve as `q`.
    `u = (query − tᵢ)/(tᵢ₊₁ − tᵢ)` within segment i.

    Hostile input: key times that are not strictly increasing (repeated, unsorted or NaN) are a
    `ValueError` when concrete, and give NaN everywhere when traced (never an orientation from
    the wrong segment). A zero or NaN key gives NaN wherever it is used (its two segments for
    slerp, four for squad, the whole curve for the spline). float16/bfloat16 splines solve
    their tridiagonal system in float32.

    Args:
        times: `(K,)` strictly increasing key times, K ≥ 2 (K = 2 for every method).
        quats: `(..., K, 4)` keyframes, any non-zero norm; leading axes are independent trajectories.
        query: query times, any shape `Q`.
        method: `"slerp"`, `"squad"` or `"spline"`.
        outside: `"clamp"` (default) holds the first/last keyframe for queries before/after the
            key range; `"extrapolate"` continues the first/last segment's motion.

    Returns:
        `(..., *Q, 4)` orientations. Differentiable in `quats`, `times` and `query`
        (jit/vmap/grad; the segment lookup is piecewise constant, as it must be).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> z = jnp.array([0.0, 0.0, 1.0])
        >>> keys = jq.from_axis_angle(z, jnp.array([0.0, 1.0, 3.0]))
        >>> q = jq.interpolate(jnp.array([0.0, 1.0, 2.0]), keys, jnp.array([0.5, 1.5]))
        >>> print(jq.angle(q))
        [0.5 2. ]
    """
    times, quats, query = _inputs(times, quats, query, method, outside)
    core = functools.partial(_interpolate, method=method, outside=outside)
    lead_keys, lead_query = explicit_spec(quats, quats.ndim - 2), explicit_spec(query, query.ndim)
    if lead_keys and lead_query:
        raise ValueError(
            "jaxquat.interpolate: the output is every trajectory at every query time, so shard either "
            f"the trajectories (`quats` batch axes) or the queries, not both (got {lead_keys} and {lead_query})."
        )
    if lead_keys or lead_query:  # the keyframe lookup is a gather, which Explicit axes reject
        out = (lead_keys or (None,) * (quats.ndim - 2)) + (lead_query or (None,) * query.ndim) + (None,)
        core = batch_parallel(core, out_spec=P(*out))
    return core(times, quats, query)


def _interpolate(times, quats, query, *, method, outside):
    out = _curve(times, quats, query, method=method, outside=outside)
    # Unsorted (or NaN) key times have no meaning: concrete ones raised in `_inputs`; traced ones
    # give NaN everywhere, never a finite orientation from the wrong segment.
    return jnp.where(increasing(times), out, jnp.nan)


def _curve(times, quats, query, *, method, outside):
    # Keys are orientations: normalised first, so every method (squad's controls and the spline
    # through R⁴ included) gives the same curve for `c·q` as for `q`; a zero key becomes NaN.
    quats = _same_hemisphere(normalize(quats))
    i, u, h = _segments(times, query, outside)
    if method == "spline":
        return _spline_eval(quats, _spline_second_derivatives(times, quats), i, u, h)
    a, b = _take(quats, i), _take(quats, i + 1)
    if method == "slerp":
        return slerp(a, b, u)
    s = _squad_controls(quats)
    return slerp(slerp(a, b, u), slerp(_take(s, i), _take(s, i + 1), u), 2.0 * u * (1.0 - u))


def _time_derivative(fn, query):
    """d fn(query) / d query, elementwise (each output depends on its own query only)."""
    return jax.jvp(fn, (query,), (jnp.ones_like(query),))


@public(static=("method", "outside"), check=_times_check("angular_velocity"))
def angular_velocity(times: ArrayLike, quats: ArrayLike, query: ArrayLike, *, method: str = "slerp",
                     outside: str = "clamp") -> Float[Array, "*batch 3"]:
    """Angular velocity `ω` (rad per time unit, fixed/space frame) of `interpolate(...)` at `query`.

    `ω = 2 vec(q̇ q*)`, so that `q̇ = ½ [0, ω] q`; computed exactly by forward-mode autodiff of
    the interpolant in the query time. Shape `(..., *Q, 3)`. Body-frame: `rotate(conjugate(q), ω)`.
    Key times and keys as in `interpolate` (unsorted times: `ValueError`, or NaN when traced).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> keys = jq.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 0.5]))
        >>> print(jq.angular_velocity(jnp.array([0.0, 1.0]), keys, jnp.array([0.3])))
        [[0.  0.  0.5]]
    """
    times, quats, query = _inputs(times, quats, query, method, outside, fn="angular_velocity")

    def curve(t):
        return interpolate(times, quats, t, method=method, outside=outside)

    q, dq = _time_derivative(curve, query)
    return 2.0 * multiply(dq, conjugate(q))[..., 1:]


@public(static=("method", "outside"), check=_times_check("angular_acceleration"))
def angular_acceleration(times: ArrayLike, quats: ArrayLike, query: ArrayLike, *, method: str = "spline",
                         outside: str = "clamp") -> Float[Array, "*batch 3"]:
    """Angular acceleration `dω/dt` of `interpolate(...)` at `query`, shape `(..., *Q, 3)`.

    Continuous for `method="spline"` (C²); piecewise for the others. Key times and keys as in
    `interpolate` (unsorted times: `ValueError`, or NaN when traced).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> keys = jq.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 0.5, 1.0]))
        >>> alpha = jq.angular_acceleration(jnp.arange(3.0), keys, jnp.array([0.7]))
        >>> print(alpha.shape, bool(jnp.abs(alpha).max() < 0.02))  # uniform turn: nearly 0
        (1, 3) True
    """
    times, quats, query = _inputs(times, quats, query, method, outside, fn="angular_acceleration")

    def omega(t):
        return angular_velocity(times, quats, t, method=method, outside=outside)

    return _time_derivative(omega, query)[1]
