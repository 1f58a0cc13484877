r"""The camera's finite exposure: steps between exposure-averaged positions, and their inversion.

A camera integrates over its exposure ``t_e``, so a located position is (to first
order in the spot's shape) the grain's position averaged over a window ``t_e``
about the frame's time.  For a fluctuating position whose displacement over a
time ``t`` has variance ``m(t)`` (stationary increments, ``m`` even), the
displacement between two such averages ``Delta`` apart has the variance

.. math:: M(\Delta) = \frac{1}{t_e}\int_{-t_e}^{t_e}\Bigl(1 - \frac{|u|}{t_e}\Bigr)
          \bigl[m(\Delta + u) - m(u)\bigr]\,du

(the two windows' offsets differ by ``u``, distributed as the triangle of two
uniform windows; "motion blur" in single-particle tracking, Savin & Doyle 2005).
Checks: ``t_e -> 0`` gives ``M = m``; ballistic ``m = v^2 t^2`` gives ``M = v^2
Delta^2`` (unchanged, at any ``Delta``); diffusive ``m = 2 D t`` gives ``M = 2 D
(Delta - t_e/3)`` for ``Delta >= t_e``.  The mean displacement of a steady flow is
unchanged (the average of ``V t`` over a symmetric window is ``V t``).  The
chord-step fluctuation the profiles report is ``sqrt(M(Delta)) / Delta`` (after the
noise correction, which acts on the located positions and so *after* the average),
so a camera with an exposure reports the fluctuation of averaged positions, shorter
than the instantaneous one wherever ``m`` is not ballistic over ``t_e``.

*The inversion.*  ``M`` is measured at the lags ``Delta_k = k Delta`` (the profiles
at strides ``k = 1, 2, ...`` of one track table); ``m`` is wanted there.  ``M`` also
depends on ``m`` *below* the first lag (the term ``m(u)``, ``|u| < t_e``), which no
lag measures, so the inversion needs a model there; between lags ``m`` is
interpolated as a power law (straight in log-log) and beyond the last lag extended
with the last segment's exponent.  Below the first lag (``model``):

``"exponential"`` (default)
    an exponentially decorrelating velocity (Ornstein-Uhlenbeck, as
    :mod:`granshear.measure.interval`'s model of the same name):
    ``m(t) proportional to t/tau - 1 + exp(-t/tau)``, ballistic at ``t << tau`` and
    diffusive beyond, ``tau`` from ``m(Delta_2)/m(Delta_1)``; a ratio at or below the
    diffusive ``Delta_2/Delta_1`` (sub-diffusive, caged) takes its ``tau -> 0``
    limit (linear from the origin), at or above the ballistic ``(Delta_2/Delta_1)^2``
    its ``tau -> infinity`` limit (ballistic).  Chosen as the default before any
    measurement because a grain with a finite velocity is ballistic at the shortest
    times, which a power law through the first two lags is not.
``"power"``
    ``m(t) = m(Delta_1) (t/Delta_1)^a`` with ``a`` the exponent between the first two
    lags (clipped to [0, 2]): the local power law.  With ``a < 2`` it puts more
    displacement below the first lag than a ballistic start through the same lags, so
    it corrects more (on DEM grains filmed with an ideal half-frame box it over-corrected
    by 1-4 % where the default was within 0.8 %: docs/validation.md Sec. 10 (r)).

The two differ only in that unmeasured part; their difference is the model's
systematic error, which :func:`correct_profiles_for_exposure` reports beside the
statistical one.  The equation is solved by fixed-point iteration
``m_k <- m_k M_k / F[m]_k`` (``F`` the blur above applied to the model through the
current ``m_k``; three steps, exact if ``F`` were a scaling), then by a
Powell hybrid root finder on ``log m`` (the fixed point alone crawls near the
exponential model's diffusive limit).

*A rolling shutter* (rows read at different times, ``t_row = t + (row/H - 1/2) T_r``)
is not an average: each row's grains are filmed at a shifted time.  A grain at
image speed ``(v_x, v_y)`` px/frame steps over ``Delta (1 + kappa v_y)`` instead of
``Delta`` (``kappa = T_r / (H Delta)``, per px/frame), so every velocity is scaled by
``1 + kappa v_y``.  Over an annulus filmed whole, ``v_y`` of the mean flow changes
sign with the side of the cell and the first-order bias of the mean velocity cancels
in each bin (a window on one side keeps it: ``kappa V`` there); the fluctuations gain
only the second-order spread of the scale factor across a bin's azimuths,
``(kappa V)^2 V^2 / 2`` in ``dv_par^2``.  Nothing here corrects it (docs/validation.md
Sec. 10 (r) gives its size on a rolling-shutter camera).

Public API
----------
blurred_msd
    ``M(Delta)`` from a callable ``m`` (the forward map; exact limits in the tests).
msd_model
    ``m(t)`` through measured lags: the model the inversion uses.
invert_blurred_msd
    ``m`` at the lags from ``M`` there -> :class:`ExposureInversion`.
correct_profiles_for_exposure
    Per-bin corrected fluctuations from ``{stride: ProfilesResult}``.
exposure_profiles
    Tracks -> the profiles at strides 1..K and the corrected table.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ..errors import ConvergenceError, InputDataError, InvalidParameterError

__all__ = ["MODELS", "ExposureInversion", "blurred_msd", "check_exposure",
           "correct_profiles_for_exposure", "exposure_profiles", "invert_blurred_msd",
           "msd_model"]

log = logging.getLogger(__name__)

#: the models of ``m`` below the first lag
MODELS = ("exponential", "power")
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)


def check_exposure(exposure, name="exposure"):
    """``exposure`` (frame intervals) as a float in [0, 1], or a one-line error."""
    try:
        e = float(exposure)
    except (TypeError, ValueError):
        e = math.nan
    if not (math.isfinite(e) and 0.0 <= e <= 1.0):
        msg = (f"{name} must be between 0 and 1 frame interval (a camera cannot expose "
               f"longer than it has between frames), got {exposure!r}; give it as the "
               "exposure time over the frame interval")
        raise InvalidParameterError(msg)
    return e


def blurred_msd(msd, delta, exposure):
    r"""Displacement variance between exposure-averaged positions.

    Parameters
    ----------
    msd : callable
        ``m(t)`` for ``t >= 0`` (array in, array out): the variance of the true
        displacement over ``t`` (any unit of length squared; time in the unit of
        ``delta``).
    delta : float or array_like
        Lags between the frames (> 0), the time unit of ``msd``.
    exposure : float
        Exposure ``t_e`` (>= 0), the same time unit; a box window centred on each
        frame's time.

    Returns
    -------
    numpy.ndarray
        ``M(delta)`` (the shape of ``delta``), computed by Gauss-Legendre quadrature
        on panels split where ``|delta + u|`` or ``|u|`` has a kink.
    """
    d = np.atleast_1d(np.asarray(delta, dtype=float))
    te = float(exposure)
    if te == 0.0:
        return np.asarray(msd(np.abs(d)), dtype=float).reshape(np.shape(delta))
    out = np.empty(d.shape)
    for i, di in enumerate(d):
        cuts = np.unique(np.clip([-te, 0.0, -di, te], -te, te))
        u = []
        wts = []
        for a, b in itertools.pairwise(cuts):
            # two panels per piece: the integrand's power laws are steep near their kinks
            for lo, hi in ((a, 0.5 * (a + b)), (0.5 * (a + b), b)):
                h = 0.5 * (hi - lo)
                u.append(lo + h * (_GL_X + 1))
                wts.append(h * _GL_W)
        u = np.concatenate(u)
        wts = np.concatenate(wts) * (1 - np.abs(u) / te) / te
        f = np.asarray(msd(np.abs(di + u)), dtype=float) - np.asarray(msd(np.abs(u)), float)
        out[i] = float(wts @ f)
    return out.reshape(np.shape(delta))


def _ou_shape(u):
    """u - 1 + e^-u with its series at small u (the OU displacement variance / (2 T tau^2))."""
    u = np.asarray(u, dtype=float)
    small = u < 1e-3
    us = np.where(small, 1.0, u)
    return np.where(small, u * u / 2 - u ** 3 / 6 + u ** 4 / 24, us - 1 + np.exp(-us))


def _ou_rate(q, rho):
    """``Delta_1/tau`` of the OU model whose ratio m(q Delta_1)/m(Delta_1) is ``rho``
    (``q < rho < q^2``; inf or 0 within 1e-6 of the diffusive or ballistic limit)."""
    from scipy.optimize import brentq

    def g(lu):
        u = math.exp(lu)
        return math.log(float(_ou_shape(q * u) / _ou_shape(u))) - math.log(rho)

    lo, hi = math.log(1e-6), math.log(1e6)
    if g(hi) >= 0:        # within 1e-6 of the diffusive ratio: its limit
        return math.inf
    if g(lo) <= 0:        # of the ballistic one
        return 0.0
    return math.exp(brentq(g, lo, hi, xtol=1e-12))


def msd_model(lags, msd, *, model="exponential"):
    """``m(t)`` through the values ``msd`` at ``lags``: the inversion's model.

    Parameters
    ----------
    lags : array_like
        Increasing lags ``t_1 < ... < t_K`` (> 0), K >= 2.
    msd : array_like
        ``m`` at the lags (> 0).
    model : {"exponential", "power"}
        Below ``t_1`` (see the module docstring).

    Returns
    -------
    callable
        ``m(t)`` for ``t >= 0``; its attribute ``info`` says what the short-time model
        became (``tau`` over ``t_1`` or the exponent, and whether a limit was taken).
    """
    t = np.asarray(lags, dtype=float)
    m = np.asarray(msd, dtype=float)
    if model not in MODELS:
        msg = f"model must be one of {MODELS}, got {model!r}"
        raise InvalidParameterError(msg)
    if t.ndim != 1 or t.size < 2 or t.shape != m.shape or not np.all(np.diff(t) > 0) \
            or not t[0] > 0:
        msg = "lags must be >= 2 increasing positive times, one msd value each"
        raise InvalidParameterError(msg)
    if not np.all(np.isfinite(m) & (m > 0)):
        msg = f"msd must be positive and finite at every lag, got {m.tolist()}"
        raise InputDataError(msg)
    lt, lm = np.log(t), np.log(m)
    a = np.diff(lm) / np.diff(lt)          # segment exponents
    q, rho = t[1] / t[0], m[1] / m[0]
    info = {"model": model}
    if model == "power":
        a0 = float(np.clip(a[0], 0.0, 2.0))
        info.update(exponent=a0, clipped=bool(a0 != a[0]))

        def short(s):
            return m[0] * (s / t[0]) ** a0
    else:
        r = _ou_rate(q, rho) if q < rho < q * q else (math.inf if rho <= q else 0.0)
        if r == math.inf:
            info.update(tau_over_t1=0.0, limit="diffusive (tau -> 0)")

            def short(s):
                return m[0] * s / t[0]
        elif r == 0.0:
            info.update(tau_over_t1=math.inf, limit="ballistic (tau -> infinity)")

            def short(s):
                return m[0] * (s / t[0]) ** 2
        else:                               # r = t_1 / tau
            info.update(tau_over_t1=1.0 / r, limit=None)
            norm = float(_ou_shape(r))

            def short(s):
                return m[0] * _ou_shape(r * s / t[0]) / norm

    def m_of(s):
        s = np.asarray(s, dtype=float)
        out = np.empty(s.shape)
        lo = s < t[0]
        out[lo] = short(s[lo])
        hi = ~lo
        if hi.any():
            sh = s[hi]
            j = np.clip(np.searchsorted(t, sh, side="right") - 1, 0, t.size - 2)
            out[hi] = np.exp(lm[j] + a[j] * (np.log(sh) - lt[j]))
        return out

    m_of.info = info
    return m_of


@dataclass
class ExposureInversion:
    """The true displacement variance at the lags, from the exposure-averaged one.

    Attributes
    ----------
    lags : numpy.ndarray
        The lags (time unit of the input).
    msd : numpy.ndarray
        ``m`` at the lags (the instantaneous positions' displacement variance).
    blurred : numpy.ndarray
        The measured ``M``.
    factor : numpy.ndarray
        ``sqrt(m / M)``: what multiplies a fluctuation measured at each lag.
    success : bool
    iterations : int
    residual : float
        Largest relative misfit ``|F[m] / M - 1|`` at the end.
    message : str
    model_info : dict
        What the short-time model became (``msd_model``'s ``info``).
    """

    lags: np.ndarray
    msd: np.ndarray
    blurred: np.ndarray
    factor: np.ndarray
    success: bool
    iterations: int
    residual: float
    message: str
    model_info: dict = field(default_factory=dict)


def invert_blurred_msd(lags, blurred, exposure, *, model="exponential", tol=1e-10,
                       max_iter=200) -> ExposureInversion:
    r"""Solve ``M = F[m]`` for ``m`` at the lags (:func:`blurred_msd` through :func:`msd_model`).

    Parameters
    ----------
    lags : array_like
        Increasing lags (>= 2), e.g. ``1, 2, 3`` frame intervals.
    blurred : array_like
        The measured displacement variance ``M`` at the lags (> 0; any unit).
    exposure : float
        ``t_e`` in the unit of ``lags``, ``0 <= t_e <= lags[0]``.
    model : {"exponential", "power"}
        ``m`` below the first lag.
    tol : float
        Relative change of ``m`` at which the solver stops.
    max_iter : int
        Evaluations of the forward map allowed to the solver.

    Returns
    -------
    ExposureInversion

    Raises
    ------
    ConvergenceError
        When ``max_iter`` iterations leave a relative change above ``tol``.
    """
    t = np.asarray(lags, dtype=float)
    M = np.asarray(blurred, dtype=float)
    te = float(exposure)
    if not (math.isfinite(te) and 0 <= te <= t[0]):
        msg = (f"exposure must lie between 0 and the first lag {t[0]:g} (one frame "
               f"interval), got {exposure!r}")
        raise InvalidParameterError(msg)
    msd_model(t, M, model=model)         # validates lags, values and the model
    from scipy.optimize import root

    logM = np.log(M)

    def g(x):
        return np.log(blurred_msd(msd_model(t, np.exp(x), model=model), t, te)) - logM

    # a few multiplicative fixed-point steps (F is nearly a scaling), then Newton-like
    # steps: near the exponential model's diffusive limit the fixed point crawls
    x = logM.copy()
    for _ in range(3):
        x = x - g(x)
    sol = root(g, x, method="hybr", options={"xtol": tol, "maxfev": int(max_iter)})
    m = np.exp(sol.x)
    f = msd_model(t, m, model=model)
    resid = float(np.max(np.abs(blurred_msd(f, t, te) / M - 1)))
    it = int(sol.nfev) + 3
    if not sol.success or not resid < 1e-6:
        msg = (f"the exposure inversion did not converge ({sol.message.strip()}; relative "
               f"misfit {resid:.2g}); the measured variances {M.tolist()} may not come from "
               "a displacement variance (not increasing with the lag?)")
        raise ConvergenceError(msg)
    return ExposureInversion(lags=t, msd=m, blurred=M, factor=np.sqrt(m / M), success=True,
                             iterations=it, residual=resid,
                             message=f"converged in {it} evaluations", model_info=f.info)


def _corrected(dv, exposure, ks, model):
    """Corrected fluctuations at every stride from measured ``dv`` at strides ``ks``
    (one bin, one component), or NaN where the inversion is not possible."""
    M = (np.asarray(dv) * ks) ** 2
    if not np.all(np.isfinite(M) & (M > 0)):
        return np.full(len(ks), np.nan), None
    try:
        inv = invert_blurred_msd(ks, M, exposure, model=model)
    except (ConvergenceError, InputDataError):
        return np.full(len(ks), np.nan), None
    return np.sqrt(inv.msd) / ks, inv


def correct_profiles_for_exposure(results: dict, *, exposure: float, model="exponential",
                                  min_n: int = 100) -> pd.DataFrame:
    """Per-bin fluctuations corrected for the exposure, from profiles at strides 1..K.

    Parameters
    ----------
    results : dict
        ``{stride: ProfilesResult}`` (:func:`granshear.measure.interval.profiles_at_strides`),
        strides ``1, 2, ..., K`` (K >= 2) of one track table, velocities in one unit.
    exposure : float
        Exposure over the stride-1 frame interval, in [0, 1].
    model : {"exponential", "power"}
        ``m`` below the first lag (module docstring).
    min_n : int
        Bins with fewer steps at any stride are left out.

    Returns
    -------
    DataFrame
        ``y`` and, per component ``c`` in ``par``, ``perp`` and stride ``k``:
        ``dv_<c>_s<k>`` (measured), ``dv_<c>_s<k>_exp`` (corrected), its statistical
        error ``_err`` (the strides' bootstrap errors propagated as independent, an
        upper bound: the strides share steps) and ``_sys`` (the absolute difference
        between the other model's corrected value and this one's: the unmeasured
        short-time part), and ``factor_<c>_s<k>``
        (corrected / measured).  The last stride's correction leans on the
        extrapolation beyond the last lag; use strides below K.

    Raises
    ------
    InputDataError
        When no bin has ``min_n`` steps at every stride (a record too short for the
        correction), or the strides share no bin.
    """
    te = check_exposure(exposure)
    if model not in MODELS:
        msg = f"model must be one of {MODELS}, got {model!r}"
        raise InvalidParameterError(msg)
    ks = sorted(results)
    if len(ks) < 2 or ks != list(range(1, len(ks) + 1)):
        msg = (f"the exposure correction needs the profiles at strides 1, 2, ..., K (K >= 2) "
               f"of one track table, got strides {ks}")
        raise InvalidParameterError(msg)
    from .interval import _stride_bins

    other = MODELS[1 - MODELS.index(model)]
    bins, n_best = _stride_bins(results, ks, min_n=min_n)
    kk = np.asarray(ks, dtype=float)
    rows = []
    for y, series in bins:
        row = {"y": y}
        for c in ("par", "perp"):
            s, e = series[c]
            corr, inv = _corrected(s, te, kk, model)
            alt, _ = _corrected(s, te, kk, other)
            var = np.zeros(len(ks))
            for j in range(len(ks)):     # linear propagation, one stride's error at a time
                if not (np.isfinite(e[j]) and e[j] > 0):
                    var[:] = np.nan
                    break
                sp = s.copy()
                sp[j] += e[j]
                cp, _ = _corrected(sp, te, kk, model)
                var += (cp - corr) ** 2
            for i, k in enumerate(ks):
                row[f"dv_{c}_s{k}"] = s[i]
                row[f"dv_{c}_s{k}_err"] = e[i]
                row[f"dv_{c}_s{k}_exp"] = corr[i]
                row[f"dv_{c}_s{k}_exp_err"] = math.sqrt(var[i])
                row[f"dv_{c}_s{k}_exp_sys"] = abs(alt[i] - corr[i])
                row[f"factor_{c}_s{k}"] = corr[i] / s[i]
            if inv is not None and inv.model_info.get("tau_over_t1") is not None:
                row[f"tau_over_interval_{c}"] = inv.model_info["tau_over_t1"]
            if inv is not None and "exponent" in inv.model_info:
                row[f"exponent_{c}"] = inv.model_info["exponent"]
        rows.append(row)
    if not rows:
        msg = (f"no bin has {min_n} steps (min_n) at every stride 1-{ks[-1]} for the exposure "
               f"correction (the most at all strides: {n_best}); record more frames or "
               "grains, or use wider bins")
        raise InputDataError(msg)
    return pd.DataFrame(rows)


def stride_warning(message: str, stride: int) -> str:
    """A warning of the exposure correction's profiles at ``stride`` (> 1), naming it."""
    return (f"exposure correction, profiles at stride {int(stride)} (one frame in "
            f"{int(stride)}): {message}")


@contextlib.contextmanager
def _profile_warnings_held():
    """Keep the warnings :func:`~granshear.measure.profiles.compute_profiles` logs inside
    the block off the log (they stay in its result's ``metadata["warnings"]``)."""
    lg = logging.getLogger("granshear.measure.profiles")

    def hold(record: logging.LogRecord) -> bool:
        return record.levelno < logging.WARNING

    lg.addFilter(hold)
    try:
        yield
    finally:
        lg.removeFilter(hold)


def exposure_profiles(tracks, *, exposure, n_lags: int = 3, fps=None, model="exponential",
                      min_n: int = 100, **profile_options):
    """Tracks -> the profiles at strides ``1..n_lags`` and their exposure-corrected table.

    Parameters
    ----------
    tracks : DataFrame
        trackpy schema (px), one frame interval apart.
    exposure : float
        Exposure over the frame interval, in [0, 1] (convert seconds with the frame
        rate before: ``exposure_s * fps``).
    n_lags : int
        Strides measured (>= 2); the corrected values of strides below ``n_lags`` do
        not lean on the extrapolation beyond the last lag.
    fps : float, optional
        Frame rate (velocities in d/s), as for
        :func:`~granshear.measure.profiles.compute_profiles`.
    model, min_n
        As :func:`correct_profiles_for_exposure`.
    profile_options
        Passed to :func:`~granshear.measure.profiles.compute_profiles`.

    Returns
    -------
    results : dict
        ``{stride: ProfilesResult}``; stride 1 in the units of ``fps`` (d/frame without),
        the others at ``fps / stride`` (``1 / stride`` without: d per frame of ``tracks``).
        The warnings of strides above 1 are logged with their stride named
        (``stride_warning``; also in their ``metadata["warnings_named"]``).
    table : DataFrame
        :func:`correct_profiles_for_exposure`'s table.
    """
    from .interval import subsample_tracks
    from .profiles import compute_profiles

    te = check_exposure(exposure)
    if int(n_lags) < 2:
        msg = f"n_lags must be >= 2 (the inversion needs two lags at least), got {n_lags!r}"
        raise InvalidParameterError(msg)
    results = {}
    for k in range(1, int(n_lags) + 1):
        # stride 1 in the caller's units (d/frame without fps); the others at fps / k so
        # that every stride's velocities are per frame of ``tracks`` (as profiles_at_strides)
        fk = fps if k == 1 else (1.0 if fps is None else float(fps)) / k
        try:
            # the longer strides' warnings are said again below with their stride named:
            # as they were, they read as repeats of stride 1's with other numbers
            with contextlib.nullcontext() if k == 1 else _profile_warnings_held():
                results[k] = compute_profiles(subsample_tracks(tracks, k), fps=fk,
                                              **profile_options)
        except InputDataError as exc:
            if k == 1:
                raise
            msg = (f"the exposure correction's profiles at stride {k} (one frame in {k} of "
                   f"the tracks, lags 1-{int(n_lags)} needed): {exc}")
            raise InputDataError(msg) from None
        results[k].metadata["stride"] = k
        if k > 1:
            named = [stride_warning(w, k) for w in results[k].metadata.get("warnings", [])]
            results[k].metadata["warnings_named"] = named
            for w in named:
                log.warning(w)
    return results, correct_profiles_for_exposure(results, exposure=te, model=model,
                                                  min_n=min_n)
