"""Should the occlusion-aware refinement be the default?  The rule, then the measurement.

The rule that decides, fixed (and committed) before the measurement
(docs/validation.md Sec. 10 (i)).  Candidates: ``refine="fit"`` (the default before)
and ``refine="occlusion"`` (:mod:`granshear.measure.refine`: every spot times the
transparency of the grains in front of it, the front/back order of each close pair
decided by the lower residual).  Each movie is tracked with both in the same way
(``track_movie`` with the movie's geometry sidecar, nothing else), the noise correction
is the default (``auto``).  ``occlusion`` becomes the default of ``granshear track
--refine`` only if all of:

(i)   the along-flow step gain of the partly hidden grains (truth column ``visible``
      < 0.95, ``camera_step_gain.py``) rises on movie A (0.98 tau) and on the long run
      L (0.97 tau): its mean over the bins 0.5-6.5 d is higher than with ``fit``;
(ii)  over the checked bins (``compare_camera``: >= 1000 steps in both, the truth's
      fluctuation resolved) of A (0.98 tau), B (0.98), C (0.88), the clip (0.98) and L
      (0.97), ``E`` = the largest ``|camera / truth - 1|`` of ``dv_par`` and ``dv_perp``
      is not larger than with ``fit`` (an unresolved checked value counts as 100 %),
      and the number of those values beyond 5 % is smaller;
(iii) the mean velocity's own error does not get worse: on L at 0.97 tau the largest
      ``|bias_v|`` (``camera_paired.py``) over the bins 0.5-5.5 d is not larger than
      with ``fit`` by more than 0.25 points (its block errors there are 0.07-0.9 %);
(iv)  the demo's synthetic movie tracked with ``occlusion`` still meets the issue's
      targets: the two-region fit's chi2/dof <= 2 and no residual beyond 3 sigma;
(v)   (diagnosis only, not a condition) the order decisions against the truth's depth
      on A: the fraction of close pairs whose front grain is the truth's higher one.

Otherwise ``occlusion`` stays an option (``--refine occlusion``) and the numbers are
reported.  Nothing in the rule or in the method reads how a movie was drawn: the truth
is read here for the comparison only.

    python benchmarks/camera_occlusion_rule.py OUT_DIR LABEL:MOVIE:FIT_TRACKS:STRIDE [...]

``FIT_TRACKS``: the movie's tracks with ``refine="fit"`` (``-``: tracked here); the
``occlusion`` tracks are made here (``OUT_DIR/LABEL.occlusion.parquet``, reused when
present).  Writes ``OUT_DIR/occlusion_rule.csv`` (candidate, movie, bin: the
fluctuations' ``rel``), ``occlusion_gain.csv``, ``occlusion_bias.csv`` and prints the
decision of (i)-(iii); (iv) is ``granshear demo`` run separately.

    python benchmarks/camera_occlusion_rule.py --combine OUT_DIR DIR [DIR ...]

decides over the tables of several earlier runs (e.g. the long run L measured apart).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import paired
from camera_step_gain import split

from granshear.dem.camera import compare_camera, read_camera_geometry

MIN_STEPS = 1000
HIDDEN = "visible < 0.95"


def _read(path):
    return pd.read_parquet(path) if str(path).endswith(".parquet") else pd.read_csv(path)


def _truth(movie):
    p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
    return pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))


def track(movie, refine, out):
    """Tracks of ``movie`` as ``granshear track`` makes them (geometry from its sidecar)."""
    import logging

    from granshear.measure.tracking import track_movie

    if out is not None and Path(out).exists():
        return _read(out)
    logging.disable(logging.WARNING)
    g = read_camera_geometry(movie)
    c0 = time.process_time()
    tr = track_movie(movie, g["px_per_d"], grain_diameter=g["px_per_d"],
                     center=tuple(g["center_px"]), inner_radius=g["inner_radius_px"],
                     progress=False, refine=refine)
    print(f"tracked {movie} refine={refine}: {time.process_time() - c0:.0f} s CPU "
          f"{tr.diagnostics['timing_s']}", flush=True)
    if out is not None:
        tr.tracks.to_parquet(out)
    return tr.tracks


def fluct_rows(label, movie, tracks, stride, refine):
    g = read_camera_geometry(movie)
    r = compare_camera(movie, truth=_truth(movie), geometry=g, tracks=tracks,
                       strides=(stride,), min_steps=MIN_STEPS, n_boot=50)
    tab = r["table"].assign(refine=refine, movie=label)
    tab["interval_tau"] = tab["stride"] * g["frame_interval_tau"]
    return tab


def decide(fl, gain, bias):
    out = {}
    for ref in ("fit", "occlusion"):
        t = fl[fl.refine == ref]
        vals = []
        for q in ("dv_par", "dv_perp"):
            c = t[t[f"{q}_checked"]]
            e = np.abs(c[f"{q}_rel"].to_numpy(float))
            vals.append(np.where(np.isfinite(e), e, 1.0))
        e = np.concatenate(vals)
        out[ref] = {"E": float(e.max()), "beyond_5pc": int((e > 0.05).sum()),
                    "n_values": int(e.size), "mean": float(e.mean())}
        hid = gain[(gain.refine == ref) & (gain.grains == HIDDEN)]
        out[ref]["gain_hidden"] = hid.groupby("movie").gain.mean().to_dict()
        b = bias[(bias.refine == ref) & (bias.movie == "L") & (bias.y < 6)]
        out[ref]["L_max_abs_bias_v"] = float(np.abs(b.bias_v).max()) if len(b) else np.nan
    f, o = out["fit"], out["occlusion"]
    c1 = all(o["gain_hidden"].get(m, -1) > f["gain_hidden"].get(m, np.inf)
             for m in ("A", "L") if m in f["gain_hidden"])
    c2 = o["E"] <= f["E"] and o["beyond_5pc"] < f["beyond_5pc"]
    c3 = not (o["L_max_abs_bias_v"] > f["L_max_abs_bias_v"] + 0.0025)
    out["conditions"] = {"(i) gain": bool(c1), "(ii) E and count": bool(c2),
                         "(iii) bias": bool(c3)}
    return out


def combine(out_dir, *dirs):
    import json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = {k: pd.concat([pd.read_csv(Path(d) / f"occlusion_{k}.csv") for d in dirs],
                      ignore_index=True) for k in ("rule", "gain", "bias")}
    for k, v in t.items():
        v.to_csv(out_dir / f"occlusion_{k}.csv", index=False, float_format="%.5g")
    d = decide(t["rule"], t["gain"], t["bias"])
    print(json.dumps(d, indent=1))
    (out_dir / "occlusion_decision.json").write_text(json.dumps(d, indent=1) + "\n")


def main(out_dir, *specs):
    if out_dir == "--combine":
        return combine(*specs)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fl, gains, biases = [], [], []
    for spec in specs:
        label, movie, fit_tracks, stride = spec.split(":")
        stride = int(stride)
        for ref in ("fit", "occlusion"):
            if ref == "fit" and fit_tracks != "-":
                tr = _read(fit_tracks)
            else:
                tr = track(movie, ref, out_dir / f"{label}.{ref}.parquet")
            fl.append(fluct_rows(label, movie, tr, stride, ref))
            p = out_dir / f"{label}.{ref}.tmp.parquet"
            tr.to_parquet(p)
            gains.append(split(movie, str(p), stride, label).assign(refine=ref))
            if label in ("A", "L"):
                biases.append(paired(movie, str(p), (stride,), label).assign(refine=ref))
            p.unlink()
        print("done", label, flush=True)
    fl = pd.concat(fl, ignore_index=True)
    gain = pd.concat(gains, ignore_index=True)
    bias = pd.concat(biases, ignore_index=True) if biases else pd.DataFrame(
        columns=["refine", "movie", "y", "bias_v"])
    fl.to_csv(out_dir / "occlusion_rule.csv", index=False, float_format="%.5g")
    gain.to_csv(out_dir / "occlusion_gain.csv", index=False, float_format="%.4g")
    bias.to_csv(out_dir / "occlusion_bias.csv", index=False, float_format="%.5g")
    d = decide(fl, gain, bias)
    import json

    print(json.dumps(d, indent=1))
    (out_dir / "occlusion_decision.json").write_text(json.dumps(d, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
