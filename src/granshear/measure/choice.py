r"""Which refinement for this movie: ``fit`` or ``occlusion``, chosen from the movie alone.

:mod:`.refine` (``fit``) models touching spots that add; :mod:`.occlusion` models grains
that hide each other.  On the rendered DEM movies neither is right everywhere
(docs/validation.md Sec. 10 (i), (j)): ``fit`` leaves partly hidden grains' crescents,
whose noise its error ``ep`` does not follow, in the slow bins; ``occlusion`` fixes that
on a sharp camera but, on a blurred one, makes the steps noisier than its own ``ep``
says.  Both look at the same grains in the same frames, so their true steps are the
same, and the difference of their noise-corrected step variances is the difference of
the noise each leaves uncorrected:

.. math:: \Delta_{b,q} = \frac{\bigl[\mathrm{var}(s^{occ}_q) - 2\langle ep^2\rangle^{occ}\bigr]
          - \bigl[\mathrm{var}(s^{fit}_q) - 2\langle ep^2\rangle^{fit}\bigr]}
          {\mathrm{var}(s^{fit}_q)},

for the consecutive-frame steps ``s`` (where the noise weighs most) in bin ``b`` of the
distance from the wall (one grain diameter wide) and component ``q`` (along and across
the flow; the along-flow variance is taken about the bin's least-squares line, as in
:func:`granshear.measure.profiles.compute_profiles`), ``ep`` each end's error (steps with
an ``ep`` above ``max_ep`` or not finite are left out, as there).  The statistic is the
mean of :math:`\Delta` over the bins with enough steps and both components,

.. math:: S = \langle \Delta_{b,q} \rangle_{b,q},

with a block-bootstrap error over frames (both tables resampled with the same blocks).
``S`` > ``threshold``: the occlusion model adds noise its ``ep`` does not say, so ``fit``;
``S`` below it: ``occlusion``, unless the two refinements do not differ at all (the
features' median displacement between the two below ``min_shift`` grain diameters:
spots that never hide), where the simpler ``fit`` is kept.  The threshold and
``min_shift`` were fixed on the training movies before the held-out test
(``benchmarks/camera_refine_choice.py``), where the rule chose the better refinement on
one of three movies; with the profiles' ``ep`` correction, whose noise is the one ``S``
compares, ``refine="auto"`` had the smallest fluctuation errors of the twelve refinement x
noise pairs and is the pipeline's default (docs/validation.md Sec. 10 (j), (k)).

Public API
----------
RefineChoice
    The statistic, its error, the per-bin values and the decision.
choose_refinement
    ``S`` and the decision from the two refinements' tracks of the same frames.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..errors import InputDataError, InvalidParameterError

__all__ = ["MIN_SHIFT", "MIN_STEPS", "THRESHOLD", "RefineChoice", "choose_refinement"]

#: ``S`` above this: ``fit`` (fixed on the training movies, Sec. 10 (j))
THRESHOLD = 0.10
#: the features' median displacement between the two refinements (grain diameters)
#: below which they are taken as the same (spots that never hide): ``fit``
MIN_SHIFT = 0.005
#: steps a bin needs in both tables to count
MIN_STEPS = 200


@dataclass
class RefineChoice:
    """Outcome of :func:`choose_refinement`.

    Attributes
    ----------
    choice : {"fit", "occlusion"}
    statistic : float
        ``S``, the mean relative excess of the occlusion model's noise-corrected step
        variance over ``fit``'s (dimensionless; NaN if no bin had enough steps).
    statistic_err : float
        Its block-bootstrap standard error (over frames).
    threshold : float
    median_shift_px : float
        Median distance between the same feature's two refined positions (px).
    bins : list of dict
        Per bin: ``y`` (bin centre, grain diameters from the wall), the steps of each
        table, ``delta_par`` and ``delta_perp``.
    n_frames : int
        Frames of the tables compared.
    reason : str
        One line: why this choice.
    """

    choice: str
    statistic: float
    statistic_err: float
    threshold: float
    median_shift_px: float
    bins: list = field(default_factory=list)
    n_frames: int = 0
    reason: str = ""

    def as_dict(self) -> dict:
        """JSON-ready (the sidecar's ``refine_choice``)."""
        d = asdict(self)
        for k in ("statistic", "statistic_err", "median_shift_px"):
            d[k] = None if not np.isfinite(d[k]) else float(d[k])
        return d

    def summary(self) -> str:
        """The one line ``granshear track --refine auto`` prints."""
        err = f" +- {self.statistic_err:.3f}" if np.isfinite(self.statistic_err) else ""
        return (f"refine auto -> {self.choice}: S = {self.statistic:+.3f}{err} (threshold "
                f"{self.threshold:+.2f}; {len(self.bins)} bins, {self.n_frames} frames); "
                f"{self.reason}")


def _steps(t, geometry, D, max_ep):
    """Consecutive-frame steps: frame0, y (d), along, across (d), 2 ep^2 (d^2)."""
    t = t.sort_values(["particle", "frame"], kind="stable")
    p, f = t["particle"].to_numpy(), t["frame"].to_numpy()
    x, y = t["x"].to_numpy(float), t["y"].to_numpy(float)
    ep = t["ep"].to_numpy(float) if "ep" in t else np.zeros(len(t))
    ok = (p[1:] == p[:-1]) & (f[1:] == f[:-1] + 1)
    i0, i1 = np.flatnonzero(ok), np.flatnonzero(ok) + 1
    e0, e1 = ep[i0] / D, ep[i1] / D
    good = np.isfinite(e0) & np.isfinite(e1) & (e0 <= max_ep) & (e1 <= max_ep)
    i0, i1, e0, e1 = i0[good], i1[good], e0[good], e1[good]
    along, across = geometry.decompose(x[i0], y[i0], x[i1], y[i1])
    ym = geometry.wall_distance(0.5 * (x[i0] + x[i1]), 0.5 * (y[i0] + y[i1])) / D
    return f[i0], ym, along / D, across / D, e0**2 + e1**2


def _bin_vars(frame, ym, a, r, s2, b, blocks):
    """Per bootstrap replicate (rows) the bin's raw and corrected variances of both
    components: arrays (n_rep, 4) = raw_par, raw_perp, corr_par, corr_perp."""
    m = (ym >= b) & (ym < b + 1)
    fb, yb, ab, rb, sb = frame[m], ym[m], a[m], r[m], s2[m]
    out = []
    for w in blocks(fb):
        W = w.sum()
        if W < 5:
            out.append([np.nan] * 4)
            continue
        # weighted least-squares line in y for the along-flow component
        my = (w * yb).sum() / W
        dy = yb - my
        ma = (w * ab).sum() / W
        slope = (w * dy * (ab - ma)).sum() / max((w * dy * dy).sum(), 1e-300)
        res = ab - ma - slope * dy
        vpar = (w * res * res).sum() / (W - 2)
        mr = (w * rb).sum() / W
        vperp = (w * (rb - mr) ** 2).sum() / (W - 1)
        n2 = (w * sb).sum() / W
        out.append([vpar, vperp, vpar - n2, vperp - n2])
    return np.asarray(out)


def _median_shift(fit, occ):
    """Median distance (px) from each ``occlusion`` feature to the nearest ``fit`` feature
    of its frame (the same trackpy detection refined twice)."""
    d = []
    gf = fit.groupby("frame").indices
    xf, yf = fit["x"].to_numpy(float), fit["y"].to_numpy(float)
    xo, yo = occ["x"].to_numpy(float), occ["y"].to_numpy(float)
    for fr, io in list(occ.groupby("frame").indices.items())[:20]:
        jf = gf.get(fr)
        if jf is None or not len(jf):
            continue
        dd, _ = cKDTree(np.c_[xf[jf], yf[jf]]).query(np.c_[xo[io], yo[io]])
        d.append(dd)
    return float(np.median(np.concatenate(d))) if d else float("nan")


def choose_refinement(tracks_fit: pd.DataFrame, tracks_occlusion: pd.DataFrame, geometry, *,
                      grain_diameter: float, max_ep: float = 0.1,
                      threshold: float = THRESHOLD, min_shift: float = MIN_SHIFT,
                      min_steps: int = MIN_STEPS, n_boot: int = 200, n_blocks: int = 10,
                      rng=0) -> RefineChoice:
    """``fit`` or ``occlusion`` for a movie, from its two refinements' tracks.

    Parameters
    ----------
    tracks_fit, tracks_occlusion : DataFrame
        The same frames tracked with ``refine="fit"`` and ``refine="occlusion"``
        (trackpy schema: ``frame``, ``particle``, ``x``, ``y``, ``ep``; px).
    geometry : FlowGeometry
        The cell (:func:`granshear.measure.tracking.estimate_geometry`, or a link result's).
    grain_diameter : float
        px; the bins are one grain diameter wide.
    max_ep : float
        Steps with an end whose ``ep`` exceeds this (grain diameters) or is not finite
        are left out (``granshear.measure.profiles.MAX_EP``); ``inf`` keeps those
        with a finite ``ep``.
    threshold, min_shift : float
        ``S`` above ``threshold`` -> ``fit``; a median feature shift between the two
        below ``min_shift`` grain diameters -> ``fit`` (nothing hides).
    min_steps : int
        Steps a bin needs in both tables.
    n_boot, n_blocks : int
        Bootstrap replicates and blocks of frames (resampled alike for both tables).
    rng : int or Generator

    Returns
    -------
    RefineChoice
    """
    D = float(grain_diameter)
    if not (math.isfinite(D) and D > 0):
        raise InvalidParameterError(f"grain_diameter must be a positive number of px, "
                                    f"got {grain_diameter!r}")
    if not max_ep > 0:  # inf keeps every step, as in compute_profiles
        raise InvalidParameterError(f"max_ep must be > 0 grain diameters (inf: keep "
                                    f"every step), got {max_ep!r}")
    if int(n_boot) < 2 or int(n_blocks) < 2:
        raise InvalidParameterError(f"n_boot and n_blocks must be >= 2, got {n_boot!r} "
                                    f"and {n_blocks!r}")
    need = {"frame", "particle", "x", "y"}
    for name, t in (("tracks_fit", tracks_fit), ("tracks_occlusion", tracks_occlusion)):
        missing = need - set(t.columns)
        if missing:
            raise InputDataError(f"{name} lacks the columns {sorted(missing)}; give a track "
                                 "table in trackpy's schema")
    rng = np.random.default_rng(rng)
    shift = _median_shift(tracks_fit, tracks_occlusion)
    sf = _steps(tracks_fit, geometry, D, max_ep)
    so = _steps(tracks_occlusion, geometry, D, max_ep)
    frames = np.union1d(np.unique(sf[0]), np.unique(so[0]))
    n_frames = int(frames.size + 1) if frames.size else 0
    edges = np.quantile(frames, np.linspace(0, 1, n_blocks + 1)) if frames.size else None
    draws = [np.ones(n_blocks)] + [np.bincount(rng.integers(0, n_blocks, n_blocks),
                                               minlength=n_blocks) for _ in range(n_boot)]

    def blocks(fb):
        k = np.clip(np.searchsorted(edges, fb, side="right") - 1, 0, n_blocks - 1)
        for c in draws:
            yield c[k].astype(float)

    rows, deltas = [], []
    hi = int(np.floor(min(np.nanmax(sf[1], initial=0.0), np.nanmax(so[1], initial=0.0))))
    for b in range(max(hi, 0) + 1):
        nf = int(((sf[1] >= b) & (sf[1] < b + 1)).sum())
        no = int(((so[1] >= b) & (so[1] < b + 1)).sum())
        if nf < min_steps or no < min_steps:
            continue
        vf = _bin_vars(*sf, b, blocks)
        vo = _bin_vars(*so, b, blocks)
        d = (vo[:, 2:] - vf[:, 2:]) / vf[:, :2]  # (rep, 2): par, perp
        deltas.append(d)
        rows.append({"y": b + 0.5, "n_fit": nf, "n_occlusion": no,
                     "delta_par": float(d[0, 0]), "delta_perp": float(d[0, 1])})
    if not deltas:
        reason = (f"no bin with {min_steps} steps in both tables: fit kept (the default)")
        return RefineChoice("fit", float("nan"), float("nan"), float(threshold), shift, [],
                            n_frames, reason)
    allrep = np.concatenate(deltas, axis=1)  # (rep, 2 * bins)
    # a replicate whose resampled blocks leave every bin short is NaN (few frames)
    ok = np.isfinite(allrep).any(axis=1)
    S_rep = np.full(allrep.shape[0], np.nan)
    S_rep[ok] = np.nanmean(allrep[ok], axis=1)
    S = float(S_rep[0])
    S_err = float(np.nanstd(S_rep[1:], ddof=1)) if np.isfinite(S_rep[1:]).sum() > 1 \
        else float("nan")
    if not math.isfinite(S):
        reason = ("the statistic is undefined (a bin's fit variance is zero or not finite): "
                  "fit kept (the default)")
        return RefineChoice("fit", S, S_err, float(threshold), shift, rows, n_frames, reason)
    if not (shift / D >= min_shift):
        choice = "fit"
        reason = (f"the two refinements agree (median shift {shift / D:.2g} d < "
                  f"{min_shift:g} d): nothing hides, fit kept")
    elif S > threshold:
        choice = "fit"
        reason = ("occlusion leaves more step noise than its ep says (S above the "
                  "threshold)")
    else:
        choice = "occlusion"
        reason = "occlusion leaves no more step noise than fit (S at or below the threshold)"
    return RefineChoice(choice, S, S_err, float(threshold), shift, rows, n_frames, reason)
