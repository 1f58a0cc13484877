"""Self-simulation of the step noise: the movie's forward model, without the truth.

Diagnosis only (docs/validation.md Sec. 10 (t); no rule reads it).  The question of
Sec. 10 (m) and (p): the noise correction needs the flowing grains' own two-frame error,
which neither ``ep`` (one frame's covariance) nor the static wall's grains give.  Can the
movie's own spot model give it, by injection and recovery?

Per movie, ``N_PAIRS`` frame pairs ``(f, f + stride)`` (stride 2, 0.98 tau, ``f`` evenly
spaced).  Each real frame is located as the occlusion pipeline locates it (the movie's own
locate parameters from its sample frames, ``camera_ep_rule._locator``: raw template, disc
``R``, edge ``w``, bandpass); its fit gives every grain's centre, amplitude and the
pairs' orders.  Those located grains are taken as the truth: a synthetic frame is drawn
from them with the same forward model (``_occlusion_kernels.render``: raw template,
occluding discs, the real frame's orders), plus the real frame's background (its
residual ``frame - model`` smoothed with a Gaussian of one grain diameter) plus white
Gaussian noise, rounded to the camera's integer counts.  Two noise levels:

* ``pixel``: the movie's pixel noise (``pixelnoise.pixel_noise_sigma`` of the real frame);
* ``residual``: the RMS (robust) of the real frame's unsmoothed residual about the
  background, i.e. the template's misfit to the grains taken as if it were white noise
  (an upper bracket: the misfit is spatially correlated and kept between frames).

The synthetic frames are located and refined from scratch (trackpy, then
``refine_occluded``), each recovered feature matched to the nearest injected grain within
0.3 d.  A step = one grain (the real frames' features linked by the movie's tracks)
recovered in both synthetic frames; its noise per coordinate is
``var(recovered step - injected step) / 2`` (radial and along-flow, d^2), binned by the
injected midpoint, as ``camera_static_noise.flow_noise`` bins the flowing grains' REAL
step noise (camera step minus the same grain's true step, here at stride 2 on all of the
movie's steps and on the sampled pairs alone), beside the ``ep`` prediction
``<ep0^2 + ep1^2> / 2`` of the same real steps.

    python benchmarks/camera_selfsim.py [OUT_CSV] [LABEL ...]
    python benchmarks/camera_selfsim.py summary [OUT_CSV]     # ratio ranges, S
    python benchmarks/camera_selfsim.py carried [OUT_CSV] [LABEL ...]   # model error carried
    python benchmarks/camera_selfsim.py append [OUT_CSV]      # its rows into the table

``carried`` (``run_movie_carried``): the second frame of a pair is drawn as the model of its
located grains plus the first real frame's residual, cut per grain and moved with it, so
the real frame's model error goes into the simulated step (two levels: ``carried``, and
``carried_pixel`` with fresh pixel noise on top).

Writes ``docs/validation/camera_selfsim.csv`` (one row per movie, bin and noise level);
about 2-4 min of CPU per movie at 30 pairs.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from camera_ep_rule import _locator
from camera_paired import MATCH, match_features, project, steps

from granshear.measure import _occlusion_kernels as _k
from granshear.measure.interval import subsample_tracks
from granshear.measure.locate import LocateParameters, _locate_one
from granshear.measure.occlusion import refine_occluded
from granshear.measure.pixelnoise import pixel_noise_sigma

MOVIES = {
    "W1": ("/work/runs22/W/W1.tif", "/work/runs23/W/W1.auto_gap.parquet"),
    "W2": ("/work/runs22/W/W2.tif", "/work/runs23/W/W2.auto_gap.parquet"),
    "H1": ("/work/runs21/holdout/H1.tif", "/work/runs21/holdout/H1.occlusion.parquet"),
}
STRIDE = 2
N_PAIRS = int(__import__("os").environ.get("SELFSIM_PAIRS", 30))
NOISES = ("pixel", "residual")


def _pipeline(tracks_path, movie):
    """The tracks' own locate parameters: their sidecar's, else (no sidecar) the
    occlusion pipeline's as ``track_movie`` derives them (``camera_ep_rule._locator``)."""
    side = Path(str(tracks_path) + ".meta.json")
    if side.exists():
        lp = LocateParameters(**json.loads(side.read_text())["parameters"]["locate"])
    else:
        lp = _locator(movie)[1]
    return lp


