"""The locally Newtonian hydrodynamic model of Bocquet et al. (2001), Sec. V.

Grain units throughout: ``d = m = 1``, stresses in units of the pressure ``P``,
speeds in units of ``(P/(m rho0))**0.5``, ``x = rho0 T/P = 1 - rho/rho_c``.

Public API
----------
Closure
    Constitutive coefficients and the viscosity crossover.
two_region, TwoRegion
    Closed-form profiles (Eqs. RMS_profile, V_profile, phi).
flow_curve, profile
    Exact semi-infinite cell at constant pressure (first integral).
solve_cell, Wall
    Finite gap (planar or annular), per-wall conditions, constant pressure or
    constant volume.
exact_limits, paper_limits
    Exact asymptotic constants of the flow curve, and the paper's closed forms.
"""

from .closure import Closure
from .two_region import TwoRegion, two_region

__all__ = ["Closure", "TwoRegion", "two_region"]

try:  # later parts of the model register themselves here
    from .asymptotics import exact_limits, paper_limits  # noqa: F401
    from .semi_infinite import FlowCurve, SemiInfiniteProfile, flow_curve, profile  # noqa: F401
    from .cell import CellResult, Wall, solve_cell  # noqa: F401

    __all__ += ["exact_limits", "paper_limits", "FlowCurve", "SemiInfiniteProfile",
                "flow_curve", "profile", "CellResult", "Wall", "solve_cell"]
except ModuleNotFoundError as _exc:  # pragma: no cover - during development only
    if not str(_exc.name or "").startswith("granshear.model"):
        raise
