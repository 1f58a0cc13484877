"""The exposure correction (``granshear.measure.exposure``) on rendered movies with truth.

    python benchmarks/camera_exposure.py [--out docs/validation/camera_exposure]

Movies (``MOVIES``; tracks made beforehand, nothing re-tracked here):

* ``F3``: the rolling-shutter CMOS of docs/validation.md Sec. 10 (l) (every row integrates
  half a frame interval along the grains' real trajectories, cubic Hermite through every
  dump frame; rows read over the whole interval): exposure 0.5 frame; its adopted tracks
  (``--refine auto``, which chose ``fit``), ``--wall-margin`` as measured there (0.325 d).
* ``F3rolling``, ``F3box``, ``F3discrete``: F3's truth grains at the times its rolling
  shutter films their rows, instantaneous, averaged over the row's half-frame exposure
  (an ideal box) and averaged as F3's renderer does (five sub-frames blended), from
  the dump (``benchmarks/camera_exposure_dump.py``), with no optics and no locator:
  profiles without noise correction.
* ``R0`` and ``R5``: ``granshear dem render /work/runs22/fresh800 --stride 2 --start 100
  --frames 300 --seed 4`` with ``--exposure 0`` and ``0.49`` (tau; 0.502 of the 0.976-tau
  interval), tracked with ``granshear track ... --refine fit``.  The renderer draws a
  grain's exposure as ``exposure_samples`` renders at ``x + v s`` with the dumped velocity
  ``v`` (a straight line centred on the frame's position), so its averaged position is
  the true one: the pair tests what the locator does with a smeared spot, and what the
  correction does to a movie that needs none.

Per movie: the camera's profiles at strides 1, 2, 3 (``noise_source="ep"``, the default),
corrected with the known exposure by both short-time models; the truth through the same
profile code at strides 1 and 2 (``static_error=0``).  Per bin and stride (1 and 2 frames,
about 1 and 2 tau): camera / truth - 1 before and after.  A bin is checked when it has
>= 1000 steps in both at that stride.  For F3 also the rolling shutter's second-order
term in ``dv_par`` (``(kappa V)^2 V^2 / 2``, ``kappa`` = 1 / image height per px/frame)
and its first-order speed scale ``kappa V`` on one side of the cell (which cancels over
the annulus filmed whole).  Writes ``OUT.csv`` (every movie, stride, bin) and
``OUT_summary.csv``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from granshear.measure.exposure import correct_profiles_for_exposure
from granshear.measure.interval import profiles_at_strides

MIN_STEPS = 1000
F3 = Path("/work/runs22/foreign/F3")
T23 = Path("/tmp/exposure23")
MOVIES = {
    "F3": {"tracks": F3 / "tracks_auto.parquet", "truth": F3 / "movie.truth.csv",
           "exposure": 0.5, "center": (149.5, 149.5), "inner_radius": 60.0786,
           "y_max": 7.9845, "wall_margin": 0.325, "rolling_rows": 300},
    # F3's shutter on the true trajectories, no optics (benchmarks/camera_exposure_dump.py)
    **{f"F3{k}": {"tracks": T23 / f"F3dump/{k}.parquet", "truth": F3 / "movie.truth.csv",
                  "exposure": 0.0 if k == "rolling" else 0.5, "center": (149.5, 149.5),
                  "inner_radius": 60.0786, "y_max": 7.9845, "wall_margin": 0.325,
                  "noise_free": True}
       for k in ("rolling", "box", "discrete")},
    "R0": {"tracks": T23 / "R0/tracks_fit.parquet", "truth": T23 / "R0/movie.truth.csv",
           "exposure": 0.0, "center": (149.5, 149.5), "inner_radius": 59.9663,
           "y_max": 7.99607, "wall_margin": None},
    "R5": {"tracks": T23 / "R5/tracks_fit.parquet", "truth": T23 / "R5/movie.truth.csv",
           "exposure": 0.49 / 0.9756986057762099, "center": (149.5, 149.5),
           "inner_radius": 59.9663, "y_max": 7.99607, "wall_margin": None},
}
D = 10.0


def read(p):
    p = Path(p)
    return pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)


def one_movie(name, spec, *, exposure=None):
    te = spec["exposure"] if exposure is None else exposure
    geo = {"center": spec["center"], "inner_radius": spec["inner_radius"],
           "grain_diameter": D, "y_max": spec["y_max"], "wall_margin": spec["wall_margin"],
           "n_boot": 200, "rng": 0}
    noise = {"static_error": 0.0} if spec.get("noise_free") else {"noise_source": "ep"}
    cam = profiles_at_strides(read(spec["tracks"]), [1, 2, 3], **noise, **geo)
    tru = profiles_at_strides(read(spec["truth"])[["frame", "particle", "x", "y"]], [1, 2],
                              static_error=0.0, **geo)
    corr = {m: correct_profiles_for_exposure(cam, exposure=max(te, 0.0), model=m,
                                             min_n=1).set_index("y")
            for m in ("exponential", "power")}
    rows = []
    for k in (1, 2):
        ct, tt = cam[k].table.set_index("y"), tru[k].table.set_index("y")
        for y in tt.index:
            if y not in ct.index or y not in corr["exponential"].index:
                continue
            row = {"movie": name, "exposure_frames": te, "stride": k, "y": y,
                   "n_camera": int(ct.loc[y, "n"]), "n_truth": int(tt.loc[y, "n"]),
                   "v_truth": tt.loc[y, "v"], "v_rel": ct.loc[y, "v"] / tt.loc[y, "v"] - 1}
            row["checked"] = bool(min(row["n_camera"], row["n_truth"]) >= MIN_STEPS)
            for c in ("par", "perp"):
                t = tt.loc[y, f"dv_{c}"]
                ce = corr["exponential"].loc[y]
                row[f"dv_{c}_truth"] = t
                row[f"dv_{c}_truth_err"] = tt.loc[y, f"dv_{c}_err"]
                row[f"dv_{c}_raw_rel"] = ct.loc[y, f"dv_{c}_raw"] / tt.loc[y, f"dv_{c}_raw"] - 1
                row[f"dv_{c}_blurred_rel"] = ce[f"dv_{c}_s{k}"] / t - 1
                row[f"dv_{c}_exp_rel"] = ce[f"dv_{c}_s{k}_exp"] / t - 1
                row[f"dv_{c}_exp_err_rel"] = ce[f"dv_{c}_s{k}_exp_err"] / t
                row[f"dv_{c}_power_rel"] = corr["power"].loc[y, f"dv_{c}_s{k}_exp"] / t - 1
                row[f"factor_{c}"] = ce[f"factor_{c}_s{k}"]
                if f"tau_over_interval_{c}" in ce:
                    row[f"tau_over_interval_{c}"] = ce[f"tau_over_interval_{c}"]
            if spec.get("rolling_rows"):
                kappa = 1.0 / spec["rolling_rows"]           # per px/frame (k = 1)
                V = abs(ct.loc[y, "v"]) * D                  # px per frame of the movie
                dvp = ct.loc[y, "dv_par"] * D
                row["rolling_speed_scale"] = kappa * V       # one side of the cell
                row["rolling_dv_par_rel"] = float(np.sqrt(1 + (kappa * V) ** 2 * V ** 2
                                                          / 2 / dvp ** 2) - 1)
            rows.append(row)
    return rows


def summarize(df):
    out = []
    for (movie, k), g in df.groupby(["movie", "stride"]):
        g = g[g["checked"] & (g["y"] < 7.0)]
        for what in ("raw", "blurred", "exp", "power"):
            vals = np.abs(np.concatenate([g[f"dv_par_{what}_rel"], g[f"dv_perp_{what}_rel"]]))
            out.append({"movie": movie, "stride": k, "values": what, "bins": len(g),
                        "E_pct": 100 * np.nanmax(vals) if vals.size else np.nan,
                        "mean_abs_pct": 100 * np.nanmean(vals) if vals.size else np.nan,
                        "unresolved": int(np.isnan(vals).sum()),
                        "over_5pct": int((vals > 0.05).sum())})
    return pd.DataFrame(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="docs/validation/camera_exposure")
    ap.add_argument("--movies", default=",".join(MOVIES))
    a = ap.parse_args(argv)
    rows = []
    t0 = time.process_time()
    for name in a.movies.split(","):
        rows += one_movie(name, MOVIES[name])
        if name == "R0":   # the correction a user who set the exposure would apply to R5's
            rows += [dict(r, movie="R0_as_R5") for r in
                     one_movie(name, MOVIES[name], exposure=MOVIES["R5"]["exposure"])]
    df = pd.DataFrame(rows)
    out = Path(a.out)
    df.to_csv(out.with_suffix(".csv"), index=False, float_format="%.6g")
    s = summarize(df)
    s.to_csv(out.parent / (out.name + "_summary.csv"), index=False, float_format="%.4g")
    print(s.to_string(index=False))
    print(json.dumps({"cpu_s": round(time.process_time() - t0, 1)}))


if __name__ == "__main__":
    main()
