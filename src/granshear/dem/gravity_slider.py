r"""The spring-driven gravity cell as :mod:`granshear.dynamics`' spring-slider (issue 11).

A ``granshear dem gravity --drive spring`` run is a spring-slider: the moving wall (a
rigid body of glued grains, mass ``m_w``) is pulled along the flow by a spring of
stiffness ``k`` per unit wall area whose far end moves at ``V``, against the grains'
shear stress.  Per unit area ``A = lx h`` of the wall below the filled height (the
area the spring stiffness is given per), in the units of ``granshear.dynamics``
(stress in ``P``, speed in ``c = (P/rho)^{1/2}``, time in ``d/c``, length in ``d``):

.. math:: K = \frac{k d}{P},\qquad M = \frac{m_w/A}{\rho d},\qquad
          V_{dyn} = \frac{V}{c},\qquad \mu = \frac{F_{shear}}{A P}.

The pressure is the mean *normal stress of the grains on the moving wall*,
``P = F_normal/A`` (measured), so that the slider's friction ``mu`` is the wall
friction ``F_shear/F_normal`` that the flow-curve runs measure; ``rho`` is the
grains' solid density ``rho_s = 6/pi m/d^3`` (``granshear.dem.config.DENSITY``).

Effective gravity as air flow.  With the default stiffness (``k_n`` proportional to
``g_eff``, :attr:`GravityCellConfig.stiffness_value`) the cell is self-similar in
``g_eff``: every stress scales as ``g_eff`` and every time as ``g_eff^{-1/2}``, so a run
at ``g_eff`` is the run at ``g = 1`` with ``K -> K/g_eff`` and ``V -> V/g_eff^{1/2}`` and
the same ``M``: exactly :meth:`SpringSlider.at_pressure` with ``p = g_eff``.  The
reduced gravity is therefore the air flow ``q = 1 - g_eff`` of
:func:`granshear.dynamics.pressure_from_air_flow` (``q_max = 1``), and the slider of
:func:`cell_slider` is given at the reference pressure of ``g = 1``.

The grains' quasi-steady friction (:func:`fitted_friction`) is the power law
``mu = A U^a`` fitted to the speed-driven flow curve of the same cell
(``gravity_flow_curve.csv``), with a static threshold ``mu_s`` measured in the spring
runs: the spring friction that released their slips (:func:`signal_slips`), or the
largest spring force before the wall first reaches the drive speed over the mean normal
force (:func:`peak_friction`).  :func:`write_stick_slip_study` puts the runs, classified
from the wall's velocity, beside :func:`granshear.dynamics.phase_diagram` of that slider.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..dynamics import QuasiSteadyFriction, SpringSlider
from ..errors import InputDataError, InvalidParameterError
from ..io import read_sidecar
from ..measure.force import slip_runs
from .config import DENSITY
from .gravity import GravityCellConfig, build_gravity_packing

__all__ = ["wall_mass", "cell_slider", "fitted_friction", "peak_friction", "run_peak_friction",
           "signal_slips", "sensor_analysis", "stick_slip_row", "predict_stick_slip",
           "stick_slip_table", "write_stick_slip_study"]


def wall_mass(config: GravityCellConfig) -> float:
    """Mass of the moving wall's glued grains (``m``; a grain of diameter ``d`` has ``m = 1``).

    The packing is rebuilt from the config's seed (the wall grains are the same in
    every segment: the wall moves as one rigid body).
    """
    p = build_gravity_packing(config, np.random.default_rng(config.seed))
    wall = p.types == 2
    return float((p.diameters[wall] ** 3).sum())


def cell_slider(config: GravityCellConfig, normal_stress: float, *,
                reference_gravity: float = 1.0, mass: float | None = None,
                density: float = DENSITY) -> tuple[SpringSlider, dict]:
    """The spring-driven cell ``config`` as a :class:`~granshear.dynamics.SpringSlider`.

    Parameters
    ----------
    config : GravityCellConfig
        A planar cell with ``drive="spring"``.
    normal_stress : float
        Mean normal stress of the grains on the moving wall, ``F_normal/A``, measured at
        the config's own ``gravity`` (``m g/d^2``).
    reference_gravity : float
        Effective gravity of the reference pressure (default 1: the full weight).  The
        reference normal stress is ``normal_stress * reference_gravity / gravity``
        (self-similarity, see the module docstring).
    mass : float, optional
        Mass of the moving wall (``m``); default :func:`wall_mass`.
    density : float
        Density of the speed unit ``c = (P/density)^{1/2}`` (``m/d^3``; default the
        solid density ``6/pi``).

    Returns
    -------
    slider : SpringSlider
        ``K, M, V`` at the reference pressure (no bearing damping in the DEM).
    units : dict
        ``pressure`` (``m g/d^2``), ``speed`` (``c`` in ``(g d)^{1/2}``), ``time``
        (``d/c`` in ``(d/g)^{1/2}``), ``air_flow`` (``1 - gravity/reference_gravity``:
        ``slider.at_pressure(1 - air_flow)`` is the run at its own gravity),
        ``wall_mass``, ``wall_area``, ``self_similar`` (the stiffness scales with
        ``g_eff``, so the air-flow mapping is exact).
    """
    if config.drive != "spring":
        raise InvalidParameterError(f"config.drive is {config.drive!r}; the spring-slider "
                                    "mapping needs drive='spring'")
    for name, v in (("normal_stress", normal_stress), ("reference_gravity", reference_gravity),
                    ("density", density)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InvalidParameterError(f"{name} must be a positive number, got {v!r}")
    if reference_gravity < config.gravity:
        raise InvalidParameterError(f"reference_gravity {reference_gravity:g} is below the "
                                    f"run's gravity {config.gravity:g}: air flow only lowers "
                                    "the weight; use reference_gravity >= gravity")
    m_w = wall_mass(config) if mass is None else float(mass)
    if not m_w > 0:
        raise InvalidParameterError(f"mass must be > 0, got {mass!r}")
    area = config.wall_area
    p_ref = normal_stress * reference_gravity / config.gravity
    c = math.sqrt(p_ref / density)
    slider = SpringSlider(stiffness=config.spring_stiffness / p_ref,
                          mass=m_w / area / density, drive=config.drive_speed / c)
    units = {"pressure": p_ref, "speed": c, "time": 1.0 / c,
             "air_flow": 1.0 - config.gravity / reference_gravity,
             "wall_mass": m_w, "wall_area": area, "density": density,
             "self_similar": config.stiffness is None}
    return slider, units


def fitted_friction(U, friction, friction_err=None, *, speed_unit: float,
                    static_friction: float, span: float = 1.0,
                    nodes: int = 64) -> tuple[QuasiSteadyFriction, dict]:
    """The quasi-steady friction of the grains: a power law fitted to their flow curve.

    Parameters
    ----------
    U, friction, friction_err : array_like
        The speed-driven runs' wall speeds (``(g d)^{1/2}``), ``F_shear/F_normal`` and
        its error (weights of the fit; optional).
    speed_unit : float
        ``c`` of :func:`cell_slider` (``(g d)^{1/2}``): the table is in ``U/c``.
    static_friction : float
        The threshold ``mu_s`` the slider must exceed to slip from rest.
    span : float
        The power law is tabulated from ``min(U)/span`` to ``max(U)*span`` and held at
        its end values beyond (as :class:`QuasiSteadyFriction` does).  The default 1
        tabulates the measured range only: below the slowest run the friction is not
        measured, and extrapolating the power law (which falls to 0 as ``U -> 0``) would
        decide whether a decelerating wall can stop.

    Returns
    -------
    friction : QuasiSteadyFriction
    fit : dict
        ``exponent``, ``exponent_err``, ``prefactor`` (of ``mu = A U^a``, ``U`` in
        ``(g d)^{1/2}``) and the tabulated range.
    """
    from .study import fit_power_law

    U = np.asarray(U, float)
    mu = np.asarray(friction, float)
    if U.size < 2 or U.shape != mu.shape:
        raise InvalidParameterError("U and friction must be equal-length arrays of at least "
                                    f"2 runs, got {U.shape} and {mu.shape}")
    if not (math.isfinite(speed_unit) and speed_unit > 0):
        raise InvalidParameterError(f"speed_unit must be > 0, got {speed_unit!r}")
    a, a_err, A = fit_power_law(U, mu, friction_err)
    if not math.isfinite(a):
        raise InputDataError("the flow curve could not be fitted by a power law (need two "
                             "runs with positive speed and friction)")
    lnU = np.linspace(math.log(U.min() / span), math.log(U.max() * span), nodes)
    lnmu = math.log(A) + a * lnU
    table_lnU = lnU - math.log(speed_unit)
    fit = {"exponent": a, "exponent_err": a_err, "prefactor": A,
           "U_min": float(math.exp(lnU[0])), "U_max": float(math.exp(lnU[-1])),
           "static_friction": float(static_friction), "speed_unit": speed_unit,
           "law": "mu = prefactor * U**exponent, U in (g d)^1/2"}
    return QuasiSteadyFriction(table_lnU, lnmu, static_friction,
                               {"model": "DEM flow curve, power-law fit", **fit}), fit


def peak_friction(t, f_spring, f_normal, v_wall, drive: float) -> float:
    """The spring's largest force before the wall first reaches the drive speed, over the
    mean normal force of the same stretch (the static friction of the bed at rest).

    The normal force of one 0.1-long sample fluctuates by tens of percent, so the ratio is
    taken to the mean, not sample by sample.  NaN if the wall never reached ``drive``.
    """
    t, fs, fn, v = (np.asarray(a, float) for a in (t, f_spring, f_normal, v_wall))
    if not (t.size == fs.size == fn.size == v.size) or t.size < 2:
        raise InvalidParameterError("t, f_spring, f_normal and v_wall must be equal-length "
                                    "series of at least 2 samples")
    reached = np.flatnonzero(v >= drive)
    if not reached.size:
        return math.nan
    i = int(reached[0]) + 1
    return float(fs[:i].max() / fn[:i].mean())


def run_peak_friction(outdir) -> float:
    """:func:`peak_friction` of a finished spring run, from its first driven sample on."""
    from .gravity_run import WORK, read_gravity_series

    work = Path(outdir) / WORK
    try:
        state = json.loads((work / "state.json").read_text())
    except OSError as exc:
        raise InputDataError(f"cannot read {str(work / 'state.json')!r}: {exc}") from None
    cfg = GravityCellConfig.from_dict(state["config"])
    driven = [s for s in state["segments"] if s["kind"] in ("shear", "production")]
    if not driven:
        raise InputDataError(f"{str(outdir)!r} has no shear segment yet")
    # the driven segments joined: at slow drives the first release comes after the first
    series = [read_gravity_series(work / f"walls_{s['index']}.dat") for s in driven]
    s = {k: np.concatenate([x[k] for x in series]) for k in ("step", "f_spring", "f_normal",
                                                             "v_wall")}
    t = s["step"] * cfg.timestep
    return peak_friction(t, s["f_spring"], s["f_normal"], s["v_wall"], cfg.drive_speed)


def _stick_length(stuck, i):
    """Length of the stuck stretch ending at sample ``i``."""
    n = 0
    while i - n >= 0 and stuck[i - n]:
        n += 1
    return n


def signal_slips(t, v, stress, drive: float, *, zero_band: float = 0.02,
                 min_stick: int = 3) -> dict:
    """Slips of a sampled wall-velocity signal, by the stuck band of
    :func:`granshear.dynamics.classify_velocity`.

    The wall is stuck where ``|v| < zero_band * drive``; stuck stretches shorter than
    ``min_stick`` samples between moving ones are flicker and count as moving.  A slip is
    a moving stretch between two stuck ones (stretches touching the record's ends are
    incomplete) whose peak speed reaches ``drive`` (a slip catches up with the drive; a
    slower stretch is creep, not counted): :func:`granshear.measure.force.slip_runs`,
    the force channel's rule.  Per slip: its duration (stuck sample to stuck sample), the drop
    of ``stress`` over it, the time from its start to the next slip's, and the release
    stress (the largest ``stress`` from the previous slip's end to this slip's peak speed:
    the static threshold, reached while the wall creeps below the drive).  Returns
    ``count`` and the means and standard deviations (NaN when undefined), as
    :func:`granshear.dynamics.slip_statistics` does for the model's slider.
    """
    t, v, s = (np.asarray(a, float) for a in (t, v, stress))
    if not (t.size == v.size == s.size) or t.size < 8:
        raise InvalidParameterError("t, v and stress must be equal-length series of at least "
                                    "8 samples")
    if not (math.isfinite(drive) and drive > 0):
        raise InvalidParameterError(f"drive must be > 0, got {drive!r}")
    # nan, <= 0 or >= 1 counted 0 slips in silence (no sample stuck, or every one)
    if not (isinstance(zero_band, (int, float)) and 0 < zero_band < 1):
        raise InvalidParameterError(f"zero_band must be a fraction of the drive speed in "
                                    f"(0, 1), e.g. 0.02, got {zero_band!r}")
    if not (isinstance(min_stick, (int, np.integer)) and min_stick >= 1):
        raise InvalidParameterError(f"min_stick must be a whole number of samples >= 1, "
                                    f"got {min_stick!r}")
    stuck = np.abs(v) < zero_band * drive
    dur, drop, t0, rel = [], [], [], []
    prev_end = None
    for a, b in slip_runs(v, stuck, min_stick=min_stick, min_peak=drive):
        dur.append(t[b + 1] - t[a - 1])
        drop.append(s[a - 1] - s[b + 1])
        t0.append(t[a - 1])
        # the stress that released the slip: the largest from the end of the previous slip
        # (or the start of this stick) to this slip's peak speed; the spring keeps loading
        # while the wall creeps below the drive speed
        peak = a + int(np.argmax(np.abs(v[a:b + 1])))
        lo = prev_end if prev_end is not None else a - 1 - _stick_length(stuck, a - 1) + 1
        rel.append(float(s[max(0, lo):peak + 1].max()))
        prev_end = b + 1

    def ms(x):
        x = np.asarray(x, float)
        return (float(x.mean()) if x.size else math.nan,
                float(x.std(ddof=1)) if x.size > 1 else math.nan)

    out = {"count": len(dur)}
    for name, x in (("duration", dur), ("stress_drop", drop), ("recurrence", np.diff(t0)),
                    ("release", rel)):
        out[f"{name}_mean"], out[f"{name}_std"] = ms(x)
    return out


# ----------------------------------------------------------------- the study
def sensor_analysis(outdir, **options) -> dict:
    """The run's spring record through the experiment's force-channel analysis.

    :func:`granshear.measure.force.analyze_force` reads a spring deflection and the motor
    rate of a cylinder.  The planar cell is mapped onto it as a cylinder of circumference
    ``lx`` (radius ``R = lx/2 pi``) with the sensor at ``R``: deflection = the spring's
    stretch ``F_spring/(k A)``, motor rate ``V/lx``, filled height ``h``, spring constant
    ``k A``; then its stress is ``F_spring/A`` and its cylinder surface speed
    ``V - d(stretch)/dt``, exactly.  Returns its statistics with the stress drops also in
    units of the run's mean normal stress (``stress_drop_over_P``).  Times are in
    ``(d/g)^{1/2}`` and stresses in ``m g/d^2`` (the analysis labels them s and Pa).
    """
    from ..measure.force import analyze_force
    from .gravity_run import PROFILES, WALLS

    out = Path(outdir)
    side = read_sidecar(out / PROFILES, required=True, what="the run's sidecar")
    cfg = GravityCellConfig.from_dict(side["parameters"])
    w = pd.read_csv(out / WALLS)
    t = w["time"].to_numpy(float)
    k_total = cfg.spring_total
    stretch = w["f_spring"].to_numpy(float) / k_total
    R = cfg.lx_lattice / (2 * math.pi)
    res = analyze_force(t - t[0], stretch, motor_hz=cfg.drive_speed / cfg.lx_lattice,
                        filled_height_m=cfg.fill_height, spring_constant_N_m=k_total,
                        lever_arm_m=R, inner_radius_m=R, **options)
    st = res.statistics
    p = float(w["f_normal"].mean()) / cfg.wall_area
    drops = np.asarray(st["stress_drops_Pa"]["values"], float) / p
    return {"classification": res.classification, "sticking_fraction": st["sticking_fraction"],
            "slips": int(st["slip_durations_s"]["count"]),
            "slip_duration_mean": st["slip_durations_s"]["mean"],
            "slip_duration_std": st["slip_durations_s"]["std"],
            "stress_drop_over_P_mean": float(drops.mean()) if drops.size else None,
            "stress_drop_over_P_std": float(drops.std(ddof=1)) if drops.size > 1 else None,
            "recurrence_mean": st["recurrence_intervals_s"]["mean"],
            "recurrence_std": st["recurrence_intervals_s"]["std"],
            "velocity_noise_over_drive": st["velocity_noise_over_motor"],
            "window": st["window_samples"], "warnings": st["warnings"]}


def stick_slip_row(outdir) -> dict:
    """One spring run: its wall-velocity classification and slips, and the sensor analysis.

    The classification is :func:`granshear.dem.gravity_study.stick_slip_signal`; the
    slips come from :func:`signal_slips` (stress drops in units of the run's mean normal
    stress); the sensor analysis (:func:`sensor_analysis`, columns
    ``sensor_*``), the peak friction and the slider numbers."""
    from .gravity_run import PROFILES, WALLS
    from .gravity_study import stick_slip_signal

    out = Path(outdir)
    side = read_sidecar(out / PROFILES, required=True, what="the run's sidecar")
    cfg = GravityCellConfig.from_dict(side["parameters"])
    sig = stick_slip_signal(out)
    sen = sensor_analysis(out)
    w = pd.read_csv(out / WALLS)
    p = float(w["f_normal"].mean()) / cfg.wall_area
    slider, units = cell_slider(cfg, p)
    sl = signal_slips(w["time"], w["v_wall"], w["f_spring"] / cfg.wall_area / p,
                      cfg.drive_speed)
    own = slider.at_pressure(1.0 - units["air_flow"])
    return {"run": out.name, "drive_speed": cfg.drive_speed, "gravity": cfg.gravity,
            "spring_stiffness": cfg.spring_stiffness, "n_grains": cfg.n_grains,
            "lx": cfg.lx_lattice, "gap": cfg.gap, "fill_height": cfg.fill_height,
            "wall_mass": units["wall_mass"], "duration": sig["duration"],
            "drive_travel": cfg.drive_speed * sig["duration"],
            "regime": sig["regime"], "zero_fraction": sig["zero_fraction"],
            "next_band_fraction": sig["next_band_fraction"],
            "relative_std": sig["relative_std"], "v_mean": sig["v_mean"], "v_rms": sig["v_rms"],
            "spring_friction_mean": float(w["f_spring"].mean() / w["f_normal"].mean()),
            "spring_friction_rms": float(w["f_spring"].std() / w["f_normal"].mean()),
            "slips": sl["count"], "slip_duration_mean": sl["duration_mean"],
            "slip_duration_std": sl["duration_std"],
            "stress_drop_over_P_mean": sl["stress_drop_mean"],
            "stress_drop_over_P_std": sl["stress_drop_std"],
            "recurrence_mean": sl["recurrence_mean"], "recurrence_std": sl["recurrence_std"],
            "release_friction_mean": sl["release_mean"],
            "release_friction_std": sl["release_std"],
            "sensor_classification": sen["classification"],
            "sensor_sticking_fraction": sen["sticking_fraction"], "sensor_slips": sen["slips"],
            "sensor_slip_duration_mean": sen["slip_duration_mean"],
            "sensor_stress_drop_over_P_mean": sen["stress_drop_over_P_mean"],
            "sensor_recurrence_mean": sen["recurrence_mean"],
            "sensor_velocity_noise_over_drive": sen["velocity_noise_over_drive"],
            "normal_stress": p, "normal_stress_over_gravity": p / cfg.gravity,
            "peak_friction": run_peak_friction(out),
            "K_dyn": own.stiffness, "M_dyn": own.mass, "V_dyn": own.drive,
            "period_dyn": own.period, "period": own.period * units["time"] / cfg.gravity**0.5,
            "wallclock_s": sig["wallclock_s"]}


def predict_stick_slip(table: pd.DataFrame, flow_curve: pd.DataFrame, *,
                       static_friction: float | None = None, cycles: int = 10,
                       drives=None):
    """``granshear.dynamics.phase_diagram`` for the spring runs of ``table``, with the
    closure fitted to the grains.

    The slider is :func:`cell_slider` at ``g = 1`` with the reference normal stress the
    mean of the runs' ``normal_stress_over_gravity``; the friction :func:`fitted_friction`
    of the flow-curve table (``U``, ``friction``, ``friction_err_blocks``) with the static
    threshold ``static_friction`` (default: the mean ``release_friction_mean`` of the runs
    that slipped, the spring friction at the slips' onsets; ``peak_friction`` if none did).
    Returns
    ``(PhaseDiagram, info)``; the diagram's axes are the table's drive speeds (or
    ``drives``, in ``(g d)^{1/2}``), converted to ``c``, and air flows ``1 - g_eff``.
    """
    from ..dynamics import phase_diagram

    if not len(table):
        raise InvalidParameterError("table holds no spring runs")
    p_ref = float(table["normal_stress_over_gravity"].mean())
    # the static threshold: the spring friction that released the slips (mean over the
    # runs that slipped), else the peak friction before the wall first reached the drive
    rel = table["release_friction_mean"].to_numpy(float) if "release_friction_mean" in table \
        else np.full(len(table), np.nan)
    source = "release_friction_mean" if np.isfinite(rel).any() else "peak_friction"
    vals = rel if source == "release_friction_mean" else table["peak_friction"].to_numpy(float)
    mus = float(np.nanmean(vals)) if static_friction is None else float(static_friction)
    for col in ("lx", "gap", "fill_height", "spring_stiffness", "wall_mass"):
        if table[col].nunique() != 1:
            raise InvalidParameterError(f"the runs differ in {col}: one diagram needs one cell "
                                        "and one spring stiffness")
    first = table.iloc[0]
    cfg = GravityCellConfig(lx=float(first["lx"]), gap=float(first["gap"]),
                            fill_height=float(first["fill_height"]), drive="spring",
                            spring_stiffness=float(first["spring_stiffness"]),
                            drive_speed=float(first["drive_speed"]))
    slider, units = cell_slider(cfg, p_ref, mass=float(first["wall_mass"]))
    err = flow_curve["friction_err_blocks"] if "friction_err_blocks" in flow_curve else None
    fric, fit = fitted_friction(flow_curve["U"], flow_curve["friction"], err,
                                speed_unit=units["speed"], static_friction=mus)
    drives = np.sort(table["drive_speed"].unique() if drives is None
                     else np.asarray(drives, float))
    gravs = np.sort(table["gravity"].unique())[::-1]
    pd_ = phase_diagram(slider, fric, drives / units["speed"], 1.0 - gravs, cycles=cycles)
    info = {"slider_at_g1": {"stiffness": slider.stiffness, "mass": slider.mass,
                             "period": slider.period},
            "units_at_g1": units, "friction_fit": fit,
            "static_friction_runs": {"used": mus, "source": source if static_friction is None
                                     else "given", "mean": float(np.nanmean(vals)),
                                     "min": float(np.nanmin(vals)),
                                     "max": float(np.nanmax(vals)),
                                     "runs": int(np.isfinite(vals).sum())},
            "drive_speeds": drives.tolist(), "gravities": gravs.tolist()}
    return pd_, info


def stick_slip_table(dirs, flow_curve: pd.DataFrame, **predict) -> tuple[pd.DataFrame, dict]:
    """Rows of :func:`stick_slip_row` with the prediction of :func:`predict_stick_slip`
    beside each (``predicted_regime``, ``linear_stable``, ``predicted_stress_mean``)."""
    t = pd.DataFrame([stick_slip_row(d) for d in dirs])
    t = t.sort_values(["gravity", "drive_speed"], ascending=[False, True], ignore_index=True)
    dia, info = predict_stick_slip(t, flow_curve, **predict)
    c = info["units_at_g1"]["speed"]
    pred = {(round(r["drive"] * c, 9), round(1.0 - r["air_flow"], 9)): r for r in dia.rows()}
    keys = [(round(v, 9), round(g, 9)) for v, g in zip(t["drive_speed"], t["gravity"])]
    t["predicted_regime"] = [pred[k]["regime"] for k in keys]
    t["linear_stable"] = [pred[k]["linear_stable"] for k in keys]
    t["predicted_spring_friction"] = [pred[k]["stress_mean"] / (1.0 - pred[k]["air_flow"])
                                      for k in keys]
    info["agreement"] = float(np.mean([
        (a == "stick-slip") == (b == "stick-slip")
        for a, b in zip(t["regime"], t["predicted_regime"])]))
    return t, info


def write_stick_slip_study(dirs, flow_curve_csv, outdir, *, force: bool = True,
                           name: str = "gravity_stick_slip.csv") -> dict:
    """Write ``gravity_stick_slip.csv`` (one row per spring run, measured and predicted)
    with its sidecar (the mapping, the fitted friction, the agreement, the predicted
    regimes on a finer grid of drive speeds), and ``gravity_stick_slip_series.csv``: the
    runs' production wall signals (time, wall velocity, spring and normal forces)."""
    from ..io import atomic_output, write_sidecar

    fc = pd.read_csv(flow_curve_csv)
    t, info = stick_slip_table(dirs, fc)
    # the same prediction with the other estimate of the static threshold (the peak
    # friction before the wall first reaches the drive), to show how much it decides
    alt, alt_info = predict_stick_slip(t, fc,
                                       static_friction=float(np.nanmean(t["peak_friction"])))
    ca = alt_info["units_at_g1"]["speed"]
    apred = {(round(r["drive"] * ca, 9), round(1.0 - r["air_flow"], 9)): r["regime"]
             for r in alt.rows()}
    t["predicted_regime_peak"] = [apred[(round(v, 9), round(g, 9))]
                                  for v, g in zip(t["drive_speed"], t["gravity"])]
    info["agreement_peak"] = float(np.mean([
        (a == "stick-slip") == (b == "stick-slip")
        for a, b in zip(t["regime"], t["predicted_regime_peak"])]))
    info["static_friction_peak"] = float(np.nanmean(t["peak_friction"]))
    # the predicted boundary on a finer grid of drive speeds (same slider and friction)
    fine = np.geomspace(0.01, 1.0, 13)
    dia, _ = predict_stick_slip(t, fc, drives=fine)
    c = info["units_at_g1"]["speed"]
    info["predicted_fine"] = {
        f"{1 - q:g}": {f"{V * c:.4g}": str(dia.regime[i, j]) for i, V in enumerate(dia.drive)}
        for j, q in enumerate(dia.air_flow)}
    Path(outdir).mkdir(parents=True, exist_ok=True)
    path = Path(outdir) / name
    with atomic_output(path, force=force, name=name) as fh:
        t.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(path, command="granshear.dem.gravity_slider.write_stick_slip_study",
                  parameters={"runs": [str(d) for d in dirs], "flow_curve": str(flow_curve_csv)},
                  diagnostics={**info, "units": {
                      "drive_speed": "(g d)^1/2", "spring_stiffness": "m g/d^3 (per wall area)",
                      "times": "(d/g)^1/2", "normal_stress": "m g/d^2",
                      "K_dyn, M_dyn, V_dyn, period_dyn": "granshear.dynamics units at the "
                      "run's own pressure"}}, force=force)
    # the wall's signal itself (what the classifiers read; 0.1 (d/g)^1/2 samples)
    from .gravity_run import WALLS

    series = pd.concat([pd.read_csv(Path(d) / WALLS, usecols=["time", "v_wall", "f_spring",
                                                             "f_normal"]).assign(run=Path(d).name)
                        for d in dirs], ignore_index=True)
    sname = name.replace(".csv", "_series.csv")
    with atomic_output(Path(outdir) / sname, force=force, name=sname) as fh:
        series[["run", "time", "v_wall", "f_spring", "f_normal"]].to_csv(
            fh, index=False, float_format="%.5g")
    write_sidecar(Path(outdir) / sname, command="granshear.dem.gravity_slider."
                  "write_stick_slip_study", parameters={"runs": [str(d) for d in dirs]},
                  diagnostics={"units": {"time": "(d/g)^1/2", "v_wall": "(g d)^1/2",
                                         "f_spring, f_normal": "m g"},
                               "note": "production segment of each spring run"}, force=force)
    return {name: len(t), sname: len(series)}
