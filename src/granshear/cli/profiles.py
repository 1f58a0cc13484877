"""``granshear profiles``: velocity and fluctuation profiles from a track file.

A thin layer over :func:`granshear.measure.profiles.compute_profiles`: read
the tracks (CSV or Parquet), take the geometry from the flags and/or an
experiment TOML file (flags win), write the table (CSV or Parquet, by the
output's extension) atomically plus its JSON sidecar.  A track table sorted by
frame (as ``granshear track`` writes it) is read in windows of frames
(:func:`granshear.measure.profiles_stream.profiles_of_file`: the same numbers,
memory bounded by the window, checkpointed in ``<output>.checkpoint/`` so that
``--resume`` continues an interrupted run); other tables are read whole.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..io import (atomic_output, check_csv_complete, check_output, sidecar_path, write_sidecar,
                  written_together)
from ..measure.experiment import load_experiment
from ..measure.profiles import MAX_BOOT, MAX_EP, NOISE_SOURCES, compute_profiles
from ._text import seed_int

__all__ = ["register", "read_table", "write_table", "numeric_column"]

_READERS = {".csv": pd.read_csv, ".parquet": pd.read_parquet, ".pq": pd.read_parquet}


def _check_table_path(p: Path, name: str):
    if p.is_dir():  # before the suffix: a folder 'x.csv' is not missing, '.' has no format
        msg = f"{name} {str(p)!r} is a folder; give a CSV or Parquet table file"
        raise InputDataError(msg)
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        msg = f"{name} {str(p)!r}: unknown format {p.suffix!r}; use .csv or .parquet"
        raise InputDataError(msg)
    if not p.is_file():
        msg = f"{name} {str(p)!r} does not exist"
        raise InputDataError(msg)
    if reader is pd.read_csv:
        check_csv_complete(p, name=name)
    return reader


def read_table(path, *, name: str = "input") -> pd.DataFrame:
    """Read a CSV or Parquet table (by extension); never modifies the file."""
    p = Path(path)
    reader = _check_table_path(p, name)
    try:
        return reader(p)
    except (ValueError, OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        msg = f"{name} {str(p)!r} could not be read: {exc}"
        raise InputDataError(msg) from None


def numeric_column(df: pd.DataFrame, column: str, path, *, name: str = "input"):
    """Column ``column`` of a table read from ``path`` as floats, or an error naming both."""
    try:
        return pd.to_numeric(df[column], errors="raise").to_numpy(dtype=float)
    except (ValueError, TypeError) as exc:
        msg = (f"{name} {str(path)!r}: column {column!r} must hold numbers ({exc}); fix or "
               "remove the offending rows")
        raise InputDataError(msg) from None


def write_table(df: pd.DataFrame, path, *, force: bool = False) -> Path:
    """Write ``df`` as CSV or Parquet (by extension) atomically."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in _READERS:
        msg = f"output {str(p)!r}: unknown format {p.suffix!r}; use .csv or .parquet"
        raise InvalidParameterError(msg)
    with atomic_output(p, force=force, mode=None) as tmp:
        if suffix == ".csv":
            df.to_csv(tmp, index=False)
        else:
            df.to_parquet(tmp, index=False)
    return p


def _tracked_with(tracks) -> str:
    """'; the tracks were located with --diameter 8 px ...' from their sidecar, or ''.

    A user who had just run track did not know which number profiles wanted; the
    sidecar knows the image diameter track used (not taken silently: a grain's image
    can be wider or narrower than the grain)."""
    import json

    try:
        d = json.loads(sidecar_path(tracks).read_text())["parameters"]["diameter"]
        d = float(d)
    except (OSError, ValueError, KeyError, TypeError):
        return ""
    return (f"; the tracks were located with --diameter {d:g} px (their sidecar), the "
            "grain diameter if a grain's image is as wide as the grain")


