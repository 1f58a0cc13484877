r"""The force channel: spring deflection -> shear stress; stick-slip vs steady sliding.

The inner cylinder is driven by the motor through a flexible spring
(:math:`k = 220` N/m); a capacitive sensor fixed to the motor shaft reads the
spring's bending :math:`x` at :math:`r_s = 4.2` mm from the shaft (Bocquet et
al. 2001, Sec. III).

Lever-arm assumption
--------------------
We take the spring force :math:`F = k x` to act at the sensor radius, i.e. the
sensor reads the relative displacement of motor and cylinder at the point
where the force is transmitted.  Then

.. math:: \Gamma = k x r_s, \qquad \theta_c = \theta_m - x / r_s,

(small deflections), and the shear stress on the sheared cylinder surface
(lateral area :math:`2\pi R h`, lever arm :math:`R`) is

.. math:: \sigma = \frac{\Gamma}{2 \pi R^2 h}.

If the force acts at another radius :math:`r_F` (calibration of the spring
constant at the sensor makes this moot: ``k`` is then the stiffness *seen at
the sensor*), pass ``lever_arm=r_F``; torque and rotation both use it.

Stick-slip detection
--------------------
The cylinder's angular velocity :math:`\omega = 2\pi f_m - \dot x / r_s`
comes from a Savitzky-Golay derivative of :math:`x`.  The sensor noise
:math:`\sigma_x` is estimated from the high-frequency part of the signal,
the median absolute second difference (``1.4826 MAD(Δ²x)/sqrt(6)``, which
the smooth signal hardly touches), and propagated exactly through the filter
to the velocity noise :math:`\sigma_\omega`.  The cylinder sticks when
:math:`|\omega| < k_\sigma \sigma_\omega` (``k_sigma = 3``); the motion is
classified as **stick-slip** when the sticking fraction (a peak at
:math:`v = 0` in the velocity distribution) is at least
``stick_threshold = 0.1``, **steady sliding** otherwise, and **unresolved**
when the noise band :math:`k_\sigma \sigma_\omega` exceeds half the motor
speed (v = 0 cannot be told from the motor speed; smooth more).

A slip event (:func:`slip_runs`) is a moving stretch between two sticks; a stick
shorter than the filter window between moving samples is flicker (it does not split
a slip: without the rule each of the 5 stored ``granshear dem gravity`` spring runs
with slips counts more, 13 events instead of 10 in one), and a moving stretch whose
peak stays below twice the band is noise or creep (3 sigma lifts it above the band).
The event reported is the stretch above the band around its peak speed, so of a slip
split by flicker only its faster part is timed.

Public API
----------
stress_from_displacement, cylinder_velocity, sensor_noise, slip_runs,
analyze_force -> ForceResult, synthetic_sensor_signal -> (DataFrame, truth)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy.signal import savgol_coeffs, savgol_filter

from ..errors import InputDataError, InvalidParameterError
from ..units import GLASS_BEADS, LABORATORY_RANGES, require_in_range, require_positive

__all__ = ["ForceResult", "analyze_force", "cylinder_velocity", "sensor_noise", "slip_runs",
           "stress_from_displacement", "synthetic_sensor_signal"]

_POLYORDER = 2


def stress_from_displacement(x_m, *, filled_height_m, spring_constant_N_m=GLASS_BEADS
                             .spring_constant_N_m, lever_arm_m=GLASS_BEADS.sensor_radius_m,
                             inner_radius_m=GLASS_BEADS.inner_radius_m):
    """Shear stress (Pa) on the inner cylinder from the spring deflection ``x_m`` (m).

    ``sigma = k x r / (2 pi R^2 h)``; see the module docstring for the lever arm.
    """
    k = require_in_range(spring_constant_N_m, "spring_constant_N_m", "N/m",
                         "set --spring-constant (N/m)")
    r = require_in_range(lever_arm_m, "lever_arm_m", "m", "set --sensor-radius (mm)")
    R = require_in_range(inner_radius_m, "inner_radius_m", "m", "set --inner-radius (mm)")
    h = require_in_range(filled_height_m, "filled_height_m", "m", "give the filled "
                         "height (--filled-height, mm)")
    factor = k * r / (2 * math.pi * R**2 * h)
    with np.errstate(over="ignore", under="ignore"):
        stress = np.asarray(x_m, dtype=float) * factor
    if not (np.all(np.isfinite(stress)) and factor >= _MIN_FACTOR):
        msg = (f"the stress k x r / (2 pi R^2 h) is not representable for k = {k:g} N/m, "
               f"r = {r:g} m, R = {R:g} m, h = {h:g} m (factor {factor:.3g} Pa/m); check the "
               "units of --spring-constant, --sensor-radius, --inner-radius, --filled-height")
        raise InvalidParameterError(msg)
    return stress


#: largest accepted displacement (m): the longest laboratory length of
#: :data:`granshear.units.LABORATORY_RANGES`, as for every apparatus number here
_MAX_LENGTH_M = LABORATORY_RANGES["m"][1]
#: relative resolution of a deflection record (of its largest |x|): a noise estimate below
#: it is rounding, not sensor noise (a 24-bit converter resolves 6e-8 of its range)
_RESOLUTION = 1e-10
#: smallest stress per metre of deflection (Pa/m) kept: below it the stresses are
#: subnormal floats that have lost their digits
_MIN_FACTOR = 1e-200


def _check_window(window, n):
    w = int(window)
    if w < 2 * _POLYORDER + 1 or w % 2 == 0:
        msg = f"window must be an odd number of samples >= {2 * _POLYORDER + 1}, got {window!r}"
        raise InvalidParameterError(msg)
    if w > n:
        msg = f"window ({w} samples) is longer than the record ({n} samples)"
        raise InvalidParameterError(msg)
    return w


def _derivative_gain(window):
    """||h||_2 of the Savitzky-Golay first-derivative filter (per sample)."""
    return float(np.sqrt(np.sum(savgol_coeffs(window, _POLYORDER, deriv=1) ** 2)))


def sensor_noise(x):
    """White-noise level of a signal from its high-frequency part (same unit as ``x``).

    ``1.4826 * MAD(second differences) / sqrt(6)``: for white noise of RMS
    sigma the second difference has RMS ``sqrt(6) sigma``; a smooth signal
    adds only its curvature, and the median ignores the few samples where
    it is large (slip onsets).
    """
    x = np.asarray(x, dtype=float)
    if x.size < 5:
        msg = "at least 5 samples are needed to estimate the sensor noise"
        raise InputDataError(msg)
    d2 = np.diff(x, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6))


def cylinder_velocity(x_m, dt, *, motor_hz, window, lever_arm_m=GLASS_BEADS.sensor_radius_m):
    """Angular velocity of the cylinder (rad/s): ``2 pi f_m - dx/dt / r``, smoothed."""
    x = np.asarray(x_m, dtype=float)
    w = _check_window(window, x.size)
    xdot = savgol_filter(x, w, _POLYORDER, deriv=1, delta=dt, mode="interp")
    return 2 * math.pi * motor_hz - xdot / lever_arm_m


@dataclass
class ForceResult:
    """Stress time series, cylinder velocity, classification and slip statistics.

    Attributes
    ----------
    table : pandas.DataFrame
        ``time_s``, ``displacement_m``, ``stress_Pa``, ``cylinder_velocity_rad_s``,
        ``velocity_over_motor`` (1 = the motor's rate), ``stuck`` (bool).
    classification : str
        ``"stick-slip"``, ``"steady sliding"`` or ``"unresolved"``.
    events : pandas.DataFrame
        One row per complete slip: ``start_s``, ``end_s``, ``duration_s``,
        ``stress_drop_Pa``, ``peak_velocity_over_motor``.
    statistics : dict
        Sticking fraction, noise levels, thresholds, event statistics (mean,
        std and lists of durations, stress drops, recurrence intervals),
        velocity histogram, warnings.
    """

    table: pd.DataFrame
    classification: str
    events: pd.DataFrame
    statistics: dict[str, Any] = field(default_factory=dict)

    @property
    def warnings(self) -> list[str]:
        return self.statistics.get("warnings", [])


def _runs(mask):
    """(start, end_inclusive) index pairs of the True runs of a boolean array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1


def slip_runs(speed, stuck, *, min_stick, min_peak):
    """The slips of a sampled velocity: its moving stretches between two sticks, without flicker.

    One rule for the force channel (:func:`analyze_force`) and the simulated wall
    (:func:`granshear.dem.gravity_slider.signal_slips`).

    Parameters
    ----------
    speed : array_like, shape (n,)
        Velocity samples (any unit: only ``|speed|`` is compared with ``min_peak``).
    stuck : array_like of bool, shape (n,)
        Where the velocity is inside the stuck band.
    min_stick : int
        Stuck stretches shorter than this (samples) with moving samples on both sides are
        flicker (a dip the velocity filter cannot resolve) and count as moving, so that
        they do not split a slip in two; a stuck stretch touching either end of the
        record is kept (its length is not known).
    min_peak : float
        Moving stretches whose peak ``|speed|`` stays below it are noise or creep, not
        slips.

    Returns
    -------
    list of (int, int)
        First and last sample of each slip, in order.  Stretches touching either end of
        the record are incomplete and left out.
    """
    v = np.abs(np.asarray(speed, dtype=float))
    moving = ~np.asarray(stuck, dtype=bool)
    n = moving.size
    for a, b in zip(*_runs(~moving)):
        if b - a + 1 < min_stick and a > 0 and b < n - 1:
            moving[a:b + 1] = True
    return [(int(a), int(b)) for a, b in zip(*_runs(moving))
            if a > 0 and b < n - 1 and v[a:b + 1].max() >= min_peak]


def _summary(values):
    v = np.asarray(values, dtype=float)
    return {"count": int(v.size), "mean": float(v.mean()) if v.size else None,
            "std": float(v.std(ddof=1)) if v.size > 1 else None, "values": v.tolist()}


def analyze_force(time_s, displacement_m, *, motor_hz, filled_height_m,
                  spring_constant_N_m=GLASS_BEADS.spring_constant_N_m,
                  lever_arm_m=GLASS_BEADS.sensor_radius_m,
                  inner_radius_m=GLASS_BEADS.inner_radius_m, window=None, k_sigma=3.0,
                  stick_threshold=0.1, max_noise_over_motor=0.1) -> ForceResult:
    """Stress, cylinder velocity, stick-slip classification and slip statistics.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Sample times (s), uniformly spaced.
    displacement_m : array_like, shape (n,)
        Spring deflection read by the sensor (m).
    motor_hz : float
        Motor rotation rate (Hz).
    filled_height_m : float
        Height of the granular column on the cylinder (m).
    window : int or None
        Savitzky-Golay window (odd, samples); default: the smallest window
        that brings the velocity noise below ``max_noise_over_motor`` times
        the motor's angular speed.
    k_sigma : float
        The cylinder is stuck when ``|omega| < k_sigma * sigma_omega``.
    stick_threshold : float
        Sticking fraction at and above which the motion is stick-slip.

    Returns
    -------
    ForceResult
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(displacement_m, dtype=float)
    if t.ndim != 1 or t.shape != x.shape:
        msg = f"time and displacement must be 1-D of equal length, got {t.shape} and {x.shape}"
        raise InputDataError(msg)
    if t.size < 20:
        msg = f"the sensor record has {t.size} samples; at least 20 are needed"
        raise InputDataError(msg)
    for name, a in (("time", t), ("displacement", x)):
        bad = ~np.isfinite(a)
        if bad.any():
            msg = (f"sensor column {name!r} has {int(bad.sum())} NaN/inf value(s) (first at row "
                   f"{int(np.flatnonzero(bad)[0])}); remove or interpolate them first")
            raise InputDataError(msg)
    big = np.abs(x) > _MAX_LENGTH_M
    if big.any():
        msg = (f"sensor displacement reaches {float(np.abs(x).max()):.3g} m (row "
               f"{int(np.flatnonzero(big)[0])}), beyond {_MAX_LENGTH_M:g} m; check its unit "
               "(--units, or the column name's suffix)")
        raise InputDataError(msg)
    dts = np.diff(t)
    dt = float(np.median(dts))
    if not dt > 0 or np.any(np.abs(dts - dt) > 1e-3 * dt):
        msg = ("sensor samples must be uniformly spaced in increasing time (max deviation "
               f"{float(np.max(np.abs(dts - dt))):.3g} s from dt = {dt:.3g} s); resample first")
        raise InputDataError(msg)
    f_m = require_in_range(motor_hz, "motor_hz", "Hz", "give the motor rate in Hz (--motor-hz)")
    r = require_positive(lever_arm_m, "lever_arm_m")
    k_sigma = require_positive(k_sigma, "k_sigma", "a multiple of the velocity noise, e.g. 3")
    try:
        stick_threshold = float(stick_threshold)
    except (TypeError, ValueError):
        stick_threshold = math.nan
    if not 0 < stick_threshold < 1:
        msg = (f"stick_threshold must be a fraction of the time in (0, 1), got "
               f"{stick_threshold!r}; e.g. 0.1")
        raise InvalidParameterError(msg)
    warnings: list[str] = []
    stress = stress_from_displacement(x, filled_height_m=filled_height_m,
                                      spring_constant_N_m=spring_constant_N_m, lever_arm_m=r,
                                      inner_radius_m=inner_radius_m)
    omega_m = 2 * math.pi * f_m
    sig_x = sensor_noise(x)
    floor = _RESOLUTION * float(np.max(np.abs(x)))
    if sig_x < floor:
        # a noise-free record (simulated, or smoothed upstream): the estimate is the
        # arithmetic's rounding, and a stuck band that narrow splits every stick into
        # flicker (a clean 13-slip record gave 156 slips and a sticking fraction 0.32)
        warnings.append(f"the record's noise ({sig_x:.3g} m) is below {_RESOLUTION:g} of its "
                        f"largest deflection: taken as {floor:.3g} m (the resolution floor) "
                        "for the stuck band")
        sig_x = floor
    if window is None:
        window = 2 * _POLYORDER + 1
        limit = max(window, (t.size // 20) | 1)
        while (sig_x * _derivative_gain(window) / dt / r / omega_m > max_noise_over_motor
               and window + 2 <= limit):
            window += 2
    window = _check_window(window, t.size)
    sig_w = sig_x * _derivative_gain(window) / dt / r
    omega = cylinder_velocity(x, dt, motor_hz=f_m, window=window, lever_arm_m=r)
    u = omega / omega_m
    band = k_sigma * sig_w / omega_m
    stuck = np.abs(u) < band
    frac = float(stuck.mean())
    if band > 0.5:
        cls = "unresolved"
        warnings.append(f"velocity noise band +-{band:.2f} x motor speed: v = 0 cannot be told "
                        "from the motor speed; use a larger --window or a less noisy record")
    elif frac >= stick_threshold:
        cls = "stick-slip"
    else:
        cls = "steady sliding"

    # slip events: moving runs between sticks, without the filter's flicker
    slips = slip_runs(u, stuck, min_stick=window, min_peak=2 * band)
    smooth = savgol_filter(stress, window, _POLYORDER, mode="interp")
    rows = []
    for a, b in slips:
        # the slip proper: the contiguous stretch above the noise band around the peak
        p = a + int(np.argmax(np.abs(u[a:b + 1])))
        run_back = np.flatnonzero(stuck[a:p + 1][::-1])
        a = p - int(run_back[0]) + 1 if run_back.size else a
        run_fwd = np.flatnonzero(stuck[p:b + 1])
        b = p + int(run_fwd[0]) - 1 if run_fwd.size else b
        lo, hi = max(0, a - window), min(stuck.size, b + window + 1)
        rows.append({"start_s": t[a], "end_s": t[b], "duration_s": t[b] - t[a] + dt,
                     "stress_drop_Pa": float(smooth[lo:a + 1].max() - smooth[b:hi].min()),
                     "peak_velocity_over_motor": float(u[a:b + 1].max())})
    events = pd.DataFrame(rows, columns=["start_s", "end_s", "duration_s", "stress_drop_Pa",
                                         "peak_velocity_over_motor"])
    if cls != "stick-slip" and len(events):
        warnings.append(f"{len(events)} slip-like event(s) found although the motion is "
                        f"classified {cls!r}")
    hist_edges = np.linspace(min(-1.0, float(u.min())), max(2.0, float(np.quantile(u, 0.999))),
                             61)
    hist = np.histogram(u, bins=hist_edges)[0]
    stats = {
        "classification": cls,
        "sticking_fraction": frac,
        "stick_threshold": stick_threshold,
        "k_sigma": k_sigma,
        "sensor_noise_m": sig_x,
        "velocity_noise_rad_s": sig_w,
        "velocity_noise_over_motor": sig_w / omega_m,
        "window_samples": int(window),
        "window_s": window * dt,
        "sample_interval_s": dt,
        "motor_rad_s": omega_m,
        "mean_stress_Pa": float(stress.mean()),
        "stress_std_Pa": float(stress.std()),
        "mean_velocity_over_motor": float(u.mean()),
        "slip_durations_s": _summary(events["duration_s"]),
        "stress_drops_Pa": _summary(events["stress_drop_Pa"]),
        "recurrence_intervals_s": _summary(np.diff(events["start_s"])),
        "velocity_histogram": {"edges_over_motor": hist_edges.tolist(), "counts": hist.tolist()},
        "parameters": {"spring_constant_N_m": spring_constant_N_m, "lever_arm_m": r,
                       "inner_radius_m": inner_radius_m, "filled_height_m": filled_height_m,
                       "motor_hz": f_m},
        "warnings": warnings,
    }
    table = pd.DataFrame({"time_s": t, "displacement_m": x, "stress_Pa": stress,
                          "cylinder_velocity_rad_s": omega, "velocity_over_motor": u,
                          "stuck": stuck})
    return ForceResult(table=table, classification=cls, events=events, statistics=stats)


# --------------------------------------------------------------------------- synthetic

def synthetic_sensor_signal(kind="stick-slip", *, duration_s=30.0, sample_hz=1000.0,
                            motor_hz=0.05, lever_arm_m=GLASS_BEADS.sensor_radius_m,
                            spring_constant_N_m=GLASS_BEADS.spring_constant_N_m,
                            mass_kg=0.05, static_N=0.5, kinetic_N=0.3, v_c_m_s=5e-3,
                            viscous_N_s_m=400.0, force_noise_N=0.0, sensor_noise_m=2e-6,
                            substeps=10, rng=None):
    """Sensor record of a spring-slider with known slip events.

    The cylinder, seen at the lever arm (coordinate ``u = r theta_c``,
    effective mass ``mass_kg``), is pulled by the spring ``k (u_m - u)``
    whose motor end moves at ``2 pi f_m r``.  ``kind="stick-slip"``: static
    friction ``static_N`` holds it until the spring exceeds it; sliding
    friction weakens with velocity, ``F = kinetic + (static - kinetic)
    exp(-v / v_c)``; it sticks again when its velocity returns to zero.
    ``kind="steady"``: velocity-strengthening friction ``kinetic + viscous *
    v`` (overdamped steady sliding), plus a random force ``force_noise_N``.
    Gaussian sensor noise ``sensor_noise_m`` is added to the deflection.

    Returns
    -------
    signal : pandas.DataFrame
        ``time`` (s), ``displacement_mm``.
    truth : dict
        ``events`` (DataFrame of ``start_s``, ``end_s``, ``duration_s``,
        ``stress_drop_N`` as spring-force drop), ``x_true_m``, parameters.
    """
    if kind not in ("stick-slip", "steady"):
        msg = f"kind must be 'stick-slip' or 'steady', got {kind!r}"
        raise InvalidParameterError(msg)
    rng = np.random.default_rng(rng)
    n = int(round(duration_s * sample_hz))
    dt = 1.0 / sample_hz / substeps
    vd = 2 * math.pi * motor_hz * lever_arm_m
    k, m = spring_constant_N_m, mass_kg
    u = v = 0.0
    if kind == "steady":  # start in the steady state
        u = -(kinetic_N + viscous_N_s_m * vd) / k
        v = vd
    stuck = kind == "stick-slip"
    xs = np.empty(n)
    events = []
    t_start = None
    f_start = 0.0
    noise = (force_noise_N * rng.standard_normal((n, substeps)) if force_noise_N > 0 else None)
    for i in range(n):
        for j in range(substeps):
            time = (i * substeps + j) * dt
            spring = k * (vd * time - u)
            if stuck:
                if spring > static_N:
                    stuck = False
                    t_start, f_start = time, spring
                else:
                    continue
            if kind == "stick-slip":
                fric = kinetic_N + (static_N - kinetic_N) * math.exp(-abs(v) / v_c_m_s)
            else:
                fric = kinetic_N + viscous_N_s_m * v
            force = spring - fric * (1.0 if v >= 0 else -1.0 if kind == "stick-slip" else 1.0)
            if noise is not None:
                force += noise[i, j]
            v_new = v + force / m * dt
            if kind == "stick-slip" and v_new <= 0 and v > 0:
                u += v * dt * 0.5
                v = 0.0
                stuck = True
                spring_end = k * (vd * (time + dt) - u)
                events.append({"start_s": t_start, "end_s": time + dt,
                               "duration_s": time + dt - t_start,
                               "stress_drop_N": f_start - spring_end})
                continue
            u += 0.5 * (v + v_new) * dt
            v = v_new
        xs[i] = vd * (i * substeps + substeps - 1) * dt - u  # deflection at the sample
    x_true = xs
    x_meas = x_true + sensor_noise_m * rng.standard_normal(n)
    times = np.arange(n) / sample_hz + (substeps - 1) * dt
    signal = pd.DataFrame({"time": times, "displacement_mm": x_meas * 1e3})
    truth = {"events": pd.DataFrame(events, columns=["start_s", "end_s", "duration_s",
                                                     "stress_drop_N"]),
             "x_true_m": x_true, "kind": kind, "motor_hz": motor_hz, "lever_arm_m": lever_arm_m,
             "spring_constant_N_m": k, "sensor_noise_m": sensor_noise_m, "drive_m_s": vd}
    return signal, truth
