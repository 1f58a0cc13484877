"""The markdown tables of docs/validation.md Sec. 9 (e) and (g), from the reduced tables.

Reads ``gravity_cells*.csv`` and ``gravity_finite_size*.csv`` (and their sidecars) of a
validation folder (``python -m granshear.dem.validation ROOT OUT``) and prints, as markdown:
one row per large cell (wall friction against the 635-grain base cell with its quoted size
error, against the other cells at its speed, against local mu(I) at its P_mid in block
errors; steadiness, largest overlap), each run's cost per segment and its time at the quiet
2-rank rate of BENCHMARKS.md, the bands per layer (top, bulk, 2 d depth slabs), the top layer
against the paper's glass beads, V/U across the gap, the fluidity test, and the finite-size
table with its quoted errors and same-cell pairs (packing, stiffness).  With ``--fit``,
``granshear fit`` is run on each ``gravity_cells_top_<run>.csv`` (height = the cell's gap)
as a user would, and checked against the table's top row.

    python benchmarks/gravity_cells_tables.py docs/validation [--fit FIT_DIR] > tables.md
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
from pathlib import Path

import pandas as pd

QUIET_2_RANKS = 1.06e7  # atom-steps/s, BENCHMARKS.md "The gravity cell in LAMMPS", quiet machine
PAPER = {"delta": 4.7, "y_w": 2.8, "alpha": 0.4}


def f(x, s=".3g"):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, s)


def pm(a, e, s=".2f"):
    return f"{f(a, s)} +- {f(e, s)}" if isinstance(a, float) and math.isfinite(a) else "-"


def run_fits(v: Path, fitdir: Path) -> None:
    """``granshear fit`` on each cell's top layer, JSON and output into ``fitdir``."""
    from granshear.cli import main as cli

    fitdir.mkdir(parents=True, exist_ok=True)
    for top in sorted(v.glob("gravity_cells_top_*.csv")):
        run = top.stem.removeprefix("gravity_cells_top_")
        gap = json.loads(top.with_name(top.name + ".meta.json").read_text()
                         )["parameters"]["height_for_fit"]
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            rc = cli(["fit", str(top), "--height", f"{gap:g}", "-o",
                      str(fitdir / f"fit_{run}.json"), "--force"])
        (fitdir / f"fit_{run}.txt").write_text(buf.getvalue() + f"exit {rc}\n")


ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("validation", type=Path, help="folder with gravity_cells*.csv")
ap.add_argument("--fit", type=Path, default=None,
                help="run granshear fit on each cell's top layer, results in this folder")
args = ap.parse_args()
v, fitdir = args.validation, args.fit
if fitdir is not None:
    run_fits(v, fitdir)


def meta(name):
    return json.loads((v / (name + ".meta.json")).read_text())["diagnostics"]


t = pd.read_csv(v / "gravity_cells.csv")
side = meta("gravity_cells.csv")
print("## gravity_cells.csv: one row per cell\n")
print("| run | cell | R/gap | gap (d) | filled (d) | grains | k_n | U | steady (segments) "
      "| F_s/F_n | base cell at U (635 grains) | diff. (sigma) | within quoted size error "
      "| other cells at U: "
      "diff. (sigma) | mu(I) at P_mid: diff. (sigma) | mu(I), depth | NGF | surface (d) | P_mid "
      "| max overlap (d) | wall-clock (s) |")
print("|" + "---|" * 21)
for run, q in t.groupby("run", sort=False):
    r = q.iloc[0]
    ann = r.geometry == "annular"
    cell = f"annulus R = {r.inner_radius:g} d" if ann else f"slab lx = {r.lx:g} d"
    s = side["runs"][run]
    a = [x for x in s["against_base_cell"] if x["reference_n_grains"] == 635]
    a = a[0] if a else {}
    oc = "; ".join(f"{x['reference']} {x['difference']:+.3f} ({x['sigma']:+.1f})"
                   for x in s.get("against_cells", []))
    th = s["theories_at_P_mid"]
    mi = s.get("against_theories", {}).get("mu_i_friction", {})
    print(f"| {run} | {cell} | {f(r.inner_radius / r.gap, '.3g') if ann else 'inf'} | {r.gap:g} | "
          f"{r.fill_height:g} | {r.n_grains} | {r.k_n:.3g} | {r.U:.3g} | "
          f"{'yes' if r.steady else 'no'} ({r.shear_segments}) | "
          f"{r.friction:.3f} +- {r.friction_err_blocks:.3f} | "
          f"{f(a.get('reference_friction'), '.3f')} +- {f(a.get('reference_err'), '.3f')} | "
          f"{f(a.get('difference'), '+.3f')} ({f(a.get('sigma'), '+.1f')}) | "
          f"{a.get('within_quoted_error', '-')} (+-{f(a.get('quoted_error'), '.3f')}) | {oc} | "
          f"{th['mu_i_friction']:.3f}: {f(mi.get('difference'), '+.3f')} "
          f"({f(mi.get('sigma'), '+.1f')}) | "
          f"{th['mu_i_depth_friction']:.3f} | {th['ngf_friction']:.3f} | "
          f"{r.surface_height:.2f} | {r.P_mid:.2f} | {r.max_overlap:.1e} | {r.wallclock_s:.0f} |")

