"""``refine="auto"``: fit or occlusion chosen from the movie (granshear.measure.choice)."""

import json

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InputDataError, InvalidParameterError
from granshear.io import sidecar_path
from granshear.measure.choice import MIN_SHIFT, THRESHOLD, choose_refinement
from granshear.measure.flowfield import FlowGeometry
from granshear.measure.synthetic import CouetteCell, make_movie, simulate_grains, write_tiff
from granshear.measure.tracking import auto_block, choose_refine_for_movie, track_movie

D = 10.0   # px per grain diameter in the table tests
GEO = FlowGeometry(kind="circular", center=(0.0, 0.0), inner_radius=200.0)
TRUE_SD = 0.5   # px, RMS true step per component per frame


def _truth(rng, n_frames=60, n_grains=600, shear=0.04):
    """Grains in 0-6 d from the wall, a linear shear (``shear`` d per frame per d) plus
    independent true steps."""
    y = rng.uniform(0.0, 6.0, n_grains)
    r = GEO.inner_radius + D * y
    th = rng.uniform(0.0, 2 * np.pi, n_grains)
    rows = []
    for t in range(n_frames):
        rows.append(pd.DataFrame({"frame": t, "particle": np.arange(n_grains),
                                  "x": r * np.cos(th), "y": r * np.sin(th)}))
        v = D * (0.3 - shear * (r - GEO.inner_radius) / D)  # px per frame along the flow
        th = th + (v + TRUE_SD * rng.standard_normal(n_grains)) / r
        r = r + TRUE_SD * rng.standard_normal(n_grains)
    return pd.concat(rows, ignore_index=True)


def _measured(truth, rng, sd, ep):
    """The truth with independent errors of RMS ``sd`` px per coordinate, reported as
    ``ep``."""
    n = len(truth)
    return truth.assign(x=truth["x"] + sd * rng.standard_normal(n),
                        y=truth["y"] + sd * rng.standard_normal(n), ep=ep)


def _expected_S(sd_fit, ep_fit, sd_occ, ep_occ):
    """What S should be: the two noises beyond ep, over fit's raw step variance."""
    return 2 * ((sd_occ**2 - ep_occ**2) - (sd_fit**2 - ep_fit**2)) / (TRUE_SD**2 +
                                                                       2 * sd_fit**2)


def test_occlusion_noisier_than_its_ep_gives_fit(rng):
    truth = _truth(rng)
    fit = _measured(truth, rng, 0.2, 0.2)   # its ep says its noise
    occ = _measured(truth, rng, 0.35, 0.1)  # noise its ep does not say
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=100)
    assert r.choice == "fit"
    want = _expected_S(0.2, 0.2, 0.35, 0.1)
    assert want > THRESHOLD
    # the measured statistic is the expected one (within 4 bootstrap errors + 5 %)
    assert abs(r.statistic - want) < 4 * r.statistic_err + 0.05 * want, (r.statistic, want)
    assert len(r.bins) >= 6 and r.median_shift_px / D > MIN_SHIFT  # grains diffuse past 6 d


def test_fit_noisier_than_its_ep_gives_occlusion(rng):
    truth = _truth(rng)
    fit = _measured(truth, rng, 0.35, 0.1)  # fit's crescents: noise beyond its ep
    occ = _measured(truth, rng, 0.2, 0.2)
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=100)
    assert r.choice == "occlusion"
    want = _expected_S(0.35, 0.1, 0.2, 0.2)
    assert want < 0
    assert abs(r.statistic - want) < 4 * r.statistic_err + 0.05 * abs(want)
    assert "no more step noise" in r.reason


def test_an_undefined_statistic_keeps_fit_and_says_so(rng, monkeypatch):
    """A statistic that is NaN (a bin whose fit variance is zero) is no evidence for
    occlusion: ``S > threshold`` is False for NaN, and the choice was 'occlusion' with the
    reason "S at or below the threshold", a false statement in the sidecar."""
    import granshear.measure.choice as ch

    truth = _truth(rng)
    fit = _measured(truth, rng, 0.35, 0.1)
    occ = _measured(truth, rng, 0.2, 0.2)
    real = ch._bin_vars

    def zero_fit_variance(*args):
        v = real(*args)
        v[:, :2] = 0.0  # raw variances 0: the relative difference is not finite
        return v

    monkeypatch.setattr(ch, "_bin_vars", zero_fit_variance)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=20)
    assert r.choice == "fit"
    assert not np.isfinite(r.statistic)
    assert "undefined" in r.reason


