"""One movie in chunks: our linker vs trackpy's, parallel = serial, resume after SIGKILL."""

import io
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InvalidParameterError
from granshear.io import sidecar_path
from granshear.measure.batch import checkpoint_path
from granshear.measure.chunked import locate_chunked
from granshear.measure.linking import label_tracks, link_pairs, link_table
from granshear.measure.locate import default_locate_parameters
from granshear.measure.progress import progress_bar
from granshear.measure.reading import open_movie
from granshear.measure.synthetic import make_movie, write_tiff
from granshear.measure.tracking import track_movie

D = 12.0


@pytest.fixture(scope="module")
def movie_path(tmp_path_factory):
    m = make_movie(n_frames=30, v_wall=0.7, rng=np.random.default_rng(11))
    return write_tiff(tmp_path_factory.mktemp("chunked") / "m.tif", m.frames)


def _links(tracks):
    """The set of linked steps ((frame, x, y) -> (x, y)): links up to particle labels."""
    t = tracks.sort_values(["particle", "frame"])
    nxt = t.groupby("particle")[["frame", "x", "y"]].shift(-1)
    ok = (nxt["frame"] == t["frame"] + 1).to_numpy()
    return set(zip(t["frame"].to_numpy()[ok], t["x"].to_numpy()[ok], t["y"].to_numpy()[ok],
                   nxt["x"].to_numpy()[ok], nxt["y"].to_numpy()[ok]))


def _trackpy_steps(features, sr):
    import trackpy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = trackpy.link(features, sr, pos_columns=["x", "y"], memory=0)
    return _links(t)


def test_linker_equals_trackpy_on_contested_links():
    """Dense random grains moving 0.3 spacing per frame with a search range of
    0.9 spacing: most grains have several candidates, so the optimisation over
    contested groups decides; it finds trackpy's links (groups stay < 30)."""
    rng = np.random.default_rng(5)
    n, frames = 150, 12
    pos = rng.uniform(0, 100, (n, 2))
    rows = []
    for t in range(frames):
        keep = rng.random(n) > 0.03  # some grains vanish for a frame
        rows.append(pd.DataFrame({"frame": t, "x": pos[keep, 0], "y": pos[keep, 1]}))
        pos = pos + rng.normal(0, 2.0, (n, 2))
    f = pd.concat(rows, ignore_index=True)
    sr = 6.0  # mean spacing ~8
    ours = link_table(f, sr)
    s, d = link_pairs(f["x"], f["y"], f["frame"], sr)
    nd = np.bincount(s, minlength=len(f))
    assert nd.max() == 1 and np.bincount(d, minlength=len(f)).max() == 1  # one-to-one
    x, y = f["x"].to_numpy(), f["y"].to_numpy()
    assert (np.hypot(x[d] - x[s], y[d] - y[s]) < sr).all()
    assert _links(ours) == _trackpy_steps(f, sr)


def test_label_tracks_follows_chains():
    # rows 0,1 | 2,3 | 4,5 in frames 0 | 1 | 2; links 0->3->4 and 1->2, 5 new
    lab = label_tracks(6, np.array([0, 1, 3]), np.array([3, 2, 4]))
    assert lab[0] == lab[3] == lab[4] and lab[1] == lab[2]
    assert len(set(lab)) == 3 and lab[5] not in (lab[0], lab[1])


def test_parallel_chunks_equal_serial(movie_path):
    kw = {"progress": False, "center": (128.0, -24.0), "inner_radius": 80.0, "refine": "fit"}
    serial = track_movie(movie_path, D, **kw)
    par = track_movie(movie_path, D, workers=2, chunk_frames=7, **kw)  # 5 chunks, uneven
    assert par.diagnostics["chunks"]["n_chunks"] == 5
    cols = ["frame", "x", "y", "mass", "ep"]
    pd.testing.assert_frame_equal(
        serial.tracks[cols].sort_values(cols, ignore_index=True),
        par.tracks[cols].sort_values(cols, ignore_index=True))  # the same positions
    links = _links(serial.tracks)
    assert len(links) > 0.9 * len(serial.tracks) * 29 / 30
    assert _links(par.tracks) == links  # the same links, up to labels
    # links across every chunk boundary (frames 6->7, 13->14, ...) are there
    for t in (6, 13, 20, 27):
        assert sum(1 for s in links if s[0] == t) > 0.9 * sum(1 for s in links if s[0] == 0)


