r"""The experiment's cell in particles: frictional grains under gravity with a free surface.

The Couette cell of Bocquet et al. holds glass beads filled to a height under
gravity, sheared by the rough inner cylinder and watched from the free top
surface.  :class:`GravityCellConfig` describes that cell for LAMMPS and
:func:`gravity_cell_script` writes the input of one segment; the run itself
uses :mod:`granshear.dem.run`'s engine, restart and parsing machinery.

Units (LAMMPS ``lj``): the mean grain diameter ``d = 1``, the mass of a grain
of diameter ``d`` ``m = 1`` (solid density ``rho_s = 6/pi``) and the
acceleration of gravity ``g = 1``; times in ``(d/g)**0.5``, speeds in
``(g d)**0.5``, forces in ``m g``, stresses in ``m g/d^2`` (the lithostatic
pressure at depth ``z`` is ``phi rho_s g z``, ``rho_s g d = 6/pi`` in these
units).  ``gravity`` is the *effective* gravity over ``g``: the experiment's
upward air flow lowers the grains' effective weight, and the paper's
"critical air flow" is a critical ``gravity < 1`` here.

Geometry (``"planar"``): flow along ``x`` (periodic, ``lx``), gradient along
``y`` between two vertical rough walls of glued grains (the moving wall, type 2,
at ``y = 0``; the wall at rest, type 3, at ``y = gap``), gravity along ``-z``,
a rough floor of glued grains (type 4) at ``z = 0`` and a free top surface at
about ``fill_height``.  Curvature is neglected; the vorticity axis is vertical,
as in the experiment.  (``"annular"``): the inner cylinder of radius
``inner_radius`` (type 2) rotates about the vertical ``z`` axis inside the
outer one at rest (type 3) at ``inner_radius + gap``, on a floor ring (type 4).

Contact law: Hookean normal force with the exact coefficient of restitution
``e`` (``damping coeff_restitution``) and a Coulomb tangential force with
history (``linear_history``, ``k_t = 2/7 k_n``, friction ``mu_p``), the same
law as ``granshear.dem.script._contact``.  The normal stiffness defaults to
the value keeping the mean overlap at the floor at ``overlap_target`` diameters
(:attr:`GravityCellConfig.stiffness_value`); the largest overlap is measured
from the dumps and recorded.

Drive (``"speed"``): the moving wall at the imposed speed ``speed``.
(``"spring"``): the moving wall is a rigid body free to slide along the flow,
pulled by a spring of stiffness ``spring_stiffness`` (``m g/d`` per ``d^2`` of
wall, i.e. per unit wall area as in :mod:`granshear.dynamics`) whose far end
moves at ``drive_speed``; its velocity is the signal of stick-slip.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from ..errors import InvalidParameterError
from .config import DENSITY, HEX_ROW, Packing, check_wall_speed
from .script import contact_lines, data_file

__all__ = ["GravityCellConfig", "build_gravity_packing", "gravity_cell_script",
           "GRAVITY_SERIES_COLUMNS", "GRAVITY_DUMP_COLUMNS", "STRESS_DUMP_COLUMNS",
           "FULL_EXPERIMENT", "WALL_FRAMES_COLUMNS", "dump_columns", "wall_frames_name"]

GEOMETRIES = ("planar", "annular")
DRIVES = ("speed", "spring")
KINDS = ("settle", "shear", "production")
#: packing fraction assumed to size the grain count from the filled height
FILL_PHI = 0.60
#: largest cell the configuration accepts (days of LAMMPS on a workstation beyond)
MAX_GRAINS = 2_000_000
GRAVITY_SERIES_COLUMNS = ("step", "f_shear", "f_normal", "v_wall", "x_wall", "f_spring",
                          "kinetic", "z_top")
GRAVITY_DUMP_COLUMNS = ("id", "type", "radius", "x", "y", "z", "vx", "vy", "vz")
#: per-atom contact (pair) stress times volume, LAMMPS ``compute stress/atom NULL pair``
#: (xx, yy, zz, xy, xz, yz; ``m g d``, sign: tension positive); dumped with ``dump_stress``
STRESS_DUMP_COLUMNS = tuple(f"c_sa[{i}]" for i in range(1, 7))
#: the planar moving wall at each production dump step (``wall_frames_<k>.txt``): its
#: centre of mass along the flow (d) and speed ((g d)^1/2), instantaneous, to 17 digits
WALL_FRAMES_COLUMNS = ("step", "x_wall", "v_wall")


def wall_frames_name(index: int) -> str:
    """The file of segment ``index``'s instantaneous wall record (planar production)."""
    return f"wall_frames_{index}.txt"

