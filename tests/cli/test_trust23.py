"""Trust faults of 2026-12-17: time units named where a user converts, a bin's density
from an angular span its features cannot measure, the report asking for a given --fps."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InvalidParameterError
from granshear.measure.profiles import compute_profiles, synthetic_tracks
from granshear.report import _units_text
from granshear.units import Calibration, check_time_unit

D = 50.0


@pytest.fixture(scope="module")
def tracks_csv(tmp_path_factory):
    tracks, truth = synthetic_tracks(n_frames=60, grains_per_row=15, sigma=0.3,
                                     rng=np.random.default_rng(3))
    p = tmp_path_factory.mktemp("t23") / "tracks.csv"
    tracks.to_csv(p, index=False)
    return p, truth


def _geo(truth):
    return ["--center", *(str(c) for c in truth["center"]), "--inner-radius",
            str(truth["inner_radius"]), "--grain-diameter", str(D), "--y-max", "10",
            "--n-boot", "20", "--no-progress"]


def _fit_units(tmp_path, prof):
    """fit.json's ``units`` as ``granshear fit`` records them (the demo test runs fit)."""
    from granshear.fit import profile_units

    return {"units": profile_units(prof)}


# ---- 1. the time unit of --fps, named in every output
def test_time_unit_names_every_output(tracks_csv, tmp_path, capsys):
    p, truth = tracks_csv
    out = tmp_path / "p.csv"
    assert main(["profiles", str(p), *_geo(truth), "--fps", "3.5", "--time-unit", "d/c",
                 "-o", str(out)]) == 0
    assert "speeds in c" in capsys.readouterr().err
    side = json.loads((tmp_path / "p.csv.meta.json").read_text())
    u = side["diagnostics"]["units"]
    assert (u["v"], u["dv"], u["shear_rate"], u["time"]) == ("c", "c", "c/d", "d/c")
    assert side["diagnostics"]["conversion"]["time_unit"] == "d/c"
    assert side["parameters"]["fps_time_unit"] == "d/c"
    doc = _fit_units(tmp_path, out)
    assert doc["units"]["speed"] == "c"
    text = _units_text(doc)
    assert "speeds in c " in text and "3.5 frames per d/c" in text and "d/s" not in text
    assert "--fps" not in text and "mm/" not in text


def test_ordinary_fps_still_says_d_per_s(tracks_csv, tmp_path):
    p, truth = tracks_csv
    out = tmp_path / "p.csv"
    assert main(["profiles", str(p), *_geo(truth), "--fps", "100", "--grain-diameter-mm",
                 "0.75", "-o", str(out)]) == 0
    side = json.loads((tmp_path / "p.csv.meta.json").read_text())
    u = side["diagnostics"]["units"]
    assert (u["v"], u["shear_rate"], u["time"]) == ("d/s", "1/s", "s")
    assert "v_mm_s" in pd.read_csv(out).columns and u["v_mm_s"] == "mm/s"
    assert _fit_units(tmp_path, out)["units"]["speed"] == "d/s"


def test_time_unit_scales_nothing():
    # only a label: the same fps gives the same numbers in any named unit
    tracks, truth = synthetic_tracks(n_frames=40, rows=[0.5, 1.5], grains_per_row=8,
                                     rng=np.random.default_rng(1))
    kw = {"center": truth["center"], "inner_radius": truth["inner_radius"],
          "grain_diameter": D, "fps": 2.0, "y_max": 2, "n_boot": 20, "rng": 0}
    a = compute_profiles(tracks, **kw)
    b = compute_profiles(tracks, time_unit="ms", **kw)
    pd.testing.assert_frame_equal(a.table, b.table)
    assert b.metadata["units"]["v"] == "d/ms" and b.metadata["units"]["shear_rate"] == "1/ms"


