"""Full-model fit: recovery on synthetic exact profiles, identifiability, errors, CLI."""

import json

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.errors import InputDataError
from granshear.fit_model import fit_closure
from granshear.model import Closure, solve_cell

TRUE = Closure(beta=1.75, eta1=1.0, ell=6.0)
H, U, C = 16.0, 0.5, 0.8   # C: speed unit c in "d/frame"


def synthetic(rng, noise=1.0):
    r = solve_cell(TRUE, U, H)
    y = np.arange(0.5, H, 1.0)
    V = C * r.sample(y, "velocity")
    s = C * r.sample(y, "fluctuation")
    ve = 0.01 * C * U + 0.02 * V
    de = 0.02 * s
    return pd.DataFrame({"y": y, "v": V + noise * ve * rng.standard_normal(y.size),
                         "dv_perp": s + noise * de * rng.standard_normal(y.size),
                         "v_err": ve, "dv_perp_err": de}), r


def test_recovers_the_constrained_parameters_and_flags_the_degenerate_ones(rng):
    table, r = synthetic(rng)
    f = fit_closure(table, height=H, start=Closure(beta=1.5, ell=7.0, eta1=0.5), U_over_c=0.3)
    assert f.success and 0.3 < f.chi2_dof < 3
    # delta and ell are constrained and recovered within 3 standard errors
    for k, truth in (("delta", TRUE.delta), ("ell", TRUE.ell)):
        assert f.constrained[k]
        assert abs(f.values[k] - truth) < 3 * f.stderr[k]
    # beta within 3 stderr as well (its excess beta - 1 is only loosely constrained)
    assert abs(f.values["beta"] - TRUE.beta) < 3 * f.stderr["beta"]
    # eta1, U/c and c trade off along one direction (the near-scale-invariance of the
    # x^(beta-1)/eta1 regime): the fit must say these are not constrained
    for k in ("eta1", "U_over_c", "c"):
        assert not f.constrained[k]
    w = f.weakest
    assert abs(w["eta1"]) + abs(w["U_over_c"]) + abs(w["c"]) > 0.99 * sum(map(abs, w.values()))
    assert f.singular_values[-1] < 1e-3 * f.singular_values[0]
    # the product U = (U/c) c is measured, though
    assert f.values["U_over_c"] * f.values["c"] == pytest.approx(U * C, rel=0.05)


def test_measured_friction_adds_eps0(rng):
    table, r = synthetic(rng)
    f = fit_closure(table, height=H, friction=(r.friction, 0.01 * r.friction))
    assert "eps0" in f.values
    assert f.closure.eps0 == pytest.approx(f.values["eps0"])


def test_too_few_bins_and_missing_columns():
    with pytest.raises(InputDataError, match="usable bins"):
        fit_closure(pd.DataFrame({"y": [1.0, 2.0], "v": [1.0, 0.5], "dv_perp": [0.1, 0.05]}),
                    height=16.0)
    with pytest.raises(InputDataError, match="lack columns"):
        fit_closure(pd.DataFrame({"y": [1.0]}), height=16.0)


def test_cli_writes_json_with_constraints(tmp_path, rng):
    table, _ = synthetic(rng)
    prof = tmp_path / "profiles.csv"
    table.to_csv(prof, index=False)
    out = tmp_path / "closure_fit.json"
    assert main(["fit-model", str(prof), "--height", "16", "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data["constrained"]) >= {"delta", "ell", "beta", "eta1", "U_over_c", "c"}
    assert "versions" in data
    assert main(["fit-model", str(prof), "--height", "16", "-o", str(out)]) == 2
