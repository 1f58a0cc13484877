"""Locating and linking against the exact ground truth of synthetic movies.

Default synthetic cell: 256 x 256 px, 12 px grains, inner radius 80 px, 40
frames; the wall row (glued to the inner cylinder) moves ``v_wall`` grain
diameters per frame and the flow decays over 2 d.
"""

import numpy as np
import pandas as pd
import pytest
from track_helpers import link_scores, match_truth, row_speed

from granshear.errors import InputDataError, InvalidParameterError
from granshear.measure.reading import open_movie
from granshear.measure.synthetic import CouetteCell, make_movie, write_tiff
from granshear.measure.tracking import (
    default_locate_parameters, estimate_geometry, link_diagnostics, link_flow, link_plain,
    locate_frames, track_movie,
)

D = 12.0


# rng: tests/conftest.py; floating-point errors raise: tests/measure/conftest.py


_CACHE = {}


def located(v_wall):
    """Synthetic movie at wall-row speed ``v_wall`` (d/frame) and its located features."""
    if v_wall not in _CACHE:
        m = make_movie(n_frames=40, v_wall=v_wall, rng=np.random.default_rng(20011307))
        lp = default_locate_parameters(m.frames[:3], D)
        _CACHE[v_wall] = (m, lp, locate_frames(m.frames, lp, progress=False))
    return _CACHE[v_wall]


def test_default_locate_parameters():
    m, lp, _ = located(0.3)
    assert lp.diameter % 2 == 1 and lp.diameter == 9  # largest odd <= 0.8 * 12
    assert lp.separation == pytest.approx(0.6 * D)
    assert lp.smoothing_size % 2 == 1
    assert lp.minmass > 0
    with pytest.raises(InvalidParameterError, match="diameter"):
        default_locate_parameters(m.frames[:1], -3)


def test_locate_subpixel_accuracy():
    m, _, f = located(0.3)
    mt = match_truth(f, m.truth, 0.3 * D)
    inside = (mt["x"].between(D, 255 - D)) & (mt["y"].between(D, 255 - D))
    mt = mt[inside]
    assert (mt["tid"] >= 0).all()  # no spurious features away from the edges
    truth_in = m.truth[m.truth["x"].between(D, 255 - D) & m.truth["y"].between(D, 255 - D)]
    assert mt["tid"].ge(0).sum() / len(truth_in) > 0.98  # grains found
    # measured: bias ~0.01 px, RMS 0.10-0.14 px per coordinate (noise 2 %, 12 px grains)
    for e in ("ex", "ey"):
        assert abs(mt[e].mean()) < 0.05
        assert np.sqrt((mt[e] ** 2).mean()) < 0.25


@pytest.mark.parametrize("v_wall", [0.3, 0.7])
def test_flow_linking_recovers_truth(v_wall):
    m, _, f = located(v_wall)
    res = link_flow(f, grain_diameter=D)
    assert res.success, res.message
    s = link_scores(res.tracks, m.truth, D)
    assert s["fraction_correct"] > 0.995
    # against the same frames' true positions (the prescribed profile differs from this
    # realization's own by up to 0.44 %); measured: within 1.7 % (row 1.5 d, v_wall 0.3;
    # 0.6 % at most over 120 frames, docs/validation.md Sec. 10 (a))
    t = m.truth.sort_values(["particle", "frame"])
    nxt = t.groupby("particle")[["frame", "x", "y"]].shift(-1)
    ok = (nxt["frame"] == t["frame"] + 1).to_numpy()
    true_steps = {"x0": t["x"].to_numpy()[ok], "y0": t["y"].to_numpy()[ok],
                  "x1": nxt["x"].to_numpy()[ok], "y1": nxt["y"].to_numpy()[ok]}
    for k, y in enumerate((0.5, 1.5, 2.5)):
        v, n = row_speed(s, m.cell, y)
        assert n > 300
        assert v == pytest.approx(row_speed(true_steps, m.cell, y)[0], rel=0.02)
        assert v == pytest.approx(m.profiles.loc[k, "v"], rel=0.025)
    d = res.diagnostics
    assert d["fraction_linked"] > 0.97
    assert d["residual_rms_spacing"] < 0.1
    assert len(res.history) <= 3 and "flow_used" in res.history[0]


