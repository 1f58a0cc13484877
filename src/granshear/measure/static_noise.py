r"""The outer wall's glued grains as the profiles' locating-noise reference.

The outer cylinder of the experiment is at rest and coated with glued grains (Bocquet
et al. 2001, Sec. III).  A camera that shows it sees them as features whose apparent
steps are pure locating noise: a step of a grain at rest measured with an error
:math:`e` per position is :math:`e_1 - e_0`, so over many steps

.. math:: \sigma_\mathrm{static}^2 = \tfrac12 \langle \Delta^2 \rangle

per coordinate (the mean step is zero and not subtracted), and the profiles subtract
:math:`2 \sigma_\mathrm{static}^2` from the variance of each velocity component
(``compute_profiles(noise_source="static")``).  docs/validation.md Sec. 10 (o) found the
reference right where the locator's own ``ep`` is far off (the paper's camera: `ep` 7-17
times the flowing grains' real noise, the static grains 1.2-2.0 times) and short of it on
a sharp rendered camera (0.33-0.67 times); Sec. 10 (p) puts it in the pipeline.

*The static features, found without the truth.*  Every threshold is a ratio to a
quantity measured on the same tracks, in grain diameters ``d`` and frames:

1. *the reference flow*: ``v_ref``, the mean along-flow step (d/frame) of the steps whose
   midpoint lies ``REF_ZONE`` = 0.75-2 d inside the outer wall's line ``y = gap`` (the
   slowest flowing grains, the static features' neighbours);
2. *the wall's band*: the far end of the empty band between the outer wall's features
   and the first flowing layer, measured on the features' density across the line
   (:func:`granshear.measure.walls.wall_features`, ``band_end_d``): a feature's mean
   ``y`` must lie within it of the line (either side);
3. *long enough*: a track's frames span at least ``MIN_TRAVEL / v_ref`` frames, the time
   in which the reference flow moves 0.1 d (so that "at rest" is measurable against it);
4. *at rest*: the least-squares slope of its along-flow arc length against the frame
   number is below ``STATIC_SPEED`` = 0.1 of ``v_ref`` in magnitude.

Only the rows within ``REACH`` (2.5 d) of the outer wall's line are used, so a track
file can be read for them alone (:func:`near_outer_wall`).  The noise is measured on the
steps the profiles use (consecutive frames of a track, each end's ``ep`` within the
profiles' bound), at the tracks' own frame interval; its error is a bootstrap over the
features (tracks).  Fewer than ``MIN_FEATURES`` features, or an error above
``MAX_REL_ERR`` of the value, is no reference: the result says why
(``success = False``, ``message``).

Public API
----------
static_wall_noise
    Track columns (px) -> :class:`StaticNoise`.
StaticNoise
    The features found, the thresholds, the noise per coordinate and its error.
near_outer_wall
    Which rows (px) :func:`static_wall_noise` reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InvalidParameterError
from .walls import wall_features

__all__ = ["MAX_REL_ERR", "MIN_FEATURES", "MIN_TRAVEL", "REACH", "REF_ZONE", "STATIC_SPEED",
           "StaticNoise", "near_outer_wall", "static_wall_noise"]

#: d inside the outer wall's line: the reference flowing grains' zone
REF_ZONE = (0.75, 2.0)
#: the static features' largest absolute mean speed, as a fraction of the reference flow's
STATIC_SPEED = 0.1
#: d: the reference flow moves at least this far during a static feature's track
MIN_TRAVEL = 0.1
#: fewest static grains for a reference
MIN_FEATURES = 5
#: largest bootstrap error of sigma_static^2 (mean of the two coordinates), relative
MAX_REL_ERR = 0.25
#: d: rows farther inside the outer wall's line than this are not read
REACH = REF_ZONE[1] + 0.5
#: fewest reference steps for a reference flow speed
MIN_REF_STEPS = 100
#: bootstrap replicates of the reported error
N_BOOT = 1000
#: d: static tracks whose mean positions lie this close are one grain's
SAME_GRAIN = 0.25


@dataclass
class StaticNoise:
    """The static wall's noise estimate.

    Attributes
    ----------
    success : bool
        True when the features make a reference (enough of them, error small enough).
    message : str
        Why not (one line, naming what is missing), or a summary.
    sigma2_radial, sigma2_tangential : float
        ``<step^2> / 2`` per coordinate, d^2 (across and along the flow); NaN without
        features.
    sigma2_radial_err, sigma2_tangential_err, sigma2_err : float
        Bootstrap errors over the features, d^2 (``sigma2_err``: of :attr:`sigma2`).
    n_features, n_grains, n_steps : int
        Static tracks, the grains they are (tracks whose mean positions lie within
        ``SAME_GRAIN`` d of each other: one grain's tracks at several phases of a strided
        table, or a track broken in two; the bootstrap resamples grains) and their steps.
    ep2 : float
        ``<(ep0^2 + ep1^2) / 2>`` of the same steps, d^2 (NaN without ``ep``).
    thresholds : dict
        The values the selection used: ``v_ref_d_per_frame``, ``ref_steps``,
        ``band_d``, ``min_span_frames``, ``max_speed_d_per_frame`` and the constants.
    particles : ndarray of int
        The static tracks' ``particle`` ids.
    """

    success: bool
    message: str
    sigma2_radial: float = math.nan
    sigma2_tangential: float = math.nan
    sigma2_radial_err: float = math.nan
    sigma2_tangential_err: float = math.nan
    sigma2_err: float = math.nan
    n_features: int = 0
    n_grains: int = 0
    n_steps: int = 0
    ep2: float = math.nan
    thresholds: dict[str, Any] = field(default_factory=dict)
    particles: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    _sums: np.ndarray | None = field(default=None, repr=False)  # per track: n, r^2, t^2

    @property
    def sigma2(self) -> float:
        """The mean of the two coordinates' ``sigma_static^2``, d^2: what the profiles
        subtract twice (docs/validation.md Sec. 10 (p) chose it over per-coordinate)."""
        return 0.5 * (self.sigma2_radial + self.sigma2_tangential)

    def replicates(self, n_boot: int, rng) -> np.ndarray:
        """``n_boot`` bootstrap replicates of :attr:`sigma2` (d^2), features resampled."""
        if self._sums is None:
            return np.full(int(n_boot), self.sigma2)
        return _boot(self._sums, int(n_boot), np.random.default_rng(rng))[2]

    def info(self) -> dict:
        """JSON-ready summary (for a sidecar)."""
        out = {"success": bool(self.success), "message": self.message,
               "n_features": int(self.n_features), "n_grains": int(self.n_grains),
               "n_steps": int(self.n_steps),
               "sigma2_static_d2": _f(self.sigma2), "sigma2_static_err_d2": _f(self.sigma2_err),
               "sigma2_radial_d2": _f(self.sigma2_radial),
               "sigma2_radial_err_d2": _f(self.sigma2_radial_err),
               "sigma2_tangential_d2": _f(self.sigma2_tangential),
               "sigma2_tangential_err_d2": _f(self.sigma2_tangential_err),
               "ep2_of_the_same_steps_d2": _f(self.ep2),
               "thresholds": {k: _f(v) if isinstance(v, float) else v
                              for k, v in self.thresholds.items()}}
        return out


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def near_outer_wall(x, y, *, center, inner_radius, grain_diameter, gap):
    """True for the positions (px) within ``REACH`` d inside the outer wall's line ``gap``
    (d) or beyond it: the rows :func:`static_wall_noise` uses."""
    cx, cy = (float(c) for c in center)
    yd = (np.hypot(np.asarray(x, float) - cx, np.asarray(y, float) - cy)
          - float(inner_radius)) / float(grain_diameter)
    return yd >= float(gap) - REACH


def static_wall_noise(frame, particle, x, y, *, center, inner_radius, grain_diameter, gap,
                      ep=None, max_ep=None, rng=None) -> StaticNoise:
    """The locating noise of the outer wall's glued grains, found without the truth.

    Parameters
    ----------
    frame, particle : array_like of int
        Track rows (trackpy schema), any order.
    x, y : array_like of float
        px.
    center : (float, float)
        The cell's axis in the image, px.
    inner_radius : float
        Radius of the inner wall's grain centres, px (``y = 0``).
    grain_diameter : float
        px.
    gap : float
        The outer wall's line, d from the inner one (the gap between the walls' grain
        centres; the profiles' ``y_max``).
    ep : array_like of float, optional
        The locator's error per position, px; with ``max_ep`` a step with an end beyond
        it (or not finite) is not used, as in the profiles.
    max_ep : float or None
        px.
    rng : numpy.random.Generator, int or None
        The bootstrap's random source.

    Returns
    -------
    StaticNoise
        ``success`` False (with the reason in ``message``) when there is no reference:
        no flowing grains 0.75-2 d inside the line, a record too short to tell rest from
        the flow next to the wall, fewer than ``MIN_FEATURES`` features, or an error
        above ``MAX_REL_ERR``.
    """
    D = float(grain_diameter)
    g = float(gap)
    if not (math.isfinite(D) and D > 0):
        msg = f"grain_diameter must be finite and > 0 (px), got {grain_diameter!r}"
        raise InvalidParameterError(msg)
    if not (math.isfinite(g) and g > 2 * REACH):
        msg = (f"gap (y_max, --y-max) must be the gap between the walls' grain centres in d, "
               f"> {2 * REACH:g}, got {gap!r}")
        raise InvalidParameterError(msg)
    cx, cy = (float(c) for c in center)
    R = float(inner_radius)
    frame = np.asarray(frame, np.int64)
    particle = np.asarray(particle, np.int64)
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    rows = near_outer_wall(x, y, center=(cx, cy), inner_radius=R, grain_diameter=D, gap=g)
    frame, particle, x, y = frame[rows], particle[rows], x[rows], y[rows]
    ep = None if ep is None else np.asarray(ep, float)[rows]
    th = {"ref_zone_d": list(REF_ZONE), "static_speed_of_v_ref": STATIC_SPEED,
          "min_travel_d": MIN_TRAVEL, "min_features": MIN_FEATURES,
          "max_rel_err": MAX_REL_ERR, "gap_d": g}
    if frame.size < 2:
        return StaticNoise(False, f"no track rows within {REACH:g} d of the outer wall's "
                           f"line y = {g:g} d (y_max): the tracks do not reach the outer "
                           "wall; check y_max (--y-max)", thresholds=th)
    order = np.lexsort((frame, particle))
    frame, particle, x, y = frame[order], particle[order], x[order], y[order]
    ep = None if ep is None else ep[order]
    mx, my = x - cx, y - cy
    yd = (np.hypot(mx, my) - R) / D
    # consecutive rows of a track; a step joins consecutive frames
    link = particle[1:] == particle[:-1]
    unit = link & (frame[1:] - frame[:-1] == 1)
    if ep is not None and max_ep is not None:
        good = np.isfinite(ep) & (ep <= float(max_ep))
        unit &= good[1:] & good[:-1]
    hx, hy = 0.5 * (mx[1:] + mx[:-1]), 0.5 * (my[1:] + my[:-1])
    hr = np.hypot(hx, hy)
    dx, dy = np.diff(x), np.diff(y)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = (hx * dy - hy * dx) / hr / D
        across = (hx * dx + hy * dy) / hr / D
    ymid = (hr - R) / D

    ref = unit & (ymid >= g - REF_ZONE[1]) & (ymid <= g - REF_ZONE[0])
    n_ref = int(np.count_nonzero(ref))
    th["ref_steps"] = n_ref
    if n_ref < MIN_REF_STEPS:
        return StaticNoise(False, f"only {n_ref} steps of flowing grains {REF_ZONE[0]:g}-"
                           f"{REF_ZONE[1]:g} d inside the outer wall's line y = {g:g} d "
                           f"(y_max; at least {MIN_REF_STEPS} needed for the reference flow): "
                           "the tracks do not reach the outer wall; check y_max (--y-max)",
                           thresholds=th)
    v_ref = abs(float(np.mean(along[ref])))
    th["v_ref_d_per_frame"] = v_ref

    # per track: rows, frames spanned, mean y, slope of the arc length against the frame
    start = np.flatnonzero(np.r_[True, ~link])
    tid = np.repeat(np.arange(start.size), np.diff(np.r_[start, frame.size]))
    ang = np.arctan2(my, mx)
    dth = np.where(link, (np.diff(ang) + np.pi) % (2 * np.pi) - np.pi, 0.0)
    arc = np.r_[0.0, np.cumsum(dth)]
    arc = (arc - arc[start][tid]) * (R / D + g)          # d along the wall's line
    n = np.bincount(tid).astype(float)
    f = frame - frame[start][tid]
    sf, sa = np.bincount(tid, f), np.bincount(tid, arc)
    sff, sfa = np.bincount(tid, f * f), np.bincount(tid, f * arc)
    with np.errstate(invalid="ignore", divide="ignore"):
        varf = sff / n - (sf / n) ** 2
        slope = (sfa / n - sf / n * sa / n) / varf
    span = np.r_[frame[start[1:] - 1], frame[-1]] - frame[start]
    ymean = np.bincount(tid, yd) / n

    wall_mask, winfo = wall_features(x, y, center=(cx, cy), inner_radius=R, grain_diameter=D,
                                     gap=g)
    band = float(winfo["outer"]["band_end_d"])
    min_span = MIN_TRAVEL / v_ref if v_ref > 0 else math.inf
    th.update(band_d=band, min_span_frames=min_span,
              max_speed_d_per_frame=STATIC_SPEED * v_ref,
              record_frames=int(frame.max() - frame.min()))
    in_band = np.abs(ymean - g) < band
    long_ = span >= min_span
    rest = np.abs(slope) < STATIC_SPEED * v_ref
    static = in_band & long_ & rest & (n >= 2)
    th["tracks_in_band"] = int(np.count_nonzero(in_band))
    th["tracks_in_band_long"] = int(np.count_nonzero(in_band & long_))
    ids = particle[start][static]
    k = int(static.sum())
    step_of = tid[1:]
    use = unit & static[step_of]
    # per grain (static tracks at one place: the phases of a strided table, a broken
    # track): steps, sum of across^2, along^2; the bootstrap resamples grains
    th["same_grain_d"] = SAME_GRAIN
    sums = np.zeros((0, 3))
    idx = np.flatnonzero(use)
    if k:
        sx, sy = np.bincount(tid, x) / n, np.bincount(tid, y) / n
        grain = _same_place(sx[static], sy[static], SAME_GRAIN * D)
        m = int(grain.max()) + 1
        t_of = grain[np.searchsorted(np.flatnonzero(static), step_of[idx])]
        sums = np.zeros((m, 3))
        sums[:, 0] = np.bincount(t_of, minlength=m)
        sums[:, 1] = np.bincount(t_of, across[idx] ** 2, minlength=m)
        sums[:, 2] = np.bincount(t_of, along[idx] ** 2, minlength=m)
        sums = sums[sums[:, 0] > 0]
    n_grains = int(sums.shape[0])
    if n_grains < MIN_FEATURES:
        why = (f"the record ({th['record_frames']} frames) is shorter than the "
               f"{min_span:.0f} frames in which the flow {REF_ZONE[0]:g}-{REF_ZONE[1]:g} d "
               f"inside the wall moves {MIN_TRAVEL:g} d"
               if th["record_frames"] < min_span else
               "the camera does not show the outer wall's glued grains")
        return StaticNoise(False, f"{n_grains} static grain(s) found (tracks at rest within "
                           f"{band:.3g} d of the outer wall's line y = {g:g} d, at least "
                           f"{min_span:.0f} frames long), {MIN_FEATURES} needed: {why}",
                           n_features=k, n_grains=n_grains, thresholds=th, particles=ids)
    n_steps = int(sums[:, 0].sum())
    ep2 = math.nan
    if ep is not None:
        e = ep[:-1][idx] ** 2 + ep[1:][idx] ** 2
        ep2 = float(np.mean(0.5 * e)) / D**2
    N = sums[:, 0].sum()
    s2r, s2t = sums[:, 1].sum() / (2 * N), sums[:, 2].sum() / (2 * N)
    br, bt, bm = _boot(sums, N_BOOT, np.random.default_rng(rng))
    res = StaticNoise(True, "", sigma2_radial=float(s2r), sigma2_tangential=float(s2t),
                      sigma2_radial_err=float(br.std(ddof=1)),
                      sigma2_tangential_err=float(bt.std(ddof=1)),
                      sigma2_err=float(bm.std(ddof=1)), n_features=k,
                      n_grains=n_grains,
                      n_steps=n_steps, ep2=ep2, thresholds=th, particles=ids, _sums=sums)
    rel = res.sigma2_err / res.sigma2 if res.sigma2 > 0 else math.inf
    if not rel <= MAX_REL_ERR:
        res.success = False
        res.message = (f"the {res.n_grains} static grains' noise is known to "
                       f"+-{rel:.0%} only (at most {MAX_REL_ERR:.0%}): too few steps or "
                       "features for a reference")
        return res
    res.message = (f"{res.n_features} static features of the outer wall ({res.n_grains} "
                   f"grains), {n_steps} steps: "
                   f"sigma_static^2 = {res.sigma2:.3g} +- {res.sigma2_err:.2g} d^2 (radial "
                   f"{s2r:.3g}, tangential {s2t:.3g})")
    return res


def _same_place(x, y, r):
    """Labels 0.. of the groups of points (px) joined by links shorter than ``r``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(np.c_[x, y]).query_pairs(r, output_type="ndarray")
    m = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(x.size, x.size))
    return connected_components(m, directed=False)[1]


def _boot(sums, n_boot, rng):
    """Bootstrap over grains of (radial, tangential, mean) sigma^2 from per-grain sums."""
    pick = rng.integers(0, sums.shape[0], size=(n_boot, sums.shape[0]))
    s = sums[pick].sum(axis=1)
    r, t = s[:, 1] / (2 * s[:, 0]), s[:, 2] / (2 * s[:, 0])
    return r, t, 0.5 * (r + t)
