"""The occlusion-aware refinement (granshear.measure.occlusion) on images of known truth."""

import numpy as np
import pytest

from granshear.errors import InvalidParameterError
from granshear.measure.occlusion import filtered_profile, refine_occluded
from granshear.measure.refine import SpotTemplate, refine_positions

from disc_helpers import draw_discs, raw_spot

D = 12.0          # grain image diameter, px
R = 0.5 * D       # occluder radius
SS = 13           # bandpass long cutoff (odd diameter, as locate derives it)
FIT_R = 4.5       # fit disc: half trackpy's mask (odd 0.8 D = 9)
STEP = 0.5


def frame(grains, shape=(64, 72), sub=4, noise=0.0, rng=None):
    """Grains ``(x, y, amplitude)`` drawn back to front on ``sub`` x ``sub`` sub-pixels
    (a hard-edged disc; each later grain hides the earlier ones), averaged to pixels."""
    img = draw_discs(grains, R, shape, sub=sub)
    if noise:
        img = img + noise * rng.standard_normal(img.shape)
    return img


def template():
    r = STEP * np.arange(int(0.75 * D / STEP) + 1)
    v = raw_spot(r, R)
    return SpotTemplate(STEP, tuple(v / v[0]))


def old_fit(img, x, y):
    t = template()
    p = filtered_profile(t, noise_size=0.0, smoothing_size=SS)
    p = SpotTemplate(STEP, tuple(np.asarray(p.values) / p.values[0]))
    return refine_positions(img, x, y, p, noise_size=0.0, smoothing_size=SS, fit_radius=FIT_R,
                            method="fit", extra_spots=False, engine="numpy")


def new_fit(img, x, y, **kw):
    return refine_occluded(img, x, y, template(), noise_size=0.0, smoothing_size=SS,
                           fit_radius=FIT_R, occluder_radius=R, edge_width=1.0, **kw)


# a back grain partly hidden by the front one 0.7 D away, and an isolated grain
BACK, FRONT, LONE = (30.3, 31.6, 1.0), (30.3 + 0.7 * D, 31.6 + 0.6, 1.0), (12.4, 12.7, 1.0)


def test_partly_hidden_grain_is_located_where_the_old_fit_is_biased():
    img = frame([BACK, FRONT, LONE])
    truth = np.array([BACK[:2], FRONT[:2], LONE[:2]])
    start = truth + np.array([[0.6, -0.4], [-0.5, 0.3], [0.4, 0.4]])
    xo, yo = old_fit(img, start[:, 0], start[:, 1])[:2]
    xn, yn, _, _, info = new_fit(img, start[:, 0], start[:, 1], full=True)
    err_old = np.hypot(xo - truth[:, 0], yo - truth[:, 1])
    err_new = np.hypot(xn - truth[:, 0], yn - truth[:, 1])
    # the old fit puts the hidden grain where its crescent's light is (0.27 px off)
    assert err_old[0] > 0.2
    # the occlusion model finds it within 0.1 px, and the others within 0.1 px
    assert np.all(err_new < 0.1), err_new
    # the order is decided by the data: the front grain (index 1) hides the back one
    pairs, order = info["pairs"], info["order"]
    k = [i for i, p in enumerate(pairs) if set(p) == {0, 1}]
    assert len(k) == 1
    front = pairs[k[0], 0] if order[k[0]] == 1 else pairs[k[0], 1] if order[k[0]] == 2 else -1
    assert front == 1


def test_order_follows_the_image_when_the_grains_swap_depth():
    img = frame([FRONT, BACK, LONE])  # now BACK is drawn last: it is in front
    xn, yn, _, _, info = new_fit(img, np.array([BACK[0], FRONT[0], LONE[0]]),
                                 np.array([BACK[1], FRONT[1], LONE[1]]), full=True)
    pairs, order = info["pairs"], info["order"]
    k = [i for i, p in enumerate(pairs) if set(p) == {0, 1}][0]
    front = pairs[k, 0] if order[k] == 1 else pairs[k, 1] if order[k] == 2 else -1
    assert front == 0
    assert np.hypot(xn[1] - FRONT[0], yn[1] - FRONT[1]) < 0.1


def test_touching_grains_in_one_plane_hide_nothing():
    a, b = (30.2, 31.4, 1.0), (30.2 + D + 0.3, 31.4, 1.0)  # just apart: no pair
    img = frame([a, b])
    xn, yn, _, _, info = new_fit(img, np.array([a[0], b[0]]), np.array([a[1], b[1]]),
                                 full=True)
    assert np.all(info["order"] == 0)
    assert np.hypot(xn - [a[0], b[0]], yn - [a[1], b[1]]).max() < 0.1


