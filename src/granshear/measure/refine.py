r"""Positions of touching grains: least-squares fits of overlapping spots.

trackpy's centroid of a bright region takes in whatever light falls inside its
mask, including the tail of a touching neighbour's spot, so a grain's measured
centre is pulled towards its neighbours by an amount that depends on how close
they are.  In a sheared packing the neighbour distances fluctuate with the very
motion being measured, so the pull is not a constant offset: on the demo's movie
it takes 2-6 % off ``dv_perp`` and gives the two-region fit chi2/dof = 8.3.

Here every spot of a frame is modelled at once in the *linear* bandpassed image

.. math:: B = G_{\sigma} * I - \mathrm{Box}_L * I
          \approx \sum_i a_i\, p(|\mathbf{x} - \mathbf{x}_i|),

(trackpy's bandpass without its clipping at the threshold, so the spots add up
exactly; a smooth illumination or background is removed by the boxcar), with
``p`` one radial spot profile measured from the movie itself (not assumed: a
piecewise-linear function of ``r`` found by least squares from sample frames,
alternating with the amplitudes).  Then, ``n_iter`` times:

1. the amplitudes ``a_i`` solve the joint linear least-squares problem (sparse
   normal equations: overlapping spots share light correctly);
2. each grain's centre takes one Gauss-Newton step that fits ``a_i p`` to the
   image *minus all its neighbours' modelled spots* inside a disc of radius
   ``fit_radius`` (``method="fit"``), or moves to the centroid of that
   neighbour-subtracted image inside trackpy's mask (``method="subtract"``).

For an isolated spot both are unbiased whatever the true spot shape, as long as
it is point-symmetric (a symmetric model fitted to a symmetric spot); with
neighbours the residual bias is that of the template's error in the overlap
tail, second order in it.  Which method to use was chosen by measurement
(``docs/validation.md``, section 6; ``BENCHMARKS.md`` for the cost).

Public API
----------
SpotTemplate
    The radial spot profile of a movie (px).
estimate_template
    Measure it from a few frames and trackpy's positions in them.
refine_positions
    Refined ``x, y`` (and amplitudes) of one frame's features.
linear_bandpass
    trackpy's bandpass without clipping (a linear filter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputDataError, InvalidParameterError

__all__ = ["SpotTemplate", "estimate_template", "refine_positions", "linear_bandpass",
           "METHODS"]

METHODS = ("fit", "subtract", "occlusion")
ENGINES = ("auto", "numba", "numpy")


def _kernels(required: bool = False):
    """The compiled loops, or None when numba is missing (an error if ``required``)."""
    try:
        from . import _refine_kernels
    except ImportError as exc:
        if required:
            msg = "engine='numba' needs numba: pip install numba (or use engine='numpy')"
            raise InvalidParameterError(msg) from exc
        return None
    return _refine_kernels


def _disc(radius: float):
    """Pixel offsets (x, y; int32) that :class:`_Windows` tries around a spot, in its order."""
    h = int(math.ceil(radius))
    oy, ox = np.mgrid[-h:h + 1, -h:h + 1]
    disc = np.hypot(ox, oy) <= radius + 1.0
    return ox[disc].astype(np.int32), oy[disc].astype(np.int32)


def linear_bandpass(frame, noise_size: float, smoothing_size: int) -> np.ndarray:
    """Difference of Gaussians: blur of ``noise_size`` px minus the local background, a
    blur of ``smoothing_size / 2`` px.

    A linear filter (spots add up, unlike trackpy's clipped bandpass) and an
    isotropic one (trackpy's square boxcar would make a round spot's filtered image
    four-fold anisotropic, so that a radial profile could not subtract a neighbour
    exactly); a background linear in ``x, y`` is removed exactly.
    """
    from scipy import ndimage

    a = np.asarray(frame, dtype=float)
    low = ndimage.gaussian_filter(a, float(noise_size), truncate=4.0) if noise_size > 0 \
        else a
    return low - ndimage.gaussian_filter(a, 0.5 * float(smoothing_size), mode="nearest",
                                         truncate=3.0)


@dataclass(frozen=True)
class SpotTemplate:
    """Radial profile of a unit spot in the linear bandpassed image.

    ``values[k]`` is the profile at radius ``k * step`` px, ``values[0] = 1``,
    linear in between, zero beyond ``radius``.
    """

    step: float
    values: tuple[float, ...]

    @property
    def radius(self) -> float:
        return self.step * (len(self.values) - 1)

    def _knots(self, r):
        u = np.asarray(r, dtype=float) / self.step
        k = np.minimum(np.floor(u).astype(np.int64), len(self.values) - 1)
        return k, u - k

    def __call__(self, r) -> np.ndarray:
        knots = self.step * np.arange(len(self.values) + 1)
        return np.interp(r, knots, np.append(self.values, 0.0), right=0.0)

    def derivative(self, r) -> np.ndarray:
        """d p / d r (piecewise constant)."""
        v = np.append(np.asarray(self.values), 0.0)
        k = np.minimum((np.asarray(r) / self.step).astype(np.int64), len(v) - 1)
        return (v[np.minimum(k + 1, len(v) - 1)] - v[k]) / self.step


def _render(x, y, a, template: SpotTemplate, shape, chunk: int = 16) -> np.ndarray:
    """Model image ``sum_i a_i p(|x - x_i|)``, flat (a padded canvas, no masks: fast;
    ``chunk`` spots at a time, so the temporaries stay below a few MB)."""
    h = int(math.ceil(template.radius))
    ny, nx = shape
    W = nx + 2 * h
    size = (ny + 2 * h) * W
    o = np.arange(-h, h + 1)
    of = o.astype(np.float32)
    knots = template.step * np.arange(len(template.values) + 1)
    vals = np.append(np.asarray(template.values), 0.0)
    lin = (o[:, None] * W + o[None, :])[None]
    canvas = np.zeros(size)
    for s0 in range(0, x.size, chunk):
        xs, ys, As = x[s0:s0 + chunk], y[s0:s0 + chunk], a[s0:s0 + chunk]
        ix, iy = np.rint(xs).astype(np.int64), np.rint(ys).astype(np.int64)
        ok = (iy >= 0) & (iy < ny) & (ix >= 0) & (ix < nx)  # centres in the frame
        if not ok.all():
            xs, ys, As, ix, iy = xs[ok], ys[ok], As[ok], ix[ok], iy[ok]
        ddx = of[None, :] - (xs - ix).astype(np.float32)[:, None]     # (n, k)
        ddy = of[None, :] - (ys - iy).astype(np.float32)[:, None]
        r = np.sqrt(ddy[:, :, None] ** 2 + ddx[:, None, :] ** 2)     # (n, k, k)
        v = np.interp(r, knots, vals, right=0.0) * As[:, None, None]
        idx = ((iy + h) * W + (ix + h))[:, None, None] + lin
        canvas += np.bincount(idx.ravel(), weights=v.ravel(), minlength=size)
    return canvas.reshape(ny + 2 * h, W)[h:h + ny, h:h + nx].ravel()


class _Windows:
    """Pixels within ``radius`` of each spot: flat pixel index, offsets and spot index
    (compact dtypes, built ``chunk`` spots at a time to bound the temporaries)."""

    def __init__(self, x, y, shape, radius, chunk: int = 16):
        ox, oy = _disc(radius)
        ny, nx = shape
        parts = []
        for s0 in range(0, x.size, chunk):
            xs, ys = x[s0:s0 + chunk], y[s0:s0 + chunk]
            ix = np.rint(xs).astype(np.int32)[:, None] + ox
            iy = np.rint(ys).astype(np.int32)[:, None] + oy
            dx = (ix - xs[:, None]).astype(np.float32)
            dy = (iy - ys[:, None]).astype(np.float32)
            r = np.sqrt(dx * dx + dy * dy)
            ok = (r <= radius) & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            sp = np.broadcast_to((s0 + np.arange(xs.size, dtype=np.int32))[:, None],
                                 ok.shape)[ok]
            parts.append((sp, (iy * nx + ix)[ok], dx[ok], dy[ok], r[ok]))
        cat = [np.concatenate([q[j] for q in parts]) if parts else np.empty(0)
               for j in range(5)]
        self.spot, self.pix, self.dx, self.dy, self.r = cat


def _amplitudes(B, x, y, template, *, ridge=1e-9):
    """Joint least-squares amplitudes of all spots (sparse normal equations)."""
    from scipy import sparse
    from scipy.sparse.linalg import spsolve

    w = _Windows(x, y, B.shape, template.radius)
    val = template(w.r)
    A = sparse.csc_matrix((val, (w.pix, w.spot)), shape=(B.size, x.size))
    AtA = (A.T @ A).tocsc()
    AtA = AtA + ridge * sparse.identity(x.size, format="csc") * max(AtA.diagonal().max(), 1)
    a = spsolve(AtA, A.T @ B.ravel())
    return np.atleast_1d(a), w, val


def _unmodelled_peaks(R, x, y, amp_scale, min_dist, *, nsigma=5.0, rel=0.15):
    """Local maxima of the residual image ``R`` that no modelled spot explains.

    A grain the locator missed (a merged pair, a dim grain of the layer below seen
    through a gap, one cut by the image edge) leaves its light in the residual,
    where it would pull its neighbours' fits; such peaks (above ``nsigma`` robust
    residual RMS and ``rel`` of the typical amplitude, at least ``min_dist`` px
    from every modelled centre) are modelled as extra spots.
    """
    from scipy import ndimage
    from scipy.spatial import cKDTree

    sig = 1.4826 * float(np.median(np.abs(R - np.median(R))))
    thr = max(nsigma * sig, rel * amp_scale)
    size = max(3, int(2 * (min_dist // 2) + 1))
    peak = (R == ndimage.maximum_filter(R, size=size, mode="nearest")) & (R > thr)
    iy, ix = np.nonzero(peak)
    if ix.size == 0 or x.size == 0:
        return ix.astype(float), iy.astype(float), R[iy, ix]
    d, _ = cKDTree(np.c_[x, y]).query(np.c_[ix, iy])
    keep = d >= min_dist
    return ix[keep].astype(float), iy[keep].astype(float), R[iy[keep], ix[keep]]


def _crop(frame, x, y, max_spots, wall=None, banned=None):
    """A window of ``frame`` around the median grain holding about ``max_spots`` grains
    (the template's least squares costs memory in proportion to the grains).

    ``wall`` (bool per grain): the walls' grains, which neither choose the window nor
    count towards ``max_spots`` but stay in it (modelled spots).  Returns the window,
    the grains' positions in it, their ``wall`` flags and the window of ``banned``
    (a boolean image, or None).
    """
    frame = np.asarray(frame)
    wall = np.zeros(x.size, bool) if wall is None else np.asarray(wall, bool)
    flow = ~wall
    if flow.sum() <= max_spots:
        return frame, x, y, wall, banned
    ny, nx = frame.shape
    f = math.sqrt(max_spots / flow.sum())
    hy, hx = max(8, int(f * ny / 2)), max(8, int(f * nx / 2))
    cy = int(np.clip(np.median(y[flow]), hy, ny - hy))
    cx = int(np.clip(np.median(x[flow]), hx, nx - hx))
    y0, x0 = max(cy - hy, 0), max(cx - hx, 0)
    sub = frame[y0:cy + hy, x0:cx + hx]
    keep = (x >= x0) & (x < x0 + sub.shape[1]) & (y >= y0) & (y < y0 + sub.shape[0])
    ban = None if banned is None else np.asarray(banned, bool)[y0:cy + hy, x0:cx + hx]
    return sub, x[keep] - x0, y[keep] - y0, wall[keep], ban


def _near(shape, x, y, radius):
    """Flat indices of the pixels within ``radius`` px of any of the points."""
    if x.size == 0:
        return np.empty(0, np.int64)
    w = _Windows(np.asarray(x, float), np.asarray(y, float), shape, radius)
    return np.unique(w.pix)


def estimate_template(frames, positions, *, noise_size: float, smoothing_size: int,
                      radius: float, step: float = 0.5, n_iter: int = 3,
                      max_spots: int = 120, fit_radius: float | None = None,
                      walls=None, wall_radius: float | None = None,
                      wall_pixels=None) -> SpotTemplate:
    """Measure the radial spot profile of a movie by least squares.

    Parameters
    ----------
    frames : sequence of 2-D arrays
        A few raw frames.
    positions : sequence of (x, y) array pairs
        trackpy's positions of the grains in each frame (px).
    noise_size, smoothing_size : float, int
        The bandpass of :func:`linear_bandpass` (trackpy's ``noise_size``,
        ``smoothing_size``).
    radius : float
        Support of the profile (px); about one grain diameter, so that a
        neighbour's tail reaches the grain it touches.
    step : float
        Knot spacing (px).
    n_iter : int
        Alternations of profile and amplitudes.
    max_spots : int
        Grains used per frame (a window around the median grain; bounds the memory).
    fit_radius : float, optional
        When given, the grains' positions are refined (:func:`refine_positions`,
        this radius) with each new profile before the next alternation: trackpy's
        positions are pushed away from touching neighbours, and a profile fitted at
        them is wrong in the overlap.
    walls : sequence of bool arrays, optional
        Per frame, True for the positions that are the walls' grains
        (:func:`granshear.measure.walls.wall_features`).  They stay in the model
        (their amplitudes are fitted, so their light is taken off their
        neighbours') but do not choose the window, and the pixels within
        ``wall_radius`` of them are left out of the profile's least squares: a
        glued, packed ring is not the flowing grains' spot.
    wall_radius : float, optional
        px; default ``radius / 3`` (half a grain image for the default support
        of 1.5 grain images).
    wall_pixels : sequence of boolean images, optional
        Per frame, pixels also left out of the least squares (the walls' band,
        :func:`granshear.measure.walls.wall_band_pixels`: a wall grain the locator
        missed leaves its light there, beyond ``wall_radius`` of every located one).

    Notes
    -----
    Pixels closer than ``radius`` to the border of a sample window are left out of
    the profile's least squares (their light may come from grains beyond the
    window, which no located spot models).  On the demo's synthetic movie, whose
    spots are known, the two measures together bring the refined radial steps'
    gain from 0.984-0.991 to 0.994-0.998, that of the exact isolated-spot profile
    (alone, the positions overshoot to 1.004-1.009 and the border to 0.974-0.981;
    ``benchmarks/synthetic_gain.py``, docs/validation.md Sec. 10 (a)).
    """
    from scipy import sparse

    if not (radius > 2 * step > 0):
        msg = f"radius must exceed 2 step > 0 px, got radius={radius!r}, step={step!r}"
        raise InvalidParameterError(msg)
    K = int(math.floor(radius / step)) + 1
    if walls is None:
        walls = [None] * len(positions)
    elif len(walls) != len(positions):
        msg = (f"walls must give one mask per frame ({len(positions)}), got "
               f"{len(walls)}")
        raise InvalidParameterError(msg)
    wr = radius / 3.0 if wall_radius is None else float(wall_radius)
    if not (math.isfinite(wr) and wr >= 0):
        msg = f"wall_radius must be a distance >= 0 px, got {wall_radius!r}"
        raise InvalidParameterError(msg)
    if wall_pixels is None:
        wall_pixels = [None] * len(positions)
    elif len(wall_pixels) != len(positions):
        msg = (f"wall_pixels must give one image per frame ({len(positions)}), got "
               f"{len(wall_pixels)}")
        raise InvalidParameterError(msg)
    crops = []
    for f, (x, y), wm, wp in zip(frames, positions, walls, wall_pixels):
        x, y = np.asarray(x, float), np.asarray(y, float)
        if wm is not None and np.shape(wm) != x.shape:
            msg = f"walls: a mask of shape {np.shape(wm)} for {x.size} positions"
            raise InvalidParameterError(msg)
        if wp is not None and np.shape(wp) != np.shape(f):
            msg = f"wall_pixels: an image of shape {np.shape(wp)} for a frame {np.shape(f)}"
            raise InvalidParameterError(msg)
        crops.append(_crop(f, x, y, int(max_spots), wm, wp))
    images = [linear_bandpass(c[0], noise_size, smoothing_size) for c in crops]
    pos = [(c[1], c[2]) for c in crops]
    # the pixels of the walls' grains, left out of the profile's least squares
    banned = [_near(c[0].shape, c[1][c[3]], c[2][c[3]], wr) for c in crops]
    banned = [b if c[4] is None else np.union1d(b, np.flatnonzero(c[4]))
              for b, c in zip(banned, crops)]
    raw = [c[0] for c in crops] if fit_radius is not None else None
    n_flow = sum(int((~c[3]).sum()) for c in crops)
    del crops
    if n_flow < 10:
        msg = "fewer than 10 located grains in the sample frames: cannot measure the spot"
        raise InputDataError(msg)
    tmpl = SpotTemplate(step, tuple(np.exp(-0.5 * (np.arange(K) * step / (0.25 * radius)) ** 2)))
    amps = [np.ones(p[0].size) for p in pos]
    located = list(pos)
    for it in range(n_iter):
        AtA = np.zeros((K + 1, K + 1))
        Atb = np.zeros(K + 1)
        for B, (x, y), a, ban in zip(images, pos, amps, banned):
            w = _Windows(x, y, B.shape, tmpl.radius)
            # light near the window's border may come from grains beyond it, which no
            # located spot models: those pixels would widen the profile's tail
            ny, nx = B.shape
            m = min(tmpl.radius, 0.25 * min(ny, nx))
            py, px = np.divmod(w.pix, nx)
            inner = (px >= m) & (px < nx - m) & (py >= m) & (py < ny - m)
            if ban.size:
                inner &= ~np.isin(w.pix, ban)
            w.spot, w.pix, w.dx, w.dy, w.r = (v[inner] for v in (w.spot, w.pix, w.dx, w.dy,
                                                                   w.r))
            order = np.argsort(w.pix, kind="stable")
            pix_sorted = w.pix[order]
            flatB = B.ravel()
            # the design matrix row by row of pixels, in pixel ranges (bounded memory)
            bounds = np.linspace(0, B.size, 9).astype(np.int64)
            cuts = np.searchsorted(pix_sorted, bounds)
            for c0, c1 in zip(cuts[:-1], cuts[1:]):
                if c1 <= c0:
                    continue
                sel = order[c0:c1]
                k, f = tmpl._knots(w.r[sel])
                wa = a[w.spot[sel]]
                used, row = np.unique(w.pix[sel], return_inverse=True)
                A = sparse.csr_matrix((np.concatenate([wa * (1 - f), wa * f]),
                                       (np.concatenate([row, row]),
                                        np.concatenate([k, np.minimum(k + 1, K)]))),
                                      shape=(used.size, K + 1))
                AtA += (A.T @ A).toarray()
                Atb += A.T @ flatB[used]
        # knot K is the (fixed) zero beyond the support
        p = np.linalg.lstsq(AtA[:K, :K], Atb[:K], rcond=None)[0]
        if not (p[0] > 0):
            msg = "the measured spot profile is not bright at its centre: grains must be " \
                  "bright on a dark background"
            raise InputDataError(msg)
        tmpl = SpotTemplate(step, tuple(float(v) for v in p / p[0]))
        if raw is not None and it < n_iter - 1:
            # the next profile is fitted at positions refined with this one
            located = [refine_positions(f, x, y, tmpl, noise_size=noise_size,
                                        smoothing_size=smoothing_size,
                                        fit_radius=fit_radius)[:2]
                       for f, (x, y) in zip(raw, located)]
        amps = [_amplitudes(B, x, y, tmpl)[0] for B, (x, y) in zip(images, located)]
        pos = []
        for j, (B, (x, y)) in enumerate(zip(images, located)):
            # light the located spots do not explain joins the model as extra spots
            R = B - _render(x, y, amps[j], tmpl, B.shape).reshape(B.shape)
            ex, ey, _ = _unmodelled_peaks(R, x, y, float(np.median(amps[j])), 0.25 * radius)
            pos.append((np.r_[x, ex], np.r_[y, ey]))
            amps[j] = _amplitudes(B, pos[-1][0], pos[-1][1], tmpl)[0]
    return tmpl


def refine_positions(frame, x, y, template: SpotTemplate, *, noise_size: float,
                     smoothing_size: int, fit_radius: float, method: str = "fit",
                     n_iter: int = 3, max_shift: float = 1.0, extra_spots: bool = True,
                     engine: str = "auto", occluder_radius: float | None = None,
                     edge_width: float | None = None, error_model: str = "frame"):
    """Refined centres of one frame's grains.

    Parameters
    ----------
    frame : 2-D array
        The raw frame.
    x, y : ndarray
        Starting centres (trackpy's), px.
    template : SpotTemplate
    noise_size, smoothing_size : float, int
        The bandpass the template was measured with.
    fit_radius : float
        Radius of the disc about each centre that its fit uses (px).
    method : {"fit", "subtract", "occlusion"}
        Gauss-Newton fit of the spot (centre and amplitude), or centroid, of the
        neighbour-subtracted image; ``"occlusion"``:
        :func:`.occlusion.refine_occluded` (``template`` is then the raw spot, and
        ``occluder_radius``, ``edge_width`` are required; ``n_iter`` and ``extra_spots``
        are its own).
    n_iter : int
        Sweeps: the model image of all spots, then every grain's step with its
        neighbours' spots held fixed (a Jacobi iteration of the joint fit).
    max_shift : float
        Largest move of a centre per sweep (px); a refinement never moves a grain
        by more than ``n_iter * max_shift`` from trackpy's position.
    extra_spots : bool
        After the first sweep, model the residual's unexplained peaks as extra
        spots (grains the locator missed), fitted but not returned.
    error_model : str
        ``method="occlusion"``: how ``error`` is made (:mod:`.spot_error`; the default
        ``"frame"`` as below).  The other methods have ``"frame"`` only.

    Returns
    -------
    x, y, amplitude, error : ndarray
        Amplitudes in the units of the bandpassed image (peak of the spot);
        ``error``: the static error of each centre per coordinate (px), from the
        fit's covariance ``s^2 (J^T J)^-1`` with ``s^2`` the residual variance of
        the frame's fit discs (exact for white pixel noise, i.e. ``noise_size =
        0``; NaN for ``method="subtract"``).
    """
    if method not in METHODS:
        msg = f"method must be one of {METHODS}, got {method!r}"
        raise InvalidParameterError(msg)
    if engine not in ENGINES:
        msg = f"engine must be one of {ENGINES}, got {engine!r}"
        raise InvalidParameterError(msg)
    if error_model != "frame" and method != "occlusion":
        msg = (f"error_model={error_model!r} needs method='occlusion' (the other methods "
               "report the 'frame' error only)")
        raise InvalidParameterError(msg)
    if method == "occlusion":
        from .occlusion import refine_occluded

        if occluder_radius is None or edge_width is None:
            msg = "method='occlusion' needs occluder_radius and edge_width (px): " \
                  "measure them with occlusion.estimate_occlusion_model"
            raise InvalidParameterError(msg)
        return refine_occluded(frame, x, y, template, noise_size=noise_size,
                               smoothing_size=smoothing_size, fit_radius=fit_radius,
                               occluder_radius=occluder_radius, edge_width=edge_width,
                               max_shift=max_shift, error_model=error_model)
    B = linear_bandpass(frame, noise_size, smoothing_size)
    x = np.asarray(x, dtype=float).copy()
    y = np.asarray(y, dtype=float).copy()
    n = x.size
    if n == 0:
        return x, y, np.empty(0), np.empty(0)
    flat = B.ravel()
    ny, nx = B.shape
    a = flat[np.clip(np.rint(y), 0, ny - 1).astype(np.int64) * nx
             + np.clip(np.rint(x), 0, nx - 1).astype(np.int64)].copy()
    n_located = n
    kern = _kernels() if engine == "auto" else (None if engine == "numpy" else _kernels(True))
    fast = kern is not None and method == "fit"
    if kern is not None:
        vals = np.append(np.asarray(template.values, dtype=float), 0.0)
        h = int(math.ceil(template.radius))
        disc_x, disc_y = _disc(fit_radius)
        r32 = np.float32(fit_radius)
        everywhere = np.empty(0, dtype=np.uint8)

        def render(x, y, a, mask=everywhere):
            return kern.render(x, y, a, float(template.step), vals, ny, nx, h, mask)
    else:
        def render(x, y, a, mask=None):
            return _render(x, y, a, template, B.shape)
    for it in range(int(n_iter)):
        peaks = it == 1 and extra_spots
        if fast and not peaks:
            # the fit reads the model on the fit discs only: render it there alone
            model = render(x, y, a, kern.disc_mask(x, y, disc_x, disc_y, r32, ny, nx))
        else:
            model = render(x, y, a)
        if peaks:
            ex, ey, ea = _unmodelled_peaks(B - model.reshape(B.shape), x[:n_located],
                                           y[:n_located], float(np.median(a[:n_located])),
                                           0.5 * fit_radius)
            if ex.size:
                # the model is linear in the spots: add the extra ones to it
                model = model + render(ex, ey, ea)
                x, y, a = np.r_[x, ex], np.r_[y, ey], np.r_[a, ea]
                n = x.size
        if fast:  # the same normal equations, compiled, without the window arrays
            JtJ, Jte, n_pix = kern.normal_equations(flat, model, x, y, a, disc_x, disc_y, r32,
                                                    ny, nx, float(template.step), vals)
        else:
            w = _Windows(x, y, B.shape, fit_radius)
            s, pix, dx, dy, r = w.spot, w.pix, w.dx, w.dy, w.r
            p = template(r)
            e = flat[pix] - model[pix]  # B minus every modelled spot, the grain's own included
        if method == "fit" and not fast:
            dp = template.derivative(r)
            rs = np.where(r > 1e-9, r, 1.0)
            # columns of the Jacobian of a p(|x - x_i|) in (x_i, y_i, a_i)
            J = np.stack([-a[s] * dp * dx / rs, -a[s] * dp * dy / rs, p], axis=1)
            JtJ = np.zeros((n, 3, 3))
            Jte = np.zeros((n, 3))
            for u in range(3):
                Jte[:, u] = np.bincount(s, J[:, u] * e, n)
                for v in range(u, 3):
                    JtJ[:, u, v] = JtJ[:, v, u] = np.bincount(s, J[:, u] * J[:, v], n)
        if method == "fit":
            det = np.linalg.det(JtJ)
            good = np.abs(det) > 1e-9 * np.prod(np.diagonal(JtJ, axis1=1, axis2=2), axis=1)
            JtJ[~good] = np.eye(3)
            step = np.linalg.solve(JtJ, Jte[:, :, None])[:, :, 0]
            step[~good] = 0.0
            ddx, ddy = step[:, 0], step[:, 1]
            x0, y0, a0 = x.copy(), y.copy(), a  # where the last step's Jacobian was taken
            a = a + step[:, 2]
        else:
            m = np.clip(e + a[s] * p, 0, None)  # the grain's own light, neighbours removed
            mm = np.bincount(s, m, n)
            good = mm > 0
            ddx = np.where(good, np.bincount(s, m * dx, n) / np.where(good, mm, 1), 0.0)
            ddy = np.where(good, np.bincount(s, m * dy, n) / np.where(good, mm, 1), 0.0)
            pp = np.bincount(s, p * p, n)
            a = np.where(pp > 0, np.bincount(s, p * (e + a[s] * p), n) / np.maximum(pp, 1e-300),
                         a)
        shift = np.hypot(ddx, ddy)
        scale = np.where(shift > max_shift, max_shift / np.maximum(shift, 1e-300), 1.0)
        x += ddx * scale
        y += ddy * scale
    err = np.full(n, np.nan)
    m = slice(0, n_located)
    if method == "fit":
        if fast:
            ss = kern.residual_ss(flat, model, x0, y0, a0, disc_x, disc_y, r32, ny, nx,
                                  float(template.step), vals, step)
        else:
            e = e - (J * step[s]).sum(axis=1)
            ss, n_pix = float((e * e).sum()), e.size
        dof = max(n_pix - 3 * n, 1)
        s2 = float(ss / dof)
        cov = np.linalg.inv(JtJ)
        err = np.where(good, np.sqrt(s2 * 0.5 * np.clip(cov[:, 0, 0] + cov[:, 1, 1], 0, None)),
                       np.nan)
    return x[m], y[m], a[m], err[m]
