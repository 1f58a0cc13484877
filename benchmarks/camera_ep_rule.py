"""The locator's error estimate ``ep``: which error model, decided by a rule.

THE RULE (written and committed by ep22 at 19:55 UTC of session 22, before any of the
three new error models below had been computed on a movie frame, and before the fresh
cameras Q1-Q4 of /work/runs22/Q were opened; docs/validation.md Sec. 10 (m)).

What was known when it was written.  ``benchmarks/camera_ep_misfit.py`` on the
occlusion tracks of L, R16, H1-H9 at about 1 tau (old ``ep`` only): the noise that
reaches a step, var(e1 - e0), over what the ``ep`` correction assumes, ep0^2 + ep1^2,
is 0.86-1.52 in the slowest bin (6.5 d) and 1.1-4.9 in the fastest ones; a grain's error
in one frame is 3-14 times ep^2, but 62-91 % of it is kept from one frame to the next and
cancels in a step.  On synthetic spots (``/tmp/ep22/synth4.py``, the tests' spots, 150
noise draws): the old ``"frame"`` model reports 1.09-1.28 times the true scatter for white
and Poisson noise on isolated, touching and partly hidden grains, sharp and blurred
(1.3 px) alike; ``"sandwich"`` and ``"local_sandwich"`` 0.88-1.16 (partly hidden and
blurred: every model 0.5-1.7, the hidden grain's centre biased by 0.5 px, a model error).
The camera settings of Q1-Q4 were seen in the lead's queue script (/work/runs22/qcams.sh)
before this was written; no frame, track or number of theirs.

Candidates: ``error_model`` of :func:`granshear.measure.occlusion.refine_occluded` in
{``"local"``, ``"sandwich"``, ``"local_sandwich"``} (:mod:`granshear.measure.spot_error`;
lag window ``ceil(fit_radius / 2)`` px), against the current ``"frame"``.  Positions are
unchanged by the error model (only ``ep`` differs).

Stage 1, selection (known movies L at stride 5, R16 and H1-H9 at stride 2, about 1 tau):
per movie, 24 frame pairs ``(f, f + stride)`` with ``f`` evenly spaced over the movie,
each frame located as ``track_movie(refine="occlusion")`` locates it (the movie's own
locate parameters from its sample frames, the sidecar's walls), all four error models
from the same fit.  Features matched to the truth (``camera_paired.match_features``, the
median offset of the 48 frames); a step = one true grain matched in both frames; ends with
an ``ep`` above 0.1 d or not finite left out (``max_ep``), per model.  In the bins 4.5,
5.5 and 6.5 d (the true midpoint; where the ``ep`` correction decides the fluctuations),
for the radial and the along-flow components, ``R`` = var(e1 - e0) / mean(ep0^2 +
ep1^2).  Score ``S`` = sqrt(mean of (ln R)^2) over the 11 movies x 3 bins x 2 components.
The candidate with the smallest ``S`` goes on only if its ``S`` is smaller than that of
``"frame"``; otherwise nothing is adopted.

Stage 2, the pipeline (known; re-locating costs about 5 min of CPU per movie, so three):
H1 (12 px/d, blur 1.3 px: ``ep`` short), H2 (8 px/d: ``ep`` over) and H4 (10 px/d, blur
1.0 px), every frame re-located with the stage-1 winner; the old occlusion tracks with
``ep`` replaced (features joined on frame and position, which must agree exactly for
every feature).  ``compare_camera`` (stride 2, ``noise_source="ep"``, ``min_steps`` 1000,
``n_boot`` 50, the sidecar's geometry) with the old and with the new ``ep``.  ``E`` = the
largest |camera / truth - 1| of ``dv_par`` and ``dv_perp`` over the checked bins of the
three movies (unresolved: 100 %), ``mean`` their mean.  Passes if ``E`` and ``mean`` are
both smaller with the new ``ep`` and neither of rule 3's mean-velocity exclusions
(``camera_pipeline_rule3._v_exclusions``, the old ``ep`` as the default) puts it out.

Stage 3, blind (Q1-Q4, the lead's fresh cameras of a fresh run, their occlusion tracks,
at the stride closest to 1 tau): as stage 2, in the order Q1, Q2, Q3, Q4 as far as the
CPU budget allows (at least two).  The winner is ADOPTED (it becomes the default
``error_model`` of ``refine_occluded``, i.e. the pipeline's ``ep`` with ``--refine
occlusion`` / ``auto``) only if stage 2 passed and on the Q movies measured ``E`` and
``mean`` are both not larger with the new ``ep`` and the mean-velocity exclusions do not
put it out.  Otherwise ``"frame"`` stays the default and the new models are an option.
Whatever stage 3 says is reported; nothing is retuned after Q is seen.

AMENDMENT (20:03 UTC, before any stage-2 or stage-3 number existed; stage 1 was still
running and unread): the machine's load (13 on 2 cores) gives these jobs about a tenth of
a core each, so stages 2 and 3 re-locate only the even frames (``relocate ... 2``) and
compare the old and the new ``ep`` on the same even-frame tracks (at stride 2 the one
phase of frames 0, 2, 4, ...; half the steps of the full tracks, the pairing unchanged).

    python benchmarks/camera_ep_rule.py sample OUT_DIR LABEL:MOVIE:STRIDE ...     # stage 1
    python benchmarks/camera_ep_rule.py relocate MOVIE TRACKS OUT [EVERY]          # all models
    python benchmarks/camera_ep_rule.py pipeline OUT_DIR STAGE MODEL \\
        LABEL:MOVIE:TRACKS:NEW:STRIDE ...
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import _read, _truth, match_features
from camera_pipeline_rule3 import _v_exclusions

from granshear.dem.camera import compare_camera, polar_geometry, read_camera_geometry
from granshear.measure.locate import _locate_one, default_locate_parameters, sample_frames
from granshear.measure.occlusion import _filtered_profile, refine_occluded
from granshear.measure.reading import open_movie
from granshear.measure.spot_error import ERROR_MODELS, occluded_spot_errors

NEW = ("local", "sandwich", "local_sandwich")
BINS = (4.5, 5.5, 6.5)
N_PAIRS = 24
MAX_EP = 0.1  # d


def _locator(movie, geometry=None):
    """The movie's occlusion locate parameters, as track_movie derives them
    (``geometry``: the camera geometry dict, read from the movie's sidecar if None)."""
    g = read_camera_geometry(movie) if geometry is None else geometry
    D = float(g["px_per_d"])
    mv = open_movie(movie)
    walls = {"center": tuple(float(c) for c in g["center_px"]),
             "inner_radius": float(g["inner_radius_px"]), "grain_diameter": D, "gap": None}
    lp = default_locate_parameters(sample_frames(mv), D, refine="occlusion", walls=walls)
    kw = lp.refine_kwargs()
    tm = kw.pop("template")
    kw.pop("method")
    pvals = np.append(np.asarray(_filtered_profile(float(tm.step), tuple(tm.values),
                                                   float(kw["noise_size"]),
                                                   int(kw["smoothing_size"]))), 0.0)
    return mv, lp, tm, kw, pvals


def locate_all_models(mv, lp, tm, kw, pvals, t):
    """One frame located as the pipeline does, with ``ep`` of every error model."""
    frame = np.asarray(mv[t], dtype=float)
    f = _locate_one(mv[t], t, lp.trackpy_kwargs())
    out = pd.DataFrame({"frame": t, "x": np.empty(0), "y": np.empty(0)})
    if not len(f):
        return out
    x, y, _, err, info = refine_occluded(frame, f["x"].to_numpy(), f["y"].to_numpy(), tm,
                                         full=True, **kw)
    ny, nx = frame.shape
    res = {"frame": t, "x": x, "y": y, "ep_frame": err}
    for m in NEW:
        e = occluded_spot_errors(info["residual"].ravel(), info["x"], info["y"], info["a"],
                                 float(kw["fit_radius"]), ny, nx, float(tm.step), pvals,
                                 info["ptr"], info["idx"], float(kw["occluder_radius"]),
                                 float(kw["edge_width"]), m)
        res[f"ep_{m}"] = e[:x.size]
    return pd.DataFrame(res)


def sample(out_dir, *specs):
    """Stage 1: R per movie, bin, component and model on 24 frame pairs; the score S."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in specs:
        label, movie, stride = spec.split(":")
        s = int(stride)
        c0 = time.process_time()
        mv, lp, tm, kw, pvals = _locator(movie)
        g = read_camera_geometry(movie)
        D = float(g["px_per_d"])
        center, R = polar_geometry(g)
        n = len(mv)
        starts = np.unique(np.rint(np.linspace(0, n - s - 1, N_PAIRS)).astype(int))
        feats = pd.concat([locate_all_models(mv, lp, tm, kw, pvals, t)
                           for f0 in starts for t in (f0, f0 + s)], ignore_index=True)
        feats["particle"] = np.arange(len(feats))
        truth = _truth(movie)
        truth = truth[truth.frame.isin(feats.frame.unique())]
        m, shift = match_features(feats, truth, D)
        m = m[m.tp >= 0]
        a = m[m.frame.isin(starts)].set_index(["frame", "tp"])
        b = m[m.frame.isin(starts + s)].copy()
        b["frame"] -= s
        b = b.set_index(["frame", "tp"])
        j = a.add_suffix("0").join(b.add_suffix("1"), how="inner")
        # true ends, for the bin and the projection
        tx0, ty0 = j.x0 - shift[0] - j.ex0, j.y0 - shift[1] - j.ey0
        tx1, ty1 = j.x1 - shift[0] - j.ex1, j.y1 - shift[1] - j.ey1
        mx, my = 0.5 * (tx0 + tx1) - center[0], 0.5 * (ty0 + ty1) - center[1]
        rr = np.hypot(mx, my)
        yb = ((rr - R) / D).to_numpy()
        ux, uy = (mx / rr).to_numpy(), (my / rr).to_numpy()
        comps = {"perp": ((j.ex0 * ux + j.ey0 * uy).to_numpy(),
                          (j.ex1 * ux + j.ey1 * uy).to_numpy()),
                 "par": ((-j.ex0 * uy + j.ey0 * ux).to_numpy(),
                         (-j.ex1 * uy + j.ey1 * ux).to_numpy())}
        for model in ERROR_MODELS:
            e0, e1 = j[f"ep_{model}0"].to_numpy(), j[f"ep_{model}1"].to_numpy()
            ok = np.isfinite(e0) & np.isfinite(e1) & (e0 <= MAX_EP * D) & (e1 <= MAX_EP * D)
            for y in BINS:
                mb = ok & (yb >= y - 0.5) & (yb < y + 0.5)
                for comp, (q0, q1) in comps.items():
                    d = q1[mb] - q0[mb]
                    rows.append({"movie": label, "model": model, "y": y, "component": comp,
                                 "n": int(mb.sum()), "noise_px2": float(np.var(d, ddof=1)),
                                 "ep2_px2": float(np.mean(e0[mb] ** 2 + e1[mb] ** 2)),
                                 "R": float(np.var(d, ddof=1)
                                            / np.mean(e0[mb] ** 2 + e1[mb] ** 2)),
                                 "left_out": float(1 - ok.mean())})
        print(f"{label}: {len(j)} steps, {time.process_time() - c0:.0f} s", flush=True)
        pd.DataFrame(rows).to_csv(out_dir / "ep_rule_sample.csv", index=False,
                                  float_format="%.5g")
    decide(out_dir, pd.DataFrame(rows))


def decide(out_dir, t):
    """Stage 1's score S per model and the decision, from the sample rows ``t``."""
    out_dir = Path(out_dir)
    sc = t.groupby("model")["R"].apply(lambda r: float(np.sqrt(np.mean(np.log(r) ** 2))))
    best = min(NEW, key=lambda m: sc[m])
    dec = {"S": {k: float(v) for k, v in sc.items()}, "winner": best,
           "goes_on": bool(sc[best] < sc["frame"])}
    (out_dir / "ep_rule_sample.decision.json").write_text(json.dumps(dec, indent=1) + "\n")
    print(json.dumps(dec, indent=1))


def combine(out_dir, *tables):
    """Stage 1 run in parts (one ``sample`` per group of movies): one table, one decision."""
    t = pd.concat([pd.read_csv(p) for p in tables], ignore_index=True)
    t = t.drop_duplicates(["movie", "model", "y", "component"], keep="last")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    t.to_csv(Path(out_dir) / "ep_rule_sample.csv", index=False, float_format="%.5g")
    print(f"{t.movie.nunique()} movies: {sorted(t.movie.unique())}")
    decide(out_dir, t)


def relocate(movie, tracks, out, every="1"):
    """Every ``every``-th frame re-located with all error models; joined to ``tracks``
    (restricted to those frames) exactly."""
    logging.disable(logging.WARNING)
    c0 = time.process_time()
    mv, lp, tm, kw, pvals = _locator(movie)
    frames = range(0, len(mv), int(every))
    new = pd.concat([locate_all_models(mv, lp, tm, kw, pvals, t) for t in frames],
                    ignore_index=True)
    old = _read(tracks)
    old = old[old.frame % int(every) == 0].reset_index(drop=True)
    j = old.merge(new, on=["frame", "x", "y"], how="left", validate="one_to_one")
    miss = int(j["ep_frame"].isna().sum() - old["ep"].isna().sum())
    same = bool(np.allclose(j["ep_frame"], j["ep"], equal_nan=True, rtol=0, atol=0))
    j.to_parquet(out)
    info = {"movie": str(movie), "tracks": str(tracks), "features": len(old),
            "not_found": miss, "ep_frame_equals_old_ep": same,
            "cpu_s": time.process_time() - c0}
    Path(str(out) + ".json").write_text(json.dumps(info, indent=1) + "\n")
    print(json.dumps(info), flush=True)


def _values(t):
    out = []
    for q in ("dv_par", "dv_perp"):
        c = t[t[f"{q}_checked"]]
        e = np.abs(c[f"{q}_rel"].to_numpy(float))
        out += list(np.where(np.isfinite(e), e, 1.0))
    return np.array(out)


def pipeline(out_dir, stage, model, *specs):
    """Stages 2 and 3: compare_camera with the old and the new ep; the decision."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tabs = []
    for spec in specs:
        label, movie, _, new, stride = spec.split(":")
        g = read_camera_geometry(movie)
        truth = _truth(movie)
        tr = pd.read_parquet(new)
        for which, col in (("old", "ep_frame"), ("new", f"ep_{model}")):
            t = tr[["frame", "particle", "x", "y"]].assign(ep=tr[col].to_numpy())
            r = compare_camera(movie, truth=truth, geometry=g, tracks=t, strides=(int(stride),),
                               min_steps=1000, n_boot=50, noise_source="ep")
            tabs.append(r["table"].assign(movie=label, ep_model=which, stride=int(stride)))
            print(f"  {label} {which}: done", flush=True)
    tab = pd.concat(tabs, ignore_index=True)
    tab.to_csv(out_dir / f"ep_rule_{stage}.csv", index=False, float_format="%.5g")
    pipeline_decide(out_dir, stage, model, tab)


def pipeline_combine(out_dir, stage, model, *tables):
    """Stages 2 and 3 run one movie per process: one table, one decision."""
    tab = pd.concat([pd.read_csv(p) for p in tables], ignore_index=True)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    tab.to_csv(Path(out_dir) / f"ep_rule_{stage}.csv", index=False, float_format="%.5g")
    pipeline_decide(Path(out_dir), stage, model, tab)


def pipeline_decide(out_dir, stage, model, tab):
    for c in ("dv_par_checked", "dv_perp_checked", "v_checked"):
        tab[c] = tab[c].astype(bool)
    res = {}
    for which in ("old", "new"):
        v = _values(tab[tab.ep_model == which])
        res[which] = {"E": float(v.max()), "mean": float(v.mean()), "n": int(v.size),
                      "per_movie": {m: float(_values(tab[(tab.ep_model == which)
                                                         & (tab.movie == m)]).max())
                                    for m in tab.movie.unique()}}
    vx = _v_exclusions(tab[tab.ep_model == "new"], tab[tab.ep_model == "old"])
    vx = {k: (bool(x) if isinstance(x, (bool, np.bool_)) else x) for k, x in vx.items()}
    passed = (res["new"]["E"] < res["old"]["E"] and res["new"]["mean"] < res["old"]["mean"]) \
        if stage == "stage2" else \
        (res["new"]["E"] <= res["old"]["E"] and res["new"]["mean"] <= res["old"]["mean"])
    passed = bool(passed and not (vx["out_v_pooled"] or vx["out_v_bin"]))
    dec = {"stage": stage, "model": model, "old": res["old"], "new": res["new"],
           "mean_velocity": vx, "passed": passed}
    (out_dir / f"ep_rule_{stage}.decision.json").write_text(
        json.dumps(dec, indent=1, default=float) + "\n")
    print(json.dumps(dec, indent=1, default=float))


if __name__ == "__main__":
    cmd = sys.argv[1]
    {"sample": sample, "combine": combine, "relocate": relocate, "pipeline": pipeline,
     "pipeline_combine": pipeline_combine}[cmd](*sys.argv[2:])
