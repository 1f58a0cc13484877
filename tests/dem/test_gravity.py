"""The experiment's cell in particles: frictional grains under gravity, free surface."""

import math

import numpy as np
import pytest

from granshear.dem.gravity import (
    FULL_EXPERIMENT,
    GravityCellConfig,
    build_gravity_packing,
    gravity_cell_script,
)
from granshear.errors import InputDataError, InvalidParameterError

from .test_smoke import needs_lammps


@pytest.mark.parametrize("kw, word", [
    ({"geometry": "box"}, "geometry"), ({"drive": "motor"}, "drive"),
    ({"friction": -0.1}, "friction"), ({"restitution": 0.0}, "restitution"),
    ({"gravity": 0.0}, "gravity"), ({"gravity": 1.5}, "gravity"),
    ({"fill_height": float("nan")}, "fill_height"), ({"gap": 2.0}, "gap"),
    ({"lx": 3.0}, "lx"), ({"stiffness": -1.0}, "stiffness"),
    ({"overlap_target": 0.1}, "overlap_target"), ({"speed": float("inf")}, "speed"),
    ({"spring_stiffness": 0.0}, "spring_stiffness"),
])
def test_config_rejects(kw, word):
    with pytest.raises(InvalidParameterError, match=word):
        GravityCellConfig(**kw)


def test_grain_count_fills_the_height_at_the_assumed_packing():
    c = GravityCellConfig(lx=20, gap=16, fill_height=20, polydispersity=0.2)
    vol = c.n_grains * math.pi / 6 * (1 + 0.2**2)   # <d^3> of the uniform law
    assert vol / (20 * 15 * 20) == pytest.approx(0.60, rel=1e-3)
    assert 6500 < c.n_grains < 7500                    # the issue's ~7000-grain slab
    full = GravityCellConfig(**FULL_EXPERIMENT)
    assert 3.0e5 < full.n_grains < 3.6e5


def test_default_stiffness_from_the_floor_pressure():
    c = GravityCellConfig(fill_height=20)
    p_floor = 0.6 * 6 / math.pi * 20
    assert c.stiffness_value == pytest.approx(p_floor / 6e-5)
    assert c.contact_model()["expected_mean_overlap_at_floor"] == pytest.approx(6e-5)
    assert GravityCellConfig(stiffness=1e4).stiffness_value == 1e4


@pytest.mark.parametrize("geometry", ["planar", "annular"])
def test_packing_has_no_overlaps_and_closed_walls(rng, geometry):
    c = GravityCellConfig(geometry=geometry, lx=6, gap=6, fill_height=6, inner_radius=5)
    p = build_gravity_packing(c, rng)
    flow = p.types == 1
    assert flow.sum() == c.n_grains
    x, d = p.positions, p.diameters
    lx = c.lx_lattice if geometry == "planar" else None
    dx = x[flow][:, None, :] - x[None, :, :]
    if lx:
        dx[..., 0] -= lx * np.round(dx[..., 0] / lx)
    r = np.linalg.norm(dx, axis=-1)
    touch = 0.5 * (d[flow][:, None] + d[None, :])
    np.fill_diagonal(r[:, :flow.sum()], np.inf)
    assert (r >= touch - 1e-9).all()
    # every grain starts below the top of the walls, above the floor
    wall_top = x[p.types == 2][:, 2].max()
    assert x[flow][:, 2].max() + 0.5 * d[flow].max() < wall_top
    assert x[flow][:, 2].min() - 0.5 * d[flow].max() > x[p.types == 4][:, 2].max() - 0.5
    # no hole in a wall or the floor through which the smallest grain could pass:
    # every point of the wall/floor sheets is within (1 + d_min)/2 of a glued grain centre
    glued = x[p.types >= 2]
    dmin = 1 - c.polydispersity
    rng2 = np.random.default_rng(1)
    if geometry == "planar":
        probe = np.column_stack([rng2.uniform(0, lx, 400), np.zeros(400),
                                 rng2.uniform(0, 6, 400)])           # moving wall plane
        floor = np.column_stack([rng2.uniform(0, lx, 400), rng2.uniform(0.5, 5.5, 400),
                                 np.zeros(400)])
        probe = np.vstack([probe, floor])
    else:
        th = rng2.uniform(0, 2 * np.pi, 400)
        probe = np.column_stack([5 * np.cos(th), 5 * np.sin(th), rng2.uniform(0, 6, 400)])
    dd = probe[:, None, :] - glued[None, :, :]
    if lx:
        dd[..., 0] -= lx * np.round(dd[..., 0] / lx)
    nearest = np.linalg.norm(dd, axis=-1).min(axis=1)
    assert nearest.max() < 0.5 * (1 + dmin) + c.roughness


