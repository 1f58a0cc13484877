"""``granshear model flow-curve | profile | cell``: the continuum model from the shell.

Closure coefficients come from flags or a TOML file (``--closure FILE``, keys
at top level or under ``[closure]``); flags override the file.  Output is CSV
(with a JSON sidecar) or JSON, chosen by the extension of ``-o``; ``-o -``
writes the CSV to standard output; without ``-o`` only a short summary is
printed.  Every table has an ``outside_validity`` column (1 where
``rho0 T/P >= 1``, i.e. packing fraction <= 0: outside the model's validity),
warned about on stderr and hatched in the ``--plot FILE.png`` figure.
"""

from __future__ import annotations

from ._text import plain

import argparse
import csv
import io as _io
import sys

import numpy as np

from ..errors import InvalidParameterError
from ..io import atomic_output, check_output, to_jsonable, write_json, write_sidecar
from ..model.asymptotics import exact_limits, paper_limits
from ..model.cell import Wall, solve_cell
from ..model.closure import Closure
from ..model.semi_infinite import flow_curve, profile

__all__ = ["register", "closure_from_args", "closure_file_params", "add_closure_flags"]

_CLOSURE_KEYS = ("eta0", "eta1", "beta", "lambda0", "eps0", "restitution", "phi_c", "ell")
_CLOSURE_HELP = {
    "eta0": "Enskog viscosity coefficient, eta_bar -> eta0/x at large x = rho0 T/P; dimensionless",
    "eta1": "prefactor of the divergence eta_bar -> eta1/x^beta near close packing, dimensionless",
    "beta": "exponent of the viscosity divergence, > 1 (the paper's glass beads: 1.75)",
    "lambda0": "Enskog conductivity coefficient, dimensionless",
    "eps0": "loss coefficient, proportional to 1 - e^2 (the paper's rescaled one), dimensionless",
    "restitution": "coefficient of restitution e in (0, 1]; enters rho0, dimensionless",
    "phi_c": "random close packing fraction, in (0, 0.74], dimensionless",
    "ell": "Kapitza length of the moving wall, grain diameters d; must exceed delta",
}


def add_closure_flags(p: argparse.ArgumentParser):
    g = p.add_argument_group("closure (grain units; defaults from granshear.model.Closure)")
    g.add_argument("--closure", metavar="FILE.toml", help="TOML file with closure coefficients")
    defaults = Closure()
    for key in _CLOSURE_KEYS:
        g.add_argument(f"--{key.replace('_', '-')}", dest=key, type=float, default=None,
                       help=f"{_CLOSURE_HELP[key]} (default {getattr(defaults, key):g})")


def closure_file_params(path, flag: str = "--closure") -> dict:
    """The closure coefficients of a TOML file (keys at top level or under ``[closure]``).

    Every key must be one of the closure's and every value a number (a TOML boolean or
    string is refused, not read as 1 or parsed); the error names ``flag`` and the file.
    """
    from ..errors import InputDataError
    from ..io import read_toml

    data = read_toml(path, what=flag)
    data = data.get("closure", data)
    where = f"{flag}: {str(path)!r}"
    if not isinstance(data, dict):
        raise InputDataError(f"{where}: [closure] must be a table of coefficients")
    unknown = set(data) - set(_CLOSURE_KEYS)
    if unknown:
        raise InvalidParameterError(
            f"{flag}: unknown keys {sorted(unknown)} in {str(path)!r}; allowed: "
            f"{list(_CLOSURE_KEYS)}")
    for key, value in data.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputDataError(f"{where}: {key} must be a number, got {value!r}")
    return {k: float(v) for k, v in data.items()}


def closure_from_args(args) -> Closure:
    """Build a :class:`Closure` from a TOML file and/or flags (flags win)."""
    params: dict = {}
    if getattr(args, "closure", None):
        params.update(closure_file_params(args.closure))
    for key in _CLOSURE_KEYS:
        v = getattr(args, key, None)
        if v is not None:
            params[key] = v
    return Closure(**params)


