"""The spring-driven gravity cell mapped onto granshear.dynamics' slider (no LAMMPS)."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from granshear.dem.config import DENSITY
from granshear.dem.gravity import GravityCellConfig
from granshear.dem.gravity_slider import (
    cell_slider,
    fitted_friction,
    peak_friction,
    predict_stick_slip,
    sensor_analysis,
    wall_mass,
)
from granshear.dynamics import linear_stability_quasi_steady
from granshear.errors import InvalidParameterError

VALIDATION = Path(__file__).resolve().parents[2] / "docs" / "validation"


def spring_cfg(**kw):
    return GravityCellConfig(**{"lx": 8, "gap": 10, "fill_height": 8, "drive": "spring",
                                "drive_speed": 0.2, "spring_stiffness": 1.0, **kw})


def test_known_cell_maps_to_the_right_dimensionless_numbers():
    # A = 8 x 8 d^2; P = 4 m g/d^2; wall 128 m: K = k d/P, M = (m_w/A)/(rho_s d), V/c
    s, u = cell_slider(spring_cfg(), 4.0, mass=128.0)
    c = math.sqrt(4.0 / DENSITY)  # (P/rho_s)^1/2 with rho_s = 6/pi
    assert u["wall_area"] == 64.0 and u["pressure"] == 4.0 and u["air_flow"] == 0.0
    assert s.stiffness == pytest.approx(0.25)
    assert s.mass == pytest.approx(2.0 / DENSITY) == pytest.approx(math.pi / 3)
    assert s.drive == pytest.approx(0.2 / c)
    assert u["time"] == pytest.approx(1 / c)
    # the natural period in (d/g)^1/2 is 2 pi (m_w/(k A))^1/2 whatever the units
    assert s.period * u["time"] == pytest.approx(2 * math.pi * math.sqrt(128.0 / 64.0))


def test_reduced_gravity_is_the_sliders_air_flow():
    """At g_eff = 0.5 the same cell (half the normal stress) maps to the g = 1 slider with
    air flow 0.5, and at_pressure(0.5) is what the run's own pressure gives directly."""
    ref, _ = cell_slider(spring_cfg(), 4.0, mass=128.0)
    s, u = cell_slider(spring_cfg(gravity=0.5), 2.0, mass=128.0)
    assert u["air_flow"] == pytest.approx(0.5) and u["pressure"] == pytest.approx(4.0)
    assert (s.stiffness, s.mass, s.drive) == pytest.approx((ref.stiffness, ref.mass, ref.drive))
    own, _ = cell_slider(spring_cfg(gravity=0.5), 2.0, mass=128.0, reference_gravity=0.5)
    low = s.at_pressure(1 - u["air_flow"])
    assert (low.stiffness, low.mass, low.drive) == pytest.approx(
        (own.stiffness, own.mass, own.drive))


def test_mapping_refuses_what_it_cannot_map():
    with pytest.raises(InvalidParameterError, match="drive"):
        cell_slider(GravityCellConfig(lx=8, gap=10, fill_height=8), 4.0, mass=1.0)
    with pytest.raises(InvalidParameterError, match="normal_stress"):
        cell_slider(spring_cfg(), -1.0, mass=1.0)
    with pytest.raises(InvalidParameterError, match="reference_gravity"):
        cell_slider(spring_cfg(), 4.0, mass=1.0, reference_gravity=0.5 * 0.5)


def test_wall_mass_is_the_glued_grains_and_grows_with_the_wall():
    m8, m16 = wall_mass(spring_cfg()), wall_mass(spring_cfg(lx=16))
    assert m8 > 8 * 8  # the wall stands above the filled height
    assert m16 == pytest.approx(2 * m8, rel=0.02)


def test_fitted_friction_is_the_power_law_in_the_sliders_units():
    U = np.array([0.02, 0.05, 0.2, 0.8, 2.0])
    mu = 0.45 * U**0.09
    c = 1.7
    f, fit = fitted_friction(U, mu, speed_unit=c, static_friction=0.8)
    assert fit["exponent"] == pytest.approx(0.09) and fit["prefactor"] == pytest.approx(0.45)
    m, dm = f.steady(0.3 / c)
    assert float(m) == pytest.approx(0.45 * 0.3**0.09, rel=1e-6)
    assert float(dm) == pytest.approx(0.09 * 0.45 * 0.3**0.09 / (0.3 / c), rel=1e-4)
    # held at the end values outside the measured range (span 1)
    assert float(f.steady(0.001 / c)[0]) == pytest.approx(0.45 * 0.02**0.09, rel=1e-6)
    s, _ = cell_slider(spring_cfg(), 5.4, mass=224.0)
    assert linear_stability_quasi_steady(s, f)["stable"]  # strengthening: stable sliding


