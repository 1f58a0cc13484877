"""Tests of granshear.fit: recovery, honest uncertainties, failure modes.

Synthetic profiles come from the two-region closed forms plus Gaussian noise of
known sigma (granshear.fit.synthetic_profiles).  Tolerances are written down
beside each assertion.
"""

import math

import numpy as np
import pandas as pd
import pytest

from granshear.errors import InputDataError, InvalidParameterError
from granshear.fit import (
    fit_scaling,
    fit_two_region,
    prepare_profiles,
    shear_rate,
    synthetic_profiles,
)
from granshear.model import two_region

PAPER = dict(delta=4.7, y_w=2.8, beta=1.75, height=16.0)  # glass beads, Figs. 2, 3, 9
SETS = [
    PAPER,
    dict(delta=3.0, y_w=1.5, beta=2.2, height=12.0),
    dict(delta=6.0, y_w=4.0, beta=1.4, height=20.0),
]
# realistic noise: 1% of U on V, 3% of deltaV0 on deltaV (U = 1, A = 0.1)
SIGMA_V, SIGMA_DV = 0.01, 0.003


@pytest.fixture(autouse=True)
def _strict_floats():
    with np.errstate(all="raise", under="ignore"):
        yield


def _sample_errors(ps, n_samples=1000):
    """Standard errors of a mean and an RMS over n_samples grains (both scale with deltaV)."""
    y = np.arange(0.25, ps["height"], 0.5)
    dv = 0.1 * two_region(ps["delta"], ps["y_w"], ps["height"], ps["beta"]).fluctuation(y)
    return dv / math.sqrt(n_samples), dv / math.sqrt(2 * n_samples)


# ------------------------------------------------------------------ recovery
@pytest.mark.parametrize("ps", SETS, ids=["paper", "steep", "wide"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_recovery_within_10_percent(ps, seed):
    df = synthetic_profiles(**ps, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV,
                            rng=np.random.default_rng(seed))
    fit = fit_two_region(df, height=ps["height"])
    assert fit.success, fit.message
    assert fit.delta == pytest.approx(ps["delta"], rel=0.10)
    assert fit.beta == pytest.approx(ps["beta"], rel=0.10)
    assert fit.y_w == pytest.approx(ps["y_w"], abs=0.5)  # bins are 0.5 d wide
    assert fit.alpha == pytest.approx(1 / (2 * fit.beta - 1), rel=1e-12)
    assert 0.4 < fit.chi2_dof < 2.0  # 56 dof: 5-sigma band is ~ [0.05, 1.95]
    assert fit.U == pytest.approx(1.0, rel=0.03)
    assert fit.A == pytest.approx(0.1, rel=0.05)


def test_exact_profiles_are_recovered_exactly(rng):
    df = synthetic_profiles(**PAPER, sigma_v=1e-9, sigma_dv=1e-9, rng=rng)
    fit = fit_two_region(df, height=PAPER["height"])
    for k in ("delta", "y_w", "beta"):
        assert getattr(fit, k) == pytest.approx(PAPER[k], rel=1e-5), k


def test_covariance_is_symmetric_positive_and_matches_stderr(rng):
    df = synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng)
    fit = fit_two_region(df, height=16)
    C = fit.covariance
    assert C.shape == (5, 5)
    np.testing.assert_allclose(C, C.T, rtol=1e-10, atol=0)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    for i, k in enumerate(fit.names):
        assert fit.stderr[k] == pytest.approx(math.sqrt(C[i, i]), rel=1e-12)
    # alpha = 1/(2 beta - 1): first-order error propagation
    assert fit.stderr["alpha"] == pytest.approx(2 * fit.stderr["beta"] / (2 * fit.beta - 1) ** 2)


def test_coverage_of_one_sigma_intervals():
    """The truth falls inside the reported 1-sigma intervals at ~68% (200 fits, 3 sets)."""
    hits = {k: 0 for k in ("delta", "y_w", "beta", "alpha")}
    n = 0
    for ps, count in zip(SETS, (70, 65, 65)):
        rng = np.random.default_rng(1307)
        truth = dict(ps, alpha=1 / (2 * ps["beta"] - 1))
        for _ in range(count):
            df = synthetic_profiles(**ps, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng)
            fit = fit_two_region(df, height=ps["height"])
            for k in hits:
                hits[k] += abs(getattr(fit, k) - truth[k]) <= fit.stderr[k]
            n += 1
    rates = {k: v / n for k, v in hits.items()}
    # binomial sd at p = 0.683, n = 200 is 0.033: [0.55, 0.80] is about +-4 sd
    for k, r in rates.items():
        assert 0.55 <= r <= 0.80, (k, rates)


def test_errors_three_times_too_small_are_scaled_back_honest():
    """Standard-error columns 3x too small (chi2/dof ~ 9): the errors are scaled by
    sqrt(chi2/dof) (Birge) and the 1-sigma coverage stays ~68% (90 fits; binomial sd
    0.05, window +-3 sd); the unscaled errors, kept in the noise model, would cover
    ~26%."""
    ps = SETS[0]
    rng = np.random.default_rng(20011307)
    truth = dict(ps, alpha=1 / (2 * ps["beta"] - 1))
    hits = raw_hits = n = 0
    for _ in range(90):
        df = synthetic_profiles(**ps, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng)
        df["v_err"] /= 3
        df["dv_perp_err"] /= 3
        fit = fit_two_region(df, height=ps["height"])
        assert fit.chi2_dof > 2
        raw = fit.noise_model["stderr_unscaled"]["beta"]
        assert fit.stderr["beta"] == pytest.approx(raw * math.sqrt(fit.chi2_dof), rel=1e-9)
        assert any("scaled by sqrt(chi2/dof)" in w for w in fit.warnings)
        hits += abs(fit.beta - truth["beta"]) <= fit.stderr["beta"]
        raw_hits += abs(fit.beta - truth["beta"]) <= raw
        n += 1
    assert 0.53 <= hits / n <= 0.83, hits / n
    assert raw_hits / n < 0.45


def test_profile_interval_of_y_w_agrees_with_stderr_when_well_determined(rng):
    df = synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng)
    fit = fit_two_region(df, height=16, profile_y_w=True)
    lo, hi = fit.y_w_interval
    assert lo < fit.y_w < hi
    # chi2 is nearly quadratic here: the interval is +-1 sigma within 20%
    assert (hi - lo) / 2 == pytest.approx(fit.stderr["y_w"], rel=0.2)


