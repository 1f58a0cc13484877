r"""How a camera's fluctuations depend on its frame interval, and the limit of zero interval.

The experiment's fluctuation ``deltaV`` is the RMS of a grain's displacement over
one frame interval ``dt``, divided by ``dt`` (a chord step).  Where grains
collide within a frame it is *not* the RMS instantaneous velocity ``T^1/2``:
for a velocity autocorrelation ``C(t)``

.. math:: \delta V^2(\Delta t) = \frac{2}{\Delta t^2}\int_0^{\Delta t}(\Delta t - t)\,C(t)\,dt,

which falls from ``C(0) = T`` as the velocity decorrelates.  On the DEM's
annular run the camera at a 0.5 tau interval saw 20-34 % less than ``T^1/2``
(docs/validation.md).  :func:`profiles_at_strides` measures the profiles at
several frame intervals from one track table (every ``k``-th frame, all ``k``
phases used), and :func:`extrapolate_to_zero_interval` extrapolates each bin's
``deltaV^2`` to ``dt = 0`` under one of two stated assumptions:

``"linear"``
    ``deltaV^2 = T - b dt``: the first two terms of the expansion of any smooth
    ``C(t)`` (``b = -C'(0)/3``); good where ``dt`` is well below the collision
    time, exact in no other case; needs two strides or more.
``"exponential"``
    ``C(t) = T exp(-t/tau)`` (an Ornstein-Uhlenbeck velocity, uncorrelated
    collisions): ``deltaV^2 = 2 T tau^2 (u - 1 + e^{-u})/dt^2``, ``u = dt/tau``;
    a caged grain's velocity autocorrelation turns negative, which this model
    cannot follow, so fit it only over intervals short of the cage time.

Both are fits to measured ``deltaV^2`` with their bootstrap errors; the result
says how well each describes the data (chi2 per bin).  The localization-noise
correction of :func:`~granshear.measure.profiles.compute_profiles` is applied
at every stride (it matters most at the shortest interval, where the real
displacement is smallest).

Public API
----------
profiles_at_strides
    ``{stride: ProfilesResult}`` from one track table.
extrapolate_to_zero_interval
    Per-bin ``deltaV`` at zero interval (and ``tau``), with errors and chi2.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError

__all__ = ["profiles_at_strides", "extrapolate_to_zero_interval", "subsample_tracks",
           "MODELS"]

MODELS = ("linear", "exponential")


def subsample_tracks(tracks: pd.DataFrame, stride: int) -> pd.DataFrame:
    """The tracks a camera ``stride`` times slower would have seen, all phases at once.

    Frame ``f`` becomes frame ``f // stride`` of phase ``f % stride``; each phase
    is a separate set of particles (ids offset), so no step joins two phases and
    every step spans ``stride`` original frames.
    """
    k = int(stride)
    if k < 1:
        msg = f"stride must be a positive integer, got {stride!r}"
        raise InvalidParameterError(msg)
    if k == 1:
        return tracks
    f = tracks["frame"].to_numpy()
    p = tracks["particle"].to_numpy().astype(np.int64)
    span = int(p.max()) + 1 if p.size else 1
    out = tracks.copy()
    out["frame"] = f // k
    out["particle"] = p + span * (f % k)
    return out


def profiles_at_strides(tracks: pd.DataFrame, strides, *, fps=None, **profile_options) -> dict:
    """Profiles of the same tracks at several frame intervals.

    Parameters
    ----------
    tracks : DataFrame
        trackpy schema (px), one frame interval apart.
    strides : sequence of int
        Frame intervals, in frames of ``tracks``.
    fps : float, optional
        Frame rate of ``tracks``; each stride's profiles use ``fps / stride`` so
        velocities stay in the same units (d/s, or d/frame of ``tracks`` when
        omitted).
    profile_options
        Passed to :func:`~granshear.measure.profiles.compute_profiles` (``center``,
        ``inner_radius``, ``grain_diameter`` are required there).

    Returns
    -------
    dict
        ``{stride: ProfilesResult}``.
    """
    from .profiles import compute_profiles

    strides = sorted({int(s) for s in strides})
    if not strides or strides[0] < 1:
        msg = f"strides must be positive integers, got {strides!r}"
        raise InvalidParameterError(msg)
    base = 1.0 if fps is None else float(fps)
    out = {}
    for k in strides:
        res = compute_profiles(subsample_tracks(tracks, k), fps=base / k, **profile_options)
        res.metadata["stride"] = k
        out[k] = res
    return out


def _exp_shape(u):
    """2 (u - 1 + e^-u) / u^2, with its series for small u."""
    u = np.asarray(u, dtype=float)
    small = u < 1e-4
    us = np.where(small, 1.0, u)
    return np.where(small, 1 - u / 3 + u * u / 12, 2 * (us - 1 + np.exp(-us)) / (us * us))


def _fit_bin(dt, s2, e2, model):
    """Weighted fit of deltaV^2(dt) in one bin -> (T, T_err, tau, tau_err, chi2, dof)."""
    w = 1.0 / e2
    if model == "linear":
        A = np.stack([np.ones_like(dt), -dt], axis=1)
        cov = np.linalg.inv(A.T @ (A * w[:, None]))
        p = cov @ (A.T @ (w * s2))
        r = s2 - A @ p
        chi2 = float((w * r * r).sum())
        b = p[1]
        tau = p[0] / (3 * b) if b > 0 else math.inf
        return float(p[0]), float(math.sqrt(cov[0, 0])), float(tau), math.nan, chi2, \
            dt.size - 2
    from scipy.optimize import least_squares

    T0 = float(s2[np.argmin(dt)])
    tau0 = max(float(dt.max()), 1e-12)

    def res(q):
        return (q[0] * _exp_shape(dt / math.exp(q[1])) - s2) * np.sqrt(w)

    sol = least_squares(res, [T0, math.log(tau0)], method="lm")
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((2, 2), np.nan)
    tau = math.exp(sol.x[1])
    return (float(sol.x[0]), float(math.sqrt(max(cov[0, 0], 0))), tau,
            float(tau * math.sqrt(max(cov[1, 1], 0))), float((sol.fun ** 2).sum()), dt.size - 2)


def _stride_bins(results: dict, ks, *, min_n: int):
    """The bins the strides' profiles share with >= ``min_n`` steps at every stride.

    Returns ``(bins, n_best)``: ``bins`` a list of ``(y, {"par": (dv, err), "perp": (dv,
    err)})``, each ``dv`` and ``err`` an array over the strides ``ks`` (the tables' units);
    ``n_best`` the largest over the shared bins of their fewest steps at any stride.
    Raises ``InputDataError`` when the tables share no bin.
    """
    tables = {k: results[k].table.set_index("y") for k in ks}
    ys = sorted(set.intersection(*(set(t.index) for t in tables.values())))
    if not ys:
        raise InputDataError("the strides' profiles share no bin")
    bins, n_best = [], 0
    for y in ys:
        n = min(int(tables[k].loc[y, "n"]) for k in ks)
        n_best = max(n_best, n)
        if n < min_n:
            continue
        bins.append((y, {c: (np.array([tables[k].loc[y, f"dv_{c}"] for k in ks], dtype=float),
                             np.array([tables[k].loc[y, f"dv_{c}_err"] for k in ks],
                                      dtype=float))
                         for c in ("par", "perp")}))
    return bins, n_best


def extrapolate_to_zero_interval(results: dict, *, frame_interval: float = 1.0,
                                 model: str = "linear", min_n: int = 100) -> pd.DataFrame:
    """Per-bin fluctuations at zero frame interval from :func:`profiles_at_strides`.

    Parameters
    ----------
    results : dict
        ``{stride: ProfilesResult}`` with velocities in the same units.
    frame_interval : float
        Duration of one stride-1 frame, in the time unit wanted for ``tau``.
    model : {"linear", "exponential"}
        See the module docstring for the assumption each makes.
    min_n : int
        Bins with fewer steps at any stride are left out.

    Returns
    -------
    DataFrame
        ``y`` and, for ``par`` and ``perp``: ``dv_<c>_0`` (zero-interval RMS, the
        same units as the inputs), its error, ``tau_<c>`` (decorrelation time,
        units of ``frame_interval``; from the slope for ``"linear"``,
        ``tau = T/(3b)``), ``chi2_<c>`` and ``dof``; plus ``dv_<c>_s<k>`` per stride.
    """
    if model not in MODELS:
        msg = f"model must be one of {MODELS}, got {model!r}"
        raise InvalidParameterError(msg)
    ks = sorted(results)
    need = 2 if model == "linear" else 3
    if len(ks) < need:
        msg = f"the {model!r} extrapolation needs at least {need} strides, got {ks}"
        raise InvalidParameterError(msg)
    dt = np.asarray(ks, dtype=float) * float(frame_interval)
    rows = []
    for y, series in _stride_bins(results, ks, min_n=min_n)[0]:
        row = {"y": y}
        for c in ("par", "perp"):
            s, e = series[c]
            for k, v in zip(ks, s):
                row[f"dv_{c}_s{k}"] = v
            ok = np.isfinite(s) & np.isfinite(e) & (e > 0)
            if ok.sum() < need:
                row.update({f"dv_{c}_0": np.nan, f"dv_{c}_0_err": np.nan,
                            f"tau_{c}": np.nan, f"chi2_{c}": np.nan})
                continue
            s2, e2 = s[ok] ** 2, (2 * s[ok] * e[ok]) ** 2
            T, Te, tau, _, chi2, dof = _fit_bin(dt[ok], s2, e2, model)
            row[f"dv_{c}_0"] = math.sqrt(T) if T > 0 else np.nan
            row[f"dv_{c}_0_err"] = Te / (2 * math.sqrt(T)) if T > 0 else np.nan
            row[f"tau_{c}"] = tau
            row[f"chi2_{c}"] = chi2
            row["dof"] = dof
        rows.append(row)
    return pd.DataFrame(rows)
