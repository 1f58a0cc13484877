"""Finding and running the LAMMPS executable (``lmp``), serially or under MPI.

The ``lammps`` wheel (``pip install 'granshear[dem]'``) ships an ``lmp`` wrapper
that sets the loader path to its MPICH library; we always run that executable in
a subprocess (never the in-process Python module), so a crash in LAMMPS cannot
take the caller down and MPI runs are the same command with ``mpirun -np N``
in front.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import ConvergenceError, GranshearError, InvalidParameterError

__all__ = ["Engine", "find_engine", "LammpsNotFoundError", "LammpsRunError", "processor_grid"]

log = logging.getLogger(__name__)


class LammpsNotFoundError(GranshearError, FileNotFoundError):
    """No usable ``lmp`` executable (install the ``dem`` extra)."""


class LammpsRunError(ConvergenceError):
    """LAMMPS exited with an error (the message carries its ERROR line)."""


REQUIRED_PACKAGES = ("GRANULAR", "RIGID")


@dataclass(frozen=True)
class Engine:
    """A LAMMPS executable, its version and how to launch it.

    ``mpirun`` is the MPI launcher (``None`` for serial runs) and ``nprocs`` the
    number of ranks.
    """

    executable: str
    version: str
    packages: tuple[str, ...]
    mpirun: str | None = None
    nprocs: int = 1

    def command(self, script: str, log_file: str) -> list[str]:
        cmd = [self.executable, "-in", script, "-log", log_file, "-nocite"]
        if self.nprocs > 1:
            return [self.mpirun or "mpirun", "-np", str(self.nprocs), *cmd]
        return cmd

    def as_dict(self) -> dict:
        return {"executable": self.executable, "version": self.version,
                "packages": list(self.packages), "mpirun": self.mpirun, "nprocs": self.nprocs}

    def run(self, script: str, *, cwd: Path, log_file: str, total_steps: int,
            progress: Callable[[int, int, str], None] | None = None,
            timeout: float | None = None) -> float:
        """Run ``script`` in ``cwd``; return the wall-clock time (s).

        ``progress(step_done, total_steps, line)`` is called for every thermo line.
        Raises :class:`LammpsRunError` with LAMMPS' ERROR line on failure.
        """
        t0 = time.perf_counter()
        screen = Path(cwd) / (Path(log_file).name + ".screen")
        first_step = None
        with open(screen, "w") as out:
            proc = subprocess.Popen(self.command(script, log_file), cwd=cwd,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True, bufsize=1)
            assert proc.stdout is not None
            in_thermo = False
            try:
                for line in proc.stdout:
                    out.write(line)
                    fields = line.split()
                    if fields[:1] == ["Step"]:
                        in_thermo = True
                        continue
                    if in_thermo and fields and fields[0].isdigit():
                        step = int(fields[0])
                        first_step = step if first_step is None else first_step
                        if progress is not None:
                            progress(step - first_step, total_steps, line.rstrip())
                    elif fields[:1] == ["Loop"]:
                        in_thermo = False
                    if timeout is not None and time.perf_counter() - t0 > timeout:
                        proc.kill()
                        msg = f"LAMMPS run {script} exceeded the timeout of {timeout:g} s"
                        raise LammpsRunError(msg)
                rc = proc.wait()
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
        if rc != 0:
            text = screen.read_text(errors="replace")
            errors = [ln for ln in text.splitlines() if "ERROR" in ln]
            msg = (f"LAMMPS failed on {script} (exit code {rc}): "
                   f"{errors[-1] if errors else text[-500:]}; see {screen}")
            raise LammpsRunError(msg)
        return time.perf_counter() - t0


def _default_executable() -> str | None:
    here = Path(sys.executable).parent / "lmp"
    if here.exists():
        return str(here)
    return shutil.which("lmp")


def find_engine(executable: str | None = None, *, nprocs: int = 1,
                mpirun: str | None = None) -> Engine:
    """Locate ``lmp``, read its version and packages, check GRANULAR and RIGID.

    Raises
    ------
    LammpsNotFoundError
        If there is no executable or it lacks a required package.
    """
    exe = executable or os.environ.get("GRANSHEAR_LMP") or _default_executable()
    if exe is None:
        msg = ("no LAMMPS executable 'lmp' found; install it with "
               "pip install 'granshear[dem]' (the lammps[mpi] wheel) or pass --lmp PATH")
        raise LammpsNotFoundError(msg)
    if int(nprocs) < 1:
        msg = f"nprocs must be >= 1, got {nprocs!r}"
        raise InvalidParameterError(msg)
    try:
        res = subprocess.run([exe, "-h"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        msg = f"LAMMPS executable {exe!r} does not run: {exc}"
        raise LammpsNotFoundError(msg) from None
    text = res.stdout
    m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)", text)
    version = m.group(1).strip() if m else "unknown"
    pk = re.search(r"Installed packages:\s*\n\s*\n(.*?)\n\s*\n", text, re.S)
    packages = tuple(pk.group(1).split()) if pk else ()
    missing = [p for p in REQUIRED_PACKAGES if p not in packages]
    if missing:
        msg = f"LAMMPS at {exe!r} lacks the package(s) {missing}; it has {list(packages)}"
        raise LammpsNotFoundError(msg)
    if int(nprocs) > 1:
        launcher = mpirun or str(Path(exe).parent / "mpirun")
        if not Path(launcher).exists():
            launcher = shutil.which("mpirun") or launcher
        mpirun = launcher
    return Engine(exe, version, packages, mpirun, int(nprocs))


def processor_grid(nprocs: int, lx: float, ly: float, lz: float) -> tuple[int, int, int]:
    """A ``processors`` grid ``(px, py, pz)`` with no empty rank.

    Splits along the flow and the vorticity are preferred: the wall-normal ``y`` is
    split only when no grid without it exists (and never into slabs thinner than
    4 d), because the gap changes (shrink-wrapped box, moving wall) and the density
    is not uniform across it; measured here with 2 ranks on 2240 atoms: 6.7 s for an
    x split, 10.8 s for a y split.  Among the allowed grids the sub-domain surface
    (communication) is minimised.
    """
    nprocs = int(nprocs)
    best, best_cost = (nprocs, 1, 1), float("inf")
    for px in range(1, nprocs + 1):
        if nprocs % px:
            continue
        for py in range(1, nprocs // px + 1):
            if (nprocs // px) % py:
                continue
            pz = nprocs // px // py
            if lx / px < 2.5 or lz / pz < 2.5 or ly / py < 4:
                continue
            a, b, c = lx / px, ly / py, lz / pz
            cost = a * b + b * c + a * c + (1e12 if py > 1 else 0.0)
            if cost < best_cost:
                best, best_cost = (px, py, pz), cost
    if best_cost == float("inf"):
        msg = (f"cannot split a {lx:g} x {ly:g} x {lz:g} d cell over {nprocs} ranks without "
               "sub-domains thinner than 2.5 d; use fewer ranks or a larger cell")
        raise InvalidParameterError(msg)
    return best
