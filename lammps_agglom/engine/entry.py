"""The one entry into the engine for the driver of a time loop (the LAMMPS layer): the work of
a run and one call per LAMMPS callback, so that the driver moves arrays and picks no kernel.

    Work        a run's scratch, made once from its tables, packed parameters and choices:
                the kernel that resolves its steps (below), the touching-pair buffer,
                restructuring's scratch, the Workspace of the section 9 readings, the energy
                check's scratch and running totals
    fly         initial_integrate: free flight and the local atoms' x (exchange.fly), and
                whether every x written is finite
    step        post_force: the step's touching pairs resolved by the run's kernel (StepResult)
    touching, merged_pairs, resolve   the same step in its parts, for ranks that each hold
                their own candidates: each rank's touching pairs, the ranks' lists merged into
                (min tag, max tag) order, and their resolution (step's result, bit for bit)
    divides, resolve_own, apply_shares   the resolution divided by contact islands
                (islands.py): whether the run's kernel can be, each rank's islands resolved
                (its Share), and every rank's Share written into every rank's tables (the
                same StepResult as resolve, bit for bit, and the same tables)
    resolve_logged   a rank's islands resolved in tables of their own (the decomposed
                engine's, engine/rank_islands.py): the rows written logged, and the terms
                of Tables.dL_img booked apart for the ranks to add in the order of all
                contacts
    apply_image_changes   post_force, after adhesions: image flags of the spheres a merge moved
    warm_up     before a `run`: the kernels of the run's path (PATHS) loaded from numba's
                cache
with what the driver moves between the calls: NearPairs (contacts.py; the pairs `step` is
given).

The kernel of a run, chosen in Work from the parameters (params.py) and the energy check:
    LITERAL   step.contact_step: docs/model.md section 6 as written (no workspace)
    READING   step.reading_contact_step: the same loop with the options restructure step,
              stress_dt step, stress_area one and a tables.Workspace
    PRESTEP   prestep.contact_step: contacts prestep, its own algorithm (with the Workspace)
    CHECKED   energy_check.resolve_checked: the literal rules one contact at a time, with each
              impact's kinetic energy before and after (-var check_energy 1)
A failure comes back as a code of tables.py (ERR_BONDS_FULL); what it means in terms of the
options is the driver's to say. The per-step calls hand the kernels the run's tables behind
one reference (Work.ref, through engine/calls.py): unboxing the 35 arrays of a Tables costs
about 8 us a call from Python, the reference 1 us.
"""
from typing import NamedTuple

import numpy as np

from . import params as P_
from .calls import (apply_image_changes_ref, apply_shares_ref, contact_step_ref, fly_ref,
                    prestep_contact_step_ref, prestep_resolve_step_ref, reading_contact_step_ref,
                    reading_resolve_logged_ref, reading_resolve_own_ref,
                    reading_resolve_step_ref, resolve_logged_ref, resolve_own_ref,
                    resolve_step_ref, touching_ref)
from .contacts import NearPairs, candidate_pairs, merge_pair_runs, near_pairs
from .contacts import touching as touching_kernel
from .energy_check import resolve_checked
from .flight import kinetic_totals
from .jit import on_disk
from .tables import AUDIT_ON, ERR_BONDS_FULL, INDEX, OK, as_ref, empty_tables, empty_workspace

__all__ = ["Work", "StepResult", "Share", "step", "touching", "merged_pairs", "resolve",
           "divides", "resolve_own", "apply_shares", "resolve_logged", "fly", "warm_up",
           "NearPairs",
           "apply_image_changes",
           "ERR_BONDS_FULL", "OK", "LITERAL", "READING", "PRESTEP", "CHECKED",
           "SERIAL", "RANKS", "DECOMPOSED", "PATHS"]

