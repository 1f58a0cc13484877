r"""The occlusion model's front/back order decided once per pair of tracks.

:func:`.occlusion.refine_occluded` decides every close pair's order in every frame on
its own, with one occluder radius for the movie.  On blurred cameras those decisions
flip from frame to frame for the same two grains (docs/validation.md Sec. 10 (q): 15-19
% of consecutive frames for pairs 0.7-1.0 D apart), and each flip moves the hidden
grain by a few tenths of a px: step noise that no error estimate of one frame sees.
Two grains keep their depth order while their projections overlap (they cannot pass
through each other, and a change of layer takes many frames), so here, after linking,
the order of a pair of *tracks* is decided once from all the frames in which they are
close:

.. math:: \hat o_{pq} = \arg\min_{o \in \{0, 1, 2\}} \sum_{f} S_f(o),

with ``S_f(o)`` the pair's residual sum of squares under order ``o`` in frame ``f``
(:func:`.occlusion.refine_occluded`'s ``pair_ss``, by its ``order_test``).  With the
pixel noise Gaussian and of one variance ``s^2`` for the movie, ``-S_f(o) / 2 s^2`` is
the frame's log-likelihood of order ``o`` and the frames' noise is independent, so
this is the maximum-likelihood order of the pair given all its frames (the pixels'
correlation scales every order's sum alike and does not change the argmin).

Optionally (``radii=True``; measured not informative on synthetic frames,
docs/validation.md Sec. 10 (u)) each grain gets its own occluder radius: where a grain
is in front (by its pair's decided order), one Gauss-Newton step of the pair's fit with
the front grain's radius free (``_occlusion_kernels.front_radius_step``) estimates that
radius in that frame; the grain's radius is the median of its frames' estimates (the
movie's radius where it has fewer than ``min_radius_frames``).  Then every frame is
refined again with those orders imposed (and those radii).

Public API
----------
refine_along_tracks
    Tracks re-refined with the orders and radii decided along them.
AlongTracksResult
    Its result: the tracks, the per-frame control, the pairs' decisions, the radii.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InvalidParameterError
from . import _occlusion_kernels as _k
from .occlusion import ORDER_TESTS, refine_occluded

__all__ = ["AlongTracksResult", "refine_along_tracks"]

log = logging.getLogger(__name__)

#: fewest frames in which a grain's radius is measured before it replaces the movie's
MIN_RADIUS_FRAMES = 5
RADIUS_CENTRES = False
RADIUS_STEP = 0.5


@dataclass
class AlongTracksResult:
    """What :func:`refine_along_tracks` returns.

    Attributes
    ----------
    tracks : DataFrame
        The input tracks with ``x``, ``y`` (px) and ``ep`` (px) of the second pass (orders
        imposed along the tracks, each grain's radius).
    per_frame : DataFrame
        The same rows after the first pass (each frame's own orders, the movie's one
        radius, from the same starting positions): the control.
    pairs : DataFrame
        Per pair of tracks (``particle_a < particle_b``): ``frames`` in which they were a
        close pair, the summed residuals ``ss0, ss1, ss2`` (0: neither in front, 1: ``a``
        in front of ``b``, 2: ``b`` in front of ``a``), the decided ``order``, and
        ``flips``, the consecutive close frames whose own orders differ.
    radii : Series
        Each particle's occluder radius (px), indexed by particle.
    diagnostics : dict
        Counts (pairs, flips, radii measured) and the parameters used.
    """

    tracks: pd.DataFrame
    per_frame: pd.DataFrame
    pairs: pd.DataFrame
    radii: pd.Series
    diagnostics: dict = field(default_factory=dict)


def _refine_kwargs(locate):
    kw = locate.refine_kwargs() if hasattr(locate, "refine_kwargs") else dict(locate)
    if kw is None or kw.get("method", "occlusion") != "occlusion":
        msg = ("locate must be the LocateParameters (or refine_kwargs) of refine='occlusion' "
               "tracks: the order along tracks is the occlusion model's")
        raise InvalidParameterError(msg)
    kw = {k: v for k, v in kw.items() if k != "method"}
    for name in ("template", "occluder_radius", "edge_width", "fit_radius",
                 "smoothing_size"):
        if kw.get(name) is None:
            msg = f"locate has no {name}: measure it with refine='occlusion'"
            raise InvalidParameterError(msg)
    kw.setdefault("noise_size", 0.0)
    return kw


def _oriented(pid, pairs, ss, order):
    """Pairs as (particle_a < particle_b) with their sums and frame order relabelled."""
    pa, pb = pid[pairs[:, 0]], pid[pairs[:, 1]]
    sw = pa > pb
    ss = ss.copy()
    ss[sw] = ss[sw][:, [0, 2, 1]]
    order = np.where(sw & (order > 0), 3 - order, order)
    return np.where(sw, pb, pa), np.where(sw, pa, pb), ss, order


def _with_positions(tracks, x, y, ep):
    """A copy of ``tracks`` with a pass's positions (and its ``ep``, where the table has one)."""
    out = tracks.copy()
    out["x"], out["y"] = x, y
    if "ep" in out.columns:
        out["ep"] = ep
    return out


def refine_along_tracks(frames, tracks: pd.DataFrame, locate, *,
                        evidence: str = "refit", radii: bool = True,
                        min_radius_frames: int = MIN_RADIUS_FRAMES,
                        progress=None) -> AlongTracksResult:
    """Re-refine occlusion tracks with each pair's order decided along the tracks.

    Parameters
    ----------
    frames : sequence of 2-D arrays
        The raw frames, ``frames[f]`` the frame of the tracks' ``frame == f``.
    tracks : DataFrame
        Linked tracks (trackpy schema: ``frame, particle, x, y``, px), e.g. of
        :func:`granshear.measure.tracking.track_movie` with ``refine="occlusion"``;
        their positions start both passes.
    locate : LocateParameters or dict
        The occlusion model of the movie (its ``refine_kwargs()``: raw spot, bandpass,
        fit disc, occluder radius and edge, px).
    evidence : {"refit", "fixed"}
        :func:`.occlusion.refine_occluded`'s ``order_test`` whose per-frame residuals
        are summed (default ``"refit"``: each order at the pair's own fit, which orders
        the blurred pairs that ``"fixed"`` leaves unordered, docs/validation.md Sec. 10
        (q)).
    radii : bool
        Measure each grain's occluder radius along its track (default); False: the
        movie's one radius.
    min_radius_frames : int
        Fewest frames with a radius estimate before a grain's own radius is used.
    progress : callable, optional
        Called as ``progress(done, total)`` after every frame of each pass.

    Returns
    -------
    AlongTracksResult
    """
    kw = _refine_kwargs(locate)
    if evidence not in ORDER_TESTS:
        msg = f"evidence must be one of {ORDER_TESTS}, got {evidence!r}"
        raise InvalidParameterError(msg)
    if not isinstance(min_radius_frames, (int, np.integer)) or min_radius_frames < 1:
        msg = f"min_radius_frames must be a whole number >= 1, got {min_radius_frames!r}"
        raise InvalidParameterError(msg)
    missing = {"frame", "particle", "x", "y"} - set(tracks.columns)
    if missing:
        msg = f"tracks need the columns frame, particle, x, y; missing {sorted(missing)}"
        raise InvalidParameterError(msg)
    t = tracks.reset_index(drop=True)
    fr = t["frame"].to_numpy(np.int64)
    if fr.size and (fr.min() < 0 or fr.max() >= len(frames)):
        msg = (f"tracks' frames {fr.min()}-{fr.max()} are not all among the "
               f"{len(frames)} frames given")
        raise InvalidParameterError(msg)
    R, w = float(kw["occluder_radius"]), float(kw["edge_width"])
    tm = kw["template"]
    vals = np.append(np.asarray(tm.values, dtype=float), 0.0)
    step = float(tm.step)
    rows_by_frame = {int(f): np.flatnonzero(fr == f) for f in np.unique(fr)}
    pid_all = t["particle"].to_numpy(np.int64)
    x1, y1, e1 = (np.full(len(t), np.nan) for _ in range(3))
    max_step = RADIUS_STEP * w
    pair_rows, rad_rows = [], []
    n_done, total = 0, 2 * len(rows_by_frame)
    for f, rows in rows_by_frame.items():
        frame = np.asarray(frames[f], dtype=float)
        pid = pid_all[rows]
        x, y, _, err, info = refine_occluded(frame, t["x"].to_numpy(float)[rows],
                                             t["y"].to_numpy(float)[rows], full=True,
                                             order_test=evidence, **kw)
        x1[rows], y1[rows], e1[rows] = x, y, err
        pairs, ss, order = info["pairs"], info["pair_ss"], info["order"]
        if len(pairs):
            a, b, s, o = _oriented(pid, pairs, ss, order)
            pair_rows.append(pd.DataFrame({"particle_a": a, "particle_b": b, "frame": f,
                                           "ss0": s[:, 0], "ss1": s[:, 1], "ss2": s[:, 2],
                                           "frame_order": o}))
            if radii and np.any(order > 0):
                front = np.where(order == 1, pairs[:, 0], pairs[:, 1])[order > 0]
                back = np.where(order == 1, pairs[:, 1], pairs[:, 0])[order > 0]
                E = frame.ravel() - info["model"]
                ny, nx = frame.shape
                dR, var = _k.front_radius_step(E, info["x"], info["y"], info["a"], step, vals,
                                               ny, nx, info["ptr"], info["idx"],
                                               info["radii"], w, front.astype(np.int64),
                                               back.astype(np.int64), max_step,
                                               RADIUS_CENTRES)
                rad_rows.append(pd.DataFrame({"front": pid[front], "back": pid[back],
                                              "frame": f, "R": R + dR, "var": var}))
        n_done += 1
        if progress is not None:
            progress(n_done, total)
    per_frame = _with_positions(t, x1, y1, e1)
    ev = (pd.concat(pair_rows, ignore_index=True) if pair_rows else
          pd.DataFrame(columns=["particle_a", "particle_b", "frame", "ss0", "ss1", "ss2",
                                "frame_order"]))
    ev = ev.sort_values(["particle_a", "particle_b", "frame"], ignore_index=True)
    g = ev.groupby(["particle_a", "particle_b"], sort=False)
    dec = g[["ss0", "ss1", "ss2"]].sum()
    dec["frames"] = g.size()
    dec["order"] = np.argmin(dec[["ss0", "ss1", "ss2"]].to_numpy(float), axis=1) \
        if len(dec) else np.empty(0, np.int64)
    same = (ev[["particle_a", "particle_b"]].shift() == ev[["particle_a", "particle_b"]]
            ).all(axis=1)
    flip = same & (ev["frame_order"] != ev["frame_order"].shift())
    dec["flips"] = flip.groupby([ev["particle_a"], ev["particle_b"]], sort=False).sum()
    dec = dec.reset_index()

    rad = pd.Series(R, index=pd.Index(np.unique(pid_all), name="particle"), name="R")
    n_measured = 0
    if radii and rad_rows:
        re = pd.concat(rad_rows, ignore_index=True)
        re = re[np.isfinite(re["R"])]
        # only the frames whose own order agrees with the pair's decided one
        lo, hi = np.minimum(re.front, re.back), np.maximum(re.front, re.back)
        want = np.where(re.front < re.back, 1, 2)
        key = dec.set_index(["particle_a", "particle_b"])["order"]
        got = key.reindex(pd.MultiIndex.from_arrays([lo, hi])).to_numpy()
        re = re[got == want]
        med = re.groupby("front")["R"].agg(["median", "size"])
        med = med[med["size"] >= int(min_radius_frames)]
        rad.loc[med.index] = med["median"].to_numpy()
        n_measured = len(med)

    x2, y2, e2 = x1.copy(), y1.copy(), e1.copy()
    key = dec.set_index(["particle_a", "particle_b"])["order"]
    reach = 2.0 * float(rad.max()) + w if len(rad) else 2 * R + w
    from scipy.spatial import cKDTree

    for f, rows in rows_by_frame.items():
        frame = np.asarray(frames[f], dtype=float)
        pid = pid_all[rows]
        x0, y0 = t["x"].to_numpy(float)[rows], t["y"].to_numpy(float)[rows]
        cand = cKDTree(np.c_[x0, y0]).query_pairs(reach, output_type="ndarray")
        cand = cand.astype(np.int64).reshape(-1, 2)
        imposed = (np.empty(0, np.int64),) * 3
        if len(cand) and len(key):
            a, b = pid[cand[:, 0]], pid[cand[:, 1]]
            sw = a > b
            o = key.reindex(pd.MultiIndex.from_arrays([np.where(sw, b, a),
                                                       np.where(sw, a, b)])).to_numpy()
            ok = np.isfinite(o)
            o = o.astype(float)
            o = np.where(sw & (o > 0), 3 - o, o)
            imposed = (cand[ok, 0], cand[ok, 1], o[ok].astype(np.int64))
        x, y, _, err = refine_occluded(frame, x0, y0, order_test=evidence,
                                       occluder_radii=rad.reindex(pid).to_numpy(float),
                                       pair_orders=imposed, **kw)
        x2[rows], y2[rows], e2[rows] = x, y, err
        n_done += 1
        if progress is not None:
            progress(n_done, total)
    out = _with_positions(t, x2, y2, e2)
    diag = {"evidence": evidence, "radii": bool(radii), "occluder_radius": R,
            "edge_width": w, "n_pairs": len(dec),
            "n_pair_frames": len(ev),
            "flip_rate": float(dec["flips"].sum() / max(len(ev) - len(dec), 1)),
            "n_radii_measured": int(n_measured),
            "radius_median": float(rad.median()) if len(rad) else float("nan"),
            "order_counts": {int(k): int(v) for k, v in dec["order"].value_counts().items()}}
    return AlongTracksResult(tracks=out, per_frame=per_frame, pairs=dec, radii=rad,
                             diagnostics=diag)
