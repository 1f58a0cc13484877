r"""The two-region closed forms of Sec. V.C (Eqs. RMS_profile, V_profile, phi).

Within ``y < y_w`` the temperature is constant; beyond it the high-density
heat equation ``(T^{1/2})'' = T^{1/2}/delta^2`` with zero flux at the wall at
rest (``y = H``) gives

.. math::

    \frac{\delta V}{\delta V_0} = \frac{\cosh((H-y)/\delta)}{\cosh((H-y_w)/\delta)},
    \qquad \phi = \left(\frac{\delta V}{\delta V_0}\right)^{2\beta-1},
    \qquad \frac{V}{U} = 1 - \frac{\int_0^y\phi}{\int_0^H\phi}.

The velocity integral is evaluated with 64-point Gauss-Legendre quadrature on
each piece (the integrand is analytic), exact to rounding.
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidParameterError
from ._quad import gauss_legendre

__all__ = ["TwoRegion", "two_region", "fluctuation", "velocity"]


def _check(delta, y_w, height, beta):
    delta, y_w, height, beta = (float(v) for v in (delta, y_w, height, beta))
    if not np.isfinite(delta) or delta <= 0:
        raise InvalidParameterError(f"delta must be finite and > 0, got {delta!r}")
    if not np.isfinite(height) or height <= 0:
        raise InvalidParameterError(f"height must be finite and > 0, got {height!r}")
    if not (0 <= y_w <= height):
        raise InvalidParameterError(
            f"y_w must lie in [0, height] = [0, {height:g}], got {y_w!r}")
    if not np.isfinite(beta) or beta <= 0.5:
        raise InvalidParameterError(f"beta must be > 1/2 (2 beta - 1 > 0), got {beta!r}")
    return delta, y_w, height, beta


class TwoRegion:
    """The two-region temperature and velocity profiles across a gap ``height``.

    Lengths (``y``, ``delta``, ``y_w``, ``height``) in any common unit (grain
    diameters in granshear).  Construct with :func:`two_region`.
    """

    def __init__(self, delta, y_w, height, beta):
        self.delta, self.y_w, self.height, self.beta = _check(delta, y_w, height, beta)
        self.alpha = 1.0 / (2.0 * self.beta - 1.0)
        self._norm = self._phi_integral(np.array([self.height]))[0]

    def __repr__(self):
        return (f"TwoRegion(delta={self.delta:g}, y_w={self.y_w:g}, height={self.height:g}, "
                f"beta={self.beta:g})")

    def _y(self, y):
        y = np.asarray(y, dtype=float)
        if np.any(~np.isfinite(y)) or np.any((y < 0) | (y > self.height)):
            raise InvalidParameterError(
                f"y must lie in [0, height] = [0, {self.height:g}]")
        return y

    def fluctuation(self, y):
        """``deltaV/deltaV0 = (T/T0)**0.5``: 1 for ``y < y_w``, cosh ratio beyond."""
        y = self._y(y)
        c = (np.cosh((self.height - y) / self.delta)
             / np.cosh((self.height - self.y_w) / self.delta))
        return np.where(y < self.y_w, 1.0, c)

    def temperature(self, y):
        """``T/T0``, the square of :meth:`fluctuation`."""
        return self.fluctuation(y) ** 2

    def phi(self, y):
        """``phi(y) = (deltaV/deltaV0)**(2 beta - 1)`` (Eq. phi)."""
        return self.fluctuation(y) ** (2.0 * self.beta - 1.0)

    def _phi_integral(self, y):
        t, w = gauss_legendre(64)
        lin = np.minimum(y, self.y_w)
        beyond = np.maximum(y - self.y_w, 0.0)
        nodes = self.y_w + beyond[..., None] * t
        vals = (np.cosh((self.height - nodes) / self.delta)
                / np.cosh((self.height - self.y_w) / self.delta)) ** (2.0 * self.beta - 1.0)
        return lin + beyond * (vals * w).sum(axis=-1)

    def velocity(self, y):
        """``V/U``: 1 at the moving wall, 0 at the wall at rest (no slip)."""
        y = self._y(y)
        return 1.0 - self._phi_integral(y) / self._norm

    def shear_rate(self, y):
        """``d(V/U)/dy = -phi(y) / int_0^H phi`` (per unit length of ``y``)."""
        return -self.phi(y) / self._norm


def two_region(delta, y_w, height, beta) -> TwoRegion:
    """Closed-form two-region profiles (see :class:`TwoRegion`)."""
    return TwoRegion(delta, y_w, height, beta)


def fluctuation(y, *, delta, y_w, height, beta=1.75):
    """Model function ``deltaV/deltaV0`` in the lmfit-style ``f(y, *, ...)`` form."""
    return TwoRegion(delta, y_w, height, beta).fluctuation(y)


def velocity(y, *, delta, y_w, height, beta):
    """Model function ``V/U`` in the lmfit-style ``f(y, *, ...)`` form."""
    return TwoRegion(delta, y_w, height, beta).velocity(y)
