"""Fault injection: deliberate one-line faults that the suite must catch.

Each fault is applied to a temporary *copy* of ``src/granshear`` (the worktree is never
touched); the tests listed for it then run in a subprocess with ``PYTHONPATH`` pointing
at the copy, and must fail.  Only those few tests run per fault, so the whole check
costs about 40 s of CPU (a few minutes of wall-clock time on a loaded machine); the
eight theories faults and the control add about a minute of wall-clock time, the eight
of the test review (the paper's model's adapter, compare, dynamics) about 100 s, the
thirteen of review 19 (ranges, streaming, checkpoints, quadrature, noise verdict, force)
about 150 s, the twelve of review 20 (fit_closure's errors, the block leverage, the slip
rule, the step sums, the paired error, read_json, the dump block) about 100 s.  Run one fault with ``pytest tests/test_mutations.py -k inertia``.

=====================  =========================================================  =============================================================================
fault                  the one-line change                                        test that catches it
=====================  =========================================================  =============================================================================
model-curvature        ``model/cell.py``: heat-equation curvature ``1/r -> 2/r``   ``tests/model/test_cell.py::test_annular_agrees_with_solve_bvp``
model-stress-law       ``model/cell.py``: stress decay ``(R/r)^2 -> (R/r)^1``      ``tests/model/test_cell.py::test_annular_stress_falls_as_inverse_square_radius``
                       (``tau_shape = (R/r)^4 -> (R/r)^2``)
noise-sign             ``measure/profiles.py``: the localization-noise variance    ``tests/measure/test_profiles.py::test_fluctuations_within_five_percent_down_to_the_noise_floor``
                       added to the perpendicular variance instead of subtracted
transient-inertia      ``model/transient.py``: momentum inertia ``rho -> 2 rho``   ``tests/model/test_transient.py::test_short_time_response_is_momentum_diffusion``
dynamics-inertia       ``dynamics.py``: the slipping cylinder's mass ``M -> 2 M``  ``tests/test_dynamics.py::test_coulomb_stick_slip_is_exact``
                       (level a, on the flow curve)
coupled-inertia        ``dynamics.py``: ``M -> 2 M`` in the spring term of the    ``tests/test_dynamics.py::test_coupled_stability_and_one_time_formula``
                       level-(b) linear operator
fit-derivative         ``fit.py``: the covariance's central-difference Jacobian    ``tests/test_fit.py::test_profile_interval_of_y_w_agrees_with_stderr_when_well_determined``
                       halved (errors 2x too large)                               (and, slower, ``test_coverage_of_one_sigma_intervals``)
closure-derivative     ``model/closure.py``: ``psi'(x)`` off by a factor           ``tests/model/test_transient.py::test_jacobian_matches_finite_differences``
                       ``beta - 1 -> beta``
mu_i-curvature         ``theories/mu_i.py``: the annulus' wall speed without the  ``tests/theories/test_mu_i.py::test_annulus_against_closed_form_and_scipy_quad``
                       factor R
mu_i-yield             ``theories/mu_i.py``: flow beyond the yield point          ``tests/theories/test_mu_i.py::test_velocity_exactly_zero_beyond_the_yield_radius``
ngf-source-sign        ``theories/ngf.py``: the fluidity source's sign            ``tests/theories/test_ngf.py::test_planar_is_the_local_law``
ngf-curvature          ``theories/ngf.py``: the Laplacian's ``1/r -> 0.5/r``       ``tests/theories/test_ngf.py::test_against_scipy_solve_bvp[...]``
ngf-yield              ``theories/ngf.py``: ``g_loc`` not 0 below ``mu_s``         same
ekt-g0-power           ``theories/ekt.py``: g0's power ``3/2 -> 1.4``              ``tests/theories/test_ekt.py::test_homogeneous_relations``
ekt-curvature          ``theories/ekt.py``: no ``1/r`` in the energy equation      ``tests/theories/test_ekt.py::test_against_solve_bvp[case3-...]``
ekt-corr-length        ``theories/ekt.py``: ``c/2 -> c`` in ``L``                  ``tests/theories/test_ekt.py::test_homogeneous_shear_numbers_in_the_docs``
bocquet-annulus-stress ``theories/bocquet.py``: ``mu = mu_w (R/r)^2 -> (R/r)``     ``tests/theories/test_bocquet.py::test_annular_state_matches_model_and_torque_balance``
compare-unweighted-    ``compare.py``: the eliminated scale ``V_w`` by unweighted  ``tests/test_compare.py::test_uneven_errors_weigh_the_fit_as_scipy_curve_fit``
scale                  least squares (the table's errors dropped)
compare-akaike-weight  ``compare.py``: Akaike weights ``exp(-dAIC/2) -> exp(-dAIC)``  ``tests/test_compare.py::test_ranking_weights_are_akaike_weights``
compare-bocquet-delta  ``compare.py``: fitted ``delta`` mapped to ``lambda0`` as     ``tests/test_compare.py::test_bocquet_recovers_its_own_profiles``
                       ``delta`` instead of ``delta^2``
dynamics-damping-      ``dynamics.py``: ``at_pressure`` scales the damping as      ``tests/test_dynamics.py::test_apparatus_in_grain_units``,
pressure               ``1/p`` instead of ``p^-1/2``                               ``tests/test_dynamics.py::test_phase_diagram_small``
coupled-damping        ``dynamics.py``: no bearing damping in the level-(b)        ``tests/test_dynamics.py::test_coupled_stability_and_one_time_formula``
                       linear operator
compare-bin-rms        ``compare.py``: the bin's fluctuation as the mean, not the  ``tests/test_compare.py::test_bins_average_the_velocity_and_take_the_rms_of_the_fluctuation``
                       RMS, over the bin
coupled-sim-inertia    ``dynamics.py``: ``M -> 2 M`` in ``simulate_coupled``'s     ``tests/test_dynamics.py::test_coupled_simulation_follows_the_eigenvalues``
                       equation of motion (the linear operator unchanged)
range-upper-inclusive  ``units.py``: ``v > upper -> v >= upper`` in                 ``tests/test_units.py::test_both_bounds_are_accepted_and_one_rounding_step_beyond_is_refused``
                       ``require_in_range``
range-lower-loose      ``units.py``: the lower bound halved                         same
classify-peak-not-tail ``dynamics.py``: ``classify_velocity`` without ``f0 > f1``   ``tests/test_dynamics.py::test_classify_velocity_wants_a_peak_at_zero_not_a_tail``
quantile-gamma-half    ``measure/streamlink.py``: ``gamma >= 0.5 -> gamma > 0.5``   ``tests/measure/test_streamlink.py::test_stream_quantile_takes_numpy_branch_at_gamma_one_half``
state-in-place         ``measure/profiles_stream.py``: the checkpoint state saved   ``tests/measure/test_profiles_stream.py::test_checkpoint_state_is_replaced_whole_or_not_at_all``
                       straight into its file (no temporary file and rename)
res2-plain-sum         ``measure/streamlink.py``: the link residual summed per     ``tests/measure/test_streamlink.py::test_link_is_the_same_for_any_window``
                       window with ``np.sum`` instead of ``seq_add``
quadrature-level       ``model/semi_infinite.py``: tanh-sinh level ``4 -> 3``       ``tests/model/test_semi_infinite.py::test_quadrature_converges_under_refinement``
quadrature-no-split    ``model/semi_infinite.py``: no split at the crossover       ``tests/model/test_semi_infinite.py::test_quadrature_at_1e_13_over_the_documented_beta_range``
depth-table-coarse     ``model/semi_infinite.py``: depth-table segments 4 wide    ``tests/model/test_semi_infinite.py::test_profile_quadratures_at_1e_13``
noise-verdict-radius   ``measure/tracking.py``: ``_raise_if_noise`` links with     ``tests/measure/test_tracking.py::test_grains_at_rest_fail_as_no_flow_not_as_noise``
                       0.005 (not 0.5) of the neighbour distance
force-lever            ``measure/force.py``: ``x'/r -> 0.9 x'/r`` in the velocity  ``tests/measure/test_force.py::test_velocity_is_the_true_one_within_the_reported_noise``
appeared-unchecked     ``io.py``: ``atomic_output`` replaces an output that        ``tests/test_io.py::test_output_that_appears_while_writing_is_not_overwritten``
                       appeared while writing
checkpoint-ctrl-c      ``io.py``: ``create_checkpoint`` keeps its folder on Ctrl-C ``tests/test_io.py::test_checkpoint_interrupted_while_writing_its_manifest_leaves_no_folder``
resume-from-scratch    ``measure/profiles_stream.py``: the saved state ignored     ``tests/measure/test_profiles_stream.py::test_resume_continues_after_the_saved_windows``
input-identity         ``measure/profiles_stream.py``: the checkpoint's input     ``tests/measure/test_profiles_stream.py::test_resume_refuses_an_input_changed_since``
                       identity without its mtime
closure-richardson     ``fit_model.py``: the covariance's Jacobian one central    ``tests/test_fit_model.py::test_richardson_jacobian_and_its_error_estimate_on_a_known_function``
                       difference at h/2, not the Richardson (4 J(h/2) - J(h))/3
closure-symmetry       ``fit_model.py``: the symmetry's ``ln eta1`` component     ``tests/test_fit_model.py::test_errors_do_not_depend_on_where_in_the_valley_the_fit_stopped``
                       ``beta - 1``, not ``2 (beta - 1)``
closure-combination    ``fit_model.py``: the sign of the beta term of the gradient ``tests/test_fit_model.py::test_measured_combinations_and_their_errors``
                       of ``eta1/(U/c)^(2(beta-1))``
closure-profile-level  ``fit_model.py``: the profile's threshold ``chi2/dof``     ``tests/test_fit_model.py::test_linearized_errors_agree_with_the_profile_likelihood``
                       even where the table gives errors
fit-block-leverage     ``fit.py``: each block's noise divisor ``n - 2.5``, not    ``tests/test_fit.py::test_estimated_noise_is_unbiased_per_block[...]``
                       its leverage ``n - tr H_bb``
slip-edge-flicker      ``measure/force.py``: a short stick at the record's ends   ``tests/measure/test_force.py::test_slip_runs_rules``,
                       made flicker (moving)                                      ``tests/dem/test_gravity_slider.py::test_signal_slips_keeps_a_short_stick_at_the_record_start``
slip-peak-exclusive    ``measure/force.py``: ``max >= min_peak -> max > min_peak`` ``tests/measure/test_force.py::test_slip_runs_rules``
force-creep-band       ``measure/force.py``: slips' ``min_peak`` 1 band, not 2    ``tests/measure/test_force.py::test_creep_inside_the_noise_band_is_not_a_slip``
step-sums-bin-width    ``measure/profiles.py``: ``frame_step_sums`` bins at 1 d   ``tests/measure/test_profiles.py::test_frame_step_sums_are_the_profiles_steps``
                       whatever ``bin_width``
paired-blocks          ``dem/camera.py``: the paired error's blocks interleaved   ``tests/dem/test_camera.py::test_paired_velocity_error_is_the_delta_method_on_block_sums``
                       frames (``% n_blocks``), not contiguous ones
json-fix-dropped       ``io.py``: ``read_json``'s message without its ``fix``     ``tests/test_io.py::test_read_json_failures_are_one_line_naming_the_file[...]``
run-block-order        ``dem/script.py``: a production segment's run before its   ``tests/dem/test_inputs.py::test_production_segments_dump_sorted_frames_then_run``
                       dump
=====================  =========================================================  =============================================================================

Every fault also lists the other tests that catch it in ``FAULTS`` below; all listed
tests must fail (so each listed test is known to be able to fail).
"""

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "granshear"