LITERAL, READING, PRESTEP, CHECKED = "literal", "reading", "prestep", "checked"
# the driver's paths through a step, for warm_up: one rank (step), replicated tables on
# several ranks (touching, merged_pairs, then resolve_own and apply_shares, or resolve), the
# decomposed engine (engine/decomposed.py: resolve_logged, or resolve)
SERIAL, RANKS, DECOMPOSED = "serial", "ranks", "decomposed"
PATHS = (SERIAL, RANKS, DECOMPOSED)
ENERGY_ROUNDOFF = 1e-12  # relative KE rise of one impact that counts as a rise, not round-off


def kernel_of(p, check_energy=False):
    """The kernel that resolves the steps under the packed parameters p (module docstring).
    The energy check replays the literal loop only: with a reading it would check another
    algorithm than the one it claims to (options.py refuses the combination first)."""
    if P_.literal_reading(p):
        return CHECKED if check_energy else LITERAL
    if check_energy:
        raise ValueError("the energy check resolves the literal rules only, not a reading")
    return PRESTEP if p[P_.CONTACTS] != 0.0 else READING


class Work:
    """The scratch of one run's steps, made once from its tables and packed parameters p, and
    kept between its `run` commands: the readings do not change between them.

    tables   the run's tables; ref: the same arrays behind one TablesRef, what the per-step
             calls hand the kernels. None for a run without replicated tables (the decomposed
             engine's sets make their own Work): then only kind and energy are used
    kind     the kernel of the run's steps (LITERAL, READING, PRESTEP or CHECKED)
    buf      (M, 2) int64, the touching pairs of a step; reserve() gives it the candidates' rows
    broken   (N,) bool, restructuring's scratch (False between steps)
    log      (1, 6), the impact log of the kernels: no rows are written in a run (nlog_max 0)
    ws       the tables.Workspace of READING and PRESTEP (O(N), clean between steps), or None
    members, mark   (N,) int64 and bool: the energy check's scratch (CHECKED), or None
    energy   (3,): impacts checked, rises above ENERGY_ROUNDOFF, largest relative change of
             one impact's kinetic energy; `energy` continues the totals of a restart
    """

    __slots__ = ("tables", "ref", "kind", "buf", "broken", "log", "ws", "members", "mark",
                 "energy", "parent", "label")

    def __init__(self, tables, p, check_energy=False, energy=None):
        n = 0 if tables is None else len(tables.rad)
        self.tables = tables
        self.ref = None if tables is None else as_ref(tables)
        self.kind = kernel_of(p, check_energy)
        self.buf = np.zeros((0, 2), dtype=np.int64)
        self.broken = np.zeros(n, dtype=np.bool_)
        self.log = np.zeros((1, 6))
        self.ws = empty_workspace(n) if self.kind in (READING, PRESTEP) else None
        self.members = self.mark = None
        if self.kind == CHECKED:
            self.members = np.empty(n, dtype=np.int64)
            self.mark = np.zeros(n, dtype=np.bool_)
        self.energy = np.array([0.0, 0.0, -np.inf] if energy is None else energy,
                               dtype=np.float64)
        self.parent = self.label = None  # island_owners' scratch, made at its first use

    def reserve(self, npairs):
        """Room in buf for the touching pairs among npairs candidates (after each new list)."""
        if self.buf.shape[0] < npairs:
            self.buf = np.zeros((npairs, 2), dtype=np.int64)


class StepResult(NamedTuple):
    """What one contact step tells its driver. P, ke and mass are the totals after the step's
    impacts (flight.kinetic_totals), set only when impacts > 0 and code is OK (else zero)."""
    code: int        # OK, or ERR_BONDS_FULL: a sphere had no bond slot left (tables.bonds)
    impacts: int     # impacts resolved this step
    P: np.ndarray    # (3,) total momentum, kg m/s
    ke: float        # total kinetic energy, J
    mass: float      # total mass, kg
    fallbacks: int   # PRESTEP: clusters resolved sequentially instead (else 0)


