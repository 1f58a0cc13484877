"""The static wall's glued grains as a truth-free reference for the locating noise.

Diagnosis only (docs/validation.md Sec. 10 (o)); no default of the pipeline is changed.

The outer cylinder is at rest and coated with glued grains (paper Sec. III); a camera that
shows it sees them as features whose apparent steps are pure locating noise, next to
flowing neighbours as slow as the slowest bins' grains.  For each movie (tracks with
trackpy's ``ep`` column, the truth table beside the movie):

1. *Static features, found without the truth*: tracks at least ``MIN_TRACK_TAU`` long whose
   mean radial position ``y`` (d from the inner wall's grain centres) lies within
   ``BAND`` of the outer wall's line ``y = gap`` and whose mean tangential speed is below
   ``STATIC_SPEED`` of the median speed of the flowing tracks 0.75-2 d inside that line.
   Checked with the truth: the share of their positions within 0.4 d of a flowing
   top-layer grain (the truth lists flowing grains only, so a real wall grain has none,
   unless a flowing grain passes in front of it).
2. At each stride: ``sigma_static^2 = <step^2> / 2`` per coordinate (radial, tangential;
   the wall is at rest, so the mean step is 0 and not subtracted), its bootstrap error
   over tracks, and the same steps' ``<(ep0^2 + ep1^2)> / 2``.  Against them, per bin of
   the flowing grains (camera step paired with the same true grain's step, as in
   ``camera_paired.py``): ``var(camera - true) / 2`` per coordinate and ``<ep0^2 +
   ep1^2> / 2`` of the same steps.
3. The fluctuations' camera / truth - 1 per bin with the noise estimators ``ep`` (the
   adopted pair's), ``auto`` (the default before it), ``static`` (2 sigma_static^2, the mean
   of the two coordinates, in every bin), ``ep_k`` (every ``ep`` scaled by ``sqrt(k)``,
   ``k = sigma_static^2 / <ep^2>`` of the static features) and ``ep_k_slowF`` (scaled only
   where the bin's camera speed is below ``F`` times the first bin's).  The truth through
   the same ``compute_profiles`` with ``static_error=0`` and the camera's wall margin;
   ``none``: the camera without any noise correction (what the others subtract from).

Usage (CPU ~3-5 min per movie at ``nice 19``)::

    python benchmarks/camera_static_noise.py --out docs/validation/camera_static
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from camera_paired import match_features, project, steps

from granshear.dem.camera import read_camera_geometry
from granshear.measure.interval import subsample_tracks
from granshear.measure.profiles import MAX_EP, compute_profiles
from granshear.measure.walls import wall_margins

BAND = 0.6            # d: a static feature's mean y within this of the outer wall's line
MIN_TRACK_TAU = 50.0  # tau: a static feature is tracked at least this long
STATIC_SPEED = 0.1    # of the median |v| of the flowing tracks 0.75-2 d inside the line
MIN_STEPS = 1000      # a bin counts with this many steps in camera and truth
N_BOOT = 1000
SLOW = (0.1, 0.3)     # estimator (iii): ep scaled where v < SLOW * v(first bin)

MOVIES = {
    "L": {"movie": "/tmp/walls21/L/movie.tif", "tracks": "/tmp/walls21/L/tracks.parquet",
          "truth": "/tmp/walls21/L/movie.truth.csv", "run": "/tmp/c10/long",
          "taus": (1, 2, 5)},
    "F1": {"movie": "/work/runs22/foreign/F1/movie.tif",
           "tracks": "/work/runs22/foreign/F1/tracks_auto.parquet",
           "truth": "/work/runs22/foreign/F1/movie.truth.csv",
           "calibration": "/work/runs22/foreign/F1/light.json",
           "run": "/work/runs22/fresh800", "taus": (1, 2, 5)},
}


def geometry(spec):
    side = Path(spec["movie"]).with_suffix(".camera.json")
    if side.exists():
        return json.loads(side.read_text())["camera_geometry"]
    return read_camera_geometry(spec["movie"])


def polar(x, y, center, R, D):
    """(y in d, angle) of positions in px."""
    dx, dy = x - center[0], y - center[1]
    return (np.hypot(dx, dy) - R) / D, np.arctan2(dy, dx)


def find_static(tracks, g, center, R):
    """Per track: length, mean y, mean speed (d/tau); and the static ones' ids."""
    D, gap, dt = g["px_per_d"], g["gap_d"], g["frame_interval_tau"]
    yd, th = polar(tracks["x"].to_numpy(), tracks["y"].to_numpy(), center, R, D)
    t = pd.DataFrame({"particle": tracks["particle"].to_numpy(), "frame": tracks["frame"],
                      "yd": yd, "th": th}).sort_values(["particle", "frame"])
    # unwrap the angle per track (a track never turns by pi between two frames)
    dth = np.diff(t["th"].to_numpy(), prepend=np.nan)
    new = np.r_[True, t["particle"].to_numpy()[1:] != t["particle"].to_numpy()[:-1]]
    dth = np.where(new, 0.0, (dth + np.pi) % (2 * np.pi) - np.pi)
    t["thu"] = np.cumsum(dth) - np.repeat(
        np.cumsum(dth)[new], np.diff(np.r_[np.flatnonzero(new), len(t)]))
    gr = t.groupby("particle")
    s = pd.DataFrame({"n": gr.size(), "ym": gr["yd"].mean(),
                      "span": gr["frame"].max() - gr["frame"].min(),
                      "turn": gr["thu"].last()})
    s["v"] = s["turn"] * (R / D + s["ym"]) / s["span"].clip(lower=1) / dt
    long_ = s["span"] * dt >= MIN_TRACK_TAU
    inner = long_ & (s["ym"] > gap - 2.0) & (s["ym"] < gap - 0.75)
    v_flow = float(s.loc[inner, "v"].abs().median())
    static = long_ & ((s["ym"] - gap).abs() < BAND) & (s["v"].abs() < STATIC_SPEED * v_flow)
    return s, s.index[static].to_numpy(), v_flow


