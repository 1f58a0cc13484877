"""The pipeline's defaults on long movies: refinement x noise correction, re-decided.

THE RULE (written and committed before any of the twelve combinations below was
measured and before the confirmation movies H4, H5 were opened; docs/validation.md
Sec. 10 (k)).  The parts marked (lead) were fixed by the lead engineer before the task.

Why again.  The noise correction's default (``noise_source="auto"``: a bin's own lag
estimate where its bootstrap error is below 25 % of its value, else ``ep``; Sec. 10 (d))
was decided on movies of 60-300 frames, before ``max_ep`` existed.  On movies of
1500-2550 frames the lag estimate is *precise* in the slow bins, so ``auto`` uses it
there, but it is *biased* where grains cage (``2 s^2 (1 - rho)^3``, Sec. 10 (d));
precision is not accuracy.  Sec. 10 (j) found, after the fact, that with ``ep`` instead
of ``auto`` the occlusion refinement beats ``fit`` on all three held-out movies H1-H3.

Candidates (lead): ``refine`` in {``fit``, ``occlusion``, ``auto``} x ``noise_source`` in
{``auto``, ``ep``, ``lag``, ``uncorrelated``}: twelve.  ``auto`` refine is, per movie, the
choice the committed S rule of Sec. 10 (j) makes (its tables,
``camera_refine_choice_training.csv`` / ``_holdout.csv``, the block decision ``auto``
makes from the movie: B -> ``fit``, A, C, the clip, L, R16, H1, H2, H3 -> ``occlusion``;
for H4, H5 and the demo's synthetic movie computed here with
:func:`granshear.measure.choice.choose_refinement` on the two refinements' whole tracks,
which gave the block's decision on all nine movies of (j)).  The current default is
(``fit``, ``auto``).

Score (lead).  KNOWN movies A, B, C, the clip, L, R16, H1, H2, H3, each at its ~1 tau
stride and at twice it (~2 tau): A 10, 20; B 5, 10; C 3, 6; the clip 2, 4; L 5, 10;
R16 2, 4; H1-H3 2, 4.  Per candidate, ``compare_camera`` (``min_steps`` 1000, ``n_boot``
50, the movie's sidecar geometry, no wall margin, the tracks given), and ``E`` = the
largest ``|camera / truth - 1|`` of ``dv_par`` and ``dv_perp`` over every checked value of
every known movie and both strides (a checked value the correction left unresolved
counts as 100 %); ``mean`` = the mean of the same values.

Out (lead), before ranking:
* the demo's synthetic movie (``granshear demo``'s ``tracks.csv`` for ``fit``; the
  occlusion tracks of Sec. 10 (i) for ``occlusion``; ``auto`` refine: the choice
  ``choose_refinement`` makes on the two), profiled and fitted as ``granshear demo``
  does with the candidate's ``--noise-source``, misses chi2/dof <= 2 or has a residual
  beyond 3 sigma;
* on L or on R16, the candidate's largest ``|v_rel|`` over the checked bins (both
  strides) exceeds that of (``fit``, ``auto``) by more than 1 point.

Winner (lead): the smallest ``E``; the candidates within 2 points of the smallest are
ranked by ``mean``.

Confirmation (lead), on two FRESH movies nobody has looked at (H4, H5, tracked with both
refinements by the lead's queue), at stride 2 (~1 tau): ``E`` as above on that movie and
stride alone.  The winner becomes the default only if on H4 and on H5 its ``E`` is not
larger than that of (``fit``, ``auto``).  Otherwise the defaults stay, and the numbers
are reported.  If the winner is (``fit``, ``auto``) the defaults stay.  Nothing is
retuned after H4, H5 are seen.

Diagnostic columns (no condition reads them): per bin the noise source each candidate
used (``lag_bin``: 1 where the bin's own lag estimate was used), and ``noise2_par`` /
``noise2_perp`` = raw^2 - corrected^2 of each fluctuation (d^2 per frame interval^2 in
the table's speed unit), i.e. what the correction subtracted where the bin is resolved.

    python benchmarks/camera_pipeline_rule.py OUT_DIR DEMO_FIT DEMO_OCCL \
        LABEL:MOVIE:FIT:OCCL:STRIDES:AUTO [...]            # score the known movies
    python benchmarks/camera_pipeline_rule.py --confirm OUT_DIR \
        LABEL:MOVIE:FIT:OCCL:STRIDE:AUTO [...]              # H4, H5 (after the rule)

``DEMO_FIT`` / ``DEMO_OCCL``: folders with ``tracks.csv`` and ``prescribed_profiles.csv``
(``granshear demo --out``).  ``STRIDES`` e.g. ``10,20``; ``AUTO`` = ``fit``,
``occlusion`` or ``-`` (computed here with ``choose_refinement``).  Writes
``OUT_DIR/pipeline_rule.csv`` (every candidate, movie, stride, bin), ``_summary.csv``
(per candidate: ``E``, mean, worst value, the two exclusions, rank), ``_demo.json``,
``_decision.json``; ``--confirm``: ``confirm.csv``, ``confirm_summary.csv``,
``confirm_decision.json`` (reads ``_summary.csv`` for the winner).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from granshear.dem.camera import compare_camera, read_camera_geometry
from granshear.measure.choice import choose_refinement
from granshear.measure.flowfield import FlowGeometry

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import _read, _truth  # noqa: E402

REFINES = ("fit", "occlusion", "auto")
NOISES = ("auto", "ep", "lag", "uncorrelated")
CURRENT = ("fit", "auto")
MIN_STEPS = 1000
N_BOOT = 50
TIE = 0.02          # E within 2 points: ranked by the mean
V_MARGIN = 0.01     # L / R16: largest |v_rel| may exceed (fit, auto)'s by 1 point
V_MOVIES = ("L", "R16")


def _auto_choice(tf, to, center, inner_radius, D):
    geo = FlowGeometry(kind="circular", center=tuple(center), inner_radius=float(inner_radius))
    return choose_refinement(tf, to, geo, grain_diameter=D)


def movie_rows(label, movie, fit, occ, strides, auto):
    """Every refinement x noise correction on one movie: compare_camera's table, tagged."""
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    truth = _truth(movie)
    tracks = {"fit": _read(fit), "occlusion": _read(occ)}
    info = {"movie": label, "frames": int(truth["frame"].nunique()),
            "frame_interval_tau": float(g["frame_interval_tau"])}
    if auto == "-":
        c = _auto_choice(tracks["fit"], tracks["occlusion"], g["center_px"],
                         g["inner_radius_px"], D)
        auto = c.choice
        info.update(S=c.statistic, S_err=c.statistic_err, shift_d=c.median_shift_px / D)
    info["auto_refine"] = auto
    rows = []
    for ref in ("fit", "occlusion"):
        for ns in NOISES:
            c0 = time.process_time()
            r = compare_camera(movie, truth=truth, geometry=g, tracks=tracks[ref],
                               strides=strides, min_steps=MIN_STEPS, n_boot=N_BOOT,
                               noise_source=ns)
            t = r["table"].copy()
            t["interval_tau"] = t["stride"] * float(g["frame_interval_tau"])
            src = {s: r["noise"][s].get("source_per_bin") for s in r["noise"]}
            t["lag_bin"] = [np.nan if src.get(s) is None or i >= len(src[s]) else
                            float(src[s][i] == "lag")
                            for s, i in zip(t["stride"], (t["y"] - 0.5).astype(int))]
            for q in ("dv_par", "dv_perp"):
                raw = {s: r["camera"][s].table.set_index("y")[f"{q}_raw"] for s in r["camera"]}
                t[f"{q}_raw"] = [raw[s].get(y, np.nan) for s, y in zip(t["stride"], t["y"])]
                t[f"noise2_{q.split('_')[1]}"] = t[f"{q}_raw"] ** 2 - t[f"{q}_camera"] ** 2
            for refine in (ref, "auto") if ref == auto else (ref,):
                rows.append(t.assign(movie=label, refine=refine, noise=ns, tracks=ref))
            print(f"  {label} {ref} {ns}: {time.process_time() - c0:.1f} s", flush=True)
    return pd.concat(rows, ignore_index=True), info


