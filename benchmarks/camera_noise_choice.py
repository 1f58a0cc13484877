"""Each noise correction of the profiles against the truth, on rendered DEM movies.

For every movie (``granshear dem render``, truth and sidecar beside it) and its tracks
(``granshear track``), ``compare_camera`` is run with ``noise_source`` = ``auto``,
``lag``, ``ep`` and none (``ep`` set to zero) at the given strides: the rows of
docs/validation.md Sec. 10 (d) for movies B and C (movie A's come from
``camera_validation.py``).

    python benchmarks/camera_noise_choice.py OUT.csv MOVIE:TRACKS:STRIDES [...]

e.g. ``/tmp/c10b/B/movie.tif:/tmp/c10/B_new.tracks.parquet:1,5``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from granshear.dem.camera import compare_camera


def main(out, *specs):
    rows = []
    for spec in specs:
        movie, tracks, strides = spec.split(":")
        strides = tuple(int(v) for v in strides.split(","))
        tr = pd.read_parquet(tracks) if tracks.endswith(".parquet") else pd.read_csv(tracks)
        for ns in ("auto", "lag", "ep", "none"):
            t = tr if ns != "none" else tr.assign(ep=0.0)
            r = compare_camera(movie, tracks=t, strides=strides, min_steps=1000, n_boot=50,
                               noise_source="ep" if ns == "none" else ns)
            rows.append(r["table"].assign(noise=ns, movie=Path(movie).parent.name))
    keep = ["movie", "noise", "stride", "y", "n_camera", "n_truth"] + [
        f"{q}_{s}" for q in ("v", "dv_par", "dv_perp")
        for s in ("camera", "camera_err", "truth", "truth_err", "rel")]
    pd.concat(rows, ignore_index=True)[keep].to_csv(out, index=False, float_format="%.5g")


if __name__ == "__main__":
    main(*sys.argv[1:])
