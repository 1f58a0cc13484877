"""The occluder's edge on blurred cameras: the old edge-width grid against the new one.

THE RULE (written and committed by edge22 in session 22, before the new occlusion model
had tracked a frame of any movie and before the fresh cameras P1, P2 of /work/runs22/P
existed; docs/validation.md Sec. 10 (n)).

What was known when it was written.  On synthetic pairs (hard-edged lit discs, 10-12 px,
Gaussian blur sigma 0-1.6 px, the hidden grain 0.6-0.9 D behind its occluder, no noise;
/tmp/edge22/synth.py) the hidden grain's centre is biased by 0.3-0.6 px with the 1 px
edge of ``tests/measure/test_spot_error.py`` and by 0.01-0.03 px with a linear edge
whose variance is the blur's, w = (1 + 12 sigma^2)^1/2 px, wherever the pair's order is
found; the residual at the true positions is smallest there too (w = 4-5 px at sigma 1.3).
Where the order is not found (0.6 D at sigma >= 1.3, 0.8 D at 1.6, 10 px at 0.8 D) the
bias is 0.26-1.1 px for every w: not an edge error.  ``estimate_occlusion_model`` on the
movies' sample frames (the extended grid's residuals, no tracking; /tmp/edge22/
movies_rw.py): the old grid (w up to 0.3 D) chose its last point, 0.3 D, on H1, H4, Q1,
Q4 (3.0-3.6 px; the PSF-matched w is 3.6-5.0 px); with the grid extended to 0.5 D it
stays at 0.3 D on H1, H4, Q1 and goes to 0.4 D on Q4; the residual's minimum in w is
shallow (0.3-0.8 % of the residual over +-0.1 D).

The candidate (``new``): ``EDGE_GRID`` extended to 0.5 D and ``w`` placed at the vertex
of the parabola through the residuals of the grid's best ``w`` and its neighbours
(``occlusion._edge_vertex``).  ``old``: the grid of before (0.05-0.3 D), its best point.
Both are run by this script from the same code (``old`` restores the old grid and choice).

The measure.  Each movie's first 700 frames (200: amendments 2, 3) (the same array for both),
tracked with
``track_movie(refine="occlusion")`` and the sidecar's geometry (``center``,
``inner_radius``, ``grain_diameter`` = px per d), then ``compare_camera`` at stride 2
(about 1 tau on these movies), ``noise_source="ep"``, ``min_steps`` 1000, ``n_boot``
50, the truth restricted to the same frames.  ``E`` = the largest |camera / truth - 1| of
``dv_par`` and ``dv_perp`` over the checked bins (bins with >= 1000 steps; unresolved:
100 %), ``mean`` their mean.  A movie whose chosen (R, w) and template are the same for
both needs no second tracking (its tracks are identical).

Stage 1, known: H1 (12 px/d, blur 1.3 px) and H4 (10 px/d, blur 1.0 px), and the sharp H3
(14 px/d, blur 0.9 px).  Passes if, pooled over H1 and H4, ``E`` and ``mean`` are both
smaller with ``new``, and H3's ``E`` is not larger by more than 1 point.

Stage 2, blind: the fresh P1 and P2 (opened only after this file is committed and stage 1
has its numbers), the same measure.  ``new`` is ADOPTED (stays in the code) only if stage
1 passed and, pooled over P1 and P2, ``E`` and ``mean`` are both not larger with
``new``.  Otherwise the old grid is restored and the measurement reported.  The mean
velocity is reported (largest |v_rel| change over checked bins), not a criterion.
Whatever stage 2 says is reported; nothing is retuned after P is seen.

AMENDMENT (21:05 UTC, before any track of the new model had finished and before any number
of stage 1 or 2 existed): the machine's load (7-8 on 2 cores) would leave stage 2 no time
after stage 1, so P1 and P2 are tracked (old and new) while stage 1 runs; their tables are
compared and read only after stage 1's decision is written.  The rule is unchanged.
AMENDMENT 2 (21:07 UTC, no track finished, no number): at 8 % of a core per job the 700
frames would not be done by the deadline; every movie is tracked on its first 300 frames
(the same array for old and new, ``N_FRAMES``), all ten jobs at once.
AMENDMENT 3 (21:08 UTC, no track finished, no number): 4 % of a core per job; 200 frames.

RESULT (after both stages): stage 1 failed (H1, H4: E 13.2 -> 12.2 %, mean 4.87 -> 5.07 %),
stage 2 failed (P1, P2: E 7.7 -> 9.3 %, mean 2.70 -> 3.75 %): the candidate is not adopted
and ``occlusion.py`` is back to the old grid.  The candidate is commit 72efac6's (226b031
before the rebase on main)
``occlusion.py`` (``_edge_vertex``); to rerun ``new``, check that file out first (this
script's ``new`` uses the code as it is).

    python benchmarks/camera_edge_rule.py track LABEL MOVIE MODEL OUT.parquet [N_FRAMES]
    python benchmarks/camera_edge_rule.py compare OUT_DIR LABEL:MOVIE:OLD.parquet:NEW.parquet ...
    python benchmarks/camera_edge_rule.py decide OUT_DIR STAGE TABLE.csv ...
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import granshear.measure.occlusion as occ
from granshear.dem.camera import compare_camera, polar_geometry, read_camera_geometry
from granshear.measure.reading import open_movie
from granshear.measure.tracking import track_movie

OLD_GRID = (0.05, 0.1, 0.2, 0.3)
N_FRAMES = 200
STRIDE = 2


def _use(model):
    """Set the occlusion model's edge grid and choice to ``old`` or ``new``."""
    if model == "old" and hasattr(occ, "_edge_vertex"):
        occ.EDGE_GRID = OLD_GRID
        occ._edge_vertex = lambda grid, fr: min(OLD_GRID, key=lambda w: grid[(fr, w)])
    elif model != "new":
        raise SystemExit(f"model must be old or new, got {model!r}")


