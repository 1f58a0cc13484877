"""``granshear demo --movie dem``: the pipeline on a movie of simulated particles.

The shipped clip (``granshear/data/dem_clip.tif``) is a ``granshear dem render``
of an annular DEM run (its sidecar records the run, the camera and the geometry);
beside it, the true positions and velocities of the grains it shows.  The demo
runs the stages a user runs, through the command line,

    dem_clip.tif -> granshear track -> tracks.csv -> granshear profiles -> profiles.csv
                 -> granshear fit -> fit.json

then compares ``profiles.csv`` with the same frames' true positions through the
same profile code, and with the grains' instantaneous velocities
(:func:`granshear.dem.camera.compare_camera`): ``comparison.csv``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import shutil
import sys
from importlib import resources
from pathlib import Path

from ..errors import GranshearError

__all__ = ["CLIP", "run_dem_demo"]

CLIP = "dem_clip.tif"
#: the clip's fps_for_speeds_in_c counts frames per d/c, the run's time unit
TIME_UNIT = "d/c"


def whole_gap(gap_d: float) -> float:
    """The gap between the walls' grain-centre lines in whole grain diameters (d).

    The renderer records the run's 8 d gap as 7.99924 d (the walls' grain rings
    averaged); ``int()`` made that 7, so the demo's profiles stopped a bin short of
    the outer wall and its fit modelled a 7 d gap.  The same count of 1-d bins as the
    comparison's (:func:`granshear.dem.camera.gap_bins`: rounded down only when short
    by more than 0.01 d).
    """
    from ..dem.camera import gap_bins

    return float(gap_bins(gap_d))


def _rel_cell(r, q) -> str:
    """A relative difference of the demo's table, in parentheses where not checked."""
    v = f"{r[f'{q}_rel']:+.1%}" if math.isfinite(r[f"{q}_rel"]) else "nan"
    return f"{v:>7} " if r[f"{q}_checked"] else f"({v})".rjust(8)


def _bins(ys) -> str:
    return ", ".join(f"{y:g}" for y in ys) + " d"


def verdict_line(q: str, s: dict) -> str:
    """One line of the demo's verdict on quantity ``q`` from compare_camera's summary
    ``s`` at one stride: the worst deviation with its standard error beside, and met /
    NOT met / undecided by ``s["decide_k"]`` standard errors (a deviation that close to
    the tolerance does not decide it, either way)."""
    k = s["decide_k"]
    head = f"{q}: largest |camera/truth - 1| = {s['max_abs_rel']:.1%}"
    if "max_abs_rel_y" in s:
        # the combined error counts the frames' common part twice: an upper bound
        kind = s["error"] if s["error"] == "paired" else f"{s['error']}, an upper bound"
        head += (f" at {s['max_abs_rel_y']:g} d (standard error {s['max_abs_rel_err']:.1%}, "
                 f"{kind})")
    n, checked = s["max_abs_rel_bins"], s["bins_checked"]
    head += (f" over {checked} bins" if n == checked else
             f" over the {n} of {checked} bins resolved by the camera")
    head += f"; tolerance {s['tolerance']:.0%}: "
    undecided = s["bins_undecided"]
    if s["verdict"] == "not met":
        why = (f"NOT met (beyond it by more than {k:g} standard errors at "
               f"{_bins(s['bins_beyond_decided'])}")
    elif s["verdict"] == "met":
        why = f"met (within it by more than {k:g} standard errors in every bin"
    else:
        why = (f"undecided ({len(undecided)} of {s['bins_checked']} bins within {k:g} "
               "standard errors of it, none beyond")
    if s["bins_unresolved"]:
        why += f"; unresolved by the camera at {_bins(s['bins_unresolved'])}"
    return head + why + ")"


@contextlib.contextmanager
def collected_warnings():
    """Collect (and keep off the terminal) the warnings the library logs inside the block.

    The comparison with the truth profiles the camera's tracks again and the truth, each
    over one and two frames: its warnings repeated the profiles stage's word for word,
    twice, among others about the truth's own tables, which a user took for their own.
    """
    got: list[str] = []
    seen: dict[int, logging.LogRecord] = {}  # every root handler asks about each record
    # (the records are kept, so that no id is reused within the block)

    def keep(record: logging.LogRecord) -> bool:
        if record.levelno >= logging.WARNING and record.name.startswith("granshear"):
            if id(record) not in seen:
                seen[id(record)] = record
                got.append(record.getMessage())
            return False
        return True

    handlers = list(logging.getLogger().handlers)
    for h in handlers:
        h.addFilter(keep)
    try:
        yield got
    finally:
        for h in handlers:
            h.removeFilter(keep)


def _clip_files() -> list[Path]:
    d = resources.files("granshear") / "data"
    names = [CLIP, CLIP + ".meta.json", "dem_clip.truth.csv.gz"]
    return [Path(str(d / n)) for n in names]


