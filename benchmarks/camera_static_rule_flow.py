"""Diagnosis of docs/validation.md Sec. 10 (p): the static grains against the flowing ones.

For W1 and W2 (no rule reads it): the static features the library finds
(``static_wall_noise``) checked against the truth and the run's data file as Sec. 10 (o)
did, and per bin the flowing grains' real step noise at 1 tau (camera step minus the same
grain's true step, ``var / 2`` per coordinate) with the same steps' ``<ep^2>``, beside
the static estimate (``camera_static_noise.flow_noise``).  Writes
``docs/validation/camera_static_rule_W_flow.csv``; about 6 s of CPU.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
import camera_static_noise as csn
from camera_paired import match_features

from granshear.measure.static_noise import static_wall_noise

MOVIES = {m: {"tracks": f"/work/runs23/W/{m}.auto_gap.parquet",
              "truth": f"/work/runs22/W/{m}.truth.csv",
              "geometry": f"/work/runs22/W/{m}.tif.meta.json", "run": "/work/runs22/fresh3",
              "stride": 2} for m in ("W1", "W2")}


def main(out="docs/validation/camera_static_rule_W_flow.csv"):
    rows = []
    for m, spec in MOVIES.items():
        g = json.loads(Path(spec["geometry"]).read_text())["diagnostics"]["camera_geometry"]
        D, gap, R = float(g["px_per_d"]), float(g["gap_d"]), float(g["inner_radius_px"])
        c = tuple(float(v) for v in g["center_px"])
        tr = pd.read_parquet(spec["tracks"])
        truth = pd.read_csv(spec["truth"], usecols=["frame", "particle", "x", "y"])
        st = static_wall_noise(tr["frame"], tr["particle"], tr["x"], tr["y"], center=c,
                               inner_radius=R, grain_diameter=D, gap=gap, ep=tr["ep"],
                               max_ep=0.1 * D, rng=0)
        near = csn.truth_share(tr, truth, st.particles, D)
        wall, dist = csn.cell_share(tr, st.particles, {"run": spec["run"]}, c, D)
        print(f"{m}: {st.n_grains} static grains; positions within 0.4 d of a flowing true "
              f"grain {near:.3f}; within 0.3 d of an outer-wall grain {wall:.3f} (median "
              f"{dist:.3f} d)")
        feats, shift = match_features(tr, truth, D)
        fl = csn.flow_noise(feats, truth, spec["stride"], c, R, D, shift, gap)
        fl.insert(0, "movie", m)
        fl["static_r"], fl["static_t"], fl["static_mean"] = (
            st.sigma2_radial, st.sigma2_tangential, st.sigma2)
        fl["static_grains"], fl["truth_near_share"], fl["outer_wall_share"] = (
            st.n_grains, near, wall)
        rows.append(fl)
    pd.concat(rows).to_csv(out, index=False, float_format="%.5g")


if __name__ == "__main__":
    main(*sys.argv[1:])
