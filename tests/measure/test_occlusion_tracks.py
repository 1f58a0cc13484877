"""The occlusion model's order decided once per pair of tracks
(granshear.measure.occlusion_tracks, docs/validation.md Sec. 10 (u)).

Grains at fixed depths jitter between the frames of a blurred packed synthetic movie;
each frame's own order test flips the same two grains' order from frame to frame, and
each flip moves the hidden grain: step noise.  The order summed along the tracks is one
per pair, and the camera's steps come out closer to the true ones.
"""

import warnings

import numpy as np
import pandas as pd
import pytest
from disc_helpers import camera_template, draw_discs, raw_spot
from scipy import ndimage
from scipy.spatial import cKDTree

from granshear.errors import InvalidParameterError
from granshear.measure.occlusion import refine_occluded
from granshear.measure.occlusion_tracks import refine_along_tracks

D = 10.0          # grain image diameter, px
SS = 11           # bandpass long cutoff
FIT_R = 3.5
STEP = 0.5
NOISE = 0.02
SHAPE = (110, 110)


def _draw(grains, blur, sub=4):
    """Discs ``(x, y, a, R)`` back to front, each with its own radius (draw_discs' camera)."""
    ny, nx = SHAPE
    g = (np.arange(sub) + 0.5) / sub - 0.5
    Y, X = np.meshgrid((np.arange(ny)[:, None] + g).ravel(),
                       (np.arange(nx)[:, None] + g).ravel(), indexing="ij")
    img = np.full(Y.shape, 0.05)
    for x, y, a, R in grains:
        r = np.hypot(X - x, Y - y)
        img = np.where(r < R, a * raw_spot(r, R), img)
    if blur:
        img = ndimage.gaussian_filter(img, blur * sub)
    return img.reshape(ny, sub, nx, sub).mean(axis=(1, 3))


def _movie(rng, blur, n_frames, poly=0.1):
    """Packed grains at fixed random depths (later drawn = higher), jittered 0.2 px per
    frame; trackpy's starts matched to the truth (particle = the grain's index)."""
    trackpy = pytest.importorskip("trackpy")
    grains = []
    for row in range(8):
        for col in range(8):
            x = 8 + col * 0.95 * D + (row % 2) * 0.45 * D + rng.uniform(-0.3, 0.3)
            y = 8 + row * 0.85 * D + rng.uniform(-0.3, 0.3)
            if rng.uniform() < 0.35:
                x += rng.uniform(-0.35, -0.15) * D
            grains.append([x, y, rng.uniform(0.8, 1.0),
                           0.5 * D * (1 + poly * rng.uniform(-1, 1))])
    G = np.array(grains)[rng.permutation(len(grains))]
    frames, truth, rows = [], [], []
    for f in range(n_frames):
        Gf = G.copy()
        Gf[:, :2] += rng.normal(0, 0.2, (len(G), 2))
        img = _draw(Gf, blur) + NOISE * rng.standard_normal(SHAPE)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tp = trackpy.locate(img, 7, separation=0.6 * D, noise_size=1.0,
                                smoothing_size=SS, minmass=0, engine="python")
        d, i = cKDTree(Gf[:, :2]).query(tp[["x", "y"]].to_numpy())
        ok = d < 0.35 * D
        tp = tp[ok].assign(particle=i[ok], frame=f).drop_duplicates("particle")
        rows.append(tp[["frame", "particle", "x", "y"]].assign(ep=np.nan))
        frames.append(img)
        truth.append(Gf)
    return frames, truth, pd.concat(rows, ignore_index=True)


def _model(blur, R=0.5 * D):
    return {"template": camera_template(0.5 * D, D, STEP, blur), "noise_size": 0.0,
            "smoothing_size": SS, "fit_radius": FIT_R, "occluder_radius": R,
            "edge_width": float(np.sqrt(1 + 12 * blur ** 2))}


