"""measure.flowfield's wall-distance strips (shared by the pair and track profiles)."""

import numpy as np

from granshear.measure.flowfield import _strips


def test_strips_lie_on_a_grid_through_the_wall():
    """Strips of width ``strip`` on a grid through 0 (the wall), from the strip of the
    nearest point to that of the farthest: a point's strip is floor(n0 / strip) less the
    first one's, its centre (j + 1/2) strip; negative distances (beyond the wall line)
    follow the same grid."""
    rng = np.random.default_rng(4)
    for strip, lo, hi in ((1.0, 0.3, 7.9), (0.5, -1.2, 3.3), (2.0, 4.1, 9.0)):
        n0 = rng.uniform(lo, hi, 200)
        k, centres = _strips(n0, strip)
        j = np.floor(n0 / strip).astype(int)
        np.testing.assert_array_equal(k, j - j.min())
        np.testing.assert_allclose(centres[k], (j + 0.5) * strip, rtol=0, atol=1e-12)
        assert centres.size == j.max() - j.min() + 1