print("\n## cost per run (sidecar throughput); Y = atom-steps at the quiet 2-rank rate "
      f"{QUIET_2_RANKS:.3g}\n")
print("| run | grains | steps | atom-steps | wall-clock (min) | mean atom-steps/s | per segment "
      "(kind: atom-steps/s, min) | at the quiet 2-rank rate (min) |")
print("|---|---|---|---|---|---|---|---|")
for run, s in side["runs"].items():
    c = s.get("throughput")
    if not c:
        continue
    segs = "; ".join(f"{x['kind']}: {x['atom_steps_per_s']:.2g}, {x['wallclock_s'] / 60:.1f}"
                     for x in c["segments"])
    print(f"| {run} | {c['n_grains']} | {c['steps']} | {c['atom_steps']:.3g} | "
          f"{c['wallclock_s'] / 60:.1f} | {c['atom_steps_per_s']:.3g} | {segs} | "
          f"{c['atom_steps'] / QUIET_2_RANKS / 60:.1f} |")

print("\n## bands per layer (gravity_cells.csv)\n")
print("| run | layer | depth (d) | P_litho | lambda_V (d) | lambda_T (d) | delta (d) | y_w (d) "
      "| beta | alpha | chi2/dof |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for r in t.itertuples():
    print(f"| {r.run} | {r.layer} | {f(r.depth, '.1f')} | {f(r.P_litho, '.2f')} | "
          f"{pm(r.lambda_V, r.lambda_V_err)} | {pm(r.lambda_T, r.lambda_T_err)} | "
          f"{pm(r.delta, r.delta_err)} | {pm(r.y_w, r.y_w_err)} | {pm(r.beta, r.beta_err)} | "
          f"{pm(r.alpha, r.alpha_err)} | {f(r.chi2_dof, '.2g')} |")

print("\n## top layer against the paper (4.7 / 2.8 / 0.4)\n")
for r in t[t.layer == "top"].itertuples():
    parts = [f"{k} {getattr(r, k):.2f} +- {getattr(r, k + '_err'):.2f} "
             f"({100 * (getattr(r, k) / PAPER[k] - 1):+.0f}%, "
             f"{(getattr(r, k) - PAPER[k]) / getattr(r, k + '_err'):+.1f} sigma)" for k in PAPER]
    print(f"- {r.run}: " + ", ".join(parts))
    if fitdir is not None:
        p = fitdir / f"fit_{r.run}.json"
        if p.exists():
            fj = json.loads(p.read_text())
            same = all(math.isclose(fj[k], getattr(r, k), rel_tol=1e-4) for k in
                       ("delta", "y_w", "beta"))
            print(f"  granshear fit on gravity_cells_top_{r.run}.csv: delta {fj['delta']:.3f}, "
                  f"y_w {fj['y_w']:.3f}, beta {fj['beta']:.3f}, alpha {fj['alpha']:.3f}, "
                  f"chi2/dof {fj['chi2_dof']:.2f}: {'same as the table' if same else 'DIFFERS'}")

print("\n## profiles V/U across the gap: top layer and the deepest slab "
      "(gravity_cells_profiles.csv)\n")
pr = pd.read_csv(v / "gravity_cells_profiles.csv")
for run, q in pr.groupby("run", sort=False):
    U = float(t[t.run == run].U.iloc[0])
    deep = [x for x in q.layer.unique() if x.startswith("depth")]
    deep = max(deep, key=lambda x: float(x.split()[1].split("-")[0])) if deep else None
    cols = ["top", "bulk"] + ([deep] if deep else [])
    print(f"{run} (U = {U:.3g}): y | " + " | ".join(f"V/U {c}" for c in cols))
    ys = sorted(q.y.unique())
    for y in ys:
        vals = []
        for c in cols:
            z = q[(q.layer == c) & (q.y == y)]
            vals.append(f"{z.V.iloc[0] / U:.3f} +- {z.V_err.iloc[0] / U:.3f}" if len(z) and
                        math.isfinite(z.V.iloc[0]) else "-")
        print(f"  {y:5.1f} | " + " | ".join(vals))

try:
    fl = meta("gravity_cells_fluidity.csv")
except FileNotFoundError:
    fl = None
if fl:
    print("\n## fluidity (gravity_cells_fluidity.csv)\n")
    print("| run | bulk bins | phi | sd ln g | sd ln(g d/dv) | median g d/dv "
          "| F at phi 0.55 / 0.60 (line) | c in F ~ p^c | k in g ~ dv^k |")
    print("|---|---|---|---|---|---|---|---|---|")
    for run, z in fl["zhang_kamrin"].items():
        if "error" in z:
            print(f"| {run} | {z['error']} |")
            continue
        L = z["F_line"]
        print(f"| {run} | {z['bins']} | {z['phi_range'][0]:.3f}-{z['phi_range'][1]:.3f} | "
              f"{z['spread_ln_g']:.2f} | {z['spread_ln_F']:.2f} | {z['median_F']:.2f} | "
              f"{L['F_at_phi_0.55']:.2f} / {L['F_at_phi_0.60']:.2f} | "
              f"{z['pressure_exponent']:.2f} +- {z['pressure_exponent_err']:.2f} | "
              f"{z['g_vs_dv_exponent']:.2f} +- {z['g_vs_dv_exponent_err']:.2f} |")
    ff = pd.read_csv(v / "gravity_cells_fluidity.csv")
    if "mu" in ff and "bulk" in ff:
        for run, z in ff[ff["bulk"].astype(bool)].groupby("run", sort=False):
            print(f"  {run}: bulk mu {z['mu'].min():.3f}-{z['mu'].max():.3f} "
                  f"({int((z['mu'] < 0.382).sum())} of {len(z)} below mu_s = 0.382)")
    print("weight check:", json.dumps(fl["weight_check"]))

print("\n## finite size (gravity_finite_size.csv)\n")
fs = pd.read_csv(v / "gravity_finite_size.csv")
fside = meta("gravity_finite_size.csv")
print("| run | grains | lx (d) | filled height (d) | seed | k_n | layer | F_s/F_n "
      "| lambda_V (d) | lambda_T (d) | steady (segments) | surface (d) | max overlap (d) "
      "| wall-clock (s) |")
print("|" + "---|" * 14)
for r in fs.itertuples():
    print(f"| {r.run} | {r.n_grains} | {r.lx:g} | {r.fill_height:g} | {r.seed} | {r.k_n:.3g} | "
          f"{r.layer} | {r.friction:.3f} +- {r.friction_err_blocks:.3f} | "
          f"{pm(r.lambda_V, r.lambda_V_err)} | {pm(r.lambda_T, r.lambda_T_err)} | "
          f"{'yes' if r.steady else 'no'} ({r.shear_segments}) | {r.surface_height:.2f} | "
          f"{r.max_overlap:.1e} | {r.wallclock_s:.0f} |")
for layer, summ in fside["summary"].items():
    for q, s in summ.items():
        others = "; ".join(f"{k} {100 * o['relative']:+.1f}% ({o['sigma']:+.1f} sigma"
                           f"{'' if o.get('admitted', True) else ', left out'})"
                           for k, o in s["others"].items())
        print(f"- {layer} {q}: base {s['base_run']} {s['base']:.3f} +- {s['base_err']:.3f}; "
              f"{others}; quoted {100 * s['finite_size_error_relative']:.1f}% "
              f"(all runs {100 * s.get('finite_size_error_relative_all', math.nan):.1f}%, "
              f"excluded {s.get('excluded')})")
for layer, pairs in fside.get("same_cell", {}).items():
    for key, p in pairs.items():
        print(f"- same cell, {layer}, {key} (differ in {p['differ_in']}, {p['n_grains']} grains, "
              f"both admitted: {p['admitted']}): " + ", ".join(
                  f"{q} {p[q]['a']:.3f} -> {p[q]['b']:.3f} ({100 * p[q]['relative']:+.1f}%, "
                  f"{p[q]['sigma']:+.1f} sigma)" for q in ("friction", "lambda_V", "lambda_T")))
