import os

from activesolid_jax._xla import configure as _configure_xla

_configure_xla()  # before JAX's CPU backend starts (the thread-pool deadlock; activesolid_jax._xla)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# JAX's persistent compilation cache under the project's cache directory (override with
# ACTIVESOLID_JAX_CACHE; an empty value switches it off): the two xdist workers and the
# modules after each `clear_caches` below load the programs compiled before instead of
# compiling them again.
_CACHE = os.environ.get("ACTIVESOLID_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".cache", "jax"))
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory compiled programs after each test module: an xdist worker
    otherwise keeps every executable of the ~180 tests (measured 5-6 GB per worker after 11
    minutes), and two workers crashed inside XLA compilation late in such runs. Programs
    needed again come back from the persistent cache above."""
    yield
    jax.clear_caches()


#: cases moved behind the `slow` marker to keep the default suite within its 8-minute budget on
#: two cores (the longest of `pytest --durations`, each with a cheaper sibling that stays in the
#: default suite: the other parameter, the other domain, or a smaller grid). CI runs them in
#: its `-m slow` phase.
_SLOW_CASES = {
    "tests/test_inference.py::test_riemann_map_onto_an_outline_converges_spectrally",
    "tests/test_inference.py::test_map_velocity_matches_central_differences_in_time[False]",
    "tests/test_float32.py::test_statics_float32_on_both_domains[torus]",
    "tests/test_robust_solves.py::test_torus_equilibrium_solves_random_metrics_at_max_mu_0p9[0]",
    "tests/test_robust_solves.py::test_disk_isothermal_map_has_the_torus_policy",
    "tests/test_dynamics.py::test_maxwell_relaxation_with_pinned_cells",
    "tests/test_dynamics.py::test_t1s_bound_tension_anisotropy[2.0]",
    "tests/test_equilibrium.py::test_callable_eos_matches_linear_eos",
    "tests/test_equilibrium.py::test_linear_moduli_from_imposed_deformation[0.8]",
    "tests/test_disk_beltrami.py::test_greens_function_matches_flow_form_on_the_disk",
    "tests/test_disk_beltrami.py::test_spherical_cap_map_and_curvature[1.5]",
    "tests/test_disk_modes.py::test_newton_krylov_equilibrium_matches_the_dense_path[shape2-0.9]",
    "tests/test_disk_modes.py::test_krylov_isothermal_map_matches_the_dense_path[0.3-shape1]",
    "tests/test_disk_tracking.py::test_tracking_rate_is_the_derivative_of_the_equilibrium[boundary1]",
    "tests/test_disk_tracking.py::test_tracking_rate_is_the_derivative_of_the_equilibrium[boundary2]",
    "tests/test_notebooks.py::test_notebook_runs[parameter_sweep.ipynb]",
    # session 11 (the free-rim tests added ~100 s; cold-cache suite measured 9 min 1 s):
    "tests/test_bad_input.py::test_extreme_metric_scale_is_solved_or_refused_clearly[1000000000000.0-disk]",
    "tests/test_bad_input.py::test_bad_metric_under_jit[inf-disk]",
    "tests/test_disk_modes.py::test_mixed_boundary_newton_krylov_matches_dense",
    "tests/test_robust_solves.py::test_disk_descent_for_conservative_rims[clamped]",
    "tests/test_robust_solves.py::test_converged_but_unresolved_warns_and_require_resolved_raises",
    "tests/test_dynamics.py::test_save_load_checkpoint_resume_and_failure",
    "tests/test_disk_tracking.py::test_tracking_rate_is_the_derivative_of_the_equilibrium[boundary3]",
    "tests/test_notebooks.py::test_notebook_runs[torus_rectangular_foam.ipynb]",
    "tests/test_robust_solves.py::test_traced_calls_without_fallback_report_failure",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid in _SLOW_CASES:
            item.add_marker(pytest.mark.slow)
