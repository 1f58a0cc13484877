"""Force channel: stress conversion, stick-slip detection, slip statistics, CLI."""

import argparse
import json
import math
import os

import numpy as np
import pandas as pd
import pytest

from granshear.errors import InputDataError, InvalidParameterError, OutputExistsError
from granshear.io import sidecar_path
from granshear.measure.force import (
    analyze_force, sensor_noise, stress_from_displacement, synthetic_sensor_signal,
)


@pytest.fixture(autouse=True)
def _strict_float():
    with np.errstate(all="raise", under="ignore"):
        yield


@pytest.fixture(scope="module")
def stick_slip():
    sig, truth = synthetic_sensor_signal("stick-slip", duration_s=20, rng=1)
    res = analyze_force(sig["time"], sig["displacement_mm"] * 1e-3, motor_hz=0.05,
                        filled_height_m=0.03)
    return sig, truth, res


def test_stress_exact_for_constant_displacement():
    # sigma = k x r / (2 pi R^2 h): 220 N/m * 1 mm * 4.2 mm / (2 pi (51 mm)^2 30 mm)
    s = stress_from_displacement(np.full(5, 1e-3), filled_height_m=0.03)
    expect = 220 * 1e-3 * 4.2e-3 / (2 * math.pi * 0.051**2 * 0.03)
    assert np.all(s == pytest.approx(expect, rel=1e-14))
    t = np.arange(200) * 0.01
    res = analyze_force(t, np.full(t.size, 1e-3), motor_hz=0.1, filled_height_m=0.03, window=5)
    assert np.allclose(res.table["stress_Pa"], expect, rtol=1e-14)
    # a constant deflection: the cylinder turns with the motor
    assert np.allclose(res.table["velocity_over_motor"], 1.0)


def test_sensor_noise_estimate(rng):
    x = np.sin(np.linspace(0, 10, 20000)) * 1e-3 + 2e-6 * rng.standard_normal(20000)
    # 20000 samples: the MAD estimate has ~1 % relative error
    assert sensor_noise(x) == pytest.approx(2e-6, rel=0.04)


def test_stick_slip_detected(stick_slip):
    _, _, res = stick_slip
    assert res.classification == "stick-slip"
    assert res.statistics["sticking_fraction"] > 0.5
    assert res.statistics["velocity_noise_over_motor"] <= 0.1


def test_steady_sliding_not_stick_slip():
    sig, truth = synthetic_sensor_signal("steady", duration_s=10, force_noise_N=0.02, rng=2)
    res = analyze_force(sig["time"], sig["displacement_mm"] * 1e-3, motor_hz=0.05,
                        filled_height_m=0.03)
    assert res.classification == "steady sliding"
    assert res.statistics["sticking_fraction"] < 0.01
    assert res.statistics["mean_velocity_over_motor"] == pytest.approx(1.0, abs=0.02)
    assert len(res.events) == 0


def test_slip_statistics_match_generator(stick_slip):
    _, truth, res = stick_slip
    ev, tr = res.events, truth["events"]
    win = res.statistics["window_s"]
    t_end = 20.0
    tr = tr[(tr["start_s"] > win) & (tr["end_s"] < t_end - win)].reset_index(drop=True)
    assert len(ev) == len(tr) >= 10
    # onsets and durations within one smoothing window (the filter blurs the edges)
    assert np.all(np.abs(ev["start_s"] - tr["start_s"]) < win)
    assert np.all(np.abs(ev["duration_s"] - tr["duration_s"]) < win)
    # stress drops: the spring-force drop converted exactly, within 1 % (smoothing)
    to_pa = 4.2e-3 / (2 * math.pi * 0.051**2 * 0.03)
    assert np.allclose(ev["stress_drop_Pa"], tr["stress_drop_N"] * to_pa, rtol=0.01)
    rec = res.statistics["recurrence_intervals_s"]
    assert rec["mean"] == pytest.approx(np.diff(tr["start_s"]).mean(), rel=0.01)
    assert rec["count"] == len(tr) - 1
    assert res.statistics["stress_drops_Pa"]["std"] is not None


