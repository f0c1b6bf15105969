"""Running batched functions on inputs sharded over a device mesh.

jaxquat's functions are batch-first `jnp` code, so on inputs sharded with
`jax.sharding.NamedSharding` JAX partitions them along the batch axes by itself (GSPMD with
`AxisType.Auto` meshes; sharding-in-types with `AxisType.Explicit`, the default of
`jax.make_mesh`). Two kinds of code do not partition under *Explicit* axes: gathers with
sharded indices (the keyframe lookup of `interpolate`) and third-party solvers that build their
own arrays (optimistix and lineax inside `fit`). For those, `batch_parallel` switches the mesh
axes to Auto for the duration of the call (`jax.sharding.auto_axes`), where XLA's partitioner
splits the batch as it does on an Auto mesh, and gives the outputs the inputs' batch sharding.
"""

from __future__ import annotations

import jax
from jax.sharding import AxisType


def explicit_spec(x, ndim: int) -> tuple | None:
    """The partition of the first `ndim` axes of `x` if it is sharded over an Explicit mesh axis
    (inside or outside `jit`); None when unsharded, replicated or on an Auto mesh (JAX
    partitions those by itself)."""
    sharding = getattr(jax.typeof(x), "sharding", None)
    mesh = getattr(sharding, "mesh", None)
    if mesh is None or mesh.empty or AxisType.Explicit not in tuple(mesh.axis_types):
        return None
    spec = tuple(sharding.spec) + (None,) * (x.ndim - len(sharding.spec))
    lead = spec[:ndim]
    return lead if any(s is not None for s in lead) else None


def explicit_mesh_in_context() -> bool:
    """Whether a mesh with Explicit axes is in context (`jax.set_mesh`), sharded inputs or not."""
    mesh = jax.sharding.get_abstract_mesh()
    return not mesh.empty and AxisType.Explicit in tuple(mesh.axis_types)


def batch_parallel(fn, out_spec):
    """Run `fn` with the mesh axes switched to Auto (GSPMD partitions it, as on an Auto mesh),
    its outputs sharded as `out_spec` (Explicit sharding only; see the module docstring)."""
    return jax.sharding.auto_axes(fn, out_sharding=out_spec)

