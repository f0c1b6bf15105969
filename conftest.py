"""Strict JAX settings for every test and doctest (optimistix does the same).

Strict dtype promotion catches constants written in the wrong dtype; rank promotion "raise"
catches reliance on implicit broadcasting. x64 is *not* enabled globally: the float32 code paths
(thresholds, series branches) are the ones most likely to be wrong, so tests opt in to float64
through the `dtype` fixture.

Compile time. The suite compiles thousands of small programs (check_grads, solvers) and runs each
on tiny inputs, so compiling dominates its time on 2 cores. The tests therefore compile with
`--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true` (no LLVM
optimisation passes: measured ~40 % less wall time on the heaviest tests) and
`--xla_cpu_use_fusion_emitters=false` (XLA:CPU's older loop emitters for fusions, which compile in
about half the time: 437 -> 269 s of CPU for test_gradient_contract.py + test_conversions.py), unless
XLA_FLAGS already names the optimisation level. These change how XLA:CPU generates code, not the
arithmetic the programs specify; tolerances cover the rounding differences (FMA contraction).
Subprocesses (notebooks, the sharding check, the CLI) inherit the setting. Benchmarks never use it.
"""

import os

_FAST_COMPILE = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
                 " --xla_cpu_use_fusion_emitters=false")
# The fast flags leave out LLVM's passes, and with them changes of rounding (FMA contraction,
# vectorised reductions) that users' programs see: tests asserting exact results that hold only if
# a formulation survives those changes (gradient exactly 0 at bit-identical inputs) are marked
# `compiled_rounding` and run in one subprocess compiled as users' programs are
# (tests/test_compiled_rounding.py, JAXQUAT_DEFAULT_COMPILER=1). Under the fast flags such a test
# passed on code that failed it under the default ones (metrics at antipodal pairs, stop 21).
DEFAULT_COMPILER = "JAXQUAT_DEFAULT_COMPILER"
FAST_COMPILE = ("xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", "")
                and not os.environ.get(DEFAULT_COMPILER))
if FAST_COMPILE:
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FAST_COMPILE).strip()

# One compilation cache per test run, shared by the pytest-xdist workers, the notebook kernels and
# the subprocesses (they inherit the environment). The suite recompiles the same small programs many
# times: each module ends with jax.clear_caches() (tests/conftest.py: memory), both workers compile
# the programs common to many tests, and eager check_grads compiles each primitive anew after a
# clear. Measured on five test modules in one process: 16 % less CPU time. A cached executable is the
# one XLA would compile again (the key is the program, the flags and the device), so results are the
# same. The directory is made by the controlling process and removed when it ends; a
# JAX_COMPILATION_CACHE_DIR set by the caller is used as it is.
_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ and "PYTEST_XDIST_WORKER" not in os.environ:
    import tempfile

    _OWN_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxquat-tests-xla-cache-")
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax  # noqa: E402  (XLA_FLAGS must be set before JAX starts)
import pytest  # noqa: E402

jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_platforms", "cpu")


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        import shutil

        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


# --- two tiers: the quick one (CI, the README's test command) and every test (`--all`) ----------
# The whole suite took 38 min on a 2-core AMD EPYC host (18-20 min on the 2-core Xeon of earlier
# runs), against CI's 20-minute limit; nearly all of it is tracing and compiling programs. The quick
# tier runs every test but those below, each of which repeats, in another dtype, solver or
# parametrisation, what a quick-tier test already checks; the quick tier's own equivalent is named.
# `python -m pytest -n auto --all` (or JAXQUAT_ALL_TESTS=1) runs everything; run it before a release.
ALL_TESTS = "JAXQUAT_ALL_TESTS"

# The float64 variants of tests run in both dtypes by the `dtype` fixture, except in these modules
# (the numerics whose float64 paths differ: thresholds, series branches, kernels, oracles).
_BOTH_DTYPES_IN_QUICK_TIER = {
    "test_gradient_contract.py", "test_mpmath.py", "test_eig.py", "test_kernels.py", "test_oracles_scipy.py",
    "test_slerp.py", "test_laws.py", "test_conversions.py", "test_input_policy.py",
}

