"""The camera on a DEM run (granshear.dem.render), on hand-made run folders."""

import json

import numpy as np
import pandas as pd
import pytest

from granshear.cli import main
from granshear.dem.config import CellConfig
from granshear.dem.gravity import GravityCellConfig
from granshear.dem.render import Camera, render_run
from granshear.dem.script import DUMP_COLUMNS, SERIES_COLUMNS
from granshear.errors import InputDataError, InvalidParameterError

CFG = CellConfig(geometry="annular", mode="volume", inner_radius=4.0, gap=4.0, lz=6.0,
                 n_grains=10)


def _run_folder(tmp_path, frames, dump_every=10):
    """A run folder with a production dump of the given frames (lists of atom rows)."""
    work = tmp_path / "run" / "lammps"
    work.mkdir(parents=True)
    state = {"config": CFG.as_dict(),
             "segments": [{"index": 0, "kind": "production", "steps": dump_every * len(frames),
                           "dump_every": dump_every}]}
    (work / "state.json").write_text(json.dumps(state))
    s = np.zeros((4, len(SERIES_COLUMNS)))
    s[:, SERIES_COLUMNS.index("y_bottom")] = 4.0
    s[:, SERIES_COLUMNS.index("y_top")] = 8.0
    np.savetxt(work / "walls_0.dat", s)
    lz = CFG.box[1]
    lines = []
    for k, atoms in enumerate(frames):
        lines += ["ITEM: TIMESTEP", str(k * dump_every), "ITEM: NUMBER OF ATOMS",
                  str(len(atoms)), "ITEM: BOX BOUNDS pp pp pp", "-9 9", "-9 9", f"0 {lz}",
                  "ITEM: ATOMS " + " ".join(DUMP_COLUMNS)]
        lines += [" ".join(f"{v:.7g}" for v in a) for a in atoms]
    (work / "dump_0.txt").write_text("\n".join(lines) + "\n")
    return tmp_path / "run", lz


def _atom(i, x, y, z, vx=0.0, vy=0.0):
    return (i, 1, 0.5, x, y, z, vx, vy, 0.0)


def test_positions_occlusion_and_sidecar(tmp_path):
    lz = CFG.box[1]
    # grain 1 on top, grain 2 half under it (0.6 d lower, 0.5 d aside), grain 3 deep
    frames = [[_atom(1, 6.0, 0.0, lz - 0.1, vx=0.2), _atom(2, 6.5, 0.0, lz - 0.9),
               _atom(3, -6.0, 0.0, lz - 1.9), _atom(4, 0.0, 6.0, lz - 3.5)]
              for _ in range(3)]
    run, _ = _run_folder(tmp_path, frames)
    cam = Camera(px_per_d=10, photons=1e6, read_noise=0.0, blur=0.0, supersample=3)
    res = render_run(run, tmp_path / "m.tif", camera=cam)
    g = res["geometry"]
    assert g["inner_radius_px"] == pytest.approx(40.0)
    assert g["px_per_d"] == 10 and g["n_frames"] == 3
    assert g["frame_interval_tau"] == pytest.approx(10 * CFG.timestep)
    truth = pd.read_csv(res["truth"])
    cx, cy = g["center_px"]
    t0 = truth[truth.frame == 0].set_index("particle")
    assert set(t0.index) == {1, 2}          # the layer (thickness 1 d); 3 and 4 are below it
    assert t0.loc[1, "x"] == pytest.approx(cx + 60.0, abs=1e-4)
    assert t0.loc[2, "x"] == pytest.approx(cx + 65.0, abs=1e-4)
    assert t0.loc[1, "visible"] == pytest.approx(1.0)
    # partly hidden by grain 1: grain 1's surface is above grain 2's wherever the discs
    # overlap (centres 0.8 d apart in depth, radius 0.5 d), so the hidden part is the lens
    # of two circles of radius 0.5 d, 0.5 d apart: visible 1 - 0.3071/0.7854 = 0.609
    # (the sub-pixel count, 1/30 d, is good to ~1 %; the test allowed 0.2-0.8 before review)
    r0, dist = 0.5, 0.5
    lens = 2 * r0**2 * np.arccos(dist / (2 * r0)) - dist / 2 * np.sqrt(4 * r0**2 - dist**2)
    assert t0.loc[2, "visible"] == pytest.approx(1 - lens / (np.pi * r0**2), abs=0.01)
    assert t0.loc[1, "vx"] == pytest.approx(0.2 * 10 * g["frame_interval_tau"], abs=1e-5)
    import tifffile

    movie = tifffile.imread(tmp_path / "m.tif")
    assert movie.shape == (3, *g["shape"]) and movie.dtype == np.uint8
    f = movie[0].astype(float)
    iy = int(round(cy))
    # the top grain is brighter than the one in the layer below (in shadow)
    top_peak = f[iy - 3:iy + 4, int(cx + 55):int(cx + 63)].max()
    deep_peak = f[iy - 3:iy + 4, int(cx - 64):int(cx - 56)].max()
    assert deep_peak < 0.5 * top_peak
    # the highlight is off-centre, towards the light (-x, -y)
    row = f[iy, int(cx + 52):int(cx + 66)]
    assert np.argmax(row) + cx + 52 < cx + 60
    side = json.loads((tmp_path / "m.tif.meta.json").read_text())
    assert side["diagnostics"]["camera_geometry"]["center_px"] == [cx, cy]


