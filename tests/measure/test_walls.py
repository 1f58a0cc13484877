"""Features of the walls' glued grains, found from the movie and left out of the profiles
(granshear.measure.walls, compute_profiles(wall_margin=), granshear profiles --wall-margin).

Synthetic flow tracks (known rows, speeds and fluctuations) plus features that move
rigidly with a wall on the wall's line, as a camera that sees the rough walls' grains
locates them: the margin measured from the features' density lies in the empty band
between them and the first flowing layer, and the profiles with that margin are the
profiles of the flow tracks alone, to the last digit.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InvalidParameterError
from granshear.measure.profiles import compute_profiles, synthetic_tracks
from granshear.measure.profiles_stream import profiles_of_file
from granshear.measure.walls import near_walls, wall_margins

C, R, D, GAP = (-4000.0, 300.0), 3400.0, 50.0, 8.0
N_FRAMES = 200


def _flow(rng):
    rows = np.arange(0.8, 7.3, 0.9)
    tracks, _ = synthetic_tracks(n_frames=N_FRAMES, rows=rows, grains_per_row=20,
                                 dv_perp=lambda y: 0.01 + 0.0 * y, center=C,
                                 inner_radius=R, grain_diameter=D, rng=rng)
    return tracks


def _wall_features(rng, *, n=20, first_id=10**6):
    """Features on the inner wall's line (+-0.1 d) turning at 1 d/frame and on the outer
    wall's at rest, spread over the flow's arc."""
    out = []
    for k in range(2 * n):
        inner = k < n
        r = R + D * ((0.0 if inner else GAP) + rng.uniform(-0.1, 0.1))
        th0 = rng.uniform(-0.125, 0.125)
        om = (1.0 * D / r) if inner else 0.0
        f = np.arange(N_FRAMES)
        e = rng.normal(0, 0.05, (2, f.size))   # locating noise, px
        out.append(pd.DataFrame({"frame": f, "particle": first_id + k,
                                 "x": C[0] + r * np.cos(th0 + om * f) + e[0],
                                 "y": C[1] + r * np.sin(th0 + om * f) + e[1]}))
    return pd.concat(out, ignore_index=True)


@pytest.fixture
def movie(rng):
    flow = _flow(rng)
    walls = _wall_features(rng)
    both = pd.concat([flow, walls], ignore_index=True).sort_values(["frame", "particle"])
    return flow, walls, both.reset_index(drop=True)


OPTS = {"center": C, "inner_radius": R, "grain_diameter": D, "y_max": GAP, "n_boot": 40}


def test_margin_measured_in_the_empty_band_and_profiles_of_the_flow_alone(movie):
    flow, walls, both = movie
    found = wall_margins(both.x, both.y, center=C, inner_radius=R, grain_diameter=D,
                         gap=GAP)
    # the wall features lie within 0.1 d (+ 0.05 px noise) of the lines; the first row's
    # grains (0.8 d, radial SD 0.01/sqrt(1 - 0.98^2) = 0.05 d) begin near 0.6 d
    for w in ("inner", "outer"):
        assert 0.1 < found[w]["margin_d"] < 0.6
        assert found[w]["density_at_margin"] == 0.0
        assert found[w]["wall_band_features"] == len(walls) // 2
    m = found["margin_d"]
    clean = compute_profiles(flow, rng=1, **OPTS)
    dirty = compute_profiles(both, rng=1, **OPTS)
    cut = compute_profiles(both, rng=1, wall_margin=m, **OPTS)
    # the wall features pull the first bin towards the wall's speed, the last to rest
    assert dirty.table["v"].iloc[0] > 1.1 * clean.table["v"].iloc[0]
    for q in ("v", "dv_par", "dv_perp"):
        np.testing.assert_allclose(cut.table[q], clean.table[q], rtol=1e-12, equal_nan=True)
    # the bootstrap errors: the same frames resampled, the lag subsample chosen among
    # more candidate steps (the wall features'), so equal to 1 %
    np.testing.assert_allclose(cut.table["v_err"], clean.table["v_err"], rtol=0.01)
    n_wall_steps = len(walls) - walls.particle.nunique()
    assert cut.metadata["counts"]["steps_near_wall"] == n_wall_steps
    assert cut.metadata["wall_margin_d"] == m
    assert not near_walls(flow.x, flow.y, center=C, inner_radius=R, grain_diameter=D,
                          margin=m, gap=GAP).any()


def test_without_wall_grains_the_margin_drops_nothing(movie):
    flow, _, _ = movie
    found = wall_margins(flow.x, flow.y, center=C, inner_radius=R, grain_diameter=D,
                         gap=GAP)
    assert found["margin_d"] == pytest.approx(0.025)     # the bin at the line
    assert found["inner"]["wall_band_features"] == 0
    a = compute_profiles(flow, rng=1, wall_margin=found["margin_d"], **OPTS)
    assert a.metadata["counts"]["steps_near_wall"] == 0


def test_streamed_profiles_leave_out_the_same_steps(movie, tmp_path):
    _, _, both = movie
    p = tmp_path / "t.parquet"
    both.to_parquet(p)
    whole = compute_profiles(both, rng=1, wall_margin=0.3, **OPTS)
    streamed = profiles_of_file(p, rng=1, wall_margin=0.3, window_rows=5000, **OPTS)
    # every column (fluctuations, errors, density, not only v) and every count
    for c in whole.table.columns:
        np.testing.assert_allclose(streamed.table[c], whole.table[c], rtol=1e-10,
                                   equal_nan=True, err_msg=c)
    assert streamed.metadata["counts"] == whole.metadata["counts"]
    assert whole.metadata["counts"]["steps_near_wall"] > 0


def test_streamed_margin_survives_a_resume_and_a_changed_margin_is_refused(
        movie, tmp_path, monkeypatch, interrupt_at_save):
    """Interrupted at the third window's save and resumed, the streamed profiles with the
    margin are the in-memory ones, steps_near_wall included (the windows before the
    interruption counted theirs); a resume asking another margin is refused (the saved
    sums left other steps out)."""
    _, _, both = movie
    p = tmp_path / "t.parquet"
    both.to_parquet(p)
    whole = compute_profiles(both, rng=1, wall_margin=0.3, **OPTS)
    kw = {"rng": 1, "window_rows": 5000, "checkpoint": tmp_path / "ck", **OPTS}
    interrupt_at_save(3)
    with pytest.raises(KeyboardInterrupt):
        profiles_of_file(p, wall_margin=0.3, **kw)
    interrupt_at_save.disarm()
    with pytest.raises(InvalidParameterError, match="other parameters.wall_margin"):
        profiles_of_file(p, wall_margin=0.5, resume=True, **kw)
    res = profiles_of_file(p, wall_margin=0.3, resume=True, **kw)
    assert res.metadata["counts"] == whole.metadata["counts"]
    np.testing.assert_allclose(res.table["v"], whole.table["v"], rtol=1e-10)


def test_wall_margin_bad_input(movie):
    flow, _, _ = movie
    for bad in (-0.1, math.nan, "x"):
        with pytest.raises(InvalidParameterError, match="wall_margin"):
            compute_profiles(flow, wall_margin=bad, **OPTS)
    with pytest.raises(InvalidParameterError, match="half the gap"):
        compute_profiles(flow, wall_margin=4.0, **OPTS)
    with pytest.raises(InvalidParameterError, match="gap"):
        wall_margins(flow.x, flow.y, center=C, inner_radius=R, grain_diameter=D, gap=1.0)
    with pytest.raises(InvalidParameterError, match="non-empty"):
        wall_margins([], [], center=C, inner_radius=R, grain_diameter=D)
    # without y_max the outer wall is not known: the inner margin only, and a warning
    one = compute_profiles(flow, wall_margin=0.3, **{**OPTS, "y_max": None})
    assert any("inner wall only" in w for w in one.warnings)


def test_cli_wall_margin_auto(movie, tmp_path, capsys):
    _, walls, both = movie
    t = tmp_path / "tracks.csv"
    both.to_csv(t, index=False)
    out = tmp_path / "p.csv"
    base = ["profiles", str(t), "-o", str(out), "--grain-diameter", str(D), "--y-max",
            str(GAP), "--n-boot", "40"]
    geo = ["--center", str(C[0]), str(C[1]), "--inner-radius", str(R)]
    assert main([*base, *geo, "--wall-margin", "auto"]) == 0
    side = json.loads((tmp_path / "p.csv.meta.json").read_text())
    m = side["parameters"]["wall_margin_d"]
    assert 0.1 < m < 0.6 and side["parameters"]["wall_margin"] == "auto"
    assert side["parameters"]["wall_margin_measured"]["outer"]["density_at_margin"] == 0.0
    assert side["diagnostics"]["counts"]["steps_near_wall"] == (
        len(walls) - walls.particle.nunique())
    capsys.readouterr()
    assert main([*base, "--wall-margin", "auto", "--force"]) != 0        # no geometry
    assert "--center" in capsys.readouterr().err
    assert main([*base, *geo, "--wall-margin", "near", "--force"]) != 0
    err = capsys.readouterr().err
    assert "--wall-margin" in err and "Traceback" not in err


def _camera_case(movie):
    """The flowing grains as a truth (velocities from their next frame), the camera's
    tracks with the wall features, and the cell's geometry sidecar, for compare_camera."""
    flow, _, both = movie
    truth = flow.sort_values(["particle", "frame"]).copy()
    g = truth.groupby("particle")
    truth["vx"] = g["x"].shift(-1) - truth["x"]
    truth["vy"] = g["y"].shift(-1) - truth["y"]
    truth = truth.dropna().sort_values(["frame", "particle"])
    truth = truth[truth.frame < N_FRAMES - 1]
    cam = both[both.frame < N_FRAMES - 1]
    geo = {"geometry": "annular", "center_px": list(C), "inner_radius_px": R,
           "px_per_d": D, "fps_for_speeds": 1.0, "gap_d": GAP}
    return truth, cam, geo


