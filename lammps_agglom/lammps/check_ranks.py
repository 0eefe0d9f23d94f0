"""The decomposed engine's check in an np > 1 run (AGGLOM_CHECK_DECOMPOSED=1; issue 19,
stage 1): LAMMPS's owned and ghost atoms, its reneighbourings and its candidates handed to
the rank's engine/decomposed.py RankEngine, which runs beside the replicated tables, and its
rows and results compared with theirs each step. post_force calls `step` where every rank
has agreed that the step has no error (its collectives run on every rank), and `compare`
once the replicated tables have resolved the step (local: a difference is this rank's error,
agreed like any other)."""
from __future__ import annotations

import numpy as np

from ..engine import entry
from ..engine.decomposed import RankEngine, differences
from .atoms import owned_and_ghosts
from .lib import pack_alltoall, pack_gather


def image_changes(t):
    """The replicated tables' pending image-flag changes: (tag - 1, (k, 3) changes), sorted."""
    s = np.flatnonzero(np.any(t.imgdelta != 0, axis=1))
    return s, t.imgdelta[s].copy()


def fly(r):
    """initial_integrate: the rank's rows flown as the replicated tables were."""
    if r.decomposed is not None and r.decomposed.rank is not None:
        r.decomposed.fly(r.dt)


def start(lmp, r):
    """post_force, before the replicated tables resolve the step (local): at the run's first
    step the rank's tables from the replicated ones, with LAMMPS's owned and ghost atoms."""
    if r.decomposed is None:
        r.decomposed = RankEngine(r.comm, pack_gather(r.comm), pack_alltoall(r.comm),
                                  entry.Work(r.tables, r.params, r.opts.check_energy),
                                  len(r.tables.rad))
        r.decomposed.start(r.tables, *owned_and_ghosts(lmp))
        r.rebuilt = False


def step(lmp, r, pairs):
    """post_force, every rank (collective): the rank's tables carried through LAMMPS's
    reneighbouring, if it made one since the last step, then the step on them; pairs: this
    rank's candidate pairs of the step (tag - 1). Returns what compare checks."""
    d = r.decomposed
    if r.rebuilt:
        d.reneighbour(*owned_and_ghosts(lmp))
    r.rebuilt = False
    d.work.energy[:] = r.work.energy
    got = d.step(pairs, r.params)
    # the decomposed run's printed totals (the snapshot's way), every step
    return got + (d.printed_totals(),)


def compare(r, got, contacts, res):
    """After the replicated resolution of the step: its bound, touching pairs (contacts,
    merged, tag - 1), impacts (res, its StepResult), its totals (the slot-order sums of every
    rank's live slots gathered on rank 0) and every row the rank holds must be the decomposed
    engine's (got, step's return), bit for bit; the exact totals' difference from the
    slot-order ones is kept. Raises on a difference, naming it."""
    d = r.decomposed
    moved, mine, sub, images, printed, snapshot = got
    want_images, r.images_applied = r.images_applied, None
    if want_images is None:
        want_images = image_changes(r.tables)  # none pending: the step made no image change
    own = np.isin(want_images[0], d.own)
    bad = []
    if not (np.array_equal(np.sort(images[0]), want_images[0][own])
            and np.array_equal(images[1][np.argsort(images[0])], want_images[1][own])):
        bad.append("image-flag changes")
    if moved is not None and moved != r.moved:
        bad.append(f"moved bound {moved!r} != {r.moved!r}")
    want = np.zeros((0, 2), dtype=np.int64) if contacts is None else np.asarray(contacts)
    if not np.array_equal(mine, want):
        bad.append(f"touching pairs ({len(mine)} against {len(want)})")
    if res is not None and sub is not None and (sub.code, sub.impacts) != (res.code, res.impacts):
        bad.append(f"impacts {sub.impacts} against {res.impacts}")
    if res is not None and res.impacts and printed is not None:
        P, ke, mass = printed
        if not (np.array_equal(P, res.P) and ke == res.ke and mass == res.mass):
            bad.append("slot-order totals gathered on rank 0")
        d.printed_checked += 1
    if res is not None and res.impacts:
        # the exact totals kept up to date from the flight's and the sets' changes are the
        # exact sums over every live slot, bit for bit
        inc, full = d.exact_totals(), d.exact
        if not (np.array_equal(inc[0], full[0]) and inc[1:] == full[1:]):
            bad.append("exact totals kept up to date")
    P, ke, mass = snapshot
    if d.impacted and ke - 0.5 * np.dot(P, P) / mass != r.ke:
        bad.append("the kinetic energy as printed (bodies' terms of the last step with impacts)")
    bad += differences(d.rank, r.tables)
    size = r.tables.size
    if not np.array_equal(d.body_sizes(), np.sort(size[size >= 2])):
        bad.append("the bodies' count by size")
    if bad:
        step = r.fix.lmp.extract_global("ntimestep")
        raise RuntimeError(f"decomposed check at step {step}: the rank's tables differ from "
                           f"the replicated ones in {', '.join(bad)}")
    if res is not None and res.impacts:
        d.compare_totals(res.P, res.ke, res.mass)


def perturb(r):
    """The test hook's (AGGLOM_FAULT=decomposed:<rank>:<step>): the velocity of the first
    live slot this rank owns changed by one ulp in its decomposed tables alone."""
    d = r.decomposed
    t, n = d.rank.tables, len(d.rank)
    k = np.flatnonzero(np.isin(d.rank.rows, d.own) & (t.size[:n] > 0))[0]
    t.V[k, 0] = np.nextafter(t.V[k, 0], np.inf)
