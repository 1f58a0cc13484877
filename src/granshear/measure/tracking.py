"""Grains -> tracks: locate (bandpass + centroid) and flow-predicted linking.

Locating follows the paper (Sec. III): a bandpass filter removes pixel noise
and uneven illumination, and the centroid of each bright region gives its
position to a fraction of a pixel.  trackpy does both (:func:`trackpy.locate`);
this module only chooses its parameters from the one that matters, the grain
``diameter`` in px, and from the images themselves.

Linking is the hard part.  Next to the inner cylinder grains move almost a
grain spacing per frame, so the nearest feature in the next frame is often
the grain *behind*, and plain nearest-neighbour linking (trackpy's
Crocker-Grier minimisation of the total squared displacement) mislinks and
biases the mean velocity low.  We therefore

1. estimate the mean azimuthal flow before linking, from the histogram of all
   feature-pair displacements between successive frames in thin strips
   parallel to the wall: a grain's own displacement gives a sharp peak, pairs
   with its neighbours give broad ones because the packing is disordered
   (``_pair_profile``);
   Only the mobile frame pairs are used (all of them in a steady flow, the
   slips of a stick-slip flow), and each frame pair gets its own speed factor
   ``a_t`` (1 in a steady flow; ~0 while the wall sticks), from the same kind
   of histogram of ``along / V`` in the fast strips;
2. predict every grain's displacement from that flow (a rotation about the
   cell centre by ``a_t V(r) / r``, or a translation for a linear cell) and
   link in the co-moving frame with a search radius of half a grain spacing
   (trackpy's ``predictor`` hook);
3. re-estimate the flow profile, the speed factors (and, if they were not
   given, the centre and inner radius) from the linked steps, and re-link,
   until the prediction changes by less than ``tol`` grain spacings RMS, or
   0.1 spacing for 99 % of the grains (at most ``iterations`` links).

In every link pass a link is refused when its step is an outlier among its
neighbours' (beyond 8 local standard deviations, or beyond 4 with a spot whose
brightness or size changed beyond 4): where grains overlap in projection a
feature can jump to the neighbouring grain or to a grain of the layer below,
and one such jump outweighs hundreds of good steps in a fluctuation
(:func:`granshear.measure.linking.refuse_outlier_links`; docs/validation.md
Sec. 10).

No parameter needs tuning; the geometry is optional and estimated from the
flow field when missing (centre: least squares of the perpendiculars to the
local flow direction; inner radius: innermost grains touch the wall).

Public API
----------
LocateParameters, default_locate_parameters, locate_frames
    trackpy locate with parameters derived from the grain diameter
    (defined in :mod:`granshear.measure.locate`, re-exported here).
FlowGeometry, FlowProfile, estimate_geometry
    Wall position, flow direction and mean flow profile (px, px/frame;
    defined in :mod:`granshear.measure.flowfield`, re-exported here).
link_flow -> LinkResult, link_plain
    Flow-predicted iterated linking; plain trackpy linking for comparison.
link_diagnostics, locate_diagnostics
    Link quality and pixel-locking checks.
track_movie -> TrackResult
    The convenience wrapper: movie -> tracks (trackpy schema, px); ``refine="auto"``
    chooses ``fit`` or ``occlusion`` from the movie (:func:`choose_refine_for_movie`).
choose_refine_for_movie -> AutoRefine
    That choice alone: a block of frames tracked both ways, and
    :func:`granshear.measure.choice.choose_refinement` on the two.
table_format, write_tracks, write_tracks_chunked, read_tracks
    CSV / Parquet track tables chosen by extension, written atomically (whole, or
    chunk by chunk from the located chunks' files).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..errors import InputDataError, InvalidParameterError
from ..units import require_positive
from .flowfield import (
    FlowGeometry, FlowProfile, _scale_of,
    _steps, estimate_geometry,
)
from .locate import (
    LocateParameters, _quiet_trackpy, default_locate_parameters, locate_diagnostics,
    locate_frames, sample_frames,
)
from .linking import (
    OUTLIER_THRESHOLD, check_outlier_threshold, label_tracks, link_pairs, spot_appearance,
)
from .quality import raise_if_not_grains
from .reading import Movie, open_movie

__all__ = [
    "LocateParameters", "default_locate_parameters", "locate_frames",
    "FlowGeometry", "FlowProfile", "estimate_geometry",
    "LinkResult", "link_flow", "link_plain", "link_diagnostics", "locate_diagnostics",
    "TrackResult", "track_movie", "AutoRefine", "choose_refine_for_movie", "auto_block",
    "REFINE_CHOICES", "table_format", "write_tracks", "write_tracks_chunked",
    "read_tracks",
]

log = logging.getLogger(__name__)

#: the feature columns linking reads: positions, and the spot rule's mass and size
LINK_COLUMNS = ("x", "y", "mass", "size")
FEATURE_COLUMNS = ["frame", "particle", "x", "y", "mass", "size", "ecc", "signal",
                   "raw_mass", "ep"]
#: what ``track_movie(refine=...)`` accepts
REFINE_CHOICES = ("fit", "occlusion", "auto", "subtract", "none")


# ----------------------------------------------------------------------------- link
def _predictor(geometry: FlowGeometry, profile: FlowProfile, scales=None):
    scales = scales or {}

    def predict(t, points):
        pos = np.array([p.pos for p in points], dtype=float).reshape(-1, 2)
        if pos.size == 0:
            return pos
        v = scales.get(int(t), 1.0) * profile(geometry.wall_distance(pos[:, 0], pos[:, 1]))
        x, y = geometry.displace(pos[:, 0], pos[:, 1], v)
        return np.stack([x, y], axis=1)

    return predict


def _flow_predict(geometry: FlowGeometry, profile: FlowProfile, scales=None):
    """Vectorised prediction for :func:`granshear.measure.linking.link_pairs`."""

    def predict(frame_to, x, y):
        v = _scale_of(scales, frame_to - 1) * profile(geometry.wall_distance(x, y))
        return geometry.displace(x, y, v)

    return predict


def _flow_link(features, search_range, geometry, profile, scales, progress=None,
               outlier_threshold=OUTLIER_THRESHOLD, stats=None):
    """Tracks (rows sorted by frame) and their steps ``(x0, y0, x1, y1, frame0)``."""
    f = features.drop(columns=["particle"], errors="ignore")
    f = f.sort_values("frame", kind="stable", ignore_index=True)
    x, y, t = f["x"].to_numpy(dtype=float), f["y"].to_numpy(dtype=float), f["frame"].to_numpy()
    s, d = link_pairs(x, y, t, search_range, predict=_flow_predict(geometry, profile, scales),
                      progress=progress, outlier_threshold=outlier_threshold,
                      appearance=spot_appearance(f), stats=stats)
    f["particle"] = label_tracks(len(f), s, d)
    return f, (x[s], y[s], x[d], y[d], t[s])


def _trackpy_link(features, search_range, predictor=None, memory=0):
    import trackpy

    f = features.drop(columns=["particle"], errors="ignore")
    with warnings.catch_warnings(), _quiet_trackpy():
        warnings.simplefilter("ignore")
        return trackpy.link(f, search_range, pos_columns=["x", "y"], memory=memory,
                            predictor=predictor, adaptive_stop=0.2 * search_range,
                            adaptive_step=0.9)


def link_plain(features: pd.DataFrame, search_range: float, *, memory: int = 0) -> pd.DataFrame:
    """Plain trackpy linking (no prediction), for comparison."""
    require_positive(search_range, "search_range")
    return _trackpy_link(features, search_range, None, memory)


def link_diagnostics(tracks, geometry: FlowGeometry | None, profile: FlowProfile | None,
                     spacing: float, scales: dict | None = None, *, steps=None) -> dict:
    """Link quality: fraction linked, long steps, residual after the prediction.

    ``fraction_linked``: features in all but the last frame whose particle is
    found in the next frame.  ``fraction_steps_over_half_spacing``: raw steps
    longer than half a grain spacing (a link a nearest-neighbour tracker would
    be unsure of).  ``residual_rms_px`` / ``residual_rms_spacing``: RMS of the
    step minus the predicted displacement (2-D), the prediction being
    ``scales[t + 1] * profile`` for a step leaving frame ``t``.  ``steps``:
    the tracks' ``(x0, y0, x1, y1, frame0)`` when already known.
    """
    x0, y0, x1, y1, t0 = _steps(tracks) if steps is None else steps
    last = tracks["frame"].max()
    n_cand = int((tracks["frame"] < last).sum())
    step = np.hypot(x1 - x0, y1 - y0)
    out = {"n_features": int(len(tracks)), "n_steps": int(step.size),
           "n_tracks": int(tracks["particle"].nunique()),
           "fraction_linked": float(step.size / n_cand) if n_cand else 0.0,
           "fraction_steps_over_half_spacing": float((step > 0.5 * spacing).mean())
           if step.size else 0.0}
    if geometry is not None and profile is not None and step.size:
        v = _scale_of(scales, t0) * profile(geometry.wall_distance(x0, y0))
        px, py = geometry.displace(x0, y0, v)
        res = np.hypot(x1 - px, y1 - py)
        out["residual_rms_px"] = float(np.sqrt(np.mean(res**2)))
        out["residual_rms_spacing"] = out["residual_rms_px"] / spacing
    return out


@dataclass
class LinkResult:
    """Outcome of :func:`link_flow`.

    Attributes
    ----------
    tracks : DataFrame
        Features with a ``particle`` column (trackpy schema), px.
    geometry : FlowGeometry
    profile : FlowProfile
        Final flow estimate (from the linked steps).
    history : list of dict
        Per iteration: the flow estimate used for the prediction, the change
        of the prediction it led to, and the link diagnostics.
    diagnostics : dict
        Link quality of the final tracks (see :func:`link_diagnostics`) and
        geometry estimation details.
    success : bool
        True if the prediction converged (changed by < ``tol`` spacings).
    message : str
    """

    tracks: pd.DataFrame
    geometry: FlowGeometry
    profile: FlowProfile
    history: list
    diagnostics: dict
    success: bool
    message: str


def link_flow(features: pd.DataFrame, *, grain_diameter: float, spacing: float | None = None,
              center=None, inner_radius=None, search_range: float | None = None,
              iterations: int = 3, tol: float = 0.02, strip: float = 0.25,
              progress: bool = False,
              outlier_threshold=OUTLIER_THRESHOLD) -> LinkResult:
    """Link features into tracks with a flow-predicted, iterated linker.

    Parameters
    ----------
    features : DataFrame
        ``frame``, ``x``, ``y`` (px), e.g. from :func:`locate_frames`.
    grain_diameter : float
        Grain diameter, px.
    spacing : float, optional
        Typical distance between neighbouring grains, px; default the median
        nearest-neighbour distance of the features.
    center, inner_radius : optional
        Cell geometry in px; estimated when missing (see :func:`estimate_geometry`).
    search_range : float, optional
        Search radius in the co-moving frame, px (default half a spacing).
    iterations : int
        Maximum number of trackpy links (>= 1).
    tol : float
        Stop when the predicted displacement changes by less than ``tol``
        spacings (RMS over the features), or by less than 0.1 spacing for
        99 % of them (such changes cannot alter a link within a search radius
        of half a spacing).
    strip : float
        Width of the wall-parallel strips of the flow profile, grain diameters.
    progress : bool
        Progress of each link pass on stderr (frame pairs linked).
    outlier_threshold : (float, float), float or None
        Refuse a link whose step is an outlier among its neighbours' beyond
        ``[0]`` local standard deviations, or beyond ``[1]`` with a spot
        (log ``mass``, ``size``) that changed by more than ``[1]`` (a feature
        that jumped to another grain across an occlusion;
        :func:`granshear.measure.linking.refuse_outlier_links`);
        ``None`` keeps every optimal link.  ``diagnostics["fraction_refused"]``
        is the fraction of the optimal links refused in the final pass.

    Returns
    -------
    LinkResult
    """
    from .streamlink import TableSource, TableSink, link_stream

    source = TableSource(features)
    sink = TableSink()
    res = link_stream(source, grain_diameter=grain_diameter, spacing=spacing, center=center,
                      inner_radius=inner_radius, search_range=search_range,
                      iterations=iterations, tol=tol, strip=strip, progress=progress,
                      outlier_threshold=outlier_threshold, sink=sink)
    return LinkResult(tracks=sink.tracks, geometry=res.geometry, profile=res.profile,
                      history=res.history, diagnostics=res.diagnostics, success=res.success,
                      message=res.message)


# ----------------------------------------------------------------------------- auto
def auto_block(n_frames: int) -> tuple[int, int]:
    """The consecutive frames ``[first, end)`` on which ``refine="auto"`` decides: ``N =
    min(n, max(20, min(40, n // 5)))`` from the middle of the movie (at most a fifth of a
    movie longer than 100 frames, so that the two extra locates stay below ~20 % of
    tracking with ``occlusion``; docs/validation.md Sec. 10 (j))."""
    n = int(n_frames)
    N = min(n, max(20, min(40, n // 5)))
    a = (n - N) // 2
    return a, a + N


@dataclass
class AutoRefine:
    """Outcome of :func:`choose_refine_for_movie`.

    Attributes
    ----------
    choice_result : RefineChoice
        The statistic and the decision (:func:`granshear.measure.choice.choose_refinement`).
    locate : dict
        ``"fit"`` and ``"occlusion"``: the movie's :class:`LocateParameters` for each
        (``"fit"`` alone when the ``fit`` block could not be linked).
    block : (int, int)
        The frames ``[first, end)`` tracked both ways.
    timing_s : dict
        Wall time of the locate parameters and of the block (s).
    """

    choice_result: object
    locate: dict
    block: tuple
    timing_s: dict

    @property
    def choice(self) -> str:
        return self.choice_result.choice

    def as_dict(self) -> dict:
        """The sidecar's ``diagnostics.refine_choice``."""
        return self.choice_result.as_dict() | {"block": list(self.block),
                                               "timing_s": dict(self.timing_s)}


def choose_refine_for_movie(source, diameter: float, *, grain_diameter: float | None = None,
                            center=None, inner_radius=None, minmass=None, separation=None,
                            noise_size=None, smoothing_size=None, search_range=None,
                            iterations: int = 3, outlier_threshold=OUTLIER_THRESHOLD,
                            block=None, sample=None, walls=None,
                            detect_blur=None) -> AutoRefine:
    """``fit`` or ``occlusion`` for this movie, from the movie alone.

    The block of consecutive frames :func:`auto_block` (or ``block``) is located with
    both refinements and linked with the flow linker (geometry as given, else
    estimated from the ``fit`` block's flow); then
    :func:`granshear.measure.choice.choose_refinement` compares the two.  Parameters
    as :func:`track_movie`; ``sample``: the frames the locate parameters come from
    (default ``granshear.measure.locate.sample_frames``); ``walls``: the cell geometry
    :func:`~granshear.measure.locate.default_locate_parameters` takes to leave the walls'
    grains out of the self-measurement (:func:`track_movie` builds it);
    ``detect_blur``: as :func:`track_movie` (the blur chosen with ``fit`` is used for
    ``occlusion`` too: one spot, one detection).

    ``fit`` is measured first, and a block whose ``fit`` features cannot be linked
    stops there, before the occlusion model's costlier parameters are measured: a
    movie without grains raises the ``fit`` path's error ("no grain-like features",
    :mod:`granshear.measure.quality`), a block that is the whole movie raises the
    linker's own error (the ``fit`` run would fail alike), and otherwise ``fit`` is
    kept (``reason`` says why; ``locate`` then holds ``fit`` alone).  So is ``fit``
    when only the occlusion block cannot be linked.

    Returns
    -------
    AutoRefine
    """
    import time

    from .choice import THRESHOLD, RefineChoice, choose_refinement

    owned = not isinstance(source, Movie)
    movie = open_movie(source)
    timing = {"locate_parameters": 0.0, "block": 0.0, "statistic": 0.0}
    lps, links = {}, {}
    try:
        n = len(movie)
        if n < 2:
            msg = f"refine='auto' needs a movie of at least 2 frames, got {n}"
            raise InputDataError(msg)
        a, b = auto_block(n) if block is None else (int(block[0]), int(block[1]))
        if not (0 <= a < b <= n and b - a >= 2):
            msg = f"block must be two frame indices 0 <= first < end <= {n}, got {block!r}"
            raise InvalidParameterError(msg)
        t = time.perf_counter()
        sample = sample_frames(movie) if sample is None else sample
        timing["locate_parameters"] += time.perf_counter() - t
        reason = None
        for r in ("fit", "occlusion"):
            t = time.perf_counter()
            lps[r] = default_locate_parameters(sample, diameter, separation=separation,
                                               minmass=minmass, noise_size=noise_size,
                                               smoothing_size=smoothing_size, refine=r,
                                               walls=walls, detect_blur=detect_blur)
            if detect_blur == "auto":
                detect_blur = lps[r].detect_blur
            D = (float(grain_diameter) if grain_diameter is not None
                 else lps["fit"].grain_image_diameter)
            t1 = time.perf_counter()
            timing["locate_parameters"] += t1 - t
            feats = locate_frames(movie, lps[r], frames=range(a, b), progress=False)
            try:
                links[r] = link_flow(feats, grain_diameter=D, center=center,
                                     inner_radius=inner_radius, search_range=search_range,
                                     iterations=iterations,
                                     outlier_threshold=outlier_threshold)
            except InputDataError as exc:
                if r == "fit":
                    # what the fit run would say, before the occlusion model's costlier
                    # parameters are measured
                    _raise_if_noise(exc, lambda f=feats: f, D, {"diameter": float(diameter)})
                    if (a, b) == (0, n):
                        if len(feats) == 0:
                            from .chunked import no_grains_error

                            raise no_grains_error(lps["fit"]) from None
                        raise
                reason = (f"the {r} block could not be linked ({exc}): fit kept"
                          + (", the whole movie decides" if r == "fit" else ""))
                break
            finally:
                timing["block"] += time.perf_counter() - t1
    finally:
        if owned:
            movie.close()
    if reason is not None:
        res = RefineChoice("fit", float("nan"), float("nan"), float(THRESHOLD), float("nan"),
                           [], b - a, reason)
    else:
        t = time.perf_counter()
        res = choose_refinement(links["fit"].tracks, links["occlusion"].tracks,
                                links["fit"].geometry, grain_diameter=D)
        timing["statistic"] = time.perf_counter() - t
    return AutoRefine(res, lps, (a, b), timing)


# ----------------------------------------------------------------------------- wrapper
@dataclass
class TrackResult:
    """Outcome of :func:`track_movie`: tracks (trackpy schema, px) and how they were made."""

    tracks: pd.DataFrame | None
    locate: LocateParameters
    link: LinkResult | None
    parameters: dict
    diagnostics: dict
    #: a streamed run (``tracks`` None): the centre its final linked steps turn about
    center_from_steps: object = None


def track_movie(source, diameter: float, *, grain_diameter: float | None = None,
                center=None, inner_radius=None, minmass=None, separation=None,
                noise_size=None, smoothing_size=None, search_range=None,
                iterations: int = 3, link: str = "flow", processes: int = 1,
                progress: bool = True, workers: int | None = None,
                scheduler: str | None = None, chunk_frames: int = 100, checkpoint=None,
                resume: bool = False, refine: str = "auto",
                outlier_threshold=OUTLIER_THRESHOLD, lean: bool = False,
                gap: float | None = None, detect_blur: float | str | None = None,
                order_along_tracks: bool = False) -> TrackResult:
    """Locate and link the grains of a movie (the convenience wrapper).

    Parameters
    ----------
    source : path, Movie or array
        The movie (see :func:`granshear.measure.reading.open_movie`).
    diameter : float
        Grain image diameter, px (the only required parameter).
    grain_diameter : float, optional
        Grain diameter for the geometry, px (default ``diameter``).
    center, inner_radius : optional
        Cell geometry, px; estimated from the flow when missing.
    minmass, separation, noise_size, smoothing_size : optional
        Override the derived locate parameters.
    detect_blur : float or "auto", optional
        Gaussian sigma (px) of the blur of the bandpassed frame the grains are found
        on, 0: none (the default), ``"auto"``: chosen from the sample frames
        (:func:`~granshear.measure.locate.default_locate_parameters`).
    search_range : float, optional
        ``link="flow"``: search radius in the co-moving frame (default half a
        spacing); ``link="plain"``: trackpy's search range (default 0.8 d).
    iterations : int
        Maximum number of link passes for ``link="flow"``.
    link : {"flow", "plain"}
    processes : int
        Old name of ``workers`` (used when ``workers`` is not given).
    progress : bool
        Progress on stderr: a bar per stage on a terminal, plain lines otherwise.
    workers : int, optional
        Local worker processes that locate the frame chunks (default 1).
    scheduler : str, optional
        Address of a dask.distributed scheduler whose workers locate the chunks.
    chunk_frames : int
        Frames per chunk (see :func:`granshear.measure.chunked.locate_chunked`).
    checkpoint : path, optional
        Folder for per-chunk checkpoints; ``resume`` continues from it.  The
        caller removes it once the result is safely written.
    resume : bool
    refine : {"fit", "occlusion", "auto", "subtract", "none"}
        Refinement of trackpy's centroids for touching grains
        (:mod:`granshear.measure.refine`; ``"occlusion"``: grains that hide each
        other, :mod:`granshear.measure.occlusion`; ``"auto"``: ``fit`` or
        ``occlusion`` chosen from a block of the movie, :func:`choose_refine_for_movie`,
        recorded in ``diagnostics["refine_choice"]``; the default, docs/validation.md
        Sec. 10 (k)); ``"none"``: trackpy alone.
    outlier_threshold : (float, float), float or None
        ``link="flow"``: refuse links whose step is an outlier among its
        neighbours' (see :func:`link_flow`); ``None`` keeps them all.
    lean : bool
        Needs ``checkpoint``.  ``link="flow"``: link chunk file by chunk file
        (:mod:`granshear.measure.streamlink`), holding one chunk, the frame
        pair being linked and a few numbers per frame, never the movie's
        features; the tracks are not returned (``tracks`` is None) but left in
        ``checkpoint/link/tracks-<first frame>.npy`` (particle and row in the
        chunk file), listed with the chunk files in
        ``diagnostics["chunks"]["files"]`` as ``(first, end, chunk file,
        track file)``, and :func:`write_tracks_chunked` writes the table chunk
        by chunk.  ``link="plain"``: only what linking reads (``frame, x, y,
        mass, size``), ``particle`` and ``_row`` are held; files as
        ``(first, end, chunk file)``.
    gap : float, optional
        Distance between the walls' lines, grain diameters.  With ``center`` and
        ``inner_radius`` given, the walls' grains in the picture are found in the
        sample frames and left out of the locate parameters' self-measurement
        (:func:`default_locate_parameters` ``walls``: the inner wall, and the
        outer one with ``gap``); a movie without them gets the same parameters.
    order_along_tracks : bool
        With the occlusion refinement (``refine="occlusion"``, or ``"auto"`` when it
        chooses it): after linking, decide each pair of tracks' front/back order once
        from all the frames they are close in and refine every frame again with those
        orders (:func:`granshear.measure.occlusion_tracks.refine_along_tracks`, its
        statistics in ``diagnostics["order_along_tracks"]``; a second pass over the
        movie).  Off by default (docs/validation.md Sec. 10 (u)); not with ``lean``.

    Notes
    -----
    The tracks do not depend on ``workers``, ``scheduler`` or
    ``chunk_frames``: every frame is located on its own and every frame pair
    is linked on its own, so chunked and serial runs agree exactly.
    ``diagnostics["timing_s"]`` holds the wall time of each stage.
    """
    import time

    timing = {}
    t_start = time.perf_counter()
    if link not in ("flow", "plain"):
        msg = f"link must be 'flow' or 'plain', got {link!r}"
        raise InvalidParameterError(msg)
    check_outlier_threshold(outlier_threshold, "outlier_threshold (--outlier-threshold)")
    from .chunked import locate_chunked

    workers = int(processes if workers is None else workers)
    owned = not isinstance(source, Movie)
    movie = open_movie(source)
    n = len(movie)
    timing["open"] = time.perf_counter() - t_start
    if refine not in REFINE_CHOICES:
        msg = f"refine must be one of {REFINE_CHOICES}, got {refine!r}"
        raise InvalidParameterError(msg)
    if order_along_tracks and refine not in ("occlusion", "auto"):
        msg = ("order_along_tracks (--order-along-tracks) decides the occlusion model's "
               f"orders: it needs refine='occlusion' or 'auto' (--refine occlusion), got "
               f"{refine!r}")
        raise InvalidParameterError(msg)
    if order_along_tracks and lean:
        msg = ("order_along_tracks re-refines every frame from the whole table: it is not "
               "available with lean=True (granshear track holds the table itself when asked)")
        raise InvalidParameterError(msg)
    t0 = time.perf_counter()
    sample = sample_frames(movie)
    walls = None if center is None or inner_radius is None else {
        "center": tuple(float(c) for c in center), "inner_radius": float(inner_radius),
        "grain_diameter": float(grain_diameter if grain_diameter is not None else diameter),
        "gap": None if gap is None else float(gap)}
    auto = None
    if refine == "auto":
        if checkpoint is not None and not resume:
            # refused before the block is measured, as the other refinements' runs
            # refuse it before locating (locate_chunked checks the manifest itself)
            from ..io import check_checkpoint

            check_checkpoint(checkpoint, {}, resume=False)
        auto = choose_refine_for_movie(
            movie, diameter, grain_diameter=grain_diameter, center=center,
            inner_radius=inner_radius, minmass=minmass, separation=separation,
            noise_size=noise_size, smoothing_size=smoothing_size, search_range=search_range,
            iterations=iterations, outlier_threshold=outlier_threshold, sample=sample,
            walls=walls, detect_blur=detect_blur)
        lp = auto.locate[auto.choice]
        log.info("%s", auto.choice_result.summary())
    else:
        lp = default_locate_parameters(sample, diameter, separation=separation,
                                       minmass=minmass, noise_size=noise_size,
                                       smoothing_size=smoothing_size, refine=refine,
                                       walls=walls, detect_blur=detect_blur)
    del sample
    timing["locate_parameters"] = time.perf_counter() - t0
    D = float(grain_diameter) if grain_diameter is not None else lp.grain_image_diameter
    params = {"movie": str(movie.path) if movie.path else "<array>", "n_frames": n,
              "frame_shape": list(movie.frame_shape), "diameter": float(diameter),
              "grain_diameter": D, "locate": asdict(lp), "link": link,
              "center": None if center is None else [float(c) for c in center],
              "inner_radius": inner_radius, "search_range": search_range,
              "iterations": iterations, "outlier_threshold": None if outlier_threshold is None
              else np.atleast_1d(outlier_threshold).astype(float).tolist(),
              "refine": refine, "refine_used": lp.refine,
              "gap": None if gap is None else float(gap),
              # whether the order along tracks was applied (set below where it is)
              "order_along_tracks": False}
    t0 = time.perf_counter()
    stream = lean and link == "flow"
    features, chunk_info = locate_chunked(
        movie, lp, chunk_frames=chunk_frames, workers=workers, scheduler=scheduler,
        checkpoint=checkpoint, resume=resume, progress=progress,
        manifest_extra={k: v for k, v in params.items()
                        if k not in ("movie", "locate", "outlier_threshold")},
        columns=list(LINK_COLUMNS) if lean else None, collect=not stream)
    timing["locate"] = time.perf_counter() - t0
    params.update({"workers": chunk_info["workers"], "scheduler": scheduler,
                   "chunk_frames": chunk_frames})
    t0 = time.perf_counter()
    if stream:
        try:
            res = _link_chunk_files(chunk_info, lp, D, center, inner_radius, search_range,
                                    iterations, progress, outlier_threshold, checkpoint)
        except InputDataError as exc:
            _raise_if_noise(exc, lambda: _feature_sample(chunk_info["files"]), D, params)
            raise
        res.parameters.update(params)
        raise_if_not_grains(None, res.parameters, res.diagnostics)
        res.diagnostics["timing_s"] = timing | {"link": time.perf_counter() - t0}
        if auto is not None:
            res.diagnostics["refine_choice"] = auto.as_dict()
        if owned:
            movie.close()
        return res
    if link == "plain":
        sr = 0.8 * D if search_range is None else search_range
        tracks = link_plain(features, sr)
        diag = link_diagnostics(tracks, None, None, D) | {"search_range_px": sr}
        lr = None
    else:
        try:
            lr = link_flow(features, grain_diameter=D, center=center,
                           inner_radius=inner_radius, search_range=search_range,
                           iterations=iterations, progress=progress,
                           outlier_threshold=outlier_threshold)
        except InputDataError as exc:
            _raise_if_noise(exc, lambda: features, D, params)
            raise
        tracks, diag = lr.tracks, lr.diagnostics | {"history": lr.history,
                                                     "success": lr.success,
                                                     "message": lr.message}
    timing["link"] = time.perf_counter() - t0
    raise_if_not_grains(tracks, params, diag)
    # recorded as done only where it was done: with refine="auto" choosing fit there is no
    # occlusion order to decide, and the tracks must not say that they carry one
    params["order_along_tracks"] = bool(order_along_tracks and lp.refine == "occlusion")
    if order_along_tracks and lp.refine != "occlusion":
        log.warning("order_along_tracks (--order-along-tracks) not applied: refine %r chose "
                    "%r, which has no occlusion order to decide; pass refine='occlusion' "
                    "(--refine occlusion) to apply it", refine, lp.refine)
    if order_along_tracks and lp.refine == "occlusion":
        from .occlusion_tracks import refine_along_tracks

        t0 = time.perf_counter()
        along = refine_along_tracks(movie, tracks, lp, evidence="fixed", radii=False)
        tracks = along.tracks
        diag["order_along_tracks"] = along.diagnostics
        timing["order_along_tracks"] = time.perf_counter() - t0
    diag["locate"] = locate_diagnostics(features)
    diag["chunks"] = chunk_info
    diag["timing_s"] = timing
    if auto is not None:
        diag["refine_choice"] = auto.as_dict()
    cols = [c for c in FEATURE_COLUMNS if c in tracks.columns]
    tracks = tracks[cols + [c for c in tracks.columns if c not in cols]]
    tracks = tracks.sort_values(["frame", "particle"], ignore_index=True)
    if owned:
        movie.close()
    return TrackResult(tracks=tracks, locate=lp, link=lr, parameters=params, diagnostics=diag)


def _feature_sample(files, n_frames: int = 200) -> pd.DataFrame:
    """The features of the first chunk files, up to about ``n_frames`` frames."""
    parts, seen = [], 0
    for a, b, p, *_ in files:
        parts.append(pd.read_parquet(p, columns=["frame", "x", "y"]))
        seen += b - a
        if seen >= n_frames:
            break
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        columns=["frame", "x", "y"])


def _raise_if_noise(exc, sample, D, params) -> None:
    """When the flow link failed, say so if the features are not grains at all.

    A movie of noise has no detectable flow either, but the useful message is that it
    shows no grains (:func:`granshear.measure.quality.assess_tracks`): judged on plain
    links of a sample of the features (up to 200 frames).
    """
    from .quality import assess_tracks

    feats = sample()
    feats = feats[feats["frame"] < feats["frame"].min() + 200] if len(feats) else feats
    if len(feats) == 0 or feats["frame"].nunique() < 3:
        return
    # the flow link's own search range: half the median nearest-neighbour distance
    ds = []
    for _, g in feats.groupby("frame"):
        if len(g) > 1:
            xy = g[["x", "y"]].to_numpy(dtype=float)
            ds.append(cKDTree(xy).query(xy, k=2)[0][:, 1])
    if not ds:
        return
    tracks = link_plain(feats, 0.5 * float(np.median(np.concatenate(ds))))
    diag = link_diagnostics(tracks, None, None, D)
    assess_tracks(tracks, {"n_frames": int(feats["frame"].nunique()),
                           "diameter": params.get("diameter")}, diag)


def _link_chunk_files(chunk_info, lp, D, center, inner_radius, search_range, iterations,
                      progress, outlier_threshold, checkpoint) -> TrackResult:
    """The flow link of a ``lean`` run, chunk file by chunk file (see :func:`track_movie`)."""
    from pathlib import Path

    from .chunked import no_grains_error
    from .streamlink import ChunkFileSource, ChunkTrackSink, link_stream, steps_center

    folder = Path(checkpoint) / "link"
    source = ChunkFileSource(chunk_info["files"], cache=folder)
    if source.n_features == 0:
        raise no_grains_error(lp)
    sink = ChunkTrackSink(folder)
    sr = link_stream(source, grain_diameter=D, center=center, inner_radius=inner_radius,
                     search_range=search_range, iterations=iterations, progress=progress,
                     outlier_threshold=outlier_threshold, sink=sink, steps_folder=folder)
    diag = sr.diagnostics | {"history": sr.history, "success": sr.success,
                             "message": sr.message}
    diag["locate"] = _locate_diagnostics_stream(source)
    chunk_info["files"] = [(a, b, p, str(sink.path(a))) for a, b, p in chunk_info["files"]]
    diag["chunks"] = chunk_info
    lr = LinkResult(tracks=None, geometry=sr.geometry, profile=sr.profile, history=sr.history,
                    diagnostics=sr.diagnostics, success=sr.success, message=sr.message)
    return TrackResult(tracks=None, locate=lp, link=lr, parameters={}, diagnostics=diag,
                       center_from_steps=lambda: steps_center(sr, source, grain_diameter=D))


def _locate_diagnostics_stream(source) -> dict:
    """:func:`locate_diagnostics` of a feature source, window by window."""
    n_mid = n = 0
    for x, y in source.xy():
        frac = np.concatenate([np.mod(x, 1.0), np.mod(y, 1.0)])
        n_mid += int(np.count_nonzero((frac >= 0.25) & (frac < 0.75)))
        n += frac.size
    return {"n_frames_with_features": int(source.frames.size),
            "features_per_frame_median": float(np.median(source.counts)),
            "features_per_frame_min": int(source.counts.min()),
            "subpixel_mid_fraction": float(n_mid / n / 0.5) if n else float("nan")}


TABLE_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}


