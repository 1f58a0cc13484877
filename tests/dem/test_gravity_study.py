"""The frictional flow curve gathered from gravity-cell run folders (no LAMMPS needed)."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from granshear.dem.config import DENSITY
from granshear.dem.gravity import GravityCellConfig
from granshear.dem.gravity_study import (
    flow_curve_trend,
    gravity_flow_curve,
    gravity_run_row,
    mu_i_depth_averaged,
    theory_columns,
    write_gravity_tables,
)
from granshear.errors import InputDataError, InvalidParameterError
from granshear.theories import MuI


def fake_run(path, *, U, friction, err=0.01, steady=True, surface=8.5, cfg=None):
    """A finished run's sidecar as run_gravity_cell writes it (the fields the study reads)."""
    cfg = cfg or GravityCellConfig(lx=8, gap=10, fill_height=8, speed=U)
    path.mkdir(parents=True)
    segs = [{"kind": "settle", "wallclock_s": 10.0},
            {"kind": "shear", "wallclock_s": 20.0},
            {"kind": "shear", "wallclock_s": 20.0, "steady": steady,
             "steady_test": {"previous": friction * 0.98, "last": friction}},
            {"kind": "production", "wallclock_s": 30.0}]
    side = {"parameters": {**cfg.as_dict(), "bin_width": 1.0},
            "diagnostics": {"friction": friction, "friction_err": err, "steady": steady,
                            "wall_speed_mean": U, "surface_height": surface,
                            "max_overlap": 5e-4, "n_grains": cfg.n_grains, "segments": segs,
                            "contact_model": cfg.contact_model()}}
    (path / "gravity_profiles.csv.meta.json").write_text(json.dumps(side))
    return path


def test_row_converts_the_speed_with_the_mid_height_lithostatic_pressure(tmp_path):
    d = fake_run(tmp_path / "a", U=0.8, friction=0.43, surface=8.5)
    row = gravity_run_row(d)
    cfg = GravityCellConfig(lx=8, gap=10, fill_height=8)
    phi = cfg.n_grains * cfg.mean_volume / (8 * 9 * 8.5)  # cross-section (gap - 1) lx
    assert row["phi_mean"] == pytest.approx(phi)
    assert row["P_mid"] == pytest.approx(phi * DENSITY * 8.5 / 2)
    # (P/rho_s)^1/2 = (phi g h / 2)^1/2 in (g d)^1/2
    assert row["U_theory"] == pytest.approx(0.8 / math.sqrt(phi * 8.5 / 2))
    assert row["steady"] and row["shear_segments"] == 2
    assert row["wallclock_s"] == pytest.approx(80.0)


def test_missing_run_is_an_input_error(tmp_path):
    with pytest.raises(InputDataError, match="sidecar"):
        gravity_run_row(tmp_path)
    with pytest.raises(InvalidParameterError, match="dirs"):
        gravity_flow_curve([])


def test_depth_average_of_a_constant_law_is_that_constant():
    class Flat:
        @staticmethod
        def friction_law(I):
            return np.full(np.shape(I), 0.37)
    got = mu_i_depth_averaged(Flat(), [0.1, 1.0], height=9, surface=8, phi=0.6)
    assert got == pytest.approx([0.37, 0.37], rel=1e-12)


def test_depth_average_of_mu_i_lies_between_its_extremes_and_rises_with_speed():
    th = MuI()
    U = np.array([0.05, 0.5, 2.0])
    got = mu_i_depth_averaged(th, U, height=9, surface=8, phi=0.6)
    P_top, P_bot = 0.6 * DENSITY * 8 / 800, 0.6 * DENSITY * 8
    for u, g in zip(U, got):
        lo = th.friction_law(u / 9 / math.sqrt(P_bot / DENSITY))
        hi = th.friction_law(u / 9 / math.sqrt(P_top / DENSITY))
        assert lo < g < hi
    assert np.all(np.diff(got) > 0)
    with pytest.raises(InvalidParameterError, match="surface"):
        mu_i_depth_averaged(th, U, height=9, surface=0.0, phi=0.6)


@pytest.mark.parametrize("a, verdict", [(0.1, "strengthening"), (-0.1, "weakening"),
                                        (0.0, "flat within errors")])
