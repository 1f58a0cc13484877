"""The hostile user of the light-offset calibration and the light's azimuth.

``granshear calibrate light-offset`` must refuse stills that cannot give the light's
offset (one image twice, unrelated packings, a flowing movie) instead of printing a
number with exit 0; ``granshear profiles --calibration`` must refuse a calibration that
cannot belong to the movie; ``granshear dem render --light-azimuth`` an angle lost to
rounding.  The stills are drawn here: Gaussian spots at ``x + s`` (the movie's light)
and ``x - s`` (the lamp turned by 180 degrees), so the offset to find is ``-s``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from granshear.cli import main

D = 10.0      # px per grain
S = (0.8, -0.5)  # px: the spot's offset from the centre under the movie's light
N = 160       # px: frame side


def _lattice(rng, jitter=0.04):
    """A dense, jittered triangular packing filling the frame (px)."""
    pts = [((c + 0.5 * (r % 2)) * D + 6, r * 0.87 * D + 6)
           for r in range(int((N - 12) / (0.87 * D)) + 1) for c in range(int((N - 12) / D))]
    return np.array(pts) + rng.uniform(-jitter, jitter, (len(pts), 2)) * D


def _disordered(rng):
    """A dense random packing (random sequential adsorption, no order)."""
    pts = []
    for p in rng.uniform(6, N - 6, (20000, 2)):
        if not pts or np.min(np.hypot(*(np.array(pts) - p).T)) > 0.95 * D:
            pts.append(p)
    return np.array(pts)


def _image(pts, rng):
    y, x = np.mgrid[:N, :N]
    im = np.zeros((N, N))
    for px, py in pts:
        im += np.exp(-((x - px) ** 2 + (y - py) ** 2) / (2 * (0.22 * D) ** 2))
    im = 200 * im + rng.normal(0, 2.0, im.shape)
    return np.clip(im, 0, 255).astype(np.uint8)


def _still(path, frames, rng):
    import tifffile

    tifffile.imwrite(path, np.stack([_image(f, rng) for f in frames]), photometric="minisblack")
    return str(path)


@pytest.fixture(scope="module")
def stills(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stills")
    rng = np.random.default_rng(12)
    pack = _lattice(rng)
    s = np.array(S)
    out = {"tmp": tmp, "pack": pack,
           "a": _still(tmp / "a.tif", [pack + s] * 2, rng),
           "b": _still(tmp / "b.tif", [pack - s] * 2, rng),
           "other": _still(tmp / "other.tif", [_disordered(rng) - s], rng)}
    # a flowing layer filmed as if it were the still: rows slide by up to 0.4 d a frame
    flow = [pack + s + np.c_[0.4 * D * k * pack[:, 1] / N, 0 * pack[:, 1]] for k in range(3)]
    out["flow"] = _still(tmp / "flow.tif", flow, rng)
    return out


def _calibrate(a, b, out, *extra):
    return main(["calibrate", "light-offset", a, b, "--diameter", str(D), "-o", str(out),
                 "--n-boot", "20", *extra])


def test_the_drawn_pair_gives_the_drawn_offset(stills, capsys):
    """The reference for the refusals below: a true pair is accepted and right."""
    out = stills["tmp"] / "good.json"
    assert _calibrate(stills["a"], stills["b"], out) == 0
    c = json.loads(out.read_text())
    np.testing.assert_allclose(c["offset_px"], [-S[0], -S[1]], atol=0.05)
    assert c["matched_fraction"] > 0.9


@pytest.mark.parametrize("case", ["same file", "copy"])
def test_one_image_twice_is_refused(stills, capsys, case):
    """The same still twice gives exactly zero whatever the light: refused."""
    tmp = stills["tmp"]
    b = stills["a"]
    if case == "copy":
        b = str(tmp / "copy.tif")
        with open(stills["a"], "rb") as src, open(b, "wb") as dst:
            dst.write(src.read())
    out = tmp / f"same_{case[0]}.json"
    assert _calibrate(stills["a"], b, out) != 0
    err = capsys.readouterr().err
    assert "same image" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("diameter", ["1e300", "0.5"])
def test_a_diameter_no_grain_image_can_have_is_refused(stills, capsys, diameter):
    """--diameter 1e300 was an internal OverflowError (exit 1) in the locate parameters;
    now the check granshear track makes (``measure.quality.check_diameter``)."""
    out = stills["tmp"] / f"diam_{diameter}.json"
    assert main(["calibrate", "light-offset", stills["a"], stills["b"], "--diameter",
                 diameter, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "diameter" in err and "internal error" not in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("which", ["other", "flow"])
def test_stills_that_are_not_one_packing_are_refused(stills, capsys, which):
    """Another packing as TURNED, or a movie of a flow as STILL: some grains fall within
    the match radius by chance, and their mean difference is no offset at all."""
    a, b = (stills["a"], stills["other"]) if which == "other" else (stills["flow"], stills["b"])
    out = stills["tmp"] / f"{which}.json"
    assert _calibrate(a, b, out) != 0
    err = capsys.readouterr().err
    assert "not the same packing" in err and "Traceback" not in err
    assert not out.exists()


# --- --refine auto: the stills located as the movie was (session 23) -------------------

def _tracks_with_sidecar(path, **parameters):
    """A track table and the sidecar 'granshear track' writes beside it."""
    from granshear.io import write_sidecar

    path.write_text("frame,particle,x,y\n0,0,1.0,2.0\n")
    write_sidecar(path, command="track", parameters=parameters, force=True)
    return str(path)


@pytest.mark.parametrize("used", ["occlusion", "fit"])
def test_refine_auto_takes_the_refinement_the_movies_tracks_record(stills, capsys, used):
    """``--refine auto --tracks T`` locates the stills with T's ``refine_used`` (what
    ``granshear track``'s default auto chose): the same offset, to the bit, as naming that
    refinement, and not the other refinement's (the two differ on these stills)."""
    tmp = stills["tmp"]
    t = _tracks_with_sidecar(tmp / f"t_{used}.csv", refine="auto", refine_used=used,
                             diameter=D)
    res = {}
    for r in ("fit", "occlusion"):
        out = tmp / f"named_{r}.json"
        if not out.exists():
            assert _calibrate(stills["a"], stills["b"], out, "--refine", r) == 0
        res[r] = json.loads(out.read_text())
    assert res["fit"]["offset_px"] != res["occlusion"]["offset_px"]
    out = tmp / f"auto_{used}.json"
    assert _calibrate(stills["a"], stills["b"], out, "--refine", "auto", "--tracks", t) == 0
    assert f"refine auto -> {used} (from {t})" in capsys.readouterr().err
    c = json.loads(out.read_text())
    assert c["offset_px"] == res[used]["offset_px"]
    assert c["offset_err_px"] == res[used]["offset_err_px"]
    p = c["parameters"]
    assert (p["refine"], p["refine_used"], p["refine_from"]) == ("auto", used, t)
    assert p["locate"] == res[used]["parameters"]["locate"]


