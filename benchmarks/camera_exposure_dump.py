"""F3's shutter without its optics: the true grains' positions as its rows film them.

    python benchmarks/camera_exposure_dump.py [--out /tmp/exposure23/F3dump]

For every row of F3's truth table (``/work/runs22/foreign/F3/movie.truth.csv``: frame
``f`` is dump frame ``3000 + 2 f`` of ``/work/runs20/long4000``, image row ``y``), the
same grain's position from the dump, on its real trajectory (cubic Hermite through the
dumped positions and velocities, as ``benchmarks/foreign_camera.py`` does), at the
time F3's rolling shutter gives that row (``t_row = ((y + 0.5)/H - 0.5) T_frame``, read
over the whole frame interval), in four ways (px, the truth's projection):

* ``rolling``: the instantaneous position at ``t_row`` (the shutter's time shift alone);
* ``box``: averaged over the row's exposure, half a frame centred on ``t_row`` (32
  midpoint samples of the Hermite path): an ideal camera with F3's shutter;
* ``discrete``: F3's own average, its five sub-frames (positions at -1.5, -0.75, 0,
  0.75, 1.5 dump intervals) weighted by the overlap of the row's window with their
  linear-interpolation hats, exactly the weights its renderer gives the sub-frame
  images (for blended spots the located centre is the weighted mean position);
* ``nominal``: the instantaneous position at the frame's time (checks the mapping: it
  must be the truth table's ``x``, ``y``).

Writes ``OUT/{rolling,box,discrete,nominal}.parquet`` (trackpy schema).  Reads ~1000
dump frames (about a minute).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from foreign_camera import dump_frames, read_run

TRUTH = Path("/work/runs22/foreign/F3/movie.truth.csv")
RUN = "/work/runs20/long4000"
START, STRIDE, H, K, X0, Y1 = 3000, 2, 300, 10.0, -15.0, 15.0
READOUT, EXPOSURE = 1.0, 0.5          # of the frame interval
TAUS = np.array([-1.5, -0.75, 0.0, 0.75, 1.5])   # F3's sub-frames, dump intervals


def hermite(buf, t, ids, dts):
    """x, y (LAMMPS d) of atoms ``ids`` at dump time ``t`` (array per atom)."""
    base = np.floor(t).astype(np.int64)
    s = t - base
    out = np.empty((t.size, 2))
    for b in np.unique(base):
        m = base == b
        a0, a1 = buf[b][ids[m]], buf[b + 1][ids[m]]
        p0, p1 = a0[:, 3:5], a1[:, 3:5]
        v0, v1 = a0[:, 6:8] * dts, a1[:, 6:8] * dts
        ss = s[m][:, None]
        out[m] = ((2 * ss**3 - 3 * ss**2 + 1) * p0 + (ss**3 - 2 * ss**2 + ss) * v0
                  + (-2 * ss**3 + 3 * ss**2) * p1 + (ss**3 - ss**2) * v1)
    return out


def weights(row_t):
    """F3's weights of its sub-frames for rows at ``row_t`` (dump intervals), as in
    ``foreign_camera.py`` (the window's overlap with each sub-frame's hat)."""
    dtau = TAUS[1] - TAUS[0]
    e_half = 0.5 * EXPOSURE * STRIDE
    fine = np.linspace(-1, 1, 201)
    tt = row_t[:, None] + e_half * fine[None, :]
    hat = np.clip(1 - np.abs(tt[:, :, None] - TAUS[None, None, :]) / dtau, 0, None)
    w = hat.mean(axis=1)
    return w / w.sum(axis=1, keepdims=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="/tmp/exposure23/F3dump")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    run = read_run(RUN)
    dts = run["dt"] * run["dump_every"]
    truth = pd.read_csv(TRUTH)
    n_frames = int(truth["frame"].max()) + 1
    need = range(START - 2, START + STRIDE * (n_frames - 1) + 3)
    by_frame = dict(tuple(truth.groupby("frame")))
    buf = {}
    res = {k: [] for k in ("rolling", "box", "discrete", "nominal")}
    f = 0
    n_mid = 32
    mids = (np.arange(n_mid) + 0.5) / n_mid - 0.5          # of the exposure
    for kidx, _, _, arr in dump_frames(run["dump"], need):
        ids = arr[:, 0].astype(np.int64)
        full = np.zeros((int(ids.max()) + 1, arr.shape[1]))
        full[ids] = arr
        buf[kidx] = full
        ck = START + STRIDE * f
        if kidx < ck + 2:
            continue
        t = by_frame[f]
        pid = t["particle"].to_numpy().astype(np.int64)
        row_t = ((t["y"].to_numpy() + 0.5) / H - 0.5) * READOUT * STRIDE
        pos = {"nominal": hermite(buf, np.full(pid.size, float(ck)), pid, dts),
               "rolling": hermite(buf, ck + row_t, pid, dts)}
        acc = np.zeros((pid.size, 2))
        for u in mids:
            acc += hermite(buf, ck + row_t + u * EXPOSURE * STRIDE, pid, dts)
        pos["box"] = acc / n_mid
        w = weights(row_t)
        acc = np.zeros((pid.size, 2))
        for m, tau in enumerate(TAUS):
            acc += w[:, m:m + 1] * hermite(buf, np.full(pid.size, ck + tau), pid, dts)
        pos["discrete"] = acc
        for k, p in pos.items():
            res[k].append(pd.DataFrame({"frame": f, "particle": pid,
                                        "x": (p[:, 0] - X0) * K - 0.5,
                                        "y": (Y1 - p[:, 1]) * K - 0.5}))
        for old in [q for q in buf if q < ck + STRIDE - 2]:
            del buf[old]
        f += 1
        if f >= n_frames:
            break
    for k, parts in res.items():
        pd.concat(parts, ignore_index=True).to_parquet(out / f"{k}.parquet", index=False)
    nom = pd.concat(res["nominal"], ignore_index=True)
    dev = np.hypot(nom["x"].to_numpy() - truth["x"].to_numpy()[:len(nom)],
                   nom["y"].to_numpy() - truth["y"].to_numpy()[:len(nom)])
    print(f"{f} frames; nominal vs truth table: max {dev.max():.2g} px, median "
          f"{np.median(dev):.2g} px")
    return 0 if math.isfinite(dev.max()) else 1


if __name__ == "__main__":
    sys.exit(main())
