"""Stress, shear-rate and fluidity fields per bin, on synthetic frames of known answer."""

import math

import numpy as np
import pandas as pd
import pytest

from granshear.dem.config import DENSITY
from granshear.dem.fluidity import stress_fields, weight_check, zhang_kamrin_test
from granshear.dem.gravity import STRESS_DUMP_COLUMNS
from granshear.errors import InputDataError, InvalidParameterError

from .test_smoke import needs_lammps

LX, GAP, H = 6.0, 8.0, 4.0


def synthetic(rng, *, frames=16, n=3000, gdot=0.3, sigma_v=0.05, S=None):
    """Grains of diameter 1 uniform in the box, vx = gdot (GAP - y) + noise, constant S."""
    S = S if S is not None else (-2.0, -1.5, -3.0, 0.4, 0.0, 0.0)
    y = rng.uniform(0, GAP, (frames, n))
    z = rng.uniform(0, H, (frames, n))
    out = {"radius": np.full((frames, n), 0.5), "y": y, "z": z,
           "vx": gdot * (GAP - y) + sigma_v * rng.standard_normal((frames, n)),
           "vy": sigma_v * rng.standard_normal((frames, n)),
           "vz": sigma_v * rng.standard_normal((frames, n))}
    for col, s in zip(STRESS_DUMP_COLUMNS, S):
        out[col] = np.full((frames, n), s)
    return out


def test_contact_stress_is_the_bin_sum_over_the_bin_volume(rng):
    fr = synthetic(rng, sigma_v=0.0, gdot=0.0)
    t = stress_fields(fr, lx=LX, y_edges=np.arange(0, GAP + 0.1, 2.0),
                      z_edges=np.arange(0, H + 0.1, 2.0), n_blocks=4)
    # per grain S, (n / (GAP H)) grains per unit (y, z) area per frame, bin volume LX * 2 * 2
    density = 3000 / (GAP * H * LX)
    assert np.allclose(t["sxy"] / density, 0.4, rtol=0.08)
    p = -(-2.0 - 1.5 - 3.0) / 3 * density
    assert np.allclose(t["p"], p, rtol=0.08)
    assert np.allclose(t["mu"], 0.4 / (6.5 / 3), rtol=1e-9)  # same count cancels exactly
    phi = density * math.pi / 6
    assert np.allclose(t["phi"], phi, rtol=0.08)
    assert (t["gdot"] == 0).all() and (t["g"] == 0).all()


def test_kinetic_part_uses_fluctuations_about_the_bin_mean(rng):
    sv = 0.2
    fr = synthetic(rng, sigma_v=sv, gdot=1.0, S=(0, 0, 0, 0, 0, 0))
    t = stress_fields(fr, lx=LX, y_edges=np.arange(0, GAP + 0.01, 0.5),
                      z_edges=[0, H], n_blocks=4)
    density_m = 3000 / (GAP * H * LX)  # unit-diameter grains have m = 1
    # -sigma_yy = rho <dvy^2>, the mean flow does not count
    assert np.allclose(-t["syy"] / density_m, sv**2, rtol=0.1)
    # along x, the mean gradient inside a bin adds (gdot dy)^2/12
    assert np.allclose(-t["sxx"] / density_m, sv**2 + 0.5**2 / 12, rtol=0.1)
    assert np.allclose(t["gdot"], 1.0, rtol=0.05)
    assert np.allclose(t["dv"], math.sqrt(3 * sv**2 + 0.5**2 / 12), rtol=0.05)
    # kinetic shear stress vanishes for uncorrelated fluctuations
    assert np.abs(t["sxy"]).max() < 0.1 * np.abs(t["syy"]).min()
    assert np.isfinite(t["p_err"]).all() and (t["p_err"] > 0).all()


def test_fluidity_is_shear_rate_over_friction(rng):
    fr = synthetic(rng, sigma_v=0.05, gdot=0.3)
    t = stress_fields(fr, lx=LX, y_edges=np.arange(0, GAP + 0.01, 1.0), z_edges=[0, 2, H])
    inner = t[(t["y"] > 1) & (t["y"] < GAP - 1)]
    assert np.allclose(inner["g"], inner["gdot"] / inner["mu"], rtol=1e-12)
    assert np.allclose(inner["g"], 0.3 / inner["mu"], rtol=0.1)
    assert np.allclose(inner["g_d_over_dv"], inner["g"] / inner["dv"], rtol=1e-12)


def test_bad_input():
    fr = {"y": np.zeros((2, 3))}
    with pytest.raises(InputDataError, match="dump_stress"):
        stress_fields(fr, lx=4, y_edges=[0, 1], z_edges=[0, 1])
    fr = synthetic(np.random.default_rng(0), frames=2, n=10)
    with pytest.raises(InvalidParameterError, match="uniform"):
        stress_fields(fr, lx=4, y_edges=[0, 1, 3], z_edges=[0, 1])
    with pytest.raises(InvalidParameterError, match="z_edges"):
        stress_fields(fr, lx=4, y_edges=[0, 1], z_edges=[1, 0])


