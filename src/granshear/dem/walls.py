r"""The walls' glued grains of a finished run, where they are at any dumped step.

A run's walls are monolayers of glued grains (``granshear.dem.config``: type 2
the moving wall, type 3 the wall at rest; ``granshear.dem.gravity``: the same,
and a floor, type 4).  The per-atom dump holds only the flowing grains, so the
walls' grains are taken from the run's own data file (``lammps/cell.data``) and
moved with the motion the run's own LAMMPS inputs gave them (``lammps/in.seg_<k>``,
one per segment in ``state.json``, in order; a segment starts at the step its
predecessors ended on, as the restart files carry the step on):

* ``fix ID GROUP move rotate Px Py Pz Rx Ry Rz PERIOD`` (the annular inner
  cylinder): a rotation about the axis, angle ``2 pi (steps dt) / PERIOD``;
* ``fix ID GROUP move linear VX VY VZ`` (the planar moving wall): ``v (steps dt)``;
* ``fix ID GROUP rigid single force * FX FY FZ ...`` (the planar top wall under a
  load, a spring-driven gravity wall): a rigid body free along the axes marked
  ``on``, whose position is read from the run's wall time series
  (``walls_<k>.dat``: the wall grains' mean ``y`` for a two-wall cell, the
  moving wall's ``xcm`` for a gravity cell), each sample the mean over the
  ``Nrepeat`` steps ending at it (``fix ave/time 1 N N``) and so placed at the
  window's centre, linearly interpolated (and extrapolated over the half window
  at either end); at the steps of a gravity run's instantaneous record
  (``wall_frames_<k>.txt``, its production's dump steps: the wall's ``xcm`` and
  ``vcm`` printed to 17 digits) from that record instead, exact: a spring-driven wall
  outruns its window means by up to 2.3e-4 d (docs/validation.md Sec. 10 (g));
* a displacement LAMMPS was given through a variable (``${...}``, the top wall's
  approach) is allowed only across the flow of a planar two-wall cell, where the
  series gives the wall's position anyway.

A fix re-specified with the same ID and the same arguments after a restart
continues its motion (LAMMPS keeps its origin in the restart file); summing the
segments' motions gives the same displacement, which is what is done, and a fix
ID whose arguments change between segments is refused (the two readings differ).
:func:`WallGrains.at` gives the positions and velocities at a step.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputDataError

__all__ = ["WALL_TYPES", "WallGrains", "read_wall_grains"]

#: atom types of the side walls (moving, at rest) in both cell families
WALL_TYPES = (2, 3)
_VAR = re.compile(r"\$\{|\$\(|v_")


@dataclass
class _Piece:
    """One move of a group over steps [start, end)."""

    fix: str
    kind: str                 # "linear" or "rotate"
    params: tuple             # linear: (vx, vy, vz) (NaN where a variable); rotate: 7 numbers
    start: int
    end: int
    dt: float


def _scripted_shift(pieces, step) -> np.ndarray:
    """Translation (d, (3,)) by the scripts' ``linear`` moves up to ``step`` (a
    component given by a variable, NaN, moves by the series instead: 0 here)."""
    s = np.zeros(3)
    for p in pieces:
        if p.kind == "linear":
            s += np.nan_to_num(np.asarray(p.params, float)) * _overlap(p, step) * p.dt
    return s


@dataclass
class WallGrains:
    """The side walls' grains of one run and how they move.

    Attributes
    ----------
    ids, types : (n,) int arrays
        Atom ids and types (2: the moving wall, 3: the wall at rest).
    radius : (n,) float
        Radii, d.
    xyz0 : (n, 3) float
        Positions in the data file (step 0), d.
    geometry : {"planar", "annular"}
    moves : dict
        Atom type -> list of script moves (``_Piece``).
    rigid : dict
        Atom type -> ``(axis, steps, values, first)``: a rigid body's mean position
        along ``axis`` (0 = x, 1 = y) from the series, at the window centres, used from
        step ``first`` on (before it the scripts' moves hold the wall: a gravity cell's
        settling; ``-inf`` for a two-wall cell's loaded walls, followed throughout).
    lx : float
        Planar period along the flow (positions are wrapped into it), d.
    source : dict
        What was read (files, fixes), for the sidecar.
    instant : dict
        Atom type -> ``(steps, position, speed)``: a rigid wall's instantaneous
        position along its axis (d) and speed at the recorded steps (ascending), used
        there instead of the series.
    """

    ids: np.ndarray
    types: np.ndarray
    radius: np.ndarray
    xyz0: np.ndarray
    geometry: str
    moves: dict
    rigid: dict
    lx: float
    source: dict = field(default_factory=dict)
    instant: dict = field(default_factory=dict)

    def _recorded(self, wall_type: int, step: float):
        """Index of ``step`` in the wall's instantaneous record, or None."""
        rec = self.instant.get(wall_type)
        if rec is None:
            return None
        i = int(np.searchsorted(rec[0], step))
        return i if i < rec[0].size and rec[0][i] == step else None

    def angle(self, wall_type: int, step: float) -> float:
        """Rotation about ``+z`` of a wall at ``step`` since the data file (rad)."""
        a = 0.0
        for p in self.moves.get(wall_type, []):
            if p.kind == "rotate":
                n = _overlap(p, step)
                a += 2 * math.pi * n * p.dt / p.params[6]
        return a

    def shift(self, wall_type: int, step: float) -> np.ndarray:
        """Translation of a wall at ``step`` since the data file (d, (3,))."""
        s = _scripted_shift(self.moves.get(wall_type, []), step)
        if wall_type in self.rigid:
            axis, steps, values, first = self.rigid[wall_type]
            if step > first:
                m = self.xyz0[self.types == wall_type, axis].mean()
                i = self._recorded(wall_type, step)
                x = _interp(step, steps, values) if i is None else self.instant[wall_type][1][i]
                s[axis] = x - m
        return s

    def velocity(self, wall_type: int, step: float, xyz: np.ndarray) -> np.ndarray:
        """Velocities (d per time unit, (n, 3)) of a wall's grains at ``xyz``."""
        v = np.zeros_like(xyz)
        ps = self.moves.get(wall_type, [])
        # the motion of the step that ended at ``step`` (at a move's first step, its own)
        now = [p for p in ps if p.start < step <= p.end] or [p for p in ps if p.start == step]
        for p in now:
            if p.kind == "linear":
                v += np.nan_to_num(np.asarray(p.params, float))
            else:
                w = 2 * math.pi / p.params[6]
                v[:, 0] += -w * xyz[:, 1]
                v[:, 1] += w * xyz[:, 0]
        if wall_type in self.rigid and step > self.rigid[wall_type][3]:
            axis, steps, values, _ = self.rigid[wall_type]
            dt = self.source["timestep"]
            i = self._recorded(wall_type, step)
            if i is not None:
                v[:, axis] = self.instant[wall_type][2][i]
            else:
                v[:, axis] = float(np.interp(step, steps[1:],
                                             np.diff(values) / np.diff(steps) / dt)
                                   ) if len(steps) > 1 else 0.0
        return v

    def at(self, step: int) -> dict[str, np.ndarray]:
        """Positions and velocities of every wall grain at ``step`` (dump columns)."""
        xyz = self.xyz0.copy()
        vel = np.zeros_like(xyz)
        for t in np.unique(self.types):
            sel = self.types == t
            p = xyz[sel]
            a = self.angle(t, step)
            if a:
                c, s = math.cos(a), math.sin(a)
                p = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1],
                                     p[:, 2]])
            p = p + self.shift(t, step)
            xyz[sel] = p
            vel[sel] = self.velocity(t, step, p)
        if self.geometry == "planar":
            xyz[:, 0] = np.mod(xyz[:, 0], self.lx)
        return {"id": self.ids.astype(float), "type": self.types.astype(float),
                "radius": self.radius, "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2]}

    def summary(self, step: int, *, center_radius: float | None = None) -> dict:
        """Per wall: grains, mean position across the gap (planar ``y``, annular ``r``, d)
        and along-flow speed at ``step`` (d per time unit)."""
        c = self.at(step)
        out = {}
        for t in np.unique(self.types):
            sel = self.types == t
            if self.geometry == "annular":
                r = np.hypot(c["x"][sel], c["y"][sel])
                vt = (c["x"][sel] * c["vy"][sel] - c["y"][sel] * c["vx"][sel]) / r
                pos, speed = float(r.mean()), float(vt.mean())
            else:
                pos, speed = float(c["y"][sel].mean()), float(c["vx"][sel].mean())
            out[str(int(t))] = {"grains": int(sel.sum()), "position_d": pos,
                                "speed": speed}
        return out


def _interp(step: float, steps: np.ndarray, values: np.ndarray) -> float:
    """Linear interpolation, and extrapolation from the two end samples up to one sample
    interval beyond them (a frame between the last window's centre and the run's end)."""
    if steps.size < 2 or steps[0] <= step <= steps[-1]:
        return float(np.interp(step, steps, values))
    i = (0, 1) if step < steps[0] else (-2, -1)
    gap = steps[i[1]] - steps[i[0]]
    t = float(np.clip(step, steps[0] - gap, steps[-1] + gap))
    return float(values[i[0]] + (values[i[1]] - values[i[0]]) * (t - steps[i[0]]) / gap)


def _overlap(p: _Piece, step: float) -> float:
    return max(0.0, min(step, p.end) - p.start)


def _read_data_walls(path: Path):
    """Wall atoms (types 2, 3) of a ``read_data`` file: ids, types, radii, positions."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        msg = (f"cannot read the run's data file {str(path)!r} ({exc.strerror}); the walls' "
               "grains come from it: render with --walls none, or rerun the run")
        raise InputDataError(msg) from None
    try:
        start = next(i for i, ln in enumerate(lines) if ln.strip().startswith("Atoms"))
    except StopIteration:
        msg = f"{str(path)!r} has no Atoms section; it is not a LAMMPS data file of a run"
        raise InputDataError(msg) from None
    rows = []
    for ln in lines[start + 1:]:
        f = ln.split()
        if not f:
            if rows:
                break
            continue
        if not f[0].lstrip("-").isdigit():
            break
        rows.append(f[:7])
    try:
        a = np.array(rows, float)
    except ValueError:
        msg = f"{str(path)!r}: unreadable atom lines (expected id type diameter density x y z)"
        raise InputDataError(msg) from None
    if a.ndim != 2 or a.shape[1] != 7:
        msg = f"{str(path)!r}: no atom lines of the form 'id type diameter density x y z'"
        raise InputDataError(msg)
    sel = np.isin(a[:, 1].astype(int), WALL_TYPES)
    a = a[sel]
    return a[:, 0].astype(np.int64), a[:, 1].astype(np.int64), 0.5 * a[:, 2], a[:, 4:7]


def _parse_script(path: Path, start: int, steps: int, dt_prev: float | None):
    """Moves (by group), rigid groups and group types of one segment's input."""
    try:
        text = path.read_text()
    except OSError as exc:
        msg = (f"cannot read the segment input {str(path)!r} ({exc.strerror}): the walls' "
               "motion is read from it; render with --walls none")
        raise InputDataError(msg) from None
    groups: dict[str, int] = {}
    active: dict[str, tuple] = {}
    pieces: list[tuple[str, _Piece]] = []
    rigid: dict[str, tuple[bool, bool, bool]] = {}
    now, dt = start, dt_prev
    for raw in text.splitlines():
        f = raw.split("#", 1)[0].split()
        if not f:
            continue
        if f[0] == "timestep":
            dt = float(f[1])
        elif f[0] == "group" and len(f) >= 4 and f[2] == "type":
            groups[f[1]] = int(f[3])
        elif f[0] == "fix" and len(f) >= 4 and f[3] == "move":
            fid, grp, kind = f[1], f[2], f[4]
            if kind not in ("linear", "rotate"):
                msg = (f"{str(path)!r}: 'fix {fid} {grp} move {kind}' is not a motion the "
                       "renderer can follow (linear and rotate are); use --walls none")
                raise InputDataError(msg)
            n = 3 if kind == "linear" else 7
            vals = tuple(math.nan if _VAR.search(v) else float(v) for v in f[5:5 + n])
            if kind == "rotate" and any(map(math.isnan, vals)):
                msg = f"{str(path)!r}: a rotation given by a variable ({raw.strip()!r})"
                raise InputDataError(msg)
            if dt is None:
                msg = f"{str(path)!r}: a move before any 'timestep' line"
                raise InputDataError(msg)
            _close(active, fid, now, pieces)
            active[fid] = (grp, kind, vals, now, dt)
        elif f[0] == "fix" and len(f) >= 4 and f[3] == "rigid":
            try:
                i = f.index("force")
                rigid[f[2]] = tuple(v == "on" for v in f[i + 2:i + 5])
            except (ValueError, IndexError):
                rigid[f[2]] = (True, True, True)
        elif f[0] == "unfix":
            _close(active, f[1], now, pieces)
        elif f[0] == "run":
            now += int(f[1])
    for fid in list(active):
        _close(active, fid, now, pieces)
    if now - start != int(steps):
        msg = (f"{str(path)!r} runs {now - start} steps where state.json records {steps}; "
               "the walls' motion cannot be followed (render with --walls none)")
        raise InputDataError(msg)
    return groups, pieces, rigid, dt


def _close(active, fid, now, pieces):
    if fid in active:
        grp, kind, vals, t0, dt = active.pop(fid)
        if now > t0:
            pieces.append((grp, _Piece(fid, kind, vals, t0, now, dt)))


def read_wall_grains(work: Path, segments: list[dict], *, geometry: str, kind: str,
                     lx: float, series: dict | None,
                     frames: dict | None = None) -> WallGrains:
    """The side walls' grains of the run in ``work`` (its ``lammps`` folder).

    Parameters
    ----------
    work : str or os.PathLike
        The run's LAMMPS folder (``cell.data``, ``in.seg_<k>``).
    segments : list of dict
        ``state.json``'s segments, in order (``index``, ``steps``).
    geometry : {"planar", "annular"}
    kind : {"two_wall", "gravity"}
    lx : float
        Planar period along the flow (d).
    series : dict or None
        The production segment's wall series (columns by name), for rigid walls.
    frames : dict or None
        A gravity run's instantaneous record of its moving wall (``step``, ``x_wall``,
        ``v_wall``; :func:`granshear.dem.gravity_run.read_wall_frames`): the rigid
        wall's position and speed at those steps (runs without one: the series).

    Raises
    ------
    InputDataError
        A file is missing or a motion cannot be followed.
    """
    ids, types, radius, xyz0 = _read_data_walls(work / "cell.data")
    if not ids.size:
        msg = f"{str(work / 'cell.data')!r} has no wall grains (types 2, 3)"
        raise InputDataError(msg)
    moves: dict[int, list[_Piece]] = {}
    rigid_axes: dict[int, tuple] = {}
    rigid_from: dict[int, int] = {}  # first step of each wall's rigid span up to the end
    step, dt = 0, None
    seen: dict[str, tuple] = {}
    for seg in segments:
        groups, pieces, rigid, dt = _parse_script(work / f"in.seg_{seg['index']}", step,
                                                  seg["steps"], dt)
        for grp, p in pieces:
            t = groups.get(grp)
            if t not in WALL_TYPES:
                continue
            key = (p.kind, tuple(None if math.isnan(v) else v for v in p.params))
            if p.fix in seen and seen[p.fix] != key:
                msg = (f"fix {p.fix} moves group {grp} differently in segment "
                       f"{seg['index']} than before; LAMMPS' restart continuation and the "
                       "segments' sum disagree there (render with --walls none)")
                raise InputDataError(msg)
            seen[p.fix] = key
            if p.kind == "linear" and math.isnan(p.params[0]) or (
                    p.kind == "linear" and math.isnan(p.params[1]) and not (
                        geometry == "planar" and kind == "two_wall")):
                msg = (f"in.seg_{seg['index']}: fix {p.fix} moves group {grp} along the flow "
                       "by a variable; the walls' position cannot be followed (--walls none)")
                raise InputDataError(msg)
            if p.kind == "rotate" and (any(p.params[:5]) or p.params[5] <= 0):
                msg = (f"in.seg_{seg['index']}: fix {p.fix} rotates group {grp} about an axis "
                       "other than +z through the origin; not followed (--walls none)")
                raise InputDataError(msg)
            moves.setdefault(t, []).append(p)
        rigid_types = {groups.get(g) for g in rigid}
        for t in WALL_TYPES:
            if t not in rigid_types:
                rigid_from.pop(t, None)
            else:
                rigid_from.setdefault(t, step)
        for grp, free in rigid.items():
            t = groups.get(grp)
            if t in WALL_TYPES and seg is segments[-1]:
                rigid_axes[t] = free
        step += int(seg["steps"])
    rigid_out: dict[int, tuple] = {}
    if geometry == "planar" and kind == "two_wall":
        # the walls' y: the series' mean y of each wall's grains (loads, approaches)
        for t, col in ((2, "y_bottom"), (3, "y_top")):
            rigid_out[t] = (1, *_window_centres(series, col), -math.inf)
    for t, free in rigid_axes.items():
        if free[2] or (free[1] and not (geometry == "planar" and kind == "two_wall")):
            msg = (f"the wall of type {t} is a rigid body free along z or y; its position is "
                   "not recorded (render with --walls none)")
            raise InputDataError(msg)
        if free[0]:
            if kind != "gravity" or series is None or "x_wall" not in series:
                msg = (f"the wall of type {t} is a rigid body free along the flow and the "
                       "series records no position for it (render with --walls none)")
                raise InputDataError(msg)
            # a rigid body from its first segment on; before it, held by the scripts'
            # moves (settling), at the exact position the series' windows would only
            # approach: that position anchors the series at the span's first step
            first = rigid_from[t]
            steps, values = _window_centres(series, "x_wall")
            keep = steps > first
            x0 = float(xyz0[types == t, 0].mean()) + float(
                _scripted_shift(moves.get(t, []), first)[0])
            rigid_out[t] = (0, np.r_[float(first), steps[keep]], np.r_[x0, values[keep]],
                            float(first))
    instant: dict[int, tuple] = {}
    if frames is not None and 2 in rigid_out and rigid_out[2][0] == 0 and len(frames["step"]):
        order = np.argsort(frames["step"], kind="stable")
        st = np.asarray(frames["step"], float)[order]
        keep = st > rigid_out[2][3]
        instant[2] = (st[keep], np.asarray(frames["x_wall"], float)[order][keep],
                      np.asarray(frames["v_wall"], float)[order][keep])
    src = {"data_file": "cell.data",
           "inputs": [f"in.seg_{s['index']}" for s in segments], "timestep": dt,
           "moves": {str(t): [{"fix": p.fix, "kind": p.kind,
                               "params": [None if math.isnan(v) else v for v in p.params],
                               "steps": [p.start, p.end]} for p in ps]
                     for t, ps in moves.items()},
           "rigid_from_series": {str(t): ["x", "y", "z"][v[0]] for t, v in rigid_out.items()},
           "rigid_instantaneous_steps": {str(t): int(v[0].size) for t, v in instant.items()}}
    return WallGrains(ids, types, radius, xyz0, geometry, moves, rigid_out, float(lx), src,
                      instant)


def _window_centres(series: dict | None, col: str):
    """A series column at the centres of its averaging windows (``fix ave/time 1 N N``)."""
    if series is None or col not in series or len(series[col]) == 0:
        msg = f"the wall series has no {col!r} samples; render with --walls none"
        raise InputDataError(msg)
    steps = np.asarray(series["step"], float)
    n = float(np.median(np.diff(steps))) if steps.size > 1 else 1.0
    return steps - 0.5 * (n - 1), np.asarray(series[col], float)
