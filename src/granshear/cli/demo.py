"""``granshear demo [--out DIR]``: the whole pipeline on a synthetic experiment.

A synthetic Couette-cell experiment with the paper's glass-bead numbers
(two-region profiles with ``delta = 4.7 d``, ``y_w = 2.8 d``, ``alpha = 0.4`` so
``beta = 1.75``, a gap of 16 d) is rendered as a movie and then run through the
same stages a user runs, through the command line itself:

    movie.tif -> granshear track -> tracks.csv -> granshear profiles -> profiles.csv
              -> granshear fit -> fit.json -> granshear compare -> compare.json
              -> granshear report -> report/report.html

plus ``granshear model flow-curve`` and ``granshear model cell`` for the exact
model.  It prints where the report is, how well the fit recovered the
prescribed ``beta`` and ``delta``, and which theory of ``granshear compare``
describes the profiles best.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import GranshearError, InvalidParameterError, OutputExistsError
from ..io import check_output
from ._text import seed_int

__all__ = ["PAPER", "register", "run_demo"]

#: the paper's glass-bead numbers (Figs. 2, 3, 9) and the synthetic camera
PAPER = {"delta": 4.7, "y_w": 2.8, "beta": 1.75, "height": 16.0}

#: wall speed of the demo's annular model cell (units (P/(m rho0))^0.5): a valid state
DEMO_CELL_U = 0.25

DEMO_DESCRIPTION = """\
Runs the whole pipeline, through the command line itself, on a synthetic Couette-cell
experiment with the paper's glass-bead numbers (gap 16 d, delta = 4.7 d, y_w = 2.8 d,
beta = 1.75): renders a 400-frame movie, then granshear track, profiles, fit, compare,
model flow-curve / cell and report, printing each stage [1/8] ... [8/8].  About half a
minute to a minute on a shared 2-core machine (--frames scales it).  Writes into the
folder --out (default ./granshear-demo): movie.tif, tracks.csv, profiles.csv, fit.json,
compare.json, the model's JSON and report/report.html (with .meta.json sidecars);
a non-empty folder is refused unless --force.  --movie dem instead measures the shipped
60-frame clip of simulated particles against their truth.

example: granshear demo --out demo-out"""


def register(sub):
    p = sub.add_parser("demo", help="the whole pipeline on a synthetic experiment with the "
                       "paper's numbers: movie -> tracks -> profiles -> fit -> report",
                       description=DEMO_DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="granshear-demo",
                   help="output folder (default ./granshear-demo)")
    # defaults None so that --movie dem can refuse them rather than ignore them
    p.add_argument("--frames", type=int, default=None,
                   help="frames of the synthetic movie (default 400)")
    p.add_argument("--seed", type=seed_int, default=None,
                   help="random seed of the synthetic movie (default 2001)")
    p.add_argument("--force", action="store_true", help="reuse a non-empty output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.add_argument("--movie", choices=("synthetic", "dem"), default="synthetic",
                   help="synthetic: drawn from the paper's profiles (default); dem: the "
                        "shipped movie of simulated particles, measured against their truth")
    p.set_defaults(func=_cli)


def _cli(args):
    if args.movie == "dem":
        given = [f for f, v in (("--frames", args.frames), ("--seed", args.seed))
                 if v is not None]
        if given:  # the shipped clip has its 60 frames: the flags would be silently ignored
            msg = (f"{' and '.join(given)} set the synthetic movie; --movie dem runs the "
                   "shipped 60-frame clip: drop them, or use --movie synthetic")
            raise InvalidParameterError(msg)
        run_demo_dem(args.out, force=args.force, progress=not args.no_progress)
        return 0
    run_demo(args.out, frames=400 if args.frames is None else args.frames,
             seed=2001 if args.seed is None else args.seed, force=args.force,
             progress=not args.no_progress)
    return 0


def run_demo_dem(out="granshear-demo", *, force: bool = False, progress: bool = True) -> dict:
    """``--movie dem``: the pipeline on the shipped DEM clip (see :mod:`.demo_dem`)."""
    from .demo_dem import run_dem_demo

    out = Path(out)
    step = _Stages(6)
    with _demo_folder(out, force, probe="dem_clip.tif"):
        summary = run_dem_demo(out, force=force, progress=progress, step=step)
    step("done")
    return summary


@contextlib.contextmanager
def _demo_folder(out: Path, force: bool, probe: str = "movie.tif"):
    """The demo's output folder: refused if it is a file or holds files (unless ``force``),
    created, and removed again, with any parent folders created for it, if the demo fails
    or is interrupted and the folder was new (an existing empty folder is emptied).
    ``probe``: the first file the demo writes, whose path an unwritable folder's error
    names (``--movie dem`` named the synthetic demo's movie.tif, which it never writes)."""
    existed = out.exists()
    if existed and not out.is_dir():
        msg = f"--out {str(out)!r} is a file; give a folder (new, or empty) for the demo"
        raise InvalidParameterError(msg)
    if existed and any(out.iterdir()) and not force:
        msg = f"--out {str(out)!r} exists and is not empty; choose another folder or pass --force"
        raise OutputExistsError(msg)
    fresh = not existed or not any(out.iterdir())
    top = out.absolute()  # the highest folder this call creates (--out a/b/c makes a/b too)
    while not top.parent.exists():
        top = top.parent
    out.mkdir(parents=True, exist_ok=True)
    try:
        # an existing folder the user cannot write failed at the first stage's output,
        # after the movie was rendered (seconds to minutes of work for nothing)
        check_output(out / probe, force=True, name="--out")
        yield
    except BaseException:
        from . import acknowledge_signal

        acknowledge_signal()  # no re-delivered signal may cut the cleanup short
        if fresh and existed:  # the user's empty folder: leave it empty
            for child in out.iterdir():
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child, ignore_errors=True)
                else:
                    child.unlink(missing_ok=True)
        elif fresh:  # an interrupted or failed demo leaves no half-filled folder behind
            shutil.rmtree(top, ignore_errors=True)
        raise