def step(tables, pairs, work, p):
    """The contact step of post_force: the touching pairs among `pairs` (rows of tag - 1,
    in (min, max) order; at most work.buf's rows) resolved in that order by the run's kernel,
    under the packed parameters p. `tables` are work's (Work.tables). Returns a StepResult."""
    kind = work.kind
    tr = _ref(tables, work)
    if kind == LITERAL:
        code, nimp, _, P, ke, mt = contact_step_ref(tr, pairs, work.buf, p, work.broken,
                                                    work.log, 0)
        return StepResult(code, nimp, P, ke, mt, 0)
    if kind == READING:
        code, nimp, _, P, ke, mt = reading_contact_step_ref(tr, pairs, work.buf, p,
                                                            work.broken, work.log, 0, work.ws)
        return StepResult(code, nimp, P, ke, mt, 0)
    if kind == PRESTEP:
        code, nimp, _, P, ke, mt, nfall = prestep_contact_step_ref(tr, pairs, work.buf, p,
                                                                   work.broken, work.ws)
        return StepResult(code, nimp, P, ke, mt, nfall)
    # CHECKED: a debug run; the touching pairs and the totals are separate calls here
    return _checked(tables, work.buf, touching_kernel(tables, pairs, work.buf) if len(pairs)
                    else 0, work, p)


def touching(tables, work, pairs):
    """This rank's touching pairs among its `pairs` (rows of tag - 1, in (min, max) order):
    a view of work.buf, in the same order (valid until the next call)."""
    m = touching_ref(_ref(tables, work), pairs, work.buf) if len(pairs) else 0
    return work.buf[:m]


def merged_pairs(parts, n):
    """The touching pairs of all ranks (a list of (m_r, 2) int64 arrays, each in (min, max)
    order) as one array in (min tag, max tag) order, each pair once: what touching gives on
    the candidates of all ranks together (contacts.merge_pair_runs: a merge of the sorted
    parts, 5x faster than np.unique of their keys at 10^4 pairs). n: the number of spheres."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return np.zeros((0, 2), dtype=np.int64)
    if len(parts) == 1:
        return parts[0]
    bounds = np.cumsum([0] + [len(p) for p in parts])
    return merge_pair_runs(np.ascontiguousarray(np.concatenate(parts), dtype=np.int64), bounds)


def resolve(tables, contacts, work, p):
    """The resolution of a step's touching pairs `contacts` ((m, 2), (min tag, max tag)
    order: touching's, or merged_pairs' of all ranks) by the run's kernel. On the touching
    pairs of the same candidates, the same StepResult as step, bit for bit."""
    kind = work.kind
    m = len(contacts)
    if kind == CHECKED:
        return _checked(tables, contacts, m, work, p)
    tr = _ref(tables, work)
    contacts = np.ascontiguousarray(contacts, dtype=np.int64)
    if kind == LITERAL:
        code, nimp, P, ke, mt = resolve_step_ref(tr, contacts, m, p, work.broken, work.log, 0)
        return StepResult(code, nimp, P, ke, mt, 0)
    if kind == READING:
        code, nimp, P, ke, mt = reading_resolve_step_ref(tr, contacts, m, p, work.broken,
                                                         work.log, 0, work.ws)
        return StepResult(code, nimp, P, ke, mt, 0)
    code, nimp, P, ke, mt, nfall = prestep_resolve_step_ref(tr, contacts, m, p, work.broken,
                                                            work.ws)
    return StepResult(code, nimp, P, ke, mt, nfall)


class Share(NamedTuple):
    """What one rank's resolution of its islands gives every other rank (resolve_own): two
    flat buffers (islands.pack_share: status, impacts, counter increments, the rows its
    events wrote, its dL_img terms), and what every rank knows of the step's islands."""
    ints: np.ndarray    # int64
    floats: np.ndarray  # float64
    islands: int        # islands of the step
    largest: int        # contacts of the largest


def divides(tables, work):
    """Can the run's kernel resolve a step divided by islands (resolve_own)? The literal rules
    and the readings but contacts prestep (whose clusters are its own order), not the energy
    check (a debug run) and not under the bookkeeping audit (its running maxima are one
    rank's)."""
    return work.kind in (LITERAL, READING) and tables.audit[AUDIT_ON] == 0.0


