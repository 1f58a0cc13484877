"""A step's locating error from the change of the grain's fit residual between its frames.

The rule: ``docs/validation/camera_stepres_rule.md`` (committed before any number of this
script).  Stage 1 (diagnosis, no package change): per known movie, 24 frame pairs at about
1 tau, each frame located as ``track_movie(refine="occlusion")`` locates it, every true
grain matched in both frames; ``R`` = var(e1 - e0) / predicted, per bin and component,
for ``frame`` (the current ``ep``) and the residual-change candidates ``step_local``,
``step_pair``, ``step_sandwich``, ``step_int`` (the rule's definitions); ``S`` = rms ln R.

    python benchmarks/camera_stepres.py sample OUT_DIR LABEL:MOVIE[:STRIDE] ...
    python benchmarks/camera_stepres.py decide OUT_DIR      # R, S, the rule's verdict
    python benchmarks/camera_stepres.py diag OUT_DIR        # quartiles (diagnosis only)
    python benchmarks/camera_stepres.py synth               # synthetic pairs of known truth

A movie's geometry is its ``.meta.json`` sidecar's or, for the foreign cameras, the
``movie.camera.json`` beside it; the truth ``<stem>.truth.csv`` beside it.  The stride
defaults to the one nearest 1 tau.  Per movie the steps are kept in
``OUT_DIR/steps_<LABEL>.parquet`` (for the diagnosis of the doc).
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_ep_rule import _locator
from camera_paired import _truth, match_features

from granshear.dem.camera import polar_geometry, read_camera_geometry
from granshear.errors import InputDataError
from granshear.measure import _error_kernels as _ek
from granshear.measure.locate import _locate_one
from granshear.measure.occlusion import refine_occluded

MODELS = ("frame", "step_local", "step_pair", "step_sandwich", "step_int")
BINS = (4.5, 5.5, 6.5)
N_PAIRS = 24
MAX_EP = 0.1  # d
MIN_STEPS = 100


def geometry(movie):
    """The camera geometry of a rendered movie (sidecar) or a foreign one (camera.json)."""
    try:
        return read_camera_geometry(movie)
    except InputDataError:
        p = Path(movie).with_name("movie.camera.json")
        return json.loads(p.read_text())["camera_geometry"]


def locator(movie):
    """The movie's occlusion locate parameters, as track_movie derives them (camera_ep_rule's
    locator, with the geometry of a foreign camera's ``movie.camera.json`` too)."""
    return _locator(movie, geometry(movie))


def locate_frame(mv, lp, tm, kw, pvals, t):
    """One frame located as the pipeline does; its residual image and each spot's disc."""
    frame = np.asarray(mv[t], dtype=float)
    f = _locate_one(mv[t], t, lp.trackpy_kwargs())
    x, y, _, err, info = refine_occluded(frame, f["x"].to_numpy(), f["y"].to_numpy(), tm,
                                         full=True, **kw)
    ny, nx = frame.shape
    e = info["residual"]
    count, off, J, _ = _ek.disc_jacobians(e.ravel(), info["x"], info["y"], info["a"],
                                          float(kw["fit_radius"]), ny, nx, float(tm.step),
                                          pvals, info["ptr"], info["idx"],
                                          float(kw["occluder_radius"]),
                                          float(kw["edge_width"]), 1.0)
    n = x.size
    count, off, J = count[:n], off[:n], J[:n]
    JtJ = np.einsum("npu,npv->nuv", J, J)
    det = np.linalg.det(JtJ)
    good = np.abs(det) > 1e-9 * np.prod(np.diagonal(JtJ, axis1=1, axis2=2), axis=1)
    JtJ[~good] = np.eye(3)
    C = np.linalg.inv(JtJ)
    c = np.where(good, 0.5 * (C[:, 0, 0] + C[:, 1, 1]), np.nan)
    feats = pd.DataFrame({"frame": t, "x": x, "y": y, "ep_frame": err, "fi": np.arange(n),
                          "c": c})
    return feats, {"e": e, "x": x, "y": y, "count": count, "off": off, "J": J, "C": C}