def _recover(img, t, lp):
    """A frame located as the tracks' pipeline locates it: x, y, ep (px)."""
    f = _locate_one(img, t, lp.trackpy_kwargs(), lp.refine_kwargs())
    if not len(f):
        return np.empty(0), np.empty(0), np.empty(0)
    return f["x"].to_numpy(), f["y"].to_numpy(), f["ep"].to_numpy()


def _model(frame_raw, info, tm, kw):
    """The forward model of the fitted grains of ``info`` (x, y, a and the orders) and
    the real frame's residual about it."""
    frame = np.asarray(frame_raw, float)
    ny, nx = frame.shape
    vals = np.append(np.asarray(tm.values, float), 0.0)
    model = _k.render(info["x"], info["y"], info["a"], float(tm.step), vals, ny, nx,
                      info["ptr"], info["idx"],
                      np.full(info["x"].size, float(kw["occluder_radius"])),
                      float(kw["edge_width"])).reshape(ny, nx)
    return model, frame - model


def _synth(model, bg, sigma, dtype, rng):
    """Model + background + white noise of RMS ``sigma``, rounded for an integer camera."""
    img = model + bg + rng.normal(0.0, sigma, model.shape)
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        img = np.clip(np.rint(img), info.min, info.max).astype(dtype)
    return img


def _nearest(xq, yq, xr, yr, tol):
    """Index into (xr, yr) of the nearest point to each query within ``tol`` (-1: none)."""
    if not len(xr):
        return np.full(len(xq), -1)
    d, i = cKDTree(np.c_[xr, yr]).query(np.c_[xq, yq])
    return np.where(d < tol, i, -1)


def _noise(d):
    """``var(d) / 2`` (d^2) and the same with ``|d - median|`` beyond 6 robust sigma
    left out (a mismatched grain, a linker's error: one outlier of 0.3 d outweighs a
    hundred steps' noise)."""
    d = np.asarray(d, float)
    if d.size < 20:
        return np.nan, np.nan
    med = np.median(d)
    s = 1.4826 * np.median(np.abs(d - med))
    k = np.abs(d - med) <= 6 * s
    return 0.5 * float(np.var(d, ddof=1)), 0.5 * float(np.var(d[k], ddof=1))


def _real_steps(feats, c, R, D, shift):
    """The movie's steps at ``STRIDE`` paired with the same grain's true step (as
    ``camera_static_noise.flow_noise``): true midpoint ``y`` (d), the radial and along
    errors of the step (d), ``<ep^2>`` of its ends (d^2), its first frame."""
    cam = subsample_tracks(feats, STRIDE).reset_index(drop=True)
    c0, c1 = steps(cam)
    tp = cam["tp"].to_numpy()
    good = (tp[c0] >= 0) & (tp[c0] == tp[c1])
    c0, c1 = c0[good], c1[good]
    cx, cy = cam["x"].to_numpy(), cam["y"].to_numpy()
    ex, ey = cam["ex"].to_numpy(), cam["ey"].to_numpy()
    _, ac, rc = project(cx[c0], cy[c0], cx[c1], cy[c1], c, R, D)
    yg, ag, rg = project(cx[c0] - shift[0] - ex[c0], cy[c0] - shift[1] - ey[c0],
                         cx[c1] - shift[0] - ex[c1], cy[c1] - shift[1] - ey[c1], c, R, D)
    ep = cam["ep"].to_numpy()
    f0 = feats["frame"].to_numpy()[c0]  # subsample_tracks keeps the row order
    return {"y": np.asarray(yg), "dr": np.asarray(rc - rg), "dt": np.asarray(ac - ag),
            "ep2": 0.5 * (ep[c0] ** 2 + ep[c1] ** 2) / D**2, "f0": f0}


