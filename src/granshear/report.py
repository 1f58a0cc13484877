"""The HTML report of a fit: every figure embedded, plus the PNGs beside it.

:func:`make_report` writes, into one folder,

- ``report.html``: self-contained (figures as base64 PNG), with the parameter
  table and its uncertainties, the warnings and the provenance;
- the figures ``fig2_velocity.png``, ``fig3_fluctuation.png``, ``fig9_scaling.png``,
  ``residuals.png``, ``flow_curve.png`` (see :mod:`granshear.plot`);
- with ``compare=`` (``compare.json`` of ``granshear compare``), ``compare.png``: the
  section "Which theory?", every theory's fit on one figure and the ranking table;
- with ``validation=``, ``dem_*.png``: the particle-simulation section, LAMMPS runs
  against the model (:mod:`granshear.dem.report`, from the reduced tables of
  docs/validation);

each with its JSON sidecar.  All outputs are checked before anything is drawn
and written atomically; existing files are refused unless ``force=True``.  Every figure
is rendered before the first file is written, and the files are written as one result
(an interrupted report leaves none of them).

A fit document is drawn only with the profiles it fits: its standardized residuals and
``chi2``, recomputed at its ``delta``, ``y_w``, ``beta``, ``U``, ``A`` on the prepared
bins with its own weights (which must be the table's errors, or one estimated constant),
must agree with the ones it records to ``RESIDUAL_TOLERANCE`` (0.01) standard errors;
otherwise :class:`~granshear.errors.InputDataError`.  On genuine fits the two agree
exactly (JSON keeps every digit); an edit of a parameter by 0.03 of its error is refused.
"""

from __future__ import annotations

import base64
import contextlib
import html
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from . import plot
from .errors import InputDataError, InvalidParameterError
from .fit import parameter_bounds, prepare_profiles, standardized_residuals
from .io import (atomic_output, check_output, sidecar_path, to_jsonable, versions,
                 write_sidecar, written_together)
from .plot import fmt as _fmt

__all__ = ["Report", "make_report", "FIGURES", "COMPARE_FIGURES", "REQUIRED_FIT_KEYS",
           "speed_text"]

logger = logging.getLogger(__name__)

FIGURES = {
    "fig2_velocity": "Normalized mean velocity V/U against y/d with the fitted two-region "
                     "model (cf. the paper's Fig. 2). The dotted line marks y_w; hollow "
                     "points were left out of the fit (e.g. grains glued to the wall).",
    "fig3_fluctuation": "RMS velocity fluctuation normalized by the fitted value at y = 3d "
                        "(cf. Fig. 3), log scale; negative (noise-dominated) values "
                        "omitted; hollow "
                        "points were left out of the fit.",
    "fig9_scaling": "Fluctuation against local shear rate on log-log axes with the fitted "
                    "power law deltaV ~ |dV/dy|^alpha (cf. Fig. 9); hollow points were not "
                    "fitted (inside y_w or unresolved).",
    "residuals": "Standardized residuals (data - model)/sigma of the joint fit; the band "
                 "is +-1.",
    "flow_curve": "Model flow curve sigma/P against U/U_c (exact semi-infinite cell at "
                  "constant pressure) with its large-U limit mu_d and small-U law "
                  "mu_W U^exponent; bars: the paper's experiment (0.004-0.4 Hz) at the "
                  "pressure of the observed top layer and under the fill, markers at each "
                  "rate, hollow outside the model's validity (see the text below).",
}
"""Figure name -> caption, in report order."""

COMPARE_FIGURES = {
    "compare": "Every theory fitted to the same profiles (granshear compare): mean velocity "
               "(solid: velocity-only fits, which rank the theories; dashed: joint fits) and "
               "RMS fluctuation (dashed: joint fits, where a theory predicts a fluctuation), "
               "in the table's units (the axis labels say which), with the data's standard "
               "errors.",
}
"""Figure of the "Which theory?" section."""

REQUIRED_FIT_KEYS = ("delta", "y_w", "beta", "alpha", "U", "A", "height", "fluctuation",
                     "stderr", "chi2_dof", "residuals", "scaling")


