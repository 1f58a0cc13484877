"""Sanity checks of a tracking run: is the movie grains at all, and is the geometry right.

Measured on the demo's synthetic movie (D = 12 px) and on a movie of pure
Gaussian noise with the same mean and spread, 20 frames each:

=====================  ==========  ===========
                       grains      pure noise
=====================  ==========  ===========
features linked        97 %        31 %
mean track length      13.3 fr     1.4 fr
median eccentricity    0.05        0.48
=====================  ==========  ===========

Grains persist from frame to frame; noise maxima do not.  With a wrong
``--center`` (256, 256 instead of 160, -24) 93 % are still linked but the
tracks break (973 instead of 644, 8.8 instead of 13.3 frames long), while the
centre the linked steps turn about is still the right one (162.6, -23.1): a
given centre is compared with that one.

Public API
----------
check_diameter
    Refuse a grain image diameter that cannot fit in the frame (before any work).
assess_tracks
    Raise on a movie without grain-like features; warnings for a geometry the
    tracks contradict.
raise_if_not_grains
    The first of the two alone (what :func:`granshear.measure.tracking.track_movie`
    checks on every linked result).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError

__all__ = ["check_diameter", "assess_tracks", "raise_if_not_grains", "MIN_FRACTION_LINKED",
           "MIN_MEAN_TRACK_LENGTH"]

#: below both, the features are not grains (noise: 31 %, 1.4 frames; grains 97 %, 13 frames)
MIN_FRACTION_LINKED = 0.5
MIN_MEAN_TRACK_LENGTH = 3.0
#: a given centre farther than this many spacings from the tracks' own is reported
CENTER_TOLERANCE_SPACINGS = 3.0


def check_diameter(diameter, frame_shape, *, name: str = "--diameter") -> float:
    """``diameter`` (px) as a float; it must be finite, >= 1 px and smaller than the frame."""
    try:
        d = float(diameter)
    except (TypeError, ValueError):
        msg = f"{name} must be a number of pixels, got {diameter!r}"
        raise InvalidParameterError(msg) from None
    if not math.isfinite(d) or d < 1:
        msg = f"{name} must be a finite grain image diameter >= 1 px, got {diameter!r}"
        raise InvalidParameterError(msg)
    smallest = min(int(s) for s in frame_shape)
    if d >= smallest / 2:
        msg = (f"{name} {d:g} px is not smaller than half the frame ({frame_shape[1]} x "
               f"{frame_shape[0]} px): no grain fits; give the diameter of one grain's "
               "image in px")
        raise InvalidParameterError(msg)
    return d


def raise_if_not_grains(tracks: pd.DataFrame | None, parameters: dict,
                        diagnostics: dict) -> tuple[int, float] | None:
    """Raise :class:`~granshear.errors.InputDataError` if the linked features are not
    grains (fewer than ``MIN_FRACTION_LINKED`` linked to the next frame *and* tracks
    shorter than ``MIN_MEAN_TRACK_LENGTH`` frames on average); arguments as
    :func:`assess_tracks`.  Returns the number of tracks and their mean length
    (frames), or None when there is too little to judge (no feature, fewer than 3
    frames).  The flow linker can succeed on a movie of noise (it finds a "flow" in
    31 % of chance links), so this is checked on every linked result, not only when
    the link fails."""
    n_frames = int(parameters.get("n_frames") or 0)
    n_rows = int(diagnostics.get("n_features", 0)) if tracks is None else len(tracks)
    if n_rows == 0 or n_frames < 3:
        return None
    linked = diagnostics.get("fraction_linked")
    n_tracks = (int(diagnostics["n_tracks"]) if tracks is None
                else int(tracks["particle"].nunique()))
    length = n_rows / max(n_tracks, 1)
    if linked is not None and linked < MIN_FRACTION_LINKED and length < MIN_MEAN_TRACK_LENGTH:
        msg = (f"no grain-like features in the movie: only {linked:.0%} of the "
               f"{n_rows} features link to the next frame and tracks last {length:.2g} "
               f"frames on average (grains persist: > {MIN_FRACTION_LINKED:.0%}, > "
               f"{MIN_MEAN_TRACK_LENGTH:g} frames); check --diameter "
               f"({parameters.get('diameter')} "
               "px) and that the movie shows the grains")
        raise InputDataError(msg)
    return n_tracks, length


def assess_tracks(tracks: pd.DataFrame | None, parameters: dict, diagnostics: dict, *,
                  center_from_steps=None) -> list[str]:
    """Check a tracking result; raise if it holds no grains, return warnings otherwise.

    Parameters
    ----------
    tracks : DataFrame or None
        trackpy schema (``frame``, ``particle``, ``x``, ``y``; px); None for a
        streamed run, judged by its ``diagnostics`` (``n_features``, ``n_tracks``)
        and ``center_from_steps``.
    parameters, diagnostics : dict
        Of :class:`granshear.measure.tracking.TrackResult` (``n_frames``,
        ``center``, ``inner_radius``; ``fraction_linked``, ``spacing_px``).
    center_from_steps : callable, optional
        ``() -> (cx, cy) or None``: the centre the linked steps turn about
        (``TrackResult.center_from_steps`` of :func:`granshear.measure.tracking.track_movie`).

    Raises
    ------
    InputDataError
        When fewer than ``MIN_FRACTION_LINKED`` of the features are linked to the
        next frame and tracks last fewer than ``MIN_MEAN_TRACK_LENGTH`` frames on
        average: maxima of noise, not grains.
    """
    warnings: list[str] = []
    judged = raise_if_not_grains(tracks, parameters, diagnostics)
    if judged is None:
        return warnings
    n_tracks, length = judged
    center = parameters.get("center")
    spacing = diagnostics.get("spacing_px")
    if center is not None and spacing:
        from .flowfield import _steps, estimate_geometry

        try:
            if tracks is None:
                own = center_from_steps() if center_from_steps is not None else None
            else:
                geom, _ = estimate_geometry(tracks, grain_diameter=float(
                    parameters.get("grain_diameter") or spacing), spacing=spacing,
                    steps=_steps(tracks))
                own = geom.as_dict().get("center")
        except (InputDataError, InvalidParameterError, ValueError, np.linalg.LinAlgError):
            return warnings
        if own is not None:
            off = math.hypot(own[0] - center[0], own[1] - center[1])
            if off > CENTER_TOLERANCE_SPACINGS * spacing:
                warnings.append(
                    f"--center ({center[0]:g}, {center[1]:g}) px is {off:.0f} px "
                    f"({off / spacing:.1f} grain spacings) from the centre the linked steps "
                    f"turn about ({own[0]:.1f}, {own[1]:.1f}) px: the flow prediction is off "
                    f"and linking degrades ({n_tracks} tracks of "
                    f"{length:.3g} frames on average); check --center or omit it to have it "
                    "estimated")
    return warnings
