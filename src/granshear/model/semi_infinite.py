r"""Exact solution of the semi-infinite cell at constant pressure (Sec. V.D.3).

With ``s = (rho0 T/P)**0.5`` and lengths in grain diameters the steady heat
equation (T_equ_full1) is

.. math:: s'' = \frac{1}{\delta^2}\left[s - \tau\,s\,\psi(s^2)\right],
          \qquad \tau = \frac{\rho_0 d^3}{\epsilon_0}\left(\frac{\sigma}{P}\right)^2 ,

and the shear rate is ``dV/dy = -(sigma/P) rho0 d^3 s psi(s^2)`` (speeds in
``(P/(m rho0))**0.5``).  Its first integral with ``E = 0`` (``s, s' -> 0`` far
from the wall) is ``delta^2 s'^2 = s^2 - tau Psi(s^2)``; the Kapitza condition
``s'(0) = -s_0/ell`` then fixes the friction explicitly in terms of the wall
temperature ``x_0 = s_0^2``:

.. math:: \left(\frac{\sigma}{P}\right)^2 = \frac{\epsilon_0\,\kappa\,x_0}{\rho_0 d^3\,\Psi(x_0)},
          \qquad \kappa = 1 - \delta^2/\ell^2 ,

and no slip (Eq. SIG_BC_final) gives the wall speed as one regular integral,

.. math:: U = \frac{\sigma}{P}\rho_0 d^3\,\delta\,s_0\int_0^1
          \frac{\psi(x_0 t^2)\,dt}{\sqrt{1-\kappa\,g(t)}},\qquad
          g(t) = \frac{\Psi(x_0 t^2)}{t^2\,\Psi(x_0)} .

The flow curve is therefore parametrised exactly by ``x_0``; :func:`flow_curve`
inverts ``U(x_0)`` for an array of wall speeds at once (vectorised tanh-sinh
quadrature plus safeguarded Newton steps), and :func:`profile` inverts
``y(s) = delta int_s^{s_0} dq / (q sqrt(1 - kappa g))`` for the profiles.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from ..errors import ConvergenceError, InvalidParameterError
from ._quad import segment_coefficients, segment_eval, segment_nodes, tanh_sinh
from .closure import Closure
from .validity import check_speeds, outside_validity, validity_warning

__all__ = ["FlowCurve", "SemiInfiniteProfile", "flow_curve", "profile", "wall_state",
           "speed_from_wall_temperature"]

# tanh-sinh level per piece of the split rule (:func:`_split_rule`), by steepness of the
# crossover; relative error of U(x0) against level 9 <= 5e-14 over 1.01 <= beta <= 25,
# 1e-8 <= x0 <= 1e12 (docs/model.md Sec. 3, tests/model/test_semi_infinite.py)
_TS_LEVEL_GENTLE = 4  # 2 x 51 nodes: default crossover, beta <= 2 (the default closure)
_TS_LEVEL = 5  # 2 x 102 nodes: 2 < beta <= 6, and user crossovers
_TS_LEVEL_STEEP = 6  # 2 x 203 nodes: beta > 6


def _ts_level(closure: Closure) -> int:
    """Tanh-sinh level per piece: the crossover of ``psi`` is narrower the larger ``beta``."""
    if closure.viscosity is not None:
        return _TS_LEVEL
    if closure.beta <= 2.0:
        return _TS_LEVEL_GENTLE
    return _TS_LEVEL if closure.beta <= 6.0 else _TS_LEVEL_STEEP


def _split_rule(closure: Closure, X, level: int):
    """Nodes ``t`` and weights, both (n, m), for ``int_0^1 f(X t^2) dt`` at each ``X`` (n,).

    ``psi(X t^2)`` turns from the power law ``(X t^2)^(beta-1)/eta1`` to ``1/eta0``
    at ``t_c = (x_c/X)^(1/2)``, ``x_c = (eta1/eta0)^(1/(beta-1))``, over a width
    ``~1/(beta-1)`` in ``ln t`` (its poles lie at ``ln t_c + i pi/(2 beta - 2)``);
    one tanh-sinh rule on [0, 1] resolves that only with ~1600 nodes at
    ``beta = 5``.  So the integral is split at ``a = min(t_c, 1)``: tanh-sinh in
    ``t`` on [0, a] (the algebraic end ``t^(2 beta - 2)`` at 0, the crossover at
    the other end) and tanh-sinh in ``ln t`` on [a, 1], where the tail
    ``~x_c/(X t^2)`` of the crossover varies on a scale of order one as well.
    """
    v, w = tanh_sinh(level)
    xc = (closure.eta1 / closure.eta0) ** (1.0 / (closure.beta - 1.0))
    a = np.minimum(np.sqrt(xc / X), 1.0)[:, None]
    if np.all(a == 1.0):  # no crossover inside [0, 1] (x_c >= X): one piece
        return np.broadcast_to(v, (a.shape[0], v.size)), np.broadcast_to(w, (a.shape[0], v.size))
    la = np.log(a)
    t_hi = np.exp(la * (1.0 - v[None, :]))
    t = np.concatenate([a * v[None, :], t_hi], axis=1)
    W = np.concatenate([a * w[None, :], -la * t_hi * w[None, :]], axis=1)
    return t, W


def _kernel(closure: Closure, X, t, x0, Psi0):
    """``psi(X t^2)`` and ``1 - kappa g`` with ``g = x0 Psi(X t^2) / (X t^2 Psi(x0))``, (n, m)."""
    Xt = X[:, None] * t**2
    with np.errstate(divide="ignore", invalid="ignore"):
        g = closure.kappa * closure.Psi(Xt) * x0[:, None] / (Xt * Psi0[:, None])
    # t = a v underflows to 0 only where v does (weight 0); g -> 0 there
    return closure.psi(Xt), np.where(Xt > 0, 1.0 - g, 1.0)


def friction_from_wall_temperature(closure: Closure, x0):
    """Exact ``sigma/P`` as a function of the wall temperature ``x0 = rho0 T0/P``."""
    x0 = np.asarray(x0, dtype=float)
    return np.sqrt(closure.eps0 * closure.kappa * x0 / (closure.rho0d3 * closure.Psi(x0)))


def speed_from_wall_temperature(closure: Closure, x0):
    """Exact wall speed ``U`` (units ``(P/(m rho0))**0.5``) for wall temperatures ``x0``."""
    x0 = np.atleast_1d(np.asarray(x0, dtype=float))
    mu = friction_from_wall_temperature(closure, x0)
    t, W = _split_rule(closure, x0, _ts_level(closure))
    psi, one_minus_kg = _kernel(closure, x0, t, x0, closure.Psi(x0))
    I = closure.delta * np.sqrt(x0) * (psi / np.sqrt(one_minus_kg) * W).sum(axis=1)
    return mu * closure.rho0d3 * I


def _newton_inversion(closure: Closure, lnU, z, zlo, zhi, rtol, maxiter):
    """Safeguarded Newton on ``ln U(ln x0) = ln U`` with exact evaluations."""
    h = 1e-6
    for it in range(1, maxiter + 1):
        f = np.log(speed_from_wall_temperature(closure, np.exp(z))) - lnU
        fp = (np.log(speed_from_wall_temperature(closure, np.exp(z + h))) - lnU - f) / h
        step = f / fp
        z = np.clip(z - step, zlo, zhi)
        if np.all(np.abs(step) < rtol):
            return z, it
    msg = f"flow-curve inversion did not converge in {maxiter} Newton steps"
    raise ConvergenceError(msg)


def _bracket(closure: Closure, Umin, Umax):
    lo, hi = -4.0, 4.0
    for _ in range(60):
        grid = np.linspace(lo, hi, int(8 * (hi - lo)) + 1)
        Ug = speed_from_wall_temperature(closure, np.exp(grid))
        if Ug[0] <= Umin and Ug[-1] >= Umax:
            break
        if Ug[0] > Umin:
            lo -= 4.0
        if Ug[-1] < Umax:
            hi += 4.0
    else:  # pragma: no cover - only for absurd speeds
        msg = "U outside the range the exact flow curve can bracket (ln x0 in [-240, 240])"
        raise ConvergenceError(msg)
    lnUg = np.log(Ug)
    if np.any(np.diff(lnUg) <= 0):
        msg = ("the exact U(T0) of this closure is not monotone: a wall speed has several "
               "steady states; use granshear.model.speed_from_wall_temperature to map them")
        raise ConvergenceError(msg)
    return grid, lnUg


_SEG_WIDTH = 1.0   # segment width in ln x0 of the Chebyshev table
_SEG_DEGREE = 16   # polynomial degree per segment (tail coefficients < 1e-13, tests/model)


def _chebyshev_table(closure: Closure, zlo, zhi):
    """Piecewise Chebyshev interpolant of ``ln U`` against ``ln x0`` (exact nodes)."""
    edges = np.arange(np.floor(zlo), np.ceil(zhi) + _SEG_WIDTH, _SEG_WIDTH)
    z = segment_nodes(edges, _SEG_DEGREE)
    lnU = np.log(speed_from_wall_temperature(closure, np.exp(z.ravel()))).reshape(z.shape)
    coef = segment_coefficients(lnU)
    tail = float(np.abs(coef[:, -2:]).max())
    return edges, coef, tail


def wall_state(closure: Closure, U, *, rtol: float = 1e-12, maxiter: int = 30,
               method: str = "auto"):
    """Wall temperature ``x0`` and friction for wall speeds ``U`` (exact inversion).

    ``method="newton"`` inverts every speed with exact quadratures;
    ``"table"`` inverts a piecewise Chebyshev interpolant of the exact
    ``ln U(ln x0)`` built on exact nodes (degree 16 per unit of ``ln x0``);
    ``"auto"`` uses the table above 64 speeds.  Returns
    ``(x0, friction, info)`` with ``info`` holding the method, Newton steps and,
    for the table, the largest tail coefficient (an interpolation-error bound).
    """
    U = np.asarray(U, dtype=float)
    flat = U.ravel()
    lnU = np.log(flat)
    grid, lnUg = _bracket(closure, flat.min(), flat.max())
    if method == "auto":
        method = "table" if flat.size > 64 else "newton"
    zlo = np.interp(lnU, lnUg, grid, left=grid[0]) - 0.5
    zhi = np.interp(lnU, lnUg, grid, right=grid[-1]) + 0.5
    z = PchipInterpolator(lnUg, grid)(lnU)
    info = {"method": method}
    if method == "newton":
        z, it = _newton_inversion(closure, lnU, z, zlo, zhi, rtol, maxiter)
        info["iterations"] = it
    elif method == "table":
        edges, coef, tail = _chebyshev_table(closure, zlo.min(), zhi.max())
        info["tail"] = tail
        for it in range(1, maxiter + 1):
            val, dval = segment_eval(edges, coef, z, derivative=True)
            step = (val - lnU) / dval
            z = np.clip(z - step, zlo, zhi)
            if np.all(np.abs(step) < rtol):
                break
        else:
            raise ConvergenceError("flow-curve table inversion did not converge")
        info["iterations"] = it
    else:
        raise InvalidParameterError(f"method must be 'auto', 'newton' or 'table', got {method!r}")
    x0 = np.exp(z).reshape(U.shape)
    return x0, friction_from_wall_temperature(closure, x0), info


def _check_speeds(U):
    return np.asarray(check_speeds(U), dtype=float)


@dataclass(frozen=True)
class FlowCurve:
    """Exact semi-infinite flow curve at constant pressure.

    Attributes
    ----------
    U : ndarray
        Wall speeds, units ``(P/(m rho0))**0.5``.
    friction : ndarray
        ``sigma/P`` at each speed.
    wall_temperature : ndarray
        ``rho0 T0 / P`` at the moving wall.
    unphysical : ndarray of bool
        Where ``rho0 T0/P >= 1``: the asymptotic equation of state then gives
        ``rho <= 0`` at the wall.  Values are kept, only marked.
    closure : Closure
    info : dict
        Inversion method, Newton steps, interpolation-error bound.
    """

    U: np.ndarray
    friction: np.ndarray
    wall_temperature: np.ndarray
    unphysical: np.ndarray
    closure: Closure
    info: dict = field(default_factory=dict)

    @property
    def outside_validity(self) -> np.ndarray:
        """Alias of the ``unphysical`` attribute: the marker every granshear table carries."""
        return self.unphysical

    @property
    def warnings(self) -> list[str]:
        """One line where some speeds leave the model's validity, else empty."""
        w = validity_warning(self.wall_temperature, self.U, what="flow curve",
                             coordinate_name="U", unit="(P/(m rho0))^0.5")
        return [w] if w else []

    @property
    def stress(self):
        """Alias of ``friction`` (stress in units of P)."""
        return self.friction

    def as_dict(self):
        return {"U": self.U, "friction": self.friction,
                "wall_temperature": self.wall_temperature, "unphysical": self.unphysical}


