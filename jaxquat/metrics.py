"""Trajectory metrics with evo's semantics: absolute and relative pose error, and their statistics.

Trajectories are `(..., N, 7)` poses `[w, x, y, z, tx, ty, tz]` (see `jaxquat.pose`), already
associated in time (pose `i` of `est` and of `ref` belong together); leading axes broadcast, so
many trajectories are scored in one call. Quaternions are normalised inside, as evo does for the
4-decimal quaternions of TUM files.

Definitions (evo's `evo_ape`, `evo_rpe --all_pairs`, delta in frames):
> https://github.com/MichaelGrupp/evo/blob/master/evo/core/metrics.py

* APE error pose `E_i = ref_i⁻¹ est_i` (evo computes `est_i⁻¹ ref_i`, its inverse: every
  relation below gives the same number for both);
* RPE error pose `E_ij = (ref_i⁻¹ ref_j)⁻¹ (est_i⁻¹ est_j)` for every `j = i + delta`;
* relations: `"translation"` the norm of the translation of `E` (for APE, `‖t_est − t_ref‖`),
  `"rotation_angle"` the rotation angle of `E` in `[0, π]`, `"full"` `‖E − I‖_F` of the 4×4
  matrix.

How they are computed, and why. `‖E − I‖_F² = ‖R_E − I‖_F² + ‖t_E‖²` and, for the rotation
between unit quaternions `a`, `b` with `d = a − b`, `s = a + b`: `‖R(a) − R(b)‖_F² =
8 sin²(θ/2) = 2 ‖d‖² ‖s‖²` and `θ = 4 atan2(min(‖d‖, ‖s‖), max(‖d‖, ‖s‖))`. Every error is thus
the norm of a vector built from *differences* of the inputs: the relative rotations and
translations of RPE are expanded bilinearly (`p* q − p'* q' = (p − p')* q + p'* (q − q')`), and the
normalised quaternions are differenced as `â − b̂ = (a − b)/‖a‖ + b (‖b‖ − ‖a‖)/(‖a‖‖b‖)`. Where
`est == ref` these vectors are exactly zero whatever the compiler does (products with an exact
zero stay zero under fused multiply-adds, which break grouping tricks that rely on identical
products cancelling). The norms are taken as `hypot` takes them, on the vector rescaled by a
power of two, and `stats`' rmse and std on the errors rescaled likewise: translations from 1e-30
to 1e35 in float32 give the right errors (their squares overflowed above 1.8e19, which gave inf,
and underflowed below 1e-19, which gave 0).

**Subgradient policy.** Translation, rotation angle and full error are norms, with a cone at a
perfect match; there the gradient is 0 (the minimal-norm subgradient), exactly, under `jit` too,
for `ape` without alignment and for `rpe`. With `align=...` the fitted transform is the identity
only up to rounding at `est == ref`, so the error there is ~1e-16 rather than 0 and its gradient
is the (finite, bounded) slope of the cone in some direction. `stats` uses a square root whose
derivative at 0 is 0, so `rmse` and `std` of all-zero errors have gradient 0.

Edge cases: wrong shapes, `N` mismatch, too few poses (APE: 1, aligned APE: 3, RPE: `delta + 1`),
a bad `delta`, `relation` or `align` raise `ValueError` naming the function. A degenerate
alignment (all estimated positions on one line: the rotation about it is undetermined; evo
refuses too) gives NaN errors, since it cannot raise under `jit`.
"""

from __future__ import annotations

import functools
import operator

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from . import fit as _fit
from . import pose as _pose
from ._algebra import conjugate, multiply, normalize, rotate
from ._safe import atan2_nonneg, power_of_two_scale, rescale, rescale_nonzero, safe_norm, sqrt0, unit_scale_at_zero
from ._shapes import as_floats, batch_shape

Poses = Float[Array, "*batch n 7"]
Errors = Float[Array, "*batch m"]

RELATIONS = ("translation", "rotation_angle", "full")
ALIGNMENTS = (None, "se3", "sim3")
STATISTICS = ("rmse", "mean", "median", "std", "min", "max", "sse")


# --- argument checks (trace time) -------------------------------------------------------------
def _check_choice(fn, name, value, choices):
    if not any(value is c or (isinstance(value, str) and value == c) for c in choices):
        raise ValueError(f"jaxquat.metrics.{fn}: `{name}` must be one of {choices}, got {value!r}.")


