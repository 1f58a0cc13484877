"""The camera against the truth, step by step: what the pipeline itself gets wrong.

Diagnosis only: nothing of this enters the pipeline, which never sees the truth.

``compare_camera`` compares the camera's profiles with the truth's, but the two are
different samples of grains (the camera also sees grains of the layer below through
the gaps, and misses some partly hidden layer grains), so over a short run their
means differ by more than the pipeline's own error.  Here every camera feature is
matched to the true layer grain under it (nearest true centre within 0.3 d, after
removing the median offset of all features, the highlight's shift), and every camera
step (a link between frames ``f`` and ``f + stride``) is classified:

* ``good``: both ends on the same true grain; the camera step is compared with that
  grain's true step over the same frames (a paired difference, small errors);
* ``swap``: the ends are on two different true grains (a wrong link);
* ``outside``: an end matches no layer grain (a grain outside the layer, or light no
  grain of the layer explains).

Per radial bin (the pipeline's bins and polar projection at the step's midpoint; a
planar movie with its polar equivalent):

* mean velocity (``total_v`` = camera / layer's truth - 1, the sum of the four):
  ``bias_v`` = mean(camera - true) over the good steps (binned at the true midpoint)
  over the layer's true mean (the pipeline's own error, with a block standard error
  over frames); ``sampling_v`` = the true mean of the grains the camera linked over
  the layer's true mean - 1; ``offset_v`` = the same true steps binned where the
  camera puts them (its features are shifted by the highlight) over binned where they
  are - 1; ``links_v`` = the camera's mean over all its steps over its mean over the
  good steps - 1;
* variances (each component, about the bin's least-squares line in ``y``), as
  fractions of the layer's true variance: ``noise`` = var(camera - true) over the good
  steps (the localization error that reaches a step), ``cov`` = 2 cov(true, camera -
  true), ``corrected`` = what the pipeline's noise correction subtracted (2 sigma^2 of
  its chosen source), ``links`` = var(all camera steps) - var(good camera steps),
  ``sampling`` = var(true, good) - var(true, layer), ``offset`` = the binning at the
  camera's positions (the rest); their sum is ``excess``, the camera's excess over the
  layer's truth before the noise correction, from which the pipeline subtracts
  ``corrected``; the relative error of a fluctuation is about half of
  ``excess - corrected``;
* ``err_corr``: the correlation of one grain's localization errors in the two frames
  of a step (1: a static error that cancels in a step; 0: independent errors).

    python benchmarks/camera_paired.py OUT.csv STRIDES MOVIE:TRACKS[:LABEL] ...

also draws OUT.png (the mean velocity's split for the first and the last two-wall
movies, the noise reaching the steps against the correction for every movie).

``TRACKS`` are the movie's tracks made by the pipeline (csv or parquet;
``granshear track`` or ``compare_camera``'s); ``STRIDES`` e.g. ``1,2,10``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from granshear.dem.camera import polar_geometry, read_camera_geometry
from granshear.measure.interval import profiles_at_strides, subsample_tracks

MATCH = 0.3  # d: a feature belongs to the nearest true grain within this distance


def _read(path):
    path = Path(path)
    return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)


def _truth(movie):
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    return pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))


def match_features(tracks, truth, D):
    """True particle under each feature (-1: none within MATCH d) and the position error."""
    tr = tracks.reset_index(drop=True)
    xy = tr[["x", "y"]].to_numpy(float)
    tp = np.full(len(tr), -1, np.int64)
    err = np.full((len(tr), 2), np.nan)
    groups = truth.groupby("frame").indices
    tx, ty, tpart = (truth[c].to_numpy() for c in ("x", "y", "particle"))
    d0 = []
    for f, idx in list(tr.groupby("frame").indices.items())[:10]:
        h = groups.get(f)
        if h is None:
            continue
        _, i = cKDTree(np.c_[tx[h], ty[h]]).query(xy[idx])
        d0.append(xy[idx] - np.c_[tx[h], ty[h]][i])
    shift = np.median(np.concatenate(d0), axis=0)
    for f, idx in tr.groupby("frame").indices.items():
        h = groups.get(f)
        if h is None:
            continue
        d, i = cKDTree(np.c_[tx[h], ty[h]]).query(xy[idx] - shift)
        ok = d < MATCH * D
        tp[idx[ok]] = tpart[h][i[ok]]
        err[idx[ok]] = xy[idx[ok]] - shift - np.c_[tx[h], ty[h]][i[ok]]
    return tr.assign(tp=tp, ex=err[:, 0], ey=err[:, 1]), shift


def steps(table):
    """Consecutive-frame steps of one particle: row indices (i0, i1)."""
    t = table.sort_values(["particle", "frame"])
    i = t.index.to_numpy()
    p, f = t["particle"].to_numpy(), t["frame"].to_numpy()
    ok = (p[1:] == p[:-1]) & (f[1:] == f[:-1] + 1)
    return i[:-1][ok], i[1:][ok]


def project(x0, y0, x1, y1, center, R, D):
    """(y of the midpoint in d, along, across) in d, as the profile code projects a step."""
    cx, cy = center
    mx, my = 0.5 * (x0 + x1) - cx, 0.5 * (y0 + y1) - cy
    r = np.hypot(mx, my)
    dx, dy = x1 - x0, y1 - y0
    along = (-my * dx + mx * dy) / r / D
    across = (mx * dx + my * dy) / r / D
    return (r - R) / D, along, across


def _resid_var(v, y):
    """Variance about the least-squares line in y (the profile code's shear correction)."""
    if v.size < 5:
        return np.nan
    A = np.c_[np.ones_like(y), y - y.mean()]
    res = v - A @ np.linalg.lstsq(A, v, rcond=None)[0]
    return float((res * res).sum() / (v.size - 2))


def _block_sem(values, frames, n_blocks=20):
    """Standard error of the mean of ``values`` from blocks of frames."""
    if values.size < 2 * n_blocks:
        return np.nan
    edges = np.quantile(frames, np.linspace(0, 1, n_blocks + 1))
    b = np.clip(np.searchsorted(edges, frames, side="right") - 1, 0, n_blocks - 1)
    means = np.array([values[b == k].mean() for k in range(n_blocks) if (b == k).any()])
    return float(means.std(ddof=1) / np.sqrt(means.size))


def paired(movie, tracks, strides, label):
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    center, R = polar_geometry(g)
    truth = _truth(movie)
    tracks = _read(tracks)
    feats, shift = match_features(tracks, truth, D)
    gap = float(g["gap_d"])
    fps = float(g.get("fps_for_speeds") or g["fps_for_speeds_in_c"])
    # what the pipeline's noise correction subtracted, per bin (2 sigma^2, d^2)
    prof = profiles_at_strides(tracks, strides, center=center, inner_radius=R,
                               grain_diameter=D, y_max=np.floor(gap), n_boot=20, rng=0)
    rows = []
    for s in strides:
        cam = subsample_tracks(feats, s).reset_index(drop=True)
        tru = subsample_tracks(truth, s).reset_index(drop=True)
        c0, c1 = steps(cam)
        t0, t1 = steps(tru)
        cx, cy = cam["x"].to_numpy(), cam["y"].to_numpy()
        yc, ac, rc = project(cx[c0], cy[c0], cx[c1], cy[c1], center, R, D)
        tpa, tpb = cam["tp"].to_numpy()[c0], cam["tp"].to_numpy()[c1]
        good = (tpa >= 0) & (tpa == tpb)
        swap = (tpa >= 0) & (tpb >= 0) & (tpa != tpb)
        # the true positions under the good links' ends: camera minus its error
        ex, ey = cam["ex"].to_numpy(), cam["ey"].to_numpy()
        gx0, gy0 = cx[c0] - shift[0] - ex[c0], cy[c0] - shift[1] - ey[c0]
        gx1, gy1 = cx[c1] - shift[0] - ex[c1], cy[c1] - shift[1] - ey[c1]
        yg, ag, rg = project(gx0, gy0, gx1, gy1, center, R, D)
        tx, ty = tru["x"].to_numpy(), tru["y"].to_numpy()
        yt, at, rt = project(tx[t0], ty[t0], tx[t1], ty[t1], center, R, D)
        fc = cam["frame"].to_numpy()[c0]
        sig = prof[s].metadata["noise"].get("sigma_px_per_bin")
        # error correlation of the two ends of the good steps (per component)
        e0 = np.c_[ex[c0], ey[c0]][good]
        e1 = np.c_[ex[c1], ey[c1]][good]
        for b in range(int(np.floor(gap))):
            mc = (yc >= b) & (yc < b + 1)    # camera steps, binned where the camera puts them
            mg = mc & good
            mp = (yg >= b) & (yg < b + 1) & good  # good steps, binned where the grain is
            mt = (yt >= b) & (yt < b + 1)
            if mg.sum() < 50 or mp.sum() < 50 or mt.sum() < 50:
                continue
            vt = at[mt].mean()
            d_along = ac[mp] - ag[mp]
            row = {"movie": label, "stride": s,
                   "interval": s * float(g["frame_interval_tau"]), "y": b + 0.5,
                   "n_camera": int(mc.sum()),
                   "n_truth": int(mt.sum()), "good": mg.sum() / mc.sum(),
                   "swap": (mc & swap).sum() / mc.sum(),
                   "outside": (mc & ~good & ~swap).sum() / mc.sum(),
                   "v_truth": vt * fps / s,
                   "total_v": ac[mc].mean() / vt - 1,
                   "bias_v": d_along.mean() / vt,
                   "bias_v_err": _block_sem(d_along, fc[mp]) / abs(vt),
                   "sampling_v": ag[mp].mean() / vt - 1,
                   "offset_v": ag[mg].mean() / ag[mp].mean() - 1,
                   "links_v": ac[mc].mean() / ac[mg].mean() - 1}
            eg = np.c_[e0[:, 0], e0[:, 1], e1[:, 0], e1[:, 1]][mp[good]]
            row["err_rms_px"] = float(np.sqrt(np.nanmean(eg ** 2)))
            row["err_corr"] = float(np.mean([np.corrcoef(eg[:, k], eg[:, k + 2])[0, 1]
                                             for k in (0, 1)]))
            noise2 = (2 * (sig[b] / D) ** 2) if sig and b < len(sig) and sig[b] else np.nan
            for comp, c, gg, t in (("par", ac, ag, at), ("perp", rc, rg, rt)):
                var_layer = _resid_var(t[mt], yt[mt])
                var_good_true = _resid_var(gg[mp], yg[mp])
                var_good_cam = _resid_var(c[mg], yc[mg])
                var_all_cam = _resid_var(c[mc], yc[mc])
                e = c[mp] - gg[mp]
                row[f"{comp}_noise"] = float(np.var(e, ddof=1)) / var_layer
                row[f"{comp}_cov"] = 2 * float(np.cov(gg[mp], e)[0, 1]) / var_layer
                row[f"{comp}_corrected"] = noise2 / var_layer
                row[f"{comp}_links"] = (var_all_cam - var_good_cam) / var_layer
                row[f"{comp}_offset"] = (var_good_cam - var_good_true - float(np.var(e, ddof=1))
                                         - 2 * float(np.cov(gg[mp], e)[0, 1])) / var_layer
                row[f"{comp}_sampling"] = (var_good_true - var_layer) / var_layer
                row[f"{comp}_excess"] = (var_all_cam - var_layer) / var_layer
                row[f"{comp}_dv_layer"] = float(np.sqrt(var_layer)) * fps / s
            rows.append(row)
    return pd.DataFrame(rows)


def figure(t, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.4))
    def near_one(m):  # the stride closest to one time unit
        b = t[t.movie == m]
        return int(b["stride"].to_numpy()[np.argmin(np.abs(np.log(b["interval"])))])

    two_wall = [m for m in t["movie"].unique() if not str(m).startswith("gravity")]
    picks = [(m, near_one(m)) for m in (two_wall[:1] + two_wall[-1:])]
    for (m, s), mk in zip(dict.fromkeys(picks), ("o", "s")):
        b = t[(t.movie == m) & (t.stride == s)]
        ax[0].errorbar(b.y, 100 * b.bias_v, 100 * b.bias_v_err, fmt=mk + "-", color="k",
                       label=f"{m}, stride {s}: pipeline's own (paired)")
        for q, c in (("sampling_v", "C0"), ("offset_v", "C1"), ("links_v", "C2"),
                     ("total_v", "C3")):
            ax[0].plot(b.y, 100 * b[q], mk + ":", color=c, mfc="none",
                       label=f"{m}: {q[:-2]}")
    ax[0].axhspan(-2, 2, color="0.9")
    ax[0].set(xlabel="y (d)", ylabel="camera / truth - 1, mean velocity (%)",
              ylim=(-15, 15), title="mean velocity, split")
    ax[0].legend(fontsize=6, ncol=2)
    for k, m in enumerate(t["movie"].unique()):
        b = t[(t.movie == m) & (t.stride == near_one(m))]
        ax[1].loglog(b.par_corrected, b.par_noise, "os^vD<>p"[k % 8], color=f"C{k % 10}",
                     label=f"{m} ({b.interval.iloc[0]:.2g} time units)")
    lim = [1e-2, 1e2]
    ax[1].plot(lim, lim, "k-", lw=0.5)
    ax[1].set(xlabel="noise the correction subtracts / true variance (dv_par)",
              ylabel="noise that reaches the steps / true variance",
              title="noise in ~1-time-unit steps against its correction")
    ax[1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(out, strides, *movies):
    strides = tuple(int(v) for v in strides.split(","))
    parts = []
    for spec in movies:
        movie, tracks, *lab = spec.split(":")
        parts.append(paired(movie, tracks, strides, lab[0] if lab else Path(movie).stem))
    t = pd.concat(parts, ignore_index=True)
    t.to_csv(out, index=False, float_format="%.5g")
    figure(t, str(Path(out).with_suffix(".png")))
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 40)
    print(t.round(4).to_string())


if __name__ == "__main__":
    main(*sys.argv[1:])
