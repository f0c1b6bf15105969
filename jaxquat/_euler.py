"""Euler angles, all 12 sequences, with SciPy's meaning of `seq`."""

from __future__ import annotations

import functools
import re

import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike

from . import _components as C
from ._algebra import Quat, Vec3
from ._public import public
from ._safe import atan2_nonneg, rescale, sin_cos, sqrt0, written_out
from ._shapes import prepare, quats

_AXIS = {"x": 0, "y": 1, "z": 2}


def _parse(fn: str, seq: str) -> tuple[list[int], bool]:
    """Axis indices in the order the rotations apply, and whether `seq` is extrinsic."""
    if not isinstance(seq, str) or not (re.fullmatch(r"[xyz]{3}", seq) or re.fullmatch(r"[XYZ]{3}", seq)):
        raise ValueError(f"jaxquat.{fn}: seq must be 3 of 'xyz' (extrinsic) or of 'XYZ' (intrinsic), got {seq!r}.")
    if seq[0].lower() == seq[1].lower() or seq[1].lower() == seq[2].lower():
        raise ValueError(f"jaxquat.{fn}: consecutive axes of seq must differ, got {seq!r}.")
    return [_AXIS[c] for c in seq.lower()], seq.islower()


def _elementary(axis: int, sin_h, cos_h):
    zero = jnp.zeros_like(sin_h)
    v = [zero, zero, zero]
    v[axis] = sin_h
    return (cos_h, *v)


@public(static=("seq",))
def from_euler(angles: ArrayLike, seq: str) -> Quat:
    """Quaternion from Euler angles `(..., 3)` (radians), shape `(..., 4)`.

    `seq` as in SciPy's `Rotation.from_euler`: lower case for extrinsic rotations (about the
    fixed axes), upper case for intrinsic (about the moving axes), e.g. `"xyz"` is
    `R = Rz(γ) Ry(β) Rx(α)` and `"XYZ"` is `R = Rx(α) Ry(β) Rz(γ)`; all 12 sequences
    (6 Tait–Bryan such as `"zyx"`, 6 proper Euler such as `"zxz"`).

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> q = jq.from_euler(jnp.array([jnp.pi / 2, 0.0, 0.0]), "zyx")
        >>> print(q)
        [0.7071 0.     0.     0.7071]
    """
    axes, extrinsic = _parse("from_euler", seq)
    angles = prepare("from_euler", angles=(angles, 3))
    # float32: the polynomial sin/cos for half-angles below SINCOS_LIMIT (XLA's do not vectorise)
    sin_h, cos_h = sin_cos(0.5 * angles)
    parts = [_elementary(a, sin_h[..., n], cos_h[..., n]) for n, a in enumerate(axes)]
    first, second, third = parts if not extrinsic else parts[::-1]
    return C.stack(*C.hamilton(C.hamilton(first, second), third))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _safe_atan2(y, x, scaled=False):
    """atan2 with a zero (not NaN) gradient at the origin (the gimbal-lock case).

    `scaled`: `(x, y)` are already rescaled, their squares safe (the rule skips its rescale).
    Through `atan2_nonneg` on `|y|` (float32: the Cephes polynomial; XLA:CPU's `atan2` dominated
    `to_euler`, 107 -> 65 ms at N = 1e6, jaxlie 80; float64: `jnp.arctan2`). `|y|` is taken as a select so
    that its derivative at `y = 0` is 1, not `jnp.abs`'s 0: the angle's derivative there is
    `1/x`, not 0.
    """
    origin = (y == 0) & (x == 0)
    neg = y < 0
    angle = atan2_nonneg(jnp.where(neg, -y, y), jnp.where(origin, jnp.ones_like(x), x))
    return jnp.where(origin, 0.0, jnp.where(neg, -angle, angle))


@_safe_atan2.defjvp
def _safe_atan2_jvp(scaled, primals, tangents):
    """`(x dy − y dx)/(x² + y²)`, 0 at the origin: autodiff of the polynomial's selects and
    divides made `to_euler`'s gradient 3x its forward (6x jaxlie's).

    On `(x, y)` rescaled by a power of two, `2^-k (x_s dy − y_s dx)/(x_s² + y_s²)`: the raw squares
    underflowed (read as the origin: a zero gradient below ~2^-59 in float32) or overflowed.
    """
    (y, x), (dy, dx) = primals, tangents
    ys, xs, unscale = (y, x, 1.0) if scaled else rescale(y, x)
    r2 = xs * xs + ys * ys
    origin = r2 == 0
    inv = jnp.where(origin, jnp.zeros_like(r2), 1.0 / jnp.where(origin, jnp.ones_like(r2), r2 * unscale))
    return _safe_atan2(y, x, scaled), (xs * dy - ys * dx) * inv


