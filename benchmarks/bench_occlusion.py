"""Cost of the occlusion-aware refinement against plain trackpy and the spot fit, same run.

A rendered DEM movie's frames are located three times, interleaved: trackpy alone
(``refine="none"``), the spot fit (``"fit"``) and the occlusion model
(``"occlusion"``); reported per method: the CPU time of deriving the locate
parameters from the three sample frames (for ``fit`` and ``occlusion`` this measures
the spot template, for ``occlusion`` also the raw spot and the occluding disc) and the
CPU and wall time per frame (the best of ``--repeat`` passes).

    python benchmarks/bench_occlusion.py MOVIE [--frames 20] [--repeat 2]
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from granshear.dem.camera import read_camera_geometry
from granshear.measure.locate import default_locate_parameters, locate_frames, sample_frames
from granshear.measure.reading import open_movie


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("movie")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    D = float(read_camera_geometry(a.movie)["px_per_d"])
    movie = open_movie(a.movie)
    frames = [movie[t] for t in range(a.frames)]
    samples = sample_frames(movie)
    params, setup = {}, {}
    for m in ("none", "fit", "occlusion"):
        c0 = time.process_time()
        params[m] = default_locate_parameters(samples, D, refine=m)
        setup[m] = time.process_time() - c0
    best = {m: (float("inf"), float("inf")) for m in params}
    for _ in range(a.repeat):
        for m, lp in params.items():
            c0, w0 = time.process_time(), time.perf_counter()
            locate_frames(np.stack(frames), lp, progress=False)
            c, w = time.process_time() - c0, time.perf_counter() - w0
            best[m] = (min(best[m][0], c), min(best[m][1], w))
    lp = params["occlusion"]
    print(f"{a.movie}: {a.frames} frames, D = {D:g} px; occluder R = "
          f"{lp.refine_occluder_radius:.2f} px, edge w = {lp.refine_edge_width:.2f} px")
    print("| refine | parameters CPU (s) | CPU ms/frame | wall ms/frame | CPU / plain | "
          "CPU / fit |")
    print("|---|---|---|---|---|---|")
    for m in params:
        print(f"| {m} | {setup[m]:.1f} | {1e3 * best[m][0] / a.frames:.0f} | "
              f"{1e3 * best[m][1] / a.frames:.0f} | {best[m][0] / best['none'][0]:.2f} | "
              f"{best[m][0] / best['fit'][0]:.2f} |")


if __name__ == "__main__":
    main()
