"""Session 21: a report drawn only with the profiles its fit belongs to; read-only output
folders, tested as an unprivileged user; the hostile user's findings.

Each test names the command line that misbehaved and what it did before the fix.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from granshear.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"
DEMO_PROFILES = DATA / "demo_profiles.csv"


def _one_error_line(capsys):
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln]
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


# ------------------------------------------------------------------ 1 (a): report --fit
@pytest.fixture(scope="module")
def demo_fit(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    fit = d / "fit.json"
    assert main(["fit", str(DEMO_PROFILES), "--height", "16", "-o", str(fit)]) == 0
    return fit


def _edited(tmp_path, fit, change):
    doc = json.loads(fit.read_text())
    change(doc)
    out = tmp_path / "edited.json"
    out.write_text(json.dumps(doc))
    return out


def test_report_draws_a_genuine_fit(tmp_path, demo_fit, capsys):
    rep = tmp_path / "rep"
    assert main(["report", "--profiles", str(DEMO_PROFILES), "--fit", str(demo_fit),
                 "-o", str(rep)]) == 0
    assert (rep / "report.html").exists()


def _shift(key, by):
    def change(doc):
        doc[key] = doc[key] + by * doc["stderr"][key]
    return change


def _residual(doc):
    doc["residuals"]["v"][3] += 0.5


def _sigma(doc):
    doc["residuals"]["sigma_v"] = [2 * s for s in doc["residuals"]["sigma_v"]]


def _chi2(doc):
    doc["chi2"] = doc["chi2"] / 2


@pytest.mark.parametrize("change", [
    # delta 5 sigma off, inside fit.parameter_bounds: a report of another flow with exit 0
    _shift("delta", 5.0), _shift("y_w", -3.0), _shift("beta", 2.0), _shift("U", 0.5),
    _shift("A", 0.5), _residual, _sigma, _chi2,
], ids=["delta", "y_w", "beta", "U", "A", "residual", "sigma", "chi2"])
def test_report_refuses_a_fit_that_is_not_of_these_profiles(tmp_path, demo_fit, capsys,
                                                             change):
    fit = _edited(tmp_path, demo_fit, change)
    rep = tmp_path / "rep"
    rc = main(["report", "--profiles", str(DEMO_PROFILES), "--fit", str(fit), "-o", str(rep)])
    line = _one_error_line(capsys)
    assert rc == 2 and "fit.json" in line and "again" in line, line
    assert not rep.exists()


def test_report_refuses_a_fit_json_without_its_weights(tmp_path, demo_fit, capsys):
    fit = _edited(tmp_path, demo_fit, lambda d: d["residuals"].pop("sigma_dv"))
    rc = main(["report", "--profiles", str(DEMO_PROFILES), "--fit", str(fit),
               "-o", str(tmp_path / "rep")])
    line = _one_error_line(capsys)
    assert rc == 2 and "sigma_dv" in line, line


# ------------------------------------------------------------------ 1 (b): read-only folders
NOBODY = 65534


def _unprivileged_prefix():
    """The command prefix that runs a program as a user who cannot write a folder of
    ours, and a reason when there is none (root, and no setpriv, or nobody cannot read
    this interpreter or the source tree)."""
    if os.geteuid() != 0:  # chmod 0555 is enough for us
        return [], None
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        return None, "running as root, and setpriv (util-linux) is not installed"
    prefix = [setpriv, f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"]
    probe = subprocess.run([*prefix, sys.executable, "-c", "import granshear.cli"],
                           capture_output=True, text=True, cwd="/", env=_env("/tmp"))
    if probe.returncode != 0:
        return None, (f"running as root, and user {NOBODY} cannot import granshear here: "
                      f"{probe.stderr.strip().splitlines()[-1:]}")
    return prefix, None


def _env(home):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "COV"))}
    env.update(HOME=str(home), MPLCONFIGDIR=str(home), NUMBA_CACHE_DIR=str(home),
               PYTHONDONTWRITEBYTECODE="1", MPLBACKEND="Agg")
    return env


def _digest(folder):
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(folder).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def readonly_case():
    """Inputs of every writing command, readable by all, and an output folder that the
    user running the commands cannot write."""
    prefix, why = _unprivileged_prefix()
    if prefix is None:
        pytest.skip(why)
    from granshear.dem.config import CellConfig
    from granshear.dem.script import DUMP_COLUMNS, SERIES_COLUMNS
    from granshear.measure.force import synthetic_sensor_signal
    from granshear.measure.synthetic import make_movie, write_tiff

    top = Path(tempfile.mkdtemp(prefix="granshear-ro-"))  # pytest's basetemp is 0700
    try:
        src = top / "in"
        src.mkdir()
        m = make_movie(n_frames=10, v_wall=0.7, rng=np.random.default_rng(7))
        write_tiff(src / "m.tif", m.frames)
        write_tiff(src / "m2.tif", m.frames[::-1].copy())
        sig, _ = synthetic_sensor_signal(duration_s=10, rng=np.random.default_rng(3))
        sig.to_csv(src / "sensor.csv", index=False)
        shutil.copy(DEMO_PROFILES, src / "profiles.csv")
        cfg = CellConfig(geometry="annular", mode="volume", inner_radius=4.0, gap=4.0,
                         lz=6.0, n_grains=10)
        work = src / "run" / "lammps"
        work.mkdir(parents=True)
        (work / "state.json").write_text(json.dumps({"config": cfg.as_dict(), "segments": [
            {"index": 0, "kind": "production", "steps": 40, "dump_every": 10}]}))
        s = np.zeros((4, len(SERIES_COLUMNS)))
        s[:, SERIES_COLUMNS.index("y_bottom")] = 4.0
        s[:, SERIES_COLUMNS.index("y_top")] = 8.0
        np.savetxt(work / "walls_0.dat", s)
        lz = cfg.box[1]
        lines = []
        for k in range(4):
            atoms = [(1, 1, 0.5, 6.0 + 0.1 * k, 0.0, lz - 0.2, 0, 0, 0),
                     (2, 1, 0.5, 0.0, 6.0, lz - 0.5, 0, 0, 0)]
            lines += ["ITEM: TIMESTEP", str(10 * k), "ITEM: NUMBER OF ATOMS", "2",
                      "ITEM: BOX BOUNDS pp pp pp", "-9 9", "-9 9", f"0 {lz}",
                      "ITEM: ATOMS " + " ".join(DUMP_COLUMNS)]
            lines += [" ".join(f"{v:.7g}" for v in a) for a in atoms]
        (work / "dump_0.txt").write_text("\n".join(lines) + "\n")
        assert main(["track", str(src / "m.tif"), "--diameter", "12", "--refine", "fit",
                     "-o", str(src / "tracks.csv")]) == 0
        assert main(["fit", str(src / "profiles.csv"), "--height", "16",
                     "-o", str(src / "fit.json")]) == 0
        home = top / "home"
        home.mkdir()
        out = top / "out"
        out.mkdir()
        for p in [top, *top.rglob("*")]:
            p.chmod(p.stat().st_mode | stat.S_IROTH | stat.S_IRGRP
                    | (stat.S_IXOTH | stat.S_IXGRP if p.is_dir() else 0))
        home.chmod(0o777)
        out.chmod(0o555)  # root-owned 0755 is as good when the commands run as nobody
        yield {"prefix": prefix, "in": src, "out": out, "home": home}
    finally:
        for p in [top, *top.rglob("*")]:
            if p.is_dir():
                p.chmod(0o755)
        shutil.rmtree(top, ignore_errors=True)


WRITERS = {
    "track": lambda i, o: ["track", f"{i}/m.tif", "--diameter", "12", "-o", f"{o}/t.csv"],
    "profiles": lambda i, o: ["profiles", f"{i}/tracks.csv", "--center", "160", "-24",
                              "--inner-radius", "80", "--grain-diameter", "12",
                              "--y-max", "16", "-o", f"{o}/p.csv"],
    "fit": lambda i, o: ["fit", f"{i}/profiles.csv", "--height", "16", "-o", f"{o}/f.json"],
    "fit-model": lambda i, o: ["fit-model", f"{i}/profiles.csv", "--height", "16",
                               "-o", f"{o}/fm.json"],
    "report": lambda i, o: ["report", "--profiles", f"{i}/profiles.csv", "--fit",
                            f"{i}/fit.json", "-o", f"{o}/rep"],
    "report-into": lambda i, o: ["report", "--profiles", f"{i}/profiles.csv", "--fit",
                                 f"{i}/fit.json", "-o", f"{o}"],
    "demo": lambda i, o: ["demo", "--out", f"{o}/demo", "--frames", "20"],
    # an existing empty folder: the movie was rendered before the first write failed
    "demo-into": lambda i, o: ["demo", "--out", f"{o}", "--frames", "20"],
    "dem-render": lambda i, o: ["dem", "render", f"{i}/run", "-o", f"{o}/movie.tif",
                                "--quiet"],
    "calibrate": lambda i, o: ["calibrate", "light-offset", f"{i}/m.tif", f"{i}/m2.tif",
                               "--diameter", "12", "-o", f"{o}/light.json"],
    "force": lambda i, o: ["force", f"{i}/sensor.csv", "--filled-height", "30",
                           "--motor-hz", "0.05", "-o", f"{o}/f.csv"],
}


def _run_cli(case, argv, capsys):
    """``granshear *argv`` as the unprivileged user: in this process when we are not root
    (the folder is 0555), else in a child under setpriv; (exit code, stdout, stderr)."""
    if not case["prefix"]:
        capsys.readouterr()
        rc = main(argv)
        out, err = capsys.readouterr()
        return rc, out, err
    r = subprocess.run([*case["prefix"], sys.executable, "-m", "granshear.cli", *argv],
                       capture_output=True, text=True, cwd=case["home"],
                       env=_env(case["home"]), timeout=300)
    return r.returncode, r.stdout, r.stderr


@pytest.mark.parametrize("command", list(WRITERS))
def test_every_writer_refuses_a_read_only_folder_in_one_line(readonly_case, command, capsys):
    c = readonly_case
    before = _digest(c["in"])
    rc, out, err_text = _run_cli(c, WRITERS[command](c["in"], c["out"]), capsys)
    err = [ln for ln in err_text.splitlines() if ln.strip()]
    assert rc == 2, (rc, err_text)
    assert len(err) == 1 and "Traceback" not in err_text, err
    assert str(c["out"]) in err[0] and "Permission denied" in err[0], err[0]
    assert "choose a folder you can write" in err[0], err[0]
    assert "[1/" not in out, out  # refused before any work
    assert list(c["out"].iterdir()) == []
    assert _digest(c["in"]) == before


# ------------------------------------------------------------------ 3: the hostile user
@pytest.fixture(scope="module")
def small_tracks(tmp_path_factory):
    from granshear.measure.synthetic import make_movie, write_tiff

    d = tmp_path_factory.mktemp("tracks")
    m = make_movie(n_frames=10, v_wall=0.7, rng=np.random.default_rng(7))
    movie = write_tiff(d / "m.tif", m.frames)
    assert main(["track", str(movie), "--diameter", "12", "--refine", "fit",
                 "-o", str(d / "t.csv")]) == 0
    return d / "t.csv"


def test_profiles_max_ep_that_leaves_every_step_out_says_so(tmp_path, capsys, small_tracks):
    # 'tracks contain no step between consecutive frames of the same particle; check that
    # particle links grains across frames (run the linker)': the tracks were linked
    out = tmp_path / "p.csv"
    rc = main(["profiles", str(small_tracks), "--center", "160", "-24", "--inner-radius", "80",
               "--grain-diameter", "12", "--y-max", "16", "-o", str(out), "--max-ep", "1e-300",
               "--no-progress"])
    line = _one_error_line(capsys)
    assert rc == 2 and "--max-ep" in line and "raise max_ep" in line, line
    assert "linker" not in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("names", ["", ",", " , "])
def test_fit_model_profile_naming_nothing_is_refused(tmp_path, capsys, names):
    # ran the whole fit and wrote it with exit 0, no profile likelihood computed
    rc = main(["fit-model", str(DEMO_PROFILES), "--height", "16", "-o",
               str(tmp_path / "fm.json"), "--profile", names])
    line = _one_error_line(capsys)
    assert rc == 2 and "--profile" in line and "names no parameter" in line, line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["track", "calibrate"])
def test_a_movie_of_complex_pixels_is_one_line(tmp_path, capsys, command):
    # internal error: UFuncTypeError: Cannot cast ufunc 'subtract' output from complex128
    import tifffile

    from granshear.measure.synthetic import make_movie

    m = make_movie(n_frames=5, v_wall=0.7, rng=np.random.default_rng(7))
    movie = tmp_path / "c.tif"
    tifffile.imwrite(movie, m.frames.astype(np.complex64), photometric="minisblack")
    out = tmp_path / "o.json"
    argv = (["track", str(movie), "--diameter", "12", "-o", str(tmp_path / "t.csv")]
            if command == "track" else
            ["calibrate", "light-offset", str(movie), str(movie), "--diameter", "12",
             "-o", str(out)])
    rc = main(argv)
    line = _one_error_line(capsys)
    assert rc == 2 and "complex64" in line and str(movie) in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.tif"]


def test_parquet_profiles_are_fitted_and_reported(tmp_path, capsys):
    # 'profiles -o p.parquet' wrote a table that fit, compare and report could not read:
    # "profiles file 'p.parquet' is not a readable CSV table: 'utf-8' codec can't decode"
    import pandas as pd

    pq = tmp_path / "p.parquet"
    pd.read_csv(DEMO_PROFILES).to_parquet(pq, index=False)
    fits = {}
    for src in (DEMO_PROFILES, pq):
        out = tmp_path / f"fit_{src.suffix[1:]}.json"
        assert main(["fit", str(src), "--height", "16", "-o", str(out)]) == 0
        fits[src.suffix] = json.loads(out.read_text())
    for k in ("delta", "y_w", "beta", "chi2"):
        assert fits[".parquet"][k] == fits[".csv"][k]
    assert main(["report", "--profiles", str(pq), "--fit", str(tmp_path / "fit_parquet.json"),
                 "-o", str(tmp_path / "rep")]) == 0
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"PAR1 not really PAR1")
    capsys.readouterr()
    assert main(["fit", str(bad), "--height", "16", "-o", str(tmp_path / "b.json")]) == 2
    line = _one_error_line(capsys)
    assert "not a readable Parquet table" in line and str(bad) in line, line


@pytest.mark.parametrize("force", [[], ["--force"]])
@pytest.mark.parametrize("kind", ["loop", "dangling"])
def test_an_output_that_is_a_broken_link_is_refused(tmp_path, capsys, force, kind):
    # fit -o loop.json (a link in a loop) replaced the link with its table, exit 0 without
    # --force: Path.exists() is False for a link loop
    out, other = tmp_path / "o.json", tmp_path / "other.json"
    out.symlink_to(other.name if kind == "loop" else "missing/x.json")
    if kind == "loop":
        other.symlink_to(out.name)
    rc = main(["fit", str(DEMO_PROFILES), "--height", "16", "-o", str(out), *force])
    line = _one_error_line(capsys)
    assert rc == 2 and "symbolic link" in line and str(out) in line, line
    assert out.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["o.json"] + (["other.json"] if kind == "loop" else []))


def test_report_interrupted_between_files_leaves_no_half_report(tmp_path, capsys, demo_fit,
                                                                monkeypatch):
    # Ctrl-C after the second figure left fig2 and fig3 with their sidecars and no
    # report.html, while the CLI said "nothing was left at the output paths"
    import granshear.report as report

    real, calls = report.write_sidecar, []

    def interrupted(*a, **k):
        calls.append(a)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(report, "write_sidecar", interrupted)
    for rep in (tmp_path / "new", tmp_path / "empty"):
        if rep.name == "empty":
            rep.mkdir()
        calls.clear()
        rc = main(["report", "--profiles", str(DEMO_PROFILES), "--fit", str(demo_fit),
                   "-o", str(rep)])
        assert rc == 130 and "nothing was left" in capsys.readouterr().err
        assert len(calls) == 3
        assert (not rep.exists()) if rep.name == "new" else list(rep.iterdir()) == []


@pytest.mark.parametrize("argv", [
    ["calibrate", "light-offset", "a.tif", "b.tif", "--diameter", "12", "-o", "l.json"],
    ["profiles", "t.csv", "--grain-diameter", "12", "-o", "p.csv"],
    ["demo", "--out", "d", "--frames", "20"],
    ["dem", "render", "run", "-o", "m.tif"],
    ["dem", "run", "run"],
    ["dem", "gravity", "run"],
], ids=lambda a: " ".join(a[:2]))
@pytest.mark.parametrize("seed", ["-1"])  # (a seed it takes would start the run: LAMMPS)
def test_a_seed_outside_the_generators_range_is_named(tmp_path, capsys, monkeypatch, argv, seed):
    # --seed -1: "internal error: ValueError: expected non-negative integer" in every one
    monkeypatch.chdir(tmp_path)
    rc = main([*argv, "--seed", seed])
    line = _one_error_line(capsys)
    assert rc == 2 and "--seed" in line and "internal error" not in line, line
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ lead: dem render leftovers
@pytest.mark.parametrize("flag", ["--exposure", "--blur", "--photons", "--depth"])
def test_dem_render_nan_is_not_a_number(tmp_path, capsys, flag):
    """``dem render RUN --exposure nan`` said "must be at most 1e+06 tau, got nan"."""
    out = tmp_path / "m.tif"
    assert main(["dem", "render", str(tmp_path), "-o", str(out), flag, "nan"]) == 2
    line = _one_error_line(capsys)
    assert flag in line and "must be a number" in line
    assert not out.exists()


def test_dem_render_run_folder_that_is_a_link_loop_is_named_so(tmp_path, capsys):
    """A run folder that is a symbolic-link loop was reported as "does not exist"."""
    a, b = tmp_path / "a", tmp_path / "b"
    a.symlink_to(b)
    b.symlink_to(a)
    assert main(["dem", "render", str(a), "-o", str(tmp_path / "m.tif")]) == 2
    line = _one_error_line(capsys)
    assert "symbolic link that cannot be followed" in line and str(a) in line
