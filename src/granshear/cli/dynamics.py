"""``granshear dynamics simulate | phase-diagram | step``: the cylinder on its spring.

Apparatus numbers come from :class:`granshear.units.Apparatus` (the paper's cell) and
:class:`granshear.units.DriveTrain` (inertia, bearing damping: assumptions, flags
below); the motor rate is in Hz, the air flow in units of ``q_max`` (``P = P0 (1 - q)``).
Output: CSV with a JSON sidecar, or JSON, by the extension of ``-o``; ``--plot`` a PNG.
"""

from __future__ import annotations

from ._text import plain

import csv
import math
import sys

import numpy as np

from ..errors import InvalidParameterError
from ..io import atomic_output, check_output, sidecar_path, write_json, write_sidecar

__all__ = ["register"]


def _closure_flags(p):
    from .model import add_closure_flags

    add_closure_flags(p)


def _apparatus_flags(p):
    g = p.add_argument_group("apparatus (defaults: the paper's cell; see granshear.units)")
    g.add_argument("--inertia", type=float, default=1e-3, metavar="KG_M2",
                   help="moment of inertia of the inner cylinder (assumed 1e-3 kg m^2)")
    g.add_argument("--bearing-damping", type=float, default=0.0, metavar="N_M_S",
                   help="bearing damping torque per angular velocity, N m s (default 0; "
                   f"phase-diagram: {PHASE_BEARING_DAMPING:g})")
    g.add_argument("--spring", type=float, default=None, metavar="N_PER_M",
                   help="spring constant (default 220 N/m)")
    g.add_argument("--pressure", type=float, default=None, metavar="PA",
                   help="granular pressure without air flow (default: lithostatic at half "
                        "the filled height, 225 Pa)")
    f = p.add_argument_group("friction regularisation (level a)")
    f.add_argument("--static-friction", type=float, default=None,
                   help="static threshold mu_s (default: the flow curve at --stick-speed)")
    f.add_argument("--stick-speed", type=float, default=1e-3,
                   help="speed (units c) at which the default mu_s is read (default 1e-3)")
    f.add_argument("--gap", type=float, default=None, metavar="D",
                   help="use the finite-gap flow curve (solve_cell, gap in d) instead of "
                        "the semi-infinite one")


def _output_flags(p):
    p.add_argument("-o", "--output", metavar="FILE.csv|FILE.json", help="result table")
    p.add_argument("--plot", metavar="FILE.png", help="draw the result into a PNG")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


#: bearing damping of the phase diagram's default apparatus, N m s (BENCHMARKS.md's): puts
#: the Hopf boundary across the default grid, 176 of 400 cells steady, 399/400 agreeing
#: with the linear criterion (without damping: 2 of 400 steady)
PHASE_BEARING_DAMPING = 0.0102


