"""The resolution divided by contact islands (lammps_agglom.engine.islands): the change log
holds every row an event writes (merges of bodies across the periodic boundary, splits by
subtraction and of small bodies, with and without the id moving), and the islands are dealt
whole and the same way on every rank. The whole divided step against one resolution is
tests/engine/test_entry.py (test_islands_resolved_per_rank_are_resolve). No LAMMPS."""
import copy

import numpy as np
import pytest

from lammps_agglom import aggregates as ref
from lammps_agglom.engine import state
from lammps_agglom.engine.flight import advance
from lammps_agglom.engine.islands import (NHEAD, NSLOT_FLOATS, NSLOT_INTS, NSPHERE_FLOATS,
                                          SLOT_FIELDS, SLOT_FLOATS, SLOT_INTS, SPHERE_FIELDS,
                                          SPHERE_FLOATS, SPHERE_INTS, apply_shares,
                                          island_owners, pack_share)
from lammps_agglom.engine.tables import LOG_ON
from lammps_agglom.engine.topology import SPLIT_SMALL, WORK_TOPOLOGY, merge, remove_bond, split
from lammps_agglom.testing import tables_of


def _tree(rng, n, first=0):
    return ref.random_cluster(rng, n, first_id=first, velocity=rng.normal(size=3),
                              omega=rng.normal(size=3) * 3e3)


def _changed(before, after, fields):
    """Indices of the rows that differ in any of fields."""
    rows = set()
    was, now = state.by_slot(before), state.by_slot(after)
    for f in fields:
        a, b = was[f], now[f]
        diff = a != b
        rows |= set(np.flatnonzero(diff.reshape(len(a), -1).any(axis=1)).tolist())
    return rows


WORK = ("scratch", "search", "logged", "sphere_log", "slot_log", "changes")  # not state


def _logged_event(t, event):
    """Run event(t) with the log on, then its Share (pack_share) written into a copy of the
    tables from before (apply_shares): the copy must be t, every field but the work arrays.
    Returns (rows changed, rows logged) for spheres and for slots."""
    before = state.Tables(*[copy.deepcopy(a) for a in t])
    count0 = t.count.copy()
    t.changes[:] = 0
    t.changes[LOG_ON] = 1
    event(t)
    t.changes[LOG_ON] = 0
    spheres = t.sphere_log[:t.changes[0]].copy()
    slots = t.slot_log[:t.changes[1]].copy()
    assert len(set(spheres.tolist())) == len(spheres) and len(set(slots.tolist())) == len(slots)
    assert not before.dL_img.any()  # so the event's term is dL_img itself
    term = t.dL_img.reshape(1, 3).copy()
    ints, floats = pack_share(t, 0, 0, count0, term, np.zeros(1, dtype=np.int64))
    nterm = int(term.any())
    assert len(ints) == NHEAD + len(t.count) + len(spheres) * (8 + t.bonds.shape[1]) \
        + len(slots) * NSLOT_INTS + nterm
    assert len(floats) == len(spheres) * NSPHERE_FLOATS + len(slots) * NSLOT_FLOATS + 3 * nterm
    sent = state.Tables(*[copy.deepcopy(a) for a in before])
    apply_shares(sent, ints, floats, np.array([0, len(ints)]), np.array([0, len(floats)]), 1)
    got, want = state.by_slot(sent), state.by_slot(t)  # frames by slot: rows are per rank
    for f in want:
        if f not in WORK:
            assert np.array_equal(got[f], want[f]), f
    t.logged[spheres] = 0
    t.logged[slots] = 0
    t.changes[:] = 0
    return (_changed(before, t, SPHERE_FIELDS), set(spheres.tolist()),
            _changed(before, t, SLOT_FIELDS), set(slots.tolist()))


def _split_event(rng, n, ncut, isolate_id=False):
    """A tree of n spheres and the event that cuts ncut random bonds and splits it; isolate_id:
    every bond of sphere 0 (the id's sphere) instead, so that the part that stays gives up the
    id and its members are relabelled."""
    agg = _tree(rng, n)
    t = tables_of([agg])
    advance(t, 1e-7)
    bonds = sorted(agg.bonds)
    cut = [bonds[k] for k in rng.choice(len(bonds), ncut, replace=False)]
    if isolate_id:
        cut = [b for b in bonds if 0 in b]
        ncut = len(cut)

    def event(t):
        for i, j in cut:
            remove_bond(t, i, j)
            remove_bond(t, j, i)
        brk = np.array([(min(i, j), max(i, j)) for i, j in cut], dtype=np.int64)
        assert split(t, int(t.agg[0]), brk, len(brk), np.empty(WORK_TOPOLOGY)) == ncut + 1
    return t, event


