"""``granshear fit`` and ``granshear report``: profiles -> fit.json -> report.html.

``granshear fit profiles.csv --height H -o fit.json`` fits the two-region
model (Bocquet et al. 2001, Sec. V.C) jointly to the mean velocity and the RMS
fluctuation profile, and separately the log-log scaling of the fluctuation
against the shear rate (Fig. 9).  ``fit.json`` holds the parameters, their
standard errors and covariance, chi2/dof, the residuals, the scaling fit and
the warnings; a sidecar ``fit.json.meta.json`` records the command and versions.

``granshear report --profiles profiles.csv --fit fit.json -o OUTDIR`` writes a
self-contained ``OUTDIR/report.html`` (figures embedded) and the figures as PNG.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from ..errors import InputDataError, InvalidParameterError
from ..io import (check_output, file_fingerprint, read_json, sidecar_path, versions,
                  write_json, write_sidecar, written_together)
from ._text import err_text

__all__ = ["register"]

logger = logging.getLogger(__name__)


_FIT_DESCRIPTION = """\
Fit the two-region model (Bocquet et al. 2001, Sec. V.C) jointly to the mean
velocity and the RMS fluctuation profile of a profiles table, and separately
the log-log scaling of the fluctuation against the shear rate (Fig. 9).

Writes FIT.json (parameters, standard errors, covariance, chi2/dof, residuals,
the scaling fit, warnings, and the fingerprint of the profiles fitted) and a
sidecar FIT.json.meta.json with the command line and library versions.

example: granshear fit profiles.csv --height 16 -o fit.json"""

_REPORT_DESCRIPTION = """\
Write a self-contained OUTDIR/report.html (figures embedded, also saved as
PNG) from a profiles table and the fit.json that `granshear fit` made from
that very table (checked by its content hash): the measured profiles against
the fitted model, the Fig. 9 scaling, and the model's flow curve with the
experiment's operating point.

