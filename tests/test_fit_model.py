"""Full-model fit: recovery on synthetic exact profiles, identifiability, errors, CLI."""

import json
import math

import numpy as np
import pandas as pd
import pytest

import granshear.fit_model as fm
from granshear.cli import main
from granshear.errors import InputDataError
from granshear.fit_model import fit_closure
from granshear.model import Closure, solve_cell
from granshear.model.cell import _default_order

TRUE = Closure(beta=1.75, eta1=1.0, ell=6.0)
H, U, C = 16.0, 0.5, 0.8   # C: speed unit c in "d/frame"
START = Closure(beta=1.5, ell=7.0, eta1=0.5)


def synthetic(rng, noise=1.0):
    r = solve_cell(TRUE, U, H)
    y = np.arange(0.5, H, 1.0)
    V = C * r.sample(y, "velocity")
    s = C * r.sample(y, "fluctuation")
    ve = 0.01 * C * U + 0.02 * V
    de = 0.02 * s
    return pd.DataFrame({"y": y, "v": V + noise * ve * rng.standard_normal(y.size),
                         "dv_perp": s + noise * de * rng.standard_normal(y.size),
                         "v_err": ve, "dv_perp_err": de}), r


@pytest.fixture(scope="module")
def noisy_fit():
    """The noisy synthetic cell fitted from a start away from the truth (shared: ~2 s)."""
    table, _ = synthetic(np.random.default_rng(20011307))
    return table, fit_closure(table, height=H, start=START, U_over_c=0.3)


def test_recovers_the_constrained_parameters_and_flags_the_degenerate_ones(noisy_fit):
    _, f = noisy_fit
    assert f.success and 0.3 < f.chi2_dof < 3
    # delta, ell and beta are recovered within 3 standard errors
    for k, truth in (("delta", TRUE.delta), ("ell", TRUE.ell), ("beta", TRUE.beta)):
        assert f.constrained[k]
        assert abs(f.values[k] - truth) < 3 * f.stderr[k]
    # eta1, U/c and c trade off along one direction (the exact scale invariance below):
    # the fit must say these are not constrained, with no finite error
    for k in ("eta1", "U_over_c", "c"):
        assert not f.constrained[k] and f.stderr[k] == np.inf
    w = f.weakest
    assert abs(w["eta1"]) + abs(w["U_over_c"]) + abs(w["c"]) > 0.99 * sum(map(abs, w.values()))
    assert f.singular_values[-1] < 1e-3 * f.singular_values[0]
    # the product U = (U/c) c is measured, though, and its error is finite
    u = f.extra["combinations"]["U"]
    assert f.values["U_over_c"] * f.values["c"] == pytest.approx(U * C, rel=0.05)
    assert u["value"] == pytest.approx(U * C, rel=0.05)
    assert abs(u["value"] - U * C) < 3 * u["stderr"]
    assert math.isfinite(u["stderr"]) and u["stderr"] < 0.05 * u["value"]  # 2.4 %
    # and so is eta1 with temperatures in units of m U^2 (truth 1/0.5^1.5 = 2.83; 2.89 +- 0.93)
    e = f.extra["combinations"]["eta1/(U/c)^(2(beta-1))"]
    assert abs(e["value"] - TRUE.eta1 / U ** (2 * (TRUE.beta - 1))) < 3 * e["stderr"]
    assert e["stderr"] < 0.5 * e["value"]