def _bilinear(img, qx, qy):
    """``img`` at (qx, qy) (same fractional part for all), and the weights' sum of squares;
    None outside."""
    ny, nx = img.shape
    x0, y0 = np.floor(qx).astype(np.int64), np.floor(qy).astype(np.int64)
    if x0.min() < 0 or y0.min() < 0 or x0.max() + 1 >= nx or y0.max() + 1 >= ny:
        return None, None
    u, v = qx - x0, qy - y0
    val = ((1 - u) * (1 - v) * img[y0, x0] + u * (1 - v) * img[y0, x0 + 1]
           + (1 - u) * v * img[y0 + 1, x0] + u * v * img[y0 + 1, x0 + 1])
    w = float(((1 - u[0]) ** 2 + u[0] ** 2) * ((1 - v[0]) ** 2 + v[0] ** 2))
    return val, w


def step_residuals(s0, s1, i0, i1, h):
    """Per step: the change's sum of squares and degrees of freedom (bilinear, aligned in
    the grain's frame), the integer-offset variant's, and the change on the disc grid."""
    G = 2 * h + 1
    n = i0.size
    ss, dof = np.full(n, np.nan), np.full(n, np.nan)
    ss_i, dof_i = np.full(n, np.nan), np.full(n, np.nan)
    grid = np.zeros((n, G, G))
    mask = np.zeros((n, G, G), dtype=bool)
    e0, e1 = s0["e"], s1["e"]
    for k in range(n):
        a, b = i0[k], i1[k]
        m0 = s0["count"][a]
        if m0 <= 3:
            continue
        off = s0["off"][a, :m0]
        ix0 = int(np.rint(s0["x"][a])) + off[:, 0]
        iy0 = int(np.rint(s0["y"][a])) + off[:, 1]
        r0 = e0[iy0, ix0]
        qx = ix0 - s0["x"][a] + s1["x"][b]
        qy = iy0 - s0["y"][a] + s1["y"][b]
        r1, w = _bilinear(e1, qx, qy)
        if r1 is not None:
            d = r1 - r0
            ss[k] = float(d @ d)
            dof[k] = (1.0 + w) * (m0 - 3)
            grid[k, off[:, 1] + h, off[:, 0] + h] = d
            mask[k, off[:, 1] + h, off[:, 0] + h] = True
        m1 = s1["count"][b]
        off1 = s1["off"][b, :m1]
        c0 = set(map(tuple, off))
        common = np.array([o for o in map(tuple, off1) if o in c0], dtype=np.int64)
        if common.shape[0] > 3:
            jx0, jy0 = int(np.rint(s0["x"][a])), int(np.rint(s0["y"][a]))
            jx1, jy1 = int(np.rint(s1["x"][b])), int(np.rint(s1["y"][b]))
            d = (e1[jy1 + common[:, 1], jx1 + common[:, 0]]
                 - e0[jy0 + common[:, 1], jx0 + common[:, 0]])
            ss_i[k] = float(d @ d)
            dof_i[k] = 2.0 * (common.shape[0] - 3)
    return ss, dof, ss_i, dof_i, grid, mask


def pooled_correlation(grid, mask, L):
    """Correlation of the residual changes on lags -L..L pooled over the steps' discs."""
    n, G, _ = grid.shape
    m = mask.astype(float)
    c0 = float((grid * grid).sum() / max(m.sum(), 1.0))
    rho = np.zeros((2 * L + 1, 2 * L + 1))
    if c0 <= 0:
        rho[L, L] = 1.0
        return rho
    for dy in range(-L, L + 1):
        for dx in range(-L, L + 1):
            ya, yb = max(0, -dy), min(G, G - dy)
            xa, xb = max(0, -dx), min(G, G - dx)
            s = (slice(None), slice(ya, yb), slice(xa, xb))
            t = (slice(None), slice(ya + dy, yb + dy), slice(xa + dx, xb + dx))
            cnt = float((m[s] * m[t]).sum())
            if cnt > 0:
                rho[dy + L, dx + L] = float((grid[s] * grid[t]).sum() / cnt) / c0
    rho[L, L] = 1.0
    return rho


