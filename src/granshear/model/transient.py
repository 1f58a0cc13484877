r"""Time-dependent shear flow across a planar or annular gap at constant P (Sec. V, Eqs. hydro).

Grain units (``d = m = 1``, stresses in ``P``, speeds in ``c = (P/(m rho0))**0.5``,
``x = rho0 T/P = 1 - rho/rho_c``, ``s = x**0.5``) and **time in units of
``d/c = d (m rho0/P)**0.5``**.  For ``V = V(y, t) e_x`` Eqs. (hydroa), (hydrob)
with the closure of :mod:`granshear.model.closure` read

.. math::

    \frac{\rho}{\rho_0}\,\partial_t V = -\partial_y \mu,\qquad
    \mu = -\frac{G(x)}{\rho_0}\,\partial_y V,\quad G = \bar\eta(x)\,s = \frac{1}{s\,\psi(x)},

    C(x)\,\partial_t x = \partial_y\!\left(k\,\partial_y s\right) + \mu\,(-\partial_y V)
        - \epsilon_0 s,\qquad k = 2\lambda_0/\rho_0 d^3,

with ``rho = rho_c (1 - x)`` (equation of state at the constant ``P``), stresses and
energies per unit wall area in units of ``P`` and ``P c``.  Steady, these are exactly
the equations :func:`~granshear.model.cell.solve_cell` solves.

Heat capacity.  The paper writes ``m rho dT/dt`` in Eq. (hydrob), with ``T = m dV_x^2``
the temperature of *one* velocity component; the kinetic energy per grain is then
``(3/2) T`` and ``m rho`` is dimensionally ``rho`` (``m = 1`` here).  Following the
paper, ``C(x) = c_v (rho_c/rho0)(1 - x)`` with ``c_v = heat_capacity = 1`` by default;
``heat_capacity=1.5`` is the equipartition value.  Only relaxation times depend on it.

Compression.  At constant ``P`` a change of ``T`` changes ``rho``; mass conservation then
needs a velocity normal to the shear (in the Couette cell: along the cylinder axis, to the
free surface, so the gap stays fixed and ``v . grad`` terms vanish by homogeneity along
the axis), and the ``P div v`` part of ``sigma : kappa`` does work:
``-P div v = (P/rho) D rho/Dt = -(rho_c/rho) rho0 DT/Dt``.  The paper's equations for
``V = V(y) e_x`` drop it (``div V = 0``).  ``compression=True`` keeps it, which adds
``rho_c/rho = 1/(1 - x)`` to ``C`` (about 2.4 times the paper's term for the default
closure: ``rho0/rho_c = 2.42``).  Convective terms ``V . grad`` vanish in planar shear.

Discretisation: Chebyshev collocation in ``y`` (the nodes of ``solve_cell``), the wall
conditions (:class:`~granshear.model.cell.Wall`) eliminated exactly, the wall speed a
prescribed function or an external variable (:mod:`granshear.dynamics`); implicit
integration (``solve_ivp`` BDF or Radau) with the analytic Jacobian.  Planar or annular
(``inner_radius``; the curvature terms of ``solve_cell``'s annular cell).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from ..errors import ConvergenceError, InvalidParameterError
from ._quad import cheb, clenshaw_curtis, gauss_legendre
from ._quad import barycentric
from .cell import PAPER_WALLS, Wall, solve_cell
from .closure import Closure
from .validity import check_speeds, outside_validity, validity_warning

__all__ = [
    "TransientModel",
    "TransientResult",
    "relaxation_time",
    "smooth_step",
    "step_response",
]


def smooth_step(t, t_ramp: float):
    """``0 -> 1`` over ``[0, t_ramp]`` with zero slope at both ends (C1, ``3u^2 - 2u^3``)."""
    u = np.clip(np.asarray(t, dtype=float) / t_ramp, 0.0, 1.0) if t_ramp > 0 else (
        np.asarray(t, dtype=float) >= 0).astype(float)
    return u * u * (3.0 - 2.0 * u)


class TransientModel:
    r"""Method-of-lines discretisation of the time-dependent gap (see the module docstring).

    The state vector ``z`` (length ``2(n-1)``) holds ``V`` and ``s`` at the interior
    Chebyshev nodes; ``V(0) = U`` (given), ``V(H) = 0``, and the boundary values of
    ``s`` follow linearly from the wall conditions.

    Parameters
    ----------
    closure : Closure
    height : float
        Gap ``H`` in d.
    walls : (Wall, Wall)
        Moving wall, wall at rest (as in :func:`~granshear.model.cell.solve_cell`).
    n : int
        Chebyshev order (``n + 1`` nodes); default as ``solve_cell``.
    heat_capacity : float
        ``c_v`` multiplying the paper's ``rho dT/dt`` (1 = paper, 1.5 = equipartition).
    compression : bool
        Keep the ``P div v`` work of the dilation (see the module docstring).
    inner_radius : float, optional
        Annular cell (inner cylinder of radius ``R`` moving, ``r = R + y``):
        ``(rho/rho0) dV/dt = -(1/r^2) d(r^2 mu)/dr``, ``mu = -(G/rho0) r d(V/r)/dr``,
        conduction ``(1/r) d(r k ds/dr)/dr``; budgets per unit moving-wall area.
    """

    def __init__(self, closure: Closure, height: float, *, walls=PAPER_WALLS,
                 n: int | None = None, heat_capacity: float = 1.0,
                 compression: bool = False, inner_radius: float | None = None):
        height = float(height)
        if not (math.isfinite(height) and height > 0):
            raise InvalidParameterError(f"height must be finite and > 0 (gap in d), got "
                                        f"{height!r}")
        walls = tuple(walls)
        if len(walls) != 2 or not all(isinstance(w, Wall) for w in walls):
            raise InvalidParameterError("walls must be a pair (moving, rest) of Wall objects")
        cv = float(heat_capacity)
        if not (math.isfinite(cv) and cv > 0):
            raise InvalidParameterError(f"heat_capacity must be finite and > 0, got "
                                        f"{heat_capacity!r}")
        if n is None:
            n = int(min(160, max(48, 8 * math.ceil(3 * height / closure.delta))))
        n = int(n)
        if n < 8:
            raise InvalidParameterError(f"n (Chebyshev order) must be >= 8, got {n}")
        self.closure, self.height, self.walls, self.n = closure, height, walls, n
        self.heat_capacity, self.compression = cv, bool(compression)
        xc, D = cheb(n)
        self.y = height * (1.0 - xc) / 2.0
        self.D = -(2.0 / height) * D
        self.D2 = self.D @ self.D
        self.w = clenshaw_curtis(n) * height / 2.0
        if inner_radius is None:
            inv_r = np.zeros(n + 1)
            self.area = np.ones(n + 1)
        else:
            R = float(inner_radius)
            if not (math.isfinite(R) and R > 0):
                raise InvalidParameterError(
                    f"inner_radius must be finite and > 0 (cylinder radius in d), got {R!r}")
            inv_r = 1.0 / (R + self.y)
            self.area = (R + self.y) / R
            inner_radius = R
        self.inner_radius = inner_radius
        self.Dv = self.D - np.diag(inv_r)            # V -> r d(V/r)/dr
        self.Dm = self.D + np.diag(2.0 * inv_r)      # mu -> r^-2 d(r^2 mu)/dr
        self.L = self.D2 + inv_r[:, None] * self.D   # s -> r^-1 d(r ds/dr)/dr
        self.wa = self.w * self.area
        self.k = 2.0 * closure.lambda0 / closure.rho0d3
        self.inner = np.arange(1, n)
        self._build_bc()

    # ------------------------------------------------------------ boundaries
    def _build_bc(self):
        """``s = E s_int + e0``: exact elimination of the two linear wall conditions."""
        n, D, c = self.n, self.D, self.closure
        A = np.zeros((2, 2))
        B = np.zeros((2, n - 1))
        r = np.zeros(2)
        for i, (node, wall, side) in enumerate(((0, self.walls[0], +1), (n, self.walls[1], -1))):
            if wall.kind == "temperature":
                A[i, i] = 1.0
                r[i] = math.sqrt(wall.value)
            else:
                A[i] = D[node, [0, n]]
                B[i] = D[node, 1:n]
                if wall.kind == "kapitza":
                    A[i, i] += side / wall.ell(c)
        Ainv = np.linalg.inv(A)
        E = np.zeros((n + 1, n - 1))
        E[1:n] = np.eye(n - 1)
        E[[0, n]] = -Ainv @ B
        e0 = np.zeros(n + 1)
        e0[[0, n]] = Ainv @ r
        self.E, self.e0 = E, e0

    # ---------------------------------------------------------------- fields
    def split(self, z):
        m = self.n - 1
        return z[:m], z[m:]

    def full(self, z, U):
        """Profiles ``(V, s)`` on all ``n + 1`` nodes from the state ``z`` and wall speed ``U``."""
        v_int, s_int = self.split(np.asarray(z, dtype=float))
        V = np.concatenate([[U], v_int, [0.0]])
        return V, self.E @ s_int + self.e0

    def _C(self, X):
        c = self.closure
        C = self.heat_capacity * c.rho_c_d3 / c.rho0d3 * (1.0 - X)
        dC = np.full_like(X, -self.heat_capacity * c.rho_c_d3 / c.rho0d3)
        if self.compression:
            C = C + 1.0 / (1.0 - X)
            dC = dC + 1.0 / (1.0 - X) ** 2
        return C, dC

    def _fields(self, z, U):
        # outside 0 < x < 1 the fields are NaN, not an exception: an implicit integrator's
        # Newton iterate may stray there, and NaN makes it reject the step and retry smaller
        c = self.closure
        V, s = self.full(z, U)
        X = s * s
        bad = (s <= 0) | (X >= 1.0)
        if np.any(bad):
            s = np.where(bad, np.nan, s)
            X = s * s
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            psi = c.psi(X)
            G = 1.0 / (s * psi)
            a = self.Dv @ V
            mu = -G * a / c.rho0d3
        return V, s, X, psi, G, a, mu

    def check(self, z, U):
        """Raise ``ConvergenceError`` if the state leaves ``0 < rho0 T/P < 1``."""
        _, s = self.full(z, U)
        if np.any(s <= 0):
            raise ConvergenceError("transient: temperature reached zero (s <= 0) in the gap")
        if np.any(s * s >= 1.0):
            raise ConvergenceError(
                "transient: rho0 T/P >= 1 (rho <= 0): the equation of state is out of range")

    def wall_stress(self, z, U) -> float:
        """``sigma/P`` exerted by the grains on the moving wall."""
        return float(self._fields(z, U)[6][0])

    # ------------------------------------------------------------- equations
    def rhs(self, z, U):
        """``dz/dt`` (time in d/c)."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._rhs(z, U)

    def _rhs(self, z, U):
        c = self.closure
        _V, s, X, _psi, G, a, mu = self._fields(z, U)
        i = self.inner
        rho_rel = c.rho_c_d3 * (1.0 - X) / c.rho0d3
        fv = -(self.Dm @ mu)[i] / rho_rel[i]
        N = self.k * (self.L @ s) + G * a * a / c.rho0d3 - c.eps0 * s
        C, _ = self._C(X)
        fs = N[i] / (2.0 * s[i] * C[i])
        return np.concatenate([fv, fs])

    def jacobian(self, z, U):
        """``(df/dz, df/dU, dmu_w/dz, dmu_w/dU)``: analytic derivatives of :meth:`rhs` and
        of the wall stress."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._jacobian(z, U)

    def _jacobian(self, z, U):
        c = self.closure
        _V, s, X, psi, G, a, mu = self._fields(z, U)
        n, i, E = self.n, self.inner, self.E
        r3 = c.rho0d3
        dpsi = c.dpsi(X)
        dG = -G * G * (psi + 2.0 * X * dpsi)            # dG/ds
        Dm = self.Dm
        DP = self.Dv[:, 1:n]                             # d(strain)/dv_int
        DU = self.Dv[:, 0]                               # d(strain)/dU
        dmu_dv = -(G / r3)[:, None] * DP
        dmu_ds = (-(a * dG) / r3)[:, None] * E
        dmu_dU = -(G / r3) * DU
        rho_rel = c.rho_c_d3 * (1.0 - X) / r3
        Dmu = Dm @ mu
        fv_v = -(Dm @ dmu_dv)[i] / rho_rel[i, None]
        fv_s = -(Dm @ dmu_ds)[i] / rho_rel[i, None]
        # d(1/rho_rel)/ds_int on the diagonal
        fv_s[np.arange(n - 1), np.arange(n - 1)] -= Dmu[i] * (
            2.0 * s[i] * c.rho_c_d3 / r3) / rho_rel[i] ** 2
        fv_U = -(Dm @ dmu_dU)[i] / rho_rel[i]
        N = self.k * (self.L @ s) + G * a * a / r3 - c.eps0 * s
        dN_dv = (2.0 * G * a / r3)[:, None] * DP
        dN_dU = (2.0 * G * a / r3) * DU
        dN_ds = (self.k * self.L + np.diag(dG * a * a / r3 - c.eps0)) @ E
        C, dC = self._C(X)
        den = 2.0 * s * C
        dden = 2.0 * C + 4.0 * X * dC                    # d(2 s C(s^2))/ds
        fs_v = dN_dv[i] / den[i, None]
        fs_s = dN_ds[i] / den[i, None]
        fs_s[np.arange(n - 1), np.arange(n - 1)] -= N[i] * dden[i] / den[i] ** 2
        fs_U = dN_dU[i] / den[i]
        J = np.block([[fv_v, fv_s], [fs_v, fs_s]])
        fU = np.concatenate([fv_U, fs_U])
        gmu = np.concatenate([dmu_dv[0], dmu_ds[0]])
        return J, fU, gmu, float(dmu_dU[0])

    # ---------------------------------------------------------------- energy
    def thermal_energy(self, z, U) -> float:
        """``int e(x) dy`` with ``de/dx = C(x)`` (units P d), the energy the heat equation
        conserves."""
        c = self.closure
        _, s = self.full(z, U)
        X = s * s
        e = self.heat_capacity * c.rho_c_d3 / c.rho0d3 * (X - 0.5 * X * X)
        if self.compression:
            e = e - np.log1p(-X)
        return float(self.wa @ e)

    def kinetic_energy(self, z, U) -> float:
        c = self.closure
        V, s = self.full(z, U)
        return float(self.wa @ (0.5 * c.rho_c_d3 * (1 - s * s) / c.rho0d3 * V * V))

    def energy_rates(self, z, U) -> dict:
        """Instantaneous budget (units ``P c``): heating, dissipation, wall fluxes, work."""
        c = self.closure
        _V, s, _X, _psi, _G, a, mu = self._fields(z, U)
        ds = self.D @ s
        return {"heating": float(self.wa @ (mu * -a)),
                "dissipation": float(self.wa @ (c.eps0 * s)),
                "flux_in": float(-self.k * ds[0]),
                "flux_out": float(-self.k * ds[-1] * self.area[-1]),
                "work": float(mu[0] * U)}

    # ---------------------------------------------------------------- steady
    def steady_state(self, U: float):
        """State vector of the steady gap at ``U`` from :func:`solve_cell` on the same nodes,
        with the ``CellResult``."""
        r = solve_cell(self.closure, U, self.height, walls=self.walls, n=self.n,
                       inner_radius=self.inner_radius)
        if not r.success:
            raise ConvergenceError(f"no steady state to start from at U = {U:g}: {r.message}")
        return np.concatenate([r.velocity[1:-1], r.fluctuation[1:-1]]), r

    def sample(self, z, U, y, quantity="temperature"):
        """Spectral interpolation of ``velocity``, ``fluctuation`` or ``temperature`` at ``y``."""
        V, s = self.full(z, U)
        f = {"velocity": V, "fluctuation": s, "temperature": s * s}[quantity]
        return barycentric(self.y, f, np.asarray(y, dtype=float))


# ------------------------------------------------------------------ results
@dataclass
class TransientResult:
    """Response of the gap to a change of wall speed.

    Attributes
    ----------
    success : bool
    status : int
        0 reached ``t_end``; 1 integrator failure.
    message : str
    t : ndarray, shape (nt,)
        Output times, units ``d/c``.
    U : ndarray, shape (nt,)
        Wall speed at those times.
    friction, wall_temperature, rest_temperature : ndarray, shape (nt,)
        ``sigma/P`` at the moving wall and ``rho0 T/P`` at both walls.
    y : ndarray, shape (n+1,)
        Collocation nodes (d, from the moving wall).
    velocity, temperature : ndarray, shape (nt, n+1)
        Profiles.
    steady : dict
        ``solve_cell`` at the final speed: friction, wall temperature, and the
        relative differences of the final state from it.
    relaxation : dict
        Late-time exponential fits ``|f(t) - f_inf| ~ A exp(-t/theta)`` of the friction,
        the wall temperature and the velocity profile (its largest deviation from the
        final steady profile): ``theta`` and the fit's window and rms log residual.
    energy : dict
        ``thermal_change`` (``E(t_end) - E(0)``), ``sources`` (time integral of
        ``heating - dissipation + flux_in - flux_out``) and their relative difference
        ``residual``; the same for the mechanical budget (``work`` against
        ``heating + kinetic change``).
    diagnostics : dict
        Integrator statistics and options.
    """

    success: bool
    status: int
    message: str
    t: np.ndarray
    U: np.ndarray
    friction: np.ndarray
    wall_temperature: np.ndarray
    rest_temperature: np.ndarray
    y: np.ndarray
    velocity: np.ndarray
    temperature: np.ndarray
    steady: dict = field(default_factory=dict)
    relaxation: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)

    @property
    def outside_validity(self) -> np.ndarray:
        """Per output time: somewhere in the gap ``rho0 T/P >= 1`` (packing fraction <= 0)."""
        return outside_validity(self.temperature).any(axis=1) if self.temperature.ndim == 2 \
            else outside_validity(self.temperature)

    @property
    def warnings(self) -> list[str]:
        """One line when some times leave the model's validity, else empty."""
        if self.temperature.size == 0:
            return []
        xmax = np.nanmax(self.temperature, axis=1) if self.temperature.ndim == 2 \
            else self.temperature
        w = validity_warning(xmax, self.t, what="transient", coordinate_name="t", unit="d/c")
        return [w] if w else []

    def summary(self) -> dict:
        return {"success": self.success, "status": self.status, "message": self.message,
                "warnings": self.warnings, "steady": self.steady, "relaxation": self.relaxation,
                "energy": self.energy,
                "diagnostics": self.diagnostics}