def test_y_w_at_the_wall_gets_a_profile_likelihood_error():
    """y_w = 0: V does not depend on y_w and deltaV only through a factor (like A)."""
    rng = np.random.default_rng(5)
    flagged = 0
    for _ in range(6):
        df = synthetic_profiles(**dict(PAPER, y_w=0.0), sigma_v=SIGMA_V, sigma_dv=SIGMA_DV,
                                rng=rng)
        fit = fit_two_region(df, height=16)
        if any("barely constrained" in w for w in fit.warnings):
            flagged += 1
            lo, hi = fit.y_w_interval
            assert lo == 0.0 and 0 < hi < 1.0
            assert fit.stderr["y_w"] == pytest.approx((hi - lo) / 2)
        assert fit.stderr["y_w"] < 1.0  # the Jacobian alone gives ~1e5 here
        assert fit.stderr["A"] < 0.02  # 20% of A: no blow-up through the degeneracy
        assert np.all(np.linalg.eigvalsh(fit.covariance) > -1e-12)
    assert flagged >= 1


def test_missing_error_columns_fall_back_to_estimated_noise(rng):
    df = synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng, errors=False)
    fit = fit_two_region(df, height=16)
    assert any("no standard errors for 'v'" in w for w in fit.warnings)
    assert any("no standard errors for 'dv_perp'" in w for w in fit.warnings)
    assert fit.noise_model["v"].startswith("estimated")
    assert "chi2/dof" in fit.noise_model["covariance"]
    # the estimated sigmas are the true ones within 25% (56 bins each)
    assert fit.residuals["sigma_v"][0] == pytest.approx(SIGMA_V, rel=0.25)
    assert fit.residuals["sigma_dv"][0] == pytest.approx(SIGMA_DV, rel=0.25)
    assert fit.delta == pytest.approx(4.7, rel=0.1)
    assert fit.beta == pytest.approx(1.75, rel=0.1)


