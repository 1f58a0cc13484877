"""The local mu(I) rheology in the cells of :mod:`granshear.model`."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from ..errors import InvalidParameterError
from ._cell import (
    check_positive,
    check_resolution,
    check_speeds,
    gauss,
    graded_panels,
    stress_field,
)
from .base import Theory, TheoryFlowCurve, TheoryResult, check_cell

__all__ = ["MuI"]

_GAUSS = 16
#: largest inertial number solved for: beyond it mu = mu_2 to (mu_2 - mu_s) I_0/I_CAP ~ 1e-9
I_CAP = 1e8


class MuI(Theory):
    r"""Local inertial rheology mu(I) (GDR MiDi 2004; Jop, Forterre & Pouliquen 2006).

    .. math:: \mu(I) = \mu_s + \frac{\mu_2 - \mu_s}{I_0/I + 1},
              \qquad I = \dot\gamma d \sqrt{\rho_s/P},

    inverted as :math:`I(\mu) = I_0 (\mu - \mu_s)/(\mu_2 - \mu)` for
    :math:`\mu_s < \mu < \mu_2` and :math:`I = 0` (no flow, the velocity
    gradient exactly zero) where :math:`\mu \le \mu_s`.  Optional dilatancy law
    :math:`\phi(I) = \phi_{max} - a I` (Forterre & Pouliquen, Annu. Rev. Fluid
    Mech. 40, 1 (2008); Pouliquen et al., J. Stat. Mech. P07020 (2006)).

    Parameters
    ----------
    mu_s, mu_2 : float
        Static and limiting friction, ``0 < mu_s < mu_2 < 10``.  Defaults are the
        glass-bead values of Jop, Forterre & Pouliquen, Nature 441, 727 (2006):
        ``mu_s = tan 20.9 deg = 0.3819``, ``mu_2 = tan 32.76 deg = 0.6435``.
    I_0 : float
        Inertial-number scale in (0, 1e3); default 0.278 (same source).
    phi_max, a : float or None
        Dilatancy law ``phi(I) = phi_max - a I`` (``0 < phi_max < 1``, ``0 < a < 1e3``),
        both or neither; with it ``packing_fraction`` is predicted, else None.
        Typical glass-bead values ``phi_max ~ 0.6``, ``a ~ 0.3``.
    phi : float
        Packing fraction that weighs the grains under a body force
        (``dP/dy = phi G``) when no dilatancy law is given; default 0.6.  With
        the law the weight is ``phi(I(y))`` (``phi_max`` where at rest):
        ``dP/dy = G phi(I(tau/P))`` is integrated across the gap (DOP853, rtol
        1e-11) and the shear stress ``tau`` found by a root; speeds that would
        need ``phi(I) <= 0`` are status 1.

    Notes
    -----
    In the planar cell at constant pressure the stress ratio is uniform, so
    ``I = U/H`` and the profile is linear.  In the annulus ``mu = mu_w (R/r)^2``
    and the flow stops at the yield radius ``r_c = R (mu_w/mu_s)^{1/2}``; the
    velocity is the quadrature :math:`V(r) = r \int_r^{r_c} \dot\gamma/r'\,dr'`
    taken up to ``r_c`` exactly (geometric Gauss panels toward the moving wall,
    where ``I`` peaks).  A flowing zone thinner than the output grid's spacing is
    status 1.  Lengths in d, stresses in P, speeds in ``(P/rho_s)**0.5``.
    """

    name = "mu_i"
    parameters = ("mu_s", "mu_2", "I_0", "phi_max", "a", "phi")
    predicts = frozenset({"velocity"})

    def __init__(self, mu_s: float = 0.3819, mu_2: float = 0.6435, I_0: float = 0.278,
                 phi_max: float | None = None, a: float | None = None, phi: float = 0.6):
        # upper bounds far beyond any calibration (mu(I) would underflow to mu_s there)
        self.mu_s = check_positive("mu_s", mu_s, upper=10.0)
        self.mu_2 = check_positive("mu_2", mu_2, upper=10.0)
        if self.mu_2 <= self.mu_s:
            raise InvalidParameterError(
                f"mu_2 must exceed mu_s (mu_2={mu_2!r}, mu_s={mu_s!r}); mu(I) rises from "
                f"mu_s to mu_2")
        self.I_0 = check_positive("I_0", I_0, upper=1e3)
        if (phi_max is None) != (a is None):
            raise InvalidParameterError(
                "phi_max and a (dilatancy law phi = phi_max - a I) go together: give both "
                f"or neither, got phi_max={phi_max!r}, a={a!r}")
        self.phi_max = check_positive("phi_max", phi_max, allow_none=True, upper=1.0)
        self.a = check_positive("a", a, allow_none=True, upper=1e3)
        self.phi = check_positive("phi", phi, upper=1.0)
        if self.phi_max is not None:
            self.predicts = frozenset({"velocity", "packing_fraction"})

    # -- pure functions -------------------------------------------------------------
    def friction_law(self, I):
        """``mu(I)`` for inertial numbers ``I >= 0`` (array)."""
        I = np.asarray(I, dtype=float)
        return self.mu_s + (self.mu_2 - self.mu_s) * I / (self.I_0 + I)

    def inertial_number(self, mu):
        """``I(mu)``: 0 where ``mu <= mu_s``, inf where ``mu >= mu_2``."""
        mu = np.asarray(mu, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = self.I_0 * (mu - self.mu_s) / (self.mu_2 - mu)
        out = np.where(mu <= self.mu_s, 0.0, out)
        return np.where(mu >= self.mu_2, np.inf, out)

    def packing_fraction(self, I):
        """``phi(I) = phi_max - a I``; None without a dilatancy law."""
        if self.phi_max is None:
            return None
        return self.phi_max - self.a * np.asarray(I, dtype=float)

    # -- the cell ---------------------------------------------------------------------
    def _inertial(self, sf, Imax, y):
        """``I(y)`` when the largest stress ratio in the gap is ``mu(Imax)`` (no cancellation)."""
        dmu = self.mu_2 - self.mu_s
        excess = dmu * Imax / (self.I_0 + Imax)  # mu_max - mu_s
        gap = dmu * self.I_0 / (self.I_0 + Imax)  # mu_2 - mu_max
        drop = (self.mu_s + excess) * sf.deficit(y)  # mu_max - mu(y)
        with np.errstate(divide="ignore", invalid="ignore"):
            I = self.I_0 * (excess - drop) / (gap + drop)
        return np.where(excess > drop, I, 0.0)

    def _integrand(self, sf, Imax, y):
        """``gdot(y) / r(y)`` (planar: ``gdot``), ``gdot = sqrt(P) I``."""
        g = self._inertial(sf, Imax, y)
        if sf.body_force != 0.0:
            g = g * np.sqrt(sf.pressure(y))
        return g / sf.radius(y)

    def _flowing(self, sf, Imax):
        mu_max = float(self.friction_law(Imax))
        return sf.above(self.mu_s / mu_max * sf.shape_max)

    def _wall_speed(self, sf, Imax):
        a, b = self._flowing(sf, Imax)
        if b <= a:
            return 0.0
        edges = graded_panels(a, b, sf.peak if sf.peak in (a, b) else a)
        x, w = gauss(_GAUSS)
        h = np.diff(edges)
        nodes = edges[:-1, None] + h[:, None] * x[None, :]
        J = float((h[:, None] * w[None, :] * self._integrand(sf, Imax, nodes)).sum())
        return J * float(sf.radius(0.0))

    def _solve_imax(self, sf, U):
        """Largest inertial number in the gap for wall speed ``U`` (root in log I).

        Returns ``(I_max, calls)``; ``I_max = inf`` when ``U`` needs more than
        :data:`I_CAP` (``mu`` equal to ``mu_2`` to ~1e-9), NaN without a bracket.
        """
        H = sf.height
        if not sf.annular and sf.body_force == 0.0:
            return (U / H if U / H <= I_CAP else math.inf), 0
        logU = math.log(U)
        tmax = math.log(I_CAP)

        def f(t):
            return math.log(max(self._wall_speed(sf, math.exp(t)), 1e-300)) - logU

        t0 = min(math.log(U / H), tmax)
        lo = hi = t0
        flo = fhi = f(t0)
        k = 0
        while flo > 0 and k < 200:
            lo -= 2.0
            flo = f(lo)
            k += 1
        while fhi < 0 and hi < tmax:
            hi = min(hi + 2.0, tmax)
            fhi = f(hi)
            k += 1
        if fhi < 0:
            return math.inf, k
        if flo > 0:
            return math.nan, k
        if flo == 0 or fhi == 0:
            return math.exp(lo if flo == 0 else hi), k
        t, r = brentq(f, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps, full_output=True)
        return math.exp(t), k + r.function_calls

    @staticmethod
    def _fail(Imax):
        if math.isinf(Imax):
            return 1, (f"wall speed beyond what mu(I) carries: it needs I > {I_CAP:.0e} at the "
                       f"wall, where mu = mu_2 to rounding (the annulus gains speed only as "
                       f"log(1/(mu_2 - mu_w)))")
        return 2, "no bracket for the wall stress found"

    def _state(self, U, height, inner_radius, body_force, n):
        U, H, R, G = check_cell(U, height, inner_radius, body_force)
        n = check_resolution(n, 201, 3, 10**7, "grid points across the gap")
        sf = stress_field(H, R, G, self.phi)
        Imax, calls = self._solve_imax(sf, U)
        return U, H, R, G, n, sf, Imax, calls

    def solve_cell(self, U: float, height: float, *, inner_radius: float | None = None,
                   body_force: float = 0.0, n: int | None = None) -> TheoryResult:
        """Steady state at wall speed ``U`` ((P/rho_s)^1/2) in a gap ``height`` (d).

        ``n`` is the number of points of the uniform output grid (default 201);
        the velocity at each is the exact quadrature, not an interpolation.
        """
        if self.phi_max is not None and body_force != 0.0:
            return self._solve_dilatant(U, height, body_force, n)
        U, H, R, G, n, sf, Imax, calls = self._state(U, height, inner_radius, body_force, n)
        base = {"theory": self.name, "U": U, "height": H, "inner_radius": R, "body_force": G,
                    "params": self.params()}
        if not math.isfinite(Imax):
            status, msg = self._fail(Imax)
            return TheoryResult(status=status, message=msg,
                                diagnostics={"function_calls": calls}, **base)
        mu_max = float(self.friction_law(Imax))
        mu_w = mu_max * float(sf.shape(0.0)) / sf.shape_max
        a, b = self._flowing(sf, Imax)
        y = np.linspace(0.0, H, n)
        h = H / (n - 1)
        diag = {"function_calls": calls, "flowing_zone": (a, b), "flowing_width": b - a,
                "grid_spacing": h, "max_inertial_number": Imax}
        if b - a < h:
            diag["friction_estimate"] = mu_w
            return TheoryResult(
                status=1, message=(
                    f"flowing zone ({b - a:.3g} d wide) is thinner than the grid spacing "
                    f"({h:.3g} d): U={U:.3g} is below what n={n} resolves; raise n or U"),
                diagnostics=diag, **base)
        exact = partial(self._profiles_at, sf, Imax, a, b, U, mu_w)
        prof = exact(y)
        V = prof["velocity"] * U
        phi = prof["packing_fraction"]
        status, msg = 0, "steady flowing state found"
        valid = None
        if phi is not None:
            valid = phi > 0
            if not valid.all():
                status, msg = 3, ("dilatancy law gives phi <= 0 where I > phi_max/a "
                                  f"= {self.phi_max / self.a:.3g}")
        diag["velocity_residual"] = abs(V[0] - U) / U
        return TheoryResult(status=status, message=msg, y=y, velocity=prof["velocity"],
                            friction=mu_w, stress_ratio=prof["stress_ratio"],
                            shear_rate=prof["shear_rate"], packing_fraction=phi,
                            pressure=prof["pressure"], valid=valid, diagnostics=diag,
                            exact=exact, **base)

    def _profiles_at(self, sf, Imax, a, b, U, mu_w, y):
        """The profiles at any ``y`` in ``[0, H]`` (d), keys as :class:`TheoryResult`'s:
        the velocity by quadrature from the wall at rest, the rest in closed form."""
        y = np.asarray(y, dtype=float)
        grid, inv = np.unique(np.concatenate([[0.0], y.ravel(), [sf.height]]),
                              return_inverse=True)
        V = self._profile(sf, Imax, grid, a, b)[inv[1:-1]].reshape(y.shape)
        I = self._inertial(sf, Imax, y)
        P = sf.pressure(y)
        return {"velocity": V / U, "stress_ratio": mu_w * sf.shape(y),
                "shear_rate": I * np.sqrt(P), "fluctuation": None,
                "packing_fraction": self.packing_fraction(I),
                "pressure": None if sf.body_force == 0.0 else P}

    def _profile(self, sf, Imax, y, a, b):
        """``V(y_i)``: Gauss quadrature per grid interval clipped to the flowing zone
        ``[a, b]``."""
        x, w = gauss(_GAUSS)
        lo = np.clip(y[:-1], a, b)
        hi = np.clip(y[1:], a, b)
        h = hi - lo
        nodes = lo[:, None] + h[:, None] * x[None, :]
        J = (h[:, None] * w[None, :] * self._integrand(sf, Imax, nodes)).sum(axis=1)
        # the interval at the wall where I peaks: geometric panels
        k = 0 if sf.peak == 0.0 else len(J) - 1
        if h[k] > 0:
            edges = graded_panels(lo[k], hi[k], sf.peak)
            he = np.diff(edges)
            ne = edges[:-1, None] + he[:, None] * x[None, :]
            J[k] = (he[:, None] * w[None, :] * self._integrand(sf, Imax, ne)).sum()
        tail = np.concatenate([np.cumsum(J[::-1])[::-1], [0.0]])
        return tail * sf.radius(y)

    def flow_curve(self, U, height: float, *, inner_radius: float | None = None,
                   body_force: float = 0.0, n: int | None = None) -> TheoryFlowCurve:
        """Wall friction at every speed of ``U`` (1-D array, (P/rho_s)^1/2); no profiles built."""
        U = check_speeds(U)
        fr = np.full(U.shape, np.nan)
        st = np.zeros(U.shape, dtype=int)
        msgs = []
        for i, u in enumerate(U):
            if self.phi_max is not None and body_force != 0.0:
                r = self._solve_dilatant(u, height, body_force, n, profile=False)
                st[i] = r.status
                fr[i] = r.friction if r.success else np.nan
                if r.status:
                    msgs.append(f"U={u:.4g}: {r.message}")
                continue
            _, H, _R, _G, nn, sf, Imax, _ = self._state(u, height, inner_radius, body_force, n)
            if not math.isfinite(Imax):
                st[i], msg = self._fail(Imax)
                msgs.append(f"U={u:.4g}: {msg}")
                continue
            a, b = self._flowing(sf, Imax)
            if b - a < H / (nn - 1):
                st[i] = 1
                msgs.append(f"U={u:.4g}: flowing zone ({b - a:.3g} d) thinner than the grid "
                            f"spacing ({H / (nn - 1):.3g} d)")
                continue
            fr[i] = float(self.friction_law(Imax)) * float(sf.shape(0.0)) / sf.shape_max
        return TheoryFlowCurve(self.name, U, fr, st, float(height), inner_radius,
                               float(body_force), msgs, self.params())

    # -- body force with the dilatancy law weighing the grains --------------------------------
    def _column(self, tau, G, H, dense=False):
        """Pressure and velocity across the gap for uniform shear stress ``tau``, weight phi(I).

        ``dP/dy = G phi(I(tau/P))``, ``dV/dy = -P^1/2 I``, ``P(H) = 1``: static (``phi = phi_max``,
        ``P`` linear) where ``tau/P <= mu_s``; the flowing part by DOP853 (rtol 1e-11)
        from the yield point.  Returns (V(0), P(0), interval of flow, solution or None).
        """
        phm, a = self.phi_max, self.a
        Pc = tau / self.mu_s  # flowing where P < Pc

        def inertial(P):
            mu = tau / P
            return self.I_0 * (mu - self.mu_s) / (self.mu_2 - mu) if mu > self.mu_s else 0.0

        def rhs(y, z):
            I = inertial(z[0])
            return [G * (phm - a * I), -math.sqrt(z[0]) * I]

        opts = {"method": "DOP853", "rtol": 1e-11, "atol": 1e-14, "dense_output": dense}
        if G > 0:  # P falls toward the moving wall: flow from the yield point down to y = 0
            y0 = H if Pc >= 1.0 else H - (1.0 - Pc) / (G * phm)
            if y0 <= 0.0:
                return 0.0, 1.0 - G * phm * H, (0.0, 0.0), None
            sol = solve_ivp(rhs, (y0, 0.0), [min(Pc, 1.0), 0.0], **opts)
            return sol.y[1, -1], sol.y[0, -1], (0.0, y0), sol
        # G < 0: P rises toward the moving wall; flow from y = H down to the yield point
        if Pc <= 1.0:
            return 0.0, 1.0 - G * phm * H, (H, H), None

        def reach(y, z):
            return z[0] - Pc

        reach.terminal = True
        sol = solve_ivp(rhs, (H, 0.0), [1.0, 0.0], events=reach, **opts)
        yc = sol.t[-1]
        P0 = sol.y[0, -1] - G * phm * yc  # static below the yield point
        return sol.y[1, -1], P0, (yc, H), sol

    def _solve_dilatant(self, U, height, body_force, n, profile=True):
        """Body-force cell with the weight from phi(I): root in the shear stress."""
        U, H, _, G = check_cell(U, height, None, body_force)
        n = check_resolution(n, 201, 3, 10**7, "grid points across the gap")
        if G * self.phi_max * H >= 1.0:
            raise InvalidParameterError(
                f"body_force={body_force!r} with phi_max={self.phi_max} over height={height!r} "
                f"could leave no pressure at the moving wall (needs phi_max*G*H < 1)")
        base = {"theory": self.name, "U": U, "height": H, "inner_radius": None,
                "body_force": G, "params": self.params()}
        # the shear stress where the flow starts, and where phi(I) = 0 (I = phi_max/a)
        lo = self.mu_s * (1.0 - G * self.phi_max * H) if G > 0 else self.mu_s
        hi = float(self.friction_law(self.phi_max / self.a)) * (1 - 1e-12)
        v_hi = self._column(hi, G, H)[0]
        if v_hi < U:
            return TheoryResult(status=1, message=(
                f"wall speed beyond what the dilatancy law carries: at phi(I) = 0 "
                f"(I = phi_max/a = {self.phi_max / self.a:.3g}) the wall moves at {v_hi:.4g}"),
                **base)
        tau = brentq(lambda t: self._column(t, G, H)[0] - U, lo, hi, xtol=1e-15,
                     rtol=4 * np.finfo(float).eps)
        V0, P0, (a, b), sol = self._column(tau, G, H, dense=profile)
        mu_w = tau / P0
        h = H / (n - 1)
        diag = {"flowing_zone": (a, b), "flowing_width": b - a, "grid_spacing": h,
                "velocity_residual": abs(V0 - U) / U, "shear_stress": tau}
        if b - a < h:
            diag["friction_estimate"] = mu_w
            return TheoryResult(status=1, message=(
                f"flowing zone ({b - a:.3g} d wide) is thinner than the grid spacing "
                f"({h:.3g} d): U={U:.3g} is below what n={n} resolves; raise n or U"),
                diagnostics=diag, **base)
        if not profile:
            return TheoryResult(status=0, message="steady flowing state found", friction=mu_w,
                                diagnostics=diag, **base)
        y = np.linspace(0.0, H, n)
        exact = partial(self._column_at, sol, tau, G, H, (a, b), P0, V0, U)
        prof = exact(y)
        phi = prof["packing_fraction"]
        return TheoryResult(status=0, message="steady flowing state found", y=y,
                            velocity=prof["velocity"], friction=mu_w,
                            stress_ratio=prof["stress_ratio"], shear_rate=prof["shear_rate"],
                            packing_fraction=phi, pressure=prof["pressure"], valid=phi > 0,
                            diagnostics=diag, exact=exact, **base)

    def _column_at(self, sol, tau, G, H, zone, P0, V0, U, y):
        """The profiles of :meth:`_column`'s state at any ``y`` (d): the integrator's
        dense output where the layer flows, the static column elsewhere."""
        y = np.asarray(y, dtype=float)
        a, b = zone
        inside = (y >= a) & (y <= b)
        P = np.empty(y.shape)
        V = np.empty(y.shape)
        if inside.any():
            z = sol.sol(y[inside])
            P[inside], V[inside] = z[0], z[1]
        static = ~inside
        if G > 0:  # at rest beyond the yield point, weight phi_max
            P[static] = 1.0 - G * self.phi_max * (H - y[static])
            V[static] = 0.0
        else:  # plug between the moving wall and the yield point
            P[static] = P0 + G * self.phi_max * y[static]
            V[static] = V0
        mu = tau / P
        I = np.where(inside, self.inertial_number(mu), 0.0)
        return {"velocity": V / U, "stress_ratio": mu, "shear_rate": np.sqrt(P) * I,
                "fluctuation": None, "packing_fraction": self.packing_fraction(I),
                "pressure": P}
