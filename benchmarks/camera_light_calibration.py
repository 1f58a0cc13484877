"""The light-offset calibration on the rendered movies (docs/validation.md Sec. 10 (h)).

For each movie: render a still pair from its run with the movie's own camera (the same
``N_STILLS`` dump frames twice, under the movie's light and under it turned by 180
degrees, another noise seed), calibrate it as a user would (``measure_light_offset``,
the same locate parameters as ``granshear track``), and compare the offset with the
truth's (the median true centre - feature of the movie's tracks,
``camera_outline.truth_offset``; and, from the stills' own truth, the part that flips
with the light and the part that does not).  Then ``compare_camera`` on the movie's
tracks as located, shifted by the calibration and shifted by the truth's offset.

    python benchmarks/camera_light_calibration.py OUT_PREFIX WORKDIR \
        NAME:RUN:MOVIE:TRACKS:STRIDES [...]

writes ``OUT_PREFIX.csv`` (one row per movie: offsets, % of the truth's, errors, cost)
and ``OUT_PREFIX_profiles.csv`` (compare_camera's bins for the three shifts).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).parent))
from camera_outline import truth_offset  # noqa: E402

from granshear.dem.camera import compare_camera, read_camera_geometry  # noqa: E402
from granshear.dem.render import Camera, render_run  # noqa: E402
from granshear.measure.calibrate import measure_light_offset  # noqa: E402
from granshear.measure.locate import default_locate_parameters, locate_frames  # noqa: E402
from granshear.measure.reading import open_movie  # noqa: E402

N_STILLS = 5


def _movie_camera(movie, **over):
    c = json.loads(Path(str(movie) + ".meta.json").read_text())["parameters"]["camera"]
    for k in ("light", "shape", "center"):
        if c.get(k) is not None:
            c[k] = tuple(c[k])
    c.update(over)
    return Camera(**c)


def _still_split(a, b, D):
    """From the stills' own truth: the mean true - feature under each light; half their
    difference flips with the light, half their sum does not (px)."""
    out = []
    for movie in (a, b):
        m = open_movie(movie)
        lp = default_locate_parameters([m[0]], D, refine="fit")
        f = locate_frames(m, lp, progress=False)
        m.close()
        truth = pd.read_csv(Path(movie).with_name(Path(movie).stem + ".truth.csv"))
        d = []
        for k in truth.frame.unique():
            t = truth[truth.frame == k][["x", "y"]].to_numpy()
            q = f[f.frame == k][["x", "y"]].to_numpy()
            dist, j = cKDTree(t).query(q, distance_upper_bound=0.3 * D)
            ok = np.isfinite(dist)
            d.append(t[j[ok]] - q[ok])
        out.append(np.median(np.concatenate(d), axis=0))
    return 0.5 * (out[0] - out[1]), 0.5 * (out[0] + out[1])


def main(prefix, workdir, *specs):
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    rows, bins = [], []
    for spec in specs:
        name, run, movie, tracks, strides = spec.split(":")
        strides = tuple(int(v) for v in strides.split(","))
        g = read_camera_geometry(movie)
        D = float(g["px_per_d"])
        n_dump = round(g["n_frames"] * _movie_camera(movie).stride)
        every = max(1, n_dump // N_STILLS)
        stills = []
        t0 = time.process_time()
        for lab, az, seed in (("a", 0.0, 21), ("b", 180.0, 22)):
            out = work / f"{name}_still_{lab}.tif"
            cam = _movie_camera(movie, start=every // 2, stride=every, n_frames=N_STILLS,
                                light_azimuth=az, seed=seed)
            render_run(run, out, camera=cam, force=True)
            stills.append(out)
        t_render = time.process_time() - t0
        t0 = time.process_time()
        cal = measure_light_offset(stills[0], stills[1], D)
        t_cal = time.process_time() - t0
        tr = pd.read_parquet(tracks) if tracks.endswith(".parquet") else pd.read_csv(tracks)
        p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
        truth = pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))
        true = -truth_offset(tr, truth, D)
        flip, fixed = _still_split(*stills, D)
        off = np.array(cal.offset_px)
        u = true / np.hypot(*true)
        row = {"movie": name, "px_per_d": D, "n_stills": N_STILLS,
               "cal_dx_px": off[0], "cal_dy_px": off[1],
               "cal_err_dx_px": cal.offset_err_px[0], "cal_err_dy_px": cal.offset_err_px[1],
               "truth_dx_px": true[0], "truth_dy_px": true[1],
               "recovered_pct": 100 * float(off @ u) / np.hypot(*true),
               "miss_px": float(np.hypot(*(off - true))),
               "still_flip_dx_px": flip[0], "still_flip_dy_px": flip[1],
               "still_fixed_dx_px": fixed[0], "still_fixed_dy_px": fixed[1],
               "n_pairs": cal.n_pairs, "matched_fraction": cal.matched_fraction,
               "tile_spread_px": float(np.nanmax([np.hypot(*(np.array(t["offset_px"]) - off))
                                                  for t in cal.tiles if t["offset_px"]])),
               "cpu_render_s": t_render, "cpu_calibrate_s": t_cal}
        rows.append(row)
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()},
              flush=True)
        for lab, o in (("as located", np.zeros(2)), ("calibrated", off), ("truth", true)):
            r = compare_camera(movie, tracks=tr.assign(x=tr.x + o[0], y=tr.y + o[1]),
                               truth=truth, strides=strides, min_steps=500, n_boot=100)
            bins.append(r["table"].assign(movie=name, shift=lab, dx_px=o[0], dy_px=o[1]))
            t = r["table"]
            print(name, lab, " ".join(f"{y:.1f}:{100 * v:+.1f}" for y, v in
                                      zip(t["y"], t["v_rel"])), flush=True)
    pd.DataFrame(rows).to_csv(f"{prefix}.csv", index=False, float_format="%.5g")
    pd.concat(bins, ignore_index=True).to_csv(f"{prefix}_profiles.csv", index=False,
                                              float_format="%.5g")


if __name__ == "__main__":
    main(*sys.argv[1:])
