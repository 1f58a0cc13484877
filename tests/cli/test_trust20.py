"""The hostile user, session 20: fit-model, force, dynamics, report, calibrate.

Each test names the command line that misbehaved and what it did before the fix.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from granshear.cli import main

DEMO_PROFILES = Path(__file__).resolve().parents[1] / "data" / "demo_profiles.csv"


def _one_error_line(capsys):
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln]
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.mark.parametrize("flags, named", [
    # ran the whole fit (minutes) on an overflowing chi2, ended unconverged at its start
    # and printed the start's numbers with exit 0
    (["--friction", "1e300", "1"], "--friction"),
    (["--friction", "0.3", "1e-300"], "--friction"),
    # every trial cell failed; after minutes: 'failed: no steady state at the optimum'
    (["--inner-radius", "-0"], "--inner-radius"),
    (["--inner-radius", "nan"], "--inner-radius"),
])
def test_fit_model_refuses_absurd_flags_before_fitting(tmp_path, capsys, flags, named):
    out = tmp_path / "fm.json"
    rc = main(["fit-model", str(DEMO_PROFILES), "--height", "16", "-o", str(out), *flags])
    line = _one_error_line(capsys)
    assert rc == 2 and named in line, line
    assert list(tmp_path.iterdir()) == []


def test_fit_model_unconverged_fit_prints_no_numbers_and_fails(tmp_path, capsys, monkeypatch):
    # an optimizer stopped by its evaluation limit (success False) was written and its
    # values printed with exit 0
    import granshear.fit_model as fm

    real = fm.least_squares

    def stopped_early(*a, **k):
        k["max_nfev"] = 1
        return real(*a, **k)

    monkeypatch.setattr(fm, "least_squares", stopped_early)
    out = tmp_path / "fm.json"
    rc = main(["fit-model", str(DEMO_PROFILES), "--height", "16", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "did not converge" in err and "nothing written" in err
    assert "delta =" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["fit", "fit-model"])
def test_a_folder_given_as_profiles_is_called_a_folder(tmp_path, capsys, command):
    # fit: "'x.csv': Is a directory"; fit-model: "'x.csv' does not exist" ('.': "unknown
    # format ''")
    folder = tmp_path / "x.csv"
    folder.mkdir()
    rc = main([command, str(folder), "--height", "16", "-o", str(tmp_path / "o.json")])
    line = _one_error_line(capsys)
    assert rc == 2 and "is a folder" in line and "x.csv" in line, line


def test_force_noise_free_record_counts_the_true_slips(tmp_path, capsys):
    # a simulated record without sensor noise: the noise estimate was rounding (5e-19 m),
    # the stuck band 4e-13 of the motor speed: 156 slips and a sticking fraction 0.32
    # (truth: 13 slips, stuck 96 % of the time), exit 0
    from granshear.measure.force import synthetic_sensor_signal

    sig, truth = synthetic_sensor_signal(duration_s=20, sensor_noise_m=0.0, rng=1)
    n_true = len(truth["events"])
    stuck_true = 1 - truth["events"]["duration_s"].sum() / 20.0
    src = tmp_path / "sensor.csv"
    sig.to_csv(src, index=False)
    out = tmp_path / "f.csv"
    assert main(["force", str(src), "--filled-height", "30", "--motor-hz", "0.05",
                 "-o", str(out)]) == 0
    side = json.loads((tmp_path / "f.csv.meta.json").read_text())
    d = side["diagnostics"]
    assert d["slip_durations_s"]["count"] == n_true == 13
    assert abs(d["sticking_fraction"] - stuck_true) < 0.01  # stick edges: a window each
    assert any("resolution floor" in w for w in side["warnings"])
    assert "resolution floor" in capsys.readouterr().err


@pytest.mark.parametrize("flags, named", [
    # the flow-curve spline extrapolated to log(1e300): "static_friction 0 is below the
    # whole flow curve" (a flag the user did not pass)
    (["--stick-speed", "1e300"], "--stick-speed"),
    # "failed: slip integration failed: Required step size is less than spacing ..."
    (["--static-friction", "1e300"], "--static-friction"),
])
def test_dynamics_simulate_names_the_absurd_flag(tmp_path, capsys, flags, named):
    rc = main(["dynamics", "simulate", "--drive-hz", "0.01", "-o", str(tmp_path / "d.json"),
               *flags])
    line = _one_error_line(capsys)
    assert rc == 2 and named in line, line
    assert list(tmp_path.iterdir()) == []


def test_force_prints_what_it_found(tmp_path, capsys):
    # granshear force wrote its table and sidecar and printed nothing at all (not even its
    # warnings: they were only in the sidecar)
    from granshear.measure.force import synthetic_sensor_signal

    sig, truth = synthetic_sensor_signal(duration_s=10, rng=np.random.default_rng(3))
    src = tmp_path / "sensor.csv"
    sig.to_csv(src, index=False)
    assert main(["force", str(src), "--filled-height", "30", "--motor-hz", "0.05",
                 "-o", str(tmp_path / "f.csv")]) == 0
    err = capsys.readouterr().err
    assert "stick-slip" in err and f"{len(truth['events'])} slip" in err
    assert "wrote" in err and "f.csv" in err


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fit")
    assert main(["fit", str(DEMO_PROFILES), "--height", "16", "-o", str(tmp / "fit.json")]) == 0
    return tmp / "fit.json"


@pytest.mark.parametrize("doc", [
    {"fits": "x", "ranking": [], "data": {}},          # AttributeError: 'str' ... 'items'
    {"fits": {}, "ranking": [1], "data": {}},          # TypeError: 'int' ... subscriptable
    {"fits": {}, "ranking": [], "data": []},           # AttributeError: 'list' ... 'get'
])
def test_report_compare_with_wrong_types_is_one_error_line(tmp_path, capsys, fitted, doc):
    # granshear report --compare bad.json: "internal error: AttributeError: 'str' object
    # has no attribute 'items' (a granshear bug ...)", exit 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    before = bad.read_bytes()
    rc = main(["report", "--profiles", str(DEMO_PROFILES), "--fit", str(fitted),
               "--compare", str(bad), "-o", str(tmp_path / "rep")])
    line = _one_error_line(capsys)
    assert rc == 2 and "--compare" in line and "internal error" not in line, line
    assert not (tmp_path / "rep").exists() and bad.read_bytes() == before


@pytest.fixture(scope="module")
def two_stills(tmp_path_factory):
    from granshear.measure.synthetic import write_tiff

    tmp = tmp_path_factory.mktemp("stills")
    rng = np.random.default_rng(2)
    paths = []
    for name in ("a", "b"):
        frame = rng.integers(0, 255, size=(64, 64)).astype(np.uint8)
        paths.append(write_tiff(tmp / f"{name}.tif", [frame]))
    return paths


@pytest.mark.parametrize("flags, named", [
    # 'out of memory' (exit 1) after both stills were located
    (["--n-boot", "1000000000000"], "--n-boot"),
    # accepted: every grain matched with every other within 1e300 px
    (["--grain-diameter", "1e300"], "--grain-diameter"),
    (["--grain-diameter", "40"], "--grain-diameter"),
])
def test_calibrate_light_offset_refuses_absurd_sizes(tmp_path, capsys, two_stills, flags,
                                                     named):
    a, b = two_stills
    rc = main(["calibrate", "light-offset", str(a), str(b), "--diameter", "9",
               "-o", str(tmp_path / "light.json"), *flags])
    line = _one_error_line(capsys)
    assert rc == 2 and named in line, line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("err", ["zz", [1.0], [-0.1, 0.1], [True, False]])
def test_read_light_offset_refuses_a_bad_offset_error(tmp_path, err):
    # profiles --calibration accepted offset_err_px "zz" and wrote it into the profiles'
    # and the fit's sidecars as the offset's error
    from granshear.errors import InputDataError
    from granshear.measure.calibrate import KIND, read_light_offset

    p = tmp_path / "light.json"
    p.write_text(json.dumps({"kind": KIND, "offset_px": [0.1, -0.05], "offset_err_px": err,
                             "grain_diameter_px": 12.0}))
    with pytest.raises(InputDataError, match="offset_err_px"):
        read_light_offset(p)
    p.write_text(json.dumps({"kind": KIND, "offset_px": [0.1, -0.05],
                             "offset_err_px": [0.01, 0.0], "grain_diameter_px": 12.0}))
    assert read_light_offset(p)["offset_err_px"] == [0.01, 0.0]


def test_force_never_overwrites_its_input(tmp_path, capsys):
    # granshear force s.csv -o s.csv --force replaced the sensor record by its own output
    from granshear.measure.force import synthetic_sensor_signal

    sig, _ = synthetic_sensor_signal(duration_s=5, rng=1)
    src = tmp_path / "s.csv"
    sig.to_csv(src, index=False)
    link = tmp_path / "link.csv"
    link.symlink_to(src)
    before = src.read_bytes()
    for out in (src, link):
        rc = main(["force", str(src), "--filled-height", "30", "--motor-hz", "0.05",
                   "-o", str(out), "--force"])
        line = _one_error_line(capsys)
        assert rc == 2 and "is the input" in line, line
    assert src.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "s.csv"]


@pytest.mark.parametrize("command", [["fit"], ["fit-model"], ["compare"]])
def test_profiles_stages_never_overwrite_their_input(tmp_path, capsys, command):
    src = tmp_path / "p.json"  # a .json name, so that the output suffix check passes
    src.write_bytes(DEMO_PROFILES.read_bytes())
    before = src.read_bytes()
    rc = main([*command, str(src), "--height", "16", "-o", str(src), "--force"])
    line = _one_error_line(capsys)
    assert rc == 2 and "is the input" in line, line
    assert src.read_bytes() == before


@pytest.mark.parametrize("kw", [{"zero_band": float("nan")}, {"zero_band": -1.0},
                                {"zero_band": 0.0}, {"zero_band": 1e300},
                                {"min_stick": 0}, {"min_stick": 2.5}])
def test_signal_slips_refuses_a_meaningless_band(kw):
    # the DEM spring run's slip counter: these counted 0 slips in silence (no sample
    # stuck, or every one) on a record with two
    from granshear.dem.gravity_slider import signal_slips
    from granshear.errors import InvalidParameterError

    t = np.arange(100.0)
    v = np.zeros(100)
    v[20:30] = v[50:60] = 2.0
    assert signal_slips(t, v, t.copy(), 1.0)["count"] == 2
    with pytest.raises(InvalidParameterError, match=next(iter(kw))):
        signal_slips(t, v, t.copy(), 1.0, **kw)


def test_fit_model_profiles_each_name_once(tmp_path, capsys, monkeypatch):
    # '--profile delta,delta' ran the profile likelihood of delta twice (4 refits each)
    from granshear.fit_model import ClosureFit

    calls = []

    def fake_profile(self, name):
        calls.append(name)
        v = self.values[name]
        return {"best": v, "values": [v], "delta_chi2": [0.0], "threshold": 1.0,
                "interval": [None, None], "stderr_profile": None,
                "stderr_linearized": self.stderr[name]}

    monkeypatch.setattr(ClosureFit, "profile", fake_profile)
    out = tmp_path / "fm.json"
    assert main(["fit-model", str(DEMO_PROFILES), "--height", "16", "-o", str(out),
                 "--profile", "delta,beta,delta"]) == 0
    assert calls == ["delta", "beta"]
    assert json.loads(out.read_text())["parameters"]["profile"] == ["delta", "beta"]


@pytest.mark.parametrize("exc", [KeyboardInterrupt, OSError])
def test_interrupted_before_the_sidecar_leaves_no_output(tmp_path, capsys, monkeypatch, exc):
    # Ctrl-C (or a full disk) between the table and its sidecar left force's f.csv without
    # its sidecar, while the error line said "nothing was left at the output paths"
    import granshear.cli.force as cli_force
    from granshear.measure.force import synthetic_sensor_signal

    sig, _ = synthetic_sensor_signal(duration_s=5, rng=1)
    src = tmp_path / "s.csv"
    sig.to_csv(src, index=False)

    def fails(*a, **k):
        raise exc(28, "No space left on device") if exc is OSError else exc()

    monkeypatch.setattr(cli_force, "write_sidecar", fails)
    out = tmp_path / "out" / "f.csv"
    out.parent.mkdir()
    rc = main(["force", str(src), "--filled-height", "30", "--motor-hz", "0.05",
               "-o", str(out)])
    assert rc in (2, 130), rc
    _one_error_line(capsys)
    assert list(out.parent.iterdir()) == []


def test_written_together_keeps_files_it_did_not_touch(tmp_path):
    from granshear.io import written_together

    old, new = tmp_path / "old.txt", tmp_path / "new.txt"
    old.write_text("keep")
    with pytest.raises(KeyboardInterrupt), written_together(old, new):
        new.write_text("half")
        raise KeyboardInterrupt
    assert old.read_text() == "keep" and not new.exists()


def test_symlink_loop_or_dangling_link_as_movie_is_named(tmp_path, capsys):
    """A movie path that is a symbolic link loop (or points nowhere) was reported as 'does
    not exist'; now the message says it is a link that cannot be followed (exit 2)."""
    from granshear.cli import main

    a, b, d = tmp_path / "a.tif", tmp_path / "b.tif", tmp_path / "d.tif"
    a.symlink_to(b)
    b.symlink_to(a)
    d.symlink_to(tmp_path / "missing.tif")
    for m in (a, d):
        assert main(["track", str(m), "--diameter", "10", "-o", str(tmp_path / "t.csv")]) == 2
        err = capsys.readouterr().err
        assert "symbolic link that cannot be followed" in err and "Traceback" not in err
    assert not (tmp_path / "t.csv").exists()
