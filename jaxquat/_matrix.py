"""Rotation matrices <-> quaternions."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._algebra import Quat
from ._eig import top_eigh
from ._procrustes import horn_matrix
from ._public import public
from ._safe import power_of_two_scale, rescale_split
from ._shapes import prepare, quats

Matrix = Float[Array, "*batch 3 3"]


@public()
def to_matrix(q: ArrayLike) -> Matrix:
    """3×3 rotation matrix `R` with `R v = rotate(q, v)`, shape `(..., 3, 3)`.

    `R = I + 2w [u]× + 2 [u]×²` for unit `q = [w, u]`; computed with `2/‖q‖²` in place of 2,
    so a non-unit (non-zero) `q` of any magnitude gives the matrix of `normalize(q)` (it is
    rescaled by a power of two before squaring). Zero, NaN or inf input gives NaN.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> print(jq.to_matrix(jq.from_axis_angle([0.0, 0.0, 1.0], jnp.pi / 2)).round(6) + 0.0)
        [[ 0. -1.  0.]
         [ 1.  0.  0.]
         [ 0.  0.  1.]]
    """
    return _to_matrix(quats("to_matrix", q=q))


def _matrix_of(c, for_norm=None):
    return jnp.stack([C.stack(*r) for r in C.matrix_entries(*c, for_norm=for_norm)], axis=-2)


@jax.custom_jvp
def _to_matrix(q):
    c, for_norm, _, _ = rescale_split(*C.unstack(q))  # one fused loop (see rescale_split)
    return _matrix_of(c, for_norm)


@_to_matrix.defjvp
def _to_matrix_jvp(primals, tangents):
    # dR = [ω]× R, with ω the spatial angular velocity of q/‖q‖ along dq (as rotate's rule);
    # autodiff through the kernel ran the gradient ~4x its forward
    (q,), (dq,) = primals, tangents
    (w, *u), for_norm, _, scale = rescale_split(*C.unstack(q))
    s = 2.0 / C.sumsq(*for_norm)
    dw, *du = (c * scale for c in C.tangent_components(dq))
    omega = C.angular_velocity(w, u, dw, du, s)
    rows = C.matrix_entries(w, *u, for_norm=for_norm)
    columns = [C.cross(omega, [rows[i][j] for i in range(3)]) for j in range(3)]
    return _to_matrix(q), jnp.stack([C.stack(*(columns[j][i] for j in range(3))) for i in range(3)], axis=-2)


def _entries(m):
    return [[m[..., i, j] for j in range(3)] for i in range(3)]


def _shepperd(m, scale=None):
    """Shepperd's quaternion of a rotation matrix, canonical (`w ≥ 0`); see `from_matrix`.

    The candidate is chosen by Day's three comparisons of diagonal entries (as jaxlie does): of
    the four diagonal terms `4 q_k²` (summing to 4) it picks the larger of a pair whose sum is at
    least 2, so the one normalised is ≥ 1. The candidates are built and selected as `(..., 4)`
    rows (measured ~4× faster than selecting component tuples in the output, whose per-row scale
    XLA:CPU recomputed in each output component) and multiplied by `scale` (`_shepperd_scale`,
    or a flagged copy of it from `from_matrix`).
    > M. Day, "Converting a rotation matrix to a quaternion", Insomniac Games, 2015.
    """
    cand, (xy, x_first, wz) = _shepperd_candidates(m)
    rows = [jnp.stack(c, axis=-1) for c in cand]
    q = jnp.where(xy[..., None], jnp.where(x_first[..., None], rows[1], rows[2]),
                  jnp.where(wz[..., None], rows[3], rows[0]))
    return q * (_shepperd_scale(m) if scale is None else scale)[..., None]


def _shepperd_candidates(m):
    """Shepperd's four candidates `4 q_k q` as component tuples, and Day's choice among them."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = _entries(m)
    sx, sy, sz = m21 - m12, m02 - m20, m10 - m01  # 4w (x, y, z)
    pxy, pxz, pyz = m01 + m10, m02 + m20, m12 + m21  # 4xy, 4xz, 4yz
    cand = (
        (1.0 + m00 + m11 + m22, sx, sy, sz),  # 4w q
        (sx, 1.0 + m00 - m11 - m22, pxy, pxz),  # 4x q
        (sy, pxy, 1.0 - m00 + m11 - m22, pyz),  # 4y q
        (sz, pxz, pyz, 1.0 - m00 - m11 + m22),  # 4z q
    )
    # m22 < 0: x² + y² ≥ w² + z², then the larger of x², y² (m00 > m11); else of w², z²
    return cand, (m22 < 0, m00 > m11, m00 < -m11)