@dataclass
class Report:
    """What :func:`make_report` wrote."""

    html: Path
    figures: dict[str, Path]
    skipped: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _check_doc(doc: Mapping[str, Any]) -> None:
    if not isinstance(doc, Mapping):
        msg = f"fit must be the fit.json mapping, got {type(doc).__name__}"
        raise InputDataError(msg)
    missing = [k for k in REQUIRED_FIT_KEYS if k not in doc]
    if missing:
        msg = (f"fit.json lacks key(s) {missing}; is it the output of granshear fit? "
               f"(need {list(REQUIRED_FIT_KEYS)})")
        raise InputDataError(msg)
    for k in ("delta", "y_w", "beta", "U", "A", "height"):
        v = doc[k]
        if not isinstance(v, (int, float)) or not np.isfinite(v):
            msg = f"fit.json: {k!r} must be a finite number, got {v!r}"
            raise InputDataError(msg)
    if not doc["height"] > 0:
        msg = f"fit.json: 'height' must be > 0, got {doc['height']!r}"
        raise InputDataError(msg)
    for k, (lo, hi) in parameter_bounds(doc["height"]).items():
        v = doc[k]
        if not lo * (1 - 1e-9) <= v <= hi * (1 + 1e-9):
            msg = (f"fit.json: {k!r} = {v!r} is outside the range granshear fit searches "
                   f"({lo:g} to {hi:g} for height {doc['height']:g}); was the file edited? "
                   "Fit the profiles again")
            raise InputDataError(msg)
    missing = [k for k in ("delta", "y_w", "beta", "alpha") if k not in doc["stderr"]]
    if missing:
        msg = f"fit.json: 'stderr' lacks key(s) {missing}"
        raise InputDataError(msg)


#: a fit.json belongs to its profiles when its standardized residuals and chi2, recomputed
#: at its parameters, agree to this many standard errors (what JSON's 17 digits and another
#: machine's rounding leave is below 1e-9; a parameter moved by a tenth of its error moves
#: some residual by more than this)
RESIDUAL_TOLERANCE = 0.01