def test_compare_camera_with_the_margin_compares_flowing_grains(movie):
    """compare_camera(wall_margin="auto") on camera tracks holding wall features and a
    truth without them: the mean velocity is the truth's in every bin (the same steps),
    and without the margin the first bin is pulled towards the wall's speed."""
    from granshear.dem.camera import compare_camera

    _, walls, _ = movie
    truth, cam, geo = _camera_case(movie)
    kw = {"truth": truth, "geometry": geo, "tracks": cam, "strides": (1,),
          "min_steps": 100, "n_boot": 20}
    cut = compare_camera("unused.tif", wall_margin="auto", **kw)
    np.testing.assert_allclose(cut["table"]["v_rel"], 0.0, atol=1e-12)
    assert cut["walls"]["camera_rows_dropped"] == len(walls[walls.frame < N_FRAMES - 1])
    assert cut["walls"]["truth_rows_dropped"] == 0
    raw = compare_camera("unused.tif", **kw)
    assert raw["table"]["v_rel"].iloc[0] > 0.1 and raw["walls"] is None


# ------------------------------------------------------------ review (session 21)
def _steps_touching(t, m):
    """Consecutive-frame steps of ``t`` with an end within ``m`` d of a wall's line,
    counted here from the rows (independent of the profile code's radius band)."""
    t = t.sort_values(["particle", "frame"])
    near = near_walls(t.x, t.y, center=C, inner_radius=R, grain_diameter=D, margin=m,
                      gap=GAP)
    p, f = t.particle.to_numpy(), t.frame.to_numpy()
    step = (p[1:] == p[:-1]) & (f[1:] == f[:-1] + 1)
    return int((step & (near[1:] | near[:-1])).sum())


