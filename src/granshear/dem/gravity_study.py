r"""Gather gravity-cell runs into the flow curve of frictional grains, beside the theories.

:func:`gravity_flow_curve` reads finished run folders of ``granshear dem gravity``
(their ``gravity_profiles.csv.meta.json`` sidecars only, never the dumps) into one
row per run: the wall speed, the wall friction ``F_shear/F_normal`` with its
block error, whether the run was steady, the largest overlap, the size, and the
pressure scale needed to put the theories beside it.

Units.  The runs use ``d = m = g = 1`` (speeds in ``(g d)^{1/2}``); the theories
(:mod:`granshear.theories`) measure speeds in ``(P/\rho_s)^{1/2}``.  Under gravity
the pressure grows with depth, so one pressure must be chosen: the lithostatic
pressure at mid filled height,

.. math:: P_{mid} = \phi\, \rho_s\, g_{eff}\, h / 2, \qquad
          U_{th} = U / (P_{mid}/\rho_s)^{1/2} = U / (\phi g_{eff} h/2)^{1/2},

with ``h`` the measured surface height and ``phi`` the mean packing fraction of
the bed (grain volume over ``cross_section * h``).  The theories' planar cell is
the flowing width between the wall grains' surfaces, ``gap - 1``.  Besides the
theories at ``P_mid``, :func:`mu_i_depth_averaged` integrates the local
``mu(I)`` law over depth with the lithostatic ``P(z)`` and the shear rate of a
linear profile, weighted by ``P`` as the wall's force ratio is.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..io import atomic_output, read_sidecar, write_sidecar
from .config import DENSITY
from .gravity import GravityCellConfig
from .gravity_run import OVERLAP_BOUND, PROFILES, WALLS
from .study import fit_power_law

__all__ = ["friction_block_error", "gravity_run_row", "gravity_flow_curve", "theory_columns",
           "mu_i_depth_averaged",
           "flow_curve_trend", "write_gravity_tables", "fit_profiles", "fit_layers",
           "FIT_COLUMNS", "write_gravity_study", "stick_slip_signal", "decay_length",
           "finite_size_rows", "finite_size_summary", "same_cell_differences",
           "write_finite_size", "split_gravity_runs"]


def _sidecar(outdir) -> dict:
    p = Path(outdir) / PROFILES
    try:
        return read_sidecar(p, required=True, what="the run's sidecar")
    except OSError as exc:
        raise InputDataError(f"cannot read the run's sidecar {str(p)!r}: {exc} "
                             "(is the run finished?)") from None


def friction_block_error(walls: pd.DataFrame, n_blocks: int = 8) -> float:
    """Standard error of ``F_shear/F_normal`` from the ratios of block means.

    The run's ``friction_err`` propagates the block errors of the two forces as if
    independent; they are positively correlated (both follow the bed's pressure),
    so the ratio's own block scatter is the better, smaller estimate.
    """
    fs, fn = walls["f_shear"].to_numpy(float), walls["f_normal"].to_numpy(float)
    if len(fs) < 2 * n_blocks:
        return math.nan
    r = np.array([fs[b].mean() / fn[b].mean()
                  for b in np.array_split(np.arange(len(fs)), n_blocks)])
    return float(r.std(ddof=1) / math.sqrt(n_blocks))


def gravity_run_row(outdir) -> dict:
    """One finished gravity-cell run as a flat row (speeds in ``(g d)^1/2``)."""
    side = _sidecar(outdir)
    par, diag = side["parameters"], side["diagnostics"]
    cfg = GravityCellConfig.from_dict(par)
    h = float(diag["surface_height"])
    phi = cfg.n_grains * cfg.mean_volume / (cfg.cross_section * h)
    p_mid = phi * DENSITY * cfg.gravity * h / 2.0
    shears = [s for s in diag["segments"] if s["kind"] == "shear"]
    test = shears[-1].get("steady_test", {}) if shears else {}
    walls = Path(outdir) / WALLS
    ratio_err = (friction_block_error(pd.read_csv(walls), int(par.get("n_blocks", 8)))
                 if walls.exists() else math.nan)
    return {
        "run": Path(outdir).name, "U": float(diag["wall_speed_mean"]),
        "friction": float(diag["friction"]), "friction_err": float(diag["friction_err"]),
        "friction_err_blocks": ratio_err,
        "steady": bool(diag["steady"]), "shear_segments": len(shears),
        "steady_previous": test.get("previous", math.nan),
        "steady_last": test.get("last", math.nan),
        "max_overlap": float(diag["max_overlap"]), "n_grains": int(diag["n_grains"]),
        "lx": cfg.lx_lattice, "gap": cfg.gap, "fill_height": cfg.fill_height,
        "surface_height": h, "phi_mean": phi, "gravity": cfg.gravity,
        "friction_p": cfg.friction, "restitution": cfg.restitution,
        "k_n": float(diag["contact_model"]["k_n"]),
        "P_mid": p_mid, "U_theory": float(diag["wall_speed_mean"]) / math.sqrt(p_mid / DENSITY),
        "wall_displacement": float(diag["wall_speed_mean"]) * cfg.segment_time,
        "wallclock_s": float(sum(s["wallclock_s"] for s in diag["segments"])),
    }


def gravity_flow_curve(dirs) -> pd.DataFrame:
    """Rows of :func:`gravity_run_row` for every folder in ``dirs``, sorted by speed."""
    rows = [gravity_run_row(d) for d in dirs]
    if not rows:
        raise InvalidParameterError("dirs must name at least one finished gravity run")
    return pd.DataFrame(rows).sort_values("U", ignore_index=True)


def mu_i_depth_averaged(theory, U, *, height: float, surface: float, phi: float,
                        gravity: float = 1.0, n: int = 400) -> np.ndarray:
    r"""The local ``mu(I)`` wall friction averaged over depth as the wall's force ratio is.

    .. math:: \frac{F_s}{F_n} = \frac{\int_0^h \mu(I(z)) P(z)\,dz}{\int_0^h P(z)\,dz},
              \quad P = \phi \rho_s g (h - z), \quad
              I = \frac{U}{H} d \left(\frac{\rho_s}{P}\right)^{1/2}

    (a linear velocity profile across the flowing width ``H = height``, no slip).

    Parameters
    ----------
    theory : granshear.theories.MuI
        Supplies ``friction_law(I)``.
    U : array_like
        Wall speeds, ``(g d)^1/2``.
    height, surface : float
        Flowing width across the gap and surface height ``h`` (d).
    phi, gravity : float
        Packing fraction and effective gravity over ``g``.
    n : int
        Depth nodes (midpoint rule; the integrand is bounded).
    """
    U = np.atleast_1d(np.asarray(U, dtype=float))
    if not np.all(np.isfinite(U) & (U > 0)):
        raise InvalidParameterError("U must be finite and > 0 ((g d)^1/2)")
    for name, v in (("height", height), ("surface", surface), ("phi", phi),
                    ("gravity", gravity)):
        if not (math.isfinite(v) and v > 0):
            raise InvalidParameterError(f"{name} must be finite and > 0, got {v!r}")
    depth = (np.arange(n) + 0.5) / n * surface
    P = phi * DENSITY * gravity * depth
    I = (U[:, None] / height) / np.sqrt(P[None, :] / DENSITY)
    mu = np.asarray(theory.friction_law(I), dtype=float)
    return (mu * P[None, :]).sum(axis=1) / P.sum()


def theory_columns(table: pd.DataFrame) -> pd.DataFrame:
    """The theories' wall friction beside each run (see the module docstring for units).

    Adds ``mu_i_friction`` (``MuI()`` at ``P_mid``), ``mu_i_depth_friction``
    (:func:`mu_i_depth_averaged`), ``ngf_friction`` (``NGF()`` at ``P_mid``) and
    ``model_friction`` (the paper's semi-infinite cell, default closure at the runs'
    restitution, speed converted with :func:`granshear.theories.model_speed_unit`).
    """
    from ..model import Closure, flow_curve
    from ..theories import NGF, MuI, model_speed_unit

    t = table.copy()
    mui, ngf = MuI(), NGF()
    H = t["gap"].to_numpy() - 1.0
    out = {k: [] for k in ("mu_i_friction", "mu_i_depth_friction", "ngf_friction",
                           "model_friction")}
    for i, row in enumerate(t.itertuples()):
        r = mui.solve_cell(row.U_theory, H[i])
        out["mu_i_friction"].append(r.friction if r.success else math.nan)
        out["mu_i_depth_friction"].append(float(mu_i_depth_averaged(
            mui, row.U, height=H[i], surface=row.surface_height, phi=row.phi_mean,
            gravity=row.gravity)[0]))
        r = ngf.solve_cell(row.U_theory, H[i])
        out["ngf_friction"].append(r.friction if r.success else math.nan)
        closure = Closure().at_restitution(row.restitution)
        fc = flow_curve(closure, [row.U_theory / model_speed_unit(closure)])
        out["model_friction"].append(float(np.ravel(fc.friction)[0]))
    for k, v in out.items():
        t[k] = v
    return t


def flow_curve_trend(U, friction, friction_err=None) -> dict:
    """Power law ``friction ~ U^a`` and the verdict: weakening, strengthening or flat.

    The verdict needs ``|a| > 2 a_err``; ``a_err`` from the errors inflated by
    the scatter (:func:`granshear.dem.study.fit_power_law`).
    """
    a, a_err, A = fit_power_law(U, friction, friction_err)
    if not math.isfinite(a):
        verdict = "undetermined"
    elif a > 2 * a_err:
        verdict = "strengthening"
    elif a < -2 * a_err:
        verdict = "weakening"
    else:
        verdict = "flat within errors"
    U = np.asarray(U, float)
    return {"exponent": a, "exponent_err": a_err, "prefactor": A, "verdict": verdict,
            "points": int(np.isfinite(np.asarray(friction, float)).sum()),
            "decades": float(np.log10(U.max() / U.min())) if len(U) > 1 else 0.0}


def write_gravity_tables(dirs, outdir, *, name: str = "gravity_flow_curve.csv",
                         force: bool = True) -> dict:
    """Write the flow-curve table (with theory columns) and its JSON sidecar; returns the trend."""
    table = theory_columns(gravity_flow_curve(dirs))
    err = table["friction_err_blocks"].where(table["friction_err_blocks"].notna(),
                                             table["friction_err"])
    trend = flow_curve_trend(table["U"], table["friction"], err)
    trend_propagated = flow_curve_trend(table["U"], table["friction"], table["friction_err"])
    steady = table["steady"].to_numpy(bool)
    trend_steady = (flow_curve_trend(table["U"][steady], table["friction"][steady],
                                     err[steady]) if steady.sum() > 1 else None)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    with atomic_output(path, force=force, name=name) as fh:
        table.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(path, command="granshear.dem.gravity_study.write_gravity_tables",
                  parameters={"runs": [str(d) for d in dirs],
                              "pressure_scale": "P_mid = phi rho_s g h/2 (lithostatic at "
                              "mid surface height); U_theory = U/(P_mid/rho_s)^1/2",
                              "theory_height": "gap - 1 (between the wall grains' surfaces)"},
                  diagnostics={"trend_all": trend, "trend_steady": trend_steady,
                               "trend_propagated_errors": trend_propagated,
                               "trend_errors": "friction_err_blocks (ratio of block means)",
                               "units": {"U": "(g d)^1/2", "U_theory": "(P_mid/rho_s)^1/2",
                                         "P_mid": "m g/d^2", "friction": "F_shear/F_normal"}},
                  force=force)
    return {"table": table, "trend": trend, "trend_steady": trend_steady}


#: columns of the profiles table ``granshear fit`` reads (granshear.fit.prepare_profiles)
FIT_COLUMNS = ("y", "v", "v_err", "dv_par", "dv_par_err", "dv_perp", "dv_perp_err", "n")


def fit_profiles(outdir, layer: str = "top") -> pd.DataFrame:
    """One layer of a run's ``gravity_profiles.csv`` in the table ``granshear fit`` reads.

    ``layer`` is ``"top"`` (the grains within ``top_layer`` of the free surface,
    what the experiment's camera sees) or ``"bulk"`` (mid depth).  ``y`` is the
    distance from the moving wall's grain centres (d); ``v`` the mean flow
    velocity and ``dv_par``/``dv_perp`` the RMS fluctuations along the flow and
    across the gap, in ``(g d)^1/2``; unresolved bins stay NaN (``granshear fit``
    drops them with a warning).
    """
    p = Path(outdir) / PROFILES
    try:
        t = pd.read_csv(p)
    except OSError as exc:
        raise InputDataError(f"cannot read {str(p)!r}: {exc}") from None
    if "layer" not in t.columns or layer not in set(t["layer"]):
        raise InvalidParameterError(f"layer must be one of {sorted(set(t.get('layer', [])))} "
                                    f"in {str(p)!r}, got {layer!r}")
    t = t[t["layer"] == layer]
    out = pd.DataFrame({"y": t["y"], "v": t["V"], "v_err": t["V_err"],
                        "dv_par": t["dv_par"], "dv_par_err": t["dv_par_err"],
                        "dv_perp": t["dv_perp"], "dv_perp_err": t["dv_perp_err"],
                        "n": t["n_samples"]})
    return out.reset_index(drop=True)[list(FIT_COLUMNS)]


def fit_layers(dirs, *, layers=("top", "bulk"), fluctuation: str = "perp") -> pd.DataFrame:
    """The two-region fit (as ``granshear fit`` runs it) of each run's layers.

    One row per run and layer: ``delta, y_w, beta, alpha`` with standard errors,
    ``chi2_dof`` and the fit's ``status``; the height is the run's gap.
    """
    from ..fit import fit_two_region, prepare_profiles

    rows = []
    for d in dirs:
        row = gravity_run_row(d)
        for layer in layers:
            prof = prepare_profiles(fit_profiles(d, layer), height=row["gap"],
                                    fluctuation=fluctuation)
            fit = fit_two_region(prof, height=row["gap"], bin_width="auto", profile_y_w=True)
            s = fit.stderr
            rows.append({"run": row["run"], "U": row["U"], "layer": layer,
                         "steady": row["steady"], "n_grains": row["n_grains"],
                         "delta": fit.delta, "delta_err": s["delta"], "y_w": fit.y_w,
                         "y_w_err": s["y_w"], "beta": fit.beta, "beta_err": s["beta"],
                         "alpha": fit.alpha, "alpha_err": s["alpha"],
                         "chi2_dof": fit.chi2_dof, "status": fit.status,
                         "bins": int(len(prof.y))})
    return pd.DataFrame(rows)


def _write(out: Path, name: str, table: pd.DataFrame, parameters: dict, diagnostics: dict,
           force: bool):
    path = out / name
    with atomic_output(path, force=force, name=name) as fh:
        table.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(path, command="granshear.dem.gravity_study.write_gravity_study",
                  parameters=parameters, diagnostics=diagnostics, force=force)



def _slab_weight_summary(run_dir, row) -> dict:
    """The stress check of a planar run: 1 d slabs across the gap against the weight above.

    The range of the slabs' vertical-stress-to-weight ratio between 1 d above the floor and
    1 d below the surface, and :func:`~granshear.dem.fluidity.lithostatic_gradient` there;
    ``row`` is the run's :func:`gravity_run_row`.
    """
    from .fluidity import lithostatic_gradient, run_fields, weight_check

    w = weight_check(run_fields(run_dir), width=row["gap"] - 1.0, gravity=row["gravity"])
    inner = w[(w["z"] > 1.0) & (w["z"] < row["surface_height"] - 1.0)]
    return {"slab_ratio_min": float(inner["ratio"].min()),
            "slab_ratio_max": float(inner["ratio"].max()),
            **lithostatic_gradient(w, z_min=1.0, z_max=row["surface_height"] - 1.0,
                                   gravity=row["gravity"])}


def write_gravity_study(dirs, outdir, *, force: bool = True, fluidity_bin: float = 2.0) -> dict:
    """All reduced tables of a set of gravity runs (issue 11), for docs/validation.

    * ``gravity_flow_curve.csv``: :func:`write_gravity_tables`;
    * ``gravity_profiles.csv``: every run's top-layer and bulk profiles with a ``U`` column;
    * ``gravity_fit.csv``: :func:`fit_layers` of every run's top layer and bulk;
    * ``gravity_top_U<U>.csv``: each run's top layer as ``granshear fit`` reads it
      (``granshear fit gravity_top_U0.2.csv --height 10 -o fit.json``);
    * ``gravity_fluidity.csv``: for the runs with stress dumps, the bins of
      :func:`granshear.dem.fluidity.run_fields` (with ``U``), and in the sidecar the
      Zhang-Kamrin collapse test of the bulk bins of all of them together and per run.

    Returns what was written (name -> rows).
    """
    from .fluidity import run_fields, zhang_kamrin_test

    dirs = [Path(d) for d in dirs]
    out = Path(outdir)
    res = write_gravity_tables(dirs, out, force=force)
    written = {"gravity_flow_curve.csv": len(res["table"])}
    speeds = {d: gravity_run_row(d)["U"] for d in dirs}
    prof = pd.concat([pd.read_csv(d / PROFILES).assign(U=speeds[d]) for d in dirs],
                     ignore_index=True)
    _write(out, "gravity_profiles.csv", prof, {"runs": [str(d) for d in dirs]},
           {"units": {"y": "d from the moving wall's grain centres", "V": "(g d)^1/2"},
            "layers": {"top": "grains within top_layer of the free surface",
                       "bulk": "grains within 1 d of mid surface height"}}, force)
    written["gravity_profiles.csv"] = len(prof)
    fits = fit_layers(dirs)
    _write(out, "gravity_fit.csv", fits, {"runs": [str(d) for d in dirs],
                                          "fit": "granshear.fit.fit_two_region, height = gap, "
                                          "fluctuation perp, bin width auto"},
           {"paper_glass_beads": {"delta": 4.7, "y_w": 2.8, "alpha": 0.4}}, force)
    written["gravity_fit.csv"] = len(fits)
    for d in dirs:  # the camera's view, ready for `granshear fit FILE --height GAP`
        name = f"gravity_top_U{speeds[d]:g}.csv"
        _write(out, name, fit_profiles(d, "top"),
               {"run": str(d), "height_for_fit": gravity_run_row(d)["gap"]},
               {"layer": "top", "units": {"y": "d", "v": "(g d)^1/2"}}, force)
        written[name] = int(len(fit_profiles(d, "top")))
    fields, tests, weights = [], {}, {}
    for d in dirs:
        side = read_sidecar(d / PROFILES, required=True, what="the run's sidecar")
        if not side["parameters"].get("dump_stress"):
            continue
        # 1 d bins resolve the grains' layering, not a packing fraction (phi 0.43-0.71
        # in the bulk of one run): the fluidity test uses 2 d x 2 d bins
        t = run_fields(d, bin_width=fluidity_bin, bin_height=fluidity_bin).assign(U=speeds[d])
        # the stress test on the same run: 1 d slabs across the gap against the weight above
        row = gravity_run_row(d)
        weights[d.name] = _slab_weight_summary(d, row)
        fields.append(t)
        try:
            tests[d.name] = zhang_kamrin_test(t, mask=t["bulk"])
        except InputDataError as exc:
            tests[d.name] = {"error": str(exc)}
    if fields:
        allf = pd.concat(fields, ignore_index=True)
        try:
            tests["all"] = zhang_kamrin_test(allf, mask=allf["bulk"])
        except InputDataError as exc:
            tests["all"] = {"error": str(exc)}
        _write(out, "gravity_fluidity.csv", allf,
               {"runs": [str(d) for d in dirs],
                "bins": f"{fluidity_bin:g} d x {fluidity_bin:g} d (y, z), whole lx",
                "bulk": "more than 1.5 d from both walls, the floor and the surface"},
               {"zhang_kamrin": tests, "weight_check": weights,
                "units": {"stress": "m g/d^2", "g": "(g/d)^1/2", "dv": "(g d)^1/2",
                          "g_d_over_dv": "dimensionless"}}, force)
        written["gravity_fluidity.csv"] = len(allf)
    return written


def stick_slip_signal(outdir, **classify) -> dict:
    """Stick-slip or steady sliding of a spring-driven run, from the wall's velocity.

    Reads ``gravity_walls.csv`` (production) and classifies the wall's velocity
    along the flow with :func:`granshear.dynamics.classify_velocity` (the code that
    classifies the model's slider), at the spring's drive speed; ``classify``
    passes its thresholds.  Adds the mean and RMS wall velocity and the spring
    force's friction ``F_spring/F_normal`` (mean, RMS), and the run's size and
    drive (``drive_speed``, ``spring_stiffness`` per unit wall area, ``gravity``).
    """
    from ..dynamics import classify_velocity

    side = _sidecar(outdir)
    cfg = GravityCellConfig.from_dict(side["parameters"])
    if cfg.drive != "spring":
        raise InvalidParameterError(f"{str(outdir)!r} was run with drive={cfg.drive!r}; "
                                    "stick-slip needs drive='spring'")
    w = pd.read_csv(Path(outdir) / WALLS)
    t, v = w["time"].to_numpy(float), w["v_wall"].to_numpy(float)
    res = classify_velocity(t, v, cfg.drive_speed, **classify)
    fr = w["f_spring"].to_numpy(float) / w["f_normal"].to_numpy(float)
    return {**res, "v_mean": float(v.mean()), "v_rms": float(v.std()),
            "spring_friction_mean": float(fr.mean()), "spring_friction_rms": float(fr.std()),
            "drive_speed": cfg.drive_speed, "spring_stiffness": cfg.spring_stiffness,
            "gravity": cfg.gravity, "n_grains": cfg.n_grains,
            "duration": float(t[-1] - t[0]),
            "wallclock_s": float(sum(s["wallclock_s"] for s in side["diagnostics"]["segments"]))}


# ------------------------------------------------------------------ finite size
def decay_length(y, q, q_err=None, *, y_max: float | None = None) -> tuple[float, float]:
    """Decay length of a profile away from the moving wall: ``-1/slope`` of ``ln q(y)``.

    Weighted least squares (weights ``(q/q_err)^2``) over the bins from the profile's
    maximum out to ``y_max`` (default: all bins), skipping non-positive values; the error
    from the fit's covariance, inflated by ``(chi^2/dof)^{1/2}`` when that exceeds 1.
    Returns ``(nan, nan)`` with fewer than 3 bins or a profile that does not decay.
    """
    y, q = np.asarray(y, float), np.asarray(q, float)
    e = np.full_like(q, np.nan) if q_err is None else np.asarray(q_err, float)
    start = int(np.nanargmax(q)) if np.isfinite(q).any() else 0
    sel = (np.arange(y.size) >= start) & np.isfinite(q) & (q > 0)
    if y_max is not None:
        sel &= y <= y_max
    if sel.sum() < 3:
        return math.nan, math.nan
    yy, lq = y[sel], np.log(q[sel])
    w = (q[sel] / e[sel]) ** 2 if q_err is not None else np.ones_like(yy)
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    if (w > 0).sum() < 3:
        return math.nan, math.nan
    A = np.column_stack([np.ones_like(yy), yy])
    W = np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(A * W, lq * W[:, 0], rcond=None)
    chi2 = float((w * (lq - A @ coef) ** 2).sum() / max(1, len(yy) - 2))
    cov = np.linalg.pinv((A * W).T @ (A * W)) * (max(1.0, chi2) if q_err is not None else chi2)
    slope, serr = float(coef[1]), float(math.sqrt(cov[1, 1]))
    if slope >= 0:
        return math.nan, math.nan
    return -1.0 / slope, serr / slope**2


def finite_size_rows(outdir) -> list[dict]:
    """A speed-driven run's band for the finite-size table, one row per layer.

    ``lambda_V``: :func:`decay_length` of the velocity ``V``; ``lambda_T``: of
    ``T^{1/2} ~ ((dv_par^2 + dv_perp^2)/2)^{1/2}`` (the two fluctuation components the
    profiles hold), both from the moving wall out to ``gap - 1.5`` d (the last bin, next
    to the wall at rest, left out).  With the run's size, wall friction (block error),
    steadiness and seed.
    """
    row = gravity_run_row(outdir)
    side = _sidecar(outdir)
    prof = pd.read_csv(Path(outdir) / PROFILES)
    out = []
    for layer, q in prof.groupby("layer", sort=False):
        y = q["y"].to_numpy(float)
        s = np.sqrt((q["dv_par"] ** 2 + q["dv_perp"] ** 2) / 2).to_numpy(float)
        s_err = (np.sqrt((q["dv_par"] * q["dv_par_err"]) ** 2
                         + (q["dv_perp"] * q["dv_perp_err"]) ** 2) / (2 * s)).to_numpy(float)
        lv, lv_err = decay_length(y, q["V"], q["V_err"], y_max=row["gap"] - 1.5)
        lt, lt_err = decay_length(y, s, s_err, y_max=row["gap"] - 1.5)
        out.append({"run": row["run"], "n_grains": row["n_grains"], "lx": row["lx"],
                    "fill_height": row["fill_height"], "gap": row["gap"],
                    "seed": int(side["parameters"]["seed"]), "U": row["U"],
                    "k_n": row["k_n"], "friction": row["friction"],
                    "friction_err_blocks": row["friction_err_blocks"],
                    "steady": row["steady"], "shear_segments": row["shear_segments"],
                    "surface_height": row["surface_height"], "max_overlap": row["max_overlap"],
                    "layer": layer, "lambda_V": lv, "lambda_V_err": lv_err,
                    "lambda_T": lt, "lambda_T_err": lt_err,
                    "wallclock_s": row["wallclock_s"]})
    return out


def _admitted(r) -> bool:
    """A run that may set a quoted error: steady, its largest overlap within the bound."""
    return bool(r["steady"]) and float(r["max_overlap"]) <= OVERLAP_BOUND


def finite_size_summary(table: pd.DataFrame, base_run: str | None = None) -> dict:
    """Finite-size errors: per quantity, the base run's value and each other run's
    difference from it, also in units of their combined errors.

    ``finite_size_error_relative`` is the largest relative difference among the runs that
    are steady and whose largest overlap stays within ``OVERLAP_BOUND`` (``admitted``; a
    run outside the bound measures softer grains, not only another size);
    ``finite_size_error_relative_all`` the largest over every run, and ``excluded`` the
    runs left out.  ``base_run`` defaults to the smallest cell, at the default seed if it
    was run.
    """
    out = {}
    if base_run is None:
        small = table[table["n_grains"] == table["n_grains"].min()]
        default = small[small["seed"] == GravityCellConfig().seed]
        base_run = (default if len(default) else small)["run"].iloc[0]
    if base_run not in set(table["run"]):
        raise InvalidParameterError(f"base_run {base_run!r} is not in the table; give one of "
                                    f"{sorted(set(table['run']))}")
    for layer, t in table.groupby("layer", sort=False):
        base = t[t["run"] == base_run].iloc[0]
        rows = {}
        for q in ("friction", "lambda_V", "lambda_T"):
            e = "friction_err_blocks" if q == "friction" else f"{q}_err"
            diffs = {}
            for _, r in t.iterrows():
                if r["run"] == base["run"]:
                    continue
                d = float(r[q] - base[q])
                comb = float(math.hypot(r[e], base[e]))
                diffs[r["run"]] = {"difference": d, "relative": d / float(base[q]),
                                   "sigma": d / comb if comb > 0 else math.nan,
                                   "admitted": _admitted(r)}
            def largest(admitted_only):
                rel = [abs(v["relative"]) for v in diffs.values()
                       if math.isfinite(v["relative"]) and (v["admitted"] or not admitted_only)]
                return max(rel) if rel else math.nan

            rows[q] = {"base_run": base["run"], "base": float(base[q]),
                       "base_err": float(base[e]), "others": diffs,
                       "finite_size_error_relative": largest(True),
                       "finite_size_error_relative_all": largest(False),
                       "excluded": sorted(k for k, v in diffs.items() if not v["admitted"])}
        out[layer] = rows
    return out


def same_cell_differences(table: pd.DataFrame) -> dict:
    """Runs of one cell (``lx``, filled height, gap) that differ in packing or stiffness.

    Per layer, every pair of such runs: which of ``seed`` and ``k_n`` differ, and the
    second run's difference from the first in ``friction``, ``lambda_V`` and ``lambda_T``
    with its combined standard errors (two seeds at one stiffness: the packing spread at
    that size; two stiffnesses at one seed: the stiffness's effect).  Keys
    ``"<run_a> vs <run_b>"``.
    """
    out: dict = {}
    for layer, t in table.groupby("layer", sort=False):
        pairs = {}
        for _, g in t.groupby(["lx", "fill_height", "gap"], sort=False):
            g = g.reset_index(drop=True)
            for i in range(len(g)):
                for j in range(i + 1, len(g)):
                    a, b = g.iloc[i], g.iloc[j]
                    # the stiffness as a number: the default one is recomputed per run
                    differ = ([] if a["seed"] == b["seed"] else ["seed"]) + (
                        [] if math.isclose(a["k_n"], b["k_n"], rel_tol=1e-3) else ["k_n"])
                    entry = {"differ_in": differ,
                             "n_grains": int(a["n_grains"]),
                             "admitted": _admitted(a) and _admitted(b)}
                    for q in ("friction", "lambda_V", "lambda_T"):
                        e = "friction_err_blocks" if q == "friction" else f"{q}_err"
                        d = float(b[q] - a[q])
                        comb = float(math.hypot(a[e], b[e]))
                        entry[q] = {"a": float(a[q]), "b": float(b[q]), "difference": d,
                                    "relative": d / float(a[q]),
                                    "sigma": d / comb if comb > 0 else math.nan}
                    pairs[f"{a['run']} vs {b['run']}"] = entry
        out[layer] = pairs
    return out


def write_finite_size(dirs, outdir, *, force: bool = True, base_run: str | None = None,
                      name: str = "gravity_finite_size.csv") -> dict:
    """``gravity_finite_size.csv``: :func:`finite_size_rows` of every run, with
    :func:`finite_size_summary` (against ``base_run``) in the sidecar, and
    ``gravity_finite_size_profiles.csv``: the runs' profiles (with a ``run`` column), from
    which the table's decay lengths are recomputed."""
    rows = [r for d in dirs for r in finite_size_rows(d)]
    if not rows:
        raise InvalidParameterError("dirs must name at least one finished speed-driven run")
    t = pd.DataFrame(rows).sort_values(["layer", "n_grains", "lx", "seed"],
                                       ascending=[False, True, True, True], ignore_index=True)
    Path(outdir).mkdir(parents=True, exist_ok=True)
    _write(Path(outdir), name, t, {"runs": [str(d) for d in dirs]},
           {"summary": finite_size_summary(t, base_run),
            "same_cell": same_cell_differences(t), "overlap_bound": OVERLAP_BOUND,
            "estimators": {"lambda_V": "decay_length of V from its maximum to gap - 1.5 d",
                           "lambda_T": "decay_length of ((dv_par^2 + dv_perp^2)/2)^1/2, same bins",
                           "friction_err_blocks": "ratio of block means, 8 blocks"},
            "units": {"lengths": "d", "U": "(g d)^1/2"}}, force)
    prof = pd.concat([pd.read_csv(Path(d) / PROFILES).assign(run=Path(d).name) for d in dirs],
                     ignore_index=True)
    pname = name.replace(".csv", "_profiles.csv")
    _write(Path(outdir), pname, prof, {"runs": [str(d) for d in dirs]},
           {"units": {"y": "d from the moving wall's grain centres", "V": "(g d)^1/2"}}, force)
    return {name: len(t), pname: len(prof)}


def _cell_key(par: dict) -> tuple:
    annular = par.get("geometry", "planar") == "annular"
    return (float(par["lx"]) if not annular else -float(par["inner_radius"]),
            float(par["fill_height"]), float(par["gap"]),
            float(par.get("gravity", 1.0)), int(par["seed"]))


def split_gravity_runs(dirs) -> dict:
    """Sort finished gravity runs into the studies their tables come from.

    ``stick_slip``: the spring-driven runs.  Of the speed-driven runs, ``flow_curve``: those
    of the most common cell (size, gap, gravity and seed: the base cell the flow curve is
    measured in); ``cells``: the annular runs and the planar runs of another gap than the
    base cell's (the issue's large cells, :mod:`granshear.dem.gravity_cells`);
    ``finite_size``: every other speed-driven run at a wall speed run in more than one
    cell (the base run at that speed included).
    """
    dirs = [Path(d) for d in dirs]
    par = {d: _sidecar(d)["parameters"] for d in dirs}
    spring = [d for d in dirs if par[d].get("drive") == "spring"]
    speed = [d for d in dirs if par[d].get("drive") != "spring"]
    out = {"flow_curve": [], "stick_slip": spring, "finite_size": [], "cells": []}
    if speed:
        keys = [_cell_key(par[d]) for d in speed]
        base = max(set(keys), key=lambda k: (keys.count(k), -abs(k[0]) * k[1]))
        out["flow_curve"] = [d for d, k in zip(speed, keys) if k == base]
        out["cells"] = [d for d, k in zip(speed, keys) if k != base and (
            par[d].get("geometry", "planar") == "annular" or k[2] != base[2])]
        speed = [d for d in speed if d not in out["cells"]]
        keys = [_cell_key(par[d]) for d in speed]
        cells: dict[float, set] = {}
        for d, k in zip(speed, keys):
            cells.setdefault(round(float(par[d]["speed"]), 9), set()).add(k)
        out["finite_size"] = [d for d in speed
                              if len(cells[round(float(par[d]["speed"]), 9)]) > 1]
    return out
