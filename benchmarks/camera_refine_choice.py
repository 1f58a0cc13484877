"""``--refine auto``: fit or occlusion chosen from the movie alone.  The rule, then the test.

THE RULE (written and committed before any held-out movie was opened; docs/validation.md
Sec. 10 (j)).  Nothing in it reads the truth, the renderer's parameters or anything a
user would not have: the movie, ``--diameter`` and the cell geometry a user gives (or
the flow linker estimates).

Statistic (:func:`granshear.measure.choice.choose_refinement`).  The same consecutive
frames are tracked with ``refine="fit"`` and ``refine="occlusion"``.  For the steps
between consecutive frames (stride 1, where the localization noise weighs most), in
bins of the distance from the wall one grain diameter wide, for the along-flow
component (variance about the bin's least-squares line) and the across-flow one, with
the steps whose end has ``ep`` > 0.1 d or not finite left out (``max_ep``):

    Delta_{b,q} = ([var(occ) - <2 ep^2>_occ] - [var(fit) - <2 ep^2>_fit]) / var(fit)

(the noise-corrected step variance of ``occlusion`` minus that of ``fit``, over
``fit``'s raw step variance; both see the same grains in the same frames, so the true
steps cancel and what is left is the difference of the noise each refinement leaves
beyond its own ``ep``, plus ``fit``'s short steps, a few per cent at most).
``S`` = mean of Delta over every bin with >= 200 steps in both tables and both
components; error: block bootstrap over frames (10 blocks, 200 replicates, the same
blocks for both tables).  Second number: ``shift`` = the median distance between a
feature's two refined positions (first 20 frames), in grain diameters.

Decision.  ``fit`` if ``shift`` < 0.005 d (the two agree: spots that never hide;
training: the demo's Gaussian spots 0.0013 d, the DEM movies 0.015-0.024 d); else
``fit`` if ``S`` > +0.10 (occlusion leaves more noise than its ``ep`` says; training: B
+0.151 +- 0.012, the highest of the others the clip +0.029 +- 0.007 and the demo
+0.032); else ``occlusion`` (training: A -0.38, C -0.44, L -0.32, R16 -0.33, the clip
+0.03).  ``granshear track --refine auto`` computes it on a block of N = min(n, max(20,
min(40, n // 5))) consecutive frames from the middle of the movie (training, blocks of
20 and 40 frames: the same decisions, S within 0.04 of the whole movie's except the
demo's, which the ``shift`` decides), then tracks the movie with the chosen refinement
(its locate parameters reused), and writes the statistic and the decision into the
tracks' sidecar (``diagnostics.refine_choice``) and one line on stderr.

Training (outcomes known, Sec. 10 (i); E below): A, B, C, the clip, L, R16.  The rule
picks the better one on all six (A, C, the clip, L, R16: occlusion; B: fit).

Scoring (the lead's, fixed before this task): on each movie at stride 2 (0.98 tau;
training: each movie's ~1 tau stride), ``compare_camera`` (min_steps 1000), E = the
largest |camera / truth - 1| of dv_par and dv_perp over the checked bins (an unresolved
checked value counts as 100 %); the better refinement has the smaller E; a tie when
|E_fit - E_occl| < 1 point or both E <= 5 %.  A hit: ``auto`` picks the better one or
there is a tie.

``auto`` becomes the default of ``granshear track --refine`` only if it hits on all
three held-out movies (H1, H2, H3) and on at least 5 of the 6 training movies, and the
demo's synthetic movie (``granshear demo``) with it still gives chi2/dof <= 2 and no
bin beyond 3 sigma.  Otherwise ``fit`` stays the default and ``auto`` is an option;
misses are reported with their numbers, and the rule is not retuned after the
held-out results.

    python benchmarks/camera_refine_choice.py OUT_DIR LABEL:MOVIE:FIT:OCCL:STRIDE [...]

``FIT`` / ``OCCL``: the movie's tracks with each refinement (made by ``track_movie``
with the geometry a user gives).  Per movie: ``S`` on the whole tracks, the block
decision ``auto`` makes from the movie itself (:func:`granshear.measure.tracking.
choose_refine_for_movie`, its CPU time), E of both from ``compare_camera`` at
``STRIDE``, the better one and hit / miss.  Writes ``OUT_DIR/refine_choice.csv`` and
``refine_choice.json``.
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

MIN_STEPS = 1000
TIE_POINTS = 0.01
GOOD = 0.05


def worst(movie, tracks, stride):
    """E: the largest |camera / truth - 1| of dv_par, dv_perp over the checked bins."""
    g = read_camera_geometry(movie)
    r = compare_camera(movie, truth=_truth(movie), geometry=g, tracks=tracks,
                       strides=(stride,), min_steps=MIN_STEPS, n_boot=50)
    t = r["table"]
    vals = []
    for q in ("dv_par", "dv_perp"):
        c = t[t[f"{q}_checked"]]
        e = np.abs(c[f"{q}_rel"].to_numpy(float))
        vals.append(np.where(np.isfinite(e), e, 1.0))
    return float(np.concatenate(vals).max()), t


def better(e_fit, e_occ):
    if abs(e_fit - e_occ) < TIE_POINTS or (e_fit <= GOOD and e_occ <= GOOD):
        return "tie"
    return "fit" if e_fit < e_occ else "occlusion"


def class_rows(tracks, stride, geometry, D, gap, *, ep=True, threshold=0.9):
    """The class-consistency test (Sec. 10 (j), measured and rejected): per bin, the
    noise-corrected step variance of the features whose nearest neighbour in the frame
    is closer than ``threshold`` D (either end; "O") and of the others ("I")."""
    from scipy.spatial import cKDTree

    from granshear.measure.interval import subsample_tracks

    t = tracks.reset_index(drop=True)
    nn = np.full(len(t), np.inf)
    xy = t[["x", "y"]].to_numpy(float)
    for idx in t.groupby("frame").indices.values():
        if len(idx) > 1:
            nn[idx] = cKDTree(xy[idx]).query(xy[idx], k=2)[0][:, 1] / D
    cam = subsample_tracks(t.assign(nn=nn), stride).sort_values(["particle", "frame"])
    p, f = cam["particle"].to_numpy(), cam["frame"].to_numpy()
    ok = np.flatnonzero((p[1:] == p[:-1]) & (f[1:] == f[:-1] + 1))
    i0, i1 = ok, ok + 1
    x, y = cam["x"].to_numpy(float), cam["y"].to_numpy(float)
    a, r = geometry.decompose(x[i0], y[i0], x[i1], y[i1])
    a, r = a / D, r / D
    ym = geometry.wall_distance(0.5 * (x[i0] + x[i1]), 0.5 * (y[i0] + y[i1])) / D
    close = np.minimum(cam["nn"].to_numpy()[i0], cam["nn"].to_numpy()[i1]) < threshold
    if ep:
        e0, e1 = cam["ep"].to_numpy()[i0] / D, cam["ep"].to_numpy()[i1] / D
        good = np.isfinite(e0) & np.isfinite(e1) & (e0 <= 0.1) & (e1 <= 0.1)
        s2 = e0**2 + e1**2
    else:
        good, s2 = np.ones(ym.size, bool), np.zeros(ym.size)
    rows = []
    for b in range(int(np.floor(gap))):
        m = (ym >= b) & (ym < b + 1) & good
        row = {"y": b + 0.5, "stride": stride, "n": int(m.sum()),
               "fraction_O": float(close[m].mean()) if m.any() else np.nan}
        for name, sel in (("O", m & close), ("I", m & ~close)):
            if sel.sum() < 50:
                row[f"par_{name}"] = row[f"perp_{name}"] = np.nan
                continue
            A = np.c_[np.ones(sel.sum()), ym[sel] - ym[sel].mean()]
            res = a[sel] - A @ np.linalg.lstsq(A, a[sel], rcond=None)[0]
            row[f"par_{name}"] = float(res @ res / (sel.sum() - 2)) - s2[sel].mean()
            row[f"perp_{name}"] = float(np.var(r[sel], ddof=1)) - s2[sel].mean()
        row["ratio_par"] = row["par_O"] / row["par_I"]
        row["ratio_perp"] = row["perp_O"] / row["perp_I"]
        rows.append(row)
    return pd.DataFrame(rows)


def classes(out, *specs):
    """``--classes OUT.csv LABEL:MOVIE:FIT:OCCL:STRIDE ...``: the class test on the truth
    and on both refinements at stride 1 and ``STRIDE``."""
    parts = []
    for spec in specs:
        label, movie, fit, occ, stride = spec.split(":")
        g = read_camera_geometry(movie)
        D = float(g["px_per_d"])
        geo = FlowGeometry(kind="circular", center=tuple(g["center_px"]),
                           inner_radius=float(g["inner_radius_px"]))
        for s in sorted({1, int(stride)}):
            parts.append(class_rows(_truth(movie), s, geo, D, float(g["gap_d"]), ep=False)
                         .assign(movie=label, source="truth"))
            for ref, path in (("fit", fit), ("occlusion", occ)):
                parts.append(class_rows(_read(path), s, geo, D, float(g["gap_d"]))
                             .assign(movie=label, source=ref))
    t = pd.concat(parts, ignore_index=True)
    t.to_csv(out, index=False, float_format="%.5g")
    for (m, s, src), h in t[t.y < 7].groupby(["movie", "stride", "source"], sort=False):
        r = np.r_[h.ratio_par, h.ratio_perp]
        print(f"{m} stride {s} {src}: median ratio O/I {np.nanmedian(r):.2f}")


def main(out_dir, *specs):
    if out_dir == "--classes":
        return classes(*specs)
    from granshear.measure.tracking import choose_refine_for_movie

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, tables = [], []
    for spec in specs:
        label, movie, fit, occ, stride = spec.split(":")
        g = read_camera_geometry(movie)
        D = float(g["px_per_d"])
        geo = FlowGeometry(kind="circular", center=tuple(g["center_px"]),
                           inner_radius=float(g["inner_radius_px"]))
        tf, to = _read(fit), _read(occ)
        full = choose_refinement(tf, to, geo, grain_diameter=D)
        c0 = time.process_time()
        block = choose_refine_for_movie(movie, D, grain_diameter=D,
                                        center=tuple(g["center_px"]),
                                        inner_radius=float(g["inner_radius_px"]))
        cpu = time.process_time() - c0
        e_fit, t_fit = worst(movie, tf, int(stride))
        e_occ, t_occ = worst(movie, to, int(stride))
        tables += [t_fit.assign(movie=label, refine="fit"),
                   t_occ.assign(movie=label, refine="occlusion")]
        b = better(e_fit, e_occ)
        row = {"movie": label, "stride": int(stride),
               "interval_tau": int(stride) * float(g["frame_interval_tau"]),
               "S_full": full.statistic, "S_full_err": full.statistic_err,
               "shift_full_d": full.median_shift_px / D, "choice_full": full.choice,
               "S_block": block.choice_result.statistic,
               "S_block_err": block.choice_result.statistic_err,
               "shift_block_d": block.choice_result.median_shift_px / D,
               "choice_block": block.choice_result.choice, "block_frames":
               block.choice_result.n_frames, "block_cpu_s": cpu,
               "E_fit": e_fit, "E_occlusion": e_occ, "better": b,
               "hit_full": b in ("tie", full.choice),
               "hit_block": b in ("tie", block.choice_result.choice)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    t = pd.DataFrame(rows)
    t.to_csv(out_dir / "refine_choice.csv", index=False, float_format="%.5g")
    pd.concat(tables, ignore_index=True).to_csv(out_dir / "refine_choice_compare.csv",
                                                index=False, float_format="%.5g")
    (out_dir / "refine_choice.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