def test_trend_verdict(rng, a, verdict):
    U = np.logspace(-2, 0.3, 6)
    f = 0.4 * U**a * (1 + 0.002 * rng.standard_normal(6))
    t = flow_curve_trend(U, f, np.full(6, 0.004))
    assert t["verdict"] == verdict
    assert t["exponent"] == pytest.approx(a, abs=0.01)
    assert t["decades"] == pytest.approx(2.3)


def test_tables_written_with_theories_and_sidecar(tmp_path):
    dirs = [fake_run(tmp_path / f"U{u}", U=u, friction=0.38 + 0.04 * u) for u in (0.05, 0.8)]
    res = write_gravity_tables(dirs, tmp_path / "out")
    t = pd.read_csv(tmp_path / "out" / "gravity_flow_curve.csv")
    assert list(t["U"]) == [0.05, 0.8]
    # mu(I) with Jop et al.'s glass-bead constants rises from about mu_s
    mui = t["mu_i_friction"].to_numpy()
    assert MuI().mu_s < mui[0] < mui[1] < MuI().mu_2
    assert np.all(np.isfinite(t["model_friction"]))
    side = json.loads((tmp_path / "out" / "gravity_flow_curve.csv.meta.json").read_text())
    assert side["diagnostics"]["trend_all"]["verdict"] == res["trend"]["verdict"]
    assert "P_mid" in side["parameters"]["pressure_scale"]
    again = theory_columns(gravity_flow_curve(dirs))
    assert again["mu_i_friction"].to_numpy() == pytest.approx(mui, rel=1e-5)  # CSV: 6 digits


def test_fit_layers_recovers_a_two_region_profile_written_as_a_run(tmp_path, rng):
    """A run whose top layer is the two-region model with noise: ``granshear fit``'s
    library path recovers delta, y_w and beta from the converted table."""
    from granshear.dem.gravity_study import FIT_COLUMNS, fit_layers, fit_profiles
    from granshear.fit import synthetic_profiles

    d = fake_run(tmp_path / "U0.2", U=0.2, friction=0.37)
    y = np.arange(0.5, 10, 1.0)
    rows = []
    for layer, delta in (("top", 3.0), ("bulk", 2.0)):
        s = synthetic_profiles(delta=delta, y_w=3.0, beta=1.5, height=10.0, U=0.2, A=0.06,
                               y=y, sigma_v=0.002, sigma_dv=0.001, rng=rng)
        rows.append(pd.DataFrame({"y": y, "n_samples": 1000, "V": s["v"], "V_err": s["v_err"],
                                  "dv_par": s["dv_perp"], "dv_par_err": s["dv_perp_err"],
                                  "dv_perp": s["dv_perp"], "dv_perp_err": s["dv_perp_err"],
                                  "layer": layer}))
    pd.concat(rows).to_csv(d / "gravity_profiles.csv", index=False)
    t = fit_profiles(d, "top")
    assert list(t.columns) == list(FIT_COLUMNS) and len(t) == 10
    f = fit_layers([d])
    top = f[f["layer"] == "top"].iloc[0]
    bulk = f[f["layer"] == "bulk"].iloc[0]
    assert top["delta"] == pytest.approx(3.0, abs=3 * top["delta_err"] + 0.05)
    assert bulk["delta"] == pytest.approx(2.0, abs=3 * bulk["delta_err"] + 0.05)
    assert top["beta"] == pytest.approx(1.5, abs=3 * top["beta_err"] + 0.05)
    with pytest.raises(InvalidParameterError, match="layer"):
        fit_profiles(d, "middle")


def test_validation_builds_the_gravity_tables_from_root_gravity(tmp_path, rng):
    from granshear.dem.validation import build_tables
    from granshear.fit import synthetic_profiles

    y = np.arange(0.5, 10, 1.0)
    for u, fr in ((0.05, 0.36), (0.8, 0.43)):
        d = fake_run(tmp_path / "root" / "gravity" / f"fc_U{u}", U=u, friction=fr)
        s = synthetic_profiles(delta=3.0, y_w=3.0, beta=1.5, height=10.0, U=u, A=0.05 * u,
                               y=y, sigma_v=0.002 * u, sigma_dv=0.001 * u, rng=rng)
        t = pd.DataFrame({"y": y, "n_samples": 500, "V": s["v"], "V_err": s["v_err"],
                          "dv_par": s["dv_perp"], "dv_par_err": s["dv_perp_err"],
                          "dv_perp": s["dv_perp"], "dv_perp_err": s["dv_perp_err"]})
        pd.concat([t.assign(layer="top"), t.assign(layer="bulk")]).to_csv(
            d / "gravity_profiles.csv", index=False)
    w = build_tables(tmp_path / "root", tmp_path / "out")
    assert w["gravity_flow_curve.csv"] == 2 and w["gravity_fit.csv"] == 4
    assert "gravity_fluidity.csv" not in w  # no stress dumps in these runs
    prof = pd.read_csv(tmp_path / "out" / "gravity_profiles.csv")
    assert sorted(set(prof["U"])) == [0.05, 0.8]


