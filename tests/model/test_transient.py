"""Transient gap: Jacobian, steady limit vs solve_cell, energy budget, convergence."""

import math

import numpy as np
import pytest

from granshear.errors import InvalidParameterError
from granshear.model import Closure, Wall, solve_cell
from granshear.model.transient import TransientModel, relaxation_time, step_response

C = Closure()


@pytest.fixture(scope="module")
def step():
    # 0.05 -> 0.1 c in a 16 d gap; t_end = 600 d/c is > 100 relaxation times
    return step_response(C, 0.05, 0.1, 16.0, t_end=600.0, n=32)


def test_jacobian_matches_finite_differences():
    m = TransientModel(C, 16.0, n=24)
    z, _ = m.steady_state(0.2)
    z = z * (1 + 0.01 * np.sin(np.arange(z.size)))  # off the steady state
    J, fU, gmu, gmuU = m.jacobian(z, 0.21)
    f0 = m.rhs(z, 0.21)
    Jn = np.empty_like(J)
    for k in range(z.size):
        h = 1e-7 * max(1.0, abs(z[k]))
        zz = z.copy()
        zz[k] += h
        Jn[:, k] = (m.rhs(zz, 0.21) - f0) / h
    assert np.abs(J - Jn).max() / np.abs(J).max() < 1e-6
    fUn = (m.rhs(z, 0.21 + 1e-7) - f0) / 1e-7
    assert np.abs(fU - fUn).max() / np.abs(fU).max() < 1e-6
    mu0 = m.wall_stress(z, 0.21)
    gn = np.array([(m.wall_stress(z + 1e-7 * np.eye(z.size)[k], 0.21) - mu0) / 1e-7
                   for k in range(z.size)])
    assert np.abs(gmu - gn).max() / np.abs(gmu).max() < 1e-5
    assert gmuU == pytest.approx((m.wall_stress(z, 0.21 + 1e-7) - mu0) / 1e-7, rel=1e-5)


@pytest.mark.parametrize("walls", [(Wall.kapitza(), Wall.adiabatic()),
                                   (Wall.kapitza(), Wall.kapitza()),
                                   (Wall.kapitza(), Wall.temperature(0.01))])
def test_solve_cell_state_is_a_fixed_point(walls):
    m = TransientModel(C, 16.0, walls=walls, n=32)
    z, r = m.steady_state(0.1)
    # residual of the time derivative, relative to the size of its terms (1/delta^2 ~ 0.04)
    assert np.abs(m.rhs(z, 0.1)).max() < 1e-9
    assert m.wall_stress(z, 0.1) == pytest.approx(r.friction, rel=1e-10)
    ev = np.linalg.eigvals(m.jacobian(z, 0.1)[0])
    assert ev.real.max() < 0   # the steady state is linearly stable at fixed U


def test_long_time_state_is_solve_cell(step):
    ref = solve_cell(C, 0.1, 16.0)
    assert step.success
    assert abs(step.friction[-1] / ref.friction - 1) < 1e-6
    assert abs(step.wall_temperature[-1] / ref.wall_temperature - 1) < 1e-6
    assert abs(step.steady["max_temperature_rel_diff"]) < 1e-6
    assert step.friction[0] == pytest.approx(solve_cell(C, 0.05, 16.0).friction, rel=1e-9)


def test_energy_budget_closes(step):
    # E(t_end) - E(0) = int (heating - dissipation + flux_in - flux_out) dt
    assert abs(step.energy["residual"]) < 1e-6
    # mechanical: work = heating + kinetic change, up to the kinetic energy of the
    # density change that the equations (no normal velocity) do not carry
    assert abs(step.energy["mechanical_residual"]) < 1e-4


def test_relaxation_is_exponential(step):
    r = step.relaxation["friction"]
    assert r["points"] > 20 and r["rms_log_residual"] < 0.05
    # the fitted time is the slowest eigenvalue of the linearised gap at U2
    m = TransientModel(C, 16.0, n=32)
    z, _ = m.steady_state(0.1)
    theta = -1 / np.linalg.eigvals(m.jacobian(z, 0.1)[0]).real.max()
    assert r["theta"] == pytest.approx(theta, rel=0.02)
    assert step.relaxation["wall_temperature"]["theta"] == pytest.approx(theta, rel=0.02)