def _sandwich_c(s, idx, rho, L):
    """``(C meat C)`` per spot ``idx`` of frame state ``s``: its (xx + yy) / 2."""
    meat = _ek.sandwich_meat(np.ascontiguousarray(s["count"][idx]),
                             np.ascontiguousarray(s["off"][idx]),
                             np.ascontiguousarray(s["J"][idx]), np.ascontiguousarray(rho), L)
    C = s["C"][idx]
    cov = np.einsum("nuv,nvw,nwz->nuz", C, meat, C)
    return 0.5 * np.clip(cov[:, 0, 0] + cov[:, 1, 1], 0, None)


def sample_movie(label, movie, stride=None):
    """The steps of one movie's 24 frame pairs with every model's predicted variance."""
    logging.disable(logging.WARNING)
    c0 = time.process_time()
    g = geometry(movie)
    D = float(g["px_per_d"])
    s = int(stride) if stride else max(1, round(1.0 / float(g["frame_interval_tau"])))
    center, Rin = polar_geometry(g)
    mv, lp, tm, kw, pvals = locator(movie)
    h = int(math.ceil(float(kw["fit_radius"])))
    L = math.ceil(0.5 * float(kw["fit_radius"]))
    n = len(mv)
    starts = np.unique(np.rint(np.linspace(0, n - s - 1, N_PAIRS)).astype(int))
    truth = _truth(movie)
    out = []
    for f0 in starts:
        fa, sa = locate_frame(mv, lp, tm, kw, pvals, int(f0))
        fb, sb = locate_frame(mv, lp, tm, kw, pvals, int(f0 + s))
        feats = pd.concat([fa, fb], ignore_index=True)
        tr = truth[truth.frame.isin((f0, f0 + s))]
        m, shift = match_features(feats, tr, D)
        m = m[m.tp >= 0]
        a = m[m.frame == f0].set_index("tp")
        b = m[m.frame == f0 + s].set_index("tp")
        j = a.add_suffix("0").join(b.add_suffix("1"), how="inner")
        if not len(j):
            continue
        i0, i1 = j.fi0.to_numpy(np.int64), j.fi1.to_numpy(np.int64)
        ss, dof, ss_i, dof_i, grid, mask = step_residuals(sa, sb, i0, i1, h)
        ok = np.isfinite(ss)
        s2_pair = float(ss[ok].sum() / dof[ok].sum())
        rho = pooled_correlation(grid[ok], mask[ok], L)
        sw0, sw1 = _sandwich_c(sa, i0, rho, L), _sandwich_c(sb, i1, rho, L)
        tx0, ty0 = j.x0 - shift[0] - j.ex0, j.y0 - shift[1] - j.ey0
        tx1, ty1 = j.x1 - shift[0] - j.ex1, j.y1 - shift[1] - j.ey1
        mx, my = 0.5 * (tx0 + tx1) - center[0], 0.5 * (ty0 + ty1) - center[1]
        rr = np.hypot(mx, my)
        ux, uy = (mx / rr).to_numpy(), (my / rr).to_numpy()
        ex0, ey0, ex1, ey1 = (j[c].to_numpy() for c in ("ex0", "ey0", "ex1", "ey1"))
        c0_, c1_ = j.c0.to_numpy(), j.c1.to_numpy()
        out.append(pd.DataFrame({
            "movie": label, "f0": int(f0), "y": ((rr - Rin) / D).to_numpy(),
            "d_perp": (ex1 - ex0) * ux + (ey1 - ey0) * uy,
            "d_par": -(ex1 - ex0) * uy + (ey1 - ey0) * ux,
            "ep0": j.ep_frame0.to_numpy(), "ep1": j.ep_frame1.to_numpy(), "c0": c0_, "c1": c1_,
            "s2_local": ss / dof, "s2_pair": s2_pair, "s2_int": ss_i / dof_i,
            "sand": s2_pair * (sw0 + sw1), "D": D,
            "s2_frame0": float(np.nanmedian(j.ep_frame0 ** 2 / c0_)),
            "s2_frame1": float(np.nanmedian(j.ep_frame1 ** 2 / c1_))}))
    st = pd.concat(out, ignore_index=True)
    st["pred_frame"] = st.ep0 ** 2 + st.ep1 ** 2
    st["pred_step_local"] = st.s2_local * (st.c0 + st.c1)
    st["pred_step_pair"] = st.s2_pair * (st.c0 + st.c1)
    st["pred_step_sandwich"] = st.sand
    st["pred_step_int"] = st.s2_int * (st.c0 + st.c1)
    print(f"{label}: stride {s}, {len(st)} steps, {time.process_time() - c0:.0f} s",
          flush=True)
    return st


