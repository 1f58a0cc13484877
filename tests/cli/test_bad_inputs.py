"""Every command on a table of bad inputs, as a new user would type them (issue 12).

Each case must end with a non-zero exit, exactly one line on stderr that names
the argument or path at fault, no traceback, nothing at the output path, and
the inputs byte for byte unchanged.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

import granshear
from granshear.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    f = {"dir": d / "a_folder", "empty": d / "empty.csv", "wrongcols": d / "wrong.csv",
         "garbage": d / "garbage.csv", "garbage_tif": d / "garbage.tif",
         "nan_csv": d / "nan.csv", "header_only": d / "header.csv",
         "missing": d / "does_not_exist.csv", "good_json": d / "fit.json",
         "bad_json": d / "bad.json", "toml_bad": d / "bad.toml"}
    f["dir"].mkdir()
    f["empty"].write_text("")
    f["wrongcols"].write_text("a,b,c\n1,2,3\n4,5,6\n")
    rng = np.random.default_rng(0)
    f["garbage"].write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    f["garbage_tif"].write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    f["nan_csv"].write_text("y,v,dv_perp,frame,particle,x,time,displacement_mm\n"
                            + "nan,nan,nan,nan,nan,nan,nan,nan\n" * 8)
    f["header_only"].write_text("y,v,dv_perp,v_err,dv_perp_err\n")
    f["good_json"].write_text("{}\n")
    f["bad_json"].write_text("{not json")
    f["toml_bad"].write_text("beta = = 2\n")
    # TOML that parses but holds the wrong things, and a binary file named .toml
    for name, text in (("toml_list", "beta = [1, 2]\n"), ("toml_str", "beta = 'abc'\n"),
                       ("toml_bool", "eta0 = true\n"), ("toml_int", "closure = 5\n")):
        f[name] = d / f"{name}.toml"
        f[name].write_text(text)
    f["toml_bin"] = d / "binary.toml"
    f["toml_bin"].write_bytes(b"\xff\xfe\x00beta")
    f["sensor_text"] = d / "sensor_text.csv"
    f["sensor_text"].write_text("time,displacement_mm\n"
                                + "".join(f"{0.01 * i},abc\n" for i in range(100)))
    f["sensor_ok"] = d / "sensor.csv"
    f["sensor_ok"].write_text("time,displacement_mm\n" + "".join(
        f"{0.01 * i},{0.01 * np.sin(i / 5)}\n" for i in range(400)))
    f["tracks"] = d / "tracks.csv"  # two frames of 40 grains in the demo's cell
    rows = ["frame,particle,x,y"]
    for k in range(40):
        r, a = 85.0 + 4 * (k % 10), 0.2 + 0.03 * k
        for fr in (0, 1):
            rows.append(f"{fr},{k},{160 + r * np.cos(a + 0.01 * fr)},"
                        f"{-24 + r * np.sin(a + 0.01 * fr)}")
    f["tracks"].write_text("\n".join(rows) + "\n")
    f["prof"] = d / "profiles.csv"  # the demo's
    f["prof"].write_bytes((Path(__file__).resolve().parents[1] / "data"
                           / "demo_profiles.csv").read_bytes())
    import pandas as pd

    demo = pd.read_csv(f["prof"])
    for name, scale in (("prof_huge", 1e300), ("prof_tiny", 1e-300)):  # a unit gone wrong
        f[name] = d / f"{name}.csv"
        t = demo.copy()
        for c in ("v", "v_err", "dv_perp", "dv_perp_err", "dv_par", "dv_par_err"):
            t[c] *= scale
        t.to_csv(f[name], index=False)
    f["clip"] = d / "clip.tif"  # the packaged DEM clip
    f["clip"].write_bytes((Path(granshear.__file__).parent / "data"
                           / "dem_clip.tif").read_bytes())
    return {k: str(v) for k, v in f.items()}, d


def _digests(folder):
    out = {}
    for root, _, names in os.walk(folder):
        for n in names:
            p = os.path.join(root, n)
            with open(p, "rb") as fh:
                out[p] = hashlib.sha256(fh.read()).hexdigest()
    return out


# (argv with {name} placeholders, words of which one must be in the error line)
M = ["model"]
CASES = [
    # model: numbers
    (M + ["cell", "--U", "nan", "--height", "16"], ["U"]),
    (M + ["cell", "--U", "0", "--height", "16"], ["U"]),
    (M + ["cell", "--U", "-1", "--height", "16"], ["U"]),
    (M + ["cell", "--U", "inf", "--height", "16"], ["U"]),
    (M + ["cell", "--U", "0.5", "--height", "0"], ["height"]),
    (M + ["cell", "--U", "0.5", "--height", "1e300"], ["height"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--inner-radius", "-3"], ["inner_radius"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--inner-radius", "nan"], ["inner_radius"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--n", "1"], ["--n"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--grains-per-area", "-1"], ["grains_per_area"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--beta", "nan"], ["beta"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{missing}"], ["--closure"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{toml_bad}"], ["--closure"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{dir}"], ["--closure", "a_folder"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "-o", "{out}.txt"], ["--output"]),
    (M + ["flow-curve", "--U", "0"], ["U"]),
    (M + ["flow-curve", "--U", "1e-3", "nan"], ["U"]),
    (M + ["flow-curve", "--U-min", "10", "--U-max", "1"], ["--U-min"]),
    (M + ["flow-curve", "--n", "0"], ["--n"]),
    (M + ["flow-curve", "--n", "1000000000"], ["--n"]),
    (M + ["profile", "--U", "-1"], ["U"]),
    (M + ["profile", "--U", "0.5", "--depth", "-2"], ["depth"]),
    (M + ["profile", "--U", "0.5", "--n", "1000000000"], ["--n"]),
    # fit / fit-model / report: files
    (["fit", "{missing}", "--height", "16", "-o", "{out}.json"], ["does_not_exist"]),
    (["fit", "{dir}", "--height", "16", "-o", "{out}.json"], ["a_folder"]),
    (["fit", "{empty}", "--height", "16", "-o", "{out}.json"], ["empty.csv"]),
    (["fit", "{wrongcols}", "--height", "16", "-o", "{out}.json"], ["column"]),
    (["fit", "{garbage}", "--height", "16", "-o", "{out}.json"], ["garbage.csv"]),
    (["fit", "{nan_csv}", "--height", "16", "-o", "{out}.json"], ["y"]),
    (["fit", "{header_only}", "--height", "16", "-o", "{out}.json"], ["rows", "bins"]),
    (["fit", "{wrongcols}", "--height", "-1", "-o", "{out}.json"], ["height"]),
    (["fit", "{wrongcols}", "--height", "16", "-o", "{dir}"], ["--output", "a_folder"]),
    (["fit-model", "{missing}", "--height", "16", "-o", "{out}.json"], ["does_not_exist"]),
    (["fit-model", "{dir}", "--height", "16", "-o", "{out}.json"], ["a_folder"]),
    (["fit-model", "{empty}", "--height", "16", "-o", "{out}.json"], ["empty.csv"]),
    (["fit-model", "{garbage}", "--height", "16", "-o", "{out}.json"], ["garbage.csv"]),
    (["fit-model", "{wrongcols}", "--height", "16", "-o", "{out}.json"], ["column"]),
    (["fit-model", "{header_only}", "--height", "16", "-o", "{out}.json"], ["bins"]),
    (["fit-model", "{wrongcols}", "--height", "nan", "-o", "{out}.json"], ["height"]),
    (["report", "--profiles", "{missing}", "--fit", "{good_json}", "-o", "{out}"],
     ["does_not_exist", "fit"]),
    (["report", "--profiles", "{wrongcols}", "--fit", "{missing}", "-o", "{out}"],
     ["does_not_exist"]),
    (["report", "--profiles", "{wrongcols}", "--fit", "{bad_json}", "-o", "{out}"], ["bad.json"]),
    (["report", "--profiles", "{wrongcols}", "--fit", "{good_json}", "-o", "{out}"], ["fit"]),
    (["report", "--profiles", "{wrongcols}", "--fit", "{dir}", "-o", "{out}"], ["a_folder"]),
    # track / profiles: files
    (["track", "{missing}", "--diameter", "12", "-o", "{out}.csv"], ["does_not_exist"]),
    (["track", "{dir}", "--diameter", "12", "-o", "{out}.csv"], ["a_folder"]),
    (["track", "{garbage_tif}", "--diameter", "12", "-o", "{out}.csv"], ["garbage.tif"]),
    (["track", "{garbage_tif}", "--diameter", "12", "--workers", "0", "-o", "{out}.csv"],
     ["--workers"]),
    (["dem", "gravity", "{out}", "--drive", "spring", "--geometry", "annular"], ["drive"]),
    (["dem", "gravity", "{out}", "--gravity", "1.5"], ["gravity"]),
    (["dem", "gravity", "{out}", "--gap", "1e9"], ["gap", "grains"]),
    (["dem", "gravity", "{out}", "--timeout", "-1"], ["--timeout"]),
    (["dem", "gravity", "{out}", "--geometry", "annular", "--inner-radius", "1e7"],
     ["inner_radius", "grains"]),
    (["track", "{empty}", "--diameter", "12", "-o", "{out}.csv"], ["empty.csv"]),
    (["track", "{garbage_tif}", "--diameter", "12", "-o", "{out}.txt"], ["output", ".txt"]),
    (["profiles", "{missing}", "--grain-diameter", "12", "-o", "{out}.csv"], ["does_not_exist"]),
    (["profiles", "{dir}", "--grain-diameter", "12", "-o", "{out}.csv"], ["a_folder"]),
    (["profiles", "{empty}", "--grain-diameter", "12", "-o", "{out}.csv"], ["empty.csv"]),
    (["profiles", "{garbage}", "--grain-diameter", "12", "-o", "{out}.csv"], ["garbage.csv"]),
    (["profiles", "{wrongcols}", "--grain-diameter", "12", "-o", "{out}.csv"], ["column"]),
    (["profiles", "{nan_csv}", "--grain-diameter", "12", "-o", "{out}.csv"], ["frame", "NaN"]),
    (["profiles", "{wrongcols}", "--grain-diameter", "-1", "-o", "{out}.csv"],
     ["grain", "diameter"]),
    (["profiles", "{wrongcols}", "--grain-diameter", "12", "--bin-width", "0",
      "-o", "{out}.csv"], ["bin_width", "bin-width"]),
    # force
    (["force", "{missing}", "--filled-height", "30", "--motor-hz", "0.01", "-o", "{out}.csv"],
     ["does_not_exist"]),
    (["force", "{dir}", "--filled-height", "30", "--motor-hz", "0.01", "-o", "{out}.csv"],
     ["a_folder"]),
    (["force", "{empty}", "--filled-height", "30", "--motor-hz", "0.01", "-o", "{out}.csv"],
     ["empty.csv"]),
    (["force", "{garbage}", "--filled-height", "30", "--motor-hz", "0.01", "-o", "{out}.csv"],
     ["garbage.csv"]),
    (["force", "{wrongcols}", "--filled-height", "30", "--motor-hz", "0.01", "-o", "{out}.csv"],
     ["column", "time"]),
    (["force", "{wrongcols}", "--filled-height", "-30", "--motor-hz", "0.01", "-o", "{out}.csv"],
     ["filled", "height", "time column"]),
    # dynamics
    (["dynamics", "step", "--U1", "0.1", "--U2", "nan", "-o", "{out}.csv"], ["U2"]),
    (["dynamics", "step", "--U1", "-1", "--U2", "0.1", "-o", "{out}.csv"], ["U1"]),
    (["dynamics", "step", "--U1", "0.1", "--U2", "0.2", "--height", "0", "-o", "{out}.csv"],
     ["height"]),
    (["dynamics", "step", "--U1", "0.1", "--U2", "0.2", "--t-end", "-5", "-o", "{out}.csv"],
     ["t_end", "t-end"]),
    (["dynamics", "phase-diagram", "--hz-min", "-1", "-o", "{out}.csv"], ["hz"]),
    (["dynamics", "phase-diagram", "--n-drive", "0", "-o", "{out}.csv"], ["n-drive", "n_drive"]),
    (["dynamics", "phase-diagram", "--air-max", "2", "-o", "{out}.csv"], ["air"]),
    # demo
    (["demo", "--out", "{dir}/sub/deeper", "--frames", "3"], ["frames"]),
    # second pass (issue 12): huge numbers, argparse errors, wrong suffixes, late checks
    (M + ["cell", "--U", "1e300", "--height", "16", "-o", "{out}.csv"], ["U"]),
    (M + ["flow-curve", "--U", "1", "1e13", "-o", "{out}.csv"], ["U"]),
    (M + ["profile", "--U", "1e100", "-o", "{out}.csv"], ["U"]),
    (M + ["flow-curve", "--U", "1", "-o", "{out}.csv", "--plot", "{out}.jpg"], ["--plot"]),
    (M + ["cell", "--U"], ["--U", "--help"]),
    (["dynamics", "step", "--U1", "0.1", "--U2", "1e300", "-o", "{out}.csv"], ["U2"]),
    (["dynamics", "phase-diagram", "--n-drive", "2", "--n-air", "2", "-o", "{out}.csv",
      "--plot", "{out}.jpg"], ["--plot"]),
    (["nosuchcommand"], ["invalid choice"]),
    (["dynamics", "simulate", "--drive-hz", "1e300", "-o", "{out}.csv"], ["drive"]),
    (["force", "{sensor_text}", "--filled-height", "30", "--motor-hz", "0.01",
      "-o", "{out}.csv"], ["displacement_mm"]),
    (["force", "{sensor_ok}", "--filled-height", "30", "--motor-hz", "0.01", "--k-sigma",
      "nan", "-o", "{out}.csv"], ["k_sigma"]),
    (["force", "{sensor_ok}", "--filled-height", "30", "--motor-hz", "0.01",
      "--stick-threshold", "2", "-o", "{out}.csv"], ["stick_threshold"]),
    (["force", "{sensor_ok}", "--filled-height", "30", "--motor-hz", "0.01", "--window",
      "1e9", "-o", "{out}.csv"], ["--window"]),
    (["compare", "{prof}", "--height", "16", "--inner-radius", "1e300", "--no-progress",
      "-o", "{out}.json"], ["no theory", "--inner-radius"]),
    (["compare", "{prof}", "--height", "16", "--no-progress", "-o", "{out}.json", "--plot",
      "{out}.jpg"], ["--plot"]),
    (["track", "{clip}", "--diameter", "10", "--search-range", "-1", "-o", "{out}.csv"],
     ["--search-range"]),
    (["track", "{clip}", "--diameter", "10", "--search-range", "nan", "-o", "{out}.csv"],
     ["--search-range"]),
    (["track", "{clip}", "--diameter", "10", "--iterations", "-1", "-o", "{out}.csv"],
     ["--iterations"]),
    (["track", "{clip}", "--diameter", "10", "--center", "nan", "3", "-o", "{out}.csv"],
     ["--center"]),
    (["track", "{clip}", "--diameter", "10", "--scheduler", "nonsense", "-o", "{out}.csv"],
     ["--scheduler"]),
    (["track", "{clip}", "--diameter", "10", "--scheduler", "tcp://127.0.0.1:1",
      "-o", "{out}.csv"], ["--scheduler"]),
    (["profiles", "{wrongcols}", "--grain-diameter", "12", "--grain-diameter-mm", "nan",
      "-o", "{out}.csv"], ["--grain-diameter-mm"]),
    (["profiles", "{wrongcols}", "--grain-diameter", "12", "--grain-diameter-mm", "0.7",
      "--px-per-mm", "20", "-o", "{out}.csv"], ["--px-per-mm"]),
    # third pass: apparatus numbers below any laboratory cell (granshear.units.LABORATORY_RANGES)
    (["force", "{sensor_ok}", "--filled-height", "1e-300", "--motor-hz", "0.01",
      "-o", "{out}.csv"], ["filled_height"]),  # printed 5.7e299 Pa with exit 0
    (["force", "{sensor_ok}", "--filled-height", "30", "--inner-radius", "1e-300",
      "--motor-hz", "0.01", "-o", "{out}.csv"], ["inner_radius"]),  # ZeroDivisionError
    (["force", "{sensor_ok}", "--filled-height", "30", "--motor-hz", "1e-300",
      "-o", "{out}.csv"], ["motor_hz"]),  # velocity_over_motor 1e298 with exit 0
    (["dynamics", "simulate", "--drive-hz", "1e-300", "-o", "{out}.csv"], ["drive-hz"]),
    (["dynamics", "simulate", "--drive-hz", "0.01", "--inertia", "1e-300",
      "-o", "{out}.csv"], ["inertia"]),
    (["dynamics", "simulate", "--drive-hz", "0.01", "--spring", "1e-300",
      "-o", "{out}.csv"], ["spring"]),
    (["dynamics", "simulate", "--drive-hz", "0.01", "--pressure", "1e300",
      "-o", "{out}.csv"], ["pressure"]),
    (["dynamics", "simulate", "--drive-hz", "0.01", "--bearing-damping", "1e300",
      "-o", "{out}.csv"], ["damping"]),
    (["dynamics", "phase-diagram", "--hz-min", "1e-300", "-o", "{out}.csv"], ["hz"]),
    # closure coefficients and wall speeds the numerics cannot take (Closure's
    # COEFFICIENT_RANGES, model.validity.MIN_SPEED); before: internal errors or warnings
    (M + ["cell", "--U", "0.5", "--height", "16", "--eta0", "1e-300"], ["eta0"]),  # Overflow
    (M + ["flow-curve", "--U", "1", "--eta1", "1e300"], ["eta1"]),  # OverflowError
    (M + ["profile", "--U", "0.5", "--lambda0", "1e-300"], ["lambda0"]),
    (M + ["profile", "--U", "0.5", "--eps0", "1e300"], ["eps0"]),  # "height ... 2e-149 d"
    (M + ["cell", "--U", "0.5", "--height", "16", "--beta", "1.005"], ["beta"]),  # Overflow
    (M + ["profile", "--U", "0.5", "--beta", "1e300"], ["beta"]),
    (M + ["profile", "--U", "0.5", "--ell", "1e300"], ["ell"]),  # 6 lines of RuntimeWarning
    (M + ["cell", "--U", "0.5", "--height", "16", "--moving-wall", "kapitza:inf"],
     ["ell = inf"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--rest-wall", "temperature:inf"],
     ["temperature"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--rest-wall", "kapitza:x"], ["kapitza:x"]),
    (M + ["cell", "--U", "1e-300", "--height", "16"], ["U"]),  # ValueError: math domain error
    (M + ["flow-curve", "--U-min", "1", "--U-max", "inf"], ["--U-max"]),  # a 600-char array
    (["dynamics", "step", "--U1", "0.1", "--U2", "0.2", "--beta", "1.001", "-o", "{out}.csv"],
     ["beta"]),
    # profiles whose speeds are 1e300 or 1e-300 (fit.SPEED_RANGE): were internal errors
    (["fit", "{prof_huge}", "--height", "16", "-o", "{out}.json"], ["'v'"]),
    (["fit", "{prof_tiny}", "--height", "16", "-o", "{out}.json"], ["'v'"]),
    (["fit-model", "{prof_huge}", "--height", "16", "-o", "{out}.json"], ["'v'"]),
    (["compare", "{prof_tiny}", "--height", "16", "--no-progress", "-o", "{out}.json"],
     ["'v'"]),
    # TOML files (granshear.io.read_toml, cli.model.closure_file_params): were internal
    # errors (TypeError, ValueError, UnicodeDecodeError), "does not exist" for a folder, and
    # `eta0 = true` silently read as eta0 = 1
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{toml_list}"], ["beta"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{toml_str}"], ["beta"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{toml_bool}"], ["eta0"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{toml_int}"], ["table"]),
    (M + ["cell", "--U", "0.5", "--height", "16", "--closure", "{toml_bin}"], ["binary.toml"]),
    (["force", "{sensor_ok}", "--experiment", "{toml_bin}", "-o", "{out}.csv"],
     ["--experiment"]),
    (["force", "{sensor_ok}", "--experiment", "{dir}", "-o", "{out}.csv"], ["is a folder"]),
    # constant volume with almost no grains: "converged" on a state of -1.6e-11 grains/d^2
    (M + ["cell", "--U", "0.5", "--height", "16", "--grains-per-area", "1e-300",
          "-o", "{out}.csv"], ["grains_per_area"]),
    # fit ranges and a measured friction: "too few usable bins: 0" / an internal error
    (["fit", "{prof}", "--height", "16", "--y-min", "10", "--y-max", "5", "-o", "{out}.json"],
     ["y_min"]),
    (["compare", "{prof}", "--height", "16", "--y-min", "nan", "-o", "{out}.json"], ["y_min"]),
    (["fit-model", "{prof}", "--height", "16", "--friction", "nan", "0.1", "-o", "{out}.json"],
     ["friction"]),
    (["fit-model", "{prof}", "--height", "16", "--friction", "0.3", "0", "-o", "{out}.json"],
     ["friction"]),
    # camera numbers (units.Calibration): --fps 1e300 wrote v = 5e299 d/s with exit 0
    (["profiles", "{tracks}", "--center", "160", "-24", "--inner-radius", "80",
      "--grain-diameter", "12", "--fps", "1e300", "-o", "{out}.csv"], ["fps"]),
    (["demo", "--out", "{good_json}", "--no-progress"], ["is a file"]),  # "Not a directory"
    (["dynamics", "step", "--U1", "0.05", "--U2", "0.05", "-o", "{out}.csv"], ["U2"]),  # > 3 min
]


def _ids():
    return [" ".join(a)[:60] for a, _ in CASES]


@pytest.mark.parametrize("argv, names", CASES, ids=_ids())
def test_bad_input_is_one_line_and_leaves_nothing(files, tmp_path, capsys, argv, names):
    f, folder = files
    out = tmp_path / "out"
    argv = [a.format(out=out, **f) for a in argv]
    before = _digests(folder)
    rc = main(argv)
    cap = capsys.readouterr()
    assert rc != 0
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    line = lines[0]
    assert "Traceback" not in cap.err and "internal error" not in line, line
    assert any(n.lower() in line.lower() for n in names), line
    assert not any(p.name.startswith("out") for p in tmp_path.iterdir())
    assert _digests(folder) == before