def test_velocity_is_the_true_one_within_the_reported_noise(stick_slip):
    """The cylinder velocity from the sensor, against the velocity of the generator's
    noise-free deflection through the same filter: the difference is the sensor noise
    alone, and its RMS is the reported velocity_noise_over_motor (within 10 %; measured
    0.0885 against 0.0909).  Catches a wrong lever arm or sign in 2 pi f - x'/r (slips
    reach 46 times the motor speed) and a wrong noise gain of the filter."""
    from scipy.signal import savgol_filter

    sig, truth, res = stick_slip
    w = res.statistics["window_samples"]
    dt = res.statistics["sample_interval_s"]
    omega_m = 2 * math.pi * truth["motor_hz"]
    xdot = savgol_filter(truth["x_true_m"], w, 2, deriv=1, delta=dt, mode="interp")
    u_true = (omega_m - xdot / truth["lever_arm_m"]) / omega_m
    diff = (res.table["velocity_over_motor"].to_numpy() - u_true)[w:-w]
    assert u_true.max() > 20  # the slips are resolved, so a 10 % scale error shows
    rms = float(np.sqrt(np.mean(diff**2)))
    assert rms == pytest.approx(res.statistics["velocity_noise_over_motor"], rel=0.1)
    # at rest while stuck: the mean over the stuck samples is 0 within 0.02 motor speeds
    stuck = res.table["stuck"].to_numpy()
    assert abs(res.table["velocity_over_motor"].to_numpy()[stuck].mean()) < 0.02


def _designed_record(bumps, *, window=31, noise_m=2e-6, seed=3):
    """A 6 s, 1 kHz sensor record whose cylinder velocity is 0 except for sin^2 bumps.

    ``bumps``: (start_s, width_s, peak) in motor speeds.  The deflection is the motor's
    travel minus the cylinder's, plus white sensor noise of ``noise_m``."""
    hz, fm, r = 1000.0, 0.05, 4.2e-3
    t = np.arange(6000) / hz
    u = np.zeros_like(t)
    for t0, width, peak in bumps:
        m = (t > t0) & (t < t0 + width)
        u[m] += peak * np.sin(np.pi * (t[m] - t0) / width) ** 2
    x = np.cumsum(1 - u) / hz * 2 * math.pi * fm * r
    x += noise_m * np.random.default_rng(seed).standard_normal(t.size)
    return analyze_force(t, x - x.mean(), motor_hz=fm, filled_height_m=0.03, window=window)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_a_pause_shorter_than_the_window_does_not_split_a_slip(seed):
    """Two 80 ms slips (peaks 20 and 10 motor speeds) 30 ms apart: the velocity filter
    (31 samples) sees a stuck stretch of 17-19 samples between them (measured), shorter
    than its window: flicker, one slip (two without the min_stick rule of slip_runs).
    100 ms apart the stuck stretch is 85-87 samples: two slips."""
    res = _designed_record([(2.0, 0.08, 20.0), (2.11, 0.08, 10.0)], seed=seed)
    assert len(res.events) == 1
    assert res.events["start_s"][0] == pytest.approx(2.0, abs=0.031)
    res = _designed_record([(2.0, 0.08, 20.0), (2.18, 0.08, 10.0)], seed=seed)
    assert len(res.events) == 2
    assert res.events["start_s"][1] == pytest.approx(2.18, abs=0.031)


