"""Which noise correction should be the default?  Every candidate against the truth.

The rule that decides, fixed before the measurement (docs/validation.md Sec. 10 (d)):

* candidates: ``noise_source`` = ``auto``, ``ep``, ``lag``, ``uncorrelated`` (none, ``ep``
  set to zero, is measured for reference only);
* for each, ``E`` = the largest ``|camera / truth - 1|`` of ``dv_par`` and ``dv_perp``
  over every movie, every interval and every bin that ``compare_camera`` checks (at
  least 1000 steps in both the camera's and the truth's profiles, the truth's
  fluctuation resolved); a checked bin whose camera value is unresolved (the correction
  removed everything) counts as 100 %;
* the default is the candidate with the smallest ``E``; two within 2 points of each
  other are ranked by the mean ``|camera / truth - 1|`` over the same values;
* a candidate for which the demo's synthetic movie misses the issue's targets (the
  two-region fit's chi2/dof <= 2, no residual beyond 3 sigma) is out.

Nothing in the rule reads how a movie was drawn: only the truth's positions.

    python benchmarks/camera_noise_rule.py OUT.csv DEMO_DIR LABEL:MOVIE:TRACKS:STRIDES [...]

``DEMO_DIR`` is a ``granshear demo`` folder (``tracks.csv``, ``prescribed_profiles.csv``);
``TRACKS`` may be ``-`` (the movie is tracked here).  Writes ``OUT.csv`` (one row per
candidate, movie, stride and bin), ``OUT.summary.csv`` (per candidate: ``E``, the mean,
the worst row; per movie and stride the range) and ``OUT.demo.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from granshear.dem.camera import compare_camera, read_camera_geometry

CANDIDATES = ("auto", "ep", "lag", "uncorrelated")
MIN_STEPS = 1000
TIE = 0.02


def _read(path):
    return pd.read_parquet(path) if str(path).endswith(".parquet") else pd.read_csv(path)


def _truth(movie):
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    return pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))


def movie_rows(label, movie, tracks, strides):
    truth = _truth(movie)
    g = read_camera_geometry(movie)
    if tracks == "-":
        from granshear.measure.tracking import track_movie

        tr = track_movie(movie, g["px_per_d"], grain_diameter=g["px_per_d"],
                         center=tuple(g["center_px"]), inner_radius=g["inner_radius_px"],
                         progress=False).tracks
    else:
        tr = _read(tracks)
    rows = []
    for ns in (*CANDIDATES, "none"):
        t = tr.assign(ep=0.0) if ns == "none" else tr
        r = compare_camera(movie, truth=truth, geometry=g, tracks=t, strides=strides,
                           min_steps=MIN_STEPS, n_boot=50,
                           noise_source="ep" if ns == "none" else ns)
        tab = r["table"].assign(noise=ns, movie=label)
        tab["interval_tau"] = tab["stride"] * g["frame_interval_tau"]
        src = {s: r["noise"][s].get("source_per_bin") for s in r["noise"]}
        tab["lag_bins"] = [np.nan if src.get(s) is None or i >= len(src[s]) else
                           float(src[s][i] == "lag")
                           for s, i in zip(tab["stride"], (tab["y"] - 0.5).astype(int))]
        rows.append(tab)
    return pd.concat(rows, ignore_index=True)


def demo_fits(demo):
    """Profiles + two-region fit of the demo's tracks with each candidate."""
    import tempfile

    from granshear.cli import main

    demo = Path(demo)
    presc = pd.read_csv(demo / "prescribed_profiles.csv")
    out = {}
    geo = ["--center", "160.0", "-24.0", "--inner-radius", "80.0", "--grain-diameter", "12.0"]
    with tempfile.TemporaryDirectory() as tmp:
        for ns in CANDIDATES:
            prof, fit = Path(tmp) / f"{ns}.csv", Path(tmp) / f"{ns}.json"
            assert main(["profiles", str(demo / "tracks.csv"), *geo, "--y-max", "16",
                         "--noise-source", ns, "-o", str(prof), "--no-progress"]) == 0
            assert main(["fit", str(prof), "--height", "16", "-o", str(fit)]) == 0
            f = json.loads(fit.read_text())
            p = pd.read_csv(prof).merge(presc[["y", "dv_par", "dv_perp"]], on="y",
                                        suffixes=("", "_true"))
            res = np.r_[f["residuals"]["v"], f["residuals"]["dv"]]
            out[ns] = {"chi2_dof": f["chi2_dof"], "delta": f["delta"],
                       "delta_err": f["stderr"]["delta"], "beta": f["beta"],
                       "beta_err": f["stderr"]["beta"], "y_w": f["y_w"],
                       "max_abs_residual_sigma": float(np.nanmax(np.abs(res))),
                       "dv_par_rel": [round(v, 4) for v in p.dv_par / p.dv_par_true - 1],
                       "dv_perp_rel": [round(v, 4) for v in p.dv_perp / p.dv_perp_true - 1]}
            out[ns]["targets_met"] = bool(out[ns]["chi2_dof"] <= 2
                                          and out[ns]["max_abs_residual_sigma"] <= 3)
    return out