def _values(t):
    """|camera / truth - 1| of dv_par, dv_perp over the checked values (unresolved: 1)."""
    out = []
    for q in ("dv_par", "dv_perp"):
        c = t[t[f"{q}_checked"]]
        e = np.abs(c[f"{q}_rel"].to_numpy(float))
        e = np.where(np.isfinite(e), e, 1.0)
        out += [(v, m, s, y, q) for v, m, s, y in zip(e, c["movie"], c["interval_tau"], c["y"])]
    return out


def _max_v(t):
    c = t[t["v_checked"]]
    return float(np.nanmax(np.abs(c["v_rel"]))) if len(c) else np.nan


def demo_fits(demo_fit, demo_occ, auto):
    """Each candidate on the demo's synthetic movie: profiles + fit as ``granshear demo``."""
    import tempfile

    from granshear.cli import main

    out = {"auto_refine": auto}
    dirs = {"fit": Path(demo_fit), "occlusion": Path(demo_occ)}
    geo = ["--center", "160.0", "-24.0", "--inner-radius", "80.0", "--grain-diameter", "12.0"]
    with tempfile.TemporaryDirectory() as tmp:
        for ref in ("fit", "occlusion"):
            presc = pd.read_csv(dirs[ref] / "prescribed_profiles.csv")
            for ns in NOISES:
                prof, fit = Path(tmp) / f"{ref}_{ns}.csv", Path(tmp) / f"{ref}_{ns}.json"
                assert main(["profiles", str(dirs[ref] / "tracks.csv"), *geo, "--y-max", "16",
                             "--noise-source", ns, "-o", str(prof), "--no-progress"]) == 0
                assert main(["fit", str(prof), "--height", "16", "-o", str(fit)]) == 0
                f = json.loads(fit.read_text())
                p = pd.read_csv(prof).merge(presc[["y", "dv_par", "dv_perp"]], on="y",
                                            suffixes=("", "_true"))
                res = np.r_[f["residuals"]["v"], f["residuals"]["dv"]]
                d = {"chi2_dof": f["chi2_dof"], "delta": f["delta"],
                     "delta_err": f["stderr"]["delta"], "beta": f["beta"],
                     "beta_err": f["stderr"]["beta"], "y_w": f["y_w"],
                     "max_abs_residual_sigma": float(np.nanmax(np.abs(res))),
                     "dv_par_rel": [round(v, 4) for v in p.dv_par / p.dv_par_true - 1],
                     "dv_perp_rel": [round(v, 4) for v in p.dv_perp / p.dv_perp_true - 1]}
                d["targets_met"] = bool(d["chi2_dof"] <= 2 and d["max_abs_residual_sigma"] <= 3)
                for refine in (ref, "auto") if ref == auto else (ref,):
                    out[f"{refine}/{ns}"] = d
    return out


