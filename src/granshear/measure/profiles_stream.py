"""Profiles of a long track table read in frame windows: memory bounded by a window.

:func:`profiles_of_file` gives the result of
:func:`granshear.measure.profiles.compute_profiles` on the whole table (to the
rounding of sums, ~1e-15 relative) while holding one window of whole frames
plus the three frames after it (the longest lag of the noise estimate).  The
table must be sorted by frame, as ``granshear track`` writes it
(:func:`is_frame_sorted` tells); Parquet is read by row batches, CSV in
chunks.

It makes the passes that ``compute_profiles`` makes over its arrays, in the
same order of steps, so that every selection is the same:

1. a scan: the checks of the columns, the row order, the frame and particle
   ranges, the number of steps and of distinct particles; from these the
   order of the steps ``compute_profiles`` would walk (a dense
   (frame, particle) grid, or the steps frame by frame);
2. the strided subsample of the steps in that order (at most ~2e6 steps):
   geometry, bins and noise source (``compute_profiles``' own ``_plan``);
3. the accumulation of the per-(frame, bin) sums and the lag sums, window by
   window, the lag segments chosen by the global step index as
   ``compute_profiles`` chooses them; then ``compute_profiles``' own
   completion (noise, block bootstrap, table).

With a ``checkpoint`` folder the sums are saved after every window of
pass 3; ``resume=True`` repeats the cheap passes 1-2 and continues pass 3
after the last saved window.

Public API
----------
profiles_of_file
    Track file -> :class:`~granshear.measure.profiles.ProfilesResult`.
is_frame_sorted
    Whether a track file can be streamed.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import InputDataError, InvalidParameterError
from .profiles import (
    _CHUNK,
    _LAG_MAX,
    _SUBSAMPLE,
    MAX_EP,
    ProfilesResult,
    _accumulate,
    _check_arguments,
    _complete,
    _ep_bound,
    _finish_sums,
    _plan,
    _static_step,
    _wall_band,
)
from .progress import progress_bar
from .steps import check_coordinate_range

__all__ = ["is_frame_sorted", "profiles_of_file"]

_REQUIRED = ("frame", "particle", "x", "y")
_LOOKAHEAD = 3  # frames after a window: a lag segment spans 3 steps
STATE = "profiles-state.npz"
MANIFEST = "manifest.json"


# ------------------------------------------------------------------ reading
def _names(path: Path) -> list[str]:
    if path.suffix.lower() == ".csv":
        return list(pd.read_csv(path, nrows=0).columns)
    import pyarrow.parquet as pq

    return list(pq.read_schema(path).names)


def _batches(path: Path, columns, rows: int):
    if path.suffix.lower() == ".csv":
        yield from pd.read_csv(path, usecols=columns, chunksize=rows)
        return
    import pyarrow.parquet as pq

    with pq.ParquetFile(path) as pf:
        for i in range(pf.num_row_groups):
            t = pf.read_row_group(i, columns=columns, use_threads=False)
            for k in range(0, t.num_rows, rows):
                yield t.slice(k, rows).to_pandas()
            del t


def _windows(path: Path, columns, window_rows: int):
    """DataFrames of whole frames (>= ``_LOOKAHEAD + 1`` frames each but the last) with a
    global row offset, in file order; the file need not be frame-sorted (the scan checks)."""
    buf, n_buf, offset = [], 0, 0
    for b in _batches(path, columns, max(window_rows // 4, 1024)):
        buf.append(b)
        n_buf += len(b)
        if n_buf < window_rows:
            continue
        df = pd.concat(buf, ignore_index=True)
        fr = df["frame"].to_numpy()
        # cut before the last frame value seen (it may continue in the next batch)
        other = np.flatnonzero(fr != fr[-1])
        cut = int(other[-1]) + 1 if other.size else 0
        if cut == 0 or np.unique(fr[:cut]).size <= _LOOKAHEAD:
            buf, n_buf = [df], len(df)
            continue
        yield offset, df.iloc[:cut].reset_index(drop=True)
        offset += cut
        rest = df.iloc[cut:].reset_index(drop=True)
        buf, n_buf = [rest], len(rest)
    if n_buf:
        df = pd.concat(buf, ignore_index=True)
        if len(df):
            yield offset, df


def is_frame_sorted(path) -> bool:
    """True if the rows of the track file are sorted by frame and not by (particle, frame)."""
    import pyarrow as pa

    try:
        scan = _scan(Path(path), 1 << 18, check_only_order=True)
    except (InputDataError, ValueError, OSError, pd.errors.ParserError,
            pd.errors.EmptyDataError, pa.ArrowException):
        return False  # the whole-table reader says what is wrong
    return scan["frame_sorted"] and not scan["particle_ordered"]


# ------------------------------------------------------------------ pass 1: the scan
def _steps_of(f, p, own_until=None):
    """Steps (row pairs) of frame-sorted rows ``f, p``: ``(i0, i1)`` in (source frame,
    destination row) order; with ``own_until``, only sources before that row."""
    order = np.lexsort((f, p))
    fo, po = f[order], p[order]
    ok = (po[1:] == po[:-1]) & (fo[1:] - fo[:-1] == 1)
    i0, i1 = order[:-1][ok], order[1:][ok]
    if own_until is not None:
        keep = i0 < own_until
        i0, i1 = i0[keep], i1[keep]
    srt = np.lexsort((i1, f[i0]))
    return i0[srt], i1[srt]


def _int_column(col, name):
    col = np.asarray(col)
    if not np.issubdtype(col.dtype, np.number):
        msg = f"tracks column {name!r} is not numeric (dtype {col.dtype})"
        raise InputDataError(msg)
    if np.issubdtype(col.dtype, np.floating):
        bad = ~np.isfinite(col)
        if bad.any():
            return col, bad
        if np.any(col != np.round(col)):
            msg = f"tracks column {name!r} must hold integers; found non-integer values"
            raise InputDataError(msg)
    return col.astype(np.int64, copy=False), None


def _scan(path: Path, window_rows: int, *, check_only_order: bool = False) -> dict:
    names = _names(path)
    missing = [c for c in _REQUIRED if c not in names]
    if missing:
        msg = (f"tracks lack column(s) {missing}; found {names}. The track table "
               "must use trackpy's schema (frame, particle, x, y in px); rename the columns")
        raise InputDataError(msg)
    cols = [*_REQUIRED, *(["ep"] if "ep" in names else [])]
    n = 0
    nan_count = {c: 0 for c in _REQUIRED}
    nan_first = {}
    absmax = {"x": 0.0, "y": 0.0}
    frame_sorted = particle_ordered = True
    f_min = f_max = p_min = p_max = None
    distinct = np.zeros(0, np.int64)
    n_steps = 0
    have_ep = "ep" in names
    ep_any = False
    dup_keys = []
    last = None  # (frame, particle) of the previous row, and the previous window's last frame
    prev_frame_rows = None
    for off, w in _windows(path, cols, window_rows):
        arrs = {}
        for c in _REQUIRED:
            raw = w[c].to_numpy()
            if c in ("x", "y"):
                try:
                    raw = raw.astype(float)
                except (TypeError, ValueError):
                    msg = f"tracks column {c!r} is not numeric"
                    raise InputDataError(msg) from None
                bad = ~np.isfinite(raw)
                if raw.size and not bad.any():
                    absmax[c] = max(absmax[c], float(np.max(np.abs(raw))))
            else:
                raw, bad = _int_column(raw, c)
            if bad is not None and bad.any():
                nan_count[c] += int(bad.sum())
                nan_first.setdefault(c, off + int(np.flatnonzero(bad)[0]))
            arrs[c] = raw
        n += len(w)
        if any(nan_count.values()):
            continue
        f, p = arrs["frame"], arrs["particle"]
        if "ep" in names:
            fin = np.isfinite(w["ep"].to_numpy(dtype=float))
            have_ep = have_ep and bool(fin.all())
            ep_any = ep_any or bool(fin.any())
        ff = f if last is None else np.concatenate([[last[0]], f])
        pp = p if last is None else np.concatenate([[last[1]], p])
        df_, dp_ = np.diff(ff), np.diff(pp)
        frame_sorted &= bool(np.all(df_ >= 0))
        particle_ordered &= bool(np.all((dp_ > 0) | ((dp_ == 0) & (df_ > 0))))
        last = (int(f[-1]), int(p[-1]))
        if check_only_order:
            if not frame_sorted:
                break
            continue
        if not frame_sorted:
            continue
        f_min = int(f[0]) if f_min is None else f_min
        f_max = int(f[-1])
        p_min = int(p.min()) if p_min is None else min(p_min, int(p.min()))
        p_max = int(p.max()) if p_max is None else max(p_max, int(p.max()))
        distinct = np.union1d(distinct, p)
        key = np.stack([f, p])
        u, cnt = np.unique(key, axis=1, return_counts=True)
        if (cnt > 1).any():
            dup_keys.append(u[:, cnt > 1])
        # steps arriving in this window (from its rows or the previous window's last frame)
        if prev_frame_rows is not None:
            fc, pc = np.concatenate([prev_frame_rows[0], f]), np.concatenate([prev_frame_rows[1],
                                                                              p])
        else:
            fc, pc = f, p
        order = np.lexsort((fc, pc))
        fo, po = fc[order], pc[order]
        n_steps += int(np.count_nonzero((po[1:] == po[:-1]) & (fo[1:] - fo[:-1] == 1)))
        k = f == f[-1]
        prev_frame_rows = (f[k], p[k])
    for c in _REQUIRED:
        if nan_count[c]:
            msg = (f"tracks column {c!r} has {nan_count[c]} NaN/inf value(s) (first at row "
                   f"{nan_first[c]}); drop those rows (tracks.dropna()) first")
            raise InputDataError(msg)
    if n < 2:
        msg = f"tracks have {n} row(s); at least two frames of one particle are needed"
        raise InputDataError(msg)
    for c, v in absmax.items():
        check_coordinate_range(c, v)
    out = {"n_rows": n, "frame_sorted": frame_sorted, "particle_ordered": particle_ordered,
           "columns": cols, "names": names}
    if check_only_order or not frame_sorted:
        return out
    if dup_keys:
        d = np.concatenate(dup_keys, axis=1)
        msg = (f"tracks have {d.shape[1]} duplicate (frame, particle) row(s), e.g. particle "
               f"{int(d[1, 0])} in frame {int(d[0, 0])}; each particle may appear once per "
               "frame: remove duplicates (tracks.drop_duplicates(['frame', 'particle'])) or "
               "re-link the tracks")
        raise InputDataError(msg)
    n_frames = f_max - f_min + 1
    n_ids = p_max - p_min + 1
    limit = 4 * n + 1024
    grid = n_ids <= limit and n_frames * n_ids <= limit and n_frames >= 2
    compact = (not grid) and n_ids > limit and n_frames * distinct.size <= limit
    out.update(f_min=f_min, n_frames=n_frames, p_min=p_min, n_ids=n_ids, n_steps=n_steps,
               n_distinct=int(distinct.size), have_ep=have_ep, ep_any=ep_any,
               mode="grid" if grid else ("compact" if compact else "walk"),
               n_cand=(n_frames - 1) * n_ids if grid else n_steps,
               n_gap=n - int(distinct.size) - n_steps)
    return out


# ------------------------------------------------------------------ windows with steps
def _contexts(path, scan, window_rows):
    """Per window: context arrays (window rows + ``_LOOKAHEAD`` frames), the window's own
    steps in ``compute_profiles``' order with their global candidate index, and the
    other steps of the context (for the lag segments)."""
    cols = scan["columns"]
    mode = scan["mode"]
    count = 0  # steps so far (the candidate index of the pairs modes)
    it = _windows(path, cols, window_rows)
    cur = next(it, None)
    nxt = next(it, None)
    while cur is not None:
        off, w = cur
        parts = [w]
        if nxt is not None:
            fr = nxt[1]["frame"].to_numpy()
            first = np.unique(fr)[:_LOOKAHEAD]
            parts.append(nxt[1].iloc[: int(np.searchsorted(fr, first[-1], side="right"))])
        ctx = pd.concat(parts, ignore_index=True) if len(parts) > 1 else w
        f = ctx["frame"].to_numpy().astype(np.int64)
        p = ctx["particle"].to_numpy().astype(np.int64)
        x = ctx["x"].to_numpy(dtype=float)
        y = ctx["y"].to_numpy(dtype=float)
        ep = ctx["ep"].to_numpy(dtype=float) if "ep" in ctx.columns else None
        i0, i1 = _steps_of(f, p)
        own = i0 < len(w)
        o0, o1 = i0[own], i1[own]
        if mode == "grid":
            cand = (f[o0] - scan["f_min"]) * scan["n_ids"] + (p[o0] - scan["p_min"])
            srt = np.argsort(cand, kind="stable")
        elif mode == "compact":
            srt = np.lexsort((p[o0], f[o0]))
            cand = None
        else:
            srt = np.arange(o0.size)  # already (source frame, destination row)
            cand = None
        o0, o1 = o0[srt], o1[srt]
        cand = cand[srt] if cand is not None else count + np.arange(o0.size)
        count += o0.size
        yield {"offset": off, "n_window": len(w), "f": f, "p": p, "x": x, "y": y, "ep": ep,
               "own": (o0, o1), "cand": cand, "other": (i0[~own], i1[~own])}
        cur = nxt
        nxt = next(it, None) if cur is not None else None


# ------------------------------------------------------------------ checkpoints
def _identity(path: Path) -> dict:
    st = path.stat()
    return {"path": str(path.resolve()), "bytes": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def _open_checkpoint(folder: Path, manifest: dict, resume: bool):
    from ..io import check_checkpoint, create_checkpoint

    if check_checkpoint(folder, manifest, resume=resume, name=MANIFEST):
        state = folder / STATE
        if state.exists():
            with np.load(state, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        return None
    create_checkpoint(folder, manifest, name=MANIFEST)
    return None


def _save_state(folder: Path, **arrays):
    from ..io import named_os_error

    tmp = folder / f".{STATE}.part"
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, folder / STATE)
    except OSError as exc:
        raise named_os_error(exc, folder / STATE, "checkpoint") from exc
    finally:
        if tmp.exists():
            tmp.unlink()


# ------------------------------------------------------------------ the profiles
def profiles_of_file(path, *, center, inner_radius, grain_diameter, bin_width=1.0, fps=None,
                     px_per_mm=None, static_error=None, noise_source="ep", n_boot=200,
                     rng=None, y_max=None, noise_correction=True, shear_correction=True,
                     window_rows: int = 1 << 18, checkpoint=None, resume: bool = False,
                     progress: bool = False, max_ep=MAX_EP,
                     wall_margin=None, time_unit="s") -> ProfilesResult:
    """:func:`~granshear.measure.profiles.compute_profiles` of a frame-sorted track file,
    read in windows of about ``window_rows`` rows (whole frames).

    Parameters
    ----------
    path : path
        Track table, ``.csv`` or ``.parquet``, rows sorted by frame.
    center, inner_radius, grain_diameter, bin_width, fps, px_per_mm, static_error, \
