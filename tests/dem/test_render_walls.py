"""The walls' glued grains in the camera's picture (``granshear dem render --walls draw``).

Hand-made run folders whose LAMMPS inputs are written by granshear's own script
generators (so the wall motion read back is the one a run is given), a data file
with a few wall grains placed by hand, and a dump.  A wall grain must be drawn
exactly as a flowing grain at the position the cell's geometry and the wall's
motion give it (checked against a second folder holding such a grain and no
walls), move with its wall, and never be a row of the truth.
"""

import json
import math

import numpy as np
import pandas as pd
import pytest
import tifffile

from granshear.cli import main
from granshear.dem.config import DENSITY, CellConfig
from granshear.dem.render import Camera, render_run
from granshear.dem.script import DUMP_COLUMNS, SERIES_COLUMNS, Segment, segment_script
from granshear.errors import InputDataError, InvalidParameterError

ANNULAR = CellConfig(geometry="annular", mode="volume", inner_radius=4.0, gap=4.0, lz=6.0,
                     n_grains=10, speed=0.5)
#: steps before the production (the walls have already turned by then) and per dump
EQ_STEPS, DUMP_EVERY, N_FRAMES = 300, 400, 3
CAM = {"px_per_d": 10, "photons": 1e6, "read_noise": 0.0, "blur": 0.0, "supersample": 2}


def _folder(root, config, flow, walls, *, series=None, write_inputs=True):
    """A run folder: ``flow`` (frame -> list of (id, x, y, z)) in the dump, ``walls``
    (list of (id, type, x, y, z)) in cell.data, inputs from ``segment_script``."""
    work = root / "lammps"
    work.mkdir(parents=True)
    n_prod = DUMP_EVERY * len(flow)
    segs = [{"index": 0, "kind": "equilibrate", "steps": EQ_STEPS, "dump_every": 0},
            {"index": 1, "kind": "production", "steps": n_prod, "dump_every": DUMP_EVERY}]
    (work / "state.json").write_text(json.dumps({"config": config.as_dict(), "segments": segs}))
    if write_inputs:
        for s in segs:
            seg = Segment(s["index"], s["kind"], s["steps"], dump_every=s["dump_every"])
            start = "cell.data" if s["index"] == 0 else "seg_0.restart"
            (work / f"in.seg_{s['index']}").write_text(
                segment_script(config, seg, start=start, lammps_seed=1))
    lines = ["hand-made", "", f"{len(walls)} atoms", "3 atom types", "",
             "-9 9 xlo xhi", "-9 9 ylo yhi", f"0 {config.box[1]} zlo zhi", "",
             "Atoms # sphere", ""]
    lines += [f"{i} {t} 1.0 {DENSITY:.12f} {x:.8f} {y:.8f} {z:.8f}" for i, t, x, y, z in walls]
    (work / "cell.data").write_text("\n".join(lines) + "\n")
    if series is None:
        series = np.zeros((5, len(SERIES_COLUMNS)))
        series[:, 0] = np.arange(1, 6) * (EQ_STEPS + n_prod) // 5
        series[:, SERIES_COLUMNS.index("y_bottom")] = (
            config.inner_radius if config.geometry == "annular" else 0.0)
        series[:, SERIES_COLUMNS.index("y_top")] = (
            config.outer_radius if config.geometry == "annular" else config.gap)
    np.savetxt(work / "walls_1.dat", series[series[:, 0] > EQ_STEPS])
    np.savetxt(work / "walls_0.dat", series[series[:, 0] <= EQ_STEPS])
    out = []
    for k, atoms in enumerate(flow):
        out += ["ITEM: TIMESTEP", str(EQ_STEPS + k * DUMP_EVERY), "ITEM: NUMBER OF ATOMS",
                str(len(atoms)), "ITEM: BOX BOUNDS pp pp pp", "-9 9", "-9 9",
                f"0 {config.box[1]}", "ITEM: ATOMS " + " ".join(DUMP_COLUMNS)]
        out += [f"{i} 1 0.5 {x:.9g} {y:.9g} {z:.9g} 0 0 0" for i, x, y, z in atoms]
    (work / "dump_1.txt").write_text("\n".join(out) + "\n")
    return root


def _movie(path):
    return tifffile.imread(path).astype(int)


