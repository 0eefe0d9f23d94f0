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
import signal
from pathlib import Path

from .options import OptionError, RunOptions, check_callback


class SimulationError(RuntimeError):
    """A run that stopped with an ERROR line (printed by LAMMPS's rank 0): the same text.
    before_lammps: the run folder was refused before LAMMPS started (nothing printed)."""

    def __init__(self, message, before_lammps=False):
        super().__init__(message)
        self.before_lammps = before_lammps


class SimulationInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped the run at the end of a step, after its restart, history
    and summary were written: a KeyboardInterrupt, so that Ctrl-C ends a script's loop of
    runs as it would any Python program, where `except SimulationError` would go on.
    signal, step, restart (the file to resume from, or None), status (128 + signal, the
    exit status of `lammps-agglom run`)."""

    def __init__(self, message, signal_name, step=None, restart=None):
        super().__init__(message)
        self.signal, self.step, self.restart = signal_name, step, restart
        self.status = 128 + signal.Signals[signal_name].value


class Simulation:
    """One run of the agglomeration model; see the module docstring and docs/api.md."""

    def __init__(self, workdir=None, comm=None, callback="auto", screen=True, **options):
        self.options = RunOptions.of(**options)   # OptionError: one line, as the -var would
        check_callback(callback)                  # auto | python | external (lammps/backend.py)
        self.workdir = None if workdir is None else Path(workdir)
        self.comm = comm
        self.callback = callback
        self.screen = bool(screen)  # False: LAMMPS's screen output and our lines are off
        self.summary = None

    def __repr__(self):
        return f"Simulation({', '.join(f'{k}={v!r}' for k, v in self.options.changed().items())})"

    def cmdargs(self):
        """The LAMMPS command line of the run: the log, the -vars, and agglom_api, which
        tells agglom_setup that this process began the run (lammps/commands.py)."""
        args = ["-log", LOG, "-var", "agglom_api", "1"]
        if not self.screen:
            args += ["-screen", "none"]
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
        err = self._enter_folder()
        if comm is not None and comm.Get_size() > 1:
            err = next((e for e in comm.allgather(err) if e), None)
        if err is not None:
            os.chdir(here)
            raise SimulationError(err, before_lammps=True)
        r = runs.begin(runs.Run(opts, scene_of(opts), api=True))
        r.quiet, r.log_file = not self.screen, LOG
        lmp = None
        try:
            lmp = lammps(cmdargs=self.cmdargs(), comm=comm) if comm is not None else \
                lammps(cmdargs=self.cmdargs())
            try:
                how = backend.choose(lmp, self.callback)
            except RuntimeError as exc:
                if lmp.extract_setting("world_rank") == 0 and self.screen:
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
        if r.interrupted or r.signal:
            raise _interrupted(r)
        summary = r.summary
        if comm is not None and comm.Get_size() > 1:
            summary = comm.bcast(summary, root=0)
        self.summary = summary
        return summary


    def _enter_folder(self):
        """Make workdir (if given) the current folder and check that LAMMPS can write its log
        there, before LAMMPS starts: LAMMPS's own "Cannot open logfile" error would end the
        whole process (MPI_Abort). Returns the message, or None."""
        from .lammps.checks import writable
        if self.workdir is not None:
            try:
                self.workdir.mkdir(parents=True, exist_ok=True)
                os.chdir(self.workdir)
            except OSError as exc:
                return (f"workdir {self.workdir} cannot be made the run folder: "
                        f"{exc.strerror or exc}; give a folder that can be written")
        why = writable(LOG, f"{os.getpid()}-api")
        if why is not None:
            return (f"the run folder {os.getcwd()} cannot hold LAMMPS's log {LOG}: "
                    f"{why.replace('its folder . ', 'it ')}; run in a writable folder (workdir=)")
        return None


LOG = "log.lammps"  # LAMMPS's log of a Simulation, in its folder


def _interrupted(r):
    """The SimulationInterrupted of run r: stopped by a signal at a step, or (the signal came
    after its last step) complete."""
    if r.interrupted:
        step = r.stop_step
        text = (f"{r.interrupted}: interrupted at step {step}; resume with -var resume "
                f"{r.restart_file} (resume={r.restart_file!r}) and the same options")
        return SimulationInterrupted(text, r.interrupted, step, r.restart_file)
    return SimulationInterrupted(f"{r.signal} after the run's last step: the run is complete "
                                 "(its summary is written)", r.signal)


def _world():
    try:
        from mpi4py import MPI
    except ImportError:
        return None
    return MPI.COMM_WORLD


__all__ = ["Simulation", "SimulationError", "SimulationInterrupted", "RunOptions",
           "OptionError"]
