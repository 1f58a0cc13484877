"""``granshear compare profiles.csv --height H -o compare.json``: which theory wins?

Fits every theory of ``granshear.theories`` (the paper's model ``bocquet``,
``mu_i``, ``ngf``, ``ekt``) to the same profiles table: the mean velocity for
all of them (the ranking: delta AIC, delta BIC, leave-one-bin-out error), and
velocity and fluctuation jointly where a theory predicts a fluctuation.
``compare.json`` holds every fit (parameters, standard errors, what the data
constrain, chi2/dof, AIC, BIC, leave-one-out error) and the ranking; a sidecar
``compare.json.meta.json`` records the command and versions; ``--plot`` draws all
fits on one figure.  A theory that fails is an entry with its status.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConvergenceError, InvalidParameterError
from ..io import atomic_output, check_output, sidecar_path, versions, write_json, write_sidecar

__all__ = ["register"]

_DEFAULT = "bocquet,mu_i,ngf,ekt"


def register(sub) -> None:
    """Add the ``compare`` subcommand to ``sub``."""
    p = sub.add_parser(
        "compare", help="fit the paper's model, mu(I), nonlocal fluidity and kinetic theory "
        "to the same profiles and rank them", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("profiles", help="profiles table, CSV or Parquet (columns y, v, dv_perp, "
                   "dv_par, *_err)")
    p.add_argument("--height", type=float, required=True, help="gap in grain diameters")
    p.add_argument("--inner-radius", type=float, default=None,
                   help="radius of the moving inner cylinder in d (default: planar cell)")
    p.add_argument("--theories", default=_DEFAULT,
                   help=f"comma-separated registry names (default {_DEFAULT})")
    p.add_argument("--fluctuation", choices=("perp", "par"), default="perp",
                   help="which RMS fluctuation column to fit (default perp)")
    p.add_argument("--no-fluctuations", action="store_true",
                   help="fit the mean velocity only (skip the joint fits)")
    p.add_argument("--no-loo", action="store_true",
                   help="skip the leave-one-bin-out prediction errors")
    p.add_argument("--bin-width", default="auto", metavar="W|auto",
                   help="bin width in d to average the theories over (default auto)")
    p.add_argument("--y-min", type=float, default=None, help="fit only bins with y >= this (d)")
    p.add_argument("--y-max", type=float, default=None, help="fit only bins with y <= this (d)")
    p.add_argument("--jobs", type=int, default=2,
                   help="theories fitted in parallel processes (default 2; 1: serial)")
    p.add_argument("-o", "--output", required=True, metavar="COMPARE.json", help="output JSON")
    p.add_argument("--plot", metavar="FIG.png", help="all fits on one figure")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no line per fitted theory")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from ..compare import FIT_STATUS, compare_theories
    from ..fit import load_profiles, profile_units

    out = Path(args.output)
    if out.suffix != ".json":
        raise InvalidParameterError(f"--output must end in .json, got {str(out)!r}")
    targets = [(out, "--output"), (sidecar_path(out), "sidecar")]
    if args.plot:
        if Path(args.plot).suffix != ".png":
            raise InvalidParameterError(f"--plot must end in .png, got {args.plot!r}")
        targets += [(Path(args.plot), "--plot"), (sidecar_path(args.plot), "sidecar")]
    for path, name in targets:  # before any work
        check_output(path, force=args.force, name=name, inputs=(args.profiles,))
    theories = [t.strip() for t in args.theories.split(",") if t.strip()]
    if not theories:
        raise InvalidParameterError("--theories must name at least one theory, e.g. bocquet")
    from ..theories import THEORIES

    unknown = [t for t in theories if t not in THEORIES]
    if unknown:
        raise InvalidParameterError(
            f"--theories: unknown {', '.join(map(repr, unknown))}; choose from "
            f"{', '.join(sorted(THEORIES))}")
    if args.jobs < 1:
        raise InvalidParameterError(f"--jobs must be >= 1, got {args.jobs}")
    bin_width = args.bin_width
    if bin_width != "auto":
        try:
            bin_width = float(bin_width)
        except ValueError:
            raise InvalidParameterError(
                f"--bin-width must be a number of grain diameters or 'auto', got "
                f"{bin_width!r}") from None
    table = load_profiles(args.profiles)

    def progress(line):
        if not args.no_progress:
            print(line, file=sys.stderr, flush=True)

    res = compare_theories(table, args.height, args.inner_radius, theories,
                           fluctuation=args.fluctuation, fluctuations=not args.no_fluctuations,
                           bin_width=bin_width, loo=not args.no_loo, y_min=args.y_min,
                           y_max=args.y_max, progress=progress, jobs=args.jobs)
    if not res.ranking:  # nothing to compare: say why, write nothing
        why = "; ".join(f"{k}: {FIT_STATUS[f.status]}: {f.message}" for k, f in res.fits.items())
        raise ConvergenceError(f"no theory could be fitted to the velocity of "
                               f"{str(args.profiles)!r} ({why}); check --height and "
                               "--inner-radius (grain diameters) against the table")
    doc = res.to_dict()
    doc["source"] = str(args.profiles)
    doc["units"] = profile_units(args.profiles)
    params = {"profiles": str(args.profiles), "height": args.height,
              "inner_radius": args.inner_radius, "theories": theories,
              "fluctuation": args.fluctuation, "fluctuations": not args.no_fluctuations,
              "loo": not args.no_loo, "bin_width": bin_width, "y_min": args.y_min,
              "y_max": args.y_max}
    doc["metadata"] = {"command": "granshear compare", "parameters": params,
                       "versions": versions()}
    status = {k: FIT_STATUS[f.status] for k, f in res.fits.items()}
    write_json(out, doc, force=args.force, name="--output")
    write_sidecar(out, command="granshear compare", parameters=params,
                  diagnostics={"status": status, "winner": res.winner,
                               "seconds": res.seconds}, warnings=res.warnings,
                  force=args.force)
    if args.plot:
        from ..plot import compare_figure, png_bytes

        data = png_bytes(compare_figure(doc))
        with atomic_output(args.plot, force=args.force, mode="wb", name="--plot") as fh:
            fh.write(data)
        write_sidecar(args.plot, command="granshear compare", parameters=params,
                      diagnostics={"compare": str(out)}, force=args.force)
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for name, f in res.fits.items():
        if not f.success:
            print(f"{name}: {FIT_STATUS[f.status]}: {f.message}", file=sys.stderr)
    print(res.summary(), file=sys.stderr)
    print(f"wrote {out}" + (f" and {args.plot}" if args.plot else ""), file=sys.stderr)
    return 0
