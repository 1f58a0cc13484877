"""The one place where laboratory units become grain units.

The model works in grain units: lengths in grain diameters ``d``, masses in
grain masses ``m``, stresses in units of the pressure ``P`` and speeds in units
of ``(P / (m rho0))**0.5``.  The measurement works in grain diameters and
frames (or seconds).  Everything that arrives in mm, px, Hz or fps is converted
here, once, at the entry point.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .errors import InvalidParameterError

__all__ = ["Calibration", "Apparatus", "GLASS_BEADS", "require_positive", "require_in_range",
           "LABORATORY_RANGES", "length_to_m", "LENGTH_UNITS_M", "check_time_unit",
           "speed_unit_of", "rate_unit_of"]


def require_positive(value: float, name: str, hint: str = "") -> float:
    """Return ``float(value)`` or raise naming ``name`` if it is not finite and > 0."""
    return _finite_sign(value, name, hint, zero_ok=False)


def _finite_sign(value, name: str, hint: str, *, zero_ok: bool) -> float:
    """``float(value)`` if finite and > 0 (``zero_ok``: >= 0), else the error naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        msg = f"{name} must be a number, got {value!r}"
        raise InvalidParameterError(msg) from None
    if not (math.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
        msg = (f"{name} must be finite and {'>=' if zero_ok else '>'} 0, got "
               f"{value!r}{'; ' + hint if hint else ''}")
        raise InvalidParameterError(msg)
    return v


#: (lowest, highest) accepted SI value of each kind of apparatus number: far beyond any
#: laboratory cell on both sides, so that a value outside is a unit mistake (millimetres
#: given as metres, or twice converted) and the stress, speed and time arithmetic can
#: neither overflow nor underflow.  ``granshear force`` and ``granshear dynamics`` share it.
LABORATORY_RANGES = {
    "m": (1e-6, 1e3),            # lengths: a micron to a kilometre
    "N/m": (1e-6, 1e12),         # spring constants
    "Hz": (1e-9, 1e6),           # motor rates: one turn in 30 years to a megahertz
    "kg m^2": (1e-12, 1e6),      # moments of inertia
    "N m s": (0.0, 1e6),         # bearing damping (0 allowed: none)
    "Pa": (1e-6, 1e9),           # granular pressures
    "kg/m^3": (1.0, 1e5),        # grain densities
    "m/s^2": (1e-6, 1e3),        # gravity
    "frames/s": (1e-6, 1e9),     # camera frame rates: one frame in 11 days to 1e9 fps
    "px/mm": (1e-6, 1e6),        # image scales
}


def require_in_range(value: float, name: str, unit: str, hint: str = "") -> float:
    """Return ``float(value)`` if it is finite, > 0 and inside ``LABORATORY_RANGES[unit]``.

    Raises :class:`InvalidParameterError` naming ``name``, the value, the bound it
    crosses and ``hint`` (which flag to fix).  The damping range starts at 0 and
    admits 0.
    """
    lower, upper = LABORATORY_RANGES[unit]
    v = _finite_sign(value, name, hint, zero_ok=lower == 0.0)
    tail = f"; check its unit{'; ' + hint if hint else ''}"
    if v > upper:
        msg = f"{name} = {v:g} {unit} is beyond {upper:g} {unit}, no laboratory cell's{tail}"
        raise InvalidParameterError(msg)
    if v < lower and v != 0.0:
        msg = f"{name} = {v:g} {unit} is below {lower:g} {unit}, no laboratory cell's{tail}"
        raise InvalidParameterError(msg)
    return v


#: metres per unit of the length units accepted from laboratory files
LENGTH_UNITS_M = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6}


def length_to_m(value, unit: str):
    """Convert a length (or array) given in ``unit`` (m, mm, um) to metres."""
    try:
        factor = LENGTH_UNITS_M[unit]
    except KeyError:
        msg = f"length unit must be one of {sorted(LENGTH_UNITS_M)}, got {unit!r}"
        raise InvalidParameterError(msg) from None
    return value * factor


#: a time unit's name: a word (s, ms, min, tau, tau_c), or d/<word> (d/c: speeds in c)
_TIME_UNIT = re.compile(r"(d/)?[A-Za-z][A-Za-z0-9_]*")


