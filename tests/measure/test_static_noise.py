"""The static wall's grains as the profiles' noise source (docs/validation.md Sec. 10 (p)).

Synthetic annular tracks: rows of flowing grains (an exponential mean profile, random
along-flow and radial fluctuations, white locating noise) and, on the outer wall's line,
glued grains at rest whose only motion is a locating noise of known variance per
coordinate (different across and along the flow).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InputDataError, InvalidParameterError
from granshear.measure.profiles import compute_profiles
from granshear.measure.profiles_stream import profiles_of_file
from granshear.measure.static_noise import STATIC_SPEED, static_wall_noise

D = 10.0                  # px
R = 150.0                 # px, the inner wall's line
GAP = 8.0                 # d, the outer wall's line
CENTER = (400.0, 400.0)
SIG_R, SIG_T = 0.01, 0.02  # d: the wall grains' locating noise, across and along the flow
SIG_FLOW = 0.015          # d: the flowing grains' locating noise per coordinate
N_WALL = 60


def _v(y):
    return 0.05 * np.exp(-y / 2.0)  # d/frame


#: the rows 6.5 and 7.2 d lie in the reference zone 0.75-2 d inside the wall's line
V_REF = 0.5 * (_v(6.5) + _v(7.2))


def _annulus(rng, *, n_frames=400, wall=True, extra=()):
    """Tracks (px) of flowing rows, the outer wall's static grains and ``extra`` rows
    ``(y, speed in d/frame, n_grains, first_frame, last_frame)``; returns the table and
    the wall grains' particle ids."""
    rows = [(y, _v(y), 40, 0, n_frames) for y in (0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.2)]
    rows += list(extra)
    out, pid = [], 0
    for y0, v, n, f0, f1 in rows:
        f = np.arange(f0, f1)
        phi0 = rng.uniform(0, 2 * np.pi, n)
        s = np.cumsum(v + 0.3 * v * rng.standard_normal((f.size, n)), axis=0)  # d along
        yy = y0 + 0.04 * rng.standard_normal((f.size, n))
        r = R / D + yy
        phi = phi0 + s / r
        x = CENTER[0] + r * D * np.cos(phi) + SIG_FLOW * D * rng.standard_normal(phi.shape)
        yv = CENTER[1] + r * D * np.sin(phi) + SIG_FLOW * D * rng.standard_normal(phi.shape)
        out.append(pd.DataFrame({"frame": np.repeat(f, n),
                                 "particle": pid + np.tile(np.arange(n), f.size),
                                 "x": x.ravel(), "y": yv.ravel()}))
        pid += n
    wall_ids = np.arange(pid, pid + N_WALL)
    if wall:
        f = np.arange(n_frames)
        phi = np.linspace(0, 2 * np.pi, N_WALL, endpoint=False)
        r = (R / D + GAP) * D
        er = SIG_R * D * rng.standard_normal((f.size, N_WALL))
        et = SIG_T * D * rng.standard_normal((f.size, N_WALL))
        c, s_ = np.cos(phi), np.sin(phi)
        x = CENTER[0] + (r + er) * c - et * s_
        yv = CENTER[1] + (r + er) * s_ + et * c
        out.append(pd.DataFrame({"frame": np.repeat(f, N_WALL),
                                 "particle": np.tile(wall_ids, f.size),
                                 "x": x.ravel(), "y": yv.ravel()}))
    t = pd.concat(out, ignore_index=True).sort_values(["frame", "particle"])
    t["ep"] = 0.01 * D
    return t.reset_index(drop=True), wall_ids


def _static(t):
    return static_wall_noise(t["frame"], t["particle"], t["x"], t["y"], center=CENTER,
                             inner_radius=R, grain_diameter=D, gap=GAP, ep=t["ep"],
                             max_ep=0.1 * D, rng=1)


@pytest.fixture(scope="module")
def annulus():
    return _annulus(np.random.default_rng(5))


def test_known_static_noise_recovered_within_its_bootstrap_error(annulus):
    t, wall_ids = annulus
    res = _static(t)
    assert res.success, res.message
    assert sorted(res.particles) == sorted(wall_ids)  # the wall's grains and nothing else
    assert res.n_grains == N_WALL
    # tolerance: 3 bootstrap standard errors over the grains
    assert abs(res.sigma2_radial - SIG_R**2) < 3 * res.sigma2_radial_err
    assert abs(res.sigma2_tangential - SIG_T**2) < 3 * res.sigma2_tangential_err
    assert res.sigma2_radial_err < 0.1 * SIG_R**2  # 60 grains x 400 frames: a few %
    assert res.sigma2 == pytest.approx(0.5 * (res.sigma2_radial + res.sigma2_tangential))
    th = res.thresholds
    assert th["v_ref_d_per_frame"] == pytest.approx(V_REF, rel=0.05)
    assert th["min_span_frames"] == pytest.approx(0.1 / th["v_ref_d_per_frame"])
    assert 0.04 < th["band_d"] < 0.75


