r"""Fit the full continuum model (closure coefficients) to measured profiles and stresses.

The normalised profiles of the exact model depend on the closure only through
``delta``, ``ell/delta``, ``beta`` and ``eta1/eta0``, and on the wall speed
through ``U/c`` with ``c = (P/(m rho0))**0.5``: the loss coefficient ``eps0``
cancels from ``tau = rho0 d^3 mu^2/eps0 = kappa x0/Psi(x0)``.  Because the model's
temperature is ``T = m deltaV^2``, the measured fluctuations and the measured
mean velocity share one unknown speed unit ``c`` (in the measurement's units, e.g.
d/frame): fitting both with one scale ``c`` measures it, and with it the
pressure ``P = m rho0 c^2``.  A measured friction ``sigma/P`` adds the product
``eps0 eta0`` (``eta0`` is fixed to 1; only ``eps0 eta0`` is identifiable).

Parameters are fitted in transformed coordinates (``ln delta``,
``ln(ell/delta - 1)``, ``ln(beta - 1)``, ``ln(eta1/eta0)``, ``ln(U/c)``,
``ln c``, optionally ``ln eps0`` and a free fluctuation amplitude ``ln A``) by
weighted least squares on :func:`granshear.model.solve_cell`; the covariance
comes from the Jacobian at the optimum.  Which parameters the data constrain is
read from the singular values of the weighted Jacobian: a parameter is
*constrained* when its relative standard error is below ``0.5``; the
singular-value spectrum and the weakest direction are reported too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from .errors import ConvergenceError, InvalidParameterError
from .model import Closure, solve_cell

__all__ = ["ClosureFit", "fit_closure"]

_NAMES = ("delta", "ell_over_delta", "beta", "eta1", "U_over_c", "c")


@dataclass
class ClosureFit:
    """Result of :func:`fit_closure`.

    Attributes
    ----------
    values, stderr : dict
        Best-fit value and standard error of each parameter (natural units:
        ``delta``, ``ell`` in d; ``c`` in the profiles' speed unit).
    constrained : dict of bool
        ``stderr/value < 0.5`` (for ``ell`` the excess ``ell/delta - 1``).
    covariance : ndarray
        Of the transformed parameters (order ``names``).
    names : list of str
    singular_values : ndarray
        Of the weighted Jacobian, largest first; ``weakest`` is the right
        singular vector of the smallest.
    chi2_dof : float
    closure : Closure
        The best-fit closure (``eta0 = 1``).
    success : bool
    message : str
    """

    values: dict
    stderr: dict
    constrained: dict
    covariance: np.ndarray
    names: list
    singular_values: np.ndarray
    weakest: dict
    chi2_dof: float
    closure: Closure
    residuals: np.ndarray
    success: bool
    message: str
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"values": self.values, "stderr": self.stderr, "constrained": self.constrained,
                "names": self.names, "covariance": self.covariance.tolist(),
                "singular_values": self.singular_values.tolist(), "weakest": self.weakest,
                "chi2_dof": self.chi2_dof, "closure": self.closure.as_dict(),
                "success": self.success, "message": self.message, **self.extra}


def _arrays(profiles: pd.DataFrame, fluctuation: str, height: float):
    """The bins to fit, chosen by :func:`granshear.fit.prepare_profiles`: the same rule as
    ``granshear fit`` (NaN bins and the glued layer at the moving wall dropped)."""
    from .fit import prepare_profiles

    p = prepare_profiles(profiles, height=height, fluctuation=fluctuation, min_bins=8)
    warnings = list(p.warnings)
    y, v, dv = p.y, p.v, p.dv
    ve, de = p.v_err, p.dv_err
    if ve is None or de is None:
        warnings.append("profiles have no standard errors: using 2% of each profile's maximum "
                        "as a uniform error and rescaling the covariance by chi2/dof")
    ve = ve if ve is not None else np.full(y.shape, 0.02 * np.abs(v).max())
    de = de if de is not None else np.full(y.shape, 0.02 * np.abs(dv).max())
    return y, v, dv, ve, de, warnings, p.v_err is None or p.dv_err is None



class _Problem:
    """The weighted residuals of one fit as a function of the transformed parameters."""

    def __init__(self, y, v, dv, ve, de, *, friction, start, inner_radius, height,
                 free_amplitude):
        self.y, self.v, self.dv, self.ve, self.de = y, v, dv, ve, de
        self.friction, self.c0 = friction, start
        self.inner_radius, self.height = inner_radius, height
        self.names = list(_NAMES) + (["eps0"] if friction is not None else []) + (
            ["amplitude"] if free_amplitude else [])
        self.cache: dict = {}
        self.failures: list[str] = []

    def unpack(self, p):
        d = dict(zip(self.names, p))
        delta = math.exp(d["delta"])
        vals = {"delta": delta, "ell": delta * (1 + math.exp(d["ell_over_delta"])),
                "beta": 1 + math.exp(d["beta"]), "eta1": math.exp(d["eta1"]),
                "U_over_c": math.exp(d["U_over_c"]), "c": math.exp(d["c"])}
        vals["eps0"] = math.exp(d["eps0"]) if "eps0" in d else self.c0.eps0
        vals["amplitude"] = math.exp(d["amplitude"]) if "amplitude" in d else 1.0
        return vals

    def closure_of(self, vals):
        c0 = self.c0
        lambda0 = vals["delta"] ** 2 * vals["eps0"] * c0.rho0d3 / 2
        return c0.with_(eta0=1.0, eta1=vals["eta1"], beta=vals["beta"], lambda0=lambda0,
                        eps0=vals["eps0"], ell=vals["ell"])

    def model(self, p, n=None):
        key = (tuple(np.round(p, 14)), n)
        if key in self.cache:
            return self.cache[key]
        try:
            vals = self.unpack(p)
            cl = self.closure_of(vals)
            r = solve_cell(cl, vals["U_over_c"], self.height, inner_radius=self.inner_radius,
                           scan=False, n=n)
        except (ConvergenceError, InvalidParameterError, OverflowError, FloatingPointError) as exc:
            # one trial point the inner solver cannot do (an optimizer excursion to an
            # extreme closure) is a bad point, not the end of the fit
            self.failures.append(f"{type(exc).__name__}: {exc}")
            r = None
        if r is None or not r.success:
            if r is not None:
                self.failures.append(r.message)
            self.cache[key] = None
            return None
        y = self.y
        self.cache[key] = (r.sample(y, "velocity"), r.sample(y, "fluctuation"), r.friction)
        return self.cache[key]

    def resid(self, p, n=None):
        out = self.model(p, n)
        n_extra = 1 if self.friction is not None else 0
        if out is None:
            return np.full(2 * len(self.y) + n_extra, 1e3)
        V, s, mu = out
        vals = self.unpack(p)
        rv = (vals["c"] * V - self.v) / self.ve
        rd = (vals["c"] * vals["amplitude"] * s - self.dv) / self.de
        res = [rv, rd]
        if self.friction is not None:
            res.append(np.array([(mu - self.friction[0]) / self.friction[1]]))
        return np.concatenate(res)

    def start_point(self, U_over_c):
        c0 = self.c0
        c_guess = max(abs(self.v).max(), 1e-12) / U_over_c
        p0 = [math.log(c0.delta), math.log(c0.ell / c0.delta - 1), math.log(c0.beta - 1),
              math.log(c0.eta1 / c0.eta0), math.log(U_over_c), math.log(c_guess)]
        if self.friction is not None:
            p0.append(math.log(c0.eps0))
        if "amplitude" in self.names:
            p0.append(0.0)
        return p0


def fit_closure(profiles: pd.DataFrame, *, height: float, fluctuation: str = "perp",
                friction: tuple[float, float] | None = None, inner_radius: float | None = None,
                free_amplitude: bool = False, start: Closure | None = None,
                U_over_c: float = 0.5) -> ClosureFit:
    """Fit closure coefficients of the exact finite-cell model to measured profiles.

    Parameters
    ----------
    profiles : DataFrame
        Columns ``y`` (d from the moving wall), ``v``, ``dv_perp`` / ``dv_par`` and
        optionally ``v_err``, ``dv_*_err`` (any common speed unit).
    height : float
        Gap in grain diameters.
    fluctuation : {"perp", "par"}
    friction : (value, stderr), optional
        Measured ``sigma/P`` at the moving wall; frees ``eps0`` (with ``eta0 = 1``).
    inner_radius : float, optional
        Annular cell (radius in d).
    free_amplitude : bool
        Give the fluctuations their own scale (anisotropy of ``deltaV``) instead of
        the model's ``deltaV = c s``.
    start : Closure, optional
        Starting coefficients (default ``Closure()``).
    U_over_c : float
        Starting wall speed in model units.
    """
    height = float(height)
    if not height > 0:
        raise InvalidParameterError(f"height must be > 0 (gap in d), got {height!r}")
    if friction is not None:
        try:
            mu, mu_err = (float(f) for f in friction)
        except (TypeError, ValueError):
            raise InvalidParameterError(
                f"friction must be (value, stderr) numbers, got {friction!r}") from None
        if not (math.isfinite(mu) and mu > 0 and math.isfinite(mu_err) and mu_err > 0):
            raise InvalidParameterError(
                f"friction (--friction MU ERR) must be a measured sigma/P > 0 and its standard "
                f"error > 0, both finite, got {friction!r}")
        friction = (mu, mu_err)
    y, v, dv, ve, de, warnings, no_errors = _arrays(profiles, fluctuation, height)
    prob = _Problem(y, v, dv, ve, de, friction=friction, start=start or Closure(),
                    inner_radius=inner_radius, height=height, free_amplitude=free_amplitude)
    names, unpack, closure_of, model, resid = (prob.names, prob.unpack, prob.closure_of,
                                               prob.model, prob.resid)
    failures, cache = prob.failures, prob.cache
    p0 = prob.start_point(U_over_c)
    sol = least_squares(resid, np.array(p0), method="trf", x_scale="jac", diff_step=1e-5,
                        max_nfev=400)
    if model(sol.x) is None:
        raise ConvergenceError("fit_closure: the model has no steady state at the optimum")
    J = sol.jac
    dof = max(1, len(sol.fun) - len(names))
    chi2_dof = float(sol.fun @ sol.fun / dof)
    U_, S, Vt = np.linalg.svd(J, full_matrices=False)
    cov = Vt.T @ np.diag(1.0 / np.maximum(S, S[0] * 1e-14) ** 2) @ Vt
    if no_errors:  # the assumed 2 % errors set no scale: the scatter does
        cov = cov * chi2_dof
    sd_t = np.sqrt(np.diag(cov))
    vals = unpack(sol.x)
    # back to natural units (delta method on the transforms)
    d = dict(zip(names, sol.x))
    sd = dict(zip(names, sd_t))
    stderr = {"delta": vals["delta"] * sd["delta"],
              "ell": vals["delta"] * math.exp(d["ell_over_delta"]) * sd["ell_over_delta"],
              "beta": (vals["beta"] - 1) * sd["beta"], "eta1": vals["eta1"] * sd["eta1"],
              "U_over_c": vals["U_over_c"] * sd["U_over_c"], "c": vals["c"] * sd["c"]}
    if "eps0" in d:
        stderr["eps0"] = vals["eps0"] * sd["eps0"]
    if "amplitude" in d:
        stderr["amplitude"] = vals["amplitude"] * sd["amplitude"]
    values = {k: vals[k] for k in stderr}
    # relative errors of the transformed parameters = relative errors of the excess values
    constrained = {k: bool(sd[t] < 0.5) for k, t in (
        ("delta", "delta"), ("ell", "ell_over_delta"), ("beta", "beta"), ("eta1", "eta1"),
        ("U_over_c", "U_over_c"), ("c", "c"), ("eps0", "eps0"), ("amplitude", "amplitude"))
        if t in sd}
    weakest = dict(zip(names, Vt[-1].tolist()))
    cl = closure_of(vals)
    msg = sol.message
    extra = {"warnings": warnings, "pressure_note":
             "P = m rho0 c^2 with c in the profiles' speed unit (per grain mass and d^3)",
             "n_bins": int(len(y)), "nfev": int(sol.nfev),
             "failed_inner_solves": len(failures),
             "first_failure": failures[0] if failures else None}
    if failures:
        warnings.append(f"{len(failures)} of {len(cache)} trial closures had no steady state or "
                        f"the inner solve failed (treated as bad points); first: {failures[0]}")
    return ClosureFit(values=values, stderr=stderr, constrained=constrained, covariance=cov,
                      names=names, singular_values=S, weakest=weakest, chi2_dof=chi2_dof,
                      closure=cl, residuals=sol.fun, success=bool(sol.success), message=msg,
                      extra=extra)