SLOW = {  # node id -> what the quick tier runs instead
    "test_hostile_fit.py::test_a_robust_fits_weight_counts_as_repeating_the_point[jaxopt-gauss-newton]":
        "the levenberg-marquardt variant (the same residual function serves every iterative solver)",
    "test_hostile_fit.py::test_gradient_in_the_weights_through_jaxopt_robust_fits[jaxopt-gauss-newton]":
        "test_fit.py::test_implicit_gradients_of_iterative_fit_equal_closed_form_under_vmap[jaxopt-gauss-newton]"
        " (jaxopt's implicit gradient) and the same robust fit forward",
    "test_hostile_fit.py::test_gradient_in_the_weights_through_jaxopt_robust_fits[jaxopt-levenberg-marquardt]":
        "test_fit.py::test_implicit_gradients_of_iterative_fit_equal_closed_form_under_vmap[jaxopt-gauss-newton]"
        " (jaxopt's implicit gradient) and the same robust fit forward",
    "test_hostile_fit.py::test_gradient_in_the_weights_through_jaxopt_robust_fits[jaxopt-lbfgs]":
        "test_fit.py::test_implicit_gradients_of_iterative_fit_equal_closed_form_under_vmap[jaxopt-gauss-newton]"
        " (jaxopt's implicit gradient) and the same robust fit forward",
    "test_hostile_fit.py::test_iterative_solver_on_hostile_batch_and_zero_points[jaxopt-lbfgs]":
        "the same hostile batch for levenberg-marquardt (optimistix) and jaxopt-gauss-newton (jaxopt)",
    "test_hostile_fit.py::test_iterative_solver_on_hostile_batch_and_zero_points[jaxopt-levenberg-marquardt]":
        "the same hostile batch for levenberg-marquardt and jaxopt-gauss-newton",
    "test_hostile_fit.py::test_iterative_solver_on_hostile_batch_and_zero_points[dogleg]":
        "the same hostile batch for levenberg-marquardt and jaxopt-gauss-newton",
    "test_hostile_fit.py::test_iterative_solver_on_hostile_batch_and_zero_points[bfgs]":
        "the same hostile batch for levenberg-marquardt and jaxopt-gauss-newton",
    "test_hostile_fit.py::test_iterative_solver_on_hostile_batch_and_zero_points[gauss-newton]":
        "the same hostile batch for levenberg-marquardt and jaxopt-gauss-newton",
    "test_hostile_fit.py::test_half_precision_fits_compute_in_float32[float16]": "the bfloat16 variant",
    "test_hostile_fit.py::test_fit_gradient_at_tiny_scale_matches_finite_differences":
        "test_hostile_fit.py::test_eigen_gradients_are_scale_equivariant (every scale, both dtypes)",
    "test_hostile_fit.py::test_property_trajectory_ignores_padding_and_unsorted_keys_are_nan":
        "test_hostile_fit.py::test_trajectory_fit_unsorted_keys_and_shape_errors and the padded fits",
    "test_fit.py::test_eager_calls_compile_once_per_configuration":
        "none for the fits (test_public.py checks one program per eager call of the primitives)",
    "test_fit.py::test_robust_fit_recovers_rotation_with_30_percent_outliers[huber]": "the cauchy variant",
    "test_fit.py::test_robust_fit_recovers_rotation_with_30_percent_outliers[geman-mcclure]": "the cauchy variant",
    "test_fit.py::test_iterative_gradients_on_noise_free_padded_isotropic_data_equal_closed_form":
        "test_fit.py::test_implicit_gradients_of_iterative_fit_equal_closed_form_under_vmap and "
        "test_fit.py::test_gradient_finite_and_correct_for_isotropic_cube",
    "test_fit.py::test_gradient_through_the_trajectory_fit_is_finite":
        "the implicit gradients of fit.pose's iterative solvers (test_fit.py), the same optimistix adjoint",
    "test_fit.py::test_gradient_finite_and_correct_for_isotropic_cube":
        "test_fit.py::test_closed_form_gradients_match_finite_differences and "
        "test_sampling_mean.py::test_mean_gradient_finite_with_repeated_lower_eigenvalues",
    "test_docs_and_demo.py::test_readme_tour_runs":
        "the same calls in the docstrings' doctests and the notebooks; test_cli.py runs the README's demo",
    "test_sharding.py::test_batched_functions_on_four_host_devices":
        "notebooks/05_scale.ipynb, which shards a batch of fits over 4 host devices",
    "test_representations.py::test_6d_check_grads[1]": "the seed-0 variant",
    "test_fit.py::test_trust_region_solvers_do_not_stall_at_the_rounding_floor_of_the_loss":
        "test_fit.py::test_iterative_solvers_agree_with_closed_form[levenberg-marquardt] (a trust-region solver)",
    "test_fit.py::test_iterative_fit_from_the_closed_form_takes_one_solve_of_few_steps":
        "test_fit.py::test_float32_fit_from_the_closed_form_is_recognised_as_stationary",
    "test_fit.py::test_implicit_gradients_of_iterative_fit_equal_closed_form_under_vmap[jaxopt-gauss-newton]":
        "the levenberg-marquardt variant (optimistix); jaxopt-gauss-newton's forward fits",
    "test_fit.py::test_robust_fit_recovers_rotation_with_30_percent_outliers[cauchy]":
        "notebooks/03_pose_fitting.ipynb (robust fits of data with outliers) and "
        "test_hostile_fit.py::test_closed_form_and_robust_fits_on_hostile_batches[float32]",
    "test_hostile_fit.py::test_half_precision_fits_compute_in_float32[bfloat16]":
        "test_input_policy.py::test_half_precision_runs (float16 and bfloat16 through the primitives)",
    "test_hostile_fit.py::test_eigen_gradients_are_scale_equivariant[float32-fit.rotation]":
        "the fit.pose variant (the same top-eigenpair derivative)",
    "test_hostile_fit.py::test_eigen_gradients_are_scale_equivariant[float32-mean weights]":
        "the mean-quaternions variant (the same top-eigenpair derivative)",
    "test_interpolate.py::test_batched_trajectories_equal_vmap_and_jit[float32-squad]": "the slerp variant",
    "test_metrics.py::test_float32_gradients_match_float64": "test_metrics.py::test_gradients_match_finite_differences",
    "test_hostile_primitives.py::test_cone_gradients_still_match_finite_differences_near_the_special_points":
        "test_hostile_primitives.py::test_gradient_is_exactly_zero_at_a_match_in_every_mode and the gradient "
        "contract's check_grads of angle_between_squared",
    "test_gradient_rules.py::test_rules_match_finite_differences_to_second_order":
        "test_gradient_contract.py (check_grads of order 2 of every function these rules serve)",
    "test_interpolate.py::test_gradients_in_keys_times_and_query[squad]": "the slerp and spline variants",
    "test_docs_build.py::test_mkdocs_build_strict":
        "the doctests of every docstring, test_docs_build.py's coverage of the public API and the "
        "notebooks' runs",
    "test_pose_grads.py::test_float32_derivatives_match_float64":
        "the float64 check_grads of test_pose_grads.py and "
        "test_pose_grads.py::test_jacobians_at_zero_are_exact[float32]",
}


