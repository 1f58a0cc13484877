r"""The pixel noise of a frame, from the differences of horizontal neighbours, on
integer-valued frames too.

For two neighbouring pixels of the same smooth signal, ``d = I_1 - I_2`` has the RMS
``sqrt(2) sigma``; its median absolute value is robust to the few pairs that straddle
a grain's edge, so ``sigma = 1.4826 median|d| / sqrt(2)``.  On a camera's integer
frames (8, 12 or 16 bits) ``d`` is an integer and so is its median (or a half): that
estimate takes only the values ``1.048 k`` counts (measured on every rendered 8-bit
movie of docs/validation.md Sec. 10: 5.24, 6.29, 7.34, 8.39 or 9.44), steps of 10-20 %
of the noise there, and 0 for any noise below about 0.7 count.  Here, for integer
frames, the median is taken as that of grouped data (``|d| = k`` spread uniformly over
``[k - 1/2, k + 1/2)``, ``[0, 1/2)`` for ``k = 0``) and matched to the same statistic of
the quantized model: with the signal's sub-count level uniformly distributed (any
signal spanning a few counts),

.. math:: P(|d| \le m) = \int_m^{m+1} \operatorname{erf}\!\Bigl(\frac{t}{2\sigma}\Bigr)\,dt,

which is exact for ``d = round(s + n_1) - round(s + n_2)`` with Gaussian ``n`` of RMS
``sigma`` (the noise before the rounding; the rounding itself adds ``1/12`` count^2
where the signal varies).  Continuous-valued frames keep the plain median.

Public API
----------
pixel_noise_sigma
    The noise RMS of one frame (in its own counts).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq
from scipy.special import erf

from ..errors import InvalidParameterError

__all__ = ["pixel_noise_sigma"]

_MAD = 1.482602218505602  # 1 / Phi^-1(3/4): a Gaussian's sigma over its median |x|


def _grouped_median(cdf) -> float:
    """Median of ``|d|`` from ``cdf[k] = P(|d| <= k)``, ``|d| = k`` spread over ``[k - 1/2,
    k + 1/2)`` (``[0, 1/2)`` for 0)."""
    m = int(np.searchsorted(cdf, 0.5, side="left"))
    below = cdf[m - 1] if m > 0 else 0.0
    lo, width = (m - 0.5, 1.0) if m > 0 else (0.0, 0.5)
    return lo + width * (0.5 - below) / max(cdf[m] - below, 1e-300)


def _model_cdf(sigma, n):
    """``P(|d| <= k)``, k < n, for the rounded difference of two pixels of noise
    ``sigma`` (counts; the formula of the module docstring)."""
    t = np.arange(n + 1, dtype=float)
    if sigma <= 0:
        return np.ones(n)
    c = 2.0 * sigma
    prim = t * erf(t / c) + c / math.sqrt(math.pi) * np.exp(-(t / c) ** 2)
    return np.minimum(np.diff(prim), 1.0)


def _quantized_sigma(k):
    """``sigma`` whose model's grouped median of ``|d|`` is that of the integers ``k``."""
    counts = np.bincount(k)
    cdf = np.cumsum(counts) / k.size
    target = _grouped_median(cdf)

    def f(s):
        n = int(np.ceil(10 * s)) + cdf.size + 2
        return _grouped_median(_model_cdf(s, n)) - target

    if f(1e-6) >= 0:
        return 0.0
    hi = 2.0 * (_MAD * (cdf.size + 1) / math.sqrt(2.0) + 1.0)
    return float(brentq(f, 1e-6, hi, xtol=1e-6, rtol=1e-9))


def pixel_noise_sigma(frame, keep=None) -> float:
    """Pixel noise RMS of ``frame`` (its counts) from the median absolute difference of
    horizontal neighbours.

    Parameters
    ----------
    frame : 2-D array
        One frame; integer-valued (whatever its dtype), or on a lattice of counts (an
        integer frame scaled, e.g. by 1/255) -> the quantization-aware estimate of the
        module docstring, else ``1.4826 median|d| / sqrt(2)``.
    keep : boolean 2-D array, optional
        Only pairs of pixels both ``True`` count (e.g. off the walls' band).

    Returns
    -------
    float
        ``sigma`` in the frame's units (the noise before an integer camera's rounding);
        NaN when no pair is left.

    Notes
    -----
    The median is robust to the pairs that straddle a grain's edge, not blind to
    them: where grains are dense it overestimates the noise (by design of its
    callers, see :func:`granshear.measure.locate.default_locate_parameters`).
    """
    a = np.asarray(frame)
    if a.ndim != 2:
        msg = f"frame must be a 2-D image, got shape {a.shape}"
        raise InvalidParameterError(msg)
    d = np.abs(np.diff(a.astype(float), axis=1))
    if keep is not None:
        k = np.asarray(keep, bool)
        if k.shape != a.shape:
            msg = f"keep must be a boolean image of the frame's shape {a.shape}, got {k.shape}"
            raise InvalidParameterError(msg)
        d = d[k[:, 1:] & k[:, :-1]]
    d = d[np.isfinite(d)].ravel()
    if d.size == 0:
        return float("nan")
    if np.issubdtype(a.dtype, np.integer) or np.array_equal(d, np.rint(d)):
        return _quantized_sigma(d.astype(np.int64))
    # a float frame on a lattice of counts (an integer frame scaled, e.g. by 1/255)
    q = float(d[d > 0].min()) if (d > 0).any() else 0.0
    if q > 0:
        k = d / q
        if np.abs(k - np.rint(k)).max() < 1e-6 and k.max() < 2 ** 20:
            return q * _quantized_sigma(np.rint(k).astype(np.int64))
    return float(_MAD * np.median(d) / math.sqrt(2.0))