def resolve_own(tables, contacts, work, p, rank, nranks):
    """This rank's islands among the step's touching pairs `contacts` (merged_pairs' of all
    ranks, the same on every rank) resolved in their order by the run's kernel (divides must
    hold). Returns its Share; this rank's tables hold its islands' results (apply_shares
    completes them)."""
    tr = _ref(tables, work)
    contacts = np.ascontiguousarray(contacts, dtype=np.int64)
    if work.parent is None:
        n = len(tables.rad)
        work.parent = np.full(n, -1, dtype=INDEX)
        work.label = np.full(n, -1, dtype=INDEX)
    if work.kind == LITERAL:
        got = resolve_own_ref(tr, contacts, len(contacts), nranks, rank, work.parent,
                              work.label, p, work.broken, work.log)
    else:
        got = reading_resolve_own_ref(tr, contacts, len(contacts), nranks, rank, work.parent,
                                      work.label, p, work.broken, work.log, work.ws)
    return Share(*got)


def apply_shares(tables, work, shares, rank):
    """Every other rank's Share (shares: all ranks', in rank order) written into this rank's
    tables: their rows, their counts, and every term of Tables.dL_img added in the order of
    the contacts. Returns the step's StepResult, resolve's bit for bit."""
    tr = _ref(tables, work)
    ioff = np.cumsum([0] + [len(s.ints) for s in shares])
    foff = np.cumsum([0] + [len(s.floats) for s in shares])
    code, nimp, P, ke, mt = apply_shares_ref(tr, np.concatenate([s.ints for s in shares]),
                                             np.concatenate([s.floats for s in shares]),
                                             ioff, foff, rank)
    return StepResult(code, nimp, P, ke, mt, 0)


def resolve_logged(tables, contacts, work, p):
    """The touching pairs `contacts` ((m, 2), (min tag, max tag) order: one or more whole
    islands of the step) resolved in that order by the run's kernel (divides must hold), with
    the change log on (Tables.changes: the rows the events wrote, left for the caller) and the
    contacts' terms of Tables.dL_img booked apart (islands.resolve_logged). Returns (status
    code, impacts, the terms (m, 3))."""
    tr = _ref(tables, work)
    contacts = np.ascontiguousarray(contacts, dtype=np.int64)
    if work.kind == LITERAL:
        return resolve_logged_ref(tr, contacts, len(contacts), p, work.broken, work.log)
    return reading_resolve_logged_ref(tr, contacts, len(contacts), p, work.broken, work.log,
                                      work.ws)


def _checked(tables, contacts, m, work, p):
    """CHECKED: the literal rules one contact at a time, each impact's energy checked."""
    code, nimp = OK, 0
    if m:
        code, nimp = resolve_checked(tables, contacts, m, p, work.broken, work.log,
                                     work.members, work.mark, work.energy, ENERGY_ROUNDOFF)
    if nimp and code == OK:
        P, ke, mt = kinetic_totals(tables)
        return StepResult(code, nimp, P, ke, mt, 0)
    return StepResult(code, nimp, np.zeros(3), 0.0, 0.0, 0)


def _ref(tables, work):
    """work's reference to `tables`: they must be the tables work was made from (a Work is
    made once per run, from the run's tables)."""
    if tables is not work.tables:
        raise ValueError("entry: these tables are not the ones this Work was made from")
    return work.ref


def fly(tables, work, dt, x, tag, image, nlocal):
    """initial_integrate: free flight over dt (s) and the local atoms' x written from the
    unwrapped positions (LAMMPS's x, tag and image, nlocal of them). Returns (bound on the
    distance any sphere moved, m; whether every x written is finite)."""
    return fly_ref(_ref(tables, work), dt, x, tag, image, nlocal)


def apply_image_changes(tables, work, tag, image, nlocal):
    """After a step whose merges re-imaged spheres: their pending image-flag changes
    (Tables.imgdelta) added to the local atoms' flags."""
    apply_image_changes_ref(_ref(tables, work), tag, image, nlocal)