def _run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    ins = (args.tracks, args.calibration, args.experiment)
    check_output(out, force=args.force, inputs=ins)
    check_output(sidecar_path(out), force=args.force, name="sidecar", inputs=ins)
    if out.suffix.lower() not in _READERS:
        msg = f"output {str(out)!r}: unknown format {out.suffix!r}; use .csv or .parquet"
        raise InvalidParameterError(msg)
    exp = load_experiment(args.experiment) if args.experiment else None
    center = tuple(args.center) if args.center else (exp.center_px if exp else None)
    inner = args.inner_radius if args.inner_radius is not None else (
        exp.inner_radius_px if exp else None)
    diameter = args.grain_diameter if args.grain_diameter is not None else (
        exp.grain_diameter_px if exp else None)
    fps = args.fps if args.fps is not None else (exp.fps if exp else None)
    time_unit = _time_unit(args)
    exposure = _exposure(args, fps, time_unit)
    if diameter is None:
        msg = ("the grain diameter in px is needed: pass --grain-diameter D or give [camera] "
               "grain_diameter_px (or px_per_mm with [grains] diameter_mm) in --experiment"
               + _tracked_with(args.tracks))
        raise InvalidParameterError(msg)
    px_per_mm = _px_per_mm(args, exp, diameter)
    offset, calibration = _position_offset(args, diameter)
    center_used = _offset_center(offset, center, diameter,
                                 "--position-offset" if calibration is None else
                                 f"offset_px of the calibration {calibration['path']!r}")
    y_max = args.y_max
    if y_max is None and exp is not None and exp.gap_px is not None:
        y_max = exp.gap_px / diameter
    margin, margin_info = _wall_margin(args, center_used, inner, diameter, y_max)
    kw = {"center": center_used, "inner_radius": inner, "grain_diameter": diameter,
          "bin_width": args.bin_width, "fps": fps, "px_per_mm": px_per_mm,
          "static_error": args.static_error, "noise_source": args.noise_source,
          "n_boot": args.n_boot, "rng": args.seed, "y_max": y_max,
          "max_ep": None if args.max_ep == math.inf else args.max_ep,
          "wall_margin": margin, "time_unit": time_unit}
    if not args.max_ep > 0:
        msg = (f"--max-ep must be a positive number of grain diameters (inf keeps every "
               f"step), got {args.max_ep}")
        raise InvalidParameterError(msg)
    if args.window_rows < 1:  # refused whether or not the table turns out to be streamed
        msg = f"--window-rows must be >= 1, got {args.window_rows}"
        raise InvalidParameterError(msg)
    _check_table_path(Path(args.tracks), "tracks")
    from ..measure.profiles_stream import is_frame_sorted

    ckpt = None
    if exposure is not None:
        if args.resume:
            print("granshear profiles: --exposure reads the tracks whole (strides 1-3), so "
                  "there is nothing to resume", file=sys.stderr)
        res = _exposure_corrected(read_table(args.tracks, name="tracks"), kw, exposure, args)
    elif is_frame_sorted(args.tracks):
        res, ckpt = _streamed(args, out, kw)
    else:
        if args.resume:
            print("granshear profiles: the tracks are not sorted by frame, so they are read "
                  "whole and there is nothing to resume", file=sys.stderr)
        tracks = read_table(args.tracks, name="tracks")
        res = compute_profiles(tracks, **kw)
    with written_together(out, sidecar_path(out)):
        write_table(res.table, out, force=args.force)
        params = {"tracks": str(args.tracks), "experiment": args.experiment,
                  "center_px": list(center) if center is not None else None,
                  "inner_radius_px": inner, "grain_diameter_px": diameter,
                  "bin_width_d": args.bin_width, "fps": fps,
                  "fps_time_unit": time_unit if fps is not None else None,
                  "px_per_mm": px_per_mm,
                  "grain_diameter_mm": args.grain_diameter_mm,
                  "static_error_px": args.static_error,
                  "n_boot": args.n_boot, "seed": args.seed, "y_max_d": y_max,
                  "max_ep_d": kw["max_ep"],
                  "wall_margin": args.wall_margin, "wall_margin_d": margin,
                  "wall_margin_measured": margin_info,
                  "position_offset_px": list(offset) if offset is not None else None,
                  "position_offset_source": (None if offset is None else "--position-offset"
                                             if calibration is None else "--calibration"),
                  "calibration": calibration,
                  "center_px_used": list(center_used) if center_used is not None else None,
                  "exposure_frames": exposure, "exposure_s": args.exposure_time,
                  "exposure_model": args.exposure_model if exposure is not None else None}
        meta = dict(res.metadata)
        warnings = meta.pop("warnings", [])
        write_sidecar(out, command="profiles", command_line=getattr(args, "command_line", None),
                      parameters=params, diagnostics=meta, warnings=warnings, force=args.force)
    conv = meta["conversion"]
    units = f"y in d, speeds in {conv['speed_unit']}"
    if conv["mm_per_d"] is not None:
        units += (f"; also in mm and {conv['physical_speed_unit']} (columns *_mm*, "
                  f"d = {conv['mm_per_d']:.4g} mm)")
    if ckpt is not None:
        import shutil

        shutil.rmtree(ckpt, ignore_errors=True)
    print(f"wrote {out} ({len(res.table)} bins; {units}) and its sidecar "
          f"{sidecar_path(out).name}", file=sys.stderr)
    return 0


