"""Public functions run as one compiled program when called on concrete arrays.

Called eagerly, a jnp function runs op by op: every op is dispatched, and compiled once per shape,
on its own, so a first eager `slerp` cost 1.7 s and every later call tens of dispatches. Wrapped
here, an eager call of a public function traces and compiles one program, and later calls with
the same shapes and dtypes dispatch it once.

Called on tracers — inside a user's `jit`, `vmap`, `grad` — the wrapper steps aside and the
function's ops are traced into the caller's program as before, so transformations see exactly the
same program with or without it (no nested call, no second compile of a transformed copy).

Two kinds of argument cannot be traced: options that select code (strings, flags: `static`) and
value checks that raise a `ValueError` on concrete input (`check`, run on the arguments as given,
before tracing; see `_checks`). Everything else — arrays, and Python scalars such as `slerp`'s
`t` — is traced, so a new value never compiles again.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import numpy as np


def _array_or_as_is(x):
    """A list (of numbers, or of arrays) becomes one array: traced, a list would be one scalar per entry."""
    return np.asarray(x) if isinstance(x, list) else x


def _traced(args, kwargs) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((args, kwargs)))


def public(*, static: tuple[str, ...] = (), check: Callable | None = None):
    """Decorator: eager calls of `fn` go through `jax.jit(fn, static_argnames=static)`, after `check`."""

    def wrap(fn):
        jitted = jax.jit(fn, static_argnames=static)

        @functools.wraps(fn)
        def call(*args, **kwargs):
            if check is not None:
                check(*args, **kwargs)
            if _traced(args, kwargs):
                return fn(*args, **kwargs)
            args = tuple(_array_or_as_is(x) for x in args)
            kwargs = {k: _array_or_as_is(v) for k, v in kwargs.items()}
            return jitted(*args, **kwargs)

        return call

    return wrap