def test_peak_friction_is_the_spring_force_before_the_wall_reaches_the_drive():
    t = np.arange(0, 10, 0.1)
    fs = np.minimum(30 * t, 120.0) - 20.0 * (t > 5)  # loads, holds, drops after the release
    v = np.where(t < 4.5, 0.0, 0.3)
    fn = 200 + 50 * np.sin(7 * t)
    mu = peak_friction(t, fs, fn, v, 0.3)
    i = int(np.flatnonzero(v >= 0.3)[0]) + 1
    assert mu == pytest.approx(120.0 / fn[:i].mean())
    assert math.isnan(peak_friction(t, fs, fn, 0 * v, 0.3))


def fake_spring_run(path, signal, noise=2e-4):
    """A finished spring run (sidecar and wall series) with the given stretch signal plus
    white noise of ``noise`` d (the grains' jitter: the analysis estimates it)."""
    cfg = spring_cfg(drive_speed=0.1)
    path.mkdir(parents=True)
    side = {"parameters": cfg.as_dict(), "diagnostics": {"segments": [{"wallclock_s": 1.0}]}}
    (path / "gravity_profiles.csv.meta.json").write_text(json.dumps(side))
    t = np.arange(0, 60, 0.1)
    stretch = signal(t) + noise * np.random.default_rng(3).standard_normal(t.size)
    v = 0.1 - np.gradient(stretch, t)
    pd.DataFrame({"time": t, "v_wall": v, "f_spring": cfg.spring_total * stretch,
                  "f_normal": 300.0}).to_csv(path / "gravity_walls.csv", index=False)
    return path


def test_sensor_analysis_finds_the_slips_of_a_sawtooth(tmp_path):
    """Stuck 3.5 of every 4 time units (the stretch grows at V), then a slip releasing
    all of it: the experiment's analysis counts the slips and their stress drop."""
    period, stick = 4.0, 3.5

    def saw(t):
        ph = t % period
        top = 0.1 * stick
        return 1.0 + np.where(ph < stick, 0.1 * ph, top - top * (ph - stick) / (period - stick))

    r = sensor_analysis(fake_spring_run(tmp_path / "saw", saw))
    assert r["classification"] == "stick-slip"
    assert r["sticking_fraction"] > 0.5
    assert r["slips"] >= 12
    assert r["recurrence_mean"] == pytest.approx(period, rel=0.05)
    # stress drop k x (per area) over P = 300/64
    assert r["stress_drop_over_P_mean"] == pytest.approx(0.35 / (300 / 64), rel=0.15)
    steady = sensor_analysis(fake_spring_run(tmp_path / "st", lambda t: 1.0 + 0 * t))
    assert steady["classification"] == "steady sliding" and steady["slips"] == 0


@pytest.mark.skipif(not (VALIDATION / "gravity_stick_slip.csv").exists(),
                    reason="the stick-slip table is not committed")
def test_committed_stick_slip_table_regenerates_its_numbers():
    """The committed table's slider numbers and predictions follow from its own columns and
    the committed flow curve (no LAMMPS)."""
    t = pd.read_csv(VALIDATION / "gravity_stick_slip.csv")
    side = json.loads((VALIDATION / "gravity_stick_slip.csv.meta.json").read_text())["diagnostics"]
    assert t["K_dyn"].to_numpy() == pytest.approx(
        (t["spring_stiffness"] / t["normal_stress"]).to_numpy(), rel=1e-5)
    assert t["M_dyn"].to_numpy() == pytest.approx(
        (t["wall_mass"] / (t["lx"] * t["fill_height"]) / DENSITY).to_numpy(), rel=1e-5)
    fc = pd.read_csv(VALIDATION / "gravity_flow_curve.csv")
    dia, info = predict_stick_slip(t, fc)
    assert info["friction_fit"]["exponent"] == pytest.approx(
        side["friction_fit"]["exponent"], rel=1e-6)
    c = info["units_at_g1"]["speed"]
    got = {(round(r["drive"] * c, 6), round(1 - r["air_flow"], 6)): r["regime"]
           for r in dia.rows()}
    want = {(round(v, 6), round(g, 6)): p
            for v, g, p in zip(t["drive_speed"], t["gravity"], t["predicted_regime"])}
    assert got == want


