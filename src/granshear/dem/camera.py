"""The measurement pipeline against the truth of a rendered DEM movie.

A movie from :func:`granshear.dem.render.render_run` comes with the true
positions and velocities of the grains it shows.  :func:`compare_camera` runs

1. ``track`` (locate, refine, link) then ``profiles`` on the movie;
2. the same ``profiles`` code on the true positions of the same frames (what a
   perfect locator and linker would give: the camera's own estimator, chord
   steps over one frame, without localization error);
3. per-particle profiles of the same grains from their instantaneous velocities
   (mean and RMS per bin, about the bin's linear profile);

at one or several frame intervals (strides of the movie's frames), and reports per
bin the relative differences with the tolerances of issue 10 (mean velocity 2 %,
fluctuations 5 %, in bins with at least ``min_steps`` steps whose fluctuation the
true positions resolve).  Nothing in it depends on how the movie was drawn: it needs
a movie, its truth table and the camera geometry.

Public API
----------
compare_camera
    Movie + truth + geometry -> per-bin comparison tables and a summary.
paired_velocity_error
    The standard error of camera / truth - 1 of the mean velocity, paired over frames.
particle_profiles
    Per-particle (instantaneous-velocity) profiles from a truth table.
read_camera_geometry
    The camera geometry of a rendered movie's sidecar.
polar_geometry
    Centre and inner radius for the profile code (a planar cell in the polar
    code's limit of infinite radius).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..io import find_sidecar, sidecar_path
from ..measure.profiles import MAX_EP

__all__ = ["DECIDE_K", "GAP_BIN_TOLERANCE", "TOLERANCES", "compare_camera", "gap_bins",
           "paired_velocity_error", "particle_profiles", "polar_geometry",
           "read_camera_geometry"]

#: issue 10's tolerances: relative difference of the mean velocity and of the fluctuations
TOLERANCES = {"v": 0.02, "dv_par": 0.05, "dv_perp": 0.05}

#: standard errors a checked bin's deviation must clear the tolerance by to decide it
#: (:func:`compare_camera`'s ``verdict``): within it by more than this many, or beyond it
DECIDE_K = 2.0

#: a gap within this fraction of a bin short of a whole number of bins counts as that
#: number (:func:`gap_bins`)
GAP_BIN_TOLERANCE = 0.01


def gap_bins(gap_d: float, bin_width: float = 1.0) -> int:
    """The number of whole radial bins between the walls' grain-centre lines.

    A rendered movie records the gap as the distance between the walls' grain-centre
    lines averaged over the run's wall grains (``gap_d`` of the sidecar): 7.99924 d for
    a run made with ``--gap 8`` (the rings of wall grains lie 5e-3 d off their nominal
    radii).  ``floor`` made that 7 bins and dropped the outer wall's bin 7-8 d.  A gap
    short of a whole number of bins by less than ``GAP_BIN_TOLERANCE`` (1 %) of a bin
    counts as that number: the last bin then reaches at most 0.01 bin beyond the outer
    wall's line, a sliver no flowing grain's centre enters (a flowing grain touching
    the wall sits about 1 d inside its line), while a gap that is really a bin short
    (7.9 d) still ends at 7.

    Parameters
    ----------
    gap_d : float
        Gap between the walls' lines, d.
    bin_width : float
        Radial bin width, d.

    Returns
    -------
    int

    Raises
    ------
    InvalidParameterError
        ``gap_d`` or ``bin_width`` not finite and positive.
    """
    for name, x in (("gap_d", gap_d), ("bin_width", bin_width)):
        if not (math.isfinite(float(x)) and float(x) > 0):
            msg = (f"{name} must be a finite positive length in d (the sidecar's gap_d, "
                   f"the radial bin width), got {x!r}")
            raise InvalidParameterError(msg)
    return math.floor(float(gap_d) / float(bin_width) + GAP_BIN_TOLERANCE)


def read_camera_geometry(movie) -> dict:
    """``camera_geometry`` of the sidecar ``<movie>.meta.json`` (centre, inner radius, px per
    d, interval)."""
    p = sidecar_path(movie)
    try:
        p = find_sidecar(movie) or p
        side = json.loads(Path(p).read_text())
        return side["diagnostics"]["camera_geometry"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        msg = (f"cannot read the camera geometry of {str(movie)!r} from {str(p)!r} ({exc}); "
               "render the movie with 'granshear dem render'")
        raise InputDataError(msg) from None


def polar_geometry(geometry: dict) -> tuple[tuple[float, float], float]:
    """``(center_px, inner_radius_px)`` for the (polar) profile code.

    Annular movies: the cell's own.  Planar movies: the sidecar's
    ``polar_equivalent``, a centre 1e7 px beyond the moving wall, so that the
    polar code measures the planar flow in its limit of infinite radius
    (azimuthal = along the flow to a relative 1e-5, radial = across it; the
    curvature moves no position by more than 1e-3 px over a 200-px frame).
    """
    kind = geometry.get("geometry", "annular")
    if kind == "annular":
        return (tuple(float(c) for c in geometry["center_px"]),
                float(geometry["inner_radius_px"]))
    pe = geometry.get("polar_equivalent")
    if not pe:
        msg = (f"the camera geometry of a {kind!r} movie has no polar_equivalent (centre and "
               "inner radius for the polar profile code); render it again with "
               "'granshear dem render'")
        raise InputDataError(msg)
    return tuple(float(c) for c in pe["center_px"]), float(pe["inner_radius_px"])


def particle_profiles(truth: pd.DataFrame, *, center, inner_radius: float,
                      grain_diameter: float, bin_width: float = 1.0, y_max=None,
                      fps: float = 1.0) -> pd.DataFrame:
    """Mean and RMS instantaneous velocity per radial bin (per-particle profiles).

    ``truth`` has ``x, y`` (px) and ``vx, vy`` (px/frame) per grain and frame.
    ``v`` is the mean azimuthal velocity (the inner wall's sense positive);
    ``dv_par``, ``dv_perp`` the RMS of the azimuthal and radial velocities about
    the bin's least-squares line in ``y`` (as the profile code removes shear
    broadening), all in d/frame times ``fps``.
    """
    cx, cy = center
    D = float(grain_diameter)
    x = truth["x"].to_numpy() - cx
    y = truth["y"].to_numpy() - cy
    r = np.hypot(x, y)
    et = np.stack([-y / r, x / r])
    vt = (truth["vx"].to_numpy() * et[0] + truth["vy"].to_numpy() * et[1]) / D * fps
    vr = (truth["vx"].to_numpy() * x / r + truth["vy"].to_numpy() * y / r) / D * fps
    yd = (r - inner_radius) / D
    sign = 1.0 if np.nanmean(vt[yd < 1.5]) >= 0 else -1.0
    vt = sign * vt
    top = float(np.nanmax(yd)) if y_max is None else float(y_max)
    edges = np.arange(0.0, top + 1e-9, bin_width)
    b = np.digitize(yd, edges) - 1
    rows = []
    for i in range(len(edges) - 1):
        m = b == i
        n = int(m.sum())
        if n < 3:
            continue
        yy = yd[m]
        row = {"y": 0.5 * (edges[i] + edges[i + 1]), "n": n, "v": float(vt[m].mean())}
        for name, v in (("dv_par", vt[m]), ("dv_perp", vr[m])):
            A = np.stack([np.ones(n), yy - yy.mean()], axis=1)
            coef = np.linalg.lstsq(A, v, rcond=None)[0]
            res = v - A @ coef
            row[name] = float(math.sqrt((res * res).sum() / max(n - 2, 1)))
        rows.append(row)
    return pd.DataFrame(rows)


def _rel(a, b):
    return (a - b) / np.abs(b)


def _rel_err(a, ea, b, eb):
    """Standard error of ``a / |b| - 1`` from the errors of ``a`` and ``b`` combined as
    independent (the camera's and the truth's bootstraps).  An upper bound: both film the
    same grains in the same frames, and the paired error of ``v`` removes that common
    part.  For ``dv_*`` it is kept: on the shipped clip (one frame, the pipeline re-run on
    150 replicates of 12 blocks of 5 frames, the camera's and the truth's blocks the same
    or drawn apart) the paired error is 0.57-0.96 of the unpaired one for ``dv_par`` and
    0.41-0.95 for ``dv_perp`` (median about 0.75), not the 0.3-0.5 of ``v``, and no
    bin's verdict changes with it (docs/validation.md Sec. 10 (e))."""
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero or NaN value: NaN
        return np.abs(a / b) * np.hypot(ea / a, eb / b)


