"""Parameters the data do not constrain get an undetermined (inf) error, never "+- 0"
(helper session 24, item 1)."""

import json

import numpy as np
import pandas as pd
import pytest

from granshear import fit as F
from granshear.io import to_jsonable


def test_covariance_of_a_rank_deficient_jacobian_is_inf_for_the_parameters_involved():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(20), rng.standard_normal(20)
    # column 2 is exactly column 1 rescaled (p and q enter only as p + 2 q); column 3 is 0
    J = np.column_stack([a, b, 2 * b, np.zeros(20)])
    cov, bad = F._covariance(J, ["a", "p", "q", "z"])
    assert bad == ["p", "q", "z"]
    assert np.isinf(np.diag(cov)[1:]).all()
    # the determined parameter keeps the full-rank answer of the problem without p, q, z:
    # its direction is orthogonal to the null space only if a is orthogonal to b, so
    # compare with the reduced problem [a, b] (p + 2 q as one parameter)
    ref = np.linalg.inv(np.column_stack([a, b]).T @ np.column_stack([a, b]))
    np.testing.assert_allclose(cov[0, 0], ref[0, 0], rtol=1e-8)


def test_covariance_of_a_full_rank_jacobian_is_the_inverse():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((30, 4)) * [1e-3, 1.0, 1e3, 5.0]  # badly scaled, full rank
    cov, bad = F._covariance(J, "abcd")
    assert bad == []
    np.testing.assert_allclose(cov, np.linalg.inv(J.T @ J), rtol=1e-8)


def test_scaling_fit_on_a_constant_shear_rate_reports_alpha_undetermined():
    # a linear velocity profile: every bin has the same |dV/dy|, so ln(dv) against
    # ln|dV/dy| is a vertical line and the power law's exponent is not determined
    # (before the fix: alpha = 3e8 +- 0)
    y = np.arange(0.25, 20, 0.5)
    rng = np.random.default_rng(2)
    dv = 0.1 * np.exp(-y / 4) * (1 + 0.01 * rng.standard_normal(y.size))
    t = pd.DataFrame({"y": y, "v": 1 - 0.04 * y, "v_err": 1e-3, "dv_perp": dv,
                      "dv_perp_err": 1e-3 * np.exp(-y / 4)})
    s = F.fit_scaling(t, height=20)
    assert np.isinf(s.stderr["alpha"]) and np.isinf(s.stderr["beta"])
    assert not s.success and "alpha" in s.message
    assert any("alpha" in w and "not determined" in w for w in s.warnings)
    doc = json.loads(json.dumps(to_jsonable(s.as_dict()), allow_nan=False))
    assert doc["stderr"]["alpha"] is None  # null, not 0


def test_two_region_fit_names_an_undetermined_parameter(monkeypatch):
    # make beta leave no trace in the residuals (its Jacobian column is exactly 0)
    t = F.synthetic_profiles(delta=3.0, y_w=1.5, beta=1.8, height=20,
                             rng=np.random.default_rng(3))
    real = F._jacobian

    def no_beta(fun, x, lo, hi, rel=1e-6):
        J = real(fun, x, lo, hi, rel)
        if J.shape[1] == 5:
            J[:, 2] = 0.0
        return J

    monkeypatch.setattr(F, "_jacobian", no_beta)
    r = F.fit_two_region(t, height=20)
    assert np.isinf(r.stderr["beta"]) and np.isinf(r.stderr["alpha"])
    assert np.isfinite(r.stderr["U"])
    assert r.status >= 1 and any("beta" in w and "not determined" in w for w in r.warnings)