def ratios(st):
    """R per movie, model, bin, component from the steps table."""
    rows = []
    for label, t in st.groupby("movie", sort=False):
        D = float(t.D.iloc[0])
        ok = (np.isfinite(t.ep0) & np.isfinite(t.ep1) & (t.ep0 <= MAX_EP * D)
              & (t.ep1 <= MAX_EP * D))
        for model in MODELS:
            p = t[f"pred_{model}"]
            okm = ok & np.isfinite(p)
            for y in BINS:
                mb = okm & (t.y >= y - 0.5) & (t.y < y + 0.5)
                for comp in ("perp", "par"):
                    d = t.loc[mb, f"d_{comp}"].to_numpy()
                    if d.size < MIN_STEPS:
                        continue
                    noise = float(np.var(d, ddof=1))
                    pred = float(p[mb].mean())
                    # diagnosis only: steps beyond 6 robust sigma (a mismatched grain) out
                    med = np.median(d)
                    keep = np.abs(d - med) <= 6 * 1.4826 * np.median(np.abs(d - med))
                    noise_cut = float(np.var(d[keep], ddof=1))
                    pred_cut = float(p[mb][keep].mean())
                    rows.append({"movie": label, "model": model, "y": y, "component": comp,
                                 "n": int(d.size), "noise_px2": noise, "pred_px2": pred,
                                 "R": noise / pred, "cut_frac": float(1 - keep.mean()),
                                 "noise_cut_px2": noise_cut, "R_cut": noise_cut / pred_cut})
    return pd.DataFrame(rows)


def decide(out_dir):
    """Stage 1's score per model (overall and per movie) and the rule's verdict."""
    out_dir = Path(out_dir)
    st = pd.concat([pd.read_parquet(p) for p in sorted(out_dir.glob("steps_*.parquet"))],
                   ignore_index=True)
    r = ratios(st)
    r.to_csv(out_dir / "stepres_sample.csv", index=False, float_format="%.5g")

    def score(x):
        return float(np.sqrt(np.mean(np.log(x) ** 2)))

    S = r.groupby("model")["R"].apply(score).to_dict()
    S_cut = r.groupby("model")["R_cut"].apply(score).to_dict()
    per = r.groupby(["movie", "model"])["R"].apply(score).unstack()
    meanR = r.groupby(["movie", "model"])["R"].apply(
        lambda x: float(np.exp(np.mean(np.log(x))))).unstack()
    cands = [m for m in MODELS if m != "frame"]
    best = min(cands, key=lambda m: S[m])
    wins = float((per[best] < per["frame"]).mean())
    passed = bool(S[best] <= 0.75 * S["frame"] and S["frame"] - S[best] >= 0.10
                  and wins >= 2 / 3)
    per_cut = r.groupby(["movie", "model"])["R_cut"].apply(score).unstack()
    dec = {"S": S, "S_cut_diagnosis": S_cut, "winner": best, "movies_better": wins,
           "passed": passed,
           "per_movie_S": per.round(4).to_dict(orient="index"),
           "per_movie_geomean_R": meanR.round(4).to_dict(orient="index"),
           "per_movie_S_cut_diagnosis": per_cut.round(4).to_dict(orient="index")}
    (out_dir / "stepres_sample.decision.json").write_text(json.dumps(dec, indent=1) + "\n")
    print(json.dumps({k: dec[k] for k in ("S", "S_cut_diagnosis", "winner", "movies_better",
                                          "passed")},
                     indent=1))
    print(per.round(3).to_string())
    print(meanR.round(3).to_string())
    print(per_cut.round(3).to_string())


