"""Profiles from tracks: recovery of known V(y) and fluctuations, corrections, errors.

Tolerances and why they follow from the sample sizes
----------------------------------------------------
The main case has ~1e5 steps per bin (100 grains per row x 1000 frames).
Mean: the standard error of ``v`` is ~ sqrt(dv_par^2 + 2 sigma^2)/sqrt(n) ~
2e-4 d/frame, under 0.3 % of the slowest bin's 0.075 d/frame, so 1 % is > 3
standard errors.  Fluctuations: the relative standard error of a corrected
variance is sqrt(2/n) (s^2 + 2 sigma^2)/s^2; in the outermost bin (s = 0.009,
noise floor sqrt(2) sigma = 0.014 d/frame, i.e. the signal variance is 40 % of
the noise's) that is 1.4 %, i.e. 0.7 % on the RMS, plus the error of the
lag-estimated sigma (the bootstrap gives ~2 % in total there, ~0.3 % at the
wall).  The tests check that the bootstrap errors are below half the
tolerance (a third for the mean), so the bounds are a consequence of the
sample size rather than luck.
"""

import json
import math
import os

import numpy as np
import pandas as pd
import pytest

from granshear.errors import InputDataError, InvalidParameterError, OutputExistsError
from granshear.io import sidecar_path
from granshear.measure.geometry import estimate_center, estimate_inner_radius
from granshear.measure.profiles import compute_profiles, synthetic_tracks
from granshear.measure.steps import stable_argsort_int

D = 50.0
V0, DELTA = 0.5, 5.0


def V(y):
    return V0 * np.exp(-y / DELTA)


def dv_perp(y):
    return 0.03 * np.exp(-y / 8.0)


def dv_par(y):
    return 0.05 + 0.0 * y


@pytest.fixture(autouse=True)
def _strict_float():
    with np.errstate(all="raise", under="ignore"):
        yield


def _truth_mean(truth, n_bins, w=1.0):
    """Bin averages of V at the true step midpoints."""
    y = truth["y_mid"].ravel()
    b = np.floor(y / w).astype(int)
    ok = (b >= 0) & (b < n_bins)
    n = np.bincount(b[ok], minlength=n_bins)
    return np.bincount(b[ok], V(y[ok]), n_bins) / n


def _fluct_truth(truth):
    return np.sqrt(truth["var_perp_step"])


@pytest.fixture(scope="module")
def main_case():
    rng = np.random.default_rng(20011307)
    tracks, truth = synthetic_tracks(n_frames=1000, grains_per_row=100, V=V, dv_par=dv_par,
                                     dv_perp=dv_perp, sigma=0.5, rng=rng)
    # uniform localization noise: the pooled lag estimate is the precise choice here
    res = compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                           grain_diameter=D, y_max=10, rng=1, noise_source="pooled")
    return tracks, truth, res


def test_mean_velocity_within_one_percent(main_case):
    _, truth, res = main_case
    t = res.table
    expect = _truth_mean(truth, 10)
    assert np.all(np.abs(t["v"] / expect - 1) < 0.01)
    assert np.all(t["v_err"] < 0.01 / 3 * expect)
    assert res.metadata["rotation_sign"] == 1.0


def test_fluctuations_within_five_percent_down_to_the_noise_floor(main_case):
    _, truth, res = main_case
    t = res.table
    perp = _fluct_truth(truth)
    par = np.sqrt(dv_par(truth["rows"]) ** 2)
    sigma_d = truth["sigma"] / D
    # the outer bins are below the noise floor sqrt(2) sigma: the hard case
    assert (perp < np.sqrt(2) * sigma_d).sum() >= 4
    assert np.all(np.abs(t["dv_perp"] / perp - 1) < 0.05)
    assert np.all(np.abs(t["dv_par"] / par - 1) < 0.05)
    assert np.all(t["dv_perp_err"] < 0.05 / 2 * perp)
    noise = res.metadata["noise"]
    assert noise["method"].startswith("pooled")
    assert noise["sigma_px"] == pytest.approx(truth["sigma"], rel=0.05)


def test_noise_correction_matters(main_case):
    tracks, truth, _ = main_case
    res = compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                           grain_diameter=D, y_max=10, rng=1, noise_correction=False)
    perp = _fluct_truth(truth)
    bias = res.table["dv_perp"] / perp - 1
    assert bias.iloc[-1] > 0.3  # uncorrected: dominated by localization noise
    assert np.all(bias > 0.05)


def test_shear_broadening_correction_matters(rng):
    # grains spread uniformly across the bins (rows every 0.1 d)
    tracks, truth = synthetic_tracks(n_frames=600, grains_per_row=12, rows=np.arange(0.05, 2, 0.1),
                                     V=V, dv_par=dv_par, dv_perp=dv_perp, sigma=0.5, rng=rng)
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
              y_max=2, rng=1)
    res = compute_profiles(tracks, **kw)
    raw = compute_profiles(tracks, shear_correction=False, **kw)
    # at the wall V' ~ 0.1 d/frame/d: var(V) in a bin of width 1 adds V'^2/12 ~ 8e-4, a third
    # of dv_par^2 = 2.5e-3 (+15 % on the RMS); the statistical error is ~0.5 %
    assert raw.table["dv_par"].iloc[0] / 0.05 - 1 > 0.10
    assert np.all(np.abs(res.table["dv_par"] / 0.05 - 1) < 0.03)
    # perpendicular fluctuations are not affected by the mean-flow gradient
    assert np.allclose(raw.table["dv_perp"], res.table["dv_perp"])