def compiled():
    """Whether numba's cache holds the machine code of the engine's largest kernels, those of
    every path's step (jit.on_disk): False means that the run compiles them (0.45-0.64 GB a
    process more at its peak, measured: lammps/checks.py COMPILE_BYTES)."""
    return on_disk(contact_step_ref, resolve_step_ref, resolve_own_ref, resolve_logged_ref,
                   touching_kernel, near_pairs)


def warm_up(tables, work, p, x=None, tag=None, image=None, path=None):
    """Call the per-step kernels of the run's path once on a two-sphere dummy before the run:
    numba loads their machine code from its cache at the first call (0.1-0.3 s together,
    measured), which would otherwise land in the first step, inside LAMMPS's loop time. The
    run's tables and work are not touched (the dummy has its own Work, of the same kind); x,
    tag, image: LAMMPS's arrays, for the flight's and the image writer's variants (None: not
    loaded). path: which calls the driver's steps make (PATHS), so that only their kernels
    are loaded: each resolver loaded from the cache holds about 20 MB (a process's resident
    size, measured), so loading every path's cost a decomposed np 2 run 64 MB a rank for
    kernels it never calls. None: every path's (a caller that does not say)."""
    paths = PATHS if path is None else (path,)
    if not set(paths) <= set(PATHS):
        raise ValueError(f"warm_up: path {path!r} is not one of {PATHS}")
    d = empty_tables(2, tables.bonds.shape[1], tables.box)
    d.M[:], d.mass[:], d.rad[:], d.Ib[:] = 1.0, 1.0, 1e-9, 1.0
    scratch = Work(d, p, work.kind == CHECKED)
    none = np.zeros((0, 2), dtype=np.int64)
    islands = divides(d, scratch)
    replicated = SERIAL in paths or RANKS in paths
    if replicated and x is not None and tag is not None and image is not None:
        fly(d, scratch, 0.0, x, tag, image, 0)
        apply_image_changes(d, scratch, tag, image, 0)
    if SERIAL in paths:
        step(d, none, scratch, p)  # no pairs: loads the kernel and returns
    if RANKS in paths or (DECOMPOSED in paths and not islands):
        resolve(d, none, scratch, p)  # also a replicated step's whose contacts are none
    if RANKS in paths:
        scratch.reserve(1)
        touching(d, scratch, np.zeros((1, 2), dtype=np.int64))  # a pair within one sphere
    rows = np.zeros((0, 2), dtype=INDEX)  # the decomposed run's pairs: rows, 32-bit
    if scratch.kind == CHECKED and replicated:  # the checked kernels' touching pairs
        touching_kernel(d, none, scratch.buf)
    if DECOMPOSED in paths:  # the rank tables' touching pairs and near-pair list
        touching_kernel(d, rows, rows.copy())
        near_pairs(d, rows, 0.0, rows.copy())
    if scratch.kind == CHECKED:  # step and resolve call their kernels only once pairs touch
        resolve_checked(d, scratch.buf, 0, p, scratch.broken, scratch.log, scratch.members,
                        scratch.mark, scratch.energy, ENERGY_ROUNDOFF)
        kinetic_totals(d)
    if islands and RANKS in paths:  # np > 1 resolves by islands (islands.py): its kernels
        apply_shares(d, scratch, [resolve_own(d, none, scratch, p, 0, 1)], 0)
    if islands and DECOMPOSED in paths:
        resolve_logged(d, none, scratch, p)  # the decomposed engine's islands
    if RANKS in paths or DECOMPOSED in paths:
        merged_pairs([np.array([[0, 1]]), np.array([[0, 1]])], 2)  # the ranks' pairs
    if replicated:  # the replicated paths' near-pair list (of tags)
        near_pairs(d, none, 0.0, none.copy())
    # every path's candidates
    candidate_pairs(np.array([[1.0, 2.0]]), 2)
