"""Public functions run as one compiled program, eager or under a transformation.

Called eagerly, a jnp function runs op by op: every op is dispatched, and compiled once per shape,
on its own, so a first eager `slerp` cost 1.7 s and every later call tens of dispatches. Wrapped
here, an eager call of a public function traces and compiles one program, and later calls with
the same shapes and dtypes dispatch it once.

The same holds under transformations, because the wrapper is `jax.jit` there too:

- an eager `jax.grad` (or `jvp`, `vmap`, `hessian`) of a public function compiles its forward and
  backward programs once each, instead of running every op of both passes on its own. Measured for
  `jax.grad(angle_between)` on one pair (float32, 2-core host): 4.6 s -> 1.5 s on the first call
  (67 -> 5 programs compiled) and 0.44 s -> 0.012 s on every later one; its eager `vmap` 5.8 -> 1.3 s.
- inside a user's `jit`, the function is a nested call in the traced program, which XLA inlines
  before it optimises, so the compiled program is the one the unwrapped function gives; its trace
  is cached per shape, so a program calling it many times traces it once.

Two kinds of argument cannot be traced: options that select code (strings, flags: `static`) and
value checks that raise a `ValueError` on concrete input (`check`, run on the arguments as given,
before tracing; see `_checks`). Everything else — arrays, and Python scalars such as `slerp`'s
`t` — is traced, so a new value never compiles again.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import small_call, with_cpu_loop_emitters


def _array_or_as_is(x):
    """A list (of numbers, or of arrays) becomes one array: traced, a list would be one scalar per entry."""
    if not isinstance(x, list):
        return x
    if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x)):
        return jnp.asarray(x)  # a list holding a user's tracers: stacked into the caller's program
    return np.asarray(x)


def public(*, static: tuple[str, ...] = (), check: Callable | None = None, loop_emitters: bool = False):
    """Decorator: calls of `fn` go through `jax.jit(fn, static_argnames=static)`, after `check`.

    Top-level calls on the CPU backend compile with XLA:CPU's loop emitters
    (`_compile.with_cpu_loop_emitters`): with `loop_emitters`, always (the eigen-solver's users,
    which compile in half the time that way and run as fast), and small calls also without LLVM's
    optimisations (`_compile.CPU_QUICK_COMPILE_OPTIONS`: from_matrix compiles 0.77 -> 0.24 s at
    10³ rows); otherwise when the call is small (`_compile.small_call`), where compile time is all
    a first call costs.
    """

    def wrap(fn):
        if loop_emitters:  # small calls also skip LLVM's optimisations (`_compile.CPU_QUICK_COMPILE_OPTIONS`)
            jitted = with_cpu_loop_emitters(fn, quick_when=small_call, static_argnames=static)
        else:
            jitted = with_cpu_loop_emitters(fn, when=small_call, static_argnames=static)

        @functools.wraps(fn)
        def call(*args, **kwargs):
            if check is not None:
                check(*args, **kwargs)
            args = tuple(_array_or_as_is(x) for x in args)
            kwargs = {k: _array_or_as_is(v) for k, v in kwargs.items()}
            return jitted(*args, **kwargs)

        call.jitted = jitted  # for tests
        return call

    return wrap