@dataclass(frozen=True)
class Fault:
    name: str
    path: str           # relative to src/granshear
    old: str            # must occur exactly once in the file
    new: str
    tests: tuple        # node ids, each must fail with the fault


FAULTS = (
    Fault("model-curvature", "model/cell.py",
          "self.curv = 1.0 / r", "self.curv = 2.0 / r",
          ("tests/model/test_cell.py::test_annular_agrees_with_solve_bvp",)),
    Fault("model-stress-law", "model/cell.py",
          "self.tau_shape = (inner_radius / r) ** 4", "self.tau_shape = (inner_radius / r) ** 2",
          ("tests/model/test_cell.py::test_annular_stress_falls_as_inverse_square_radius",
           "tests/model/test_cell.py::test_annular_agrees_with_solve_bvp")),
    Fault("noise-sign", "measure/profiles.py",
          "var_perp = var_perp - noise2", "var_perp = var_perp + noise2",
          ("tests/measure/test_profiles.py::"
           "test_fluctuations_within_five_percent_down_to_the_noise_floor",)),
    Fault("transient-inertia", "model/transient.py",
          "fv = -(self.Dm @ mu)[i] / rho_rel[i]", "fv = -(self.Dm @ mu)[i] / (2.0 * rho_rel[i])",
          ("tests/model/test_transient.py::test_short_time_response_is_momentum_diffusion",)),
    Fault("dynamics-inertia", "dynamics.py",
          "return [V - y[1], (K * y[0] - friction.scalar(max(y[1], Us)) - G * y[1]) / M]",
          "return [V - y[1], (K * y[0] - friction.scalar(max(y[1], Us)) - G * y[1]) / (2 * M)]",
          ("tests/test_dynamics.py::test_coulomb_stick_slip_is_exact",)),
    Fault("coupled-inertia", "dynamics.py",
          "A[m, m + 1] = K / M", "A[m, m + 1] = K / (2.0 * M)",
          ("tests/test_dynamics.py::test_coupled_stability_and_one_time_formula",)),
    Fault("fit-derivative", "fit.py",
          "J[:, k] = (fun(xp) - fun(xm)) / (xp[k] - xm[k])",
          "J[:, k] = (fun(xp) - fun(xm)) / (2.0 * (xp[k] - xm[k]))",
          ("tests/test_fit.py::test_profile_interval_of_y_w_agrees_with_stderr_when_well_determined",)),
    Fault("closure-derivative", "model/closure.py",
          "out = self.eta1 * b * xb / (x * (self.eta1 + self.eta0 * xb) ** 2)",
          "out = self.eta1 * (b + 1.0) * xb / (x * (self.eta1 + self.eta0 * xb) ** 2)",
          ("tests/model/test_transient.py::test_jacobian_matches_finite_differences",)),
    # theories (review of issue 9): curvature, source sign, yield tests, g0, L
    Fault("mu_i-curvature", "theories/mu_i.py",
          "return J * float(sf.radius(0.0))", "return J",
          ("tests/theories/test_mu_i.py::test_annulus_against_closed_form_and_scipy_quad",)),
    Fault("mu_i-yield", "theories/mu_i.py",
          "return np.where(excess > drop, I, 0.0)",
          "return np.where(excess > 0.5 * drop, np.abs(I), 0.0)",
          ("tests/theories/test_mu_i.py::test_velocity_exactly_zero_beyond_the_yield_radius",)),
    Fault("ngf-source-sign", "theories/ngf.py",
          "rhs = -c * gloc", "rhs = c * gloc",
          ("tests/theories/test_ngf.py::test_planar_is_the_local_law",)),
    Fault("ngf-curvature", "theories/ngf.py",
          "block += self.A**2 * (1.0 / sf.radius(y))[:, :, None] * De",
          "block += self.A**2 * (0.5 / sf.radius(y))[:, :, None] * De",
          ("tests/theories/test_ngf.py::test_against_scipy_solve_bvp[0.001-30.0-0.0-zero_flux]",)),
    Fault("ngf-yield", "theories/ngf.py",
          "return np.where(mu > self.mu_s, g, 0.0)", "return g",
          ("tests/theories/test_ngf.py::test_against_scipy_solve_bvp[0.001-30.0-0.0-zero_flux]",)),
    Fault("ekt-g0-power", "theories/ekt.py",
          "alpha * phi**2 / gap**1.5", "alpha * phi**2 / gap**1.4",
          ("tests/theories/test_ekt.py::test_homogeneous_relations",
           "tests/theories/test_ekt.py::test_homogeneous_shear_numbers_in_the_docs")),
    Fault("ekt-curvature", "theories/ekt.py",
          'rE = -(D2 @ loc["u"] + Du * Du + (Dlk + self.inv_r) * Du) - loc["srcn"]',
          'rE = -(D2 @ loc["u"] + Du * Du + Dlk * Du) - loc["srcn"]',
          ("tests/theories/test_ekt.py::test_against_solve_bvp[case3-None-1e-08]",)),
    Fault("ekt-corr-length", "theories/ekt.py",
          "return 0.5 * c * np.sqrt(2.0 * J / (15.0 * (1.0 - e)))",
          "return c * np.sqrt(2.0 * J / (15.0 * (1.0 - e)))",
          ("tests/theories/test_ekt.py::test_homogeneous_shear_numbers_in_the_docs",)),
    # test review (hrev): the paper's model behind the theory interface, compare, dynamics
    Fault("bocquet-annulus-stress", "theories/bocquet.py",
          "stress_ratio = r.friction * (inner_radius / (inner_radius + y)) ** 2",
          "stress_ratio = r.friction * (inner_radius / (inner_radius + y))",
          ("tests/theories/test_bocquet.py::test_annular_state_matches_model_and_torque_balance",)),
    Fault("compare-unweighted-scale", "compare.py",
          "Vw = np.sum(f[m] * self.v[m] / self.sv[m] ** 2) / max(np.sum(f[m] ** 2 / self.sv[m] ** 2),",
          "Vw = np.sum(f[m] * self.v[m]) / max(np.sum(f[m] ** 2),",
          ("tests/test_compare.py::test_uneven_errors_weigh_the_fit_as_scipy_curve_fit",)),
    Fault("compare-akaike-weight", "compare.py",
          "w = np.exp(-0.5 * np.array([f.aic - a0 for f in ok]))",
          "w = np.exp(-1.0 * np.array([f.aic - a0 for f in ok]))",
          ("tests/test_compare.py::test_ranking_weights_are_akaike_weights",)),
    Fault("compare-bocquet-delta", "compare.py",
          'values["lambda0"] = delta**2 * cl.eps0 * cl.rho0d3 / 2',
          'values["lambda0"] = delta * cl.eps0 * cl.rho0d3 / 2',
          ("tests/test_compare.py::test_bocquet_recovers_its_own_profiles",)),
    Fault("dynamics-damping-pressure", "dynamics.py",
          "self.damping / p**0.5)", "self.damping / p)",
          ("tests/test_dynamics.py::test_apparatus_in_grain_units",
           "tests/test_dynamics.py::test_phase_diagram_small")),
    Fault("coupled-damping", "dynamics.py",
          "A[m, m] = -(gmuU + G) / M", "A[m, m] = -gmuU / M",
          ("tests/test_dynamics.py::test_coupled_stability_and_one_time_formula",)),
    Fault("compare-bin-rms", "compare.py",
          "g = np.sqrt((gi**2 * self.w).sum(1))", "g = (gi * self.w).sum(1)",
          (("tests/test_compare.py::"
            "test_bins_average_the_velocity_and_take_the_rms_of_the_fluctuation"),)),
    Fault("coupled-sim-inertia", "dynamics.py",
          "[(K * phi - mu - G * U) / M, V - U]", "[(K * phi - mu - G * U) / (2 * M), V - U]",
          ("tests/test_dynamics.py::test_coupled_simulation_follows_the_eigenvalues",)),
    # review 19: laboratory ranges, streamed link and quantile, checkpoint state, the
    # quadrature level, stick-slip rule, noise verdict
    Fault("range-upper-inclusive", "units.py", "    if v > upper:", "    if v >= upper:",
          (("tests/test_units.py::"
            "test_both_bounds_are_accepted_and_one_rounding_step_beyond_is_refused"),)),
    Fault("range-lower-loose", "units.py", "    if v < lower and v != 0.0:",
          "    if v < 0.5 * lower and v != 0.0:",
          (("tests/test_units.py::"
            "test_both_bounds_are_accepted_and_one_rounding_step_beyond_is_refused"),)),
    Fault("classify-peak-not-tail", "dynamics.py", "if f0 > stuck_fraction and f0 > f1:",
          "if f0 > stuck_fraction:",
          ("tests/test_dynamics.py::test_classify_velocity_wants_a_peak_at_zero_not_a_tail",)),
    Fault("quantile-gamma-half", "measure/streamlink.py", "if gamma >= 0.5 else",
          "if gamma > 0.5 else",
          (("tests/measure/test_streamlink.py::"
            "test_stream_quantile_takes_numpy_branch_at_gamma_one_half"),)),
    Fault("state-in-place", "measure/profiles_stream.py",
          ('        with open(tmp, "wb") as fh:\n            np.savez(fh, **arrays)\n'
           "        os.replace(tmp, folder / STATE)"),
          '        with open(folder / STATE, "wb") as fh:\n            np.savez(fh, **arrays)',
          (("tests/measure/test_profiles_stream.py::"
            "test_checkpoint_state_is_replaced_whole_or_not_at_all"),)),
    Fault("res2-plain-sum", "measure/streamlink.py",
          "acc.res2 = _seq_total(acc.res2, _residual2(steps, geometry, profile, lut))",
          "acc.res2 = acc.res2 + float(np.sum(_residual2(steps, geometry, profile, lut)))",
          ("tests/measure/test_streamlink.py::test_link_is_the_same_for_any_window",)),
    Fault("quadrature-level", "model/semi_infinite.py", "_TS_LEVEL_GENTLE = 4  #",
          "_TS_LEVEL_GENTLE = 3  #",
          ("tests/model/test_semi_infinite.py::test_quadrature_converges_under_refinement",)),
    Fault("quadrature-no-split", "model/semi_infinite.py",
          "a = np.minimum(np.sqrt(xc / X), 1.0)[:, None]", "a = np.ones(X.shape)[:, None]",
          ("tests/model/test_semi_infinite.py::test_quadrature_at_1e_13_over_the_documented_beta_range",)),
    Fault("depth-table-coarse", "model/semi_infinite.py", "width = min(1.0, 0.5 * math.pi / b)",
          "width = 4.0",
          ("tests/model/test_semi_infinite.py::test_profile_quadratures_at_1e_13",)),
    Fault("noise-verdict-radius", "measure/tracking.py",
          "tracks = link_plain(feats, 0.5 * float(np.median(np.concatenate(ds))))",
          "tracks = link_plain(feats, 0.005 * float(np.median(np.concatenate(ds))))",
          ("tests/measure/test_tracking.py::test_grains_at_rest_fail_as_no_flow_not_as_noise",)),
    Fault("force-lever", "measure/force.py",
          "return 2 * math.pi * motor_hz - xdot / lever_arm_m",
          "return 2 * math.pi * motor_hz - 0.9 * xdot / lever_arm_m",
          ("tests/measure/test_force.py::test_velocity_is_the_true_one_within_the_reported_noise",)),
    Fault("appeared-unchecked", "io.py", "        if p.exists() and not force:  # appeared meanwhile",
          "        if False:  # appeared meanwhile",
          ("tests/test_io.py::test_output_that_appears_while_writing_is_not_overwritten",)),
    Fault("checkpoint-ctrl-c", "io.py",
          "    except BaseException:\n        shutil.rmtree(folder, ignore_errors=True)\n        raise\n",
          "",
          (("tests/test_io.py::"
            "test_checkpoint_interrupted_while_writing_its_manifest_leaves_no_folder"),)),
    Fault("resume-from-scratch", "measure/profiles_stream.py",
          "        if state is not None:\n            F, n_lag, done_rows",
          "        if False:\n            F, n_lag, done_rows",
          (("tests/measure/test_profiles_stream.py::"
            "test_resume_continues_after_the_saved_windows"),)),
    Fault("input-identity", "measure/profiles_stream.py",
          '"bytes": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}',
          '"bytes": int(st.st_size)}',
          (("tests/measure/test_profiles_stream.py::"
            "test_resume_refuses_an_input_changed_since"),)),
    Fault("closure-richardson", "fit_model.py",
          "_linearized_from((4 * jh2 - jh) / 3,", "_linearized_from(jh2,",
          (("tests/test_fit_model.py::"
            "test_richardson_jacobian_and_its_error_estimate_on_a_known_function"),)),
    Fault("closure-symmetry", "fit_model.py",
          'v[names.index("eta1")] = 2 * math.exp(', 'v[names.index("eta1")] = 1 * math.exp(',
          (("tests/test_fit_model.py::"
            "test_errors_do_not_depend_on_where_in_the_valley_the_fit_stopped"),)),
    Fault("closure-combination", "fit_model.py",
          '"beta": -2 * b * d["U_over_c"]', '"beta": 2 * b * d["U_over_c"]',
          ("tests/test_fit_model.py::test_measured_combinations_and_their_errors",)),
    Fault("closure-profile-level", "fit_model.py",
          "_chi2_scale=chi2_dof if (no_errors or birge) else 1.0)", "_chi2_scale=chi2_dof)",
          ("tests/test_fit_model.py::test_linearized_errors_agree_with_the_profile_likelihood",)),
    Fault("fit-block-leverage", "fit.py",
          "math.sqrt(np.sum(rv**2) / max(p.n - h_v, 1))",
          "math.sqrt(np.sum(rv**2) / max(p.n - 2.5, 1))",
          ("tests/test_fit.py::test_estimated_noise_is_unbiased_per_block",)),
    Fault("slip-edge-flicker", "measure/force.py",
          "if b - a + 1 < min_stick and a > 0 and b < n - 1:", "if b - a + 1 < min_stick:",
          ("tests/measure/test_force.py::test_slip_runs_rules",
           ("tests/dem/test_gravity_slider.py::"
            "test_signal_slips_keeps_a_short_stick_at_the_record_start"))),
    Fault("slip-peak-exclusive", "measure/force.py",
          "v[a:b + 1].max() >= min_peak]", "v[a:b + 1].max() > min_peak]",
          ("tests/measure/test_force.py::test_slip_runs_rules",)),
    Fault("force-creep-band", "measure/force.py", "min_peak=2 * band)", "min_peak=band)",
          ("tests/measure/test_force.py::test_creep_inside_the_noise_band_is_not_a_slip",)),
    Fault("step-sums-bin-width", "measure/profiles.py",
          "w=float(bin_width), n_bins=int(n_bins),\n        f_min=f_min",
          "w=1.0, n_bins=int(n_bins),\n        f_min=f_min",
          ("tests/measure/test_profiles.py::test_frame_step_sums_are_the_profiles_steps",)),
    Fault("paired-blocks", "dem/camera.py", "blk = (f - f0) // L", "blk = (f - f0) % n_blocks",
          (("tests/dem/test_camera.py::"
            "test_paired_velocity_error_is_the_delta_method_on_block_sums"),)),
    Fault("json-fix-dropped", "io.py", '+ (f"; {fix}" if fix else "")', "",
          ("tests/test_io.py::test_read_json_failures_are_one_line_naming_the_file",)),
    Fault("run-block-order", "dem/script.py", 'return [*out, f"run {seg.steps}"]',
          'return [f"run {seg.steps}", *out]',
          ("tests/dem/test_inputs.py::test_production_segments_dump_sorted_frames_then_run",)),
)