def test_refinements_that_agree_keep_fit(rng):
    truth = _truth(rng, n_frames=30)
    fit = _measured(truth, rng, 0.1, 0.1)
    r = choose_refinement(fit, fit.copy(), GEO, grain_diameter=D, n_boot=20)
    assert r.choice == "fit" and r.median_shift_px == 0.0
    assert abs(r.statistic) < 1e-12 and "nothing hides" in r.reason


def test_too_few_steps_keep_fit_and_say_so(rng):
    truth = _truth(rng, n_frames=3, n_grains=50)
    fit = _measured(truth, rng, 0.1, 0.1)
    occ = _measured(truth, rng, 0.3, 0.1)
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=20)
    assert r.choice == "fit" and np.isnan(r.statistic) and r.bins == []
    assert "no bin with 200 steps" in r.reason
    d = r.as_dict()
    assert d["statistic"] is None and json.dumps(d)


def test_steps_with_a_huge_ep_are_left_out(rng):
    truth = _truth(rng)
    fit = _measured(truth, rng, 0.1, 0.1)
    occ = _measured(truth, rng, 0.1, 0.1)
    bad = rng.random(len(occ)) < 0.01
    occ.loc[bad, "x"] += 50.0  # a few features far off, flagged by their ep
    occ.loc[bad, "ep"] = np.where(rng.random(bad.sum()) < 0.5, np.nan, 5.0 * D)
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=20)
    assert abs(r.statistic) < 0.05, r.statistic
    r_all = choose_refinement(fit, occ.fillna({"ep": 0.1}), GEO, grain_diameter=D, n_boot=20,
                              max_ep=np.inf)
    assert r_all.statistic > 1.0  # kept, they dominate


@pytest.mark.parametrize("kw, match", [
    ({"grain_diameter": 0.0}, "grain_diameter"),
    ({"grain_diameter": D, "max_ep": -1.0}, "max_ep"),
    ({"grain_diameter": D, "n_boot": 1}, "n_boot"),
])
def test_bad_parameters_name_the_argument(rng, kw, match):
    t = _measured(_truth(rng, n_frames=3, n_grains=20), rng, 0.1, 0.1)
    with pytest.raises(InvalidParameterError, match=match):
        choose_refinement(t, t, GEO, **kw)


def test_a_table_without_positions_is_refused(rng):
    t = _measured(_truth(rng, n_frames=3, n_grains=20), rng, 0.1, 0.1)
    with pytest.raises(InputDataError, match="tracks_occlusion lacks the columns"):
        choose_refinement(t, t.drop(columns=["x"]), GEO, grain_diameter=D)


def test_auto_block_is_a_fifth_of_long_movies_and_all_of_short_ones():
    assert auto_block(12) == (0, 12)
    assert auto_block(60) == (20, 40)
    assert auto_block(150) == (60, 90)
    assert auto_block(2550) == (1255, 1295)


# ------------------------------------------------------------------ on images
def test_gaussian_spots_that_add_keep_fit():
    """Spots that never hide (the demo's Gaussian grains): the two refinements agree."""
    cell = CouetteCell()
    m = make_movie(cell, n_frames=20, rng=np.random.default_rng(3))
    r = choose_refine_for_movie(m.frames, cell.grain_diameter, center=cell.center,
                                inner_radius=cell.inner_radius)
    assert r.choice == "fit", r.choice_result.summary()
    assert r.choice_result.median_shift_px / cell.grain_diameter < MIN_SHIFT
    assert r.block == (0, 20) and set(r.locate) == {"fit", "occlusion"}
    assert r.locate["occlusion"].refine_occluder_radius is not None


