"""The occluder's edge on a blurred camera (granshear.measure.occlusion's edge width,
docs/validation.md Sec. 10 (n)): a blurred image's occluder edge is the grain's outline
blurred by the camera, a ramp about (1 + 12 sigma^2)^1/2 px wide, wider than the
self-measurement's grid ends (0.3 D); a grid to 0.5 D with the parabola's vertex was
measured and not adopted by its rule (benchmarks/camera_edge_rule.py)."""

import numpy as np
import pytest

from granshear.measure.occlusion import refine_occluded

from disc_helpers import camera_template, draw_discs

D = 10.0          # grain image diameter, px
R = 0.5 * D
SS = 11           # bandpass long cutoff (odd diameter, as locate derives it)
FIT_R = 3.5       # half trackpy's mask (odd 0.8 D = 7)
STEP = 0.5
BLUR = 1.3        # Gaussian PSF, px
SHAPE = (64, 72)
N_DRAWS = 60
#: the edge widths (fractions of D) of the measurement of Sec. 10 (n)
GRID = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5)


def draw(grains):
    """Hard-edged lit discs drawn back to front on sub-pixels, blurred, averaged."""
    return draw_discs(grains, R, SHAPE, BLUR)


def template():
    """The raw spot of an isolated grain as the blurred camera sees it."""
    return camera_template(R, D, STEP, BLUR)


def fit(img, truth, tm, w):
    return refine_occluded(img, truth[:, 0] + 0.2, truth[:, 1] - 0.2, tm, noise_size=0.0,
                           smoothing_size=SS, fit_radius=FIT_R, occluder_radius=R,
                           edge_width=w, full=True)


def vertex(ws, ss):
    """The vertex of the parabola through the smallest residual and its neighbours."""
    k = int(np.argmin(ss))
    if k in (0, len(ws) - 1):
        return ws[k]
    c2, c1, _ = np.polyfit(ws[k - 1:k + 2], ss[k - 1:k + 2], 2)
    return float(-c1 / (2 * c2)) if c2 > 0 else ws[k]


@pytest.mark.parametrize("sep", [0.7, 0.75])
def test_blurred_hidden_grain_unbiased_with_the_edge_the_residual_chooses(sep, rng):
    tm = template()
    grains = [(24.3, 31.6, 1.0), (24.3 + sep * D, 31.6 + 0.6, 1.0)]    # back, front
    truth = np.array([g[:2] for g in grains])
    clean = draw(grains)
    # the edge width the pair's own residual chooses (over the grid to 0.5 D, the
    # vertex between its points), on its clean image
    ss = [float((fit(clean, truth, tm, f * D)[4]["residual"][8:-8, 8:-8] ** 2).sum())
          for f in GRID]
    w = vertex(GRID, ss) * D
    # measured 4.3-4.45 px (the PSF-matched ramp: 4.6 px); the old grid stopped at 3 px
    assert w > 0.35 * D, w
    xs = []
    for _ in range(N_DRAWS):
        x, y = fit(clean + 0.03 * rng.standard_normal(clean.shape), truth, tm, w)[:2]
        xs.append([x[0], y[0]])
    xs = np.array(xs)
    bias = np.hypot(*(xs.mean(axis=0) - truth[0]))
    sc = np.sqrt(0.5 * xs.var(axis=0, ddof=1).sum())
    # the hidden grain within 3 standard errors of its mean (+0.03 px for the
    # template's sampling); with the old grid's 3 px edge it is 0.13-0.15 px off
    # (measured, 40 draws), with a 1 px edge 0.4-0.6 px (test_spot_error.py)
    assert bias < 3 * sc / np.sqrt(N_DRAWS) + 0.03, (bias, sc)


def test_old_grid_edge_leaves_the_blurred_hidden_grain_biased(rng):
    # the same pair with the old grid's last point (0.3 D), where the blurred movies'
    # choice sat: the test above can fail.  Over noise draws (the clean image alone is
    # 0.24 px off with the default order test, but 0.07 px with order_test="refit",
    # Sec. 10 (q): part of the clean image's bias is the order decision's)
    tm = template()
    grains = [(24.3, 31.6, 1.0), (24.3 + 0.7 * D, 31.6 + 0.6, 1.0)]
    truth = np.array([g[:2] for g in grains])
    clean = draw(grains)
    xs = []
    for _ in range(30):
        x, y = fit(clean + 0.03 * rng.standard_normal(clean.shape), truth, tm, 0.3 * D)[:2]
        xs.append([x[0], y[0]])
    # measured 0.16 px (0.08 with the edge of the test above; with "refit" 0.11 and 0.05),
    # scatter 0.07-0.08 px
    assert np.hypot(*(np.mean(xs, axis=0) - truth[0])) > 0.08
