"""LAMMPS data file and input scripts of one segment of a sheared-cell run.

Pure functions returning text; nothing here runs LAMMPS.  One *segment* is one
LAMMPS invocation: it starts from the data file (first segment) or from the
previous segment's restart file, defines the contact law, the walls and the
outputs again (fixes are not kept in restart files), runs, and writes a restart
file.  Per segment it writes

``walls_<k>.dat``   wall stresses and gap every ``sample_time`` (``fix ave/time``)
``dump_<k>.txt``    flow-grain positions and velocities (production only)
``seg_<k>.restart`` the state at the end

Wall forces: the bottom wall's contact force is the sum of the per-atom forces of
its grains (nothing else acts on them); the top wall's is the global vector of its
``fix addforce`` (the force before the load is added) at constant pressure, or the
per-atom sum at constant volume.  Sign conventions make both shear stresses and
both normal stresses positive: ``sigma_b = -F_x(bottom)/A``, ``P_b = -F_y(bottom)/A``,
``sigma_t = F_x(top)/A``, ``P_t = F_y(top)/A``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .config import DENSITY, CellConfig, Packing

__all__ = ["Segment", "data_file", "segment_script", "SERIES_COLUMNS", "DUMP_COLUMNS"]

SERIES_COLUMNS = ("step", "sigma_bottom", "p_bottom", "sigma_top", "p_top", "y_bottom",
                  "y_top", "kinetic")
DUMP_COLUMNS = ("id", "type", "radius", "x", "y", "z", "vx", "vy", "vz")


@dataclass(frozen=True)
class Segment:
    """One LAMMPS invocation.

    ``kind``: ``"equilibrate"`` (top wall as in ``config.mode``), ``"grow"`` (annular:
    grow the flow grains' diameters by ``growth`` in the first half), ``"compact"``
    (constant-volume runs: first under the load ``P``), ``"approach"`` (move the top
    wall to ``config.gap`` in ``approach_steps``, then hold it), ``"production"``
    (as ``equilibrate`` plus per-atom dumps).
    """

    index: int
    kind: str
    steps: int
    approach_steps: int = 0
    dump_every: int = 0
    growth: float = 1.0


def data_file(packing: Packing, *, n_types: int = 3,
              title: str = "granshear DEM cell (d = m = 1, lj units)") -> str:
    """``read_data`` text (atom_style sphere: id type diameter density x y z)."""
    (x0, x1), (y0, y1), (z0, z1) = packing.box
    lines = [title, "",
             f"{packing.n} atoms", f"{n_types} atom types", "",
             f"{x0:.10g} {x1:.10g} xlo xhi", f"{y0:.10g} {y1:.10g} ylo yhi",
             f"{z0:.10g} {z1:.10g} zlo zhi", "", "Atoms # sphere", ""]
    for i, (t, d, (x, y, z)) in enumerate(zip(packing.types, packing.diameters,
                                               packing.positions), start=1):
        lines.append(f"{i} {int(t)} {d:.8f} {DENSITY:.12f} {x:.8f} {y:.8f} {z:.8f}")
    return "\n".join(lines) + "\n"


def contact_lines(stiffness: float, restitution: float, friction: float) -> str:
    """``pair_style``/``pair_coeff`` of the contact law: Hookean normal force with the exact
    restitution, Coulomb tangential force with history (``k_t = 2/7 k_n``) if ``friction``."""
    kn = stiffness
    if friction > 0:
        tangential = f"tangential linear_history {2.0 / 7.0 * kn:.10g} 1.0 {friction:.10g}"
    else:
        tangential = "tangential linear_nohistory 0.0 0.0"
    return (f"pair_style granular\n"
            f"pair_coeff * * hooke {kn:.10g} {restitution:.10g} "
            f"damping coeff_restitution {tangential}\n")


def _contact(config: CellConfig) -> str:
    return contact_lines(config.stiffness, config.restitution, config.friction)

def _series_block(config, seg, k, thermo) -> list[str]:
    """The wall time series (stresses ``v_sb v_pb v_st v_pt`` defined by the caller,
    wall positions, kinetic energy per grain) every ``k`` steps, and the thermo line."""
    return [
        "variable ybm equal c_yb", "variable ytm equal c_yt",
        f"variable kin equal c_ke/{config.n_grains}",
        f"fix series all ave/time 1 {k} {k} v_sb v_pb v_st v_pt v_ybm v_ytm v_kin "
        f"file walls_{seg.index}.dat",
        f"thermo {thermo}",
        "thermo_style custom step time v_sb v_pb v_st v_pt v_ytm cpu",
        "thermo_modify norm no flush yes",
    ]


def segment_script(config: CellConfig, seg: Segment, *, start: str, lammps_seed: int,
                   processors: tuple[int, int, int] | None = None) -> str:
    """Input script of one segment; ``start`` is the data or restart file name.

    ``processors`` is the MPI grid (see :func:`granshear.dem.engine.processor_grid`).
    """
    if config.geometry == "annular":
        return _annular_script(config, seg, start=start, lammps_seed=lammps_seed,
                               processors=processors)
    area = config.area
    U = config.speed * config.speed_unit  # LAMMPS units
    dt = config.timestep
    k = config.sample_steps
    thermo = max(k, seg.steps // 20 // k * k)
    read = (f"read_data {start}" if start.endswith(".data") else f"read_restart {start}")
    load_top = seg.kind in ("compact",) or (seg.kind in ("equilibrate", "production")
                                            and config.mode == "pressure")
    out = [
        f"# granshear DEM segment {seg.index} ({seg.kind}), written by granshear.dem",
        "units lj", "atom_style sphere", "dimension 3", "boundary p m p",
        "comm_modify vel yes",
        *([f"processors {processors[0]} {processors[1]} {processors[2]}"] if processors else []),
        read,
        _contact(config).rstrip(),
        "neighbor 0.3 bin",
        "neigh_modify delay 0 every 1 check yes exclude type 2 2 exclude type 3 3 "
        "exclude type 2 3",
        "group flow type 1", "group bottom type 2", "group top type 3",
        f"timestep {dt:.10g}",
        "fix integrate flow nve/sphere",
        f"fix drive bottom move linear {U:.10g} 0.0 0.0",
    ]
    if config.body_force > 0:
        out.append(f"fix body flow gravity {config.body_force:.10g} vector 0.0 1.0 0.0")
    if seg.index == 0:
        out.append(f"velocity flow create 0.01 {lammps_seed} dist gaussian mom yes")
    out += ["compute fb bottom reduce sum fx fy",
            "compute yb bottom reduce ave y", "compute yt top reduce ave y",
            "compute ke flow ke",
            f"variable sb equal -c_fb[1]/{area:.10g}",
            f"variable pb equal -c_fb[2]/{area:.10g}"]
    if load_top:
        n_top = "count(top)"
        out += [f"variable fload equal -1.0*{area:.10g}/{n_top}",
                "fix load top addforce 0.0 v_fload 0.0",
                "fix wall top rigid single force * off on off torque * off off off",
                f"variable st equal f_load[1]/{area:.10g}",
                f"variable pt equal f_load[2]/{area:.10g}"]
    else:
        out += ["compute ft top reduce sum fx fy",
                f"variable st equal c_ft[1]/{area:.10g}",
                f"variable pt equal c_ft[2]/{area:.10g}"]
    out += _series_block(config, seg, k, thermo)
    if seg.kind == "approach":
        t_move = seg.approach_steps * dt
        out += ["run 0 post no",  # makes the wall positions current for the next line
                f"variable vshift equal ({config.gap:.10g}-(c_yt-c_yb))/{t_move:.10g}",
                "variable vnow equal ${vshift}",
                "fix shift top move linear 0.0 ${vnow} 0.0",
                f"run {seg.approach_steps}", "unfix shift"]
        rest = seg.steps - seg.approach_steps
        out += ["fix hold top move linear 0.0 0.0 0.0", f"run {rest}"]
    else:
        if not load_top:
            out.append("fix hold top move linear 0.0 0.0 0.0")
        out += _run_block(seg)
    out.append(f"write_restart seg_{seg.index}.restart")
    return "\n".join(out) + "\n"


def _run_block(seg: Segment) -> list[str]:
    """Run a shear segment; a production one dumps the grains (``DUMP_COLUMNS``)."""
    out = []
    if seg.kind == "production":
        out += [f"dump frames flow custom {seg.dump_every} dump_{seg.index}.txt "
                + " ".join(DUMP_COLUMNS),
                "dump_modify frames sort id format float %.7g"]
    return [*out, f"run {seg.steps}"]


def _annular_script(config: CellConfig, seg: Segment, *, start: str, lammps_seed: int,
                    processors=None) -> str:
    """Annular cell: inner cylinder (type 2) rotating about ``z``, outer (type 3) fixed.

    Wall stresses from torques and radial forces on the wall grains:
    ``sigma = |torque| / (2 pi R^2 Lz)`` and ``P = |sum f_r| / (2 pi R Lz)`` at the
    inner (``R``) and outer (``R + gap``) centre radii; the series' ``y_bottom`` and
    ``y_top`` are the mean radii of the two walls' grains.
    """
    R, Ro = config.inner_radius, config.outer_radius
    _, lz, _, _ = config.box
    U = config.speed * config.speed_unit
    period = 2 * math.pi * R / U if U > 0 else 1e30
    dt = config.timestep
    k = config.sample_steps
    thermo = max(k, seg.steps // 20 // k * k)
    read = (f"read_data {start}" if start.endswith(".data") else f"read_restart {start}")
    a_in, a_out = 2 * math.pi * R * lz, 2 * math.pi * Ro * lz
    skin = 0.3 + (0.5 * (1 + config.polydispersity) * (seg.growth - 1) if seg.growth > 1 else 0)
    out = [
        f"# granshear DEM annular segment {seg.index} ({seg.kind}), written by granshear.dem",
        "units lj", "atom_style sphere 1", "dimension 3", "boundary f f p",
        "comm_modify vel yes",
        *([f"processors {processors[0]} {processors[1]} {processors[2]}"] if processors else []),
        read, _contact(config).rstrip(),
        f"neighbor {skin:.4g} bin",
        "neigh_modify delay 0 every 1 check yes exclude type 2 2 exclude type 3 3 "
        "exclude type 2 3",
        "group flow type 1", "group bottom type 2", "group top type 3",
        f"timestep {dt:.10g}",
        "fix integrate flow nve/sphere",
        f"fix drive bottom move rotate 0.0 0.0 0.0 0.0 0.0 1.0 {period:.10g}",
        "fix hold top move linear 0.0 0.0 0.0",
    ]
    if config.body_force > 0:
        out.append("variable rr0 atom sqrt(x*x+y*y)")
        out.append(f"variable gx atom {config.body_force:.10g}*mass*x/v_rr0")
        out.append(f"variable gy atom {config.body_force:.10g}*mass*y/v_rr0")
        out.append("fix body flow addforce v_gx v_gy 0.0")
    if seg.index == 0:
        out.append(f"velocity flow create 0.01 {lammps_seed} dist gaussian mom yes")
    if seg.growth > 1:
        out += [f"variable grow equal ramp(1.0,{seg.growth:.10g})",
                "fix grow flow adapt 1 atom diameter v_grow scale yes reset no"]
    out += [
        "variable rr atom sqrt(x*x+y*y)",
        "variable tq atom x*fy-y*fx",
        "variable fr atom (x*fx+y*fy)/v_rr",
        "compute fb bottom reduce sum v_tq v_fr",
        "compute ft top reduce sum v_tq v_fr",
        "compute yb bottom reduce ave v_rr", "compute yt top reduce ave v_rr",
        "compute ke flow ke",
        f"variable sb equal -c_fb[1]/{R * a_in:.10g}",
        f"variable pb equal -c_fb[2]/{a_in:.10g}",
        f"variable st equal c_ft[1]/{Ro * a_out:.10g}",
        f"variable pt equal c_ft[2]/{a_out:.10g}",
        *_series_block(config, seg, k, thermo),
    ]
    if seg.growth > 1:
        grow_steps = seg.approach_steps or seg.steps // 2
        out += [f"run {grow_steps}", "unfix grow", "neighbor 0.3 bin",
                f"run {seg.steps - grow_steps}"]
    else:
        out += _run_block(seg)
    out.append(f"write_restart seg_{seg.index}.restart")
    return "\n".join(out) + "\n"
