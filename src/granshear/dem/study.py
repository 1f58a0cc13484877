r"""Validation studies: series of DEM runs reduced against the continuum model.

``flow_curve_study``    constant pressure, a sweep of ``U``: friction ``sigma/P`` and
                        the model's (finite cell with identical Kapitza walls and
                        semi-infinite cell, default closure at the run's ``e``).
``bagnold_study``       constant volume, a sweep of ``U``: ``sigma, P ~ U^a``; Bagnold
                        (and the model, docs/model.md Sec. 9) say ``a = 2``.
``restitution_study``   constant pressure, a sweep of ``e``: the decay length
                        ``delta`` of the fluctuations, fitted where
                        :math:`s'' = s/\delta^2`` (no shear heating), against
                        ``delta \propto (1 - e^2)^{-1/2}`` of Eq. (delta) (Enskog loss
                        ``\propto 1 - e^2``; the ``1 + e`` of ``rho0`` cancels against
                        the dropped ``rho_c/rho0``, see ``Closure.at_restitution``).
``constitutive_study``  pooled bulk bins of finished runs: equation of state
                        ``1 - phi/phi_c`` against ``x = rho0 T/P`` and the reduced
                        viscosity ``eta/(m^{1/2} T^{1/2}/d^2)`` against ``1 - phi/phi_c``,
                        with the exponent ``beta`` near RCP.

Every study writes one CSV per table with a JSON sidecar; runs live in
sub-folders and are reused with ``resume=True``.  Nothing here tunes a parameter
toward the model: the model is evaluated with its default closure (and, where
stated, with coefficients *measured* in the same runs).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InvalidParameterError, NoFlowError
from ..io import atomic_output, write_sidecar
from .config import CellConfig
from .run import load_run, run_cell

__all__ = ["flow_curve_study", "bagnold_study", "restitution_study", "constitutive_study",
           "fit_power_law", "fit_decay_length", "shear_rate"]

log = logging.getLogger(__name__)


def _write_table(path: Path, table: pd.DataFrame, *, command: str, parameters: dict,
                 diagnostics: dict, force: bool):
    with atomic_output(path, force=force, name=path.name) as fh:
        table.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(path, command=command, parameters=parameters, diagnostics=diagnostics,
                  force=force)


def _runs(base: CellConfig, field: str, values, outdir, *, label, engine, resume, force,
          bin_width, n_blocks, progress, timeout, **extra):
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for v in values:
        cfg = base.with_(**{field: float(v)}, **extra)
        sub = out / f"{label}_{v:g}"
        if resume and (sub / "profiles.csv").exists():
            results.append((v, load_run(sub)))
            continue
        if progress:
            progress(f"== {label} = {v:g} -> {sub}")
        run_cell(cfg, sub, engine=engine, force=force, resume=resume, bin_width=bin_width,
                 n_blocks=n_blocks, progress=progress, timeout=timeout)
        results.append((v, load_run(sub)))
    return results


def fit_power_law(x, y, yerr=None):
    """Weighted least-squares ``ln y = ln A + a ln x``; returns (a, a_err, A).

    ``a_err`` is from the scatter about the line when ``yerr`` is None, else from
    ``yerr`` inflated by ``chi^2/dof`` when that exceeds 1.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return math.nan, math.nan, math.nan
    lx, ly = np.log(x[ok]), np.log(y[ok])
    if yerr is not None:
        w = (np.asarray(yerr, float)[ok] / y[ok]) ** -2
        w = np.where(np.isfinite(w), w, 0.0)
    else:
        w = np.ones_like(lx)
    A = np.column_stack([np.ones_like(lx), lx])
    W = np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(A * W, ly * W[:, 0], rcond=None)
    res = ly - A @ coef
    dof = max(1, len(lx) - 2)
    chi2 = (w * res**2).sum() / dof
    # without errors the scatter is the error; with errors, never claim better than them
    scale = chi2 if yerr is None else max(1.0, chi2)
    cov = np.linalg.pinv((A * W).T @ (A * W)) * scale
    return float(coef[1]), float(math.sqrt(cov[1, 1])), float(math.exp(coef[0]))


def shear_rate(y, V):
    """``-dV/dy`` by centred differences (one-sided at the ends)."""
    return -np.gradient(np.asarray(V, float), np.asarray(y, float))


