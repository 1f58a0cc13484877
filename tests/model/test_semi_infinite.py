"""Exact semi-infinite flow curve and profiles against an independent solve_bvp solution."""

import numpy as np
import pytest
from scipy.integrate import simpson

import granshear.model.semi_infinite as si
from granshear.errors import InvalidParameterError
from granshear.model import Closure, exact_limits, flow_curve, profile

from .reference import semi_infinite_bvp

CLOSURES = [Closure(), Closure(beta=2.3, eta1=0.4, ell=9.0), Closure(beta=1.3, eta0=2.0)]


@pytest.mark.parametrize("closure", CLOSURES, ids=["default", "beta2.3", "beta1.3"])
@pytest.mark.parametrize("U", [0.02, 0.5, 3.0])
def test_flow_curve_matches_solve_bvp_on_long_cell(closure, U):
    # reference: solve_bvp (tol 1e-10) on 14 delta with the asymptotic far-field condition;
    # the truncation error is ~exp(-28) (T ~ exp(-2y/delta)), so 1e-6 is a loose bound
    fc = flow_curve(closure, [U])
    sol = semi_infinite_bvp(closure, U, guess=(np.sqrt(fc.wall_temperature[0]), fc.friction[0]))
    assert fc.friction[0] == pytest.approx(sol.p[0], rel=1e-6)
    assert fc.wall_temperature[0] == pytest.approx(sol.sol(0.0)[0] ** 2, rel=1e-6)


def test_profile_matches_solve_bvp_pointwise():
    c = Closure()
    U = 0.5
    p = profile(c, U, y=np.linspace(0, 20, 41))
    sol = semi_infinite_bvp(c, U, guess=(np.sqrt(p.wall_temperature), p.friction))
    ref = sol.sol(p.y)
    assert np.allclose(p.fluctuation, ref[0], rtol=1e-6)
    assert np.allclose(p.velocity, ref[2], rtol=1e-6, atol=1e-9 * U)
    assert np.allclose(p.shear_rate, -p.friction * c.rho0d3 * ref[0] * c.psi(ref[0] ** 2),
                       rtol=1e-6)


def test_energy_balance_across_the_half_space():
    # sigma U + heat entering at the wall = int eps T dy, to 1e-6: the integral is taken
    # independently by Simpson's rule over the returned profile (40 delta, 8001 points)
    c = Closure()
    p = profile(c, 0.7, y=np.linspace(0, 40 * c.delta, 8001))
    diss = c.eps0 * simpson(p.fluctuation, x=p.y)
    heating = p.friction * simpson(-p.shear_rate, x=p.y)   # int sigma gamma = sigma U
    assert heating == pytest.approx(p.work, rel=1e-6)
    assert p.work + p.heat_flux_in == pytest.approx(diss, rel=1e-6)
    assert abs(p.energy_residual) < 1e-12


def test_table_and_newton_inversions_agree():
    c = Closure()
    U = np.logspace(-5, 5, 300)
    a = flow_curve(c, U, method="table")
    b = flow_curve(c, U, method="newton")
    assert np.allclose(a.friction, b.friction, rtol=1e-11)
    assert np.allclose(a.wall_temperature, b.wall_temperature, rtol=1e-11)
    assert a.info["tail"] < 5e-14  # docs/model.md Sec. 3: "largest tail coefficient ~1e-14"


def test_flow_curve_inverts_the_exact_map():
    c = Closure()
    U = np.logspace(-4, 4, 200)
    fc = flow_curve(c, U)
    assert np.allclose(si.speed_from_wall_temperature(c, fc.wall_temperature), U, rtol=1e-11)