def test_refine_auto_on_the_movie_uses_the_choice_track_would_make(stills, monkeypatch):
    """``--refine auto --movie M``: the choice of ``choose_refine_for_movie`` (the one
    ``granshear track --refine auto`` makes) on M with the stills' --diameter, recorded
    with its statistic; the stills are located with it."""
    from granshear.measure import tracking
    from granshear.measure.choice import RefineChoice

    calls = []

    def forced(movie, diameter, **kw):
        calls.append((movie, diameter))
        rc = RefineChoice("occlusion", 0.01, 0.02, 0.1, 0.5, [], 12, "forced")
        return tracking.AutoRefine(rc, {}, (0, 12), {})

    monkeypatch.setattr(tracking, "choose_refine_for_movie", forced)
    tmp = stills["tmp"]
    out = tmp / "auto_movie.json"
    assert _calibrate(stills["a"], stills["b"], out, "--refine", "auto", "--movie",
                      stills["flow"]) == 0
    assert calls == [(stills["flow"], D)]
    c = json.loads(out.read_text())
    p = c["parameters"]
    assert (p["refine"], p["refine_used"], p["refine_from"]) == ("auto", "occlusion",
                                                                 stills["flow"])
    assert p["refine_choice"]["choice"] == "occlusion" and p["refine_choice"]["block"] == [0, 12]
    named = tmp / "named_occlusion.json"
    if not named.exists():
        assert _calibrate(stills["a"], stills["b"], named, "--refine", "occlusion") == 0
    assert c["offset_px"] == json.loads(named.read_text())["offset_px"]


def _corrupt(tmp):
    p = tmp / "t_corrupt.csv"
    p.write_text("frame,particle,x,y\n")
    (tmp / "t_corrupt.csv.meta.json").write_text("{not json")
    return str(p)