def fit_decay_length(y, s, s_err=None):
    r"""Fit ``s(y) = A e^{-y/delta} + B e^{y/delta}`` (solutions of ``s'' = s/delta^2``).

    Returns ``(delta, delta_err)`` from a scan of ``delta`` with linear ``A, B``.
    """
    y, s = np.asarray(y, float), np.asarray(s, float)
    w = np.ones_like(s) if s_err is None else 1.0 / np.asarray(s_err, float) ** 2
    ok = np.isfinite(s) & np.isfinite(w) & (s > 0)
    y, s, w = y[ok], s[ok], w[ok]
    if len(y) < 4:
        return math.nan, math.nan
    deltas = np.geomspace(0.3, 200.0, 800)
    chi = np.empty_like(deltas)
    for i, dl in enumerate(deltas):
        M = np.column_stack([np.exp(-(y - y[0]) / dl), np.exp((y - y[-1]) / dl)])
        Wm = np.sqrt(w)[:, None]
        coef, *_ = np.linalg.lstsq(M * Wm, s * Wm[:, 0], rcond=None)
        chi[i] = (w * (s - M @ coef) ** 2).sum()
    i = int(np.argmin(chi))
    best = deltas[i]
    # delta chi^2 = 1 after rescaling chi^2 to dof (honest with underestimated errors)
    scale = max(1.0, chi[i] / max(1, len(y) - 3))
    inside = deltas[chi <= chi[i] + scale]
    return float(best), float(0.5 * (inside.max() - inside.min()))


# ----------------------------------------------------------------- flow curve
def _model_friction(cfg: CellConfig, U: float, gap: float) -> tuple[float, float, str]:
    from ..model import Closure, Wall, flow_curve, solve_cell

    try:
        closure = Closure(restitution=cfg.restitution, phi_c=cfg.phi_c)
    except NoFlowError as exc:
        return math.nan, math.nan, str(exc)
    semi = float(np.ravel(flow_curve(closure, U).friction)[0]) if U > 0 else math.nan
    res = solve_cell(closure, U, gap, walls=(Wall.kapitza(), Wall.kapitza()))
    return (res.friction if res.success else math.nan), semi, res.message


