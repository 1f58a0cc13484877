"""The particle-simulation section of ``granshear report``: DEM against the model.

:func:`load_validation` reads the reduced tables of ``docs/validation`` (or any
folder written by :mod:`granshear.dem.validation`); :func:`validation_figures` draws
them beside the model and :func:`validation_html` writes the section's summary.
Nothing here runs LAMMPS: the section is built from the committed tables.

Figures (name -> caption in :data:`VALIDATION_FIGURES`):

``dem_flow_curve``
    friction ``sigma/P`` against ``U`` at constant pressure: DEM, the model's finite
    cell and semi-infinite cell with the default closure;
``dem_viscosity``
    ``eta/(m^1/2 T^1/2/d^2)`` against ``x = rho0 T/P`` from the bulk of each run, with
    the Enskog (``beta = 1``), paper (1.75) and mode-coupling (2.58) slopes;
``dem_body_force``, ``dem_annular``
    ``V/U`` and ``x`` across the gap, DEM against the model solved in the same
    configuration (both wall choices), from ``model_*.csv``;
``dem_gravity_flow_curve``, ``dem_gravity_stick_slip``
    the frictional grains under gravity (issue 11): the wall friction against speed, and
    the spring-driven runs' regimes over drive speed x effective gravity beside
    ``granshear.dynamics``' prediction (``gravity_*.csv``).
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError
from ..plot import _figure
from ..plot import fmt as _fmt
from ..io import read_sidecar

__all__ = ["VALIDATION_FIGURES", "load_validation", "validation_figures", "validation_html"]

VALIDATION_FIGURES = {
    "dem_flow_curve": "LAMMPS (inelastic frictionless spheres, e = 0.9, constant pressure) "
                      "against the model with its default closure: friction sigma/P against "
                      "the wall speed U in (P/(m rho0))^0.5. The DEM's friction rises with "
                      "U; the model's falls (velocity weakening). The dotted line takes "
                      "the viscosity "
                      "measured in the same runs, the other coefficients at their defaults.",
    "dem_viscosity": "Viscosity eta/(m^0.5 T^0.5/d^2) measured in the bulk of each DEM run "
                     "against x = rho0 T/P, with power laws x^-beta for Enskog (1), the "
                     "paper (1.75) and mode coupling (2.58) through the middle point.",
    "dem_body_force": "Body force toward the wall at rest (pressure varying across the "
                      "gap): V/U and x = rho0 T/P(y) of the DEM against the model solved "
                      "in the same configuration, identical Kapitza walls and the paper's "
                      "walls.",
    "dem_restitution": "Decay length delta of (rho0 T/P)^0.5 against 1 - e^2 with a body "
                       "force (where the flow localises): DEM against the model solved in "
                       "the same configuration with the Enskog loss, delta ~ (1-e^2)^-1/2.",
    "dem_annular": "Annular cell (inner cylinder rotating): V/U and x of the DEM against "
                   "the model with curvature at the inner wall's pressure (paper's walls; "
                   "identical walls have no steady state in this gap).",
    "dem_gravity_flow_curve": "Frictional grains under gravity (mu_p = 0.2, e = 0.9, free "
                              "surface; issue 11): wall friction F_shear/F_normal against the "
                              "wall speed in (P_mid/rho_s)^0.5, P_mid the lithostatic pressure "
                              "at mid height, beside mu(I) (glass-bead constants), the "
                              "nonlocal fluidity theory and the model (default closure).",
    "dem_gravity_stick_slip": "Spring-driven wall in the frictional cell (issue 11): drive "
                              "speed V against effective gravity g_eff (the air flow), each "
                              "run classified from the wall's velocity (filled: stick-slip, "
                              "half: oscillating, open: steady); the colour behind each is "
                              "granshear.dynamics' prediction with the friction fitted to the "
                              "same grains' flow curve (red stick-slip, yellow oscillating, "
                              "green steady).",
}
"""Figure name -> caption, in report order."""

_WALLS = (("symmetric", "C0", "identical walls"), ("paper", "C1", "paper's walls"))
"""Model wall choices of :data:`granshear.dem.validation.WALL_CHOICES`: colour, label."""

_TABLES = {"flow_curve": "flow_curve.csv", "constitutive_runs": "constitutive_runs.csv",
           "body_force": "model_body_force.csv", "annular": "model_annular.csv",
           "restitution": "model_restitution_body_force.csv",
           "gravity_flow_curve": "gravity_flow_curve.csv",
           "gravity_stick_slip": "gravity_stick_slip.csv",
           "gravity_finite_size": "gravity_finite_size.csv",
           "gravity_cells": "gravity_cells.csv"}


def load_validation(folder) -> dict:
    """Read the reduced validation tables of ``folder``.

    Returns a dict with the tables present (``flow_curve``, ``constitutive_runs``,
    ``body_force``, ``annular``; each a DataFrame) and ``sidecars`` (their JSON
    diagnostics).  Raises :class:`~granshear.errors.InputDataError` if ``folder`` is
    not a folder or holds none of them.
    """
    path = Path(folder)
    if not path.is_dir():
        msg = (f"validation: {str(path)!r} is not a folder (give the folder of reduced "
               "tables, e.g. docs/validation)")
        raise InputDataError(msg)
    out: dict = {"sidecars": {}, "folder": str(path)}
    for key, name in _TABLES.items():
        f = path / name
        if not f.exists():
            continue
        try:
            out[key] = pd.read_csv(f)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            msg = f"validation: {str(f)!r} is not a readable CSV table: {exc}"
            raise InputDataError(msg) from None
        side = read_sidecar(f)
        if side is not None:
            out["sidecars"][key] = side.get("diagnostics", {})
    if not any(key in out for key in _TABLES):
        msg = (f"validation: {str(path)!r} holds none of {sorted(_TABLES.values())} "
               "(write them with python -m granshear.dem.validation)")
        raise InputDataError(msg)
    return out


def _flow_curve_figure(t):
    fig = _figure()
    ax = fig.add_subplot()
    _dem_friction_points(ax, t, t["U"], t["friction_err"])
    ax.plot(t["U"], t["model_cell_friction"], "-", c="C0",
            label="model, cell of the measured gap")
    ax.plot(t["U"], t["model_semi_friction"], "--", c="C1", label="model, semi-infinite")
    if "model_measured_viscosity_friction" in t:
        ax.plot(t["U"], t["model_measured_viscosity_friction"], ":", c="C2",
                label="model, measured viscosity")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$U\,/\,(P/m\rho_0)^{1/2}$")
    ax.set_ylabel(r"$\sigma/P$")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=2)
    ax.set_title("flow curve at constant pressure: DEM vs model", fontsize=9)
    return fig


def _dem_friction_points(ax, t, x, err):
    """The runs' wall friction against ``x``: filled circles where steady, open squares
    where not (``t["steady"]`` as written in the tables, bool or text)."""
    steady = t["steady"].astype(str).str.lower() == "true"
    for mask, mk, lab in ((steady, "o", "DEM (steady)"), (~steady, "s", "DEM (not steady)")):
        if mask.any():
            ax.errorbar(x[mask], t["friction"][mask], yerr=err[mask], fmt=mk, c="k",
                        mfc="none" if mk == "s" else "k", ms=5, label=lab)


def _gravity_flow_curve_figure(t):
    fig = _figure()
    ax = fig.add_subplot()
    err = t["friction_err_blocks"] if "friction_err_blocks" in t else t["friction_err"]
    _dem_friction_points(ax, t, t["U_theory"], err)
    for col, style, c, lab in (("mu_i_friction", "-", "C0", "mu(I), P_mid"),
                               ("mu_i_depth_friction", "--", "C0", "mu(I), depth-averaged"),
                               ("ngf_friction", "-.", "C2", "nonlocal fluidity"),
                               ("model_friction", ":", "C1", "model, semi-infinite")):
        if col in t:
            ax.plot(t["U_theory"], t[col], style, c=c, label=lab)
    ax.set_xscale("log")
    ax.set_xlabel(r"$U\,/\,(P_{mid}/\rho_s)^{1/2}$")
    ax.set_ylabel(r"$F_{shear}/F_{normal}$")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=2)
    ax.set_title("frictional grains under gravity: flow curve", fontsize=9)
    return fig


_REGIME_COLOURS = {"stick-slip": "#f4a0a0", "oscillating": "#f6e08a", "steady": "#a8dca8"}
_REGIME_FILL = {"stick-slip": "full", "oscillating": "left", "steady": "none"}


def _gravity_stick_slip_figure(t):
    from matplotlib.patches import Rectangle

    fig = _figure()
    ax = fig.add_subplot()
    V = np.sort(t["drive_speed"].unique())
    G = np.sort(t["gravity"].unique())
    for _, r in t.iterrows():
        i, j = int(np.searchsorted(V, r["drive_speed"])), int(np.searchsorted(G, r["gravity"]))
        ax.add_patch(Rectangle(
            (i - 0.5, j - 0.5), 1, 1, color=_REGIME_COLOURS.get(r["predicted_regime"], "0.9")))
        fill = _REGIME_FILL.get(r["regime"], "none")
        ax.plot(i, j, "o", ms=12, c="k", fillstyle=fill, mfc="k" if fill != "none" else "w")
    ax.set_xlim(-0.5, len(V) - 0.5)
    ax.set_ylim(-0.5, len(G) - 0.5)
    ax.set_xticks(range(len(V)), [f"{v:g}" for v in V])
    ax.set_yticks(range(len(G)), [f"{g:g}" for g in G])
    ax.set_xlabel(r"drive speed $V$ / $(g d)^{1/2}$")
    ax.set_ylabel(r"$g_{eff}/g$")
    n = int(t["n_grains"].iloc[0])
    ax.set_title(f"stick-slip in particles ({n} grains) vs dynamics' prediction", fontsize=9)
    return fig


def _viscosity_figure(t):
    fig = _figure()
    ax = fig.add_subplot()
    x, eta = t["x"].to_numpy(float), t["eta_bar"].to_numpy(float)
    ok = (x > 0) & (eta > 0)
    ax.loglog(x[ok], eta[ok], "ko", label="DEM, bulk of each run")
    if ok.sum() >= 1:
        lx = np.geomspace(x[ok].min(), x[ok].max(), 20)
        xm = math.exp(np.log(x[ok]).mean())
        em = math.exp(np.log(eta[ok]).mean())
        for beta, style, name in ((1.0, "--", "Enskog"), (1.75, "-", "paper"),
                                  (2.58, ":", "mode coupling")):
            ax.loglog(lx, em * (lx / xm) ** -beta, style, label=rf"{name}, $\beta$ = {beta:g}")
    ax.set_xlabel(r"$x = \rho_0 T/P$")
    ax.set_ylabel(r"$\eta\,/\,(m^{1/2}T^{1/2}/d^2)$")
    ax.legend(fontsize=7.5)
    ax.set_title("viscosity toward random close packing", fontsize=9)
    return fig


def _profiles_figure(t, title):
    fig = _figure(8.0, 3.6)
    a1, a2 = fig.subplots(1, 2)
    fig.subplots_adjust(wspace=0.35)
    y = t["y"]
    a1.errorbar(y, t["dem_v_over_u"], yerr=t["dem_v_over_u_err"], fmt="ko", ms=4, label="DEM")
    a2.errorbar(y, t["dem_x"], yerr=t["dem_x_err"], fmt="ko", ms=4, label="DEM")
    for choice, c, name in _WALLS:
        col = f"model_{choice}_v_over_u"
        if col in t and t[col].notna().any():
            a1.plot(y, t[col], "-", c=c, label=f"model, {name}")
            xs = t[f"model_{choice}_x"].where(t[f"model_{choice}_x"] > 0)
            a2.plot(y, xs, "-", c=c, label=f"model, {name}")
    a1.set_xlabel(r"$y/d$")
    a1.set_ylabel(r"$V/U$")
    a1.set_yscale("log")
    a2.set_xlabel(r"$y/d$")
    a2.set_ylabel(r"$x = \rho_0 T/P$")
    a2.set_yscale("log")
    a1.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    return fig


def _restitution_figure(t):
    fig = _figure()
    ax = fig.add_subplot()
    q = t["one_minus_e2"]
    ax.errorbar(q, t["dem_delta"], yerr=t["dem_delta_err"], fmt="ko", ms=5, label="DEM")
    ax.plot(q, t["closure_delta"], "-", c="k", lw=0.8, label=r"closure $\delta$")
    for choice, c, name in reversed(_WALLS):
        ax.plot(q, t[f"model_{choice}_delta"], "s--", c=c, ms=4, label=f"model, {name}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$1 - e^2$")
    ax.set_ylabel(r"$\delta\,/\,d$")
    ax.legend(fontsize=7.5, loc="lower left")
    es = ", ".join(f"{e:g}" for e in sorted(t["e"], reverse=True))
    ax.set_title(f"decay length against restitution (body force); e = {es}", fontsize=9)
    return fig


def validation_figures(data: dict) -> tuple[dict, dict]:
    """Figures for the tables in ``data`` (:func:`load_validation`).

    Returns ``(figures, skipped)``: name -> matplotlib Figure, and name -> why a figure
    was not drawn (its table is missing).
    """
    figs, skipped = {}, {}
    makers = {"dem_flow_curve": ("flow_curve", _flow_curve_figure),
              "dem_viscosity": ("constitutive_runs", _viscosity_figure),
              "dem_body_force": ("body_force", lambda t: _profiles_figure(
                  t, "body force toward the wall at rest: DEM vs model")),
              "dem_restitution": ("restitution", _restitution_figure),
              "dem_annular": ("annular", lambda t: _profiles_figure(
                  t, "annular cell: DEM vs model with curvature")),
              "dem_gravity_flow_curve": ("gravity_flow_curve", _gravity_flow_curve_figure),
              "dem_gravity_stick_slip": ("gravity_stick_slip", _gravity_stick_slip_figure)}
    for name, (key, make) in makers.items():
        if key in data:
            figs[name] = make(data[key])
        else:
            skipped[name] = f"{_TABLES[key]} not in {data['folder']}"
    return figs, skipped


def _f(v, spec=".3g"):
    return _fmt(v, spec)


def _short_folder(folder) -> str:
    """The folder as the reader can place it: relative to the working directory when
    inside it, else ``<parent name>/<name>`` (never a machine's absolute path)."""
    p = Path(folder)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(Path(p.parent.name) / p.name)


def validation_html(data: dict) -> str:
    """The section's text: a table of DEM against model numbers (HTML fragment)."""
    e = html.escape
    rows = []
    fc = data.get("flow_curve")
    if fc is not None and len(fc):
        lo, hi = fc.iloc[int(np.argmin(fc["U"]))], fc.iloc[int(np.argmax(fc["U"]))]
        rows.append(("flow curve, sigma/P at U = " + _f(lo["U"]) + " and " + _f(hi["U"]),
                     f"{_f(lo['friction'])}, {_f(hi['friction'])}",
                     f"{_f(lo['model_cell_friction'])}, {_f(hi['model_cell_friction'])} (cell)"))
    fits = data["sidecars"].get("constitutive_runs", {}).get("fits", {})
    vis = fits.get("viscosity_run_means_vs_x") or {}
    if "beta" in vis:
        rows.append(("viscosity exponent beta (eta ~ x^-beta, run means)",
                     f"{_f(vis['beta'])} ± {_f(vis.get('beta_err'), '.2g')}",
                     "1 (Enskog), 1.75 (paper), 2.58 (mode coupling)"))
    eos = fits.get("eos") or {}
    if "phi_c" in eos:
        rows.append(("equation of state phi = phi_c (1 - a x): phi_c, a",
                     (f"{_f(eos['phi_c'], '.4g')} ± {_f(eos.get('phi_c_err'), '.1g')}, "
                      f"{_f(eos['slope_a'])} ± {_f(eos.get('slope_a_err'), '.2g')}"),
                     "0.637, 1"))
    loss = fits.get("eps0_energy_vs_U") or {}
    if "exponent" in loss:
        rows.append(("loss coefficient eps0 from the energy balance ~ U^k: k",
                     f"{_f(loss['exponent'])} ± {_f(loss.get('exponent_err'), '.1g')}",
                     "0 (eps0 a constant)"))
    for key, label in (("body_force", "body force"), ("annular", "annular")):
        side = data["sidecars"].get(key)
        if not side:
            continue
        dem = side["dem"]
        models = [(name, side.get(f"model_{choice}", {})) for choice, _, name in _WALLS]
        mods = [f"{name}: " + (_f(m["friction_moving_wall"]) if m.get("success")
                               else "no steady state") for name, m in models]
        rows.append((f"{label}: sigma/P at the moving wall",
                     (f"{_f(dem['friction_moving_wall'])} ± "
                      f"{_f(dem.get('friction_moving_wall_err'), '.2g')}"), "; ".join(mods)))
        mods = [f"{name}: {_f(m['s_delta'])}" for name, m in models if m.get("success")]
        rows.append((f"{label}: decay length of (rho0 T/P)^1/2 (d)",
                     f"{_f(dem['s_delta'])} ± {_f(dem.get('s_delta_err'), '.2g')}",
                     "; ".join(mods)))
    rs_side = data["sidecars"].get("restitution", {}).get("power_law_fits", {})
    if "dem_delta" in rs_side:
        dem, mod = rs_side["dem_delta"], rs_side.get("model_paper_delta", {})
        rows.append(("body force: delta ~ (1 - e^2)^-k, k",
                     f"{_f(dem['k'])} ± {_f(dem['k_err'], '.2g')}",
                     f"{_f(mod.get('k'))} (paper's walls); 0.5 (Enskog loss)"))
    gfc = data.get("gravity_flow_curve")
    if gfc is not None and len(gfc):
        trend = data["sidecars"].get("gravity_flow_curve", {}).get("trend_all") or {}
        lo, hi = gfc.iloc[int(np.argmin(gfc["U"]))], gfc.iloc[int(np.argmax(gfc["U"]))]
        rows.append(("frictional grains under gravity: F_s/F_n at U = " + _f(lo["U"]) + " and "
                     + _f(hi["U"]) + " (g d)^1/2",
                     f"{_f(lo['friction'])}, {_f(hi['friction'])}; {trend.get('verdict', '')}"
                     f" (U^{_f(trend.get('exponent'), '.2g')} ± "
                     f"{_f(trend.get('exponent_err'), '.1g')})",
                     f"mu(I) {_f(lo['mu_i_friction'])}, {_f(hi['mu_i_friction'])}; model "
                     f"{_f(lo['model_friction'])}, {_f(hi['model_friction'])}"))
    gss = data.get("gravity_stick_slip")
    if gss is not None and len(gss):
        n_ss = int((gss["regime"] == "stick-slip").sum())
        n_pred = int((gss["predicted_regime"] == "stick-slip").sum())
        agree = int(((gss["regime"] == "stick-slip") == (gss["predicted_regime"] == "stick-slip")
                     ).sum())
        rows.append((f"frictional grains, spring drive: runs in stick-slip of {len(gss)} "
                     f"(V {_f(gss['drive_speed'].min())}-{_f(gss['drive_speed'].max())}, g_eff "
                     f"{_f(gss['gravity'].min())}-{_f(gss['gravity'].max())})",
                     f"{n_ss}; static threshold " + (
                         f"{_f(gss['release_friction_mean'].mean())} (slip onsets)"
                         if "release_friction_mean" in gss
                         else f"{_f(gss['peak_friction'].mean())} (peak)"),
                     f"dynamics (friction fitted to the flow curve): {n_pred}; "
                     f"agrees in {agree} of {len(gss)}"))
    gfs = data.get("gravity_finite_size")
    if gfs is not None and len(gfs):
        summ = data["sidecars"].get("gravity_finite_size", {}).get("summary", {})
        bulk = summ.get("bulk") or next(iter(summ.values()), {})
        parts = [f"{q} {_f(100 * bulk[q]['finite_size_error_relative'], '.2g')}%"
                 for q in ("friction", "lambda_V", "lambda_T") if q in bulk]
        left_out = sorted({r for q in bulk.values() for r in q.get("excluded", [])})
        rows.append((f"frictional grains: finite-size spread at U = {_f(gfs['U'].iloc[0])} "
                     f"({int(gfs['n_grains'].min())}-{int(gfs['n_grains'].max())} grains, bulk)",
                     ", ".join(parts),
                     "left out (unsteady or overlap over the bound): " + ", ".join(left_out)
                     if left_out else ""))
        pairs = (data["sidecars"].get("gravity_finite_size", {}).get("same_cell") or {}
                 ).get("bulk", {})
        for key, p in pairs.items():  # the packing spread at one size: two seeds, one stiffness
            if p.get("differ_in") != ["seed"] or not p.get("admitted", True):
                continue
            rows.append((f"frictional grains: packing spread at {p['n_grains']} grains "
                         f"(two seeds, bulk; {key})",
                         ", ".join(f"{q} {_f(100 * p[q]['relative'], '+.2g')}% "
                                   f"({_f(p[q]['sigma'], '+.2g')} sigma)"
                                   for q in ("friction", "lambda_V", "lambda_T")), ""))
    gcl = data.get("gravity_cells")
    if gcl is not None and len(gcl):
        cside = data["sidecars"].get("gravity_cells", {})
        paper = cside.get("paper_glass_beads", {})
        for run, t in gcl.groupby("run", sort=False):
            top = t[t["layer"] == "top"]
            if not len(top):
                continue
            top = top.iloc[0]
            cell = (f"annulus R = {_f(top['inner_radius'])} d" if top["geometry"] == "annular"
                    else f"slab lx = {_f(top['lx'])} d")
            base = (cside.get("runs", {}).get(run, {}).get("against_base_cell") or [{}])[0]
            ref = (f"base cell ({base['reference_n_grains']} grains) "
                   f"{_f(base['reference_friction'])}; " if base else "")
            for o in cside.get("runs", {}).get(run, {}).get("against_cells") or []:
                ref += (f"{o['reference']} ({o['reference_n_grains']} grains) "
                        f"{_f(o['reference_friction'])} ({_f(o['sigma'], '+.2g')} sigma); ")
            rows.append((f"frictional grains, {cell}, gap {_f(top['gap'])} d, filled "
                         f"{_f(top['fill_height'])} d ({int(top['n_grains'])} grains, U = "
                         f"{_f(top['U'])}): F_s/F_n; top layer delta (d), alpha",
                         f"{_f(top['friction'])} ± {_f(top['friction_err_blocks'], '.1g')}; "
                         f"{_f(top['delta'])} ± {_f(top['delta_err'], '.1g')}, "
                         f"{_f(top['alpha'])} ± {_f(top['alpha_err'], '.1g')}",
                         f"{ref}paper (glass beads) delta {_f(paper.get('delta'))}, alpha "
                         f"{_f(paper.get('alpha'))}"))
    body = "".join(f"<tr><td>{e(a)}</td><td>{e(b)}</td><td>{e(c)}</td></tr>"
                   for a, b, c in rows)
    return ("<p>Inelastic spheres sheared with LAMMPS (<code>granshear dem</code>), reduced "
            "to the model's quantities; reduced tables read from "
            f"<code>{e(_short_folder(data['folder']))}</code>. docs/validation.md has the "
            "full account; "
            "in short, the model localises the flow qualitatively but misses the flow "
            "curve's trend, the temperature scale and the wall friction.</p>"
            "<table><tr><th>quantity</th><th>DEM</th><th>model (default closure)</th></tr>"
            f"{body}</table>")


def default_validation_folder() -> Path | None:
    """``docs/validation`` of the source tree granshear runs from, if it is there
    (an editable install from a clone); ``None`` otherwise."""
    root = Path(__file__).resolve().parents[3]
    folder = root / "docs" / "validation"
    return folder if (folder / _TABLES["flow_curve"]).exists() else None
