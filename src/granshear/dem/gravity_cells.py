r"""The issue's large gravity cells (the ~7000-grain slab, the annulus) beside the base cell.

The flow curve, the fits and the finite-size runs of :mod:`granshear.dem.gravity_study`
are measured in a 635-grain cell (gap 10 d, filled 8 d).  The cells of issue 11's
item 1 are larger and deeper: a planar slab of gap 16 d filled to 20 d, and an
annulus of inner radius ``R`` (its wall curved, the shear stress falling as
:math:`1/r^2` across the gap).  This module reduces such runs the experiment's way
and at depth:

* :func:`depth_profiles` -- profiles across the gap in horizontal slabs of the bed,
  by depth below the free surface (``depth 0-2``, ``depth 2-4``, ...), beside the
  run's own top layer and mid-height bulk, each slab with its lithostatic pressure
  :math:`P = \phi \rho_s g_{eff}\, \mathrm{depth}`;
* :func:`layer_bands` -- per layer of a profiles table, the decay lengths of ``V``
  and of :math:`T^{1/2}` from the moving wall (:func:`granshear.dem.gravity_study.decay_length`)
  and the two-region fit of ``granshear fit`` (``delta, y_w, beta, alpha``), a pure
  function of the table (so the committed table regenerates its numbers);
* :func:`write_cells_study` -- ``gravity_cells.csv`` (one row per run and layer),
  ``gravity_cells_profiles.csv`` (the profiles those rows are fitted to) and, for the
  runs with stress dumps, ``gravity_cells_fluidity.csv``
  (:func:`granshear.dem.fluidity.run_fields`,
  ring bins and the cylindrical shear rate in the annulus); the sidecar holds the
  wall friction of every cell against the base cell's runs at the same wall speed,
  against the finite-size error quoted for the base cell, and the theories at the
  cell's own mid-height pressure.

Units ``d = m = g = 1`` (speeds ``(g d)^{1/2}``, pressures ``m g/d^2``); ``y`` is the
distance from the moving wall's grain centres (annulus: ``r - R``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import GranshearError, InputDataError, InvalidParameterError
from ..io import read_sidecar
from .config import DENSITY
from .gravity import GravityCellConfig, dump_columns
from .gravity_run import PROFILES, WORK, free_surface, gap_coordinates, layer_profiles
from .gravity_study import (_slab_weight_summary, _write, decay_length, gravity_run_row,
                            theory_columns)

__all__ = ["depth_layer_profiles", "depth_profiles", "layer_bands", "cell_rows",
           "write_cells_study", "PAPER_GLASS_BEADS"]

#: the paper's top-layer numbers for glass beads (Bocquet et al. 2001), in d
PAPER_GLASS_BEADS = {"delta": 4.7, "y_w": 2.8, "alpha": 0.4}

_PROFILE_COLUMNS = ("y", "n_samples", "V", "V_err", "dv_par", "dv_par_err", "dv_perp",
                    "dv_perp_err")


def depth_layer_profiles(config: GravityCellConfig, frames, *, slab: float = 2.0,
                         bin_width: float = 1.0, n_blocks: int = 8,
                         floor_margin: float = 1.0) -> pd.DataFrame:
    """Profiles across the gap in horizontal slabs by depth below the free surface.

    Parameters
    ----------
    config : GravityCellConfig
        The run's cell.
    frames : mapping
        Dump columns (``x, y, z, vx, vy, radius``) as arrays ``(frames, grains)``.
    slab : float
        Slab thickness (d); slab ``k`` holds the grains whose centres lie between
        ``k slab`` and ``(k + 1) slab`` below the frame's free surface
        (:func:`granshear.dem.gravity_run.free_surface`).
    bin_width : float
        Bin width across the gap (d).
    n_blocks : int
        Blocks of frames for the errors (:func:`granshear.dem.gravity_run.layer_profiles`).
    floor_margin : float
        Slabs reaching below ``floor_margin`` (d) above the floor are left out (the
        grains there rest on the glued floor).

    Returns
    -------
    pandas.DataFrame
        :func:`~granshear.dem.gravity_run.layer_profiles`' columns with ``layer``
        (``"depth A-B"``), ``depth_min``, ``depth_max`` and ``depth`` (the mean depth
        of the slab's grain-frames, d).
    """
    if not slab > 0 or not math.isfinite(slab):
        raise InvalidParameterError(f"slab must be a positive thickness in d, got {slab!r}")
    if not bin_width > 0:
        raise InvalidParameterError(f"bin_width must be positive (d), got {bin_width!r}")
    ypos, vflow, vgrad = gap_coordinates(config, frames)
    surface = free_surface(frames)
    depth = surface - np.asarray(frames["z"], float)
    h = float(np.median(surface))
    n_slabs = int(math.floor((h - floor_margin) / slab + 1e-9))
    if n_slabs < 1:
        raise InvalidParameterError(f"slab = {slab:g} d is thicker than the bed "
                                    f"({h:.3g} d above the floor); give a thinner slab")
    edges = np.arange(0.0, config.gap + 1e-9, bin_width)
    out = []
    for k in range(n_slabs):
        a, b = k * slab, (k + 1) * slab
        m = (depth >= a) & (depth < b)
        prof = layer_profiles(ypos, vflow, vgrad, m, edges=edges, n_blocks=n_blocks)
        out.append(prof.assign(layer=f"depth {a:g}-{b:g}", depth_min=a, depth_max=b,
                               depth=float(depth[m].mean()) if m.any() else math.nan))
    return pd.concat(out, ignore_index=True)


def _production(outdir):
    out = Path(outdir)
    try:
        side = read_sidecar(out / PROFILES, required=True, what="the run's sidecar")
    except OSError as exc:
        raise InputDataError(f"cannot read the run's sidecar in {str(out)!r}: {exc} "
                             "(is the run finished?)") from None
    cfg = GravityCellConfig.from_dict(side["parameters"])
    try:
        state = json.loads((out / WORK / "state.json").read_text())
    except OSError as exc:
        raise InputDataError(f"cannot read {str(out / WORK / 'state.json')!r}: {exc}") from None
    prod = [s for s in state["segments"] if s["kind"] == "production"]
    if not prod:
        raise InputDataError(f"{str(out / WORK)!r} has no finished production segment")
    return side, cfg, out / WORK / f"dump_{prod[-1]['index']}.txt"


def depth_profiles(outdir, *, slab: float = 2.0) -> pd.DataFrame:
    """:func:`depth_layer_profiles` of a finished ``granshear dem gravity`` run (reads its
    production dump), with the run's bin width and blocks, and each slab's lithostatic
    pressure ``P_litho = phi rho_s g_eff depth`` (``phi`` the bed's mean packing)."""
    from .parse import read_dump

    side, cfg, dump = _production(outdir)
    par = side["parameters"]
    frames = read_dump(dump, dump_columns(cfg))
    t = depth_layer_profiles(cfg, frames, slab=slab, bin_width=float(par.get("bin_width", 1.0)),
                             n_blocks=int(par.get("n_blocks", 8)))
    phi = gravity_run_row(outdir)["phi_mean"]
    t["P_litho"] = phi * DENSITY * cfg.gravity * t["depth"]
    return t


def _fit_table(q: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame({"y": q["y"], "v": q["V"], "v_err": q["V_err"],
                         "dv_par": q["dv_par"], "dv_par_err": q["dv_par_err"],
                         "dv_perp": q["dv_perp"], "dv_perp_err": q["dv_perp_err"],
                         "n": q["n_samples"]}).reset_index(drop=True)


def layer_bands(profiles: pd.DataFrame, *, gap: float, fluctuation: str = "perp") -> pd.DataFrame:
    """The band of every layer of a profiles table: decay lengths and the two-region fit.

    Parameters
    ----------
    profiles : pandas.DataFrame
        Rows of :func:`~granshear.dem.gravity_run.layer_profiles` with a ``layer`` column
        (a run's ``gravity_profiles.csv``, :func:`depth_profiles`, or both).
    gap : float
        The cell's gap (d): the fit's height, and ``gap - 1.5`` the outer end of the
        decay-length fits (the bin next to the wall at rest left out).
    fluctuation : str
        Fluctuation component fitted with the velocity (``"perp"`` or ``"par"``).

    Returns
    -------
    pandas.DataFrame
        One row per layer: ``lambda_V``, ``lambda_T`` (of ``((dv_par^2 + dv_perp^2)/2)^1/2``)
        with errors (:func:`granshear.dem.gravity_study.decay_length`), and ``delta, y_w,
        beta, alpha`` with standard errors, ``chi2_dof``, ``bins`` and ``fit_status``
        (:func:`granshear.fit.fit_two_region` as ``granshear fit`` runs it; a layer whose
        profiles cannot be fitted keeps NaN and the reason).
    """
    from ..fit import fit_two_region, prepare_profiles

    if not gap > 1.5:
        raise InvalidParameterError(f"gap must exceed 1.5 d, got {gap!r}")
    if "layer" not in profiles.columns:
        raise InvalidParameterError("profiles must have a 'layer' column (one group per layer)")
    rows = []
    for layer, q in profiles.groupby("layer", sort=False):
        q = q.sort_values("y")
        y = q["y"].to_numpy(float)
        s = np.sqrt((q["dv_par"] ** 2 + q["dv_perp"] ** 2) / 2).to_numpy(float)
        s_err = (np.sqrt((q["dv_par"] * q["dv_par_err"]) ** 2
                         + (q["dv_perp"] * q["dv_perp_err"]) ** 2) / (2 * s)).to_numpy(float)
        lv, lv_err = decay_length(y, q["V"], q["V_err"], y_max=gap - 1.5)
        lt, lt_err = decay_length(y, s, s_err, y_max=gap - 1.5)
        row = {"layer": layer, "lambda_V": lv, "lambda_V_err": lv_err,
               "lambda_T": lt, "lambda_T_err": lt_err}
        for c in ("depth", "depth_min", "depth_max", "P_litho"):
            if c in q.columns:
                row[c] = float(q[c].iloc[0])
        fit = {k: math.nan for k in ("delta", "delta_err", "y_w", "y_w_err", "beta", "beta_err",
                                     "alpha", "alpha_err", "chi2_dof")}
        try:
            prof = prepare_profiles(_fit_table(q), height=gap, fluctuation=fluctuation)
            f = fit_two_region(prof, height=gap, bin_width="auto", profile_y_w=True)
            s_ = f.stderr
            fit = {"delta": f.delta, "delta_err": s_["delta"], "y_w": f.y_w,
                   "y_w_err": s_["y_w"], "beta": f.beta, "beta_err": s_["beta"],
                   "alpha": f.alpha, "alpha_err": s_["alpha"], "chi2_dof": f.chi2_dof}
            status, bins = str(f.status), int(len(prof.y))
        except GranshearError as exc:
            status, bins = f"not fitted: {exc}", 0
        rows.append({**row, **fit, "bins": bins, "fit_status": status})
    return pd.DataFrame(rows)


def cell_rows(outdir, *, slab: float = 2.0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One finished run's band rows (top layer, bulk, depth slabs) and their profiles.

    Returns ``(bands, profiles)``: :func:`layer_bands` of the run's ``gravity_profiles.csv``
    (layers ``top`` and ``bulk``) and of :func:`depth_profiles`, each row with the run's
    cell (geometry, inner radius, lx, gap, filled height, grains), wall speed and wall
    friction (``friction_err_blocks``: the block error of the ratio, or the propagated
    ``friction_err`` where the run has no wall series; steadiness); the profiles with
    ``run`` and ``gap`` columns.
    """
    run = gravity_run_row(outdir)
    side, cfg, _ = _production(outdir)
    prof = pd.read_csv(Path(outdir) / PROFILES)
    prof = pd.concat([prof, depth_profiles(outdir, slab=slab)], ignore_index=True)
    bands = layer_bands(prof, gap=cfg.gap)
    info = {"run": run["run"], "geometry": cfg.geometry,
            "inner_radius": cfg.inner_radius if cfg.geometry == "annular" else math.nan,
            "lx": cfg.lx_lattice if cfg.geometry == "planar" else math.nan,
            "gap": cfg.gap, "fill_height": cfg.fill_height, "n_grains": run["n_grains"],
            "seed": cfg.seed, "U": run["U"], "friction": run["friction"],
            "friction_err_blocks": _err(run), "friction_err": run["friction_err"],
            "steady": run["steady"],
            "shear_segments": run["shear_segments"], "surface_height": run["surface_height"],
            "phi_mean": run["phi_mean"], "P_mid": run["P_mid"], "U_theory": run["U_theory"],
            "max_overlap": run["max_overlap"], "k_n": run["k_n"],
            "wallclock_s": run["wallclock_s"]}
    bands = pd.concat([pd.DataFrame([info] * len(bands)), bands], axis=1)
    return bands, prof.assign(run=run["run"], gap=cfg.gap)


def _err(row: dict) -> float:
    """The friction's block error, or the propagated one where the wall series is absent."""
    e = row["friction_err_blocks"]
    return float(e) if math.isfinite(e) else float(row["friction_err"])


def _friction_against(row: dict, refs: list[dict], fs_rel: float | None) -> list[dict]:
    """The cell's wall friction against each reference run at its wall speed; with the
    base cell's relative finite-size error ``fs_rel``, whether the difference lies within
    the reference's quoted error (statistical and size, added in quadrature) combined
    with the cell's statistical error."""
    out = []
    for r in refs:
        # the imposed speeds: the annulus' measured wall speed is that of its wall grains'
        # centres, a little off U at the radius R
        if not math.isclose(r["speed"], row["speed"], rel_tol=1e-6):
            continue
        d = row["friction"] - r["friction"]
        stat = math.hypot(_err(row), _err(r))
        entry = {"reference": r["run"], "reference_n_grains": r["n_grains"],
                 "reference_friction": r["friction"], "reference_err": _err(r),
                 "difference": d, "relative": d / r["friction"],
                 "sigma": d / stat if stat > 0 else math.nan}
        if fs_rel is not None and math.isfinite(fs_rel):
            quoted = math.hypot(_err(r), fs_rel * r["friction"])
            entry["quoted_error"] = quoted
            entry["within_quoted_error"] = bool(abs(d) <= math.hypot(quoted, _err(row)))
        out.append(entry)
    return out


def _throughput(outdir) -> dict:
    """A run's cost from its segments: atom-steps, wall-clock, the rate of each segment."""
    diag = read_sidecar(Path(outdir) / PROFILES, required=True,
                        what="the run's sidecar")["diagnostics"]
    segs, n = diag["segments"], int(diag["n_grains"])
    steps = sum(int(s.get("steps", 0)) for s in segs)
    wall = sum(float(s["wallclock_s"]) for s in segs)
    return {"n_grains": n, "steps": steps, "atom_steps": steps * n, "wallclock_s": wall,
            "atom_steps_per_s": steps * n / wall if wall > 0 else math.nan,
            "segments": [{"kind": s["kind"], "steps": int(s.get("steps", 0)),
                          "wallclock_s": float(s["wallclock_s"]),
                          "atom_steps_per_s": float(s.get("atom_steps_per_s", math.nan))}
                         for s in segs]}


def _against_theories(row: dict, th) -> dict:
    """The cell's wall friction minus each theory's at its ``P_mid``, in block errors."""
    err = _err(row)
    out = {}
    for k in ("mu_i_friction", "mu_i_depth_friction", "ngf_friction", "model_friction"):
        d = row["friction"] - float(th[k])
        out[k] = {"theory": float(th[k]), "difference": d,
                  "sigma": d / err if err > 0 else math.nan}
    return out


def write_cells_study(dirs, outdir, *, reference_dirs=(), force: bool = True, slab: float = 2.0,
                      fluidity_bin: float = 2.0) -> dict:
    """``gravity_cells.csv``, ``gravity_cells_profiles.csv``, ``gravity_cells_top_<run>.csv``
    (and ``gravity_cells_fluidity.csv``: the fluidity fields of the runs with stress dumps
    in 2 d x 2 d bins, the Zhang-Kamrin test of their bulk bins per run in the sidecar).

    ``dirs``: the finished large-cell runs (their dumps are read).  ``reference_dirs``: the
    base cell's runs (sidecars only); each cell's wall friction is compared with those at
    its wall speed and, if ``outdir`` holds ``gravity_finite_size.csv``, with the base
    cell's quoted finite-size error (its sidecar's ``finite_size_error_relative`` of the
    friction); and with the other cells of ``dirs`` at its wall speed (``against_cells``:
    the annulus against the slab).  The theories
    (:func:`granshear.dem.gravity_study.theory_columns`) are evaluated at each cell's own
    ``P_mid`` (planar cell of width ``gap - 1``; the annulus' curvature is not in them),
    the friction's difference from each in its block errors in ``against_theories``; the
    run's cost (atom-steps, wall-clock, each segment's rate) in ``throughput``.
    ``gravity_cells_top_<run>.csv`` is the cell's top layer in the table ``granshear fit``
    reads (``granshear fit FILE --height GAP`` reproduces the top row's fit).  Returns
    what was written (name -> rows).
    """
    from .fluidity import run_fields, zhang_kamrin_test

    dirs = [Path(d) for d in dirs]
    if not dirs:
        raise InvalidParameterError("dirs must name at least one finished gravity run")
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    bands, profs = zip(*(cell_rows(d, slab=slab) for d in dirs))
    bands, profs = pd.concat(bands, ignore_index=True), pd.concat(profs, ignore_index=True)
    def with_speed(d):
        side = read_sidecar(Path(d) / PROFILES, required=True, what="the run's sidecar")
        return {**gravity_run_row(d), "speed": float(side["parameters"]["speed"])}

    refs = [with_speed(d) for d in reference_dirs]
    fs_rel = None
    fs_side = read_sidecar(out / "gravity_finite_size.csv")
    if fs_side:
        summ = fs_side.get("diagnostics", {}).get("summary", {})
        fs_rel = max((v["friction"]["finite_size_error_relative"] for v in summ.values()),
                     default=None)
    runs = {}
    cells = [with_speed(d) for d in dirs]
    for d, row in zip(dirs, cells):
        th = theory_columns(pd.DataFrame([row])).iloc[0]
        others = [c for c in cells if c["run"] != row["run"]]
        runs[row["run"]] = {
            "friction": row["friction"], "friction_err_blocks": row["friction_err_blocks"],
            "against_base_cell": _friction_against(row, refs, fs_rel),
            "against_cells": _friction_against(row, others, None),
            "theories_at_P_mid": {k: float(th[k]) for k in ("mu_i_friction",
                                                            "mu_i_depth_friction",
                                                            "ngf_friction", "model_friction")},
            "against_theories": _against_theories(row, th),
            "throughput": _throughput(d)}
    written = {}
    _write(out, "gravity_cells.csv", bands, {"runs": [str(d) for d in dirs], "slab": slab,
                                             "reference_runs": [str(d) for d in reference_dirs]},
           {"runs": runs, "base_cell_finite_size_error_relative": fs_rel,
            "paper_glass_beads": PAPER_GLASS_BEADS,
            "layers": {"top": "grains whose tops are within top_layer of the free surface",
                       "bulk": "grains within 1 d of mid surface height",
                       "depth A-B": "grain centres A to B d below the free surface"},
            "estimators": {"lambda_V": "decay_length of V from its maximum to gap - 1.5 d",
                           "lambda_T": "decay_length of ((dv_par^2 + dv_perp^2)/2)^1/2",
                           "fit": "granshear.fit.fit_two_region, height = gap, fluctuation "
                                  "perp, bin width auto, profile_y_w"},
            "units": {"lengths": "d", "U": "(g d)^1/2", "P": "m g/d^2"}}, force)
    written["gravity_cells.csv"] = len(bands)
    _write(out, "gravity_cells_profiles.csv", profs, {"runs": [str(d) for d in dirs]},
           {"units": {"y": "d from the moving wall's grain centres (annulus: r - R)",
                      "V": "(g d)^1/2", "P_litho": "m g/d^2"}}, force)
    written["gravity_cells_profiles.csv"] = len(profs)
    for run, q in profs[profs["layer"] == "top"].groupby("run", sort=False):
        name = f"gravity_cells_top_{run}.csv"  # the camera's view, for `granshear fit`
        gap = float(q["gap"].iloc[0])
        _write(out, name, _fit_table(q.sort_values("y")),
               {"run": run, "height_for_fit": gap},
               {"layer": "top", "command": f"granshear fit {name} --height {gap:g}",
                "units": {"y": "d from the moving wall's grain centres (annulus: r - R)",
                          "v": "(g d)^1/2"}}, force)
        written[name] = len(q)
    fields, tests, weights = [], {}, {}
    for d in dirs:
        side = read_sidecar(d / PROFILES, required=True, what="the run's sidecar")
        par = side["parameters"]
        if not par.get("dump_stress"):
            continue
        row = gravity_run_row(d)
        t = run_fields(d, bin_width=fluidity_bin, bin_height=fluidity_bin).assign(
            run=d.name, U=row["U"])
        if par.get("geometry", "planar") == "planar":
            # the slabs' vertical stress against the weight above (the annulus' rings would
            # need area weights across the gap: not checked)
            weights[d.name] = _slab_weight_summary(d, row)
        try:
            tests[d.name] = zhang_kamrin_test(t, mask=t["bulk"])
        except InputDataError as exc:
            tests[d.name] = {"error": str(exc)}
        fields.append(t)
    if fields:
        allf = pd.concat(fields, ignore_index=True)
        _write(out, "gravity_cells_fluidity.csv", allf,
               {"runs": [str(d) for d in dirs],
                "bins": f"{fluidity_bin:g} d x {fluidity_bin:g} d (y, z), whole lx",
                "bulk": "more than 1.5 d from both walls, the floor and the surface"},
               {"zhang_kamrin": tests, "weight_check": weights,
                "units": {"stress": "m g/d^2", "g": "(g/d)^1/2", "dv": "(g d)^1/2"}}, force)
        written["gravity_cells_fluidity.csv"] = len(allf)
    return written
