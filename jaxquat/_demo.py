"""The built-in demo behind `python -m jaxquat` (no arguments)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._algebra import angle, angle_between, from_axis_angle
from ._slerp import slerp


def slerp_demo(print_=print) -> None:
    """Interpolate between two orientations and show the gradient of slerp at ω = 0."""
    q0 = from_axis_angle(jnp.array([0.0, 0.0, 1.0]), 0.0)
    q1 = from_axis_angle(jnp.array([1.0, 1.0, 0.0]), 2.0)
    ts = jnp.linspace(0.0, 1.0, 6)
    path = slerp(q0, q1, ts)
    print_("slerp from the identity to 2 rad about (1, 1, 0)/√2:")
    print_("    t      w        x        y        z      angle from q0")
    for t, q, a in zip(ts, path, angle_between(q0, path)):
        w, x, y, z = (float(c) for c in q)
        print_(f"  {float(t):.1f}  {w:+.5f} {x:+.5f} {y:+.5f} {z:+.5f}   {float(a):.4f} rad")
    # At q0 == q1 the textbook weights sin((1-t)ω)/sin ω are 0/0 and autodiff gives NaN.
    jac = jax.jacfwd(slerp, argnums=(1, 2))(q1, q1, 0.3)
    print_("\nAt q0 == q1 (ω = 0):")
    print_(f"  d slerp / d t       = {jac[1]}   (exactly zero: the path does not move)")
    print_(f"  d slerp / d q1      = {jnp.diag(jac[0])} on the diagonal (t · I, the lerp limit)")
    e = from_axis_angle(jnp.array([1.0, 0.0, 0.0]), 0.0)
    naive_value = _naive_slerp(e, e, 0.3)
    naive_grad = jax.grad(lambda q: _naive_slerp(q, e, 0.3)[0])(e)
    print_(f"  the naive sin-ratio formula at q0 == q1 == identity: value {naive_value},")
    print_(f"  gradient {naive_grad}; jaxquat: value {slerp(e, e, 0.3)}")
    print_(f"  angle of the midpoint: {float(angle(slerp(q0, q1, 0.5))):.6f} rad (half of 2)")


def _naive_slerp(q0, q1, t):
    omega = jnp.arccos(jnp.clip(jnp.dot(q0, q1), -1.0, 1.0))
    return (jnp.sin((1 - t) * omega) * q0 + jnp.sin(t * omega) * q1) / jnp.sin(omega)
