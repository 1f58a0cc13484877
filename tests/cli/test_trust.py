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
