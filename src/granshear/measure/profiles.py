r"""Velocity and fluctuation profiles from particle tracks.

:func:`compute_profiles` turns a trackpy-schema track table (``frame``,
``particle``, ``x``, ``y`` in px, optionally ``ep``) into the mean azimuthal
velocity :math:`V(y)` and the RMS velocity fluctuations parallel and
perpendicular to the flow, as functions of the distance :math:`y` from the
inner cylinder in grain diameters (Bocquet et al. 2001, Secs. III-IV).

Method
------
*Steps.*  A step joins two consecutive frames of the same particle; steps
across a gap in the frame numbers are dropped (and counted), so every step is
a displacement over exactly one frame.  The step's chord ``d = p1 - p0`` is
projected on the polar unit vectors at its midpoint ``m = (p0 + p1)/2``
(about the cell centre): ``v_par = d . e_theta`` along the flow and
``v_perp = d . e_r`` across it; ``y = (|m| - R)/D``.  For a grain moving on a
circle the chord is exactly perpendicular to ``e_r(m)`` and its length
underestimates the arc by :math:`\Delta\phi^2/24` (< 1e-5 in the experiment).
Using the midpoint also makes the noise of ``y`` uncorrelated with that of
``v_perp``.

*Shear broadening.*  The mean velocity varies across a bin, so the raw
variance of ``v_par`` in a bin contains :math:`V'(y)^2 \operatorname{var}(y)`.
We subtract the local mean profile evaluated at each step's own ``y``: in
each bin the local profile is the least-squares line
:math:`V(y) \approx \bar v + b (y - \bar y)`, and the variance about it is

.. math:: s_\parallel^2 = \frac{n}{n-2}\left[\operatorname{var}(v) -
          \frac{\operatorname{cov}(v, y)^2}{\operatorname{var}(y)}\right],

computed from per-bin sums (so it is exact for a linear profile and leaves
:math:`V''^2 w^4/720` for a curved one, ~1e-4 V^2 for w = 1 d, delta = 2 d).

*Localization noise.*  A position measured with static error
:math:`\sigma` per coordinate adds :math:`2\sigma^2` to the variance of each
displacement component.  :math:`\sigma` comes from trackpy's ``ep`` column
(per step: ``ep0**2 + ep1**2``) or, without it, from the growth of the
radial displacement variance with the lag ``k``:
:math:`v_k \equiv \operatorname{var}(\Delta_k r) = 2\sigma^2 + k C_0 +
2\sum_{j<k}(k-j) C_j` with :math:`C_j` the step autocovariance.  The
quadratic extrapolation of :math:`v_1, v_2, v_3` to ``k = 0``,
:math:`3v_1 - 3v_2 + v_3 = 2\sigma^2 + 2(C_2 - C_1)`, is exact both for
uncorrelated steps (:math:`C_{j\ge1} = 0`) and for ballistic short-time motion
(:math:`C_1 = C_2`); caged motion with strongly anti-correlated steps biases it.
The noise need not be uniform: in rendered movies it grows towards the moving
wall (0.1 px far from it, 0.3 px at it, on the ``granshear demo`` movie), and
trackpy's ``ep`` underestimates it about tenfold there (0.02 px), which made the
weakest fluctuations 40 % too large (that was trackpy's centroid ``ep``; the
refinements' ``ep`` follows the noise far better).  By default
(``noise_source="ep"``) each bin subtracts twice the mean ``ep^2`` of its steps'
ends, and without an ``ep`` column it does what ``"auto"`` does: its own lag
estimate where its bootstrap error is below 25 %, the pooled one elsewhere
(docs/validation.md Sec. 10 (k) measured the twelve refinement x noise pairs on
13 rendered DEM movies and confirmed the winner on 2 fresh ones: with ``granshear
track``'s default ``--refine auto``, ``ep`` gave the smallest errors).  The noise is
subtracted from both components.  ``noise_source="static"`` measures it instead on the
outer wall's glued grains, at rest in the tracks (:mod:`granshear.measure.static_noise`;
docs/validation.md Sec. 10 (p): better than ``ep`` on sharp cameras, worse on a blurred
one, so not the default).

*Uncertainties.*  Successive frames are correlated, so errors come from a
block bootstrap over frames.  The block length is chosen from the
autocorrelation of the per-frame bin means of ``v_par`` and ``v_perp**2``:
with ``m`` the number of leading lags where it exceeds ``3/sqrt(n_frames)``,
blocks are ``2 m + 1`` frames.  Every estimator is a function of per-block,
per-bin sums, so the bootstrap resamples those (a matrix product), never the
raw steps.  A fluctuation is reported (not NaN) only when its corrected
variance exceeds twice its bootstrap standard error; unresolved bins are
listed in the metadata.  The bootstrap error does not include the noise
estimate's own systematic error, so where the subtracted noise is more than a
third of the raw variance (``NOISE_DOMINATED``: a 20 % error of the noise then
moves ``dv`` by more than 5 %) the bin is named in a warning and in the
metadata (``noise_dominated_y``, with ``noise_fraction_of_raw_variance`` per
bin): there the number rests on the noise estimate (docs/validation.md
Sec. 10 (m), (o), (p)).

Public API
----------
compute_profiles
    ``compute_profiles(tracks, *, center, inner_radius, grain_diameter, ...)``
    -> :class:`ProfilesResult`.
ProfilesResult
    The binned profiles and their metadata.
synthetic_tracks
    ``synthetic_tracks(...) -> (tracks, truth)``: numpy track tables with known profiles.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..units import Calibration, check_time_unit, require_positive
from .geometry import estimate_center, estimate_inner_radius
from .steps import (
    check_coordinate_range,
    check_duplicates,
    frame_sorted_grid,
    frame_sorted_pairs,
    order_rows,
    validate_tracks,
)

__all__ = ["ProfilesResult", "compute_profiles", "frame_step_sums", "synthetic_tracks",
           "TABLE_COLUMNS"]

log = logging.getLogger(__name__)

TABLE_COLUMNS = ("y", "y_mean", "v", "dv_par", "dv_perp", "n", "v_err", "dv_par_err",
                 "dv_perp_err", "shear_rate", "shear_rate_err", "density", "dv_par_raw",
                 "dv_perp_raw")

#: hexagonal close packing of discs, grains per d^2: the density normalisation
_HEX_DENSITY = 2.0 / math.sqrt(3.0)
#: a corrected variance must exceed this many bootstrap standard errors
_RESOLVE_Z = 2.0
# A corrected fluctuation "rests on the noise estimate" where the subtracted noise is more
# than this fraction f of the raw variance: d ln(dv) / d ln(noise) = -f / (2 (1 - f)) is
# then beyond -1/4, so a 20 % error of the noise estimate moves dv by more than 5 % (the
# estimates' measured errors are 0.6-1.9x on our cameras and up to 17x on the paper's
# black glass, docs/validation.md Sec. 10 (l), (m), (o)).
NOISE_DOMINATED = 1.0 / 3.0
# the relative error of the noise estimate whose effect on dv the warning states
NOISE_ERROR = 0.2
# per-step sums accumulated per (frame, bin)
_STATS = ("n", "ys", "ys2", "v", "v2", "vys", "u", "u2", "e")
_MAX_BINS = 10_000
_MAX_BLOCKS = 20_000      # bootstrap blocks (the replicate matrix is n_boot x blocks)
MAX_BOOT = 10_000         # bootstrap replicates: n_boot x _MAX_BLOCKS floats is 1.6 GB
_CHUNK = 1 << 18          # steps per chunk of the main pass: temporaries stay in cache
_SUBSAMPLE = 1_000_000    # steps used for the geometry, bin range and density
_LAG_MAX = 1_000_000      # about this many rows feed the lag-based noise estimate
#: the values of ``noise_source``
NOISE_SOURCES = ("auto", "lag", "pooled", "ep", "uncorrelated", "static", "static_or_ep")
#: the sources that measure the noise on the outer wall's glued grains
_STATIC_SOURCES = ("static", "static_or_ep")
#: Largest ``ep`` (grain diameters) of a position the profiles use (``max_ep``).
MAX_EP = 0.1
_LAG_MIN_SEGMENTS = 400   # fewer 4-frame segments in a bin: that bin uses the pooled noise


@dataclass
class ProfilesResult:
    """Profiles of one track table.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per radial bin; columns ``y`` (bin centre, d), ``y_mean``
        (centroid of the steps, d), ``v`` (mean velocity along the flow,
        positive in the inner wall's sense, d/frame or d/s), ``dv_par``,
        ``dv_perp`` (RMS fluctuations, corrected for noise and shear
        broadening; NaN when unresolved), ``n`` (steps), ``v_err``,
        ``dv_par_err``, ``dv_perp_err`` (block-bootstrap standard errors),
        ``shear_rate`` (dV/dy by centred differences, 1/frame or 1/s) and its
        error, ``density`` (grain centres per unit area of the bin within the
        field of view, over the hexagonal close-packing value 2/sqrt(3) per
        d^2) and ``dv_par_raw``, ``dv_perp_raw`` (uncorrected RMS, for
        diagnosis).
    metadata : dict
        Geometry (given and estimated), units, rotation sense, step counts,
        noise estimate, block length, unresolved bins and ``warnings``.
    """

    table: pd.DataFrame
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def warnings(self) -> list[str]:
        return self.metadata.get("warnings", [])


# --------------------------------------------------------------------------- helpers

def _azimuthal_check(mx, my, dx, dy, *, n_grid: int = 8, max_steps: int = 1_000_000):
    """Fraction of the coarse-grained mean motion that is radial (0 = azimuthal)."""
    stride = max(1, mx.size // max_steps)
    mx, my, dx, dy = mx[::stride], my[::stride], dx[::stride], dy[::stride]
    gx = np.clip(((mx - mx.min()) / (np.ptp(mx) + 1e-12) * n_grid).astype(np.int64), 0,
                 n_grid - 1)
    gy = np.clip(((my - my.min()) / (np.ptp(my) + 1e-12) * n_grid).astype(np.int64), 0,
                 n_grid - 1)
    cell = gx * n_grid + gy
    m = n_grid * n_grid
    cnt = np.bincount(cell, minlength=m)
    sx, sy = np.bincount(cell, mx, m), np.bincount(cell, my, m)
    ddx, ddy = np.bincount(cell, dx, m), np.bincount(cell, dy, m)
    ok = cnt > 0
    cx, cy = sx[ok] / cnt[ok], sy[ok] / cnt[ok]
    ex, ey = ddx[ok] / cnt[ok], ddy[ok] / cnt[ok]
    rr = np.hypot(cx, cy)
    speed = np.hypot(ex, ey)
    radial = np.abs(ex * cx + ey * cy) / np.where(rr > 0, rr, 1.0)
    w = speed * cnt[ok]
    if w.sum() == 0:
        return 0.0
    return float(np.sum(radial / np.where(speed > 0, speed, 1.0) * w) / w.sum())


def _first_correlated_lags(series_sum, series_n, thr, max_lag):
    """Number of leading lags whose count-weighted bin-averaged autocorrelation exceeds thr."""
    n_frames, _ = series_n.shape
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_t = np.where(series_n > 0, series_sum / np.maximum(series_n, 1), 0.0)
    ok = series_n > 0
    cnt = ok.sum(axis=0)
    mu = np.where(cnt > 0, (mean_t * ok).sum(axis=0) / np.maximum(cnt, 1), 0.0)
    a = np.where(ok, mean_t - mu, 0.0)
    var = (a * a).sum(axis=0) / np.maximum(cnt, 1)
    weight = np.where(var > 0, cnt, 0).astype(float)
    rho = []
    m = 0
    counting = True
    for k in range(1, max_lag + 1):
        pairs = (ok[k:] & ok[:-k]).sum(axis=0)
        c = (a[k:] * a[:-k]).sum(axis=0) / np.maximum(pairs, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.where(var > 0, c / var, 0.0)
        rk = float((r * weight).sum() / weight.sum()) if weight.sum() > 0 else 0.0
        rho.append(rk)
        if counting and abs(rk) >= thr:
            m = k
        else:
            counting = False
            if k >= 3 * max(m, 1):
                break
    return m, rho


def _estimates(S, noise2, shear_correction, noise_correction):
    """Per-bin estimators from sums ``S[..., bin, stat]`` (any leading shape); ``noise2``
    is the per-bin noise variance ``2 sigma^2`` (d^2), broadcast against ``S[..., 0]``."""
    n = S[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ym = S[..., 1] / n
        vyy = S[..., 2] / n - ym**2
        V = S[..., 3] / n
        vvv = S[..., 4] / n - V**2
        cvy = S[..., 5] / n - V * ym
        U = S[..., 6] / n
        vuu = S[..., 7] / n - U**2
        var_par_raw = vvv * n / (n - 1)
        var_perp_raw = vuu * n / (n - 1)
        if shear_correction:
            lin = np.where(vyy > 0, vvv - cvy**2 / vyy, vvv)
            var_par = lin * n / (n - 2)
        else:
            var_par = var_par_raw
        var_perp = var_perp_raw
        if noise_correction:
            var_par = var_par - noise2
            var_perp = var_perp - noise2
        small = n < 3
    for arr in (var_par, var_perp, var_par_raw, var_perp_raw):
        arr[small] = np.nan
    return {"n": n, "ym": ym, "v": V, "var_par": var_par, "var_perp": var_perp,
            "var_par_raw": var_par_raw, "var_perp_raw": var_perp_raw}


def _noise_error_effect(fraction, error=NOISE_ERROR):
    """What a relative error ``error`` of the subtracted noise does to ``dv``, as text.

    With ``f`` the noise's fraction of the raw variance, the corrected variance is
    ``raw (1 - f)``; a noise estimate that is ``error`` too large or too small leaves
    ``raw (1 - f -+ error f)``, so ``dv`` moves by the factor
    ``sqrt(1 -+ error f / (1 - f))`` (exactly, not linearized: the two signs differ).
    Where ``error f / (1 - f) >= 1`` a noise that much larger than estimated leaves no
    fluctuation at all (-100 %).  The text gives the range over ``fraction``'s bins of
    each sign, e.g. ``-43 %`` and ``+29 %`` for one bin at ``f = 0.77``.
    """
    g = error * np.asarray(fraction, float) / (1.0 - np.asarray(fraction, float))
    up = 100 * (np.sqrt(1.0 + g) - 1.0)
    down = 100 * (1.0 - np.sqrt(np.clip(1.0 - g, 0.0, None)))
    def span(v, sign):
        lo, hi = (f"{sign}{x:.0f}" for x in (np.nanmin(v), np.nanmax(v)))
        return lo if lo == hi else f"{lo} to {hi}"
    pct = f"{100 * error:.0f} %"
    return (f"{span(down, '-')} % (noise {pct} larger than estimated) or "
            f"{span(up, '+')} % ({pct} smaller)")


def _range_text(values):
    """``"a-b"`` (or ``"a"``) of the smallest and largest of ``values``, rounded."""
    lo, hi = (f"{v:.0f}" for v in (np.nanmin(values), np.nanmax(values)))
    return lo if lo == hi else f"{lo}-{hi}"


def _nanstd(a):
    """Standard deviation over axis 0 ignoring NaN; NaN where fewer than 2 values."""
    ok = np.isfinite(a)
    k = ok.sum(axis=0)
    z = np.where(ok, a, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = z.sum(axis=0) / k
        var = (np.where(ok, a - mean, 0.0) ** 2).sum(axis=0) / (k - 1)
    return np.where(k >= 2, np.sqrt(np.where(k >= 2, var, 0.0)), np.nan)


def _gradient(v, y):
    """dV/dy by centred differences over the bins where v is finite (last axis)."""
    out = np.full(v.shape, np.nan)
    ok = np.isfinite(y) & np.all(np.isfinite(v.reshape(-1, v.shape[-1])), axis=0)
    if ok.sum() >= 2:
        out[..., ok] = np.gradient(v[..., ok], y[ok], axis=-1)
    return out


def _lag_add(x, y, rows, fkey, cx, cy, R, D, w, n_bins, out):
    """Add radial lag-k (k = 1, 2, 3) displacement sums of 4-frame segments ``rows``.

    ``out`` has shape ``(n_fc * n_bins, 7)``: segments are binned by the radius of
    their mid-point, so that the noise is estimated where it is subtracted.
    """
    m = out.shape[0]
    r0 = rows[0]
    x0, y0 = x[r0] - cx, y[r0] - cy
    x3, y3 = x[rows[3]] - cx, y[rows[3]] - cy
    rm = 0.5 * (np.sqrt(x0 * x0 + y0 * y0) + np.sqrt(x3 * x3 + y3 * y3))
    b = np.floor((rm - R) / (D * w)).astype(np.int64)
    ok = (b >= 0) & (b < n_bins)
    key = (fkey * n_bins + b)[ok]
    out[:, 0] += np.bincount(key, minlength=m)
    x0, y0 = x0[ok], y0[ok]
    for k in (1, 2, 3):
        xk, yk = x[rows[k][ok]] - cx, y[rows[k][ok]] - cy
        mx, my = 0.5 * (x0 + xk), 0.5 * (y0 + yk)
        dr = ((xk - x0) * mx + (yk - y0) * my) / np.sqrt(mx * mx + my * my)
        out[:, 2 * k - 1] += np.bincount(key, dr, m)
        out[:, 2 * k] += np.bincount(key, dr * dr, m)
    return int(ok.sum())


def _noise_per_bin(source, const, have_ep, lag, Stot, Sboot, W, starts, D, info, warnings):
    """Per-bin noise variance ``2 sigma^2`` (d^2) and its bootstrap replicates.

    ``"lag"``: the per-bin lag extrapolation (pooled over bins where a bin has
    fewer than 400 segments or a non-positive estimate).  ``"ep"``: trackpy's
    ``ep``.  ``"auto"``: the per-bin lag estimate where the data determine it
    (bootstrap standard error below 25 % of the value), else ``ep`` (else the
    pooled lag estimate).
    """
    n_boot, n_bins = Sboot.shape[0], Sboot.shape[1]
    if const is not None:
        return np.full(n_bins, const), np.full((n_boot, n_bins), const)
    with np.errstate(invalid="ignore", divide="ignore"):
        ep_bin = Stot[:, 8] / Stot[:, 0] if have_ep else None
        ep_boot = Sboot[..., 8] / Sboot[..., 0] if have_ep else None
    if lag is None:
        if have_ep:
            info["method"] = "trackpy ep column"
            info["sigma_px"] = float(np.sqrt(np.nansum(Stot[:, 8]) / Stot[:, 0].sum() / 2) * D)
            return np.nan_to_num(ep_bin), np.nan_to_num(ep_boot)
        info["method"] = "none"
        return np.zeros(n_bins), np.zeros((n_boot, n_bins))
    Lb = np.add.reduceat(lag, starts, axis=0)                      # (blocks, bins, 7)
    Lboot = (W @ Lb.reshape(Lb.shape[0], -1)).reshape(n_boot, *Lb.shape[1:])
    Ltot = lag.sum(axis=0)
    # lag sums are in px^2; ep sums were converted to d^2 in _accumulate
    c0 = max(float(_noise2_from_lags(Ltot.sum(axis=0))[0]), 0.0) / D**2
    c0b = np.maximum(_noise2_from_lags(Lboot.sum(axis=1))[0], 0.0) / D**2   # (n_boot,)
    c_bin = _noise2_from_lags(Ltot)[0] / D**2
    c_boot = _noise2_from_lags(Lboot)[0] / D**2                              # (n_boot, bins)
    n_seg = Ltot[:, 0]
    with np.errstate(invalid="ignore"):
        c_err = _nanstd(c_boot)
    enough = (n_seg >= _LAG_MIN_SEGMENTS) & np.isfinite(c_bin) & (c_bin > 0)
    pooled, pooled_boot = np.full(n_bins, c0), np.repeat(c0b[:, None], n_bins, 1)
    if source == "pooled":
        use = np.zeros(n_bins, dtype=bool)
        fb, fb_boot, fb_name = pooled, pooled_boot, "pooled lag"
    elif source == "lag":
        use = enough
        fb, fb_boot, fb_name = pooled, pooled_boot, "pooled lag"
    else:  # auto: a bin's own estimate where the data determine it (error < 25 %)
        use = enough & (c_err < 0.25 * c_bin)
        if source == "uncorrelated":
            # v1 - 2 v2 + v3 = 2 C2, free of white localization noise: where it is not
            # consistent with 0 the steps are correlated and the extrapolation is biased
            c2 = _lag_curvature(Ltot) / D**2
            with np.errstate(invalid="ignore"):
                c2_err = _nanstd(_lag_curvature(Lboot) / D**2)
            info["step_covariance_lag2_px2"] = [float(v) for v in 0.5 * c2 * D**2]
            info["step_covariance_lag2_err_px2"] = [float(v) for v in 0.5 * c2_err * D**2]
            use &= np.abs(c2) <= 2 * c2_err
        fb, fb_boot, fb_name = ((ep_bin, ep_boot, "ep") if have_ep
                                else (pooled, pooled_boot, "pooled lag"))
    noise2 = np.where(use, c_bin, fb)
    noise2_boot = np.where(use[None], c_boot, fb_boot)
    names = np.where(use, "lag", fb_name)
    info["method"] = (f"{source}: lag extrapolation 3 v1 - 3 v2 + v3 = 2 sigma^2; per bin "
                      + ", ".join(f"{k} x{int((names == k).sum())}" for k in np.unique(names)))
    info["source_per_bin"] = [str(v) for v in names]
    info["sigma_px_per_bin"] = [float(v) for v in np.sqrt(np.maximum(noise2, 0) / 2) * D]
    info["segments_per_bin"] = [int(v) for v in n_seg]
    info["sigma_px"] = float(np.sqrt(c0 / 2) * D)
    info["sigma_px_err"] = float(np.std(np.sqrt(c0b / 2), ddof=1) * D)
    return np.nan_to_num(noise2), np.nan_to_num(noise2_boot)


def _lag_curvature(L):
    """``v1 - 2 v2 + v3 = 2 C2`` (px^2) from lag sums ``L[..., 7]`` (no white noise in it)."""
    v = _noise2_from_lags(L)[1]
    return v[0] - 2 * v[1] + v[2]


def _noise2_from_lags(L):
    """2 sigma^2 (px^2) from lag sums ``L[..., 7]``: quadratic extrapolation to lag 0."""
    n = L[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        v = [L[..., 2 * k] / n - (L[..., 2 * k - 1] / n) ** 2 for k in (1, 2, 3)]
    return 3 * v[0] - 3 * v[1] + v[2], v


# --------------------------------------------------------------------------- main

def _resolve_geometry(center, inner_radius, D, chords, frames, group, warnings):
    """Centre and inner radius (given or estimated) and the flow-direction check.

    ``chords`` are the subsampled step ends ``(x0, y0, x1, y1)`` in px,
    ``frames`` their frame numbers and ``group`` a split into two independent
    halves (particle parity) for the centre fit.  Returns ``cx, cy, R``, the
    geometry metadata and the midpoints ``(mx, my, r)`` about the centre.
    """
    xs0, ys0, xs1, ys1 = chords
    geometry: dict[str, Any] = {"grain_diameter_px": D}
    if center is None:
        (cx, cy), cdiag = estimate_center(xs0, ys0, xs1, ys1, group=group)
        geometry["center_source"] = ("estimated from the velocity field (chords perpendicular "
                                     "to radii)")
        # uncertainty: the scatter of the estimates from 8 consecutive parts of the record
        fs = frames
        part = np.minimum((np.argsort(np.argsort(fs, kind="stable")) * 8) // fs.size, 7)
        est = []
        for k in range(8):
            h = part == k
            try:
                est.append(estimate_center(xs0[h], ys0[h], xs1[h], ys1[h], group=group[h])[0])
            except InputDataError:
                pass
        # robust scatter (MAD): estimates from small parts of a short arc are heavy-tailed
        if len(est) >= 3:
            e = np.array(est)
            mad = 1.4826 * np.median(np.abs(e - np.median(e, axis=0)), axis=0)
            spread = float(np.hypot(*mad) / np.sqrt(len(est)))
        else:
            spread = float("nan")
        cdiag["uncertainty_px"] = spread  # conservative on short arcs (small parts: dilution)
        geometry["center_estimate"] = cdiag
        if not math.isfinite(spread):  # "uncertain by ~nan px" said nothing
            warnings.append(f"the uncertainty of the estimated centre is unknown: only "
                            f"{len(est)} of 8 parts of the record gave a centre of their own "
                            "(a short record?): y and the profiles inherit its error; "
                            "measure the centre and pass --center")
        elif not spread <= 0.5 * D:
            warnings.append(f"the estimated centre is uncertain by ~{spread:.3g} px (scatter "
                            "over 8 parts of the record; small field of view?): y and the "
                            "profiles inherit it; measure the centre and pass --center")
    else:
        try:
            cx, cy = (float(c) for c in center)
        except (TypeError, ValueError):
            msg = f"center must be two numbers (cx, cy) in px, got {center!r}"
            raise InvalidParameterError(msg) from None
        if not (math.isfinite(cx) and math.isfinite(cy)):
            msg = f"center must be finite, got {center!r}"
            raise InvalidParameterError(msg)
        for name, v in (("cx", cx), ("cy", cy)):
            check_coordinate_range(name, abs(v), where="center (--center)")
        geometry["center_source"] = "given"
    geometry["center_px"] = [cx, cy]
    smx, smy = 0.5 * (xs0 + xs1) - cx, 0.5 * (ys0 + ys1) - cy
    sr = np.hypot(smx, smy)
    if inner_radius is None:
        R, rdiag = estimate_inner_radius(sr, D)
        geometry["inner_radius_source"] = "estimated: innermost tracked grains touch the wall"
        geometry["inner_radius_estimate"] = rdiag
        if R <= 0:
            msg = (f"estimated inner radius {R:.3g} px is not positive; the centre "
                   f"({cx:.1f}, {cy:.1f}) px lies inside the tracked region. Give --inner-radius")
            raise InputDataError(msg)
    else:
        R = require_positive(inner_radius, "inner_radius", "give it in px (--inner-radius)")
        check_coordinate_range("inner_radius", R, where="radius (--inner-radius)")
        geometry["inner_radius_source"] = "given"
    geometry["inner_radius_px"] = R

    radial_fraction = _azimuthal_check(smx, smy, xs1 - xs0, ys1 - ys0)
    geometry["radial_fraction_of_mean_motion"] = radial_fraction
    if radial_fraction > 0.5:
        msg = (f"the mean motion is not azimuthal about the centre ({cx:.1f}, {cy:.1f}) px: "
               f"{radial_fraction:.0%} of it is radial. The centre is wrong (far from the cell "
               "axis); give the correct --center or omit it to estimate it from the tracks")
        raise InputDataError(msg)
    if radial_fraction > 0.2:
        warnings.append(f"{radial_fraction:.0%} of the coarse-grained mean motion is radial "
                        "about the given centre; check the centre")
    return cx, cy, R, geometry, (smx, smy, sr)


def _check_arguments(grain_diameter, fps, px_per_mm, bin_width, n_boot, time_unit="s"):
    """The calibration, bin width and bootstrap size of :func:`compute_profiles`, checked
    (shared with :func:`granshear.measure.profiles_stream.profiles_of_file`)."""
    check_time_unit(time_unit, "time_unit")
    cal = Calibration(grain_diameter_px=grain_diameter, fps=fps, px_per_mm=px_per_mm,
                      fps_time_unit=time_unit)
    w = require_positive(bin_width, "bin_width (--bin-width)",
                         "give the radial bin width in grain diameters")
    if int(n_boot) < 20:
        msg = f"n_boot (--n-boot) must be >= 20 for a usable bootstrap error, got {n_boot!r}"
        raise InvalidParameterError(msg)
    if int(n_boot) > MAX_BOOT:
        # the replicate weights are n_boot x blocks floats (up to 20000 blocks): 1e8
        # replicates ran out of memory after the sums were done
        msg = (f"n_boot (--n-boot) must be at most {MAX_BOOT} (the relative error of a "
               f"bootstrap error is about 1/sqrt(2 n_boot): 5 % at the default 200, 0.7 % at "
               f"{MAX_BOOT}; more replicates only cost memory), got {n_boot!r}")
        raise InvalidParameterError(msg)
    return cal, w, int(n_boot)


def compute_profiles(tracks, *, center, inner_radius, grain_diameter, bin_width=1.0, fps=None,
                     px_per_mm=None, static_error=None, noise_source="ep", n_boot=200,
                     rng=None, y_max=None,
                     noise_correction=True, shear_correction=True,
                     max_ep=MAX_EP, wall_margin=None, time_unit="s") -> ProfilesResult:
    """Mean velocity and RMS fluctuation profiles from a track table.

    Parameters
    ----------
    tracks : pandas.DataFrame
        trackpy schema: ``frame`` (int), ``particle`` (int), ``x``, ``y``
        (px), optionally ``ep`` (static error per coordinate, px).  Not
        modified.
    center : (float, float) or None
        Cell centre in px; ``None`` estimates it from the velocity field.
    inner_radius : float or None
        Inner-cylinder radius in px; ``None`` estimates it from the innermost
        tracked grains (assumed touching the wall).
    grain_diameter : float
        Grain diameter ``D`` in px: the length unit of the output.
    bin_width : float
        Radial bin width in grain diameters; bins start at the inner wall.
    fps : float or None
        Frame rate, frames per ``time_unit``; velocities in d/s (d per ``time_unit``)
        when given, else d/frame.
    px_per_mm : float or None
        Image scale; when given the table also has ``y_mm`` and the speeds in mm/s
        (``v_mm_s``, ... with ``fps``; ``v_mm_frame``, ... without), and the
        metadata's ``conversion`` records the factors.
    static_error : float or None
        Localization error per coordinate in px; overrides ``noise_source``.
        ``0`` disables the noise correction.
    noise_source : {"auto", "lag", "pooled", "ep", "uncorrelated", "static", "static_or_ep"}
        ``"static"``: ``2 sigma_static^2`` in every bin, measured on the outer wall's
        glued grains, which are at rest, so that their steps are locating noise
        (:func:`granshear.measure.static_noise.static_wall_noise`: tracks at rest within
        the wall's band of ``y = y_max``, found without the truth; ``sigma_static^2`` the
        mean of the two coordinates' ``<step^2> / 2``, its error a bootstrap over those
        grains, carried into the fluctuations' errors); needs ``y_max``, the outer
        wall's line, and raises ``InputDataError`` naming what is missing where the
        tracks show too few static grains (docs/validation.md Sec. 10 (o), (p));
        ``"static_or_ep"``: the same, falling back to ``"ep"`` with the reason in the
        warnings and ``metadata["noise"]["static_fallback"]``.
        ``"lag"``: the noise variance of each bin from the lag dependence of the
        radial displacement variance of the segments in that bin (pooled over
        bins where a bin has fewer than 400 segments); ``"pooled"``: one lag
        estimate for all bins (most precise when the noise is uniform);
        ``"ep"`` (default): the tracks' ``ep`` column (as ``"auto"`` without one);
        ``"auto"``: the per-bin lag
        estimate where its bootstrap error is below 25 % of its value, ``ep``
        (else the pooled estimate) elsewhere; ``"uncorrelated"``: as ``"auto"``,
        but a bin's lag estimate only where its steps two frames apart are
        uncorrelated (``v1 - 2 v2 + v3 = 2 C2``, untouched by white noise, within
        2 bootstrap errors of 0).  Over five rendered DEM movies and 2-4 frame
        intervals each, ``"auto"`` had the smallest worst-bin and mean error of
        the fluctuations (docs/validation.md Sec. 10 (d)); on 13 movies of up to
        2550 frames, with ``refine="auto"`` tracks, ``"ep"`` had (Sec. 10 (k)).  On
        synthetic movies trackpy's ``ep``
        underestimates the step noise about tenfold (0.02 px against 0.1-0.3 px
        measured, growing towards the moving wall), which biases weak
        fluctuations high; the per-bin lag estimate recovers them to ~7 %.
        Caveat: the lag estimate ``3 v1 - 3 v2 + v3`` is exact for white noise on
        top of ballistic or diffusive motion, but motion that decorrelates within
        a few frames (caged rattling, an Ornstein-Uhlenbeck position with lag-one
        correlation ``rho``) adds ``2 s^2 (1 - rho)^3`` to it (``s^2`` the rattling
        variance): on noise-free synthetic tracks with short caging this takes
        1-26 % off ``dv_perp``.  On rendered DEM movies at 0.1-2 tau the bias has the
        other sign: the true steps across the flow persist over about one interval
        (``C1`` = +0.2 to +0.36 of their variance, ``C2`` about 0), so the estimate is
        short by 0.45-0.64 of the step variance, and in the slow bins of a long movie,
        where it is precise and ``"auto"`` uses it, the fluctuations come out 24-29 %
        high when ``ep`` follows the noise (``refine="occlusion"``); with ``refine="fit"``,
        whose ``ep`` misses the partly hidden grains' noise, ``"auto"`` is the better one
        (docs/validation.md Sec. 10 (k)).  A warning says so when the linear and
        quadratic extrapolations disagree; with a trustworthy ``ep`` or a known
        ``static_error``, pass it.
    n_boot : int
        Bootstrap replicates (>= 20).
    rng : numpy.random.Generator, int or None
        Random source of the bootstrap.
    y_max : float or None
        Outer edge of the last bin (d); default: the farthest step of a strided
        subsample of at most 1e6 steps (steps beyond are counted in the metadata).
    noise_correction, shear_correction : bool
        Switch the two variance corrections (for diagnosis; keep both on).
    max_ep : float or None
        d (default ``MAX_EP`` = 0.1).  With an ``ep`` column, a step with an end whose
        ``ep`` exceeds ``max_ep`` grain diameters, or is NaN or infinite, is left out of
        every sum, and the others' ``ep`` is used (counted in
        the metadata, ``counts["steps_ep_above_max"]``, and warned about): a position
        that uncertain is not a position, and the ``ep`` noise correction is a *mean*
        of ``ep^2``, which a handful of such features (a dim spot whose fitted
        amplitude is near zero has ``ep`` of tens to hundreds of px) would ruin: on a
        16 px/d rendered DEM movie 0.05 % of the features had ``ep`` > 1 px, up to
        229 px, and left three bins' fluctuations unresolved and a fourth 15 % low
        (docs/validation.md Sec. 10 (g)).  ``None`` keeps every step (and a single
        non-finite ``ep`` then disables the ``ep`` column: the noise from the lags).
    wall_margin : float or None
        d.  A step with an end closer than ``wall_margin`` to the inner wall
        (``y < wall_margin``, ``y`` from ``inner_radius``) or, with ``y_max`` (then
        the outer wall's line: the gap between the walls' grain centres), to the
        outer wall (``y > y_max - wall_margin``) is left out of every sum (counted,
        ``counts["steps_near_wall"]``): a camera that sees the rough walls' glued
        grains locates them as features, which move with their wall (docs/validation.md
        Sec. 10 (g): 36 % of the first bin's features and 52 % of the last's on a
        rendered DEM movie, +47 % on the first bin's mean velocity).  Measure it
        from the movie: the features' density across the gap is empty between the
        band of the wall's grains and the first flowing layer
        (:func:`granshear.measure.walls.wall_margins`).  ``None`` (default) keeps
        every step.
    time_unit : str
        The time unit ``fps`` counts frames in (default ``"s"``), named in every
        unit of the output: ``"ms"``, ``"tau"``, or ``"d/c"`` for a simulation whose
        speeds are in a scale ``c`` (speeds then in ``c``, shear rates in ``c/d``;
        :func:`granshear.units.check_time_unit`).  Ignored without ``fps``.

    Returns
    -------
    ProfilesResult

    Raises
    ------
    InputDataError
        Malformed tracks (missing columns, NaN, duplicates) or a geometry
        that does not contain them.
    InvalidParameterError
        Non-positive grain diameter, bin width, fps or ``n_boot < 20``.
    """
    warnings: list[str] = []
    cal, w, n_boot = _check_arguments(grain_diameter, fps, px_per_mm, bin_width, n_boot,
                                      time_unit)
    D = cal.grain_diameter_px
    rng = np.random.default_rng(rng)
    frame, particle, x, y, ep, pairs, step, n_gap_pairs, is_sorted_strict_unit, n_rows = \
        _step_rows(tracks)
    n_cand = frame.size - step if pairs is None else pairs[0].size

    # ---- a strided subsample of the steps fixes the geometry and the bin range cheaply
    stride = max(1, n_cand // _SUBSAMPLE)
    sub = slice(0, n_cand, stride)
    if pairs is None:
        ok_s = ((particle[step:][sub] == particle[:-step][sub])
                & ((frame[step:] - frame[:-step])[sub] == 1))
        if not ok_s.any():
            if stride == 1 or not ((particle[step:] == particle[:-step])
                                   & (frame[step:] - frame[:-step] == 1)).any():
                raise InputDataError(_NO_STEP)
        r0s = np.arange(n_cand)[sub][ok_s]
        r1s = r0s + step
    else:
        r0s, r1s = pairs[0][sub], pairs[1][sub]
    finite = None if ep is None else np.isfinite(ep)
    # with a bound, a non-finite ep is an undetermined position (its steps left out);
    # without one, a single non-finite ep disables the ep column (as before max_ep)
    ep_bound = _ep_bound(max_ep, D, finite is not None and bool(finite.any()))
    have_ep = ep_bound is not None or (finite is not None and bool(finite.all()))
    n_ep = [0]
    n_wall = [0]
    f_min = int(frame.min())
    n_frames = int(frame.max()) - f_min + 1
    pl = _plan(D, w, (x[r0s], y[r0s], x[r1s], y[r1s]), frame[r0s],
               (particle[r0s] % 2).astype(bool), center=center, inner_radius=inner_radius,
               y_max=y_max, noise_source=noise_source, static_error=static_error,
               have_ep=have_ep, n_frames=n_frames, warnings=warnings)
    band = _wall_band(wall_margin, y_max, pl.R, D, warnings)

    def static_rows():
        cols = validate_tracks(tracks)
        return cols["frame"], cols["particle"], cols["x"], cols["y"], cols.get("ep")

    _static_step(pl, static_rows, D=D, y_max=y_max, max_ep_px=ep_bound,
                 noise_source=noise_source, warnings=warnings)
    F, lag, counts, n_lag, n_gap = _accumulate(
        frame, particle, x, y, ep, pairs, n_cand=n_cand, center=(pl.cx, pl.cy), R=pl.R, D=D,
        w=w, n_bins=pl.n_bins, f_min=f_min, coarse=pl.coarse, n_fc=pl.n_fc,
        noise_from_ep=pl.acc_ep, use_lags=pl.use_lags,
        n_gap_possible=not is_sorted_strict_unit and pairs is None and step == 1, step=step,
        ep_bound=ep_bound, n_ep_out=n_ep, wall_band=band, n_wall_out=n_wall)
    return _complete(pl, F, lag, n_lag, n_gap + n_gap_pairs, counts, n_rows=n_rows,
                     n_frames=n_frames, cal=cal, w=w, n_boot=n_boot, rng=rng,
                     noise_source=noise_source, noise_correction=noise_correction,
                     shear_correction=shear_correction, warnings=warnings,
                     n_ep=n_ep[0], max_ep=None if ep_bound is None else max_ep,
                     n_wall=n_wall[0], wall_margin=wall_margin)


def _wall_band(wall_margin, y_max, R, D, warnings):
    """``wall_margin`` (d) checked, as the squared radii (px^2) between which a step's
    ends must lie, or None (no margin)."""
    if wall_margin is None:
        return None
    try:
        m = float(wall_margin)
    except (TypeError, ValueError):
        m = math.nan
    if not (math.isfinite(m) and m >= 0):
        msg = (f"wall_margin (--wall-margin) must be a finite distance >= 0 in grain "
               f"diameters or None, got {wall_margin!r}")
        raise InvalidParameterError(msg)
    if y_max is not None and not 2 * m < float(y_max):
        msg = (f"wall_margin (--wall-margin) {m:g} d leaves nothing of the {float(y_max):g}-d "
               "gap (y_max) between the two walls' margins; give a margin below half the gap")
        raise InvalidParameterError(msg)
    lo = max(R + m * D, 0.0)
    if y_max is None:
        warnings.append(f"wall_margin = {m:g} d applied at the inner wall only: give y_max "
                        "(the gap between the walls' grain centres) for the outer wall's")
        return lo * lo, math.inf
    hi = R + (float(y_max) - m) * D
    return lo * lo, hi * hi



def _ep_bound(max_ep, D, have_ep):
    """``max_ep`` (d) checked, as px, or None (no bound, or no usable ``ep``)."""
    if max_ep is None:
        return None
    try:
        m = float(max_ep)
    except (TypeError, ValueError):
        m = math.nan
    if not m > 0 or math.isnan(m):
        msg = f"max_ep must be a positive number of grain diameters or None, got {max_ep!r}"
        raise InvalidParameterError(msg)
    return m * D if have_ep else None


_NO_STEP = ("tracks contain no step between consecutive frames of the same particle; "
            "check that 'particle' links grains across frames (run the linker)")


def _step_rows(tracks):
    """The validated track columns in an order :func:`_accumulate` walks the steps of.

    Returns ``frame, particle, x, y, ep, pairs, step, n_gap_pairs, strict, n_rows``:
    ``pairs`` (frame-sorted rows without a grid) or the row offset ``step`` of a step
    (1 in particle order, ``n_ids`` on the frame grid), the steps across frame gaps
    already dropped, whether the rows were strictly particle-sorted with unit frame
    steps, and the number of input rows.  Raises InputDataError when no step exists.
    """
    cols = validate_tracks(tracks)
    frame, particle, x, y = cols["frame"], cols["particle"], cols["x"], cols["y"]
    ep = cols.get("ep")
    n_rows = frame.size
    mode, order, strict = order_rows(frame, particle)
    if mode == "permute":
        frame, particle, x, y = frame[order], particle[order], x[order], y[order]
        ep = None if ep is None else ep[order]
        check_duplicates(frame, particle)  # (excluded by construction in the other modes)
    pairs = None
    n_gap_pairs = 0
    step = 1
    if mode == "frame":
        grid = frame_sorted_grid(frame, particle, x, y, ep)
        if grid is not None:
            frame, particle, x, y, ep, step, n_gap_pairs = grid
        else:
            pairs = frame_sorted_pairs(frame, particle)
            n_gap_pairs = pairs[2]
    n_cand = frame.size - step if pairs is None else pairs[0].size
    if n_cand == 0:
        raise InputDataError(_NO_STEP)
    return frame, particle, x, y, ep, pairs, step, n_gap_pairs, strict, n_rows


def frame_step_sums(tracks, *, center, inner_radius, grain_diameter, bin_width, n_bins,
                    max_ep=MAX_EP):
    """Per frame and bin, the steps of :func:`compute_profiles` and their along-flow sum.

    The same pass over the same steps as the profiles (one-frame steps of a particle,
    binned by the radius of their midpoint, the along-flow chord of each; with an ``ep``
    column, a step with an end beyond ``max_ep`` left out as there), without the
    geometry estimate, the corrections and the bootstrap: for estimates that resample
    the steps themselves (:func:`granshear.dem.camera.paired_velocity_error`).

    Parameters
    ----------
    tracks : pandas.DataFrame
        trackpy schema (px).
    center : (float, float)
        Cell centre, px.
    inner_radius, grain_diameter : float
        px.
    bin_width : float
        d; bins start at ``inner_radius``.
    n_bins : int
    max_ep : float or None
        d, as in :func:`compute_profiles` (the same default).

    Returns
    -------
    frames : ndarray of int, shape (n_frames,)
        Every frame from the first to the last of the table (the step's first frame).
    count : ndarray, shape (n_frames, n_bins)
        Steps starting in each frame, per bin.
    along : ndarray, shape (n_frames, n_bins)
        Sum of their along-flow chords, d, counter-clockwise positive (the profiles
        report the flow's sense as positive): summed over the frames, ``along / count``
        is the profile's ``v`` in d/frame up to that sign.
    """
    frame, particle, x, y, ep, pairs, step, _, _, _ = _step_rows(tracks)
    n_cand = frame.size - step if pairs is None else pairs[0].size
    f_min = int(frame.min())
    n_frames = int(frame.max()) - f_min + 1
    D = float(grain_diameter)
    ep_bound = _ep_bound(max_ep, D, ep is not None and bool(np.isfinite(ep).any()))
    F, _, _, _, _ = _accumulate(
        frame, particle, x, y, ep, pairs, n_cand=n_cand, center=tuple(map(float, center)),
        R=float(inner_radius), D=D, w=float(bin_width), n_bins=int(n_bins),
        f_min=f_min, coarse=1, n_fc=n_frames, noise_from_ep=False, use_lags=False,
        n_gap_possible=False, step=step, ep_bound=ep_bound)
    return f_min + np.arange(n_frames), F[:, :, 0], F[:, :, 3]


def _plan(D, w, chords, sub_frames, sub_group, *, center, inner_radius, y_max, noise_source,
          static_error, have_ep, n_frames, warnings):
    """Geometry, bins, noise source and frame coarsening from the strided subsample of the
    steps (``chords`` ``(x0, y0, x1, y1)`` px, their frames and particle-parity groups)."""
    xs0, ys0, xs1, ys1 = chords
    extent = max(float(np.ptp(xs0)), float(np.ptp(ys0))) if xs0.size else 0.0
    if D > extent / 2:
        msg = (f"grain_diameter {D:.4g} px is more than half the extent of the tracks "
               f"({np.ptp(xs0):.4g} x {np.ptp(ys0):.4g} px): give the diameter of one grain in "
               "px (--grain-diameter)")
        raise InvalidParameterError(msg)

    cx, cy, R, geometry, (smx, smy, sr) = _resolve_geometry(
        center, inner_radius, D, (xs0, ys0, xs1, ys1), sub_frames, sub_group, warnings)
    sy = (sr - R) / D

    def inside_error(n_in, n_all):
        msg = (f"{n_in} of {n_all} steps ({n_in / n_all:.0%}) lie inside the inner radius "
               f"{R:.1f} px about the centre ({cx:.1f}, {cy:.1f}) px: the geometry does not "
               "contain the tracks. Check --center / --inner-radius (px) or omit them to "
               "estimate them")
        return InputDataError(msg)

    if (sy < 0).mean() > 0.5:
        raise inside_error(int((sy < 0).sum()), sy.size)
    span = float(np.max(sy)) if sy.size else 0.0
    if span < w:
        msg = (f"the tracks reach only {span:.3g} grain diameters from the inner wall "
               f"({span * D:.4g} px at a grain diameter of {D:.4g} px): less than one "
               f"{w:g}-d bin; check --grain-diameter (the grain diameter in px)")
        raise InvalidParameterError(msg)
    top = (float(sy.max()) if y_max is None
           else require_positive(y_max, "y_max (--y-max)", "the gap in grain diameters"))
    n_float = float(np.ceil(top / w))  # a float: 1e300 / 1 is no integer to print in full
    if not n_float <= _MAX_BINS:
        many = f"{n_float:.3g}" if math.isfinite(n_float) else "more than 1e308"
        if y_max is not None:
            msg = (f"y_max (--y-max) {top:.3g} d in bins of {w:.3g} d makes {many} bins "
                   f"(at most {_MAX_BINS}): give the gap width in grain diameters as --y-max "
                   "(e.g. 16), or a wider --bin-width")
            raise InvalidParameterError(msg)
        if top <= _MAX_BINS:  # a sane extent cut into too many bins
            msg = (f"bin_width (--bin-width) {w:.3g} d over the {top:.3g} d the tracks span "
                   f"makes {many} bins (at most {_MAX_BINS}): give a bin width of "
                   "order 1 grain diameter")
            raise InvalidParameterError(msg)
        msg = (f"the tracks extend to y = {top:.3g} d from the inner wall ({many} bins): "
               f"the geometry (centre ({cx:.1f}, {cy:.1f}) px, inner radius {R:.1f} px) does not "
               "match the tracks. Check --center / --inner-radius or give --y-max")
        raise InputDataError(msg)
    n_bins = max(1, int(n_float))
    nb1 = n_bins + 3  # plus columns for steps inside the wall, beyond y_max and non-steps

    # ---- noise source
    noise_info: dict[str, Any] = {}
    if noise_source not in NOISE_SOURCES:
        msg = (f"noise_source must be one of {', '.join(map(repr, NOISE_SOURCES))}, "
               f"got {noise_source!r}")
        raise InvalidParameterError(msg)
    noise_const = None
    acc_ep = use_lags = False
    static_fallback = None
    if static_error is not None:
        s_err = float(static_error)
        if not math.isfinite(s_err) or s_err < 0:
            msg = f"static_error must be finite and >= 0 (px), got {static_error!r}"
            raise InvalidParameterError(msg)
        noise_const = 2 * (s_err / D) ** 2
        noise_info.update(method="given", sigma_px=s_err)
    elif noise_source in _STATIC_SOURCES and y_max is None:
        if noise_source == "static":
            msg = ("noise_source='static' measures the noise on the outer wall's glued grains "
                   "and needs the wall's line: give y_max (--y-max), the gap between the "
                   "walls' grain centres in d")
            raise InvalidParameterError(msg)
        static_fallback = ("no y_max (--y-max, the outer wall's line) to find the static "
                           "wall's grains")
    if static_error is None:
        if noise_source == "ep" and not have_ep:
            warnings.append("noise_source='ep' but the tracks have no complete ep column; "
                            "localization noise estimated from the lag dependence of the "
                            "displacement variance instead")
        # the static sources accumulate what their fallback (ep) needs
        acc_ep = have_ep and noise_source in ("auto", "ep", "uncorrelated", *_STATIC_SOURCES)
        use_lags = (noise_source in ("auto", "lag", "pooled", "uncorrelated")
                    or (not have_ep and noise_source != "static"))
    # coarsen frames so that the (frame, bin) arrays stay small
    coarse = max(1, int(np.ceil(n_frames * nb1 / 4e6)))
    n_fc = (n_frames + coarse - 1) // coarse

    return SimpleNamespace(cx=cx, cy=cy, R=R, geometry=geometry, smx=smx, smy=smy, sr=sr,
                           n_bins=n_bins, noise_info=noise_info, noise_const=noise_const,
                           acc_ep=acc_ep, use_lags=use_lags, coarse=coarse, n_fc=n_fc,
                           inside_error=inside_error, static=None,
                           static_wanted=(static_error is None and noise_source in _STATIC_SOURCES
                                          and static_fallback is None),
                           static_fallback=static_fallback)


def _static_step(pl, rows, *, D, y_max, max_ep_px, noise_source, warnings):
    """The static wall's noise for the static sources (``rows()`` -> ``frame, particle, x,
    y, ep`` of the tracks, px, at least those near the outer wall), into ``pl``; the
    fallback of ``"static_or_ep"`` (to ``ep``) with its reason in ``warnings``."""
    from .static_noise import static_wall_noise

    def fall_back(reason):
        pl.noise_info["static_fallback"] = reason
        warnings.append(f"noise_source='static_or_ep': {reason}; the ep noise correction "
                        "used instead")

    if pl.static_fallback is not None:
        fall_back(pl.static_fallback)
        return
    if not pl.static_wanted:
        return
    frame, particle, x, y, ep = rows()
    try:
        res = static_wall_noise(frame, particle, x, y, center=(pl.cx, pl.cy),
                                inner_radius=pl.R, grain_diameter=D, gap=float(y_max), ep=ep,
                                max_ep=max_ep_px, rng=0)
    except InvalidParameterError as exc:  # a gap too narrow for the reference zone
        if noise_source == "static":
            raise
        fall_back(str(exc))
        return
    pl.noise_info["static"] = res.info()
    if res.success:
        pl.static = res
        pl.noise_const = 2 * res.sigma2
        pl.acc_ep = pl.use_lags = False
        pl.noise_info.update(
            method="static wall: 2 sigma_static^2 (mean of the two coordinates) of the outer "
            "wall's glued grains, in every bin", sigma_px=math.sqrt(res.sigma2) * D)
    elif noise_source == "static":
        msg = f"noise_source='static' (--noise-source static): {res.message}"
        raise InputDataError(msg)
    else:
        fall_back(res.message)


def _complete(pl, F, lag, n_lag, n_gap, counts, *, n_rows, n_frames, cal, w, n_boot, rng,
              noise_source, noise_correction, shear_correction, warnings, n_ep=0,
              max_ep=None, n_wall=0, wall_margin=None) -> ProfilesResult:
    """Everything after the accumulation: the checks on the counts, the noise, the block
    bootstrap and the table (from the per-(frame, bin) sums ``F`` and lag sums ``lag``)."""
    n_inside, n_beyond, n_valid = counts
    D = cal.grain_diameter_px
    R, geometry, smx, smy, sr, n_bins = pl.R, pl.geometry, pl.smx, pl.smy, pl.sr, pl.n_bins
    noise_info, noise_const, acc_ep = pl.noise_info, pl.noise_const, pl.acc_ep
    use_lags, coarse, n_fc, inside_error = pl.use_lags, pl.coarse, pl.n_fc, pl.inside_error
    if n_valid == 0 and n_ep:  # not a linking fault: the bound left every step out
        msg = (f"all {n_ep} step(s) have an end whose ep (the locator's error) exceeds max_ep "
               f"(--max-ep) = {max_ep:g} d or is not finite: none is left for the profiles; "
               f"raise max_ep (the default is {MAX_EP:g} d; inf keeps every step)")
        raise InputDataError(msg)
    if n_valid == 0:
        raise InputDataError(_NO_STEP)
    if n_inside > 0.5 * n_valid:
        raise inside_error(n_inside, n_valid)
    if n_gap:
        warnings.append(f"{n_gap} step(s) across gaps in the frame numbers were dropped")
    if n_ep:
        warnings.append(f"{n_ep} step(s) with an end whose ep exceeds max_ep = {max_ep:g} d "
                        "or is not finite were left out (positions that uncertain would ruin "
                        "the ep noise correction; max_ep=None, --max-ep inf, keeps them)")
    if n_inside:
        warnings.append(f"{n_inside} step(s) ({n_inside / n_valid:.2%}) inside the inner radius "
                        "were dropped")
    if n_beyond:
        warnings.append(f"{n_beyond} step(s) beyond the last bin (y > {n_bins * w:g} d) were "
                        "left out")
    # the flow sense: the inner wall drags everything one way
    sense = 1.0 if F[:, :, 3].sum() >= 0 else -1.0
    if sense < 0:
        F[:, :, 3] *= -1
        F[:, :, 5] *= -1
    n_binned = int(F[:, :, 0].sum())
    if n_binned == 0:
        msg = "no step falls in the radial bins; check the geometry and y_max"
        raise InputDataError(msg)

    if use_lags and n_lag < 10:
        warnings.append("too few 4-frame track segments to estimate the localization noise "
                        "from the lag dependence (give --static-error)")
        lag = None
    if lag is not None:
        c0, vk = _noise2_from_lags(lag.sum(axis=(0, 1)))
        lin = 2 * vk[0] - vk[1]  # = 2 sigma^2 - 2 C1: exact only for uncorrelated steps
        noise_info.update(lag_variances_px2=[float(v) for v in vk], n_segments=n_lag,
                          linear_extrapolation_px2=float(lin))
        # the two extrapolations differ by 2 (2 C1 - C2): correlated steps (caging)
        if c0 > 0 and abs(lin - c0) > 0.25 * c0:
            warnings.append(f"the linear and quadratic lag extrapolations of the pooled "
                            f"noise variance disagree ({lin:.3g} vs {c0:.3g} px^2): the steps "
                            "are correlated (caging?) and the lag noise estimate is uncertain")
        noise_info["pooled_lag_sigma_px"] = float(np.sqrt(max(c0, 0.0) / 2))
    # ---- block length from the autocorrelation of per-frame bin means
    thr = 3.0 / math.sqrt(max(n_fc, 1))
    max_lag = max(1, min(200, n_fc // 10))
    m1, rho_v = _first_correlated_lags(F[:, :, 3], F[:, :, 0], thr, max_lag)
    m2, rho_u = _first_correlated_lags(F[:, :, 7], F[:, :, 0], thr, max_lag)
    mlag = max(m1, m2)
    # longer blocks than needed are still valid; cap the count to bound the bootstrap's cost
    L = max(2 * mlag + 1, -(-n_fc // _MAX_BLOCKS))
    if n_fc // L < 10:
        warnings.append(f"only {n_fc // L} bootstrap block(s) of {L * coarse} frames: the errors "
                        "are unreliable; record more frames")
        L = max(1, n_fc // 10)
    starts = np.arange(0, n_fc, L)
    Sb = np.add.reduceat(F, starts, axis=0)
    n_blocks = Sb.shape[0]
    Stot = Sb.sum(axis=0)
    W = rng.multinomial(n_blocks, np.full(n_blocks, 1.0 / n_blocks), size=n_boot).astype(float)
    Sboot = (W @ Sb.reshape(n_blocks, -1)).reshape(n_boot, n_bins, len(_STATS))
    noise2, noise2_boot = _noise_per_bin(
        noise_source, noise_const, acc_ep, lag, Stot, Sboot, W, starts, D, noise_info,
        warnings)
    if pl.static is not None:  # the static estimate's own error: its grains resampled
        noise2_boot = np.repeat(2 * pl.static.replicates(n_boot, rng)[:, None], n_bins, 1)
    noise_info["corrected"] = bool(noise_correction)

    est = _estimates(Stot[None], noise2[None], shear_correction, noise_correction)
    est = {k: v[0] for k, v in est.items()}
    boot = _estimates(Sboot, noise2_boot, shear_correction, noise_correction)

    n = est["n"]
    centres = (np.arange(n_bins) + 0.5) * w
    y_mean = centres + est["ym"]
    good = n >= 3
    grid_y = np.where(good, y_mean, centres)
    with np.errstate(invalid="ignore"):
        v_err = _nanstd(boot["v"])
    shear = _gradient(np.where(good, est["v"], np.nan)[None], grid_y)[0]
    shear_b = _gradient(np.where(good[None], boot["v"], np.nan), grid_y)
    with np.errstate(invalid="ignore"):
        shear_err = _nanstd(shear_b)

    fluct = {}
    unresolved = {}
    noise_fraction, noise_dominated = {}, {}
    label = ("static" if pl.static is not None else noise_source if pl.noise_const is None
             else "static_error")
    for comp in ("par", "perp"):
        var = est[f"var_{comp}"]
        with np.errstate(invalid="ignore"):
            var_err = _nanstd(boot[f"var_{comp}"])
            resolved = good & (var > _RESOLVE_Z * var_err)
            dv = np.where(resolved, np.sqrt(np.where(resolved, var, 1.0)), np.nan)
            dv_err = np.where(resolved, var_err / (2 * np.where(resolved, dv, 1.0)), np.nan)
            raw = np.sqrt(est[f"var_{comp}_raw"])
        fluct[comp] = (dv, dv_err, raw)
        unresolved[comp] = [float(c) for c in centres[good & ~resolved]]
        if unresolved[comp]:
            warnings.append(f"dv_{comp} unresolved (corrected variance not > {_RESOLVE_Z:g} "
                            f"standard errors above 0) at y = {unresolved[comp]}; reported NaN")
        if noise_correction:
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.broadcast_to(noise2, var.shape) / est[f"var_{comp}_raw"]
            noise_fraction[comp] = [None if not np.isfinite(f) else float(f) for f in frac]
            heavy = resolved & (frac > NOISE_DOMINATED)
            if heavy.any():
                noise_dominated[comp] = [float(c) for c in centres[heavy]]
                fh = frac[heavy]
                share = _range_text(100 * fh)
                warnings.append(
                    f"dv_{comp} rests on the noise estimate ({label}) at y = "
                    f"{noise_dominated[comp]}: the noise subtracted is {share} % of the raw "
                    f"variance there, so a 20 % error of the estimate moves dv by "
                    f"{_noise_error_effect(fh)}; compare dv_{comp}_raw (no correction) and "
                    f"another --noise-source (docs/validation.md Sec. 10 (m), (o))")

    empty = n == 0
    if empty.any():
        warnings.append(f"{int(empty.sum())} empty bin(s) at y = "
                        f"{[float(c) for c in centres[empty]]}; their rows are NaN")

    density = _density(smx, smy, sr, R, D, w, n_bins, n, n_frames, warnings, centres)

    conv = cal.per_frame_to_output
    table = pd.DataFrame({
        "y": centres,
        "y_mean": y_mean,
        "v": conv(est["v"]),
        "dv_par": conv(fluct["par"][0]),
        "dv_perp": conv(fluct["perp"][0]),
        "n": n.astype(np.int64),
        "v_err": conv(v_err),
        "dv_par_err": conv(fluct["par"][1]),
        "dv_perp_err": conv(fluct["perp"][1]),
        "shear_rate": conv(shear),
        "shear_rate_err": conv(shear_err),
        "density": density,
        "dv_par_raw": conv(fluct["par"][2]),
        "dv_perp_raw": conv(fluct["perp"][2]),
    })
    for col in table.columns:
        if col not in ("y", "n"):
            table.loc[empty, col] = np.nan
    table = cal.physical_columns(table)
    sp = cal.speed_unit
    metadata = {
        "geometry": geometry,
        "units": {"y": "d", "v": sp, "dv": sp, "shear_rate": cal.rate_unit,
                  "time": cal.time_unit,
                  "density": "grain centres per d^2 / (2/sqrt(3))", **cal.physical_units()},
        "conversion": cal.conversion(),
        "rotation_sense": ("+theta (from +x towards +y in the image coordinates)" if sense > 0
                           else "-theta (from +x towards -y in the image coordinates)"),
        "rotation_sign": sense,
        "bin_width_d": w,
        "counts": {"rows": n_rows, "steps": n_valid, "steps_binned": n_binned,
                   "steps_dropped_gap": n_gap, "steps_inside_inner_radius": n_inside,
                   "steps_beyond_last_bin": n_beyond, "steps_ep_above_max": int(n_ep),
                   "steps_near_wall": int(n_wall), "frames": n_frames},
        "max_ep_d": max_ep,
        "wall_margin_d": None if wall_margin is None else float(wall_margin),
        "noise": noise_info,
        "bootstrap": {"n_boot": n_boot, "block_length_frames": int(L * coarse),
                      "n_blocks": int(n_blocks), "correlated_lags": int(mlag),
                      "autocorr_threshold": thr, "autocorr_v_par": rho_v[:20],
                      "autocorr_v_perp2": rho_u[:20], "frame_coarsening": coarse},
        "corrections": {"noise": bool(noise_correction),
                        "shear_broadening": bool(shear_correction),
                        "resolve_threshold_stderr": _RESOLVE_Z},
        "unresolved_y": unresolved,
        "noise_fraction_of_raw_variance": noise_fraction,
        "noise_dominated_y": noise_dominated,
        "noise_dominated_threshold": NOISE_DOMINATED,
        "warnings": warnings,
    }
    for wmsg in warnings:
        log.warning(wmsg)
    return ProfilesResult(table=table, metadata=metadata)


def _accumulate(frame, particle, x, y, ep, pairs, *, n_cand, center, R, D, w, n_bins, f_min,
                coarse, n_fc, noise_from_ep, use_lags, n_gap_possible, step=1, out=None,
                lag_select=None, ep_bound=None, n_ep_out=None, wall_band=None,
                n_wall_out=None):
    """The full pass, in cache-sized chunks: per-(frame, bin) sums of the step moments.

    ``pairs`` None: a step joins rows ``i`` and ``i + step`` (particle-sorted rows,
    ``step = 1``, or the frame grid of :func:`frame_sorted_grid`, ``step = n_ids``).

    Returns ``F`` (shape ``(n_fc, n_bins, len(_STATS))``, velocities in d),
    the lag sums (or None), the number of lag segments, of steps across
    gaps, and the counts (inside the wall, beyond the last bin, all steps).

    With ``out = (F, lag)`` (raw sums, shapes ``(n_fc * (n_bins + 3), 9)`` and
    ``(n_fc * n_bins, 7)`` or None) the sums are added there and only the numbers
    of lag segments and gap steps are returned (:func:`_finish_sums` completes
    them); ``lag_select`` (pairs only, bool per step) then says which steps start
    a lag segment, instead of every ``ceil(n_cand / 1e6)``-th chunk.


    ``ep_bound`` (px, with ``ep``): a step with an end whose ``ep`` exceeds it or is not
    finite is left out of every sum (as a non-step); their number is added to
    ``n_ep_out[0]``.  ``wall_band`` (squared radii, px^2, from :func:`_wall_band`): a step
    with an end outside it is left out likewise, counted in ``n_wall_out[0]``.
    """
    cx, cy = center
    n_rows = frame.size
    nb1 = n_bins + 3

    def fkey_of(f):
        return f - f_min if coarse == 1 else (f - f_min) // coarse

    if out is None:
        F = np.zeros((n_fc * nb1, len(_STATS)))
        lag = np.zeros((n_fc * n_bins, 7)) if use_lags else None
    else:
        F, lag = out
    n_lag = 0
    n_chunks = (n_cand + _CHUNK - 1) // _CHUNK
    lag_every = max(1, int(np.ceil(n_cand / _LAG_MAX)))
    n_gap = 0
    m = n_fc * nb1
    inv_d, inv_w = 1.0 / D, 1.0 / w
    if use_lags and pairs is not None:
        nxt = np.full(n_rows, -1, dtype=np.int64)
        nxt[pairs[0]] = pairs[1]
    size = min(_CHUNK, max(n_cand, 1))
    fb = [np.empty(size) for _ in range(8)]  # reused work buffers: no allocation churn
    ib = [np.empty(size, dtype=np.int64) for _ in range(2)]
    bb = [np.empty(size, dtype=bool) for _ in range(2)]
    for c in range(n_chunks):
        s0, e0 = c * _CHUNK, min(n_cand, (c + 1) * _CHUNK)
        k = e0 - s0
        f1, f2, f3, f4, f5, f6, f7, f8 = (buf[:k] for buf in fb)
        i1, i2 = (buf[:k] for buf in ib)
        same, valid = (buf[:k] for buf in bb)
        if pairs is None:
            s1, e1 = s0 + step, e0 + step
            np.equal(particle[s1:e1], particle[s0:e0], out=same)
            f0 = frame[s0:e0]
            dfr = np.subtract(frame[s1:e1], f0, out=i1)
            np.equal(dfr, 1, out=valid)
            valid &= same
            if n_gap_possible:
                n_gap += int(np.count_nonzero(same & (dfr > 1)))
            xa, xb, ya, yb = x[s0:e0], x[s1:e1], y[s0:e0], y[s1:e1]
            ra, rb = None, None
        else:
            ra, rb = pairs[0][s0:e0], pairs[1][s0:e0]
            valid[:] = True
            f0 = np.take(frame, ra, out=i2)
            xa, xb = np.take(x, ra, out=f7), np.take(x, rb, out=f8)
            ya, yb = np.take(y, ra, out=f5), np.take(y, rb, out=f6)
        if ep_bound is not None or noise_from_ep:  # each step's two ep, taken once
            ea, eb = (ep[s0:e0], ep[s0 + step:e0 + step]) if ra is None else (ep[ra], ep[rb])
        if ep_bound is not None:
            bad = valid & ~((ea <= ep_bound) & (eb <= ep_bound))  # NaN ep: bad too
            if bad.any():
                valid &= ~bad
                if n_ep_out is not None:
                    n_ep_out[0] += int(np.count_nonzero(bad))
        if wall_band is not None:  # an end on (or beside) a wall's grains: not a flow step
            lo2, hi2 = wall_band
            ra2 = (xa - cx) ** 2 + (ya - cy) ** 2
            rb2 = (xb - cx) ** 2 + (yb - cy) ** 2
            near = valid & ~((ra2 >= lo2) & (ra2 <= hi2) & (rb2 >= lo2) & (rb2 <= hi2))
            if near.any():
                valid &= ~near
                if n_wall_out is not None:
                    n_wall_out[0] += int(np.count_nonzero(near))
        dx = np.subtract(xb, xa, out=f1)
        dy = np.subtract(yb, ya, out=f2)
        mx = np.add(xa, xb, out=f3)
        mx *= 0.5
        mx -= cx
        my = np.add(ya, yb, out=f4)
        my *= 0.5
        my -= cy
        # sqrt(mx^2 + my^2): np.hypot is ~7x slower and its overflow guard is not needed here
        r = np.multiply(mx, mx, out=f5)
        r += np.multiply(my, my, out=f6)
        np.sqrt(r, out=r)
        if not r.all() and np.any((r == 0) & valid):
            msg = "a step midpoint coincides with the cell centre; the centre is wrong"
            raise InputDataError(msg)
        vp = np.multiply(mx, dy, out=f6)  # px/frame; scaled to d/frame in the sums
        vp -= np.multiply(my, dx, out=f7)
        vp /= r
        vr = np.multiply(mx, dx, out=f8)
        vr += np.multiply(my, dy, out=f7)
        vr /= r
        t = np.subtract(r, R, out=f1)
        t *= inv_d
        # columns: 0 inside the wall, 1..n_bins the bins, n_bins+1 beyond, n_bins+2 no step
        b = np.multiply(t, inv_w, out=f2)
        np.floor(b, out=b)
        np.clip(b, -1, n_bins, out=b)
        b += 1
        # non-steps to column n_bins + 2, by arithmetic (a masked store is slow on random masks)
        b -= n_bins + 2
        b *= valid
        b += n_bins + 2
        yoff = np.subtract(b, 0.5, out=f3)  # offset from the bin centre: avoids cancellation
        yoff *= w
        np.subtract(t, yoff, out=yoff)
        key = np.subtract(f0, f_min, out=i1)
        if coarse > 1:
            key //= coarse
        key *= nb1
        np.copyto(i2, b, casting="unsafe")
        key += i2
        F[:, 0] += np.bincount(key, minlength=m)
        F[:, 1] += np.bincount(key, yoff, m)
        F[:, 2] += np.bincount(key, np.multiply(yoff, yoff, out=f4), m)
        F[:, 3] += np.bincount(key, vp, m)
        F[:, 4] += np.bincount(key, np.multiply(vp, vp, out=f5), m)
        F[:, 5] += np.bincount(key, np.multiply(vp, yoff, out=f7), m)
        F[:, 6] += np.bincount(key, vr, m)
        F[:, 7] += np.bincount(key, np.multiply(vr, vr, out=f1), m)
        if noise_from_ep:
            F[:, 8] += np.bincount(key, ea ** 2 + eb ** 2, m)
        if use_lags and (lag_select is not None or c % lag_every == 0):
            if ra is None:
                e3 = min(e0, n_rows - 3 * step)
                k3 = 3 * step
                ok = ((particle[s0 + k3:e3 + k3] == particle[s0:e3])
                      & (frame[s0 + k3:e3 + k3] - frame[s0:e3] == 3))
                if step > 1:  # on the grid the two rows between must be present too
                    ok &= ((particle[s0 + step:e3 + step] == particle[s0:e3])
                           & (particle[s0 + 2 * step:e3 + 2 * step] == particle[s0:e3]))
                r0 = np.flatnonzero(ok) + s0
                rows = (r0, r0 + step, r0 + 2 * step, r0 + 3 * step)
            else:
                r2 = nxt[rb]
                r3 = np.where(r2 >= 0, nxt[np.maximum(r2, 0)], -1)
                ok = r3 >= 0
                if lag_select is not None:
                    ok &= lag_select[s0:e0]
                rows = (ra[ok], rb[ok], r2[ok], r3[ok])
            if rows[0].size:
                n_lag += _lag_add(x, y, rows, fkey_of(frame[rows[0]]), cx, cy, R, D, w,
                                  n_bins, lag)

    if out is not None:
        return n_lag, n_gap
    return (*_finish_sums(F, lag, n_fc, n_bins, D), n_lag, n_gap)


def _finish_sums(F, lag, n_fc, n_bins, D):
    """Raw sums of :func:`_accumulate` -> ``F`` of the bins (velocities in d), ``lag`` and
    the counts ``(inside the wall, beyond the last bin, all steps)``."""
    nb1 = n_bins + 3
    inv_d = 1.0 / D
    F = F.reshape(n_fc, nb1, len(_STATS))
    if lag is not None:
        lag = lag.reshape(n_fc, n_bins, 7)
    col_n = F[:, :, 0].sum(axis=0)
    n_inside, n_beyond = int(col_n[0]), int(col_n[n_bins + 1])
    n_valid = int(col_n[:n_bins + 2].sum())
    F = F[:, 1:n_bins + 1]
    # px -> d in the velocity moments (and the ep noise)
    for j, p_ in ((3, 1), (4, 2), (5, 1), (6, 1), (7, 2), (8, 2)):
        F[:, :, j] *= inv_d**p_
    return F, lag, (n_inside, n_beyond, n_valid)


#: a bin whose features span less than this fraction of a neighbour's angular span do
#: not measure the field of view (features at rest span only their own positions)
SPAN_FRACTION = 0.5


def _density(mx, my, r, R, D, w, n_bins, n, n_frames, warnings=None, centres=None):
    """Grain centres per d^2 per frame in each bin, over the angular field of view.

    A bin's field of view is the angular span of its own step midpoints.  Where that
    is under ``SPAN_FRACTION`` of the nearest measured bin's (or not measured),
    the bin's features are at rest or too few to sample the field (a wall's glued grain
    beyond the last flowing bin gave 6.9 times hexagonal packing): its span is that of
    its own and the nearest measured bin's midpoints together (:func:`_short_spans`),
    and ``warnings`` says so.
    """
    kx, ky, kr = mx, my, r
    kb = np.floor((kr - R) / (D * w)).astype(np.int64)
    ok = (kb >= 0) & (kb < n_bins)
    if not ok.any():
        return np.full(n_bins, np.nan)
    kx, ky, kb = kx[ok], ky[ok], kb[ok]
    # angles relative to the mean direction, so the field of view does not straddle +-pi
    phi0 = math.atan2(ky.mean(), kx.mean())
    phi = np.angle((kx + 1j * ky) * np.exp(-1j * phi0))
    lo = np.full(n_bins, np.inf)
    hi = np.full(n_bins, -np.inf)
    np.minimum.at(lo, kb, phi)
    np.maximum.at(hi, kb, phi)
    span = np.where(hi > lo, hi - lo, np.nan)
    short, ref, near = _short_spans(span, np.asarray(n) > 0)
    if short.any():
        own = span[short]
        for b in np.flatnonzero(short):  # its own features and the nearest measured bin's
            lo[b] = min(lo[b], lo[near[b]].min())
            hi[b] = max(hi[b], hi[near[b]].max())
        span = np.where(short, hi - lo, span)
        if warnings is not None:
            at = [float(c) for c in (centres if centres is not None
                                     else (np.arange(n_bins) + 0.5) * w)[short]]
            warnings.append(
                f"density at y = {at} over the angular span of the bin's and the nearest "
                f"measured bin's features ({_deg(span[short])} deg): the bin's own span "
                f"({_deg(own)} deg) is under {SPAN_FRACTION:g} of that bin's "
                f"({_deg(ref[short])} deg), so its features (at rest, e.g. a wall's glued "
                "grains, or too few) do not sample the field of view; --y-max ends the "
                "bins at the wall")
    Rd = R / D
    r_in = Rd + np.arange(n_bins) * w
    area = 0.5 * span * ((r_in + w) ** 2 - r_in**2)
    with np.errstate(invalid="ignore", divide="ignore"):
        return n / n_frames / area / _HEX_DENSITY


def _short_spans(span, seen):
    """Bins (with features: ``seen``) whose angular span is under ``SPAN_FRACTION`` of
    the nearest bin's whose span is measured; that span, and the nearest such bins.

    Flagged bins drop out of the reference and the test is repeated, so a run of bins
    at rest beyond the flow is measured against the last flowing bin."""
    nb = span.size
    short = np.zeros(nb, bool)
    ref = np.full(nb, np.nan)
    near: list = [np.array([], int)] * nb
    while True:
        good = np.flatnonzero(np.isfinite(span) & ~short)
        new = False
        for b in np.flatnonzero(seen & ~short):
            others = good[good != b]
            if not others.size:
                continue
            dist = np.abs(others - b)
            near[b] = others[dist == dist.min()]
            ref[b] = span[near[b]].max()
            if not span[b] >= SPAN_FRACTION * ref[b]:
                short[b] = new = True
        if not new:
            return short, ref, near


def _deg(a) -> str:
    """Angles (rad) as '12.3, -' in degrees (- where not measured)."""
    return ", ".join(f"{math.degrees(v):.3g}" if np.isfinite(v) else "-" for v in a)


# --------------------------------------------------------------------------- synthetic

def synthetic_tracks(*, n_frames=500, rows=None, grains_per_row=40, V=None, dv_par=None,
                     dv_perp=None, sigma=0.0, center=(-4000.0, 300.0), inner_radius=3400.0,
                     grain_diameter=50.0, arc=0.25, fov=None, with_ep=False, rng=None):
    """Track table of grains circling the cell with known mean and fluctuating velocity.

    Each grain belongs to a row at distance ``y_row`` (d) from the inner wall.
    Per frame its radial offset follows ``y <- y_row + a (y - y_row) +
    dv_perp(y_row) xi2`` (``a = 0.98``, started in its stationary state, a
    weak pull that keeps rows apart) and it advances along the flow by
    ``V(y_mid) + dv_par(y_row) xi1`` (``xi`` standard normal, ``y_mid`` the
    step midpoint).  Measured positions carry Gaussian noise ``sigma`` (px)
    per coordinate.  The exact per-step perpendicular variance is
    ``2 dv_perp**2 / (1 + a)``.

    Parameters
    ----------
    rows : array_like of float
        Row distances from the wall (d); default ``0.5, 1.5, ... 9.5``.
    V, dv_par, dv_perp : callable y -> d/frame
        Mean speed (positive = from +x towards +y) and RMS fluctuations.
    arc : float
        Angular width (rad) over which grains start.
    fov : float or None
        If given, only positions within ``+-fov/2`` rad of the start
        direction are kept (a camera's field of view; grains leave and come
        back, leaving gaps in their frame numbers).

    Returns
    -------
    tracks : pandas.DataFrame
        frame, particle, x, y (px) [, ep], sorted by frame then particle.
    truth : dict
        ``var_perp_step`` (per row), ``y_mid`` (true step midpoints, d, shape
        ``(n_frames - 1, n_particles)``), ``particle_row``, and the inputs.
    """
    rng = np.random.default_rng(rng)
    rows = np.arange(0.5, 10, 1.0) if rows is None else np.asarray(rows, dtype=float)
    V = V or (lambda y: 0.5 * np.exp(-y / 3.0))
    dv_par = dv_par or (lambda y: 0.05 + 0.0 * y)
    dv_perp = dv_perp or (lambda y: 0.04 + 0.0 * y)
    D = float(grain_diameter)
    yrow = np.repeat(rows, grains_per_row)
    npart = yrow.size
    a = 0.98
    s_perp = dv_perp(yrow) + 0.0 * yrow
    s_par = dv_par(yrow) + 0.0 * yrow
    phi = rng.uniform(-arc / 2, arc / 2, npart)
    ycur = yrow + s_perp / math.sqrt(1 - a * a) * rng.standard_normal(npart)
    X = np.empty((n_frames, npart))
    Y = np.empty((n_frames, npart))
    PHI = np.empty((n_frames, npart))
    ymid_all = np.empty((n_frames - 1, npart))
    cx, cy = center
    for t in range(n_frames):
        rad = inner_radius + ycur * D
        X[t] = cx + rad * np.cos(phi)
        Y[t] = cy + rad * np.sin(phi)
        PHI[t] = phi
        if t == n_frames - 1:
            break
        ynew = yrow + a * (ycur - yrow) + s_perp * rng.standard_normal(npart)
        ymid = 0.5 * (ycur + ynew)
        ymid_all[t] = ymid
        vpar = V(ymid) + s_par * rng.standard_normal(npart)
        phi = phi + vpar * D / (inner_radius + ymid * D)
        ycur = ynew
    if sigma > 0:
        X = X + sigma * rng.standard_normal(X.shape)
        Y = Y + sigma * rng.standard_normal(Y.shape)
    frames = np.repeat(np.arange(n_frames), npart)
    data = {"frame": frames, "particle": np.tile(np.arange(npart), n_frames),
            "x": X.ravel(), "y": Y.ravel()}
    if with_ep:
        data["ep"] = np.full(frames.size, float(sigma))
    tracks = pd.DataFrame(data)
    if fov is not None:
        ang = np.angle(np.exp(1j * PHI.ravel()))
        tracks = tracks[np.abs(ang) <= fov / 2].reset_index(drop=True)
    truth = {"rows": rows, "V": V, "dv_par": dv_par, "dv_perp": dv_perp, "a": a,
             "var_perp_step": 2 * dv_perp(rows) ** 2 / (1 + a), "sigma": sigma,
             "center": center, "inner_radius": inner_radius, "grain_diameter": D,
             "y_mid": ymid_all, "particle_row": yrow}
    return tracks, truth
