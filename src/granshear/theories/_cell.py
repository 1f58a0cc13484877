"""Stress fields of the cells and shared numerics for the stress-ratio theories (private).

At a given wall stress the momentum balance fixes the stress field; every cell
has ``mu(y) = mu_w s(y)`` with a shape ``s`` (``s(0) = 1``) that does not depend
on ``mu_w``:

* planar, no body force: ``s = 1``, ``P = 1``;
* planar with a body force ``G`` toward the wall at rest (``dP/dy = phi G``,
  ``P(H) = 1``): ``P(y) = 1 - phi G (H - y)``, uniform shear stress, so
  ``s = P(0)/P(y)``;
* annulus (moving inner cylinder of radius ``R``): torque balance
  ``tau r^2 = const``, so ``s = (R/(R+y))^2``, ``P = 1``.

Velocities follow from the shear rate ``gdot``: planar ``V(y) = int_y^H gdot``;
annulus ``V = r omega`` with ``gdot = -r d(omega)/dr`` and ``omega(R+H) = 0``,
``V(y) = r(y) int_y^H gdot(y')/r(y') dy'``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..errors import InvalidParameterError

__all__ = ["StressField", "check_positive", "check_range", "check_resolution", "check_speeds",
           "gauss",
           "graded_panels", "stress_field"]


def check_range(name: str, value, lo: float, hi: float, *, lo_open: bool = True,
                hi_open: bool = True, what: str = "") -> float:
    """``value`` as a finite float in the interval from ``lo`` to ``hi`` (open or closed at
    each end), else InvalidParameterError naming it (``what``: a short gloss)."""
    label = f"{name} ({what})" if what else name
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{label} must be a number, got {value!r}") from None
    inside = ((v > lo) if lo_open else (v >= lo)) and ((v < hi) if hi_open else (v <= hi))
    if not (math.isfinite(v) and inside):
        if math.isinf(hi):
            interval = f"{'>' if lo_open else '>='} {lo:g}"
        else:
            interval = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise InvalidParameterError(f"{label} must be finite and {interval}, got {value!r}")
    return v


def check_positive(name: str, value, *, allow_none: bool = False, upper: float | None = None):
    """``value`` as a finite float > 0 (and < ``upper``), else InvalidParameterError naming it."""
    if value is None and allow_none:
        return None
    return check_range(name, value, 0.0, math.inf if upper is None else upper)


def check_resolution(n, default: int, lo: int, hi: int, what: str) -> int:
    """``n`` (or ``default`` if None) as a whole number in ``[lo, hi]``, else
    InvalidParameterError naming ``n`` and ``what`` it counts."""
    if n is None:
        return default
    try:
        v = float(n)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"n ({what}) must be a whole number, got {n!r}") from None
    if isinstance(n, bool) or not (math.isfinite(v) and v == int(v) and lo <= v <= hi):
        raise InvalidParameterError(
            f"n ({what}) must be a whole number in [{lo}, {hi}], got {n!r}")
    return int(v)


def check_speeds(U) -> np.ndarray:
    """Wall speeds of a flow curve as a non-empty 1-D float array (each is checked
    again by ``solve_cell``), else InvalidParameterError naming ``U``."""
    try:
        U = np.atleast_1d(np.asarray(U, dtype=float))
    except (TypeError, ValueError):
        raise InvalidParameterError(
            f"U (wall speeds) must be a 1-D array of numbers, got {U!r}") from None
    if U.ndim != 1 or U.size == 0:
        raise InvalidParameterError(f"U must be a non-empty 1-D array, got shape {U.shape}")
    return U


@dataclass(frozen=True)
class StressField:
    """Shape of the stress-ratio field of one cell: ``mu(y) = mu_w * shape(y)``.

    ``phi`` is the packing fraction that weighs the grains under the body force.
    """

    height: float
    inner_radius: float | None
    body_force: float
    phi: float

    @property
    def annular(self) -> bool:
        return self.inner_radius is not None

    @property
    def p0(self) -> float:
        """Pressure at the moving wall, ``P(0)/P_H``."""
        return 1.0 - self.phi * self.body_force * self.height

    def pressure(self, y):
        """``P(y)/P_H``."""
        y = np.asarray(y, dtype=float)
        if self.body_force == 0.0:
            return np.ones_like(y)
        return 1.0 - self.phi * self.body_force * (self.height - y)

    def shape(self, y):
        """``mu(y)/mu_w``."""
        y = np.asarray(y, dtype=float)
        if self.annular:
            return (self.inner_radius / (self.inner_radius + y)) ** 2
        if self.body_force == 0.0:
            return np.ones_like(y)
        return self.p0 / self.pressure(y)

    @property
    def peak(self) -> float:
        """Where the stress ratio is largest: 0 (moving wall) or ``height``."""
        return self.height if (not self.annular and self.body_force < 0) else 0.0

    @property
    def shape_max(self) -> float:
        return float(self.shape(self.peak))

    def deficit(self, y):
        """``1 - shape(y)/shape_max`` without cancellation (>= 0)."""
        y = np.asarray(y, dtype=float)
        if self.annular:
            r = self.inner_radius + y
            return y * (2.0 * self.inner_radius + y) / r**2
        if self.body_force == 0.0:
            return np.zeros_like(y)
        P = self.pressure(y)
        if self.body_force > 0:
            return self.phi * self.body_force * y / P
        return -self.phi * self.body_force * (self.height - y) / P

    def crossing(self, ratio: float) -> float:
        """The ``y`` where ``shape(y) = ratio`` (clipped to [0, H]); ``ratio > 0``."""
        H = self.height
        if self.annular:
            y = self.inner_radius / math.sqrt(ratio) - self.inner_radius
        elif self.body_force == 0.0:
            return 0.0 if ratio < 1.0 else H
        else:
            # P(y) = p0/ratio
            y = H - (1.0 - self.p0 / ratio) / (self.phi * self.body_force)
        return min(max(y, 0.0), H)

    def above(self, ratio: float) -> tuple[float, float]:
        """Interval ``[a, b]`` where ``shape(y) > ratio`` (empty: ``a == b``)."""
        H = self.height
        if ratio >= self.shape_max:
            return (self.peak, self.peak)
        if not self.annular and self.body_force == 0.0:
            return (0.0, H)
        yc = self.crossing(ratio)
        return (0.0, yc) if self.peak == 0.0 else (yc, H)

    def radius(self, y):
        """``r(y)`` for the annulus; ones for the planar cell."""
        y = np.asarray(y, dtype=float)
        return self.inner_radius + y if self.annular else np.ones_like(y)


def stress_field(height, inner_radius, body_force, phi) -> StressField:
    """Build a :class:`StressField`; the body force must leave ``P > 0`` at the moving wall."""
    sf = StressField(float(height), inner_radius, float(body_force), float(phi))
    if sf.p0 <= 0.0:
        raise InvalidParameterError(
            f"body_force={body_force!r} with phi={phi!r} over height={height!r} leaves no "
            f"pressure at the moving wall (needs phi*G*H < 1, got "
            f"{phi * body_force * height:.4g})")
    return sf


@lru_cache(maxsize=8)
def gauss(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(k)
    return 0.5 * (x + 1.0), 0.5 * w


def graded_panels(a: float, b: float, toward: float, levels: int = 30) -> np.ndarray:
    """Panel edges on [a, b] halving in length toward the end ``toward`` (a or b).

    Integrands such as ``1/(mu_2 - mu(y))`` peak at the wall where ``mu`` is
    largest; with geometric panels a fixed Gauss rule per panel integrates them
    to rounding error whatever the peak's width (down to ``2**-levels (b - a)``).
    """
    L = b - a
    dist = np.concatenate([[0.0], L * 0.5 ** np.arange(levels, -1, -1)])
    return a + dist if toward == a else b - dist[::-1]
