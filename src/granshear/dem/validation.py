"""Gather finished studies into the small reduced tables of docs/validation/.

``python -m granshear.dem.validation ROOT OUTDIR`` reads the study folders under
``ROOT`` (``fc`` flow curve, ``bg`` Bagnold, ``rs`` restitution, ``bf`` body force,
``an`` annular, ``const`` constitutive; any may be missing) and writes one CSV per
table (with a JSON sidecar) plus the model columns computed here:

* ``flow_curve.csv``: the DEM friction, the default closure's (already in the study
  table) and the closure whose *viscosity* is the one measured in the same runs
  (``eta0, eta1, beta`` from the constitutive crossover fit; ``lambda0, eps0, ell``
  are not measured and keep their defaults), with its friction normalised at the
  largest speed so that the *shape* of the flow curve is compared.
* ``profiles_flow_curve.csv``: every flow-curve run's profiles with a ``U`` column.
* ``gravity_*.csv`` (issue 11): the finished ``granshear dem gravity`` runs in
  ``ROOT/gravity/*`` through :func:`granshear.dem.gravity_study.write_gravity_study`
  (flow curve with the theories, profiles, two-region fits, measured fluidity) for the
  speed-driven runs of the base cell; ``gravity_finite_size.csv`` (the band and the wall
  friction at one speed in cells of other sizes, seeds or stiffnesses, the quoted size errors
  from the steady runs within the overlap bound,
  :func:`granshear.dem.gravity_study.write_finite_size`) and ``gravity_stick_slip.csv``
  (the spring-driven runs beside ``granshear.dynamics``' phase diagram with the friction
  fitted to the flow curve, :func:`granshear.dem.gravity_slider.write_stick_slip_study`);
  ``gravity_cells*.csv`` (the issue's large cells, the ~7000-grain slab and the annulus:
  bands of the top layer, the mid-height bulk and slabs at depth, the wall friction against
  the base cell's, the other cells' and local mu(I), each cell's cost and its top layer for
  ``granshear fit``, :func:`granshear.dem.gravity_cells.write_cells_study`; their dumps are
  read); :func:`granshear.dem.gravity_study.split_gravity_runs` sorts the runs.
* ``model_body_force.csv``, ``model_annular.csv`` (:func:`compare_with_model`): the
  body-force and annular runs beside the model solved in the same configuration
  (pressure varying across the gap; annular curvature), for both choices of walls.
  They are computed from the committed ``profiles_*.csv`` and their sidecars alone,
  so ``python -m granshear.dem.validation --compare docs/validation`` redoes them
  without any LAMMPS run.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import atomic_output, read_sidecar, write_sidecar
from .run import load_run

__all__ = ["WALL_CHOICES", "build_tables", "compare_restitution", "compare_with_model"]


def _write(out: Path, name: str, table: pd.DataFrame, note: str, force: bool = True,
           extra: dict | None = None):
    path = out / name
    with atomic_output(path, force=force, name=name) as fh:
        table.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(path, command="python -m granshear.dem.validation",
                  parameters={"note": note}, diagnostics=extra or {}, force=force)


def _profiles(dirs, key):
    frames = []
    for value, d in dirs:
        r = load_run(d)
        t = r["profiles"].copy()
        t.insert(0, key, value)
        t.insert(1, "gap", r["stresses"]["gap"])
        frames.append(t)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _sub(root: Path, name: str, prefix: str):
    d = root / name
    if not d.exists():
        return []
    out = []
    for sub in sorted(d.iterdir()):
        if sub.is_dir() and sub.name.startswith(prefix) and (sub / "profiles.csv").exists():
            out.append((float(sub.name[len(prefix):]), sub))
    return sorted(out)


def build_tables(root: str | Path, outdir: str | Path) -> dict:
    """Write the reduced validation tables; returns a dict of what was written."""
    from ..model import Closure, flow_curve

    root, out = Path(root), Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    fits = {}
    cside = read_sidecar(root / "const" / "constitutive.csv")
    if cside is not None:
        fits = cside["diagnostics"]["fits"]
        for name in ("constitutive.csv", "constitutive_runs.csv"):
            if (root / "const" / name).exists():
                _write(out, name, pd.read_csv(root / "const" / name),
                       "bulk bins (or per-run bulk means) of the flow-curve runs",
                       extra={"fits": fits})
                written[name] = True
    fc = root / "fc" / "flow_curve.csv"
    if fc.exists():
        table = pd.read_csv(fc)
        cross = fits.get("viscosity_crossover_fit")
        if cross:
            e = float(load_run(_sub(root, "fc", "U_")[0][1])["config"].restitution)
            closure = Closure(eta0=cross["eta0"], eta1=cross["eta1"], beta=cross["beta"],
                              restitution=e)
            mu = np.ravel(flow_curve(closure, table["U"].to_numpy()).friction)
            table["model_measured_viscosity_friction"] = mu
            i = int(np.argmax(table["U"].to_numpy()))
            table["dem_shape"] = table["friction"] / table["friction"].iloc[i]
            table["model_measured_viscosity_shape"] = mu / mu[i]
            table["model_default_shape"] = (table["model_semi_friction"]
                                            / table["model_semi_friction"].iloc[i])
        _write(out, "flow_curve.csv", table, "constant-pressure flow curve: DEM vs model",
               extra={"measured_viscosity": cross})
        written["flow_curve.csv"] = True
        prof = _profiles(_sub(root, "fc", "U_"), "U")
        _write(out, "profiles_flow_curve.csv", prof, "profiles of the flow-curve runs")
    for name, sub, prefix, key, fname, target in (
            ("bagnold", "bg", "U_", "U", "bagnold.csv", "bagnold"),
            ("bagnold", "bg145", "U_", "U", "bagnold.csv", "bagnold_gap14.5"),
            ("bagnold", "bgk", "U_", "U", "bagnold.csv", "bagnold_stiff"),
            ("flow curve", "fck", "U_", "U", "flow_curve.csv", "flow_curve_stiff"),
            ("restitution", "rs", "e_", "e", "restitution.csv", "restitution"),
            ("restitution", "rs_bf", "e_", "e", "restitution.csv",
             "restitution_body_force")):
        p = root / sub / fname
        if p.exists():
            side = read_sidecar(p, required=True)
            _write(out, target + ".csv", pd.read_csv(p), f"{name} study table ({sub})",
                   extra={**side["diagnostics"], "config": side["parameters"]})
            _write(out, f"profiles_{target}.csv", _profiles(_sub(root, sub, prefix), key),
                   f"profiles of the {name} runs ({sub})")
            written[target] = True
    for sub, target, note in (
            ("const_rs", "constitutive_restitution_runs.csv",
             "bulk means per run of the restitution runs (U = 0.5)"),
            ("const_k", "constitutive_stiff_runs.csv",
             "bulk means per run of the stiff (k_n = 1e4 P d) flow-curve runs")):
        p = root / sub / "constitutive_runs.csv"
        if p.exists():
            fits_sub = read_sidecar(p.with_name("constitutive.csv"), required=True)
            _write(out, target, pd.read_csv(p), note,
                   extra={"fits": fits_sub["diagnostics"]["fits"]})
    for name, sub in (("body_force", "bf"), ("annular", "an"), ("default_run", "default")):
        d = root / sub
        if (d / "profiles.csv").exists():
            r = load_run(d)
            t = r["profiles"]
            _write(out, f"profiles_{name}.csv", t, f"profiles of the {name} run",
                   extra={"stresses": r["stresses"], "config": r["config"].as_dict(),
                          "wallclock_s": r["sidecar"]["diagnostics"]["wallclock_s"]})
            written[name] = True
            cam = d / "camera_profiles.csv"
            if cam.exists():  # annular: the experiment's profile code on the same frames
                side = read_sidecar(cam, required=True)["diagnostics"]
                _write(out, f"camera_profiles_{name}.csv", pd.read_csv(cam),
                       f"the {name} run through granshear.measure.profiles (camera view)",
                       extra={"against_profiles_csv": side["against_profiles_csv"],
                              "dump_interval_tau": side["dump_interval_tau"]})
                written[f"camera_{name}"] = True
    grav = root / "gravity"
    if grav.is_dir():  # issue 11: frictional grains under gravity (granshear dem gravity)
        from .gravity_slider import write_stick_slip_study
        from .gravity_study import split_gravity_runs, write_finite_size, write_gravity_study

        runs = split_gravity_runs(sorted(p.parent for p in grav.glob("*/gravity_profiles.csv")))
        if runs["flow_curve"]:
            written.update(write_gravity_study(runs["flow_curve"], out))
        if runs["finite_size"]:
            base = [d.name for d in runs["finite_size"] if d in runs["flow_curve"]]
            written.update(write_finite_size(runs["finite_size"], out,
                                             base_run=base[0] if base else None))
        if runs["cells"]:  # the slab and annulus, against the base cell's runs
            from .gravity_cells import write_cells_study

            refs = list(dict.fromkeys(runs["flow_curve"] + runs["finite_size"]))
            written.update(write_cells_study(runs["cells"], out, reference_dirs=refs))
        if runs["stick_slip"] and (out / "gravity_flow_curve.csv").exists():
            written.update(write_stick_slip_study(runs["stick_slip"],
                                                  out / "gravity_flow_curve.csv", out))
    written.update(compare_with_model(out))
    written.update(compare_restitution(out))
    return written


WALL_CHOICES = ("symmetric", "paper")
"""Model walls compared: identical Kapitza walls (as the DEM's two rough walls) and the
paper's pair (Kapitza at the moving wall, zero heat flux at the wall at rest)."""


def _walls(choice):
    from ..model.cell import PAPER_WALLS, Wall
    return (Wall.kapitza(), Wall.kapitza()) if choice == "symmetric" else PAPER_WALLS


def _solve(closure, U, gap, choice, **kwargs):
    """``solve_cell`` with the walls of ``choice``; returns ``(result, None)`` or, where
    the model has no steady state or the solver fails, ``(None, why)``."""
    from ..errors import GranshearError
    from ..model import solve_cell

    try:
        res = solve_cell(closure, U, gap, walls=_walls(choice), **kwargs)
    except GranshearError as exc:
        return None, str(exc)
    return (res, None) if res.success else (None, str(res.message))


def _lengths(y, v_over_u, s, y_min, s_err=None):
    """Decay lengths by the estimators of the text: log-linear fit of ``V/U`` and the
    two-exponential fit of ``s`` (:func:`granshear.dem.study.fit_decay_length`, weighted
    by ``s_err`` where given; the model's profiles are exact and get no error), both
    over the bins with ``y >= y_min``."""
    from .study import fit_decay_length
    keep = (y >= y_min) & (v_over_u > 0)
    slope = np.polyfit(y[keep], np.log(v_over_u[keep]), 1)[0] if keep.sum() >= 3 else np.nan
    sel = y >= y_min
    delta, delta_err = fit_decay_length(y[sel], s[sel], None if s_err is None else s_err[sel])
    return {"velocity_length": float(-1.0 / slope) if slope < 0 else math.nan,
            "s_delta": delta, "s_delta_err": delta_err if s_err is not None else None}


def _run_info(outdir: Path, name: str):
    path = outdir / f"profiles_{name}.csv"
    side = read_sidecar(path)
    if not (path.exists() and side is not None):
        return None
    diag = side["diagnostics"]
    return pd.read_csv(path), diag["config"], diag["stresses"]


def compare_with_model(outdir: str | Path, *, y_min: float = 2.5, force: bool = True) -> dict:
    r"""The body-force and annular DEM runs against the model in the same configuration.

    Reads ``profiles_body_force.csv`` / ``profiles_annular.csv`` and their sidecars in
    ``outdir`` (either may be missing) and writes ``model_body_force.csv`` and
    ``model_annular.csv``: per DEM bin ``y``, the DEM's ``V/U``, ``x = rho0 T/P``,
    ``phi`` and ``P`` (with errors) beside the model's, for both wall choices of
    :data:`WALL_CHOICES`.  The closure is the default at the run's restitution and
    ``phi_c``.

    * Body force: planar cell at the measured gap, ``solve_cell(..., body_force=g)``
      with ``G = m g d/(P_H d^3) = g`` in the DEM's units (``P_H = 1``, the load on the
      wall at rest), ``U`` in ``(P_H/(m rho0))^(1/2)``; ``x`` is the local
      ``rho0 T/P(y)``.
    * Annular: constant pressure equal to the measured normal stress on the inner
      cylinder, ``U/c`` at that pressure, curvature with the run's inner radius.  (The
      DEM holds the volume; its pressure varies little across the gap, 0.54 to 0.48.)

    The sidecars carry the frictions and the decay lengths of ``V/U`` and
    ``s = x^(1/2)`` of DEM and model by the same estimators, from ``y >= y_min``.
    Where the model has no steady state the model columns are NaN and the sidecar
    says why.
    """
    from ..model import Closure

    out = Path(outdir)
    written = {}
    for name in ("body_force", "annular"):
        info = _run_info(out, name)
        if info is None:
            continue
        prof, cfg, st = info
        closure = Closure(restitution=cfg["restitution"], phi_c=cfg["phi_c"])
        y = prof["y"].to_numpy(float)
        U = float(cfg["speed"])
        table = pd.DataFrame({"y": y, "dem_v_over_u": prof["V"] / U,
                              "dem_v_over_u_err": prof["V_err"] / U,
                              "dem_x": prof["x"], "dem_x_err": prof["x_err"],
                              "dem_phi": prof["phi"], "dem_pressure": prof["pressure"]})
        dem_s = np.sqrt(np.clip(prof["x"].to_numpy(float), 0, None))
        dem_s_err = prof["x_err"].to_numpy(float) / (2 * np.where(dem_s > 0, dem_s, np.nan))
        summary = {"dem": {"friction_moving_wall": st["sigma_bottom"] / st["p_bottom"],
                           "friction_moving_wall_err": st.get("friction_err"),
                           "sigma_over_P_ref": st["sigma_bottom"],
                           "pressure_moving_wall": st["p_bottom"],
                           **_lengths(y, table["dem_v_over_u"].to_numpy(), dem_s, y_min,
                                       dem_s_err)},
                   "y_min": y_min, "closure": closure.as_dict(),
                   "planar_minimum_gap_identical_walls":
                       2 * closure.delta * math.atanh(closure.delta / closure.ell)}
        if name == "body_force":
            gap, G, p_scale = float(st["gap"]), float(cfg["body_force"]), 1.0
            kwargs = {"body_force": G}
            U_model = U
            summary["configuration"] = (f"planar, gap {gap:.4g} d, body force G = {G:g} "
                                        f"toward the wall at rest, U = {U:g} (P_H/(m rho0))^1/2")
        else:
            gap, p_scale = float(st["gap"]), float(st["p_bottom"])
            kwargs = {"inner_radius": float(cfg["inner_radius"])}
            U_model = U / math.sqrt(p_scale)
            summary["configuration"] = (f"annular, R = {cfg['inner_radius']:g} d, gap {gap:.4g}"
                                        f" d, constant P = {p_scale:.4g} (inner wall), "
                                        f"U/c = {U_model:.4g}")
        for choice in WALL_CHOICES:
            key = f"model_{choice}"
            res, why = _solve(closure, U_model, gap, choice, **kwargs)
            if res is None:
                for col in ("v_over_u", "x", "phi", "pressure"):
                    table[f"{key}_{col}"] = np.nan
                summary[key] = {"success": False, "message": why}
                continue
            yy = np.clip(y, 0.0, gap)
            p = (res.sample(yy, "pressure_profile") if name == "body_force"
                 else np.ones_like(yy))
            x = res.sample(yy, "temperature") / p
            v = res.sample(yy, "velocity") / U_model
            table[f"{key}_v_over_u"] = v
            table[f"{key}_x"] = x
            table[f"{key}_phi"] = res.sample(yy, "packing_fraction")
            table[f"{key}_pressure"] = p * p_scale
            p0 = float(res.pressure_profile[0]) if name == "body_force" else 1.0
            summary[key] = {"success": True, "message": str(res.message),
                            "friction_moving_wall": float(res.friction) / p0,
                            "sigma_over_P_ref": float(res.friction) * p_scale,
                            "pressure_moving_wall": p0 * p_scale,
                            "wall_temperature": float(res.wall_temperature) / p0,
                            **_lengths(y, v, np.sqrt(np.clip(x, 0, None)), y_min)}
        _write(out, f"model_{name}.csv", table,
               f"{name} DEM run against the model in the same configuration",
               force=force, extra=summary)
        written[f"model_{name}"] = True
    return written


def compare_restitution(outdir: str | Path, *, force: bool = True) -> dict:
    r"""Decay length against restitution where the flow localises (body force).

    Reads ``restitution_body_force.csv`` (the DEM study: ``delta`` from the
    two-exponential fit of ``s = x^(1/2)`` beyond the point where ``V < U/2``),
    ``profiles_restitution_body_force.csv`` and the study's configuration, solves the
    model in the same configuration at every ``e`` and applies the *same* fit over
    the *same* bins to the model's ``s``.  The closure at ``e`` is the default one
    carried to that restitution as the paper's Eq. (delta) says
    (:meth:`granshear.model.Closure.at_restitution`: Enskog loss ``\propto 1 - e^2``,
    so ``delta \propto (1 - e^2)^(-1/2)``; where ``delta`` then reaches the Kapitza
    length there is no flowing state, and the row says so).  Writes
    ``model_restitution_body_force.csv``: per ``e`` the DEM's and the model's fitted
    lengths, the closure's ``delta`` and ``1 - e^2``; the sidecar holds
    power-law fits ``delta ~ (1 - e^2)^(-k)`` (the model's bulk ``k`` is 1/2).
    """
    from ..errors import GranshearError
    from ..model import Closure
    from .study import fit_decay_length, fit_power_law

    out = Path(outdir)
    study, prof = out / "restitution_body_force.csv", out / "profiles_restitution_body_force.csv"
    if not (study.exists() and prof.exists()):
        return {}
    table = pd.read_csv(study)
    profiles = pd.read_csv(prof)
    cfg = read_sidecar(study, required=True)["diagnostics"]["config"]
    U, G = float(cfg["speed"]), float(cfg["body_force"])
    rows, info = [], {}
    for _, row in table.iterrows():
        e = float(row["e"])
        p = profiles[np.isclose(profiles["e"], e)]
        y = p["y"].to_numpy(float)
        sel = (y >= row["fit_from_y"]) & (y < y.max())  # the study's bins: far wall left out
        reference = Closure(phi_c=cfg["phi_c"])
        out_row = {"e": e, "dem_delta": row["delta"], "dem_delta_err": row["delta_err"],
                   "fit_from_y": row["fit_from_y"],
                   "closure_delta": reference.delta * math.sqrt(
                       (1 - reference.restitution**2) / (1 - e * e)),
                   "one_minus_e2": 1 - e * e}
        try:
            closure, why = reference.at_restitution(e), None
        except GranshearError as exc:  # delta reaches ell: no flowing state
            closure, why = None, str(exc)
        for choice in WALL_CHOICES:
            res = None
            if closure is not None:
                res, why = _solve(closure, U, float(p["gap"].iloc[0]), choice, body_force=G)
            if res is not None:
                yy = np.clip(y[sel], 0, res.height)
                s = np.sqrt(np.clip(res.sample(yy, "temperature")
                                    / res.sample(yy, "pressure_profile"), 0, None))
                out_row[f"model_{choice}_delta"] = fit_decay_length(yy, s)[0]
                out_row[f"model_{choice}_friction"] = (float(res.friction)
                                                        / float(res.pressure_profile[0]))
            else:
                out_row[f"model_{choice}_delta"] = math.nan
                out_row[f"model_{choice}_friction"] = math.nan
                info[f"e={e:g} {choice}"] = why
        rows.append(out_row)
    t = pd.DataFrame(rows)
    fits = {}
    for col in ("dem_delta", "model_symmetric_delta", "model_paper_delta", "closure_delta"):
        ok = np.isfinite(t[col]) & (t[col] > 0)
        if ok.sum() >= 2:
            err = t["dem_delta_err"][ok] if col == "dem_delta" else None
            slope, k_err = fit_power_law(t["one_minus_e2"][ok], t[col][ok], err)[:2]
            fits[col] = {"k": -slope, "k_err": k_err, "points": int(ok.sum())}
    _write(out, "model_restitution_body_force.csv", t,
           "decay length against restitution with a body force: DEM vs model",
           force=force, extra={"power_law_fits": fits, "failures": info,
                               "configuration": f"planar, body force G = {G:g}, U = {U:g}",
                               "model_k": 0.5,
                               "closure": "Closure().at_restitution(e): eps0 ~ (1-e^2)/(1+e)"})
    return {"model_restitution_body_force": True}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", nargs="?", help="folder of finished studies (fc, bg, ...)")
    ap.add_argument("outdir")
    ap.add_argument("--compare", action="store_true",
                    help="only recompute the model comparisons from the tables in OUTDIR")
    args = ap.parse_args(argv)
    if args.compare:
        written = {**compare_with_model(args.outdir), **compare_restitution(args.outdir)}
    elif args.root is None:
        ap.error("ROOT is required unless --compare is given")
    else:
        written = build_tables(args.root, args.outdir)
    print(_written_text(written, args.outdir))


def _written_text(written: dict, outdir) -> str:
    """One line saying which tables (with their sidecars) were written in ``outdir``."""
    names = [n for n, ok in written.items() if ok]
    if not names:
        return f"nothing written in {outdir} (no finished tables to compare found there)"
    return f"wrote in {outdir}, with their sidecars: " + ", ".join(names)


if __name__ == "__main__":  # pragma: no cover
    main()
