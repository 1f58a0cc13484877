"""What a known highlight offset does to the camera's profiles (docs/validation.md Sec. 10 (h)).

For each rendered movie and its tracks, ``compare_camera`` as located and with every
feature shifted by the truth's offset (the median true centre - feature over matched
features, ``camera_outline.truth_offset``): the number a calibration would have to give
``granshear profiles --position-offset``.  Same tracks, only the offset differs.

    python benchmarks/camera_position_offset.py OUT.csv NAME:MOVIE:TRACKS:STRIDES [...]
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_outline import truth_offset  # noqa: E402

from granshear.dem.camera import compare_camera, read_camera_geometry  # noqa: E402


def main(out, *specs):
    rows = []
    for spec in specs:
        name, movie, tracks, strides = spec.split(":")
        strides = tuple(int(v) for v in strides.split(","))
        tr = pd.read_parquet(tracks) if tracks.endswith(".parquet") else pd.read_csv(tracks)
        p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
        truth = pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))
        off = -truth_offset(tr, truth, read_camera_geometry(movie)["px_per_d"])
        for lab, o in (("as located", (0.0, 0.0)), ("shifted", tuple(off))):
            r = compare_camera(movie, tracks=tr.assign(x=tr.x + o[0], y=tr.y + o[1]),
                               strides=strides, min_steps=500, n_boot=100)
            rows.append(r["table"].assign(movie=name, shift=lab, dx_px=o[0], dy_px=o[1]))
    pd.concat(rows, ignore_index=True).to_csv(out, index=False, float_format="%.5g")


if __name__ == "__main__":
    main(*sys.argv[1:])