def table_format(path) -> str:
    """``"csv"`` or ``"parquet"`` from the file extension of ``path``."""
    from pathlib import Path

    suffix = Path(path).suffix.lower()
    if suffix not in TABLE_SUFFIXES:
        msg = (f"output {str(path)!r}: unknown table format {suffix!r}; use one of "
               f"{', '.join(TABLE_SUFFIXES)}")
        raise InvalidParameterError(msg)
    return TABLE_SUFFIXES[suffix]


def write_tracks(tracks: pd.DataFrame, path, *, force: bool = False):
    """Write a track table atomically as CSV or Parquet (chosen by extension)."""
    from ..io import atomic_output

    fmt = table_format(path)
    plain_names = all(isinstance(c, str) and not set(c) & set(',"\r\n') for c in tracks.columns)
    if fmt == "csv" and plain_names:
        # pyarrow's writer is ~10x faster than pandas' and writes the shortest
        # repr that reads back to the same float64; its header is always
        # quoted, so the header is written here
        import pyarrow as pa
        import pyarrow.csv as pacsv

        table = pa.Table.from_pandas(tracks, preserve_index=False)
        with atomic_output(path, force=force, mode="wb", name="tracks") as fh:
            fh.write((",".join(tracks.columns) + "\n").encode())
            pacsv.write_csv(table, fh, pacsv.WriteOptions(include_header=False))
    elif fmt == "csv":
        with atomic_output(path, force=force, mode="w", name="tracks") as fh:
            tracks.to_csv(fh, index=False)
    else:
        with atomic_output(path, force=force, mode=None, name="tracks") as tmp:
            tracks.to_parquet(tmp, index=False)
    return path