def test_annular_wall_grains_drawn_where_the_geometry_puts_them(tmp_path):
    """The inner cylinder's grain turns at U about the axis, the outer one stays: each is
    drawn pixel for pixel as a flowing grain would be at the position computed here from
    the configuration (speed, radius, time step), and neither is in the truth."""
    c = ANNULAR
    lz = c.box[1]
    R, Ro = c.inner_radius, c.outer_radius
    z = lz - 0.3
    th0 = 0.4
    walls = [(101, 2, R * math.cos(th0), R * math.sin(th0), z), (102, 3, -Ro, 0.0, z),
             (103, 2, -R, 0.0, lz - 4.0)]  # 103: far below the layer, not drawn at all
    grain = (1, 0.0, 6.0, lz - 0.2)
    flow = [[grain]] * N_FRAMES
    run = _folder(tmp_path / "walls", c, flow, walls)
    cam = Camera(**CAM, walls="draw")
    res = render_run(run, tmp_path / "w.tif", camera=cam)
    # the same frames with the wall grains as flowing grains at the expected positions
    omega = c.speed * c.speed_unit / R
    mimic = []
    for k in range(N_FRAMES):
        th = th0 + omega * c.timestep * (EQ_STEPS + k * DUMP_EVERY)
        mimic.append([grain, (101, R * math.cos(th), R * math.sin(th), z), (102, -Ro, 0.0, z)])
    run2 = _folder(tmp_path / "mimic", c, mimic, [])
    res2 = render_run(run2, tmp_path / "m.tif", camera=Camera(**CAM))
    a, b = _movie(res["movie"]), _movie(res2["movie"])
    assert np.abs(a - b).max() <= 2          # noise: 1e6 photons, one grey level
    # the inner grain moved: U over one dump interval is 2.9 px at 10 px/d
    step_px = c.speed * c.speed_unit * c.timestep * DUMP_EVERY * 10
    assert step_px > 2.5
    d01 = np.abs(a[1] - a[0])
    assert d01.max() > 50                    # something moved between the frames ...
    none = _movie(render_run(run, tmp_path / "n.tif", camera=Camera(**CAM))["movie"])
    assert (np.abs(a - none) > 10).sum() > 100   # ... the walls are in the picture
    # the outer grain at rest: its patch is the same in every frame
    cx, cy = res["geometry"]["center_px"]
    ox = round(cx - Ro * 10)
    patch = a[:, int(cy) - 4:int(cy) + 5, ox - 4:ox + 5]
    assert patch.max() > 100 and np.abs(patch - patch[0]).max() <= 2
    # the truth holds the flowing grain only, with the same rows as without walls
    t = pd.read_csv(res["truth"])
    assert set(t.particle) == {1}
    t2 = pd.read_csv(res2["truth"])
    pd.testing.assert_frame_equal(t.reset_index(drop=True),
                                  t2[t2.particle == 1].reset_index(drop=True))
    side = json.loads((tmp_path / "w.tif.meta.json").read_text())
    assert side["parameters"]["camera"]["walls"] == "draw"
    assert side["diagnostics"]["camera_geometry"]["walls"] == "draw"
    w = side["diagnostics"]["walls"]
    assert w["moves"]["2"][0]["kind"] == "rotate" and w["inputs"] == ["in.seg_0", "in.seg_1"]
    assert w["first_frame"]["2"]["speed"] == pytest.approx(c.speed * c.speed_unit, rel=1e-9)
    assert w["first_frame"]["3"]["speed"] == 0.0


