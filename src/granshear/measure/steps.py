"""A track table as steps: validation, row order and pairing of consecutive frames.

The profile code needs, for every particle, its positions in consecutive
frames.  :func:`validate_tracks` checks a trackpy-schema table once (columns,
NaN, integer frame/particle); :func:`order_rows` decides how to walk it without
copying when possible: particle-sorted tables are read as they are (steps are
neighbouring rows), frame-sorted ones (trackpy's natural order) are paired
frame by frame by :func:`frame_sorted_pairs` (so that later gathers stay nearly
sequential), anything else is permuted to (particle, frame) order.  Duplicate
(frame, particle) rows are an :class:`~granshear.errors.InputDataError`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..errors import InputDataError

__all__ = ["validate_tracks", "check_coordinate_range", "MAX_COORDINATE_PX", "order_rows",
           "frame_sorted_pairs", "check_duplicates", "stable_argsort_int"]


def _column(tracks: pd.DataFrame, name: str) -> np.ndarray:
    return tracks[name].to_numpy()


#: largest ``abs(x)`` or ``abs(y)`` of a track position, px: a thousand times any camera's
#: width.  Beyond
#: it the sub-pixel steps are lost to rounding and the products of the geometry (moments of
#: the positions, the mean motion's radial part) overflow: x = 1e300 printed "inf% of it is
#: radial".
MAX_COORDINATE_PX = 1e7


def check_coordinate_range(name: str, absmax: float, where: str = "tracks column") -> None:
    """Refuse positions (or a given centre) beyond :data:`MAX_COORDINATE_PX` in magnitude."""
    if not absmax <= MAX_COORDINATE_PX:
        msg = (f"{where} {name!r} reaches {absmax:.3g} px, beyond any image "
               f"(|value| <= {MAX_COORDINATE_PX:.0e} px accepted): the positions must be in "
               "pixels of the movie; check the units or the column")
        raise InputDataError(msg)


def validate_tracks(tracks) -> dict[str, np.ndarray]:
    """Check the track table once; return its columns as numpy arrays."""
    if not isinstance(tracks, pd.DataFrame):
        msg = f"tracks must be a pandas DataFrame (trackpy schema), got {type(tracks).__name__}"
        raise InputDataError(msg)
    required = ("frame", "particle", "x", "y")
    missing = [c for c in required if c not in tracks.columns]
    if missing:
        msg = (f"tracks lack column(s) {missing}; found {list(tracks.columns)}. The track table "
               "must use trackpy's schema (frame, particle, x, y in px); rename the columns")
        raise InputDataError(msg)
    if len(tracks) < 2:
        msg = f"tracks have {len(tracks)} row(s); at least two frames of one particle are needed"
        raise InputDataError(msg)
    out = {}
    for name in required:
        col = _column(tracks, name)
        try:
            col = np.asarray(col, dtype=float) if name in ("x", "y") else col
        except (TypeError, ValueError):
            msg = f"tracks column {name!r} is not numeric"
            raise InputDataError(msg) from None
        if not np.issubdtype(col.dtype, np.number):
            msg = f"tracks column {name!r} is not numeric (dtype {col.dtype})"
            raise InputDataError(msg)
        floating = np.issubdtype(col.dtype, np.floating)
        # a sum is finite only if every value is (barring overflow, then the full check)
        bad = ~np.isfinite(col) if floating and not np.isfinite(col.sum()) else None
        if bad is not None and bad.any():
            msg = (f"tracks column {name!r} has {int(bad.sum())} NaN/inf value(s) (first at row "
                   f"{int(np.flatnonzero(bad)[0])}); drop those rows (tracks.dropna()) first")
            raise InputDataError(msg)
        if name in ("x", "y") and col.size:
            check_coordinate_range(name, float(np.max(np.abs(col))))
        out[name] = col
    for name in ("frame", "particle"):
        col = out[name]
        if np.issubdtype(col.dtype, np.floating):
            if np.any(col != np.round(col)):
                msg = f"tracks column {name!r} must hold integers; found non-integer values"
                raise InputDataError(msg)
        out[name] = col.astype(np.int64, copy=False)
    if "ep" in tracks.columns:
        ep = np.asarray(_column(tracks, "ep"), dtype=float)
        out["ep"] = ep
    return out


def stable_argsort_int(a: np.ndarray) -> np.ndarray:
    """Stable argsort of non-negative integers by LSD radix passes on 16-bit digits."""
    amax = int(a.max()) if a.size else 0
    if a.min() < 0 or amax >= 2**48:
        return np.argsort(a, kind="stable")
    order = None
    shift = 0
    while True:
        digit = ((a if order is None else a[order]) >> shift) & 0xFFFF
        o = np.argsort(digit.astype(np.uint16), kind="stable")
        order = o if order is None else order[o]
        shift += 16
        if (amax >> shift) == 0:
            return order


def order_rows(frame: np.ndarray, particle: np.ndarray, chunk: int = 1 << 18):
    """How to walk the rows: ("sorted", None, no_gaps), ("frame", None, False) or
    ("permute", permutation to (particle, frame) order, False)."""
    ordered, unit, frame_sorted = True, True, True
    n = frame.size
    for s in range(0, n - 1, chunk):  # chunked: no full-size temporaries
        e = min(n - 1, s + chunk)
        dp = particle[s + 1:e + 1] - particle[s:e]
        df = frame[s + 1:e + 1] - frame[s:e]
        same = dp == 0
        if ordered and not np.all((dp > 0) | (same & (df > 0))):
            ordered = False
        if ordered and unit and not np.all(df[same] == 1):
            unit = False
        if frame_sorted and not np.all(df >= 0):
            frame_sorted = False
        if not ordered and not frame_sorted:
            break
    if ordered:
        return "sorted", None, unit
    if frame_sorted:  # trackpy's natural order: steps found frame by frame, no permutation
        return "frame", None, False
    return "permute", np.lexsort((frame, particle)), False


def _grid_extent(frame, particle, *, compact: bool):
    """Zero-based particle ids, their count, the first frame, the number of frames of
    frame-sorted rows, and whether the (frame, id) grid is dense enough to build
    (at most ``4 n + 1024`` entries).  Sparse ids are renumbered when ``compact``,
    else the grid is declared not dense."""
    n = frame.size
    limit = 4 * n + 1024
    pid = particle - particle.min()
    n_ids = int(pid.max()) + 1
    if n_ids > limit:
        if not compact:
            return pid, n_ids, int(frame[0]), int(frame[-1]) - int(frame[0]) + 1, False
        pid = np.unique(particle, return_inverse=True)[1].astype(np.int64)
        n_ids = int(pid.max()) + 1
    f_min = int(frame[0])
    n_frames = int(frame[-1]) - f_min + 1
    return pid, n_ids, f_min, n_frames, n_frames * n_ids <= limit


def frame_sorted_grid(frame, particle, x, y, ep=None):
    """Frame-sorted rows laid out on a dense (frame, particle) grid, or ``None``.

    When the tracks fill a good part of the grid (``n_frames * n_ids <= 4 n``), the
    rows are scattered to grid order (frame-major: row ``(f - f_min) * n_ids + id``),
    so that a particle's step is the pair of entries ``n_ids`` apart and the main
    pass reads contiguous slices, as for particle-sorted input, instead of gathering
    through index pairs.  Empty grid entries get a unique negative particle number
    (they never pair) and zero positions.  The scatter is cheap: one frame's row of
    the grid stays in cache while it is written.

    Returns ``(frame_g, particle_g, x_g, y_g, ep_g, step, n_gap)`` with ``step`` the
    row offset of a step (``n_ids``) and ``n_gap`` the steps across gaps in the frame
    numbers; raises on duplicate (frame, particle) rows.
    """
    n = frame.size
    pid, n_ids, f_min, n_frames, dense = _grid_extent(frame, particle, compact=False)
    if not dense or n_frames < 2:
        return None
    size = n_frames * n_ids
    itype = np.int32 if size < 2**31 - 1 else np.int64  # half the memory traffic
    key = (frame - f_min) * n_ids + pid
    particle_g = np.arange(-1, -size - 1, -1, dtype=itype)
    particle_g[key] = pid
    present = particle_g >= 0
    if np.count_nonzero(present) != n:
        _frame_duplicates(frame, particle, pid, n_ids)

    def scatter(v):
        out = np.zeros(size)
        out[key] = v
        return out

    x_g, y_g = scatter(x), scatter(y)
    ep_g = None if ep is None else scatter(ep)
    frame_g = np.empty((n_frames, n_ids), dtype=itype if f_min + n_frames < 2**31 else np.int64)
    frame_g[:] = np.arange(f_min, f_min + n_frames)[:, None]  # (np.repeat is 10x slower)
    frame_g = frame_g.reshape(-1)
    n_steps = int(np.count_nonzero(present[:-n_ids] & present[n_ids:]))
    n_consecutive = n - int(np.count_nonzero(np.bincount(pid, minlength=n_ids)))
    return frame_g, particle_g, x_g, y_g, ep_g, n_ids, n_consecutive - n_steps


def frame_sorted_pairs(frame, particle):
    """Steps ``(i0, i1)`` (row indices) of frame-sorted rows, and the count across gaps.

    Used where ``frame_sorted_grid`` declines (tracks too sparse for a grid).

    Walks the frames keeping each particle's last row and frame, so that the
    gathers of the main pass stay nearly sequential (a permutation to
    particle order would make them random: ~3x slower).
    """
    n = frame.size
    pid, n_ids, f_min, n_frames, dense = _grid_extent(frame, particle, compact=True)
    if dense:  # dense tracks once the ids are compacted: a (frame, particle) grid of rows
        itype = np.int32 if n < 2**31 - 1 else np.int64
        grid = np.full((n_frames, n_ids), -1, dtype=itype)
        grid[frame - f_min, pid] = np.arange(n, dtype=itype)
        if np.count_nonzero(grid >= 0) != n:
            _frame_duplicates(frame, particle, pid, n_ids)
        a, b = grid[:-1], grid[1:]
        ok = (a >= 0) & (b >= 0)
        i0, i1 = a[ok].astype(np.int64), b[ok].astype(np.int64)
        n_consecutive = n - int(np.count_nonzero(np.bincount(pid, minlength=n_ids)))
        return i0, i1, n_consecutive - i0.size
    last_row = np.full(n_ids, -1, dtype=np.int64)
    last_frame = np.zeros(n_ids, dtype=np.int64)
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(frame)) + 1, [n]])
    out0, out1 = [], []
    n_gap = 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        ids = pid[a:b]
        f = frame[a]
        lr = last_row[ids]
        lf = last_frame[ids]
        seen = lr >= 0
        ok = seen & (lf == f - 1)
        if ok.any():
            out0.append(lr[ok])
            out1.append(np.arange(a, b)[ok])
        n_gap += int(np.count_nonzero(seen & (lf < f - 1)))
        last_row[ids] = np.arange(a, b)
        last_frame[ids] = f
        if np.any(last_row[ids] != np.arange(a, b)):
            times = np.bincount(ids)
            dup = int(np.flatnonzero(times > 1)[0])
            p_dup = int(particle[a:b][ids == dup][0])
            _raise_duplicates(int((times > 1).sum()), p_dup, int(f))
    if not out0:
        return np.empty(0, np.int64), np.empty(0, np.int64), n_gap
    return np.concatenate(out0), np.concatenate(out1), n_gap


def _frame_duplicates(frame, particle, pid, n_ids):
    """Find and report a duplicate (frame, particle) pair of frame-sorted rows."""
    key = (frame - frame[0]) * n_ids + pid
    srt = np.sort(key)
    dup = srt[1:][srt[1:] == srt[:-1]]
    i = int(np.flatnonzero(key == dup[0])[0])
    _raise_duplicates(int(np.unique(dup).size), int(particle[i]), int(frame[i]))


def _raise_duplicates(count, p, f):
    msg = (f"tracks have {count} duplicate (frame, particle) row(s), e.g. particle "
           f"{p} in frame {f}; each particle may appear once per "
           "frame: remove duplicates (tracks.drop_duplicates(['frame', 'particle'])) or "
           "re-link the tracks")
    raise InputDataError(msg)


def check_duplicates(frame, particle):
    dup = (np.diff(particle) == 0) & (np.diff(frame) == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        _raise_duplicates(int(dup.sum()), int(particle[i]), int(frame[i]))
