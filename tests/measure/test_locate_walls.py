"""The tracker's self-measurement on a picture that shows the walls' grains
(granshear.measure.locate.default_locate_parameters ``walls``, walls.wall_features).

Synthetic frames: loose grains in an annular gap (sphere-like spots, blurred, on a
dark background with white pixel noise) and, in the second set, the same frames
with a ring of packed static spots on the inner wall's line (spacing 0.8 d, so
their light overlaps), as a camera sees a rough wall's glued grains.  With the cell
geometry given, the spot template and the pixel noise measured on the frames with
the ring equal those of the frames without it (stated tolerances), the ring's
features are the ones marked, and a movie without wall grains gets exactly the
parameters measured without ``walls``.  Without ``walls`` the ring's template is
wider and its noise higher (what the walls did to the tracker, docs/validation.md
Sec. 10 (g)).
"""

import math

import numpy as np
import pytest

from granshear.errors import InvalidParameterError
from granshear.measure.locate import default_locate_parameters
from granshear.measure.walls import wall_features

N, D = 161, 8.0
C, R_IN, GAP = (80.0, 80.0), 24.0, 5.5  # px, px, d


def _spots(x, y, amp=180.0):
    yy, xx = np.mgrid[0:N, 0:N].astype(float)
    img = np.zeros((N, N))
    for px, py in zip(x, y):
        r2 = ((xx - px) ** 2 + (yy - py) ** 2) / (0.5 * D) ** 2
        img += amp * np.sqrt(np.clip(1.0 - r2, 0.0, None))
    return img


def _loose(rng, n=70):
    """Grains between 0.55 d and GAP - 0.55 d from the inner line, >= 1.05 d apart."""
    pts = []
    while len(pts) < n:
        r = R_IN + D * rng.uniform(0.55, GAP - 0.55)
        t = rng.uniform(0, 2 * math.pi)
        p = (C[0] + r * math.cos(t), C[1] + r * math.sin(t))
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) >= 1.05 * D for q in pts):
            pts.append(p)
    return np.array(pts)


def _ring(phase):
    k = int(2 * math.pi * R_IN / (0.8 * D))
    t = phase + 2 * math.pi * np.arange(k) / k
    return np.c_[C[0] + R_IN * np.cos(t), C[1] + R_IN * np.sin(t)]


def _frames(seed=3, ring=True):
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    out = []
    for j in range(3):
        loose = _loose(rng)
        img = _spots(loose[:, 0], loose[:, 1])
        if ring:
            w = _ring(0.1 * j)
            img += _spots(w[:, 0], w[:, 1])
        img = ndimage.gaussian_filter(img, 0.8) + 15.0
        out.append(img + np.random.default_rng(100 + j).normal(0.0, 3.0, img.shape))
    return out


WALLS = {"center": C, "inner_radius": R_IN, "grain_diameter": D, "gap": GAP}


@pytest.fixture(scope="module")
def measured():
    return {(ring, walls): default_locate_parameters(
        _frames(ring=ring), D, walls=WALLS if walls else None)
        for ring in (False, True) for walls in (False, True)}


def test_ring_left_out_of_template_and_noise(measured):
    """With the ring and ``walls``: template within 0.035 of the peak at every knot and
    noise within 3 % of the frames without the ring; the ring's features are marked.
    Without ``walls`` (what the walls did to the tracker) the ring widens the template
    by more than 0.05 and raises the noise estimate by more than 5 %."""
    plain = measured[(False, True)]
    wall = measured[(True, True)]
    t0, t1 = np.array(plain.refine_template), np.array(wall.refine_template)
    assert np.max(np.abs(t1 - t0)) < 0.035
    assert abs(wall.noise_sigma / plain.noise_sigma - 1) < 0.03
    assert abs(wall.threshold / plain.threshold - 1) < 0.03
    # trackpy finds about two of three packed ring spots (48 of 69 here); those are
    # all marked, no loose grain is (test_wall_features_marks_the_ring_only)
    n_ring = 3 * len(_ring(0.0))
    assert 0.5 * n_ring <= wall.wall_features["n_wall"] <= n_ring
    before = measured[(True, False)]
    assert np.max(np.abs(np.array(before.refine_template) - t0)) > 0.05
    assert before.noise_sigma / plain.noise_sigma - 1 > 0.05


def test_no_wall_grains_same_parameters(measured):
    """Frames without wall grains: ``walls`` marks nothing and changes no value."""
    a, b = measured[(False, False)], measured[(False, True)]
    assert b.wall_features["n_wall"] == 0
    assert a.refine_template == b.refine_template
    assert (a.noise_sigma, a.threshold, a.minmass) == (b.noise_sigma, b.threshold, b.minmass)