def test_plain_linking_biased_low_beyond_half_spacing():
    """At 0.7 d/frame trackpy's minimal-displacement links pick the grain behind."""
    m, _, f = located(0.7)
    plain = link_scores(link_plain(f, 0.8 * D), m.truth, D)
    ours = link_scores(link_flow(f, grain_diameter=D).tracks, m.truth, D)
    v_plain, _ = row_speed(plain, m.cell, 0.5)
    v_ours, _ = row_speed(ours, m.cell, 0.5)
    assert v_plain < 0.5 * 0.7  # measured: -0.30 d/frame, i.e. 0.7 - 1 spacing
    assert v_ours == pytest.approx(0.7, rel=0.01)
    assert plain["fraction_correct"] < ours["fraction_correct"] - 0.03


def test_plain_linking_fine_when_slow():
    m, _, f = located(0.3)
    plain = link_scores(link_plain(f, 0.8 * D), m.truth, D)
    assert plain["fraction_correct"] > 0.995
    assert row_speed(plain, m.cell, 0.5)[0] == pytest.approx(0.3, rel=0.02)


@pytest.mark.parametrize("v_wall", [0.3, 0.7])
def test_geometry_estimated_from_flow(v_wall):
    m, _, f = located(v_wall)
    res = link_flow(f, grain_diameter=D)
    g = res.geometry
    assert g.kind == "circular" and g.source["center"] == "estimated"
    # measured: within 0.5 px of (128, -24) and 1 px of R = 80
    assert np.hypot(g.center[0] - 128, g.center[1] + 24) < 2.0
    assert g.inner_radius == pytest.approx(80, abs=2.0)


def test_given_geometry_is_kept():
    m, _, f = located(0.7)
    res = link_flow(f, grain_diameter=D, center=m.cell.center, inner_radius=80.0)
    assert res.geometry.center == m.cell.center and res.geometry.inner_radius == 80.0
    assert res.geometry.source == {"center": "given", "inner_radius": "given"}
    assert link_scores(res.tracks, m.truth, D)["fraction_correct"] > 0.995


def test_linear_fallback_without_curvature():
    """A huge inner radius: the rows are straight in the field of view."""
    cell = CouetteCell(shape=(128, 192), center=(96.0, -1e5), inner_radius=1e5 - 10)
    m = make_movie(cell, n_frames=25, v_wall=0.7, rng=np.random.default_rng(5))
    f = locate_frames(m.frames, default_locate_parameters(m.frames[:2], D), progress=False)
    geom, diag = estimate_geometry(f, grain_diameter=D)
    assert geom.kind == "linear", diag
    res = link_flow(f, grain_diameter=D)
    assert res.geometry.kind == "linear"
    assert link_scores(res.tracks, m.truth, D)["fraction_correct"] > 0.99


def test_link_diagnostics_of_plain_links():
    m, _, f = located(0.7)
    d = link_diagnostics(link_plain(f, 0.8 * D), None, None, D)
    assert 0 < d["fraction_linked"] <= 1 and "residual_rms_px" not in d


def test_no_flow_raises_with_hint():
    cell = CouetteCell(shape=(96, 96), center=(48.0, -60.0), inner_radius=60.0)
    m = make_movie(cell, n_frames=6, v_wall=0.0, fluct=0.0, rng=np.random.default_rng(2))
    f = locate_frames(m.frames, default_locate_parameters(m.frames[:2], D), progress=False)
    with pytest.raises(InputDataError, match="--center"):
        link_flow(f, grain_diameter=D)


def test_features_need_trackpy_columns():
    with pytest.raises(InputDataError, match="'frame'"):
        link_flow(pd.DataFrame({"x": [1.0], "y": [2.0]}), grain_diameter=D)


def test_parallel_locate_matches_serial(tmp_path):
    m, lp, f = located(0.3)
    path = write_tiff(tmp_path / "m.tif", m.frames[:8])
    f2 = locate_frames(path, lp, processes=2, chunk=3, progress=False)
    f1 = f[f["frame"] < 8].reset_index(drop=True)
    pd.testing.assert_frame_equal(f1[["frame", "x", "y", "mass"]],
                                  f2[["frame", "x", "y", "mass"]])


def test_track_movie_wrapper(tmp_path):
    m, _, _ = located(0.7)
    path = write_tiff(tmp_path / "m.tif", m.frames[:12])
    res = track_movie(path, D, refine="fit", progress=False)
    assert list(res.tracks.columns[:4]) == ["frame", "particle", "x", "y"]
    assert {"mass", "size", "ecc", "signal", "raw_mass", "ep"} <= set(res.tracks.columns)
    assert res.parameters["locate"]["diameter"] == 9
    assert res.diagnostics["fraction_linked"] > 0.95
    plain = track_movie(path, D, link="plain", refine="fit", progress=False)
    assert plain.link is None and len(plain.tracks) == len(res.tracks)
    with pytest.raises(InvalidParameterError, match="link"):
        track_movie(path, D, link="magic")


