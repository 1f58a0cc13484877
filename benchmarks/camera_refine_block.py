"""Does ``--refine auto``'s decision depend on its block of frames? (docs/validation.md
Sec. 10 (j), the block-size paragraph.)

``granshear track --refine auto`` decides from a block of N = min(n, max(20, min(40,
n // 5))) consecutive frames from the middle of the movie
(:func:`granshear.measure.tracking.auto_block`).  Here the statistic ``S`` of
:func:`granshear.measure.choice.choose_refinement` (its defaults: ``max_ep`` 0.1 d, 200
steps a bin, 10 bootstrap blocks, 200 replicates) is computed on the whole movie and on
blocks of 20, 40 and 80 frames starting at 10, 30, 50 (the middle: ``auto``'s own
block for N = 40), 70 and 90 % of the movie, from the movie's two full track tables
(``fit`` and ``occlusion``) restricted to the block's frames.  ``auto`` itself locates
and links the block alone; the steps inside the block are the same consecutive-frame
pairs, and only tracks cut at the block's ends could link differently.  Nothing is
tuned: ``choice.py`` is not changed by this measurement.

    python benchmarks/camera_refine_block.py OUT.csv LABEL:MOVIE:FIT:OCCL [...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from granshear.dem.camera import read_camera_geometry
from granshear.measure.choice import THRESHOLD, choose_refinement
from granshear.measure.flowfield import FlowGeometry

BLOCKS = (20, 40, 80)
STARTS = (0.1, 0.3, 0.5, 0.7, 0.9)


def _read(path):
    cols = ["frame", "particle", "x", "y", "ep"]
    return pd.read_parquet(path, columns=cols) if Path(path).suffix == ".parquet" \
        else pd.read_csv(path, usecols=cols)


def rows_for(label, movie, fit, occ):
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    geo = FlowGeometry(kind="circular", center=tuple(g["center_px"]),
                       inner_radius=float(g["inner_radius_px"]))
    tf, to = _read(fit), _read(occ)
    f0 = int(min(tf.frame.min(), to.frame.min()))
    n = int(max(tf.frame.max(), to.frame.max())) - f0 + 1
    out = []
    whole = choose_refinement(tf, to, geo, grain_diameter=D)
    out.append({"movie": label, "n_frames": n, "block": n, "start_fraction": 0.0,
                "first_frame": f0, "S": whole.statistic, "S_err": whole.statistic_err,
                "shift_d": whole.median_shift_px / D, "bins": len(whole.bins),
                "choice": whole.choice})
    for N in BLOCKS:
        for q in STARTS:
            # the middle block is auto's own: (n - N) // 2
            a = f0 + ((n - N) // 2 if q == 0.5 else int(round(q * (n - N))))
            r = choose_refinement(tf[(tf.frame >= a) & (tf.frame < a + N)],
                                  to[(to.frame >= a) & (to.frame < a + N)], geo,
                                  grain_diameter=D)
            out.append({"movie": label, "n_frames": n, "block": N, "start_fraction": q,
                        "first_frame": a, "S": r.statistic, "S_err": r.statistic_err,
                        "shift_d": r.median_shift_px / D, "bins": len(r.bins),
                        "choice": r.choice})
    return out


def main(out, *specs):
    rows = []
    for spec in specs:
        label, movie, fit, occ = spec.split(":")
        rows += rows_for(label, movie, fit, occ)
        t = pd.DataFrame([r for r in rows if r["movie"] == label])
        w = t.iloc[0]
        b = t.iloc[1:]
        print(f"{label}: whole S = {w.S:+.3f} +- {w.S_err:.3f} ({w.choice}); blocks: "
              + "; ".join(f"N={N}: S {g.S.min():+.3f}..{g.S.max():+.3f}, choices "
                          f"{dict(g.choice.value_counts())}" for N, g in b.groupby("block")),
              flush=True)
    t = pd.DataFrame(rows)
    t["above_threshold"] = t["S"] > THRESHOLD
    t.to_csv(out, index=False, float_format="%.5g")


if __name__ == "__main__":
    main(*sys.argv[1:])