# Parametrisations in the slow tier: node id without parameters -> (parameter, values, instead)
SLOW_CASES = {
    "test_gradient_contract.py::test_check_grads_float64":
        ("name", {"slerp_t_outside", "log_nonunit"}, "the slerp and log cases"),
    "test_gradient_contract.py::test_float32_derivatives_match_float64":
        ("name", {"slerp_t_outside", "log_nonunit"}, "the slerp and log cases"),
    "test_fit.py::test_iterative_solvers_agree_with_closed_form":
        ("solver", {"gauss-newton", "dogleg", "bfgs", "jaxopt-lbfgs", "jaxopt-levenberg-marquardt"},
         "levenberg-marquardt (optimistix's solvers share its code path) and jaxopt-gauss-newton (jaxopt's)"),
    "test_hostile_fit.py::test_robust_fits_on_a_flat_objective_are_converged_only_near_its_minimum":
        ("solver", {"jaxopt-levenberg-marquardt"}, "levenberg-marquardt and bfgs (every solver ends in newton_polish)"),
    "test_hostile_fit.py::test_float32_trajectory_fits_end_at_the_optimum_with_or_without_x64":
        ("loss", {None}, "the cauchy case (the same polish and the same x64 path)"),
    "test_fit.py::test_gradient_through_the_trajectory_fit_matches_central_differences":
        ("loss", {None}, "the cauchy case (the same implicit derivative)"),
    "test_public.py::test_an_eager_gradient_through_an_iterative_fit_finds_the_answer_in_a_top_level_program":
        ("loss", {None}, "the cauchy case (the same rule), and for least squares test_fit.py's eager jacfwd and "
         "jacrev against the closed form (test_iterative_gradients_on_noise_free_padded_isotropic_data_...)"),
    # jaxopt's L-BFGS and Levenberg-Marquardt cost 84 s and 40 s of one worker here (2-core host):
    # the certificate under test is the compressed problem's Newton step, shared by every solver
    "test_hostile_fit.py::test_collinear_fits_from_far_starts_are_converged_only_at_the_optimum":
        ("solver", {"jaxopt-lbfgs", "jaxopt-levenberg-marquardt"},
         "the optimistix solvers (bfgs: a quasi-Newton method as L-BFGS) and jaxopt-gauss-newton"),
    "test_hostile_fit.py::test_perfect_fits_of_collinear_points_are_converged_at_every_scale":
        ("solver", {"jaxopt-lbfgs", "jaxopt-levenberg-marquardt"},
         "the optimistix solvers (bfgs: a quasi-Newton method as L-BFGS) and jaxopt-gauss-newton"),
}


