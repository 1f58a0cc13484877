"""The pipeline on the shipped rendered DEM clip, against the particles' truth."""

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.dem.camera import (
    GAP_BIN_TOLERANCE,
    compare_camera,
    gap_bins,
    paired_velocity_error,
    particle_profiles,
    read_camera_geometry,
)
from granshear.errors import InputDataError

CLIP = Path(str(resources.files("granshear") / "data" / "dem_clip.tif"))


def test_clip_ships_with_its_provenance():
    side = json.loads(CLIP.with_name(CLIP.name + ".meta.json").read_text())
    assert "granshear dem run" in side["provenance"]["run"]
    g = read_camera_geometry(CLIP)
    assert g["n_frames"] == 60 and g["px_per_d"] == 8
    size = sum(p.stat().st_size for p in CLIP.parent.glob("dem_clip*"))
    assert size < 5e6


def test_truth_profiles_of_the_clip():
    """The chord-step mean velocity of the true positions is the particles' mean velocity;
    the chord-step fluctuations over 0.49 tau are well below the instantaneous ones."""
    g = read_camera_geometry(CLIP)
    truth = pd.read_csv(CLIP.with_name("dem_clip.truth.csv.gz"))
    part = particle_profiles(truth, center=g["center_px"], inner_radius=g["inner_radius_px"],
                             grain_diameter=g["px_per_d"], y_max=7.0,
                             fps=g["fps_for_speeds_in_c"])
    assert part["v"].iloc[0] > 0.2 and (np.diff(part["v"]) < 0).all()  # decays from the wall
    from granshear.measure.profiles import compute_profiles

    res = compute_profiles(truth[["frame", "particle", "x", "y"]], center=g["center_px"],
                           inner_radius=g["inner_radius_px"], grain_diameter=g["px_per_d"],
                           fps=g["fps_for_speeds_in_c"], static_error=0.0, y_max=7.0,
                           n_boot=50, rng=0)
    t = res.table.merge(part, on="y", suffixes=("", "_p"))
    z = (t["v"] - t["v_p"]) / t["v_err"]
    assert np.abs(z).max() < 3
    # docs/validation.md Sec. 10 (c), interval 0.49 tau: chord / instantaneous 0.66-0.79
    # (dv_perp) and 0.72-0.78 (dv_par) over the bins of the whole run; on the clip's 60
    # frames 0.666-0.789 and 0.717-0.789 (the test allowed 0.6-0.9 on dv_perp before review)
    ratio = t["dv_perp"] / t["dv_perp_p"]
    assert ((ratio > 0.65) & (ratio < 0.80)).all(), ratio.tolist()
    ratio = t["dv_par"] / t["dv_par_p"]
    assert ((ratio > 0.70) & (ratio < 0.80)).all(), ratio.tolist()


def test_fluctuations_within_tolerance_at_one_tau():
    """Issue 10's 5 % on dv_par and dv_perp at 0.98 tau (stride 2 of the clip), thanks to the
    linker's outlier rule: without it the links that join two grains across occlusions put
    them 8-45 % high (docs/validation.md Sec. 10 (b)).  With the self-consistent spot
    template of Sec. 10 (a) the clip's 60 frames give 11 of the 14 values of bins 0.5-6.5 d
    within 5 % and all within 10 % (-8.1 % dv_par at 4.5 d, -5.4 % dv_perp at 3.5 d, +9.0 %
    dv_perp at 6.5 d; the -8 % is 3 points of this 30-tau run's grain sample and 5 of the
    camera's short steps on partly hidden grains, Sec. 10 (e), not the noise correction); the
    same camera on the 500-tau run is within 1.7 % in 0.5-5.5 d (Sec. 10 (g)).  (With the
    previous template: within 3.4 % in 0.5-4.5 d, but up to 12 % in 4.5-5.5 d on the long
    run; the test then asserted 5 % in 0.5-4.5 d.)"""
    from granshear.measure.tracking import link_flow

    # the numbers above are fit's with the lag-or-ep correction (the defaults before Sec. 10
    # (k)); what this tests is the linker's outlier rule, so both are given explicitly
    fit = {"refine": "fit", "noise_source": "auto"}
    res = compare_camera(CLIP, strides=(2,), min_steps=1000, n_boot=30, **fit)
    assert len(res["table"]) == 8  # and the wall's bin 7-8 d, not part of the claim
    t = res["table"][res["table"]["y"] < 7]
    assert len(t) == 7 and t["dv_perp_checked"].all() and t["dv_par_checked"].all()
    rel = np.abs(t[["dv_par_rel", "dv_perp_rel"]].to_numpy())
    assert rel.max() <= 0.10 and (rel <= 0.05).sum() >= 11, rel.round(3).tolist()
    g = read_camera_geometry(CLIP)
    lr = link_flow(res["tracks"].drop(columns="particle"), grain_diameter=g["px_per_d"],
                   center=tuple(g["center_px"]), inner_radius=g["inner_radius_px"],
                   outlier_threshold=None)
    off = compare_camera(CLIP, strides=(2,), min_steps=1000, n_boot=30, tracks=lr.tracks,
                         noise_source="auto")
    bad = off["table"][off["table"]["y"] < 5]
    assert (bad["dv_perp_rel"] > 0.05).sum() >= 3


