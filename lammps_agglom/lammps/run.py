"""The state of one LAMMPS run of the engine, and the one handle LAMMPS's callbacks use.

LAMMPS calls plain functions (`python ... invoke`, python-style variables) and constructs
the fix itself, so they find the run through `current()`: the only module-global state of
lammps_agglom. `setup()` (lammps/commands.py) or `Simulation.run()` begins a run, the fix
owns it from its construction on, and `finish()` ends it; a second run in the same process
begins a new one. The signal handler of SIGINT and SIGTERM (`_on_signal`) finds the run
through the same handle: Python calls a handler with the signal alone.
"""
from __future__ import annotations

import gc
import math
import os
import signal
import sys

from ..engine.decomposed import DECOMPOSED_ENV, DECOMPOSED_RUN_ENV

_current = None  # the live Run of this process, or None


class IslandTally:
    """The steps of a run whose resolution was divided between the ranks by contact islands
    (engine/islands.py; np > 1): the summary's `islands` block. Counted by this process from
    its start (a resumed run counts from its resume); the same on every rank."""

    __slots__ = ("steps", "islands", "largest", "bytes_sum", "bytes_max")

    def __init__(self):
        self.steps = self.islands = self.largest = self.bytes_max = 0
        self.bytes_sum = 0.0

    def add(self, shares):
        """One divided step: every rank's entry.Share, in rank order."""
        self.steps += 1
        self.islands += int(shares[0].islands)
        self.largest = max(self.largest, int(shares[0].largest))
        sent = [s.ints.nbytes + s.floats.nbytes for s in shares]
        self.bytes_sum += sum(sent) / len(sent)
        self.bytes_max = max(self.bytes_max, max(sent))

    def as_dict(self):
        """divided_steps; islands (all steps together); largest_island_contacts; the bytes a
        rank's Share held (what it sent each divided step), mean over ranks and steps, and max."""
        return dict(divided_steps=self.steps, islands=self.islands,
                    largest_island_contacts=self.largest,
                    share_bytes_mean=round(self.bytes_sum / self.steps) if self.steps else 0,
                    share_bytes_max=self.bytes_max)