def check_time_unit(name, what: str = "fps_time_unit") -> str:
    """``name`` if it names a time unit (``s``, ``ms``, ``tau``, ``d/c``), else an error."""
    if not isinstance(name, str) or not _TIME_UNIT.fullmatch(name) or name in (
            "frame", "d/frame", "d"):
        msg = (f"{what} must name the time unit the frame rate counts frames in: a word "
               "(s, ms, min, tau) or d/<speed scale> (d/c: speeds in c, a simulation's "
               f"movie); got {name!r}")
        raise InvalidParameterError(msg)
    return name


def speed_unit_of(time_unit: str) -> str:
    """Speed unit of lengths in d over ``time_unit``: ``d/s``; ``c`` for ``d/c``."""
    return time_unit[2:] if time_unit.startswith("d/") else f"d/{time_unit}"


def rate_unit_of(time_unit: str) -> str:
    """Rate unit for ``time_unit``: ``1/s``; ``c/d`` for ``d/c``."""
    return f"{time_unit[2:]}/d" if time_unit.startswith("d/") else f"1/{time_unit}"


#: the speed columns of a profiles table (d/frame, or d/s with ``fps``)
SPEED_COLUMNS = ("v", "v_err", "dv_par", "dv_par_err", "dv_perp", "dv_perp_err")


@dataclass(frozen=True)
class Calibration:
    """Camera calibration: pixels per grain diameter and frames per second.

    Parameters
    ----------
    grain_diameter_px : float
        Mean grain diameter in pixels (``d`` in px).
    fps : float or None
        Frame rate, frames per ``fps_time_unit``; ``None`` keeps time in frames.
    px_per_mm : float or None
        Image scale, needed only to convert lengths given in mm (:meth:`mm_to_px`).
    fps_time_unit : str
        The time unit ``fps`` counts frames in (default ``"s"``): a name such as
        ``"ms"`` or ``"tau"``, or ``"d/c"`` (a grain diameter over a speed scale
        ``c``, in which speeds are in ``c`` and rates in ``c/d``; a simulation's
        movie).  Only a label: it names the unit of every output.
    """

    grain_diameter_px: float
    fps: float | None = None
    px_per_mm: float | None = None
    fps_time_unit: str = "s"

    def __post_init__(self):
        require_positive(self.grain_diameter_px, "grain_diameter_px",
                         "give the grain diameter in pixels (--grain-diameter)")
        if self.fps is not None:
            require_in_range(self.fps, "fps", "frames/s",
                             "give the frame rate in frames per second (--fps)")
        if self.px_per_mm is not None:
            require_in_range(self.px_per_mm, "px_per_mm", "px/mm",
                             "give the image scale in px per mm (--px-per-mm)")
        check_time_unit(self.fps_time_unit)

    @classmethod
    def from_mm(cls, grain_diameter_mm: float, px_per_mm: float,
                fps: float | None = None) -> Calibration:
        """Calibration from the grain diameter in mm and the image scale in px/mm."""
        d = require_positive(grain_diameter_mm, "grain_diameter_mm")
        s = require_positive(px_per_mm, "px_per_mm")
        return cls(grain_diameter_px=d * s, fps=fps, px_per_mm=s)

    def mm_to_px(self, length_mm):
        """Convert a length (or array) from mm to pixels (needs ``px_per_mm``)."""
        if self.px_per_mm is None:
            msg = "px_per_mm is needed to convert mm to px; give the camera scale"
            raise InvalidParameterError(msg)
        return length_mm * self.px_per_mm

    def px_to_d(self, length_px):
        """Convert a length (or array) from pixels to grain diameters."""
        return length_px / self.grain_diameter_px

    def per_frame_to_output(self, speed_d_per_frame):
        """Speeds in d/frame -> d/s when ``fps`` is set, else unchanged."""
        return speed_d_per_frame if self.fps is None else speed_d_per_frame * self.fps

    @property
    def time_unit(self) -> str:
        """The output's time unit: ``"frame"`` without ``fps``, else ``fps_time_unit``."""
        return "frame" if self.fps is None else self.fps_time_unit

    @property
    def speed_unit(self) -> str:
        """The output's speed unit: ``d/<time unit>``, or ``c`` when the time unit is ``d/c``."""
        return speed_unit_of(self.time_unit)

    @property
    def rate_unit(self) -> str:
        """The output's shear-rate unit: ``1/<time unit>``, or ``c/d`` for ``d/c``."""
        return rate_unit_of(self.time_unit)

    @property
    def mm_per_d(self) -> float | None:
        """Grain diameter in mm (``grain_diameter_px / px_per_mm``), or ``None``."""
        return None if self.px_per_mm is None else self.grain_diameter_px / self.px_per_mm

    def conversion(self) -> dict:
        """What the tables' units are and how they convert to mm (for the sidecar)."""
        mm = self.mm_per_d
        return {"grain_diameter_px": self.grain_diameter_px, "px_per_mm": self.px_per_mm,
                "grain_diameter_mm": mm, "fps": self.fps,
                "time_unit": self.time_unit, "length_unit": "d",
                "speed_unit": self.speed_unit,
                "physical_speed_unit": None if mm is None else self._physical()[1],
                "mm_per_d": mm}

    def _physical(self) -> tuple[str, str]:
        """The mm speed columns' suffix and unit (``_mm_s``, ``mm/s`` with fps in s)."""
        t = self.time_unit
        if t in ("s", "frame"):
            return f"_mm_{t}", f"mm/{t}"
        return "_mm_per_" + re.sub(r"\W", "_", t), f"mm/({t})" if "/" in t else f"mm/{t}"

    def physical_columns(self, table, speed_columns=SPEED_COLUMNS):
        """``table`` with columns in mm added when the image scale is known.

        ``y_mm`` (mm from the moving wall) and, for each speed column present,
        ``<col>_mm_s`` (mm/s, with ``fps``) or ``<col>_mm_frame`` (without); the
        grain-unit columns are unchanged.  Without ``px_per_mm`` the table is
        returned as is.
        """
        mm = self.mm_per_d
        if mm is None:
            return table
        out = table.copy()
        tail = self._physical()[0]
        if "y" in out:
            out["y_mm"] = out["y"] * mm
        for col in speed_columns:
            if col in out:
                out[col + tail] = out[col] * mm
        return out

    def physical_units(self, speed_columns=SPEED_COLUMNS) -> dict:
        """Column -> unit of the columns :meth:`physical_columns` adds."""
        if self.mm_per_d is None:
            return {}
        tail, unit = self._physical()
        return {"y_mm": "mm", **{c + tail: unit for c in speed_columns}}


