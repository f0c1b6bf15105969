"""Unit dual quaternions `(..., 8)` <-> poses: `q + ε ½ [0, t] q`, real part then dual part, scalar-first.

> Kavan et al., "Geometric skinning with approximate dual quaternion blending", ACM TOG 27(4),
> 2008, section 3 (the same layout as SciPy's `RigidTransform.as_dual_quat(scalar_first=True)`).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .. import _components as C
from .._public import public
from .._shapes import prepare
from ._algebra import Pose, conj, pack, split

DualQuat = Float[Array, "*batch 8"]


@public()
def to_dual_quaternion(T: ArrayLike) -> DualQuat:
    """Dual quaternion `[q, ½ [0, t] q]` of a pose, shape `(..., 8)` (real part first, scalar-first).

    A unit `q` gives a unit dual quaternion (real part unit, the parts orthogonal). `q` and
    `−q` give `dq` and `−dq`, the same motion.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.pose.to_dual_quaternion(jq.pose.from_parts(jq.identity(), [2.0, 0.0, 0.0])))
        [1. 0. 0. 0. 0. 1. 0. 0.]
    """
    T = prepare("pose.to_dual_quaternion", T=(T, 7))
    q, t = split(T)
    dual = C.hamilton((jnp.zeros_like(t[0]), *(0.5 * c for c in t)), q)
    return C.stack(*q, *dual)


@public()
def from_dual_quaternion(dq: ArrayLike) -> Pose:
    """Pose `[r, 2 vec(d r*)/‖r‖²]` of a dual quaternion `r + ε d`, shape `(..., 7)`.

    The real part `r` is kept as given (not normalised); dividing by `‖r‖²` makes the
    translation invariant to a common scale of `dq`, so `dq` and `c·dq` give the same motion.
    The scalar part of `d r*` (zero for a unit dual quaternion) is dropped. A zero real part
    gives NaN.

    Examples:
        >>> import jaxquat as jq
        >>> print(jq.pose.from_dual_quaternion([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]))
        [1. 0. 0. 0. 2. 0. 0.]
    """
    dq = prepare("pose.from_dual_quaternion", dq=(dq, 8))
    c = C.unstack(dq)
    r, d = c[:4], c[4:]
    k = 2.0 / C.sumsq(*r)
    _, x, y, z = C.hamilton(d, conj(r))
    return pack(r, (k * x, k * y, k * z))
