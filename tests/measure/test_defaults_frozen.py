"""The defaults of options added after commit 0b0eea7 (``refine_occluded``'s
``order_test="fixed"``, the locator's ``detect_blur`` 0) reproduce that commit's outputs
bit for bit, on the small cases of ``defaults_cases.py`` (frozen in
``tests/data/defaults_0b0eea7.npz``, written by 0b0eea7's code).

Integer outputs (orders, pairs, counts) must be equal; floating-point ones within 1e-10
(relative and absolute, px): a different CPU or numba/numpy build may change the last bits,
while any change of the default path's arithmetic worth the name (the ``"refit"`` test
moves centres by 0.01-1 px) is far beyond it.  If a platform's bits ever differ by more,
regenerate the file with 0b0eea7's code (``defaults_cases.py``'s docstring), never with
the current code.
"""

from pathlib import Path

import numpy as np
import pytest
from defaults_cases import locate_case, occlusion_case

FROZEN = Path(__file__).parents[1] / "data" / "defaults_0b0eea7.npz"


def _same(now, then, name):
    now, then = np.asarray(now), np.asarray(then)
    if np.issubdtype(then.dtype, np.floating):
        np.testing.assert_allclose(now, then, rtol=1e-10, atol=1e-10, err_msg=name)
    else:
        np.testing.assert_array_equal(now, then, err_msg=name)


@pytest.fixture(scope="module")
def frozen():
    with np.load(FROZEN) as z:
        return dict(z)


def test_occlusion_default_order_test_as_before(frozen):
    pytest.importorskip("trackpy")
    now = occlusion_case()
    assert len(now["occ_pairs"]) > 30 and np.any(now["occ_order"] != 0)
    for k, v in now.items():
        _same(v, frozen[k], k)


def test_locate_default_detect_blur_as_before(frozen):
    pytest.importorskip("trackpy")
    now = locate_case()
    assert now["loc_f_x"].size > 100
    for k, v in now.items():
        _same(v, frozen[k], k)