def _time_unit(args) -> str:
    """``--time-unit``, checked: the unit of ``--fps`` (an experiment file's is s)."""
    from ..units import check_time_unit

    name = check_time_unit(args.time_unit, "--time-unit")
    if name != "s" and args.fps is None:
        msg = (f"--time-unit {name} names the time unit of --fps: give --fps (frames per "
               f"{name}) too; without it the speeds are in d/frame (an experiment file's "
               "[camera] fps is frames per s)")
        raise InvalidParameterError(msg)
    return name


def _exposure(args, fps, time_unit="s"):
    """The exposure over the frame interval from ``--exposure`` or ``--exposure-time`` (s,
    with the frame rate), checked once here; None without either."""
    from ..measure.exposure import check_exposure

    if args.exposure is not None and args.exposure_time is not None:
        msg = ("give either --exposure (frame intervals) or --exposure-time (s), not both")
        raise InvalidParameterError(msg)
    if args.exposure_time is not None and time_unit != "s":
        msg = (f"--exposure-time is in s and --fps counts frames per {time_unit} "
               "(--time-unit): give --exposure, the exposure over the frame interval")
        raise InvalidParameterError(msg)
    if args.exposure_time is not None:
        if fps is None:
            msg = ("--exposure-time is in seconds and needs the frame rate: pass --fps (or "
                   "give [camera] fps in --experiment), or give --exposure in frame intervals")
            raise InvalidParameterError(msg)
        return check_exposure(args.exposure_time * fps,
                              name=f"--exposure-time {args.exposure_time:g} s x --fps {fps:g}")
    if args.exposure is None:
        return None
    return check_exposure(args.exposure, name="--exposure")


def _exposure_corrected(tracks, kw, exposure, args):
    """The profiles at the movie's interval with the fluctuations corrected for the
    exposure (:mod:`granshear.measure.exposure`, strides 1-3); the measured ones kept as
    ``dv_*_blurred``."""
    from ..measure.exposure import exposure_profiles
    from ..units import Calibration

    results, corr = exposure_profiles(tracks, exposure=exposure, model=args.exposure_model,
                                      n_lags=3, **kw)
    res = results[1]
    tab = res.table.copy()
    c = corr.set_index("y").reindex(tab["y"])
    for comp in ("par", "perp"):
        tab[f"dv_{comp}_blurred"] = tab[f"dv_{comp}"]
        tab[f"dv_{comp}_blurred_err"] = tab[f"dv_{comp}_err"]
        tab[f"dv_{comp}"] = c[f"dv_{comp}_s1_exp"].to_numpy()
        tab[f"dv_{comp}_err"] = c[f"dv_{comp}_s1_exp_err"].to_numpy()
        tab[f"dv_{comp}_exp_sys"] = c[f"dv_{comp}_s1_exp_sys"].to_numpy()
    # the columns in mm (with --px-per-mm) follow the corrected values, not the measured
    conv = res.metadata["conversion"]
    res.table = Calibration(grain_diameter_px=kw["grain_diameter"], fps=kw["fps"],
                            px_per_mm=conv["px_per_mm"],
                            fps_time_unit=kw["time_unit"]).physical_columns(tab)
    res.metadata["exposure"] = {
        "exposure_frames": exposure, "model": args.exposure_model, "strides": [1, 2, 3],
        "method": "steps of exposure-averaged positions inverted for the instantaneous "
                  "displacement variance at lags 1-3 (granshear.measure.exposure); dv_par, "
                  "dv_perp and their errors are the corrected values, dv_*_blurred the "
                  "measured ones, dv_*_exp_sys the other short-time model's difference",
        "per_bin": corr.to_dict(orient="list")}
    # the sidecar keeps the longer strides' warnings too, each naming its stride
    res.metadata.setdefault("warnings", []).extend(
        w for k in sorted(results) if k > 1 for w in results[k].metadata["warnings_named"])
    bad = int(np.sum(np.isfinite(tab["dv_par_blurred"]) & ~np.isfinite(tab["dv_par"])))
    if bad:
        res.metadata.setdefault("warnings", []).append(
            f"the exposure correction left {bad} bin(s) without a corrected dv_par (too few "
            "steps at stride 3, or a fluctuation unresolved at one of the strides 1-3)")
    return res