def _common_output(p):
    p.add_argument("-o", "--output", metavar="FILE",
                   help="output table: FILE.csv (with a FILE.csv.meta.json sidecar), "
                   "FILE.json, or "
                   "'-' for the CSV on standard output (default: a short summary only)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the result into a PNG")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def register(sub):
    model = sub.add_parser("model", help="the continuum model: flow curve, profiles, finite cell",
                           description=plain(__doc__),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    msub = model.add_subparsers(dest="model_command", metavar="MODEL_COMMAND")

    fc = msub.add_parser("flow-curve", help="exact friction sigma/P and wall temperature vs U")
    add_closure_flags(fc)
    fc.add_argument("--U", type=float, nargs="+", help="wall speeds (units (P/(m rho0))^0.5)")
    fc.add_argument("--U-min", type=float, default=1e-3,
                    help="lowest wall speed, units (P/(m rho0))^0.5 (default 1e-3)")
    fc.add_argument("--U-max", type=float, default=1e2,
                    help="highest wall speed, units (P/(m rho0))^0.5 (default 100)")
    fc.add_argument("--n", type=int, default=200,
                    help="log-spaced speeds between --U-min and --U-max")
    _common_output(fc)
    fc.set_defaults(func=_run_flow_curve)

    pr = msub.add_parser("profile", help="exact profiles across the semi-infinite cell")
    add_closure_flags(pr)
    pr.add_argument("--U", type=float, required=True, help="wall speed, units (P/(m rho0))^0.5")
    pr.add_argument("--depth", type=float, default=None,
                    help="profile depth in d (default 8 delta)")
    pr.add_argument("--n", type=int, default=201, help="points of the sampled profile")
    _common_output(pr)
    pr.set_defaults(func=_run_profile)

    ce = msub.add_parser("cell", help="finite gap: planar or annular, constant P or volume")
    add_closure_flags(ce)
    ce.add_argument("--U", type=float, required=True,
                    help="moving-wall speed, units (P/(m rho0))^0.5")
    ce.add_argument("--height", type=float, required=True, help="gap in grain diameters")
    ce.add_argument("--inner-radius", type=float, default=None,
                    help="annular cell: inner radius (d)")
    ce.add_argument("--moving-wall", default="kapitza",
                    help="kapitza[:ELL] | adiabatic | temperature:X")
    ce.add_argument("--rest-wall", default="adiabatic",
                    help="kapitza[:ELL] | adiabatic | temperature:X")
    ce.add_argument("--grains-per-area", type=float, default=None,
                    help="constant volume: grains per d^2 of wall (finds the pressure)")
    ce.add_argument("--state", type=int, default=0, help="which state when several exist")
    ce.add_argument("--n", type=int, default=201, help="points of the sampled profile")
    _common_output(ce)
    ce.set_defaults(func=_run_cell)
    model.set_defaults(func=lambda args: (model.print_help(), 2)[1])


# ------------------------------------------------------------------ writing
def _warn(command: str, warnings) -> None:
    for w in warnings:
        print(f"granshear {command}: warning: {w}", file=sys.stderr)


def _write_table(args, columns: dict, meta: dict, command: str, *, warnings=(),
                 summary: str = ""):
    """Write the table (CSV + sidecar, JSON, or CSV on stdout for ``-o -``).

    Every table carries the ``outside_validity`` marker column (1 where
    ``rho0 T/P >= 1``); ``warnings`` go to stderr, the sidecar and the JSON.
    """
    names = list(columns)
    rows = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    out = args.output
    warnings = list(warnings)
    if args.plot:
        check_output(args.plot, force=args.force, name="--plot", suffixes=(".png",))
    if out == "-":
        pass
    elif out and str(out).endswith(".json"):
        write_json(out, {"command": command, **meta, "warnings": warnings,
                         "table": {k: columns[k] for k in names}},
                   force=args.force, name="--output")
    elif out:
        if not str(out).endswith(".csv"):
            raise InvalidParameterError(
                f"--output must end in .csv or .json (or be '-' for stdout), got {out!r}")
        check_output(out, force=args.force, name="--output")
        from ..io import sidecar_path
        check_output(sidecar_path(out), force=args.force, name="sidecar")
        with atomic_output(out, force=args.force, name="--output") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            w.writerows(rows.tolist())
        write_sidecar(out, command=command, parameters=meta.get("parameters", {}),
                      diagnostics={k: v for k, v in meta.items() if k != "parameters"},
                      warnings=warnings, force=args.force,
                      command_line=getattr(args, "command_line", None))
    _warn(command, warnings)
    if out == "-":
        buf = _io.StringIO()
        w = csv.writer(buf)
        w.writerow(names)
        w.writerows(rows.tolist())
        sys.stdout.write(buf.getvalue())
    else:
        if summary:
            print(summary)
        if out:
            print(f"wrote {out}", file=sys.stderr)
        else:
            print("(no table written: give -o FILE.csv or FILE.json, or -o - for the CSV on "
                  "stdout)", file=sys.stderr)


def _shade_outside(ax, x, bad, label=True):
    """Hatch the stretches of ``x`` where the state is outside the model's validity."""
    x = np.asarray(x, dtype=float)
    bad = np.asarray(bad, dtype=bool)
    if not bad.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(int), 0]))
    for k, (i, j) in enumerate(zip(edges[::2], edges[1::2] - 1)):
        lo, hi = x[i], x[j]
        # extend to midway to the neighbouring valid point
        if i > 0:
            lo = (0.5 * (x[i - 1] + x[i]) if ax.get_xscale() == "linear"
                  else np.sqrt(x[i - 1] * x[i]))
        if j < len(x) - 1:
            hi = (0.5 * (x[j] + x[j + 1]) if ax.get_xscale() == "linear"
                  else np.sqrt(x[j] * x[j + 1]))
        ax.axvspan(lo, hi, facecolor="0.85", edgecolor="0.5", hatch="//", lw=0, zorder=0,
                   label=(r"outside validity ($\rho_0T/P\geq1$, $\phi\leq0$)"
                          if label and k == 0 else None))


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, force):
    with atomic_output(path, force=force, mode="wb", name="--plot") as fh:
        fig.savefig(fh, format="png", dpi=120, bbox_inches="tight")
    print(f"wrote {path}", file=sys.stderr)