def test_weight_check_of_a_hydrostatic_column():
    """sigma_zz = -rho_s g phi (h - z) is the weight above: ratio 1 everywhere."""
    z = np.arange(0.5, 8, 1.0)
    ys = np.arange(0.5, 4, 1.0)
    phi = 0.6
    rows = [{"y": y, "z": zz, "phi": phi, "szz": -DENSITY * phi * (8 - zz), "p": 1.0}
            for y in ys for zz in z]
    w = weight_check(pd.DataFrame(rows), width=4.0)
    assert np.allclose(w["ratio"], 1.0, rtol=1e-12)
    w2 = weight_check(pd.DataFrame(rows), width=4.0, gravity=0.5)
    assert np.allclose(w2["ratio"], 2.0, rtol=1e-12)
    from granshear.dem.fluidity import lithostatic_gradient

    g = lithostatic_gradient(w, z_min=1, z_max=7)
    assert g["ratio"] == pytest.approx(1.0, rel=1e-12) and g["slabs"] == 6
    assert lithostatic_gradient(w, z_min=1, z_max=7, gravity=2.0)["ratio"] == pytest.approx(0.5)
    with pytest.raises(InvalidParameterError, match="slab"):
        lithostatic_gradient(w, z_min=3.1, z_max=3.2)


def test_zhang_kamrin_collapse_detected(rng):
    """Bins built with g = F(phi) dv/d collapse; bins with g independent of dv do not."""
    n = 60
    phi = rng.uniform(0.54, 0.60, n)
    dv = np.exp(rng.uniform(-4, -1, n))
    F = np.exp(2.0 - 8.0 * phi)
    t = pd.DataFrame({"phi": phi, "dv": dv, "g": F * dv, "g_d_over_dv": F,
                      "p": np.exp(rng.uniform(0, 2, n))})
    r = zhang_kamrin_test(t)
    assert r["spread_ln_F_about_line"] < 1e-9
    assert r["F_line"]["b"] == pytest.approx(-8.0)
    assert r["g_vs_dv_exponent"] == pytest.approx(1.0, abs=0.2)
    assert abs(r["pressure_exponent"]) < 1e-9
    bad = t.assign(g=0.1, g_d_over_dv=0.1 / dv)
    rb = zhang_kamrin_test(bad)
    assert rb["spread_ln_F_about_line"] > 0.5
    with pytest.raises(InputDataError, match="bins"):
        zhang_kamrin_test(t.iloc[:3])
    # a bin whose friction is within its error (g = gdot/mu unmeasured) is left out
    noisy = t.assign(mu=0.3, mu_err=0.01, gdot=0.1, gdot_err=0.001)
    noisy.loc[0, ["mu", "g_d_over_dv"]] = [0.005, 1e3]
    r2 = zhang_kamrin_test(noisy)
    assert r2["bins"] == n - 1 and r2["left_out"] == 1
    assert r2["spread_ln_F_about_line"] < 1e-9


@needs_lammps
def test_settled_bed_carries_its_weight(tmp_path):
    """LAMMPS: in a poured, settled bed the slabs' vertical stress is the weight above.

    110 grains, 5 d x 4 d x 5 d; interior slabs (the floor's slab takes half its
    contacts with the glued floor, the surface slab is partly empty) carry
    0.87-0.98 of the weight above in this run, the side walls the rest (Janssen).
    """
    from granshear.dem.gravity import GravityCellConfig, dump_columns
    from granshear.dem.gravity_run import run_gravity_cell
    from granshear.dem.parse import read_dump

    c = GravityCellConfig(lx=5, gap=5, fill_height=5, settle_time=8, segment_time=2,
                          production_time=2, frames=6, min_segments=1, max_segments=1,
                          overlap_target=5e-4, speed=0.0, dump_stress=True)
    s = run_gravity_cell(c, tmp_path, force=True)
    prod = [x for x in s["segments"] if x["kind"] == "production"][0]
    fr = read_dump(tmp_path / "lammps" / f"dump_{prod['index']}.txt", dump_columns(c))
    f = stress_fields(fr.columns, lx=c.lx_lattice, y_edges=np.arange(0, c.gap + 1e-9, 1.0),
                      z_edges=np.arange(0, c.fill_height + 3, 1.0), n_blocks=3, min_count=1)
    w = weight_check(f, width=c.gap - 1)
    inner = w[(w["z"] > 1) & (w["z"] < s["surface_height"] - 1)]
    assert len(inner) >= 2
    assert ((inner["ratio"] > 0.75) & (inner["ratio"] < 1.1)).all()
    # the stress is compressive and isotropic to within a factor 2 (Janssen K ~ 0.5-1)
    assert (inner["sigma_zz"] < 0).all()
    assert ((inner["p"] / -inner["sigma_zz"] > 0.5) & (inner["p"] / -inner["sigma_zz"] < 1.5)).all()
    # the same through the run-folder wrapper, in coarse bins
    from granshear.dem.fluidity import run_fields

    t = run_fields(tmp_path, bin_width=2.5, bin_height=2.5, n_blocks=2, wall_margin=0.5)
    assert {"bulk", "g", "p_err"} <= set(t.columns)
    assert (t["p"].dropna() > 0).all() and t["p"].notna().sum() >= 2