def relaxation_time(t, f, f_inf, *, window=(1e-2, 1e-6)):
    """Exponential fit of the late-time approach ``|f - f_inf| ~ A exp(-t/theta)``.

    Uses the samples after the deviation last exceeded ``window[0]`` times its largest
    value and while it is above ``window[1]`` times it (and above 1e-12 relative to
    ``f_inf``, the rounding floor).  Returns ``{"theta", "t_from", "t_to", "points",
    "rms_log_residual"}``; ``theta`` is NaN when fewer than 4 samples qualify.
    """
    t = np.asarray(t, dtype=float)
    dev = np.abs(np.asarray(f, dtype=float) - f_inf)
    big = dev.max()
    floor = max(window[1] * big, 1e-12 * abs(f_inf))
    last_big = np.nonzero(dev > window[0] * big)[0]
    start = last_big[-1] + 1 if last_big.size else 0
    sel = np.arange(start, len(t))
    sel = sel[dev[sel] > floor]
    out = {"theta": math.nan, "t_from": math.nan, "t_to": math.nan, "points": int(sel.size),
           "rms_log_residual": math.nan}
    if sel.size < 4:
        return out
    A = np.vstack([np.ones(sel.size), t[sel]]).T
    coef, *_ = np.linalg.lstsq(A, np.log(dev[sel]), rcond=None)
    res = np.log(dev[sel]) - A @ coef
    out.update(theta=float(-1.0 / coef[1]) if coef[1] < 0 else math.inf,
               t_from=float(t[sel[0]]), t_to=float(t[sel[-1]]),
               rms_log_residual=float(np.sqrt(np.mean(res**2))))
    return out


