"""The decomposed engine on the run's path (AGGLOM_DECOMPOSED=1, np > 1; issue 19, stage 1):
each process's engine/decomposed.py RankEngine carries the run, and no rank keeps the
replicated tables after the run's first flight. This module moves LAMMPS's arrays to and
from the rank's engine, and picks the steps whose outputs need the printed totals;
lammps/fix.py calls it from its callbacks, in the same places as the replicated tables'
calls.

    scene_path, start_scene, initial_totals   a new volume scene set up without replicated
                  tables: each rank's engine from its own atoms' free spheres, and the
                  reference totals gathered from them
    start         the first flight of the run, where the set-up built replicated tables (a
                  chain, a restart): the rank's tables from them (LAMMPS's owned and ghost
                  atoms), which are then dropped
    fly           initial_integrate: flight of the rank's rows, local atoms' x written
    step          post_force (collective): reneighbouring, near pairs, the step's resolution
                  through the ranks, its image-flag changes into LAMMPS's flags
    print_totals, refresh_printed   the kinetic energy as printed, where it is printed or
                  the stop test needs it (the exact one elsewhere)
    records       a restart's aggregates' records, gathered on rank 0
    abort         an error inside the step's collectives: one ERROR line, every rank ended
    refuse        what the decomposed run does not do, refused before the run
    final         agglom_finish (collective): the summary's totals and non-finite count
"""
from __future__ import annotations

import os

import numpy as np

from ..engine import entry
from ..engine.decomposed import DECOMPOSED_ENV, DECOMPOSED_RUN_ENV, RankEngine
from ..engine.exchange import add_image_changes
from .atoms import atom_views, owned_and_ghosts
from .lib import AgglomError, comm_of, pack_alltoall, pack_gather, say


def refuse(r):
    """Before the run (every rank): what the decomposed run does not do refused with one
    line: the check beside the replicated tables (there are none to check against). The
    bookkeeping audit runs in its sets (every body held whole) and on its local atoms' image
    flags; the pip path's fix external driver runs it as lmp -in does."""
    if os.environ.get(DECOMPOSED_ENV, "0") == "1":
        raise AgglomError(f"{DECOMPOSED_RUN_ENV}=1 does not run with {DECOMPOSED_ENV}=1 (the "
                          "decomposed engine's check, which compares it with the replicated "
                          "tables it drops): unset one of them")


def scene_path(lmp, r):
    """Does this run's set-up build only each rank's own rows (no replicated tables at any
    point)? A decomposed run at np > 1 of a new volume scene: a chain's bonds and a restart's
    bodies are still built as replicated tables, dropped at the first flight (start)."""
    return (r.decomposed_run and lmp.extract_setting("world_size") > 1
            and r.opts.scene != "chain" and r.resume is None)


def start_scene(lmp, r, own, t):
    """agglom_scene of a new scene (scene_path): the rank's engine from the tables of its own
    atoms only (own: tag - 1, sorted; t: their free spheres, state.free_spheres(rows=own)).
    Its ghosts' rows are asked of their owners at the first flight (r.renew, set by init_run),
    and its Work is the run's, given by init_run."""
    comm = comm_of(lmp)
    d = RankEngine(comm, pack_gather(comm), pack_alltoall(comm), None, r.scene.N_s)
    d.full_totals = False  # the exact totals kept up to date, the printed ones where printed
    d.start_rows(own, t)
    r.decomposed = d
    r.tables = None


def initial_totals(r):
    """init_run of a run whose set-up built no replicated tables (collective): flight.totals'
    five values of every live slot and the angular momentum scale (RankEngine.totals,
    angular_scale: bit for bit the replicated tables' in a new scene), on every rank."""
    d = r.decomposed
    return r.comm.bcast((d.totals(), d.angular_scale()), root=0)


def start(lmp, r):
    """initial_integrate of the run's first step, before the flight (local): the rank's tables
    from the replicated ones, with LAMMPS's owned and ghost atoms; the replicated tables are
    dropped (the scene's radii range is kept for the summary)."""
    t = r.tables
    r.radius_range = (float(t.rad.min()), float(t.rad.max()))
    d = RankEngine(r.comm, pack_gather(r.comm), pack_alltoall(r.comm), r.work, len(t.rad))
    d.full_totals = False  # the exact totals kept up to date, the printed ones where printed
    d.start(t, *owned_and_ghosts(lmp))
    r.decomposed = d
    r.tables = None
    r.rebuilt = False
    r.renew = False


def _local_atoms(lmp, r):
    """LAMMPS's arrays of the local atoms, each one's row (RankEngine.local_rows) and their
    spheres (tag - 1) in increasing order with the local index of each (r.local_order: where
    a step's image-flag changes go), fetched again after a reneighbouring (r.atoms None):
    atoms move in LAMMPS's arrays only then."""
    if r.atoms is None:
        r.atoms = atom_views(lmp)
        tag, nlocal = r.atoms[1], r.atoms[3]
        r.local_rows = r.decomposed.local_rows(tag[:nlocal], tag.dtype)
        # in LAMMPS's own integer types (tagint, int), not 64 bits: 4 MB a rank less at 10^6
        # spheres and np 2
        spheres = tag[:nlocal] - 1
        order = np.argsort(spheres).astype(np.intc)
        r.local_order = (order, spheres[order])


