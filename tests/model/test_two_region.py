"""Two-region closed forms (Eqs. RMS_profile, V_profile, phi): exact to 1e-9."""

import math

import numpy as np
import pytest
from scipy import special
from scipy.integrate import quad

from granshear.errors import InvalidParameterError
from granshear.model import two_region
from granshear.model.two_region import fluctuation, velocity

PAPER = dict(delta=4.7, y_w=2.8, height=16.0, beta=1.75)


def _cosh_power_integral(Z, n):
    """int_0^Z cosh^n = sinh Z 2F1(1/2, (1-n)/2; 3/2; -sinh^2 Z) (t = sinh z)."""
    return math.sinh(Z) * special.hyp2f1(0.5, (1 - n) / 2, 1.5, -math.sinh(Z) ** 2)


def test_velocity_matches_hypergeometric_closed_form():
    tr = two_region(**PAPER)
    d, yw, H, n = 4.7, 2.8, 16.0, 2 * 1.75 - 1
    c = math.cosh((H - yw) / d) ** n

    def phi_int(y):  # int_0^y phi, exact
        if y <= yw:
            return y
        return yw + d * (_cosh_power_integral((H - yw) / d, n)
                         - _cosh_power_integral((H - y) / d, n)) / c

    for y in [0.0, 1.0, 2.8, 3.5, 7.0, 12.0, 16.0]:
        exact = 1 - phi_int(y) / phi_int(H)
        assert tr.velocity(y) == pytest.approx(exact, abs=1e-9)


def test_beta_one_gives_elementary_sinh():
    d, yw, H = 3.0, 1.0, 10.0
    tr = two_region(d, yw, H, 1.0)
    norm = yw + d * math.sinh((H - yw) / d) / math.cosh((H - yw) / d)
    y = np.linspace(yw, H, 11)
    exact = 1 - (yw + d * (np.sinh((H - yw) / d) - np.sinh((H - y) / d))
                 / math.cosh((H - yw) / d)) / norm
    assert np.allclose(tr.velocity(y), exact, atol=1e-12)


def test_boundary_values_and_boundary_layer():
    tr = two_region(**PAPER)
    assert tr.velocity(0.0) == 1.0
    assert tr.velocity(16.0) == pytest.approx(0.0, abs=1e-15)
    assert np.all(tr.fluctuation(np.linspace(0, 2.8, 5)) == 1.0)
    assert tr.fluctuation(16.0) == pytest.approx(1 / math.cosh((16 - 2.8) / 4.7), rel=1e-14)
    assert tr.temperature(10.0) == pytest.approx(tr.fluctuation(10.0) ** 2, rel=1e-15)
    assert tr.alpha == pytest.approx(0.4)
    # linear velocity inside the boundary layer (constant shear rate)
    assert np.allclose(np.diff(tr.velocity(np.linspace(0, 2.8, 5)), 2), 0, atol=1e-14)


def test_shear_rate_is_the_derivative_of_velocity():
    tr = two_region(**PAPER)
    y = np.linspace(0.5, 15.5, 31)
    h = 1e-5
    fd = (tr.velocity(y + h) - tr.velocity(y - h)) / (2 * h)
    assert np.allclose(tr.shear_rate(y), fd, rtol=1e-7, atol=1e-12)


def test_velocity_normalisation_against_quad():
    tr = two_region(**PAPER)
    ref = quad(tr.phi, 0, 16, points=[2.8], epsabs=1e-13, epsrel=1e-13)[0]
    assert tr._norm == pytest.approx(ref, rel=1e-12)


def test_power_law_between_fluctuation_and_shear_rate():
    # Eq. (scaling_theo): beyond y_w, deltaV ~ |dV/dy|^alpha exactly
    tr = two_region(**PAPER)
    y = np.linspace(3.0, 15.0, 13)
    slope = np.polyfit(np.log(-tr.shear_rate(y)), np.log(tr.fluctuation(y)), 1)[0]
    assert slope == pytest.approx(tr.alpha, abs=1e-12)


def test_functional_forms_match_class():
    y = np.linspace(0, 16, 9)
    assert np.array_equal(velocity(y, **PAPER), two_region(**PAPER).velocity(y))
    assert np.array_equal(fluctuation(y, **PAPER), two_region(**PAPER).fluctuation(y))


@pytest.mark.parametrize("kw, match", [
    (dict(PAPER, delta=0.0), "delta"),
    (dict(PAPER, height=-1.0), "height"),
    (dict(PAPER, y_w=17.0), "y_w"),
    (dict(PAPER, beta=0.5), "beta"),
])
def test_invalid_arguments(kw, match):
    with pytest.raises(InvalidParameterError, match=match):
        two_region(**kw)


def test_y_outside_gap_is_rejected():
    with pytest.raises(InvalidParameterError, match="y must lie"):
        two_region(**PAPER).velocity([-1.0, 3.0])
