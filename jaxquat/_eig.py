"""The top eigenpair of a symmetric matrix, with a derivative that ignores the other pairs.

`jnp.linalg.eigh`'s derivative divides by every eigenvalue gap `λᵢ − λⱼ`, so it is NaN or huge
when *lower* eigenvalues repeat (an isotropic point cloud, a mean of symmetric rotations),
although the top eigenvector is perfectly smooth there. First-order perturbation theory needs
only the top pair:

    dλ = vᵀ dA v,    dv = (λI − A)⁺ dA v = (λI − A + v vᵀ)⁻¹ (I − v vᵀ) dA v

(the added `v vᵀ` makes the matrix invertible without changing its action on the complement of
v). The rule calls `top_eigh` and `solve` again, so it is itself differentiable: Hessians go
through the same rule and never touch the lower eigenvectors. When the top eigenvalue repeats
(the problem has no unique answer) the derivative of v is set to 0; callers flag that case.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def _jacobi_rotation(a, v, p, q):
    """One Jacobi rotation zeroing a[p, q] (Golub & Van Loan, Alg. 8.5.1), on the whole batch."""
    apq, app, aqq = a[..., p, q], a[..., p, p], a[..., q, q]
    nonzero = apq != 0
    tau = (aqq - app) / jnp.where(nonzero, 2.0 * apq, 1.0)
    t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
    t = jnp.where(nonzero, t, 0.0)  # the smaller rotation angle, |θ| ≤ π/4
    c = (1.0 / jnp.sqrt(1.0 + t * t))[..., None]
    s = t[..., None] * c
    ap, aq = a[..., :, p], a[..., :, q]
    a = a.at[..., :, p].set(c * ap - s * aq).at[..., :, q].set(s * ap + c * aq)
    ap, aq = a[..., p, :], a[..., q, :]
    a = a.at[..., p, :].set(c * ap - s * aq).at[..., q, :].set(s * ap + c * aq)
    vp, vq = v[..., :, p], v[..., :, q]
    return a, v.at[..., :, p].set(c * vp - s * vq).at[..., :, q].set(s * vp + c * vq)


# jit: called eagerly, a fori_loop over a fresh closure would compile a new program every call
# (a kernel calling fit.pose in a loop ran out of memory maps that way); jitted, once per shape.
@functools.partial(jax.jit, static_argnames="sweeps")
def jacobi_eigh(a, sweeps: int | None = None):
    """Eigenvalues `(..., n)` (unsorted) and eigenvectors (columns) of symmetric `(..., n, n)`.

    Cyclic Jacobi in plain `jnp` on the whole batch: for the 4×4 matrices of Horn's method it is
    as accurate as LAPACK (quadratic convergence: 6 sweeps reach float64 rounding, 5 float32's),
    faster on XLA:CPU than the batched `syevd` custom call, partitions along a sharded batch like
    any elementwise code, and avoids a deadlock of that custom call's thread pool when several
    host devices share few cores (seen with jaxlib 0.10.2 and
    `--xla_force_host_platform_device_count`).
    """
    n = a.shape[-1]
    if sweeps is None:
        sweeps = 6 if jnp.finfo(a.dtype).bits > 32 else 5
    v = jnp.ones_like(a) * jnp.broadcast_to(jnp.eye(n, dtype=a.dtype), a.shape)  # keeps a's sharding

    def sweep(_, av):
        for p in range(n):
            for q in range(p + 1, n):
                av = _jacobi_rotation(*av, p, q)
        return av

    a, v = jax.lax.fori_loop(0, sweeps, sweep, (a, v))
    return jnp.diagonal(a, axis1=-2, axis2=-1), v


@jax.custom_jvp
def top_eigh(a):
    """`(λ_max, v, gap)` of symmetric `a` `(..., n, n)`: `v` unit (sign unspecified) and
    `gap = λ₁ − λ₂` (no derivative; it tells whether the top pair is unique)."""
    # LAPACK's batched eigh on one device; the Jacobi solver where several CPU devices share the
    # cores (the custom call's thread pool deadlocked there) -- decided at trace time.
    several_cpu_devices = jax.local_device_count() > 1 and jax.default_backend() == "cpu"
    w, u = jacobi_eigh(a) if several_cpu_devices else jnp.linalg.eigh(a)
    top = jnp.argmax(w, axis=-1)
    pick = jnp.broadcast_to(jnp.arange(a.shape[-1]), w.shape) == top[..., None]  # one-hot: no gather
    v = jnp.sum(jnp.where(pick[..., None, :], u, 0.0), axis=-1)
    lam = jnp.max(w, axis=-1)
    second = jnp.max(jnp.where(pick, -jnp.inf, w), axis=-1)
    return lam, v, lam - second


@top_eigh.defjvp
def _top_eigh_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    lam, v, gap = top_eigh(a)
    da = 0.5 * (da + jnp.swapaxes(da, -1, -2))
    dav = jnp.einsum("...ij,...j->...i", da, v)
    dlam = jnp.einsum("...i,...i->...", v, dav)
    n = a.shape[-1]
    simple = jax.lax.stop_gradient(gap) > n * jnp.finfo(a.dtype).eps * jnp.maximum(jnp.abs(lam), 1.0)
    eye = jnp.ones_like(a) * jnp.broadcast_to(jnp.eye(n, dtype=a.dtype), a.shape)  # keeps a's sharding
    b = lam[..., None, None] * eye - a + v[..., :, None] * v[..., None, :]
    b = jnp.where(simple[..., None, None], b, eye)
    dv = jnp.linalg.solve(b, (dav - v * dlam[..., None])[..., None])[..., 0]
    return (lam, v, gap), (dlam, jnp.where(simple[..., None], dv, 0.0), jnp.zeros_like(gap))