def _shepperd_scale(m, flag=None):
    """Per matrix: `±1/‖c‖` normalising Shepperd's chosen candidate `c`, signed so that `w ≥ 0`.

    NaN where `flag` (if given) is False. The chosen candidate's components are selected one by
    one for this per-row sum (a sum over the stacked `(..., 4)` row made XLA:CPU materialise all
    four candidate rows); the output fusion selects the row again and multiplies by this scale.
    """
    cand, (xy, x_first, wz) = _shepperd_candidates(m)
    c = [jnp.where(xy, jnp.where(x_first, c1, c2), jnp.where(wz, c3, c0)) for c0, c1, c2, c3 in zip(*cand)]
    sign = jnp.where(c[0] < 0, -1.0, 1.0).astype(m.dtype)
    if flag is not None:  # NaN where not a rotation, folded in before the divide (so this stays one fused loop)
        sign = jnp.where(flag, sign, jnp.nan)
    return sign / jnp.sqrt(C.sumsq(*c))


@jax.jit  # an eigen-solve: eager op-by-op dispatch of it (check_grads, notebooks) took minutes
def nearest_quaternion(m):
    """Unit quaternion (`w ≥ 0`) of the rotation nearest to `m` in the Frobenius norm.

    The top eigenvector of Horn's matrix of `mᵀ` (Bar-Itzhack 2000): `U diag(1, 1, det UVᵀ) Vᵀ`
    of `m = U Σ Vᵀ`, with an exact, finite derivative at repeated singular values (see
    `jaxquat._representations`). `m` is rescaled by a power of two first (the answer does not
    depend on a positive scale; the eigen-solver squares entries).
    """
    m, unscale = _rescaled(m)
    _, q, _ = top_eigh(horn_matrix(jnp.swapaxes(m, -1, -2)))
    # NaN or inf entries (the eigen-solver need not propagate them) and the zero matrix (every
    # rotation is equally near): NaN, not an arbitrary eigenvector
    defined = jnp.all(jnp.isfinite(m), axis=(-2, -1)) & (unscale > 0)
    return jnp.where(defined[..., None], jnp.where(q[..., :1] < 0, -q, q), jnp.nan)


def _rescaled(m):
    """`(m 2^-k, 2^k)` with `2^-k` bringing the largest |entry| to [1, 2) (exact)."""
    scale, unscale = power_of_two_scale(jnp.max(jnp.abs(m), axis=(-2, -1)))
    return m * scale[..., None, None], unscale


def _newton_schulz(x):
    """One Newton–Schulz step `X (3I − XᵀX) / 2` towards the polar factor of `X`.

    It commutes with the polar decomposition `X = U S` (`U f(S)`, `f(S) = S (3I − S²)/2`) and
    `f(S) − I = O((S − I)²)`: two steps leave `U` up to `O(‖S − I‖⁴)`.
    """
    eye = jnp.broadcast_to(jnp.eye(3, dtype=x.dtype), x.shape)
    return 0.5 * x @ (3.0 * eye - jnp.swapaxes(x, -1, -2) @ x)


@jax.custom_jvp
def _from_rotation(m, scale):
    """Shepperd on a rotation matrix, with the derivatives of the nearest-rotation map.

    Shepperd's formula is exact on SO(3) but, extended off it, is not the nearest rotation:
    its derivative in directions leaving SO(3) differs from the projection's, which is what
    `from_matrix` computes everywhere. The derivative rule differentiates
    `Shepperd(NS(NS(m)))` instead (two Newton–Schulz steps): it agrees with
    `Shepperd(polar factor of m)` to `O(‖m − R‖⁴)` near a rotation `R`, so its first and second
    derivatives (the rule is differentiated again for Hessians) are the projection's, at the
    cost of a few 3×3 products and only when differentiating; the value stays Shepperd's.
    `scale` is Shepperd's per-row scale (`_shepperd_scale`, a function of `m` that the rule's
    derivative already accounts for: pass it through `stop_gradient`).
    """
    return _shepperd(m, scale)