def _fit_frame(mv, t, lp_occ, tm, kw, tracks, D):
    """Real frame ``t`` located and fitted with the movie's occlusion spot model: the
    raw frame, the fitted x, y, ep (px), the model and its residual, the fraction of the
    fitted grains within 0.25 D of a track's position and their particle ids (-1: none).
    Shared by ``run_movie`` and ``run_movie_carried``."""
    raw = mv[t]
    f = _locate_one(raw, t, lp_occ.trackpy_kwargs())
    x, y, _a, ep, info = refine_occluded(np.asarray(raw, float), f["x"].to_numpy(),
                                         f["y"].to_numpy(), tm, full=True, **kw)
    model, resid = _model(raw, info, tm, kw)
    tr = tracks[tracks.frame == t]
    j = _nearest(x, y, tr.x.to_numpy(), tr.y.to_numpy(), 0.25 * D)
    pid = np.where(j >= 0, tr.particle.to_numpy()[np.maximum(j, 0)], -1)
    return raw, x, y, ep, model, resid, float(np.mean(j >= 0)), pid


def run_movie(label, movie, tracks_path, rng):
    c0 = time.process_time()
    mv, lp_occ, tm, kw, _pvals = _locator(movie)  # the movie's occlusion spot model
    lp = _pipeline(tracks_path, movie)              # the tracks' pipeline (fit / occlusion)
    g = json.loads(Path(movie + ".meta.json").read_text())["diagnostics"]["camera_geometry"]
    D, gap, R = float(g["px_per_d"]), float(g["gap_d"]), float(g["inner_radius_px"])
    c = tuple(float(v) for v in g["center_px"])
    tracks = pd.read_parquet(tracks_path)
    n = len(mv)
    starts = np.unique(np.rint(np.linspace(0, n - STRIDE - 1, N_PAIRS)).astype(int))
    rows = []  # one per (pair, grain, noise)
    check = []
    for f0 in starts:
        ends = {}
        for t in (f0, f0 + STRIDE):
            raw, x, y, ep, model, resid, linked, pid = _fit_frame(mv, t, lp_occ, tm, kw,
                                                                  tracks, D)
            check.append(linked)
            bg = ndimage.gaussian_filter(resid, D)
            r = resid - bg
            s_res = float(1.4826 * np.median(np.abs(r - np.median(r))))
            s_pix = pixel_noise_sigma(np.asarray(raw))
            rec = {}
            for noise, s in (("pixel", s_pix), ("residual", s_res)):
                img = _synth(model, bg, s, np.asarray(raw).dtype, rng)
                rx, ry, rep = _recover(img, t, lp)
                k = _nearest(x, y, rx, ry, MATCH * D)
                kk = np.maximum(k, 0)
                rec[noise] = (np.where(k >= 0, rx[kk] if len(rx) else 0, np.nan),
                              np.where(k >= 0, ry[kk] if len(rx) else 0, np.nan),
                              np.where(k >= 0, rep[kk] if len(rx) else 0, np.nan), s)
            ends[t] = (pd.DataFrame({"pid": pid, "x": x, "y": y, "ep": ep}), rec)
        (a0, r0), (a1, r1) = ends[f0], ends[f0 + STRIDE]
        ia = pd.Series(np.arange(len(a0)), index=a0.pid)
        ib = pd.Series(np.arange(len(a1)), index=a1.pid)
        ia, ib = ia[~ia.index.duplicated(keep=False)], ib[~ib.index.duplicated(keep=False)]
        both = np.intersect1d(ia.index[ia.index >= 0], ib.index[ib.index >= 0])
        i0 = ia.loc[both].to_numpy()
        i1 = ib.loc[both].to_numpy()
        for noise in NOISES:
            rx0, ry0, rep0, s0 = (v[i0] if np.ndim(v) else v for v in r0[noise])
            rx1, ry1, rep1, s1 = (v[i1] if np.ndim(v) else v for v in r1[noise])
            rows.append(pd.DataFrame({
                "f0": f0, "noise": noise, "sigma0": s0, "sigma1": s1,
                "ix0": a0.x.to_numpy()[i0], "iy0": a0.y.to_numpy()[i0],
                "ix1": a1.x.to_numpy()[i1], "iy1": a1.y.to_numpy()[i1],
                "rx0": rx0, "ry0": ry0, "rx1": rx1, "ry1": ry1,
                "iep0": a0.ep.to_numpy()[i0], "iep1": a1.ep.to_numpy()[i1],
                "rep0": rep0, "rep1": rep1}))
    sim = pd.concat(rows, ignore_index=True)
    cpu_sim = time.process_time() - c0
    # the flowing grains' real step noise, paired with the truth
    truth = pd.read_csv(movie.replace(".tif", ".truth.csv"),
                        usecols=["frame", "particle", "x", "y"])
    feats, shift = match_features(tracks, truth, D)
    real = _real_steps(feats, c, R, D, shift)
    out = _tabulate(label, lp, sim, starts, real, c, R, D, gap, NOISES,
                    {"cpu_selfsim_s": cpu_sim, "linked_to_tracks": float(np.mean(check))})
    print(f"{label}: {len(starts)} pairs, {len(sim) // len(NOISES)} steps, selfsim "
          f"{cpu_sim:.0f} s CPU, real frames' grains linked to a track "
          f"{np.mean(check):.4f}", flush=True)
    return out


