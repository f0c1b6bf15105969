"""Continuous rotation representations for learning: 6D (Gram–Schmidt) and 9D (SVD projection).

A network cannot output a unit quaternion continuously (S³ → SO(3) is a double cover, and any
4-number output needs a sign choice somewhere), nor Euler angles or rotation vectors without a
discontinuity. Zhou et al. (2019) show that 6 or more numbers can: two columns of the matrix
orthonormalised by Gram–Schmidt (6D), or the nearest rotation to an arbitrary 3×3 matrix (9D,
Levinson et al. 2020).
> Y. Zhou, C. Barnes, J. Lu, J. Yang, H. Li, "On the continuity of rotation representations in
> neural networks", CVPR 2019. J. Levinson et al., "An analysis of SVD for deep rotation
> estimation", NeurIPS 2020.

Conventions. The 6D vector is the *first two columns* `[R[:, 0], R[:, 1]]` concatenated (Zhou et
al.; PyTorch3D uses the first two rows, i.e. the representation of `Rᵀ`). The 9D vector is the
matrix flattened row-major, `m.reshape(..., 9)`.

The 9D projection maximises `tr(Rᵀ M)` over rotations. jaxquat solves it as Horn's quaternion
eigenproblem of `Mᵀ` rather than by SVD: the answer is the same `U diag(1, 1, det UVᵀ) Vᵀ`, but
the derivative goes through the top eigenpair only (`jaxquat._eig`), so it is finite and exact
at repeated singular values (`M = I`, `M = 2I`, …), where autodiff through `svd` is NaN. The
top eigenvalue repeats only where the nearest rotation is not unique (the two smallest singular
values of `M` sum to 0 with `det M ≤ 0`, e.g. `M = diag(1, 1, −1)`); the derivative is 0 there.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._algebra import Quat
from ._matrix import Matrix, _shepperd, nearest_quaternion, to_matrix
from ._public import public
from ._safe import rescale
from ._shapes import in_float32_if_half, prepare, quats

Vec6 = Float[Array, "*batch 6"]
Vec9 = Float[Array, "*batch 9"]


def _rescaled(v):
    *c, _ = rescale(*C.unstack(v))
    return C.stack(*c)


def _unit(v):
    """`v / ‖v‖` at any magnitude (rescaled by a power of two before squaring)."""
    *c, _ = rescale(*C.unstack(v))
    n = jnp.sqrt(C.sumsq(*c))
    return C.stack(*(ci / n for ci in c))


@public()
def matrix_from_6d(x: ArrayLike) -> Matrix:
    """Rotation matrix `(..., 3, 3)` from a 6D vector `[a₁, a₂]` by Gram–Schmidt.

    `b₁ = a₁/‖a₁‖`, `b₂ = (a₂ − (b₁·a₂) b₁)/‖…‖`, `b₃ = b₁ × b₂`; the columns of the result are
    `b₁, b₂, b₃`. Smooth wherever `a₁ ≠ 0` and `a₂ ∦ a₁`; a zero or parallel pair has no
    rotation and gives NaN (policy, as `normalize` of zero), as do NaN and inf entries.
    Invariant to the scale of `a₁` and of `a₂` at any magnitude.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.matrix_from_6d([2.0, 0.0, 0.0, 1.0, 3.0, 0.0]))
        [[1. 0. 0.]
         [0. 1. 0.]
         [0. 0. 1.]]
    """
    x = prepare("matrix_from_6d", x=(x, 6))
    a1, a2 = x[..., :3], _rescaled(x[..., 3:])  # a2 at unit scale: its residual after the
    b1 = _unit(a1)  # projection onto b1 must not fall below the smallest normal number
    b2 = _unit(a2 - jnp.sum(b1 * a2, axis=-1, keepdims=True) * b1)
    b3 = jnp.cross(b1, b2)
    return jnp.stack([b1, b2, b3], axis=-1)


@public()
def matrix_to_6d(m: ArrayLike) -> Vec6:
    """The 6D vector `[R[:, 0], R[:, 1]]` of a rotation matrix, shape `(..., 6)`.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> print(jq.matrix_to_6d(jnp.eye(3)))
        [1. 0. 0. 0. 1. 0.]
    """
    m = prepare("matrix_to_6d", m=(m, (3, 3)))
    return jnp.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


@public()
def from_6d(x: ArrayLike) -> Quat:
    """Unit quaternion (`w ≥ 0`) of the 6D representation: `from_matrix(matrix_from_6d(x))`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.from_6d([0.0, 1.0, 0.0, -1.0, 0.0, 0.0]).round(6))  # 90° about z
        [0.707107 0.       0.       0.707107]
    """
    x = prepare("from_6d", x=(x, 6))
    # a rotation by construction: no projection needed
    return in_float32_if_half(lambda x: _shepperd(matrix_from_6d(x)), x)


@public()
def to_6d(q: ArrayLike) -> Vec6:
    """6D representation `[R[:, 0], R[:, 1]]` of a quaternion, shape `(..., 6)`; `from_6d` inverts it.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.to_6d(jq.identity()))
        [1. 0. 0. 0. 1. 0.]
    """
    return matrix_to_6d(to_matrix(quats("to_6d", q=q)))


@public(loop_emitters=True)  # the eigen-solver (see _compile)
def from_9d(x: ArrayLike) -> Quat:
    """Unit quaternion (`w ≥ 0`) of the rotation nearest to `M = x.reshape(..., 3, 3)`.

    "Nearest" in the Frobenius norm, `argmin_R ‖R − M‖_F` over SO(3) (the special orthogonal
    Procrustes solution `U diag(1, 1, det UVᵀ) Vᵀ` of `M = U Σ Vᵀ`), computed as the top
    eigenvector of Horn's 4×4 matrix of `Mᵀ`: finite, exact gradients at repeated singular
    values (see the module docstring). Invariant to a positive scale of `M`, at any magnitude.

    Args:
        x: `(..., 9)`, a 3×3 matrix flattened row-major (a network output, typically).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> print(jq.from_9d(2.0 * jnp.eye(3).reshape(9)))
        [1. 0. 0. 0.]
    """
    x = prepare("from_9d", x=(x, 9))
    return in_float32_if_half(lambda x: nearest_quaternion(x.reshape(x.shape[:-1] + (3, 3))), x)


@public(loop_emitters=True)
def matrix_from_9d(x: ArrayLike) -> Matrix:
    """The rotation matrix nearest to `x.reshape(..., 3, 3)`, shape `(..., 3, 3)` (see `from_9d`).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> m = jnp.array([[1.0, 0.1, 0.0], [-0.1, 1.0, 0.0], [0.0, 0.0, 1.2]])
        >>> r = jq.matrix_from_9d(m.reshape(9))
        >>> print(jnp.abs(r @ r.T - jnp.eye(3)).max() < 1e-6)
        True
    """
    x = prepare("matrix_from_9d", x=(x, 9))
    return to_matrix(nearest_quaternion(x.reshape(x.shape[:-1] + (3, 3))))


@public()
def to_9d(q: ArrayLike) -> Vec9:
    """The 9D representation of a quaternion: its rotation matrix flattened row-major, `(..., 9)`.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.to_9d(jq.identity()))
        [1. 0. 0. 0. 1. 0. 0. 0. 1.]
    """
    m = to_matrix(quats("to_9d", q=q))
    return m.reshape(m.shape[:-2] + (9,))
