"""Run by tests/test_sharding.py in a subprocess with 4 host devices (XLA_FLAGS must be set
before JAX starts, hence the subprocess). Usage: python sharding_check.py Explicit Auto (either or both)

For each batched function: jit it on inputs sharded over the batch with NamedSharding, and
check (1) the result equals the unsharded call, (2) every output is still sharded over the batch
(Auto meshes: every computed output; constants such as `steps = 0` are replicated, see README),
(3) the compiled program contains no all-gather (no device ever holds the whole batch).
Prints one line per case and exits non-zero on the first failure.
"""

import sys

# The caller sets XLA_FLAGS=--xla_force_host_platform_device_count=4 in this process's
# environment. This file must not set it itself: pytest's --doctest-modules imports every module
# under tests/, and an os.environ change here leaked 4 fake devices into every test worker and,
# through them, into the notebook kernels (see conftest.collect_ignore).
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import AxisType, NamedSharding
from jax.sharding import PartitionSpec as P

import jaxquat as jq

CONSTANT_UNDER_AUTO = {"scale", "converged", "steps", "translation"}  # fields that are constants for some fits


def main(axis_types: list[str]) -> None:
    assert jax.device_count() == 4, f"run with XLA_FLAGS=--xla_force_host_platform_device_count=4: {jax.devices()}"
    k = jax.random.split(jax.random.key(0), 4)
    B, M, K = 64, 12, 6
    src = jax.random.normal(k[0], (B, M, 3))
    q_true = jq.random(k[1], (B,))
    tgt = 2.0 * jq.rotate(q_true[:, None], src) + 0.01 * jax.random.normal(k[2], (B, M, 3))
    keys, times = jq.random(k[3], (B, K)), jnp.linspace(0.0, 1.0, K)
    query = jnp.linspace(-0.1, 1.1, 4 * B)
    a, b = jq.random(k[0], (4 * B,)), jq.random(k[1], (4 * B,))
    # argument shardings: "b" over the batch, "r" replicated
    cases = {
        "multiply": (jq.multiply, (a, b), "bb"),
        "slerp": (jq.slerp, (a, b, query), "bbb"),
        "rotate": (jq.rotate, (a, src[:, 0].repeat(4, 0)), "bb"),
        "to_matrix": (jq.to_matrix, (a,), "b"),
        "from_9d": (jq.from_9d, (src[:, :3].reshape(B, 9),), "b"),
        "mean": (jq.mean, (keys,), "b"),
        "fit.rotation": (jq.fit.rotation, (src, tgt), "bb"),
        "fit.pose(scale)": (lambda s, t: jq.fit.pose(s, t, scale=True), (src, tgt), "bb"),
        "fit.pose(cauchy)": (lambda s, t: jq.fit.pose(s, t, loss="cauchy"), (src, tgt), "bb"),
        "fit.pose(levenberg-marquardt)": (lambda s, t: jq.fit.pose(s, t, solver="levenberg-marquardt"), (src, tgt), "bb"),
        "interpolate(trajectories)": (lambda t, q, x: jq.interpolate(t, q, x, method="spline"), (times, keys, query[:5]), "rbr"),
        "interpolate(queries)": (lambda t, q, x: jq.interpolate(t, q, x, method="squad"), (times, keys[0], query), "rrb"),
    }
    # the unsharded reference once per case, shared by the mesh types (one subprocess for both
    # halved what the two spent compiling the references and starting JAX)
    expected = {name: fn(*args) for name, (fn, args, _) in cases.items()}
    for axis_type in axis_types:
        mesh = jax.make_mesh((4,), ("batch",), axis_types=(getattr(AxisType, axis_type),))
        placement = {"b": NamedSharding(mesh, P("batch")), "r": NamedSharding(mesh, P())}
        with jax.set_mesh(mesh):
            for name, (fn, args, shardings) in cases.items():
                sharded = tuple(jax.device_put(x, placement[s]) for x, s in zip(args, shardings))
                _check(axis_type, name, jax.jit(fn).lower(*sharded).compile(), sharded, expected[name])


def _check(axis_type, name, compiled, sharded, expected):
    got = compiled(*sharded)
    flat_got = jax.tree_util.tree_flatten_with_path(got)[0]
    for (path, g), e in zip(flat_got, jax.tree.leaves(expected)):
        field = jax.tree_util.keystr(path).strip(".")
        if field != "steps":  # iteration counts may differ where rounding moves a stopping test
            np.testing.assert_allclose(np.asarray(g), np.asarray(e), rtol=1e-5, atol=1e-5, err_msg=f"{name}{field}")
        spec = tuple(g.sharding.spec) if isinstance(g.sharding, NamedSharding) else ()
        sharded_ok = "batch" in spec
        if not sharded_ok and not (axis_type == "Auto" and field in CONSTANT_UNDER_AUTO):
            raise AssertionError(f"{axis_type} {name}{field}: output not sharded over the batch ({g.sharding})")
    assert "all-gather" not in compiled.as_text(), f"{axis_type} {name}: the compiled program gathers the batch"
    print(f"{axis_type} {name}: equal, sharded, no all-gather")


if __name__ == "__main__":
    main(sys.argv[1:])