def test_shear_rate_and_units(main_case):
    tracks, truth, res = main_case
    t = res.table
    expect = -V(t["y_mean"]) / DELTA
    inner = slice(1, 9)  # centred differences; one-sided at the ends
    # centred difference of an exponential over 1 d: sinh(h/delta)/(h/delta) - 1 = 0.7 %
    assert np.allclose(t["shear_rate"][inner], expect[inner], rtol=0.03)
    fast = compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                            grain_diameter=D, y_max=10, rng=1, fps=250.0)
    assert np.allclose(fast.table["v"], 250 * t["v"])
    assert np.allclose(fast.table["shear_rate"], 250 * t["shear_rate"])
    assert fast.metadata["units"]["v"] == "d/s"


def test_ep_column_used_for_noise(rng):
    tracks, truth = synthetic_tracks(n_frames=400, grains_per_row=60, V=V, dv_par=dv_par,
                                     dv_perp=dv_perp, sigma=0.5, with_ep=True, rng=rng)
    res = compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                           grain_diameter=D, y_max=10, rng=1, noise_source="ep")
    assert res.metadata["noise"]["method"] == "trackpy ep column"
    assert res.metadata["noise"]["sigma_px"] == pytest.approx(0.5)
    perp = _fluct_truth(truth)
    err = res.table["dv_perp_err"]
    assert np.all(np.abs(res.table["dv_perp"] - perp) < 4 * err)


def test_bootstrap_errors_calibrated():
    # over 40 seeds the truth lies within +-1 bootstrap error about 68 % of the time
    hits, total = 0, 0
    for seed in range(40):
        tracks, truth = synthetic_tracks(n_frames=200, grains_per_row=25, rows=[0.5, 1.5, 2.5,
                                         3.5], V=V, dv_par=dv_par, dv_perp=dv_perp, sigma=0.5,
                                         rng=seed)
        res = compute_profiles(tracks, center=truth["center"],
                               inner_radius=truth["inner_radius"], grain_diameter=D, y_max=4,
                               static_error=0.5, n_boot=200, rng=1000 + seed)
        t = res.table
        for est, err, tru in ((t["v"], t["v_err"], _truth_mean(truth, 4)),
                              (t["dv_perp"], t["dv_perp_err"], _fluct_truth(truth))):
            hits += int(np.sum(np.abs(est - tru) < err))
            total += len(t)
    frac = hits / total
    print(f"bootstrap coverage: {frac:.2f}")
    assert 0.50 < frac < 0.85, frac


def test_unresolved_fluctuation_is_nan_and_recorded(rng):
    tiny = lambda y: 0.0005 + 0.0 * y  # noqa: E731  (far below the noise floor)
    tracks, truth = synthetic_tracks(n_frames=200, grains_per_row=20, rows=[0.5, 1.5],
                                     V=V, dv_par=dv_par, dv_perp=tiny, sigma=2.0, rng=rng)
    res = compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                           grain_diameter=D, y_max=2, static_error=2.0, rng=1)
    t = res.table
    assert len(t) == 2
    # 0.0005 d/frame is ~50x below the noise floor sqrt(2) sigma: every perp bin is NaN
    # and listed, none is a number that would have to be checked against the truth
    assert t["dv_perp"].isna().all()
    assert res.metadata["unresolved_y"]["perp"] == pytest.approx(list(t["y"]))
    assert any("unresolved" in w for w in res.warnings)
    # while the parallel component (0.05 d/frame, above the floor) is resolved in every
    # bin and within 4 bootstrap errors of the prescribed 0.05 (shear removed)
    assert t["dv_par"].notna().all() and not res.metadata["unresolved_y"].get("par")
    assert np.all(np.abs(t["dv_par"] - 0.05) < 4 * t["dv_par_err"])


def test_noise_dominated_bins_are_named(rng):
    # sigma = 1 px = 0.02 d: the subtracted noise 2 sigma^2 = 8e-4 d^2; dv_perp 0.06 in the
    # first row (noise 18 % of the raw variance) and 0.02 in the second (67 %): only the
    # second rests on the noise estimate (threshold 1/3: a 20 % error of the noise moves
    # dv by more than 5 % beyond it), and it is named in the warnings and the metadata
    step = lambda y: np.where(y < 1.0, 0.06, 0.02)  # noqa: E731
    tracks, truth = synthetic_tracks(n_frames=300, grains_per_row=30, rows=[0.5, 1.5],
                                     V=V, dv_par=dv_par, dv_perp=step, sigma=1.0, rng=rng)
    geo = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
               y_max=2, rng=1)
    res = compute_profiles(tracks, static_error=1.0, **geo)
    frac = res.metadata["noise_fraction_of_raw_variance"]["perp"]
    # the fraction is the subtracted 2 sigma^2 over the raw variance the table reports
    assert frac == pytest.approx(list(8e-4 / res.table["dv_perp_raw"] ** 2), rel=1e-9)
    assert frac[0] < 0.25 and frac[1] > 0.5
    assert res.metadata["noise_dominated_y"] == {"perp": [1.5]}
    msg = [w for w in res.warnings if "rests on the noise estimate" in w]
    assert len(msg) == 1 and "dv_perp" in msg[0] and "(static_error)" in msg[0]
    assert "[1.5]" in msg[0]
    # and by how much a 20 % error of the noise moves dv there, each sign exactly:
    # dv' / dv = sqrt(1 -+ 0.2 f / (1 - f))
    g = 0.2 * frac[1] / (1 - frac[1])
    down, up = 100 * (1 - np.sqrt(1 - g)), 100 * (np.sqrt(1 + g) - 1)
    assert down > up + 2  # the two signs differ: a linearized single number would hide it
    assert (f"moves dv by -{down:.0f} % (noise 20 % larger than estimated) or +{up:.0f} % "
            "(20 % smaller)") in msg[0]
    # the same tracks without the correction: nothing subtracted, nothing to warn about
    res0 = compute_profiles(tracks, static_error=1.0, noise_correction=False, **geo)
    assert not res0.metadata["noise_dominated_y"]
    assert not any("rests on the noise estimate" in w for w in res0.warnings)


