import os

import jax
import jax.numpy as jnp
import pytest
from hypothesis import HealthCheck, settings

# A script run in a subprocess by test_sharding.py, not a test module: keep --doctest-modules from
# importing it into the workers.
collect_ignore = ["sharding_check.py"]

# Deterministic examples in CI; JIT compilation makes per-example deadlines meaningless.
settings.register_profile(
    "ci",
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "dev", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Free each module's compiled programs when it ends: a worker otherwise keeps thousands of
    executables alive, and with the notebook kernels beside it the machine ran out of memory."""
    yield
    jax.clear_caches()


@pytest.fixture(params=["float32", "float64"])
def dtype(request):
    """Run the test in float32 and in float64 (x64 enabled for the latter only)."""
    with jax.enable_x64(request.param == "float64"):
        yield jnp.dtype(request.param)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield
