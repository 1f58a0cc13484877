r"""Fits of the two-region model to measured profiles, with honest uncertainties.

Two fits, after Bocquet et al. (2001), Sec. V.C:

:func:`fit_two_region`
    Weighted least squares of the closed forms (Eqs. RMS_profile, V_profile,
    phi) jointly to the mean velocity ``v(y)`` and the RMS fluctuation
    ``dv(y)`` (perpendicular by default),

    .. math::

        V(y) = U\,\frac{V}{U}(y;\delta, y_w, \beta), \qquad
        \delta V(y) = A\,\frac{\delta V}{\delta V_0}(y; \delta, y_w),

    with parameters ``delta``, ``y_w``, ``beta`` and the nuisance parameters
    ``U`` (wall speed) and ``A`` (fluctuation amplitude ``deltaV0``).
:func:`fit_scaling`
    The log-log fit of ``deltaV`` against ``|dV/dy|`` (Fig. 9, Eq. scaling_theo),
    :math:`\delta V \propto |\dot\gamma|^\alpha`, giving
    ``alpha`` and ``beta = (1/alpha + 1)/2``.

Profiles tables (as written by ``granshear.measure``) have the columns ``y``
(bin centre, distance from the moving inner wall, grain diameters), ``v``,
``dv_perp``, ``dv_par`` and the standard errors ``v_err``, ``dv_perp_err``,
``dv_par_err``; other columns are ignored.

Fitting method
--------------
``y_w`` enters non-smoothly: the residual of the bin at ``y_i`` has a kink
where ``y_w`` crosses ``y_i``.  The fit therefore profiles ``y_w``: for each
``y_w`` on a grid (the bin centres, the midpoints between them and 0) the
smooth problem in ``(delta, beta)`` is solved with ``U`` and ``A`` eliminated
linearly (variable projection); the best grid points then seed a bounded fit in
``(delta, y_w, beta)``.  The covariance comes from the Jacobian of the
standardized residuals in all five parameters at the optimum,
``C = (J^T J)^{-1}`` (times ``chi2/dof`` when the noise level was estimated),
and ``alpha``'s error from ``beta``'s by propagation,
``s_alpha = 2 s_beta / (2 beta - 1)^2``.

Where ``y_w`` lies in the first bins the profiles barely depend on it: ``V/U``
not at all to first order (the normalization cancels the change) and
``deltaV`` beyond ``y_w`` only through a factor, degenerate with ``A``.  The
linearized error is then meaningless (variance inflation > 100), so the error
of ``y_w`` is half its profile-likelihood interval (chi2, minimized over the
rest, rising by 1) and is propagated to the others along the chi2 valley.
The same interval is available for any fit (``profile_y_w=True``; the CLI
always reports it).

Bins
----
The measurement averages the grains of a bin, so the model is averaged over
each bin too (:func:`bin_averaged`; the bin width is the table's spacing by
default): with 1 d bins and a velocity decaying over ~2 d the point value at
the bin centre differs from the bin average by ~1%, several standard errors of
a long run.  Bins without any fluctuation (grains glued to the moving wall)
are dropped, as are unresolved (NaN) bins, with a warning.

Noise model
-----------
Where the table gives standard errors they are the weights and ``chi2/dof`` is a
goodness-of-fit check; the covariance is not rescaled unless the fit fails it
(chi2 p-value below 0.05, the rule of the scaling fit): then the errors are scaled
by ``sqrt(chi2/dof)`` (Birge ratio) so that they cover the misfit, the unscaled
ones are kept in ``noise_model["stderr_unscaled"]``, and a warning names the worst
bin.  Where a quantity
has no error column (or the column is empty), that quantity's noise is taken
as *constant in y* (one absolute sigma per quantity) and estimated from the
residual scatter of the fit, iterated to self-consistency; the reported
covariance then includes the ``chi2/dof`` scale and a warning says so.

The estimate is the unbiased one of each block ``b`` (``v`` or ``dv``, ``n`` bins):
linearized at the optimum, the standardized residuals are ``r = (I - H) e`` with
``H = J (J^T J)^{-1} J^T`` the hat matrix of the five parameters and ``e`` unit
white noise, so ``E[sum_b r_i^2] = tr[P_b (I - H)] = n - tr H_bb`` (``P_b`` picks
the block; ``I - H`` is a symmetric projector), and
``sigma_b^2 = sum_b (residual_i^2) / (n - tr H_bb)``.  The two leverages add up to
5 (one per free parameter), so with both blocks estimated ``chi2 = 2 n - 5 = dof``
at self-consistency; but their split depends on the noise levels: ``U`` is all
the velocity's and ``A`` all the fluctuation's, and the shared ``delta``, ``y_w``,
``beta`` go to the better-measured block (on the paper's profiles, 32 bins each:
``tr H_vv`` = 2.52 at ``sigma_v/sigma_dv`` = 3.3, 2.01 at 30, 3.57 at 0.1), so
the half-and-half ``n - 2.5`` was up to one parameter off.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import warnings as _warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize, stats

from .errors import InputDataError, InvalidParameterError
from .model.two_region import TwoRegion

__all__ = [
    "FLUCTUATIONS", "Profiles", "TwoRegionFit", "ScalingFit", "load_profiles",
    "prepare_profiles", "fit_two_region", "fit_scaling", "synthetic_profiles",
    "shear_rate", "bin_averaged", "profile_units", "resolve_bin_width", "fit_document",
    "birge_factor", "parameter_bounds", "standardized_residuals",
]

logger = logging.getLogger(__name__)

FLUCTUATIONS = {"perp": "dv_perp", "par": "dv_par"}
"""``--fluctuation`` choice -> column of the profiles table."""

PARAMS = ("delta", "y_w", "beta", "U", "A")
MIN_BINS = 6
_BETA_MIN, _BETA_MAX = 0.5 + 1e-3, 25.0


# ----------------------------------------------------------------- input data
@dataclass
class Profiles:
    """The finite bins of one profile, ready for fitting.

    Attributes
    ----------
    y, v, dv : ndarray, shape (n,)
        Bin centres (grain diameters from the moving wall), mean velocity and
        RMS fluctuation (any common speed unit).
    v_err, dv_err : ndarray or None, shape (n,)
        Standard errors, or ``None`` where the table has none.
    fluctuation : str
        ``"perp"`` or ``"par"``.
    warnings : list of str
        What was dropped or missing.
    spacing : float or None
        Spacing of the table's bin centres, all rows, when uniform.
    """

    y: np.ndarray
    v: np.ndarray
    dv: np.ndarray
    v_err: np.ndarray | None
    dv_err: np.ndarray | None
    fluctuation: str
    warnings: list[str] = field(default_factory=list)
    spacing: float | None = None  # of the table's bin centres when uniform (before dropping)
    y_range: tuple[float | None, float | None] = (None, None)  # requested fit range

    @property
    def n(self) -> int:
        return int(self.y.size)


#: the largest |value| of each speed column (v, the fluctuation, their errors) must lie in
#: this range, whatever the unit; outside, the least-squares sums overflow or underflow
#: (v * 1e300 and v * 1e-300 were internal errors in fit, fit-model and compare)
SPEED_RANGE = (1e-12, 1e12)

#: a gap this many times wider than the table's last bin is a wrong height (or unit)
MAX_HEIGHT_OVER_EXTENT = 10.0


def load_profiles(path: str | os.PathLike) -> pd.DataFrame:
    """Read a profiles table, CSV or (``.parquet``, ``.pq``) Parquet as ``granshear
    profiles`` writes them; raise :class:`InputDataError` if it is unreadable."""
    if os.path.isdir(path):
        msg = f"profiles file {str(path)!r} is a folder; give the profiles CSV file"
        raise InputDataError(msg)
    # 'profiles -o p.parquet' wrote a table that fit, compare and report read as CSV
    # ("not a readable CSV table: 'utf-8' codec can't decode byte 0x80")
    parquet = os.path.splitext(os.fspath(path))[1].lower() in (".parquet", ".pq")
    try:
        df = pd.read_parquet(path) if parquet else pd.read_csv(path)
    except FileNotFoundError:
        msg = f"profiles file {str(path)!r} does not exist"
        raise InputDataError(msg) from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        msg = f"profiles file {str(path)!r} is not a readable CSV table: {exc}"
        raise InputDataError(msg) from None
    except (ValueError, OSError) as exc:
        if not parquet or getattr(exc, "errno", None) is not None:
            raise  # a file-system error: the CLI names the path and the cause
        msg = f"profiles file {str(path)!r} is not a readable Parquet table: {exc}"
        raise InputDataError(msg) from None
    return df


def profile_units(path) -> dict:
    """The units of a profiles table, from its sidecar (``speed``, ``length``, ``conversion``,
    and ``position_offset``: the offset in px added to the positions before binning, by
    ``profiles --position-offset`` or ``--calibration``, so that a fit says it).

    Without a sidecar the speeds are taken as d/frame and ``source`` says so.
    """
    from .io import read_sidecar

    side = read_sidecar(path, what="the profiles' sidecar")
    diag = (side or {}).get("diagnostics") or {}
    conv = diag.get("conversion") if isinstance(diag.get("conversion"), dict) else None
    speed = (diag.get("units") or {}).get("v") if isinstance(diag.get("units"), dict) else None
    if speed is None:
        return {"length": "d", "speed": "d/frame", "conversion": None,
                "source": "assumed (the profiles have no sidecar recording their units)"}
    return {"length": "d", "speed": speed, "conversion": conv, "source": "profiles sidecar",
            "position_offset": _position_offset_of(side)}


def _position_offset_of(side: dict) -> dict | None:
    """The offset added to the positions before binning (px), and from which file."""
    par = side.get("parameters") if isinstance(side.get("parameters"), dict) else {}
    off = par.get("position_offset_px")
    if off is None:
        return None
    cal = par.get("calibration") if isinstance(par.get("calibration"), dict) else {}
    return {"px": off, "source": par.get("position_offset_source"),
            "calibration": cal.get("path"), "offset_err_px": cal.get("offset_err_px")}


def _column(df: pd.DataFrame, name: str) -> np.ndarray:
    try:
        return pd.to_numeric(df[name], errors="raise").to_numpy(dtype=float)
    except (ValueError, TypeError):
        msg = f"profiles column {name!r} must be numeric"
        raise InputDataError(msg) from None


def prepare_profiles(table: pd.DataFrame, *, height: float, fluctuation: str = "perp",
                     min_bins: int = MIN_BINS, y_min: float | None = None,
                     y_max: float | None = None, wall_layer: bool = True) -> Profiles:
    """Validate a profiles table and keep its finite bins.

    Bins with NaN in ``v`` or the chosen fluctuation (or in a present error
    column) are dropped with a recorded warning; missing error columns are
    recorded too.  Bins outside ``[y_min, y_max]`` (grain diameters) are left
    out.  With ``wall_layer``, leading bins whose fluctuation is below half its
    maximum (grains glued to the moving wall) are dropped with a warning.
    Raises :class:`InputDataError` naming the problem for missing columns,
    ``y`` outside ``[0, height]``, duplicate ``y``, infinite values,
    non-positive errors or fewer than ``min_bins`` usable bins.
    """
    if fluctuation not in FLUCTUATIONS:
        msg = f"fluctuation must be one of {sorted(FLUCTUATIONS)}, got {fluctuation!r}"
        raise InvalidParameterError(msg)
    for name, bound in (("y_min", y_min), ("y_max", y_max)):
        if bound is not None and not math.isfinite(float(bound)):
            msg = f"{name} (--{name.replace('_', '-')}) must be finite (d), got {bound!r}"
            raise InvalidParameterError(msg)
    if y_min is not None and y_max is not None and not float(y_min) < float(y_max):
        msg = (f"the fit range is empty: y_min = {y_min!r} >= y_max = {y_max!r} (--y-min, "
               "--y-max, grain diameters from the moving wall)")
        raise InvalidParameterError(msg)
    height = float(height)
    if not math.isfinite(height) or height <= 0:
        msg = f"height must be finite and > 0 (the gap in grain diameters), got {height!r}"
        raise InvalidParameterError(msg)
    if not isinstance(table, pd.DataFrame):
        msg = f"profiles must be a pandas DataFrame, got {type(table).__name__}"
        raise InputDataError(msg)
    dcol = FLUCTUATIONS[fluctuation]
    missing = [c for c in ("y", "v", dcol) if c not in table.columns]
    if missing:
        msg = (f"profiles table lacks column(s) {missing}; it has {list(table.columns)} "
               f"(need y, v and {dcol} for --fluctuation {fluctuation})")
        raise InputDataError(msg)
    warnings: list[str] = []
    y, v, dv = (_column(table, c) for c in ("y", "v", dcol))
    errs = {}
    for base in ("v", dcol):
        name = f"{base}_err"
        if name in table.columns and np.isfinite(_column(table, name)).any():
            errs[base] = _column(table, name)
        else:
            errs[base] = None
            warnings.append(
                f"no standard errors for {base!r} (column {name!r} "
                f"{'empty' if name in table.columns else 'missing'}): noise of {base!r} "
                "taken as constant in y and estimated from the residual scatter "
                "(covariance scaled by chi2/dof)")
    if np.isnan(y).any():
        msg = f"profiles column 'y' has NaN at rows {np.flatnonzero(np.isnan(y)).tolist()}"
        raise InputDataError(msg)
    arrays = {"y": y, "v": v, dcol: dv}
    arrays.update({f"{k}_err": e for k, e in errs.items() if e is not None})
    for name, a in arrays.items():
        if np.isinf(a).any():
            rows = np.flatnonzero(np.isinf(a)).tolist()
            msg = f"profiles column {name!r} has infinite values at rows {rows}"
            raise InputDataError(msg)
    lo_s, hi_s = SPEED_RANGE
    for name, a in arrays.items():
        finite = np.abs(a[np.isfinite(a)])
        # an all-zero column is left to the clearer checks below (errors > 0, decay)
        if name != "y" and finite.size and finite.max() > 0 and not (
                lo_s <= finite.max() <= hi_s):
            msg = (f"profiles column {name!r} reaches |{name}| = {finite.max():.3g}, outside "
                   f"[{lo_s:g}, {hi_s:g}] (a speed in any unit: d/frame, mm/s, m/s); check the "
                   "table's unit (the fits would overflow)")
            raise InputDataError(msg)
    if y.size != np.unique(y).size:
        msg = "profiles column 'y' has duplicate bin centres; one row per bin is expected"
        raise InputDataError(msg)
    if (y < 0).any() or (y > height).any():
        bad = y[(y < 0) | (y > height)]
        msg = (f"profiles column 'y' has bins outside [0, height] = [0, {height:g}] d: "
               f"{bad[:5].tolist()}; check --height (the gap in grain diameters) and that y is "
               "measured from the moving wall")
        raise InputDataError(msg)
    if y.size == 0:
        msg = "profiles table has no rows (bins); run granshear profiles on more tracks"
        raise InputDataError(msg)
    extent = float(np.max(y)) + (float(np.min(np.diff(np.sort(y)))) if y.size > 1 else 1.0)
    if height > MAX_HEIGHT_OVER_EXTENT * extent:
        msg = (f"height {height:g} d is more than {MAX_HEIGHT_OVER_EXTENT:g} times the extent of "
               f"the profiles (last bin at y = {np.max(y):.4g} d): give the gap between the "
               "walls in grain diameters (--height)")
        raise InvalidParameterError(msg)
    keep = np.ones(y.size, bool)
    for name, a in arrays.items():
        keep &= ~np.isnan(a)
    if (~keep).any():
        warnings.append(f"dropped {int((~keep).sum())} bin(s) with NaN (unresolved) at "
                        f"y = {np.round(y[~keep], 3).tolist()}")
    d = np.diff(np.sort(y))
    spacing = float(d[0]) if d.size and np.allclose(d, d[0], rtol=1e-6, atol=1e-9) else None
    order = np.argsort(y[keep])
    y, v, dv = y[keep][order], v[keep][order], dv[keep][order]
    v_err = None if errs["v"] is None else errs["v"][keep][order]
    dv_err = None if errs[dcol] is None else errs[dcol][keep][order]
    sel = np.ones(y.size, bool)
    n_out_of_range = 0
    lo = -np.inf if y_min is None else float(y_min)
    hi = np.inf if y_max is None else float(y_max)
    if y_min is not None or y_max is not None:
        sel = (y >= lo) & (y <= hi)
        n_out_of_range = int((~sel).sum())
        if n_out_of_range:
            warnings.append(f"fit range y in [{lo:g}, {hi:g}] d excludes "
                            f"{n_out_of_range} bin(s)")
    if wall_layer and sel.any():
        # grains glued to (or locked on) the moving wall move with it and fluctuate far less
        # than the sheared grains beyond; the model's deltaV is largest at the wall, so
        # leading bins below half the maximum are that rigid layer, not the flow
        dmax = np.max(dv[sel])
        first_max = int(np.flatnonzero(sel & (dv == dmax))[0])
        rigid = np.zeros(y.size, bool)
        for i in np.flatnonzero(sel):
            if i >= first_max or not dv[i] < 0.5 * dmax:
                break
            rigid[i] = True
        if rigid.any():
            sel &= ~rigid
            warnings.append(
                f"dropped {int(rigid.sum())} bin(s) next to the moving wall at y = "
                f"{np.round(y[rigid], 3).tolist()} whose {dcol} is below half its maximum: a "
                "rigid (glued) layer moving with the wall, not described by the model "
                "(set y_min / --y-min to choose the fit range yourself)")
    y, v, dv = y[sel], v[sel], dv[sel]
    v_err = None if v_err is None else v_err[sel]
    dv_err = None if dv_err is None else dv_err[sel]
    for name, e in (("v_err", v_err), (f"{dcol}_err", dv_err)):
        if e is not None and (e <= 0).any():
            msg = (f"profiles column {name!r} has non-positive standard errors at "
                   f"y = {y[e <= 0][:5].tolist()}; errors must be > 0")
            raise InputDataError(msg)
    if y.size < min_bins:
        # --y-min 100 said only "0 with finite y, v and dv_perp": name the range's share
        ranged = (f"; the fit range y in [{lo:g}, {hi:g}] d (y_min, y_max: --y-min, --y-max) "
                  f"left out {n_out_of_range} of the table's bins" if n_out_of_range else "")
        msg = (f"too few usable bins: {y.size} with finite y, v and {dcol} "
               f"(need at least {min_bins} to fit delta, y_w, beta, U and A){ranged}")
        raise InputDataError(msg)
    if (dv < 0).any():  # kept: they are noise around a small value, not a bad table
        warnings.append(f"{dcol!r} is negative (noise-dominated) at "
                        f"y = {np.round(y[dv < 0], 3).tolist()}")
    _check_decay(y, v, dv, dcol)
    return Profiles(y, v, dv, v_err, dv_err, fluctuation, warnings, spacing,
                    (None if y_min is None else float(y_min),
                     None if y_max is None else float(y_max)))


def _check_decay(y, v, dv, dcol):
    """Refuse profiles that do not decay away from the moving wall."""
    q = max(2, y.size // 4)
    # the sign of v is the sense of rotation; only |v| must fall off
    if not np.abs(np.mean(v[-q:])) < np.abs(np.mean(v[:q])):
        msg = ("profiles column 'v' does not fall off away from the moving wall (mean of the "
               f"first {q} bins {np.mean(v[:q]):.4g}, of the last {q} {np.mean(v[-q:]):.4g}); "
               "is y measured from the moving wall?")
        raise InputDataError(msg)
    if not np.mean(dv[-q:]) < 0.9 * np.mean(dv[:q]):
        msg = (f"profiles column {dcol!r} shows no decay away from the moving wall (mean of "
               f"the first {q} bins {np.mean(dv[:q]):.4g}, of the last {q} "
               f"{np.mean(dv[-q:]):.4g}): delta and y_w are not determined (a narrow gap "
               "has a uniform temperature; see the paper's Fig. 7)")
        raise InputDataError(msg)


# ----------------------------------------------------------------- bin averages
def resolve_bin_width(y: np.ndarray, bin_width: float | str | None,
                      spacing: float | None = None) -> tuple[float, str | None]:
    """The bin width to average the model over, and a warning if it had to be guessed.

    ``"auto"``: ``spacing`` if given (that of the whole table, before unresolved
    bins were dropped), else the spacing of ``y`` when it is uniform (bins
    that tile the gap, as ``granshear.measure`` writes them), else 0 (point
    values) with a warning.  ``0`` or ``None``: the model is evaluated at the
    bin centres.
    """
    if bin_width is None:
        return 0.0, None
    if isinstance(bin_width, str):
        if bin_width != "auto":
            msg = f"bin_width must be a number >= 0, None or 'auto', got {bin_width!r}"
            raise InvalidParameterError(msg)
        if spacing is not None:
            return float(spacing), None
        d = np.diff(np.sort(np.asarray(y, dtype=float)))
        if d.size and np.allclose(d, d[0], rtol=1e-6, atol=1e-9):
            return float(d[0]), None
        return 0.0, ("bin centres are not uniformly spaced (bins dropped or uneven): the "
                     "model is compared at the bin centres, not averaged over the bins; "
                     "give bin_width to average")
    w = float(bin_width)
    if not math.isfinite(w) or w < 0:
        msg = f"bin_width must be finite and >= 0 (grain diameters), got {bin_width!r}"
        raise InvalidParameterError(msg)
    if spacing is None:
        d = np.diff(np.unique(np.asarray(y, dtype=float)))
        spacing = float(d.min()) if d.size else None
    if spacing is not None and w > spacing * (1 + 1e-6):
        # bins wider than their spacing overlap; wider than the gap they are all the
        # whole gap, the model the same in every bin, and the fit's errors came out 0
        msg = (f"bin_width (--bin-width) {w:g} d is wider than the spacing of the bins, "
               f"{spacing:g} d: the bins of a profiles table tile the gap and do not "
               "overlap; give the table's bin width (granshear profiles' --bin-width) or "
               "'auto'")
        raise InvalidParameterError(msg)
    return w, None


@functools.lru_cache(maxsize=8)
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def _bin_nodes(y, width, y_w, height, n=4):
    """Gauss-Legendre nodes and normalized weights over each bin, split at ``y_w``."""
    t, wt = _gauss_legendre(n)
    a = np.clip(y - width / 2, 0.0, height)
    b = np.clip(y + width / 2, 0.0, height)
    c = np.clip(y_w, a, b)  # the fluctuation has a kink at y_w: integrate each side
    nodes = np.concatenate([a[:, None] + (c - a)[:, None] * t,
                            c[:, None] + (b - c)[:, None] * t], axis=1)
    w = np.concatenate([(c - a)[:, None] * wt, (b - c)[:, None] * wt], axis=1)
    return nodes, w / (b - a)[:, None]


def bin_averaged(model: TwoRegion, y, width: float) -> tuple[np.ndarray, np.ndarray]:
    """``(V/U, deltaV/deltaV0)`` as measured in bins of ``width`` centred on ``y``.

    The mean velocity is the bin average of ``V/U``; the RMS fluctuation is the
    root of the bin average of its square.  ``width = 0`` gives point values.
    """
    y = np.asarray(y, dtype=float)
    if width <= 1e-9 * model.height:  # a bin this narrow is a point (and b - a may round to 0)
        return model.velocity(y), model.fluctuation(y)
    nodes, w = _bin_nodes(y, width, model.y_w, model.height)
    a = np.clip(y - width / 2, 0.0, model.height)
    b = np.clip(y + width / 2, 0.0, model.height)
    # by parts, mean of V over [a, b] = V(a) + int_a^b (b - y) V'(y) dy / (b - a): V' is
    # closed-form, so only one quadrature of V per bin is needed
    f = model.velocity(a) + ((b[:, None] - nodes) * model.shear_rate(nodes) * w).sum(axis=1)
    g = np.sqrt((model.fluctuation(nodes) ** 2 * w).sum(axis=1))
    return f, g


# ----------------------------------------------------------------- synthetic
def synthetic_profiles(*, delta: float, y_w: float, beta: float, height: float,
                       U: float = 1.0, A: float = 0.1, y=None, sigma_v=0.01,
                       sigma_dv=0.003, rng: np.random.Generator, fluctuation: str = "perp",
                       errors: bool = True, bin_width: float | str | None = "auto"
                       ) -> pd.DataFrame:
    """Two-region profiles plus Gaussian noise of known sigma (ground truth for tests).

    Parameters
    ----------
    delta, y_w, beta, height : float
        Model parameters (grain diameters; see :class:`~granshear.model.TwoRegion`).
    U, A : float
        Wall speed and fluctuation amplitude ``deltaV0``.
    y : array_like, optional
        Bin centres; default ``0.25, 0.75, ..., < height``.
    sigma_v, sigma_dv : float or array_like
        Noise standard deviations (absolute; arrays of the shape of ``y``).
    rng : numpy.random.Generator
        Source of the noise.
    errors : bool
        Write the ``*_err`` columns (the true sigmas); ``False`` omits them.
    bin_width : float, "auto" or None
        Values are bin averages (:func:`bin_averaged`) over this width, as
        measured; ``"auto"``: the spacing of ``y``; ``0``/``None``: point values.

    Returns
    -------
    pandas.DataFrame
        Columns ``y``, ``v``, ``dv_perp`` or ``dv_par``, and their ``*_err``.
    """
    m = TwoRegion(delta, y_w, height, beta)
    y = np.arange(0.25, height, 0.5) if y is None else np.asarray(y, dtype=float)
    sv = np.broadcast_to(np.asarray(sigma_v, dtype=float), y.shape)
    sd = np.broadcast_to(np.asarray(sigma_dv, dtype=float), y.shape)
    col = FLUCTUATIONS[fluctuation]
    f, g = bin_averaged(m, y, resolve_bin_width(y, bin_width)[0])
    out = {"y": y, "v": U * f + sv * rng.standard_normal(y.size),
           col: A * g + sd * rng.standard_normal(y.size)}
    if errors:
        out["v_err"] = np.array(sv)
        out[f"{col}_err"] = np.array(sd)
    return pd.DataFrame(out)


# ----------------------------------------------------------------- two-region fit
@dataclass
class TwoRegionFit:
    """Result of :func:`fit_two_region`.

    Attributes
    ----------
    delta, y_w, beta, alpha : float
        Decay length and boundary-layer width (grain diameters), viscosity
        exponent and ``alpha = 1/(2 beta - 1)``.
    U, A : float
        Nuisance parameters: wall speed and fluctuation amplitude (data units).
    stderr : dict
        One-sigma errors of ``delta, y_w, beta, alpha, U, A``.
    covariance : ndarray, shape (5, 5)
        Covariance of ``names`` = ``(delta, y_w, beta, U, A)``.
    chi2, dof, chi2_dof : float, int, float
        Weighted sum of squared residuals, degrees of freedom, their ratio.
    residuals : dict
        ``y``, standardized residuals ``v`` and ``dv`` (data minus model over
        sigma), and the sigmas used.
    y_w_interval : (float, float) or None
        Profile-likelihood 1-sigma interval of ``y_w`` (``profile_y_w=True``).
    success, status, message
        ``status`` 0: converged inside the bounds; 1: a parameter sits on a bound
        (its error is then not meaningful); 2: the optimizer failed.
    """

    delta: float
    y_w: float
    beta: float
    alpha: float
    U: float
    A: float
    height: float
    stderr: dict[str, float]
    covariance: np.ndarray
    chi2: float
    dof: int
    chi2_dof: float
    residuals: dict[str, np.ndarray]
    success: bool
    status: int
    message: str
    fluctuation: str
    noise_model: dict[str, Any]
    warnings: list[str]
    profile_y_w: dict[str, np.ndarray]
    nfev: int
    bin_width: float = 0.0
    y_w_interval: tuple[float, float] | None = None
    y_range: tuple[float | None, float | None] = (None, None)
    names: tuple[str, ...] = PARAMS

    def model(self) -> TwoRegion:
        """The fitted :class:`~granshear.model.TwoRegion` (normalized profiles)."""
        return TwoRegion(self.delta, self.y_w, self.height, self.beta)

    def velocity(self, y):
        """Fitted ``V(y) = U * V/U``."""
        return self.U * self.model().velocity(y)

    def fluctuation_profile(self, y):
        """Fitted ``deltaV(y) = A * deltaV/deltaV0``."""
        return self.A * self.model().fluctuation(y)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the layout of ``fit.json``)."""
        return {
            "model": "two_region",
            "height": self.height,
            "fluctuation": self.fluctuation,
            "bin_width": self.bin_width,
            "y_range": {"y_min": self.y_range[0], "y_max": self.y_range[1]},
            "delta": self.delta, "y_w": self.y_w, "beta": self.beta, "alpha": self.alpha,
            "U": self.U, "A": self.A,
            "stderr": dict(self.stderr),
            "covariance": {"names": list(self.names), "matrix": self.covariance},
            "chi2": self.chi2, "dof": self.dof, "chi2_dof": self.chi2_dof,
            "residuals": {k: np.asarray(v) for k, v in self.residuals.items()},
            "success": self.success, "status": self.status, "message": self.message,
            "noise_model": dict(self.noise_model),
            "profile_y_w": {k: np.asarray(v) for k, v in self.profile_y_w.items()},
            "nfev": self.nfev,
            "y_w_interval": None if self.y_w_interval is None else {
                "lo": self.y_w_interval[0], "hi": self.y_w_interval[1],
                "method": "profile likelihood: chi2 minimized over the other parameters "
                          "rises by 1 (by chi2/dof when the noise was estimated)"},
        }


class _Problem:
    """Standardized residuals of the joint fit, with U and A projected out."""

    def __init__(self, p: Profiles, height: float, sv: np.ndarray, sd: np.ndarray,
                 width: float = 0.0):
        self.p, self.height, self.width = p, height, width
        self.wv, self.wd = 1.0 / sv, 1.0 / sd
        self.nfev = 0

    def shapes(self, delta, y_w, beta):
        self.nfev += 1
        return bin_averaged(TwoRegion(delta, y_w, self.height, beta), self.p.y, self.width)

    def linear(self, f, g):
        """Weighted least-squares U and A for given shapes."""
        fw, gw = f * self.wv, g * self.wd
        U = np.dot(fw, self.p.v * self.wv) / np.dot(fw, fw)
        A = np.dot(gw, self.p.dv * self.wd) / np.dot(gw, gw)
        return U, A

    def full(self, theta):
        delta, y_w, beta, U, A = theta
        f, g = self.shapes(delta, y_w, beta)
        return np.concatenate([(self.p.v - U * f) * self.wv, (self.p.dv - A * g) * self.wd])

    def projected(self, delta, y_w, beta):
        f, g = self.shapes(delta, y_w, beta)
        U, A = self.linear(f, g)
        return np.concatenate([(self.p.v - U * f) * self.wv, (self.p.dv - A * g) * self.wd])


