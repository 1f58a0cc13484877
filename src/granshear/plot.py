"""Figures of the fit and the model, after Bocquet et al. (2001), Figs. 2, 3 and 9.

Every function returns a :class:`matplotlib.figure.Figure` drawn on an Agg
canvas without pyplot, so no global figure registry is touched and nothing
stays open; :func:`png_bytes` renders one.  The fit parameters come as the
``fit.json`` mapping (:func:`granshear.fit.fit_document`).
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .fit import Profiles
from .model.two_region import TwoRegion

__all__ = ["fmt", "velocity_figure", "fluctuation_figure", "scaling_figure", "residuals_figure",
           "flow_curve_figure", "operating_bars", "compare_figure", "png_bytes", "NORMALIZE_AT"]

NORMALIZE_AT = 3.0
"""Distance from the moving wall (grain diameters) where Fig. 3 normalizes deltaV."""


def fmt(x, spec=".4g") -> str:
    """A number for a figure label or a report table; ``"n/a"`` for None, NaN or inf."""
    return "n/a" if x is None or not np.isfinite(x) else f"{x:{spec}}"


def err_text(x, spec=".2g") -> str:
    """A standard error for a label: ``"not determined"`` for None (JSON null), NaN or inf."""
    return "not determined" if x is None or not np.isfinite(x) else f"{x:{spec}}"


def _figure(width=5.0, height=3.8) -> Figure:
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure, dpi: int = 110) -> bytes:
    """Render ``fig`` as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def _model(doc: Mapping[str, Any]) -> TwoRegion:
    return TwoRegion(doc["delta"], doc["y_w"], doc["height"], doc["beta"])


def _pm(doc, key, fmt=".3g"):
    return f"{doc[key]:{fmt}} ± {err_text(doc['stderr'].get(key))}"


def velocity_figure(prof: Profiles, doc: Mapping[str, Any], dropped=None) -> Figure:
    """Normalized mean velocity ``V/U`` against ``y/d`` with the fitted model (Fig. 2).

    ``dropped``: ``(y, v, dv)`` of bins left out of the fit, drawn hollow.
    """
    m, U = _model(doc), doc["U"]
    fig = _figure()
    ax = fig.add_subplot()
    err = None if prof.v_err is None else prof.v_err / abs(U)
    ax.errorbar(prof.y, prof.v / U, yerr=err, fmt="o", ms=3.5, c="k",
                elinewidth=0.8, label="data / fitted U")
    if dropped is not None and len(dropped[0]):
        ax.plot(dropped[0], dropped[1] / U, "o", ms=4.5, mfc="none", c="0.35",
                label="left out of the fit")
    yy = np.linspace(0.0, m.height, 400)
    ax.plot(yy, m.velocity(yy), "--", c="C3",
            label=rf"two-region: $\delta$={doc['delta']:.3g}, $y_w$={doc['y_w']:.3g}, "
                  rf"$\beta$={doc['beta']:.3g}")
    ax.axvline(m.y_w, ls=":", c="0.5", lw=0.8)
    ax.set_xlabel(r"$y/d$ (from the moving wall)")
    ax.set_ylabel(r"$V/U$")
    ax.set_xlim(0, m.height)
    ax.legend(fontsize=7.5)
    ax.set_title("mean velocity (cf. Fig. 2)", fontsize=9)
    return fig