def test_the_degenerate_direction_is_an_exact_symmetry_and_is_reported(noisy_fit):
    """With eta0 = 1, eta1 -> k^(2 (beta - 1)) eta1 and U -> k U scale the velocity and
    fluctuation profiles by k and leave the friction alone (x -> k^2 x leaves
    psi = x^(beta-1)/(eta1 + x^(beta-1)) unchanged): measured 1e-12.  So the fit's
    unresolved direction is (2 (beta-1), 1, -1) in (ln eta1, ln U/c, ln c), exactly."""
    r0 = solve_cell(TRUE, U, H)
    y = np.linspace(0.0, H, 9)
    for k in (0.1, 3.0):
        r = solve_cell(TRUE.with_(eta1=TRUE.eta1 * k ** (2 * (TRUE.beta - 1))), k * U, H)
        # measured 2.5e-14, 9.4e-13, 1.4e-12 (the docs' 1e-12); 1e-11 allowed
        assert np.abs(r.sample(y, "velocity") / k - r0.sample(y, "velocity")).max() < 1e-11
        assert np.abs(r.sample(y, "fluctuation") / k - r0.sample(y, "fluctuation")).max() < 1e-11
        assert r.friction == pytest.approx(r0.friction, rel=1e-11)
    _, f = noisy_fit
    (d,) = f.extra["unconstrained_directions"]
    b2 = 2 * (f.values["beta"] - 1)
    assert d["eta1"] / d["U_over_c"] == pytest.approx(b2, rel=1e-3)
    assert d["c"] / d["U_over_c"] == pytest.approx(-1, rel=1e-3)
    assert max(abs(d[k]) for k in ("delta", "ell_over_delta", "beta")) < 1e-4
    assert "exact scale invariance" in f.extra["unconstrained_note"][0]
    assert f.extra["rank"] == 5 and "Richardson" in f.extra["error_method"]
    # the docs' numbers: Jacobian error 1.7e-4 (docs: 2e-4), spectrum 373 ... 2.4, then the
    # symmetry's 8e-9 (docs: 400 ... 1.4, then 1e-9)
    assert 1e-4 < f.extra["jacobian_error"] < 3e-4
    S = f.singular_values
    assert 300 < S[0] < 500 and 1.0 < S[-2] < 3.0 and S[-1] < 1e-7


def test_errors_do_not_depend_on_where_in_the_valley_the_fit_stopped(noisy_fit):
    """Session 19: starts 1e-9 apart ended at eta1 = 1.44 and 7.81 (and 82, 3e-4) with the
    same chi2 and stderr(delta) 0.175 / 0.117 (0.088, 0.085), beta 0.07 / 0.36: the
    forward-difference Jacobian's error (3e-3) swamped the unresolved direction.  Now the
    errors agree to 1e-4 (measured 1e-5), and along the valley too."""
    table, f = noisy_fit
    g = fit_closure(table, height=H, start=START, U_over_c=0.3 * (1 + 1e-9))
    ends = [h.extra["optimizer_end"]["eta1"] for h in (f, g)]
    assert abs(math.log(ends[0] / ends[1])) > 0.1  # the optimizer stopped elsewhere
    assert g.chi2_dof == pytest.approx(f.chi2_dof, rel=1e-6)
    for k in ("delta", "ell", "beta"):
        assert g.stderr[k] == pytest.approx(f.stderr[k], rel=1e-4), k  # measured 2e-6
    # and the reported point of the valley is the same: moved along the symmetry to the
    # start's U/c (the degenerate values are then reproducible, not the optimizer's)
    assert f.extra["moved_along_symmetry"] and g.extra["moved_along_symmetry"]
    for k in ("eta1", "U_over_c", "c"):
        assert g.values[k] == pytest.approx(f.values[k], rel=1e-4), k  # measured 2e-6
    assert f.values["U_over_c"] == pytest.approx(0.3, rel=1e-12)
    # translate the optimum along the exact symmetry by eta1 x e^(+-4.6) and recompute
    prob, x = f._problem, f._x
    null = np.zeros(len(x))
    b2 = 2 * (f.values["beta"] - 1)
    for name, c in (("eta1", b2), ("U_over_c", 1.0), ("c", -1.0)):
        null[prob.names.index(name)] = c
    n = _default_order(f.closure, H)
    ref = None
    for t in (-3.0, 0.0, 3.0):
        xt = x + t * null
        assert prob.resid(xt, n) == pytest.approx(prob.resid(x, n), abs=1e-7)
        lin = fm._linearized(lambda p: prob.resid(p, n), xt)
        sd = np.sqrt(np.diag(lin["cov"]))[:3]
        assert lin["rank"] == 5
        ref = sd if ref is None else ref
        np.testing.assert_allclose(sd, ref, rtol=1e-5)  # measured 1e-8


