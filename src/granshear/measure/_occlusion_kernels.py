"""Inner loops of :mod:`granshear.measure.occlusion` (compiled by numba when it imports).

The model image is ``sum_i a_i T(|x - x_i|) prod_{j in front of i} (1 - d(|x - x_j|))``
with ``T`` the raw spot profile (piecewise linear on knots ``k * step``) and ``d`` the
soft disc of an occluding grain (1 inside ``R - w/2``, 0 beyond ``R + w/2``, linear in
between; ``Rg[j]`` the radius of grain ``j``, :func:`transparency` and
:func:`pair_refit_ss` take one ``R`` for all).  The grains in front of spot ``i`` are
``idx[ptr[i]:ptr[i + 1]]``.  Without
numba the same functions run as plain Python (slow, same numbers).
"""

from __future__ import annotations

import numpy as np

try:
    import numba

    _jit = numba.njit(cache=True)
    # inlined where it is called for every pixel: as a call, the per-grain radii array
    # it takes made the default refinement 10-15 % slower (argument passing per pixel)
    _jit_inline = numba.njit(cache=True, inline="always")
except ImportError:  # pragma: no cover - numba is part of the measure extra
    def _jit(f):
        return f

    _jit_inline = _jit

__all__ = ["front_radius_step", "normal_equations", "pair_quadratic_ss", "pair_refit_ss",
           "pair_ss", "render", "residual_ss", "transparency", "transparency_g"]


@_jit
def _interp(r, step, vals):
    """Piecewise-linear profile at ``r >= 0`` (``vals[-1] = 0``: zero beyond)."""
    K = vals.size - 1
    u = r / step
    j = int(u)
    if j >= K:
        return 0.0
    f = u - j
    return vals[j] * (1.0 - f) + vals[j + 1] * f


@_jit
def _slope(r, step, vals):
    """d profile / d r (piecewise constant)."""
    K = vals.size - 1
    j = int(r / step)
    if j >= K:
        return 0.0
    return (vals[j + 1] - vals[j]) / step


@_jit
def _disc(r, R, w):
    """Opacity of an occluding grain at distance ``r`` from its centre."""
    if w <= 0.0:
        return 1.0 if r < R else 0.0
    u = (R + 0.5 * w - r) / w
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u


@_jit
def transparency(px, py, i, x, y, ptr, idx, R, w, skip):
    """prod over the grains in front of ``i`` (but ``skip``) of ``1 - d`` at pixel (px, py)."""
    m = 1.0
    reach2 = (R + 0.5 * w) ** 2
    for q in range(ptr[i], ptr[i + 1]):
        j = idx[q]
        if j == skip:
            continue
        dx = px - x[j]
        dy = py - y[j]
        if dx * dx + dy * dy >= reach2:  # beyond the occluder's edge: no sqrt needed
            continue
        m *= 1.0 - _disc(np.hypot(dx, dy), R, w)
        if m == 0.0:
            break
    return m


@_jit_inline
def transparency_g(px, py, i, x, y, ptr, idx, Rg, w, skip):
    """:func:`transparency` with each occluder's own radius ``Rg[j]``."""
    m = 1.0
    for q in range(ptr[i], ptr[i + 1]):
        j = idx[q]
        if j == skip:
            continue
        dx = px - x[j]
        dy = py - y[j]
        reach = Rg[j] + 0.5 * w
        if dx * dx + dy * dy >= reach * reach:
            continue
        m *= 1.0 - _disc(np.hypot(dx, dy), Rg[j], w)
        if m == 0.0:
            break
    return m


