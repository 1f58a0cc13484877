"""Fixed-node quadrature rules and Chebyshev tools used by the exact solvers (private)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["gauss_legendre", "tanh_sinh", "cheb", "clenshaw_curtis", "barycentric",
           "segment_nodes", "segment_coefficients", "segment_eval"]


@lru_cache(maxsize=32)
def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


@lru_cache(maxsize=32)
def tanh_sinh(level: int = 6, h0: float = 1.0, tmax: float = 3.2) -> tuple[np.ndarray, np.ndarray]:
    """Double-exponential (tanh-sinh) nodes and weights on [0, 1].

    Integrable algebraic endpoint singularities such as ``t**(2 beta - 2)`` are
    integrated to near machine precision; the step is ``h0 / 2**(level-1)``.
    Nodes that round to the endpoints are dropped.
    """
    h = h0 / 2 ** (level - 1)
    k = np.arange(-int(tmax / h), int(tmax / h) + 1)
    t = k * h
    u = 0.5 * np.pi * np.sinh(t)
    # x = (1 + tanh u)/2 computed without cancellation near both ends
    x = 1.0 / (1.0 + np.exp(-2.0 * u))
    w = 0.5 * h * 0.5 * np.pi * np.cosh(t) / np.cosh(u) ** 2
    keep = (x > 0.0) & (x < 1.0) & (w > 0.0)
    return x[keep], w[keep]


@lru_cache(maxsize=16)
def cheb(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev-Gauss-Lobatto points on [-1, 1] (descending) and differentiation matrix."""
    if n == 0:
        return np.array([1.0]), np.zeros((1, 1))
    x = np.cos(np.pi * np.arange(n + 1) / n)
    c = np.ones(n + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(n + 1)
    X = np.tile(x, (n + 1, 1)).T
    dX = X - X.T
    D = np.outer(c, 1.0 / c) / (dX + np.eye(n + 1))
    D -= np.diag(D.sum(axis=1))
    return x, D


@lru_cache(maxsize=16)
def clenshaw_curtis(n: int) -> np.ndarray:
    """Clenshaw-Curtis weights on [-1, 1] for the points of :func:`cheb`."""
    theta = np.pi * np.arange(n + 1) / n
    w = np.zeros(n + 1)
    v = np.ones(n - 1)
    if n % 2 == 0:
        w[0] = w[n] = 1.0 / (n**2 - 1)
        for k in range(1, n // 2):
            v -= 2.0 * np.cos(2 * k * theta[1:-1]) / (4 * k**2 - 1)
        v -= np.cos(n * theta[1:-1]) / (n**2 - 1)
    else:
        w[0] = w[n] = 1.0 / n**2
        for k in range(1, (n - 1) // 2 + 1):
            v -= 2.0 * np.cos(2 * k * theta[1:-1]) / (4 * k**2 - 1)
    w[1:-1] = 2.0 * v / n
    return w


def segment_nodes(edges: np.ndarray, degree: int) -> np.ndarray:
    """First-kind Chebyshev points of every segment ``[edges[i], edges[i+1]]``: (nseg,
    degree+1)."""
    k = np.arange(degree + 1)
    cn = np.cos(np.pi * (k + 0.5) / (degree + 1))
    a, b = edges[:-1, None], edges[1:, None]
    return 0.5 * (a + b) + 0.5 * (b - a) * cn[None, :]


def segment_coefficients(values: np.ndarray) -> np.ndarray:
    """Chebyshev coefficients (nseg, degree+1) from values at :func:`segment_nodes`."""
    degree = values.shape[1] - 1
    k = np.arange(degree + 1)
    cn = np.cos(np.pi * (k + 0.5) / (degree + 1))
    T = np.cos(np.outer(k, np.arccos(cn)))
    coef = values @ T.T * (2.0 / (degree + 1))
    coef[:, 0] *= 0.5
    return coef


def segment_eval(edges: np.ndarray, coef: np.ndarray, z: np.ndarray, *, derivative: bool = False):
    """Evaluate a piecewise Chebyshev series at ``z`` (Clenshaw); optionally ``d/dz`` too."""
    seg = np.clip(np.searchsorted(edges, z) - 1, 0, len(edges) - 2)
    a, b = edges[seg], edges[seg + 1]
    u = (2 * z - a - b) / (b - a)
    cf = coef.T[:, seg]  # (degree+1, n): contiguous rows for the recurrence
    b1 = np.zeros_like(u)
    b2 = np.zeros_like(u)
    u2 = 2 * u
    for j in range(cf.shape[0] - 1, 0, -1):
        b1, b2 = u2 * b1 - b2 + cf[j], b1
    val = u * b1 - b2 + cf[0]
    if not derivative:
        return val
    n = cf.shape[0]
    dcf = np.zeros_like(cf)
    for j in range(n - 2, -1, -1):
        dcf[j] = (dcf[j + 2] if j + 2 < n else 0.0) + 2 * (j + 1) * cf[j + 1]
    dcf[0] *= 0.5
    c1 = np.zeros_like(u)
    c2 = np.zeros_like(u)
    for j in range(n - 1, 0, -1):
        c1, c2 = u2 * c1 - c2 + dcf[j], c1
    return val, (u * c1 - c2 + dcf[0]) * 2 / (b - a)


def barycentric(xn, fn, x):
    """Barycentric interpolation on Chebyshev-Lobatto points ``xn`` (any order)."""
    n = len(xn) - 1
    w = (-1.0) ** np.arange(n + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    diff = x[..., None] - xn
    exact = np.isclose(diff, 0.0, atol=1e-14, rtol=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = w / diff
        out = (c * fn).sum(-1) / c.sum(-1)
    hit = exact.any(-1)
    if np.any(hit):
        out = np.where(hit, fn[np.argmax(exact, axis=-1)], out)
    return out
