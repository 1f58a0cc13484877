"""Faults a new user met on ``granshear demo --movie dem`` (helper session 23).

The demo's stages are recorded, not run, where only their arguments matter
(``granshear.cli.demo._run`` replaced), so these tests take a second; the whole demo
runs in ``tests/dem/test_camera.py::test_demo_movie_dem`` (slow).
"""

import json
import logging
import re
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from granshear.cli import demo as demo_mod
from granshear.cli import main
from granshear.cli.demo_dem import collected_warnings, run_dem_demo, whole_gap
from granshear.dem.camera import read_camera_geometry
from granshear.io import sidecar_path


class _Stop(Exception):
    """Raised by the recording stage runner to end the demo after the stages of interest."""


def _record_stages(monkeypatch, stop_at):
    calls = []

    def fake_run(argv, *, progress=True):
        calls.append(list(argv))
        if argv[0] == stop_at:
            raise _Stop

    monkeypatch.setattr(demo_mod, "_run", fake_run)
    return calls


def _value(argv, flag):
    return float(argv[argv.index(flag) + 1])


def test_whole_gap_keeps_the_runs_gap():
    """The shipped clip's sidecar records its run's 8 d gap as 7.99924 d (the radii on the
    pixel grid); the demo's bins and fitted gap are the run's 8 d, not int()'s 7."""
    g = read_camera_geometry(Path(str(resources.files("granshear") / "data" / "dem_clip.tif")))
    assert 7.99 < g["gap_d"] < 8.0
    assert whole_gap(g["gap_d"]) == 8.0
    assert whole_gap(8.0) == 8.0 and whole_gap(8.4) == 8.0 and whole_gap(7.9) == 7.0


def test_demo_dem_profiles_and_fit_span_the_whole_gap(tmp_path, monkeypatch):
    """profiles got --y-max 7 and fit --height 7 for the clip's 8 d gap: the last bin (3021
    steps, 10 % of them) was dropped and the two-region model fitted a gap 1 d short
    (delta 2.78 +- 0.19 d; 3.04 +- 0.19 with the right gap)."""
    calls = _record_stages(monkeypatch, stop_at="fit")
    with pytest.raises(_Stop):
        run_dem_demo(tmp_path, force=False, progress=False, step=lambda text: None)
    stages = {argv[0]: argv for argv in calls}
    assert _value(stages["profiles"], "--y-max") == 8.0
    assert _value(stages["fit"], "--height") == 8.0


def test_demo_dem_says_where_the_clip_is(tmp_path, monkeypatch):
    """A user who wants to track the clip themselves was not told where it is (the demo
    copies it into --out, and said only '60 frames of an annular run's top layer')."""
    _record_stages(monkeypatch, stop_at="track")
    steps = []
    with pytest.raises(_Stop):
        run_dem_demo(tmp_path, force=False, progress=False, step=steps.append)
    clip = tmp_path / "dem_clip.tif"
    assert clip.is_file() and repr(str(clip)) in steps[0]


@pytest.mark.parametrize("flags", [["--frames", "10"], ["--seed", "5"],
                                   ["--frames", "100", "--seed", "5"]])
