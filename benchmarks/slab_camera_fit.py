"""Issue 11 item 3 through the camera: the 6611-grain slab's band fitted from its movie.

The commands a user runs (docs/validation.md Sec. 9 (g)); ``RUN`` is the finished
``granshear dem gravity`` folder ``slab_U0.2``, ``GEO`` the movie sidecar's
``polar_equivalent`` (``--center 100 -9999990 --inner-radius 10000000
--grain-diameter 10``), ``FPS`` its ``fps_for_speeds``::

    granshear dem render RUN -o slab.tif
    granshear track slab.tif --diameter 10 GEO -o tracks.csv
    granshear dem render RUN -o still.tif --start 20 --stride 40 --frames 5 --seed 21
    granshear dem render RUN -o still_turned.tif --start 20 --stride 40 --frames 5 \
        --seed 22 --light-azimuth 180
    granshear calibrate light-offset still.tif still_turned.tif --diameter 10 -o light.json
    granshear profiles tracks.csv GEO --fps FPS --y-max 16 [--calibration light.json] \
        -o profiles_{plain,cal}.csv
    granshear fit profiles_{plain,cal}.csv --height 16 -o fit_{plain,cal}.json

and, for the estimator without the camera, the truth's positions (``frame, particle, x,
y`` of ``slab.truth.csv``) through the same ``profiles --static-error 0`` and ``fit``
(``fit_truth.json``); the same at 2 and 4 frames (``*_s2``, ``*_s4``: the tracks a camera
2 or 4 times slower would have seen, ``granshear.measure.interval.subsample_tracks``,
profiled with ``--fps FPS/k``).  ``interval`` is the frame interval in (d/g)^1/2 (0: the
particles' instantaneous velocities).  This script collects the fits beside the particles'
top-layer fit
(``gravity_cells.csv``) and the paper's numbers:

    python benchmarks/slab_camera_fit.py FOLDER OUT.csv
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def main(folder, out):
    folder = Path(folder)
    cells = pd.read_csv(ROOT / "docs" / "validation" / "gravity_cells.csv")
    top = cells[(cells["run"] == "slab_U0.2") & (cells["layer"] == "top")].iloc[0]
    rows = [{"source": "particles, top layer (instantaneous velocities)",
             **{k: float(top[k]) for k in ("delta", "delta_err", "y_w", "y_w_err", "beta",
                                           "beta_err", "alpha", "alpha_err", "chi2_dof")}}]
    cal = json.loads((folder / "light.json").read_text())
    dt = json.loads((folder / "slab.tif.meta.json").read_text())["diagnostics"][
        "camera_geometry"]["frame_interval_tau"]
    rows[0]["interval"] = 0.0
    for name, label in (("truth", "truth's positions through profiles (no camera)"),
                        ("plain", "camera, as located"),
                        ("cal", "camera, calibrated light offset")):
        for k, tail in ((1, ""), (2, "_s2"), (4, "_s4")):
            path = folder / f"fit_{name}{tail}.json"
            if not path.exists():
                continue
            f = json.loads(path.read_text())
            e = f["stderr"]
            off = cal["offset_px"] if name == "cal" else [0.0, 0.0]
            rows.append({"source": label, "interval": k * dt,
                         **{q: f[q] for q in ("delta", "y_w", "beta", "alpha")},
                         **{f"{q}_err": e[q] for q in ("delta", "y_w", "beta", "alpha")},
                         "chi2_dof": f["chi2_dof"], "bins": len(f["residuals"]["y"])
                         if isinstance(f.get("residuals"), dict) and "y" in f["residuals"]
                         else None,
                         "offset_dx_px": None if name == "truth" else off[0],
                         "offset_dy_px": None if name == "truth" else off[1]})
    rows.append({"source": "paper (glass beads)", "delta": 4.7, "y_w": 2.8, "alpha": 0.4})
    t = pd.DataFrame(rows)
    t.to_csv(out, index=False, float_format="%.4g")
    print(t.to_string())


if __name__ == "__main__":
    main(*sys.argv[1:])