def test_run_fields_refuses_a_run_without_stresses(tmp_path):
    import json

    from granshear.dem.fluidity import run_fields
    from granshear.dem.gravity import GravityCellConfig

    side = {"parameters": GravityCellConfig().as_dict(), "diagnostics": {}}
    (tmp_path / "gravity_profiles.csv.meta.json").write_text(json.dumps(side))
    with pytest.raises(InputDataError, match="dump_stress"):
        run_fields(tmp_path)


def _ring(rng, *, R=6.0, frames=8, n=6000, omega=0.0, tau=0.0, shear=0.0):
    """Grains uniform in area in the annulus R < r < R + GAP, swirling at v_theta =
    omega r + shear (R + GAP - r), each carrying the contact stress of a pure azimuthal
    shear sigma_r theta = tau on a pressure of 2, in Cartesian components."""
    r = np.sqrt(rng.uniform(R**2, (R + GAP) ** 2, (frames, n)))
    th = rng.uniform(0, 2 * np.pi, (frames, n))
    c, s = np.cos(th), np.sin(th)
    vt = omega * r + shear * (R + GAP - r)
    out = {"radius": np.full((frames, n), 0.5), "x": r * c, "y": r * s,
           "z": rng.uniform(0, H, (frames, n)), "vx": -s * vt, "vy": c * vt,
           "vz": np.zeros((frames, n))}
    # sigma = -2 I + tau (e_r e_theta + e_theta e_r)
    out.update(zip(STRESS_DUMP_COLUMNS, (-2 - 2 * tau * s * c, -2 + 2 * tau * s * c,
                                         np.full_like(r, -2.0), tau * (c * c - s * s),
                                         0 * r, 0 * r)))
    return out


def test_annulus_fields_rotate_the_stress_and_see_no_shear_in_a_rigid_rotation(rng):
    from granshear.dem.fluidity import cylindrical_frames

    R = 6.0
    kw = dict(lx=None, y_edges=np.arange(0, GAP + 0.1, 1.0), z_edges=[0.0, H], n_blocks=4,
              inner_radius=R)
    rigid = stress_fields(cylindrical_frames(_ring(rng, omega=0.05, tau=0.3), inner_radius=R),
                          **kw)
    # v_theta = omega r: no strain (the planar dV/dy would be omega = 0.05).  What is left
    # is the bins' mean radius lying off their centres (uniform in area: dr^2/(12 r)) and
    # the one-sided differences at the two edge bins: below 2% of omega
    assert np.nanmax(np.abs(rigid["gdot"])) < 0.02 * 0.05
    n = len(_ring(rng)["x"][0])
    r_c = R + rigid["y"]
    # the ring's volume 2 pi r dr dz, the stress sums of the grains in it: sigma = S N / V
    expect_n = 8 * n * 2 * r_c * 1.0 / ((R + GAP) ** 2 - R**2)
    np.testing.assert_allclose(rigid["n_samples"], expect_n, rtol=0.08)
    vol = 2 * np.pi * r_c * 1.0 * H
    np.testing.assert_allclose(rigid["sxy"], 0.3 * rigid["n_samples"] / 8 / vol, rtol=1e-9)
    np.testing.assert_allclose(rigid["syy"], -2 * rigid["n_samples"] / 8 / vol, rtol=1e-9)
    sheared = stress_fields(cylindrical_frames(_ring(rng, shear=0.02), inner_radius=R), **kw)
    # v = s (R + GAP - r): r d(v/r)/dr = -s (R + GAP)/r; interior bins (centred
    # differences); 1%: the bins' mean radius off their centres, as above
    inner = sheared.iloc[1:-1]
    np.testing.assert_allclose(inner["gdot"], 0.02 * (R + GAP) / (R + inner["y"]), rtol=0.01)
    with pytest.raises(InvalidParameterError, match="inner_radius"):
        stress_fields(cylindrical_frames(_ring(rng), inner_radius=R), **{**kw, "inner_radius": -1})