def _smooth_residuals(p, tiny=0.0):
    """Four residuals of three coordinates with a known Jacobian (``_smooth_jacobian``);
    with ``tiny`` = 0 the first four depend on ``a + b`` only: an exact null direction
    (1, -1, 0)/sqrt(2); ``tiny`` > 0 adds a fifth residual that resolves it weakly."""
    a, b, c = p
    s = a + b
    r = [np.sin(s), np.exp(0.5 * s) * c, np.cos(c) + s ** 2, np.tanh(c - s)]
    return np.array(r + ([tiny * np.sin(a - b)] if tiny else []))


def test_richardson_jacobian_and_its_error_estimate_on_a_known_function():
    """_linearized on residuals with an analytic Jacobian: the Richardson combination
    (4 J(h/2) - J(h))/3 is exact to 1e-10 (measured 6e-13; one central difference at h/2
    is off by 5.9e-7), the estimated error |J(h/2) - J(h)|/3 is that of J(h/2) within 1 %
    (measured 1e-6), so an upper bound of the extrapolated one; a singular value 1.2e-4,
    270 times the estimated error, is kept (rank 3), an exact null direction is dropped
    (rank 2) and reported as (1, -1, 0)/sqrt(2), the parameters on it flagged, and the
    covariance is the pseudo-inverse on the rest.  Catches the plain central difference,
    wrong Richardson weights, an error estimate off by 3 and a threshold above 1e3."""
    x = np.array([0.4, -0.2, 0.7])
    a, b, c = x
    s = a + b
    ds = np.array([np.cos(s), 0.5 * np.exp(0.5 * s) * c, 2 * s,
                   -(1 - np.tanh(c - s) ** 2)])
    dc = np.array([0.0, np.exp(0.5 * s), -np.sin(c), 1 - np.tanh(c - s) ** 2])
    J = np.column_stack([ds, ds, dc])
    lin = fm._linearized(_smooth_residuals, x)
    assert lin["rank"] == 2 and lin["step"] == fm._JAC_STEP
    assert np.linalg.norm(lin["J"] - J, 2) < 1e-10
    central = fm._central_jacobian(_smooth_residuals, x, fm._JAC_STEP / 2)
    assert lin["jacobian_error"] == pytest.approx(np.linalg.norm(central - J, 2), rel=1e-2)
    (null,) = lin["null"]
    np.testing.assert_allclose(np.abs(null), [2 ** -0.5, 2 ** -0.5, 0.0], atol=1e-9)
    assert lin["in_null"].tolist() == [True, True, False]
    np.testing.assert_allclose(lin["cov"], np.linalg.pinv(J.T @ J), rtol=1e-8, atol=1e-12)
    weak = fm._linearized(lambda p: _smooth_residuals(p, tiny=1e-4), x)
    assert weak["rank"] == 3 and len(weak["null"]) == 0 and not weak["in_null"].any()
    assert weak["S"][-1] == pytest.approx(np.sqrt(2) * 1e-4 * np.cos(a - b), rel=1e-6)
    assert weak["S"][-1] > 100 * weak["jacobian_error"]


def test_jacobian_retries_a_smaller_step_where_the_stencil_has_no_steady_state():
    """A stencil point without a solution (None, as the model returns it) at the full
    step: _linearized retries at h/8 and is still exact to 1e-9 there; with no step
    left it returns None (fit_closure then falls back on the optimizer's Jacobian)."""
    x = np.array([0.4, -0.2, 0.7])

    def fragile(p, reach):
        return None if np.abs(p - x).max() > reach else _smooth_residuals(p, tiny=1e-4)

    lin = fm._linearized(lambda p: fragile(p, 1e-3), x)
    assert lin["step"] == fm._JAC_STEP / 8 and lin["rank"] == 3
    ref = fm._linearized(lambda p: _smooth_residuals(p, tiny=1e-4), x)
    assert np.linalg.norm(lin["J"] - ref["J"], 2) < 1e-9
    assert fm._linearized(lambda p: fragile(p, 1e-5), x) is None


