"""Flow-predicted linking of a feature stream, one window of frames at a time.

:func:`granshear.measure.tracking.link_flow` runs here.  The features come
from a *source* that yields windows of whole consecutive frames: an in-memory
table (:class:`TableSource`) or the chunk files of a checkpointed run
(:class:`ChunkFileSource`), read one file at a time.  Every quantity of the
link is either local to a frame pair (the links, the outlier rule, the
per-frame speed factors, the labels, carried across a window boundary by the
last frame of the window) or a sum, extreme or quantile over the movie, and
those are accumulated in passes over the source (the chunk files are on
disk, so several passes cost reading them again, not memory):

* sums are accumulated *sequentially in row order* (:func:`seq_add`), so
  they do not depend on where the windows end: a run over chunk files and a
  run over the whole table give bit-identical results;
* quantiles are exact (:func:`stream_quantile`: numpy's ``linear`` method on
  order statistics found by histogram refinement over repeated passes);
* the sampled frame pairs of the pair-histogram estimates (at most 160
  frames) are read on demand.

Memory is one window plus what a frame pair needs, and a few numbers per
frame (the speed factors).  The linked steps of a pass are kept per window
(in memory, or as ``.npy`` files beside the chunk files) for the re-estimate
of the flow.

Public API
----------
TableSource, ChunkFileSource
    Feature sources.
link_stream
    The iterated flow-predicted link over a source -> StreamLinkResult.
seq_add, stream_quantile
    The accumulation tools (exposed for tests).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..errors import InputDataError, InvalidParameterError
from ..units import require_positive
from .flowfield import (
    FlowGeometry,
    FlowProfile,
    _geometry_from,
    _pair_field,
    _pair_profile,
    _pair_scale,
    _scale_summary,
    _track_scales,
    _vmax,
)
from .linking import OUTLIER_THRESHOLD, check_outlier_threshold, label_tracks, link_pairs
from .progress import progress_bar

__all__ = [
    "ChunkFileSource",
    "FeatureSource",
    "StreamLinkResult",
    "TableSource",
    "link_stream",
    "seq_add",
    "stream_quantile",
]


# ------------------------------------------------------------------ accumulation tools
def seq_add(acc: np.ndarray, index, weights) -> np.ndarray:
    """``acc[index[i]] += weights[i]`` for i in order (as one ``np.bincount`` over the stream).

    ``np.bincount`` adds its weights one by one in input order; prepending the
    running totals makes a sum over many windows the sum over their
    concatenation, to the last bit.
    """
    n = acc.size
    idx = np.concatenate([np.arange(n), np.asarray(index, dtype=np.int64)])
    return np.bincount(idx, weights=np.concatenate([acc, np.asarray(weights, dtype=float)]),
                       minlength=n)[:n]


def _seq_total(acc: float, values) -> float:
    v = np.asarray(values, dtype=float)
    return float(seq_add(np.array([acc]), np.zeros(v.size, np.int64), v)[0])


def _linear_quantile(n: int, q: float, order_stat) -> float:
    """numpy's default (``linear``) quantile of ``n`` values from ``order_stat(k)``."""
    virtual = (n - 1) * q  # numpy's virtual index of the linear method
    if virtual >= n - 1:
        return float(order_stat(n - 1))
    if virtual < 0:
        return float(order_stat(0))
    k = math.floor(virtual)
    gamma = np.float64(virtual - k)
    a, b = np.float64(order_stat(k)), np.float64(order_stat(k + 1))
    diff = b - a
    return float(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)


def stream_quantile(values, q: float, *, cap: int = 1 << 21, bins: int = 4096) -> float:
    """Exact ``np.quantile(concatenation, q)`` of a stream that can be replayed.

    Parameters
    ----------
    values : callable
        ``values()`` returns an iterable of 1-D float arrays, the same each call.
    q : float
        Quantile in [0, 1].
    cap : int
        Values held at most: a stream of up to ``cap`` values is collected and
        handed to ``np.quantile``; a longer one is replayed, each order
        statistic found in the histogram bin that holds it (``bins`` bins,
        refined while a bin holds more than ``cap`` values).

    Returns
    -------
    float
    """
    n, lo, hi, held = 0, math.inf, -math.inf, []
    for v in values():
        v = np.asarray(v, dtype=float)
        if not v.size:
            continue
        n += v.size
        lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
        if n <= cap:
            held.append(v)
    if n == 0:
        msg = "no values to take a quantile of"
        raise InputDataError(msg)
    if n <= cap:
        return float(np.quantile(np.concatenate(held), q))
    del held
    stats = {}

    def order_stat(k):
        if k not in stats:
            stats[k] = _select(values, k, lo, hi, cap, bins)
        return stats[k]

    return _linear_quantile(n, q, order_stat)


