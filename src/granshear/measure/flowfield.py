"""The mean flow before and between links: geometry, profile, per-frame speed.

Everything here works on located features (or linked steps) in px and
frames.  The central tool is the histogram of feature-pair displacements
between successive frames: a grain's own displacement gives a sharp peak,
pairs with its neighbours broad ones, because the packing is disordered.  In
strips parallel to the wall it gives the flow profile ``V(n)``; on a coarse
2-D grid the flow direction field, whose perpendiculars meet at the cell
centre; per frame pair, in the fast strips, the factor ``a_t`` by which the
flow is faster or slower than its profile (stick-slip).

Public API
----------
FlowGeometry
    Circular (centre, inner radius) or linear (direction, wall offset).
FlowProfile
    Speed along the flow in strips of wall distance (px/frame).
estimate_geometry
    Geometry from features (pair field) or from linked steps.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter, gaussian_filter1d
from scipy.spatial import cKDTree

from ..errors import InputDataError
from ..units import require_positive

__all__ = ["FlowGeometry", "FlowProfile", "estimate_geometry"]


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
            dx, dy = x - cx, y - cy
            e = np.exp(1j * v / np.maximum(np.hypot(dx, dy), 1e-9))
            # modulus and rotation in real arithmetic: numpy's complex abs/product
            # (|z| and z * e) gave results that depended on the position in the
            # array, so a prediction depended on where a window of frames began
            # (tests/measure/test_streamlink.py)
            return dx * e.real - dy * e.imag + cx, dx * e.imag + dy * e.real + cy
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


def _pairs(features, rmax, max_pairs_frames=40, *, groups=None):
    """All (start, end) feature pairs closer than ``rmax`` in successive frames
    (the more mobile frame pairs, at most ``max_pairs_frames``).  ``groups``: the
    positions per frame (a mapping frame -> (n, 2) array) instead of ``features``."""
    g = _frame_groups(features) if groups is None else groups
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


def _strips(n0, strip):
    """Strip index of each wall distance ``n0`` and the strips' centres (strips of width
    ``strip`` on a grid through 0, from the nearest to the farthest point)."""
    edges = np.arange(math.floor(n0.min() / strip) * strip, n0.max() + strip, strip)
    return np.digitize(n0, edges) - 1, 0.5 * (edges[1:] + edges[:-1])


def _pair_profile(features, geometry: FlowGeometry, spacing: float, *, strip: float,
                  min_count: int = 20, groups=None) -> FlowProfile:
    rmax = 1.6 * spacing
    p0, p1 = _pairs(features, rmax, groups=groups)
    along, across = geometry.decompose(p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1])
    n0 = geometry.wall_distance(p0[:, 0], p0[:, 1])
    keep = np.abs(across) < 0.4 * spacing
    along, n0 = along[keep], n0[keep]
    k, nc = _strips(n0, strip)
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


def _vmax(profile) -> float:
    return float(np.max(np.abs(profile.v[profile.valid]))) if profile.valid.any() else 0.0


def _pair_scale(a, b, geometry, profile, spacing, vmax):
    """``a_t`` of one frame pair (positions of frames t and t + 1), or None (too few fast
    grains)."""
    rmax = 1.6 * spacing
    va = profile(geometry.wall_distance(a[:, 0], a[:, 1]))
    fast = _fast(va, vmax)
    if fast.sum() < 5:
        return None
    a, va = a[fast], va[fast]
    sdm = cKDTree(a).sparse_distance_matrix(cKDTree(b), rmax, output_type="ndarray")
    p0, p1, v0 = a[sdm["i"]], b[sdm["j"]], va[sdm["i"]]
    along, across = geometry.decompose(p0[:, 0], p0[:, 1], p1[:, 0], p1[:, 1])
    keep = np.abs(across) < 0.4 * spacing
    if keep.sum() < 5:
        return None
    q = along[keep] / v0[keep]
    return _peak(q, -1.0, 3.0, 0.01, 0.04, prior=1.0)[0]


def _pair_scales(features, geometry, profile, spacing) -> dict:
    """Per frame pair, the factor ``a_t`` of the flow relative to ``profile``.

    For pairs starting where the profile is fast (>= 0.3 of its maximum),
    ``q = along / V(n)`` peaks at ``a_t`` (own displacement; neighbours give
    ``a_t +- spacing / V``, far away).  Keys are the frame the step arrives
    in (what trackpy passes to the predictor); missing keys mean 1.
    """
    vmax = _vmax(profile)
    if vmax < 0.1 * spacing:  # too slow everywhere to tell sticking from flowing
        return {}
    g = _frame_groups(features)
    out = {}
    for t in sorted(g):
        if t + 1 in g:
            a_t = _pair_scale(g[t], g[t + 1], geometry, profile, spacing, vmax)
            if a_t is not None:
                out[t + 1] = a_t
    return out


def _track_scales(steps, geometry, profile, spacing) -> dict:
    """Least-squares ``a_t`` of the linked steps against ``profile`` (fast strips only)."""
    x0, y0, x1, y1, t0 = steps
    vmax = _vmax(profile)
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
    k, nc = _strips(n0, strip)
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


def _pair_field(features, spacing, cell, *, groups=None):
    """Coarse 2-D displacement field: per cell, the peak of the pair histogram."""
    rmax = 1.6 * spacing
    p0, p1 = _pairs(features, rmax, groups=groups)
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

    Given values are kept.  A missing centre comes from the flow field: the
    point where the perpendiculars to the local flow direction meet (weighted
    least squares), the directions taken from the linked ``steps`` averaged
    in 2-spacing cells when given, else from the coarse pair-displacement
    field of the mobile frame pairs.  If the flow directions span less than
    3 degrees no curvature is detectable and a linear geometry is returned.
    A missing inner radius: the innermost grains touch the wall.

    Returns
    -------
    geometry : FlowGeometry
    diagnostics : dict
    """
    D = require_positive(grain_diameter, "grain_diameter")
    spacing = spacing or D
    x = features["x"].to_numpy(dtype=float)
    y = features["y"].to_numpy(dtype=float)

    def field():
        if steps is not None:
            # average the steps in small cells first: a noisy chord direction
            # would bias a per-step fit (errors in variables)
            pts, u, wts = _step_field(steps, 2 * spacing)
            return pts, u, wts, "linked steps averaged in 2-spacing cells"
        pts, u, cnt = _pair_field(features, spacing, 4 * spacing)
        wts = cnt * np.hypot(u[:, 0], u[:, 1]) ** 2 if len(u) else cnt
        return pts, u, wts, "pair-displacement field"

    def low(fn):
        v = fn(x, y)
        return float(np.quantile(v, 0.001)), float(v.min())

    return _geometry_from(D, spacing, center, inner_radius, field, low, lambda: _extent(x, y))


