"""Where the camera puts its grains across the gap (diagnosis only: reads the truth).

Every feature of the first ``N_FRAMES`` frames is matched to the true layer grain under
it as in ``camera_paired.py`` (after removing the median offset of all features, the
highlight's common shift); its position error is projected on the radial direction at
the true centre (+: away from the axis, i.e. away from the moving inner wall) and
averaged per 1-d bin of the true distance from the inner wall.  A common shift of all
features averages out of this; what is left is a position error that depends on the
distance from a wall, which bins steps at the wrong distance (``offset_v`` of
``camera_paired.py``) and which a light calibration cannot remove.

    python benchmarks/camera_radial_error.py MOVIE TRACKS [N_FRAMES]

(docs/validation.md Sec. 10 (g), the 4000-tau run.)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_paired import _read, _truth, match_features  # noqa: E402

from granshear.dem.camera import polar_geometry, read_camera_geometry  # noqa: E402


def radial_error(movie, tracks, n_frames=2000):
    """Mean, SD and count of the radial position error (d) per bin of true distance."""
    g = read_camera_geometry(movie)
    D = float(g["px_per_d"])
    (cx, cy), R = polar_geometry(g)
    tr = _read(tracks)
    tr = tr[tr.frame < n_frames]
    truth = _truth(movie)
    truth = truth[truth.frame < n_frames]
    f, shift = match_features(tr, truth, D)
    f = f[f.tp >= 0]
    xt, yt = f.x - shift[0] - f.ex, f.y - shift[1] - f.ey
    rt = np.hypot(xt - cx, yt - cy)
    er = (f.ex * (xt - cx) + f.ey * (yt - cy)) / rt / D
    y = (rt - R) / D
    table = (pd.DataFrame({"y": np.floor(y) + 0.5, "radial_error_d": er})
             .groupby("y").radial_error_d.agg(["mean", "std", "count"]))
    table["sem"] = table["std"] / np.sqrt(table["count"])
    return table, shift


if __name__ == "__main__":
    table, shift = radial_error(sys.argv[1], sys.argv[2],
                                int(sys.argv[3]) if len(sys.argv) > 3 else 2000)
    print("common shift removed (px):", np.round(shift, 4))
    print(table.round(4).to_string())
