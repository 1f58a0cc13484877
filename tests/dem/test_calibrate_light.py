"""The light-offset calibration end to end: a still pair rendered with known truth.

A dense layer of grains is filmed twice by ``granshear dem render``, under the default
light and under it turned by 180 degrees; ``granshear calibrate light-offset`` must find
the offset of the located spots from the grains' true centres that the truth of the
first still gives, and ``granshear profiles --calibration`` must apply and record it.
"""

import json

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

from granshear.cli import main
from granshear.errors import InputDataError
from granshear.measure.calibrate import light_offset_from_features
from granshear.measure.locate import default_locate_parameters, locate_frames

from .test_render import _gravity_folder


def _packing(rng, lx=8.0, rows=6):
    """A dense top layer (triangular lattice, jittered, periodic along x) over a lower one."""
    atoms, i = [], 1
    for r in range(rows):
        for c in range(8):
            x = (c + 0.5 * (r % 2) + rng.uniform(-0.06, 0.06)) % lx
            y = 0.55 + 0.88 * r + rng.uniform(-0.05, 0.05)
            atoms.append((i, 1, 0.5 * rng.uniform(0.96, 1.0), x, y,
                          5.0 + rng.uniform(-0.05, 0.05), 0.0, 0.0, 0.0))
            i += 1
            atoms.append((i, 1, 0.5, (x + 0.5) % lx, y + 0.29, 4.2, 0.0, 0.0, 0.0))
            i += 1
    return atoms


@pytest.fixture(scope="module")
def stills(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stills")
    rng = np.random.default_rng(5)
    run = _gravity_folder(tmp, [_packing(rng) for _ in range(3)])
    for name, extra in (("a", []), ("b", ["--light-azimuth", "180", "--seed", "11"])):
        assert main(["dem", "render", str(run), "-o", str(tmp / f"{name}.tif"), "--quiet",
                     *extra]) == 0
    return tmp


def _truth_offset(tmp):
    """Mean true centre - located position over the first still's grains (px)."""
    from granshear.measure.reading import open_movie

    m = open_movie(tmp / "a.tif")
    lp = default_locate_parameters([m[0]], 10.0, refine="fit")
    f = locate_frames(m, lp, progress=False)
    m.close()
    truth = pd.read_csv(tmp / "a.truth.csv")
    d = []
    for k in truth.frame.unique():
        t = truth[truth.frame == k][["x", "y"]].to_numpy()
        a = f[f.frame == k][["x", "y"]].to_numpy()
        dist, j = cKDTree(t).query(a, distance_upper_bound=3.0)
        ok = np.isfinite(dist)
        d.append(t[j[ok]] - a[ok])
    return np.concatenate(d).mean(axis=0), f


def test_calibration_recovers_the_truth_offset(stills, capsys):
    tmp = stills
    cal = tmp / "light.json"
    assert main(["calibrate", "light-offset", str(tmp / "a.tif"), str(tmp / "b.tif"),
                 "--diameter", "10", "-o", str(cal)]) == 0
    assert "light offset" in capsys.readouterr().err
    c = json.loads(cal.read_text())
    off, err = np.array(c["offset_px"]), np.array(c["offset_err_px"])
    true, features = _truth_offset(tmp)
    # the default light (-0.35, -0.25, 0.9) puts the spots about (-1.0, -0.7) px off the
    # centres at 10 px/d (Sec. 10 (h)); the calibration must give that within 10 % of its
    # length (on the rendered gravity movies it is within 1-6 %) and say it in d too
    assert np.hypot(*true) > 0.8 and true[0] > 0 and true[1] > 0
    assert np.hypot(*(off - true)) < 0.10 * np.hypot(*true)
    assert np.all(err > 0) and np.all(err < 0.05)
    assert c["offset_d"] == pytest.approx(list(off / 10.0))
    assert c["n_frames"] == 3 and c["matched_fraction"] > 0.8
    # the same still twice (the light not turned) gives a zero offset: the calibration
    # sees only what flips with the light
    same = light_offset_from_features(features, features, grain_diameter=10.0)
    assert np.abs(same.offset_px).max() < 1e-12 and same.n_pairs == len(features)


def test_calibration_refuses_bad_input(stills, capsys):
    tmp = stills
    assert main(["calibrate", "light-offset", str(tmp / "a.tif"), str(tmp / "b.tif"),
                 "--diameter", "10", "-o", str(tmp / "x.txt")]) != 0
    assert main(["calibrate", "light-offset", str(tmp / "a.tif"), str(tmp / "none.tif"),
                 "--diameter", "10", "-o", str(tmp / "x.json")]) != 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and ".json" in err
    assert not (tmp / "x.json").exists()
    # two different packings: nothing matches
    a = pd.DataFrame({"frame": 0, "x": np.arange(20) * 10.0, "y": 5.0})
    b = a.assign(x=a.x + 5.0)
    with pytest.raises(InputDataError, match="same packing"):
        light_offset_from_features(a, b, grain_diameter=10.0)
