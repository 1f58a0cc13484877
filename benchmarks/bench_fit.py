"""Benchmark: speed, recovery and 1-sigma coverage of the fits (issue 4).

For each parameter set, fits ``--n`` synthetic two-region profiles (Gaussian
noise of known sigma, ``granshear.fit.synthetic_profiles``) and prints the
fraction of fits whose 1-sigma interval holds the truth (expected 0.683), the
mean and spread of the relative errors of delta and beta, and the time per fit.

Noise models (``--noise``):

``constant``  sigma_v = 0.01 U, sigma_dv = 0.003 = 3% of deltaV0, error columns given;
``sampled``   standard errors of a mean and an RMS over 1000 grains per bin
              (both proportional to the local deltaV), error columns given;
``estimated`` as ``constant`` but without error columns (noise estimated by the fit).

Usage::

    python benchmarks/bench_fit.py [--n 200] [--noise constant] [--scale 1.0]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from granshear.errors import InputDataError
from granshear.fit import fit_scaling, fit_two_region, synthetic_profiles
from granshear.model import two_region

SETS = [
    dict(delta=4.7, y_w=2.8, beta=1.75, height=16.0),
    dict(delta=3.0, y_w=1.5, beta=2.2, height=12.0),
    dict(delta=6.0, y_w=4.0, beta=1.4, height=20.0),
]


def _noise(ps, kind, scale):
    if kind in ("constant", "estimated"):
        return 0.01 * scale, 0.003 * scale
    y = np.arange(0.25, ps["height"], 0.5)
    dv = 0.1 * two_region(ps["delta"], ps["y_w"], ps["height"], ps["beta"]).fluctuation(y)
    return scale * dv / math.sqrt(1000), scale * dv / math.sqrt(2000)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200, help="fits per parameter set")
    ap.add_argument("--noise", choices=("constant", "sampled", "estimated"), default="constant")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the noise by this")
    ap.add_argument("--seed", type=int, default=2001)
    args = ap.parse_args(argv)
    keys = ("delta", "y_w", "beta", "alpha")
    print(f"noise={args.noise} scale={args.scale} n={args.n} per set")
    print(f"{'set':32s} " + " ".join(f"{k:>6s}" for k in keys)
          + "  scal_a  d_bias d_sd   b_bias b_sd   n_scal  ms/fit")
    for ps in SETS:
        rng = np.random.default_rng(args.seed)
        sv, sd = _noise(ps, args.noise, args.scale)
        truth = dict(ps, alpha=1 / (2 * ps["beta"] - 1))
        hits = dict.fromkeys(keys, 0)
        shits = sfits = 0
        rel = {"delta": [], "beta": []}
        t_fit = 0.0
        for _ in range(args.n):
            df = synthetic_profiles(**ps, sigma_v=sv, sigma_dv=sd, rng=rng,
                                    errors=args.noise != "estimated")
            t0 = time.perf_counter()
            fit = fit_two_region(df, height=ps["height"])
            t_fit += time.perf_counter() - t0
            for k in keys:
                hits[k] += abs(getattr(fit, k) - truth[k]) <= fit.stderr[k]
            for k in rel:
                rel[k].append(getattr(fit, k) / truth[k] - 1)
            try:
                s = fit_scaling(df, height=ps["height"], two_region=fit)
            except InputDataError:
                continue
            sfits += 1
            shits += abs(s.alpha - truth["alpha"]) <= s.stderr["alpha"]
        name = f"d={ps['delta']} yw={ps['y_w']} b={ps['beta']} H={ps['height']:g}"
        print(f"{name:32s} " + " ".join(f"{hits[k] / args.n:6.3f}" for k in keys)
              + f"  {shits / max(sfits, 1):6.3f}"
              + f"  {np.mean(rel['delta']):+.4f} {np.std(rel['delta']):.4f}"
              + f"  {np.mean(rel['beta']):+.4f} {np.std(rel['beta']):.4f}"
              + f"  {sfits:6d}  {1e3 * t_fit / args.n:6.1f}")


if __name__ == "__main__":
    main()
