r"""The static error of a fitted spot centre (the ``ep`` column), four ways.

A least-squares fit of a grain's centre and amplitude ``theta`` to the bandpassed frame on
the pixels ``k`` of its fit disc has, to first order, the error

.. math:: \delta\theta = (J^T J)^{-1} J^T n, \qquad
          \mathrm{cov}\,\delta\theta = (J^T J)^{-1} J^T \Sigma J (J^T J)^{-1},

with ``J`` the Jacobian of the spot model on those pixels and ``n`` whatever the model
does not explain there (pixel noise, and light the model gets wrong), of covariance
``Sigma``.  The error models differ in what they assume of ``Sigma``:

``"frame"``
    ``Sigma = s^2 I`` with one ``s^2`` for the whole frame (the residual sum of squares
    of every fit disc over its degrees of freedom): the classic ``s^2 (J^T J)^{-1}``,
    exact for white pixel noise of one variance.
``"local"``
    ``Sigma = s_i^2 I`` with ``s_i^2`` the grain's own disc residual variance (over
    ``n_i - 3``): brighter spots (Poisson noise) and spots the model fits badly (a
    partly hidden grain, a blurred edge) get their own variance.
``"sandwich"``
    ``Sigma_kl = s^2 rho(k - l)``, ``rho`` the frame residual's spatial correlation on
    lags up to ``max_lag`` px, measured on the fit discs' pixels: residuals that are
    smooth over several pixels (a template that does not fit each grain, a blurred
    camera) move a centre more than the same variance of white noise would.
``"local_sandwich"``
    both: ``Sigma_kl = s_i^2 rho(k - l)``.

All four give the same number for white noise of one variance (up to the noise of
the estimates of ``s^2`` and ``rho``).  None knows which part of an error a grain keeps
from one frame to the next (a static error cancels in a step; docs/validation.md Sec.
10 (m) measures that part on the rendered movies).

Public API
----------
ERROR_MODELS
    The names above.
residual_correlation
    ``rho`` of a residual image on a set of pixels.
spot_errors
    The error per coordinate of each spot (px), for one error model.
occluded_spot_errors
    The same for the state of :func:`.occlusion.refine_occluded`.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidParameterError

__all__ = ["ERROR_MODELS", "occluded_spot_errors", "residual_correlation", "spot_errors"]

ERROR_MODELS = ("frame", "local", "sandwich", "local_sandwich")


def residual_correlation(residual, mask, max_lag: int) -> np.ndarray:
    """Correlation of ``residual`` (2-D) with itself at lags ``-max_lag..max_lag`` px
    over the pixel pairs both in ``mask``: array ``(2 L + 1, 2 L + 1)`` indexed ``[dy +
    L, dx + L]``, 1 at zero lag (NaN-free: lags no pair reaches are 0)."""
    L = int(max_lag)
    if L < 0:
        msg = f"max_lag must be >= 0 px, got {max_lag!r}"
        raise InvalidParameterError(msg)
    e = np.where(mask, np.asarray(residual, dtype=float), 0.0)
    m = np.asarray(mask, dtype=float)
    ny, nx = e.shape
    c0 = float((e * e).sum() / max(m.sum(), 1.0))
    rho = np.zeros((2 * L + 1, 2 * L + 1))
    if c0 <= 0:
        rho[L, L] = 1.0
        return rho
    for dy in range(-L, L + 1):
        for dx in range(-L, L + 1):
            ya, yb = max(0, -dy), min(ny, ny - dy)
            xa, xb = max(0, -dx), min(nx, nx - dx)
            if ya >= yb or xa >= xb:
                continue
            s = (slice(ya, yb), slice(xa, xb))
            t = (slice(ya + dy, yb + dy), slice(xa + dx, xb + dx))
            cnt = float((m[s] * m[t]).sum())
            if cnt > 0:
                rho[dy + L, dx + L] = float((e[s] * e[t]).sum() / cnt) / c0
    rho[L, L] = 1.0
    return rho


def spot_errors(count, offsets, jacobian, residual, *, model: str = "frame", rho=None,
                s2_frame: float | None = None):
    """Static error of each spot centre per coordinate (px).

    Parameters
    ----------
    count : (n,) int
        Pixels of each spot's fit disc.
    offsets : (n, P, 2) int
        Their ``(dx, dy)`` from the spot's rounded centre (px).
    jacobian : (n, P, 3)
        The model's derivatives there in ``(x_i, y_i, a_i)``.
    residual : (n, P)
        The fit's residual there.
    model : {"frame", "local", "sandwich", "local_sandwich"}
        What the residual is assumed to be (the module docstring).
    rho : 2-D array, optional
        :func:`residual_correlation` (needed by the two sandwich models).
    s2_frame : float, optional
        The frame's residual variance (default: every disc's residual sum of squares
        over ``sum(count) - 3 n``).

    Returns
    -------
    ndarray (n,)
        ``sqrt((cov_xx + cov_yy) / 2)``; NaN where the normal equations are singular
        or (local models) the disc has no more than 3 pixels.
    """
    if model not in ERROR_MODELS:
        msg = f"model must be one of {ERROR_MODELS}, got {model!r}"
        raise InvalidParameterError(msg)
    count = np.asarray(count, dtype=np.int64)
    J = np.asarray(jacobian, dtype=float)
    res = np.asarray(residual, dtype=float)
    n = count.size
    if n == 0:
        return np.empty(0)
    JtJ = np.einsum("npu,npv->nuv", J, J)
    det = np.linalg.det(JtJ)
    good = np.abs(det) > 1e-9 * np.prod(np.diagonal(JtJ, axis1=1, axis2=2), axis=1)
    JtJ[~good] = np.eye(3)
    C = np.linalg.inv(JtJ)
    ss = (res * res).sum(axis=1)
    if s2_frame is None:
        s2_frame = float(ss.sum() / max(count.sum() - 3 * n, 1))
    if model in ("local", "local_sandwich"):
        s2 = np.where(count > 3, ss / np.maximum(count - 3, 1), np.nan)
    else:
        s2 = np.full(n, float(s2_frame))
    if model in ("sandwich", "local_sandwich"):
        if rho is None:
            msg = f"model={model!r} needs rho (residual_correlation of the frame)"
            raise InvalidParameterError(msg)
        from ._error_kernels import sandwich_meat

        rho = np.ascontiguousarray(rho, dtype=float)
        L = (rho.shape[0] - 1) // 2
        meat = sandwich_meat(count, np.ascontiguousarray(offsets, dtype=np.int64),
                             np.ascontiguousarray(J), rho, L)
        cov = np.einsum("nuv,nvw,nwz->nuz", C, meat, C)
    else:
        cov = C
    var = s2 * 0.5 * np.clip(cov[:, 0, 0] + cov[:, 1, 1], 0, None)
    return np.where(good, np.sqrt(var), np.nan)


def occluded_spot_errors(e, x, y, a, fit_radius, ny, nx, step_px, pvals, ptr, idx, R, w,
                         model, lag=None):
    """:func:`spot_errors` of :func:`.occlusion.refine_occluded`'s spots from its state:
    the residual ``e`` (flat, ``ny * nx``), centres, amplitudes, the filtered profile
    ``pvals`` (knots ``step_px``), the grains in front (``ptr``, ``idx``) and the
    occluding disc ``R``, ``w``; ``rho`` on lags up to ``lag`` px (default
    ``ceil(fit_radius / 2)``)."""
    from . import _error_kernels as _ek  # numba-compiled when it imports

    count, off, J, res = _ek.disc_jacobians(e, x, y, a, fit_radius, ny, nx, step_px, pvals,
                                            ptr, idx, R, w, 1.0)
    rho = None
    if model in ("sandwich", "local_sandwich"):
        L = math.ceil(0.5 * fit_radius) if lag is None else int(lag)
        mask = np.zeros(ny * nx, dtype=bool)
        ix = np.rint(x).astype(np.int64)[:, None] + off[:, :, 0]
        iy = np.rint(y).astype(np.int64)[:, None] + off[:, :, 1]
        used = np.arange(off.shape[1])[None, :] < count[:, None]
        mask[(iy * nx + ix)[used]] = True
        rho = residual_correlation(e.reshape(ny, nx), mask.reshape(ny, nx), L)
    return spot_errors(count, off, J, res, model=model, rho=rho)