def test_bad_inputs_leave_nothing(tmp_path):
    lz = CFG.box[1]
    with pytest.raises(InputDataError, match="state.json"):
        render_run(tmp_path, tmp_path / "m.tif")
    run, _ = _run_folder(tmp_path, [[_atom(1, 6.0, 0.0, lz - 0.2)]] * 2)
    (run / "lammps" / "dump_0.txt").unlink()
    with pytest.raises(InputDataError, match="dump"):
        render_run(run, tmp_path / "m.tif")
    run2, _ = _run_folder(tmp_path / "b", [[_atom(1, 6.0, 0.0, lz - 0.2)]] * 2)
    with pytest.raises(InvalidParameterError, match="outside"):
        render_run(run2, tmp_path / "m.tif", camera=Camera(shape=(50, 50), center=(500, 500)))
    with pytest.raises(InvalidParameterError, match="px_per_d"):
        Camera(px_per_d=2)
    with pytest.raises(InvalidParameterError, match="TIFF"):
        render_run(run2, tmp_path / "m.png")
    assert not list(tmp_path.glob("m*"))
    # truncated dump: an error, and no movie left behind
    d = run2 / "lammps" / "dump_0.txt"
    d.write_text("\n".join(d.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(InputDataError, match="truncated"):
        render_run(run2, tmp_path / "m.tif")
    assert not list(tmp_path.glob("m*")) and not list(tmp_path.glob(".m*"))


def test_cli_render(tmp_path, capsys):
    lz = CFG.box[1]
    frames = [[_atom(1, 6.0 + 0.1 * k, 0.0, lz - 0.2), _atom(2, 0.0, 6.0, lz - 0.5)]
              for k in range(4)]
    run, _ = _run_folder(tmp_path, frames)
    out = tmp_path / "movie.tif"
    assert main(["dem", "render", str(run), "-o", str(out), "--stride", "2",
                 "--quiet"]) == 0
    assert "2 frames" in capsys.readouterr().out
    truth = pd.read_csv(tmp_path / "movie.truth.csv")
    assert sorted(truth.frame.unique()) == [0, 1]
    p1 = truth[truth.particle == 1].sort_values("frame")
    assert np.diff(p1["x"].to_numpy()) == pytest.approx([0.2 * 10])  # stride 2: 0.2 d
    assert main(["dem", "render", str(run), "-o", str(out), "--quiet"]) != 0  # exists
    assert main(["dem", "render", str(tmp_path / "none"), "-o", str(tmp_path / "x.tif"),
                 "--quiet"]) != 0
    err = capsys.readouterr().err
    assert "state.json" in err and "Traceback" not in err


GCFG = GravityCellConfig(geometry="planar", lx=8.0, gap=6.0, fill_height=4.0)


def _gravity_folder(tmp_path, frames, config=GCFG, dump_every=10, stress=True):
    """A 'granshear dem gravity' folder whose production dump holds the given frames."""
    from granshear.dem.gravity import dump_columns

    cfg = config.with_(dump_stress=stress)
    cols = dump_columns(cfg)
    work = tmp_path / "g" / "lammps"
    work.mkdir(parents=True)
    state = {"config": cfg.as_dict(),
             "segments": [{"index": 3, "kind": "production", "steps": dump_every * len(frames),
                           "dump_every": dump_every}]}
    (work / "state.json").write_text(json.dumps(state))
    lines = []
    for k, atoms in enumerate(frames):
        lines += ["ITEM: TIMESTEP", str(k * dump_every), "ITEM: NUMBER OF ATOMS",
                  str(len(atoms)), "ITEM: BOX BOUNDS pp ff mm", "0 8", "-1.5 7.5", "-1.5 12",
                  "ITEM: ATOMS " + " ".join(cols)]
        lines += [" ".join(f"{v:.7g}" for v in (*a, *([0.0] * (len(cols) - len(a)))))
                  for a in atoms]
    (work / "dump_3.txt").write_text("\n".join(lines) + "\n")
    return tmp_path / "g"


def test_gravity_free_surface_layer_is_what_the_camera_sees(tmp_path):
    """A planar gravity run filmed from above: the layer is the grains seen from above
    (>= half the disc through the z-buffer), the depth is below the local surface, the
    flow's period wraps across the frame and a grain crossing it starts a new track."""
    def frame(x5):
        return [_atom(1, 2.0, 2.0, 5.0),   # on top
                _atom(2, 2.3, 2.0, 4.2),   # under grain 1: 0.376 of its disc visible
                _atom(3, 5.0, 3.0, 3.6),   # in a hole beside grain 4: 0.963 visible
                _atom(4, 5.9, 3.0, 5.0),
                _atom(5, x5, 4.5, 5.0, vx=0.2)]  # crossing the periodic end x = 8
    run = _gravity_folder(tmp_path, [frame(7.9), frame(0.1)])
    cam = Camera(px_per_d=10, photons=1e6, read_noise=0.0, blur=0.0, supersample=3)
    res = render_run(run, tmp_path / "m.tif", camera=cam)
    g = res["geometry"]
    assert g["cell"] == "gravity" and g["geometry"] == "planar" and g["shape"] == [80, 80]
    assert g["frame_interval_tau"] == pytest.approx(10 * GCFG.timestep)
    assert g["fps_for_speeds"] == pytest.approx(1 / g["frame_interval_tau"])
    # the polar code's planar limit: a centre 1e7 px beyond the moving wall's row (y = 0)
    assert g["wall_row_px"] == pytest.approx(10.0)
    pe = g["polar_equivalent"]
    assert pe["center_px"][1] + pe["inner_radius_px"] == pytest.approx(g["wall_row_px"])
    truth = pd.read_csv(res["truth"])
    t0 = truth[truth.frame == 0].set_index("atom")
    assert set(t0.index) == {1, 3, 4, 5}     # grain 2 is mostly hidden under grain 1
    # visible fraction of grain 3: a lens of two r = 0.5 d discs 0.9 d apart is hidden
    r0, dist = 0.5, 0.9
    lens = 2 * r0**2 * np.arccos(dist / (2 * r0)) - dist / 2 * np.sqrt(4 * r0**2 - dist**2)
    assert t0.loc[3, "visible"] == pytest.approx(1 - lens / (np.pi * r0**2), abs=0.01)
    assert t0.loc[3, "depth"] == pytest.approx(5.5 - 4.1)  # below grain 4's top, 0.9 d away
    assert t0.loc[1, "depth"] == pytest.approx(0.0)
    assert t0.loc[1, "x"] == pytest.approx(20.0) and t0.loc[1, "y"] == pytest.approx(30.0)
    # grain 5 crosses x = 8: the same atom, a new particle label (no step across the frame)
    t5 = truth[truth.atom == 5].sort_values("frame")
    assert t5["x"].tolist() == pytest.approx([79.0, 1.0])
    assert t5["particle"].nunique() == 2
    import tifffile

    f = tifffile.imread(tmp_path / "m.tif")[0].astype(float)
    bg = f[2, 40]                                   # beyond the moving wall: background
    assert f[55, 1] > 3 * bg                        # grain 5's other half, at the left edge
    # grain 3, 1.4 d below the local surface, is in shadow (exp(-0.4/0.4) of full light)
    assert f[40, 48:53].max() < 0.6 * f[40, 57:62].max()
    # a dump without the needed columns is an input error
    bad = _gravity_folder(tmp_path / "b", [frame(7.9)])
    d = bad / "lammps" / "dump_3.txt"
    d.write_text(d.read_text().replace(" vz", " wz"))
    with pytest.raises(InputDataError, match="columns"):
        render_run(bad, tmp_path / "b.tif")
    assert not list(tmp_path.glob("b.tif*"))


def test_gravity_annulus_seen_down_the_axis(tmp_path):
    cfg = GravityCellConfig(geometry="annular", inner_radius=4.0, gap=4.0, fill_height=4.0)
    run = _gravity_folder(tmp_path, [[_atom(1, 6.0, 0.0, 3.0), _atom(2, 0.0, -6.0, 3.2)]] * 2,
                          config=cfg, stress=False)
    res = render_run(run, tmp_path / "a.tif", camera=Camera(px_per_d=8))
    g = res["geometry"]
    assert g["inner_radius_px"] == pytest.approx(32.0) and "polar_equivalent" not in g
    truth = pd.read_csv(res["truth"])
    cx, cy = g["center_px"]
    t = truth[truth.frame == 0].set_index("particle")
    assert t.loc[1, "x"] == pytest.approx(cx + 48) and t.loc[2, "y"] == pytest.approx(cy - 48)


def test_light_turned_by_180_degrees_turns_the_grain_image(tmp_path):
    """--light-azimuth 180: a lone sphere's image is the first one turned by 180 degrees
    about its centre (the symmetry a light-offset calibration rests on), so its
    brightness centre moves from c + s to c - s; the sidecar records the light."""
    lz = CFG.box[1]
    run, _ = _run_folder(tmp_path, [[_atom(1, 6.0, 0.0, lz - 0.2)]])
    cam = {"px_per_d": 10, "photons": 1e12, "read_noise": 0.0, "blur": 0.0,
           "gradient": 0.0, "vignetting": 0.0, "bits": 12, "shape": (181, 181)}
    import tifffile

    imgs = []
    for az in (0.0, 180.0):
        out = tmp_path / f"m{az:.0f}.tif"
        res = render_run(run, out, camera=Camera(light_azimuth=az, **cam))
        imgs.append(tifffile.imread(out).astype(float))
        g = res["geometry"]
        side = json.loads((tmp_path / f"m{az:.0f}.tif.meta.json").read_text())
        assert side["parameters"]["camera"]["light_azimuth"] == az
    assert g["light_azimuth_deg"] == 180.0
    L = np.array(Camera().light) / np.linalg.norm(Camera().light)
    assert g["light_direction"] == pytest.approx([-L[0], -L[1], L[2]])
    # the grain's centre is at pixel (150, 90); sub-pixels are symmetric about it
    a, b = (im[90 - 7:90 + 8, 150 - 7:150 + 8] for im in imgs)
    np.testing.assert_allclose(b, a[::-1, ::-1], atol=1.0)  # 12-bit counts
    yy, xx = np.mgrid[-7:8, -7:8]

    def centre(w):
        w = np.clip(w - w.min(), 0, None)
        return np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
    ca, cb = centre(a), centre(b)
    assert ca == pytest.approx(-cb, abs=0.01)
    assert ca[0] < -0.3 and ca[1] < -0.2   # towards the light (-x, -y): the offset is real
    with pytest.raises(InvalidParameterError, match="light_azimuth"):
        Camera(light_azimuth=float("nan"))