def flow_curve(closure: Closure, U, *, method: str = "auto") -> FlowCurve:
    """Exact friction ``sigma/P`` and wall temperature against wall speed ``U``.

    Parameters
    ----------
    closure : Closure
    U : array_like
        Wall speeds (> 0) in units of ``(P/(m rho0))**0.5``; any shape.
    method : {"auto", "newton", "table"}
        Inversion of the exact ``U(x0)``; see :func:`wall_state`.

    Returns
    -------
    FlowCurve
    """
    U = _check_speeds(U)
    x0, mu, info = wall_state(closure, U, method=method)
    return FlowCurve(U=U, friction=mu, wall_temperature=x0, unphysical=x0 >= 1.0,
                     closure=closure, info=info)


@dataclass(frozen=True)
class SemiInfiniteProfile:
    """Profiles across the semi-infinite cell (grain units).

    Attributes
    ----------
    y : ndarray
        Distance from the moving wall, in d.
    temperature : ndarray
        ``rho0 T/P = 1 - rho/rho_c``.
    fluctuation : ndarray
        ``(rho0 T/P)**0.5 = deltaV / (P/(m rho0))**0.5``.
    velocity : ndarray
        ``V`` in units of ``(P/(m rho0))**0.5``; ``V(0) = U``, ``V -> 0``.
    density : ndarray
        ``rho d^3``.
    packing_fraction : ndarray
        ``phi_c (1 - x)``.
    shear_rate : ndarray
        ``dV/dy`` (negative: V decreases away from the wall), units speed/d.
    friction, wall_temperature, U : float
    heat_flux_in : float
        Heat flux entering at the moving wall, units ``P (P/(m rho0))**0.5``.
    dissipation : float
        Total loss ``int eps T dy`` over the half-space, same units.
    work : float
        ``sigma U``, the power the wall does, same units.
    """

    y: np.ndarray
    temperature: np.ndarray
    fluctuation: np.ndarray
    velocity: np.ndarray
    density: np.ndarray
    packing_fraction: np.ndarray
    shear_rate: np.ndarray
    U: float
    friction: float
    wall_temperature: float
    heat_flux_in: float
    dissipation: float
    work: float
    closure: Closure = field(repr=False)

    @property
    def energy_residual(self) -> float:
        """``(work + heat_flux_in - dissipation) / dissipation``: zero in the exact solution."""
        return (self.work + self.heat_flux_in - self.dissipation) / self.dissipation

    @property
    def outside_validity(self) -> np.ndarray:
        """Per point: ``rho0 T/P >= 1`` (packing fraction <= 0), see :mod:`.validity`."""
        return outside_validity(self.temperature)

    @property
    def warnings(self) -> list[str]:
        """One line where the profile leaves the model's validity, else empty."""
        w = validity_warning(self.temperature, self.y, what="profile")
        return [w] if w else []