def _wall_margin(args, center, inner, diameter, y_max):
    """``--wall-margin`` as a number of d (measured from the tracks for ``auto``), and
    what was measured (or None)."""
    text = args.wall_margin
    if text is None:
        return None, None
    if text.strip().lower() != "auto":
        try:
            return float(text), None
        except ValueError:
            msg = (f"--wall-margin must be a distance in grain diameters or 'auto', got "
                   f"{text!r}")
            raise InvalidParameterError(msg) from None
    if center is None or inner is None:
        msg = ("--wall-margin auto measures the walls' band from the tracks about the "
               "cell's centre and inner radius: give --center and --inner-radius (px) or "
               "--experiment")
        raise InvalidParameterError(msg)
    from ..measure.walls import wall_margins

    xy = read_table(args.tracks, name="tracks")
    for c in ("x", "y"):
        if c not in xy.columns:
            msg = f"tracks {str(args.tracks)!r} have no column {c!r}"
            raise InputDataError(msg)
    found = wall_margins(numeric_column(xy, "x", args.tracks, name="tracks"),
                         numeric_column(xy, "y", args.tracks, name="tracks"),
                         center=center, inner_radius=inner, grain_diameter=diameter,
                         gap=y_max)
    del xy
    info = {w: {q: v for q, v in found[w].items() if q != "profile"}
            for w in found if w != "margin_d"}
    return float(found["margin_d"]), info


def _streamed(args, out, kw):
    """Profiles of a frame-sorted track file, window by window, checkpointed beside ``out``."""
    import shutil

    from ..errors import GranshearError
    from ..measure.batch import checkpoint_path
    from ..measure.profiles_stream import profiles_of_file

    ckpt = checkpoint_path(out)
    existed = ckpt.exists()
    try:
        res = profiles_of_file(args.tracks, window_rows=args.window_rows, checkpoint=ckpt,
                               resume=args.resume, progress=not args.no_progress, **kw)
    except GranshearError:
        # a verdict on the input or the parameters: resuming would only repeat it
        if ckpt.is_dir() and not existed:
            shutil.rmtree(ckpt, ignore_errors=True)
        raise
    except BaseException:
        from ..measure.batch import settle_checkpoint
        from ..measure.profiles_stream import STATE

        args.kept = settle_checkpoint(ckpt, existed=existed, work=STATE,
                                      what="the sums of the windows done are")
        raise
    res.metadata["input"] = {"read": "in windows of frames", "window_rows": args.window_rows}
    return res, ckpt


#: a calibration filmed at a grain size in px further than this from the movie's is
#: another camera setting (zoom, distance), whose offset in px does not apply
SCALE_TOLERANCE = 0.10


def _position_offset(args, diameter):
    """The offset to add to every position (px) and, from ``--calibration``, the file's
    summary for the sidecar (path, offset, its error, how it was measured); the
    calibration's grain diameter must be the movie's ``diameter`` (px)."""
    if args.calibration is None:
        return (None if args.position_offset is None else tuple(args.position_offset)), None
    if args.position_offset is not None:
        msg = ("give either --position-offset or --calibration, not both (the calibration "
               "file holds the offset)")
        raise InvalidParameterError(msg)
    from ..measure.calibrate import read_light_offset

    cal = read_light_offset(args.calibration)
    D_cal = float(cal["grain_diameter_px"])
    if abs(D_cal / diameter - 1) > SCALE_TOLERANCE:
        msg = (f"calibration {str(args.calibration)!r} was measured with grains of "
               f"{D_cal:g} px, the profiles' --grain-diameter is {diameter:g} px: the offset "
               "in px belongs to another image scale; film the stills with the movie's "
               "camera settings (or pass calibrate --grain-diameter as for the movie)")
        raise InvalidParameterError(msg)
    summary = {"path": str(args.calibration), "kind": cal["kind"],
               "offset_px": cal["offset_px"], "offset_err_px": cal.get("offset_err_px"),
               "n_pairs": cal.get("n_pairs"), "method": cal.get("method"),
               "stills": cal.get("parameters", {}).get("stills")}
    return tuple(float(v) for v in cal["offset_px"]), summary