def register(sub):
    dyn = sub.add_parser("dynamics", help="spring-slider: stick-slip vs steady sliding",
                         description=plain(__doc__))
    dsub = dyn.add_subparsers(dest="dynamics_command", metavar="ACTION")

    sim = dsub.add_parser("simulate", help="one run of the cylinder on its spring")
    sim.add_argument("--drive-hz", type=float, required=True, help="motor rate (Hz)")
    sim.add_argument("--air-flow", type=float, default=0.0, help="q/q_max in [0, 1)")
    sim.add_argument("--level", choices=("quasi-steady", "coupled"), default="quasi-steady",
                     help="(a) steady flow curve, or (b) coupled to the transient gap")
    sim.add_argument("--cycles", type=int, default=12, help="duration in cycles (level a)")
    sim.add_argument("--t-end", type=float, default=None, help="duration in d/c (level b)")
    sim.add_argument("--start", choices=("rest", "sliding"), default="rest",
                     help="from rest with a relaxed spring (default), or from steady sliding "
                          "slightly perturbed (tests the linear prediction)")
    _apparatus_flags(sim)
    _closure_flags(sim)
    _output_flags(sim)
    sim.set_defaults(func=_run_simulate)

    pd = dsub.add_parser(
        "phase-diagram", help="drive rate x air flow -> stick-slip or steady",
        description="Classify the spring-slider's motion on a grid of motor rates and air "
        "flows (quasi-steady friction).  The defaults (1e-3..1 Hz, q/q_max up to 0.95, "
        "bearing damping 0.0102 N m s; 176 of 400 cells steady) put the linear "
        "stick-slip/steady boundary across the diagram; without bearing damping steady "
        "sliding is unstable at every rate on the "
        "model's velocity-weakening flow curve.")
    pd.add_argument("--hz-min", type=float, default=1e-3,
                    help="lowest motor rate, Hz (default 1e-3)")
    pd.add_argument("--hz-max", type=float, default=1.0,
                    help="highest motor rate, Hz (default 1)")
    pd.add_argument("--n-drive", type=int, default=20,
                    help="motor rates, log-spaced (default 20)")
    pd.add_argument("--air-max", type=float, default=0.95,
                    help="largest air flow q/q_max, < 1 (default 0.95)")
    pd.add_argument("--n-air", type=int, default=20, help="air flows, linear (default 20)")
    pd.add_argument("--cycles", type=int, default=8,
                    help="simulated duration per cell, in estimated stick-slip cycles (default 8)")
    _apparatus_flags(pd)
    _closure_flags(pd)
    _output_flags(pd)
    pd.set_defaults(func=_run_phase, bearing_damping=PHASE_BEARING_DAMPING)

    st = dsub.add_parser("step", help="transient gap: response to a step of wall speed")
    st.add_argument("--U1", type=float, required=True, help="speed before (units c)")
    st.add_argument("--U2", type=float, required=True, help="speed after (units c)")
    st.add_argument("--height", type=float, default=16.0, help="gap (d)")
    st.add_argument("--t-end", type=float, default=400.0, help="duration (d/c)")
    st.add_argument("--order", type=int, default=None, help="Chebyshev order")
    st.add_argument("--heat-capacity", type=float, default=1.0,
                    help="c_v of the energy equation (default 1, the paper's; 1.5 is "
                         "equipartition); only relaxation times depend on it")
    st.add_argument("--compression", action="store_true", help="keep the P div v work")
    st.add_argument("--inner-radius", type=float, default=None, metavar="D",
                    help="annular cell: radius of the moving cylinder (d); default planar")
    _closure_flags(st)
    _output_flags(st)
    st.set_defaults(func=_run_step)
    dyn.set_defaults(func=lambda args: (dyn.print_help(), 2)[1])


# ------------------------------------------------------------------ helpers
def _setup(args):
    from ..dynamics import QuasiSteadyFriction, SpringSlider
    from ..units import GLASS_BEADS, Apparatus, DriveTrain
    from .model import closure_from_args

    closure = closure_from_args(args)
    app = GLASS_BEADS if args.spring is None else Apparatus(spring_constant_N_m=args.spring)
    train = DriveTrain(cylinder_inertia_kg_m2=args.inertia,
                       bearing_damping_N_m_s=args.bearing_damping)
    friction = QuasiSteadyFriction.from_model(closure, height=args.gap,
                                              static_friction=args.static_friction,
                                              stick_speed=args.stick_speed)

    def slider(hz):
        return SpringSlider.from_apparatus(closure, hz, apparatus=app, train=train,
                                           pressure_Pa=args.pressure)

    return closure, app, train, friction, slider


def _check_outputs(args):
    if args.output:
        if not str(args.output).endswith((".csv", ".json")):
            raise InvalidParameterError(f"--output must end in .csv or .json, got {args.output!r}")
        check_output(args.output, force=args.force, name="--output")
        if str(args.output).endswith(".csv"):
            check_output(sidecar_path(args.output), force=args.force, name="sidecar")
    if args.plot:
        check_output(args.plot, force=args.force, name="--plot", suffixes=(".png",))


def _write(args, columns: dict, meta: dict, command: str, warnings=()):
    names = list(columns)
    warnings = list(warnings)
    for w in warnings:
        print(f"granshear {command}: warning: {w}", file=sys.stderr)
    if args.output and str(args.output).endswith(".json"):
        write_json(args.output, {"command": command, **meta, "warnings": warnings,
                                 "table": columns},
                   force=args.force, name="--output")
    else:
        n = len(next(iter(columns.values())))
        rows = [[columns[k][i] for k in names] for i in range(n)]
        if args.output:
            with atomic_output(args.output, force=args.force, name="--output") as fh:
                w = csv.writer(fh)
                w.writerow(names)
                w.writerows(rows)
            write_sidecar(args.output, command=command, parameters=meta.get("parameters", {}),
                          diagnostics={k: v for k, v in meta.items() if k != "parameters"},
                          warnings=warnings, force=args.force,
                      command_line=getattr(args, "command_line", None))
        else:
            w = csv.writer(sys.stdout)
            w.writerow(names)
            w.writerows(rows)
    if args.output:
        print(f"wrote {args.output}", file=sys.stderr)