def _decided(rows, q, tol):
    """The checked ``rows``' verdict on ``q``'s tolerance, weighing each bin's deviation
    against its standard error ``e`` (``v``: the paired one, ``v_rel_err``; ``dv_*``:
    the camera's and the truth's combined, ``*_rel_err``): within (``|rel| + k e <=
    tol``), beyond (``|rel| - k e > tol``) or undecided, ``k`` = ``DECIDE_K``; a bin the
    camera leaves unresolved (NaN) is none of them.  ``verdict``: "not met" if a bin is
    beyond, "met" if every bin is within, else "undecided"; the worst bin's ``y`` and
    error beside, and ``max_abs_rel_bins``, the number of bins the worst is taken over
    (the resolved ones: an unresolved bin has no deviation to count)."""
    a = np.abs(rows[f"{q}_rel"].to_numpy(dtype=float))
    e = DECIDE_K * rows[f"{q}_rel_err"].to_numpy(dtype=float)
    ys = rows["y"].to_numpy(dtype=float)
    ok = np.isfinite(a) & np.isfinite(e)
    within, beyond = ok & (a + e <= tol), ok & (a - e > tol)
    res = {"decide_k": DECIDE_K, "error": "paired" if q == "v" else "combined",
           "bins_within_decided": ys[within].tolist(),
           "bins_beyond_decided": ys[beyond].tolist(),
           # a deviation whose error is not known decides nothing either
           "bins_undecided": ys[np.isfinite(a) & ~within & ~beyond].tolist(),
           "bins_unresolved": ys[~np.isfinite(a)].tolist(),
           "max_abs_rel_bins": int(np.isfinite(a).sum()),
           "verdict": ("not met" if beyond.any() else "met" if a.size and within.all()
                       else "undecided")}
    if np.isfinite(a).any():
        i = int(np.nanargmax(a))
        res.update(max_abs_rel_y=float(ys[i]), max_abs_rel_err=float(e[i] / DECIDE_K))
    return res