def test_ratio_block_error_is_smaller_for_correlated_forces(rng):
    from granshear.dem.gravity_study import friction_block_error

    n = 800
    load = 300 * (1 + 0.1 * np.cumsum(rng.standard_normal(n)) / np.sqrt(n))  # slow pressure drift
    walls = pd.DataFrame({"f_normal": load, "f_shear": 0.4 * load * (1 + 0.01 * rng.standard_normal(n))})
    e = friction_block_error(walls, 8)
    # the ratio fluctuates by 1% per sample: its block error is ~1% / sqrt(800)
    assert 0.2 * 0.004 / np.sqrt(n) < e < 5 * 0.004 / np.sqrt(n)
    assert math.isnan(friction_block_error(walls.iloc[:10], 8))


def test_report_section_draws_the_gravity_flow_curve(tmp_path):
    from granshear.dem.report import load_validation, validation_figures, validation_html

    dirs = [fake_run(tmp_path / f"U{u}", U=u, friction=0.36 + 0.05 * u) for u in (0.05, 2.0)]
    write_gravity_tables(dirs, tmp_path / "val")
    data = load_validation(tmp_path / "val")
    figs, skipped = validation_figures(data)
    assert "dem_gravity_flow_curve" in figs and "dem_flow_curve" in skipped
    text = validation_html(data)
    assert "frictional grains under gravity" in text and "strengthening" in text


@pytest.mark.parametrize("kind", ["stick-slip", "steady"])
def test_stick_slip_signal_classifies_the_wall_velocity(tmp_path, kind):
    from granshear.dem.gravity_study import stick_slip_signal

    cfg = GravityCellConfig(lx=8, gap=10, fill_height=8, drive="spring", drive_speed=0.1)
    d = fake_run(tmp_path / "ss", U=0.1, friction=0.4, cfg=cfg)
    t = np.arange(0, 40, 0.1)
    if kind == "stick-slip":  # stuck 80% of each 4-time-unit cycle, then a slip at 0.5
        v = np.where((t % 4.0) < 3.2, 0.0, 0.5)
    else:
        v = 0.1 + 0.0005 * np.sin(t)
    pd.DataFrame({"time": t, "v_wall": v, "f_spring": 120.0, "f_normal": 300.0}).to_csv(
        d / "gravity_walls.csv", index=False)
    r = stick_slip_signal(d)
    assert r["regime"] == kind
    assert r["spring_friction_mean"] == pytest.approx(0.4)
    with pytest.raises(InvalidParameterError, match="spring"):
        stick_slip_signal(fake_run(tmp_path / "sp", U=0.1, friction=0.4))


def test_depth_average_is_pressure_weighted_closed_form():
    """For mu = I: int I P dz / int P dz = (4/3) (U/H) / (phi g h)^1/2 exactly
    (an unweighted depth mean would give 2 instead of 4/3)."""
    class Linear:
        @staticmethod
        def friction_law(I):
            return np.asarray(I)
    U, H, h, phi, g = np.array([0.1, 1.0]), 9.0, 8.0, 0.6, 0.5
    got = mu_i_depth_averaged(Linear(), U, height=H, surface=h, phi=phi, gravity=g, n=2000)
    assert got == pytest.approx(4 / 3 * (U / H) / math.sqrt(phi * g * h), rel=1e-4)


def test_decay_length_recovers_an_exponential_from_its_maximum(rng):
    from granshear.dem.gravity_study import decay_length

    y = np.arange(0.5, 10, 1.0)
    q = 0.2 * np.exp(-y / 2.5)
    q[0] = 0.5 * q[1]  # a first bin below the peak (wall slip) is skipped
    err = 0.03 * q
    noisy = q * (1 + 0.03 * rng.standard_normal(y.size))
    lam, lam_err = decay_length(y, noisy, err, y_max=8.5)
    assert lam == pytest.approx(2.5, abs=3 * lam_err + 0.02)
    assert 0 < lam_err < 0.3
    assert all(math.isnan(v) for v in decay_length(y, np.exp(y / 3), None))  # rising
    assert all(math.isnan(v) for v in decay_length(y[:2], q[:2], err[:2]))


