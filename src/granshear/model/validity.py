r"""Where a model state leaves the model's domain of validity.

The model's equation of state is ``rho/rho_c = 1 - rho0 T/P`` (asymptotic, for
the dense flow it describes), so a temperature ``x = rho0 T/P >= 1`` means a
packing fraction ``phi_c (1 - x) <= 0``: the state is outside the model's
validity there.  The values are kept (they are what the equations give) but
every result says where, as a boolean marker per point and a one-line warning.

.. math::  \text{outside} \iff x = \rho_0 T/P \ge 1 \iff \phi \le 0
"""

from __future__ import annotations

import numpy as np

__all__ = ["outside_validity", "validity_summary", "validity_warning", "MAX_SPEED",
           "MIN_SPEED", "check_speeds"]

#: largest wall speed (units ``(P/(m rho0))**0.5``) the solvers take: the model's validity
#: ends near ``U ~ 0.5``; above ~1e100 the solutions overflow double precision
MAX_SPEED = 1e12
#: smallest wall speed the solvers take: the friction sigma/P there is already ~1e4 and
#: rho0 T/P ~1e-14 (the quasi-static limit, no flow the model describes); near 1e-300 the
#: flow-curve bracket and the cell's state scan fail (a math domain error)
MIN_SPEED = 1e-12


def check_speeds(U, name: str = "U"):
    """``U`` as float (array) if every speed is finite, > 0 and <= :data:`MAX_SPEED`."""
    from ..errors import InvalidParameterError

    try:
        a = np.asarray(U, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a number (wall speed), got {U!r}") from None
    if a.size == 0:
        raise InvalidParameterError(f"{name} must hold at least one wall speed")
    flat = a.ravel()
    bad = ~np.isfinite(flat) | (flat <= 0)
    if bad.any():
        where = f" (first of {int(bad.sum())} at index {int(np.flatnonzero(bad)[0])})" \
            if a.ndim else ""
        raise InvalidParameterError(
            f"{name} must be finite and > 0 (wall speed in units of (P/(m rho0))^0.5), got "
            f"{float(flat[bad][0])!r}{where}")
    if np.any(a > MAX_SPEED):
        raise InvalidParameterError(
            f"{name} = {float(a.max()):.3g} is above {MAX_SPEED:g} (P/(m rho0))^0.5, beyond "
            "what the solvers represent (the model's validity ends near 0.5): give the wall "
            "speed in the model's units")
    if np.any(a < MIN_SPEED):
        raise InvalidParameterError(
            f"{name} = {float(a.min()):.3g} is below {MIN_SPEED:g} (P/(m rho0))^0.5, where the "
            "friction exceeds 1e4 (the quasi-static limit, outside the model): give the wall "
            "speed in the model's units")
    return a if a.ndim else float(a)

#: column name of the marker in every table granshear writes
MARKER = "outside_validity"


def outside_validity(temperature) -> np.ndarray:
    """Boolean marker: ``True`` where ``rho0 T/P >= 1`` (packing fraction ``<= 0``).

    Parameters
    ----------
    temperature : array_like
        ``x = rho0 T/P`` (dimensionless), any shape; NaN counts as inside.
    """
    x = np.asarray(temperature, dtype=float)
    with np.errstate(invalid="ignore"):
        return x >= 1.0


def validity_summary(temperature, coordinate=None) -> dict:
    """JSON-ready summary: count, fraction, largest ``rho0 T/P`` and the extent.

    Parameters
    ----------
    temperature : array_like
        ``rho0 T/P`` at each point.
    coordinate : array_like, optional
        The points' coordinate (e.g. ``y`` in d or ``U``); gives the range
        ``[min, max]`` over the points outside.
    """
    x = np.asarray(temperature, dtype=float).ravel()
    bad = outside_validity(x)
    out = {"points_outside": int(bad.sum()), "points": int(x.size),
           "max_temperature": float(np.nanmax(x)) if np.isfinite(x).any() else None,
           "min_packing_fraction_over_phi_c": (float(1.0 - np.nanmax(x))
                                               if np.isfinite(x).any() else None)}
    if coordinate is not None and bad.any():
        c = np.broadcast_to(np.asarray(coordinate, dtype=float), np.shape(temperature)).ravel()
        out["range"] = [float(c[bad].min()), float(c[bad].max())]
    return out


def validity_warning(temperature, coordinate=None, *, what: str = "state",
                     coordinate_name: str = "y", unit: str = "d") -> str | None:
    """One line saying where ``rho0 T/P >= 1``, or ``None`` where the state is valid."""
    s = validity_summary(temperature, coordinate)
    if not s["points_outside"]:
        return None
    where = ""
    if "range" in s:
        lo, hi = s["range"]
        where = (f" at {coordinate_name} = {lo:.3g}" if lo == hi else
                 f" for {coordinate_name} in [{lo:.3g}, {hi:.3g}]") + (f" {unit}" if unit else "")
    return (f"{what} outside the model's validity{where}: rho0 T/P reaches "
            f"{s['max_temperature']:.3g} >= 1, i.e. packing fraction <= 0 "
            f"(values kept, marked {MARKER}=1); "
            "lower the wall speed or change the closure for a physical state")
