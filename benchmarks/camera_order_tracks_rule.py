"""The occlusion model's front/back order decided once per pair of tracks.

THE RULE is docs/validation/camera_order_tracks_rule.md (committed before any movie's
``E`` was measured; docs/validation.md Sec. 10 (u)).  Each movie's first 200 frames are
tracked with ``refine="occlusion"`` (main's per-frame order, the baseline); the
candidate is :func:`granshear.measure.occlusion_tracks.refine_along_tracks` on those
tracks (the order of each pair of tracks from the log-likelihood ratio of the two
orders summed over the frames the pair is close in, one occluder radius per grain,
every frame re-refined with both).  ``compare_camera`` at the stride nearest 1 tau,
``noise_source="ep"``, ``min_steps`` 1000.

    python benchmarks/camera_order_tracks_rule.py track MOVIE OUT_DIR [N_FRAMES [both]]
    python benchmarks/camera_order_tracks_rule.py second MOVIE OUT_DIR
    python benchmarks/camera_order_tracks_rule.py compare OUT_DIR MOVIE ...
    python benchmarks/camera_order_tracks_rule.py decide OUT_DIR STAGE ORDER_CSV ...
    python benchmarks/camera_order_tracks_rule.py steps OUT_DIR MOVIE ...  (diagnosis)
    python benchmarks/camera_order_tracks_rule.py synth OUT.csv  (synthetic diagnosis)
    python benchmarks/camera_order_tracks_rule.py run OUT_DIR STAGE MOVIE.tif ...  (all)

``track`` writes ``<stem>.base.parquet`` and ``<stem>.locate.json`` (the locate
parameters), ``second`` writes ``<stem>.tracks.parquet`` (the candidate) and
``<stem>.frame.parquet`` (the same second pass with each frame's own order: the
control), ``<stem>.orders.json`` (the decisions' statistics).  Each movie needs its
truth (``<stem>.truth.csv`` or ``.csv.gz``) and sidecar beside it.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_edge_rule import _values as _edge_values

from granshear.dem.camera import compare_camera, polar_geometry, read_camera_geometry
from granshear.measure.reading import open_movie
from granshear.measure.tracking import track_movie

N_FRAMES = 200


def _frames(movie, n):
    mv = open_movie(movie)
    arr = np.stack([np.asarray(mv[i]) for i in range(min(int(n), len(mv)))])
    mv.close()
    return arr


def track(movie, out_dir, n_frames=N_FRAMES, walls="inner"):
    """Main's pipeline on the first ``n_frames`` (the baseline, and the candidate's input);
    ``walls="both"``: a two-wall cell's ``gap`` from the sidecar too (its outer wall's
    grains left out of the locate parameters, as ``track --gap``; not the rule's
    protocol, a diagnosis)."""
    logging.disable(logging.WARNING)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(movie).stem
    c0 = time.process_time()
    g = read_camera_geometry(movie)
    k = float(g["px_per_d"])
    center, R = polar_geometry(g)
    arr = _frames(movie, n_frames)
    gap = None
    if walls == "both" and g.get("cell") == "two_wall":
        gap = float(g["gap_d"])
    tr = track_movie(arr, k, grain_diameter=k, center=center, inner_radius=R, progress=False,
                     refine="occlusion", gap=gap)
    tr.tracks.to_parquet(out / f"{stem}.base.parquet")
    info = {"movie": str(movie), "frames": int(arr.shape[0]), "gap_d": gap,
            "locate": asdict(tr.locate),
            "features": len(tr.tracks), "cpu_s": time.process_time() - c0}
    (out / f"{stem}.locate.json").write_text(json.dumps(info, indent=1, default=float) + "\n")
    print(json.dumps({k: v for k, v in info.items() if k != "locate"}), flush=True)


EVIDENCE = "fixed"   # the candidate's per-frame evidence (the rule's)
BLURRED = ("H1", "H4", "H7", "H9", "Q1", "Q4", "W1", "W3", "W4")
SHARP = ("H3", "H8", "Q2", "Q3")
X_POINTS = 0.01   # mean E improvement required over the blurred movies (fraction)
Y_POINTS = 0.02   # largest E growth allowed on any blurred (or blind) movie
Z_POINTS = 0.01   # largest E growth allowed on a sharp movie
V_POINTS = 0.003  # largest mean |v_rel| growth allowed (mean over the movies)


def second(movie, out_dir, evidence=EVIDENCE):
    """The candidate: the baseline's tracks re-refined with the orders along the tracks."""
    from granshear.measure.locate import LocateParameters
    from granshear.measure.occlusion_tracks import refine_along_tracks

    logging.disable(logging.WARNING)
    out = Path(out_dir)
    stem = Path(movie).stem
    info = json.loads((out / f"{stem}.locate.json").read_text())
    lp = LocateParameters(**info["locate"])
    base = pd.read_parquet(out / f"{stem}.base.parquet")
    arr = _frames(movie, int(base.frame.max()) + 1)
    c0 = time.process_time()
    res = refine_along_tracks(arr, base, lp, evidence=evidence, radii=False)
    cpu = time.process_time() - c0
    res.tracks.to_parquet(out / f"{stem}.tracks.parquet")
    res.per_frame.to_parquet(out / f"{stem}.frame.parquet")
    res.pairs.to_parquet(out / f"{stem}.pairs.parquet")
    d = res.diagnostics | {"movie": str(movie), "cpu_s": cpu, "base_cpu_s": info["cpu_s"]}
    (out / f"{stem}.orders.json").write_text(json.dumps(d, indent=1, default=float) + "\n")
    print(json.dumps(d, default=float), flush=True)


