"""compare_theories: fits with known truth, leave-one-out, ranking, failing theories."""

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import least_squares

from granshear.compare import _leave_one_out, _Problem, _spec_for, compare_theories, fit_theory
from granshear.errors import InvalidParameterError
from granshear.fit import prepare_profiles
from granshear.io import to_jsonable
from granshear.theories import Bocquet, Theory, TheoryResult, check_cell

H = 12.0


class Decay(Theory):
    """Test theory: V/U = sinh((H-y)/l)/sinh(H/l), l = length U^(1/4); dv = U exp(-y/2l)."""

    name = "decay"
    parameters = ("length",)
    predicts = frozenset({"velocity", "fluctuation"})

    def __init__(self, length=2.0):
        if not length > 0:
            raise InvalidParameterError(f"length must be > 0, got {length!r}")
        self.length = float(length)

    def solve_cell(self, U, height, *, inner_radius=None, body_force=0.0, n=None):
        U, height, inner_radius, body_force = check_cell(U, height, inner_radius, body_force)
        y = np.linspace(0, height, 401)
        ell = self.length * U**0.25
        v = np.sinh((height - y) / ell) / np.sinh(height / ell)
        return TheoryResult(self.name, 0, "closed form", U, height, inner_radius, body_force,
                            y=y, velocity=v, friction=0.3, stress_ratio=np.full(y.size, 0.3),
                            shear_rate=-np.gradient(v * U, y),
                            fluctuation=U * np.exp(-y / (2 * ell)), params=self.params())


class Linear(Theory):
    """Test theory: a linear profile whatever U (no fluctuation)."""

    name = "linear"
    parameters = ()

    def solve_cell(self, U, height, *, inner_radius=None, body_force=0.0, n=None):
        U, height, inner_radius, body_force = check_cell(U, height, inner_radius, body_force)
        y = np.linspace(0, height, 11)
        return TheoryResult(self.name, 0, "closed form", U, height, y=y, velocity=1 - y / height,
                            friction=0.3, stress_ratio=np.full(y.size, 0.3),
                            shear_rate=np.full(y.size, U / height))


class NoState(Theory):
    name = "nostate"
    parameters = ()

    def solve_cell(self, U, height, *, inner_radius=None, body_force=0.0, n=None):
        return TheoryResult(self.name, 1, "no steady flow at this wall speed", U, height)


def _table(rng, U=0.5, length=2.0, Vw=0.8, A=0.1, sv=0.004, sd=0.001, err_scale=1.0):
    r = Decay(length).solve_cell(U, H)
    y = np.arange(0.5, H, 1.0)
    # bin averages over 1 d (dense midpoint rule), as the fit averages the theory
    yy = y[:, None] + np.linspace(-0.5, 0.5, 201)[None, :]
    f = np.interp(yy, r.y, r.velocity).mean(1)
    g = np.sqrt((np.interp(yy, r.y, r.fluctuation) ** 2).mean(1))
    return pd.DataFrame({"y": y, "v": Vw * f + sv * rng.standard_normal(y.size),
                         "dv_perp": A * g + sd * rng.standard_normal(y.size),
                         "v_err": sv / err_scale, "dv_perp_err": sd / err_scale})


def test_recovers_truth_with_honest_errors(rng):
    t = _table(rng)
    res = compare_theories(t, H, theories=[Decay()], loo=False)
    f = res.fits["decay"]
    assert f.status == 0, f.message
    assert f.free == ["U"] and f.observables == ("velocity",)
    assert abs(f.values["U"] - 0.5) < 3 * f.stderr["U"]
    assert abs(f.values["V_w"] - 0.8) < 3 * f.stderr["V_w"]
    assert f.p_value > 1e-3 and not f.birge
    assert f.constrained == {"U": True, "V_w": True}
    assert f.n_params == 2 and f.dof == t.shape[0] - 2
    assert f.aic == pytest.approx(f.chi2 + 4)
    assert f.bic == pytest.approx(f.chi2 + 2 * math.log(t.shape[0]))
    j = res.fluctuation_fits["decay"]
    assert j.observables == ("velocity", "fluctuation") and j.n_data == 2 * t.shape[0]
    assert abs(j.values["A"] - 0.1) < 3 * j.stderr["A"]
    assert abs(j.values["U"] - 0.5) < 3 * j.stderr["U"]