def _offset_center(offset, center, diameter, name="--position-offset"):
    """The centre that makes every position count as shifted by ``offset`` (px).

    The profiles use positions only relative to the centre (``y = |x - c| - R``; steps
    do not change under a common shift), so adding ``offset`` to every feature is
    exactly subtracting it from the centre.  ``offset`` is the located spot's offset
    from its grain's centre, so it is shorter than a grain radius (``diameter``/2 px).
    """
    if offset is None:
        return center
    if not all(math.isfinite(v) for v in offset):
        msg = f"{name} must be two finite numbers in px, got {list(offset)}"
        raise InvalidParameterError(msg)
    if math.hypot(*offset) >= 0.5 * diameter:
        msg = (f"{name} ({offset[0]:g}, {offset[1]:g}) px is not shorter than a grain "
               f"radius ({0.5 * diameter:g} px): a located spot lies inside its grain's "
               "image; give the offset in px of the movie (a highlight's is ~0.1 d)")
        raise InvalidParameterError(msg)
    if center is None:
        msg = ("--position-offset needs the cell centre (so does --calibration): pass "
               "--center CX CY or give [cell] center_px in --experiment (an estimated "
               "centre would follow the features and absorb part of the offset)")
        raise InvalidParameterError(msg)
    return (center[0] - offset[0], center[1] - offset[1])


