"""The locally Newtonian hydrodynamic model of Bocquet et al. (2001), Sec. V.

Grain units throughout: ``d = m = 1``, stresses in units of the pressure ``P``,
speeds in units of ``(P/(m rho0))**0.5``, ``x = rho0 T/P = 1 - rho/rho_c``.
The derivations, and how far the paper's closed forms are from the exact
results, are in ``docs/model.md``.

Public API
----------
Closure
    Constitutive coefficients and the viscosity crossover.
two_region, TwoRegion
    Closed-form profiles (Eqs. RMS_profile, V_profile, phi).
flow_curve, profile, speed_from_wall_temperature
    Exact semi-infinite cell at constant pressure (first integral).
solve_cell, Wall, cell_family
    Finite gap (planar, annular or with a body force), per-wall conditions,
    constant pressure or constant volume; counts the steady states.
exact_limits, paper_limits
    Exact asymptotic constants of the flow curve, and the paper's closed forms.
TransientModel, step_response
    The time-dependent equations (hydroa, hydrob) across the gap.
"""

from .asymptotics import ExactLimits, PaperLimits, exact_limits, paper_limits
from .cell import CellResult, Wall, cell_family, solve_cell
from .closure import Closure
from .semi_infinite import (FlowCurve, SemiInfiniteProfile, flow_curve, profile,
                            speed_from_wall_temperature)
from .transient import TransientModel, step_response
from .two_region import TwoRegion, two_region

__all__ = [
    "CellResult", "Closure", "ExactLimits", "FlowCurve", "PaperLimits", "SemiInfiniteProfile",
    "TransientModel", "TwoRegion", "Wall", "cell_family", "exact_limits", "flow_curve",
    "paper_limits", "profile", "solve_cell", "speed_from_wall_temperature", "step_response",
    "two_region",
]