@pytest.mark.parametrize("seed", [3, 4, 6])
def test_creep_inside_the_noise_band_is_not_a_slip(seed):
    """A 100 ms creep bump to 1.1 times the stuck band (band 0.091-0.093 motor speeds at
    31 samples, 2 um noise) is no slip; a bump to 5 bands is.  The noise lifts the creep
    above the band, so without the min_peak = 2 band rule of slip_runs it is a slip: over
    seeds 3-22, 18 of 20 records (measured; 1 of 20 with the rule)."""
    band = 3 * _designed_record([], seed=seed).statistics["velocity_noise_over_motor"]
    assert 0.08 < band < 0.1
    res = _designed_record([(2.0, 0.1, 1.1 * band)], seed=seed)
    assert len(res.events) == 0
    res = _designed_record([(2.0, 0.1, 5 * band)], seed=seed)
    assert len(res.events) == 1


def test_slip_runs_rules():
    """slip_runs on exact samples: flicker sticks merge, slow stretches and stretches at
    the record's ends are left out, a short stick at the record's start is kept."""
    from granshear.measure.force import slip_runs

    v = np.zeros(40)
    v[5:15] = 2.0
    v[9:11] = 0.0  # a 2-sample stick inside the first slip
    v[20:25] = 0.5  # creep below min_peak
    v[30:33] = 3.0
    stuck = v < 0.1
    assert slip_runs(v, stuck, min_stick=3, min_peak=1.0) == [(5, 14), (30, 32)]
    assert slip_runs(v, stuck, min_stick=2, min_peak=1.0) == [(5, 8), (11, 14), (30, 32)]
    assert slip_runs(v, stuck, min_stick=3, min_peak=0.4) == [(5, 14), (20, 24), (30, 32)]
    w = np.r_[0.0, 0.0, 2.0, 2.0, np.zeros(10), 2.0, 2.0]  # 2-sample stick at the start
    assert slip_runs(-w, w < 0.1, min_stick=3, min_peak=1.0) == [(2, 3)]  # the end is open
    # a peak equal to min_peak counts (signal_slips: a slip "reaches" the drive)
    assert slip_runs(v, stuck, min_stick=3, min_peak=2.0) == [(5, 14), (30, 32)]
    # a record that starts moving: that stretch is incomplete; a 1-sample stick at the
    # record's end is kept (not flicker), so the slip before it is complete
    u = np.r_[2.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 2.0, 0.0]
    assert slip_runs(u, u < 0.1, min_stick=3, min_peak=1.0) == [(6, 7)]


def test_noise_too_high_is_unresolved():
    sig, _ = synthetic_sensor_signal("steady", duration_s=2, sensor_noise_m=2e-4, rng=3)
    res = analyze_force(sig["time"], sig["displacement_mm"] * 1e-3, motor_hz=0.05,
                        filled_height_m=0.03, window=5)
    assert res.classification == "unresolved"
    assert res.warnings


def test_bad_sensor_input():
    t = np.arange(100) * 0.01
    x = np.zeros(100)
    with pytest.raises(InputDataError, match="uniformly"):
        analyze_force(t ** 2, x, motor_hz=0.1, filled_height_m=0.03)
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(InputDataError, match="NaN"):
        analyze_force(t, bad, motor_hz=0.1, filled_height_m=0.03)
    with pytest.raises(InvalidParameterError, match="filled_height"):
        analyze_force(t, x, motor_hz=0.1, filled_height_m=0)
    with pytest.raises(InvalidParameterError, match="window"):
        analyze_force(t, x, motor_hz=0.1, filled_height_m=0.03, window=4)