def flow_curve_study(base: CellConfig, speeds, outdir, *, engine=None, resume=False,
                     force=False, bin_width=1.0, n_blocks=8, progress=None, timeout=None):
    """Constant-pressure runs at ``speeds`` (units ``(P/(m rho0))**0.5``) and the model."""
    if base.mode != "pressure":
        raise InvalidParameterError("flow_curve_study needs mode='pressure'")
    runs = _runs(base, "speed", speeds, outdir, label="U", engine=engine, resume=resume,
                 force=force, bin_width=bin_width, n_blocks=n_blocks, progress=progress,
                 timeout=timeout)
    rows = []
    for U, r in runs:
        st, prof = r["stresses"], r["profiles"]
        model_cell, model_semi, msg = _model_friction(r["config"], U, st["gap"])
        rows.append({"U": U, "friction": st["friction"], "friction_err": st["friction_err"],
                     "sigma": st["sigma"], "p": st["p"], "gap": st["gap"],
                     "slip_bottom": 1 - prof["V"].iloc[0] / U if U > 0 else math.nan,
                     "x_wall": prof["x"].iloc[1], "phi_mid": float(prof["phi"].iloc[
                         len(prof) // 2]),
                     "steady": bool(r["sidecar"]["diagnostics"]["steady"]),
                     "model_cell_friction": model_cell, "model_semi_friction": model_semi})
    table = pd.DataFrame(rows)
    a, a_err, _ = fit_power_law(table["U"], table["friction"], table["friction_err"])
    diag = {"friction_exponent": a, "friction_exponent_err": a_err,
            "model": "Closure(restitution=e, phi_c) defaults; finite cell: solve_cell with "
                     "identical Kapitza walls at the measured gap; semi-infinite: flow_curve"}
    _write_table(Path(outdir) / "flow_curve.csv", table, command="granshear dem study flow-curve",
                 parameters=base.as_dict(), diagnostics=diag, force=True)
    return table


def bagnold_study(base: CellConfig, speeds, outdir, *, engine=None, resume=False, force=False,
                  bin_width=1.0, n_blocks=8, progress=None, timeout=None):
    """Constant-volume runs at ``speeds``; power laws of ``sigma`` and ``P`` in ``U``."""
    if base.mode != "volume":
        raise InvalidParameterError("bagnold_study needs mode='volume' and a gap")
    runs = _runs(base, "speed", speeds, outdir, label="U", engine=engine, resume=resume,
                 force=force, bin_width=bin_width, n_blocks=n_blocks, progress=progress,
                 timeout=timeout)
    rows = [{"U": U, "sigma": r["stresses"]["sigma"], "sigma_err": r["stresses"]["sigma_err"],
             "p": r["stresses"]["p"], "p_err": r["stresses"]["p_err"],
             "friction": r["stresses"]["friction"], "gap": r["stresses"]["gap"],
             "steady": bool(r["sidecar"]["diagnostics"]["steady"])} for U, r in runs]
    table = pd.DataFrame(rows)
    fits = {}
    for q in ("sigma", "p"):
        a, ae, A = fit_power_law(table["U"], table[q], table[f"{q}_err"])
        fits[q] = {"exponent": a, "exponent_err": ae, "prefactor": A}
    table["sigma_over_U2"] = table["sigma"] / table["U"] ** 2
    table["p_over_U2"] = table["p"] / table["U"] ** 2
    _write_table(Path(outdir) / "bagnold.csv", table, command="granshear dem study bagnold",
                 parameters=base.as_dict(), diagnostics={"fits": fits}, force=True)
    return table


def restitution_study(base: CellConfig, restitutions, outdir, *, engine=None, resume=False,
                      force=False, bin_width=1.0, n_blocks=8, progress=None, timeout=None,
                      fit_from: float = 0.5):
    """Constant-pressure runs at several ``e``; ``delta`` fitted on the quiet part.

    The fit uses the bins beyond the point where ``V`` has dropped below
    ``fit_from * U`` (away from the sheared band, where the model reduces to
    ``s'' = s/delta^2``), leaving out the bin at the far wall.
    """
    runs = _runs(base, "restitution", restitutions, outdir, label="e", engine=engine,
                 resume=resume, force=force, bin_width=bin_width, n_blocks=n_blocks,
                 progress=progress, timeout=timeout)
    rows = []
    for e, r in runs:
        prof = r["profiles"]
        U = r["config"].speed
        s = np.sqrt(prof["x"].to_numpy())
        s_err = 0.5 * prof["x_err"].to_numpy() / np.maximum(s, 1e-12)
        start = int(np.argmax(prof["V"].to_numpy() < fit_from * U))
        sl = slice(max(start, 1), len(prof) - 1)
        dl, dl_err = fit_decay_length(prof["y"].to_numpy()[sl], s[sl], s_err[sl])
        rows.append({"e": e, "delta": dl, "delta_err": dl_err,
                     "delta_scaled": dl * math.sqrt(1 - e * e),
                     "friction": r["stresses"]["friction"], "gap": r["stresses"]["gap"],
                     "fit_from_y": float(prof["y"].iloc[sl.start]),
                     "steady": bool(r["sidecar"]["diagnostics"]["steady"])})
    table = pd.DataFrame(rows)
    _write_table(Path(outdir) / "restitution.csv", table,
                 command="granshear dem study restitution", parameters=base.as_dict(),
                 diagnostics={"model": "delta ~ (1-e^2)^(-1/2): delta_scaled = "
                                       "delta (1-e^2)^(1/2) constant"},
                 force=True)
    return table


# --------------------------------------------------------------- constitutive
def _crossover_fit(x, eta_bar):
    """Least squares in ``ln eta_bar`` of the closure's ``eta0/x + eta1/x**beta``."""
    from scipy.optimize import least_squares

    lx, le = np.log(x), np.log(eta_bar)

    def res(p):
        e0, e1, b = np.exp(p[0]), np.exp(p[1]), 1.0 + np.exp(p[2])
        return np.log(e0 / x + e1 / x**b) - le

    best = None
    for b0 in (1.2, 1.75, 2.5):
        r = least_squares(res, [0.0, np.log(0.1), np.log(b0 - 1.0)])
        if best is None or r.cost < best.cost:
            best = r
    e0, e1, b = np.exp(best.x[0]), np.exp(best.x[1]), 1.0 + np.exp(best.x[2])
    try:
        J = best.jac
        cov = np.linalg.inv(J.T @ J) * (2 * best.cost / max(1, len(lx) - 3))
        b_err = float(np.exp(best.x[2]) * math.sqrt(cov[2, 2]))
    except np.linalg.LinAlgError:
        b_err = math.nan
    return {"eta0": float(e0), "eta1": float(e1), "beta": float(b), "beta_err": b_err,
            "rms_log_residual": float(np.sqrt(2 * best.cost / len(lx))), "points": len(lx)}


def constitutive_study(run_dirs, outdir, *, wall_margin: float = 1.5, force: bool = False,
                       x_max_beta: float = 0.02):
    """Equation of state and viscosity from the bulk bins of finished runs.

    Returns ``{"table": DataFrame, "fits": dict}`` and writes
    ``outdir/constitutive.csv`` (one row per bin) with a sidecar of the fits:

    * EOS2 predicts ``1 - phi/phi_c = x``; fitted ``phi = phi_c (1 - a x)`` gives
      ``phi_c`` and ``a`` (model: 1);
    * the loss coefficient from the energy balance of each run,
      ``eps0 = sigma U / (P int T^{1/2} dy)`` (the model's ``eps T = eps0 P T^{1/2}``
      integrated over the gap must absorb the wall's power; constant if the law holds);
    * reduced viscosity ``eta_bar = sigma/(gamma T^{1/2})`` (``m = d = 1``), against
      ``xi = 1 - phi/phi_c`` with the fitted ``phi_c`` and against ``x``;
      ``beta`` = minus the slope of ``ln eta_bar`` on the bins with ``x < x_max_beta``
      (model: Enskog 1, paper 1.75, mode coupling 2.58).
    """
    rows, run_rows = [], []
    for d in run_dirs:
        r = load_run(d)
        prof, st, cfg = r["profiles"], r["stresses"], r["config"]
        if cfg.body_force:
            continue
        y = prof["y"].to_numpy()
        gap = st["gap"]
        gamma_c = shear_rate(y, prof["V"].to_numpy())  # units c/d
        T_lj = prof["T"].to_numpy() / cfg.rho0d3
        gamma_lj = gamma_c * cfg.speed_unit
        with np.errstate(divide="ignore", invalid="ignore"):
            eta = st["sigma"] / gamma_lj
            eta_bar = eta / np.sqrt(T_lj)
        keep = (y > wall_margin) & (y < gap - wall_margin)
        if keep.sum() >= 2:
            g_fit = -np.polyfit(y[keep], prof["V"].to_numpy()[keep], 1)[0]
            T_mean = float(np.mean(T_lj[keep]))
            # energy balance: wall power sigma U = int eps T dy = eps0 P int T^1/2 dy
            w = np.diff(prof["y"].to_numpy()).mean() if len(prof) > 1 else 1.0
            root_T = float(np.nansum(np.sqrt(np.clip(T_lj, 0, None))) * w)
            eps0 = (st["sigma_bottom"] * cfg.speed * cfg.speed_unit / (st["p"] * root_T)
                    if cfg.geometry == "planar" else math.nan)
            run_rows.append({"run": str(d), "U": cfg.speed, "e": cfg.restitution,
                             "eps0_energy": eps0,
                             "phi": float(prof["phi"][keep].mean()),
                             "x": float(prof["x"][keep].mean()),
                             "gamma": float(g_fit),
                             "eta_bar": st["sigma"] / (g_fit * cfg.speed_unit)
                             / math.sqrt(T_mean)})
        for i in np.flatnonzero(keep):
            rows.append({"run": str(d), "U": cfg.speed, "e": cfg.restitution, "y": y[i],
                         "phi": prof["phi"].iloc[i], "phi_err": prof["phi_err"].iloc[i],
                         "x": prof["x"].iloc[i], "x_err": prof["x_err"].iloc[i],
                         "gamma": gamma_c[i], "eta_bar": eta_bar[i]})
    table = pd.DataFrame(rows)
    fits: dict = {}
    if len(table) >= 3:
        x, phi = table["x"].to_numpy(), table["phi"].to_numpy()
        ok = np.isfinite(x) & np.isfinite(phi)
        A = np.column_stack([np.ones(ok.sum()), x[ok]])
        (c0, c1), *_ = np.linalg.lstsq(A, phi[ok], rcond=None)
        res = phi[ok] - A @ np.array([c0, c1])
        cov = np.linalg.inv(A.T @ A) * (res @ res) / max(1, ok.sum() - 2)
        phi_c, a = c0, -c1 / c0
        a_err = abs(a) * math.hypot(math.sqrt(cov[1, 1]) / abs(c1), math.sqrt(cov[0, 0]) / c0)
        fits["eos"] = {"phi_c": phi_c, "phi_c_err": math.sqrt(cov[0, 0]), "slope_a": a,
                       "slope_a_err": a_err, "model_slope": 1.0, "bins": int(ok.sum()),
                       "x_range": [float(np.nanmin(x)), float(np.nanmax(x))]}
        table["xi"] = 1 - table["phi"] / phi_c
        good = (table["gamma"] > 0) & np.isfinite(table["eta_bar"]) & (table["eta_bar"] > 0)
        for name, col in (("xi", "xi"), ("x", "x")):
            sel = good & (table[col] > 0)
            b_all = fit_power_law(table.loc[sel, col], table.loc[sel, "eta_bar"])
            near = sel & (table["x"] < x_max_beta)
            b_near = fit_power_law(table.loc[near, col], table.loc[near, "eta_bar"])
            fits[f"viscosity_vs_{name}"] = {
                "beta_all": -b_all[0], "beta_all_err": b_all[1], "bins_all": int(sel.sum()),
                f"beta_near_rcp(x<{x_max_beta:g})": -b_near[0],
                "beta_near_rcp_err": b_near[1], "bins_near": int(near.sum()),
                "compare": {"enskog": 1.0, "paper": 1.75, "mode_coupling": 2.58}}
    runs = pd.DataFrame(run_rows)
    if len(runs) >= 2:
        A = np.column_stack([np.ones(len(runs)), runs["x"]])
        (c0, c1), *_ = np.linalg.lstsq(A, runs["phi"], rcond=None)
        runs["xi"] = 1 - runs["phi"] / c0
        fits["eos_run_means"] = {"phi_c": float(c0), "slope_a": float(-c1 / c0),
                                 "runs": len(runs)}
        for col in ("x", "xi"):
            b = fit_power_law(runs[col], runs["eta_bar"])
            fits[f"viscosity_run_means_vs_{col}"] = {"beta": -b[0], "beta_err": b[1],
                                                     "eta1": b[2], "runs": len(runs)}
        if runs["eps0_energy"].notna().sum() >= 2:
            b = fit_power_law(runs["U"], runs["eps0_energy"])
            fits["eps0_energy_vs_U"] = {"exponent": b[0], "exponent_err": b[1],
                                        "model_exponent": 0.0}
        srt = runs.sort_values("x")
        lx, le = np.log(srt["x"].to_numpy()), np.log(srt["eta_bar"].to_numpy())
        fits["viscosity_local_slopes_vs_x"] = {
            "x_mid": np.exp(0.5 * (lx[1:] + lx[:-1])).tolist(),
            "beta_local": (-np.diff(le) / np.diff(lx)).tolist()}
        if len(runs) >= 4:
            fits["viscosity_crossover_fit"] = _crossover_fit(srt["x"].to_numpy(),
                                                             srt["eta_bar"].to_numpy())
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    if len(runs):
        _write_table(out / "constitutive_runs.csv", runs,
                     command="granshear dem study constitutive", parameters={
                         "runs": [str(d) for d in run_dirs], "wall_margin": wall_margin},
                     diagnostics={"note": "bulk means per run; gamma from a straight line "
                                  "through V(y), eta_bar = sigma/(gamma T^1/2)"}, force=force)
    _write_table(out / "constitutive.csv", table, command="granshear dem study constitutive",
                 parameters={"runs": [str(d) for d in run_dirs], "wall_margin": wall_margin,
                             "x_max_beta": x_max_beta},
                 diagnostics={"fits": fits}, force=force)
    log.info("constitutive fits: %s", json.dumps(fits, default=str))
    return {"table": table, "runs": runs, "fits": fits}
