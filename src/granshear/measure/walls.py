r"""Where the walls' grains end and the flow begins, measured from a movie's features.

A camera looking down a Couette cell with rough walls sees the walls' glued grains
too, and the locator finds them: on a rendered DEM movie with the walls in view
(``granshear dem render --walls draw``) they are 36 % of the features of the first
1-d bin and 52 % of the last (docs/validation.md Sec. 10 (g)), moving with their
wall.  They are not flowing grains, so the profiles must leave them out, and the
movie says where they are: the walls' grains are centred on the wall's line
(``y = 0`` at the inner radius, ``y = gap`` at the outer wall) within their
roughness, and a flowing grain, a hard sphere, cannot come closer to that line
than the two radii minus the depth of a hollow between wall grains, so the
features' density across the gap has an empty (or nearly empty) band between the
two.  :func:`wall_margins` finds it: for each wall the minimum of the features'
density (bins of ``resolution`` d) between the wall's line and ``search`` d into
the gap, with the density profile, so that a user can see whether it is empty.

The margin is then given to the profile code
(:func:`granshear.measure.profiles.compute_profiles` ``wall_margin``,
``granshear profiles --wall-margin``), which leaves out every step with an end
within it of a wall.  :func:`wall_features` applies the same gap to the located
features of a few sample frames, so that the tracker measures its spot template,
pixel noise and mass threshold on the flowing grains alone
(:func:`granshear.measure.locate.default_locate_parameters` ``walls``).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidParameterError

__all__ = ["near_walls", "wall_band_pixels", "wall_features", "wall_margins"]


def wall_margins(x, y, *, center, inner_radius, grain_diameter, gap=None,
                 resolution: float = 0.05, search: float = 0.75) -> dict:
    """The margin beside each wall beyond which the features are flowing grains.

    Parameters
    ----------
    x, y : array_like
        Feature positions, px (every feature of every frame, or a sample).
    center : (float, float)
        The cell's axis in the image, px (a planar movie: its polar equivalent).
    inner_radius : float
        Radius of the inner wall's grain centres, px (``y = 0`` of the profiles).
    grain_diameter : float
        px.
    gap : float or None
        The outer wall's line, d from the inner one (the gap between the walls'
        grain centres); ``None``: the inner wall only.
    resolution : float
        Histogram bin, d.
    search : float
        How far into the gap from a wall's line the minimum is sought, d.

    Returns
    -------
    dict
        ``margin_d`` (the larger of the walls', d: what to give ``wall_margin``) and
        per wall (``"inner"``, ``"outer"``): ``margin_d`` (the centre of the emptiest
        bin, d from the wall's line), ``density_at_margin`` (features in that bin
        over the mean of the bins beyond it, up to 1 d: 0 for an empty band),
        ``wall_band_features`` (features within ``margin_d`` of the line, on both
        sides of it), and ``profile`` (bin edges from the line, d, and counts).

    Notes
    -----
    Without wall grains in the picture the density near a wall rises from zero
    into the first layer and the emptiest bin is the one at the line: the margin is
    then about one ``resolution`` and drops next to nothing.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    D = float(grain_diameter)
    for name, v in (("grain_diameter", D), ("resolution", resolution), ("search", search)):
        if not (math.isfinite(v) and v > 0):
            msg = f"{name} must be finite and > 0, got {v!r}"
            raise InvalidParameterError(msg)
    if x.shape != y.shape or x.size == 0:
        msg = "x and y must be non-empty arrays of the same shape (feature positions, px)"
        raise InvalidParameterError(msg)
    cx, cy = (float(c) for c in center)
    yd = (np.hypot(x - cx, y - cy) - float(inner_radius)) / D
    out = {"inner": _one(yd, resolution, search)}
    if gap is not None:
        g = float(gap)
        if not (math.isfinite(g) and g > 2 * search):
            msg = f"gap must be finite and > 2 search = {2 * search:g} d, got {gap!r}"
            raise InvalidParameterError(msg)
        out["outer"] = _one(g - yd, resolution, search)
    out["margin_d"] = max(w["margin_d"] for w in out.values())
    return out


def _one(s, res, search):
    """The emptiest bin in ``0 <= s < search`` (``s``: distance from a wall's line into
    the gap, d), the density there against the next d, and the profile."""
    edges = np.arange(-search, search + 1.0 + 0.5 * res, res)
    counts, _ = np.histogram(s, edges)
    centres = 0.5 * (edges[:-1] + edges[1:])
    inside = np.flatnonzero((centres > 0) & (centres < search))
    k = int(inside[np.argmin(counts[inside])])
    beyond = counts[k + 1:k + 1 + round(1.0 / res)]
    ref = float(beyond.mean()) if beyond.size else math.nan
    m = float(centres[k])
    return {"margin_d": m,
            "density_at_margin": float(counts[k]) / ref if ref > 0 else math.nan,
            "wall_band_features": int(np.count_nonzero(np.abs(s) < m)),
            "profile": {"edges_d": [round(float(e), 6) for e in edges],
                        "counts": [int(c) for c in counts]}}


def near_walls(x, y, *, center, inner_radius, grain_diameter, margin, gap=None):
    """True for the positions (px) within ``margin`` d of the inner wall's line (``y <
    margin``) or, with ``gap`` (d), of the outer wall's (``y > gap - margin``): the rows
    whose steps ``compute_profiles(wall_margin=margin, y_max=gap)`` leaves out."""
    m = float(margin)
    if not (math.isfinite(m) and m >= 0):
        msg = f"margin must be a finite distance >= 0 in grain diameters, got {margin!r}"
        raise InvalidParameterError(msg)
    cx, cy = (float(c) for c in center)
    yd = (np.hypot(np.asarray(x, float) - cx, np.asarray(y, float) - cy)
          - float(inner_radius)) / float(grain_diameter)
    out = yd < m
    if gap is not None:
        out |= yd > float(gap) - m
    return out


def wall_features(x, y, *, center, inner_radius, grain_diameter, gap=None,
                  resolution: float = 0.05, search: float = 0.75, margins=None):
    """Which features are the walls' grains: those on the wall's side of its empty band.

    The band is that of :func:`wall_margins`, measured on these features
    themselves, taken to its far end: the run of bins as empty as its emptiest,
    from that bin on (a few sample frames leave several empty bins between the wall
    grains' spread and the first flowing layer, and the first of them may lie
    inside the spread).  A feature is a wall grain's when it lies closer to the
    inner line than that (``y < margin``, either side of the line) or, with
    ``gap``, to the outer line (``y > gap - margin``).  Without wall grains in the
    picture the band runs from the line to the first flowing layer and nothing
    is marked (no flowing grain, a hard sphere, has its centre on a wall's line).

    Parameters
    ----------
    x, y : array_like
        Feature positions, px (e.g. every feature of a few sample frames).
    center, inner_radius, grain_diameter, gap, resolution, search
        As :func:`wall_margins` (px; ``gap``, ``resolution``, ``search`` in d).
    margins : dict, optional
        The ``info`` of an earlier call: mark with its margins instead of measuring
        them again (e.g. the candidate maxima, with the margins of the features).

    Returns
    -------
    mask : ndarray of bool
        True for a wall grain's feature, shape of ``x``.
    info : dict
        Per wall (``"inner"``, ``"outer"``) :func:`wall_margins`' values without the
        profile, ``band_end_d`` (d from the line: the margin used here) and
        ``extent_d`` (the farthest marked feature from the line, d; None if none);
        ``n_wall`` the features marked.
    """
    if margins is None:
        m = wall_margins(x, y, center=center, inner_radius=inner_radius,
                         grain_diameter=grain_diameter, gap=gap, resolution=resolution,
                         search=search)
        info = {}
        for side in ("inner", "outer"):
            if side in m:
                w = m[side]
                info[side] = {k: v for k, v in w.items() if k != "profile"}
                info[side]["band_end_d"] = _band_end(w, search)
        info["margin_d"] = m["margin_d"]
    else:
        info = {k: v for k, v in margins.items() if k != "n_wall"}
    cx, cy = (float(c) for c in center)
    yd = (np.hypot(np.asarray(x, float) - cx, np.asarray(y, float) - cy)
          - float(inner_radius)) / float(grain_diameter)
    mask = yd < info["inner"]["band_end_d"]
    sides = [("inner", mask, np.abs(yd))]
    if gap is not None:
        outer = yd > float(gap) - info["outer"]["band_end_d"]
        sides.append(("outer", outer, np.abs(yd - float(gap))))
        mask = mask | outer
    if margins is None:
        for side, m, dist in sides:
            info[side]["extent_d"] = float(dist[m].max()) if m.any() else None
    info["n_wall"] = int(np.count_nonzero(mask))
    return mask, info


def _band_end(wall, search):
    """Far edge (d from the line) of the run of bins, from the emptiest one on, whose
    counts equal its count, within ``search``."""
    edges = np.asarray(wall["profile"]["edges_d"])
    counts = np.asarray(wall["profile"]["counts"])
    centres = 0.5 * (edges[:-1] + edges[1:])
    k = int(np.argmin(np.abs(centres - wall["margin_d"])))
    while k + 1 < counts.size and centres[k + 1] < search and counts[k + 1] <= counts[k]:
        k += 1
    return float(edges[k + 1])


def wall_band_pixels(shape, info, *, center, inner_radius, grain_diameter, gap=None,
                     reach: float = 0.5) -> np.ndarray:
    """Boolean image, True on the pixels of the walls' grains' band.

    ``info`` is :func:`wall_features`' result: a wall's grains have their centres
    within ``extent_d`` of its line (the farthest of the features marked, either
    side), so their band is ``|y| < extent_d + reach`` (d; ``reach``, half a grain,
    the wall grain's image beyond its centre) for the inner wall and ``|y - gap| <
    extent_d + reach`` for the outer one; the cell's inside and outside beyond are
    not in it.  A wall that marked no feature has no band.
    """
    ny, nx = (int(v) for v in shape)
    cx, cy = (float(c) for c in center)
    yy, xx = np.mgrid[0:ny, 0:nx]
    yd = (np.hypot(xx - cx, yy - cy) - float(inner_radius)) / float(grain_diameter)
    out = np.zeros((ny, nx), bool)
    e = info["inner"].get("extent_d")
    if e is not None:
        out |= np.abs(yd) < e + reach
    if gap is not None and "outer" in info and info["outer"].get("extent_d") is not None:
        out |= np.abs(yd - float(gap)) < info["outer"]["extent_d"] + reach
    return out
