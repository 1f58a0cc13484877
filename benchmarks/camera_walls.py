"""The walls' glued grains in the camera's picture: what they do to the profiles.

Diagnosis of docs/validation.md Sec. 10 (g), "The walls' grains in the picture".
Two renderings of the same run (``granshear dem render RUN -o none.tif`` and
``... -o draw.tif --walls draw``), tracked the default way, are compared with their
truth by ``compare_camera`` at one stride, the last bin (up to the gap) kept:
without walls, with walls, and with walls and the wall margin measured from the
features (``wall_margin="auto"``).  The wall features are identified with the
run's own wall motion (``granshear.dem.walls``: a feature within 0.3 d of a wall
grain's centre in its frame; diagnosis only, the pipeline never sees it) and
counted per bin, with their speed.

    python benchmarks/camera_walls.py OUT.csv RUN_DIR NONE.tif:NONE_TRACKS \\
        DRAW.tif:DRAW_TRACKS [STRIDE]

writes OUT.csv (per case and bin: camera / truth - 1 of v, dv_par, dv_perp, v's paired
error, steps) and OUT_features.csv (per 1-d bin of the features' distance from the
inner wall: features, wall features of each wall, their fraction).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from granshear.dem.camera import compare_camera, polar_geometry, read_camera_geometry
from granshear.dem.render import Camera, _geometry, _run_files, _wall_grains


def wall_features(run_dir, movie, tracks):
    """``tracks`` with ``wall`` (0: none, 2: the moving wall's grain, 3: the resting one's)
    and ``yd`` (d from the inner wall's line)."""
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    (cx, cy), R = polar_geometry(g)
    run = _run_files(Path(run_dir))
    geo = _geometry(run, Camera())
    walls = _wall_grains(run, geo)
    with open(run.dump) as fh:
        fh.readline()
        s0 = int(fh.readline())
    every = int(run.production["dump_every"])
    side = json.loads(Path(str(movie) + ".meta.json").read_text())
    stride = int(side["parameters"]["camera"]["stride"])
    start = int(side["parameters"]["camera"]["start"])
    tr = tracks.copy()
    tr["wall"] = 0
    for f, grp in tr.groupby("frame"):
        c = walls.at(s0 + (start + int(f) * stride) * every)
        sel = np.mod(geo.lz - c["z"], geo.lz) < 2.5
        P = np.column_stack([cx + D * c["x"][sel], cy + D * c["y"][sel]])
        d, i = cKDTree(P).query(grp[["x", "y"]].to_numpy(), distance_upper_bound=0.3 * D)
        hit = np.isfinite(d)
        typ = np.zeros(len(grp), int)
        typ[hit] = c["type"][sel][i[hit]].astype(int)
        tr.loc[grp.index, "wall"] = typ
    tr["yd"] = (np.hypot(tr.x - cx, tr.y - cy) - R) / D
    return tr


def main(out, run_dir, none, draw, stride="5"):
    logging.disable(logging.WARNING)
    s = int(stride)
    rows = []
    for case, spec, margin in (("none", none, None), ("draw", draw, None),
                               ("draw, wall_margin auto", draw, "auto")):
        movie, tracks = spec.split(":")
        g = dict(read_camera_geometry(movie))
        g["gap_d"] = float(np.floor(g["gap_d"] + 0.5))  # keep the last bin, up to the gap
        res = compare_camera(movie, tracks=pd.read_parquet(tracks), geometry=g, strides=(s,),
                             min_steps=2000, n_boot=100, wall_margin=margin)
        t = res["table"][["stride", "y", "n_camera", "n_truth", "v_rel", "v_rel_err",
                          "dv_par_rel", "dv_perp_rel"]].copy()
        t.insert(0, "case", case)
        t["wall_margin_d"] = (res["walls"] or {}).get("margin_d", np.nan)
        rows.append(t)
        print(case, json.dumps(res["walls"], default=float), flush=True)
    table = pd.concat(rows, ignore_index=True)
    table.to_csv(out, index=False, float_format="%.5g")
    pd.set_option("display.width", 200)
    print(table.round(4).to_string())
    movie, tracks = draw.split(":")
    tr = wall_features(run_dir, movie, pd.read_parquet(tracks))
    b = np.floor(tr.yd) + 0.5
    feat = pd.DataFrame({"features": tr.groupby(b).size(),
                         "wall_inner": tr[tr.wall == 2].groupby(b[tr.wall == 2]).size(),
                         "wall_outer": tr[tr.wall == 3].groupby(b[tr.wall == 3]).size()}
                        ).fillna(0).astype(int)
    feat["wall_fraction"] = (feat.wall_inner + feat.wall_outer) / feat.features
    feat.index.name = "y"
    feat.to_csv(Path(out).with_name(Path(out).stem + "_features.csv"), float_format="%.5g")
    print(feat.round(4).to_string())
    nw = tr[tr.wall == 0]
    print(f"flowing features' y: min {nw.yd.min():.3f}, max {nw.yd.max():.3f} d; wall "
          f"features' y: inner max {tr.yd[tr.wall == 2].max():.3f}, outer min "
          f"{tr.yd[tr.wall == 3].min():.3f} d")


if __name__ == "__main__":
    main(*sys.argv[1:])
