"""Why the demo's delta is low: the radial gain of the located positions.

Renders the first NF frames of the demo's synthetic movie (same seed and profiles as
``granshear demo``), tracks them (``refine`` = fit or none; ``n_iter`` sweeps of the
touching-grain fit), matches every feature to its true grain and regresses the camera's
radial step on the true radial step, per range of wall distance and of the true
nearest-neighbour distance.  A gain below 1 lowers ``dv_perp`` by the same fraction.

    python benchmarks/synthetic_gain.py N_ITER NF [fit|none]

Measured (docs/validation.md Sec. 10 (a)): with the template fitted at trackpy's
positions, fit 0.985-0.993 on 60 frames whatever the sweeps (3, 6, 12) and the neighbour
distance (0.9935-0.9967 on 400); trackpy alone 0.92-0.95.  With the self-consistent
template (positions refined while it is measured, window borders left out): 0.984 /
0.998 / 0.994 in y 1-5 / 5-10 / 10-16 d on 60 frames, 0.996 / 0.996 / 0.998 on 400.
"""
import itertools
import sys

import numpy as np
from scipy.spatial import cKDTree

import granshear.measure.refine as R
from granshear.cli.demo import PAPER
from granshear.measure.synthetic import CouetteCell, render_frames, simulate_grains
from granshear.measure.tracking import track_movie
from granshear.model import two_region

niter, NF = int(sys.argv[1]), int(sys.argv[2])
refine = sys.argv[3] if len(sys.argv) > 3 else "fit"
tr = two_region(PAPER["delta"], PAPER["y_w"], PAPER["height"], PAPER["beta"])
H = PAPER["height"]


def vel(y):
    return 0.5 * tr.velocity(np.clip(y, 0, H))


def perp(y):
    return 0.12 * tr.fluctuation(np.clip(y, 0, H))


def par(y):
    return 1.3 * perp(y)


cell = CouetteCell(shape=(256, 320), center=(160.0, -24.0), inner_radius=80.0,
                   grain_diameter=12.0, gap=H)
rng = np.random.default_rng(2001)
truth, _ = simulate_grains(cell, n_frames=400, velocity=vel, dv_par=par, dv_perp=perp,
                           v_wall=0.5, rng=rng)
frames = np.stack(list(itertools.islice(render_frames(truth, cell, n_frames=400, rng=rng), NF)))
orig = R.refine_positions


def patched(*a, **k):
    k["n_iter"] = niter
    return orig(*a, **k)


R.refine_positions = patched
a = track_movie(frames, 12.0, center=(160.0, -24.0), inner_radius=80.0, progress=False,
                refine=refine).tracks
truth = truth[truth.frame < NF]
tp = np.full(len(a), -1)
tx, ty = np.full(len(a), np.nan), np.full(len(a), np.nan)
for f, idx in a.groupby("frame").indices.items():
    g = truth[truth.frame == f]
    d, i = cKDTree(np.c_[g.x, g.y]).query(np.c_[a.x.values[idx], a.y.values[idx]])
    tp[idx] = np.where(d < 2, g.particle.values[i], -1)
    tx[idx], ty[idx] = g.x.values[i], g.y.values[i]
a = a.assign(tp=tp, tx=tx, ty=ty).sort_values(["particle", "frame"])
n = a.groupby("particle").shift(-1)
ok = ((n.frame == a.frame + 1) & (n.tp == a.tp) & (a.tp >= 0)).to_numpy()
A, N = a[ok], n[ok]
mx, my = 0.5 * (A.x.values + N.x.values) - 160, 0.5 * (A.y.values + N.y.values) + 24
r = np.hypot(mx, my)
cr = ((N.x.values - A.x.values) * mx + (N.y.values - A.y.values) * my) / r
trr = ((N.tx.values - A.tx.values) * mx + (N.ty.values - A.ty.values) * my) / r
yd = (r - 80) / 12
nn = np.full(len(A), np.nan)
for f in np.unique(A.frame):
    g = truth[truth.frame == f]
    m = (A.frame == f).to_numpy()
    d, _ = cKDTree(np.c_[g.x, g.y]).query(np.c_[A.tx.values[m], A.ty.values[m]], k=2)
    nn[m] = d[:, 1] / 12


def gain(m):
    t0, c0 = trr[m] - trr[m].mean(), cr[m] - cr[m].mean()
    return (t0 * c0).sum() / (t0 * t0).sum(), int(m.sum())


for lo, hi in ((1, 5), (5, 10), (10, 16)):
    print(f"refine {refine}, n_iter {niter}, y {lo}-{hi} d: radial gain %.4f (n %d)"
          % gain((yd >= lo) & (yd < hi)))
for lo, hi in ((0, 0.85), (0.85, 1.0), (1.0, 9)):
    print(f"  y >= 5 d, true nearest neighbour {lo}-{hi} d: gain %.4f (n %d)"
          % gain((yd >= 5) & (nn >= lo) & (nn < hi)))