def test_wall_features_marks_the_ring_only():
    ring = _ring(0.0)
    loose = _loose(np.random.default_rng(1))
    xy = np.r_[ring, loose]
    mask, info = wall_features(xy[:, 0], xy[:, 1], center=C, inner_radius=R_IN,
                               grain_diameter=D, gap=GAP)
    assert mask[:len(ring)].all() and not mask[len(ring):].any()
    assert info["n_wall"] == len(ring) and "profile" not in info["inner"]


@pytest.mark.parametrize("walls, match", [({"center": C}, "inner_radius"),
                                           ([1, 2], "walls must be a dict")])
def test_bad_walls(walls, match):
    with pytest.raises(InvalidParameterError, match=match):
        default_locate_parameters(_frames(ring=False), D, walls=walls)


def test_estimate_template_bad_wall_masks():
    from granshear.measure.refine import estimate_template

    f = _frames(ring=False)[:1]
    pos = [(np.array([40.0, 60.0]), np.array([40.0, 60.0]))]
    with pytest.raises(InvalidParameterError, match="one mask per frame"):
        estimate_template(f, pos, noise_size=0.0, smoothing_size=9, radius=12.0,
                          walls=[None, None])
    with pytest.raises(InvalidParameterError, match="walls: a mask"):
        estimate_template(f, pos, noise_size=0.0, smoothing_size=9, radius=12.0,
                          walls=[np.array([True])])
    with pytest.raises(InvalidParameterError, match="wall_radius"):
        estimate_template(f, pos, noise_size=0.0, smoothing_size=9, radius=12.0,
                          walls=[np.array([True, False])], wall_radius=-1.0)


def test_occlusion_model_bad_wall_pixels():
    from granshear.measure.occlusion import estimate_occlusion_model
    from granshear.measure.refine import SpotTemplate

    f = _frames(ring=False)[:1]
    pos = [(np.array([40.0, 60.0]), np.array([40.0, 60.0]))]
    start = SpotTemplate(0.5, tuple(np.linspace(1.0, 0.0, 13)))
    with pytest.raises(InvalidParameterError, match="wall_pixels"):
        estimate_occlusion_model(f, pos, diameter=D, noise_size=0.0, smoothing_size=9,
                                 fit_radius=4.0, start=start,
                                 wall_pixels=[np.zeros((3, 3), bool)])


class _Captured(Exception):
    pass


def test_auto_refine_passes_the_walls_to_both_locate_parameters(monkeypatch):
    """``--refine auto`` measured both refinements' parameters with the walls' grains in
    (the geometry was not passed on): each call must get the same ``walls``."""
    import granshear.measure.tracking as tracking

    seen = []

    def spy(sample, diameter, **kw):
        seen.append((kw.get("refine"), kw.get("walls")))
        if len(seen) == 2:
            raise _Captured
        return default_locate_parameters(sample, diameter, **kw)

    monkeypatch.setattr(tracking, "default_locate_parameters", spy)
    movie = np.stack(_frames(ring=True)).astype(np.float32)
    with pytest.raises(_Captured):
        tracking.track_movie(movie, D, center=C, inner_radius=R_IN, gap=GAP, refine="auto",
                             progress=False)
    assert [r for r, _ in seen] == ["fit", "occlusion"]
    for _, walls in seen:
        assert walls == {"center": C, "inner_radius": R_IN, "grain_diameter": D, "gap": GAP}


def test_track_cli_gap_in_px_reaches_track_movie_in_d(tmp_path, monkeypatch):
    """``granshear track --gap PX`` is the walls' distance in px; track_movie takes d."""
    import granshear.measure.tracking as tracking
    from granshear.cli import main

    got = {}

    def spy(movie, diameter, **kw):
        got.update(kw)
        raise _Captured

    monkeypatch.setattr(tracking, "track_movie", spy)
    movie = tmp_path / "m.tif"
    import tifffile

    tifffile.imwrite(movie, np.stack(_frames(ring=True)).astype(np.uint8),
                     photometric="minisblack")
    argv = ["track", str(movie), "--diameter", "10", "--grain-diameter", "8",
            "--center", "80", "80", "--inner-radius", "24", "--gap", "44",
            "-o", str(tmp_path / "t.csv"), "--no-progress"]
    main(argv)  # the spy stops it after the call (main turns the exception into a line)
    assert got["gap"] == pytest.approx(44 / 8)
    assert not (tmp_path / "t.csv").exists()
    assert main([*argv[:-4], "--gap", "-3", "-o", str(tmp_path / "u.csv")]) == 2