def summarize(tab, demo):
    rows = []
    for ns in (*CANDIDATES, "none"):
        t = tab[tab.noise == ns]
        vals = []
        for q in ("dv_par", "dv_perp"):
            c = t[t[f"{q}_checked"]]
            e = np.abs(c[f"{q}_rel"].to_numpy(float))
            e = np.where(np.isfinite(e), e, 1.0)
            vals += [(v, m, s, y, q) for v, m, s, y in zip(e, c.movie, c.interval_tau, c.y)]
        e = np.array([v[0] for v in vals])
        w = vals[int(np.argmax(e))]
        rows.append({"noise": ns, "E": e.max(), "mean": e.mean(), "n_values": e.size,
                     "worst": f"{w[1]} {w[2]:.3g} tau {w[4]} {w[3]:g} d",
                     "demo_targets_met": demo.get(ns, {}).get("targets_met")})
    s = pd.DataFrame(rows)
    ok = s[s.noise.isin(CANDIDATES) & (s.demo_targets_met != False)]
    best = ok.E.min()
    near = ok[ok.E <= best + TIE]
    s["chosen"] = s.noise == near.sort_values("mean").noise.iloc[0]
    return s


def main(out, demo, *specs):
    out = Path(out)
    tabs = []
    for spec in specs:
        label, movie, tracks, strides = spec.split(":")
        tabs.append(movie_rows(label, movie, tracks, tuple(int(v) for v in strides.split(","))))
        print("done", label, flush=True)
    tab = pd.concat(tabs, ignore_index=True)
    keep = ["movie", "noise", "stride", "interval_tau", "y", "n_camera", "n_truth", "lag_bins"] + [
        f"{q}_{s}" for q in ("v", "dv_par", "dv_perp")
        for s in ("camera", "camera_err", "truth", "truth_err", "rel", "checked")]
    tab[keep].to_csv(out, index=False, float_format="%.5g")
    d = demo_fits(demo)
    out.with_suffix(".demo.json").write_text(json.dumps(d, indent=1) + "\n")
    s = summarize(tab, d)
    s.to_csv(out.with_suffix(".summary.csv"), index=False, float_format="%.4g")
    pd.set_option("display.width", 200)
    print(s.to_string())
    print(json.dumps({k: {q: v[q] for q in ("chi2_dof", "max_abs_residual_sigma", "delta",
                                            "beta")} for k, v in d.items()}, indent=1))
    # per movie and interval: the range of each candidate over bins 0.5-4.5 d (dv_perp, dv_par)
    inner = tab[tab.y < 5]
    g = inner.groupby(["movie", "interval_tau", "noise"])
    r = g.agg(perp_lo=("dv_perp_rel", "min"), perp_hi=("dv_perp_rel", "max"),
              par_lo=("dv_par_rel", "min"), par_hi=("dv_par_rel", "max"))
    print((100 * r).round(1).unstack("noise").to_string())


if __name__ == "__main__":
    main(*sys.argv[1:])