def test_input_order_does_not_matter_and_input_is_not_modified(rng):
    tracks, truth = synthetic_tracks(n_frames=100, grains_per_row=10, sigma=0.5, rng=rng)
    shuffled = tracks.sample(frac=1.0, random_state=3)
    by_particle = tracks.sort_values(["particle", "frame"], ignore_index=True)
    before = shuffled.copy()
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
              y_max=10, rng=5)
    a = compute_profiles(tracks, **kw).table
    b = compute_profiles(shuffled, **kw).table
    c = compute_profiles(by_particle, **kw).table
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(a, c)
    pd.testing.assert_frame_equal(shuffled, before)


def test_frame_grid_pairs_and_particle_order_agree_with_missing_rows(rng):
    """Frame-sorted input goes through the dense frame grid (or, with sparse particle
    ids, through explicit index pairs); particle-sorted input through consecutive rows.
    With 15% of the rows missing (gaps in the tracks) all three give the same table
    (pandas' default rtol 1e-5: sums in another order) and count the same gaps."""
    from granshear.measure.steps import frame_sorted_grid

    tracks, truth = synthetic_tracks(n_frames=80, grains_per_row=10, sigma=0.5, rng=rng)
    keep = rng.random(len(tracks)) > 0.15
    frame_sorted = tracks[keep].sort_values(["frame", "x"], ignore_index=True)
    by_particle = frame_sorted.sort_values(["particle", "frame"], ignore_index=True)
    sparse = frame_sorted.assign(particle=frame_sorted["particle"] * 10**7)
    cols = {k: frame_sorted[k].to_numpy() for k in ("frame", "particle", "x", "y")}
    assert frame_sorted_grid(cols["frame"], cols["particle"], cols["x"], cols["y"]) is not None
    sp = sparse["particle"].to_numpy()
    assert frame_sorted_grid(cols["frame"], sp, cols["x"], cols["y"]) is None
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
              y_max=10, rng=5)
    a = compute_profiles(frame_sorted, **kw)
    b = compute_profiles(by_particle, **kw)
    c = compute_profiles(sparse, **kw)
    pd.testing.assert_frame_equal(a.table, b.table)
    pd.testing.assert_frame_equal(a.table, c.table)
    gaps = [w for w in a.warnings if "across gaps" in w]
    assert gaps and gaps == [w for w in b.warnings if "across gaps" in w]
    assert gaps == [w for w in c.warnings if "across gaps" in w]


def test_frame_step_sums_are_the_profiles_steps(rng):
    """frame_step_sums walks the profile code's steps: over all frames, its counts are the
    table's n and along/count its v (1e-12), whatever the row order, with 15% of the rows
    missing; and per frame the counts are the steps that start there."""
    from granshear.measure.profiles import frame_step_sums

    tracks, truth = synthetic_tracks(n_frames=60, grains_per_row=10, sigma=0.5, rng=rng)
    tracks = tracks[rng.random(len(tracks)) > 0.15]
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D)
    tab = compute_profiles(tracks, **kw, y_max=10, rng=5).table
    sense = 1.0 if tab["v"].sum() > 0 else -1.0
    for t in (tracks, tracks.sample(frac=1.0, random_state=3),
              tracks.sort_values(["particle", "frame"])):
        frames, n, a = frame_step_sums(t, **kw, bin_width=1.0, n_bins=10)
        np.testing.assert_array_equal(n.sum(axis=0), tab["n"].to_numpy())
        np.testing.assert_allclose(sense * a.sum(axis=0) / n.sum(axis=0), tab["v"],
                                   rtol=1e-12)
    s = tracks.sort_values(["particle", "frame"])
    ok = np.array((s["particle"].diff() == 0) & (s["frame"].diff() == 1))[1:]
    x, y = s["x"].to_numpy(), s["y"].to_numpy()
    r_mid = np.hypot(0.5 * (x[1:] + x[:-1]) - truth["center"][0],
                     0.5 * (y[1:] + y[:-1]) - truth["center"][1])
    ok &= (r_mid >= truth["inner_radius"]) & (r_mid < truth["inner_radius"] + 10 * D)
    want = np.bincount(s["frame"].to_numpy()[:-1][ok] - frames[0], minlength=frames.size)
    np.testing.assert_array_equal(n.sum(axis=1), want)
    # per frame and bin, at another bin width, against the chords computed here: the
    # midpoint's radius bins the step, the along-flow chord is counter-clockwise positive
    frames, n, a = frame_step_sums(tracks, **kw, bin_width=2.0, n_bins=5)
    mx = 0.5 * (x[1:] + x[:-1]) - truth["center"][0]
    my = 0.5 * (y[1:] + y[:-1]) - truth["center"][1]
    chord = (mx * np.diff(y) - my * np.diff(x)) / r_mid / D
    b = np.floor((r_mid - truth["inner_radius"]) / (2.0 * D)).astype(int)
    key = (s["frame"].to_numpy()[:-1] - frames[0]) * 5 + b
    np.testing.assert_array_equal(
        n.ravel(), np.bincount(key[ok], minlength=n.size))
    np.testing.assert_allclose(a.ravel(), np.bincount(key[ok], chord[ok], minlength=n.size),
                               rtol=1e-12, atol=1e-12)
    tab2 = compute_profiles(tracks, **kw, bin_width=2.0, y_max=10, rng=5).table
    np.testing.assert_array_equal(n.sum(axis=0), tab2["n"].to_numpy())


