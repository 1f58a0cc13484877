"""``granshear force``: shear stress and stick-slip analysis of a sensor record.

A thin layer over :func:`granshear.measure.force.analyze_force`: read the
sensor table (CSV or Parquet; a time column in s and a displacement column in
mm, m or um), write the stress / cylinder-velocity table atomically and a JSON
sidecar with the classification and the slip statistics.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import InputDataError, InvalidParameterError
from ..io import check_output, sidecar_path, write_sidecar, written_together
from ..measure.experiment import load_experiment
from ..measure.force import analyze_force
from ..units import GLASS_BEADS, LENGTH_UNITS_M, length_to_m
from .profiles import numeric_column, read_table, write_table

__all__ = ["register"]

_TIME_NAMES = ("time", "time_s", "t")


def _pick_columns(df, time_col, disp_col, units):
    cols = list(df.columns)
    if time_col is None:
        time_col = next((c for c in _TIME_NAMES if c in cols), None)
    if time_col is None or time_col not in cols:
        msg = (f"sensor table has no time column {time_col or _TIME_NAMES!r}; found {cols}. "
               "Name it 'time' (s) or pass --time-column")
        raise InputDataError(msg)
    if disp_col is None:
        cands = ["displacement"] + [f"displacement_{u}" for u in LENGTH_UNITS_M]
        disp_col = next((c for c in cands if c in cols), None)
    if disp_col is None or disp_col not in cols:
        msg = (f"sensor table has no displacement column; found {cols}. Name it "
               "'displacement' (with --units) or 'displacement_mm' / 'displacement_m', or pass "
               "--displacement-column")
        raise InputDataError(msg)
    suffix = disp_col.rsplit("_", 1)[-1] if "_" in disp_col else None
    if units is None:
        if suffix in LENGTH_UNITS_M:
            units = suffix
        else:
            msg = (f"the unit of displacement column {disp_col!r} is unknown; pass --units "
                   f"{{{','.join(sorted(LENGTH_UNITS_M))}}}")
            raise InvalidParameterError(msg)
    elif suffix in LENGTH_UNITS_M and suffix != units:
        msg = f"--units {units} contradicts the column name {disp_col!r}"
        raise InvalidParameterError(msg)
    return time_col, disp_col, units


def _run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    ins = (args.sensor, args.experiment)
    check_output(out, force=args.force, inputs=ins)
    check_output(sidecar_path(out), force=args.force, name="sidecar", inputs=ins)
    fexp = load_experiment(args.experiment).force if args.experiment else {}

    def pick(flag, key, scale=1.0, default=None):
        if flag is not None:
            return flag * scale
        if key in fexp:
            return fexp[key] * scale
        return default

    h = pick(args.filled_height, "filled_height_mm", 1e-3)
    if h is None:
        msg = "the filled height is required: pass --filled-height H (mm) or [force] " \
              "filled_height_mm in --experiment"
        raise InvalidParameterError(msg)
    f_m = pick(args.motor_hz, "motor_hz")
    if f_m is None:
        msg = "the motor rate is required: pass --motor-hz F or [force] motor_hz in --experiment"
        raise InvalidParameterError(msg)
    k = pick(args.spring_constant, "spring_constant_N_m", 1.0, GLASS_BEADS.spring_constant_N_m)
    r_s = pick(args.sensor_radius, "sensor_radius_mm", 1e-3, GLASS_BEADS.sensor_radius_m)
    R = pick(args.inner_radius, "inner_radius_mm", 1e-3, GLASS_BEADS.inner_radius_m)
    df = read_table(args.sensor, name="sensor table")
    tcol, dcol, units = _pick_columns(df, args.time_column, args.displacement_column,
                                      args.units)
    x_m = length_to_m(numeric_column(df, dcol, args.sensor, name="sensor table"), units)
    t_s = numeric_column(df, tcol, args.sensor, name="sensor table")
    res = analyze_force(t_s, x_m, motor_hz=f_m, filled_height_m=h,
                        spring_constant_N_m=k, lever_arm_m=r_s, inner_radius_m=R,
                        window=args.window, k_sigma=args.k_sigma,
                        stick_threshold=args.stick_threshold)
    with written_together(out, sidecar_path(out)):
        write_table(res.table, out, force=args.force)
        stats = dict(res.statistics)
        warnings = stats.pop("warnings", [])
        stats["events"] = res.events.to_dict(orient="list")
        params = {"sensor": str(args.sensor), "experiment": args.experiment, "time_column": tcol,
                  "displacement_column": dcol, "units": units, "filled_height_m": h,
                  "motor_hz": f_m, "spring_constant_N_m": k, "sensor_radius_m": r_s,
                  "inner_radius_m": R, "window": args.window, "k_sigma": args.k_sigma,
                  "stick_threshold": args.stick_threshold,
                  "lever_arm_assumption": "spring force acts at the sensor radius"}
        write_sidecar(out, command="force", command_line=getattr(args, "command_line", None),
                      parameters=params, diagnostics=stats,
                      warnings=warnings, force=args.force)
    for w in warnings:
        print(f"granshear force: warning: {w}", file=sys.stderr)
    drops = stats["stress_drops_Pa"]
    print(f"{res.classification}: stuck {stats['sticking_fraction']:.1%} of the time, "
          f"{len(res.events)} slip(s)"
          + (f", mean stress drop {drops['mean']:.4g} Pa" if drops["mean"] is not None else "")
          + f", mean stress {stats['mean_stress_Pa']:.4g} Pa", file=sys.stderr)
    print(f"wrote {out} and its sidecar {sidecar_path(out).name}", file=sys.stderr)
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``force`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "force", help="shear stress and stick-slip analysis of the force-sensor record",
        description="Shear stress sigma = k x r / (2 pi R^2 h) from the spring deflection x, "
        "cylinder velocity from the motor rate minus the deflection rate, classification "
        "(stick-slip when the cylinder is stuck, |v| < k_sigma * noise, at least "
        "--stick-threshold of the time) and slip-event statistics.")
    p.add_argument("sensor", help="sensor table, .csv or .parquet: time (s), displacement")
    p.add_argument("-o", "--output", required=True, help="output table .csv or .parquet "
                   "(a JSON sidecar <output>.meta.json is written beside it)")
    p.add_argument("--filled-height", type=float, metavar="H", help="filled height of grains "
                   "on the cylinder, mm (required here or as [force] filled_height_mm)")
    p.add_argument("--motor-hz", type=float, metavar="F", help="motor rotation rate, Hz "
                   "(required here or as [force] motor_hz)")
    p.add_argument("--units", choices=sorted(LENGTH_UNITS_M),
                   help="displacement unit (default: from the column name, e.g. displacement_mm)")
    p.add_argument("--time-column", help="name of the time column (default: time)")
    p.add_argument("--displacement-column", help="name of the displacement column")
    p.add_argument("--spring-constant", type=float, metavar="K",
                   help=f"spring constant N/m (default {GLASS_BEADS.spring_constant_N_m:g})")
    p.add_argument("--sensor-radius", type=float, metavar="MM", help="sensor distance from the "
                   f"shaft, mm (default {GLASS_BEADS.sensor_radius_m * 1e3:g})")
    p.add_argument("--inner-radius", type=float, metavar="MM", help="inner-cylinder radius, mm "
                   f"(default {GLASS_BEADS.inner_radius_m * 1e3:g})")
    p.add_argument("--window", type=int, help="Savitzky-Golay window, odd number of samples "
                   "(default: smallest giving velocity noise < 0.1 x motor speed)")
    p.add_argument("--k-sigma", type=float, default=3.0,
                   help="stuck when |v| < k_sigma * velocity noise (default 3)")
    p.add_argument("--stick-threshold", type=float, default=0.1,
                   help="sticking fraction at and above which the motion is stick-slip "
                   "(default 0.1)")
    p.add_argument("--experiment", metavar="EXP.toml", help="experiment file ([force] section)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=_run)
    return p