def _delta_guess(p: Profiles, height: float) -> float:
    """Decay length from the log-slope of the fluctuation over the outer half."""
    sel = (p.y >= np.median(p.y)) & (p.dv > 0)
    if sel.sum() >= 3:
        slope = np.polyfit(p.y[sel], np.log(p.dv[sel]), 1)[0]
        if slope < 0:
            return float(np.clip(-1.0 / slope, 0.5, 2.0 * height))
    return height / 4.0


def _y_w_grid(y: np.ndarray, y_w_max: float, n_max: int = 8) -> np.ndarray:
    mids = 0.5 * (y[1:] + y[:-1])
    grid = np.unique(np.concatenate([[0.0], y, mids]))
    grid = grid[grid <= y_w_max]
    if grid.size > n_max:  # keep the ends, thin the middle
        idx = np.unique(np.round(np.linspace(0, grid.size - 1, n_max)).astype(int))
        grid = grid[idx]
    return grid


def _fit_once(prob: _Problem, p: Profiles, height: float, y_w_max: float, bounds):
    """Profile y_w on a grid, then refine (delta, y_w, beta); returns (x3, cost, profile)."""
    (dlo, blo), (dhi, bhi) = bounds
    grid = _y_w_grid(p.y, y_w_max)
    x0 = np.array([_delta_guess(p, height), 1.75])
    costs, xs = [], []
    for yw in grid:
        # coarse tolerances: the grid only has to find the basin, the refinement polishes
        res = optimize.least_squares(lambda x, yw=yw: prob.projected(x[0], yw, x[1]), x0,
                                     bounds=([dlo, blo], [dhi, bhi]), x_scale="jac",
                                     method="trf", ftol=1e-5, xtol=1e-5, gtol=1e-5)
        costs.append(2 * res.cost)
        xs.append(res.x)
        if res.success:  # continuation: neighbouring y_w have similar optima
            x0 = res.x
    costs = np.array(costs)
    best = None
    # refine from the two best grid points (the chi2 in y_w is piecewise smooth)
    for i in np.argsort(costs)[:2]:
        start = np.array([xs[i][0], grid[i], xs[i][1]])
        start[1] = min(max(start[1], 0.0), y_w_max)
        res = optimize.least_squares(lambda x: prob.projected(*x), start,
                                     bounds=([dlo, 0.0, blo], [dhi, y_w_max, bhi]),
                                     x_scale="jac", method="trf")
        if best is None or res.cost < best.cost:
            best = res
    if 2 * best.cost > costs.min():  # refinement got stuck at a kink: keep the grid point
        i = int(np.argmin(costs))
        x = np.array([xs[i][0], grid[i], xs[i][1]])
        return x, float(costs.min()), {"y_w": grid, "chi2": costs}, best
    return best.x, 2 * float(best.cost), {"y_w": grid, "chi2": costs}, best


