"""The large gravity cells (slab, annulus): depth profiles, bands, the study (no LAMMPS)."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from granshear.dem.gravity import GRAVITY_DUMP_COLUMNS, GravityCellConfig
from granshear.dem.gravity_cells import (
    depth_layer_profiles,
    layer_bands,
    write_cells_study,
)
from granshear.errors import InvalidParameterError

from .test_gravity_study import _profiles, fake_run


def _bed(rng, cfg, *, frames=8, n=4000, surface=8.0, lam=2.0, U=0.2):
    """Grains filling ``[0, gap] x [0, surface]`` whose flow speed is ``U exp(-y/lam)``
    times ``(1 + depth/10)`` (so each depth slab has its own amplitude), as dump arrays."""
    gap = cfg.gap
    y = rng.uniform(0.0, gap, (frames, n))
    z = rng.uniform(0.0, surface - 0.5, (frames, n))
    r = np.full((frames, n), 0.5)
    depth_amp = 1 + (surface - z) / 10  # the surface: 95th percentile of z + r
    cols = {"id": np.tile(np.arange(1, n + 1), (frames, 1)), "type": np.ones((frames, n)),
            "radius": r, "y": y, "z": z, "vz": np.zeros((frames, n)),
            "vx": U * np.exp(-y / lam) * depth_amp + rng.normal(0, 0.01, (frames, n)),
            "vy": rng.normal(0, 0.01, (frames, n))}
    if cfg.geometry == "annular":
        R = cfg.inner_radius
        th = rng.uniform(0, 2 * np.pi, (frames, n))
        rr = R + y
        vt, vr = cols["vx"], cols["vy"]
        cols["x"], cols["y"] = rr * np.cos(th), rr * np.sin(th)
        cols["vx"] = vr * np.cos(th) - vt * np.sin(th)
        cols["vy"] = vr * np.sin(th) + vt * np.cos(th)
    else:
        cols["x"] = rng.uniform(0, cfg.lx, (frames, n))
    return cols


@pytest.mark.parametrize("geometry", ["planar", "annular"])
def test_depth_slabs_hold_the_grains_of_their_depth(rng, geometry):
    cfg = GravityCellConfig(geometry=geometry, lx=6, gap=8, fill_height=8, inner_radius=6)
    f = _bed(rng, cfg)
    t = depth_layer_profiles(cfg, f, slab=2.0, n_blocks=4)
    surface = np.percentile(f["z"] + f["radius"], 95, axis=1)
    h = float(np.median(surface))
    assert sorted(set(t["layer"]), key=lambda s: float(s.split()[1].split("-")[0])) == [
        f"depth {2 * k:g}-{2 * k + 2:g}" for k in range(int((h - 1.0) // 2))]
    for layer, q in t.groupby("layer"):
        a = float(q["depth_min"].iloc[0])
        assert a <= q["depth"].iloc[0] < a + 2
        amp = 1 + q["depth"].iloc[0] / 10
        y = q["y"].to_numpy()
        # the mean flow of the slab's grains, to the noise and the amplitude's spread
        np.testing.assert_allclose(q["V"], 0.2 * np.exp(-y / 2.0) * amp, rtol=0.03, atol=2e-3)
    with pytest.raises(InvalidParameterError, match="slab"):
        depth_layer_profiles(cfg, f, slab=20.0)
    with pytest.raises(InvalidParameterError, match="slab"):
        depth_layer_profiles(cfg, f, slab=-1)


def test_bands_recover_decay_lengths_and_the_two_region_fit(rng):
    from granshear.fit import synthetic_profiles

    y = np.arange(0.5, 16, 1.0)
    v, s = 0.2 * np.exp(-y / 2.5), 0.05 * np.exp(-y / 4.0)
    exp_layer = pd.DataFrame({"y": y, "n_samples": 1000, "V": v, "V_err": 0.02 * v,
                              "dv_par": s, "dv_par_err": 0.02 * s, "dv_perp": s,
                              "dv_perp_err": 0.02 * s, "layer": "depth 0-2", "depth": 1.0})
    m = synthetic_profiles(delta=3.5, y_w=3.0, beta=1.5, height=16.0, U=0.2, A=0.06, y=y,
                           sigma_v=0.002, sigma_dv=0.001, rng=rng)
    two = pd.DataFrame({"y": y, "n_samples": 1000, "V": m["v"], "V_err": m["v_err"],
                        "dv_par": m["dv_perp"], "dv_par_err": m["dv_perp_err"],
                        "dv_perp": m["dv_perp"], "dv_perp_err": m["dv_perp_err"],
                        "layer": "top", "depth": np.nan})
    b = layer_bands(pd.concat([exp_layer, two]), gap=16.0).set_index("layer")
    assert b.loc["depth 0-2", "lambda_V"] == pytest.approx(2.5, rel=1e-6)
    assert b.loc["depth 0-2", "lambda_T"] == pytest.approx(4.0, rel=1e-6)
    assert b.loc["depth 0-2", "depth"] == 1.0
    top = b.loc["top"]
    assert top["delta"] == pytest.approx(3.5, abs=3 * top["delta_err"] + 0.05)
    assert top["beta"] == pytest.approx(1.5, abs=3 * top["beta_err"] + 0.05)
    assert top["alpha"] == pytest.approx(1 / (2 * top["beta"] - 1), rel=1e-9)
    with pytest.raises(InvalidParameterError, match="gap"):
        layer_bands(exp_layer, gap=1.0)


def test_a_layer_that_cannot_be_fitted_keeps_its_reason():
    t = pd.DataFrame({"y": [0.5, 1.5], "n_samples": 10, "V": [0.1, 0.05], "V_err": 0.01,
                      "dv_par": 0.01, "dv_par_err": 0.001, "dv_perp": 0.01,
                      "dv_perp_err": 0.001, "layer": "top"})
    b = layer_bands(t, gap=10.0).iloc[0]
    assert b["fit_status"].startswith("not fitted") and math.isnan(b["delta"])
    assert math.isnan(b["lambda_V"])  # two bins: no decay length either


def test_slab_and_annulus_are_sorted_into_cells(tmp_path):
    from granshear.dem.gravity_study import split_gravity_runs

    base = [fake_run(tmp_path / f"fc_U{u}", U=u, friction=0.4) for u in (0.05, 0.2, 0.8)]
    big = fake_run(tmp_path / "fs_lx16", U=0.2, friction=0.38,
                   cfg=GravityCellConfig(lx=16, gap=10, fill_height=8, speed=0.2))
    slab = fake_run(tmp_path / "slab", U=0.2, friction=0.36,
                    cfg=GravityCellConfig(lx=20, gap=16, fill_height=20, speed=0.2))
    ann = fake_run(tmp_path / "ann", U=0.2, friction=0.5,
                   cfg=GravityCellConfig(geometry="annular", inner_radius=10, gap=16,
                                         fill_height=8, speed=0.2))
    s = split_gravity_runs([*base, big, slab, ann])
    assert s["flow_curve"] == base
    assert s["cells"] == [slab, ann]
    assert sorted(p.name for p in s["finite_size"]) == ["fc_U0.2", "fs_lx16"]


def _write_run_dump(d: Path, cfg, cols):
    frames = cols["x"].shape[0]
    out = []
    for k in range(frames):
        out += ["ITEM: TIMESTEP", str(100 * k), "ITEM: NUMBER OF ATOMS", str(cols["x"].shape[1]),
                "ITEM: BOX BOUNDS pp ff mm", "0 6", "-1 9", "0 30",
                "ITEM: ATOMS " + " ".join(GRAVITY_DUMP_COLUMNS)]
        a = np.column_stack([cols[c][k] for c in GRAVITY_DUMP_COLUMNS])
        out += [" ".join(f"{v:.8g}" for v in row) for row in a]
    work = d / "lammps"
    work.mkdir()
    (work / "dump_3.txt").write_text("\n".join(out) + "\n")
    (work / "state.json").write_text(json.dumps(
        {"config": cfg.as_dict(), "segments": [{"kind": "production", "index": 3}]}))


def test_study_writes_bands_at_depth_and_the_friction_against_the_base_cell(tmp_path, rng):
    cfg = GravityCellConfig(lx=6, gap=8, fill_height=8, speed=0.2)
    cell = fake_run(tmp_path / "slab", U=0.2, friction=0.36, err=0.004, cfg=cfg)
    _profiles(cell, 2.0, 3.0)
    _write_run_dump(cell, cfg, _bed(rng, cfg, frames=8, n=2000))
    ref = fake_run(tmp_path / "fc_U0.2", U=0.2, friction=0.38)
    other = fake_run(tmp_path / "fc_U0.8", U=0.8, friction=0.43)
    # a finite-size table quoting 7% on the friction, as write_finite_size leaves it
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "gravity_finite_size.csv.meta.json").write_text(json.dumps(
        {"diagnostics": {"summary": {"top": {"friction": {"finite_size_error_relative": 0.07}},
                                     "bulk": {"friction": {"finite_size_error_relative": 0.07}}}}}))
    w = write_cells_study([cell], tmp_path / "out", reference_dirs=[ref, other])
    assert w["gravity_cells.csv"] == len(pd.read_csv(tmp_path / "out" / "gravity_cells.csv"))
    t = pd.read_csv(tmp_path / "out" / "gravity_cells.csv").set_index("layer")
    assert {"top", "bulk", "depth 0-2", "depth 2-4"} <= set(t.index)
    assert t.loc["top", "lambda_V"] == pytest.approx(2.0, rel=1e-5)
    assert t.loc["depth 2-4", "lambda_V"] == pytest.approx(2.0, rel=0.1)
    assert t.loc["depth 2-4", "P_litho"] > t.loc["depth 0-2", "P_litho"] > 0
    assert (t["n_grains"] == cfg.n_grains).all() and (t["gap"] == 8).all()
    side = json.loads((tmp_path / "out" / "gravity_cells.csv.meta.json").read_text())
    against = side["diagnostics"]["runs"]["slab"]["against_base_cell"]
    assert [a["reference"] for a in against] == ["fc_U0.2"]  # same wall speed only
    a = against[0]
    assert a["difference"] == pytest.approx(-0.02)
    # no wall series in these fake runs: the propagated errors (0.004 and 0.01) are used
    assert a["reference_err"] == 0.01 and a["sigma"] == pytest.approx(-0.02 / math.hypot(0.004, 0.01))
    # quoted: 0.38 x 7% (size) with the reference's statistical error
    assert a["quoted_error"] == pytest.approx(math.hypot(0.38 * 0.07, 0.01))
    assert a["within_quoted_error"] is True
    assert side["diagnostics"]["runs"]["slab"]["theories_at_P_mid"]["mu_i_friction"] > 0.38
    prof = pd.read_csv(tmp_path / "out" / "gravity_cells_profiles.csv")
    assert set(prof["run"]) == {"slab"} and "depth 0-2" in set(prof["layer"])


_VAL = Path(__file__).resolve().parents[2] / "docs" / "validation"


@pytest.mark.skipif(not (_VAL / "gravity_cells.csv").exists(),
                    reason="the large-cell table is not committed")
def test_committed_cell_bands_regenerate_from_the_committed_profiles():
    t = pd.read_csv(_VAL / "gravity_cells.csv")
    prof = pd.read_csv(_VAL / "gravity_cells_profiles.csv")
    assert {"top", "bulk"} <= set(t["layer"])
    for run, rows in t.groupby("run"):
        q = prof[prof["run"] == run]
        again = layer_bands(q, gap=float(rows["gap"].iloc[0])).set_index("layer")
        for r in rows.itertuples():
            for col in ("lambda_V", "lambda_T", "delta", "y_w", "beta"):
                want = getattr(r, col)
                if math.isfinite(want):
                    assert again.loc[r.layer, col] == pytest.approx(want, rel=2e-3), (run, r.layer, col)


def test_report_row_per_cell(tmp_path, rng):
    from granshear.dem.report import load_validation, validation_html

    cfg = GravityCellConfig(geometry="annular", inner_radius=6, gap=8, fill_height=8,
                            speed=0.2)
    cell = fake_run(tmp_path / "ann", U=0.2, friction=0.45, err=0.004, cfg=cfg)
    _profiles(cell, 2.0, 3.0)
    _write_run_dump(cell, cfg, _bed(rng, cfg, frames=8, n=2000))
    ref = fake_run(tmp_path / "fc_U0.2", U=0.2, friction=0.38)
    write_cells_study([cell], tmp_path / "val", reference_dirs=[ref])
    text = validation_html(load_validation(tmp_path / "val"))
    assert "annulus R = 6 d, gap 8 d" in text and "0.45 ± 0.004" in text
    assert "base cell (" in text and "0.38" in text and "delta 4.7" in text


def test_cells_against_each_other_the_theories_and_their_cost(tmp_path, rng):
    from granshear.cli import main

    slab_cfg = GravityCellConfig(lx=6, gap=10, fill_height=8, speed=0.2)
    ann_cfg = GravityCellConfig(geometry="annular", inner_radius=6, gap=10, fill_height=8,
                                speed=0.2)
    slab = fake_run(tmp_path / "slab", U=0.2, friction=0.36, err=0.004, cfg=slab_cfg)
    ann = fake_run(tmp_path / "ann", U=0.2, friction=0.45, err=0.003, cfg=ann_cfg)
    for d, cfg in ((slab, slab_cfg), (ann, ann_cfg)):
        _profiles(d, 2.0, 3.0)
        _write_run_dump(d, cfg, _bed(rng, cfg, frames=8, n=2000))
    # the cost: give the annulus' segments their steps (fake_run writes wall-clock only)
    meta = ann / "gravity_profiles.csv.meta.json"
    side = json.loads(meta.read_text())
    for s, n in zip(side["diagnostics"]["segments"], (100, 200, 200, 300)):
        s["steps"] = n
    meta.write_text(json.dumps(side))
    write_cells_study([slab, ann], tmp_path / "out")
    runs = json.loads((tmp_path / "out" / "gravity_cells.csv.meta.json").read_text()
                      )["diagnostics"]["runs"]
    a = runs["ann"]["against_cells"]
    assert [x["reference"] for x in a] == ["slab"]
    assert a[0]["difference"] == pytest.approx(0.09)
    assert a[0]["sigma"] == pytest.approx(0.09 / math.hypot(0.003, 0.004))
    assert "within_quoted_error" not in a[0]  # no size error quoted between cells
    assert runs["slab"]["against_cells"][0]["difference"] == pytest.approx(-0.09)
    th = runs["ann"]["against_theories"]["mu_i_friction"]
    assert th["theory"] == pytest.approx(runs["ann"]["theories_at_P_mid"]["mu_i_friction"])
    assert th["sigma"] == pytest.approx((0.45 - th["theory"]) / 0.003)
    cost = runs["ann"]["throughput"]
    n = ann_cfg.n_grains
    assert cost["atom_steps"] == 800 * n and cost["wallclock_s"] == pytest.approx(80.0)
    assert cost["atom_steps_per_s"] == pytest.approx(800 * n / 80.0)
    # the top layer as `granshear fit` reads it: the CLI gives the table's top-row fit
    top = tmp_path / "out" / "gravity_cells_top_ann.csv"
    assert main(["fit", str(top), "--height", "10", "-o", str(tmp_path / "fit.json")]) == 0
    fit = json.loads((tmp_path / "fit.json").read_text())
    row = pd.read_csv(tmp_path / "out" / "gravity_cells.csv").query(
        "run == 'ann' and layer == 'top'").iloc[0]
    assert fit["delta"] == pytest.approx(row["delta"], rel=1e-4)
    assert fit["alpha"] == pytest.approx(row["alpha"], rel=1e-4)
    from granshear.dem.report import load_validation, validation_html

    text = validation_html(load_validation(tmp_path / "out"))
    assert f"slab ({slab_cfg.n_grains} grains) 0.36 (+" in text  # the annulus' row