def truth_share(tracks, truth, ids, D):
    """Share of the static features' positions within 0.4 d of a flowing true grain."""
    q = tracks[tracks["particle"].isin(ids)]
    groups = truth.groupby("frame").indices
    tx, ty = truth["x"].to_numpy(), truth["y"].to_numpy()
    near = n = 0
    for f, idx in q.groupby("frame").indices.items():
        h = groups.get(f)
        if h is None:
            continue
        d, _ = cKDTree(np.c_[tx[h], ty[h]]).query(q[["x", "y"]].to_numpy()[idx])
        near += int((d < 0.4 * D).sum())
        n += idx.size
    return near / max(n, 1)


def cell_share(tracks, ids, spec, center, D):
    """Share of the static features (mean position, the light's offset removed) within
    0.3 d of a glued grain of the outer wall (the run's data file, projected down the axis,
    every depth), and the median distance (d)."""
    from granshear.dem.walls import _read_data_walls

    q = tracks[tracks["particle"].isin(ids)].groupby("particle")[["x", "y"]].mean()
    q = q.to_numpy()
    if spec.get("calibration"):
        q = q + np.array(json.loads(Path(spec["calibration"]).read_text())["offset_px"])
    _, typ, _, pos = _read_data_walls(Path(spec["run"]) / "lammps" / "cell.data")
    r = np.hypot(pos[:, 0], pos[:, 1])
    outer = typ == max(set(typ), key=lambda k: r[typ == k].mean())
    xy = np.c_[center[0] + pos[outer, 0] * D, center[1] + pos[outer, 1] * D]
    d = cKDTree(xy).query(q)[0] / D
    return float((d < 0.3).mean()), float(np.median(d))


def static_steps(tracks, ids, stride, center, R, D):
    """Radial and tangential steps (d) and (ep0^2 + ep1^2) / 2 (d^2) of the static
    features at ``stride``, with each step's track."""
    q = tracks[tracks["particle"].isin(ids)]
    sub = subsample_tracks(q, stride).reset_index(drop=True)
    i0, i1 = steps(sub)
    x, y = sub["x"].to_numpy(), sub["y"].to_numpy()
    _, along, across = project(x[i0], y[i0], x[i1], y[i1], center, R, D)
    ep = sub["ep"].to_numpy()
    ep2 = 0.5 * (ep[i0] ** 2 + ep[i1] ** 2) / D**2
    span = int(q["particle"].max()) + 1
    return across, along, ep2, sub["particle"].to_numpy()[i0] % span


def boot_over_tracks(values, track, rng):
    """<values> and its bootstrap error over tracks."""
    u, inv = np.unique(track, return_inverse=True)
    s = np.bincount(inv, weights=values)
    n = np.bincount(inv).astype(float)
    pick = rng.integers(0, u.size, size=(N_BOOT, u.size))
    b = s[pick].sum(1) / n[pick].sum(1)
    return float(s.sum() / n.sum()), float(b.std(ddof=1))