def test_signal_slips_counts_the_moving_runs_between_sticks():
    from granshear.dem.gravity_slider import signal_slips

    t = np.arange(0, 40, 0.1)
    ph = t % 4.0
    v = np.where((ph > 3.0) & (ph < 3.6), 0.8, 0.0)  # a 0.6-long slip every 4
    stress = np.where(ph <= 3.0, 0.3 + 0.02 * ph, 0.3)  # reloads, drops 0.06 in the slip
    r = signal_slips(t, v, stress, 0.1)
    assert r["count"] == 10
    assert r["recurrence_mean"] == pytest.approx(4.0, abs=0.05)
    assert r["duration_mean"] == pytest.approx(0.7, abs=0.11)  # stuck sample to stuck sample
    assert r["stress_drop_mean"] == pytest.approx(0.06, abs=0.003)
    assert r["release_mean"] == pytest.approx(0.36, abs=0.003)  # loaded 3 x 0.02 above 0.3
    assert signal_slips(t, 0 * t + 0.1, stress, 0.1)["count"] == 0
    # a one-sample dip to 0 is flicker, and a moving stretch slower than the drive is creep
    flick = v.copy()
    flick[(ph > 3.25) & (ph < 3.35)] = 0.0
    assert signal_slips(t, flick, stress, 0.1)["count"] == 10
    assert signal_slips(t, 0.5 * v / 0.8 * 0.1, stress, 0.1)["count"] == 0
    with pytest.raises(InvalidParameterError, match="drive"):
        signal_slips(t, v, stress, 0.0)


def test_signal_slips_keeps_a_short_stick_at_the_record_start():
    """The force channel's rule (measure.force.slip_runs): a stuck stretch touching the
    record's start is kept whatever its length (the stick began before the record), so
    the slip after it is complete; the old copy made 2 stuck samples moving and lost it."""
    from granshear.dem.gravity_slider import signal_slips

    t = np.arange(0, 10, 0.1)
    v = np.zeros(t.size)
    v[2:8] = 0.8  # a slip right after a 2-sample stick at the start
    v[50:56] = 0.8
    stress = 0.3 + 0.001 * np.arange(t.size)
    assert signal_slips(t, v, stress, 0.1)["count"] == 2


def test_report_section_draws_the_stick_slip_diagram_and_lists_the_finite_size(tmp_path):
    from granshear.dem.report import load_validation, validation_figures, validation_html

    rows = [{"drive_speed": v, "gravity": g, "n_grains": 635, "peak_friction": 0.6,
             "regime": "stick-slip" if v < 0.2 else "steady",
             "predicted_regime": "stick-slip" if g > 0.4 else "oscillating"}
            for v in (0.1, 0.3) for g in (0.25, 1.0)]
    pd.DataFrame(rows).to_csv(tmp_path / "gravity_stick_slip.csv", index=False)
    pd.DataFrame({"U": [0.2, 0.2], "n_grains": [635, 1270], "layer": ["bulk", "bulk"]}).to_csv(
        tmp_path / "gravity_finite_size.csv", index=False)
    summ = {q: {"finite_size_error_relative": r, "excluded": ["fs_soft"] if q == "friction" else []}
            for q, r in (("friction", 0.05), ("lambda_V", 0.12), ("lambda_T", 0.2))}
    pair = {"differ_in": ["seed"], "n_grains": 2539, "admitted": True,
            **{q: {"relative": r, "sigma": 1.5} for q, r in
               (("friction", 0.02), ("lambda_V", -0.3), ("lambda_T", 0.1))}}
    stiff = {**pair, "differ_in": ["k_n"]}
    (tmp_path / "gravity_finite_size.csv.meta.json").write_text(json.dumps(
        {"diagnostics": {"summary": {"bulk": summ},
                         "same_cell": {"bulk": {"a vs b": pair, "a vs c": stiff}}}}))
    data = load_validation(tmp_path)
    figs, _ = validation_figures(data)
    assert "dem_gravity_stick_slip" in figs
    text = validation_html(data)
    assert "runs in stick-slip of 4" in text and "agrees in 2 of 4" in text
    assert "lambda_V 12%" in text and "635-1270 grains" in text
    assert "left out (unsteady or overlap over the bound): fs_soft" in text
    assert "packing spread at 2539 grains (two seeds, bulk; a vs b)" in text
    assert "lambda_V -30% (+1.5 sigma)" in text and "a vs c" not in text  # k_n: not packing


@pytest.mark.skipif(not (VALIDATION / "gravity_stick_slip_series.csv").exists(),
                    reason="the stick-slip series are not committed")
def test_committed_wall_signals_give_the_committed_regimes():
    """dynamics.classify_velocity on the committed wall signals gives the table's regimes."""
    from granshear.dynamics import classify_velocity

    t = pd.read_csv(VALIDATION / "gravity_stick_slip.csv").set_index("run")
    s = pd.read_csv(VALIDATION / "gravity_stick_slip_series.csv")
    assert set(s["run"]) == set(t.index)
    for run, w in s.groupby("run"):
        r = classify_velocity(w["time"], w["v_wall"], t.loc[run, "drive_speed"])
        assert r["regime"] == t.loc[run, "regime"]
        assert r["zero_fraction"] == pytest.approx(t.loc[run, "zero_fraction"], abs=2e-3)