def test_a_step_with_only_one_end_near_a_wall_is_left_out(movie):
    """The docs' rule is "every step with an end within M": a margin of 0.8 d cuts the
    first row (at 0.8 d, radial SD 0.05 d) in two, so many of its steps have one end on
    either side.  The profile code must drop exactly the steps counted from the rows, and
    its mean velocity must be that of the table with the near rows removed (removing a
    row removes the two steps that touch it)."""
    flow, _, _ = movie
    m = 0.8
    cut = compute_profiles(flow, rng=1, wall_margin=m, **OPTS)
    want = _steps_touching(flow, m)
    t = flow.sort_values(["particle", "frame"])
    near = near_walls(t.x, t.y, center=C, inner_radius=R, grain_diameter=D, margin=m,
                      gap=GAP)
    p, f = t.particle.to_numpy(), t.frame.to_numpy()
    step = (p[1:] == p[:-1]) & (f[1:] == f[:-1] + 1)
    one_end = int((step & (near[1:] ^ near[:-1])).sum())
    assert one_end > 200                        # the case is really exercised
    assert cut.metadata["counts"]["steps_near_wall"] == want
    rows_out = compute_profiles(flow[~near_walls(flow.x, flow.y, center=C, inner_radius=R,
                                                 grain_diameter=D, margin=m, gap=GAP)],
                                rng=1, **OPTS)
    np.testing.assert_allclose(cut.table["v"], rows_out.table["v"], rtol=1e-12,
                               equal_nan=True)


def test_a_position_exactly_at_the_margin_is_kept_by_both_rules(movie):
    """``y < M`` is near, ``y = M`` is not, for near_walls and the profile code alike: a
    grain held at exactly 0.5 d (x on the axis through the centre: the radius is exact in
    binary) keeps its steps, one at 0.5 d less 1e-9 d loses them (with the flow's)."""
    flow, _, _ = movie
    m = 0.5
    frames = np.arange(N_FRAMES)
    rows = [flow]
    for pid, yd in ((10**7, m), (10**7 + 1, m - 1e-9)):
        rows.append(pd.DataFrame({"frame": frames, "particle": pid,
                                  "x": C[0] + R + yd * D, "y": C[1] + 0.0 * frames}))
    t = pd.concat(rows, ignore_index=True).sort_values(["frame", "particle"])
    near = near_walls(t.x, t.y, center=C, inner_radius=R, grain_diameter=D, margin=m,
                      gap=GAP)
    assert list(np.unique(t.particle[near])) == [10**7 + 1]
    res = compute_profiles(t, rng=1, wall_margin=m, **OPTS)
    assert res.metadata["counts"]["steps_near_wall"] == N_FRAMES - 1 == _steps_touching(t, m)