def test_free_parameter_override_and_degeneracy(rng):
    # l = length U^(1/4): U and length are exactly degenerate in V/U
    t = _table(rng)
    f = fit_theory(Decay(), prepare_profiles(t, height=H), height=H, free=("length",),
                   loo=False)
    assert f.free == ["U", "length"]
    assert not f.constrained["U"] and not f.constrained["length"]
    # not determined: inf (JSON null), not a finite 1e6-scale number, and named
    assert math.isinf(f.stderr["U"]) and math.isinf(f.stderr["length"])
    assert math.isfinite(f.stderr["V_w"])
    assert any("U, length not determined" in w for w in f.warnings), f.warnings
    with pytest.raises(InvalidParameterError, match="width"):
        fit_theory(Decay(), prepare_profiles(t, height=H), height=H, free=("width",))


def test_leave_one_out_matches_explicit_refits(rng):
    t = _table(rng)
    prof = prepare_profiles(t, height=H)
    spec = _spec_for(Decay(), None, False)
    prob = _Problem(Decay(), spec, prof, H, None, 1.0, prof.v_err, prof.dv_err, False)
    lo, hi = np.log([spec.free[0].lower]), np.log([spec.free[0].upper])
    sol = least_squares(prob.projected, np.log([0.4]), bounds=(lo, hi), x_scale="jac",
                        ftol=1e-12, xtol=1e-12, gtol=1e-12)
    loo_v, _, failed = _leave_one_out(prob, sol.x, lo, hi, iters=8, tol=1e-10)
    assert failed == 0 and len(loo_v) == prof.n
    for i in (0, 5, prof.n - 1):
        prob.mask[:] = True
        prob.mask[i] = False
        s_i = least_squares(prob.projected, sol.x, bounds=(lo, hi), x_scale="jac",
                            ftol=1e-12, xtol=1e-12, gtol=1e-12)
        exact = prob.predict(s_i.x, i)[0]
        # the chord refit keeps the Jacobian of the full fit: agrees to 0.01 sigma
        assert loo_v[i] == pytest.approx(exact, abs=1e-2)
    prob.mask[:] = True
    # a correct theory predicts left-out bins about as well as their errors
    assert 0.5 < np.sqrt(np.mean(np.square(loo_v))) < 2.0


def test_ranking_wrong_theory_loses_and_failures_are_entries(rng):
    t = _table(rng)
    res = compare_theories(t, H, theories=[Decay(), Linear(), NoState(), "no_such_theory"])
    assert res.winner == "decay"
    ranks = {r["theory"]: r for r in res.ranking}
    assert set(ranks) == {"decay", "linear"}
    assert ranks["linear"]["delta_aic"] > 100
    assert ranks["decay"]["akaike_weight"] > 0.99
    assert ranks["linear"]["loo_rms"] > 5 * ranks["decay"]["loo_rms"]
    assert res.fits["nostate"].status == 2 and "no steady state" in res.fits["nostate"].message
    assert res.fits["no_such_theory"].status == 4
    assert "linear" not in res.fluctuation_fits  # it predicts no fluctuation
    assert "decay describes the velocity best" in res.summary()
    doc = json.loads(json.dumps(to_jsonable(res.to_dict())))
    assert doc["winner"] == "decay" and doc["fits"]["nostate"]["success"] is False


def test_birge_scaling_when_errors_are_too_small(rng):
    t = _table(rng, err_scale=3.0)
    f = compare_theories(t, H, theories=[Decay()], loo=False, fluctuations=False).fits["decay"]
    assert f.birge and f.chi2_dof > 4
    assert f.stderr["U"] == pytest.approx(f.stderr_unscaled["U"] * math.sqrt(f.chi2_dof),
                                          rel=1e-9)
    assert any("p < 0.05" in w for w in f.warnings)


def test_bad_arguments_raise():
    t = pd.DataFrame({"y": [1.0], "v": [1.0], "dv_perp": [1.0]})
    with pytest.raises(InvalidParameterError, match="height"):
        compare_theories(t, -1.0)
    with pytest.raises(InvalidParameterError, match="theories"):
        compare_theories(_table(np.random.default_rng(1)), H, theories=[])