def _save(fig, path, force):
    with atomic_output(path, force=force, mode="wb", name="--plot") as fh:
        fig.savefig(fh, format="png", dpi=120, bbox_inches="tight")
    print(f"wrote {path}", file=sys.stderr)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ----------------------------------------------------------------- commands
def _run_simulate(args):
    from ..dynamics import simulate_coupled, simulate_quasi_steady
    from ..model.transient import TransientModel

    _check_outputs(args)
    if not 0 <= args.air_flow < 1:
        raise InvalidParameterError(f"--air-flow must be in [0, 1), got {args.air_flow}")
    closure, app, _train, friction, slider_of = _setup(args)
    s0, units = slider_of(args.drive_hz)
    p = 1 - args.air_flow
    s = s0.at_pressure(p)
    if args.level == "quasi-steady":
        run = simulate_quasi_steady(s, friction, cycles=args.cycles, start=args.start)
    else:
        t_end = args.t_end if args.t_end is not None else 20 * s.period
        model = TransientModel(closure, args.gap if args.gap else app.gap_d, n=32)
        run = simulate_coupled(s, model, t_end=t_end)
    # time in seconds at this pressure: d/c(P) = d/c(P0) / p**0.5
    t_unit = units["time_unit_s"] / math.sqrt(p)
    cols = {"t": run.t.tolist(), "t_s": (run.t * t_unit).tolist(),
            "velocity": run.velocity.tolist(), "spring_stress": run.stress.tolist(),
            "granular_stress": run.granular.tolist(), "stuck": run.stuck.astype(int).tolist()}
    meta = {"parameters": {"drive_hz": args.drive_hz, "air_flow": args.air_flow,
                           "level": args.level, "slider": s.__dict__, "units": units,
                           "pressure_ratio": p, "static_friction": friction.static_friction,
                           "closure": closure.as_dict()},
            **run.summary()}
    # a run that stopped early (e.g. the slip heated the wall layer out of the equation of
    # state) is kept up to where it stopped, but said on stderr and in the sidecar: it
    # printed only "unresolved" with exit 0
    requested = "" if args.level == "quasi-steady" else f" of the requested {t_end:.4g}"
    stopped = ([f"the simulation ended at t = {float(run.t[-1]):.4g} d/c{requested}: "
                f"{run.message}"] if run.status else [])
    _write(args, cols, meta, "dynamics simulate", warnings=stopped)
    print(f"{args.drive_hz:g} Hz, q = {args.air_flow:g}: {run.regime} "
          f"(linear: {'stable' if run.linear.get('stable') else 'unstable'})", file=sys.stderr)
    if args.plot:
        plt = _plt()
        fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        ax[0].plot(run.t * t_unit, run.velocity / s.drive)
        ax[0].set_ylabel("v / V")
        ax[1].plot(run.t * t_unit, run.stress, label="spring")
        ax[1].set_ylabel("stress / P")
        ax[1].set_xlabel("t (s)")
        ax[0].set_title(f"{args.level}, {args.drive_hz:g} Hz, q/q_max = {args.air_flow:g}: "
                        f"{run.regime}")
        _save(fig, args.plot, args.force)
    return 0


