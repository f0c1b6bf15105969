"""The result pytree of every fit."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int


class FitResult(eqx.Module):
    """What `jaxquat.fit.rotation` / `pose` / `trajectory` return (a pytree: works under jit/vmap).

    Attributes:
        quaternion: `(..., 4)` unit quaternion, canonical sign (`w ≥ 0`).
        translation: `(..., 3)`; zeros for `fit.rotation`.
        scale: `(...)`; ones unless `scale=True`.
        rms: `(...)` weighted root-mean-square residual `sqrt(Σ wᵢ ‖rᵢ‖² / Σ wᵢ)` of the plain
            (non-robust) residuals `rᵢ = s·rotate(q, sourceᵢ) + t − targetᵢ`.
        converged: `(...)` bool. Closed form: True unless an output is NaN. Iterative: the
            answer is finite and, for least squares, its Newton step is ≤ `atol` with a positive
            definite Hessian (collinear points: the same test with rotations about their line
            projected out, and no negative curvature; other data flagged `degenerate`: the
            solver met its test within `max_steps` and the Hessian has no negative curvature); for
            robust losses (solved in units of the points' extent, so at any coordinate scale),
            the solver reached its tolerance within `max_steps` or the answer is stationary,
            with no negative curvature and a cost not above the start's. **Gradients
            through an iterative fit are only correct when this is True** (implicit
            differentiation assumes the optimum; measured 17 % off after an unconverged 3-step
            solve).
        degenerate: `(...)` bool: the data do not determine the rotation (rotation: all weighted
            source vectors parallel or zero; pose: all weighted points on one line, or no weight).
            The other fields are still finite, but the rotation about the undetermined axis is
            arbitrary.
        steps: `(...)` solver steps taken (0 for the closed form; IRLS rounds for robust ones).
        covariance: `(..., p, p)` tangent-space covariance (rotation increment δ with
            `q = exp(δ/2) q̂`, then translation, then log-scale), `σ² (JᵀJ)⁻¹` from the
            Gauss–Newton normal matrix and the residual variance; symmetric positive
            semi-definite, NaN where `degenerate` or with no residual degree of freedom
            (3·#points ≤ p); None unless requested.
        residuals: `(..., M, 3)` per-point residual vectors; None unless requested.
        pose: `(..., 7)` the rigid pose `[quaternion, translation]` (a property, see below).
    """

    quaternion: Float[Array, "*batch 4"]
    translation: Float[Array, "*batch 3"]
    scale: Float[Array, "*batch"]
    rms: Float[Array, "*batch"]
    converged: Bool[Array, "*batch"]
    degenerate: Bool[Array, "*batch"]
    steps: Int[Array, "*batch"]
    covariance: Float[Array, "*batch p p"] | None = None
    residuals: Float[Array, "*batch m 3"] | None = None

    @property
    def pose(self) -> Float[Array, "*batch 7"]:
        """`(..., 7)` rigid pose `[w, x, y, z, tx, ty, tz]` of the fit, for `jaxquat.pose`.

        Rotation and translation only; a fitted scale stays in `scale`:
        `target ≈ jaxquat.pose.apply(result.pose[..., None, :], result.scale[..., None, None] * source)`.
        """
        return jnp.concatenate([self.quaternion, self.translation], axis=-1)