def _stride(movie):
    g = read_camera_geometry(movie)
    dt = float(g.get("frame_interval_tau") or g.get("frame_interval") or 0.0)
    return max(1, round(1.0 / dt)) if dt > 0 else 2


def _truth(movie, n_frames):
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    t = pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))
    return t[t.frame < n_frames].reset_index(drop=True)


MODELS = ("base", "tracks", "frame")


def compare(out_dir, *movies):
    """camera / truth of each movie's three track sets at the stride nearest 1 tau."""
    out = Path(out_dir)
    paths = []
    for movie in movies:
        stem = Path(movie).stem
        g = read_camera_geometry(movie)
        s = _stride(movie)
        tabs = []
        for m in MODELS:
            p = out / f"{stem}.{m}.parquet"
            if not p.exists():
                continue
            t = pd.read_parquet(p)
            truth = _truth(movie, int(t.frame.max()) + 1)
            r = compare_camera(movie, truth=truth, geometry=g, tracks=t, strides=(s,),
                               min_steps=1000, n_boot=50, noise_source="ep")
            tabs.append(r["table"].assign(movie=stem, model=m))
        tab = pd.concat(tabs, ignore_index=True)
        p = out / f"order_tracks_{stem}.csv"
        tab.to_csv(p, index=False, float_format="%.5g")
        paths.append(p)
        print(f"{stem}: {json.dumps(_summary(tab), default=float)}", flush=True)
    return paths


def _values(t):
    """camera_edge_rule's values over every checked bin (this rule, committed first,
    counts the two-wall cells' wall bins too)."""
    return _edge_values(t, y_max=np.inf)


def _summary(tab):
    res = {}
    for m in MODELS:
        t = tab[tab.model == m]
        if not len(t):
            continue
        v = _values(t)
        vr = np.abs(t[t.v_checked.astype(bool)].v_rel.to_numpy(float))
        res[m] = {"E": float(v.max()) if v.size else np.nan,
                  "mean": float(v.mean()) if v.size else np.nan, "n": int(v.size),
                  "V": float(np.nanmean(vr)) if vr.size else np.nan}
    return res


