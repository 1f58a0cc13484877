"""`granshear track` stage by stage, against plain trackpy at its fastest, and in parallel.

Stage times (one process, wall and CPU, best of ``--repeat``, interleaved with
the plain-trackpy run so that machine load affects both alike) on the demo's
movie (400 frames of 256 x 320 px, the two-region profile of ``granshear
demo``, written as a TIFF and read back frame by frame):

* start-up: ``python -m granshear.cli --help`` in a fresh interpreter;
* read: every frame from the TIFF;
* parameters: the locate parameters from 3 sample frames (includes numba's
  one-off compilation of trackpy's refinement in this process);
* locate: every frame, trackpy's numba engine, in chunks;
* link: flow estimate + flow-predicted links (our linker);
* write: CSV and Parquet.

Plain trackpy at its fastest: ``trackpy.locate(..., engine="numba")`` per
frame + ``trackpy.link`` (numba subnet linker; adaptive search from 0.2 of the range,
as granshear used it), with the same locate
parameters and the same search range as our co-moving search (half a grain
spacing), and with 0.8 d (what plain linking needs at these speeds).

``--parallel``: the whole ``granshear track`` command on 1 and 2 local worker
processes and on a dask ``LocalCluster`` of 1 and 2 single-threaded worker
processes (wall time; the tracks are checked equal).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def demo_movie(path: Path, frames: int) -> Path:
    from granshear.cli.demo import PAPER
    from granshear.measure.synthetic import CouetteCell, render_frames, simulate_grains, write_tiff
    from granshear.model import two_region

    tr = two_region(PAPER["delta"], PAPER["y_w"], PAPER["height"], PAPER["beta"])
    H = PAPER["height"]
    cell = CouetteCell(shape=(256, 320), center=(160.0, -24.0), inner_radius=80.0,
                       grain_diameter=12.0, gap=H)
    rng = np.random.default_rng(2001)

    def perp(y):
        return 0.12 * tr.fluctuation(np.clip(y, 0, H))

    truth, _ = simulate_grains(cell, n_frames=frames,
                               velocity=lambda y: 0.5 * tr.velocity(np.clip(y, 0, H)),
                               dv_par=lambda y: 1.3 * perp(y), dv_perp=perp, v_wall=0.5,
                               rng=rng)
    return write_tiff(path, render_frames(truth, cell, n_frames=frames, rng=rng), force=True)


def plain_trackpy(movie, kw, search_range):
    import trackpy

    from granshear.measure.locate import _quiet_trackpy

    kw = dict(kw, engine="numba")
    with warnings.catch_warnings(), _quiet_trackpy():
        warnings.simplefilter("ignore")
        parts = []
        for t in range(len(movie)):
            f = trackpy.locate(movie[t], **kw)
            f["frame"] = t
            parts.append(f)
        import pandas as pd

        f = pd.concat(parts, ignore_index=True)
        t_loc = time.process_time()
        tr = trackpy.link(f, search_range, pos_columns=["x", "y"], memory=0,
                          adaptive_stop=0.2 * search_range, adaptive_step=0.9)
        return tr, time.process_time() - t_loc


def stages(movie_path: Path, repeat: int) -> dict:
    from granshear.measure.chunked import locate_chunked
    from granshear.measure.locate import default_locate_parameters
    from granshear.measure.reading import open_movie
    from granshear.measure.tracking import link_flow, write_tracks

    rows: dict[str, list] = {}

    def keep(name, wall, cpu):
        rows.setdefault(name, []).append((wall, cpu))

    import pandas as pd
    import trackpy

    warnings.simplefilter("ignore")
    movie = open_movie(movie_path)
    # numba compiles trackpy's refinement (and its subnet linker) once per
    # process: timed here, then every run below is warm
    _, w, c = _timed(lambda: trackpy.locate(movie[0], 9, engine="numba"))
    keep("numba compilation of trackpy's refinement (once per process)", w, c)
    toy = pd.DataFrame({"frame": [0, 0, 1, 1], "x": [0.0, 1.0, 0.1, 1.1], "y": [0.0] * 4})
    from granshear.measure.locate import _quiet_trackpy

    with _quiet_trackpy():
        _, w, c = _timed(lambda: trackpy.link(toy, 2.0, memory=0))
    keep("numba compilation of trackpy's subnet linker (plain trackpy only)", w, c)
    movie.close()
    for _ in range(repeat):
        _, w, c = _timed(lambda: subprocess.run(
            [sys.executable, "-m", "granshear.cli", "track", "--help"], check=True,
            stdout=subprocess.DEVNULL))
        keep("start-up (fresh interpreter, `track --help`)", w, float("nan"))
        movie = open_movie(movie_path)
        n = len(movie)
        _, w, c = _timed(lambda: [movie[t] for t in range(n)] and None)
        keep("read frames", w, c)
        sample = [movie[i] for i in (0, n // 2, n - 1)]
        lp, w, c = _timed(lambda: default_locate_parameters(sample, 12.0))
        keep("locate parameters (3 frames)", w, c)
        (feat, _), w, c = _timed(lambda: locate_chunked(movie, lp, progress=False))
        keep("locate (numba engine)", w, c)
        lr, w, c = _timed(lambda: link_flow(feat, grain_diameter=12.0))
        keep(f"flow estimate + link ({lr.diagnostics['n_links']} pass)", w, c)
        with tempfile.TemporaryDirectory() as d:
            _, w, c = _timed(lambda: write_tracks(lr.tracks, Path(d) / "t.csv"))
            keep("write CSV", w, c)
            _, w, c = _timed(lambda: write_tracks(lr.tracks, Path(d) / "t.parquet"))
            keep("write Parquet", w, c)
        sr = lr.diagnostics["search_range_px"]
        kw = lp.trackpy_kwargs()
        for label, r in ((f"{sr:.2f} px (ours)", sr), ("0.8 d = 9.6 px", 9.6)):
            (_, link_cpu), w, c = _timed(lambda: plain_trackpy(movie, kw, r))
            keep(f"plain trackpy numba locate + link, search {label}", w, c)
            keep(f"  of which trackpy.link, search {label}", float("nan"), link_cpu)
        movie.close()
    out = {k: (min(v[0] for v in vals), min(v[1] for v in vals)) for k, vals in rows.items()}
    out["_n_frames"] = n
    out["_features"] = len(feat)
    return out


def track_cmd(movie: Path, out: Path, extra: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "granshear.cli", "track", str(movie), "-o", str(out),
                    "--diameter", "12", "--no-progress", "--force", *extra], check=True)
    return time.perf_counter() - t0


def parallel(movie: Path, repeat: int) -> dict:
    import pandas as pd
    from dask.distributed import LocalCluster

    res: dict[str, list] = {}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        clusters = {k: LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                                    dashboard_address=None) for k in (1, 2)}
        try:
            for _ in range(repeat):
                for k in (1, 2):
                    res.setdefault(f"--workers {k}", []).append(
                        track_cmd(movie, d / f"w{k}.parquet", ["--workers", str(k)]))
                for k, cl in clusters.items():
                    res.setdefault(f"LocalCluster {k} worker(s)", []).append(
                        track_cmd(movie, d / f"c{k}.parquet",
                                  ["--scheduler", cl.scheduler_address]))
        finally:
            for cl in clusters.values():
                cl.close()
        ref = pd.read_parquet(d / "w1.parquet")
        for f in ("w2", "c1", "c2"):
            pd.testing.assert_frame_equal(ref, pd.read_parquet(d / f"{f}.parquet"))
    return {k: min(v) for k, v in res.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--parallel", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        movie = demo_movie(Path(d) / "demo.tif", args.frames)
        print("command:",
              "python " + " ".join([os.path.relpath(__file__)] + (argv or sys.argv[1:])))
        print(f"{platform.processor() or '?'}, {os.cpu_count()} CPUs, load average "
              f"{os.getloadavg()[0]:.1f} at start")
        s = stages(movie, args.repeat)
        n = s.pop("_n_frames")
        nf = s.pop("_features")
        print(f"movie: {n} frames 256x320 px, {nf / n:.0f} features per frame")
        print("| stage | wall s | CPU s | CPU ms/frame |")
        print("|---|---|---|---|")
        for k, (w, c) in s.items():
            print(f"| {k} | {w:.2f} | {c:.2f} | {1e3 * c / n:.2f} |")
        ours = sum(s[k][1] for k in s if k.startswith(("locate ", "flow")))
        for k in s:
            if k.startswith("plain"):
                print(f"ours (parameters + locate + flow link) / {k}: CPU "
                      f"{ours / s[k][1]:.2f}")
        if args.parallel:
            p = parallel(movie, args.repeat)
            print(f"load average {os.getloadavg()[0]:.1f} after the parallel runs")
            print("| whole `granshear track` | wall s | speed-up |")
            print("|---|---|---|")
            for k, w in p.items():
                base = p["--workers 1"] if k.startswith("--") else p["LocalCluster 1 worker(s)"]
                print(f"| {k} | {w:.2f} | {base / w:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