def _px_per_mm(args, exp, diameter_px):
    """The image scale from --px-per-mm, --grain-diameter-mm or the experiment file."""
    from ..units import require_positive

    if args.px_per_mm is not None and args.grain_diameter_mm is not None:
        msg = ("give either --px-per-mm or --grain-diameter-mm, not both (the grain diameter "
               "in px divided by the one fixes the other)")
        raise InvalidParameterError(msg)
    if args.px_per_mm is not None:
        return require_positive(args.px_per_mm, "--px-per-mm", "image scale in px per mm")
    if args.grain_diameter_mm is not None:
        d_mm = require_positive(args.grain_diameter_mm, "--grain-diameter-mm",
                                "grain diameter in mm, e.g. 0.75")
        return diameter_px / d_mm
    return exp.px_per_mm if exp is not None else None


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``profiles`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "profiles", help="velocity and fluctuation profiles from tracks",
        description="Mean azimuthal velocity V(y) and RMS fluctuations parallel and "
        "perpendicular to the flow vs distance y from the inner cylinder (grain diameters), "
        "corrected for localization noise and shear broadening, with block-bootstrap errors. "
        "Geometry from the flags or --experiment (flags win); centre and inner radius are "
        "estimated from the tracks when not given.")
    p.add_argument("tracks", help="track table, .csv or .parquet (frame, particle, x, y [, ep])")
    p.add_argument("-o", "--output", required=True, help="profiles table, .csv or .parquet "
                   "(a JSON sidecar <output>.meta.json is written beside it)")
    p.add_argument("--center", nargs=2, type=float, metavar=("CX", "CY"),
                   help="cell centre in px (default: from the experiment file, else estimated)")
    p.add_argument("--inner-radius", type=float, metavar="R",
                   help="inner-cylinder radius in px (default: experiment file, else estimated)")
    p.add_argument("--grain-diameter", type=float, metavar="D", help="grain diameter in px")
    p.add_argument("--bin-width", type=float, default=1.0, metavar="W",
                   help="radial bin width in grain diameters (default 1)")
    p.add_argument("--fps", type=float, help="frame rate; velocities in d/s instead of d/frame")
    p.add_argument("--time-unit", default="s", metavar="NAME",
                   help="the time unit --fps counts frames in, named in every output "
                   "(default s): a word (ms, min, tau) or d/<speed scale>, e.g. d/c for a "
                   "simulation's movie whose speeds are in c (then speeds in c, shear rates "
                   "in c/d)")
    p.add_argument("--grain-diameter-mm", type=float, metavar="MM",
                   help="grain diameter in mm: adds y_mm and the speeds in mm/s (with --fps; "
                   "else mm/frame) as extra columns")
    p.add_argument("--px-per-mm", type=float, metavar="S",
                   help="image scale in px/mm (instead of --grain-diameter-mm)")
    p.add_argument("--experiment", metavar="EXP.toml", help="experiment file ([camera], [cell], "
                   "[grains])")
    p.add_argument("--noise-source", choices=NOISE_SOURCES, default="ep",
                   help="localization noise: the tracks' ep column (the default; with track's "
                   "default --refine auto the smallest fluctuation errors of the twelve "
                   "refinement x noise pairs on 13 rendered DEM movies, confirmed on 2 "
                   "fresh ones, docs/validation.md Sec. 10 (k); without an ep column as "
                   "auto), the per-bin lag dependence "
                   "of the displacement variance (lag; biased by half the variance where "
                   "steps persist over a frame, Sec. 10 (k)), one lag estimate for all bins "
                   "(pooled), auto (lag where its bootstrap error is below 25 %%, else ep; "
                   "the default before, better with --refine fit), or uncorrelated (as "
                   "auto, and lag only where the steps two frames apart are uncorrelated); "
                   "static: twice the noise of the outer wall's glued grains, at rest, "
                   "found in the tracks (needs --y-max, the gap between the walls' grain "
                   "centres, and a camera that shows the wall; Sec. 10 (p)), static_or_ep: "
                   "static, else ep with the reason on stderr and in the sidecar")
    p.add_argument("--static-error", type=float, metavar="SIGMA",
                   help="localization error per coordinate in px (default: ep column, else "
                   "estimated from the lag dependence of the displacement variance)")
    p.add_argument("--max-ep", type=float, default=MAX_EP, metavar="D",
                   help="leave out the steps with an end whose ep (the locator's own error) "
                   "exceeds D grain diameters: such positions are not determined, and a few "
                   f"would ruin the ep noise correction (default {MAX_EP:g}; inf keeps every "
                   "step)")
    p.add_argument("--y-max", type=float, metavar="Y", help="outer edge of the last bin (d)")
    p.add_argument("--wall-margin", metavar="M|auto",
                   help="leave out the steps with an end within M grain diameters of a "
                   "wall's line (y < M, and y > Y - M with --y-max Y, the gap between the "
                   "walls' grain centres): the walls' glued grains, which a camera that "
                   "sees the rough walls locates as features moving with their wall; "
                   "auto: M measured from the tracks, where the features' density across "
                   "the gap is emptiest between a wall's grains and the first flowing layer "
                   "(needs --center and --inner-radius; docs/validation.md Sec. 10 (g)). "
                   "Default: keep every step")
    p.add_argument("--position-offset", nargs=2, type=float, metavar=("DX", "DY"),
                   help="add DX, DY px to every position before binning: the measured offset "
                   "of the located spots from the grains' centres under a fixed light (the "
                   "highlight; docs/validation.md Sec. 10 (h)), shorter than a grain radius; "
                   "needs the centre")
    p.add_argument("--calibration", metavar="LIGHT.json",
                   help="add the offset measured by 'granshear calibrate light-offset' "
                   "(instead of --position-offset; the file is recorded in the sidecar); "
                   "needs the centre, and the calibration's grain diameter within 10 %% of "
                   "--grain-diameter")
    p.add_argument("--exposure", type=float, metavar="FRACTION",
                   help="the camera's exposure over its frame interval (0-1): correct the "
                   "fluctuations for the averaging of the positions over the exposure, from "
                   "the steps at 1, 2 and 3 frames (the table is then read whole; the measured "
                   "values are kept as dv_*_blurred; docs/validation.md Sec. 10 (r)). A "
                   "camera whose spots smear but whose located centre is the grain's at the "
                   "frame's time needs none")
    p.add_argument("--exposure-time", type=float, metavar="SECONDS",
                   help="the exposure in s (with --fps), instead of --exposure")
    p.add_argument("--exposure-model", choices=("exponential", "power"), default="exponential",
                   help="the displacement variance below one frame, which no lag measures: "
                   "an exponentially decorrelating velocity (ballistic at short times; "
                   "default) or the power law of the first two lags (corrects more)")
    p.add_argument("--n-boot", type=int, default=200,
                   help=f"bootstrap replicates (default 200; 20 to {MAX_BOOT})")
    p.add_argument("--seed", type=seed_int, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    g = p.add_argument_group(
        "long track tables",
        "A table sorted by frame (as granshear track writes it) is read in windows of "
        "frames, so memory does not grow with its length; the sums are checkpointed in "
        "<output>.checkpoint/ after each window (removed after success).")
    g.add_argument("--window-rows", type=int, default=1 << 18, metavar="N",
                   help="rows per window, whole frames (default 262144)")
    g.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from <output>.checkpoint/ (refused if "
                        "the parameters or the track file differ)")
    g.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_run)
    return p