@pytest.mark.parametrize("x0", [1e-6, 1e-4, 0.3, 50.0, 1e3, 1e5])
def test_quadrature_converges_under_refinement(monkeypatch, x0):
    c = Closure()
    errs = []
    production = si._ts_level(c)  # read, not assumed: the test had levels (3, 4, 5) built in
    monkeypatch.setattr(si, "_ts_level", lambda closure: 9)
    ref = si.speed_from_wall_temperature(c, x0)[0]
    for level in (production - 2, production - 1, production):
        monkeypatch.setattr(si, "_ts_level", lambda closure, level=level: level)
        errs.append(abs(si.speed_from_wall_temperature(c, x0)[0] / ref - 1))
    assert errs[0] > errs[1] > errs[2] or errs[2] < 1e-14
    # the production level, 2 x 51 nodes for the default closure: docs/model.md Sec. 3
    # claims 1e-13 (measured <= 7e-15 over 1e-8 <= x0 <= 1e12)
    assert errs[2] < 1e-13


# the steepest crossovers of the accepted range, the paper's two values and its ends:
# one tanh-sinh rule of 102 nodes on [0, 1] gave 2.6e-11 (beta 2.58, x0 1e3), 1.6e-9
# (beta 3), 1.0e-8 (beta 4, x0 50), 6.3e-7 (beta 5, x0 50), 8.6e-6 (beta 5, x0 1e5)
@pytest.mark.parametrize("beta", [1.01, 1.3, 1.75, 2.0, 2.58, 3.0, 4.0, 5.0, 8.0, 25.0])
def test_quadrature_at_1e_13_over_the_documented_beta_range(monkeypatch, beta):
    c = Closure(beta=beta)
    x0 = np.array([1e-8, 1e-6, 1e-2, 0.3, 1.0, 1.8, 4.2, 10.0, 50.0, 1e3, 1e5, 1e8, 1e12])
    monkeypatch.setattr(si, "_ts_level", lambda closure: 9)
    ref = si.speed_from_wall_temperature(c, x0)
    monkeypatch.undo()
    err = np.abs(si.speed_from_wall_temperature(c, x0) / ref - 1)
    # docs/model.md Sec. 3: measured <= 5e-14 over 1.01 <= beta <= 25, 1e-8 <= x0 <= 1e12
    assert err.max() < 1e-13, dict(zip(x0.tolist(), err.tolist()))


def test_split_quadrature_against_adaptive_quadrature():
    # an independent reference: scipy's adaptive quad in ln t, told where the crossover is
    from scipy.integrate import quad

    for beta, x0 in [(5.0, 1e5), (4.0, 50.0), (1.75, 1e3), (25.0, 1.8)]:
        c = Closure(beta=beta)
        P0 = float(c.Psi(x0))
        xc = (c.eta1 / c.eta0) ** (1 / (beta - 1))
        uc = 0.5 * np.log(xc / x0)

        def f(u, c=c, x0=x0, P0=P0):
            t = np.exp(u)
            g = float(c.Psi(x0 * t * t)) / (t * t * P0)
            return float(c.psi(x0 * t * t)) / np.sqrt(1 - c.kappa * g) * t

        lo = min(uc, 0.0) - 40 / (2 * beta - 1)
        pts = [p for p in (uc - 1, uc - 0.3, uc, uc + 0.3, uc + 1) if lo < p < 0]
        val, _ = quad(f, lo, 0.0, points=pts or None, epsabs=0, epsrel=2e-14, limit=1000)
        ref = si.friction_from_wall_temperature(c, x0) * c.rho0d3 * c.delta * np.sqrt(x0) * val
        assert si.speed_from_wall_temperature(c, x0)[0] == pytest.approx(ref, rel=1e-13)