def _leverage_of_v(fit, y):
    """tr H_vv of the fit's weighted five-parameter problem, from a central-difference
    Jacobian of the closed forms (bin_averaged of TwoRegion), outside the fit's code."""
    from granshear.fit import bin_averaged
    from granshear.model import TwoRegion

    sv, sd = fit.residuals["sigma_v"], fit.residuals["sigma_dv"]

    def model(th):
        f, g = bin_averaged(TwoRegion(th[0], th[1], fit.height, th[2]), y, fit.bin_width)
        return np.concatenate([th[3] * f / sv, th[4] * g / sd])

    th = np.array([fit.delta, fit.y_w, fit.beta, fit.U, fit.A])
    J = np.column_stack([(model(th + e) - model(th - e)) / (2 * e[k])
                         for k, e in enumerate(np.diag(1e-6 * np.abs(th)))])
    H = J @ np.linalg.solve(J.T @ J, J.T)
    return float(np.trace(H[: y.size, : y.size]))


@pytest.mark.parametrize("sv, sd, lev", [(0.01, 0.003, 2.52), (0.001, 0.01, 3.57),
                                         (0.03, 0.001, 2.01)])
def test_estimated_noise_is_unbiased_per_block(sv, sd, lev):
    """With both sigmas estimated, each block's standardized chi2 is n - tr H_bb (its
    bins less its leverage, E[sum r^2] for linearized least squares), and chi2 = dof.
    The leverage of v, from 2.0 to 3.5 of the 5 parameters with the noise ratio (U is
    v's, A is dv's, delta, y_w, beta go to the better-measured block), is measured here
    apart from the fit's code (seed 7: 2.52, 3.57, 2.01; 0.01 allowed).  Catches the
    half-and-half n - 2.5 of each block (off by 1.07 at sv/sd = 0.1) and n - 2 or n - 3
    (chi2 = dof +- 1); tolerance 0.02 (measured: 0.008 at most), the self-consistency
    left after the fit's 4 iterations."""
    rng = np.random.default_rng(7)
    df = synthetic_profiles(**PAPER, sigma_v=sv, sigma_dv=sd, rng=rng, errors=False)
    fit = fit_two_region(df, height=16)
    y = df["y"].to_numpy()
    n = y.size
    h_v = _leverage_of_v(fit, y)
    assert h_v == pytest.approx(lev, abs=0.01)  # measured 2.524, 3.568, 2.014
    assert float(np.sum(fit.residuals["v"] ** 2)) == pytest.approx(n - h_v, abs=0.02)
    assert float(np.sum(fit.residuals["dv"] ** 2)) == pytest.approx(n - (5 - h_v), abs=0.02)
    # the two leverages add up to 5 exactly, so the total is dof to rounding (2e-13)
    assert fit.chi2 == pytest.approx(fit.dof, abs=1e-6)


def test_parallel_fluctuation_uses_its_column(rng):
    df = synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng,
                            fluctuation="par")
    with pytest.raises(InputDataError, match="dv_perp"):
        fit_two_region(df, height=16)
    fit = fit_two_region(df, height=16, fluctuation="par")
    assert fit.fluctuation == "par"
    assert fit.beta == pytest.approx(1.75, rel=0.1)


def test_nan_bins_are_dropped_with_a_warning(rng):
    df = synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng)
    df.loc[[5, 30], "dv_perp"] = np.nan
    df.loc[12, "v"] = np.nan
    fit = fit_two_region(df, height=16)
    assert fit.residuals["y"].size == len(df) - 3
    assert any("dropped 3 bin(s) with NaN" in w for w in fit.warnings)
    assert fit.bin_width == 0.5  # the table's spacing, not that of the remaining bins


def test_negative_wall_speed(rng):
    df = _good(rng)
    ref = fit_two_region(df, height=16)
    df["v"] = -df["v"]
    fit = fit_two_region(df, height=16)
    assert fit.U == pytest.approx(-ref.U, rel=1e-9)
    assert fit.beta == pytest.approx(ref.beta, rel=1e-6)
    s = fit_scaling(df, height=16, two_region=fit)
    assert s.alpha == pytest.approx(fit_scaling(df.assign(v=-df["v"]), height=16,
                                                two_region=ref).alpha, rel=1e-9)


def test_unsorted_rows_and_extra_columns_are_fine(rng):
    df = synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng)
    ref = fit_two_region(df, height=16)
    df2 = df.sample(frac=1.0, random_state=0).assign(n=100, density=0.6)
    fit = fit_two_region(df2, height=16)
    assert fit.beta == pytest.approx(ref.beta, rel=1e-6)


# ------------------------------------------------------------------ failure modes
def _good(rng, **kw):
    return synthetic_profiles(**PAPER, sigma_v=SIGMA_V, sigma_dv=SIGMA_DV, rng=rng, **kw)


