r"""Every theory against the particle simulations: calibrate on one set, predict the rest.

The honest test of :mod:`granshear.theories`: each theory's free parameters are
calibrated on the planar constant-pressure flow-curve runs only
(``docs/validation/flow_curve.csv``: wall friction ``sigma/P`` against the wall
speed, six runs, weighted by their errors), and then, with no refit, the theory
*predicts*

* the velocity profiles of those same flow-curve runs (``profiles_flow_curve.csv``;
  only their friction was used),
* the body-force run (``profiles_body_force.csv``: gravity ``g = 0.02 P d^2/m``
  toward the pressure wall, the flow localises),
* the annular run (``profiles_annular.csv``: inner cylinder ``R = 6 d``, gap 8 d;
  constant volume in the DEM, solved at the constant pressure measured on the inner
  cylinder, as in :func:`granshear.dem.validation.compare_with_model`),
* the restitution sweeps (``restitution.csv`` and ``restitution_body_force.csv``,
  ``e = 0.7-0.95``; the theories that contain ``e`` get the run's ``e``, the others
  predict no dependence).

Units.  The DEM tables give speeds in the model's ``c = (P/(m rho0))**0.5`` at the
run's ``e`` and ``phi_c`` (``docs/validation.md``, Sec. 1) and body forces as
``m g d/(P_H d^3)``; both are converted once to the theories' ``(P/rho_s)**0.5`` and
``G = rho_s g d/P_H`` by :func:`granshear.theories.model_speed_unit` and
:func:`granshear.theories.model_body_force_unit`.  Velocities are compared as
``V/U`` (the DEM's slip at the moving wall counts as error: no theory has slip),
frictions as ``sigma/P`` at the moving wall, the restitution sweeps' frictions as
the studies' ratio of the walls' mean stresses, ``sigma / ((P(0) + P_H)/2)``.

Calibrated parameters (the others at their literature defaults, ``e = 0.9`` and
``phi_c = 0.637`` where a theory has them, as in the DEM):

* ``bocquet``: ``eps0`` (friction level) and ``beta``; two identical Kapitza
  walls, as the DEM's two rough walls;
* ``mu_i``: ``mu_s``, ``mu_2 - mu_s``, ``I_0``;
* ``ngf``: ``mu_s``, ``b`` (``A`` is not identifiable from uniform planar cells:
  the fluidity is uniform there and the nonlocal term vanishes; held at 0.48);
* ``ekt``: ``alpha`` and ``correlation_constant`` (the ``g0`` amplitude and the
  correlation-length constant).

Theories that weigh the grains under a body force through a packing fraction
(``phi`` parameter) get the mean mid-gap packing fraction of the flow-curve runs.
A theory that has no state somewhere is a row with a status and a message; a
disagreement is reported, never tuned away.

``python -m granshear.dem.theories_validation docs/validation`` writes
``theories_predictions.csv`` (one row per theory and prediction) and its sidecar
(calibrated values with errors, timings).
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from ..errors import GranshearError, InputDataError, InvalidParameterError
from ..model import Closure
from ..io import read_sidecar
from ..theories import THEORIES, Theory, model_body_force_unit, model_speed_unit

__all__ = ["CALIBRATIONS", "Calibration", "calibrate", "calibrated_theory", "load_inputs",
           "predict", "summary", "validate_theories", "write_predictions"]

OUTPUT = "theories_predictions.csv"
_PENALTY = 1e3


# ------------------------------------------------------------------ calibrations
@dataclass(frozen=True)
class Calibration:
    """How one theory is set up for the DEM and which parameters the flow curve fixes.

    ``make(e, phi_c, phi)`` builds it at the DEM's restitution, close packing and
    packing fraction; ``free`` lists ``(name, start, lower, upper, log)``;
    ``build(theory, values)`` applies fitted values; ``at_restitution(theory, e)``
    carries the calibrated theory to another restitution (None: no ``e``).
    """

    make: Callable[[float, float, float], Theory]
    free: tuple
    build: Callable[[Theory, dict], Theory]
    at_restitution: Callable[[Theory, float], Theory] | None = None


def _replace(theory, values):
    return theory.replace(**values)


def _bocquet_make(e, phi_c, phi):
    return THEORIES["bocquet"](Closure(restitution=e, phi_c=phi_c), walls=("kapitza", "kapitza"))


def _bocquet_at(theory, e):
    # Closure.at_restitution: Enskog loss ~ 1 - e^2, the paper's Eq. (delta)
    return type(theory)(theory.closure.at_restitution(e), walls=theory.walls)


def _mu_i_make(e, phi_c, phi):
    cls = THEORIES["mu_i"]
    return cls(phi=phi) if "phi" in cls.parameters else cls()


def _mu_i_build(theory, v):
    return theory.replace(mu_s=v["mu_s"], mu_2=v["mu_s"] + v["dmu"], I_0=v["I_0"])


def _ngf_make(e, phi_c, phi):
    cls = THEORIES["ngf"]
    return cls(phi=phi) if "phi" in cls.parameters else cls()


def _ekt_make(e, phi_c, phi):
    return THEORIES["ekt"](restitution=e, phi_c=phi_c)


#: theory name -> Calibration
CALIBRATIONS = {
    "bocquet": Calibration(_bocquet_make, (("eps0", 0.03, 0.003, 3.0, True),
                                           ("beta", 1.75, 1.05, 4.0, False)),
                           _replace, _bocquet_at),
    "mu_i": Calibration(_mu_i_make, (("mu_s", 0.3819, 0.005, 1.5, False),
                                     ("dmu", 0.2616, 1e-3, 3.0, True),
                                     ("I_0", 0.278, 1e-4, 30.0, True)), _mu_i_build),
    "ngf": Calibration(_ngf_make, (("mu_s", 0.3819, 0.005, 1.5, False),
                                   ("b", 0.9377, 1e-3, 1e3, True)), _replace),
    "ekt": Calibration(_ekt_make, (("alpha", 0.58, 1e-3, 100.0, True),
                                   ("correlation_constant", 0.5, 0.0, 20.0, False)), _replace,
                       lambda th, e: th.replace(restitution=e)),
}


def _unit(e, phi_c):
    return model_speed_unit(Closure(restitution=e, phi_c=phi_c))


# ------------------------------------------------------------------ inputs
def _read(folder: Path, name: str) -> pd.DataFrame:
    path = folder / name
    if not path.exists():
        raise InputDataError(f"validation folder {str(folder)!r} lacks {name}; it is written "
                             "by python -m granshear.dem.validation")
    return pd.read_csv(path)


def _sidecar(folder: Path, name: str) -> dict:
    side = read_sidecar(folder / name)
    return {} if side is None else side.get("diagnostics", {})


def load_inputs(folder: str | Path) -> dict:
    """The committed DEM tables this study needs, with their configurations."""
    f = Path(folder)
    fc = _read(f, "flow_curve.csv")
    out = {"flow_curve": fc, "profiles_flow_curve": _read(f, "profiles_flow_curve.csv"),
           "phi_c": 0.637, "e": 0.9}
    for name in ("body_force", "annular"):
        prof = _read(f, f"profiles_{name}.csv")
        diag = _sidecar(f, f"profiles_{name}.csv")
        if "stresses" not in diag or "config" not in diag:
            raise InputDataError(f"the sidecar of profiles_{name}.csv lacks the run's "
                                 "stresses/config")
        out[name] = {"profiles": prof, "stresses": diag["stresses"], "config": diag["config"]}
    for name in ("restitution", "restitution_body_force"):
        out[name] = {"table": _read(f, f"{name}.csv"),
                     "profiles": _read(f, f"profiles_{name}.csv"),
                     "config": _sidecar(f, f"{name}.csv").get("config", {})}
    out["phi"] = float(np.nanmean(fc["phi_mid"])) if "phi_mid" in fc else 0.6
    return out


# ------------------------------------------------------------------ calibrate
def calibrated_theory(name: str, values: dict, inputs: dict) -> Theory:
    """The theory at the DEM's ``e``, ``phi_c``, ``phi`` with calibrated ``values``."""
    cal = CALIBRATIONS[name]
    return cal.build(cal.make(inputs["e"], inputs["phi_c"], inputs["phi"]), dict(values))


