"""Rotation matrices <-> quaternions."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, ArrayLike, Float

from . import _components as C
from ._algebra import Quat, spin_of
from ._eig import top_eigh
from ._procrustes import horn_matrix
from ._public import public
from ._safe import power_of_two_scale, rescale_split
from ._shapes import in_float32_if_half, prepare, quats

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
    c, for_norm, _, omega = spin_of(q, dq)
    rows = C.matrix_entries(*c, for_norm=for_norm)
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


def _polar_jvp(q, m, dm):
    """`dq = ½ q [0, ω]` for `q` the quaternion of the polar factor `U` of `m = U P`.

    `dU = U [ω]×` with `P [ω]× + [ω]× P = Uᵀ dm − dmᵀ U`, which for a symmetric 3×3 `P` reads
    `(tr P · I − P) ω = vee(Uᵀ dm − dmᵀ U)`: one 3×3 solve per matrix (`_symmetric_inverse`, finite
    where `m` is singular), in components. On a rotation `P = I` and `ω = ½ vee(Uᵀ dm − dmᵀ U)`.
    `from_matrix`'s derivative rule: it replaced autodiff of Shepperd after two Newton–Schulz
    steps (batched 3×3 products), and of the eigen-solver off SO(3); the gradient ran ~57x the
    forward. Exact at every order (it is differentiated again for Hessians); `_rotation_jvp` is
    its form at `P = I`, exact to second order.
    """
    scale, _ = power_of_two_scale(jnp.max(jnp.abs(m), axis=(-2, -1)))  # ω is invariant to it
    u = C.matrix_entries(*C.unstack(q))
    sym = _sym(_ut_times(u, [[m[..., i, j] * scale for j in range(3)] for i in range(3)]))  # sym(Uᵀ m)
    trace = sym[0][0] + sym[1][1] + sym[2][2]
    g = [[(trace if i == j else 0.0) - sym[i][j] for j in range(3)] for i in range(3)]
    return _spin_tangent(q, _ut_times(u, _tangent_entries(dm, scale)), _symmetric_inverse(g))


def _ut_times(u, x):
    """`Uᵀ x` for 3×3 nested lists of entries (`u[k][i]` = U_ki)."""
    return [[sum(u[k][i] * x[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def _sym(p):
    return [[0.5 * (p[i][j] + p[j][i]) for j in range(3)] for i in range(3)]


def _tangent_entries(dm, scale=None):
    """`dm`'s entries as nested lists, split by `C.tangent_components` (row-major cotangents)."""
    c = C.tangent_components(dm.reshape(*dm.shape[:-2], 9))
    c = c if scale is None else [x * scale for x in c]
    return [c[3 * k: 3 * k + 3] for k in range(3)]


def _spin_tangent(q, b, g_inv):
    """`½ q [0, ω]` with `ω = g⁻¹ vee(b − bᵀ)`, `b = Uᵀ dm` (the polar rules' common end)."""
    a = [b[2][1] - b[1][2], b[0][2] - b[2][0], b[1][0] - b[0][1]]
    omega = [sum(g_inv[i][j] * a[j] for j in range(3)) for i in range(3)]
    return 0.5 * C.stack(*C.hamilton(C.unstack(q), (0.0, *omega)))


def _symmetric_inverse(g):
    """`g⁻¹` for a symmetric positive semi-definite 3×3 `g` (nested lists of entries), by the adjugate.

    0 where `det g ≤ 0` (`m` of rank ≤ 1: the polar factor is not unique), so it stays finite.
    """
    i1, i2 = (1, 2, 0), (2, 0, 1)  # cofactors (= the adjugate, g being symmetric)
    adj = [[g[i1[i]][i1[j]] * g[i2[i]][i2[j]] - g[i1[i]][i2[j]] * g[i2[i]][i1[j]] for j in range(3)] for i in range(3)]
    det = g[0][0] * adj[0][0] + g[0][1] * adj[0][1] + g[0][2] * adj[0][2]
    ok = det > 0
    inv_det = jnp.where(ok, 1.0 / jnp.where(ok, det, 1.0), 0.0)
    return [[inv_det * adj[i][j] for j in range(3)] for i in range(3)]


def _det(m):
    (a, b, c), (d, e, f), (g, h, i) = _entries(m)
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _is_rotation(m):
    """Per matrix: orthonormal to `64 eps` (`max |MᵀM − I|`) with `det > 0`; False for NaN."""
    cols = [[m[..., i, j] for i in range(3)] for j in range(3)]
    gram = [
        C.dot(cols[i], cols[j]) - (1.0 if i == j else 0.0) for i in range(3) for j in range(i, 3)
    ]
    # an elementwise maximum: a reduction over a stack of the six ran as a pass of its own
    dev = functools.reduce(jnp.maximum, [jnp.abs(g) for g in gram])
    return (dev <= 64 * jnp.finfo(m.dtype).eps) & (_det(m) > 0)


@public(loop_emitters=True)  # the eigen-solver branch (see _compile)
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
    differs), finite wherever the output is: `_polar_jvp`, a 3×3 solve per matrix, and on a
    batch of rotations `_rotation_jvp`, where the polar factor's `P = I` makes the solve `½ I`
    (jax.grad 1e6 float32 rotations 43–54 -> 25–27 ms under `tune_host_allocator`, same host).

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
    return in_float32_if_half(_from_matrix, prepare("from_matrix", m=(m, (3, 3))))


