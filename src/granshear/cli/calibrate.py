"""``granshear calibrate light-offset STILL TURNED --diameter D -o light.json``.

The light's offset of the located spots from the grains' centres, from two stills
of a packing that does not move: under the movie's light and under that light
turned by 180 degrees about the camera's axis
(:mod:`granshear.measure.calibrate`).  ``granshear profiles --calibration
light.json`` adds the offset to every position of a movie filmed under the first
light, and records it in its sidecar.
"""

from __future__ import annotations

import sys

from ._text import seed_int

__all__ = ["register"]


def register(sub):
    """Add the ``calibrate`` command group to an argparse ``subparsers`` object."""
    p = sub.add_parser(
        "calibrate", help="calibrations a user films: the fixed light's offset of the "
        "located grains",
        description="Calibrations filmed by the user, written as small JSON files that "
        "later stages take.")
    csub = p.add_subparsers(dest="calibration", metavar="CALIBRATION", required=True)
    c = csub.add_parser(
        "light-offset", help="the offset of the located spots from the grains' centres "
        "under a fixed light, from two stills",
        description="Film a packing that does not move twice with the movie's camera: "
        "STILL under the movie's light, TURNED under the same lamp turned by 180 degrees "
        "about the camera's axis (same elevation, opposite side; nothing else touched). "
        "By the sphere's symmetry each grain's spot moves from its centre + s to its "
        "centre - s, so half the mean difference of the same grains' located positions is "
        "s.  Writes -s as offset_px (px, with its bootstrap error over grains and the "
        "offset in a 3 x 3 grid of tiles) for 'granshear profiles --calibration'.  Frame "
        "i of TURNED must show the same packing as frame i of STILL (a still packing: "
        "any frames).  Locate the stills as the movie is (same --diameter, --refine; a "
        "movie tracked with the default --refine auto: --refine auto with its --tracks or "
        "--movie).  "
        "Refused: one image twice, and stills that are not one packing under two lights "
        "(fewer than half the grains matched, or their offsets scatter like unrelated "
        "grains').",
        epilog="example: granshear calibrate light-offset still.tif still_turned.tif "
        "--diameter 10 -o light.json")
    c.add_argument("still", help="movie of the still packing under the movie's light "
                   "(TIFF, image folder, pims format)")
    c.add_argument("turned", help="the same packing under the light turned by 180 degrees")
    c.add_argument("-o", "--output", required=True, help="calibration (.json)")
    c.add_argument("--diameter", type=float, required=True, metavar="PX",
                   help="grain image diameter in px, as given to 'granshear track'")
    c.add_argument("--grain-diameter", type=float, metavar="D",
                   help="grain diameter in px for matching (default --diameter)")
    c.add_argument("--refine", choices=("fit", "occlusion", "auto", "subtract", "none"),
                   default="fit",
                   help="the locator's refinement, as the movie was located (default fit); "
                   "'auto' (granshear track's default): the refinement the movie's --tracks "
                   "sidecar records (refine_used), or the one 'granshear track --refine "
                   "auto' chooses on --movie")
    c.add_argument("--tracks", metavar="TRACKS",
                   help="with --refine auto: the movie's track table from 'granshear track' "
                   "(its sidecar's refine_used and --diameter are the movie's)")
    c.add_argument("--movie", metavar="MOVIE",
                   help="with --refine auto: the movie itself; a block of about 40 frames is "
                   "tracked with fit and occlusion and one chosen as 'granshear track "
                   "--refine auto' does (geometry estimated from the flow: --tracks gives "
                   "exactly the track run's choice)")
    c.add_argument("--n-boot", type=int, default=200,
                   help="bootstrap replicates over grains (default 200)")
    c.add_argument("--seed", type=seed_int, default=0, help="bootstrap seed (default 0)")
    c.add_argument("--force", action="store_true", help="overwrite an existing output")
    c.set_defaults(func=_light_offset)


def _light_offset(args) -> int:
    from pathlib import Path

    from ..errors import InvalidParameterError
    from ..io import check_output
    from ..measure.calibrate import check_refine_source, measure_light_offset, write_light_offset
    from ..units import require_positive

    out = Path(args.output)
    if out.suffix.lower() != ".json":
        msg = f"output {str(out)!r} must be a .json file"
        raise InvalidParameterError(msg)
    check_refine_source(args.refine, movie=args.movie, tracks=args.tracks)
    check_output(out, force=args.force, name="calibration",
                 inputs=tuple(p for p in (args.still, args.turned, args.movie, args.tracks)
                              if p is not None))
    D = require_positive(args.diameter, "--diameter", "grain image diameter in px")
    # checked before the stills are located (tens of seconds), by the flags' names
    if args.grain_diameter is not None:
        require_positive(args.grain_diameter, "--grain-diameter", "grain diameter in px")
    from ..measure.calibrate import MAX_BOOT

    if not 2 <= args.n_boot <= MAX_BOOT:  # 1e12 was 'out of memory' after the locating
        msg = (f"--n-boot must be 2 to {MAX_BOOT} bootstrap replicates (more do not change a "
               f"standard error), got {args.n_boot}")
        raise InvalidParameterError(msg)
    res = measure_light_offset(args.still, args.turned, D, grain_diameter=args.grain_diameter,
                               refine=args.refine, n_boot=args.n_boot, rng=args.seed,
                               movie=args.movie, tracks=args.tracks)
    res.parameters["command_line"] = getattr(args, "command_line", None)
    write_light_offset(res, out, force=args.force)
    (dx, dy), (ex, ey) = res.offset_px, res.offset_err_px
    p = res.parameters
    how = ("" if p["refine"] != "auto" else
           f", refine auto -> {p['refine_used']} (from {p['refine_from']})")
    print(f"light offset ({dx:+.3f} +- {ex:.3f}, {dy:+.3f} +- {ey:.3f}) px = "
          f"({res.offset_d[0]:+.4f}, {res.offset_d[1]:+.4f}) d from {res.n_pairs} matched "
          f"grains in {res.n_frames} frame pair(s) ({res.matched_fraction:.0%} "
          f"matched){how}; wrote {out}", file=sys.stderr)
    return 0
