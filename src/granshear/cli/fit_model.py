"""``granshear fit-model profiles.csv --height H -o closure_fit.json``: fit the exact model."""

from __future__ import annotations

import math
import sys

import pandas as pd

from ..errors import ConvergenceError, InputDataError, InvalidParameterError
from ..fit_model import PROFILED, fit_closure
from ..io import (check_output, file_fingerprint, sidecar_path, versions, write_json,
                  write_sidecar, written_together)

__all__ = ["register"]


def register(sub):
    p = sub.add_parser("fit-model", help="fit the closure coefficients of the exact model "
                       "to profiles (and a measured friction); report what is constrained")
    p.add_argument("profiles", help="profiles CSV/Parquet from granshear profiles")
    p.add_argument("--height", type=float, required=True, help="gap in grain diameters")
    p.add_argument("--fluctuation", choices=("perp", "par"), default="perp",
                   help="RMS fluctuation to fit: perpendicular (default) or parallel to the shear")
    p.add_argument("--friction", type=float, nargs=2, metavar=("MU", "ERR"),
                   help="measured sigma/P at the moving wall and its standard error")
    p.add_argument("--inner-radius", type=float, default=None, help="annular cell radius (d)")
    p.add_argument("--free-amplitude", action="store_true",
                   help="fit the fluctuation scale separately (anisotropic deltaV)")
    p.add_argument("--profile", metavar="NAMES",
                   help="comma-separated parameters (delta,ell,beta; eps0, amplitude when "
                   "fitted) whose profile-likelihood interval (others refitted, "
                   "delta chi2 = 1, 5 points over +-2 stderr) is added to the JSON under "
                   "'profile'; each costs about 4 refits")
    p.add_argument("-o", "--output", required=True, help="output JSON")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=_run)