def test_measured_combinations_and_their_errors(noisy_fit):
    """U = (U/c) c and eta1/(U/c)^(2(beta-1)) do not move along the exact symmetry
    (1e-9 over eta1 x e^(+-4.6)), and their errors are the delta method on the fit's
    covariance with the gradient taken here by central differences (1e-6)."""
    _, f = noisy_fit
    prob, x, names = f._problem, f._x, f._problem.names

    def combos(p):
        v = prob.unpack(p)
        return np.array([v["U_over_c"] * v["c"],
                         v["eta1"] / v["U_over_c"] ** (2 * (v["beta"] - 1))])

    sym = np.zeros(len(x))  # (2 (beta - 1), 1, -1) in (ln eta1, ln U/c, ln c)
    for k, c in (("eta1", 2 * (f.values["beta"] - 1)), ("U_over_c", 1.0), ("c", -1.0)):
        sym[names.index(k)] = c
    for t in (-3.0, 3.0):
        np.testing.assert_allclose(combos(x + t * sym), combos(x), rtol=1e-9)
    h = 1e-6
    grad = np.column_stack([(combos(x + h * e) - combos(x - h * e)) / (2 * h)
                            for e in np.eye(len(x))])
    want = np.sqrt(np.einsum("ki,ij,kj->k", grad, f.covariance, grad))
    got = [f.extra["combinations"][k] for k in ("U", "eta1/(U/c)^(2(beta-1))")]
    for g, w, v in zip(got, want, combos(x)):
        assert g["value"] == pytest.approx(v, rel=1e-12)
        assert math.isfinite(g["stderr"]) and g["stderr"] == pytest.approx(w, rel=1e-6)


def test_constrained_parameters_have_small_errors(noisy_fit):
    """Was an xfail (the errors carried the Jacobian's noise): delta 1.3 %, ell 6.7 %,
    beta 3.7 % (8 % of beta - 1) now, wherever the fit stops."""
    _, f = noisy_fit
    for k, truth, rel in (("delta", TRUE.delta, 0.03), ("ell", TRUE.ell, 0.10),
                          ("beta", TRUE.beta, 0.06)):
        assert f.constrained[k]
        assert f.stderr[k] < rel * truth, (k, f.stderr[k])


def test_linearized_errors_agree_with_the_profile_likelihood(noisy_fit):
    """The profile likelihood (all other parameters refitted, delta chi2 = 1) is the
    reference.  At this fit (5-point grids over +-2 sigma, 2026-12-16): delta +-0.062
    against 0.061 linearized, ell -0.32/+0.37 against 0.40 (the ell profile is skewed:
    ell - delta is 1.3 d), beta -0.057/+0.085 against 0.064."""
    _, f = noisy_fit
    # measured with this +-1.5 sigma grid: delta +2.0 %, ell -17 %, beta +9.5 %
    for k, tol in (("delta", 0.05), ("ell", 0.20), ("beta", 0.15)):
        sd = f.stderr[k]
        p = f.profile(k, values=f.values[k] + sd * np.array([-1.5, 1.5]))
        lo, hi = p["interval"]
        assert lo < f.values[k] < hi
        assert p["stderr_profile"] == pytest.approx(sd, rel=tol), k
        assert np.all(p["delta_chi2"] > -1e-6)


@pytest.mark.slow
def test_coverage_of_the_linearized_errors():
    """50 noisy realizations of the synthetic cell (about 4 min): the fraction of fits whose
    1-sigma interval holds the truth is 0.683 within 3 binomial sd (0.066 each), and the
    mean squared pull is 1 within 3 sd (0.2 each), for delta, ell and beta.  The errors
    before session 20 (forward-difference Jacobian, full inverse) fail the beta check
    (pulls too small: errors up to 0.4 against a scatter of 0.07); the 100-fit study is
    benchmarks/bench_fit_model_errors.py."""
    rng = np.random.default_rng(11)
    n = 50
    pulls = {k: [] for k in ("delta", "ell", "beta")}
    for _ in range(n):
        table, _ = synthetic(rng)
        f = fit_closure(table, height=H, start=START, U_over_c=0.3)
        for k, p in pulls.items():
            p.append((f.values[k] - getattr(TRUE, k)) / f.stderr[k])
    bsd, psd = math.sqrt(0.683 * 0.317 / n), math.sqrt(2 / n)
    for k, p in pulls.items():
        p = np.asarray(p)
        assert abs(np.mean(np.abs(p) < 1) - 0.683) < 3 * bsd, (k, np.mean(np.abs(p) < 1))
        assert abs(np.mean(p**2) - 1) < 3 * psd, (k, np.mean(p**2))


