"""Peak memory of ``granshear profiles`` against the length of the track table.

A frame-sorted track table of the scale benchmark's flow (512 x 512 px field,
12 px grains, inner radius 160 px, ~780 grains per frame; the ground truth of
:func:`granshear.measure.synthetic.simulate_grain_chunks` plus 0.05 px of
noise) is written chunk by chunk as Parquet; then ``granshear profiles`` runs
on it in a fresh interpreter under ``/usr/bin/time -v``, once with the code of
another checkout (``--before-src``, e.g. the main branch: the table read
whole) and once with this checkout's (read in windows of frames).  Prints peak
RSS, CPU and wall time per run and the largest relative difference between
the two profile tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_link_memory import run_timed


def make_table(path: Path, frames: int, chunk: int = 200, seed: int = 14) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from granshear.measure.synthetic import CouetteCell, simulate_grain_chunks

    rng = np.random.default_rng(seed)
    cell = CouetteCell(shape=(512, 512), center=(256.0, -48.0), inner_radius=160.0)
    writer, n = None, 0
    for truth in simulate_grain_chunks(cell, n_frames=frames, chunk_frames=chunk, v_wall=0.5,
                                       rng=rng):
        k = len(truth)
        df = pd.DataFrame({"frame": truth["frame"].to_numpy(np.int64),
                           "particle": truth["particle"].to_numpy(np.int64),
                           "x": truth["x"].to_numpy() + 0.05 * rng.standard_normal(k),
                           "y": truth["y"].to_numpy() + 0.05 * rng.standard_normal(k)})
        df = df.sort_values(["frame", "particle"], ignore_index=True)
        table = pa.Table.from_pandas(df, preserve_index=False)
        if writer is None:
            writer = pq.ParquetWriter(path, table.schema)
        writer.write_table(table)
        n += k
    writer.close()
    return n


def run(src: str, table: Path, out: Path) -> dict:
    cmd = [sys.executable, "-m", "granshear.cli", "profiles", str(table),
           "--center", "256", "-48", "--inner-radius", "160", "--grain-diameter", "12",
           "--y-max", "16", "--force", "-o", str(out)]
    return run_timed(cmd, src)[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[2000, 4000, 8000])
    ap.add_argument("--before-src", default="/work/main/src")
    args = ap.parse_args(argv)
    after_src = str(Path(__file__).resolve().parents[1] / "src")
    for n in args.frames:
        with tempfile.TemporaryDirectory(prefix="granshear-profmem-") as tmp:
            tmp = Path(tmp)
            table = tmp / "tracks.parquet"
            rows = make_table(table, n)
            outs = {}
            for side, src in (("before", args.before_src), ("after", after_src)):
                out = tmp / f"{side}.csv"
                r = run(src, table, out)
                outs[side] = pd.read_csv(out).to_numpy(float)
                r.update(side=side, frames=n, rows=rows)
                print(json.dumps(r), flush=True)
            a, b = outs["after"], outs["before"]
            with np.errstate(invalid="ignore", divide="ignore"):
                d = np.abs(a - b) / np.abs(b)
            d[np.isnan(a) & np.isnan(b)] = 0
            print(json.dumps({"frames": n, "max_rel_diff": float(np.nanmax(d)),
                              "nan_pattern_equal": bool((np.isnan(a) == np.isnan(b)).all())}),
                  flush=True)


if __name__ == "__main__":
    main()