def test_bocquet_recovers_its_own_profiles(rng):
    # profiles of the paper's model at U/c = 0.3, delta = 4.0 d (ell/delta as the closure's)
    from granshear.compare import _bocquet_apply

    b = Bocquet()
    cl = b.closure
    # the truth is built from the paper's definition delta = (2 lambda0/(eps0 rho0 d^3))^1/2
    # with ell/delta kept, not by the fit's own mapping (_bocquet_apply), so a wrong
    # mapping of the fitted delta onto lambda0 cannot cancel out
    truth = Bocquet(cl, lambda0=4.0**2 * cl.eps0 * cl.rho0d3 / 2, ell=cl.ell * 4.0 / cl.delta)
    assert truth.closure.delta == pytest.approx(4.0, rel=1e-12)
    assert _bocquet_apply(b, {"delta": 4.0}) == truth
    U = 0.3 * b.speed_unit
    r = truth.solve_cell(U, 14.0)
    y = np.arange(1.0, 14.0, 1.0)
    sv, sd = 2e-3, 1e-3
    t = pd.DataFrame({"y": y, "v": r.sample(y)["velocity"] + sv * rng.standard_normal(y.size),
                      "dv_perp": 0.5 * r.sample(y)["fluctuation"] + sd * rng.standard_normal(
                          y.size), "v_err": sv, "dv_perp_err": sd})
    res = compare_theories(t, 14.0, theories=["bocquet"], bin_width=0, loo=False)
    j = res.fluctuation_fits["bocquet"]
    assert j.status == 0, j.message
    assert abs(j.values["delta"] - 4.0) < 3 * j.stderr["delta"] + 0.02
    assert abs(j.values["beta"] - 1.75) < 3 * j.stderr["beta"] + 0.02
    assert j.chi2_dof < 3
    # the fitted theory is the closure with that delta and the closure's ell/delta
    fitted = Bocquet(**j.theory_params).closure
    assert fitted.delta == pytest.approx(j.values["delta"], rel=1e-9)
    assert fitted.ell / fitted.delta == pytest.approx(cl.ell / cl.delta, rel=1e-9)


class FluidityNGF(Theory):
    """Test theory named like NGF: velocity only, the fluidity in its diagnostics."""

    name = "ngf"
    parameters = ("A",)

    def __init__(self, A=2.0, expose=True):
        self.A, self.expose = float(A), expose

    def params(self):
        return {"A": self.A}

    def replace(self, **changes):
        return FluidityNGF(changes.get("A", self.A), self.expose)

    def solve_cell(self, U, height, *, inner_radius=None, body_force=0.0, n=None):
        r = Decay(self.A).solve_cell(U, height)
        diag = {"fluidity": r.fluctuation / U} if self.expose else {}
        return TheoryResult(self.name, 0, "closed form", U, height, y=r.y, velocity=r.velocity,
                            friction=0.3, stress_ratio=r.stress_ratio, shear_rate=r.shear_rate,
                            diagnostics=diag)


def test_fluidity_is_the_ngf_fluctuation_observable(rng):
    t = _table(rng)
    res = compare_theories(t, H, theories=[FluidityNGF(2.0)], loo=False)
    j = res.fluctuation_fits["ngf"]
    assert "Zhang & Kamrin" in j.fluctuation_observable
    assert j.status in (0, 1) and j.observables == ("velocity", "fluctuation")
    assert j.p_value > 1e-3  # the fluidity here has the shape of the data's fluctuation
    # without the fluidity there is no joint fit, and no error either
    res = compare_theories(t, H, theories=[FluidityNGF(2.0, expose=False)], loo=False)
    assert res.fluctuation_fits == {} and res.fits["ngf"].success