def test_flowing_grains_in_the_band_are_not_static():
    rng = np.random.default_rng(6)
    v_ref = V_REF
    slow = (GAP, 3 * STATIC_SPEED * v_ref, 20, 0, 400)      # on the line, 0.3 v_ref
    t, wall_ids = _annulus(rng, extra=[slow])
    res = _static(t)
    assert res.success, res.message
    assert sorted(res.particles) == sorted(wall_ids)
    # the same grains at a tenth of the threshold's speed are taken: speed decides
    crawl = (GAP, 0.1 * STATIC_SPEED * v_ref, 20, 0, 400)
    t2, _ = _annulus(np.random.default_rng(6), extra=[crawl])
    assert _static(t2).n_features == N_WALL + 20  # (some share a wall grain's place)


def test_static_tracks_inside_the_flow_or_short_are_not_taken():
    rng = np.random.default_rng(7)
    jammed = (GAP - 1.0, 0.0, 10, 0, 400)   # at rest, but 1 d inside the wall's line
    brief = (GAP, 0.0, 10, 100, 110)        # on the line, 10 frames: shorter than the rule
    t, wall_ids = _annulus(rng, extra=[jammed, brief])
    res = _static(t)
    assert sorted(res.particles) == sorted(wall_ids)
    assert res.thresholds["min_span_frames"] > 10


def test_no_wall_grains_no_reference(annulus):
    t, _ = _annulus(np.random.default_rng(8), wall=False)
    res = _static(t)
    assert not res.success
    assert "does not show the outer wall" in res.message
    assert np.isnan(res.sigma2)


@pytest.fixture(scope="module")
def profiles_kw():
    return {"center": CENTER, "inner_radius": R, "grain_diameter": D, "y_max": GAP,
            "wall_margin": 0.3, "n_boot": 40, "rng": 0}


def test_profiles_subtract_twice_the_static_noise(annulus, profiles_kw, tmp_path):
    t, _ = annulus
    res = compute_profiles(t, noise_source="static", **profiles_kw)
    st = res.metadata["noise"]["static"]
    assert st["n_grains"] == N_WALL and st["success"]
    s2 = st["sigma2_static_d2"]
    assert abs(s2 - 0.5 * (SIG_R**2 + SIG_T**2)) < 3 * st["sigma2_static_err_d2"]
    given = compute_profiles(t, static_error=np.sqrt(s2) * D, **profiles_kw)
    for c in ("dv_par", "dv_perp", "v"):
        np.testing.assert_allclose(res.table[c], given.table[c], rtol=1e-12)
    raw = res.table["dv_perp_raw"] ** 2 - res.table["dv_perp"] ** 2
    np.testing.assert_allclose(raw, 2 * s2, rtol=1e-9)
    # the same from the file, read in windows (only its rows near the outer wall)
    p = _write(t, tmp_path)
    streamed = profiles_of_file(p, noise_source="static", window_rows=3000, **profiles_kw)
    np.testing.assert_allclose(streamed.table["dv_par"], res.table["dv_par"], rtol=1e-12)
    np.testing.assert_allclose(streamed.table["dv_par_err"], res.table["dv_par_err"], rtol=1e-12)


def _write(t, folder):
    """``t`` as a parquet file in ``folder`` (the test's tmp_path: a fixed or leaked
    temporary folder would be shared by the xdist workers and never cleaned)."""
    p = folder / "t.parquet"
    t.to_parquet(p)
    return p


def _static_refused_ep_taken(t, kw, error, match, reason):
    """``noise_source="static"`` raises ``error`` (message matching ``match``);
    ``"static_or_ep"`` gives ``"ep"``'s fluctuations exactly and names ``reason`` as its
    fallback's; returns the ``static_or_ep`` result."""
    with pytest.raises(error, match=match):
        compute_profiles(t, noise_source="static", **kw)
    res = compute_profiles(t, noise_source="static_or_ep", **kw)
    ep = compute_profiles(t, noise_source="ep", **kw)
    for c in ("dv_par", "dv_perp"):
        np.testing.assert_array_equal(res.table[c], ep.table[c])
    assert reason in res.metadata["noise"]["static_fallback"]
    return res