def test_radix_argsort_is_stable():
    a = np.array([70000, 3, 3, 2**40 + 1, 0, 70000, 5])
    assert np.array_equal(stable_argsort_int(a), np.argsort(a, kind="stable"))


def test_rotation_sense_is_recorded(rng):
    tracks, truth = synthetic_tracks(n_frames=100, grains_per_row=10, rng=rng,
                                     V=lambda y: -V(y))
    res = compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                           grain_diameter=D, y_max=10, rng=1)
    assert res.metadata["rotation_sign"] == -1.0
    assert np.all(res.table["v"] > 0)


# --------------------------------------------------------------------------- geometry

def test_geometry_estimated_full_ring(rng):
    tracks, truth = synthetic_tracks(n_frames=600, grains_per_row=50, V=V, sigma=0.5, rng=rng)
    res = compute_profiles(tracks, center=None, inner_radius=None, grain_diameter=D, y_max=10,
                           rng=1)
    g = res.metadata["geometry"]
    assert np.hypot(*(np.array(g["center_px"]) - truth["center"])) < 0.1 * D
    assert abs(g["inner_radius_px"] - truth["inner_radius"]) < 0.1 * D
    assert g["center_source"].startswith("estimated")


def test_geometry_estimated_from_a_field_of_view(rng):
    # a 1-rad camera view: the curvature is weaker, the tolerance wider (0.5 d)
    tracks, truth = synthetic_tracks(n_frames=1000, grains_per_row=100, V=V, sigma=0.5,
                                     fov=1.0, rng=rng)
    x0, y0 = tracks["x"].to_numpy(), tracks["y"].to_numpy()
    res = compute_profiles(tracks, center=None, inner_radius=None, grain_diameter=D, y_max=10,
                           rng=1)
    g = res.metadata["geometry"]
    assert np.hypot(*(np.array(g["center_px"]) - truth["center"])) < 0.5 * D
    assert abs(g["inner_radius_px"] - truth["inner_radius"]) < 0.5 * D
    assert any("gaps" in w for w in res.warnings)  # grains leave and re-enter the view
    # the reported uncertainty covers the actual error (it is conservative)
    err = np.hypot(*(np.array(g["center_px"]) - truth["center"]))
    assert g["center_estimate"]["uncertainty_px"] > err
    # the caller's table is not modified by the geometry estimate
    assert np.array_equal(tracks["x"].to_numpy(), x0)
    assert np.array_equal(tracks["y"].to_numpy(), y0)


def test_center_fit_exact_for_pure_rotation():
    phi = np.linspace(0, 0.5, 400)
    r = np.linspace(100, 140, 400)
    c = np.array([12.0, -7.0])
    x0, y0 = c[0] + r * np.cos(phi), c[1] + r * np.sin(phi)
    x1, y1 = c[0] + r * np.cos(phi + 0.01), c[1] + r * np.sin(phi + 0.01)
    (cx, cy), _ = estimate_center(x0, y0, x1, y1, n_grid=6)
    assert cx == pytest.approx(12.0, abs=1e-6) and cy == pytest.approx(-7.0, abs=1e-6)


def test_inner_radius_from_wall_row():
    rng = np.random.default_rng(1)
    r = np.concatenate([100 + 0.5 * 10 + rng.normal(0, 0.5, 5000),
                        100 + 1.5 * 10 + rng.normal(0, 0.5, 5000)])
    R, diag = estimate_inner_radius(r, 10.0)
    assert R == pytest.approx(100.0, abs=0.5)


# --------------------------------------------------------------------------- bad input

@pytest.fixture
def small(rng):
    return synthetic_tracks(n_frames=60, grains_per_row=8, rng=rng)


def _run(tracks, truth, **kw):
    args = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
                y_max=10, rng=1)
    args.update(kw)
    return compute_profiles(tracks, **args)


def test_missing_column(small):
    tracks, truth = small
    with pytest.raises(InputDataError, match=r"lack column\(s\) \['particle'\].*trackpy"):
        _run(tracks.drop(columns="particle"), truth)


def test_nan_positions(small):
    tracks, truth = small
    bad = tracks.copy()
    bad.loc[5, "x"] = np.nan
    with pytest.raises(InputDataError, match="NaN.*dropna"):
        _run(bad, truth)


def test_duplicate_rows(small):
    tracks, truth = small
    bad = pd.concat([tracks, tracks.iloc[[10]]], ignore_index=True)
    with pytest.raises(InputDataError, match="duplicate.*drop_duplicates"):
        _run(bad, truth)


def test_duplicate_rows_in_frame_sorted_tracks(small):
    tracks, truth = small
    bad = pd.concat([tracks, tracks.iloc[[10]]]).sort_values("frame", kind="stable")
    with pytest.raises(InputDataError, match="duplicate.*particle 10 in frame 0"):
        _run(bad.reset_index(drop=True), truth)


def test_tracks_inside_inner_radius(small):
    tracks, truth = small
    with pytest.raises(InputDataError, match="inside the inner radius.*--center"):
        _run(tracks, truth, inner_radius=2 * truth["inner_radius"])


def test_center_far_outside(small):
    tracks, truth = small
    with pytest.raises(InputDataError, match="centre"):
        _run(tracks, truth, center=(1e6, -3e6), y_max=None)


def test_unlinked_tracks(small):
    tracks, truth = small
    bad = tracks.copy()
    bad["particle"] = np.arange(len(bad))
    with pytest.raises(InputDataError, match="no step"):
        _run(bad, truth)


