r"""Film a DEM run as the experiment's fast camera sees it.

The camera of Bocquet et al. (2001, Sec. III) looks down the axis of the
annular cell onto its top layer of grains.  :func:`render_run` does the same to
the per-atom dump of a finished ``granshear dem run``: it looks along ``-z``
(the axis of an annular run; the vorticity axis of a planar one) onto the
layer of grains whose centres lie within ``thickness`` below the plane
``z_top = lz - depth`` (the axial period is cut there, as at a free surface).

A ``granshear dem gravity`` run has a real free surface, and the camera looks
down ``-z`` onto it (annular: down the axis; planar: the flow along the image's
``x``, periodic across the frame, the moving wall at the image row
``wall_row_px``).  There the filmed layer is what the camera sees: a grain is in
it in a frame when at least ``min_visible`` (default half) of its disc is seen
from above through the z-buffer; its ``depth`` is that of its top below the
local surface, the highest grain top within ``SURFACE_RADIUS`` (1 d)
horizontally.  The surface is neither flat nor level (it dilates near the moving
wall), so no plane would do.  A planar cell's sidecar also gives the centre and
inner radius with which the polar profile code measures it in its planar limit
(``polar_equivalent``, a centre 1e7 px beyond the moving wall).

Image formation, per frame (one dump frame every ``stride``):

* every grain within ``thickness + below`` of ``z_top`` (of the local surface) is
  a sphere of its own radius; a z-buffer keeps, at each sub-pixel, the highest sphere surface, so
  grains overlap in projection, the layer below shows through the gaps and is
  partly hidden, and a grain sinking out of the layer is progressively hidden;
* the visible surface is shaded (Lambert plus a Blinn-Phong highlight) under a
  tilted light; grains below the layer are in the shadow of the layer above,
  their brightness falling as ``exp(-(h - thickness)/shadow)`` with the depth
  ``h`` of their centre below ``z_top``;
* with ``Camera(walls="draw")`` (``--walls draw``) the side walls' glued grains
  too, drawn, lit and z-buffered as the flowing grains are, at the positions the
  run's own wall motion gives them at each dumped step (:mod:`granshear.dem.walls`:
  the data file's wall grains moved as the run's LAMMPS inputs and wall series
  moved them, a gravity run's spring-driven wall from its instantaneous record at
  the dump steps where the run has one; the annular inner cylinder's at ``U``, the
  outer wall's at rest); at
  a free surface they do not count as the surface.  They are never rows of the
  truth.  The default ``"none"`` draws the flowing grains only (every committed
  table of docs/validation.md Sec. 10 was made so);
* uneven lighting (a linear gradient and a radial fall-off about the image
  centre), a background, the inner cylinder's top as a dark disc;
* finite exposure (optional): the average of ``exposure_samples`` renders at
  ``x + v t`` across the exposure time, from the dumped velocities: a streak
  along each grain's velocity at the dump, right while the exposure is shorter
  than the time between a grain's collisions; a longer one smears the spots
  (what the locator sees) but does not average the motion over the exposure
  (docs/validation.md Sec. 10 (r): its true steps are the dump's steps);
* ``supersample`` x ``supersample`` sub-pixels per pixel (the pixel's area
  integrates the light, so edges are not jagged), an optional Gaussian defocus
  of ``blur`` px, photon (Poisson) and read noise, quantised to 8 or 12 bits.

Beside the movie: the grains' true positions per frame in trackpy's schema
(px, what a perfect locator would return; one row per grain of the layer with
its depth and the fraction of its disc that is visible) and a sidecar with the
camera geometry (centre, inner radius in px, px per d, the frame interval in
model time and the speed unit).  Frames are rendered and written one at a
time; the dump is read frame by frame.

Public API
----------
Camera
    The camera's parameters (geometry, optics, noise).
render_run
    Render a run folder to a multi-page TIFF, its truth table and sidecar.
render_frames
    The generator of frames (and their truth) from dump frames.
iter_production
    The production dump of a run folder, frame by frame.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..io import atomic_output, check_output, sidecar_path, write_sidecar
from .config import CellConfig

__all__ = ["Camera", "render_run", "render_frames", "iter_production", "TRUTH_COLUMNS"]

TRUTH_COLUMNS = ("frame", "particle", "x", "y", "vx", "vy", "depth", "visible", "radius")
#: frames larger than this many pixels (times supersample^2) are refused
_MAX_PIXELS = 64_000_000
#: per-atom columns the renderer reads
_NEEDED = ("id", "radius", "x", "y", "z", "vx", "vy", "vz")
#: free surface: a grain's local surface height is the highest grain top within this
#: horizontal distance of its centre (d)
SURFACE_RADIUS = 1.0
#: the planar cell's flow is profiled by the polar code about a centre this far (px)
#: beyond the moving wall: the planar limit, curvature errors below 1e-3 px
PLANAR_RADIUS_PX = 1.0e7
#: what ``Camera.walls`` may be
WALLS_OPTIONS = ("none", "draw")


@dataclass(frozen=True)
class Camera:
    """Parameters of the simulated camera (lengths in grain diameters ``d`` unless px).

    Parameters
    ----------
    px_per_d : float
        Image scale, px per grain diameter (the paper has about 20).
    stride : int
        One movie frame every ``stride`` dump frames (the frame interval).
    start, n_frames : int
        First dump frame and number of movie frames (``None``: all).
    shape : (int, int) or None
        Image ``(ny, nx)``; default: the whole annulus (planar: the whole
        width and gap) with a one-grain margin.
    center : (float, float) or None
        Axis of the annular cell in image coordinates, px (default: image centre).
        Planar: the image position of ``(x, y) = (0, y_bottom)``.
    thickness, depth : float
        The layer filmed: centres within ``thickness`` below ``z_top = lz - depth``.
    below : float
        How deep under the layer grains are still drawn (d).
    shadow : float
        Brightness decay length of grains under the layer (d).
    min_visible : float
        Free surface (a ``granshear dem gravity`` run): a grain belongs to the
        filmed layer in a frame when at least this fraction of its disc is seen
        from above (not hidden by higher grains in the z-buffer).
    light : (float, float, float)
        Direction towards the light (normalised); tilted, so the highlight is
        off the grain's centre.
    light_azimuth : float
        Degrees by which ``light`` is turned about the camera's axis (from image
        ``x`` towards image ``y``): 180 puts the lamp on the opposite side at the
        same elevation, the still pair of ``granshear calibrate light-offset``;
        in [-360, 360].
    ambient, diffuse, specular, shininess : float
        Shading: ``ambient + diffuse max(0, n.l) + specular max(0, n.h)^shininess``.
    gradient, vignetting : float
        Relative illumination change across the image and at its corners.
    background : float
        Background light (fraction of a grain's peak).
    exposure : float
        Exposure time, tau (0: instantaneous); a straight streak along the dumped
        velocity, so not an average of the motion over exposures longer than the
        time between collisions.
    exposure_samples : int
        Renders averaged over the exposure.
    supersample : int
        Sub-pixels per pixel side.
    blur : float
        Gaussian defocus, px (0: none).
    photons : float
        Photo-electrons at a grain's peak brightness (shot noise).
    read_noise : float
        Read noise, fraction of the peak.
    bits : {8, 12}
        8-bit (uint8) or 12-bit in a uint16 file.
    seed : int
        Seed of the camera noise.
    walls : {"none", "draw"}
        ``"draw"``: the side walls' glued grains are in the picture, lit, shaded and
        z-buffered like the flowing grains, at the positions the run's own wall
        motion gives them at each dumped step (:mod:`granshear.dem.walls`); they are
        never rows of the truth table.  ``"none"``: only the flowing grains.
    """

    px_per_d: float = 10.0
    stride: int = 1
    start: int = 0
    n_frames: int | None = None
    shape: tuple[int, int] | None = None
    center: tuple[float, float] | None = None
    thickness: float = 1.0
    depth: float = 0.0
    below: float = 1.5
    shadow: float = 0.4
    min_visible: float = 0.5
    light: tuple[float, float, float] = (-0.35, -0.25, 0.9)
    light_azimuth: float = 0.0
    ambient: float = 0.12
    diffuse: float = 0.7
    specular: float = 0.5
    shininess: float = 25.0
    gradient: float = 0.3
    vignetting: float = 0.2
    background: float = 0.06
    exposure: float = 0.0
    exposure_samples: int = 3
    supersample: int = 2
    blur: float = 0.7
    photons: float = 400.0
    read_noise: float = 0.01
    bits: int = 8
    seed: int = 10
    walls: str = "none"

    def __post_init__(self):
        def bad(name, why):
            flag = "--" + {"n_frames": "frames"}.get(name, name).replace("_", "-")
            msg = f"{name} ({flag} of 'granshear dem render') {why}, got {getattr(self, name)!r}"
            raise InvalidParameterError(msg)

        if not (math.isfinite(self.px_per_d) and self.px_per_d >= 4):
            bad("px_per_d", "must be >= 4 px per grain diameter (sub-pixel centroids)")
        # upper ends, beyond which a camera number is a typo: --px-per-d 1e300, --blur 1e300
        # and --photons 1e300 ended in internal errors (int overflow, a kernel larger than
        # memory, numpy's Poisson limit), --read-noise 1e300 wrote pure noise with exit 0
        for name, top, why in (
                ("px_per_d", 1e4, "px per grain diameter (the paper has ~20)"),
                ("blur", 1e3, "px of Gaussian defocus"),
                ("photons", 1e12, "photo-electrons at peak"),
                ("read_noise", 1.0, "of the peak (noise above the signal films nothing)"),
                ("exposure", 1e6, "tau"),
                ("thickness", 1e6, "d"),
                ("depth", 1e6, "d")):
            v = getattr(self, name)
            if isinstance(v, float) and math.isnan(v):
                bad(name, "must be a number")
            if not v <= top:
                bad(name, f"must be at most {top:g} {why}")
        if int(self.stride) < 1:
            bad("stride", "must be a positive number of dump frames")
        if int(self.start) < 0:
            bad("start", "must be >= 0")
        if self.n_frames is not None and int(self.n_frames) < 1:
            bad("n_frames", "must be >= 1")
        if not self.thickness > 0:
            bad("thickness", "must be > 0 d")
        for name in ("depth", "below", "exposure", "blur", "background", "read_noise",
                     "gradient", "vignetting"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                bad(name, "must be finite and >= 0")
        if not self.shadow > 0:
            bad("shadow", "must be > 0 d")
        if not 0 < self.min_visible <= 1:
            bad("min_visible", "must be a fraction in (0, 1]")
        if not self.photons > 0:
            bad("photons", "must be > 0")
        if int(self.supersample) < 1 or int(self.exposure_samples) < 1:
            bad("supersample" if int(self.supersample) < 1 else "exposure_samples",
                "must be >= 1")
        if self.bits not in (8, 12):
            bad("bits", "must be 8 or 12")
        if self.walls not in WALLS_OPTIONS:
            bad("walls", f"must be one of {', '.join(WALLS_OPTIONS)}")
        if self.shape is not None and (len(self.shape) != 2 or min(self.shape) < 16):
            bad("shape", "must be (ny, nx) with both >= 16 px")
        if self.center is not None and (len(self.center) != 2 or not all(
                math.isfinite(float(c)) for c in self.center)):
            bad("center", "must be two finite numbers (cx, cy) in px")
        n = np.asarray(self.light, float)
        if n.shape != (3,) or not np.isfinite(n).all() or n[2] <= 0:
            bad("light", "must be a direction (lx, ly, lz) with lz > 0 (light from above)")
        if not (math.isfinite(self.light_azimuth) and abs(self.light_azimuth) <= 360):
            # beyond a few turns a float angle keeps none of its degrees (1e300 is a
            # random direction), and one turn says every direction
            bad("light_azimuth", "must be an angle in degrees in [-360, 360] (the same "
                "light as the angle modulo 360)")

    def light_direction(self) -> np.ndarray:
        """The unit vector towards the light: ``light`` turned by ``light_azimuth``
        about the camera's axis (image coordinates; ``z`` towards the camera)."""
        L = np.asarray(self.light, float)
        a = math.radians(self.light_azimuth)
        c, s = math.cos(a), math.sin(a)
        L = np.array([c * L[0] - s * L[1], s * L[0] + c * L[1], L[2]])
        return L / np.linalg.norm(L)


@dataclass
class _Geometry:
    """Where the cell lies in the image."""

    geometry: str
    shape: tuple[int, int]
    center: tuple[float, float]
    inner_radius: float   # d, inner cylinder's grain-centre radius (annular) / y_bottom
    outer_radius: float   # d
    lz: float             # axial period (two-wall cells; NaN under gravity)
    lx: float
    free_surface: bool = False
    extras: dict = field(default_factory=dict)


@dataclass
class _Run:
    """A finished run folder: which cell, its dump, and its units."""

    kind: str            # "two_wall" (granshear dem run) or "gravity" (granshear dem gravity)
    config: object       # CellConfig or GravityCellConfig
    dump: Path
    walls: Path
    production: dict
    speed_unit: float    # the output speed unit in LAMMPS units
    speed_name: str
    time_name: str
    segments: list = field(default_factory=list)  # state.json's, up to the production


def _run_files(run_dir: Path) -> _Run:
    work = run_dir / "lammps"
    sp = work / "state.json"
    if not run_dir.is_dir():
        what = ("is a file" if run_dir.exists() else
                "is a symbolic link that cannot be followed (a loop or a missing target)"
                if run_dir.is_symlink() else "does not exist")
        msg = (f"run folder {str(run_dir)!r} {what}; give the folder of a finished "
               "'granshear dem run' or 'granshear dem gravity' (it holds lammps/state.json)")
        raise InputDataError(msg)
    if not sp.is_file():
        msg = (f"{str(run_dir)!r} is not a finished 'granshear dem run' or 'granshear dem "
               "gravity' folder (no lammps/state.json); run one of them into it first")
        raise InputDataError(msg)
    try:
        state = json.loads(sp.read_text())
        gravity = "fill_height" in state.get("config", {})
        prod = [s for s in state.get("segments", []) if s.get("kind") == "production"]
    except (ValueError, AttributeError, TypeError) as exc:
        msg = (f"{str(sp)!r} is not a run state written by granshear ({exc}); render "
               "another run or rerun this one")
        raise InputDataError(msg) from None
    if not prod:
        again = "gravity" if gravity else "run"
        msg = (f"{str(run_dir)!r} has no finished production segment (no per-atom dumps "
               f"yet); finish it with 'granshear dem {again} {run_dir} --resume' first")
        raise InputDataError(msg)
    p = prod[-1]
    segments = state["segments"][:state["segments"].index(p) + 1]
    dump = work / f"dump_{p['index']}.txt"
    if not dump.is_file():
        again = ("'granshear dem gravity --resume'" if gravity
                 else "'granshear dem run --resume'")
        msg = (f"{str(run_dir)!r}: the production dump {dump.name} is missing (were the raw "
               f"dumps removed?); rerun with {again} after deleting the production entry, "
               "or render another run")
        raise InputDataError(msg)
    walls = work / f"walls_{p['index']}.dat"
    if gravity:
        from .gravity import GravityCellConfig

        config = GravityCellConfig.from_dict(state["config"])
        return _Run("gravity", config, dump, walls, p, 1.0, "(g d)^1/2", "(d/g)^1/2",
                    segments)
    config = CellConfig.from_dict(state["config"])
    return _Run("two_wall", config, dump, walls, p, config.speed_unit, "c", "tau", segments)


def _wall_grains(run: _Run, g: _Geometry):
    """The run's side walls' grains and their motion (``Camera.walls == "draw"``)."""
    from .walls import read_wall_grains

    if run.kind == "gravity":
        from .gravity_run import read_gravity_series as reader
    else:
        from .parse import read_series as reader
    # the whole run's series, so that a frame before the production's first averaging
    # window is interpolated, not clamped
    parts = [reader(f) for f in (run.dump.parent / f"walls_{seg['index']}.dat"
                                 for seg in run.segments) if f.is_file()]
    series = ({c: np.concatenate([p[c] for p in parts]) for c in parts[0]} if parts
              else None)
    frames = None
    if run.kind == "gravity":
        from .gravity import wall_frames_name
        from .gravity_run import read_wall_frames

        # the wall's instantaneous position at the dump steps (runs from session 23 on;
        # older ones are placed from the series alone)
        rec = run.dump.parent / wall_frames_name(run.production["index"])
        frames = read_wall_frames(rec) if rec.is_file() else None
    return read_wall_grains(run.dump.parent, run.segments, geometry=g.geometry,
                            kind=run.kind, lx=g.lx, series=series, frames=frames)


def iter_production(run_dir) -> Iterator[tuple[int, np.ndarray, dict[str, np.ndarray]]]:
    """The production dump of ``run_dir``, one frame at a time.

    Yields ``(step, box (3, 2), columns)`` with columns sorted by atom id.
    """
    dump = _run_files(Path(run_dir)).dump
    with open(dump) as fh:
        while True:
            head = [fh.readline() for _ in range(9)]
            if not head[0]:
                return
            if head[0].strip() != "ITEM: TIMESTEP" or not head[8].startswith("ITEM: ATOMS"):
                msg = f"{str(dump)!r} is not a LAMMPS text dump (bad frame header)"
                raise InputDataError(msg)
            cols = head[8].split()[2:]
            if not set(_NEEDED).issubset(cols):
                msg = (f"{str(dump)!r} has atom columns {cols}, expected at least "
                       f"{list(_NEEDED)}")
                raise InputDataError(msg)
            n = int(head[3])
            box = np.array([head[5 + j].split()[:2] for j in range(3)], dtype=float)
            text = "".join(fh.readline() for _ in range(n))
            try:
                a = np.array(text.split(), dtype=float).reshape(n, len(cols))
            except ValueError:
                msg = f"{str(dump)!r}: truncated frame at step {head[1].strip()}"
                raise InputDataError(msg) from None
            a = a[np.argsort(a[:, 0], kind="stable")]
            yield int(head[1]), box, {c: a[:, i] for i, c in enumerate(cols)}


def _geometry(run: _Run, camera: Camera) -> _Geometry:
    config = run.config
    if run.kind == "gravity":
        # the walls' grain-centre planes (planar: moving wall at y = 0) or radii
        yb = config.inner_radius if config.geometry == "annular" else 0.0
        yt = yb + config.gap
        lx, lz = config.lx_lattice, math.nan
    else:
        from .parse import read_series

        s = read_series(run.walls)
        yb, yt = float(np.mean(s["y_bottom"])), float(np.mean(s["y_top"]))
        lx, lz, _, _ = config.box
    k = camera.px_per_d
    if config.geometry == "annular":
        extent = 2 * (yt + 1.0)
        shape = camera.shape or (int(math.ceil(extent * k)),) * 2
        center = camera.center or ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
    else:
        shape = camera.shape or (int(math.ceil((yt - yb + 2) * k)),
                                 int(math.ceil(lx * k)))
        center = camera.center or (0.0, 1.0 * k)
    g = _Geometry(config.geometry, (int(shape[0]), int(shape[1])),
                  (float(center[0]), float(center[1])), yb, yt, float(lz), float(lx),
                  free_surface=run.kind == "gravity")
    ny, nx = g.shape
    if ny * nx * camera.supersample**2 > _MAX_PIXELS:
        msg = (f"a {ny} x {nx} px frame at supersample {camera.supersample} needs "
               f"{ny * nx * camera.supersample**2 / 1e6:.0f} M sub-pixels per frame; lower "
               "--px-per-d, --supersample or --shape")
        raise InvalidParameterError(msg)
    # the flowing region must be at least partly in the frame
    cx, cy = g.center
    if g.geometry == "annular":
        px = np.clip(cx, 0, nx - 1) - cx
        py = np.clip(cy, 0, ny - 1) - cy
        r_near = math.hypot(px, py) / k
        r_far = max(math.hypot(x - cx, y - cy) for x in (0, nx - 1) for y in (0, ny - 1)) / k
        if r_near > yt or r_far < yb:
            msg = (f"the annulus (radii {yb:.3g}-{yt:.3g} d about ({cx:g}, {cy:g}) px at "
                   f"{k:g} px/d) lies outside the {ny} x {nx} px frame; move --center or "
                   "enlarge --shape")
            raise InvalidParameterError(msg)
    else:
        lo, hi = cy, cy + (yt - yb) * k
        if hi < 0 or lo > ny - 1:
            msg = (f"the gap (image rows {lo:.0f}-{hi:.0f}) lies outside the {ny} x {nx} px "
                   "frame; move --center or enlarge --shape")
            raise InvalidParameterError(msg)
    return g


def _to_image(x, y, g: _Geometry, k: float):
    """Dump coordinates (d) to image coordinates (px)."""
    cx, cy = g.center
    if g.geometry == "annular":
        return cx + k * x, cy + k * y
    return cx + k * np.mod(x, g.lx), cy + k * (y - g.inner_radius)


def _illumination(shape, camera: Camera):
    ny, nx = shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    u, v = xx / max(nx - 1, 1) - 0.5, yy / max(ny - 1, 1) - 0.5
    fall = 1.0 - camera.vignetting * 2 * (u * u + v * v)
    return (1.0 + camera.gradient * (u + 0.5 * v)) * fall


def _local_surface(x, y, top, g: _Geometry, radius: float = SURFACE_RADIUS, query=None):
    """The highest grain top within ``radius`` (horizontally) of each grain, d.

    On a grid of 0.25 d cells: each cell holds the highest top of the grains whose
    centres fall in it, a disc-shaped maximum filter spreads it over ``radius``
    (periodic along the planar cell's flow).  ``query``: ``(x, y)`` of other points
    at which to give it instead (``-inf`` where no grain is within ``radius``).
    """
    from scipy import ndimage

    cell = 0.25
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    y0 = float(y.min()) - radius - cell
    iy = np.floor((y - y0) / cell).astype(np.int64)
    if g.geometry == "planar":
        ncx = max(1, int(round(g.lx / cell)))
        ix = np.floor(np.mod(x, g.lx) / (g.lx / ncx)).astype(np.int64) % ncx
        wrap = True
    else:
        x0 = float(x.min()) - radius - cell
        ix = np.floor((x - x0) / cell).astype(np.int64)
        ncx = int(ix.max()) + int(radius / cell) + 2
        wrap = False
    ncy = int(iy.max()) + int(radius / cell) + 2
    grid = np.full((ncy, ncx), -np.inf)
    np.maximum.at(grid, (iy, ix), top)
    m = int(math.ceil(radius / cell))
    oy, ox = np.mgrid[-m:m + 1, -m:m + 1]
    foot = oy * oy + ox * ox <= (radius / cell) ** 2
    if wrap:  # periodic along x: pad with the other end of the period
        grid = np.concatenate([grid[:, -m:], grid, grid[:, :m]], axis=1)
    surf = ndimage.maximum_filter(grid, footprint=foot, mode="constant", cval=-np.inf)
    if query is not None:
        qx, qy = (np.asarray(q, float) for q in query)
        iy = np.floor((qy - y0) / cell).astype(np.int64)
        if wrap:
            ix = np.floor(np.mod(qx, g.lx) / (g.lx / ncx)).astype(np.int64) % ncx
        else:
            ix = np.floor((qx - x0) / cell).astype(np.int64)
        out = np.full(qx.shape, -np.inf)
        ok = (iy >= 0) & (iy < ncy) & (ix >= 0) & (ix < ncx)
        out[ok] = surf[iy[ok], ix[ok] + (m if wrap else 0)]
        return out
    return surf[iy, ix + m] if wrap else surf[iy, ix]


def _layer(cols, g: _Geometry, camera: Camera, wall=None):
    """Per grain: centre height for the z-buffer (d, any origin), depth ``h`` (d), the
    grains drawn, and the layer (``None``: chosen by visibility, at a free surface).

    Two-wall cell: ``h`` is the centre's depth below the plane ``z_top = lz - depth``
    (the axial period cut there); the layer is ``h < thickness``.  Free surface: ``h``
    is the depth of the grain's top below the local surface (the highest top within
    ``SURFACE_RADIUS``); the layer is decided from the z-buffer (``min_visible``).
    ``wall`` marks the walls' grains: the free surface is that of the flowing grains
    (a wall standing above it is not the surface); a wall grain with no flowing grain
    within ``SURFACE_RADIUS`` takes the highest flowing grain's top as its surface.
    """
    if not g.free_surface:
        z_top = g.lz - camera.depth
        h = np.mod(z_top - cols["z"], g.lz)
        return -h, h, h < camera.thickness + camera.below, h < camera.thickness
    top = cols["z"] + cols["radius"]
    if wall is None or not wall.any():
        h = _local_surface(cols["x"], cols["y"], top, g) - top
    else:
        f = ~wall
        h = _local_surface(cols["x"][f], cols["y"][f], top[f], g,
                           query=(cols["x"], cols["y"])) - top
        lost = wall & ~np.isfinite(h)
        h[lost] = float(top[f].max()) - top[lost] if f.any() else 0.0
    return cols["z"], h, h < camera.thickness + camera.below, None


def _render_one(cols, g: _Geometry, camera: Camera, dt_sub: np.ndarray, illum, inner_mask,
                rng, velocity_scale, wall_cols=None):
    """One frame (float image, 0-1 scale) and the truth of the layer's grains.

    ``wall_cols``: the walls' grains at this step (dump columns), drawn with the
    flowing grains and left out of the truth."""
    k = camera.px_per_d
    ss = int(camera.supersample)
    ny, nx = g.shape
    wall = np.zeros(cols["id"].size, bool)
    if wall_cols is not None:
        names = ("id", "radius", "x", "y", "z", "vx", "vy", "vz")
        cols = {c: np.concatenate([cols[c], wall_cols[c]]) for c in names}
        wall = np.concatenate([wall, np.ones(wall_cols["id"].size, bool)])
    zc0, h, drawn, in_layer = _layer(cols, g, camera, wall)
    L = camera.light_direction()
    Hv = L + np.array([0.0, 0.0, 1.0])
    Hv = Hv / np.linalg.norm(Hv)
    acc = np.zeros((ny, nx))
    vis_count = np.zeros(cols["id"].size)
    disc_count = np.zeros(cols["id"].size)
    idx_all = np.flatnonzero(drawn)
    R_all = cols["radius"][idx_all]
    bright_all = np.where(h[idx_all] < camera.thickness, 1.0,
                          np.exp(-(h[idx_all] - camera.thickness) / camera.shadow))
    for tau in dt_sub:
        xd = cols["x"][idx_all] + tau * cols["vx"][idx_all]
        yd = cols["y"][idx_all] + tau * cols["vy"][idx_all]
        zc = zc0[idx_all] + tau * cols["vz"][idx_all]
        X, Y = _to_image(xd, yd, g, k)
        own = np.arange(idx_all.size)
        if g.geometry == "planar":
            # the flow is periodic: a grain cut by one end of the period shows at the other
            W = g.lx * k
            edge = float(R_all.max()) * k + 2.0
            lo, hi = X - g.center[0] < edge, X - g.center[0] > W - edge
            own = np.concatenate([own, own[lo], own[hi]])
            X = np.concatenate([X, X[lo] + W, X[hi] - W])
            Y = Y[own]
        R_im, zc_im, br_im = R_all[own], zc[own], bright_all[own]
        # sub-pixel grid: sub-pixel (a, b) of pixel (i, j) has centre j - 0.5 + (b + 0.5)/ss
        Rp = (R_im * k).astype(np.float32)
        hw = int(math.ceil(float(Rp.max()) * ss)) + 1
        off = np.arange(-hw, hw + 1)
        sx0 = np.rint((X + 0.5) * ss - 0.5).astype(np.int64)
        sy0 = np.rint((Y + 0.5) * ss - 0.5).astype(np.int64)
        # offsets of each grain's sub-pixels from its centre, in its radii (float32)
        fx = ((sx0 + 0.5) / ss - 0.5 - X).astype(np.float32)
        fy = ((sy0 + 0.5) / ss - 0.5 - Y).astype(np.float32)
        o = (off / ss).astype(np.float32)
        dx = (o[None, None, :] + fx[:, None, None]) / Rp[:, None, None]
        dy = (o[None, :, None] + fy[:, None, None]) / Rp[:, None, None]
        rho2 = dx * dx + dy * dy
        ok = rho2 < 1
        gi, oy_i, ox_i = np.nonzero(ok)
        SX = sx0[gi] + off[ox_i]
        SY = sy0[gi] + off[oy_i]
        inb = (SX >= 0) & (SX < nx * ss) & (SY >= 0) & (SY < ny * ss)
        gi, SX, SY = gi[inb], SX[inb], SY[inb]
        r2 = rho2[ok][inb]
        ddx = np.broadcast_to(dx, ok.shape)[ok][inb]
        ddy = np.broadcast_to(dy, ok.shape)[ok][inb]
        nz = np.sqrt(1 - r2)
        top = (zc_im[gi] + R_im[gi] * nz).astype(np.float64)  # sphere surface height, d
        sub = SY * (nx * ss) + SX
        zbuf = np.full(ny * ss * nx * ss, -np.inf)
        np.maximum.at(zbuf, sub, top)
        win = np.flatnonzero(top == zbuf[sub])
        np.add.at(disc_count, idx_all[own[gi]], 1.0 / len(dt_sub))
        np.add.at(vis_count, idx_all[own[gi[win]]], 1.0 / len(dt_sub))
        nx_, ny_, nz_ = ddx[win], ddy[win], nz[win]
        lam = np.clip(nx_ * L[0] + ny_ * L[1] + nz_ * L[2], 0, None)
        spec = np.clip(nx_ * Hv[0] + ny_ * Hv[1] + nz_ * Hv[2], 0, None) ** camera.shininess
        val = br_im[gi[win]] * (camera.ambient + camera.diffuse * lam
                                + camera.specular * spec)
        img = np.zeros(ny * ss * nx * ss)
        img[sub[win]] = val
        acc += img.reshape(ny, ss, nx, ss).mean(axis=(1, 3))
    acc /= len(dt_sub)
    bg = camera.background * np.where(inner_mask, 0.3, 1.0)
    img = (np.maximum(acc, bg)) * illum
    if camera.blur > 0:
        from scipy import ndimage

        img = ndimage.gaussian_filter(img, camera.blur)
    img = rng.poisson(np.clip(img, 0, None) * camera.photons) / camera.photons
    img = img + camera.read_noise * rng.standard_normal(img.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        visible = vis_count / disc_count
    if in_layer is None:  # at a free surface the camera's layer is what it sees
        in_layer = (disc_count > 0) & (visible >= camera.min_visible)
    sel = in_layer & (disc_count > 0) & ~wall
    X, Y = _to_image(cols["x"][sel], cols["y"][sel], g, k)
    inside = (X >= 0) & (X <= nx - 1) & (Y >= 0) & (Y <= ny - 1)
    truth = {"particle": cols["id"][sel][inside].astype(np.int64), "x": X[inside],
             "y": Y[inside], "vx": velocity_scale * cols["vx"][sel][inside],
             "vy": velocity_scale * cols["vy"][sel][inside], "depth": h[sel][inside],
             "visible": visible[sel][inside],
             "radius": cols["radius"][sel][inside]}
    return img, truth


def render_frames(dump_frames, g: _Geometry, camera: Camera, *,
                  truth_out: list | None = None,
                  velocity_scale: float = 1.0, walls=None,
                  steps_out: list | None = None) -> Iterator[np.ndarray]:
    """Render dump frames (an iterable of ``(step, box, columns)``) one at a time.

    Yields the images (uint8 or uint16); the truth of each frame is appended to
    ``truth_out`` (a list of DataFrames) when given, with the instantaneous
    velocities times ``velocity_scale`` (px per frame per LAMMPS velocity unit).
    Planar cells: ``particle`` labels one grain's stretch between crossings of the
    periodic end of the frame (its dump id is ``atom``), so that no true step
    jumps across the frame.  ``walls`` (a :class:`granshear.dem.walls.WallGrains`):
    the walls' grains, drawn where the run's wall motion puts them at each dump
    frame's step.  ``steps_out``: receives each movie frame's time step.
    """
    rng = np.random.default_rng(camera.seed)
    top = 255.0 if camera.bits == 8 else 4095.0
    dtype = np.uint8 if camera.bits == 8 else np.uint16
    illum = _illumination(g.shape, camera)
    ny, nx = g.shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    if g.geometry == "annular":
        inner_mask = np.hypot(xx - g.center[0], yy - g.center[1]) < (
            g.inner_radius + 0.5) * camera.px_per_d
    else:
        inner_mask = np.zeros(g.shape, bool)
    ne = int(camera.exposure_samples) if camera.exposure > 0 else 1
    dt_sub = (camera.exposure * ((np.arange(ne) + 0.5) / ne - 0.5)) if ne > 1 else np.zeros(1)
    frame = 0
    prev = None
    for i, (step, _, cols) in enumerate(dump_frames):
        if i < camera.start or (i - camera.start) % int(camera.stride):
            continue
        if camera.n_frames is not None and frame >= int(camera.n_frames):
            return
        img, truth = _render_one(cols, g, camera, dt_sub, illum, inner_mask, rng,
                                 velocity_scale,
                                 None if walls is None else walls.at(step))
        if g.geometry == "planar":
            # a grain that crosses the periodic end of the frame starts a new track
            x_now = np.mod(cols["x"], g.lx)
            if prev is None or prev[0].shape != x_now.shape:
                crossings = np.zeros(x_now.size, np.int64)
            else:
                crossings = prev[1] + (np.abs(x_now - prev[0]) > 0.5 * g.lx)
            prev = (x_now, crossings)
            at = np.searchsorted(cols["id"], truth["particle"])
            base = int(cols["id"].max()) + 1
            truth = {**truth, "atom": truth["particle"],
                     "particle": truth["particle"] + base * crossings[at]}
        if truth_out is not None:
            truth_out.append(pd.DataFrame({"frame": frame, **truth}))
        if steps_out is not None:
            steps_out.append(int(step))
        yield np.clip(np.rint(0.8 * top * img), 0, top).astype(dtype)
        frame += 1


def render_run(run_dir, output, *, camera: Camera | None = None, force: bool = False,
               progress=None, compress: bool = False, truth_name: str | None = None) -> dict:
    """Film the production of a finished run: ``output`` (multi-page TIFF), its truth
    table ``<stem>.truth.csv`` and the sidecar ``<output>.meta.json``.

    Parameters
    ----------
    run_dir : path
        A ``granshear dem run`` folder with its production dump.
    output : path
        The movie (``.tif``).
    camera : Camera
    force : bool
        Overwrite existing outputs.
    progress : callable, optional
        Receives ``(frames_done, frames_total)``.
    compress : bool
        zlib-compress the TIFF pages (lossless; for movies that ship).
    truth_name : str, optional
        File name of the truth table (default ``<stem>.truth.csv``; a ``.gz``
        suffix compresses it).

    Returns
    -------
    dict
        Paths, number of frames and the camera geometry (as in the sidecar).

    Notes
    -----
    Nothing is half-written: the movie and the truth go to temporary files that
    replace the outputs only when every frame has been rendered.
    """
    camera = camera or Camera()
    run_dir = Path(run_dir)
    out = Path(output)
    if out.suffix.lower() not in (".tif", ".tiff"):
        msg = f"output {str(out)!r} must be a multi-page TIFF (.tif or .tiff)"
        raise InvalidParameterError(msg)
    truth_path = out.with_name(truth_name or (out.stem + ".truth.csv"))
    for p, name in ((out, "movie"), (truth_path, "truth table"), (sidecar_path(out), "sidecar")):
        check_output(p, force=force, name=name)
    run = _run_files(run_dir)
    config, dump, prod = run.config, run.dump, run.production
    g = _geometry(run, camera)
    dump_dt = int(prod["dump_every"]) * config.timestep
    n_dump = int(prod["steps"]) // max(int(prod["dump_every"]), 1)
    available = max(0, (n_dump - camera.start + camera.stride - 1) // camera.stride)
    total = available if camera.n_frames is None else min(available, int(camera.n_frames))
    if total < 1:
        msg = (f"start={camera.start} and stride={camera.stride} leave no frame of the "
               f"{n_dump} dumped; lower them")
        raise InvalidParameterError(msg)
    walls = _wall_grains(run, g) if camera.walls == "draw" else None
    truth_parts: list[pd.DataFrame] = []
    steps: list[int] = []

    def frames():
        for n, f in enumerate(render_frames(iter_production(run_dir), g, camera,
                                            truth_out=truth_parts,
                                            velocity_scale=camera.px_per_d * camera.stride
                                            * dump_dt, walls=walls, steps_out=steps)):
            if progress is not None:
                progress(n + 1, total)
            yield f

    import tifffile

    with atomic_output(out, force=force, mode=None, name="movie") as tmp:
        with tifffile.TiffWriter(tmp) as tw:
            n_written = 0
            for f in frames():
                if compress:
                    tw.write(f, compression="zlib")
                else:
                    tw.write(f, contiguous=True)
                n_written += 1
        truth = pd.concat(truth_parts, ignore_index=True)
        with atomic_output(truth_path, force=force, mode=None, name="truth table") as tmpt:
            truth.to_csv(tmpt, index=False, float_format="%.5f",
                         compression="gzip" if truth_path.suffix == ".gz" else None)
    k = camera.px_per_d
    frame_dt = camera.stride * dump_dt
    annular = g.geometry == "annular"
    geometry = {"geometry": g.geometry, "cell": run.kind, "shape": list(g.shape),
                "center_px": list(g.center), "px_per_d": k,
                "grain_diameter_px": k,
                "inner_radius_px": g.inner_radius * k if annular else None,
                "outer_radius_px": g.outer_radius * k if annular else None,
                "inner_radius_d": g.inner_radius, "outer_radius_d": g.outer_radius,
                "gap_d": g.outer_radius - g.inner_radius,
                "frame_interval_tau": frame_dt, "dump_interval_tau": dump_dt,
                "time_unit": run.time_name, "speed_unit": run.speed_name,
                "speed_unit_lj": run.speed_unit,
                "fps_for_speeds": 1.0 / (frame_dt * run.speed_unit),
                "n_frames": n_written,
                "light_direction": [round(float(v), 12) for v in camera.light_direction()],
                "light_azimuth_deg": float(camera.light_azimuth),
                "walls": camera.walls}
    if run.kind == "two_wall":
        geometry.update({"fps_for_speeds_in_c": geometry["fps_for_speeds"],
                         "z_top_d": g.lz - camera.depth, "lz_d": g.lz})
    else:
        geometry.update({"layer": f"grains with >= {camera.min_visible:g} of their disc "
                                  "seen from above", "surface_radius_d": SURFACE_RADIUS})
    if not annular:
        # the polar profile code in the planar limit: a centre far beyond the moving
        # wall's image row, on the side away from the flow
        wall_row = g.center[1]
        geometry.update({"wall_row_px": wall_row, "flow_direction": [1.0, 0.0],
                         "polar_equivalent": {
                             "center_px": [g.center[0] + 0.5 * g.lx * k,
                                           wall_row - PLANAR_RADIUS_PX],
                             "inner_radius_px": PLANAR_RADIUS_PX}})
    depth_note = ("centre below z_top (d)" if run.kind == "two_wall" else
                  "the grain's top below the local free surface, the highest grain top "
                  f"within {SURFACE_RADIUS:g} d (d)")
    notes = {"truth": f"{truth_path.name}: the layer's grains per frame (trackpy schema, px); "
                      f"vx, vy: instantaneous velocities, px/frame; depth: {depth_note}; "
                      "visible: fraction of the disc not hidden; radius in d",
             "inner_radius": ("radius of the inner cylinder's grain centres (the origin of y "
                              "in the run's profiles)" if annular else
                              "inner_radius_d: the moving wall's grain-centre plane (y = 0 "
                              "of the run's profiles), at image row wall_row_px"),
             "speeds": f"profiles with --fps fps_for_speeds give speeds in {run.speed_name}",
             "walls": ("the side walls' glued grains are drawn (lit, z-buffered with the "
                       "flowing grains) where the run's wall motion puts them; they are not "
                       "rows of the truth table" if walls is not None else
                       "only the flowing grains are drawn (--walls none): no wall grain is "
                       "in the picture")}
    if not annular:
        notes["planar"] = ("the flow is along +x (image columns), periodic over the image "
                           "width; 'granshear profiles' (polar) measures it with "
                           "polar_equivalent's centre and inner radius, the planar limit "
                           "(curvature errors < 1e-3 px)")
    write_sidecar(out, command="granshear dem render",
                  parameters={"run": str(run_dir), "camera": asdict(camera),
                              "config": config.as_dict()},
                  diagnostics={"camera_geometry": geometry, "notes": notes,
                               "source_dump": dump.name,
                               **({} if walls is None else {"walls": {
                                   **walls.source,
                                   "first_frame": walls.summary(steps[0]),
                                   "speed_note": "speed: along the flow, d per "
                                                 f"{run.time_name} (LAMMPS units)"}}),
                               "truth_rows": len(truth)}, force=force)
    return {"movie": out, "truth": truth_path, "sidecar": sidecar_path(out),
            "n_frames": n_written, "geometry": geometry}
