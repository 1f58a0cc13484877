"""``granshear dem run|study|gravity|render``: particle simulations of the sheared cell
(LAMMPS) and the camera that films them."""

from __future__ import annotations

from ._text import plain, positive_float, seed_int

import argparse
import sys

from ..dem.config import CellConfig

__all__ = ["register", "config_from_args"]

_CONFIG_FLAGS = (
    # flag, field, type, help
    ("--grains", "n_grains", int, "number of flowing grains"),
    ("--lx", "lx", float, "periodic length along the flow (d)"),
    ("--lz", "lz", float, "periodic length along the vorticity (d)"),
    ("--speed", "speed", float, "moving-wall speed U in (P/(m rho0))^0.5"),
    ("--mode", "mode", str, "top wall: 'pressure' (free under the load P) or 'volume' (fixed)"),
    ("--gap", "gap", float, "gap between the wall planes at constant volume (d)"),
    ("--restitution", "restitution", float, "normal restitution coefficient e"),
    ("--friction", "friction", float, "contact friction coefficient (0: frictionless)"),
    ("--polydispersity", "polydispersity", float, "diameters uniform in [1-w, 1+w]"),
    ("--stiffness", "stiffness", float, "normal stiffness k_n/(P d)"),
    ("--steps-per-contact", "steps_per_contact", float, "contact duration / time step"),
    ("--body-force", "body_force", float,
     "gravity-like acceleration toward the top (pressure) wall, P d^2/m"),
    ("--roughness", "roughness", float, "normal offsets of the wall grains, +- (d)"),
    ("--phi-c", "phi_c", float, "random close packing used for rho0 (speed unit)"),
    ("--segment-time", "segment_time", float, "equilibration segment length (tau)"),
    ("--production-time", "production_time", float, "production length (tau)"),
    ("--min-segments", "min_segments", int, "equilibration segments at least"),
    ("--max-segments", "max_segments", int, "equilibration segments at most"),
    ("--sample-time", "sample_time", float, "wall time-series interval (tau)"),
    ("--frames", "frames", int, "per-atom frames dumped in production"),
    ("--seed", "seed", seed_int, "random seed (packing and LAMMPS)"),
    ("--geometry", "geometry", str, "'planar' or 'annular' (constant volume only)"),
    ("--inner-radius", "inner_radius", float, "annular: radius of the rotating cylinder (d)"),
)


def add_config_flags(p: argparse.ArgumentParser):
    defaults = CellConfig()
    g = p.add_argument_group("cell (defaults: the ~2000-grain run, under 5 min on one core)")
    for flag, name, typ, help_ in _CONFIG_FLAGS:
        g.add_argument(flag, dest=name, type=typ, default=None,
                       help=f"{help_} (default {getattr(defaults, name)!r})")
    e = p.add_argument_group("engine and outputs")
    e.add_argument("--np", dest="nprocs", type=int, default=1,
                   help="MPI ranks (mpirun -np N lmp ...); default 1")
    e.add_argument("--lmp", default=None, help="LAMMPS executable (default: the dem extra's lmp; "
                   "or $GRANSHEAR_LMP)")
    e.add_argument("--mpirun", default=None,
                   help="MPI launcher taking '-np N' (default: the one beside lmp, or on PATH)")
    e.add_argument("--bin-width", type=float, default=1.0, help="profile bin width (d)")
    e.add_argument("--blocks", type=int, default=8, help="blocks for uncertainties")
    e.add_argument("--timeout", type=positive_float, default=None,
                   help="limit per LAMMPS call (s)")
    e.add_argument("--force", action="store_true", help="overwrite existing outputs")
    e.add_argument("--quiet", action="store_true", help="no progress on stderr")


def config_from_args(args, **override) -> CellConfig:
    kw = {name: getattr(args, name) for _, name, _, _ in _CONFIG_FLAGS
          if getattr(args, name, None) is not None}
    kw.update(override)
    return CellConfig(**kw)


def _progress(args):
    if args.quiet:
        return None
    tty = sys.stderr.isatty()

    def say(msg: str):
        if msg.startswith("  segment"):
            if tty:
                print("\r" + msg[:150].ljust(150), end="", file=sys.stderr, flush=True)
            return
        if tty:
            print("\r" + " " * 150 + "\r", end="", file=sys.stderr)
        print(msg, file=sys.stderr, flush=True)
    return say


