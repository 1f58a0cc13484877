"""granshear.units.require_in_range at the edges of LABORATORY_RANGES.

The other tests feed it absurd values only (1e297 m, 1e-303 m), which any bound within
a few hundred decades refuses; here each bound is probed one rounding step either side,
so a bound moved, loosened or turned from ``<`` into ``<=`` fails.
"""

import math
import re

import numpy as np
import pytest

from granshear.errors import InvalidParameterError
from granshear.units import LABORATORY_RANGES, Calibration, require_in_range

UNITS = sorted(LABORATORY_RANGES)


@pytest.mark.parametrize("unit", UNITS)
def test_both_bounds_are_accepted_and_one_rounding_step_beyond_is_refused(unit):
    lower, upper = LABORATORY_RANGES[unit]
    u, lo, hi = re.escape(unit), re.escape(f"{lower:g}"), re.escape(f"{upper:g}")
    assert require_in_range(upper, "q", unit) == upper
    with pytest.raises(InvalidParameterError, match=rf"q = .* {u} is beyond {hi}"):
        require_in_range(np.nextafter(upper, math.inf), "q", unit)
    if lower > 0:
        assert require_in_range(lower, "q", unit) == lower
        with pytest.raises(InvalidParameterError, match=rf"q = .* {u} is below {lo}"):
            require_in_range(np.nextafter(lower, 0.0), "q", unit)
        with pytest.raises(InvalidParameterError, match="finite and > 0"):
            require_in_range(0.0, "q", unit)
    else:  # the bearing damping: 0 means none, anything below is refused
        assert require_in_range(0.0, "q", unit) == 0.0
        assert require_in_range(5e-324, "q", unit) == 5e-324
        with pytest.raises(InvalidParameterError, match="finite and >= 0"):
            require_in_range(-5e-324, "q", unit)


@pytest.mark.parametrize("unit", UNITS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "3 mm", None])
def test_non_numbers_and_non_finite_values_are_refused_by_name(unit, bad):
    with pytest.raises(InvalidParameterError, match=r"^spring_k must be"):
        require_in_range(bad, "spring_k", unit, "set --spring-constant")


def test_message_names_the_argument_the_value_and_the_flag():
    with pytest.raises(InvalidParameterError) as e:
        require_in_range(2e3, "inner_radius_m", "m", "set --inner-radius (mm)")
    msg = str(e.value)
    assert msg == ("inner_radius_m = 2000 m is beyond 1000 m, no laboratory cell's; check its "
                   "unit; set --inner-radius (mm)")


def test_calibration_applies_the_camera_ranges():
    lo, hi = LABORATORY_RANGES["frames/s"]
    assert Calibration(12.0, fps=hi).fps == hi
    with pytest.raises(InvalidParameterError, match="fps .* beyond .*--fps"):
        Calibration(12.0, fps=hi * (1 + 1e-12))
    lo, hi = LABORATORY_RANGES["px/mm"]
    with pytest.raises(InvalidParameterError, match="px_per_mm .* below .*--px-per-mm"):
        Calibration(12.0, px_per_mm=lo * (1 - 1e-12))
