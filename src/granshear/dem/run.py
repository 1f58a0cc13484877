"""Run a sheared DEM cell to steady state and reduce it to profiles and wall stresses.

:func:`run_cell` drives LAMMPS segment by segment (see :mod:`.script`):

1. constant pressure: equilibration segments until the steady-state test
   passes (at least ``min_segments``, at most ``max_segments``);
   constant volume: one segment compacting under the load ``P`` while shearing,
   one moving the top wall to ``gap`` (first half) and holding it, then the same
   equilibration loop;
2. one production segment with per-atom dumps;
3. :func:`granshear.dem.profiles.bin_profiles` on the dumps, block means of the
   wall stresses over the production window.

*Steady state* (:func:`steady_test`): for the shear stress (both walls) and the
gap (constant pressure) or the normal stress (constant volume), the last segment
shows no significant drift and its mean agrees with the previous segment's, both
within three (detrended block) standard errors or ``rtol`` of the value (3% for
stresses, 0.5% for the gap).  If ``max_segments`` pass without it, production runs
anyway and the result says ``steady = False`` with a warning.

*Restart*: every segment ends with a LAMMPS restart file and is recorded in
``lammps/state.json``; ``resume=True`` continues from the last finished segment
(the configuration must be identical).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError, OutputExistsError
from ..io import atomic_output, check_output, read_sidecar, write_json, write_sidecar
from .config import CellConfig, build_packing
from .engine import Engine, find_engine, processor_grid
from .parse import concat_series, read_dump, read_series
from .profiles import DemProfiles, bin_profiles, block_mean
from .script import Segment, data_file, segment_script

__all__ = ["RunResult", "run_cell", "steady_test", "load_run", "reduce_production"]

log = logging.getLogger(__name__)

PROFILES = "profiles.csv"
WALLS = "walls.csv"
CAMERA = "camera_profiles.csv"
"""Annular runs only: the frames reduced by the experiment's profile code."""
WORK = "lammps"


@dataclass
class RunResult:
    """A finished run: profiles, wall stresses (units ``P_ref``), diagnostics."""

    config: CellConfig
    profiles: DemProfiles
    stresses: dict
    steady: bool
    segments: list
    engine: dict
    wallclock: float
    outdir: Path
    warnings: list = field(default_factory=list)

    @property
    def friction(self) -> float:
        return self.stresses["sigma"] / self.stresses["p"]

    def summary(self) -> dict:
        return {"config": self.config.as_dict(), "stresses": self.stresses,
                "friction": self.friction, "steady": self.steady,
                "segments": self.segments, "engine": self.engine,
                "wallclock_s": self.wallclock, "warnings": self.warnings}


def _quantities(s: dict, mode: str) -> dict[str, np.ndarray]:
    sigma = 0.5 * (s["sigma_bottom"] + s["sigma_top"])
    if mode == "pressure":
        return {"sigma": sigma, "gap": s["y_top"] - s["y_bottom"]}
    return {"sigma": sigma, "p": 0.5 * (s["p_bottom"] + s["p_top"])}


def _detrended(v: np.ndarray, n_blocks: int) -> tuple[float, float, float, float]:
    """Mean, its standard error, drift over the series and its error, from block means.

    The errors come from the scatter of the block means about their straight line,
    so a steady drift shows as a drift, not as noise.
    """
    blocks = np.array([b.mean() for b in np.array_split(v, n_blocks)])
    t = np.arange(n_blocks) - (n_blocks - 1) / 2
    slope = float((t * (blocks - blocks.mean())).sum() / (t * t).sum())
    res = blocks - blocks.mean() - slope * t
    sd = math.sqrt((res * res).sum() / max(1, n_blocks - 2))
    return (float(v.mean()), sd / math.sqrt(n_blocks), slope * n_blocks,
            sd / math.sqrt((t * t).sum()) * n_blocks)