def _profile_interval(prob: _Problem, x3, chi2_min: float, y_w_max: float, bounds,
                      delta_chi2: float) -> tuple[float, float]:
    """Where the chi2 profiled over (delta, beta) rises by ``delta_chi2`` on each side of y_w."""
    (dlo, blo), (dhi, bhi) = bounds
    start = np.array([x3[0], x3[2]])

    def excess(yw):
        res = optimize.least_squares(lambda x: prob.projected(x[0], yw, x[1]), start,
                                     bounds=([dlo, blo], [dhi, bhi]), x_scale="jac",
                                     method="trf")
        return 2 * res.cost - chi2_min - delta_chi2

    ends = []
    for edge in (0.0, y_w_max):
        if edge == x3[1] or excess(edge) <= 0:  # the interval reaches the bound
            ends.append(edge)
        else:
            ends.append(optimize.brentq(excess, min(edge, x3[1]), max(edge, x3[1]),
                                        xtol=1e-3 * max(prob.height, 1.0)))
    return float(ends[0]), float(ends[1])


def parameter_bounds(height: float) -> dict:
    """The ranges :func:`fit_two_region` searches, per parameter (d; ``beta`` none).

    ``delta`` in ``[max(0.05, H/600), 50 H]`` (the lower end keeps ``cosh((H - y)/delta)``
    finite), ``y_w`` in ``[0, H]``, ``beta`` in ``[0.501, 25]``: a fit document outside
    them was not written by the fit (``granshear report`` refuses it).
    """
    return {"delta": (max(0.05, height / 600.0), 50.0 * height), "y_w": (0.0, float(height)),
            "beta": (_BETA_MIN, _BETA_MAX)}