def _main(frames, tracks, kw):
    """Main's pipeline: each frame refined on its own from trackpy's starts."""
    out = tracks.copy()
    for f in np.unique(out.frame):
        m = out.frame == f
        x, y, _, _ = refine_occluded(frames[f], out.x[m].to_numpy(), out.y[m].to_numpy(), **kw)
        out.loc[m, "x"], out.loc[m, "y"] = x, y
    return out


def _step_noise(tr, truth):
    """Mean squared (camera step - true step), px^2, of the grains off the frame's edge."""
    T = np.array([truth[f][p] for f, p in zip(tr.frame, tr.particle)])
    t = tr.assign(ex=tr.x.to_numpy() - T[:, 0], ey=tr.y.to_numpy() - T[:, 1],
                  inner=np.all((T[:, :2] > 8) & (T[:, :2] < 102), axis=1))
    t = t.sort_values(["particle", "frame"])
    g = t.groupby("particle")
    d2 = g.ex.diff() ** 2 + g.ey.diff() ** 2
    return float(np.nanmean(d2[t.inner]))


@pytest.fixture(scope="module")
def blurred_movie():
    rng = np.random.default_rng(2)
    frames, truth, tracks = _movie(rng, 1.3, 6)
    kw = _model(1.3)
    base = _main(frames, tracks, kw)
    return frames, truth, base, kw, refine_along_tracks(frames, base, kw, evidence="fixed",
                                                        radii=False)


def test_orders_along_tracks_lower_the_step_noise(blurred_movie):
    _, truth, base, _, res = blurred_movie
    main, control, along = (_step_noise(t, truth) for t in (base, res.per_frame, res.tracks))
    # measured (6 frames, D = 10 px, blur 1.3 px, seed 2): main 0.288, the control (each
    # frame's own order from the same starts) 0.196, along the tracks 0.104 px^2; on 8
    # frames and other seeds 0.09-0.29 -> 0.05-0.14 (docs/validation.md Sec. 10 (u))
    assert along < 0.8 * control, (main, control, along)
    assert along < 0.8 * main, (main, control, along)


def test_each_frame_flips_and_the_decision_is_the_summed_argmin(blurred_movie):
    frames, _, base, kw, res = blurred_movie
    p = res.pairs
    # the per-frame test changes its mind between consecutive frames for many pairs
    # (measured 0.32 of the consecutive close frames here, 64 pairs flipping)
    assert res.diagnostics["flip_rate"] > 0.1
    assert (p.flips > 0).sum() >= 10
    np.testing.assert_array_equal(p.order, np.argmin(p[["ss0", "ss1", "ss2"]].to_numpy(), 1))
    # and the second pass used that one order in every frame: re-run one frame with the
    # decided orders imposed and read its orders back
    f = 3
    rows = res.tracks[res.tracks.frame == f]
    pid = base[base.frame == f].particle.to_numpy()
    start = base[base.frame == f]
    key = p.set_index(["particle_a", "particle_b"]).order
    pos = {q: k for k, q in enumerate(pid)}
    sel = p[p.particle_a.isin(pos) & p.particle_b.isin(pos)]
    ii = np.array([pos[q] for q in sel.particle_a])
    jj = np.array([pos[q] for q in sel.particle_b])
    *_, info = refine_occluded(frames[f], start.x.to_numpy(), start.y.to_numpy(), full=True,
                               pair_orders=(ii, jj, sel.order.to_numpy()), **kw)
    for (i, j), o in zip(info["pairs"], info["order"]):
        a, b = pid[i], pid[j]
        want = key.get((min(a, b), max(a, b)))
        if want is not None:
            assert o == (want if a < b or want == 0 else 3 - want)
    assert len(rows) == len(start)


