"""The pipeline's defaults, third rule: the mean velocity compared *with the default*.

THE RULE (written and committed by the lead at 18:10 UTC of session 21, while the fresh
movies H8, H9 were being rendered by /work/runs21/holdout4.sh and before any number of
theirs existed; docs/validation.md Sec. 10 (k)).

Why a third rule.  Both earlier rules kept the defaults (``fit``, ``auto``) because their
mean-velocity exclusion fired on a difference smaller than its own error: the first rule
(a 1-point limit on the largest |``v_rel``|) on L's 6.5 d bin at 1.94 tau (4.30 +- 5.08 %
against 2.98 +- 4.55 %); the second (each candidate's ``v_rel`` beyond the 2 % target by
two of its errors where the default's is not) on A's 1.5 d bin at 1.96 tau (-4.49 +- 1.21
% against -3.90 +- 1.21 %: the default sat just inside the line, the candidate just
outside).  A limit applied to each candidate separately flips on noise wherever the
default is near it.  Both decisions stand as written.  This rule compares each candidate
with the default *bin by bin*, as a difference, pooled over every checked bin, and counts
single bins only when the difference is large against both values' errors.  What was
known when it was written: everything of the first two rules (the ranking over the known
movies is *not* blind; without exclusions (``auto``, ``ep``) had the smallest ``E`` on
them, and on the fresh H4-H7 its ``E`` was 10.2, 2.9, 6.5, 7.5 % against 20.8, 22.3, 24.1,
22.9 % for the default); only H8 and H9 are blind.

Candidates: the twelve of the first rule (``refine`` in {``fit``, ``occlusion``,
``auto``} x ``noise_source`` in {``auto``, ``ep``, ``lag``, ``uncorrelated``}; ``auto``
refine per movie as recorded there).

Known movies: A, B, C, the clip, L, R16, H1-H3 at about 1 and 2 tau
(``camera_pipeline_rule.csv``), H4, H5 (``camera_pipeline_rule_confirm.csv``) and H6, H7
(``camera_pipeline_rule2_confirm.csv``) at about 1 tau.  ``E`` = the largest |camera /
truth - 1| of ``dv_par`` and ``dv_perp`` over every checked value (unresolved: 100 %),
``mean`` their mean.

Out:
* the demo's synthetic movie misses chi2/dof <= 2 or has a residual beyond 3 sigma
  (``camera_pipeline_rule.demo.json``);
* the mean velocity, pooled: over the checked bins that the candidate and the default
  both check, ``d`` = |``v_rel``(candidate)| - |``v_rel``(default)|; out if mean(``d``) -
  2 SE > 0.005 (the candidate's mean velocity worse by more than half a point on
  average, beyond two standard errors of that mean, SE = std(``d``) / sqrt(n));
* the mean velocity, one bin: out if some bin has ``d`` > 0.03 and ``d`` > 3
  sqrt(``v_rel_err``(candidate)^2 + ``v_rel_err``(default)^2).

Winner: the smallest ``E``; those within 2 points ranked by ``mean``.

Confirmation on H8 and H9 (fresh), at stride 2 (about 1 tau; the ``auto`` refine from
``choose_refinement`` on the two tracks): the winner is adopted only if on each its ``E``
is not larger than that of (``fit``, ``auto``), and the two mean-velocity exclusions,
evaluated on H8 and H9's bins together, do not put it out.  Adopted means: the defaults of
``granshear track --refine`` and ``granshear profiles --noise-source`` (and of the
library functions behind them) become the winner's, in this session or the next, with
the demo kept under 60 s (if ``auto`` costs the demo more than that, the demo passes the
refinement ``auto`` chooses on its synthetic movie, measured, explicitly and says so).
Otherwise the defaults stay.  Nothing is retuned after H8, H9 are seen.

    python benchmarks/camera_pipeline_rule3.py OUT_DIR                 # rank the known movies
    python benchmarks/camera_pipeline_rule3.py --confirm OUT_DIR \\
        LABEL:MOVIE:FIT:OCCL:STRIDE:AUTO ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_pipeline_rule import CURRENT, NOISES, REFINES, _values
from camera_pipeline_rule2 import (VAL, _auto_refines, per_movie_checks, winner_and_fresh,
                                   with_auto)

TIE = 0.02
POOLED = 0.005
ONE_BIN = 0.03
KEY = ["movie", "stride", "y"]


def _v_exclusions(t, cur):
    """(pooled mean d, its SE, n, worst single-bin d and its error, out_pooled, out_bin)."""
    a = t[t["v_checked"].astype(bool)][KEY + ["v_rel", "v_rel_err"]]
    b = cur[cur["v_checked"].astype(bool)][KEY + ["v_rel", "v_rel_err"]]
    m = a.merge(b, on=KEY, suffixes=("_c", "_d"))
    d = (np.abs(m.v_rel_c) - np.abs(m.v_rel_d)).to_numpy(float)
    err = np.hypot(m.v_rel_err_c, m.v_rel_err_d).to_numpy(float)
    n = d.size
    mean = float(d.mean()) if n else 0.0
    se = float(d.std(ddof=1) / np.sqrt(n)) if n > 1 else np.inf
    big = (d > ONE_BIN) & (d > 3 * err)
    worst = int(np.argmax(d)) if n else 0
    return {"v_d_mean": mean, "v_d_se": se, "v_n": n,
            "v_d_max": float(d[worst]) if n else 0.0,
            "v_d_max_err": float(err[worst]) if n else 0.0,
            "v_bins_out": "; ".join(f"{r.movie} s{r.stride} {r.y:g} d"
                                    for r in m[big].itertuples()),
            "out_v_pooled": bool(n > 1 and mean - 2 * se > POOLED),
            "out_v_bin": bool(big.any())}


def score(tab, demo=None):
    cur = tab[(tab.refine == CURRENT[0]) & (tab.noise == CURRENT[1])]
    rows = []
    for ref in REFINES:
        for ns in NOISES:
            t = tab[(tab.refine == ref) & (tab.noise == ns)]
            e = np.array([v[0] for v in _values(t)])
            row = {"refine": ref, "noise": ns, "E": e.max(), "mean": e.mean(),
                   "n_values": e.size, "n_beyond_5pct": int((e > 0.05).sum())}
            row.update(_v_exclusions(t, cur))
            if demo is not None:
                dm = demo[f"{ref}/{ns}"]
                row.update(demo_chi2_dof=dm["chi2_dof"],
                           demo_max_residual_sigma=dm["max_abs_residual_sigma"],
                           out_demo=not dm["targets_met"])
            else:
                row["out_demo"] = False
            rows.append(row)
    s = pd.DataFrame(rows)
    s["out"] = s.out_v_pooled | s.out_v_bin | s.out_demo
    ok = s[~s.out]
    near = ok[ok.E <= ok.E.min() + TIE].sort_values("mean")
    order = list(near.index) + list(ok.drop(near.index).sort_values(["E", "mean"]).index)
    s["rank"] = np.nan
    s.loc[order, "rank"] = np.arange(1, len(order) + 1)
    s["winner"] = s.index == near.index[0]
    return s


def known():
    tab = pd.concat([pd.read_csv(VAL / "camera_pipeline_rule.csv"),
                     pd.read_csv(VAL / "camera_pipeline_rule_confirm.csv")], ignore_index=True)
    tab = with_auto(tab, _auto_refines())
    h67 = pd.read_csv(VAL / "camera_pipeline_rule2_confirm.csv")
    return pd.concat([tab, h67], ignore_index=True)


def main(out_dir):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    demo = json.loads((VAL / "camera_pipeline_rule.demo.json").read_text())
    s = score(known(), demo)
    s.to_csv(out_dir / "pipeline_rule3_summary.csv", index=False, float_format="%.4g")
    pd.set_option("display.width", 250)
    print(s.to_string())


def confirm(out_dir, *specs):
    out_dir = Path(out_dir)
    winner, tab, infos = winner_and_fresh(out_dir / "pipeline_rule3_summary.csv", specs,
                                          out_dir / "confirm3.csv")
    both = score(tab)
    both.to_csv(out_dir / "confirm3_summary.csv", index=False, float_format="%.4g")
    rw = both[(both.refine == winner[0]) & (both.noise == winner[1])].iloc[0]
    checks = per_movie_checks(tab, winner, score, out_dir, "confirm3")
    v = {k: (bool(rw[k]) if isinstance(rw[k], (bool, np.bool_)) else rw[k])
         for k in ("v_d_mean", "v_d_se", "v_n", "v_d_max", "v_d_max_err", "v_bins_out",
                   "out_v_pooled", "out_v_bin")}
    adopt = (winner != CURRENT and all(c["not_larger"] for c in checks.values())
             and not (v["out_v_pooled"] or v["out_v_bin"]))
    dec = {"winner": list(winner), "current": list(CURRENT), "checks": checks,
           "mean_velocity_on_the_fresh_movies": {k: (float(x) if isinstance(x, (float,
                                                 np.floating)) else x) for k, x in v.items()},
           "movies": infos, "adopted": bool(adopt)}
    (out_dir / "confirm3_decision.json").write_text(json.dumps(dec, indent=1, default=str)
                                                    + "\n")
    print(json.dumps(dec, indent=1, default=str))


if __name__ == "__main__":
    if sys.argv[1] == "--confirm":
        confirm(*sys.argv[2:])
    else:
        main(*sys.argv[1:])
