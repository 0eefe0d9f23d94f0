"""The run of inputs/agglom.in on a LAMMPS without the PYTHON package, through `fix external`.

The PyPI `lammps` wheel (22 Jul 2025) has no PYTHON package: no `python` command, no
`fix python/move`, no `fix python/invoke` and no python-style variables. It has
`fix external pf/callback`, whose Python callback LAMMPS calls in `post_force` of every step
and once in the run's set-up. This module issues, from Python, the commands of the input
files (lammps/wiring.py, backend external), and drives the same functions of this layer
(commands.setup, commands.create_scene, fix.AgglomFix, fix.post_force, the thermo functions of
fix.py, commands.finish), so that the same -vars give the same history and summary. It decides
nothing about the physics. Simulation.run() (lammps_agglom/api.py) calls `run()` where
backend.choose() says `external`.

The one difference is when the free flight runs. With fix python/move, step n is
    initial_integrate: flight to x(n)  ->  neighbor check/rebuild on x(n)  ->  post_force: contacts at n
and fix external has only the post_force hook, so its callback is phase-shifted:
    callback at step n: contacts at n (x(n) was written by the previous callback, so LAMMPS's
    neighbor check at n saw x(n)), then the flight of step n+1 (x(n+1) written).
The callback of the set-up flies step 1 of the run; the callback of the run's last step, or of
the step at which the energy test stops the run (fix halt on v_done), does not fly.
LAMMPS writes dumps and restarts at the end of step n, after the callback has written
x(n+1): the callback keeps x(n) in the per-atom array d2_agglom_xn on dump steps, and the dump
writes those columns under the names x y z (dump_modify colname). The restart files of this
path hold x(n+1); a resumed run rewrites x from the rigid state (the aggregates' records of
the restart's bodies file, written at n) before its first step, so it continues bit for bit
all the same.

Thermo columns and the stop test are internal-style variables that the callback sets
(lammps.set_internal_variable, LAMMPS 7Feb2024 or later).
"""
from __future__ import annotations

import ctypes
import os
import sys

from . import commands, fix, wiring
from .backend import EXTERNAL
from .lib import AgglomError, rank, say

FIX_ID = wiring.MOVE_FIX   # fix external pf/callback: contacts at n, then flight to n+1
XN = wiring.XN             # d2 per-atom copy of x(n) on dump steps (the dump's x y z)
THERMO = [(name, getattr(fix, func)) for name, func in wiring.THERMO]  # variable, function
# LAMMPS warns when no fix integrates the atoms in time; here fix external's callback does,
# so the warning that follows this line is expected (no fix can silence it alone).
EXPECTED_WARNING = ("agglom: fix external's callback moves the atoms (the engine's free "
                    "flight): LAMMPS's warning \"No fixes with time integration, atoms won't "
                    "move\" below is expected")


def preload_mpi():
    """Load the PyPI `mpich` package's libmpi.so.12 globally before `import lammps`: the
    wheel's liblammps.so finds its MPI only through $ORIGIN, so without this the import fails
    with 'libmpi.so.12: cannot open shared object file'. Does nothing where it is absent."""
    lib = os.path.join(sys.prefix, "lib", "libmpi.so.12")
    if os.path.isfile(lib):
        ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)


def capsule(lmp):
    """A PyCapsule of the LAMMPS handle, as LAMMPS passes it to Python callbacks: the layer's
    functions take that (`lammps(ptr=...)`)."""
    new = ctypes.pythonapi.PyCapsule_New
    new.restype = ctypes.py_object
    new.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_void_p]
    return new(lmp.lmp.value, None, None)


def run(lmp, r):
    """Simulation.run()'s time loop on `lmp` for the begun Run `r`; a failure leaves r.failed
    set (its ERROR line printed) and returns."""
    r.from_input = False
    ExternalRun(lmp, r).run()


class ExternalRun:
    """The run's scene on an open LAMMPS instance `lmp` (made with the run's -vars on its
    command line) for the begun Run `r`."""

    def __init__(self, lmp, r):
        self.lmp, self.r = lmp, r
        self.ptr = capsule(lmp)
        self.fix = None
        self.calls = 0        # callbacks so far: the first one is the run's set-up
        self.laststep = 0
        self.dump_every = 0
        self.thermo_every = 1

    def v(self, name):
        return self.lmp.extract_variable(name)

    def run(self):
        """The scene's commands (lammps/wiring.py, backend external) and the layer's steps
        between them; a failed step has printed its ERROR line and set r.failed: stop."""
        for item in wiring.commands(self.r.opts.scene, EXTERNAL):
            if isinstance(item, wiring.Hook):
                getattr(self, "_" + item)()
                if self.r.failed:
                    return
            else:
                self.lmp.command(item)

    def _setup(self):
        commands.setup(self.ptr)  # a bad option: its ERROR line, r.failed
        if not self.r.failed:
            self.dump_every = int(self.v("agglom_dump_every"))
            self.thermo_every = int(self.v("agglom_thermo"))
            self.laststep = int(self.v("agglom_nsteps"))

    def _scene(self):
        commands.create_scene(self.ptr)

    def _callback(self):
        self.lmp.set_fix_external_callback(FIX_ID, self.callback, None)

    def _fix(self):
        self.fix = fix.AgglomFix(self.ptr)
        try:
            self.fix.init()  # prints the ERROR line of a failure
        except AgglomError as exc:
            self.r.failed = str(exc)
            return
        if rank(self.lmp) == 0:
            say(EXPECTED_WARNING, self.r)

    def _finish(self):
        commands.finish(self.ptr)

    def callback(self, caller, step, nlocal, tag, x, f):
        """fix external, every step: contacts at `step`, then the flight to step + 1."""
        setup = self.calls == 0
        self.calls += 1
        try:
            if not setup:
                fix.post_force(None)  # errors of any rank are gathered there
            lmp = self.lmp
            done = fix.v_done()
            lmp.set_internal_variable("done", done)
            if setup or step % self.thermo_every == 0 or step >= self.laststep or done:
                for name, func in THERMO:
                    lmp.set_internal_variable(name, func())
            if self.dump_every and step % self.dump_every == 0:
                # the dump at the end of this step shows x(step), as it does with python/move
                from lammps import LAMMPS_DOUBLE_2D
                xn = lmp.numpy.extract_atom(f"d2_{XN}", LAMMPS_DOUBLE_2D, nlocal, 3)
                xn[:nlocal] = x[:nlocal]
            # fix halt stops the run at the end of a step with v_done set: no flight after it
            # (the set-up flies whatever v_done says, as fix python/move's first step does)
            if step >= self.laststep or (done and not setup):
                return
            self.fix.initial_integrate(0)  # its errors reach post_force at the next step
        except Exception as exc:  # a bug: post_force of the next step gathers it from any rank
            self.r.pending_error = fix.error_text(exc)