def test_one_frame_alone_keeps_its_own_orders(blurred_movie):
    # with one frame the summed decision is that frame's own last-sweep order
    frames, _, base, kw, _ = blurred_movie
    res = refine_along_tracks(frames, base[base.frame == 0], kw, evidence="fixed",
                              radii=False)
    assert len(res.pairs) > 20
    assert res.pairs.frames.eq(1).all() and res.pairs.flips.eq(0).all()
    *_, info = refine_occluded(frames[0], base[base.frame == 0].x.to_numpy(),
                               base[base.frame == 0].y.to_numpy(), full=True, **kw)
    pid = base[base.frame == 0].particle.to_numpy()
    key = res.pairs.set_index(["particle_a", "particle_b"]).order
    for (i, j), o in zip(info["pairs"], info["order"]):
        a, b = pid[i], pid[j]
        want = key[(min(a, b), max(a, b))]
        assert o == (want if a < b or want == 0 else 3 - want)


def test_own_occluder_radius_moves_the_hidden_grain_to_the_truth():
    # a sharp pair whose front grain is larger (6 px) than the movie's radius (5 px):
    # with its own radius the hidden grain is found where it is (measured 0.04 px off,
    # 0.35 px with the movie's radius, which shows it pixels that the front grain covers)
    R0, Rf = 0.5 * D, 6.0
    back, front = np.array([30.3, 31.6]), np.array([30.3 + 7.0, 32.2])
    img = _draw([(*back, 1.0, R0), (*front, 0.9, Rf)], 0.0)
    kw = _model(0.0)
    start = np.array([back, front]) + [[-0.3, 0.0], [0.2, 0.0]]
    one = refine_occluded(img, start[:, 0], start[:, 1], pair_orders=([1], [0], [1]), **kw)
    own = refine_occluded(img, start[:, 0], start[:, 1], pair_orders=([1], [0], [1]),
                          occluder_radii=[R0, Rf], **kw)
    err_one = np.hypot(one[0][0] - back[0], one[1][0] - back[1])
    err_own = np.hypot(own[0][0] - back[0], own[1][0] - back[1])
    assert err_own < 0.1, err_own
    assert err_one > 2 * err_own, (err_one, err_own)


def test_one_radius_for_all_is_the_movie_radius():
    img = draw_discs([(30.3, 31.6, 1.0), (37.3, 32.2, 0.9)], 0.5 * D, SHAPE)
    kw = _model(0.0)
    a = refine_occluded(img, np.array([30.0, 37.5]), np.array([31.6, 32.2]), **kw)
    b = refine_occluded(img, np.array([30.0, 37.5]), np.array([31.6, 32.2]),
                        occluder_radii=[0.5 * D, 0.5 * D], **kw)
    np.testing.assert_allclose(np.r_[a[0], a[1]], np.r_[b[0], b[1]], atol=1e-12)


@pytest.mark.parametrize("kw, word", [({"occluder_radii": [5.0]}, "occluder_radii"),
                                      ({"occluder_radii": [5.0, -1.0]}, "occluder_radii"),
                                      ({"occluder_radii": [5.0, 5.0],
                                        "error_model": "local"}, "occluder_radii"),
                                      ({"pair_orders": ([0], [0], [1])}, "pair_orders"),
                                      ({"pair_orders": ([0], [5], [1])}, "pair_orders"),
                                      ({"pair_orders": ([0], [1], [3])}, "pair_orders"),
                                      ({"pair_orders": 7}, "pair_orders")])
def test_bad_radii_and_orders_name_the_argument(kw, word):
    img = draw_discs([(30.3, 31.6, 1.0), (37.3, 32.2, 0.9)], 0.5 * D, SHAPE)
    with pytest.raises(InvalidParameterError, match=word):
        refine_occluded(img, np.array([30.0, 37.5]), np.array([31.6, 32.2]),
                        **(_model(0.0) | kw))


def test_bad_along_tracks_input_names_the_argument(blurred_movie):
    frames, _, base, kw, _ = blurred_movie
    with pytest.raises(InvalidParameterError, match="evidence"):
        refine_along_tracks(frames, base, kw, evidence="best")
    with pytest.raises(InvalidParameterError, match="tracks"):
        refine_along_tracks(frames, base.drop(columns="particle"), kw)
    with pytest.raises(InvalidParameterError, match="frames"):
        refine_along_tracks(frames[:2], base, kw)
    with pytest.raises(InvalidParameterError, match="locate"):
        refine_along_tracks(frames, base, {"method": "fit"})
    with pytest.raises(InvalidParameterError, match="min_radius_frames"):
        refine_along_tracks(frames, base, kw, min_radius_frames=0)


