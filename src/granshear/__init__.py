"""granshear: dense granular shear flow, after Bocquet et al., PRE 65, 011307 (2001).

Subpackages
-----------
model
    The locally Newtonian hydrodynamic model: :class:`~granshear.model.Closure`,
    the two-region closed forms, the exact semi-infinite flow curve, the finite
    and annular cells.
measure
    Movie -> grains -> tracks -> velocity and fluctuation profiles; force sensor;
    synthetic experiments with ground truth.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("granshear")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

from . import errors, units  # noqa: E402

__all__ = ["__version__", "errors", "units"]
