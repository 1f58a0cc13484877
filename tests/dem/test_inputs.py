"""Input writer, configuration and MPI grid: no LAMMPS needed."""

import math

import numpy as np
import pytest

from granshear.dem import CellConfig, Segment, build_packing, data_file, processor_grid, segment_script
from granshear.errors import InvalidParameterError


@pytest.mark.parametrize("kw, word", [
    ({"mode": "volume"}, "gap"),
    ({"restitution": 0.0}, "restitution"),
    ({"restitution": 1.2}, "restitution"),
    ({"polydispersity": 0.6}, "polydispersity"),
    ({"steps_per_contact": 5}, "steps_per_contact"),
    ({"mode": "shear"}, "mode"),
    ({"geometry": "annular"}, "annular"),
    ({"lx": 2.0}, "lx"),
    ({"speed": -1.0}, "speed"),
    ({"n_grains": 3}, "n_grains"),
    ({"min_segments": 3, "max_segments": 2}, "max_segments"),
])
def test_config_rejects(kw, word):
    with pytest.raises(InvalidParameterError, match=word):
        CellConfig(**kw)


def test_contact_time_is_that_of_the_damped_oscillator():
    c = CellConfig(restitution=0.8, stiffness=2000.0, polydispersity=0.1)
    m_eff = 0.9**3 / 2
    gamma = -2 * math.log(0.8) / c.contact_time  # e = exp(-gamma t_c / 2)
    omega = math.sqrt(2000.0 / m_eff - gamma**2 / 4)
    assert c.contact_time == pytest.approx(math.pi / omega, rel=1e-12)
    assert c.timestep == pytest.approx(c.contact_time / 20)


def test_speed_unit_is_rho0_of_the_equation_of_state():
    c = CellConfig(restitution=0.9, phi_c=0.637)
    rho_c = 6 * 0.637 / math.pi
    assert c.speed_unit == pytest.approx((1.9 * math.pi / 3 * rho_c**2) ** -0.5)


def test_packing_has_no_overlaps_and_two_wall_monolayers(rng):
    c = CellConfig(n_grains=400, lx=7, lz=7, polydispersity=0.25)
    p = build_packing(c, rng)
    flow = p.types == 1
    assert flow.sum() == 400
    d = p.diameters[flow]
    assert d.min() >= 0.75 and d.max() <= 1.25
    lx, lz, nx, nrows = c.box
    assert (p.types == 2).sum() == nx * nrows == (p.types == 3).sum()
    assert nrows % 2 == 0  # periodic hexagonal lattice
    x = p.positions
    # minimum-image distances of all pairs
    dx = x[:, None, :] - x[None, :, :]
    dx[..., 0] -= lx * np.round(dx[..., 0] / lx)
    dx[..., 2] -= lz * np.round(dx[..., 2] / lz)
    r = np.linalg.norm(dx, axis=-1)
    contact = 0.5 * (p.diameters[:, None] + p.diameters[None, :])
    both_wall = (p.types[:, None] > 1) & (p.types[None, :] > 1)
    off = ~np.eye(p.n, dtype=bool) & ~both_wall
    assert np.all(r[off] > contact[off])
    (x0, x1), (y0, y1), (z0, z1) = p.box
    assert np.all((x[:, 0] >= x0) & (x[:, 0] < x1) & (x[:, 2] >= z0) & (x[:, 2] < z1))
    assert np.all((x[:, 1] > y0) & (x[:, 1] < y1))
    wall_y = x[p.types == 2, 1]
    assert np.abs(wall_y).max() <= c.roughness


def test_data_file_lists_every_grain(rng):
    c = CellConfig(n_grains=50, lx=5, lz=5)
    p = build_packing(c, rng)
    text = data_file(p)
    assert f"{p.n} atoms" in text and "3 atom types" in text
    atoms = text.split("Atoms # sphere")[1].split()
    assert len(atoms) == 7 * p.n
    assert float(atoms[3]) == pytest.approx(6 / math.pi)  # density: m = d^3


def test_pressure_script():
    c = CellConfig(n_grains=100, lx=5, lz=5, speed=0.5, restitution=0.8)
    s = segment_script(c, Segment(0, "equilibrate", 1000), start="cell.data", lammps_seed=7)
    assert "read_data cell.data" in s
    assert "pair_coeff * * hooke 1000 0.8 damping coeff_restitution" in s
    assert "linear_nohistory 0.0 0.0" in s  # frictionless
    assert f"fix drive bottom move linear {0.5 * c.speed_unit:.10g} 0.0 0.0" in s
    assert "fix wall top rigid single force * off on off torque * off off off" in s
    assert "fix load top addforce" in s and "dump" not in s
    assert "velocity flow create" in s
    assert s.rstrip().endswith("write_restart seg_0.restart")
    assert "processors" not in s