class _Stages:
    def __init__(self, n):
        self.n, self.i, self.t0 = n, 0, time.perf_counter()

    def __call__(self, text):
        self.i += 1
        print(f"[{self.i}/{self.n}] {text} (t = {time.perf_counter() - self.t0:5.1f} s)",
              file=sys.stdout, flush=True)


def _accepts(argv, flag: str) -> bool:
    """Whether the (sub)command of ``argv`` has the option ``flag``."""
    import argparse

    from . import build_parser

    parser = build_parser(argv[0])
    for word in argv:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            break
        parser = subs[0].choices[word]
    return flag in parser._option_string_actions


def _run(argv, *, progress: bool = True):
    """One stage, ``granshear *argv``; without ``progress`` every stage that shows progress
    gets ``--no-progress`` (the demo's profiles stage printed "profiles: 172011/172011
    rows" under 'demo --no-progress', its flag forgotten in one call)."""
    from . import _Terminated, main

    if not progress and "--no-progress" not in argv and _accepts(argv, "--no-progress"):
        argv = [*argv, "--no-progress"]
    code = main(argv)
    if code == 130:
        raise KeyboardInterrupt
    if code == 143:
        raise _Terminated
    if code != 0:  # the stage has printed its own error line
        raise GranshearError(f"stage failed (exit {code}): granshear {' '.join(argv)}")