def test_static_needs_the_outer_wall_line(annulus, profiles_kw):
    t, _ = annulus
    kw = {**profiles_kw, "y_max": None, "wall_margin": None}
    res = _static_refused_ep_taken(t, kw, InvalidParameterError, "y_max", "y_max")
    assert any("static_or_ep" in w for w in res.warnings)


def test_no_wall_explicit_error_default_fallback(profiles_kw):
    t, _ = _annulus(np.random.default_rng(8), wall=False)
    res = _static_refused_ep_taken(t, profiles_kw, InputDataError, "outer wall",
                                   "does not show the outer wall")
    assert res.metadata["noise"]["static"]["n_grains"] == 0


def _cli(tmp_path, t, *extra):
    p = tmp_path / "tracks.csv"
    t.to_csv(p, index=False)
    out = tmp_path / "prof.csv"
    argv = ["profiles", str(p), "-o", str(out), "--center", str(CENTER[0]), str(CENTER[1]),
            "--inner-radius", str(R), "--grain-diameter", str(D), "--n-boot", "30",
            "--no-progress", *extra]
    return main(argv), out


def test_cli_static_writes_the_reference_to_the_sidecar(tmp_path, annulus):
    t, _ = annulus
    rc, out = _cli(tmp_path, t, "--noise-source", "static", "--y-max", str(GAP),
                   "--wall-margin", "0.3")
    assert rc == 0
    side = json.loads((tmp_path / "prof.csv.meta.json").read_text())
    st = side["diagnostics"]["noise"]["static"]
    assert st["n_grains"] == N_WALL and st["sigma2_static_err_d2"] > 0
    assert {"band_d", "min_span_frames", "v_ref_d_per_frame"} <= set(st["thresholds"])


@pytest.mark.parametrize("wall, extra, needle", [
    (True, [], "--y-max"),                                  # no outer wall's line
    (False, ["--y-max", str(GAP)], "outer wall"),           # the camera shows no wall
])
def test_cli_static_bad_input_one_line(tmp_path, capsys, wall, extra, needle):
    t, _ = _annulus(np.random.default_rng(9), n_frames=200, wall=wall)
    rc, out = _cli(tmp_path, t, "--noise-source", "static", *extra)
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not out.exists()


def test_cli_static_or_ep_falls_back_with_one_line(tmp_path, capsys):
    t, _ = _annulus(np.random.default_rng(9), n_frames=200, wall=False)
    rc, out = _cli(tmp_path, t, "--noise-source", "static_or_ep", "--y-max", str(GAP))
    assert rc == 0
    err = capsys.readouterr().err
    assert sum("noise_source='static_or_ep'" in line for line in err.splitlines()) == 1, err
    side = json.loads((tmp_path / "prof.csv.meta.json").read_text())
    assert "outer wall" in side["diagnostics"]["noise"]["static_fallback"]


def test_a_strided_table_counts_each_wall_grain_once(annulus):
    from granshear.measure.interval import subsample_tracks

    t, wall_ids = annulus
    s = subsample_tracks(t, 3)  # each grain becomes three tracks, one per phase
    res = _static(s)
    assert res.success, res.message
    assert res.n_features == 3 * N_WALL
    assert res.n_grains == N_WALL  # the bootstrap resamples grains, not phases
    assert abs(res.sigma2_tangential - SIG_T**2) < 3 * res.sigma2_tangential_err


# ----------------------------------------------------------------- review 23: what no test held

