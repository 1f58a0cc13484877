"""The locator's error estimate ``ep`` against the camera's real position errors.

Diagnosis only (nothing of it enters the pipeline, which never sees the truth).

Every feature is matched to the true layer grain under it (:func:`camera_paired.
match_features`: nearest true centre within 0.3 d after the median offset), so its
position error ``e`` (px, per coordinate) is known.  At one stride (about 1 tau) every
good step (both ends on the same true grain) gives the radial and along-flow components
of ``e1 - e0`` (the noise that reaches the step) and the noise the ``ep`` correction
assumes for it, ``ep0^2 + ep1^2``.  Their ratio splits exactly into two factors:

* ``static`` = mean(e_c^2 at both ends) / mean(ep^2 at both ends), component ``c``: how
  well ``ep`` states the size of one frame's error (1: right);
* ``1 - rho`` with ``rho`` the correlation of a grain's error in the two frames (a
  part of the error that the two frames share cancels in the step, which ``ep``, a
  one-frame error, cannot know);

``ratio`` = var(e1 - e0) / mean(ep0^2 + ep1^2) = ``static`` (1 - ``rho``) up to the
mean error (removed by the variance).  Per movie, radial bin (of the true midpoint) and
class of the step's grain (the worse of its two ends): ``hidden`` (truth ``visible`` <
0.95), else ``overlap`` (a true layer neighbour closer than 0.95 of the sum of the radii,
in projection), ``touch`` (closer than 1.15 of it), ``free``; and the brightness tercile
of the feature's ``mass``.  ``frac`` is the noise as a fraction of the layer's true
along-flow / radial variance in the bin (camera_paired's ``noise``), ``frac_ep`` what the
``ep`` correction subtracts there (camera_paired's ``corrected``, from the same steps).

    python benchmarks/camera_ep_misfit.py OUT.csv LABEL:MOVIE:TRACKS:STRIDE ...
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import _read, _resid_var, _truth, match_features, project, steps

from granshear.dem.camera import polar_geometry, read_camera_geometry
from granshear.measure.interval import subsample_tracks


def neighbour_ratio(truth):
    """Per truth row: nearest layer neighbour's distance over the sum of the two radii."""
    out = np.full(len(truth), np.inf)
    x, y, r = (truth[c].to_numpy(float) for c in ("x", "y", "radius"))
    for idx in truth.groupby("frame").indices.values():
        if idx.size < 2:
            continue
        d, j = cKDTree(np.c_[x[idx], y[idx]]).query(np.c_[x[idx], y[idx]], k=2)
        out[idx] = d[:, 1] / (r[idx] + r[idx][j[:, 1]])
    return out


def _classes(vis, nn):
    c = np.full(vis.size, "free", dtype=object)
    c[nn < 1.15] = "touch"
    c[nn < 0.95] = "overlap"
    c[vis < 0.95] = "hidden"
    return c