def _geometry_from(D, spacing, center, inner_radius, field, low, extent):
    """:func:`estimate_geometry` given how to get its data: ``field()`` -> ``(points, flow
    vectors, weights, method)``; ``low(fn)`` -> (0.1 % quantile, minimum) of ``fn(x, y)``
    over all features; ``extent()`` -> the larger side of their bounding box, px."""
    diag: dict = {}
    source = {"center": "given" if center is not None else "estimated",
              "inner_radius": "given" if inner_radius is not None else "estimated"}
    if center is None:
        pts, u, wts, diag["center_method"] = field()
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
            cen, cdiag = _fit_center(pts[moving], u[moving], wts[moving], extent=extent())
            diag["center_fit"] = cdiag
        if cen is None:
            e = np.array([math.cos(ref), math.sin(ref)])
            nrm = np.array([-e[1], e[0]])
            proj = pts[moving] @ nrm
            # the normal points away from the fast side (the moving wall)
            if np.corrcoef(proj, speed[moving])[0, 1] > 0:
                e = -e
                nrm = -nrm
            R = (low(lambda x, y: x * nrm[0] + y * nrm[1])[0] - 0.5 * D
                 if inner_radius is None else float(inner_radius))
            diag["kind"] = "linear (no curvature detected)"
            return FlowGeometry("linear", None, R, (float(e[0]), float(e[1])),
                                source | {"direction": "estimated"}), diag
        center = cen
    cx, cy = map(float, center)
    if inner_radius is None:
        q, r_min = low(lambda x, y: np.hypot(x - cx, y - cy))
        R = q - 0.5 * D  # innermost grains touch the wall
        diag["inner_radius_fit"] = {"method": "0.1% quantile of grain radii - d/2",
                                    "r_min": r_min}
    else:
        R = float(inner_radius)
    diag["kind"] = "circular"
    return FlowGeometry("circular", (cx, cy), float(R), None, source), diag
