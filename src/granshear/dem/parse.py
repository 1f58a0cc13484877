"""Readers of the files LAMMPS writes for a segment (no LAMMPS needed).

``read_series``: the ``fix ave/time`` wall time series (``walls_<k>.dat``).
``read_dump``: a ``dump custom`` text file with a constant number of atoms per
frame, as arrays ``(frames, atoms)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputDataError
from .script import DUMP_COLUMNS, SERIES_COLUMNS

__all__ = ["read_series", "read_dump", "Frames", "concat_series"]


def read_series(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of ``SERIES_COLUMNS`` as float arrays (``step`` as int)."""
    p = Path(path)
    try:
        a = np.loadtxt(p, comments="#", ndmin=2)
    except (OSError, ValueError) as exc:
        msg = f"cannot read the wall time series {str(p)!r}: {exc}"
        raise InputDataError(msg) from None
    if a.size == 0:
        return {c: np.empty(0) for c in SERIES_COLUMNS}
    if a.shape[1] != len(SERIES_COLUMNS):
        msg = (f"{str(p)!r} has {a.shape[1]} columns, expected {len(SERIES_COLUMNS)} "
               f"({', '.join(SERIES_COLUMNS)})")
        raise InputDataError(msg)
    out = {c: a[:, i] for i, c in enumerate(SERIES_COLUMNS)}
    out["step"] = out["step"].astype(np.int64)
    return out


def concat_series(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if not parts:
        return {c: np.empty(0) for c in SERIES_COLUMNS}
    return {c: np.concatenate([p[c] for p in parts]) for c in parts[0]}


@dataclass(frozen=True)
class Frames:
    """Per-atom frames: ``steps`` (F,), ``box`` (F, 3, 2), and (F, N) arrays per column."""

    steps: np.ndarray
    box: np.ndarray
    columns: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def n_frames(self) -> int:
        return len(self.steps)


def read_dump(path: str | Path, columns: tuple[str, ...] = DUMP_COLUMNS) -> Frames:
    """Read a ``dump custom`` text file whose every frame holds the same atoms.

    Atoms are put in ``id`` order in every frame (whatever ``dump_modify sort``).
    """
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except OSError as exc:
        msg = f"cannot read the dump {str(p)!r}: {exc}"
        raise InputDataError(msg) from None
    if len(lines) < 9 or lines[0] != "ITEM: TIMESTEP":
        msg = f"{str(p)!r} is not a LAMMPS text dump (no 'ITEM: TIMESTEP' header)"
        raise InputDataError(msg)
    n = int(lines[3])
    header = lines[8].split()[2:]
    if header != list(columns):
        msg = f"{str(p)!r} has atom columns {header}, expected {list(columns)}"
        raise InputDataError(msg)
    block = 9 + n
    n_frames = len(lines) // block
    if n_frames * block != len(lines):
        msg = (f"{str(p)!r}: {len(lines)} lines are not whole frames of {n} atoms "
               "(truncated dump or a changing number of atoms)")
        raise InputDataError(msg)
    steps = np.array([int(lines[k * block + 1]) for k in range(n_frames)])
    box = np.array([[lines[k * block + 5 + j].split()[:2] for j in range(3)]
                    for k in range(n_frames)], dtype=float)
    text = "\n".join("\n".join(lines[k * block + 9:(k + 1) * block]) for k in range(n_frames))
    data = np.array(text.split(), dtype=float).reshape(n_frames, n, len(columns))
    ids = data[:, :, columns.index("id")] if "id" in columns else None
    if ids is not None:
        order = np.argsort(ids, axis=1, kind="stable")
        data = np.take_along_axis(data, order[:, :, None], axis=1)
    return Frames(steps, box, {c: data[:, :, i] for i, c in enumerate(columns)})
