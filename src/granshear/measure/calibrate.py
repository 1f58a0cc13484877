r"""Calibrate the offset of the located spots from the grains' centres under a fixed light.

Under a light from one side every grain's brightness centre, and hence every
located position, sits off the grain's centre by about the same image vector
``s`` (the highlight; docs/validation.md Sec. 10 (h)), and the profiles are
binned at those positions.  The movie itself cannot tell ``s`` (a common shift
of all spots leaves a dense layer's image nearly unchanged), but two stills can:

*The symmetry.*  Film a packing that does not move twice, under the light and
under the same light turned by 180 degrees about the camera's axis (same
elevation, the lamp on the opposite side).  For a sphere seen along the camera's
axis the second image is the first turned by 180 degrees about the sphere's
centre, so its spot's offset is ``-s``.  The same grain is located at
``x_a = x + s + b`` and ``x_b = x - s + b`` (``b``: whatever part of the locating
error does not depend on the light, such as a neighbour's pull, which cancels),
and

.. math::

    s = \tfrac12 \langle x_a - x_b \rangle ,

the mean over the grains matched between the two stills.  ``offset_px = -s`` is
what ``granshear profiles --calibration`` adds to every position of a movie filmed
under the first light.  It rests on the geometry of a sphere under a parallel
light and a camera looking along its axis, not on any renderer; it needs the
packing and the camera not to move between the two stills (a rigid shift ``e`` of
the packing would enter as ``e/2``), a lamp far enough for its direction to be
the same across the field (the per-tile offsets of the result show whether it
is), and the stills located exactly as the movie is (same ``--diameter`` and
``--refine``).  Light-independent errors (``b``, its mean over a dense layer
small but not zero) are not removed.

Public API
----------
LightOffset
    The calibration: offset, its error, matched pairs, per-tile offsets.
light_offset_from_features
    The offset from the features located in the two stills.
measure_light_offset
    Locate the two stills (as ``granshear track`` does) and calibrate.
refine_of_tracks
    The refinement a movie was tracked with, from its tracks' sidecar.
write_light_offset, read_light_offset
    The calibration's JSON file (written by ``granshear calibrate light-offset``,
    read by ``granshear profiles --calibration``).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..errors import InputDataError, InvalidParameterError
from ..io import read_json

__all__ = [
    "KIND",
    "LightOffset",
    "check_refine_source",
    "light_offset_from_features",
    "measure_light_offset",
    "read_light_offset",
    "refine_of_tracks",
    "write_light_offset",
]

#: the most bootstrap replicates over grains (their index array is n_boot x n_grains)
MAX_BOOT = 100_000

#: the ``kind`` of the calibration file
KIND = "granshear light-offset calibration"
#: a feature of the second still is the same grain when it lies within this many grain
#: diameters of the first's, after removing the median shift between the stills
MATCH_RADIUS = 0.25
#: first pass of the match: nearest neighbour within this many diameters (the shift is 2 s,
#: about 0.2-0.3 d, well inside half a spacing)
FIRST_PASS = 0.5


@dataclass
class LightOffset:
    """A light-offset calibration (lengths in px unless ``_d``).

    Attributes
    ----------
    offset_px : (float, float)
        ``-s``: add it to every position located under the first still's light.
    offset_err_px : (float, float)
        Bootstrap standard error over grains.
    grain_diameter_px : float
    n_pairs, n_grains, n_frames : int
        Matched features, distinct grains (of the first still's first frame), frame pairs.
    matched_fraction : float
        Matched pairs over the first still's features.
    scatter_px : (float, float)
        RMS of ``(x_a - x_b)/2`` about its mean: the per-grain spread of the offset.
    median_px : (float, float)
        ``-median (x_a - x_b)/2``, beside the mean as a check on outliers.
    tiles : list of dict
        The offset in a 3 x 3 grid of image tiles (``x0, x1, y0, y1, n, offset_px,
        offset_err_px``): whether the light is the same across the field.
    parameters : dict
        The stills, locate parameters and match radius.
    """

    offset_px: tuple[float, float]
    offset_err_px: tuple[float, float]
    grain_diameter_px: float
    n_pairs: int
    n_grains: int
    n_frames: int
    matched_fraction: float
    scatter_px: tuple[float, float]
    median_px: tuple[float, float]
    tiles: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)

    @property
    def offset_d(self) -> tuple[float, float]:
        """The offset in grain diameters."""
        return tuple(v / self.grain_diameter_px for v in self.offset_px)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {"kind": KIND, **d, "offset_d": list(self.offset_d),
                "applies_to": "positions located under the light of the first still "
                              "(the movie's light): add offset_px to every x, y",
                "method": "half the mean difference of the same grains' located positions "
                          "in two stills of a still packing, under the light and under the "
                          "light turned by 180 degrees about the camera's axis"}


def _frame_pairs(fa: pd.DataFrame, fb: pd.DataFrame):
    """Frame pairs of two stills: frame i of the first with frame i mod n_b of the second."""
    ka, kb = np.unique(fa["frame"]), np.unique(fb["frame"])
    n = max(ka.size, kb.size)
    return [(ka[i % ka.size], kb[i % kb.size]) for i in range(n)]


#: refuse when fewer of the first still's features than this are matched
MIN_MATCHED = 0.5


def _check_pairs(half, n_a, D, match_radius):
    """Refuse pairs that are not the same grains under two lights.

    A grain and its own image under the turned light differ by ``2 s`` plus the
    locating noise, so ``(x_a - x_b)/2`` scatters by a few hundredths of ``d``.  Unrelated
    grains that fall within the match radius ``r`` of each other (two different packings,
    a packing that moved, a movie of a flow) give ``(x_a - x_b)/2`` spread uniformly over
    a disc of radius ``r/2``: a scatter of ``r/4`` per coordinate.  More than half of that
    (``r/8``), or fewer than half the grains matched, and the mean is not the light's.
    """
    frac = len(half) / max(n_a, 1)
    scatter = half.std(axis=0, ddof=1) / D if len(half) > 1 else np.zeros(2)
    limit = match_radius / 8
    if frac < MIN_MATCHED or scatter.max() > limit:
        msg = (f"the two stills are not the same packing under two lights: {frac:.0%} of the "
               "first still's "
               f"grains matched (>= {MIN_MATCHED:.0%} needed), their offsets scatter by "
               f"({scatter[0]:.3f}, {scatter[1]:.3f}) d (<= {limit:.3f} d needed); film both "
               "stills of one packing that does not move, without touching the cell")
        raise InputDataError(msg)


def light_offset_from_features(fa: pd.DataFrame, fb: pd.DataFrame, *,
                               grain_diameter: float, image_shape=None, n_boot: int = 200,
                               rng=0, match_radius: float = MATCH_RADIUS) -> LightOffset:
    """The light's offset from the features of two stills of the same packing.

    Parameters
    ----------
    fa, fb : DataFrame
        Features (``frame``, ``x``, ``y``, px) located in the still under the
        movie's light and in the still under that light turned by 180 degrees.
        Every frame of a still shows the same packing.
    grain_diameter : float
        Grain diameter, px.
    image_shape : (ny, nx), optional
        For the tiles (default: the features' extent).
    n_boot : int
        Bootstrap replicates over grains for the error.
    rng : int or Generator
    match_radius : float
        Second-pass match radius, grain diameters.

    Returns
    -------
    LightOffset

    Raises
    ------
    InputDataError
        Empty stills, fewer than 10 grains matched, fewer than half matched, or
        matched pairs whose offsets scatter like unrelated grains' (not the same
        packing, or the packing moved between the stills or within them).
    """
    D = float(grain_diameter)
    if not (math.isfinite(D) and D > 0):
        msg = f"grain_diameter must be a positive number of px, got {grain_diameter!r}"
        raise InvalidParameterError(msg)
    if not (0 < match_radius <= FIRST_PASS):
        msg = f"match_radius must be in (0, {FIRST_PASS}] grain diameters, got {match_radius!r}"
        raise InvalidParameterError(msg)
    if not 2 <= int(n_boot) <= MAX_BOOT:
        msg = (f"n_boot (--n-boot) must be 2 to {MAX_BOOT} bootstrap replicates (more do not "
               f"change a standard error), got {n_boot!r}")
        raise InvalidParameterError(msg)
    for f, name in ((fa, "first still"), (fb, "turned still")):
        if len(f) == 0:
            msg = (f"the {name} has no located grains; check --diameter and that it is a "
                   "movie of the packing")
            raise InputDataError(msg)
    rng = np.random.default_rng(rng)
    # the first still's first frame defines the grains (a still: the same in every frame)
    f0 = fa[fa["frame"] == fa["frame"].min()][["x", "y"]].to_numpy(float)
    grains = cKDTree(f0)
    pa_all, pb_all, gid_all = [], [], []
    n_a = 0
    for ia, ib in _frame_pairs(fa, fb):
        a = fa.loc[fa["frame"] == ia, ["x", "y"]].to_numpy(float)
        b = fb.loc[fb["frame"] == ib, ["x", "y"]].to_numpy(float)
        n_a += len(a)
        tb = cKDTree(b)
        d1, j1 = tb.query(a, distance_upper_bound=FIRST_PASS * D)
        ok = np.isfinite(d1)
        if ok.sum() < 10:
            continue
        shift = np.median(b[j1[ok]] - a[ok], axis=0)
        d2, j2 = tb.query(a + shift, distance_upper_bound=match_radius * D)
        ok = np.isfinite(d2)
        # one-to-one: a feature of b claimed twice is dropped
        jj = j2[ok]
        uniq, cnt = np.unique(jj, return_counts=True)
        keep = np.isin(jj, uniq[cnt == 1])
        ia_ok = np.flatnonzero(ok)[keep]
        dg, g = grains.query(a[ia_ok], distance_upper_bound=match_radius * D)
        g = np.where(np.isfinite(dg), g, -1)
        pa_all.append(a[ia_ok])
        pb_all.append(b[jj[keep]])
        gid_all.append(g)
    if not pa_all or sum(len(p) for p in pa_all) < 10:
        msg = ("fewer than 10 grains matched between the two stills: they are not the same "
               "packing, or it (or the camera) moved between them; film the turned light "
               "without touching the cell")
        raise InputDataError(msg)
    pa, pb, gid = np.concatenate(pa_all), np.concatenate(pb_all), np.concatenate(gid_all)
    half = 0.5 * (pa - pb)   # = s for every matched grain
    _check_pairs(half, n_a, D, match_radius)
    # grains not in the first frame's list get their own label for the bootstrap
    lone = gid < 0
    gid = gid.copy()
    gid[lone] = len(f0) + np.arange(int(lone.sum()))
    labels, inv = np.unique(gid, return_inverse=True)
    sums = np.zeros((labels.size, 2))
    np.add.at(sums, inv, half)
    cnt = np.bincount(inv, minlength=labels.size).astype(float)
    idx = rng.integers(0, labels.size, size=(int(n_boot), labels.size))
    boot = sums[idx].sum(axis=1) / cnt[idx].sum(axis=1)[:, None]
    s = half.mean(axis=0)
    err = boot.std(axis=0, ddof=1)
    if image_shape is None:
        x0, x1 = float(pa[:, 0].min()), float(pa[:, 0].max()) + 1e-9
        y0, y1 = float(pa[:, 1].min()), float(pa[:, 1].max()) + 1e-9
    else:
        y0, x0, y1, x1 = 0.0, 0.0, float(image_shape[0]), float(image_shape[1])
    tiles = []
    ex, ey = np.linspace(x0, x1, 4), np.linspace(y0, y1, 4)
    for i in range(3):
        for j in range(3):
            m = ((pa[:, 0] >= ex[j]) & (pa[:, 0] < ex[j + 1]) & (pa[:, 1] >= ey[i])
                 & (pa[:, 1] < ey[i + 1]))
            n = int(m.sum())
            row = {"x0": float(ex[j]), "x1": float(ex[j + 1]), "y0": float(ey[i]),
                   "y1": float(ey[i + 1]), "n": n, "offset_px": None, "offset_err_px": None}
            if n >= 5:
                row["offset_px"] = [float(-v) for v in half[m].mean(axis=0)]
                row["offset_err_px"] = [float(v) for v in
                                        half[m].std(axis=0, ddof=1) / math.sqrt(n)]
            tiles.append(row)
    return LightOffset(
        offset_px=(float(-s[0]), float(-s[1])), offset_err_px=(float(err[0]), float(err[1])),
        grain_diameter_px=D, n_pairs=len(half), n_grains=int(labels.size),
        n_frames=len(pa_all), matched_fraction=float(len(half) / max(n_a, 1)),
        scatter_px=tuple(float(v) for v in half.std(axis=0, ddof=1)),
        median_px=tuple(float(-v) for v in np.median(half, axis=0)), tiles=tiles,
        parameters={"match_radius_d": float(match_radius), "n_boot": int(n_boot)})


#: the refinements a still can be located with (``"auto"`` resolves to one of them)
LOCATE_REFINES = ("fit", "occlusion", "subtract", "none")


def refine_of_tracks(tracks) -> tuple[str, float | None]:
    """The refinement a movie was located with and its ``--diameter``, from the sidecar of
    its track table (``granshear track``'s ``parameters.refine_used``, ``.diameter``).

    Raises
    ------
    InputDataError
        No such file, no sidecar (or not JSON), or one that records no refinement (not
        written by ``granshear track``).
    """
    from ..io import read_sidecar

    if not Path(tracks).is_file():
        msg = (f"tracks {str(tracks)!r} not found; give the track table 'granshear track' "
               "wrote for the movie (its sidecar records the refinement)")
        raise InputDataError(msg)
    side = read_sidecar(tracks, required=True, what="the tracks' sidecar")
    par = side.get("parameters")
    used = par.get("refine_used") if isinstance(par, dict) else None
    if used not in LOCATE_REFINES:
        msg = (f"the sidecar of {str(tracks)!r} records no refinement (parameters.refine_used "
               f"is {used!r}, expected one of {LOCATE_REFINES}); give the tracks "
               "'granshear track' wrote, or --refine fit / occlusion as the movie was located")
        raise InputDataError(msg)
    D = par.get("diameter")
    D = float(D) if isinstance(D, (int, float)) and not isinstance(D, bool) else None
    return used, D


def measure_light_offset(still, still_turned, diameter: float, *,
                         grain_diameter: float | None = None, refine: str = "fit",
                         minmass=None, separation=None, noise_size=None,
                         smoothing_size=None, n_boot: int = 200, rng=0,
                         progress: bool = False, movie=None, tracks=None) -> LightOffset:
    """Locate two stills as ``granshear track`` does and calibrate the light's offset.

    Parameters
    ----------
    still, still_turned : path, Movie or array
        Movies (one or more frames) of a packing that does not move, under the
        movie's light and under that light turned by 180 degrees about the
        camera's axis.
    diameter : float
        Grain image diameter, px (``granshear track --diameter``).
    grain_diameter : float, optional
        Grain diameter for the match radius, px (default ``diameter``).
    refine, minmass, separation, noise_size, smoothing_size
        As for :func:`granshear.measure.tracking.track_movie`; use the movie's.
        ``refine="auto"`` (``track_movie``'s default) locates the stills with the
        refinement the movie was, or would be, tracked with: the one its track table's
        sidecar records (``tracks``, :func:`refine_of_tracks`; its ``diameter`` must be
        ``diameter``), else the one :func:`~granshear.measure.tracking.choose_refine_for_movie`
        chooses on ``movie`` (a still packing has no steps to choose from).
    n_boot, rng
        Bootstrap over grains.
    progress : bool
    movie, tracks : path, optional
        ``refine="auto"``: exactly one of them (the movie this calibration is for, or
        its track table).

    Returns
    -------
    LightOffset
        With the locate parameters of both stills in ``parameters``, and the
        refinement asked for (``refine``) and used (``refine_used``; with ``auto``,
        ``refine_from`` and, from a movie, ``refine_choice``).
    """
    refine_info = check_refine_source(refine, movie=movie, tracks=tracks)
    from .locate import default_locate_parameters, locate_frames, sample_frames
    from .quality import check_diameter
    from .reading import Movie, open_movie

    if tracks is not None:
        used, D_tracks = refine_of_tracks(tracks)
        if D_tracks is not None and not math.isclose(D_tracks, float(diameter), rel_tol=1e-9):
            msg = (f"diameter (--diameter) is {float(diameter):g} px but {str(tracks)!r} was "
                   f"tracked with {D_tracks:g} px; locate the stills as the movie was")
            raise InvalidParameterError(msg)
        refine_info.update(refine_used=used, refine_from=str(tracks))
    elif movie is not None:
        from .tracking import choose_refine_for_movie

        auto = choose_refine_for_movie(movie, diameter, grain_diameter=grain_diameter,
                                       minmass=minmass, separation=separation,
                                       noise_size=noise_size, smoothing_size=smoothing_size)
        refine_info.update(refine_used=auto.choice, refine_from=str(movie),
                           refine_choice=auto.as_dict())
    refine = refine_info["refine_used"]
    movies, owned = [], []
    feats, params, shapes = [], [], []
    try:
        for src in (still, still_turned):
            owned.append(not isinstance(src, Movie))
            movies.append(open_movie(src))
        shapes = [list(m.frame_shape) for m in movies]
        if shapes[0] != shapes[1]:
            msg = (f"the two stills have different frame sizes {shapes[0]} and {shapes[1]}; "
                   "film both with the same camera settings")
            raise InputDataError(msg)
        check_diameter(diameter, shapes[0], name="diameter")  # as granshear track does
        if grain_diameter is not None:  # 1e300 matched every grain with every other
            check_diameter(grain_diameter, shapes[0], name="grain_diameter (--grain-diameter)")
        if np.array_equal(movies[0][0], movies[1][0]):
            # two exposures always differ by the camera's noise: this is one image twice,
            # whose offset would be exactly zero whatever the light
            msg = ("the two stills' first frames are the same image (the same file twice?); "
                   "TURNED must be filmed with the lamp turned by 180 degrees")
            raise InputDataError(msg)
        for m in movies:
            lp = default_locate_parameters(sample_frames(m), diameter,
                                           separation=separation, minmass=minmass,
                                           noise_size=noise_size,
                                           smoothing_size=smoothing_size, refine=refine)
            feats.append(locate_frames(m, lp, progress=progress))
            params.append(asdict(lp))
    finally:
        for m, own in zip(movies, owned):
            if own:
                m.close()
    D = float(grain_diameter) if grain_diameter is not None else float(diameter)
    res = light_offset_from_features(feats[0], feats[1], grain_diameter=D,
                                     image_shape=shapes[0], n_boot=n_boot, rng=rng)
    res.parameters.update({
        "stills": [str(getattr(s, "path", None) or s) if not isinstance(s, np.ndarray)
                   else "<array>" for s in (still, still_turned)],
        "diameter_px": float(diameter), **refine_info, "frame_shape": shapes[0],
        "locate": params})
    return res


def check_refine_source(refine: str, *, movie=None, tracks=None) -> dict:
    """Check ``refine`` and where ``"auto"`` takes the movie's refinement from (before any
    locating); returns ``{"refine": ..., "refine_used": ...}`` (``refine_used`` None for
    ``"auto"``, to be read from ``tracks`` or chosen on ``movie``)."""
    if refine not in (*LOCATE_REFINES, "auto"):
        msg = f"refine (--refine) must be one of {(*LOCATE_REFINES, 'auto')}, got {refine!r}"
        raise InvalidParameterError(msg)
    given = [n for n, v in (("tracks (--tracks)", tracks), ("movie (--movie)", movie))
             if v is not None]
    if refine == "auto" and len(given) != 1:
        msg = ("refine='auto' (--refine auto) takes the refinement of the movie the stills "
               "calibrate: give its track table (tracks, --tracks) or the movie itself "
               "(movie, --movie), one of them" + (", not both" if given else "")
               + "; or name the refinement (--refine fit / occlusion)")
        raise InvalidParameterError(msg)
    if refine != "auto" and given:
        msg = (f"{given[0]} is read only by refine='auto' (--refine auto); drop it, or "
               f"ask for auto instead of {refine!r}")
        raise InvalidParameterError(msg)
    return {"refine": refine, "refine_used": None if refine == "auto" else refine}


def write_light_offset(result: LightOffset, path, *, force: bool = False) -> Path:
    """Write the calibration as JSON (atomically)."""
    from ..io import atomic_output, check_output

    p = check_output(path, force=force, name="calibration")
    with atomic_output(p, force=force, name="calibration") as fh:
        json.dump(result.to_dict(), fh, indent=1, default=float)
        fh.write("\n")
    return p


def read_light_offset(path) -> dict:
    """Read a calibration file; returns its dict (``offset_px`` two finite numbers,
    ``grain_diameter_px`` positive)."""
    p = Path(path)
    d = read_json(p, what="light-offset calibration",
                  fix="write it with 'granshear calibrate light-offset'")

    def pair(v):  # two finite numbers, not JSON's true/false (which Python calls 1 and 0)
        return (isinstance(v, list) and len(v) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
            for x in v))

    if not isinstance(d, dict) or d.get("kind") != KIND or not pair(d.get("offset_px")):
        msg = (f"calibration {str(p)!r} is not a light-offset calibration with a finite "
               "offset_px; write it with 'granshear calibrate light-offset'")
        raise InputDataError(msg)
    D = d.get("grain_diameter_px")
    if (not isinstance(D, (int, float)) or isinstance(D, bool) or not math.isfinite(D)
            or D <= 0):
        msg = (f"calibration {str(p)!r} has no positive grain_diameter_px (got {D!r}), so "
               "its scale cannot be checked against the movie's; write it again with "
               "'granshear calibrate light-offset'")
        raise InputDataError(msg)
    err = d.get("offset_err_px")
    # recorded by profiles and fit as the offset's error: "zz" went into both sidecars
    if err is not None and not (pair(err) and min(err) >= 0):
        msg = (f"calibration {str(p)!r}: offset_err_px must be two finite errors >= 0 in px "
               f"(or absent), got {err!r}; write it again with 'granshear calibrate "
               "light-offset'")
        raise InputDataError(msg)
    return d