def test_pipeline_against_truth_on_the_clip(tmp_path):
    """track + profiles on the clip against the same frames' truth (measured, not tuned:
    docs/validation.md Sec. 10 states which tolerances hold): the default pipeline,
    ``refine="auto"`` (which chooses occlusion on the clip) and the ``ep`` correction of
    Sec. 10 (k).  Measured with it (session 22): ``v_rel`` -1.1 / -3.4 / -3.5 % in the
    three fast bins (fit: -0.9 / -2.9 / -3.6 %)."""
    res = compare_camera(CLIP, strides=(1,), min_steps=1000, n_boot=50)
    t = res["table"]
    fast = t[t["v_truth"] > 0.05]  # the three bins next to the moving wall
    assert len(fast) >= 3
    assert np.abs(fast["v_rel"]).max() < 0.05
    # every bin is checked and its verdict recorded
    s = res["summary"][1]
    assert s["v"]["bins_checked"] >= 6 and set(s) == {"v", "dv_par", "dv_perp"}
    # the recorded gap 7.99924 d makes 8 bins: the outer wall's bin 7-8 d is there
    # (gap_bins), where v is 0 within its errors (glued grains): not checked for v
    assert t["y"].max() == 7.5 and not t.loc[t["y"] == 7.5, "v_checked"].any()
    flow = t[t["y"] < 7]
    assert (flow["dv_perp_camera"] > 0).all()
    # the paired error of v's ratio: the flow's common fluctuations cancel (on the clip's
    # 60 frames 1.7-1.8 % in the three fast bins against 3.9-6.1 % combined, at most 0.46
    # of it in any bin below 7 d; with fit 1.8-1.9 % against 3.8-6.1 %, at most 0.48; in
    # the wall's bin, where v ~ 0, 4.8 against 1.5), and it is the error of the reported
    # ratio: the same steps (the occlusion tracks' bad-ep ones out)
    comb = np.hypot(flow["v_camera_err"], flow["v_truth_err"]) / flow["v_truth"]
    assert ((flow["v_rel_err"] > 0) & (flow["v_rel_err"] < 0.6 * comb)).all()
    g = read_camera_geometry(CLIP)
    rel, _ = paired_velocity_error(
        res["tracks"], res["truth_tracks"], stride=1, center=g["center_px"],
        inner_radius=g["inner_radius_px"], grain_diameter=g["px_per_d"], bin_width=1.0,
        n_bins=len(t), block_frames=5, n_boot=20)
    np.testing.assert_allclose(rel, t["v_rel"], rtol=1e-9, atol=1e-12)
    for q in ("v", "dv_par", "dv_perp"):  # every checked bin has one verdict
        assert sum(len(s[q][k]) for k in ("bins_within_decided", "bins_beyond_decided",
                                          "bins_undecided", "bins_unresolved")) \
            == s[q]["bins_checked"]
        assert s[q]["verdict"] in ("met", "not met", "undecided")
        # the worst deviation is over the checked bins the camera resolves, counted
        rel = t.loc[t[f"{q}_checked"], f"{q}_rel"]
        assert s[q]["max_abs_rel_bins"] == rel.notna().sum() \
            == s[q]["bins_checked"] - len(s[q]["bins_unresolved"])
        assert s[q]["max_abs_rel"] == np.abs(rel).max()
    assert s["v"]["error"] == "paired" and s["dv_par"]["error"] == "combined"
    chk = t[t["v_checked"]]
    i = np.argmax(np.abs(chk["v_rel"].to_numpy()))
    assert s["v"]["max_abs_rel_err"] == chk["v_rel_err"].iloc[i]
    comb = (t["dv_perp_camera"] / t["dv_perp_truth"]) * np.hypot(
        t["dv_perp_camera_err"] / t["dv_perp_camera"], t["dv_perp_truth_err"] / t["dv_perp_truth"])
    np.testing.assert_allclose(t["dv_perp_rel_err"], comb, rtol=1e-12)
    with pytest.raises(InputDataError, match="camera geometry"):
        compare_camera(tmp_path / "none.tif")