def _solve(theory, U, gap, **kw):
    """TheoryResult or None (with the reason) where there is no usable state."""
    try:
        r = theory.solve_cell(U, gap, **kw)
    except GranshearError as exc:
        return None, str(exc)
    return (r, None) if r.success else (None, r.message)


def _scan_starts(chi2_at, z0, lo, hi, n_grid, candidates):
    """Starts for the local searches: ``z0`` (the literature values) and the best points
    of a full grid (``n_grid`` interior points per parameter) that are not neighbours
    of a point already picked (more than 0.15 of a range apart in some parameter)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    axes = [np.linspace(a, b, n_grid + 2)[1:-1] for a, b in zip(lo, hi)]
    points = [np.asarray(z0, float)] + [np.array(p) for p in itertools.product(*axes)]
    seen = [(chi2_at(z), z) for z in points]
    width = np.where(hi > lo, hi - lo, 1.0)
    picked = [np.asarray(z0, float)]
    for c2, zc in sorted(seen[1:], key=lambda t: t[0]):
        if len(picked) > candidates or not np.isfinite(c2):
            break
        if all(np.max(np.abs(zc - q) / width) > 0.15 for q in picked):
            picked.append(zc)
    return picked, len(seen)


def calibrate(name: str, inputs: dict, *, max_nfev: int = 200, n_grid: int | None = None,
              candidates: int = 3) -> dict:
    """Fit the theory's :data:`CALIBRATIONS` parameters to the DEM flow curve.

    Several local searches (``least_squares``, trust region in the bounds): one from the
    literature values and one from each of the ``candidates`` best non-neighbouring
    points of a coarse grid over the parameters' ranges (``n_grid`` interior points per
    parameter: 5 for two parameters, 4 for three); the lowest chi2 wins.  A single
    search from the literature values can stop in a local minimum (as in
    :func:`granshear.compare.fit_theory`).

    Returns a dict with ``theory`` (calibrated instance or None), ``values``,
    ``stderr`` (from the Jacobian, scaled by ``chi2/dof`` when above 1),
    ``chi2``, ``dof``, ``status``, ``message``, the fitted ``friction`` per run and
    ``searches`` (start values and final chi2 of every local search).
    """
    if n_grid is not None and (int(n_grid) != n_grid or n_grid < 1):
        raise InvalidParameterError(f"n_grid must be a positive integer, got {n_grid!r}")
    if int(candidates) != candidates or candidates < 0:
        raise InvalidParameterError(f"candidates must be an integer >= 0, got {candidates!r}")
    cal = CALIBRATIONS[name]
    fc = inputs["flow_curve"]
    unit = _unit(inputs["e"], inputs["phi_c"])
    U = fc["U"].to_numpy(float) * unit
    gap = fc["gap"].to_numpy(float)
    mu, err = fc["friction"].to_numpy(float), fc["friction_err"].to_numpy(float)
    base = cal.make(inputs["e"], inputs["phi_c"], inputs["phi"])
    free = cal.free

    def values(z):
        return {n: (math.exp(zi) if log else zi) for (n, *_, log), zi in zip(free, z)}

    def theory_at(z):
        try:
            return cal.build(base, values(z))
        except GranshearError:  # e.g. a closure whose delta reaches ell: no flow
            return None

    cache = {}

    def frictions(z):
        key = tuple(np.round(z, 12))
        if key not in cache:
            th = theory_at(z)
            out = np.full(U.size, np.nan)
            if th is not None:
                for i in range(U.size):
                    r, _ = _solve(th, U[i], gap[i])
                    if r is not None:
                        out[i] = r.friction
            cache[key] = out
        return cache[key]

    def resid(z):
        f = frictions(z)
        return np.where(np.isfinite(f), (f - mu) / err, _PENALTY)

    to_z = [(math.log(s) if log else s) for (_, s, _, _, log) in free]
    lo = [(math.log(a) if log else a) for (_, _, a, _, log) in free]
    hi = [(math.log(b) if log else b) for (_, _, _, b, log) in free]
    t0 = time.perf_counter()
    grid = n_grid if n_grid is not None else (5 if len(free) <= 2 else 4)

    def chi2_at(z):
        r = resid(z)
        return float(r @ r) if np.all(np.abs(r) < _PENALTY) else math.inf

    starts, n_scan = _scan_starts(chi2_at, np.clip(to_z, lo, hi), lo, hi, grid, candidates)
    sol, searches = None, []
    for zs in starts:
        s_ = least_squares(resid, np.clip(zs, lo, hi), bounds=(lo, hi), x_scale="jac",
                           diff_step=1e-5, max_nfev=max_nfev, ftol=1e-8, xtol=1e-8)
        searches.append({"start": {k: float(v) for k, v in values(zs).items()},
                         "chi2": float(np.sum(s_.fun**2)),
                         "end": {k: float(v) for k, v in values(s_.x).items()}})
        if sol is None or s_.cost < sol.cost:
            sol = s_
    f = frictions(sol.x)
    chi2 = float(np.sum(sol.fun**2))
    dof = U.size - len(free)
    J = sol.jac
    try:
        cov = np.linalg.pinv(J.T @ J) * max(1.0, chi2 / max(dof, 1))
    except np.linalg.LinAlgError:
        cov = np.full((len(free), len(free)), np.nan)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    vals = {k: float(v) for k, v in values(sol.x).items()}
    stderr = {n: float(vals[n] * s if log else s) for (n, *_, log), s in zip(free, sd)}
    ok = bool(np.isfinite(f).all())
    status = "calibrated" if ok and sol.success else "failed"
    at_bound = [n for n, zi, a, b in zip([p[0] for p in free], sol.x, lo, hi)
                if math.isclose(zi, a, rel_tol=1e-6, abs_tol=1e-8)
                or math.isclose(zi, b, rel_tol=1e-6, abs_tol=1e-8)]
    msg = sol.message if ok else (f"no state at U = {fc['U'][~np.isfinite(f)].tolist()} c "
                                  "at the optimum")
    return {"theory": theory_at(sol.x) if ok else None, "values": vals, "stderr": stderr,
            "chi2": chi2, "dof": dof, "chi2_dof": chi2 / dof if dof > 0 else math.nan,
            "status": status, "message": str(msg), "friction": f.tolist(),
            "at_bound": at_bound, "searches": searches, "grid_points": n_scan,
            "seconds": time.perf_counter() - t0, "nfev": int(sol.nfev)}


# ------------------------------------------------------------------ predict
def _velocity_errors(r, y, v_over_u, v_err):
    """RMS, max and chi2 per bin of ``V/U`` (theory minus DEM) at the DEM's bins."""
    vt = r.sample(np.clip(y, 0, r.height))["velocity"]
    d = vt - v_over_u
    return {"v_rms": float(np.sqrt(np.mean(d**2))), "v_max": float(np.max(np.abs(d))),
            "v_chi2_per_bin": float(np.mean((d / v_err) ** 2))}


