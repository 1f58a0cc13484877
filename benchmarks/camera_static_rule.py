"""The static wall's noise source against ``ep``: the measurement and verdict of the rule.

The rule is docs/validation/camera_static_rule.md (committed before its movies W1, W2 had a
profile); docs/validation.md Sec. 10 (p) reports it.  For each movie (the camera's
tracks, the true positions per frame, the camera's geometry; optionally a light-offset
calibration):

* the strides nearest 1, 2 and 5 tau (``subsample_tracks``), each through
  ``compute_profiles`` with ``y_max`` = the geometry's gap, the camera's wall margin
  (``wall_margins`` on the camera's tracks, the larger of the two walls'), ``n_boot`` 50,
  ``rng`` 0: the truth with ``static_error=0``; the camera with ``none``
  (``static_error=0``), ``ep``, ``auto`` and ``static`` (``noise_source="static"``; where
  it finds no wall the movie fails criterion 1 and has no ``static`` rows);
* a bin is checked where both have >= 1000 steps, bins 0.5-6.5 d; ``r`` = |camera /
  truth - 1| per checked bin and component (``dv_par``, ``dv_perp``; an unresolved
  camera value counts 1); ``E`` the largest ``r``, ``mean`` their mean;
* the verdict per movie: (1) the static source found the wall; (2) at the stride nearest
  1 tau ``E(static) <= E(ep) - 2`` points; (3) at each stride no checked value with
  ``r(static) - r(ep) > 3`` points.  A set of movies passes if every movie does.

Movies are given as

* ``LABEL=TRACKS,TRUTH,GEOMETRY[,CALIBRATION]`` (``GEOMETRY`` a ``dem render``
  sidecar ``*.tif.meta.json`` or a foreign camera's ``*.camera.json``; ``CALIBRATION``
  a ``granshear calibrate light-offset`` file), or
* a track file ``DIR/STEM.TAG.parquet``: the truth ``DIR/STEM.truth.csv``, the geometry
  ``DIR/STEM.tif.meta.json`` or ``DIR/STEM.camera.json``, the calibration
  ``DIR/light.json`` if present; label ``STEM`` (or the folder's name for ``movie``), or
* a folder holding exactly one ``*.parquet`` track file, as above.

Outputs: ``OUT`` (CSV, per movie, stride, estimator and bin), ``OUT`` with
``_summary.csv`` (``E`` and ``mean`` per movie, stride, estimator), ``_static.csv`` (the
static features: grains, noise per coordinate and errors, thresholds) and
``_verdict.json``.  CPU: about 1 min per 1500-frame movie of ~900k rows at ``nice 19``.

Usage::

    python benchmarks/camera_static_rule.py /work/runs23/W/W3.auto_gap.parquet \\
        /work/runs23/W/W4.auto_gap.parquet /work/runs23/G1 --out /tmp/static_confirm.csv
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

from granshear.errors import GranshearError
from granshear.measure.interval import subsample_tracks
from granshear.measure.profiles import compute_profiles
from granshear.measure.walls import wall_margins

TAUS = (1.0, 2.0, 5.0)
MIN_STEPS = 1000       # a bin is checked with this many steps in camera and truth
Y_CHECK = 7.0          # bins 0.5-6.5 d
X_GAIN = 0.02          # criterion 2: E(static) <= E(ep) - X at the stride nearest 1 tau
Y_WORSE = 0.03         # criterion 3: no checked r(static) - r(ep) > Y at any stride
ESTIMATORS = {"none": {"static_error": 0.0}, "ep": {"noise_source": "ep"},
              "auto": {"noise_source": "auto"}, "static": {"noise_source": "static"}}


def parse_movie(arg):
    """A movie argument -> dict(label, tracks, truth, geometry, calibration)."""
    if "=" in arg:
        label, rest = arg.split("=", 1)
        parts = rest.split(",")
        if len(parts) not in (3, 4):
            sys.exit(f"{arg!r}: give LABEL=TRACKS,TRUTH,GEOMETRY[,CALIBRATION]")
        spec = dict(label=label, tracks=Path(parts[0]), truth=Path(parts[1]),
                    geometry=Path(parts[2]),
                    calibration=Path(parts[3]) if len(parts) == 4 else None)
    else:
        p = Path(arg)
        if p.is_dir():
            found = sorted(p.glob("*.parquet"))
            if len(found) != 1:
                sys.exit(f"{arg}: a folder must hold exactly one *.parquet track file "
                         f"(found {len(found)}); give the file or LABEL=...")
            p = found[0]
        stem = p.name.split(".")[0]
        d = p.parent
        geo = next((g for g in (d / f"{stem}.tif.meta.json", d / f"{stem}.camera.json")
                    if g.exists()), None)
        if geo is None:
            sys.exit(f"{arg}: no {stem}.tif.meta.json or {stem}.camera.json beside it")
        cal = d / "light.json"
        spec = dict(label=d.name if stem == "movie" else stem, tracks=p,
                    truth=d / f"{stem}.truth.csv", geometry=geo,
                    calibration=cal if cal.exists() else None)
    for k in ("tracks", "truth", "geometry"):
        if not spec[k].exists():
            sys.exit(f"{spec['label']}: {k} {spec[k]} does not exist")
    return spec


def read_geometry(path):
    m = json.loads(Path(path).read_text())
    g = m["diagnostics"]["camera_geometry"] if "diagnostics" in m else m["camera_geometry"]
    D = float(g.get("px_per_d") or g["grain_diameter_px"])
    return {"D": D, "center": tuple(float(c) for c in g["center_px"]),
            "R": float(g["inner_radius_px"]), "gap": float(g["gap_d"]),
            "dt": float(g["frame_interval_tau"])}


def checked_r(cam, tru):
    """Per common bin: checked, r_par, r_perp (|camera / truth - 1|, NaN camera -> 1)."""
    c, t = cam.set_index("y"), tru.set_index("y")
    ys = c.index.intersection(t.index)
    c, t = c.loc[ys], t.loc[ys]
    ok = (c["n"] >= MIN_STEPS) & (t["n"] >= MIN_STEPS) & (c.index < Y_CHECK)
    out = pd.DataFrame({"y": ys, "checked": ok.to_numpy(), "n_camera": c["n"].to_numpy(),
                        "n_truth": t["n"].to_numpy(),
                        "v_rel": (c["v"] / t["v"] - 1).to_numpy()})
    for comp in ("dv_par", "dv_perp"):
        rel = (c[comp] / t[comp] - 1).to_numpy()
        out[f"{comp}_rel"] = rel
        out[f"{comp}_err"] = (c[f"{comp}_err"] / t[comp]).to_numpy()
        out[f"r_{comp}"] = np.where(np.isfinite(rel), np.abs(rel), 1.0)
    return out


def run_movie(spec, log):
    t0 = time.process_time()
    g = read_geometry(spec["geometry"])
    D, R, gap, dt = g["D"], g["R"], g["gap"], g["dt"]
    center = cam_center = g["center"]
    if spec["calibration"] is not None:  # as `granshear profiles --calibration` does
        off = json.loads(Path(spec["calibration"]).read_text())["offset_px"]
        cam_center = (center[0] - off[0], center[1] - off[1])
    tracks = pd.read_parquet(spec["tracks"])
    truth = pd.read_csv(spec["truth"], usecols=["frame", "particle", "x", "y"])
    if tracks["frame"].max() != truth["frame"].max():
        sys.exit(f"{spec['label']}: tracks end at frame {tracks['frame'].max()}, the truth "
                 f"at {truth['frame'].max()}: not the same movie")
    wm = wall_margins(tracks["x"].to_numpy(), tracks["y"].to_numpy(), center=cam_center,
                      inner_radius=R, grain_diameter=D, gap=gap)
    margin = float(wm["margin_d"])
    common = dict(inner_radius=R, grain_diameter=D, y_max=gap, wall_margin=margin,
                  n_boot=50, rng=0)
    rows, static_rows, failed = [], [], None
    for tau in TAUS:
        s = max(1, round(tau / dt))
        sub = subsample_tracks(tracks, s)
        tru = compute_profiles(subsample_tracks(truth, s), center=center, static_error=0,
                               **common).table
        for name, kw in ESTIMATORS.items():
            try:
                res = compute_profiles(sub, center=cam_center, **common, **kw)
            except GranshearError as exc:
                if name != "static":
                    raise
                failed = str(exc)
                log(f"{spec['label']} stride {s}: static: {exc}")
                continue
            r = checked_r(res.table, tru)
            r.insert(0, "estimator", name)
            r.insert(0, "interval_tau", s * dt)
            r.insert(0, "stride", s)
            r.insert(0, "movie", spec["label"])
            rows.append(r)
            if name == "static":
                st = res.metadata["noise"]["static"]
                static_rows.append({"movie": spec["label"], "stride": s,
                                    "interval_tau": s * dt, "wall_margin_d": margin,
                                    **{k: v for k, v in st.items() if k != "thresholds"},
                                    **{f"th_{k}": v for k, v in st["thresholds"].items()
                                       if not isinstance(v, list)}})
        log(f"{spec['label']} stride {s} ({s * dt:.2f} tau) done; cpu "
            f"{time.process_time() - t0:.0f} s")
    return pd.concat(rows, ignore_index=True), pd.DataFrame(static_rows), failed


def summarize(pr):
    out = []
    for (m, s, e), q in pr.groupby(["movie", "stride", "estimator"], sort=False):
        c = q[q["checked"]]
        r = np.r_[c["r_dv_par"], c["r_dv_perp"]]
        out.append({"movie": m, "stride": s, "interval_tau": q["interval_tau"].iloc[0],
                    "estimator": e, "checked_values": int(r.size),
                    "E": float(r.max()) if r.size else np.nan,
                    "mean": float(r.mean()) if r.size else np.nan})
    return pd.DataFrame(out)


def verdict(pr, sm, failed):
    """The rule's criteria for each movie."""
    out = {}
    for m, q in pr.groupby("movie", sort=False):
        v = {"static_found": failed.get(m) is None, "static_message": failed.get(m)}
        strides = sorted(q["stride"].unique())
        s1 = min(strides, key=lambda s: abs(q.loc[q["stride"] == s, "interval_tau"].iloc[0] - 1))
        if v["static_found"]:
            E = sm[(sm["movie"] == m) & (sm["stride"] == s1)].set_index("estimator")["E"]
            v["E_ep_1tau"], v["E_static_1tau"] = float(E["ep"]), float(E["static"])
            v["gain_ok"] = bool(E["static"] <= E["ep"] - X_GAIN)
            worst = []
            for s in strides:
                a = q[(q["stride"] == s) & (q["estimator"] == "ep") & q["checked"]].set_index("y")
                b = q[(q["stride"] == s) & (q["estimator"] == "static") & q["checked"]]
                b = b.set_index("y")
                ys = a.index.intersection(b.index)
                d = np.r_[b.loc[ys, "r_dv_par"] - a.loc[ys, "r_dv_par"],
                          b.loc[ys, "r_dv_perp"] - a.loc[ys, "r_dv_perp"]]
                worst.append(float(d.max()) if d.size else np.nan)
            v["worst_bin_change_per_stride"] = dict(zip(map(int, strides), worst))
            v["no_bin_worse_ok"] = bool(np.nanmax(worst) <= Y_WORSE)
            v["pass"] = v["gain_ok"] and v["no_bin_worse_ok"]
        else:
            v["pass"] = False
        out[m] = v
    return {"movies": out, "all_pass": all(v["pass"] for v in out.values()),
            "criteria": {"X_gain_points": 100 * X_GAIN, "Y_worse_points": 100 * Y_WORSE,
                         "min_steps": MIN_STEPS, "bins": "0.5-6.5 d",
                         "rule": "docs/validation/camera_static_rule.md"}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("movies", nargs="+", help="LABEL=TRACKS,TRUTH,GEOMETRY[,CAL], a track "
                    "file or a folder (see the docstring)")
    ap.add_argument("--out", required=True, help="per-bin table, .csv")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    specs = [parse_movie(a) for a in args.movies]

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    prs, sts, failed = [], [], {}
    for spec in specs:
        pr, st, f = run_movie(spec, log)
        prs.append(pr)
        sts.append(st)
        failed[spec["label"]] = f
    pr = pd.concat(prs, ignore_index=True)
    sm = summarize(pr)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = str(out.with_suffix(""))
    pr.to_csv(out, index=False, float_format="%.5g")
    sm.to_csv(f"{stem}_summary.csv", index=False, float_format="%.5g")
    pd.concat(sts, ignore_index=True).to_csv(f"{stem}_static.csv", index=False,
                                             float_format="%.5g")
    vd = verdict(pr, sm, failed)
    Path(f"{stem}_verdict.json").write_text(json.dumps(vd, indent=1, default=float) + "\n")
    print(sm.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    for m, v in vd["movies"].items():
        print(f"{m}: {'PASS' if v['pass'] else 'FAIL'} "
              + json.dumps({k: v[k] for k in v if k != "pass"}, default=float))
    print(f"all pass: {vd['all_pass']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
