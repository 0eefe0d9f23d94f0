"""The resolution through a working set (lammps_agglom.engine.working): a step's touching
pairs resolved on tables that hold only the spheres of the aggregates they join (bodies
above a size only in part, gathered again whole when an event walks them) give
entry.resolve's StepResult and tables, bit for bit, for every kernel, over busy steps with
merges, splits, images and restructuring. No LAMMPS."""
import numpy as np
import pytest

from lammps_agglom.engine import entry, state, working
from lammps_agglom.engine.flight import advance

from helpers import busy_tables
from test_entry import KINDS, NSTEPS, copied, with_reading

WORK = ("scratch", "search", "sphere_log", "slot_log")  # work arrays (any content)


@pytest.mark.parametrize("kind,Qh,whole_up_to",
                         [(k, Qh, working.WHOLE_UP_TO) for k in KINDS for Qh in (2.0, 6.0)]
                         + [(entry.LITERAL, Qh, 1) for Qh in (2.0, 6.0)])
def test_resolution_through_the_working_set_is_resolve(kind, Qh, whole_up_to):
    """whole_up_to 1: every body held in part, so that each event that walks one stops its
    try and the next holds it whole."""
    t, p0, cand, dt = busy_tables(Qh=Qh)
    reading, check = KINDS[kind]
    p = with_reading(p0, reading)
    u = copied(t)
    w_t, w_u = entry.Work(t, p, check), entry.Work(u, p, check)
    w_t.reserve(len(cand))
    sets = working.WorkingSet(whole_up_to)
    nimp, whole, partial = 0, 0, 0
    for _ in range(NSTEPS):
        advance(t, dt)
        advance(u, dt)
        contacts = entry.touching(t, w_t, cand).copy()
        want = entry.resolve(t, contacts, w_t, p)
        if len(contacts):
            whole += len(u.rad)
            partial += len(working.members_of(u, contacts, len(contacts), whole_up_to,
                                              np.zeros(0, dtype=np.int64))[1])
        got = sets.resolve(u, contacts, w_u, p)
        assert (got.code, got.impacts, got.fallbacks) == (want.code, want.impacts,
                                                          want.fallbacks)
        assert np.array_equal(got.P, want.P) and (got.ke, got.mass) == (want.ke, want.mass)
        nimp += want.impacts
        assert (u.scratch == -1).all()  # the map is cleared
    assert nimp > 50 and t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0
    assert np.array_equal(w_t.energy, w_u.energy)
    want_t, got_u = state.by_slot(t), state.by_slot(u)  # frames by slot: rows are each one's
    for f in want_t:
        if f not in WORK:
            assert np.array_equal(want_t[f], got_u[f]), (kind, f)
    assert 0 < sets.held < whole  # the working sets held some spheres, not all
    # every stopped try is counted once, by the event that stopped it
    assert sum(sets.stops.values()) == sets.tries - sets.steps
    if whole_up_to == 1:  # bodies were held in part, and some tries needed one whole
        assert partial > 0 and sets.tries > sets.steps
        if kind == entry.LITERAL and Qh == 6.0:  # busy steps: merges, scans and splits
            assert all(n > 0 for n in sets.stops.values()), sets.stops


def test_indices_outside_the_working_set_round_trip():
    """A stale head of an unused slot that points outside the set comes back unchanged."""
    t, p, cand, dt = busy_tables()
    work = entry.Work(t, p)
    work.reserve(len(cand))
    for _ in range(5):
        advance(t, dt)
        contacts = entry.touching(t, work, cand).copy()
        if len(contacts):
            break
    spheres, _ = working.members_of(t, contacts, len(contacts), len(t.rad),
                                    np.zeros(0, dtype=np.int64))
    outside = np.setdiff1d(np.arange(len(t.rad)), spheres)
    s = int(spheres[0])
    t.size[s], t.head[s], t.tail[s] = 0, int(outside[0]), int(outside[-1])  # as if unused
    before = copied(t)
    w, local = working.gather(t, spheres, contacts)
    assert w.head[0] <= -2 and (local >= 0).all() and (local < len(spheres)).all()
    working.scatter(w, spheres, t)
    for f, a in state.by_slot(before).items():
        assert np.array_equal(a, state.by_slot(t)[f]), f


def test_a_try_that_needs_a_body_held_whole_already_raises(monkeypatch):
    """Each retry holds one more body whole; one that needed a body it held whole already would
    repeat itself for ever: it raises instead. Here members_of forgets the bodies needed whole."""
    real = working.members_of
    monkeypatch.setattr(working, "members_of",
                        lambda t, c, m, up_to, whole: real(t, c, m, up_to, whole[:0]))
    t, p, cand, dt = busy_tables(Qh=6.0)
    work = entry.Work(t, p)
    work.reserve(len(cand))
    sets = working.WorkingSet(1)
    with pytest.raises(RuntimeError, match="held whole already"):
        for _ in range(NSTEPS):
            advance(t, dt)
            sets.resolve(t, entry.touching(t, work, cand).copy(), work, p)


def test_bond_lists_written_back_are_in_tag_order():
    """A sphere of a body held in part keeps partners outside the set (encoded -2 - s), which
    sort before every row: a bond a merge adds by index (topology.insert_bond) can land before
    a partner of a smaller tag. bonds_in_tag_order puts each list in the tables' order again
    before the write-back: by tag, the unused slots last. (The decomposed check of an np 2
    run, tests/lammps/test_decomposed.py, met such a list at its step 185 before it.)"""
    from lammps_agglom.engine.tables import empty_tables
    spheres = np.array([2, 6, 8, 11])  # the set's rows, tag - 1, sorted
    w = empty_tables(4, 4, np.ones(3))
    w.bonds[:] = -1
    # row 1 (sphere 6): partner 9 outside the set, then row 0 (sphere 2) added by a merge
    w.bonds[1, :2], w.nbond[1] = [-2 - 9, 0], 2
    # row 3 (sphere 11): outside partners 30 and 1, and row 2 (sphere 8)
    w.bonds[3, :3], w.nbond[3] = [-2 - 30, -2 - 1, 2], 3
    # row 2 (sphere 8): already in order
    w.bonds[2, :2], w.nbond[2] = [0, 3], 2
    working.bonds_in_tag_order(w, spheres, np.array([1, 2, 3]))
    assert w.bonds[1].tolist() == [0, -2 - 9, -1, -1]          # tags 2, 9
    assert w.bonds[3].tolist() == [-2 - 1, 2, -2 - 30, -1]     # tags 1, 8, 30
    assert w.bonds[2].tolist() == [0, 3, -1, -1]
