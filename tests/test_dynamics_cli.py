"""``granshear dynamics ...`` through main([...])."""

import csv
import json

import pytest

from granshear.cli import main


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_phase_diagram_cli(tmp_path):
    out, png = tmp_path / "pd.csv", tmp_path / "pd.png"
    rc = main(["dynamics", "phase-diagram", "--n-drive", "3", "--n-air", "3",
               "--bearing-damping", "2e-4", "-o", str(out), "--plot", str(png)])
    assert rc == 0
    rows = _rows(out)
    assert len(rows) == 9
    assert {"drive_hz", "air_flow", "regime", "linear_stable", "critical_air_flow"} <= set(rows[0])
    meta = json.loads((tmp_path / "pd.csv.json").read_text())
    assert meta["command"] == "dynamics phase-diagram"
    assert "critical_air_flow" in meta["diagnostics"]
    assert png.stat().st_size > 1000
    # no silent overwrite
    assert main(["dynamics", "phase-diagram", "--n-drive", "2", "--n-air", "2",
                 "-o", str(out)]) == 2


def test_simulate_cli_json(tmp_path):
    out = tmp_path / "run.json"
    assert main(["dynamics", "simulate", "--drive-hz", "0.05", "--air-flow", "0.3",
                 "--cycles", "4", "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["regime"] in ("stick-slip", "oscillating", "steady")
    assert len(data["table"]["t_s"]) == len(data["table"]["velocity"])


def test_step_cli(tmp_path):
    out = tmp_path / "step.csv"
    assert main(["dynamics", "step", "--U1", "0.05", "--U2", "0.1", "--t-end", "100",
                 "--order", "24", "-o", str(out), "--plot", str(tmp_path / "s.png")]) == 0
    meta = json.loads((tmp_path / "step.csv.json").read_text())
    assert meta["diagnostics"]["relaxation"]["friction"]["theta"] == pytest.approx(5.34, rel=0.02)


@pytest.mark.parametrize("argv", [
    ["dynamics", "simulate", "--drive-hz", "-1"],
    ["dynamics", "simulate", "--drive-hz", "0.1", "--air-flow", "1.5"],
    ["dynamics", "phase-diagram", "--hz-min", "1", "--hz-max", "0.1"],
    ["dynamics", "simulate", "--drive-hz", "0.1", "-o", "x.txt"],
])
def test_bad_input_exits_2(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2


def test_simulate_coupled_cli(tmp_path):
    # the experiment's slider at 0.05 Hz: the first slip heats the wall layer out of the
    # equation of state's range (rho0 T/P -> 1) before the cylinder sticks
    out = tmp_path / "b.json"
    assert main(["dynamics", "simulate", "--drive-hz", "0.05", "--level", "coupled",
                 "--t-end", "3000", "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["status"] == 1
    assert data["regime"] in ("unresolved", "stick-slip")
    assert data["linear"]["stable"] is False