def test_compression_and_heat_capacity_slow_the_relaxation():
    base = TransientModel(C, 16.0, n=24)
    z, _ = base.steady_state(0.1)

    def theta(model):
        return -1 / np.linalg.eigvals(model.jacobian(z, 0.1)[0]).real.max()

    t0 = theta(base)
    t_cv = theta(TransientModel(C, 16.0, n=24, heat_capacity=1.5))
    t_cp = theta(TransientModel(C, 16.0, n=24, compression=True))
    assert t_cv == pytest.approx(1.5 * t0, rel=0.15)
    assert t_cp > 2.5 * t0


def test_convergence_in_space_and_time():
    # friction at t = 20 d/c after the ramp: spectral in n, controlled by rtol in time
    def mu_at(n, rtol):
        r = step_response(C, 0.05, 0.1, 16.0, t_end=20.0, n=n, rtol=rtol, atol=1e-13,
                          n_out=50)
        return r.friction[-1]

    ref = mu_at(40, 1e-11)
    e_space = [abs(mu_at(n, 1e-11) / ref - 1) for n in (12, 16, 24)]
    assert e_space[0] > e_space[1] > e_space[2]
    assert e_space[2] < 1e-6
    e_time = [abs(mu_at(40, rtol) / ref - 1) for rtol in (1e-5, 1e-7)]
    assert e_time[1] < e_time[0] and e_time[1] < 1e-6


def test_relaxation_time_recovers_an_exponential():
    t = np.linspace(0, 100, 400)
    f = 2.0 + 0.3 * np.exp(-t / 7.0)
    r = relaxation_time(t, f, 2.0)
    assert r["theta"] == pytest.approx(7.0, rel=1e-6)
    assert math.isnan(relaxation_time(t[:3], f[:3], 2.0)["theta"])


def test_bad_parameters():
    with pytest.raises(InvalidParameterError, match="height"):
        TransientModel(C, -1.0)
    with pytest.raises(InvalidParameterError, match="heat_capacity"):
        TransientModel(C, 16.0, heat_capacity=0)
    with pytest.raises(InvalidParameterError, match="U2"):
        step_response(C, 0.1, -0.1, 16.0)
    with pytest.raises(InvalidParameterError, match="implicit"):
        step_response(C, 0.1, 0.2, 16.0, method="RK45")


def test_annular_cell_long_time_and_budget():
    # the experiment's curvature: R = 68 d, H = 16 d
    m = TransientModel(C, 16.0, n=24, inner_radius=68.0)
    z, r = m.steady_state(0.1)
    # solve_cell's Newton residual (~1e-11), divided by 2 s C(x) ~ 0.05 at the cold wall
    assert np.abs(m.rhs(z, 0.1)).max() < 1e-8
    assert m.wall_stress(z, 0.1) == pytest.approx(r.friction, rel=1e-10)
    J, *_ = m.jacobian(z * 1.01, 0.11)
    f0 = m.rhs(z * 1.01, 0.11)
    Jn = np.array([(m.rhs(z * 1.01 + 1e-7 * np.eye(z.size)[k], 0.11) - f0) / 1e-7
                   for k in range(z.size)]).T
    assert np.abs(J - Jn).max() / np.abs(J).max() < 1e-6
    res = step_response(C, 0.05, 0.1, 16.0, t_end=600.0, n=24, inner_radius=68.0)
    ref = solve_cell(C, 0.1, 16.0, inner_radius=68.0)
    assert abs(res.friction[-1] / ref.friction - 1) < 1e-6
    assert abs(res.wall_temperature[-1] / ref.wall_temperature - 1) < 1e-6
    assert abs(res.energy["residual"]) < 1e-6
    # curvature changes the relaxation (5.34 d/c planar)
    assert res.relaxation["friction"]["theta"] == pytest.approx(4.58, rel=0.02)
