"""The pipeline's defaults, second rule: the mean-velocity exclusion counted in its errors.

THE RULE (written and committed by the lead before the two confirmation movies H6, H7 were
looked at; they were being rendered and tracked by /work/runs21/holdout3.sh while this was
written; docs/validation.md Sec. 10 (k)).

Why a second rule.  The first (``camera_pipeline_rule.py``) put every candidate that uses
the occlusion tracks out on L's mean velocity: its largest |``v_rel``| over L's checked bins
was 4.30 % against 2.98 % for (``fit``, ``auto``), 1.32 points more than the 1 point
allowed, in one bin (6.5 d at 1.94 tau) where the two values' own errors are 5.1 and 4.6 %.
A limit that ignores the values' errors can be decided by noise: that was a fault of the
rule, and the first rule's decision stands as written.  This rule replaces the limit by one
in the units of the issue's target (the mean velocity within 2 %) and of each value's own
error.  What was known when it was written: all of the first rule's results (so the
ranking over the known movies below is *not* blind: without the first rule's exclusion,
(``auto``, ``ep``) had the smallest ``E``); only H6 and H7 are blind.

Candidates: as the first rule, ``refine`` in {``fit``, ``occlusion``, ``auto``} x
``noise_source`` in {``auto``, ``ep``, ``lag``, ``uncorrelated``}; ``auto`` refine as there
(the committed ``S`` rule of Sec. 10 (j), per movie).

Known movies: the first rule's table (A, B, C, the clip, L, R16, H1-H3 at about 1 and 2
tau, ``docs/validation/camera_pipeline_rule.csv``) and its confirmation table (H4, H5 at
about 1 tau, ``camera_pipeline_rule_confirm.csv``).  ``E`` = the largest |camera / truth -
1| of ``dv_par`` and ``dv_perp`` over every checked value (unresolved: 100 %), ``mean`` the
mean of the same values.

Out:
* the demo's synthetic movie misses chi2/dof <= 2 or has a residual beyond 3 sigma with
  the candidate (the first rule's ``camera_pipeline_rule.demo.json``);
* the mean velocity: in some checked bin of some known movie and interval the candidate's
  ``v_rel`` is beyond the 2 % target by more than two of its own errors (|``v_rel``| - 2
  ``v_rel_err`` > 0.02, ``v_rel_err`` the error ``compare_camera`` gives it) where that of
  (``fit``, ``auto``) is not.

Winner: the smallest ``E``; those within 2 points of it ranked by ``mean``.

Confirmation on H6 and H7 (fresh), at stride 2 (about 1 tau), every candidate measured as
in the first rule (``camera_pipeline_rule.movie_rows``): the winner is adopted as the
default of ``granshear track --refine`` and ``granshear profiles --noise-source`` only if
on each of H6 and H7 its ``E`` is not larger than that of (``fit``, ``auto``) and the
mean-velocity exclusion above does not put it out there.  Otherwise the defaults stay.
Nothing is retuned after H6, H7 are seen.

    python benchmarks/camera_pipeline_rule2.py OUT_DIR                 # rank the known movies
    python benchmarks/camera_pipeline_rule2.py --confirm OUT_DIR \
        LABEL:MOVIE:FIT:OCCL:STRIDE:AUTO ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).parent))
from camera_pipeline_rule import CURRENT, NOISES, REFINES, _values, movie_rows

VAL = Path(__file__).resolve().parent.parent / "docs" / "validation"
TARGET_V = 0.02
TIE = 0.02


def _v_bad(t):
    """(movie, stride, y) of the checked bins whose v_rel is beyond 2 % by > 2 errors."""
    c = t[t["v_checked"].astype(bool)]
    bad = (np.abs(c["v_rel"]) - 2 * c["v_rel_err"]) > TARGET_V
    return set(zip(c.loc[bad, "movie"], c.loc[bad, "stride"], c.loc[bad, "y"]))


def _auto_refines():
    """Per known movie, the refinement the committed S rule chose (the first rule's files)."""
    out = {}
    for name in ("camera_pipeline_rule.decision.json",
                 "camera_pipeline_rule_confirm.decision.json"):
        for m in json.loads((VAL / name).read_text())["movies"]:
            out[m["movie"]] = m["auto_refine"]
    return out


def with_auto(tab, auto):
    """The stored tables hold the fit and occlusion rows; ``auto`` refine is, per movie,
    the rows of the refinement it chose."""
    tab = tab[tab.refine != "auto"]
    rows = [tab[(tab.movie == m) & (tab.refine == r)].assign(refine="auto")
            for m, r in auto.items()]
    return pd.concat([tab, *rows], ignore_index=True)


def score(tab, demo=None):
    """Per candidate: E, mean, the mean-velocity bins beyond target, exclusions, rank."""
    cur = tab[(tab.refine == CURRENT[0]) & (tab.noise == CURRENT[1])]
    cur_bad = _v_bad(cur)
    rows = []
    for ref in REFINES:
        for ns in NOISES:
            t = tab[(tab.refine == ref) & (tab.noise == ns)]
            e = np.array([v[0] for v in _values(t)])
            extra = sorted(_v_bad(t) - cur_bad)
            row = {"refine": ref, "noise": ns, "E": e.max(), "mean": e.mean(),
                   "n_values": e.size, "n_beyond_5pct": int((e > 0.05).sum()),
                   "v_beyond_target": len(_v_bad(t)), "v_beyond_target_not_default":
                   "; ".join(f"{m} s{s} {y:g} d" for m, s, y in extra), "out_v": bool(extra)}
            if demo is not None:
                d = demo[f"{ref}/{ns}"]
                row.update(demo_chi2_dof=d["chi2_dof"],
                           demo_max_residual_sigma=d["max_abs_residual_sigma"],
                           out_demo=not d["targets_met"])
            rows.append(row)
    s = pd.DataFrame(rows)
    if "out_demo" not in s:
        s["out_demo"] = False
    ok = s[~s.out_v & ~s.out_demo]
    near = ok[ok.E <= ok.E.min() + TIE].sort_values("mean")
    order = list(near.index) + list(ok.drop(near.index).sort_values(["E", "mean"]).index)
    s["rank"] = np.nan
    s.loc[order, "rank"] = np.arange(1, len(order) + 1)
    s["winner"] = s.index == near.index[0]
    return s


def main(out_dir):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tab = pd.concat([pd.read_csv(VAL / "camera_pipeline_rule.csv"),
                     pd.read_csv(VAL / "camera_pipeline_rule_confirm.csv")], ignore_index=True)
    tab = with_auto(tab, _auto_refines())
    demo = json.loads((VAL / "camera_pipeline_rule.demo.json").read_text())
    s = score(tab, demo)
    s.to_csv(out_dir / "pipeline_rule2_summary.csv", index=False, float_format="%.4g")
    pd.set_option("display.width", 250)
    print(s.to_string())


def winner_and_fresh(summary, specs, table):
    """The ranking's winner (from ``summary``) and every candidate measured on the fresh
    movies ``specs`` (``LABEL:MOVIE:FIT:OCCL:STRIDE:AUTO``), written to ``table``."""
    s = pd.read_csv(summary)
    w = s[s.winner].iloc[0]
    tabs, infos = [], []
    for spec in specs:
        label, movie, fit, occ, stride, auto = spec.split(":")
        t, info = movie_rows(label, movie, fit, occ, (int(stride),), auto)
        tabs.append(with_auto(t, {label: info["auto_refine"]}))
        infos.append(info)
    tab = pd.concat(tabs, ignore_index=True)
    tab.to_csv(table, index=False, float_format="%.5g")
    return (w.refine, w.noise), tab, infos


def per_movie_checks(tab, winner, score, out_dir, prefix, extra=None):
    """Per fresh movie of ``tab``: its candidates scored by ``score`` (written to
    ``OUT_DIR/PREFIX_LABEL_summary.csv``) and the winner's ``E`` and mean beside the
    current default's; ``extra(winner_row)`` adds a rule's own entries."""
    checks = {}
    for label in tab.movie.unique():
        c = score(tab[tab.movie == label])
        c.to_csv(out_dir / f"{prefix}_{label}_summary.csv", index=False, float_format="%.4g")
        rw = c[(c.refine == winner[0]) & (c.noise == winner[1])].iloc[0]
        rc = c[(c.refine == CURRENT[0]) & (c.noise == CURRENT[1])].iloc[0]
        checks[label] = {"E_winner": float(rw.E), "mean_winner": float(rw["mean"]),
                         "E_current": float(rc.E), "mean_current": float(rc["mean"]),
                         "not_larger": bool(rw.E <= rc.E)}
        if extra is not None:
            checks[label].update(extra(rw))
    return checks


def confirm(out_dir, *specs):
    out_dir = Path(out_dir)
    winner, tab, infos = winner_and_fresh(out_dir / "pipeline_rule2_summary.csv", specs,
                                          out_dir / "confirm2.csv")
    checks = per_movie_checks(tab, winner, score, out_dir, "confirm2", lambda rw: {
        "out_v": bool(rw.out_v),
        "v_beyond_target_not_default": rw.v_beyond_target_not_default})
    adopt = winner != CURRENT and all(v["not_larger"] and not v["out_v"]
                                      for v in checks.values())
    dec = {"winner": list(winner), "current": list(CURRENT), "checks": checks,
           "movies": infos, "adopted": bool(adopt)}
    (out_dir / "confirm2_decision.json").write_text(json.dumps(dec, indent=1) + "\n")
    print(json.dumps(dec, indent=1))


if __name__ == "__main__":
    if sys.argv[1] == "--confirm":
        confirm(*sys.argv[2:])
    else:
        main(*sys.argv[1:])