@_from_rotation.defjvp
def _from_rotation_jvp(primals, tangents):
    (m, scale), (dm, _) = primals, tangents
    q = _from_rotation(m, scale)
    qp, dq = jax.jvp(lambda x: _shepperd(_newton_schulz(_newton_schulz(x))), (m,), (dm,))
    same = jnp.sum(q * qp, axis=-1, keepdims=True) >= 0  # the sign at w = 0 is the only freedom
    return q, jnp.where(same, dq, -dq)


def _det(m):
    (a, b, c), (d, e, f), (g, h, i) = _entries(m)
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _is_rotation(m):
    """Per matrix: orthonormal to `64 eps` (`max |MᵀM − I|`) with `det > 0`; False for NaN."""
    cols = [[m[..., i, j] for i in range(3)] for j in range(3)]
    gram = [
        sum(a * b for a, b in zip(cols[i], cols[j])) - (1.0 if i == j else 0.0) for i in range(3) for j in range(i, 3)
    ]
    # an elementwise maximum: a reduction over a stack of the six ran as a pass of its own
    dev = functools.reduce(jnp.maximum, [jnp.abs(g) for g in gram])
    return (dev <= 64 * jnp.finfo(m.dtype).eps) & (_det(m) > 0)


@public()
def from_matrix(m: ArrayLike) -> Quat:
    """Unit quaternion (canonical, `w ≥ 0`) of the rotation nearest to a 3×3 matrix, `(..., 4)`.

    Rotation matrices (orthonormal to 64 float eps, `det > 0`) take Shepperd's method: the four
    vectors `4 q_k q` (k = w, x, y, z) are formed from sums and differences of entries, and one
    with a large diagonal term `4 q_k²` (of `1 + tr`, `1 + 2 m00 − tr`, …; picked by Day's three
    comparisons of diagonal entries, the larger of a pair summing to ≥ 2) is normalised; it is
    never small (≥ 1 for a rotation), so the result is exact at and near
    180°, where `(m21 − m12)/(4w)` formulas divide by ~0. The sign is canonicalised (`w ≥ 0`), as
    SciPy does, so smooth paths away from 180° never flip sign (jaxlie returns `w < 0` for
    37.5 % of rotations).
    > S. W. Shepperd, "Quaternion from rotation matrix", J. Guidance and Control 1(3), 1978.

    Other matrices with `det > 0` give the nearest rotation in the Frobenius norm (as SciPy's
    `from_matrix`: `U Vᵀ` of the SVD; here the top eigenvector of Horn's matrix, as `from_9d`),
    so a scaled or sheared rotation gives the rotation. `det ≤ 0` (reflections, singular
    matrices) and NaN or inf entries give NaN (SciPy raises; that cannot happen under `jit`).
    A batch whose matrices are all rotations runs only Shepperd's method (a `lax.cond` on the
    whole batch); otherwise the eigen-solver runs on the batch. Gradients are those of the
    nearest-rotation map everywhere (on rotations too: Shepperd's own derivative off SO(3)
    differs), finite wherever the output is.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> m = jnp.diag(jnp.array([1.0, -1.0, -1.0]))  # 180° about x
        >>> print(jq.from_matrix(m))
        [0. 1. 0. 0.]
        >>> print(jq.from_matrix(0.5 * m))  # not a rotation: the nearest one
        [0. 1. 0. 0.]
        >>> print(jq.from_matrix(jnp.diag(jnp.array([1.0, 1.0, -1.0]))))  # a reflection
        [nan nan nan nan]
    """
    return _from_matrix(prepare("from_matrix", m=(m, (3, 3))))


@jax.jit
def _from_matrix(m):
    # One pass over the matrices computes Shepperd's per-row scale and the orthogonality test,
    # folded into it as NaN; the batch test then reads only the scales, and the fast branch
    # multiplies the chosen candidate by them (a separate test pass cost as much as Shepperd).
    scale = lax.stop_gradient(_shepperd_scale(m, _is_rotation(m)))

    def general(m, scale):
        ok = ~jnp.isnan(scale)
        q = jnp.where(ok[..., None], _from_rotation(m, scale), nearest_quaternion(m))
        return jnp.where((_det(_rescaled(m)[0]) > 0)[..., None], q, jnp.nan)  # det(1e-30 R) underflows

    return lax.cond(jnp.all(~jnp.isnan(scale)), _from_rotation, general, m, scale)
