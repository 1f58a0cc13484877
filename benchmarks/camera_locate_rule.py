"""The locator's detection blur (``granshear track --detect-blur``), old against new, on a
camera's movie against its truth: the measure of ``docs/validation/camera_locate_rule.md``
(the rule, committed before any number of this script existed).

    python benchmarks/camera_locate_rule.py compare CAMERA_DIR --out OUT_DIR [--frames 200]
    python benchmarks/camera_locate_rule.py blur MOVIE [MOVIE ...]
    python benchmarks/camera_locate_rule.py diag OUT_DIR

``compare``: CAMERA_DIR is a foreign-camera folder (``movie.tif``, ``movie.truth.csv``,
``movie.camera.json``, as ``benchmarks/foreign_camera.py`` writes).  Its first
``--frames`` frames are written to ``OUT_DIR/movie.tif`` (the truth and the sidecar
restricted to them) and run, as a user would, through

* ``granshear track movie.tif --diameter D --center X Y --inner-radius R --gap G --refine
  auto`` with ``--detect-blur 0`` (``old``, the default) and ``--detect-blur auto``
  (``new``: the blur chosen from the sample frames; the default when the rule was
  written, no longer: the rule's stage 1 failed);
* ``granshear profiles TRACKS --center X Y --inner-radius R --grain-diameter D --y-max
  GAP --wall-margin auto --noise-source ep``, and the truth through the same profiles
  with the camera's wall margin and ``--static-error 0``
  (``benchmarks/foreign_compare.py``'s adopted pipeline).

Per model: ``E`` = the largest |camera / truth - 1| of ``dv_par``, ``dv_perp`` over the
bins 0.5-6.5 d with >= 1000 steps in both (unresolved: 100 %), ``vmax`` the largest
|v_rel| there, ``found``, ``rms_px``, ``bias_*`` of ``foreign_compare.locate_stats``,
``found_top`` the share of the truth's grains with depth h < 0.5 d found (within 0.4 d),
the chosen blur and the refinement ``auto`` chose.  Writes ``OUT_DIR/locate_rule.csv``
(per bin), ``OUT_DIR/locate_rule_summary.csv`` and ``OUT_DIR/locate_rule.decision.json``
(stage 1's criteria of the rule applied to old -> new).

``blur``: the blur each movie's sample frames choose (``granshear track``'s own sample
frames and wall geometry from the movie's sidecar: ``movie.camera.json`` beside a
foreign camera's movie, ``MOVIE.meta.json`` of ``granshear dem render``), no tracking.

``diag``: of a ``compare`` folder, per model, the share of the truth's grains found per
depth bin and the distribution of the top grains' |located - true| (px):
``OUT_DIR/locate_rule_diag.csv``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from foreign_compare import G, _find, bin_errors, compare, locate_stats, read_tab, sh

INNER_MAX = 7.0  # bins below 7 d, as compare_camera checks


def _window(src: Path, out: Path, n: int) -> dict:
    import tifffile

    out.mkdir(parents=True, exist_ok=True)
    side = json.loads((src / "movie.camera.json").read_text())
    mv = out / "movie.tif"
    if not mv.exists():
        with tifffile.TiffFile(src / "movie.tif") as tf:
            n = min(n, len(tf.pages))
            arr = np.stack([tf.pages[i].asarray() for i in range(n)])
        tifffile.imwrite(mv, arr)
    n = len(__import__("tifffile").TiffFile(mv).pages)
    t = pd.read_csv(src / "movie.truth.csv")
    t[t.frame < n].to_csv(out / "movie.truth.csv", index=False)
    side["camera_geometry"]["n_frames"] = n
    side["window_of"] = str(src)
    (out / "movie.camera.json").write_text(json.dumps(side, indent=1) + "\n")
    return side


def _found_top(tracks, truth, D, h_max=0.5):
    n = found = 0
    for f, t in truth[truth.h_d < h_max].groupby("frame"):
        q = tracks[tracks.frame == f]
        if not len(q):
            n += len(t)
            continue
        d, _ = cKDTree(q[["x", "y"]].to_numpy()).query(t[["x", "y"]].to_numpy())
        n += len(t)
        found += int((d < 0.4 * D).sum())
    return found / max(n, 1)


def run_compare(camera_dir, out_dir, frames=200):
    src, out = Path(camera_dir), Path(out_dir)
    side = _window(src, out, frames)
    g = side["camera_geometry"]
    D, (cx, cy), R = g["px_per_d"], g["center_px"], g["inner_radius_px"]
    gap_d = g["gap_d"]
    log = out / "pipeline.log"
    geo = ["--center", f"{cx:.4f}", f"{cy:.4f}", "--inner-radius", f"{R:.4f}"]
    prof = [*geo, "--grain-diameter", f"{D:g}", "--y-max", f"{gap_d:.4f}", "--force",
            "--no-progress"]
    truth = pd.read_csv(out / "movie.truth.csv")
    tabs, summ = [], []
    for model, extra in (("old", ["--detect-blur", "0"]), ("new", ["--detect-blur", "auto"])):
        tracks = out / f"tracks_{model}.parquet"
        if not tracks.exists():
            sh([G, "track", str(out / "movie.tif"), "--diameter", f"{D:g}", *geo, "--gap",
                f"{gap_d * D:.4f}", "--refine", "auto", *extra, "-o", str(tracks),
                "--no-progress"], log)
        meta = json.loads(Path(str(tracks) + ".meta.json").read_text())
        pout = out / f"profiles_{model}.csv"
        sh([G, "profiles", str(tracks), *prof, "--wall-margin", "auto", "--noise-source",
            "ep", "-o", str(pout)], log)
        margin = _find(json.loads(Path(str(pout) + ".meta.json").read_text()),
                       "wall_margin_d")
        tout = out / f"profiles_truth_{model}.csv"
        sh([G, "profiles", str(out / "movie.truth.csv"), *prof, "--static-error", "0",
            *(["--wall-margin", f"{margin:.4f}"] if margin else []), "-o", str(tout)], log)
        tab = compare(read_tab(pout), read_tab(tout))
        tab.insert(0, "model", model)
        tab.insert(0, "camera", side["camera"])
        tabs.append(tab)
        chk, _fl, err = bin_errors(tab, INNER_MAX)
        tr = read_tab(tracks)
        st = locate_stats(tr, truth, D)
        lp = _find(meta, "locate", dict) or {}
        summ.append({"camera": side["camera"], "model": model, "frames": g["n_frames"],
                     "E": err["E"], "mean_abs_fluct": err["mean_abs_fluct"],
                     "vmax": err["max_abs_v_rel"], "bins": len(chk),
                     "found": st["found"], "missed": 1 - st["found"],
                     "found_top": _found_top(tr, truth, D), "rms_px": st["rms_px"],
                     "bias_x_px": st["bias_x_px"], "bias_y_px": st["bias_y_px"],
                     "extra": st["extra"], "track_len_frames": st["track_len_frames"],
                     "detect_blur_px": lp.get("detect_blur"),
                     "refine": lp.get("refine"), "wall_margin_d": margin})
    tab = pd.concat(tabs, ignore_index=True)
    tab.to_csv(out / "locate_rule.csv", index=False, float_format="%.5g")
    s = pd.DataFrame(summ)
    s.to_csv(out / "locate_rule_summary.csv", index=False, float_format="%.4g")
    o, n = s.iloc[0], s.iloc[1]
    crit = {"E_down_10_points": bool(n.E <= o.E - 0.10),
            "rms_down_30_percent": bool(n.rms_px <= 0.7 * o.rms_px),
            "missed_not_up_3_points": bool(n.missed <= o.missed + 0.03),
            "found_top_not_down_1_point": bool(n.found_top >= o.found_top - 0.01),
            "vmax_not_up_1_point": bool(n.vmax <= o.vmax + 0.01)}
    dec = {"camera_dir": str(src), "frames": int(g["n_frames"]), "criteria": crit,
           "passed": all(crit.values()), "old": o.to_dict(), "new": n.to_dict()}
    (out / "locate_rule.decision.json").write_text(json.dumps(dec, indent=1, default=float)
                                                   + "\n")
    print(s.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(json.dumps(crit), "passed" if dec["passed"] else "FAILED")
    return dec


def run_diag(out_dir):
    """Per model of a ``compare`` folder: the truth's grains found per depth bin, and the
    top grains' (h < 0.4 d) |located - true| in 0.5 px bins (the bimodal scatter)."""
    out = Path(out_dir)
    side = json.loads((out / "movie.camera.json").read_text())
    D = side["camera_geometry"]["px_per_d"]
    truth = pd.read_csv(out / "movie.truth.csv")
    rows = []
    for model in ("old", "new"):
        tr = read_tab(out / f"tracks_{model}.parquet")
        parts = []
        for f, t in truth.groupby("frame"):
            q = tr[tr.frame == f]
            d, _ = cKDTree(q[["x", "y"]].to_numpy()).query(t[["x", "y"]].to_numpy())
            parts.append(t.assign(found=d < 0.4 * D, off=d))
        a = pd.concat(parts)
        for lo, hi in ((0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0), (1.0, 1.2)):
            s = a[(a.h_d >= lo) & (a.h_d < hi)]
            rows.append({"model": model, "kind": "found_by_depth", "lo": lo, "hi": hi,
                         "n": len(s), "value": float(s.found.mean())})
        top = a[(a.h_d < 0.4) & a.found]
        edges = np.arange(0, 4.5, 0.5)
        h, _ = np.histogram(top.off, bins=edges)
        for lo, c in zip(edges[:-1], h):
            rows.append({"model": model, "kind": "top_offset_px", "lo": lo, "hi": lo + 0.5,
                         "n": int(c), "value": float(c / max(len(top), 1))})
        for q in (50, 90, 99):
            rows.append({"model": model, "kind": f"top_offset_p{q}_px", "lo": np.nan,
                         "hi": np.nan, "n": len(top), "value": float(np.percentile(top.off, q))})
    t = pd.DataFrame(rows)
    t.to_csv(out / "locate_rule_diag.csv", index=False, float_format="%.4g")
    print(t.to_string(index=False, float_format=lambda v: f"{v:.3g}"))


