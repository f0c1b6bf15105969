"""Shared test helpers: tolerances by dtype, NaN-aware and sign-aware comparisons, samplers."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxquat._safe import series_threshold

# Absolute tolerances for values, keyed by dtype (lax_numpy_test.py style).
# The suite's compile-speed XLA flags (their values are set in conftest.py): the notebook kernels
# take them from the environment conftest.py made, the compiled_rounding subprocesses strip them.
COMPILE_SPEED_FLAGS = ("xla_backend_optimization_level", "xla_llvm_disable_expensive_passes",
                       "xla_cpu_use_fusion_emitters")


def compile_speed_flags(xla_flags: str) -> list[str]:
    """The compile-speed flags among `xla_flags` (an XLA_FLAGS string), in their order."""
    return [f for f in xla_flags.split() if f.lstrip("-").partition("=")[0] in COMPILE_SPEED_FLAGS]


TOL = {np.dtype("float32"): 2e-6, np.dtype("float64"): 1e-14}


def tol(dtype, scale: float = 1.0) -> float:
    return TOL[np.dtype(dtype)] * scale


def assert_close(actual, expected, atol, rtol=0.0):
    """allclose that first asserts the actual value has no NaN/inf."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert np.all(np.isfinite(actual)), f"non-finite values: {actual}"
    np.testing.assert_allclose(actual, expected, atol=atol, rtol=rtol)


def assert_quat_close(actual, expected, atol):
    """Equality of orientations: q and -q are the same rotation."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    sign = np.where(np.sum(actual * expected, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    assert_close(actual, sign * expected, atol)


def check_grads_as_used(f, args, **tolerances):
    """`check_grads` of a composite function at second order the way users differentiate it twice.

    First derivatives in both modes (`jvp`, `vjp`), then the derivative of the reverse-mode
    gradient in forward mode: `jax.hessian` is `jacfwd(jacrev(f))`. Full `check_grads(order=2,
    modes=("fwd", "rev"))` adds reverse-over-forward and the other two second-order pairs, ~3x the
    time (the suite's slowest tests on 2 cores), for composites of primitives whose own rules
    already pass the full order-2 check in test_gradient_contract.py / test_gradient_rules.py.
    """
    from jax import vjp
    from jax.test_util import check_grads

    check_grads(f, args, order=1, modes=("fwd", "rev"), **tolerances)

    def gradient(*a):  # the cotangent pulled back from the output itself: a fixed direction
        out, pullback = vjp(f, *a)
        return pullback(out)

    check_grads(gradient, args, order=1, modes=("fwd",), **tolerances)


def axis_angle_np(axis, angle):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.broadcast_to(np.asarray(angle, dtype=np.float64), axis.shape[:-1])
    return np.concatenate([np.cos(angle / 2)[..., None], np.sin(angle / 2)[..., None] * axis], -1)


def np_multiply(a, b):
    """Hamilton product in float64 NumPy (an independent reference for building test data)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    w = a[..., 0] * b[..., 0] - np.sum(a[..., 1:] * b[..., 1:], -1)
    v = a[..., :1] * b[..., 1:] + b[..., :1] * a[..., 1:] + np.cross(a[..., 1:], b[..., 1:])
    return np.concatenate([w[..., None], v], -1)


def scipy_rotation(q):
    """SciPy Rotation from scalar-first quaternions (SciPy is scalar-last)."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def from_scipy(r: Rotation):
    xyzw = r.as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def switch_angles(dtype) -> list[float]:
    """Rotation angles θ at which some Taylor branch of jaxquat switches, for float `dtype`.

    The series variable `s` switches at `s0 = eps**(1/4)`; depending on the function `s` is
    the squared half angle (exp), tan² of the half angle (log, angle, the slerp ω), or the
    squared 4D angle ω = θ/2 (slerp's sinc terms).
    """
    r = np.sqrt(series_threshold(dtype))
    return sorted({2 * r, 2 * np.arctan(r), 4 * np.arctan(r)})


def special_angles(dtype) -> list[float]:
    """The special points of the gradient contract, switch points just below and above."""
    points = [0.0, 1e-12, 1e-8, 1e-3, 0.5, np.pi - 1e-6]
    for a in switch_angles(dtype):
        points += [a * (1 - 1e-3), a * (1 + 1e-3)]
    return points


# --- hypothesis strategies, biased to the singular points -----------------------------------
_SPECIAL = [0.0, 1e-12, 1e-8, 1e-4, np.pi - 1e-6, np.pi]


def angles():
    return st.one_of(
        st.sampled_from(_SPECIAL),
        st.floats(0.0, np.pi),
        st.floats(-20.0, 0.0).map(np.exp),  # near identity, log-uniform
        st.floats(-20.0, 0.0).map(lambda x: np.pi - np.exp(x)),  # near pi
    )


def axes():
    return st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3)


@st.composite
def unit_quats(draw):
    q = axis_angle_np(draw(axes()), draw(angles()))
    return q if draw(st.booleans()) else -q


@st.composite
def quat_pairs(draw):
    """Pairs (a, b), b = a composed with a small/large/antipodal offset."""
    a = draw(unit_quats())
    d = axis_angle_np(draw(axes()), draw(angles()))
    b = np.array(
        [
            d[0] * a[0] - d[1:] @ a[1:],
            *(d[0] * a[1:] + a[0] * d[1:] + np.cross(d[1:], a[1:])),
        ]
    )
    return a, (b if draw(st.booleans()) else -b)


def examples(n: int) -> int:
    """Hypothesis examples for a property test: `n` with `--all`, a third of it (at least 4) in the
    quick tier (conftest.py: each example of a fit property compiles programs of its own shapes)."""
    return n if os.environ.get("JAXQUAT_ALL_TESTS") == "1" else max(4, n // 3)
