"""The defaults of options added after commit 0b0eea7 (``refine_occluded``'s
``order_test="fixed"``, the locator's ``detect_blur`` 0) reproduce that commit's outputs
bit for bit, on the small cases of ``defaults_cases.py`` (frozen in
``tests/data/defaults_0b0eea7.npz``, written by 0b0eea7's code).

Exact equality is intended: the default path must be the old code's arithmetic.  A
different CPU or numba/numpy build may change the last bits; then regenerate the file
with 0b0eea7's code (``defaults_cases.py``'s docstring), never with the current code.
"""

from pathlib import Path

import numpy as np
import pytest
from defaults_cases import locate_case, occlusion_case

FROZEN = Path(__file__).parents[1] / "data" / "defaults_0b0eea7.npz"


@pytest.fixture(scope="module")
def frozen():
    with np.load(FROZEN) as z:
        return dict(z)


def test_occlusion_default_order_test_as_before(frozen):
    pytest.importorskip("trackpy")
    now = occlusion_case()
    assert len(now["occ_pairs"]) > 30 and np.any(now["occ_order"] != 0)
    for k, v in now.items():
        np.testing.assert_array_equal(v, frozen[k], err_msg=k)


def test_locate_default_detect_blur_as_before(frozen):
    pytest.importorskip("trackpy")
    now = locate_case()
    assert now["loc_f_x"].size > 100
    for k, v in now.items():
        np.testing.assert_array_equal(v, frozen[k], err_msg=k)
