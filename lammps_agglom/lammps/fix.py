"""The callbacks LAMMPS makes during a run: the fix (free flight), post_force (contacts,
impacts, merges, splits, outputs of the step) and the thermo/stop variables.

inputs/agglom.in wires them (fix python/move, fix python/invoke, python-style variables);
lammps/backend.py names that mechanism. The fix owns the live Run (lammps/run.py).
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from ..engine import entry
from ..engine import params as kparams
from ..engine.flight import totals
from ..engine.audit import AUDIT_ENV, audit_images
from ..engine.tables import AUDIT_ON, REIMAGED
from ..engine.totals import angular_scale_terms
from ..material import material_of
from . import check_ranks, output, rank_driver, restart
from . import run as runs
from .atoms import atom_views, rebuild_candidates, sync_atoms
from .lib import AgglomError, comm_of, lmp_of, os_error_text, rank, say

NEAR_MARGIN = 0.2  # near-pair margin, largest radii (contacts.NearPairs; docs/engine.md)


class AgglomFix:
    """fix python/move: free flight of the aggregates and x written back (initial_integrate).
    It takes the live run over at construction (agglom_setup has begun it)."""

    def __init__(self, ptr):
        self.lmp = lmp_of(ptr)
        self.run = runs.current()
        if self.run is not None:
            self.run.fix = self

    def init(self):
        """Before each `run`. A failure does not go through LAMMPS's error path (in-process,
        Simulation, that would end the caller): the ranks agree on it, rank 0 prints the ERROR
        line and the run is marked failed, so that v_done halts it at its first step and
        agglom_finish ends the input. Only without a run is LAMMPS's error path left."""
        r = self.run
        err = None
        try:
            init_run(self.lmp, r)
            fault_point("init", r, self.lmp)
        except Exception as exc:
            err = error_text(exc)
        if self.lmp.extract_setting("world_size") > 1:
            comm = comm_of(self.lmp)
            if comm is not None:
                err = next((e for e in comm.allgather(err) if e), None)
        if err is None:
            return
        if r is None:
            raise AgglomError(err)
        if rank(self.lmp) == 0 and not r.failed:
            say(f"ERROR: {err}", r)
        r.failed = r.failed or err
        r.failed_seen = False

    def initial_integrate(self, vflag):
        r = self.run
        if r.failed:
            return
        try:
            if r.decomposed_run:
                # the decomposed engine carries the run (lammps/rank_driver.py): its collective
                # reneighbouring after a new `run` comes first, on every rank
                if r.decomposed is None:
                    rank_driver.start(self.lmp, r)
                fault_point("move", r, self.lmp)
                _, finite = rank_driver.fly(self.lmp, r)  # the bound: reduced in post_force
            else:
                fault_point("move", r, self.lmp)
                if r.atoms is None:
                    r.atoms = atom_views(self.lmp)
                moved, finite = entry.fly(r.tables, r.work, r.dt, *r.atoms)
                r.near.moved(moved)
                r.moved = moved
                check_ranks.fly(r)
            if not finite:
                nonfinite_positions(r, self.lmp)
        except Exception as exc:
            # raising here would stop this rank alone (LAMMPS's error->all in fix python/move
            # waits for the others, which wait in post_force's gather): hand it to post_force
            r.pending_error = error_text(exc)

    def final_integrate(self):
        pass


