"""Cell geometry from the tracks themselves: centre and inner radius.

The camera sees only part of the annulus, so the cell centre is usually
outside the image and must be either measured or inferred.  Two facts fix it:

* the mean flow is azimuthal, so each step's chord ``d = p1 - p0`` is
  perpendicular to the radius through its midpoint ``m = (p0 + p1)/2``:
  ``d . (m - c) = 0``.  Every step gives one linear equation for the centre
  ``c``; :func:`estimate_center` solves them (summed over image cells, by
  instrumental variables to avoid the dilution bias of noisy regressors).  Position
  noise does not bias it to first order, because the noise of ``d`` and of
  ``m`` are uncorrelated (``cov(p1 - p0, (p0 + p1)/2) = 0`` for equal noise).
  Radial fluctuations only add scatter.  Fast steps (near the inner wall)
  carry most of the weight, as they should: slow grains' chords are noisy.
* the innermost tracked grains touch the inner cylinder, so their centres lie
  half a diameter outside it: :func:`estimate_inner_radius` locates that wall
  row (the first peak of the radial density) and subtracts ``d/2``.

Functions
---------
estimate_center(x0, y0, x1, y1) -> (cx, cy, diagnostics)
estimate_inner_radius(r, grain_diameter, method='ring') -> (R, diagnostics)
"""

from __future__ import annotations

import numpy as np

from ..errors import InputDataError

__all__ = ["estimate_center", "estimate_inner_radius"]


def estimate_center(x0, y0, x1, y1, *, group=None, n_grid: int = 24):
    """Centre of rotation of a set of steps (all in px), by instrumental variables.

    Each step satisfies ``d . c = d . m``.  Summed over the cells of an
    ``n_grid`` x ``n_grid`` grid, a cell gives ``A . c = b`` with ``A = sum
    d`` and ``b = sum d . m``.  Ordinary least squares on these equations is
    biased (the regressor ``A`` is noisy: the fit is diluted towards a
    too-close centre when the cells' direction noise is not small compared
    with the spread of flow directions in the field of view).  Instead the
    steps are split into two independent halves (``group``, e.g. particle
    parity) and each half's cell equation is projected on the other half's
    cell direction: ``sum_c Z_c (A_c . c - b_c) = 0`` with ``Z`` from the
    other half, which is consistent because the two halves' noises are
    independent.

    Parameters
    ----------
    x0, y0, x1, y1 : array_like, shape (n,)
        Start and end positions of each step, in px.
    group : array_like of bool, shape (n,), optional
        Split into independent halves; default: alternate steps (adequate
        when consecutive steps belong to different grains).
    n_grid : int
        Cells per side of the grid over the bounding box of the midpoints.

    Returns
    -------
    (cx, cy) : tuple of float
        Centre in px.
    diagnostics : dict
        ``n_cells`` used, ``condition`` of the 2x2 system (large: the field
        of view covers too small an arc), ``direction_spread_rad`` of the
        cell flow directions.

    Raises
    ------
    InputDataError
        If fewer than 3 cells move in both halves or all chords are parallel.
    """
    x0, y0, x1, y1 = (np.asarray(a, dtype=float) for a in (x0, y0, x1, y1))
    if group is None:
        group = (np.arange(x0.size) % 2).astype(bool)
    group = np.asarray(group, dtype=bool)
    dx, dy = x1 - x0, y1 - y0
    ox, oy = 0.5 * (x0 + x1).mean(), 0.5 * (y0 + y1).mean()
    mx, my = 0.5 * (x0 + x1) - ox, 0.5 * (y0 + y1) - oy  # origin at the data: well scaled
    gx = np.clip(((mx - mx.min()) / (np.ptp(mx) + 1e-12) * n_grid).astype(np.int64), 0,
                 n_grid - 1)
    gy = np.clip(((my - my.min()) / (np.ptp(my) + 1e-12) * n_grid).astype(np.int64), 0,
                 n_grid - 1)
    m = n_grid * n_grid
    cell = gx * n_grid + gy + m * group  # cells of half 0, then of half 1
    cnt = np.bincount(cell, minlength=2 * m).reshape(2, m).astype(float)
    sdx = np.bincount(cell, dx, 2 * m).reshape(2, m)
    sdy = np.bincount(cell, dy, 2 * m).reshape(2, m)
    sdm = np.bincount(cell, dx * mx + dy * my, 2 * m).reshape(2, m)
    norm = np.hypot(sdx, sdy)
    use = (cnt >= 2).all(axis=0) & (norm > 0).all(axis=0)
    if use.sum() < 3:
        msg = ("cannot estimate the cell centre: fewer than 3 regions of the image move "
               "in both halves of the tracks; pass the centre explicitly (--center CX CY)")
        raise InputDataError(msg)
    mat = np.zeros((2, 2))
    rhs = np.zeros(2)
    for h in (0, 1):
        z = np.stack([sdx[1 - h, use], sdy[1 - h, use]]) / norm[1 - h, use]
        a_ = np.stack([sdx[h, use], sdy[h, use]]) / norm[h, use]
        wt = cnt[h, use]
        mat += (z * wt) @ a_.T
        rhs += (z * wt) @ (sdm[h, use] / norm[h, use])
    cond = float(np.linalg.cond(mat))
    if not np.isfinite(cond) or cond > 1e12:
        msg = ("cannot estimate the cell centre: all chords are parallel (the tracks cover no "
               "curvature); pass the centre explicitly (--center CX CY)")
        raise InputDataError(msg)
    c = np.linalg.solve(mat, rhs)
    ang = np.arctan2(sdy.sum(axis=0)[use], sdx.sum(axis=0)[use])
    wt = cnt.sum(axis=0)[use]
    ang = np.angle(np.exp(1j * (ang - np.angle(np.sum(wt * np.exp(1j * ang))))))
    diag = {"method": "instrumental variables over two halves of the steps",
            "n_cells": int(use.sum()), "n_grid": int(n_grid), "n_steps": int(dx.size),
            "condition": cond,
            "direction_spread_rad": float(np.sqrt(np.sum(wt * ang**2) / wt.sum()))}
    return (float(c[0] + ox), float(c[1] + oy)), diag