def test_scripts_have_the_frictional_contact_gravity_and_drive():
    c = GravityCellConfig(friction=0.2, gravity=0.8)
    s = gravity_cell_script(c, index=1, kind="shear", steps=100, start="seg_0.restart",
                            lammps_seed=1)
    kn = c.stiffness_value
    assert f"tangential linear_history {2 / 7 * kn:.10g} 1.0 0.2" in s
    assert "fix weight flow gravity 0.8 vector 0.0 0.0 -1.0" in s
    assert "fix drive moving move linear 1 0.0 0.0" in s
    assert "boundary p f m" in s  # free top surface
    sp = gravity_cell_script(c.with_(drive="spring"), index=1, kind="shear", steps=100,
                             start="seg_0.restart", lammps_seed=1)
    assert "addforce v_fatom" in sp and "rigid single force * on off off" in sp
    # the first driven segment records the spring's anchor; later ones reuse it (the spring
    # is not relaxed again at each segment's start)
    assert "print \"${xstart} ${t0}\" file spring_anchor.txt" in sp
    later = gravity_cell_script(c.with_(drive="spring"), index=2, kind="production",
                                steps=100, start="seg_1.restart", lammps_seed=1,
                                spring_anchor=(3.25, 41.5))
    assert "variable xstart equal 3.25" in later and "variable t0 equal 41.5" in later
    assert "$(xcm" not in later and "spring_anchor.txt" not in later
    settle = gravity_cell_script(c, index=0, kind="settle", steps=100, start="cell.data",
                                 lammps_seed=1)
    assert "fix hold_moving moving move linear 0.0 0.0 0.0" in settle
    with pytest.raises(InvalidParameterError, match="planar"):
        gravity_cell_script(c.with_(drive="spring", geometry="annular"), index=1,
                            kind="shear", steps=10, start="x", lammps_seed=1)


SMALL = dict(lx=5, gap=5, fill_height=5, settle_time=6, segment_time=3, production_time=3,
             frames=6, min_segments=1, max_segments=1, overlap_target=5e-4)


@needs_lammps
def test_spring_driven_wall_obeys_newton(tmp_path):
    """The recorded spring force, contact force and wall velocity satisfy
    ``M dv/dt = F_spring - F_shear`` (signs as documented), integrated over the run."""
    from granshear.dem.gravity_run import read_gravity_series, run_gravity_cell

    c = GravityCellConfig(**SMALL, drive="spring", drive_speed=0.5, spring_stiffness=0.5)
    s = run_gravity_cell(c, tmp_path, force=True)
    prod = [x for x in s["segments"] if x["kind"] == "production"][0]
    ser = read_gravity_series(tmp_path / "lammps" / f"walls_{prod['index']}.dat")
    p = build_gravity_packing(c, np.random.default_rng(c.seed))
    M = float((p.types == 2).sum())          # unit-mass glued grains
    dt = c.timestep * c.sample_steps
    # ave/time with Nevery = 1 averages each quantity over the sample interval;
    # compare the change of velocity with the averaged net force, interval by interval
    net = ser["f_spring"] - ser["f_shear"]
    dv = np.diff(ser["v_wall"])
    impulse = 0.5 * (net[1:] + net[:-1]) * dt
    assert np.sum(np.abs(impulse)) > 0
    # the trapezoid of interval means approximates the impulse: compare the cumulative sums
    err = np.abs(np.cumsum(dv) - np.cumsum(impulse) / M).max()
    scale = np.abs(np.cumsum(impulse) / M).max() + np.abs(ser["v_wall"]).max()
    assert err < 0.1 * scale
    # the spring's far end has moved: the spring force is K (V t - displacement) > 0 on average
    assert np.mean(ser["f_spring"]) > 0
    # the spring carries over from the shear segment into production: its force changes by
    # at most K |V - v| per sample interval, not back to 0 (a relaxed spring)
    shear = [x for x in s["segments"] if x["kind"] == "shear"][-1]
    prev = read_gravity_series(tmp_path / "lammps" / f"walls_{shear['index']}.dat")
    K = c.spring_total
    jump = abs(ser["f_spring"][0] - prev["f_spring"][-1])
    vmax = max(np.abs(prev["v_wall"]).max(), np.abs(ser["v_wall"]).max())
    assert jump <= 2 * K * (c.drive_speed + vmax) * dt
    assert abs(prev["f_spring"][-1]) > 5 * jump