def test_ranking_weights_are_akaike_weights():
    """delta AIC from the best, delta BIC from the lowest BIC, weights exp(-dAIC/2)
    normalised (Burnham & Anderson); failed fits are not ranked.  The other ranking test
    has dAIC > 100, where any decreasing weight gives 1 and 0."""
    from granshear.compare import TheoryFit, _rank

    fits = {"a": TheoryFit("a", 0, "", aic=14.0, bic=20.0, chi2_dof=1.2, loo_rms=1.1),
            "b": TheoryFit("b", 1, "", aic=10.0, bic=19.0, chi2_dof=1.0, loo_rms=1.0),
            "c": TheoryFit("c", 0, "", aic=11.0, bic=17.0, chi2_dof=1.1, loo_rms=1.0),
            "x": TheoryFit("x", 3, "did not converge", aic=1.0, bic=1.0)}
    ranks = _rank(fits)
    assert [r["theory"] for r in ranks] == ["b", "c", "a"]
    np.testing.assert_allclose([r["delta_aic"] for r in ranks], [0.0, 1.0, 4.0], rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose([r["delta_bic"] for r in ranks], [2.0, 0.0, 3.0], rtol=0,
                               atol=1e-15)
    w = np.exp(-0.5 * np.array([0.0, 1.0, 4.0]))
    np.testing.assert_allclose([r["akaike_weight"] for r in ranks], w / w.sum(), rtol=1e-14)


def test_uneven_errors_weigh_the_fit_as_scipy_curve_fit(rng):
    """Errors that vary 10x across the gap: values and standard errors of U and V_w are
    those of an independent weighted least-squares fit of the same model (scipy
    curve_fit, absolute_sigma) to 1e-5 and 1e-3 (finite-difference Jacobians).  With
    uniform errors (the other tests) the weights of the linear scale V_w cancel."""
    from scipy.optimize import curve_fit

    y = np.arange(0.5, H, 1.0)
    sv = 0.002 * np.geomspace(1.0, 10.0, y.size)
    truth = Decay().solve_cell(0.5, H)
    v = 0.8 * np.interp(y, truth.y, truth.velocity) + sv * rng.standard_normal(y.size)
    t = pd.DataFrame({"y": y, "v": v, "dv_perp": 0.1 * np.exp(-y / 4), "v_err": sv,
                      "dv_perp_err": 0.01})
    f = compare_theories(t, H, theories=[Decay()], bin_width=0, loo=False,
                         fluctuations=False).fits["decay"]
    assert f.status == 0 and not f.birge, (f.message, f.chi2_dof)

    def model(yy, U, Vw):
        r = Decay().solve_cell(U, H)
        return Vw * np.interp(yy, r.y, r.velocity)

    p, cov = curve_fit(model, y, v, p0=[0.4, 0.7], sigma=sv, absolute_sigma=True,
                       bounds=([1e-4, -np.inf], [30.0, np.inf]), diff_step=1e-7,
                       xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert f.values["U"] == pytest.approx(p[0], rel=1e-5)
    assert f.values["V_w"] == pytest.approx(p[1], rel=1e-5)
    assert f.stderr["U"] == pytest.approx(math.sqrt(cov[0, 0]), rel=1e-3)
    assert f.stderr["V_w"] == pytest.approx(math.sqrt(cov[1, 1]), rel=1e-3)
    chi2 = float(np.sum(((model(y, *p) - v) / sv) ** 2))
    assert f.chi2 == pytest.approx(chi2, rel=1e-6)


class Steep(Theory):
    """Test theory on a fine grid: V/U = exp(-y/0.7), fluctuation U exp(-y/0.5)."""

    name = "steep"
    parameters = ()
    predicts = frozenset({"velocity", "fluctuation"})

    def solve_cell(self, U, height, *, inner_radius=None, body_force=0.0, n=None):
        U, height, inner_radius, body_force = check_cell(U, height, inner_radius, body_force)
        y = np.linspace(0, height, 20001)
        return TheoryResult(self.name, 0, "closed form", U, height, y=y,
                            velocity=np.exp(-y / 0.7), friction=0.3,
                            stress_ratio=np.full(y.size, 0.3), shear_rate=U / 0.7 * np.exp(
                                -y / 0.7), fluctuation=U * np.exp(-y / 0.5))


def test_bins_average_the_velocity_and_take_the_rms_of_the_fluctuation():
    """The module docstring: the velocity is averaged over each bin, the fluctuation is the
    RMS over it (a variance of the grains of the bin), exactly in closed form here: bin
    [a, b] of exp(-y/l) averages to l (e^-a/l - e^-b/l)/(b - a).  The bins next to the wall
    differ by 8.7 % (velocity, centre vs average) and 15 % (RMS vs mean), far above the
    1e-6 and 1e-4 asked (4-point Gauss-Legendre: its error bound for e^(-4y) over 1 d is
    4e-5 relative)."""
    y = np.arange(0.5, 6.0, 1.0)
    t = pd.DataFrame({"y": y, "v": np.exp(-y / 0.7), "dv_perp": np.exp(-y / 0.5),
                      "v_err": 0.01, "dv_perp_err": 0.01})
    prof = prepare_profiles(t, height=6.0)
    spec = _spec_for(Steep(), None, True)
    prob = _Problem(Steep(), spec, prof, 6.0, None, 1.0, prof.v_err, prof.dv_err, True)
    f, g, _ = prob.shapes(np.log([0.3]))
    a, b = y - 0.5, y + 0.5

    def mean_exp(ell):
        return ell * (np.exp(-a / ell) - np.exp(-b / ell)) / (b - a)

    np.testing.assert_allclose(f, mean_exp(0.7), rtol=1e-6)
    np.testing.assert_allclose(g, 0.3 * np.sqrt(mean_exp(0.25)), rtol=1e-4)
    assert abs(f[0] / np.exp(-0.5 / 0.7) - 1) > 0.08
    assert abs(g[0] / (0.3 * mean_exp(0.5)[0]) - 1) > 0.14


@pytest.mark.parametrize("name, n_fine", [("ekt", 96), ("bocquet", 96), ("ngf", 64),
                                           ("mu_i", 801)])
def test_sampled_profiles_are_as_accurate_as_the_solution(name, n_fine):
    """What compare fits is ``r.sample(nodes)``: it must carry the solver's accuracy
    (friction converged to ~1e-10 here), not the interpolation's; 2e-4 U asked.

    Straight lines between the nodes were off by 3.0e-3 U (EKT, 33 nodes up to 0.78 d
    apart), 6.0e-4 (bocquet), 6.3e-4 (ngf), 6.3e-3 (mu_i, 201 points) at R = 6.67,
    H = 16, U = 0.3; on noise-free EKT profiles compare then fitted U = 0.59, e = 0.927
    (truth 0.3, 0.9).  Each piece's barycentric interpolant (mu_i: its quadrature at
    any y) measures 5e-11 (EKT), 1e-13 (bocquet, ngf), 0 (mu_i: 801 points are on its
    fine grid, where both are the quadrature)."""
    from granshear.theories import THEORIES

    th = THEORIES[name]()
    U = 0.3 * getattr(th, "speed_unit", 1.0)
    coarse = th.solve_cell(U, 16.0, inner_radius=6.67)
    fine = th.solve_cell(U, 16.0, inner_radius=6.67, n=n_fine)
    assert coarse.success and fine.success
    y = np.linspace(0.0, 16.0, 801)
    err = np.abs(coarse.sample(y)["velocity"] - fine.sample(y)["velocity"]).max()
    assert err < 2e-4, err
    linear = np.abs(np.interp(y, coarse.y, coarse.velocity) - fine.sample(y)["velocity"]).max()
    assert linear > 5e-4  # the case is one where straight lines would fail the test


def test_noise_free_ekt_profiles_give_back_their_parameters():
    """EKT's U and e trade off along a nearly degenerate direction: with straight lines
    between its 33 nodes the fit of point values (order 96, 1 % errors) went to
    U = 0.012, e = 0.37 (chi2 5.6 for 27 dof); sampled spectrally it returns the truth."""
    from granshear.theories import EKT

    R, H = 6.67, 16.0
    r = EKT(restitution=0.9).solve_cell(0.3, H, inner_radius=R, n=96)
    y = (np.arange(30) + 0.5) * H / 30
    v = r.sample(y)["velocity"]
    t = pd.DataFrame({"y": y, "v": v, "dv_perp": np.exp(-y / 4), "v_err": 0.01 * v})
    res = compare_theories(t, H, R, ("ekt",), fluctuations=False, loo=False, bin_width=0.0)
    fit = res.fits["ekt"]
    assert fit.values["U"] == pytest.approx(0.3, rel=1e-3)
    assert fit.values["restitution"] == pytest.approx(0.9, rel=1e-4)
    assert fit.chi2 < 1e-6