def _geometry(movie: Path) -> tuple[dict, float | None]:
    """The camera geometry and the gap (d) the movie's runs give ``track`` (foreign
    cameras: ``--gap``, as ``foreign_compare``; rendered movies: none, as the demo and
    ``camera_edge_rule``)."""
    cam = movie.with_name("movie.camera.json")
    if cam.exists():
        g = json.loads(cam.read_text())["camera_geometry"]
        return g, g["gap_d"]
    from granshear.dem.camera import read_camera_geometry

    return read_camera_geometry(movie), None


def run_blur(*movies):
    from granshear.dem.camera import polar_geometry
    from granshear.measure.locate import default_locate_parameters, sample_frames
    from granshear.measure.reading import open_movie

    rows = []
    for m in map(Path, movies):
        g, gap = _geometry(m)
        D = float(g["px_per_d"])
        center, R = polar_geometry(g)
        walls = {"center": center, "inner_radius": R, "grain_diameter": D, "gap": gap}
        with open_movie(m) as mv:
            p = default_locate_parameters(sample_frames(mv), D, refine="fit", walls=walls,
                                          detect_blur="auto")
        rows.append({"movie": str(m), "px_per_d": D, "detect_blur_px": p.detect_blur,
                     "method": p.detect_blur_method,
                     **{f"err_{k}": v for k, v in (p.detect_blur_errors or {}).items()}})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare")
    c.add_argument("camera_dir")
    c.add_argument("--out", required=True)
    c.add_argument("--frames", type=int, default=200)
    b = sub.add_parser("blur")
    b.add_argument("movies", nargs="+")
    d = sub.add_parser("diag")
    d.add_argument("out_dir")
    a = ap.parse_args(argv)
    if a.cmd == "compare":
        run_compare(a.camera_dir, a.out, a.frames)
    elif a.cmd == "diag":
        run_diag(a.out_dir)
    else:
        run_blur(*a.movies)
    return 0


if __name__ == "__main__":
    sys.exit(main())
