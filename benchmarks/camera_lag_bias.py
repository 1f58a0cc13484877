"""Where the lag noise estimate goes wrong: its bias measured on the truth's own tracks.

Diagnosis only (docs/validation.md Sec. 10 (k)); nothing here enters the pipeline.

The profiles' lag estimate of the noise, per bin, is the quadratic extrapolation of the
radial displacement variances at lags 1, 2, 3 (in frames of the analysed stride) to lag
0: ``3 v1 - 3 v2 + v3 = 2 sigma^2 + 2 (C2 - C1)``, with ``C_j`` the autocovariance of the
true radial steps.  On the truth's positions (``sigma = 0``) the same expression is the
estimate's *bias*, ``2 (C2 - C1)``, alone.  Per bin (4-frame segments binned by the mean
radius of their first and last position, the radial component about the midpoint, as
``compute_profiles`` does) this script writes, over the truth's radial step variance
``v1``:

* ``truth_lag``: ``(3 v1 - 3 v2 + v3) / v1`` of the truth (the bias; > 0: caging, the
  estimate removes real motion; < 0: persistent steps, it removes too little);
* ``truth_C1``, ``truth_C2``: the truth's step autocovariances at lags 1, 2 over ``v1``;
* for each track table given: ``<name>_lag`` (the camera's extrapolation, signed, not
  clamped), ``<name>_ep`` (``2 <ep^2>`` of the same segments' first positions) and
  ``<name>_noise`` (``v1`` of the camera minus ``v1`` of the truth: the noise the
  camera's radial steps carry, plus the difference of the two samples of grains).

    python benchmarks/camera_lag_bias.py OUT.csv MOVIE STRIDE NAME:TRACKS [...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from granshear.dem.camera import polar_geometry, read_camera_geometry
from granshear.measure.interval import subsample_tracks

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import _read  # noqa: E402

MAX_EP = 0.1


def lag_sums(tracks, stride, center, R, D, n_bins):
    """Per bin: segments, v1, v2, v3 (d^2) and 2 <ep^2> (d^2) of 4-frame segments."""
    t = subsample_tracks(tracks, stride).sort_values(["particle", "frame"], kind="stable")
    p, f = t["particle"].to_numpy(), t["frame"].to_numpy()
    x, y = t["x"].to_numpy(float) - center[0], t["y"].to_numpy(float) - center[1]
    ep = t["ep"].to_numpy(float) / D if "ep" in t else np.zeros(len(t))
    good = np.isfinite(ep) & (ep <= MAX_EP)
    n = len(t) - 3
    i = np.arange(max(n, 0))
    ok = (p[i + 3] == p[i]) & (f[i + 3] == f[i] + 3)
    for k in range(4):
        ok &= good[i + k]
    i = i[ok]
    rm = 0.5 * (np.hypot(x[i], y[i]) + np.hypot(x[i + 3], y[i + 3]))
    b = np.floor((rm - R) / D).astype(int)
    keep = (b >= 0) & (b < n_bins)
    i, b = i[keep], b[keep]
    out = {"n": np.bincount(b, minlength=n_bins).astype(float)}
    for k in (1, 2, 3):
        mx, my = 0.5 * (x[i] + x[i + k]), 0.5 * (y[i] + y[i + k])
        dr = ((x[i + k] - x[i]) * mx + (y[i + k] - y[i]) * my) / np.hypot(mx, my) / D
        s1 = np.bincount(b, dr, n_bins)
        s2 = np.bincount(b, dr * dr, n_bins)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[f"v{k}"] = s2 / out["n"] - (s1 / out["n"]) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        out["ep2"] = 2 * np.bincount(b, ep[i] ** 2, n_bins) / out["n"]
    return out


def main(out, movie, stride, *specs):
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    center, R = polar_geometry(g)
    n_bins = int(np.floor(float(g["gap_d"])))
    p = Path(movie)
    tp = p.with_name(p.stem + ".truth.csv")
    truth = pd.read_csv(tp if tp.exists() else tp.with_name(tp.name + ".gz"))
    s = int(stride)
    T = lag_sums(truth[["frame", "particle", "x", "y"]], s, center, R, D, n_bins)
    v1 = T["v1"]
    c1 = (T["v2"] - 2 * T["v1"]) / 2
    c2 = (T["v3"] - 3 * T["v1"] - 4 * c1) / 2
    tab = pd.DataFrame({"movie": p.stem, "stride": s,
                        "interval_tau": s * float(g["frame_interval_tau"]),
                        "y": np.arange(n_bins) + 0.5, "truth_segments": T["n"],
                        "truth_lag": (3 * T["v1"] - 3 * T["v2"] + T["v3"]) / v1,
                        "truth_C1": c1 / v1, "truth_C2": c2 / v1})
    for spec in specs:
        name, path = spec.split(":", 1)
        C = lag_sums(_read(path), s, center, R, D, n_bins)
        tab[f"{name}_lag"] = (3 * C["v1"] - 3 * C["v2"] + C["v3"]) / v1
        tab[f"{name}_ep"] = C["ep2"] / v1
        tab[f"{name}_noise"] = (C["v1"] - v1) / v1
    tab.to_csv(out, index=False, float_format="%.4g")
    pd.set_option("display.width", 250)
    print(tab.round(3).to_string(index=False))


if __name__ == "__main__":
    main(*sys.argv[1:])