def _select(values, k, lo, hi, cap, bins):
    """The ``k``-th smallest value (0-based) of the stream, all values in [lo, hi]."""
    below = 0  # values < lo
    while lo < hi:
        scale = bins / (hi - lo)
        counts = np.zeros(bins, np.int64)
        for v in values():
            m = v[(v >= lo) & (v <= hi)]
            counts += np.bincount(np.clip(((m - lo) * scale).astype(np.int64), 0, bins - 1),
                                  minlength=bins)
        cum = below + np.cumsum(counts)
        j = int(np.searchsorted(cum, k, side="right"))
        before = int(cum[j] - counts[j])
        # bin j's values, or its extremes (the bin index is monotone in the value,
        # so [min, max] of bin j holds exactly bin j's values)
        keep = counts[j] <= cap
        got, bmin, bmax = [], math.inf, -math.inf
        for v in values():
            m = v[(v >= lo) & (v <= hi)]
            m = m[np.clip(((m - lo) * scale).astype(np.int64), 0, bins - 1) == j]
            if m.size:
                bmin, bmax = min(bmin, float(m.min())), max(bmax, float(m.max()))
                if keep:
                    got.append(m)
        if keep:
            return float(np.sort(np.concatenate(got))[k - before])
        lo, hi, below = bmin, bmax, before
    return float(lo)


# ------------------------------------------------------------------ sources
_LINK_OPTIONAL = ("mass", "size")


class FeatureSource:
    """Features in windows of whole consecutive frames, rows sorted by frame.

    The base of :class:`TableSource` (a table in memory) and :class:`ChunkFileSource`
    (the chunk files of a checkpoint); :func:`link_stream` reads either.
    """

    columns: tuple
    frames: np.ndarray   # frames that have features, ascending
    counts: np.ndarray   # features per frame

    def windows(self):
        raise NotImplementedError

    @property
    def n_features(self) -> int:
        return int(self.counts.sum())

    def xy(self):
        """Positions ``(x, y)`` per window (for passes over all features)."""
        for w in self.windows():
            yield w["x"].to_numpy(dtype=float), w["y"].to_numpy(dtype=float)

    def groups(self) -> FrameGroups:
        return FrameGroups(self)

    def _frame_positions(self, t):
        raise NotImplementedError


class TableSource(FeatureSource):
    """An in-memory feature table (``frame``, ``x``, ``y``, ...), in windows of
    ``window_frames`` frames; rows stably sorted by frame, as linking orders them."""

    def __init__(self, features: pd.DataFrame, window_frames: int = 100):
        for c in ("frame", "x", "y"):
            if c not in features.columns:
                msg = f"features lack column {c!r}; expected trackpy's schema (frame, x, y)"
                raise InputDataError(msg)
        f = features.drop(columns=["particle"], errors="ignore")
        self.table = f.sort_values("frame", kind="stable", ignore_index=True)
        self.columns = tuple(self.table.columns)
        fr = self.table["frame"].to_numpy()
        self.frames, starts, self.counts = np.unique(fr, return_index=True, return_counts=True)
        self._starts = np.append(starts, fr.size)
        self.window_frames = max(int(window_frames), 1)
        self._cuts = list(range(0, self.frames.size, self.window_frames)) + [self.frames.size]

    def windows(self):
        for i in range(len(self._cuts) - 1):
            a, b = self._starts[self._cuts[i]], self._starts[self._cuts[i + 1]]
            yield self.table.iloc[a:b]

    def _frame_positions(self, t):
        if not hasattr(self, "_pos"):
            self._pos = self.table[["x", "y"]].to_numpy(dtype=float)
        k = int(np.searchsorted(self.frames, t))
        return self._pos[self._starts[k]:self._starts[k + 1]]