def init_run(lmp, r):
    """Before each `run` command: the kernels' parameters, communicator, the near-pair list; at
    the first, the engine's work (entry.Work), the reference totals and history.csv."""
    if r is None:
        raise AgglomError("agglom_setup was not run: use inputs/agglom.in as the template")
    if r.tables is None and r.decomposed is None:
        raise AgglomError("no scene: run agglom_scene before the first run")
    t = r.engine_tables()
    opts = r.opts
    r.dt = lmp.extract_global("dt")
    r.params = kparams.pack_params(material_of(opts), opts.stress_factor,
                                   opts.bonds_tested, opts.readings, r.dt)
    r.comm = comm_of(lmp)
    r.rank = lmp.extract_setting("world_rank")
    r.nranks = lmp.extract_setting("world_size")
    if r.decomposed_run and r.nranks == 1:
        r.decomposed_run = False  # one rank: the replicated tables are the rank's tables
    if r.decomposed_run:
        rank_driver.refuse(r)
    if r.work is None:
        # once: the kernel follows from the readings, options of the whole run; a resumed
        # run's energy check goes on from its restart's totals. The decomposed engine's sets
        # make their own scratch: its Work holds the kernel and the energy check's totals only
        energy = None if r.resume is None else r.resume["energy"]
        r.work = entry.Work(None if r.decomposed_run else t, r.params, opts.check_energy,
                            energy)
    if r.decomposed_run and r.decomposed is not None:
        r.decomposed.work = r.work  # a new scene's engine, made by agglom_scene
    r.cand = r.nbuild = None  # a new `run`: the list read again at its first step
    if r.near is not None:  # the previous `run`'s list: its count into the tables first
        r.near.flush(t)
    r.near = entry.NearPairs(NEAR_MARGIN * r.rmax)
    r.atoms = None  # set up may have moved the atoms in LAMMPS's arrays
    r.renew = r.decomposed is not None  # and between the ranks: the rank tables follow them
    r.reimaged_seen = t.count[REIMAGED]
    t.audit[AUDIT_ON] = 1.0 if os.environ.get(AUDIT_ENV, "0") == "1" else 0.0
    if r.P0 is None:
        if r.tables is not None:
            P0, L0, ke0, mt, pscale = totals(t)
            lscale = float(np.sum(angular_scale_terms(t)))
        else:  # a decomposed run's new scene: gathered from the ranks (collective)
            (P0, L0, ke0, mt, pscale), lscale = rank_driver.initial_totals(r)
        r.P0, r.L0, r.ke0, r.mtot, r.pscale = P0, L0, ke0 - 0.5 * np.dot(P0, P0) / mt, mt, pscale
        r.lscale, r.ke, r.wall0 = lscale, ke0 - 0.5 * np.dot(P0, P0) / mt, time.time()
        r.step0 = lmp.extract_global("ntimestep")
        r.hist_every = max(1, r.nsteps // 100)  # at least every 1 % of the run
        output.start_history(r)
        output.history_row(r, r.step0)
    npy = lmp.numpy
    entry.warm_up(t, r.work, r.params, npy.extract_atom("x"), npy.extract_atom("id"),
                  npy.extract_atom("image"), _path(r))
    r.freeze_heap()  # no full garbage collection of the set-up's objects in the time loop


def _path(r):
    """The run's path through its steps (entry.PATHS), as post_force takes it; None for the
    decomposed check, which takes the replicated and the decomposed one."""
    if r.decomposed_run:
        return entry.DECOMPOSED
    if r.nranks == 1:
        return entry.SERIAL
    return None if r.decomposed_on else entry.RANKS


def error_text(exc):
    if isinstance(exc, AgglomError):
        return str(exc)
    if isinstance(exc, OSError) and exc.errno is not None:
        return os_error_text(exc, exc.filename)
    return f"internal error {type(exc).__name__}: {exc}"  # a bug: still one line, every rank


def fault_point(where, r, lmp):
    """Test hook: AGGLOM_FAULT=<where>:<rank>:<step> (where: init, move, post_force;
    ranks_step: inside a decomposed run's collectives) raises on that rank at that step, so
    that tests can check that a Python exception on one rank ends every rank cleanly;
    AGGLOM_FAULT=nan:<rank>:<step> makes a speed NaN there (all ranks: the tables are
    replicated; in a decomposed run each rank's first own live slot) before the flight, for
    the non-finite checks;
    AGGLOM_FAULT=signal:<rank>:<step> notes a SIGTERM on that rank there, as its handler
    would (lammps/run.py _on_signal), so that a test can stop a run at a chosen step;
    AGGLOM_FAULT=decomposed:<rank>:<step> changes one velocity of that rank's decomposed
    tables by one ulp (with AGGLOM_CHECK_DECOMPOSED=1), which the check must find."""
    spec = r.fault  # Run reads AGGLOM_FAULT once
    if spec:
        w, rk, step = spec.split(":")
        if int(step) != lmp.extract_global("ntimestep"):
            return
        if w == "nan" and where == "move":
            if r.tables is not None:
                r.tables.V[r.tables.agg[0]] = np.nan
            else:  # the decomposed run: the first live slot each rank owns
                r.decomposed.rank.tables.V[r.decomposed.live_own()[:1]] = np.nan
        elif w == "signal" and where == "post_force":
            if int(rk) == r.rank and r.signal is None:
                r.signal = "SIGTERM"
        elif w == "decomposed" and where == "post_force":
            if int(rk) == r.rank and r.decomposed is not None:
                check_ranks.perturb(r)
        elif w == where and int(rk) == r.rank:
            raise RuntimeError(f"fault injected by AGGLOM_FAULT={spec}")


# --------------------------------------------------------------------------- non-finite
# The likely option of each quantity that went non-finite (scene.likely_option picks the
# one furthest from its default among these).
NONFINITE_CAUSES = {
    "the positions": ("dt_factor", "Qo"),
    "the kinetic energy": ("Qo", "rho", "H", "zeta", "Af", "mu", "radius_ratio"),
    "the momentum": ("Qo", "rho", "H", "zeta", "Af", "mu", "radius_ratio"),
}


def nonfinite_error(r, what, value, step):
    """The one line of a run whose `what` went non-finite at `step`."""
    from ..scene import likely_option
    name, v, default = likely_option(r.scene, NONFINITE_CAUSES[what])
    cause = (f"the likely option is -var {name} {v:g} (default {default:g})" if v != default
             else "every likely option is at its default, so this is a bug of lammps-agglom: "
             "please report it with the command line")
    return AgglomError(f"{what} went non-finite ({value}) at step {step}: the run cannot go "
                       f"on; {cause}; its files hold the steps before")


def nonfinite_positions(r, lmp):
    """The flight wrote a non-finite x for a local atom (entry.fly's flag). A NaN there would
    end LAMMPS at its next neighbor build ("Non-numeric atom coords", an MPI abort), so the
    coordinates are zeroed and the error handed to post_force, which stops the run."""
    x, nlocal = r.atoms[0], r.atoms[3]
    total = float(np.sum(x[:nlocal]))  # a sum: NaN and inf carry through it
    bad = ~np.isfinite(x[:nlocal])
    x[:nlocal][bad] = 0.0
    raise nonfinite_error(r, "the positions", "nan" if np.isnan(total) else total,
                          lmp.extract_global("ntimestep"))


def check_totals(r, P, ke, step):
    """After a step with impacts: the kinetic energy and momentum must be finite (math's
    scalar tests: numpy's on a float and a 3-vector cost about 5 us a step)."""
    if not math.isfinite(ke):
        raise nonfinite_error(r, "the kinetic energy", ke, step)
    if not (math.isfinite(P[0]) and math.isfinite(P[1]) and math.isfinite(P[2])):
        raise nonfinite_error(r, "the momentum", [float(p) for p in P], step)


def post_force(ptr, vflag=0):
    """fix python/invoke post_force: this step's contacts, resolved in global tag order.

    An error on any rank is gathered here, so that all ranks agree on it; rank 0 prints it
    as the one ERROR line, v_done then halts the run (fix halt) and agglom_finish ends the
    input. LAMMPS's own error path is the fallback for inputs without fix halt."""
    r = runs.current()
    lmp = r.fix.lmp
    if r.failed:
        if r.failed_seen:  # the input has no fix halt on v_done: stop the hard way
            raise AgglomError(r.failed)
        r.failed_seen = True
        return
    err, r.pending_error = r.pending_error, None
    if r.decomposed_run:
        _post_force_ranks(lmp, r, err)
        return
    contacts = near = None
    try:
        refresh_candidates(lmp, r)
        if err is None:
            fault_point("post_force", r, lmp)  # a rank that fails here still joins the gather
            if r.nranks > 1:  # this rank's touching pairs, from its own candidates
                near = r.near.pairs(r.tables, r.cand)
                if r.decomposed_on:
                    near = near.copy()  # the decomposed check's candidates, after the gather
                    check_ranks.start(lmp, r)  # local: before the replicated tables resolve
                contacts = entry.touching(r.tables, r.work, near)
    except Exception as exc:
        err = err or error_text(exc)
    if r.nranks > 1:
        # the step's collective before the agreement, on every rank, also on one that failed
        # already (a rank that skipped it would leave the others waiting in it): every rank's
        # touching pairs and errors; the pairs merged into (min tag, max tag) order are what
        # the candidates of all ranks together would give, so every rank resolves the same;
        # with them, the candidates each rank's near-pair list left out (summed on every rank)
        got = r.comm.allgather((err, None if contacts is None else np.array(contacts),
                                r.near.take()))
        r.near.gathered(r.tables, [k for _, _, k in got])
        err = next((e for e, _, _ in got if e), None)
        if err is None:
            contacts = entry.merged_pairs([c for _, c, _ in got], len(r.tables.rad))
    res = None
    if err is None and r.nranks > 1 and len(contacts) and entry.divides(r.tables, r.work):
        # the same contacts and the same decision on every rank (the gather above): each rank
        # resolves its islands, and one more collective gives every rank all the results
        share = None
        try:
            share = entry.resolve_own(r.tables, contacts, r.work, r.params, r.rank, r.nranks)
        except Exception as exc:
            err = error_text(exc)
        got = r.comm.allgather((err, share))
        err = next((e for e, _ in got if e), None)
        if err is None:
            try:
                shares = [s for _, s in got]
                res = entry.apply_shares(r.tables, r.work, shares, r.rank)
                r.islands.add(shares)
            except Exception as exc:
                err = error_text(exc)
    checked = None
    if err is None and r.decomposed_on and r.nranks > 1:
        # every rank agreed on no error so far: the decomposed check's collectives
        try:
            checked = check_ranks.step(lmp, r, near)
        except Exception as exc:
            err = error_text(exc)
    if err is None:
        try:
            res = _post_force(lmp, r, contacts, res)
            if checked is not None:
                check_ranks.compare(r, checked, contacts, res)
        except Exception as exc:
            err = error_text(exc)
    err = agree(r, err)
    if err:
        if r.rank == 0:
            say(f"ERROR: {err}", r)
        r.failed = err
        r.failed_seen = True


def _post_force_ranks(lmp, r, err):
    """post_force of a run the decomposed engine carries (lammps/rank_driver.py): the step's
    errors so far agreed first, since its collectives then run on every rank; the step; its
    outputs; the agreement of the step's end."""
    try:
        refresh_candidates(lmp, r)
        if err is None:
            fault_point("post_force", r, lmp)
    except Exception as exc:
        err = err or error_text(exc)
    err = agree(r, err, signals=False)
    if err is None:
        step = lmp.extract_global("ntimestep")
        try:
            # the step's collectives, on every rank: an error here on one rank alone would
            # leave the others waiting in the next one, so it ends every rank at once
            fault_point("ranks_step", r, lmp)
            contacts, res = rank_driver.step(lmp, r)
            rank_driver.print_totals(r, step)
            every = r.opts.restart_every
            records = rank_driver.records(r) if every and step % every == 0 else None
        except Exception as exc:
            rank_driver.abort(r, error_text(exc))
        try:
            _post_force(lmp, r, contacts, res, records)
        except Exception as exc:
            err = error_text(exc)
    err = agree(r, err)
    if err is None and r.interrupted:
        rank_driver.refresh_printed(r)  # the halted step's thermo row prints it
    if err:
        if r.rank == 0:
            say(f"ERROR: {err}", r)
        r.failed = err
        r.failed_seen = True


def agree(r, err, signals=True):
    """The step's error and stop signal, agreed over the ranks in the step's last allgather
    (its first, in post_force, carries the touching pairs): the first rank's error, and the
    first signal any rank received (r.interrupted, so that v_done and fix halt stop every
    rank at the end of this same step)."""
    sig = r.signal if signals else None
    if r.nranks > 1:
        got = r.comm.allgather((err, sig))
        err = next((e for e, _ in got if e), None)
        sig = next((s for _, s in got if s), None)
    if sig is not None and r.interrupted is None:
        r.interrupted = sig
    return err


def refresh_candidates(lmp, r):
    """LAMMPS's neighbor list holds every pair within 2 a_max + skin as of its last build and
    is rebuilt before any sphere has moved skin/2: read this rank's part of it again after
    each build (nbuild is LAMMPS's global count, so every rank reads at the same steps)."""
    nbuild = lmp.get_thermo("nbuild")
    if r.nbuild is None or nbuild != r.nbuild:
        rebuild_candidates(lmp, r)
        r.nbuild = nbuild
        r.rebuilt = True  # the decomposed check's reneighbouring (check_ranks.step)
        r.atoms = None  # the atoms may have moved in LAMMPS's arrays: views fetched again


def _post_force(lmp, r, contacts=None, res=None, records=None):
    """The step's contacts resolved and its outputs; contacts: the touching pairs of all
    ranks, merged (np > 1), or None: the candidates are this one rank's, all of them; res:
    the StepResult of a resolution divided by islands (post_force), or None; records: at a
    restart step of a decomposed run, every aggregate's record on rank 0 (gathered before:
    nothing here is collective, so that an error of rank 0's alone leaves no rank waiting).
    Returns the step's StepResult."""
    t = r.engine_tables()
    opts = r.opts
    if r.pending is not None and r.rank == 0:
        restart.commit_restart(r)  # LAMMPS wrote and closed the previous step's restart file
    step = lmp.extract_global("ntimestep")
    if r.decomposed_run:
        pass  # rank_driver.step resolved the step and passed its image changes on
    elif res is None and contacts is None:
        res = entry.step(t, r.near.pairs(t, r.cand), r.work, r.params)
    elif res is None:
        res = entry.resolve(t, contacts, r.work, r.params)
    if res.code == entry.ERR_BONDS_FULL:
        raise AgglomError(f"a sphere reached -var max_bonds {opts.max_bonds} bonds; "
                          "raise -var max_bonds (polydisperse scenes need more)")
    r.fallbacks += res.fallbacks
    if res.impacts:
        check_totals(r, res.P, res.ke, step)
        # only a merge re-images spheres, and it counts them (REIMAGED): image changes are
        # passed on after the steps that made some (clearing them is O(N))
        if t.count[REIMAGED] != r.reimaged_seen and not r.decomposed_run:
            entry.apply_image_changes(t, r.work, lmp.numpy.extract_atom("id"),
                                      lmp.numpy.extract_atom("image"), lmp.extract_global("nlocal"))
            if r.decomposed is not None:  # the decomposed check compares its own with them
                r.images_applied = check_ranks.image_changes(t)
            t.imgdelta[:] = 0
            r.reimaged_seen = t.count[REIMAGED]
        if not r.decomposed_run:  # rank_driver.step and print_totals set it
            r.ke = res.ke - 0.5 * np.dot(res.P, res.P) / res.mass
    if t.audit[AUDIT_ON]:
        # the bookkeeping audit (engine/audit.py): every local atom's image flags against the
        # unwrapped centres, once the step's image changes have reached LAMMPS
        npy = lmp.numpy
        # the kernel finds each atom's row as its tag - 1: in a decomposed run the local atoms'
        # rows plus one (rank_driver's local_rows) take the tags' place
        tag = npy.extract_atom("id") if not r.decomposed_run else r.local_rows
        audit_images(t, npy.extract_atom("x"), tag, npy.extract_atom("image"),
                     lmp.extract_global("nlocal"))
    dumped = opts.dump_every and step % opts.dump_every == 0
    if dumped:
        sync_atoms(lmp, r)
    if (step - r.step0) % r.hist_every == 0:
        output.history_row(r, step)
    every = opts.restart_every
    if every and step % every == 0:
        # LAMMPS writes restart.agglom.<step> at the end of this step: per-atom state first
        if not dumped:
            sync_atoms(lmp, r)
        if r.rank == 0:
            r.pending = restart.snapshot(r, step, records)
    if step % opts.thermo_every == 0:
        output.progress(r, step)  # a line beside the thermo row, never inside it
    return res


# thermo columns (python-style variables) and the stop test (fix halt)
def _obs():
    r = runs.current()
    if (r.tables is None and r.decomposed is None) or r.ke0 is None:
        # a run that failed before its start: halted next
        return dict(T=0.0, Q_a=0.0, Q_b=0.0, aggregates=0, ke_ratio=1.0, impacts=0)
    step = r.fix.lmp.extract_global("ntimestep") if r.fix else 0
    return output.observables(r, step)


def v_T():
    return float(_obs()["T"])


def v_Qa():
    return float(_obs()["Q_a"])


def v_Qb():
    return float(_obs()["Q_b"])


def v_aggregates():
    return float(_obs()["aggregates"])


def v_ke_ratio():
    return float(_obs()["ke_ratio"])


def v_impacts():
    return float(_obs()["impacts"])


def v_done():
    r = runs.current()
    if r.failed or r.interrupted:
        return 1.0
    return 1.0 if r.ke0 and r.ke <= r.scene.Q_k * r.ke0 else 0.0