def test_too_few_bins(rng):
    df = synthetic_profiles(**PAPER, y=[0.5, 2, 4, 6, 8], rng=rng)
    with pytest.raises(InputDataError, match="too few usable bins: 5"):
        fit_two_region(df, height=16)


def test_too_few_bins_after_dropping_nan(rng):
    df = _good(rng)
    df.loc[4:, "v"] = np.nan
    with pytest.raises(InputDataError, match="too few usable bins"):
        fit_two_region(df, height=16)


def test_nan_in_y(rng):
    df = _good(rng)
    df.loc[3, "y"] = np.nan
    with pytest.raises(InputDataError, match="'y' has NaN at rows \\[3\\]"):
        fit_two_region(df, height=16)


def test_infinite_value(rng):
    df = _good(rng)
    df.loc[3, "v"] = np.inf
    with pytest.raises(InputDataError, match="'v' has infinite values"):
        fit_two_region(df, height=16)


def test_missing_column(rng):
    with pytest.raises(InputDataError, match=r"lacks column\(s\) \['v'\]"):
        fit_two_region(_good(rng).drop(columns="v"), height=16)


def test_no_decay_of_the_fluctuation(rng):
    df = _good(rng)
    df["dv_perp"] = 0.1 + 0.003 * rng.standard_normal(len(df))
    with pytest.raises(InputDataError, match="no decay"):
        fit_two_region(df, height=16)


def test_velocity_must_decrease_from_the_moving_wall(rng):
    df = _good(rng)
    df["v"] = df["v"].to_numpy()[::-1]
    with pytest.raises(InputDataError, match="'v' does not fall off"):
        fit_two_region(df, height=16)


def test_bins_outside_the_gap(rng):
    with pytest.raises(InputDataError, match="outside \\[0, height\\]"):
        fit_two_region(_good(rng), height=10)


def test_duplicate_bins(rng):
    df = _good(rng)
    df.loc[4, "y"] = df.loc[3, "y"]
    with pytest.raises(InputDataError, match="duplicate"):
        fit_two_region(df, height=16)


def test_non_positive_errors(rng):
    df = _good(rng)
    df.loc[7, "v_err"] = 0.0
    with pytest.raises(InputDataError, match="'v_err' has non-positive"):
        fit_two_region(df, height=16)


@pytest.mark.parametrize("height", [0.0, -3.0, np.nan])
def test_bad_height(rng, height):
    with pytest.raises(InvalidParameterError, match="height"):
        fit_two_region(_good(rng), height=height)


def test_bad_fluctuation_choice(rng):
    with pytest.raises(InvalidParameterError, match="fluctuation must be one of"):
        fit_two_region(_good(rng), height=16, fluctuation="radial")


def test_non_numeric_column(rng):
    df = _good(rng).astype({"v": object})
    df.loc[2, "v"] = "fast"
    with pytest.raises(InputDataError, match="'v' must be numeric"):
        prepare_profiles(df, height=16)


# ------------------------------------------------------------------ scaling fit
def test_shear_rate_of_a_quadratic_profile_and_its_covariance():
    y = np.array([0.0, 0.5, 1.5, 2.0, 3.0])
    v = 2.0 - 0.7 * y + 0.3 * y**2          # the three-point formula is exact for quadratics
    ym, g, cov = shear_rate(y, v, np.full(5, 0.1))
    np.testing.assert_allclose(ym, y[1:-1])
    np.testing.assert_allclose(g, -0.7 + 0.6 * ym, rtol=1e-12)
    h1, h2 = y[1:-1] - y[:-2], y[2:] - y[1:-1]
    coef = np.stack([-h2 / (h1 * (h1 + h2)), (h2 - h1) / (h1 * h2), h1 / (h2 * (h1 + h2))])
    np.testing.assert_allclose(np.diag(cov), 0.01 * (coef**2).sum(axis=0), rtol=1e-12)
    assert cov[0, 2] == pytest.approx(0.01 * coef[2, 0] * coef[0, 2])  # share v[2]
    assert cov[0, 1] != 0.0                                              # share v[1], v[2]


