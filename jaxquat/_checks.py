"""Value checks of public arguments: a `ValueError` when the value is concrete, a flag when traced.

A value problem (a negative weight, unsorted key times) cannot raise inside `jit`, where the
values are unknown. These helpers raise when the argument is concrete (eager calls, NumPy input:
the common case and the one where a message helps most), and otherwise return nothing: the
traced code then turns the same condition into NaN outputs and `converged=False` (see README,
"Numerical policies"). Concrete JAX arrays are reduced on their device and only the verdict
comes back, so the check costs one scalar transfer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import evaluated_context


def is_concrete(x) -> bool:
    """True for Python numbers, NumPy arrays and JAX arrays that are not being traced."""
    return not isinstance(x, jax.core.Tracer)


def _first(mask) -> int:
    return int(np.argmax(np.asarray(mask).reshape(-1)))


def check_nonnegative(fn: str, name: str, x) -> None:
    """Raise ValueError if a concrete `x` has a negative entry (NaN is let through: it
    propagates to NaN outputs, like any NaN input)."""
    if x is None or not is_concrete(x):
        return
    if isinstance(x, jax.Array) and evaluated_context():
        bad = bool(jnp.any(x < 0))
    else:  # NumPy, or a concrete array closed over inside a `jit` (where `jnp` stages: a tracer)
        bad = bool(np.any(np.asarray(x) < 0))
    if bad:
        flat = np.asarray(x).reshape(-1)
        i = _first(flat < 0)
        raise ValueError(f"jaxquat.{fn}: `{name}` must be non-negative, got {flat[i].item()!r} at flat index {i} "
                         f"(shape {tuple(np.shape(x))}).")


def check_positive(fn: str, name: str, x) -> None:
    """Raise ValueError unless a concrete `x` is > 0 everywhere (NaN fails)."""
    if not is_concrete(x):
        return
    a = np.asarray(x)
    if not np.all(a > 0):
        bad = a.reshape(-1)[_first(~(a > 0))].item()
        raise ValueError(f"jaxquat.{fn}: `{name}` must be > 0 (and not NaN), got {bad!r}.")


def check_increasing(fn: str, name: str, times) -> None:
    """Raise ValueError unless concrete `times` `(K,)` are strictly increasing and not NaN."""
    if not is_concrete(times):
        return
    t = np.asarray(times)
    if t.ndim != 1:
        return  # the caller's shape check reports it
    ok = t[1:] > t[:-1]
    if not np.all(ok):
        i = _first(~ok) + 1
        raise ValueError(f"jaxquat.{fn}: `{name}` must be strictly increasing (and not NaN): "
                         f"{name}[{i}] = {t[i].item()!r} follows {name}[{i - 1}] = {t[i - 1].item()!r}.")


def increasing(times):
    """The traced counterpart of `check_increasing`: a scalar bool, False for unsorted or NaN times."""
    return jnp.all(times[1:] > times[:-1])
