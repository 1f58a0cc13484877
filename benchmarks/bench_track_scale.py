"""A long 512 x 512 px movie tracked end to end: throughput and peak memory.

The movie (steady flow, 12 px grains, inner radius 160 px, ~780 grains per
frame) is simulated and rendered chunk by chunk
(:func:`granshear.measure.synthetic.stream_frames`) straight into a TIFF, so
it is never held in memory; then ``granshear track`` runs on it in a
subprocess under ``/usr/bin/time -v`` (peak resident memory: the largest of
the main process and its workers) for each ``--workers`` value.  Output:
Parquet.  The sidecar's per-stage times are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def render(path: Path, frames: int) -> tuple[float, float]:
    from granshear.measure.synthetic import CouetteCell, stream_frames, write_tiff

    cell = CouetteCell(shape=(512, 512), center=(256.0, -48.0), inner_radius=160.0)
    t0 = time.perf_counter()
    write_tiff(path, stream_frames(cell, n_frames=frames, chunk_frames=200, v_wall=0.5,
                                   rng=np.random.default_rng(14)), force=True)
    return time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def track(movie: Path, out: Path, workers: int, chunk: int) -> dict:
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "granshear.cli", "track", str(movie),
           "-o", str(out), "--diameter", "12", "--no-progress", "--force",
           "--workers", str(workers), "--chunk-frames", str(chunk)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if p.returncode:
        sys.exit(p.stderr)
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1))
    user = float(re.search(r"User time \(seconds\): ([\d.]+)", p.stderr).group(1))
    sysr = float(re.search(r"System time \(seconds\): ([\d.]+)", p.stderr).group(1))
    side = json.loads(Path(str(out) + ".meta.json").read_text())
    return {"wall": wall, "cpu": user + sysr, "maxrss_mb": rss / 1024,
            "timing": side["diagnostics"]["timing_s"],
            "rows": side["diagnostics"]["n_features"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--workers", type=int, nargs="+", default=[2])
    ap.add_argument("--chunk-frames", type=int, default=100)
    ap.add_argument("--dir", help="folder for the movie (default: a temporary one)")
    args = ap.parse_args(argv)
    print("command:", "python " + " ".join([os.path.relpath(__file__)] + (argv or sys.argv[1:])))
    with tempfile.TemporaryDirectory(dir=args.dir) as d:
        movie = Path(d) / "long.tif"
        wall, rss = render(movie, args.frames)
        size = movie.stat().st_size / 1e6
        print(f"rendered {args.frames} frames of 512x512 px ({size:.0f} MB TIFF) in "
              f"{wall:.1f} s; peak memory of the renderer {rss:.0f} MB; load average "
              f"{os.getloadavg()[0]:.1f}")
        for w in args.workers:
            r = track(movie, Path(d) / f"tracks{w}.parquet", w, args.chunk_frames)
            t = r["timing"]
            print(f"--workers {w}: wall {r['wall']:.1f} s ({1e3 * r['wall'] / args.frames:.1f} "
                  f"ms/frame, {args.frames / r['wall']:.1f} frames/s), CPU {r['cpu']:.1f} s, "
                  f"peak RSS {r['maxrss_mb']:.0f} MB, {r['rows'] / args.frames:.0f} "
                  "features/frame;"
                  f" stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in t.items())
                  + f"; load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