def diag(out_dir):
    """Diagnosis only (no rule reads it), bins 4.5-6.5 d: does the residual change follow
    the step noise *within* a movie?  Steps split into quartiles of their own
    ``s2_local``: noise over the ``frame`` prediction per quartile, and the quartiles'
    mean ``s2_local`` over the movie's; the spread of ``ln R`` across movies (a constant
    factor removed) per model."""
    out_dir = Path(out_dir)
    st = pd.concat([pd.read_parquet(p) for p in sorted(out_dir.glob("steps_*.parquet"))],
                   ignore_index=True)
    rows = []
    for label, t in st.groupby("movie", sort=False):
        D = float(t.D.iloc[0])
        t = t[np.isfinite(t.ep0) & np.isfinite(t.ep1) & (t.ep0 <= MAX_EP * D)
              & (t.ep1 <= MAX_EP * D) & np.isfinite(t.s2_local)
              & (t.y >= 4.0) & (t.y < 7.0)]
        q = pd.qcut(t.s2_local, 4, labels=False)
        keep = np.ones(len(t), dtype=bool)
        for c in ("d_perp", "d_par"):
            d = t[c].to_numpy()
            med = np.median(d)
            keep &= np.abs(d - med) <= 6 * 1.4826 * np.median(np.abs(d - med))
        tc = t[keep]
        n_all = 0.5 * (t.d_perp.var() + t.d_par.var())
        n_cut = 0.5 * (tc.d_perp.var() + tc.d_par.var())
        for k in range(4):
            u = t[q == k]
            uc = t[(q == k) & keep]
            noise = 0.5 * (u.d_perp.var() + u.d_par.var())
            noise_c = 0.5 * (uc.d_perp.var() + uc.d_par.var())
            rows.append({"movie": label, "quartile": k + 1, "n": len(u),
                         "cut_frac": float(1 - len(uc) / len(u)),
                         "noise_cut_rel": float(noise_c / n_cut),
                         "R_cut_frame": float(noise_c / uc.pred_frame.mean()),
                         "R_cut_step_local": float(noise_c / uc.pred_step_local.mean()),
                         "s2_local_rel": float(u.s2_local.mean() / t.s2_local.mean()),
                         "noise_rel": float(noise / n_all),
                         "pred_frame_rel": float(u.pred_frame.mean() / t.pred_frame.mean()),
                         "s2_step_over_s2_frame": float(u.s2_local.mean()
                         / (0.5 * (u.s2_frame0 + u.s2_frame1)).mean())})
    d = pd.DataFrame(rows)
    d.to_csv(out_dir / "stepres_quartiles.csv", index=False, float_format="%.4g")
    print(d.round(3).to_string())
    r = pd.read_csv(out_dir / "stepres_sample.csv")
    spread = r.groupby("model")["R"].apply(lambda x: float(np.std(np.log(x)))).to_dict()
    print("std of ln R over movies x bins x components:", json.dumps(spread, indent=1))