def _engine(args):
    from ..dem.engine import find_engine

    return find_engine(args.lmp, nprocs=args.nprocs, mpirun=args.mpirun)


def register(sub):
    p = sub.add_parser("dem", help="particle simulations of the sheared cell (LAMMPS)",
                       description=plain(__doc__))
    dsub = p.add_subparsers(dest="dem_command", metavar="DEM_COMMAND")

    r = dsub.add_parser("run", help="run one sheared cell to steady state and reduce it",
                        description="Write the LAMMPS inputs of a sheared cell, run them "
                        "segment by segment to steady state, then write profiles.csv and "
                        "walls.csv (with JSON sidecars) in OUTDIR; LAMMPS files in "
                        "OUTDIR/lammps.")
    r.add_argument("outdir", help="output folder (created)")
    r.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from its last restart file")
    add_config_flags(r)
    r.set_defaults(func=_run)

    s = dsub.add_parser("study", help="validation studies against the model",
                        description="Series of runs and their reduction; see docs/validation.md.")
    ssub = s.add_subparsers(dest="study", metavar="STUDY")
    for name, help_ in (("flow-curve", "sigma/P vs U at constant pressure, against the model"),
                        ("bagnold", "constant volume: sigma, P vs U (Bagnold U^2)"),
                        ("restitution", "decay length delta vs restitution")):
        q = ssub.add_parser(name, help=help_, description=help_)
        q.add_argument("outdir", help="study folder (one sub-folder per run)")
        q.add_argument("--values", required=True,
                       help="comma-separated speeds (flow-curve, bagnold) or restitutions")
        q.add_argument("--resume", action="store_true", help="reuse finished runs")
        add_config_flags(q)
        q.set_defaults(func=_study, study_name=name)
    c = ssub.add_parser("constitutive", help="equation of state and viscosity from runs",
                        description="Pool the bulk bins of finished runs: equation of state, "
                        "reduced viscosity and its exponent beta near RCP.")
    c.add_argument("outdir", help="folder for the reduced tables")
    c.add_argument("runs", nargs="+", help="finished run folders (with profiles.csv)")
    c.add_argument("--wall-margin", type=float, default=1.5,
                   help="bins closer than this to a wall are left out (d)")
    c.add_argument("--force", action="store_true", help="overwrite existing outputs")
    c.set_defaults(func=_constitutive)
    _register_gravity(dsub)

    v = dsub.add_parser(
        "render", help="film a finished run as the experiment's camera sees it",
        description="Render the production dump of RUN_DIR as a multi-page TIFF: the top "
        "layer of grains seen from above (lit spheres, z-buffered, the layer below "
        "through the gaps), uneven lighting, noise.  A 'granshear dem run' cell is seen down "
        "the axis onto the layer --thickness below --depth; a 'granshear dem gravity' cell "
        "onto its free surface (the layer: grains with --min-visible of their disc seen "
        "from above; planar: the flow along the image's x, periodic across the frame).  "
        "Writes <movie>.truth.csv (the layer's true positions per frame, trackpy schema, "
        "px) and <movie>.meta.json (camera geometry: centre, inner radius px, px per d, "
        "frame interval; planar: the centre and radius for 'granshear profiles').",
        epilog="example: granshear dem render out/ -o movie.tif --stride 5 --px-per-d 12")
    v.add_argument("run_dir", help="a finished 'granshear dem run' or 'granshear dem gravity' "
                   "folder (with its dumps)")
    v.add_argument("-o", "--output", required=True, help="movie (.tif)")
    from ..dem.render import Camera

    cam = Camera()
    for flag, name, typ, help_ in (
            ("--px-per-d", "px_per_d", float, "image scale, px per grain diameter"),
            ("--stride", "stride", int, "one frame every STRIDE dump frames (frame interval)"),
            ("--start", "start", int, "first dump frame"),
            ("--frames", "n_frames", int, "number of frames (default all)"),
            ("--thickness", "thickness", float, "layer filmed: centres this deep (d); at a "
             "free surface, grains whose top is this close to the local surface are fully lit"),
            ("--min-visible", "min_visible", float, "free surface: the layer is the grains "
             "with this fraction of their disc seen from above"),
            ("--depth", "depth", float,
             "two-wall cell: top of the layer below the cell's top (d)"),
            ("--exposure", "exposure", float,
             "exposure time (tau; 0 instantaneous): a streak along each grain's dumped "
             "velocity, not the motion's average over exposures longer than the time "
             "between collisions"),
            ("--blur", "blur", float, "defocus, Gaussian px"),
            ("--photons", "photons", float, "photo-electrons at peak (shot noise)"),
            ("--read-noise", "read_noise", float, "read noise, fraction of peak"),
            ("--supersample", "supersample", int, "sub-pixels per pixel side"),
            ("--bits", "bits", int, "8 or 12"),
            ("--seed", "seed", seed_int, "seed of the camera noise"),
            ("--light-azimuth", "light_azimuth", float, "turn the light by this many "
             "degrees about the camera's axis (180: the opposite side, for the still pair "
             "of 'granshear calibrate light-offset'); in [-360, 360]")):
        v.add_argument(flag, dest=name, type=typ, default=getattr(cam, name),
                       help=f"{help_} (default {getattr(cam, name)!r})")
    v.add_argument("--walls", choices=("draw", "none"), default=cam.walls,
                   help="draw: the side walls' glued grains are in the picture (the moving "
                   "inner cylinder's at its speed, the outer wall's at rest; planar: the "
                   "moving wall's and the other's), where the run's own wall motion (its "
                   "LAMMPS inputs and wall series) puts them at each frame, shaded and "
                   "z-buffered with the grains, never rows of the truth table; none: only "
                   f"the flowing grains (default {cam.walls!r}: every committed table was "
                   "made so)")
    v.add_argument("--shape", nargs=2, type=int, metavar=("NY", "NX"),
                   help="image size, px (default: the whole annulus or gap)")
    v.add_argument("--center", nargs=2, type=float, metavar=("CX", "CY"),
                   help="the cell's axis in the image, px (default: image centre)")
    v.add_argument("--force", action="store_true", help="overwrite existing outputs")
    v.add_argument("--quiet", action="store_true", help="no progress on stderr")
    v.set_defaults(func=_render)


