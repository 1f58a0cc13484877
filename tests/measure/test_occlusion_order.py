"""The occlusion model's order decision on blurred images of known truth
(granshear.measure.occlusion ``order_test``, docs/validation.md Sec. 10 (q)).

Under blur the first, additive sweep moves a partly hidden pair's centres apart (the
hidden grain towards its crescent's light, its occluder away from it) and, at those
centres, "neither hides the other" has the smallest residual: the default test
(``order_test="fixed"``) leaves the pair unordered or wrongly ordered and the hidden grain
0.3-1.2 px off.  ``order_test="refit"`` decides each order at the pair's own fit under
that order.  (On the blurred rendered movies ``refit`` made the fluctuations worse, so it
is not the default: docs/validation.md Sec. 10 (q).)
"""

import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

from granshear.errors import InvalidParameterError
from granshear.measure.occlusion import refine_occluded

from disc_helpers import camera_template, draw_discs, packed_frame

D = 10.0          # grain image diameter, px
R = 0.5 * D       # occluder radius (the drawn one)
SS = 11           # bandpass long cutoff (odd diameter, as locate derives it)
FIT_R = 3.5       # half trackpy's mask (odd 0.8 D = 7)
STEP = 0.5
SHAPE = (64, 72)
NOISE = 0.02      # pixel noise, in units of a grain's peak


def edge(blur):
    """The linear edge whose variance is the PSF's and the pixel's (Sec. 10 (n))."""
    return float(np.sqrt(1 + 12 * blur ** 2))


def fit(img, x, y, blur, **kw):
    kw = {"order_test": "refit", **kw}
    return refine_occluded(img, x, y, camera_template(R, D, STEP, blur), noise_size=0.0,
                           smoothing_size=SS, fit_radius=FIT_R, occluder_radius=R,
                           edge_width=edge(blur), full=True, **kw)


def front_of(info, i, j):
    """The grain the refinement put in front in pair (i, j), -1 for none."""
    for (p, q), o in zip(info["pairs"], info["order"]):
        if {p, q} == {i, j}:
            return -1 if o == 0 else int(p if o == 1 else q)
    return -1


def pair_draws(blur, sep, rng, n, swap=False, **kw):
    """``n`` noisy images of a back grain (index 0) hidden by a front one (index 1)
    ``sep`` D away in directions 0-330 deg; the starts where a centroid puts them
    (the hidden one 0.5 px towards its crescent, the front one 0.2 px away)."""
    out = []
    for k in range(n):
        th = 2 * np.pi * k / n
        u = np.array([np.cos(th), np.sin(th)])
        c = np.array([36.2, 31.7])
        back, front = c - 0.5 * sep * D * u, c + 0.5 * sep * D * u
        grains = [(*back, 1.0), (*front, 0.9)]
        img = draw_discs(grains[::-1] if swap else grains, R, SHAPE, blur)
        img = img + NOISE * rng.standard_normal(img.shape)
        hidden, occluder = (1, 0) if swap else (0, 1)
        truth = np.array([back, front])
        start = truth.copy()
        start[hidden] -= 0.5 * u * (1 if hidden == 0 else -1)
        start[occluder] += 0.2 * u * (1 if occluder == 1 else -1)
        x, y, *_, info = fit(img, start[:, 0], start[:, 1], blur, **kw)
        out.append((front_of(info, 0, 1), np.hypot(x - truth[:, 0], y - truth[:, 1]),
                    (np.c_[x, y] - truth) @ u))
    return out


@pytest.mark.parametrize("blur", [1.3, 1.6])
def test_blurred_pair_is_ordered_and_the_hidden_grain_unbiased(blur, rng):
    draws = pair_draws(blur, 0.6, rng, 12)
    fronts = np.array([d[0] for d in draws])
    axial = np.array([d[2] for d in draws])     # error along the pair's axis, px
    # measured: the truth's order in 12 of 12 draws at both blurs
    assert np.mean(fronts == 1) >= 10 / 12, fronts
    # the hidden grain's mean error along the axis within 0.15 px (measured -0.04 ..
    # +0.07 px on trackpy's starts, benchmarks/camera_order_synth.py); the old test
    # leaves it 0.3-0.5 px off here, 1.0-1.2 px on trackpy's starts (the test below)
    assert abs(axial[:, 0].mean()) < 0.15, axial[:, 0]
    assert abs(axial[:, 1].mean()) < 0.2, axial[:, 1]


