"""Benchmark: are ``fit_closure``'s standard errors honest?  Coverage on synthetic cells.

Fits ``--n`` noisy realizations of the exact finite cell (closure ``beta = 1.75``,
``eta1 = 1``, ``ell = 6 d``, ``H = 16 d``, ``U/c = 0.5``, speed unit ``c = 0.8``; errors
1 % of ``c U`` + 2 % of the velocity, 2 % of the fluctuation; the setting of
``tests/test_fit_model.py``) from the start those tests use, and prints for ``delta``,
``ell`` and ``beta``:

* the fraction of fits whose reported 1-sigma interval holds the truth (expected
  0.683, binomial sd ``(0.683 * 0.317 / n)**0.5``) and the mean squared pull (expected
  1, sd ``(2/n)**0.5``), for the errors ``fit_closure`` reports (Richardson Jacobian,
  covariance truncated to the resolved directions) and for the errors of the old method
  (scipy's forward-difference Jacobian with ``diff_step = 1e-5``, full inverse) at the
  same optimum;
* for the first ``--n-profile`` fits, the coverage of the profile-likelihood interval
  (``ClosureFit.profile``, ``delta chi2 = 1``, grid of 5 points over +-2 linearized
  errors);
* the spread of the end points along the degenerate valley (``eta1``).

Usage::

    nice -n 19 python benchmarks/bench_fit_model_errors.py [--n 100] [--n-profile 20]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import pandas as pd
from scipy.optimize._numdiff import approx_derivative

from granshear.fit_model import fit_closure
from granshear.model import Closure, solve_cell

TRUE = Closure(beta=1.75, eta1=1.0, ell=6.0)
H, U, C = 16.0, 0.5, 0.8
START = {"start": Closure(beta=1.5, ell=7.0, eta1=0.5), "U_over_c": 0.3}
KEYS = ("delta", "ell", "beta")


def _table(rng, r, y):
    V, s = C * r.sample(y, "velocity"), C * r.sample(y, "fluctuation")
    ve, de = 0.01 * C * U + 0.02 * V, 0.02 * s
    return pd.DataFrame({"y": y, "v": V + ve * rng.standard_normal(y.size),
                         "dv_perp": s + de * rng.standard_normal(y.size),
                         "v_err": ve, "dv_perp_err": de})


def _old_stderr(fit):
    """The errors of the method before session 20 at this optimum."""
    prob, x = fit._problem, fit._x
    J = approx_derivative(prob.resid, x, method="2-point", rel_step=1e-5)
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    cov = Vt.T @ np.diag(1.0 / np.maximum(S, S[0] * 1e-14) ** 2) @ Vt
    sd = dict(zip(prob.names, np.sqrt(np.diag(cov))))
    v = fit.values
    return {"delta": v["delta"] * sd["delta"],
            "ell": (v["ell"] - v["delta"]) * sd["ell_over_delta"],
            "beta": (v["beta"] - 1) * sd["beta"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--n-profile", type=int, default=20)
    ap.add_argument("--seed", type=int, default=2001)
    ap.add_argument("-o", "--output", default=None, help="JSON of all pulls")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    r = solve_cell(TRUE, U, H)
    y = np.arange(0.5, H, 1.0)
    truth = {"delta": TRUE.delta, "ell": TRUE.ell, "beta": TRUE.beta}
    rows, t0 = [], time.time()
    for i in range(a.n):
        fit = fit_closure(_table(rng, r, y), height=H, **START)
        old = _old_stderr(fit)
        row = {"eta1": fit.values["eta1"], "chi2_dof": fit.chi2_dof, "rank": fit.extra["rank"]}
        for k in KEYS:
            row[k] = fit.values[k]
            row[f"{k}_pull"] = (fit.values[k] - truth[k]) / fit.stderr[k]
            row[f"{k}_pull_old"] = (fit.values[k] - truth[k]) / old[k]
            row[f"{k}_stderr"], row[f"{k}_stderr_old"] = fit.stderr[k], old[k]
        if i < a.n_profile:
            for k in KEYS:
                lo, hi = fit.profile(k)["interval"]
                row[f"{k}_profile"] = [lo, hi]
        rows.append(row)
        print(f"{i + 1}/{a.n} {time.time() - t0:.0f} s", flush=True)
    n = len(rows)
    print(f"\n{n} fits, {(time.time() - t0) / n:.2f} s per fit (with the old errors and "
          f"{min(n, a.n_profile)} x 3 profiles)")
    print(f"end points: eta1 from {min(r_['eta1'] for r_ in rows):.3g} to "
          f"{max(r_['eta1'] for r_ in rows):.3g}; rank {sorted({r_['rank'] for r_ in rows})}")
    bsd, psd = math.sqrt(0.683 * 0.317 / n), math.sqrt(2 / n)
    print(f"expected: coverage 0.683 +- {bsd:.3f}, mean pull^2 1 +- {psd:.2f}")
    summary = {}
    for k in KEYS:
        p = np.array([r_[f"{k}_pull"] for r_ in rows])
        po = np.array([r_[f"{k}_pull_old"] for r_ in rows])
        sd = np.array([r_[f"{k}_stderr"] for r_ in rows])
        so = np.array([r_[f"{k}_stderr_old"] for r_ in rows])
        prof = [r_[f"{k}_profile"] for r_ in rows if f"{k}_profile" in r_]
        inside = [lo is not None and hi is not None and lo <= truth[k] <= hi for lo, hi in prof]
        vals = np.array([r_[k] for r_ in rows])
        summary[k] = {"coverage": float(np.mean(np.abs(p) < 1)), "pull2": float(np.mean(p**2)),
                      "coverage_old": float(np.mean(np.abs(po) < 1)),
                      "pull2_old": float(np.mean(po**2)),
                      "stderr_median": float(np.median(sd)),
                      "stderr_old_range": [float(so.min()), float(so.max())],
                      "scatter": float(vals.std(ddof=1)), "bias": float(vals.mean() - truth[k]),
                      "profile_coverage": float(np.mean(inside)) if prof else None,
                      "n_profile": len(prof)}
        s = summary[k]
        print(f"{k:6s} coverage {s['coverage']:.3f} (old {s['coverage_old']:.3f}); mean pull^2 "
              f"{s['pull2']:.2f} (old {s['pull2_old']:.2f}); stderr median "
              f"{s['stderr_median']:.4g} (old {s['stderr_old_range'][0]:.3g}-"
              f"{s['stderr_old_range'][1]:.3g}); scatter of the values {s['scatter']:.4g}, "
              f"bias {s['bias']:+.3g}; profile interval coverage "
              f"{s['profile_coverage']} ({s['n_profile']} fits)")
    if a.output:
        with open(a.output, "w") as fh:
            json.dump({"summary": summary, "rows": rows, "n": n, "seed": a.seed}, fh, indent=1,
                      default=lambda o: None if isinstance(o, float) and not math.isfinite(o)
                      else float(o))


if __name__ == "__main__":
    main()