def test_empty_bins_warn_and_give_nan(rng):
    tracks, truth = synthetic_tracks(n_frames=100, grains_per_row=10, rows=[0.5, 1.5, 4.5],
                                     rng=rng)
    res = _run(tracks, truth, y_max=5)
    t = res.table
    assert t["n"].iloc[2] == 0
    assert t.iloc[2][["v", "dv_par", "dv_perp", "v_err"]].isna().all()
    assert any("empty bin" in w for w in res.warnings)


def test_bad_parameters(small):
    tracks, truth = small
    with pytest.raises(InvalidParameterError, match="grain_diameter"):
        _run(tracks, truth, grain_diameter=0)
    with pytest.raises(InvalidParameterError, match="bin_width"):
        _run(tracks, truth, bin_width=-1)
    with pytest.raises(InvalidParameterError, match="n_boot"):
        _run(tracks, truth, n_boot=3)


# --------------------------------------------------------------------------- CLI

def _cli(argv):
    import argparse

    from granshear.cli.profiles import register as register_profiles

    parser = argparse.ArgumentParser()
    register_profiles(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["profiles", *argv])
    return args.func(args)


@pytest.fixture
def track_file(tmp_path, rng):
    tracks, truth = synthetic_tracks(n_frames=80, grains_per_row=10, sigma=0.5, rng=rng)
    path = tmp_path / "tracks.csv"
    tracks.to_csv(path, index=False)
    return path, truth


def test_cli_writes_table_and_sidecar(track_file, tmp_path):
    path, truth = track_file
    before = (path.read_bytes(), os.stat(path).st_mtime_ns)
    out = tmp_path / "profiles.csv"
    cx, cy = truth["center"]
    geo = ["--center", str(cx), str(cy), "--inner-radius", str(truth["inner_radius"]),
           "--grain-diameter", str(D), "--y-max", "10"]
    assert _cli([str(path), *geo, "-o", str(out)]) == 0
    table = pd.read_csv(out)
    assert list(table.columns[:4]) == ["y", "y_mean", "v", "dv_par"]
    side = json.loads(sidecar_path(out).read_text())
    assert side["command"] == "profiles"
    assert side["parameters"]["grain_diameter_px"] == D
    assert "block_length_frames" in side["diagnostics"]["bootstrap"]
    assert "numpy" in side["versions"]
    assert isinstance(side["warnings"], list)
    # the input is untouched
    assert (path.read_bytes(), os.stat(path).st_mtime_ns) == before
    # no overwrite without --force
    with pytest.raises(OutputExistsError):
        _cli([str(path), *geo, "-o", str(out)])
    assert _cli([str(path), *geo, "-o", str(out), "--force", "--bin-width", "2"]) == 0
    assert len(pd.read_csv(out)) == 5


def test_cli_parquet_and_experiment_file(track_file, tmp_path):
    path, truth = track_file
    pq = tmp_path / "tracks.parquet"
    pd.read_csv(path).to_parquet(pq)
    exp = tmp_path / "exp.toml"
    cx, cy = truth["center"]
    exp.write_text(f"[camera]\nfps = 100\npx_per_mm = 20.0\n\n[cell]\ncenter_px = [{cx}, {cy}]\n"
                   f"inner_radius_px = {truth['inner_radius']}\ngap_mm = 25.0\n\n"
                   "[grains]\ndiameter_mm = 2.5\n")
    out = tmp_path / "p.parquet"
    assert _cli([str(pq), "--experiment", str(exp), "-o", str(out)]) == 0
    side = json.loads(sidecar_path(out).read_text())
    assert side["parameters"]["grain_diameter_px"] == pytest.approx(50.0)
    assert side["parameters"]["fps"] == 100
    assert side["parameters"]["y_max_d"] == pytest.approx(10.0)  # gap 25 mm = 500 px = 10 d
    table = pd.read_parquet(out)
    assert len(table) == 10
    # flags override the file
    out2 = tmp_path / "p2.csv"
    assert _cli([str(pq), "--experiment", str(exp), "--fps", "50", "-o", str(out2)]) == 0
    assert json.loads(sidecar_path(out2).read_text())["parameters"]["fps"] == 50


def test_cli_bad_experiment_key(track_file, tmp_path):
    path, _ = track_file
    exp = tmp_path / "exp.toml"
    exp.write_text("[camera]\nframerate = 100\n")
    with pytest.raises(InputDataError, match="unknown key.*framerate"):
        _cli([str(path), "--experiment", str(exp), "-o", str(tmp_path / "p.csv")])


def test_cli_needs_grain_diameter(track_file, tmp_path):
    path, _ = track_file
    with pytest.raises(InvalidParameterError, match="grain diameter"):
        _cli([str(path), "-o", str(tmp_path / "p.csv")])


def test_wired_into_granshear_main(track_file, tmp_path, capsys):
    from granshear.cli import main

    path, truth = track_file
    out = tmp_path / "m.csv"
    cx, cy = truth["center"]
    argv = ["profiles", str(path), "--center", str(cx), str(cy), "--inner-radius",
            str(truth["inner_radius"]), "--grain-diameter", str(D), "--y-max", "10", "-o",
            str(out)]
    assert main(argv) == 0
    assert main(argv) == 2  # exists: refused with a message
    assert "--force" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    pd.read_csv(path).drop(columns="x").to_csv(bad, index=False)
    assert main(["profiles", str(bad), "--grain-diameter", "50", "-o",
                 str(tmp_path / "b.csv")]) == 2
    assert "lack column" in capsys.readouterr().err
    assert not (tmp_path / "b.csv").exists()