def run_dem_demo(out: Path, *, force: bool, progress: bool, step) -> dict:
    """Run the DEM-clip demo into ``out`` (exists); returns its summary."""
    import numpy as np
    import pandas as pd

    from ..dem.camera import compare_camera, read_camera_geometry
    from .demo import _run

    files = _clip_files()
    for f in files:
        if not f.is_file():
            msg = f"the shipped DEM clip {f.name!r} is missing from the installation"
            raise GranshearError(msg)
    for f in files:
        shutil.copyfile(f, out / f.name)
    movie = out / CLIP
    g = read_camera_geometry(movie)
    k = g["px_per_d"]
    geo = ["--center", *(str(c) for c in g["center_px"]), "--inner-radius",
           str(g["inner_radius_px"]), "--grain-diameter", str(k)]
    fl = ["--force"] if force else []
    import functools

    run = functools.partial(_run, progress=progress)
    gap = whole_gap(g["gap_d"])
    step(f"the DEM clip {str(movie)!r} (the shipped one, copied): {g['n_frames']} frames of "
         f"an annular run's top layer, {k:g} px/d, frame interval "
         f"{g['frame_interval_tau']:.3g} tau")
    # the default --refine auto: occlusion on this clip (docs/validation.md Sec. 10 (j))
    step("granshear track (bandpass + centroid, the touching-grain refinement chosen from "
         "the movie, flow-predicted linking)")
    run(["track", str(movie), "--diameter", str(k), *geo, "-o", str(out / "tracks.csv"),
          *fl])
    step("granshear profiles (speeds in c, noise and shear-broadening corrections)")
    # --fps counts frames per d/c, so every output names its speeds c (not d/s)
    run(["profiles", str(out / "tracks.csv"), *geo, "--y-max", str(gap), "--fps",
          str(g["fps_for_speeds_in_c"]), "--time-unit", TIME_UNIT, "-o",
          str(out / "profiles.csv"), *fl])
    step("granshear fit (two-region model, and the deltaV ~ (dV/dy)^alpha scaling)")
    fit = None
    try:
        run(["fit", str(out / "profiles.csv"), "--height", str(gap), "-o",
              str(out / "fit.json"), *fl])
        fit = json.loads((out / "fit.json").read_text())
    except GranshearError as exc:  # the particles need not follow the model
        print(f"fit: {exc}", file=sys.stderr)
    step("the measured profiles against the particles' truth")
    tracks = pd.read_csv(out / "tracks.csv")
    with collected_warnings() as notes:
        cmp = compare_camera(movie, tracks=tracks, strides=(1, 2), min_steps=1000)
    notes = list(dict.fromkeys(notes))
    if notes:
        print(f"the comparison's own profiles (camera and truth, over 1 and 2 frames) gave "
              f"{len(notes)} distinct warning(s), not about profiles.csv: in summary.json, "
              "'comparison_warnings'", file=sys.stderr)
    cmp["table"].to_csv(out / "comparison.csv", index=False, float_format="%.6g")
    s = cmp["summary"][1]
    summary = {"movie": "dem", "camera_geometry": g, "against_truth": s,
               "against_truth_two_frames": cmp["summary"][2], "comparison_warnings": notes,
               "fit": None if fit is None else {
                   k_: fit.get(k_) for k_ in ("delta", "y_w", "beta", "alpha", "chi2_dof")}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    t = cmp["table"][cmp["table"]["stride"] == 1]
    print("y (d)  v camera  v truth    rel    dv_perp cam  truth    rel    dv_par cam  truth"
          "    rel")
    for _, r in t.iterrows():
        print(f"{r.y:5.1f}  {r.v_camera:8.4f}  {r.v_truth:7.4f} {_rel_cell(r, 'v')}   "
              f"{r.dv_perp_camera:8.4f}  {r.dv_perp_truth:6.4f} {_rel_cell(r, 'dv_perp')}   "
              f"{r.dv_par_camera:8.4f}  {r.dv_par_truth:6.4f} {_rel_cell(r, 'dv_par')}".rstrip())
    if not t[[f"{q}_checked" for q in ("v", "dv_par", "dv_perp")]].all(axis=None):
        print("(in parentheses: not checked, the truth not resolving the value; nan: not "
              "resolved by the camera)")
    for q in ("v", "dv_par", "dv_perp"):
        print(verdict_line(q, s[q]))
    t2 = cmp["table"][(cmp["table"]["stride"] == 2) & (cmp["table"]["y"] < 5)]
    dt2 = 2 * g["frame_interval_tau"]
    print(f"over two frames ({dt2:.2g} tau), bins y < 5 d: largest |camera/truth - 1| = "
          f"{np.abs(t2['dv_par_rel']).max():.1%} (dv_par), "
          f"{np.abs(t2['dv_perp_rel']).max():.1%} (dv_perp)")
    if fit is not None:
        print(f"fit: delta = {fit['delta']:.2f} d, y_w = {fit['y_w']:.2f} d, "
              f"beta = {fit['beta']:.3f}, chi2/dof = {fit['chi2_dof']:.2f}")
    print("speeds in c = (P/(m rho0))^0.5; truth: the same frames' true positions through "
          "the same profile code (chord steps over one frame)")
    fc = float(g["fps_for_speeds_in_c"])
    print(f"profiles.csv and fit.json give these speeds in c and shear rates in c/d: "
          f"--fps {fc:.6g} --time-unit {TIME_UNIT} (a frame is {1 / fc:.3g} d/c = "
          f"{g['frame_interval_tau']:.3g} tau)")
    print(f"movie: {movie} (the camera's geometry in {movie.name}.meta.json, the grains' "
          "truth in dem_clip.truth.csv.gz)")
    for name in ("tracks.csv", "profiles.csv", "fit.json", "comparison.csv", "summary.json"):
        if (out / name).exists():
            print(f"{name}: {out / name}")
    return summary
