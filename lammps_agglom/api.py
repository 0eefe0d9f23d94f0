"""The Python API: a run of inputs/agglom.in from Python, in this process.

    from lammps_agglom import Simulation
    summary = Simulation(Qo=5, Ns=400, seed=11, steps=2000).run()

`Simulation(**options)` takes the -var names of inputs/agglom.in (inputs/README.md) as
keywords, checked by `RunOptions` at once. `.run()` creates a LAMMPS instance in this process
(LAMMPS's Python module, `lammps.lammps`), runs the same input file that `lmp -in` runs (on a
LAMMPS without the PYTHON package, its commands through fix external: lammps/external.py),
in the current directory or `workdir`, and returns the summary dict (the keys of
summary.json). It writes the same files: log.lammps, history.csv, summary.json, and the dump and restarts when
asked. Under mpirun every rank calls `.run()` (mpi4py's COMM_WORLD, or `comm=`); every rank
gets the summary. Runs follow one another in one process: each has its own LAMMPS instance and
its own lammps.lammps.run.Run.
"""
from __future__ import annotations

import os
from pathlib import Path

from .options import OptionError, RunOptions


class SimulationError(RuntimeError):
    """A run that stopped with an ERROR line (printed by LAMMPS's rank 0): the same text."""


class Simulation:
    """One run of the agglomeration model; see the module docstring and docs/api.md."""

    def __init__(self, workdir=None, comm=None, callback="auto", **options):
        self.options = RunOptions.of(**options)   # OptionError: one line, as the -var would
        self.workdir = None if workdir is None else Path(workdir)
        self.comm = comm
        self.callback = callback  # auto | python | external (lammps/backend.py)
        self.summary = None

    def __repr__(self):
        return f"Simulation({', '.join(f'{k}={v!r}' for k, v in self.options.changed().items())})"

    def cmdargs(self):
        """The LAMMPS command line of the run: the log, the -vars, and agglom_api, which
        tells agglom_setup that this process began the run (lammps/commands.py)."""
        args = ["-log", "log.lammps", "-var", "agglom_api", "1"]
        for name, text in self.options.as_vars().items():
            args += ["-var", name, text]
        return args

    def run(self):
        """Run to the end; returns the summary dict. Raises SimulationError if the run
        stopped with an ERROR (the input's files are left as `lmp -in` leaves them)."""
        from .lammps.external import preload_mpi
        preload_mpi()  # the PyPI wheel's MPI, before lammps and mpi4py load
        from lammps import lammps

        from .lammps import backend
        from .lammps import run as runs
        from .scene import scene_of  # numba: loaded by the run, not by the import
        comm = self.comm if self.comm is not None else _world()
        opts = self.options
        here = os.getcwd()
        if self.workdir is not None:
            self.workdir.mkdir(parents=True, exist_ok=True)
            os.chdir(self.workdir)
        r = runs.begin(runs.Run(opts, scene_of(opts), api=True))
        lmp = None
        try:
            lmp = lammps(cmdargs=self.cmdargs(), comm=comm) if comm is not None else \
                lammps(cmdargs=self.cmdargs())
            try:
                how = backend.choose(lmp, self.callback)
            except RuntimeError as exc:
                if lmp.extract_setting("world_rank") == 0:
                    print(f"ERROR: {exc}", flush=True)
                r.failed = str(exc)
                how = None
            if how == backend.EXTERNAL:
                from .lammps import external
                external.run(lmp, r)
            elif how is not None:
                lmp.file(str(backend.input_file(how, opts.scene)))
        finally:
            if lmp is not None:
                lmp.close()
            runs.end(r)
            os.chdir(here)
        if r.failed:
            raise SimulationError(r.failed)
        summary = r.summary
        if comm is not None and comm.Get_size() > 1:
            summary = comm.bcast(summary, root=0)
        self.summary = summary
        return summary


def _world():
    try:
        from mpi4py import MPI
    except ImportError:
        return None
    return MPI.COMM_WORLD


__all__ = ["Simulation", "SimulationError", "RunOptions", "OptionError"]