def _trajectories(fn, est, ref, min_poses):
    """Both trajectories as arrays of one float dtype, broadcast to one batch shape."""
    est, ref = as_floats(est, ref)
    for name, x in (("est", est), ("ref", ref)):
        if x.ndim < 2 or x.shape[-1] != 7:
            raise ValueError(
                f"jaxquat.metrics.{fn}: `{name}` must have shape (..., N, 7) "
                f"[w, x, y, z, tx, ty, tz], got shape {tuple(x.shape)}."
            )
    if est.shape[-2] != ref.shape[-2]:
        raise ValueError(
            f"jaxquat.metrics.{fn}: `est` and `ref` must have the same number of poses N "
            f"(axis -2; associate them first), got {est.shape[-2]} and {ref.shape[-2]}."
        )
    if est.shape[-2] < min_poses:
        raise ValueError(
            f"jaxquat.metrics.{fn}: needs at least {min_poses} poses, got N = {est.shape[-2]}."
        )
    batch = batch_shape(f"metrics.{fn}", est=est.shape[:-2], ref=ref.shape[:-2])
    shape = batch + est.shape[-2:]
    work = _work_dtype(est.dtype)
    return jnp.broadcast_to(est, shape).astype(work), jnp.broadcast_to(ref, shape).astype(work)


def _work_dtype(dtype):
    """float16/bfloat16 are computed in float32 (as `jaxquat.fit`) and the errors rounded back:
    their 3 significant digits cannot hold the differences and squares of poses."""
    return jnp.float32 if jnp.finfo(dtype).bits < 32 else dtype


# --- exact differences ------------------------------------------------------------------------
def _sumsq(x):
    return jnp.sum(x * x, axis=-1, keepdims=True)


def _unit_and_difference(a, b):
    """`(â, b̂, â − b̂)` for quaternions `(..., 4)`, the difference exactly 0 wherever `a == b`.

    `â − b̂ = (a − b)/‖a‖ + b (‖b‖ − ‖a‖)/(‖a‖‖b‖)` with `‖b‖ − ‖a‖ = (b − a)·(b + a)/(‖a‖ + ‖b‖)`:
    every term carries the factor `a − b`. (Differencing `â` and `b̂` directly leaves rounding
    wherever the two normalisations compile differently.)
    """
    a, b = _rescaled(a), _rescaled(b)  # exact powers of two: `a` and `2a` become bit-identical
    # `a` onto `b`'s hemisphere (the same rotation): `−b` becomes `b` bit for bit, so antipodal
    # partners are exact matches too. (Building `â + b̂` from `a + b` instead still rounds where
    # the two normalisations compile differently.) The sign is a constant for autodiff, and every
    # error below is even in `a`, so the choice at ⟨a, b⟩ = 0 is immaterial.
    a = jnp.where(jnp.sum(a * b, axis=-1, keepdims=True) < 0, -a, a)
    na, nb = jnp.sqrt(_sumsq(a)), jnp.sqrt(_sumsq(b))
    diff = a - b
    dnorm = -jnp.sum(diff * (a + b), axis=-1, keepdims=True) / (na + nb)
    return a / na, b / nb, diff / na + b * (dnorm / (na * nb))


def _rescaled(q):
    """`q · 2^-k` with its largest component in [1, 2) (`_safe.rescale`): squares cannot overflow."""
    *c, _ = rescale(*C.unstack(q))
    return C.stack(*c)


def _vec(v):
    """`[0, v]` for vectors `(..., 3)`."""
    return jnp.concatenate([jnp.zeros_like(v[..., :1]), v], axis=-1)


def _rotate_back_difference(p, q, e, v):
    """`R(p)ᵀ v − R(q)ᵀ v` with `e = p − q`, exactly 0 wherever `e == 0`.

    `R(x)ᵀ v = vec(x* [0, v] x)` is quadratic in `x`, so the difference is
    `vec(e* [0, v] p + q* [0, v] e)`.
    """
    v4 = _vec(v)
    full = multiply(conjugate(e), multiply(v4, p)) + multiply(conjugate(q), multiply(v4, e))
    return full[..., 1:]