@pytest.mark.parametrize("gap, width, bins", [
    (7.99924, 1.0, 8),   # the shipped clip's recorded gap (its run's --gap 8)
    (8.0, 1.0, 8), (8.4, 1.0, 8),
    (7.985, 1.0, 7),     # short by 0.015 bin: no longer round-off
    (7.9, 1.0, 7),
    (7.996, 0.5, 16), (7.9, 0.5, 15),
    (3.0 * 0.1 * 10, 1.0, 3),  # 3.0000000000000004 and 2.9999999999999996 alike
    (0.3 * 10 - 1e-15, 1.0, 3),
])
def test_gap_bins_robust_to_the_recorded_gaps_round_off(gap, width, bins):
    assert GAP_BIN_TOLERANCE == 0.01
    assert gap_bins(gap, width) == bins


@pytest.mark.parametrize("gap, width", [(np.nan, 1.0), (-8.0, 1.0), (0.0, 1.0),
                                         (8.0, 0.0), (8.0, np.inf)])
def test_gap_bins_refuses_a_gap_or_width_not_positive(gap, width):
    from granshear.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError, match="gap_d" if width == 1.0 else "bin_width"):
        gap_bins(gap, width)


def test_compare_camera_bins_reach_the_outer_wall(monkeypatch):
    """compare_camera's profiles end at gap_bins(gap_d) bins (before: floor, 7 for the
    clip's 7.99924 d), for the camera, the truth and the particles alike."""
    import granshear.measure.interval as interval

    seen = {}

    def stop(tracks, strides, **kw):
        seen["y_max"] = kw["y_max"]
        raise RuntimeError("stop")

    monkeypatch.setattr(interval, "profiles_at_strides", stop)
    g = read_camera_geometry(CLIP)
    truth = pd.DataFrame({"frame": [0], "particle": [0], "x": [0.0], "y": [0.0]})
    for gap, y_max in ((g["gap_d"], 8.0), (7.9, 7.0), (8.0, 8.0)):
        with pytest.raises(RuntimeError, match="stop"):
            compare_camera(CLIP, truth=truth, geometry={**g, "gap_d": gap}, tracks=truth)
        assert seen["y_max"] == y_max, gap


def test_paired_error_is_the_error_of_the_reported_ratio_with_bad_ep():
    """compare_camera's ``v_rel`` is the profiles' (which leave out the steps with an end
    whose ep exceeds max_ep) and ``v_rel_err`` is :func:`paired_velocity_error`'s, so the
    latter must leave the same steps out: the occlusion model gives a few features per
    movie a huge or NaN ep (4 steps on the clip), and the paired ratio then differed from
    the reported one by up to 0.3 points (7 % of the value) in two bins of the clip's
    default pipeline.  Here the clip's truth is its own camera with 2 % of the rows given
    an ep of 1-2 d along with a 0.5 d jump, and the ratio recomputed paired is the
    profiles' ratio to 1e-12."""
    from granshear.measure.profiles import compute_profiles

    g = read_camera_geometry(CLIP)
    truth = pd.read_csv(CLIP.with_name("dem_clip.truth.csv.gz"))[["frame", "particle", "x",
                                                                  "y"]]
    rng = np.random.default_rng(5)
    k = g["px_per_d"]
    cam = truth.assign(ep=0.01 * k)
    bad = rng.random(len(cam)) < 0.02
    cam.loc[bad, "ep"] = np.where(rng.random(bad.sum()) < 0.5, np.nan, k * 1.5)
    cam.loc[bad, "x"] += 0.5 * k
    opts = {"center": g["center_px"], "inner_radius": g["inner_radius_px"],
            "grain_diameter": k, "y_max": 7.0, "n_boot": 20, "rng": 0}
    c = compute_profiles(cam, noise_source="ep", **opts).table
    t = compute_profiles(truth, static_error=0.0, **opts).table
    assert (c["n"] < t["n"]).all()          # the bad steps are left out of the profiles
    rel, err = paired_velocity_error(cam, truth, stride=1, center=g["center_px"],
                                     inner_radius=g["inner_radius_px"], grain_diameter=k,
                                     bin_width=1.0, n_bins=len(t), block_frames=5, n_boot=20)
    np.testing.assert_allclose(rel, c["v"] / t["v"] - 1, rtol=1e-9, atol=1e-12)
    assert (err > 0).all()


