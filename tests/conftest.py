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

import time  # noqa: E402

import pytest  # noqa: E402

#: a wall-clock deadline (Unix seconds) after which tests that have not started are skipped,
#: with the reason printed: CI sets it for its `-m slow` phase, which runs "when time allows"
#: inside the 90-minute budget (`.ci/run`). Unset, every test runs.
_DEADLINE = os.environ.get("ACTIVESOLID_JAX_TEST_DEADLINE")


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
    # session 13 (the cold-cache suite measured 16 min 37 s on this session's machine, on which a
    # session-11 test took as long as on the session-11 commit: a slower machine, and the free-rim
    # tests; each case below keeps a cheaper sibling in the default suite):
    "tests/test_free_rim.py::test_gradient_in_the_line_tension_matches_central_differences",
    "tests/test_free_rim.py::test_a_creased_rim_is_diagnosed_and_its_residual_is_the_solved_one",
    "tests/test_free_rim.py::test_linear_theory_of_the_cable_is_the_derivative_of_the_closed_form",
    "tests/test_disk_tracking.py::test_tracking_rate_is_the_derivative_of_the_equilibrium[free]",
    "tests/test_bad_input.py::test_extreme_metric_scale_is_solved_or_refused_clearly[1e-12-disk]",
    "tests/test_bad_input.py::test_bad_metric_under_jit[nan-disk]",
    "tests/test_equilibrium.py::test_gradients_wrt_metric_and_density",
    "tests/test_equilibrium.py::test_linear_moduli_from_imposed_deformation[2.0]",
    "tests/test_disk_equilibrium.py::test_flat_anisotropic_metric_with_top_bottom_traction",
    "tests/test_fuzz.py::test_fuzz_disk_equilibrium",
    "tests/test_dynamics.py::test_uniform_drive_gives_exponential_extension",
    "tests/test_dynamics.py::test_disk_dynamics_follow_the_natural_bc_qc_flow",
    "tests/test_domains.py::test_trajectory_io_round_trip[disk]",
    "tests/test_cli_configs.py::test_run_writes_a_complete_result_that_reloads_exactly",
    "tests/test_robust_solves.py::test_disk_descent_only_for_conservative_rims",
    "tests/test_robust_solves.py::test_an_unresolved_metric_whose_reference_folds_gets_a_clear_error",
    "tests/test_robust_solves.py::test_disk_equilibrium_solves_random_metrics_at_max_mu_0p6[0]",
    "tests/test_robust_solves.py::test_trajectory_arrays_plug_into_the_statics",
    "tests/test_inference.py::test_map_interpolation_converges_spectrally[disk]",
    "tests/test_disk_modes.py::test_krylov_isothermal_map_matches_the_dense_path[0.6-shape1]",
    "tests/test_disk_modes.py::test_per_mode_flat_solves_reproduce_the_dense_collocation_solves[shape1]",
    "tests/test_disk_modes.py::test_navier_pair_blocks_invert_the_linear_collocation_operator[0.0-True-shape1]",
    "tests/test_disk_beltrami.py::test_disk_normalization_and_conformal_map_to_natural_domain",
    "tests/test_disk_beltrami.py::test_flow_form_natural_bc_matches_time_derivative_and_pde",
    "tests/test_sweep.py::test_sweep_labelled_dataset_single_compilation_and_physics",
    "tests/test_design.py::test_boundary_loss_is_parametrization_and_optionally_rigid_invariant",
    "tests/test_free_rim.py::test_refine_doubles_the_grid_until_resolved_and_stops_on_a_crease",
    "tests/test_free_rim.py::test_residual_is_within_its_tolerance_on_both_domains",
    "tests/test_bad_input.py::test_bad_metric_under_jit[not_spd-disk]",
    "tests/test_disk_modes.py::test_navier_pair_blocks_invert_the_linear_collocation_operator[1.0-False-shape1]",
    "tests/test_disk_modes.py::test_krylov_isothermal_map_matches_the_dense_path[0.9-shape1]",
    "tests/test_disk_equilibrium.py::test_free_curved_disk_force_balance_and_residual_stress",
    # the suite then measured 8 min 2 s once (7 min 28 s before): margin
    "tests/test_bad_input.py::test_unstable_bulk_modulus_eager_and_jit[disk]",
    "tests/test_disk_modes.py::test_navier_pair_blocks_invert_the_linear_collocation_operator[0.0-True-shape0]",
    "tests/test_disk_modes.py::test_navier_pair_blocks_invert_the_linear_collocation_operator[0.4-False-shape0]",
    # and 8 min 3 s again: two more free-rim solves (the verdict-wording test and the cable's
    # Navier-block test stay)
    "tests/test_free_rim.py::test_a_resolved_uniform_disk_has_a_healthy_diagnosis",
    "tests/test_free_rim.py::test_rim_cable_obeys_the_laplace_law_of_a_uniform_disk",
    # then 9 min 1 s, the same tests ~15% slower than in the run before (machine noise): margin
    "tests/test_free_rim.py::test_unbalanced_tractions_are_refused_before_the_solve_and_free_rims_never_raise",
    "tests/test_disk_equilibrium.py::test_uniform_anisotropic_free_disk_is_stress_free_and_conformal_to_reference",
}


def pytest_runtest_setup(item):
    if _DEADLINE and time.time() > float(_DEADLINE):
        pytest.skip("the CI time budget is spent (ACTIVESOLID_JAX_TEST_DEADLINE); not started")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid in _SLOW_CASES:
            item.add_marker(pytest.mark.slow)