def summarize(tab, demo):
    rows = []
    for ref in REFINES:
        for ns in NOISES:
            t = tab[(tab.refine == ref) & (tab.noise == ns)]
            vals = _values(t)
            e = np.array([v[0] for v in vals])
            w = vals[int(np.argmax(e))]
            row = {"refine": ref, "noise": ns, "E": e.max(), "mean": e.mean(),
                   "n_values": e.size, "n_unresolved": int(sum(
                       (~np.isfinite(t.loc[t[f"{q}_checked"], f"{q}_rel"])).sum()
                       for q in ("dv_par", "dv_perp"))),
                   "n_beyond_5pct": int((e > 0.05).sum()),
                   "worst": f"{w[1]} {w[2]:.3g} tau {w[4]} {w[3]:g} d",
                   "demo_targets_met": demo[f"{ref}/{ns}"]["targets_met"],
                   "demo_chi2_dof": demo[f"{ref}/{ns}"]["chi2_dof"],
                   "demo_max_residual_sigma": demo[f"{ref}/{ns}"]["max_abs_residual_sigma"]}
            for m in V_MOVIES:
                row[f"max_abs_v_rel_{m}"] = _max_v(t[t.movie == m])
            rows.append(row)
    s = pd.DataFrame(rows)
    cur = s[(s.refine == CURRENT[0]) & (s.noise == CURRENT[1])].iloc[0]
    v_out = np.zeros(len(s), bool)
    for m in V_MOVIES:
        v_out |= s[f"max_abs_v_rel_{m}"].to_numpy() > cur[f"max_abs_v_rel_{m}"] + V_MARGIN
    s["out_v"] = v_out
    s["out_demo"] = ~s["demo_targets_met"].astype(bool)
    ok = s[~s.out_v & ~s.out_demo]
    near = ok[ok.E <= ok.E.min() + TIE].sort_values("mean")
    s["rank"] = np.nan
    order = list(near.index) + list(ok.drop(near.index).sort_values(["E", "mean"]).index)
    s.loc[order, "rank"] = np.arange(1, len(order) + 1)
    s["winner"] = s.index == near.index[0]
    return s


