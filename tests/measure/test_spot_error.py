"""The static error of a fitted centre (granshear.measure.spot_error) against the scatter
of many noise draws of the same spots, whose truth is known."""

import numpy as np
import pytest
from scipy import ndimage

from granshear.errors import InvalidParameterError
from granshear.measure.occlusion import filtered_profile, refine_occluded
from granshear.measure.spot_error import occluded_spot_errors, residual_correlation, spot_errors

from disc_helpers import camera_template, draw_discs

D = 12.0          # grain image diameter, px
R = 0.5 * D       # grain (and occluder) radius, px
SS = 13           # bandpass long cutoff
FIT_R = 4.5       # fit disc
STEP = 0.5
SHAPE = (64, 72)
N_DRAWS = 160     # noise draws per case: the scatter's relative standard error is
SE = 1 / np.sqrt(4 * N_DRAWS)   # 1 / sqrt(4 N) (x and y pooled, a standard deviation)


def draw(grains, blur):
    return draw_discs(grains, R, SHAPE, blur)


def template(blur):
    return camera_template(R, D, STEP, blur)


LONE = [(36.4, 32.7, 1.0)]
TOUCH = [(24.3, 31.6, 1.0), (24.3 + D, 31.6 + 0.4, 1.0)]                 # one plane
HIDDEN = [(24.3, 31.6, 1.0), (24.3 + 0.7 * D, 31.6 + 0.6, 1.0)]          # back, front


def scatter_and_errors(grains, blur, noise, rng):
    """Scatter of the fitted centres over the draws, the rms reported error of the
    ``frame`` and ``sandwich`` models (the same fits), and the centres' bias."""
    clean = draw(grains, blur)
    tm = template(blur)
    pv = np.append(filtered_profile(tm, noise_size=0.0, smoothing_size=SS).values, 0.0)
    truth = np.array([g[:2] for g in grains])
    xs, es, ss = [], [], []
    for _ in range(N_DRAWS):
        img = clean + 0.03 * rng.standard_normal(clean.shape) if noise == "white" \
            else rng.poisson(clean * 400) / 400.0
        x, y, _, e, info = refine_occluded(img, truth[:, 0] + 0.2, truth[:, 1] - 0.2, tm,
                                           noise_size=0.0, smoothing_size=SS,
                                           fit_radius=FIT_R, occluder_radius=R,
                                           edge_width=1.0, full=True)
        xs.append(np.c_[x, y])
        es.append(e)
        ss.append(occluded_spot_errors(info["residual"].ravel(), info["x"], info["y"],
                                       info["a"], FIT_R, *SHAPE, STEP, pv, info["ptr"],
                                       info["idx"], R, 1.0, "sandwich"))
    xs = np.array(xs)
    sc = np.sqrt(0.5 * (xs[:, :, 0].var(axis=0, ddof=1) + xs[:, :, 1].var(axis=0, ddof=1)))
    rms = [np.sqrt((np.array(q) ** 2).mean(axis=0)) for q in (es, ss)]
    return sc, rms[0], rms[1], np.hypot(*(xs.mean(axis=0) - truth).T)


CASES = [("lone", LONE, 0.0, "white"), ("lone", LONE, 0.0, "poisson"),
         ("touch", TOUCH, 0.0, "white"), ("touch", TOUCH, 0.0, "poisson"),
         ("hidden", HIDDEN, 0.0, "white"), ("lone", LONE, 1.3, "white"),
         ("touch", TOUCH, 1.3, "white"), ("touch", TOUCH, 1.3, "poisson")]


@pytest.fixture(scope="module")
def measured():
    rng = np.random.default_rng(20261216)
    old = np.seterr(all="raise", under="ignore")
    try:
        return [scatter_and_errors(g, b, n, rng) for _, g, b, n in CASES]
    finally:
        np.seterr(**old)


@pytest.mark.parametrize("k", range(len(CASES) - 1),
                         ids=[f"{c[0]}-{c[2]}-{c[3]}" for c in CASES[:-1]])
def test_sandwich_error_matches_the_scatter(measured, k):
    sc, _, ep, bias = measured[k]
    # fits unbiased to 0.06 px (a touching pair's template, sampled from the pixel-
    # averaged spot, leaves 0.04-0.05 px), so the scatter is what there is to estimate ...
    assert np.all(bias < 3 * sc / np.sqrt(N_DRAWS) + 0.06), bias
    # ... and the reported error within 3 standard errors of the scatter, plus 5 % for
    # the estimate's own bias (measured 0.88-1.16 over these cases with 150 draws)
    ratio = ep / sc
    assert np.all(np.abs(ratio - 1) < 3 * SE + 0.05), ratio


def test_sandwich_is_short_under_blur_with_poisson_noise(measured):
    # measured 0.80-0.95 of the scatter: Poisson noise is largest on the bright core
    # of a spot, which one variance per frame does not follow (sharp: 0.96-0.97; a
    # per-pixel Poisson weight is not modelled)
    sc, _, ep, _ = measured[-1]
    ratio = ep / sc
    assert np.all((ratio > 0.7) & (ratio < 1.0)), ratio


def test_pooled_over_the_cases_sandwich_right_frame_too_large(measured):
    # pooled over 13 grains x cases the standard error of the mean log ratio is ~1 %:
    # the sandwich is right within 5 %, the classic s^2 (J^T J)^-1 with one variance per
    # frame reports 1.09-1.28 of the scatter (measured), 8 % or more too large
    lr_s = np.concatenate([np.log(m[2] / m[0]) for m in measured])
    lr_f = np.concatenate([np.log(m[1] / m[0]) for m in measured])
    assert abs(lr_s.mean()) < 0.05, lr_s
    assert lr_f.mean() > 0.08, lr_f


