"""Benchmark: LAMMPS throughput of the dense sheared cell, serial and under MPI.

Runs the default cell (or ``--grains``) through one short equilibration segment
(``--time`` tau, the first part of a run: compaction under the load), then one more
segment from its restart (the dense, sheared state), for each rank count in
``--np``, and prints wall time, CPU time and atom-steps per second of the second
segment (the machine may be shared: the load average is printed too).

Usage::

    python benchmarks/bench_dem.py [--grains 2000] [--time 20] [--np 1,2]
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from granshear.dem import (CellConfig, Segment, build_packing, data_file, find_engine,
                           segment_script)
from granshear.dem.engine import processor_grid


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grains", type=int, default=2000)
    ap.add_argument("--time", type=float, default=20.0, help="tau per segment")
    ap.add_argument("--np", default="1,2", help="comma-separated rank counts")
    args = ap.parse_args()
    cfg = CellConfig(n_grains=args.grains)
    steps = cfg.steps(args.time)
    n_atoms = cfg.n_grains + 2 * cfg.box[2] * cfg.box[3]
    print(f"{cfg.n_grains} grains + walls = {n_atoms} atoms, {steps} steps/segment, "
          f"dt = {cfg.timestep:.4g} tau; load {os.getloadavg()[0]:.2f}")
    for n in (int(v) for v in args.np.split(",")):
        eng = find_engine(nprocs=n)
        grid = None
        if n > 1:
            lx, lz, _, _ = cfg.box
            grid = processor_grid(n, lx, cfg.n_grains * np.pi / 6 / (0.6 * cfg.area) + 2, lz)
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            packing = build_packing(cfg, np.random.default_rng(1))
            (work / "cell.data").write_text(data_file(packing))
            for k, start in ((0, "cell.data"), (1, "seg_0.restart")):
                (work / f"in.{k}").write_text(segment_script(
                    cfg, Segment(k, "equilibrate", steps), start=start, lammps_seed=1,
                    processors=grid))
            eng.run("in.0", cwd=work, log_file="log.0", total_steps=steps)
            c0 = os.times()
            t0 = time.perf_counter()
            eng.run("in.1", cwd=work, log_file="log.1", total_steps=steps)
            wall = time.perf_counter() - t0
            c1 = os.times()
            cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
            loop = re.search(r"Loop time of ([\d.e+-]+)", (work / "log.1").read_text())
            print(f"np={n} grid={grid}: wall {wall:.2f} s, cpu {cpu:.2f} s, LAMMPS loop "
                  f"{float(loop.group(1)):.2f} s, {n_atoms * steps / wall / 1e6:.2f} "
                  f"Matom-step/s (wall)")


if __name__ == "__main__":
    main()