class ChunkFileSource(FeatureSource):
    """The chunk files of :func:`granshear.measure.chunked.locate_chunked`, one per window.

    Each window holds the link columns (``x, y`` and, if present, ``mass, size``),
    ``frame`` and ``_row`` (the row in the chunk file), sorted by frame, y, x as
    the joined table of a serial run is.  With a ``cache`` folder, each window is
    also kept there, sorted, as ``sorted-<first frame>.npy`` (48 B per feature on
    disk), so that later passes load it instead of reading and sorting the
    chunk file again (2-3 ms instead of ~25 ms per 80 000 features).
    """

    def __init__(self, files, cache=None):
        import pyarrow.parquet as pq

        self.files = [(int(a), int(b), str(p)) for a, b, p in files]
        names = set(pq.read_schema(self.files[0][2]).names) if self.files else set()
        self.columns = ("x", "y", *[c for c in _LINK_OPTIONAL if c in names], "frame", "_row")
        fs, cs = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
        for _, _, p in self.files:  # per file: the chunks hold disjoint, ascending frames
            f, c = np.unique(pd.read_parquet(p, columns=["frame"])["frame"].to_numpy(np.int64),
                             return_counts=True)
            fs.append(f)
            cs.append(c)
        self.frames, self.counts = np.concatenate(fs), np.concatenate(cs)
        self._firsts = np.array([a for a, _, _ in self.files], dtype=np.int64)
        self._cache = (None, None)
        self.cache = None if cache is None else Path(cache)
        if self.cache is not None:
            self.cache.mkdir(parents=True, exist_ok=True)

    def read(self, i) -> pd.DataFrame:
        a, _, p = self.files[i]
        cached = None if self.cache is None else self.cache / f"sorted-{a:09d}.npy"
        if cached is not None and cached.exists():
            arr = np.load(cached)
            df = pd.DataFrame({c: arr[k] for k, c in enumerate(self.columns)})
            df["frame"] = df["frame"].astype(np.int64)
            df["_row"] = df["_row"].astype(np.int32)
            return df
        cols = [c for c in self.columns if c != "_row"]
        df = pd.read_parquet(p, columns=cols)[cols]
        df = df.assign(_row=np.arange(len(df), dtype=np.int32))
        df = df.sort_values(["frame", "y", "x"], ignore_index=True)
        df["frame"] = df["frame"].astype(np.int64)
        if cached is not None:
            tmp = cached.with_name(f".{cached.name}.part")
            with open(tmp, "wb") as fh:
                np.save(fh, df.to_numpy(dtype=float).T)
            os.replace(tmp, cached)
        return df

    def windows(self):
        for i in range(len(self.files)):
            df = self.read(i)
            if len(df):
                df.attrs["chunk_first"] = self.files[i][0]
                yield df

    def xy(self):
        for _, _, p in self.files:  # order does not matter for extremes and quantiles
            df = pd.read_parquet(p, columns=["x", "y"])
            yield df["x"].to_numpy(dtype=float), df["y"].to_numpy(dtype=float)

    def _frame_positions(self, t):
        i = int(np.searchsorted(self._firsts, t, side="right")) - 1
        if self._cache[0] != i:
            df = self.read(i)
            fr = df["frame"].to_numpy()
            fs, st = np.unique(fr, return_index=True)
            st = np.append(st, fr.size)
            pos = df[["x", "y"]].to_numpy(dtype=float)
            self._cache = (i, {int(f): pos[st[k]:st[k + 1]] for k, f in enumerate(fs)})
        return self._cache[1][int(t)]


class FrameGroups(Mapping):
    """Positions per frame (frame -> (n, 2) px), read from the source on demand."""

    def __init__(self, source: FeatureSource):
        self.source = source

    def __getitem__(self, t):
        if t not in self:
            raise KeyError(t)
        return self.source._frame_positions(int(t))

    def __contains__(self, t):
        fr = self.source.frames
        k = int(np.searchsorted(fr, t))
        return k < fr.size and int(fr[k]) == int(t)

    def __iter__(self):
        return (int(t) for t in self.source.frames)

    def __len__(self):
        return int(self.source.frames.size)


