"""Inner loop of :mod:`granshear.measure.spot_error` (compiled by numba when it imports).

For every spot, the pixels of its fit disc that steer it (transparency at least
``min_m``, as :func:`._occlusion_kernels.normal_equations`), their offsets from the spot's
rounded centre, the Jacobian of ``a_i p(|x - x_i|)`` times the transparency in
``(x_i, y_i, a_i)`` and the residual there.  The Jacobian is written out as in
:func:`._occlusion_kernels.normal_equations` and ``residual_ss`` (a shared per-pixel
helper made their hot loop 13 % slower): change the three together.  Without numba the
same function runs as plain Python (slow, same numbers).
"""

from __future__ import annotations

import numpy as np

from ._occlusion_kernels import _interp, _jit, _slope, transparency

__all__ = ["disc_jacobians", "sandwich_meat"]


@_jit
def disc_jacobians(e, x, y, a, radius, ny, nx, step, pvals, ptr, idx, R, w, min_m):
    """(count (n,), offsets (n, P, 2) int, J (n, P, 3), residual (n, P)), ``P`` the most
    pixels a disc of ``radius`` can hold; unused entries are zero."""
    n = x.size
    h = int(np.ceil(radius))
    P = (2 * h + 1) * (2 * h + 1)
    count = np.zeros(n, dtype=np.int64)
    off = np.zeros((n, P, 2), dtype=np.int64)
    J = np.zeros((n, P, 3))
    res = np.zeros((n, P))
    for i in range(n):
        ix = int(np.rint(x[i]))
        iy = int(np.rint(y[i]))
        c = 0
        for py in range(max(iy - h, 0), min(iy + h, ny - 1) + 1):
            for px in range(max(ix - h, 0), min(ix + h, nx - 1) + 1):
                dx = px - x[i]
                dy = py - y[i]
                r = np.hypot(dx, dy)
                if r > radius:
                    continue
                m = transparency(px, py, i, x, y, ptr, idx, R, w, -1)
                if m < min_m:
                    continue
                dp = _slope(r, step, pvals)
                rs = r if r > 1e-9 else 1.0
                off[i, c, 0] = px - ix
                off[i, c, 1] = py - iy
                J[i, c, 0] = -a[i] * dp * dx / rs * m
                J[i, c, 1] = -a[i] * dp * dy / rs * m
                J[i, c, 2] = _interp(r, step, pvals) * m
                res[i, c] = e[py * nx + px]
                c += 1
        count[i] = c
    return count, off, J, res


@_jit
def sandwich_meat(count, off, J, rho, L):
    """Per spot ``sum_{k, l} J_k J_l^T rho(off_k - off_l)`` over its disc pixels, ``rho``
    the residual's correlation on lags ``-L..L`` (zero beyond): (n, 3, 3)."""
    n = count.size
    out = np.zeros((n, 3, 3))
    for i in range(n):
        for k in range(count[i]):
            for q in range(count[i]):
                ddx = off[i, k, 0] - off[i, q, 0]
                ddy = off[i, k, 1] - off[i, q, 1]
                if ddx > L or ddx < -L or ddy > L or ddy < -L:
                    continue
                c = rho[ddy + L, ddx + L]
                if c == 0.0:
                    continue
                for u in range(3):
                    for v in range(3):
                        out[i, u, v] += J[i, k, u] * J[i, q, v] * c
    return out