def steady_test(previous: dict, last: dict, mode: str, *, rtol_stress: float = 0.03,
                rtol_gap: float = 0.005, n_blocks: int = 8) -> tuple[bool, dict]:
    """Compare two segments' wall series; return (steady, per-quantity details).

    For the shear stress and the gap (or the normal stress) it requires that the
    last segment has no significant drift (its drift, from a straight line through
    ``n_blocks`` block means, is below ``max(3 errors, rtol |mean|)``) and that the
    two segments' means differ by less than ``max(3 sqrt(2) SE, rtol |mean|)``,
    ``SE`` the detrended block error of the *last* segment (a drifting earlier
    segment must not widen the tolerance).
    """
    qa, qb = _quantities(previous, mode), _quantities(last, mode)
    details, ok = {}, True
    for name in qa:
        va, vb = qa[name], qb[name]
        if len(vb) < 2 * n_blocks or len(va) < 2:
            details[name] = {"passed": False, "why": "too few samples"}
            ok = False
            continue
        m1 = float(va.mean())
        m2, se, drift, drift_err = _detrended(vb, n_blocks)
        rtol = rtol_gap if name == "gap" else rtol_stress
        floor = rtol * abs(m2)
        tol = max(3.0 * math.sqrt(2.0) * se, floor)
        drift_tol = max(3.0 * drift_err, floor)
        passed = abs(m2 - m1) <= tol and abs(drift) <= drift_tol
        details[name] = {"previous": m1, "last": m2, "difference": m2 - m1, "tolerance": tol,
                         "drift": drift, "drift_tolerance": drift_tol, "passed": bool(passed)}
        ok &= passed
    return bool(ok), details


def _state_path(work: Path) -> Path:
    return work / "state.json"


def _load_state(work: Path, config: CellConfig, resume: bool, force: bool) -> dict:
    sp = _state_path(work)
    if sp.exists():
        state = json.loads(sp.read_text())
        if resume:
            if state["config"] != json.loads(json.dumps(config.as_dict())):
                msg = (f"cannot resume in {str(work)!r}: it was run with a different "
                       "configuration; use another output folder or --force to start again")
                raise InvalidParameterError(msg)
            return state
        if not force:
            msg = (f"{str(work)!r} holds a previous run; pass --resume to continue it or "
                   "--force to start again")
            raise OutputExistsError(msg)
        for f in work.iterdir():
            if f.is_file():
                f.unlink()
    return {"config": config.as_dict(), "segments": []}


def _save_state(work: Path, state: dict):
    write_json(_state_path(work), state, force=True, name="run state")


