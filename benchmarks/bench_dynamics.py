"""Dynamics benchmarks (issue 5): the 20 x 20 quasi-steady phase diagram; transient steps.

Run:  python benchmarks/bench_dynamics.py [--repeat 3] [--n 20]

1. ``phase_diagram`` on an n x n grid (motor 0.001-1 Hz x air flow 0-0.95 q_max, the
   experiment's spring and inertia, bearing damping 0.0102 N m s: what 0.1 Hz needs
   without air) from rest, level (a): table build + vectorised RK4 over all cells +
   linear criterion.  Target < 60 s.  The same cells through the event-driven
   ``simulate_quasi_steady`` (adaptive DOP853 per slip), timed on a 5 x 5 subset and
   scaled, are the baseline; agreement of the two classifications is reported.
2. ``step_response`` 0.05 -> 0.1 c in a 16 d gap to 600 d/c at Chebyshev orders 24, 32, 48.
"""

import argparse
import os
import statistics
import time

import numpy as np

from granshear.dynamics import (
    QuasiSteadyFriction,
    SpringSlider,
    phase_diagram,
    simulate_quasi_steady,
)
from granshear.model import Closure
from granshear.model.transient import step_response
from granshear.units import DriveTrain


def _timed(fn, repeat):
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return out, min(wall), statistics.median(wall), min(cpu)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--n", type=int, default=20)
    args = ap.parse_args(argv)
    c = Closure()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    train = DriveTrain(bearing_damping_N_m_s=0.0102)
    s0, _u = SpringSlider.from_apparatus(c, 1e-3, train=train)
    hz = np.geomspace(1e-3, 1.0, args.n)
    drive = hz * s0.drive / hz[0]
    air = np.linspace(0.0, 0.95, args.n)

    def run():
        fr = QuasiSteadyFriction.from_model(c)
        return phase_diagram(s0, fr, drive, air, cycles=8), fr

    (pd, fr), best, med, cpu = _timed(run, args.repeat)
    n_ss = int((pd.regime == "stick-slip").sum())
    print(f"phase diagram {args.n}x{args.n}: best {best:.2f} s, median {med:.2f} s, "
          f"CPU {cpu:.2f} s; stick-slip in {n_ss} cells, steady in "
          f"{int((pd.regime == 'steady').sum())}, oscillating "
          f"{int((pd.regime == 'oscillating').sum())}; agreement with the linear "
          f"criterion {100 * pd.agreement():.2f}%")
    print("critical air flow:", " ".join(f"{h:.3g}:{q:.3f}" for h, q in
                                          zip(hz, pd.critical_air_flow)))
    # event-driven baseline on a 5 x 5 subset
    sub_i = np.linspace(0, args.n - 1, 5).astype(int)
    t0, c0 = time.perf_counter(), time.process_time()
    agree = 0
    for i in sub_i:
        for j in sub_i:
            s = s0.with_drive(drive[i]).at_pressure(1 - air[j])
            r = simulate_quasi_steady(s, fr, cycles=8)
            agree += r.regime == pd.regime[i, j]
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    print(f"event-driven, 25 cells: {dt:.2f} s (CPU {dc:.2f} s) -> {dt * args.n**2 / 25:.1f} s "
          f"for {args.n}x{args.n}; same regime in {agree}/25 cells")
    for n in (24, 32, 48):
        r, best, med, cpu = _timed(lambda n=n: step_response(c, 0.05, 0.1, 16.0, t_end=600.0, n=n),
                                   args.repeat)
        print(f"step_response n={n}: best {best:.2f} s, median {med:.2f} s, CPU {cpu:.2f} s; "
              f"friction vs solve_cell {r.steady['friction_rel_diff']:.1e}, energy residual "
              f"{r.energy['residual']:.1e}, theta {r.relaxation['friction']['theta']:.4f} d/c, "
              f"{r.diagnostics['steps']} steps, {r.diagnostics['njev']} Jacobians")


if __name__ == "__main__":
    main()
