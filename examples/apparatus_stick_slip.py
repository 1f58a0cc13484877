"""The experiment's cylinder on its spring, in model units (issue 5).

Run: ``python examples/apparatus_stick_slip.py`` (about 20 s).  Prints markdown tables:
the apparatus in grain units, the quasi-steady stability of steady sliding at the motor
rates of the paper, simulated runs, the memory of the flow against the slip time, and the
critical air flow against the drive rate.

Assumptions (granshear.units.DriveTrain): cylinder inertia 1e-3 kg m^2, spring force at
the sensor radius (4.2 mm), pressure lithostatic at half the filled height (225 Pa),
default closure (beta = 1.75, ell = 6 d), semi-infinite flow curve, mu_s = mu_ss(1e-3 c).
"""

import math

import numpy as np

from granshear.dynamics import (
    QuasiSteadyFriction,
    SpringSlider,
    critical_air_flow,
    critical_stiffness_coupled,
    linear_stability_coupled,
    linear_stability_quasi_steady,
    phase_diagram,
    simulate_quasi_steady,
)
from granshear.model import Closure
from granshear.model.transient import TransientModel
from granshear.units import GLASS_BEADS, DriveTrain

RATES_HZ = (0.001, 0.01, 0.1, 1.0)


def main():
    c = Closure()
    fr = QuasiSteadyFriction.from_model(c)
    gap = TransientModel(c, GLASS_BEADS.gap_d, n=32)
    s, u = SpringSlider.from_apparatus(c, 0.01)
    P, cu, tu, A = u["pressure_Pa"], u["speed_unit_m_s"], u["time_unit_s"], u["area_m2"]
    R = GLASS_BEADS.inner_radius_m
    print("## Apparatus in grain units\n")
    print(f"P = {P:.4g} Pa, c = {cu:.4g} m/s, d/c = {1e3 * tu:.4g} ms, sheared area "
          f"{1e4 * A:.4g} cm^2, gap {GLASS_BEADS.gap_d:.4g} d; K = {s.stiffness:.4g}, "
          f"M = {s.mass:.4g}; natural period {s.period:.4g} d/c = {s.period * tu:.4g} s; "
          f"mu_s = {fr.static_friction:.4g}\n")

    print("## Steady sliding at the motor rates (no air, no bearing damping)\n")
    print("| motor Hz | V/c | mu_ss(V) | dmu/dU | level (a) | Gamma needed | bearing "
          "damping needed (N m s) | theta (d/c) | slip time (d/c) | K_c level (b) | "
          "K_c one-time | simulated (a) | stress drop / P | recurrence (s) |")
    print("|" + "---|" * 14)
    for hz in RATES_HZ:
        sl, _ = SpringSlider.from_apparatus(c, hz)
        lin = linear_stability_quasi_steady(sl, fr)
        gam = -lin["dmu_dU"]
        gam_phys = gam * P * R**2 * A / cu
        if sl.drive < 0.5:  # the 16 d gap's wall reaches rho0 T/P ~ 1 above U ~ 0.5 c
            cl = linear_stability_coupled(sl, gap)
            kc = critical_stiffness_coupled(sl, gap)
            theta, kc1 = cl["theta"], cl["K_c_one_time"]
        else:
            theta = kc = kc1 = math.nan
        run = simulate_quasi_steady(sl, fr, cycles=9)
        st = run.slips
        print(f"| {hz:g} | {sl.drive:.4g} | {lin['friction']:.4g} | {lin['dmu_dU']:.4g} | "
              f"{'stable' if lin['stable'] else 'unstable'} | {gam:.4g} | {gam_phys:.3g} | "
              f"{theta:.3g} | {st.get('duration_mean', math.nan):.4g} | {kc:.3g} | {kc1:.3g} | "
              f"{run.regime} | {st.get('stress_drop_mean', math.nan):.4g} | "
              f"{st.get('recurrence_mean', math.nan) * tu:.4g} |")
    # (a) against (b) on the same (16 d gap) flow curve
    frg = QuasiSteadyFriction.from_model(c, height=GLASS_BEADS.gap_d, U_max=0.6)
    print("\nGrowth rates of steady sliding (units c/d), bearing damping 0.9 and 1.1 times "
          "the threshold -Z_0, level (a) on the 16 d gap's flow curve against level (b); "
          "the one-time model predicts an added inertia theta (Gamma + Z_inf):\n")
    print("| motor Hz | Gamma/Gamma_c | growth (a) | growth (b) | (b)/(a) | M/(M + theta(Gamma+Z_inf)) |")
    print("|---|---|---|---|---|---|")
    for hz in RATES_HZ[:3]:
        sl, _ = SpringSlider.from_apparatus(c, hz)
        cl = linear_stability_coupled(sl, gap)
        g_c = -cl["Z0"]
        for f in (0.9, 1.1):
            s_f = SpringSlider(sl.stiffness, sl.mass, sl.drive, f * g_c)
            ga = linear_stability_quasi_steady(s_f, frg)["growth_rate"]
            gb = linear_stability_coupled(s_f, gap)["growth_rate"]
            m_ratio = sl.mass / (sl.mass + cl["theta"] * (f * g_c + cl["Z_inf"]))
            print(f"| {hz:g} | {f:g} | {ga:.4g} | {gb:.4g} | {gb / ga:.4g} | {m_ratio:.3g} |")
    print(f"\nThe spring's K = {s.stiffness:.3g} is far below K_c: memory does not "
          "stabilise it, and the slips last hundreds of relaxation times, so level (a) "
          "decides.  Without damping steady sliding is unstable at every rate.\n")

    # with a bearing damping that stabilises 0.1 Hz without air: where does air help?
    s01, _ = SpringSlider.from_apparatus(c, 0.1)
    g_needed = -linear_stability_quasi_steady(s01, fr)["dmu_dU"]
    for factor in (0.5, 1.0):
        G = factor * g_needed
        gam_phys = G * P * R**2 * A / cu
        train = DriveTrain(bearing_damping_N_m_s=gam_phys)
        s0, _ = SpringSlider.from_apparatus(c, RATES_HZ[0], train=train)
        hz = np.geomspace(1e-3, 1.0, 13)
        drive = hz * s0.drive / hz[0]
        qc = critical_air_flow(s0, fr, drive)
        print(f"## Critical air flow, bearing damping {gam_phys:.3g} N m s "
              f"({factor:g} x what 0.1 Hz needs without air)\n")
        print("| motor Hz | " + " | ".join(f"{h:.3g}" for h in hz) + " |")
        print("|---|" + "---|" * len(hz))
        print("| q_c/q_max | " + " | ".join(f"{q:.3f}" for q in qc) + " |")
        ok = np.isfinite(qc) & (qc > 0) & (qc < 1)
        if ok.sum() >= 3:
            a, b = np.polyfit(np.log10(hz[ok]), qc[ok], 1)
            rms_log = np.std(qc[ok] - (a * np.log10(hz[ok]) + b))
            a1, b1 = np.polyfit(hz[ok], qc[ok], 1)
            rms_lin = np.std(qc[ok] - (a1 * hz[ok] + b1))
            print(f"\nWhere 0 < q_c < 1 ({hz[ok][0]:.3g}-{hz[ok][-1]:.3g} Hz): straight line "
                  f"in log10(rate): slope {a:.3f} per decade, rms {rms_log:.3f}; straight "
                  f"line in the rate: slope {a1:.3g} per Hz, rms {rms_lin:.3f}.\n")
        pd = phase_diagram(s0, fr, drive[::3], np.linspace(0, 0.9, 4), cycles=6)
        print(f"5 x 4 (drive x air) simulated phase diagram agrees with the linear criterion in "
              f"{100 * pd.agreement():.0f}% of the cells.\n")


if __name__ == "__main__":
    main()