def _plan(config: CellConfig, done: list, growth: float = 1.0) -> Segment | None:
    """The next segment to run, or None when production is finished."""
    kinds = [s["kind"] for s in done]
    k = len(done)
    seg_steps = config.steps(config.segment_time)
    if "production" in kinds:
        return None
    if config.geometry == "annular":
        if k == 0:
            return Segment(0, "grow", seg_steps, growth=growth)
    elif config.mode == "volume":
        if k == 0:
            return Segment(0, "compact", seg_steps)
        if k == 1:
            return Segment(1, "approach", seg_steps)  # speed filled in by the caller
    eq = [s for s in done if s["kind"] == "equilibrate"]
    steady = bool(eq) and eq[-1].get("steady", False)
    if len(eq) >= config.min_segments and (steady or len(eq) >= config.max_segments):
        steps = config.steps(config.production_time)
        every = max(1, steps // int(config.frames))
        return Segment(k, "production", every * int(config.frames), dump_every=every)
    return Segment(k, "equilibrate", seg_steps)


def check_reduction(*, bin_width: float, n_blocks: int, top_layer: float | None = None,
                    max_segments_run: int | None = None) -> None:
    """The reduction arguments of ``dem run`` / ``dem gravity``, checked before LAMMPS
    starts (``--blocks 0``, ``--top-layer -1`` and ``--bin-width nan`` ran the whole
    simulation first; ``--segments 0`` ran nothing and said 'stopped', exit 0)."""
    if not (0 < bin_width <= 5):
        msg = f"bin_width (--bin-width) must be in (0, 5] d, got {bin_width!r}"
        raise InvalidParameterError(msg)
    if int(n_blocks) != n_blocks or not 2 <= n_blocks <= 1000:
        msg = (f"n_blocks (--blocks) must be an integer in [2, 1000] (blocks for the "
               f"uncertainties), got {n_blocks!r}")
        raise InvalidParameterError(msg)
    if top_layer is not None and not (0 < top_layer <= 10):
        msg = f"top_layer (--top-layer) must be in (0, 10] d, got {top_layer!r}"
        raise InvalidParameterError(msg)
    if max_segments_run is not None and int(max_segments_run) < 1:
        msg = f"max_segments_run (--segments) must be >= 1, got {max_segments_run!r}"
        raise InvalidParameterError(msg)


def make_outdir(outdir) -> Path:
    """The output folder of a run, created (with its parents) unless it exists; a file
    there is refused by name ('dem run m.tif' said "'m.tif': File exists")."""
    out = check_outdir(outdir)
    out.mkdir(parents=True, exist_ok=True)
    return out


def check_outdir(outdir) -> Path:
    """``outdir`` as a Path, refused if a file is there."""
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        msg = f"outdir {str(out)!r} is a file; give a folder (created if it does not exist)"
        raise InvalidParameterError(msg)
    return out


def run_cell(config: CellConfig, outdir: str | Path, *, engine: Engine | None = None,
             force: bool = False, resume: bool = False, bin_width: float = 1.0,
             n_blocks: int = 8, progress: Callable[[str], None] | None = None,
             timeout: float | None = None) -> RunResult:
    """Run ``config`` in ``outdir`` (created if absent) and write its results.

    Writes ``outdir/profiles.csv`` and ``outdir/walls.csv`` with JSON sidecars
    (atomically; refused if they exist unless ``force``) and keeps the LAMMPS
    inputs, logs, restart files and dumps in ``outdir/lammps``.

    Parameters
    ----------
    config : CellConfig
    engine : Engine, optional
        Default :func:`granshear.dem.engine.find_engine` (serial).
    resume : bool
        Continue an interrupted run from its last restart file.
    bin_width : float
        Profile bin width (d).
    n_blocks : int
        Blocks of frames (and of the wall series) for the uncertainties.
    progress : callable, optional
        Receives one-line progress messages.
    timeout : float, optional
        Wall-clock limit of each LAMMPS invocation (s).
    """
    check_reduction(bin_width=bin_width, n_blocks=n_blocks)
    out = make_outdir(outdir)
    for name in (PROFILES, WALLS) + ((CAMERA,) if config.geometry == "annular" else ()):
        check_output(out / name, force=force, name=name)
    work = out / WORK
    work.mkdir(exist_ok=True)
    engine = engine or find_engine()
    state = _load_state(work, config, resume, force)
    say = progress or (lambda msg: log.info(msg))
    grid = None
    if engine.nprocs > 1:
        lx, lz, _, _ = config.box
        ly = config.gap or (config.n_grains * math.pi / 6 / (0.6 * config.area))
        if config.geometry == "annular":
            lx = ly = 2 * config.outer_radius + 3
        grid = processor_grid(engine.nprocs, lx, ly + 2, lz)
    t_start = time.perf_counter()
    if not state["segments"]:
        rng = np.random.default_rng(config.seed)
        packing = build_packing(config, rng)
        (work / "cell.data").write_text(data_file(packing))
        state["growth"] = packing.growth
    while (seg := _plan(config, state["segments"], state.get("growth", 1.0))) is not None:
        if seg.kind == "approach":
            seg = Segment(seg.index, "approach", seg.steps,
                          approach_steps=config.steps(0.5 * config.segment_time))
        start = "cell.data" if seg.index == 0 else f"seg_{seg.index - 1}.restart"
        script = f"in.seg_{seg.index}"
        (work / script).write_text(segment_script(config, seg, start=start,
                                                  lammps_seed=config.seed % 900000 + 1,
                                                  processors=grid))
        say(f"segment {seg.index} ({seg.kind}): {seg.steps} steps of {config.timestep:.4g} tau")

        def tick(done, total, line, _seg=seg):
            say(f"  segment {_seg.index} ({_seg.kind}) {100 * done / max(total, 1):5.1f}%  "
                f"{line}")
        wall = engine.run(script, cwd=work, log_file=f"log.seg_{seg.index}",
                          total_steps=seg.steps, progress=tick, timeout=timeout)
        rec = {"index": seg.index, "kind": seg.kind, "steps": seg.steps, "start": start,
               "wallclock_s": wall, "dump_every": seg.dump_every}
        if seg.kind == "equilibrate":
            eq = [s for s in state["segments"] if s["kind"] == "equilibrate"]
            if eq:
                ok, details = steady_test(read_series(work / f"walls_{eq[-1]['index']}.dat"),
                                          read_series(work / f"walls_{seg.index}.dat"),
                                          config.mode)
                rec["steady"], rec["steady_test"] = ok, details
                say(f"  steady-state test: {'passed' if ok else 'not yet'} "
                    + ", ".join(f"{k} {v['previous']:.4g} -> {v['last']:.4g}"
                                for k, v in details.items()))
        state["segments"].append(rec)
        _save_state(work, state)
    return reduce_production(config, out, engine=engine.as_dict(), force=force,
                             bin_width=bin_width, n_blocks=n_blocks,
                             wallclock=time.perf_counter() - t_start)


def reduce_production(config: CellConfig, outdir: str | Path, *, engine: dict | None = None,
                      force: bool = False, bin_width: float = 1.0, n_blocks: int = 8,
                      wallclock: float = math.nan) -> RunResult:
    """Profiles and wall stresses from a finished run's files; writes the outputs."""
    out = Path(outdir)
    work = out / WORK
    state = json.loads(_state_path(work).read_text())
    segs = state["segments"]
    prod = [s for s in segs if s["kind"] == "production"]
    if not prod:
        msg = f"{str(work)!r} has no finished production segment"
        raise InputDataError(msg)
    p = prod[-1]
    series = read_series(work / f"walls_{p['index']}.dat")
    frames = read_dump(work / f"dump_{p['index']}.txt")
    yb = float(np.mean(series["y_bottom"]))
    gap = float(np.mean(series["y_top"])) - yb
    stresses = {}
    for key in ("sigma_bottom", "sigma_top", "p_bottom", "p_top"):
        stresses[key], stresses[key + "_err"] = block_mean(series[key], n_blocks)
    if config.geometry == "annular":  # stresses differ between the walls: the moving one's
        for q in ("sigma", "p"):
            stresses[q] = stresses[q + "_bottom"]
            stresses[q + "_err"] = stresses[q + "_bottom_err"]
        rb, rt = float(np.mean(series["y_bottom"])), float(np.mean(series["y_top"]))
        stresses["torque_balance"] = (stresses["sigma_top"] * rt**2
                                      / (stresses["sigma_bottom"] * rb**2))
    else:
        stresses["sigma"] = 0.5 * (stresses["sigma_bottom"] + stresses["sigma_top"])
        stresses["p"] = 0.5 * (stresses["p_bottom"] + stresses["p_top"])
        stresses["sigma_err"] = 0.5 * math.hypot(stresses["sigma_bottom_err"],
                                                 stresses["sigma_top_err"])
        stresses["p_err"] = 0.5 * math.hypot(stresses["p_bottom_err"], stresses["p_top_err"])
    stresses["gap"], stresses["gap_err"] = block_mean(series["y_top"] - series["y_bottom"],
                                                      n_blocks)
    stresses["friction"] = stresses["sigma"] / stresses["p"]
    stresses["friction_err"] = abs(stresses["friction"]) * math.hypot(
        stresses["sigma_err"] / stresses["sigma"], stresses["p_err"] / stresses["p"])
    edges = np.arange(0.0, gap + 1e-9, bin_width)  # whole bins only
    if config.geometry == "annular":
        # (flow, gradient, vorticity) = (azimuthal, radial, axial); y = r - R_inner
        x, y = frames["x"], frames["y"]
        r = np.hypot(x, y)
        ct, st_ = x / r, y / r
        vx, vy = frames["vx"], frames["vy"]
        vel = np.stack([-st_ * vx + ct * vy, ct * vx + st_ * vy, frames["vz"]], axis=-1)
        ypos = r - yb
        centres = 0.5 * (edges[1:] + edges[:-1])
        area = 2 * math.pi * (yb + centres) * config.box[1]
    else:
        vel = np.stack([frames["vx"], frames["vy"], frames["vz"]], axis=-1)
        ypos, area = frames["y"] - yb, config.area
    prof = bin_profiles(ypos, vel, frames["radius"][0], edges=edges,
                        area=area, n_blocks=min(n_blocks, frames.n_frames),
                        speed_unit=config.speed_unit, rho0d3=config.rho0d3,
                        p_bottom=stresses["p_bottom"], body_force=config.body_force)
    eq = [s for s in segs if s["kind"] == "equilibrate"]
    steady = bool(eq and eq[-1].get("steady", False))
    warnings = []
    camera = None
    if config.geometry == "annular":  # computed before anything is written
        try:
            camera = _camera(frames, config, yb, prof)
        except InputDataError as exc:
            warnings.append(f"camera view ({CAMERA}) not written: {exc}")
    if not steady:
        warnings.append(f"steady state not reached after {len(eq)} equilibration segments "
                        f"of {config.segment_time:g} tau; production ran anyway")
    walls = pd.DataFrame(concat_series([read_series(work / f"walls_{s['index']}.dat")
                                        for s in segs]))
    walls.insert(1, "time", walls["step"] * config.timestep)
    seg_of = np.concatenate([np.full(len(read_series(work / f"walls_{s['index']}.dat")["step"]),
                                     s["index"]) for s in segs])
    walls.insert(0, "segment", seg_of)
    stresses["steps_total"] = int(sum(s["steps"] for s in segs))
    stresses["sim_time"] = stresses["steps_total"] * config.timestep
    stresses["production_time"] = p["steps"] * config.timestep
    result = RunResult(config, prof, stresses, steady, segs, engine or {},
                       wallclock if math.isfinite(wallclock) else
                       sum(s["wallclock_s"] for s in segs), out, warnings)
    parameters = {**config.as_dict(), "bin_width": bin_width, "n_blocks": n_blocks}
    diag = {"units": {"length": "d", "speed": "(P/(m rho0))^0.5 (rho0 from restitution, phi_c)",
                      "stress": "P (the imposed or reference normal stress)",
                      "time": "tau = (m/(P d))^0.5", "T": "rho0 T / P_ref",
                      "x": "rho0 T / P(y)"},
            "derived": {"timestep": config.timestep, "contact_time": config.contact_time,
                        "speed_unit_lj": config.speed_unit, "rho0d3": config.rho0d3,
                        "box": config.box, "area": config.area,
                        "y_bottom_plane": yb, "frames": prof.n_frames},
            "stresses": stresses, "steady": steady, "segments": segs,
            "engine": engine or {}, "wallclock_s": result.wallclock}
    with atomic_output(out / PROFILES, force=force, name=PROFILES) as fh:
        prof.table.to_csv(fh, index=False, float_format="%.7g")
    write_sidecar(out / PROFILES, command="granshear dem run", parameters=parameters,
                  diagnostics=diag, warnings=warnings, force=force)
    if camera is not None:
        with atomic_output(out / CAMERA, force=force, name=CAMERA) as fh:
            camera["table"].to_csv(fh, index=False, float_format="%.7g")
        write_sidecar(out / CAMERA, command="granshear dem run", parameters=parameters,
                      diagnostics=camera["diagnostics"], warnings=camera["warnings"],
                      force=force)
    with atomic_output(out / WALLS, force=force, name=WALLS) as fh:
        walls.to_csv(fh, index=False, float_format="%.7g")
    write_sidecar(out / WALLS, command="granshear dem run", parameters=parameters,
                  diagnostics={"columns": list(walls.columns),
                               "note": "time series of every segment; stresses in P_ref, "
                                       "time in tau, y in d"}, force=force)
    return result


def _camera(frames, config, r_inner, prof):
    """Annular run through :func:`granshear.measure.profiles.compute_profiles` (the
    experiment's code), with how far its mean velocity is from :func:`bin_profiles`."""
    from .profiles import camera_profiles

    dt = float(np.median(np.diff(frames.steps))) * config.timestep
    cam = camera_profiles(frames["x"], frames["y"], frames["id"][0].astype(np.int64),
                          inner_radius=r_inner, sample_time=dt, speed_unit=config.speed_unit,
                          bin_width=float(prof.edges[1] - prof.edges[0]), rng=config.seed)
    both = cam.table.merge(prof.table[["y", "V", "V_err"]], on="y", how="inner")
    z = (both["v"] - both["V"]) / np.hypot(both["v_err"], both["V_err"])
    compare = {"bins": len(both), "max_abs_dv": float(np.nanmax(np.abs(both["v"] - both["V"]))),
               "max_abs_z": float(np.nanmax(np.abs(z))),
               "note": "mean velocity of the camera view (chord steps over one dump "
                       "interval) minus that of the per-atom velocities, in c"}
    return {"table": cam.table, "warnings": cam.warnings,
            "diagnostics": {"measure_metadata": cam.metadata, "dump_interval_tau": dt,
                            "against_profiles_csv": compare}}


def load_run(outdir: str | Path) -> dict:
    """Profiles table and sidecar of a finished run (for studies and reports)."""
    out = Path(outdir)
    side = read_sidecar(out / PROFILES, required=True, what="the run's sidecar")
    return {"profiles": pd.read_csv(out / PROFILES), "sidecar": side,
            "config": CellConfig.from_dict(side["parameters"]),
            "stresses": side["diagnostics"]["stresses"]}