@_jit
def render(x, y, a, step, vals, ny, nx, ptr, idx, Rg, w):
    """The raw model image (flat, ny * nx)."""
    out = np.zeros(ny * nx)
    support = step * (vals.size - 1)
    h = int(np.ceil(support))
    for i in range(x.size):
        ix = int(np.rint(x[i]))
        iy = int(np.rint(y[i]))
        s2 = support * support
        for py in range(max(iy - h, 0), min(iy + h, ny - 1) + 1):
            for px in range(max(ix - h, 0), min(ix + h, nx - 1) + 1):
                dx = px - x[i]
                dy = py - y[i]
                if dx * dx + dy * dy >= s2:
                    continue
                r = np.hypot(dx, dy)
                if r >= support:
                    continue
                v = a[i] * _interp(r, step, vals)
                if v == 0.0:
                    continue
                out[py * nx + px] += v * transparency_g(px, py, i, x, y, ptr, idx, Rg, w, -1)
    return out


@_jit
def normal_equations(e, x, y, a, radius, ny, nx, step, pvals, ptr, idx, Rg, w, min_m):
    """Per spot ``J^T J`` (n, 3, 3) and ``J^T e`` (n, 3) over the pixels of its fit disc
    whose transparency is at least ``min_m``, ``J`` the derivatives of ``a p(|x - x_i|)``
    (``p``: the filtered spot, ``pvals``) in (x_i, y_i, a_i) times the transparency;
    and the number of those pixels."""
    n = x.size
    JtJ = np.zeros((n, 3, 3))
    Jte = np.zeros((n, 3))
    count = 0
    h = int(np.ceil(radius))
    for i in range(n):
        ix = int(np.rint(x[i]))
        iy = int(np.rint(y[i]))
        for py in range(max(iy - h, 0), min(iy + h, ny - 1) + 1):
            for px in range(max(ix - h, 0), min(ix + h, nx - 1) + 1):
                dx = px - x[i]
                dy = py - y[i]
                r = np.hypot(dx, dy)
                if r > radius:
                    continue
                m = transparency_g(px, py, i, x, y, ptr, idx, Rg, w, -1)
                if m < min_m:
                    continue
                count += 1
                p = _interp(r, step, pvals)
                dp = _slope(r, step, pvals)
                rs = r if r > 1e-9 else 1.0
                j0 = -a[i] * dp * dx / rs * m
                j1 = -a[i] * dp * dy / rs * m
                j2 = p * m
                ee = e[py * nx + px]
                Jte[i, 0] += j0 * ee
                Jte[i, 1] += j1 * ee
                Jte[i, 2] += j2 * ee
                JtJ[i, 0, 0] += j0 * j0
                JtJ[i, 0, 1] += j0 * j1
                JtJ[i, 0, 2] += j0 * j2
                JtJ[i, 1, 1] += j1 * j1
                JtJ[i, 1, 2] += j1 * j2
                JtJ[i, 2, 2] += j2 * j2
        JtJ[i, 1, 0] = JtJ[i, 0, 1]
        JtJ[i, 2, 0] = JtJ[i, 0, 2]
        JtJ[i, 2, 1] = JtJ[i, 1, 2]
    return JtJ, Jte, count


@_jit
def residual_ss(e, x, y, a, radius, ny, nx, step, pvals, ptr, idx, Rg, w, min_m, st):
    """Sum over all fit discs of ``(e - J step)^2``: the residual after the last step.

    ``J`` is :func:`normal_equations`' Jacobian, written out again on purpose: one shared
    per-pixel helper (numba, inlined or not) made a frame 13 % slower (108-110 against
    95-96 ms on the shipped clip, ``benchmarks/bench_occlusion.py``).  Change both together,
    and :func:`._error_kernels.disc_jacobians` (the same Jacobian, stored per pixel for
    the non-default error models) with them.
    """
    total = 0.0
    h = int(np.ceil(radius))
    for i in range(x.size):
        ix = int(np.rint(x[i]))
        iy = int(np.rint(y[i]))
        for py in range(max(iy - h, 0), min(iy + h, ny - 1) + 1):
            for px in range(max(ix - h, 0), min(ix + h, nx - 1) + 1):
                dx = px - x[i]
                dy = py - y[i]
                r = np.hypot(dx, dy)
                if r > radius:
                    continue
                m = transparency_g(px, py, i, x, y, ptr, idx, Rg, w, -1)
                if m < min_m:
                    continue
                p = _interp(r, step, pvals)
                dp = _slope(r, step, pvals)
                rs = r if r > 1e-9 else 1.0
                v = e[py * nx + px] - m * (-a[i] * dp * dx / rs * st[i, 0]
                                           - a[i] * dp * dy / rs * st[i, 1] + p * st[i, 2])
                total += v * v
    return total