@pytest.mark.parametrize("kw, match", [
    ({"filled_height_m": 1e297}, "filled_height_m = 1e.297 m is beyond"),
    ({"spring_constant_N_m": 1e305}, "spring_constant_N_m .* beyond"),
    ({"inner_radius_m": 1e4}, "inner_radius_m .* beyond"),
    ({"lever_arm_m": 1e-200, "inner_radius_m": 900.0, "filled_height_m": 900.0},
     "lever_arm_m = 1e-200 m is below"),  # was "not representable"; now below any cell's
    ({"filled_height_m": 1e-303}, "filled_height_m = 1e-303 m is below"),  # was 5.7e299 Pa
    ({"inner_radius_m": 1e-303}, "inner_radius_m .* below"),  # was a ZeroDivisionError
    ({"motor_hz": 1e9}, "motor_hz .* beyond"),
])
def test_out_of_range_apparatus_is_refused(kw, match):
    """Absurd apparatus numbers (a unit mistake) are refused, never turned into 1e-300 Pa or inf."""
    t = np.arange(100) * 0.01
    x = 1e-4 * (1 + 0.1 * np.sin(t))
    args = {"motor_hz": 0.1, "filled_height_m": 0.03, **kw}
    with pytest.raises(InvalidParameterError, match=match):
        analyze_force(t, x, **args)


def test_huge_displacement_is_refused():
    t = np.arange(100) * 0.01
    with pytest.raises(InputDataError, match="displacement reaches 1.1e.303 m"):
        analyze_force(t, np.full(100, 1.1e303), motor_hz=0.1, filled_height_m=0.03)


# --------------------------------------------------------------------------- CLI

def _cli(argv):
    from granshear.cli.force import register as register_force

    parser = argparse.ArgumentParser()
    register_force(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["force", *argv])
    return args.func(args)


def test_cli_force(tmp_path, stick_slip):
    sig, truth, res = stick_slip
    path = tmp_path / "sensor.csv"
    sig.to_csv(path, index=False)
    before = (path.read_bytes(), os.stat(path).st_mtime_ns)
    out = tmp_path / "force.csv"
    argv = [str(path), "--filled-height", "30", "--motor-hz", "0.05", "-o", str(out)]
    assert _cli(argv) == 0
    table = pd.read_csv(out)
    assert {"time_s", "stress_Pa", "cylinder_velocity_rad_s"} <= set(table.columns)
    side = json.loads(sidecar_path(out).read_text())
    assert side["diagnostics"]["classification"] == "stick-slip"
    assert side["parameters"]["units"] == "mm"
    assert len(side["diagnostics"]["events"]["duration_s"]) == len(res.events)
    assert (path.read_bytes(), os.stat(path).st_mtime_ns) == before
    with pytest.raises(OutputExistsError):
        _cli(argv)
    assert _cli([*argv, "--force"]) == 0


def test_cli_units_and_experiment(tmp_path, stick_slip):
    sig, _, res = stick_slip
    path = tmp_path / "sensor.csv"
    pd.DataFrame({"time": sig["time"], "displacement": sig["displacement_mm"] / 1e3}).to_csv(
        path, index=False)
    exp = tmp_path / "exp.toml"
    exp.write_text("[force]\nfilled_height_mm = 30\nmotor_hz = 0.05\n")
    out = tmp_path / "f.csv"
    with pytest.raises(InvalidParameterError, match="--units"):
        _cli([str(path), "--experiment", str(exp), "-o", str(out)])
    assert _cli([str(path), "--experiment", str(exp), "--units", "m", "-o", str(out)]) == 0
    assert np.allclose(pd.read_csv(out)["stress_Pa"], res.table["stress_Pa"])
    with pytest.raises(InvalidParameterError, match="filled height"):
        _cli([str(path), "--units", "m", "--motor-hz", "1", "-o", str(tmp_path / "g.csv")])


def test_wired_into_granshear_main(tmp_path, capsys):
    from granshear.cli import main

    sig, _ = synthetic_sensor_signal("steady", duration_s=2, rng=4)
    path = tmp_path / "s.parquet"
    sig.to_parquet(path)
    out = tmp_path / "f.parquet"
    argv = ["force", str(path), "--filled-height", "30", "--motor-hz", "0.05", "-o", str(out)]
    assert main(argv) == 0
    assert pd.read_parquet(out)["stuck"].mean() < 0.01
    assert main(argv) == 2
    assert "--force" in capsys.readouterr().err