def write_tracks_chunked(tracks: pd.DataFrame, files, path, *, force: bool = False):
    """Write the tracks of a ``lean`` :func:`track_movie` run chunk by chunk.

    The table :func:`write_tracks` would write for the full tracks, built one
    chunk at a time: the chunk's rows of ``tracks`` (``frame``, ``particle``,
    ``_row``) pick their features from the chunk file, and each chunk is
    appended to the atomic ``.part`` file (Parquet row groups, CSV rows), so
    memory holds one chunk's columns, not the movie's.

    Parameters
    ----------
    tracks : DataFrame or None
        ``frame``, ``particle``, ``_row``, sorted by ``frame`` then ``particle``;
        None for a streamed run, whose ``files`` name each chunk's track file.
    files : list of (first, end, path) or (first, end, path, track path)
        The chunk files (``diagnostics["chunks"]["files"]``); a track file
        holds the chunk's ``particle`` and ``_row`` (int64, shape (2, n),
        sorted by frame then particle), and is absent for a chunk without
        features.
    path : path
        Output (.csv or .parquet).
    """
    import os

    import pyarrow as pa

    from ..io import atomic_output

    fmt = table_format(path)
    if tracks is not None:
        frame = tracks["frame"].to_numpy()
        rows = tracks["_row"].to_numpy()
        particle = tracks["particle"].to_numpy()

    def chunks():
        for a, b, f, *tf in files:
            if tracks is None:
                if not os.path.exists(tf[0]):
                    continue
                lab, sel = np.load(tf[0])
            else:
                i0, i1 = np.searchsorted(frame, [a, b])
                lab, sel = particle[i0:i1], rows[i0:i1]
            if not sel.size:
                continue
            full = pd.read_parquet(f).iloc[sel].reset_index(drop=True)
            full["particle"] = lab
            cols = [c for c in FEATURE_COLUMNS if c in full.columns]
            yield pa.Table.from_pandas(full[cols + [c for c in full.columns if c not in cols]],
                                       preserve_index=False)

    if fmt == "csv":
        import pyarrow.csv as pacsv

        with atomic_output(path, force=force, mode="wb", name="tracks") as fh:
            header = False
            for table in chunks():
                if not header:
                    fh.write((",".join(table.column_names) + "\n").encode())
                    header = True
                pacsv.write_csv(table, fh, pacsv.WriteOptions(include_header=False))
    else:
        import pyarrow.parquet as pq

        with atomic_output(path, force=force, mode=None, name="tracks") as tmp:
            writer = None
            try:
                for table in chunks():
                    if writer is None:
                        writer = pq.ParquetWriter(tmp, table.schema)
                    writer.write_table(table)
            finally:
                if writer is not None:
                    writer.close()
    return path


def read_tracks(path) -> pd.DataFrame:
    """Read a track table written by :func:`write_tracks`."""
    fmt = table_format(path)
    try:
        return pd.read_csv(path) if fmt == "csv" else pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        msg = f"cannot read track table {str(path)!r}: {exc}"
        raise InputDataError(msg) from exc