@_jit
def pair_ss(e, x, y, a, step, vals, ny, nx, ptr, idx, Rg, w, pi, pj):
    """Residual sum of squares of each pair (pi[k], pj[k]) under its three orders.

    Column 0: neither hides the other; 1: ``pi`` in front of ``pj``; 2: ``pj`` in
    front of ``pi``.  Everything else is held as modelled: ``e`` is the residual of
    the current model, and the pair's own light is swapped for each order's on the
    pixels where an order changes it (within ``R + w/2`` of either centre; ``Rg`` each grain's
    occluder radius).
    """
    out = np.zeros((pi.size, 3))
    support = step * (vals.size - 1)
    for k in range(pi.size):
        i = pi[k]
        j = pj[k]
        cur_ij = False  # is j currently in front of i, or i of j?
        cur_ji = False
        for q in range(ptr[i], ptr[i + 1]):
            if idx[q] == j:
                cur_ij = True
        for q in range(ptr[j], ptr[j + 1]):
            if idx[q] == i:
                cur_ji = True
        reach = max(Rg[i], Rg[j]) + 0.5 * w
        x0 = min(x[i], x[j]) - reach
        x1 = max(x[i], x[j]) + reach
        y0 = min(y[i], y[j]) - reach
        y1 = max(y[i], y[j]) + reach
        s0 = s1 = s2 = 0.0
        for py in range(max(int(np.floor(y0)), 0), min(int(np.ceil(y1)), ny - 1) + 1):
            for px in range(max(int(np.floor(x0)), 0), min(int(np.ceil(x1)), nx - 1) + 1):
                ri = np.hypot(px - x[i], py - y[i])
                rj = np.hypot(px - x[j], py - y[j])
                if ri > reach and rj > reach:
                    continue
                di = _disc(ri, Rg[i], w)
                dj = _disc(rj, Rg[j], w)
                ti = 0.0
                tj = 0.0
                if ri < support:
                    ti = a[i] * _interp(ri, step, vals) * transparency_g(
                        px, py, i, x, y, ptr, idx, Rg, w, j)
                if rj < support:
                    tj = a[j] * _interp(rj, step, vals) * transparency_g(
                        px, py, j, x, y, ptr, idx, Rg, w, i)
                cur = ti * (1.0 - dj if cur_ij else 1.0) + tj * (1.0 - di if cur_ji else 1.0)
                base = e[py * nx + px] + cur
                v0 = base - ti - tj
                v1 = base - ti - tj * (1.0 - di)
                v2 = base - ti * (1.0 - dj) - tj
                s0 += v0 * v0
                s1 += v1 * v1
                s2 += v2 * v2
        out[k, 0] = s0
        out[k, 1] = s1
        out[k, 2] = s2
    return out