def test_shear_rate_never_spans_a_missing_bin():
    # issue 12, item 2: bin 5.5 unresolved (dropped); (v(6.5) - v(4.5))/2 was used at 5.5's
    # neighbours' stencils
    y = np.array([2.5, 3.5, 4.5, 6.5, 7.5, 8.5])
    v = np.exp(-y / 4.7)
    ym, g, cov = shear_rate(y, v, np.full(y.size, 0.01), max_gap=1.5)
    assert np.isnan(g[[1, 2]]).all() and np.isfinite(g[[0, 3]]).all()
    # truncation error h^2/(6 delta^2) = 0.0075 at h = 1
    np.testing.assert_allclose(g[[0, 3]], -v[[1, 4]] / 4.7, rtol=1e-2)
    assert np.isnan(cov[1]).all() and np.isfinite(cov[0, 0])


def test_scaling_fit_with_a_missing_interior_bin_stays_consistent(rng):
    ps = dict(PAPER)
    y = np.arange(0.5, ps["height"], 1.0)
    dv = 0.1 * two_region(ps["delta"], ps["y_w"], ps["height"], ps["beta"]).fluctuation(y)
    df = synthetic_profiles(**ps, y=y, sigma_v=dv / 30, sigma_dv=dv / 45, rng=rng)
    gap = df.assign(v=np.where(np.isclose(df.y, 5.5), np.nan, df.v))
    sc = fit_scaling(gap, height=ps["height"], two_region=fit_two_region(gap, height=16))
    # across-the-gap differences gave chi2/dof ~ 5 here (35.6 on the demo's table)
    assert sc.chi2_dof < 2.5
    assert abs(sc.beta - ps["beta"]) < 3 * sc.stderr["beta"]
    assert not sc.used[np.isin(sc.y, [4.5, 6.5])].any()
    assert any("neighbouring bin is missing" in w for w in sc.warnings)


@pytest.mark.parametrize("ps", SETS, ids=["paper", "steep", "wide"])
def test_scaling_fit_recovers_alpha(ps, rng):
    sv, sd = _sample_errors(ps)
    df = synthetic_profiles(**ps, sigma_v=sv, sigma_dv=sd, rng=rng)
    tr = fit_two_region(df, height=ps["height"])
    s = fit_scaling(df, height=ps["height"], two_region=tr)
    alpha = 1 / (2 * ps["beta"] - 1)
    assert s.success, s.message
    assert s.alpha == pytest.approx(alpha, rel=0.10)
    assert s.beta == pytest.approx(0.5 * (1 / s.alpha + 1), rel=1e-12)
    assert s.fit_range[0] >= tr.y_w  # default range: beyond y_w
    assert s.n_points >= 5
    assert abs(s.alpha - alpha) < 4 * s.stderr["alpha"]


def test_scaling_fit_coverage():
    """1-sigma coverage of the scaling alpha over 120 synthetic profiles (2 sets)."""
    hits = n = 0
    for ps in SETS[:2]:
        rng = np.random.default_rng(99)
        sv, sd = _sample_errors(ps)
        alpha = 1 / (2 * ps["beta"] - 1)
        for _ in range(60):
            df = synthetic_profiles(**ps, sigma_v=sv, sigma_dv=sd, rng=rng)
            tr = fit_two_region(df, height=ps["height"])
            s = fit_scaling(df, height=ps["height"], two_region=tr)
            hits += abs(s.alpha - alpha) <= s.stderr["alpha"]
            n += 1
    # binomial sd at n = 120 is 0.043; a residual ~0.5-sigma bias of the log at low
    # signal-to-noise lowers the rate a little
    assert 0.50 <= hits / n <= 0.82, hits / n


def test_scaling_fit_needs_errors_or_a_two_region_fit(rng):
    df = _good(rng, errors=False)
    with pytest.raises(InputDataError, match="no standard errors"):
        fit_scaling(df, height=16, y_min=2.8)
    tr = fit_two_region(df, height=16)
    s = fit_scaling(df, height=16, two_region=tr)
    assert any("estimated by the two-region fit" in w for w in s.warnings)


def test_scaling_fit_too_few_resolved_bins(rng):
    df = _good(rng)
    with pytest.raises(InputDataError, match="only .* bin\\(s\\) .* resolved"):
        fit_scaling(df, height=16, y_min=12.0)


def test_scaling_fit_json_layout(rng):
    df = _good(rng)
    tr = fit_two_region(df, height=16)
    d = fit_scaling(df, height=16, two_region=tr).as_dict()
    assert {"alpha", "beta", "stderr", "fit_range", "chi2_dof", "points"} <= set(d)
    assert set(d["stderr"]) >= {"alpha", "beta"}
    assert set(d["fit_range"]) == {"y_min", "y_max", "n_points"}


