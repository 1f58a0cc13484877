"""Cameras granshear did not write: film an annular DEM run with optics designed from
the paper's experiment, not from ``granshear.dem.render`` (issue 10, item 2).

    python benchmarks/foreign_camera.py CAMERA RUN_DIR OUT.tif [--start K] [--frames N]
        [--stride S] [--seed SEED] [--stills]

CAMERA is F1, F2 or F3 (below).  RUN_DIR is a ``granshear dem run`` annular folder
(``lammps/dump_3.txt``, ``lammps/state.json``, ``lammps/cell.data``).  Writes OUT.tif
(one page per frame, streamed), OUT.truth.csv (the truth) and OUT.camera.json (the
geometry); ``--stills`` instead writes OUT.tif and OUT_turned.tif, the two stills of
``granshear calibrate light-offset`` (each frame a packing that does not move, under the
lamp and under the lamp turned by 180 degrees about the camera's axis).

Written without reading granshear's renderer (``dem/render.py``, ``dem/walls.py``,
``measure/synthetic.py``, ``benchmarks/camera_*.py``): only the run's files are read,
here, with a streaming reader of the LAMMPS text dump.

Scene (all cameras)
-------------------
* World: d = 1 (the dump's length unit), cell axis z, centre (0, 0).  The camera looks
  down -z (orthographic: a long lens), image column = (X - X0) k - 1/2, row =
  (Y1 - Y) k - 1/2 (pixel centres at integers, trackpy's convention), ``k`` px per d.
* The axis is periodic in the run; the camera's "free surface" is a cut at ``z_cut``
  (a fraction of lz, different per camera): a grain's depth is
  ``h = (z_cut - z) mod lz``; grains with ``h < depth_max`` are drawn as spheres of
  their own dumped radius (polydisperse), those above the cut (their periodic image
  behind the cut) are not.  Deeper grains show through the gaps and are hidden by
  nearer ones (a z-buffer on ``ss x ss`` sub-pixels per pixel).
* Walls: the 228 glued grains of the inner cylinder (``cell.data`` type 2, rotated
  with the cylinder: angle ``2 pi step dt / period`` of ``fix move rotate``, LAMMPS'
  step counter being continuous over the restarts; checked: with this phase the
  wall and flowing grains overlap by at most 0.01 d, as in contact, against 0.4 d
  half a radian off) and the 528 of the outer one (type 3, fixed) are drawn as the
  same beads; below them the cylinders' tops are matte black surfaces.
* Light is occluded: each grain's highlight (or each source's lit point) is tested
  for rays towards the source against the other spheres (per grain, several rays
  across an extended source, so partial shadows are fractional).

The truth (my layer definition)
-------------------------------
Per frame, a flowing grain is in the top layer when its centre depth ``h < 1.2 d``
*and* the pixel under its projected centre shows that grain (its centre is not hidden
by a nearer grain).  Columns ``frame, particle, x, y`` (px, the grain's centre
projected, at the frame's nominal time), ``vx, vy`` (px per frame, instantaneous,
from the dump), ``h_d``, ``r_d``.  The sidecar OUT.camera.json carries
``camera_geometry`` in the keys of :func:`granshear.dem.camera.compare_camera`:
centre px, ``inner_radius_px`` (mean radius of the inner wall's grain centres), px
per d, ``gap_d``, frame interval (tau), ``fps_for_speeds`` (the factor from d/frame
to the run's speed unit ``c = (P/(m rho0))^1/2``: ``1 / (interval_tau * c_lj)``,
``c_lj = rho0d3^-1/2``, ``rho0d3 = (1 + e) pi/3 (6 phi_c/pi)^2`` from state.json).

Cameras (parameters as in ``CAMERAS``)
-------------------------------------
F1, the paper's camera.  Black glass beads (opaque, no diffuse reflection; Fresnel
reflectance, Schlick with F0 = 0.04) seen only by reflections: the *specular image of
an extended lamp* (a diffuser of angular radius 8 deg, soft edge 20 %, 30 deg from the
axis at 40 d from the window centre, azimuth 200 deg) is a small cap offset from the
centre towards the lamp (at r sin(15 deg) ~ 0.13 d); the lamp is at a finite
distance, so its direction, the cap's position and its brightness (a spotlight beam,
Gaussian of 10 deg about its aim) change across the field; a dim room (0.3 % of the
lamp's radiance, seen where the reflected ray points upwards) adds Fresnel rims.
Slightly out of focus: a uniform-disc (pillbox, bokeh) PSF of radius 0.22 d on the
sub-pixel image.  18 px per d; a window of the annulus, as the paper's camera (X 4.8
to 15.2 d, Y -6.5 to 6.5 d: the whole gap on one side, the centre outside the frame).
Stray light: a smooth background of 4 % with a gradient.  CCD: full well 12000 e- at
255 DN, offset 6 DN, read noise 10 e-, shot noise, exposure set on the first frame so
that its 99.5th percentile is 250 DN (the brightest highlights clip), 8 bit.  Cut at
0.5 lz, grains drawn to 2.2 d deep.

F2, white glossy beads under a ring light.  Diffuse (Lambert, albedo 0.85) under 12
LEDs on a ring 55 deg from the axis (brightnesses 1 +- 8 %, fixed), each shadowed by
the other grains (one ray per grain and LED, from the grain's point facing it: an LED
lights a grain wholly or not at all, a coarse shadow whose cost to the locator
docs/validation.md Sec. 10 (l) measures), plus the ring's specular image through a thin
diffuser (a continuous
ring in reflected-ray polar angle, Gaussian width 5 deg, 10 % brighter on one side):
a ring-shaped highlight at r sin(27.5 deg); 10 % ambient from above for grains whose
top is exposed (exp(-h / 0.6 d)).  In focus (only the pixel's area, 2 x 2
sub-pixels: sharp, aliased edges).  Lens vignetting cos^4(atan(rho / 35 d)) from the
optical axis at the image centre.  11 px per d, the whole annulus (30 x 30 d).
Sensor: full well 10000 e-, read noise 8 e-, shot noise, exposure set as F1's (99.5th
percentile at 90 % of full scale), then a gamma curve DN = 4095 (s / full)^(1/2.2),
12 bit (in a 16-bit TIFF).  Cut at 0.2 lz, drawn to 1.8 d.

F3, a rolling-shutter CMOS at its full frame rate.  Black glass beads under a coaxial
extended light (beam splitter: a source of angular radius 20 deg on the camera's axis,
so the cap sits at the centre), dim room 0.3 %, pillbox defocus of radius 0.25 d.  Rows
are read top to bottom over the whole frame interval; each row integrates over an
exposure of half a frame interval centred on its own read time, the frame's nominal
time (that of the truth) being the middle row's.  The grains move along their real
trajectories during that time: positions between dump frames from a cubic Hermite
interpolation of the dumped positions *and* velocities (every dump frame is read);
the exposure is integrated from 5 sub-frame images (row by row, weights from the
overlap of the row's exposure window with each sub-frame's interval, linear in
time).  Sensor defects: 0.1 % hot pixels (fixed, 100-1023 DN) and a column
fixed-pattern offset (+-3 DN); full well 8000 e- at 1023 DN, offset 16 DN, read noise
5 e-, shot noise, 10 bit (in a 16-bit TIFF).  10 px per d, the whole annulus.  Cut at
0.8 lz, drawn to 2.0 d.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import tifffile
from scipy import signal
from scipy.spatial import cKDTree

CAMERAS = {
    "F1": {"k": 18.0, "ss": 3, "window": (4.8, 15.2, -6.5, 6.5), "z_cut": 0.5,
           "depth_max": 2.2, "material": "black", "light": "lamp",
           "lamp_tilt_deg": 30.0, "lamp_azimuth_deg": 200.0, "lamp_distance": 40.0,
           "lamp_alpha_deg": 8.0, "beam_sigma_deg": 10.0, "ambient": 0.003,
           "pillbox_d": 0.22, "stray": 0.04, "bits": 8, "full_well": 12000.0,
           "offset_dn": 6.0, "read_e": 10.0, "p_level": 250.0 / 255.0,
           "gamma": 1.0, "vignette_f": None, "rolling": None},
    "F2": {"k": 11.0, "ss": 2, "window": (-15.0, 15.0, -15.0, 15.0), "z_cut": 0.2,
           "depth_max": 1.8, "material": "white", "light": "ring",
           "ring_tilt_deg": 55.0, "ring_leds": 12, "ring_width_deg": 5.0,
           "ring_led_spread": 0.08, "ring_asym": 0.10, "albedo": 0.85,
           "specular": 0.6, "ambient": 0.10, "pillbox_d": 0.0, "stray": 0.0,
           "bits": 12, "full_well": 10000.0, "offset_dn": 0.0, "read_e": 8.0,
           "p_level": 0.90, "gamma": 1 / 2.2, "vignette_f": 35.0, "rolling": None},
    "F3": {"k": 10.0, "ss": 2, "window": (-15.0, 15.0, -15.0, 15.0), "z_cut": 0.8,
           "depth_max": 2.0, "material": "black", "light": "coaxial",
           "lamp_alpha_deg": 20.0, "ambient": 0.003, "pillbox_d": 0.25, "stray": 0.0,
           "bits": 10, "full_well": 8000.0, "offset_dn": 16.0, "read_e": 5.0,
           "p_level": 0.90, "gamma": 1.0, "vignette_f": None,
           "rolling": {"readout": 1.0, "exposure": 0.5, "samples": 5,
                       "hot_fraction": 1e-3, "column_fpn_dn": 3.0}},
}
TRUTH_DEPTH = 1.2  # d: the top layer's centres, and the centre pixel must show the grain
DUMP_COLUMNS = ["id", "type", "radius", "x", "y", "z", "vx", "vy", "vz"]


# ---------------------------------------------------------------- the run's files
def read_run(run_dir) -> dict:
    """Geometry, units and wall grains of an annular run (d = 1, LAMMPS units)."""
    lam = Path(run_dir) / "lammps"
    state = json.loads((lam / "state.json").read_text())
    cfg = state["config"]
    if cfg.get("geometry") != "annular":
        sys.exit(f"{run_dir}: not an annular run")
    prod = [s for s in state["segments"] if s["kind"] == "production"][-1]
    script = (lam / f"in.seg_{prod['index']}").read_text().splitlines()
    dt = period = None
    for line in script:
        w = line.split()
        if w[:1] == ["timestep"]:
            dt = float(w[1])
        if w[:4] == ["fix", "drive", "bottom", "move"] and w[4] == "rotate":
            period = float(w[-1])
    # cell.data: id type diameter density x y z (the walls never move but by the drive)
    lines = (lam / "cell.data").read_text().splitlines()
    i0 = next(i for i, s in enumerate(lines) if s.startswith("Atoms")) + 2
    n = int(next(s for s in lines if s.endswith("atoms")).split()[0])
    a = np.array(" ".join(lines[i0:i0 + n]).split(), float).reshape(n, -1)
    walls = {t: a[a[:, 1] == t][:, [4, 5, 6, 2]] for t in (2, 3)}  # x y z diameter
    e, phi_c = float(cfg["restitution"]), float(cfg["phi_c"])
    rho0d3 = (1 + e) * math.pi / 3 * (6 * phi_c / math.pi) ** 2
    return {"dump": lam / f"dump_{prod['index']}.txt", "dt": dt, "period": period,
            "dump_every": int(prod["dump_every"]), "walls": walls,
            "R_in": float(np.hypot(*walls[2][:, :2].T).mean()),
            "R_out": float(np.hypot(*walls[3][:, :2].T).mean()),
            "c_lj": 1 / math.sqrt(rho0d3), "n_grains": int(cfg["n_grains"])}


def dump_frames(path, wanted):
    """Yield ``(index, step, lz, atoms (N, 9))`` for the dump frames whose index is in
    ``wanted`` (a sorted iterable), reading the file once and parsing only those."""
    wanted = iter(sorted(wanted))
    nxt = next(wanted, None)
    with open(path, "rb") as fh:
        k = 0
        while nxt is not None:
            head = [fh.readline() for _ in range(9)]
            if not head[0]:
                return
            n = int(head[3])
            if k == nxt:
                body = b"".join(fh.readline() for _ in range(n))
                arr = np.array(body.split(), float).reshape(n, 9)
                zlo, zhi = (float(v) for v in head[7].split()[:2])
                yield k, int(head[1]), zhi - zlo, arr
                nxt = next(wanted, None)
            else:
                for _ in range(n):
                    fh.readline()
            k += 1


# ---------------------------------------------------------------- the optics
class Grid:
    """Sub-pixel grid of a window ``(X0, X1, Y0, Y1)`` d at ``k`` px/d, ``ss`` per px."""

    def __init__(self, window, k, ss):
        X0, X1, Y0, Y1 = window
        self.X0, self.Y1, self.k, self.ss = X0, Y1, k, ss
        self.W, self.H = round((X1 - X0) * k), round((Y1 - Y0) * k)
        ks = k * ss
        self.ks = ks
        self.Xs = X0 + (np.arange(self.W * ss) + 0.5) / ks
        self.Ys = Y1 - (np.arange(self.H * ss) + 0.5) / ks
        self.Xg, self.Yg = np.meshgrid(self.Xs, self.Ys)

    def to_px(self, X, Y):
        return (X - self.X0) * self.k - 0.5, (self.Y1 - Y) * self.k - 0.5


def rasterize(grid, X, Y, Z, r):
    """Front-most sphere per sub-pixel: owner index (-1 none) and surface height
    (a z-buffer, grain by grain on its own bounding box)."""
    Hs, Ws = grid.H * grid.ss, grid.W * grid.ss
    zbuf = np.full((Hs, Ws), -np.inf)
    owner = np.full((Hs, Ws), -1, np.int64)
    ks = grid.ks
    j0 = np.floor((X - r - grid.X0) * ks).astype(np.int64)
    j1 = np.ceil((X + r - grid.X0) * ks).astype(np.int64) + 1
    i0 = np.floor((grid.Y1 - Y - r) * ks).astype(np.int64)
    i1 = np.ceil((grid.Y1 - Y + r) * ks).astype(np.int64) + 1
    j0c, j1c = np.clip(j0, 0, Ws), np.clip(j1, 0, Ws)
    i0c, i1c = np.clip(i0, 0, Hs), np.clip(i1, 0, Hs)
    for g in np.nonzero((j1c > j0c) & (i1c > i0c))[0]:
        dx = grid.Xs[j0c[g]:j1c[g]] - X[g]
        dy = grid.Ys[i0c[g]:i1c[g]] - Y[g]
        q = r[g] * r[g] - dx[None, :] ** 2 - dy[:, None] ** 2
        zs = np.where(q > 0, Z[g] + np.sqrt(np.abs(q)), -np.inf)
        zb = zbuf[i0c[g]:i1c[g], j0c[g]:j1c[g]]
        front = zs > zb
        zb[front] = zs[front]
        owner[i0c[g]:i1c[g], j0c[g]:j1c[g]][front] = g
    return owner, zbuf


def unblocked(C, R, tree, starts, dirs, self_idx, kn=24):
    """Fraction of rays (M, S, 3) from ``starts`` (M, 3) not hitting another sphere."""
    kk = min(kn, len(C))
    _, nb = tree.query(C[self_idx], k=kk, distance_upper_bound=3.0)
    nb = np.where(nb >= len(C), self_idx[:, None], nb)  # missing -> self (ignored)
    w = C[nb] - starts[:, None, :]  # (M, K, 3)
    t = np.einsum("mks,mjs->mkj", w, dirs)  # (M, K, S)
    d2 = (w * w).sum(-1)[:, :, None] - t * t
    hit = (t > 0) & (d2 < (R[nb] ** 2)[:, :, None]) & (nb != self_idx[:, None])[:, :, None]
    return 1.0 - hit.any(axis=1).mean(axis=1)


def cone(L, alpha, n_ring=6):
    """Directions (M, 1 + n_ring, 3): ``L`` and a ring at 0.7 alpha about it."""
    L = L / np.linalg.norm(L, axis=-1, keepdims=True)
    a = np.where(np.abs(L[:, 2:3]) < 0.9, np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]]))
    u = np.cross(L, a)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(L, u)
    out = [L]
    for p in np.linspace(0, 2 * math.pi, n_ring, endpoint=False):
        d = math.cos(0.7 * alpha) * L + math.sin(0.7 * alpha) * (math.cos(p) * u + math.sin(p) * v)
        out.append(d)
    return np.stack(out, axis=1)


def fresnel(cos_i, f0):
    return f0 + (1 - f0) * (1 - np.clip(cos_i, 0, 1)) ** 5


def pillbox(radius_sub):
    R = math.ceil(radius_sub) + 1
    y, x = np.mgrid[-R:R + 1, -R:R + 1]
    # anti-aliased disc: the area of each cell inside, from 4 x 4 samples
    s = (np.arange(4) + 0.5) / 4 - 0.5
    acc = np.zeros(x.shape)
    for a in s:
        for b in s:
            acc += ((x + a) ** 2 + (y + b) ** 2) <= radius_sub ** 2
    return acc / acc.sum()


def shade(cam, grid, owner, zbuf, C, R, lz_info, rng_fixed):
    """Radiance per sub-pixel (relative to the source's radiance) of one scene."""
    Hs, Ws = owner.shape
    img = np.zeros((Hs, Ws))
    m = owner >= 0
    o = owner[m]
    Xg, Yg = grid.Xg, grid.Yg
    nx = (Xg[m] - C[o, 0]) / R[o]
    ny = (Yg[m] - C[o, 1]) / R[o]
    nz = np.clip((zbuf[m] - C[o, 2]) / R[o], 0, 1)
    n = np.stack([nx, ny, nz], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    # reflected view ray (the camera looks down: view direction towards it is +z)
    Rr = np.stack([2 * n[:, 2] * n[:, 0], 2 * n[:, 2] * n[:, 1], 2 * n[:, 2] ** 2 - 1], -1)
    tree = cKDTree(C)
    gi = np.arange(len(C))
    h = -C[:, 2]  # depth below the cut
    if cam["material"] == "black":
        F = fresnel(n[:, 2], 0.04)
        alpha = math.radians(cam["lamp_alpha_deg"])
        if cam["light"] == "lamp":
            t, az = math.radians(cam["lamp_tilt_deg"]), math.radians(cam["lamp_azimuth_deg"])
            Xc = 0.5 * (cam["window"][0] + cam["window"][1])
            Yc = 0.5 * (cam["window"][2] + cam["window"][3])
            D = cam["lamp_distance"]
            lamp = np.array([Xc + D * math.sin(t) * math.cos(az),
                             Yc + D * math.sin(t) * math.sin(az), D * math.cos(t)])
            aim = np.array([Xc, Yc, 0.0]) - lamp
            aim /= np.linalg.norm(aim)
            Lg = lamp - C
            dist = np.linalg.norm(Lg, axis=1)
            Lg /= dist[:, None]
            off = np.arccos(np.clip(-(Lg @ aim), -1, 1))
            B = np.exp(-0.5 * (off / math.radians(cam["beam_sigma_deg"])) ** 2)
            alpha_g = alpha * D / dist  # the lamp's angular size from each grain
        else:  # coaxial: the source is on the camera's axis
            Lg = np.tile([0.0, 0.0, 1.0], (len(C), 1))
            B = np.ones(len(C))
            alpha_g = np.full(len(C), alpha)
        nh = Lg + np.array([0, 0, 1.0])
        nh /= np.linalg.norm(nh, axis=1, keepdims=True)
        start = C + R[:, None] * nh
        vis = unblocked(C, R, tree, start, cone(Lg, alpha), gi)
        cpsi = np.clip((Rr * Lg[o]).sum(-1), -1, 1)
        psi = np.arccos(cpsi)
        a = alpha_g[o]
        w = 0.2 * a
        S = np.clip((a + w / 2 - psi) / w, 0, 1)
        sky = np.exp(-np.clip(h[o], 0, None) / 0.5)
        img[m] = B[o] * F * S * vis[o] + cam["ambient"] * F * np.clip(Rr[:, 2], 0, 1) * sky
    else:  # white glossy beads, ring light
        nL = cam["ring_leds"]
        beta = math.radians(cam["ring_tilt_deg"])
        phis = np.linspace(0, 2 * math.pi, nL, endpoint=False)
        Ls = np.stack([math.sin(beta) * np.cos(phis), math.sin(beta) * np.sin(phis),
                       np.full(nL, math.cos(beta))], -1)
        wts = rng_fixed["led"]
        diff = np.zeros(len(o))
        for j in range(nL):
            start = C + R[:, None] * Ls[j]
            vis = unblocked(C, R, tree, start, np.broadcast_to(Ls[j], (len(C), 1, 3)), gi)
            diff += wts[j] * np.clip(n @ Ls[j], 0, None) * vis[o]
        diff /= wts.sum()
        # the ring's specular image: reflected rays at polar angle ~beta
        thR = np.arccos(np.clip(Rr[:, 2], -1, 1))
        phR = np.arctan2(Rr[:, 1], Rr[:, 0])
        ring = np.exp(-0.5 * ((thR - beta) / math.radians(cam["ring_width_deg"])) ** 2) \
            * (1 + cam["ring_asym"] * np.cos(phR - 0.7))
        # the ring's own shadowing: the grain's exposure to the ring, from its lit points
        expo = np.exp(-np.clip(h[o], 0, None) / 0.6)
        F = fresnel(n[:, 2], 0.05)
        img[m] = cam["albedo"] * diff + cam["specular"] * F / 0.05 * ring * expo \
            + cam["ambient"] * cam["albedo"] * expo * np.clip(n[:, 2], 0, 1)
    # below the drawn grains: the matte black tops of the cylinders (albedo 0.01 under
    # the black beads' source, lit by its solid angle; 0.03 under the ring light) and
    # the unlit deep pile (0)
    if cam["material"] == "black":
        a = math.radians(cam["lamp_alpha_deg"])
        lit = 0.01 * a * a
    else:
        lit = 0.03 * math.cos(math.radians(cam["ring_tilt_deg"]))
    rr = np.hypot(Xg[~m], Yg[~m])
    img[~m] = np.where((rr < lz_info["R_in"] - 0.5) | (rr > lz_info["R_out"] + 0.5), lit, 0.0)
    return img


class Camera:
    def __init__(self, name, run, seed):
        self.name, self.cam, self.run = name, CAMERAS[name], run
        c = self.cam
        self.grid = Grid(c["window"], c["k"], c["ss"])
        self.rng = np.random.default_rng(seed)
        fixed = np.random.default_rng(1234)
        self.fixed = {"led": 1 + c.get("ring_led_spread", 0) * fixed.uniform(-1, 1, 12)}
        H, W = self.grid.H, self.grid.W
        yy, xx = np.mgrid[0:H, 0:W]
        # stray light: smooth background with a gradient (F1)
        self.stray = c["stray"] * (1 + 0.5 * (xx / W - 0.5) - 0.3 * (yy / H - 0.5))
        if c["vignette_f"]:
            rho = np.hypot(xx - (W - 1) / 2, yy - (H - 1) / 2) / c["k"]
            self.vign = np.cos(np.arctan(rho / c["vignette_f"])) ** 4
        else:
            self.vign = np.ones((H, W))
        rl = c["rolling"]
        if rl:
            self.hot = fixed.random((H, W)) < rl["hot_fraction"]
            self.hot_dn = fixed.uniform(100, 1023, (H, W))
            self.col_fpn = fixed.normal(0, rl["column_fpn_dn"], W)
        self.kernel = (pillbox(c["pillbox_d"] * c["k"] * c["ss"]) if c["pillbox_d"] > 0
                       else None)
        self.scale = None  # electrons per unit radiance, fixed on the first frame

    def scene(self, atoms, step, lz, light_turn=0.0):
        """Sub-pixel radiance of the grains (flow + walls) at one instant, and the
        flowing grains' centre data."""
        c, run = self.cam, self.run
        z_cut = c["z_cut"] * lz
        th = 2 * math.pi * step * run["dt"] / run["period"]
        w2 = run["walls"][2]
        cs, sn = math.cos(th), math.sin(th)
        win = np.column_stack([cs * w2[:, 0] - sn * w2[:, 1], sn * w2[:, 0] + cs * w2[:, 1],
                               w2[:, 2], w2[:, 3] / 2])
        w3 = run["walls"][3]
        wout = np.column_stack([w3[:, :3], w3[:, 3] / 2])
        flow = np.column_stack([atoms[:, 3], atoms[:, 4], atoms[:, 5], atoms[:, 2]])
        allg = np.vstack([flow, win, wout])
        h = np.mod(z_cut - allg[:, 2], lz)
        X0, X1, Y0, Y1 = c["window"]
        rm = allg[:, 3]
        keep = (h < c["depth_max"]) & (allg[:, 0] > X0 - rm) & (allg[:, 0] < X1 + rm) \
            & (allg[:, 1] > Y0 - rm) & (allg[:, 1] < Y1 + rm)
        idx = np.nonzero(keep)[0]
        X, Y, Z, R = allg[idx, 0], allg[idx, 1], -h[idx], allg[idx, 3]
        cam = c
        if light_turn:
            # the lamp turned about the camera's (optical) axis, the window's centre
            cam = {**c, "lamp_azimuth_deg": c["lamp_azimuth_deg"] + light_turn}
        owner, zbuf = rasterize(self.grid, X, Y, Z, R)
        C = np.column_stack([X, Y, Z])
        img = shade(cam, self.grid, owner, zbuf, C, R, run, self.fixed)
        # the truth: flowing grains, h < TRUTH_DEPTH, centre pixel shows the grain
        nf = len(atoms)
        isflow = idx < nf
        g = self.grid
        j = np.floor((X - g.X0) * g.ks).astype(int)
        i = np.floor((g.Y1 - Y) * g.ks).astype(int)
        ok = (j >= 0) & (j < owner.shape[1]) & (i >= 0) & (i < owner.shape[0])
        seen = np.zeros(len(idx), bool)
        seen[ok] = owner[i[ok], j[ok]] == np.nonzero(ok)[0]
        top = isflow & seen & (h[idx] < TRUTH_DEPTH)
        t = idx[top]
        return img, {"id": atoms[t, 0].astype(int), "X": atoms[t, 3], "Y": atoms[t, 4],
                     "vX": atoms[t, 6], "vY": atoms[t, 7], "h": h[t], "r": atoms[t, 2]}

    def optics(self, img_sub):
        """Defocus (pillbox) on the sub-pixels, then the pixel's area."""
        if self.kernel is not None:
            img_sub = signal.fftconvolve(img_sub, self.kernel, mode="same")
        s = self.cam["ss"]
        H, W = self.grid.H, self.grid.W
        return img_sub.reshape(H, s, W, s).mean(axis=(1, 3))

    def sensor(self, irr):
        """Irradiance (relative) -> digital numbers (uint8 or uint16)."""
        c = self.cam
        full = c["full_well"]
        if self.scale is None:  # exposure and stray light set once, on the first frame
            p = np.percentile(irr, 99.5)
            self.stray_abs = self.stray * p
            self.scale = c["p_level"] * full / np.percentile((irr + self.stray_abs)
                                                              * self.vign, 99.5)
        irr = (irr + self.stray_abs) * self.vign
        e = self.rng.poisson(np.clip(irr * self.scale, 0, None)).astype(float)
        e += self.rng.normal(0, c["read_e"], e.shape)
        top = 2 ** c["bits"] - 1
        s = np.clip(e / full, 0, None)
        dn = top * s ** c["gamma"] + c["offset_dn"]
        if c["rolling"]:
            dn = dn + self.col_fpn[None, :]
            dn = np.where(self.hot, np.maximum(dn, self.hot_dn), dn)
        dn = np.clip(np.rint(dn), 0, top)
        return dn.astype(np.uint8 if c["bits"] <= 8 else np.uint16)


def interp(a0, a1, s, dts, lz):
    """Atoms between two dump frames (N, 9) at fraction ``s``: cubic Hermite with the
    dumped velocities (``dts`` the dump interval, LAMMPS time; z unwrapped)."""
    p0, p1 = a0[:, 3:6], a1[:, 3:6].copy()
    dz = p1[:, 2] - p0[:, 2]
    p1[:, 2] -= lz * np.round(dz / lz)
    v0, v1 = a0[:, 6:9] * dts, a1[:, 6:9] * dts
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    p = h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1
    out = a0.copy()
    out[:, 3:6] = p
    out[:, 5] = np.mod(p[:, 2], lz)
    out[:, 6:9] = (1 - s) * a0[:, 6:9] + s * a1[:, 6:9]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("camera", choices=sorted(CAMERAS))
    ap.add_argument("run_dir")
    ap.add_argument("output")
    ap.add_argument("--start", type=int, default=0, help="first dump frame")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--stride", type=int, default=2, help="dump frames per movie frame")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stills", action="store_true")
    args = ap.parse_args(argv)
    run = read_run(args.run_dir)
    cam = Camera(args.camera, run, args.seed)
    c = cam.cam
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    k = c["k"]
    dts = run["dt"] * run["dump_every"]  # dump interval, tau
    interval = dts * args.stride
    g = cam.grid
    cx, cy = g.to_px(0.0, 0.0)
    geom = {"geometry": "annular", "cell": "two_wall", "shape": [g.H, g.W],
            "center_px": [float(cx), float(cy)], "px_per_d": k, "grain_diameter_px": k,
            "inner_radius_px": run["R_in"] * k, "outer_radius_px": run["R_out"] * k,
            "inner_radius_d": run["R_in"], "gap_d": run["R_out"] - run["R_in"],
            "frame_interval_tau": interval, "time_unit": "tau", "speed_unit": "c",
            "speed_unit_lj": run["c_lj"], "fps_for_speeds": 1 / (interval * run["c_lj"]),
            "n_frames": args.frames, "truth_depth_d": TRUTH_DEPTH}
    t0 = time.time()
    if args.stills:
        wanted = [args.start + args.stride * i for i in range(args.frames)]
        for turn, path in ((0.0, out), (180.0, out.with_name(out.stem + "_turned.tif"))):
            cam.rng = np.random.default_rng(args.seed + int(turn))
            with tifffile.TiffWriter(path) as tw:
                for _, step, lz, a in dump_frames(run["dump"], wanted):
                    img, _ = cam.scene(a, step, lz, light_turn=turn)
                    tw.write(cam.sensor(cam.optics(img)), contiguous=True)
        print(f"wrote {out} and its turned twin ({args.frames} stills)")
        return 0
    rows = []
    rl = c["rolling"]
    with tifffile.TiffWriter(out) as tw:
        if not rl:
            wanted = [args.start + args.stride * i for i in range(args.frames)]
            for f, (_, step, lz, a) in enumerate(dump_frames(run["dump"], wanted)):
                img, tr = cam.scene(a, step, lz)
                tw.write(cam.sensor(cam.optics(img)), contiguous=True)
                rows.append((f, tr))
                if f % 50 == 0:
                    print(f"{f}/{args.frames} frames, {time.time() - t0:.0f} s", flush=True)
        else:
            # every dump frame from start - 2 to the last + 2 (interpolation)
            first = max(args.start, 2)
            centres = [first + args.stride * i for i in range(args.frames)]
            need = range(centres[0] - 2, centres[-1] + 3)
            buf = {}
            M = rl["samples"]
            half = 0.5 * (rl["readout"] + rl["exposure"]) * args.stride  # dump intervals
            taus = np.linspace(-half, half, M)
            dtau = taus[1] - taus[0]
            H = g.H
            row_t = ((np.arange(H) + 0.5) / H - 0.5) * rl["readout"] * args.stride
            e_half = 0.5 * rl["exposure"] * args.stride
            # weight of sub-frame m in row y: overlap of the row's window with the
            # sub-frame's linear-interpolation hat function, integrated exactly
            Wt = np.zeros((H, M))
            fine = np.linspace(-1, 1, 201)
            for y in range(H):
                tt = row_t[y] + e_half * fine
                hat = np.clip(1 - np.abs(tt[:, None] - taus[None, :]) / dtau, 0, None)
                Wt[y] = hat.mean(axis=0)
            Wt /= Wt.sum(axis=1, keepdims=True)
            f = 0
            for kidx, step, lz, a in dump_frames(run["dump"], need):
                buf[kidx] = (step, lz, a)
                ck = centres[f] if f < len(centres) else None
                if ck is None or kidx < ck + 2:
                    continue
                sub = []
                for m, tau in enumerate(taus):
                    base = math.floor(ck + tau)
                    s = ck + tau - base
                    s0, lz0, a0 = buf[base]
                    a1 = buf[base + 1][2] if s > 1e-9 else a0
                    am = interp(a0, a1, s, dts, lz0) if s > 1e-9 else a0
                    stepm = s0 + s * run["dump_every"]
                    img, tr = cam.scene(am, stepm, lz0)
                    sub.append(cam.optics(img))
                    if abs(tau) < 1e-9:
                        truth = tr
                irr = np.einsum("ym,myx->yx", Wt, np.stack(sub))
                tw.write(cam.sensor(irr), contiguous=True)
                if not any(abs(t) < 1e-9 for t in taus):
                    _, truth = cam.scene(buf[ck][2], buf[ck][0], buf[ck][1])
                rows.append((f, truth))
                for old in [q for q in buf if q < ck + args.stride - 2]:
                    del buf[old]
                f += 1
                if f % 50 == 0:
                    print(f"{f}/{args.frames} frames, {time.time() - t0:.0f} s", flush=True)
                if f >= len(centres):
                    break
    # the truth table, px and px per frame (image y points down)
    import pandas as pd

    parts = []
    for f, tr in rows:
        x, y = g.to_px(tr["X"], tr["Y"])
        parts.append(pd.DataFrame({
            "frame": f, "particle": tr["id"], "x": x, "y": y,
            "vx": tr["vX"] * k * interval, "vy": -tr["vY"] * k * interval,
            "h_d": tr["h"], "r_d": tr["r"]}))
    truth = pd.concat(parts, ignore_index=True)
    truth.to_csv(out.with_name(out.stem + ".truth.csv"), index=False, float_format="%.5f")
    geom["n_frames"] = len(rows)
    side = {"camera": args.camera, "parameters": c, "run_dir": str(args.run_dir),
            "start_dump_frame": args.start, "stride": args.stride, "seed": args.seed,
            "truth_columns": list(truth.columns),
            "truth_rows_per_frame": float(len(truth) / max(len(rows), 1)),
            "camera_geometry": geom, "render_s": time.time() - t0}
    out.with_name(out.stem + ".camera.json").write_text(json.dumps(side, indent=1, default=str))
    print(f"wrote {out} ({len(rows)} frames {g.W} x {g.H} px, {time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