noise_source, n_boot, rng, y_max, noise_correction, shear_correction, max_ep, \
wall_margin, time_unit
        As for :func:`~granshear.measure.profiles.compute_profiles` (px, d).
    window_rows : int
        Rows per window (memory: a window, three more frames, and the
        per-(frame, bin) sums of ``compute_profiles``).
    checkpoint : path, optional
        Folder for the accumulated sums, saved after each window (created).
    resume : bool
        Continue from ``checkpoint`` (refused if the parameters or the file differ).
    progress : bool
        Progress of the accumulation on stderr (rows).

    Returns
    -------
    ProfilesResult
        As ``compute_profiles`` returns it for the whole table.

    Raises
    ------
    InputDataError
        What ``compute_profiles`` raises; also a file not sorted by frame.
    """
    path = Path(path)
    warnings: list[str] = []
    cal, w, n_boot = _check_arguments(grain_diameter, fps, px_per_mm, bin_width, n_boot,
                                      time_unit)
    D = cal.grain_diameter_px
    seed = rng
    rng = np.random.default_rng(rng)
    window_rows = int(window_rows)
    if window_rows < 1:
        msg = f"window_rows must be >= 1, got {window_rows}"
        raise InvalidParameterError(msg)
    if path.suffix.lower() == ".csv":
        from ..io import check_csv_complete

        check_csv_complete(path, name="tracks")
    scan = _scan(path, window_rows)
    if not scan["frame_sorted"] or scan["particle_ordered"]:
        msg = (f"tracks {str(path)!r} are not sorted by frame; sort them "
               "(tracks.sort_values(['frame', 'particle'])) to stream them")
        raise InputDataError(msg)
    no_step_msg = ("tracks contain no step between consecutive frames of the same particle; "
                   "check that 'particle' links grains across frames (run the linker)")
    if scan["n_steps"] == 0:
        raise InputDataError(no_step_msg)
    n_cand = scan["n_cand"]
    grid = scan["mode"] == "grid"

    # ---- pass 2: the strided subsample, in compute_profiles' order
    stride = max(1, n_cand // _SUBSAMPLE)
    sub = {k: [] for k in ("x0", "y0", "x1", "y1", "f", "g")}
    for c in _contexts(path, scan, window_rows):
        o0, o1 = c["own"]
        pick = c["cand"] % stride == 0
        a, b = o0[pick], o1[pick]
        for k, v in (("x0", c["x"][a]), ("y0", c["y"][a]), ("x1", c["x"][b]),
                     ("y1", c["y"][b]), ("f", c["f"][a])):
            sub[k].append(v)
        pid = c["p"][a] - scan["p_min"] if grid else c["p"][a]
        sub["g"].append((pid % 2).astype(bool))
    s = {k: np.concatenate(v) for k, v in sub.items()}
    ep_bound = _ep_bound(max_ep, D, scan["ep_any"])  # as in compute_profiles
    have_ep = ep_bound is not None or scan["have_ep"]
    n_ep = [0]
    n_wall = [0]
    pl = _plan(D, w, (s["x0"], s["y0"], s["x1"], s["y1"]), s["f"], s["g"], center=center,
               inner_radius=inner_radius, y_max=y_max, noise_source=noise_source,
               static_error=static_error, have_ep=have_ep, n_frames=scan["n_frames"],
               warnings=warnings)
    del s, sub
    band = _wall_band(wall_margin, y_max, pl.R, D, warnings)

    def static_rows():  # the static sources read the rows near the outer wall only
        from .static_noise import near_outer_wall

        cols = [*_REQUIRED, *(["ep"] if "ep" in _names(path) else [])]
        parts = []
        for b in _batches(path, cols, window_rows):
            keep = near_outer_wall(b["x"].to_numpy(float), b["y"].to_numpy(float),
                                   center=(pl.cx, pl.cy), inner_radius=pl.R,
                                   grain_diameter=D, gap=float(y_max))
            parts.append(b[keep])
        t = pd.concat(parts, ignore_index=True)
        return (t["frame"].to_numpy(np.int64), t["particle"].to_numpy(np.int64),
                t["x"].to_numpy(float), t["y"].to_numpy(float),
                t["ep"].to_numpy(float) if "ep" in t else None)

    _static_step(pl, static_rows, D=D, y_max=y_max, max_ep_px=ep_bound,
                 noise_source=noise_source, warnings=warnings)

    # ---- pass 3: the sums, window by window (checkpointed)
    n_bins, nb1 = pl.n_bins, pl.n_bins + 3
    F = np.zeros((pl.n_fc * nb1, 9))
    lag = np.zeros((pl.n_fc * n_bins, 7)) if pl.use_lags else None
    n_lag = 0
    done_rows = 0
    folder = None if checkpoint is None else Path(checkpoint)
    if folder is not None:
        manifest = {"format": 1, "input": _identity(path), "window_rows": window_rows,
                    "parameters": json.loads(json.dumps({
                        "center": center, "inner_radius": inner_radius, "grain_diameter": D,
                        "bin_width": w, "fps": fps, "px_per_mm": px_per_mm,
                        "static_error": static_error, "noise_source": noise_source,
                        "n_boot": n_boot, "rng": seed if isinstance(seed, (int, type(None)))
                        else repr(seed), "y_max": y_max,
                        "noise_correction": bool(noise_correction),
                        "shear_correction": bool(shear_correction),
                        "max_ep": max_ep, "wall_margin": wall_margin}, default=float))}
        state = _open_checkpoint(folder, manifest, resume)
        if state is not None:
            F, n_lag, done_rows = state["F"], int(state["n_lag"]), int(state["done_rows"])
            n_ep[0] = int(state["n_ep"]) if "n_ep" in state else 0
            n_wall[0] = int(state["n_wall"]) if "n_wall" in state else 0
            if lag is not None:
                lag = state["lag"]
    lag_every = max(1, math.ceil(n_cand / _LAG_MAX))
    with progress_bar(scan["n_rows"], "profiles", "row", enabled=progress) as bar:
        bar.update(done_rows)
        for c in _contexts(path, scan, window_rows):
            if c["offset"] < done_rows:
                continue
            o0, o1 = c["own"]
            pairs = (np.concatenate([o0, c["other"][0]]), np.concatenate([o1, c["other"][1]]))
            sel = (c["cand"] // _CHUNK) % lag_every == 0
            n_lag += _accumulate(
                c["f"], c["p"], c["x"], c["y"], c["ep"], pairs, n_cand=o0.size,
                center=(pl.cx, pl.cy), R=pl.R, D=D, w=w, n_bins=n_bins, f_min=scan["f_min"],
                coarse=pl.coarse, n_fc=pl.n_fc, noise_from_ep=pl.acc_ep, use_lags=pl.use_lags,
                n_gap_possible=False, out=(F, lag), lag_select=sel, ep_bound=ep_bound,
                n_ep_out=n_ep, wall_band=band, n_wall_out=n_wall)[0]
            done_rows = c["offset"] + c["n_window"]
            if folder is not None:
                _save_state(folder, F=F, n_lag=np.array(n_lag), done_rows=np.array(done_rows),
                            n_ep=np.array(n_ep[0]), n_wall=np.array(n_wall[0]),
                            **({} if lag is None else {"lag": lag}))
            bar.update(c["n_window"])
    Ff, lagf, counts = _finish_sums(F, lag, pl.n_fc, n_bins, D)
    return _complete(pl, Ff, lagf, n_lag, scan["n_gap"], counts, n_rows=scan["n_rows"],
                     n_frames=scan["n_frames"], cal=cal, w=w, n_boot=n_boot, rng=rng,
                     noise_source=noise_source, noise_correction=noise_correction,
                     shear_correction=shear_correction, warnings=warnings,
                     n_ep=n_ep[0], max_ep=None if ep_bound is None else max_ep,
                     n_wall=n_wall[0], wall_margin=wall_margin)