def _numbers(x, n):
    """``x`` as a float array of length ``n``, or None when it is not one."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (n,) else None


def _check_belongs(doc: Mapping[str, Any], prof) -> None:
    """Refuse a fit document whose numbers are not a fit of ``prof``: the residuals and
    chi2 at its parameters, recomputed on these bins, must be the ones it records."""
    res = doc["residuals"] if isinstance(doc["residuals"], Mapping) else {}
    if "sigma_v" not in res or "sigma_dv" not in res:
        msg = ("fit.json: 'residuals' lacks the fit's standard errors (sigma_v, sigma_dv), so "
               "its numbers cannot be checked against the profiles; fit the profiles again")
        raise InputDataError(msg)
    n = prof.n
    arrays = {k: _numbers(res.get(k), n) for k in ("y", "v", "dv", "sigma_v", "sigma_dv")}
    bad = [k for k, a in arrays.items() if a is None]
    if bad or not np.allclose(arrays["y"], prof.y, rtol=0, atol=1e-9 * doc["height"]):
        msg = (f"fit.json was not fitted to these profiles: its residuals "
               f"{'lack ' + str(bad) if bad else 'are for other bins'} (the profiles give "
               f"{n} bins in the fit's range); give the profiles it fitted, or fit them again")
        raise InputDataError(msg)
    sv, sd = arrays["sigma_v"], arrays["sigma_dv"]
    for name, sig, err in (("sigma_v", sv, prof.v_err), ("sigma_dv", sd, prof.dv_err)):
        ok = (np.isfinite(sig).all() and (sig > 0).all()
              and (np.allclose(sig, err, rtol=1e-9, atol=0) if err is not None
                   else np.allclose(sig, sig[0], rtol=1e-9, atol=0)))
        if not ok:
            msg = (f"fit.json: residuals {name!r} are not the standard errors a fit of these "
                   "profiles weights with (the table's error column, or one estimated "
                   "constant); was the file edited? Fit the profiles again")
            raise InputDataError(msg)
    r = standardized_residuals(prof, delta=doc["delta"], y_w=doc["y_w"], beta=doc["beta"],
                               U=doc["U"], A=doc["A"], height=doc["height"],
                               bin_width=float(doc.get("bin_width") or 0.0),
                               sigma_v=sv, sigma_dv=sd)
    stored = np.concatenate([arrays["v"], arrays["dv"]])
    chi2 = float(r @ r)
    worst = int(np.nanargmax(np.abs(r - stored))) if np.isfinite(r).all() else 0
    off = abs(r[worst] - stored[worst]) if np.isfinite(r).all() else np.inf
    said = doc.get("chi2")
    said_ok = isinstance(said, (int, float)) and np.isfinite(said)
    if not (off <= RESIDUAL_TOLERANCE and said_ok and abs(chi2 - said) <= RESIDUAL_TOLERANCE
            * (1 + math.sqrt(max(said, 0.0)))):
        which = f"{'v' if worst < n else 'dv'} at y = {prof.y[worst % n]:g} d"
        msg = (f"fit.json does not belong to these profiles: at its delta, y_w, beta, U, A they "
               f"give chi2 = {chi2:.6g}, fit.json says {said!r} (residual of {which}: "
               f"{r[worst]:+.4g}, fit.json {stored[worst]:+.4g}); was it edited, fitted to other "
               "profiles or written by an older granshear? Fit the profiles again")
        raise InputDataError(msg)


def _flow_curve(doc, closure, warnings, n=121):
    """The model flow curve figure, or a reason why it cannot be drawn."""
    try:
        from .model import Closure, exact_limits, flow_curve
    except ImportError as exc:
        return None, f"granshear.model has no flow curve yet ({exc})", None
    note = None
    if closure is None:
        from .model.closure import COEFFICIENT_RANGES

        beta = float(doc["beta"])
        lo, hi = COEFFICIENT_RANGES["beta"]
        if lo <= beta <= hi:
            closure = Closure(beta=beta)
            note = (f"no closure given: granshear.model.Closure defaults with the fitted "
                    f"beta = {beta:.4g}")
        else:
            closure = Closure()
            note = (f"no closure given and the fitted beta = {beta:.4g} is outside the "
                    f"closure's range [{lo:g}, {hi:g}]: granshear.model.Closure defaults")
        warnings.append(note)
    from .operating_point import experiment_operating_point

    limits = exact_limits(closure)
    U = limits.U_c * np.geomspace(1e-3, 1e3, n)
    curve = flow_curve(closure, U)
    bad = np.asarray(curve.unphysical, bool)
    validity = {"fraction": float(bad.mean()),
                "U_over_Uc_from": float((U[bad] / limits.U_c).min()) if bad.any() else None}
    op = experiment_operating_point(closure)
    info = {"closure": closure.as_dict(), "limits": limits.as_dict(), "note": note,
            "validity": validity, "operating_point": op}
    return plot.flow_curve_figure(curve, limits, operating=op), None, info


def _operating_text(op) -> str:
    """The experiment's operating point in words (granshear.operating_point)."""
    t, b = op["layers"]["top"], op["layers"]["bulk"]

    def _s2(x):  # 2 significant figures, no exponent for lab-sized numbers
        return f"{float(f'{x:.2g}'):g}"

    return (f"The experiment (Bocquet et al. 2001: inner cylinder of radius 51 mm at "
            f"{', '.join(f'{r:g}' for r in op['rates_hz'])} Hz, i.e. wall speeds "
            f"{_s2(min(op['wall_speed_mm_s']))}-{_s2(max(op['wall_speed_mm_s']))}"
            f" mm/s; glass beads of 0.55-0.95 mm) in the model's units: the speed unit "
            f"(P/(m rho0))^0.5 is {_s2(t['speed_unit_mm_s'])} mm/s "
            f"({_s2(t['speed_unit_mm_s_range'][0])}-"
            f"{_s2(t['speed_unit_mm_s_range'][1])}) at the pressure of the observed "
            f"top layer (P = {_s2(t['pressure_Pa'])} Pa, "
            f"{_s2(t['pressure_Pa_range'][0])}-{_s2(t['pressure_Pa_range'][1])})"
            f" and {_s2(b['speed_unit_mm_s'])} mm/s "
            f"({_s2(b['speed_unit_mm_s_range'][0])}-"
            f"{_s2(b['speed_unit_mm_s_range'][1])}) under the fill "
            f"(P = {_s2(b['pressure_Pa'])} Pa). Where it sits: "
            + "; ".join(op["where"].values())
            + f". Bars on the flow-curve figure; hollow markers are outside the validity. "
            f"{op['assumptions']}.")