# ------------------------------------------------------------------ commands
MAX_POINTS = 100_000


def _check_n(n):
    if not 2 <= n <= MAX_POINTS:
        raise InvalidParameterError(f"--n must be in [2, {MAX_POINTS}] (points of the table), "
                                    f"got {n}")
def _run_flow_curve(args):
    closure = closure_from_args(args)
    if args.U:
        U = np.asarray(args.U, dtype=float)
    else:
        if not (0 < args.U_min < args.U_max):
            raise InvalidParameterError("--U-min and --U-max must satisfy 0 < U-min < U-max")
        from ..model.validity import check_speeds

        check_speeds(args.U_min, "--U-min")
        check_speeds(args.U_max, "--U-max")
        _check_n(args.n)
        U = np.logspace(np.log10(args.U_min), np.log10(args.U_max), args.n)
    fc = flow_curve(closure, U)
    lim = exact_limits(closure)
    from ..operating_point import experiment_operating_point

    op = experiment_operating_point(closure)
    meta = {"parameters": closure.as_dict(), "exact_limits": lim.as_dict(),
            "operating_point": op,
            "paper_limits": paper_limits(closure).as_dict(), "info": fc.info,
            "units": {"U": "(P/(m rho0))^0.5", "friction": "sigma/P",
                      "wall_temperature": "rho0 T0/P"}}
    summary = (f"flow curve: {fc.U.size} speeds U = {fc.U.min():.3g} .. {fc.U.max():.3g} "
               "(P/(m rho0))^0.5, "
               f"friction sigma/P = {fc.friction.min():.3g} .. {fc.friction.max():.3g}; "
               f"mu_d = {lim.mu_d:.3g} at large U; U_c = {lim.U_c:.3g} (P/(m rho0))^0.5")
    _write_table(args, {"U": fc.U, "friction": fc.friction,
                        "wall_temperature": fc.wall_temperature,
                        "outside_validity": fc.outside_validity.astype(int)}, meta,
                 "model flow-curve", warnings=fc.warnings, summary=summary)
    if args.plot:  # the figure shows it; say in words where it sits
        for line in op["where"].values():
            print(f"the paper's experiment, {line}", file=sys.stderr)
        plt = _figure()
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.6))
        x = fc.U / lim.U_c
        a1.loglog(x, fc.friction, "k-", label="exact")
        a1.axhline(lim.mu_d, ls="--", c="C0", label=r"$\mu_d$ (large U)")
        a1.loglog(x, lim.mu_W * fc.U**lim.exponent, ":", c="C1",
                  label=r"$\mu_W U^{(1-\beta)/\beta}$")
        _shade_outside(a1, x, fc.outside_validity)
        _shade_outside(a2, x, fc.outside_validity, label=False)
        from ..plot import operating_bars

        ylo = fc.friction.min() / 4.5
        operating_bars(a1, op, ylo)
        a1.set_ylim(ylo, fc.friction.max() * 1.5)
        a1.set_xlabel(r"$U/U_c$")
        a1.set_ylabel(r"$\sigma/P$")
        a1.legend(fontsize=6.5)
        a2.loglog(x, fc.wall_temperature, "k-")
        a2.loglog(x, lim.zeta_d * fc.U**2, "--", c="C0", label=r"$\zeta_d U^2$")
        a2.loglog(x, lim.zeta_W * fc.U**lim.T_exponent, ":", c="C1",
                  label=r"$\zeta_W U^{2/\beta}$")
        a2.set_ylim(fc.wall_temperature.min() / 2, fc.wall_temperature.max() * 2)
        a2.set_xlabel(r"$U/U_c$")
        a2.set_ylabel(r"$\rho_0 T_0/P$")
        a2.legend(fontsize=8)
        fig.suptitle("constant-pressure flow curve (semi-infinite cell)")
        _save(fig, args.plot, args.force)
        plt.close(fig)
    return 0