def _lit_discs(truth, cell, size, rng, sub=2):
    """Hard-edged lit spheres of ``size`` grain diameters drawn back to front in a fixed
    random order of height per grain (each hides the ones drawn before)."""
    ny, nx = cell.shape
    R = 0.5 * size * cell.grain_diameter
    g = (np.arange(sub) + 0.5) / sub - 0.5
    yy = (np.arange(ny)[:, None] + g[None, :]).ravel()
    xx = (np.arange(nx)[:, None] + g[None, :]).ravel()
    height = dict(zip(truth["particle"].unique(), rng.uniform(size=truth["particle"].nunique())))
    frames = []
    for _, grp in truth.groupby("frame"):
        img = np.full((ny * sub, nx * sub), 0.05)
        grp = grp.assign(h=grp["particle"].map(height)).sort_values("h")
        for x, y in zip(grp["x"], grp["y"]):
            i0, i1 = max(int((y - R - 1) * sub), 0), min(int((y + R + 1) * sub) + 1, ny * sub)
            j0, j1 = max(int((x - R - 1) * sub), 0), min(int((x + R + 1) * sub) + 1, nx * sub)
            if i0 >= i1 or j0 >= j1:
                continue
            Y, X = np.meshgrid(yy[i0:i1], xx[j0:j1], indexing="ij")
            r = np.hypot(X - x, Y - y)
            spot = 0.25 + 0.75 * np.sqrt(np.clip(1 - (r / R) ** 2, 0, None))
            img[i0:i1, j0:j1] = np.where(r < R, spot, img[i0:i1, j0:j1])
        img = img.reshape(ny, sub, nx, sub).mean(axis=(1, 3))
        img = img + 0.01 * rng.standard_normal(img.shape)
        frames.append(np.clip(np.rint(200 * img), 0, 255).astype(np.uint8))
    return np.stack(frames)


def _step_noise_beyond_ep(frames, lp, truth):
    """Truth check: var(step error) - 2 <ep^2> of one refinement, px^2 per coordinate."""
    from track_helpers import match_truth

    from granshear.measure.locate import locate_frames

    f = locate_frames(frames, lp, progress=False)
    m = match_truth(f, truth, 3.0)
    m = m[m["tid"] >= 0].drop_duplicates(["frame", "tid"], keep=False)
    m = m.sort_values(["tid", "frame"])
    nxt = m.groupby("tid")[["frame", "ex", "ey", "ep"]].shift(-1)
    ok = (nxt["frame"] == m["frame"] + 1).to_numpy()
    de = np.r_[(nxt["ex"] - m["ex"]).to_numpy()[ok], (nxt["ey"] - m["ey"]).to_numpy()[ok]]
    ep2 = (m["ep"] ** 2 + nxt["ep"] ** 2).to_numpy()[ok]
    return float(np.var(de) - ep2.mean())


@pytest.mark.slow
def test_hard_discs_the_choice_follows_the_truths_step_noise():
    """Hard discs 1.3 d wide drawn back to front, slowly sheared: the occlusion model's
    centres are nearer the truth, but its steps carry more noise beyond its ep than
    fit's (whose errors are static and cancel in a step) -- checked against the truth
    here -- so auto keeps fit."""
    cell = CouetteCell()
    rng = np.random.default_rng(1)
    truth, _ = simulate_grains(cell, n_frames=20, rng=rng, fluct=0.08)
    frames = _lit_discs(truth, cell, 1.3, rng)
    r = choose_refine_for_movie(frames, 1.3 * cell.grain_diameter,
                                grain_diameter=cell.grain_diameter, center=cell.center,
                                inner_radius=cell.inner_radius)
    excess = {k: _step_noise_beyond_ep(frames[:8], lp, truth) for k, lp in r.locate.items()}
    assert excess["occlusion"] > excess["fit"] + 0.005, excess
    assert r.choice == "fit" and r.choice_result.statistic > THRESHOLD


@pytest.mark.slow
def test_the_shipped_dem_clip_gets_occlusion():
    """The clip (8 px per grain, 60 frames of movie A): training, occlusion the better
    refinement there (E 6.9 % against 9.0 %, docs/validation.md Sec. 10 (i))."""
    from importlib.resources import files

    clip = files("granshear") / "data" / "dem_clip.tif"
    meta = json.loads((files("granshear") / "data" / "dem_clip.tif.meta.json").read_text())
    g = meta["diagnostics"]["camera_geometry"]
    r = choose_refine_for_movie(clip, g["px_per_d"], center=tuple(g["center_px"]),
                                inner_radius=g["inner_radius_px"])
    assert r.choice == "occlusion", r.choice_result.summary()
    assert r.block == (20, 40)


# ------------------------------------------------------------------ wrapper and CLI
@pytest.fixture(scope="module")
def movie_path(tmp_path_factory):
    m = make_movie(n_frames=12, v_wall=0.7, rng=np.random.default_rng(7))
    return write_tiff(tmp_path_factory.mktemp("movie") / "m.tif", m.frames)