# ------------------------------------------------------------------ the steps of a pass
class _StepStore:
    """The linked steps ``(x0, y0, x1, y1, frame0)`` of a pass, one part per window."""

    def __init__(self, folder: Path | None = None):
        self.folder = folder
        self.parts: list = []
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            for p in folder.glob("steps-*.npy"):
                p.unlink()

    def append(self, steps):
        arr = np.stack([np.asarray(s, dtype=float) for s in steps])
        if self.folder is None:
            self.parts.append(arr)
        else:
            p = self.folder / f"steps-{len(self.parts):07d}.npy"
            np.save(p, arr)
            self.parts.append(p)

    def __iter__(self):
        for part in self.parts:
            arr = part if self.folder is None else np.load(part)
            yield arr[0], arr[1], arr[2], arr[3], arr[4].astype(np.int64)

    def clear(self):
        if self.folder is not None:
            for p in self.parts:
                Path(p).unlink(missing_ok=True)
        self.parts = []


# ------------------------------------------------------------------ flow estimates from steps
def _scale_lut(scales, last_frame: int):
    """Speed factor of the step *leaving* frame t at ``lut[t + 1]`` (1 where unknown)."""
    lut = np.ones(max(last_frame, max(scales, default=0)) + 2)
    if scales:
        keys = np.fromiter(scales.keys(), dtype=np.int64, count=len(scales))
        lut[keys] = np.fromiter(scales.values(), dtype=float, count=len(scales))
    return lut


def _step_field_stream(store, cell, lo, hi):
    """:func:`granshear.measure.flowfield._step_field` over the stored steps; ``lo``, ``hi``:
    the smallest and largest step start ``(x0, y0)``."""
    shape = (np.floor((np.asarray(hi) - lo) / cell).astype(np.int64) + 1)
    m = int(shape[0] * shape[1])
    cnt = np.zeros(m, np.int64)
    sums = [np.zeros(m) for _ in range(4)]
    for x0, y0, x1, y1, _ in store:
        p = np.stack([x0, y0], axis=1)
        ij = np.floor((p - lo) / cell).astype(np.int64)
        key = ij[:, 0] * shape[1] + ij[:, 1]
        cnt += np.bincount(key, minlength=m)
        for k, w in enumerate((0.5 * (x0 + x1), 0.5 * (y0 + y1), x1 - x0, y1 - y0)):
            sums[k] = seq_add(sums[k], key, w)
    occ = cnt > 0
    c = cnt[occ]
    mx, my, ux, uy = (s[occ] / c for s in sums)
    pts = np.stack([mx, my], axis=1)
    u = np.stack([ux, uy], axis=1)
    ok = c >= 10
    return pts[ok], u[ok], (c * np.hypot(u[:, 0], u[:, 1]) ** 2)[ok]


def _track_profile_stream(store, geometry, spacing, *, strip, lut, min_count=10):
    """:func:`granshear.measure.flowfield._track_profile` over the stored steps."""
    n, lo, hi = 0, math.inf, -math.inf
    for x0, y0, _, _, _ in store:
        if x0.size:
            n0 = geometry.wall_distance(x0, y0)
            n += x0.size
            lo, hi = min(lo, float(n0.min())), max(hi, float(n0.max()))
    if n == 0:
        return FlowProfile(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1, bool), "tracks")
    edges = np.arange(math.floor(lo / strip) * strip, hi + strip, strip)
    nc = 0.5 * (edges[1:] + edges[:-1])
    m = nc.size

    def strips():
        for x0, y0, x1, y1, t0 in store:
            along, _ = geometry.decompose(x0, y0, x1, y1)
            k = np.digitize(geometry.wall_distance(x0, y0), edges) - 1
            inside = (k >= 0) & (k < m)
            yield k[inside], along[inside], lut[t0 + 1][inside]

    cnt = np.zeros(m, np.int64)
    s_av, s_aa = np.zeros(m), np.zeros(m)
    for k, vals, a in strips():
        cnt += np.bincount(k, minlength=m)
        s_av, s_aa = seq_add(s_av, k, a * vals), seq_add(s_aa, k, a * a)
    use = cnt >= min_count
    # least squares of along = a_t * P with the mislinks trimmed
    p0 = s_av / np.maximum(s_aa, 1e-12)
    t_cnt = np.zeros(m, np.int64)
    t_av, t_aa = np.zeros(m), np.zeros(m)
    for k, vals, a in strips():
        ok = use[k] & (np.abs(vals - a * p0[k]) < 0.4 * spacing)
        k, vals, a = k[ok], vals[ok], a[ok]
        t_cnt += np.bincount(k, minlength=m)
        t_av, t_aa = seq_add(t_av, k, a * vals), seq_add(t_aa, k, a**2)
    good = use & (t_aa > 0)
    v = np.where(good, t_av / np.where(good, t_aa, 1.0), 0.0)
    count = np.where(good, t_cnt, 0).astype(float)
    return FlowProfile(n=nc, v=v, count=count, valid=count >= min_count,
                       method="linked steps (trimmed least squares)")


