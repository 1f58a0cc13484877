"""Run the gravity cell (:mod:`granshear.dem.gravity`) and reduce it like the experiment.

Segments (one LAMMPS invocation each, restartable from ``lammps/state.json``):

1. ``settle``: the grains poured onto the floor between the walls at rest, until
   their kinetic energy per grain is below ``1e-4 m g d`` (at most three segments);
2. ``shear``: the moving wall driven, until the wall's friction ``F_shear/F_normal``
   passes the steady-state test of :func:`granshear.dem.run.steady_test`
   (no drift, consecutive segments agree);
3. ``production`` with per-atom dumps.

Reduction (:func:`reduce_gravity_run`): the wall friction with its block error,
the wall-velocity signal (for ``drive="spring"``), the largest grain overlap in
the last frame, and the profiles across the gap of the *top layer* (the grains
within ``top_layer`` d of the free surface, what the camera sees) and of the
*bulk* at mid depth: mean flow velocity and RMS fluctuations along the flow and
the gradient, with block errors (``layer_profiles``).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError, OutputExistsError, ResumableError
from ..io import atomic_output, check_output, write_json, write_sidecar
from .engine import Engine, find_engine, processor_grid
from .gravity import (
    GRAVITY_SERIES_COLUMNS,
    WALL_FRAMES_COLUMNS,
    GravityCellConfig,
    build_gravity_packing,
    dump_columns,
    gravity_cell_script,
    gravity_data_file,
)
from .parse import read_dump
from .profiles import block_mean

__all__ = ["run_gravity_cell", "reduce_gravity_run", "gravity_processor_grid", "layer_profiles",
           "read_gravity_series", "read_wall_frames",
           "max_overlap", "gap_coordinates", "free_surface", "OVERLAP_BOUND"]

log = logging.getLogger(__name__)

WORK = "lammps"
#: the issue's bound on the largest overlap between grains (d): stiffer grains above it
OVERLAP_BOUND = 1e-3
PROFILES = "gravity_profiles.csv"
WALLS = "gravity_walls.csv"
SETTLED_KE = 1e-4


def _read_columns(path, columns, what: str) -> dict[str, np.ndarray]:
    """A whitespace table LAMMPS wrote (``#`` comments), as ``columns`` (empty arrays for
    an empty file)."""
    p = Path(path)
    try:
        a = np.loadtxt(p, comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        raise InputDataError(f"cannot read {what} {str(p)!r}: {exc}") from None
    if a.size == 0:
        return {c: np.empty(0) for c in columns}
    if a.shape[1] != len(columns):
        raise InputDataError(f"{str(p)!r} has {a.shape[1]} columns, expected "
                             f"{len(columns)} ({', '.join(columns)})")
    return {c: a[:, i] for i, c in enumerate(columns)}


def read_gravity_series(path) -> dict[str, np.ndarray]:
    """The wall time series ``walls_<k>.dat`` of a gravity-cell segment."""
    return _read_columns(path, GRAVITY_SERIES_COLUMNS, "the wall time series")


def read_wall_frames(path) -> dict[str, np.ndarray]:
    """The planar moving wall's instantaneous record ``wall_frames_<k>.txt`` of a production
    segment (``WALL_FRAMES_COLUMNS``: step, ``xcm`` (d) and ``vcm`` ((g d)^1/2) along the
    flow at every dump step)."""
    return _read_columns(path, WALL_FRAMES_COLUMNS, "the wall's record")


def _friction_test(prev: dict, last: dict, rtol: float = 0.03, n_blocks: int = 8):
    """Steady when the last segment's friction has no drift and agrees with the previous."""
    def fr(s):
        return s["f_shear"] / np.where(s["f_normal"] == 0, np.nan, s["f_normal"])
    a, b = fr(prev), fr(last)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if len(b) < 2 * n_blocks or len(a) < 2:
        return False, {"passed": False, "why": "too few samples"}
    blocks = np.array([x.mean() for x in np.array_split(b, n_blocks)])
    t = np.arange(n_blocks) - (n_blocks - 1) / 2
    slope = float((t * (blocks - blocks.mean())).sum() / (t * t).sum())
    res = blocks - blocks.mean() - slope * t
    sd = math.sqrt((res * res).sum() / max(1, n_blocks - 2))
    se, drift = sd / math.sqrt(n_blocks), slope * n_blocks
    drift_err = sd / math.sqrt((t * t).sum()) * n_blocks
    floor = rtol * abs(b.mean())
    tol = max(3 * math.sqrt(2) * se, floor)
    ok = abs(b.mean() - a.mean()) <= tol and abs(drift) <= max(3 * drift_err, floor)
    return bool(ok), {"previous": float(a.mean()), "last": float(b.mean()),
                      "tolerance": tol, "drift": drift, "passed": bool(ok)}