@_jit
def pair_refit_ss(E, x, y, a, step, vals, ny, nx, ptr, idx, R, w, pi, pj, n_steps,
                  max_shift, predict):
    """Residual sum of squares of each pair (pi[k], pj[k]) under its three orders, each
    at the pair's own least-squares fit under that order.

    Column 0: neither hides the other; 1: ``pi`` in front of ``pj``; 2: ``pj`` in front
    of ``pi``.  ``E`` is the *raw* residual of the current model (frame minus
    :func:`render`, flat).  On the pixels within the spot's support (or the occluder's
    reach) of either current centre, the pair's current light is added back and, for
    each order, the two centres, the two amplitudes and a constant background are fitted
    by ``n_steps`` Gauss-Newton steps (Levenberg-damped, centres moving at most
    ``max_shift`` px a step); the other grains, and the third grains' occlusion of the
    pair, are held as modelled.  The same pixels serve every order, so the three sums
    compare the orders' best fits (a likelihood ratio with equal parameter counts).
    With ``predict`` the last step is not taken: its sum is the Gauss-Newton model's,
    ``S - 2 g.d + d.A.d`` (one pass over the pixels fewer).  The per-pixel model and
    Jacobian are written out again in :func:`pair_quadratic_ss` (for speed, as
    :func:`normal_equations`' are elsewhere); change both together.
    """
    out = np.zeros((pi.size, 3))
    reach = R + 0.5 * w
    support = step * (vals.size - 1)
    win = max(support, reach)
    win2 = win * win
    reach2 = reach * reach
    for k in range(pi.size):
        i = pi[k]
        j = pj[k]
        cur_ij = False  # j currently in front of i
        cur_ji = False
        for q in range(ptr[i], ptr[i + 1]):
            if idx[q] == j:
                cur_ij = True
        for q in range(ptr[j], ptr[j + 1]):
            if idx[q] == i:
                cur_ji = True
        x0 = max(int(np.floor(min(x[i], x[j]) - win)), 0)
        x1 = min(int(np.ceil(max(x[i], x[j]) + win)), nx - 1)
        y0 = max(int(np.floor(min(y[i], y[j]) - win)), 0)
        y1 = min(int(np.ceil(max(y[i], y[j]) + win)), ny - 1)
        m = max((x1 - x0 + 1) * (y1 - y0 + 1), 0)
        PX = np.empty(m)
        PY = np.empty(m)
        B = np.empty(m)
        Mi = np.empty(m)
        Mj = np.empty(m)
        npx = 0
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                dxi = px - x[i]
                dyi = py - y[i]
                dxj = px - x[j]
                dyj = py - y[j]
                if dxi * dxi + dyi * dyi >= win2 and dxj * dxj + dyj * dyj >= win2:
                    continue
                ri = np.hypot(dxi, dyi)
                rj = np.hypot(dxj, dyj)
                mi = transparency(px, py, i, x, y, ptr, idx, R, w, j)
                mj = transparency(px, py, j, x, y, ptr, idx, R, w, i)
                ti = a[i] * _interp(ri, step, vals) * mi
                tj = a[j] * _interp(rj, step, vals) * mj
                cur = ti * (1.0 - _disc(rj, R, w) if cur_ij else 1.0) \
                    + tj * (1.0 - _disc(ri, R, w) if cur_ji else 1.0)
                PX[npx] = px
                PY[npx] = py
                B[npx] = E[py * nx + px] + cur
                Mi[npx] = mi
                Mj[npx] = mj
                npx += 1
        for o in range(3):
            p = np.array([x[i], y[i], a[i], x[j], y[j], a[j], 0.0])
            ss = 0.0
            for it in range(n_steps + 1):
                A = np.zeros((7, 7))
                g = np.zeros(7)
                J = np.zeros(7)
                ss = 0.0
                for q in range(npx):
                    dxi = PX[q] - p[0]
                    dyi = PY[q] - p[1]
                    dxj = PX[q] - p[3]
                    dyj = PY[q] - p[4]
                    ri = np.hypot(dxi, dyi)
                    rj = np.hypot(dxj, dyj)
                    Ti = _interp(ri, step, vals)
                    Tj = _interp(rj, step, vals)
                    sTi = _slope(ri, step, vals)
                    sTj = _slope(rj, step, vals)
                    # opacity and its slope in r of each grain as an occluder
                    di = 0.0
                    ddi = 0.0
                    dj = 0.0
                    ddj = 0.0
                    if dxi * dxi + dyi * dyi < reach2:
                        di = _disc(ri, R, w)
                        if w > 0.0 and 0.0 < di < 1.0:
                            ddi = -1.0 / w
                    if dxj * dxj + dyj * dyj < reach2:
                        dj = _disc(rj, R, w)
                        if w > 0.0 and 0.0 < dj < 1.0:
                            ddj = -1.0 / w
                    hi = 1.0 - dj if o == 2 else 1.0
                    hj = 1.0 - di if o == 1 else 1.0
                    Li = p[2] * Ti * Mi[q]
                    Lj = p[5] * Tj * Mj[q]
                    res = B[q] - Li * hi - Lj * hj - p[6]
                    ss += res * res
                    if it == n_steps:
                        continue
                    rsi = ri if ri > 1e-9 else 1.0
                    rsj = rj if rj > 1e-9 else 1.0
                    J[0] = -p[2] * sTi * dxi / rsi * Mi[q] * hi
                    J[1] = -p[2] * sTi * dyi / rsi * Mi[q] * hi
                    J[2] = Ti * Mi[q] * hi
                    J[3] = -p[5] * sTj * dxj / rsj * Mj[q] * hj
                    J[4] = -p[5] * sTj * dyj / rsj * Mj[q] * hj
                    J[5] = Tj * Mj[q] * hj
                    J[6] = 1.0
                    if o == 1:  # j's light under i's edge: moves with i
                        J[0] += Lj * ddi * dxi / rsi
                        J[1] += Lj * ddi * dyi / rsi
                    elif o == 2:
                        J[3] += Li * ddj * dxj / rsj
                        J[4] += Li * ddj * dyj / rsj
                    for u in range(7):
                        g[u] += J[u] * res
                        for v in range(u, 7):
                            A[u, v] += J[u] * J[v]
                if it == n_steps:
                    break
                for u in range(7):
                    for v in range(u):
                        A[u, v] = A[v, u]
                A0 = A.copy()
                for u in range(7):
                    A[u, u] = A[u, u] * (1.0 + 1e-3) + 1e-12
                d = np.linalg.solve(A, g)
                for c in (0, 3):
                    s = np.hypot(d[c], d[c + 1])
                    if s > max_shift:
                        d[c] *= max_shift / s
                        d[c + 1] *= max_shift / s
                if predict and it == n_steps - 1:
                    ss = ss - 2.0 * np.dot(g, d) + np.dot(d, A0 @ d)
                    break
                for u in range(7):
                    p[u] += d[u]
                p[2] = max(p[2], 0.0)  # light is not negative
                p[5] = max(p[5], 0.0)
            out[k, o] = ss
    return out