def summary(path="docs/validation/camera_selfsim.csv"):
    """Per movie and noise level: the ratios to the real (clipped) step noise of the
    self-simulated noise and of ``ep^2``, radial and along, in 4.5-7.5 d and in all bins
    (0.5-7.5 d): their range and ``S`` = rms of their logarithm."""
    t = pd.read_csv(path)
    t = t[t.y <= 7.5]
    rows = []
    for (m, nz), g in t.groupby(["movie", "noise"], sort=False):
        for rng_name, gg in (("4.5-7.5", g[g.y >= 4.5]), ("0.5-7.5", g)):
            sim = np.r_[gg.sim_radial_clip / gg.real_radial_clip,
                        gg.sim_tangential_clip / gg.real_tangential_clip]
            ep = np.r_[gg.ep2 / gg.real_radial_clip, gg.ep2 / gg.real_tangential_clip]
            rows.append({"movie": m, "noise": nz, "bins": rng_name,
                         "sim_min": sim.min(), "sim_max": sim.max(),
                         "sim_S": float(np.sqrt(np.mean(np.log(sim) ** 2))),
                         "ep_min": ep.min(), "ep_max": ep.max(),
                         "ep_S": float(np.sqrt(np.mean(np.log(ep) ** 2))),
                         "sim_spread": sim.max() / sim.min(), "ep_spread": ep.max() / ep.min(),
                         "cpu_s": float(g.cpu_selfsim_s.iloc[0]), "pairs": int(g.pairs.iloc[0])})
    s = pd.DataFrame(rows)
    s.to_csv(path.replace(".csv", "_summary.csv"), index=False, float_format="%.3g")
    print(s.round(2).to_string(index=False))


def fix_ep(path="docs/validation/camera_selfsim.csv"):
    """Recompute the real steps' ``<ep^2>`` columns of a written table (the truth-paired
    steps only; no frame is located)."""
    t = pd.read_csv(path)
    for label, g in t.groupby("movie"):
        movie, tracks_path = MOVIES[label]
        geo = json.loads(Path(movie + ".meta.json").read_text())
        geo = geo["diagnostics"]["camera_geometry"]
        D, R = float(geo["px_per_d"]), float(geo["inner_radius_px"])
        c = tuple(float(v) for v in geo["center_px"])
        truth = pd.read_csv(movie.replace(".tif", ".truth.csv"),
                            usecols=["frame", "particle", "x", "y"])
        feats, shift = match_features(pd.read_parquet(tracks_path), truth, D)
        real = _real_steps(feats, c, R, D, shift)
        for i, yb in zip(g.index, g.y):
            mr = (real["y"] >= yb - 0.5) & (real["y"] < yb + 0.5)
            t.loc[i, "ep2"] = float(np.nanmean(real["ep2"][mr]))
            t.loc[i, "ep_finite"] = float(np.isfinite(real["ep2"][mr]).mean())
    t.to_csv(path, index=False, float_format="%.5g")


