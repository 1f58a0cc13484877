"""The nonlocal granular fluidity model (Kamrin & Koval 2012; Henann & Kamrin 2013)."""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import numpy as np
from scipy.linalg import lapack
from scipy.optimize import brentq

from ..errors import InvalidParameterError
from ..model._quad import cheb
from ._cell import check_positive, check_resolution, check_speeds, stress_field
from .base import Theory, TheoryFlowCurve, TheoryResult, check_cell

__all__ = ["NGF", "WALL_FLUIDITY", "fluctuation_from_fluidity"]

#: wall conditions on the fluidity, applied at both walls
WALL_FLUIDITY = {
    "zero_flux": "dg/dn = 0 (Henann & Kamrin 2013's default for smooth, rigid walls)",
    "local": "g = g_loc(mu, P) at the wall (the fluidity the local law would give there)",
}

_MAX_ELEMENTS = 4000


@lru_cache(maxsize=8)
def _element(p: int):
    """Lobatto nodes on [-1, 1] ascending, first-derivative and cumulative-integral matrices."""
    x, D = cheb(p)
    x, D = x[::-1].copy(), D[::-1, ::-1].copy()
    C = np.polynomial.chebyshev
    S = np.empty((p + 1, p + 1))
    eye = np.eye(p + 1)
    for j in range(p + 1):
        coef = C.chebfit(x, eye[j], p)
        S[:, j] = C.chebval(x, C.chebint(coef, lbnd=-1.0))
    return x, D, D @ D, S


@lru_cache(maxsize=64)
def _pattern(K: int, p: int) -> dict:
    """Band-storage indices ``(row, col)`` of the collocation system's entries (cached)."""
    q = p + 1
    upper = q - 1 + q  # the diagonal's row in gbsv storage (below ``q`` fill-in rows)
    off = (np.arange(K) * q)[:, None]
    j = np.arange(q)[None, :]

    def band(rows, cols):
        rows, cols = np.broadcast_arrays(rows, cols)
        return (upper + rows - cols).ravel(), cols.ravel()

    out = {"interior": band(off[:, :, None] + np.arange(1, p)[None, :, None],
                            off[:, :, None] + j[None])}
    if K > 1:
        r = off[1:]
        out["flux_prev"] = band(r, r - q + j)
        out["flux_next"] = band(r, r + j)
        r = off[:-1, 0] + p
        out["cont"] = band(r, r)
        out["cont_next"] = band(r, r + 1)
    out["wall0"] = band(np.array([0]), j[0])
    last = (K - 1) * q + p
    out["wallH"] = band(np.array([last]), (K - 1) * q + j[0])
    return out


def fluctuation_from_fluidity(g, F):
    r"""Velocity fluctuation from the fluidity by Zhang & Kamrin's relation.

    Zhang & Kamrin, PRL 118, 058001 (2017) identify the fluidity as a kinematic
    quantity set by the velocity fluctuation ``delta v`` and the packing
    fraction: :math:`g = F(\phi)\, \delta v / d`.  This returns
    :math:`\delta v = g d / F` in ``(P/rho_s)**0.5`` for ``g`` in
    ``(P/rho_s)**0.5 / d``.  The function ``F(phi)`` is material-dependent and
    NGF predicts no packing fraction, so ``F`` must be supplied (scalar or array
    like ``g``); no default is assumed, and :meth:`NGF.solve_cell` leaves
    ``fluctuation`` as None.
    """
    g = np.asarray(g, dtype=float)
    F = np.asarray(F, dtype=float)
    if not np.all(np.isfinite(F)) or np.any(F <= 0):
        raise InvalidParameterError("F (Zhang-Kamrin g d / delta v) must be finite and > 0")
    return g / F