@_jit
def pair_quadratic_ss(E, x, y, a, step, vals, ny, nx, ptr, idx, Rg, w, pi, pj, max_shift):
    """:func:`pair_refit_ss` with one step, predicted (``n_steps=1, predict=True``), in
    one pass over each pair's pixels for the three orders together: the same sums (to
    rounding) at a third of the pixel work.  The per-pixel model and Jacobian are
    :func:`pair_refit_ss`'s, written out again for speed; change both together."""
    out = np.zeros((pi.size, 3))
    support = step * (vals.size - 1)
    A = np.zeros((3, 7, 7))
    g = np.zeros((3, 7))
    J = np.zeros(7)
    ss = np.zeros(3)
    for k in range(pi.size):
        i = pi[k]
        j = pj[k]
        cur_ij = False  # j currently in front of i
        cur_ji = False
        for q in range(ptr[i], ptr[i + 1]):
            if idx[q] == j:
                cur_ij = True
        for q in range(ptr[j], ptr[j + 1]):
            if idx[q] == i:
                cur_ji = True
        reach_i = Rg[i] + 0.5 * w
        reach_j = Rg[j] + 0.5 * w
        win = max(support, reach_i, reach_j)
        win2 = win * win
        x0 = max(int(np.floor(min(x[i], x[j]) - win)), 0)
        x1 = min(int(np.ceil(max(x[i], x[j]) + win)), nx - 1)
        y0 = max(int(np.floor(min(y[i], y[j]) - win)), 0)
        y1 = min(int(np.ceil(max(y[i], y[j]) + win)), ny - 1)
        A[:] = 0.0
        g[:] = 0.0
        ss[:] = 0.0
        ai = a[i]
        aj = a[j]
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                dxi = px - x[i]
                dyi = py - y[i]
                dxj = px - x[j]
                dyj = py - y[j]
                ri2 = dxi * dxi + dyi * dyi
                rj2 = dxj * dxj + dyj * dyj
                if ri2 >= win2 and rj2 >= win2:
                    continue
                ri = np.sqrt(ri2)
                rj = np.sqrt(rj2)
                mi = transparency_g(px, py, i, x, y, ptr, idx, Rg, w, j)
                mj = transparency_g(px, py, j, x, y, ptr, idx, Rg, w, i)
                Ti = _interp(ri, step, vals)
                Tj = _interp(rj, step, vals)
                di = 0.0
                ddi = 0.0
                dj = 0.0
                ddj = 0.0
                if ri2 < reach_i * reach_i:
                    di = _disc(ri, Rg[i], w)
                    if w > 0.0 and 0.0 < di < 1.0:
                        ddi = -1.0 / w
                if rj2 < reach_j * reach_j:
                    dj = _disc(rj, Rg[j], w)
                    if w > 0.0 and 0.0 < dj < 1.0:
                        ddj = -1.0 / w
                Li = ai * Ti * mi
                Lj = aj * Tj * mj
                cur = Li * (1.0 - dj if cur_ij else 1.0) + Lj * (1.0 - di if cur_ji else 1.0)
                b = E[py * nx + px] + cur
                sTi = _slope(ri, step, vals)
                sTj = _slope(rj, step, vals)
                rsi = ri if ri > 1e-9 else 1.0
                rsj = rj if rj > 1e-9 else 1.0
                gxi = -ai * sTi * dxi / rsi * mi
                gyi = -ai * sTi * dyi / rsi * mi
                gxj = -aj * sTj * dxj / rsj * mj
                gyj = -aj * sTj * dyj / rsj * mj
                for o in range(3):
                    hi = 1.0 - dj if o == 2 else 1.0
                    hj = 1.0 - di if o == 1 else 1.0
                    res = b - Li * hi - Lj * hj
                    ss[o] += res * res
                    J[0] = gxi * hi
                    J[1] = gyi * hi
                    J[2] = Ti * mi * hi
                    J[3] = gxj * hj
                    J[4] = gyj * hj
                    J[5] = Tj * mj * hj
                    J[6] = 1.0
                    if o == 1:  # j's light under i's edge: moves with i
                        J[0] += Lj * ddi * dxi / rsi
                        J[1] += Lj * ddi * dyi / rsi
                    elif o == 2:
                        J[3] += Li * ddj * dxj / rsj
                        J[4] += Li * ddj * dyj / rsj
                    for u in range(7):
                        g[o, u] += J[u] * res
                        for v in range(u, 7):
                            A[o, u, v] += J[u] * J[v]
        for o in range(3):
            M = A[o]
            for u in range(7):
                for v in range(u):
                    M[u, v] = M[v, u]
            M0 = M.copy()
            for u in range(7):
                M[u, u] = M[u, u] * (1.0 + 1e-3) + 1e-12
            d = np.linalg.solve(M, g[o])
            for c in (0, 3):
                s = np.hypot(d[c], d[c + 1])
                if s > max_shift:
                    d[c] *= max_shift / s
                    d[c + 1] *= max_shift / s
            out[k, o] = ss[o] - 2.0 * np.dot(g[o], d) + np.dot(d, M0 @ d)
    return out


