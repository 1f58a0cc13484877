r"""Which theory describes the grains?  Every theory fitted to the same profiles.

:func:`compare_theories` fits each theory of :mod:`granshear.theories` to one
profiles table (the format of :func:`granshear.fit.prepare_profiles`: ``y`` in
d from the moving wall, ``v``, ``dv_perp`` / ``dv_par`` and their ``*_err`` in
any common speed unit) and ranks them.

Observables
-----------
*Velocity* (every theory): ``v(y) = V_w (V/U)(y; U, p)``, the theory's
normalised profile at wall speed ``U`` (theory units ``(P/rho_s)**0.5``) with
parameters ``p``, times a free velocity scale ``V_w`` (the wall speed in the
table's units; the table's pressure, hence the conversion, is unknown).
*Fluctuation* (theories that predict one): ``dv(y) = A f(y; U, p)`` with a free
proportionality ``A``: for the kinetic theories (the paper's model, EKT)
``f = T**0.5``, the paper's ``deltaV ~ T**0.5``; for the nonlocal fluidity
``f = g d``, Zhang & Kamrin (PRL 118, 058001, 2017): ``g = F(phi) deltaV/d``
with ``F`` nearly constant in dense flow, used when the theory exposes its
fluidity (``TheoryResult.diagnostics["fluidity"]``, ``(P/rho_s)**0.5/d``).
``V_w`` and ``A`` enter linearly and are eliminated in the search (variable
projection); they are free parameters of the covariance and the counts.

Free parameters per theory (:data:`FIT_SPECS`; ``free=`` overrides them)
-------------------------------------------------------------------------
The normalised profiles are invariant under some parameter changes, so only the
identifiable combinations are fitted, the others held at their defaults:

* ``bocquet``: ``U``, ``delta`` (set through ``lambda0`` at fixed ``eps0``) and,
  with the fluctuation, ``beta`` (it links ``deltaV`` to the shear rate, as in
  the paper's Fig. 9; the mean velocity alone leaves it at a bound); the profiles
  depend on the closure only through ``delta``,
  ``ell/delta``, ``beta``, ``eta1/eta0`` (:mod:`granshear.fit_model`);
  ``ell/delta`` and ``eta1/eta0`` are held at the closure's values.
* ``mu_i``: ``U`` and ``mu_s``.  ``I(mu)`` is unchanged when all friction
  coefficients are scaled together and ``U/I_0`` is the only speed, so only
  ``mu_2/mu_s`` (through ``mu_s``) and ``U`` shape ``V/U``.
* ``ngf``: ``U`` and the nonlocal amplitude ``A`` (the cooperative length
  ``xi = A d |mu - mu_s|^-1/2`` sets the band); ``b`` is a speed scale like
  ``U``.
* ``ekt``: ``U`` and, if the theory has it, ``restitution`` (which sets the
  dissipation length).
* any other theory: ``U``.

Statistics
----------
Residuals are standardized by the table's errors.  The covariance is
``(J^T J)^-1`` from the Jacobian at the optimum (central differences,
``granshear.fit._jacobian``), scaled by ``chi2/dof`` when the chi2 p-value is
below 0.05 (:func:`granshear.fit.birge_factor`, the rule of ``granshear fit``).
``AIC = chi2 + 2k`` and ``BIC = chi2 + k ln n`` (Gaussian errors of known scale,
``k`` all fitted parameters including the linear ones, ``n`` data points).  The
leave-one-bin-out error refits without each bin (Gauss-Newton from the
optimum with its Jacobian, ``_leave_one_out``) and predicts it; it is the
RMS of the standardized prediction residuals (1 for a
theory that predicts bins as well as their errors).  A parameter is
*constrained* when its relative standard error is below 0.5 (in log
coordinates: ``stderr/value``; as :mod:`granshear.fit_model`) and it is not
degenerate with another (``|correlation| < 0.99``).

The ranking uses the velocity fits only, the one observable every theory
predicts, so that ``AIC`` and ``BIC`` compare likelihoods of the same data; the
joint velocity-and-fluctuation fits are ranked among the theories that predict
fluctuations.  A theory that cannot be built, reaches no state or does not
converge gets a status and a message in its entry; the others go on.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats
from scipy.optimize import least_squares

from .errors import GranshearError, InvalidParameterError
from .fit import (Profiles, _covariance, _gauss_legendre, _jacobian, _undetermined_warning,
                  birge_factor, prepare_profiles, resolve_bin_width)
from .theories import THEORIES, Theory, model_speed_unit

__all__ = ["FreeParameter", "FitSpec", "FIT_SPECS", "FIT_STATUS", "TheoryFit",
           "CompareResult", "compare_theories", "fit_theory"]

logger = logging.getLogger(__name__)

#: status of one theory's fit
FIT_STATUS = {
    0: "fitted",
    1: "fitted, a parameter at a bound of its range (its error is not meaningful)",
    2: "no state: the theory reached no steady state in the parameter range",
    3: "fit did not converge",
    4: "theory not available (not registered, or its parameters were rejected)",
}

_PENALTY = 1e3  # standardized residual of every bin where the theory has no state
_REL_CONSTRAINED = 0.5
_CORR_DEGENERATE = 0.99


@dataclass(frozen=True)
class FreeParameter:
    """One fitted parameter: ``name`` (``"U"`` or a theory parameter), start value,
    bounds (natural units) and whether it is fitted in ``log``."""

    name: str
    start: float
    lower: float
    upper: float
    log: bool = True
    meaning: str = ""

    def to_z(self, v):
        return math.log(v) if self.log else float(v)

    def from_z(self, z):
        return math.exp(z) if self.log else float(z)


@dataclass(frozen=True)
class FitSpec:
    """How to fit one theory: its free parameters and how to apply them.

    ``apply(theory, values)`` returns the theory with the non-``U`` values set
    (default :meth:`granshear.theories.Theory.replace`); ``fluctuation`` names the observable.
    """

    free: tuple
    apply: Callable[[Theory, dict], Theory] | None = None
    fluctuation: str = "dv = A T^1/2 (the paper's deltaV ~ T^1/2, free A)"
    with_fluctuation: tuple = ()  # freed only when the fluctuation is fitted too

    def for_observables(self, fluct: bool) -> FitSpec:
        return FitSpec(self.free + (self.with_fluctuation if fluct else ()), self.apply,
                       self.fluctuation)

    def build(self, theory: Theory, values: Mapping[str, float]) -> Theory:
        changes = {k: v for k, v in values.items() if k != "U"}
        if not changes:
            return theory
        if self.apply is not None:
            return self.apply(theory, changes)
        return theory.replace(**changes)


def _bocquet_apply(theory, values):
    values = dict(values)
    if "delta" in values:
        # delta = (2 lambda0/(eps0 rho0 d^3))^1/2 at fixed eps0, and ell/delta held: the
        # profiles depend on ell only through ell/delta (and ell must exceed delta)
        cl = theory.closure
        delta = values.pop("delta")
        values["lambda0"] = delta**2 * cl.eps0 * cl.rho0d3 / 2
        values.setdefault("ell", cl.ell * delta / cl.delta)
    return theory.replace(**values)


def _U(lo, hi, start):
    return FreeParameter("U", start, lo, hi, True, "wall speed, (P/rho_s)^1/2")


def _spec_bocquet(theory):
    unit = model_speed_unit(theory.closure)
    cl = theory.closure
    return FitSpec((_U(1e-3 * unit, 20.0 * unit, 0.3 * unit),
                    FreeParameter("delta", cl.delta, 0.2, 100.0, True, "decay length, d")),
                   _bocquet_apply,
                   with_fluctuation=(FreeParameter("beta", cl.beta, 1.05, 4.0, False,
                                                   "viscosity divergence exponent"),))


def _spec_mu_i(theory):
    mu_2 = float(theory.mu_2)
    return FitSpec((_U(1e-4, 30.0, 0.3),
                    FreeParameter("mu_s", float(theory.mu_s), 0.02, mu_2 * (1 - 1e-3), False,
                                  "static friction (sets mu_2/mu_s)")), fluctuation="")


def _spec_ngf(theory):
    return FitSpec((_U(1e-4, 30.0, 0.3),
                    FreeParameter("A", float(theory.A), 0.02, 20.0, True,
                                  "nonlocal amplitude")),
                   fluctuation="dv = A_dv g d (Zhang & Kamrin 2017: g = F(phi) deltaV/d, "
                               "free A_dv; A is the nonlocal amplitude)")


def _spec_ekt(theory):
    free = [_U(1e-4, 30.0, 0.3)]
    if "restitution" in theory.parameters:
        free.append(FreeParameter("restitution", float(theory.restitution), 0.3, 0.995, False,
                                  "coefficient of restitution"))
    return FitSpec(tuple(free))


def _spec_default(theory):
    fl = "dv = A fluctuation (free A)" if "fluctuation" in theory.predicts else ""
    return FitSpec((_U(1e-4, 30.0, 0.3),), fluctuation=fl)


#: theory name -> function(theory) -> FitSpec
FIT_SPECS: dict[str, Callable[[Theory], FitSpec]] = {
    "bocquet": _spec_bocquet, "mu_i": _spec_mu_i, "ngf": _spec_ngf, "ekt": _spec_ekt,
}


def _spec_for(theory: Theory, free: Iterable[str] | None, fluct: bool) -> FitSpec:
    spec0 = FIT_SPECS.get(theory.name, _spec_default)(theory)
    spec = spec0.for_observables(fluct)
    if free is None:
        return spec
    free = list(free)
    known = {p.name: p for p in spec0.free + spec0.with_fluctuation}
    out = []
    for name in free:
        if name in known:
            out.append(known[name])
        elif name in theory.parameters:
            v = float(getattr(theory, name))
            out.append(FreeParameter(name, v, v / 100 if v > 0 else -1e3,
                                     v * 100 if v > 0 else 1e3, v > 0))
        else:
            raise InvalidParameterError(
                f"free parameter {name!r} of theory {theory.name!r} is neither 'U' nor one of "
                f"its parameters {list(theory.parameters)}")
    if "U" not in free:
        out.insert(0, known["U"])
    return FitSpec(tuple(out), spec.apply, spec.fluctuation)


# ------------------------------------------------------------------ the fits
@dataclass
class TheoryFit:
    """One theory fitted to one profiles table (see the module docstring).

    ``values``/``stderr`` hold the free parameters (natural units: ``U`` in
    ``(P/rho_s)**0.5``, lengths in d), ``V_w`` (table's speed unit) and, with
    fluctuations, ``A``.  ``curve`` holds the fitted profiles in the table's
    units on a fine grid for plotting.
    """

    theory: str
    status: int
    message: str
    observables: tuple = ("velocity",)
    fluctuation_observable: str = ""
    free: list = field(default_factory=list)
    values: dict = field(default_factory=dict)
    stderr: dict = field(default_factory=dict)
    stderr_unscaled: dict = field(default_factory=dict)
    constrained: dict = field(default_factory=dict)
    degenerate_with: dict = field(default_factory=dict)
    correlation: list = field(default_factory=list)
    chi2: float = math.nan
    n_data: int = 0
    n_params: int = 0
    dof: int = 0
    chi2_dof: float = math.nan
    p_value: float = math.nan
    aic: float = math.nan
    bic: float = math.nan
    birge: bool = False
    loo_rms: float = math.nan
    loo_rms_fluctuation: float | None = None
    loo_failed: int = 0
    loo_refits: int = 0
    residuals: dict = field(default_factory=dict)
    curve: dict = field(default_factory=dict)
    theory_params: dict = field(default_factory=dict)
    outside_domain: bool = False
    nfev: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    warnings: list = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.status in (0, 1)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["success"] = self.success
        out["observables"] = list(self.observables)
        out["theory_params"] = {k: (v if isinstance(v, (int, float, str, type(None)))
                                    else repr(v)) for k, v in self.theory_params.items()}
        return out


class _Problem:
    """Residuals of one theory against the prepared bins, with the linear scales eliminated."""

    def __init__(self, theory, spec, prof: Profiles, height, inner_radius, width, sv, sd,
                 fluct: bool, nodes=4):
        self.theory, self.spec, self.height, self.R = theory, spec, height, inner_radius
        self.y, self.v, self.dv = prof.y, prof.v, prof.dv
        self.sv, self.sd = sv, sd
        self.fluct = fluct
        self.n = prof.n
        self.mask = np.ones(self.n, bool)  # bins used (leave-one-out removes one)
        t, w = _gauss_legendre(nodes)
        a = np.clip(self.y - width / 2, 0.0, height)
        b = np.clip(self.y + width / 2, 0.0, height)
        if width <= 1e-9 * height:
            self.nodes, self.w = self.y[:, None], np.ones((self.n, 1))
        else:
            self.nodes = a[:, None] + (b - a)[:, None] * t
            self.w = np.broadcast_to(w, self.nodes.shape)
        self.cache: dict = {}
        self.nfev = 0
        self.no_observable = False  # fluctuation asked for, the theory gave none
        self.names = [p.name for p in spec.free]

    def values(self, z):
        return {p.name: p.from_z(zi) for p, zi in zip(self.spec.free, z)}

    def shapes(self, z):
        """Bin-averaged ``V/U`` and fluctuation shape at ``z`` (None if no state)."""
        key = tuple(np.round(np.asarray(z, float), 13))
        if key in self.cache:
            return self.cache[key]
        vals = self.values(z)
        out = None
        try:
            th = self.spec.build(self.theory, vals)
            r = th.solve_cell(vals["U"], self.height, inner_radius=self.R)
        except GranshearError as exc:  # e.g. a closure with no flow (ell <= delta)
            r, out = None, None
            logger.debug("%s at %s: %s", self.theory.name, vals, exc)
        self.nfev += 1
        if r is not None and r.success and len(r.y):
            s = r.sample(self.nodes.ravel())
            f = (s["velocity"].reshape(self.nodes.shape) * self.w).sum(1)
            g = None
            if self.fluct:
                src = _fluctuation_source(r)
                if src is not None:
                    gi = r.interpolate(src, self.nodes.ravel()).reshape(self.nodes.shape)
                    g = np.sqrt((gi**2 * self.w).sum(1))  # RMS over the bin
                else:
                    self.no_observable = True
            if np.all(np.isfinite(f)) and (g is not None or not self.fluct) and (
                    g is None or np.all(np.isfinite(g))):
                out = (f, g, r)
        self.cache[key] = out
        return out

    def linear(self, f, g):
        m = self.mask
        Vw = np.sum(f[m] * self.v[m] / self.sv[m] ** 2) / max(np.sum(f[m] ** 2 / self.sv[m] ** 2),
                                                              1e-300)
        A = None
        if self.fluct:
            A = np.sum(g[m] * self.dv[m] / self.sd[m] ** 2) / max(
                np.sum(g[m] ** 2 / self.sd[m] ** 2), 1e-300)
        return Vw, A

    def _res(self, f, g, Vw, A, mask):
        rv = ((Vw * f - self.v) / self.sv)[mask]
        if not self.fluct:
            return rv
        return np.concatenate([rv, ((A * g - self.dv) / self.sd)[mask]])

    def n_res(self):
        return int(self.mask.sum()) * (2 if self.fluct else 1)

    def projected(self, z):
        sh = self.shapes(z)
        if sh is None:
            return np.full(self.n_res(), _PENALTY)
        f, g, _ = sh
        Vw, A = self.linear(f, g)
        return self._res(f, g, Vw, A, self.mask)

    def full(self, theta):
        k = len(self.spec.free)
        sh = self.shapes(theta[:k])
        if sh is None:
            return np.full(self.n_res(), _PENALTY)
        f, g, _ = sh
        A = theta[k + 1] if self.fluct else None
        return self._res(f, g, theta[k], A, self.mask)

    def predict(self, z, i):
        """Standardized prediction residuals of bin ``i`` (velocity, fluctuation)."""
        sh = self.shapes(z)
        if sh is None:
            return None
        f, g, _ = sh
        Vw, A = self.linear(f, g)
        pv = (self.v[i] - Vw * f[i]) / self.sv[i]
        pd_ = (self.dv[i] - A * g[i]) / self.sd[i] if self.fluct else None
        return pv, pd_


def _fluctuation_source(r):
    """The theory's fluctuation observable on its grid, or None."""
    if r.fluctuation is not None:
        return np.asarray(r.fluctuation, float)
    g = r.diagnostics.get("fluidity") if isinstance(r.diagnostics, dict) else None
    if g is not None and len(g) == len(r.y):
        return np.asarray(g, float)  # g d: deltaV = g d / F(phi) (Zhang & Kamrin 2017)
    return None


def _bounds(spec):
    lo = np.array([p.to_z(p.lower) for p in spec.free])
    hi = np.array([p.to_z(p.upper) for p in spec.free])
    return lo, hi


def _start(prob: _Problem, spec: FitSpec, warm: Mapping[str, float] | None = None,
           n_grid: int = 9, n_other: int = 5, candidates: int | None = None):
    """A start for the search: the best of coarse scans.

    A log grid of ``U`` (other parameters at their start values), then each other
    parameter on ``n_other`` points across its range, then ``U`` again; ``warm``
    (values of another fit, e.g. the velocity-only one) is a candidate too.  Costs
    ``2 n_grid + n_other (k - 1)`` solves.  With ``candidates`` it returns that many of
    the best scanned points that are not neighbours (for several local searches).
    """
    lo, hi = _bounds(spec)
    z = np.array([p.to_z(min(max(p.start, p.lower), p.upper)) for p in spec.free])
    best = {"z": None, "chi2": math.inf, "seen": []}

    def consider(zc):
        if prob.shapes(zc) is None:
            return
        r = prob.projected(zc)
        c2 = float(r @ r)
        best["seen"].append((c2, zc.copy()))
        if c2 < best["chi2"]:
            best["z"], best["chi2"] = zc.copy(), c2

    if warm:
        zw = z.copy()
        for i, p in enumerate(spec.free):
            if p.name in warm and p.lower <= warm[p.name] <= p.upper:
                zw[i] = p.to_z(warm[p.name])
        consider(zw)
    axes = [0] + list(range(1, len(spec.free))) + ([0] if len(spec.free) > 1 else [])
    for ax in axes:
        base = best["z"] if best["z"] is not None else z
        n = n_grid if ax == 0 else n_other
        for v in np.linspace(lo[ax], hi[ax], n + 2)[1:-1]:
            zc = base.copy()
            zc[ax] = v
            consider(zc)
    if candidates is not None:  # the best points of the scans that are not neighbours
        picked = []
        width = np.asarray(hi) - np.asarray(lo)
        for c2, zc in sorted(best["seen"], key=lambda t: t[0]):
            if all(np.max(np.abs(zc - q) / np.where(width > 0, width, 1)) > 0.15
                   for q in picked):
                picked.append(zc)
            if len(picked) == candidates:
                break
        return picked
    return best["z"]


def _stat_entry(prob, spec, sol_x, warnings):
    """Covariance, errors and information criteria at the optimum."""
    k = len(spec.free)
    f, g, r = prob.shapes(sol_x)
    Vw, A = prob.linear(f, g)
    lo, hi = _bounds(spec)
    theta, J = _full_jacobian(prob, sol_x, lo, hi)
    res = prob.full(theta)
    chi2 = float(res @ res)
    n_data = res.size
    n_params = theta.size
    dof = n_data - n_params
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    floor = max(S[0], 1e-300) * 1e-12
    cov = Vt.T @ np.diag(1.0 / np.maximum(S, floor) ** 2) @ Vt
    factor = birge_factor(chi2, dof)
    birge = factor != 1.0
    if birge:
        worst = int(np.argmax(np.abs(res)))
        m = int(prob.mask.sum())
        what = "v" if worst < m else "dv"
        warnings.append(f"chi2/dof = {chi2 / dof:.3g} (p < 0.05): the theory does not describe "
                        f"the profiles within their errors (largest residual {what} at y = "
                        f"{prob.y[prob.mask][worst % m]:g} d, {res[worst]:+.3g} sigma); errors "
                        f"scaled by sqrt(chi2/dof) = {math.sqrt(chi2 / dof):.3g}")
    names = [p.name for p in spec.free] + ["V_w"] + ([_amplitude_name(spec)] if prob.fluct
                                                     else [])
    sd_raw = np.sqrt(np.clip(np.diag(cov), 0, None))
    # the floored pseudo-inverse above gives an exact null direction a finite (1e12-scale)
    # error; a parameter along one is not determined: inf (JSON null), named in a warning
    # (the floored covariance is kept for the correlations that name its partner)
    undetermined = _covariance(J, names)[1]
    if undetermined:
        sd_raw[[names.index(n) for n in undetermined]] = np.inf
        warnings.append(_undetermined_warning(undetermined, "theory fit"))
    sd_z = sd_raw * math.sqrt(factor)
    values, stderr, stderr_raw, constrained, degenerate_with = {}, {}, {}, {}, {}
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd_raw, sd_raw)
    for i, name in enumerate(names):
        if i < k:
            p = spec.free[i]
            v = p.from_z(theta[i])
            scale = v if p.log else 1.0
            rel = sd_z[i] if p.log else sd_z[i] / max(abs(v), 1e-300)
        else:
            v, scale = float(theta[i]), 1.0
            rel = sd_z[i] / max(abs(v), 1e-300)
        others = np.abs(np.delete(corr[i], i)) if n_params > 1 else np.zeros(0)
        degenerate = bool(others.size and np.nanmax(others) > _CORR_DEGENERATE)
        if degenerate:
            partner = [n for j, n in enumerate(names) if j != i][int(np.nanargmax(others))]
            degenerate_with[name] = partner
        values[name] = float(v)
        stderr[name] = float(abs(scale) * sd_z[i])
        stderr_raw[name] = float(abs(scale) * sd_raw[i])
        constrained[name] = bool(rel < _REL_CONSTRAINED and not degenerate)
    at_bound = [p.name for p, zi, a, b in zip(spec.free, sol_x, lo, hi)
                if math.isclose(zi, a, rel_tol=1e-6, abs_tol=1e-7)
                or math.isclose(zi, b, rel_tol=1e-6, abs_tol=1e-7)]
    p_value = float(stats.chi2.sf(chi2, dof)) if dof > 0 else math.nan
    return dict(
        names=names, values=values, stderr=stderr, stderr_unscaled=stderr_raw,
        constrained=constrained, degenerate_with=degenerate_with,
        correlation=np.nan_to_num(corr).round(4).tolist(), chi2=chi2,
        n_data=n_data, n_params=n_params, dof=dof,
        chi2_dof=chi2 / dof if dof > 0 else math.nan, p_value=p_value,
        aic=chi2 + 2 * n_params, bic=chi2 + n_params * math.log(n_data), birge=birge,
        residuals={"y": prob.y.tolist(), "v": res[: prob.n].tolist(),
                   "dv": res[prob.n:].tolist() if prob.fluct else None},
        at_bound=at_bound, result=r, Vw=Vw, A=A, jacobian=J)