def fluctuation_figure(prof: Profiles, doc: Mapping[str, Any], dropped=None) -> Figure:
    """RMS fluctuation normalized by the fitted ``deltaV(3d)``, log scale (Fig. 3).

    ``dropped``: ``(y, v, dv)`` of bins left out of the fit, drawn hollow.
    """
    m, A = _model(doc), doc["A"]
    y0 = min(NORMALIZE_AT, m.height)
    norm = A * float(m.fluctuation(np.array([y0]))[0])
    fig = _figure()
    ax = fig.add_subplot()
    pos = prof.dv > 0  # a log axis cannot show noise-dominated negative values
    err = None if prof.dv_err is None else prof.dv_err[pos] / norm
    ax.errorbar(prof.y[pos], prof.dv[pos] / norm, yerr=err, fmt="o", ms=3.5,
                c="k", elinewidth=0.8, label=rf"$\delta V_{{{prof.fluctuation}}}$ data")
    if dropped is not None and len(dropped[0]):
        keep = dropped[2] > 0
        ax.plot(dropped[0][keep], dropped[2][keep] / norm, "o", ms=4.5, mfc="none", c="0.35",
                label="left out of the fit")
    yy = np.linspace(0.0, m.height, 400)
    ax.plot(yy, m.fluctuation(yy) * A / norm, "--", c="C3",
            label=rf"two-region: $\delta$={doc['delta']:.3g}, $y_w$={doc['y_w']:.3g}")
    ax.axvline(m.y_w, ls=":", c="0.5", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel(r"$y/d$")
    ax.set_ylabel(rf"$\delta V(y)/\delta V({y0:g}d)$ (fitted)")
    ax.set_xlim(0, m.height)
    ax.legend(fontsize=7.5)
    ax.set_title("RMS velocity fluctuation (cf. Fig. 3)", fontsize=9)
    return fig


def scaling_figure(doc: Mapping[str, Any]) -> Figure:
    """Log-log ``deltaV`` against ``|dV/dy|`` with the fitted power law (Fig. 9)."""
    s = doc["scaling"]
    pts = s["points"]
    rate, rerr = np.asarray(pts["shear_rate"], float), np.asarray(pts["shear_rate_err"], float)
    dv, derr = np.asarray(pts["dv"], float), np.asarray(pts["dv_err"], float)
    used = np.asarray(pts["used"], bool)
    fig = _figure()
    ax = fig.add_subplot()
    ok = (rate > 0) & (dv > 0)
    ax.errorbar(rate[used], dv[used], xerr=rerr[used], yerr=derr[used], fmt="o", ms=3.5,
                c="k", elinewidth=0.7, label="fitted bins")
    rest = ok & ~used
    if rest.any():
        ax.plot(rate[rest], dv[rest], "o", ms=3.5, mfc="none", c="0.6",
                label="outside fit range / unresolved")
    xr = np.geomspace(rate[used].min(), rate[used].max(), 50)
    ax.plot(xr, np.exp(s["log_prefactor"]) * xr ** s["alpha"], "--", c="C3",
            label=rf"$\alpha$ = {s['alpha']:.3f} ± {err_text(s['stderr']['alpha'])} "
                  rf"($\beta$ = {s['beta']:.3g} ± {err_text(s['stderr']['beta'])})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$|dV/dy|$ (data units / d)")
    ax.set_ylabel(r"$\delta V$")
    fr = s["fit_range"]
    ax.set_title(f"fluctuation vs shear rate (cf. Fig. 9); y in [{fr['y_min']:.3g}, "
                 f"{fr['y_max']:.3g}] d", fontsize=9)
    ax.legend(fontsize=7.5)
    return fig


def residuals_figure(doc: Mapping[str, Any]) -> Figure:
    """Standardized residuals (data - model)/sigma of both fitted profiles."""
    r = doc["residuals"]
    y = np.asarray(r["y"], float)
    fig = _figure(5.0, 4.6)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, key, label in zip(axes, ("v", "dv"), ("V", rf"$\delta V_{{{doc['fluctuation']}}}$")):
        z = np.asarray(r[key], float)
        ax.axhspan(-1, 1, color="0.9")
        ax.axhline(0, c="0.5", lw=0.8)
        ax.plot(y, z, "o", ms=3.5, c="k")
        ax.set_ylabel(f"{label}: (data-model)/σ", fontsize=8)
    axes[-1].set_xlabel(r"$y/d$")
    axes[0].set_title(f"residuals, chi2/dof = {doc['chi2_dof']:.3g}", fontsize=9)
    return fig


def flow_curve_figure(curve, limits, operating=None) -> Figure:
    """Friction ``sigma/P`` against ``U/U_c`` with the two exact limits.

    ``curve`` has arrays ``U``, ``friction``, ``unphysical``; ``limits`` has
    ``mu_d``, ``mu_W``, ``exponent`` and ``U_c`` (``granshear.model``).
    ``operating`` (:func:`granshear.operating_point.experiment_operating_point`)
    adds the experiment's speeds: one bar per pressure spanning its range of
    ``U/U_c``, a marker per rotation rate at the central value (hollow where that
    value is outside the model's validity).
    """
    fig = _figure()
    ax = fig.add_subplot()
    U = np.asarray(curve.U, float)
    mu = np.asarray(curve.friction, float)
    bad = np.asarray(curve.unphysical, bool)
    x = U / limits.U_c
    ax.loglog(x[~bad], mu[~bad], "k-", label="exact (semi-infinite cell)")
    if bad.any():
        ax.loglog(x[bad], mu[bad], "-", c="0.55", label="outside the model's validity")
        ax.axvspan(x[bad].min(), x[bad].max(), facecolor="0.88", edgecolor="0.6", hatch="//",
                   lw=0, zorder=0, label=r"$\rho_0T_0/P\geq1$ (packing fraction $\leq0$)")
    ax.axhline(limits.mu_d, ls="--", c="C0", label=rf"large U: $\mu_d$ = {limits.mu_d:.3g}")
    ax.loglog(x, limits.mu_W * U ** limits.exponent, ":", c="C1",
              label=rf"small U: $\mu_W U^{{{limits.exponent:.3g}}}$, $\mu_W$ = {limits.mu_W:.3g}")
    ylo, yhi = mu.min() / 1.5, mu.max() * 1.5
    if operating:
        ylo /= 3.0  # room for the bars below the curve
        operating_bars(ax, operating, ylo)
    ax.set_ylim(ylo, yhi)
    ax.set_xlabel(r"$U/U_c$")
    ax.set_ylabel(r"$\sigma/P$")
    ax.legend(fontsize=6.5 if operating else 7.5, loc="upper right")
    ax.set_title(f"flow curve, U_c = {limits.U_c:.3g} (P/(m rho0))^0.5", fontsize=9)
    return fig


def operating_bars(ax, operating, y_bottom) -> None:
    """Draw the experiment's operating point on a flow-curve axis (x = ``U/U_c``, log y).

    One bar per pressure of ``operating``
    (:func:`granshear.operating_point.experiment_operating_point`) spanning its range of
    ``U/U_c``, just above
    ``y_bottom``, and a marker per rotation rate at the central value, hollow where
    that value is outside the model's validity.
    """
    styles = {"top": ("C3", "o", 1.9), "bulk": ("C2", "s", 1.3)}
    rates = ", ".join(f"{r:g}" for r in operating["rates_hz"])
    for name, lay in operating["layers"].items():
        color, marker, f = styles.get(name, ("C4", "^", 2.6))
        yb = y_bottom * f
        rng = np.asarray(lay["U_over_Uc_range"], float)
        ax.plot([rng.min(), rng.max()], [yb, yb], "-", c=color, lw=2.5, alpha=0.45)
        xs = np.asarray(lay["U_over_Uc"], float)
        bad = np.asarray(lay["outside_validity"], bool)
        ax.plot(xs[~bad], np.full(int((~bad).sum()), yb), marker, c=color, ms=5,
                label=f"experiment, {name} pressure: {rates} Hz")
        if bad.any():
            ax.plot(xs[bad], np.full(int(bad.sum()), yb), marker, c=color, mfc="none", ms=5)


def compare_figure(doc: Mapping[str, Any]) -> Figure:
    """Every theory's fit on one figure: mean velocity and fluctuation panels.

    ``doc`` is ``granshear.compare.CompareResult.to_dict()`` (``compare.json``):
    data with error bars, the velocity fits (solid) in the top panel and the
    joint velocity-and-fluctuation fits (dashed) in both, in the table's units.
    """
    data = doc["data"]
    y = np.asarray(data["y"], float)
    fig = _figure(5.4, 6.4)
    ax_v, ax_d = fig.subplots(2, 1, sharex=True)
    verr = None if data.get("v_err") is None else np.asarray(data["v_err"], float)
    derr = None if data.get("dv_err") is None else np.asarray(data["dv_err"], float)
    ax_v.errorbar(y, data["v"], yerr=verr, fmt="o", ms=3.5, mfc="none", c="k",
                  elinewidth=0.8, label="data")
    ax_d.errorbar(y, data["dv"], yerr=derr, fmt="o", ms=3.5, mfc="none", c="k",
                  elinewidth=0.8, label=rf"$\delta V_{{{data.get('fluctuation', '')}}}$ data")
    names = list(dict.fromkeys(list(doc.get("fits", {})) + list(doc.get("fluctuation_fits", {}))))
    colors = {n: f"C{i}" for i, n in enumerate(names)}
    for name, f in doc.get("fits", {}).items():
        if f.get("success") and f.get("curve"):
            c = f["curve"]
            ax_v.plot(c["y"], c["v"], "-", c=colors[name],
                      label=f"{name} (V): chi2/dof = {fmt(f['chi2_dof'], '.3g')}")
    for name, f in doc.get("fluctuation_fits", {}).items():
        if f.get("success") and f.get("curve"):
            c = f["curve"]
            ax_v.plot(c["y"], c["v"], "--", c=colors[name], lw=1.0)
            ax_d.plot(c["y"], c["dv"], "--", c=colors[name],
                      label=f"{name} (V + dV): chi2/dof = {fmt(f['chi2_dof'], '.3g')}")
    # a theory with a thin wall layer extrapolates far above the data at y = 0: keep the
    # axes on the data
    for ax, vals, err in ((ax_v, data["v"], verr), (ax_d, data["dv"], derr)):
        vals = np.asarray(vals, float)
        e = np.zeros_like(vals) if err is None else err
        lo, hi = float(np.min(vals - e)), float(np.max(vals + e))
        pad = 0.35 * (hi - lo)
        ax.set_ylim(min(lo - 0.1 * pad, 0.0), hi + pad)
    speed = (doc.get("units") or {}).get("speed", "data units")
    ax_v.set_ylabel(f"mean velocity ({speed})")
    ax_d.set_ylabel(f"RMS fluctuation ({speed})")
    ax_d.set_xlabel(r"$y/d$ (from the moving wall)")
    ax_v.set_xlim(0, doc.get("settings", {}).get("height", y.max()))
    ax_v.legend(fontsize=7)
    ax_d.legend(fontsize=7)
    winner = doc.get("winner")
    ax_v.set_title(f"which theory? best on the velocity: {winner or 'none'}", fontsize=9)
    return fig