def test_the_reference_error_is_carried_into_the_fluctuations(annulus, profiles_kw, monkeypatch):
    """The static estimate's bootstrap replicates enter the fluctuations' errors: with
    replicates of a known 20 % spread, each dv's error is the given-noise error and
    ``std(sigma2 replicates) / dv`` (from dv^2 = raw - 2 sigma2) in quadrature, within
    20 % (measured 0.95-1.11: the blocks' own resampling differs between the runs)."""
    from granshear.measure import static_noise

    def replicates(self, n_boot, rng):
        return self.sigma2 * (1 + 0.2 * np.random.default_rng(3).standard_normal(n_boot))

    monkeypatch.setattr(static_noise.StaticNoise, "replicates", replicates)
    t, _ = annulus
    res = compute_profiles(t, noise_source="static", **profiles_kw)
    s2 = res.metadata["noise"]["static"]["sigma2_static_d2"]
    given = compute_profiles(t, static_error=np.sqrt(s2) * D, **profiles_kw)
    sd = np.std(replicates(type("S", (), {"sigma2": s2})(), profiles_kw["n_boot"], 0), ddof=1)
    dv = res.table["dv_perp"].to_numpy()
    pred = np.hypot(given.table["dv_perp_err"].to_numpy(), sd / dv)
    assert np.all(sd / dv > 2 * given.table["dv_perp_err"])  # the case is exercised
    np.testing.assert_allclose(res.table["dv_perp_err"], pred, rtol=0.2)
    # the warning names the source the noise came from
    assert any("rests on the noise estimate (static)" in w for w in res.warnings)


def test_steps_with_an_end_beyond_max_ep_are_not_used(annulus):
    """Wall positions the locator flags (ep > max_ep) and throws 0.3 d off are left out
    as the profiles leave them out: the same noise, its ep the flagged rows' not."""
    t, _ = annulus
    res0 = _static(t)
    bad = t.copy()
    rng = np.random.default_rng(11)
    wall = np.flatnonzero(bad["particle"].to_numpy() >= res0.particles.min())
    hit = rng.choice(wall, size=wall.size // 50, replace=False)
    bad.loc[hit, "x"] += 0.3 * D * rng.choice([-1.0, 1.0], hit.size)
    bad.loc[hit, "ep"] = 0.5 * D
    res = _static(bad)
    assert res.success and res.n_grains == N_WALL
    assert abs(res.sigma2_radial - SIG_R**2) < 3 * res.sigma2_radial_err
    assert abs(res.sigma2_tangential - SIG_T**2) < 3 * res.sigma2_tangential_err
    assert res.n_steps < res0.n_steps
    assert res.ep2 == pytest.approx(0.01**2, rel=1e-9)  # ep = 0.01 d on every step used


def test_a_reference_known_too_poorly_is_refused():
    """Six wall grains, one of them ten times noisier: the bootstrap over grains puts the
    reference's error far above MAX_REL_ERR (25 %), so it is no reference, and says so."""
    t, wall_ids = _annulus(np.random.default_rng(12))
    keep = ~t["particle"].isin(wall_ids[6:])
    t = t[keep].reset_index(drop=True)
    loud = t["particle"] == wall_ids[0]
    for c, c0 in (("x", CENTER[0]), ("y", CENTER[1])):
        mean = t.loc[loud, c].mean()
        t.loc[loud, c] = mean + 10 * (t.loc[loud, c] - mean)
    res = _static(t)
    assert res.n_grains == 6 and not res.success
    assert "known to" in res.message and "at most 25%" in res.message
    assert res.sigma2_err / res.sigma2 > 0.25


def test_a_record_too_short_to_tell_rest_says_so():
    t, _ = _annulus(np.random.default_rng(13), n_frames=40)
    res = _static(t)
    assert not res.success and res.thresholds["min_span_frames"] > 40
    assert "the record (39 frames) is shorter than the" in res.message


def test_static_or_ep_falls_back_where_the_gap_is_too_narrow(annulus, profiles_kw):
    """A gap of 4 d leaves no room for the reference zone 0.75-2 d inside the outer wall
    (and 2.5 d read): 'static' refuses it by name, 'static_or_ep' falls back to ep."""
    t, _ = annulus
    _static_refused_ep_taken(t, {**profiles_kw, "y_max": 4.0}, InvalidParameterError,
                             "y_max", "got 4.0")


def test_unresolved_bins_are_not_named_noise_dominated(annulus, profiles_kw):
    """A bin reported NaN (unresolved) is not also named as resting on the noise estimate,
    though its noise fraction is beyond the threshold (the case is exercised here)."""
    t, _ = annulus
    res = compute_profiles(t, noise_source="static", **profiles_kw)
    md = res.metadata
    unres = md["unresolved_y"]["par"]
    frac = dict(zip(res.table["y"], md["noise_fraction_of_raw_variance"]["par"]))
    assert any(frac[y] > md["noise_dominated_threshold"] for y in unres)
    assert md["noise_dominated_y"]["par"]
    assert not set(md["noise_dominated_y"]["par"]) & set(unres)
    assert all(np.isfinite(res.table.set_index("y").loc[md["noise_dominated_y"]["par"], "dv_par"]))