_DEPTH_DEGREE = 24  # Chebyshev degree per segment of the depth table


def _depth_table(closure: Closure, s0: float, Psi0: float, zmin: float):
    r"""Piecewise Chebyshev table of ``H(z) = int_z^{ln s0} kappa g / (r (1 + r)) dz'``.

    ``y(s) = delta [ln(s0/s) + H(ln s)]`` with ``r = (1 - kappa g)^(1/2)`` is
    ``delta int_{ln s}^{ln s0} dz / r``: the length is exact and ``H`` holds the
    rest.  Its integrand depends on ``z`` only, so one table serves every depth:
    Chebyshev interpolation of degree 24 on segments of width
    ``min(1, pi/(2 beta - 2))`` in ``z`` (the poles of ``psi`` lie ``pi/(2 beta - 2)``
    off the real axis at the crossover ``z_c = ln x_c / 2``, an edge of the table),
    integrated term by term.  Below ``z_cut`` the remainder is < 1e-17: since
    ``psi(x) <= x^(beta-1)/eta1``, ``kappa g/(r (1 + r)) <= C e^(2 (beta-1) z)``.
    (One 64-node Gauss-Legendre rule per depth was 6.7e-6 off at ``beta = 5``.)
    Returns ``(edges, F, I, above)``: antiderivative coefficients per segment
    (zero at its lower edge), segment integrals and the integral above each one.
    """
    b = closure.beta - 1.0
    z0 = math.log(s0)
    lo = min(zmin, z0 - 1e-6)
    if closure.viscosity is None:
        width = min(1.0, 0.5 * math.pi / b)
        sk = math.sqrt(1.0 - closure.kappa)
        C = closure.kappa * s0**2 / (closure.beta * closure.eta1 * Psi0 * sk * (1.0 + sk))
        z_cut = math.log(1e-17 * 2.0 * b / C) / (2.0 * b)
        lo = max(lo, min(z_cut, z0 - 1e-6))
    else:
        width = 0.25
    zc = 0.5 * math.log(closure.eta1 / closure.eta0) / b
    cuts = [lo, zc, z0] if lo < zc < z0 else [lo, z0]
    edges = np.concatenate([np.linspace(p, q, max(1, math.ceil((q - p) / width)) + 1)[:-1]
                            for p, q in itertools.pairwise(cuts)] + [[z0]])
    z = segment_nodes(edges, _DEPTH_DEGREE)
    X = np.exp(2 * z)
    kg = closure.kappa * closure.Psi(X) * s0**2 / (X * Psi0)
    r = np.sqrt(1.0 - kg)
    coef = segment_coefficients(kg / (r * (1.0 + r)))
    F = np.polynomial.chebyshev.chebint(coef, lbnd=-1, axis=1) * (0.5 * np.diff(edges))[:, None]
    I = F.sum(axis=1)  # T_k(1) = 1
    above = np.concatenate([np.cumsum(I[::-1])[::-1][1:], [0.0]])
    return edges, F, I, above


