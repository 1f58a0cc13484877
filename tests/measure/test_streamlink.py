"""Linking over a stream of frame windows: exact accumulation, window independence, memory."""

import tracemalloc

import numpy as np
import pandas as pd
import pytest

from granshear.measure.streamlink import (
    ChunkFileSource,
    ChunkTrackSink,
    TableSink,
    TableSource,
    link_stream,
    seq_add,
    stream_quantile,
)
from granshear.measure.synthetic import CouetteCell, simulate_grain_chunks

D = 12.0


def _features(n_frames, rng, chunk_frames=None):
    """Located-like features of a steady flow: ground truth + 0.05 px noise, with the
    spot columns; one table, or chunks of ``chunk_frames`` frames."""
    cell = CouetteCell(shape=(160, 200), center=(100.0, -30.0), inner_radius=70.0)
    parts = []
    for truth in simulate_grain_chunks(cell, n_frames=n_frames, chunk_frames=chunk_frames
                                       or n_frames, v_wall=0.7, rng=rng):
        n = len(truth)
        parts.append(pd.DataFrame({
            "x": truth["x"].to_numpy() + 0.05 * rng.standard_normal(n),
            "y": truth["y"].to_numpy() + 0.05 * rng.standard_normal(n),
            "mass": 500 * truth["brightness"].to_numpy() * (1 + 0.02 * rng.standard_normal(n)),
            "size": 2.5 + 0.01 * rng.standard_normal(n),
            "frame": truth["frame"].to_numpy(np.int64)}))
    return parts if chunk_frames else parts[0]