def flow_noise(feats, truth, stride, center, R, D, shift, gap):
    """Per bin: the flowing grains' real step noise var(camera - true) / 2 per coordinate
    and <ep0^2 + ep1^2> / 2 of the same (paired) steps, d^2; the true steps' variance."""
    cam = subsample_tracks(feats, stride).reset_index(drop=True)
    c0, c1 = steps(cam)
    cx, cy = cam["x"].to_numpy(), cam["y"].to_numpy()
    tp = cam["tp"].to_numpy()
    good = (tp[c0] >= 0) & (tp[c0] == tp[c1])
    c0, c1 = c0[good], c1[good]
    ex, ey = cam["ex"].to_numpy(), cam["ey"].to_numpy()
    _, ac, rc = project(cx[c0], cy[c0], cx[c1], cy[c1], center, R, D)
    gx0, gy0 = cx[c0] - shift[0] - ex[c0], cy[c0] - shift[1] - ey[c0]
    gx1, gy1 = cx[c1] - shift[0] - ex[c1], cy[c1] - shift[1] - ey[c1]
    yg, ag, rg = project(gx0, gy0, gx1, gy1, center, R, D)
    ep = cam["ep"].to_numpy()
    ep2 = 0.5 * (ep[c0] ** 2 + ep[c1] ** 2) / D**2
    rows = []
    for b in range(int(np.ceil(gap))):
        m = (yg >= b) & (yg < b + 1)
        if m.sum() < 50:
            continue
        rows.append({"y": b + 0.5, "paired_steps": int(m.sum()),
                     "flow_noise_radial": 0.5 * float(np.var(rc[m] - rg[m], ddof=1)),
                     "flow_noise_tangential": 0.5 * float(np.var(ac[m] - ag[m], ddof=1)),
                     "flow_ep2": float(np.mean(ep2[m])),
                     "true_var_radial": float(np.var(rg[m], ddof=1)),
                     "true_var_tangential": float(np.var(ag[m], ddof=1))})
    return pd.DataFrame(rows)


def profiles(tracks, center, R, D, gap, margin, **kw):
    return compute_profiles(tracks, center=center, inner_radius=R, grain_diameter=D,
                            y_max=gap, wall_margin=margin, n_boot=50, rng=0, **kw).table


