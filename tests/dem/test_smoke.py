"""The whole chain with LAMMPS: input, run, parse, profiles, sidecar (a few seconds).

Skipped, with the reason, when the ``dem`` extra (the ``lmp`` executable) is absent.
"""

import json
import math
import subprocess

import numpy as np
import pytest

from granshear.cli import main
from granshear.dem import CellConfig, LammpsNotFoundError, find_engine
from granshear.dem.profiles import PROFILE_COLUMNS
from granshear.dem.script import _contact

try:
    ENGINE = find_engine()
    WHY = ""
except LammpsNotFoundError as exc:  # pragma: no cover - depends on the installation
    ENGINE, WHY = None, f"LAMMPS not available ({exc}); pip install 'granshear[dem]'"

needs_lammps = pytest.mark.skipif(ENGINE is None, reason=WHY or "LAMMPS not available")


def _mpirun():
    """The launcher find_engine(nprocs=2) would use, if it exists (else None)."""
    if ENGINE is None:
        return None
    import shutil
    from pathlib import Path

    beside = Path(ENGINE.executable).parent / "mpirun"
    return str(beside) if beside.exists() else shutil.which("mpirun")


needs_mpirun = pytest.mark.skipif(_mpirun() is None,
                                  reason="no mpirun beside lmp or on PATH (lammps[mpi] wheel)")

SMALL = ["--grains", "150", "--lx", "5", "--lz", "5", "--segment-time", "4",
         "--production-time", "4", "--frames", "8", "--min-segments", "1",
         "--max-segments", "1", "--blocks", "4", "--quiet"]


def _collide(tmp_path, cfg, v0=0.5):
    script = "\n".join([
        "units lj", "atom_style sphere", "atom_modify map array", "boundary f f f",
        "region box block -5 5 -5 5 -5 5", "create_box 1 box",
        "create_atoms 1 single -1 0 0", "create_atoms 1 single 1 0 0",
        "set atom 1 diameter 0.8 density 1.909859", "set atom 2 diameter 1.2 density 1.909859",
        "velocity all set 0 0 0", f"set atom 1 vx {v0}", "comm_modify vel yes",
        _contact(cfg).strip(), "fix 1 all nve/sphere", f"timestep {cfg.timestep}",
        "variable v1 equal vx[1]", "variable v2 equal vx[2]",
        f"run {round(3.0 / v0 / cfg.timestep)}", 'print "VEL ${v1} ${v2}"'])
    (tmp_path / "in.coll").write_text(script + "\n")
    out = subprocess.run([ENGINE.executable, "-in", "in.coll", "-log", "none"], cwd=tmp_path,
                         capture_output=True, text=True, check=True).stdout
    v1, v2 = (float(v) for v in next(ln for ln in out.splitlines()
                                     if ln.startswith("VEL")).split()[1:])
    m1, m2 = 0.8**3, 1.2**3
    assert m1 * v1 + m2 * v2 == pytest.approx(m1 * v0, rel=1e-9)  # momentum
    return (v2 - v1) / v0


@needs_lammps
@pytest.mark.parametrize("steps, tol", [(20, 0.03), (200, 0.003)])
def test_binary_collision_has_the_requested_restitution(tmp_path, steps, tol):
    """Exact in the limit of small steps; the default 20 steps per contact costs <= 3%.

    (Measured: 0.691 and 0.718 for e = 0.7 at v = 0.5 and 1, 0.7002 at 250 steps.)
    """
    cfg = CellConfig(restitution=0.7, stiffness=1000.0, steps_per_contact=steps)
    assert _collide(tmp_path, cfg) == pytest.approx(0.7, rel=tol)


@needs_lammps
def test_smoke_run_cli(tmp_path, capsys):
    out = tmp_path / "run"
    # --resume on a folder with no run starts one, and says so (queue scripts rely on it)
    assert main(["dem", "run", str(out), "--speed", "0.5", "--resume", *SMALL]) == 0
    captured = capsys.readouterr()
    assert "sigma/P" in captured.out
    assert "nothing to resume" in captured.err
    import pandas as pd

    prof = pd.read_csv(out / "profiles.csv")
    assert list(prof.columns) == list(PROFILE_COLUMNS)
    side = json.loads((out / "profiles.csv.meta.json").read_text())
    diag = side["diagnostics"]
    assert side["parameters"]["n_grains"] == 150 and side["parameters"]["speed"] == 0.5
    assert diag["engine"]["version"] and "GRANULAR" in diag["engine"]["packages"]
    assert [s["kind"] for s in diag["segments"]] == ["equilibrate", "production"]
    assert all(s["wallclock_s"] > 0 for s in diag["segments"])
    st = diag["stresses"]
    # load applied to the top wall is P = 1; the wall is in (time-averaged) balance
    assert st["p_top"] == pytest.approx(1.0, abs=0.2)
    assert math.isfinite(st["sigma"]) and st["gap"] > 3
    assert np.isfinite(prof["V"].iloc[1:-1]).all() and (prof["phi"].iloc[1:-1] > 0.3).all()
    walls = pd.read_csv(out / "walls.csv")
    assert {"segment", "time", "sigma_bottom", "y_top"} <= set(walls.columns)
    assert (out / "walls.csv.meta.json").exists()
    assert (out / "lammps" / "seg_1.restart").exists()
    # no overwrite without --force (exit code 2 with a message)
    assert main(["dem", "run", str(out), "--speed", "0.5", *SMALL]) == 2
    assert "--force" in capsys.readouterr().err
    # a finished run resumes without running LAMMPS again
    side_time = side["diagnostics"]["segments"][-1]["wallclock_s"]
    assert main(["dem", "run", str(out), "--speed", "0.5", "--resume", "--force", *SMALL]) == 0
    side2 = json.loads((out / "profiles.csv.meta.json").read_text())
    assert side2["diagnostics"]["segments"][-1]["wallclock_s"] == side_time
    # the constitutive reduction runs on it
    assert main(["dem", "study", "constitutive", str(tmp_path / "c"), str(out),
                 "--wall-margin", "1"]) == 0
    assert (tmp_path / "c" / "constitutive.csv").exists()