@pytest.mark.parametrize("cap,bins", [(1 << 21, 4096), (40, 8), (7, 2)])
def test_stream_quantile_equals_numpy(rng, cap, bins):
    """The exact quantile of numpy's default method, also when the values must be
    found by histogram refinement over replays (small cap), with ties."""
    for n in (1, 2, 5, 97, 1000):
        v = rng.normal(size=n)
        if n > 5:
            v[: n // 3] = np.round(v[: n // 3], 1)  # ties
        cuts = np.sort(rng.integers(0, n + 1, size=4))
        parts = np.split(v, cuts)
        for q in (0.0, 0.001, 0.3, 0.5, 0.99, 1.0):
            got = stream_quantile(lambda p=parts: iter(p), q, cap=cap, bins=bins)
            assert got == np.quantile(v, q), (n, q)


def test_stream_quantile_takes_numpy_branch_at_gamma_one_half(rng):
    """At a virtual index k + 1/2 numpy interpolates as ``b - (b - a)/2``, which differs
    from ``a + (b - a)/2`` in the last bit when ``b - a`` rounds (values of unlike sign and
    size); the replayed stream (cap below n) must take the same branch."""
    found = 0
    for _ in range(200):
        a, b = np.sort(rng.normal(size=2) * 10.0 ** rng.integers(-3, 3, size=2))
        if a + (b - a) * 0.5 == b - (b - a) * 0.5:
            continue
        found += 1
        v = np.array([b, a, b + abs(b), a - abs(a)])  # median between a and b
        for cap in (1, 3):
            got = stream_quantile(lambda v=v: iter([v[:1], v[1:]]), 0.5, cap=cap, bins=2)
            assert got == np.quantile(v, 0.5), (a, b, cap)
    assert found >= 20  # the test probes the branch, not only exact midpoints


def test_seq_add_is_one_bincount(rng):
    idx = rng.integers(0, 5, size=1000)
    w = rng.normal(size=1000) * 10.0 ** rng.integers(-8, 8, size=1000)
    acc = np.zeros(5)
    for a, b in ((0, 10), (10, 11), (11, 600), (600, 1000)):
        acc = seq_add(acc, idx[a:b], w[a:b])
    assert np.array_equal(acc, np.bincount(idx, weights=w, minlength=5))
    per_window = sum(np.bincount(idx[a:b], weights=w[a:b], minlength=5)
                     for a, b in ((0, 10), (10, 11), (11, 600), (600, 1000)))
    assert not np.array_equal(per_window, acc)  # what window sums would have given


def test_link_is_the_same_for_any_window(rng):
    """Tracks, labels, flow estimates and every diagnostic are bit-identical whether
    the features come in windows of 1 to 13 or all frames.  Many window sizes: the
    residual summed window by window with np.sum instead of seq_add differs from the
    sequential sum by a few ulp, which sqrt(res2 / n) hides for some pairs of windows
    (with windows of 1, 7 and all frames only, that fault passed)."""
    f = _features(40, rng)
    runs = []
    for w in (1, 2, 3, 4, 5, 7, 9, 13, 1000):
        sink = TableSink()
        r = link_stream(TableSource(f, window_frames=w), grain_diameter=D, sink=sink)
        runs.append((sink.tracks, r))
    t0, r0 = runs[0]
    assert r0.diagnostics["fraction_linked"] > 0.9
    for t, r in runs[1:]:
        pd.testing.assert_frame_equal(t, t0)
        assert r.diagnostics == r0.diagnostics and r.history == r0.history


def _write_chunks(parts, folder, rng):
    """Chunk files as locate_chunked writes them (rows in any order within a chunk)."""
    files = []
    for p in parts:
        a, b = int(p["frame"].min()), int(p["frame"].max()) + 1
        path = folder / f"chunk-{a:09d}-{b:09d}.parquet"
        p.iloc[rng.permutation(len(p))].to_parquet(path, index=False)
        files.append((a, b, str(path)))
    return files


def test_chunk_files_give_the_table_result(rng, tmp_path):
    """Linking the chunk files one by one (tracks written per chunk) gives the tracks of
    the joined table, labels included; the track files point at the right rows."""
    parts = _features(30, rng, chunk_frames=7)
    files = _write_chunks(parts, tmp_path, rng)
    joined = pd.concat([pd.read_parquet(p) for _, _, p in files], ignore_index=True)
    joined = joined.sort_values(["frame", "y", "x"], ignore_index=True)
    sink = TableSink()
    ref = link_stream(TableSource(joined), grain_diameter=D, sink=sink)
    tsink = ChunkTrackSink(tmp_path / "link")
    for cache in (None, tmp_path / "link", tmp_path / "link"):  # none, written, read
        res = link_stream(ChunkFileSource(files, cache=cache), grain_diameter=D, sink=tsink,
                          steps_folder=tmp_path / "link")
        assert res.diagnostics == ref.diagnostics and res.history == ref.history
    assert len(list((tmp_path / "link").glob("sorted-*.npy"))) == len(files)
    back = []
    for a, _, p in files:
        lab, rows = np.load(tsink.path(a))
        back.append(pd.read_parquet(p).iloc[rows].assign(particle=lab))
    back = pd.concat(back, ignore_index=True)
    want = sink.tracks.sort_values(["frame", "particle"], ignore_index=True)
    pd.testing.assert_frame_equal(back[want.columns], want)
    assert len(list((tmp_path / "link").glob("steps-*.npy"))) == len(files)


def _peak_link_bytes(files):
    tracemalloc.start()
    link_stream(ChunkFileSource(files), grain_diameter=D, sink=None, iterations=2)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_memory_is_bounded_by_the_chunk(rng, tmp_path):
    """Four times the frames in chunks of the same size: the link's peak memory stays
    within 25 % (it grows 4x when the features are held as one table)."""
    (tmp_path / "s").mkdir()
    (tmp_path / "l").mkdir()
    short = _write_chunks(_features(40, rng, chunk_frames=10), tmp_path / "s", rng)
    long = _write_chunks(_features(160, rng, chunk_frames=10), tmp_path / "l", rng)
    n_short = sum(len(pd.read_parquet(p)) for _, _, p in short)
    n_long = sum(len(pd.read_parquet(p)) for _, _, p in long)
    assert n_long > 3.9 * n_short
    p_short, p_long = _peak_link_bytes(short), _peak_link_bytes(long)
    assert p_long < 1.25 * p_short, (p_short, p_long)
    assert p_long / n_long < 0.35 * (p_short / n_short)  # per feature: falls with length


def test_displace_does_not_depend_on_the_array_position(rng):
    """A prediction is the same number whichever window holds the grain (with numpy's
    complex ``abs(z)`` and ``z * exp(1j * phi)`` it was not: this test failed)."""
    from granshear.measure.flowfield import FlowGeometry

    g = FlowGeometry("circular", (100.0, -30.0), 70.0)
    n = 20003
    x, y, v = rng.uniform(0, 200, n), rng.uniform(0, 160, n), rng.normal(size=n)
    fx, fy = g.displace(x, y, v)
    for k in (1, 3, 5, 7, 1001):
        px, py = g.displace(x[k:], y[k:], v[k:])
        assert np.array_equal(px, fx[k:]) and np.array_equal(py, fy[k:])
        qx, qy = g.displace(x[: 17 + k], y[: 17 + k], v[: 17 + k])
        assert np.array_equal(qx, fx[: 17 + k]) and np.array_equal(qy, fy[: 17 + k])