@pytest.mark.parametrize("isolate_id", [False, True])
@pytest.mark.parametrize("n", [10, 150])
@pytest.mark.parametrize("trial", range(4))
def test_the_log_holds_every_row_a_split_wrote(n, trial, isolate_id):
    """Splits of trees, small (all labelled, SPLIT_SMALL) and large (by subtraction), the id
    staying or leaving with its sphere: every row that changed is logged."""
    assert 10 <= SPLIT_SMALL < 150
    rng = np.random.default_rng(300 + trial)
    t, event = _split_event(rng, n, int(rng.integers(1, 4)), isolate_id)
    sph, sph_log, slots, slot_log = _logged_event(t, event)
    assert sph and slots
    assert sph <= sph_log and slots <= slot_log
    if isolate_id:  # sphere 0 alone keeps slot 0; the rest took a new id
        assert t.size[0] == 1 and t.agg[1:].min() > 0


@pytest.mark.parametrize("shifted", [False, True])
def test_the_log_holds_every_row_a_merge_wrote(shifted):
    """A body merging into a larger one (its spheres re-imaged across the boundary when
    shifted): every row that changed is logged, and the larger body's members are not."""
    rng = np.random.default_rng(5)
    big = _tree(rng, 40, first=0)
    small = ref.place_in_contact(big, _tree(rng, 5, first=40), 17, 40, rng.normal(size=3))
    t = state.tables_from_aggregates([(big, 0, 0.0), (small, 0, 0.0)], 12, [1.0] * 3)
    advance(t, 1e-7)
    A, B = t.agg[0], t.agg[40]
    shift = np.array([1, 0, -1] if shifted else [0, 0, 0], dtype=np.int64)

    def event(t):
        assert merge(t, A, B, 17, 40, shift, np.zeros(3), np.empty(WORK_TOPOLOGY)) == A
    old_tail = int(t.tail[A])
    sph, sph_log, slots, slot_log = _logged_event(t, event)
    assert sph <= sph_log and slots <= slot_log
    # of the larger body only sphere 17 (its new bond) and the old end of its member list
    assert sph_log == set(range(40, 45)) | {17, old_tail}
    assert slot_log == {int(A), int(B)}


def test_the_packing_covers_every_field_an_event_writes():
    """The widths the packing uses are the fields' (SPHERE_INTS .. SLOT_FLOATS): every
    per-sphere and per-slot array of the tables but the constants (rad, mass) and the work
    arrays is sent."""
    t = tables_of([_tree(np.random.default_rng(1), 5)])
    n = len(t.rad)
    # per sphere or per slot: N rows (changes has a fixed length, which can equal N)
    width = {f: (a.size // n) for f, a in state.by_slot(t).items()
             if a.shape[:1] == (n,) and f != "changes"}
    sent = dict(SPHERE_INTS + SPHERE_FLOATS + SLOT_INTS + SLOT_FLOATS)
    sent["bonds"] = t.bonds.shape[1]
    assert set(width) - set(sent) == {"rad", "mass"} | set(WORK) - {"changes"}
    assert all(width[f] == w for f, w in sent.items())
    assert NSPHERE_FLOATS == sum(w for _, w in SPHERE_FLOATS)
    assert NSLOT_INTS == 1 + sum(w for _, w in SLOT_INTS)  # with the slot's index
    assert NSLOT_FLOATS == sum(w for _, w in SLOT_FLOATS)


def test_the_log_is_off_outside_a_divided_resolution():
    rng = np.random.default_rng(9)
    t, event = _split_event(rng, 150, 2)
    event(t)
    assert not t.changes.any() and not t.logged.any()


def _islands_of(agg, contacts):
    """The islands as sets of slots, by brute force (merging sets)."""
    groups = []
    for i, j in contacts:
        g = {int(agg[i]), int(agg[j])}
        hit = [x for x in groups if x & g]
        for x in hit:
            groups.remove(x)
            g |= x
        groups.append(g)
    return groups


@pytest.mark.parametrize("nranks", [1, 2, 3, 8])
def test_islands_go_whole_to_one_rank_each_largest_first(nranks):
    rng = np.random.default_rng(nranks)
    n = 400
    agg = rng.integers(0, 150, n)  # many spheres a slot: islands of several contacts
    pairs = {tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(120)}
    contacts = np.array(sorted(pairs), dtype=np.int64)
    contacts = contacts[agg[contacts[:, 0]] != agg[contacts[:, 1]]]
    m = len(contacts)
    parent, label = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
    owner = np.empty(m, dtype=np.int64)
    nisl, largest = island_owners(agg, contacts, m, nranks, parent, label, owner)
    assert (parent == -1).all() and (label == -1).all()  # the scratch left clean
    groups = _islands_of(agg, contacts)
    assert nisl == len(groups)
    sizes = []
    for g in groups:
        mine = [q for q in range(m) if int(agg[contacts[q, 0]]) in g]
        assert len({int(owner[q]) for q in mine}) == 1  # a whole island on one rank
        sizes.append(len(mine))
    assert largest == max(sizes)
    assert set(owner.tolist()) <= set(range(nranks))
    load = np.bincount(owner, minlength=nranks)
    assert load.max() - load.min() <= largest  # greedy, largest first: within one island
    again = np.empty(m, dtype=np.int64)
    island_owners(agg, contacts, m, nranks, parent, label, again)
    assert np.array_equal(again, owner)  # every rank deals the same