def pytest_addoption(parser):
    parser.addoption("--all", action="store_true", default=False,
                     help="run every test, the slow tier too (conftest.py: SLOW and the float64 variants)")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: in the slow tier (conftest.py), run with --all")
    config.addinivalue_line("markers", "compiled_rounding: asserts exact results that depend on how XLA compiles: "
                            "run under the default compiler flags (conftest.py, tests/test_compiled_rounding.py)")
    if config.getoption("--all"):
        os.environ[ALL_TESTS] = "1"  # for the property tests' example counts (tests/helpers.py)


def _slow(item) -> bool:
    module, _, name = item.nodeid.rpartition("/")[2].partition("::")
    if f"{module}::{name}" in SLOW:
        return True
    params = getattr(getattr(item, "callspec", None), "params", {})
    key, values, _ = SLOW_CASES.get(f"{module}::{name.partition('[')[0]}", (None, (), None))
    if key is not None and params.get(key) in values:
        return True
    return params.get("dtype") == "float64" and module not in _BOTH_DTYPES_IN_QUICK_TIER


# --- scheduling over the pytest-xdist workers --------------------------------------------------
# Each test module runs whole on one worker (xdist's "loadfile" distribution): its tests share the
# programs they trace and compile (a module's functions, jitted once, called at many points), and
# with tests of one module spread over both workers each worker traced and compiled them again.
# Measured on test_gradient_contract.py + test_conversions.py with 2 workers: 593 -> 437 s of CPU.
# Modules whose tests are work units of their own (below): each test runs a subprocess or a
# notebook kernel of its own and shares nothing with the others, so both workers can take them.
_UNIT_PER_TEST = ("test_notebooks.py", "test_compiled_rounding.py")


@pytest.hookimpl(optionalhook=True)  # xdist off (-p no:xdist, the compiled_rounding run): no hook
def pytest_xdist_make_scheduler(config, log):
    from xdist.scheduler import LoadFileScheduling

    class ByModule(LoadFileScheduling):
        """A module per work unit, but a test per unit in `_UNIT_PER_TEST`."""

        def _split_scope(self, nodeid):
            module = nodeid.partition("::")[0]
            return nodeid if module.endswith(_UNIT_PER_TEST) else module

    # xdist hands the units out by number of tests, most first (its loadscope default); the
    # one-test units (notebooks, subprocesses) come last. Handing out the costliest modules first
    # instead (config.option.loadscopereorder = False and a table of measured seconds) measured
    # slower in .ci/run on the same host (pytest 18.1 min against 16.9; one run each, noisy host).
    return ByModule(config, log)


def pytest_collection_modifyitems(config, items):
    if FAST_COMPILE:
        elsewhere = pytest.mark.skip(reason="compiled_rounding: run by tests/test_compiled_rounding.py in a "
                                     "subprocess under the default compiler flags")
        for item in items:
            if item.get_closest_marker("compiled_rounding"):
                item.add_marker(elsewhere)
    if os.environ.get(ALL_TESTS) == "1":
        return
    skip = pytest.mark.skip(reason="slow tier: run with --all (conftest.py)")
    for item in items:
        if _slow(item):
            item.add_marker(skip)