@_jit
def front_radius_step(E, x, y, a, step, vals, ny, nx, ptr, idx, Rg, w, pf, pb, max_step,
                      centres):
    """The occluder radius of the front grain ``pf[k]`` of each ordered pair (``pb[k]``
    behind it), by one Gauss-Newton step of the pair's own fit under that order.

    As :func:`pair_quadratic_ss` (``E`` the raw residual of the current model, the pair's
    light added back, the other grains held) with one parameter more, the front grain's
    radius: its derivative is ``-L_b / w`` on the ramp of the front grain's disc
    (``L_b`` the hidden grain's light), zero elsewhere.  Returns the radius step (px,
    at most ``max_step``; NaN where the ramp crosses no light of the hidden grain) and
    its variance in units of the pixel variance (the inverse normal matrix's entry)."""
    n = pf.size
    dR = np.full(n, np.nan)
    var = np.full(n, np.nan)
    support = step * (vals.size - 1)
    A = np.zeros((8, 8))
    g = np.zeros(8)
    J = np.zeros(8)
    for k in range(n):
        f = pf[k]
        b = pb[k]
        cur_bf = False  # f currently in front of b
        cur_fb = False
        for q in range(ptr[b], ptr[b + 1]):
            if idx[q] == f:
                cur_bf = True
        for q in range(ptr[f], ptr[f + 1]):
            if idx[q] == b:
                cur_fb = True
        reach_f = Rg[f] + 0.5 * w
        reach_b = Rg[b] + 0.5 * w
        win = max(support, reach_f, reach_b)
        win2 = win * win
        x0 = max(int(np.floor(min(x[f], x[b]) - win)), 0)
        x1 = min(int(np.ceil(max(x[f], x[b]) + win)), nx - 1)
        y0 = max(int(np.floor(min(y[f], y[b]) - win)), 0)
        y1 = min(int(np.ceil(max(y[f], y[b]) + win)), ny - 1)
        A[:] = 0.0
        g[:] = 0.0
        af = a[f]
        ab = a[b]
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                dxf = px - x[f]
                dyf = py - y[f]
                dxb = px - x[b]
                dyb = py - y[b]
                rf2 = dxf * dxf + dyf * dyf
                rb2 = dxb * dxb + dyb * dyb
                if rf2 >= win2 and rb2 >= win2:
                    continue
                rf = np.sqrt(rf2)
                rb = np.sqrt(rb2)
                mf = transparency_g(px, py, f, x, y, ptr, idx, Rg, w, b)
                mb = transparency_g(px, py, b, x, y, ptr, idx, Rg, w, f)
                Tf = _interp(rf, step, vals)
                Tb = _interp(rb, step, vals)
                df = 0.0
                ddf = 0.0
                db = 0.0
                if rf2 < reach_f * reach_f:
                    df = _disc(rf, Rg[f], w)
                    if w > 0.0 and 0.0 < df < 1.0:
                        ddf = -1.0 / w
                if rb2 < reach_b * reach_b:
                    db = _disc(rb, Rg[b], w)
                Lf = af * Tf * mf
                Lb = ab * Tb * mb
                cur = Lf * (1.0 - db if cur_fb else 1.0) + Lb * (1.0 - df if cur_bf else 1.0)
                hb = 1.0 - df
                res = E[py * nx + px] + cur - Lf - Lb * hb
                sTf = _slope(rf, step, vals)
                sTb = _slope(rb, step, vals)
                rsf = rf if rf > 1e-9 else 1.0
                rsb = rb if rb > 1e-9 else 1.0
                J[0] = -af * sTf * dxf / rsf * mf + Lb * ddf * dxf / rsf
                J[1] = -af * sTf * dyf / rsf * mf + Lb * ddf * dyf / rsf
                J[2] = Tf * mf
                J[3] = -ab * sTb * dxb / rsb * mb * hb
                J[4] = -ab * sTb * dyb / rsb * mb * hb
                J[5] = Tb * mb * hb
                J[6] = 1.0
                J[7] = Lb * ddf  # d(L_b (1 - d_f)) / dR_f = -L_b / w on the ramp
                if not centres:
                    J[0] = J[1] = J[3] = J[4] = 0.0
                for u in range(8):
                    g[u] += J[u] * res
                    for v in range(u, 8):
                        A[u, v] += J[u] * J[v]
        if not A[7, 7] > 0.0:
            continue
        for u in range(8):
            for v in range(u):
                A[u, v] = A[v, u]
        for u in range(8):
            A[u, u] = A[u, u] * (1.0 + 1e-3) + 1e-12
        Ai = np.linalg.inv(A)
        d = Ai @ g
        dR[k] = max(-max_step, min(max_step, d[7]))
        var[k] = Ai[7, 7]
    return dR, var