def test_parallel_chunks_are_refined(movie_path):
    """Chunks located on worker processes get the same least-squares refinement
    (:mod:`granshear.measure.refine`) as the serial path, not trackpy's centroids."""
    kw = {"progress": False, "center": (128.0, -24.0), "inner_radius": 80.0,
          "chunk_frames": 10}
    fit = track_movie(movie_path, D, workers=2, refine="fit", **kw)
    raw = track_movie(movie_path, D, workers=2, refine="none", **kw)
    assert fit.parameters["locate"]["refine"] == "fit"
    a = fit.tracks.sort_values(["frame", "y", "x"], ignore_index=True)
    b = raw.tracks.sort_values(["frame", "y", "x"], ignore_index=True)
    assert len(a) == len(b)
    shift = np.hypot(a["x"] - b["x"], a["y"] - b["y"])
    assert 0.005 < float(np.median(shift)) < 1.0   # refined, by a fraction of a pixel
    serial = track_movie(movie_path, D, refine="fit", progress=False,
                         center=(128.0, -24.0), inner_radius=80.0)
    cols = ["frame", "x", "y"]
    pd.testing.assert_frame_equal(serial.tracks[cols].sort_values(cols, ignore_index=True),
                                  fit.tracks[cols].sort_values(cols, ignore_index=True))


def test_distributed_cluster_equals_serial(movie_path):
    distributed = pytest.importorskip("distributed")
    kw = {"progress": False, "center": (128.0, -24.0), "inner_radius": 80.0, "refine": "fit"}
    serial = track_movie(movie_path, D, **kw)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        res = track_movie(movie_path, D, scheduler=cluster.scheduler_address,
                          chunk_frames=10, **kw)
    assert _links(res.tracks) == _links(serial.tracks)


def test_checkpoint_refuses_other_parameters(movie_path, tmp_path):
    movie = open_movie(movie_path)
    lp = default_locate_parameters([movie[0], movie[29]], D)
    folder = tmp_path / "ck"
    f, info = locate_chunked(movie, lp, chunk_frames=10, checkpoint=folder, progress=False)
    assert len(list(folder.glob("chunk-*.parquet"))) == 3 and info["chunks_resumed"] == 0
    with pytest.raises(InvalidParameterError, match="--resume"):
        locate_chunked(movie, lp, chunk_frames=10, checkpoint=folder, progress=False)
    g, info = locate_chunked(movie, lp, chunk_frames=10, checkpoint=folder, resume=True,
                             progress=False)
    assert info["chunks_resumed"] == 3
    pd.testing.assert_frame_equal(f, g)
    other = default_locate_parameters([movie[0], movie[29]], D, minmass=2 * lp.minmass)
    with pytest.raises(InvalidParameterError, match="locate"):
        locate_chunked(movie, other, chunk_frames=10, checkpoint=folder, resume=True,
                       progress=False)
    with pytest.raises(InvalidParameterError, match="chunk_frames"):
        locate_chunked(movie, lp, chunk_frames=5, checkpoint=folder, resume=True,
                       progress=False)


def test_resume_after_sigkill_gives_the_uninterrupted_result(movie_path, tmp_path):
    """Kill a ``granshear track`` subprocess with SIGKILL part-way, resume it."""
    ref = tmp_path / "ref.csv"
    args = [str(movie_path), "--diameter", "12", "--refine", "fit", "--no-progress",
            "--chunk-frames", "2"]
    assert main(["track", *args, "-o", str(ref)]) == 0
    assert not checkpoint_path(ref).exists()  # removed after success
    out = tmp_path / "t.csv"
    ckpt = checkpoint_path(out)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "granshear.cli", "track", *args,
                             "-o", str(out)], env=env, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    try:
        while len(list(ckpt.glob("chunk-*.parquet"))) < 3:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() - t0 < 120
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    n_done = len(list(ckpt.glob("chunk-*.parquet")))
    assert proc.returncode == -signal.SIGKILL and 3 <= n_done < 15 and not out.exists()
    # without --resume the checkpoint is not silently overwritten
    assert main(["track", *args, "-o", str(out)]) == 2
    assert main(["track", *args, "-o", str(out), "--resume"]) == 0
    side = json.loads((tmp_path / "t.csv.meta.json").read_text())
    assert side["diagnostics"]["chunks"]["chunks_resumed"] >= n_done
    pd.testing.assert_frame_equal(pd.read_csv(out), pd.read_csv(ref))
    assert not ckpt.exists()


def test_cli_workers_and_parquet(movie_path, tmp_path):
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    common = [str(movie_path), "--diameter", "12", "--refine", "fit", "--no-progress"]
    assert main(["track", *common, "-o", str(a)]) == 0
    assert main(["track", *common, "-o", str(b), "--workers", "2", "--chunk-frames", "8"]) == 0
    ta, tb = pd.read_parquet(a), pd.read_parquet(b)
    assert _links(ta) == _links(tb) and len(ta) == len(tb)
    side = json.loads(sidecar_path(tmp_path / "b.parquet").read_text())
    assert side["parameters"]["workers"] == 2
    assert set(side["diagnostics"]["timing_s"]) >= {"locate", "link", "write"}


def test_progress_lines_when_not_a_terminal():
    s = io.StringIO()  # not a tty
    with progress_bar(100, "locate", "frame", interval=3600, stream=s) as bar:
        for _ in range(100):
            bar.update(1)
    lines = s.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("locate: 100/100 frames (100%)")
    assert "\r" not in s.getvalue()
    s = io.StringIO()
    with progress_bar(5, "link", "frame pair", interval=0, stream=s) as bar:
        for _ in range(5):
            bar.update(1)
    assert len(s.getvalue().splitlines()) == 6  # one per update (interval 0) + the last
    s = io.StringIO()
    with progress_bar(5, "x", "frame", enabled=False, stream=s) as bar:
        bar.update(5)
    assert s.getvalue() == ""