CARRIED = ("carried", "carried_pixel")
PATCH = 0.6  # d: a pixel belongs to the nearest grain within this distance


def _carry(resid, x0, y0, x1, y1, D):
    """The residual of the first frame moved, per grain, with the grain: a pixel of the
    second frame nearest grain ``g`` (within ``PATCH`` d of its position ``(x1, y1)``)
    takes the residual at itself minus ``g``'s displacement (cubic spline); other
    pixels (no grain near, or a grain not linked: NaN ``x0``) keep theirs."""
    ny, nx = resid.shape
    py, px = np.mgrid[0:ny, 0:nx].astype(float)
    dx, dy = np.zeros_like(px), np.zeros_like(py)
    d, i = cKDTree(np.c_[x1, y1]).query(np.c_[px.ravel(), py.ravel()])
    ddx, ddy = x1 - x0, y1 - y0
    ok = (d < PATCH * D) & np.isfinite(ddx[i])
    dx.ravel()[ok] = ddx[i[ok]]
    dy.ravel()[ok] = ddy[i[ok]]
    return ndimage.map_coordinates(resid, [py - dy, px - dx], order=3, mode="nearest")


def _as_counts(img, dtype):
    if np.issubdtype(dtype, np.integer):
        info = np.iinfo(dtype)
        return np.clip(np.rint(img), info.min, info.max).astype(dtype)
    return img


def _tabulate(label, lp, sim, starts, real, c, R, D, gap, noises, extra):
    """Per noise level and 1-d bin of the injected midpoint: the recovered / injected
    step noise beside the real (truth-paired) step noise and ``ep^2`` (``nanmean``: a NaN
    ``ep`` is a singular fit); ``extra`` is added to every row.  Used by ``run_movie``
    and ``run_movie_carried``."""
    yi, ai, ri = (np.asarray(v, float) for v in project(
        sim.ix0.to_numpy(), sim.iy0.to_numpy(), sim.ix1.to_numpy(), sim.iy1.to_numpy(), c, R, D))
    _, ar, rr = (np.asarray(v, float) for v in project(
        sim.rx0.to_numpy(), sim.ry0.to_numpy(), sim.rx1.to_numpy(), sim.ry1.to_numpy(), c, R, D))
    ok = np.isfinite(ar) & np.isfinite(rr)
    sampled = np.isin(real["f0"], starts)
    out = []
    for noise in noises:
        isn = (sim.noise == noise).to_numpy()
        for yb in np.arange(0.5, np.ceil(gap), 1.0):
            inb = isn & (yi >= yb - 0.5) & (yi < yb + 0.5)
            m = inb & ok
            mr = (real["y"] >= yb - 0.5) & (real["y"] < yb + 0.5)
            row = {"movie": label, "refine": lp.refine, "noise": noise, "y": yb,
                   "sim_steps": int(m.sum()),
                   "sim_recovered": float(m.sum() / max(inb.sum(), 1))}
            for tag, (dr, dt) in (("sim", (rr[m] - ri[m], ar[m] - ai[m])),
                                  ("real", (real["dr"][mr], real["dt"][mr])),
                                  ("real_sample", (real["dr"][mr & sampled],
                                                   real["dt"][mr & sampled]))):
                if tag != "sim":
                    row[f"{tag}_steps"] = int(dr.size)
                for comp, d in (("radial", dr), ("tangential", dt)):
                    row[f"{tag}_{comp}"], row[f"{tag}_{comp}_clip"] = _noise(d)
            row["ep2"] = float(np.nanmean(real["ep2"][mr]))
            row["ep_finite"] = float(np.isfinite(real["ep2"][mr]).mean())
            row["sim_ep2"] = float(np.nanmean(0.5 * (sim.rep0[m] ** 2 + sim.rep1[m] ** 2))
                                   / D**2)
            row.update(sigma_px=float(sim.loc[isn, "sigma0"].mean()), pairs=len(starts))
            row.update(extra)
            out.append(row)
    return pd.DataFrame(out)