def standardized_residuals(profiles: Profiles, *, delta: float, y_w: float, beta: float,
                           U: float, A: float, height: float, bin_width: float,
                           sigma_v, sigma_dv) -> np.ndarray:
    """The joint fit's residuals ``(data - model)/sigma`` at given parameters.

    Parameters
    ----------
    profiles : Profiles
        The prepared bins (:func:`prepare_profiles`), ``n`` of them.
    delta, y_w, beta, U, A : float
        Two-region parameters (d, d, -) and the amplitudes ``U``, ``A`` (the
        table's speed unit).
    height, bin_width : float
        Gap and model bin width (d; 0 for point values), as the fit used them.
    sigma_v, sigma_dv : array_like, shape (n,)
        The standard errors the fit weighted with (``fit.json``'s
        ``residuals["sigma_v"]``, ``["sigma_dv"]``).

    Returns
    -------
    ndarray, shape (2 n,)
        The ``v`` block then the ``dv`` block; ``r @ r`` is the fit's ``chi2``.
    """
    prob = _Problem(profiles, float(height), np.asarray(sigma_v, dtype=float),
                    np.asarray(sigma_dv, dtype=float), float(bin_width))
    return prob.full(np.array([delta, y_w, beta, U, A], dtype=float))


def birge_factor(chi2: float, dof: int, alpha: float = 0.05) -> float:
    """Covariance scale for a fit weighted by the table's errors: ``chi2/dof`` (the
    squared Birge ratio) when the chi2 p-value is below ``alpha``, else 1."""
    if dof <= 0 or not math.isfinite(chi2):
        return 1.0
    return chi2 / dof if bool(stats.chi2.sf(chi2, dof) < alpha) else 1.0


def _jacobian(fun, x, lo, hi, rel=1e-6):
    """Central-difference Jacobian, one-sided at bounds."""
    f0 = fun(x)
    J = np.empty((f0.size, x.size))
    for k in range(x.size):
        h = rel * max(abs(x[k]), 1e-2)
        xp, xm = x.copy(), x.copy()
        xp[k] = min(x[k] + h, hi[k])
        xm[k] = max(x[k] - h, lo[k])
        J[:, k] = (fun(xp) - fun(xm)) / (xp[k] - xm[k])
    return J


#: relative singular value (of the column-normalized Jacobian) below which a direction of
#: parameter space counts as not constrained by the data: the central-difference Jacobian
#: is good to ~1e-10 relative, so 1e-8 is well above its error and far below any
#: parameter the data actually determine (a relative error 1e8 times the noise)
_RANK_RTOL = 1e-8


def _covariance(J, names) -> tuple[np.ndarray, list[str]]:
    """``inv(J^T J)`` on the directions ``J`` resolves; the parameters with a share of an
    unresolved direction get variance ``inf`` (off-diagonal NaN) and are returned by name."""
    J = np.asarray(J, dtype=float)
    k = J.shape[1]
    if not np.isfinite(J).all():
        cov = np.full((k, k), np.nan)
        np.fill_diagonal(cov, np.inf)
        return cov, list(names)
    scale = np.linalg.norm(J, axis=0)
    s = np.where(scale > 0, scale, 1.0)
    _, S, Vt = np.linalg.svd(J / s, full_matrices=False)
    ok = S > _RANK_RTOL * max(S[0], 1e-300) if S.size else S > 0
    if S.size < k:
        ok = np.concatenate([ok, np.zeros(k - S.size, bool)])
        Vt = np.linalg.svd(J / s)[2]
    null = Vt[~ok]
    share = (null**2).sum(axis=0) if null.size else np.zeros(k)
    bad = share > 1e-6
    Vr, Sr = Vt[ok], S[ok[: S.size]]
    cov = (Vr.T / Sr**2) @ Vr / np.outer(s, s)
    cov[bad, :] = np.nan
    cov[:, bad] = np.nan
    cov[bad, bad] = np.inf
    return cov, [n for n, b in zip(names, bad) if b]


def _undetermined_warning(undetermined, what: str) -> str:
    return (f"{what}: {', '.join(undetermined)} not determined by the data (the fit's "
            "Jacobian is rank-deficient along them): standard error reported as inf "
            "(null in JSON), not 0")


def _block_leverage(prob: _Problem, x3, bounds, y_w_max: float) -> tuple[float, float]:
    """``tr H_vv``, ``tr H_dd``: the leverage of the v and dv blocks, ``H = J J^+`` of the
    weighted five-parameter problem at ``x3`` (parameters on a bound are held)."""
    (dlo, blo), (dhi, bhi) = bounds
    f, g = prob.shapes(*x3)
    theta = np.array([*x3, *prob.linear(f, g)])
    lo = np.array([dlo, 0.0, blo, -np.inf, -np.inf])
    hi = np.array([dhi, y_w_max, bhi, np.inf, np.inf])
    free = [not (np.isfinite(a) and (math.isclose(t, a, rel_tol=1e-6, abs_tol=1e-9)
                                     or math.isclose(t, b, rel_tol=1e-6, abs_tol=1e-9)))
            for t, a, b in zip(theta, lo, hi)]
    J = _jacobian(prob.full, theta, lo, hi)[:, free]
    h = np.einsum("ij,ji->i", J, np.linalg.pinv(J))
    n = prob.p.n
    return float(h[:n].sum()), float(h[n:].sum())


