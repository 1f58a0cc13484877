"""The occlusion model's self-measurement in bounded memory (tracemalloc, not timing).

``estimate_occlusion_model`` held every knot's filtered image of every pixel of its
sample frames (the raw profile's design matrix: 16-61 knots x 8 B per pixel, twice) and
every frame's residual image: 330-630 B per pixel measured, ~1.4 GB projected for three
1200^2 frames (BENCHMARKS.md).  The normal equations are now summed tile by tile; these
tests fail if its memory again grows with the frame's area faster than one frame's
refinement does.
"""

import tracemalloc

import numpy as np
import pytest

import granshear.measure.occlusion as occ
from granshear.measure.refine import SpotTemplate

D = 12.0
R = 0.5 * D
SS = 13
STEP = 0.5
K = int(0.75 * D / STEP) + 1


def _spot(r):
    return np.where(r < R, 0.25 + 0.75 * np.sqrt(np.clip(1 - (r / R) ** 2, 0, None)), 0.0)


def _packed(rng, shape):
    """Touching rows of lit grains in random depth order over ``shape`` px, drawn back
    to front on 2 x 2 sub-pixels (hard discs hiding each other), weak noise."""
    ny, nx = shape
    grains = [(8 + c * 0.95 * D + (r % 2) * 0.45 * D + rng.uniform(-0.3, 0.3),
               8 + r * 0.85 * D + rng.uniform(-0.3, 0.3), rng.uniform(0.8, 1.0))
              for r in range(int((ny - 8) / (0.85 * D)))
              for c in range(int((nx - 8) / (0.95 * D)))]
    grains = [grains[i] for i in rng.permutation(len(grains))]
    sub = (np.arange(2) + 0.5) / 2 - 0.5
    ys, xs = (np.arange(ny)[:, None] + sub).ravel(), (np.arange(nx)[:, None] + sub).ravel()
    img = np.full((ys.size, xs.size), 0.05)
    h = int(2 * R) + 2  # sub-pixels of a grain's box
    for x, y, a in grains:
        j, i = int(2 * y), int(2 * x)
        box = (slice(max(j - h, 0), j + h), slice(max(i - h, 0), i + h))
        r = np.hypot(xs[box[1]][None, :] - x, ys[box[0]][:, None] - y)
        img[box] = np.where(r < R, a * _spot(r), img[box])
    img = img.reshape(ny, 2, nx, 2).mean(axis=(1, 3)) + 0.01 * rng.standard_normal((ny, nx))
    return img, np.array(grains)


def _state(g):
    n = len(g)
    return {"x": g[:, 0].copy(), "y": g[:, 1].copy(), "a": g[:, 2].copy(),
            "ptr": np.zeros(n + 1, dtype=np.int64), "idx": np.empty(0, dtype=np.int64)}


def _peak(fn):
    fn()  # numba's kernels and scipy loaded before the measurement
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("noise_size", [0.0, 1.0])
def test_tiled_normal_equations_are_the_whole_frames(rng, noise_size):
    """Tiles of 16 px with the bandpass's reach about them give the whole frame's
    least-squares profile to rounding (1e-10), with and without the noise blur and with
    pixels banned; a window cut short of the filter's reach would not."""
    f, g = _packed(rng, (120, 110))
    ban = np.zeros(f.shape, bool)
    ban[:, :40] = True
    kw = {"step": STEP, "K": K, "noise_size": noise_size, "smoothing_size": SS, "R": R,
          "w": 1.0}
    for banned in (None, [ban]):
        whole = occ._measure_raw_profile([f], [_state(g)], banned=banned,
                                         tile_entries=10 ** 9, **kw)
        tiled = occ._measure_raw_profile([f], [_state(g)], banned=banned,
                                         tile_entries=K * 16 ** 2, **kw)
        np.testing.assert_allclose(tiled.values, whole.values, rtol=0, atol=1e-10)


def test_raw_profile_memory_does_not_grow_with_the_frame(rng):
    """Four times the area, the same peak (within 1.25 x; measured +1.5 %: the grains'
    coordinates; before: 4 x, the design matrix of every pixel)."""
    kw = {"step": STEP, "K": K, "noise_size": 0.0, "smoothing_size": SS, "R": R, "w": 1.0,
          "tile_entries": K * 48 ** 2}
    peaks = []
    for shape in ((192, 192), (384, 384)):
        f, g = _packed(rng, shape)
        peaks.append(_peak(lambda f=f, g=g: occ._measure_raw_profile([f], [_state(g)], **kw)))
    assert peaks[1] < 1.25 * peaks[0], peaks


def test_self_measurement_grows_no_faster_than_one_frames_refinement(rng, monkeypatch):
    """The whole self-measurement's traced peak per added pixel is at most that of one
    ``refine_occluded`` (which locating every frame costs anyway), plus 16 B/px (two
    images); before it was about 8 x 2 x K = 304 B/px more."""
    monkeypatch.setattr(occ, "TILE_ENTRIES", K * 48 ** 2)
    cone = SpotTemplate(STEP, tuple(np.clip(1.0 - STEP * np.arange(K) / R, 0.0, None)))
    kw = {"noise_size": 0.0, "smoothing_size": SS, "fit_radius": 4.5}
    est, ref, area = [], [], []
    for shape in ((96, 96), (192, 192)):
        f, g = _packed(rng, shape)
        pos = [(g[:, 0] + 0.2, g[:, 1] - 0.2)]
        est.append(_peak(lambda f=f, pos=pos: occ.estimate_occlusion_model(
            [f], pos, diameter=D, start=cone, n_iter=1, **kw)))
        ref.append(_peak(lambda f=f, pos=pos: occ.refine_occluded(
            f, *pos[0], cone, occluder_radius=R, edge_width=1.0, full=True, **kw)))
        area.append(f.size)
    da = area[1] - area[0]
    slope_est, slope_ref = (est[1] - est[0]) / da, (ref[1] - ref[0]) / da
    assert slope_est <= slope_ref + 16.0, (slope_est, slope_ref, est, ref)