example: granshear report --profiles profiles.csv --fit fit.json -o report/"""


def register(sub) -> None:
    """Add the ``fit`` and ``report`` subcommands to ``sub``."""
    f = sub.add_parser(
        "fit", help="fit the two-region model and the fluctuation/shear-rate scaling",
        description=_FIT_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("profiles", help="profiles table, CSV or Parquet (columns y, v, dv_perp, "
                   "dv_par, *_err)")
    f.add_argument("--height", type=float, required=True,
                   help="gap between the moving and the resting wall, in grain diameters")
    f.add_argument("--fluctuation", choices=("perp", "par"), default="perp",
                   help="RMS fluctuation to fit: perpendicular (default, as the paper) or "
                        "parallel to the shear")
    f.add_argument("--bin-width", default="auto", metavar="W|auto",
                   help="width of the profile bins in d; the model is averaged over each bin "
                        "(default auto: the spacing of uniformly spaced bins; 0: point values)")
    f.add_argument("--y-min", type=float, default=None,
                   help="fit only bins with y >= this (d); leading bins of glued grains "
                        "(fluctuation below half its maximum) are dropped anyway")
    f.add_argument("--y-max", type=float, default=None, help="fit only bins with y <= this (d)")
    f.add_argument("--min-snr", type=float, default=3.0,
                   help="scaling fit: a bin is resolved when value/error >= this (default 3)")
    f.add_argument("-o", "--output", required=True, metavar="FIT.json", help="output JSON")
    f.add_argument("--force", action="store_true", help="overwrite existing outputs")
    f.set_defaults(func=_run_fit)

    r = sub.add_parser(
        "report", help="HTML report with the figures of the fit and the model flow curve",
        description=_REPORT_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--profiles", required=True,
                   help="profiles table (CSV or Parquet) used for the fit")
    r.add_argument("--fit", required=True, metavar="FIT.json", help="output of granshear fit")
    r.add_argument("--closure", metavar="FILE.toml",
                   help="closure coefficients for the flow curve (keys at top level or under "
                        "[closure]); default: granshear.model.Closure with the fitted beta")
    r.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="output folder (created if missing)")
    r.add_argument("--validation", default="none", metavar="DIR|auto|none",
                   help="add the particle-simulation (DEM) section from this folder of "
                        "reduced validation tables; auto: docs/validation of the source tree "
                        "(in a clone); default none: no such section")
    r.add_argument("--compare", metavar="COMPARE.json",
                   help="output of granshear compare: adds the section 'Which theory?'")
    r.add_argument("--force", action="store_true", help="overwrite existing outputs")
    r.set_defaults(func=_run_report)


def _run_fit(args) -> int:
    from ..fit import (fit_document, fit_scaling, fit_two_region, load_profiles,
                       prepare_profiles, profile_units)
    from ..report import speed_text

    out = Path(args.output)
    if out.suffix != ".json":
        msg = f"--output must end in .json, got {str(out)!r}"
        raise InvalidParameterError(msg)
    ins = (args.profiles,)
    check_output(out, force=args.force, name="--output", inputs=ins)  # before any work
    check_output(sidecar_path(out), force=args.force, name="sidecar", inputs=ins)
    table = load_profiles(args.profiles)
    prof = prepare_profiles(table, height=args.height, fluctuation=args.fluctuation,
                            y_min=args.y_min, y_max=args.y_max)
    bin_width = args.bin_width
    if bin_width != "auto":
        try:
            bin_width = float(bin_width)
        except ValueError:
            msg = f"--bin-width must be a number of grain diameters or 'auto', got {bin_width!r}"
            raise InvalidParameterError(msg) from None
    fit = fit_two_region(prof, height=args.height, bin_width=bin_width, profile_y_w=True)
    scaling, err = None, None
    try:
        scaling = fit_scaling(prof, height=args.height, two_region=fit, min_snr=args.min_snr)
    except InputDataError as exc:
        err = str(exc)
    doc = fit_document(fit, scaling, scaling_error=err, source=str(args.profiles))
    doc["profiles_fingerprint"] = file_fingerprint(args.profiles)
    doc["units"] = profile_units(args.profiles)
    doc["metadata"] = {"command": _command(args), "versions": versions()}
    with written_together(out, sidecar_path(out)):
        write_json(out, doc, force=args.force, name="--output")
        write_sidecar(out, command="fit", command_line=_command(args),
                      parameters={"profiles": str(args.profiles), "height": args.height,
                                  "fluctuation": args.fluctuation, "min_snr": args.min_snr,
                                  "bin_width": fit.bin_width, "y_min": args.y_min,
                                  "y_max": args.y_max},
                      diagnostics={"status": fit.status, "message": fit.message,
                                   "chi2_dof": fit.chi2_dof, "nfev": fit.nfev,
                                   "noise_model": fit.noise_model},
                      warnings=doc["warnings"], force=args.force)
    s = fit.stderr
    print(f"delta = {fit.delta:.4g} +- {err_text(s['delta'])} d, y_w = {fit.y_w:.4g} +- "
          f"{err_text(s['y_w'])} d, beta = {fit.beta:.4g} +- {err_text(s['beta'])} "
          f"(alpha = {fit.alpha:.4g} +- {err_text(s['alpha'])}), chi2/dof = {fit.chi2_dof:.3g}",
          file=sys.stderr)
    print(f"wall speed U = {speed_text(fit.U, s['U'], doc['units'])}", file=sys.stderr)
    if scaling is not None:
        print(f"scaling: alpha = {scaling.alpha:.4g} +- {err_text(scaling.stderr['alpha'])}, "
              f"beta = {scaling.beta:.4g} +- {err_text(scaling.stderr['beta'])} over y in "
              f"[{scaling.fit_range[0]:.3g}, {scaling.fit_range[1]:.3g}] d "
              f"({scaling.n_points} bins), chi2/dof = {scaling.chi2_dof:.3g} "
              f"(p = {scaling.p_value:.2g})", file=sys.stderr)
    for w in doc["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {out}", file=sys.stderr)
    return 0 if fit.status != 2 else 1


def _command(args) -> str:
    """The command line as typed (rebuilt from the parsed arguments when unknown)."""
    if getattr(args, "command_line", None):
        return args.command_line
    skip = {"command", "func", "verbose", "command_line"}
    parts = ["granshear", args.command]
    for k, v in vars(args).items():
        if k in skip or v is None or v is False:
            continue
        if k == "profiles" and args.command == "fit":
            parts.append(str(v))
        elif v is True:
            parts.append(f"--{k.replace('_', '-')}")
        else:
            parts += [f"--{k.replace('_', '-')}", str(v)]
    return " ".join(parts)


def _read_closure(path, fitted_beta=None):
    """The report's closure from ``--closure``: refused when the file sets nothing (a 0-byte
    file gave the defaults, beta 1.75 and not the fitted one, without a word), and a
    warning on stderr when it leaves beta to the default while the fit measured one."""
    from ..errors import InputDataError
    from ..model import Closure
    from .model import closure_file_params

    params = closure_file_params(path)
    if not params:
        msg = (f"--closure {str(path)!r} sets no closure coefficient (an empty file?); give "
               "the coefficients (beta = ..., ell = ...), or omit --closure for the default "
               "closure with the fitted beta")
        raise InputDataError(msg)
    closure = Closure(**params)
    if "beta" not in params and isinstance(fitted_beta, float):
        print(f"warning: --closure {str(path)!r} sets no beta: the flow curve uses the "
              f"closure's default beta = {closure.beta:g}, not the fitted {fitted_beta:.4g} "
              "(add beta to the file to choose)", file=sys.stderr)
    return closure


def _check_same_profiles(path, doc, fit_path) -> None:
    """Refuse a profiles table other than the one ``fit.json`` fitted (content hash)."""
    rec = doc.get("profiles_fingerprint") if isinstance(doc, dict) else None
    if not isinstance(rec, dict) or "sha256" not in rec:
        print(f"warning: --fit {str(fit_path)!r} does not record which profiles it fitted "
              "(made by an older granshear); cannot check that --profiles matches it",
              file=sys.stderr)
        return
    now = file_fingerprint(path)
    if now["sha256"] != rec["sha256"]:
        msg = (f"--profiles {str(path)!r} is not the table --fit {str(fit_path)!r} fitted "
               f"(that was {rec.get('path')!r}, {rec.get('size')} bytes, sha256 "
               f"{rec['sha256'][:12]}...; this one has {now['size']} bytes, sha256 "
               f"{now['sha256'][:12]}...): give the fitted table, or refit with granshear fit")
        raise InputDataError(msg)


def _run_report(args) -> int:
    from ..fit import load_profiles
    from ..report import make_report

    doc = read_json(args.fit, what="--fit")
    from ..report import REQUIRED_FIT_KEYS

    missing = ([k for k in REQUIRED_FIT_KEYS if k not in doc] if isinstance(doc, dict)
               else list(REQUIRED_FIT_KEYS))
    if missing:
        msg = (f"--fit {str(args.fit)!r} is not a granshear fit result (lacks {missing[:4]}"
               f"{' ...' if len(missing) > 4 else ''}); give the fit.json of granshear fit")
        raise InputDataError(msg)
    compare = read_json(args.compare, what="--compare") if args.compare else None
    closure = (_read_closure(args.closure, doc.get("beta")) if args.closure else None)
    table = load_profiles(args.profiles)
    _check_same_profiles(args.profiles, doc, args.fit)
    validation = args.validation
    if validation == "auto":
        from ..dem.report import default_validation_folder
        validation = default_validation_folder()
        if validation is None:
            print("note: no docs/validation found; the report has no particle-simulation "
                  "section (give --validation DIR)", file=sys.stderr)
    elif validation == "none":
        validation = None
    rep = make_report(table, doc, args.output, closure=closure, force=args.force,
                      sources={"profiles": str(args.profiles), "fit": str(args.fit),
                               "closure": args.closure,
                               "validation": None if validation is None else
                               Path(validation).name,
                               "compare": args.compare},
                      validation=validation, compare=compare)
    already = set(doc.get("warnings", []))  # fit printed those when it ran
    for w in rep.warnings:
        if w not in already:
            print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {rep.html} and {len(rep.figures)} figures", file=sys.stderr)
    return 0