@pytest.mark.parametrize("blur", [1.3, 1.6])
def test_the_old_order_test_leaves_the_blurred_pair_unordered(blur, rng):
    # what the default order test (main's; at the additive sweep's centres) does with the
    # same draws: the truth's order in at most 3 of 12 (measured: 3 of 12 at 1.3 px, most of the
    # others the wrong order; none of 12 at 1.6 px, 11 unordered), and the hidden grain
    # left towards its crescent (-0.33 and -0.50 px along the axis)
    draws = pair_draws(blur, 0.6, rng, 12, order_test="fixed")
    fronts = np.array([d[0] for d in draws])
    axial = np.array([d[2] for d in draws])
    assert np.mean(fronts == 1) <= 3 / 12, fronts
    assert axial[:, 0].mean() < -0.25, axial[:, 0]


def test_blurred_order_follows_the_image_when_the_grains_swap_depth(rng):
    draws = pair_draws(1.3, 0.6, rng, 6, swap=True)
    assert all(d[0] == 0 for d in draws), [d[0] for d in draws]
    assert abs(np.mean([d[2][1] for d in draws])) < 0.15


def _packed(rng, blur, shape=(110, 110)):
    """A packed frame of 64 grains at random depths (disc_helpers.packed_frame)."""
    return packed_frame(rng, R, D, blur, NOISE, shape)


def packed_outcome(rng, blur, n_frames=4, **kw):
    """Pairs closer than 0.8 D: (right, unordered, total), and the centres' RMS error."""
    trackpy = pytest.importorskip("trackpy")
    right = unordered = total = 0
    errs = []
    for _ in range(n_frames):
        img, T = _packed(rng, blur)
        with warnings.catch_warnings():  # trackpy's own pandas deprecations
            warnings.simplefilter("ignore")
            tp = trackpy.locate(img, 7, separation=0.6 * D, noise_size=1.0,
                                smoothing_size=SS, minmass=0, engine="python")
        x, y, *_, info = fit(img, tp.x.to_numpy(), tp.y.to_numpy(), blur, **kw)
        d, i = cKDTree(T).query(np.c_[x, y])
        ok = d < 0.35 * D
        inner = np.all((T[i] > 8) & (T[i] < 102), axis=1)
        errs += list(d[ok & inner])
        for (p, q), o in zip(info["pairs"], info["order"]):
            if not (ok[p] and ok[q]) or i[p] == i[q]:
                continue
            if np.hypot(*(T[i[p]] - T[i[q]])) >= 0.8 * D:
                continue
            total += 1
            truth_front = p if i[p] > i[q] else q   # drawn later: higher
            chosen = -1 if o == 0 else (p if o == 1 else q)
            right += chosen == truth_front
            unordered += chosen == -1
    return right, unordered, total, float(np.sqrt(np.mean(np.square(errs))))


def test_packed_blurred_frames_close_pairs_ordered(rng):
    right, unordered, total, rms = packed_outcome(rng, 1.3)
    # measured on 4 frames, three other seeds: 0.69-0.86 of the pairs closer than 0.8 D
    # the truth's order, none unordered, the centres' RMS error 0.25-0.26 px (main's
    # test: 0.24-0.53 right, 0.35-0.57 unordered, 0.42-0.48 px)
    assert total >= 30
    assert right / total >= 0.6, (right, total)
    assert unordered / total <= 0.1, (unordered, total)
    assert rms < 0.35, rms


def test_sharp_pair_orders_agree():
    img = draw_discs([(30.3, 31.6, 1.0), (30.3 + 0.7 * D, 32.2, 1.0)], R, SHAPE)
    a = fit(img, np.array([30.5, 37.3]), np.array([31.4, 32.4]), 0.0)
    b = fit(img, np.array([30.5, 37.3]), np.array([31.4, 32.4]), 0.0, order_test="fixed")
    assert front_of(a[4], 0, 1) == front_of(b[4], 0, 1) == 1
    assert np.hypot(a[0] - b[0], a[1] - b[1]).max() < 0.02


