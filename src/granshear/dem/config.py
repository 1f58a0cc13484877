r"""Parameters of a sheared DEM cell and the initial packing.

LAMMPS runs in ``lj`` units with the mean grain diameter ``d = 1``, the mass of a
grain of diameter ``d`` ``m = 1`` (solid density ``6/pi``) and the imposed (or
reference) normal stress ``P = 1``; the time unit is then
``tau = (m/(P d))**0.5``.  Speeds are given to and reported by granshear in the
project's grain units ``c = (P/(m rho0))**0.5`` with

.. math:: \rho_0 d^3 = (1 + e)\,\frac{\pi}{3}\,(\rho_c d^3)^2,\qquad
          \rho_c d^3 = 6\phi_c/\pi

(equation of state EOS2); ``phi_c`` is a parameter of the conversion (default
0.637, the model's default), recorded with every result.

Geometry (planar): flow along ``x`` (periodic), gradient along ``y`` (walls),
vorticity along ``z`` (periodic).  Each wall is a hexagonal monolayer of glued
grains of diameter ``d`` whose centres are displaced normally by a uniform
random amount in ``[-roughness, roughness]``.  The bottom wall (type 2) moves at
``U`` along ``x``; the top wall (type 3) is at rest, either free to move along
``y`` under the constant load ``P`` (``mode="pressure"``) or fixed at the gap
``gap`` (``mode="volume"``).  Flow grains are type 1.

Geometry (annular, constant volume only): the axis is ``z`` (periodic, length
``lz``); the inner cylinder of glued grains (type 2, centres at radius
``inner_radius``) rotates at surface speed ``U`` about it inside the outer one
(type 3, radius ``inner_radius + gap``) at rest.  Flow is azimuthal, the gradient
radial.  The flow grains start shrunk on a loose cylindrical lattice and are grown
to their diameters during the first segment (``fix adapt``), which sets the volume
without moving a wall.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from ..errors import InvalidParameterError

__all__ = ["CellConfig", "Packing", "build_packing", "MODES", "GEOMETRIES"]

MODES = ("pressure", "volume")
GEOMETRIES = ("planar", "annular")
DENSITY = 6.0 / math.pi  # solid density giving m = 1 for d = 1

#: largest overlap (d) a grain hitting a wall at the wall's speed may reach
MAX_IMPACT_OVERLAP = 0.5


def check_wall_speed(name: str, speed: float, speed_lammps: float, stiffness: float,
                     unit: str) -> None:
    """Refuse a wall speed at which a grain at rest hit by the wall would overlap it by
    more than :data:`MAX_IMPACT_OVERLAP` d (``v (m/k_n)^0.5``, ``m = 1``): the grains pass
    through each other and the run means nothing ('dem run --speed 1e300' started LAMMPS)."""
    v_max = MAX_IMPACT_OVERLAP * math.sqrt(stiffness)
    if not speed_lammps <= v_max:
        top = v_max * speed / speed_lammps if speed_lammps > 0 else float("nan")
        msg = (f"{name} {speed:.3g} {unit} is too fast for the contact stiffness "
               f"{stiffness:.3g}: a grain hit by the wall would overlap it by "
               f"{speed_lammps / math.sqrt(stiffness):.3g} d (at most {MAX_IMPACT_OVERLAP} "
               f"d); lower --{name.replace('_', '-')} below {top:.3g} or raise --stiffness")
        raise InvalidParameterError(msg)
HEX_ROW = math.sqrt(3.0) / 2.0


@dataclass(frozen=True)
class CellConfig:
    """Everything that defines one DEM run (all in grain units).

    Parameters
    ----------
    n_grains : int
        Number of flowing grains.
    lx, lz : float
        Requested periodic lengths along the flow and the vorticity (d); rounded to fit
        the wall lattice (see :attr:`box`).
    speed : float
        Moving-wall speed ``U`` in units of ``(P/(m rho0))**0.5`` (``P`` the
        reference pressure, ``rho0`` from ``restitution`` and ``phi_c``).
    mode : {"pressure", "volume"}
        Top wall free along ``y`` under the load ``P`` or fixed at ``gap``.
    gap : float or None
        Distance between the walls' mean centre planes (d) at constant volume;
        required for ``mode="volume"``.
    restitution : float
        Normal coefficient of restitution ``e`` in (0, 1] (every pair, exactly, via
        ``damping coeff_restitution``).
    friction : float
        Coulomb contact friction ``mu_c`` (default 0: frictionless).
    polydispersity : float
        Diameters uniform in ``[1 - w, 1 + w]`` (``0 <= w < 0.5``).
    stiffness : float
        Hookean normal stiffness ``k_n/(P d)``; overlaps are ``~ 1/stiffness``.
    steps_per_contact : float
        Binary contact duration over the time step (>= 10).
    body_force : float
        Gravity-like acceleration toward the top (pressure) wall, in units of
        ``P d^2/m`` (force on a grain of mass ``m``).
    roughness : float
        Half-range of the normal offsets of the wall grains (d).
    phi_c : float
        Random close packing fraction used only to convert speeds (``rho0``).
    segment_time, production_time : float
        Length of one equilibration segment and of the production run (``tau``).
    min_segments, max_segments : int
        Equilibration segments run before the steady-state test may pass / at most.
    sample_time : float
        Interval of the wall-stress time series (``tau``).
    frames : int
        Number of per-atom frames dumped during production.
    seed : int
        Seed of the packing and of LAMMPS.
    """

    n_grains: int = 2000
    lx: float = 10.0
    lz: float = 10.0
    speed: float = 0.5
    mode: str = "pressure"
    gap: float | None = None
    restitution: float = 0.9
    friction: float = 0.0
    polydispersity: float = 0.2
    stiffness: float = 1000.0
    steps_per_contact: float = 20.0
    body_force: float = 0.0
    roughness: float = 0.25
    phi_c: float = 0.637
    segment_time: float = 40.0
    production_time: float = 60.0
    min_segments: int = 2
    max_segments: int = 6
    sample_time: float = 0.5
    frames: int = 120
    seed: int = 20011307
    geometry: str = "planar"
    inner_radius: float = 8.0

    def __post_init__(self):
        def bad(name, why):
            msg = f"{name} {why}, got {getattr(self, name)!r}"
            raise InvalidParameterError(msg)

        if int(self.n_grains) != self.n_grains or self.n_grains < 10:
            bad("n_grains", "must be an integer >= 10")
        for name in ("lx", "lz", "stiffness", "segment_time", "production_time",
                     "sample_time", "phi_c"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0:
                bad(name, "must be finite and > 0")
        if self.lx < 4 or self.lz < 4:
            bad("lx" if self.lx < 4 else "lz", "must be >= 4 d (periodic images would interact)")
        if not math.isfinite(self.speed) or self.speed < 0:
            bad("speed", "must be finite and >= 0")
        if not self.stiffness <= 1e12:
            bad("stiffness", "must be at most 1e12 P d (the time step would vanish)")
        check_wall_speed("speed", self.speed, self.speed * self.speed_unit, self.stiffness,
                         "(P/(m rho0))^0.5")
        if self.mode not in MODES:
            bad("mode", f"must be one of {MODES}")
        if self.geometry not in GEOMETRIES:
            bad("geometry", f"must be one of {GEOMETRIES}")
        if self.geometry == "annular":
            if self.mode != "volume":
                bad("mode", "must be 'volume' in the annular geometry (the outer cylinder is "
                    "fixed)")
            if not (math.isfinite(self.inner_radius) and self.inner_radius >= 3):
                bad("inner_radius", "must be >= 3 d")
        if self.mode == "volume":
            if self.gap is None or not math.isfinite(self.gap) or self.gap <= 3:
                bad("gap", "must be given and > 3 d at constant volume (mode='volume')")
        if not (0 < self.restitution <= 1):
            bad("restitution", "must be in (0, 1]")
        if not (0 <= self.friction < 10):
            bad("friction", "must be in [0, 10)")
        if not (0 <= self.polydispersity < 0.5):
            bad("polydispersity", "must be in [0, 0.5)")
        if self.steps_per_contact < 10:
            bad("steps_per_contact", "must be >= 10 (the contact must be resolved)")
        if not math.isfinite(self.body_force) or self.body_force < 0:
            bad("body_force", "must be finite and >= 0 (it points toward the top wall)")
        if not (0 <= self.roughness < 0.5):
            bad("roughness", "must be in [0, 0.5) d (larger offsets open holes in the wall)")
        if self.phi_c >= 0.74:
            bad("phi_c", "must be < 0.74")
        if int(self.min_segments) < 1 or int(self.max_segments) < int(self.min_segments):
            bad("max_segments", "must be >= min_segments >= 1")
        if int(self.frames) < 4:
            bad("frames", "must be >= 4 (block uncertainties need several frames)")

    # ------------------------------------------------------------------ derived
    def with_(self, **changes) -> "CellConfig":
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "CellConfig":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    @property
    def rho0d3(self) -> float:
        """``rho0 d^3`` of the speed unit (EOS2 with ``phi_c``)."""
        rho_c = 6.0 * self.phi_c / math.pi
        return (1.0 + self.restitution) * math.pi / 3.0 * rho_c**2

    @property
    def speed_unit(self) -> float:
        """``c = (P/(m rho0))**0.5`` in LAMMPS units ``(P d/m)**0.5``."""
        return 1.0 / math.sqrt(self.rho0d3)

    @property
    def box(self) -> tuple[float, float, int, int]:
        """``(Lx, Lz, nx, nrows)`` of the hexagonal wall lattice (spacing d).

        Annular: ``Lx`` is the inner circumference ``2 pi R`` and ``nx`` the grains
        per ring of the inner wall.
        """
        nrows = max(4, 2 * round(self.lz / (2 * HEX_ROW)))
        if self.geometry == "annular":
            nx = max(12, round(2 * math.pi * self.inner_radius))
            return 2 * math.pi * self.inner_radius, nrows * HEX_ROW, nx, nrows
        nx = max(4, round(self.lx))
        return float(nx), nrows * HEX_ROW, nx, nrows

    @property
    def area(self) -> float:
        """Area of the moving wall (d^2): ``Lx Lz`` (planar) or ``2 pi R Lz`` (annular)."""
        lx, lz, _, _ = self.box
        return lx * lz

    @property
    def outer_radius(self) -> float:
        return self.inner_radius + float(self.gap or 0.0)

    @property
    def contact_time(self) -> float:
        """Duration of the shortest binary contact (smallest grains), ``tau``."""
        dmin = 1.0 - self.polydispersity
        m_eff = dmin**3 / 2.0
        lne = math.log(self.restitution) if self.restitution < 1 else 0.0
        omega0 = math.sqrt(self.stiffness / m_eff)
        # damped oscillator with restitution e: t_c = pi / omega, omega^2 = omega0^2 - g^2/4
        return math.sqrt(math.pi**2 + lne**2) / omega0

    @property
    def timestep(self) -> float:
        return self.contact_time / self.steps_per_contact

    def steps(self, time: float) -> int:
        """Number of steps covering ``time`` (tau), a multiple of the sample interval."""
        k = self.sample_steps
        return max(k, k * round(time / (k * self.timestep)))

    @property
    def sample_steps(self) -> int:
        return max(1, round(self.sample_time / self.timestep))


@dataclass(frozen=True)
class Packing:
    """Initial configuration: per-grain type, diameter, position (arrays of length N)."""

    types: np.ndarray
    diameters: np.ndarray
    positions: np.ndarray
    box: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    top_y: float
    growth: float = 1.0  # diameters are to be multiplied by this in the first segment

    @property
    def n(self) -> int:
        return len(self.types)


def _wall(nx, nrows, y0, roughness, rng):
    ix, iz = np.meshgrid(np.arange(nx), np.arange(nrows), indexing="ij")
    x = ix + 0.5 * (iz % 2) + 0.25
    z = (iz + 0.5) * HEX_ROW
    y = y0 + rng.uniform(-roughness, roughness, size=x.shape)
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])


def build_packing(config: CellConfig, rng: np.random.Generator) -> Packing:
    """Walls plus flow grains on a loose cubic lattice (no overlaps), for ``read_data``.

    In pressure mode the top wall starts above the grains and falls under the load.
    At constant volume the grains must fit below ``gap`` at the lattice spacing;
    otherwise the run first compacts the cell under ``P`` (see :mod:`.run`).
    Annular: see ``_annular_packing``.
    """
    if config.geometry == "annular":
        return _annular_packing(config, rng)
    lx, lz, nx, nrows = config.box
    w = config.polydispersity
    spacing = 1.0 + w + 0.05
    gx = max(1, math.floor(lx / spacing))
    gz = max(1, math.floor(lz / spacing))
    layers = math.ceil(config.n_grains / (gx * gz))
    y_first = 0.5 + config.roughness + 0.5 * (1 + w) + 0.05
    top = y_first + (layers - 1) * spacing + 0.5 * (1 + w) + config.roughness + 0.55
    iy, ix, iz = np.unravel_index(np.arange(config.n_grains), (layers, gx, gz))
    flow = np.column_stack([(ix + 0.5) * lx / gx, y_first + iy * spacing,
                            (iz + 0.5) * lz / gz])
    d_flow = rng.uniform(1 - w, 1 + w, size=config.n_grains)
    bottom = _wall(nx, nrows, 0.0, config.roughness, rng)
    topw = _wall(nx, nrows, top, config.roughness, rng)
    pos = np.vstack([flow, bottom, topw])
    types = np.concatenate([np.full(len(flow), 1), np.full(len(bottom), 2),
                            np.full(len(topw), 3)])
    diam = np.concatenate([d_flow, np.ones(len(bottom) + len(topw))])
    box = ((0.0, lx), (-1.5, top + 1.5), (0.0, lz))
    return Packing(types, diam, pos, box, top)


def _ring_wall(radius, nrows, roughness, rng):
    n = max(12, round(2 * math.pi * radius))
    it, iz = np.meshgrid(np.arange(n), np.arange(nrows), indexing="ij")
    theta = 2 * math.pi * (it + 0.5 * (iz % 2)) / n
    r = radius + rng.uniform(-roughness, roughness, size=theta.shape)
    z = (iz + 0.5) * HEX_ROW
    return np.column_stack([(r * np.cos(theta)).ravel(), (r * np.sin(theta)).ravel(),
                            z.ravel()])


def _annular_packing(config: CellConfig, rng: np.random.Generator) -> Packing:
    """Two rough cylinders and shrunk flow grains on rings between them.

    The flow grains' diameters are scaled by ``1/growth`` so that they fit on a
    lattice with no overlaps; the first segment grows them back.
    """
    _, lz, _, nrows = config.box
    R, Ro = config.inner_radius, config.outer_radius
    w = config.polydispersity
    clear = 0.5 + config.roughness + 0.05
    for shrink in np.linspace(1.0, 0.4, 61):
        dmax = shrink * (1 + w)
        spacing = dmax + 0.02
        radii = np.arange(R + clear + dmax / 2, Ro - clear - dmax / 2 + 1e-9, spacing)
        nz = math.floor(lz / spacing)
        per_ring = np.floor(2 * math.pi * radii / spacing).astype(int)
        if nz >= 1 and len(radii) and per_ring.sum() * nz >= config.n_grains:
            break
    else:
        msg = (f"{config.n_grains} grains cannot be placed between radii {R:g} and {Ro:g} "
               f"over lz = {lz:.3g} d even shrunk to 0.4 d; enlarge the gap or lz")
        from ..errors import InvalidParameterError

        raise InvalidParameterError(msg)
    sites = []
    for r, n in zip(radii, per_ring):
        theta = 2 * math.pi * (np.arange(n) + rng.uniform()) / n
        for k in range(nz):
            sites.append(np.column_stack([r * np.cos(theta), r * np.sin(theta),
                                          np.full(n, (k + 0.5) * lz / nz)]))
    sites = np.vstack(sites)
    pick = np.sort(rng.choice(len(sites), size=config.n_grains, replace=False))
    flow = sites[pick]
    d_flow = rng.uniform(1 - w, 1 + w, size=config.n_grains) * shrink
    inner = _ring_wall(R, nrows, config.roughness, rng)
    outer = _ring_wall(Ro, nrows, config.roughness, rng)
    pos = np.vstack([flow, inner, outer])
    types = np.concatenate([np.full(len(flow), 1), np.full(len(inner), 2),
                            np.full(len(outer), 3)])
    diam = np.concatenate([d_flow, np.ones(len(inner) + len(outer))])
    L = Ro + 1.5
    return Packing(types, diam, pos, ((-L, L), (-L, L), (0.0, lz)), Ro, growth=1.0 / shrink)
