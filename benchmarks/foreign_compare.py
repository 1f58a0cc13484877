"""The pipeline, as a user runs it (the CLI only), on the movies of the cameras we did
not write (``benchmarks/foreign_camera.py``), against their truth.

    python benchmarks/foreign_compare.py CAMERA_DIR [CAMERA_DIR ...] [--calibration]
        [--pipelines default,adopted] [--out docs/validation/camera_foreign]

Each CAMERA_DIR holds ``movie.tif``, ``movie.truth.csv`` and ``movie.camera.json``
(and, with ``--calibration``, ``still.tif`` and ``still_turned.tif``).  With the
sidecar's numbers (D = px per d, centre, inner radius, gap) it runs

* ``granshear track movie.tif --diameter D --center X Y --inner-radius R --gap G
  --refine {fit | auto}`` (pipelines ``default`` and ``adopted``);
* ``granshear profiles TRACKS --center X Y --inner-radius R --grain-diameter D
  --y-max GAP_D --wall-margin auto [--noise-source ep]`` (the README's line for a movie
  that shows the walls' glued grains);
* the same ``granshear profiles`` on the truth table, with the camera's measured wall
  margin (from its profiles' sidecar) and ``--static-error 0`` (the truth has no
  locating error; what ``compare_camera`` does);
* with ``--calibration``: ``granshear calibrate light-offset still.tif
  still_turned.tif`` and the adopted pipeline's profiles again with ``--calibration``.

Per bin: camera / truth - 1 of ``v``, ``dv_par``, ``dv_perp``; a bin is checked when both
have at least 1000 steps; ``E`` = the largest |.| of the two fluctuations over the
checked bins.  Diagnosis with the truth, per pipeline: every located position matched
to the nearest true centre of its frame (within 0.4 d): the mean offset (bias, px and
d), the RMS scatter about it, the fraction of true grains found, the features matched
to no true top-layer grain (extra: deeper grains, wall grains, noise), and the tracks'
mean length; and per bin the camera's steps against the same grains' true steps
(``paired_steps``: its real step noise against ``ep``'s).  Writes ``OUT.csv`` (every
camera, pipeline and bin), ``OUT_summary.csv``, ``OUT_locate.csv``, ``OUT_steps.csv``
and the figure ``OUT.png`` (``--plot-only`` redraws it from ``OUT.csv``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

G = str(Path(sys.executable).with_name("granshear"))
MIN_STEPS = 1000


def sh(cmd, log):
    t0 = time.time()
    with open(log, "a") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        fh.flush()
        rc = subprocess.run(["nice", "-n", "19", *cmd], stdout=fh, stderr=subprocess.STDOUT,
                            check=False)
        fh.write(f"# rc={rc.returncode} {time.time() - t0:.0f} s\n")
    if rc.returncode:
        sys.exit(f"failed ({rc.returncode}): {' '.join(cmd)} (see {log})")
    return time.time() - t0


def read_tab(p):
    p = Path(p)
    return pd.read_parquet(p) if p.suffix == ".parquet" else pd.read_csv(p)


def locate_stats(tracks, truth, D):
    """Located positions against the true top-layer centres of the same frames."""
    off, found, extra, n_true = [], 0, 0, 0
    for f, q in tracks.groupby("frame"):
        t = truth[truth["frame"] == f]
        n_true += len(t)
        if not len(t):
            extra += len(q)
            continue
        d, i = cKDTree(t[["x", "y"]].to_numpy()).query(q[["x", "y"]].to_numpy())
        ok = d < 0.4 * D
        extra += int((~ok).sum())
        # a true grain found once (the nearest feature)
        found += len(np.unique(i[ok]))
        off.append(q[["x", "y"]].to_numpy()[ok] - t[["x", "y"]].to_numpy()[i[ok]])
    off = np.concatenate(off) if off else np.zeros((0, 2))
    mean = off.mean(axis=0)
    return {"bias_x_px": mean[0], "bias_y_px": mean[1],
            "bias_d": float(np.hypot(*mean) / D),
            "rms_px": float(np.sqrt(((off - mean) ** 2).sum(axis=1).mean() / 2)),
            "found": found / max(n_true, 1), "extra": extra / max(len(tracks), 1),
            "features_per_frame": len(tracks) / tracks["frame"].nunique(),
            "truth_per_frame": n_true / max(truth["frame"].nunique(), 1),
            "track_len_frames": float(tracks.groupby("particle").size().mean())}


def paired_steps(tracks, truth, geom, bin_width=1.0):
    """The camera's one-frame steps against the true steps of the same grains.

    Every located position is matched to the nearest true centre of its frame (within
    0.4 d, after removing the mean offset of all matches: the highlight); a camera
    step counts as *paired* when its two ends match the same true grain in both frames.
    Per bin of the true radial position (d): the share of camera steps paired, the
    RMS of the true and the camera's radial and along-flow steps over the paired ones,
    the RMS of their difference (the camera's own step noise, per component: 2 sigma^2
    if it is white locating noise), the ``ep`` estimate ``ep_0^2 + ep_1^2`` of that
    noise, and the RMS steps of the unpaired camera steps (d per frame).
    """
    D = geom["px_per_d"]
    cx, cy = geom["center_px"]
    R = geom["inner_radius_px"]
    tr = tracks.sort_values(["frame", "particle"]).reset_index(drop=True)
    st = locate_stats(tr, truth, D)
    bias = np.array([st["bias_x_px"], st["bias_y_px"]])
    match = np.full(len(tr), -1, np.int64)
    tx = np.full(len(tr), np.nan)
    ty = np.full(len(tr), np.nan)
    for f, idx in tr.groupby("frame").indices.items():
        t = truth[truth["frame"] == f]
        if not len(t):
            continue
        q = tr.loc[idx, ["x", "y"]].to_numpy() - bias
        d, i = cKDTree(t[["x", "y"]].to_numpy()).query(q)
        ok = d < 0.4 * D
        match[idx[ok]] = t["particle"].to_numpy()[i[ok]]
        tx[idx[ok]] = t["x"].to_numpy()[i[ok]]
        ty[idx[ok]] = t["y"].to_numpy()[i[ok]]
    tr["tp"], tr["tx"], tr["ty"] = match, tx, ty
    tr = tr.sort_values(["particle", "frame"]).reset_index(drop=True)
    nxt = tr.groupby("particle").shift(-1)
    ok = (nxt["frame"] == tr["frame"] + 1).to_numpy()
    a, b = tr[ok], nxt[ok]
    paired = ((a["tp"] >= 0) & (a["tp"].to_numpy() == b["tp"].to_numpy())).to_numpy()
    x0, y0 = a["tx"].to_numpy() - cx, a["ty"].to_numpy() - cy
    r = np.hypot(x0, y0)
    er = np.stack([x0 / r, y0 / r])
    et = np.stack([-er[1], er[0]])
    cam = np.stack([(b["x"] - a["x"]).to_numpy(), (b["y"] - a["y"]).to_numpy()])
    tru = np.stack([(b["tx"] - a["tx"]).to_numpy(), (b["ty"] - a["ty"]).to_numpy()])
    yy = (r - R) / D
    # unpaired steps binned at the camera's own position
    xc, yc = a["x"].to_numpy() - cx, a["y"].to_numpy() - cy
    rc = np.hypot(xc, yc)
    ycam = (rc - R) / D
    erc = np.stack([xc / rc, yc / rc])
    rows = []
    ep2 = (a["ep"].to_numpy() ** 2 + b["ep"].to_numpy() ** 2) if "ep" in a else None
    top = geom["gap_d"]
    for k in range(int(top / bin_width)):
        lo, hi = k * bin_width, (k + 1) * bin_width
        m = paired & (yy >= lo) & (yy < hi)
        mu = (~paired) & (ycam >= lo) & (ycam < hi)
        allc = ((ycam >= lo) & (ycam < hi)) | m
        row = {"y": lo + bin_width / 2, "steps": int(allc.sum()),
               "paired_share": float(m.sum() / max(allc.sum(), 1))}
        for name, e in (("perp", er), ("par", et)):
            c = (cam[:, m] * e[:, m]).sum(0)
            t = (tru[:, m] * e[:, m]).sum(0)
            row[f"true_{name}"] = float(np.std(t) / D)
            row[f"camera_{name}"] = float(np.std(c) / D)
            row[f"noise_{name}"] = float(np.std(c - t) / D)
            row[f"corr_{name}"] = float(np.corrcoef(c - t, t)[0, 1])
        if ep2 is not None:
            row["ep_noise"] = float(np.sqrt(np.nanmean(ep2[m])) / D)
        cu = (cam[:, mu] * erc[:, mu]).sum(0)
        row["unpaired_perp"] = float(np.std(cu) / D) if mu.sum() > 2 else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def compare(cam, tru):
    c, t = cam.set_index("y"), tru.set_index("y")
    rows = []
    for y in c.index.intersection(t.index):
        row = {"y": y, "n_camera": int(c.loc[y, "n"]), "n_truth": int(t.loc[y, "n"])}
        for q in ("v", "dv_par", "dv_perp"):
            row[f"{q}_camera"], row[f"{q}_truth"] = c.loc[y, q], t.loc[y, q]
            row[f"{q}_camera_err"], row[f"{q}_truth_err"] = c.loc[y, f"{q}_err"], \
                t.loc[y, f"{q}_err"]
            row[f"{q}_rel"] = c.loc[y, q] / t.loc[y, q] - 1
            if f"{q}_raw" in c.columns:  # both before the corrections (diagnosis)
                row[f"{q}_raw_rel"] = c.loc[y, f"{q}_raw"] / t.loc[y, f"{q}_raw"] - 1
        row["checked"] = row["n_camera"] >= MIN_STEPS and row["n_truth"] >= MIN_STEPS
        rows.append(row)
    return pd.DataFrame(rows)


def bin_errors(tab, y_max=np.inf):
    """The checked bins of a ``compare`` table below ``y_max`` (d), their
    |camera / truth - 1| of ``dv_par`` and ``dv_perp`` (shape (bins, 2); an unresolved
    fluctuation, NaN, where the truth has one counts as 100 %) and the summary ``E``
    (largest), ``mean_abs_fluct`` and ``max_abs_v_rel``.  Also camera_locate_rule.py's."""
    chk = tab[tab["checked"] & (tab["y"] < y_max)]
    fl = np.nan_to_num(np.abs(chk[["dv_par_rel", "dv_perp_rel"]].to_numpy()), nan=1.0)
    return chk, fl, {"E": float(fl.max()), "mean_abs_fluct": float(fl.mean()),
                     "max_abs_v_rel": float(np.abs(chk["v_rel"]).max())}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--calibration", action="store_true")
    ap.add_argument("--pipelines", default="default,adopted")
    ap.add_argument("--out", default="docs/validation/camera_foreign")
    ap.add_argument("--plot-only", action="store_true",
                    help="only draw OUT.png from an existing OUT.csv")
    args = ap.parse_args(argv)
    if args.plot_only:
        plot(f"{args.out}.csv", f"{args.out}.png")
        return 0
    tables, summ, locs, steps = [], [], [], []
    for d in map(Path, args.dirs):
        side = json.loads((d / "movie.camera.json").read_text())
        g = side["camera_geometry"]
        D, (cx, cy), R = g["px_per_d"], g["center_px"], g["inner_radius_px"]
        gap_px, gap_d = g["gap_d"] * D, g["gap_d"]
        log = d / "pipeline.log"
        geo = ["--center", f"{cx:.4f}", f"{cy:.4f}", "--inner-radius", f"{R:.4f}"]
        prof = [*geo, "--grain-diameter", f"{D:g}", "--y-max", f"{gap_d:.4f}", "--force",
                "--no-progress"]
        truth = pd.read_csv(d / "movie.truth.csv")
        fps = g["fps_for_speeds"]
        runs = []
        for name in args.pipelines.split(","):
            refine, noise = {"default": ("fit", None), "adopted": ("auto", "ep")}[name]
            tracks = d / f"tracks_{refine}.parquet"
            if not tracks.exists():
                sh([G, "track", str(d / "movie.tif"), "--diameter", f"{D:g}", *geo,
                    "--gap", f"{gap_px:.4f}", "--refine", refine, "-o", str(tracks),
                    "--no-progress"], log)
            extra = [] if noise is None else ["--noise-source", noise]
            runs.append((name, tracks, extra, None))
            if args.calibration and name == "adopted" and (d / "still.tif").exists():
                cal = d / "light.json"
                if not cal.exists():
                    sh([G, "calibrate", "light-offset", str(d / "still.tif"),
                        str(d / "still_turned.tif"), "--diameter", f"{D:g}", "--refine",
                        "occlusion", "-o", str(cal), "--force"], log)
                runs.append((name + "+calibration", tracks, extra, cal))
        for name, tracks, extra, cal in runs:
            out = d / f"profiles_{name}.csv"
            calx = [] if cal is None else ["--calibration", str(cal)]
            sh([G, "profiles", str(tracks), *prof, "--wall-margin", "auto", *extra, *calx,
                "-o", str(out)], log)
            meta = json.loads(Path(str(out) + ".meta.json").read_text())
            margin = _find(meta, "wall_margin_d")
            tout = d / f"profiles_truth_{name}.csv"
            sh([G, "profiles", str(d / "movie.truth.csv"), *prof, "--static-error", "0",
                *(["--wall-margin", f"{margin:.4f}"] if margin else []), "-o", str(tout)],
               log)
            tab = compare(read_tab(out), read_tab(tout))
            tab.insert(0, "pipeline", name)
            tab.insert(0, "camera", side["camera"])
            tab["wall_margin_d"] = margin
            tables.append(tab)
            chk, fl, err = bin_errors(tab)
            inner = (chk["y"] < 7).to_numpy()  # the bins compare_camera checks (y_max 7)
            summ.append({"camera": side["camera"], "pipeline": name,
                         "frames": g["n_frames"], "interval_tau": g["frame_interval_tau"],
                         "bins_checked": len(chk),
                         "max_abs_v_rel": err["max_abs_v_rel"],
                         "E": err["E"], "mean_abs_fluct": err["mean_abs_fluct"],
                         "E_inner": float(fl[inner].max()),
                         "unresolved": int(np.isnan(chk[["dv_par_rel", "dv_perp_rel"]]
                                                    .to_numpy()).sum()),
                         "v_bins_over_2pct": int((np.abs(chk["v_rel"]) > 0.02).sum()),
                         "fluct_values_over_5pct": int((fl > 0.05).sum()),
                         "wall_margin_d": margin, "fps_for_speeds": fps})
            if cal is None:
                st = locate_stats(read_tab(tracks), truth, D)
                st.update({"camera": side["camera"], "pipeline": name})
                locs.append(st)
                ps = paired_steps(read_tab(tracks), truth, g)
                ps.insert(0, "pipeline", name)
                ps.insert(0, "camera", side["camera"])
                steps.append(ps)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat(tables).to_csv(f"{out}.csv", index=False, float_format="%.5g")
    pd.DataFrame(summ).to_csv(f"{out}_summary.csv", index=False, float_format="%.4g")
    pd.DataFrame(locs).to_csv(f"{out}_locate.csv", index=False, float_format="%.4g")
    pd.concat(steps).to_csv(f"{out}_steps.csv", index=False, float_format="%.4g")
    plot(f"{out}.csv", f"{out}.png")
    print(pd.DataFrame(summ).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(pd.DataFrame(locs).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0


def plot(csv, png):
    """camera / truth - 1 per bin: one panel per quantity, one line per camera and
    pipeline, the tolerances shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = pd.read_csv(csv)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharex=True)
    colors = {"F1": "C0", "F2": "C3", "F3": "C2"}
    styles = {"default": "-", "adopted": "--", "adopted+calibration": ":"}
    for ax, (q, tol) in zip(axes, (("v", 0.02), ("dv_par", 0.05), ("dv_perp", 0.05))):
        ax.axhspan(-100 * tol, 100 * tol, color="0.85")
        for (c, p), g in t.groupby(["camera", "pipeline"], sort=False):
            g = g.sort_values("y")
            ax.plot(g["y"], 100 * g[f"{q}_rel"], styles[p], color=colors[c], marker="o",
                    ms=3, label=f"{c} {p}")
        ax.set_xlabel("y (d)")
        ax.set_title(f"{q}: camera / truth - 1 (%)")
        ax.set_ylim(-60, 120)
        ax.axhline(0, color="k", lw=0.5)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _find(obj, key, kind=(int, float)):
    """The first value of ``key`` of type ``kind`` anywhere in a nested JSON object (a
    number as a float; ``kind=dict``: a sub-object)."""
    if isinstance(obj, dict):
        if key in obj and isinstance(obj[key], kind):
            return obj[key] if kind is dict else float(obj[key])
        obj = list(obj.values())
    if isinstance(obj, list):
        for v in obj:
            r = _find(v, key, kind)
            if r is not None:
                return r
    return None


if __name__ == "__main__":
    sys.exit(main())


def paired_v(d, tracks_name, offset=None, margin=None):
    """``compare_camera``'s paired error of camera / truth - 1 of ``v`` (stride 1, bins
    with >= 1000 steps), the tracks shifted by a calibration ``offset`` (px) first."""
    from granshear.dem.camera import compare_camera

    d = Path(d)
    g = json.loads((d / "movie.camera.json").read_text())["camera_geometry"]
    tr = read_tab(d / tracks_name)
    if offset is not None:
        tr = tr.assign(x=tr["x"] + offset[0], y=tr["y"] + offset[1])
    truth = pd.read_csv(d / "movie.truth.csv")
    res = compare_camera(d / "movie.tif", truth=truth, geometry=g, tracks=tr,
                         min_steps=MIN_STEPS, noise_source="ep", wall_margin=margin)
    return res["table"][["y", "v_rel", "v_rel_err", "dv_par_rel", "dv_perp_rel"]]
