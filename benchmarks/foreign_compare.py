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
mean length.  Writes ``OUT.csv`` (every camera, pipeline and bin), ``OUT_summary.csv``
and ``OUT_locate.csv``.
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
        row["checked"] = row["n_camera"] >= MIN_STEPS and row["n_truth"] >= MIN_STEPS
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--calibration", action="store_true")
    ap.add_argument("--pipelines", default="default,adopted")
    ap.add_argument("--out", default="docs/validation/camera_foreign")
    args = ap.parse_args(argv)
    tables, summ, locs = [], [], []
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
            if args.calibration and name == "adopted":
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
            chk = tab[tab["checked"]]
            fl = np.abs(chk[["dv_par_rel", "dv_perp_rel"]].to_numpy())
            summ.append({"camera": side["camera"], "pipeline": name,
                         "frames": g["n_frames"], "interval_tau": g["frame_interval_tau"],
                         "bins_checked": len(chk),
                         "max_abs_v_rel": float(np.abs(chk["v_rel"]).max()),
                         "E": float(fl.max()), "mean_abs_fluct": float(fl.mean()),
                         "v_bins_over_2pct": int((np.abs(chk["v_rel"]) > 0.02).sum()),
                         "fluct_values_over_5pct": int((fl > 0.05).sum()),
                         "wall_margin_d": margin, "fps_for_speeds": fps})
            if cal is None:
                st = locate_stats(read_tab(tracks), truth, D)
                st.update({"camera": side["camera"], "pipeline": name})
                locs.append(st)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat(tables).to_csv(f"{out}.csv", index=False, float_format="%.5g")
    pd.DataFrame(summ).to_csv(f"{out}_summary.csv", index=False, float_format="%.4g")
    pd.DataFrame(locs).to_csv(f"{out}_locate.csv", index=False, float_format="%.4g")
    print(pd.DataFrame(summ).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(pd.DataFrame(locs).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    return 0


def _find(obj, key):
    """The first value of ``key`` anywhere in a nested JSON object."""
    if isinstance(obj, dict):
        if key in obj and isinstance(obj[key], (int, float)):
            return float(obj[key])
        obj = list(obj.values())
    if isinstance(obj, list):
        for v in obj:
            r = _find(v, key)
            if r is not None:
                return r
    return None


if __name__ == "__main__":
    sys.exit(main())