def _say_if_nothing_to_resume(args):
    """``--resume`` where no run was started: say that a new run starts (queues rely on it)."""
    from pathlib import Path

    if args.resume and not (Path(args.outdir) / "lammps" / "state.json").exists():
        print(f"granshear dem: nothing to resume in {args.outdir!r}; starting a new run",
              file=sys.stderr)


def _keeping_the_run(args, call):
    """``call()``; when it is interrupted or fails on an OSError, main's one line says
    what is left: the run so far (resumable) or nothing (a folder this call created
    before any segment ran is removed; SIGTERM said "nothing was left" beside it), and
    an OSError without a path (a full disk) names the run folder."""
    import shutil
    from pathlib import Path

    from ..errors import GranshearError
    from ..io import named_os_error

    out = Path(args.outdir)
    existed = out.exists()
    try:
        return call()
    except GranshearError:
        raise
    except BaseException as exc:
        if (out / "lammps" / "state.json").exists():
            args.kept = (f"the run so far is kept in {str(out)!r}: rerun the same command "
                         "with --resume to continue, or delete that folder")
        elif not existed and out.is_dir():
            shutil.rmtree(out, ignore_errors=True)
        if isinstance(exc, OSError):
            raise named_os_error(exc, out, "run folder") from exc
        raise


def _run(args):
    from ..dem.run import check_outdir, check_reduction, run_cell

    cfg = config_from_args(args)
    check_reduction(bin_width=args.bin_width, n_blocks=args.blocks)  # before the engine
    check_outdir(args.outdir)
    _say_if_nothing_to_resume(args)
    res = _keeping_the_run(args, lambda: run_cell(
        cfg, args.outdir, engine=_engine(args), force=args.force, resume=args.resume,
        bin_width=args.bin_width, n_blocks=args.blocks, progress=_progress(args),
        timeout=args.timeout))
    st = res.stresses
    print(f"sigma/P = {st['friction']:.4g} +- {st['friction_err']:.2g}, gap = {st['gap']:.4g} d, "
          f"steady = {res.steady}, {st['steps_total']} steps, {res.wallclock:.1f} s; "
          f"wrote {res.outdir / 'profiles.csv'}")
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _render(args):
    from ..dem.render import Camera, render_run

    names = ("px_per_d", "stride", "start", "n_frames", "thickness", "min_visible", "depth",
             "exposure",
             "blur", "photons", "read_noise", "supersample", "bits", "seed", "light_azimuth",
             "walls")
    cam = Camera(**{n: getattr(args, n) for n in names},
                 shape=None if args.shape is None else tuple(args.shape),
                 center=None if args.center is None else tuple(args.center))
    tty = sys.stderr.isatty() and not args.quiet

    def progress(done, total):
        if tty:
            print(f"\rrender {done}/{total} frames", end="", file=sys.stderr, flush=True)
    res = render_run(args.run_dir, args.output, camera=cam, force=args.force,
                     progress=progress)
    if tty:
        print(file=sys.stderr)
    g = res["geometry"]
    print(f"wrote {res['movie']} ({res['n_frames']} frames, {g['shape'][0]} x {g['shape'][1]} "
          f"px, {g['px_per_d']:g} px/d, frame interval {g['frame_interval_tau']:.4g} "
          f"{g.get('time_unit', 'tau')}), "
          f"{res['truth']} and {res['sidecar']}")
    return 0


