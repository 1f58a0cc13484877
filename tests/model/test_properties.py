"""Property tests (hypothesis): invariants of the exact solutions over random closures."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granshear.model import Closure, flow_curve, profile, solve_cell


@st.composite
def closures(draw):
    beta = draw(st.floats(1.15, 3.0))
    eta0 = draw(st.floats(0.2, 5.0))
    eta1 = draw(st.floats(0.05, 5.0))
    eps0 = draw(st.floats(0.005, 0.2))
    lambda0 = draw(st.floats(0.2, 5.0))
    e = draw(st.floats(0.3, 0.99))
    base = Closure(eta0=eta0, eta1=eta1, beta=beta, lambda0=lambda0, eps0=eps0,
                   restitution=e, ell=1e6)
    ell = base.delta * draw(st.floats(1.05, 4.0))
    return base.with_(ell=ell)


SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(closures())
def test_flow_curve_monotone_for_the_default_crossover(c):
    # velocity weakening everywhere: friction decreases towards mu_d, T0 increases with U
    U = np.logspace(-4, 4, 60) * c.U_c
    fc = flow_curve(c, U)
    assert np.all(np.diff(fc.friction) < 0)
    assert np.all(np.diff(fc.wall_temperature) > 0)
    assert np.all(fc.friction > c.mu_d * (1 - 1e-12))


@SETTINGS
@given(closures(), st.floats(-3, 3))
def test_profile_bounded_and_monotone(c, logU):
    U = 10.0**logU * c.U_c
    p = profile(c, U, n=81)
    assert np.all(p.velocity <= U * (1 + 1e-12)) and np.all(p.velocity >= 0)
    assert np.all(np.diff(p.temperature) < 0)
    assert np.all(np.diff(p.velocity) < 0)


@SETTINGS
@given(closures(), st.floats(-2, 2), st.floats(1.2, 6.0))
def test_cell_bounded_and_monotone(c, logU, h_over_delta):
    U = 10.0**logU * c.U_c
    H = h_over_delta * c.delta
    r = solve_cell(c, U, H)
    if not r.success:   # thin gaps have no state: the result must say why
        assert r.status == 1 and r.n_states == 0
        return
    y = np.linspace(0, H, 41)
    V = r.sample(y, "velocity")
    T = r.sample(y)
    assert np.all(V <= U * (1 + 1e-9)) and np.all(V >= -1e-9 * U)
    assert np.all(np.diff(T) < 0)
    assert abs(r.energy["residual"]) < 1e-6