def _depth_of(closure: Closure, table, lns, s0, Psi0):
    """Distance ``y(s)`` from the wall for ``ln s`` (array), and ``dy/d ln s``."""
    edges, F, I, above = table
    z = np.maximum(lns, edges[0])
    seg = np.clip(np.searchsorted(edges, z) - 1, 0, len(edges) - 2)
    H = above[seg] + I[seg] - segment_eval(edges, F, z)
    y = closure.delta * ((math.log(s0) - lns) + H)
    Xs = np.exp(2 * lns)
    gs = closure.kappa * closure.Psi(Xs) * s0**2 / (Xs * Psi0)
    return y, -closure.delta / np.sqrt(1.0 - gs)


def profile(closure: Closure, U: float, y=None, *, n: int = 201, depth: float | None = None
            ) -> SemiInfiniteProfile:
    """Exact temperature, velocity and density profiles of the semi-infinite cell.

    Parameters
    ----------
    closure : Closure
    U : float
        Wall speed, units ``(P/(m rho0))**0.5``.
    y : array_like, optional
        Distances from the wall (d, >= 0).  Default ``n`` points on ``[0, depth]``
        with ``depth = 8 delta``.
    """
    U = float(_check_speeds(np.array([U]))[0])
    if y is None:
        depth = 8.0 * closure.delta if depth is None else float(depth)
        if not (math.isfinite(depth) and depth > 0):
            raise InvalidParameterError(
                f"depth must be finite and > 0 (profile depth in d), got {depth!r}")
        y = np.linspace(0.0, depth, n)
    y = np.asarray(y, dtype=float)
    if np.any(~np.isfinite(y)) or np.any(y < 0):
        raise InvalidParameterError("y must be finite and >= 0 (distance from the moving wall, d)")
    x0, mu, _ = wall_state(closure, np.array([U]), method="newton")
    x0, mu = float(x0[0]), float(mu[0])
    s0 = np.sqrt(x0)
    Psi0 = float(closure.Psi(x0))
    d, ell = closure.delta, closure.ell
    yf = y.ravel()
    # y(ln s) is decreasing with slope in [-ell, -delta]: bracket, then Newton
    zhi = np.log(s0) - yf / ell
    zlo = np.log(s0) - yf / d
    z = 0.5 * (zlo + zhi)
    table = _depth_table(closure, s0, Psi0, float(zlo.min()) if zlo.size else math.log(s0))
    for _ in range(60):
        yy, dy = _depth_of(closure, table, z, s0, Psi0)
        step = (yy - yf) / dy
        z = np.clip(z - step, zlo, zhi)
        if np.all(np.abs(step) < 1e-13 * np.maximum(1.0, np.abs(z))):
            break
    else:  # pragma: no cover
        raise ConvergenceError("profile inversion y(s) did not converge")
    s = np.exp(z)
    X = s**2
    # velocity: V(s) = mu rho0d3 delta s int_0^1 psi(s^2 t^2)/sqrt(1 - kappa g) dt
    level = _ts_level(closure)
    t, W = _split_rule(closure, X, level)
    psi, one_minus_kg = _kernel(closure, X, t, np.full(X.shape, x0), np.full(X.shape, Psi0))
    V = mu * closure.rho0d3 * d * s * (psi / np.sqrt(one_minus_kg) * W).sum(axis=1)
    V[yf == 0] = U
    gamma = -mu * closure.rho0d3 * s * closure.psi(X)
    # energy budget (units P c): int_0^inf s dy = delta s0 int_0^1 dt / sqrt(1 - kappa g)
    t0, W0 = _split_rule(closure, np.array([x0]), level)
    _, one_minus_kg0 = _kernel(closure, np.array([x0]), t0, np.array([x0]), np.array([Psi0]))
    int_s = d * s0 * (W0 / np.sqrt(one_minus_kg0)).sum()
    shape = y.shape
    return SemiInfiniteProfile(
        y=y, temperature=X.reshape(shape), fluctuation=s.reshape(shape),
        velocity=V.reshape(shape), density=(closure.rho_c_d3 * (1 - X)).reshape(shape),
        packing_fraction=(closure.phi_c * (1 - X)).reshape(shape),
        shear_rate=gamma.reshape(shape), U=U, friction=mu, wall_temperature=x0,
        heat_flux_in=2 * closure.lambda0 / closure.rho0d3 * s0 / ell,
        dissipation=closure.eps0 * int_s, work=mu * U, closure=closure)
