"""Gather finished studies into the small reduced tables of docs/validation/.

``python -m granshear.dem.validation ROOT OUTDIR`` reads the study folders under
``ROOT`` (``fc`` flow curve, ``bg`` Bagnold, ``rs`` restitution, ``bf`` body force,
``an`` annular, ``const`` constitutive; any may be missing) and writes one CSV per
table (with a JSON sidecar) plus the model columns computed here:

* ``flow_curve.csv``: the DEM friction, the default closure's (already in the study
  table) and the closure whose *viscosity* is the one measured in the same runs
  (``eta0, eta1, beta`` from the constitutive crossover fit; ``lambda0, eps0, ell``
  are not measured and keep their defaults), with its friction normalised at the
  largest speed so that the *shape* of the flow curve is compared.
* ``profiles_flow_curve.csv``: every flow-curve run's profiles with a ``U`` column.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import atomic_output, write_sidecar
from .run import load_run

__all__ = ["build_tables"]


def _write(out: Path, name: str, table: pd.DataFrame, note: str, force: bool = True,
           extra: dict | None = None):
    path = out / name
    with atomic_output(path, force=force, name=name) as fh:
        table.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(path, command="python -m granshear.dem.validation",
                  parameters={"note": note}, diagnostics=extra or {}, force=force)


def _profiles(dirs, key):
    frames = []
    for value, d in dirs:
        r = load_run(d)
        t = r["profiles"].copy()
        t.insert(0, key, value)
        t.insert(1, "gap", r["stresses"]["gap"])
        frames.append(t)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _sub(root: Path, name: str, prefix: str):
    d = root / name
    if not d.exists():
        return []
    out = []
    for sub in sorted(d.iterdir()):
        if sub.is_dir() and sub.name.startswith(prefix) and (sub / "profiles.csv").exists():
            out.append((float(sub.name[len(prefix):]), sub))
    return sorted(out)


def build_tables(root: str | Path, outdir: str | Path) -> dict:
    """Write the reduced validation tables; returns a dict of what was written."""
    from ..model import Closure, flow_curve

    root, out = Path(root), Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    fits = {}
    cpath = root / "const" / "constitutive.csv.json"
    if cpath.exists():
        fits = json.loads(cpath.read_text())["diagnostics"]["fits"]
        for name in ("constitutive.csv", "constitutive_runs.csv"):
            if (root / "const" / name).exists():
                _write(out, name, pd.read_csv(root / "const" / name),
                       "bulk bins (or per-run bulk means) of the flow-curve runs",
                       extra={"fits": fits})
                written[name] = True
    fc = root / "fc" / "flow_curve.csv"
    if fc.exists():
        table = pd.read_csv(fc)
        cross = fits.get("viscosity_crossover_fit")
        if cross:
            e = float(load_run(_sub(root, "fc", "U_")[0][1])["config"].restitution)
            closure = Closure(eta0=cross["eta0"], eta1=cross["eta1"], beta=cross["beta"],
                              restitution=e)
            mu = np.ravel(flow_curve(closure, table["U"].to_numpy()).friction)
            table["model_measured_viscosity_friction"] = mu
            i = int(np.argmax(table["U"].to_numpy()))
            table["dem_shape"] = table["friction"] / table["friction"].iloc[i]
            table["model_measured_viscosity_shape"] = mu / mu[i]
            table["model_default_shape"] = (table["model_semi_friction"]
                                            / table["model_semi_friction"].iloc[i])
        _write(out, "flow_curve.csv", table, "constant-pressure flow curve: DEM vs model",
               extra={"measured_viscosity": cross})
        written["flow_curve.csv"] = True
        prof = _profiles(_sub(root, "fc", "U_"), "U")
        _write(out, "profiles_flow_curve.csv", prof, "profiles of the flow-curve runs")
    for name, sub, prefix, key, fname, target in (
            ("bagnold", "bg", "U_", "U", "bagnold.csv", "bagnold"),
            ("bagnold", "bg145", "U_", "U", "bagnold.csv", "bagnold_gap14.5"),
            ("bagnold", "bgk", "U_", "U", "bagnold.csv", "bagnold_stiff"),
            ("flow curve", "fck", "U_", "U", "flow_curve.csv", "flow_curve_stiff"),
            ("restitution", "rs", "e_", "e", "restitution.csv", "restitution")):
        p = root / sub / fname
        if p.exists():
            _write(out, target + ".csv", pd.read_csv(p), f"{name} study table ({sub})",
                   extra=json.loads((root / sub / (fname + ".json")).read_text())["diagnostics"])
            _write(out, f"profiles_{target}.csv", _profiles(_sub(root, sub, prefix), key),
                   f"profiles of the {name} runs ({sub})")
            written[target] = True
    for sub, target, note in (
            ("const_rs", "constitutive_restitution_runs.csv",
             "bulk means per run of the restitution runs (U = 0.5)"),
            ("const_k", "constitutive_stiff_runs.csv",
             "bulk means per run of the stiff (k_n = 1e4 P d) flow-curve runs")):
        p = root / sub / "constitutive_runs.csv"
        if p.exists():
            fits_sub = json.loads((root / sub / "constitutive.csv.json").read_text())
            _write(out, target, pd.read_csv(p), note,
                   extra={"fits": fits_sub["diagnostics"]["fits"]})
    for name, sub in (("body_force", "bf"), ("annular", "an"), ("default_run", "default")):
        d = root / sub
        if (d / "profiles.csv").exists():
            r = load_run(d)
            t = r["profiles"]
            _write(out, f"profiles_{name}.csv", t, f"profiles of the {name} run",
                   extra={"stresses": r["stresses"], "config": r["config"].as_dict(),
                          "wallclock_s": r["sidecar"]["diagnostics"]["wallclock_s"]})
            written[name] = True
    return written


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root")
    ap.add_argument("outdir")
    args = ap.parse_args(argv)
    print(build_tables(args.root, args.outdir))


if __name__ == "__main__":  # pragma: no cover
    main()