def _track_scales_stream(store, geometry, profile, spacing) -> dict:
    """:func:`granshear.measure.flowfield._track_scales` part by part (a frame's steps are
    all in one part, so the per-frame medians and sums are those of the whole table)."""
    out = {}
    for x0, y0, x1, y1, t0 in store:
        out.update(_track_scales((x0, y0, x1, y1, t0), geometry, profile, spacing))
    return out


# ------------------------------------------------------------------ one link pass
@dataclass
class _Pass:
    n_features: int = 0
    n_steps: int = 0
    n_tracks: int = 0
    n_cand: int = 0
    n_long: int = 0
    res2: float = 0.0
    lo: np.ndarray = field(default_factory=lambda: np.full(2, np.inf))
    hi: np.ndarray = field(default_factory=lambda: np.full(2, -np.inf))
    stats: dict = field(default_factory=dict)

    def diagnostics(self, spacing, res2=None) -> dict:
        res2 = self.res2 if res2 is None else res2
        out = {"n_features": self.n_features, "n_steps": self.n_steps,
               "n_tracks": self.n_tracks,
               "fraction_linked": self.n_steps / self.n_cand if self.n_cand else 0.0,
               "fraction_steps_over_half_spacing":
                   self.n_long / self.n_steps if self.n_steps else 0.0}
        if self.n_steps:
            out["residual_rms_px"] = float(np.sqrt(res2 / self.n_steps))
            out["residual_rms_spacing"] = out["residual_rms_px"] / spacing
        return out


def _residual2(steps, geometry, profile, lut):
    x0, y0, x1, y1, t0 = steps
    v = lut[t0 + 1] * profile(geometry.wall_distance(x0, y0))
    px, py = geometry.displace(x0, y0, v)
    return np.hypot(x1 - px, y1 - py) ** 2


def _link_pass(source, sr, geometry, profile, lut, outlier_threshold, spacing, sink, store,
               bar):
    """Link every frame pair of ``source``; write each window's labelled rows to ``sink``."""
    from .linking import spot_appearance

    acc = _Pass()
    last = int(source.frames[-1])
    stats: dict = {}

    def predict(frame_to, x, y):
        v = lut[np.asarray(frame_to, dtype=np.int64)] * profile(geometry.wall_distance(x, y))
        return geometry.displace(x, y, v)

    carry = None  # the previous window's last frame: x, y, frame, appearance, labels
    next_label = 0
    for w in source.windows():
        x = w["x"].to_numpy(dtype=float)
        y = w["y"].to_numpy(dtype=float)
        t = w["frame"].to_numpy(np.int64)
        app = spot_appearance(w)
        if carry is not None:
            cx, cy, ct, capp, _ = carry
            x, y, t = np.concatenate([cx, x]), np.concatenate([cy, y]), np.concatenate([ct, t])
            if app is not None:
                app = np.concatenate([capp, app])
        nc = 0 if carry is None else carry[0].size
        s, d = link_pairs(x, y, t, sr, predict=predict, progress=bar.update,
                          outlier_threshold=outlier_threshold, appearance=app, stats=stats)
        local = label_tracks(x.size, s, d)
        lab = local - nc + next_label
        if nc:
            old = local < nc
            lab[old] = carry[4][local[old]]
        next_label += int(local.max()) + 1 - nc  # the starts of this window's tracks
        sink.add(w, lab[nc:])
        steps = (x[s], y[s], x[d], y[d], t[s])
        store.append(steps)
        acc.n_features += w.shape[0]
        acc.n_cand += int(np.count_nonzero(t[nc:] < last))
        acc.n_steps += s.size
        if s.size:
            step = np.hypot(steps[2] - steps[0], steps[3] - steps[1])
            acc.n_long += int(np.count_nonzero(step > 0.5 * spacing))
            acc.res2 = _seq_total(acc.res2, _residual2(steps, geometry, profile, lut))
            p = np.stack([steps[0], steps[1]], axis=1)
            acc.lo, acc.hi = np.minimum(acc.lo, p.min(axis=0)), np.maximum(acc.hi, p.max(axis=0))
        k = t == t[-1]
        carry = (x[k], y[k], t[k], None if app is None else app[k], lab[k])
    acc.n_tracks = next_label
    acc.stats = stats
    return acc


