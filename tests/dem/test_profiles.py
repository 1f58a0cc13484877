"""Parsers, binning, block errors, steady-state test and study fits on synthetic data."""

import math

import numpy as np
import pytest

from granshear.dem import bin_profiles, block_mean, read_dump, read_series, slab_volume, steady_test
from granshear.dem.script import DUMP_COLUMNS, SERIES_COLUMNS
from granshear.dem.study import fit_decay_length, fit_power_law
from granshear.errors import InputDataError, InvalidParameterError


def _write_dump(path, frames, rng):
    out = []
    for k, data in enumerate(frames):
        order = rng.permutation(len(data))  # unsorted ids, as without dump_modify sort
        out += ["ITEM: TIMESTEP", str(100 * k), "ITEM: NUMBER OF ATOMS", str(len(data)),
                "ITEM: BOX BOUNDS pp mm pp", "0 5", "-1 9", "0 5",
                "ITEM: ATOMS " + " ".join(DUMP_COLUMNS)]
        out += [" ".join(f"{v:.10g}" for v in row) for row in data[order]]
    path.write_text("\n".join(out) + "\n")


def test_read_dump_sorts_ids(tmp_path, rng):
    frames = []
    for _ in range(3):
        a = rng.normal(size=(6, len(DUMP_COLUMNS)))
        a[:, 0] = np.arange(1, 7)
        frames.append(a)
    _write_dump(tmp_path / "d.txt", frames, rng)
    f = read_dump(tmp_path / "d.txt")
    assert f.n_frames == 3 and list(f.steps) == [0, 100, 200]
    for k in range(3):
        np.testing.assert_allclose(f["vx"][k], frames[k][:, 6], rtol=1e-9)
        np.testing.assert_array_equal(f["id"][k], np.arange(1, 7))
    np.testing.assert_allclose(f.box[0], [[0, 5], [-1, 9], [0, 5]])


def test_read_dump_rejects_truncated_and_foreign_files(tmp_path, rng):
    a = np.ones((4, len(DUMP_COLUMNS)))
    a[:, 0] = np.arange(1, 5)
    _write_dump(tmp_path / "d.txt", [a, a], rng)
    lines = (tmp_path / "d.txt").read_text().splitlines()
    (tmp_path / "t.txt").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(InputDataError, match="whole frames"):
        read_dump(tmp_path / "t.txt")
    (tmp_path / "x.txt").write_text("hello\n" * 20)
    with pytest.raises(InputDataError, match="TIMESTEP"):
        read_dump(tmp_path / "x.txt")


def test_read_series(tmp_path):
    rows = np.arange(3 * len(SERIES_COLUMNS), dtype=float).reshape(3, -1)
    text = "# Time-averaged data\n# TimeStep ...\n" + "\n".join(
        " ".join(str(v) for v in r) for r in rows)
    (tmp_path / "w.dat").write_text(text + "\n")
    s = read_series(tmp_path / "w.dat")
    np.testing.assert_array_equal(s["p_top"], rows[:, SERIES_COLUMNS.index("p_top")])
    (tmp_path / "bad.dat").write_text("1 2 3\n")
    with pytest.raises(InputDataError, match="columns"):
        read_series(tmp_path / "bad.dat")