#: the experiment's cell (Bocquet et al.: inner radius 51 mm, gap 12 mm, beads of
#: 0.55-0.95 mm, granshear's GLASS_BEADS filled height 30 mm), in grain diameters
FULL_EXPERIMENT = {"geometry": "annular", "inner_radius": 68.0, "gap": 16.0,
                   "fill_height": 40.0}


@dataclass(frozen=True)
class GravityCellConfig:
    """Everything that defines one gravity-cell run (units: ``d = m = g = 1``).

    Parameters
    ----------
    geometry : {"planar", "annular"}
    lx : float
        Periodic length along the flow (planar), d.
    gap : float
        Distance between the walls' grain-centre planes (d); the experiment's 16 d.
    fill_height : float
        Filled height of the grains (d); sets the number of grains at packing
        fraction 0.60.
    inner_radius : float
        Radius of the moving inner cylinder (annular), d; the experiment's 68 d.
    friction : float
        Coulomb friction ``mu_p`` of grain-grain and grain-wall contacts (glass ~0.2).
    restitution : float
        Normal coefficient of restitution ``e`` in (0, 1].
    polydispersity : float
        Diameters uniform in ``[1 - w, 1 + w]``.
    stiffness : float or None
        Normal stiffness ``k_n`` in ``m g/d``; default from ``overlap_target``.
    overlap_target : float
        Mean overlap (d) at the floor that sets the default stiffness.  The
        default 6e-5 keeps the *largest* overlap below 1e-3 d in a sheared cell
        at wall speeds up to 0.5 (g d)^1/2: measured in a 264-grain cell at
        U = 0.5, the largest overlap of the last frame is 2.6e-3 d at 5e-4 and
        1.07e-3 d at 1e-4 (it falls as about ``k_n^-0.56``).
    steps_per_contact : float
        Binary contact duration over the time step (>= 10).
    roughness : float
        Half-range of the random offsets of the wall grains (d).
    gravity : float
        Effective gravity over ``g`` (the air flow lowers it), in (0, 1].
    drive : {"speed", "spring"}
    speed : float
        Moving-wall speed (``drive="speed"``), ``(g d)**0.5``.
    drive_speed : float
        Speed of the spring's far end (``drive="spring"``), ``(g d)**0.5``.
    spring_stiffness : float
        Spring stiffness per unit wall area, ``m g/d^3`` (force per displacement
        per ``d^2`` of moving wall).
    settle_time, segment_time, production_time, sample_time : float
        Pouring-and-settling time, one shear segment, the production run, the
        wall time-series interval, all in ``(d/g)**0.5``.
    min_segments, max_segments : int
        Shear segments before the steady-state test may pass / at most.
    frames : int
        Per-atom frames dumped during production.
    dump_stress : bool
        Add each grain's contact stress (``compute stress/atom NULL pair``,
        ``STRESS_DUMP_COLUMNS``) to the production dumps, for the measured
        stress and fluidity fields (:mod:`granshear.dem.fluidity`).
    seed : int
    """

    geometry: str = "planar"
    lx: float = 20.0
    gap: float = 16.0
    fill_height: float = 20.0
    inner_radius: float = 68.0
    friction: float = 0.2
    restitution: float = 0.9
    polydispersity: float = 0.2
    stiffness: float | None = None
    overlap_target: float = 6e-5
    steps_per_contact: float = 20.0
    roughness: float = 0.25
    gravity: float = 1.0
    drive: str = "speed"
    speed: float = 1.0
    drive_speed: float = 0.1
    spring_stiffness: float = 1.0
    settle_time: float = 20.0
    segment_time: float = 50.0
    production_time: float = 50.0
    sample_time: float = 0.1
    min_segments: int = 2
    max_segments: int = 6
    frames: int = 100
    dump_stress: bool = False
    seed: int = 20011307

    def __post_init__(self):
        def bad(name, why):
            raise InvalidParameterError(f"{name} {why}, got {getattr(self, name)!r}")

        if self.geometry not in GEOMETRIES:
            bad("geometry", f"must be one of {GEOMETRIES}")
        if self.drive not in DRIVES:
            bad("drive", f"must be one of {DRIVES}")
        if self.drive == "spring" and self.geometry == "annular":
            bad("drive", "'spring' is implemented for the planar cell only (the annular wall "
                "would need a rotating rigid body); use geometry='planar' or drive='speed'")
        for name in ("lx", "gap", "fill_height", "inner_radius", "overlap_target",
                     "settle_time", "segment_time", "production_time", "sample_time",
                     "spring_stiffness"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, "must be finite and > 0")
        if self.lx < 4:
            bad("lx", "must be >= 4 d (periodic images would interact)")
        if self.gap < 3:
            bad("gap", "must be >= 3 d")
        if self.fill_height < 3:
            bad("fill_height", "must be >= 3 d")
        if self.geometry == "annular" and self.inner_radius < 3:
            bad("inner_radius", "must be >= 3 d")
        if not (0 <= self.friction < 10):
            bad("friction", "must be in [0, 10) (glass beads: about 0.2)")
        if not (0 < self.restitution <= 1):
            bad("restitution", "must be in (0, 1]")
        if not (0 <= self.polydispersity < 0.5):
            bad("polydispersity", "must be in [0, 0.5)")
        if self.stiffness is not None and not (math.isfinite(self.stiffness)
                                               and self.stiffness > 0):
            bad("stiffness", "must be finite and > 0 (or None for the default)")
        if self.stiffness is not None and not self.stiffness <= 1e12:
            bad("stiffness", "must be at most 1e12 m g/d (the time step would vanish)")
        if not (self.overlap_target < 0.05):
            bad("overlap_target", "must be < 0.05 d (grains must stay hard)")
        if self.steps_per_contact < 10:
            bad("steps_per_contact", "must be >= 10 (the contact must be resolved)")
        if not (0 <= self.roughness < 0.5):
            bad("roughness", "must be in [0, 0.5) d")
        if self.n_grains > MAX_GRAINS:  # a typo such as --gap 1e9 would hang in the setup
            raise InvalidParameterError(
                f"the cell would hold {self.n_grains:.3g} grains, more than {MAX_GRAINS:.0e} "
                f"(lx = {self.lx:g}, gap = {self.gap:g}, fill_height = {self.fill_height:g} d"
                + (f", inner_radius = {self.inner_radius:g} d" if self.geometry == "annular"
                   else "")
                + "): make the cell smaller")
        if not (0 < self.gravity <= 1):
            bad("gravity", "must be in (0, 1] (effective gravity over g)")
        for name in ("speed", "drive_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                bad(name, "must be finite and >= 0")
            k = self.stiffness_value
            if math.isfinite(k) and k > 0:
                check_wall_speed(name, v, v, k, "(g d)^0.5")
        if int(self.min_segments) < 1 or int(self.max_segments) < int(self.min_segments):
            bad("max_segments", "must be >= min_segments >= 1")
        if int(self.frames) < 4:
            bad("frames", "must be >= 4")

    # ------------------------------------------------------------------ derived
    def with_(self, **changes) -> GravityCellConfig:
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> GravityCellConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    @property
    def mean_volume(self) -> float:
        """Mean grain volume ``pi/6 <d^3>``, ``<d^3> = 1 + w^2`` for the uniform law."""
        return math.pi / 6.0 * (1.0 + self.polydispersity**2)

    @property
    def lz_walls(self) -> float:
        """Height of the glued walls (d): the filled height plus room for dilation."""
        return self.fill_height + 4.0

    @property
    def cross_section(self) -> float:
        """Horizontal area open to the grains (d^2)."""
        inner = self.gap - 1.0  # between the wall grains' surfaces
        if self.geometry == "annular":
            r0, r1 = self.inner_radius + 0.5, self.inner_radius + self.gap - 0.5
            return math.pi * (r1**2 - r0**2)
        return self.lx_lattice * inner

    @property
    def lx_lattice(self) -> float:
        return float(max(4, round(self.lx)))

    @property
    def n_grains(self) -> int:
        """Flowing grains filling ``fill_height`` at packing fraction 0.60."""
        return int(round(FILL_PHI * self.cross_section * self.fill_height / self.mean_volume))

    @property
    def wall_area(self) -> float:
        """Area of the moving wall below the filled height (d^2)."""
        length = (2 * math.pi * self.inner_radius if self.geometry == "annular"
                  else self.lx_lattice)
        return length * self.fill_height

    @property
    def floor_pressure(self) -> float:
        """Lithostatic pressure at the floor, ``phi rho_s g_eff h`` (``m g/d^2``)."""
        return FILL_PHI * DENSITY * self.gravity * self.fill_height

    @property
    def stiffness_value(self) -> float:
        """``k_n``: given, or ``P_floor d / overlap_target`` (mean contact force ``~P d^2``)."""
        if self.stiffness is not None:
            return float(self.stiffness)
        return self.floor_pressure / self.overlap_target

    @property
    def contact_time(self) -> float:
        """Duration of the shortest binary contact (smallest grains)."""
        dmin = 1.0 - self.polydispersity
        m_eff = dmin**3 / 2.0
        lne = math.log(self.restitution) if self.restitution < 1 else 0.0
        return math.sqrt(math.pi**2 + lne**2) / math.sqrt(self.stiffness_value / m_eff)

    @property
    def timestep(self) -> float:
        return self.contact_time / self.steps_per_contact

    @property
    def sample_steps(self) -> int:
        return max(1, round(self.sample_time / self.timestep))

    def steps(self, time: float) -> int:
        k = self.sample_steps
        return max(k, k * round(time / (k * self.timestep)))

    @property
    def spring_total(self) -> float:
        """Spring stiffness of the whole wall, ``spring_stiffness * wall_area`` (``m g/d``)."""
        return self.spring_stiffness * self.wall_area

    def contact_model(self) -> dict:
        """The contact law and its numbers (recorded in every sidecar)."""
        kn = self.stiffness_value
        return {"normal": "hooke", "k_n": kn, "restitution": self.restitution,
                "damping": "coeff_restitution",
                "tangential": "linear_history" if self.friction > 0 else "none",
                "k_t": 2.0 / 7.0 * kn if self.friction > 0 else 0.0,
                "mu_p": self.friction, "timestep": self.timestep,
                "contact_time": self.contact_time,
                "expected_mean_overlap_at_floor": self.floor_pressure / kn}


# ---------------------------------------------------------------- packing
def _planar_lattice(config, spacing):
    gx = max(1, math.floor(config.lx_lattice / spacing))
    gy = max(1, math.floor((config.gap - 1.0 - 2 * config.roughness - 0.1) / spacing))
    return gx, gy


def _annular_lattice(config, spacing):
    R, Ro = config.inner_radius, config.inner_radius + config.gap
    radii = np.arange(R + 0.5 + config.roughness + 0.5 * spacing,
                      Ro - 0.5 - config.roughness - 0.5 * spacing + 1e-9, spacing)
    per_ring = np.floor(2 * math.pi * radii / spacing).astype(int)
    if per_ring.sum() < 1:
        raise InvalidParameterError(f"gap {config.gap:g} d leaves no room for grains")
    return radii, per_ring


def wall_layers(config: GravityCellConfig) -> int:
    """Layers of the loose initial lattice (its height sets the walls' height)."""
    spacing = 1.0 + config.polydispersity + 0.05
    if config.geometry == "planar":
        gx, gy = _planar_lattice(config, spacing)
        per_layer = gx * gy
    else:
        per_layer = int(_annular_lattice(config, spacing)[1].sum())
    return math.ceil(config.n_grains / per_layer)


def _sheet(nu, nv, u0, v0, rng, roughness):
    """Hexagonal sheet of unit grains in the (u, v) plane with normal offsets."""
    iu, iv = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u = u0 + iu + 0.5 * (iv % 2) + 0.25
    v = v0 + (iv + 0.5) * HEX_ROW
    w = rng.uniform(-roughness, roughness, size=u.shape)
    return u.ravel(), v.ravel(), w.ravel()


def build_gravity_packing(config: GravityCellConfig, rng: np.random.Generator) -> Packing:
    """Walls, floor and the flowing grains on a loose lattice above the floor.

    The grains start on a cubic lattice of spacing ``1 + w + 0.05`` (no overlaps),
    as tall as needed, and are poured (settled under gravity) in the first segment.
    """
    w = config.polydispersity
    spacing = 1.0 + w + 0.05
    n = config.n_grains
    z_first = 0.5 + config.roughness + 0.5 * spacing + 0.1
    # the walls stand above the loose lattice, so no grain can leave the cell while poured
    zw = max(config.lz_walls, z_first + (wall_layers(config) - 1) * spacing + 1.5)
    nrows = int(math.ceil(zw / HEX_ROW))
    if config.geometry == "planar":
        lx = config.lx_lattice
        nx = int(lx)
        # walls: rows from the floor plane up (no hole in the corners)
        u, v, off = _sheet(nx, nrows, 0.0, -0.5 * HEX_ROW, rng, config.roughness)
        moving = np.column_stack([u, off, v])
        u, v, off = _sheet(nx, nrows, 0.0, -0.5 * HEX_ROW, rng, config.roughness)
        rest = np.column_stack([u, config.gap + off, v])
        # floor between the walls: rows across the gap at most HEX_ROW apart, offsets along z
        ny = max(2, int(math.ceil((config.gap - 1.5) / HEX_ROW)) + 1)
        iu, iv = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        floor = np.column_stack([(iu + 0.5 * (iv % 2) + 0.25).ravel(),
                                 np.linspace(0.75, config.gap - 0.75, ny)[iv.ravel()],
                                 rng.uniform(-config.roughness, config.roughness,
                                             size=iu.size)])
        gx, gy = _planar_lattice(config, spacing)
        layers = math.ceil(n / (gx * gy))
        iz, ix, iy = np.unravel_index(np.arange(n), (layers, gx, gy))
        y_lo = 0.5 + config.roughness + 0.5 * spacing
        flow = np.column_stack([(ix + 0.5) * lx / gx, y_lo + iy * spacing,
                                z_first + iz * spacing])
        top = float(flow[:, 2].max()) + 2.0
        box = ((0.0, lx), (-1.5, config.gap + 1.5),
               (-1.5, max(top, zw) + 2.0))
    else:
        R, Ro = config.inner_radius, config.inner_radius + config.gap

        def ring(radius):
            nt = max(12, round(2 * math.pi * radius))
            it, iz = np.meshgrid(np.arange(nt), np.arange(nrows), indexing="ij")
            th = 2 * math.pi * (it + 0.5 * (iz % 2)) / nt
            r = radius + rng.uniform(-config.roughness, config.roughness, size=th.shape)
            return np.column_stack([(r * np.cos(th)).ravel(), (r * np.sin(th)).ravel(),
                                    (iz * HEX_ROW).ravel()])
        moving, rest = ring(R), ring(Ro)
        fl = []
        nring = max(2, int(math.ceil((config.gap - 1.5) / HEX_ROW)) + 1)
        for r in np.linspace(R + 0.75, Ro - 0.75, nring):
            nt = max(6, math.floor(2 * math.pi * r))
            th = 2 * math.pi * (np.arange(nt) + rng.uniform()) / nt
            fl.append(np.column_stack([r * np.cos(th), r * np.sin(th),
                                       rng.uniform(-config.roughness, config.roughness,
                                                   size=nt)]))
        floor = np.vstack(fl)
        radii, per_ring = _annular_lattice(config, spacing)
        layers = math.ceil(n / int(per_ring.sum()))
        sites = []
        for k in range(layers):
            z = z_first + k * spacing
            for r, m in zip(radii, per_ring):
                th = 2 * math.pi * (np.arange(m) + rng.uniform()) / m
                sites.append(np.column_stack([r * np.cos(th), r * np.sin(th),
                                              np.full(m, z)]))
        flow = np.vstack(sites)[:n]
        top = float(flow[:, 2].max()) + 2.0
        L = Ro + 1.5
        box = ((-L, L), (-L, L), (-1.5, max(top, zw) + 2.0))
    d_flow = rng.uniform(1 - w, 1 + w, size=n)
    pos = np.vstack([flow, moving, rest, floor])
    types = np.concatenate([np.full(n, 1), np.full(len(moving), 2), np.full(len(rest), 3),
                            np.full(len(floor), 4)])
    diam = np.concatenate([d_flow, np.ones(len(moving) + len(rest) + len(floor))])
    return Packing(types, diam, pos, box, top)


def gravity_data_file(packing: Packing) -> str:
    """``read_data`` text with four atom types (flow, moving wall, wall at rest, floor)."""
    return data_file(packing, n_types=4,
                     title="granshear gravity cell (d = m = g = 1, lj units)")


# ---------------------------------------------------------------- scripts
def dump_columns(config: GravityCellConfig) -> tuple[str, ...]:
    """Per-atom columns of the production dumps of ``config``."""
    return GRAVITY_DUMP_COLUMNS + (STRESS_DUMP_COLUMNS if config.dump_stress else ())


def _contact(config: GravityCellConfig) -> str:
    return contact_lines(config.stiffness_value, config.restitution, config.friction)


def gravity_cell_script(config: GravityCellConfig, *, index: int, kind: str, steps: int,
                        start: str, lammps_seed: int, dump_every: int = 0,
                        processors: tuple[int, int, int] | None = None,
                        spring_anchor: tuple[float, float] | None = None) -> str:
    """Input script of one segment (``kind``: settle, shear or production).

    Spring drive: the spring's far end is at ``x_0 + V (t - t_0)``, with ``(x_0, t_0)``
    the wall's position and the time at the start of the first driven segment.  That
    segment (``spring_anchor=None``) writes them to ``spring_anchor.txt``; every later
    segment must be given them (``spring_anchor=(x_0, t_0)``), or the spring would be
    relaxed again at each segment's start.

    ``settle``: walls at rest, the grains poured under gravity.  ``shear`` and
    ``production``: the moving wall driven (``config.drive``); production adds
    per-atom dumps.  Writes ``walls_<index>.dat`` (``GRAVITY_SERIES_COLUMNS``: the
    moving wall's shear and normal contact forces, its velocity and position along
    the flow, the spring force, the kinetic energy per grain and the surface
    height) and ``seg_<index>.restart``; a planar production also writes
    ``wall_frames_<index>.txt`` (``WALL_FRAMES_COLUMNS``: the moving wall's instantaneous
    ``xcm`` and ``vcm`` along the flow at every dump step, which the renderer takes for
    the wall's position there, :mod:`granshear.dem.walls`).
    """
    if kind not in KINDS:
        raise InvalidParameterError(f"kind must be one of {KINDS}, got {kind!r}")
    annular = config.geometry == "annular"
    dt = config.timestep
    k = config.sample_steps
    thermo = max(k, steps // 20 // k * k)
    read = f"read_data {start}" if start.endswith(".data") else f"read_restart {start}"
    g = config.gravity
    out = [
        f"# granshear gravity cell, segment {index} ({kind}), written by granshear.dem",
        "units lj", "atom_style sphere", "dimension 3",
        "boundary f f m" if annular else "boundary p f m",
        "comm_modify vel yes",
        *([f"processors {processors[0]} {processors[1]} {processors[2]}"] if processors
          else []),
        read,
        _contact(config).rstrip(),
        "neighbor 0.3 bin",
        "neigh_modify delay 0 every 1 check yes exclude type 2 2 exclude type 3 3 "
        "exclude type 4 4 exclude type 2 3 exclude type 2 4 exclude type 3 4",
        "group flow type 1", "group moving type 2", "group rest type 3", "group floor type 4",
        f"timestep {dt:.10g}",
        "fix integrate flow nve/sphere",
        f"fix weight flow gravity {g:.10g} vector 0.0 0.0 -1.0",
        "fix hold_rest rest move linear 0.0 0.0 0.0",
        "fix hold_floor floor move linear 0.0 0.0 0.0",
    ]
    if index == 0:
        out.append(f"velocity flow create 0.001 {lammps_seed} dist gaussian mom yes")
    if annular:
        # shear force = torque / R along the flow; normal force = radial force on the wall
        R = config.inner_radius
        out += ["variable rr atom sqrt(x*x+y*y)",
                "variable tq atom x*fy-y*fx",
                "variable fr atom (x*fx+y*fy)/v_rr",
                "compute fw moving reduce sum v_tq v_fr",
                f"variable fsh equal -c_fw[1]/{R:.10g}",
                "variable fno equal -c_fw[2]",
                "variable vt atom (x*vy-y*vx)/v_rr",
                "compute vw moving reduce ave v_vt",
                "variable vwall equal c_vw",
                "variable xwall equal 0.0"]
    else:
        out += ["compute fw moving reduce sum fx fy",
                "variable fsh equal -c_fw[1]",
                "variable fno equal -c_fw[2]",
                "variable vwall equal vcm(moving,x)",
                "variable xwall equal xcm(moving,x)"]
    spring = kind != "settle" and config.drive == "spring"
    if kind == "settle":
        out.append("fix hold_moving moving move linear 0.0 0.0 0.0")
        out.append("variable fspr equal 0.0")
    elif not spring:
        U = config.speed
        if annular:
            period = 2 * math.pi * config.inner_radius / U if U > 0 else 1e30
            out.append(f"fix drive moving move rotate 0.0 0.0 0.0 0.0 0.0 1.0 {period:.10g}")
        else:
            out.append(f"fix drive moving move linear {U:.10g} 0.0 0.0")
        out.append("variable fspr equal 0.0")
    else:
        if annular:
            raise InvalidParameterError(
                "drive='spring' is implemented for the planar cell (the annular wall would "
                "need a rotating rigid body); use geometry='planar'")
        # the wall's contact force is recorded from the per-atom forces minus the spring
        K, V = config.spring_total, config.drive_speed
        if spring_anchor is None:
            out += ["run 0 post no",  # makes the wall's position current for $(...) below
                    "variable xstart equal $(xcm(moving,x))",
                    "variable t0 equal $(time)",
                    'print "${xstart} ${t0}" file spring_anchor.txt screen no']
        else:
            x0, t0 = (float(a) for a in spring_anchor)
            out += [f"variable xstart equal {x0:.17g}", f"variable t0 equal {t0:.17g}"]
        out += [f"variable fspr equal {K:.10g}*(v_xstart+{V:.10g}*(time-v_t0)-xcm(moving,x))",
                "variable fatom equal v_fspr/count(moving)",
                "fix spring moving addforce v_fatom 0.0 0.0",
                "fix wall moving rigid single force * on off off torque * off off off",
                "variable fsh equal -(c_fw[1]-v_fspr)"]
    out += [
        "compute ke flow ke",
        "compute ztop flow reduce max z",
        "variable kin equal c_ke/count(flow)",
        "variable zt equal c_ztop",
        f"fix series all ave/time 1 {k} {k} v_fsh v_fno v_vwall v_xwall v_fspr v_kin v_zt "
        f"file walls_{index}.dat",
        f"thermo {thermo}",
        "thermo_style custom step time v_fsh v_fno v_vwall v_kin v_zt cpu",
        "thermo_modify norm no flush yes lost error",
    ]
    if kind == "production" and dump_every > 0:
        if config.dump_stress:
            # the kinetic part is added from the velocity fluctuations in the reduction:
            # LAMMPS' ke term would count the mean flow m V^2 as a stress
            out.append("compute sa flow stress/atom NULL pair")
        out += [f"dump frames flow custom {dump_every} dump_{index}.txt "
                + " ".join(dump_columns(config)),
                "dump_modify frames sort id format float %.7g"]
        if not annular:
            # the moving wall's own position and speed at the dump's steps, to the last
            # bit (the series holds window means, which a driven spring wall outruns)
            out.append(f"fix wall_frames all print {dump_every} "
                       '"$(step) $(xcm(moving,x):%.17g) $(vcm(moving,x):%.17g)" '
                       f"file {wall_frames_name(index)} screen no "
                       f'title "# {" ".join(WALL_FRAMES_COLUMNS)}"')
    out.append(f"run {steps}")
    out.append(f"write_restart seg_{index}.restart")
    return "\n".join(out) + "\n"
