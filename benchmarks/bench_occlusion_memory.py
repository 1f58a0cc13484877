"""Memory of the occlusion model's self-measurement (``estimate_occlusion_model``) against
the frame's area.

``default_locate_parameters(..., refine="occlusion")`` measures a movie's raw spot
profile and occluding disc from its three sample frames
(:func:`granshear.measure.occlusion.estimate_occlusion_model`).  For each movie, in a
fresh process: that call's peak of Python-traced memory (``tracemalloc``: numpy's
arrays; numba's own allocations are not traced) and its peak resident memory above
the process's before it (``VmHWM``, reset through ``/proc/self/clear_refs``), its CPU
time, and for scale the traced peak of one frame's ``refine_occluded`` with the model
found (what locating each frame of the movie costs anyway); then the model itself
(template, ``R``, ``w``), so that two versions of the code can be compared on the same
frames.

    python benchmarks/bench_occlusion_memory.py MOVIE [MOVIE ...] [--src SRC] [--json OUT]

``--src`` runs the measurement with another source tree first on the path (e.g. an
older version of ``src/``, unpacked with ``git archive``).  Movies for the table of
BENCHMARKS.md: three frames of the 4000-tau run filmed at 10, 20 and 40 px/d
(``granshear dem render /work/runs20/long4000 -o m10.tif --px-per-d 10 --frames 3``:
300^2, 600^2 and 1200^2 px, about 520 grains each).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def _rss_kb(field):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def _reset_peak_rss():
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def measure(movie):
    """The measurement of one movie (run in a fresh process)."""
    import logging
    import tracemalloc

    import numpy as np

    import granshear.measure.occlusion as occ
    from granshear.dem.camera import read_camera_geometry
    from granshear.measure.locate import default_locate_parameters, sample_frames
    from granshear.measure.reading import open_movie

    logging.disable(logging.WARNING)
    D = float(read_camera_geometry(movie)["px_per_d"])
    frames = [np.asarray(f) for f in sample_frames(open_movie(movie))]
    original = occ.estimate_occlusion_model
    seen = {}

    def measured(frames, positions, **kw):
        # numba's kernels loaded (from its cache) before the measurement
        f0, (x0, y0) = np.asarray(frames[0], float)[:64, :64], positions[0]
        m = (x0 < 60) & (y0 < 60)
        cone = occ.SpotTemplate(0.5, tuple(np.linspace(1.0, 0.0, 8)))
        occ.refine_occluded(f0, x0[m], y0[m], cone, noise_size=kw["noise_size"],
                            smoothing_size=kw["smoothing_size"], fit_radius=kw["fit_radius"],
                            occluder_radius=0.5 * kw["diameter"], edge_width=2.0, full=True)
        seen["grains"] = [len(p[0]) for p in positions]
        rss0 = _rss_kb("VmRSS")
        reset = _reset_peak_rss()
        tracemalloc.start()
        c0 = time.process_time()
        out = original(frames, positions, **kw)
        seen["cpu_s"] = time.process_time() - c0
        seen["traced_peak_mb"] = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        seen["rss_peak_above_mb"] = (_rss_kb("VmHWM") - rss0) / 1e3 if reset else None
        tmpl, R, w, _ = out
        tracemalloc.start()
        occ.refine_occluded(frames[0], *positions[0], tmpl, noise_size=kw["noise_size"],
                            smoothing_size=kw["smoothing_size"], fit_radius=kw["fit_radius"],
                            occluder_radius=R, edge_width=w)
        seen["one_frame_refine_traced_peak_mb"] = tracemalloc.get_traced_memory()[1] / 1e6
        tracemalloc.stop()
        return out

    occ.estimate_occlusion_model = measured
    lp = default_locate_parameters(frames, D, refine="occlusion")
    ny, nx = frames[0].shape
    return {"movie": movie, "shape": [ny, nx], "diameter_px": D,
            "knots": len(lp.refine_template), **seen,
            "traced_bytes_per_px": seen["traced_peak_mb"] * 1e6 / (ny * nx),
            "template": [float(v) for v in lp.refine_template],
            "occluder_radius": float(lp.refine_occluder_radius),
            "edge_width": float(lp.refine_edge_width), "occlusion_py": occ.__file__}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("movies", nargs="+")
    ap.add_argument("--src", help="source tree to put first on the path")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(measure(a.movies[0])))
        return
    env = dict(os.environ)
    if a.src:
        env["PYTHONPATH"] = os.pathsep.join([a.src, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    rows = []
    print("| frames (px) | D (px) | knots | grains | CPU (s) | traced peak (MB) | B/px | "
          "RSS peak above start (MB) | one frame's refine_occluded (MB) | R, w (px) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for movie in a.movies:
        out = subprocess.run([sys.executable, __file__, "--one", movie], env=env, check=True,
                             capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        rows.append(r)
        rss = "n/a" if r["rss_peak_above_mb"] is None else f"{r['rss_peak_above_mb']:.0f}"
        print(f"| 3 x {r['shape'][0]} x {r['shape'][1]} | {r['diameter_px']:g} | {r['knots']} "
              f"| {min(r['grains'])}-{max(r['grains'])} | {r['cpu_s']:.1f} | "
              f"{r['traced_peak_mb']:.1f} | {r['traced_bytes_per_px']:.0f} | {rss} | "
              f"{r['one_frame_refine_traced_peak_mb']:.1f} | {r['occluder_radius']:.2f}, "
              f"{r['edge_width']:.2f} |", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
