"""Spring-slider: friction table, Hopf criterion vs simulation, Coulomb stick-slip exactly,
batch vs event-driven, level (b) stability, phase diagram, apparatus units."""

import math

import numpy as np
import pytest

from granshear.dynamics import (
    QuasiSteadyFriction,
    SpringSlider,
    _batch_quasi_steady,
    classify_velocity,
    critical_stiffness_coupled,
    linear_stability_coupled,
    linear_stability_quasi_steady,
    phase_diagram,
    simulate_coupled,
    simulate_quasi_steady,
)
from granshear.errors import InvalidParameterError
from granshear.model import Closure, flow_curve, solve_cell
from granshear.model.transient import TransientModel
from granshear.units import GLASS_BEADS, DriveTrain, slider_in_grain_units

C = Closure()


@pytest.fixture(scope="module")
def friction():
    return QuasiSteadyFriction.from_model(C)


def test_table_reproduces_the_flow_curve(friction):
    U = np.geomspace(2e-3, 50.0, 37)
    exact = flow_curve(C, U).friction
    mu, dmu = friction.steady(U)
    assert np.abs(mu / exact - 1).max() < 1e-5
    h = 1e-6
    dnum = (flow_curve(C, U * (1 + h)).friction - flow_curve(C, U * (1 - h)).friction) / (2 * h * U)
    assert np.abs(dmu / dnum - 1).max() < 1e-3
    vec, _ = friction.vector(U)
    assert np.abs(vec / np.minimum(exact, friction.static_friction) - 1).max() < 1e-5
    assert friction.scalar(0.0) == friction.static_friction
    assert float(friction(0.0)) == friction.static_friction
    assert float(friction(1e-9)) == friction.static_friction       # capped below U_s
    assert friction.static_friction == pytest.approx(flow_curve(C, [1e-3]).friction[0], rel=1e-6)


def test_finite_gap_table_and_fast_lookups():
    """from_model(height=...) (the CLI's --gap) tabulates solve_cell's flow curve: 6.7e-7
    measured over 3e-3 ... 30 c, asked 1e-5; the scalar lookup of the slip integrator
    follows the spline to 1e-7 (its comment says < 1e-6), asked 1e-6.  Neither was tested."""
    f = QuasiSteadyFriction.from_model(C, height=16.0)
    assert f.source["model"] == "finite gap" and f.source["height"] == 16.0
    U = np.geomspace(3e-3, 30.0, 9)
    exact = np.array([solve_cell(C, u, 16.0).friction for u in U])
    mu, _ = f.steady(U)
    assert np.abs(mu / exact - 1).max() < 1e-5
    assert f.static_friction == pytest.approx(solve_cell(C, 1e-3, 16.0).friction, rel=1e-6)
    capped = np.minimum(mu, f.static_friction)
    assert np.abs(np.array([f.scalar(u) for u in U]) / capped - 1).max() < 1e-6


def test_flow_curve_weakens_everywhere(friction):
    # the model is velocity weakening at every speed: without damping, steady sliding
    # is unstable whatever the spring and the inertia
    _, dmu = friction.steady(np.geomspace(1.1e-3, 90, 200))
    assert np.all(dmu < 0)
    for K, M in ((1e-4, 1.0), (1.0, 100.0)):
        assert not linear_stability_quasi_steady(SpringSlider(K, M, 0.3), friction)["stable"]