def test_demo_dem_refuses_the_synthetic_movies_flags(tmp_path, capsys, flags):
    """--frames and --seed were accepted with --movie dem and silently ignored (the clip has
    its 60 frames): one line naming them, exit 2, no folder made."""
    out = tmp_path / "d"
    assert main(["demo", "--movie", "dem", "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert all(f in err for f in flags if f.startswith("--")) and "--movie dem" in err
    assert not out.exists()


def test_collected_warnings_keeps_the_librarys_warnings_off_the_terminal(capsys):
    handler = logging.StreamHandler(sys.stderr)  # as main's logging.basicConfig
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with collected_warnings() as notes:
            logging.getLogger("granshear.measure.profiles").warning("dv rests at y = [1.5]")
            logging.getLogger("elsewhere").warning("not ours")
        logging.getLogger("granshear.measure.profiles").warning("after the block")
    finally:
        root.removeHandler(handler)
    err = capsys.readouterr().err
    assert notes == ["dv rests at y = [1.5]"] and "dv rests" not in err
    assert "not ours" in err and "after the block" in err


@pytest.fixture(scope="module")
def small_movie(tmp_path_factory):
    from granshear.measure.synthetic import make_movie, write_tiff

    m = make_movie(n_frames=12, v_wall=0.7, rng=np.random.default_rng(7))
    return write_tiff(tmp_path_factory.mktemp("movie") / "m.tif", m.frames), m.cell


def test_track_prints_the_geometry_it_estimated(small_movie, tmp_path, capsys):
    """The tutorial says to check the estimated centre and inner radius, which track kept
    in its sidecar only; it now prints them (the sidecar's numbers), and nothing when the
    geometry was given."""
    movie, cell = small_movie
    out = tmp_path / "t.csv"
    assert main(["track", str(movie), "--diameter", "12", "--refine", "fit", "-o", str(out),
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    g = json.loads(sidecar_path(out).read_text())["diagnostics"]["geometry"]
    line = [x for x in err.splitlines() if "cell geometry estimated" in x]
    assert len(line) == 1, err
    cx, cy = g["center"]
    assert f"centre ({cx:.1f}, {cy:.1f}) px" in line[0]
    assert f"inner radius {g['inner_radius']:.1f} px" in line[0]
    assert "--center and --inner-radius" in line[0]
    out2 = tmp_path / "t2.csv"
    assert main(["track", str(movie), "--diameter", "12", "--refine", "fit", "-o", str(out2),
                 "--no-progress", "--center", *(str(c) for c in cell.center),
                 "--inner-radius", str(cell.inner_radius)]) == 0
    assert "cell geometry estimated" not in capsys.readouterr().err


README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_runs_the_shipped_dem_clip_with_its_own_geometry():
    """The README's commands on the shipped DEM clip pass the camera its sidecar records
    (px/d, centre, inner radius to 0.01 px, the whole gap), and the docs it points a
    camera user to exist."""
    text = README.read_text()
    m = re.search(r"granshear track dem-out/dem_clip\.tif --diameter (?P<d>\S+) --center "
                  r"(?P<cx>\S+) (?P<cy>\S+) --inner-radius (?P<r>\S+) -o (?P<tracks>\S+)", text)
    assert m, "README no longer tracks the shipped DEM clip"
    g = read_camera_geometry(Path(str(resources.files("granshear") / "data" / "dem_clip.tif")))
    assert float(m["d"]) == g["px_per_d"]
    assert (float(m["cx"]), float(m["cy"])) == tuple(g["center_px"])
    assert abs(float(m["r"]) - g["inner_radius_px"]) < 0.01
    p = re.search(rf"granshear profiles {re.escape(m['tracks'])} --center {m['cx']} {m['cy']} "
                  rf"--inner-radius {m['r']} --grain-diameter {m['d']} --y-max (?P<y>\S+)", text)
    assert p and float(p["y"]) == whole_gap(g["gap_d"])
    assert re.search(rf"--height {re.escape(p['y'])} -o dem_fit\.json", text)
    for doc in re.findall(r"`(docs/[\w/]+\.md)`", text):
        assert (README.parent / doc).is_file(), doc


def test_demo_dem_names_its_own_first_file_when_the_folder_is_unwritable(tmp_path, capsys,
                                                                         monkeypatch):
    """'demo --movie dem --out RO --force' on a folder the user cannot write said
    "'RO/movie.tif': --out cannot be written there": a file that demo never writes."""
    from granshear.errors import OutputExistsError

    def unwritable(path, **kw):
        raise OutputExistsError(f"{str(path)!r}: --out cannot be written there")

    monkeypatch.setattr(demo_mod, "check_output", unwritable)
    assert main(["demo", "--movie", "dem", "--out", str(tmp_path), "--force"]) != 0
    err = capsys.readouterr().err
    assert "dem_clip.tif" in err and "movie.tif" not in err.replace("dem_clip.tif", "")


def test_profiles_without_a_diameter_says_what_track_used(small_movie, tmp_path, capsys):
    """'granshear profiles tracks.csv -o p.csv' right after track: the error asked for
    --grain-diameter without saying that the tracks' sidecar knows the diameter used."""
    movie, _ = small_movie
    tracks = tmp_path / "t.csv"
    assert main(["track", str(movie), "--diameter", "12", "--refine", "fit", "-o", str(tracks),
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["profiles", str(tracks), "-o", str(tmp_path / "p.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--grain-diameter" in err
    assert "located with --diameter 12 px" in err
    assert not (tmp_path / "p.csv").exists()