@pytest.mark.parametrize("bad", ["", "1/s", "d/c/x", "frame", "m s", "d/"])
def test_bad_time_unit_is_one_line(tracks_csv, tmp_path, capsys, bad):
    p, truth = tracks_csv
    rc = main(["profiles", str(p), *_geo(truth), "--fps", "3", "--time-unit", bad, "-o",
               str(tmp_path / "p.csv")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and "\n" not in err and "--time-unit" in err and "Traceback" not in err
    with pytest.raises(InvalidParameterError, match="time_unit"):
        check_time_unit(bad, "time_unit")


def test_time_unit_without_fps_refused(tracks_csv, tmp_path, capsys):
    p, truth = tracks_csv
    rc = main(["profiles", str(p), *_geo(truth), "--time-unit", "d/c", "-o",
               str(tmp_path / "p.csv")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and "\n" not in err and "give --fps" in err


def test_calibration_units():
    c = Calibration(8.0, fps=3.0, px_per_mm=10.0, fps_time_unit="tau")
    assert (c.speed_unit, c.rate_unit) == ("d/tau", "1/tau")
    assert c.physical_units()["v_mm_per_tau"] == "mm/tau"
    assert Calibration(8.0).speed_unit == "d/frame"
    assert Calibration(8.0, fps=3.0).physical_units() == {}


def test_demo_dem_outputs_say_c(tmp_path, monkeypatch):
    """The clip's --fps counts frames per d/c: the demo's profiles stage, run on the clip's
    truth as tracks, writes speeds in c, shear rates in c/d, and fit.json says c."""
    from importlib import resources

    from granshear.cli import demo as demo_mod
    from granshear.cli.demo_dem import run_dem_demo

    calls = []

    class Stop(Exception):
        pass

    def fake_run(argv, *, progress=True):
        calls.append(list(argv))
        if argv[0] == "fit":
            raise Stop

    monkeypatch.setattr(demo_mod, "_run", fake_run)
    with pytest.raises(Stop):
        run_dem_demo(tmp_path, force=False, progress=False, step=lambda text: None)
    prof = next(a for a in calls if a[0] == "profiles")
    assert prof[prof.index("--time-unit") + 1] == "d/c"
    truth = pd.read_csv(resources.files("granshear") / "data" / "dem_clip.truth.csv.gz")
    truth[["frame", "particle", "x", "y"]].to_csv(tmp_path / "tracks.csv", index=False)
    assert main([*prof, "--n-boot", "20", "--no-progress"]) == 0
    u = json.loads((tmp_path / "profiles.csv.meta.json").read_text())["diagnostics"]["units"]
    assert (u["v"], u["shear_rate"]) == ("c", "c/d")
    fit = next(a for a in calls if a[0] == "fit")
    assert main(fit) == 0
    doc = json.loads((tmp_path / "fit.json").read_text())
    assert doc["units"]["speed"] == "c" and "d/s" not in _units_text(doc)


# ---- 2. a bin's density from an angular span its features cannot measure
def test_density_of_a_resting_feature_beyond_the_flow():
    rng = np.random.default_rng(5)
    tracks, truth = synthetic_tracks(n_frames=80, rows=[0.5, 1.5, 2.5, 3.5],
                                     grains_per_row=20, sigma=0.2, rng=rng)
    cx, cy = truth["center"]
    R = truth["inner_radius"]
    # one feature at rest at y = 5.4 d (a wall's glued grain), at the flow's mean direction
    phi = math.atan2((tracks["y"] - cy).mean(), (tracks["x"] - cx).mean())
    frames = np.arange(tracks["frame"].min(), tracks["frame"].max() + 1)
    r = R + 5.4 * D
    rest = pd.DataFrame({"frame": frames, "particle": tracks["particle"].max() + 1,
                         "x": cx + r * math.cos(phi) + rng.normal(0, 0.2, frames.size),
                         "y": cy + r * math.sin(phi) + rng.normal(0, 0.2, frames.size)})
    both = pd.concat([tracks, rest], ignore_index=True)
    kw = {"center": truth["center"], "inner_radius": R, "grain_diameter": D, "n_boot": 20,
          "rng": 0}
    res = compute_profiles(both, **kw)  # no y_max: the bins run to the resting feature
    t = res.table
    assert len(t) == 6 and t["n"].iloc[5] == frames.size - 1
    # its own span (a few noise widths) gave far more than any packing (main: > 20)
    d5 = t["density"].iloc[5]
    assert np.isfinite(d5) and 0 < d5 < 0.1
    msg = [w for w in res.metadata["warnings"] if w.startswith("density at y")]
    assert len(msg) == 1 and "5.5" in msg[0] and "at rest" in msg[0]
    # the flowing bins are measured as before: the same as without the resting feature
    alone = compute_profiles(tracks, **kw).table
    np.testing.assert_allclose(t["density"].iloc[:4], alone["density"].iloc[:4], rtol=1e-12)
    assert (t["density"].iloc[:4] < 1.0).all()


# ---- 3. the report's units sentence asks only for what is missing
def test_units_sentence_with_fps_asks_only_for_the_grain_size():
    conv = Calibration(8.0, fps=30.0).conversion()
    doc = {"units": {"length": "d", "speed": "d/s", "conversion": conv,
                     "source": "profiles sidecar"}}
    text = _units_text(doc)
    assert "(--fps)" not in text and "30 frames/s" in text
    assert "--grain-diameter-mm" in text and "mm/s" in text
    doc["units"]["conversion"] = Calibration(8.0, fps=2.0, fps_time_unit="ms").conversion()
    assert "2 frames per ms: give" in _units_text(doc) and "mm/ms" in _units_text(doc)
    doc["units"]["conversion"] = Calibration(8.0).conversion()
    doc["units"]["speed"] = "d/frame"
    assert "frame rate (--fps)" in _units_text(doc)


@pytest.mark.parametrize("how", ["whole", "streamed", "exposure"])
def test_time_unit_on_every_path(tracks_csv, tmp_path, how):
    """The frame-sorted file is streamed; sorted by particle it is read whole; --exposure
    corrects through exposure_profiles: each says c, and the mm columns per (d/c)."""
    p, truth = tracks_csv
    if how == "whole":
        q = tmp_path / "by_particle.csv"
        pd.read_csv(p).sort_values(["particle", "frame"]).to_csv(q, index=False)
        p = q
    extra = ["--exposure", "0.3"] if how == "exposure" else []
    out = tmp_path / "p.csv"
    assert main(["profiles", str(p), *_geo(truth), "--fps", "3.5", "--time-unit", "d/c",
                 "--grain-diameter-mm", "1", *extra, "-o", str(out)]) == 0
    side = json.loads((tmp_path / "p.csv.meta.json").read_text())
    assert side["diagnostics"]["units"]["v"] == "c"
    assert side["diagnostics"]["units"]["v_mm_per_d_c"] == "mm/(d/c)"
    cols = pd.read_csv(out).columns
    assert "v_mm_per_d_c" in cols and "v_mm_s" not in cols
    assert ("input" in side["diagnostics"]) == (how == "streamed")


def test_exposure_time_in_s_refused_with_another_time_unit(tracks_csv, tmp_path, capsys):
    p, truth = tracks_csv
    rc = main(["profiles", str(p), *_geo(truth), "--fps", "3.5", "--time-unit", "d/c",
               "--exposure-time", "0.1", "-o", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and "\n" not in err and "give --exposure" in err
