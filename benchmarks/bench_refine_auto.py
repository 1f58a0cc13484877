"""Cost of ``--refine auto`` against tracking with ``occlusion`` (and ``fit``), same run.

The whole of ``track_movie`` (locate parameters, locate, link; in this process, no
checkpoint) with ``refine="fit"``, ``"occlusion"`` and ``"auto"`` on one movie, with
the geometry of its sidecar; CPU time of each, and the parts of ``auto``: the block
(``auto_block``: located with both refinements and linked twice) and the rest.

    python benchmarks/bench_refine_auto.py MOVIE [--frames N]

``--frames``: only the first N frames (the block is then chosen within them).
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from granshear.dem.camera import read_camera_geometry
from granshear.measure.reading import open_movie
from granshear.measure.tracking import auto_block, track_movie


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("movie")
    ap.add_argument("--frames", type=int, default=None)
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    g = read_camera_geometry(a.movie)
    D = float(g["px_per_d"])
    movie = open_movie(a.movie)
    n = len(movie) if a.frames is None else min(a.frames, len(movie))
    frames = np.stack([movie[t] for t in range(n)])
    cpu, res = {}, {}
    for m in ("fit", "occlusion", "auto"):
        c0 = time.process_time()
        res[m] = track_movie(frames, D, grain_diameter=D, center=tuple(g["center_px"]),
                             inner_radius=float(g["inner_radius_px"]), progress=False,
                             refine=m)
        cpu[m] = time.process_time() - c0
    ch = res["auto"].diagnostics["refine_choice"]
    print(f"{a.movie}: {n} frames, D = {D:g} px; auto block {auto_block(n)} -> {ch['choice']} "
          f"(S = {ch['statistic']:+.3f})")
    print("| refine | CPU (s) | CPU / occlusion |")
    print("|---|---|---|")
    for m, c in cpu.items():
        print(f"| {m} | {c:.1f} | {c / cpu['occlusion']:.2f} |")
    t = ch["timing_s"]
    print(f"auto, wall: locate parameters (both) {t['locate_parameters']:.1f} s, block "
          f"{t['block']:.1f} s, statistic {t['statistic']:.2f} s")


if __name__ == "__main__":
    main()