def _depth_by_quad(c, s, s0, Psi0):
    """``y(s) = delta int_{ln s}^{ln s0} dz/(1 - kappa g)^(1/2)`` by scipy's adaptive quad."""
    from scipy.integrate import quad

    z0, z1 = np.log(s0), np.log(s)
    zc = 0.5 * np.log(c.eta1 / c.eta0) / (c.beta - 1)

    def rest(z):
        X = np.exp(2 * z)
        kg = c.kappa * float(c.Psi(X)) * s0**2 / (X * Psi0)
        r = np.sqrt(1 - kg)
        return kg / (r * (1 + r))  # 1/r - 1

    pts = [p for p in (zc - 1, zc - 0.3, zc, zc + 0.3, zc + 1) if z1 < p < z0]
    val, _ = quad(rest, z1, z0, points=pts or None, epsabs=0, epsrel=2e-14, limit=2000)
    return c.delta * ((z0 - z1) + val)


@pytest.mark.parametrize("beta", [1.75, 5.0, 25.0])
def test_profile_quadratures_at_1e_13(monkeypatch, beta):
    # the profile's s(y) inverts y(s) computed independently: |dy|/delta bounds the relative
    # error of s (|dy/d ln s| >= delta); the 64-node Gauss-Legendre depth rule per point
    # was 6.7e-6 off in y at beta 5 and 7.5e-5 at beta 25 (temperature 2.6e-3 at beta 5)
    c = Closure(beta=beta)
    y = np.r_[0.0, np.geomspace(1e-3, 300.0, 12)]
    for U in (0.05, 3.0, 30.0):
        p = profile(c, U, y=y)
        s0, Psi0 = np.sqrt(p.wall_temperature), float(c.Psi(p.wall_temperature))
        yq = np.array([_depth_by_quad(c, s, s0, Psi0) for s in p.fluctuation[1:]])
        assert np.abs(yq - y[1:]).max() / c.delta < 1e-13  # measured <= 1.2e-14
        # V(s) against level 9 of the velocity rule (V ~ s^(2 beta - 1) deep in the cell:
        # the error 1e-14 of s becomes (2 beta - 1) 1e-14 in V)
        with monkeypatch.context() as m:
            m.setattr(si, "_ts_level", lambda closure: 9)
            ref = profile(c, U, y=y)
        ok = ref.velocity > 1e-290
        assert np.allclose(p.velocity[ok], ref.velocity[ok], rtol=1e-13 * (2 * beta - 1), atol=0)
        assert p.friction == pytest.approx(ref.friction, rel=1e-13)


def test_unphysical_wall_temperature_is_marked_not_dropped():
    c = Closure()
    fc = flow_curve(c, np.logspace(-2, 2, 50))
    assert np.array_equal(fc.unphysical, fc.wall_temperature >= 1)
    assert fc.unphysical.any() and not fc.unphysical.all()
    assert np.all(np.isfinite(fc.friction))


def test_shape_is_preserved():
    fc = flow_curve(Closure(), np.full((3, 4), 0.2))
    assert fc.friction.shape == (3, 4)
    assert np.allclose(fc.friction, fc.friction.flat[0], rtol=1e-13)


@pytest.mark.parametrize("U", [[0.0], [-1.0], [np.nan], []])
def test_bad_speeds(U):
    with pytest.raises(InvalidParameterError, match="U must"):
        flow_curve(Closure(), U)


def test_bad_profile_depth():
    with pytest.raises(InvalidParameterError, match="y must"):
        profile(Closure(), 0.5, y=[-1.0, 2.0])


def test_profile_relates_to_two_region_far_field():
    # far from the wall T^(1/2) decays as exp(-y/delta) (the cosh of Eq. RMS_profile, H -> inf)
    c = Closure()
    p = profile(c, 0.5, y=np.array([40.0, 41.0]))
    ratio = p.fluctuation[1] / p.fluctuation[0]
    assert ratio == pytest.approx(np.exp(-1 / c.delta), rel=1e-4)


def test_velocity_weakening_and_solid_friction():
    c = Closure()
    L = exact_limits(c)
    fc = flow_curve(c, np.array([1e-3 * L.U_c, 1e-2 * L.U_c, 1e3 * L.U_c, 1e4 * L.U_c]))
    assert fc.friction[0] > fc.friction[1] > fc.friction[2] > fc.friction[3] > L.mu_d