def _workers_of(pid):
    """Child processes of ``pid`` that are pool workers (not a resource tracker)."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    kids = path.read_text().split() if path.exists() else []
    out = []
    for k in kids:
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except OSError:
            continue
        if b"resource_tracker" not in cmd:
            out.append(int(k))
    return out


def test_killed_worker_then_resume(movie_path, tmp_path):
    """SIGKILL one of two local worker processes: the run stops with one line
    naming --resume, keeps its chunks, and --resume finishes it.

    Deterministic: the main process is stopped (SIGSTOP) as soon as its two workers
    exist, so it submits no further chunk; it runs only in 20 ms pulses until the first
    chunk file appears, which bounds the chunks in flight to its window of four, so the
    30-chunk run cannot finish before the kill (the test used to let it run freely and
    kill once two chunks were written, and under load it could finish first).  The
    remaining worker, terminated by its broken pool, must die quietly: it inherited the
    CLI's SIGTERM handler and printed a traceback under the one line (a race this test
    caught under load)."""
    out = tmp_path / "t.parquet"
    ckpt = checkpoint_path(out)
    args = ["track", str(movie_path), "--diameter", "12", "--refine", "fit", "--no-progress",
            "--workers", "2", "--chunk-frames", "1", "-o", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "granshear.cli", *args],
                            stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    stopped = False
    try:
        while len(_workers_of(proc.pid)) < 2:
            assert proc.poll() is None, "the run ended before its workers started"
            assert time.monotonic() - t0 < 120
            time.sleep(0.002)
        os.kill(proc.pid, signal.SIGSTOP)
        stopped = True
        while not any(ckpt.glob("chunk-*.parquet")):
            assert time.monotonic() - t0 < 120
            time.sleep(0.2)  # the workers locate what they were given
            if not any(ckpt.glob("chunk-*.parquet")):  # nothing queued yet: a pulse
                os.kill(proc.pid, signal.SIGCONT)
                time.sleep(0.02)
                os.kill(proc.pid, signal.SIGSTOP)
        done = len(list(ckpt.glob("chunk-*.parquet")))
        assert 1 <= done < 30
        os.kill(_workers_of(proc.pid)[0], signal.SIGKILL)
        os.kill(proc.pid, signal.SIGCONT)
        stopped = False
        err = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            if stopped:
                os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait()
    assert proc.returncode == 2 and "--resume" in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists() and any(ckpt.glob("chunk-*.parquet"))
    assert main([*args, "--resume"]) == 0
    assert not ckpt.exists()
    ref = track_movie(movie_path, D, refine="fit", progress=False).tracks
    assert _links(pd.read_parquet(out)) == _links(ref)


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_lean_tracks_written_chunk_by_chunk_equal_the_full_table(movie_path, tmp_path,
                                                                  suffix):
    """A lean run links chunk file by chunk file and returns no table; written chunk by
    chunk from the chunk files and its per-chunk track files it gives the file of the
    full in-memory table, byte for byte (CSV) or frame-equal (Parquet).  A lean plain
    link holds only frame, particle, x, y, mass, size and the chunk row."""
    from granshear.measure.tracking import read_tracks, write_tracks, write_tracks_chunked

    kw = {"progress": False, "center": (128.0, -24.0), "inner_radius": 80.0, "refine": "fit"}
    full = track_movie(movie_path, D, **kw)
    lean = track_movie(movie_path, D, workers=2, chunk_frames=7, lean=True,
                       checkpoint=tmp_path / "ck", **kw)
    assert lean.tracks is None
    files = lean.diagnostics["chunks"]["files"]
    assert [f[:2] for f in files] == [(0, 7), (7, 14), (14, 21), (21, 28), (28, 30)]
    assert all(Path(f[3]).parent == tmp_path / "ck" / "link" for f in files)
    a, b = tmp_path / f"full{suffix}", tmp_path / f"chunked{suffix}"
    write_tracks(full.tracks, a)
    write_tracks_chunked(None, files, b)
    pd.testing.assert_frame_equal(read_tracks(a), read_tracks(b))
    if suffix == ".csv":
        assert a.read_bytes() == b.read_bytes()
    same = {k: v for k, v in full.diagnostics.items() if k not in ("chunks", "timing_s")}
    assert {k: lean.diagnostics[k] for k in same} == same  # the same numbers, to the bit
    plain = track_movie(movie_path, D, chunk_frames=7, lean=True, link="plain",
                        checkpoint=tmp_path / "ck2", **kw)
    assert list(plain.tracks.columns) == ["frame", "particle", "x", "y", "mass", "size", "_row"]
    assert plain.tracks["_row"].dtype == np.int32
    with pytest.raises(InvalidParameterError, match="checkpoint"):
        locate_chunked(movie_path, full.locate, columns=["x", "y"], progress=False)