def _units(doc) -> dict:
    """The fit's units (``fit.json`` ``units``); older fits: d/frame, said to be assumed."""
    u = doc.get("units")
    if isinstance(u, Mapping) and u.get("speed"):
        return dict(u)
    return {"length": "d", "speed": "d/frame", "conversion": None,
            "source": "assumed (fit.json made by an older granshear records no units)"}


def _param_rows(doc):
    s = doc["stderr"]
    u = _units(doc)
    sp = u["speed"]
    rows = [("delta", "decay length of the temperature (d)"),
            ("y_w", "width of the constant-temperature layer (d)"),
            ("beta", "exponent of the viscosity divergence"),
            ("alpha", "1/(2 beta - 1)"),
            ("U", f"wall speed ({sp}; nuisance)"),
            ("A", f"fluctuation amplitude deltaV0 ({sp}; nuisance)")]
    mm = (u.get("conversion") or {}).get("mm_per_d")
    out = []
    for k, what in rows:
        if k in doc:
            err = s.get(k)
            if mm and k in ("U", "A"):
                err_mm = None if err is None else err * mm
                what += (f"; = {_fmt(doc[k] * mm, '.4g')} ± {_fmt(err_mm, '.2g')} "
                         f"{u['conversion']['physical_speed_unit']}")
            out.append((k, doc[k], err, what))
    return out


def _units_text(doc) -> str:
    u = _units(doc)
    conv = u.get("conversion") or {}
    text = (f"Units: lengths in grain diameters d, speeds in {u['speed']} "
            f"({u.get('source', '')})")
    if conv.get("mm_per_d"):
        text += (f"; d = {_fmt(conv['mm_per_d'], '.4g')} mm"
                 + (f", {_frame_rate(conv)}" if conv.get("fps") else "")
                 + f", so 1 {u['speed']} = {_fmt(conv['mm_per_d'], '.4g')} "
                   f"{conv['physical_speed_unit']}")
    elif conv.get("fps") and str(conv.get("time_unit") or "s").startswith("d/"):
        text += f"; {_frame_rate(conv)} (a simulation's time unit)"
    elif conv.get("fps"):  # the frame rate was given: only the grain size is missing
        text += (f"; {_frame_rate(conv)}: give the profiles the grain size in mm "
                 "(--grain-diameter-mm or --px-per-mm) for mm/"
                 f"{conv.get('time_unit') or 's'}")
    else:
        text += ("; give the profiles the grain size in mm (--grain-diameter-mm or "
                 "--px-per-mm) and the frame rate (--fps) for mm/s")
    off = u.get("position_offset")
    if isinstance(off, dict) and off.get("px") is not None:
        dx, dy = off["px"]
        text += (f". Positions shifted by ({_fmt(dx, '.3g')}, {_fmt(dy, '.3g')}) px before "
                 "binning (the light's offset of the located spots, "
                 + (f"calibration {off['calibration']}" if off.get("calibration")
                    else str(off.get("source") or "given")) + ")")
    return text + "."


def _frame_rate(conv) -> str:
    """'30 frames/s', or '3.5 frames per d/c' in another time unit (``--time-unit``)."""
    tu = conv.get("time_unit") or "s"
    return f"{_fmt(conv['fps'], '.4g')} " + ("frames/s" if tu == "s" else f"frames per {tu}")


def speed_text(value, err, units) -> str:
    """``0.499 +- 0.0033 d/frame`` and, when the scale is known, ``(= 112 +- 0.74 mm/s)``."""
    text = f"{_fmt(value, '.4g')} +- {_fmt(err, '.2g')} {units.get('speed', 'd/frame')}"
    conv = units.get("conversion") or {}
    mm = conv.get("mm_per_d")
    if mm:
        text += (f" (= {_fmt(value * mm, '.4g')} +- {_fmt(err * mm, '.2g')} "
                 f"{conv['physical_speed_unit']})")
    return text