@pytest.mark.parametrize("case, what", [
    ("alone", "give its track table"),
    ("both", "not both"),
    ("fit with tracks", "is read only by refine='auto'"),
    ("no sidecar", "sidecar of"),
    ("no refine_used", "records no refinement"),
    ("other diameter", "tracked with 12 px"),
    ("no tracks file", "not found; give the track table"),
    ("corrupt sidecar", "is not valid JSON"),
])
def test_refine_auto_bad_input_is_one_line(stills, capsys, case, what):
    tmp = stills["tmp"]
    good = _tracks_with_sidecar(tmp / "t_good.csv", refine_used="fit", diameter=D)
    (tmp / "t_bare.csv").write_text("frame,particle,x,y\n")
    extra = {"alone": ["--refine", "auto"],
             "both": ["--refine", "auto", "--tracks", good, "--movie", stills["flow"]],
             "fit with tracks": ["--refine", "fit", "--tracks", good],
             "no sidecar": ["--refine", "auto", "--tracks", str(tmp / "t_bare.csv")],
             "no refine_used": ["--refine", "auto", "--tracks", _tracks_with_sidecar(
                 tmp / "t_old.csv", diameter=D)],
             "other diameter": ["--refine", "auto", "--tracks", _tracks_with_sidecar(
                 tmp / "t_12.csv", refine_used="fit", diameter=12.0)],
             "no tracks file": ["--refine", "auto", "--tracks", str(tmp / "t_none.csv")],
             "corrupt sidecar": ["--refine", "auto", "--tracks", _corrupt(tmp)]}[case]
    out = tmp / "bad_auto.json"
    assert _calibrate(stills["a"], stills["b"], out, *extra) == 2
    err = capsys.readouterr().err
    assert what in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not out.exists()


# --- profiles --calibration: a calibration that cannot belong to the movie -------------

@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    from granshear.measure.synthetic import CouetteCell, simulate_grains

    tmp = tmp_path_factory.mktemp("tracks")
    cell = CouetteCell()
    truth, _ = simulate_grains(cell, n_frames=20, rng=np.random.default_rng(3))
    truth[["frame", "particle", "x", "y"]].to_csv(tmp / "t.csv", index=False)
    geo = ["--center", str(cell.center[0]), str(cell.center[1]), "--inner-radius",
           str(cell.inner_radius), "--grain-diameter", str(cell.grain_diameter)]
    return tmp, geo, cell.grain_diameter


def _cal(path, **kw):
    from granshear.measure.calibrate import KIND

    d = {"kind": KIND, "offset_px": [0.9, 0.7], "offset_err_px": [0.02, 0.02],
         "grain_diameter_px": 12.0, **kw}
    d = {k: v for k, v in d.items() if v is not None}
    path.write_text(json.dumps(d))
    return str(path)


@pytest.mark.parametrize("edit, what", [
    ({"offset_px": [1e300, 0.0]}, "not shorter than a grain radius"),
    ({"offset_px": [30.0, 0.0]}, "not shorter than a grain radius"),
    ({"offset_px": [True, False]}, "finite offset_px"),
    ({"grain_diameter_px": None}, "no positive grain_diameter_px"),
    ({"grain_diameter_px": float("nan")}, "no positive grain_diameter_px"),
    ({"grain_diameter_px": 20.0}, "another image scale"),
])
def test_a_calibration_that_cannot_be_the_movies_is_refused(tracks, capsys, edit, what):
    """Hand-edited calibrations: an offset beyond the grain (it once surfaced as an error
    about --center), true/false read as 1/0, no scale, another scale."""
    tmp, geo, _ = tracks
    cal = _cal(tmp / "cal.json", **edit)
    out = tmp / "p.csv"
    rc = main(["profiles", str(tmp / "t.csv"), *geo, "--y-max", "8", "--n-boot", "10",
               "--calibration", cal, "-o", str(out)])
    err = capsys.readouterr().err
    assert rc != 0 and what in err, err
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists() and not (tmp / "p.csv.meta.json").exists()


def test_position_offset_beyond_the_grain_is_refused_too(tracks, capsys):
    """The same check for the flag: one rule for both ways of giving the offset."""
    tmp, geo, D = tracks
    rc = main(["profiles", str(tmp / "t.csv"), *geo, "--position-offset", str(D), "0",
               "-o", str(tmp / "q.csv")])
    err = capsys.readouterr().err
    assert rc != 0 and "--position-offset (12, 0) px is not shorter" in err
    assert not (tmp / "q.csv").exists()


# --- dem render --light-azimuth ----------------------------------------------------------

@pytest.mark.parametrize("angle", ["nan", "inf", "1e300", "-720", "361"])
def test_light_azimuth_outside_one_turn_is_refused(tmp_path, capsys, angle):
    """1e300 degrees rendered a random direction and recorded 1e300 as the light;
    refused with the range, before any reading or rendering."""
    out = tmp_path / "m.tif"
    rc = main(["dem", "render", str(tmp_path / "no-run"), "-o", str(out), "--quiet",
               f"--light-azimuth={angle}"])
    err = capsys.readouterr().err
    assert rc != 0 and "--light-azimuth" in err and "[-360, 360]" in err, err
    assert "Traceback" not in err and not out.exists()