def fit_two_region(profiles: pd.DataFrame | Profiles, *, height: float,
                   fluctuation: str = "perp", y_w_max: float | None = None,
                   bin_width: float | str | None = "auto", max_iter: int = 4,
                   profile_y_w: bool = False, y_min: float | None = None,
                   y_max: float | None = None) -> TwoRegionFit:
    """Fit the two-region model jointly to ``v(y)`` and the RMS fluctuation ``dv(y)``.

    Parameters
    ----------
    profiles : pandas.DataFrame or Profiles
        Profiles table (see the module docstring) or its prepared bins.
    height : float
        Gap ``H`` between the moving and the resting wall, grain diameters.
    fluctuation : {"perp", "par"}
        Which RMS fluctuation to fit (the paper uses the perpendicular one).
    y_w_max : float, optional
        Upper bound of ``y_w``; default the third-to-last bin centre, so that at
        least three bins lie beyond ``y_w`` and fix ``delta``.
    bin_width : float, "auto" or None
        Width of the profile bins (grain diameters): the model is averaged over
        each bin (:func:`bin_averaged`) as the measurement averages the grains
        in it.  ``"auto"`` takes the spacing of uniformly spaced bins; ``0`` or
        ``None`` compares point values at the bin centres.
    max_iter : int
        Iterations of the noise estimate when error columns are missing.
    profile_y_w : bool
        Also compute the profile-likelihood interval of ``y_w`` (where chi2,
        minimized over the other parameters, rises by 1, or by chi2/dof when
        the noise was estimated): unlike ``stderr["y_w"]`` it does not assume
        a smooth, quadratic chi2 and respects the bounds.  Roughly doubles
        the cost.  It is always computed when ``y_w`` sits on a bound or is
        nearly degenerate with the amplitude (``y_w`` within the first bins);
        ``stderr["y_w"]`` is then half its width.
    y_min, y_max : float, optional
        Fit range in ``y`` (grain diameters) when ``profiles`` is a table
        (see :func:`prepare_profiles`).

    Returns
    -------
    TwoRegionFit

    Raises
    ------
    InputDataError
        Malformed table, too few bins, profiles that do not decay.
    InvalidParameterError
        Bad ``height`` or ``fluctuation``.
    """
    p = profiles if isinstance(profiles, Profiles) else prepare_profiles(
        profiles, height=height, fluctuation=fluctuation, y_min=y_min, y_max=y_max)
    height = float(height)
    warnings = list(p.warnings)
    width, why = resolve_bin_width(p.y, bin_width, p.spacing)
    if why:
        warnings.append(why)
    if y_w_max is None:
        y_w_max = float(p.y[-3])
    y_w_max = min(float(y_w_max), height * (1 - 1e-9))
    if y_w_max < 0:
        msg = f"y_w_max must be >= 0, got {y_w_max!r}"
        raise InvalidParameterError(msg)
    dlo, dhi = parameter_bounds(height)["delta"]
    bounds = ((dlo, _BETA_MIN), (dhi, _BETA_MAX))
    est_v, est_d = p.v_err is None, p.dv_err is None
    # starting noise levels for estimated blocks: 2% of the range
    sv = p.v_err if not est_v else np.full(p.n, 0.02 * np.ptp(p.v))
    sd = p.dv_err if not est_d else np.full(p.n, 0.02 * np.ptp(p.dv))
    n_iter = max_iter if (est_v or est_d) else 1
    nfev = 0
    for it in range(n_iter):
        prob = _Problem(p, height, sv, sd, width)
        if it == 0:
            x3, chi2, prof, res = _fit_once(prob, p, height, y_w_max, bounds)
        else:  # only the block weights changed: refine locally
            res = optimize.least_squares(lambda x: prob.projected(*x), x3,
                                         bounds=([dlo, 0.0, _BETA_MIN], [dhi, y_w_max, _BETA_MAX]),
                                         x_scale="jac", method="trf")
            x3 = res.x
        if not (est_v or est_d):
            nfev += prob.nfev
            break
        r = prob.projected(*x3)
        rv, rd = r[: p.n] / prob.wv, r[p.n:] / prob.wd
        # unbiased per block: E[sum r_b^2] = sigma_b^2 (n - tr H_bb) (module docstring);
        # the floor (1e-9 of the range) only matters for noise-free tables, where it keeps
        # the weights finite
        h_v, h_d = _block_leverage(prob, x3, bounds, y_w_max)
        if est_v:
            sv = np.full(p.n, max(math.sqrt(np.sum(rv**2) / max(p.n - h_v, 1)),
                                  1e-9 * np.ptp(p.v)))
        if est_d:
            sd = np.full(p.n, max(math.sqrt(np.sum(rd**2) / max(p.n - h_d, 1)),
                                  1e-9 * np.ptp(p.dv)))
        nfev += prob.nfev
    prob = _Problem(p, height, sv, sd, width)
    f, g = prob.shapes(*x3)
    U, A = prob.linear(f, g)
    theta = np.array([x3[0], x3[1], x3[2], U, A])
    lo = np.array([dlo, 0.0, _BETA_MIN, -np.inf, -np.inf])
    hi = np.array([dhi, y_w_max, _BETA_MAX, np.inf, np.inf])
    r = prob.full(theta)
    chi2 = float(r @ r)
    dof = 2 * p.n - 5
    J = _jacobian(prob.full, theta, lo, hi)
    nfev += prob.nfev
    status, message = 0, "converged"
    if not res.success:
        status, message = 2, f"optimizer: {res.message}"
    at_bound = [n for n, t, a, b in zip(PARAMS, theta, lo, hi)
                if np.isfinite(a) and (math.isclose(t, a, rel_tol=1e-6, abs_tol=1e-9)
                                       or math.isclose(t, b, rel_tol=1e-6, abs_tol=1e-9))]
    if at_bound and status == 0:
        status = 1
        message = (f"parameter(s) {at_bound} at a bound of the fit "
                   f"(delta in [{dlo:g}, {dhi:g}], y_w in [0, {y_w_max:g}], beta in "
                   f"[{_BETA_MIN:g}, {_BETA_MAX:g}]); their errors are not meaningful")
        warnings.append(message)
    cov, undetermined = _covariance(J, PARAMS)
    if undetermined:
        warnings.append(_undetermined_warning(undetermined, "two-region fit"))
        status = max(status, 1)
        if message == "converged":
            message = f"{', '.join(undetermined)} not determined by the data"
    scaled = est_v or est_d
    # y_w inside the first bin: V does not depend on y_w to first order and deltaV beyond
    # it only through a factor degenerate with A, so the linearized error of y_w (and of
    # A) is meaningless; variance inflation > 100 (R^2 > 0.99 against the other columns)
    vif = float(cov[1, 1] * (J[:, 1] @ J[:, 1])) if np.isfinite(cov).all() else np.inf
    degenerate = not vif < 100.0
    # with the table's errors, a misfit beyond them (p < 0.05, as for the scaling fit)
    # scales the covariance by chi2/dof (Birge ratio), so the errors cover the misfit
    birge = (not scaled) and birge_factor(chi2, dof) != 1.0
    factor = chi2 / dof if ((scaled or birge) and dof > 0) else 1.0
    cov_unscaled = cov
    cov = cov * factor  # noise estimated from these residuals, or a misfit beyond them
    interval = None
    if profile_y_w or degenerate or "y_w" in at_bound:
        interval = _profile_interval(prob, x3, chi2, y_w_max, bounds, factor)
    if degenerate and interval is not None:
        keep = [0, 2, 3, 4]
        Jk = J[:, keep]
        ck = _covariance(Jk, [PARAMS[i] for i in keep])[0] * factor
        # the others follow y_w along the valley: d(theta_k)/d(y_w) = b (linearized), so
        # their marginal covariance is the conditional one plus b b^T var(y_w)
        b = -np.linalg.lstsq(Jk, J[:, 1], rcond=None)[0]
        var_yw = (0.5 * (interval[1] - interval[0])) ** 2
        cov = np.zeros((5, 5))
        cov[np.ix_(keep, keep)] = ck + np.outer(b, b) * var_yw
        cov[1, 1] = var_yw
        cov[1, keep] = cov[keep, 1] = b * var_yw
        warnings.append(
            f"y_w = {theta[1]:.3g} is barely constrained (it lies in the first bins, where "
            "the profiles depend on it only through the amplitude): its error is half the "
            f"profile-likelihood interval [{interval[0]:.3g}, {interval[1]:.3g}], propagated "
            "to the other parameters along the chi2 valley")
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    beta = float(theta[2])
    alpha = 1.0 / (2 * beta - 1)
    stderr = {n: float(s) for n, s in zip(PARAMS, se)}
    stderr["alpha"] = float(2 * se[2] / (2 * beta - 1) ** 2)
    stderr = {k: stderr[k] for k in ("delta", "y_w", "beta", "alpha", "U", "A")}
    noise = {
        "v": "standard errors from column 'v_err'" if not est_v else
             f"estimated: constant sigma_v = {sv[0]:.4g} from the residual scatter",
        "dv": f"standard errors from column '{FLUCTUATIONS[p.fluctuation]}_err'" if not est_d
              else f"estimated: constant sigma_dv = {sd[0]:.4g} from the residual scatter",
        "covariance": ("inv(J^T J) * chi2/dof" if scaled else
                       "inv(J^T J) * chi2/dof (Birge ratio: chi2 p-value < 0.05 with the "
                       "table's errors)" if birge else "inv(J^T J) (not rescaled)"),
    }
    resid = {"y": p.y, "v": r[: p.n], "dv": r[p.n:], "sigma_v": sv, "sigma_dv": sd}
    if birge:
        se_raw = np.sqrt(np.clip(np.diag(cov_unscaled), 0, None))
        noise["stderr_unscaled"] = {n: float(v) for n, v in zip(PARAMS, se_raw)}
        worst = int(np.argmax(np.abs(r)))
        where = (f"{'v' if worst < p.n else 'dv'} at y = {p.y[worst % p.n]:g} d, "
                 f"{r[worst]:+.3g} sigma")
        warnings.append(f"chi2/dof = {chi2 / dof:.3g} (p < 0.05): the model does not describe "
                        "the profiles within their standard errors (largest residual: "
                        f"{where}); the parameter errors are scaled by sqrt(chi2/dof) = "
                        f"{math.sqrt(chi2 / dof):.3g}")
    logger.info("two-region fit: delta=%.4g y_w=%.4g beta=%.4g chi2/dof=%.3g", *theta[:3],
                chi2 / max(dof, 1))
    return TwoRegionFit(
        delta=float(theta[0]), y_w=float(theta[1]), beta=beta, alpha=alpha,
        U=float(U), A=float(A), height=height, stderr=stderr, covariance=cov, chi2=chi2,
        dof=dof, chi2_dof=chi2 / dof if dof > 0 else float("nan"), residuals=resid,
        success=status == 0, status=status, message=message, fluctuation=p.fluctuation,
        noise_model=noise, warnings=warnings, profile_y_w=prof, nfev=nfev, bin_width=width,
        y_w_interval=interval, y_range=p.y_range)