def test_exact_profiles_are_recovered_exactly(rng):
    """Noise-free profiles of the exact cell (errors still stated): delta, ell and beta
    come back to 1e-4 (measured 1e-6), chi2 ~ 0.  A wrong exponent, Kapitza length or
    decay length anywhere in the model-fit chain would show here."""
    table, _ = synthetic(rng, noise=0.0)
    f = fit_closure(table, height=H, start=Closure(beta=1.5, ell=7.0, eta1=0.5), U_over_c=0.3)
    assert f.success and f.chi2_dof < 1e-10
    assert f.values["delta"] == pytest.approx(TRUE.delta, rel=1e-4)
    assert f.values["ell"] == pytest.approx(TRUE.ell, rel=1e-4)
    assert f.values["beta"] == pytest.approx(TRUE.beta, rel=1e-4)
    assert f.values["U_over_c"] * f.values["c"] == pytest.approx(U * C, rel=1e-4)


def test_measured_friction_adds_eps0(rng):
    """With the wall stress given, eps0 becomes a parameter: on exact profiles and the
    exact friction it is the truth (0.03) to 1e-4, constrained, and the fitted closure
    carries it."""
    table, r = synthetic(rng, noise=0.0)
    f = fit_closure(table, height=H, friction=(r.friction, 0.01 * r.friction),
                    start=Closure(beta=1.5, ell=7.0, eta1=0.5), U_over_c=0.3)
    assert f.values["eps0"] == pytest.approx(TRUE.eps0, rel=1e-4)
    assert f.constrained["eps0"]
    assert f.closure.eps0 == pytest.approx(f.values["eps0"])
    # and the extra parameter does not disturb the others
    assert f.values["beta"] == pytest.approx(TRUE.beta, rel=1e-4)


def test_too_few_bins_and_missing_columns():
    with pytest.raises(InputDataError, match="usable bins"):
        fit_closure(pd.DataFrame({"y": [1.0, 2.0], "v": [1.0, 0.5], "dv_perp": [0.1, 0.05]}),
                    height=16.0)
    with pytest.raises(InputDataError, match="lacks column"):
        fit_closure(pd.DataFrame({"y": [1.0]}), height=16.0)


def test_cli_writes_json_with_constraints(tmp_path, rng, capsys):
    table, _ = synthetic(rng)
    prof = tmp_path / "profiles.csv"
    table.to_csv(prof, index=False)
    out = tmp_path / "closure_fit.json"
    assert main(["fit-model", str(prof), "--height", "16", "--profile", "eta1",
                 "-o", str(out)]) == 2
    assert "--profile" in capsys.readouterr().err and not out.exists()
    assert main(["fit-model", str(prof), "--height", "16", "--profile", "eps0",
                 "-o", str(out)]) == 2  # before the fit: eps0 needs --friction
    assert "needs --friction" in capsys.readouterr().err and not out.exists()
    assert main(["fit-model", str(prof), "--height", "16", "--profile", "delta",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    data = json.loads(out.read_text())
    assert set(data["constrained"]) >= {"delta", "ell", "beta", "eta1", "U_over_c", "c"}
    assert "versions" in data
    # the degenerate parameters have no number for an error, and the output says why
    assert data["stderr"]["eta1"] is None and data["stderr"]["delta"] > 0
    assert "exact scale invariance" in data["unconstrained_note"][0]
    assert "Richardson" in data["error_method"] and data["rank"] == 5
    assert data["combinations"]["U"]["stderr"] > 0
    lo, hi = data["profile"]["delta"]["interval"]
    assert lo < data["values"]["delta"] < hi
    assert "unconstrained direction" in err and "profile likelihood [" in err
    assert main(["fit-model", str(prof), "--height", "16", "-o", str(out)]) == 2
