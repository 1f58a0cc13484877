r"""Positions of partly hidden grains: spots that hide each other instead of adding.

:mod:`.refine` models a frame as a sum of spots.  A grain of the layer that slides
under a higher neighbour shows only a crescent, and a sum of whole spots then puts
it where the light of the crescent is, which moves less than the grain: on the
rendered DEM movies the along-flow step of such grains came out 0.91-0.94 of the
true one (docs/validation.md Sec. 10 (e)).  Here the *raw* image is modelled as

.. math:: I(\mathbf{x}) \approx \sum_i a_i\, T(|\mathbf{x} - \mathbf{x}_i|)
          \prod_{j \in F(i)} \bigl(1 - d(|\mathbf{x} - \mathbf{x}_j|)\bigr),

with ``T`` the movie's raw spot profile (measured, :func:`estimate_occlusion_model`),
``F(i)`` the grains in front of grain ``i`` and ``d`` the soft disc of an occluding
grain (opacity 1 inside ``R - w/2``, 0 beyond ``R + w/2``, linear in between).  The
model is compared with the frame through the same linear bandpass as the frame
(:func:`.refine.linear_bandpass`, applied to the model image), so a smooth
background drops out as before.  Two grains whose projected centres are closer than
``2 R`` cannot both be whole; for each such pair the order (neither hidden, one or
the other in front) is the one with the lowest residual on the pixels where the
orders differ.  Then each grain's centre and amplitude take a Gauss-Newton step on
its fit disc, with the Jacobian of the filtered spot times the grain's transparency
(the model is exact; the Jacobian only steers the iteration).

Public API
----------
refine_occluded
    Refined ``x, y`` (and amplitudes, errors) of one frame's features.
estimate_occlusion_model
    The raw spot profile and the occluding disc (``R``, ``w``) of a movie, by least
    squares on a few frames.
filtered_profile
    The radial profile of a raw spot after the bandpass.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..errors import InputDataError, InvalidParameterError
from . import _occlusion_kernels as _k
from .refine import SpotTemplate, _unmodelled_peaks, linear_bandpass

__all__ = ["estimate_occlusion_model", "filtered_profile", "refine_occluded"]

#: the occluder's radius, as a fraction of half the grain image diameter, and its
#: edge width, as a fraction of the diameter, among which the sample frames' least
#: squares choose (a grain's image edge is its radius blurred by the camera)
RADIUS_GRID = (0.9, 1.0, 1.1, 1.2, 1.3)
EDGE_GRID = (0.05, 0.1, 0.2, 0.3)
#: how a close pair's order is decided (:func:`refine_occluded` ``order_test``; the
#: first is the default)
ORDER_TESTS = ("fixed", "refit")
#: Gauss-Newton steps of each order's own pair fit (the last one predicted, not taken)
ORDER_STEPS = 1


def _count(value, name, what):
    """``value`` as an int >= 1 (a whole number: 2.5 is refused, not truncated)."""
    try:
        ok = not isinstance(value, bool) and float(value) == int(value) >= 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        msg = f"{name} must be a whole number >= 1 ({what}), got {value!r}"
        raise InvalidParameterError(msg)
    return int(value)


def _filter(img, noise_size, smoothing_size):
    return linear_bandpass(img, noise_size, smoothing_size)


@lru_cache(maxsize=16)
def _filtered_profile(step, values, noise_size, smoothing_size, upsample=4):
    tmpl = SpotTemplate(step, values)
    reach = tmpl.radius + 1.5 * smoothing_size + 2 * noise_size + 2
    h = int(math.ceil(reach * upsample))
    g = np.arange(-h, h + 1) / upsample
    r = np.hypot(g[:, None], g[None, :])
    img = tmpl(r)
    from scipy import ndimage

    low = ndimage.gaussian_filter(img, noise_size * upsample, truncate=4.0, mode="constant") \
        if noise_size > 0 else img
    bp = low - ndimage.gaussian_filter(img, 0.5 * smoothing_size * upsample, truncate=3.0,
                                       mode="constant")
    k = np.arange(len(values))
    return tuple(float(v) for v in bp[h, h + np.rint(k * step * upsample).astype(int)])


def filtered_profile(template: SpotTemplate, *, noise_size: float,
                     smoothing_size: int) -> SpotTemplate:
    """The raw spot ``template`` after :func:`.refine.linear_bandpass` (radial, same knots,
    not normalized: ``values[0]`` is the filtered peak of a unit raw spot)."""
    return SpotTemplate(template.step, _filtered_profile(
        float(template.step), tuple(float(v) for v in template.values), float(noise_size),
        int(smoothing_size)))


def _csr(n, front, back):
    """Grains in front of each grain: ``idx[ptr[i]:ptr[i + 1]]``."""
    order = np.argsort(back, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(ptr, np.asarray(back, dtype=np.int64) + 1, 1)
    return np.cumsum(ptr), np.asarray(front, dtype=np.int64)[order]


def _check(occluder_radius, edge_width, fit_radius):
    for name, v in (("occluder_radius", occluder_radius), ("fit_radius", fit_radius)):
        if not (np.isfinite(v) and v > 0):
            msg = f"{name} must be a positive number of px, got {v!r}"
            raise InvalidParameterError(msg)
    if not (np.isfinite(edge_width) and edge_width >= 0):
        msg = f"edge_width must be >= 0 px, got {edge_width!r}"
        raise InvalidParameterError(msg)


def _imposed_orders(pair_orders, n):
    """``pair_orders`` as (sorted pair keys ``i * n + j`` with ``i < j``, orders)."""
    try:
        i, j, o = (np.asarray(v).ravel() for v in pair_orders)
    except (TypeError, ValueError):
        msg = "pair_orders must be three arrays (i, j, order)"
        raise InvalidParameterError(msg) from None
    if not (i.shape == j.shape == o.shape) or i.size and not (
            np.all((i >= 0) & (i < n) & (j >= 0) & (j < n) & (i != j))
            and np.all(np.isin(o, (0, 1, 2)))):
        msg = (f"pair_orders must be three equal-length arrays (i, j, order) of feature "
               f"indices below {n}, i != j, and orders 0, 1 or 2")
        raise InvalidParameterError(msg)
    i, j, o = i.astype(np.int64), j.astype(np.int64), o.astype(np.int64)
    sw = i > j
    o = np.where(sw & (o > 0), 3 - o, o)
    lo, hi = np.where(sw, j, i), np.where(sw, i, j)
    key = lo * n + hi
    s = np.argsort(key, kind="stable")
    return key[s], o[s]


def _with_imposed(pairs, imposed, n):
    """The pairs found (``i < j``) and the imposed ones not among them; per pair its
    imposed order or -1."""
    keys, orders = imposed
    pk = pairs[:, 0] * n + pairs[:, 1]
    extra = keys[~np.isin(keys, pk)]
    pairs = np.r_[pairs, np.c_[extra // n, extra % n]].astype(np.int64).reshape(-1, 2)
    if keys.size == 0:
        return pairs, np.full(len(pairs), -1, dtype=np.int64)
    pk = pairs[:, 0] * n + pairs[:, 1]
    pos = np.clip(np.searchsorted(keys, pk), 0, keys.size - 1)
    return pairs, np.where(keys[pos] == pk, orders[pos], -1)


def refine_occluded(frame, x, y, template: SpotTemplate, *, noise_size: float,
                    smoothing_size: int, fit_radius: float, occluder_radius: float,
                    edge_width: float, n_iter: int = 4, max_shift: float = 1.0,
                    extra_spots: bool = False, full: bool = False,
                    pair_distance: float | None = None, order_margin: float = 0.0,
                    error_model: str = "frame", error_lag: int | None = None,
                    order_test: str = "fixed", order_steps: int = ORDER_STEPS,
                    occluder_radii=None, pair_orders=None):
    """Refined centres of one frame's grains, with the grains hiding each other.

    Parameters
    ----------
    frame : 2-D array
        The raw frame.
    x, y : ndarray
        Starting centres (trackpy's), px.
    template : SpotTemplate
        The *raw* spot profile (:func:`estimate_occlusion_model`), px.
    noise_size, smoothing_size : float, int
        The bandpass applied to frame and model alike.
    fit_radius : float
        Radius of each grain's fit disc (px).
    occluder_radius, edge_width : float
        The soft disc by which a grain hides the grains behind it (px).
    n_iter : int
        Sweeps (the first without occlusion; orders decided from the second on).
    max_shift : float
        Largest move of a centre per sweep (px).
    extra_spots : bool
        After the first sweep, model the residual's unexplained peaks as extra spots
        (grains the locator missed), fitted in amplitude, possibly hidden, never in
        front, not returned.  Off by default: measured on movie A, they share the light
        of the located grains next to them and the centres' RMS error grows from 0.19
        to 0.23-0.29 px with the sweeps (0.19 px without them, converged).
    full : bool
        Also return a dict with every spot (extra ones included), the pairs, their
        residuals under the three orders, the orders chosen and the residual sum of
        squares of the frame.
    pair_distance : float, optional
        Pairs whose centres are closer than this (px; default ``2 occluder_radius``)
        get an order.
    order_margin : float
        Leave a pair unordered unless its two orders' residuals differ by more than
        this many times the frame's robust pixel variance (default 0: the lower wins).
    error_model : {"frame", "local", "sandwich", "local_sandwich"}
        How ``error`` is made (:mod:`.spot_error`): ``"frame"`` (default) the fit's
        ``s^2 (J^T J)^-1`` with one residual variance for the frame, taken at the last
        sweep's Jacobian; the others from the residual and Jacobian at the returned
        centres, with the grain's own residual variance and / or the frame residual's
        spatial correlation (a sandwich covariance).
    error_lag : int, optional
        Largest lag of that correlation (px; default ``ceil(fit_radius / 2)``).
    order_test : {"fixed", "refit"}
        How a pair's order is decided.  ``"fixed"`` (default): each order's residual at
        the current centres.  ``"refit"``: each order's residual at the pair's own
        least-squares fit under that order (the two centres, amplitudes and a local
        background, on the raw frame: a likelihood ratio between the orders), at every
        ordered sweep.  Measured (docs/validation.md Sec. 10 (q)): on synthetic blurred
        pairs ``"fixed"`` leaves pairs 0.5-0.7 D apart unordered and their hidden grain
        ~1 px off, ``"refit"`` orders them and leaves it within 0.15 px; on the blurred
        rendered movies ``"refit"`` made the slow bins' fluctuations worse (its orders
        flip more often between frames, and with the movie's self-measured disc a right
        order moves the hidden grain more than "none"), so it is not the default.
    order_steps : int
        Gauss-Newton steps of each order's pair fit (``order_test="refit"``), the last
        one not taken: its residual is the Gauss-Newton model's (default 1: the
        quadratic model's minimum about the current centres, one pass over the pair's
        pixels per order; 2-3 steps taken in full gave the same orders on the tests'
        pairs and packed frames at 2-4 times the cost).
    occluder_radii : ndarray, optional
        Each grain's own occluder radius (px, one per feature, in place of
        ``occluder_radius``, which the grains the locator missed keep;
        :func:`.occlusion_tracks.refine_along_tracks` measures them along the tracks).
        Needs ``error_model="frame"`` and ``order_steps=1``.
    pair_orders : (i, j, order) arrays, optional
        Orders imposed on these pairs of features (indices into ``x``; ``order`` 0: neither
        in front, 1: ``i`` in front of ``j``, 2: ``j`` in front of ``i``) at every ordered
        sweep, whether or not the pair is within ``pair_distance`` (an order decided
        along the tracks, :func:`.occlusion_tracks.refine_along_tracks`); the other
        pairs are decided by ``order_test``.

    Notes
    -----
    The pixels that steer a grain's step are those of its fit disc that it shows
    whole (transparency 1): on the partly transparent edge of an occluder the model
    is least certain (the occluder's true radius varies from grain to grain), and on
    a synthetic pair a radius 0.5 px too large then costs 0.002 px instead of 0.7 px.

    Returns
    -------
    x, y, amplitude, error : ndarray
        Amplitude in units of the raw spot's peak; ``error`` the static error of each
        centre per coordinate (px) from the fit's covariance (as
        :func:`.refine.refine_positions`; NaN where its normal equations are singular).  With
        ``full``, a fifth item (dict).
    """
    _check(occluder_radius, edge_width, fit_radius)
    from .spot_error import ERROR_MODELS

    if error_model not in ERROR_MODELS:
        msg = f"error_model must be one of {ERROR_MODELS}, got {error_model!r}"
        raise InvalidParameterError(msg)
    n_iter = _count(n_iter, "n_iter", "sweeps of the refinement")
    if order_test not in ORDER_TESTS:
        msg = f"order_test must be one of {ORDER_TESTS}, got {order_test!r}"
        raise InvalidParameterError(msg)
    order_steps = _count(order_steps, "order_steps", "Gauss-Newton steps of each order's fit")
    frame = np.asarray(frame, dtype=float)
    if frame.ndim != 2:
        msg = f"frame must be a 2-D image, got shape {frame.shape}"
        raise InvalidParameterError(msg)
    R, w = float(occluder_radius), float(edge_width)
    n_in = np.size(x)
    Rg = np.full(n_in, R)
    if occluder_radii is not None:
        Rg = np.asarray(occluder_radii, dtype=float).ravel()
        if Rg.shape != (n_in,) or not np.all(np.isfinite(Rg) & (Rg > 0)):
            msg = (f"occluder_radii must hold one positive radius (px) per feature "
                   f"({n_in}), got shape {np.shape(occluder_radii)}")
            raise InvalidParameterError(msg)
        if error_model != "frame" or order_steps != 1:
            msg = ("occluder_radii needs error_model='frame' and order_steps=1 (the other "
                   "error models and the full pair refit take one occluder radius)")
            raise InvalidParameterError(msg)
    imposed = None if pair_orders is None else _imposed_orders(pair_orders, n_in)
    B = _filter(frame, noise_size, smoothing_size)
    flat = B.ravel()
    ny, nx = B.shape
    x = np.asarray(x, dtype=float).copy()
    y = np.asarray(y, dtype=float).copy()
    vals = np.append(np.asarray(template.values, dtype=float), 0.0)
    pvals_t = _filtered_profile(float(template.step), tuple(float(v) for v in template.values),
                                float(noise_size), int(smoothing_size))
    pvals = np.append(np.asarray(pvals_t), 0.0)
    p0 = pvals[0]
    if not p0 > 0:
        msg = "the raw spot template is not bright at its centre after the bandpass"
        raise InvalidParameterError(msg)
    n = n_located = x.size
    info = {"pairs": np.empty((0, 2), dtype=np.int64), "pair_ss": np.empty((0, 3)),
            "order": np.empty(0, dtype=np.int64)}
    if n == 0:
        out = (x, y, np.empty(0), np.empty(0))
        return (*out, {**info, "x": x, "y": y, "a": np.empty(0), "ss": 0.0}) if full else out
    step_px = float(template.step)
    a = flat[np.clip(np.rint(y), 0, ny - 1).astype(np.int64) * nx
             + np.clip(np.rint(x), 0, nx - 1).astype(np.int64)] / p0
    ptr, idx = np.zeros(n + 1, dtype=np.int64), np.empty(0, dtype=np.int64)
    Rg = Rg.copy()

    raw = frame.ravel()
    model = None

    def residual():
        nonlocal model
        model = _k.render(x, y, a, step_px, vals, ny, nx, ptr, idx, Rg, w)
        return flat - _filter(model.reshape(ny, nx), noise_size, smoothing_size).ravel()

    from scipy.spatial import cKDTree

    for it in range(int(n_iter)):
        e = residual()
        if it == 1 and extra_spots:
            ex, ey, ea = _unmodelled_peaks(e.reshape(ny, nx), x[:n_located], y[:n_located],
                                           float(np.median(a[:n_located])) * p0,
                                           0.5 * fit_radius)
            if ex.size:
                x, y, a = np.r_[x, ex], np.r_[y, ey], np.r_[a, ea / p0]
                Rg = np.r_[Rg, np.full(ex.size, R)]
                n = x.size
                ptr = np.r_[ptr, np.full(ex.size, ptr[-1])]
                e = residual()
        if it >= 1:
            pairs = cKDTree(np.c_[x, y]).query_pairs(
                2 * R if pair_distance is None else float(pair_distance), output_type="ndarray")
            pairs = pairs.astype(np.int64).reshape(-1, 2)
            if imposed is not None:
                pairs, forced = _with_imposed(pairs, imposed, n_in)
            if order_test == "refit":
                e_raw = raw - model
                pi_, pj_ = pairs[:, 0].copy(), pairs[:, 1].copy()
                ss = (_k.pair_quadratic_ss(e_raw, x, y, a, step_px, vals, ny, nx, ptr, idx,
                                           Rg, w, pi_, pj_, float(max_shift))
                      if int(order_steps) == 1 else
                      _k.pair_refit_ss(e_raw, x, y, a, step_px, vals, ny, nx, ptr, idx, R,
                                       w, pi_, pj_, int(order_steps), float(max_shift),
                                       True))
            else:
                e_raw = e
                ss = _k.pair_ss(e, x, y, a, step_px, vals, ny, nx, ptr, idx, Rg, w,
                                pairs[:, 0].copy(), pairs[:, 1].copy())
            # a spot the locator did not find (light only the residual shows) may be
            # hidden but hides nothing: it is not known to be a grain
            ss[pairs[:, 0] >= n_located, 2] = np.inf
            ss[pairs[:, 1] >= n_located, 1] = np.inf
            order = np.argmin(ss, axis=1)
            if order_margin > 0:
                s2 = (1.4826 * np.median(np.abs(e_raw - np.median(e_raw)))) ** 2
                amb = np.abs(ss[:, 1] - ss[:, 2]) < order_margin * s2
                order[amb] = 0
            if imposed is not None:
                order = np.where(forced >= 0, forced, order)
            f1, f2 = order == 1, order == 2
            front = np.r_[pairs[f1, 0], pairs[f2, 1]]
            back = np.r_[pairs[f1, 1], pairs[f2, 0]]
            ptr, idx = _csr(n, front, back)
            info.update(pairs=pairs, pair_ss=ss, order=order)
            e = residual()
        JtJ, Jte, n_pix = _k.normal_equations(e, x, y, a, float(fit_radius), ny, nx, step_px,
                                              pvals, ptr, idx, Rg, w, 1.0)
        det = np.linalg.det(JtJ)
        good = np.abs(det) > 1e-9 * np.prod(np.diagonal(JtJ, axis1=1, axis2=2), axis=1)
        JtJ[~good] = np.eye(3)
        st = np.linalg.solve(JtJ, Jte[:, :, None])[:, :, 0]
        st[~good] = 0.0
        # an extra spot stays where the residual's peak was: free, it wanders into the
        # light of a located grain and takes it over (measured: the centres' errors grow
        # with every sweep)
        st[n_located:, :2] = 0.0
        x0, y0, a0, e0 = x.copy(), y.copy(), a.copy(), e
        shift = np.hypot(st[:, 0], st[:, 1])
        scale = np.where(shift > max_shift, max_shift / np.maximum(shift, 1e-300), 1.0)
        x = x + st[:, 0] * scale
        y = y + st[:, 1] * scale
        a = np.maximum(a + st[:, 2], 0.0)  # light is not negative
    m = slice(0, n_located)
    e = None
    if error_model == "frame":
        ss_fit = _k.residual_ss(e0, x0, y0, a0, float(fit_radius), ny, nx, step_px, pvals,
                                ptr, idx, Rg, w, 1.0, st)
        s2 = float(ss_fit / max(n_pix - 3 * n, 1))
        cov = np.linalg.inv(JtJ)
        err = np.where(good, np.sqrt(s2 * 0.5 * np.clip(cov[:, 0, 0] + cov[:, 1, 1], 0, None)),
                       np.nan)
    else:
        e = residual()
        from .spot_error import occluded_spot_errors

        err = occluded_spot_errors(e, x, y, a, float(fit_radius), ny, nx, step_px, pvals,
                                   ptr, idx, R, w, error_model, error_lag)
    out = (x[m], y[m], a[m], err[m])
    if not full:
        return out
    e = residual() if e is None else e
    info.update(x=x, y=y, a=a, ptr=ptr, idx=idx, residual=e.reshape(ny, nx), radii=Rg,
                model=model)
    return (*out, info)


def _inner_ss(e, margin, banned=None):
    ny, nx = e.shape
    mg = int(math.ceil(margin))
    e2 = e[mg:ny - mg, mg:nx - mg] ** 2
    if banned is not None:
        e2 = e2[~banned[mg:ny - mg, mg:nx - mg]]
    return float(e2.sum())


#: pixels x knots of the raw profile's design matrix held at once (16 MB of float64):
#: the normal equations are summed tile by tile, so the self-measurement's memory does
#: not grow with the frame (it held every knot's filtered image of every pixel: 330-630
#: B per pixel of three frames measured, ~1.4 GB projected for three 1200^2 frames of
#: 40 px grains; BENCHMARKS.md)
TILE_ENTRIES = 2_000_000


def _filter_reach(noise_size, smoothing_size):
    """Pixels beyond which :func:`.refine.linear_bandpass` does not look (scipy's
    kernel radius, ``int(truncate * sigma + 0.5)``, of each of its two blurs)."""
    reach = int(3.0 * 0.5 * float(smoothing_size) + 0.5)
    if noise_size > 0:
        reach = max(reach, int(4.0 * float(noise_size) + 0.5))
    return reach + 1


def _tiles(ny, nx, mg, side, halo):
    """Tiles of the frame's inner part (``mg`` px in from the edges), ``side`` px
    square, each with the window the bandpass needs about it (``halo`` px, cut at the
    frame's edges, where the filter's own edge rule then applies as on the whole
    frame): ``(core in the frame, window in the frame, core in the window)``."""
    for y0 in range(mg, ny - mg, side):
        y1 = min(y0 + side, ny - mg)
        wy0, wy1 = max(y0 - halo, 0), min(y1 + halo, ny)
        for x0 in range(mg, nx - mg, side):
            x1 = min(x0 + side, nx - mg)
            wx0, wx1 = max(x0 - halo, 0), min(x1 + halo, nx)
            yield ((slice(y0, y1), slice(x0, x1)), (slice(wy0, wy1), slice(wx0, wx1)),
                   (slice(y0 - wy0, y1 - wy0), slice(x0 - wx0, x1 - wx0)))


def _measure_raw_profile(frames, states, *, step, K, noise_size, smoothing_size, R, w,
                         banned=None, tile_entries=None):
    """Least-squares raw profile (knots ``k * step``, k < K) given the spots' positions,
    amplitudes and orders: the filtered image of each knot's hat function summed over
    the spots is one column (``banned``: per frame, pixels left out, or None).

    The normal equations are summed over tiles of at most ``tile_entries / K`` pixels
    (default :data:`TILE_ENTRIES`), each rendered and filtered on a window that holds
    the bandpass's reach: the same sums as over the whole frame (to rounding)."""
    AtA = np.zeros((K, K))
    Atb = np.zeros(K)
    margin = step * K + 1.5 * smoothing_size
    halo = _filter_reach(noise_size, smoothing_size)
    side = max(16, int(math.sqrt((TILE_ENTRIES if tile_entries is None else tile_entries)
                                 / K)))
    banned = [None] * len(frames) if banned is None else banned
    hats = np.eye(K, K + 1)
    for f, s, ban in zip(frames, states, banned):
        f = np.asarray(f)
        ny, nx = f.shape
        mg = int(math.ceil(min(margin, 0.25 * min(ny, nx))))
        for core, win, sub in _tiles(ny, nx, mg, side, halo):
            keep = slice(None) if ban is None else ~ban[core].ravel()
            wy, wx = win[0].start, win[1].start
            my, mx = win[0].stop - wy, win[1].stop - wx
            b = _filter(np.asarray(f[win], dtype=float), noise_size,
                        smoothing_size)[sub].ravel()[keep]
            A = np.empty((b.size, K))
            for k in range(K):
                img = _k.render(s["x"] - wx, s["y"] - wy, s["a"], step, hats[k], my, mx,
                                s["ptr"], s["idx"], np.full(s["x"].size, float(R)), w)
                A[:, k] = _filter(img.reshape(my, mx), noise_size,
                                  smoothing_size)[sub].ravel()[keep]
            AtA += A.T @ A
            Atb += A.T @ b
    c = np.linalg.lstsq(AtA, Atb, rcond=None)[0]
    if not c[0] > 0:
        msg = "the measured raw spot profile is not bright at its centre: grains must be " \
              "bright on a dark background"
        raise InputDataError(msg)
    return SpotTemplate(step, tuple(float(v) for v in c / c[0]))


