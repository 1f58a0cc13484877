r"""Finite gap at constant pressure or constant volume, planar or annular.

Grain units (see :mod:`granshear.model.closure`).  Across the gap
``0 <= y <= H`` (``y`` from the moving wall) the steady equations are

.. math::

    s'' + \frac{c}{r}s' = \frac{1}{\delta^2}\left[s - \tau(r)\,s\,\psi(s^2)\right],
    \qquad r\frac{d\Omega}{dr} = -\mu(r)\,\rho_0d^3\,s\,\psi(s^2),

with ``s = (rho0 T/P)**0.5``, ``tau = rho0d3 mu^2/eps0``.  In the planar cell
``c = 0`` and ``mu`` (``= sigma_xy/P``) is constant; in the annular cell
(inner cylinder of radius ``R`` moving, ``r = R + y``) ``c = 1``, the torque
balance gives ``mu(r) = mu_w (R/r)^2`` and ``V = r Omega``.  Each wall has its
own temperature condition (:class:`Wall`): Kapitza ``-lambda dT/dn = R_K T``
(``s' = -s/ell`` at the moving wall, ``s' = +s/ell`` at the wall at rest),
zero flux, or a fixed temperature.  No slip at both walls.

Two independent solvers:

* ``"collocation"`` (default): Chebyshev collocation of ``s`` with the friction
  as an unknown, Newton with the analytic Jacobian; spectrally accurate, any
  wall pair, planar or annular.
* ``"first-integral"``: for the paper's pair (Kapitza at the moving wall, zero
  flux at rest) in the planar cell, the first integral
  ``delta^2 s'^2 = (x - x_H) - tau (Psi(x) - Psi(x_H))`` and the substitution
  ``s = s_H cosh(theta)`` turn ``H`` and ``U`` into two regular integrals over
  ``theta``, with ``tau`` explicit in the wall temperatures.  It scans the whole
  family of steady states, so it also counts them: a ``(U, H)`` with none or
  several says so.  Identical walls reduce exactly to the paper's pair on the
  half gap (symmetric states).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ..errors import ConvergenceError, InvalidParameterError
from ._quad import barycentric, cheb, clenshaw_curtis, gauss_legendre
from .closure import Closure, _within
from .validity import check_speeds, validity_summary, validity_warning

__all__ = ["Wall", "CellResult", "solve_cell", "cell_family"]


# --------------------------------------------------------------------- walls
@dataclass(frozen=True)
class Wall:
    """Temperature condition at one wall.

    Use :meth:`kapitza`, :meth:`adiabatic` or :meth:`temperature`.
    ``kind`` is ``"kapitza"`` (``value`` = Kapitza length ``ell`` in d, ``None``
    for the closure's), ``"adiabatic"`` (zero heat flux) or ``"temperature"``
    (``value`` = fixed ``rho0 T/P``).
    """

    kind: str
    value: float | None = None

    _KINDS = ("kapitza", "adiabatic", "temperature")

    def __post_init__(self):
        if self.kind not in self._KINDS:
            msg = f"Wall kind must be one of {self._KINDS}, got {self.kind!r}"
            raise InvalidParameterError(msg)
        v = self.value
        if self.kind == "temperature" and (v is None or not 0 < v <= 1e6):
            raise InvalidParameterError(
                f"Wall.temperature(x) needs a finite x = rho0 T/P in (0, 1e6] (a wall "
                f"condition like temperature:0.2), got {v!r}")
        if self.kind == "kapitza" and v is not None:
            if not v > 0:
                raise InvalidParameterError(
                    f"Wall.kapitza(ell) needs ell > 0 (grain diameters, e.g. kapitza:6), got "
                    f"{v!r}")
            _within("ell", v)

    @classmethod
    def kapitza(cls, ell: float | None = None) -> "Wall":
        """Kapitza wall, ``-lambda dT/dy = R_K T`` (``s' = -s/ell`` at the moving wall).

        ``ell`` in d; ``None`` takes the closure's.
        """
        return cls("kapitza", None if ell is None else float(ell))

    @classmethod
    def adiabatic(cls) -> "Wall":
        """Adiabatic wall: no heat flux, ``s'(y_w) = 0``."""
        return cls("adiabatic")

    @classmethod
    def temperature(cls, x: float) -> "Wall":
        """Wall at a fixed temperature ``x_w = rho0 T_w/P = x``."""
        return cls("temperature", float(x))

    @classmethod
    def parse(cls, text: str) -> "Wall":
        """``"kapitza"``, ``"kapitza:8"``, ``"adiabatic"``, ``"temperature:0.2"``."""
        kind, _, val = str(text).partition(":")
        kind = {"zero-flux": "adiabatic", "flux0": "adiabatic", "fixed": "temperature"}.get(
            kind, kind)
        try:
            value = float(val) if val else None
        except ValueError:
            msg = (f"wall {text!r}: {val!r} is not a number; use kapitza[:ELL] | adiabatic | "
                   "temperature:X")
            raise InvalidParameterError(msg) from None
        return cls(kind, value)

    def ell(self, closure: Closure) -> float:
        return closure.ell if self.value is None else self.value

    def __str__(self):
        return self.kind if self.value is None else f"{self.kind}:{self.value:g}"


PAPER_WALLS = (Wall.kapitza(), Wall.adiabatic())


# -------------------------------------------------------------------- result
@dataclass
class CellResult:
    """Steady state of a finite cell.

    Attributes
    ----------
    success : bool
    status : int
        0 converged; 1 no steady state; 2 solver did not converge.
    message : str
    U, height : float
        Wall speed (units ``(P/(m rho0))**0.5``, or of the reference pressure
        at constant volume) and gap (d).
    friction : float
        ``sigma/P`` at the moving wall.
    wall_temperature, rest_temperature : float
        ``rho0 T/P`` at the moving wall and at the wall at rest.
    y, temperature, fluctuation, velocity, density, packing_fraction, shear_rate : ndarray
        Profiles on the collocation points (``y`` increasing from the moving wall);
        :meth:`sample` interpolates them spectrally.
    energy : dict
        Budget per unit moving-wall area, units ``P (P/(m rho0))**0.5``: ``work``
        (``sigma U``), ``heating`` (``int sigma gamma``), ``dissipation``
        (``int eps T``), ``flux_in`` (heat entering at the moving wall),
        ``flux_out`` (leaving at the wall at rest), ``residual``
        (``(heating + flux_in - flux_out - dissipation)/dissipation``).
    n_states : int or None
        Number of steady states at this ``(U, H)`` (``None`` where not scanned).
    states : list of dict
        Friction and wall temperatures of every state found.
    pressure : float or None
        At constant volume: ``P`` in units of the reference pressure.
    grains_per_area : float
        ``int rho dy`` (grains per ``d^2`` of wall).
    warnings : list of str
        Lines the caller must show, e.g. where the state leaves the model's
        validity (``rho0 T/P >= 1``, packing fraction <= 0; see
        :mod:`granshear.model.validity` and :attr:`outside_validity`).
    """

    success: bool
    status: int
    message: str
    U: float
    height: float
    friction: float = math.nan
    wall_temperature: float = math.nan
    rest_temperature: float = math.nan
    y: np.ndarray = field(default_factory=lambda: np.empty(0))
    temperature: np.ndarray = field(default_factory=lambda: np.empty(0))
    fluctuation: np.ndarray = field(default_factory=lambda: np.empty(0))
    velocity: np.ndarray = field(default_factory=lambda: np.empty(0))
    density: np.ndarray = field(default_factory=lambda: np.empty(0))
    packing_fraction: np.ndarray = field(default_factory=lambda: np.empty(0))
    shear_rate: np.ndarray = field(default_factory=lambda: np.empty(0))
    energy: dict = field(default_factory=dict)
    n_states: int | None = None
    states: list = field(default_factory=list)
    pressure: float | None = None
    grains_per_area: float = math.nan
    walls: tuple = PAPER_WALLS
    inner_radius: float | None = None
    method: str = "collocation"
    diagnostics: dict = field(default_factory=dict)
    pressure_profile: np.ndarray | None = None
    warnings: list = field(default_factory=list)

    @property
    def outside_validity(self) -> np.ndarray:
        """Per collocation point: ``rho0 T/P >= 1`` (packing fraction <= 0) there."""
        with np.errstate(invalid="ignore"):
            return np.asarray(self.packing_fraction, dtype=float) <= 0.0

    def sample(self, y, quantity: str = "temperature"):
        """Spectral (barycentric) interpolation of a profile at distances ``y``."""
        y = np.asarray(y, dtype=float)
        vals = getattr(self, quantity)
        return barycentric(self.y, vals, y)

    def summary(self) -> dict:
        return {"success": self.success, "status": self.status, "message": self.message,
                "U": self.U, "height": self.height, "friction": self.friction,
                "wall_temperature": self.wall_temperature,
                "rest_temperature": self.rest_temperature, "n_states": self.n_states,
                "states": self.states, "pressure": self.pressure,
                "grains_per_area": self.grains_per_area, "energy": self.energy,
                "walls": [str(w) for w in self.walls], "inner_radius": self.inner_radius,
                "method": self.method, "diagnostics": self.diagnostics,
                "warnings": self.warnings}


# ------------------------------------------------------ first-integral family
def _Q(closure: Closure, X, XH):
    """Difference quotient ``(Psi(X) - Psi(XH))/(X - XH)`` without cancellation."""
    X, XH = np.broadcast_arrays(np.asarray(X, float), np.asarray(XH, float))
    out = np.empty(X.shape)
    far = (X - XH) > 0.5 * XH
    out[far] = (closure.Psi(X[far]) - closure.Psi(XH[far])) / (X[far] - XH[far])
    near = ~far
    if near.any():
        u, w = gauss_legendre(16)
        a, b = XH[near], X[near]
        out[near] = (closure.psi(a[:, None] + (b - a)[:, None] * u) * w).sum(-1)
    return out


def _family_integrals(closure: Closure, X0, rho, ell, n=64):
    """``H``, ``U`` and ``tau`` of the paper-pair state with wall temperatures X0, rho X0."""
    X0 = np.asarray(X0, float)
    rho = np.asarray(rho, float)
    kap = 1.0 - (closure.delta / ell) ** 2
    XH = rho * X0
    tau = X0 * (kap - rho) / (closure.Psi(X0) - closure.Psi(XH))
    Theta = np.arccosh(1.0 / np.sqrt(rho))
    t, w = gauss_legendre(n)
    th = Theta[..., None] * t
    Xn = XH[..., None] * np.cosh(th) ** 2
    q = _Q(closure, Xn, np.broadcast_to(XH[..., None], Xn.shape))
    root = np.sqrt(1.0 - tau[..., None] * q)
    H = closure.delta * Theta * (w / root).sum(-1)
    sn = np.sqrt(Xn)
    mu = np.sqrt(tau * closure.eps0 / closure.rho0d3)
    U = mu * closure.rho0d3 * closure.delta * Theta * (sn * closure.psi(Xn) / root * w).sum(-1)
    return H, U, tau


def _rho_for_height(closure: Closure, X0, height, ell, iters=40, n=64, tol=1e-14):
    """Solve ``H(X0, rho) = height`` for rho in (0, kappa) (vectorised, bracketed Newton).

    ``H`` decreases with ``rho`` and ``H >= delta arccosh(rho**-0.5)``, which
    brackets the root.  Returns NaN where ``height`` is below the family's
    minimum ``delta artanh(delta/ell)`` (no monotone state exists).
    """
    X0 = np.atleast_1d(np.asarray(X0, float))
    kap = 1.0 - (closure.delta / ell) ** 2
    Hmin = closure.delta * math.atanh(closure.delta / ell)
    if height <= Hmin:
        return np.full(X0.shape, np.nan)
    lnh = math.log(height)
    a = np.full(X0.shape, -2.0 * math.log(math.cosh(height / closure.delta)))  # H(a) >= height
    b = np.full(X0.shape, math.log(kap) + math.log1p(-1e-13))                   # H(b) <= height
    m = 0.5 * (a + b)
    h = 1e-7
    for _ in range(iters):
        Hm, _, _ = _family_integrals(closure, np.concatenate([X0, X0]),
                                     np.exp(np.concatenate([m, m + h])), ell, n=n)
        f = np.log(Hm[: len(m)]) - lnh
        fp = (np.log(Hm[len(m):]) - lnh - f) / h
        a = np.where(f >= 0, m, a)
        b = np.where(f >= 0, b, m)
        with np.errstate(divide="ignore", invalid="ignore"):
            new = m - f / fp
        inside = np.isfinite(new) & (new > a) & (new < b)
        new = np.where(inside, new, 0.5 * (a + b))
        done = np.abs(new - m) < tol
        m = new
        if np.all(done):
            break
    return np.exp(m)


def _refine_state(closure: Closure, U, height, ell, X0, rho, iters=30):
    """Newton on ``(ln X0, ln rho)`` for ``H = height``, ``U = U`` (finite-difference Jacobian)."""
    z = np.array([math.log(X0), math.log(rho)])
    target = np.array([math.log(height), math.log(U)])
    h = 1e-7
    kap = 1.0 - (closure.delta / ell) ** 2
    for _ in range(iters):
        pts = np.array([z, z + [h, 0.0], z + [0.0, h]])
        H, Uv, _ = _family_integrals(closure, np.exp(pts[:, 0]), np.exp(pts[:, 1]), ell)
        F = np.log(np.array([H, Uv])).T - target   # rows: points; cols: equations
        J = ((F[1:] - F[0]) / h).T
        step = np.linalg.solve(J, -F[0])
        lam = 1.0
        while z[1] + lam * step[1] >= math.log(kap):
            lam *= 0.5
        z = z + lam * step
        if np.max(np.abs(lam * step)) < 1e-13:
            break
    return math.exp(z[0]), math.exp(z[1])


def cell_family(closure: Closure, height: float, X0, *, ell: float | None = None,
                n: int = 64, tol: float = 1e-14):
    """The paper-pair steady states of a planar gap, parametrised by the wall temperature.

    Returns ``(U, friction, rest_temperature)`` arrays for wall temperatures
    ``X0`` (``rho0 T0/P``); NaN where the gap admits no state.
    """
    ell = closure.ell if ell is None else ell
    X0 = np.atleast_1d(np.asarray(X0, float))
    rho = _rho_for_height(closure, X0, height, ell, n=n, tol=tol)
    ok = np.isfinite(rho)
    U = np.full(X0.shape, np.nan)
    mu = np.full(X0.shape, np.nan)
    if ok.any():
        _, Uo, tau = _family_integrals(closure, X0[ok], rho[ok], ell, n=n)
        U[ok] = Uo
        mu[ok] = np.sqrt(tau * closure.eps0 / closure.rho0d3)
    return U, mu, rho * X0


def _scan_states(closure: Closure, U, height, ell):
    """All paper-pair states of ``(U, height)``: list of (X0, rho) roots."""
    Hmin = closure.delta * math.atanh(closure.delta / ell)
    if height <= Hmin:
        return [], Hmin
    # centre the grid on the semi-infinite asymptotes (no inversion: U(x0) may fold)
    from .asymptotics import exact_limits

    L = exact_limits(closure)
    x_guess = max(L.zeta_W * U**L.T_exponent, L.zeta_d * U**2)
    lo, hi = math.log(x_guess) - 6.0, math.log(x_guess) + 6.0
    for _ in range(8):
        # coarse, cheap pass (1/2 step in ln x0, 32 nodes, 1e-9 in rho) to find crossings;
        # every crossing is then refined with the full rule
        z = np.linspace(lo, hi, int(round(2 * (hi - lo))) + 1)
        Ug, _, XHg = cell_family(closure, height, np.exp(z), ell=ell, n=32, tol=1e-9)
        f = np.log(Ug) - math.log(U)
        if f[0] < 0 < f[-1] or not np.all(np.isfinite(f)):
            break
        lo, hi = (lo - 6.0, hi) if f[0] > 0 else (lo, hi + 6.0)
    roots = []
    sign_change = np.nonzero(np.sign(f[:-1]) * np.sign(f[1:]) < 0)[0]
    rho_g = XHg / np.exp(z)
    for i in sign_change:
        w = f[i] / (f[i] - f[i + 1])   # linear interpolation between grid points
        X0 = math.exp(z[i] + w * (z[i + 1] - z[i]))
        rho = math.exp(math.log(rho_g[i]) + w * (math.log(rho_g[i + 1]) - math.log(rho_g[i])))
        roots.append(_refine_state(closure, U, height, ell, X0, rho))
    return roots, Hmin


def _family_profile(closure: Closure, X0, rho, ell, height, y):
    """``s(y)`` of a paper-pair state, from the theta parametrisation (for initial guesses)."""
    XH = rho * X0
    kap = 1.0 - (closure.delta / ell) ** 2
    tau = X0 * (kap - rho) / (closure.Psi(np.array(X0)) - closure.Psi(np.array(XH)))
    Theta = math.acosh(1.0 / math.sqrt(rho))
    th = np.linspace(0.0, Theta, 400)
    X = XH * np.cosh(th) ** 2
    integrand = 1.0 / np.sqrt(1.0 - tau * _Q(closure, X, np.full_like(X, XH)))
    dist = closure.delta * np.concatenate(
        [[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(th))])
    dist *= height / dist[-1]  # from the wall at rest
    s = np.sqrt(X)
    return np.interp(height - y, dist, s)


# ---------------------------------------------------------------- collocation
class _Collocation:
    """Chebyshev collocation for ``(s_j, mu_w)`` with analytic Jacobian."""

    def __init__(self, closure, height, walls, inner_radius, n):
        self.c = closure
        self.H = height
        self.walls = walls
        self.R = inner_radius
        x, D = cheb(n)
        self.y = height * (1.0 - x) / 2.0            # increasing from 0 to H
        self.D = -(2.0 / height) * D
        self.D2 = self.D @ self.D
        self.w = clenshaw_curtis(n) * height / 2.0
        if inner_radius is None:
            self.curv = np.zeros_like(self.y)
            self.tau_shape = np.ones_like(self.y)
            self.u_weight = np.ones_like(self.y)
            self.area = np.ones_like(self.y)
        else:
            r = inner_radius + self.y
            self.curv = 1.0 / r
            self.tau_shape = (inner_radius / r) ** 4
            self.u_weight = (inner_radius / r) ** 3
            self.area = r / inner_radius
        self.k_tau = closure.rho0d3 / closure.eps0

    def residual(self, s, mu, U):
        c = self.c
        ds = self.D @ s
        X = s * s
        psi = c.psi(X)
        tau = self.k_tau * mu**2 * self.tau_shape
        F = self.D2 @ s + self.curv * ds - (s - tau * s * psi) / c.delta**2
        F[0] = self._bc(self.walls[0], s[0], ds[0], +1)
        F[-1] = self._bc(self.walls[1], s[-1], ds[-1], -1)
        g = U - mu * c.rho0d3 * np.dot(self.w, s * psi * self.u_weight)
        return np.append(F, g)

    def _bc(self, wall, s, ds, side):
        if wall.kind == "kapitza":
            return ds + side * s / wall.ell(self.c)
        if wall.kind == "adiabatic":
            return ds
        return s - math.sqrt(wall.value)

    def jacobian(self, s, mu):
        c = self.c
        n = len(s)
        X = s * s
        psi = c.psi(X)
        dpsi = c.dpsi(X)
        tau = self.k_tau * mu**2 * self.tau_shape
        J = np.zeros((n + 1, n + 1))
        J[:n, :n] = self.D2 + self.curv[:, None] * self.D
        J[np.arange(n), np.arange(n)] -= (1.0 - tau * (psi + 2 * X * dpsi)) / c.delta**2
        J[:n, n] = 2.0 * tau / mu * s * psi / c.delta**2
        for row, wall, side in ((0, self.walls[0], +1), (n - 1, self.walls[1], -1)):
            J[row, :] = 0.0
            if wall.kind == "temperature":
                J[row, row] = 1.0
            else:
                J[row, :n] = self.D[row]
                if wall.kind == "kapitza":
                    J[row, row] += side / wall.ell(c)
        J[n, :n] = -mu * c.rho0d3 * self.w * self.u_weight * (psi + 2 * X * dpsi)
        J[n, n] = -c.rho0d3 * np.dot(self.w, s * psi * self.u_weight)
        return J

    def rounding_floor(self, s, mu, U):
        """Per-equation size of the rounding error of :meth:`residual` at ``(s, mu)``.

        Machine epsilon times the sum of the absolute values of the terms each
        equation is made of (``|D2| |s|`` etc.), so that a residual within a
        small multiple of it is as converged as floating point allows, whatever
        the scale of ``U`` or the conditioning of the Jacobian.
        """
        c = self.c
        X = s * s
        psi = c.psi(X)
        tau = self.k_tau * mu**2 * self.tau_shape
        a = np.abs(s)
        ads = np.abs(self.D) @ a
        f = (np.abs(self.D2) @ a + np.abs(self.curv) * ads
             + (a + np.abs(tau * s * psi)) / c.delta**2)
        f[0] = ads[0] + a[0]
        f[-1] = ads[-1] + a[-1]
        g = abs(U) + abs(mu) * c.rho0d3 * np.dot(self.w, np.abs(s * psi * self.u_weight))
        return np.finfo(float).eps * np.append(f, g)

    def solve(self, s, mu, U, tol=1e-12, maxiter=60, floor_factor=16.0):
        """Damped Newton on ``(s, mu)``.

        Converged when the step is below ``tol`` relative to the unknowns.  Where
        that test never passes because the residual already sits at its rounding
        floor (every equation within ``floor_factor`` times :meth:`rounding_floor`;
        converged residuals measure 1-2 floors) and the steps are rounding noise --
        ill-conditioned states, condition numbers up to 1e16 near the minimum gap and
        at tiny U -- the state with the smallest residual at the floor is returned
        instead of a failure.
        """
        F = self.residual(s, mu, U)
        norm = np.linalg.norm(F)
        best = None  # (norm, s, mu, it) of the best state at the rounding floor

        def at_floor(F, s, mu):
            return bool(np.all(np.abs(F) <= floor_factor * self.rounding_floor(s, mu, U)))

        if at_floor(F, s, mu):
            best = (norm, s, mu, 0)
        for it in range(1, maxiter + 1):
            J = self.jacobian(s, mu)
            try:
                step = np.linalg.solve(J, -F)
            except np.linalg.LinAlgError as exc:
                if best is not None:
                    return best[1], best[2], best[3], best[0]
                raise ConvergenceError(f"collocation Jacobian singular: {exc}") from exc
            lam = 1.0
            while True:
                s_new = s + lam * step[:-1]
                mu_new = mu + lam * step[-1]
                if np.all(s_new > 0) and mu_new > 0:
                    F_new = self.residual(s_new, mu_new, U)
                    n_new = np.linalg.norm(F_new)
                    if n_new < (1 - 1e-4 * lam) * norm or at_floor(F_new, s_new, mu_new):
                        break
                lam *= 0.5
                if lam < 1e-8:
                    if best is not None:
                        return best[1], best[2], best[3], best[0]
                    raise ConvergenceError(
                        f"collocation Newton stalled at residual {norm:.3g} after {it} steps")
            s, mu, F, norm = s_new, mu_new, F_new, n_new
            if at_floor(F, s, mu) and (best is None or norm < best[0]):
                best = (norm, s, mu, it)
            if np.max(np.abs(lam * step)) < tol * max(1.0, np.max(np.abs(s))):
                return s, mu, it, norm
        if best is not None:
            return best[1], best[2], best[3], best[0]
        raise ConvergenceError(f"collocation Newton did not converge in {maxiter} steps "
                               f"(residual {norm:.3g}, "
                               f"{np.max(np.abs(F) / self.rounding_floor(s, mu, U)):.3g} times "
                               "its rounding floor)")


# ------------------------------------------------------------------ public API
def _check_inputs(U, height, walls, inner_radius, n):
    try:
        U = float(U)
        height = float(height)
    except (TypeError, ValueError):
        raise InvalidParameterError("U and height must be numbers") from None
    U = check_speeds(U)
    if not math.isfinite(height) or height <= 0:
        raise InvalidParameterError(f"height must be finite and > 0 (gap in d), got {height!r}")
    if len(walls) != 2 or not all(isinstance(w, Wall) for w in walls):
        raise InvalidParameterError("walls must be a pair (moving, rest) of Wall objects")
    if inner_radius is not None:
        inner_radius = float(inner_radius)
        if not math.isfinite(inner_radius) or inner_radius <= 0:
            raise InvalidParameterError(
                f"inner_radius must be finite and > 0 (cylinder radius in d), got "
                f"{inner_radius!r}")
    if n < 8:
        raise InvalidParameterError(f"n (collocation order) must be >= 8, got {n}")
    return U, height, inner_radius


_TWO_BANDS = ("; identical walls: two shear bands, one at each wall, meeting at the midplane "
              "(no single band)")

#: widest gap, in units of delta, the finite cell is solved for: beyond it the
#: temperature at the wall at rest is below exp(-2 * 25) ~ 2e-22 of the wall's,
#: underflowing the collocation; the cell is then the semi-infinite one
MAX_HEIGHT_OVER_DELTA = 25.0


def _check_height(closure, height):
    hmax = MAX_HEIGHT_OVER_DELTA * closure.delta
    if height > hmax:
        msg = (f"height {height:g} d is wider than {MAX_HEIGHT_OVER_DELTA:g} delta = "
               f"{hmax:.4g} d, "
               "where the finite cell equals the semi-infinite one to 1e-22; use a smaller "
               "height or the semi-infinite profile (granshear model profile)")
        raise InvalidParameterError(msg)


def _default_order(closure, height):
    return int(min(160, max(48, 8 * math.ceil(3 * height / closure.delta))))


def _finish(closure, col, s, mu, U, height, walls, inner_radius, it, res, extra):
    c = closure
    X = s * s
    psi = c.psi(X)
    mu_r = mu * col.tau_shape**0.5      # local sigma/P (annular: (R/r)^2)
    gamma_loc = -mu_r * c.rho0d3 * s * psi  # r dOmega/dr (planar: dV/dy)
    # velocity by spectral integration of the angular velocity (planar: of V)
    f = gamma_loc / (1.0 if inner_radius is None else (inner_radius + col.y))
    coef = np.polynomial.chebyshev.chebfit(2 * col.y / height - 1, f, len(s) - 1)
    icoef = np.polynomial.chebyshev.chebint(coef, lbnd=1.0) * height / 2.0
    G = np.polynomial.chebyshev.chebval(2 * col.y / height - 1, icoef)  # int_H^y f
    if inner_radius is None:
        V = G
    else:
        V = (inner_radius + col.y) * G
    ds = col.D @ s
    k = 2 * c.lambda0 / c.rho0d3
    heating = float(np.dot(col.w, mu_r * (-gamma_loc) * col.area))
    dissipation = float(np.dot(col.w, c.eps0 * s * col.area))
    flux_in = float(-k * ds[0])
    flux_out = float(-k * ds[-1] * col.area[-1])
    work = mu * U
    energy = {"work": work, "heating": heating, "dissipation": dissipation,
              "flux_in": flux_in, "flux_out": flux_out,
              "residual": (heating + flux_in - flux_out - dissipation) / dissipation,
              "work_minus_heating": (work - heating) / dissipation}
    N = float(np.dot(col.w, c.rho_c_d3 * (1 - X) * col.area))
    diag = {"newton_iterations": it, "residual_norm": res, "order": len(s) - 1,
            "unphysical": bool(X.max() >= 1.0),
            "outside_validity": validity_summary(X, col.y), **extra}
    warn = validity_warning(X, col.y, what="cell state")
    return CellResult(
        warnings=[warn] if warn else [], success=True, status=0, message="converged", U=U,
        height=height, friction=mu,
        wall_temperature=float(X[0]), rest_temperature=float(X[-1]), y=col.y,
        temperature=X, fluctuation=s, velocity=V, density=c.rho_c_d3 * (1 - X),
        packing_fraction=c.phi_c * (1 - X), shear_rate=gamma_loc, energy=energy,
        grains_per_area=N, walls=tuple(walls), inner_radius=inner_radius, diagnostics=diag)


def _initial_guess(closure, col, U, height, walls, roots, ell0):
    if roots:
        X0, rho = roots[0]
        s = _family_profile(closure, X0, rho, ell0, height, col.y)
        tau = X0 * (1 - (closure.delta / ell0) ** 2 - rho) / (
            closure.Psi(np.array(X0)) - closure.Psi(np.array(rho * X0)))
        return s, math.sqrt(tau * closure.eps0 / closure.rho0d3)
    from .semi_infinite import profile as semi_profile

    p = semi_profile(closure, U, col.y)
    s = p.fluctuation.copy()
    if walls[1].kind == "kapitza":  # mirror: hot at both walls
        s = np.maximum(s, s[::-1])
    elif walls[1].kind == "temperature":
        s = s + (math.sqrt(walls[1].value) - s[-1]) * col.y / height
    if walls[0].kind == "temperature":
        s = s * math.sqrt(walls[0].value) / s[0]
    return np.maximum(s, 1e-8), p.friction


def solve_cell(closure: Closure, U: float, height: float, *, walls=PAPER_WALLS,
               inner_radius: float | None = None, grains_per_area: float | None = None,
               n: int | None = None, method: str = "collocation", scan: bool = True,
               state: int = 0, body_force: float = 0.0) -> CellResult:
    r"""Steady state of a finite gap ``height`` sheared at speed ``U``.

    Parameters
    ----------
    closure : Closure
    U : float
        Moving-wall speed.  At constant pressure in units of
        ``(P/(m rho0))**0.5``; with ``grains_per_area`` in units of
        ``(P_ref/(m rho0))**0.5`` for an arbitrary reference pressure, and the
        result's ``pressure`` and stresses are in units of ``P_ref``.
    height : float
        Gap ``H`` in grain diameters.
    walls : (Wall, Wall)
        Conditions at the moving wall and at the wall at rest.  Default the
        paper's pair: Kapitza (the closure's ``ell``) and zero flux.
    inner_radius : float, optional
        Annular cell: radius of the moving inner cylinder in d (the wall at
        rest is the outer cylinder at ``inner_radius + height``).
    grains_per_area : float, optional
        Constant volume: grains per ``d^2`` of wall, ``int rho dy``; the
        pressure is then found.
    n : int, optional
        Collocation order (default from ``height/delta``, 48-160).
    method : {"collocation", "first-integral"}
        ``"first-integral"`` only for the paper's planar pair (or identical
        Kapitza walls); ``"collocation"`` for any case.
    scan : bool
        Count the steady states with the first-integral family where it applies.
    state : int
        Which state to return when several exist (ordered by wall temperature).
    body_force : float
        Planar cell with a body force ``g`` per grain mass pointing toward the
        wall at rest (negative: toward the moving wall), as gravity in a
        layer: ``dP/dy = rho m g``.  In units of ``P_H/(m d^2 ...)``, i.e. the
        dimensionless ``G = m g d / (P_H d^3)`` with ``P_H`` the pressure at the
        wall at rest, which is the pressure unit of the result (speeds in
        ``(P_H/(m rho0))**0.5``).  The result carries ``pressure_profile``
        (``P(y)/P_H``); ``temperature`` is then ``rho0 T/P_H`` and density and
        packing use the local ``rho0 T/P(y)``.

    Returns
    -------
    CellResult
    """
    walls = tuple(walls)
    U, height, inner_radius = _check_inputs(U, height, walls, inner_radius, 8 if n is None else n)
    _check_height(closure, height)
    n = _default_order(closure, height) if n is None else int(n)
    if method not in ("collocation", "first-integral"):
        raise InvalidParameterError(
            f"method must be 'collocation' or 'first-integral', got {method!r}")
    body_force = float(body_force)
    if not math.isfinite(body_force):
        raise InvalidParameterError(f"body_force must be finite, got {body_force!r}")
    if body_force != 0.0:
        if inner_radius is not None or grains_per_area is not None:
            raise InvalidParameterError(
                "body_force is implemented for the planar cell at constant pressure only "
                "(drop inner_radius / grains_per_area)")
        return _solve_body_force(closure, U, height, walls, n, body_force)
    if grains_per_area is not None:
        return _constant_volume(closure, U, height, walls, inner_radius, grains_per_area, n)

    # exact family for the paper pair / identical Kapitza walls (planar)
    paper_pair = walls[0].kind == "kapitza" and walls[1].kind == "adiabatic"
    symmetric = walls[0].kind == "kapitza" and walls[1] == walls[0]
    family_ok = (paper_pair or symmetric)
    roots, n_states, Hmin = [], None, None
    ell0 = walls[0].ell(closure) if walls[0].kind == "kapitza" else closure.ell
    fam_H, fam_U = (height / 2, U / 2) if symmetric else (height, U)
    if family_ok and ell0 <= closure.delta:
        return CellResult(False, 1, f"no steady state: Kapitza length {ell0:g} <= delta = "
                          f"{closure.delta:.4g} (not enough heat enters at the moving wall)",
                          U, height, walls=walls, n_states=0, inner_radius=inner_radius)
    if family_ok and (scan or method == "first-integral"):
        roots, Hmin = _scan_states(closure, fam_U, fam_H, ell0)
        n_states = len(roots)
        if not roots and inner_radius is None:
            why = (f"gap below the minimum {2 * Hmin if symmetric else Hmin:.4g} d = "
                   f"{'2 ' if symmetric else ''}delta artanh(delta/ell) for which the wall heat "
                   "can be dissipated" if fam_H <= Hmin else "no state reaches this wall speed")
            return CellResult(False, 1, f"no steady state at U = {U:g}, H = {height:g}: {why}",
                              U, height, walls=walls, n_states=0, inner_radius=inner_radius)
    states = []
    for X0, rho in roots:
        Uf, muf, XHf = cell_family(closure, fam_H, np.array([X0]), ell=ell0)
        if symmetric:  # the family's far end is the midplane; the wall at rest mirrors X0
            states.append({"friction": float(muf[0]), "wall_temperature": X0,
                           "rest_temperature": X0, "midplane_temperature": float(XHf[0])})
        else:
            states.append({"friction": float(muf[0]), "wall_temperature": X0,
                           "rest_temperature": float(XHf[0])})
    if roots and not 0 <= state < len(roots):
        raise InvalidParameterError(f"state must be in [0, {len(roots) - 1}], got {state}")
    if roots:
        roots = [roots[state]] + [r for i, r in enumerate(roots) if i != state]

    if method == "first-integral":
        if not family_ok or inner_radius is not None:
            raise InvalidParameterError(
                "method='first-integral' applies to the planar cell with the paper's walls "
                "(kapitza, adiabatic) or identical Kapitza walls; use 'collocation'")
        # profiles from the exact theta parametrisation, evaluated on collocation points
        col = _Collocation(closure, height, walls, None, n)
        X0, rho = roots[0]
        yy = col.y if not symmetric else np.minimum(col.y, height - col.y)
        s = _family_profile(closure, X0, rho, ell0, fam_H, yy)
        res = _finish(closure, col, s, states[state]["friction"], U, height, walls, None,
                      0, math.nan, {})
        res.method = "first-integral"
        res.friction = states[state]["friction"]
        res.wall_temperature = X0
        res.rest_temperature = states[state]["rest_temperature"]
        res.n_states, res.states = n_states, states
        res.message = "exact first-integral family (profiles sampled by trapezoid, ~1e-4)"
        if symmetric:
            res.message += _TWO_BANDS
        return res

    col = _Collocation(closure, height, walls, inner_radius, n)
    s, mu = _initial_guess(closure, col, U, fam_H if symmetric else height, walls,
                           [] if symmetric else roots, ell0)
    if symmetric and roots:
        X0, rho = roots[0]
        yy = np.minimum(col.y, height - col.y)
        s = _family_profile(closure, X0, rho, ell0, height / 2, yy)
        mu = states[state]["friction"]
    try:
        s, mu, it, resn = col.solve(s, mu, U)
    except ConvergenceError as exc:
        return CellResult(False, 2, str(exc), U, height, walls=walls, n_states=n_states,
                          states=states, inner_radius=inner_radius)
    extra = {}
    if roots and inner_radius is None:
        extra["first_integral_friction"] = states[state]["friction"]
        extra["solver_agreement"] = abs(mu / states[state]["friction"] - 1)
    out = _finish(closure, col, s, mu, U, height, walls, inner_radius, it, resn, extra)
    out.n_states, out.states = n_states, states
    if n_states is None:
        out.message = "converged (number of steady states not scanned for this wall pair)"
    elif inner_radius is not None:
        out.message = (f"converged; the steady states of this annular cell (inner radius "
                       f"{inner_radius:g} d) are not counted (no scan with curvature); the "
                       f"planar cell of the same gap has {n_states} steady "
                       f"state{'s' if n_states != 1 else ''}")
        out.n_states = None
    elif n_states > 1:
        out.message = f"converged; {n_states} steady states at this (U, H), returned #{state}"
    if symmetric and inner_radius is None:
        out.message += _TWO_BANDS
    if out.warnings:
        out.message += "; outside the model's validity near the moving wall (see warnings)"
    detached = None if symmetric else _detached_band(closure, out, walls, height)
    if detached:
        out.warnings.append(detached)
        out.message += "; the shear band is detached from the moving wall (see warnings)"
    return out


def _detached_band(closure, out, walls, height):
    """A warning if, in a gap wider than 4 delta, the flow is not a band at the moving wall.

    With a Kapitza length far above delta the moving wall is nearly adiabatic, the band's
    position is not fixed by the walls, and the solver can land on a band in mid-gap (at
    ell = 1e3 d, U = 0.05, H = 40 d: friction 0.85) or on uniform shear at one temperature
    (ell = 1e5 d: 1.06), where the band at the wall gives 0.63.
    """
    if walls[0].kind == "temperature" or walls[1].kind == "temperature":
        return None  # a hot wall at rest can legitimately hold the band
    if height <= 4.0 * closure.delta:
        return None  # a narrow gap has a nearly uniform temperature (the paper's Fig. 7)
    y = np.linspace(0.0, height, 401)
    T = np.asarray(out.sample(y, "temperature"), float)
    if not np.all(np.isfinite(T)) or (T[0] >= 0.5 * T.max() and T[0] > 10.0 * T[-1]):
        return None
    i = int(np.argmax(T))
    where = (f"is nearly uniform (rho0 T/P = {T[0]:.3g} at the moving wall, {T[-1]:.3g} at "
             "the wall at rest)" if T.max() < 2.0 * T.min() else
             f"peaks at y = {y[i]:.3g} d, away from the moving wall ({T[i]:.3g} there, "
             f"{T[0]:.3g} at the moving wall)")
    return (f"the temperature {where}: the moving wall (ell = {walls[0].ell(closure):g} d, "
            f"delta = {closure.delta:.3g} d) does not pin the shear band there, so this is "
            "one of several steady states; the band at the moving wall is the paper's (use "
            "an ell of a few delta)")


def _constant_volume(closure, U, height, walls, inner_radius, N, n):
    N = float(N)
    Nmax = closure.rho_c_d3 * height * (1 if inner_radius is None else
                                        1 + height / (2 * inner_radius))
    if not (0 < N < Nmax):
        raise InvalidParameterError(
            f"grains_per_area must be in (0, {Nmax:.6g}) (random close packing fills the gap "
            f"at {Nmax:.6g} grains per d^2), got {N!r}")

    cache = {}

    def count(lnu):
        r = solve_cell(closure, math.exp(lnu), height, walls=walls, inner_radius=inner_radius,
                       n=n, scan=False)
        if not r.success:
            raise ConvergenceError(f"constant volume: inner solve failed at U/c = "
                                   f"{math.exp(lnu):.4g}: {r.message}")
        cache[lnu] = r
        return r.grains_per_area / N - 1.0

    lo, hi = -6.0, 2.0
    flo, fhi = count(lo), count(hi)
    for _ in range(20):
        if flo > 0 > fhi:
            break
        if flo <= 0:
            lo -= 4.0
            flo = count(lo)
        if fhi >= 0:
            hi += 2.0
            fhi = count(hi)
    else:
        raise ConvergenceError(f"constant volume: could not bracket grains_per_area = {N:g}")
    lnu = brentq(count, lo, hi, xtol=1e-13, rtol=1e-13)
    r = cache.get(lnu) or solve_cell(closure, math.exp(lnu), height, walls=walls,
                                     inner_radius=inner_radius, n=n, scan=False)
    # brentq stops on the speed, not on the count: with N tiny (1e-300) it converged where
    # the count crosses 0, returning a state of -1.6e-11 grains per d^2 as "converged"
    if not abs(r.grains_per_area / N - 1.0) < 1e-6:
        raise ConvergenceError(
            f"constant volume: no steady state holds grains_per_area = {N:g} (the nearest "
            f"found holds {r.grains_per_area:.3g} per d^2, with negative densities outside "
            "the model's validity); give more grains per d^2 of wall")
    u_dimless = math.exp(lnu)
    P = (U / u_dimless) ** 2
    r.pressure = P
    r.U = U
    r.velocity = r.velocity * (U / u_dimless)
    r.shear_rate = r.shear_rate * (U / u_dimless)
    r.diagnostics["U_over_c"] = u_dimless
    r.energy = {k: (v * P ** 1.5 if k not in ("residual", "work_minus_heating") else v)
                for k, v in r.energy.items()}
    r.message = (f"converged at constant volume: P = {P:.6g} P_ref, sigma = "
                 f"{r.friction * P:.6g} P_ref")
    return r


# ---------------------------------------------------------- body force (P(y))
def _solve_body_force(closure, U, height, walls, n, G, steps=(0.25, 0.5, 1.0)):
    r"""Planar cell with a pressure that varies across the gap.

    With ``theta = (rho0 T/P_H)**0.5`` and ``p = P/P_H`` the equations are

    .. math::

        \delta^2 (p\,\theta')' = p\,\theta - \tau\,\theta\,\psi(\theta^2/p)/p,
        \qquad p' = G\,\rho_c d^3 (1 - \theta^2/p),\qquad p(H) = 1,

    and ``dV/dy = -mu rho0 d^3 theta psi(theta^2/p)/p``.  Chebyshev collocation in
    ``(theta, p, mu)``, Newton with a finite-difference Jacobian, continuation
    in ``G`` from the constant-pressure state.
    """
    c = closure
    base = solve_cell(c, U, height, walls=walls, n=n, scan=False)
    if not base.success:
        return base
    col = _Collocation(c, height, walls, None, len(base.y) - 1)
    N = len(col.y)
    k_tau = c.rho0d3 / c.eps0

    def residual(z, G):
        th, p, mu = z[:N], z[N:2 * N], z[-1]
        x = th * th / p
        psi = c.psi(x)
        tau = k_tau * mu**2
        dth = col.D @ th
        F1 = c.delta**2 * (col.D @ (p * dth)) - (p * th - tau * th * psi / p)
        F1[0] = col._bc(walls[0], th[0], dth[0], +1)
        F1[-1] = col._bc(walls[1], th[-1], dth[-1], -1)
        F2 = col.D @ p - G * c.rho_c_d3 * (1.0 - x)
        F2[-1] = p[-1] - 1.0
        g = U - mu * c.rho0d3 * np.dot(col.w, th * psi / p)
        return np.concatenate([F1, F2, [g]])

    z = np.concatenate([base.fluctuation, np.ones(N), [base.friction]])
    it_total = 0
    for frac in steps:
        Gs = G * frac
        for it in range(60):
            F = residual(z, Gs)
            norm = np.linalg.norm(F)
            if norm < 1e-11 * (1 + abs(U)):
                break
            J = np.empty((len(z), len(z)))
            for j in range(len(z)):
                h = 1e-7 * max(1.0, abs(z[j]))
                zp = z.copy()
                zp[j] += h
                J[:, j] = (residual(zp, Gs) - F) / h
            step = np.linalg.solve(J, -F)
            if np.max(np.abs(step)) < 1e-12 * max(1.0, np.max(np.abs(z))):
                break
            lam = 1.0
            while lam > 1e-6:
                zn = z + lam * step
                if np.all(zn[:2 * N] > 0) and zn[-1] > 0 and \
                        np.linalg.norm(residual(zn, Gs)) < (1 - 1e-4 * lam) * norm:
                    break
                lam *= 0.5
            else:
                if norm < 1e-8 * (1 + abs(U)):   # at the rounding floor of the FD Jacobian
                    break
                return CellResult(False, 2, f"body-force Newton stalled at G = {Gs:g} "
                                  f"(residual {norm:.3g})", U, height, walls=walls)
            z = zn
            it_total += 1
        else:
            return CellResult(False, 2, f"body-force Newton did not converge at G = {Gs:g}",
                              U, height, walls=walls)
    th, p, mu = z[:N], z[N:2 * N], z[-1]
    x = th * th / p
    psi = c.psi(x)
    gamma = -mu * c.rho0d3 * th * psi / p
    coef = np.polynomial.chebyshev.chebfit(2 * col.y / height - 1, gamma, N - 1)
    icoef = np.polynomial.chebyshev.chebint(coef, lbnd=1.0) * height / 2.0
    V = np.polynomial.chebyshev.chebval(2 * col.y / height - 1, icoef)
    kflux = 2 * c.lambda0 / c.rho0d3
    dth = col.D @ th
    heating = float(np.dot(col.w, mu * (-gamma)))
    dissipation = float(np.dot(col.w, c.eps0 * p * th))
    flux_in = float(-kflux * p[0] * dth[0])
    flux_out = float(-kflux * p[-1] * dth[-1])
    energy = {"work": mu * U, "heating": heating, "dissipation": dissipation,
              "flux_in": flux_in, "flux_out": flux_out,
              "residual": (heating + flux_in - flux_out - dissipation) / dissipation,
              "work_minus_heating": (mu * U - heating) / dissipation}
    N_area = float(np.dot(col.w, c.rho_c_d3 * (1 - x)))
    warn = validity_warning(x, col.y, what="cell state (local rho0 T/P)")
    return CellResult(
        warnings=[warn] if warn else [], success=True, status=0,
        message=f"converged with body force G = {G:g}", U=U,
        height=height, friction=mu, wall_temperature=float(th[0] ** 2),
        rest_temperature=float(th[-1] ** 2), y=col.y, temperature=th * th, fluctuation=th,
        velocity=V, density=c.rho_c_d3 * (1 - x), packing_fraction=c.phi_c * (1 - x),
        shear_rate=gamma, energy=energy, grains_per_area=N_area, walls=tuple(walls),
        diagnostics={"newton_iterations": it_total, "order": N - 1, "body_force": G,
                     "unphysical": bool(x.max() >= 1.0), "local_temperature_max": float(x.max()),
                     "outside_validity": validity_summary(x, col.y)},
        pressure_profile=p, method="collocation (body force)")
