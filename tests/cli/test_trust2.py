"""The hostile user, round 2: track / profiles checkpoints, huge numbers, progress.

Each test names the command line that misbehaved and what it printed before the fix.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main

NOSPACE = "Error writing bytes to file. Detail: [errno 28] No space left on device"


@pytest.fixture(scope="module")
def movie(tmp_path_factory):
    from granshear.measure.synthetic import make_movie, write_tiff

    m = make_movie(n_frames=12, v_wall=0.7, rng=np.random.default_rng(7))
    return write_tiff(tmp_path_factory.mktemp("movie") / "m.tif", m.frames)


@pytest.fixture(scope="module")
def tracks(tmp_path_factory, movie):
    out = tmp_path_factory.mktemp("tracks") / "t.csv"
    assert main(["track", str(movie), "-o", str(out), "--diameter", "12", "--refine", "fit",
                 "--no-progress"]) == 0
    return out


def _failing_chunk_writer(monkeypatch, exc_type, fail_at):
    """pandas' parquet writer raising (as pyarrow on a full disk: no path, no errno) or
    Ctrl-C at the ``fail_at``-th checkpoint chunk."""
    real = pd.DataFrame.to_parquet
    calls = {"n": 0}

    def writer(self, path, *a, **k):
        calls["n"] += 1
        if ".checkpoint" in str(path) and calls["n"] >= fail_at:
            raise exc_type(NOSPACE) if exc_type is OSError else exc_type()
        return real(self, path, *a, **k)
    monkeypatch.setattr(pd.DataFrame, "to_parquet", writer)


@pytest.mark.parametrize("exc_type", [OSError, KeyboardInterrupt])
def test_track_failing_first_chunk_leaves_nothing_and_says_where(
        movie, tmp_path, capsys, monkeypatch, exc_type):
    # `granshear track m.tif -o /full/t.csv` on a 64 KiB tmpfs: "error: Error writing bytes
    # to file ... No space left on device" (no path) and t.csv.checkpoint/manifest.json
    # left; Ctrl-C said "nothing was left at the output paths" beside that same folder
    _failing_chunk_writer(monkeypatch, exc_type, 1)
    out = tmp_path / "t.csv"
    rc = main(["track", str(movie), "-o", str(out), "--diameter", "12", "--no-progress",
               "--refine", "fit", "--chunk-frames", "4"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1, err
    if exc_type is OSError:
        assert "t.csv.checkpoint" in err[0] and "free some space" in err[0]
    else:
        assert "nothing was left" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("exc_type", [OSError, KeyboardInterrupt])
def test_track_interrupted_later_says_what_is_kept_and_how_to_resume(
        movie, tmp_path, capsys, monkeypatch, exc_type):
    _failing_chunk_writer(monkeypatch, exc_type, 2)
    out = tmp_path / "t.csv"
    # Ctrl-C on the default path: --refine auto measures its block again on --resume, and
    # its choice must give the checkpoint's manifest again (the full disk: fit, faster)
    fit = ["--refine", "fit"] if exc_type is OSError else []
    argv = ["track", str(movie), "-o", str(out), "--diameter", "12", "--no-progress",
            *fit, "--chunk-frames", "4"]
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1, err
    assert "nothing was left" not in err[0]
    assert "t.csv.checkpoint" in err[0] and "--resume" in err[0] and "delete" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv.checkpoint"]
    monkeypatch.undo()
    assert main(argv + ["--resume"]) == 0  # the advice works
    err = capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.csv.meta.json"]
    assert ("refine auto -> fit" in err) == (not fit)


def test_checkpoint_manifest_on_full_disk_leaves_no_folder(tmp_path, monkeypatch):
    from granshear.io import create_checkpoint

    def full(self, *a, **k):
        raise OSError(NOSPACE)
    monkeypatch.setattr("pathlib.Path.write_text", full)
    with pytest.raises(OSError, match="checkpoint could not be written") as e:
        create_checkpoint(tmp_path / "x.checkpoint", {"a": 1})
    assert "x.checkpoint" in e.value.filename
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, names", [
    # "the tracks extend to y = 1e+300 d from the inner wall (1000000000000000052504760...
    # (301 digits) bins)": the number of bins printed in full, blamed on the tracks
    (["--y-max", "1e300"], ["y_max", "--y-max", "1e+300 bins"]),
    (["--bin-width", "1e-300"], ["bin_width", "--bin-width", "1.56e+301 bins"]),
    (["--y-max", "1e300", "--bin-width", "1e-300"], ["--y-max", "more than 1e308"]),
    (["--center", "1e300", "0", "--inner-radius", "50"], ["--center", "1e+300 px"]),
    (["--inner-radius", "1e300"], ["--inner-radius"]),
    (["--window-rows", "0"], ["--window-rows"]),
    (["--window-rows", "-1"], ["--window-rows"]),
])
@pytest.mark.parametrize("sort", [True, False])  # streamed / read whole
def test_profiles_huge_flags_give_a_short_line(tracks, tmp_path, capsys, argv, names, sort):
    # (--window-rows 0 was accepted on a table that is not frame-sorted)
    if not sort:
        src = tmp_path.parent / f"{tmp_path.name}-unsorted.csv"
        pd.read_csv(tracks).sample(frac=1.0, random_state=0).to_csv(src, index=False)
        tracks = src
    out = tmp_path / "p.csv"
    rc = main(["profiles", str(tracks), "-o", str(out), "--grain-diameter", "12",
               "--no-progress", *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert len(err[0]) < 300, err[0]
    assert all(n in err[0] for n in names), err[0]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("sort", [True, False])  # streamed in windows / read whole
def test_profiles_of_coordinates_1e300_are_refused(tracks, tmp_path, capsys, sort):
    # x multiplied by 1e300: "the mean motion is not azimuthal ...: inf% of it is radial"
    t = pd.read_csv(tracks)
    t["x"] *= 1e300
    if not sort:
        t = t.sample(frac=1.0, random_state=0)
    src = tmp_path / "big.csv"
    t.to_csv(src, index=False)
    out = tmp_path / "p.csv"
    rc = main(["profiles", str(src), "-o", str(out), "--grain-diameter", "12",
               "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "'x'" in err[0] and "px" in err[0] and "inf" not in err[0], err[0]
    assert not out.exists()


def test_demo_no_progress_reaches_every_stage(tmp_path, monkeypatch):
    # `granshear demo --no-progress` printed "profiles: 172011/172011 rows": the profiles
    # stage was called without --no-progress
    from granshear import cli
    from granshear.cli import demo

    calls = []
    monkeypatch.setattr(cli, "main", lambda argv: calls.append(list(argv)) or 0)
    demo._stages(tmp_path, frames=3, seed=0, force=False, progress=False, v_wall=0.5,
                 fluct=0.12, shape=(128, 128))
    by_cmd = {a[0]: a for a in calls}
    for cmd in ("track", "profiles", "compare"):
        assert "--no-progress" in by_cmd[cmd], by_cmd[cmd]
    calls.clear()
    (tmp_path / "x").mkdir()
    demo._stages(tmp_path / "x", frames=3, seed=0, force=False, progress=True, v_wall=0.5,
                 fluct=0.12, shape=(128, 128))
    assert not any("--no-progress" in a for a in calls)


@pytest.mark.parametrize("sort", [True, False])
def test_profiles_of_a_csv_cut_short_is_refused(tracks, tmp_path, capsys, sort):
    # a track CSV cut 40 bytes before its end: the last row lost raw_mass and ep, pandas
    # filled them with NaN, and profiles wrote its table with exit 0 (the NaN ep turned
    # the ep noise estimate off without a word)
    t = pd.read_csv(tracks)
    src = tmp_path / "cut.csv"
    (t if sort else t.sample(frac=1.0, random_state=0)).to_csv(src, index=False)
    src.write_bytes(src.read_bytes()[:-40])
    out = tmp_path / "p.csv"
    rc = main(["profiles", str(src), "-o", str(out), "--grain-diameter", "12",
               "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "cut.csv" in err[0] and "cut short" in err[0], err[0]
    assert not out.exists()


def test_profiles_interrupted_then_resumed_names_what_differs(tracks, tmp_path, capsys,
                                                              monkeypatch, interrupt_at_save):
    # `profiles ... --resume --bin-width 2` after a Ctrl-C: "it was made with other
    # parameters (parameters or input differ)", without saying which
    base = ["profiles", str(tracks), "--grain-diameter", "12", "--no-progress",
            "--window-rows", "300"]
    ref = tmp_path / "ref.csv"
    assert main([*base, "-o", str(ref)]) == 0
    capsys.readouterr()
    interrupt_at_save(3)
    out = tmp_path / "p.csv"
    assert main([*base, "-o", str(out)]) == 130
    err = [e for e in capsys.readouterr().err.strip().splitlines()
           if "warning: " not in e and not e.startswith("WARNING")]
    assert len(err) == 1 and "p.csv.checkpoint" in err[0] and "--resume" in err[0], err
    interrupt_at_save.disarm()
    assert main([*base, "-o", str(out), "--resume", "--bin-width", "2"]) == 2
    err = [e for e in capsys.readouterr().err.strip().splitlines()
           if "warning: " not in e and not e.startswith("WARNING")]
    assert len(err) == 1 and "parameters.bin_width" in err[0], err
    assert main([*base, "-o", str(out), "--resume"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out), pd.read_csv(ref))
    assert not (tmp_path / "p.csv.checkpoint").exists()


def test_profiles_no_nan_in_the_warnings(tracks, tmp_path, capsys):
    # 12 frames, centre estimated: "the estimated centre is uncertain by ~nan px"
    import json

    out = tmp_path / "p.csv"
    assert main(["profiles", str(tracks), "-o", str(out), "--grain-diameter", "12",
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    warnings = json.loads((tmp_path / "p.csv.meta.json").read_text())["warnings"]
    assert warnings and not any("nan" in w.split() or "~nan" in w for w in warnings), warnings
    assert "~nan" not in err


def _odd_movies(folder, movie):
    import tifffile

    f = tifffile.imread(movie)
    tifffile.imwrite(folder / "one.tif", f[:1])
    nan = f[:6].astype(np.float32) / 255
    nan[2, :, :5] = np.nan
    tifffile.imwrite(folder / "nan.tif", nan)
    tifffile.imwrite(folder / "four.tif", f[:4])  # one page of 4 samples, not 4 pages
    (folder / "mixed").mkdir()
    import imageio.v3 as iio

    for i in range(5):
        iio.imwrite(folder / "mixed" / f"f{i:03d}.png", f[i] if i != 3 else f[i][:200, :180])


@pytest.mark.parametrize("name, words", [
    ("one.tif", ["one.tif", "1 frame", "at least two"]),  # "need at least two successive..."
    ("nan.tif", ["frame 2", "nan.tif", "NaN"]),  # "fewer than 10 bright features; --diameter"
    ("mixed", ["frame 3", "180x200", "one size"]),  # tracked with exit 0
    # "frames must be 2-D grayscale or RGB images, got shape (4, 256, 256)" (no path)
    ("four.tif", ["four.tif", "one page", "photometric='minisblack'"]),
])
def test_track_odd_movies_are_refused_by_name(movie, tmp_path, capsys, name, words):
    src = tmp_path / "in"
    src.mkdir()
    _odd_movies(src, movie)
    out = tmp_path / "out"
    out.mkdir()
    rc = main(["track", str(src / name), "-o", str(out / "t.csv"), "--diameter", "12",
               "--no-progress", "--chunk-frames", "2"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert all(w in err[0] for w in words), err[0]
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("flag, value", [
    ("--px-per-d", "1e300"),  # internal error: OverflowError: int too large to convert
    ("--blur", "1e300"),  # internal error: ValueError: Maximum allowed size exceeded
    ("--photons", "1e300"),  # internal error: ValueError: lam value too large
    ("--read-noise", "1e300"),  # a movie of pure noise, exit 0
    ("--thickness", "inf"),  # accepted
    ("--stride", "0"),
])
def test_dem_render_absurd_camera_numbers_name_the_flag(tmp_path, capsys, flag, value):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.dem.test_render import CFG, _atom, _run_folder

    lz = CFG.box[1]
    run, _ = _run_folder(tmp_path, [[_atom(1, 6.0, 0.0, lz - 0.2)]] * 2)
    out = tmp_path / "m.tif"
    rc = main(["dem", "render", str(run), "-o", str(out), "--quiet", flag, value])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert flag in err[0] and "internal error" not in err[0], err[0]
    assert not list(tmp_path.glob("m*"))


@pytest.mark.parametrize("argv, flag", [
    (["run", "{out}", "--speed", "1e300"], "--speed"),  # LAMMPS started
    (["gravity", "{out}", "--speed", "1e300"], "--speed"),
    (["run", "{out}", "--stiffness", "1e300"], "stiffness"),
    (["gravity", "{out}", "--stiffness", "1e300"], "stiffness"),
    (["run", "{out}", "--blocks", "0"], "--blocks"),  # the whole run, then the reduction
    (["gravity", "{out}", "--blocks", "0"], "--blocks"),
    (["gravity", "{out}", "--top-layer", "-1"], "--top-layer"),
    (["gravity", "{out}", "--bin-width", "nan"], "--bin-width"),
    (["gravity", "{out}", "--segments", "0"], "--segments"),  # "stopped after 0", exit 0
    (["run", "{file}"], "is a file"),  # "'m.tif': File exists"
    (["gravity", "{file}"], "is a file"),
])
def test_dem_run_and_gravity_arguments_checked_before_lammps(tmp_path, capsys, monkeypatch,
                                                             argv, flag):
    import granshear.cli.dem as cli_dem

    def no_engine(args):
        raise AssertionError("LAMMPS was looked for before the arguments were checked")
    monkeypatch.setattr(cli_dem, "_engine", no_engine)
    f = tmp_path / "m.tif"
    f.write_bytes(b"x")
    argv = [a.format(out=tmp_path / "o", file=f) for a in argv]
    rc = main(["dem", *argv, "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert flag in err[0], err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.tif"]


@pytest.mark.parametrize("started", [True, False])
def test_dem_run_interrupted_says_what_is_left(tmp_path, capsys, monkeypatch, started):
    # `timeout -s TERM 8 granshear dem run o1`: "terminated; nothing was left at the output
    # paths" beside o1/lammps (the resumable run); a full disk before the first segment
    # printed "No space left on device" without a path and left the folder
    import granshear.cli.dem as cli_dem
    import granshear.dem.run as dem_run

    out = tmp_path / "o"

    def fake_run(cfg, outdir, **kw):
        (out / "lammps").mkdir(parents=True)
        if started:
            (out / "lammps" / "state.json").write_text("{}")
            raise KeyboardInterrupt
        raise OSError(NOSPACE)
    monkeypatch.setattr(cli_dem, "_engine", lambda args: None)
    monkeypatch.setattr(dem_run, "run_cell", fake_run)
    rc = main(["dem", "run", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    if started:
        assert rc == 130 and "kept in" in err[0] and "--resume" in err[0], err[0]
        assert (out / "lammps" / "state.json").exists()
    else:
        assert rc == 2 and str(out) in err[0] and "free some space" in err[0], err[0]
        assert not out.exists()


@pytest.mark.parametrize("state, words", [
    ("{not json", ["state.json", "not a run state"]),  # internal error: JSONDecodeError
    ("[1, 2]", ["state.json", "not a run state"]),  # internal error: AttributeError
    ('{"config": {}, "segments": []}', ["no finished production", "--resume"]),
    (None, ["does not exist"]),
])
def test_dem_render_of_a_broken_run_folder(tmp_path, capsys, state, words):
    run = tmp_path / "run"
    if state is not None:
        (run / "lammps").mkdir(parents=True)
        (run / "lammps" / "state.json").write_text(state)
    rc = main(["dem", "render", str(run), "-o", str(tmp_path / "m.tif"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert all(w in err[0] for w in words) and "internal error" not in err[0], err[0]
    assert not list(tmp_path.glob("m*"))
