"""A rank's tables in the decomposed engine (issue 19, stage 1; working.rank_set): the rows of
its own and ghost spheres and of every body's id sphere, gathered from the replicated tables.
Free flight and the touching test on them give the replicated tables' values, bit for bit,
over busy steps with merges, splits and bodies that span the ranks: three "ranks", each
owning a slab of the box, with the candidate pairs of the spheres it owns. No LAMMPS."""
import numpy as np

from lammps_agglom.engine import entry, state, working
from lammps_agglom.engine.contacts import near_pairs, touching
from lammps_agglom.engine.flight import advance

from helpers import busy_tables
from test_entry import NSTEPS

RANKS = 3
RECORD = ("size", "M", "X", "V", "W", "L", "Ib", "plain")  # a slot's record (bodies' rows)
FRAME = ("Q", "G", "h")  # a body's frame, by slot (pool rows are each tables' own)


def owners(t):
    """The rank that owns each sphere: its slab of the box along x (wrapped)."""
    L = t.box[0]
    return np.minimum((np.mod(t.pos[:, 0], L) / L * RANKS).astype(np.int64), RANKS - 1)


def test_flight_and_touching_on_a_ranks_tables_are_the_replicated_ones():
    t, p, cand, dt = busy_tables(Qh=6.0)
    work = entry.Work(t, p)
    work.reserve(len(cand))
    near = np.zeros_like(cand)
    none = np.zeros((0, 2), dtype=np.int64)
    margin = 2.0 * t.rad.max()
    crossing = held_in_part = 0
    for _ in range(NSTEPS):
        owner = owners(t)
        # each rank's candidates: the near pairs whose first sphere it owns (LAMMPS's
        # neighbor list of owned atoms, newton on); its ghosts: their other spheres
        pairs = near[:near_pairs(t, cand, margin, near)].copy()
        by_rank = [pairs[owner[pairs[:, 0]] == r] for r in range(RANKS)]
        crossing += int((owner[pairs[:, 0]] != owner[pairs[:, 1]]).sum())
        tables = []
        for r in range(RANKS):
            rows, partial = working.rank_set(t, np.union1d(np.flatnonzero(owner == r),
                                                           by_rank[r][:, 1]))
            held_in_part += len(partial)
            tables.append((rows, working.gather(t, rows, none, partial)[0]))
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
        want = out[:touching(t, pairs, out)]
        assert np.array_equal(entry.merged_pairs(found, len(t.rad)), want)
        entry.resolve(t, want.copy(), work, p)  # the replicated step goes on
    assert crossing > 0 and held_in_part > 0  # pairs and bodies spanned the ranks
    assert t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0
