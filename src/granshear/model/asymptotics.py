r"""Exact asymptotic constants of the constant-pressure flow curve, and the paper's forms.

Derivation (grain units, ``x0 = rho0 T0/P = s0^2``, speeds in
``c = (P/(m rho0))**0.5``; see :mod:`granshear.model.semi_infinite` and
``docs/model.md``).  The exact flow curve is

.. math:: \mu^2 = \frac{\epsilon_0\kappa\,x_0}{\rho_0d^3\,\Psi(x_0)},\qquad
          U = \mu\,\rho_0 d^3\,\delta\,s_0 \int_0^1 \frac{\psi(x_0t^2)\,dt}
          {\sqrt{1-\kappa\,\Psi(x_0t^2)/(t^2\Psi(x_0))}} .

*Large U* (``x0 -> inf``): ``Psi(x0) -> x0/eta0`` and the integrand tends to
``1/(eta0 sqrt(1-kappa)) = ell/(delta eta0)`` over the whole range, so

.. math:: \mu \to \mu_d = \sqrt{\eta_0\epsilon_0\kappa/\rho_0d^3},\qquad
          x_0 \to \zeta_d U^2,\quad \zeta_d = \left(\frac{\eta_0}{\mu_d\rho_0d^3\ell}\right)^2 .

*Small U* (``x0 -> 0``): ``Psi(x) -> x^beta/(beta eta1)``, ``psi(x) -> x^(beta-1)/eta1``;
with ``A = (kappa beta eta1 eps0/rho0d3)**0.5``, ``mu -> A s0^(1-beta)`` and
``U -> (A rho0d3 delta J / eta1) s0^beta`` where

.. math:: J = \int_0^1\frac{t^{2\beta-2}\,dt}{\sqrt{1-\kappa t^{2\beta-2}}}
          = \frac{1}{2\beta-1}\,{}_2F_1\!\left(\tfrac12,\,a;\,a+1;\,\kappa\right),
          \qquad a = \frac{2\beta-1}{2\beta-2} .

Hence ``sigma/P -> mu_W U^((1-beta)/beta)`` with
``mu_W = A^((2beta-1)/beta) (rho0d3 delta J/eta1)^((beta-1)/beta)`` and
``x0 -> zeta_W U^(2/beta)`` with ``zeta_W = (eta1/(A rho0d3 delta J))^(2/beta)``.
``U_c`` is where the two friction asymptotes cross:
``U_c = (mu_W/mu_d)^(beta/(beta-1))``.

The paper's closed forms (Eqs. solid_friction, T0_largeU, a_1, VW, T0_VW) differ:
its Eq. (a_1) drops ``eta1``; it replaces the square root by 1 (``J -> 1/(2beta-1)``);
in the large-U limit it freezes ``V(u) = V(u0)``, which halves ``U`` and makes
``zeta_d`` four times too large, and then prints ``zeta_d`` with the power 1/2
instead of 2; Eq. (T0_VW) gives ``T0 ~ U^(1/beta)`` where its own derivation gives
``U^(2/beta)``.  :func:`paper_limits` returns the forms as printed so the
difference can be measured.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from scipy import special

from .closure import Closure

__all__ = ["ExactLimits", "PaperLimits", "exact_limits", "paper_limits"]


@dataclass(frozen=True)
class ExactLimits:
    """Exact asymptotes of ``sigma/P`` and ``rho0 T0/P`` against ``U`` (units of c).

    ``friction -> mu_d`` and ``x0 -> zeta_d U**2`` as ``U -> inf``;
    ``friction -> mu_W U**exponent`` and ``x0 -> zeta_W U**T_exponent`` as ``U -> 0``.
    """

    mu_d: float
    zeta_d: float
    mu_W: float
    exponent: float
    zeta_W: float
    T_exponent: float
    U_c: float
    J: float

    def as_dict(self):
        return asdict(self)


@dataclass(frozen=True)
class PaperLimits:
    """The paper's closed forms, as printed (grain units, speeds in c).

    ``zeta_d_printed``: Eq. (T0_largeU) as printed, ``(2 eta0/(mu_d rho0d3 ell))**0.5``;
    ``zeta_d_derived``: what the paper's own steps give, ``(2 eta0/(mu_d rho0d3 ell))**2``;
    ``mu_W``, ``zeta_W``: Eqs. (VW), (T0_VW) as printed, with the printed exponent
    ``T_exponent = 1/beta`` of Eq. (T0_VW); ``mu_0``: the qualitative Eq.
    (friction_solide_0) as printed, ``eps0 eta0/rho0d3``; ``U_c = 1``.
    """

    mu_d: float
    zeta_d_printed: float
    zeta_d_derived: float
    mu_W: float
    exponent: float
    zeta_W: float
    T_exponent: float
    mu_0: float
    U_c: float

    def as_dict(self):
        return asdict(self)


def _J(beta: float, kappa: float) -> float:
    a = (2 * beta - 1) / (2 * beta - 2)
    return float(special.hyp2f1(0.5, a, a + 1.0, kappa)) / (2 * beta - 1)


def exact_limits(closure: Closure) -> ExactLimits:
    """Exact asymptotic constants of the flow curve (see the module docstring)."""
    c = closure
    beta, kappa, r3 = c.beta, c.kappa, c.rho0d3
    mu_d = c.mu_d
    zeta_d = (c.eta0 / (mu_d * r3 * c.ell)) ** 2
    A = math.sqrt(kappa * beta * c.eta1 * c.eps0 / r3)
    J = _J(beta, kappa)
    B = A * r3 * c.delta * J / c.eta1
    mu_W = A * B ** ((beta - 1) / beta)
    zeta_W = B ** (-2.0 / beta)
    U_c = (mu_W / mu_d) ** (beta / (beta - 1))
    return ExactLimits(mu_d=mu_d, zeta_d=zeta_d, mu_W=mu_W, exponent=(1 - beta) / beta,
                       zeta_W=zeta_W, T_exponent=2.0 / beta, U_c=U_c, J=J)


def paper_limits(closure: Closure) -> PaperLimits:
    """The paper's closed-form prefactors, as printed (see :class:`PaperLimits`)."""
    c = closure
    beta, kappa, r3 = c.beta, c.kappa, c.rho0d3
    mu_d = math.sqrt(c.eta0 * c.eps0 / r3 * kappa)
    q = 2 * c.eta0 / (mu_d * r3 * c.ell)
    mu_W = ((kappa * c.eps0 / r3 * beta * c.eta1) ** ((2 * beta - 1) / (2 * beta))
            * ((2 * beta - 1) / (r3 * c.delta)) ** ((1 - beta) / beta))
    zeta_W = ((2 * beta - 1) / (mu_W * r3 * c.delta)) ** (1.0 / (2 * beta - 1))
    return PaperLimits(mu_d=mu_d, zeta_d_printed=math.sqrt(q), zeta_d_derived=q**2,
                       mu_W=mu_W, exponent=(1 - beta) / beta, zeta_W=zeta_W,
                       T_exponent=1.0 / beta, mu_0=c.eps0 * c.eta0 / r3, U_c=1.0)
