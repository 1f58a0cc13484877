r"""The sheared cylinder on its spring: stick-slip against steady sliding.

Per unit area of the moving wall, in the grain units of the pressure ``P`` (stress in
``P``, speed in ``c = (P/(m rho0))**0.5``, time in ``d/c``, length in ``d``), the
cylinder (surface speed ``v``, spring stretch ``phi = X_motor - X``) obeys

.. math::

    M\,\dot v = K\phi - \mu(t) - \Gamma v,\qquad \dot\phi = V - v,

with ``K = k_a d/P`` (``k_a`` torsional stiffness over ``R^2`` per wall area),
``M = m_a d^2/(m rho0 d^3)`` (``m_a = I/(R^2 A)``), ``Gamma = gamma_a c/P`` (bearing
damping) and ``V`` the motor's surface speed; :class:`~granshear.units.Apparatus`
converts the experiment.  Lowering the pressure to ``p P`` (air flow) rescales
``K -> K/p``, ``Gamma -> Gamma/p**0.5``, ``V -> V/p**0.5``, ``M -> M``
(:meth:`SpringSlider.at_pressure`).

Two levels for the granular stress ``mu``:

(a) **quasi-steady** (:class:`QuasiSteadyFriction`, :func:`simulate_quasi_steady`):
    ``mu = mu_ss(v)``, the steady flow curve (semi-infinite or finite gap).  It
    diverges as ``v -> 0`` (``mu_ss ~ mu_W v**((1-beta)/beta)``), so sticking needs a
    regularisation: a Coulomb static threshold ``mu_s``.  While ``v = 0`` the grains
    hold any stress ``|K phi| <= mu_s``; at ``K phi = mu_s`` the cylinder slips; while
    slipping ``mu = min(mu_ss(v), mu_s)`` (the flow curve is capped at ``mu_s`` below
    the speed ``U_s`` where it reaches it); the cylinder sticks again when ``v``
    returns to 0 with ``|K phi| <= mu_s``.  By default ``mu_s = mu_ss(stick_speed)``.
    Linear stability of steady sliding at ``v = V``: ``M s^2 + (Gamma + mu_ss'(V)) s
    + K = 0``, a Hopf bifurcation at

    .. math:: \Gamma + \frac{d\mu_{ss}}{dU}\Big|_{V} = 0 ,

    unstable below.  ``K`` and ``M`` only set the frequency ``(K/M)**0.5``; with no
    damping a velocity-weakening flow curve (the model's, at every speed) is
    always unstable.

(b) **with memory** (:func:`simulate_coupled`, :func:`linear_stability_coupled`): the
    wall speed drives the transient equations of :mod:`granshear.model.transient`, and
    ``mu`` is the wall stress they give.  Linear stability is read from the eigenvalues
    of the full Jacobian.  With one relaxation time ``theta`` and an instantaneous
    (frozen-temperature) slope ``Z_inf = mu/V`` the characteristic equation is the cubic
    ``M theta s^3 + (M + theta(Gamma + Z_inf)) s^2 + (Gamma + Z_0 + K theta) s + K = 0``
    (``Z_0 = mu_ss'(V)``), whose Routh-Hurwitz condition gives the critical stiffness

    .. math:: K_c = -\frac{\Gamma + Z_0}{\theta}
              \left(1 + \frac{M}{\theta(\Gamma + Z_\infty)}\right),

    stable for ``K > K_c``: memory stabilises stiff springs, as in rate-and-state
    friction; (a) is the limit ``theta -> 0``.  For slow motions (``|s| theta << 1``) the
    cubic reduces to (a) with the inertia ``M + theta (Gamma + Z_inf)`` and the damping
    ``Gamma + Z_0 + K theta``: (a) gives the right *threshold* when ``K theta <<
    |Gamma + Z_0|`` and the right *rates* only when also ``theta (Gamma + Z_inf) << M``
    (``examples/apparatus_stick_slip.py``: for the experiment's spring the threshold
    agrees, the growth rates of oscillatory or fast modes are 0.03-0.6 of (a)'s).

Classification follows the experiment: a peak at ``v = 0`` in the distribution of the
cylinder velocity (:func:`classify_velocity`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq

from .errors import ConvergenceError, InvalidParameterError
from .model.closure import Closure
from .model.validity import check_speeds

__all__ = [
    "PhaseDiagram",
    "QuasiSteadyFriction",
    "SliderRun",
    "SpringSlider",
    "classify_velocity",
    "critical_air_flow",
    "critical_stiffness_coupled",
    "linear_stability_coupled",
    "linear_stability_quasi_steady",
    "one_time_critical_stiffness",
    "phase_diagram",
    "pressure_from_air_flow",
    "simulate_coupled",
    "simulate_quasi_steady",
    "slip_statistics",
]

log = logging.getLogger(__name__)


#: a static friction sigma/P above this is a typing or unit error, not a grain packing's
_MAX_STATIC_FRICTION = 10.0


def _pos(value, name, *, allow_zero=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise InvalidParameterError(f"{name} must be finite and {'>=' if allow_zero else '>'} 0, "
                                    f"got {value!r}")
    return v


@dataclass(frozen=True)
class SpringSlider:
    """Cylinder, spring and motor per unit wall area, in the grain units of one pressure.

    Attributes
    ----------
    stiffness : float
        ``K = k_a d/P``.
    mass : float
        ``M = m_a d^2/(m rho0 d^3)``.
    drive : float
        Motor surface speed ``V`` in units of ``c``.
    damping : float
        Bearing damping ``Gamma = gamma_a c/P`` (default 0).
    """

    stiffness: float
    mass: float
    drive: float
    damping: float = 0.0

    def __post_init__(self):
        _pos(self.stiffness, "stiffness")
        _pos(self.mass, "mass")
        _pos(self.drive, "drive")
        check_speeds(self.drive, "drive (motor surface speed over (P/(m rho0))^0.5)")
        _pos(self.damping, "damping", allow_zero=True)

    @classmethod
    def from_apparatus(cls, closure: Closure, rotation_hz: float, *, apparatus=None,
                       train=None, pressure_Pa: float | None = None):
        """The experiment's slider (:func:`granshear.units.slider_in_grain_units`).

        Returns ``(SpringSlider, units)`` with ``units`` the dict of conversions.
        """
        from .units import GLASS_BEADS, DriveTrain, slider_in_grain_units

        u = slider_in_grain_units(GLASS_BEADS if apparatus is None else apparatus,
                                  DriveTrain() if train is None else train, rotation_hz,
                                  rho0d3=closure.rho0d3, pressure_Pa=pressure_Pa)
        return cls(u["stiffness"], u["mass"], u["drive"], u["damping"]), u

    def at_pressure(self, p: float) -> SpringSlider:
        """The same apparatus at pressure ``p`` times the reference, in its own units."""
        p = _pos(p, "p (pressure / reference pressure)")
        return SpringSlider(self.stiffness / p, self.mass, self.drive / p**0.5,
                            self.damping / p**0.5)

    def with_drive(self, drive: float) -> SpringSlider:
        return replace(self, drive=float(drive))

    @property
    def period(self) -> float:
        """Natural period ``2 pi (M/K)**0.5`` (units d/c)."""
        return 2 * math.pi * math.sqrt(self.mass / self.stiffness)


def pressure_from_air_flow(q, q_max: float = 1.0):
    """``P/P0 = 1 - q/q_max``, the first model of the air-flow effect (paper Sec. III)."""
    q = np.asarray(q, dtype=float)
    if np.any(q < 0) or np.any(q >= q_max):
        raise InvalidParameterError(f"air flow must be in [0, q_max = {q_max:g}), got {q}")
    return 1.0 - q / q_max


# --------------------------------------------------------- (a) quasi-steady
class QuasiSteadyFriction:
    r"""Tabulated steady flow curve with a static threshold (see the module docstring).

    ``mu(v) = min(mu_ss(v), mu_s)`` for ``v > 0`` (odd in ``v``); ``mu_ss`` is a cubic
    spline of ``ln mu`` against ``ln U`` on exact nodes, clamped to its end values beyond
    the table (``[U_s, U_max]``).

    Use :meth:`from_model`.
    """

    def __init__(self, lnU, lnmu, static_friction: float, source: dict):
        self.lnU = np.asarray(lnU, float)
        self.lnmu = np.asarray(lnmu, float)
        self._spl = CubicSpline(self.lnU, self.lnmu)
        self._dspl = self._spl.derivative()
        self.static_friction = float(static_friction)
        self.source = source
        self.U_s = self._cap_speed()
        # dense log-log table for the scalar evaluations of the slip integrator
        # (linear in ln U between 4096 nodes: relative error < 1e-6 of the spline)
        self._z0 = math.log(self.U_s)
        zz = np.linspace(self._z0, self.lnU[-1], 4096)
        self._h = zz[1] - zz[0]
        self._tab = np.minimum(np.exp(self._spl(zz)), self.static_friction).tolist()
        self._zz = zz
        self._lt = np.log(self._tab)
        self._zmid = zz[:-1] + 0.5 * self._h
        self._slope = np.diff(self._lt) / self._h

    @classmethod
    def from_model(cls, closure: Closure, *, height: float | None = None, walls=None,
                   static_friction: float | None = None, stick_speed: float = 1e-3,
                   U_max: float = 100.0, nodes: int = 96) -> QuasiSteadyFriction:
        """Table of the exact flow curve.

        Parameters
        ----------
        closure : Closure
        height : float, optional
            Finite gap (d) with ``solve_cell`` (paper's walls unless ``walls``); default
            the semi-infinite cell (``flow_curve``).
        static_friction : float, optional
            ``mu_s``; default ``mu_ss(stick_speed)``.
        stick_speed : float
            Speed (units c) at which the default ``mu_s`` is read off the flow curve.
        U_max : float
            Upper end of the table (units c).  Above ``U ~ 2`` the wall temperature of
            the semi-infinite cell exceeds ``x = 1`` (``rho <= 0``, marked unphysical
            by the model); the values are kept.
        """
        stick_speed = _pos(stick_speed, "stick_speed")
        U_max = _pos(U_max, "U_max")
        if not stick_speed < U_max:  # the spline would extrapolate (1e300 gave mu_s = 0)
            raise InvalidParameterError(
                f"stick_speed (--stick-speed) must be below the flow curve's upper end U_max "
                f"= {U_max:g} (units c; default 1e-3), got {stick_speed!r}")
        if static_friction is not None:
            static_friction = _pos(static_friction, "static_friction")
            if static_friction > _MAX_STATIC_FRICTION:  # 1e300: the slip's ODE failed
                raise InvalidParameterError(
                    f"static_friction (--static-friction) is a friction coefficient sigma/P "
                    f"<= {_MAX_STATIC_FRICTION:g} (the paper's flow curve: 0.06-3), got "
                    f"{static_friction!r}")
        lo = math.log(min(stick_speed, 1e-3)) - 2.0
        if height is None:
            from .model.semi_infinite import flow_curve

            lnU = np.linspace(lo, math.log(U_max), nodes)
            fc = flow_curve(closure, np.exp(lnU))
            lnmu = np.log(fc.friction)
            src = {"model": "semi-infinite", "unphysical_above": float(
                np.exp(lnU[np.argmax(fc.unphysical)])) if fc.unphysical.any() else None}
        else:
            from .model.cell import PAPER_WALLS, solve_cell

            walls = PAPER_WALLS if walls is None else tuple(walls)
            lnU = np.linspace(lo, math.log(U_max), nodes // 2)
            mus, keep = [], []
            for i, u in enumerate(np.exp(lnU)):
                r = solve_cell(closure, u, height, walls=walls, scan=False)
                if r.success:
                    mus.append(r.friction)
                    keep.append(i)
            if len(keep) < 8:
                raise ConvergenceError(f"solve_cell found the gap {height:g} d flowing at only "
                                       f"{len(keep)} of {len(lnU)} speeds")
            lnU = lnU[keep]
            lnmu = np.log(mus)
            src = {"model": "finite gap", "height": float(height),
                   "walls": [str(w) for w in walls]}
        if static_friction is None:
            static_friction = float(np.exp(CubicSpline(lnU, lnmu)(math.log(stick_speed))))
        src.update(stick_speed=stick_speed, U_max=U_max, closure=closure.as_dict())
        return cls(lnU, lnmu, static_friction, src)

    def _cap_speed(self):
        mu = np.exp(self.lnmu)
        if mu[0] <= self.static_friction:
            return float(np.exp(self.lnU[0]))
        if mu.min() >= self.static_friction:
            raise InvalidParameterError(
                f"static_friction {self.static_friction:g} is below the whole flow curve "
                f"(min {mu.min():.4g}): the grains could never stick")
        i = int(np.argmax(mu < self.static_friction))
        f = lambda z: float(self._spl(z)) - math.log(self.static_friction)
        return math.exp(brentq(f, self.lnU[i - 1], self.lnU[i], xtol=1e-14))

    def steady(self, U):
        """Uncapped ``mu_ss(U)`` and ``d mu_ss/dU`` (``U > 0``)."""
        U = np.asarray(U, float)
        z = np.clip(np.log(U), self.lnU[0], self.lnU[-1])
        mu = np.exp(self._spl(z))
        inside = (np.log(U) > self.lnU[0]) & (np.log(U) < self.lnU[-1])
        dmu = np.where(inside, mu * self._dspl(z) / U, 0.0)
        return mu, dmu

    def scalar(self, v: float) -> float:
        """Fast ``mu(v)`` for one ``v >= 0`` (table lookup; see :meth:`__call__`)."""
        if v < self.U_s:
            return self.static_friction
        u = (math.log(v) - self._z0) / self._h
        i = int(u)
        tab = self._tab
        if i >= len(tab) - 1:
            return tab[-1]
        w = u - i
        return tab[i] * (tab[i + 1] / tab[i]) ** w

    def vector(self, v):
        """``mu(v)`` and ``dmu/dv`` for an array of ``v >= 0`` (table lookup, vectorised)."""
        v = np.asarray(v, float)
        with np.errstate(divide="ignore"):
            z = np.log(np.maximum(v, self.U_s))
        mu = np.exp(np.interp(z, self._zz, self._lt))
        slope = np.interp(z, self._zmid, self._slope)
        dmu = np.where((v > self.U_s) & (z < self._zz[-1]), mu * slope / np.maximum(v, self.U_s),
                       0.0)
        return mu, dmu

    def __call__(self, v):
        """Regularised ``mu(v)`` (scalar or array)."""
        v = np.asarray(v, float)
        a = np.abs(v)
        with np.errstate(divide="ignore"):
            mu, _ = self.steady(np.maximum(a, self.U_s))
        return np.sign(v) * np.minimum(mu, self.static_friction) + (v == 0) * self.static_friction


@dataclass
class SliderRun:
    """One simulated run of the spring-slider.

    Attributes
    ----------
    t, velocity, stretch, stress : ndarray
        Uniformly resampled time series (units of the slider's pressure): cylinder
        speed ``v``, spring stretch ``phi`` and spring stress ``K phi``; ``granular``
        the granular stress.
    stuck : ndarray of bool
    regime : str
        ``"stick-slip"``, ``"oscillating"`` or ``"steady"`` (:func:`classify_velocity`).
    slips : dict
        :func:`slip_statistics` after the transient.
    linear : dict
        Linear stability of steady sliding at these parameters.
    status : int
        0 ran to the end; 1 stopped (e.g. the coupled run stuck); 2 failed.
    message : str
    """

    t: np.ndarray
    velocity: np.ndarray
    stretch: np.ndarray
    stress: np.ndarray
    granular: np.ndarray
    stuck: np.ndarray
    regime: str
    slips: dict
    linear: dict
    status: int = 0
    message: str = ""
    diagnostics: dict = field(default_factory=dict)

    def summary(self):
        return {"regime": self.regime, "slips": self.slips, "linear": self.linear,
                "status": self.status, "message": self.message,
                "diagnostics": self.diagnostics}


def linear_stability_quasi_steady(slider: SpringSlider, friction: QuasiSteadyFriction) -> dict:
    """Eigenvalues of steady sliding at ``v = V`` under the quasi-steady stress.

    Returns ``growth_rate`` (largest real part, units c/d), ``frequency``, the Hopf
    margin ``Gamma + mu_ss'(V)`` (stable if > 0) and ``stable``.  Below the cap speed
    ``U_s`` steady sliding has the constant stress ``mu_s`` and is marginal.
    """
    V = slider.drive
    mu, dmu = friction.steady(V)
    dmu = float(dmu) if V > friction.U_s else 0.0
    b = slider.damping + dmu
    lam = np.roots([slider.mass, b, slider.stiffness])
    g = float(lam.real.max())
    return {"growth_rate": g, "frequency": float(np.abs(lam.imag).max()),
            "hopf_margin": b, "dmu_dU": dmu, "friction": float(min(mu, friction.static_friction)),
            "stable": bool(b > 0), "on_plateau": bool(V <= friction.U_s)}


class _Joined:
    """Dense output of consecutive solve_ivp segments."""

    def __init__(self, sols):
        self.sols = sols
        self.edges = np.array([s.t[-1] for s in sols])

    def __call__(self, t):
        t = np.asarray(t, float)
        k = np.clip(np.searchsorted(self.edges, t), 0, len(self.sols) - 1)
        out = np.empty((2,) + t.shape)
        for i in np.unique(k):
            m = k == i
            out[:, m] = self.sols[i].sol(t[m])
        return out


def _slip_phase(slider, friction, t0, phi0, v0, t_stop, rtol):
    """One slip: (1) while ``v < U_s`` the stress is the constant ``mu_s``, until ``v``
    reaches ``U_s``; (2) on the flow curve until ``v`` falls back to ``U_s``, where the
    slip ends (the rest of the stop, ``~ M U_s/(mu_s - K phi)``, is neglected).  The
    stages keep the integrator off the kink of the regularised stress at ``U_s``."""
    M, K, G, V = slider.mass, slider.stiffness, slider.damping, slider.drive
    Us = friction.U_s
    mus = friction.static_friction

    def f1(t, y):
        return [V - y[1], (K * y[0] - mus - G * y[1]) / M]

    def f2(t, y):
        return [V - y[1], (K * y[0] - friction.scalar(max(y[1], Us)) - G * y[1]) / M]

    def up(t, y):
        return y[1] - Us

    def down(t, y):
        return y[1] - Us

    up.terminal, up.direction = True, +1
    down.terminal, down.direction = True, -1
    opts = {"method": "DOP853", "rtol": rtol, "atol": 1e-12 * max(V, 1e-12), "dense_output": True,
                "max_step": slider.period / 12}
    sols = []
    t, y = t0, [phi0, v0]
    if v0 < Us:
        s1 = solve_ivp(f1, (t, t_stop), y, events=up, **opts)
        if s1.status == -1:
            return s1, None
        sols.append(s1)
        if s1.status != 1:
            return s1, _Joined(sols)
        t, y = float(s1.t[-1]), [float(s1.y[0, -1]), Us * (1 + 1e-12)]
    s2 = solve_ivp(f2, (t, t_stop), y, events=down, **opts)
    if s2.status == -1:
        return s2, None
    sols.append(s2)
    return s2, _Joined(sols)


def _horizon(friction, K, M, V, cycles):
    """``cycles`` x the larger of the natural period and the estimated stick-slip cycle.

    A slip released at ``mu_s`` swings to about ``v_peak = V + (mu_s - mu_ss(V))/(K M)**0.5``
    and drops the stress by ``~2 (mu_s - mu_ss(v_peak))``, which the motor reloads at
    ``K V``.
    """
    K, M, V = (np.asarray(a, float) for a in (K, M, V))
    mus = friction.static_friction
    mu_V, _ = friction.steady(V)
    v_peak = V + np.maximum(mus - mu_V, 0.0) / np.sqrt(K * M)
    mu_p, _ = friction.steady(v_peak)
    period = 2 * np.pi * np.sqrt(M / K)
    reload = 2.0 * np.maximum(mus - mu_p, 0.0) / (K * V)
    return cycles * np.maximum(period, reload + 0.5 * period)


def simulate_quasi_steady(slider: SpringSlider, friction: QuasiSteadyFriction, *,
                          cycles: int = 12, t_end: float | None = None,
                          start: str = "rest", perturbation: float = 1e-3,
                          samples: int = 4000, rtol: float = 1e-8) -> SliderRun:
    """Event-driven simulation of level (a): analytic sticks, integrated slips.

    Parameters
    ----------
    slider : SpringSlider
    friction : QuasiSteadyFriction
    cycles : int
        Duration in estimated cycles (the larger of the natural period and the
        reloading time ``2 (mu_s - mu_ss(V))/(K V)``), unless ``t_end`` is given.
    start : {"rest", "sliding"}
        From rest with a relaxed spring (the experiment), or from steady sliding with
        the speed perturbed by ``perturbation * V`` (to test the linear prediction).
    samples : int
        Points of the uniformly resampled output.
    """
    if start not in ("rest", "sliding"):
        raise InvalidParameterError(f"start must be 'rest' or 'sliding', got {start!r}")
    _M, K, V = slider.mass, slider.stiffness, slider.drive
    mus = friction.static_friction
    if t_end is None:
        t_end = float(_horizon(friction, K, slider.mass, V, cycles))
    t_end = _pos(t_end, "t_end")
    segs = []   # (kind, t0, t1, payload)
    t = 0.0
    if start == "rest":
        phi, v = 0.0, 0.0
        stuck = True
    else:
        phi, v = float(friction(V)) / K + slider.damping * V / K, V * (1 + perturbation)
        stuck = False
    n_slips = 0
    while t < t_end:
        if stuck:
            t_go = t + max((mus / K - phi) / V, 0.0)
            t1 = min(t_go, t_end)
            segs.append(("stick", t, t1, phi))
            phi += V * (t1 - t)
            t = t1
            if t >= t_end:
                break
            stuck, v = False, 0.0
            continue
        sol, dense = _slip_phase(slider, friction, t, phi, v, t_end, rtol)
        if sol.status == -1:
            raise ConvergenceError(f"slip integration failed: {sol.message}")
        segs.append(("slip", t, sol.t[-1], dense))
        n_slips += 1
        t = float(sol.t[-1])
        phi, v = float(sol.y[0, -1]), 0.0
        if sol.status == 1:   # v returned to 0
            if abs(K * phi) <= mus:
                stuck = True
            elif K * phi < -mus:
                raise ConvergenceError("the spring pushes the cylinder backwards beyond mu_s; "
                                       "back-sliding is not modelled")
            else:
                v = 1e-12 * V
        if n_slips > 100000:  # pragma: no cover
            raise ConvergenceError("more than 1e5 slips: check the parameters")
    tt = np.linspace(0.0, t_end, samples)
    vel = np.zeros_like(tt)
    phis = np.zeros_like(tt)
    stk = np.zeros(tt.shape, bool)
    for kind, a, b, pay in segs:
        m = (tt >= a) & (tt <= b)
        if not m.any():
            continue
        if kind == "stick":
            phis[m] = pay + V * (tt[m] - a)
            vel[m] = 0.0
            stk[m] = True
        else:
            y = pay(tt[m])
            phis[m], vel[m] = y[0], y[1]
            stk[m] = False
    gran = np.where(stk, K * phis, friction(vel))
    steady_part = tt >= t_end / 3
    regime = classify_velocity(tt[steady_part], vel[steady_part], V)["regime"]
    slips = slip_statistics(segs, K, t_from=t_end / 3)
    return SliderRun(t=tt, velocity=vel, stretch=phis, stress=K * phis, granular=gran,
                     stuck=stk, regime=regime, slips=slips,
                     linear=linear_stability_quasi_steady(slider, friction), status=0,
                     message=f"{n_slips} slip phase(s) to t = {t_end:.4g}",
                     diagnostics={"t_end": t_end, "start": start, "segments": len(segs),
                                  "static_friction": mus, "U_s": friction.U_s})


def classify_velocity(t, v, drive: float, *, zero_band: float = 0.02,
                      stuck_fraction: float = 0.02, oscillation: float = 0.01) -> dict:
    """Stick-slip if the velocity distribution has a peak at ``v = 0``.

    The series is resampled uniformly in time.  Stick-slip: the fraction of time with
    ``|v| < zero_band * drive`` exceeds ``stuck_fraction`` *and* exceeds the fraction in
    the next band ``[zero_band, 2 zero_band) * drive`` (a peak, not a tail).  Otherwise
    ``"oscillating"`` if ``std(v) > oscillation * drive``, else ``"steady"``.
    """
    t = np.asarray(t, float)
    v = np.asarray(v, float)
    if t.size < 8:
        raise InvalidParameterError("classify_velocity needs at least 8 samples")
    tu = np.linspace(t[0], t[-1], max(t.size, 1000))
    vu = np.interp(tu, t, v)
    a = np.abs(vu) / drive
    f0 = float(np.mean(a < zero_band))
    f1 = float(np.mean((a >= zero_band) & (a < 2 * zero_band)))
    rel_std = float(np.std(vu) / drive)
    if f0 > stuck_fraction and f0 > f1:
        regime = "stick-slip"
    elif rel_std > oscillation:
        regime = "oscillating"
    else:
        regime = "steady"
    return {"regime": regime, "zero_fraction": f0, "next_band_fraction": f1,
            "relative_std": rel_std}


def slip_statistics(segments, stiffness: float, *, t_from: float = 0.0) -> dict:
    """Durations, stress drops and recurrence times of the slips starting after ``t_from``.

    ``segments`` as built by :func:`simulate_quasi_steady`: ``(kind, t0, t1, payload)``.
    Stress drops are ``K (phi_start - phi_end)``.
    """
    dur, drop, starts, vmax = [], [], [], []
    for kind, a, b, pay in segments:
        if kind != "slip" or a < t_from:
            continue
        ya, yb = pay(a), pay(b)
        tt = np.linspace(a, b, 64)
        dur.append(b - a)
        drop.append(stiffness * (ya[0] - yb[0]))
        starts.append(a)
        vmax.append(float(pay(tt)[1].max()))
    out = {"count": len(dur)}
    if dur:
        rec = np.diff(starts)
        out.update(duration_mean=float(np.mean(dur)), duration_std=float(np.std(dur)),
                   stress_drop_mean=float(np.mean(drop)), stress_drop_std=float(np.std(drop)),
                   recurrence_mean=float(np.mean(rec)) if rec.size else math.nan,
                   recurrence_std=float(np.std(rec)) if rec.size else math.nan,
                   peak_speed_mean=float(np.mean(vmax)))
    return out


# ---------------------------------------------------------- (b) with memory
def _coupled_jacobian(model, slider, z, U, phi):
    J, fU, gmu, gmuU = model.jacobian(z, U)
    m = len(z)
    M, K, G = slider.mass, slider.stiffness, slider.damping
    A = np.zeros((m + 2, m + 2))
    A[:m, :m] = J
    A[:m, m] = fU
    A[m, :m] = -gmu / M
    A[m, m] = -(gmuU + G) / M
    A[m, m + 1] = K / M
    A[m + 1, m] = -1.0
    return A


def linear_stability_coupled(slider: SpringSlider, model) -> dict:
    """Eigenvalues of steady sliding at ``v = V`` coupled to the transient gap.

    ``model`` is a :class:`~granshear.model.transient.TransientModel`.  Returns the
    ``growth_rate`` and ``frequency`` of the least stable eigenvalue, ``stable``, the
    slowest pure-flow relaxation time ``theta`` (from the gap's own Jacobian at fixed
    wall speed), the steady slope ``Z_0``, the frozen-temperature slope ``Z_inf = mu/V``
    and the one-relaxation-time :func:`one_time_critical_stiffness`.
    """
    V = slider.drive
    z, cell = model.steady_state(V)
    mu = cell.friction
    h = 1e-4 * V
    _z2, c2 = model.steady_state(V + h)
    _z1, c1 = model.steady_state(V - h)
    Z0 = (c2.friction - c1.friction) / (2 * h)
    phi = (mu + slider.damping * V) / slider.stiffness
    A = _coupled_jacobian(model, slider, z, V, phi)
    ev = np.linalg.eigvals(A)
    k = int(np.argmax(ev.real))
    evf = np.linalg.eigvals(model.jacobian(z, V)[0])
    theta = float(-1.0 / evf.real.max())
    Zinf = mu / V
    return {"growth_rate": float(ev.real[k]), "frequency": float(abs(ev.imag[k])),
            "stable": bool(ev.real[k] < 0), "theta": theta, "Z0": float(Z0), "Z_inf": Zinf,
            "friction": float(mu),
            "K_c_one_time": one_time_critical_stiffness(slider, theta, Z0, Zinf),
            "quasi_steady_hopf_margin": float(slider.damping + Z0)}


def one_time_critical_stiffness(slider: SpringSlider, theta: float, Z0: float,
                                Z_inf: float) -> float:
    """``K_c = -(Gamma + Z_0)/theta (1 + M/(theta (Gamma + Z_inf)))`` (0 if
    ``Gamma + Z_0 > 0``)."""
    G = slider.damping
    if G + Z0 >= 0:
        return 0.0
    return float(-(G + Z0) / theta * (1.0 + slider.mass / (theta * (G + Z_inf))))


def critical_stiffness_coupled(slider: SpringSlider, model, *, lo: float = 1e-8,
                               hi: float = 1e4) -> float:
    """Stiffness at which steady sliding of level (b) turns stable (bisection in ``ln K``).

    NaN if it is stable (or unstable) over the whole ``[lo, hi]``.
    """
    V = slider.drive
    z, cell = model.steady_state(V)

    def growth(lnK):
        s = replace(slider, stiffness=math.exp(lnK))
        phi = (cell.friction + s.damping * V) / s.stiffness
        return float(np.linalg.eigvals(_coupled_jacobian(model, s, z, V, phi)).real.max())

    a, b = math.log(lo), math.log(hi)
    ga, gb = growth(a), growth(b)
    if ga * gb > 0:
        return math.nan
    return math.exp(brentq(growth, a, b, xtol=1e-6))


def simulate_coupled(slider: SpringSlider, model, *, t_end: float,
                     perturbation: float = 1e-2, stick_speed: float = 1e-3,
                     samples: int = 2000, rtol: float = 1e-7, atol: float = 1e-10) -> SliderRun:
    """Level (b): the cylinder's speed as the moving-wall speed of the transient gap.

    Starts from steady sliding at ``V`` with the speed perturbed by ``perturbation * V``
    and integrates (BDF, analytic Jacobian) until ``t_end`` or until the cylinder
    nearly stops (``v < stick_speed * V``, status 1).  The model cannot restart a stuck
    layer: at rest it cools to ``T = 0`` in a finite time (``eps T ~ T**0.5``), where
    the viscosity diverges and no heat is produced, so what follows a stick is outside
    it (level (a) uses a static threshold instead).
    """
    t_end = _pos(t_end, "t_end")
    V, M, K, G = slider.drive, slider.mass, slider.stiffness, slider.damping
    z0, cell = model.steady_state(V)
    phi0 = (cell.friction + G * V) / K
    m = len(z0)
    y0 = np.concatenate([z0, [V * (1 + perturbation), phi0]])

    def f(t, y):
        z, U, phi = y[:m], y[m], y[m + 1]
        fz = model.rhs(z, U)
        with np.errstate(invalid="ignore"):
            mu = model._fields(z, U)[6][0]
        return np.concatenate([fz, [(K * phi - mu - G * U) / M, V - U]])

    def jac(t, y):
        # an accepted BDF state can lie a rounding step outside 0 < x < 1 (its last
        # Newton update is not evaluated); a zeroed entry only slows the next Newton
        # iteration, while the NaN right-hand side makes the integrator step back
        A = _coupled_jacobian(model, slider, y[:m], y[m], y[m + 1])
        return np.nan_to_num(A, nan=0.0, posinf=0.0, neginf=0.0)

    def stop(t, y):
        return y[m] - stick_speed * V

    def eos(t, y):
        # the slip heats the wall layer towards x = 1 (rho = 0): stop before the equation
        # of state leaves its range
        _, s = model.full(y[:m], y[m])
        return 0.95 - float(np.max(s * s))

    stop.terminal, stop.direction = True, -1
    eos.terminal, eos.direction = True, -1
    sol = solve_ivp(f, (0.0, t_end), y0, method="BDF", jac=jac, rtol=rtol, atol=atol,
                    events=(stop, eos), dense_output=True)
    if sol.status == -1:
        return SliderRun(*(np.empty(0),) * 6, regime="failed", slips={}, linear={},
                         status=2, message=sol.message)
    tt = np.linspace(0.0, sol.t[-1], samples)
    Y = sol.sol(tt)
    mu = np.array([model.wall_stress(Y[:m, i], Y[m, i]) for i in range(len(tt))])
    vel = Y[m]
    stuck = sol.status == 1 and len(sol.t_events[0]) > 0
    hot = sol.status == 1 and len(sol.t_events[1]) > 0
    status = 1 if sol.status == 1 else 0
    if stuck:
        regime, msg = "stick-slip", f"cylinder stopped (first stick) at t = {sol.t[-1]:.4g}"
    elif hot:
        regime = "unresolved"
        msg = (f"stopped at t = {sol.t[-1]:.4g}: the slip heated the wall layer to "
               "rho0 T/P = 0.95 (rho -> 0), outside the equation of state")
    else:
        late = tt > tt[-1] / 3
        regime, msg = classify_velocity(tt[late], vel[late], V)["regime"], "reached t_end"
    return SliderRun(t=tt, velocity=vel, stretch=Y[m + 1], stress=K * Y[m + 1], granular=mu,
                     stuck=vel < stick_speed * V, regime=regime, slips={},
                     linear=linear_stability_coupled(slider, model), status=status,
                     message=msg, diagnostics={"nfev": int(sol.nfev), "njev": int(sol.njev),
                                               "order": model.n})


# ------------------------------------------------------------ phase diagram
@dataclass
class PhaseDiagram:
    """Regimes over drive rates x air flows (level (a)).

    ``drive`` (units c of the reference pressure), ``air_flow`` (fractions of
    ``q_max``), ``regime`` (n_drive, n_air) strings, ``stable`` (linear prediction),
    ``growth_rate``, ``critical_air_flow`` (linear, per drive; NaN if none),
    ``stress_mean`` (mean spring stress in units of the reference pressure),
    ``granular_mean`` (mean granular stress, the spring's minus the bearing damping's),
    ``wall_ok`` (steady sliding at the drive keeps ``rho0 T0/P < 1`` at the wall; the
    flow curve is used beyond, as the model marks it, not dropped).
    """

    drive: np.ndarray
    air_flow: np.ndarray
    regime: np.ndarray
    stable: np.ndarray
    growth_rate: np.ndarray
    stress_mean: np.ndarray
    critical_air_flow: np.ndarray
    wall_ok: np.ndarray | None = None
    granular_mean: np.ndarray | None = None
    parameters: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.wall_ok is None:
            self.wall_ok = np.ones(self.regime.shape, bool)

    def agreement(self) -> float:
        """Fraction of cells where the simulation (steady vs not) agrees with linear stability."""
        sim_steady = self.regime == "steady"
        return float(np.mean(sim_steady == self.stable))

    def rows(self):
        for i, V in enumerate(self.drive):
            for j, q in enumerate(self.air_flow):
                yield {"drive": V, "air_flow": q, "pressure": 1 - q, "regime": self.regime[i, j],
                       "linear_stable": bool(self.stable[i, j]),
                       "growth_rate": self.growth_rate[i, j],
                       "stress_mean": self.stress_mean[i, j],
                       "granular_stress_mean": (math.nan if self.granular_mean is None
                                                else self.granular_mean[i, j]),
                       "drive_over_c": V / (1 - q) ** 0.5,
                       "wall_rho_positive": bool(self.wall_ok[i, j]),
                       "critical_air_flow": self.critical_air_flow[i]}


def critical_air_flow(slider: SpringSlider, friction: QuasiSteadyFriction, drive,
                      q_max: float = 1.0, p_min: float = 1e-4):
    """Air flow above which steady sliding is linearly stable (level (a)), per drive rate.

    Solves ``Gamma/p**0.5 + mu_ss'(V/p**0.5) = 0`` for ``p = 1 - q/q_max``.  NaN where
    steady sliding is still unstable at ``p = p_min``, or where the drive is at or below the
    cap speed ``U_s`` (on the static-friction plateau the criterion only tests the
    regularisation); 0 where it is stable already without air.
    """
    drive = np.atleast_1d(np.asarray(drive, float))
    out = np.full(drive.shape, np.nan)
    for i, V in enumerate(drive):
        def margin(lnp, V=V):
            return linear_stability_quasi_steady(
                slider.with_drive(V).at_pressure(math.exp(lnp)), friction)["hopf_margin"]

        if V <= friction.U_s:
            continue
        m0, m1 = margin(0.0), margin(math.log(p_min))
        if m0 > 0:
            out[i] = 0.0
        elif m1 > 0:
            out[i] = q_max * (1 - math.exp(brentq(margin, math.log(p_min), 0.0, xtol=1e-12)))
    return out


def _batch_quasi_steady(K, M, G, V, friction, t_end, *, steps_per_period=40,
                        growth_step=0.1, zero_band=0.02, stuck_fraction=0.02,
                        oscillation=0.01, max_iter=200000):
    """Level (a) for many sliders at once: RK4 with per-slider steps, analytic sticks.

    The step is ``min(period/steps_per_period, growth_step * M/|mu'(v)|)`` so the fast
    acceleration at small ``v`` is resolved; a slip ends where ``v`` crosses 0 (linear
    interpolation inside the step).  The velocity distribution after ``t_end/3`` is
    accumulated on the fly (time in ``|v| < zero_band V``, in the next band, moments) and
    classified as :func:`classify_velocity` does.  Returns a dict of arrays.
    """
    K, M, G, V, t_end = np.broadcast_arrays(*(np.asarray(a, float) for a in (K, M, G, V, t_end)))
    K, M, G, V, t_end = (a.ravel().copy() for a in (K, M, G, V, t_end))
    n = K.size
    mus = friction.static_friction
    period = 2 * np.pi * np.sqrt(M / K)
    t = np.zeros(n)
    phi = np.zeros(n)
    v = np.zeros(n)
    stuck = np.ones(n, bool)
    t_obs = t_end / 3
    acc = {k: np.zeros(n) for k in ("T", "z0", "z1", "v1", "v2", "s1")}
    slips = np.zeros(n, int)

    def accumulate(mask, a, b, v_mid, phi_mid):
        # time-weighted statistics on [a, b] clipped to t >= t_obs
        w = np.clip(b, t_obs, None) - np.clip(a, t_obs, None)
        w = np.where(mask, np.maximum(w, 0.0), 0.0)
        r = np.abs(v_mid) / V
        acc["T"] += w
        acc["z0"] += w * (r < zero_band)
        acc["z1"] += w * ((r >= zero_band) & (r < 2 * zero_band))
        acc["v1"] += w * v_mid
        acc["v2"] += w * v_mid**2
        acc["s1"] += w * K * phi_mid

    def accel(ph, vv):
        mu, _ = friction.vector(np.maximum(vv, 0.0))
        return (K * ph - mu - G * vv) / M

    for _ in range(max_iter):
        active = t < t_end
        if not active.any():
            break
        # sticks: jump to the release time (or the end)
        st = active & stuck
        if st.any():
            t_go = np.where(st, t + np.maximum((mus / K - phi) / V, 0.0), t)
            t1 = np.minimum(t_go, t_end)
            dphi = V * (t1 - t)
            # stress rises linearly: exact average over the clipped window
            a_, b_ = np.clip(t, t_obs, None), np.clip(t1, t_obs, None)
            phi_mid = phi + V * (0.5 * (a_ + b_) - t)
            accumulate(st, t, t1, np.zeros(n), phi_mid)
            phi = np.where(st, phi + dphi, phi)
            t = np.where(st, t1, t)
            stuck = np.where(st & (t < t_end), False, stuck)
        sl = (t < t_end) & ~stuck
        if not sl.any():
            continue
        _, dmu = friction.vector(np.maximum(v, 0.0))
        dt = np.minimum(period / steps_per_period,
                        growth_step * M / np.maximum(np.abs(dmu + G), 1e-300))
        dt = np.minimum(dt, t_end - t)
        dt = np.where(sl, dt, 0.0)
        k1p, k1v = V - v, accel(phi, v)
        k2p, k2v = V - (v + 0.5 * dt * k1v), accel(phi + 0.5 * dt * k1p, v + 0.5 * dt * k1v)
        k3p, k3v = V - (v + 0.5 * dt * k2v), accel(phi + 0.5 * dt * k2p, v + 0.5 * dt * k2v)
        k4p, k4v = V - (v + dt * k3v), accel(phi + dt * k3p, v + dt * k3v)
        phi_n = phi + dt / 6 * (k1p + 2 * k2p + 2 * k3p + k4p)
        v_n = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        # a slip ends where v crosses 0 from above
        ends = sl & (v_n <= 0.0) & (v > 0.0)
        frac = np.where(ends, v / np.where(ends, v - v_n, 1.0), 1.0)
        t_new = t + frac * dt
        phi_new = phi + frac * (phi_n - phi)
        v_new = np.where(ends, 0.0, v_n)
        accumulate(sl, t, t_new, 0.5 * (v + v_new), 0.5 * (phi + phi_new))
        slips += ends
        stick_now = ends & (np.abs(K * phi_new) <= mus)
        t = np.where(sl, t_new, t)
        phi = np.where(sl, phi_new, phi)
        v = np.where(sl, v_new, v)
        stuck = stuck | stick_now
    else:  # pragma: no cover
        raise ConvergenceError(f"batch slider integration did not finish in {max_iter} steps")
    T = np.maximum(acc["T"], 1e-300)
    f0, f1 = acc["z0"] / T, acc["z1"] / T
    mean = acc["v1"] / T
    std = np.sqrt(np.maximum(acc["v2"] / T - mean**2, 0.0)) / V
    regime = np.where((f0 > stuck_fraction) & (f0 > f1), "stick-slip",
                      np.where(std > oscillation, "oscillating", "steady"))
    return {"regime": regime, "zero_fraction": f0, "relative_std": std,
            "stress_mean": acc["s1"] / T, "slips": slips, "mean_speed": mean}


def _one_cell(args):
    slider, friction, V, q, cycles, samples = args
    s = slider.with_drive(V).at_pressure(1 - q)
    run = simulate_quasi_steady(s, friction, cycles=cycles, samples=samples)
    return run.regime, run.linear["stable"], run.linear["growth_rate"], \
        float(np.mean(run.stress[run.t >= run.t[-1] / 3])) * (1 - q)


def phase_diagram(slider: SpringSlider, friction: QuasiSteadyFriction, drive, air_flow, *,
                  q_max: float = 1.0, cycles: int = 10, samples: int = 2000,
                  progress=None) -> PhaseDiagram:
    """Simulate level (a) on a grid of drive rates (units c at the reference pressure) and
    air flows (``P = P0 (1 - q/q_max)``), from rest; classify each run.

    ``progress`` is an optional callable ``(done, total)``.
    """
    drive = np.asarray(drive, float)
    air = np.asarray(air_flow, float)
    pressure_from_air_flow(air, q_max)
    shape = (drive.size, air.size)
    regime = np.empty(shape, dtype=object)
    stable = np.zeros(shape, bool)
    growth = np.zeros(shape)
    stress = np.zeros(shape)
    cells = [slider.with_drive(V).at_pressure(1 - q / q_max) for V in drive for q in air]
    K = np.array([c.stiffness for c in cells])
    M = np.array([c.mass for c in cells])
    G = np.array([c.damping for c in cells])
    Vp = np.array([c.drive for c in cells])
    t_end = _horizon(friction, K, M, Vp, cycles)
    out = _batch_quasi_steady(K, M, G, Vp, friction, t_end)
    regime[...] = out["regime"].reshape(shape)
    pp = np.array([1 - q / q_max for V in drive for q in air])
    stress[...] = (out["stress_mean"] * pp).reshape(shape)
    # mean granular stress = mean spring stress - bearing damping x mean speed (the
    # inertial term averages out over whole cycles)
    granular = ((out["stress_mean"] - G * out["mean_speed"]) * pp).reshape(shape)
    for k, c in enumerate(cells):
        lin = linear_stability_quasi_steady(c, friction)
        stable.flat[k] = lin["stable"]
        growth.flat[k] = lin["growth_rate"]
    if progress is not None:
        progress(len(cells), len(cells))
    qc = critical_air_flow(slider, friction, drive, q_max)
    lim = friction.source.get("unphysical_above")
    wall_ok = (Vp < lim if lim else np.ones(Vp.shape, bool)).reshape(shape)
    return PhaseDiagram(drive=drive, air_flow=air, regime=regime.astype(str), stable=stable,
                        growth_rate=growth, stress_mean=stress, critical_air_flow=qc,
                        wall_ok=wall_ok, granular_mean=granular,
                        parameters={"slider": slider.__dict__, "q_max": q_max, "cycles": cycles,
                                    "static_friction": friction.static_friction,
                                    "friction_source": friction.source})