def run_movie_carried(label, movie, tracks_path, rng):
    """The self-simulation with the real frame's model error carried (Sec. 10 (t), last
    paragraph).  Per pair ``(f, f + STRIDE)`` both real frames are fitted (the truth:
    their located grains, linked through the movie's tracks).  The first synthetic
    frame is the real frame ``f`` itself (its model plus its whole residual); the
    second is the model of the grains located in frame ``f + STRIDE`` (their centres,
    amplitudes, orders) plus frame ``f``'s residual, each grain's patch moved with the
    grain (``_carry``).  The misfit that belongs to a grain travels with it; the
    misfit where neighbourhoods overlap changes as the grains move.  The first frame's
    error about its own fit is (for the occlusion pipeline) zero, so the recovered
    step minus the injected one is the change of the fit's error between the frames,
    which is what the real step error is.  ``carried``: no other noise (the first
    frame's pixel noise is carried with the residual, none is fresh);
    ``carried_pixel``: plus fresh white noise of the movie's pixel noise in both frames
    (the fresh part counted on top of the carried one: an upper bracket)."""
    c0 = time.process_time()
    mv, lp_occ, tm, kw, _pvals = _locator(movie)
    lp = _pipeline(tracks_path, movie)
    g = json.loads(Path(movie + ".meta.json").read_text())["diagnostics"]["camera_geometry"]
    D, gap, R = float(g["px_per_d"]), float(g["gap_d"]), float(g["inner_radius_px"])
    c = tuple(float(v) for v in g["center_px"])
    tracks = pd.read_parquet(tracks_path)
    n = len(mv)
    starts = np.unique(np.rint(np.linspace(0, n - STRIDE - 1, N_PAIRS)).astype(int))
    rows, check, carried_rms, resid_rms = [], [], [], []
    for f0 in starts:
        fr = {}
        for t in (f0, f0 + STRIDE):
            raw, x, y, ep, model, resid, linked, pid = _fit_frame(mv, t, lp_occ, tm, kw,
                                                                  tracks, D)
            check.append(linked)
            fr[t] = {"x": x, "y": y, "ep": ep, "pid": pid, "model": model, "resid": resid,
                     "s_pix": pixel_noise_sigma(np.asarray(raw)),
                     "dtype": np.asarray(raw).dtype}
        a, b = fr[f0], fr[f0 + STRIDE]
        # each grain of the second frame: its position in the first (NaN: not linked)
        ia = pd.Series(np.arange(len(a["x"])), index=a["pid"])
        ia = ia[~ia.index.duplicated(keep=False)]
        ia = ia[ia.index >= 0]
        jb = ia.reindex(b["pid"]).to_numpy()
        has = np.isfinite(jb) & (b["pid"] >= 0)
        jj = np.where(has, jb, 0).astype(int)
        bx0 = np.where(has, a["x"][jj], np.nan)
        by0 = np.where(has, a["y"][jj], np.nan)
        moved = _carry(a["resid"], bx0, by0, b["x"], b["y"], D)
        carried_rms.append(float(np.std(moved - a["resid"])))
        resid_rms.append(float(np.std(a["resid"])))
        for noise in CARRIED:
            img0, img1 = (np.asarray(mv[f0], float), b["model"] + moved)
            if noise == "carried_pixel":
                img0 = img0 + rng.normal(0.0, a["s_pix"], img0.shape)
                img1 = img1 + rng.normal(0.0, b["s_pix"], img1.shape)
            rec = []
            for img, fd, t in ((img0, a, f0), (img1, b, f0 + STRIDE)):
                rx, ry, rep = _recover(_as_counts(img, fd["dtype"]), t, lp)
                k = _nearest(fd["x"], fd["y"], rx, ry, MATCH * D)
                kk = np.maximum(k, 0)
                rec.append(tuple(np.where(k >= 0, v[kk] if len(rx) else 0, np.nan)
                                 for v in (rx, ry, rep)))
            (rx0, ry0, rep0), (rx1, ry1, rep1) = rec
            rows.append(pd.DataFrame({
                "f0": f0, "noise": noise,
                "sigma0": a["s_pix"] if noise == "carried_pixel" else 0.0,
                "ix0": bx0[has], "iy0": by0[has], "ix1": b["x"][has], "iy1": b["y"][has],
                "rx0": rx0[jj[has]], "ry0": ry0[jj[has]], "rx1": rx1[has], "ry1": ry1[has],
                "rep0": rep0[jj[has]], "rep1": rep1[has]}))
    sim = pd.concat(rows, ignore_index=True)
    cpu_sim = time.process_time() - c0
    truth = pd.read_csv(movie.replace(".tif", ".truth.csv"),
                        usecols=["frame", "particle", "x", "y"])
    feats, shift = match_features(tracks, truth, D)
    real = _real_steps(feats, c, R, D, shift)
    # frame f's own fit recovered by the tracks' pipeline: its error about the truth
    # taken (zero for the occlusion pipeline; `fit` on W2 differs)
    c0m = sim.noise == "carried"
    e0 = float(np.nanmedian(np.hypot(sim.rx0[c0m] - sim.ix0[c0m], sim.ry0[c0m] - sim.iy0[c0m])))
    extra = {"cpu_selfsim_s": cpu_sim, "linked_to_tracks": float(np.mean(check)),
             "carried_change_rms": float(np.mean(carried_rms)),
             "resid_rms": float(np.mean(resid_rms)), "frame0_median_err_px": e0}
    out = _tabulate(label, lp, sim, starts, real, c, R, D, gap, CARRIED, extra)
    print(f"{label}: {len(starts)} pairs, {len(sim) // len(CARRIED)} steps, carried "
          f"{cpu_sim:.0f} s CPU, residual rms {np.mean(resid_rms):.1f}, its change when "
          f"carried {np.mean(carried_rms):.1f}, frame-f median |err| {e0:.3g} px", flush=True)
    return out