def _amplitude_name(spec: FitSpec) -> str:
    """Key of the fluctuation amplitude in a fit's values: ``"A"``, or ``"A_dv"`` when the
    theory has a free parameter of its own named ``A`` (NGF's nonlocal amplitude), which
    the amplitude would otherwise overwrite in the values, errors and fitted theory."""
    return "A_dv" if any(p.name == "A" for p in spec.free) else "A"


def _theta(prob: _Problem, z):
    """All fitted parameters at ``z``: the nonlinear ones and the eliminated linear scales."""
    f, g, _ = prob.shapes(z)
    Vw, A = prob.linear(f, g)
    return np.concatenate([z, [Vw] + ([A] if prob.fluct else [])])


def _full_jacobian(prob: _Problem, z, lo, hi):
    k = len(z)
    theta = _theta(prob, z)
    lo_t = np.concatenate([lo, np.full(theta.size - k, -np.inf)])
    hi_t = np.concatenate([hi, np.full(theta.size - k, np.inf)])
    return theta, _jacobian(prob.full, theta, lo_t, hi_t)


def _leave_one_out(prob: _Problem, z_opt, lo, hi, J_full=None, iters: int = 5,
                   tol: float = 1e-5):
    """Refit without each bin and predict it: standardized prediction residuals.

    The refit is Gauss-Newton from the full optimum with the full fit's Jacobian
    ``J_full`` (all parameters, linear ones included; computed if None) with the
    bin's rows removed and the linear scales projected out (Kaufman's
    variable-projection Jacobian): chord iterations, ``iters`` at most, stopping
    when the step is below ``tol`` in the fitted coordinates, each one solve of
    the theory instead of a Jacobian.  It converges to the refit's optimum up to
    the change of the Jacobian over the (small) refit step.  Directions with
    singular values below 1e-3 of the largest are held (truncated SVD): they
    barely change the prediction, and a chord step along them is not a refit.
    Where the chord has not converged after ``iters`` steps (a bin of high
    leverage, where the Jacobian changes most) a full ``least_squares`` refit
    continues from there; their number is ``prob.loo_refits``.  On the demo's
    profiles (paper's model, joint fit, chi2/dof = 50) the RMS agrees with explicit
    refits of every bin to 0.2 % and each bin to 0.2 sigma
    (``benchmarks/bench_compare.py``): the chord's fixed point uses the optimum's
    Jacobian, which matters in proportion to the misfit.
    """
    z_opt = np.asarray(z_opt, float)
    k = z_opt.size
    if J_full is None:
        _, J_full = _full_jacobian(prob, z_opt, lo, hi)
    m = prob.n
    loo_v, loo_d, failed, refits = [], [], 0, 0
    for i in range(m):
        prob.mask[:] = True
        prob.mask[i] = False
        rows = np.ones(J_full.shape[0], bool)
        rows[i] = False
        if prob.fluct:
            rows[m + i] = False
        Jm = J_full[rows]
        Jz, F = Jm[:, :k], Jm[:, k:]
        Jp = Jz - F @ np.linalg.lstsq(F, Jz, rcond=None)[0]
        z = z_opt.copy()
        ok, done = True, False
        for _ in range(iters):
            if prob.shapes(z) is None:
                ok = False
                break
            r = prob.projected(z)
            step = np.linalg.lstsq(Jp, -r, rcond=1e-3)[0]
            z_new = np.clip(z + step, lo, hi)
            done = np.max(np.abs(z_new - z)) < tol
            z = z_new
            if done:
                break
        if ok and not done:  # slow chord (a bin of high leverage): a full refit from there
            refits += 1
            z = least_squares(prob.projected, z, bounds=(lo, hi), method="trf",
                              x_scale="jac", diff_step=1e-6, ftol=1e-7, xtol=1e-7,
                              gtol=1e-7).x
        pr = prob.predict(z, i) if ok and prob.shapes(z) is not None else None
        if pr is None:
            failed += 1
            continue
        loo_v.append(pr[0])
        if prob.fluct:
            loo_d.append(pr[1])
    prob.mask[:] = True
    prob.loo_refits = refits
    return loo_v, loo_d, failed