def _mutated_copy(tmp: Path, fault: Fault) -> Path:
    dst = tmp / "src" / "granshear"
    shutil.copytree(SRC, dst, ignore=shutil.ignore_patterns("__pycache__"))
    target = dst / fault.path
    text = target.read_text()
    assert text.count(fault.old) == 1, (
        f"fault {fault.name}: {fault.old!r} occurs {text.count(fault.old)} times in "
        f"{fault.path}; update FAULTS to the current source")
    target.write_text(text.replace(fault.old, fault.new))
    return tmp / "src"


def _run(src: Path, tests, tmp: Path):
    env = dict(os.environ, PYTHONPATH=str(src), PYTHONDONTWRITEBYTECODE="1")
    code = ("import granshear, sys; from pathlib import Path; "
            f"sys.exit(0 if Path(granshear.__file__).resolve().is_relative_to({str(src)!r}) "
            "else 3)")
    where = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT)
    assert where.returncode == 0, "the subprocess does not import the mutated copy"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=",
         "--basetemp", str(tmp / "pt"), *tests],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("fault", FAULTS, ids=lambda f: f.name)
def test_fault_is_caught(fault, tmp_path):
    src = _mutated_copy(tmp_path, fault)
    res = _run(src, fault.tests, tmp_path)
    out = res.stdout + res.stderr
    # 1 = tests ran and some failed; 2-5 would be a collection or usage error
    assert res.returncode == 1, f"fault {fault.name} not caught (exit {res.returncode}):\n{out}"
    for node in fault.tests:
        name = node.split("::")[-1]
        assert f"FAILED {node}" in out or f"FAILED {node}[" in out or (
            "FAILED" in out and name in out.split("short test summary")[-1]), (
            f"fault {fault.name}: {node} did not fail:\n{out}")


def test_unmutated_copy_passes_the_same_tests(tmp_path):
    """Control: the targeted tests pass on an unmodified copy, so a failure above is
    the fault's doing and not the harness's."""
    dst = tmp_path / "src" / "granshear"
    shutil.copytree(SRC, dst, ignore=shutil.ignore_patterns("__pycache__"))
    tests = sorted({t for f in FAULTS for t in f.tests})
    res = _run(tmp_path / "src", tests, tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