def test_track_auto_records_the_choice(movie_path, tmp_path, capsys):
    """``auto`` is the default (docs/validation.md Sec. 10 (k)): no ``--refine`` needed."""
    out = tmp_path / "tracks.parquet"
    rc = main(["track", str(movie_path), "-o", str(out), "--diameter", "12", "--no-progress"])
    assert rc == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "refine auto ->" in ln]
    assert len(lines) == 1 and "refine auto -> fit: S = " in lines[0], err
    side = json.loads(sidecar_path(out).read_text())
    p, d = side["parameters"], side["diagnostics"]
    assert p["refine"] == "auto" and p["refine_used"] == "fit"
    assert p["locate"]["refine"] == "fit"
    rc_ = d["refine_choice"]
    assert rc_["choice"] == "fit" and rc_["block"] == [0, 12] and rc_["threshold"] == THRESHOLD
    assert rc_["bins"] and "nothing hides" in rc_["reason"]
    # the tracks are those of a plain fit run: the same features
    ref = track_movie(movie_path, 12, refine="fit", progress=False).tracks
    t = pd.read_parquet(out)
    assert len(t) == len(ref)
    np.testing.assert_allclose(np.sort(t["x"].to_numpy()), np.sort(ref["x"].to_numpy()))


def test_bad_refine_is_refused(movie_path):
    with pytest.raises(InvalidParameterError, match="refine must be one of"):
        track_movie(movie_path, 12, refine="automatic", progress=False)
    with pytest.raises(InvalidParameterError, match="block"):
        choose_refine_for_movie(movie_path, 12, block=(5, 5))


def test_cli_refuses_an_unknown_refine(movie_path, tmp_path, capsys):
    rc = main(["track", str(movie_path), "-o", str(tmp_path / "t.csv"), "--diameter", "12",
               "--refine", "automatic"])
    assert rc != 0
    err = capsys.readouterr().err
    assert "invalid choice: 'automatic'" in err and "'auto'" in err
    assert not (tmp_path / "t.csv").exists()


# ------------------------------------------------------------ review (session 21)
def test_identical_tables_have_a_zero_statistic_in_every_replicate(rng):
    """Both tables are resampled with the same blocks of frames: for two identical
    tables every bootstrap replicate's ``S`` is exactly 0, so is its error."""
    truth = _truth(rng, n_frames=30)
    fit = _measured(truth, rng, 0.1, 0.1)
    r = choose_refinement(fit, fit.copy(), GEO, grain_diameter=D, n_boot=20)
    assert r.statistic == 0.0 and r.statistic_err == 0.0


def test_shift_is_the_median_of_the_features_displacements(rng):
    """The shift is the median distance from a feature to its other refinement: 70 % of
    the features moved by 0.02 px and 30 % by 3 px give 0.02 px (a mean would say
    0.914 px), and as 0.02 px is below 0.005 d (0.05 px) the two agree: ``fit``."""
    truth = _truth(rng, n_frames=30)
    fit = _measured(truth, rng, 0.1, 0.1)
    far = rng.random(len(fit)) < 0.3
    occ = fit.assign(x=fit["x"] + np.where(far, 3.0, 0.02))
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=20)
    assert r.median_shift_px == pytest.approx(0.02, abs=1e-9)
    assert r.choice == "fit" and "nothing hides" in r.reason


def test_a_statistic_either_side_of_the_threshold(rng):
    """Tables whose expected ``S`` is +0.20 and 0.00 (the threshold +0.10 between,
    several bootstrap errors from each) get ``fit`` and ``occlusion``."""
    truth = _truth(rng)
    got = {}
    for sd_occ in (0.2, float(np.sqrt(0.04 + 0.2 * (TRUE_SD**2 + 2 * 0.04) / 2))):
        fit = _measured(truth, rng, 0.2, 0.2)
        occ = _measured(truth, rng, sd_occ, 0.2)
        want = _expected_S(0.2, 0.2, sd_occ, 0.2)
        r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=100)
        assert abs(r.statistic - want) < 3 * r.statistic_err + 0.02
        assert abs(want - THRESHOLD) > 3 * r.statistic_err
        got[round(want, 2)] = r.choice
    assert got == {0.0: "occlusion", 0.2: "fit"}


def _committed(name):
    from pathlib import Path

    return pd.read_csv(Path(__file__).parents[2] / "docs" / "validation" / name)


@pytest.mark.parametrize("name", ["camera_refine_choice_training.csv",
                                  "camera_refine_choice_holdout.csv"])