@pytest.mark.slow
def test_demo_movie_dem(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["demo", "--movie", "dem", "--out", str(out), "--no-progress"]) == 0
    cap = capsys.readouterr()
    text = cap.out
    assert "largest |camera/truth - 1|" in text
    # the comparison's own profiles no longer repeat the profiles stage's warnings
    assert cap.err.count("dv_perp rests on the noise estimate") == 1, cap.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["movie"] == "dem" and "against_truth" in summary
    assert any("rests on the noise estimate" in w for w in summary["comparison_warnings"])
    assert (out / "comparison.csv").exists() and (out / "profiles.csv").exists()
    # where everything is, and what the files' 'd/s' means (helper session 23)
    assert f"movie: {out / 'dem_clip.tif'}" in text and f"fit.json: {out / 'fit.json'}" in text
    assert "speeds in c and shear rates in c/d: --fps 3.49956 --time-unit d/c" in text
    assert not [ln for ln in text.splitlines() if "d/s" in ln and "summary.json" not in ln]
    side = json.loads((out / "profiles.csv.meta.json").read_text())
    assert side["diagnostics"]["units"]["v"] == "c"
    assert side["diagnostics"]["units"]["shear_rate"] == "c/d"
    fit = json.loads((out / "fit.json").read_text())
    assert fit["height"] == 8.0      # the run's gap, not int(7.99924)
    assert pd.read_csv(out / "profiles.csv")["y"].iloc[-1] == 7.5


GRAVITY_CLIP = Path(__file__).parent / "data" / "gravity_clip.tif"


def test_pipeline_on_a_gravity_free_surface_clip():
    """A planar 'granshear dem gravity' run (635 frictional grains, 81 frames 0.5 (d/g)^1/2
    apart) filmed from above: compare_camera measures it through the polar code's planar
    limit.  The truth through the profile code is the particles' own mean velocity (no
    geometric error from the limit), and the camera's mean velocity agrees with the truth
    within the errors in every bin; in the three fast bins within 6 % (measured -1.2,
    -5.2, +0.4 %; docs/validation.md Sec. 10 (f))."""
    # (measured with fit, given explicitly: the planar limit is the point, not the default)
    g = read_camera_geometry(GRAVITY_CLIP)
    assert g["geometry"] == "planar" and g["cell"] == "gravity"
    res = compare_camera(GRAVITY_CLIP, strides=(1,), min_steps=400, n_boot=50, refine="fit")
    t = res["table"]
    assert len(t) == 10 and (t["n_camera"] > 200).all()
    # the polar code in its planar limit: truth chord steps = per-particle velocities
    z = (t["v_truth"] - t["v_particle"]) / t["v_truth_err"]
    assert np.abs(z).max() < 3, z.tolist()
    assert t["v_truth"].iloc[0] > 0.15 and t["v_truth"].iloc[-1] < 0.01  # decays from the wall
    zc = (t["v_camera"] - t["v_truth"]) / np.hypot(t["v_camera_err"], t["v_truth_err"])
    assert np.abs(zc).max() < 2.5, zc.tolist()
    assert np.abs(t["v_rel"].iloc[:3]).max() < 0.06
    assert res["summary"][1]["v"]["bins_checked"] >= 8


def test_paired_velocity_error_cancels_what_camera_and_truth_share():
    """Identical tracks: ratio 0 with no error at all; the truth with its grains' steps
    scaled by 0.97 (x about the centre): -3 % exactly, and a paired error far below each
    profile's own, because the flow's fluctuations are the same in both."""
    from granshear.measure.profiles import compute_profiles, synthetic_tracks

    tracks, info = synthetic_tracks(n_frames=300, rng=np.random.default_rng(5))
    kw = {"stride": 1, "center": info["center"], "inner_radius": info["inner_radius"],
          "grain_diameter": 50.0, "bin_width": 1.0, "n_bins": 8, "block_frames": 10,
          "n_boot": 50}
    rel, err = paired_velocity_error(tracks, tracks, **kw)
    assert np.allclose(rel, 0, atol=1e-12) and np.allclose(err, 0, atol=1e-12)
    cx, cy = info["center"]
    r = np.hypot(tracks["x"] - cx, tracks["y"] - cy)
    phi = np.arctan2(tracks["y"] - cy, tracks["x"] - cx) * 0.97
    slow = tracks.assign(x=cx + r * np.cos(phi), y=cy + r * np.sin(phi))
    rel, err = paired_velocity_error(slow, tracks, **kw)
    ok = np.isfinite(rel)
    np.testing.assert_allclose(rel[ok], -0.03, atol=2e-4)
    own = compute_profiles(tracks, center=info["center"], inner_radius=info["inner_radius"],
                           grain_diameter=50.0, y_max=8.0, n_boot=50, rng=0).table
    assert np.all(err[ok] < 0.05 * (own["v_err"] / own["v"]).to_numpy()[ok])