def test_light_azimuth_within_one_turn_is_the_turned_light():
    from granshear.dem.render import Camera

    np.testing.assert_allclose(Camera(light_azimuth=-360).light_direction(),
                               Camera().light_direction(), atol=1e-12)
    np.testing.assert_allclose(Camera(light_azimuth=180).light_direction()[:2],
                               -Camera().light_direction()[:2], atol=1e-12)


def test_the_fit_says_which_calibration_its_profiles_carry(tracks, capsys):
    """A fit of calibrated profiles records the offset and its file (it was lost after
    the profiles' sidecar); one without says none."""
    tmp, geo, _ = tracks
    cal = _cal(tmp / "fitcal.json")
    for name, extra in (("cal", ["--calibration", cal]), ("plain", [])):
        assert main(["profiles", str(tmp / "t.csv"), *geo, "--n-boot", "20", *extra,
                     "-o", str(tmp / f"{name}.csv")]) == 0
        assert main(["fit", str(tmp / f"{name}.csv"), "--height", "16",
                     "-o", str(tmp / f"{name}_fit.json")]) == 0
    units = json.loads((tmp / "cal_fit.json").read_text())["units"]
    assert units["position_offset"] == {"px": [0.9, 0.7], "source": "--calibration",
                                        "calibration": cal, "offset_err_px": [0.02, 0.02]}
    assert json.loads((tmp / "plain_fit.json").read_text())["units"]["position_offset"] is None


# --- the README's commands say their units -------------------------------------------

@pytest.mark.parametrize("argv", [
    ["model", "flow-curve", "--U-min", "1e-2", "--U-max", "1", "--n", "20"],
    ["model", "profile", "--U", "0.1"],
])
def test_model_summaries_give_the_speed_unit(capsys, argv):
    """'U = 0.5' alone is no speed: the summary says the model's unit."""
    assert main(argv) == 0
    out = capsys.readouterr()
    line = next(ln for ln in (out.out + out.err).splitlines()
                if ln.startswith(("flow curve:", "semi-infinite cell")))
    assert line.count("(P/(m rho0))^0.5") == (2 if argv[1] == "flow-curve" else 1), line


def test_the_report_says_the_profiles_were_shifted(tracks):
    """The report's units paragraph of a fit of calibrated profiles names the offset and
    the file (the full report takes a minute here, so its text function is called)."""
    from granshear.report import _units_text

    tmp, geo, _ = tracks
    cal = _cal(tmp / "repcal.json")
    assert main(["profiles", str(tmp / "t.csv"), *geo, "--n-boot", "20", "--calibration",
                 cal, "-o", str(tmp / "rp.csv")]) == 0
    assert main(["fit", str(tmp / "rp.csv"), "--height", "16", "-o", str(tmp / "rf.json")]) == 0
    text = _units_text(json.loads((tmp / "rf.json").read_text()))
    assert "Positions shifted by (0.9, 0.7) px" in text and "repcal.json" in text
    assert "shifted" not in _units_text({"units": {"speed": "d/frame", "conversion": None,
                                                   "position_offset": None}})


def test_dynamics_step_says_what_c_is(tmp_path, capsys):
    """'5.3 d/c' named a speed c that no output defined."""
    assert main(["dynamics", "step", "--U1", "0.05", "--U2", "0.1", "--height", "8",
                 "--t-end", "20", "-o", str(tmp_path / "s.json")]) == 0
    line = next(ln for ln in capsys.readouterr().err.splitlines() if "relaxation" in ln)
    assert "d/c (c = (P/(m rho0))^0.5)" in line, line


@pytest.mark.parametrize("extra, flag", [(["--grain-diameter", "-1"], "--grain-diameter"),
                                         (["--grain-diameter", "nan"], "--grain-diameter"),
                                         (["--n-boot", "1"], "--n-boot")])
def test_calibrate_flags_are_checked_before_locating(tmp_path, capsys, extra, flag):
    """Named by the flag, and before any still is read (the stills do not exist here)."""
    rc = main(["calibrate", "light-offset", str(tmp_path / "no.tif"), str(tmp_path / "no2.tif"),
               "--diameter", "10", *extra, "-o", str(tmp_path / "c.json")])
    err = capsys.readouterr().err
    assert rc != 0 and flag in err and "Traceback" not in err, err


def test_validation_compare_says_what_it_rewrote(capsys):
    """It printed a bare Python dict ({'model_annular': True, ...}) for tables it had
    rewritten in place."""
    from granshear.dem.validation import _written_text

    line = _written_text({"model_annular": True, "flow_curve.csv": True, "x": False}, "v/")
    assert line == "wrote in v/, with their sidecars: model_annular, flow_curve.csv"
    assert _written_text({}, "v/").startswith("nothing written in v/")