def _values(text: str) -> list[float]:
    from ..errors import InvalidParameterError

    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        msg = f"--values must be comma-separated numbers, got {text!r}"
        raise InvalidParameterError(msg) from None
    if not vals:
        msg = "--values is empty"
        raise InvalidParameterError(msg)
    return vals


def _study(args):
    from ..dem import study

    fn = {"flow-curve": study.flow_curve_study, "bagnold": study.bagnold_study,
          "restitution": study.restitution_study}[args.study_name]
    base = config_from_args(args)
    table = fn(base, _values(args.values), args.outdir, engine=_engine(args),
               resume=args.resume, force=args.force, bin_width=args.bin_width,
               n_blocks=args.blocks, progress=_progress(args), timeout=args.timeout)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0


def _constitutive(args):
    from ..dem import study

    res = study.constitutive_study(args.runs, args.outdir, wall_margin=args.wall_margin,
                                   force=args.force)
    for k, v in res["fits"].items():
        print(f"{k}: {v}")
    return 0


_GRAVITY_FLAGS = (
    # flag, field, type, help
    ("--geometry", "geometry", str, "'planar' slab (periodic along the flow) or 'annular'"),
    ("--lx", "lx", float, "planar: periodic length along the flow (d)"),
    ("--gap", "gap", float, "gap between the walls (d)"),
    ("--fill-height", "fill_height", float, "filled height of the grains (d)"),
    ("--inner-radius", "inner_radius", float, "annular: radius of the moving cylinder (d)"),
    ("--friction", "friction", float, "Coulomb contact friction mu_p (glass ~0.2)"),
    ("--restitution", "restitution", float, "normal restitution coefficient e"),
    ("--polydispersity", "polydispersity", float, "diameters uniform in [1-w, 1+w]"),
    ("--stiffness", "stiffness", float, "normal stiffness k_n in m g/d (default: from "
     "--overlap-target)"),
    ("--overlap-target", "overlap_target", float, "mean overlap at the floor that sets the "
     "default stiffness (d)"),
    ("--steps-per-contact", "steps_per_contact", float, "contact duration / time step"),
    ("--gravity", "gravity", float, "effective gravity over g (air flow lowers it), (0, 1]"),
    ("--drive", "drive", str, "'speed' (imposed wall speed) or 'spring' (planar)"),
    ("--speed", "speed", float, "wall speed, (g d)^1/2"),
    ("--drive-speed", "drive_speed", float, "spring drive: speed of the far end, (g d)^1/2"),
    ("--spring-stiffness", "spring_stiffness", float, "spring drive: stiffness per unit "
     "wall area, m g/d^3"),
    ("--settle-time", "settle_time", float, "pouring segment length, (d/g)^1/2"),
    ("--segment-time", "segment_time", float, "shear segment length, (d/g)^1/2"),
    ("--production-time", "production_time", float, "production length, (d/g)^1/2"),
    ("--sample-time", "sample_time", float, "wall time-series interval, (d/g)^1/2"),
    ("--min-segments", "min_segments", int, "shear segments at least"),
    ("--max-segments", "max_segments", int, "shear segments at most"),
    ("--frames", "frames", int, "per-atom frames dumped in production"),
    ("--seed", "seed", seed_int, "random seed (packing and LAMMPS)"),
)


