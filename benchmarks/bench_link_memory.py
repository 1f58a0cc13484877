"""Peak memory of the link stage of ``granshear track`` against the movie length.

The chunk files of a checkpointed run are made without rendering or locating:
the ground truth of the scale benchmark's movie (512 x 512 px, 12 px grains,
inner radius 160 px, ~780 grains per frame; :func:`granshear.measure.synthetic.
simulate_grain_chunks`) plus 0.05 px of position noise, with trackpy's nine
columns, in chunks of 100 frames, as :func:`granshear.measure.chunked.
locate_chunked` writes them.  Then, in a fresh interpreter under
``/usr/bin/time -v``, what ``granshear track`` does after locating:

* ``before``: the code of another checkout (``--before-src``, e.g. the main
  branch's ``src``): the lean table read back from the chunk files, the
  whole-table ``link_flow``, ``write_tracks_chunked``;
* ``after``: this checkout's streamed link over the chunk files
  (:func:`granshear.measure.tracking._link_chunk_files`) and the chunk-by-chunk
  write.

Prints peak RSS, CPU and wall time per run and checks that the two track
tables are equal (``pyarrow.Table.equals``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

_BEFORE = r"""
import sys, time, numpy as np, pandas as pd
from granshear.measure.tracking import link_flow, write_tracks_chunked, LINK_COLUMNS
files = [tuple(f) for f in __import__("json").load(open(sys.argv[1]))]
t0 = time.perf_counter()
cols = [*LINK_COLUMNS, "frame"]
parts = [pd.read_parquet(p, columns=cols)[cols]
         .assign(_row=lambda d: np.arange(len(d), dtype=np.int32))
         for _, _, p in files]
f = pd.concat(parts, ignore_index=True); del parts
f = f.sort_values(["frame", "y", "x"], ignore_index=True)
lr = link_flow(f, grain_diameter=12.0)
t = lr.tracks.sort_values(["frame", "particle"], ignore_index=True)
t1 = time.perf_counter()
write_tracks_chunked(t, files, sys.argv[2])
print("TIMES", t1 - t0, time.perf_counter() - t1)
"""

_AFTER = r"""
import sys, time
from pathlib import Path
from granshear.measure.tracking import _link_chunk_files, write_tracks_chunked
files = [tuple(f) for f in __import__("json").load(open(sys.argv[1]))]
t0 = time.perf_counter()
info = {"files": files}
res = _link_chunk_files(info, None, 12.0, None, None, None, 3, False, (8.0, 4.0),
                        Path(sys.argv[3]))
t1 = time.perf_counter()
write_tracks_chunked(None, res.diagnostics["chunks"]["files"], sys.argv[2])
print("TIMES", t1 - t0, time.perf_counter() - t1)
"""


def make_chunks(folder: Path, frames: int, chunk: int = 100, seed: int = 14) -> list:
    """Chunk files of located-like features (ground truth + noise), 9 trackpy columns."""
    from granshear.measure.synthetic import CouetteCell, simulate_grain_chunks

    rng = np.random.default_rng(seed)
    cell = CouetteCell(shape=(512, 512), center=(256.0, -48.0), inner_radius=160.0)
    files = []
    for truth in simulate_grain_chunks(cell, n_frames=frames, chunk_frames=chunk, v_wall=0.5,
                                       rng=rng):
        n = len(truth)
        a, b = int(truth["frame"].min()), int(truth["frame"].max()) + 1
        df = pd.DataFrame({
            "x": truth["x"].to_numpy() + 0.05 * rng.standard_normal(n),
            "y": truth["y"].to_numpy() + 0.05 * rng.standard_normal(n),
            "mass": 900 * truth["brightness"].to_numpy() * (1 + 0.02 * rng.standard_normal(n)),
            "size": 2.9 + 0.02 * rng.standard_normal(n), "ecc": rng.uniform(0, 0.1, n),
            "signal": rng.uniform(20, 40, n), "raw_mass": rng.uniform(4e3, 6e3, n),
            "ep": rng.uniform(0.01, 0.03, n), "frame": truth["frame"].to_numpy(np.int64)})
        path = folder / f"chunk-{a:09d}-{b:09d}.parquet"
        df.to_parquet(path, index=False)
        files.append((a, b, str(path)))
    return files


def time_v_stats(stderr: str) -> dict:
    """Peak RSS (MB) and CPU seconds (user + system) from ``/usr/bin/time -v``'s report."""
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", stderr).group(1))
    user = float(re.search(r"User time \(seconds\): ([\d.]+)", stderr).group(1))
    sysr = float(re.search(r"System time \(seconds\): ([\d.]+)", stderr).group(1))
    return {"maxrss_mb": rss / 1024, "cpu_s": user + sysr}


def run_timed(argv: list[str], src: str):
    """``argv`` in a fresh process under ``/usr/bin/time -v`` with ``src`` on PYTHONPATH:
    the finished process and its peak RSS, CPU and wall time (exits with its stderr if it
    failed).  Also bench_profiles_memory.py's."""
    env = dict(os.environ, PYTHONPATH=src)
    t0 = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True,
                       env=env, check=False)
    wall = time.perf_counter() - t0
    if p.returncode:
        sys.exit(p.stderr[-3000:])
    return p, {**time_v_stats(p.stderr), "wall_s": wall}


def run(code: str, src: str, args: list[str]) -> dict:
    p, stats = run_timed([sys.executable, "-c", code, *args], src)
    link, write = map(float, re.search(r"TIMES (\S+) (\S+)", p.stdout).groups())
    return {**stats, "link_s": link, "write_s": write}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[2000, 4000, 8000])
    ap.add_argument("--before-src", default="/work/main/src",
                    help="src folder of the code to compare against (default the main checkout)")
    ap.add_argument("--only", choices=("before", "after"), help="run one side only")
    args = ap.parse_args(argv)
    after_src = str(Path(__file__).resolve().parents[1] / "src")
    rows = []
    for n in args.frames:
        with tempfile.TemporaryDirectory(prefix="granshear-linkmem-") as tmp:
            tmp = Path(tmp)
            (tmp / "ck").mkdir()
            files = make_chunks(tmp / "ck", n)
            flist = tmp / "files.json"
            flist.write_text(json.dumps(files))
            n_feat = sum(pd.read_parquet(p, columns=["frame"]).shape[0] for _, _, p in files)
            out = {}
            for side, code, src in (("before", _BEFORE, args.before_src),
                                    ("after", _AFTER, after_src)):
                if args.only not in (None, side):
                    continue
                dst = tmp / f"{side}.parquet"
                r = run(code, src, [str(flist), str(dst), str(tmp / "ck")])
                out[side] = dst
                r.update(side=side, frames=n, features=n_feat)
                rows.append(r)
                print(json.dumps(r), flush=True)
            if len(out) == 2:
                import pyarrow.parquet as pq

                same = pq.read_table(out["before"]).equals(pq.read_table(out["after"]))
                print(json.dumps({"frames": n, "tables_equal": bool(same)}), flush=True)
    return rows


if __name__ == "__main__":
    main()