def _row(name, case, status, message="", **kw):
    return {"theory": name, "case": case, "status": status, "message": message, **kw}


def _decay_length(r, y):
    """Decay length of the theory's local fluctuation over bins ``y`` (the DEM estimator)."""
    from .study import fit_decay_length

    if r.fluctuation is None:
        return math.nan
    got = r.sample(y)
    p = 1.0 if got["pressure"] is None else got["pressure"]
    return fit_decay_length(y, got["fluctuation"] / np.sqrt(p))[0]


def predict(name: str, theory: Theory, inputs: dict) -> list[dict]:
    """Rows of predictions (no refit) of the calibrated ``theory``; see the module docstring."""
    cal = CALIBRATIONS.get(name)
    e0, phi_c = inputs["e"], inputs["phi_c"]
    rows = []
    # flow-curve runs: the friction was fitted, the profiles are predicted
    fc, pf = inputs["flow_curve"], inputs["profiles_flow_curve"]
    unit0 = _unit(e0, phi_c)
    for _, run in fc.iterrows():
        case = f"flow_curve U={run['U']:g}"
        r, why = _solve(theory, run["U"] * unit0, run["gap"])
        if r is None:
            rows.append(_row(name, case, "no state", why))
            continue
        p = pf[np.isclose(pf["U"], run["U"])]
        rows.append(_row(name, case, "ok" if r.status == 0 else "outside domain",
                         friction_dem=run["friction"], friction_dem_err=run["friction_err"],
                         friction_theory=r.friction, calibrated=True,
                         **_velocity_errors(r, p["y"].to_numpy(float),
                                            p["V"].to_numpy(float) / run["U"],
                                            p["V_err"].to_numpy(float) / run["U"])))
    # body force and annulus
    for key in ("body_force", "annular"):
        d = inputs[key]
        st, cfg, prof = d["stresses"], d["config"], d["profiles"]
        U = float(cfg["speed"])
        mu_dem = st["sigma_bottom"] / st["p_bottom"]
        mu_err = mu_dem * math.hypot(st["sigma_bottom_err"] / st["sigma_bottom"],
                                     st["p_bottom_err"] / st["p_bottom"])
        th = theory if cal is None or cal.at_restitution is None or \
            math.isclose(cfg["restitution"], e0) else cal.at_restitution(theory,
                                                                         cfg["restitution"])
        unit = _unit(cfg["restitution"], cfg["phi_c"])
        if key == "body_force":
            kw = {"body_force": float(cfg["body_force"]) * model_body_force_unit()}
            U_th = U * unit / math.sqrt(st["p_top"])  # P_H = the top wall's load
        else:
            kw = {"inner_radius": float(cfg["inner_radius"])}
            U_th = U * unit / math.sqrt(st["p_bottom"])  # constant P = the inner wall's
        r, why = _solve(th, U_th, float(st["gap"]), **kw)
        if r is None:
            rows.append(_row(name, key, "no state", why, friction_dem=mu_dem,
                             friction_dem_err=mu_err))
            continue
        rows.append(_row(name, key, "ok" if r.status == 0 else "outside domain",
                         r.message if r.status else "", friction_dem=mu_dem,
                         friction_dem_err=mu_err, friction_theory=r.friction,
                         **_velocity_errors(r, prof["y"].to_numpy(float),
                                            prof["V"].to_numpy(float) / U,
                                            prof["V_err"].to_numpy(float) / U)))
    # restitution sweeps
    for key in ("restitution", "restitution_body_force"):
        d = inputs[key]
        cfg = d["config"]
        U = float(cfg.get("speed", 0.5))
        G = float(cfg.get("body_force", 0.0))
        for _, run in d["table"].iterrows():
            e = float(run["e"])
            case = f"{key} e={e:g}"
            try:
                th = theory if cal is None or cal.at_restitution is None else \
                    cal.at_restitution(theory, e)
            except GranshearError as exc:
                rows.append(_row(name, case, "no state", str(exc), e=e,
                                 friction_dem=run["friction"]))
                continue
            kw = {"body_force": G * model_body_force_unit()} if G else {}
            r, why = _solve(th, U * _unit(e, cfg.get("phi_c", phi_c)), float(run["gap"]), **kw)
            if r is None:
                rows.append(_row(name, case, "no state", why, e=e, friction_dem=run["friction"]))
                continue
            p0 = 1.0 if r.pressure is None else float(r.pressure[0])
            mean_ratio = r.friction * p0 / (0.5 * (p0 + 1.0))  # sigma over the walls' mean P
            prof = d["profiles"][np.isclose(d["profiles"]["e"], e)]
            y = prof["y"].to_numpy(float)
            extra = {}
            if "delta" in run and np.isfinite(run["delta"]):
                sel = (y >= run["fit_from_y"]) & (y < y.max())
                extra = {"delta_dem": run["delta"], "delta_dem_err": run["delta_err"],
                         "delta_theory": _decay_length(r, np.clip(y[sel], 0, r.height))}
            rows.append(_row(name, case, "ok" if r.status == 0 else "outside domain",
                             r.message if r.status else "", e=e, friction_dem=run["friction"],
                             friction_theory=mean_ratio, **extra,
                             **_velocity_errors(r, y, prof["V"].to_numpy(float) / U,
                                                prof["V_err"].to_numpy(float) / U)))
    return rows


