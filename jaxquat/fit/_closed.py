"""Closed-form fits: Horn's quaternion method with centroids and Umeyama's scale, plus IRLS.

Horn (1987): with centred source `a` and target `b` and the weighted cross-covariance
`S = Σ wᵢ aᵢ bᵢᵀ`, the unit q maximising `Σ wᵢ bᵢ · rotate(q, aᵢ)` is the top eigenvector of
the symmetric 4×4 matrix

    N = [[Sxx+Syy+Szz, Syz−Szy,      Szx−Sxz,      Sxy−Syx    ],
         [Syz−Szy,     Sxx−Syy−Szz,  Sxy+Syx,      Szx+Sxz    ],
         [Szx−Sxz,     Sxy+Syx,     −Sxx+Syy−Szz,  Syz+Szy    ],
         [Sxy−Syx,     Szx+Sxz,      Syz+Szy,     −Sxx−Syy+Szz]]

and its eigenvalue λ is that maximum, so Umeyama's least-squares scale is `λ / Σ wᵢ ‖aᵢ‖²` and
the translation `b̄ − s R ā`. It always returns a rotation (never a reflection, unlike plain
Kabsch). Weights enter the centroids and S linearly (not w², which moves the optimum).
The derivative goes through the top eigenpair only (`jaxquat._eig`), so it is finite and
correct for isotropic point sets, where autodiff through `eigh`/`svd` is NaN.
> B. K. P. Horn, "Closed-form solution of absolute orientation using unit quaternions",
> JOSA A 4(4), 1987. S. Umeyama, IEEE TPAMI 13(4), 1991.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._algebra import rotate
from .._eig import top_eigh
from .._procrustes import horn_matrix
from . import _robust


class Moments(NamedTuple):
    """Weighted moments of one or a batch of problems: everything a least-squares fit reads
    from the points, in units of `unit` (the points times `1/unit`, an exact rescaling, so that
    the second moments neither overflow nor flush to zero). `a`, `b` are the source and target
    points, centred on their weighted centroids for a pose (about the origin for a rotation)."""

    unit: jax.Array  # (...)        a power of two within 2× of the largest coordinate (`power_of_two`)
    wsum: jax.Array  # (...)        Σ wᵢ
    mu_a: jax.Array  # (..., 3)     Σ wᵢ sourceᵢ / Σ wᵢ / unit (zeros for a rotation)
    mu_b: jax.Array  # (..., 3)
    caa: jax.Array  # (..., 3, 3)  Σ wᵢ aᵢ aᵢᵀ / unit²
    cab: jax.Array  # (..., 3, 3)  Σ wᵢ aᵢ bᵢᵀ / unit²


@jax.custom_jvp
def _sums(xs):
    """`[Σₘ x for x in xs]` over the last axis, as ONE variadic reduction: XLA:CPU runs it as a
    single loop over the points that computes every sum (its producers, the products, fused in),
    where separate sums or einsums read the points once each (5× slower at 10⁴ × 100 float32).

    `lax.reduce` with several operands has no derivative rule, so the tangent is plain
    `jnp.sum` of the tangents (linear: forward, reverse and higher derivatives all work).
    """
    m = xs[0].shape[-1]
    if m < 2 * _BLOCK:
        return _variadic_sum(xs)
    # two levels (blocks of _BLOCK points, then the blocks, then the tail): the rounding error
    # grows like (M/_BLOCK + _BLOCK) eps instead of M eps (float32, 10⁵ far-apart points)
    n = m // _BLOCK
    inner = _variadic_sum([x[..., :n * _BLOCK].reshape(x.shape[:-1] + (n, _BLOCK)) for x in xs])
    return [a + b for a, b in zip(_variadic_sum(inner), _variadic_sum([x[..., n * _BLOCK:] for x in xs]))]


_BLOCK = 128


def _variadic_sum(xs):
    zeros = tuple(jnp.zeros((), x.dtype) for x in xs)
    return list(jax.lax.reduce(tuple(xs), zeros, lambda u, v: tuple(x + y for x, y in zip(u, v)), (xs[0].ndim - 1,)))


@_sums.defjvp
def _sums_jvp(primals, tangents):
    (xs,), (dxs,) = primals, tangents
    return _sums(xs), [jnp.sum(dx, axis=-1) for dx in dxs]


def _outer(u, v):
    return jnp.stack([jnp.stack([u[i] * v[j] for j in range(3)], axis=-1) for i in range(3)], axis=-2)


def power_of_two(big):
    """`2ᵏ` with `big < 2ᵏ ≤ 2 big` (exact to divide by), at most `2^(maxexp − 2)` (2^126 in
    float32, so `big / 2ᵏ` < 4); 1 where `big` is 0 or not finite.

    The cap: 2^128 overflows to inf, and XLA divides by 2^127 as a multiply by its reciprocal,
    a subnormal that the CPU flushes to 0 — either way weights or coordinates above 2^127 all
    became 0 (`fit.trajectory` returned identity keys, converged; `fit.pose` reported the fit of
    no points). 2^-126 is the smallest normal number."""
    big = jax.lax.stop_gradient(big)
    usable = (big > 0) & jnp.isfinite(big)
    exponent = jnp.minimum(jnp.frexp(jnp.where(usable, big, 1.0))[1], jnp.finfo(big.dtype).maxexp - 2)
    return jnp.where(usable, jnp.ldexp(jnp.ones_like(big), exponent), 1.0)


def coordinate_unit(source, target, axis=(-2, -1)):
    """`power_of_two` of the largest |coordinate| of `source` and `target` over `axis`: the unit
    the fits divide the points by (zero-weight rows must already be zeros)."""
    return power_of_two(jnp.maximum(jnp.max(jnp.abs(source), axis=axis, initial=0.0),
                                    jnp.max(jnp.abs(target), axis=axis, initial=0.0)))


def moments(source, target, w, *, translation: bool, weighted: bool = True) -> Moments:
    """Weighted moments (`Moments`) in the points' own units where they are representable, else
    (a `lax.cond` over the batch) in units of `power_of_two` of the largest |coordinate|.

    The second moments are quadratic in the coordinates: in float32 they overflow for
    coordinates of ~1e19 and flush to zero below ~1e-19 (a well-posed fit became NaN, or
    "degenerate" with a wrong rotation). Rescaling every problem would cost a pass over the
    points to find its largest coordinate (+25–40 % for the closed form at 10⁴ × 100), so that
    pass and the rescaled moments run only when some problem's moments fall outside
    `_representable` (under `vmap` both branches run). `weighted=False`: `w` is ones, which the
    fallback makes itself rather than take as an operand (a cond materialises its operands).
    """
    wsum, mu, sums = _sums_in_units(source, target, w, None, translation)
    ones = lambda: w if weighted else jnp.ones_like(source[..., 0])  # noqa: E731  (`*_like`: sharded as the batch)

    def rescaled():
        keep = ones()[..., None] > 0
        x = [jnp.where(keep, v, 0.0) for v in (source, target)]
        # the centroids' sums in units of the largest coordinate: in the caller's units they
        # overflow beyond ~finfo.max / Σw (float32 coordinates of 1e38 gave NaN fits)
        centroids = _centroids(source, target, ones(), coordinate_unit(*x)) if translation else None
        if translation:  # the spread about the centroids sets the unit
            centre = centroids[1]
            x = [jnp.where(keep, v - jnp.stack(c, axis=-1)[..., None, :], 0.0)
                 for v, c in ((source, centre[:3]), (target, centre[3:]))]
        unit = coordinate_unit(*x)
        return (unit,) + _sums_in_units(source, target, ones(), unit, translation, centroids)[1:]

    unit, mu, sums = jax.lax.cond(jnp.all(_representable(wsum, sums)), lambda: (jnp.ones_like(wsum), mu, sums),
                                  rescaled)
    return _assemble(unit, wsum, mu, sums, translation)


def _representable(wsum, sums):
    """Per problem: the second moments are finite and their scale leaves headroom both ways for
    the eigen-solver's products (`2^±(maxexp/2 − 8)`: 1e±17 in float32, 1e±151 in float64);
    zero only without weight."""
    info = jnp.finfo(wsum.dtype)
    hi = 2.0 ** (info.maxexp // 2 - 8)
    spread = sums[0] + sums[3] + sums[5]  # tr Caa (before the centroid correction: ≥ 0 either way)
    cross = functools.reduce(jnp.maximum, [jnp.abs(x) for x in sums[6:15]])
    return ((wsum <= 0) | ((spread >= 1 / hi) & (spread <= hi))) & (cross <= hi)  # NaN: False


def _centroids(source, target, w, extent=None):
    """`(Σ w, the 6 weighted centroids in the caller's units)`: one pass over the points, its sums
    taken in units of `extent` (a power of two: exact; None: the caller's units)."""
    shrink = (lambda x: x * (1 / extent)[..., None]) if extent is not None else (lambda x: x)  # noqa: E731
    wsum, *first = _sums([w] + [w * shrink(x[..., i]) for x in (source, target) for i in range(3)])
    wsafe = jnp.where(wsum > 0, wsum, 1.0)
    return wsum, [x / wsafe * extent if extent is not None else x / wsafe for x in first]


def _sums_in_units(source, target, w, unit, translation, centroids=None):
    """`(Σ w, centroids (6, in units of `unit`), second-moment sums)` of the points times
    `1/unit` (`unit` None: 1, the points as given): the passes over the points (see `_assemble`).
    `centroids`: `_centroids`' answer where the caller has it already."""
    inv = (1 / unit)[..., None] if unit is not None else None
    scaled = (lambda x: x * inv) if unit is not None else (lambda x: x)  # noqa: E731
    sc = [source[..., i] for i in range(3)]
    tc = [target[..., i] for i in range(3)]
    if translation:
        wsum, mu = _centroids(source, target, w) if centroids is None else centroids
        ac = [scaled(sc[i] - mu[i][..., None]) for i in range(3)]
        bc = [scaled(tc[i] - mu[3 + i][..., None]) for i in range(3)]
        mu = [x * inv[..., 0] for x in mu] if unit is not None else mu
    else:
        wsum = jnp.sum(w, axis=-1)
        ac, bc = [scaled(x) for x in sc], [scaled(x) for x in tc]
        mu = []
    wa = [w * x for x in ac]
    pairs = [(i, j) for i in range(3) for j in range(i, 3)]
    sums = _sums([wa[i] * ac[j] for i, j in pairs] + [wa[i] * bc[j] for i in range(3) for j in range(3)]
                 + ((wa + [w * x for x in bc]) if translation else []))
    return wsum, mu, sums


def _assemble(unit, wsum, mu, sums, translation) -> Moments:
    """`Moments` from the sums. A pose: the weighted centroids come from a first pass over the
    points, the centred second moments from a second. Centring first keeps float32 accurate for
    points far from the origin (moments about the origin minus the centroid's outer product
    cancel catastrophically). The second pass also sums the centred points themselves,
    rᵃ = Σ wᵢ aᵢ (0 but for the centroid's rounding), and corrects with it — the corrected
    two-pass algorithm (Chan, Golub & LeVeque 1983): ā += rᵃ/W, Caa −= rᵃ rᵃᵀ/W,
    Cab −= rᵃ rᵇᵀ/W, exact for any centroid error. (The centroids' sums are in the points' own
    units, which overflow for coordinates beyond ~`finfo.max / Σ wᵢ`; `moments`' rescaled branch
    then takes them in units of the largest coordinate.) A rotation: one pass, about the origin."""
    caa, cab = _matrices(sums)
    if not translation:
        zero = jnp.zeros_like(jnp.stack([wsum] * 3, axis=-1))  # `*_like`: keeps the batch's sharding
        return Moments(unit, wsum, zero, zero, caa, cab)
    wsafe = jnp.where(wsum > 0, wsum, 1.0)
    ra, rb = sums[15:18], sums[18:21]
    ea, eb = [x / wsafe for x in ra], [x / wsafe for x in rb]
    caa = caa - _outer(ra, ea)
    cab = cab - _outer(ra, eb)
    mu_a = jnp.stack([mu[i] + ea[i] for i in range(3)], axis=-1)
    mu_b = jnp.stack([mu[3 + i] + eb[i] for i in range(3)], axis=-1)
    return Moments(unit, wsum, mu_a, mu_b, caa, cab)


def _matrices(sums):
    """Caa (symmetric, from its 6 upper entries) and Cab (9 entries) from the moments' sums."""
    pairs = [(i, j) for i in range(3) for j in range(i, 3)]
    caa = [[None] * 3 for _ in range(3)]
    for k, (i, j) in enumerate(pairs):
        caa[i][j] = caa[j][i] = sums[k]
    caa = jnp.stack([jnp.stack(row, axis=-1) for row in caa], axis=-2)
    cab = jnp.stack([jnp.stack(sums[6 + 3 * i:9 + 3 * i], axis=-1) for i in range(3)], axis=-2)
    return caa, cab


def _is_degenerate(c, wsum, lam, gap):
    """Rank < 2 of the weighted source scatter C (`is_collinear`), no weight, or a repeated top eigenvalue of N."""
    not_unique = gap <= 1e3 * jnp.finfo(lam.dtype).eps * jnp.maximum(jnp.abs(lam), jnp.finfo(lam.dtype).tiny)
    return is_collinear(c) | not_unique | (wsum <= 0)


def is_collinear(c):
    """Whether the scatter `C` `(..., 3, 3)` has rank < 2: all (centred) points on one line or at one point.

    Rank < 2 ⇔ e₁e₂ + e₁e₃ + e₂e₃ = (tr(C)² − tr(C²))/2 ≈ 0 relative to tr(C)²: the second
    invariant of C, which costs no eigendecomposition (it lies within 3× of e₁e₂).
    """
    # divided by its largest entry: the invariants are quartic in the coordinates, and overflowed
    # (float32 above ~1e9, float64 above ~1e77) or underflowed where the fit itself is fine
    big = jnp.max(jnp.abs(c), axis=(-2, -1), keepdims=True)
    c = c / jnp.where(big > 0, big, 1.0)
    tr = jnp.trace(c, axis1=-2, axis2=-1)
    c2 = 0.5 * (tr * tr - jnp.sum(c * c, axis=(-2, -1)))
    return c2 <= 1e3 * jnp.finfo(c.dtype).eps * jnp.maximum(tr * tr, jnp.finfo(c.dtype).tiny)


def translation_of(q, s, m: Moments):
    """`t = b̄ − s R ā`: the optimal translation for a rotation and scale (exact, not fitted), in
    the points' own units."""
    return m.unit[..., None] * (m.mu_b - s[..., None] * rotate(q, m.mu_a))


def solve_moments(m: Moments, *, translation: bool, scale: bool):
    """Closed-form fit from the moments. Returns (q, t, s, degenerate)."""
    lam, q, gap = top_eigh(horn_matrix(m.cab))
    q = jnp.where(q[..., :1] < 0, -q, q)
    if scale:
        spread = jnp.trace(m.caa, axis1=-2, axis2=-1)
        s = lam / jnp.where(spread > 0, spread, 1.0)
    else:
        s = jnp.ones_like(q[..., 0])
    t = translation_of(q, s, m) if translation else m.mu_b  # zeros for a rotation
    return q, t, s, _is_degenerate(m.caa, m.wsum, lam, gap)


def solve(source, target, w, *, translation: bool, scale: bool):
    """Weighted closed-form fit. Returns (q, t, s, degenerate)."""
    return solve_moments(moments(source, target, w, translation=translation), translation=translation, scale=scale)


def residuals(q, t, s, source, target):
    """`s · rotate(q, sourceᵢ) + t − targetᵢ`, shape (..., M, 3)."""
    return s[..., None, None] * rotate(q[..., None, :], source) + t[..., None, :] - target


def irls(source, target, w, *, translation, scale, loss, loss_scale, rounds):
    """Iteratively reweighted closed form: `rounds` fixed re-solves with weights w·ρ'(e).

    The rounds are a `lax.scan`, not a Python loop: unrolled, the program held `rounds + 1`
    copies of the eigen-solver and its derivative rule. Measured on 10⁴ problems × 100 points,
    float32, huber, 10 rounds (2-core host, XLA's default flags): first call 8.6 s -> 3.7 s, later
    calls 497 -> 358 ms, the same quaternions to 1.2e-7. A fixed count keeps it jit-, vmap- and
    grad-friendly (forward and reverse mode, Hessians).
    """
    fit = solve(source, target, w, translation=translation, scale=scale)

    def round_(fit, _):
        q, t, s, _ = fit
        e = jnp.sum(residuals(q, t, s, source, target) ** 2, axis=-1)
        w_round = w * _robust.weight(loss, e, jnp.asarray(loss_scale)[..., None])  # per problem
        return solve(source, target, w_round, translation=translation, scale=scale), None

    if rounds:
        fit, _ = jax.lax.scan(round_, fit, None, length=rounds)
    return fit
