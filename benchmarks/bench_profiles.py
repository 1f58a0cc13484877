"""Benchmark: profiles from tracks, steps per second (issue 3).

Generates a synthetic track table of ~20M steps directly with numpy (grains
on circles at an exponentially decaying speed, Gaussian velocity noise and
localization noise), then times

* ``compute_profiles`` on particle-sorted input (trackpy output after
  ``sort_values(["particle", "frame"])``),
* ``compute_profiles`` on frame-sorted input (trackpy's natural order),
* a straightforward pandas baseline: ``groupby("particle").diff()`` for the
  steps, polar projection, then ``groupby(bin)`` mean/var (no corrections,
  no bootstrap).

Usage::

    python benchmarks/bench_profiles.py [--particles 4000] [--frames 5001] [--repeat 3]
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from granshear.measure.profiles import compute_profiles

CENTER = (-4000.0, 300.0)
R = 3400.0
D = 10.0


def make_tracks(n_particles: int, n_frames: int, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    y = rng.uniform(0.5, 20.0, n_particles)
    # radial rattling: an AR(1) walk tied to each grain's row
    jitter = lfilter([0.04 * D], [1.0, -0.98], rng.standard_normal((n_frames, n_particles)),
                     axis=0)
    rad = R + y * D + jitter
    dphi = (0.5 * np.exp(-y / 3.0) * D / (R + y * D)
            + 0.05 * D / R * rng.standard_normal((n_frames, n_particles)))
    phi = rng.uniform(-0.2, 0.2, n_particles) + np.cumsum(dphi, axis=0)
    x = CENTER[0] + rad * np.cos(phi) + rng.normal(0, 0.2, phi.shape)
    yy = CENTER[1] + rad * np.sin(phi) + rng.normal(0, 0.2, phi.shape)
    # particle-major order
    return pd.DataFrame({
        "frame": np.tile(np.arange(n_frames), n_particles),
        "particle": np.repeat(np.arange(n_particles), n_frames),
        "x": x.T.ravel(), "y": yy.T.ravel(),
    })


def baseline_pandas(tracks: pd.DataFrame, bin_width: float = 1.0) -> pd.DataFrame:
    t = tracks.sort_values(["particle", "frame"])
    g = t.groupby("particle")
    d = g[["x", "y", "frame"]].diff()
    ok = d["frame"] == 1
    x1, y1 = t["x"][ok], t["y"][ok]
    dx, dy = d["x"][ok], d["y"][ok]
    mx = x1 - dx / 2 - CENTER[0]
    my = y1 - dy / 2 - CENTER[1]
    r = np.hypot(mx, my)
    steps = pd.DataFrame({
        "bin": np.floor((r - R) / D / bin_width).astype(int),
        "v_par": (mx * dy - my * dx) / r / D,
        "v_perp": (mx * dx + my * dy) / r / D,
    })
    return steps.groupby("bin").agg(v=("v_par", "mean"), var_par=("v_par", "var"),
                                    var_perp=("v_perp", "var"), n=("v_par", "size"))


def timeit(fn, repeat):
    """Best wall time and best CPU time (this process) over ``repeat`` runs."""
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=4000)
    ap.add_argument("--frames", type=int, default=5001)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    logging.getLogger("granshear").setLevel(logging.ERROR)  # the warnings are expected here
    print(f"load average before: {os.getloadavg()[0]:.2f} (2 shared CPUs: >1 means contention)")
    tracks = make_tracks(args.particles, args.frames)
    n_steps = args.particles * (args.frames - 1)
    print(f"track table: {len(tracks):,} rows, {n_steps:,} steps")

    def ours(t):
        return compute_profiles(t, center=CENTER, inner_radius=R, grain_diameter=D,
                                y_max=20.0, rng=0)

    def report(label, wall, cpu):
        print(f"{label:<34} wall {wall:6.3f} s {n_steps / wall / 1e6:5.1f} M steps/s | "
              f"cpu {cpu:6.3f} s {n_steps / cpu / 1e6:5.1f} M steps/s")

    t_sorted, c_sorted, res = timeit(lambda: ours(tracks), args.repeat)
    report("compute_profiles, particle-sorted:", t_sorted, c_sorted)
    print(f"  (bootstrap block {res.metadata['bootstrap']['block_length_frames']} frames, "
          f"{res.metadata['bootstrap']['n_boot']} replicates)")
    by_frame = tracks.sort_values(["frame", "particle"], kind="stable", ignore_index=True)
    t_frame, c_frame, _ = timeit(lambda: ours(by_frame), args.repeat)
    report("compute_profiles, frame-sorted:", t_frame, c_frame)
    t_base, c_base, _ = timeit(lambda: baseline_pandas(tracks), 1)
    report("pandas groupby baseline:", t_base, c_base)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(f"speed-up over baseline (wall): {t_base / t_sorted:.1f}x (particle-sorted), "
          f"{t_base / t_frame:.1f}x (frame-sorted); (cpu): {c_base / c_sorted:.1f}x, "
          f"{c_base / c_frame:.1f}x")


if __name__ == "__main__":
    main()
