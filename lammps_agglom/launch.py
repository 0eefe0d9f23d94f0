"""How the tests, the benchmarks and the sweeps start LAMMPS: `lmp -in INPUT -var ...`, under
mpirun for more than one rank, with the environment it needs here.

Not used by a run itself (lammps_agglom.Simulation and `lammps-agglom run` run in-process).
"""
from __future__ import annotations

import os

# OpenMPI refuses to start as root without the first two (the machines here run as root); one
# OpenMP thread per process keeps the cores for the ranks.
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMP_NUM_THREADS": "1"}


def env(**extra):
    """This process's environment with MPI_ENV (and `extra`) set."""
    return dict(os.environ, **MPI_ENV, **extra)


def mpirun(cmd, np=1):
    """`cmd` under `mpirun -np NP --oversubscribe` (more ranks than cores is allowed: the
    results do not depend on the rank count); `cmd` itself for one rank."""
    cmd = [str(c) for c in cmd]
    return cmd if np <= 1 else ["mpirun", "-np", str(np), "--oversubscribe"] + cmd


def lmp(input_file, variables=None, np=1, log="log.lammps", extra=()):
    """The command line `lmp -in INPUT -log LOG EXTRA... -var NAME VALUE ...` on `np` ranks.
    variables: a dict, or (name, value) pairs (a name may repeat, as on a command line)."""
    cmd = ["lmp", "-in", str(input_file), "-log", log, *extra]
    pairs = variables.items() if isinstance(variables, dict) else (variables or ())
    for name, value in pairs:
        cmd += ["-var", name, str(value)]
    return mpirun(cmd, np)
