"""The detection blur of the locator (granshear.measure.locate ``detect_blur``): ring-lit
white beads, whose spots are not brightest at their centre, are found and located
without bias; bright-centred spots keep the locator as it was."""

from dataclasses import asdict

import numpy as np
import pytest
from ring_helpers import bead_frames
from scipy.spatial import cKDTree

from granshear.errors import InputDataError, InvalidParameterError
from granshear.measure.locate import default_locate_parameters, locate_frames

D = 11.0


def _errors(frames, truth, params):
    """Distance of each true centre to its nearest located grain (px) and the share found
    within 0.4 D."""
    f = locate_frames(np.array(frames), params, progress=False)
    d = np.concatenate([cKDTree(f[f.frame == k][["x", "y"]].to_numpy()).query(t)[0]
                        for k, t in enumerate(truth)])
    return d[d < 0.4 * D], float(np.mean(d < 0.4 * D))


@pytest.fixture(scope="module")
def ring_movie():
    return bead_frames(np.random.default_rng(1), ring=0.6)


@pytest.fixture(scope="module")
def blob_movie():
    return bead_frames(np.random.default_rng(2), ring=0.0)


def test_ring_spots_found_and_unbiased(ring_movie):
    frames, truth = ring_movie
    p = default_locate_parameters(frames, D, detect_blur="auto")
    # a blur of about the ring's radius (0.25 D here) is chosen
    assert 0.1 * D <= p.detect_blur <= 0.3 * D
    # the candidate of smallest fitted error, and well below the unblurred one
    assert p.detect_blur_errors[f"{p.detect_blur:.4g}"] == min(p.detect_blur_errors.values())
    assert p.detect_blur_errors[f"{p.detect_blur:.4g}"] < 0.8 * p.detect_blur_errors["0"]
    assert p.detect_blur_errors[f"{p.detect_blur:.4g}"] < 0.2  # px
    err, found = _errors(frames, truth, p)
    assert found == 1.0
    # measured 0.046 px median, 0.08 px p90 (seed 1); trackpy's centroids: 1.17 px
    assert np.median(err) < 0.15
    assert np.percentile(err, 90) < 0.3


def test_ring_spots_without_the_blur_sit_on_the_ring(ring_movie):
    frames, truth = ring_movie
    # trackpy's centroid of the brightest pixel: on the ring, ~1.2 px off
    err, found = _errors(frames, truth, default_locate_parameters(frames, D, refine="none"))
    assert found == 1.0 and np.median(err) > 0.8
    # and the spot measured at those positions is not bright at its centre
    with pytest.raises(InputDataError, match="not bright at its centre"):
        default_locate_parameters(frames, D)  # the default: no blur


def test_ring_spots_occlusion_uses_the_blur(ring_movie):
    frames, truth = ring_movie
    p = default_locate_parameters(frames, D, refine="occlusion", detect_blur="auto")
    assert p.detect_blur > 0 and p.refine == "occlusion"
    err, found = _errors(frames, truth, p)
    assert found == 1.0 and np.median(err) < 0.15


def test_blob_spots_unchanged(blob_movie):
    frames, _ = blob_movie
    p = default_locate_parameters(frames, D, detect_blur="auto")
    assert p.detect_blur == 0.0
    assert set(p.detect_blur_errors) == {"0", "1.65", "2.2", "2.75"}
    q = default_locate_parameters(frames, D)  # the default: no blur
    a, b = asdict(p), asdict(q)
    for k in ("detect_blur_method", "detect_blur_errors"):
        a.pop(k), b.pop(k)
    assert a == b  # every parameter as without the blur
    fa = locate_frames(np.array(frames), p, progress=False)
    fb = locate_frames(np.array(frames), q, progress=False)
    np.testing.assert_array_equal(fa[["x", "y"]].to_numpy(), fb[["x", "y"]].to_numpy())


def test_given_blur_and_bad_blur(blob_movie):
    frames, _ = blob_movie
    p = default_locate_parameters(frames, D, detect_blur=2.0, refine="none")
    assert p.detect_blur == 2.0 and p.detect_blur_method == "given"
    assert p.trackpy_kwargs()["detect_blur"] == 2.0
    q = default_locate_parameters(frames, D, refine="none")
    assert q.detect_blur == 0.0 and q.detect_blur_method == "default"
    assert "detect_blur" not in q.trackpy_kwargs()
    # minmass is measured again on the blurred frame (its masses are in that image's units)
    assert p.minmass != q.minmass
    # a sigma beyond the grain image (1e300 px made scipy's filter fail with an internal
    # error) and a bool are refused too, by name
    for bad in (-1.0, float("nan"), float("inf"), "sometimes", 1e300, D + 0.5, True, [1.0]):
        with pytest.raises(InvalidParameterError, match="detect_blur"):
            default_locate_parameters(frames, D, detect_blur=bad, refine="none")
    assert default_locate_parameters(frames, D, detect_blur=D, refine="none").detect_blur == D


