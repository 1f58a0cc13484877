"""``granshear track`` / ``track-batch`` end to end, and bounded memory."""

import hashlib
import json
import tracemalloc
import weakref

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import OutputExistsError
from granshear.io import sidecar_path
from granshear.measure.batch import outputs_for, track_many, track_to_file
from granshear.measure.reading import Movie
from granshear.measure.synthetic import (
    CouetteCell, make_movie, render_frames, simulate_grains, write_tiff,
)
from granshear.measure.tracking import read_tracks, track_movie

D = 12.0
TRACKPY_COLUMNS = ["frame", "particle", "x", "y", "mass", "size", "ecc", "signal",
                   "raw_mass", "ep"]


@pytest.fixture
def rng():
    return np.random.default_rng(20011307)


@pytest.fixture(scope="module")
def movie_path(tmp_path_factory):
    m = make_movie(n_frames=12, v_wall=0.7, rng=np.random.default_rng(7))
    return write_tiff(tmp_path_factory.mktemp("movie") / "m.tif", m.frames)


def _digest(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_track_cli_csv(movie_path, tmp_path, capsys):
    before = _digest(movie_path)
    out = tmp_path / "tracks.csv"
    rc = main(["track", str(movie_path), "--refine", "fit", "-o", str(out), "--diameter", "12",
               "--no-progress"])
    assert rc == 0
    assert _digest(movie_path) == before  # input untouched
    t = pd.read_csv(out)
    assert list(t.columns[:10]) == TRACKPY_COLUMNS
    assert t["frame"].nunique() == 12 and not t.duplicated(["frame", "particle"]).any()
    side = json.loads(sidecar_path(out).read_text())
    assert side["command"] == "track"
    p, d = side["parameters"], side["diagnostics"]
    assert p["diameter"] == 12 and p["locate"]["diameter"] == 9 and p["link"] == "flow"
    assert {"trackpy", "numpy", "granshear"} <= set(side["versions"])
    for key in ("fraction_linked", "fraction_steps_over_half_spacing", "residual_rms_px",
                "history", "geometry", "flow"):
        assert key in d
    assert d["geometry"]["source"]["center"] == "estimated"
    assert "v_d_per_frame" in d["history"][0]["flow_used"]
    assert capsys.readouterr().out == ""  # nothing on stdout


def test_track_cli_parquet_with_geometry(movie_path, tmp_path):
    out = tmp_path / "tracks.parquet"
    rc = main(["track", str(movie_path), "--refine", "fit", "-o", str(out), "--diameter", "12",
               "--no-progress",
               "--center", "128", "-24", "--inner-radius", "80", "--grain-diameter", "12"])
    assert rc == 0
    t = read_tracks(out)
    assert list(t.columns[:4]) == ["frame", "particle", "x", "y"]
    side = json.loads(sidecar_path(out).read_text())
    assert side["diagnostics"]["geometry"]["center"] == [128.0, -24.0]
    assert side["diagnostics"]["geometry"]["source"]["center"] == "given"


def test_no_overwrite_without_force(movie_path, tmp_path, capsys):
    out = tmp_path / "t.csv"
    out.write_text("keep me\n")
    rc = main(["track", str(movie_path), "-o", str(out), "--diameter", "12", "--no-progress"])
    assert rc == 2 and out.read_text() == "keep me\n"
    assert "--force" in capsys.readouterr().err
    rc = main(["track", str(movie_path), "--refine", "fit", "-o", str(out), "--diameter", "12",
               "--no-progress",
               "--force"])
    assert rc == 0 and out.read_text().startswith("frame,particle")
    with pytest.raises(OutputExistsError):
        track_to_file(movie_path, out, diameter=D, progress=False)


def test_unreadable_movie_cli(tmp_path, capsys):
    bad = tmp_path / "broken.tif"
    bad.write_bytes(b"\x00garbage")
    rc = main(["track", str(bad), "-o", str(tmp_path / "t.csv"), "--diameter", "12"])
    err = capsys.readouterr().err
    assert rc == 2 and "broken.tif" in err and "multi-page TIFF" in err
    assert not (tmp_path / "t.csv").exists()
    rc = main(["track", str(tmp_path / "nope"), "-o", str(tmp_path / "t.csv"),
               "--diameter", "12"])
    assert rc == 2 and "does not exist" in capsys.readouterr().err


def test_bad_extension_and_missing_diameter(movie_path, tmp_path, capsys):
    rc = main(["track", str(movie_path), "-o", str(tmp_path / "t.xlsx"), "--diameter", "12"])
    assert rc == 2 and ".csv" in capsys.readouterr().err
    assert main(["track", str(movie_path), "-o", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--diameter" in err[0] and "--help" in err[0]


def test_outlier_rule_options(movie_path, tmp_path, capsys):
    """A bad threshold is one line naming the option before any work; the rule's setting
    and the fraction of links it refused are in the sidecar."""
    out = tmp_path / "t.csv"
    rc = main(["track", str(movie_path), "-o", str(out), "--diameter", "12", "--no-progress",
               "--outlier-threshold", "0", "4"])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and not out.exists()
    assert "--outlier-threshold" in err and len(err.splitlines()) == 1
    for extra, want in (([], [8.0, 4.0]), (["--keep-outlier-links"], None)):
        assert main(["track", str(movie_path), "--refine", "fit", "-o", str(out), "--diameter",
                     "12",
                     "--no-progress", "--force", *extra]) == 0
        side = json.loads(sidecar_path(out).read_text())
        assert side["parameters"]["outlier_threshold"] == want
        frac = side["diagnostics"]["fraction_refused"]
        assert (frac == 0.0) if want is None else (0.0 <= frac < 0.01)


def test_track_batch_cli(movie_path, tmp_path):
    other = tmp_path / "second.tif"
    other.write_bytes(movie_path.read_bytes())
    out = tmp_path / "out"
    out.mkdir()
    rc = main(["track-batch", "--refine", "fit", str(movie_path), str(other), "--out-dir",
               str(out),
               "--diameter", "12", "--scheduler", "synchronous", "--format", "csv",
               "--no-progress"])
    assert rc == 0
    a, b = pd.read_csv(out / "m.tracks.csv"), pd.read_csv(out / "second.tracks.csv")
    pd.testing.assert_frame_equal(a, b)
    assert sidecar_path(out / "m.tracks.csv").exists()


def test_track_many_reports_failures(movie_path, tmp_path):
    bad = tmp_path / "bad.tif"
    bad.write_bytes(b"nope")
    movies = [movie_path, bad]
    res = track_many(movies, outputs_for(movies, tmp_path), refine="fit", diameter=D,
                     scheduler="threads", workers=2, progress=False)
    assert res[0]["ok"] and not res[1]["ok"] and "bad.tif" in res[1]["error"]


def test_track_many_on_distributed_cluster(movie_path, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        res = track_many([movie_path], [tmp_path / "t.parquet"], refine="fit", diameter=D,
                         scheduler=cluster.scheduler_address)
    assert res[0]["ok"] and (tmp_path / "t.parquet").exists()


def _counting_movie(n_frames, rng):
    """A movie rendered on demand that counts how many of its frames are alive at once."""
    cell = CouetteCell()
    truth, _ = simulate_grains(cell, n_frames=n_frames, v_wall=0.5, rng=rng)
    by_frame = dict(tuple(truth.groupby("frame")))
    alive = {"now": 0, "max": 0}

    def read(i):
        g = by_frame[i].assign(frame=0)
        frame = next(render_frames(g, cell, n_frames=1, rng=np.random.default_rng(i)))
        alive["now"] += 1
        alive["max"] = max(alive["max"], alive["now"])
        weakref.finalize(frame, lambda: alive.__setitem__("now", alive["now"] - 1))
        return frame

    return Movie(None, "array", n_frames, read), alive


def test_frames_stream_never_all_held(rng):
    movie, alive = _counting_movie(60, rng)
    res = track_movie(movie, D, refine="fit", progress=False)
    assert res.tracks["frame"].nunique() == 60
    assert alive["max"] <= 4  # 3 sample frames for the defaults + the one being located


def _traced_peak(fn):
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_far_below_movie_size(tmp_path, rng):
    """Tracking a streamed TIFF: the tracemalloc peak is a fraction of the movie
    and grows with its length only by the feature table.

    The annulus is 3 rows wide (few grains, so the feature table is small and
    the test quick); each frame is 256 x 256 uint16 = 131 kB.  trackpy's
    per-frame working arrays cost a constant ~3 MB (measured).
    """
    cell = CouetteCell(gap=3)
    paths, sizes = {}, {}
    for n in (10, 160):
        truth, _ = simulate_grains(cell, n_frames=n, v_wall=0.5, rng=rng)
        paths[n] = write_tiff(tmp_path / f"m{n}.tif",
                              render_frames(truth, cell, dtype="uint16", rng=rng))
        sizes[n] = n * 256 * 256 * 2
    kw = {"progress": False, "center": cell.center, "inner_radius": 80.0, "refine": "fit"}
    track_movie(paths[10], D, **kw)  # warm up: imports and caches are not the point
    _, p_short = _traced_peak(lambda: track_movie(paths[10], D, **kw))
    res, p_long = _traced_peak(lambda: track_movie(paths[160], D, **kw))
    assert res.tracks["frame"].nunique() == 160
    print(f"tracemalloc peak {p_short / 1e6:.2f} MB (10 frames) and {p_long / 1e6:.2f} MB "
          f"(160 frames, movie {sizes[160] / 1e6:.1f} MB)")
    # the touching-grain refinement adds a one-off ~6 MB (its spot template is measured
    # by least squares on the sample frames, and each frame's model image), whatever the
    # length of the movie: the bound is on the streaming, so it holds that cost apart
    from granshear.measure.locate import default_locate_parameters
    from granshear.measure.reading import open_movie

    m = open_movie(paths[10])
    sample = [m[i] for i in (0, 5, 9)]
    _, p_refine = _traced_peak(lambda: default_locate_parameters(sample, D))
    _, p_plain = _traced_peak(lambda: default_locate_parameters(sample, D, refine="none"))
    m.close()
    assert p_long < 0.25 * sizes[160] + (p_refine - p_plain)
    assert p_refine - p_plain < 8e6
    # what grows is the feature table (a few copies while sorting and linking,
    # measured ~300 B per grain and frame, i.e. ~0.15 of a frame here), not frames
    assert p_long - p_short < 0.25 * (sizes[160] - sizes[10])