def test_the_margin_is_the_larger_of_the_two_walls(rng):
    """A rougher outer wall (its grains' features within 0.35 d of the line, the inner
    one's within 0.1 d): the outer margin is the larger, it is the one returned, and with
    it the profiles are those of the flow alone (the inner one would keep the outer wall's
    outlying features)."""
    flow = _flow(rng)
    walls = _wall_features(rng)
    outer = walls.particle >= 10**6 + 20
    # push each outer feature track radially by its own offset in [-0.25, 0.25] d
    off = {p: rng.uniform(-0.25, 0.25) for p in walls.particle[outer].unique()}
    r = np.hypot(walls.x - C[0], walls.y - C[1])
    k = 1 + walls.particle.map(off).fillna(0.0) * D / r
    walls = walls.assign(x=C[0] + (walls.x - C[0]) * k, y=C[1] + (walls.y - C[1]) * k)
    both = pd.concat([flow, walls], ignore_index=True).sort_values(["frame", "particle"])
    found = wall_margins(both.x, both.y, center=C, inner_radius=R, grain_diameter=D,
                         gap=GAP)
    assert found["outer"]["margin_d"] > found["inner"]["margin_d"] + 0.1
    assert found["margin_d"] == found["outer"]["margin_d"]
    clean = compute_profiles(flow, rng=1, **OPTS)
    cut = compute_profiles(both, rng=1, wall_margin=found["margin_d"], **OPTS)
    np.testing.assert_allclose(cut.table["v"], clean.table["v"], rtol=1e-12, equal_nan=True)
    inner_only = compute_profiles(both, rng=1, wall_margin=found["inner"]["margin_d"],
                                  **OPTS)
    assert not np.allclose(inner_only.table["v"], clean.table["v"], rtol=1e-6)


def test_density_at_margin_is_the_bin_over_the_next_grain_diameter(rng):
    """``density_at_margin`` = features in the emptiest bin / mean count of the next
    1 d of bins: computed here from the positions for a band that is not empty."""
    yd = np.r_[rng.uniform(-0.1, 0.1, 3000),            # the wall's grains
               rng.uniform(0.2, 0.3, 7),                 # a few in the band
               rng.uniform(0.3, 2.0, 20000)]             # the flow
    th = rng.uniform(-0.1, 0.1, yd.size)
    x, y = C[0] + (R + yd * D) * np.cos(th), C[1] + (R + yd * D) * np.sin(th)
    w = wall_margins(x, y, center=C, inner_radius=R, grain_diameter=D)["inner"]
    m = w["margin_d"]
    assert 0.1 < m < 0.3
    in_bin = np.count_nonzero(np.abs(yd - m) < 0.025)
    nxt = np.count_nonzero((yd >= m + 0.025) & (yd < m + 1.025)) / 20
    assert w["density_at_margin"] == pytest.approx(in_bin / nxt, rel=1e-6)
    assert w["wall_band_features"] == np.count_nonzero(np.abs(yd) < m)


def test_compare_camera_cuts_the_truth_with_the_same_margin(movie):
    """A margin that cuts into the first flowing row (0.8 d) drops rows of the truth too,
    and the same ones as of the camera's flowing grains: the mean velocity is still the
    truth's in every bin."""
    from granshear.dem.camera import compare_camera

    _, walls, _ = movie
    truth, cam, geo = _camera_case(movie)
    res = compare_camera("unused.tif", truth=truth, geometry=geo, tracks=cam, strides=(1,),
                         min_steps=100, n_boot=20, wall_margin=0.8)
    flow_near = near_walls(truth.x, truth.y, center=C, inner_radius=R, grain_diameter=D,
                           margin=0.8, gap=GAP)
    assert res["walls"]["truth_rows_dropped"] == int(flow_near.sum()) > 1000
    assert res["walls"]["camera_rows_dropped"] == (
        int(flow_near.sum()) + len(walls[walls.frame < N_FRAMES - 1]))
    np.testing.assert_allclose(res["table"]["v_rel"], 0.0, atol=1e-12)