def test_cli_detect_blur_argument():
    import argparse

    from granshear.cli.track import _blur_arg

    assert _blur_arg("auto") == "auto" and _blur_arg("1.5") == 1.5
    with pytest.raises(argparse.ArgumentTypeError, match="'auto' or a sigma"):
        _blur_arg("sometimes")


@pytest.fixture(scope="module")
def small_movie(tmp_path_factory):
    from granshear.measure.synthetic import make_movie, write_tiff

    m = make_movie(n_frames=4, v_wall=0.7, rng=np.random.default_rng(7))
    return write_tiff(tmp_path_factory.mktemp("movie") / "m.tif", m.frames)


@pytest.mark.parametrize("value, word", [("-1", "detect_blur"), ("nan", "detect_blur"),
                                         ("1e300", "detect_blur"),
                                         ("abc", "--detect-blur")])
def test_cli_bad_detect_blur_one_line(small_movie, tmp_path, capsys, value, word):
    from granshear.cli import main

    out = tmp_path / "t.csv"
    rc = main(["track", str(small_movie), "--refine", "fit", "-o", str(out), "--diameter",
               "12", "--no-progress", f"--detect-blur={value}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and not out.exists()
    assert len(err) == 1 and word in err[0] and "Traceback" not in err[0], err


def test_track_movie_passes_the_blur_on(small_movie, monkeypatch):
    # track_movie hands detect_blur to the locator on both paths, and with refine="auto"
    # the blur "auto" chose for fit is the one occlusion's parameters use
    from granshear.measure import tracking

    seen = []
    real = tracking.default_locate_parameters

    def spy(*args, **kw):
        seen.append((kw.get("refine"), kw.get("detect_blur")))
        return real(*args, **kw)

    monkeypatch.setattr(tracking, "default_locate_parameters", spy)
    with pytest.raises(InvalidParameterError, match="detect_blur"):
        tracking.track_movie(small_movie, 12.0, refine="fit", detect_blur=-1.0,
                             progress=False)
    assert seen == [("fit", -1.0)]
    seen.clear()
    tracking.choose_refine_for_movie(small_movie, 12.0, detect_blur="auto")
    assert seen[0] == ("fit", "auto")
    assert [r for r, _ in seen] == ["fit", "occlusion"]
    assert seen[1][1] == 0.0 and not isinstance(seen[1][1], str)


def test_blur_score_locates_each_sample_frame_once(ring_movie, monkeypatch):
    """``detect_blur="auto"`` scores a candidate blur at the positions its template was
    measured at: each sample frame is located once per candidate (was twice), and the
    score is the one of locating again (the same positions, the same template)."""
    from granshear.measure import locate as L
    from granshear.measure.refine import SpotTemplate, refine_positions

    frames = [np.asarray(f) for f in ring_movie[0][:2]]  # two frames: the count is the point
    tp_d, sep, ns, ss, pct = 7, 0.6 * D, 1.0, 11, 64.0
    thr = 0.5 * float(np.median([L._noise_sigma(f) for f in frames]))
    blur = 0.2 * D
    mm, _, _ = L._minmass_and_locking(frames, tp_d, sep, ns, ss, pct, thr, None, D,
                                      blur=blur)
    # the reference: the template located on its own, each frame located again to score
    ref = L._refine_fields("fit", frames, tp_d, sep, mm, ns, ss, pct, thr, D, blur=blur)
    tm = SpotTemplate(ref["refine_step"], tuple(ref["refine_template"]))
    kw = L._sample_kwargs(tp_d, sep, mm, ns, ss, pct, thr, blur)
    errs = []
    for f in frames:
        g = L._locate_one(f, 0, kw)
        errs.append(refine_positions(f, g["x"].to_numpy(), g["y"].to_numpy(), tm,
                                     noise_size=0.0, smoothing_size=ss,
                                     fit_radius=ref["refine_fit_radius"])[3])
    e = np.concatenate(errs)
    expected = float(np.median(e[np.isfinite(e)]))

    calls = []
    orig = L._trackpy_locate
    monkeypatch.setattr(L, "_minmass_and_locking", lambda *a, **k: (mm, "given", 1.0))
    monkeypatch.setattr(L, "_trackpy_locate", lambda *a, **k: calls.append(1) or orig(*a, **k))
    score, mm_used = L._blur_score(frames, blur, tp_d, sep, ns, ss, pct, thr, D)
    assert mm_used == mm
    assert len(calls) == len(frames)  # once per sample frame (before: twice)
    assert score == expected  # bit for bit: the same positions, template and fits