# --- the relations ----------------------------------------------------------------------------
def _relation(relation, d, s, u):
    """The error from rotation pair differences `d = a − b`, sums `s = a + b` and translation `u`.

    `a`, `b` are the unit quaternions of the two rotations compared, `u` the translation error
    vector (its norm is the translation error).
    """
    if relation == "translation":
        return safe_norm(u)  # rescaled: ‖u‖² overflows float32 above 1.8e19 and underflows below 1e-19
    d2, s2 = _sumsq(d)[..., 0], _sumsq(s)[..., 0]
    if relation == "rotation_angle":
        # ‖d‖ < ‖s‖ ⇔ ⟨a, b⟩ > 0: the shorter of the two arcs is the one of the double cover.
        near, far = jnp.minimum(d2, s2), jnp.maximum(d2, s2)
        return 4.0 * atan2_nonneg(sqrt0(near), jnp.sqrt(far))
    return _full_error(2.0 * d2 * s2, C.unstack(u))  # "full": ‖R_E − I‖² + ‖t_E‖²


def _full_error(r2, u):
    """`sqrt(r2 + ‖u‖²)` for a rotation part `r2 ≤ 8` and translation components `u`, at any magnitude.

    As `hypot`: everything is scaled by the power of two `c` that brings `max(√r2, |uᵢ|)` to
    [1, 2) and the root multiplied back (`r2` as `(r2 c) c`, which cannot overflow). `√r2` only
    chooses `c` (a constant for autodiff), so no derivative of a square root at 0 is taken.
    """
    *cu, _, unscale, scale = rescale_nonzero(*u, jnp.sqrt(lax.stop_gradient(r2)))
    return sqrt0((r2 * scale) * scale + C.sumsq(*cu)) * unscale


@functools.partial(jax.jit, static_argnames=("relation",))
def _ape_errors(est, ref, relation):
    qe, te = est[..., :4], est[..., 4:]
    qr, tr = ref[..., :4], ref[..., 4:]
    a, b, d = _unit_and_difference(qe, qr)
    return _relation(relation, d, a + b, te - tr)


def _pairs(x, delta):
    """`(x_i, x_j)` for every pair `j = i + delta`, along the pose axis -2."""
    return x[..., :-delta, :], x[..., delta:, :]


@functools.partial(jax.jit, static_argnames=("delta", "relation"))
def _rpe_errors(est, ref, delta, relation):
    p, q, e = _unit_and_difference(est[..., :4], ref[..., :4])
    (pi, pj), (qi, qj), (ei, ej) = _pairs(p, delta), _pairs(q, delta), _pairs(e, delta)
    # Relative rotations p_i* p_j and q_i* q_j; their difference expanded so that it is exact:
    # p_i* p_j − q_i* q_j = (p_i − q_i)* p_j + q_i* (p_j − q_j).
    rel_p, rel_q = multiply(conjugate(pi), pj), multiply(conjugate(qi), qj)
    d = multiply(conjugate(ei), pj) + multiply(conjugate(qi), ej)
    # Relative translations R(p_i)ᵀ (t_j − t_i): positions differenced first, then rotated, which
    # keeps float32 accurate far from the origin (pose.compose(pose.inverse(P_i), P_j) would
    # subtract two rotated 500 m vectors). Their difference, exact at est == ref:
    # R(p_i)ᵀ s_e − R(q_i)ᵀ s_r = R(p_i)ᵀ (s_e − s_r) + (R(p_i)ᵀ − R(q_i)ᵀ) s_r.
    (tei, tej), (tri, trj) = _pairs(est[..., 4:], delta), _pairs(ref[..., 4:], delta)
    step_e, step_r = tej - tei, trj - tri
    u = rotate(conjugate(pi), step_e - step_r) + _rotate_back_difference(pi, qi, ei, step_r)
    # E_ij = [R(q_rel)ᵀ R(p_rel), R(q_rel)ᵀ u]: the outer rotation changes no norm.
    return _relation(relation, d, rel_p + rel_q, u)