@dataclass(frozen=True)
class Apparatus:
    """The Couette cell of Bocquet et al. (2001), in SI units.

    Defaults are the paper's: inner radius 51 mm, gap 12 mm, glass beads of
    0.75 mm mean diameter and density 2.55 g/cm^3, spring constant 220 N/m
    read by a sensor 4.2 mm from the shaft, motor 0.001-1 Hz.
    """

    inner_radius_m: float = 51e-3
    gap_m: float = 12e-3
    grain_diameter_m: float = 0.75e-3
    grain_density_kg_m3: float = 2550.0
    spring_constant_N_m: float = 220.0
    sensor_radius_m: float = 4.2e-3
    filled_height_m: float = 30e-3
    gravity_m_s2: float = 9.81

    def __post_init__(self):
        for name in ("inner_radius_m", "gap_m", "grain_diameter_m", "sensor_radius_m",
                     "filled_height_m"):
            require_in_range(getattr(self, name), name, "m")
        require_in_range(self.grain_density_kg_m3, "grain_density_kg_m3", "kg/m^3")
        require_in_range(self.spring_constant_N_m, "spring_constant_N_m", "N/m",
                         "set --spring (N/m)")
        require_in_range(self.gravity_m_s2, "gravity_m_s2", "m/s^2")

    @property
    def grain_mass_kg(self) -> float:
        return self.grain_density_kg_m3 * math.pi / 6 * self.grain_diameter_m**3

    @property
    def inner_radius_d(self) -> float:
        return self.inner_radius_m / self.grain_diameter_m

    @property
    def gap_d(self) -> float:
        return self.gap_m / self.grain_diameter_m

    def hydrostatic_pressure_Pa(self, depth_m: float, packing_fraction: float = 0.6) -> float:
        """Lithostatic pressure ``phi rho_grain g z`` at depth ``depth_m``."""
        return packing_fraction * self.grain_density_kg_m3 * self.gravity_m_s2 * depth_m

    def speed_unit_m_s(self, pressure_Pa: float, rho0d3: float) -> float:
        """The model's speed unit ``(P / (m rho0))**0.5`` in m/s."""
        rho0 = rho0d3 / self.grain_diameter_m**3
        return math.sqrt(pressure_Pa / (self.grain_mass_kg * rho0))

    def wall_speed_m_s(self, rotation_hz: float) -> float:
        """Surface speed of the inner cylinder rotating at ``rotation_hz``."""
        return 2 * math.pi * self.inner_radius_m * rotation_hz