def track_first_frames(movie, n_frames):
    """Track the movie's first ``n_frames`` frames with ``refine="occlusion"`` and the
    sidecar's geometry; return the tracks, the frame count, the occlusion model chosen
    (``R``, ``w``, ``info``) and the CPU seconds.  Shared with camera_order_rule.py."""
    logging.disable(logging.WARNING)
    chosen = {}
    orig = occ.estimate_occlusion_model

    def spy(*a, **k):
        r = orig(*a, **k)
        chosen.update(R=float(r[1]), w=float(r[2]), info=r[3])
        return r

    occ.estimate_occlusion_model = spy
    try:
        c0 = time.process_time()
        g = read_camera_geometry(movie)
        k = float(g["px_per_d"])
        center, R = polar_geometry(g)
        mv = open_movie(movie)
        arr = np.stack([np.asarray(mv[i]) for i in range(min(int(n_frames), len(mv)))])
        tr = track_movie(arr, k, grain_diameter=k, center=center, inner_radius=R,
                         progress=False, refine="occlusion")
        cpu = time.process_time() - c0
    finally:
        occ.estimate_occlusion_model = orig
    return tr.tracks, int(arr.shape[0]), chosen, cpu


def track(label, movie, model, out, n_frames=N_FRAMES):
    _use(model)
    tracks, frames, chosen, cpu = track_first_frames(movie, n_frames)
    tracks.to_parquet(out)
    info = {"label": label, "movie": str(movie), "model": model, "frames": frames,
            "R": chosen.get("R"), "w": chosen.get("w"), "edge_info": chosen.get("info"),
            "features": len(tracks), "cpu_s": cpu}
    Path(str(out) + ".json").write_text(json.dumps(info, indent=1, default=float) + "\n")
    print(json.dumps({q: v for q, v in info.items() if q != "edge_info"}), flush=True)


def _truth(movie, n_frames):
    """The movie's true positions (``<stem>.truth.csv`` or ``.csv.gz``) on its first
    ``n_frames`` frames."""
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    t = pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))
    return t[t.frame < n_frames].reset_index(drop=True)


