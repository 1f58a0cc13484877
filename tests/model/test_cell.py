"""Finite cell: two independent solvers, solve_bvp, energy balance, limits, walls, volume."""

import math

import numpy as np
import pytest

from granshear.errors import InvalidParameterError
from granshear.model import Closure, flow_curve, solve_cell
from granshear.model.cell import Wall

from .reference import cell_bvp

C = Closure()


@pytest.mark.parametrize("U, H", [(0.05, 10.0), (0.5, 16.0), (4.0, 25.0), (0.5, 6.0)])
def test_collocation_agrees_with_first_integral_family(U, H):
    r = solve_cell(C, U, H)
    assert r.success and r.n_states == 1
    # two independent exact methods: docs/model.md Sec. 7 claims 1e-11 (measured
    # 7e-12, 1.6e-12, 3e-14, 3e-12 for these four cells)
    assert r.diagnostics["solver_agreement"] < 1e-11
    assert r.wall_temperature == pytest.approx(r.states[0]["wall_temperature"], rel=1e-9)
    assert r.rest_temperature == pytest.approx(r.states[0]["rest_temperature"], rel=1e-8)


@pytest.mark.parametrize("walls", [
    (Wall.kapitza(), Wall.adiabatic()),
    (Wall.kapitza(8.0), Wall.kapitza(20.0)),
    (Wall.temperature(0.8), Wall.adiabatic()),
    (Wall.kapitza(), Wall.temperature(0.01)),
], ids=str)
def test_collocation_agrees_with_solve_bvp(walls):
    U, H = 0.5, 16.0
    r = solve_cell(C, U, H, walls=walls)
    assert r.success, r.message
    sol = cell_bvp(C, U, H, walls, guess=(r.fluctuation[0], r.friction))
    assert r.friction == pytest.approx(sol.p[0], rel=1e-6)
    y = np.linspace(0, H, 17)
    assert np.allclose(r.sample(y, "fluctuation"), sol.sol(y)[0], rtol=1e-6)
    assert np.allclose(r.sample(y, "velocity"), sol.sol(y)[2], rtol=1e-6, atol=1e-9)