def _run_movies(run, out, labels, seed):
    """``run`` on each movie of ``labels`` (all of MOVIES by default) with one generator
    of ``seed``, the table rewritten to ``out`` after each movie."""
    logging.disable(logging.WARNING)
    rng = np.random.default_rng(seed)
    tabs = []
    for lab in labels or tuple(MOVIES):
        tabs.append(run(lab, *MOVIES[lab], rng))
        pd.concat(tabs).to_csv(out, index=False, float_format="%.5g")


def main_carried(out="/tmp/camera_selfsim_carried.csv", *labels):
    _run_movies(run_movie_carried, out, labels, 2323)


def append(new="/tmp/camera_selfsim_carried.csv", path="docs/validation/camera_selfsim.csv"):
    """Replace the rows of ``new``'s noise levels in the table by ``new``'s."""
    t, a = pd.read_csv(path), pd.read_csv(new)
    t = t[~t.noise.isin(a.noise.unique())]
    pd.concat([t, a], ignore_index=True).to_csv(path, index=False, float_format="%.5g")


def main(out="docs/validation/camera_selfsim.csv", *labels):
    _run_movies(run_movie, out, labels, 23)


if __name__ == "__main__":
    if sys.argv[1:2] == ["summary"]:
        summary(*sys.argv[2:])
    elif sys.argv[1:2] == ["carried"]:
        main_carried(*sys.argv[2:])
    elif sys.argv[1:2] == ["append"]:
        append(*sys.argv[2:])
    elif sys.argv[1:2] == ["fix_ep"]:
        fix_ep(*sys.argv[2:])
    else:
        main(*sys.argv[1:])
