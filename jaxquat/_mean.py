"""The weighted chordal (Markley) mean of orientations."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import ArrayLike

from ._algebra import Quat
from ._checks import check_nonnegative
from ._eig import top_eigh
from ._public import public
from ._safe import relative_weights, rescale
from ._shapes import as_floats, batch_shape, check_last


def _check_weights(q, weights=None):
    check_nonnegative("mean", "weights", weights)  # concrete weights; traced negative ones give NaN


@public(check=_check_weights, loop_emitters=True)  # the eigen-solver (see _compile)
def mean(q: ArrayLike, weights: ArrayLike | None = None) -> Quat:
    """Weighted chordal mean of orientations `q` `(..., M, 4)` along axis −2, shape `(..., 4)`.

    The unit quaternion maximising `Σ wᵢ ⟨q, qᵢ⟩²` — the top eigenvector of
    `A = Σ wᵢ qᵢ qᵢᵀ` (Markley et al. 2007), which minimises the weighted sum of squared
    chordal (Frobenius) distances between rotation matrices. Sign-invariant in every `qᵢ`,
    returned with `w ≥ 0`, and equal to SciPy's `Rotation.mean`. Its gradient uses only the top
    eigenpair (`jaxquat._eig`), so it is finite when the lower eigenvalues repeat; when the top
    eigenvalue itself repeats the mean is not unique (e.g. two rotations 180° apart).
    > F. L. Markley, Y. Cheng, J. L. Crassidis, Y. Oshman, "Averaging quaternions",
    > J. Guidance, Control, and Dynamics 30(4), 2007.

    Hostile input: any magnitude of `qᵢ` (rescaled by a power of two before squaring) and of
    the weights, up to the largest finite number (rescaled likewise); a
    zero-weight row is ignored exactly, even if it holds NaN, inf or zeros (padding); no weight
    at all (M = 0, or every weight 0) has no mean and gives NaN, as does a negative weight
    when traced (concrete negative weights are a `ValueError`); a zero or NaN `qᵢ` with
    positive weight gives NaN. float16/bfloat16 are averaged in float32 and rounded back.

    Args:
        q: `(..., M, 4)` orientations (need not be unit: `qᵢ/‖qᵢ‖` is used).
        weights: `(..., M)` non-negative weights; all ones when None.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> z = jnp.array([0.0, 0.0, 1.0])
        >>> qs = jnp.stack([jq.from_axis_angle(z, 0.2), -jq.from_axis_angle(z, 0.4)])
        >>> print(jq.angle(jq.mean(qs)))
        0.3
    """
    if weights is None:
        (q,) = as_floats(q)
        weights = jnp.ones_like(q[..., 0]) if q.ndim else q
    q, weights = as_floats(q, weights)
    check_last("mean", "q", q, 4)
    if q.ndim < 2:
        raise ValueError(f"jaxquat.mean: `q` must have shape (..., M, 4), got shape {tuple(q.shape)}.")
    batch = batch_shape("mean", q=q.shape[:-1], weights=weights.shape)
    check_nonnegative("mean", "weights", weights)
    q = jnp.broadcast_to(q, batch + (4,))
    weights = jnp.broadcast_to(weights, batch)
    work = jnp.float32 if jnp.finfo(q.dtype).bits < 32 else q.dtype  # half precision: sums in float32
    v = _top(q.astype(work), weights.astype(work)).astype(q.dtype)
    return v


def _top(q, weights):
    # Zero-weight rows are padding: replaced by a unit stand-in (0 · NaN would poison the sum, and
    # a zero row would normalise to NaN) with no derivative, so a padded set gives exactly the
    # dropped one's mean and gradients.
    drop = weights == 0
    q = jnp.where(drop[..., None], jnp.ones_like(q), q)
    weights = jnp.where(drop, 0.0, weights)
    # the mean is invariant to the weights' scale: float32 weights of 3e38 gave NaN (their sum
    # overflowed), and weights of 1e-37 a mean 0.32 rad off (the eigen-solver's products flushed)
    weights = relative_weights(weights)
    a = jnp.einsum("...m,...mi,...mj->...ij", weights, *(2 * (_unit(q),)))
    _, v, _ = top_eigh(a)
    v = jnp.where(v[..., :1] < 0, -v, v)
    # No weight (an empty set, all weights zero) or a negative weight: no mean, NaN (never identity).
    total = jnp.sum(weights, axis=-1)
    valid = (total > 0) & ~jnp.any(weights < 0, axis=-1)
    return jnp.where(valid[..., None], v, jnp.nan)


def _unit(q):
    """`q/‖q‖` at any magnitude: rescaled by a power of two first (`_safe.rescale`), so that
    squares neither overflow above ~1e19 nor underflow below ~1e-19 in float32. (`frexp` and
    `ldexp` did the same for the values, but the gradient through `ldexp` was 6 % off at
    ‖q‖ = 2^120 and 0 at 2^124 in float32; `rescale`'s scale is a constant for autodiff.)
    Neither `normalize` nor `C.unstack`/`C.stack` here: with either, a float32 gradient entry
    that nears the smallest normal number at ‖q‖ = 2^116 was flushed to 0 (a different order of
    the same products); this form keeps it
    (`test_mean_is_scale_invariant_over_the_whole_float32_range`)."""
    *scaled, _ = rescale(*(q[..., i] for i in range(4)))
    scaled = jnp.stack(scaled, axis=-1)
    return scaled / jnp.sqrt(jnp.sum(scaled * scaled, axis=-1, keepdims=True))