def test_noise_does_not_bias_the_hidden_grain(rng):
    errs = []
    for _ in range(6):
        img = frame([BACK, FRONT, LONE], noise=0.02, rng=rng)
        xn = new_fit(img, np.array([BACK[0], FRONT[0], LONE[0]]),
                     np.array([BACK[1], FRONT[1], LONE[1]]))[0]
        errs.append(xn[0] - BACK[0])
    # along the pair's axis (x): mean error within 0.1 px over six noise draws
    assert abs(np.mean(errs)) < 0.1


@pytest.mark.parametrize("kw, word", [({"occluder_radius": -1.0}, "occluder_radius"),
                                      ({"edge_width": -0.5}, "edge_width"),
                                      ({"fit_radius": 0.0}, "fit_radius"),
                                      ({"n_iter": 0}, "n_iter")])
def test_bad_parameters_name_the_argument(kw, word):
    args = {"noise_size": 0.0, "smoothing_size": SS, "fit_radius": FIT_R,
            "occluder_radius": R, "edge_width": 1.0, **kw}
    with pytest.raises(InvalidParameterError, match=word):
        refine_occluded(frame([LONE]), np.array([12.0]), np.array([12.0]), template(), **args)


def test_refine_positions_needs_the_occluding_disc():
    with pytest.raises(InvalidParameterError, match="occluder_radius"):
        refine_positions(frame([LONE]), np.array([12.0]), np.array([12.0]), template(),
                         noise_size=0.0, smoothing_size=SS, fit_radius=FIT_R,
                         method="occlusion")


def test_no_grains_and_bad_frame():
    x, y, a, e = new_fit(frame([LONE]), np.empty(0), np.empty(0))
    assert x.size == y.size == a.size == e.size == 0
    with pytest.raises(InvalidParameterError, match="frame"):
        new_fit(np.zeros(10), np.array([1.0]), np.array([1.0]))


def _packed_frames(rng, n_frames=3, shape=(96, 96)):
    """Rows of grains 0.95 D apart (touching), every third one half a diameter lower
    and overlapped by the next one (drawn first, so it is hidden)."""
    out, truths = [], []
    for _ in range(n_frames):
        grains = []
        for row in range(7):
            for col in range(7):
                x = 8 + col * 0.95 * D + (row % 2) * 0.45 * D + rng.uniform(-0.3, 0.3)
                y = 8 + row * 0.85 * D + rng.uniform(-0.3, 0.3)
                grains.append((x, y, rng.uniform(0.8, 1.0)))
        order = rng.permutation(len(grains))  # random depths: later is higher
        grains = [grains[i] for i in order]
        out.append(frame(grains, shape=shape, noise=0.01, rng=rng))
        truths.append(np.array([g[:2] for g in grains]))
    return out, truths


def test_locate_parameters_measure_the_occluding_disc(rng):
    from granshear.measure.locate import default_locate_parameters, locate_frames

    frames, _ = _packed_frames(rng)
    lp = default_locate_parameters(frames, D, refine="occlusion")
    # the least squares pick the drawn radius (6 px) from the grid 0.9-1.3 x D/2
    assert lp.refine == "occlusion"
    assert lp.refine_occluder_radius == pytest.approx(R, abs=0.1 * R + 1e-9)
    assert 0 <= lp.refine_edge_width <= 0.3 * D
    kw = lp.refine_kwargs()
    assert kw["method"] == "occlusion" and kw["occluder_radius"] == lp.refine_occluder_radius
    f = locate_frames(np.stack(frames), lp, progress=False)
    assert set(f.frame) == {0, 1, 2} and np.isfinite(f.ep).all()


def test_track_cli_refine_occlusion(tmp_path, rng):
    import json

    import pandas as pd

    from granshear.cli import main
    from granshear.io import sidecar_path
    from granshear.measure.synthetic import write_tiff

    frames, _ = _packed_frames(rng, n_frames=4)
    movie = write_tiff(tmp_path / "m.tif", [np.clip(f * 200, 0, 255).astype(np.uint8)
                                             for f in frames])
    out = tmp_path / "t.csv"
    assert main(["track", str(movie), "-o", str(out), "--diameter", str(D),
                 "--refine", "occlusion", "--no-progress"]) == 0
    t = pd.read_csv(out)
    assert t.frame.nunique() == 4 and len(t) > 100
    loc = json.loads(sidecar_path(out).read_text())["parameters"]["locate"]
    assert loc["refine"] == "occlusion" and loc["refine_occluder_radius"] > 0