# --- alignment ---------------------------------------------------------------------------------
def align_trajectory(est: ArrayLike, ref: ArrayLike, *, scale: bool = False):
    """Umeyama alignment of `est` onto `ref`, as evo's `-a` (`scale=False`) or `-as` (`True`).

    Fits `ref_pos ≈ s R est_pos + t` to the positions with `jaxquat.fit.pose` (Horn's closed
    form, the same optimum as Umeyama's SVD), then maps every estimated pose as evo does: the
    position is scaled first, then the rigid transform applied, `[R R_i, s R t_i + t]`.

    Args:
        est: `(..., N, 7)` estimated poses `[w, x, y, z, tx, ty, tz]`, N ≥ 3.
        ref: `(..., N, 7)` reference poses (broadcast against `est`).
        scale: also fit the scale `s` (Sim(3)); otherwise `s = 1` (SE(3)).

    Returns:
        `(aligned, fit)`: the aligned estimate `(..., N, 7)` (unit quaternions; NaN where the fit
        is degenerate, i.e. all estimated positions on one line) and the `jaxquat.fit.FitResult`
        (`quaternion`, `translation`, `scale`, `degenerate`, ...).

    Examples:
        >>> import jax, jax.numpy as jnp, jaxquat as jq
        >>> ref = jq.pose.random(jax.random.key(0), (10,))
        >>> q = jq.from_axis_angle([0.0, 0.0, 1.0], 0.5)
        >>> move = jq.pose.from_parts(q, jnp.array([1.0, 2.0, 3.0]))
        >>> aligned, fit = jq.metrics.align_trajectory(jq.pose.compose(move, ref), ref)
        >>> print(jnp.abs(aligned[:, 4:] - ref[:, 4:]).max() < 1e-5)
        True
    """
    dtype = as_floats(est, ref)[0].dtype
    est, ref = _trajectories("align_trajectory", est, ref, 3)
    aligned, result = _align(est, ref, bool(scale))
    return aligned.astype(dtype), result


@functools.partial(jax.jit, static_argnames=("scale",))
def _align(est, ref, scale):
    result = _fit.pose(est[..., 4:], ref[..., 4:], scale=scale)
    q, t = normalize(est[..., :4]), est[..., 4:]
    scaled = _pose.from_parts(q, result.scale[..., None, None] * t)
    aligned = _pose.compose(result.pose[..., None, :], scaled)
    return jnp.where(result.degenerate[..., None, None], jnp.nan, aligned), result


# --- public metrics ----------------------------------------------------------------------------
def ape(
    est: ArrayLike, ref: ArrayLike, *, align: str | None = None, relation: str = "translation"
) -> Errors:
    """Absolute pose error per pose, `(..., N)`, with evo's semantics (`evo_ape`).

    The error pose is `E_i = ref_i⁻¹ est_i` (after aligning `est` if asked); the error is
    `‖t_est − t_ref‖` (`"translation"`, in the units of the positions), the rotation angle of `E_i`
    in `[0, π]` (`"rotation_angle"`, radians) or `‖E_i − I‖_F` of the 4×4 matrix (`"full"`).

    Args:
        est: `(..., N, 7)` estimated poses `[w, x, y, z, tx, ty, tz]` (quaternions normalised
            inside), associated with `ref` pose by pose.
        ref: `(..., N, 7)` reference (ground-truth) poses; leading axes broadcast with `est`.
        align: `None`, `"se3"` (Umeyama without scale, evo's `-a`) or `"sim3"` (with scale, evo's
            `-as`): see `align_trajectory`. Needs N ≥ 3.
        relation: `"translation"`, `"rotation_angle"` or `"full"`.

    Returns:
        `(..., N)` errors, differentiable in `est` (and `ref`); gradient 0 at `est == ref` (see the
        module's subgradient policy).

    Raises:
        ValueError: wrong shapes, N mismatch, N = 0 (N < 3 with `align`), unknown `align` or
            `relation`.

    Examples:
        >>> import jax, jax.numpy as jnp, jaxquat as jq
        >>> ref = jq.pose.random(jax.random.key(0), (100,))
        >>> est = ref.at[:, 4:].add(jnp.array([0.03, 0.0, -0.04]))  # every position 5 cm off
        >>> print(jq.metrics.ape(est, ref)[:3].round(4))
        [0.05 0.05 0.05]
        >>> print(jq.metrics.stats(jq.metrics.ape(est, ref, align="se3"))["rmse"] < 1e-5)  # a shift
        True
    """
    _check_choice("ape", "align", align, ALIGNMENTS)
    _check_choice("ape", "relation", relation, RELATIONS)
    dtype = as_floats(est, ref)[0].dtype
    est, ref = _trajectories("ape", est, ref, 1 if align is None else 3)
    if align is not None:
        est, _ = _align(est, ref, align == "sim3")
    return _ape_errors(est, ref, relation).astype(dtype)


