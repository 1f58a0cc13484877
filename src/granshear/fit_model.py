r"""Fit the full continuum model (closure coefficients) to measured profiles and stresses.

The normalised profiles of the exact model depend on the closure only through
``delta``, ``ell/delta``, ``beta`` and ``eta1/eta0``, and on the wall speed
through ``U/c`` with ``c = (P/(m rho0))**0.5``: the loss coefficient ``eps0``
cancels from ``tau = rho0 d^3 mu^2/eps0 = kappa x0/Psi(x0)``.  Because the model's
temperature is ``T = m deltaV^2``, the measured fluctuations and the measured
mean velocity share one unknown speed unit ``c`` (in the measurement's units, e.g.
d/frame), fitted as one scale.  A measured friction ``sigma/P`` adds the product
``eps0 eta0`` (``eta0`` is fixed to 1; only ``eps0 eta0`` is identifiable).

One direction is not identifiable at all.  With ``eta0 = 1`` the viscosity enters
through ``psi(x) = x^(beta-1)/(eta1 + x^(beta-1))``, unchanged by ``x -> k^2 x``,
``eta1 -> k^(2 (beta-1)) eta1``; the heat balance is homogeneous in ``T``, so the
cell at ``(k^(2 (beta-1)) eta1, k U/c)`` has ``k`` times the velocity and fluctuation
profiles (in units of ``c``) and the same friction (measured: 1e-12).  Profiles in
measured units are therefore invariant under ``eta1 -> k^(2 (beta-1)) eta1``,
``U/c -> k U/c``, ``c -> c/k``: an exact symmetry, with or without a measured
friction or a free amplitude.  ``eta1``, ``U/c`` and ``c`` (hence the pressure
``P = m rho0 c^2``) are not measured; ``U = (U/c) c`` and
``eta1/(U/c)^(2 (beta-1))`` (``eta1`` with temperatures in units of ``m U^2``) are,
and are reported in ``extra["combinations"]``.  The optimizer ends anywhere along
this valley (starts ``1e-9`` apart: ``eta1`` from 3e-4 to 82, same chi2; from
``Closure()`` it can run to the range limit 1e6); the fit then moves its end point
along the symmetry to ``U/c`` = the start's ``U_over_c`` (chi2 checked unchanged), so
the reported ``eta1``, ``U_over_c`` and ``c`` are one reproducible point of the valley
(the optimizer's is kept in ``extra["optimizer_end"]``).

Parameters are fitted in transformed coordinates (``ln delta``,
``ln(ell/delta - 1)``, ``ln(beta - 1)``, ``ln(eta1/eta0)``, ``ln(U/c)``,
``ln c``, optionally ``ln eps0`` and a free fluctuation amplitude ``ln A``) by
weighted least squares on :func:`granshear.model.solve_cell`.

Errors.  The covariance is the inverse of ``J^T J`` with ``J`` the weighted Jacobian
at the optimum, computed anew (not the optimizer's forward differences, step 1e-5,
whose error, 3-7e-3 in spectral norm, is a thousand times the singular value of the
symmetry direction and leaked into every error: ``stderr(delta)`` 0.085-0.175 from
one start, now 0.0612 at each end point): central differences at steps 2.5e-3 and
1.25e-3 in the log coordinates, at the optimum's collocation order, combined by
Richardson extrapolation; ``|J(h/2) - J(h)|/3`` estimates the error (1.7e-4 at the
test cell; the model's rounding noise adds 1e-7).  Singular values below 10 times
that error are not resolved (the symmetry's is 1e-9, the next 1.4-3): the
covariance is the pseudo-inverse on the resolved directions, the unresolved ones are
reported (``extra["unconstrained_directions"]``, with a sentence each), and a
parameter with a share of them above the noise of the subspace (Wedin: 10 x error /
smallest kept singular value) gets ``stderr = inf`` (JSON null) and is not
*constrained*.  For the others (``delta``, ``ell``, ``beta``, ``eps0``, ``A``) the
truncation is exactly the profile over the symmetry; :meth:`ClosureFit.profile`
gives the profile likelihood of one of them (all others refitted, ``delta chi2 =
1``), the reference the linearized errors are checked against (test cell: delta
+-0.062 against 0.061, ell -0.32/+0.37 against 0.40, beta -0.057/+0.085 against
0.064).  A parameter is *constrained* when its relative standard error (of the
excess ``ell/delta - 1``, ``beta - 1``) is below ``0.5`` and it does not move along
an unresolved direction.

Goodness of fit.  With the table's errors, a chi2 p-value below 0.05 scales the
covariance by ``chi2/dof`` (Birge ratio, as :func:`granshear.fit.fit_two_region`) and a
warning gives ``chi2/dof``, ``p`` and the largest residual (``extra["p_value"]``,
``extra["errors_scaled_by_chi2"]``): on the tutorial's profiles of the synthetic movie
(two-region shapes with a fluctuation amplitude not tied to the velocity by the exact
model's energy balance) the fit gives chi2/dof = 664 from two different starts, a model
that does not describe those profiles rather than a measurement of its closure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from .errors import ConvergenceError, InvalidParameterError
from .model import Closure, solve_cell
from .model.cell import _default_order
from .model.closure import COEFFICIENT_RANGES

__all__ = ["PROFILED", "ClosureFit", "fit_closure"]

_NAMES = ("delta", "ell_over_delta", "beta", "eta1", "U_over_c", "c")
#: a measured wall friction sigma/P above this is a unit or typing error (1e300 ran the
#: whole fit on an overflowing chi2 and ended unconverged at its start); its standard error
#: below this share of it would make its residual overflow the same way
_MAX_FRICTION = 10.0
_MIN_FRICTION_ERROR = 1e-6


@dataclass
class ClosureFit:
    """Result of :func:`fit_closure`.

    Attributes
    ----------
    values, stderr : dict
        Best-fit value and standard error of each parameter (natural units:
        ``delta``, ``ell`` in d; ``c`` in the profiles' speed unit).  ``stderr`` is
        ``inf`` for a parameter that moves along an unresolved direction (``eta1``,
        ``U_over_c``, ``c``: the exact symmetry of the module docstring; their values
        are the point of the valley at ``U/c`` = the start's ``U_over_c``).
    constrained : dict of bool
        ``stderr/value < 0.5`` (for ``ell`` the excess ``ell/delta - 1``) and a finite
        ``stderr``.
    covariance : ndarray
        Of the transformed parameters (order ``names``): the pseudo-inverse of
        ``J^T J`` on the resolved directions.
    names : list of str
    singular_values : ndarray
        Of the weighted (Richardson) Jacobian, largest first; ``weakest`` is the
        right singular vector of the smallest.
    extra : dict
        Diagnostics, written to the JSON with the rest: ``error_method``,
        ``jacobian_error`` (spectral norm), ``jacobian_step``, ``rank`` (resolved
        directions), ``unconstrained_directions`` (unit vectors in the coordinates
        ``names``), ``unconstrained_note`` (one sentence each), ``combinations``
        (``U`` and ``eta1/(U/c)^(2(beta-1))``, each ``value`` and ``stderr``),
        ``optimizer_end`` (``eta1``, ``U_over_c``, ``c`` where the optimizer stopped),
        ``moved_along_symmetry``,
        ``warnings``, ``n_bins``, ``nfev``, ``failed_inner_solves``.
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
    _problem: object = field(default=None, repr=False, compare=False)
    _x: np.ndarray | None = field(default=None, repr=False, compare=False)
    _chi2_scale: float = field(default=1.0, repr=False, compare=False)

    def profile(self, name: str, values=None, *, span: float = 2.0, n: int = 5) -> dict:
        """Profile likelihood of one parameter: all the others refitted at each value.

        The reference for the linearized ``stderr``: the interval where
        ``chi2 - chi2_min`` stays below ``chi2_dof`` when the profiles had no errors
        (the covariance was rescaled), else below 1.

        Parameters
        ----------
        name : {"delta", "ell", "beta", "eps0", "amplitude"}
            The parameter (natural units: ``delta``, ``ell`` in d).
        values : array_like, optional
            Where to refit; default ``n`` values spread over ``value +- span stderr``.
        span : float
            Half-width of the default grid in linearized standard errors.
        n : int
            Points of the default grid.

        Returns
        -------
        dict
            ``values``, ``delta_chi2`` (arrays), ``threshold``, ``interval`` (``lo``, ``hi``:
            the crossings of ``threshold`` by linear interpolation of
            ``sign * sqrt(delta_chi2)``, None where the grid does not reach it),
            ``stderr_profile`` (half the interval's width), ``stderr_linearized``.
        """
        if self._problem is None:
            raise InvalidParameterError("profile needs the fit object itself (not one read "
                                        "back from JSON)")
        if name not in PROFILED or name not in self.values:
            ok = sorted(k for k in PROFILED if k in self.values)
            msg = (f"profile: name must be one of {ok}"
                   f" (the degenerate eta1, U_over_c and c have no profile), got {name!r}")
            raise InvalidParameterError(msg)
        best, sd = self.values[name], self.stderr[name]
        if values is None:
            if not math.isfinite(sd):
                msg = f"profile: {name} has no finite stderr; pass values=[...] to scan it"
                raise InvalidParameterError(msg)
            values = best + sd * np.linspace(-span, span, int(n))
        values = np.asarray(values, dtype=float)
        if values.ndim != 1 or values.size < 1 or not np.all(np.isfinite(values)):
            raise InvalidParameterError("profile: values must be a 1-d array of finite numbers")
        # chi2 is flat along the unresolved directions: hold the largest coordinate of each
        # (the refits then cannot wander along the valley; same minimum, fewer steps)
        names = self._problem.names
        hold = [names.index(max(d, key=lambda k: abs(d[k])))
                for d in self.extra.get("unconstrained_directions", [])]
        chi2 = _profile_chi2(self._problem, self._x, name, values, hold)
        chi2_min = min(float(self.residuals @ self.residuals), float(np.nanmin(chi2)))
        dchi2 = chi2 - chi2_min
        thr = self._chi2_scale
        z = np.sign(values - best) * np.sqrt(np.clip(dchi2, 0, None) / thr)
        lo = hi = None
        # the optimum itself is the grid's zero (no refit needed)
        xs, zs = np.append(values, best), np.append(z, 0.0)
        order = np.argsort(xs, kind="stable")
        xs, zs = xs[order], zs[order]
        for i in range(len(xs) - 1):
            if np.isfinite(zs[i]) and np.isfinite(zs[i + 1]):
                if zs[i] <= -1 < zs[i + 1]:
                    lo = float(xs[i] + (-1 - zs[i]) * (xs[i + 1] - xs[i]) / (zs[i + 1] - zs[i]))
                if zs[i] < 1 <= zs[i + 1]:
                    hi = float(xs[i] + (1 - zs[i]) * (xs[i + 1] - xs[i]) / (zs[i + 1] - zs[i]))
        return {"parameter": name, "best": best, "values": values, "delta_chi2": dchi2,
                "threshold": thr, "interval": (lo, hi),
                "stderr_profile": None if lo is None or hi is None else (hi - lo) / 2,
                "stderr_linearized": sd}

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


#: central-difference steps of the covariance's Jacobian in the (log) fit coordinates:
#: J(h) and J(h/2) give the Richardson value (error O(h^4)) and an error estimate
#: |J(h/2) - J(h)|/3 of J(h/2), an upper bound for the extrapolated one (measured on the
#: synthetic cell at the optimum: 1.7e-4 at h = 2.5e-3, while the model's own rounding
#: noise, 1e-10 in the residuals, adds only 1e-7)
_JAC_STEP = 2.5e-3
#: a singular value is resolved when it exceeds this multiple of the Jacobian's error
#: (Weyl: the error moves each singular value by at most that spectral norm)
_RESOLVED = 10.0
#: error of scipy's forward-difference Jacobian (diff_step 1e-5) relative to its norm,
#: measured against the Richardson one at four optima of the synthetic cell: 0.8-1.4e-5
_FORWARD_ERROR = 1e-4


def _central_jacobian(f, x, h):
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        lo, hi = f(x - e), f(x + e)
        if lo is None or hi is None:
            return None
        cols.append((hi - lo) / (2 * h))
    return np.array(cols).T


def _linearized(resid, x):
    """Covariance of the transformed parameters from an accurate Jacobian, truncated to the
    directions the Jacobian resolves (see the module docstring)."""
    x = np.asarray(x, float)
    for h in (_JAC_STEP, _JAC_STEP / 8):  # smaller when a stencil point has no steady state
        jh = _central_jacobian(resid, x, h)
        jh2 = None if jh is None else _central_jacobian(resid, x, h / 2)
        if jh2 is not None:
            break
    else:
        return None
    out = _linearized_from((4 * jh2 - jh) / 3, float(np.linalg.norm(jh2 - jh, 2) / 3))
    out["step"] = h
    return out


def _linearized_from(J, err):
    """Truncated covariance of a Jacobian ``J`` whose error has spectral norm ``err``."""
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    keep = S > _RESOLVED * err
    r = int(keep.sum())
    cov = Vt[:r].T @ np.diag(1.0 / S[:r] ** 2) @ Vt[:r]
    null = Vt[r:]
    weight = np.sqrt((null ** 2).sum(axis=0))
    # Wedin: the unresolved subspace itself is known only to an angle ~ err / S_r, so a
    # parameter's share of it below (a multiple of) that is noise, above it is real
    noise = _RESOLVED * err / S[r - 1] if r else 1.0
    return {"J": J, "S": S, "Vt": Vt, "cov": cov, "rank": r, "jacobian_error": err, "step": None,
            "null": null, "in_null": weight > noise, "null_weight": weight,
            "null_noise": noise}


_ERROR_METHOD = (
    "linearized: Jacobian by central differences with Richardson extrapolation (steps "
    f"{_JAC_STEP:g}, {_JAC_STEP / 2:g} in the log coordinates) at fixed collocation order; "
    f"covariance truncated to the singular values above {_RESOLVED:g} x the Jacobian's "
    "estimated error; a parameter with a share of a truncated direction has stderr inf "
    "(JSON null); checked against the profile likelihood (ClosureFit.profile)")


def _combinations(x, names, cov, null):
    """Invariant combinations of the degenerate parameters, with their linearized errors:
    the wall speed ``U = (U/c) c`` in the profiles' unit and ``eta1 / (U/c)**(2 (beta - 1))``
    (``eta1`` with temperatures in units of ``m U^2``)."""
    d = dict(zip(names, x))
    b = math.exp(d["beta"])
    out = {}
    for key, value, grad in (
            ("U", math.exp(d["U_over_c"] + d["c"]), {"U_over_c": 1.0, "c": 1.0}),
            ("eta1/(U/c)^(2(beta-1))", math.exp(d["eta1"] - 2 * b * d["U_over_c"]),
             {"eta1": 1.0, "U_over_c": -2 * b, "beta": -2 * b * d["U_over_c"]})):
        g = np.array([grad.get(n, 0.0) for n in names])
        g_null = float(np.abs(null @ g).max()) if len(null) else 0.0
        invariant = g_null < 1e-3 * np.linalg.norm(g)
        sd = math.sqrt(max(0.0, float(g @ cov @ g))) if invariant else math.inf
        out[key] = {"value": value, "stderr": value * sd}
    return out


def _describe(unresolved, vals):
    """One sentence per unconstrained direction, naming the exact symmetry when it is it."""
    out = []
    b2 = 2 * (vals["beta"] - 1)
    for v in unresolved:
        big = {k: c for k, c in v.items() if abs(c) > 1e-3}
        ref = v.get("U_over_c") or max(big.values(), key=abs)
        text = " : ".join(f"ln {k}" for k in big) + " = " + " : ".join(
            f"{c / ref:.3g}" for c in big.values())
        if (set(big) == {"eta1", "U_over_c", "c"} and abs(v["c"] + v["U_over_c"]) < 1e-3
                and abs(v["eta1"] / v["U_over_c"] - b2) < 1e-2 * b2):
            text = ("ln eta1 : ln U_over_c : ln c = 2 (beta - 1) : 1 : -1 "
                    f"(2 (beta - 1) = {b2:.3g}), the model's exact scale invariance "
                    "eta1 -> k^(2 (beta - 1)) eta1, U/c -> k U/c, c -> c/k with eta0 = 1: "
                    "only U = (U/c) c and eta1/(U/c)^(2 (beta - 1)) are measured")
        out.append(text)
    return out


#: parameters with a profile likelihood (:meth:`ClosureFit.profile`)
PROFILED = ("delta", "ell", "beta", "eps0", "amplitude")


def _profile_chi2(prob, x, name, values, hold=()):
    """chi2 with ``name`` held at each of ``values`` and the other coordinates (but those
    in ``hold``, kept at ``x``) refitted."""
    names = prob.names
    i = names.index("ell_over_delta" if name == "ell" else name)
    free = [j for j in range(len(names)) if j != i and j not in hold]
    out = np.full(len(values), np.nan)
    best = prob.unpack(x)[name]
    above = [k for k in np.argsort(values) if values[k] >= best]
    below = [k for k in np.argsort(values)[::-1] if values[k] < best]
    for side in (above, below):  # outward from the optimum, each refit starting at the last
        start = np.asarray(x, float)[free]
        for k in side:
            start = _refit_at(prob, x, free, i, name, values[k], start, out, k)
    return out


def _refit_at(prob, x, free, i, name, value, start, out, k):
    """One point of the profile: ``out[k]`` = the minimum chi2; returns the refit."""
    names = prob.names

    def full(q):
        p = np.array(x, dtype=float)
        p[free] = q
        if name == "ell":  # ell held, delta free: ell/delta - 1 follows delta
            excess = value / math.exp(p[names.index("delta")]) - 1
            p[i] = math.log(excess) if excess > 0 else math.nan
        elif name == "beta":
            p[i] = math.log(value - 1) if value > 1 else math.nan
        else:
            p[i] = math.log(value) if value > 0 else math.nan
        return p

    def r(q):
        p = full(q)
        if not np.all(np.isfinite(p)):
            return np.full(2 * len(prob.y) + (prob.friction is not None), 1e3)
        return prob.resid(p)

    sol = least_squares(r, start, method="trf", x_scale="jac", diff_step=1e-5,
                        max_nfev=200)
    out[k] = float(sol.fun @ sol.fun)
    return sol.x



def _symmetry(x, names):
    """The exact symmetry's direction (module docstring) in the fit coordinates."""
    v = np.zeros(len(names))
    v[names.index("eta1")] = 2 * math.exp(x[names.index("beta")])
    v[names.index("U_over_c")], v[names.index("c")] = 1.0, -1.0
    return v


def _to_canonical(prob, x, fun, U_over_c):
    """Move the optimum along the exact symmetry to ``U/c = U_over_c`` (the start), so that
    the reported ``eta1``, ``U_over_c``, ``c`` do not depend on where the optimizer
    stopped in the valley.  Kept where it is when the move leaves the closure's range or
    changes chi2 by more than 1e-9 (relative): then the symmetry is not exact here."""
    names = prob.names
    t = math.log(U_over_c) - x[names.index("U_over_c")]
    xc = np.asarray(x, float) + t * _symmetry(x, names)
    lo, hi = COEFFICIENT_RANGES["eta1"]
    if not lo <= math.exp(xc[names.index("eta1")]) <= hi or prob.model(xc) is None:
        return x, fun, False
    fc = prob.resid(xc)
    chi2, chi2c = float(fun @ fun), float(fc @ fc)
    if abs(chi2c - chi2) > 1e-9 * max(chi2, 1.0):
        return x, fun, False
    return xc, fc, True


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

    Returns
    -------
    ClosureFit
        Values, linearized errors from the Richardson Jacobian truncated to its resolved
        directions, the unresolved directions named; ``fit.profile(name)`` for the
        profile likelihood of ``delta``, ``ell``, ``beta`` (``eps0``, ``amplitude``).

    Raises
    ------
    InvalidParameterError
        Bad ``height`` or ``friction``.
    InputDataError
        Too few usable bins or missing columns.
    ConvergenceError
        No steady state at the optimum.
    """
    height = float(height)
    if not height > 0:
        raise InvalidParameterError(f"height must be > 0 (gap in d), got {height!r}")
    if inner_radius is not None:
        inner_radius = float(inner_radius)
        # checked here, not by the cell solver: there every trial point failed and the fit
        # ended after minutes in 'no steady state at the optimum'
        if not (math.isfinite(inner_radius) and inner_radius > 0):
            raise InvalidParameterError(
                f"inner_radius (--inner-radius) must be finite and > 0 (the inner cylinder's "
                f"radius in d; omit it for a planar cell), got {inner_radius!r}")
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
        if mu > _MAX_FRICTION or mu_err > _MAX_FRICTION or mu_err < _MIN_FRICTION_ERROR * mu:
            raise InvalidParameterError(
                f"friction (--friction MU ERR) must be a wall friction sigma/P <= "
                f"{_MAX_FRICTION:g} (granular walls: 0.1-1) with a standard error between "
                f"{_MIN_FRICTION_ERROR:g} x MU and {_MAX_FRICTION:g}, got {friction!r}")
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
    end = {k: v for k, v in unpack(sol.x).items() if k in ("eta1", "U_over_c", "c")}
    x, fun, moved = _to_canonical(prob, sol.x, sol.fun, U_over_c)
    dof = max(1, len(fun) - len(names))
    chi2_dof = float(fun @ fun / dof)
    if not math.isfinite(chi2_dof):
        raise ConvergenceError(f"fit_closure: chi2 is not finite at the optimizer's end "
                               f"({sol.message}); check the profiles' errors and the friction")
    n_order = _default_order(closure_of(unpack(x)), height)
    lin = _linearized(lambda p: None if model(p, n_order) is None else resid(p, n_order), x)
    if lin is None:  # fall back on the optimizer's forward differences, and say so
        lin = _linearized_from(sol.jac, _FORWARD_ERROR * np.linalg.norm(sol.jac, 2))
        lin["method"] = ("linearized: the optimizer's forward-difference Jacobian (the "
                         "Richardson stencil met a closure without a steady state); covariance "
                         f"truncated to the singular values above {_RESOLVED:g} x "
                         f"{_FORWARD_ERROR:g} of its norm")
        warnings.append("the model had no steady state at a point of the covariance's "
                        "difference stencil: the errors come from the optimizer's forward-"
                        "difference Jacobian (step 1e-5, error ~1e-5 of its norm) and are "
                        "less reliable")
    S, Vt, cov = lin["S"], lin["Vt"], lin["cov"]
    from scipy import stats

    from .fit import birge_factor

    chi2 = float(fun @ fun)
    p_value = float(stats.chi2.sf(chi2, dof))
    # with the table's errors a misfit beyond them (p < 0.05) scales the covariance by
    # chi2/dof (Birge ratio), as granshear fit does: otherwise a fit that misses the
    # profiles by 25 sigma would print errors as if it described them
    birge = (not no_errors) and birge_factor(chi2, dof) != 1.0
    if no_errors:  # the assumed 2 % errors set no scale: the scatter does
        cov = cov * chi2_dof
    elif birge:
        cov = cov * chi2_dof
        worst = int(np.argmax(np.abs(fun[: 2 * len(y)])))
        where = (f"{'v' if worst < len(y) else 'dv'} at y = {y[worst % len(y)]:g} d, "
                 f"{fun[worst]:+.3g} sigma")
        p_text = f"p = {p_value:.2g}" if p_value > 0 else "p < 1e-300"
        warnings.append(f"chi2/dof = {chi2_dof:.3g} ({p_text}): the exact "
                        "model does not describe the profiles within their standard errors "
                        f"(largest residual: {where}); a poor fit, not a measurement of the "
                        "closure: the parameter errors are scaled by sqrt(chi2/dof) = "
                        f"{math.sqrt(chi2_dof):.3g}")
    sd_t = np.sqrt(np.diag(cov))
    sd_t[lin["in_null"]] = math.inf  # moves along an unresolved direction: no finite error
    vals = unpack(x)
    # back to natural units (delta method on the transforms)
    d = dict(zip(names, x))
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
    unresolved = [dict(zip(names, np.round(v, 6).tolist())) for v in lin["null"]]
    combos = _combinations(x, names, cov, lin["null"])
    cl = closure_of(vals)
    msg = sol.message
    extra = {"warnings": warnings, "pressure_note":
             "P = m rho0 c^2 with c in the profiles' speed unit (per grain mass and d^3)",
             "n_bins": len(y), "nfev": int(sol.nfev),
             "failed_inner_solves": len(failures),
             "first_failure": failures[0] if failures else None,
             "error_method": lin.get("method", _ERROR_METHOD),
             "jacobian_error": lin["jacobian_error"], "jacobian_step": lin["step"],
             "rank": lin["rank"], "unconstrained_directions": unresolved,
             "unconstrained_note": _describe(unresolved, vals),
             "combinations": combos, "optimizer_end": end,
             "moved_along_symmetry": moved, "p_value": p_value,
             "errors_scaled_by_chi2": bool(no_errors or birge)}
    if failures:
        warnings.append(f"{len(failures)} of {len(cache)} trial closures had no steady state or "
                        f"the inner solve failed (treated as bad points); first: {failures[0]}")
    return ClosureFit(values=values, stderr=stderr, constrained=constrained, covariance=cov,
                      names=names, singular_values=S, weakest=weakest, chi2_dof=chi2_dof,
                      closure=cl, residuals=fun, success=bool(sol.success), message=msg,
                      extra=extra, _problem=prob, _x=np.array(x),
                      _chi2_scale=chi2_dof if (no_errors or birge) else 1.0)
