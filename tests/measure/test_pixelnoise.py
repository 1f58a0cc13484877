"""The pixel-noise estimator on integer (8-, 12-bit) frames of known noise.

The plain ``1.4826 median|d| / sqrt(2)`` of integer differences could only take the
values 1.048 k counts: 0 for noise below ~0.7 count, 1.048 for anything from 0.5 to
1.5 counts, and +5 % at 5 and 8 counts (the rounding's 1/12 count^2 and the integer
median).  The quantization-aware estimate must find the noise drawn.
"""

import math

import numpy as np
import pytest

from granshear.errors import InvalidParameterError
from granshear.measure.locate import _noise_sigma
from granshear.measure.pixelnoise import pixel_noise_sigma


def _smooth_signal(shape=(240, 260)):
    """A lit background: a gradient of 30 / 260 count per pixel along x (the differences'
    direction) and 0-0.5 count per pixel along y (vignetting)."""
    ny, nx = shape
    Y, X = np.mgrid[0:ny, 0:nx]
    return 40.0 + 30.0 * X / nx + 20.0 * np.sin(Y / 40.0)


#: the gradient along x adds g^2 / 2 to the noise variance that neighbour differences see
GRAD = 30.0 / 260


def _camera(signal, sigma, rng, dtype=np.uint8):
    hi = np.iinfo(dtype).max
    return np.clip(np.rint(signal + sigma * rng.standard_normal(signal.shape)), 0,
                   hi).astype(dtype)


@pytest.mark.parametrize("sigma", [0.3, 0.5, 0.8, 1.0, 1.5, 2.5, 5.0, 8.0])
def test_eight_bit_frames_of_known_noise(rng, sigma):
    """Within 3 % of the noise drawn (with the signal's gradient: ``sqrt(sigma^2 + g^2 /
    2)``; 62 400 pairs, ~0.6 % statistical); the plain median is off by 20-100 % at
    0.3-1.5 counts."""
    f = _camera(_smooth_signal(), sigma, rng)
    d = np.abs(np.diff(f.astype(float), axis=1))
    plain = 1.4826 * np.median(d) / math.sqrt(2)
    got = pixel_noise_sigma(f)
    assert got == pytest.approx(math.hypot(sigma, GRAD / math.sqrt(2)), rel=0.03)
    assert _noise_sigma(f) == got            # what locate's threshold uses
    if sigma in (0.3, 0.5, 0.8, 1.5):  # (at 1.0 its 1.048 is close by chance)
        assert abs(plain - sigma) > 0.2 * sigma   # the failure this replaces


def test_float_copies_of_integer_frames_and_12_bit_frames(rng):
    """An 8-bit frame read as float32 (integer-valued) or scaled by 1/255 gets the same
    estimate; a 12-bit camera's uint16 frame too."""
    f = _camera(_smooth_signal(), 0.6, rng)
    assert pixel_noise_sigma(f.astype(np.float32)) == pixel_noise_sigma(f)
    # scaled to [0, 1] by a reader: the same noise in the scaled units
    assert pixel_noise_sigma(f / 255.0) == pytest.approx(pixel_noise_sigma(f) / 255.0,
                                                         rel=1e-6)
    g = _camera(16 * _smooth_signal(), 3.0, rng, np.uint16)
    assert pixel_noise_sigma(g) == pytest.approx(math.hypot(3.0, 16 * GRAD / math.sqrt(2)),
                                                 rel=0.03)


def test_continuous_frames_keep_the_plain_median(rng):
    f = _smooth_signal() / 255 + 0.004 * rng.standard_normal((240, 260))
    d = np.abs(np.diff(f, axis=1))
    assert pixel_noise_sigma(f) == pytest.approx(1.4826 * np.median(d) / math.sqrt(2),
                                                 rel=1e-4)
    assert pixel_noise_sigma(f) == pytest.approx(0.004, rel=0.04)


def test_noiseless_and_masked_frames(rng):
    """A flat frame has no noise; ``keep`` leaves out a noisy region."""
    assert pixel_noise_sigma(np.full((20, 30), 7, np.uint8)) == 0.0
    f = _camera(_smooth_signal(), 1.0, rng)
    noisy = f.copy()
    noisy[:, :130] = _camera(_smooth_signal()[:, :130], 6.0, rng)
    keep = np.ones(f.shape, bool)
    keep[:, :131] = False
    assert pixel_noise_sigma(noisy, keep) == pytest.approx(1.0, rel=0.05)
    assert pixel_noise_sigma(noisy) > 2.0
    assert math.isnan(pixel_noise_sigma(f, np.zeros(f.shape, bool)))


def test_bad_input_names_the_argument():
    with pytest.raises(InvalidParameterError, match="frame"):
        pixel_noise_sigma(np.zeros(5))
    with pytest.raises(InvalidParameterError, match="keep"):
        pixel_noise_sigma(np.zeros((4, 4)), np.ones((3, 3), bool))
