"""Particle (DEM) simulations of the sheared cell with LAMMPS, reduced like the experiment.

Needs the ``dem`` extra (``pip install 'granshear[dem]'``: the ``lammps[mpi]`` wheel
with its ``lmp`` executable, GRANULAR and RIGID packages, MPICH) only to *run*;
writing inputs, parsing outputs and computing profiles need nothing beyond numpy.

Public API
----------
CellConfig, build_packing
    Parameters of one run (grain units) and the initial packing.
data_file, segment_script, Segment
    LAMMPS data file and per-segment input scripts (text).
find_engine, Engine, processor_grid, LammpsNotFoundError, LammpsRunError
    The ``lmp`` executable (serial or ``mpirun -np N``).
read_series, read_dump
    Readers of the wall time series and per-atom dumps.
bin_profiles, DemProfiles, block_mean, slab_volume
    V(y), velocity fluctuations, temperature, packing fraction, with block errors.
run_cell, RunResult, load_run, steady_test
    Run to steady state (restartable) and write profiles/walls with sidecars.
flow_curve_study, bagnold_study, restitution_study, constitutive_study
    Validation studies against :mod:`granshear.model` (docs/validation.md).
"""

from .config import CellConfig, build_packing
from .engine import Engine, LammpsNotFoundError, LammpsRunError, find_engine, processor_grid
from .parse import read_dump, read_series
from .profiles import DemProfiles, bin_profiles, block_mean, slab_volume
from .run import RunResult, load_run, run_cell, steady_test
from .script import Segment, data_file, segment_script
from .study import bagnold_study, constitutive_study, flow_curve_study, restitution_study

__all__ = [
    "CellConfig", "build_packing", "Engine", "LammpsNotFoundError", "LammpsRunError",
    "find_engine", "processor_grid", "read_dump", "read_series", "DemProfiles",
    "bin_profiles", "block_mean", "slab_volume", "RunResult", "load_run", "run_cell",
    "steady_test", "Segment", "data_file", "segment_script", "bagnold_study",
    "constitutive_study", "flow_curve_study", "restitution_study",
]
