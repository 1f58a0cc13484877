"""Grains -> tracks: locate (bandpass + centroid) and flow-predicted linking.

Locating follows the paper (Sec. III): a bandpass filter removes pixel noise
and uneven illumination, and the centroid of each bright region gives its
position to a fraction of a pixel.  trackpy does both (:func:`trackpy.locate`);
this module only chooses its parameters from the one that matters, the grain
``diameter`` in px, and from the images themselves.

Linking is the hard part.  Next to the inner cylinder grains move almost a
grain spacing per frame, so the nearest feature in the next frame is often
the grain *behind*, and plain nearest-neighbour linking (trackpy's
Crocker-Grier minimisation of the total squared displacement) mislinks and
biases the mean velocity low.  We therefore

1. estimate the mean azimuthal flow before linking, from the histogram of all
   feature-pair displacements between successive frames in thin strips
   parallel to the wall: a grain's own displacement gives a sharp peak, pairs
   with its neighbours give broad ones because the packing is disordered
   (``_pair_profile``);
   Only the mobile frame pairs are used (all of them in a steady flow, the
   slips of a stick-slip flow), and each frame pair gets its own speed factor
   ``a_t`` (1 in a steady flow; ~0 while the wall sticks), from the same kind
   of histogram of ``along / V`` in the fast strips;
2. predict every grain's displacement from that flow (a rotation about the
   cell centre by ``a_t V(r) / r``, or a translation for a linear cell) and
   link in the co-moving frame with a search radius of half a grain spacing
   (trackpy's ``predictor`` hook);
3. re-estimate the flow profile, the speed factors (and, if they were not
   given, the centre and inner radius) from the linked steps, and re-link,
   until the prediction changes by less than ``tol`` grain spacings RMS, or
   0.1 spacing for 99 % of the grains (at most ``iterations`` links).

No parameter needs tuning; the geometry is optional and estimated from the
flow field when missing (centre: least squares of the perpendiculars to the
local flow direction; inner radius: innermost grains touch the wall).

Public API
----------
LocateParameters, default_locate_parameters, locate_frames
    trackpy locate with parameters derived from the grain diameter.
FlowGeometry, FlowProfile, estimate_geometry
    Wall position, flow direction and mean flow profile (px, px/frame).
link_flow -> LinkResult, link_plain
    Flow-predicted iterated linking; plain trackpy linking for comparison.
link_diagnostics, locate_diagnostics
    Link quality and pixel-locking checks.
track_movie -> TrackResult
    The convenience wrapper: movie -> tracks (trackpy schema, px).
table_format, write_tracks, read_tracks
    CSV / Parquet track tables chosen by extension, written atomically.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import math
import sys
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter, gaussian_filter1d
from scipy.spatial import cKDTree

from ..errors import InputDataError, InvalidParameterError
from ..units import require_positive
from .reading import Movie, open_movie

__all__ = [
    "LocateParameters", "default_locate_parameters", "locate_frames",
    "FlowGeometry", "FlowProfile", "estimate_geometry",
    "LinkResult", "link_flow", "link_plain", "link_diagnostics", "locate_diagnostics",
    "TrackResult", "track_movie", "table_format", "write_tracks", "read_tracks",
]

log = logging.getLogger(__name__)

FEATURE_COLUMNS = ["frame", "particle", "x", "y", "mass", "size", "ecc", "signal",
                   "raw_mass", "ep"]


# ----------------------------------------------------------------------------- locate
@dataclass(frozen=True)
class LocateParameters:
    """Parameters handed to :func:`trackpy.locate` (lengths in px).

    ``diameter`` is trackpy's odd integer feature size, derived from the grain
    image diameter given by the user (``grain_image_diameter``).
    """

    grain_image_diameter: float
    diameter: int
    separation: float
    minmass: float
    noise_size: float
    smoothing_size: int
    percentile: float = 64.0
    threshold: float | None = None
    minmass_method: str = ""
    noise_sigma: float | None = None

    def trackpy_kwargs(self) -> dict:
        return {"diameter": self.diameter, "separation": self.separation,
                "minmass": self.minmass, "noise_size": self.noise_size,
                "smoothing_size": self.smoothing_size, "percentile": self.percentile,
                "threshold": self.threshold}


def _odd(n: float, *, floor: bool = True) -> int:
    k = int(math.floor(n)) if floor else int(round(n))
    if k % 2 == 0:
        k -= 1
    return max(k, 3)


def _otsu(values: np.ndarray, nbins: int = 128) -> float:
    hist, edges = np.histogram(values, bins=nbins)
    mids = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * mids)
    mu0 = m0 / np.maximum(w0, 1)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    return float(edges[int(np.argmax(between[:-1])) + 1])


def _noise_sigma(frame) -> float:
    """Pixel noise RMS from the median absolute difference of horizontal neighbours."""
    a = np.asarray(frame, dtype=float)
    return float(1.4826 * np.median(np.abs(np.diff(a, axis=1))) / math.sqrt(2))


def default_locate_parameters(sample_frames, diameter: float, *, separation=None,
                              minmass=None, noise_size=None, smoothing_size=None,
                              threshold=None, percentile: float = 64.0) -> LocateParameters:
    """Derive trackpy's locate parameters from the grain diameter and a few frames.

    Parameters
    ----------
    sample_frames : sequence of 2-D arrays
        A few frames of the movie (3-5 suffice).
    diameter : float
        Diameter of a grain's image, px.
    separation, minmass, noise_size, smoothing_size : optional
        Override the derived value.  Defaults: trackpy diameter = the largest
        odd integer <= 0.8 ``diameter`` (dense grains touch; a mask as wide as
        a grain would take in its neighbours' light); ``separation`` = 0.6
        ``diameter`` (neighbours are one diameter apart, so trackpy's default
        ``diameter + 1`` would drop grains); ``noise_size`` = 1 px;
        ``smoothing_size`` (the bandpass long-wavelength cutoff, "roughly one
        particle diameter" in the paper) = odd ``diameter``; ``threshold``
        (bandpassed values below it are zeroed, which keeps pixel-noise maxima
        in dark regions from becoming candidates) = half the pixel-noise RMS
        estimated from the frames (an overestimate where grains are dense, so
        about 4 RMS of the smoothed noise); ``minmass`` from the mass
        distribution of the candidate features (below).

    Notes
    -----
    ``minmass``: all candidate maxima are located with ``minmass=0``.  If
    their log-mass distribution is bimodal (Otsu split with class medians a
    factor > 3 apart) the split is the threshold, else ``0.2 * median``
    (true grains have a unimodal mass distribution; noise maxima are faint).
    """
    import trackpy

    D = require_positive(diameter, "diameter", "give the grain image diameter in px")
    if D < 4:
        msg = f"diameter must be >= 4 px for sub-pixel centroids, got {diameter!r}"
        raise InvalidParameterError(msg)
    tp_d = _odd(0.8 * D)
    sep = 0.6 * D if separation is None else require_positive(separation, "separation")
    ns = 1.0 if noise_size is None else require_positive(noise_size, "noise_size")
    ss = _odd(D, floor=False) if smoothing_size is None else int(smoothing_size)
    sample_frames = [np.asarray(f) for f in sample_frames]
    sigma = float(np.median([_noise_sigma(f) for f in sample_frames])) if sample_frames \
        else None
    if threshold is None and sigma is not None:
        threshold = 0.5 * sigma if sigma > 0 else None
    method = "given"
    if minmass is None:
        masses = []
        for f in sample_frames:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c = trackpy.locate(f, tp_d, minmass=0, separation=sep, noise_size=ns,
                                   smoothing_size=ss, percentile=percentile,
                                   threshold=threshold, characterize=False)
            masses.append(c["mass"].to_numpy())
        m = np.concatenate(masses) if masses else np.array([])
        m = m[m > 0]
        if m.size < 10:
            msg = ("found fewer than 10 bright features in the sample frames; check "
                   f"--diameter ({D:g} px) or that grains are bright on a dark background")
            raise InputDataError(msg)
        lm = np.log(m)
        cut = _otsu(lm)
        lo, hi = np.median(lm[lm < cut]), np.median(lm[lm >= cut])
        if hi - lo > math.log(3.0) and (lm >= cut).sum() >= 10:
            minmass, method = float(math.exp(cut)), "otsu split of log mass"
        else:
            minmass, method = float(0.2 * np.median(m)), "0.2 x median mass"
    else:
        minmass = float(minmass)
    return LocateParameters(grain_image_diameter=D, diameter=tp_d, separation=float(sep),
                            minmass=float(minmass), noise_size=float(ns),
                            smoothing_size=int(ss), percentile=float(percentile),
                            threshold=None if threshold is None else float(threshold),
                            minmass_method=method, noise_sigma=sigma)


_WORKER_MOVIE: Movie | None = None


def _init_worker(source):
    global _WORKER_MOVIE
    _WORKER_MOVIE = open_movie(source)


def _locate_one(frame, t, kw):
    import trackpy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = trackpy.locate(np.asarray(frame), **kw)
    f["frame"] = t
    return f


def _locate_chunk(indices, kw, frames=None):
    out = []
    for k, t in enumerate(indices):
        frame = frames[k] if frames is not None else _WORKER_MOVIE[t]
        out.append(_locate_one(frame, t, kw))
    return out


def locate_frames(movie, params: LocateParameters, *, frames=None, processes: int = 1,
                  chunk: int = 16, progress: bool = True) -> pd.DataFrame:
    """Locate grains in every frame, streaming (one frame in memory per worker).

    Parameters
    ----------
    movie : Movie, path or array
    params : LocateParameters
    frames : sequence of int, optional
        Frame indices (default all).
    processes : int
        Worker processes (each opens the movie itself, so frames are never
        pickled when the movie is a file).
    chunk : int
        Frames per task.
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    DataFrame with trackpy's feature columns (``x``, ``y``, ``mass``, ``size``,
    ``ecc``, ``signal``, ``raw_mass``, ``ep``, ``frame``), in px.
    """
    from tqdm.auto import tqdm

    movie = open_movie(movie)
    idx = list(range(len(movie))) if frames is None else [int(t) for t in frames]
    kw = params.trackpy_kwargs()
    parts: list[pd.DataFrame] = []
    bar = tqdm(total=len(idx), desc="locate", unit="frame", disable=not progress,
               file=sys.stderr)
    processes = max(1, int(processes))
    chunks = [idx[i:i + chunk] for i in range(0, len(idx), chunk)]
    if processes == 1 or len(chunks) == 1:
        for t in idx:
            parts.append(_locate_one(movie[t], t, kw))
            bar.update(1)
    else:
        in_memory = movie.path is None
        init_args = () if in_memory else (movie.path,)
        with cf.ProcessPoolExecutor(max_workers=processes,
                                    initializer=None if in_memory else _init_worker,
                                    initargs=init_args) as pool:
            futs = {}
            for c in chunks:
                fr = [movie[t] for t in c] if in_memory else None
                futs[pool.submit(_locate_chunk, c, kw, fr)] = len(c)
            for fut in cf.as_completed(futs):
                parts.extend(fut.result())
                bar.update(futs[fut])
    bar.close()
    parts = [p for p in parts if len(p)]
    if not parts:
        msg = ("no grains located in any frame; check --diameter "
               f"({params.grain_image_diameter:g} px) and --minmass ({params.minmass:g})")
        raise InputDataError(msg)
    f = pd.concat(parts, ignore_index=True)
    del parts  # keep at most two copies of the feature table alive
    f = f.sort_values(["frame", "y", "x"], ignore_index=True)
    f["frame"] = f["frame"].astype(np.int64)
    return f


# ----------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class FlowGeometry:
    """Where the wall is and which way the flow goes (px).

    ``kind="circular"``: flow is a rotation about ``center``; the distance
    from the wall is ``n = |p - center| - inner_radius``.  ``kind="linear"``
    (no curvature detectable): flow along the unit vector ``direction``; the
    distance from the wall is ``n = p . normal - inner_radius`` with ``normal``
    pointing away from the fast side.  ``source`` says, per quantity, whether
    it was given or estimated.
    """

    kind: str
    center: tuple[float, float] | None = None
    inner_radius: float = 0.0
    direction: tuple[float, float] | None = None
    source: dict = field(default_factory=dict)

    @property
    def normal(self):
        ex, ey = self.direction
        return (-ey, ex)

    def wall_distance(self, x, y):
        """Distance from the wall, px (array like ``x``)."""
        if self.kind == "circular":
            return np.hypot(x - self.center[0], y - self.center[1]) - self.inner_radius
        nx_, ny_ = self.normal
        return x * nx_ + y * ny_ - self.inner_radius

    def decompose(self, x0, y0, x1, y1):
        """Steps split into ``(along, across)`` the flow, px.

        Circular: arc length ``r0 * dtheta`` (positive counter-clockwise in
        image coordinates) and radial step.
        """
        if self.kind == "circular":
            cx, cy = self.center
            z0 = (x0 - cx) + 1j * (y0 - cy)
            z1 = (x1 - cx) + 1j * (y1 - cy)
            r0 = np.abs(z0)
            return r0 * np.angle(z1 / z0), np.abs(z1) - r0
        ex, ey = self.direction
        dx, dy = x1 - x0, y1 - y0
        return dx * ex + dy * ey, dx * -ey + dy * ex

    def displace(self, x, y, v):
        """Positions after moving ``v`` px along the flow."""
        if self.kind == "circular":
            cx, cy = self.center
            z = (x - cx) + 1j * (y - cy)
            z = z * np.exp(1j * v / np.maximum(np.abs(z), 1e-9))
            return z.real + cx, z.imag + cy
        ex, ey = self.direction
        return x + v * ex, y + v * ey

    def as_dict(self):
        return asdict(self)


@dataclass
class FlowProfile:
    """Mean flow along the wall in strips of wall distance (px, px/frame).

    ``n`` strip centres, ``v`` speed along the flow, ``count`` samples per
    strip, ``valid`` strips with enough samples; :meth:`__call__` interpolates
    between valid strips and holds the end values beyond them.
    """

    n: np.ndarray
    v: np.ndarray
    count: np.ndarray
    valid: np.ndarray
    method: str = ""

    def __call__(self, n):
        ok = self.valid
        if not ok.any():
            return np.zeros_like(np.asarray(n, dtype=float))
        return np.interp(n, self.n[ok], self.v[ok])

    def summary(self, grain_diameter: float, scale: float = 1.0) -> dict:
        """Valid strips in grain units; ``scale`` multiplies the speeds."""
        ok = self.valid
        return {"method": self.method,
                "y_d": (self.n[ok] / grain_diameter).round(3).tolist(),
                "v_d_per_frame": (scale * self.v[ok] / grain_diameter).round(4).tolist(),
                "count": self.count[ok].astype(int).tolist()}


def _frame_groups(features):
    pos = features[["x", "y"]].to_numpy(dtype=float)
    fr = features["frame"].to_numpy()
    order = np.argsort(fr, kind="stable")
    fr_sorted = fr[order]
    frames, starts = np.unique(fr_sorted, return_index=True)
    ends = np.append(starts[1:], len(fr_sorted))
    return {int(t): pos[order[s:e]] for t, s, e in zip(frames, starts, ends)}


def _mobile_frames(g, spacing, n_max=80):
    """Start frames of the mobile frame pairs among (up to ``n_max``) pairs.

    Mobility: the share of grains with no feature of the next frame within
    0.1 spacing; pairs with at least half the highest mobility are kept.  In
    a steady flow that is every pair; in a stick-slip flow the slips, so
    that the flow (and its geometry) is estimated where there is one.
    """
    ts = [t for t in sorted(g) if t + 1 in g]
    if len(ts) > n_max:
        ts = [ts[i] for i in np.linspace(0, len(ts) - 1, n_max).astype(int)]
    if len(ts) < 4:
        return ts
    mob = []
    for t in ts:
        d, _ = cKDTree(g[t + 1]).query(g[t], distance_upper_bound=0.1 * spacing)
        mob.append(float(np.mean(~np.isfinite(d))))
    mob = np.array(mob)
    return [t for t, m in zip(ts, mob) if m >= 0.5 * mob.max()]


def _pairs(features, rmax, max_pairs_frames=40):
    """All (start, end) feature pairs closer than ``rmax`` in successive frames
    (the more mobile frame pairs, at most ``max_pairs_frames``)."""
    g = _frame_groups(features)
    ts = _mobile_frames(g, rmax / 1.6)
    if len(ts) > max_pairs_frames:
        ts = [ts[i] for i in np.linspace(0, len(ts) - 1, max_pairs_frames).astype(int)]
    p0, p1 = [], []
    for t in ts:
        a, b = g[t], g[t + 1]
        sdm = cKDTree(a).sparse_distance_matrix(cKDTree(b), rmax, output_type="ndarray")
        p0.append(a[sdm["i"]])
        p1.append(b[sdm["j"]])
    if not p0:
        msg = "need at least two successive frames with grains to estimate the flow"
        raise InputDataError(msg)
    return np.concatenate(p0), np.concatenate(p1)


def _peak(values, lo, hi, binw, smooth, *, prior=None, odds=1.5):
    """Location of the sharpest-highest peak of a 1-D sample (refined by a local mean).

    With ``prior``, the highest peak within ``2 smooth`` of it is kept unless
    the global peak is ``odds`` times higher (a near-perfect lattice makes a
    grain's neighbours almost as sharp a peak as the grain itself).
    """
    nb = max(int(round((hi - lo) / binw)) // 2 * 2 + 1, 3)
    h, e = np.histogram(values, bins=nb, range=(lo, hi))
    hs = gaussian_filter1d(h.astype(float), smooth / binw, mode="constant")
    k = int(np.argmax(hs))
    if prior is not None:
        mids = 0.5 * (e[1:] + e[:-1])
        near = np.flatnonzero(np.abs(mids - prior) <= 2 * smooth)
        if near.size:
            kp = int(near[np.argmax(hs[near])])
            if hs[k] <= odds * hs[kp]:
                k = kp
    c = 0.5 * (e[k] + e[k + 1])
    win = values[np.abs(values - c) < 2.5 * smooth]
    return (float(win.mean()) if win.size else c), int(win.size)


def _pair_profile(features, geometry: FlowGeometry, spacing: float, *, strip: float,
                  min_count: int = 20) -> FlowProfile:
    rmax = 1.6 * spacing
    p0, p1 = _pairs(features, rmax)
    along, across = geometry.decompose(p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1])
    n0 = geometry.wall_distance(p0[:, 0], p0[:, 1])
    keep = np.abs(across) < 0.4 * spacing
    along, n0 = along[keep], n0[keep]
    edges = np.arange(math.floor(n0.min() / strip) * strip, n0.max() + strip, strip)
    k = np.digitize(n0, edges) - 1
    nc = 0.5 * (edges[1:] + edges[:-1])
    v = np.zeros(nc.size)
    cnt = np.zeros(nc.size)
    for i in range(nc.size):
        vals = along[k == i]
        if vals.size >= min_count:
            v[i], cnt[i] = _peak(vals, -rmax, rmax, 0.01 * spacing, 0.03 * spacing)
    return FlowProfile(n=nc, v=v, count=cnt, valid=cnt >= min_count // 2,
                       method="pair-displacement histogram")


def _steps(tracks):
    """Steps between consecutive frames: ``(x0, y0, x1, y1, frame0)``."""
    t = tracks.sort_values(["particle", "frame"])
    nxt = t.groupby("particle")[["frame", "x", "y"]].shift(-1)
    ok = (nxt["frame"] == t["frame"] + 1).to_numpy()
    return (t["x"].to_numpy()[ok], t["y"].to_numpy()[ok], nxt["x"].to_numpy()[ok],
            nxt["y"].to_numpy()[ok], t["frame"].to_numpy()[ok])


def _scale_of(scales, frames):
    """Speed factor of the step leaving each of ``frames`` (1 where unknown)."""
    frames = np.asarray(frames, dtype=np.int64)
    if not scales or frames.size == 0:
        return np.ones(frames.shape)
    keys = np.fromiter(scales.keys(), dtype=np.int64, count=len(scales))
    lut = np.ones(max(int(keys.max()), int(frames.max()) + 1) + 1)
    lut[keys] = np.fromiter(scales.values(), dtype=float, count=len(scales))
    return lut[frames + 1]


def _scale_summary(scales) -> dict:
    """Statistics and series of the per-frame speed factors (empty: steady, all 1)."""
    if not scales:
        return {}
    keys = sorted(scales)
    a = np.array([scales[k] for k in keys])
    return {"mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()),
            "max": float(a.max()), "first_frame": int(keys[0]),
            "series": a.round(3).tolist()}


def _fast(v, vmax):
    return np.abs(v) >= 0.3 * vmax


def _pair_scales(features, geometry, profile, spacing) -> dict:
    """Per frame pair, the factor ``a_t`` of the flow relative to ``profile``.

    For pairs starting where the profile is fast (>= 0.3 of its maximum),
    ``q = along / V(n)`` peaks at ``a_t`` (own displacement; neighbours give
    ``a_t +- spacing / V``, far away).  Keys are the frame the step arrives
    in (what trackpy passes to the predictor); missing keys mean 1.
    """
    vmax = float(np.max(np.abs(profile.v[profile.valid]))) if profile.valid.any() else 0.0
    if vmax < 0.1 * spacing:  # too slow everywhere to tell sticking from flowing
        return {}
    rmax = 1.6 * spacing
    g = _frame_groups(features)
    out = {}
    for t in sorted(g):
        if t + 1 not in g:
            continue
        a, b = g[t], g[t + 1]
        va = profile(geometry.wall_distance(a[:, 0], a[:, 1]))
        fast = _fast(va, vmax)
        if fast.sum() < 5:
            continue
        a, va = a[fast], va[fast]
        sdm = cKDTree(a).sparse_distance_matrix(cKDTree(b), rmax, output_type="ndarray")
        p0, p1, v0 = a[sdm["i"]], b[sdm["j"]], va[sdm["i"]]
        along, across = geometry.decompose(p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1])
        keep = np.abs(across) < 0.4 * spacing
        if keep.sum() < 5:
            continue
        q = along[keep] / v0[keep]
        out[t + 1], _ = _peak(q, -1.0, 3.0, 0.01, 0.04, prior=1.0)
    return out


def _track_scales(steps, geometry, profile, spacing) -> dict:
    """Least-squares ``a_t`` of the linked steps against ``profile`` (fast strips only)."""
    x0, y0, x1, y1, t0 = steps
    vmax = float(np.max(np.abs(profile.v[profile.valid]))) if profile.valid.any() else 0.0
    if vmax < 0.1 * spacing or t0.size == 0:
        return {}
    v = profile(geometry.wall_distance(x0, y0))
    along, _ = geometry.decompose(x0, y0, x1, y1)
    fast = _fast(v, vmax)
    df = pd.DataFrame({"t": t0[fast], "v": v[fast], "a": along[fast]})
    df["q"] = df["a"] / df["v"]
    med = df.groupby("t")["q"].transform("median")
    df = df[np.abs(df["a"] - med * df["v"]) < 0.4 * spacing]  # drop mislinks
    sums = df.assign(va=df["v"] * df["a"], vv=df["v"] ** 2).groupby("t")[["va", "vv"]].sum()
    return {int(t) + 1: float(r.va / r.vv) for t, r in sums.iterrows() if r.vv > 0}


def _track_profile(steps, geometry: FlowGeometry, spacing: float, *, strip: float,
                   scales=None, min_count: int = 10) -> FlowProfile:
    x0, y0, x1, y1, t0 = steps
    along, _ = geometry.decompose(x0, y0, x1, y1)
    sc = _scale_of(scales, t0)
    n0 = geometry.wall_distance(x0, y0)
    if along.size == 0:
        return FlowProfile(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1, bool), "tracks")
    edges = np.arange(math.floor(n0.min() / strip) * strip, n0.max() + strip, strip)
    k = np.digitize(n0, edges) - 1
    nc = 0.5 * (edges[1:] + edges[:-1])
    v = np.zeros(nc.size)
    cnt = np.zeros(nc.size)
    for i in range(nc.size):
        sel = k == i
        vals, a = along[sel], sc[sel]
        if vals.size >= min_count:
            # least squares of along = a_t * P with the mislinks trimmed
            p0 = np.sum(a * vals) / max(np.sum(a * a), 1e-12)
            ok = np.abs(vals - a * p0) < 0.4 * spacing
            if np.sum(a[ok] ** 2) > 0:
                v[i], cnt[i] = np.sum(a[ok] * vals[ok]) / np.sum(a[ok] ** 2), ok.sum()
    return FlowProfile(n=nc, v=v, count=cnt, valid=cnt >= min_count,
                       method="linked steps (trimmed least squares)")


def _pair_field(features, spacing, cell):
    """Coarse 2-D displacement field: per cell, the peak of the pair histogram."""
    rmax = 1.6 * spacing
    p0, p1 = _pairs(features, rmax)
    d = p1 - p0
    ij = np.floor((p0 - p0.min(axis=0)) / cell).astype(int)
    keys = ij[:, 0] * 100000 + ij[:, 1]
    pos, vec, w = [], [], []
    binw = 0.02 * spacing
    nb = int(round(2 * rmax / binw)) // 2 * 2 + 1
    for key in np.unique(keys):
        sel = keys == key
        if sel.sum() < 30:
            continue
        h, ex, ey = np.histogram2d(d[sel, 0], d[sel, 1], bins=nb,
                                   range=[[-rmax, rmax], [-rmax, rmax]])
        hs = gaussian_filter(h, 0.04 * spacing / binw, mode="constant")
        a, b = np.unravel_index(int(np.argmax(hs)), hs.shape)
        u = np.array([0.5 * (ex[a] + ex[a + 1]), 0.5 * (ey[b] + ey[b + 1])])
        pos.append(p0[sel].mean(axis=0))
        vec.append(u)
        w.append(sel.sum())
    return np.array(pos), np.array(vec), np.array(w, dtype=float)


def _step_field(steps, cell):
    x0, y0, x1, y1 = steps[:4]
    p = np.stack([x0, y0], axis=1)
    ij = np.floor((p - p.min(axis=0)) / cell).astype(np.int64)
    key = ij[:, 0] * 1_000_003 + ij[:, 1]
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    def mean(a):
        return np.bincount(inv, weights=a, minlength=uk.size) / cnt
    pts = np.stack([mean(0.5 * (x0 + x1)), mean(0.5 * (y0 + y1))], axis=1)
    u = np.stack([mean(x1 - x0), mean(y1 - y0)], axis=1)
    ok = cnt >= 10
    return pts[ok], u[ok], (cnt * np.hypot(u[:, 0], u[:, 1]) ** 2)[ok]


def _extent(x, y):
    return float(max(np.ptp(x), np.ptp(y), 1.0))


def _fit_center(pts, u, w, *, extent):
    """Weighted least-squares point where all perpendiculars to the flow meet.

    Minimises ``sum w (e . (p - c))**2`` with ``e`` the unit flow direction at
    ``p``.  Returns ``(None, diag)`` if the centre is ill-determined (farther
    than 100 image sizes, i.e. no measurable curvature).
    """
    e = u / np.hypot(u[:, 0], u[:, 1])[:, None]
    a = (w[:, None, None] * e[:, :, None] * e[:, None, :]).sum(axis=0)
    b = (w[:, None] * e * np.sum(e * pts, axis=1)[:, None]).sum(axis=0)
    cond = float(np.linalg.cond(a))
    diag = {"n": int(len(u)), "condition": cond}
    if not np.isfinite(cond) or cond > 1e8:
        return None, diag | {"reason": "flow directions all parallel"}
    c = np.linalg.solve(a, b)
    res = np.sum(e * (pts - c), axis=1)
    diag["rms_residual_px"] = float(np.sqrt(np.average(res**2, weights=w)))
    dist = float(np.hypot(*(c - pts.mean(axis=0))))
    if dist > 100 * extent:
        return None, diag | {"reason": f"centre {dist:.0f} px away: no curvature"}
    return (float(c[0]), float(c[1])), diag


def estimate_geometry(features, *, grain_diameter: float, spacing: float | None = None,
                      center=None, inner_radius=None, steps=None):
    """Estimate the flow geometry from located features (px).

    Given values are kept.  A missing centre comes from the flow field: from
    the linked ``steps`` when given (chords perpendicular to the radius,
    :func:`granshear.measure.geometry.estimate_center`), else from the
    coarse pair-displacement field.  If the flow directions span less than
    3 degrees no curvature is detectable and a linear geometry is returned.
    A missing inner radius: the innermost grains touch the wall.

    Returns
    -------
    geometry : FlowGeometry
    diagnostics : dict
    """
    D = require_positive(grain_diameter, "grain_diameter")
    spacing = spacing or D
    diag: dict = {}
    source = {"center": "given" if center is not None else "estimated",
              "inner_radius": "given" if inner_radius is not None else "estimated"}
    x = features["x"].to_numpy(dtype=float)
    y = features["y"].to_numpy(dtype=float)
    if center is None:
        if steps is not None:
            # average the steps in small cells first: a noisy chord direction
            # would bias a per-step fit (errors in variables)
            pts, u, wts = _step_field(steps, 2 * spacing)
            diag["center_method"] = "linked steps averaged in 2-spacing cells"
        else:
            pts, u, cnt = _pair_field(features, spacing, 4 * spacing)
            wts = cnt * np.hypot(u[:, 0], u[:, 1]) ** 2 if len(u) else cnt
            diag["center_method"] = "pair-displacement field"
        speed = np.hypot(u[:, 0], u[:, 1]) if len(u) else np.array([])
        moving = speed > 0.05 * spacing
        if moving.sum() < 3:
            msg = ("cannot estimate the flow geometry: no detectable flow in the movie; "
                   "pass --center CX CY --inner-radius R")
            raise InputDataError(msg)
        ang = np.arctan2(u[moving, 1], u[moving, 0])
        # direction spread, with the sign of each vector aligned to the mean
        ref = np.angle(np.sum(wts[moving] * np.exp(2j * ang))) / 2
        dang = np.angle(np.exp(1j * (ang - ref)))
        dang = np.where(dang > np.pi / 2, dang - np.pi, np.where(dang < -np.pi / 2,
                                                                  dang + np.pi, dang))
        spread = float(np.degrees(np.sqrt(np.average(dang**2, weights=wts[moving]))))
        diag["direction_spread_deg"] = spread
        cen = None
        if spread >= 3.0:
            cen, cdiag = _fit_center(pts[moving], u[moving], wts[moving], extent=_extent(x, y))
            diag["center_fit"] = cdiag
        if cen is None:
            e = np.array([math.cos(ref), math.sin(ref)])
            nrm = np.array([-e[1], e[0]])
            proj = pts[moving] @ nrm
            # the normal points away from the fast side (the moving wall)
            if np.corrcoef(proj, speed[moving])[0, 1] > 0:
                e = -e
                nrm = -nrm
            R = (float(np.quantile(x * nrm[0] + y * nrm[1], 0.001)) - 0.5 * D
                 if inner_radius is None else float(inner_radius))
            diag["kind"] = "linear (no curvature detected)"
            return FlowGeometry("linear", None, R, (float(e[0]), float(e[1])),
                                source | {"direction": "estimated"}), diag
        center = cen
    cx, cy = map(float, center)
    if inner_radius is None:
        r = np.hypot(x - cx, y - cy)
        R = float(np.quantile(r, 0.001)) - 0.5 * D  # innermost grains touch the wall
        diag["inner_radius_fit"] = {"method": "0.1% quantile of grain radii - d/2",
                                    "r_min": float(r.min())}
    else:
        R = float(inner_radius)
    diag["kind"] = "circular"
    return FlowGeometry("circular", (cx, cy), float(R), None, source), diag


# ----------------------------------------------------------------------------- link
def _predictor(geometry: FlowGeometry, profile: FlowProfile, scales=None):
    scales = scales or {}

    def predict(t, points):
        pos = np.array([p.pos for p in points], dtype=float).reshape(-1, 2)
        if pos.size == 0:
            return pos
        v = scales.get(int(t), 1.0) * profile(geometry.wall_distance(pos[:, 0], pos[:, 1]))
        x, y = geometry.displace(pos[:, 0], pos[:, 1], v)
        return np.stack([x, y], axis=1)

    return predict


@contextlib.contextmanager
def _quiet_trackpy():
    """trackpy installs its own INFO handler at import and logs every frame;
    silence it for the duration of one call and restore its level after."""
    lg = logging.getLogger("trackpy")
    old = lg.level
    lg.setLevel(max(old, logging.WARNING))
    try:
        yield
    finally:
        lg.setLevel(old)


def _trackpy_link(features, search_range, predictor=None, memory=0):
    import trackpy

    f = features.drop(columns=["particle"], errors="ignore")
    with warnings.catch_warnings(), _quiet_trackpy():
        warnings.simplefilter("ignore")
        return trackpy.link(f, search_range, pos_columns=["x", "y"], memory=memory,
                            predictor=predictor, adaptive_stop=0.2 * search_range,
                            adaptive_step=0.9)


def link_plain(features: pd.DataFrame, search_range: float, *, memory: int = 0) -> pd.DataFrame:
    """Plain trackpy linking (no prediction), for comparison."""
    require_positive(search_range, "search_range")
    return _trackpy_link(features, search_range, None, memory)


def link_diagnostics(tracks, geometry: FlowGeometry | None, profile: FlowProfile | None,
                     spacing: float, scales: dict | None = None) -> dict:
    """Link quality: fraction linked, long steps, residual after the prediction.

    ``fraction_linked``: features in all but the last frame whose particle is
    found in the next frame.  ``fraction_steps_over_half_spacing``: raw steps
    longer than half a grain spacing (a link a nearest-neighbour tracker would
    be unsure of).  ``residual_rms_px`` / ``residual_rms_spacing``: RMS of the
    step minus the predicted displacement (2-D), the prediction being
    ``scales[t + 1] * profile`` for a step leaving frame ``t``.
    """
    x0, y0, x1, y1, t0 = _steps(tracks)
    last = tracks["frame"].max()
    n_cand = int((tracks["frame"] < last).sum())
    step = np.hypot(x1 - x0, y1 - y0)
    out = {"n_features": int(len(tracks)), "n_steps": int(step.size),
           "n_tracks": int(tracks["particle"].nunique()),
           "fraction_linked": float(step.size / n_cand) if n_cand else 0.0,
           "fraction_steps_over_half_spacing": float((step > 0.5 * spacing).mean())
           if step.size else 0.0}
    if geometry is not None and profile is not None and step.size:
        v = _scale_of(scales, t0) * profile(geometry.wall_distance(x0, y0))
        px, py = geometry.displace(x0, y0, v)
        res = np.hypot(x1 - px, y1 - py)
        out["residual_rms_px"] = float(np.sqrt(np.mean(res**2)))
        out["residual_rms_spacing"] = out["residual_rms_px"] / spacing
    return out


@dataclass
class LinkResult:
    """Outcome of :func:`link_flow`.

    Attributes
    ----------
    tracks : DataFrame
        Features with a ``particle`` column (trackpy schema), px.
    geometry : FlowGeometry
    profile : FlowProfile
        Final flow estimate (from the linked steps).
    history : list of dict
        Per iteration: the flow estimate used for the prediction, the change
        of the prediction it led to, and the link diagnostics.
    diagnostics : dict
        Link quality of the final tracks (see :func:`link_diagnostics`) and
        geometry estimation details.
    success : bool
        True if the prediction converged (changed by < ``tol`` spacings).
    message : str
    """

    tracks: pd.DataFrame
    geometry: FlowGeometry
    profile: FlowProfile
    history: list
    diagnostics: dict
    success: bool
    message: str


def link_flow(features: pd.DataFrame, *, grain_diameter: float, spacing: float | None = None,
              center=None, inner_radius=None, search_range: float | None = None,
              iterations: int = 3, tol: float = 0.02, strip: float = 0.25) -> LinkResult:
    """Link features into tracks with a flow-predicted, iterated linker.

    Parameters
    ----------
    features : DataFrame
        ``frame``, ``x``, ``y`` (px), e.g. from :func:`locate_frames`.
    grain_diameter : float
        Grain diameter, px.
    spacing : float, optional
        Typical distance between neighbouring grains, px; default the median
        nearest-neighbour distance of the features.
    center, inner_radius : optional
        Cell geometry in px; estimated when missing (see :func:`estimate_geometry`).
    search_range : float, optional
        Search radius in the co-moving frame, px (default half a spacing).
    iterations : int
        Maximum number of trackpy links (>= 1).
    tol : float
        Stop when the predicted displacement changes by less than ``tol``
        spacings (RMS over the features), or by less than 0.1 spacing for
        99 % of them (such changes cannot alter a link within a search radius
        of half a spacing).
    strip : float
        Width of the wall-parallel strips of the flow profile, grain diameters.

    Returns
    -------
    LinkResult
    """
    D = require_positive(grain_diameter, "grain_diameter", "give it in px (--grain-diameter)")
    for c in ("frame", "x", "y"):
        if c not in features.columns:
            msg = f"features lack column {c!r}; expected trackpy's schema (frame, x, y)"
            raise InputDataError(msg)
    iterations = int(iterations)
    if iterations < 1:
        msg = f"iterations must be >= 1, got {iterations}"
        raise InvalidParameterError(msg)
    if spacing is None:
        g = _frame_groups(features)
        ds = []
        for t in list(g)[:: max(1, len(g) // 5)][:5]:
            if len(g[t]) > 1:
                dd, _ = cKDTree(g[t]).query(g[t], k=2)
                ds.append(dd[:, 1])
        spacing = float(np.median(np.concatenate(ds))) if ds else D
    spacing = require_positive(spacing, "spacing")
    sr = 0.5 * spacing if search_range is None else require_positive(search_range,
                                                                      "search_range")
    geometry, gdiag = estimate_geometry(features, grain_diameter=D, spacing=spacing,
                                        center=center, inner_radius=inner_radius)
    profile = _pair_profile(features, geometry, spacing, strip=2 * strip * D)
    scales = _pair_scales(features, geometry, profile, spacing)
    fx = features["x"].to_numpy(dtype=float)
    fy = features["y"].to_numpy(dtype=float)
    ft = features["frame"].to_numpy()

    def predicted(geom, prof, sc):
        v = _scale_of(sc, ft) * prof(geom.wall_distance(fx, fy))
        return np.stack(geom.displace(fx, fy, v))

    history = []
    success = False
    tracks = None
    for it in range(iterations):
        tracks = _trackpy_link(features, sr, _predictor(geometry, profile, scales))
        steps = _steps(tracks)
        entry = {"iteration": it + 1, "geometry": geometry.as_dict(),
                 "flow_used": profile.summary(D), "speed_scale_used": _scale_summary(scales),
                 "link": link_diagnostics(tracks, geometry, profile, spacing, scales)}
        new_geom = geometry
        if center is None or inner_radius is None:
            new_geom, gd = estimate_geometry(
                features, grain_diameter=D, spacing=spacing, steps=steps, center=center,
                inner_radius=inner_radius)
            if new_geom.kind != geometry.kind:  # keep the first decision
                new_geom = geometry
            else:
                gdiag = gdiag | {"refined_from_tracks": gd}
        new_profile = _track_profile(steps, new_geom, spacing, strip=strip * D, scales=scales)
        new_scales = _track_scales(steps, new_geom, new_profile, spacing) if scales else {}
        old = predicted(geometry, profile, scales)
        new = predicted(new_geom, new_profile, new_scales)
        dist = np.sqrt(np.sum((new - old) ** 2, axis=0)) / spacing
        change = float(np.sqrt(np.mean(dist**2)))
        p99 = float(np.quantile(dist, 0.99)) if dist.size else 0.0
        entry["prediction_change_spacing"] = change
        entry["prediction_change_p99_spacing"] = p99
        history.append(entry)
        geometry, profile, scales = new_geom, new_profile, new_scales
        # links only change when predictions move by a fair part of the
        # 0.5-spacing search radius; 0.1 spacing for 99 % of grains is safe
        if change < tol or p99 < 0.1:
            success = True
            break
    msg = (f"prediction converged after {len(history)} link(s)" if success else
           f"prediction still changed by {history[-1]['prediction_change_spacing']:.3f} "
           f"spacings after {iterations} links (tol {tol})")
    diag = link_diagnostics(tracks, geometry, profile, spacing, scales)
    ss = _scale_summary(scales)
    mean_scale = ss.get("mean", 1.0)
    diag.update({"spacing_px": spacing, "search_range_px": sr, "n_links": len(history),
                 "geometry": geometry.as_dict(), "geometry_estimation": gdiag,
                 "flow": profile.summary(D, scale=mean_scale), "speed_scale": ss})
    return LinkResult(tracks=tracks, geometry=geometry, profile=profile, history=history,
                      diagnostics=diag, success=success, message=msg)


def locate_diagnostics(features: pd.DataFrame) -> dict:
    """Features per frame and a pixel-locking check.

    ``subpixel_mid_fraction``: fraction of ``x`` and ``y`` whose fractional
    part lies in [0.25, 0.75), over 0.5.  1 means no pixel locking; well below
    1 means centroids are pulled to pixel centres (a mask too small for the
    blobs; try a larger ``--diameter``), which biases small displacements.
    """
    per_frame = features.groupby("frame").size()
    frac = np.concatenate([np.mod(features["x"].to_numpy(), 1.0),
                           np.mod(features["y"].to_numpy(), 1.0)])
    mid = float(((frac >= 0.25) & (frac < 0.75)).mean() / 0.5) if frac.size else float("nan")
    return {"n_frames_with_features": int(per_frame.size),
            "features_per_frame_median": float(per_frame.median()),
            "features_per_frame_min": int(per_frame.min()),
            "subpixel_mid_fraction": mid}


# ----------------------------------------------------------------------------- wrapper
@dataclass
class TrackResult:
    """Outcome of :func:`track_movie`: tracks (trackpy schema, px) and how they were made."""

    tracks: pd.DataFrame
    locate: LocateParameters
    link: LinkResult | None
    parameters: dict
    diagnostics: dict


def track_movie(source, diameter: float, *, grain_diameter: float | None = None,
                center=None, inner_radius=None, minmass=None, separation=None,
                noise_size=None, smoothing_size=None, search_range=None,
                iterations: int = 3, link: str = "flow", processes: int = 1,
                progress: bool = True) -> TrackResult:
    """Locate and link the grains of a movie (the convenience wrapper).

    Parameters
    ----------
    source : path, Movie or array
        The movie (see :func:`granshear.measure.reading.open_movie`).
    diameter : float
        Grain image diameter, px (the only required parameter).
    grain_diameter : float, optional
        Grain diameter for the geometry, px (default ``diameter``).
    center, inner_radius : optional
        Cell geometry, px; estimated from the flow when missing.
    minmass, separation, noise_size, smoothing_size : optional
        Override the derived locate parameters.
    search_range : float, optional
        ``link="flow"``: search radius in the co-moving frame (default half a
        spacing); ``link="plain"``: trackpy's search range (default 0.8 d).
    iterations : int
        Maximum number of link passes for ``link="flow"``.
    link : {"flow", "plain"}
    processes : int
        Worker processes for locating.
    progress : bool
        Progress bar on stderr.
    """
    if link not in ("flow", "plain"):
        msg = f"link must be 'flow' or 'plain', got {link!r}"
        raise InvalidParameterError(msg)
    owned = not isinstance(source, Movie)
    movie = open_movie(source)
    n = len(movie)
    sample = [movie[i] for i in sorted({0, n // 2, n - 1})]
    lp = default_locate_parameters(sample, diameter, separation=separation, minmass=minmass,
                                   noise_size=noise_size, smoothing_size=smoothing_size)
    del sample
    features = locate_frames(movie, lp, processes=processes, progress=progress)
    D = float(grain_diameter) if grain_diameter is not None else lp.grain_image_diameter
    params = {"movie": str(movie.path) if movie.path else "<array>", "n_frames": n,
              "frame_shape": list(movie.frame_shape), "diameter": float(diameter),
              "grain_diameter": D, "locate": asdict(lp), "link": link,
              "center": None if center is None else [float(c) for c in center],
              "inner_radius": inner_radius, "search_range": search_range,
              "iterations": iterations, "processes": processes}
    if link == "plain":
        sr = 0.8 * D if search_range is None else search_range
        tracks = link_plain(features, sr)
        diag = link_diagnostics(tracks, None, None, D) | {"search_range_px": sr}
        lr = None
    else:
        lr = link_flow(features, grain_diameter=D, center=center, inner_radius=inner_radius,
                       search_range=search_range, iterations=iterations)
        tracks, diag = lr.tracks, lr.diagnostics | {"history": lr.history,
                                                     "success": lr.success,
                                                     "message": lr.message}
    diag["locate"] = locate_diagnostics(features)
    cols = [c for c in FEATURE_COLUMNS if c in tracks.columns]
    tracks = tracks[cols + [c for c in tracks.columns if c not in cols]]
    tracks = tracks.sort_values(["frame", "particle"], ignore_index=True)
    if owned:
        movie.close()
    return TrackResult(tracks=tracks, locate=lp, link=lr, parameters=params, diagnostics=diag)


TABLE_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}


def table_format(path) -> str:
    """``"csv"`` or ``"parquet"`` from the file extension of ``path``."""
    from pathlib import Path

    suffix = Path(path).suffix.lower()
    if suffix not in TABLE_SUFFIXES:
        msg = (f"output {str(path)!r}: unknown table format {suffix!r}; use one of "
               f"{', '.join(TABLE_SUFFIXES)}")
        raise InvalidParameterError(msg)
    return TABLE_SUFFIXES[suffix]


def write_tracks(tracks: pd.DataFrame, path, *, force: bool = False):
    """Write a track table atomically as CSV or Parquet (chosen by extension)."""
    from ..io import atomic_output

    fmt = table_format(path)
    if fmt == "csv":
        with atomic_output(path, force=force, mode="w", name="tracks") as fh:
            tracks.to_csv(fh, index=False)
    else:
        with atomic_output(path, force=force, mode=None, name="tracks") as tmp:
            tracks.to_parquet(tmp, index=False)
    return path


def read_tracks(path) -> pd.DataFrame:
    """Read a track table written by :func:`write_tracks`."""
    fmt = table_format(path)
    try:
        return pd.read_csv(path) if fmt == "csv" else pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        msg = f"cannot read track table {str(path)!r}: {exc}"
        raise InputDataError(msg) from exc