def _step_sums(tracks, stride, center, R, D, w, n_bins, max_ep):
    """Per-frame step counts and along-flow sums of the profile code, at ``stride`` (with
    the ``ep`` column, the steps the profiles leave out left out)."""
    from ..measure.interval import subsample_tracks
    from ..measure.profiles import frame_step_sums

    cols = [c for c in ("frame", "particle", "x", "y", "ep") if c in tracks.columns]
    t = subsample_tracks(tracks[cols], stride)
    return frame_step_sums(t, center=center, inner_radius=R, grain_diameter=D, bin_width=w,
                           n_bins=n_bins, max_ep=max_ep)


def paired_velocity_error(camera_tracks, truth_tracks, *, stride, center, inner_radius,
                          grain_diameter, bin_width, n_bins, block_frames, n_boot=200,
                          rng=0, max_ep=MAX_EP):
    """Standard error of camera / truth - 1 of the mean velocity per bin, paired over frames.

    The camera and the truth film the same grains in the same frames, so the slow
    fluctuations of the flow (the bulk of each profile's own bootstrap error) are
    common to both and cancel in their ratio.  Blocks of ``block_frames`` frames are
    resampled *jointly* for the two (the same multinomial weights), and the ratio of the
    two bins' mean along-flow chord steps (the profile code's ``v``) is recomputed on
    each replicate.  (The two profiles' own errors, added in quadrature, count that
    common part twice: on the 500-tau run of docs/validation.md Sec. 10 (g) they are
    1.3-2.7 % in the inner bins, the paired error 0.3-0.6 %.)

    Parameters
    ----------
    camera_tracks, truth_tracks : DataFrame
        trackpy schema (px), the same movie frames.
    stride : int
        Frame interval of the steps, in frames of the tracks.
    center : (float, float)
        Cell centre, px (a planar movie: its polar equivalent).
    inner_radius, grain_diameter : float
        px.
    bin_width : float
        d; bins start at the inner wall, as in the profile code.
    n_bins : int
    block_frames : int
        Bootstrap block length in frames of the strided tracks (the longer of the two
        profiles' blocks: both are correlated over it).
    n_boot : int
    rng : numpy.random.Generator, int or None
    max_ep : float or None
        d: steps with an end whose ``ep`` exceeds it (or is not finite) are left out, as
        :func:`granshear.measure.profiles.compute_profiles` leaves them out of ``v`` (the
        same default; a table without ``ep``, such as the truth's, keeps every step).

    Returns
    -------
    rel : ndarray (n_bins,)
        camera / truth - 1 (the profile code's ``v`` ratio, recomputed here).
    err : ndarray (n_bins,)
        Its standard deviation over the paired replicates.
    """
    D, w = float(grain_diameter), float(bin_width)
    sums = [_step_sums(tr, stride, center, inner_radius, D, w, n_bins, max_ep)
            for tr in (camera_tracks, truth_tracks)]
    # blocks from the first to the last frame with a step in a bin, in either table
    used = [f[n.sum(axis=1) > 0] for f, n, _ in sums]
    f0 = min(int(u.min()) for u in used)
    n_frames = max(int(u.max()) for u in used) - f0 + 1
    L = max(1, int(block_frames))
    n_blocks = -(-n_frames // L)
    S = np.zeros((2, 2, n_blocks, n_bins))
    for i, (f, n, a) in enumerate(sums):
        blk = (f - f0) // L
        keep = (blk >= 0) & (blk < n_blocks)
        np.add.at(S[i, 0], blk[keep], n[keep])
        np.add.at(S[i, 1], blk[keep], a[keep])
    rng = np.random.default_rng(rng)
    W = rng.multinomial(n_blocks, np.full(n_blocks, 1.0 / n_blocks), size=n_boot).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        tot = S.sum(axis=2)
        rel = (tot[0, 1] / tot[0, 0]) / (tot[1, 1] / tot[1, 0]) - 1
        Sb = np.einsum("kb,ijbn->kijn", W, S)
        relb = (Sb[:, 0, 1] / Sb[:, 0, 0]) / (Sb[:, 1, 1] / Sb[:, 1, 0]) - 1
        err = np.nanstd(relb, axis=0, ddof=1)
    return rel, err


def compare_camera(movie, *, truth=None, geometry=None, strides=(1,), bin_width: float = 1.0,
                   min_steps: int = 2000, tracks=None, n_boot: int = 100, rng=0,
                   noise_source: str = "ep", refine: str = "auto",
                   outlier_threshold="default", progress: bool = False,
                   wall_margin=None) -> dict:
    """Track and profile a rendered movie and compare it with its truth.

    Parameters
    ----------
    movie : path
        The rendered movie (its truth table ``<stem>.truth.csv`` and sidecar beside it
        unless ``truth`` and ``geometry`` are given).
    truth : DataFrame or path, optional
    geometry : dict, optional
        ``center_px``, ``inner_radius_px`` (planar: ``polar_equivalent``),
        ``px_per_d``, ``fps_for_speeds`` (speeds in the run's unit: ``c`` for a
        two-wall run, ``(g d)^1/2`` under gravity).
    strides : sequence of int
        Frame intervals (in movie frames) at which to compare.
    bin_width : float
        Radial bin width, d.
    min_steps : int
        A bin enters the tolerance check only with at least this many steps in
        both the camera's and the truth's profiles (at every stride).
    tracks : DataFrame, optional
        Tracks of the movie already made (skips tracking).
    noise_source, refine : str
        Passed to the profile code and the tracker (defaults: the pipeline's).
    outlier_threshold : (float, float), float, None or "default"
        The linker's rule against links joining two grains
        (:func:`granshear.measure.tracking.link_flow`; ``None`` disables it).
    wall_margin : float, "auto" or None
        d: leave out, in the camera's tracks and in the truth alike, the positions
        within this distance of either wall's line (the walls' glued grains of a movie
        rendered with ``walls="draw"``; :func:`granshear.measure.walls.near_walls`
        with the gap ``gap_d``); ``"auto"``: the margin measured from the camera's
        features (:func:`granshear.measure.walls.wall_margins`).  ``None`` keeps them.

    Returns
    -------
    dict
        ``table`` (one row per stride and bin: camera, truth-through-profiles and
        per-particle values, relative differences, ``checked`` and ``ok`` per
        quantity; ``v_rel_err``, the standard error of ``v_rel`` from a bootstrap
        of the camera and the truth *paired* over frames, see
        :func:`paired_velocity_error`, well below the two profiles' errors combined),
        ``summary`` (worst relative difference per stride and quantity over the
        checked bins the camera resolves, ``max_abs_rel`` over ``max_abs_rel_bins``
        of the ``bins_checked`` (the others are ``bins_unresolved``, and fail
        ``passed``), its bin and standard error, pass/fail on the deviations alone,
        and the ``verdict`` that weighs them against their standard errors: the bins
        within or beyond the tolerance by more than ``DECIDE_K`` (2) errors, those
        undecided and those the camera leaves unresolved; ``v``'s error is the
        paired one, the fluctuations' the camera's and the truth's combined as
        independent, ``dv_*_rel_err`` in the table: an upper bound, the two share the
        frames, so "undecided" is a little too easy for them), ``tracks``
        (the camera's), ``truth_tracks`` (the truth table), ``camera``, ``truth``
        (``{stride: ProfilesResult}``), ``particle``, ``noise``, ``walls`` (the margin
        used and the rows it dropped, or None).
    """
    from ..measure.interval import profiles_at_strides
    from ..measure.tracking import track_movie

    movie = Path(movie)
    geometry = geometry or read_camera_geometry(movie)
    if truth is None:
        truth = movie.with_name(movie.stem + ".truth.csv")
        if not truth.exists() and truth.with_name(truth.name + ".gz").exists():
            truth = truth.with_name(truth.name + ".gz")
    if not isinstance(truth, pd.DataFrame):
        try:
            truth = pd.read_csv(truth)
        except OSError as exc:
            msg = f"cannot read the truth table {str(truth)!r}: {exc}"
            raise InputDataError(msg) from None
    k = float(geometry["px_per_d"])
    center, R = polar_geometry(geometry)
    fps = float(geometry.get("fps_for_speeds") or geometry["fps_for_speeds_in_c"])
    y_max = float(geometry["gap_d"]) if geometry.get("gap_d") else None
    # whole bins up to the outer wall's line, robust to the recorded gap's round-off
    y_max = gap_bins(y_max, bin_width) * bin_width if y_max else None
    if tracks is None:
        extra = {} if isinstance(outlier_threshold, str) and outlier_threshold == "default" \
            else {"outlier_threshold": outlier_threshold}
        tr = track_movie(movie, k, grain_diameter=k, center=center, inner_radius=R,
                         progress=progress, refine=refine, **extra)
        tracks = tr.tracks
    walls = None
    if wall_margin is not None:
        from ..measure.walls import near_walls, wall_margins

        gap = float(geometry["gap_d"]) if geometry.get("gap_d") else None
        walls = {"requested": wall_margin}
        if isinstance(wall_margin, str) and wall_margin == "auto":
            found = wall_margins(tracks["x"], tracks["y"], center=center, inner_radius=R,
                                 grain_diameter=k, gap=gap)
            wall_margin = found["margin_d"]
            walls["measured"] = {w: {q: v for q, v in found[w].items() if q != "profile"}
                                 for w in found if w != "margin_d"}
        keep = []
        for t in (tracks, truth):
            keep.append(~near_walls(t["x"], t["y"], center=center, inner_radius=R,
                                    grain_diameter=k, margin=wall_margin, gap=gap))
        walls.update({"margin_d": float(wall_margin), "gap_d": gap,
                      "camera_rows_dropped": int((~keep[0]).sum()),
                      "truth_rows_dropped": int((~keep[1]).sum())})
        tracks, truth = tracks[keep[0]], truth[keep[1]]
    opts = {"center": center, "inner_radius": R, "grain_diameter": k,
            "bin_width": bin_width, "n_boot": n_boot, "y_max": y_max}
    cam = profiles_at_strides(tracks, strides, fps=fps, rng=rng, noise_source=noise_source,
                              **opts)
    tru = profiles_at_strides(truth[["frame", "particle", "x", "y"]], strides, fps=fps,
                              rng=rng, static_error=0.0, **opts)
    part = particle_profiles(truth, center=center, inner_radius=R, grain_diameter=k,
                             bin_width=bin_width, y_max=y_max, fps=fps)
    rows = []
    for s in sorted(cam):
        c = cam[s].table.set_index("y")
        t = tru[s].table.set_index("y")
        p = part.set_index("y")
        for y in c.index.intersection(t.index):
            row = {"stride": s, "y": y, "n_camera": int(c.loc[y, "n"]),
                   "n_truth": int(t.loc[y, "n"])}
            for q in ("v", "dv_par", "dv_perp"):
                row[f"{q}_camera"] = c.loc[y, q]
                row[f"{q}_camera_err"] = c.loc[y, f"{q}_err"]
                row[f"{q}_truth"] = t.loc[y, q]
                row[f"{q}_truth_err"] = t.loc[y, f"{q}_err"]
                row[f"{q}_particle"] = p.loc[y, q] if y in p.index else np.nan
                row[f"{q}_rel"] = _rel(c.loc[y, q], t.loc[y, q])
                row[f"{q}_rel_particle"] = _rel(c.loc[y, q], row[f"{q}_particle"])
                if q != "v":  # v's is the paired error, below
                    row[f"{q}_rel_err"] = _rel_err(c.loc[y, q], c.loc[y, f"{q}_err"],
                                                   t.loc[y, q], t.loc[y, f"{q}_err"])
            rows.append(row)
        # the paired error of v's ratio: the flow's slow fluctuations are common to both
        n_bins = len(t.index)
        block = max(int(cam[s].metadata["bootstrap"]["block_length_frames"]),
                    int(tru[s].metadata["bootstrap"]["block_length_frames"]))
        _, err = paired_velocity_error(
            tracks, truth, stride=s, center=center, inner_radius=R, grain_diameter=k,
            bin_width=bin_width, n_bins=n_bins, block_frames=block, n_boot=max(n_boot, 100),
            rng=rng)
        ys = (np.arange(n_bins) + 0.5) * bin_width
        for row in rows:
            if row["stride"] == s:
                i = int(np.argmin(np.abs(ys - row["y"])))
                row["v_rel_err"] = err[i]
    table = pd.DataFrame(rows)
    enough = (table["n_camera"] >= min_steps) & (table["n_truth"] >= min_steps)
    summary = {}
    for s in sorted(cam):
        at = table["stride"] == s
        out = {}
        for q, tol in TOLERANCES.items():
            resolved = np.isfinite(table[f"{q}_truth"]) & (
                np.abs(table[f"{q}_truth"]) > 2 * table[f"{q}_truth_err"])
            chk = at & enough & resolved
            table.loc[at, f"{q}_checked"] = chk[at]
            table.loc[at, f"{q}_ok"] = (~chk[at]) | (np.abs(table.loc[at, f"{q}_rel"]) <= tol)
            rel = table.loc[chk, f"{q}_rel"].to_numpy(dtype=float)
            out[q] = {"tolerance": tol, "bins_checked": int(chk.sum()),
                      "max_abs_rel": float(np.nanmax(np.abs(rel))) if rel.size else math.nan,
                      "bins_failed": [float(v) for v in table.loc[chk & (np.abs(
                          table[f"{q}_rel"]) > tol), "y"]],
                      "passed": bool(rel.size and np.all(np.abs(rel) <= tol))}
            out[q].update(_decided(table.loc[chk], q, tol))
        summary[int(s)] = out
    for q in TOLERANCES:
        table[f"{q}_checked"] = table[f"{q}_checked"].astype(bool)
        table[f"{q}_ok"] = table[f"{q}_ok"].astype(bool)
    return {"table": table, "summary": summary, "tracks": tracks, "camera": cam,
            "truth": tru, "truth_tracks": truth, "particle": part, "walls": walls,
            "noise": {int(s): cam[s].metadata.get("noise", {}) for s in cam}}
