"""Model benchmarks (issue 2): exact flow curve vs per-point adaptive quadrature; finite gap.

Run:  python benchmarks/bench_model.py [--n 1000] [--repeat 5]

1. A 1000-point exact flow curve with granshear (tanh-sinh + Chebyshev table inversion)
   against a baseline that, for every wall speed, root-finds the wall temperature with
   scipy.optimize.brentq on U(x0) computed by scipy.integrate.quad (epsrel 1e-11) from
   the same closed-form Psi, written for scalars (plain floats and scipy.special.hyp2f1,
   not granshear's array functions one point at a time, which would inflate the
   speed-up 5-8x).  Both are timed in this run on the same speeds and their answers
   compared; ``--baseline-n`` times the baseline on a subset of the speeds (every k-th)
   and scales its time to all of them.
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


def scalar_closure(c: Closure):
    """Plain-float ``psi`` and ``Psi`` of the default crossover (no numpy arrays).

    ``psi(x) = x^b/(eta1 + eta0 x^b)``, ``b = beta - 1``, and the closed form of
    docs/model.md Sec. 2, ``Psi(X) = X^beta/(beta (eta1 + eta0 X^b)) 2F1(1, 1;
    beta/b + 1; w)``, ``w = eta0 X^b/(eta1 + eta0 X^b)``, with ``scipy.special.hyp2f1``
    on scalars: a fair per-point baseline costs ~2-3 us per call, where granshear's
    array functions called on one point cost ~20 us (their overhead is made for arrays).
    """
    from scipy.special import hyp2f1

    beta, eta0, eta1 = c.beta, c.eta0, c.eta1
    b = beta - 1.0
    cc = beta / b + 1.0

    def psi(x):
        xb = x**b
        return xb / (eta1 + eta0 * xb)

    def Psi(X):
        xb = X**b
        den = eta1 + eta0 * xb
        return X**beta / (beta * den) * hyp2f1(1.0, 1.0, cc, eta0 * xb / den)

    return psi, Psi


def baseline_flow_curve(c: Closure, U):
    """One adaptive quadrature per evaluation, one root-find per speed, scalar closure."""
    psi, Psi = scalar_closure(c)
    eps0, kappa, r3, delta = c.eps0, c.kappa, c.rho0d3, c.delta

    def speed(x0):
        s0 = math.sqrt(x0)
        P0 = Psi(x0)
        mu = math.sqrt(eps0 * kappa * x0 / (r3 * P0))

        def f(t):
            X = x0 * t * t
            return psi(X) / math.sqrt(1.0 - kappa * Psi(X) / (t * t * P0))

        I = quad(f, 0.0, 1.0, epsabs=0.0, epsrel=1e-11, limit=200)[0]
        return mu * r3 * delta * s0 * I

    x0 = np.empty(len(U))
    mu = np.empty(len(U))
    for i, u in enumerate(U):
        z = brentq(lambda zz: math.log(speed(math.exp(zz))) - math.log(u), -40.0, 40.0,
                   xtol=1e-13, rtol=1e-13)
        x0[i] = math.exp(z)
        mu[i] = math.sqrt(eps0 * kappa * x0[i] / (r3 * Psi(x0[i])))
    return x0, mu


def timed(fn, repeat):
    """Best and median wall time, best CPU time (the machine may be shared), result."""
    ts, cpu = [], []
    out = None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        ts.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    timed.cpu = min(cpu)
    return min(ts), statistics.median(ts), out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline-n", type=int, default=None,
                    help="time the baseline on this many of the speeds (default: all)")
    args = ap.parse_args(argv)
    c = Closure()
    U = np.logspace(-4, 3, args.n)
    flow_curve(c, U[:10])  # warm the caches (Psi table)

    t_fast, t_fast_med, fc = timed(lambda: flow_curve(c, U), args.repeat)
    cpu_fast = timed.cpu
    step = max(1, args.n // args.baseline_n) if args.baseline_n else 1
    sub = np.arange(0, args.n, step)
    t0, c0 = time.perf_counter(), time.process_time()
    x_ref, mu_ref = baseline_flow_curve(c, U[sub])
    t_base = (time.perf_counter() - t0) * args.n / len(sub)
    cpu_base = (time.process_time() - c0) * args.n / len(sub)
    err_mu = float(np.max(np.abs(fc.friction[sub] / mu_ref - 1)))
    err_x = float(np.max(np.abs(fc.wall_temperature[sub] / x_ref - 1)))
    _, Psi_s = scalar_closure(c)
    X = np.logspace(-10, 10, 201)
    err_Psi = max(abs(Psi_s(float(x)) / float(c.Psi(x)) - 1) for x in X)
    print(f"flow curve, {args.n} speeds in [1e-4, 1e3]:")
    print(f"  granshear flow_curve   : {t_fast * 1e3:9.1f} ms (best of {args.repeat}; "
          f"median {t_fast_med * 1e3:.1f} ms; CPU {cpu_fast * 1e3:.1f} ms)")
    print(f"  baseline quad + brentq : {t_base * 1e3:9.1f} ms (CPU {cpu_base * 1e3:.1f} ms; "
          "one run"
          + (f", {len(sub)} speeds timed and scaled" if step > 1 else "") + ")")
    print(f"  scalar Psi vs granshear Psi: max rel. difference {err_Psi:.1e} (1e-10 < X < 1e10)")
    print(f"  speed-up               : {t_base / t_fast:9.0f} x wall, "
          f"{cpu_base / cpu_fast:.0f} x CPU")
    print(f"  max rel. difference    : friction {err_mu:.2e}, wall temperature {err_x:.2e}")

    solve_cell(c, 0.5, 16.0)
    t_scan, t_scan_med, r = timed(lambda: solve_cell(c, 0.5, 16.0), args.repeat * 4)
    t_noscan, t_noscan_med, _ = timed(lambda: solve_cell(c, 0.5, 16.0, scan=False),
                                      args.repeat * 4)
    t_ann, t_ann_med, _ = timed(lambda: solve_cell(c, 0.5, 16.0, inner_radius=68.0),
                                args.repeat * 4)
    print("finite gap H = 16 d, U = 0.5 (paper's walls):")
    print(f"  with state scan        : best {t_scan * 1e3:6.1f} ms, "
          f"median {t_scan_med * 1e3:6.1f} ms")
    print(f"  collocation only       : best {t_noscan * 1e3:6.1f} ms, "
          f"median {t_noscan_med * 1e3:6.1f} ms")
    print(f"  annular R = 68 d       : best {t_ann * 1e3:6.1f} ms, "
          f"median {t_ann_med * 1e3:6.1f} ms")
    print(f"  (friction {r.friction:.12f}, agreement of the two solvers "
          f"{r.diagnostics['solver_agreement']:.1e})")


if __name__ == "__main__":
    main()