# ----------------------------------------------------------------- scaling fit
def shear_rate(y, v, v_err=None, *, max_gap: float | None = None):
    """Three-point ``dV/dy`` at the interior bins (non-uniform spacing), with its covariance.

    Parameters
    ----------
    y, v : array_like, shape (n,)
        Bin centres (increasing, d) and mean velocity.
    v_err : array_like, shape (n,), optional
        Standard errors of ``v``.
    max_gap : float, optional
        Largest allowed distance to a neighbour (d).  A bin with a wider gap on
        either side (a missing bin in between, e.g. an unresolved one dropped as
        NaN) gets ``NaN``: its derivative would span the gap and be biased.

    Returns
    -------
    y_mid, rate : ndarray, shape (n - 2,)
        Interior bin centres and the derivative of the parabola through each bin
        and its two neighbours,
        ``(-h2/(h1 (h1+h2))) v[i-1] + ((h2-h1)/(h1 h2)) v[i] + (h1/(h2 (h1+h2))) v[i+1]``
        with ``h1 = y[i] - y[i-1]``, ``h2 = y[i+1] - y[i]`` (the central difference
        when ``h1 = h2``; exact for quadratics).
    cov : ndarray, shape (n - 2, n - 2) or None
        Covariance of ``rate`` from independent ``v`` errors (neighbouring rates
        share velocities and are correlated); NaN rows and columns where ``rate``
        is NaN.
    """
    y, v = np.asarray(y, dtype=float), np.asarray(v, dtype=float)
    n = y.size
    D = np.zeros((n - 2, n))
    i = np.arange(n - 2)
    h1 = y[1:-1] - y[:-2]
    h2 = y[2:] - y[1:-1]
    D[i, i] = -h2 / (h1 * (h1 + h2))
    D[i, i + 1] = (h2 - h1) / (h1 * h2)
    D[i, i + 2] = h1 / (h2 * (h1 + h2))
    gap = np.zeros(n - 2, bool)
    if max_gap is not None:
        gap = (h1 > max_gap) | (h2 > max_gap)
    D[gap] = np.nan
    rate = D @ v
    cov = None
    if v_err is not None:
        cov = (D * np.asarray(v_err, dtype=float) ** 2) @ D.T
    return y[1:-1], rate, cov