@pytest.mark.parametrize("V", [0.05, 0.3, 1.0])
@pytest.mark.parametrize("side", [0.7, 1.4])
def test_hopf_criterion_against_simulation(friction, V, side):
    # damping side * (-mu'(V)): unstable below 1, stable above
    _, dmu = friction.steady(V)
    s = SpringSlider(stiffness=5e-3, mass=5.0, drive=V, damping=-side * float(dmu))
    lin = linear_stability_quasi_steady(s, friction)
    assert lin["stable"] == (side > 1)
    assert lin["hopf_margin"] == pytest.approx((side - 1) * -float(dmu))
    g = lin["growth_rate"]
    # small perturbation: |v - V| (its envelope over a period, if oscillatory) grows or
    # decays at the linear rate
    osc = lin["frequency"] > 0
    t_lin = 4.0 / abs(g) if not osc else max(4.0 / abs(g), 6 * s.period)
    t_lin = min(t_lin, 40 * s.period)
    run = simulate_quasi_steady(s, friction, start="sliding", perturbation=1e-4, t_end=t_lin,
                                samples=20000)

    def amp(t1):
        w = (run.t > t1 - (s.period if osc else 0.0)) & (run.t <= t1)
        w[np.argmin(np.abs(run.t - t1))] = True
        return np.abs(run.velocity[w] - V).max()

    t1, t2 = (2 * s.period, t_lin - s.period) if osc else (0.5 * t_lin, t_lin)
    measured = math.log(amp(t2) / amp(t1)) / (t2 - t1)
    # measured within 1.8 % (the envelope read over one period of a sampled run; the
    # flow curve's curvature at 1e-4); 5 % allowed before review
    assert measured == pytest.approx(g, rel=0.025)
    # long run: unstable -> stick-slip, stable -> steady
    run = simulate_quasi_steady(s, friction, start="sliding", perturbation=1e-3,
                                t_end=max(20 / abs(g), 20 * s.period))
    assert run.regime == ("steady" if side > 1 else "stick-slip")


def test_coulomb_stick_slip_is_exact():
    # constant kinetic friction mu_k, static mu_s, no damping: a closed form
    mu_s, mu_k = 0.6, 0.4
    # the cap speed U_s = 1e-15 delays each slip by sqrt(2 M U_s/(K V)) ~ 3e-5 (rel. 4e-7)
    f = QuasiSteadyFriction(np.log([1e-15, 1e-3, 1.0, 1e3]), np.log([mu_k] * 4), mu_s, {})
    K, M, V = 1e-2, 4.0, 1e-3
    run = simulate_quasi_steady(SpringSlider(K, M, V), f, cycles=8, rtol=1e-10)
    w = math.sqrt(K / M)
    A, B = mu_s - mu_k, K * V / w
    alpha = math.atan2(A * w, K * V)
    T = (2 * math.pi - 2 * alpha) / w
    x = w * T
    drop = mu_s - (mu_k + A * math.cos(x) + B * math.sin(x))
    st = run.slips
    assert st["count"] >= 4
    assert st["duration_mean"] == pytest.approx(T, rel=1e-6)
    assert st["stress_drop_mean"] == pytest.approx(drop, rel=1e-6)
    # recurrence: slip + reloading the drop at rate K V
    assert st["recurrence_mean"] == pytest.approx(T + drop / (K * V), rel=1e-6)
    assert run.regime == "stick-slip"


def test_batch_integrator_matches_event_driven(friction):
    for V, G in ((0.02, 0.0), (0.2, 0.5), (1.0, 0.5)):
        s = SpringSlider(5e-4, 13.6, V, G)
        r = simulate_quasi_steady(s, friction, rtol=1e-9, cycles=8)
        b = _batch_quasi_steady(s.stiffness, s.mass, s.damping, s.drive, friction,
                                r.diagnostics["t_end"])
        assert b["regime"][0] == r.regime
        late = r.t >= r.t[-1] / 3
        cls = classify_velocity(r.t[late], r.velocity[late], V)
        assert b["zero_fraction"][0] == pytest.approx(cls["zero_fraction"], abs=0.01)


def test_classify_velocity():
    t = np.linspace(0, 100, 5000)
    assert classify_velocity(t, np.ones_like(t), 1.0)["regime"] == "steady"
    assert classify_velocity(t, 1 + 0.3 * np.sin(t), 1.0)["regime"] == "oscillating"
    v = np.where(np.sin(t) > 0.5, 3.0, 0.0)
    assert classify_velocity(t, v, 1.0)["regime"] == "stick-slip"
    with pytest.raises(InvalidParameterError):
        classify_velocity(t[:3], v[:3], 1.0)


def test_classify_velocity_wants_a_peak_at_zero_not_a_tail():
    """A velocity that starts from rest and accelerates at once (a saw-tooth
    v = 0.3 u^0.8 drive, u = t mod 1) spends more than stuck_fraction of its time below
    0.02 drive, but less than in the next band: a tail through zero, not sticking.  The
    fractions are the saw-tooth's velocity distribution, F(v) = (v/0.3)^1.25."""
    t = np.linspace(0, 50, 20001)
    v = 0.3 * np.mod(t, 1.0) ** 0.8
    out = classify_velocity(t, v, 1.0)
    F = lambda x: (x / 0.3) ** 1.25
    assert out["zero_fraction"] == pytest.approx(F(0.02), rel=0.05)
    assert out["next_band_fraction"] == pytest.approx(F(0.04) - F(0.02), rel=0.05)
    assert out["zero_fraction"] > 0.02 and out["regime"] == "oscillating"
    # the same time at rest between the teeth is a peak: stick-slip
    stuck = np.where(np.mod(t, 2.0) < 1.0, 0.0, v)
    assert classify_velocity(t, stuck, 1.0)["regime"] == "stick-slip"