def test_volume_production_script_with_friction_body_force_and_mpi():
    c = CellConfig(n_grains=100, lx=5, lz=5, mode="volume", gap=8.0, friction=0.3,
                   body_force=0.01)
    s = segment_script(c, Segment(3, "production", 1000, dump_every=50),
                       start="seg_2.restart", lammps_seed=7, processors=(2, 1, 1))
    assert "read_restart seg_2.restart" in s and "processors 2 1 1" in s
    assert "tangential linear_history" in s and " 0.3" in s
    assert "fix body flow gravity 0.01 vector 0.0 1.0 0.0" in s
    assert "rigid" not in s and "fix hold top move linear 0.0 0.0 0.0" in s
    assert "dump frames flow custom 50 dump_3.txt id type radius x y z vx vy vz" in s
    assert "velocity flow create" not in s
    a = segment_script(c, Segment(1, "approach", 1000, approach_steps=400), start="seg_0.restart",
                       lammps_seed=7)
    assert "variable vshift equal (8-(c_yt-c_yb))/" in a and "run 400" in a and "run 600" in a


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 8, 12])
def test_processor_grid_fills_every_rank(n):
    px, py, pz = processor_grid(n, 20.0, 20.0, 20.0)
    assert px * py * pz == n
    assert 20 / px >= 2.5 and 20 / pz >= 2.5 and 20 / py >= 4


def test_processor_grid_refuses_thin_domains():
    with pytest.raises(InvalidParameterError, match="ranks"):
        processor_grid(64, 5.0, 5.0, 5.0)


def test_annular_packing_fits_between_the_cylinders(rng):
    c = CellConfig(geometry="annular", mode="volume", inner_radius=5, gap=6, lz=5,
                   n_grains=1300)
    p = build_packing(c, rng)
    assert p.growth > 1  # shrunk to fit, grown in the first segment
    flow = p.types == 1
    r = np.hypot(p.positions[:, 0], p.positions[:, 1])
    a = 0.5 * p.diameters
    assert np.all(r[flow] - a[flow] > 5 + c.roughness + 0.5)
    assert np.all(r[flow] + a[flow] < 11 - c.roughness - 0.5)
    assert np.abs(r[p.types == 2] - 5).max() <= c.roughness
    assert np.abs(r[p.types == 3] - 11).max() <= c.roughness
    f = p.positions[flow]
    dx = f[:, None, :] - f[None, :, :]
    lz = c.box[1]
    dx[..., 2] -= lz * np.round(dx[..., 2] / lz)
    dist = np.linalg.norm(dx, axis=-1) + 10 * np.eye(len(f))
    assert np.all(dist > a[flow][:, None] + a[flow][None, :])


def test_annular_script_rotates_the_inner_cylinder():
    c = CellConfig(geometry="annular", mode="volume", inner_radius=5, gap=6, lz=5,
                   n_grains=1300, speed=0.5)
    s = segment_script(c, Segment(0, "grow", 1000, growth=1.3), start="cell.data",
                       lammps_seed=3)
    period = 2 * math.pi * 5 / (0.5 * c.speed_unit)
    assert f"fix drive bottom move rotate 0.0 0.0 0.0 0.0 0.0 1.0 {period:.10g}" in s
    assert "atom_style sphere 1" in s and "boundary f f p" in s
    assert "fix grow flow adapt 1 atom diameter v_grow scale yes reset no" in s
    assert "ramp(1.0,1.3)" in s and "run 500" in s
    p = segment_script(c, Segment(2, "production", 100, dump_every=10), start="seg_1.restart",
                       lammps_seed=3)
    assert "adapt" not in p and "dump frames flow custom 10" in p


def test_annular_needs_constant_volume():
    with pytest.raises(InvalidParameterError, match="mode"):
        CellConfig(geometry="annular", gap=6)


def test_processor_grid_avoids_splitting_the_gap():
    assert processor_grid(2, 10.0, 20.0, 10.0)[1] == 1
    assert processor_grid(4, 10.0, 20.0, 10.0) == (2, 1, 2)
    assert processor_grid(4, 4.0, 40.0, 4.0) == (1, 4, 1)  # only possible with a y split


def test_production_segments_dump_sorted_frames_then_run():
    """dem.script._run_block, shared by the planar and annular scripts: a production
    segment defines its dump, sorted by id with 7 significant digits, before its run
    (a dump defined after the run writes no frame); other segments do not dump."""
    planar = CellConfig(n_grains=100, lx=5, lz=5, mode="volume", gap=8.0)
    annular = CellConfig(geometry="annular", mode="volume", inner_radius=5, gap=6, lz=5,
                         n_grains=1300, speed=0.5)
    for c in (planar, annular):
        lines = segment_script(c, Segment(4, "production", 700, dump_every=20),
                               start="seg_3.restart", lammps_seed=1).splitlines()
        i = lines.index("dump frames flow custom 20 dump_4.txt id type radius x y z vx vy vz")
        assert lines[i + 1] == "dump_modify frames sort id format float %.7g"
        assert lines[i + 2] == "run 700" and lines[i + 3] == "write_restart seg_4.restart"
        other = segment_script(c, Segment(4, "equilibrate", 700), start="seg_3.restart",
                               lammps_seed=1).splitlines()
        assert not any(x.startswith("dump") for x in other) and "run 700" in other