def rpe(est: ArrayLike, ref: ArrayLike, *, delta: int = 1, relation: str = "translation") -> Errors:
    """Relative pose error of all pairs `delta` frames apart, `(..., N − delta)` (evo_rpe).

    For every `j = i + delta` the error pose is `E_ij = (ref_i⁻¹ ref_j)⁻¹ (est_i⁻¹ est_j)`, and the
    error its translation norm (`"translation"`), rotation angle (`"rotation_angle"`, radians) or
    `‖E_ij − I‖_F` (`"full"`). Entry `k` belongs to the pair `(k, k + delta)`. Invariant to a rigid
    transform of either whole trajectory, so no alignment is needed (for a scale correction,
    score `align_trajectory(est, ref, scale=True)[0]`).

    Args:
        est: `(..., N, 7)` estimated poses (quaternions normalised inside).
        ref: `(..., N, 7)` reference poses; leading axes broadcast with `est`.
        delta: the frame distance of the pairs, a Python int with `1 ≤ delta < N`.
        relation: `"translation"`, `"rotation_angle"` or `"full"`.

    Returns:
        `(..., N − delta)` errors, differentiable; gradient exactly 0 at `est == ref`.

    Raises:
        ValueError: wrong shapes, N mismatch, `delta` not an int in `[1, N)`, unknown `relation`.

    Examples:
        >>> import jax, jax.numpy as jnp, jaxquat as jq
        >>> ref = jq.pose.random(jax.random.key(0), (100,))
        >>> est = ref.at[:, 4:].add(jnp.array([0.03, 0.0, -0.04]))  # a constant offset: no drift
        >>> print(jq.metrics.rpe(est, ref, delta=5).max() < 1e-5)
        True
    """
    _check_choice("rpe", "relation", relation, RELATIONS)
    if isinstance(delta, bool) or not isinstance(delta, int):
        try:
            delta_int = operator.index(delta)
        except TypeError:
            raise ValueError(
                f"jaxquat.metrics.rpe: `delta` must be a Python int (frames), got {delta!r}."
            ) from None
        delta = delta_int
    if delta < 1:
        raise ValueError(f"jaxquat.metrics.rpe: `delta` must be ≥ 1, got {delta}.")
    dtype = as_floats(est, ref)[0].dtype
    est, ref = _trajectories("rpe", est, ref, 2)
    if delta >= est.shape[-2]:
        raise ValueError(
            f"jaxquat.metrics.rpe: `delta` = {delta} must be less than the number of poses "
            f"N = {est.shape[-2]} (no pair is {delta} frames apart)."
        )
    return _rpe_errors(est, ref, delta, relation).astype(dtype)


def stats(errors: ArrayLike) -> dict[str, Float[Array, "*batch"]]:
    """evo's statistics along the last axis: `rmse`, `mean`, `median`, `std`, `min`, `max`, `sse`.

    `rmse = sqrt(mean(e²))`, `sse = Σ e²`, `std` the population standard deviation (ddof 0, as
    NumPy's and evo's), `median` NumPy's (the mean of the two middle values for even counts).
    Differentiable; the square roots have derivative 0 at 0, so all-zero errors give finite
    (zero) gradients.

    Args:
        errors: `(..., M)` errors, M ≥ 1 (e.g. from `ape` or `rpe`).

    Returns:
        A dict of `(...)` arrays, keys in the order above.

    Raises:
        ValueError: a scalar or an empty last axis.

    Examples:
        >>> import jaxquat as jq
        >>> s = jq.metrics.stats([3.0, 4.0])
        >>> print(s["rmse"] ** 2, s["mean"], s["std"], s["sse"])
        12.5 3.5 0.5 25.0
    """
    (e,) = as_floats(errors)
    if e.ndim < 1 or e.shape[-1] == 0:
        raise ValueError(
            "jaxquat.metrics.stats: `errors` must have shape (..., M) with M ≥ 1, "
            f"got shape {tuple(e.shape)}."
        )
    out = _stats(e.astype(_work_dtype(e.dtype)))  # a jitted dict comes back with sorted keys
    return {k: out[k].astype(e.dtype) for k in STATISTICS}  # evo's order


@jax.jit
def _stats(e):
    sq = e * e
    mean = jnp.mean(e, axis=-1)
    centred = e - mean[..., None]
    # the roots of mean squares are taken on errors scaled by the power of two that brings
    # max |e| to [1, 2) (as `hypot`): e² of 1e20 overflows float32, and of 1e-20 underflows to 0
    scale, unscale = unit_scale_at_zero(*power_of_two_scale(jnp.max(jnp.abs(e), axis=-1, keepdims=True)))

    def rms(x):
        return sqrt0(jnp.mean(jnp.square(x * scale), axis=-1)) * unscale[..., 0]

    return {
        "rmse": rms(e),
        "mean": mean,
        "median": jnp.median(e, axis=-1),
        "std": rms(centred),
        "min": jnp.min(e, axis=-1),
        "max": jnp.max(e, axis=-1),
        "sse": jnp.sum(sq, axis=-1),
    }