@pytest.mark.parametrize("kw, word", [({"order_test": "best"}, "order_test"),
                                      ({"order_test": None}, "order_test"),
                                      ({"order_steps": 0}, "order_steps"),
                                      ({"order_steps": -1}, "order_steps"),
                                      ({"order_steps": 2.5}, "order_steps"),
                                      ({"order_steps": float("nan")}, "order_steps"),
                                      ({"order_steps": float("inf")}, "order_steps"),
                                      ({"order_steps": "abc"}, "order_steps"),
                                      ({"order_steps": True}, "order_steps"),
                                      ({"n_iter": 1.5}, "n_iter"),
                                      ({"n_iter": "abc"}, "n_iter")])
def test_bad_order_options_name_the_argument(kw, word):
    img = draw_discs([(30.3, 31.6, 1.0)], R, SHAPE)
    with pytest.raises(InvalidParameterError, match=word):
        fit(img, np.array([30.3]), np.array([31.6]), 0.0, **kw)


def test_one_pass_kernel_equals_the_general_pair_fit(rng):
    # the default's kernel (three orders in one pass) against the general one with one
    # predicted step: the same sums to rounding, on a blurred packed frame's pairs
    from granshear.measure import _occlusion_kernels as k
    from granshear.measure.occlusion import _csr

    img, T = _packed(rng, 1.3)
    x, y = T[:, 0] + rng.normal(0, 0.3, len(T)), T[:, 1] + rng.normal(0, 0.3, len(T))
    a = rng.uniform(0.7, 1.0, len(T))
    tm = camera_template(R, D, STEP, 1.3)
    vals = np.append(np.asarray(tm.values), 0.0)
    pairs = cKDTree(np.c_[x, y]).query_pairs(2 * R, output_type="ndarray").astype(np.int64)
    ptr, idx = _csr(len(T), pairs[::2, 0], pairs[::2, 1])   # some pairs ordered already
    ny, nx = img.shape
    Rg = np.full(len(T), R)   # the kernels but pair_refit_ss take each grain's radius
    E = img.ravel() - k.render(x, y, a, STEP, vals, ny, nx, ptr, idx, Rg, 4.6)
    args = (E, x, y, a, STEP, vals, ny, nx, ptr, idx, R, 4.6, pairs[:, 0].copy(),
            pairs[:, 1].copy())
    one = k.pair_quadratic_ss(*args[:10], Rg, *args[11:], 1.0)
    gen = k.pair_refit_ss(*args, 1, 1.0, True)
    assert len(pairs) > 50
    np.testing.assert_allclose(one, gen, rtol=1e-9, atol=1e-12)
    # the predicted fit is never worse than the pair as it stands (no step, no
    # background): the damped Gauss-Newton step lowers the quadratic model
    now = k.pair_refit_ss(*args, 0, 1.0, True)
    assert np.all(one <= now + 1e-12)
    assert np.mean(one < 0.99 * now) > 0.5


def test_refit_dispatch_passes_steps_and_max_shift(monkeypatch):
    # which pair fit each setting runs, with which steps and step limit (the tests above
    # give the same orders for 1 and 3 steps, so only the dispatch tells them apart)
    from granshear.measure import _occlusion_kernels as k

    calls = []

    def spy(name, f):
        def wrapped(*args):
            calls.append((name, args[14:]))  # after E .. pj
            return f(*args)
        return wrapped

    monkeypatch.setattr(k, "pair_quadratic_ss", spy("quadratic", k.pair_quadratic_ss))
    monkeypatch.setattr(k, "pair_refit_ss", spy("general", k.pair_refit_ss))
    img = draw_discs([(30.3, 31.6, 1.0), (30.3 + 0.6 * D, 32.2, 0.9)], R, SHAPE, 1.3)
    x0, y0 = np.array([30.0, 36.6]), np.array([31.5, 32.3])
    fit(img, x0, y0, 1.3, max_shift=0.7)
    assert calls and {c for c in calls} == {("quadratic", (0.7,))}
    calls.clear()
    fit(img, x0, y0, 1.3, max_shift=0.7, order_steps=3)
    assert calls and {c for c in calls} == {("general", (3, 0.7, True))}
    calls.clear()
    fit(img, x0, y0, 1.3, order_test="fixed")
    assert calls == []
