"""Reduce the camera-on-DEM and refinement measurements to docs/validation tables + figure.

Inputs (not committed: raw dumps and movies):
  RUN      an annular 'granshear dem run' folder (Sec. 10 of docs/validation.md)
  MOVIE    'granshear dem render RUN -o MOVIE' (defaults: 10 px/d, stride 1)
  TRACKS   tracks of MOVIE (granshear track, the default touching-grain fit), parquet
  OUT      the folder the tables and the figure go to (docs/validation)
  DEMO     optional: folder with prescribed_profiles.csv and cmp_none/, cmp_fit/ profiles +
           fit.json of the demo's synthetic movie tracked with --refine none / fit; without
           it camera_synthetic_refine.csv (+ _fit.json) are left as they are and the
           figure's third panel is read from that committed table

    python benchmarks/camera_validation.py MOVIE TRACKS docs/validation [DEMO]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from granshear.dem.camera import compare_camera, read_camera_geometry
from granshear.measure.interval import extrapolate_to_zero_interval, profiles_at_strides

STRIDES = (1, 2, 3, 5, 10)


def main(movie, tracks, out, demo=None):
    out = Path(out)
    tracks = pd.read_parquet(tracks) if str(tracks).endswith(".parquet") else pd.read_csv(tracks)
    g = read_camera_geometry(movie)
    # (1) pipeline against the truth at several strides, and each noise correction
    rows = []
    for ns in ("auto", "lag", "ep", "none"):
        tr = tracks if ns != "none" else tracks.assign(ep=0.0)
        r = compare_camera(movie, tracks=tr, strides=STRIDES, min_steps=2000,
                           noise_source="ep" if ns == "none" else ns)
        rows.append(r["table"].assign(noise=ns))
        if ns == "auto":
            part = r["particle"]
    cmp = pd.concat(rows, ignore_index=True)
    keep = ["noise", "stride", "y", "n_camera", "n_truth"] + [
        f"{q}_{s}" for q in ("v", "dv_par", "dv_perp")
        for s in ("camera", "camera_err", "truth", "truth_err", "particle", "rel")]
    cmp[keep].to_csv(out / "camera_dem_compare.csv", index=False, float_format="%.5g")
    # (2) the frame-interval dependence and its zero-interval extrapolation
    truth = pd.read_csv(Path(movie).with_name(Path(movie).stem + ".truth.csv"))
    opts = dict(center=tuple(g["center_px"]), inner_radius=g["inner_radius_px"],
                grain_diameter=g["px_per_d"], y_max=7.0, n_boot=100, rng=0,
                fps=g["fps_for_speeds_in_c"])
    zt = profiles_at_strides(truth[["frame", "particle", "x", "y"]], STRIDES,
                             static_error=0.0, **opts)
    zc = profiles_at_strides(tracks, STRIDES, **opts)
    zrows = []
    for src, res in (("truth", zt), ("camera", zc)):
        for model, ks in (("linear", (1, 2)), ("exponential", STRIDES)):
            ex = extrapolate_to_zero_interval({k: res[k] for k in ks}, model=model,
                                              frame_interval=g["frame_interval_tau"])
            ex = ex.merge(part[["y", "dv_par", "dv_perp"]].rename(
                columns={"dv_par": "dv_par_particle", "dv_perp": "dv_perp_particle"}), on="y")
            zrows.append(ex.assign(source=src, model=model, strides=",".join(map(str, ks))))
    z = pd.concat(zrows, ignore_index=True)
    z.to_csv(out / "camera_dem_zero_interval.csv", index=False, float_format="%.5g")
    # (3) the demo's synthetic movie: trackpy's centroids against the refinement
    if demo is None:
        s = pd.read_csv(out / "camera_synthetic_refine.csv")
        figure(cmp, z, s, part, out / "camera_dem.png")
        return
    demo = Path(demo)
    p = pd.read_csv(demo / "prescribed_profiles.csv")
    srows, fits = [], {}
    for mode in ("none", "fit"):
        m = pd.read_csv(demo / f"cmp_{mode}" / "profiles.csv").merge(
            p[["y", "v", "dv_par", "dv_perp"]], on="y", suffixes=("", "_true"))
        for q in ("v", "dv_par", "dv_perp"):
            m[f"{q}_rel"] = m[q] / m[f"{q}_true"] - 1
            m[f"{q}_z"] = (m[q] - m[f"{q}_true"]) / m[f"{q}_err"]
        srows.append(m.assign(refine=mode))
        f = json.loads((demo / f"cmp_{mode}" / "fit.json").read_text())
        fits[mode] = {k: f[k] for k in ("chi2", "dof", "chi2_dof", "delta", "y_w", "beta")} | {
            "stderr": f["stderr"], "max_abs_residual_sigma": float(np.nanmax(np.abs(
                np.r_[f["residuals"]["v"], f["residuals"]["dv"]])))}
    s = pd.concat(srows, ignore_index=True)
    s.to_csv(out / "camera_synthetic_refine.csv", index=False, float_format="%.5g")
    (out / "camera_synthetic_refine_fit.json").write_text(json.dumps(fits, indent=1) + "\n")
    figure(cmp, z, s, part, out / "camera_dem.png")


def figure(cmp, z, s, part, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    a = cmp[cmp.noise == "auto"]
    for k, c in zip((1, 5, 10), ("C0", "C1", "C2")):
        b = a[a.stride == k]
        ax[0].plot(b.y, b.dv_perp_truth, "-", color=c, label=f"truth positions, stride {k}")
        ax[0].plot(b.y, b.dv_perp_camera, "o--", color=c, mfc="none",
                   label=f"camera (tracked), stride {k}")
    ax[0].plot(part.y, part.dv_perp, "k-", lw=2, label="instantaneous (per particle)")
    zl = z[(z.source == "truth") & (z.model == "linear")]
    ax[0].plot(zl.y, zl.dv_perp_0, "ks", mfc="none", label="truth, extrapolated to dt = 0")
    ax[0].set(xlabel="y (d)", ylabel="dv_perp (c)", yscale="log",
              title="DEM top layer: radial fluctuation")
    ax[0].legend(fontsize=6)
    for k, c in zip((1, 5, 10), ("C0", "C1", "C2")):
        b = a[a.stride == k]
        ax[1].plot(b.y, 100 * b.v_rel, "o-", color=c, label=f"v, stride {k}")
    ax[1].axhspan(-2, 2, color="0.9")
    ax[1].set(xlabel="y (d)", ylabel="camera / truth - 1 (%)", title="DEM: mean velocity")
    ax[1].legend(fontsize=7)
    for mode, c in (("none", "C3"), ("fit", "C0")):
        b = s[s.refine == mode]
        ax[2].plot(b.y, 100 * b.dv_perp_rel, "o-", color=c,
                   label=f"dv_perp, refine={mode}")
        ax[2].plot(b.y, 100 * b.dv_par_rel, "s:", color=c, mfc="none",
                   label=f"dv_par, refine={mode}")
    ax[2].axhline(0, color="k", lw=0.5)
    ax[2].set(xlabel="y (d)", ylabel="measured / prescribed - 1 (%)", ylim=(-10, 10),
              title="demo's synthetic movie")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main(*sys.argv[1:])