def _profiles(d, lam_v, lam_t, U=0.2):
    y = np.arange(0.5, 10, 1.0)
    v, s = U * np.exp(-y / lam_v), 0.05 * np.exp(-y / lam_t)
    t = pd.DataFrame({"y": y, "n_samples": 1000, "V": v, "V_err": 0.02 * v,
                      "dv_par": s, "dv_par_err": 0.02 * s, "dv_perp": s,
                      "dv_perp_err": 0.02 * s})
    pd.concat([t.assign(layer="top"), t.assign(layer="bulk")]).to_csv(
        d / "gravity_profiles.csv", index=False)


def test_runs_split_into_flow_curve_finite_size_and_stick_slip(tmp_path):
    from granshear.dem.gravity_study import split_gravity_runs, write_finite_size

    base = [fake_run(tmp_path / f"fc_U{u}", U=u, friction=0.4) for u in (0.05, 0.2, 0.8)]
    big = fake_run(tmp_path / "fs_lx16", U=0.2, friction=0.38,
                   cfg=GravityCellConfig(lx=16, gap=10, fill_height=8, speed=0.2))
    seed = fake_run(tmp_path / "fs_seed", U=0.2, friction=0.41,
                    cfg=GravityCellConfig(lx=8, gap=10, fill_height=8, speed=0.2, seed=7))
    ss = fake_run(tmp_path / "ss", U=0.1, friction=0.4,
                  cfg=GravityCellConfig(lx=8, gap=10, fill_height=8, drive="spring"))
    s = split_gravity_runs([*base, big, seed, ss])
    assert s["flow_curve"] == base and s["stick_slip"] == [ss]
    assert sorted(p.name for p in s["finite_size"]) == ["fc_U0.2", "fs_lx16", "fs_seed"]
    for d, lv in ((base[1], 2.0), (big, 2.4), (seed, 2.1)):
        _profiles(d, lv, 3.0)
    write_finite_size(s["finite_size"], tmp_path / "out")
    t = pd.read_csv(tmp_path / "out" / "gravity_finite_size.csv")
    top = t[t["layer"] == "top"].set_index("run")
    assert top.loc["fs_lx16", "lambda_V"] == pytest.approx(2.4, rel=1e-6)
    assert top.loc["fc_U0.2", "lambda_T"] == pytest.approx(3.0, rel=1e-6)
    summ = json.loads((tmp_path / "out" / "gravity_finite_size.csv.meta.json").read_text())
    lv = summ["diagnostics"]["summary"]["top"]["lambda_V"]
    assert lv["base_run"] == "fc_U0.2"  # the smallest cell, default seed first
    assert lv["others"]["fs_lx16"]["relative"] == pytest.approx(0.2, rel=1e-6)
    assert lv["finite_size_error_relative"] == pytest.approx(0.2, rel=1e-6)


_VAL = __import__("pathlib").Path(__file__).resolve().parents[2] / "docs" / "validation"


@pytest.mark.skipif(not (_VAL / "gravity_finite_size.csv").exists(),
                    reason="the finite-size table is not committed")
def test_committed_finite_size_lengths_regenerate_from_the_committed_profiles():
    from granshear.dem.gravity_study import decay_length

    t = pd.read_csv(_VAL / "gravity_finite_size.csv")
    prof = pd.read_csv(_VAL / "gravity_finite_size_profiles.csv")
    assert len(t) >= 4
    for r in t.itertuples():
        q = prof[(prof["run"] == r.run) & (prof["layer"] == r.layer)]
        lv, lv_err = decay_length(q["y"], q["V"], q["V_err"], y_max=r.gap - 1.5)
        assert lv == pytest.approx(r.lambda_V, rel=1e-4)
        assert lv_err == pytest.approx(r.lambda_V_err, rel=1e-3)
        s = np.sqrt((q["dv_par"] ** 2 + q["dv_perp"] ** 2) / 2)
        s_err = np.sqrt((q["dv_par"] * q["dv_par_err"]) ** 2
                        + (q["dv_perp"] * q["dv_perp_err"]) ** 2) / (2 * s)
        lt, _ = decay_length(q["y"], s, s_err, y_max=r.gap - 1.5)
        assert lt == pytest.approx(r.lambda_T, rel=1e-4)