def _block_sums(tracks, *, center, inner_radius, grain_diameter, n_bins, block_frames, f0):
    """Steps and along-flow chord sums per block of frames and bin, computed here (the
    midpoint's radius bins a step, chords counter-clockwise positive, in d)."""
    s = tracks.sort_values(["particle", "frame"])
    p, fr = s["particle"].to_numpy(), s["frame"].to_numpy()
    x, y = s["x"].to_numpy(), s["y"].to_numpy()
    mx, my = 0.5 * (x[1:] + x[:-1]) - center[0], 0.5 * (y[1:] + y[:-1]) - center[1]
    r = np.hypot(mx, my)
    chord = (mx * np.diff(y) - my * np.diff(x)) / r / grain_diameter
    b = np.floor((r - inner_radius) / grain_diameter).astype(int)
    ok = (p[1:] == p[:-1]) & (fr[1:] == fr[:-1] + 1) & (b >= 0) & (b < n_bins)
    blk = (fr[:-1][ok] - f0) // block_frames
    n, a = np.zeros((blk.max() + 1, n_bins)), np.zeros((blk.max() + 1, n_bins))
    np.add.at(n, (blk, b[ok]), 1.0)
    np.add.at(a, (blk, b[ok]), chord[ok])
    return n, a


def test_paired_velocity_error_is_the_delta_method_on_block_sums():
    """A camera that wobbles slowly (rotation 0.004 sin(2 pi f/60) about the centre) and
    localizes with 0.5 px noise: the paired bootstrap's error of camera/truth - 1 is the
    delta method on the 10-frame block sums, sqrt(sum_b z_b^2) (1 + rel) with
    z_b = A_cb/A_c - N_cb/N_c - A_tb/A_t + N_tb/N_t (multinomial weights: covariance
    delta_bb' - 1/B, sum_b z_b = 0), within 3 % (measured 0.2 % at 4000 replicates, 1e-2
    to 9e-2 across the bins); the ratio itself exactly.  The wobble is correlated over
    the blocks, so blocks that are not contiguous frames give another error."""
    from granshear.measure.profiles import synthetic_tracks

    tracks, info = synthetic_tracks(n_frames=300, rng=np.random.default_rng(5))
    (cx, cy), R, D = info["center"], info["inner_radius"], 50.0
    f = tracks["frame"].to_numpy()
    th = 0.004 * np.sin(2 * np.pi * f / 60.0)
    dx, dy = tracks["x"] - cx, tracks["y"] - cy
    noise = 0.5 * np.random.default_rng(9).standard_normal((2, f.size))
    cam = tracks.assign(x=cx + dx * np.cos(th) - dy * np.sin(th) + noise[0],
                        y=cy + dx * np.sin(th) + dy * np.cos(th) + noise[1])
    kw = {"center": (cx, cy), "inner_radius": R, "grain_diameter": D, "n_bins": 8}
    rel, err = paired_velocity_error(cam, tracks, stride=1, bin_width=1.0, block_frames=10,
                                     n_boot=2000, rng=1, **kw)
    f0 = int(f.min())
    (nc, ac), (nt, at) = (_block_sums(t, block_frames=10, f0=f0, **kw) for t in (cam, tracks))
    want = (ac.sum(0) / nc.sum(0)) / (at.sum(0) / nt.sum(0)) - 1
    np.testing.assert_allclose(rel, want, rtol=1e-10, atol=1e-13)
    z = ac / ac.sum(0) - nc / nc.sum(0) - at / at.sum(0) + nt / nt.sum(0)
    np.testing.assert_allclose(err, (1 + want) * np.sqrt((z ** 2).sum(0)), rtol=0.03)
