"""The order decisions on a rendered movie against the truth's depths, and what each
outcome does to the two centres (docs/validation.md Sec. 10 (q); diagnosis only).

Both order tests of :func:`granshear.measure.occlusion.refine_occluded` (``fixed``,
main's before session 23, and ``refit``) on the same frames, each with the locate
parameters it measures itself from the movie's sample frames.  Every located grain is
matched to the true layer grain under it (nearest true centre within 0.3 d after removing
the frame's median offset, the highlight's, as in ``camera_paired.py``).  For every close
pair the refinement considered whose ends are two different layer grains: the truth's
class (their true discs overlap in projection, the higher one in front; or apart), the
decision (right / wrong / none / ordered although apart), the centre distance, and each
grain's error (camera minus truth, offset removed) along the pair's axis (positive away
from the partner) and its size.

    python benchmarks/camera_order_movie.py OUT.csv MOVIE [N_FRAMES] [MOVIE N_FRAMES ...]
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

import granshear.measure.occlusion as occ
from granshear.dem.camera import read_camera_geometry
from granshear.measure.locate import _locate_one, default_locate_parameters, sample_frames
from granshear.measure.occlusion import refine_occluded
from granshear.measure.reading import open_movie

MATCH = 0.3


def _truth(movie):
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    return pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))


def one_movie(movie, n_frames):
    D = float(read_camera_geometry(movie)["px_per_d"])
    mv = open_movie(movie)
    truth = _truth(movie)
    label = Path(movie).stem
    rows = []
    for test in ("fixed", "refit"):
        orig = occ.refine_occluded
        occ.refine_occluded = lambda *a, _o=orig, _t=test, **k: _o(*a, order_test=_t, **k)
        try:
            lp = default_locate_parameters(sample_frames(mv), D, refine="occlusion")
        finally:
            occ.refine_occluded = orig
        kw, ref = lp.trackpy_kwargs(), lp.refine_kwargs()
        ref.pop("method")
        cpu = 0.0
        for t in range(int(n_frames)):
            f = mv[t]
            tp = _locate_one(f, t, kw, None)
            c0 = time.process_time()
            *_, info = refine_occluded(f, tp.x.to_numpy(), tp.y.to_numpy(), full=True,
                                       order_test=test, **ref)
            cpu += time.process_time() - c0
            g = truth[truth.frame == t]
            T = np.c_[g.x, g.y]
            n = len(tp)
            P = np.c_[info["x"], info["y"]][:n]
            d, i = cKDTree(T).query(P)
            sh = np.median(P[d < 3] - T[i[d < 3]], axis=0)
            d, i = cKDTree(T).query(P - sh)
            tp_of = np.where(d < MATCH * D, i, -1)
            err = P - sh - T[np.maximum(tp_of, 0)]
            dep, rad = g.depth.to_numpy(), g.radius.to_numpy() * D
            for (a, b), o in zip(info["pairs"], info["order"]):
                if a >= n or b >= n:
                    continue
                ta, tb = tp_of[a], tp_of[b]
                if ta < 0 or tb < 0 or ta == tb:
                    continue
                sep = np.hypot(*(T[ta] - T[tb]))
                overlap = sep < rad[ta] + rad[tb]
                front = (a if dep[ta] < dep[tb] else b) if overlap else -1
                chosen = {0: -1, 1: a, 2: b}[int(o)]
                dec = ("none" if chosen < 0 else "ordered, apart") if front < 0 else (
                    "none" if chosen < 0 else ("right" if chosen == front else "wrong"))
                back = (b if front == a else a) if front >= 0 else a
                fr = a if back == b else b
                u = (T[tp_of[back]] - T[tp_of[fr]]) / max(sep, 1e-9)  # front -> back
                pid = g.particle.to_numpy()
                rows.append({"movie": label, "order_test": test, "frame": t,
                             "pa": int(min(pid[ta], pid[tb])), "pb": int(max(pid[ta], pid[tb])),
                             "front_particle": -1 if chosen < 0 else int(pid[tp_of[chosen]]),
                             "dist_d": sep / D, "truth": "overlap" if overlap else "apart",
                             "decision": dec,
                             "back_axial_px": float(err[back] @ u),
                             "front_axial_px": float(-(err[fr] @ u)),
                             "back_err_px": float(np.hypot(*err[back])),
                             "front_err_px": float(np.hypot(*err[fr]))})
        print(f"{label} {test}: R {lp.refine_occluder_radius:.2f} w {lp.refine_edge_width:.2f}"
              f" px, refine {1e3 * cpu / int(n_frames):.0f} ms CPU per frame", flush=True)
    return rows


def main(out, *args):
    logging.disable(logging.WARNING)
    a = list(args)
    rows = []
    while a:
        movie = a.pop(0)
        n = int(a.pop(0)) if a and a[0].isdigit() else 10
        rows += one_movie(movie, n)
    r = pd.DataFrame(rows)
    r.to_csv(out, index=False, float_format="%.4g")
    r["distance_d"] = pd.cut(r.dist_d, [0, 0.7, 0.8, 0.9, 1.0, 1.2, 2.0])
    g = r.groupby(["movie", "order_test", "truth", "distance_d", "decision"], observed=True)
    s = pd.DataFrame({"pairs": g.size(), "back_axial": g.back_axial_px.mean(),
                      "back_rms": np.sqrt(g.back_err_px.apply(lambda v: np.mean(v ** 2))),
                      "front_axial": g.front_axial_px.mean(),
                      "front_rms": np.sqrt(g.front_err_px.apply(lambda v: np.mean(v ** 2)))})
    pd.set_option("display.width", 200)
    print(s.round(3).to_string())
    s.reset_index().to_csv(Path(out).with_suffix(".summary.csv"), index=False,
                           float_format="%.4g")
    # how often a pair's decision changes from one frame to the next (the same two true
    # grains, both matched in both frames): a flip moves the hidden grain between frames
    r = r.sort_values("frame")
    nxt = r.assign(frame=r.frame - 1)
    j = r.merge(nxt, on=["movie", "order_test", "pa", "pb", "frame"], suffixes=("", "_next"))
    j["changed"] = j.front_particle != j.front_particle_next
    f = j.groupby(["movie", "order_test", "truth", "distance_d"], observed=True).changed.agg(
        ["size", "mean"])
    print(f.round(3).to_string())
    f.reset_index().to_csv(Path(out).with_suffix(".flips.csv"), index=False,
                           float_format="%.4g")


if __name__ == "__main__":
    main(*sys.argv[1:])