def test_partly_hidden_grain_under_blur_is_a_model_error(rng):
    # the occluder's edge is modelled sharp (width 1 px) on a blurred image: the hidden
    # grain's centre comes out biased by several times its scatter, which no error model
    # of the noise can report (docs/validation.md Sec. 10 (m))
    sc, _, _, bias = scatter_and_errors(HIDDEN, 1.3, "white", rng)
    assert bias[0] > 3 * sc[0]


def test_residual_correlation_of_white_and_smooth_noise(rng):
    white = rng.standard_normal((200, 200))
    mask = np.ones_like(white, dtype=bool)
    rho = residual_correlation(white, mask, 2)
    assert rho.shape == (5, 5) and rho[2, 2] == 1.0
    off = np.delete(rho.ravel(), 12)
    assert np.all(np.abs(off) < 4 / 200)        # ~1 / sqrt(N pixels) each
    s = 1.5
    smooth = ndimage.gaussian_filter(rng.standard_normal((400, 400)), s)
    rho = residual_correlation(smooth, np.ones_like(smooth, dtype=bool), 3)
    expect = np.exp(-(np.arange(-3, 4)[None, :] ** 2 + np.arange(-3, 4)[:, None] ** 2)
                    / (4 * s * s))
    np.testing.assert_allclose(rho, expect, atol=0.03)
    # only pairs inside the mask count
    half = np.zeros_like(mask)
    half[:, :100] = True
    r2 = residual_correlation(np.where(half, white, 1e6), half, 1)
    assert np.all(np.abs(np.delete(r2.ravel(), 4)) < 0.05)


def test_spot_errors_models_agree_for_white_noise_and_exact_geometry(rng):
    # two spots of 40 pixels, Jacobian random, residual white: with rho = delta the
    # sandwich is the classic formula; "local" uses each spot's own variance
    n, P = 2, 40
    J = rng.standard_normal((n, P, 3))
    res = np.stack([0.1 * rng.standard_normal(P), 0.3 * rng.standard_normal(P)])
    off = np.stack([np.c_[np.arange(P) % 7, np.arange(P) // 7]] * n).astype(np.int64)
    count = np.full(n, P)
    delta = np.zeros((3, 3))
    delta[1, 1] = 1.0
    a = spot_errors(count, off, J, res, model="frame")
    b = spot_errors(count, off, J, res, model="sandwich", rho=delta)
    np.testing.assert_allclose(a, b, rtol=1e-12)
    c = spot_errors(count, off, J, res, model="local")
    s2 = (res ** 2).sum(axis=1) / (P - 3)
    C = np.linalg.inv(np.einsum("npu,npv->nuv", J, J))
    np.testing.assert_allclose(c, np.sqrt(s2 * 0.5 * (C[:, 0, 0] + C[:, 1, 1])), rtol=1e-12)
    # a positive correlation between neighbouring pixels (x lags) raises the error
    corr = delta.copy()
    corr[1, 0] = corr[1, 2] = 0.5
    J[:, :, 0] = 1.0 + 0.1 * rng.standard_normal((n, P))  # a smooth x derivative
    assert np.all(spot_errors(count, off, J, res, model="sandwich", rho=corr)
                  > spot_errors(count, off, J, res, model="frame"))


def test_bad_input_names_the_argument():
    with pytest.raises(InvalidParameterError, match="model"):
        spot_errors(np.array([5]), np.zeros((1, 5, 2), int), np.ones((1, 5, 3)),
                    np.ones((1, 5)), model="robust")
    with pytest.raises(InvalidParameterError, match="rho"):
        spot_errors(np.array([5]), np.zeros((1, 5, 2), int), np.ones((1, 5, 3)),
                    np.ones((1, 5)), model="sandwich")
    with pytest.raises(InvalidParameterError, match="max_lag"):
        residual_correlation(np.zeros((4, 4)), np.ones((4, 4), bool), -1)
    with pytest.raises(InvalidParameterError, match="error_model"):
        refine_occluded(np.zeros((20, 20)), [10.0], [10.0], template(0.0), noise_size=0.0,
                        smoothing_size=SS, fit_radius=FIT_R, occluder_radius=R,
                        edge_width=1.0, error_model="robust")


def test_refine_positions_passes_the_error_model(rng):
    from granshear.measure.refine import refine_positions

    img = draw(TOUCH, 0.0) + 0.03 * rng.standard_normal(SHAPE)
    x0, y0 = np.array([g[0] for g in TOUCH]), np.array([g[1] for g in TOUCH])
    kw = {"noise_size": 0.0, "smoothing_size": SS, "fit_radius": FIT_R}
    occ = {"occluder_radius": R, "edge_width": 1.0}
    a = refine_positions(img, x0, y0, template(0.0), method="occlusion", error_model="local",
                         **kw, **occ)
    b = refine_occluded(img, x0, y0, template(0.0), error_model="local", **kw, **occ)
    c = refine_occluded(img, x0, y0, template(0.0), **kw, **occ)
    np.testing.assert_array_equal(a[3], b[3])
    np.testing.assert_array_equal(a[0], c[0])      # the centres do not depend on it
    assert not np.array_equal(b[3], c[3])
    with pytest.raises(InvalidParameterError, match="error_model"):
        refine_positions(img, x0, y0, template(0.0), method="fit", error_model="local", **kw)
