"""A rank's tables in the decomposed engine (issue 19, stage 1; working.rank_set): the rows of
its own and ghost spheres and of every body's id sphere, gathered from the replicated tables.
Free flight and the touching test on them give the replicated tables' values, bit for bit;
a step's working set filled from them (working.fill_from_ranks) is gather's from the
replicated tables, and its rows written back (working.scatter_to_rank) leave each rank's
tables as the replicated resolution leaves the replicated ones. Over busy steps with merges,
splits and bodies that span the ranks: three "ranks", each owning a slab of the box, with the
candidate pairs of the spheres it owns. No LAMMPS."""
import numpy as np
import pytest

from lammps_agglom.engine import entry, state, working
from lammps_agglom.engine.contacts import near_pairs, touching
from lammps_agglom.engine.flight import advance
from lammps_agglom.engine.tables import LOG_ON

from helpers import busy_tables
from test_entry import NSTEPS

RANKS = 3
RECORD = ("size", "M", "X", "V", "W", "L", "Ib", "plain")  # a slot's record (bodies' rows)
FRAME = ("Q", "G", "h")  # a body's frame, by slot (pool rows are each tables' own)
FIELDS = (working.SPHERE_VALUES + working.SPHERE_INDICES + working.SLOT_VALUES
          + working.SLOT_INDICES)


def owners(t):
    """The rank that owns each sphere: its slab of the box along x (wrapped)."""
    L = t.box[0]
    return np.minimum((np.mod(t.pos[:, 0], L) / L * RANKS).astype(np.int64), RANKS - 1)


def rank_tables(t, pairs, owner):
    """Each rank's (rows, tables), the bool over its rows of the spheres it owns, and its
    candidates: the near pairs `pairs` whose first sphere it owns (LAMMPS's neighbor list of
    owned atoms, newton on), whose other spheres are its ghosts."""
    none = np.zeros((0, 2), dtype=np.int64)
    ranks, owned, cands, partial = [], [], [], 0
    for r in range(RANKS):
        mine = pairs[owner[pairs[:, 0]] == r]
        rows, part = working.rank_set(t, np.union1d(np.flatnonzero(owner == r), mine[:, 1]))
        partial += len(part)
        ranks.append((rows, working.gather(t, rows, none, part)[0]))
        owned.append(owner[rows] == r)
        cands.append(mine)
    return ranks, owned, cands, partial


def step_pairs(t, cand, near):
    """The near pairs of the replicated tables (a rank's candidates are among them) and
    their touching pairs."""
    pairs = near[:near_pairs(t, cand, 2.0 * t.rad.max(), near)].copy()
    out = np.zeros_like(pairs)
    return pairs, out[:touching(t, pairs, out)].copy()


def test_flight_and_touching_on_a_ranks_tables_are_the_replicated_ones():
    t, p, cand, dt = busy_tables(Qh=6.0)
    work = entry.Work(t, p)
    work.reserve(len(cand))
    near = np.zeros_like(cand)
    crossing = held_in_part = 0
    for _ in range(NSTEPS):
        owner = owners(t)
        pairs, _ = step_pairs(t, cand, near)
        tables, _, by_rank, partial = rank_tables(t, pairs, owner)
        held_in_part += partial
        crossing += int((owner[pairs[:, 0]] != owner[pairs[:, 1]]).sum())
        want_moved = advance(t, dt)
        moved = [advance(w, dt) for _, w in tables]
        assert max(moved) == want_moved  # the bound the near-pair lists rely on, reduced
        found = []
        for (rows, w), mine in zip(tables, by_rank):
            n = len(rows)
            assert np.array_equal(w.pos[:n], t.pos[rows])
            bodies = np.flatnonzero(w.size[:n] >= 2)
            slots = rows[bodies]
            assert set(slots) == set(np.flatnonzero(t.size >= 2))  # every body, replicated
            for f in RECORD:
                assert np.array_equal(getattr(w, f)[bodies], getattr(t, f)[slots]), f
            for f in FRAME:
                assert np.array_equal(getattr(w, f)[w.frame[bodies]],
                                      getattr(t, f)[t.frame[slots]]), f
            local = np.searchsorted(rows, mine)
            out = np.zeros_like(local)
            m = touching(w, local, out)
            found.append(rows[out[:m]])
        out = np.zeros_like(pairs)
        want = out[:touching(t, pairs, out)]  # on the candidates the ranks were given
        assert np.array_equal(entry.merged_pairs(found, len(t.rad)), want)
        entry.resolve(t, want.copy(), work, p)  # the replicated step goes on
    assert crossing > 0 and held_in_part > 0  # pairs and bodies spanned the ranks
    assert t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0