def test_slab_volume_exact():
    a, yc = 0.6, 0.1
    full = 4 / 3 * math.pi * a**3
    assert slab_volume(yc, a, -5, 5) == pytest.approx(full, rel=1e-14)
    assert slab_volume(yc, a, yc, 5) == pytest.approx(full / 2, rel=1e-14)
    edges = np.linspace(-1, 1, 9)
    parts = [slab_volume(yc, a, lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]
    assert sum(parts) == pytest.approx(full, rel=1e-13)
    h = 0.2  # cap of height h: pi h^2 (3a - h)/3
    assert slab_volume(yc, a, yc + a - h, 9) == pytest.approx(math.pi * h * h * (3 * a - h) / 3)


def test_block_mean():
    m, se = block_mean(np.repeat([1.0, 3.0], 50), 2)
    assert m == 2.0 and se == pytest.approx(1.0)
    with pytest.raises(InvalidParameterError):
        block_mean([1.0], 4)


def test_bin_profiles_recovers_known_flow(rng):
    """Linear shear + Gaussian fluctuations of known size; uniform grains in a slab."""
    F, N, H, area = 40, 3000, 10.0, 25.0
    y = rng.uniform(0.0, H, size=(F, N))
    sig = np.array([0.05, 0.03, 0.02])
    V = 0.5 - 0.04 * y
    vel = rng.normal(size=(F, N, 3)) * sig
    vel[..., 0] += V
    radius = np.full(N, 0.5)
    prof = bin_profiles(y, vel, radius, edges=np.arange(0.0, H + 1e-9, 1.0), area=area,
                        n_blocks=8, speed_unit=1.0, rho0d3=2.0, p_bottom=1.0)
    t = prof.table.iloc[1:-1]  # packing is depleted within a radius of the slab ends
    np.testing.assert_allclose(t["V"], 0.5 - 0.04 * t["y"], atol=4 * t["V_err"].max())
    for comp, s in zip(("dvx", "dvy", "dvz"), sig):
        # shear broadening (0.04^2/12 in the variance) must be removed for dvx
        np.testing.assert_allclose(t[comp], s, rtol=0.03)
        assert np.all(np.abs(t[comp] - s) < 5 * t[f"{comp}_err"])
    T_true = 2.0 * (sig**2).sum() / 3  # rho0 T / P_ref with m = 1
    np.testing.assert_allclose(t["T"], T_true, rtol=0.03)
    np.testing.assert_allclose(t["x"], t["T"] / 1.0)
    phi_true = N * math.pi / 6 / (area * H)
    np.testing.assert_allclose(t["phi"], phi_true, rtol=0.02)
    assert prof.table["n"].sum() == F * N


def test_bin_profiles_pressure_grows_with_body_force(rng):
    F, N = 4, 500
    y = rng.uniform(0, 10, size=(F, N))
    vel = rng.normal(size=(F, N, 3)) * 0.01
    prof = bin_profiles(y, vel, np.full(N, 0.5), edges=np.arange(0, 10.01, 1.0), area=25.0,
                        n_blocks=2, p_bottom=1.0, body_force=0.1)
    p = prof.table["pressure"].to_numpy()
    assert np.all(np.diff(p) > 0)
    total = 0.1 * N * 1.0 / 25.0  # weight per area of N unit masses
    assert p[-1] - p[0] == pytest.approx(total * 0.9, rel=0.1)


def test_bin_profiles_validates(rng):
    y = rng.uniform(size=(3, 5))
    with pytest.raises(InputDataError):
        bin_profiles(y, np.zeros((3, 5, 2)), 0.5, edges=[0, 1], area=1.0, n_blocks=2)
    with pytest.raises(InvalidParameterError, match="n_blocks"):
        bin_profiles(y, np.zeros((3, 5, 3)), 0.5, edges=[0, 1], area=1.0, n_blocks=5)
    with pytest.raises(InvalidParameterError, match="edges"):
        bin_profiles(y, np.zeros((3, 5, 3)), 0.5, edges=[1, 0], area=1.0, n_blocks=2)


def _series(rng, sigma, gap, n=40):
    s = {c: np.zeros(n) for c in SERIES_COLUMNS}
    s["sigma_bottom"] = sigma + 0.01 * rng.normal(size=n)
    s["sigma_top"] = sigma + 0.01 * rng.normal(size=n)
    s["y_top"] = gap + 0.001 * rng.normal(size=n)
    return s


def test_steady_test(rng):
    ok, det = steady_test(_series(rng, 0.2, 10.0), _series(rng, 0.2, 10.0), "pressure")
    assert ok and det["sigma"]["passed"] and det["gap"]["passed"]
    ok, det = steady_test(_series(rng, 0.2, 11.0), _series(rng, 0.2, 10.0), "pressure")
    assert not ok and not det["gap"]["passed"]
    ok, det = steady_test(_series(rng, 0.1, 10.0), _series(rng, 0.2, 10.0), "pressure")
    assert not det["sigma"]["passed"]
    # a strongly drifting previous segment must not widen the tolerance
    drift = _series(rng, 0.2, 10.0)
    drift["y_top"] = np.linspace(18.0, 10.5, 40)
    drift["sigma_bottom"] = drift["sigma_top"] = np.linspace(0.0, 0.15, 40)
    ok, det = steady_test(drift, _series(rng, 0.2, 10.0), "pressure")
    assert not det["gap"]["passed"] and not det["sigma"]["passed"]
    # nor may a drift inside the last segment pass
    last = _series(rng, 0.2, 10.0)
    last["y_top"] = np.linspace(10.2, 9.8, 40)
    ok, det = steady_test(_series(rng, 0.2, 10.0), last, "pressure")
    assert not det["gap"]["passed"]


def test_fit_power_law_and_decay_length():
    x = np.array([0.1, 0.2, 0.4, 0.8])
    a, ae, A = fit_power_law(x, 3 * x**2)
    assert a == pytest.approx(2, abs=1e-10) and A == pytest.approx(3, rel=1e-9)
    y = np.linspace(2, 14, 13)
    s = 0.3 * np.exp(-y / 4.0) + 0.01 * np.exp((y - 14) / 4.0)
    dl, dl_err = fit_decay_length(y, s, 1e-4 * np.ones_like(y))
    assert dl == pytest.approx(4.0, rel=0.01)


def test_crossover_fit_recovers_the_closure_viscosity():
    from granshear.dem.study import _crossover_fit

    x = np.geomspace(1e-3, 0.05, 6)
    eta = 0.9 / x + 0.002 / x**2.1
    fit = _crossover_fit(x, eta)
    assert fit["beta"] == pytest.approx(2.1, rel=1e-4)
    assert fit["eta0"] == pytest.approx(0.9, rel=1e-4)
    assert fit["eta1"] == pytest.approx(0.002, rel=1e-3)