class NGF(Theory):
    r"""Nonlocal granular fluidity, steady form (Kamrin & Koval 2012; Henann & Kamrin 2013).

    .. math:: \dot\gamma = g \mu, \qquad
              A^2 d^2 \nabla^2 g = |\mu - \mu_s| (g - g_{loc}), \qquad
              g_{loc} = \sqrt{P/(\rho_s d^2)}\, \frac{\mu - \mu_s}{b \mu}
              \ (\mu > \mu_s), \quad 0 \ (\mu \le \mu_s),

    with :math:`\nabla^2 g = g''` (planar) or :math:`r^{-1}(r g')'` (annulus).
    The local limit (``A -> 0``) is the Bingham-like law ``mu = mu_s + b I``.

    Parameters
    ----------
    mu_s : float
        Static friction in (0, 10), default 0.3819; ``b`` in (0, 1e3) the local
        slope, default 0.9377; ``A`` in (0, 100) the nonlocal amplitude, default
        0.48: the glass-bead calibration of Henann & Kamrin, PNAS 110, 6730
        (2013).
    wall_fluidity : str
        Wall condition on ``g`` at both walls, a key of :data:`WALL_FLUIDITY`:
        ``"zero_flux"`` (default) or ``"local"``.
    phi : float
        Packing fraction that weighs the grains under a body force
        (``dP/dy = phi G``), used only when ``body_force != 0``; default 0.6.

    Notes
    -----
    At a given wall stress ratio the stress field is known, so the fluidity
    equation is linear in ``g``: it is solved by Chebyshev spectral elements
    (Lobatto collocation of degree ``n`` per element, ``g`` and ``g'``
    continuous; an element edge at the yield point ``mu = mu_s`` where the
    coefficients have a kink; elements no longer than 8 cooperativity lengths
    ``xi = A/|mu - mu_s|^{1/2}`` at the walls, and than 10 d).  The velocity is
    the spectral integral of ``gdot`` with ``V(H) = 0``; the wall stress follows
    from a bracketed root of ``V(0) = U`` in ``log(mu_max - mu_s)``.  NGF
    predicts no packing fraction and no fluctuation (see
    :func:`fluctuation_from_fluidity`); the fluidity ``g`` is returned in
    ``diagnostics["fluidity"]``.  Lengths in d, stresses in P, speeds in
    ``(P/rho_s)**0.5``.
    """

    name = "ngf"
    parameters = ("mu_s", "b", "A", "wall_fluidity", "phi")
    predicts = frozenset({"velocity"})

    def __init__(self, mu_s: float = 0.3819, b: float = 0.9377, A: float = 0.48,
                 wall_fluidity: str = "zero_flux", phi: float = 0.6):
        # upper bounds far beyond any calibration, where the root finder's exponentials and
        # the element layout would overflow
        self.mu_s = check_positive("mu_s", mu_s, upper=10.0)
        self.b = check_positive("b", b, upper=1e3)
        self.A = check_positive("A", A, upper=100.0)
        if not isinstance(wall_fluidity, str) or wall_fluidity not in WALL_FLUIDITY:
            raise InvalidParameterError(
                f"wall_fluidity must be one of {sorted(WALL_FLUIDITY)}, got {wall_fluidity!r}")
        self.wall_fluidity = wall_fluidity
        self.phi = check_positive("phi", phi, upper=1.0)

    def local_fluidity(self, mu, P=1.0):
        """``g_loc = sqrt(P) (mu - mu_s)/(b mu)`` for ``mu > mu_s``, else 0."""
        mu = np.asarray(mu, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.sqrt(P) * (mu - self.mu_s) / (self.b * mu)
        return np.where(mu > self.mu_s, g, 0.0)

    # -- linear solve at a given stress field ---------------------------------------------
    def _layout(self, sf, mu_w, p):
        """Element edges: a break at the yield point; lengths <= 8 xi_wall and <= 10 d."""
        H = sf.height
        ratio = self.mu_s / mu_w
        pieces = [0.0, H]
        if sf.shape_max > ratio and (sf.annular or sf.body_force != 0.0):
            yc = sf.crossing(ratio)
            if 1e-6 * H < yc < H * (1 - 1e-6):
                pieces = [0.0, yc, H]
        c_wall = max(abs(mu_w * float(sf.shape(0.0)) - self.mu_s),
                     abs(mu_w * float(sf.shape(H)) - self.mu_s), 1e-300)
        lmax = min(10.0, 8.0 * self.A / math.sqrt(c_wall))
        counts = [max(1, math.ceil((hi - lo) / lmax)) for lo, hi in itertools.pairwise(pieces)]
        if sum(counts) > _MAX_ELEMENTS:  # unresolvable: do not build the grid
            return None
        edges = [0.0]
        for (lo, hi), m in zip(itertools.pairwise(pieces), counts):
            edges.extend(np.linspace(lo, hi, m + 1)[1:])
        return np.asarray(edges)

    def _fluidity(self, sf, mu_w, p):
        """Fluidity at every element node for wall stress ratio ``mu_w``: (edges, y (K, p+1),
        g)."""
        edges = self._layout(sf, mu_w, p)
        if edges is None:
            return None, None, None
        K = len(edges) - 1
        x, D, D2, _ = _element(p)
        a, b = edges[:-1, None], edges[1:, None]
        L = (b - a)[:, 0]
        y = 0.5 * (a + b) + 0.5 * (b - a) * x[None, :]
        mu = mu_w * sf.shape(y)
        P = sf.pressure(y)
        c = np.abs(mu - self.mu_s)
        gloc = self.local_fluidity(mu, P)
        q = p + 1
        s = (2.0 / L)[:, None, None]
        De = s * D[None]  # (K, q, q)
        block = self.A**2 * (s**2 * D2[None])
        if sf.annular:
            block += self.A**2 * (1.0 / sf.radius(y))[:, :, None] * De
        diag = np.arange(q)
        block[:, diag, diag] -= c
        rhs = -c * gloc
        lower, upper = q, q - 1
        pat = _pattern(K, p)
        # LAPACK gbsv band storage: ``lower`` spare rows on top for the fill-in of pivoting
        ab = np.zeros((2 * lower + upper + 1, K * q))
        ab[pat["interior"]] = block[:, 1:p, :].ravel()
        if K > 1:  # flux continuity (left rows of elements e >= 1), continuity of g (right rows)
            ab[pat["flux_prev"]] = De[:-1, p, :].ravel()
            ab[pat["flux_next"]] = -De[1:, 0, :].ravel()
            ab[pat["cont"]] = 1.0
            ab[pat["cont_next"]] = -1.0
            rhs[1:, 0] = 0.0
            rhs[:-1, p] = 0.0
        if self.wall_fluidity == "zero_flux":
            ab[pat["wall0"]] = De[0, 0]
            ab[pat["wallH"]] = De[-1, p]
            rhs[0, 0] = rhs[-1, p] = 0.0
        else:
            ab[lower + upper, 0] = 1.0
            ab[lower + upper, K * q - 1] = 1.0
            rhs[0, 0], rhs[-1, p] = gloc[0, 0], gloc[-1, p]
        _, _, g, info = lapack.dgbsv(lower, upper, ab, rhs.ravel(), overwrite_ab=1,
                                     overwrite_b=1)
        if info != 0:  # singular collocation matrix: report as unresolved
            return edges, None, None
        return edges, y, g.reshape(K, q)

    def _velocity(self, sf, mu_w, y, g, edges, p):
        """``V`` at every node (K, p+1) from ``gdot = g mu``, ``V(H) = 0``."""
        _, _, _, S = _element(p)
        gdot = g * mu_w * sf.shape(y)
        f = gdot / sf.radius(y)
        half = 0.5 * np.diff(edges)[:, None]
        cum = half * (f @ S.T)  # int from element's left edge to node
        to_end = cum[:, -1:] - cum  # node -> element's right edge
        totals = cum[:, -1]
        after = np.concatenate([np.cumsum(totals[::-1])[::-1][1:], [0.0]])
        return (to_end + after[:, None]) * sf.radius(y), gdot

    def _wall_speed(self, sf, mu_w, p):
        edges, y, g = self._fluidity(sf, mu_w, p)
        if g is None:
            return math.nan
        V, _ = self._velocity(sf, mu_w, y, g, edges, p)
        return float(V[0, 0])

    def _solve_mu(self, sf, U, p, guess=None, step=None):
        """Wall stress ratio for wall speed ``U``: root in ``t = log(mu_max - mu_s)``.

        The bracket grows from the guess by ``step`` in ``t``, doubling.
        """
        smax = sf.shape_max
        logU = math.log(U)
        calls = [0]

        def f(t):
            calls[0] += 1
            mu_w = (self.mu_s + math.exp(t)) / smax
            v = self._wall_speed(sf, mu_w, p)
            if not math.isfinite(v):
                raise _Unresolved(mu_w)
            return math.log(max(v, 1e-300)) - logU

        t0 = math.log(self.b * U / sf.height) if guess is None else math.log(guess * smax
                                                                             - self.mu_s)
        step0 = step if step is not None else (0.5 if guess is not None else 1.5)
        lo = hi = t0
        flo = fhi = f(t0)
        step = step0
        while flo > 0 and calls[0] < 200:
            lo -= step
            step *= 2
            flo = f(lo)
        step = step0
        while fhi < 0 and calls[0] < 400:
            hi += step
            step *= 2
            fhi = f(hi)
        if flo > 0 or fhi < 0:
            return math.nan, calls[0]
        if flo == 0 or fhi == 0:
            t = lo if flo == 0 else hi
        else:
            t = brentq(f, lo, hi, xtol=1e-13, rtol=4 * np.finfo(float).eps)
        return (self.mu_s + math.exp(t)) / smax, calls[0]

    def _prepare(self, U, height, inner_radius, body_force, n):
        U, H, R, G = check_cell(U, height, inner_radius, body_force)
        p = check_resolution(n, 24, 4, 200, "Chebyshev degree per element")
        return U, H, R, G, p, stress_field(H, R, G, self.phi)

    def _local_guess(self, sf, U):
        """Wall stress ratio of the local law (A -> 0) in the annulus, a start for the root.

        ``U = R/(2b) int_{m_end}^{mu_w} (1 - mu_s/m) dm`` with
        ``m_end = max(mu_s, mu_w R^2/(R+H)^2)``; None for the planar cells.
        """
        if not sf.annular:
            return None
        R, H, ms = sf.inner_radius, sf.height, self.mu_s

        def speed(mu_w):
            m = max(ms, mu_w * (R / (R + H)) ** 2)
            return R / (2 * self.b) * ((mu_w - m) - ms * math.log(mu_w / m)) - U

        hi = ms + self.b * U / H * 4.0 + 1e-12
        while speed(hi) < 0:
            hi = ms + 2 * (hi - ms)
        return brentq(speed, ms, hi, xtol=1e-14)

    def _root(self, sf, U, p, guess=None, step=None):
        try:
            mu_w, calls = self._solve_mu(sf, U, p, guess, step)
        except _Unresolved as exc:
            return math.nan, 0, 2, (
                f"fluidity equation unsolved at mu_w={exc.mu_w:.4g}: the cooperativity length "
                f"needs more than {_MAX_ELEMENTS} elements (gap too wide for A={self.A}) or "
                f"the collocation matrix is singular")
        if not math.isfinite(mu_w):
            return math.nan, calls, 2, "no bracket for the wall stress found"
        return mu_w, calls, 0, "steady flowing state found"

    def solve_cell(self, U: float, height: float, *, inner_radius: float | None = None,
                   body_force: float = 0.0, n: int | None = None) -> TheoryResult:
        """Steady state at wall speed ``U`` ((P/rho_s)^1/2) in a gap ``height`` (d).

        ``n`` is the Chebyshev degree per element (default 24); ``y`` holds the
        element nodes (element edges once).
        """
        U, H, R, G, p, sf = self._prepare(U, height, inner_radius, body_force, n)
        base = {"theory": self.name, "U": U, "height": H, "inner_radius": R, "body_force": G,
                    "params": self.params()}
        mu_w, calls, status, msg = self._root(sf, U, p, self._local_guess(sf, U))
        if status:
            return TheoryResult(status=status, message=msg,
                                diagnostics={"function_calls": calls}, **base)
        edges, y, g = self._fluidity(sf, mu_w, p)
        V, gdot = self._velocity(sf, mu_w, y, g, edges, p)
        keep = np.ones(y.shape, dtype=bool)
        keep[1:, 0] = False  # element edges once
        mu = mu_w * sf.shape(y)
        coef = np.polynomial.chebyshev.chebfit(_element(p)[0], g.T, p)  # (p+1, K)
        scale = max(float(np.abs(g).max()), 1e-300)
        diag = {"function_calls": calls, "elements": len(edges) - 1, "degree": p,
                "edges": edges, "fluidity": g[keep],
                "local_fluidity": self.local_fluidity(mu, sf.pressure(y))[keep],
                "chebyshev_tail": float(np.abs(coef[-2:]).max() / scale),
                "velocity_residual": abs(V[0, 0] - U) / U}
        return TheoryResult(status=status, message=msg, y=y[keep], velocity=V[keep] / U,
                            friction=mu_w, stress_ratio=mu[keep], shear_rate=gdot[keep],
                            pressure=None if G == 0.0 else sf.pressure(y[keep]),
                            diagnostics=diag, pieces=np.asarray(edges, float).copy(), **base)

    def flow_curve(self, U, height: float, *, inner_radius: float | None = None,
                   body_force: float = 0.0, n: int | None = None) -> TheoryFlowCurve:
        """Wall friction at every speed of ``U`` (1-D array); each root starts from its
        neighbour's."""
        U = check_speeds(U)
        fr = np.full(U.shape, np.nan)
        st = np.zeros(U.shape, dtype=int)
        msgs = []
        done = []  # (log U, t = log(mu_max - mu_s)) of the last roots found
        for i in np.argsort(U, kind="stable"):
            u, _H, _R, _G, p, sf = self._prepare(U[i], height, inner_radius, body_force, n)
            smax = sf.shape_max
            # start from the neighbours' roots when close by (factor 3 in U): linear
            # extrapolation in (log U, t) from two, the last one from one
            step = None
            if done and u < 3 * math.exp(done[-1][0]):
                if len(done) > 1 and done[-1][0] > done[-2][0]:
                    (x1, t1), (x2, t2) = done[-2], done[-1]
                    t0 = t2 + (t2 - t1) * (math.log(u) - x2) / (x2 - x1)
                    step = 0.05
                else:
                    t0 = done[-1][1]
                g0 = (self.mu_s + math.exp(t0)) / smax
            else:
                g0 = self._local_guess(sf, u)
            mu_w, _, status, msg = self._root(sf, u, p, g0, step)
            st[i] = status
            if status == 0:
                fr[i] = mu_w
                done = [*done[-1:], (math.log(u), math.log(mu_w * smax - self.mu_s))]
            else:
                msgs.append(f"U={u:.4g}: {msg}")
        return TheoryFlowCurve(self.name, U, fr, st, float(height), inner_radius,
                               float(body_force), msgs, self.params())


class _Unresolved(Exception):
    """The layout would need more elements than allowed (internal)."""

    def __init__(self, mu_w):
        super().__init__(mu_w)
        self.mu_w = mu_w