# ------------------------------------------------------------------ all theories
def validate_theories(folder: str | Path, theories: Iterable[str] | None = None, *,
                      calibrated: dict | None = None):
    """Calibrate and predict every theory; returns ``(table, info)``.

    ``calibrated`` (theory -> values, as in the sidecar's ``calibration``) skips the
    calibration of those theories and predicts with the given values.

    ``table`` has one row per theory and case (see :func:`predict`) with
    ``friction_rel_error = friction_theory/friction_dem - 1`` and, where the DEM
    gives an error, ``friction_z``; ``info`` maps theory -> calibration summary.
    """
    inputs = load_inputs(folder)
    names = list(CALIBRATIONS) if theories is None else list(theories)
    rows, info = [], {}
    for name in names:
        if name not in THEORIES or name not in CALIBRATIONS:
            info[name] = {"status": "not available", "message":
                          f"theory {name!r} is not registered (available: {sorted(THEORIES)})"}
            continue
        if calibrated is not None and name in calibrated:
            th = calibrated_theory(name, calibrated[name], inputs)
            cal = {"theory": th, "values": dict(calibrated[name]), "status": "given"}
        else:
            cal = calibrate(name, inputs)
        info[name] = {k: v for k, v in cal.items() if k != "theory"}
        if cal["theory"] is None:
            rows.append(_row(name, "calibration", "failed", cal["message"]))
            continue
        info[name]["parameters"] = {k: (v if isinstance(v, (int, float, str)) else str(v))
                                    for k, v in cal["theory"].params().items()}
        t0 = time.perf_counter()
        rows.extend(predict(name, cal["theory"], inputs))
        info[name]["predict_seconds"] = time.perf_counter() - t0
    table = pd.DataFrame(rows)
    if "friction_theory" in table:
        table["friction_rel_error"] = table["friction_theory"] / table["friction_dem"] - 1
        if "friction_dem_err" in table:
            table["friction_z"] = ((table["friction_theory"] - table["friction_dem"])
                                   / table["friction_dem_err"])
    return table, info