def _plain(v) -> str:
    """A value for the report's text: numbers to 4 significant figures, dicts as k = v."""
    if isinstance(v, Mapping):
        return ", ".join(f"{k} = {_plain(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_plain(x) for x in v) + "]"
    if isinstance(v, (bool, np.bool_)) or v is None:
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return _fmt(float(v))
    return str(v)


def _caption(name):
    if name in FIGURES:
        return FIGURES[name]
    if name in COMPARE_FIGURES:
        return COMPARE_FIGURES[name]
    from .dem.report import VALIDATION_FIGURES
    return VALIDATION_FIGURES[name]


def _figures_html(captions, figures_b64, skipped) -> list[str]:
    """One embedded ``<figure>`` per name of ``captions`` (or why it was not drawn)."""
    e = html.escape
    out = []
    for name, caption in captions.items():
        if name in figures_b64:
            out.append(f'<figure id="{name}"><img alt="{e(name)}" '
                       f'src="data:image/png;base64,{figures_b64[name]}"/>'
                       f"<figcaption><b>{e(name)}.png</b> {e(caption)}</figcaption></figure>")
        else:
            out.append(f'<p class="skipped">Figure {e(name)} not drawn: '
                       f"{e(skipped.get(name, 'unknown reason'))}</p>")
    return out


def _check_compare(doc) -> None:
    if not isinstance(doc, Mapping) or not all(k in doc for k in ("fits", "ranking", "data")):
        msg = ("compare must be the compare.json mapping of granshear compare (keys fits, "
               "ranking, data)")
        raise InputDataError(msg)


def _pm_text(values, stderr, key):
    v, s = values.get(key), (stderr or {}).get(key)
    return f"{_fmt(v, '.3g')} ± {_fmt(s, '.2g')}"


def _constraint_note(f, k) -> str:
    if f.get("constrained", {}).get(k):
        return ""
    partner = f.get("degenerate_with", {}).get(k)
    return (f" (not constrained: |correlation| > 0.99 with {html.escape(partner)})" if partner
            else " (not constrained: relative error > 0.5)")


def _compare_table(fits, ranking) -> str:
    """One row per theory: status, fitted parameters, chi2/dof, delta AIC/BIC, loo."""
    e = html.escape
    rank = {r["theory"]: r for r in ranking}
    rows = []
    order = [r["theory"] for r in ranking] + [k for k in fits if k not in rank]
    for name in order:
        f = fits[name]
        r = rank.get(name)
        if f.get("success"):
            params = "; ".join(
                f"{e(k)} = {_pm_text(f['values'], f['stderr'], k)}"
                + _constraint_note(f, k)
                for k in f.get("values", {}))
        else:
            params = e(str(f.get("message", "")))
        rows.append(
            f"<tr><td>{e(name)}</td><td>{'fitted' if f.get('success') else 'failed'}</td>"
            f"<td>{params}</td><td>{_fmt(f.get('chi2_dof'), '.3g')}</td>"
            f"<td>{_fmt(r['delta_aic'], '.3g') if r else 'n/a'}</td>"
            f"<td>{_fmt(r['delta_bic'], '.3g') if r else 'n/a'}</td>"
            f"<td>{_fmt(r['akaike_weight'], '.2g') if r else 'n/a'}</td>"
            f"<td>{_fmt(f.get('loo_rms'), '.3g')}</td></tr>")
    return ("<table><tr><th>theory</th><th>status</th><th>fitted parameters (one sigma)</th>"
            "<th>chi2/dof</th><th>delta AIC</th><th>delta BIC</th><th>Akaike weight</th>"
            "<th>leave-one-out (sigma)</th></tr>" + "".join(rows) + "</table>")


