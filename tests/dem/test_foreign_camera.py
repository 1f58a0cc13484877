"""benchmarks/foreign_camera.py, the cameras we did not write: on a still packing of a
tiny synthetic annular run, the pipeline's locator finds each true grain where the
camera's optics put its spot (F3's coaxial light: on the centre; F1's lamp: at the
specular cap, offset towards the lamp by r sin(theta/2))."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import tifffile
from scipy.spatial import cKDTree

from granshear.measure.locate import default_locate_parameters, locate_frames

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location(
        "foreign_camera", ROOT / "benchmarks" / "foreign_camera.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _still_run(tmp_path, lz=5.0, n_dump=5):
    """A run folder: walls at r = 6 and 14 d, 60 separated grains at depth 0.3 d below
    F1's and F3's cut planes, not moving, ``n_dump`` identical dump frames."""
    lam = tmp_path / "run" / "lammps"
    lam.mkdir(parents=True)
    rng = np.random.default_rng(3)
    pts = []
    while len(pts) < 60:  # separated by 1.7 d: the spots do not touch
        r, t = math.sqrt(rng.uniform(7.2**2, 12.8**2)), rng.uniform(0, 2 * math.pi)
        p = np.array([r * math.cos(t), r * math.sin(t)])
        if all(np.hypot(*(p - q)) > 1.7 for q in pts):
            pts.append(p)
    pts = np.array(pts)
    rad = rng.uniform(0.42, 0.58, len(pts))
    # half at F1's cut (0.5 lz), half at F3's (0.8 lz), 0.3 d below it
    z = np.where(np.arange(len(pts)) % 2 == 0, 0.5 * lz - 0.3, 0.8 * lz - 0.3)
    walls = []
    for t, R, n in ((2, 6.0, 38), (3, 14.0, 88)):
        for k in range(n):
            a = 2 * math.pi * k / n
            walls.append((t, R * math.cos(a), R * math.sin(a), 0.1 * lz))
    lines = ["synthetic", "", f"{len(walls)} atoms", "3 atom types", "", "Atoms # sphere", ""]
    lines += [f"{i + 1} {t} 1.0 1.9 {x} {y} {zz}" for i, (t, x, y, zz) in enumerate(walls)]
    (lam / "cell.data").write_text("\n".join(lines) + "\n")
    (lam / "state.json").write_text(json.dumps({
        "config": {"geometry": "annular", "restitution": 0.9, "phi_c": 0.637,
                   "n_grains": len(pts)},
        "segments": [{"index": 0, "kind": "production", "dump_every": 10}]}))
    (lam / "in.seg_0").write_text("timestep 0.0025\n"
                                  "fix drive bottom move rotate 0.0 0.0 0.0 0.0 0.0 1.0 1e9\n")
    frame = [f"{i + 1} 1 {rad[i]} {pts[i, 0]} {pts[i, 1]} {z[i]} 0 0 0" for i in range(len(pts))]
    with open(lam / "dump_0.txt", "w") as fh:
        for k in range(n_dump):
            fh.write(f"ITEM: TIMESTEP\n{10 * k}\nITEM: NUMBER OF ATOMS\n{len(pts)}\n"
                     f"ITEM: BOX BOUNDS ff ff pp\n-15.5 15.5\n-15.5 15.5\n0 {lz}\n"
                     "ITEM: ATOMS id type radius x y z vx vy vz\n")
            fh.write("\n".join(frame) + "\n")
    return tmp_path / "run"


def _located_minus_true(movie, truth, D):
    frames = tifffile.imread(movie)
    frames = frames[None] if frames.ndim == 2 else frames
    params = default_locate_parameters(list(frames), D)
    feats = locate_frames(np.asarray(frames), params, progress=False)
    f0 = feats[feats["frame"] == 0]
    t0 = truth[truth["frame"] == 0]
    d, i = cKDTree(f0[["x", "y"]].to_numpy()).query(t0[["x", "y"]].to_numpy())
    found = d < 0.4 * D
    return f0[["x", "y"]].to_numpy()[i[found]] - t0[["x", "y"]].to_numpy()[found], found


def test_f3_coaxial_spots_sit_on_the_true_centres(tmp_path):
    pd = pytest.importorskip("pandas")
    fc = _module()
    run = _still_run(tmp_path)
    out = tmp_path / "f3" / "movie.tif"
    assert fc.main(["F3", str(run), str(out), "--frames", "1", "--stride", "1"]) == 0
    truth = pd.read_csv(out.with_name("movie.truth.csv"))
    assert len(truth) == 30  # the 30 grains 0.3 d below F3's cut, none of F1's layer
    diff, found = _located_minus_true(out, truth, 10.0)
    assert found.mean() >= 0.9
    # the coaxial light's cap is on the centre: within 0.3 px per grain (10 px per d)
    assert np.all(np.hypot(*diff.T) < 0.3), np.hypot(*diff.T).max()


def test_f1_spots_sit_on_the_specular_cap_towards_the_lamp(tmp_path):
    pd = pytest.importorskip("pandas")
    fc = _module()
    run = _still_run(tmp_path)
    out = tmp_path / "f1" / "still.tif"
    assert fc.main(["F1", str(run), str(out), "--frames", "1", "--stills"]) == 0
    cam = fc.CAMERAS["F1"]
    k = cam["k"]
    # the truth of a still: F1's grains in its window (sidecar-free, from the scene)
    for turn, path in ((0.0, out), (180.0, out.with_name("still_turned.tif"))):
        runinfo = fc.read_run(run)
        atoms = next(fc.dump_frames(runinfo["dump"], [0]))[3]
        c = fc.Camera("F1", runinfo, 0)
        _, tr = c.scene(atoms, 0, 5.0)
        x, y = c.grid.to_px(tr["X"], tr["Y"])
        truth = pd.DataFrame({"frame": 0, "x": x, "y": y})
        diff, found = _located_minus_true(path, truth, k)
        assert found.mean() >= 0.9
        # the cap: normal halfway between the lamp and the camera, at r sin(tilt / 2)
        # from the centre towards the lamp (image y points down); the lamp at a finite
        # distance tilts a little more or less across the window: 0.3 px per grain
        X, Y = tr["X"][found], tr["Y"][found]
        t, az = math.radians(cam["lamp_tilt_deg"]), math.radians(cam["lamp_azimuth_deg"] + turn)
        Xc, Yc = 0.5 * (cam["window"][0] + cam["window"][1]), 0.5 * (cam["window"][2]
                                                                     + cam["window"][3])
        D = cam["lamp_distance"]
        lamp = np.array([Xc + D * math.sin(t) * math.cos(az), Yc + D * math.sin(t)
                         * math.sin(az), D * math.cos(t)])
        Lv = lamp[None, :] - np.column_stack([X, Y, -0.3 * np.ones(len(X))])
        Lv /= np.linalg.norm(Lv, axis=1, keepdims=True)
        nh = Lv + [0, 0, 1]
        nh /= np.linalg.norm(nh, axis=1, keepdims=True)
        r = tr["r"][found]
        pred = np.column_stack([r * nh[:, 0] * k, -r * nh[:, 1] * k])
        assert np.hypot(*pred.mean(axis=0)) > 2.0  # a real offset: ~0.13 d = 2.3 px
        assert np.all(np.hypot(*(diff - pred).T) < 0.3), np.hypot(*(diff - pred).T).max()
