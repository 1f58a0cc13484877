"""The occlusion model's order decisions against the truth's depths.  (Diagnosis only.)

Every located grain of a few frames is matched to the true layer grain under it
(nearest true centre within 0.3 d after removing the median offset, as in
``camera_paired.py``).  For every close pair the refinement considered (projected
centres closer than two occluder radii) whose two ends are matched to two different
layer grains, the truth says which is in front: their true discs (radius from the
truth's ``radius``) overlap in projection and the one with the smaller ``depth`` (the
higher) hides the other; or they do not overlap.  The table counts the decisions
(``none``, the truth's front, the other) against that; ``OUT.csv``: the counts per
truth class, distance bin and decision.

    python benchmarks/camera_occlusion_orders.py MOVIE [N_FRAMES] [OUT.csv]
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from granshear.dem.camera import read_camera_geometry
from granshear.measure.locate import _locate_one, default_locate_parameters, sample_frames
from granshear.measure.occlusion import refine_occluded
from granshear.measure.reading import open_movie

MATCH = 0.3


def _truth(movie):
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    return pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))


def main(movie, n_frames="10", out=None):
    logging.disable(logging.WARNING)
    D = float(read_camera_geometry(movie)["px_per_d"])
    mv = open_movie(movie)
    truth = _truth(movie)
    lp = default_locate_parameters(sample_frames(mv), D, refine="occlusion")
    kw, ref = lp.trackpy_kwargs(), lp.refine_kwargs()
    ref.pop("method")
    rows = []
    step = max(1, len(mv) // int(n_frames))
    for t in range(0, len(mv), step)[:int(n_frames)]:
        f = mv[t]
        tp = _locate_one(f, t, kw, None)
        *_, info = refine_occluded(f, tp.x.to_numpy(), tp.y.to_numpy(), full=True, **ref)
        g = truth[truth.frame == t]
        T = np.c_[g.x, g.y]
        P = np.c_[info["x"], info["y"]][:len(tp)]
        d, i = cKDTree(T).query(P)
        sh = np.median(P[d < 3] - T[i[d < 3]], axis=0)
        d, i = cKDTree(T).query(P - sh)
        tp_of = np.where(d < MATCH * D, i, -1)
        dep, rad = g.depth.to_numpy(), g.radius.to_numpy() * D
        res = info["residual"]
        s2 = (1.4826 * np.median(np.abs(res - np.median(res)))) ** 2
        for (a, b), o, ss in zip(info["pairs"], info["order"], info["pair_ss"]):
            if a >= len(tp) or b >= len(tp):
                continue
            ta, tb = tp_of[a], tp_of[b]
            if ta < 0 or tb < 0 or ta == tb:
                continue
            overlap = np.hypot(*(T[ta] - T[tb])) < rad[ta] + rad[tb]
            true_front = (a if dep[ta] < dep[tb] else b) if overlap else -1
            chosen = {0: -1, 1: a, 2: b}[int(o)]
            rows.append({"frame": t, "dist_d": np.hypot(*(T[ta] - T[tb])) / D,
                         "gain_s2": (ss[0] - np.min(ss)) / s2,
                         "brighter_is_true_front": (a if info["a"][a] > info["a"][b] else b)
                         == true_front,
                         "ss_front_is_true": ((a if ss[1] < ss[2] else b) == true_front),
                         "margin_s2": (np.sort(ss)[1] - np.min(ss)) / s2,
                         "truth": "overlap" if overlap else "apart",
                         "decision": "none" if chosen < 0 else
                         ("true front" if chosen == true_front else
                          ("a front (truth: apart)" if true_front < 0 else "wrong front"))})
    r = pd.DataFrame(rows)
    tab = pd.crosstab(r.truth, r.decision, margins=True)
    print(f"{movie}: {r.frame.nunique()} frames, {len(r)} pairs of matched layer grains; "
          f"R = {lp.refine_occluder_radius:.2f} px, w = {lp.refine_edge_width:.2f} px")
    print(tab.to_string())
    ov = r[r.truth == "overlap"]
    dec = ov[ov.decision != "none"]
    print(f"overlapping pairs: {len(ov)}; ordered {len(dec) / max(len(ov), 1):.3f}; of the "
          f"ordered, the truth's front {np.mean(dec.decision == 'true front'):.3f}")
    for lo, hi in ((0.0, 0.8), (0.8, 0.9), (0.9, 1.0), (1.0, 2.0)):
        s = ov[(ov.dist_d >= lo) & (ov.dist_d < hi)]
        sd = s[s.decision != "none"]
        if len(s):
            print(f"  distance {lo}-{hi} d: {len(s)} pairs, ordered {len(sd) / len(s):.3f}, "
                  f"right {np.mean(sd.decision == 'true front') if len(sd) else np.nan:.3f}")
    if out:  # counts per truth class, distance bin and decision
        r["distance_d"] = pd.cut(r.dist_d, [0, 0.7, 0.8, 0.9, 1.0, 1.1, 2.0])
        r.groupby(["truth", "distance_d", "decision"], observed=True).size().rename(
            "pairs").reset_index().to_csv(out, index=False)


if __name__ == "__main__":
    main(*sys.argv[1:])
