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
from ._safe import atan2_nonneg, rescale, rescale_with_scale, sin_cos, sqrt0, written_out
from ._shapes import in_float32_if_half, prepare, quats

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


def _safe_atan2(y, x):
    """atan2 that is 0 at the origin (the gimbal-lock case), through `atan2_nonneg` on `|y|`
    (float32: the Cephes polynomial; XLA:CPU's `atan2` dominated `to_euler`, 107 -> 65 ms at
    N = 1e6, jaxlie 80; float64: `jnp.arctan2`). Its derivative is `to_euler`'s rule's."""
    origin = (y == 0) & (x == 0)
    neg = y < 0
    angle = atan2_nonneg(jnp.where(neg, -y, y), jnp.where(origin, jnp.ones_like(x), x))
    return jnp.where(origin, 0.0, jnp.where(neg, -angle, angle))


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
    # float16/bfloat16 in float32, rounded back: the gimbal-lock test is relative to the dtype's
    # eps, and bfloat16's (8e-3) sent rows 0.1 rad from lock down the locked branch (a round trip
    # off by 0.28 rad)
    return in_float32_if_half(lambda q: _to_euler_rule(q, (i, j, k), extrinsic), quats("to_euler", q=q))


def _layout(axes, extrinsic):
    """`(i, j, k, sign, symmetric)` of Bernardes & Viollet's method for the sequence's axes."""
    i, j, k = axes
    if not extrinsic:
        i, j, k = k, j, i
    symmetric = i == k
    if symmetric:
        k = 3 - i - j
    return i, j, k, (i - j) * (j - k) * (k - i) // 2, symmetric


def _abcd(components, layout):
    """The method's `(a, b, c, d)`: linear in the components (so in their tangents too)."""
    i, j, k, sign, symmetric = layout
    w, *v = components
    if symmetric:
        return w, v[i], v[j], v[k] * sign
    return w - v[j], v[i] + v[k] * sign, v[j] + w, v[k] * sign - v[i]


def _lock_tests(cd, ab):
    """`(at_zero, at_pi, regular, valid)` from the rescaled norms `cd`, `ab`, for the kernel and its rule.

    Gimbal lock within 10 eps of the second angle's 0 or π. `valid`: `a² + b² + c² + d²` is `‖q‖²`
    (or 2‖q‖²), so it is False for the zero quaternion, NaN and inf components, which the atan2s
    and the lock tests would otherwise turn into finite angles.
    """
    tiny = 10 * float(jnp.finfo(cd.dtype).eps) * (cd + ab)
    at_zero, at_pi = cd <= tiny, ab <= tiny
    return at_zero, at_pi, ~(at_zero | at_pi), (cd + ab > 0) & (cd + ab < jnp.inf)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def _to_euler_rule(q, axes, extrinsic):
    return _to_euler(q, axes, extrinsic)


@_to_euler_rule.defjvp
def _to_euler_jvp(axes, extrinsic, primals, tangents):
    """The angles' tangents from `(a, b, c, d)` and eight per-row factors.

    With `(a, b, c, d)` from `q` and `dq` rescaled by one power of two (`rescale_with_scale`:
    raw squares underflow or overflow at extreme magnitudes), `r₁ = a² + b²`, `r₂ = c² + d²`:
    `d half_sum = (a db − b da)/r₁`, `d half_diff = (c dd − d dc)/r₂` and
    `d second = 2 (√r₁/√r₂ (c dc + d dd) − √r₂/√r₁ (a da + b db))/(r₁ + r₂)`, each factor 0
    where its divisor is 0 (at the lock, where the angles are not differentiable, and for the
    zero quaternion), the selects of the lock and of invalid input as in `_to_euler`.

    `(a, b, c, d)` are written out once (`written_out`), so the four columns of the gradient
    read them instead of recomputing them from `q`. Autodiff through the kernel (the atan2 rules,
    square roots and selects) ran 26 passes over the rows: `to_euler(q, "xyz")`'s gradient took
    4.8x its forward and 2.7x jaxlie's gradient; now ~0.5x and ~0.5-0.7x (N = 1e6 float32).
    The rule is plain `jnp`, so it is differentiated again for Hessians.
    """
    (q,), (dq,) = primals, tangents
    out = _to_euler_rule(q, axes, extrinsic)
    layout = _layout(axes, extrinsic)
    *c, _, scale = rescale_with_scale(*C.unstack(q))
    a, b, c, d = written_out(*_abcd(c, layout))
    r1, r2 = a * a + b * b, c * c + d * d
    ab, cd = sqrt0(r1), sqrt0(r2)
    inv = lambda x: jnp.where(x == 0, jnp.zeros_like(x), 1.0 / jnp.where(x == 0, jnp.ones_like(x), x))  # noqa: E731
    i1, i2, i12 = inv(r1), inv(r2), 2.0 * inv(r1 + r2)
    k2, k1 = i12 * ab * inv(cd), i12 * cd * inv(ab)
    at_zero, at_pi, regular, valid = _lock_tests(cd, ab)
    # Factors the selects below drop are set to 0 here, so a zero cotangent never meets an inf or
    # NaN one in reverse mode (0 · inf = NaN): at the lock `1/r₁` of a subnormal r₁ overflows on
    # backends that keep subnormals, and invalid input (NaN, inf, zero) gives NaN factors.
    keep_sum, keep_diff = valid & ~at_pi, valid & ~at_zero
    zero = jnp.zeros_like(r1)
    fa1, fb1 = (jnp.where(keep_sum, x, zero) for x in (a * i1, b * i1))
    fc2, fd2 = (jnp.where(keep_diff, x, zero) for x in (c * i2, d * i2))
    fc, fd, fa, fb = (jnp.where(valid, x, zero) for x in (c * k2, d * k2, a * k1, b * k1))
    da, db, dc, dd = _abcd([x * scale for x in C.tangent_components(dq)], layout)
    d_sum = fa1 * db - fb1 * da
    d_diff = fc2 * dd - fd2 * dc
    d_second = fc * dc + fd * dd - fa * da - fb * db
    locked = jnp.where(at_zero, 2.0 * d_sum, 2.0 * d_diff * (-1.0 if extrinsic else 1.0))
    first = jnp.where(regular, d_sum - d_diff, locked if extrinsic else zero)
    third = jnp.where(regular, d_sum + d_diff, zero if extrinsic else locked)
    if not layout[4]:
        third = third * layout[3]
    tan = (first, d_second, third) if extrinsic else (third, d_second, first)
    return out, C.stack(*(jnp.where(valid, x, zero) for x in tan))


def _to_euler(q, axes, extrinsic):
    i, j, k, sign, symmetric = _layout(axes, extrinsic)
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
    second = 2.0 * _safe_atan2(cd, ab)  # both ≥ 0 (and both 0 only for zero or NaN input)
    half_sum, half_diff = _safe_atan2(b, a), _safe_atan2(d, c)
    at_zero, at_pi, regular, valid = _lock_tests(cd, ab)
    locked = jnp.where(at_zero, 2.0 * half_sum, 2.0 * half_diff * (-1.0 if extrinsic else 1.0))
    first = jnp.where(regular, half_sum - half_diff, locked if extrinsic else 0.0)
    third = jnp.where(regular, half_sum + half_diff, 0.0 if extrinsic else locked)
    if not symmetric:
        third, second = third * sign, second - jnp.pi / 2
    first, third = _wrap(first), _wrap(third)  # `second` is in range already (a wrap sent π to −π)
    out = (first, second, third) if extrinsic else (third, second, first)
    return C.stack(*(jnp.where(valid, x, jnp.nan) for x in out))