def test_profiles_from_csv_roundtrip(tmp_path, rng):
    df = _good(rng)
    p = tmp_path / "p.csv"
    df.to_csv(p, index=False)
    from granshear.fit import load_profiles

    back = load_profiles(p)
    pd.testing.assert_frame_equal(back, df, check_exact=False, rtol=1e-12)
    with pytest.raises(InputDataError, match="does not exist"):
        load_profiles(tmp_path / "nope.csv")


def test_noise_free_table_without_errors(rng):
    df = synthetic_profiles(**PAPER, sigma_v=0.0, sigma_dv=0.0, rng=rng, errors=False)
    fit = fit_two_region(df, height=16)
    for k in ("delta", "y_w", "beta"):
        assert getattr(fit, k) == pytest.approx(PAPER[k], rel=1e-4), k


def test_bin_average_matches_brute_force():
    from granshear.fit import bin_averaged

    m = two_region(4.7, 2.8, 16.0, 1.75)
    y = np.arange(0.5, 16, 1.0)
    f, g = bin_averaged(m, y, 1.0)
    fine = np.clip(y[:, None] + np.linspace(-0.5, 0.5, 20001), 0, 16)
    # midpoint-rule reference: accurate to ~1e-7 here
    np.testing.assert_allclose(f, m.velocity(fine).mean(axis=1), rtol=0, atol=1e-6)
    np.testing.assert_allclose(g, np.sqrt((m.fluctuation(fine) ** 2).mean(axis=1)), rtol=1e-6)
    f0, g0 = bin_averaged(m, y, 0.0)
    np.testing.assert_array_equal(f0, m.velocity(y))


# ------------------------------------------------------------------ invariants
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(delta=st.floats(0.5, 20), y_w=st.floats(0, 15.9), beta=st.floats(0.55, 5),
       width=st.floats(0.0, 2.0))
def test_bin_averages_are_bounded_and_monotone(delta, y_w, beta, width):
    from granshear.fit import bin_averaged

    m = two_region(delta, y_w, 16.0, beta)
    y = np.linspace(0.0, 16.0, 33)
    f, g = bin_averaged(m, y, width)
    assert np.all((f >= -1e-12) & (f <= 1 + 1e-12))
    assert np.all((g > 0) & (g <= 1 + 1e-12))
    assert np.all(np.diff(f) <= 1e-12) and np.all(np.diff(g) <= 1e-12)


@pytest.mark.parametrize("scale_v, scale_dv", [(3.0, 0.5), (0.01, 20.0)])
def test_fit_is_invariant_under_units_of_speed(rng, scale_v, scale_dv):
    df = _good(rng)
    ref = fit_two_region(df, height=16)
    df2 = df.assign(v=df.v * scale_v, v_err=df.v_err * scale_v, dv_perp=df.dv_perp * scale_dv,
                    dv_perp_err=df.dv_perp_err * scale_dv)
    fit = fit_two_region(df2, height=16)
    for k in ("delta", "y_w", "beta"):
        assert getattr(fit, k) == pytest.approx(getattr(ref, k), rel=1e-5), k
        assert fit.stderr[k] == pytest.approx(ref.stderr[k], rel=1e-3), k
    assert fit.U == pytest.approx(scale_v * ref.U, rel=1e-6)
    assert fit.A == pytest.approx(scale_dv * ref.A, rel=1e-6)


def test_glued_wall_row_is_dropped(rng):
    df = _good(rng)
    df.loc[0, ["v", "dv_perp"]] = [1.0, 0.02]  # moves with the wall, fluctuates little
    df.loc[0, ["v_err", "dv_perp_err"]] = [1e-6, 1e-6]
    fit = fit_two_region(df, height=16)
    assert fit.residuals["y"][0] == df.y[1]
    assert any("rigid (glued) layer" in w for w in fit.warnings)
    assert fit.beta == pytest.approx(1.75, rel=0.1)


def test_fit_range(rng):
    df = _good(rng)
    fit = fit_two_region(df, height=16, y_min=1.0, y_max=12.0)
    assert fit.residuals["y"].min() >= 1.0 and fit.residuals["y"].max() <= 12.0
    assert fit.y_range == (1.0, 12.0)
    assert fit.as_dict()["y_range"] == {"y_min": 1.0, "y_max": 12.0}
    assert any("fit range" in w for w in fit.warnings)
    with pytest.raises(InputDataError, match="too few usable bins"):
        fit_two_region(df, height=16, y_min=14.0)