# ------------------------------------------------------------------ the iterated link
class _NoSink:
    def start(self):
        pass

    def add(self, window, labels):
        pass


class TableSink:
    """Collects the labelled windows of the last pass into one table (``tracks``)."""

    def start(self):
        self.parts = []

    def add(self, window, labels):
        self.parts.append(window.assign(particle=labels))

    @property
    def tracks(self) -> pd.DataFrame:
        return pd.concat(self.parts, ignore_index=True)


class ChunkTrackSink:
    """Writes each chunk's ``particle`` and ``_row`` (sorted by frame, particle) to
    ``folder/tracks-<first frame>.npy``, for :func:`granshear.measure.tracking.
    write_tracks_chunked`."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, first: int) -> Path:
        return self.folder / f"tracks-{int(first):09d}.npy"

    def start(self):
        pass

    def add(self, window, labels):
        fr = window["frame"].to_numpy()
        order = np.lexsort((labels, fr))
        rows = window["_row"].to_numpy(np.int64)
        np.save(self.path(window.attrs["chunk_first"]),
                np.stack([np.asarray(labels)[order], rows[order]]))

@dataclass
class StreamLinkResult:
    """Outcome of :func:`link_stream` (what :class:`~granshear.measure.tracking.LinkResult`
    holds, with the tracks left to the ``sink``)."""

    geometry: FlowGeometry
    profile: FlowProfile
    history: list
    diagnostics: dict
    success: bool
    message: str
    steps: _StepStore


def _low_stream(source):
    """``low(fn)`` of :func:`granshear.measure.flowfield._geometry_from` for a source."""

    def low(fn):
        def values():
            return (fn(x, y) for x, y in source.xy())

        vmin = min(float(v.min()) for v in values() if v.size)
        return stream_quantile(values, 0.001), vmin

    return low


def _extent_stream(source):
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for x, y in source.xy():
        if x.size:
            lo = np.minimum(lo, [x.min(), y.min()])
            hi = np.maximum(hi, [x.max(), y.max()])
    return float(max(hi[0] - lo[0], hi[1] - lo[1], 1.0))


def _geometry_stream(source, groups, D, spacing, center, inner_radius, steps=None,
                     step_bounds=None):
    """:func:`granshear.measure.flowfield.estimate_geometry` over a source (and stored steps)."""

    def fieldf():
        if steps is not None:
            pts, u, wts = _step_field_stream(steps, 2 * spacing, *step_bounds)
            return pts, u, wts, "linked steps averaged in 2-spacing cells"
        pts, u, cnt = _pair_field(None, spacing, 4 * spacing, groups=groups)
        wts = cnt * np.hypot(u[:, 0], u[:, 1]) ** 2 if len(u) else cnt
        return pts, u, wts, "pair-displacement field"

    return _geometry_from(D, spacing or D, center, inner_radius, fieldf, _low_stream(source),
                          lambda: _extent_stream(source))


def _pair_scales_stream(source, geometry, profile, spacing) -> dict:
    """:func:`granshear.measure.flowfield._pair_scales`, frame pair by frame pair."""
    vmax = _vmax(profile)
    if vmax < 0.1 * spacing:
        return {}
    out = {}
    prev = None  # (frame, positions) of the previous window's last frame
    for w in source.windows():
        pos = w[["x", "y"]].to_numpy(dtype=float)
        fr = w["frame"].to_numpy()
        fs, st = np.unique(fr, return_index=True)
        st = np.append(st, fr.size)
        frames = [] if prev is None else [prev]
        frames += [(int(f), pos[st[k]:st[k + 1]]) for k, f in enumerate(fs)]
        for (t, a), (t1, b) in zip(frames[:-1], frames[1:]):
            if t1 == t + 1:
                a_t = _pair_scale(a, b, geometry, profile, spacing, vmax)
                if a_t is not None:
                    out[t + 1] = a_t
        prev = frames[-1]
    return out


def _spacing(groups, D):
    frames = list(groups)
    ds = []
    for t in frames[:: max(1, len(frames) // 5)][:5]:
        g = groups[t]
        if len(g) > 1:
            dd, _ = cKDTree(g).query(g, k=2)
            ds.append(dd[:, 1])
    return float(np.median(np.concatenate(ds))) if ds else D


def _prediction_change(source, spacing, old, new):
    """RMS and 99th percentile of the change of the predicted step, spacings."""
    lut_o, lut_n = old[2], new[2]

    def dists():
        for w in source.windows():
            x, y = w["x"].to_numpy(dtype=float), w["y"].to_numpy(dtype=float)
            t = w["frame"].to_numpy(np.int64)
            ps = []
            for (g, p, _), lut in ((old, lut_o), (new, lut_n)):
                v = lut[t + 1] * p(g.wall_distance(x, y))
                ps.append(np.stack(g.displace(x, y, v)))
            yield np.sqrt(np.sum((ps[1] - ps[0]) ** 2, axis=0)) / spacing

    n, s2 = 0, 0.0
    for d in dists():
        n += d.size
        s2 = _seq_total(s2, d**2)
    change = math.sqrt(s2 / n) if n else float("nan")
    p99 = stream_quantile(dists, 0.99) if n else 0.0
    return change, p99


def link_stream(source: FeatureSource, *, grain_diameter: float, spacing: float | None = None,
                center=None, inner_radius=None, search_range: float | None = None,
                iterations: int = 3, tol: float = 0.02, strip: float = 0.25,
                progress: bool = False, outlier_threshold=OUTLIER_THRESHOLD,
                sink=None, steps_folder=None) -> StreamLinkResult:
    """The iterated flow-predicted link of :func:`granshear.measure.tracking.link_flow`
    over a feature source (parameters as there).

    ``sink.start()`` is called before each pass and ``sink.add(window, labels)``
    with each window's rows and their particle labels (the last pass's are the
    tracks); ``steps_folder`` keeps the linked steps on disk instead of in memory.
    """
    D = require_positive(grain_diameter, "grain_diameter", "give it in px (--grain-diameter)")
    th = check_outlier_threshold(outlier_threshold, "outlier_threshold")
    has_spot = any(c in source.columns for c in _LINK_OPTIONAL)
    spot_rule = th is not None and th.size == 2 and has_spot
    if th is not None and th.size == 2 and not spot_rule:
        import logging

        logging.getLogger("granshear.measure.tracking").warning(
            "the features have no 'mass' or 'size' column: links are judged by their step "
            "alone (the spot rule of the outlier threshold is off)")
    iterations = int(iterations)
    if iterations < 1:
        msg = f"iterations must be >= 1, got {iterations}"
        raise InvalidParameterError(msg)
    if source.frames.size == 0:
        msg = "need at least two successive frames with grains to estimate the flow"
        raise InputDataError(msg)
    groups = source.groups()
    spacing = require_positive(_spacing(groups, D) if spacing is None else spacing, "spacing")
    sr = 0.5 * spacing if search_range is None else require_positive(search_range,
                                                                      "search_range")
    geometry, gdiag = _geometry_stream(source, groups, D, spacing, center, inner_radius)
    profile = _pair_profile(None, geometry, spacing, strip=2 * strip * D, groups=groups)
    scales = _pair_scales_stream(source, geometry, profile, spacing)
    last = int(source.frames[-1])
    lut = _scale_lut(scales, last)
    store = _StepStore(None if steps_folder is None else Path(steps_folder))
    sink = sink or _NoSink()
    history = []
    success = False
    acc = None
    n_pairs = max(source.frames.size - 1, 0)
    for it in range(iterations):
        store.clear()
        sink.start()
        with progress_bar(n_pairs, f"link pass {it + 1}", "frame pair",
                          enabled=progress) as bar:
            acc = _link_pass(source, sr, geometry, profile, lut, outlier_threshold, spacing,
                             sink, store, bar)
        entry = {"iteration": it + 1, "geometry": geometry.as_dict(),
                 "flow_used": profile.summary(D), "speed_scale_used": _scale_summary(scales),
                 "link": acc.diagnostics(spacing)}
        new_geom = geometry
        if center is None or inner_radius is None:
            if acc.n_steps:
                new_geom, gd = _geometry_stream(source, groups, D, spacing, center, inner_radius,
                                                steps=store, step_bounds=(acc.lo, acc.hi))
            else:
                msg = ("cannot estimate the flow geometry: no linked steps; pass --center CX "
                       "CY --inner-radius R")
                raise InputDataError(msg)
            if new_geom.kind != geometry.kind:  # keep the first decision
                new_geom = geometry
            else:
                gdiag = gdiag | {"refined_from_tracks": gd}
        new_profile = _track_profile_stream(store, new_geom, spacing, strip=strip * D, lut=lut)
        new_scales = _track_scales_stream(store, new_geom, new_profile, spacing) if scales else {}
        new_lut = _scale_lut(new_scales, last)
        change, p99 = _prediction_change(source, spacing, (geometry, profile, lut),
                                         (new_geom, new_profile, new_lut))
        entry["prediction_change_spacing"] = change
        entry["prediction_change_p99_spacing"] = p99
        history.append(entry)
        geometry, profile, scales, lut = new_geom, new_profile, new_scales, new_lut
        # links only change when predictions move by a fair part of the
        # 0.5-spacing search radius; 0.1 spacing for 99 % of grains is safe
        if change < tol or p99 < 0.1:
            success = True
            break
    msg = (f"prediction converged after {len(history)} link(s)" if success else
           f"prediction still changed by {history[-1]['prediction_change_spacing']:.3f} "
           f"spacings after {iterations} links (tol {tol})")
    res2 = 0.0
    for st in store:
        if st[0].size:
            res2 = _seq_total(res2, _residual2(st, geometry, profile, lut))
    diag = acc.diagnostics(spacing, res2)
    ss = _scale_summary(scales)
    mean_scale = ss.get("mean", 1.0)
    stats = acc.stats
    n_opt = stats.get("n_links", 0) + stats.get("n_refused", 0)
    diag.update({"outlier_spot_rule": bool(spot_rule),
                 "outlier_threshold": None if outlier_threshold is None else
                 np.atleast_1d(outlier_threshold).astype(float).tolist(),
                 "n_refused": int(stats.get("n_refused", 0)),
                 "fraction_refused": stats.get("n_refused", 0) / n_opt if n_opt else 0.0})
    diag.update({"spacing_px": spacing, "search_range_px": sr, "n_links": len(history),
                 "geometry": geometry.as_dict(), "geometry_estimation": gdiag,
                 "flow": profile.summary(D, scale=mean_scale), "speed_scale": ss})
    return StreamLinkResult(geometry=geometry, profile=profile, history=history,
                            diagnostics=diag, success=success, message=msg, steps=store)


def steps_center(result: StreamLinkResult, source: FeatureSource, *, grain_diameter: float):
    """Centre the final linked steps turn about (as :func:`granshear.measure.quality.
    assess_tracks` estimates it from the tracks), or None."""
    spacing = result.diagnostics["spacing_px"]
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for x0, y0, _, _, _ in result.steps:
        if x0.size:
            lo = np.minimum(lo, [x0.min(), y0.min()])
            hi = np.maximum(hi, [x0.max(), y0.max()])
    if not np.isfinite(lo).all():
        return None
    geom, _ = _geometry_stream(source, source.groups(), grain_diameter, spacing, None, None,
                               steps=result.steps, step_bounds=(lo, hi))
    return geom.as_dict().get("center")


