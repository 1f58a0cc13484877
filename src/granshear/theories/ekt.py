r"""Extended kinetic theory (EKT) of dense, inelastic spheres in the shear cells.

Kinetic theory of inelastic hard spheres (Garzo & Dufty 1999 in the simplified
form of Jenkins & Berzi 2010 and Berzi, di Prisco & Vescovi 2011) with Jenkins'
correlation length ``L`` in the rate of collisional dissipation (Jenkins 2006,
2007), and the radial distribution at contact of Chialvo & Sundaresan (2013).
Everything is dimensionless: lengths in d, stresses in P (at the wall at rest),
speeds in ``(P/rho_s)**0.5``, the granular temperature ``T`` (one third of the
mean square velocity fluctuation) in ``P/rho_s``.

Constitutive relations (``G = phi g0``):

.. math::

    p &= f_1 T,\quad f_1 = 4\phi G F,\quad F = \tfrac{1+e}{2} + \tfrac{1}{4G},\\
    \tau &= f_2 T^{1/2}\dot\gamma,\quad f_2 = \tfrac{8\phi G J}{5\sqrt\pi},\quad
    J = \tfrac{1+e}{2} + \tfrac{\pi}{32}\,
        \tfrac{[5 + 2(1+e)(3e-1)G][5 + 4(1+e)G]}{[24 - 6(1-e)^2 - 5(1-e^2)]G^2},\\
    \Gamma &= f_3 T^{3/2},\quad f_3 = \tfrac{12}{\sqrt\pi}\,\tfrac{\phi G (1-e^2)}{L},\quad
    L = \max\!\Big[1,\ \tfrac{c}{2}\Big(\tfrac{2J}{15(1-e)}\Big)^{1/2} G^{1/3}\,
        \tfrac{\dot\gamma}{T^{1/2}}\Big],\\
    q &= -f_4 T^{1/2}\,\partial_y T,\quad
    f_4 = \tfrac{4\phi G}{\sqrt\pi}\Big[1 + \tfrac{9\pi}{32}\Big(1 + \tfrac{5}{12G}\Big)^2\Big],\\
    g_0 &= \tfrac{2-\phi}{2(1-\phi)^3} + \tfrac{\alpha\,\phi^2}{(\phi_c-\phi)^{3/2}}.

Balances (``r = R + y`` in the annulus, ``r -> 1`` planar): shear stress
``tau = tau_w`` (planar) or ``tau_w (R/r)**2`` (annulus); pressure uniform, or
``dP/dy = phi G_b`` with ``P(H) = 1`` under a body force ``G_b``; fluctuation
energy ``(1/r) d(r q)/dy = tau gdot - Gamma``; the wall speed
``int gdot dy = U`` (planar) or ``int gdot/r dy = U/R`` (annulus).  Walls: no
slip; the energy flux into each wall is its dissipation ``k_w p T**0.5``
(``wall_dissipation``; 0, adiabatic walls, by default).

Sources (docs/theories.md, "Sources"): public kinetic-theory solvers confirm the form of
``g0`` (0.58, power 3/2, citing Chialvo & Sundaresan 2013 Eq. 31), the ``1 - e^2`` of the
dissipation and the form of ``f4`` (Gidaspow's conductivity at ``e = 1``: the elastic
Enskog one), and support ``J``'s denominator and the ``(c/2) G^1/3`` of ``L`` with
``c = 0.5``; ``phi_c = 0.634`` and the factor ``(2J/(15(1-e)))^1/2`` in ``L`` are not
confirmed (one solver has no such factor).

Numerics: Chebyshev collocation in ``s = logit(phi/phi_c)`` (so that
``0 < phi < phi_c`` always, and ``ln T`` is nearly linear in ``s`` both dense
and dilute), ``P`` and ``ln tau_w``; Newton with an analytic block Jacobian
whose pointwise derivatives come from complex-step differentiation; started
from the local (conduction-free) limit of the theory, or from a neighbouring
speed along a flow curve.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..model._quad import barycentric, cheb, clenshaw_curtis
from ._cell import check_range, check_resolution, check_speeds
from .base import Theory, TheoryFlowCurve, TheoryResult, check_cell

__all__ = ["EKT", "homogeneous_shear", "radial_distribution"]

_SQPI = math.sqrt(math.pi)
_H_CS = 1e-30  # complex-step size


# ---------------------------------------------------------------------------
# pure functions (complex-safe so that the solver differentiates them by complex step)

def radial_distribution(phi, *, phi_c=0.634, alpha=0.58, gap=None):
    r"""Chialvo & Sundaresan (2013) radial distribution at contact ``g0(phi)``.

    .. math:: g_0 = \frac{2-\phi}{2(1-\phi)^3} + \frac{\alpha\phi^2}{(\phi_c-\phi)^{3/2}}

    Carnahan-Starling plus a term that diverges at ``phi_c``.  ``gap`` may pass
    ``phi_c - phi`` computed without cancellation.
    """
    phi = np.asarray(phi)
    if gap is None:
        gap = phi_c - phi
    return (2.0 - phi) / (2.0 * (1.0 - phi) ** 3) + alpha * phi**2 / gap**1.5


def _J(e, G):
    return (0.5 * (1 + e) + math.pi / 32 * (5 + 2 * (1 + e) * (3 * e - 1) * G)
            * (5 + 4 * (1 + e) * G) / ((24 - 6 * (1 - e) ** 2 - 5 * (1 - e * e)) * G * G))


def _cl_factor(e, c, J):
    """(c/2) (2J/(15(1-e)))^1/2: L = max(1, factor G^1/3 gdot/T^1/2)."""
    return 0.5 * c * np.sqrt(2.0 * J / (15.0 * (1.0 - e)))


def _pointwise(s, P, tau, e, phi_c, alpha, c):
    """Every local quantity from ``s = logit(phi/phi_c)``, ``P`` and ``tau`` (complex-safe)."""
    ex = np.exp(-s)
    phi = phi_c / (1.0 + ex)
    gap = phi_c * ex / (1.0 + ex)
    g0 = radial_distribution(phi, phi_c=phi_c, alpha=alpha, gap=gap)
    G = phi * g0
    f1 = 4.0 * phi * G * (0.5 * (1 + e) + 0.25 / G)
    J = _J(e, G)
    f2 = 8.0 * phi * G * J / (5.0 * _SQPI)
    T = P / f1
    sT = np.sqrt(T)
    R = tau / (f2 * T)                       # gdot / T^1/2
    Lc = _cl_factor(e, c, J) * G ** (1.0 / 3.0) * R
    L = np.where(np.real(Lc) > 1.0, Lc, 1.0 + 0.0 * Lc)
    f3 = 12.0 / _SQPI * phi * G * (1 - e * e) / L
    f4 = 4.0 * phi * G / _SQPI * (1.0 + 9 * math.pi / 32 * (1.0 + 5.0 / (12.0 * G)) ** 2)
    gdot = R * sT
    prod = tau * gdot
    diss = f3 * T * sT
    return {"phi": phi, "gap": gap, "T": T, "Theta": T * sT, "k": (2.0 / 3.0) * f4,
            "gdot": gdot, "src": prod - diss, "prod": prod, "diss": diss, "sT": sT, "L": L,
            "lnLc": np.log(Lc) if c > 0 else np.full_like(Lc, -50.0)}   # c = 0: L = 1


def homogeneous_shear(phi, *, restitution=0.9, phi_c=0.634, alpha=0.58, c=0.5):
    r"""The theory's homogeneous simple shear at packing fraction ``phi``.

    Production balances dissipation locally, ``f2 gdot^2 = f3 T``, which fixes
    ``R = gdot d / T**0.5`` as a function of ``phi`` alone (Bagnold scaling):
    ``R^2 = 15(1-e^2)/(2 J L)`` with the correlation length ``L`` above.

    Returns
    -------
    dict with ``R`` (gdot d/T^1/2), ``mu`` (tau/p = f2 R/f1), ``I``
    (gdot d (rho_s/p)^1/2 = R/f1^1/2), ``L`` (d) and ``T_over_p`` (1/f1),
    arrays shaped like ``phi``.
    """
    phi = np.asarray(phi, dtype=float)
    return _homogeneous_gap(phi, phi_c - phi, restitution, phi_c, alpha, c)


def _homogeneous_gap(phi, gap, e, phi_c, alpha, c):
    G = phi * radial_distribution(phi, phi_c=phi_c, alpha=alpha, gap=gap)
    J = _J(e, G)
    f1 = 4.0 * phi * G * (0.5 * (1 + e) + 0.25 / G)
    f2 = 8.0 * phi * G * J / (5.0 * _SQPI)
    R1 = np.sqrt(15.0 * (1 - e * e) / (2.0 * J))
    a = _cl_factor(e, c, J) * G ** (1.0 / 3.0)
    R3 = np.cbrt(R1**2 / np.where(a > 0, a, 1.0))
    long = a * R1 > 1.0
    R = np.where(long, R3, R1)
    L = np.where(long, a * R3, 1.0)
    return {"R": R, "mu": f2 * R / f1, "I": R / np.sqrt(f1), "L": L, "T_over_p": 1.0 / f1}


# ---------------------------------------------------------------------------
# solver

def _local_ext(th, s, P, tau):
    """:func:`_pointwise` plus the logarithmic quantities of the energy rows."""
    loc = _pointwise(s, P, tau, th.restitution, th.phi_c, th.alpha, th.correlation_constant)
    loc["u"] = np.log(loc["Theta"])
    loc["lk"] = np.log(loc["k"])
    loc["srcn"] = loc["src"] / (loc["k"] * loc["Theta"])
    loc["bw"] = th.wall_dissipation * P / (loc["k"] * loc["T"])
    return loc


def _with_derivatives(th, s, P, tau, has_P):
    """Local quantities and their pointwise derivatives in ``s``, ``ln tau`` (and ``P``),
    by complex step, all in one stacked evaluation (the real part is the value)."""
    ih = 1j * _H_CS
    k = 3 if has_P else 2
    S = np.stack([s + ih, s + 0j, s + 0j][:k])
    PP = np.stack([P + 0j, P + 0j, P + ih][:k])
    TT = np.stack([tau + 0j, tau * np.exp(ih), tau + 0j][:k])
    c = _local_ext(th, S, PP, TT)
    loc = {q: np.real(v[0]) for q, v in c.items()}
    der = {nm: {q: np.imag(v[i]) / _H_CS for q, v in c.items()}
           for i, nm in enumerate(("s", "lt", "P")[:k])}
    return loc, der


@lru_cache(maxsize=32)
def _grid(n: int, height: float, inner_radius):
    x, Dx = cheb(n)
    y = 0.5 * height * (1.0 - x)                 # ascending from the moving wall
    D = -(2.0 / height) * Dx
    w = 0.5 * height * clenshaw_curtis(n)
    r = np.ones_like(y) if inner_radius is None else inner_radius + y
    return y, D, w, r, D @ D


class _Problem:
    """One cell at one wall speed: residual and Jacobian of the collocation system."""

    def __init__(self, th: EKT, U, height, inner_radius, G, n):
        self.th = th
        self.U, self.H, self.R0, self.G = U, height, inner_radius, G
        self.n = n
        self.y, self.D, self.w, self.r, self.D2 = _grid(n, height, inner_radius)
        self.inv_r = np.zeros(n + 1) if inner_radius is None else 1.0 / self.r
        self.N = n + 1
        self.shape = np.ones(self.N) if inner_radius is None else (inner_radius / self.r) ** 2
        # wall-speed condition: int gdot * wq = target
        self.wq = self.w if inner_radius is None else self.w / self.r
        self.target = U if inner_radius is None else U / inner_radius
        self.has_P = G != 0.0

    def unpack(self, z):
        N = self.N
        s = z[:N]
        P = z[N:2 * N] if self.has_P else np.ones(N)
        return s, P, z[-1]

    def local(self, s, P, lt):
        return _local_ext(self.th, s, P, np.exp(lt) * self.shape)

    def residual(self, z, with_jac=False):
        r"""Energy rows in logarithmic form: with ``u = ln T^{3/2}``, ``q = -k e^u u'`` and
        ``-(1/r)(r q)'/(k e^u) = u'' + u'^2 + (ln k' + 1/r) u'``, so that no derivative
        is ever taken of a quantity spanning decades."""
        s, P, lt = self.unpack(z)
        if with_jac:
            loc, der = _with_derivatives(self.th, s, P, np.exp(lt) * self.shape, self.has_P)
        else:
            loc = self.local(s, P, lt)
        D, D2, N = self.D, self.D2, self.N
        Du, Dlk = D @ loc["u"], D @ loc["lk"]
        rE = -(D2 @ loc["u"] + Du * Du + (Dlk + self.inv_r) * Du) - loc["srcn"]
        rE[0] = Du[0] - loc["bw"][0]
        rE[-1] = Du[-1] + loc["bw"][-1]
        Q = self.wq @ loc["gdot"]
        parts = [rE]
        if self.has_P:
            rP = D @ P - self.G * loc["phi"]
            rP[-1] = P[-1] - 1.0
            parts.append(rP)
        parts.append(np.array([math.log(Q) - math.log(self.target)]))
        F = np.concatenate(parts)
        if not with_jac:
            return F, loc
        nz = len(z)
        Jm = np.zeros((nz, nz))
        A1 = 2.0 * Du + Dlk + self.inv_r

        def energy_block(dv):
            B = -(D2 * dv["u"][None, :] + A1[:, None] * D * dv["u"][None, :]
                  + Du[:, None] * D * dv["lk"][None, :]) - np.diag(dv["srcn"])
            B[0] = D[0] * dv["u"]
            B[0, 0] -= dv["bw"][0]
            B[-1] = D[-1] * dv["u"]
            B[-1, -1] += dv["bw"][-1]
            return B

        ds = der["s"]
        Jm[:N, :N] = energy_block(ds)
        col = -der["lt"]["srcn"]          # u, k and bw do not depend on tau
        col[0] = col[-1] = 0.0
        Jm[:N, -1] = col
        Jm[-1, :N] = self.wq * ds["gdot"] / Q
        Jm[-1, -1] = self.wq @ der["lt"]["gdot"] / Q
        if self.has_P:
            dp = der["P"]
            Jm[:N, N:2 * N] = energy_block(dp)
            Bps = -self.G * np.diag(ds["phi"])
            Bps[-1] = 0.0
            Jm[N:2 * N, :N] = Bps
            Bpp = D.copy()
            Bpp[-1] = 0.0
            Bpp[-1, -1] = 1.0
            Jm[N:2 * N, N:2 * N] = Bpp
            Jm[-1, N:2 * N] = self.wq * dp["gdot"] / Q
        return F, loc, Jm

    def _scale(self, loc):
        """Magnitude of each residual row (for the step-size control's norm)."""
        sc = np.ones(self.N + (self.N if self.has_P else 0) + 1)
        sc[1:self.N - 1] = ((loc["prod"] + loc["diss"]) / (loc["k"] * loc["Theta"]))[1:-1]
        return sc

    def newton(self, z, tol=1e-10, maxit=12):
        """Newton for warm starts (a kept Jacobian while it contracts): converged quickly
        or gives up."""
        return _chord_newton(self.residual, z, tol, maxit, max_step=2.0)

    def ptc(self, z, tol=1e-10, maxit=80, dt=10.0, max_step=2.0):
        """Pseudo-transient continuation: implicit Euler on the fluctuation energy in
        local relaxation times, the step growing as the residual falls (SER)."""
        N = self.N
        idx = np.arange(1, N - 1)
        fn_old = None
        for it in range(1, maxit + 1):
            F, loc, Jm = self.residual(z, with_jac=True)
            if not np.all(np.isfinite(F)):
                return z, it, False, "non-finite residual"
            fn = np.linalg.norm(F / self._scale(loc))
            if fn_old is not None:
                dt = min(dt * min(max(fn_old / fn, 0.3), 10.0), 1e14)
            fn_old = fn
            A = Jm.copy()
            A[idx, idx] -= ((loc["prod"] + loc["diss"]) / (loc["k"] * loc["Theta"]))[idx] / dt
            try:
                dz = np.linalg.solve(A, -F)
            except np.linalg.LinAlgError:
                return z, it, False, "singular Jacobian"
            big = np.max(np.abs(dz))
            if not np.isfinite(big):
                return z, it, False, "non-finite step"
            if big > max_step:
                dz *= max_step / big
            z = z + dz
            if big < 1e-6:
                # close enough for plain Newton to finish quadratically
                z2, it2, ok, _msg = self.newton(z, tol=tol, maxit=6)
                if ok:
                    return z2, it + it2, True, "converged"
        return z, maxit, False, f"no convergence in {maxit} pseudo-time steps"


def _interp_cheb(y_old, f_old, y_new):
    """Evaluate the polynomial through Chebyshev-Lobatto data ``(y_old, f_old)`` at ``y_new``."""
    a, b = y_old[0], y_old[-1]
    return barycentric(2 * (y_old - a) / (b - a) - 1, f_old, 2 * (y_new - a) / (b - a) - 1)


class _Split:
    """The cell cut where ``L = max(1, Lc)`` switches branch (``Lc = 1``), one Chebyshev
    polynomial per piece, the cut positions unknowns: spectral accuracy across the kink.

    Unknowns: ``s`` on every piece's nodes (interface nodes doubled), ``P`` likewise
    (body force), the cuts ``b``, ``ln tau_w``.  At a cut: ``s`` and ``u'`` (the heat
    flux) continuous, ``P`` continuous, and ``ln Lc = 0``.
    """

    def __init__(self, th, U, height, inner_radius, G, n_piece, cuts):
        self.th, self.U, self.H, self.R0, self.G = th, U, height, inner_radius, G
        self.m = n_piece + 1                    # nodes per piece
        self.nb = len(cuts)
        self.np_ = self.nb + 1
        self.has_P = G != 0.0
        self.Ns = self.np_ * self.m
        self.target = U if inner_radius is None else U / inner_radius
        x, Dx = cheb(n_piece)
        self._xi = 0.5 * (1.0 - x)              # ascending on [0, 1]
        self._Dx = -2.0 * Dx                    # d/dxi
        self._cc = 0.5 * clenshaw_curtis(n_piece)

    def geometry(self, cuts):
        edges = np.concatenate([[0.0], cuts, [self.H]])
        out = []
        for k in range(self.np_):
            a, b = edges[k], edges[k + 1]
            h = b - a
            y = a + h * self._xi
            D = self._Dx / h
            r = np.ones_like(y) if self.R0 is None else self.R0 + y
            shape = np.ones_like(y) if self.R0 is None else (self.R0 / r) ** 2
            inv_r = np.zeros_like(y) if self.R0 is None else 1.0 / r
            wq = h * self._cc * (1.0 if self.R0 is None else 1.0 / r)
            out.append({"y": y, "D": D, "D2": D @ D, "r": r, "shape": shape, "inv_r": inv_r,
                        "wq": wq})
        return out

    def unpack(self, z):
        Ns, m = self.Ns, self.m
        s = z[:Ns].reshape(self.np_, m)
        if self.has_P:
            P = z[Ns:2 * Ns].reshape(self.np_, m)
            off = 2 * Ns
        else:
            P = np.ones((self.np_, m))
            off = Ns
        cuts = z[off:off + self.nb]
        return s, P, cuts, z[-1]

    def residual(self, z, with_jac=False):
        s, P, cuts, lt = self.unpack(z)
        if self.nb and (np.any(np.diff(np.concatenate([[0.0], cuts, [self.H]]))
                               <= 1e-6 * self.H)):
            return None
        geo = self.geometry(cuts)
        m, npc, Ns = self.m, self.np_, self.Ns
        tau = np.exp(lt) * np.stack([g["shape"] for g in geo])
        if with_jac:
            la, da = _with_derivatives(self.th, s, P, tau, self.has_P)
            dlist = [{a: {q: v[k] for q, v in d.items()} for a, d in da.items()}
                     for k in range(npc)]
        else:
            la = _local_ext(self.th, s, P, tau)
        locs = [{q: v[k] for q, v in la.items()} for k in range(npc)]
        rE = np.empty((npc, m))
        rP = np.empty((npc, m))
        Dus = []
        Q = 0.0
        for k, (g, loc) in enumerate(zip(geo, locs)):
            Du, Dlk = g["D"] @ loc["u"], g["D"] @ loc["lk"]
            Dus.append(Du)
            rE[k] = -(g["D2"] @ loc["u"] + Du * Du + (Dlk + g["inv_r"]) * Du) - loc["srcn"]
            rP[k] = g["D"] @ P[k] - self.G * loc["phi"]
            Q += g["wq"] @ loc["gdot"]
        rE[0, 0] = Dus[0][0] - locs[0]["bw"][0]
        rE[-1, -1] = Dus[-1][-1] + locs[-1]["bw"][-1]
        rB = np.empty(self.nb)
        for k in range(npc - 1):
            rE[k, -1] = s[k, -1] - s[k + 1, 0]
            rE[k + 1, 0] = Dus[k][-1] - Dus[k + 1][0]
            rP[k, -1] = P[k, -1] - P[k + 1, 0]
            rB[k] = locs[k]["lnLc"][-1]
        rP[-1, -1] = P[-1, -1] - 1.0
        parts = [rE.ravel()] + ([rP.ravel()] if self.has_P else []) + [rB,
                 np.array([math.log(Q) - math.log(self.target)])]
        F = np.concatenate(parts)
        if not with_jac:
            return F, (geo, locs)
        nz = len(z)
        Jm = np.zeros((nz, nz))
        ib = (2 * Ns if self.has_P else Ns)
        ders_prev = None                         # the previous piece's derivatives
        for k, (g, loc) in enumerate(zip(geo, locs)):
            D, D2 = g["D"], g["D2"]
            Du, Dlk = Dus[k], D @ loc["lk"]
            A1 = 2.0 * Du + Dlk + g["inv_r"]
            ders = dlist[k]
            rows = slice(k * m, (k + 1) * m)
            for var, off in (("s", 0), ("P", Ns)):
                if var not in ders:
                    continue
                dv = ders[var]
                B = -(D2 * dv["u"][None, :] + A1[:, None] * D * dv["u"][None, :]
                      + Du[:, None] * D * dv["lk"][None, :]) - np.diag(dv["srcn"])
                cols = slice(off + k * m, off + (k + 1) * m)
                Jm[rows, cols] = B
                # first and last rows of the piece are replaced below
                Jm[k * m, cols] = 0.0
                Jm[k * m + m - 1, cols] = 0.0
                if k == 0:
                    Jm[0, cols] = D[0] * dv["u"]
                    Jm[0, off] -= dv["bw"][0]
                else:
                    Jm[k * m, cols] = -D[0] * dv["u"]
                    pc = slice(off + (k - 1) * m, off + k * m)
                    Jm[k * m, pc] = geo[k - 1]["D"][-1] * ders_prev[var]["u"]
                if k == npc - 1:
                    Jm[k * m + m - 1, cols] = D[-1] * dv["u"]
                    Jm[k * m + m - 1, off + k * m + m - 1] += dv["bw"][-1]
                elif var == "s":
                    Jm[k * m + m - 1, k * m + m - 1] = 1.0
                    Jm[k * m + m - 1, (k + 1) * m] = -1.0
                if k < npc - 1:
                    Jm[ib + k, off + k * m + m - 1] = dv["lnLc"][-1]
                Jm[-1, cols] = g["wq"] * dv["gdot"]
            col = -ders["lt"]["srcn"]
            col[0] = col[-1] = 0.0
            Jm[rows, -1] = col
            if k < npc - 1:
                Jm[ib + k, -1] = ders["lt"]["lnLc"][-1]
            Jm[-1, -1] += g["wq"] @ ders["lt"]["gdot"]
            if self.has_P:
                prow = slice(Ns + k * m, Ns + (k + 1) * m)
                Bps = -self.G * np.diag(ders["s"]["phi"])
                Bps[-1] = 0.0
                Jm[prow, rows] = Bps
                Bpp = D.copy()
                Bpp[-1] = 0.0
                Bpp[-1, -1] = 1.0
                Jm[prow, Ns + k * m:Ns + (k + 1) * m] = Bpp
                if k < npc - 1:
                    Jm[Ns + k * m + m - 1, Ns + (k + 1) * m] = -1.0
            ders_prev = ders
        Jm[-1, :ib] /= Q
        Jm[-1, -1] /= Q
        # the cuts move every node of the two adjacent pieces: central differences
        for j in range(self.nb):
            h = 1e-6 * self.H
            zp, zm = z.copy(), z.copy()
            zp[ib + j] += h
            zm[ib + j] -= h
            Fp, Fm = self.residual(zp), self.residual(zm)
            if Fp is None or Fm is None:
                return None
            Jm[:, ib + j] = (Fp[0] - Fm[0]) / (2 * h)
        return F, (geo, locs), Jm

    def newton(self, z, tol=1e-10, maxit=20):
        return _chord_newton(self.residual, z, tol, maxit, max_step=None)


def _chord_newton(residual, z, tol, maxit, max_step):
    """Newton's method that keeps its factorised Jacobian while the steps shrink by 4x or
    more, refactorising otherwise.  ``residual(z[, with_jac])`` may return None (invalid z).
    With ``max_step``, a larger step means failure; without, steps are capped at 1."""
    from scipy.linalg import lu_factor, lu_solve

    lu, prev, fresh = None, None, False
    for it in range(1, maxit + 1):
        if lu is None:
            out = residual(z, with_jac=True)
            if out is None:
                return z, it, False, "a cut left the gap"
            F, Jm = out[0], out[-1]
            if not np.all(np.isfinite(Jm)):
                return z, it, False, "non-finite Jacobian"
            lu, fresh = lu_factor(Jm, check_finite=False), True
        else:
            out = residual(z)
            if out is None:
                return z, it, False, "a cut left the gap"
            F, fresh = out[0], False
        dz = lu_solve(lu, -F, check_finite=False)
        big = np.max(np.abs(dz))
        if not np.isfinite(big):
            return z, it, False, "non-finite step"
        if not fresh and prev is not None and big > 0.25 * prev:
            lu = None                     # the kept Jacobian stopped contracting
            continue
        if max_step is not None and big > max_step:
            return z, it, False, "Newton step too large"
        lam = 1.0 if (max_step is not None or big < 1.0) else 1.0 / big
        z = z + lam * dz
        prev = big
        if big < tol:
            return z, it, True, "converged"
    return z, maxit, False, f"no convergence in {maxit} Newton steps"


# ---------------------------------------------------------------------------
# the theory

class EKT(Theory):
    r"""Extended kinetic theory with a correlation length in the dissipation.

    .. math::

        \frac{1}{r}\frac{d}{dy}\Big(r f_4 T^{1/2} \frac{dT}{dy}\Big)
            + \tau\dot\gamma - f_3 T^{3/2} = 0,\qquad
        \tau = f_2 T^{1/2}\dot\gamma,\qquad p = f_1 T,

    with ``f1..f4`` functions of ``phi`` (and ``L`` of ``gdot/T^1/2``) given in the
    module docstring; ``tau = tau_w (R/r)^2`` in the annulus, uniform in the planar cell.

    Parameters
    ----------
    restitution : float, default 0.9
        Normal coefficient of restitution ``e`` in (0, 1) (0.9: glass beads; an
        effective restitution for frictional grains, Jenkins & Zhang 2002).
    phi_c : float, default 0.634
        Packing fraction in [0.5, 0.74] where ``g0`` diverges (Chialvo & Sundaresan
        2013, frictionless spheres; random close packing).
    alpha : float, default 0.58
        Amplitude of the diverging term of ``g0`` (Chialvo & Sundaresan 2013), in (0, 100].
    correlation_constant : float, default 0.5
        ``c`` in the correlation length (Jenkins 2007; Berzi, di Prisco & Vescovi
        2011 take 0.5), in [0, 100]; 0 switches the correlation length off (``L = d``).
    wall_dissipation : float, default 0.0
        ``k_w`` in [0, 1e6]: each no-slip wall absorbs the energy flux ``k_w p T^1/2``
        (``rho_s`` and ``P`` units); 0 makes the walls adiabatic.

    Notes
    -----
    The equations are in the module docstring and docs/theories.md (section "Extended
    kinetic theory").  At given
    pressure the theory has no yield stress: ``mu -> 0`` as ``phi -> phi_c``.
    """

    name = "ekt"
    parameters = ("restitution", "phi_c", "alpha", "correlation_constant", "wall_dissipation")
    predicts = frozenset({"velocity", "fluctuation", "packing_fraction"})

    #: below this ``(phi_c - phi)/phi_c`` the state is flagged outside the theory's domain
    jammed_gap = 1e-9
    #: cut the cell where ``L`` switches branch and solve piecewise (spectral accuracy)
    resolve_switch = True

    def __init__(self, restitution=0.9, phi_c=0.634, alpha=0.58, correlation_constant=0.5,
                 wall_dissipation=0.0):
        # upper bounds of alpha, c and k_w: far beyond any published value, where the
        # homogeneous-shear tables (and the solver) would overflow
        vals = {
            "restitution": check_range("restitution", restitution, 0.0, 1.0,
                                       what="1 is elastic: no steady shear"),
            "phi_c": check_range("phi_c", phi_c, 0.5, 0.74, lo_open=False, hi_open=False,
                                 what="packing fraction where g0 diverges"),
            "alpha": check_range("alpha", alpha, 0.0, 100.0, hi_open=False,
                                 what="g0 amplitude"),
            "correlation_constant": check_range(
                "correlation_constant", correlation_constant, 0.0, 100.0, lo_open=False,
                hi_open=False, what="c of the correlation length; 0: L = d"),
            "wall_dissipation": check_range("wall_dissipation", wall_dissipation, 0.0, 1e6,
                                            lo_open=False, hi_open=False,
                                            what="0: adiabatic walls"),
        }
        for k, v in vals.items():
            object.__setattr__(self, k, v)
        s = np.linspace(-12.0, 60.0, 1441)
        hom = _homogeneous_gap(self.phi_c / (1.0 + np.exp(-s)), self.phi_c / (1.0 + np.exp(s)),
                               self.restitution, self.phi_c, self.alpha,
                               self.correlation_constant)
        object.__setattr__(self, "_I_max", float(np.max(hom["I"])))
        s = np.linspace(-2.0, 60.0, 1241)
        hom = _homogeneous_gap(self.phi_c / (1.0 + np.exp(-s)), self.phi_c / (1.0 + np.exp(s)),
                               self.restitution, self.phi_c, self.alpha,
                               self.correlation_constant)
        # the dense branch, where mu decreases with phi (initial guesses only)
        i0 = int(np.argmax(hom["mu"]))
        object.__setattr__(self, "_hom_s", s[i0:])
        object.__setattr__(self, "_hom_mu", hom["mu"][i0:])
        object.__setattr__(self, "_hom_I", hom["I"][i0:])

    def __setattr__(self, key, value):
        raise AttributeError("EKT instances are immutable; use .replace(...)")

    # -- helpers ----------------------------------------------------------------
    def homogeneous(self, phi):
        """:func:`homogeneous_shear` with this theory's parameters."""
        return homogeneous_shear(phi, restitution=self.restitution, phi_c=self.phi_c,
                                 alpha=self.alpha, c=self.correlation_constant)

    def _local_guess(self, prob: _Problem):
        """Initial state from the conduction-free limit (local homogeneous balance)."""
        from scipy.optimize import brentq

        mu_tab, s_tab, I_tab = self._hom_mu[::-1], self._hom_s[::-1], self._hom_I[::-1]
        y = prob.y
        P = np.ones_like(y)
        if prob.has_P:
            P = np.clip(1.0 - prob.G * 0.6 * (prob.H - y), 0.05, None)

        def speed(lt):
            mu = np.exp(lt) * prob.shape / P
            I = np.interp(mu, mu_tab, I_tab)
            return math.log(prob.wq @ (I * np.sqrt(P))) - math.log(prob.target)

        lo, hi = math.log(1e-6), math.log(0.999 * mu_tab[-1] * P.min() / prob.shape.max())
        if speed(hi) < 0:
            lt = hi
        elif speed(lo) > 0:
            lt = lo
        else:
            lt = brentq(speed, lo, hi, xtol=1e-6)
        s = np.interp(np.exp(lt) * prob.shape / P, mu_tab, s_tab)
        parts = [s] + ([P] if prob.has_P else []) + [np.array([lt])]
        return np.concatenate(parts)

    # -- solving ----------------------------------------------------------------
    def solve_cell(self, U, height, *, inner_radius=None, body_force=0.0, n=None,
                   guess=None) -> TheoryResult:
        """Steady state at wall speed ``U`` ((P/rho_s)^1/2) in a gap ``height`` (d).

        See :meth:`Theory.solve_cell`.  ``n`` is the Chebyshev order (default
        ``max(32, min(96, 2 height))``).  ``guess`` may be a previous
        :class:`TheoryResult` of the same cell and resolution (continuation).
        """
        U, height, inner_radius, G = check_cell(U, height, inner_radius, body_force)
        n = check_resolution(n, int(max(32, min(96, round(2 * height)))), 8, 1024,
                             "Chebyshev order")
        base = {"theory": self.name, "U": U, "height": height, "inner_radius": inner_radius,
                    "body_force": G, "params": self.params()}
        if G < 0.0:
            return TheoryResult(status=1, message="body_force must point toward the wall at "
                                "rest (G >= 0); a negative G has no steady state here", **base)
        if G * height * self.phi_c >= 1.0:
            return TheoryResult(
                status=1, message=f"the layer's weight can exceed P_H (G H phi_c = "
                f"{G * height * self.phi_c:.3g} >= 1): the pressure would vanish in the gap",
                **base)
        prob = _Problem(self, U, height, inner_radius, G, n)
        gd = guess.diagnostics if (guess is not None and guess.success) else {}
        if self.resolve_switch and gd.get("split") is not None:
            # continuation of a cut state: straight to the pieces
            n_piece, nb, zs = gd["split"]
            zs = np.asarray(zs, dtype=float)
            sp = _Split(self, U, height, inner_radius, G, n_piece, np.zeros(nb))
            if len(zs) == sp.Ns * (2 if sp.has_P else 1) + nb + 1 \
                    and n_piece == max(20, n // 3):
                res = self._split_solve(prob, sp, zs, np.asarray(gd["one_piece_z"]), 0, base)
                if res is not None:
                    return res
        z0 = None
        gz = gd.get("z") if gd.get("z") is not None else gd.get("one_piece_z")
        if gz is not None and len(gz) == prob.N * (2 if prob.has_P else 1) + 1:
            z0 = np.asarray(gz, dtype=float).copy()
        if z0 is None:
            z0 = self._local_guess(prob)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if guess is None:
                z, it, ok, msg = prob.ptc(z0)
            else:
                z, it, ok, msg = prob.newton(z0)
                if not ok:
                    z, it2, ok, msg = prob.ptc(self._local_guess(prob))
                    it += it2
            if not ok:
                z, it2, ok, msg = self._continue_in_speed(prob)
                it += it2
        if not ok:
            if U / height > self._I_max:
                msg += (f"; U/H = {U / height:.3g} exceeds the largest inertial number of "
                        f"the theory's homogeneous shear, I_max = {self._I_max:.3g}: there may "
                        "be no steady state")
            return TheoryResult(status=2, message=f"EKT Newton solver: {msg}", **base,
                                diagnostics={"newton_iterations": it, "order": n})
        F, loc = prob.residual(z)
        if self.resolve_switch:
            res = self._split_refine(prob, z, loc, it, base)
            if res is not None:
                return res
        return self._result(prob, z, loc, F, it, base)

    def _continue_in_speed(self, prob, start=1e-3, factor=1.6):
        """Last resort: continuation from a slow, nearly local state up to ``prob.U``."""
        cur = _Problem(self, min(start, 0.1 * prob.U), prob.H, prob.R0, prob.G, prob.n)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            z, it, ok, msg = cur.ptc(self._local_guess(cur))
            while ok and cur.U < prob.U:
                cur = _Problem(self, min(cur.U * factor, prob.U), prob.H, prob.R0, prob.G,
                               prob.n)
                z1, it1, ok, msg = cur.newton(z)
                if not ok:
                    z1, it1, ok, msg = cur.ptc(z)
                z, it = z1, it + it1
        return z, it, ok, (msg if ok else f"{msg} (continuation in U stopped at "
                                          f"U = {cur.U:.3g})")

    def _result(self, prob, z, loc, F, it, base):
        _s, P, lt = prob.unpack(z)
        tau = math.exp(lt) * prob.shape
        V = self._integrate_speed(prob.D, prob.y, loc["gdot"], prob.U, prob.R0, prob.U)
        q = -loc["k"] * loc["Theta"] * (prob.D @ loc["u"])
        diag = {"newton_iterations": it, "order": prob.n, "pieces": 1, "cuts": [],
                "residual": float(np.max(np.abs(F))), "z": z.copy()}
        return self._assemble(prob.y, loc, q, V, P, tau, prob.has_P, diag, base,
                              np.array([0.0, prob.H]))

    @staticmethod
    def _integrate_speed(D, y, gdot, V0, R0, U):
        """V on one piece from V(y[0]) = V0 and dV/dy = -gdot (planar) or d(V/r)/dy = -gdot/r."""
        A = D.copy()
        A[0] = 0.0
        A[0, 0] = 1.0
        if R0 is None:
            rhs = -gdot.copy()
            rhs[0] = V0
            return np.linalg.solve(A, rhs)
        r = R0 + y
        rhs = -gdot / r
        rhs[0] = V0 / r[0]
        return np.linalg.solve(A, rhs) * r

    def _assemble(self, y, loc, q, V, P, tau, has_P, diag, base, pieces):
        U = base["U"]
        valid = loc["gap"] / self.phi_c > self.jammed_gap
        status, message = 0, "steady flowing state found"
        if not valid.all():
            status = 3
            message = (f"phi within {self.jammed_gap:g} phi_c of phi_c (T -> 0) on "
                       f"{int((~valid).sum())} of {len(valid)} nodes: jammed to the theory's "
                       "precision, values kept")
        kw = self.wall_dissipation
        diag.update({"heat_flux": q, "dissipation": loc["diss"], "production": loc["prod"],
                     "correlation_length": loc["L"], "temperature": loc["T"],
                     "wall_dissipation": (kw * P[0] * loc["sT"][0], kw * P[-1] * loc["sT"][-1]),
                     "speed_closure": float(V[-1] / U)})
        # JSON-ready, like the rest of TheoryResult.to_dict()
        diag = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in diag.items()}
        if diag.get("split") is not None:
            n_piece, nb, zs = diag["split"]
            diag["split"] = [int(n_piece), int(nb), np.asarray(zs).tolist()]
        diag["wall_dissipation"] = [float(x) for x in diag["wall_dissipation"]]
        return TheoryResult(status=status, message=message, y=y.copy(), velocity=V / U,
                            friction=float(tau[0] / P[0]), stress_ratio=tau / P,
                            shear_rate=loc["gdot"], fluctuation=loc["sT"],
                            packing_fraction=loc["phi"], pressure=P.copy() if has_P else None,
                            valid=None if status == 0 else valid, diagnostics=diag,
                            pieces=pieces, **base)

    def _split_refine(self, prob, z, loc, it, base):
        """Re-solve with the cell cut where L switches branch; None if there is no switch
        or the split solve fails (the one-piece result then stands)."""
        lnLc = loc["lnLc"]
        if np.all(lnLc > 0) or np.all(lnLc < 0):
            return None
        yy = np.linspace(0.0, prob.H, 1201)
        f = _interp_cheb(prob.y, lnLc, yy)
        k = np.nonzero(np.sign(f[1:]) != np.sign(f[:-1]))[0]
        if len(k) == 0 or len(k) > 4:
            return None
        cuts = yy[k] - f[k] * (yy[k + 1] - yy[k]) / (f[k + 1] - f[k])
        if np.any(np.diff(np.concatenate([[0.0], cuts, [prob.H]])) < 1e-3 * prob.H):
            return None
        sp = _Split(self, prob.U, prob.H, prob.R0, prob.G, max(20, prob.n // 3), cuts)
        geo = sp.geometry(cuts)
        s, P, lt = prob.unpack(z)
        parts = [np.concatenate([_interp_cheb(prob.y, s, g["y"]) for g in geo])]
        if sp.has_P:
            parts.append(np.concatenate([_interp_cheb(prob.y, P, g["y"]) for g in geo]))
        z1 = np.concatenate(parts + [cuts, [lt]])
        return self._split_solve(prob, sp, z1, z, it, base)

    def _split_solve(self, prob, sp, z1, z, it, base):
        """Newton on the cut cell from ``z1``; None unless it converges with every piece on
        one branch of ``L``."""
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            z1, it1, ok, _msg = sp.newton(z1)
        if not ok:
            return None
        F, (geo, locs) = sp.residual(z1)
        for lc in locs:
            inner = lc["lnLc"][1:-1]
            if not (np.all(inner > 0) or np.all(inner < 0)):
                return None
        _s, Pp, cuts, lt = sp.unpack(z1)
        keep = [slice(0, sp.m - 1)] * (sp.np_ - 1) + [slice(0, sp.m)]
        y = np.concatenate([g["y"][kk] for g, kk in zip(geo, keep)])
        cat = {key: np.concatenate([lc[key][kk] for lc, kk in zip(locs, keep)])
               for key in ("gdot", "sT", "phi", "gap", "diss", "prod", "L", "T", "k", "Theta")}
        q = np.concatenate([(-lc["k"] * lc["Theta"] * (g["D"] @ lc["u"]))[kk]
                            for g, lc, kk in zip(geo, locs, keep)])
        Vs, V0 = [], prob.U
        for g, lc, kk in zip(geo, locs, keep):
            Vk = self._integrate_speed(g["D"], g["y"], lc["gdot"], V0, prob.R0, prob.U)
            V0 = Vk[-1]
            Vs.append(Vk[kk])
        V = np.concatenate(Vs)
        P = np.concatenate([p[kk] for p, kk in zip(Pp, keep)])
        shape = np.ones_like(y) if prob.R0 is None else (prob.R0 / (prob.R0 + y)) ** 2
        tau = math.exp(lt) * shape
        diag = {"newton_iterations": it + it1, "order": sp.m - 1, "pieces": sp.np_,
                "cuts": cuts.tolist(), "residual": float(np.max(np.abs(F))), "z": None,
                "one_piece_z": z.copy(), "split": (sp.m - 1, sp.nb, z1.copy())}
        return self._assemble(y, cat, q, V, P, tau, sp.has_P, diag, base,
                              np.concatenate([[0.0], cuts, [prob.H]]))

    def flow_curve(self, U, height, *, inner_radius=None, body_force=0.0,
                   n=None) -> TheoryFlowCurve:
        """Wall friction at every speed of ``U``, by continuation in sorted speed order."""
        U = check_speeds(U)
        fr = np.full(U.shape, np.nan)
        st = np.zeros(U.shape, dtype=int)
        msgs = [None] * U.size
        prev = None
        for i in np.argsort(U):
            r = self.solve_cell(float(U[i]), height, inner_radius=inner_radius,
                                body_force=body_force, n=n, guess=prev)
            st[i] = r.status
            if r.success:
                fr[i] = r.friction
                prev = r
            if r.status != 0:
                msgs[i] = f"U={U[i]:.4g}: {r.message}"
        return TheoryFlowCurve(self.name, U, fr, st, float(height), inner_radius,
                               float(body_force), [m for m in msgs if m], self.params())
