"""``granshear track`` and ``granshear track-batch``.

A thin layer: parse, call :mod:`granshear.measure.tracking` or
:mod:`granshear.measure.batch`, write the tracks and their JSON sidecar.
"""

from __future__ import annotations

import argparse
import logging
import sys

__all__ = ["register", "add_geometry_arguments"]

log = logging.getLogger(__name__)

def add_geometry_arguments(p: argparse.ArgumentParser) -> None:
    """The optional cell geometry flags shared with ``granshear profiles``."""
    g = p.add_argument_group("cell geometry (px; estimated from the flow when omitted)")
    g.add_argument("--center", nargs=2, type=float, metavar=("CX", "CY"),
                   help="centre of the cylinders in image coordinates, px")
    g.add_argument("--inner-radius", type=float, metavar="R",
                   help="radius of the inner (rotating) cylinder, px")
    g.add_argument("--grain-diameter", type=float, metavar="D",
                   help="grain diameter, px (default: --diameter)")


def _blur_arg(s: str):
    """``--detect-blur``: ``auto`` or a sigma in px (checked by the library)."""
    if s == "auto":
        return s
    try:
        return float(s)
    except ValueError:
        msg = f"expected 'auto' or a sigma in px, got {s!r}"
        raise argparse.ArgumentTypeError(msg) from None