def estimate_inner_radius(r, grain_diameter: float, *, method: str = "ring",
                          quantile: float = 0.001):
    """Inner-cylinder radius from the innermost tracked grains.

    Assumes the innermost row of grains touches the wall, so their centres
    are at ``R + d/2``.  All lengths in the same unit (px).

    Parameters
    ----------
    r : array_like
        Radial positions of the grains (or step midpoints) about the centre.
    grain_diameter : float
    method : {"ring", "quantile"}
        ``"ring"`` (default): ``R`` = the radius of the wall row, i.e. the
        maximum of the radial histogram (bins of d/10, smoothed over d/5)
        within one diameter of the innermost positions, minus ``d/2``.
        ``"quantile"``: the ``quantile`` of ``r`` minus ``d/2`` (assumes the
        wall row barely fluctuates radially; biased low by their rattling).

    Returns
    -------
    R : float
    diagnostics : dict
    """
    r = np.asarray(r, dtype=float)
    if r.size == 0:
        msg = "cannot estimate the inner radius from an empty track table"
        raise InputDataError(msg)
    d = float(grain_diameter)
    rq = float(np.quantile(r, quantile))
    diag = {"method": method, "quantile": quantile, "r_quantile": rq, "r_min": float(r.min())}
    if method == "quantile":
        return rq - 0.5 * d, diag
    if method != "ring":
        msg = f"method must be 'ring' or 'quantile', got {method!r}"
        raise InputDataError(msg)
    edges = rq + np.arange(0, 1.5 * d + 1e-9, d / 10)
    hist = np.histogram(r, bins=edges)[0].astype(float)
    smooth = np.convolve(hist, np.ones(3) / 3, mode="same")
    k = int(np.argmax(smooth[:11]))
    # parabolic refinement of the peak
    if 0 < k < smooth.size - 1:
        a, b_, c = smooth[k - 1], smooth[k], smooth[k + 1]
        den = a - 2 * b_ + c
        shift = 0.5 * (a - c) / den if den < 0 else 0.0
    else:
        shift = 0.0
    r_peak = float(edges[k] + (0.5 + shift) * (d / 10))
    diag["r_wall_row"] = r_peak
    return r_peak - 0.5 * d, diag