def test_the_committed_tables_follow_the_shipped_rule(name):
    """docs/validation.md Sec. 10 (j): the rule (THRESHOLD, MIN_SHIFT) applied to each
    movie's committed ``S`` and shift gives its committed choice, whole movie and block;
    the block's ``S`` is within 0.03 of the whole movie's; the better refinement is the
    one with the smaller E; a hit is the choice being the better one."""
    t = _committed(name)
    for part in ("full", "block"):
        rule = np.where(t[f"shift_{part}_d"] < MIN_SHIFT, "fit",
                        np.where(t[f"S_{part}"] > THRESHOLD, "fit", "occlusion"))
        assert list(rule) == list(t[f"choice_{part}"]), part
        assert list(t[f"hit_{part}"]) == list(t[f"choice_{part}"] == t["better"])
    assert (t["S_block"] - t["S_full"]).abs().max() < 0.03
    close = ((t["E_fit"] - t["E_occlusion"]).abs() <= 0.01) | (
        np.maximum(t["E_fit"], t["E_occlusion"]) <= 0.05)
    assert not close.any()     # no tie: the better one is decided by E
    better = np.where(t["E_fit"] < t["E_occlusion"], "fit", "occlusion")
    assert list(better) == list(t["better"])
    hits = int(t["hit_block"].sum())
    assert (hits, len(t)) == ((6, 6) if "training" in name else (1, 3))


def test_auto_tracks_with_the_refinement_it_chose(monkeypatch):
    """Whatever the choice, the movie is tracked with the chosen entry's locate
    parameters and the choice is recorded: with the choice forced to ``occlusion``, whose
    entry here holds cheap parameters (trackpy's centroids alone, so that the test takes
    a second), ``refine="auto"`` locates with them, not with ``fit``'s, and the
    parameters and diagnostics say so."""
    from dataclasses import asdict, replace

    from granshear.measure import tracking
    from granshear.measure.choice import RefineChoice
    from granshear.measure.locate import default_locate_parameters, sample_frames

    cell = CouetteCell()
    m = make_movie(cell, n_frames=3, v_wall=0.7, rng=np.random.default_rng(7))
    made = {}

    def forced(movie, diameter, **kw):
        lp = default_locate_parameters(sample_frames(movie), diameter, refine="fit")
        made.update({"fit": lp, "occlusion": replace(lp, refine="none")})
        res = RefineChoice("occlusion", -0.3, 0.01, THRESHOLD, 0.2, [], 3, "forced")
        return tracking.AutoRefine(res, dict(made), (0, 3), {})
    monkeypatch.setattr(tracking, "choose_refine_for_movie", forced)
    auto = track_movie(m.frames, cell.grain_diameter, refine="auto", progress=False,
                       center=cell.center, inner_radius=cell.inner_radius)
    assert auto.parameters["locate"] == asdict(made["occlusion"]) != asdict(made["fit"])
    assert auto.parameters["refine"] == "auto"
    assert auto.parameters["refine_used"] == "none"      # the chosen entry's refinement
    assert auto.diagnostics["refine_choice"]["choice"] == "occlusion"
    assert auto.diagnostics["refine_choice"]["block"] == [0, 3]
    assert len(auto.tracks) > 0


def test_the_along_flow_variance_is_about_the_bins_shear_line(rng):
    """A shear of 0.2 d per frame per d spreads the mean step across a 1-d bin by 2 px,
    variance 0.33 px^2, as much as the true and measured noise together: the statistic is
    still the expected one (the variance is taken about the bin's least-squares line, as
    in compute_profiles; about the bin's mean it would be about half)."""
    truth = _truth(rng, shear=0.2)
    fit = _measured(truth, rng, 0.2, 0.2)
    occ = _measured(truth, rng, 0.35, 0.1)
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=100)
    want = _expected_S(0.2, 0.2, 0.35, 0.1)
    assert abs(r.statistic - want) < 4 * r.statistic_err + 0.05 * want, (r.statistic, want)


def test_a_bin_short_of_steps_in_one_table_is_left_out(rng):
    """A bin counts only with 200 steps in both tables: with the occlusion table's
    features of the first bin cut to a few, that bin is not among ``bins`` though the fit
    table has thousands of steps there."""
    truth = _truth(rng)
    fit = _measured(truth, rng, 0.2, 0.2)
    occ = _measured(truth, rng, 0.2, 0.2)
    y = (np.hypot(occ["x"], occ["y"]) - GEO.inner_radius) / D
    occ = occ[~((y < 1.0) & (occ["particle"] % 50 != 0))]
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=20)
    ys = [b["y"] for b in r.bins]
    assert 0.5 not in ys and 1.5 in ys