def _wrap(x):
    """`x ∈ [−2π, 2π]` into `[−π, π)`, exact (one select; `(x + π) % 2π − π` rounds and calls fmod)."""
    return jnp.where(x >= jnp.pi, x - 2 * jnp.pi, jnp.where(x < -jnp.pi, x + 2 * jnp.pi, x))


@public(static=("seq",))
def to_euler(q: ArrayLike, seq: str) -> Vec3:
    """Euler angles `(..., 3)` of the rotation, in SciPy's convention for `seq`.

    Ranges: first and third angle in `[−π, π)`; the second in `[0, π]` for proper Euler
    sequences and `[−π/2, π/2]` for Tait–Bryan ones. Direct method of Bernardes & Viollet (2022),
    as in SciPy (no matrix, no branching on values; works under `jit`).
    > E. Bernardes, S. Viollet, "Quaternion to Euler angles conversion: a direct, general and
    > computationally efficient method", PLoS ONE 17(11), 2022.

    Gimbal lock (second angle 0 or π, within 10 float eps): the third angle is set to 0 and the
    first carries the whole rotation about the merged axis, SciPy's convention. The rotation
    round-trips to rounding error: `from_euler(to_euler(q, s), s) == ±q`. Gradients are finite
    everywhere and correct away from gimbal lock (where the angles are not differentiable).
    Invariant to the scale of `q` at any magnitude (rescaled by a power of two first); the zero
    quaternion and NaN or inf components give NaN in all three angles. float16/bfloat16 are
    computed in float32 and rounded back.

    Examples:
        >>> import jaxquat as jq, jax.numpy as jnp
        >>> q = jq.from_euler(jnp.array([0.1, 0.2, 0.3]), "ZYX")
        >>> print(jq.to_euler(q, "ZYX").round(6))  # float32: a few ulps from the inputs
        [0.1 0.2 0.3]
    """
    (i, j, k), extrinsic = _parse("to_euler", seq)
    q = quats("to_euler", q=q)
    if jnp.finfo(q.dtype).bits < 32:
        # float16/bfloat16 in float32, rounded back: the gimbal-lock test is relative to the
        # dtype's eps, and bfloat16's (8e-3) sent rows 0.1 rad from lock down the locked branch
        # (a round trip off by 0.28 rad)
        return _to_euler(q.astype(jnp.float32), (i, j, k), extrinsic).astype(q.dtype)
    return _to_euler(q, (i, j, k), extrinsic)


def _to_euler(q, axes, extrinsic):
    i, j, k = axes
    if not extrinsic:
        i, j, k = k, j, i
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2
    if symmetric:
        # raw components: the atan2s are scale-invariant, and only the squares need the rescale
        w, *v = C.unstack(q)
        a, b, c, d = w, v[i], v[j], v[k] * sign
        na, nb, nc, nd, _ = rescale(a, b, c, d)
    else:
        # sums read by ~10 stages of the kernel, and by its derivative: written out once
        # (`written_out`; the gradient ran 3x faster, the forward level). They are sums of the
        # components rescaled by a power of two (`max |c|` in [1, 2)): sums of the raw ones fell
        # below the smallest normal number near 64 × it, and XLA:CPU flushed them to zero
        # (silently wrong angles, up to 2.3 rad)
        w, *v, _ = rescale(*C.unstack(q))
        a, b, c, d = written_out(w - v[j], v[i] + v[k] * sign, v[j] + w, v[k] * sign - v[i])
        na, nb, nc, nd = a, b, c, d
    cd, ab = sqrt0(nc * nc + nd * nd), sqrt0(na * na + nb * nb)
    second = 2.0 * _safe_atan2(cd, ab, True)  # both ≥ 0 (and both 0 only for zero or NaN input)
    half_sum, half_diff = _safe_atan2(b, a, not symmetric), _safe_atan2(d, c, not symmetric)
    tiny = 10 * float(jnp.finfo(q.dtype).eps) * (cd + ab)
    at_zero, at_pi = cd <= tiny, ab <= tiny
    regular = ~(at_zero | at_pi)
    locked = jnp.where(at_zero, 2.0 * half_sum, 2.0 * half_diff * (-1.0 if extrinsic else 1.0))
    first = jnp.where(regular, half_sum - half_diff, locked if extrinsic else 0.0)
    third = jnp.where(regular, half_sum + half_diff, 0.0 if extrinsic else locked)
    if not symmetric:
        third, second = third * sign, second - jnp.pi / 2
    first, third = _wrap(first), _wrap(third)  # `second` is in range already (a wrap sent π to −π)
    out = (first, second, third) if extrinsic else (third, second, first)
    # a² + b² + c² + d² is ‖q‖² (or 2‖q‖²): False for the zero quaternion and for NaN, which the
    # atan2s and the lock tests above would otherwise turn into finite angles
    valid = (cd + ab > 0) & (cd + ab < jnp.inf)  # inf components: NaN, not a finite wrong angle
    return C.stack(*(jnp.where(valid, x, jnp.nan) for x in out))