def test_annular_agrees_with_solve_bvp():
    U, H, R = 0.5, 16.0, 68.0
    r = solve_cell(C, U, H, inner_radius=R)
    sol = cell_bvp(C, U, H, (Wall.kapitza(), Wall.adiabatic()), inner_radius=R,
                   guess=(r.fluctuation[0], r.friction))
    assert r.friction == pytest.approx(sol.p[0], rel=1e-6)
    y = np.linspace(0, H, 9)
    # V = r Omega and the reference carries R Omega
    assert np.allclose(r.sample(y, "velocity"), sol.sol(y)[2] * (R + y) / R, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("kw", [{}, {"inner_radius": 68.0},
                                {"walls": (Wall.kapitza(), Wall.kapitza())},
                                {"walls": (Wall.temperature(0.5), Wall.temperature(0.02))}])
def test_energy_balance_across_the_gap(kw):
    # heating + heat in at the moving wall = dissipation + heat out at rest: docs/model.md
    # Sec. 7 claims 1e-12 (measured 2e-13 to 5e-13 for these four cells)
    r = solve_cell(C, 0.5, 16.0, **kw)
    e = r.energy
    assert abs(e["heating"] + e["flux_in"] - e["flux_out"] - e["dissipation"]) < 1e-12 * e["dissipation"]
    assert abs(e["residual"]) < 1e-12
    # no slip: the viscous heating equals the wall's work sigma U
    assert e["heating"] == pytest.approx(e["work"], rel=1e-9)


def test_spectral_convergence_under_refinement():
    # reference: the exact first-integral family (independent of the collocation order)
    ref = solve_cell(C, 0.5, 16.0).states[0]["friction"]
    errs = [abs(solve_cell(C, 0.5, 16.0, n=n, scan=False).friction / ref - 1)
            for n in (8, 12, 16, 24)]
    assert errs[0] > errs[1] > errs[2] > 1e-12            # geometric decay ...
    assert errs[0] / errs[2] > 1e3
    # docs/model.md Sec. 7: 6e-7, 3e-9, 2e-13 at orders 12, 16, 24 (measured 5.8e-7,
    # 2.8e-9, 2.2e-13)
    assert errs[1] < 1e-6 and errs[2] < 5e-9
    # ... down to rounding: at order 24 the converged friction moves between 1.7e-14 and
    # 2.2e-13 when the initial guess (the semi-infinite profile) changes by 2e-15 (session 19)
    assert errs[3] < 5e-13
    # high orders: the differentiation matrices' rounding (~n^4 eps) sets a floor
    assert abs(solve_cell(C, 0.5, 16.0, n=160, scan=False).friction / ref - 1) < 1e-8


def test_wide_gap_tends_to_the_semi_infinite_cell():
    fc = flow_curve(C, [0.5])
    r = solve_cell(C, 0.5, 60.0)
    # corrections ~ exp(-2 H/delta) in T: ~1e-11 at H = 60
    assert r.friction == pytest.approx(fc.friction[0], rel=1e-8)
    assert r.wall_temperature == pytest.approx(fc.wall_temperature[0], rel=1e-8)


def test_identical_walls_give_a_symmetric_cell_and_no_single_band():
    H = 16.0
    sym = solve_cell(C, 0.5, H, walls=(Wall.kapitza(), Wall.kapitza()))
    y = np.linspace(0, H, 33)
    T = sym.sample(y)
    V = sym.sample(y, "velocity")
    assert np.allclose(T, T[::-1], rtol=1e-9)
    assert np.allclose(V + V[::-1], 0.5, atol=1e-9)
    assert sym.wall_temperature == pytest.approx(sym.rest_temperature, rel=1e-9)
    # the paper's asymmetric pair localises the flow at the moving wall only
    pap = solve_cell(C, 0.5, H)
    assert pap.wall_temperature / pap.rest_temperature > 100
    assert pap.sample(np.array([H / 2]), "velocity")[0] < 0.05 * 0.5


def test_symmetric_reduction_matches_collocation():
    r = solve_cell(C, 0.5, 16.0, walls=(Wall.kapitza(), Wall.kapitza()))
    assert r.n_states == 1 and r.diagnostics["solver_agreement"] < 1e-11


def test_thin_gap_has_no_steady_state():
    Hmin = C.delta * math.atanh(C.delta / C.ell)
    r = solve_cell(C, 0.5, 0.9 * Hmin)
    assert not r.success and r.status == 1 and r.n_states == 0
    assert "no steady state" in r.message
    assert solve_cell(C, 0.5, 1.1 * Hmin).success


def test_multiple_steady_states_are_counted_and_each_is_solved():
    # a crossover with a viscosity bump folds U(T0): three states at U = 0.45, H = 16
    def eta_bar(x):
        return 1 / x + 1 / x**1.75 + 50 / x * np.exp(-4 * np.log(x / 0.5) ** 2)

    c = Closure(viscosity=eta_bar)
    frictions = []
    for k in range(3):
        r = solve_cell(c, 0.45, 16.0, state=k)
        assert r.success and r.n_states == 3 and "3 steady states" in r.message
        assert r.diagnostics["solver_agreement"] < 1e-7
        frictions.append(r.friction)
    assert len(set(np.round(frictions, 6))) == 3
    with pytest.raises(InvalidParameterError, match="state"):
        solve_cell(c, 0.45, 16.0, state=3)


@pytest.mark.parametrize("inner_radius", [None, 68.0])
def test_constant_volume_bagnold_scaling(inner_radius):
    """Bagnold's P, sigma ~ U^2 here is dimensional analysis, not a check of the solver:
    the result sets P = (U/(U/c))^2 from the dimensionless U/c that fixes the grain
    count, so P/U^2 is constant whatever that U/c is.  The constant-volume *state* is
    checked in :func:`test_constant_volume_state_against_solve_bvp`."""
    U = np.array([0.1, 1.0, 10.0])
    res = [solve_cell(C, u, 16.0, grains_per_area=15.0, inner_radius=inner_radius) for u in U]
    P = np.array([r.pressure for r in res])
    sigma = np.array([r.friction * r.pressure for r in res])
    assert np.allclose(P / U**2, P[0] / U[0] ** 2, rtol=1e-8)
    assert np.allclose(sigma / U**2, sigma[0] / U[0] ** 2, rtol=1e-8)
    assert all(r.grains_per_area == pytest.approx(15.0, rel=1e-10) for r in res)


@pytest.mark.parametrize("inner_radius", [None, 68.0])
def test_constant_volume_state_against_solve_bvp(inner_radius):
    """The state found at constant volume, re-solved by solve_bvp at its U/c, holds
    15 grains per d^2 of moving wall: rho_c (1 - s^2) integrated by adaptive quadrature
    on the reference solution (area weight r/R in the annulus), to 1e-7; and the
    pressure is the one that makes the imposed U equal U/c in units of c(P)."""
    from scipy.integrate import quad

    N, U, H = 15.0, 1.0, 16.0
    r = solve_cell(C, U, H, grains_per_area=N, inner_radius=inner_radius)
    assert r.success, r.message
    u = r.diagnostics["U_over_c"]
    sol = cell_bvp(C, u, H, (Wall.kapitza(), Wall.adiabatic()), inner_radius=inner_radius,
                   guess=(r.fluctuation[0], r.friction))
    R = inner_radius

    def rho_area(y):
        s = sol.sol(y)[0]
        return C.rho_c_d3 * (1.0 - s * s) * (1.0 if R is None else (R + y) / R)

    count = quad(rho_area, 0.0, H, epsabs=0, epsrel=1e-12, limit=200)[0]
    assert count == pytest.approx(N, rel=1e-7)
    assert r.friction == pytest.approx(sol.p[0], rel=1e-6)
    assert r.pressure == pytest.approx((U / u) ** 2, rel=1e-12)
    # and the count is not satisfied trivially: 20 % off in U/c misses it by > 1 %
    off = cell_bvp(C, 1.2 * u, H, (Wall.kapitza(), Wall.adiabatic()), inner_radius=R,
                   guess=(r.fluctuation[0], r.friction))
    n_off = quad(lambda y: C.rho_c_d3 * (1.0 - off.sol(y)[0] ** 2)
                 * (1.0 if R is None else (R + y) / R), 0.0, H, limit=200)[0]
    assert abs(n_off / N - 1) > 1e-2


def test_annular_cell_reduces_to_planar():
    planar = solve_cell(C, 0.5, 16.0).friction
    devs = [abs(solve_cell(C, 0.5, 16.0, inner_radius=R).friction / planar - 1)
            for R in (1e3, 1e4, 1e5)]
    assert devs[-1] < 1e-4
    # first-order in H/R
    assert devs[0] / devs[1] == pytest.approx(10, rel=0.05)
    assert devs[1] / devs[2] == pytest.approx(10, rel=0.01)


def test_annular_stress_falls_as_inverse_square_radius():
    """Torque balance, d(r^2 sigma)/dr = 0, checked on the solver's velocity and
    temperature profiles alone: sigma/P = eta_bar(x) s (-r dOmega/dr)/(rho0 d^3) with
    Omega = V/r differentiated by central differences in this test (not the result's
    shear_rate, which carries (R/r)^2 by construction).  sigma r^2 must be
    mu_w R^2 across the gap (1e-6: the differences' h^2 error), and a log-log slope of
    sigma against r must be -2 (a stress falling as 1/r would give -1)."""
    R, H = 68.0, 16.0
    r = solve_cell(C, 0.5, H, inner_radius=R)
    y = np.linspace(0.25, H - 0.25, 41)
    h = 1e-3

    def omega(yy):
        return r.sample(yy, "velocity") / (R + yy)

    r_domega = (R + y) * (omega(y + h) - omega(y - h)) / (2 * h)
    x = r.sample(y, "temperature")
    sigma = C.eta_bar(x) * np.sqrt(x) * (-r_domega) / C.rho0d3
    assert np.allclose(sigma * (R + y) ** 2 / R**2, r.friction, rtol=1e-6)
    slope = np.polyfit(np.log(R + y), np.log(sigma), 1)[0]
    assert slope == pytest.approx(-2.0, abs=1e-5)


@pytest.mark.parametrize("kw, match", [
    (dict(U=0.0, height=16.0), "U must"),
    (dict(U=0.5, height=-1.0), "height must"),
    (dict(U=0.5, height=16.0, inner_radius=0.0), "inner_radius"),
    (dict(U=0.5, height=16.0, grains_per_area=100.0), "grains_per_area"),
    (dict(U=0.5, height=16.0, method="magic"), "method"),
    (dict(U=0.5, height=16.0, n=4), "collocation order"),
    (dict(U=0.5, height=16.0, walls=(Wall.kapitza(),)), "walls"),
])
def test_invalid_cell_arguments(kw, match):
    with pytest.raises(InvalidParameterError, match=match):
        solve_cell(C, **kw)


def test_invalid_wall_specs():
    with pytest.raises(InvalidParameterError, match="kind"):
        Wall("hot")
    with pytest.raises(InvalidParameterError, match="temperature"):
        Wall.temperature(-1.0)
    with pytest.raises(InvalidParameterError, match="ell > 0"):
        Wall.kapitza(0.0)
    assert Wall.parse("kapitza:8") == Wall.kapitza(8.0)
    assert Wall.parse("zero-flux") == Wall.adiabatic()


def test_first_integral_method_returns_the_exact_state():
    r = solve_cell(C, 0.5, 16.0, method="first-integral")
    c = solve_cell(C, 0.5, 16.0)
    assert r.method == "first-integral"
    assert r.friction == pytest.approx(c.friction, rel=1e-9)
    with pytest.raises(InvalidParameterError, match="first-integral"):
        solve_cell(C, 0.5, 16.0, method="first-integral", inner_radius=68.0)


@pytest.mark.parametrize("G", [0.01, -0.01])
def test_body_force_cell_agrees_with_solve_bvp(G):
    from .reference import body_force_bvp

    r = solve_cell(C, 0.5, 16.0, body_force=G)
    assert r.success, r.message
    sol = body_force_bvp(C, 0.5, 16.0, G, guess=(r.fluctuation[0], r.friction))
    assert r.friction == pytest.approx(sol.p[0], rel=1e-6)
    y = np.linspace(0, 16.0, 9)
    assert np.allclose(r.sample(y, "pressure_profile"), sol.sol(y)[3], rtol=1e-6)
    assert np.allclose(r.sample(y, "velocity"), sol.sol(y)[2], rtol=1e-6, atol=1e-9)
    # docs/model.md Sec. 10: 2e-11 (measured 6e-13 for G = 0.01, 1e-11 for G = -0.01)
    assert abs(r.energy["residual"]) < 2e-11
    # a force toward the wall at rest lowers the pressure at the moving wall, and so the
    # stress there in units of the rest-wall pressure
    assert (r.pressure_profile[0] < 1) == (G > 0)
    # the numbers docs/model.md Sec. 10 quotes, to their printed digits (P_H units)
    p0, stress = {0.01: (0.85, 0.0855), -0.01: (1.156, 0.1136)}[G]
    assert round(float(r.pressure_profile[0]), 3 if G < 0 else 2) == p0
    assert round(r.friction, 4) == stress
    assert round(solve_cell(C, 0.5, 16.0).friction, 4) == 0.0998


def test_body_force_vanishing_recovers_constant_pressure():
    r0 = solve_cell(C, 0.5, 16.0)
    r = solve_cell(C, 0.5, 16.0, body_force=1e-7)
    assert r.friction == pytest.approx(r0.friction, rel=1e-5)
    with pytest.raises(InvalidParameterError, match="planar"):
        solve_cell(C, 0.5, 16.0, body_force=0.01, inner_radius=68.0)


@pytest.mark.parametrize("closure, U, H", [
    # just above the minimum gap (issue 12, item 17): the Jacobian's condition number is ~1e9
    (C, 1e-3, 1.001 * C.delta * math.atanh(C.delta / C.ell)),
    (Closure(beta=1.75, ell=1.05 * C.delta, eta1=50), 1e-3, 12.0),
    # tiny wall speed (item 9): condition number ~1e16, residual 1e-16 from the first step
    (C, 1e-9, 16.0),
])
def test_newton_stops_at_the_rounding_floor(closure, U, H):
    r = solve_cell(closure, U, H)
    assert r.success and r.status == 0, r.message
    # the state the first-integral family finds (independent method): agreement to the
    # conditioning, 1e-7 (measured 3.8e-9 and 2e-11)
    assert r.diagnostics["solver_agreement"] < 1e-7