def run_movie(label, spec, rng):
    t0 = time.process_time()
    g = geometry(spec)
    D, gap, dt = float(g["px_per_d"]), float(g["gap_d"]), float(g["frame_interval_tau"])
    center = tuple(float(c) for c in g["center_px"])
    R = float(g["inner_radius_px"])
    tracks = pd.read_parquet(spec["tracks"])
    truth = pd.read_csv(spec["truth"])
    if tracks["frame"].max() != truth["frame"].max():
        sys.exit(f"{label}: tracks end at frame {tracks['frame'].max()}, the truth at "
                 f"{truth['frame'].max()}: not the same movie")
    cam_center = center
    if spec.get("calibration"):  # as `granshear profiles --calibration` does
        off = json.loads(Path(spec["calibration"]).read_text())["offset_px"]
        cam_center = (center[0] - off[0], center[1] - off[1])
    _summ, ids, v_flow = find_static(tracks, g, cam_center, R)
    share = truth_share(tracks, truth, ids, D)
    wall_share, wall_dist = cell_share(tracks, ids, spec, center, D)
    wm = wall_margins(tracks["x"].to_numpy(), tracks["y"].to_numpy(), center=cam_center,
                      inner_radius=R, grain_diameter=D, gap=gap)
    margin = float(wm["margin_d"])
    feats, shift = match_features(tracks, truth, D)
    ep_all = tracks["ep"].to_numpy()
    y_all, _ = polar(tracks["x"].to_numpy(), tracks["y"].to_numpy(), cam_center, R, D)
    st_rows, fl_rows, pr_rows = [], [], []
    for tau in spec["taus"]:
        s = max(1, round(tau / dt))
        rad, tan, ep2, trk = static_steps(tracks, ids, s, cam_center, R, D)
        s2r, s2r_e = boot_over_tracks(0.5 * rad**2, trk, rng)
        s2t, s2t_e = boot_over_tracks(0.5 * tan**2, trk, rng)
        e2, e2_e = boot_over_tracks(ep2, trk, rng)
        sig2 = 0.5 * (s2r + s2t)
        k = sig2 / e2
        st_rows.append({"movie": label, "stride": s, "interval_tau": s * dt,
                        "static_tracks": int(ids.size), "steps": int(rad.size),
                        "sigma2_radial": s2r, "sigma2_radial_err": s2r_e,
                        "sigma2_tangential": s2t, "sigma2_tangential_err": s2t_e,
                        "ep2": e2, "ep2_err": e2_e, "k": k,
                        "sigma_px": float(np.sqrt(sig2)) * D, "ep_px": float(np.sqrt(e2)) * D,
                        "mean_step_tangential": float(tan.mean()),
                        "v_flow_ref_d_per_tau": v_flow, "truth_near_share": share,
                        "outer_wall_share": wall_share, "outer_wall_dist_d": wall_dist,
                        "wall_margin_d": margin})
        fl = flow_noise(feats, truth, s, center, R, D, shift, gap)
        fl.insert(0, "interval_tau", s * dt)
        fl.insert(0, "stride", s)
        fl.insert(0, "movie", label)
        fl["sigma2_static_radial"], fl["sigma2_static_tangential"] = s2r, s2t
        fl["ep2_static"] = e2
        fl_rows.append(fl)
        # the estimators
        sub = subsample_tracks(tracks, s)
        tru = profiles(subsample_tracks(truth, s), center, R, D, gap, margin, static_error=0)
        base = profiles(sub, cam_center, R, D, gap, margin, noise_source="ep")
        v1 = float(base["v"].iloc[0])
        variants = {"ep": {"noise_source": "ep"}, "auto": {"noise_source": "auto"},
                    "static": {"static_error": float(np.sqrt(sig2)) * D},
                    "none": {"static_error": 0.0}}
        scaled = ep_all * np.sqrt(k)
        variants["ep_k"] = {"noise_source": "ep", "max_ep": MAX_EP * np.sqrt(k),
                                "_ep": scaled}
        for f in SLOW:
            slow_bins = np.flatnonzero(np.abs(base["v"].to_numpy()) < f * abs(v1))
            b_of = np.floor(y_all).astype(int)
            ep_f = np.where(np.isin(b_of, slow_bins), scaled, ep_all)
            variants[f"ep_k_slow{f:g}"] = {"noise_source": "ep", "max_ep": MAX_EP * np.sqrt(k),
                                               "_ep": ep_f}
        for name, kw in variants.items():
            epcol = kw.pop("_ep", None)
            tr = sub if epcol is None else subsample_tracks(tracks.assign(ep=epcol), s)
            cam = base if name == "ep" else profiles(tr, cam_center, R, D, gap, margin, **kw)
            c, t = cam.set_index("y"), tru.set_index("y")
            for y in c.index.intersection(t.index):
                ok = c.loc[y, "n"] >= MIN_STEPS and t.loc[y, "n"] >= MIN_STEPS
                pr_rows.append({"movie": label, "stride": s, "interval_tau": s * dt,
                                "estimator": name, "y": y, "checked": bool(ok),
                                "v_camera_over_v1": c.loc[y, "v"] / v1,
                                "v_rel": c.loc[y, "v"] / t.loc[y, "v"] - 1,
                                "dv_par_rel": c.loc[y, "dv_par"] / t.loc[y, "dv_par"] - 1,
                                "dv_perp_rel": c.loc[y, "dv_perp"] / t.loc[y, "dv_perp"] - 1,
                                "dv_par_err": c.loc[y, "dv_par_err"] / t.loc[y, "dv_par"],
                                "dv_perp_err": c.loc[y, "dv_perp_err"] / t.loc[y, "dv_perp"]})
        print(f"{label} stride {s} ({s * dt:.2f} tau): static {ids.size} tracks, "
              f"sigma2 r/t {s2r:.3g}/{s2t:.3g} d^2, ep2 {e2:.3g}, k {k:.3g}; "
              f"cpu {time.process_time() - t0:.0f} s", flush=True)
    return pd.DataFrame(st_rows), pd.concat(fl_rows), pd.DataFrame(pr_rows)


def summarize(pr):
    rows = []
    for (m, s, e), q in pr[pr["checked"]].groupby(["movie", "stride", "estimator"]):
        fl = np.nan_to_num(np.abs(q[["dv_par_rel", "dv_perp_rel"]].to_numpy()), nan=1.0)
        inner = (q["y"] < 7).to_numpy()
        outer = (q["y"] > 4).to_numpy()
        rows.append({"movie": m, "stride": s, "interval_tau": q["interval_tau"].iloc[0],
                     "estimator": e, "E_0.5-6.5": float(fl[inner].max()),
                     "mean_0.5-6.5": float(fl[inner].mean()),
                     "E_4.5-7.5": float(fl[outer].max()) if outer.any() else np.nan,
                     "E_all": float(fl.max())})
    return pd.DataFrame(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("movies", nargs="*", default=list(MOVIES))
    ap.add_argument("--out", default="docs/validation/camera_static")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    rng = np.random.default_rng(22)
    st, fl, pr = zip(*(run_movie(m, MOVIES[m], rng) for m in args.movies))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat(st).to_csv(f"{out}.csv", index=False, float_format="%.5g")
    pd.concat(fl).to_csv(f"{out}_flow.csv", index=False, float_format="%.5g")
    pr = pd.concat(pr)
    pr.to_csv(f"{out}_profiles.csv", index=False, float_format="%.5g")
    sm = summarize(pr)
    sm.to_csv(f"{out}_summary.csv", index=False, float_format="%.4g")
    print(sm.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