def test_planar_walls_moving_wall_at_u_and_the_loaded_wall_from_the_series(tmp_path):
    """Planar cell under a load: the bottom wall's grain moves at U along x (wrapping
    the period), the top wall's follows the series' wall height (a rigid body free
    along y), read at the centres of the series' averaging windows."""
    c = CellConfig(geometry="planar", mode="pressure", lx=6.0, lz=6.0, n_grains=10,
                   speed=0.5)
    lz, lx = c.box[1], c.box[0]
    z = lz - 0.3
    y_top0 = 5.0
    walls = [(101, 2, 5.5, 0.1, z), (102, 3, 2.0, y_top0, z)]
    grain = (1, 3.0, 2.5, lz - 0.2)
    n_prod = DUMP_EVERY * N_FRAMES
    # the top wall rises at b d per step; a sample at step S is the mean over S-k+1..S
    k, b = 100, 2e-4
    S = k * np.arange(1, (EQ_STEPS + n_prod) // k + 1)
    series = np.zeros((S.size, len(SERIES_COLUMNS)))
    series[:, 0] = S
    series[:, SERIES_COLUMNS.index("y_top")] = y_top0 + b * (S - 0.5 * (k - 1))
    series[:, SERIES_COLUMNS.index("y_bottom")] = 0.1   # the mean y of the wall's grains
    run = _folder(tmp_path / "walls", c, [[grain]] * N_FRAMES, walls, series=series)
    res = render_run(run, tmp_path / "w.tif", camera=Camera(**CAM, walls="draw"))
    U = c.speed * c.speed_unit
    mimic = []
    for f in range(N_FRAMES):
        s = EQ_STEPS + f * DUMP_EVERY
        mimic.append([grain, (101, (5.5 + U * c.timestep * s) % lx, 0.1, z),
                      (102, 2.0, y_top0 + b * s, z)])
    run2 = _folder(tmp_path / "mimic", c, mimic, [], series=series)
    res2 = render_run(run2, tmp_path / "m.tif", camera=Camera(**CAM))
    a, m = _movie(res["movie"]), _movie(res2["movie"])
    assert np.abs(a - m).max() <= 2
    assert b * DUMP_EVERY * 10 > 0.5                     # the top wall rises 0.8 px/frame
    assert U * c.timestep * DUMP_EVERY * 10 > 2.5        # the bottom one moves 2.9 px/frame
    assert set(pd.read_csv(res["truth"]).particle) == {1}
    w = json.loads((tmp_path / "w.tif.meta.json").read_text())["diagnostics"]["walls"]
    assert w["rigid_from_series"] == {"2": "y", "3": "y"}


def test_walls_bad_input(tmp_path, capsys):
    c = ANNULAR
    flow = [[(1, 0.0, 6.0, c.box[1] - 0.2)]] * 2
    wall = [(101, 2, c.inner_radius, 0.0, c.box[1] - 0.3)]
    with pytest.raises(InvalidParameterError, match="walls.*draw"):
        Camera(walls="yes")
    # no inputs: the motion cannot be read, and nothing is written
    run = _folder(tmp_path / "a", c, flow, wall, write_inputs=False)
    with pytest.raises(InputDataError, match="in.seg_0.*--walls none"):
        render_run(run, tmp_path / "x.tif", camera=Camera(walls="draw"))
    assert not list(tmp_path.glob("x*"))
    # --walls none does not need them
    render_run(run, tmp_path / "x.tif", camera=Camera(walls="none"))
    # no data file
    run = _folder(tmp_path / "b", c, flow, wall)
    (run / "lammps" / "cell.data").unlink()
    with pytest.raises(InputDataError, match="cell.data"):
        render_run(run, tmp_path / "y.tif", camera=Camera(walls="draw"))
    # a motion the renderer cannot follow
    run = _folder(tmp_path / "c", c, flow, wall)
    p = run / "lammps" / "in.seg_1"
    p.write_text(p.read_text().replace("move rotate", "move wiggle"))
    with pytest.raises(InputDataError, match="wiggle"):
        render_run(run, tmp_path / "y.tif", camera=Camera(walls="draw"))
    # a drive whose period changes between segments (restart continuation is ambiguous)
    run = _folder(tmp_path / "d", c, flow, wall)
    p = run / "lammps" / "in.seg_1"
    t = p.read_text()
    p.write_text(t.replace("1.0 " + t.split("0.0 0.0 1.0 ")[1].split()[0], "1.0 77"))
    with pytest.raises(InputDataError, match="differently"):
        render_run(run, tmp_path / "y.tif", camera=Camera(walls="draw"))
    # inputs that run fewer steps than state.json says
    run = _folder(tmp_path / "e", c, flow, wall)
    p = run / "lammps" / "in.seg_0"
    p.write_text(p.read_text().replace(f"run {EQ_STEPS}", f"run {EQ_STEPS - 1}"))
    with pytest.raises(InputDataError, match="steps"):
        render_run(run, tmp_path / "y.tif", camera=Camera(walls="draw"))
    assert not list(tmp_path.glob("y*"))
    # the CLI: one line, no traceback, and an unknown choice refused
    run = _folder(tmp_path / "f", c, flow, wall, write_inputs=False)
    assert main(["dem", "render", str(run), "-o", str(tmp_path / "z.tif"), "--walls",
                 "draw", "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "in.seg_0" in err and "--walls none" in err and "Traceback" not in err
    assert main(["dem", "render", str(run), "-o", str(tmp_path / "z.tif"), "--walls",
                 "all"]) != 0
    assert "invalid choice" in capsys.readouterr().err
    assert not list(tmp_path.glob("z*"))


def _restart_positions(engine, work, index):
    """Atom id -> (x, y, z) of the run's restart ``seg_<index>.restart`` (LAMMPS' own)."""
    import subprocess

    subprocess.run([engine.executable, "-restart2data", f"seg_{index}.restart", "end.data",
                    "-nocite", "-log", "none"], cwd=work, capture_output=True, check=True)
    lines = (work / "end.data").read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("Atoms"))
    rows = []
    for ln in lines[i + 2:]:
        if not ln.strip():
            break
        rows.append(ln.split()[:7])
    a = np.array(rows, float)
    return {int(r[0]): r[4:7] for r in a}


@pytest.mark.parametrize("geometry", ["annular", "planar"])
def test_wall_positions_are_lammps_own_at_the_end_of_a_run(tmp_path, geometry):
    """A short LAMMPS run: the walls' grains placed by the renderer's reading of the run at
    its last step are where LAMMPS' final restart has them (to 1e-12 d, the docs' "to the
    last bit": a time step or period rounded on the way would show; the planar top
    wall's height, from the series printed to 6 digits, to 1e-5 d)."""
    from granshear.dem import LammpsNotFoundError, find_engine, run_cell
    from granshear.dem.parse import read_series
    from granshear.dem.walls import read_wall_grains

    try:
        engine = find_engine()
    except LammpsNotFoundError as exc:  # pragma: no cover - depends on the installation
        pytest.skip(f"LAMMPS not available ({exc})")
    if geometry == "annular":
        cfg = CellConfig(geometry="annular", mode="volume", inner_radius=4, gap=5, lz=4,
                         n_grains=500, speed=0.5, segment_time=4, production_time=4,
                         frames=8, min_segments=1, max_segments=1)
    else:
        # constant volume: compacted under the load, the top wall brought to the gap by a
        # move given through a variable, then held
        cfg = CellConfig(n_grains=150, lx=5, lz=5, mode="volume", gap=6.5, speed=0.5,
                         segment_time=4, production_time=4, frames=8, min_segments=1,
                         max_segments=1)
    res = run_cell(cfg, tmp_path / "r", engine=engine, n_blocks=4)
    work = tmp_path / "r" / "lammps"
    segs = json.loads((work / "state.json").read_text())["segments"]
    series = {c: np.concatenate([read_series(work / f"walls_{s['index']}.dat")[c]
                                 for s in segs]) for c in SERIES_COLUMNS}
    w = read_wall_grains(work, segs, geometry=geometry, kind="two_wall", lx=cfg.box[0],
                         series=series)
    end = sum(s["steps"] for s in segs)
    at = w.at(end)
    ref = _restart_positions(engine, work, segs[-1]["index"])
    got = np.column_stack([at["x"], at["y"], at["z"]])
    want = np.array([ref[int(i)] for i in at["id"]])
    if geometry == "planar":
        want[:, 0] = np.mod(want[:, 0], cfg.box[0])
    err = np.abs(got - want)
    err[:, 0] = np.minimum(err[:, 0], cfg.box[0] - err[:, 0]) if geometry == "planar" \
        else err[:, 0]
    moving = at["type"] == 2
    assert err[moving].max() < 1e-12             # measured: 0 (annular), 7e-18 d (planar)
    if geometry == "annular":
        assert err[~moving].max() < 1e-12
        assert w.angle(2, end) > 0.5                       # it did turn
        assert [s["kind"] for s in segs] == ["grow", "equilibrate", "production"]
    else:
        assert err[~moving][:, [0, 2]].max() < 1e-12
        # its height, from the series printed to 6 digits (~6.5 d: 5e-6 d; measured 3e-6)
        assert err[~moving][:, 1].max() < 1e-5
        assert w.shift(2, end)[0] > 1.0                   # it did move
        assert [s["kind"] for s in segs] == ["compact", "approach", "equilibrate",
                                             "production"]
    assert res.segments[-1]["kind"] == "production"


def _spring_config():
    from granshear.dem.gravity import GravityCellConfig

    return GravityCellConfig(lx=5, gap=5, fill_height=5, settle_time=6, segment_time=3,
                             production_time=3, frames=6, min_segments=1, max_segments=1,
                             overlap_target=5e-4, drive="spring", drive_speed=0.5,
                             spring_stiffness=0.5)


@pytest.fixture(scope="module")
def spring_run(tmp_path_factory):
    """A short 'granshear dem gravity' run with the wall on a spring (110 grains, about
    15 s of LAMMPS): (engine, config, run folder)."""
    from granshear.dem import LammpsNotFoundError, find_engine
    from granshear.dem.gravity_run import run_gravity_cell

    try:
        engine = find_engine()
    except LammpsNotFoundError as exc:  # pragma: no cover - depends on the installation
        pytest.skip(f"LAMMPS not available ({exc})")
    cfg = _spring_config()
    run = tmp_path_factory.mktemp("spring") / "g"
    run_gravity_cell(cfg, run, engine=engine, force=True)
    return engine, cfg, run


def test_gravity_wall_positions_are_lammps_own_at_every_segment_end(spring_run):
    """A short 'granshear dem gravity' run with the wall on a spring (110 grains: three
    settling segments with the wall held, a shear and a production segment with it a
    rigid body pulled by the spring): at the end of every segment the renderer's wall
    grains are where LAMMPS' restart has them.  The held wall and the wall at rest to
    1e-12 d, the rigid wall across the flow and vertically to 1e-12 d (measured 5e-15);
    along the flow, where its position is the series' window means (``xcm``, printed to
    6 digits) extrapolated over the last half window, within a fifth of the distance it
    travels in half a window at its largest speed (measured: 0 while held, where the
    series' windows had put it 4e-7 and 1.5e-5 d off before the held span was taken from
    the scripts; then 1e-5 and 2.3e-4 d, 0.06 of that distance, 0.002 px at 10 px/d)."""
    from granshear.dem.gravity_run import read_gravity_series
    from granshear.dem.walls import read_wall_grains

    engine, cfg, run = spring_run
    work = run / "lammps"
    segs = json.loads((work / "state.json").read_text())["segments"]
    parts = [read_gravity_series(work / f"walls_{s['index']}.dat") for s in segs]
    series = {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}
    # the series alone (as runs before the wall's instantaneous record were read)
    w = read_wall_grains(work, segs, geometry="planar", kind="gravity", lx=cfg.lx,
                         series=series)
    assert 2 in w.rigid                                  # the spring's rigid body
    v_max = max(np.abs(p["v_wall"]).max() for p, s in zip(parts, segs)
                if s["kind"] != "settle")
    half_window = 0.5 * cfg.sample_steps * cfg.timestep * v_max
    end = 0
    kinds = []
    for s in segs:
        end += int(s["steps"])
        kinds.append(s["kind"])
        at = w.at(end)
        ref = _restart_positions(engine, work, s["index"])
        got = np.column_stack([at["x"], at["y"], at["z"]])
        want = np.array([ref[int(i)] for i in at["id"]])
        err = np.abs(got - want)
        err[:, 0] = np.abs(np.mod(got[:, 0] - want[:, 0] + 0.5 * cfg.lx, cfg.lx) - 0.5 * cfg.lx)
        moving = at["type"] == 2
        assert err[~moving].max() < 1e-12
        assert err[moving][:, 1:].max() < 1e-12
        if s["kind"] == "settle":
            assert err[moving][:, 0].max() < 1e-12
        else:
            assert err[moving][:, 0].max() < 0.2 * half_window
            assert err[moving][:, 0].max() < 1e-3
    assert kinds[0] == "settle" and kinds[-1] == "production" and "shear" in kinds
    assert w.shift(2, end)[0] > 0.05                      # the spring did pull it


def _dump_positions(path):
    """Step -> atom id -> (x, y, z) of a LAMMPS text dump ``id x y z``."""
    out, lines, i = {}, path.read_text().splitlines(), 0
    while i < len(lines):
        step, n = int(lines[i + 1]), int(lines[i + 3])
        a = np.array([ln.split() for ln in lines[i + 9:i + 9 + n]], float)
        out[step] = {int(r[0]): r[1:4] for r in a}
        i += 9 + n
    return out


def test_gravity_wall_is_lammps_own_at_every_dump_frame(spring_run, tmp_path):
    """The production records the spring-driven wall's instantaneous ``xcm`` at its dump
    steps (``wall_frames_<k>.txt``), and the renderer places the wall from it: at every
    dump frame the wall's grains are where LAMMPS has them, to round-off (1e-12 d;
    measured 8e-15), where the series' window means alone were 1.7e-6 to 2.3e-4 d off.
    LAMMPS' own positions: the production rerun from the shear's restart with a dump of
    the wall's grains (%.17g) added, the flow dump byte for byte the run's.  The movie
    drawn from the record says so in its sidecar; without the record (an older run) it
    is still drawn, from the series."""
    import shutil

    from granshear.dem.gravity import wall_frames_name
    from granshear.dem.gravity_run import read_gravity_series, read_wall_frames
    from granshear.dem.walls import read_wall_grains

    engine, cfg, run = spring_run
    work = run / "lammps"
    segs = json.loads((work / "state.json").read_text())["segments"]
    prod = segs[-1]
    k, every = prod["index"], prod["dump_every"]
    rec = read_wall_frames(work / wall_frames_name(k))
    steps = _dump_steps(work / f"dump_{k}.txt")
    assert rec["step"].astype(int).tolist() == steps and len(steps) == cfg.frames + 1
    # LAMMPS' positions of the wall's grains at those steps
    chk = tmp_path / "check"
    shutil.copytree(work, chk)
    (chk / f"dump_{k}.txt").unlink()
    script = (chk / f"in.seg_{k}").read_text().replace(
        f"run {prod['steps']}", f"dump wcheck moving custom {every} wcheck.txt id x y z\n"
        f"dump_modify wcheck sort id format float %.17g\nrun {prod['steps']}")
    (chk / f"in.seg_{k}").write_text(script)
    engine.run(f"in.seg_{k}", cwd=chk, log_file="log.check", total_steps=prod["steps"])
    assert (chk / f"dump_{k}.txt").read_bytes() == (work / f"dump_{k}.txt").read_bytes()
    lammps = _dump_positions(chk / "wcheck.txt")
    assert sorted(lammps) == steps
    parts = [read_gravity_series(work / f"walls_{s['index']}.dat") for s in segs]
    series = {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}
    errs = {}
    for label, frames in (("record", rec), ("series", None)):
        w = read_wall_grains(work, segs, geometry="planar", kind="gravity", lx=cfg.lx,
                             series=series, frames=frames)
        e = []
        for step in steps:
            at = w.at(step)
            m = at["type"] == 2
            got = np.column_stack([at["x"], at["y"], at["z"]])[m]
            want = np.array([lammps[step][int(i)] for i in at["id"][m]])
            d = got - want
            d[:, 0] = np.mod(d[:, 0] + 0.5 * cfg.lx, cfg.lx) - 0.5 * cfg.lx
            e.append(np.abs(d).max())
        errs[label] = np.array(e)
    assert errs["record"].max() < 1e-12
    assert errs["series"].max() > 1e-5            # the case is exercised (measured 2.3e-4)
    cam = Camera(**CAM, walls="draw")
    render_run(run, tmp_path / "new.tif", camera=cam)
    side = json.loads((tmp_path / "new.tif.meta.json").read_text())["diagnostics"]["walls"]
    assert side["rigid_instantaneous_steps"] == {"2": len(steps)}
    # an older run (no record): drawn from the series, as before
    old = tmp_path / "old"
    shutil.copytree(run, old)
    (old / "lammps" / wall_frames_name(k)).unlink()
    render_run(old, tmp_path / "old.tif", camera=cam)
    side = json.loads((tmp_path / "old.tif.meta.json").read_text())["diagnostics"]["walls"]
    assert side["rigid_instantaneous_steps"] == {}
    assert side["rigid_from_series"] == {"2": "x"}


def _dump_steps(path):
    lines = path.read_text().splitlines()
    return [int(lines[i + 1]) for i, ln in enumerate(lines) if ln == "ITEM: TIMESTEP"]


def test_gravity_walls_stand_above_the_free_surface_and_move_with_the_drive(tmp_path):
    """A planar 'granshear dem gravity' cell: the moving wall's grain (held while the
    grains settle, then driven at U) and the resting wall's, standing above the free
    surface, are drawn as grains at those positions would be, fully lit; they are not
    the surface of the flowing grains (a grain's depth is unchanged) nor in the truth."""
    from granshear.dem.gravity import GravityCellConfig, dump_columns, gravity_cell_script

    cfg = GravityCellConfig(geometry="planar", lx=8.0, gap=6.0, fill_height=4.0,
                            speed=0.2, dump_stress=False)
    cols = dump_columns(cfg)
    settle, every = 500, 2000
    grain = (1, 4.0, 3.0, 3.5)

    def folder(root, flow, walls):
        work = root / "lammps"
        work.mkdir(parents=True)
        segs = [{"index": 0, "kind": "settle", "steps": settle, "dump_every": 0},
                {"index": 1, "kind": "production", "steps": every * len(flow),
                 "dump_every": every}]
        (work / "state.json").write_text(json.dumps({"config": cfg.as_dict(),
                                                     "segments": segs}))
        for s, start in zip(segs, ("cell.data", "seg_0.restart")):
            (work / f"in.seg_{s['index']}").write_text(gravity_cell_script(
                cfg, index=s["index"], kind=s["kind"], steps=s["steps"], start=start,
                lammps_seed=1, dump_every=s["dump_every"]))
        lines = ["hand-made", "", f"{len(walls)} atoms", "4 atom types", "",
                 "0 8 xlo xhi", "-1.5 7.5 ylo yhi", "-1.5 12 zlo zhi", "", "Atoms # sphere", ""]
        lines += [f"{i} {t} 1.0 {DENSITY:.12f} {x} {y} {z}" for i, t, x, y, z in walls]
        (work / "cell.data").write_text("\n".join(lines) + "\n")
        out = []
        for k, atoms in enumerate(flow):
            out += ["ITEM: TIMESTEP", str(settle + k * every), "ITEM: NUMBER OF ATOMS",
                    str(len(atoms)), "ITEM: BOX BOUNDS pp ff mm", "0 8", "-1.5 7.5",
                    "-1.5 12", "ITEM: ATOMS " + " ".join(cols)]
            out += [" ".join(f"{v:.9g}" for v in (i, 1, 0.5, x, y, z, 0, 0, 0))
                    for i, x, y, z in atoms]
        (work / "dump_1.txt").write_text("\n".join(out) + "\n")
        return root

    run = folder(tmp_path / "w", [[grain]] * N_FRAMES, [(101, 2, 2.0, 0.0, 5.5),
                                                        (102, 3, 5.0, 6.0, 5.5),
                                                        (103, 3, 7.0, 6.0, 0.5)])
    res = render_run(run, tmp_path / "w.tif", camera=Camera(**CAM, walls="draw"))
    U, dt = cfg.speed, cfg.timestep
    mimic = [[grain, (101, 2.0 + U * dt * k * every, 0.0, 5.5), (102, 5.0, 6.0, 5.5)]
             for k in range(N_FRAMES)]
    res2 = render_run(folder(tmp_path / "m", mimic, []), tmp_path / "m.tif",
                      camera=Camera(**CAM))
    a, b = _movie(res["movie"]), _movie(res2["movie"])
    assert np.abs(a - b).max() <= 2
    assert U * dt * every * 10 > 1.0             # the wall moves over a px per frame
    t = pd.read_csv(res["truth"])
    assert set(t.particle) == {1}
    t2 = pd.read_csv(res2["truth"])
    pd.testing.assert_frame_equal(t.reset_index(drop=True),
                                  t2[t2.particle == 1].reset_index(drop=True))
    assert t["depth"].to_numpy() == pytest.approx(0.0)   # its own top is its surface


# ------------------------------------------------------------ review (session 21)
@pytest.mark.parametrize("geometry", ["annular", "planar"])
def test_wall_motion_is_the_drive_at_every_step_of_every_segment(tmp_path, geometry):
    """Three segments of unequal length (300, 500, 1200 steps), each re-specifying the
    drive: the inner cylinder's angle (annular) or the moving wall's shift (planar) is
    U t (over R) at every step, inside the first segments as well as the last, from the
    configuration's speed and time step; the other wall does not move.  (A segment that
    started at its predecessor's length instead of the steps summed so far, or a later
    segment counting before it began, gives the right answer only at the end of the run.)"""
    from granshear.dem.walls import read_wall_grains

    if geometry == "annular":
        c = ANNULAR
    else:
        c = CellConfig(geometry="planar", mode="pressure", lx=6.0, lz=6.0, n_grains=10,
                       speed=0.5)
    z = c.box[1] - 0.3
    run = _folder(tmp_path / "r", c, [[(1, 0.0, 6.0, z)]], [(101, 2, c.box[0] / 3, 0.0, z),
                                                            (102, 3, 1.0, 5.0, z)])
    work = run / "lammps"
    lengths = (300, 500, 1200)
    segs = []
    for i, n in enumerate(lengths):
        kind = "production" if i == len(lengths) - 1 else "equilibrate"
        start = "cell.data" if i == 0 else f"seg_{i - 1}.restart"
        (work / f"in.seg_{i}").write_text(segment_script(
            c, Segment(i, kind, n, dump_every=100 if kind == "production" else 0),
            start=start, lammps_seed=1))
        segs.append({"index": i, "kind": kind, "steps": n})
    steps = np.arange(0, sum(lengths) + 1, 50)
    series = {"step": steps.astype(float) + 100, "y_bottom": np.zeros(steps.size),
              "y_top": np.full(steps.size, 5.0)}
    w = read_wall_grains(work, segs, geometry=geometry, kind="two_wall", lx=c.box[0],
                         series=series)
    U = c.speed * c.speed_unit
    for s in steps:
        if geometry == "annular":
            assert w.angle(2, s) == pytest.approx(U / c.inner_radius * c.timestep * s,
                                                  rel=1e-9, abs=1e-15)
            assert w.angle(3, s) == 0.0
        else:
            assert w.shift(2, s)[0] == pytest.approx(U * c.timestep * s, rel=1e-9,
                                                     abs=1e-15)
            assert w.shift(3, s)[0] == 0.0


def test_a_frame_before_the_first_production_window_uses_the_whole_runs_series(tmp_path):
    """The loaded top wall's height at the first frame (step 300, before the centre of
    the production's first averaging window, 350.5) is the series of the whole run
    interpolated at the windows' centres (the equilibration's last sample on one side),
    not an extrapolation of the production's samples: a wall that moves unevenly
    (0.02 d sin(step / 150)) tells them apart by ~1e-3 d."""
    c = CellConfig(geometry="planar", mode="pressure", lx=6.0, lz=6.0, n_grains=10,
                   speed=0.5)
    z = c.box[1] - 0.3
    k = 100
    S = k * np.arange(1, (EQ_STEPS + DUMP_EVERY * N_FRAMES) // k + 1)
    y_top = 5.0 + 0.02 * np.sin(S / 150.0)
    series = np.zeros((S.size, len(SERIES_COLUMNS)))
    series[:, 0] = S
    series[:, SERIES_COLUMNS.index("y_top")] = y_top
    series[:, SERIES_COLUMNS.index("y_bottom")] = 0.1
    run = _folder(tmp_path / "r", c, [[(1, 3.0, 2.5, c.box[1] - 0.2)]] * N_FRAMES,
                  [(101, 2, 5.5, 0.1, z), (102, 3, 2.0, 5.0, z), (103, 3, 4.0, 5.0, z)],
                  series=series)
    render_run(run, tmp_path / "w.tif", camera=Camera(**CAM, walls="draw"))
    w = json.loads((tmp_path / "w.tif.meta.json").read_text())["diagnostics"]["walls"]
    centres = S - 0.5 * (k - 1)
    want = float(np.interp(EQ_STEPS, centres, y_top))
    prod = S > EQ_STEPS
    extrapolated = y_top[prod][0] + (y_top[prod][1] - y_top[prod][0]) * (
        EQ_STEPS - centres[prod][0]) / k
    assert abs(want - extrapolated) > 5e-4                 # the case is exercised
    assert w["first_frame"]["3"]["position_d"] == pytest.approx(want, abs=1e-9)


def test_a_wall_grain_above_a_flowing_one_hides_part_of_it(tmp_path):
    """Z-buffered with the flowing grains: the outer wall's grain 0.3 d below the top
    lies over a flowing grain 0.6 d beside it and 0.5 d deeper, and hides part of it,
    pixel for pixel as a flowing grain in its place would (the truth's visible fraction
    of the flowing grain falls below 1 and is the one of that picture); without the
    walls the flowing grain is fully visible."""
    c = ANNULAR
    lz, Ro = c.box[1], c.outer_radius
    z = lz - 0.3
    grain = (1, -Ro + 0.6, 0.0, z - 0.5)
    run = _folder(tmp_path / "w", c, [[grain]] * 2, [(102, 3, -Ro, 0.0, z)])
    res = render_run(run, tmp_path / "w.tif", camera=Camera(**CAM, walls="draw"))
    mimic = _folder(tmp_path / "m", c, [[grain, (102, -Ro, 0.0, z)]] * 2, [])
    res2 = render_run(mimic, tmp_path / "m.tif", camera=Camera(**CAM))
    none = render_run(run, tmp_path / "n.tif", camera=Camera(**CAM))
    assert np.abs(_movie(res["movie"]) - _movie(res2["movie"])).max() <= 2
    t, t2, tn = (pd.read_csv(r["truth"]) for r in (res, res2, none))
    v = t.loc[t.particle == 1, "visible"].to_numpy()
    assert (v < 0.9).all() and (tn.loc[tn.particle == 1, "visible"] == 1.0).all()
    np.testing.assert_allclose(v, t2.loc[t2.particle == 1, "visible"], rtol=1e-12)
