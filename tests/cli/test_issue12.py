"""End-to-end checks of what a new user met (issue 12), one test per item, through ``main``."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from granshear.cli import main
from granshear.cli.demo import DEMO_CELL_U, PAPER
from granshear.model import Closure, solve_cell


def _table(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


# ------------------------------------------------------------------ item 1
def test_cell_outside_validity_is_flagged_in_table_sidecar_and_stderr(tmp_path, capsys):
    out = tmp_path / "cell.csv"
    assert main(["model", "cell", "--U", "0.5", "--height", "16", "--inner-radius", "68",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "outside the model's validity" in err
    t = _table(out)
    bad = t["outside_validity"] == 1
    np.testing.assert_array_equal(bad, t["packing_fraction"] <= 0)
    assert bad[0] and not bad[-1]
    side = json.loads((tmp_path / "cell.csv.meta.json").read_text())
    assert any("outside the model's validity" in w for w in side["warnings"])


@pytest.mark.parametrize("argv", [
    ["model", "flow-curve", "--U", "0.1", "1", "10"],
    ["model", "profile", "--U", "1", "--n", "21"],
])
def test_flow_curve_and_profile_carry_the_marker(tmp_path, capsys, argv):
    out = tmp_path / "t.csv"
    assert main([*argv, "-o", str(out)]) == 0
    assert "outside the model's validity" in capsys.readouterr().err
    t = _table(out)
    assert 0 < t["outside_validity"].sum() < len(t["outside_validity"]) or argv[1] == "profile"
    side = json.loads((tmp_path / "t.csv.meta.json").read_text())
    assert side["warnings"]


def test_valid_state_has_no_warning_and_the_demo_cell_is_valid(tmp_path, capsys):
    out = tmp_path / "cell.json"
    assert main(["model", "cell", "--U", str(DEMO_CELL_U), "--height", str(PAPER["height"]),
                 "--inner-radius", str(51 / 0.75), "-o", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err
    data = json.loads(out.read_text())
    assert data["warnings"] == [] and not any(data["table"]["outside_validity"])
    assert max(data["table"]["temperature"]) < 1


def test_transient_table_has_the_marker(tmp_path):
    out = tmp_path / "step.csv"
    assert main(["dynamics", "step", "--U1", "0.1", "--U2", "0.2", "--height", "8",
                 "--t-end", "2", "-o", str(out)]) == 0
    t = _table(out)
    assert "outside_validity" in t and not t["outside_validity"].any()


# ------------------------------------------------------------------ items 9, 17
@pytest.mark.parametrize("height, what", [("nan", "height"), ("1e6", "height"),
                                          ("inf", "height"), ("-1", "height")])
def test_model_cell_bad_height_is_one_clear_line(tmp_path, capsys, height, what):
    out = tmp_path / "c.csv"
    assert main(["model", "cell", "--U", "0.5", "--height", height, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0] and "internal error" not in err[0]
    assert not out.exists()


def test_tiny_wall_speed_converges(tmp_path, capsys):
    assert main(["model", "cell", "--U", "1e-9", "--height", "16"]) == 0
    assert "did not converge" not in capsys.readouterr().err
    r = solve_cell(Closure(), 1e-9, 16)
    assert r.success and math.isfinite(r.friction)


# ------------------------------------------------------------------ item 15
def test_symmetric_cell_states_agree_with_the_top_level(tmp_path):
    out = tmp_path / "sym.json"
    assert main(["model", "cell", "--U", "0.2", "--height", "16", "--moving-wall", "kapitza",
                 "--rest-wall", "kapitza", "-o", str(out)]) == 0
    d = json.loads(out.read_text())
    assert "two shear bands" in d["message"]
    assert d["states"][0]["rest_temperature"] == pytest.approx(d["rest_temperature"], rel=1e-8)
    assert d["states"][0]["midplane_temperature"] < d["rest_temperature"]


# ------------------------------------------------------------------ items 2, 4, 9 (fit, report)
@pytest.fixture(scope="module")
def profiles_pair(tmp_path_factory):
    """A synthetic profiles table with the paper's numbers and the same with bin 5.5 unresolved."""
    from granshear.fit import synthetic_profiles
    from granshear.model import two_region

    d = tmp_path_factory.mktemp("prof")
    y = np.arange(0.5, 16, 1.0)
    dv = 0.1 * two_region(4.7, 2.8, 16.0, 1.75).fluctuation(y)
    df = synthetic_profiles(delta=4.7, y_w=2.8, beta=1.75, height=16.0, y=y, sigma_v=dv / 30,
                            sigma_dv=dv / 45, rng=np.random.default_rng(3))
    full, gap = d / "profiles.csv", d / "profiles_gap.csv"
    df.to_csv(full, index=False)
    df.assign(v=np.where(np.isclose(df.y, 5.5), np.nan, df.v)).to_csv(gap, index=False)
    return full, gap


