"""Gradient steps on the rotation manifold: tangent gradients, the exponential retraction, optax.

A quaternion parameter lives on the unit sphere S³, a 3-dimensional manifold; a Euclidean step
`q − η ∇q` leaves it, and renormalising afterwards distorts the step (its length depends on how
far off the sphere it went, and an optimiser's per-coordinate scaling, as in Adam, mixes the
radial direction into the tangent one). jaxquat steps in the tangent space instead:

* the *tangent gradient* of a loss `L` at `q` is the gradient with respect to a rotation vector
  `δ` applied on the left, `g = ∂/∂δ L(exp(δ) q)|₀ = ½ vec(∇q L ⊗ q*)`, a `(..., 3)` array in
  the world frame (the same chart as `jaxquat.fit`'s iterative solvers);
* the *retraction* is the exponential map, `q ← exp(δ) q = from_rotvec(δ) ⊗ q`, which stays on
  the sphere (up to rounding, which a final normalisation removes: errors cannot accumulate);
* `riemannian(optimizer)` wraps any optax optimiser so that it sees tangent gradients, keeps its
  state (Adam's moments, momentum, …) in the 3-dimensional tangent coordinates, and returns
  updates that `optax.apply_updates` turns into retracted, unit quaternions.

Moments are kept in the world-frame coordinates of the Lie algebra and not parallel-transported
between steps (the usual "Lie-group Adam"); for the small steps an optimiser takes, transport
changes a moment by O(step) and does not affect convergence.

Rigid poses (`jaxquat.pose`, `(..., 7)` `[q, t]`) are leaves of their own kind: their tangent
gradient is the gradient with respect to a world-frame twist `ξ = [ω, v]` applied on the left,
`∂/∂ξ L(compose(pose.exp(ξ), T))|₀ = [½ vec(∇q L ⊗ q*) + t × ∇t L, ∇t L]`, a `(..., 6)` array,
and the retraction is `T ← compose(pose.exp(ξ), T)` (its `q` normalised).

Parameters may be any pytree: `mask` says which leaves are quaternions (`(..., 4)`, any batch
shape) or poses; the others (translations, scales, network weights) take ordinary Euclidean
steps. It is a pytree with the structure of the parameters (or a prefix of it) whose leaves are
`True` or `"quaternion"` (a quaternion leaf), `"pose"` (a pose leaf) or `False` (Euclidean); a
callable that returns one (as in `optax.masked`); or None: every leaf is a quaternion.

Example — a pose `{"q": (4,), "t": (3,)}` fitted with Adam:

    >>> import jax, jax.numpy as jnp, optax, jaxquat as jq
    >>> x = jax.random.normal(jax.random.key(0), (50, 3))
    >>> q_true, t_true = jq.from_axis_angle([0.0, 0.0, 1.0], 2.0), jnp.array([1.0, 2.0, 3.0])
    >>> y = jq.rotate(q_true, x) + t_true[None]
    >>> def loss(p):
    ...     return jnp.mean(jnp.sum((jq.rotate(p["q"], x) + p["t"][None] - y) ** 2, axis=-1))
    >>> mask = {"q": True, "t": False}
    >>> opt = jq.manifold.riemannian(optax.adam(0.05), mask=mask)
    >>> params = {"q": jq.identity(), "t": jnp.zeros(3)}
    >>> state = opt.init(params)
    >>> @jax.jit
    ... def step(params, state):
    ...     updates, state = opt.update(jax.grad(loss)(params), state, params)
    ...     return optax.apply_updates(params, updates), state
    >>> for _ in range(300):
    ...     params, state = step(params, state)
    >>> print(jq.angle_between(params["q"], q_true) < 1e-3, jnp.abs(jq.norm(params["q"]) - 1) < 1e-6)
    True True
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from . import _components as C
from ._algebra import conjugate, multiply, normalize
from ._rotvec import from_rotvec
from .pose._algebra import compose as _pose_compose
from .pose._explog import exp as _pose_exp

PyTree = Any
Mask = PyTree | Callable[[PyTree], PyTree] | None


_KINDS = ("quaternion", "pose")
_TANGENT_SIZE = {"quaternion": 3, "pose": 6}


def _kind(m) -> str:
    """A mask leaf as a leaf kind: "quaternion", "pose" or "euclidean"."""
    if isinstance(m, str):
        if m not in _KINDS + ("euclidean",):
            raise ValueError(f"jaxquat.manifold: a mask leaf must be a bool, 'quaternion' or 'pose', got {m!r}.")
        return m
    return "quaternion" if m else "euclidean"


def _full_mask(mask: Mask, params: PyTree) -> PyTree:
    """A kind per leaf of `params`, from a prefix pytree, a callable, or None (all quaternions)."""
    if mask is None:
        return jax.tree.map(lambda _: "quaternion", params)
    if callable(mask):
        mask = mask(params)
    return jax.tree.map(lambda m, sub: jax.tree.map(lambda _: _kind(m), sub), mask, params)


def _check_leaf(fn: str, kind: str, x) -> None:
    size = 4 if kind == "quaternion" else 7
    if jnp.ndim(x) < 1 or jnp.shape(x)[-1] != size:
        raise ValueError(
            f"jaxquat.manifold.{fn}: a leaf marked as a {kind} must have shape (..., {size}), "
            f"got shape {jnp.shape(x)}."
        )


def _tangent_of(g, q):
    """½ vec(g ⊗ q*): the gradient in the left rotation vector (exact for any non-zero q)."""
    _, x, y, z = C.hamilton(C.unstack(g), C.unstack(conjugate(q)))
    return 0.5 * jnp.stack([x, y, z], axis=-1)


def _pose_tangent_of(g, T):
    """`[½ vec(g_q ⊗ q*) + t × g_t, g_t]`: the gradient in the left twist of `exp(ξ) T`.

    To first order `exp(ξ) T = [q + ½ [0, ω] q, t + ω × t + v]`, and `g_t · (ω × t) = ω · (t × g_t)`.
    """
    g_t, t = C.unstack(g[..., 4:]), C.unstack(T[..., 4:])
    rot = _tangent_of(g[..., :4], T[..., :4]) + jnp.stack(C.cross(t, g_t), axis=-1)
    return jnp.concatenate([rot, g[..., 4:]], axis=-1)


def project(grads: PyTree, params: PyTree, mask: Mask = None) -> PyTree:
    """Tangent (Riemannian) gradients from Euclidean ones: `½ vec(∇q ⊗ q*)` on quaternion leaves.

    Quaternion leaves `(..., 4)` become `(..., 3)` (the gradient with respect to a world-frame
    rotation vector `δ` in `exp(δ) q`); pose leaves `(..., 7)` become `(..., 6)` (with respect to
    a world-frame twist `ξ` in `compose(pose.exp(ξ), T)`, see the module docstring); other leaves
    pass through unchanged.

    Examples:
        >>> import jax, jax.numpy as jnp, jaxquat as jq
        >>> q = jq.from_axis_angle([0.0, 0.0, 1.0], 0.5)
        >>> loss = lambda q: jq.angle_between_squared(q, jq.identity())  # θ²
        >>> print(jq.manifold.project(jax.grad(loss)(q), q).round(6))  # ∂θ²/∂δ = 2θ n̂
        [0. 0. 1.]
    """
    full = _full_mask(mask, params)

    def leaf(kind, g, x):
        if kind == "euclidean":
            return g
        _check_leaf("project", kind, x)
        return _tangent_of(g, x) if kind == "quaternion" else _pose_tangent_of(g, x)

    return jax.tree.map(leaf, full, grads, params)


def retract(params: PyTree, tangent: PyTree, mask: Mask = None) -> PyTree:
    """Move each quaternion leaf along its tangent vector: `q ← normalize(exp(δ) q)`.

    `exp(δ) = from_rotvec(δ)` rotates by `‖δ‖` about `δ̂` in the world frame; the result is unit
    (the normalisation only removes rounding). Pose leaves move along a `(..., 6)` twist,
    `T ← compose(pose.exp(ξ), T)` with `q` normalised. Other leaves take the Euclidean step `x + δ`.

    Examples:
        >>> import jax.numpy as jnp, jaxquat as jq
        >>> q = jq.manifold.retract(jq.identity(), jnp.array([0.0, 0.0, jnp.pi]))
        >>> print(q.round(6) + 0.0)
        [0. 0. 0. 1.]
    """
    full = _full_mask(mask, params)

    def leaf(kind, x, d):
        if kind == "euclidean":
            return x + d
        _check_leaf("retract", kind, x)
        size = _TANGENT_SIZE[kind]
        if jnp.shape(d)[-1:] != (size,):
            raise ValueError(
                f"jaxquat.manifold.retract: the tangent of a {kind} leaf must have shape (..., {size}), "
                f"got shape {jnp.shape(d)}."
            )
        if kind == "quaternion":
            return normalize(multiply(from_rotvec(d), x))
        moved = _pose_compose(_pose_exp(d), x)
        return jnp.concatenate([normalize(moved[..., :4]), moved[..., 4:]], axis=-1)

    return jax.tree.map(leaf, full, params, tangent)


def tangent_grad(fun: Callable, mask: Mask = None, *, has_aux: bool = False) -> Callable:
    """`jax.grad` on the manifold: `tangent_grad(f)(params, *args)` = `project(grad f, params)`.

    Examples:
        >>> import jax.numpy as jnp, jaxquat as jq
        >>> loss = lambda q: jq.angle_between_squared(q, jq.identity())
        >>> print(jq.manifold.tangent_grad(loss)(jq.from_axis_angle([1.0, 0.0, 0.0], 0.25)).round(6))
        [0.5 0.  0. ]
    """
    grad = jax.grad(fun, has_aux=has_aux)

    def wrapped(params, *args, **kwargs):
        out = grad(params, *args, **kwargs)
        if has_aux:
            g, aux = out
            return project(g, params, mask), aux
        return project(out, params, mask)

    return wrapped


def _tangent_zeros(params: PyTree, full: PyTree) -> PyTree:
    """Parameters as the optimiser sees them: the origin of each quaternion's (pose's) tangent chart."""

    def leaf(kind, x):
        if kind == "euclidean":
            return x
        return jnp.zeros(jnp.shape(x)[:-1] + (_TANGENT_SIZE[kind],), jnp.result_type(x))

    return jax.tree.map(leaf, full, params)


def riemannian(optimizer: optax.GradientTransformation, mask: Mask = None) -> optax.GradientTransformationExtraArgs:
    """Wrap an optax optimiser so that it steps quaternion (and pose) leaves on their manifold.

    The wrapped optimiser receives tangent gradients (`project`), keeps its state in the
    3-dimensional tangent coordinates, and its tangent step `δ` is retracted (`retract`); the
    returned updates are `retract(q, δ) − q` on quaternion and pose leaves, so the usual
    `optax.apply_updates(params, updates)` lands exactly on the retracted, unit quaternion. Other
    leaves are updated as by `optimizer` itself. `update` needs `params`. Inner transformations
    that read `params` (weight decay, …) see 0 for quaternion leaves: the current point is the
    origin of its tangent chart.

    Args:
        optimizer: any `optax.GradientTransformation` (`optax.adam(1e-2)`, a `chain`, …).
        mask: which leaves are quaternions or poses (see the module docstring); None: all
            leaves are quaternions.
    """
    inner = optax.with_extra_args_support(optimizer)

    # optax's own arithmetic (Adam's bias correction `b1 ** count`) mixes Python floats with int32
    # counters, which `jax_numpy_dtype_promotion="strict"` rejects; only optax runs under "standard".
    def init(params):
        with jax.numpy_dtype_promotion("standard"):
            return inner.init(_tangent_zeros(params, _full_mask(mask, params)))

    def update(grads, state, params=None, **extra):
        if params is None:
            raise ValueError("jaxquat.manifold.riemannian: `update` needs `params` (the current quaternions).")
        full = _full_mask(mask, params)
        tangent_grads = project(grads, params, full)
        with jax.numpy_dtype_promotion("standard"):
            steps, state = inner.update(tangent_grads, state, _tangent_zeros(params, full), **extra)
        moved = retract(params, steps, full)
        updates = jax.tree.map(lambda m, new, x, d: d if m == "euclidean" else new - x, full, moved, params, steps)
        return updates, state

    return optax.GradientTransformationExtraArgs(init, update)
