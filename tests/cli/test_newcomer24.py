"""Faults a new user met on the README's and the tutorials' commands (helper session 24)."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.fixture
def couette_tracks(tmp_path):
    """Grains on rings about (100, 100) px, inner radius 40 px, 8 px grains, whose angular
    step falls off from the inner wall; 30 frames, a small ep.  Enough for profiles."""
    rng = np.random.default_rng(24)
    D, R, c = 8.0, 40.0, 100.0
    rows = []
    pid = 0
    for ring in range(6):
        r = R + D * (ring + 0.5)
        n = int(2 * np.pi * r / D)
        omega = 0.4 * D * np.exp(-ring / 2.0) / r  # rad per frame
        for k in range(n):
            th0 = 2 * np.pi * k / n
            for f in range(30):
                th = th0 + omega * f
                x = c + r * np.cos(th) + rng.normal(0, 0.3)
                y = c + r * np.sin(th) + rng.normal(0, 0.3)
                rows.append((f, pid, x, y, 0.01))
            pid += 1
    t = pd.DataFrame(rows, columns=["frame", "particle", "x", "y", "ep"])
    path = tmp_path / "tracks.csv"
    t.sort_values(["frame", "particle"]).to_csv(path, index=False)
    return path


def _profiles(tracks, out, *flags):
    return main(["profiles", str(tracks), "-o", str(out), "--grain-diameter", "8",
                 "--center", "100", "100", "--inner-radius", "40", "--y-max", "6",
                 "--no-progress", *flags])


def _error_lines(capsys):
    return [e for e in capsys.readouterr().err.strip().splitlines()
            if "warning: " not in e and not e.startswith("WARNING")]


def test_profiles_refuses_a_bootstrap_too_large_for_memory(couette_tracks, tmp_path, capsys):
    # --n-boot 100000000 ran the windows, then 'out of memory' (no flag named) and left
    # p.csv.checkpoint behind, so the corrected rerun was refused for that folder
    # (just above the bound here: without it 1e8 would take the machine's memory again)
    out = tmp_path / "p.csv"
    assert _profiles(couette_tracks, out, "--n-boot", "10001") == 2
    err = _error_lines(capsys)
    assert len(err) == 1 and "--n-boot" in err[0] and "10000" in err[0], err
    assert not (tmp_path / "p.csv.checkpoint").exists()
    assert not out.exists()
    assert _profiles(couette_tracks, out, "--n-boot", "50") == 0
    capsys.readouterr()
    assert main(["profiles", "--help"]) == 0
    assert "20 to 10000" in " ".join(capsys.readouterr().out.split())


def test_out_of_memory_says_what_the_command_kept(capsys):
    # an interrupted run names the checkpoint it keeps; out of memory did not, and the
    # next run was refused for a folder nobody had mentioned
    from types import SimpleNamespace

    from granshear.cli import _run

    def oom(args):
        args.kept = "the sums of the windows done are kept in 'p.csv.checkpoint'"
        raise MemoryError

    assert _run(SimpleNamespace(func=oom, verbose=False), "granshear profiles") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out of memory" in err[0] and "p.csv.checkpoint" in err[0], err


@pytest.mark.parametrize("flag, value, named", [
    ("--y-max", "-1", "--y-max"),
    ("--bin-width", "0", "--bin-width"),
    ("--n-boot", "3", "--n-boot"),
])
def test_profiles_errors_name_the_flag(couette_tracks, tmp_path, capsys, flag, value, named):
    # 'y_max must be finite and > 0, got -1.0': the library's name, not the flag
    assert _profiles(couette_tracks, tmp_path / "p.csv", flag, value) == 2
    err = _error_lines(capsys)
    assert len(err) == 1 and named in err[0], err


def test_the_max_ep_warning_names_the_flag_that_keeps_the_steps(couette_tracks, tmp_path,
                                                              capsys):
    # 'max_ep=None keeps them': a command-line user has --max-ep, which takes inf
    t = pd.read_csv(couette_tracks)
    t.loc[t.index[::50], "ep"] = 5.0
    t.to_csv(couette_tracks, index=False)
    out = tmp_path / "p.csv"
    assert _profiles(couette_tracks, out) == 0
    err = capsys.readouterr().err
    line = next(e for e in err.splitlines() if "exceeds max_ep" in e)
    assert "--max-ep inf" in line, line
    assert _profiles(couette_tracks, tmp_path / "q.csv", "--max-ep", "inf") == 0
    assert "exceeds max_ep" not in capsys.readouterr().err


def test_model_tutorial_names_the_flow_curve_columns_the_command_writes(tmp_path):
    # the tutorial said `unphysical` as 0/1; flow.csv has outside_validity
    text = (DOCS / "tutorials" / "model.md").read_text()
    m = re.search(r"writes the same numbers \(`flow\.csv`:(.*?)\) and a figure", text, re.S)
    assert m, "the tutorial no longer lists flow.csv's columns"
    named = re.findall(r"`(\w+)`(?: in| =| as)", m.group(1))
    out = tmp_path / "flow.csv"
    assert main(["model", "flow-curve", "--U-min", "1e-3", "--U-max", "1e3", "--n", "7",
                 "-o", str(out)]) == 0
    columns = list(pd.read_csv(out).columns)
    assert named and set(named) <= set(columns), (named, columns)


@pytest.mark.parametrize("width", ["1.5", "16", "1e9"])
def test_fit_refuses_bins_wider_than_their_spacing(tmp_path, capsys, width):
    # --bin-width 16 on 1 d bins of an 8 d gap: every bin averaged over the whole gap,
    # and delta = 12.44 +- 0 d, beta = 3.017 +- 0 printed as a result
    from granshear.fit import synthetic_profiles

    table = synthetic_profiles(delta=3.0, y_w=2.0, beta=1.9, height=8.0, U=0.1, A=0.05,
                               y=np.arange(8) + 0.5, sigma_v=0.002, sigma_dv=0.001,
                               rng=np.random.default_rng(1))
    path = tmp_path / "p.csv"
    table.to_csv(path, index=False)
    out = tmp_path / "fit.json"
    assert main(["fit", str(path), "--height", "8", "--bin-width", width, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bin-width" in err[0] and "spacing" in err[0], err
    assert not out.exists()
    assert main(["fit", str(path), "--height", "8", "--bin-width", "1", "-o", str(out)]) == 0


@pytest.fixture
def fitted(tmp_path):
    from granshear.fit import synthetic_profiles

    table = synthetic_profiles(delta=3.0, y_w=2.0, beta=1.9, height=8.0, U=0.1, A=0.05,
                               y=np.arange(8) + 0.5, sigma_v=0.002, sigma_dv=0.001,
                               rng=np.random.default_rng(1))
    prof = tmp_path / "p.csv"
    table.to_csv(prof, index=False)
    fit = tmp_path / "fit.json"
    assert main(["fit", str(prof), "--height", "8", "-o", str(fit)]) == 0
    return prof, fit


def test_report_refuses_a_closure_file_that_sets_nothing(fitted, tmp_path, capsys):
    # a 0-byte --closure was read as the closure's defaults: the flow curve at beta 1.75,
    # not the fitted beta, and the "no closure given" warning gone
    prof, fit = fitted
    empty = tmp_path / "closure.toml"
    empty.write_text("")
    capsys.readouterr()
    out = tmp_path / "report"
    assert main(["report", "--profiles", str(prof), "--fit", str(fit), "--closure",
                 str(empty), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--closure" in err[0] and "sets no closure" in err[0], err
    assert not out.exists()


def test_report_says_when_the_closure_file_leaves_beta_to_the_default(fitted, tmp_path,
                                                                      capsys):
    import json

    prof, fit = fitted
    beta = json.loads(fit.read_text())["beta"]
    ell = tmp_path / "closure.toml"
    ell.write_text("ell = 6.0\n")
    capsys.readouterr()
    assert main(["report", "--profiles", str(prof), "--fit", str(fit), "--closure", str(ell),
                 "-o", str(tmp_path / "report")]) == 0
    err = capsys.readouterr().err
    line = next((e for e in err.splitlines() if "sets no beta" in e), None)
    assert line is not None and f"{beta:.4g}" in line and "1.75" in line, err


def test_fit_model_prints_and_records_the_units(tmp_path, capsys):
    # it printed 'delta = 3.611 +- 0.017' and 'U = 54.24 +- 0.14 (measured combination)':
    # d? d/s or d/frame?  The profiles' sidecar says d/s, as fit prints
    import json

    from granshear.fit import synthetic_profiles

    table = synthetic_profiles(delta=3.0, y_w=2.0, beta=1.9, height=8.0, U=0.1, A=0.05,
                               y=np.arange(8) + 0.5, sigma_v=0.002, sigma_dv=0.001,
                               rng=np.random.default_rng(1))
    prof = tmp_path / "p.csv"
    table.to_csv(prof, index=False)
    (tmp_path / "p.csv.meta.json").write_text(json.dumps(
        {"diagnostics": {"units": {"y": "d", "v": "d/s", "dv": "d/s"}}}))
    out = tmp_path / "c.json"
    assert main(["fit-model", str(prof), "--height", "8", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    line = {k: next(e for e in err.splitlines() if e.strip().startswith(f"{k} ="))
            for k in ("delta", "ell", "U", "c")}
    for k, unit in (("delta", "d"), ("ell", "d"), ("U", "d/s"), ("c", "d/s")):
        assert re.search(rf"{k} = \S+ (\+- \S+ )?{unit}( |$)", line[k]), line[k]
    doc = json.loads(out.read_text())
    assert doc["units"]["speed"] == "d/s" and doc["units"]["parameters"]["delta"] == "d"


def test_profiles_warnings_read_like_every_command_s(couette_tracks, tmp_path, capsys):
    # 'WARNING granshear.measure.profiles: ...' beside fit's 'warning: ...' and track's
    # 'granshear track: warning: ...': the library's log format, taken for an internal log
    t = pd.read_csv(couette_tracks)
    t.loc[t.index[::50], "ep"] = 5.0
    t.to_csv(couette_tracks, index=False)
    assert _profiles(couette_tracks, tmp_path / "p.csv") == 0
    err = capsys.readouterr().err.splitlines()
    line = next(e for e in err if "exceeds max_ep" in e)
    assert line.startswith("granshear profiles: warning: "), line
    assert not [e for e in err if e.startswith("WARNING granshear")], err


def test_track_names_a_folder_given_as_the_output(tmp_path, capsys):
    # 'output 'out': unknown table format ''; use one of .csv, .parquet, .pq'
    (tmp_path / "out").mkdir()
    movie = tmp_path / "m.tif"
    movie.write_bytes(b"")
    assert main(["track", str(movie), "--diameter", "8", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a folder" in err[0], err


def test_fit_says_the_fit_range_left_too_few_bins(tmp_path, capsys):
    # --y-min 100: "too few usable bins: 0 with finite y, v and dv_perp", as if the table
    # were empty
    from granshear.fit import synthetic_profiles

    table = synthetic_profiles(delta=3.0, y_w=2.0, beta=1.9, height=8.0, U=0.1, A=0.05,
                               y=np.arange(8) + 0.5, sigma_v=0.002, sigma_dv=0.001,
                               rng=np.random.default_rng(1))
    path = tmp_path / "p.csv"
    table.to_csv(path, index=False)
    assert main(["fit", str(path), "--height", "8", "--y-min", "100",
                 "-o", str(tmp_path / "f.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--y-min" in err[0] and "left out 8" in err[0], err


def test_progress_lines_print_no_rate_for_an_instant_stage(monkeypatch):
    # 'locate: 60/60 frames (100%), 0.0 s, 3382757.4 frames/s' on a resumed track
    import io

    from granshear.measure import progress

    class Clock:  # the module's clock alone (pytest reads time.monotonic too)
        now = 0.0

        def monotonic(self):
            return self.now

    clock = Clock()
    monkeypatch.setattr(progress, "time", clock)
    for took, line in ((0.001, "locate: 60/60 frames (100%), 0.0 s"),
                       (5.0, "locate: 60/60 frames (100%), 5.0 s, 12.0 frames/s")):
        clock.now = 0.0
        out = io.StringIO()
        with progress.progress_bar(60, "locate", "frame", stream=out, interval=100.0) as bar:
            clock.now = took
            bar.update(60)
        assert out.getvalue().strip() == line, out.getvalue()
