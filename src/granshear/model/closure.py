r"""The constitutive model of Bocquet et al. (2001), Sec. V.B, in grain units.

Grain units: ``d = m = 1``; stresses in units of the pressure ``P``;
temperatures in units of ``P / rho0``; speeds in units of
``c = (P / (m rho0))**0.5``.  The dimensionless temperature

.. math:: x = \rho_0 T / P = 1 - \rho/\rho_c

(equation of state, Eq. rhoT) is the single field of the model; ``s = x**0.5``
is the dimensionless RMS velocity fluctuation.  With it the transport
coefficients of Eqs. (transport) read

.. math::

    \eta = \bar\eta(x)\,\frac{m^{1/2}T^{1/2}}{d^2},\qquad
    \lambda = \frac{\lambda_0}{m^{1/2}d^2}\frac{P}{\rho_0 T^{1/2}},\qquad
    \epsilon T = \frac{\epsilon_0}{m^{1/2}d} P\,T^{1/2},

where ``eps0`` is the paper's rescaled loss coefficient (the constant
``rho_c / rho0`` it drops in Eq. (transport) is absorbed into it, as the paper
says).  Everything downstream needs the viscosity only through

.. math:: \psi(x) = \frac{1}{x\,\bar\eta(x)},\qquad \Psi(X) = \int_0^X \psi(x)\,dx,

which for the default crossover ``eta_bar = eta0/x + eta1/x**beta`` is
``psi = x**(beta-1) / (eta1 + eta0 x**(beta-1))`` (bounded by ``1/eta0``) and
``Psi`` has a closed form in the Gauss hypergeometric function.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np
from scipy import special

from ..errors import InvalidParameterError, NoFlowError
from ._quad import gauss_legendre, segment_coefficients, segment_eval, segment_nodes

__all__ = ["Closure", "COEFFICIENT_RANGES"]

PHI_MAX = 0.74048  # close packing of equal spheres, pi / (3 sqrt 2)


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        msg = f"{name} must be finite and > 0, got {value!r}"
        raise InvalidParameterError(msg)
    return v


#: accepted range of each coefficient: the kinetic-theory coefficients are numbers of
#: order one, and beyond these ranges the closed forms overflow (eta0 = 1e-300 raised an
#: OverflowError, beta = 1.005 one too, ell = 1e300 filled stderr with RuntimeWarnings):
#: a value outside is a typo or a unit mistake, refused with the range in the message
COEFFICIENT_RANGES = {"eta0": (1e-6, 1e6), "eta1": (1e-6, 1e6), "lambda0": (1e-6, 1e6),
                      "eps0": (1e-6, 1e6), "beta": (1.01, 25.0), "ell": (0.0, 1e6)}


def _within(name: str, value: float) -> None:
    lo, hi = COEFFICIENT_RANGES[name]
    v = float(value)
    if not lo <= v <= hi:
        why = ("a Kapitza length in d; a longer one is an adiabatic wall" if name == "ell"
               else "a dimensionless coefficient; kinetic theory gives numbers of order 1")
        msg = f"{name} = {v:g} is outside [{lo:g}, {hi:g}] ({why}); check the value"
        raise InvalidParameterError(msg)


@dataclass(frozen=True)
class Closure:
    r"""Dimensionless coefficients of the locally Newtonian model.

    Parameters
    ----------
    eta0 : float
        Enskog viscosity coefficient: ``eta_bar -> eta0 / x`` at intermediate
        density (large ``x``).
    eta1 : float
        Prefactor of the anomalous divergence ``eta_bar -> eta1 / x**beta``
        near random close packing (``x -> 0``).
    beta : float
        Exponent of that divergence; must exceed 1 (Enskog is 1; the paper's
        glass beads give 1.75; mode coupling 2.58).
    lambda0 : float
        Enskog conductivity coefficient.
    eps0 : float
        Loss coefficient (paper's Eq. transport, rescaled), proportional to
        ``1 - e**2``.
    restitution : float
        Coefficient of restitution ``e`` in (0, 1]; enters ``rho0``.
    phi_c : float
        Random close packing fraction, in (0, 0.74].
    ell : float
        Kapitza length ``ell = 2 ell_K`` of the moving wall, in grain diameters.
        Must exceed ``delta``: otherwise no heat enters and nothing flows (the
        paper's energy-balance condition).
    viscosity : callable, optional
        A user crossover ``eta_bar(x)`` (vectorised over arrays of ``x > 0``)
        with the two limits of Eq. (eta): ``x**beta eta_bar -> eta1`` as
        ``x -> 0`` and ``x eta_bar -> eta0`` as ``x -> inf``; checked to 1e-3.

    Notes
    -----
    ``delta = (2 lambda0 / (eps0 rho0 d^3))**0.5`` is the decay length of the
    temperature (Eq. delta); ``rho0 d^3 = (1+e)(pi/3)(rho_c d^3)**2`` with
    ``rho_c d^3 = 6 phi_c / pi``.
    """

    eta0: float = 1.0
    eta1: float = 1.0
    beta: float = 1.75
    lambda0: float = 1.0
    eps0: float = 0.03
    restitution: float = 0.9
    phi_c: float = 0.637
    ell: float = 6.0
    viscosity: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self):
        for name in ("eta0", "eta1", "lambda0", "eps0", "ell"):
            _positive(name, getattr(self, name))
            _within(name, getattr(self, name))
        beta = float(self.beta)
        if not math.isfinite(beta) or beta <= 1.0:
            msg = (f"beta must be > 1 (the viscosity must diverge faster than Enskog's "
                   f"1/(1 - rho/rho_c)), got {self.beta!r}")
            raise InvalidParameterError(msg)
        lo, hi = COEFFICIENT_RANGES["beta"]
        if not lo <= beta <= hi:
            msg = (f"beta must be in [{lo:g}, {hi:g}] (the paper's glass beads 1.75, mode "
                   f"coupling 2.58), got {self.beta!r}: nearer 1 the closed forms overflow "
                   f"(x^(1/(beta-1))), far above it the flow curve cannot be bracketed")
            raise InvalidParameterError(msg)
        e = float(self.restitution)
        if not (0.0 < e <= 1.0):
            msg = f"restitution must be in (0, 1], got {self.restitution!r}"
            raise InvalidParameterError(msg)
        phi = float(self.phi_c)
        if not (0.0 < phi <= 0.74):
            msg = f"phi_c must be in (0, 0.74] (random close packing is 0.637), got {self.phi_c!r}"
            raise InvalidParameterError(msg)
        if self.ell <= self.delta:
            msg = (f"ell = {self.ell:g} d <= delta = {self.delta:.6g} d: the Kapitza condition "
                   "then admits only T0 = 0, i.e. not enough energy enters at the wall to "
                   "balance dissipation and nothing flows (paper Sec. V.D.3); "
                   "increase ell or lambda0/eps0 so that ell > delta")
            raise NoFlowError(msg)
        if self.viscosity is not None:
            self._check_crossover()

    # ---------------------------------------------------------------- derived
    @property
    def rho_c_d3(self) -> float:
        """Random-close-packing number density ``rho_c d^3 = 6 phi_c / pi``."""
        return 6.0 * self.phi_c / math.pi

    @property
    def rho0d3(self) -> float:
        """``rho0 d^3 = (1+e)(pi/3)(rho_c d^3)^2`` of the equation of state (EOS2)."""
        return (1.0 + self.restitution) * math.pi / 3.0 * self.rho_c_d3**2

    @property
    def delta(self) -> float:
        """Temperature decay length ``(2 lambda0/(eps0 rho0 d^3))**0.5`` in d (Eq. delta)."""
        return math.sqrt(2.0 * self.lambda0 / (self.eps0 * self.rho0d3))

    @property
    def kappa(self) -> float:
        """``1 - delta**2/ell**2``, the fraction of the wall heat that is not lost (in (0,1))."""
        return 1.0 - (self.delta / self.ell) ** 2

    @property
    def mu_d(self) -> float:
        """Exact large-U friction ``sigma/P = (eta0 eps0 kappa / rho0 d^3)**0.5`` (Eq.
        solid_friction)."""
        return math.sqrt(self.eta0 * self.eps0 * self.kappa / self.rho0d3)

    @property
    def alpha(self) -> float:
        """Fluctuation-shear-rate exponent ``1/(2 beta - 1)`` (Eq. scaling_theo)."""
        return 1.0 / (2.0 * self.beta - 1.0)

    @property
    def U_c(self) -> float:
        """Crossover wall speed, where the two exact asymptotes of the flow curve cross.

        In units of ``(P/(m rho0))**0.5``; see :mod:`granshear.model.asymptotics`.
        """
        from .asymptotics import exact_limits

        return exact_limits(self).U_c

    def with_(self, **changes) -> "Closure":
        """A copy with some coefficients changed (validated again)."""
        return replace(self, **changes)

    def at_restitution(self, e: float) -> "Closure":
        r"""The same grains at another restitution ``e``, as the paper's Eq. (delta) reads.

        The Enskog loss coefficient is proportional to ``1 - e^2`` (Sec. V.A) and the
        paper's ``eps0`` is that coefficient times the dropped constant
        ``rho_c/rho0 \propto 1/(1+e)`` (Eq. transport); ``lambda0``, ``eta0``,
        ``eta1``, ``beta`` and the Kapitza length ``ell`` are kept.  So
        ``eps0(e) = eps0 (1 - e^2)(1 + e_ref) / ((1 - e_ref^2)(1 + e))`` and
        ``delta(e) = delta (1 - e_ref^2)^(1/2) / (1 - e^2)^(1/2)``: the ``(1+e)`` of
        ``rho0`` cancels, ``delta \propto (1 - e^2)^(-1/2)``.  Raises (as any closure
        does) when ``delta`` then reaches ``ell``: no flowing state.
        """
        e = float(e)
        if not (0 < e < 1):
            msg = (f"restitution must be in (0, 1) to rescale the loss (1 - e^2 = 0 "
                   f"has no loss), got {e!r}")
            raise InvalidParameterError(msg)
        e0 = float(self.restitution)
        if not e0 < 1:
            msg = "at_restitution needs a reference closure with restitution < 1"
            raise InvalidParameterError(msg)
        eps0 = self.eps0 * (1 - e * e) * (1 + e0) / ((1 - e0 * e0) * (1 + e))
        return replace(self, restitution=e, eps0=eps0)

    def as_dict(self) -> dict:
        """The coefficients as a plain dict (the crossover as its name)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "viscosity"}
        out["viscosity"] = "default" if self.viscosity is None else getattr(
            self.viscosity, "__name__", "user")
        return out

    # -------------------------------------------------------------- viscosity
    def eta_bar(self, x):
        """Reduced viscosity ``eta_bar(x)``, ``x = 1 - rho/rho_c > 0`` (Eq. visc_0)."""
        x = np.asarray(x, dtype=float)
        if self.viscosity is not None:
            return np.asarray(self.viscosity(x), dtype=float)
        return self.eta0 / x + self.eta1 / x**self.beta

    def psi(self, x):
        """``psi(x) = 1/(x eta_bar(x))``: reduced fluidity, bounded by ``1/eta0``."""
        x = np.asarray(x, dtype=float)
        if self.viscosity is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                out = 1.0 / (x * self.eta_bar(np.where(x > 0, x, 1.0)))
            return np.where(x > 0, out, 0.0)
        b = self.beta - 1.0
        xb = x**b
        return xb / (self.eta1 + self.eta0 * xb)

    def dpsi(self, x):
        """Derivative ``psi'(x)`` (analytic for the default crossover)."""
        x = np.asarray(x, dtype=float)
        if self.viscosity is not None:
            h = 1e-6 * np.maximum(x, 1e-300)
            lo = np.maximum(x - h, 0.0)
            return (self.psi(x + h) - self.psi(lo)) / (x + h - lo)
        b = self.beta - 1.0
        xb = x**b
        with np.errstate(divide="ignore", invalid="ignore"):
            out = self.eta1 * b * xb / (x * (self.eta1 + self.eta0 * xb) ** 2)
        return np.where(x > 0, out, 0.0 if b < 1 else (np.inf if b < 1 else 0.0))

    def Psi(self, X):
        """``Psi(X) = int_0^X psi(x) dx`` (exact; hypergeometric closed form by default).

        The default crossover gives
        ``Psi = X**beta / (beta (eta1 + eta0 X**(beta-1))) 2F1(1, 1; A + 1; w)``
        with ``A = beta/(beta-1)`` and ``w = eta0 X**(beta-1)/(eta1 + eta0 X**(beta-1))``.
        For ``1 <= Z = eta0 X**(beta-1)/eta1 <= 1e3`` the series converges
        slowly; there a cached piecewise Chebyshev table of ``Psi(X) eta0 / X`` in
        ``ln X`` (degree 20 per unit, built from the closed form) is used, and
        beyond it the convergent ``1/Z`` series.  A user crossover is integrated
        once by composite Gauss-Legendre quadrature in ``ln x`` (20 nodes per half
        unit) into a cached Chebyshev table of ``ln Psi``, continued by the two
        limits of Eq. (eta) beyond ``1e-14`` and ``1e14`` times the crossover
        point.
        """
        X = np.asarray(X, dtype=float)
        if self.viscosity is not None:
            return _psi_integral_user(self, X)
        return _psi_integral_default(self, X)

    def _Psi_quadrature(self, X, n: int = 160):
        """``Psi`` by Gauss-Legendre in ``ln x`` plus the analytic ``x**(beta-1)/eta1`` tail."""
        shape = np.shape(X)
        X = np.atleast_1d(np.asarray(X, dtype=float))
        out = np.zeros_like(X)
        pos = X > 0
        if not pos.any():
            return out.reshape(shape)
        Xp = X[pos]
        xc = (self.eta1 / self.eta0) ** (1.0 / (self.beta - 1.0))
        xmin = 1e-9 * np.minimum(Xp, xc)
        tail = xmin**self.beta / (self.beta * self.eta1)
        z0, z1 = np.log(xmin), np.log(Xp)
        t, w = gauss_legendre(n)
        z = z0[:, None] + (z1 - z0)[:, None] * t[None, :]
        xs = np.exp(z)
        out[pos] = tail + ((self.psi(xs) * xs) * w[None, :]).sum(axis=1) * (z1 - z0)
        return out.reshape(shape)

    def _check_crossover(self, tol: float = 1e-3):
        lo = np.array([1e-10, 1e-12])
        hi = np.array([1e10, 1e12])
        try:
            small = lo**self.beta * self.eta_bar(lo) / self.eta1
            large = hi * self.eta_bar(hi) / self.eta0
        except Exception as exc:  # noqa: BLE001 - user code
            msg = f"viscosity: the crossover function failed on an array of x: {exc}"
            raise InvalidParameterError(msg) from exc
        if not (np.all(np.isfinite(small)) and np.all(np.abs(small - 1) < tol)):
            msg = (f"viscosity: x**beta * eta_bar(x) must tend to eta1 = {self.eta1:g} as x -> 0 "
                   f"(Eq. eta, beta = {self.beta:g}); got {small * self.eta1} at x = {lo}")
            raise InvalidParameterError(msg)
        if not (np.all(np.isfinite(large)) and np.all(np.abs(large - 1) < tol)):
            msg = (f"viscosity: x * eta_bar(x) must tend to eta0 = {self.eta0:g} as x -> inf "
                   f"(Enskog limit, Eq. eta); got {large * self.eta0} at x = {hi}")
            raise InvalidParameterError(msg)
        xs = np.logspace(-8, 8, 161)
        eb = self.eta_bar(xs)
        if np.any(~np.isfinite(eb)) or np.any(eb <= 0):
            msg = "viscosity: eta_bar(x) must be finite and > 0 for all x > 0"
            raise InvalidParameterError(msg)


def _psi_integral_closed_form(c: Closure, X):
    beta, b = c.beta, c.beta - 1.0
    Xb = X**b
    denom = c.eta1 + c.eta0 * Xb
    w = c.eta0 * Xb / denom
    return X**beta / (beta * denom) * special.hyp2f1(1.0, 1.0, beta / b + 1.0, w)


_TABLE_DEGREE = 20
_Z_SERIES = 1e3  # beyond Z = r X^b = 1e3 the 1/Z series (6 terms) is exact to 1e-18


@lru_cache(maxsize=64)
def _psi_table(c: Closure):
    """Chebyshev table of ``Psi(X) eta0 / X`` in ``ln X`` for ``1 <= Z = r X^b <= 1e3``."""
    b = c.beta - 1.0
    r = c.eta0 / c.eta1
    z_lo = math.log(1.0 / r) / b
    z_hi = math.log(_Z_SERIES / r) / b
    n_seg = max(1, int(math.ceil(z_hi - z_lo)))
    edges = np.linspace(z_lo, z_hi, n_seg + 1)
    z = segment_nodes(edges, _TABLE_DEGREE)
    coef = segment_coefficients(_psi_integral_closed_form(c, np.exp(z)) * c.eta0 / np.exp(z))
    X_t = math.exp(z_hi)
    K_t = X_t - c.eta0 * float(_psi_integral_closed_form(c, np.array(X_t)))
    return edges, coef, X_t, K_t


def _psi_integral_default(c: Closure, X):
    """Default-crossover ``Psi``: closed form (Z < 1), table (Z <= 1e3), 1/Z series beyond."""
    X = np.asarray(X, dtype=float)
    out = np.empty(X.shape)
    b = c.beta - 1.0
    r = c.eta0 / c.eta1
    with np.errstate(divide="ignore"):
        lnX = np.log(X)
    Z = r * np.exp(b * lnX)
    low = Z < 1.0
    out[low] = _psi_integral_closed_form(c, X[low])
    edges, coef, X_t, K_t = _psi_table(c)
    mid = ~low & (Z <= _Z_SERIES)
    if mid.any():
        out[mid] = segment_eval(edges, coef, lnX[mid]) * X[mid] / c.eta0
    high = ~low & ~mid
    if high.any():
        # Psi = (X - K(X))/eta0, K(X) = int_0^X dx/(1 + r x^b)
        #     = K(X_t) + sum_n (-1)^(n-1) r^-n int_{X_t}^X x^(-n b) dx
        Xh = X[high]
        K = np.full(Xh.shape, K_t)
        for n in range(1, 7):
            p = 1.0 - n * b
            if abs(p) < 1e-12:
                term = np.log(Xh / X_t)
            else:
                term = (Xh**p - X_t**p) / p
            K += (-1.0) ** (n - 1) * r ** (-n) * term
        out[high] = (Xh - K) / c.eta0
    return out


_USER_SEG = 0.5      # segment width in ln x of the user-crossover table
_USER_SPAN = 14.0    # decades either side of the crossover point x_c


@lru_cache(maxsize=16)
def _user_table(c: Closure):
    """Cumulative ``Psi`` of a user crossover on Chebyshev nodes, as a ``ln Psi`` table."""
    xc = (c.eta1 / c.eta0) ** (1.0 / (c.beta - 1.0))
    z_lo = math.log(xc) - _USER_SPAN * math.log(10)
    z_hi = math.log(xc) + _USER_SPAN * math.log(10)
    edges = np.arange(z_lo, z_hi + _USER_SEG / 2, _USER_SEG)
    t, w = gauss_legendre(20)
    # Psi at the segment edges: analytic power-law tail below z_lo, then segment integrals
    a, b = edges[:-1], edges[1:]
    zz = a[:, None] + (b - a)[:, None] * t
    seg_int = (c.psi(np.exp(zz)) * np.exp(zz) * w).sum(axis=1) * (b - a)
    Psi_edge = np.concatenate([[math.exp(c.beta * z_lo) / (c.beta * c.eta1)],
                               math.exp(c.beta * z_lo) / (c.beta * c.eta1) + np.cumsum(seg_int)])
    # Psi at the Chebyshev nodes of each segment: edge value + partial integral
    zn = segment_nodes(edges, _TABLE_DEGREE)                            # (nseg, deg+1)
    zq = a[:, None, None] + (zn - a[:, None])[..., None] * t             # (nseg, deg+1, 20)
    part = (c.psi(np.exp(zq)) * np.exp(zq) * w).sum(axis=-1) * (zn - a[:, None])
    coef = segment_coefficients(np.log(Psi_edge[:-1, None] + part))
    return edges, coef, Psi_edge[0], Psi_edge[-1]


def _psi_integral_user(c: Closure, X):
    X = np.asarray(X, dtype=float)
    edges, coef, P_lo, P_hi = _user_table(c)
    out = np.zeros(X.shape)
    with np.errstate(divide="ignore"):
        z = np.log(X)
    below = (X > 0) & (z < edges[0])
    above = z >= edges[-1]
    mid = (X > 0) & ~below & ~above
    out[below] = P_lo * np.exp(c.beta * (z[below] - edges[0]))
    out[above] = P_hi + (X[above] - math.exp(edges[-1])) / c.eta0
    if mid.any():
        out[mid] = np.exp(segment_eval(edges, coef, z[mid]))
    return out