GLASS_BEADS = Apparatus()


# ------------------------------------------------------------------ dynamics (issue 5)
@dataclass(frozen=True)
class DriveTrain:
    """What the spring-slider needs beyond :class:`Apparatus` (SI units).

    The paper gives neither the inertia of the rotating cylinder nor a bearing
    damping; the defaults are assumptions, stated as such.

    Parameters
    ----------
    cylinder_inertia_kg_m2 : float
        Moment of inertia of the rotating inner cylinder.  Default ``1e-3`` kg m^2 (a
        0.4 kg shell of radius 51 mm: an assumption).
    bearing_damping_N_m_s : float
        Viscous torque per angular velocity in the bearings (default 0).
    spring_lever_m : float or None
        Radius at which the spring constant acts; default the sensor radius (4.2 mm):
        torsional stiffness ``k r^2``.
    """

    cylinder_inertia_kg_m2: float = 1e-3
    bearing_damping_N_m_s: float = 0.0
    spring_lever_m: float | None = None

    def __post_init__(self):
        require_in_range(self.cylinder_inertia_kg_m2, "cylinder_inertia_kg_m2", "kg m^2",
                         "set --inertia (kg m^2)")
        require_in_range(self.bearing_damping_N_m_s, "bearing_damping_N_m_s", "N m s",
                         "set --bearing-damping (N m s)")
        if self.spring_lever_m is not None:
            require_in_range(self.spring_lever_m, "spring_lever_m", "m")


def sheared_area_m2(apparatus: Apparatus) -> float:
    """Area of the moving wall in contact with grains, ``2 pi R h_filled`` (m^2)."""
    return 2 * math.pi * apparatus.inner_radius_m * apparatus.filled_height_m


def model_pressure_Pa(apparatus: Apparatus, packing_fraction: float = 0.6) -> float:
    """Pressure of the model: the lithostatic value at half the filled height (Pa).

    Janssen screening by wall friction is neglected (it would lower the value).
    """
    return apparatus.hydrostatic_pressure_Pa(0.5 * apparatus.filled_height_m, packing_fraction)


def slider_in_grain_units(apparatus: Apparatus, train: DriveTrain, rotation_hz: float, *,
                          rho0d3: float, pressure_Pa: float | None = None) -> dict:
    """The spring-slider of the experiment per unit wall area, in the grain units of ``P``.

    Returns ``stiffness`` ``K = k_a d/P``, ``mass`` ``M = m_a d^2/(m rho0 d^3)``,
    ``damping`` ``Gamma = gamma_a c/P``, ``drive`` ``V/c`` (the motor's surface speed)
    with ``k_a = k r^2/(R^2 A)``, ``m_a = I/(R^2 A)``, ``gamma_a = gamma/(R^2 A)``,
    ``A`` :func:`sheared_area_m2`; and the units used: ``pressure_Pa``,
    ``speed_unit_m_s`` (``c``), ``time_unit_s`` (``d/c``), ``area_m2``.
    """
    f = require_in_range(rotation_hz, "rotation_hz", "Hz",
                         "the motor rate in Hz, 0.001-1 Hz in the paper (--drive-hz, "
                         "--hz-min, --hz-max)")
    P = model_pressure_Pa(apparatus) if pressure_Pa is None else require_in_range(
        pressure_Pa, "pressure_Pa", "Pa", "set --pressure (Pa)")
    rho0d3 = require_positive(rho0d3, "rho0d3")
    d, m, R = apparatus.grain_diameter_m, apparatus.grain_mass_kg, apparatus.inner_radius_m
    A = sheared_area_m2(apparatus)
    lever = apparatus.sensor_radius_m if train.spring_lever_m is None else train.spring_lever_m
    c = apparatus.speed_unit_m_s(P, rho0d3)
    k_a = apparatus.spring_constant_N_m * lever**2 / (R**2 * A)
    m_a = train.cylinder_inertia_kg_m2 / (R**2 * A)
    g_a = train.bearing_damping_N_m_s / (R**2 * A)
    return {"stiffness": k_a * d / P, "mass": m_a * d**2 / (m * rho0d3),
            "damping": g_a * c / P, "drive": apparatus.wall_speed_m_s(f) / c,
            "pressure_Pa": P, "speed_unit_m_s": c, "time_unit_s": d / c, "area_m2": A}


__all__ += ["DriveTrain", "sheared_area_m2", "model_pressure_Pa", "slider_in_grain_units"]