@pytest.mark.parametrize("kw", [{"refine": "fit"}, {"refine": "none"},
                                {"refine": "occlusion", "lean": True}])
def test_track_movie_refuses_the_order_along_tracks_without_occlusion(kw):
    from granshear.measure.tracking import track_movie

    with pytest.raises(InvalidParameterError, match="order_along_tracks"):
        track_movie(np.zeros((3, 40, 40)), 8.0, progress=False, order_along_tracks=True,
                    **kw)


def test_track_cli_runs_the_second_pass_and_records_it(blurred_movie, tmp_path):
    """``granshear track --refine occlusion --order-along-tracks`` end to end on a movie
    file: the same rows as without the flag, the positions of the second pass (moved), the
    option and its diagnostics in the sidecar; with ``--refine fit`` it is refused."""
    import json

    import tifffile

    from granshear.cli import main

    frames = blurred_movie[0]
    movie = tmp_path / "m.tif"
    lo, hi = min(f.min() for f in frames), max(f.max() for f in frames)
    tifffile.imwrite(movie, np.stack([np.round(4000 * (f - lo) / (hi - lo)).astype(np.uint16)
                                      for f in frames]))
    common = ["track", str(movie), "--diameter", str(D), "--center", "55", "55",
              "--inner-radius", "3", "--refine", "occlusion"]
    assert main([*common, "-o", str(tmp_path / "plain.csv")]) == 0
    assert main([*common, "--order-along-tracks", "-o", str(tmp_path / "along.csv")]) == 0
    plain, along = (pd.read_csv(tmp_path / n).sort_values(["frame", "x"], kind="stable")
                    for n in ("plain.csv", "along.csv"))
    assert len(plain) == len(along) > 100
    side = json.loads((tmp_path / "along.csv.meta.json").read_text())
    assert side["parameters"]["order_along_tracks"] is True
    assert "order_along_tracks" in side["diagnostics"]
    side0 = json.loads((tmp_path / "plain.csv.meta.json").read_text())
    assert side0["parameters"]["order_along_tracks"] is False
    key = ["frame", "particle"]
    m = plain.merge(along, on=key, suffixes=("_0", "_1"))
    shift = np.hypot(m.x_0 - m.x_1, m.y_0 - m.y_1)
    assert len(m) == len(plain) and shift.max() > 0.01  # the second pass moved grains
    assert main([*common[:-1], "fit", "--order-along-tracks", "-o",
                 str(tmp_path / "fit.csv")]) == 2
    assert not (tmp_path / "fit.csv").exists()


def test_auto_choosing_fit_does_not_claim_the_order_along_tracks(blurred_movie, monkeypatch,
                                                                 caplog):
    """With ``refine="auto"`` choosing fit there is no occlusion order to decide: the
    tracks must say it was not applied (they had recorded True), and a warning says why."""
    from types import SimpleNamespace

    from granshear.measure import tracking

    frames = np.stack(blurred_movie[0])

    def choose_fit(movie, diameter, **kw):
        lp = tracking.default_locate_parameters(tracking.sample_frames(movie), diameter,
                                                refine="fit")
        return SimpleNamespace(locate={"fit": lp}, choice="fit", as_dict=lambda: {},
                               choice_result=SimpleNamespace(summary=lambda: "fit"))

    monkeypatch.setattr(tracking, "choose_refine_for_movie", choose_fit)
    with caplog.at_level("WARNING", logger="granshear.measure.tracking"):
        res = tracking.track_movie(frames, D, center=(55, 55), inner_radius=3, refine="auto",
                                   order_along_tracks=True, progress=False)
    assert res.parameters["refine_used"] == "fit"
    assert res.parameters["order_along_tracks"] is False
    assert "order_along_tracks" not in res.diagnostics
    assert any("not applied" in r.getMessage() for r in caplog.records)