def _run_phase(args):
    from ..dynamics import phase_diagram

    _check_outputs(args)
    if not (0 < args.hz_min < args.hz_max):
        raise InvalidParameterError("--hz-min and --hz-max must satisfy 0 < min < max")
    if not (0 <= args.air_max < 1):
        raise InvalidParameterError("--air-max must be in [0, 1)")
    if args.n_drive < 2 or args.n_air < 2:
        raise InvalidParameterError("--n-drive and --n-air must be >= 2")
    _closure, _app, _train, friction, slider_of = _setup(args)
    hz = np.geomspace(args.hz_min, args.hz_max, args.n_drive)
    s0, units = slider_of(hz[0])
    drive = hz * (s0.drive / hz[0])
    air = np.linspace(0.0, args.air_max, args.n_air)
    pdg = phase_diagram(s0, friction, drive, air, cycles=args.cycles)
    rows = list(pdg.rows())
    hz_of = dict(zip(drive, hz))
    cols = {k: [r[k] for r in rows] for k in rows[0]}
    cols["drive_hz"] = [hz_of[r["drive"]] for r in rows]
    meta = {"parameters": {"slider_at_hz_min": s0.__dict__, "units": units,
                           "static_friction": friction.static_friction,
                           "friction_source": friction.source, "cycles": args.cycles},
            "agreement_with_linear_stability": pdg.agreement(),
            "critical_air_flow": {"drive_hz": hz, "q_c": pdg.critical_air_flow}}
    _write(args, cols, meta, "dynamics phase-diagram")
    print(f"simulation agrees with the linear criterion in {100 * pdg.agreement():.1f}% "
          "of the cells", file=sys.stderr)
    if args.plot:
        plt = _plt()
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        code = {"stick-slip": 0, "oscillating": 1, "steady": 2}
        Z = np.vectorize(code.get)(pdg.regime).T
        ax.pcolormesh(hz, air, Z, shading="nearest", cmap="RdYlGn", vmin=0, vmax=2)
        ok = np.isfinite(pdg.critical_air_flow)
        if ok.any():  # no legend entry for a line that is not drawn
            ax.plot(hz[ok], pdg.critical_air_flow[ok], "k-", lw=2, label="linear: Hopf")
        ax.set_xscale("log")
        ax.set_xlabel("motor rate (Hz)")
        ax.set_ylabel("air flow q / q_max")
        ax.set_title("red: stick-slip, yellow: oscillating, green: steady")
        ax.legend(loc="upper right")
        _save(fig, args.plot, args.force)
    return 0


def _run_step(args):
    from ..model.transient import step_response
    from .model import closure_from_args

    _check_outputs(args)
    closure = closure_from_args(args)
    r = step_response(closure, args.U1, args.U2, args.height, t_end=args.t_end, n=args.order,
                      heat_capacity=args.heat_capacity, compression=args.compression,
                      inner_radius=args.inner_radius)
    if not r.success:
        from ..errors import ConvergenceError
        raise ConvergenceError(r.message)
    cols = {"t": r.t.tolist(), "U": r.U.tolist(), "friction": r.friction.tolist(),
            "wall_temperature": r.wall_temperature.tolist(),
            "rest_temperature": r.rest_temperature.tolist(),
            "outside_validity": r.outside_validity.astype(int).tolist()}
    meta = {"parameters": {"U1": args.U1, "U2": args.U2, "height": args.height,
                           "t_end": args.t_end, "inner_radius": args.inner_radius,
                           "closure": closure.as_dict()}, **r.summary()}
    _write(args, cols, meta, "dynamics step", warnings=r.warnings)
    th = r.relaxation.get("friction", {}).get("theta", math.nan)
    print(f"relaxation time of the friction: {th:.4g} d/c (c = (P/(m rho0))^0.5)",
          file=sys.stderr)
    if args.plot:
        plt = _plt()
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
        ax[0].plot(r.t, r.friction)
        ax[0].axhline(r.steady.get("friction", math.nan), ls=":", c="k")
        ax[0].set_xscale("symlog", linthresh=1.0)
        ax[0].set_xlim(left=0.0)
        ax[0].set_xlabel("t (d/c)")
        ax[0].set_ylabel("sigma/P at the wall")
        bad = r.outside_validity
        if bad.any():
            from .model import _shade_outside
            _shade_outside(ax[0], r.t, bad)
            ax[0].legend(fontsize=7)
        for k in np.linspace(0, len(r.t) - 1, 6).astype(int):
            ax[1].plot(r.y, r.velocity[k], label=f"t = {r.t[k]:.3g}")
        ax[1].set_xlabel("y (d)")
        ax[1].set_ylabel("V (c)")
        ax[1].legend(fontsize=7)
        _save(fig, args.plot, args.force)
    return 0