@pytest.fixture(scope="module")
def gap():
    return TransientModel(C, 16.0, n=24)


def test_coupled_stability_and_one_time_formula(gap):
    # eigenvalue critical stiffness vs the one-relaxation-time Routh-Hurwitz formula
    for V, G in ((0.03, 0.0), (0.1, 0.5), (0.3, 0.0)):
        s = SpringSlider(1e-3, 13.6, V, G)
        lin = linear_stability_coupled(s, gap)
        Kc = critical_stiffness_coupled(s, gap)
        assert Kc == pytest.approx(lin["K_c_one_time"], rel=0.05)
        assert lin["stable"] == (s.stiffness > Kc)
        above = linear_stability_coupled(SpringSlider(1.5 * Kc, 13.6, V, G), gap)
        assert above["stable"]
    # damping beyond -Z0 stabilises at any stiffness, as in level (a)
    s = SpringSlider(1e-3, 13.6, 0.3, 0.5)
    assert linear_stability_coupled(s, gap)["stable"]
    assert math.isnan(critical_stiffness_coupled(s, gap))


def test_coupled_simulation_follows_the_eigenvalues(gap):
    """The envelope of a small perturbation grows or decays at the least stable
    eigenvalue's rate and oscillates at its frequency, to 1 % and 0.5 % (measured 0.1 %
    and 0.03 %), above and below K_c.  Before review the test only asked the stable run's
    deviation to shrink 5x over 800 d/c; the default rtol = 1e-7 also makes the envelope
    meaningless below ~1e-6 (its rate there was 0.016 against 0.029)."""
    V, M = 0.1, 2.0
    Kc = critical_stiffness_coupled(SpringSlider(1e-3, M, V), gap)
    for k, pert, t_end in ((2.0, 1e-3, 250.0), (0.3, 1e-6, 400.0)):
        s = SpringSlider(k * Kc, M, V)
        lin = linear_stability_coupled(s, gap)
        assert lin["stable"] == (k > 1)
        run = simulate_coupled(s, gap, t_end=t_end, perturbation=pert, rtol=1e-10,
                               atol=1e-13, samples=4000)
        assert run.status == 0
        a = np.abs(run.velocity / V - 1)
        peaks = np.flatnonzero((a[1:-1] > a[:-2]) & (a[1:-1] > a[2:])) + 1
        peaks = peaks[run.t[peaks] > 0.3 * t_end]  # after the faster modes have decayed
        assert peaks.size >= 4
        rate = np.polyfit(run.t[peaks], np.log(a[peaks]), 1)[0]
        assert rate == pytest.approx(lin["growth_rate"], rel=0.01)
        # |v - V| peaks twice per period
        assert math.pi / np.mean(np.diff(run.t[peaks])) == pytest.approx(lin["frequency"],
                                                                         rel=5e-3)
    unstable = simulate_coupled(SpringSlider(0.3 * Kc, M, V), gap, t_end=5000.0,
                                perturbation=1e-2)
    assert unstable.status == 1 and unstable.regime == "stick-slip"


def test_phase_diagram_small(friction):
    s = SpringSlider(5e-4, 13.6, 0.01, 0.5)
    drive = np.geomspace(2e-3, 1.0, 5)
    air = np.linspace(0.0, 0.9, 4)
    pd = phase_diagram(s, friction, drive, air, cycles=8)
    assert pd.regime.shape == (5, 4)
    assert pd.agreement() >= 0.9
    qc = pd.critical_air_flow
    ok = np.isfinite(qc)
    assert np.all(np.diff(qc[ok]) <= 1e-12)      # decreasing with drive rate
    # q_c solves the Hopf condition at the lowered pressure p = 1 - q_c, written out here
    # (Gamma -> Gamma/p^1/2, V -> V/p^1/2; the earlier check compared the diagram's
    # column with a second call of the same function)
    inside = ok & (qc > 0)
    assert inside.sum() >= 2
    for V, q in zip(drive[inside], qc[inside]):
        p = 1.0 - q
        _, dmu = friction.steady(V / p**0.5)
        assert s.damping / p**0.5 + float(dmu) == pytest.approx(0.0, abs=1e-9)
    # and the diagram's linear flags switch there (q_c = 0: stable without air)
    for i in np.flatnonzero(ok):
        np.testing.assert_array_equal(pd.stable[i], air >= qc[i])
    rows = list(pd.rows())
    assert len(rows) == 20 and {"regime", "pressure", "critical_air_flow"} <= set(rows[0])