def decide(out_dir, stage, *tables):
    """The rule (docs/validation/camera_order_tracks_rule.md) on the compared tables."""
    if stage not in ("known", "blind"):
        raise SystemExit(f"stage must be 'known' or 'blind', got {stage!r}")
    tab = pd.concat([pd.read_csv(p) for p in tables], ignore_index=True)
    per = {m: _summary(tab[tab.movie == m]) for m in tab.movie.unique()}
    dE = {m: s["base"]["E"] - s["tracks"]["E"] for m, s in per.items()}
    dV = {m: s["tracks"]["V"] - s["base"]["V"] for m, s in per.items()}
    if stage == "known":
        blurred = [m for m in per if m in BLURRED]
        sharp = [m for m in per if m in SHARP]
        mean_dE = float(np.mean([dE[m] for m in blurred]))
        checks = {
            "mean_E_improvement_blurred": [mean_dE, ">=", X_POINTS, mean_dE >= X_POINTS],
            "worst_E_growth_blurred": [float(-min(dE[m] for m in blurred)), "<=", Y_POINTS,
                                       -min(dE[m] for m in blurred) <= Y_POINTS],
            "worst_E_growth_sharp": [float(-min(dE[m] for m in sharp)), "<=", Z_POINTS,
                                     -min(dE[m] for m in sharp) <= Z_POINTS],
        }
    else:
        mean_dE = float(np.mean(list(dE.values())))
        checks = {
            "mean_E_improvement": [mean_dE, ">=", 0.0, mean_dE >= 0.0],
            "worst_E_growth": [float(-min(dE.values())), "<=", Y_POINTS,
                               -min(dE.values()) <= Y_POINTS],
        }
    mV = float(np.mean(list(dV.values())))
    checks["mean_V_growth"] = [mV, "<=", V_POINTS, mV <= V_POINTS]
    passed = all(bool(c[3]) for c in checks.values())
    res = {"stage": stage, "movies": list(per), "checks": checks, "passed": bool(passed),
           "E_improvement": dE, "V_growth": dV, "per_movie": per}
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / f"order_tracks_rule_{stage}.decision.json").write_text(
        json.dumps(res, indent=1, default=lambda v: bool(v) if isinstance(v, np.bool_)
                   else float(v)) + "\n")
    print(json.dumps(res, indent=1, default=lambda v: bool(v) if isinstance(v, np.bool_)
                     else float(v)))
    return res


def steps(out_dir, *movies):
    """Diagnosis against the truth (not part of the rule): each located grain matched to
    the true grain under it (nearest within 0.3 d after the frame's median offset), and
    per class of the truth's ``visible`` (partly hidden < 0.95, whole) the camera's error
    variance and its step noise, var(camera step - true step) between consecutive frames
    of one track on one true grain, px^2, for the baseline, the control and the
    candidate."""
    from scipy.spatial import cKDTree

    out = Path(out_dir)
    rows = []
    for movie in movies:
        stem = Path(movie).stem
        k = float(read_camera_geometry(movie)["px_per_d"])
        tabs = {m: pd.read_parquet(out / f"{stem}.{m}.parquet") for m in MODELS
                if (out / f"{stem}.{m}.parquet").exists()}
        truth = _truth(movie, int(tabs["base"].frame.max()) + 1)
        by_f = {f: g for f, g in truth.groupby("frame")}
        for m, t in tabs.items():
            parts = []
            for f, g in t.groupby("frame"):
                T = by_f[f]
                tree = cKDTree(T[["x", "y"]].to_numpy())
                d, i = tree.query(g[["x", "y"]].to_numpy())
                ok = d < 0.3 * k
                ex = g.x.to_numpy() - T.x.to_numpy()[i]
                ey = g.y.to_numpy() - T.y.to_numpy()[i]
                ex -= np.median(ex[ok])
                ey -= np.median(ey[ok])
                parts.append(pd.DataFrame({
                    "frame": f, "particle": g.particle.to_numpy(),
                    "true": np.where(ok, T.particle.to_numpy()[i], -1), "ex": ex, "ey": ey,
                    "visible": T.visible.to_numpy()[i]})[ok])
            e = pd.concat(parts, ignore_index=True).sort_values(["particle", "frame"])
            prev = e.shift()
            same = ((prev.particle == e.particle) & (prev.true == e.true)
                    & (prev.frame == e.frame - 1))
            sx, sy = e.ex - prev.ex, e.ey - prev.ey
            for cls, sel in (("hidden", e.visible < 0.95), ("whole", e.visible >= 0.95)):
                q = same & sel
                rows.append({"movie": stem, "model": m, "class": cls,
                             "n_steps": int(q.sum()),
                             "step_noise_px2": float(np.mean(sx[q] ** 2 + sy[q] ** 2) / 2),
                             "error_rms_px": float(np.sqrt(np.mean(
                                 e.ex[sel] ** 2 + e.ey[sel] ** 2) / 2))})
        mine = pd.DataFrame([r for r in rows if r["movie"] == stem])
        mine.to_csv(out / f"order_tracks_steps_{stem}.csv", index=False, float_format="%.5g")
        print(mine.to_string(), flush=True)
    return pd.DataFrame(rows)


