"""How short are the camera's steps, and for which grains?  (Diagnosis only.)

Every camera feature is matched to the true grain under it as in
``camera_paired.py``; for the good links at ``STRIDE`` the along-flow camera step is
compared with the same grain's true step over the same frames, per radial bin and per
class of grain (by the truth's ``visible`` fraction of its disc and its ``depth`` below
the layer's top, the smaller / larger of the two ends):

* ``cov`` = 2 cov(true step, camera step - true step) / the layer's true variance: the
  term by which a step error correlated with the motion changes the measured variance
  (docs/validation.md Sec. 10 (e), (g));
* ``gain`` = 1 + cov(true, error) / var(true): the slope of the camera's step on the
  grain's (1: the camera follows the grain; < 1: its steps are short);
* ``noise`` = var(error) / the layer's true variance.

    python benchmarks/camera_step_gain.py OUT.csv MOVIE:TRACKS:STRIDE:LABEL [...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import _read, _resid_var, _truth, match_features, project, steps

from granshear.dem.camera import polar_geometry, read_camera_geometry
from granshear.measure.interval import subsample_tracks


def split(movie, tracks, stride, label):
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    center, R = polar_geometry(g)
    truth = _truth(movie)
    feats, shift = match_features(_read(tracks), truth, D)
    tv = truth.set_index(["frame", "particle"])[["visible", "depth"]]
    ok = feats["tp"].to_numpy() >= 0
    att = tv.reindex(pd.MultiIndex.from_arrays([feats["frame"], feats["tp"]]))
    for c in ("visible", "depth"):
        feats[c] = np.where(ok, att[c].to_numpy(), np.nan)
    cam = subsample_tracks(feats, stride).reset_index(drop=True)
    tru = subsample_tracks(truth, stride).reset_index(drop=True)
    c0, c1 = steps(cam)
    cx, cy = cam["x"].to_numpy(), cam["y"].to_numpy()
    _, ac, _ = project(cx[c0], cy[c0], cx[c1], cy[c1], center, R, D)
    tp = cam["tp"].to_numpy()
    good = (tp[c0] >= 0) & (tp[c0] == tp[c1])
    ex, ey = cam["ex"].to_numpy(), cam["ey"].to_numpy()
    yg, ag, _ = project(cx[c0] - shift[0] - ex[c0], cy[c0] - shift[1] - ey[c0],
                        cx[c1] - shift[0] - ex[c1], cy[c1] - shift[1] - ey[c1], center, R, D)
    vis = np.minimum(cam["visible"].to_numpy()[c0], cam["visible"].to_numpy()[c1])
    dep = np.maximum(cam["depth"].to_numpy()[c0], cam["depth"].to_numpy()[c1])
    t0, t1 = steps(tru)
    tx, ty = tru["x"].to_numpy(), tru["y"].to_numpy()
    yt, at, _ = project(tx[t0], ty[t0], tx[t1], ty[t1], center, R, D)
    rows = []
    for b in range(int(np.floor(float(g["gap_d"])))):
        mt = (yt >= b) & (yt < b + 1)
        var_layer = _resid_var(at[mt], yt[mt])
        mp = (yg >= b) & (yg < b + 1) & good
        for name, sel in (("all", mp), ("visible >= 0.95", mp & (vis >= 0.95)),
                          ("visible < 0.95", mp & (vis < 0.95)),
                          ("depth < 0.5 d", mp & (dep < 0.5)),
                          ("depth >= 0.5 d", mp & (dep >= 0.5))):
            if sel.sum() < 50:
                continue
            e, t = ac[sel] - ag[sel], ag[sel]
            c = np.cov(t, e)[0, 1]
            rows.append({"movie": label, "stride": stride,
                         "interval": stride * float(g["frame_interval_tau"]), "y": b + 0.5,
                         "grains": name, "n": int(sel.sum()), "fraction": sel.sum() / mp.sum(),
                         "cov": 2 * c / var_layer, "gain": 1 + c / np.var(t, ddof=1),
                         "noise": np.var(e, ddof=1) / var_layer})
    return pd.DataFrame(rows)


def main(out, *specs):
    parts = []
    for spec in specs:
        movie, tracks, stride, label = spec.split(":")
        parts.append(split(movie, tracks, int(stride), label))
    t = pd.concat(parts, ignore_index=True)
    t.to_csv(out, index=False, float_format="%.4g")
    pd.set_option("display.width", 200)
    print(t.round(3).to_string())


if __name__ == "__main__":
    main(*sys.argv[1:])