def _next(config: GravityCellConfig, done: list) -> tuple[str, int, int] | None:
    kinds = [s["kind"] for s in done]
    if "production" in kinds:
        return None
    settles = [s for s in done if s["kind"] == "settle"]
    if not settles or (not settles[-1].get("settled") and len(settles) < 3):
        return "settle", config.steps(config.settle_time), 0
    shears = [s for s in done if s["kind"] == "shear"]
    steady = bool(shears) and shears[-1].get("steady", False)
    if len(shears) >= config.min_segments and (steady or len(shears) >= config.max_segments):
        steps = config.steps(config.production_time)
        every = max(1, steps // int(config.frames))
        return "production", every * int(config.frames), every
    return "shear", config.steps(config.segment_time), 0


def _spring_anchor(config: GravityCellConfig, work: Path, kind: str):
    """``(x_0, t_0)`` of the spring's far end, written by the first driven segment (None
    before it, or without a spring)."""
    f = work / "spring_anchor.txt"
    if config.drive != "spring" or kind == "settle" or not f.exists():
        return None
    try:
        x0, t0 = (float(a) for a in f.read_text().split()[:2])
    except ValueError:
        raise ResumableError(f"{str(f)!r} does not hold the spring's anchor 'x0 t0'; "
                             "restart the run with --force") from None
    return x0, t0


def run_gravity_cell(config: GravityCellConfig, outdir, *, engine: Engine | None = None,
                     force: bool = False, resume: bool = False, bin_width: float = 1.0,
                     top_layer: float = 1.5, n_blocks: int = 8,
                     progress: Callable[[str], None] | None = None,
                     timeout: float | None = None, max_segments_run: int | None = None) -> dict:
    """Run ``config`` in ``outdir`` to steady state, then reduce it (returns the summary).

    ``max_segments_run`` stops after that many segments in this call (for
    measuring throughput, or for splitting a long run; ``resume=True`` continues).
    """
    from .run import check_reduction, make_outdir

    check_reduction(bin_width=bin_width, n_blocks=n_blocks, top_layer=top_layer,
                    max_segments_run=max_segments_run)
    out = make_outdir(outdir)
    for name in (PROFILES, WALLS):
        check_output(out / name, force=force, name=name)
    work = out / WORK
    work.mkdir(exist_ok=True)
    engine = engine or find_engine()
    sp = work / "state.json"
    cfg = json.loads(json.dumps(config.as_dict()))
    if sp.exists():
        state = json.loads(sp.read_text())
        if resume and state["config"] != cfg:
            raise InvalidParameterError(f"cannot resume in {str(work)!r}: it was run with a "
                                        "different configuration; use another folder or "
                                        "--force")
        if not resume:
            if not force:
                raise OutputExistsError(f"{str(work)!r} holds a previous run; pass --resume "
                                        "to continue it or --force to start again")
            for f in work.iterdir():
                if f.is_file():
                    f.unlink()
            state = {"config": cfg, "segments": []}
    else:
        state = {"config": cfg, "segments": []}
    say = progress or (lambda msg: log.info(msg))
    grid = gravity_processor_grid(config, engine.nprocs)
    if not state["segments"]:
        packing = build_gravity_packing(config, np.random.default_rng(config.seed))
        (work / "cell.data").write_text(gravity_data_file(packing))
    t0 = time.perf_counter()
    ran = 0
    while (nxt := _next(config, state["segments"])) is not None:
        if max_segments_run is not None and ran >= max_segments_run:
            return {"finished": False, "segments": state["segments"]}
        kind, steps, every = nxt
        index = len(state["segments"])
        start = "cell.data" if index == 0 else f"seg_{index - 1}.restart"
        script = f"in.seg_{index}"
        (work / script).write_text(gravity_cell_script(
            config, index=index, kind=kind, steps=steps, start=start,
            lammps_seed=config.seed % 900000 + 1, dump_every=every, processors=grid,
            spring_anchor=_spring_anchor(config, work, kind)))
        say(f"segment {index} ({kind}): {steps} steps of {config.timestep:.4g} (d/g)^1/2, "
            f"{config.n_grains} grains")

        def tick(done, total, line, _i=index, _k=kind):
            say(f"  segment {_i} ({_k}) {100 * done / max(total, 1):5.1f}%  {line}")
        wall = engine.run(script, cwd=work, log_file=f"log.seg_{index}", total_steps=steps,
                          progress=tick, timeout=timeout)
        rec = {"index": index, "kind": kind, "steps": steps, "wallclock_s": wall,
               "dump_every": every,
               "atom_steps_per_s": config.n_grains * steps / wall if wall > 0 else None}
        series = read_gravity_series(work / f"walls_{index}.dat")
        if kind == "settle":
            ke = float(series["kinetic"][-1]) if len(series["kinetic"]) else math.inf
            rec["settled"] = ke < SETTLED_KE
            rec["final_kinetic"] = ke
        elif kind == "shear":
            prev = [s for s in state["segments"] if s["kind"] == "shear"]
            if prev:
                ok, det = _friction_test(read_gravity_series(
                    work / f"walls_{prev[-1]['index']}.dat"), series)
                rec["steady"], rec["steady_test"] = ok, det
                say(f"  steady-state test: {'passed' if ok else 'not yet'} ({det})")
        state["segments"].append(rec)
        ran += 1
        write_json(sp, state, force=True, name="run state")
    return reduce_gravity_run(config, out, engine=engine.as_dict(), force=force,
                              bin_width=bin_width, top_layer=top_layer, n_blocks=n_blocks,
                              wallclock=time.perf_counter() - t0)


def gravity_processor_grid(config: GravityCellConfig, nprocs: int):
    """MPI grid ``(px, py, pz)`` that never splits the vertical: the bed fills only the
    lower part of the box (the walls stand above the poured lattice), so a split in
    ``z`` leaves one rank nearly empty (measured: 2 ranks gave 1.05x of one with a
    ``z`` split).  ``processor_grid`` avoids its second axis, so ``z`` is passed there."""
    if nprocs <= 1:
        return None
    across = (2 * (config.inner_radius + config.gap) + 3 if config.geometry == "annular"
              else config.gap + 3)
    along = across if config.geometry == "annular" else config.lx_lattice
    px, pz, py = processor_grid(nprocs, along, config.lz_walls, across)
    return (px, py, pz)


def max_overlap(x, y, z, radius, *, lx: float | None = None) -> float:
    """Largest overlap ``r_i + r_j - |x_i - x_j|`` (d) among grains (periodic in x if ``lx``)."""
    from scipy.spatial import cKDTree

    pts = np.column_stack([x, y, z])
    if lx is not None:
        pts[:, 0] = np.mod(pts[:, 0], lx)
    tree = cKDTree(pts, boxsize=None if lx is None else [lx, np.inf, np.inf])
    rmax = float(np.max(radius))
    pairs = tree.query_pairs(2 * rmax, output_type="ndarray")
    if len(pairs) == 0:
        return 0.0
    d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
    if lx is not None:
        d[:, 0] -= lx * np.round(d[:, 0] / lx)
    dist = np.linalg.norm(d, axis=1)
    return float(np.max(radius[pairs[:, 0]] + radius[pairs[:, 1]] - dist))


def layer_profiles(ypos, vflow, vgrad, mask, *, edges, n_blocks: int = 8) -> pd.DataFrame:
    """Mean flow velocity and RMS fluctuations per ``y`` bin among the selected grains.

    Arrays ``(frames, grains)``; ``mask`` selects the grains of the layer in each frame.
    Errors: standard errors of block means over frames (``n_blocks`` blocks).
    """
    F = ypos.shape[0]
    nb = len(edges) - 1
    idx = np.digitize(ypos, edges) - 1
    sel = mask & (idx >= 0) & (idx < nb)
    rows = []
    blocks = np.array_split(np.arange(F), min(n_blocks, F))
    for b in range(nb):
        m = sel & (idx == b)
        n = int(m.sum())
        row = {"y": 0.5 * (edges[b] + edges[b + 1]), "n_samples": n}
        if n < 10:
            rows.append({**row, **{k: np.nan for k in ("V", "V_err", "dv_par", "dv_par_err",
                                                      "dv_perp", "dv_perp_err")}})
            continue
        V = vflow[m].mean()
        per = []
        for blk in blocks:
            mb = m[blk]
            if mb.sum() < 2:
                continue
            u, w = vflow[blk][mb], vgrad[blk][mb]
            per.append((u.mean(), u.std(), w.std()))
        per = np.array(per)
        err = per.std(axis=0, ddof=1) / math.sqrt(len(per)) if len(per) > 1 else np.full(3, np.nan)
        rows.append({**row, "V": V, "V_err": err[0],
                     "dv_par": float(np.sqrt(np.mean((vflow[m] - V) ** 2))),
                     "dv_par_err": err[1], "dv_perp": float(vgrad[m].std()),
                     "dv_perp_err": err[2]})
    return pd.DataFrame(rows)


def gap_coordinates(config: GravityCellConfig, frames) -> tuple[np.ndarray, ...]:
    """Each grain's distance from the moving wall and its velocity along the flow and
    across the gap, arrays ``(frames, grains)`` (d, ``(g d)^1/2``).

    Planar: ``y``, ``v_x``, ``v_y``.  Annular: ``r - R`` (``R`` the inner radius), the
    azimuthal and the radial velocity.  ``frames`` maps the dump columns to arrays.
    """
    x, y = frames["x"], frames["y"]
    if config.geometry == "annular":
        rr = np.hypot(x, y)
        ct, st = x / rr, y / rr
        return (rr - config.inner_radius, -st * frames["vx"] + ct * frames["vy"],
                ct * frames["vx"] + st * frames["vy"])
    return y, frames["vx"], frames["vy"]


def free_surface(frames) -> np.ndarray:
    """The free surface per frame, ``(frames, 1)`` (d): the 95th percentile of the
    grains' tops ``z + radius``."""
    return np.percentile(frames["z"] + frames["radius"], 95, axis=1)[:, None]


def reduce_gravity_run(config: GravityCellConfig, outdir, *, engine: dict | None = None,
                       force: bool = False, bin_width: float = 1.0, top_layer: float = 1.5,
                       n_blocks: int = 8, wallclock: float = math.nan) -> dict:
    """Wall friction, wall signal, top-layer and bulk profiles of a finished run."""
    out = Path(outdir)
    work = out / WORK
    state = json.loads((work / "state.json").read_text())
    prod = [s for s in state["segments"] if s["kind"] == "production"]
    if not prod:
        raise InputDataError(f"{str(work)!r} has no finished production segment")
    p = prod[-1]
    series = read_gravity_series(work / f"walls_{p['index']}.dat")
    frames = read_dump(work / f"dump_{p['index']}.txt", dump_columns(config))
    fsh, fsh_err = block_mean(series["f_shear"], n_blocks)
    fno, fno_err = block_mean(series["f_normal"], n_blocks)
    fr = fsh / fno
    fr_err = abs(fr) * math.hypot(fsh_err / fsh, fno_err / fno)
    x, y, z = frames["x"], frames["y"], frames["z"]
    r = frames["radius"]
    ypos, vflow, vgrad = gap_coordinates(config, frames)
    lx = None if config.geometry == "annular" else config.lx_lattice
    top = z + r
    surface = free_surface(frames)
    in_top = top >= surface - top_layer
    mid = 0.5 * np.median(surface)
    in_bulk = np.abs(z - mid) <= 1.0
    edges = np.arange(0.0, config.gap + 1e-9, bin_width)
    prof_top = layer_profiles(ypos, vflow, vgrad, in_top, edges=edges, n_blocks=n_blocks)
    prof_bulk = layer_profiles(ypos, vflow, vgrad, in_bulk, edges=edges, n_blocks=n_blocks)
    table = pd.concat([prof_top.assign(layer="top"), prof_bulk.assign(layer="bulk")],
                      ignore_index=True)
    ov = max_overlap(x[-1], y[-1], z[-1], r[-1], lx=lx)
    shears = [s for s in state["segments"] if s["kind"] == "shear"]
    steady = bool(shears and shears[-1].get("steady", False))
    warnings = []
    if not steady:
        warnings.append(f"steady state not reached after {len(shears)} shear segments")
    if ov > OVERLAP_BOUND:
        warnings.append(f"largest overlap {ov:.2g} d exceeds {OVERLAP_BOUND:g} d: raise the "
                        "stiffness")
    summary = {
        "friction": fr, "friction_err": fr_err, "f_shear": fsh, "f_shear_err": fsh_err,
        "f_normal": fno, "f_normal_err": fno_err,
        "wall_speed_mean": float(np.mean(series["v_wall"])),
        "wall_speed_rms": float(np.std(series["v_wall"])),
        "surface_height": float(np.median(surface)), "max_overlap": ov, "steady": steady,
        "n_grains": config.n_grains, "segments": state["segments"],
        "contact_model": config.contact_model(), "engine": engine or {},
        "wallclock_s": wallclock, "warnings": warnings,
        "units": {"length": "d", "speed": "(g d)^1/2", "force": "m g",
                  "time": "(d/g)^1/2", "friction": "F_shear/F_normal on the moving wall"},
    }
    parameters = {**config.as_dict(), "bin_width": bin_width, "top_layer": top_layer,
                  "n_blocks": n_blocks}
    with atomic_output(out / PROFILES, force=force, name=PROFILES) as fh:
        table.to_csv(fh, index=False, float_format="%.7g")
    write_sidecar(out / PROFILES, command="granshear dem gravity", parameters=parameters,
                  diagnostics=summary, warnings=warnings, force=force)
    walls = pd.DataFrame(series)
    walls.insert(1, "time", walls["step"] * config.timestep)
    with atomic_output(out / WALLS, force=force, name=WALLS) as fh:
        walls.to_csv(fh, index=False, float_format="%.7g")
    write_sidecar(out / WALLS, command="granshear dem gravity", parameters=parameters,
                  diagnostics={"columns": list(walls.columns)}, force=force)
    return summary