def _add_locate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--diameter", type=float, required=True, metavar="PX",
                   help="diameter of a grain's image in px (the paper has ~20); every other "
                        "locate parameter is derived from it and from the images")
    g = p.add_argument_group("locate overrides (defaults derived from --diameter)")
    g.add_argument("--minmass", type=float, help="minimum integrated brightness of a grain")
    g.add_argument("--separation", type=float, help="minimum distance between grains, px")
    g.add_argument("--noise-size", type=float, help="bandpass short cutoff, px")
    g.add_argument("--smoothing-size", type=int, help="bandpass long cutoff, px (odd)")
    g.add_argument("--detect-blur", type=_blur_arg, metavar="PX|auto",
                   help="Gaussian sigma (px) of a blur of the bandpassed frame the grains "
                        "are found on (default 0: none); 'auto' chooses it from the sample "
                        "frames: non-zero for spots that are not brightest at their centre "
                        "(white beads under a ring light, whose highlight is a ring)")
    g.add_argument("--gap", type=float, metavar="PX",
                   help="distance between the inner and the outer wall's grain-centre "
                        "lines, px; with --center and --inner-radius, the outer wall's "
                        "grains in the picture are found and left out of the spot "
                        "template and threshold as the inner wall's are (docs/validation.md "
                        "Sec. 10 (g))")
    g.add_argument("--refine", choices=("fit", "occlusion", "auto", "subtract", "none"),
                   default="auto",
                   help="touching grains: 'auto' (default): track a block of about 40 "
                        "frames both ways and keep occlusion unless it leaves more step "
                        "noise than its error says or changes nothing, else fit "
                        "(statistic and decision printed and in the sidecar; with "
                        "profiles' default --noise-source ep the smallest fluctuation "
                        "errors of the twelve refinement x noise pairs on 13 rendered DEM "
                        "movies, confirmed on 2 fresh ones, docs/validation.md Sec. 10 (j), "
                        "(k)); 'fit': every spot fitted with its neighbours' measured "
                        "spots subtracted (no block to measure, and locating 4x faster "
                        "than occlusion); 'occlusion': also let grains hide each other; "
                        "'subtract': centroid of the neighbour-subtracted image; 'none': "
                        "trackpy's centroids alone")
    g.add_argument("--order-along-tracks", action="store_true",
                   help="with the occlusion refinement: after linking, decide each pair "
                        "of tracks' front/back order once from all the frames they overlap "
                        "in, and refine every frame again with it (a second pass, 1.4-1.7 "
                        "times a track's CPU, holding the whole table in memory; not the "
                        "default: the real step noise falls but ep does not follow, so the "
                        "corrected fluctuations come out low, docs/validation.md Sec. 10 (u))")
    k = p.add_argument_group("linking")
    k.add_argument("--link", choices=("flow", "plain"), default="flow",
                   help="flow: predict each grain's step from the estimated mean flow and "
                        "link in the co-moving frame (default); plain: trackpy alone")
    k.add_argument("--search-range", type=float, metavar="PX",
                   help="flow: radius in the co-moving frame (default half a spacing); "
                        "plain: trackpy search range (default 0.8 grain diameters)")
    k.add_argument("--iterations", type=int, default=3,
                   help="maximum link passes of the flow linker (default 3)")
    k.add_argument("--outlier-threshold", type=float, nargs=2, default=[8.0, 4.0],
                   metavar=("STEP", "SPOT"),
                   help="flow: refuse a link whose step is an outlier among its "
                        "neighbours' beyond STEP local standard deviations, or beyond SPOT "
                        "with a spot whose brightness or size changed beyond SPOT (a feature "
                        "that jumped to another grain across an occlusion; default 8 4)")
    k.add_argument("--keep-outlier-links", action="store_true",
                   help="flow: keep every optimal link (no outlier rule)")
    p.add_argument("--processes", type=int, default=1,
                   help="worker processes for locating, per movie (default 1)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _track_kwargs(args) -> dict:
    return {"grain_diameter": args.grain_diameter, "center": args.center,
            "inner_radius": args.inner_radius, "minmass": args.minmass,
            "separation": args.separation, "noise_size": args.noise_size,
            "smoothing_size": args.smoothing_size, "search_range": args.search_range,
            "detect_blur": args.detect_blur,
            "iterations": args.iterations, "link": args.link,
            "processes": args.processes, "progress": _progress(args),
            "refine": args.refine, "gap": _gap_d(args),
            "order_along_tracks": args.order_along_tracks,
            "outlier_threshold": None if args.keep_outlier_links
            else tuple(args.outlier_threshold)}


def _gap_d(args):
    """``--gap`` (px) in grain diameters, as :func:`~granshear.measure.tracking.track_movie`
    takes it."""
    if args.gap is None:
        return None
    return args.gap / (args.grain_diameter if args.grain_diameter is not None
                       else args.diameter)


def check_track_flags(args) -> None:
    """Every numeric flag of track / track-batch checked before any work (a negative
    search range used to hang the linker after the whole locate pass)."""
    import math

    from ..errors import InvalidParameterError

    positive = {"--diameter": args.diameter, "--separation": args.separation,
                "--noise-size": args.noise_size, "--search-range": args.search_range,
                "--inner-radius": args.inner_radius, "--grain-diameter": args.grain_diameter,
                "--gap": args.gap}
    for flag, v in positive.items():
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InvalidParameterError(f"{flag} must be finite and > 0 (px), got {v!r}")
    if args.minmass is not None and not (math.isfinite(args.minmass) and args.minmass >= 0):
        raise InvalidParameterError(f"--minmass must be finite and >= 0, got {args.minmass!r}")
    if args.center is not None and not all(math.isfinite(c) for c in args.center):
        raise InvalidParameterError(f"--center must be two finite numbers (px), got "
                                    f"{args.center!r}")
    ints = {"--iterations": args.iterations, "--smoothing-size": args.smoothing_size,
            "--chunk-frames": getattr(args, "chunk_frames", None)}
    for flag, v in ints.items():
        if v is not None and v < 1:
            raise InvalidParameterError(f"{flag} must be >= 1, got {v}")


def _progress(args) -> bool:
    """Progress on stderr: a bar on a terminal, plain lines every 10 s otherwise
    (:mod:`granshear.measure.progress`)."""
    return not args.no_progress


def check_scheduler(address: str, timeout: float = 5.0) -> None:
    """Refuse a dask scheduler address that is malformed or not listening, before any work."""
    import socket

    from ..errors import InvalidParameterError

    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    host, colon, port = rest.rpartition(":")
    ok_port = port.isdigit() and 0 < int(port) < 65536
    if scheme not in ("tcp", "tls", "ws", "wss", "ucx") or not colon or not host or not ok_port:
        msg = (f"--scheduler {address!r} is not a scheduler address; give tcp://HOST:PORT "
               "(e.g. tcp://127.0.0.1:8786, as printed by 'dask scheduler')")
        raise InvalidParameterError(msg)
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        msg = (f"--scheduler {address!r}: no scheduler answers there "
               f"({exc.strerror or exc}); start one ('dask scheduler') or check the address")
        raise InvalidParameterError(msg) from None


def _cmd_track(args) -> int:
    from ..io import check_output, sidecar_path
    from ..measure.batch import track_to_file
    from ..measure.tracking import table_format

    from ..measure.quality import check_diameter
    from ..measure.reading import open_movie

    for flag, v in (("--workers", args.workers), ("--processes", args.processes)):
        if v is not None and v < 1:
            from ..errors import InvalidParameterError

            raise InvalidParameterError(f"{flag} must be >= 1, got {v}")
    # a folder given as the output is named as one (not "unknown table format ''"), and a
    # bad extension fails before any work
    check_output(args.output, force=args.force, name="tracks")
    table_format(args.output)
    check_track_flags(args)
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
    check_output(sidecar_path(args.output), force=args.force, name="sidecar")
    from ..measure.batch import checkpoint_path

    with open_movie(args.movie) as movie:  # reads one frame: cheap
        check_diameter(args.diameter, movie.frame_shape)
        if len(movie) < 2:
            from ..errors import InputDataError

            msg = (f"movie {str(args.movie)!r} has {len(movie)} frame; tracking needs at "
                   "least two (the grains' steps from frame to frame)")
            raise InputDataError(msg)
    kw = _track_kwargs(args)
    kw.update(workers=args.workers or args.processes, scheduler=args.scheduler,
              chunk_frames=args.chunk_frames)
    from ..measure.batch import settle_checkpoint

    ckpt = checkpoint_path(args.output)
    existed = ckpt.exists()
    try:
        summary = track_to_file(args.movie, args.output, diameter=args.diameter,
                                force=args.force, resume=args.resume, **kw)
    except BaseException as exc:
        from ..errors import GranshearError

        # granshear's own errors say what to do; Ctrl-C, SIGTERM and OSError say, in
        # main's one line, what is kept and how to resume (an empty checkpoint is removed)
        if not isinstance(exc, GranshearError):
            args.kept = settle_checkpoint(ckpt, existed=existed, work="chunk-*.parquet",
                                          what="the located chunks are")
        raise
    choice = summary.get("refine_choice")
    if choice is not None:
        print(f"granshear track: {_choice_line(choice)}", file=sys.stderr)
    for w in summary["warnings"]:
        print(f"granshear track: warning: {w}", file=sys.stderr)
    linked = summary.get("fraction_linked")
    linked = "" if linked is None else f", {linked:.0%} linked to the next frame"
    print(f"wrote {args.output} ({summary['n_rows']} rows{linked}) and its sidecar",
          file=sys.stderr)
    line = _estimated_geometry_line(sidecar_path(args.output))
    if line:
        print(f"granshear track: {line}", file=sys.stderr)
    return 0


def _estimated_geometry_line(sidecar) -> str | None:
    """The cell geometry the linker estimated, in one line, or None if it was all given.

    The tutorial asks the user to check these numbers, which were only in the sidecar;
    and ``profiles`` without the flags estimates them anew, from the tracks."""
    import json

    try:
        g = json.loads(sidecar.read_text())["diagnostics"]["geometry"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    src = g.get("source") or {}
    est = [k for k in ("center", "inner_radius") if src.get(k) == "estimated"]
    if not est or g.get("kind") != "circular":
        return None
    parts = []
    if "center" in est and g.get("center") is not None:
        cx, cy = g["center"]
        parts.append(f"centre ({cx:.1f}, {cy:.1f}) px")
    if "inner_radius" in est and g.get("inner_radius") is not None:
        parts.append(f"inner radius {g['inner_radius']:.1f} px")
    if not parts:
        return None
    flags = " and ".join(f"--{k.replace('_', '-')}" for k in est)
    return (f"cell geometry estimated from the flow: {', '.join(parts)}; if you know it, "
            f"pass {flags} here and to profiles (which otherwise estimates it again, from "
            "the tracks)")


def _choice_line(d: dict) -> str:
    """One line from the sidecar's ``refine_choice`` (as ``RefineChoice.summary``)."""
    S, err = d.get("statistic"), d.get("statistic_err")
    s = "n/a" if S is None else f"{S:+.3f}" + ("" if err is None else f" +- {err:.3f}")
    a, b = d.get("block", [0, 0])
    return (f"refine auto -> {d['choice']}: S = {s} (threshold {d['threshold']:+.2f}; "
            f"{len(d.get('bins', []))} bins, frames {a}-{b - 1}); {d.get('reason', '')}")


def _cmd_track_batch(args) -> int:
    from pathlib import Path

    from ..errors import InvalidParameterError
    from ..measure.batch import outputs_for, track_many

    out_dir = Path(args.out_dir)
    if not out_dir.is_dir():
        msg = f"--out-dir {str(out_dir)!r} is not an existing folder; create it first"
        raise InvalidParameterError(msg)
    check_track_flags(args)
    if args.scheduler not in (None, "processes", "threads", "synchronous"):  # dask's local ones
        check_scheduler(args.scheduler)
    outputs = outputs_for(args.movies, out_dir, suffix=args.format)
    kw = _track_kwargs(args)
    del kw["progress"]  # track_many shows one bar for all movies
    results = track_many(args.movies, outputs, diameter=args.diameter, force=args.force,
                         scheduler=args.scheduler, workers=args.workers,
                         progress=_progress(args), resume=args.resume, **kw)
    failed = [r for r in results if not r.get("ok")]
    for r in failed:
        log.error("%s: %s", r["movie"], r["error"])
    return 1 if failed else 0


def register(sub) -> None:
    """Add the measurement subcommands to the ``granshear`` parser."""
    p = sub.add_parser(
        "track", help="locate and link the grains of a movie -> track table",
        description="Locate grains (bandpass + centroid, trackpy) and link them into tracks "
                    "with a flow-predicted linker that copes with steps of almost a grain "
                    "spacing per frame.  Output: CSV or Parquet (by extension) in trackpy's "
                    "schema (frame, particle, x, y, mass, size, ecc, signal, raw_mass, ep; "
                    "px) and a JSON sidecar <output>.meta.json with parameters, versions and "
                    "link diagnostics.",
        epilog="example: granshear track movie.tif -o tracks.csv --diameter 20")
    p.add_argument("movie", help="multi-page TIFF, folder of images, or a pims format (.cine)")
    p.add_argument("-o", "--output", required=True, help="track table (.csv or .parquet)")
    _add_locate_arguments(p)
    w = p.add_argument_group(
        "parallel and resumable runs",
        "The movie is located in chunks of frames, by local worker processes or on a "
        "dask.distributed cluster; the tracks are the same as a serial run's.  Located chunks "
        "are checkpointed in <output>.checkpoint/ (removed after success), and the flow "
        "linker reads them back one chunk at a time, so memory is bounded by the chunk, "
        "not the movie length.")
    w.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes that locate the chunks (default 1)")
    w.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask.distributed scheduler address (tcp://host:8786); its workers "
                        "must see the movie and the output folder at the same paths")
    w.add_argument("--chunk-frames", type=int, default=100, metavar="N",
                   help="frames per chunk (default 100)")
    w.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from <output>.checkpoint/ (refused if "
                        "the parameters or the movie differ)")
    add_geometry_arguments(p)
    p.set_defaults(func=_cmd_track)

    b = sub.add_parser(
        "track-batch", help="track many movies at once (dask)",
        description="Track several movies in parallel through dask: a local scheduler by "
                    "default, a dask.distributed cluster with --scheduler ADDRESS.  Each "
                    "movie streams frame by frame, so memory stays bounded.  Writes "
                    "<out-dir>/<movie-stem>.tracks.<format> and its sidecar per movie.")
    b.add_argument("movies", nargs="+", help="movies (TIFF, image folders, pims formats)")
    b.add_argument("--out-dir", required=True, help="existing folder for the track tables")
    b.add_argument("--format", choices=("csv", "parquet"), default="parquet",
                   help="format of the track tables (default parquet)")
    b.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask.distributed scheduler address (default: local processes)")
    b.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: number of CPUs)")
    b.add_argument("--resume", action="store_true",
                   help="continue interrupted movies from their <output>.checkpoint/ folders")
    _add_locate_arguments(b)
    add_geometry_arguments(b)
    b.set_defaults(func=_cmd_track_batch)