def _run(args):
    # once each: '--profile delta,delta' ran the same profile likelihood twice
    names = list(dict.fromkeys(n.strip() for n in (args.profile or "").split(",") if n.strip()))
    if args.profile is not None and not names:  # '--profile ""' ran the fit with no profile
        raise InvalidParameterError(f"--profile {args.profile!r} names no parameter; give some "
                                    f"of {', '.join(PROFILED)} (comma-separated), or leave "
                                    "--profile out")
    bad = [n for n in names if n not in PROFILED]
    if bad:
        raise InvalidParameterError(f"--profile: unknown parameter(s) {bad}; choose from "
                                    f"{', '.join(PROFILED)}")
    for n, flag, on in (("eps0", "--friction", args.friction), ("amplitude", "--free-amplitude",
                                                                 args.free_amplitude)):
        if n in names and not on:
            raise InvalidParameterError(f"--profile {n} needs {flag} ({n} is fitted only then)")
    ins = (args.profiles,)
    check_output(args.output, force=args.force, name="--output", inputs=ins)
    check_output(sidecar_path(args.output), force=args.force, name="sidecar", inputs=ins)
    from .profiles import read_table

    path = str(args.profiles)
    try:
        table = read_table(path, name="profiles")
    except (UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise InputDataError(f"profiles {path!r} is not a readable table: {exc}") from None
    fit = fit_closure(table, height=args.height, fluctuation=args.fluctuation,
                      friction=tuple(args.friction) if args.friction else None,
                      inner_radius=args.inner_radius, free_amplitude=args.free_amplitude)
    if not fit.success:  # the optimizer's last point is no best fit: no numbers, exit 1
        raise ConvergenceError(
            f"the fit did not converge ({fit.message}; {fit.extra.get('nfev')} evaluations, "
            f"chi2/dof = {fit.chi2_dof:.3g} at its last point); nothing written: check "
            "--height, --friction and the profiles' errors")
    profiles = {}
    for n in names:
        if not math.isfinite(fit.stderr.get(n, math.nan)):
            raise InvalidParameterError(f"--profile {n}: not a fitted parameter with a finite "
                                        "standard error here (eps0 needs --friction, "
                                        "amplitude --free-amplitude)")
        print(f"granshear fit-model: profile likelihood of {n} ...", file=sys.stderr)
        pr = fit.profile(n)
        profiles[n] = {k: pr[k] for k in ("best", "values", "delta_chi2", "threshold",
                                          "interval", "stderr_profile", "stderr_linearized")}
    from ..fit import profile_units

    units = profile_units(path)
    unit_of = _units_of(units)
    with written_together(args.output, sidecar_path(args.output)):
        doc_profile = {"profile": profiles} if profiles else {}
        write_json(args.output, {"command": "fit-model", "input": path,
                                 "parameters": {"height": args.height,
                                                "fluctuation": args.fluctuation,
                                                "friction": args.friction,
                                                "inner_radius": args.inner_radius,
                                                "free_amplitude": args.free_amplitude,
                                                "profile": names},
                                 **fit.as_dict(), **doc_profile,
                                 "units": {**units, "parameters": unit_of},
                                 "versions": versions()},
                   force=args.force,
                   name="--output")
        write_sidecar(args.output, command="granshear fit-model",
                      parameters={"profiles": file_fingerprint(path), "height": args.height,
                                  "fluctuation": args.fluctuation, "friction": args.friction,
                                  "inner_radius": args.inner_radius,
                                  "free_amplitude": args.free_amplitude},
                      diagnostics={"chi2_dof": fit.chi2_dof, "p_value": fit.extra.get("p_value"),
                                   "n_bins": fit.extra.get("n_bins")},
                      warnings=fit.extra.get("warnings", []), force=args.force,
                      command_line=getattr(args, "command_line", None))
    unc = [k for k, ok in fit.constrained.items() if not ok]
    pv = fit.extra.get("p_value")
    pv_text = "" if pv is None else (
        f" (p = {pv:.2g}" if pv > 0 else " (p < 1e-300") + (": a poor fit)" if pv < 0.05 else ")")
    print(f"chi2/dof = {fit.chi2_dof:.3g}{pv_text}; not constrained by these data: "
          f"{', '.join(unc) or 'none'}", file=sys.stderr)
    for k, v in fit.values.items():
        s = fit.stderr[k]
        err = (f"+- {s:.2g}" if math.isfinite(s) else
               "(not measured: unresolved direction; the point of it at the start's U/c)")
        pr = profiles.get(k)
        if pr and None not in pr["interval"]:
            lo, hi = pr["interval"]
            err += f"; profile likelihood [{lo:.4g}, {hi:.4g}]"
        u = unit_of.get(k, "")
        if u and math.isfinite(s):
            print(f"  {k} = {v:.4g} {err} {u}", file=sys.stderr)
        else:
            print(f"  {k} = {v:.4g}{' ' + u if u else ''} {err}", file=sys.stderr)
    for k, c in fit.extra.get("combinations", {}).items():
        u = unit_of.get(k, "")
        print(f"  {k} = {c['value']:.4g} +- {c['stderr']:.2g}{' ' + u if u else ''} "
              "(measured combination)", file=sys.stderr)
    for note in fit.extra.get("unconstrained_note", []):
        print(f"  unconstrained direction: {note}", file=sys.stderr)
    print(f"  errors: {fit.extra.get('error_method')}", file=sys.stderr)
    for w in fit.extra.get("warnings", []):
        print(f"granshear fit-model: warning: {w}", file=sys.stderr)
    print(f"wrote {args.output} and its sidecar {sidecar_path(args.output).name}",
          file=sys.stderr)
    return 0


def _units_of(units: dict) -> dict:
    """The unit of each printed number: ``delta``, ``ell`` in d, the speed scale ``c`` and
    the wall speed ``U`` in the profiles' speed unit (a fit-model that printed
    ``U = 54.24 +- 0.14`` left the user to guess d/s or d/frame), the rest dimensionless
    (empty)."""
    speed = units.get("speed") or "d/frame"
    return {"delta": "d", "ell": "d", "c": speed, "U": speed}