@needs_lammps
def test_gravity_cli_run_and_reduction(tmp_path, capsys):
    import json

    from granshear.cli import main

    out = tmp_path / "run"
    args = ["dem", "gravity", str(out), "--lx", "5", "--gap", "5", "--fill-height", "5",
            "--settle-time", "6", "--segment-time", "3", "--production-time", "3",
            "--frames", "6", "--min-segments", "1", "--max-segments", "1",
            "--overlap-target", "5e-4", "--speed", "0.5", "--quiet"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "wall friction" in text
    side = json.loads((out / "gravity_profiles.csv.meta.json").read_text())
    d = side["diagnostics"]
    assert d["contact_model"]["tangential"] == "linear_history"
    assert d["contact_model"]["mu_p"] == 0.2
    assert 0.05 < d["friction"] < 1.5
    assert d["wall_speed_mean"] == pytest.approx(0.5, rel=1e-6)
    import pandas as pd
    t = pd.read_csv(out / "gravity_profiles.csv")
    assert set(t["layer"]) == {"top", "bulk"}
    top = t[t["layer"] == "top"].dropna(subset=["V"])
    # the flow is driven by the wall at y = 0: the bin next to it moves fastest
    assert top["V"].iloc[0] == top["V"].max()
    # resuming a finished run with another configuration is refused
    assert main([*args[:-1], "--friction", "0.4", "--resume", "--quiet"]) == 2


def test_production_dumps_carry_the_contact_stress_when_asked():
    from granshear.dem.gravity import GRAVITY_DUMP_COLUMNS, STRESS_DUMP_COLUMNS, dump_columns

    c = GravityCellConfig(dump_stress=True)
    s = gravity_cell_script(c, index=3, kind="production", steps=100, start="seg_2.restart",
                            lammps_seed=1, dump_every=10)
    assert "compute sa flow stress/atom NULL pair" in s
    assert "dump frames flow custom 10 dump_3.txt " + " ".join(
        GRAVITY_DUMP_COLUMNS + STRESS_DUMP_COLUMNS) in s
    plain = gravity_cell_script(c.with_(dump_stress=False), index=3, kind="production",
                                steps=100, start="seg_2.restart", lammps_seed=1,
                                dump_every=10)
    assert "stress/atom" not in plain and dump_columns(c.with_(dump_stress=False)) == \
        GRAVITY_DUMP_COLUMNS
    # shear segments dump nothing, with or without stresses
    assert "stress/atom" not in gravity_cell_script(c, index=2, kind="shear", steps=100,
                                                    start="seg_1.restart", lammps_seed=1)


def test_planar_production_records_the_moving_wall_at_its_dump_steps(tmp_path):
    """The planar production prints the moving wall's instantaneous xcm and vcm at the
    dump's interval (the renderer's exact wall positions; a LAMMPS run checks them in
    test_render_walls); the annular cell (a scripted rotation) and the shear segments
    do not; a record of the wrong shape is refused by name."""
    from granshear.dem.gravity_run import read_wall_frames

    c = GravityCellConfig(drive="spring")
    s = gravity_cell_script(c, index=3, kind="production", steps=100, start="seg_2.restart",
                            lammps_seed=1, dump_every=10, spring_anchor=(1.0, 2.0))
    assert ('fix wall_frames all print 10 "$(step) $(xcm(moving,x):%.17g) '
            '$(vcm(moving,x):%.17g)" file wall_frames_3.txt screen no') in s
    assert s.index("fix wall_frames") < s.index("run 100")
    for other in (c.with_(drive="speed", geometry="annular"), c):
        kind = "production" if other.geometry == "annular" else "shear"
        assert "wall_frames" not in gravity_cell_script(
            other, index=2, kind=kind, steps=100, start="seg_1.restart", lammps_seed=1,
            dump_every=10 if kind == "production" else 0, spring_anchor=(1.0, 2.0))
    good = tmp_path / "wall_frames_3.txt"
    good.write_text("# step x_wall v_wall\n10 2.5 0.125\n")
    rec = read_wall_frames(good)
    assert rec["step"].tolist() == [10.0] and rec["x_wall"].tolist() == [2.5]
    bad = tmp_path / "bad.txt"
    bad.write_text("# step x_wall v_wall\n10 2.5\n")
    with pytest.raises(InputDataError, match="2 columns, expected 3"):
        read_wall_frames(bad)


@pytest.mark.parametrize("geometry, n", [("planar", 2), ("planar", 4), ("annular", 2),
                                         ("annular", 4)])
def test_mpi_grid_never_splits_the_vertical(geometry, n):
    from granshear.dem.gravity_run import gravity_processor_grid

    c = GravityCellConfig(geometry=geometry, fill_height=40, inner_radius=20)
    px, py, pz = gravity_processor_grid(c, n)
    assert pz == 1 and px * py == n
    assert gravity_processor_grid(c, 1) is None
