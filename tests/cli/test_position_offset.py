"""``granshear profiles --position-offset``: the means to correct a fixed light's offset.

Under a fixed light every located spot sits off its grain's centre by the same image
vector (docs/validation.md Sec. 10 (h)); the flag adds a measured offset to every
position before binning.  It is exact: the same as shifting the track table by hand.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from granshear.cli import main
from granshear.measure.synthetic import CouetteCell, simulate_grains

CELL = CouetteCell()
GEO = ["--center", str(CELL.center[0]), str(CELL.center[1]), "--inner-radius",
       str(CELL.inner_radius), "--grain-diameter", str(CELL.grain_diameter)]


def _table(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in ("y", "n", "v", "y_mean")}


@pytest.fixture
def tracks(tmp_path):
    truth, _ = simulate_grains(CELL, n_frames=30, rng=np.random.default_rng(3))
    t = truth[["frame", "particle", "x", "y"]]
    t.to_csv(tmp_path / "t.csv", index=False)
    return tmp_path, t


def _profiles(path, out, *extra):
    assert main(["profiles", str(path), *GEO, "--y-max", "8", "--static-error", "0",
                 "--n-boot", "20", "-o", str(out), *extra]) == 0
    return _table(out)


def test_offset_equals_shifting_the_tracks(tracks):
    tmp, t = tracks
    dx, dy = 1.3, -2.1  # px: larger than any real highlight offset, so bins change
    t.assign(x=t["x"] + dx, y=t["y"] + dy).to_csv(tmp / "shifted.csv", index=False)
    by_hand = _profiles(tmp / "shifted.csv", tmp / "a.csv")
    flagged = _profiles(tmp / "t.csv", tmp / "b.csv", "--position-offset", str(dx), str(dy))
    plain = _profiles(tmp / "t.csv", tmp / "c.csv")
    np.testing.assert_array_equal(flagged["n"], by_hand["n"])
    np.testing.assert_allclose(flagged["y_mean"], by_hand["y_mean"], rtol=1e-9)
    np.testing.assert_allclose(flagged["v"], by_hand["v"], rtol=1e-9)
    # and the offset does move the steps across the bins (the test can fail): the mean
    # position of a bin's steps moves by about the offset's radial part, 0.1-0.2 d
    shift = flagged["y_mean"] - plain["y_mean"]
    assert np.all(np.abs(shift) > 0.05) and not np.allclose(flagged["v"], plain["v"])
    side = json.loads((tmp / "b.csv.meta.json").read_text())["parameters"]
    assert side["position_offset_px"] == [dx, dy]
    assert side["center_px_used"] == [CELL.center[0] - dx, CELL.center[1] - dy]


def test_offset_without_a_centre_is_refused(tracks, capsys):
    tmp, _ = tracks
    rc = main(["profiles", str(tmp / "t.csv"), "--grain-diameter", "12",
               "--position-offset", "1", "0", "-o", str(tmp / "x.csv")])
    err = capsys.readouterr().err
    assert rc != 0 and "--position-offset needs the cell centre" in err
    assert "Traceback" not in err and not (tmp / "x.csv").exists()


def test_calibration_file_is_the_offset_and_travels_with_the_profiles(tracks, capsys):
    """``--calibration`` (from ``granshear calibrate light-offset``) applies the file's
    offset exactly as ``--position-offset`` and records the file in the sidecar."""
    from granshear.measure.calibrate import KIND

    tmp, _ = tracks
    dx, dy = 1.3, -2.1
    cal = tmp / "light.json"
    cal.write_text(json.dumps({"kind": KIND, "offset_px": [dx, dy],
                               "offset_err_px": [0.02, 0.02], "n_pairs": 300,
                               "grain_diameter_px": CELL.grain_diameter}))
    by_flag = _profiles(tmp / "t.csv", tmp / "a.csv", "--position-offset", str(dx), str(dy))
    by_file = _profiles(tmp / "t.csv", tmp / "b.csv", "--calibration", str(cal))
    np.testing.assert_array_equal(by_file["n"], by_flag["n"])
    np.testing.assert_array_equal(by_file["v"], by_flag["v"])
    side = json.loads((tmp / "b.csv.meta.json").read_text())["parameters"]
    assert side["position_offset_px"] == [dx, dy]
    assert side["position_offset_source"] == "--calibration"
    assert side["calibration"]["path"] == str(cal)
    assert side["calibration"]["offset_err_px"] == [0.02, 0.02]
    plain = json.loads((tmp / "a.csv.meta.json").read_text())["parameters"]
    assert plain["position_offset_source"] == "--position-offset"
    assert plain["calibration"] is None
    # both at once, a file that is not a calibration, a missing file: one line, no table
    bad = tmp / "bad.json"
    bad.write_text(json.dumps({"offset_px": [1, 2]}))
    for extra, what in ((["--calibration", str(cal), "--position-offset", "1", "0"],
                         "not both"),
                        (["--calibration", str(bad)], "not a light-offset calibration"),
                        (["--calibration", str(tmp / "none.json")], "cannot read")):
        rc = main(["profiles", str(tmp / "t.csv"), *GEO, "--y-max", "8", "-o",
                   str(tmp / "x.csv"), *extra])
        err = capsys.readouterr().err
        assert rc != 0 and what in err and "Traceback" not in err
        assert not (tmp / "x.csv").exists()