def test_invariant_under_rotation_of_the_image(rng):
    # rotating all positions about the cell centre changes nothing but the rounding
    tracks, truth = synthetic_tracks(n_frames=100, grains_per_row=10, sigma=0.5, rng=rng)
    cx, cy = truth["center"]
    a = 0.7
    rot = tracks.copy()
    dx, dy = tracks["x"] - cx, tracks["y"] - cy
    rot["x"] = cx + np.cos(a) * dx - np.sin(a) * dy
    rot["y"] = cy + np.sin(a) * dx + np.cos(a) * dy
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
              y_max=10, rng=7)
    t0 = compute_profiles(tracks, **kw).table
    t1 = compute_profiles(rot, **kw).table
    pd.testing.assert_frame_equal(t0.drop(columns="density"), t1.drop(columns="density"),
                                  rtol=1e-7)
    # a mirror image reverses the rotation sense but not the profiles
    mir = tracks.copy()
    mir["y"] = 2 * cy - tracks["y"]
    res = compute_profiles(mir, **kw)
    assert res.metadata["rotation_sign"] == -1.0
    pd.testing.assert_frame_equal(t0.drop(columns="density"),
                                  res.table.drop(columns="density"), rtol=1e-7)


def test_experiment_file_units(tmp_path):
    from granshear.measure.experiment import load_experiment

    p = tmp_path / "e.toml"
    p.write_text("[camera]\npx_per_mm = 20\nfps = 500\n[cell]\ninner_radius_mm = 51\n"
                 "gap = 12\ncenter_px = [1.5, -2]\n[grains]\ndiameter_mm = 0.75\n"
                 "[force]\nmotor_hz = 0.1\n[notes]\nwho = 'anyone'\n")
    e = load_experiment(p)
    assert e.grain_diameter_px == pytest.approx(15.0)
    assert e.inner_radius_px == pytest.approx(1020.0)
    assert e.gap_px == pytest.approx(240.0)
    assert e.center_px == (1.5, -2.0)
    assert e.force == {"motor_hz": 0.1}
    assert e.calibration().fps == 500
    p.write_text("[cell]\ninner_radius_mm = 51\n")
    with pytest.raises(InvalidParameterError, match="px_per_mm"):
        load_experiment(p)
    p.write_text("[cell\n")
    with pytest.raises(InputDataError, match="not valid TOML"):
        load_experiment(p)
    with pytest.raises(InputDataError, match="does not exist"):
        load_experiment(tmp_path / "missing.toml")
    # lengths in px are taken as they are, without a scale, and win over the same length
    # in mm (length_px): grain diameter and inner radius alike
    p.write_text("[camera]\ngrain_diameter_px = 14.5\n[cell]\ninner_radius_px = 1001\n")
    e = load_experiment(p)
    assert (e.grain_diameter_px, e.inner_radius_px) == (14.5, 1001.0)
    p.write_text("[camera]\npx_per_mm = 20\ngrain_diameter_px = 14.5\n[cell]\n"
                 "inner_radius_px = 1001\ninner_radius_mm = 51\n[grains]\ndiameter_mm = 0.75\n")
    e = load_experiment(p)
    assert (e.grain_diameter_px, e.inner_radius_px) == (14.5, 1001.0)


def test_noise_that_varies_across_the_gap_needs_the_per_bin_estimate(rng):
    # localization noise 0.8 px for y < 5 d, 0.2 px beyond (as in rendered movies, where
    # the fast rows near the wall are located worse); ep claims a uniform 0.05 px
    tracks, truth = synthetic_tracks(n_frames=1000, grains_per_row=100, V=V, dv_par=dv_par,
                                     dv_perp=dv_perp, sigma=0.2, rng=rng)
    cx, cy = truth["center"]
    r = np.hypot(tracks["x"] - cx, tracks["y"] - cy)
    near = ((r - truth["inner_radius"]) / D < 5).to_numpy()
    extra = np.sqrt(0.8**2 - 0.2**2)
    tracks = tracks.copy()
    tracks.loc[near, "x"] += extra * rng.standard_normal(near.sum())
    tracks.loc[near, "y"] += extra * rng.standard_normal(near.sum())
    tracks["ep"] = 0.05
    perp = _fluct_truth(truth)
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
              y_max=10, rng=1)
    auto = compute_profiles(tracks, noise_source="auto", **kw)
    pooled = compute_profiles(tracks, noise_source="pooled", **kw)
    ep = compute_profiles(tracks, noise_source="ep", **kw)
    err_auto = np.abs(auto.table["dv_perp"] / perp - 1)
    assert np.all(err_auto < 0.05), err_auto
    sig = np.array(auto.metadata["noise"]["sigma_px_per_bin"])
    assert np.allclose(sig[:5], 0.8, rtol=0.1) and np.allclose(sig[5:], 0.2, rtol=0.25)
    # one noise level for all bins, or trackpy's ep, misses it in some bins by > 10 %
    for res in (pooled, ep):
        bad = np.abs(res.table["dv_perp"] / perp - 1)
        assert np.nanmax(bad.to_numpy()) > 0.10 or res.table["dv_perp"].isna().any()