def main(out_dir, demo_fit, demo_occ, *specs):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tabs, infos = [], []
    for spec in specs:
        label, movie, fit, occ, strides, auto = spec.split(":")
        t, info = movie_rows(label, movie, fit, occ, tuple(int(v) for v in strides.split(",")),
                             auto)
        tabs.append(t)
        infos.append(info)
        print("done", label, json.dumps(info), flush=True)
    tab = pd.concat(tabs, ignore_index=True)
    tab.to_csv(out_dir / "pipeline_rule.csv", index=False, float_format="%.5g")
    # the demo: auto refine from its own two tracks
    geo_demo = ((160.0, -24.0), 80.0, 12.0)
    dfit = pd.read_csv(Path(demo_fit) / "tracks.csv")
    docc = pd.read_csv(Path(demo_occ) / "tracks.csv")
    c = _auto_choice(dfit, docc, *geo_demo)
    demo = demo_fits(demo_fit, demo_occ, c.choice)
    demo["auto_S"], demo["auto_shift_d"] = c.statistic, c.median_shift_px / 12.0
    (out_dir / "pipeline_rule_demo.json").write_text(json.dumps(demo, indent=1) + "\n")
    s = summarize(tab, demo)
    s.to_csv(out_dir / "pipeline_rule_summary.csv", index=False, float_format="%.4g")
    w = s[s.winner].iloc[0]
    dec = {"winner": [w.refine, w.noise], "E": w.E, "mean": w["mean"], "movies": infos,
           "current": list(CURRENT)}
    (out_dir / "pipeline_rule_decision.json").write_text(json.dumps(dec, indent=1) + "\n")
    pd.set_option("display.width", 250)
    print(s.to_string())


def confirm(out_dir, *specs):
    """H4, H5 at ~1 tau: the winner against (fit, auto)."""
    out_dir = Path(out_dir)
    s = pd.read_csv(out_dir / "pipeline_rule_summary.csv")
    w = s[s.winner].iloc[0]
    winner = (w.refine, w.noise)
    tabs, infos, rows = [], [], []
    for spec in specs:
        label, movie, fit, occ, stride, auto = spec.split(":")
        t, info = movie_rows(label, movie, fit, occ, (int(stride),), auto)
        tabs.append(t)
        infos.append(info)
        for ref in REFINES:
            for ns in NOISES:
                vals = _values(t[(t.refine == ref) & (t.noise == ns)])
                e = np.array([v[0] for v in vals])
                rows.append({"movie": label, "refine": ref, "noise": ns, "E": e.max(),
                             "mean": e.mean(), "n_values": e.size,
                             "winner": (ref, ns) == winner, "current": (ref, ns) == CURRENT})
        print("done", label, json.dumps(info), flush=True)
    pd.concat(tabs, ignore_index=True).to_csv(out_dir / "confirm.csv", index=False,
                                              float_format="%.5g")
    c = pd.DataFrame(rows)
    c.to_csv(out_dir / "confirm_summary.csv", index=False, float_format="%.4g")
    checks = {}
    for label in c.movie.unique():
        m = c[c.movie == label]
        ew = float(m[m.winner].E.iloc[0])
        ec = float(m[m.current].E.iloc[0])
        checks[label] = {"E_winner": ew, "E_current": ec, "not_larger": bool(ew <= ec)}
    adopt = winner != CURRENT and all(v["not_larger"] for v in checks.values())
    dec = {"winner": list(winner), "current": list(CURRENT), "checks": checks,
           "movies": infos, "adopted": bool(adopt)}
    (out_dir / "confirm_decision.json").write_text(json.dumps(dec, indent=1) + "\n")
    print(json.dumps(dec, indent=1))


if __name__ == "__main__":
    if sys.argv[1] == "--confirm":
        confirm(*sys.argv[2:])
    else:
        main(*sys.argv[1:])
