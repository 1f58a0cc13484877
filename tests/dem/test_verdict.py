"""The verdict of compare_camera and of ``granshear demo --movie dem`` weighs each
bin's deviation from the truth against its standard error: met, not met, or undecided
where the deviation lies within DECIDE_K (2) standard errors of the tolerance."""

import numpy as np
import pandas as pd
import pytest

from granshear.cli.demo_dem import verdict_line
from granshear.dem.camera import DECIDE_K, TOLERANCES, _decided


def _rows(rel, err, q="v"):
    return pd.DataFrame({"y": np.arange(len(rel)) + 0.5, f"{q}_rel": rel,
                         f"{q}_rel_err": err})


def _summary(rel, err, q="v"):
    tol = TOLERANCES[q]
    a = np.abs(np.asarray(rel, float))
    s = {"tolerance": tol, "bins_checked": len(rel), "max_abs_rel": float(np.nanmax(a)),
         "passed": bool(np.all(a <= tol))}
    s.update(_decided(_rows(rel, err, q), q, tol))
    return s


def test_met_only_where_every_bin_clears_the_tolerance_by_k_errors():
    s = _summary([0.001, -0.004, 0.002], [0.002, 0.005, 0.003])   # 2 % - 2 e > |rel|
    assert DECIDE_K == 2.0
    assert s["verdict"] == "met" and s["bins_within_decided"] == [0.5, 1.5, 2.5]
    line = verdict_line("v", s)
    assert "tolerance 2%: met (within it by more than 2 standard errors in every bin)" in line
    assert "= 0.4% at 1.5 d (standard error 0.5%, paired) over 3 bins; tolerance" in line
    assert s["max_abs_rel_bins"] == 3


def test_not_met_where_a_bin_is_beyond_by_more_than_k_errors():
    # the demo's v at 4.5 d: 11.9 % with a paired error of 4.6 % is 2.15 errors beyond 2 %
    s = _summary([0.011, -0.119, 0.03], [0.018, 0.046, 0.05])
    assert s["verdict"] == "not met" and s["bins_beyond_decided"] == [1.5]
    assert s["bins_undecided"] == [0.5, 2.5] and not s["passed"]
    line = verdict_line("v", s)
    assert line.startswith("v: largest |camera/truth - 1| = 11.9% at 1.5 d (standard error "
                           "4.6%, paired) over 3 bins; tolerance 2%: NOT met (beyond it by "
                           "more than 2 standard errors at 1.5 d)"), line


def test_undecided_where_the_deviation_is_within_k_errors_of_the_tolerance():
    # 11.9 % beyond a 2 % tolerance is not decided by an error of 12 % (the unpaired one)
    s = _summary([0.011, -0.119, 0.03], [0.018, 0.12, 0.05])
    assert s["verdict"] == "undecided" and not s["passed"]
    assert s["bins_undecided"] == [0.5, 1.5, 2.5] and not s["bins_beyond_decided"]
    assert "tolerance 2%: undecided (3 of 3 bins within 2 standard errors of it, none " \
           "beyond)" in verdict_line("v", s)
    # nor does a deviation below the tolerance by less than two errors make it met
    s = _summary([0.01, 0.01], [0.006, 0.001])
    assert s["passed"] and s["verdict"] == "undecided"


def test_an_unresolved_bin_is_named_and_never_met():
    s = _summary([0.01, np.nan], [0.01, np.nan], q="dv_perp")
    assert s["bins_unresolved"] == [1.5] and s["verdict"] == "undecided"
    assert s["error"] == "combined"
    line = verdict_line("dv_perp", s)
    assert line.endswith("; unresolved by the camera at 1.5 d)"), line
    # the worst deviation is over the resolved bin only, and says so
    assert s["max_abs_rel"] == 0.01 and s["max_abs_rel_bins"] == 1
    assert "= 1.0% at 0.5 d (standard error 1.0%, combined, an upper bound) over the 1 of " \
           "2 bins resolved by the camera; tolerance 5%" in line, line
    s = _summary([0.5, np.nan], [0.01, np.nan], q="dv_perp")
    assert s["verdict"] == "not met"


@pytest.mark.parametrize("k", [1.0, 3.0])
def test_k_is_the_one_stated(monkeypatch, k):
    import granshear.dem.camera as camera

    monkeypatch.setattr(camera, "DECIDE_K", k)
    s = _summary([0.119], [0.046])  # 2.15 errors beyond
    assert s["decide_k"] == k
    assert s["verdict"] == ("not met" if k < 2.15 else "undecided")
    assert f"{k:g} standard errors" in verdict_line("v", s)


def test_demo_table_marks_the_values_not_checked():
    """The demo's table: a checked relative difference as is, one not checked (the truth
    does not resolve the value, or too few steps) in parentheses, one the camera leaves
    unresolved as nan; the columns keep their width."""
    from granshear.cli.demo_dem import _rel_cell

    row = {"v_rel": -0.119, "v_checked": True, "dv_par_rel": 0.954, "dv_par_checked": False,
           "dv_perp_rel": np.nan, "dv_perp_checked": True}
    cells = [_rel_cell(row, q) for q in ("v", "dv_par", "dv_perp")]
    assert cells == [" -11.9% ", "(+95.4%)", "    nan "], cells
    assert _rel_cell({"v_rel": np.nan, "v_checked": False}, "v") == "   (nan)"


def test_a_deviation_without_an_error_is_undecided():
    """A resolved bin whose standard error is not known (NaN: e.g. a paired bootstrap with
    an empty replicate) is neither within nor beyond: undecided, not dropped from the
    counts (every checked bin has one verdict)."""
    s = _summary([0.001, 0.001], [0.001, np.nan])
    assert s["bins_within_decided"] == [0.5] and s["bins_undecided"] == [1.5]
    assert s["verdict"] == "undecided" and not s["bins_unresolved"]