def test_steps_across_a_missing_frame_are_not_consecutive_frame_steps(rng):
    """The statistic uses steps between consecutive frames only: occlusion losing 30 % of
    its features at random (where fit keeps them all) leaves S at its expected 0 for two
    refinements whose ep says their noise; a step across a lost frame, with twice the
    true variance, counted as one would push S far above the threshold."""
    truth = _truth(rng)
    fit = _measured(truth, rng, 0.2, 0.2)
    occ = _measured(truth, rng, 0.2, 0.2)
    occ = occ[rng.random(len(occ)) > 0.3]
    r = choose_refinement(fit, occ, GEO, grain_diameter=D, n_boot=50)
    assert abs(r.statistic) < 4 * r.statistic_err + 0.02, (r.statistic, r.statistic_err)


def test_the_printed_line_is_the_docs_example():
    """docs/validation.md Sec. 10 (j)'s stderr line, from a sidecar's refine_choice: the
    block [730, 770) is printed as its first and last frame, 730-769."""
    from granshear.cli.track import _choice_line
    from granshear.measure.choice import RefineChoice
    from granshear.measure.tracking import AutoRefine

    bins = [{"y": 0.5 + k, "n_fit": 300, "n_occlusion": 300, "delta_par": -0.1,
             "delta_perp": -0.2} for k in range(8)]
    rc = RefineChoice("occlusion", -0.1612, 0.0101, THRESHOLD, 0.2, bins, 40, "why")
    d = json.loads(json.dumps(AutoRefine(rc, {}, (730, 770), {"block": 1.0}).as_dict()))
    assert _choice_line(d) == ("refine auto -> occlusion: S = -0.161 +- 0.010 (threshold "
                               "+0.10; 8 bins, frames 730-769); why")


# ------------------------------------------------ the default's faults (session 22)
def _spy_refinements(monkeypatch):
    """The refinements whose locate parameters ``choose_refine_for_movie`` measures."""
    from granshear.measure import tracking

    asked = []
    real = tracking.default_locate_parameters

    def spy(sample, diameter, **kw):
        asked.append(kw.get("refine"))
        return real(sample, diameter, **kw)
    monkeypatch.setattr(tracking, "default_locate_parameters", spy)
    return asked


def test_auto_fails_as_fit_does_before_measuring_occlusion(monkeypatch):
    """A movie whose block is the whole movie and cannot be linked (3 frames, no geometry
    given: no flow to estimate) gets fit's own one-line error from ``auto``, raised after
    the fit block alone: the occlusion model's parameters (seconds of CPU) are never
    measured.  (A movie of noise gets fit's "no grain-like features" the same way:
    tests/cli/test_issue12.py.)"""
    m = make_movie(n_frames=3, v_wall=0.7, rng=np.random.default_rng(7))
    with pytest.raises(InputDataError) as fit:
        track_movie(m.frames, 12, refine="fit", progress=False)
    asked = _spy_refinements(monkeypatch)
    with pytest.raises(InputDataError) as auto:
        track_movie(m.frames, 12, progress=False)
    assert str(auto.value) == str(fit.value) and "flow" in str(fit.value)
    assert asked == ["fit"]


def test_a_stuck_block_keeps_fit_and_the_whole_movie_is_tracked(monkeypatch):
    """Stick-slip: the wall stuck for the 20 middle frames of 60, exactly ``auto``'s block.
    The block has no flow to link, but the movie has: ``auto`` keeps ``fit`` and says why,
    and the tracks are those of ``refine="fit"`` (it raised "cannot estimate the flow
    geometry" where fit tracked the movie)."""
    f = make_movie(n_frames=41, v_wall=0.7, rng=np.random.default_rng(7)).frames
    frames = np.concatenate([f[:21], np.repeat(f[20:21], 19, axis=0), f[21:]])
    assert auto_block(len(frames)) == (20, 40)
    asked = _spy_refinements(monkeypatch)
    auto = track_movie(frames, 12, progress=False)
    assert asked == ["fit"]   # measured once, for the block and the movie; never occlusion
    rc = auto.diagnostics["refine_choice"]
    assert rc["choice"] == "fit" and rc["block"] == [20, 40] and rc["statistic"] is None
    assert "block could not be linked" in rc["reason"] and "no detectable flow" in rc["reason"]
    assert auto.parameters["refine"] == "auto" and auto.parameters["refine_used"] == "fit"
    monkeypatch.undo()
    fit = track_movie(frames, 12, refine="fit", progress=False)
    pd.testing.assert_frame_equal(auto.tracks, fit.tracks)
