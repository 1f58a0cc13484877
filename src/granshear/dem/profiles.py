r"""Profiles of a sheared DEM cell from per-atom frames, with block uncertainties.

The experiment's profile code (:mod:`granshear.measure.profiles`) works on
camera tracks in the annular cell (chord steps between frames, polar
projections, localization noise); DEM frames carry exact positions and
instantaneous velocities in a planar cell, so its binning cannot be called
directly.  This module applies the same estimators to them:

* bins of width ``w`` in the distance ``y`` from the moving wall's mean centre
  plane; a grain belongs to the bin of its centre;
* the mean velocity ``V(y)`` and, per component, the RMS fluctuation about the
  local mean; along the flow the variance is taken about the bin's least-squares
  line ``V(y) ~ vbar + b (y - ybar)`` (the *shear-broadening* correction of the
  measurement, ``n/(n-2) [var v - cov(v,y)^2/var y]``);
* the granular temperature ``T = (1/3) sum_a <m (v_a - V_a)^2>`` (``m = d^3`` for
  the solid density ``6/pi``), the same residuals weighted by mass;
* the packing fraction from the exact volume of every sphere inside each slab
  (not centre counting, which is biased near the walls);
* uncertainties: the frames are cut into ``n_blocks`` consecutive blocks, every
  estimator is computed per block, and the error is the standard error of the
  block values (``std(ddof=1)/sqrt(n_blocks)``).

Units: lengths in ``d``, speeds in ``c = (P/(m rho0))**0.5``, temperatures as
``rho0 T/P_ref`` (``P_ref = 1`` in LAMMPS units), so that with a uniform pressure
``x = rho0 T/P`` is ``temperature / pressure``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from .config import DENSITY

__all__ = ["DemProfiles", "bin_profiles", "slab_volume", "block_mean", "PROFILE_COLUMNS",
           "camera_profiles"]

PROFILE_COLUMNS = ("y", "n", "V", "V_err", "dvx", "dvx_err", "dvy", "dvy_err", "dvz",
                   "dvz_err", "T", "T_err", "phi", "phi_err", "pressure", "x", "x_err")


def slab_volume(yc, a, lo, hi):
    """Volume of spheres (centres ``yc``, radii ``a``) between the planes ``lo < hi``."""
    def below(h):  # volume of a sphere below the plane at distance h from its centre
        h = np.clip(h, -a, a)
        return math.pi * (a * a * (h + a) - (h**3 + a**3) / 3.0)
    return below(hi - yc) - below(lo - yc)


def block_mean(values, n_blocks: int):
    """Mean and standard error of a time series from ``n_blocks`` consecutive blocks."""
    v = np.asarray(values, dtype=float)
    nb = int(n_blocks)
    if nb < 2 or len(v) < nb:
        msg = f"block_mean needs n_blocks >= 2 and at least n_blocks values; got {nb}, {len(v)}"
        raise InvalidParameterError(msg)
    blocks = np.array([b.mean() for b in np.array_split(v, nb)])
    return float(v.mean()), float(blocks.std(ddof=1) / math.sqrt(nb))


@dataclass
class DemProfiles:
    """Binned profiles; ``table`` has :data:`~granshear.dem.profiles.PROFILE_COLUMNS` (one row
    per bin)."""

    table: pd.DataFrame
    edges: np.ndarray
    n_frames: int
    n_blocks: int
    meta: dict = field(default_factory=dict)


def bin_profiles(y, velocity, radius, *, edges, area, n_blocks: int = 8,
                 speed_unit: float = 1.0, rho0d3: float = 1.0,
                 p_bottom: float | None = None, body_force: float = 0.0) -> DemProfiles:
    """Bin per-atom frames into profiles.

    Parameters
    ----------
    y : ndarray, shape (F, N)
        Distance of every flow grain's centre from the moving wall (d).
    velocity : ndarray, shape (F, N, 3)
        Velocities (LAMMPS units ``(P d/m)**0.5``); component 0 along the flow.
    radius : ndarray, shape (N,) or (F, N)
        Grain radii (d); mass is ``(2 radius)**3``.
    edges : ndarray, shape (B + 1,)
        Increasing bin edges in ``y`` (d).
    area : float or ndarray, shape (B,)
        Wall area ``Lx Lz`` (d^2), or per bin (annular: ``2 pi r Lz`` at the bin centre,
        so that ``area * width`` is the shell volume).
    n_blocks : int
        Blocks of consecutive frames for the uncertainties (``2 <= n_blocks <= F``).
    speed_unit : float
        ``c`` in LAMMPS units: speeds are divided by it.
    rho0d3 : float
        ``rho0 d^3``: temperatures are reported as ``rho0 T/P_ref``.
    p_bottom : float, optional
        Normal stress on the moving wall (``P_ref``); gives the local pressure
        column, ``p_bottom + body_force * int_0^y rho_mass dy`` (the body force
        points toward the other wall), and ``x = temperature/pressure``.
    body_force : float
        Acceleration toward the top wall (``P d^2/m``).
    """
    y = np.asarray(y, dtype=float)
    vel = np.asarray(velocity, dtype=float)
    if y.ndim != 2 or vel.shape != y.shape + (3,):
        msg = (f"y must be (frames, grains) and velocity (frames, grains, 3); got {y.shape}, "
               f"{vel.shape}")
        raise InputDataError(msg)
    F, N = y.shape
    a = np.broadcast_to(np.asarray(radius, dtype=float), (F, N))
    edges = np.asarray(edges, dtype=float)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        msg = "edges must be a 1-d increasing array of at least 2 values"
        raise InvalidParameterError(msg)
    nb = int(n_blocks)
    if not 2 <= nb <= F:
        msg = f"n_blocks must be in [2, frames = {F}], got {n_blocks!r}"
        raise InvalidParameterError(msg)
    if not np.all(np.isfinite(y)) or not np.all(np.isfinite(vel)):
        msg = "positions and velocities must be finite"
        raise InputDataError(msg)
    nbins = len(edges) - 1
    block_of_frame = np.repeat(np.arange(nb), [len(c) for c in np.array_split(np.arange(F), nb)])
    blk = np.broadcast_to(block_of_frame[:, None], (F, N)).ravel()
    yy = y.ravel()
    idx = np.searchsorted(edges, yy, side="right") - 1
    inside = (idx >= 0) & (idx < nbins)
    blk, idx, yy = blk[inside], idx[inside], yy[inside]
    v = vel.reshape(-1, 3)[inside]
    m = (2.0 * a.ravel()[inside]) ** 3
    k = blk * nbins + idx
    size = nb * nbins

    def S(weights=None):
        return np.bincount(k, weights=weights, minlength=size).reshape(nb, nbins)

    n = S()
    with np.errstate(invalid="ignore", divide="ignore"):
        ybar = S(yy) / n
        means = [S(v[:, c]) / n for c in range(3)]
        vary = S(yy * yy) / n - ybar**2
        cov = S(v[:, 0] * yy) / n - means[0] * ybar
        slope = np.where(vary > 1e-12, cov / vary, 0.0)
    slope = np.nan_to_num(slope)
    fit = means[0][blk, idx] + slope[blk, idx] * (yy - ybar[blk, idx])
    res = [v[:, 0] - fit, v[:, 1] - means[1][blk, idx], v[:, 2] - means[2][blk, idx]]
    with np.errstate(invalid="ignore", divide="ignore"):
        dof = [np.where(n >= 3, n - 2, np.nan), np.where(n >= 3, n - 1, np.nan),
               np.where(n >= 3, n - 1, np.nan)]
        var = [S(r * r) / d for r, d in zip(res, dof)]
        temp = sum(S(m * r * r) / d for r, d in zip(res, dof)) / 3.0

    # packing fraction per block from exact slab volumes, frame by frame
    w = np.diff(edges)
    vol = np.zeros((nb, nbins))
    for f in range(F):
        yc, af = y[f], a[f]
        lo_bin = np.clip(np.searchsorted(edges, yc - af, side="right") - 1, 0, nbins - 1)
        hi_bin = np.clip(np.searchsorted(edges, yc + af, side="right") - 1, 0, nbins - 1)
        for off in range(int((hi_bin - lo_bin).max()) + 1):
            j = lo_bin + off
            ok = j <= hi_bin
            part = slab_volume(yc[ok], af[ok], edges[j[ok]], edges[j[ok] + 1])
            vol[block_of_frame[f]] += np.bincount(j[ok], weights=part, minlength=nbins)
    frames_per_block = np.bincount(block_of_frame, minlength=nb)[:, None]
    area = np.broadcast_to(np.asarray(area, dtype=float), (nbins,))
    phi = vol / (area[None, :] * w[None, :] * frames_per_block)

    def stat(arr, scale=1.0):
        arr = np.asarray(arr, dtype=float) * scale
        good = np.isfinite(arr)
        cnt = good.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(cnt > 0, np.nansum(np.where(good, arr, 0), axis=0) / cnt, np.nan)
            dev = np.where(good, arr - mean, 0.0)
            se = np.where(cnt > 1, np.sqrt((dev**2).sum(axis=0) / (cnt - 1) / cnt), np.nan)
        return mean, se

    c = float(speed_unit)
    V, V_err = stat(means[0], 1 / c)
    comps = [stat(np.sqrt(np.where(vv > 0, vv, np.nan)), 1 / c) for vv in var]
    T, T_err = stat(temp, rho0d3)
    ph, ph_err = stat(phi)
    centres = 0.5 * (edges[1:] + edges[:-1])
    if p_bottom is not None:
        rho_mass = ph * DENSITY
        cum = np.concatenate([[0.0], np.cumsum(rho_mass * w)])
        p_edges = p_bottom + body_force * cum
        pressure = 0.5 * (p_edges[1:] + p_edges[:-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            x, x_err = T / pressure, T_err / pressure
    else:
        pressure = x = x_err = np.full(nbins, np.nan)
    table = pd.DataFrame({
        "y": centres, "n": n.sum(axis=0), "V": V, "V_err": V_err,
        "dvx": comps[0][0], "dvx_err": comps[0][1], "dvy": comps[1][0], "dvy_err": comps[1][1],
        "dvz": comps[2][0], "dvz_err": comps[2][1], "T": T, "T_err": T_err,
        "phi": ph, "phi_err": ph_err, "pressure": pressure, "x": x, "x_err": x_err,
    })
    return DemProfiles(table, edges, F, nb, {"dropped_outside": int((~inside).sum())})


def camera_profiles(x, y, ids, *, inner_radius: float, sample_time: float, speed_unit: float,
                    bin_width: float = 1.0, n_boot: int = 200, rng=None):
    """The annular run seen as the experiment sees it: :mod:`granshear.measure.profiles`.

    The grain centres of every frame, projected on the plane normal to the axis
    (all grains, not only a top layer: the DEM cell is periodic along the axis), are
    turned into a trackpy track table (``particle`` = LAMMPS id, exact positions, so
    no localization noise: ``static_error=0``) and reduced by the experiment's own
    :func:`~granshear.measure.profiles.compute_profiles` about the axis, with the
    inner cylinder's grain-centre radius as the inner radius and ``d`` as the grain
    diameter.  The velocities are then chord steps over ``sample_time``, as a
    camera's are over one frame, and the fluctuations those of the displacement
    over that time (smaller than the instantaneous ones of :func:`bin_profiles`
    wherever the grains collide within a frame).

    Parameters
    ----------
    x, y : ndarray, shape (F, N)
        Centres of the flowing grains (d), the cylinders' axis at the origin.
    ids : ndarray, shape (N,)
        Atom ids (the same order in every frame).
    inner_radius : float
        Radius of the inner cylinder's grain centres (d): ``y`` is measured from it.
    sample_time : float
        Time between frames (tau).
    speed_unit : float
        ``c`` in LAMMPS units: speeds are returned in ``c``.

    Returns
    -------
    granshear.measure.profiles.ProfilesResult
        With ``v``, ``dv_par``, ``dv_perp`` and their errors in units of ``c`` and
        ``shear_rate`` in ``c/d``.
    """
    from ..measure.profiles import compute_profiles

    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.ndim != 2 or x.shape != y.shape or np.shape(ids) != x.shape[1:]:
        msg = f"x, y must be (frames, grains) and ids (grains,); got {x.shape}, {y.shape}, " \
              f"{np.shape(ids)}"
        raise InputDataError(msg)
    if not (sample_time > 0 and speed_unit > 0 and inner_radius > 0):
        msg = ("sample_time, speed_unit and inner_radius must be > 0; got "
               f"{sample_time!r}, {speed_unit!r}, {inner_radius!r}")
        raise InvalidParameterError(msg)
    F, N = x.shape
    shift = float(np.ceil(max(np.abs(x).max(), np.abs(y).max()) + 2.0))
    tracks = pd.DataFrame({"frame": np.repeat(np.arange(F), N),
                           "particle": np.tile(np.asarray(ids, dtype=np.int64), F),
                           "x": x.ravel() + shift, "y": y.ravel() + shift})
    res = compute_profiles(tracks, center=(shift, shift), inner_radius=float(inner_radius),
                           grain_diameter=1.0, bin_width=bin_width,
                           fps=1.0 / (sample_time * speed_unit), static_error=0.0,
                           n_boot=n_boot, rng=rng)
    res.metadata["units"] = {"length": "d", "speed": "c = (P/(m rho0))^0.5",
                             "note": "chord steps over one dump interval, as a camera's"}
    return res