#: right-hand-side evaluations after which :func:`step_response` gives up (a
#: converging step response takes 1-6 thousand, see its diagnostics ``nfev``)
_MAX_RHS_CALLS = 20_000


class _WorkLimit(Exception):
    """Raised from the right-hand side when the integration has stalled."""


def step_response(closure: Closure, U1: float, U2: float, height: float, *,
                  walls=PAPER_WALLS, t_end: float = 400.0, t_ramp: float = 1.0,
                  n: int | None = None, n_out: int = 801, method: str = "BDF",
                  rtol: float = 1e-9, atol: float = 1e-12, heat_capacity: float = 1.0,
                  compression: bool = False, speed: Callable[[float], float] | None = None,
                  inner_radius: float | None = None) -> TransientResult:
    r"""Response of the gap, steady at ``U1``, to a change of wall speed to ``U2``.

    The wall speed goes from ``U1`` to ``U2`` by :func:`smooth_step` over ``t_ramp``
    (a true jump puts a discontinuity at the wall that no spectral grid resolves; the
    late-time relaxation does not depend on it), or follows ``speed(t)`` if given.

    Parameters
    ----------
    closure : Closure
    U1, U2 : float
        Wall speeds before and after (units c).
    height : float
        Gap (d).
    walls : (Wall, Wall)
    t_end, t_ramp : float
        Duration and ramp time (units ``d/c``).
    n : int, optional
        Chebyshev order.
    n_out : int
        Output times (geometric spacing after the ramp, to resolve early and late times).
    method : {"BDF", "Radau"}
    rtol, atol : float
        Integrator tolerances.
    heat_capacity, compression, inner_radius
        See :class:`TransientModel`.

    Returns
    -------
    TransientResult
    """
    U1, U2 = check_speeds(U1, "U1"), check_speeds(U2, "U2")
    if speed is None and abs(U2 / U1 - 1.0) < 1e-9:
        # nothing relaxes: the implicit integrator then stalls on rounding for minutes
        # (--U1 0.05 --U2 0.05 ran > 3 min) and the relaxation time is undefined
        raise InvalidParameterError(
            f"U1 = {U1:g} and U2 = {U2:g} are the same wall speed: a step response needs "
            "two different speeds (--U1, --U2)")
    if not (math.isfinite(float(t_end)) and float(t_end) > 0):
        raise InvalidParameterError(f"t_end must be finite and > 0, got {t_end!r}")
    if not (t_ramp >= 0 and t_ramp < t_end):
        raise InvalidParameterError(f"t_ramp must be in [0, t_end), got {t_ramp!r}")
    if method not in ("BDF", "Radau"):
        raise InvalidParameterError(f"method must be 'BDF' or 'Radau' (implicit), got {method!r}")
    model = TransientModel(closure, height, walls=walls, n=n, heat_capacity=heat_capacity,
                           compression=compression, inner_radius=inner_radius)
    z0, _ = model.steady_state(U1)
    if speed is None:
        def speed(t):
            return U1 + (U2 - U1) * float(smooth_step(t, t_ramp))

    calls = [0, 0.0]  # right-hand-side evaluations, latest time

    def fun(t, z):
        calls[0] += 1
        calls[1] = t
        if calls[0] > _MAX_RHS_CALLS:
            raise _WorkLimit
        return model.rhs(z, speed(t))

    def jac(t, z):
        # see dynamics.simulate_coupled: keep the Newton matrix finite at the range edge
        return np.nan_to_num(model.jacobian(z, speed(t))[0], nan=0.0, posinf=0.0, neginf=0.0)

    t_first = max(t_ramp, 1e-3 * t_end)
    t_out = np.unique(np.concatenate([
        np.linspace(0.0, t_first, 41), np.geomspace(t_first, t_end, max(n_out - 41, 2))]))
    try:
        sol = solve_ivp(fun, (0.0, t_end), z0, method=method, jac=jac, rtol=rtol, atol=atol,
                        t_eval=t_out, dense_output=True)
    except _WorkLimit:
        # Long after the relaxation the implicit steps stall on rounding of a state that
        # no longer changes (t_end = 2000 d/c took > 100 s, 1e300 never ended): stop with
        # a message instead of hanging.
        msg = (f"the integrator needed more than {_MAX_RHS_CALLS} evaluations and stalled "
               f"at t = {calls[1]:.4g} d/c of t_end = {t_end:.4g} d/c, long after the state "
               "stopped changing; choose a t_end of a few tens of relaxation times")
        return TransientResult(False, 1, msg, np.empty(0), np.empty(0), *(np.empty(0),) * 3,
                               model.y, np.empty((0, 0)), np.empty((0, 0)),
                               diagnostics={"nfev": calls[0]})
    if not sol.success:
        msg = f"integrator failed at t = {sol.t[-1]:.4g} d/c: {sol.message}"
        target = solve_cell(closure, U2, height, walls=walls, inner_radius=inner_radius)
        if target.success and target.wall_temperature >= 1.0:  # outside validity
            x_last = model.full(sol.y[:, -1], speed(sol.t[-1]))[1] ** 2
            msg += (f"; the steady state at U2 = {U2:g} is outside the model's validity "
                    f"(rho0 T/P = {target.wall_temperature:.3g} >= 1 at the moving wall, "
                    f"packing fraction <= 0; it had reached {np.max(x_last):.3g}): lower U2")
        return TransientResult(False, 1, msg, sol.t,
                               np.array([speed(t) for t in sol.t]), *(np.empty(0),) * 3,
                               model.y, np.empty((0, 0)), np.empty((0, 0)),
                               diagnostics={"nfev": sol.nfev, "njev": sol.njev})
    Ut = np.array([speed(t) for t in sol.t])
    model.check(sol.y[:, -1], Ut[-1])
    prof = [model.full(z, U) for z, U in zip(sol.y.T, Ut)]
    V = np.array([p[0] for p in prof])
    X = np.array([p[1] ** 2 for p in prof])
    mu = np.array([model.wall_stress(z, U) for z, U in zip(sol.y.T, Ut)])
    # energy budget: change of the conserved thermal energy vs the time integral of sources
    gx, gw = gauss_legendre(6)
    tk = sol.t
    src = 0.0
    work_int = 0.0
    heat_int = 0.0
    for a, b in itertools.pairwise(tk):
        for xq, wq in zip(gx, gw):
            tq = a + (b - a) * xq
            er = model.energy_rates(sol.sol(tq), speed(tq))
            src += (b - a) * wq * (er["heating"] - er["dissipation"] + er["flux_in"]
                                   - er["flux_out"])
            work_int += (b - a) * wq * er["work"]
            heat_int += (b - a) * wq * er["heating"]
    dE = model.thermal_energy(sol.y[:, -1], Ut[-1]) - model.thermal_energy(sol.y[:, 0], Ut[0])
    dK = model.kinetic_energy(sol.y[:, -1], Ut[-1]) - model.kinetic_energy(sol.y[:, 0], Ut[0])
    scale = max(abs(dE), abs(src), 1e-300)
    energy = {"thermal_change": dE, "sources": src, "residual": (dE - src) / scale,
              "work": work_int, "heating": heat_int, "kinetic_change": dK,
              "mechanical_residual": (work_int - heat_int - dK) / max(abs(work_int), 1e-300)}
    ref = solve_cell(closure, U2 if speed is None else speed(t_end), height, walls=walls,
                     n=model.n, inner_radius=model.inner_radius)
    steady = {}
    relax = {}
    if ref.success:
        steady = {"friction": ref.friction, "wall_temperature": ref.wall_temperature,
                  "friction_rel_diff": float(mu[-1] / ref.friction - 1),
                  "wall_temperature_rel_diff": float(X[-1, 0] / ref.wall_temperature - 1),
                  "max_velocity_diff": float(np.max(np.abs(V[-1] - ref.velocity))),
                  "max_temperature_rel_diff": float(np.max(np.abs(X[-1] / ref.temperature - 1)))}
        after = sol.t >= t_ramp
        relax = {"friction": relaxation_time(sol.t[after], mu[after], ref.friction),
                 "wall_temperature": relaxation_time(sol.t[after], X[after, 0],
                                                     ref.wall_temperature),
                 "velocity_profile": relaxation_time(
                     sol.t[after], np.abs(V[after] - ref.velocity).max(axis=1), 0.0)}
    return TransientResult(
        True, 0, "reached t_end", sol.t, Ut, mu, X[:, 0], X[:, -1], model.y, V, X,
        steady=steady, relaxation=relax, energy=energy,
        diagnostics={"nfev": int(sol.nfev), "njev": int(sol.njev), "nlu": int(sol.nlu),
                     "steps": int(len(sol.sol.ts) - 1) if sol.sol is not None else None,
                     "order": model.n, "method": method, "rtol": rtol, "atol": atol,
                     "heat_capacity": heat_capacity, "compression": compression,
                     "t_ramp": t_ramp})