def busy_steps(whole_up_to):
    """The busy steps with touching pairs, one after another: (step, tables, parameters, Work,
    touching pairs, the working set (members_of: spheres, bodies held in part), rank_tables'
    ranks and owned). The caller resolves each step on the replicated tables."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    work = entry.Work(t, p)
    near = np.zeros_like(cand)
    for step in range(NSTEPS):
        advance(t, dt)
        pairs, contacts = step_pairs(t, cand, near)
        if len(contacts):
            spheres, partial = working.members_of(t, contacts, len(contacts), whole_up_to,
                                                  np.zeros(0, dtype=np.int64))
            ranks, owned, _, _ = rank_tables(t, pairs, owners(t))
            yield step, t, p, work, contacts, spheres, partial, ranks, owned


@pytest.mark.parametrize("whole_up_to", [working.WHOLE_UP_TO, 1])
def test_the_set_filled_from_the_ranks_is_gathers(whole_up_to):
    """whole_up_to 1: every body in the pairs held in part (its head encoded, its members
    elsewhere)."""
    steps = held_in_part = 0
    for _, t, p, work, contacts, spheres, partial, ranks, owned in busy_steps(whole_up_to):
        want, want_local = working.gather(t, spheres, contacts, partial)
        got, local = working.fill_from_ranks(ranks, owned, spheres, partial, contacts)
        n = len(spheres)
        assert np.array_equal(local, want_local)
        for f in FIELDS:
            assert np.array_equal(getattr(got, f)[:n], getattr(want, f)[:n]), f
        has = want.frame[:n] >= 0
        assert np.array_equal(got.frame[:n] >= 0, has)
        for f in working.FRAME_FIELDS:
            assert np.array_equal(getattr(got, f)[got.frame[:n][has]],
                                  getattr(want, f)[want.frame[:n][has]]), f
        steps += 1
        held_in_part += len(partial)
        entry.resolve(t, contacts, work, p)
    assert steps > NSTEPS // 2 and (held_in_part > 0) == (whole_up_to == 1)


def test_the_sets_rows_written_back_leave_each_rank_as_the_replicated_resolution():
    """Every body held whole (a retry would gather again: WorkingSet). New bodies whose id
    sphere a rank does not hold are counted: their rows are what a rank's rows must take."""
    lacking = impacts = 0
    for step, t, p, work, contacts, spheres, partial, ranks, owned in busy_steps(10 ** 9):
        w, local = working.fill_from_ranks(ranks, owned, spheres, partial, contacts)
        w.changes[LOG_ON] = 1
        got = entry.resolve(w, local, entry.Work(w, p), p)
        want = entry.resolve(t, contacts, work, p)
        assert (got.code, got.impacts) == (want.code, want.impacts)
        impacts += want.impacts
        for rows, r in ranks:
            lacking += len(working.scatter_to_rank(w, spheres, rows, r))
            n = len(rows)
            for f in working.SPHERE_VALUES:
                assert np.array_equal(getattr(r, f)[:n], getattr(t, f)[rows]), (step, f)
            for f in working.SPHERE_INDICES:
                assert np.array_equal(working.as_tags(getattr(r, f)[:n], rows),
                                      getattr(t, f)[rows]), (step, f)
            live = t.size[rows] > 0  # the slots in use (an unused slot's fields are not read)
            for f in working.SLOT_VALUES:
                assert np.array_equal(getattr(r, f)[:n][live], getattr(t, f)[rows][live]), f
            for f in working.SLOT_INDICES:
                assert np.array_equal(working.as_tags(getattr(r, f)[:n], rows)[live],
                                      getattr(t, f)[rows][live]), (step, f)
            bodies = np.flatnonzero(t.size[rows] >= 2)
            for f in working.FRAME_FIELDS:  # a plain frame keeps Q alone (Tables.plain)
                b = bodies if f == "Q" else bodies[~t.plain[rows[bodies]]]
                assert np.array_equal(getattr(r, f)[r.frame[b]],
                                      getattr(t, f)[t.frame[rows[b]]]), (step, f)
    assert impacts > 50 and t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0
    assert lacking > 0  # new bodies whose record a rank could not take