def test_fit_reports_the_scaling_chi2_and_skips_the_gap(tmp_path, capsys, profiles_pair):
    _, gap = profiles_pair
    out = tmp_path / "fit.json"
    assert main(["fit", str(gap), "--height", "16", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    scaling_line = next(ln for ln in err.splitlines() if ln.startswith("scaling:"))
    assert "chi2/dof" in scaling_line
    doc = json.loads(out.read_text())
    assert doc["scaling"]["chi2_dof"] < 2.5   # 4.98 when the rate spanned the gap
    assert "neighbouring bin is missing" in err


def test_report_refuses_profiles_the_fit_did_not_fit(tmp_path, capsys, profiles_pair):
    full, gap = profiles_pair
    fit = tmp_path / "fit.json"
    assert main(["fit", str(full), "--height", "16", "-o", str(fit)]) == 0
    doc = json.loads(fit.read_text())
    assert len(doc["profiles_fingerprint"]["sha256"]) == 64
    capsys.readouterr()
    rep = tmp_path / "rep"
    assert main(["report", "--profiles", str(gap), "--fit", str(fit), "-o", str(rep)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not the table" in err[0] and str(gap) in err[0]
    assert not rep.exists()


@pytest.mark.parametrize("height", ["1e9", "nan", "-3", "0", "inf"])
def test_fit_absurd_height_is_one_clear_line(tmp_path, capsys, profiles_pair, height):
    full, _ = profiles_pair
    out = tmp_path / "fit.json"
    assert main(["fit", str(full), "--height", height, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "height" in err[0] and "internal error" not in err[0]
    assert not out.exists()


# ------------------------------------------------------------------ items 3, 8, 11 (track)
@pytest.fixture(scope="module")
def movies(tmp_path_factory):
    """A small synthetic Couette movie, the same as pure noise, and a truncated copy."""
    from granshear.measure.synthetic import make_movie, write_tiff

    d = tmp_path_factory.mktemp("movies")
    m = make_movie(n_frames=10, v_wall=0.7, rng=np.random.default_rng(7))
    good = write_tiff(d / "m.tif", m.frames)
    f = m.frames.astype(float)
    noise = np.random.default_rng(1).normal(f.mean(), f.std(), size=f.shape)
    bad = write_tiff(d / "noise.tif", noise.clip(0, 255).astype(m.frames.dtype))
    data = good.read_bytes()
    trunc = d / "truncated.tif"
    trunc.write_bytes(data[: len(data) // 2])
    return {"good": good, "noise": bad, "truncated": trunc, "cell": m.cell}


def test_track_says_wrote_and_warns_on_a_wrong_center(tmp_path, capsys, movies):
    out = tmp_path / "t.csv"
    assert main(["track", str(movies["good"]), "--diameter", "12", "--refine", "fit",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"wrote {out}" in err and "warning" not in err
    out2 = tmp_path / "t2.csv"
    assert main(["track", str(movies["good"]), "--diameter", "12", "--refine", "fit",
                 "-o", str(out2),
                 "--center", "256", "256", "--inner-radius", "80"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "--center" in ln]
    assert len(lines) == 1 and "warning" in lines[0]     # once, on stderr
    side = json.loads((tmp_path / "t2.csv.meta.json").read_text())
    assert any("--center" in w for w in side["warnings"])


@pytest.mark.parametrize("checkpoint", [False, True])
def test_track_movie_of_noise_says_no_grains(tmp_path, movies, checkpoint):
    """The flow link finds no flow in noise, but the verdict is that there are no grains
    (in memory and streamed from a checkpoint's chunk files)."""
    from granshear.errors import InputDataError
    from granshear.measure.tracking import track_movie

    kw = {"checkpoint": tmp_path / "ck", "lean": True} if checkpoint else {}
    with pytest.raises(InputDataError, match="no grain-like features"):
        track_movie(str(movies["noise"]), 12, progress=False, **kw)


def test_track_pure_noise_is_an_error(tmp_path, capsys, movies):
    out = tmp_path / "n.csv"
    assert main(["track", str(movies["noise"]), "--diameter", "12", "-o", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no grain-like features" in err[0]
    # with progress (plain lines when stderr is not a terminal) the error is the last line
    assert main(["track", str(movies["noise"]), "--diameter", "12", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "no grain-like features" in err[-1] and "Traceback" not in "\n".join(err)
    # a verdict on the input keeps no checkpoint (resuming would repeat it) ...
    ckpt = tmp_path / "n.csv.checkpoint"
    assert not ckpt.exists()
    # ... but a checkpoint this call did not make is never deleted by its failure
    ckpt.mkdir()
    (ckpt / "chunk-000000000-000000001.parquet").write_bytes(b"earlier work")
    assert main(["track", str(movies["noise"]), "--diameter", "12", "-o", str(out),
                 "--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert (ckpt / "chunk-000000000-000000001.parquet").read_bytes() == b"earlier work"
    assert not out.exists() and not (tmp_path / "n.csv.meta.json").exists()


@pytest.mark.parametrize("diameter", ["1e7", "1e9", "300", "0", "-5", "nan", "inf"])
def test_track_absurd_diameter_fails_before_any_work(tmp_path, capsys, movies, diameter):
    import time

    out = tmp_path / "t.csv"
    t0 = time.perf_counter()
    assert main(["track", str(movies["good"]), "--diameter", diameter, "-o", str(out)]) == 2
    assert time.perf_counter() - t0 < 5
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--diameter" in err[0]
    assert not out.exists()


def test_truncated_tiff_says_truncated(tmp_path, capsys, movies):
    out = tmp_path / "t.csv"
    assert main(["track", str(movies["truncated"]), "--diameter", "12", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "truncated" in err[0] and str(movies["truncated"]) in err[0]


def test_track_unwritable_folder_fails_before_locating(tmp_path, capsys, movies, monkeypatch):
    import granshear.measure.tracking as tracking

    def boom(*a, **k):  # locating must never start
        raise AssertionError("track_movie called")

    monkeypatch.setattr(tracking, "track_movie", boom)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc = main(["track", str(movies["good"]), "--diameter", "12", "-o", str(ro / "t.csv")])
    finally:
        ro.chmod(0o700)
    import os
    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ro" in err[0]


# ------------------------------------------------------------------ item 14
def test_phase_diagram_defaults_show_the_boundary(tmp_path):
    out = tmp_path / "pd.json"
    # the default ranges and apparatus on a coarse grid (the boundary, not the resolution)
    assert main(["dynamics", "phase-diagram", "--n-drive", "6", "--n-air", "5", "--cycles", "4",
                 "-o", str(out)]) == 0
    d = json.loads(out.read_text())
    regimes = set(d["table"]["regime"])
    assert "stick-slip" in regimes and regimes & {"steady", "oscillating"}
    qc = [q for q in d["critical_air_flow"]["q_c"] if q is not None]
    assert qc and min(qc) < 0.95 < max(qc)  # the linear boundary crosses the diagram


# ------------------------------------------------------------------ item 16
COMMANDS = [["model", "flow-curve"], ["model", "profile"], ["model", "cell"], ["track"],
            ["profiles"], ["fit"], ["fit-model"], ["report"], ["force"],
            ["dynamics", "simulate"], ["dynamics", "step"], ["dynamics", "phase-diagram"],
            ["demo"], ["model"], ["dynamics"]]


@pytest.mark.parametrize("cmd", COMMANDS, ids=" ".join)
def test_help_is_plain_text_with_help_for_every_flag(cmd, capsys):
    import re

    assert main([*cmd, "--help"]) == 0
    out = capsys.readouterr().out
    assert not re.search(r":(func|mod|class|meth):|``|Registered by", out)
    lines = out.splitlines()
    bare = [ln.strip() for i, ln in enumerate(lines)
            if re.match(r"^  --?\S+( \S+)?$", ln)
            and not (i + 1 < len(lines) and lines[i + 1].startswith(" " * 16))]
    assert not bare, f"flags without help: {bare}"
    if cmd == ["report"]:
        assert "report.html" in out and "two-region model (Bocquet" not in out


def test_readme_chain_matches_the_demo_geometry():
    from pathlib import Path

    readme = (Path(__file__).parents[2] / "README.md").read_text()
    lines = [ln for ln in readme.splitlines() if ln.startswith("granshear profiles")]
    from granshear.cli.demo import DEMO_CELL_U  # noqa: F401  (the demo module defines both)
    # the chain on the demo's movie (the README also has one on the shipped DEM clip)
    assert any("--center 160 -24 --inner-radius 80 --grain-diameter 12" in ln for ln in lines)
    assert "granshear track demo-out/movie.tif" in readme


def test_profiles_sidecar_records_the_full_command_line(tmp_path, movies):
    tracks = tmp_path / "t.csv"
    assert main(["track", str(movies["good"]), "--diameter", "12", "--refine", "fit",
                 "-o", str(tracks)]) == 0
    out = tmp_path / "p.csv"
    argv = ["profiles", str(tracks), "--grain-diameter", "12", "--n-boot", "20", "-o", str(out)]
    assert main(argv) == 0
    side = json.loads((tmp_path / "p.csv.meta.json").read_text())
    assert side["command"] == "profiles"
    assert side["command_line"].startswith("granshear profiles ") and "--n-boot 20" in \
        side["command_line"]


# ------------------------------------------------------------------ item 13
def test_report_draws_the_glued_bin_hollow_and_explains_the_unphysical_curve(
        tmp_path, profiles_pair):
    import pandas as pd

    from granshear import plot
    from granshear.fit import prepare_profiles

    full, _ = profiles_pair
    df = pd.read_csv(full)
    df.loc[0, "dv_perp"] *= 0.3            # grains glued to the wall: the fit drops the bin
    glued = tmp_path / "glued.csv"
    df.to_csv(glued, index=False)
    fit = tmp_path / "fit.json"
    assert main(["fit", str(glued), "--height", "16", "-o", str(fit)]) == 0
    doc = json.loads(fit.read_text())
    prof = prepare_profiles(df, height=16)
    fig = plot.fluctuation_figure(prof, doc, dropped=(df.y[:1].to_numpy(), df.v[:1].to_numpy(),
                                                      df.dv_perp[:1].to_numpy()))
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "left out of the fit" in labels
    rep = tmp_path / "rep"
    assert main(["report", "--profiles", str(glued), "--fit", str(fit), "-o", str(rep)]) == 0
    html_text = (rep / "report.html").read_text()
    assert "domain of validity" in html_text and "{'" not in html_text
    assert "data units" not in html_text and "d/frame" in html_text


# ------------------------------------------------------------------ item 5
@pytest.mark.parametrize("d", ["1e6", "1000"])
def test_profiles_absurd_grain_diameter_is_an_error(tmp_path, capsys, movies, d):
    tracks = tmp_path / "t.csv"
    assert main(["track", str(movies["good"]), "--diameter", "12", "--refine", "fit",
                 "-o", str(tracks)]) == 0
    capsys.readouterr()
    out = tmp_path / "p.csv"
    assert main(["profiles", str(tracks), "--grain-diameter", d, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "grain" in err[0] and "diameter" in err[0]
    assert not out.exists()