def synth(out_csv):
    """Diagnosis on synthetic blurred packed movies with known truth (the tests' movie,
    ``tests/measure/test_occlusion_tracks.py``: 64 grains, D = 10 px, 8 frames, fixed
    depths, 0.2 px jitter, polydispersity 0.1): main's per-frame pipeline, the control
    (each frame's own order from the same starts) and the orders along tracks, with the
    movie's radius right or 20 % too large, for both evidences and with or without the
    grains' own radii."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "measure"))
    from test_occlusion_tracks import _main, _model, _movie, _step_noise

    from granshear.measure.occlusion_tracks import refine_along_tracks

    def rms(tr, truth):
        T = np.array([truth[f][p] for f, p in zip(tr.frame, tr.particle)])
        inner = np.all((T[:, :2] > 8) & (T[:, :2] < 102), axis=1)
        return float(np.sqrt(np.mean((tr.x.to_numpy() - T[:, 0]) ** 2
                                     + (tr.y.to_numpy() - T[:, 1]) ** 2, where=inner)))

    rows = []
    for seed, blur, rf in [(1, 1.3, 1.0), (2, 1.3, 1.0), (4, 1.0, 1.0), (2, 1.3, 1.2),
                           (4, 1.0, 1.2), (3, 0.0, 1.0)]:
        frames, truth, tracks = _movie(np.random.default_rng(seed), blur, 8)
        kw = _model(blur, R=5.0 * rf)
        base = _main(frames, tracks, kw)
        row = {"seed": seed, "blur_px": blur, "R_over_true": rf}
        rows.append(row | {"model": "main", "step_noise_px2": _step_noise(base, truth),
                           "rms_px": rms(base, truth)})
        for ev in ("fixed", "refit"):
            for rad in (False, True):
                c0 = time.process_time()
                res = refine_along_tracks(frames, base, kw, evidence=ev, radii=rad)
                cpu = time.process_time() - c0
                if not rad:
                    rows.append(row | {"model": f"per-frame {ev}", "step_noise_px2":
                                       _step_noise(res.per_frame, truth),
                                       "rms_px": rms(res.per_frame, truth),
                                       "flip_rate": res.diagnostics["flip_rate"]})
                r = row | {"model": f"tracks {ev}" + (" radii" if rad else ""),
                           "step_noise_px2": _step_noise(res.tracks, truth),
                           "rms_px": rms(res.tracks, truth), "cpu_s": cpu}
                if rad:
                    own = res.radii != kw["occluder_radius"]
                    true_r = np.array([truth[0][p][3] for p in res.radii.index[own]])
                    r.update(n_radii=int(own.sum()),
                             radius_bias_px=float(np.mean(res.radii[own] - true_r)),
                             radius_corr=float(np.corrcoef(res.radii[own], true_r)[0, 1]))
                rows.append(r)
        print(pd.DataFrame(rows[-7:]).to_string(), flush=True)
    pd.DataFrame(rows).to_csv(out_csv, index=False, float_format="%.4g")


def run(out_dir, stage, *movies):
    """Track, re-refine (each in its own process), compare and decide."""
    import subprocess

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for movie in movies:
        stem = Path(movie).stem
        if not (out / f"{stem}.base.parquet").exists():
            subprocess.run([sys.executable, __file__, "track", str(movie), str(out)],
                           check=True)
        if not (out / f"{stem}.tracks.parquet").exists():
            subprocess.run([sys.executable, __file__, "second", str(movie), str(out)],
                           check=True)
    decide(out, stage, *compare(out, *movies))


if __name__ == "__main__":
    cmd = sys.argv[1]
    {"track": track, "second": second, "compare": compare, "decide": decide,
     "steps": steps, "synth": synth, "run": run}[cmd](*sys.argv[2:])
