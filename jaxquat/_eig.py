"""The top eigenpair of a symmetric matrix, with a derivative that ignores the other pairs.

`jnp.linalg.eigh`'s derivative divides by every eigenvalue gap `λᵢ − λⱼ`, so it is NaN or huge
when *lower* eigenvalues repeat (an isotropic point cloud, a mean of symmetric rotations),
although the top eigenvector is perfectly smooth there. First-order perturbation theory needs
only the top pair:

    dλ = vᵀ dA v,    dv = (λI − A)⁺ dA v = (λI − A + v vᵀ)⁻¹ (I − v vᵀ) dA v

(the added `v vᵀ` makes the matrix invertible without changing its action on the complement of
v). The rule calls `top_eigh` and `solve` again, so it is itself differentiable: Hessians go
through the same rule and never touch the lower eigenvectors. When the top eigenvalue repeats
(the problem has no unique answer) the derivative of v is set to 0; callers flag that case. The
test for a repeat is relative to the matrix's own size (`_simple_top`), so the derivative is
scale-equivariant: `A` and `s·A` give the same `dv` for any `s > 0`, at any magnitude.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def _jacobi_rotation(a, v, p, q):
    """One Jacobi rotation zeroing `a[p][q]` (Golub & Van Loan, Alg. 8.5.1) on the whole batch.

    `a[i][j]` (i ≤ j) holds one entry of the symmetric matrix and `v[i][j]` one of the
    eigenvector matrix, each as a batch-shaped array: every update is elementwise, so XLA fuses a
    sweep into one loop over the batch (the `(..., n, n)` layout with scatters ran 3-4× slower).
    """
    n = len(v)
    entry = lambda i, j: a[min(i, j)][max(i, j)]  # noqa: E731
    apq, app, aqq = entry(p, q), entry(p, p), entry(q, q)
    nonzero = apq != 0
    tau = (aqq - app) / jnp.where(nonzero, 2.0 * apq, 1.0)
    t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
    t = jnp.where(nonzero, t, 0.0)  # tan of the smaller rotation angle, |θ| ≤ π/4
    c = jax.lax.rsqrt(1.0 + t * t)
    s = t * c
    a, v = [row[:] for row in a], [row[:] for row in v]
    for r in range(n):
        if r not in (p, q):
            arp, arq = entry(r, p), entry(r, q)
            a[min(r, p)][max(r, p)] = c * arp - s * arq
            a[min(r, q)][max(r, q)] = s * arp + c * arq
        v[r][p], v[r][q] = c * v[r][p] - s * v[r][q], s * v[r][p] + c * v[r][q]
    a[p][p], a[q][q], a[p][q] = app - t * apq, aqq + t * apq, jnp.zeros_like(apq)
    return a, v


# jit: called eagerly, a fori_loop over a fresh closure would compile a new program every call
# (a kernel calling fit.pose in a loop ran out of memory maps that way); jitted, once per shape.
@functools.partial(jax.jit, static_argnames="sweeps")
def jacobi_eigh(a, sweeps: int | None = None):
    """Eigenvalues `(..., n)` (unsorted) and eigenvectors (columns) of symmetric `(..., n, n)`.

    Cyclic Jacobi in plain `jnp` on the whole batch, for the small matrices of Horn's method,
    Markley's mean and the 9D projection (n = 4). Quadratic convergence: 6 sweeps reach float64
    rounding and 5 float32's (residual ‖AV − VΛ‖ ≤ 8 eps ‖A‖ on 2·10⁵ random, clustered and
    badly scaled spectra; exactly repeated eigenvalues converge more slowly, ≤ 70 eps, and have
    no unique eigenvectors anyway). On XLA:CPU (2 cores) it is 3× faster than the batched
    LAPACK `syevd` custom call in float32 and 1.5-2× in float64 at B = 10⁴-10⁵ (both jitted;
    the end-to-end effect is in `benchmarks/fit.py`), partitions along a sharded batch
    like any elementwise code, and avoids that custom call's thread pool, which deadlocked when
    several host devices shared few cores (jaxlib 0.10.2, `--xla_force_host_platform_device_count`).
    """
    n = a.shape[-1]
    if sweeps is None:
        sweeps = 6 if jnp.finfo(a.dtype).bits > 32 else 5
    one, zero = jnp.ones_like(a[..., 0, 0]), jnp.zeros_like(a[..., 0, 0])  # keep a's sharding
    upper = [[a[..., i, j] if j >= i else None for j in range(n)] for i in range(n)]
    eye = [[one if i == j else zero for j in range(n)] for i in range(n)]

    def sweep(_, av):
        for p in range(n):
            for q in range(p + 1, n):
                av = _jacobi_rotation(*av, p, q)
        return av

    upper, vectors = jax.lax.fori_loop(0, sweeps, sweep, (upper, eye))
    w = jnp.stack([upper[i][i] for i in range(n)], axis=-1)
    return w, jnp.stack([jnp.stack(row, axis=-1) for row in vectors], axis=-2)


def _spd_solve(b, r):
    """`b⁻¹ r` for symmetric positive definite `b` `(..., n, n)` and `r` `(..., n)`.

    Unrolled Cholesky on batch-shaped entries (elementwise, like `jacobi_eigh`): ~10× faster than
    the batched LAPACK `getrf` custom call for 4×4 systems at B = 10⁴ on XLA:CPU, and plain `jnp`,
    so it is differentiable again and partitions along a sharded batch. Pivots are floored at
    eps·max(diag) so that rounding in a nearly singular `b` gives a huge, not a NaN, answer.
    """
    n = b.shape[-1]
    floor = jnp.finfo(b.dtype).eps * jnp.max(jnp.abs(jnp.diagonal(b, axis1=-2, axis2=-1)), axis=-1)
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        pivot = b[..., j, j] - sum((low[j][k] ** 2 for k in range(j)), 0.0)
        low[j][j] = jnp.sqrt(jnp.maximum(pivot, floor))
        for i in range(j + 1, n):
            dot = sum((low[i][k] * low[j][k] for k in range(j)), 0.0)
            low[i][j] = (b[..., i, j] - dot) / low[j][j]
    y = [None] * n
    for i in range(n):  # L y = r
        y[i] = (r[..., i] - sum((low[i][k] * y[k] for k in range(i)), 0.0)) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):  # Lᵀ x = y
        x[i] = (y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), 0.0)) / low[i][i]
    return jnp.stack(x, axis=-1)


def _simple_top(a, gap):
    """Whether the top eigenvalue is simple: `gap > n² eps max|aᵢⱼ|`, relative to the matrix.

    `n max|aᵢⱼ|` bounds the spectral radius, and the eigenvalues' rounding error is a few eps of
    it, so this is scale-free: a matrix and `s` times it are judged alike for any `s > 0` (the
    former `gap > n eps max(|λ|, 1)` declared every fit to points below 1e-5 in float32, 1e-10
    in float64, degenerate and returned a zero derivative). The zero matrix is not simple.
    """
    n = a.shape[-1]
    size = jnp.max(jnp.abs(a), axis=(-2, -1))
    return jax.lax.stop_gradient(gap) > (n * n * jnp.finfo(a.dtype).eps) * jax.lax.stop_gradient(size)


@jax.custom_jvp
def top_eigh(a):
    """`(λ_max, v, gap)` of symmetric `a` `(..., n, n)`: `v` unit (sign unspecified) and
    `gap = λ₁ − λ₂` (no derivative; it tells whether the top pair is unique)."""
    w, u = jacobi_eigh(a)
    top = jnp.argmax(w, axis=-1)
    pick = jnp.broadcast_to(jnp.arange(a.shape[-1]), w.shape) == top[..., None]  # one-hot: no gather
    v = jnp.sum(jnp.where(pick[..., None, :], u, 0.0), axis=-1)
    lam = jnp.max(w, axis=-1)
    second = jnp.max(jnp.where(pick, -jnp.inf, w), axis=-1)
    return lam, v, lam - second


@top_eigh.defjvp
def _top_eigh_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    lam, v, gap = top_eigh(a)
    da = 0.5 * (da + jnp.swapaxes(da, -1, -2))
    dav = jnp.einsum("...ij,...j->...i", da, v)
    dlam = jnp.einsum("...i,...i->...", v, dav)
    n = a.shape[-1]
    simple = _simple_top(a, gap)
    eye = jnp.ones_like(a) * jnp.broadcast_to(jnp.eye(n, dtype=a.dtype), a.shape)  # keeps a's sharding
    # (λI − A + c vvᵀ)⁻¹ r = (λI − A)⁺ r for any c > 0, since r ⊥ v: c of the size of λ keeps b's
    # condition number at |λ|/gap for any scaling of `a` (with c = 1, float32 gradients of a fit
    # were 1 % off for points in millimetres and 16 % at a scale of 10⁴).
    c = jax.lax.stop_gradient(jnp.maximum(jnp.abs(lam), gap))[..., None, None]
    b = lam[..., None, None] * eye - a + c * v[..., :, None] * v[..., None, :]
    b = jnp.where(simple[..., None, None], b, eye)
    dv = _spd_solve(b, dav - v * dlam[..., None])  # b is positive definite: eigenvalues c and λ − λⱼ
    return (lam, v, gap), (dlam, jnp.where(simple[..., None], dv, 0.0), jnp.zeros_like(gap))


def psd_pivots(a):
    """Unrolled semi-definite Cholesky of symmetric `a` `(..., n, n)`: (lower entries, kept pivots).

    A pivot at or below `n eps tr(a)` (rank deficiency up to rounding: noise-free or coplanar
    points, fewer points than unknowns) gives a zero column instead of a NaN or a huge one, so
    `L Lᵀ = a` up to rounding for any positive semi-definite `a`. Elementwise on batch-shaped
    entries (no LAPACK call: it partitions along a sharded batch like `_spd_solve`), and
    differentiable: the guarded square root and divide have finite derivatives on both branches.
    """
    n = a.shape[-1]
    eps = jnp.finfo(a.dtype).eps
    tol = jax.lax.stop_gradient(n * eps * jnp.abs(jnp.trace(a, axis1=-2, axis2=-1)))
    low = [[None] * n for _ in range(n)]
    kept = [None] * n
    for j in range(n):
        pivot = a[..., j, j] - sum((low[j][k] ** 2 for k in range(j)), 0.0)
        kept[j] = pivot > tol
        d = jnp.sqrt(jnp.where(kept[j], pivot, 1.0))
        low[j][j] = jnp.where(kept[j], d, 0.0)
        for i in range(j + 1, n):
            dot = sum((low[i][k] * low[j][k] for k in range(j)), 0.0)
            low[i][j] = jnp.where(kept[j], (a[..., i, j] - dot) / d, 0.0)
    return low, kept


def psd_cholesky(a):
    """Lower `L` `(..., n, n)` with `L Lᵀ = a` for symmetric positive semi-definite `a`.

    Columns whose pivot is at rounding level (`≤ n eps tr(a)`) are zero: the factor of a
    rank-deficient matrix is exact up to rounding, where `jnp.linalg.cholesky` gives NaN.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxquat._eig import psd_cholesky
        >>> x = jnp.array([[1.0, 2.0], [2.0, 4.0]])  # rank 1
        >>> print(psd_cholesky(x))
        [[1. 0.]
         [2. 0.]]
    """
    n = a.shape[-1]
    low, _ = psd_pivots(a)
    zero = jnp.zeros_like(a[..., 0, 0])
    return jnp.stack([jnp.stack([low[i][j] if j <= i else zero for j in range(n)], axis=-1) for i in range(n)],
                     axis=-2)


def no_negative_curvature(a):
    """Per matrix: whether symmetric `a` `(..., n, n)` has no eigenvalue below `−μ`, `μ = n √eps max |aᵢⱼ|`.

    True for a positive semi-definite `a` up to rounding (a singular one included, and the zero
    matrix), False where `a` has a clearly negative eigenvalue (at a saddle or a maximum of the
    function whose Hessian it is) or NaN entries. `μ` bounds `√eps ‖a‖₂` from above without
    squaring entries (a Frobenius norm overflowed float32 above ~1e19 and underflowed to 0 below
    ~1e-19, which passed any tiny indefinite matrix). The semi-definite Cholesky (`psd_pivots`) of
    `a + μ I` keeps every pivot exactly when its smallest eigenvalue is above its rounding level
    (`n eps tr`, far below `μ` for n ≤ 4). Unrolled like `psd_cholesky`: no LAPACK call, so it
    partitions along a sharded batch.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxquat._eig import no_negative_curvature
        >>> print(no_negative_curvature(jnp.array([[[1.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [0.0, -0.5]]])))
        [ True False]
    """
    n = a.shape[-1]
    mu = n * jnp.sqrt(jnp.finfo(a.dtype).eps) * jnp.max(jnp.abs(a), axis=(-2, -1))
    _, kept = psd_pivots(a + mu[..., None, None] * jnp.broadcast_to(jnp.eye(n, dtype=a.dtype), a.shape))
    return functools.reduce(jnp.logical_and, kept) | (mu == 0)


def psd_solve(a, r):
    """A solution `x` of `a x = r` for symmetric positive semi-definite `a` `(..., n, n)`, `r` `(..., n)`.

    Through `psd_cholesky`: the components at dropped (rounding-level) pivots are set to 0, so a
    singular `a` gives a finite answer (exact where `r` lies in the range of `a`) and finite
    derivatives, never NaN. An indefinite `a` is treated the same way at its non-positive pivots.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxquat._eig import psd_solve
        >>> print(psd_solve(jnp.array([[2.0, 0.0], [0.0, 0.0]]), jnp.array([4.0, 0.0])))
        [2. 0.]
    """
    return psd_factored_solve(psd_pivots(a), r)


def psd_factored_solve(factor, r):
    """`psd_solve(a, r)` from `factor = psd_pivots(a)`: one factorisation for many right-hand
    sides (each unrolled factorisation is ~n³/3 scalar operations of program to compile)."""
    low, kept = factor
    n = len(kept)
    diag = [jnp.where(kept[i], low[i][i], 1.0) for i in range(n)]
    y = [None] * n
    for i in range(n):  # L y = r on the kept pivots
        y[i] = jnp.where(kept[i], (r[..., i] - sum((low[i][k] * y[k] for k in range(i)), 0.0)) / diag[i], 0.0)
    x = [None] * n
    for i in reversed(range(n)):  # Lᵀ x = y
        x[i] = jnp.where(kept[i], (y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), 0.0)) / diag[i], 0.0)
    return jnp.stack(x, axis=-1)


def psd_factor_solve(a, b):
    """`(L, X)`: `L = psd_cholesky(a)` and `X` `(..., n, k)` solving `L X = b` on the kept pivots.

    Rows of `X` at dropped pivots are 0, so `L X = b` holds (up to rounding) whenever the columns
    of `b` lie in the range of `a` — as a cross-covariance `Σ wᵢ aᵢ bᵢᵀ` does for the scatter
    `Σ wᵢ aᵢ aᵢᵀ` of the same points. Then `[Lᵀ; Xᵀ]` is a factor of the joint scatter's
    leading columns: `L Lᵀ = a` and `L X = b`.

    Examples:
        >>> import jax.numpy as jnp
        >>> from jaxquat._eig import psd_factor_solve
        >>> low, x = psd_factor_solve(jnp.array([[4.0, 0.0], [0.0, 0.0]]), jnp.array([[2.0], [0.0]]))
        >>> print(low @ x)
        [[2.]
         [0.]]
    """
    n, k = a.shape[-1], b.shape[-1]
    low, kept = psd_pivots(a)
    diag = [jnp.where(kept[i], low[i][i], 1.0) for i in range(n)]
    x = [[None] * k for _ in range(n)]
    for c in range(k):
        for i in range(n):
            dot = sum((low[i][j] * x[j][c] for j in range(i)), 0.0)
            x[i][c] = jnp.where(kept[i], (b[..., i, c] - dot) / diag[i], 0.0)
    zero = jnp.zeros_like(a[..., 0, 0])
    low = jnp.stack([jnp.stack([low[i][j] if j <= i else zero for j in range(n)], axis=-1) for i in range(n)], axis=-2)
    return low, jnp.stack([jnp.stack(row, axis=-1) for row in x], axis=-2)