@needs_lammps
@needs_mpirun
def test_smoke_constant_volume_under_mpi(tmp_path):
    from granshear.dem import run_cell

    cfg = CellConfig(n_grains=150, lx=5, lz=5, mode="volume", gap=6.5, speed=0.5,
                     segment_time=4, production_time=4, frames=8, min_segments=1,
                     max_segments=1)
    eng = find_engine(nprocs=2)
    res = run_cell(cfg, tmp_path / "v", engine=eng, n_blocks=4)
    assert res.stresses["gap"] == pytest.approx(6.5, abs=1e-4)  # series printed to 6 digits
    assert [s["kind"] for s in res.segments] == ["compact", "approach", "equilibrate",
                                                 "production"]
    assert res.engine["nprocs"] == 2
    line = next(ln for ln in (tmp_path / "v" / "lammps" / "in.seg_0").read_text().splitlines()
                if ln.startswith("processors"))
    assert np.prod([int(v) for v in line.split()[1:]]) == 2
    log = (tmp_path / "v" / "lammps" / "log.seg_3").read_text()
    assert "on 2 procs" in log


@needs_lammps
def test_smoke_annular(tmp_path):
    from granshear.dem import run_cell

    cfg = CellConfig(geometry="annular", mode="volume", inner_radius=4, gap=5, lz=4,
                     n_grains=500, speed=0.5, segment_time=4, production_time=4, frames=8,
                     min_segments=1, max_segments=1)
    res = run_cell(cfg, tmp_path / "a", n_blocks=4)
    assert [s["kind"] for s in res.segments] == ["grow", "equilibrate", "production"]
    t = res.profiles.table
    # grains grown to their diameters: mid-gap packing is dense
    assert t["phi"].iloc[1:-1].min() > 0.45
    assert t["V"].iloc[0] > t["V"].iloc[-1]  # sheared by the inner cylinder
    assert res.stresses["p"] > 0 and math.isfinite(res.stresses["torque_balance"])
    # the experiment's profile code on the same frames (camera view, chord steps):
    # the mean velocity agrees with the per-atom one within 3 combined standard errors
    # plus 0.01 U (tolerance for the chord-vs-arc and step-averaging difference)
    import pandas as pd

    cam = pd.read_csv(tmp_path / "a" / "camera_profiles.csv")
    both = cam.merge(t[["y", "V", "V_err"]], on="y")
    assert len(both) == len(t)
    tol = 3 * np.hypot(both["v_err"], both["V_err"]) + 0.01 * cfg.speed
    assert np.all(np.abs(both["v"] - both["V"]) <= tol)
    side = json.loads((tmp_path / "a" / "camera_profiles.csv.meta.json").read_text())
    assert side["diagnostics"]["measure_metadata"]["geometry"]
    assert side["diagnostics"]["against_profiles_csv"]["bins"] == len(t)


@needs_lammps
@pytest.mark.slow
def test_runs_are_deterministic_for_a_seed(tmp_path, capsys):
    """docs/validation.md: "runs are deterministic for a given seed".  Two runs of the
    small cell with the same seed give identical profile and wall tables (every
    column, every digit written); a different seed gives different ones (so the check
    can fail)."""
    import pandas as pd

    def run(name, seed):
        out = tmp_path / name
        assert main(["dem", "run", str(out), "--speed", "0.5", "--seed", str(seed),
                     *SMALL]) == 0
        return pd.read_csv(out / "profiles.csv"), pd.read_csv(out / "walls.csv")

    a, b, c = run("a", 7), run("b", 7), run("c", 8)
    pd.testing.assert_frame_equal(a[0], b[0], check_exact=True)
    pd.testing.assert_frame_equal(a[1], b[1], check_exact=True)
    assert not a[0]["V"].equals(c[0]["V"])