def compare_models(label, movie, paths, stride):
    """One table of ``compare_camera`` (``noise_source="ep"``, ``min_steps`` 1000,
    ``n_boot`` 50) per model's tracks, ``paths`` = {model: parquet}, stacked with the
    columns ``movie`` and ``model``.  Shared with camera_order_rule.py."""
    g = read_camera_geometry(movie)
    tabs = []
    for model, path in paths.items():
        t = pd.read_parquet(path)
        truth = _truth(movie, int(t.frame.max()) + 1)
        r = compare_camera(movie, truth=truth, geometry=g, tracks=t, strides=(stride,),
                           min_steps=1000, n_boot=50, noise_source="ep")
        tabs.append(r["table"].assign(movie=label, model=model))
    return pd.concat(tabs, ignore_index=True)


def compare(out_dir, *specs):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for spec in specs:
        label, movie, old, new = spec.split(":")
        tab = compare_models(label, movie, {"old": old, "new": new}, STRIDE)
        tab.to_csv(out_dir / f"edge_{label}.csv", index=False, float_format="%.5g")
        print(f"{label}: {_summary(tab)}", flush=True)


#: E is over the bins 0.5-6.5 d (docs/validation.md): the outer wall's bin 7-8 d, which
#: compare_camera also makes where the recorded gap is a hair short of 8 d (gap_bins),
#: is left out.  (The committed tables' P1 and P2, recorded at >= 8 d, had it in.)
E_Y_MAX = 7.0


def _values(t, y_max=E_Y_MAX):
    """|camera / truth - 1| of dv_par and dv_perp over the checked bins below ``y_max``
    (an unresolved one: 1)."""
    out = []
    t = t[t["y"] < y_max]
    for q in ("dv_par", "dv_perp"):
        c = t[t[f"{q}_checked"].astype(bool)]
        e = np.abs(c[f"{q}_rel"].to_numpy(float))
        out += list(np.where(np.isfinite(e), e, 1.0))
    return np.array(out)


def _summary(tab):
    res = {}
    for m in ("old", "new"):
        v = _values(tab[tab.model == m])
        res[m] = {"E": float(v.max()) if v.size else np.nan,
                  "mean": float(v.mean()) if v.size else np.nan, "n": int(v.size)}
    a = tab[(tab.model == "old") & tab.v_checked.astype(bool)].set_index(["movie", "y"])
    b = tab[(tab.model == "new") & tab.v_checked.astype(bool)].set_index(["movie", "y"])
    j = a.index.intersection(b.index)
    d = np.abs(b.loc[j, "v_rel"]) - np.abs(a.loc[j, "v_rel"])
    res["v_abs_change_max"] = float(d.max()) if len(d) else np.nan
    return res


def decide(out_dir, stage, *tables):
    tab = pd.concat([pd.read_csv(p) for p in tables], ignore_index=True)
    res = {"stage": stage}
    if stage == "stage1":
        blur = tab[tab.movie.isin(["H1", "H4"])]
        s, h3 = _summary(blur), _summary(tab[tab.movie == "H3"])
        passed = (s["new"]["E"] < s["old"]["E"] and s["new"]["mean"] < s["old"]["mean"]
                  and h3["new"]["E"] <= h3["old"]["E"] + 0.01)
        res.update(blurred=s, H3=h3)
    else:
        s = _summary(tab)
        passed = s["new"]["E"] <= s["old"]["E"] and s["new"]["mean"] <= s["old"]["mean"]
        res.update(blind=s)
    res["per_movie"] = {m: _summary(tab[tab.movie == m]) for m in tab.movie.unique()}
    res["passed"] = bool(passed)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / f"edge_rule_{stage}.decision.json").write_text(
        json.dumps(res, indent=1, default=float) + "\n")
    print(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    cmd = sys.argv[1]
    {"track": track, "compare": compare, "decide": decide}[cmd](*sys.argv[2:])
