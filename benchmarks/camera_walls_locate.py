"""What the walls' grains in the picture do to the tracker's self-measurement.

Diagnosis of docs/validation.md Sec. 10 (g), "The walls' grains in the picture".  Two
renderings of the same run (``granshear dem render RUN -o none.tif`` and ``... -o
draw.tif --walls draw``), same frames:

1. ``default_locate_parameters`` on four triples of sample frames (the first, middle
   and last, then shifted by 1, 2, 3 frames: the estimate's own scatter), without and
   with ``walls`` (the sidecar's centre, inner radius and gap): the pixel-noise
   estimate, threshold, ``minmass``, the wall features marked and the spot template at
   2.5 and 4 px (mean +- standard deviation over the triples);
2. the first ``N_FRAMES`` frames located with each set of parameters and with the
   parameters of one movie on the other's frames, every feature matched to the true
   grain under it (within 0.3 d, after the median offset; diagnosis only, nothing of
   it enters the pipeline), per 1-d bin: the position error's RMS, its correlation
   over ``LAG`` frames, the noise that reaches a ``LAG``-frame step (variance of the
   error's change, along and across the flow, px^2) and what the ``ep`` correction
   subtracts for it (``ep0^2 + ep1^2``).

    python benchmarks/camera_walls_locate.py OUT_PREFIX NONE.tif DRAW.tif [N_FRAMES]

writes OUT_PREFIX_params.csv and OUT_PREFIX_steps.csv.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from granshear.dem.camera import polar_geometry, read_camera_geometry
from granshear.measure.locate import _locate_one, default_locate_parameters
from granshear.measure.reading import open_movie

LAG = 5


def _walls(movie):
    g = read_camera_geometry(movie)
    (cx, cy), R = polar_geometry(g)
    return {"center": (cx, cy), "inner_radius": R, "grain_diameter": float(g["px_per_d"]),
            "gap": float(g["gap_d"])}, float(g["px_per_d"])


def parameters(movies):
    rows, lps = [], {}
    for name, path in movies.items():
        walls, D = _walls(path)
        m = open_movie(path)
        n = len(m)
        for mode in ("old", "walls"):
            for j in range(4):
                frames = [m[i] for i in (j, n // 2 + j, n - 1 - j)]
                t0 = time.process_time()
                lp = default_locate_parameters(frames, D,
                                               walls=walls if mode == "walls" else None)
                if j == 0:
                    lps[(name, mode)] = lp
                t = np.asarray(lp.refine_template)
                rows.append({"movie": name, "walls_arg": mode, "triple": j,
                             "noise_sigma": lp.noise_sigma, "threshold": lp.threshold,
                             "minmass": lp.minmass, "n_wall": (lp.wall_features or {}).get(
                                 "n_wall", np.nan), "p_2.5px": t[5], "p_4px": t[8],
                             "cpu_s": time.process_time() - t0})
    return pd.DataFrame(rows), lps


def steps(movies, lps, n_frames):
    truth_path = str(movies["none"])[:-4] + ".truth.csv"
    walls, D = _walls(movies["none"])
    (cx, cy), R = walls["center"], walls["inner_radius"]
    truth = pd.read_csv(truth_path, nrows=800 * (n_frames + 2))
    truth = truth[truth.frame < n_frames]
    tg = truth.groupby("frame").indices
    tx, ty, tp = truth.x.to_numpy(), truth.y.to_numpy(), truth.particle.to_numpy()
    n, w = lps[("none", "old")], lps[("draw", "old")]
    configs = {"none": ("none", n), "draw": ("draw", w),
               "draw, template of none": ("draw", dataclasses.replace(
                   w, refine_template=n.refine_template)),
               "draw, threshold and minmass of none": ("draw", dataclasses.replace(
                   w, threshold=n.threshold, minmass=n.minmass)),
               "draw, all parameters of none": ("draw", n),
               "none, walls=": ("none", lps[("none", "walls")]),
               "draw, walls=": ("draw", lps[("draw", "walls")])}
    opened = {k: open_movie(p) for k, p in movies.items()}
    rows = []
    for name, (mk, lp) in configs.items():
        kw, ref = lp.trackpy_kwargs(), lp.refine_kwargs()
        fs = pd.concat([_locate_one(opened[mk][t], t, kw, ref) for t in range(n_frames)],
                       ignore_index=True)
        parts = []
        for f, idx in fs.groupby("frame").indices.items():
            h = tg[f]
            xy = fs[["x", "y"]].to_numpy()[idx]
            d, i = cKDTree(np.c_[tx[h], ty[h]]).query(xy)
            parts.append(pd.DataFrame({"frame": f, "tp": np.where(d < 0.3 * D, tp[h][i], -1),
                                       "ex": xy[:, 0] - tx[h][i], "ey": xy[:, 1] - ty[h][i],
                                       "x": xy[:, 0], "y": xy[:, 1],
                                       "ep": fs.ep.to_numpy()[idx]}))
        m = pd.concat(parts, ignore_index=True)
        m = m[m.tp >= 0].copy()
        m["ex"] -= m.ex.median()
        m["ey"] -= m.ey.median()
        r = np.hypot(m.x - cx, m.y - cy)
        m["yd"] = (r - R) / D
        ux, uy = (m.x - cx) / r, (m.y - cy) / r
        m["er"] = m.ex * ux + m.ey * uy
        m["ea"] = -m.ex * uy + m.ey * ux
        a = m.set_index(["tp", "frame"])
        b = a.copy()
        b.index = pd.MultiIndex.from_arrays([b.index.get_level_values(0),
                                             b.index.get_level_values(1) - LAG])
        j = a.merge(b, left_index=True, right_index=True, suffixes=("", "1"))
        j = j[np.isfinite(j.ep) & np.isfinite(j.ep1) & (j.ep < 1) & (j.ep1 < 1)]
        for k in range(int(np.floor(walls["gap"]))):
            s = j[(j.yd >= k) & (j.yd < k + 1)]
            mb = m[(m.yd >= k) & (m.yd < k + 1)]
            rows.append({"config": name, "y": k + 0.5, "n_steps": len(s),
                         "features_per_frame": len(fs) / n_frames,
                         "err_rms_px": float(np.sqrt(np.mean(np.r_[mb.er, mb.ea] ** 2))),
                         "err_corr_along": float(np.corrcoef(s.ea, s.ea1)[0, 1]),
                         "err_corr_across": float(np.corrcoef(s.er, s.er1)[0, 1]),
                         "noise_along_px2": float(np.var(s.ea1 - s.ea)),
                         "noise_across_px2": float(np.var(s.er1 - s.er)),
                         "ep_correction_px2": float(np.mean(s.ep ** 2 + s.ep1 ** 2))})
    return pd.DataFrame(rows)


def main(prefix, none, draw, n_frames="65"):
    logging.disable(logging.WARNING)
    movies = {"none": none, "draw": draw}
    p, lps = parameters(movies)
    p.to_csv(f"{prefix}_params.csv", index=False, float_format="%.5g")
    pd.set_option("display.width", 200)
    print(p.round(4).to_string())
    print(p.groupby(["movie", "walls_arg"])[["noise_sigma", "threshold", "minmass", "p_2.5px",
                                              "p_4px"]].agg(["mean", "std"]).round(4).to_string())
    s = steps(movies, lps, int(n_frames))
    s.to_csv(f"{prefix}_steps.csv", index=False, float_format="%.5g")
    print(s.round(4).to_string())


if __name__ == "__main__":
    main(*sys.argv[1:])