def test_apparatus_in_grain_units():
    u = slider_in_grain_units(GLASS_BEADS, DriveTrain(), 0.01, rho0d3=C.rho0d3)
    d, R, h = 0.75e-3, 51e-3, 30e-3
    m = 2550 * math.pi / 6 * d**3
    P = 0.6 * 2550 * 9.81 * 0.015
    c = math.sqrt(P * d**3 / (m * C.rho0d3))
    A = 2 * math.pi * R * h
    assert u["pressure_Pa"] == pytest.approx(P)
    assert u["speed_unit_m_s"] == pytest.approx(c)
    assert u["drive"] == pytest.approx(2 * math.pi * R * 0.01 / c)
    assert u["stiffness"] == pytest.approx(220 * 4.2e-3**2 / (R**2 * A) * d / P)
    assert u["mass"] == pytest.approx(1e-3 / (R**2 * A) * d**2 / (m * C.rho0d3))
    gamma = 0.0102  # N m s, the bearing damping of the benchmarks
    ud = slider_in_grain_units(GLASS_BEADS, DriveTrain(bearing_damping_N_m_s=gamma), 0.01,
                               rho0d3=C.rho0d3)
    assert ud["damping"] == pytest.approx(gamma / (R**2 * A) * c / P)
    # lowering the pressure is SpringSlider.at_pressure (damping included: Gamma ~ P^-1/2)
    train = DriveTrain(bearing_damping_N_m_s=gamma)
    s, _ = SpringSlider.from_apparatus(C, 0.01, train=train)
    s4, _ = SpringSlider.from_apparatus(C, 0.01, train=train, pressure_Pa=P / 4)
    assert s.damping > 0
    q = s.at_pressure(0.25)
    for a, b in ((q.stiffness, s4.stiffness), (q.mass, s4.mass), (q.drive, s4.drive),
                 (q.damping, s4.damping)):
        assert a == pytest.approx(b, rel=1e-12)


def test_bad_parameters(friction):
    with pytest.raises(InvalidParameterError, match="stiffness"):
        SpringSlider(-1, 1, 1)
    with pytest.raises(InvalidParameterError, match="start"):
        simulate_quasi_steady(SpringSlider(1, 1, 1), friction, start="moving")
    with pytest.raises(InvalidParameterError, match="below the whole flow curve"):
        QuasiSteadyFriction.from_model(C, static_friction=1e-3)
    with pytest.raises(InvalidParameterError, match="air flow"):
        phase_diagram(SpringSlider(1, 1, 1), friction, [0.1], [1.2])


@pytest.mark.slow
def test_phase_diagram_of_benchmarks_agrees_with_hopf_in_399_of_400_cells():
    """BENCHMARKS.md: the 20 x 20 apparatus phase diagram (0.001-1 Hz x q = 0-0.95,
    bearing damping 0.0102 N m s) agrees with the linear (Hopf) criterion in 399/400
    cells: 224 stick-slip, 176 steady, 0 oscillating (~8 s)."""
    from granshear.units import DriveTrain

    s0, _ = SpringSlider.from_apparatus(C, 1e-3, train=DriveTrain(bearing_damping_N_m_s=0.0102))
    hz = np.geomspace(1e-3, 1.0, 20)
    pd = phase_diagram(s0, QuasiSteadyFriction.from_model(C), hz * s0.drive / hz[0],
                       np.linspace(0.0, 0.95, 20), cycles=8)
    assert round(pd.agreement() * 400) >= 399
    assert int((pd.regime == "stick-slip").sum()) == 224
    assert int((pd.regime == "steady").sum()) == 176
    assert int((pd.regime == "oscillating").sum()) == 0