def synth():
    """Synthetic frame pairs of known truth (the tests' lit discs, 12 px, white noise 0.03,
    120 draws per case): var(e1 - e0) over the ``frame`` and the ``step_local``
    prediction, for a lone grain (sharp; blurred 1.3 px with a sharp model: a persistent
    misfit) and a grain 0.7 D behind another (blur 1.3 px; the pair moving together; the
    occluder moving 0.18 D relative to it: a changing misfit)."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "tests" / "measure"))
    from disc_helpers import camera_template, draw_discs

    from granshear.measure.occlusion import filtered_profile

    D, R, SS, FIT_R, STEP, SHAPE, N = 12.0, 6.0, 13, 4.5, 0.5, (64, 72), 120
    rng = np.random.default_rng(5)

    def state(img, tm, pv, x0, y0):
        x, y, _, e, info = refine_occluded(img, x0 + 0.2, y0 - 0.2, tm, noise_size=0.0,
                                           smoothing_size=SS, fit_radius=FIT_R,
                                           occluder_radius=R, edge_width=1.0, full=True)
        count, off, J, _ = _ek.disc_jacobians(info["residual"].ravel(), info["x"], info["y"],
                                              info["a"], FIT_R, *SHAPE, STEP, pv,
                                              info["ptr"], info["idx"], R, 1.0, 1.0)
        C = np.linalg.inv(np.einsum("npu,npv->nuv", J, J))
        return x, y, e, {"e": info["residual"], "x": x, "y": y, "count": count, "off": off,
                         "J": J, "c": 0.5 * (C[:, 0, 0] + C[:, 1, 1])}

    def case(name, g0, g1, blur_img, blur_tm):
        tm = camera_template(R, D, STEP, blur_tm)
        pv = np.append(filtered_profile(tm, noise_size=0.0, smoothing_size=SS).values, 0.0)
        c0, c1 = draw_discs(g0, R, SHAPE, blur_img), draw_discs(g1, R, SHAPE, blur_img)
        t0, t1 = np.array([g[:2] for g in g0]), np.array([g[:2] for g in g1])
        d, pf, ps = [], [], []
        for _ in range(N):
            x0, y0, e0, s0 = state(c0 + 0.03 * rng.standard_normal(SHAPE), tm, pv, t0[:, 0],
                                   t0[:, 1])
            x1, y1, e1, s1 = state(c1 + 0.03 * rng.standard_normal(SHAPE), tm, pv, t1[:, 0],
                                   t1[:, 1])
            d.append([x1[0] - t1[0, 0] - x0[0] + t0[0, 0], y1[0] - t1[0, 1] - y0[0] + t0[0, 1]])
            pf.append(e0[0] ** 2 + e1[0] ** 2)
            ss, dof, *_ = step_residuals(s0, s1, np.array([0]), np.array([0]), 5)
            ps.append(ss[0] / dof[0] * (s0["c"][0] + s1["c"][0]))
        d = np.array(d)
        noise = 0.5 * (d[:, 0].var(ddof=1) + d[:, 1].var(ddof=1))
        print(f"{name:40s} var(e1-e0) {noise:.5f} px2, R frame {noise / np.mean(pf):.2f}, "
              f"R step_local {noise / np.mean(ps):.2f}, mean step error "
              f"{np.hypot(*d.mean(0)):.3f} px", flush=True)

    lone0, lone1 = [(36.4, 32.7, 1.0)], [(36.4 + 0.37, 32.7 - 0.21, 1.0)]
    case("lone, white noise", lone0, lone1, 0.0, 0.0)
    case("lone, blurred 1.3 px, sharp model", lone0, lone1, 1.3, 0.0)
    h0 = [(24.3, 31.6, 1.0), (24.3 + 0.7 * D, 31.6 + 0.6, 1.0)]
    h1 = [(24.6, 31.6, 1.0), (24.6 + 0.7 * D, 31.6 + 0.6, 1.0)]
    h2 = [(24.6, 31.6, 1.0), (24.6 + 0.6 * D, 31.6 + 0.6 + 0.15 * D, 1.0)]
    case("hidden, blur 1.3, pair moves together", h0, h1, 1.3, 1.3)
    case("hidden, blur 1.3, occluder moves 0.18 D", h0, h2, 1.3, 1.3)


def sample(out_dir, *specs):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for spec in specs:
        parts = spec.split(":")
        st = sample_movie(parts[0], parts[1], parts[2] if len(parts) > 2 else None)
        st.to_parquet(out_dir / f"steps_{parts[0]}.parquet")


if __name__ == "__main__":
    {"sample": sample, "decide": decide, "diag": diag, "synth": synth}[sys.argv[1]](*sys.argv[2:])