@dataclass
class ScalingFit:
    r"""Result of :func:`fit_scaling`: :math:`\delta V = c\,|dV/dy|^\alpha`.

    Attributes
    ----------
    alpha, beta : float
        Exponent and ``beta = (1/alpha + 1)/2`` (Eq. scaling_theo).
    log_prefactor : float
        ``ln c``.
    stderr : dict
        One-sigma errors of ``alpha``, ``beta``, ``log_prefactor``.
    fit_range : tuple of float
        ``(y_min, y_max)`` actually used (centres of the first and last point).
    y, rate, dv, used : ndarray
        All interior bins, their ``|dV/dy|`` and ``dv``, and the mask of the fitted ones.
    chi2_dof, p_value : float
        Of the effective-variance residuals; errors are scaled by
        ``sqrt(chi2/dof)`` when ``p_value < 0.05`` (``scaled``).
    """

    alpha: float
    beta: float
    log_prefactor: float
    stderr: dict[str, float]
    fit_range: tuple[float, float]
    n_points: int
    chi2: float
    dof: int
    chi2_dof: float
    p_value: float
    scaled: bool
    y: np.ndarray
    rate: np.ndarray
    rate_err: np.ndarray
    dv: np.ndarray
    dv_err: np.ndarray
    used: np.ndarray
    success: bool
    message: str
    method: str
    warnings: list[str]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the ``scaling`` object of ``fit.json``)."""
        return {
            "alpha": self.alpha, "beta": self.beta, "log_prefactor": self.log_prefactor,
            "stderr": dict(self.stderr),
            "fit_range": {"y_min": self.fit_range[0], "y_max": self.fit_range[1],
                          "n_points": self.n_points},
            "chi2": self.chi2, "dof": self.dof, "chi2_dof": self.chi2_dof,
            "p_value": self.p_value, "errors_scaled_by_chi2": self.scaled,
            "success": self.success, "message": self.message, "method": self.method,
            "points": {"y": self.y, "shear_rate": self.rate, "shear_rate_err": self.rate_err,
                       "dv": self.dv, "dv_err": self.dv_err, "used": self.used},
        }


def fit_scaling(profiles: pd.DataFrame | Profiles, *, height: float, fluctuation: str = "perp",
                two_region: TwoRegionFit | None = None, y_min: float | None = None,
                y_max: float | None = None, min_snr: float = 3.0) -> ScalingFit:
    r"""Log-log fit of the fluctuation against the local shear rate (the paper's Fig. 9).

    Fits :math:`\ln\delta V = \ln c + \alpha \ln|dV/dy|` by weighted least
    squares with errors in both variables (effective variance): the residual
    covariance is :math:`C = C_y + \alpha^2 C_x`, where :math:`C_x` is the full
    covariance of ``ln|dV/dy|`` (central differences of neighbouring bins are
    correlated) and :math:`C_y` the diagonal one of ``ln dv``; the residuals are
    whitened by the Cholesky factor of ``C(alpha)``.  Errors from the Jacobian,
    scaled by ``sqrt(chi2/dof)`` when that exceeds 1.

    Parameters
    ----------
    profiles : pandas.DataFrame or Profiles
    height : float
        Gap in grain diameters (validates ``y``).
    fluctuation : {"perp", "par"}
    two_region : TwoRegionFit, optional
        Supplies the default ``y_min = y_w`` and, where the table lacks error
        columns, the noise levels it estimated.
    y_min, y_max : float, optional
        Fit range in ``y``.  Default: every interior bin whose central-difference
        stencil lies beyond ``y_w`` (``y[i-1] >= y_w``) and where both
        ``|dV/dy|`` and ``dv`` are resolved.
    min_snr : float
        "Resolved" means value / standard error >= ``min_snr`` (at lower
        signal-to-noise the logarithm is biased).

    Returns
    -------
    ScalingFit
    """
    p = profiles if isinstance(profiles, Profiles) else prepare_profiles(
        profiles, height=height, fluctuation=fluctuation)
    min_snr = float(min_snr)
    if not min_snr > 0:
        msg = f"min_snr must be > 0, got {min_snr!r}"
        raise InvalidParameterError(msg)
    warnings: list[str] = []
    v_err, dv_err = p.v_err, p.dv_err
    if v_err is None or dv_err is None:
        if two_region is None:
            msg = ("the profiles have no standard errors for "
                   f"{'v' if v_err is None else FLUCTUATIONS[p.fluctuation]}; pass the "
                   "two-region fit (two_region=...) whose estimated noise levels are then used")
            raise InputDataError(msg)
        if v_err is None:
            v_err = np.full(p.n, two_region.residuals["sigma_v"][0])
        if dv_err is None:
            dv_err = np.full(p.n, two_region.residuals["sigma_dv"][0])
        warnings.append("standard errors missing from the table: using the noise levels "
                        "estimated by the two-region fit")
    if y_min is None:
        if two_region is None:
            y_min = 0.0
            warnings.append("no y_w given (two_region or y_min): fit range starts at the wall")
        else:
            y_min = two_region.y_w
    y_max = np.inf if y_max is None else float(y_max)
    # never difference across a missing bin: a neighbour farther than 1.5 bin spacings
    # means an unresolved bin was dropped in between
    steps = np.diff(p.y)
    spacing = p.spacing if p.spacing else (float(np.min(steps)) if steps.size else None)
    max_gap = None if spacing is None else 1.5 * spacing
    ym, rate, cov_g = shear_rate(p.y, p.v, v_err, max_gap=max_gap)
    gapped = ~np.isfinite(rate)
    if gapped.any():
        warnings.append(f"scaling fit: no shear rate at y = {np.round(ym[gapped], 3).tolist()} "
                        "(a neighbouring bin is missing; the derivative would span the gap)")
    sense = 1.0 if np.mean(p.v[: max(2, p.n // 4)]) > 0 else -1.0  # rotation sense
    dv, sd = p.dv[1:-1], dv_err[1:-1]
    sg = np.sqrt(np.diag(cov_g))
    arate = np.abs(rate)
    if two_region is not None:
        # select on the fitted (noise-free) values: selecting on the observed ones keeps
        # the bins whose noise happened to be upward and biases alpha
        sel_rate = np.abs(two_region.U * two_region.model().shear_rate(ym))
        sel_dv = two_region.fluctuation_profile(ym)
        basis = "fitted two-region values"
    else:
        sel_rate, sel_dv = arate, dv
        basis = "observed values (no two-region fit given; biased toward upward noise)"
    with np.errstate(divide="ignore", invalid="ignore"):
        resolved = ((sel_rate >= min_snr * sg) & (sel_dv >= min_snr * sd) & (rate * sense < 0)
                    & (dv > 0) & ~gapped)
    in_range = (p.y[:-2] >= y_min) & (ym <= y_max)
    used = resolved & in_range
    n_used = int(used.sum())
    if n_used < 3:
        msg = (f"scaling fit: only {n_used} bin(s) in y in [{y_min:g}, {y_max:g}] with both "
               f"|dV/dy| and {FLUCTUATIONS[p.fluctuation]} resolved (value >= {min_snr:g} "
               "standard errors, |V| falling off); need at least 3")
        raise InputDataError(msg)
    x = np.log(arate[used])
    yv = np.log(dv[used])
    Cx = cov_g[np.ix_(used, used)] / np.outer(arate[used], arate[used])
    Cy = np.diag((sd[used] / dv[used]) ** 2)

    def whitened(theta):
        c, a = theta
        L = np.linalg.cholesky(Cy + a * a * Cx)
        return np.linalg.solve(L, yv - c - a * x)

    with _warnings.catch_warnings():  # an ill-conditioned start is reported below
        _warnings.simplefilter("ignore", np.exceptions.RankWarning)
        a0, c0 = np.polyfit(x, yv, 1)
    res = optimize.least_squares(whitened, [c0, a0], method="lm")
    r = whitened(res.x)
    chi2 = float(r @ r)
    dof = n_used - 2
    J = _jacobian(whitened, res.x, np.full(2, -np.inf), np.full(2, np.inf))
    cov, undetermined = _covariance(J, ["log_prefactor", "alpha"])
    if undetermined:
        warnings.append(_undetermined_warning(undetermined, "scaling fit"))
    # Birge scaling only when the scatter is significantly larger than the errors: with
    # a handful of points chi2/dof > 1 by chance alone would inflate the errors
    p_value = float(stats.chi2.sf(chi2, dof)) if dof > 0 else float("nan")
    scaled = dof > 0 and p_value < 0.05
    if scaled:
        cov = cov * chi2 / dof
    if scaled:
        warnings.append(f"scaling fit chi2/dof = {chi2 / dof:.3g} over {n_used} points "
                        f"(p = {p_value:.2g} < 0.05): the power law does not describe the "
                        "points within their errors; alpha's error is scaled by sqrt(chi2/dof) "
                        f"= {math.sqrt(chi2 / dof):.3g}")
    c, alpha = (float(t) for t in res.x)
    s_c, s_a = (float(s) for s in np.sqrt(np.clip(np.diag(cov), 0, None)))
    success = bool(res.success) and alpha > 0 and not undetermined
    message = "converged" if success else (
        f"{', '.join(undetermined)} not determined by the data" if undetermined else
        f"alpha = {alpha:.4g} <= 0: no power law" if res.success else f"optimizer: {res.message}")
    beta = 0.5 * (1.0 / alpha + 1.0) if alpha != 0 else float("nan")
    stderr = {"alpha": s_a, "beta": s_a / (2 * alpha * alpha) if alpha != 0 else float("nan"),
              "log_prefactor": s_c}
    yu = ym[used]
    return ScalingFit(
        alpha=alpha, beta=beta, log_prefactor=c, stderr=stderr,
        fit_range=(float(yu.min()), float(yu.max())), n_points=n_used, chi2=chi2, dof=dof,
        chi2_dof=chi2 / dof if dof > 0 else float("nan"), p_value=p_value, scaled=scaled,
        y=ym, rate=arate, rate_err=sg, dv=dv, dv_err=sd, used=used, success=success,
        message=message,
        method="effective-variance weighted least squares in log-log, full covariance of "
               f"the central-difference shear rates; resolved bins chosen on {basis}",
        warnings=warnings)


def fit_document(fit: TwoRegionFit, scaling: ScalingFit | None, *,
                 scaling_error: str | None = None, source: str | None = None) -> dict[str, Any]:
    """The content of ``fit.json``: the two-region fit, the scaling fit and all warnings.

    ``scaling`` is ``None`` when the scaling fit was impossible; ``scaling_error``
    then says why.
    """
    doc = fit.as_dict()
    warnings = list(fit.warnings)
    if scaling is not None:
        doc["scaling"] = scaling.as_dict()
        warnings += [w for w in scaling.warnings if w not in warnings]
    else:
        doc["scaling"] = {"success": False, "message": scaling_error or "not run"}
        warnings.append(f"scaling fit not possible: {scaling_error}")
    doc["warnings"] = warnings
    if source is not None:
        doc["profiles"] = source
    return doc