def estimate_occlusion_model(frames, positions, *, diameter: float, noise_size: float,
                             smoothing_size: int, fit_radius: float, start: SpotTemplate,
                             step: float = 0.5, n_iter: int = 2, wall_pixels=None):
    """Measure a movie's raw spot profile and its grains' occluding disc.

    Parameters
    ----------
    frames : sequence of 2-D arrays
        A few raw frames.
    positions : sequence of (x, y) array pairs
        Starting positions in each (trackpy's, or :mod:`.refine`'s), px.
    diameter : float
        The grain image diameter given by the user (px): the occluder's radius is
        searched about ``diameter / 2`` and the raw profile's support is ``0.75
        diameter`` (the grain's radius and up to a quarter diameter of blur; the least
        squares give the profile beyond the grain's edge, zero if it ends there).
    noise_size, smoothing_size, fit_radius : float, int, float
        The bandpass and fit disc of :func:`refine_occluded`.
    start : SpotTemplate
        The filtered spot of :func:`.refine.estimate_template`; its positive part is
        the first guess of the raw profile.
    step : float
        Knot spacing of the raw profile (px).
    n_iter : int
        Alternations of positions/orders and profile at the chosen disc.
    wall_pixels : sequence of boolean images, optional
        Per frame, the pixels of the walls' grains (their band and discs,
        :func:`granshear.measure.locate.default_locate_parameters` ``walls``): left
        out of the profile's least squares and of the residual that chooses the
        disc (the walls' grains stay in the model).

    Returns
    -------
    template : SpotTemplate
        The raw profile (``values[0] = 1``).
    occluder_radius, edge_width : float
        px: the pair of ``RADIUS_GRID`` x ``EDGE_GRID`` (times ``diameter / 2``
        and ``diameter``) with the smallest residual of the sample frames.
    info : dict
        The residual of every pair of the grid, and whether the choice is on its edge.

    Notes
    -----
    Memory: the profile's normal equations are summed tile by tile
    (``TILE_ENTRIES``) and only each frame's spots, orders and residual sum are
    kept between the steps, so the peak is one frame's :func:`refine_occluded` plus
    16 MB, whatever the frame's area (it was 330-630 B per pixel of the frames,
    BENCHMARKS.md).
    """
    D = float(diameter)
    if not (np.isfinite(D) and D > 0):
        msg = f"diameter must be a positive number of px, got {diameter!r}"
        raise InvalidParameterError(msg)
    # kept as given (a float copy of every frame would be 8 B per pixel each, held
    # throughout): each use converts the frame or the tile it needs
    frames = [np.asarray(f) for f in frames]
    pos = [(np.asarray(px, float), np.asarray(py, float)) for px, py in positions]
    if wall_pixels is not None:
        if len(wall_pixels) != len(frames) or any(
                np.shape(b) != f.shape for b, f in zip(wall_pixels, frames)):
            msg = "wall_pixels must give one boolean image per frame, of the frame's shape"
            raise InvalidParameterError(msg)
        wall_pixels = [np.asarray(b, bool) for b in wall_pixels]
    K = int(math.floor(0.75 * D / step)) + 1
    r = step * np.arange(K)
    t0 = np.clip(start(r), 0, None)
    if not t0[0] > 0:
        msg = "the start template is not bright at its centre"
        raise InputDataError(msg)
    tmpl = SpotTemplate(step, tuple(float(v) for v in t0 / t0[0]))
    kw = {"noise_size": noise_size, "smoothing_size": smoothing_size, "fit_radius": fit_radius}

    margin = 0.75 * D + 1.5 * smoothing_size

    def states(t, R, w, n_iter=4):
        # per frame the spots and their orders, and the residual's sum of squares off
        # the frame's edges and walls (not the residual image: one per frame held
        # through the grid was 8 B per pixel each)
        out = []
        for i, (f, (px, py)) in enumerate(zip(frames, pos)):
            s = refine_occluded(f, px, py, t, occluder_radius=R, edge_width=w, full=True,
                                n_iter=n_iter, **kw)[4]
            e = s["residual"]
            out.append({k: s[k] for k in ("x", "y", "a", "ptr", "idx")}
                       | {"ss": _inner_ss(e, min(margin, 0.25 * min(e.shape)),
                                          None if wall_pixels is None else wall_pixels[i])})
            del s, e
        return out

    R0, w0 = 0.5 * D, 0.1 * D
    for n_sweeps in (1, 4):  # first the spots alone (one sweep: no order), then hidden
        tmpl = _measure_raw_profile(frames, states(tmpl, R0, w0, n_sweeps), step=step, K=K,
                                    R=R0, w=w0, noise_size=noise_size,
                                    smoothing_size=smoothing_size, banned=wall_pixels)
    grid = {}
    for fr in RADIUS_GRID:
        for fw in EDGE_GRID:
            grid[(fr, fw)] = sum(s["ss"] for s in states(tmpl, fr * R0, fw * D))
    fr, fw = min(grid, key=grid.get)
    R, w = fr * R0, fw * D
    for _ in range(int(n_iter)):
        tmpl = _measure_raw_profile(frames, states(tmpl, R, w), step=step, K=K, R=R, w=w,
                                    noise_size=noise_size, smoothing_size=smoothing_size,
                                    banned=wall_pixels)
    on_edge = fr in (RADIUS_GRID[0], RADIUS_GRID[-1]) or fw in (EDGE_GRID[0], EDGE_GRID[-1])
    info = {"grid_ss": {f"{a:g},{b:g}": v for (a, b), v in grid.items()},
            "radius_fraction": fr, "edge_fraction": fw, "on_grid_edge": bool(on_edge)}
    return tmpl, R, w, info
