"""Independent reference solutions with scipy.integrate.solve_bvp (tests only).

They integrate the original ODE system (s, s', V) with the friction as an
unknown parameter, sharing nothing with granshear's solvers but the closure's
``psi``.
"""

import math

import numpy as np
from scipy.integrate import solve_bvp


def _rhs(closure):
    def f(y, Y, p):
        s, ds, V = Y
        mu = p[0]
        tau = closure.rho0d3 * mu**2 / closure.eps0
        psi = closure.psi(s * s)
        d2s = (s - tau * s * psi) / closure.delta**2
        dV = -mu * closure.rho0d3 * s * psi
        return np.vstack([ds, d2s, dV])

    return f


def _rhs_annular(closure, R):
    def f(y, Y, p):
        s, ds, W = Y  # W = R Omega(r): U at the inner cylinder
        r = R + y
        mu = p[0] * (R / r) ** 2
        tau = closure.rho0d3 * mu**2 / closure.eps0
        psi = closure.psi(s * s)
        d2s = -ds / r + (s - tau * s * psi) / closure.delta**2
        dW = -R * mu * closure.rho0d3 * s * psi / r
        return np.vstack([ds, d2s, dW])

    return f


def semi_infinite_bvp(closure, U, *, length_in_delta=14.0, tol=1e-10, guess=(1.0, 0.1)):
    """Long cell whose far end carries the asymptotic decay s' = -s/delta, V = 0."""
    L = length_in_delta * closure.delta
    y = np.linspace(0, L, 400)
    s0, mu0 = guess
    s = s0 * np.exp(-y / closure.delta)
    Y = np.vstack([s, -s / closure.delta, U * np.exp(-y / 2)])

    def bc(Ya, Yb, p):
        return np.array([Ya[1] + Ya[0] / closure.ell, Yb[1] + Yb[0] / closure.delta,
                         Ya[2] - U, Yb[2]])

    sol = solve_bvp(_rhs(closure), bc, y, Y, p=[mu0], tol=tol, max_nodes=200000)
    assert sol.success, sol.message
    return sol


def cell_bvp(closure, U, H, walls, *, tol=1e-10, guess=(1.0, 0.1), inner_radius=None):
    """Finite cell with the same wall conditions as granshear's Wall objects."""
    y = np.linspace(0, H, 300)
    s0, mu0 = guess
    c = math.cosh(H / closure.delta)
    s = s0 * np.cosh((H - y) / closure.delta) / c
    ds = -s0 * np.sinh((H - y) / closure.delta) / (c * closure.delta)
    Y = np.vstack([s, ds, U * (1 - y / H)])

    def wall_res(w, s, ds, side):
        if w.kind == "kapitza":
            return ds + side * s / w.ell(closure)
        if w.kind == "adiabatic":
            return ds
        return s - math.sqrt(w.value)

    def bc(Ya, Yb, p):
        return np.array([wall_res(walls[0], Ya[0], Ya[1], +1),
                         wall_res(walls[1], Yb[0], Yb[1], -1), Ya[2] - U, Yb[2]])

    rhs = _rhs(closure) if inner_radius is None else _rhs_annular(closure, inner_radius)
    sol = solve_bvp(rhs, bc, y, Y, p=[mu0], tol=tol, max_nodes=200000)
    assert sol.success, sol.message
    return sol


def body_force_bvp(closure, U, H, G, *, tol=1e-10, guess=(1.0, 0.1)):
    """Planar paper-pair cell with dP/dy = G rho (p(H) = 1): state (theta, p theta', V, p)."""
    c = closure
    y = np.linspace(0, H, 300)
    s0, mu0 = guess
    ch = math.cosh(H / c.delta)
    th = s0 * np.cosh((H - y) / c.delta) / ch
    dth = -s0 * np.sinh((H - y) / c.delta) / (ch * c.delta)
    Y = np.vstack([th, dth, U * (1 - y / H), np.ones_like(y)])

    def f(y, Y, prm):
        th, q, V, p = Y          # q = p theta'
        mu = prm[0]
        tau = c.rho0d3 * mu**2 / c.eps0
        x = th * th / p
        psi = c.psi(x)
        return np.vstack([q / p, (p * th - tau * th * psi / p) / c.delta**2,
                          -mu * c.rho0d3 * th * psi / p, G * c.rho_c_d3 * (1 - x)])

    def bc(Ya, Yb, prm):
        return np.array([Ya[1] / Ya[3] + Ya[0] / c.ell, Yb[1], Ya[2] - U, Yb[2], Yb[3] - 1.0])

    sol = solve_bvp(f, bc, y, Y, p=[mu0], tol=tol, max_nodes=200000)
    assert sol.success, sol.message
    return sol