def fly(lmp, r):
    """initial_integrate: the rank's rows flown and its local atoms' x written. Returns
    (bound on the distance its rows moved, m; whether every x written is finite)."""
    d = r.decomposed
    if r.renew:
        # a new `run` command: LAMMPS's setup may have moved atoms between the ranks (collective:
        # every rank flies every step)
        d.reneighbour(*owned_and_ghosts(lmp))
        r.renew = False
        r.atoms = None
    _local_atoms(lmp, r)
    x, _, image, nlocal = r.atoms
    return d.fly_local(r.dt, x, r.local_rows, image, nlocal)


def step(lmp, r):
    """post_force, every rank (collective; every rank agreed that the step has no error): the
    rank's tables carried through LAMMPS's reneighbouring, if it made one since the last step;
    the bound on the distance moved reduced (the near-pair list's drift); this rank's near
    pairs among its candidates; the step resolved through the ranks; the image-flag changes
    of its own spheres into LAMMPS's flags. Returns (touching pairs, tag - 1; the step's
    StepResult with the exact totals; r.ke their kinetic energy, to be replaced by the
    printed one where print_totals needs it)."""
    d = r.decomposed
    if r.rebuilt:
        d.reneighbour(*owned_and_ghosts(lmp))
        r.cand_rows = d.rows_of(r.cand)
        r.cand = None  # read: its rows alone are kept (10 MB a rank at 10^6 spheres, np 2)
        r.atoms = None
        r.rebuilt = False
    _local_atoms(lmp, r)
    moved = d.reduce_moved()
    if moved is not None:
        r.near.moved(moved)
        r.moved = moved
    t = d.rank.tables
    pairs = r.near.pairs(t, r.cand_rows)
    _, contacts, res, images, _ = d.step(pairs, r.params, local=True, left_out=r.near.take())
    if len(images[0]):
        image = r.atoms[2]
        order, spheres = r.local_order
        add_image_changes(image, order[np.searchsorted(spheres, images[0])], images[1])
    if res is None:
        res = entry.StepResult(entry.OK, 0, np.zeros(3), 0.0, 0.0, 0)
    elif res.impacts and res.code == entry.OK:
        # the exact totals (for the finite check and the stop test); the printed ones are
        # gathered only where a value is printed or the stop test needs them (print_totals)
        P, ke, mass = d.exact_totals()
        res = res._replace(P=P, ke=ke, mass=mass)
        r.ke = ke - 0.5 * np.dot(P, P) / mass
        r.printed_stale = True
    return contacts, res


def print_totals(r, step):
    """post_force after step, every rank (collective where it gathers; decided from the step
    and the exact totals, the same on every rank): the kinetic energy as printed
    (RankEngine.printed_totals) taken where the step writes it (a history row, a thermo
    row, a restart, the run's last step) or where the stop test could tell it from the exact
    value: within the slot-order sum's error bound of the threshold, or below it. Elsewhere
    r.ke is the exact value, on the same side of the threshold."""
    if not r.printed_stale:
        return
    opts = r.opts
    printed = ((step - r.step0) % r.hist_every == 0 or step % opts.thermo_every == 0
               or (opts.restart_every and step % opts.restart_every == 0) or step >= r.nsteps)
    if printed or not r.decomposed.above_for_sure(r.scene.Q_k * r.ke0):
        refresh_printed(r)


def refresh_printed(r):
    """Every rank (collective in a decomposed run whose printed totals are stale): r.ke as the
    replicated run prints it."""
    if r.tables is None and r.printed_stale:
        P, ke, mass = r.decomposed.printed_totals()
        r.ke = ke - 0.5 * np.dot(P, P) / mass
        r.printed_stale = False


def abort(r, err):
    """An error inside the step's collectives on this rank: the others may be waiting in one
    already, so its ERROR line is printed here and every rank ends at once (MPI Abort, exit
    1). The files written before stay (the history rows are flushed as written)."""
    say(f"ERROR: {err} (on rank {r.rank}, inside the decomposed engine's step: every rank "
        "ends here)", r)
    r.comm.Abort(1)


def records(r):
    """A restart step, every rank (collective in a decomposed run): every aggregate's record
    on rank 0 (RankEngine.records), None elsewhere and in a replicated run (the snapshot reads
    the tables)."""
    return r.decomposed.records() if r.tables is None else None


def final(r):
    """agglom_finish, every rank (collective in a decomposed run): (flight.totals' five values
    on rank 0, None elsewhere; the non-finite values of the live rigid state); None in a
    replicated run (the summary reads the tables). Every decomposed engine's traffic figures
    are shared first (RankEngine.share_traffic: the summary's bytes and messages a rank)."""
    if r.decomposed is not None:
        r.decomposed.share_traffic()
    if r.tables is not None:
        return None
    refresh_printed(r)
    d = r.decomposed
    return d.totals(), d.nonfinite()
