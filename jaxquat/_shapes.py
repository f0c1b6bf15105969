"""Input conversion and trace-time shape checks shared by every public function.

Policy (see README, "Conventions"):
* inputs go through `jnp.asarray`; integer and boolean inputs become the default float dtype;
  floating inputs keep their dtype (float32 stays float32, float64 stays float64);
* a wrong trailing dimension, or leading axes that do not broadcast, raise `ValueError` at
  trace time naming the function, the argument and the shape received.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def float_dtype(*values) -> jnp.dtype:
    """The floating dtype the arguments compute in (JAX promotion; ints -> default float)."""
    values = [v if isinstance(v, (int, float)) else jnp.asarray(v) for v in values]
    dtype = jnp.result_type(*values)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return dtype


def in_float32_if_half(fn, *arrays):
    """`fn(*arrays)`, computed in float32 and rounded back when the arrays are float16/bfloat16.

    For kernels with a test relative to the dtype's eps (an antipodal switch, an orthogonality
    test, an eigen-solver's tolerances, a lock test): at bfloat16's eps (2^-7) such a test sends
    ordinary inputs down the wrong branch. `shortest_arc` took 3 % of random bfloat16 pairs for
    antiparallel (`1 + u·v ≤ 8 eps`) and returned a half-turn about an arbitrary axis, up to 1 rad
    off; `from_matrix` passed matrices 50 % off orthogonal as rotations (0.65 rad off the nearest
    one). Other dtypes are passed through unchanged.
    """
    dtype = jnp.result_type(*arrays)
    if not jnp.issubdtype(dtype, jnp.floating) or jnp.finfo(dtype).bits >= 32:
        return fn(*arrays)
    out = fn(*(jnp.asarray(a, jnp.float32) for a in arrays))
    return jax.tree.map(lambda x: x.astype(dtype), out)


def as_arrays(*values):
    """Array-likes as arrays, None and arrays as they are: for arguments crossing a jit boundary
    (`eqx.filter_jit` would make a Python list a static argument)."""
    return tuple(v if v is None or isinstance(v, (jax.Array, np.ndarray)) else jnp.asarray(v) for v in values)


def as_floats(*values):
    """Convert every value to one common floating dtype."""
    dtype = float_dtype(*values)
    return tuple(jnp.asarray(v, dtype=dtype) for v in values)


def _check_tail(fn: str, name: str, x, tail: tuple[int, ...]) -> None:
    if x.ndim < len(tail) or tuple(x.shape[x.ndim - len(tail) :]) != tail:
        dims = ", ".join(str(d) for d in tail)
        raise ValueError(
            f"jaxquat.{fn}: `{name}` must have shape (..., {dims}), got shape {tuple(x.shape)}."
        )


def check_last(fn: str, name: str, x, size: int, *, rank: int = 1) -> None:
    """Require `x.shape[-rank:] == (size,) * rank` (raises ValueError naming fn and name)."""
    _check_tail(fn, name, jnp.asarray(x), (size,) * rank)


def batch_shape(fn: str, **leading) -> tuple[int, ...]:
    """Broadcast the leading (batch) shapes of the named arguments, or raise ValueError."""
    try:
        return tuple(np.broadcast_shapes(*(tuple(s) for s in leading.values())))
    except ValueError:
        got = ", ".join(f"`{k}` batch shape {tuple(s)}" for k, s in leading.items())
        raise ValueError(f"jaxquat.{fn}: batch shapes do not broadcast: {got}.") from None


def prepare(fn: str, **specs):
    """Convert, check and broadcast named arguments to one float dtype and one batch shape.

    Each spec is `(value, trailing)` with `trailing` the required trailing shape: an int `n`
    for `(..., n)`, `()` for per-element scalars such as angles or times, `(3, 3)` for matrices.
    The arrays come back broadcast to the common batch shape, so the rank-promotion-free
    arithmetic inside never relies on implicit broadcasting.
    """
    trailing = {k: (t,) if isinstance(t, int) else tuple(t) for k, (_, t) in specs.items()}
    arrays = as_floats(*(v for v, _ in specs.values()))
    for (name, tail), x in zip(trailing.items(), arrays):
        if tail:
            _check_tail(fn, name, x, tail)
    batch = batch_shape(fn, **{k: x.shape[: x.ndim - len(trailing[k])] for k, x in zip(specs, arrays)})
    out = tuple(jnp.broadcast_to(x, batch + trailing[k]) for k, x in zip(specs, arrays))
    return out if len(out) > 1 else out[0]


def quats(fn: str, **named):
    """`prepare` for arguments that are all quaternions `(..., 4)`."""
    return prepare(fn, **{k: (v, 4) for k, v in named.items()})