def _from_matrix_rule(m):
    # One pass over the matrices computes Shepperd's per-row scale and the orthogonality test,
    # folded into it as NaN; the batch test then reads only the scales, and the fast branch
    # multiplies the chosen candidate by them (a separate test pass cost as much as Shepperd).
    # One sum over the scales, NaN iff a scale is NaN (the valid ones are finite, ±1/‖c‖ with
    # ‖c‖ ∈ [2, 4]): `all(~isnan(scale))` compiled to a pass writing a boolean array and a tree of
    # three reduce-windows over it (5-20 % of from_matrix per 1e6 float32). No overflow: at most
    # N/2 (half precision computes in float32, `from_matrix`).
    scale = lax.stop_gradient(_shepperd_scale(m, _is_rotation(m)))
    return lax.cond(~jnp.isnan(jnp.sum(scale)), _quat_of_rotations, _quat_of_matrices, m, scale)


# Each branch of the batch test is a `custom_jvp` of its own, so the `lax.cond` is differentiated
# only through the branches' rules: linearising the eigen-solver carried ~80 arrays per matrix
# (written as zeros on the Shepperd branch). Both rules are the polar factor's derivative; on a
# batch of rotations `P = I`, so its rule skips the 3×3 solve (`_rotation_jvp`).


@jax.custom_jvp
def _quat_of_rotations(m, scale):
    return _shepperd(m, scale)


@_quat_of_rotations.defjvp
def _quat_of_rotations_jvp(primals, tangents):
    (m, scale), (dm, _) = primals, tangents
    q = _quat_of_rotations(m, scale)
    return q, _recomputed(_rotation_jvp)(q, m, dm)


@jax.custom_jvp
def _quat_of_matrices(m, scale):
    ok = ~jnp.isnan(scale)
    q = jnp.where(ok[..., None], _shepperd(m, jnp.where(ok, scale, 1.0)), nearest_quaternion(m))
    return jnp.where((_det(_rescaled(m)[0]) > 0)[..., None], q, jnp.nan)  # det(1e-30 R) underflows


@_quat_of_matrices.defjvp
def _quat_of_matrices_jvp(primals, tangents):
    # Where the output is NaN (det <= 0) the tangent is 0, from a finite stand-in for q, so a
    # zero cotangent there stays 0 in reverse mode.
    (m, scale), (dm, _) = primals, tangents
    q = _quat_of_matrices(m, scale)
    return q, _recomputed(_defined_polar_jvp)(q, m, dm)


def _defined_polar_jvp(q, m, dm):
    defined = jnp.all(jnp.isfinite(q), axis=-1, keepdims=True)
    stand_in = jnp.where(defined, q, jnp.asarray([1.0, 0.0, 0.0, 0.0], q.dtype))
    return jnp.where(defined, _polar_jvp(stand_in, m, dm), 0.0)


def _recomputed(tangent_rule):
    """The rule with nothing saved for reverse mode but its inputs (`q`, `m`): a residual of a
    `lax.cond` branch is written out by the forward pass, each branch's slots (zeros on the branch
    not taken), and the rules' factors were 24 arrays per matrix."""
    return jax.checkpoint(tangent_rule, policy=jax.checkpoint_policies.nothing_saveable, prevent_cse=False)


def _rotation_jvp(q, m, dm):
    """`_polar_jvp` on rotations: `P = I`, so `(tr P · I − P)⁻¹ = ½ I` and `ω = ½ vee(Uᵀ dm − dmᵀ U)`.

    A second derivative needs that inverse's derivative, `−¼ (tr dP · I − dP)`: `½ I − ¼ (tr δ · I − δ)`
    with `δ = _zero_polar_residue(q, m)`, whose value is 0 (XLA folds the constant: the gradient
    reads only `q` and the cotangent) and whose tangent is `dP = d sym(Uᵀ m)`. Exact to second
    order (third derivatives would need the inverse's second-order term).
    """
    delta = _zero_polar_residue(q, m)
    trace = delta[0][0] + delta[1][1] + delta[2][2]
    g_inv = [[(0.5 - 0.25 * trace if i == j else 0.0) + 0.25 * delta[i][j] for j in range(3)] for i in range(3)]
    return _spin_tangent(q, _ut_times(C.matrix_entries(*C.unstack(q)), _tangent_entries(dm)), g_inv)


def _sym_ut_m(q, m):
    u = C.matrix_entries(*C.unstack(q))
    return _sym(_ut_times(u, [[m[..., k, j] for j in range(3)] for k in range(3)]))


@jax.custom_jvp
def _zero_polar_residue(q, m):
    """`sym(Uᵀ m) − I` taken as exactly 0 (on a rotation it is O(eps)), with its true tangent."""
    zero = jnp.zeros(q.shape[:-1], q.dtype)
    return [[zero] * 3 for _ in range(3)]


@_zero_polar_residue.defjvp
def _zero_polar_residue_jvp(primals, tangents):
    return _zero_polar_residue(*primals), jax.jvp(_sym_ut_m, primals, tangents)[1]


_from_matrix = jax.jit(_from_matrix_rule)