def _register_gravity(dsub):
    from ..dem.gravity import FULL_EXPERIMENT, GravityCellConfig

    defaults = GravityCellConfig()
    g = dsub.add_parser(
        "gravity", help="the experiment's cell: frictional grains under gravity, free surface",
        description="Frictional grains poured under gravity between a moving rough wall and "
        "one at rest, on a rough floor, with a free top surface; the wall driven at a speed "
        "or through a spring.  Units d = m = g = 1.  Writes gravity_profiles.csv (top layer "
        "and bulk profiles across the gap) and gravity_walls.csv (wall forces, velocity, "
        "spring force) with JSON sidecars in OUTDIR; LAMMPS files in OUTDIR/lammps.  "
        "Under MPI: mpirun is called for you with --np N.")
    g.add_argument("outdir", help="output folder (created)")
    g.add_argument("--full-experiment", action="store_true",
                   help="the experiment's full cell: annular, inner radius "
                   f"{FULL_EXPERIMENT['inner_radius']:g} d, gap {FULL_EXPERIMENT['gap']:g} d, "
                   f"filled {FULL_EXPERIMENT['fill_height']:g} d (flags still override)")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from its last restart file")
    g.add_argument("--segments", type=int, default=None,
                   help="stop after this many segments in this call (resume later)")
    grp = g.add_argument_group("cell")
    for flag, name, typ, help_ in _GRAVITY_FLAGS:
        grp.add_argument(flag, dest=name, type=typ, default=None,
                         help=f"{help_} (default {getattr(defaults, name)!r})")
    grp.add_argument("--dump-stress", action="store_true",
                     help="add each grain's contact stress to the production dumps (for "
                     "the measured stress and fluidity fields)")
    e = g.add_argument_group("engine and outputs")
    e.add_argument("--np", dest="nprocs", type=int, default=1, help="MPI ranks; default 1")
    e.add_argument("--lmp", default=None, help="LAMMPS executable (default: the dem extra's)")
    e.add_argument("--mpirun", default=None, help="MPI launcher taking '-np N'")
    e.add_argument("--bin-width", type=float, default=1.0, help="profile bin width (d)")
    e.add_argument("--top-layer", type=float, default=1.5,
                   help="grains whose tops are within this of the surface form the top layer (d)")
    e.add_argument("--blocks", type=int, default=8, help="blocks for uncertainties")
    e.add_argument("--timeout", type=positive_float, default=None,
                   help="limit per LAMMPS call (s)")
    e.add_argument("--force", action="store_true", help="overwrite existing outputs")
    e.add_argument("--quiet", action="store_true", help="no progress on stderr")
    g.set_defaults(func=_gravity)


def _gravity(args):
    from ..dem.gravity import FULL_EXPERIMENT, GravityCellConfig
    from ..dem.gravity_run import run_gravity_cell

    kw = dict(FULL_EXPERIMENT) if args.full_experiment else {}
    kw.update({name: getattr(args, name) for _, name, _, _ in _GRAVITY_FLAGS
               if getattr(args, name, None) is not None})
    if args.dump_stress:
        kw["dump_stress"] = True
    cfg = GravityCellConfig(**kw)
    from ..dem.run import check_outdir, check_reduction

    check_reduction(bin_width=args.bin_width, n_blocks=args.blocks, top_layer=args.top_layer,
                    max_segments_run=args.segments)  # before the engine is looked for
    check_outdir(args.outdir)
    _say_if_nothing_to_resume(args)
    res = _keeping_the_run(args, lambda: run_gravity_cell(
        cfg, args.outdir, engine=_engine(args), force=args.force, resume=args.resume,
        bin_width=args.bin_width, top_layer=args.top_layer, n_blocks=args.blocks,
        progress=_progress(args), timeout=args.timeout, max_segments_run=args.segments))
    if res.get("finished") is False:
        print(f"stopped after {len(res['segments'])} segments; continue with --resume",
              file=sys.stderr)
        return 0
    print(f"wall friction F_shear/F_normal = {res['friction']:.4g} +- {res['friction_err']:.2g}, "
          f"wall speed {res['wall_speed_mean']:.4g} +- {res['wall_speed_rms']:.2g} (g d)^1/2 "
          f"(mean +- rms), surface at {res['surface_height']:.3g} d, largest overlap "
          f"{res['max_overlap']:.2g} d, steady = {res['steady']}, {res['n_grains']} grains; "
          f"wrote {args.outdir}/gravity_profiles.csv")
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0
