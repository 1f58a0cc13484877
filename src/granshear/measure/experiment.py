"""The experiment file: camera, cell and grain parameters of one run (TOML).

Example::

    [camera]
    fps = 250                 # frames per second
    px_per_mm = 20.0          # image scale (or give grain_diameter_px directly)
    # grain_diameter_px = 15.0

    [cell]
    center_px = [-640.0, 512.0]
    inner_radius_mm = 51.0    # or inner_radius_px
    gap_mm = 12.0             # (or gap, in mm; or gap_px)

    [grains]
    diameter_mm = 0.75

    [force]                   # used by ``granshear force``
    spring_constant_N_m = 220.0
    sensor_radius_mm = 4.2
    filled_height_mm = 30.0
    motor_hz = 0.01

Lengths in mm become px through :class:`granshear.units.Calibration` (the one
place of unit conversion).  Unknown keys in these sections are errors, so a
typo never silently drops a parameter; other sections are ignored.

Public API
----------
Experiment, load_experiment(path) -> Experiment
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputDataError, InvalidParameterError
from ..units import Calibration, require_positive

__all__ = ["Experiment", "load_experiment"]

_KEYS = {
    "camera": {"fps", "px_per_mm", "grain_diameter_px"},
    "cell": {"center_px", "inner_radius_px", "inner_radius_mm", "gap", "gap_mm", "gap_px"},
    "grains": {"diameter_mm"},
    "force": {"spring_constant_N_m", "sensor_radius_mm", "filled_height_mm", "motor_hz",
              "inner_radius_mm"},
}


@dataclass(frozen=True)
class Experiment:
    """Parameters of one run, lengths already in px (geometry) or SI (force).

    Attributes are ``None`` when the file does not fix them.
    """

    path: str | None = None
    fps: float | None = None
    px_per_mm: float | None = None
    grain_diameter_px: float | None = None
    center_px: tuple[float, float] | None = None
    inner_radius_px: float | None = None
    gap_px: float | None = None
    force: dict[str, float] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)

    def calibration(self) -> Calibration | None:
        """The camera calibration, if the grain diameter in px is known."""
        if self.grain_diameter_px is None:
            return None
        return Calibration(self.grain_diameter_px, fps=self.fps, px_per_mm=self.px_per_mm)


def _num(section, key, value, path):
    where = f"[{section}] {key} in {path}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        msg = f"{where} must be a number, got {value!r}"
        raise InputDataError(msg)
    return require_positive(value, where) if key != "center_px" else float(value)


def load_experiment(path) -> Experiment:
    """Read and check an experiment TOML file.

    Raises
    ------
    InputDataError
        If the file is missing, is not valid TOML, has unknown keys in a known
        section, or a value of the wrong type.
    InvalidParameterError
        If a length in mm is given without the image scale ``px_per_mm``.
    """
    from ..io import read_toml

    p = Path(path)
    data = read_toml(p, what="--experiment")
    if not data:
        msg = (f"--experiment {str(p)!r} is empty (no tables, e.g. a 0-byte file): give a TOML "
               "file with at least one of [camera], [cell], [grains], [force], or leave out "
               "--experiment")
        raise InputDataError(msg)
    for section, keys in _KEYS.items():
        sec = data.get(section, {})
        if not isinstance(sec, dict):
            msg = f"[{section}] in {str(p)!r} must be a table"
            raise InputDataError(msg)
        unknown = set(sec) - keys
        if unknown:
            msg = (f"unknown key(s) {sorted(unknown)} in [{section}] of {str(p)!r}; "
                   f"allowed: {sorted(keys)}")
            raise InputDataError(msg)
    cam, cell, grains = (data.get(s, {}) for s in ("camera", "cell", "grains"))
    fps = _num("camera", "fps", cam["fps"], p) if "fps" in cam else None
    scale = _num("camera", "px_per_mm", cam["px_per_mm"], p) if "px_per_mm" in cam else None

    def mm_to_px(section, key):
        if scale is None:
            msg = (f"[{section}] {key} is in mm but [camera] px_per_mm is missing in "
                   f"{str(p)!r}; add the image scale or give the length in px")
            raise InvalidParameterError(msg)
        # Calibration is the single place that turns mm into px
        return Calibration(1.0, px_per_mm=scale).mm_to_px(_num(section, key, sec_of[section][key],
                                                                p))

    sec_of = {"cell": cell, "grains": grains}

    def length_px(px_section, px_key, mm_section, mm_key):
        # a length given in px, else in mm through the scale, else None
        if px_key in data.get(px_section, {}):
            return _num(px_section, px_key, data[px_section][px_key], p)
        return mm_to_px(mm_section, mm_key) if mm_key in sec_of[mm_section] else None

    d_px = length_px("camera", "grain_diameter_px", "grains", "diameter_mm")
    center = None
    if "center_px" in cell:
        c = cell["center_px"]
        if not (isinstance(c, list) and len(c) == 2):
            msg = f"[cell] center_px in {str(p)!r} must be [cx, cy], got {c!r}"
            raise InputDataError(msg)
        center = tuple(_num("cell", "center_px", v, p) for v in c)
        if not all(math.isfinite(v) for v in center):
            msg = f"[cell] center_px in {str(p)!r} must be finite"
            raise InputDataError(msg)
    r_px = length_px("cell", "inner_radius_px", "cell", "inner_radius_mm")
    if "gap_px" in cell:
        gap_px = _num("cell", "gap_px", cell["gap_px"], p)
    elif "gap_mm" in cell or "gap" in cell:  # a bare "gap" is in mm, like the paper's 12 mm
        key = "gap_mm" if "gap_mm" in cell else "gap"
        gap_px = mm_to_px("cell", key) if scale is not None else None
    else:
        gap_px = None
    force = {k: _num("force", k, v, p) for k, v in data.get("force", {}).items()}
    return Experiment(path=str(p), fps=fps, px_per_mm=scale, grain_diameter_px=d_px,
                      center_px=center, inner_radius_px=r_px, gap_px=gap_px, force=force,
                      raw=data)