def fit_theory(theory: Theory, profiles: Profiles, *, height: float,
               inner_radius: float | None = None, fluctuation: bool = False,
               free: Iterable[str] | None = None, bin_width: float | str | None = "auto",
               loo: bool = True, max_nfev: int = 200,
               warm: Mapping[str, float] | None = None) -> TheoryFit:
    """Fit one theory to prepared bins (:func:`granshear.fit.prepare_profiles`).

    Parameters
    ----------
    theory : Theory
        Starting parameters; the free ones (``free`` or :data:`FIT_SPECS`) are fitted.
    profiles : Profiles
        Bins with their errors (a missing error column: 2% of the profile's range, a
        warning, and the covariance scaled by chi2/dof by the Birge rule).
    height, inner_radius : float
        The cell (d); ``inner_radius=None`` is the planar cell.
    fluctuation : bool
        Fit the fluctuation too (only if the theory predicts one).
    loo : bool
        Compute the leave-one-bin-out prediction error (one refit per bin).
    warm : mapping, optional
        Parameter values of another fit to try as a start (see ``_start``).

    Returns
    -------
    TheoryFit
        Never raises for a theory that fails: its status says why.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    spec = _spec_for(theory, free, bool(fluctuation))
    warnings = []
    prof = profiles
    sv = prof.v_err
    sd = prof.dv_err
    if sv is None:
        sv = np.full(prof.n, 0.02 * max(np.ptp(prof.v), 1e-300))
        warnings.append("no v errors: 2% of the velocity range used as a uniform error")
    if sd is None:
        sd = np.full(prof.n, 0.02 * max(np.ptp(prof.dv), 1e-300))
        if fluctuation:
            warnings.append("no fluctuation errors: 2% of its range used as a uniform error")
    width, why = resolve_bin_width(prof.y, bin_width, prof.spacing)
    if why:
        warnings.append(why)
    fl = bool(fluctuation and spec.fluctuation)
    obs = ("velocity", "fluctuation") if fl else ("velocity",)
    base = TheoryFit(theory.name, 2, "", observables=obs,
                     fluctuation_observable=spec.fluctuation if fl else "",
                     free=[p.name for p in spec.free], theory_params=theory.params(),
                     warnings=warnings)
    prob = _Problem(theory, spec, prof, height, inner_radius, width, sv, sd, fl)
    cands = _start(prob, spec, warm, candidates=3)  # best first: one scan for all starts
    z0 = cands[0] if cands else None
    if z0 is None and prob.no_observable:
        base.status, base.message = 4, "the theory gave no fluctuation observable"
        return base
    if z0 is None:
        base.message = (f"no steady state for U in [{spec.free[0].lower:.3g}, "
                        f"{spec.free[0].upper:.3g}] (P/rho_s)^1/2 at the start parameters")
        base.nfev, base.seconds = prob.nfev, time.perf_counter() - t0
        return base
    lo, hi = _bounds(spec)
    # several local searches: from the best scanned point and from the best scanned
    # points away from it (a single search was seen to stop in a local minimum, EKT's
    # chi2/dof 13.9 instead of 8.4 when the inner radius moved by 0.05 %)
    starts = cands
    sol = None
    for zs in starts:
        # tolerances far below the parameters' errors: chi2 to 1e-7 relative
        s_ = least_squares(prob.projected, np.clip(zs, lo, hi), bounds=(lo, hi), method="trf",
                           x_scale="jac", diff_step=1e-6, max_nfev=max_nfev, ftol=1e-7,
                           xtol=1e-7, gtol=1e-7)
        if prob.shapes(s_.x) is not None and (sol is None or s_.cost < sol.cost):
            sol = s_
    if sol is None:
        sol = s_
    if prob.shapes(sol.x) is None:
        base.message = "no steady state at the optimum"
        base.nfev, base.seconds = prob.nfev, time.perf_counter() - t0
        return base
    st = _stat_entry(prob, spec, sol.x, warnings)
    status, message = 0, f"converged ({sol.message})"
    if not sol.success:
        status, message = 3, f"optimizer: {sol.message}"
    elif st["at_bound"]:
        status = 1
        message = f"parameter(s) {st['at_bound']} at a bound of their range"
        warnings.append(message)
    r = st["result"]
    outside = r.status == 3
    if outside:
        warnings.append(f"state at the optimum outside the theory's domain: {r.message}")
    loo_v, loo_d, failed = (_leave_one_out(prob, sol.x, lo, hi, st["jacobian"]) if loo
                            else ([], [], 0))
    yy = np.linspace(0.0, height, 200)
    curve = {"y": yy.tolist(),
             "v": (st["Vw"] * r.sample(yy)["velocity"]).tolist()}
    if fl:
        curve["dv"] = (st["A"] * r.interpolate(_fluctuation_source(r), yy)).tolist()
    fitted = spec.build(theory, {k: v for k, v in st["values"].items()
                                 if k in [p.name for p in spec.free]})
    return TheoryFit(
        theory.name, status, message, observables=obs,
        fluctuation_observable=spec.fluctuation if fl else "",
        free=base.free, values=st["values"], stderr=st["stderr"],
        stderr_unscaled=st["stderr_unscaled"], constrained=st["constrained"],
        degenerate_with=st["degenerate_with"],
        correlation=st["correlation"], chi2=st["chi2"], n_data=st["n_data"],
        n_params=st["n_params"], dof=st["dof"], chi2_dof=st["chi2_dof"],
        p_value=st["p_value"], aic=st["aic"], bic=st["bic"], birge=st["birge"],
        loo_rms=float(np.sqrt(np.mean(np.square(loo_v)))) if loo_v else math.nan,
        loo_rms_fluctuation=(float(np.sqrt(np.mean(np.square(loo_d)))) if loo_d else None),
        loo_failed=failed, loo_refits=getattr(prob, "loo_refits", 0),
        residuals=st["residuals"], curve=curve,
        theory_params=fitted.params(), outside_domain=outside, nfev=prob.nfev,
        seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0,
        warnings=warnings)


# ------------------------------------------------------------------ compare
@dataclass
class CompareResult:
    """All theories fitted to one table, and which wins.

    ``fits``: name -> :class:`TheoryFit` of the velocity (every theory);
    ``fluctuation_fits``: name -> joint velocity-and-fluctuation fit (theories
    that predict fluctuations); ``ranking`` / ``fluctuation_ranking``: the
    successful fits ordered by AIC with ``delta_aic``, ``delta_bic``, Akaike
    weight and ``loo_rms``; ``data``: the bins fitted.
    """

    fits: dict
    fluctuation_fits: dict
    ranking: list
    fluctuation_ranking: list
    data: dict
    settings: dict
    warnings: list = field(default_factory=list)
    seconds: float = 0.0

    @property
    def winner(self) -> str | None:
        return self.ranking[0]["theory"] if self.ranking else None

    def summary(self) -> str:
        """One sentence: which theory wins and by how much."""
        return _summary(self.ranking, "velocity")

    def to_dict(self) -> dict:
        return {"fits": {k: v.to_dict() for k, v in self.fits.items()},
                "fluctuation_fits": {k: v.to_dict() for k, v in self.fluctuation_fits.items()},
                "ranking": self.ranking, "fluctuation_ranking": self.fluctuation_ranking,
                "winner": self.winner, "summary": self.summary(),
                "fluctuation_summary": _summary(self.fluctuation_ranking,
                                                "velocity and fluctuation"),
                "data": self.data, "settings": self.settings, "warnings": self.warnings,
                "seconds": self.seconds}


def _rank(fits: Mapping[str, TheoryFit]) -> list:
    ok = [f for f in fits.values() if f.success and math.isfinite(f.aic)]
    if not ok:
        return []
    ok.sort(key=lambda f: f.aic)
    a0, b0 = ok[0].aic, min(f.bic for f in ok)
    w = np.exp(-0.5 * np.array([f.aic - a0 for f in ok]))
    w /= w.sum()
    return [{"theory": f.theory, "aic": f.aic, "bic": f.bic, "delta_aic": f.aic - a0,
             "delta_bic": f.bic - b0, "akaike_weight": float(wi), "chi2_dof": f.chi2_dof,
             "loo_rms": f.loo_rms, "n_params": f.n_params} for f, wi in zip(ok, w)]


def _summary(ranking, what):
    if not ranking:
        return f"no theory could be fitted to the {what}"
    best = ranking[0]
    text = (f"{best['theory']} describes the {what} best (chi2/dof = {best['chi2_dof']:.3g}, "
            f"leave-one-out error {best['loo_rms']:.3g} sigma)")
    if len(ranking) > 1:
        nxt = ranking[1]
        text += (f"; next {nxt['theory']} at delta AIC = {nxt['delta_aic']:.3g}, "
                 f"delta BIC = {nxt['delta_bic'] - best['delta_bic']:.3g} "
                 f"(loo {nxt['loo_rms']:.3g} sigma)")
    return text


def _make_theory(t) -> Theory:
    if isinstance(t, Theory):
        return t
    if isinstance(t, str):
        if t not in THEORIES:
            raise KeyError(t)
        return THEORIES[t]()
    raise InvalidParameterError(
        f"theories must be registry names {sorted(THEORIES)} or Theory instances, got {t!r}")


def _fit_pair(theory, prof, joint, free, kw):
    """The velocity fit and, with ``joint``, the joint fit warm-started from it."""
    out = []
    for fl in ((False, True) if joint else (False,)):
        warm = out[0].values if out and out[0].success else None
        try:
            fit = fit_theory(theory, prof, fluctuation=fl, free=free, warm=warm, **kw)
        except InvalidParameterError:
            raise
        except (GranshearError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            fit = TheoryFit(theory.name, 3, f"fit failed: {type(exc).__name__}: {exc}",
                            observables=("velocity", "fluctuation") if fl else ("velocity",))
        if fl and fit.status == 4:
            fit = None  # no fluctuation observable after all (e.g. NGF without fluidity)
        out.append(fit)
    return out


def compare_theories(profiles_table: pd.DataFrame | Profiles, height: float,
                     inner_radius: float | None = None,
                     theories: Iterable = ("bocquet", "mu_i", "ngf", "ekt"), *,
                     fluctuation: str = "perp", fluctuations: bool = True,
                     free: Mapping[str, Iterable[str]] | None = None,
                     bin_width: float | str | None = "auto", loo: bool = True,
                     y_min: float | None = None, y_max: float | None = None,
                     progress: Callable[[str], None] | None = None,
                     jobs: int = 1) -> CompareResult:
    """Fit every theory to one profiles table and rank them.

    Parameters
    ----------
    profiles_table : DataFrame or Profiles
        Columns ``y`` (d from the moving wall), ``v``, ``dv_perp``/``dv_par`` and their
        ``*_err`` (any common speed unit), as written by ``granshear profiles``.
    height : float
        Gap (d).
    inner_radius : float, optional
        Radius of the moving inner cylinder (d); ``None``: planar cell.
    theories : iterable of str or Theory
        Registry names (:data:`granshear.theories.THEORIES`) or instances.
    fluctuation : {"perp", "par"}
        Which fluctuation column to fit.
    fluctuations : bool
        Also fit velocity and fluctuation jointly where a theory predicts both.
    free : mapping, optional
        Theory name -> names of the free parameters (``"U"`` is always free).
    bin_width, y_min, y_max
        As :func:`granshear.fit.fit_two_region`.
    loo : bool
        Leave-one-bin-out prediction errors (one refit per bin and theory).
    progress : callable, optional
        Called with a line of text after each fit.
    jobs : int
        Theories fitted in parallel processes (1: in this process).  Theory
        instances must then be picklable.

    Returns
    -------
    CompareResult

    Raises
    ------
    InputDataError, InvalidParameterError
        A bad table or argument; a failing theory is a status in its entry instead.
    """
    t0 = time.perf_counter()
    height = float(height)
    if not (math.isfinite(height) and height > 0):
        raise InvalidParameterError(f"height must be finite and > 0 (gap in d), got {height!r}")
    if inner_radius is not None:
        inner_radius = float(inner_radius)
        if not (math.isfinite(inner_radius) and inner_radius > 0):
            raise InvalidParameterError(
                f"inner_radius must be finite and > 0 (d) or None, got {inner_radius!r}")
    prof = profiles_table if isinstance(profiles_table, Profiles) else prepare_profiles(
        profiles_table, height=height, fluctuation=fluctuation, y_min=y_min, y_max=y_max)
    free = dict(free or {})
    theories = list(theories)
    if not theories:
        raise InvalidParameterError("theories must name at least one theory")
    fits, ffits = {}, {}
    tasks = []
    for t in theories:
        label = t if isinstance(t, str) else getattr(t, "name", repr(t))
        try:
            th = _make_theory(t)
        except KeyError:
            fits[label] = TheoryFit(label, 4, f"theory {label!r} is not registered (available: "
                                    f"{sorted(THEORIES)})")
            continue
        except GranshearError as exc:
            fits[label] = TheoryFit(label, 4, f"theory {label!r} rejected its parameters: {exc}")
            continue
        name = th.name or label
        # NGF: its fluidity is the observable when the theory exposes it (Zhang & Kamrin)
        joint = fluctuations and ("fluctuation" in th.predicts or name == "ngf")
        tasks.append((name, th, joint, free.get(name)))
    kw = {"height": height, "inner_radius": inner_radius, "bin_width": bin_width, "loo": loo}

    def collect(name, pair):
        for fit in pair:
            if fit is None:
                continue
            (ffits if len(fit.observables) > 1 else fits)[name] = fit
            if progress is not None:
                progress(f"{name} ({'+'.join(fit.observables)}): {FIT_STATUS[fit.status]}, "
                         f"chi2/dof = {fit.chi2_dof:.3g}, {fit.seconds:.1f} s")

    jobs = max(1, min(int(jobs), len(tasks)))
    if jobs == 1:
        for name, th, joint, fr in tasks:
            collect(name, _fit_pair(th, prof, joint, fr, kw))
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [(name, pool.submit(_fit_pair, th, prof, joint, fr, kw))
                       for name, th, joint, fr in tasks]
            for name, fut in futures:
                collect(name, fut.result())
    data = {"y": prof.y.tolist(), "v": prof.v.tolist(), "dv": prof.dv.tolist(),
            "v_err": None if prof.v_err is None else prof.v_err.tolist(),
            "dv_err": None if prof.dv_err is None else prof.dv_err.tolist(),
            "fluctuation": prof.fluctuation, "n": prof.n}
    settings = {"height": height, "inner_radius": inner_radius,
                "theories": [t if isinstance(t, str) else repr(t) for t in theories],
                "fluctuation": fluctuation, "fluctuations": fluctuations,
                "free": {k: list(v) for k, v in free.items()}, "bin_width": bin_width,
                "loo": loo, "y_min": y_min, "y_max": y_max, "jobs": jobs}
    return CompareResult(fits, ffits, _rank(fits), _rank(ffits), data, settings,
                         list(prof.warnings), time.perf_counter() - t0)