def test_unreadable_movie(tmp_path):
    bad = tmp_path / "junk.tif"
    bad.write_bytes(b"this is not a tiff")
    with pytest.raises(InputDataError, match="junk.tif.*multi-page TIFF"):
        open_movie(bad)
    with pytest.raises(InputDataError, match="does not exist"):
        open_movie(tmp_path / "missing.cine")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputDataError, match="no images"):
        open_movie(tmp_path / "empty")
    odd = tmp_path / "movie.xyz"
    odd.write_bytes(b"\0" * 100)
    with pytest.raises(InputDataError, match="movie.xyz"):
        open_movie(odd)


@pytest.mark.parametrize("v_wall", [-0.7, 1.2])
def test_reversed_and_faster_than_a_spacing(v_wall):
    """Clockwise rotation, and a wall row moving 1.2 spacings per frame."""
    m = make_movie(n_frames=20, v_wall=v_wall, rng=np.random.default_rng(3))
    res = track_movie(m.frames, D, refine="fit", progress=False)
    s = link_scores(res.tracks, m.truth, D)
    assert s["fraction_correct"] > 0.995
    assert row_speed(s, m.cell, 0.5)[0] == pytest.approx(v_wall, rel=0.01)


def test_other_formats_go_through_pims(tmp_path):
    from PIL import Image

    frame = (np.random.default_rng(0).random((32, 40)) * 255).astype(np.uint8)
    Image.fromarray(frame).save(tmp_path / "one.png")
    mv = open_movie(tmp_path / "one.png")
    assert mv.kind == "pims" and len(mv) == 1
    np.testing.assert_array_equal(mv[0], frame)


def test_stick_slip_flow():
    """Intermittent wall motion (paper Sec. IV): 4 stuck frames, 4 slipping at 0.9 d/frame."""
    n = 40
    sf = np.where((np.arange(n) // 4) % 2 == 0, 0.0, 2.0)
    m = make_movie(n_frames=n, v_wall=0.45, speed_factor=sf, rng=np.random.default_rng(4))
    res = track_movie(m.frames, D, refine="fit", progress=False)
    assert link_scores(res.tracks, m.truth, D)["fraction_correct"] > 0.995
    sc = res.diagnostics["speed_scale"]  # relative to the slipping flow
    series = np.array(sc["series"])
    assert series.min() < 0.05 and series.max() > 0.95
    np.testing.assert_allclose(series, sf[sc["first_frame"]:] / 2, atol=0.05)
    # steady-flow prediction, i.e. plain trackpy, fails on the slips
    plain = link_plain(locate_frames(m.frames, res.locate, progress=False), 0.8 * D)
    assert link_scores(plain, m.truth, D)["fraction_correct"] < 0.97


def test_pixel_locking_raises_the_trackpy_diameter():
    """A too-small --diameter (11 for 12 px grains -> trackpy 7) locks centroids to pixels."""
    m, _, _ = located(0.3)
    lp = default_locate_parameters(m.frames[:3], 11.0)
    assert lp.diameter == 9 and "pixel locking" in lp.diameter_method
    assert lp.subpixel_mid_fraction > 0.7
    assert default_locate_parameters(m.frames[:3], D).diameter_method.startswith("largest")


@pytest.mark.parametrize("lean", [False, True])
def test_grains_at_rest_fail_as_no_flow_not_as_noise(tmp_path, lean):
    """The noise verdict after a failed flow link (tracking._raise_if_noise) must judge
    whether the features are grains: grains at rest link frame to frame one to one, so
    the flow link's own reason (no detectable flow) comes through, not 'no grain-like
    features'.  (The movie-of-noise tests only check the verdict where it is due.)"""
    m = make_movie(n_frames=8, v_wall=0.0, rng=np.random.default_rng(7))
    kw = {"checkpoint": tmp_path / "ck", "lean": True} if lean else {}
    with pytest.raises(InputDataError, match="no detectable flow") as e:
        track_movie(m.frames, D, progress=False, **kw)
    assert "grain-like" not in str(e.value)