def _profile_plot(args, y, cols, title):
    plt = _figure()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
    axes[0].plot(y, cols["velocity"] / cols["velocity"][0], "k-")
    axes[0].set_ylabel("V/U")
    axes[1].semilogy(y, cols["fluctuation"], "k-")
    axes[1].set_ylabel(r"$\delta V$ (units $(P/m\rho_0)^{1/2}$)")
    axes[2].plot(y, cols["packing_fraction"], "k-")
    axes[2].axhline(0.0, c="0.5", lw=0.8)
    axes[2].set_ylabel("packing fraction")
    bad = np.asarray(cols["outside_validity"], bool)
    for k, a in enumerate(axes):
        a.set_xlabel("y / d")
        _shade_outside(a, y, bad, label=(k == 2))
    if bad.any():
        axes[2].legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    _save(fig, args.plot, args.force)
    plt.close(fig)


def _run_profile(args):
    _check_n(args.n)
    closure = closure_from_args(args)
    _check_n(args.n)
    p = profile(closure, args.U, n=args.n, depth=args.depth)
    cols = {"y": p.y, "temperature": p.temperature, "fluctuation": p.fluctuation,
            "velocity": p.velocity, "density": p.density,
            "packing_fraction": p.packing_fraction, "shear_rate": p.shear_rate,
            "outside_validity": p.outside_validity.astype(int)}
    meta = {"parameters": {**closure.as_dict(), "U": args.U},
            "friction": p.friction, "wall_temperature": p.wall_temperature,
            "energy": {"work": p.work, "heat_flux_in": p.heat_flux_in,
                       "dissipation": p.dissipation, "residual": p.energy_residual}}
    summary = (f"semi-infinite cell at U = {args.U:g} (P/(m rho0))^0.5: friction sigma/P = "
               f"{p.friction:.4g}, "
               f"wall rho0 T/P = {p.wall_temperature:.4g}")
    _write_table(args, cols, meta, "model profile", warnings=p.warnings, summary=summary)
    if args.plot:
        _profile_plot(args, p.y, cols, f"semi-infinite cell, U = {args.U:g}")
    return 0


def _run_cell(args):
    _check_n(args.n)
    closure = closure_from_args(args)
    walls = (Wall.parse(args.moving_wall), Wall.parse(args.rest_wall))
    r = solve_cell(closure, args.U, args.height, walls=walls, inner_radius=args.inner_radius,
                   grains_per_area=args.grains_per_area, state=args.state)
    meta = {"parameters": {**closure.as_dict(), "U": args.U, "height": args.height,
                           "inner_radius": args.inner_radius,
                           "walls": [str(w) for w in walls],
                           "grains_per_area": args.grains_per_area},
            **to_jsonable(r.summary())}
    if not r.success:
        print(f"granshear model cell: {r.message}", file=sys.stderr)
        if args.output and str(args.output).endswith(".json"):
            write_json(args.output, {"command": "model cell", **meta}, force=args.force,
                       name="--output")
        return 1
    _check_n(args.n)
    y = np.linspace(0.0, args.height, args.n)
    cols = {"y": y}
    for q in ("temperature", "fluctuation", "velocity", "density", "packing_fraction",
              "shear_rate"):
        cols[q] = r.sample(y, q)
    cols["outside_validity"] = (cols["packing_fraction"] <= 0).astype(int)
    summary = (f"{r.message}\nfriction sigma/P = {r.friction:.4g}, rho0 T/P = "
               f"{r.wall_temperature:.4g} at the moving wall and {r.rest_temperature:.4g} at "
               "the wall at rest")
    _write_table(args, cols, meta, "model cell", warnings=r.warnings, summary=summary)
    if args.plot:
        geo = "planar" if args.inner_radius is None else f"annular R = {args.inner_radius:g} d"
        _profile_plot(args, y, cols, f"{geo}, H = {args.height:g} d, U = {args.U:g}, walls "
                      f"{walls[0]} / {walls[1]}")
    return 0
