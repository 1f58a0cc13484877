r"""The granular fluidity measured in the gravity cell: stress and strain-rate fields per bin.

The nonlocal fluidity theory (:class:`granshear.theories.NGF`) writes
:math:`\dot\gamma = g\,\mu`; Zhang & Kamrin (PRL 118, 058001, 2017) found the
fluidity to be a kinematic quantity, :math:`g = F(\phi)\,\delta v/d`, with
:math:`\delta v` the velocity fluctuation.  This module measures every term in
bins of the planar gravity cell (:mod:`granshear.dem.gravity`, production dumps
written with ``dump_stress=True``), so that the relation is tested without fitting:

* **stress**: in a bin of volume :math:`V_b` (``lx * dy * dz``),

  .. math:: \sigma_{ab} = \frac{1}{V_b}\Big[\sum_{i \in b} S^{c}_{i,ab}
            - \sum_{i \in b} m_i\, \delta v_{i,a}\, \delta v_{i,b}\Big],

  with :math:`S^c_i` LAMMPS' per-atom contact stress times volume
  (``compute stress/atom NULL pair``; half of each contact to each grain) and
  :math:`\delta v_i = v_i - \bar v_b` the velocity relative to the bin's mean
  (the kinetic part, without the mean flow).  Tension is positive; the pressure
  is :math:`p = -\mathrm{tr}\,\sigma/3` and :math:`\mu = |\sigma_{xy}|/p`.
* **shear rate**: :math:`\dot\gamma = |\partial_y \bar v_x|` by centred
  differences across the gap in each horizontal slab;
* **fluidity** :math:`g = \dot\gamma/\mu` and the Zhang-Kamrin ratio
  :math:`g d/\delta v` with :math:`\delta v = \langle|\delta \mathbf v|^2\rangle^{1/2}`
  (all three components; divide by :math:`\sqrt 3` for one component).

Each grain is counted whole in the bin of its centre (no coarse-graining
function), and the grains' contacts with the glued walls enter with the grain's
half only, so bins touching a wall are biased and left out of the bulk.
Errors are standard errors of block means over frames.  Units: ``d = m = g = 1``
(stresses in ``m g/d^2``, speeds in ``(g d)^1/2``, ``g`` in ``(g/d)^1/2``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from ..io import read_sidecar
from .config import DENSITY
from .gravity import STRESS_DUMP_COLUMNS
from .study import fit_power_law

__all__ = ["stress_fields", "cylindrical_frames", "weight_check", "lithostatic_gradient",
           "zhang_kamrin_test",
           "run_fields", "FIELD_COLUMNS"]

#: per-bin quantities of :func:`stress_fields` that carry a block error ``<name>_err``
FIELD_COLUMNS = ("phi", "V", "dv", "sxx", "syy", "szz", "sxy", "p", "mu", "gdot", "g",
                 "g_d_over_dv")
_COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")


def _bin_sums(frames: dict, iy, iz, ny, nz, sel):
    """Sums per (y, z) bin over the selected grain-frames (flattened arrays)."""
    k = (iy * nz + iz)[sel]
    n = ny * nz

    def s(w):
        return np.bincount(k, weights=w[sel], minlength=n)
    m = frames["radius"] ** 3 * 8.0 * (DENSITY * math.pi / 6.0)  # m = rho_s pi d^3/6
    vol = frames["radius"] ** 3 * (4.0 * math.pi / 3.0)
    out = {"count": np.bincount(k, minlength=n).astype(float), "m": s(m), "vol": s(vol)}
    for a in ("vx", "vy", "vz"):
        out["m" + a] = s(m * frames[a])
    for a, b in (("vx", "vx"), ("vy", "vy"), ("vz", "vz"), ("vx", "vy")):
        out[f"m{a}{b}"] = s(m * frames[a] * frames[b])
    for c, col in zip(_COMPONENTS, STRESS_DUMP_COLUMNS):
        out["S" + c] = s(frames[col])
    return out


def _fields(sums, *, n_frames, vbin, ny, nz, dy, min_count, r_centre=None):
    """Bin fields from the sums of :func:`_bin_sums` over ``n_frames`` frames."""
    c = sums["count"]
    with np.errstate(invalid="ignore", divide="ignore"):
        M = np.where(c >= min_count, sums["m"], np.nan)
        V = {a: sums["m" + a] / M for a in ("vx", "vy", "vz")}
        # sum m dv_a dv_b = sum m v_a v_b - M V_a V_b
        kin = {a + b: sums[f"mv{a}v{b}"] - M * V["v" + a] * V["v" + b]
               for a, b in (("x", "x"), ("y", "y"), ("z", "z"), ("x", "y"))}
        vol = vbin * n_frames
        sig = {c_: (sums["S" + c_] - kin.get(c_, 0.0)) / vol for c_ in ("xx", "yy", "zz", "xy")}
        p = -(sig["xx"] + sig["yy"] + sig["zz"]) / 3.0
        mu = np.abs(sig["xy"]) / p
        dv = np.sqrt((kin["xx"] + kin["yy"] + kin["zz"]) / M)
        Vx = V["vx"].reshape(ny, nz)
        if ny > 1:
            dVdy = np.gradient(Vx, dy, axis=0)
            if r_centre is not None:  # annulus: r d(V/r)/dr = dV/dr - V/r
                dVdy = dVdy - Vx / r_centre[:, None]
            gdot = np.abs(dVdy).ravel()
        else:
            gdot = np.full(c.shape, np.nan)
        g = gdot / mu
        out = {"phi": sums["vol"] / vol, "V": V["vx"], "dv": dv,
               "sxx": sig["xx"], "syy": sig["yy"], "szz": sig["zz"], "sxy": sig["xy"],
               "p": p, "mu": mu, "gdot": gdot, "g": g, "g_d_over_dv": g / dv}
    return out


def cylindrical_frames(frames, *, inner_radius: float) -> dict:
    """The annulus' grains in the gap's frame: ``x`` along the flow (azimuthal), ``y``
    across the gap (``r - inner_radius``), ``z`` up.

    Returns a dict of arrays with ``y = r - R``, ``vx = v_theta``, ``vy = v_r`` and, if
    present, the contact stresses rotated (``c_sa[1..6]`` become ``theta theta, r r,
    z z, theta r, theta z, r z``); the other columns unchanged.  Units as the input.
    """
    if not (math.isfinite(inner_radius) and inner_radius > 0):
        raise InvalidParameterError(f"inner_radius must be finite and > 0, got {inner_radius!r}")
    x, y = np.asarray(frames["x"], float), np.asarray(frames["y"], float)
    r = np.hypot(x, y)
    c, s = x / r, y / r
    out = {k: np.asarray(frames[k]) for k in frames}
    vx, vy = np.asarray(frames["vx"], float), np.asarray(frames["vy"], float)
    out["x"] = np.arctan2(y, x) * r  # arc length at the grain's radius
    out["y"] = r - inner_radius
    out["vx"], out["vy"] = -s * vx + c * vy, c * vx + s * vy
    if all(col in frames for col in STRESS_DUMP_COLUMNS):
        sxx, syy, szz, sxy, sxz, syz = (np.asarray(frames[col], float)
                                        for col in STRESS_DUMP_COLUMNS)
        rot = (s * s * sxx - 2 * s * c * sxy + c * c * syy,       # theta theta
               c * c * sxx + 2 * s * c * sxy + s * s * syy,       # r r
               szz,
               s * c * (syy - sxx) + (c * c - s * s) * sxy,       # theta r
               -s * sxz + c * syz,                                # theta z
               c * sxz + s * syz)                                 # r z
        out.update(zip(STRESS_DUMP_COLUMNS, rot))
    return out


def stress_fields(frames, *, lx: float | None, y_edges, z_edges, n_blocks: int = 8,
                  min_count: int = 20, inner_radius: float | None = None) -> pd.DataFrame:
    r"""Stress, shear rate and fluidity per ``(y, z)`` bin of the gravity cell.

    Planar cell: bins are slabs ``lx dy dz``.  Annulus (``inner_radius`` given, frames
    from :func:`cylindrical_frames`): bins are rings of volume ``2 pi (R + y) dy dz``,
    ``x``/``y`` components are azimuthal/radial, and the shear rate is
    :math:`\dot\gamma = |\partial_r V - V/r|` (the rate of strain of a swirl; zero
    for a rigid rotation).

    Parameters
    ----------
    frames : mapping
        Arrays ``(frames, grains)``: ``radius, y, z, vx, vy, vz`` and the contact
        stresses ``STRESS_DUMP_COLUMNS`` (``m g d``), as
        :func:`granshear.dem.parse.read_dump` returns them.
    lx : float or None
        Periodic length along the flow (d): a bin's volume is ``lx dy dz`` (None
        with ``inner_radius``).
    y_edges, z_edges : array_like
        Bin edges across the gap (from the moving wall) and in height (d); the
        ``y`` bins must be uniform (the shear rate is a centred difference).
    n_blocks : int
        Blocks of frames for the errors.
    min_count : int
        Fewest grain-frames for a bin's values (else NaN), per block.
    inner_radius : float, optional
        The annulus' inner radius ``R`` (d): ring bins and the cylindrical shear rate.

    Returns
    -------
    pandas.DataFrame
        One row per bin: ``y, z, n_samples`` and every :data:`FIELD_COLUMNS`
        entry with its ``_err`` (block standard error).
    """
    need = ("radius", "y", "z", "vx", "vy", "vz", *STRESS_DUMP_COLUMNS)
    missing = [c for c in need if c not in frames]
    if missing:
        raise InputDataError(f"frames lack the columns {missing}: run the gravity cell with "
                             "dump_stress=True (--dump-stress)")
    ye, ze = np.asarray(y_edges, float), np.asarray(z_edges, float)
    if ye.ndim != 1 or len(ye) < 2 or np.any(np.diff(ye) <= 0):
        raise InvalidParameterError("y_edges must be increasing, at least 2 edges")
    if ze.ndim != 1 or len(ze) < 2 or np.any(np.diff(ze) <= 0):
        raise InvalidParameterError("z_edges must be increasing, at least 2 edges")
    dy = np.diff(ye)
    if not np.allclose(dy, dy[0], rtol=1e-9):
        raise InvalidParameterError("y_edges must be uniform (centred differences)")
    if inner_radius is None and not (lx is not None and math.isfinite(lx) and lx > 0):
        raise InvalidParameterError(f"lx must be finite and > 0, got {lx!r}")
    if inner_radius is not None and not (math.isfinite(inner_radius) and inner_radius > 0):
        raise InvalidParameterError(f"inner_radius must be finite and > 0, got {inner_radius!r}")
    arr = {c: np.asarray(frames[c], float) for c in need}
    F = arr["y"].shape[0]
    if F < 2:
        raise InvalidParameterError("frames must hold at least 2 frames")
    n_blocks = max(2, min(int(n_blocks), F))
    ny, nz = len(ye) - 1, len(ze) - 1
    iy = np.digitize(arr["y"], ye) - 1
    iz = np.digitize(arr["z"], ze) - 1
    inside = (iy >= 0) & (iy < ny) & (iz >= 0) & (iz < nz)
    iy, iz = np.clip(iy, 0, ny - 1), np.clip(iz, 0, nz - 1)
    dz = np.diff(ze)[None, :].repeat(ny, 0)
    if inner_radius is None:
        vbin, r_centre = (lx * dy[0] * dz).ravel(), None
    else:
        r_centre = inner_radius + 0.5 * (ye[1:] + ye[:-1])
        vbin = (2 * math.pi * r_centre[:, None] * dy[0] * dz).ravel()
    kw = dict(vbin=vbin, ny=ny, nz=nz, dy=dy[0], r_centre=r_centre)
    per = []
    for blk in np.array_split(np.arange(F), n_blocks):
        sub = {c: a[blk].ravel() for c, a in arr.items()}
        sums = _bin_sums(sub, iy[blk].ravel(), iz[blk].ravel(), ny, nz, inside[blk].ravel())
        per.append(_fields(sums, n_frames=len(blk), min_count=min_count, **kw))
    flat = {c: a.ravel() for c, a in arr.items()}
    total = _bin_sums(flat, iy.ravel(), iz.ravel(), ny, nz, inside.ravel())
    allf = _fields(total, n_frames=F, min_count=min_count * n_blocks, **kw)
    yc = np.repeat(0.5 * (ye[1:] + ye[:-1]), nz)
    zc = np.tile(0.5 * (ze[1:] + ze[:-1]), ny)
    out = {"y": yc, "z": zc, "n_samples": total["count"].astype(int)}
    for name in FIELD_COLUMNS:
        blocks = np.array([b[name] for b in per])
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN bins stay NaN
            good = np.isfinite(blocks).sum(axis=0)
            sd = np.nanstd(blocks, axis=0, ddof=1) if len(per) > 1 else np.nan
            out[name] = allf[name]
            out[name + "_err"] = np.where(good > 1, sd / np.sqrt(np.maximum(good, 1)), np.nan)
    return pd.DataFrame(out)


def weight_check(fields: pd.DataFrame, *, gravity: float = 1.0, width: float) -> pd.DataFrame:
    r"""The vertical stress of horizontal slabs against the weight of the grains above.

    Sums the bins of each height ``z`` across the gap: ``-sigma_zz`` averaged over
    the slab against :math:`W(z) = \rho_s g \int_z^\infty \phi\,dz'` (the bins'
    own packing fractions, half of the slab's own layer), both per unit area of
    the flowing width ``width`` (d).  In a static bed without wall support
    the ratio is 1; friction on the side walls carries part of the weight
    (Janssen), so it falls below 1 with depth.  Returns ``z, sigma_zz, weight,
    ratio, p`` per slab (``m g/d^2``).
    """
    t = fields.copy()
    ny = t["y"].nunique()
    if ny * t["z"].nunique() != len(t):
        raise InvalidParameterError("fields must hold a full (y, z) grid of bins")
    dy = float(np.diff(np.sort(t["y"].unique()))[0]) if ny > 1 else width
    g = t.groupby("z", sort=True)
    # slab means over the flowing width: sum over y bins of (bin value x dy) / width
    szz = g["szz"].apply(lambda s: np.nansum(s) * dy / width)
    p = g["p"].apply(lambda s: np.nansum(s) * dy / width)
    phi = g["phi"].apply(lambda s: np.nansum(s) * dy / width).to_numpy()
    z = szz.index.to_numpy()
    dz = np.gradient(z) if len(z) > 1 else np.ones(1)
    above = np.cumsum((phi * dz)[::-1])[::-1] - 0.5 * phi * dz
    weight = DENSITY * gravity * above
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = -szz.to_numpy() / weight
    return pd.DataFrame({"z": z, "phi": phi, "sigma_zz": szz.to_numpy(), "p": p.to_numpy(),
                         "weight": weight, "ratio": ratio})


def zhang_kamrin_test(fields: pd.DataFrame, *, mask=None, min_snr: float = 2.0) -> dict:
    r"""How well :math:`g d/\delta v` collapses on a function of :math:`\phi` alone.

    Over the selected bins with finite, positive ``g``: the spread (standard
    deviation of ``ln``) of ``g`` itself, of ``g d/delta v``, and of
    ``g d/delta v`` about a straight line in ``phi`` (``ln F = a + b phi``); and
    the partial dependence on the pressure, ``c`` in
    ``ln(g d/delta v) = a + b phi + c ln p`` (``c = 0`` if ``F`` depends on ``phi`` only).
    Bins whose ``mu`` or ``gdot`` is below ``min_snr`` block errors (where those
    columns exist) are left out: there ``g = gdot/mu`` is not measured.
    """
    t = fields if mask is None else fields[np.asarray(mask, bool)]
    ok = (np.isfinite(t["g"]) & (t["g"] > 0) & np.isfinite(t["g_d_over_dv"])
          & (t["g_d_over_dv"] > 0) & np.isfinite(t["phi"]) & (t["p"] > 0))
    for col in ("mu", "gdot"):
        if f"{col}_err" in t.columns:
            ok &= ~(t[col].abs() < min_snr * t[f"{col}_err"])
    t = t[ok]
    if len(t) < 4:
        raise InputDataError(f"only {len(t)} bins have a finite positive fluidity "
                             "(need >= 4): is the bed flowing?")
    lg, lF = np.log(t["g"].to_numpy()), np.log(t["g_d_over_dv"].to_numpy())
    phi, lp = t["phi"].to_numpy(), np.log(t["p"].to_numpy())
    A = np.column_stack([np.ones_like(phi), phi])
    coef, *_ = np.linalg.lstsq(A, lF, rcond=None)
    res = lF - A @ coef
    A3 = np.column_stack([np.ones_like(phi), phi, lp])
    coef3, *_ = np.linalg.lstsq(A3, lF, rcond=None)
    r3 = lF - A3 @ coef3
    dof = max(1, len(lF) - 3)
    cov = np.linalg.pinv(A3.T @ A3) * (r3 @ r3) / dof
    # how g itself follows the fluctuation: g ~ dv^k (k = 1 for Zhang-Kamrin at fixed phi)
    k, k_err, _ = fit_power_law(t["dv"].to_numpy(), t["g"].to_numpy())
    return {"bins": int(len(t)), "left_out": int((~ok).sum()),
            "phi_range": [float(phi.min()), float(phi.max())],
            "spread_ln_g": float(np.std(lg, ddof=1)),
            "spread_ln_F": float(np.std(lF, ddof=1)),
            "spread_ln_F_about_line": float(np.std(res, ddof=2)),
            "F_line": {"a": float(coef[0]), "b": float(coef[1]),
                       "F_at_phi_0.55": float(np.exp(coef[0] + 0.55 * coef[1])),
                       "F_at_phi_0.60": float(np.exp(coef[0] + 0.60 * coef[1]))},
            "pressure_exponent": float(coef3[2]),
            "pressure_exponent_err": float(math.sqrt(cov[2, 2])),
            "g_vs_dv_exponent": k, "g_vs_dv_exponent_err": k_err,
            "median_F": float(np.median(t["g_d_over_dv"]))}


def run_fields(outdir, *, bin_width: float = 1.0, bin_height: float = 1.0,
               n_blocks: int = 8, wall_margin: float = 1.5) -> pd.DataFrame:
    """:func:`stress_fields` of a finished gravity run written with ``dump_stress``
    (planar, or annular through :func:`cylindrical_frames`).

    Reads the run's sidecar (configuration, surface height) and its production
    dump.  Adds ``bulk``: bins more than ``wall_margin`` (d) from both walls, the
    floor and the free surface, where each grain's contacts are all counted.
    """
    import json
    from pathlib import Path

    from .gravity import GravityCellConfig, dump_columns
    from .gravity_run import PROFILES, WORK
    from .parse import read_dump

    out = Path(outdir)
    try:
        side = read_sidecar(out / PROFILES, required=True, what="the run's sidecar")
    except OSError as exc:
        raise InputDataError(f"cannot read the run's sidecar in {str(out)!r}: {exc}") from None
    cfg = GravityCellConfig.from_dict(side["parameters"])
    if not cfg.dump_stress:
        raise InputDataError(f"{str(out)!r} was run without dump_stress (--dump-stress): "
                             "its dumps hold no stresses")
    state = json.loads((out / WORK / "state.json").read_text())
    prod = [s for s in state["segments"] if s["kind"] == "production"][-1]
    frames = read_dump(out / WORK / f"dump_{prod['index']}.txt", dump_columns(cfg))
    h = float(side["diagnostics"]["surface_height"])
    annular = cfg.geometry == "annular"
    cols = (cylindrical_frames(frames.columns, inner_radius=cfg.inner_radius) if annular
            else frames.columns)
    t = stress_fields(cols, lx=None if annular else cfg.lx_lattice,
                      y_edges=np.arange(0.0, cfg.gap + 1e-9, bin_width),
                      z_edges=np.arange(0.0, h + bin_height, bin_height), n_blocks=n_blocks,
                      inner_radius=cfg.inner_radius if annular else None)
    t["bulk"] = ((t["y"] > wall_margin) & (t["y"] < cfg.gap - wall_margin)
                 & (t["z"] > wall_margin) & (t["z"] < h - wall_margin))
    return t


def lithostatic_gradient(weights: pd.DataFrame, *, z_min: float, z_max: float,
                         gravity: float = 1.0) -> dict:
    r"""Slope of ``-sigma_zz(z)`` over ``[z_min, z_max]`` against :math:`\phi \rho_s g`.

    ``weights`` as :func:`weight_check` returns it.  Returns the least-squares
    slope, ``rho_s g <phi>`` over the same slabs and their ratio (1 for a bed
    whose side walls carry none of its weight).
    """
    w = weights[(weights["z"] >= z_min) & (weights["z"] <= z_max)]
    if len(w) < 2:
        raise InvalidParameterError(f"[z_min, z_max] = [{z_min:g}, {z_max:g}] holds "
                                    f"{len(w)} slab(s); need >= 2")
    slope = float(np.polyfit(w["z"], w["sigma_zz"], 1)[0])  # sigma_zz < 0, rising to 0
    expect = float(DENSITY * gravity * w["phi"].mean())
    return {"slope": slope, "phi_rho_s_g": expect, "ratio": slope / expect,
            "slabs": int(len(w))}