def misfit(label, movie, tracks, stride):
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    center, R = polar_geometry(g)
    truth = _truth(movie)
    # the truth's radius is in d, its x, y in px
    truth["nn"] = neighbour_ratio(truth.assign(radius=truth["radius"] * D))
    feats, shift = match_features(_read(tracks), truth, D)
    key = truth.set_index(["frame", "particle"])[["visible", "nn"]]
    ok = feats["tp"].to_numpy() >= 0
    k = pd.MultiIndex.from_arrays([feats["frame"].to_numpy()[ok], feats["tp"].to_numpy()[ok]])
    vis = np.full(len(feats), np.nan)
    nn = np.full(len(feats), np.nan)
    vis[ok] = key["visible"].reindex(k).to_numpy()
    nn[ok] = key["nn"].reindex(k).to_numpy()
    feats = feats.assign(vis=vis, nn=nn)
    cam = subsample_tracks(feats, stride).reset_index(drop=True)
    c0, c1 = steps(cam)
    tp = cam["tp"].to_numpy()
    ep = cam["ep"].to_numpy(float)
    good = (tp[c0] >= 0) & (tp[c0] == tp[c1]) & np.isfinite(ep[c0]) & np.isfinite(ep[c1]) \
        & (ep[c0] <= 0.1 * D) & (ep[c1] <= 0.1 * D)
    c0, c1 = c0[good], c1[good]
    x, y = cam["x"].to_numpy(), cam["y"].to_numpy()
    ex, ey = cam["ex"].to_numpy(), cam["ey"].to_numpy()
    # true ends (camera minus its error) for the bin and the projection directions
    tx0, ty0 = x[c0] - shift[0] - ex[c0], y[c0] - shift[1] - ey[c0]
    tx1, ty1 = x[c1] - shift[0] - ex[c1], y[c1] - shift[1] - ey[c1]
    yb = project(tx0, ty0, tx1, ty1, center, R, D)[0]
    # error components along the step's radial / azimuthal unit vectors, px
    cx, cy = center
    mx, my = 0.5 * (tx0 + tx1) - cx, 0.5 * (ty0 + ty1) - cy
    rr = np.hypot(mx, my)
    ux, uy = mx / rr, my / rr
    e_perp0, e_perp1 = ex[c0] * ux + ey[c0] * uy, ex[c1] * ux + ey[c1] * uy
    e_par0, e_par1 = -ex[c0] * uy + ey[c0] * ux, -ex[c1] * uy + ey[c1] * ux
    cls = _classes(np.fmin(cam["vis"].to_numpy()[c0], cam["vis"].to_numpy()[c1]),
                   np.fmin(cam["nn"].to_numpy()[c0], cam["nn"].to_numpy()[c1]))
    mass = 0.5 * (cam["mass"].to_numpy()[c0] + cam["mass"].to_numpy()[c1])
    q = np.quantile(mass, [1 / 3, 2 / 3])
    bright = np.where(mass < q[0], "dim", np.where(mass < q[1], "mid", "bright"))
    ep2 = ep[c0] ** 2 + ep[c1] ** 2
    tru = subsample_tracks(truth, stride).reset_index(drop=True)
    t0, t1 = steps(tru)
    tx, ty = tru["x"].to_numpy(), tru["y"].to_numpy()
    ytr, atr, rtr = project(tx[t0], ty[t0], tx[t1], ty[t1], center, R, D)
    rows = []
    gap = float(g["gap_d"])
    for b in range(int(np.floor(gap))):
        mb = (yb >= b) & (yb < b + 1)
        mt = (ytr >= b) & (ytr < b + 1)
        if mb.sum() < 200 or mt.sum() < 200:
            continue
        var_t = {"par": _resid_var(atr[mt], ytr[mt]) * D * D,
                 "perp": _resid_var(rtr[mt], ytr[mt]) * D * D}
        groups = [("all", mb)] + [(c, mb & (cls == c)) for c in
                                  ("free", "touch", "overlap", "hidden")] \
            + [(c, mb & (bright == c)) for c in ("dim", "mid", "bright")]
        for name, m in groups:
            if m.sum() < 100:
                continue
            row = {"movie": label, "stride": stride,
                   "interval_tau": stride * float(g["frame_interval_tau"]), "y": b + 0.5,
                   "class": name, "n": int(m.sum()), "share": m.sum() / mb.sum(),
                   "ep_rms_px": float(np.sqrt(0.5 * ep2[m].mean()))}
            for comp, e0, e1 in (("par", e_par0, e_par1), ("perp", e_perp0, e_perp1)):
                d = e1[m] - e0[m]
                noise = float(np.var(d, ddof=1))
                s0 = np.var(e0[m], ddof=1) + np.var(e1[m], ddof=1)
                rho = float(np.corrcoef(e0[m], e1[m])[0, 1])
                row[f"{comp}_err_rms_px"] = float(np.sqrt(0.5 * s0))
                row[f"{comp}_static"] = float(s0 / ep2[m].mean())
                row[f"{comp}_rho"] = rho
                row[f"{comp}_ratio"] = noise / float(ep2[m].mean())
                row[f"{comp}_frac"] = noise / var_t[comp]
                row[f"{comp}_frac_ep"] = float(ep2[m].mean()) / var_t[comp]
            rows.append(row)
    return pd.DataFrame(rows)


def main(out, *specs):
    parts = []
    for spec in specs:
        label, movie, tracks, stride = spec.split(":")
        parts.append(misfit(label, movie, tracks, int(stride)))
        print(parts[-1][parts[-1]["class"] == "all"].round(3).to_string(), flush=True)
    t = pd.concat(parts, ignore_index=True)
    t.to_csv(out, index=False, float_format="%.5g")


if __name__ == "__main__":
    main(*sys.argv[1:])