def _caged_tracks(rho, *, n_frames=1000, per_row=40, rows=(1.5, 2.5, 3.5, 4.5), e=0.03,
                  rng=0):
    """Noise-free tracks whose radial position is an Ornstein-Uhlenbeck process with
    lag-one correlation ``rho`` (caged rattling; synthetic_tracks fixes rho = 0.98):
    ``dev <- rho dev + e xi``, stationary variance ``s^2 = e^2/(1 - rho^2)`` (d^2), so
    the true per-step radial variance is ``2 s^2 (1 - rho)``.  Written here, not with
    the library's generator."""
    rng = np.random.default_rng(rng)
    R, cx, cy = 3400.0, -4000.0, 300.0
    yrow = np.repeat(np.asarray(rows, float), per_row)
    n = yrow.size
    s = e / np.sqrt(1 - rho**2)
    dev = s * rng.standard_normal(n)
    phi = rng.uniform(-0.1, 0.1, n)
    X, Y = np.empty((n_frames, n)), np.empty((n_frames, n))
    for t in range(n_frames):
        r = R + (yrow + dev) * D
        X[t], Y[t] = cx + r * np.cos(phi), cy + r * np.sin(phi)
        new = rho * dev + e * rng.standard_normal(n)
        ymid = yrow + 0.5 * (dev + new)
        phi = phi + (0.1 * np.exp(-ymid / 3) + 0.05 * rng.standard_normal(n)) * D / (R + ymid * D)
        dev = new
    tracks = pd.DataFrame({"frame": np.repeat(np.arange(n_frames), n),
                           "particle": np.tile(np.arange(n), n_frames),
                           "x": X.ravel(), "y": Y.ravel()})
    return tracks, {"center": (cx, cy), "inner_radius": R, "s2": s * s}


@pytest.mark.parametrize("rho", [0.33, 0.5, 0.8, 0.98])
def test_lag_noise_estimate_is_biased_by_caging_as_documented(rho):
    """compute_profiles' docstring: for motion with lag-one correlation rho the lag
    estimate 3 v1 - 3 v2 + v3 picks up 2 s^2 (1 - rho)^3 on noise-free tracks, which
    takes 1 - (1 - (1 - rho)^2)^(1/2) off dv_perp (26 % at rho = 0.33, 13 % at 0.5, 2 %
    at 0.8; "1-26 %" over rho = 0.33-0.86), and a warning says so when the linear and
    quadratic extrapolations disagree (they do for rho > 0.2 unless the caging term is
    negligible, as at the synthetic tracks' 0.98)."""
    tracks, info = _caged_tracks(rho)
    res = compute_profiles(tracks, center=info["center"], inner_radius=info["inner_radius"],
                           grain_diameter=D, y_max=5.0, rng=1, noise_source="pooled")
    c0 = 2 * res.metadata["noise"]["pooled_lag_sigma_px"] ** 2
    predicted = 2 * info["s2"] * D**2 * (1 - rho) ** 3
    t = res.table[res.table["y"] > 1]
    bias = float(np.mean(t["dv_perp"] / np.sqrt(2 * info["s2"] * (1 - rho)) - 1))
    expected = -(1 - math.sqrt(1 - (1 - rho) ** 2))
    warned = any("lag extrapolations" in w and "caging" in w for w in res.warnings)
    if rho < 0.9:
        assert c0 == pytest.approx(predicted, rel=0.1)
        assert bias == pytest.approx(expected, abs=0.012)   # 4 bins of ~40000 steps
        assert warned
    else:
        assert c0 < 0.01 * info["s2"] * D**2 and abs(bias) < 0.01
        assert not warned


@pytest.mark.parametrize("rho", [0.5, 0.98])
def test_uncorrelated_rule_uses_the_lag_estimate_only_where_steps_are_uncorrelated(rho):
    """noise_source='uncorrelated' takes a bin's lag estimate only where the steps two
    frames apart are uncorrelated (v1 - 2 v2 + v3 = 2 C2 within 2 errors of 0).  Caged
    tracks (rho = 0.5: C2 = -s^2 rho (1 - rho)^2, measurable) plus 1 px of white noise:
    the rule falls back on a correct ep, where 'auto' takes the lag estimate and loses
    13 % of dv_perp (the caging bias above); at rho = 0.98 (C2 = 0 within its errors) it
    keeps the lag estimate, right, against an ep three times too large."""
    tracks, info = _caged_tracks(rho, rng=3)
    noise = np.random.default_rng(4)
    sigma = 1.0
    tracks = tracks.assign(x=tracks["x"] + sigma * noise.standard_normal(len(tracks)),
                           y=tracks["y"] + sigma * noise.standard_normal(len(tracks)),
                           ep=sigma if rho < 0.9 else 3 * sigma)
    kw = {"center": info["center"], "inner_radius": info["inner_radius"],
          "grain_diameter": D, "y_max": 5.0, "rng": 1}
    unc = compute_profiles(tracks, noise_source="uncorrelated", **kw)
    auto = compute_profiles(tracks, noise_source="auto", **kw)
    true = np.sqrt(2 * info["s2"] * (1 - rho))
    rows = unc.table["y"] > 1
    err_unc = (unc.table["dv_perp"][rows] / true - 1).to_numpy()
    err_auto = (auto.table["dv_perp"][rows] / true - 1).to_numpy()
    src = np.array(unc.metadata["noise"]["source_per_bin"])[rows.to_numpy()]
    c2 = np.array(unc.metadata["noise"]["step_covariance_lag2_px2"])[rows.to_numpy()]
    c2_err = np.array(unc.metadata["noise"]["step_covariance_lag2_err_px2"])[rows.to_numpy()]
    assert np.all(np.abs(err_unc) < 0.03), err_unc
    if rho < 0.9:
        assert (src == "ep").all() and np.all(np.abs(c2) > 2 * c2_err)
        assert np.all(err_auto < -0.08), err_auto   # auto takes the biased lag estimate
    else:
        assert (src == "lag").all()
        np.testing.assert_allclose(err_unc, err_auto)


def _ep_case(rng):
    """A track table with a trustworthy ep (0.5 px), the options of the ep tests and its
    profiles with the ep noise correction."""
    tracks, truth = synthetic_tracks(n_frames=300, grains_per_row=60, V=V, dv_par=dv_par,
                                     dv_perp=dv_perp, sigma=0.5, with_ep=True, rng=rng)
    kw = dict(center=truth["center"], inner_radius=truth["inner_radius"], grain_diameter=D,
              y_max=10, rng=1, noise_source="ep")
    return tracks, kw, compute_profiles(tracks, **kw)


