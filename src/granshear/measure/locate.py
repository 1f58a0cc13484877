"""Locate grains: trackpy's bandpass + centroid with parameters derived from the images.

The paper (Sec. III) filters each frame with a bandpass (short-wavelength
noise cutoff, long-wavelength cutoff of about one grain diameter, which also
removes uneven illumination) and takes the centroid of each bright region,
for a resolution better than 0.1 px.  :func:`trackpy.locate` does exactly
that; this module chooses its parameters from the grain diameter and a few
frames, and streams a movie through it frame by frame (optionally in
worker processes that each open the movie themselves).

Public API
----------
LocateParameters
    The parameters handed to trackpy, with how they were derived.
default_locate_parameters
    Derive them from the grain diameter (px) and sample frames.
locate_frames
    Locate every frame of a movie -> feature table (trackpy columns, px).
locate_diagnostics
    Features per frame and a pixel-locking check.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import math
import signal
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..units import require_positive
from .reading import Movie, open_movie

__all__ = ["LocateParameters", "default_locate_parameters", "locate_frames",
           "locate_diagnostics", "fastest_engine"]


@contextlib.contextmanager
def _quiet_trackpy():
    """trackpy installs its own INFO handler at import and logs every frame;
    silence it for the duration of one call and restore its level after."""
    lg = logging.getLogger("trackpy")
    old = lg.level
    lg.setLevel(max(old, logging.WARNING))
    try:
        yield
    finally:
        lg.setLevel(old)



@dataclass(frozen=True)
class LocateParameters:
    """Parameters handed to :func:`trackpy.locate` (lengths in px).

    ``diameter`` is trackpy's odd integer feature size, derived from the grain
    image diameter given by the user (``grain_image_diameter``).
    """

    grain_image_diameter: float
    diameter: int
    separation: float
    minmass: float
    noise_size: float
    smoothing_size: int
    percentile: float = 64.0
    threshold: float | None = None
    minmass_method: str = ""
    noise_sigma: float | None = None
    diameter_method: str = ""
    subpixel_mid_fraction: float | None = None
    engine: str = ""
    #: "none" (trackpy's centroids) or a :mod:`.refine` method with its measured spot
    refine: str = "none"
    refine_template: tuple[float, ...] | None = None
    refine_step: float = 0.5
    refine_fit_radius: float | None = None
    #: ``refine="occlusion"``: the occluding disc (px) measured from the sample frames
    refine_occluder_radius: float | None = None
    refine_edge_width: float | None = None
    #: ``walls`` given: the walls' grains found in the sample frames and left out
    #: (:func:`granshear.measure.walls.wall_features`' info; None without ``walls``)
    wall_features: dict | None = None
    #: Gaussian sigma (px) of the blur of the bandpassed frame on which the maxima and
    #: centroids are found (0: trackpy's own image); chosen from the sample frames
    detect_blur: float = 0.0
    detect_blur_method: str = ""
    #: per candidate blur (px): the median fitted error of the sample frames' centres (px)
    detect_blur_errors: dict | None = None

    def trackpy_kwargs(self) -> dict:
        kw = {"diameter": self.diameter, "separation": self.separation,
              "minmass": self.minmass, "noise_size": self.noise_size,
              "smoothing_size": self.smoothing_size, "percentile": self.percentile,
              "threshold": self.threshold, "engine": self.engine or fastest_engine()}
        if self.detect_blur > 0:
            kw["detect_blur"] = self.detect_blur
        return kw

    def refine_kwargs(self) -> dict | None:
        """Arguments of :func:`.refine.refine_positions` (None: no refinement)."""
        if self.refine == "none":
            return None
        from .refine import SpotTemplate

        kw = {"template": SpotTemplate(self.refine_step, tuple(self.refine_template)),
              "noise_size": 0.0, "smoothing_size": self.smoothing_size,
              "fit_radius": self.refine_fit_radius, "method": self.refine}
        if self.refine == "occlusion":
            kw.update(occluder_radius=self.refine_occluder_radius,
                      edge_width=self.refine_edge_width)
        return kw


def fastest_engine() -> str:
    """trackpy's refinement engine: ``"numba"`` when numba imports, else ``"python"``.

    The numba engine gives the same features (measured: identical positions
    and ``ep`` on the demo movie) 2-3x faster per frame; its first call in a
    process compiles for ~0.5 s CPU.
    """
    try:
        import numba  # noqa: F401
    except ImportError:
        return "python"
    return "numba"


def _odd(n: float, *, floor: bool = True) -> int:
    k = int(math.floor(n)) if floor else int(round(n))
    if k % 2 == 0:
        k -= 1
    return max(k, 3)


def _otsu(values: np.ndarray, nbins: int = 128) -> float:
    hist, edges = np.histogram(values, bins=nbins)
    mids = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * mids)
    mu0 = m0 / np.maximum(w0, 1)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    return float(edges[int(np.argmax(between[:-1])) + 1])


def _noise_sigma(frame, keep=None) -> float:
    """Pixel noise RMS from the median absolute difference of horizontal neighbours
    (only pairs of pixels both ``keep``, a boolean image, when given), quantization-aware
    on integer frames (:func:`.pixelnoise.pixel_noise_sigma`)."""
    from .pixelnoise import pixel_noise_sigma

    return pixel_noise_sigma(frame, keep)


def _mid_fraction(x, y) -> float:
    """Share of coordinates with fractional part in [0.25, 0.75), over 0.5 (1: no locking)."""
    frac = np.concatenate([np.mod(np.asarray(x), 1.0), np.mod(np.asarray(y), 1.0)])
    return float(((frac >= 0.25) & (frac < 0.75)).mean() / 0.5) if frac.size else float("nan")


def _minmass_and_locking(frames, tp_d, sep, ns, ss, percentile, threshold, minmass, D,
                         wall_of=None, blur=0.0):
    """minmass (derived unless given), how, and the pixel locking of the grains above it
    (``wall_of(x, y)``: True for the walls' grains, left out of both; ``blur``: the
    detection blur, :func:`_trackpy_locate`)."""
    cands = []
    # characterize=True although only mass is used: trackpy compiles its numba
    # refinement separately for each setting, and locating uses True
    for f in frames:
        kw = {"diameter": tp_d, "minmass": 0, "separation": sep, "noise_size": ns,
              "smoothing_size": ss, "percentile": percentile, "threshold": threshold,
              "characterize": True, "engine": fastest_engine(), "detect_blur": blur}
        cands.append(_trackpy_locate(f, kw))
    c = pd.concat(cands, ignore_index=True) if cands else pd.DataFrame(
        {"x": [], "y": [], "mass": []})
    c = c[c["mass"] > 0]
    if wall_of is not None and len(c):
        c = c[~wall_of(c["x"].to_numpy(), c["y"].to_numpy())]
    if minmass is not None:
        mm, method = float(minmass), "given"
    else:
        m = c["mass"].to_numpy()
        if m.size < 10:
            msg = ("found fewer than 10 bright features in the sample frames; check "
                   f"--diameter ({D:g} px) or that grains are bright on a dark background")
            raise InputDataError(msg)
        lm = np.log(m)
        cut = _otsu(lm)
        lo, hi = np.median(lm[lm < cut]), np.median(lm[lm >= cut])
        if hi - lo > math.log(3.0) and (lm >= cut).sum() >= 10:
            mm, method = float(math.exp(cut)), "otsu split of log mass"
        else:
            mm, method = float(0.2 * np.median(m)), "0.2 x median mass"
    g = c[c["mass"] >= mm]
    return mm, method, _mid_fraction(g["x"], g["y"])


def sample_frames(movie) -> list:
    """The frames ``default_locate_parameters`` derives a movie's parameters from: its
    first, middle and last (``granshear track`` and ``granshear calibrate`` alike)."""
    n = len(movie)
    return [movie[i] for i in sorted({0, n // 2, n - 1})]


def default_locate_parameters(sample_frames, diameter: float, *, separation=None,
                              minmass=None, noise_size=None, smoothing_size=None,
                              threshold=None, percentile: float = 64.0,
                              refine: str = "fit", walls: dict | None = None,
                              detect_blur: float | str | None = None) -> LocateParameters:
    """Derive trackpy's locate parameters from the grain diameter and a few frames.

    Parameters
    ----------
    sample_frames : sequence of 2-D arrays
        A few frames of the movie (3-5 suffice).
    diameter : float
        Diameter of a grain's image, px.
    separation, minmass, noise_size, smoothing_size : optional
        Override the derived value.  Defaults: trackpy diameter = the largest
        odd integer <= 0.8 ``diameter`` (dense grains touch; a mask as wide as
        a grain would take in its neighbours' light); ``separation`` = 0.6
        ``diameter`` (neighbours are one diameter apart, so trackpy's default
        ``diameter + 1`` would drop grains); ``noise_size`` = 1 px;
        ``smoothing_size`` (the bandpass long-wavelength cutoff, "roughly one
        particle diameter" in the paper) = odd ``diameter``; ``threshold``
        (bandpassed values below it are zeroed, which keeps pixel-noise maxima
        in dark regions from becoming candidates) = half the pixel-noise RMS
        estimated from the frames (an overestimate where grains are dense, so
        about 4 RMS of the smoothed noise); ``minmass`` from the mass
        distribution of the candidate features (below).
    detect_blur : float or "auto", optional
        Gaussian sigma (px) of a blur of trackpy's bandpassed frame on which the
        grains' maxima and centroids are found; 0: none (trackpy as it is); ``"auto"``:
        chosen from the sample frames (below).  Default ``DETECT_BLUR_DEFAULT`` (0:
        the choice did not pass its rule, docs/validation/camera_locate_rule.md).  At
        most ``diameter`` (a wider blur merges neighbouring grains).

    Notes
    -----
    Pixel locking: if the grains' centroids cluster on pixel centres (share
    of fractional parts in [0.25, 0.75) below 0.7 of the uniform value) the
    trackpy diameter is raised by 2 px, up to 1.3 ``diameter``.

    ``minmass``: all candidate maxima are located with ``minmass=0``.  If
    their log-mass distribution is bimodal (Otsu split with class medians a
    factor > 3 apart) the split is the threshold, else ``0.2 * median``
    (true grains have a unimodal mass distribution; noise maxima are faint).

    ``refine`` (default ``"fit"``): touching grains' centroids pull on each other;
    :mod:`granshear.measure.refine` measures the spot profile from the sample
    frames and refits every grain with its neighbours' spots subtracted
    (``"subtract"``: centroid of the neighbour-subtracted image; ``"none"``:
    trackpy's centroids).

    ``walls`` (``{"center": (cx, cy), "inner_radius": R, "grain_diameter": d,
    "gap": g or None}``, px and d): the cell geometry, when known.  A camera
    filming a cell sees the rough walls' glued grains, and every quantity above
    would otherwise be measured partly on them (on a rendered DEM movie with the
    walls in view the template's window, chosen about the median feature, held
    the inner wall's ring: 38 of its 85 grains).  The walls' grains are found
    among the sample frames' features by the empty band between them and the
    flow (:func:`granshear.measure.walls.wall_features`, the margin of
    ``granshear profiles --wall-margin auto``; the outer wall only with ``gap``);
    when there are any, the pixel noise is measured again off their band (the
    pixels closer to a wall's line than the band's end plus half a grain,
    :func:`granshear.measure.walls.wall_band_pixels`), the threshold follows it, and ``minmass``,
    the sub-pixel fraction and the spot template (:func:`.refine.estimate_template`
    ``walls``: its window, and its least squares off the band and half a grain
    image about each wall feature) leave them out (the trackpy
    diameter is the one chosen on all features).  Without wall grains in the picture nothing is
    marked and every value is the one measured without ``walls``.  What was
    found is in ``wall_features``.

    ``detect_blur``: trackpy takes a grain's brightest pixel and the centroid about it.
    A spot that is not brightest at its centre (a ring light's ring-shaped highlight on
    a white bead, flat after the bandpass to ~0.3 grain image) is located on its ring,
    up to the ring's radius off (measured on the foreign camera F2: 40 % of the grains
    2.5-3.5 px off at 11 px per grain, docs/validation.md Sec. 10 (s)).  A Gaussian
    blur of about the ring's radius makes such a spot brightest at its centre.  With
    ``detect_blur="auto"`` the blur is chosen by the locator's own precision: for each
    of ``BLUR_CANDIDATES`` (x ``diameter``) minmass and the spot template are measured
    at that blur's positions, the sample frames' grains are refined (``"fit"``) and the median of
    their fitted centre errors taken (the fit's covariance with the residual's
    variance: a spot located off its centre is fitted worse); a blur is taken only when
    its error is below ``BLUR_GAIN`` times that of no blur, then the one with the
    smallest error (errors in ``detect_blur_errors``).  On spots brightest at their
    centre no blur is taken and every parameter is the one without it.
    """
    D = require_positive(diameter, "diameter", "give the grain image diameter in px")
    if D < 4:
        msg = f"diameter must be >= 4 px for sub-pixel centroids, got {diameter!r}"
        raise InvalidParameterError(msg)
    blur_given = detect_blur is not None
    detect_blur = _check_detect_blur(DETECT_BLUR_DEFAULT if detect_blur is None
                                     else detect_blur, D)
    tp_d = _odd(0.8 * D)
    sep = 0.6 * D if separation is None else require_positive(separation, "separation")
    ns = 1.0 if noise_size is None else require_positive(noise_size, "noise_size")
    ss = _odd(D, floor=False) if smoothing_size is None else int(smoothing_size)
    sample_frames = [np.asarray(f) for f in sample_frames]
    threshold_given = threshold
    sigma = float(np.median([_noise_sigma(f) for f in sample_frames])) if sample_frames \
        else None
    if threshold is None and sigma is not None:
        threshold = 0.5 * sigma if sigma > 0 else None
    d_method = "largest odd integer <= 0.8 diameter"
    d_max = _odd(1.3 * D)
    while True:
        mm, method, mid = _minmass_and_locking(sample_frames, tp_d, sep, ns, ss, percentile,
                                               threshold, minmass, D)
        if mid >= 0.7 or tp_d + 2 > d_max:
            break
        # centroids stuck to pixel centres: the mask is too small for the blobs
        d_method = (f"raised from {tp_d} to {tp_d + 2}: pixel locking "
                    f"(subpixel mid fraction {mid:.2f} < 0.7)")
        tp_d += 2
    wall_info, wall_of, wall_pixels = None, None, None
    if walls is not None:
        wall_info, wall_of, wall_pixels = _sample_walls(
            sample_frames, walls, {"diameter": tp_d, "separation": sep, "minmass": mm,
                                   "noise_size": ns, "smoothing_size": ss,
                                   "percentile": percentile, "threshold": threshold})
        if wall_info["n_wall"]:
            wall_info["noise_sigma_with_walls"] = sigma
            wall_info.pop("_xy")
            sigma = float(np.median([_noise_sigma(f, ~wall_pixels(f.shape))
                                     for f in sample_frames]))
            if threshold_given is None:
                threshold = 0.5 * sigma if sigma > 0 else None
            mm, method, mid = _minmass_and_locking(sample_frames, tp_d, sep, ns, ss,
                                                   percentile, threshold, minmass, D,
                                                   wall_of=wall_of)
        else:
            wall_info.pop("_xy")
            wall_of = wall_pixels = None
    blur_errors = None
    if detect_blur == "auto":
        blur, blur_errors = _choose_blur(sample_frames, tp_d, sep, ns, ss, percentile,
                                         threshold, D, minmass, wall_of, wall_pixels)
        blur_method = (f"chosen: median fitted error {blur_errors[f'{blur:.4g}']:.3g} px "
                       f"against {blur_errors['0']:.3g} px without"
                       if blur > 0 else "none: no candidate lowers the fitted error by "
                       f"the factor {BLUR_GAIN:g}")
    else:
        blur = detect_blur
        blur_method = "given" if blur_given else "default"
    if blur > 0:
        mm, method, mid = _minmass_and_locking(sample_frames, tp_d, sep, ns, ss,
                                               percentile, threshold, minmass, D,
                                               wall_of=wall_of, blur=blur)
    minmass = mm
    ref = _refine_fields(refine, sample_frames, tp_d, sep, mm, ns, ss, percentile, threshold, D,
                         wall_of=wall_of, wall_pixels=wall_pixels, blur=blur)
    return LocateParameters(grain_image_diameter=D, diameter=tp_d, separation=float(sep),
                            minmass=float(minmass), noise_size=float(ns),
                            smoothing_size=int(ss), percentile=float(percentile),
                            threshold=None if threshold is None else float(threshold),
                            minmass_method=method, noise_sigma=sigma,
                            diameter_method=d_method, subpixel_mid_fraction=mid,
                            engine=fastest_engine(), wall_features=wall_info,
                            detect_blur=blur, detect_blur_method=blur_method,
                            detect_blur_errors=blur_errors, **ref)


def _check_detect_blur(detect_blur, D):
    """``detect_blur`` checked: ``"auto"`` or a sigma in px, 0 <= sigma <= ``D``."""
    if isinstance(detect_blur, str) and detect_blur == "auto":
        return detect_blur
    try:
        blur = None if isinstance(detect_blur, bool) else float(detect_blur)
    except (TypeError, ValueError):
        blur = None
    # a blur wider than a grain image merges neighbouring grains into one spot
    if blur is None or not (math.isfinite(blur) and 0 <= blur <= D):
        msg = (f"detect_blur must be a sigma from 0 (no blur) to the grain image diameter "
               f"({D:g} px) or 'auto', got {detect_blur!r}")
        raise InvalidParameterError(msg)
    return blur


def _choose_blur(frames, tp_d, sep, ns, ss, percentile, threshold, D, minmass, wall_of,
                 wall_pixels):
    """The detection blur (px) of ``BLUR_CANDIDATES`` and the median fitted error of
    each (keys: the blur in px, ``"%.4g"``)."""
    errs, unblurred = {}, None
    for b in BLUR_CANDIDATES:
        blur = float(b) * D
        try:
            e, _ = _blur_score(frames, blur, tp_d, sep, ns, ss, percentile, threshold, D,
                               minmass=minmass, wall_of=wall_of, wall_pixels=wall_pixels)
        except InputDataError as exc:
            # no spot measured at these positions (e.g. located on a ring, the profile
            # not bright at its centre): another blur may measure one
            if blur == 0:
                unblurred = exc
            e = float("inf")
        errs[f"{blur:.4g}"] = e
    e0 = errs["0"]
    ok = {k: v for k, v in errs.items()
          if k != "0" and math.isfinite(v) and v < BLUR_GAIN * e0}
    if not ok:
        if unblurred is not None:
            raise unblurred
        return 0.0, errs
    return float(min(ok, key=ok.get)), errs


def _sample_walls(frames, walls, kw):
    """The walls' grains among the sample frames' features: the margins (with each
    frame's wall positions under ``"_xy"``), a rule ``wall_of(x, y)`` marking any
    position with the same margins and ``wall_pixels(shape)``, their band's pixels
    (both None when no feature was located)."""
    from .walls import wall_band_pixels, wall_features

    if not isinstance(walls, dict) or not {"center", "inner_radius"} <= set(walls):
        msg = ("walls must be a dict with the cell's 'center' (px), 'inner_radius' (px) "
               "and optionally 'grain_diameter' (px) and 'gap' (d), got "
               f"{walls!r}")
        raise InvalidParameterError(msg)
    geo = {"center": walls["center"], "inner_radius": walls["inner_radius"],
           "grain_diameter": walls.get("grain_diameter") or kw["diameter"],
           "gap": walls.get("gap")}
    xy = []
    for f in frames:
        g = _locate_one(f, 0, kw)
        xy.append(g[["x", "y"]].to_numpy(dtype=float))
    allxy = np.concatenate(xy) if xy else np.empty((0, 2))
    if allxy.shape[0] == 0:
        return {"n_wall": 0, "_xy": []}, None, None
    mask, info = wall_features(allxy[:, 0], allxy[:, 1], **geo)
    cuts = np.cumsum([len(p) for p in xy])[:-1]
    masks = np.split(mask, cuts)
    info["_xy"] = [p[m] for p, m in zip(xy, masks)]

    def wall_of(x, y):
        return wall_features(x, y, **geo, margins=info)[0]

    def wall_pixels(shape):
        return wall_band_pixels(shape, info, **geo)

    return info, wall_of, wall_pixels


#: detection blurs tried (sigma, in grain image diameters): none, and blurs that fill in
#: a highlight ring of radius up to ~0.3 grain image (a ring light's, r sin(beta / 2))
BLUR_CANDIDATES = (0.0, 0.15, 0.2, 0.25)
#: a blur is taken only when it lowers the median fitted centre error by this factor
BLUR_GAIN = 0.8
#: ``detect_blur`` when not given: none.  ``"auto"`` was the candidate of
#: docs/validation/camera_locate_rule.md; on F2 (ring-lit white beads) it halved the
#: locating scatter (1.22 -> 0.65 px) and the corrected fluctuations' mean error (63 ->
#: 24 %), but the rule's E stayed 100 % (a bin unresolved with and without), so it is
#: not the default: ask for it (``granshear track --detect-blur auto``)
DETECT_BLUR_DEFAULT = 0.0


def _blur_score(frames, blur, tp_d, sep, ns, ss, percentile, threshold, D, minmass=None,
                wall_of=None, wall_pixels=None):
    """Median fitted error (px per coordinate, :func:`.refine.refine_positions`) of the
    sample frames' flowing grains located with detection blur ``blur`` (px) and refined
    with the spot template measured at those positions; with the minmass used."""
    from .refine import SpotTemplate, refine_positions

    mm, _, _ = _minmass_and_locking(frames, tp_d, sep, ns, ss, percentile, threshold,
                                    minmass, D, wall_of=wall_of, blur=blur)
    # the template's positions are the ones scored: each sample frame is located once
    pos = _sample_positions(frames, _sample_kwargs(tp_d, sep, mm, ns, ss, percentile,
                                                   threshold, blur))
    ref = _refine_fields("fit", frames, tp_d, sep, mm, ns, ss, percentile, threshold, D,
                         wall_of=wall_of, wall_pixels=wall_pixels, blur=blur, pos=pos)
    tm = SpotTemplate(ref["refine_step"], tuple(ref["refine_template"]))
    errs = []
    for f, (x, y) in zip(frames, pos):
        keep = np.ones(x.size, bool) if wall_of is None else ~wall_of(x, y)
        _, _, _, err = refine_positions(f, x, y, tm, noise_size=0.0, smoothing_size=ss,
                                        fit_radius=ref["refine_fit_radius"])
        errs.append(err[keep])
    e = np.concatenate(errs) if errs else np.array([])
    e = e[np.isfinite(e)]
    return (float(np.median(e)) if e.size else float("inf")), mm


def _sample_kwargs(tp_d, sep, mm, ns, ss, percentile, threshold, blur) -> dict:
    """The locator's keywords (:func:`_locate_one`) for the sample frames."""
    return {"diameter": tp_d, "separation": sep, "minmass": mm, "noise_size": ns,
            "smoothing_size": ss, "percentile": percentile, "threshold": threshold,
            "detect_blur": blur}


def _sample_positions(frames, kw) -> list:
    """Each sample frame's located positions, ``(x, y)`` arrays in px."""
    pos = []
    for f in frames:
        g = _locate_one(f, 0, kw)
        pos.append((g["x"].to_numpy(), g["y"].to_numpy()))
    return pos


def _refine_fields(refine, frames, tp_d, sep, mm, ns, ss, percentile, threshold, D,
                   wall_of=None, wall_pixels=None, blur=0.0, pos=None) -> dict:
    """The spot template of the sample frames (support 1.5 grain images, the reach of
    the bandpassed spot's negative ring), fitted within trackpy's mask radius
    (``wall_of(x, y)``: the walls' grains, whose pixels it leaves out), at ``pos`` (the
    frames' positions located with these parameters, :func:`_sample_positions`; None:
    located here)."""
    from .refine import METHODS, estimate_template

    if refine == "none":
        return {}
    if refine not in METHODS:
        msg = f"refine must be 'none' or one of {METHODS}, got {refine!r}"
        raise InvalidParameterError(msg)
    if pos is None:
        pos = _sample_positions(frames, _sample_kwargs(tp_d, sep, mm, ns, ss, percentile,
                                                       threshold, blur))
    masks = None if wall_of is None else [wall_of(x, y) for x, y in pos]
    bands = None if wall_pixels is None else [wall_pixels(np.shape(f)) for f in frames]
    # unblurred (noise_size 0): white pixel noise, so the fit's covariance is its error
    tm = estimate_template(frames, pos, noise_size=0.0, smoothing_size=ss, radius=1.5 * D,
                           fit_radius=0.5 * tp_d, walls=masks, wall_radius=0.5 * D,
                           wall_pixels=bands)
    if refine == "occlusion":
        from .occlusion import estimate_occlusion_model

        if masks is not None:
            from .refine import _near

            # the walls' band and the discs of their features, as for the template
            for b, (x, y), m in zip(bands, pos, masks):
                b.ravel()[_near(b.shape, x[m], y[m], 0.5 * D)] = True
        raw, R, w, _ = estimate_occlusion_model(frames, pos, diameter=D, noise_size=0.0,
                                                smoothing_size=ss, fit_radius=0.5 * tp_d,
                                                start=tm, wall_pixels=bands)
        return {"refine": refine, "refine_template": raw.values, "refine_step": raw.step,
                "refine_fit_radius": 0.5 * tp_d, "refine_occluder_radius": float(R),
                "refine_edge_width": float(w)}
    return {"refine": refine, "refine_template": tm.values, "refine_step": tm.step,
            "refine_fit_radius": 0.5 * tp_d}


_WORKER_MOVIE: Movie | None = None


def _quiet_worker_signals():
    """Initializer of a pool's worker process: SIGTERM back to the system's default.

    A forked worker inherits the CLI's SIGTERM handler, which raises an exception; a
    pool that terminates its remaining workers (after another one died) then printed
    one traceback per worker under the CLI's one-line error.
    """
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _init_worker(source=None):
    global _WORKER_MOVIE
    _quiet_worker_signals()
    if source is not None:
        _WORKER_MOVIE = open_movie(source)


def _trackpy_locate(frame, kw):
    """:func:`trackpy.locate` with ``kw``; ``kw["detect_blur"]`` > 0: on trackpy's
    bandpassed frame blurred by a Gaussian of that sigma (px), so that a spot that is
    not brightest at its centre (a ring-shaped highlight) becomes one that is: its
    maxima and centroids are then taken on the blurred image (``mass``, ``signal``,
    ``raw_mass`` in its units)."""
    import trackpy

    kw = dict(kw)
    blur = float(kw.pop("detect_blur", 0.0) or 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if blur <= 0:
            return trackpy.locate(np.asarray(frame), **kw)
        from scipy import ndimage

        img = trackpy.bandpass(np.asarray(frame), kw.pop("noise_size"),
                               kw.pop("smoothing_size"), threshold=kw.pop("threshold"))
        img = ndimage.gaussian_filter(img.astype(float), blur, mode="nearest")
        return trackpy.locate(img, preprocess=False, **kw)


def _locate_one(frame, t, kw, refine=None):
    f = _trackpy_locate(frame, kw)
    if refine is not None and len(f):
        from .refine import refine_positions

        f["x"], f["y"], _, err = refine_positions(frame, f["x"].to_numpy(),
                                                  f["y"].to_numpy(), **refine)
        if "ep" in f.columns and np.isfinite(err).any():
            f["ep"] = err  # trackpy's ep is that of its centroid, not of the fit
    f["frame"] = t
    return f


def _locate_chunk(indices, kw, frames=None, refine=None):
    out = []
    for k, t in enumerate(indices):
        frame = frames[k] if frames is not None else _WORKER_MOVIE[t]
        out.append(_locate_one(frame, t, kw, refine))
    return out


def locate_frames(movie, params: LocateParameters, *, frames=None, processes: int = 1,
                  chunk: int = 16, progress: bool = True) -> pd.DataFrame:
    """Locate grains in every frame, streaming (one frame in memory per worker).

    Parameters
    ----------
    movie : Movie, path or array
    params : LocateParameters
    frames : sequence of int, optional
        Frame indices (default all).
    processes : int
        Worker processes (each opens the movie itself, so frames are never
        pickled when the movie is a file).
    chunk : int
        Frames per task.
    progress : bool
        Progress on stderr (a bar on a terminal, plain lines otherwise).

    Returns
    -------
    DataFrame with trackpy's feature columns (``x``, ``y``, ``mass``, ``size``,
    ``ecc``, ``signal``, ``raw_mass``, ``ep``, ``frame``), in px.
    """
    from .progress import progress_bar

    movie = open_movie(movie)
    idx = list(range(len(movie))) if frames is None else [int(t) for t in frames]
    kw = params.trackpy_kwargs()
    ref = params.refine_kwargs()
    parts: list[pd.DataFrame] = []
    bar = progress_bar(len(idx), "locate", "frame", enabled=progress)
    processes = max(1, int(processes))
    chunks = [idx[i:i + chunk] for i in range(0, len(idx), chunk)]
    if processes == 1 or len(chunks) == 1:
        for t in idx:
            parts.append(_locate_one(movie[t], t, kw, ref))
            bar.update(1)
    else:
        in_memory = movie.path is None
        init_args = (None,) if in_memory else (movie.path,)
        with cf.ProcessPoolExecutor(max_workers=processes, initializer=_init_worker,
                                    initargs=init_args) as pool:
            futs = {}
            for c in chunks:
                fr = [movie[t] for t in c] if in_memory else None
                futs[pool.submit(_locate_chunk, c, kw, fr, ref)] = len(c)
            for fut in cf.as_completed(futs):
                parts.extend(fut.result())
                bar.update(futs[fut])
    bar.close()
    parts = [p for p in parts if len(p)]
    if not parts:
        msg = ("no grains located in any frame; check --diameter "
               f"({params.grain_image_diameter:g} px) and --minmass ({params.minmass:g})")
        raise InputDataError(msg)
    f = pd.concat(parts, ignore_index=True)
    del parts  # keep at most two copies of the feature table alive
    f = f.sort_values(["frame", "y", "x"], ignore_index=True)
    f["frame"] = f["frame"].astype(np.int64)
    return f


def locate_diagnostics(features: pd.DataFrame) -> dict:
    """Features per frame and a pixel-locking check.

    ``subpixel_mid_fraction``: fraction of ``x`` and ``y`` whose fractional
    part lies in [0.25, 0.75), over 0.5.  1 means no pixel locking; well below
    1 means centroids are pulled to pixel centres (a mask too small for the
    blobs; try a larger ``--diameter``), which biases small displacements.
    """
    per_frame = features.groupby("frame").size()
    mid = _mid_fraction(features["x"].to_numpy(), features["y"].to_numpy())
    return {"n_frames_with_features": int(per_frame.size),
            "features_per_frame_median": float(per_frame.median()),
            "features_per_frame_min": int(per_frame.min()),
            "subpixel_mid_fraction": mid}