class Run:
    """One run: its options and scene, the replicated tables, the counters and the outputs'
    bookkeeping. None = not yet known."""

    def __init__(self, opts, scene, api=False):
        d = scene.derived
        self.opts, self.scene, self.api = opts, scene, api
        self.from_input = True       # wired by an input file; False: by lammps/external.py
        self.resume = None           # the restart sidecar dict of -var resume, or None
        self.nsteps = int(min(opts.steps, math.ceil(opts.Tmax / d["T_per_step"])))
        # contacts only: d < a_i + a_j <= 2 a_max (the polydisperse scene's largest radius)
        self.rmax = d["r"] * (scene.radius_ratio ** (2 / 3) if scene.radius_ratio != 1 else 1.0)
        self.cut = 2 * self.rmax
        self.tables = None           # engine/state.py Tables (set by create_scene or resume)
        self.fix = None              # the AgglomFix that owns this run
        self.failed = None           # the ERROR text once any rank failed
        self.failed_seen = False     # post_force has seen the failure (fix halt comes next)
        self.pending_error = None    # an error of initial_integrate, gathered in post_force
        # the test hook's AGGLOM_FAULT (lammps/fix.py fault_point), read once, not each step
        self.fault = os.environ.get("AGGLOM_FAULT")
        self.pending = None          # a restart sidecar waiting for LAMMPS to close its file
        self.committed = []          # restart files this run wrote and keeps
        self.dt = d["dt"]
        self.params = self.comm = None
        self.work = None             # engine/entry.py Work: the kernel and scratch of the steps
        self.rank, self.nranks = 0, 1
        self.wall_prev = 0.0         # wall seconds of the runs this one resumes
        self.wall0 = None
        # this rank's candidate pairs (tag - 1) from LAMMPS's last neighbor build (a decomposed
        # run keeps only their rows, cand_rows, once it has read them), the near-pair list, the
        # views of LAMMPS's per-atom arrays
        self.cand = self.near = self.atoms = None
        self.nbuild = None           # LAMMPS's build count when the candidates were read
        self.reimaged_seen = 0       # tables.REIMAGED when image changes were last passed on
        self.P0 = self.L0 = None     # totals at the start: momentum, angular momentum
        self.ke0 = self.ke = self.mtot = self.pscale = self.lscale = None
        self.step0 = 0
        self.hist_every = 1
        self.last_hist = None
        self.rebuilds = 0
        self.fallbacks = 0
        self.islands = IslandTally()  # the resolutions divided by islands (np > 1)
        # np > 1 with AGGLOM_CHECK_DECOMPOSED=1: the decomposed engine's rank tables run
        # beside the replicated ones and checked each step (engine/decomposed.py RankEngine)
        self.decomposed = None
        self.decomposed_on = os.environ.get(DECOMPOSED_ENV, "0") == "1"
        # np > 1 with AGGLOM_DECOMPOSED=1: the decomposed engine carries the run
        # (lammps/rank_driver.py); self.decomposed is then its RankEngine and self.tables None
        # from the first flight on
        self.decomposed_run = os.environ.get(DECOMPOSED_RUN_ENV, "0") == "1"
        self.renew = False           # a new `run`: the rank tables follow LAMMPS's setup
        self.local_rows = None       # the rank tables' row + 1 of each local atom
        self.local_order = None      # (local index, tag - 1) of the local atoms by tag
        self.cand_rows = None        # the candidates as rows of the rank tables
        self.radius_range = None     # (r_min, r_max) of the scene, m, once the tables are gone
        self.printed_stale = False   # r.ke is the exact value, not yet the printed one
        self.rebuilt = False         # LAMMPS reneighboured since the decomposed check last saw it
        self.moved = 0.0             # the replicated flight's bound on the distance moved
        self.images_applied = None   # the image changes passed on this step, for the check
        self.obs = None              # observables cache (output.observables)
        self.max_size = 0            # the largest aggregate seen at a history row (rank 0)
        self.progress_at = None      # (wall, step) of the last progress line (output.progress)
        self.progress_start = None   # (wall, step) where the progress estimate starts
        self.summary = None          # the summary dict, once agglom_finish wrote it (rank 0)
        self._prev_hook = None
        self.quiet = False           # Simulation(screen=False): no lines of ours on stdout
        self.log_file = "log.lammps" # LAMMPS's log (-log), an output like the others
        self.lock = None             # lammps/lock.py RunLock of this run's files (rank 0)
        self.signal = None           # the first SIGINT / SIGTERM this process received
        self.interrupted = None      # the signal all ranks agreed to stop at (post_force)
        self.restart_file = None     # the restart an interrupted run wrote at its last step
        self.stop_step = None        # the step the run ended at (agglom_finish)
        self.memory_estimate = None  # checks.memory_needed for this node (bytes)
        self.compiling = False       # numba compiles the kernels (engine.entry.compiled)
        self.memory_peak = None      # the sum of this node's ranks' largest resident sizes
        self._prev_signals = None
        self._frozen = False         # the heap is frozen for the garbage collector (below)

    def engine_tables(self):
        """The tables whose counters, dL_img and audit are the run's: the replicated tables,
        or in a decomposed run the rank's (the same values on every rank)."""
        return self.tables if self.tables is not None else self.decomposed.rank.tables

    # The excepthook is replaced only while a run is live: LAMMPS prints a Python error of a
    # callback through sys.excepthook, and an AgglomError is already one ERROR line.
    def install_hook(self):
        if self._prev_hook is None:
            self._prev_hook = sys.excepthook
            sys.excepthook = _quiet_hook

    def restore_hook(self):
        if self._prev_hook is not None:
            sys.excepthook = self._prev_hook
            self._prev_hook = None
        self.thaw_heap()

    # Python's cyclic garbage collector walks every tracked object at a full collection: with
    # numba and LAMMPS's module loaded that is about 1.1e5 objects, and in the time loop a full
    # collection took about 15 ms (measured at 10^4 spheres, two in 300 steps: 100 us a step on
    # average, as much as the engine's whole merge and split work). What is alive once a run is
    # set up lives as long as the run, so it is frozen (gc.freeze: left out of collections)
    # for the time loop, and thawed when the run ends (the caller's process, for Simulation).
    def freeze_heap(self):
        if not self._frozen:
            gc.collect()
            gc.freeze()
            self._frozen = True

    def thaw_heap(self):
        if self._frozen:
            gc.unfreeze()
            self._frozen = False


    # SIGINT and SIGTERM stop the run at the end of the current step (lammps/fix.py
    # post_force agrees on it over the ranks; lammps/commands.py finish_interrupted writes
    # the restart, history row and summary). Installed while a run is live, in the main
    # thread only (Python's rule); the caller's handlers come back at its end.
    def install_signals(self):
        if self._prev_signals is not None:
            return
        try:
            self._prev_signals = {s: signal.signal(s, _on_signal) for s in STOP_SIGNALS}
        except ValueError:  # not the main thread: signals stay the caller's
            self._prev_signals = None

    def restore_signals(self):
        if self._prev_signals is not None:
            for s, handler in self._prev_signals.items():
                signal.signal(s, handler if handler is not None else signal.SIG_DFL)
            self._prev_signals = None


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _on_signal(signum, frame):
    """The first signal is noted for post_force; the default action is put back, so that a
    second one ends the process at once, by the kernel, even inside LAMMPS's C code."""
    r = _current
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_DFL)
    if r is None:  # no run live (between runs): act as the signal would have
        signal.raise_signal(signum)
        return
    if r.signal is None:
        r.signal = signal.Signals(signum).name


def _quiet_hook(exc_type, exc, tb):
    from .lib import AgglomError
    if isinstance(exc, AgglomError):
        return
    sys.__excepthook__(exc_type, exc, tb)


def begin(run):
    """Make `run` the live run (the previous one, if any, is over)."""
    global _current
    if _current is not None and _current is not run:
        _current.restore_hook()
        _current.restore_signals()
    _current = run
    return run


def current():
    return _current


def end(run):
    """The run is over: hook restored, handle cleared (if it is still the live one)."""
    global _current
    run.restore_hook()
    run.restore_signals()
    if run.lock is not None:
        run.lock.release()
        run.lock = None
    if _current is run:
        _current = None
