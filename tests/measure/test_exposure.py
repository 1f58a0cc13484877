"""The camera's exposure: steps between exposure-averaged positions (granshear.measure.exposure)."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import quad

from granshear.errors import ConvergenceError, InputDataError, InvalidParameterError
from granshear.measure.exposure import (
    blurred_msd,
    correct_profiles_for_exposure,
    exposure_profiles,
    invert_blurred_msd,
    msd_model,
)
from granshear.measure.profiles import compute_profiles

D, R = 10.0, 200.0  # px


def _ou_msd(T, tau):
    """Displacement variance of an Ornstein-Uhlenbeck velocity, <v(0) v(t)> = T e^(-t/tau)."""
    return lambda t: 2 * T * tau * tau * (np.abs(t) / tau - 1 + np.exp(-np.abs(t) / tau))


# ----------------------------------------------------------------- the forward map, exactly

@pytest.mark.parametrize("te", [0.0, 1e-7])
def test_no_exposure_changes_nothing(te):
    m = _ou_msd(0.3, 0.2)
    lags = np.array([0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(blurred_msd(m, lags, te), m(lags), rtol=1e-6)
    inv = invert_blurred_msd([1, 2, 3], m(np.array([1.0, 2, 3])), te)
    np.testing.assert_allclose(inv.factor, 1.0, atol=1e-6)


@pytest.mark.parametrize("te", [0.2, 0.5, 1.0])
def test_ballistic_steps_are_unchanged(te):
    # m = v^2 t^2: the average of a straight line is the line's point, at any lag
    lags = np.array([0.3, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(blurred_msd(lambda t: 0.7 * t * t, lags, te), 0.7 * lags**2,
                               rtol=1e-12)


@pytest.mark.parametrize("te", [0.2, 0.5, 1.0])
def test_diffusive_steps_shorten_by_a_third_of_the_exposure(te):
    lags = np.array([1.0, 2.0, 3.0])  # >= te
    np.testing.assert_allclose(blurred_msd(lambda t: 2 * 0.4 * t, lags, te),
                               2 * 0.4 * (lags - te / 3), rtol=1e-12)


@pytest.mark.parametrize("delta,te", [(0.3, 0.7), (1.0, 0.5), (2.0, 1.0)])
def test_forward_map_against_adaptive_quadrature(delta, te):
    m = _ou_msd(1.0, 0.25)
    ref = quad(lambda u: (1 - abs(u) / te) / te * (m(delta + u) - m(u)), -te, te,
               points=[0.0, -delta], limit=200, epsabs=1e-13)[0]
    assert blurred_msd(m, delta, te) == pytest.approx(ref, rel=1e-9)


# ----------------------------------------------------------------- the inversion

@pytest.mark.parametrize("model", ["exponential", "power"])
@pytest.mark.parametrize("m", [lambda t: 2.0 * t, lambda t: 3.0 * t * t],
                         ids=["diffusive", "ballistic"])
def test_inversion_exact_where_the_model_is(model, m):
    lags = np.array([1.0, 2.0, 3.0])
    inv = invert_blurred_msd(lags, blurred_msd(m, lags, 0.6), 0.6, model=model)
    assert inv.success
    np.testing.assert_allclose(inv.msd, m(lags), rtol=1e-8)


def test_power_model_exact_on_a_power_law():
    lags = np.array([1.0, 2.0, 3.0])

    def m(t):
        return 0.5 * np.abs(t) ** 1.4

    inv = invert_blurred_msd(lags, blurred_msd(m, lags, 0.8), 0.8, model="power")
    np.testing.assert_allclose(inv.msd, m(lags), rtol=1e-8)
    assert inv.model_info["exponent"] == pytest.approx(1.4, rel=1e-6)


@pytest.mark.parametrize("tau", [0.1, 0.25, 0.5, 1.0])
def test_exponential_model_recovers_an_ou_velocity(tau):
    # between the lags the model is a power law, not the OU curve: within 1 % in variance
    # at lags 1 and 2 (measured 0.3-0.9 % and 0.2-0.6 %), while the blur takes 3-11 % off
    m = _ou_msd(1.0, tau)
    lags = np.array([1.0, 2.0, 3.0])
    M = blurred_msd(m, lags, 0.5)
    inv = invert_blurred_msd(lags, M, 0.5)
    np.testing.assert_allclose(inv.msd[:2], m(lags[:2]), rtol=0.01)
    assert M[0] / m(1.0) < 0.97
    assert inv.model_info["tau_over_t1"] == pytest.approx(tau, rel=0.2)


def test_power_model_corrects_more_than_the_exponential():
    lags = np.array([1.0, 2.0, 3.0])
    M = blurred_msd(_ou_msd(1.0, 0.25), lags, 0.5)
    e = invert_blurred_msd(lags, M, 0.5).msd[0]
    p = invert_blurred_msd(lags, M, 0.5, model="power").msd[0]
    assert p > e * 1.02


# ----------------------------------------------------------------- synthetic trajectories

def _averaged_ou_tracks(rng, *, n=700, frames=220, T=0.01, tau=0.3, te=0.6, sub=20):
    """Grains circling the cell with OU velocities (d/frame); returns the instantaneous
    positions at each frame and the positions averaged over ``te`` about it (trapezoid
    over the fine path, ``te/2`` a multiple of the fine step)."""
    h = 1.0 / sub
    half = round(te / 2 / h)
    assert abs(half * h - te / 2) < 1e-12
    y0 = rng.uniform(1.0, 5.0, n)
    th0 = rng.uniform(0, 2 * np.pi, n)
    a = math.exp(-h / tau)
    s = math.sqrt(T * (1 - a * a))
    v = rng.standard_normal((2, n)) * math.sqrt(T)
    pos = np.zeros((2, n))
    inst = np.zeros((frames, 2, n))
    avg = np.zeros((frames, 2, n))

    def xy(t, p):
        r = R + y0 * D + p[1] * D
        th = th0 + 0.05 * t * D / R + p[0] * D / r
        return np.stack([r * np.cos(th), r * np.sin(th)])

    for j in range(-half, frames * sub + half + 1):
        t = j * h
        f, off = divmod(j, sub)
        if off > sub // 2:
            f, off = f + 1, off - sub
        if 0 <= f < frames and abs(off) <= half:
            p = xy(t, pos)
            avg[f] += p * ((0.5 if abs(off) == half else 1.0) / (2 * half))
            if off == 0:
                inst[f] = p
        vn = a * v + s * rng.standard_normal((2, n))
        pos += 0.5 * h * (v + vn)
        v = vn

    def table(P):
        return pd.DataFrame({"frame": np.repeat(np.arange(frames), n),
                             "particle": np.tile(np.arange(n), frames),
                             "x": P[:, 0].ravel(), "y": P[:, 1].ravel()})

    return table(inst), table(avg)


def test_box_averaged_trajectories_corrected_to_the_truth(rng):
    te = 0.6
    inst, avg = _averaged_ou_tracks(rng, te=te)
    opts = {"center": (0.0, 0.0), "inner_radius": R, "grain_diameter": D,
            "static_error": 0.0, "y_max": 6.0, "n_boot": 40, "rng": 1}
    truth = compute_profiles(inst, **opts).table.set_index("y")
    _, corr = exposure_profiles(avg, exposure=te, **opts)
    corr = corr.set_index("y")
    mid = [y for y in corr.index if 1.5 < y < 5.0]
    assert len(mid) >= 3
    for c in ("perp", "par"):
        t = truth.loc[mid, f"dv_{c}"].to_numpy()
        blurred = corr.loc[mid, f"dv_{c}_s1"].to_numpy()
        fixed = corr.loc[mid, f"dv_{c}_s1_exp"].to_numpy()
        # the exposure takes 4.7-4.9 % off (the same grains: the ratio is hardly noisy)
        assert np.all(blurred / t - 1 < -0.04)
        # corrected within 1 % (measured +0.2 to +0.5 % over three seeds: the model's
        # power law between the lags, as in the exact OU test), and within its errors
        np.testing.assert_allclose(fixed / t, 1.0, atol=0.01)
        err = corr.loc[mid, f"dv_{c}_s1_exp_err"].to_numpy()
        assert np.all(np.abs(fixed - t) < 3 * err + 0.01 * t)
        assert np.all(corr.loc[mid, f"dv_{c}_s1_exp_sys"] > 0)


# ----------------------------------------------------------------- bad input

@pytest.mark.parametrize("te", [-0.1, 1.5, math.nan, "x"])
def test_exposure_outside_a_frame_is_refused(te):
    with pytest.raises(InvalidParameterError, match="exposure must be between 0 and 1") as e:
        correct_profiles_for_exposure({1: None, 2: None}, exposure=te)
    assert "\n" not in str(e.value)


def test_strides_must_start_at_one():
    with pytest.raises(InvalidParameterError, match="strides 1, 2, ..., K"):
        correct_profiles_for_exposure({2: None, 4: None}, exposure=0.5)


def test_msd_model_refuses_bad_lags():
    with pytest.raises(InvalidParameterError, match="lags"):
        msd_model([2.0, 1.0], [1.0, 2.0])
    with pytest.raises(InvalidParameterError, match="model"):
        msd_model([1.0, 2.0], [1.0, 2.0], model="spline")


# ----------------------------------------------------------------- the CLI

@pytest.fixture(scope="module")
def averaged_csv(tmp_path_factory):
    _, avg = _averaged_ou_tracks(np.random.default_rng(3), n=300, frames=120)
    d = tmp_path_factory.mktemp("exposure")
    avg.to_csv(d / "avg.csv", index=False)
    return d / "avg.csv"


GEO = ["--center", "0", "0", "--inner-radius", str(R), "--grain-diameter", str(D),
       "--static-error", "0", "--y-max", "6", "--n-boot", "20"]


def test_cli_exposure_corrects_and_keeps_the_measured(tmp_path, capsys, averaged_csv):
    from granshear.cli import main

    out = tmp_path / "p.csv"
    assert main(["profiles", str(averaged_csv), *GEO, "--exposure", "0.6", "-o",
                 str(out)]) == 0
    tab = pd.read_csv(out)
    mid = tab[(tab.y > 1.5) & (tab.y < 5)]
    # the measured values are kept, the corrected ones 3-7 % larger (factor of the OU)
    ratio = mid["dv_perp"] / mid["dv_perp_blurred"]
    assert np.all((ratio > 1.03) & (ratio < 1.08))
    import json

    assert "nothing to resume" not in capsys.readouterr().err
    meta = json.loads(out.with_name("p.csv.meta.json").read_text())
    assert meta["parameters"]["exposure_frames"] == 0.6
    assert meta["diagnostics"]["exposure"]["model"] == "exponential"
    # seconds with the frame rate: the same numbers
    out2 = tmp_path / "q.csv"
    assert main(["profiles", str(averaged_csv), *GEO, "--exposure-time", "0.03", "--fps",
                 "20", "--resume", "-o", str(out2)]) == 0
    # --resume has nothing to resume where the table is read whole, and says so
    assert "--exposure reads the tracks whole" in capsys.readouterr().err
    t2 = pd.read_csv(out2)
    np.testing.assert_allclose(t2["dv_perp"] / t2["dv_perp_blurred"],
                               tab["dv_perp"] / tab["dv_perp_blurred"], rtol=1e-9)


@pytest.mark.parametrize("extra,needle", [
    (["--exposure", "1.5"], "--exposure must be between 0 and 1"),
    (["--exposure", "-0.2"], "--exposure must be between 0 and 1"),
    (["--exposure-time", "0.1", "--fps", "20"], "--exposure-time 0.1 s x --fps 20"),
    (["--exposure-time", "0.01"], "needs the frame rate"),
    (["--exposure", "0.5", "--exposure-time", "0.01"], "not both"),
])
def test_cli_bad_exposure_is_one_line(tmp_path, capsys, averaged_csv, extra, needle):
    from granshear.cli import main

    out = tmp_path / "p.csv"
    assert main(["profiles", str(averaged_csv), *GEO, *extra, "-o", str(out)]) != 0
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_exposure_profiles_keep_the_callers_units(rng):
    _, avg = _averaged_ou_tracks(rng, n=200, frames=60)
    opts = {"center": (0.0, 0.0), "inner_radius": R, "grain_diameter": D,
            "static_error": 0.0, "y_max": 6.0, "n_boot": 20, "rng": 1}
    res, corr = exposure_profiles(avg, exposure=0.5, min_n=10, **opts)
    assert res[1].metadata["units"]["v"] == "d/frame"
    res20, corr20 = exposure_profiles(avg, exposure=0.5, fps=20.0, min_n=10, **opts)
    assert res20[1].metadata["units"]["v"] == "d/s"
    # the correction factor does not depend on the unit of time
    np.testing.assert_allclose(corr20["factor_perp_s1"], corr["factor_perp_s1"], rtol=1e-9)
    np.testing.assert_allclose(corr20["dv_perp_s1_exp"], 20 * corr["dv_perp_s1_exp"],
                               rtol=1e-9)


# ----------------------------------------------------------------- review 23: what no test held

def _fake_results(dv, err, n=500):
    """``{stride: result}`` with one bin at y = 1 (dv per stride for both components)."""
    from types import SimpleNamespace

    return {k: SimpleNamespace(table=pd.DataFrame(
        {"y": [1.0], "n": [n], "dv_par": [d], "dv_perp": [d], "dv_par_err": [e],
         "dv_perp_err": [e]})) for k, (d, e) in enumerate(zip(dv, err), start=1)}


def test_corrected_error_is_the_spread_of_the_corrected_value(rng):
    """The propagated ``_exp_err`` against a Monte-Carlo of the inputs: each stride's
    dv drawn independently within its error (as the propagation assumes) and corrected;
    the spread of the corrected stride-1 value matches within 15 % (300 draws: 4 %
    statistical; the inputs' 1-2 % errors keep the map linear)."""
    from granshear.measure.exposure import _corrected

    m = _ou_msd(1.0, 0.25)
    ks = np.array([1.0, 2.0, 3.0])
    dv = np.sqrt(blurred_msd(m, ks, 0.5)) / ks
    err = dv * np.array([0.01, 0.015, 0.02])
    got = correct_profiles_for_exposure(_fake_results(dv, err), exposure=0.5)
    draws = [_corrected(dv + err * rng.standard_normal(3), 0.5, ks, "exponential")[0][0]
             for _ in range(300)]
    assert got["dv_par_s1_exp_err"].iloc[0] == pytest.approx(np.std(draws, ddof=1), rel=0.15)
    assert got["dv_perp_s1_exp_err"].iloc[0] == got["dv_par_s1_exp_err"].iloc[0]


def test_bins_with_too_few_steps_are_left_out_and_none_is_an_error():
    m = _ou_msd(1.0, 0.25)
    ks = np.array([1.0, 2.0, 3.0])
    dv = np.sqrt(blurred_msd(m, ks, 0.5)) / ks
    res = _fake_results(dv, dv * 0.01, n=500)
    few = _fake_results(dv, dv * 0.01, n=50)
    both = {k: type(res[k])(table=pd.concat([res[k].table, few[k].table.assign(y=2.0)]))
            for k in res}
    assert correct_profiles_for_exposure(both, exposure=0.5)["y"].tolist() == [1.0]
    with pytest.raises(InputDataError, match="no bin has 100 steps") as e:
        correct_profiles_for_exposure(few, exposure=0.5)
    assert "the most at all strides: 50" in str(e.value) and "\n" not in str(e.value)


def test_an_inversion_out_of_evaluations_is_a_convergence_error():
    # two evaluations of the forward map: not converged, whatever the misfit reached
    # (variances falling with the lag are inverted, as a caged grain's can: no error)
    with pytest.raises(ConvergenceError, match="did not converge"):
        invert_blurred_msd([1.0, 2.0, 3.0], [1.0, 1.8, 2.5], 0.5, max_iter=2)


def test_cli_errors_and_mm_columns_are_the_corrected_ones(tmp_path, averaged_csv):
    """The table's dv_*_err are the corrected values' propagated errors (not the measured
    ones), and the columns in mm (--px-per-mm) are the corrected values in mm."""
    from granshear.cli import main

    out = tmp_path / "p.csv"
    assert main(["profiles", str(averaged_csv), *GEO, "--exposure", "0.6", "--fps", "20",
                 "--px-per-mm", "5", "-o", str(out)]) == 0
    tab = pd.read_csv(out)
    mid = tab[(tab.y > 1.5) & (tab.y < 5)]
    assert len(mid) >= 3
    # three strides' errors propagated: larger than the measured stride's error alone
    assert np.all(mid["dv_perp_err"] > 1.05 * mid["dv_perp_blurred_err"])
    assert np.all(mid["dv_perp_exp_sys"] > 0)
    mm = D / 5  # mm per d
    for c in ("dv_par", "dv_perp", "dv_par_err", "dv_perp_err", "v"):
        np.testing.assert_allclose(tab[f"{c}_mm_s"], mm * tab[c], rtol=1e-12)


@pytest.mark.parametrize("frames, needle", [
    (4, "no bin has 100 steps (min_n) at every stride 1-3"),
    (3, "profiles at stride 3 (one frame in 3 of the tracks"),
])
def test_cli_too_short_for_the_correction_is_one_line(tmp_path, capsys, averaged_csv, frames,
                                                      needle):
    from granshear.cli import main

    t = pd.read_csv(averaged_csv)
    short = tmp_path / "short.csv"
    t[(t.frame < frames) & (t.particle < 30)].to_csv(short, index=False)
    out = tmp_path / "p.csv"
    assert main(["profiles", str(short), *GEO, "--no-progress", "--exposure", "0.5", "-o",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and "Traceback" not in "".join(err) and "internal" not in err[-1]
    assert not out.exists()


def test_cli_exposure_names_the_stride_of_each_warning(tmp_path, capsys, averaged_csv):
    """A warning of the correction's profiles at strides 2 and 3 says its stride; before,
    each came out again as a bare copy of stride 1's (with other numbers)."""
    import json

    from granshear.cli import main

    t = pd.read_csv(averaged_csv)
    gappy = tmp_path / "gappy.csv"
    t[t["frame"] != 50].to_csv(gappy, index=False)  # a missing frame: a warning per stride
    out = tmp_path / "p.csv"
    assert main(["profiles", str(gappy), *GEO, "--exposure", "0.6", "-o", str(out)]) == 0
    head = "granshear profiles: warning: "
    msgs = [ln[len(head):] for ln in capsys.readouterr().err.splitlines()
            if ln.startswith(head)]
    gaps = [m for m in msgs if "across gaps in the frame numbers" in m]
    assert len(gaps) == 3, msgs
    bare = [m for m in gaps if not m.startswith("exposure correction")]
    assert len(bare) == 1  # stride 1's: the profiles written
    for k in (2, 3):
        assert sum(m.startswith(f"exposure correction, profiles at stride {k} (one frame "
                                f"in {k}): ") for m in gaps) == 1, gaps
    # no message said twice, and the sidecar keeps the named ones too
    assert len(msgs) == len(set(msgs))
    side = json.loads(out.with_name("p.csv.meta.json").read_text())["warnings"]
    assert set(gaps) <= set(side)
