"""Small faults a new user met (helper session 24, item 3)."""

import os

import pytest

from granshear.cli import _describe_os_error, main
from granshear.errors import InputDataError
from granshear.measure.experiment import load_experiment


def test_an_empty_experiment_file_is_refused(tmp_path, capsys):
    empty = tmp_path / "experiment.toml"
    empty.write_bytes(b"")
    with pytest.raises(InputDataError, match="--experiment .* is empty"):
        load_experiment(empty)
    tracks = tmp_path / "tracks.csv"
    tracks.write_text("frame,particle,x,y\n0,0,1.0,1.0\n1,0,1.5,1.0\n")
    rc = main(["profiles", str(tracks), "--experiment", str(empty), "-o",
               str(tmp_path / "p.csv")])
    err = capsys.readouterr().err
    assert rc != 0 and "is empty" in err and "Traceback" not in err, err


def test_annular_cell_message_does_not_call_it_planar():
    from granshear.model import Closure
    from granshear.model.cell import solve_cell

    r = solve_cell(Closure(), 0.1, 10.0, inner_radius=68.0)
    assert r.success
    assert "annular" in r.message and "of this gap has" not in r.message, r.message


def test_demo_help_says_what_how_long_and_where(capsys):
    try:
        main(["demo", "--help"])
    except SystemExit:
        pass
    out = capsys.readouterr().out
    assert "minute" in out and "--out" in out and "report.html" in out, out


def test_permission_hint_fits_a_missing_output(tmp_path):
    exc = PermissionError(13, "Permission denied", str(tmp_path / "ro" / "fit.json"))
    text = _describe_os_error(exc)
    assert text.endswith("choose a folder you can write"), text
    f = tmp_path / "in.csv"
    f.write_text("x")
    os.chmod(f, 0)
    try:
        if os.access(f, os.R_OK):
            pytest.skip("running as root: every file is readable")
        assert _describe_os_error(PermissionError(13, "Permission denied", str(f))).endswith(
            "choose a file you can read")
    finally:
        os.chmod(f, 0o644)