def summary(table: pd.DataFrame) -> dict:
    """Per group of cases, the theory with the smallest velocity RMS and friction error."""
    if table.empty or "v_rms" not in table:
        return {}
    t = table[table["status"].isin(["ok", "outside domain"])].copy()
    t["group"] = t["case"].str.split(" ").str[0]
    out = {}
    for g, sub in t.groupby("group"):
        per = sub.groupby("theory").agg(v_rms=("v_rms", "mean"),
                                        friction_abs_rel=("friction_rel_error",
                                                          lambda x: float(np.nanmean(np.abs(x)))))
        out[g] = {"v_rms": per["v_rms"].to_dict(),
                  "friction_abs_rel_error": per["friction_abs_rel"].to_dict(),
                  "best_velocity": str(per["v_rms"].idxmin()),
                  "best_friction": (str(per["friction_abs_rel"].idxmin())
                                    if per["friction_abs_rel"].notna().any() else None)}
    return out


def write_predictions(folder: str | Path, outdir: str | Path | None = None, *,
                      theories: Iterable[str] | None = None, force: bool = False) -> Path:
    """Write ``theories_predictions.csv`` and its sidecar into ``outdir`` (default ``folder``)."""
    from ..io import atomic_output, write_sidecar

    out = Path(outdir or folder) / OUTPUT
    table, info = validate_theories(folder, theories)
    with atomic_output(out, force=force, name="predictions") as fh:
        table.to_csv(fh, index=False, float_format="%.6g")
    write_sidecar(out, command="python -m granshear.dem.theories_validation",
                  parameters={"inputs": str(folder), "theories": list(info)},
                  diagnostics={"calibration": info, "summary": summary(table),
                               "note": "calibrated on flow_curve.csv only; everything else "
                                       "predicted with no refit"}, force=force)
    return out


def main(argv=None) -> int:
    """``python -m granshear.dem.theories_validation FOLDER [--out DIR] [--force]``."""
    ap = argparse.ArgumentParser(prog="python -m granshear.dem.theories_validation",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="folder of the reduced DEM tables (docs/validation)")
    ap.add_argument("--out", help="output folder (default: the input folder)")
    ap.add_argument("--theories", default=",".join(CALIBRATIONS))
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args(argv)
    path = write_predictions(a.folder, a.out, theories=a.theories.split(","), force=a.force)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
