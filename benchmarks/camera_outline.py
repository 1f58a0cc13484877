"""Can the movie itself say where the grain is, rather than where its light is?

A fixed light puts every spot's brightness centre off the grain's centre (the
highlight, docs/validation.md Sec. 10 (f), (g)).  The grain's *outline* (its limb,
where the brightness falls steeply into the dark gaps) should not move with the light.
This measures, from the movie and its tracks alone, the mean spot around the located
positions on a 0.25 px grid (all features of 10 sample frames), finds along 72 rays
the radius of its steepest fall (or of its darkest point, the gap to the neighbours),
fits a circle to those points (or takes the centroid of the spot's support above the
gap level) and reports that centre relative to the located position: the offset a
user would add to every feature to put it on the disc.  The truth beside a rendered movie (the
median of feature - true centre over matched features) says whether that is right;
it is read for the comparison only.  For an annular movie the decentring of the
first layer's ring about the cell's centre is reported too (``ring_offset``: the
cell's symmetry says the true ring is centred), alone and relative to the truth's own
ring.

    python benchmarks/camera_outline.py MOVIE TRACKS [MOVIE TRACKS ...]

Prints per movie the truth's offset and each outline's, in d, and the outline's
projection on the truth's as a percentage.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.spatial import cKDTree

from granshear.dem.camera import read_camera_geometry
from granshear.measure.reading import open_movie

BIN = 0.25  # px, the mean spot's grid


def mean_spot(movie, tracks, D, n_frames=10, reach=0.8):
    """Mean image around the located positions, on a BIN px grid out to reach*D."""
    frames = np.unique(tracks["frame"])
    pick = frames[np.linspace(0, frames.size - 1, min(n_frames, frames.size)).astype(int)]
    h = int(np.ceil(reach * D / BIN))
    s = np.zeros((2 * h + 1, 2 * h + 1))
    n = np.zeros_like(s)
    r = int(np.ceil(reach * D)) + 1
    with open_movie(movie) as m:
        for f in pick:
            img = np.asarray(m[int(f)], float)
            ny, nx = img.shape
            for x, y in tracks.loc[tracks["frame"] == f, ["x", "y"]].to_numpy():
                i0, j0 = int(round(y)), int(round(x))
                if i0 - r < 0 or j0 - r < 0 or i0 + r >= ny or j0 + r >= nx:
                    continue
                py, px = np.mgrid[i0 - r:i0 + r + 1, j0 - r:j0 + r + 1]
                by = np.rint((py - y) / BIN).astype(int) + h
                bx = np.rint((px - x) / BIN).astype(int) + h
                ok = (by >= 0) & (by <= 2 * h) & (bx >= 0) & (bx <= 2 * h)
                np.add.at(s, (by[ok], bx[ok]), img[py[ok], px[ok]])
                np.add.at(n, (by[ok], bx[ok]), 1.0)
    # a pixel lands in one of (1/BIN)^2 sub-bins: fill the rest by normalized smoothing
    sm, nm = gaussian_filter(s, 1.0 / BIN / 2), gaussian_filter(n, 1.0 / BIN / 2)
    return sm / np.maximum(nm, 1e-12), h


def _circle(p):
    """Algebraic circle fit x^2 + y^2 = 2 a x + 2 b y + c: centre (a, b) and radius."""
    A = np.c_[2 * p[:, 0], 2 * p[:, 1], np.ones(len(p))]
    a, b, c = np.linalg.lstsq(A, (p ** 2).sum(1), rcond=None)[0]
    return np.array([a, b]), float(np.sqrt(c + a * a + b * b))


def outline_centres(spot, h, D, n_rays=72):
    """Centres (px, relative to the located position) of the mean spot's outline, by:

    ``steepest`` the circle through the steepest fall along each ray (0.25-0.75 D);
    ``gap`` the circle through the darkest point along each ray (0.3-0.85 D: the gap
    between the grain and its neighbours); ``support 5/10/25 %`` the centroid of the
    pixels brighter than the gap level by that fraction of the peak's excess.
    """
    out = {}
    for name, (r0, r1, pick) in {"steepest": (0.25, 0.75, lambda q: np.argmin(np.gradient(q))),
                                 "gap": (0.3, 0.85, np.argmin)}.items():
        r = np.arange(r0 * D, r1 * D, 0.05)
        pts = []
        for t in np.linspace(0, 2 * np.pi, n_rays, endpoint=False):
            q = map_coordinates(spot, [h + r / BIN * np.sin(t), h + r / BIN * np.cos(t)],
                                order=3)
            k = int(pick(q))
            pts.append((r[k] * np.cos(t), r[k] * np.sin(t)))
        out[name] = _circle(np.asarray(pts))[0]
    yy, xx = (np.mgrid[:spot.shape[0], :spot.shape[1]] - h) * BIN
    rr = np.hypot(xx, yy)
    base, peak = np.median(spot[(rr > 0.45 * D) & (rr < 0.6 * D)]), spot[h, h]
    for f in (0.05, 0.10, 0.25):
        m = (spot > base + f * (peak - base)) & (rr < 0.7 * D)
        out[f"support {100 * f:.0f} %"] = np.array([xx[m].mean(), yy[m].mean()])
    return out


def ring_offset(table, g, hi=1.4):
    """Decentring (d) of the first layer's ring about the cell's centre (annular only).

    The distances ``r`` from the centre of the positions within ``hi`` d of the inner
    wall, fitted as ``r0 + sx cos(theta) + sy sin(theta)``: a common shift ``s`` of all
    positions gives ``(sx, sy) = s``; a packing centred on the axis gives zero.
    Returns (sx, sy), their standard errors, and the number of positions used.
    """
    c = np.asarray(g["center_px"], float)
    R, D = float(g["inner_radius_px"]), float(g["px_per_d"])
    dx, dy = table["x"].to_numpy() - c[0], table["y"].to_numpy() - c[1]
    r, th = np.hypot(dx, dy), np.arctan2(dy, dx)
    m = (r > R) & (r < R + hi * D)
    A = np.c_[np.ones(m.sum()), np.cos(th[m]), np.sin(th[m])]
    coef = np.linalg.lstsq(A, r[m], rcond=None)[0]
    cov = np.linalg.inv(A.T @ A) * np.var(r[m] - A @ coef)
    return coef[1:] / D, np.sqrt(np.diag(cov))[1:] / D, int(m.sum())


def truth_offset(tracks, truth, D):
    """Median feature - true centre (px) over features within 0.3 D of a true grain."""
    d0 = []
    for f, idx in list(tracks.groupby("frame").indices.items())[:20]:
        t = truth[truth["frame"] == f]
        if t.empty:
            continue
        q = tracks[["x", "y"]].to_numpy()[idx]
        d, i = cKDTree(t[["x", "y"]].to_numpy()).query(q)
        ok = d < 0.3 * D
        d0.append(q[ok] - t[["x", "y"]].to_numpy()[i[ok]])
    return np.median(np.concatenate(d0), axis=0)


def main(*args):
    for movie, tracks in zip(args[::2], args[1::2]):
        g = read_camera_geometry(movie)
        D = float(g["px_per_d"])
        tr = pd.read_parquet(tracks) if tracks.endswith(".parquet") else pd.read_csv(tracks)
        t0 = time.process_time()
        spot, h = mean_spot(movie, tr, D, reach=1.0)
        cs = outline_centres(spot, h, D)
        cpu = time.process_time() - t0
        p = Path(movie).with_name(Path(movie).stem + ".truth.csv")
        truth = pd.read_csv(p if p.exists() else p.with_name(p.name + ".gz"))
        s = truth_offset(tr, truth, D)
        t = -s / D
        print(f"{movie}: {D:g} px/d, {cpu:.1f} s CPU; truth: true centre - feature = "
              f"({t[0]:+.4f}, {t[1]:+.4f}) d", flush=True)
        for name, c in cs.items():
            c = c / D
            print(f"  {name:>14}: ({c[0]:+.4f}, {c[1]:+.4f}) d, "
                  f"{100 * np.dot(c, t) / np.dot(t, t):+.0f} % of the truth's offset", flush=True)
        if g.get("geometry") == "annular":
            (sc, _ec, n), (st, et, _) = ring_offset(tr, g), ring_offset(truth, g)
            for name, c in (("ring, camera", -sc), ("ring, - truth's", st - sc)):
                print(f"  {name:>14}: ({c[0]:+.4f}, {c[1]:+.4f}) d, "
                      f"{100 * np.dot(c, t) / np.dot(t, t):+.0f} % of the truth's offset "
                      f"(the truth's own ring: ({st[0]:+.4f}, {st[1]:+.4f}) +- {et[0]:.4f} d; "
                      f"{n} positions)", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