def _stages(out, *, frames, seed, force, progress, v_wall, fluct, shape):
    import functools

    from ..measure.synthetic import CouetteCell, render_frames, simulate_grains, write_tiff
    from ..model import two_region

    fl = ["--force"] if force else []
    run = functools.partial(_run, progress=progress)
    step = _Stages(8)

    # 1. synthetic experiment: rows sliding with the two-region V(y) and deltaV(y)
    tr = two_region(PAPER["delta"], PAPER["y_w"], PAPER["height"], PAPER["beta"])
    H = PAPER["height"]

    def vel(y):
        return v_wall * tr.velocity(np.clip(y, 0, H))

    def perp(y):
        return fluct * tr.fluctuation(np.clip(y, 0, H))

    def par(y):  # the paper's parallel/perpendicular ratio, ~1.3
        return 1.3 * perp(y)

    D = 12.0
    cell = CouetteCell(shape=tuple(shape), center=(shape[1] / 2, -24.0), inner_radius=80.0,
                       grain_diameter=D, gap=H)
    rng = np.random.default_rng(seed)
    step(f"rendering a {frames}-frame synthetic movie: delta = {PAPER['delta']} d, "
         f"y_w = {PAPER['y_w']} d, beta = {PAPER['beta']}, gap {H:g} d, wall {v_wall} d/frame")
    truth, prescribed = simulate_grains(cell, n_frames=frames, velocity=vel, dv_par=par,
                                        dv_perp=perp, v_wall=v_wall, rng=rng)
    movie = out / "movie.tif"
    if movie.exists() and force:
        movie.unlink()
    write_tiff(movie, render_frames(truth, cell, n_frames=frames, rng=rng))
    prescribed.to_csv(out / "prescribed_profiles.csv", index=False)

    cx, cy = cell.center
    geo = ["--center", str(cx), str(cy), "--inner-radius", str(cell.inner_radius),
           "--grain-diameter", str(D)]
    step("granshear track (bandpass + centroid, flow-predicted linking)")
    # locate on every core (the tracks do not depend on the number of workers)
    workers = ["--workers", str(min(4, os.cpu_count() or 1))]
    # --refine fit: what the default `auto` chooses on this movie (its Gaussian spots never
    # hide: the two refinements agree to 0.0013 d, docs/validation.md Sec. 10 (j)), given
    # explicitly because measuring that costs the demo about 20 s of its 60
    run(["track", str(movie), "--diameter", str(D), *geo, "--refine", "fit",
         "-o", str(out / "tracks.csv"), *workers, *fl])
    step("granshear profiles (block bootstrap, noise and shear-broadening corrections)")
    run(["profiles", str(out / "tracks.csv"), *geo, "--y-max", str(H),
          "-o", str(out / "profiles.csv"), *fl])
    step("granshear fit (two-region model, and the deltaV ~ (dV/dy)^alpha scaling)")
    run(["fit", str(out / "profiles.csv"), "--height", str(H), "-o", str(out / "fit.json"), *fl])
    step("granshear compare (every theory fitted to the same profiles, ranked)")
    run(["compare", str(out / "profiles.csv"), "--height", str(H), "--inner-radius",
          f"{cell.inner_radius / D:.6g}", "-o", str(out / "compare.json"), "--plot",
          str(out / "compare.png"), *fl])
    step("granshear model flow-curve and model cell (exact continuum model)")
    run(["model", "flow-curve", "--beta", str(PAPER["beta"]), "--U-min", "1e-4",
          "--U-max", "1e4", "-o", str(out / "flow_curve.csv"), "--plot",
          str(out / "flow_curve.png"), *fl])
    # U = 0.25: rho0 T/P <= 0.49 across the whole annular gap, a physical state (at U = 0.5
    # it reaches 1.21 at the inner cylinder: packing fraction < 0, outside the model)
    run(["model", "cell", "--U", str(DEMO_CELL_U), "--height", str(H), "--inner-radius",
          str(51 / 0.75),
          "-o", str(out / "cell_annular.csv"), "--plot", str(out / "cell_annular.png"), *fl])
    step("granshear report")
    run(["report", "--profiles", str(out / "profiles.csv"), "--fit", str(out / "fit.json"),
          "--compare", str(out / "compare.json"), "-o", str(out / "report"), *fl])
    return step


def run_demo(out="granshear-demo", *, frames: int = 400, seed: int = 2001, force: bool = False,
             progress: bool = True, v_wall: float = 0.5, fluct: float = 0.12,
             shape=(256, 320)) -> dict:
    """Run the demo into folder ``out``; returns a summary dict (also ``summary.json``)."""
    if frames < 20:
        raise InvalidParameterError(f"frames must be >= 20, got {frames}")
    out = Path(out)
    with _demo_folder(out, force):
        step = _stages(out, frames=frames, seed=seed, force=force, progress=progress,
                       v_wall=v_wall, fluct=fluct, shape=shape)
    fit = json.loads((out / "fit.json").read_text())
    cmp = json.loads((out / "compare.json").read_text())
    summary = {"truth": PAPER, "fit": {k: fit.get(k) for k in ("delta", "y_w", "beta", "alpha")},
               "stderr": fit.get("stderr"),
               "relative_error": {k: fit[k] / PAPER[k] - 1 for k in ("delta", "beta", "y_w")},
               "compare": {"winner": cmp.get("winner"), "summary": cmp.get("summary"),
                           "ranking": cmp.get("ranking")},
               "report": str(out / "report" / "report.html"), "frames": frames, "seed": seed}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    step("done")
    re = summary["relative_error"]
    se = fit.get("stderr", {})
    print(f"fit: beta = {fit['beta']:.3f} +/- {se.get('beta', float('nan')):.3f} "
          f"(truth 1.75, {re['beta']:+.1%}), delta = {fit['delta']:.2f} +/- "
          f"{se.get('delta', float('nan')):.2f} d (truth 4.7, {re['delta']:+.1%}), "
          f"y_w = {fit['y_w']:.2f} d (truth 2.8)")
    print(f"compare: {cmp.get('summary')}")
    print(f"report: {summary['report']}")
    print(f"fit.json: {out / 'fit.json'}")
    return summary
