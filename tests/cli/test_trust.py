"""A hostile user's inputs that once gave a wrong number with exit 0 (or a traceback).

Each test names the command line that misbehaved and what it printed before the fix.
The one-line-error cases are in ``test_bad_inputs.py``; these check the numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from granshear.cli import main

DEMO_PROFILES = Path(__file__).resolve().parents[1] / "data" / "demo_profiles.csv"


def test_compare_ngf_keeps_its_nonlocal_amplitude_apart_from_the_fluctuation_scale(
        tmp_path, capsys):
    # `granshear compare profiles.csv --height 16 --theories ngf`: the joint fit reported the
    # fluctuation scale (83.9) as NGF's nonlocal amplitude A (fitted in [0.02, 20]) and built
    # the fitted theory with it; with v_err empty the scale reached 109 and compare stopped
    # with "A must be finite and in (0, 100)"
    out = tmp_path / "c.json"
    assert main(["compare", str(DEMO_PROFILES), "--height", "16", "--theories", "ngf",
                 "--no-progress", "-o", str(out)]) == 0
    capsys.readouterr()
    doc = json.loads(out.read_text())
    vel, joint = doc["fits"]["ngf"], doc["fluctuation_fits"]["ngf"]
    assert 0.02 <= joint["values"]["A"] <= 20.0
    assert joint["theory_params"]["A"] == pytest.approx(joint["values"]["A"])
    assert "A_dv" in joint["values"] and "A_dv" in joint["stderr"]
    assert "A_dv" not in vel["values"]  # no fluctuation observable in the velocity fit


def test_coupled_simulation_that_stops_early_says_so(tmp_path, capsys):
    # `granshear dynamics simulate --drive-hz 0.01 --level coupled` stops at t = 74.9 d/c of
    # the 2e4 asked (the slip heats the wall layer out of the equation of state); it printed
    # only "unresolved" with exit 0 and an empty warnings list in the sidecar
    out = tmp_path / "run.csv"
    assert main(["dynamics", "simulate", "--drive-hz", "0.01", "--level", "coupled",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    side = json.loads((tmp_path / "run.csv.meta.json").read_text())
    assert side["diagnostics"]["status"] != 0
    warned = [w for w in side["warnings"] if "ended at t =" in w]
    assert warned and "equation of state" in warned[0]
    assert "warning: the simulation ended at t =" in err


def _noisy(real, fail=False):
    """``real`` preceded by numpy floating-point warnings (as an extreme input gives)."""
    import numpy as np

    from granshear.errors import ConvergenceError

    def wrapped(*a, **k):
        with np.errstate(over="warn", invalid="warn"):
            np.array([1e308]) * 10.0
            np.sqrt(np.array([-1.0]))
        if fail:
            raise ConvergenceError("flow-curve inversion did not converge")
        return real(*a, **k)
    return wrapped


@pytest.mark.parametrize("fail", [False, True])
def test_numpy_warnings_do_not_flood_stderr(tmp_path, capsys, monkeypatch, fail):
    # `granshear model cell --moving-wall kapitza:inf`, `fit` on a 1e300 table, ... printed
    # RuntimeWarnings with their source lines (4-12 lines) before the one error line
    import sys
    import warnings

    import granshear.cli.model as cli_model

    # print warnings to stderr as a terminal does (pytest would otherwise record them)
    monkeypatch.setattr(warnings, "showwarning", lambda m, c, f, n, file=None, line=None:
                        sys.stderr.write(warnings.formatwarning(m, c, f, n, line)))
    monkeypatch.setattr(cli_model, "flow_curve", _noisy(cli_model.flow_curve, fail))
    rc = main(["model", "flow-curve", "--U", "0.1", "-o", str(tmp_path / "fc.csv")])
    err = capsys.readouterr().err
    assert "RuntimeWarning" not in err and "np.sqrt" not in err
    if fail:
        assert rc == 1 and err.strip().splitlines() == [
            "granshear model: failed: flow-curve inversion did not converge"]
    else:
        notes = [ln for ln in err.splitlines() if "floating-point warning" in ln]
        assert rc == 0 and len(notes) == 1 and "2 floating-point" in notes[0], err
        assert "overflow" in notes[0] and "-v" in notes[0]


@pytest.mark.parametrize("ell, what", [("1e3", "peaks at y"), ("1e5", "nearly uniform")])
def test_cell_whose_band_left_the_moving_wall_is_flagged(tmp_path, capsys, ell, what):
    # `granshear model cell --U 0.05 --height 40 --ell 1e3` printed "converged" and friction
    # 0.85 (1.06 at ell = 1e5): a band in mid-gap (uniform shear), one of several states of
    # a nearly adiabatic moving wall; the band at the wall gives 0.63 (ell = 500: 0.631)
    out = tmp_path / "cell.csv"
    assert main(["model", "cell", "--U", "0.05", "--height", "40", "--ell", ell,
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    side = json.loads((tmp_path / "cell.csv.meta.json").read_text())
    assert any(what in w and "several steady states" in w for w in side["warnings"])
    assert f"warning: the temperature {what}" in err or f"temperature is {what}" in err
    # the paper's band at the wall is not flagged
    assert main(["model", "cell", "--U", "0.05", "--height", "40", "--ell", "500",
                 "-o", str(tmp_path / "ok.csv")]) == 0
    assert "several steady states" not in capsys.readouterr().err


def test_interrupted_demo_removes_the_parent_folders_it_made(tmp_path, capsys, monkeypatch):
    # `timeout -s INT 5 granshear demo --out new/a/b` removed b but left new/a behind
    import granshear.cli.demo as demo

    def interrupted(out, **kw):
        (out / "movie.tif").write_bytes(b"half a movie")
        raise KeyboardInterrupt

    monkeypatch.setattr(demo, "_stages", interrupted)
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--out", "new/a/b", "--no-progress"]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    # an existing empty folder is emptied again, not removed
    (tmp_path / "mine").mkdir()
    assert main(["demo", "--out", "mine", "--no-progress"]) == 130
    assert (tmp_path / "mine").is_dir() and list((tmp_path / "mine").iterdir()) == []


@pytest.mark.parametrize("exc", [OSError(28, "No space left on device"),
                                 OSError("81920 requested and 7936 written")])
def test_full_disk_names_the_output_and_leaves_nothing(tmp_path, capsys, monkeypatch, exc):
    # on a full disk `granshear model flow-curve -o /full/fc.csv` said only "No space left on
    # device" and the demo "81920 requested and 7936 written" (numpy's tofile, no errno)
    import shutil
    import types

    import granshear.cli.model as cli_model

    class Writer:
        def __init__(self, fh):
            pass

        def writerow(self, row):
            raise exc

    monkeypatch.setattr(cli_model, "csv", types.SimpleNamespace(writer=Writer))
    monkeypatch.setattr(shutil, "disk_usage", lambda p: types.SimpleNamespace(free=4096))
    out = tmp_path / "fc.csv"
    assert main(["model", "flow-curve", "--U", "0.1", "-o", str(out)]) == 2
    line, = capsys.readouterr().err.strip().splitlines()
    assert str(out) in line and "free some space" in line, line
    assert list(tmp_path.iterdir()) == []
