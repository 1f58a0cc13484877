"""The order decision under blur: main's order test against each order's own pair fit.

THE RULE is docs/validation/camera_order_rule.md (committed before any movie was
measured; docs/validation.md Sec. 10 (q)).  In short: each movie's first 200 frames
tracked with ``refine="occlusion"`` twice, ``order_test="fixed"`` (main's) and
``"refit"``; ``compare_camera`` at the stride nearest 1 tau, ``noise_source="ep"``,
``min_steps`` 1000; ``E`` = worst |camera / truth - 1| of ``dv_par``, ``dv_perp`` over
the checked bins, ``V`` = mean |``v_rel``| over them.  Known movies (H1, H4, Q1, Q4, P1,
P2): adopt ``refit`` if mean(E_fixed - E_refit) >= 1.0 point and mean(V_refit - V_fixed)
<= 0.3 points.  Blind (the lead's movies): confirmed if mean(E_fixed - E_refit) >= 0 and
mean(V_refit - V_fixed) <= 0.3 points.

    python benchmarks/camera_order_rule.py run OUT_DIR STAGE MOVIE.tif ...   (all steps)
    python benchmarks/camera_order_rule.py track LABEL MOVIE MODEL OUT.parquet [N_FRAMES]
    python benchmarks/camera_order_rule.py compare OUT_DIR LABEL:MOVIE:FIX:REFIT ...
        (FIX, REFIT: the two tracks' .parquet files)
    python benchmarks/camera_order_rule.py decide OUT_DIR STAGE TABLE.csv ...

STAGE is ``known`` (X = 1.0 point) or ``blind`` (X = 0).  Each movie needs its truth
(``<stem>.truth.csv`` or ``.csv.gz``) and sidecar beside it.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

import granshear.measure.occlusion as occ
from granshear.dem.camera import read_camera_geometry

sys.path.insert(0, str(Path(__file__).resolve().parent))
from camera_edge_rule import _truth, _values, compare_models, track_first_frames  # noqa: F401

N_FRAMES = 200
MODELS = ("fixed", "refit")
X_POINTS = {"known": 0.01, "blind": 0.0}   # mean E improvement required (fraction)
V_POINTS = 0.003                             # mean |v_rel| growth allowed (fraction)


def _use(model):
    """Make ``model`` the order test of every refine_occluded call of this process."""
    if model not in MODELS:
        raise SystemExit(f"model must be one of {MODELS}, got {model!r}")
    orig = getattr(occ.refine_occluded, "__wrapped__", occ.refine_occluded)
    occ.refine_occluded = functools.wraps(orig)(functools.partial(orig, order_test=model))


def _stride(movie):
    g = read_camera_geometry(movie)
    dt = float(g.get("frame_interval_tau") or g.get("frame_interval") or 0.0)
    return max(1, round(1.0 / dt)) if dt > 0 else 2


def track(label, movie, model, out, n_frames=N_FRAMES):
    _use(model)
    tracks, frames, chosen, cpu = track_first_frames(movie, n_frames)
    tracks.to_parquet(out)
    info = {"label": label, "movie": str(movie), "model": model, "frames": frames,
            "R": chosen.get("R"), "w": chosen.get("w"), "features": len(tracks),
            "cpu_s": cpu}
    Path(str(out) + ".json").write_text(json.dumps(info, indent=1) + "\n")
    print(json.dumps(info), flush=True)


def compare(out_dir, *specs):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for spec in specs:
        label, movie, fixed, refit = spec.split(":")
        tab = compare_models(label, movie, {"fixed": fixed, "refit": refit}, _stride(movie))
        p = out_dir / f"order_{label}.csv"
        tab.to_csv(p, index=False, float_format="%.5g")
        paths.append(p)
        print(f"{label}: {json.dumps(_summary(tab), default=float)}", flush=True)
    return paths


def _summary(tab):
    res = {}
    for m in MODELS:
        t = tab[tab.model == m]
        v = _values(t)
        vr = np.abs(t[t.v_checked.astype(bool)].v_rel.to_numpy(float))
        res[m] = {"E": float(v.max()) if v.size else np.nan,
                  "mean": float(v.mean()) if v.size else np.nan, "n": int(v.size),
                  "V": float(np.nanmean(vr)) if vr.size else np.nan}
    a = tab[(tab.model == "fixed") & tab.v_checked.astype(bool)].set_index(["movie", "y"])
    b = tab[(tab.model == "refit") & tab.v_checked.astype(bool)].set_index(["movie", "y"])
    j = a.index.intersection(b.index)
    d = np.abs(b.loc[j, "v_rel"] - a.loc[j, "v_rel"])
    res["v_change_max"] = float(d.max()) if len(d) else np.nan
    return res


def decide(out_dir, stage, *tables):
    if stage not in X_POINTS:
        raise SystemExit(f"stage must be one of {tuple(X_POINTS)}, got {stage!r}")
    tab = pd.concat([pd.read_csv(p) for p in tables], ignore_index=True)
    per = {m: _summary(tab[tab.movie == m]) for m in tab.movie.unique()}
    dE = float(np.mean([s["fixed"]["E"] - s["refit"]["E"] for s in per.values()]))
    dV = float(np.mean([s["refit"]["V"] - s["fixed"]["V"] for s in per.values()]))
    passed = dE >= X_POINTS[stage] - 1e-12 and dV <= V_POINTS + 1e-12
    res = {"stage": stage, "movies": list(per), "mean_E_improvement": dE,
           "required": X_POINTS[stage], "mean_V_growth": dV, "allowed": V_POINTS,
           "passed": bool(passed), "per_movie": per}
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / f"order_rule_{stage}.decision.json").write_text(
        json.dumps(res, indent=1, default=float) + "\n")
    print(json.dumps(res, indent=1, default=float))
    return res


def run(out_dir, stage, *movies):
    """Track every movie with both order tests (each in its own process), compare,
    decide."""
    import subprocess

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = []
    for movie in movies:
        label = Path(movie).stem
        pq = {m: out / f"{label}.{m}.parquet" for m in MODELS}
        for m, p in pq.items():
            if not p.exists():
                subprocess.run([sys.executable, __file__, "track", label, str(movie), m,
                                str(p)], check=True)
        specs.append(f"{label}:{movie}:{pq['fixed']}:{pq['refit']}")
    decide(out, stage, *compare(out, *specs))


if __name__ == "__main__":
    cmd = sys.argv[1]
    {"track": track, "compare": compare, "decide": decide, "run": run}[cmd](*sys.argv[2:])