def test_features_with_huge_ep_left_out_not_ruining_the_ep_correction(rng):
    """A handful of features whose ep is tens to hundreds of px (a dim spot whose fitted
    amplitude is near zero: 0.05 % of a 16 px/d DEM movie's features) made the ep noise
    correction, a mean of ep^2, remove everything.  With max_ep (default 0.1 d) their steps
    are left out, counted and warned about, and the fluctuations are the clean table's."""
    tracks, kw, clean = _ep_case(rng)
    bad = tracks.copy()
    hit = rng.choice(len(bad), 20, replace=False)
    bad.loc[bad.index[hit], "ep"] = 200.0           # px: 4 d, undetermined positions
    res = compute_profiles(bad, **kw)
    n_ep = res.metadata["counts"]["steps_ep_above_max"]
    assert 20 <= n_ep <= 40                          # each such row ends at most two steps
    assert res.metadata["counts"]["steps"] == clean.metadata["counts"]["steps"] - n_ep
    assert res.metadata["max_ep_d"] == 0.1
    assert any("max_ep" in w for w in res.metadata["warnings"])
    for col in ("dv_par", "dv_perp", "v"):
        np.testing.assert_allclose(res.table[col], clean.table[col], rtol=2e-3)
    # without the bound the same table's fluctuations are destroyed (unresolved or far off)
    raw = compute_profiles(bad, **kw, max_ep=None)
    assert raw.metadata["counts"]["steps_ep_above_max"] == 0
    for col in ("dv_par", "dv_perp"):
        rel = (raw.table[col] / clean.table[col] - 1).abs()
        # (the bins that hold one of the 20 features: 8 of the 10 with this seed)
        assert (raw.table[col].isna() | (rel > 0.2)).sum() >= 6, col
    # a bound just above the real ep (0.5 px = 0.01 d here) keeps every clean step
    same = compute_profiles(tracks, **kw, max_ep=0.02)
    assert same.metadata["counts"]["steps_ep_above_max"] == 0
    np.testing.assert_array_equal(same.table.to_numpy(float), clean.table.to_numpy(float))


@pytest.mark.parametrize("value", [0, -0.1, float("nan"), "x"])
def test_max_ep_must_be_positive(value, rng):
    tracks, truth = synthetic_tracks(n_frames=20, grains_per_row=10, V=V, dv_par=dv_par,
                                     dv_perp=dv_perp, with_ep=True, rng=rng)
    with pytest.raises(InvalidParameterError, match="max_ep"):
        compute_profiles(tracks, center=truth["center"], inner_radius=truth["inner_radius"],
                         grain_diameter=D, max_ep=value)


def test_cli_max_ep(tmp_path, rng):
    """granshear profiles --max-ep: the bound reaches the profiles and the sidecar; a
    non-positive or NaN value is one line and exit 2."""
    import json

    from granshear.cli import main

    tracks, truth = synthetic_tracks(n_frames=60, grains_per_row=20, V=V, dv_par=dv_par,
                                     dv_perp=dv_perp, sigma=0.5, with_ep=True, rng=rng)
    tracks.loc[tracks.index[::301], "ep"] = 500.0
    src = tmp_path / "t.csv"
    tracks.sample(frac=1, random_state=1).to_csv(src, index=False)   # not frame-sorted
    cx, cy = truth["center"]
    base = ["profiles", str(src), "--center", str(cx), str(cy), "--inner-radius",
            str(truth["inner_radius"]), "--grain-diameter", str(D), "--y-max", "10",
            "--noise-source", "ep", "--n-boot", "20"]
    assert main(base + ["-o", str(tmp_path / "a.csv")]) == 0
    meta = json.loads(sidecar_path(tmp_path / "a.csv").read_text())
    assert meta["parameters"]["max_ep_d"] == 0.1
    assert main(base + ["--max-ep", "inf", "-o", str(tmp_path / "b.csv")]) == 0
    meta_b = json.loads(sidecar_path(tmp_path / "b.csv").read_text())
    assert meta_b["parameters"]["max_ep_d"] is None
    a, b = pd.read_csv(tmp_path / "a.csv"), pd.read_csv(tmp_path / "b.csv")
    assert a["dv_perp"].notna().sum() > b["dv_perp"].notna().sum()
    for bad in ("0", "-1", "nan"):
        assert main(base + ["--max-ep", bad, "-o", str(tmp_path / f"c{bad}.csv")]) == 2
        assert not (tmp_path / f"c{bad}.csv").exists()


def test_nan_ep_rows_left_out_and_the_rest_used(rng):
    """A feature whose ep is NaN (the occlusion refinement gives a few) is an undetermined
    position: with max_ep its steps are left out and every other feature's ep still makes
    the noise correction; without a bound one NaN disables the ep column (the lags)."""
    tracks, kw, clean = _ep_case(rng)
    bad = tracks.copy()
    bad.loc[bad.index[rng.choice(len(bad), 15, replace=False)], "ep"] = np.nan
    res = compute_profiles(bad, **kw)
    assert res.metadata["noise"]["method"] == "trackpy ep column"
    assert 15 <= res.metadata["counts"]["steps_ep_above_max"] <= 30
    for col in ("dv_par", "dv_perp"):
        np.testing.assert_allclose(res.table[col], clean.table[col], rtol=2e-3)
    old = compute_profiles(bad, **kw, max_ep=None)
    assert "ep" not in old.metadata["noise"]["method"].split(":")[1]
    assert old.metadata["counts"]["steps"] == clean.metadata["counts"]["steps"]