def _fs_row(run, *, friction, lam=2.0, lx=8, h=8, seed=20011307, k_n=1.5e5, overlap=5e-4,
            steady=True, n=635):
    return {"run": run, "n_grains": n, "lx": lx, "fill_height": h, "gap": 10, "seed": seed,
            "U": 0.2, "k_n": k_n, "friction": friction, "friction_err_blocks": 0.01,
            "steady": steady, "max_overlap": overlap, "layer": "bulk", "lambda_V": lam,
            "lambda_V_err": 0.1, "lambda_T": 2 * lam, "lambda_T_err": 0.2}


def test_finite_size_error_leaves_out_soft_and_unsteady_runs():
    from granshear.dem.gravity_study import finite_size_summary

    t = pd.DataFrame([_fs_row("base", friction=0.40),
                      _fs_row("ok", friction=0.388, lx=16, n=1269),  # -3%
                      _fs_row("soft", friction=0.368, h=16, n=1269, overlap=2.7e-3),  # -8%
                      _fs_row("unsteady", friction=0.44, h=16, lx=16, n=2539, steady=False)])
    f = finite_size_summary(t, "base")["bulk"]["friction"]
    assert f["finite_size_error_relative"] == pytest.approx(0.03)
    assert f["finite_size_error_relative_all"] == pytest.approx(0.10)
    assert f["excluded"] == ["soft", "unsteady"]
    assert f["others"]["ok"]["admitted"] and not f["others"]["soft"]["admitted"]


def test_same_cell_pairs_give_the_packing_spread_and_the_stiffness_effect():
    from granshear.dem.gravity_study import same_cell_differences

    t = pd.DataFrame([_fs_row("base", friction=0.40),
                      _fs_row("big", friction=0.34, lx=16, h=16, n=2539, k_n=1.5e5, overlap=2.7e-3),
                      _fs_row("big_stiff", friction=0.35, lx=16, h=16, n=2539, k_n=3.8e5),
                      _fs_row("big_stiff_seed", friction=0.36, lx=16, h=16, n=2539, k_n=3.8e5 + 1e-6,
                              seed=7, lam=3.0)])
    p = same_cell_differences(t)["bulk"]
    assert set(p) == {"big vs big_stiff", "big vs big_stiff_seed", "big_stiff vs big_stiff_seed"}
    stiff, seed = p["big vs big_stiff"], p["big_stiff vs big_stiff_seed"]
    assert stiff["differ_in"] == ["k_n"] and not stiff["admitted"]
    assert seed["differ_in"] == ["seed"] and seed["admitted"] and seed["n_grains"] == 2539
    assert seed["friction"]["difference"] == pytest.approx(0.01)
    assert seed["friction"]["sigma"] == pytest.approx(0.01 / math.hypot(0.01, 0.01))
    assert seed["lambda_V"]["relative"] == pytest.approx(0.5)


@pytest.mark.skipif(not (_VAL / "gravity_finite_size.csv").exists(),
                    reason="the finite-size table is not committed")
def test_committed_finite_size_error_regenerates_from_the_committed_table():
    """The quoted size errors of docs/validation.md Sec. 9 (e), from the committed rows."""
    from granshear.dem.gravity_study import finite_size_summary, same_cell_differences

    t = pd.read_csv(_VAL / "gravity_finite_size.csv")
    side = json.loads((_VAL / "gravity_finite_size.csv.meta.json").read_text())["diagnostics"]
    for layer, want in side["summary"].items():
        again = finite_size_summary(t, want["friction"]["base_run"])[layer]
        for q in ("friction", "lambda_V", "lambda_T"):
            assert again[q]["finite_size_error_relative"] == pytest.approx(
                want[q]["finite_size_error_relative"], rel=1e-4), (layer, q)
            assert again[q]["excluded"] == want[q]["excluded"]
    pairs = same_cell_differences(t)
    for layer, want in side["same_cell"].items():
        for key, w in want.items():
            assert pairs[layer][key]["friction"]["difference"] == pytest.approx(
                w["friction"]["difference"], rel=1e-4, abs=1e-6)