def _compare_html(doc, figures_b64, skipped) -> str:
    e = html.escape
    s = doc.get("settings", {})
    cell = ("planar cell" if s.get("inner_radius") is None
            else f"annular cell, inner radius {_fmt(s['inner_radius'], '.4g')} d")
    out = [f"<p>{e(doc.get('summary', ''))}.</p>",
           f"<p>Gap {_fmt(s.get('height'), '.4g')} d, {cell}; {doc['data'].get('n')} bins. "
           "Velocity fits (every theory; the ranking, AIC and BIC on the same data):</p>",
           _compare_table(doc["fits"], doc["ranking"])]
    if doc.get("fluctuation_fits"):
        obs = "; ".join(f"{e(k)}: {e(f.get('fluctuation_observable', ''))}"
                        for k, f in doc["fluctuation_fits"].items())
        out += [f"<p>Velocity and fluctuation jointly ({e(doc.get('fluctuation_summary', ''))}"
                f"). Observables: {obs}.</p>",
                _compare_table(doc["fluctuation_fits"], doc.get("fluctuation_ranking", []))]
    out += _figures_html(COMPARE_FIGURES, figures_b64, skipped)
    return "<h2>Which theory?</h2>" + "".join(out)


def _html(doc, figures_b64, skipped, warnings, sources, flow_info, validation=None,
          compare=None) -> str:
    e = html.escape
    rows = "".join(
        f"<tr><td>{e(k)}</td><td>{_fmt(v)}</td><td>{_fmt(err, '.2g')}</td><td>{e(w)}</td></tr>"
        for k, v, err, w in _param_rows(doc))
    sc = doc["scaling"]
    if sc.get("success") is not None and "alpha" in sc:
        fr = sc["fit_range"]
        srows = (f"<tr><td>alpha</td><td>{_fmt(sc['alpha'])}</td>"
                 f"<td>{_fmt(sc['stderr']['alpha'], '.2g')}</td><td>slope of ln deltaV vs "
                 f"ln|dV/dy|</td></tr><tr><td>beta</td><td>{_fmt(sc['beta'])}</td>"
                 f"<td>{_fmt(sc['stderr']['beta'], '.2g')}</td><td>(1/alpha + 1)/2</td></tr>")
        scaled = ", errors scaled by sqrt(chi2/dof)" if sc.get("errors_scaled_by_chi2") else ""
        stext = (f"<p>Fit range y in [{_fmt(fr['y_min'])}, {_fmt(fr['y_max'])}] d "
                 f"({fr['n_points']} bins), chi2/dof = {_fmt(sc['chi2_dof'], '.3g')}{scaled}"
                 f". Method: {e(sc.get('method', ''))}.</p>")
    else:
        srows, stext = "", f"<p>Scaling fit not available: {e(str(sc.get('message')))}</p>"
    iv = doc.get("y_w_interval")
    if iv:
        rows += (f"<tr><td>y_w interval</td><td>[{_fmt(iv['lo'])}, {_fmt(iv['hi'])}]</td>"
                 f"<td></td><td>{e(iv.get('method', 'profile likelihood'))}</td></tr>")
    noise = doc.get("noise_model", {})
    nlist = "".join(f"<li>{e(k)}: {e(_plain(v))}</li>" for k, v in noise.items())
    wlist = "".join(f"<li>{e(w)}</li>" for w in warnings) or "<li>none</li>"
    figs = _figures_html(FIGURES, figures_b64, skipped)
    flow = ""
    if flow_info:
        lim = flow_info["limits"]
        flow = ("<p>Flow curve closure: " + e(_plain(flow_info["closure"]))
            + f"; mu_d = {_fmt(lim.get('mu_d'))}, mu_W = {_fmt(lim.get('mu_W'))}, "
              f"exponent = {_fmt(lim.get('exponent'))}, U_c = {_fmt(lim.get('U_c'))}.</p>")
        vs = flow_info.get("validity")
        if vs and vs.get("U_over_Uc_from") is not None:
            flow += "<p>" + e(
                f"Above U/U_c = {_fmt(vs['U_over_Uc_from'], '.3g')} ({vs['fraction']:.0%} of "
                "the speeds drawn) the exact solution has rho0 T/P >= 1 at the moving wall, "
                "i.e. a packing fraction <= 0 there: the model's equation of state has left "
                "its domain of validity (dense flow). That part of the curve is grey on a "
                "hatched band; it is the equations' continuation, not a prediction.") + "</p>"
        op = flow_info.get("operating_point")
        if op:
            flow += "<p>" + e(_operating_text(op)) + "</p>"
    dem = ""
    if validation is not None:
        from .dem.report import VALIDATION_FIGURES, validation_html
        dem = ("<h2>The model against a particle simulation (LAMMPS)</h2>"
               + validation_html(validation)
               + "".join(_figures_html(VALIDATION_FIGURES, figures_b64, skipped)))
    which = "" if compare is None else _compare_html(compare, figures_b64, skipped)
    src = "".join(f"<li>{e(k)}: {e(str(v))}</li>" for k, v in sources.items() if v)
    ver = e(", ".join(f"{k} {v}" for k, v in versions().items()))
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"/>
<title>granshear report</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}}
table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:2px 8px}}
figure{{margin:1.5em 0}}img{{max-width:100%}}figcaption{{font-size:90%}}
.skipped{{color:#a00}}</style></head><body>
<h1>Two-region fit of granular shear profiles</h1>
<p>Model: Bocquet, Losert, Schalk, Lubensky &amp; Gollub, PRE 65, 011307 (2001), Sec. V.C.
Gap H = {_fmt(doc['height'])} d; fluctuation fitted: {e(str(doc['fluctuation']))}.
chi2/dof = {_fmt(doc['chi2_dof'], '.3g')}; status: {e(str(doc.get('message', '')))}.</p>
<p>{e(_units_text(doc))}</p>
<h2>Parameters (one-sigma errors)</h2>
<table><tr><th>parameter</th><th>value</th><th>stderr</th><th>meaning</th></tr>{rows}</table>
<h3>Noise model</h3><ul>{nlist}</ul>
<h2>Scaling fit (Fig. 9)</h2>
<table><tr><th>parameter</th><th>value</th><th>stderr</th><th>meaning</th></tr>{srows}</table>
{stext}
<h2>Warnings</h2><ul>{wlist}</ul>
<h2>Figures</h2>
{''.join(figs)}
{flow}
{which}
{dem}
<h2>Provenance</h2><ul>{src}<li>created {created}</li><li>{ver}</li></ul>
</body></html>
"""


def make_report(profiles: pd.DataFrame, fit: Mapping[str, Any], outdir: str | os.PathLike, *,
                closure=None, force: bool = False,
                sources: Mapping[str, Any] | None = None, validation=None,
                compare: Mapping[str, Any] | None = None) -> Report:
    """Write ``report.html`` and the figure PNGs of a fit into ``outdir``.

    Parameters
    ----------
    profiles : pandas.DataFrame
        The profiles table that was fitted.
    fit : mapping
        The content of ``fit.json`` (:func:`granshear.fit.fit_document`).
    outdir : path
        Output folder; created if missing (its parent must exist).
    closure : granshear.model.Closure, optional
        Coefficients of the flow curve; default ``Closure(beta=fitted beta)``.
    force : bool
        Overwrite existing outputs.
    sources : mapping, optional
        Provenance recorded in the report (input file names).
    validation : path, optional
        Folder of reduced DEM validation tables (``docs/validation``): adds the
        section comparing LAMMPS runs with the model and its ``dem_*.png`` figures.
    compare : mapping, optional
        The content of ``compare.json`` (``granshear compare``): adds the section
        "Which theory?" (the ranking table and ``compare.png``).

    Returns
    -------
    Report
    """
    _check_doc(fit)
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        msg = f"output {str(out)!r} exists and is not a folder"
        raise InvalidParameterError(msg)
    if not out.parent.exists():
        msg = f"output folder {str(out)!r}: parent {str(out.parent)!r} does not exist"
        raise InvalidParameterError(msg)
    vdata = None
    names = list(FIGURES)
    compare_fig = None
    if compare is not None:
        _check_compare(compare)
        names += list(COMPARE_FIGURES)
        # drawn and rendered once before any output: a compare.json whose entries have the
        # wrong types ("fits": "x") was an internal AttributeError
        try:
            _compare_html(compare, {}, {})
            compare_fig = plot.compare_figure(compare)
        except (TypeError, KeyError, AttributeError, ValueError, IndexError) as exc:
            msg = (f"--compare: not a compare.json of granshear compare ({type(exc).__name__}: "
                   f"{exc}); give the compare.json that granshear compare wrote")
            raise InputDataError(msg) from None
    if validation is not None:
        from .dem.report import VALIDATION_FIGURES, load_validation
        vdata = load_validation(validation)
        names += list(VALIDATION_FIGURES)
    targets = [out / "report.html"] + [out / f"{n}.png" for n in names]
    if out.exists():  # refuse before drawing anything
        for t in targets:
            check_output(t, force=force, name="report output")
            check_output(sidecar_path(t), force=force, name="sidecar")
    rng = fit.get("y_range") or {}
    prof = prepare_profiles(profiles, height=fit["height"], fluctuation=fit["fluctuation"],
                            y_min=rng.get("y_min"), y_max=rng.get("y_max"))
    _check_belongs(fit, prof)  # before anything is drawn or written
    warnings = list(fit.get("warnings", []))
    skipped: dict[str, str] = {}
    # the bins the fit left out (glued layer, range), drawn hollow beside the fitted ones
    every = prepare_profiles(profiles, height=fit["height"], fluctuation=fit["fluctuation"],
                             wall_layer=False)
    left_out = ~np.isin(every.y, prof.y)
    dropped = (every.y[left_out], every.v[left_out], every.dv[left_out])
    figs = {"fig2_velocity": plot.velocity_figure(prof, fit, dropped=dropped),
            "fig3_fluctuation": plot.fluctuation_figure(prof, fit, dropped=dropped)}
    sc = fit["scaling"]
    if "points" in sc and "alpha" in sc:
        figs["fig9_scaling"] = plot.scaling_figure(fit)
    else:
        skipped["fig9_scaling"] = f"no scaling fit in fit.json: {sc.get('message')}"
    figs["residuals"] = plot.residuals_figure(fit)
    fig, reason, flow_info = _flow_curve(fit, closure, warnings)
    if fig is not None:
        figs["flow_curve"] = fig
    else:
        skipped["flow_curve"] = reason
    if compare_fig is not None:
        figs["compare"] = compare_fig
    if vdata is not None:
        from .dem.report import validation_figures
        vfigs, vskipped = validation_figures(vdata)
        figs.update(vfigs)
        skipped.update(vskipped)
    for name, why in skipped.items():
        warnings.append(f"figure {name} not drawn: {why}")
    params = {"sources": dict(sources or {}), "fit": {k: fit[k] for k in
              ("delta", "y_w", "beta", "alpha", "height", "fluctuation")}}
    # every figure rendered before the first file is written, and the files written as one
    # result: Ctrl-C between two figures left a report folder of two PNGs and no report.html
    # while the CLI said nothing was left
    data = {name: plot.png_bytes(figs[name]) for name in names if name in figs}
    b64 = {name: base64.b64encode(d).decode("ascii") for name, d in data.items()}
    paths = {name: out / f"{name}.png" for name in data}
    page = _html(fit, b64, skipped, warnings, dict(sources or {}), flow_info, vdata, compare)
    html_path = out / "report.html"
    files = [html_path, *paths.values()]
    created = not out.exists()
    try:
        out.mkdir(exist_ok=True)
        with written_together(*files, *(sidecar_path(f) for f in files)):
            for name, path in paths.items():
                with atomic_output(path, force=force, mode="wb", name="figure") as fh:
                    fh.write(data[name])
                diag = {"caption": _caption(name)}
                if name == "flow_curve":
                    diag["flow_curve"] = to_jsonable(flow_info)
                write_sidecar(path, command="granshear report", parameters=params,
                              diagnostics=diag, force=force)
            with atomic_output(html_path, force=force, name="report") as fh:
                fh.write(page)
            write_sidecar(html_path, command="granshear report", parameters=params,
                          diagnostics={"figures": list(paths), "skipped": skipped,
                                       "flow_curve": to_jsonable(flow_info)},
                          warnings=warnings, force=force)
    except BaseException:
        if created:  # the folder this call made goes too (it is empty again)
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    logger.info("report: %s with %d figures", html_path, len(paths))
    return Report(html=html_path, figures=paths, skipped=skipped, warnings=warnings)
