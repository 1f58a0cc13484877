"""Model benchmarks (issue 2): exact flow curve vs per-point adaptive quadrature; finite gap.

Run:  python benchmarks/bench_model.py [--n 1000] [--repeat 5]

1. A 1000-point exact flow curve with granshear (tanh-sinh + Chebyshev table inversion)
   against a baseline that, for every wall speed, root-finds the wall temperature with
   scipy.optimize.brentq on U(x0) computed by scipy.integrate.quad (epsrel 1e-11) from
   the same closed-form Psi.  Both are timed in this run on the same speeds and their
   answers compared.
2. One finite-gap solve (paper's walls, H = 16 d) with and without the state scan.
"""

import argparse
import math
import statistics
import time

import numpy as np
from scipy.integrate import quad
from scipy.optimize import brentq

from granshear.model import Closure, flow_curve, solve_cell


def baseline_flow_curve(c: Closure, U):
    """One adaptive quadrature per evaluation, one root-find per speed."""
    def speed(x0):
        s0 = math.sqrt(x0)
        P0 = float(c.Psi(x0))
        mu = math.sqrt(c.eps0 * c.kappa * x0 / (c.rho0d3 * P0))

        def f(t):
            X = x0 * t * t
            return float(c.psi(X)) / math.sqrt(1.0 - c.kappa * float(c.Psi(X)) / (t * t * P0))

        I = quad(f, 0.0, 1.0, epsabs=0.0, epsrel=1e-11, limit=200)[0]
        return mu * c.rho0d3 * c.delta * s0 * I

    x0 = np.empty(len(U))
    mu = np.empty(len(U))
    for i, u in enumerate(U):
        z = brentq(lambda zz: math.log(speed(math.exp(zz))) - math.log(u), -40.0, 40.0,
                   xtol=1e-13, rtol=1e-13)
        x0[i] = math.exp(z)
        mu[i] = math.sqrt(c.eps0 * c.kappa * x0[i] / (c.rho0d3 * float(c.Psi(x0[i]))))
    return x0, mu


def timed(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), statistics.median(ts), out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    c = Closure()
    U = np.logspace(-4, 3, args.n)
    flow_curve(c, U[:10])  # warm the caches (Psi table)

    t_fast, t_fast_med, fc = timed(lambda: flow_curve(c, U), args.repeat)
    t0 = time.perf_counter()
    x_ref, mu_ref = baseline_flow_curve(c, U)
    t_base = time.perf_counter() - t0
    err_mu = float(np.max(np.abs(fc.friction / mu_ref - 1)))
    err_x = float(np.max(np.abs(fc.wall_temperature / x_ref - 1)))
    print(f"flow curve, {args.n} speeds in [1e-4, 1e3]:")
    print(f"  granshear flow_curve   : {t_fast * 1e3:9.1f} ms (best of {args.repeat}; "
          f"median {t_fast_med * 1e3:.1f} ms)")
    print(f"  baseline quad + brentq : {t_base * 1e3:9.1f} ms (one run)")
    print(f"  speed-up               : {t_base / t_fast:9.0f} x")
    print(f"  max rel. difference    : friction {err_mu:.2e}, wall temperature {err_x:.2e}")

    solve_cell(c, 0.5, 16.0)
    t_scan, t_scan_med, r = timed(lambda: solve_cell(c, 0.5, 16.0), args.repeat * 4)
    t_noscan, t_noscan_med, _ = timed(lambda: solve_cell(c, 0.5, 16.0, scan=False), args.repeat * 4)
    t_ann, t_ann_med, _ = timed(lambda: solve_cell(c, 0.5, 16.0, inner_radius=68.0), args.repeat * 4)
    print("finite gap H = 16 d, U = 0.5 (paper's walls):")
    print(f"  with state scan        : best {t_scan * 1e3:6.1f} ms, median {t_scan_med * 1e3:6.1f} ms")
    print(f"  collocation only       : best {t_noscan * 1e3:6.1f} ms, median {t_noscan_med * 1e3:6.1f} ms")
    print(f"  annular R = 68 d       : best {t_ann * 1e3:6.1f} ms, median {t_ann_med * 1e3:6.1f} ms")
    print(f"  (friction {r.friction:.12f}, agreement of the two solvers "
          f"{r.diagnostics['solver_agreement']:.1e})")


if __name__ == "__main__":
    main()
