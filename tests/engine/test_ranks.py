"""A rank's tables in the decomposed engine (engine/ranks.py; issue 19): the rows of its own
and ghost spheres and the id spheres of their bodies (a body's record only on the ranks that
hold a member). Free flight and the touching test on
them give the replicated tables' values, bit for bit; a step's working set filled from them
(fill_from_ranks) is gather's from the replicated tables, and its rows written back
(RankTables.write) leave each rank's tables as the replicated resolution leaves the
replicated ones, also when the tables are carried from step to step, taking ghosts from their
owners and new bodies' id rows from the set. Over busy steps with merges, splits and bodies
that span the ranks: three "ranks", each owning a slab of the box, with the candidate pairs of
the spheres it owns. No LAMMPS."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lammps_agglom import launch
from lammps_agglom.engine import entry, ranks as rk, state, working
from lammps_agglom.engine.decomposed import differences
from lammps_agglom.engine.contacts import near_pairs, touching
from lammps_agglom.engine.flight import advance
from lammps_agglom.engine.tables import LOG_ON, Tables

from helpers import busy_tables, unused_rows
from test_entry import NSTEPS

RANKS = 3
REBUILD = 10  # steps between the reneighbourings of the carried tables' test
RECORD = ("size", "M", "X", "V", "W", "L", "Ib", "plain")  # a slot's record (bodies' rows)
FRAME = ("Q", "G", "h")  # a body's frame, by slot (pool rows are each tables' own)
FIELDS = rk.SPHERE_VALUES + rk.SPHERE_INDICES + rk.SLOT_VALUES + rk.SLOT_INDICES


def owners(t):
    """The rank that owns each sphere: its slab of the box along x (wrapped)."""
    L = t.box[0]
    return np.minimum((np.mod(t.pos[:, 0], L) / L * RANKS).astype(np.int64), RANKS - 1)


def rank_tables(t, pairs, owner):
    """Each rank's RankTables, the bool over its rows of the spheres it owns, its candidates
    (the near pairs `pairs` whose first sphere it owns: LAMMPS's neighbor list of owned atoms,
    newton on; their other spheres are its ghosts), and the bodies held in part, summed."""
    ranks, owned, cands, partial = [], [], [], 0
    for r in range(RANKS):
        mine = pairs[owner[pairs[:, 0]] == r]
        spheres = np.union1d(np.flatnonzero(owner == r), mine[:, 1])
        partial += len(rk.rank_set(t, spheres)[1])
        ranks.append(rk.RankTables(t, spheres))
        owned.append(owner[ranks[-1].rows] == r)
        cands.append(mine)
    return ranks, owned, cands, partial


def assert_rank_is_replicated(rank, t, where):
    """Every row the rank holds as the replicated tables hold that sphere and slot, and the
    record of every body it holds a member of (engine/decomposed.py differences, which the
    run's check uses too)."""
    bad = differences(rank, t)
    assert not bad, (where, bad)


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
    crossing = held_in_part = elsewhere = 0
    for _ in range(NSTEPS):
        owner = owners(t)
        pairs, _ = step_pairs(t, cand, near)
        tables, _, by_rank, partial = rank_tables(t, pairs, owner)
        held_in_part += partial
        crossing += int((owner[pairs[:, 0]] != owner[pairs[:, 1]]).sum())
        want_moved = advance(t, dt)
        moved = [advance(rank.tables, dt) for rank in tables]
        assert max(moved) == want_moved  # the bound the near-pair lists rely on, reduced
        found = []
        for rank, mine in zip(tables, by_rank):
            rows, w = rank.rows, rank.tables
            n = len(rows)
            assert np.array_equal(w.pos[:n], t.pos[rows])
            bodies = np.flatnonzero(w.size[:n] >= 2)
            slots = rows[bodies]
            # the bodies it holds a member of, and no other
            a = t.agg[rows]
            assert set(slots) == set(a[t.size[a] >= 2])
            elsewhere += int(np.count_nonzero(t.size >= 2)) - len(slots)
            for f in RECORD:
                assert np.array_equal(getattr(w, f)[bodies], getattr(t, f)[slots]), f
            for f in FRAME:
                assert np.array_equal(getattr(w, f)[w.frame[bodies]],
                                      getattr(t, f)[t.frame[slots]]), f
            local = rk.as_rows(mine, rows)
            out = np.zeros_like(local)
            m = touching(w, local, out)
            found.append(rows[out[:m]])
        out = np.zeros_like(pairs)
        want = out[:touching(t, pairs, out)]  # on the candidates the ranks were given
        assert np.array_equal(entry.merged_pairs(found, len(t.rad)), want)
        entry.resolve(t, want.copy(), work, p)  # the replicated step goes on
    assert crossing > 0 and held_in_part > 0  # pairs and bodies spanned the ranks
    assert elsewhere > 0  # and ranks held no record of bodies whose members were elsewhere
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
    """The ranks' own selections (own_members) together are members_of's set, and the set
    filled from the ranks is gather's. whole_up_to 1: every body in the pairs held in part
    (its head encoded, its members elsewhere)."""
    steps = held_in_part = 0
    for _, t, p, work, contacts, spheres, partial, ranks, owned in busy_steps(whole_up_to):
        aggs = t.agg[contacts]
        picks = [rk.own_members(rank, mine, contacts, aggs, t.size[aggs], whole_up_to,
                                np.zeros(0, dtype=np.int64)) for rank, mine in zip(ranks, owned)]
        assert np.array_equal(np.sort(np.concatenate([s for s, _ in picks])), spheres)
        assert all(np.array_equal(held, partial) for _, held in picks)
        want, want_local = working.gather(t, spheres, contacts, partial)
        got, local = rk.fill_from_ranks(ranks, owned, spheres, partial, contacts)
        n = len(spheres)
        assert np.array_equal(local, want_local)
        for f in FIELDS:
            assert np.array_equal(getattr(got, f)[:n], getattr(want, f)[:n]), f
        has = want.frame[:n] >= 0
        assert np.array_equal(got.frame[:n] >= 0, has)
        for f in rk.FRAME_FIELDS:
            assert np.array_equal(getattr(got, f)[got.frame[:n][has]],
                                  getattr(want, f)[want.frame[:n][has]]), f
        steps += 1
        held_in_part += len(partial)
        entry.resolve(t, contacts, work, p)
    assert steps > NSTEPS // 2 and (held_in_part > 0) == (whole_up_to == 1)


def resolve_through_ranks(t, p, work, contacts, spheres, partial, ranks, owned):
    """The step's set filled from the ranks' tables, resolved with its change log on and
    written back into each rank, beside the replicated tables' resolution of the same pairs.
    Returns (impacts, rows the ranks took)."""
    w, local = rk.fill_from_ranks(ranks, owned, spheres, partial, contacts)
    w.changes[LOG_ON] = 1
    got = entry.resolve(w, local, entry.Work(w, p), p)
    want = entry.resolve(t, contacts, work, p)
    assert (got.code, got.impacts) == (want.code, want.impacts)
    return want.impacts, sum(rank.write(w, spheres) for rank in ranks)


def test_the_sets_rows_written_back_leave_each_rank_as_the_replicated_resolution():
    """Every body held whole (a retry would gather again: WorkingSet). A body the set makes
    or names anew (a split, a merge's id) whose id row a rank lacks and a member of which it
    holds is taken by the rank, whole from the set."""
    taken = impacts = 0
    for step, t, p, work, contacts, spheres, partial, ranks, owned in busy_steps(10 ** 9):
        done, took = resolve_through_ranks(t, p, work, contacts, spheres, partial, ranks, owned)
        impacts += done
        taken += took
        for rank in ranks:
            assert_rank_is_replicated(rank, t, step)
    assert impacts > 50 and t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0
    assert taken > 0  # new bodies whose id row a rank did not hold


def test_each_rank_takes_only_the_logged_rows_it_holds_and_ends_as_the_replicated_one():
    """What a set's events wrote goes to a rank only where the rank holds the row, or lacks
    the record of a body that a sphere it holds joined (the decomposed step's results:
    Logged.told to every rank, RankTables.wanted, Logged.packed): each rank written from
    those rows alone is the replicated tables, and ranks take fewer rows than were logged."""
    logged = taken = records = 0
    for step, t, p, work, contacts, spheres, partial, ranks, owned in busy_steps(10 ** 9):
        w, local = rk.fill_from_ranks(ranks, owned, spheres, partial, contacts)
        agg = w.agg.copy()  # the set's aggregates before its events
        w.changes[LOG_ON] = 1
        got = entry.resolve(w, local, entry.Work(w, p), p)
        want = entry.resolve(t, contacts, work, p)
        assert (got.code, got.impacts) == (want.code, want.impacts)
        rows = rk.logged(w, spheres, agg)
        told = rows.told()
        for rank in ranks:
            take = rank.wanted(told)
            spheres_taken, slots_taken, bodies_taken = (told[0][take[0], 0], told[1][take[1]],
                                                        told[2][take[2]])
            assert np.all(rk.as_rows(spheres_taken, rank.rows, rank.index) >= 0)
            assert np.all(rk.as_rows(slots_taken, rank.rows, rank.index) >= 0)
            assert np.all(rk.as_rows(bodies_taken, rank.rows, rank.index) < 0)
            logged += len(told[0]) + len(told[1])
            taken += len(spheres_taken) + len(slots_taken)
            records += rank.write_packed([rows.packed(take)])
            for f in ("count", "dL_img", "audit"):
                getattr(rank.tables, f)[:] = getattr(w, f)
            assert_rank_is_replicated(rank, t, step)
    assert t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0
    assert 0 < taken < logged and records > 0


def aggs_of(ranks, owner, contacts):
    """The aggregates (slots) of the touching pairs' spheres and their sizes, each read on the
    rank that owns the sphere (what the gathered pairs are to carry)."""
    out, size = np.empty_like(contacts), np.empty_like(contacts)
    for r, rank in enumerate(ranks):
        at = owner[contacts] == r
        a = rank.tables.agg[rk.as_rows(contacts[at], rank.rows)]
        out[at], size[at] = rk.as_tags(a, rank.rows), rank.tables.size[a]
    return out, size


def stepped_tables(steps):
    """The busy Qh 6 scene's replicated tables after `steps` resolved steps."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    work = entry.Work(t, p)
    near = np.zeros_like(cand)
    for _ in range(steps):
        _, contacts = step_pairs(t, cand, near)
        advance(t, dt)
        entry.resolve(t, contacts, work, p)
    return t


def members(t):
    """The spheres in bodies of the replicated tables t (count_free_rotations' members)."""
    return int(t.size[t.size >= 2].sum())


def test_a_rank_kept_to_few_spheres_has_a_frame_for_every_body():
    """Kept to a few spheres and many bodies' id spheres (RankTables.keep), a rank's rows are
    mostly bodies' id rows, each with a frame, more than the default frame pool of tables of
    that many rows (half of them) holds. Its tables are then still the replicated ones, every
    frame in the pool (an overrun pool was a write past the arrays' ends in the compiled
    copies). Kept to a few spheres alone, it drops the records of the bodies they are no
    member of, their frames given back to the pool; a ghost taken later (take) brings its
    body's id row."""
    t = stepped_tables(NSTEPS)
    ids = np.flatnonzero(t.size >= 2)
    bodies = len(ids)
    rank = rk.RankTables(t, np.union1d(np.arange(40), ids))
    assert rank.keep(np.union1d(np.arange(2), ids)) > 0
    assert len(rank) == len(np.union1d(np.arange(2), ids))
    assert bodies > len(rank) // 2 + 1  # what the default pool of tables of its rows holds
    assert int(rank.tables.frames[0]) - int(rank.tables.frames[1]) == bodies
    assert int(rank.tables.frames[0]) <= len(rank.tables.Q)
    assert_rank_is_replicated(rank, t, "kept")
    # kept to two spheres: only their bodies' records stay, the others' frames free
    few = np.arange(2)
    rank.keep(few)
    held = np.union1d(few, t.agg[few])
    assert rank.rows.tolist() == held.tolist()
    in_use = int(np.count_nonzero(t.size[held] >= 2))
    assert int(rank.tables.frames[0]) - int(rank.tables.frames[1]) == in_use < bodies
    assert_rank_is_replicated(rank, t, "kept to two")
    # a member of a body whose record it dropped, taken from a rank that holds it
    src = rk.RankTables(t, np.arange(len(t.rad)))
    member = np.flatnonzero((t.size[t.agg] >= 2) & (t.agg != np.arange(len(t.rad)))
                            & ~np.isin(t.agg, held))[0]
    assert rank.take([member], src) == 2
    assert len(rank.lacking_records()) == 0
    assert int(rank.tables.frames[0]) - int(rank.tables.frames[1]) == in_use + 1
    assert_rank_is_replicated(rank, t, "a member taken")


@pytest.mark.parametrize("whole_up_to", [10 ** 9, 1])
def test_rank_tables_carried_over_the_steps_stay_the_replicated_ones(whole_up_to):
    """The ranks' tables made once and carried over the busy steps: each rank owns the
    spheres of its slab at the start (no migration), takes the ghosts its candidates need from
    their owners' tables, flies its rows, finds its touching pairs, and the step is resolved
    through a set that the ranks select and fill (resolve_on_ranks), written back into each;
    the replicated tables resolve the same steps beside them. Every REBUILD steps a
    reneighbouring drops the ghosts no candidate needs (RankTables.keep). whole_up_to 1: every
    body is held in part first, and a try that needs one whole is followed by another."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    work, rank_work = entry.Work(t, p), entry.Work(t, p)  # the replicated run's, the ranks'
    near = np.zeros_like(cand)
    owner = owners(t)
    ranks = [rk.RankTables(t, np.flatnonzero(owner == r)) for r in range(RANKS)]
    first = [len(rank) for rank in ranks]
    ghosts = bodies = impacts = dropped = tries = resolved = 0
    for step in range(NSTEPS):
        pairs, _ = step_pairs(t, cand, near)
        mine = [pairs[owner[pairs[:, 0]] == r] for r in range(RANKS)]
        for r, rank in enumerate(ranks):
            rebuild = step % REBUILD == REBUILD - 1
            need = np.union1d(np.flatnonzero(owner == r), mine[r][:, 1])
            if rebuild:  # a reneighbouring: only the rows still needed
                dropped += rank.keep(need)
                assert_rank_is_replicated(rank, t, (step, r))
            for o in range(RANKS):  # the ghosts this rank lacks, from their owner
                other = mine[r][owner[mine[r][:, 1]] == o, 1]
                ghosts += rank.take(other, ranks[o]) if o != r else 0
            if rebuild:
                assert set(rank.rows) == set(need) | set(t.agg[need])
        want_moved = advance(t, dt)
        assert max(advance(rank.tables, dt) for rank in ranks) == want_moved
        for rank in ranks:  # the skip's count as the replicated flight's
            rk.count_free_rotations(rank.tables, len(t.rad), members(t))
        found = []
        for rank, pr in zip(ranks, mine):
            local = rk.as_rows(pr, rank.rows)
            assert np.all(local >= 0)  # every candidate's spheres on the rank
            out = np.zeros_like(local)
            found.append(rank.rows[out[:touching(rank.tables, local, out)]])
        out = np.zeros_like(pairs)
        contacts = out[:touching(t, pairs, out)].copy()
        assert np.array_equal(entry.merged_pairs(found, len(t.rad)), contacts)
        if len(contacts):
            aggs, sizes = aggs_of(ranks, owner, contacts)
            assert np.array_equal(aggs, t.agg[contacts])
            assert np.array_equal(sizes, t.size[aggs])
            owned = [owner[rank.rows] == r for r, rank in enumerate(ranks)]
            got, n, took, _ = rk.resolve_on_ranks(ranks, owned, contacts, aggs, sizes,
                                                  rank_work, p, whole_up_to)
            want = entry.resolve(t, contacts, work, p)
            assert (got.code, got.impacts) == (want.code, want.impacts)
            impacts += want.impacts
            bodies += took
            tries += n
            resolved += 1
        for r, rank in enumerate(ranks):
            assert_rank_is_replicated(rank, t, (step, r))
    assert impacts > 50 and t.count[state.ADHESIONS] > 0 and t.count[state.SPLITS] > 0
    assert ghosts > 0 and bodies > 0 and dropped > 0  # rows taken of both kinds, and dropped
    assert (tries > resolved) == (whole_up_to == 1)  # tries that needed a body whole
    assert sum(len(rank) for rank in ranks) == sum(first) + ghosts + bodies - dropped


def blank_past(tables, m):
    """Rows m.. of tables' per-row fields as RankTables leaves its unused rows: a free sphere
    at rest, its own aggregate at its row (empty_tables of those rows), holding none (size 0)."""
    blank = unused_rows(tables, m, len(tables.rad) - m)
    return all(np.array_equal(getattr(tables, f)[m:], getattr(blank, f)) for f in rk.ROW_FIELDS)


@pytest.mark.parametrize("blank", [rk.BLANK_ROWS, 5])
def test_keep_in_place_leaves_what_tables_made_again_hold(blank, monkeypatch):
    """RankTables.keep puts the rows kept in tag order within the tables it has (one field's
    copy at a time) while they are not much larger than the rows need; made again (tables
    with far more rows than that), the same rows and the same values. The rows no longer used
    are blank in both (blanked BLANK_ROWS at a time: 5, more than one chunk), the frame pool
    is the same, and the rows are the replicated ones."""
    monkeypatch.setattr(rk, "BLANK_ROWS", blank)
    t = stepped_tables(NSTEPS // 2)
    n = len(t.rad)
    every = rk.RankTables(t, np.arange(n))
    rank = rk.RankTables(t, np.arange(0, n, 2))
    rank.take(np.arange(1, n, 6)[::-1], every)  # ghosts after the ordered rows
    big = rk.RankTables.from_rows(rank.rows.copy(),
                                  rk._grown(state.Tables(*[a.copy() for a in rank.tables]),
                                            8 * len(rank.tables.rad), len(rank.tables.Q)))
    need = np.union1d(np.arange(0, n, 4), np.arange(1, n, 12))
    before, made = rank.tables, big.tables
    assert rank.keep(need) > 0 and big.keep(need) > 0
    assert rank.tables is before and big.tables is not made  # in place; made again
    assert np.array_equal(rank.rows, big.rows) and np.all(np.diff(rank.rows) > 0)
    m = len(rank)
    for f in rk.ROW_FIELDS:
        assert np.array_equal(getattr(rank.tables, f)[:m], getattr(big.tables, f)[:m]), f
    for f in rk.POOL_FIELDS + ("frames",):
        assert np.array_equal(getattr(rank.tables, f), getattr(big.tables, f)), f
    assert blank_past(rank.tables, m) and blank_past(big.tables, m)
    assert_rank_is_replicated(rank, t, "kept in place")


def test_tables_grow_by_the_group_that_lacks_room():
    """RankTables.frame_room grows the frame pool alone (the rows' arrays kept, not copied)
    and _append the rows (the pool's kept where it has room): in both the rows and the
    frames are the replicated tables' still."""
    t = stepped_tables(NSTEPS // 2)
    rank = rk.RankTables(t, np.arange(60))
    before = rank.tables
    pool = len(before.Q)
    rank.frame_room(pool)
    grown = rank.tables
    assert len(grown.Q) > pool and len(grown.rad) == len(before.rad)
    assert all(getattr(grown, f) is getattr(before, f) for f in rk.ROW_FIELDS)
    assert_rank_is_replicated(rank, t, "pool grown")
    more = np.setdiff1d(np.arange(len(t.rad)), rank.rows)[:len(grown.rad)]
    rank.take(more, rk.RankTables(t, np.arange(len(t.rad))))
    assert len(rank.tables.rad) > len(grown.rad)
    assert_rank_is_replicated(rank, t, "rows grown")


def test_tags_are_looked_up_among_rows_in_any_order_as_a_sorted_search_gives_them():
    """as_rows (a compiled bisection within one bucket of the sorted rows, row_index) against
    a plain search of the sorted rows: rows in any order or sorted (sorted_index), one row,
    none, tags outside the rows' range, -1; as_tags undoes it, and _recoded gives the rows
    of encoded indices (-2 - s) in place."""
    def searched(tags, rows):
        order = np.argsort(rows, kind="stable")
        srt = rows[order]
        outside = np.where(tags >= 0, -2 - tags, -1)
        if len(rows) == 0:
            return outside
        k = np.clip(np.searchsorted(srt, tags), 0, len(rows) - 1)
        return np.where((tags >= 0) & (srt[k] == tags), order[k], outside)

    rng = np.random.default_rng(17)
    for trial in range(200):
        n = int(rng.integers(1, 4000))
        rows = rng.choice(n, int(rng.integers(0, n + 1)), replace=False)
        if trial % 5 == 0:
            rows = rows[:1]
        if trial % 2:  # clustered tags: buckets of very unequal fill
            rows = np.unique(np.concatenate([rows[:3], rows[:3] * 0 + n + 7 * rows[:3]]))
        tags = rng.integers(-1, 9 * n + 10, (int(rng.integers(0, 60)), 3))
        want = searched(tags, rows)
        assert np.array_equal(rk.as_rows(tags, rows), want), trial
        srt = np.sort(rows)
        assert np.array_equal(rk.as_rows(tags, srt, rk.sorted_index(srt)),
                              searched(tags, srt)), trial
        assert np.array_equal(rk.as_tags(want, rows), np.where(tags >= 0, tags, -1)), trial
        # _recoded: the encoded indices of spheres that have a row become it, in place
        encoded = np.where(tags >= 0, -2 - tags, -1).astype(np.int32)
        rk._recoded(encoded.reshape(-1), *rk.row_index(rows))
        assert np.array_equal(encoded, want), trial


def test_rows_appended_keep_the_index_row_index_would_make():
    """RankTables._append merges the new tags into the kept row_index (_index_appended)
    instead of sorting every row again: the same three arrays as row_index of all the rows,
    for random splits (none appended, all appended); appending nothing keeps the rows and
    their index themselves."""
    rng = np.random.default_rng(23)
    for trial in range(200):
        n = int(rng.integers(1, 3000))
        rows = rng.permutation(3 * n)[:n]
        k = int(rng.integers(0, n + 1))
        got = rk._index_appended(rk.row_index(rows[:k]), rows[k:], k)
        assert all(np.array_equal(a, b) for a, b in zip(got, rk.row_index(rows))), trial
    t, _, _, _ = busy_tables(Qh=6.0)
    rank = rk.RankTables(t, np.arange(40))
    rows, index = rank.rows, rank.index
    assert len(rank._append(np.zeros(0, dtype=np.int64), 0)) == 0
    assert rank.rows is rows and rank.index is index
    more = np.setdiff1d(np.arange(len(t.rad)), rows)[:7][::-1]
    assert np.array_equal(rank._append(more, 0), np.arange(len(rows), len(rows) + 7))
    assert all(np.array_equal(a, b) for a, b in zip(rank.index, rk.row_index(rank.rows)))


def test_image_changes_are_the_owned_rows_and_every_row_is_cleared():
    """take_image_changes (one compiled pass) against numpy: the rows with an image-flag
    change that `own` marks and their changes, every row's cleared, rows past n untouched."""
    rng = np.random.default_rng(5)
    t, _, _, _ = busy_tables(Qh=6.0)
    n = len(t.rad) - 3
    for trial in range(20):
        t.imgdelta[:] = rng.integers(-1, 2, t.imgdelta.shape) * (rng.random((len(t.rad), 1))
                                                                < 0.2)
        own = rng.random(n) < 0.5
        before = t.imgdelta.copy()
        want = np.flatnonzero(own & np.any(before[:n] != 0, axis=1))
        rows, deltas = rk.take_image_changes(t, own, n)
        assert np.array_equal(rows, want) and np.array_equal(deltas, before[want]), trial
        assert deltas.dtype == before.dtype and not np.any(t.imgdelta[:n])
        assert np.array_equal(t.imgdelta[n:], before[n:])


def test_tables_fields_are_each_in_one_size_group():
    """RankTables grows tables by these groups: every field of Tables in exactly one."""
    groups = rk.ROW_FIELDS + rk.POOL_FIELDS + rk.WHOLE_FIELDS
    assert sorted(groups) == sorted(Tables._fields)
    assert set(rk.WHOLE_FIELDS) == {"count", "dL_img", "box", "mass_unit", "audit", "changes",
                                    "frames"}


# The carried tables across processes: each process holds only its own rank's tables from
# step 0 on; it asks the owners for the ghosts its candidates need (alltoall: what LAMMPS's
# ghost exchange is to bring), flies its rows, finds its touching pairs, gathers all ranks'
# pairs with their spheres' aggregates, and resolves the step through resolve_on_ranks (the
# set's packed rows gathered by Allgatherv, lammps/lib.py pack_gather), or island by island
# (rank_islands.share_pairs, then resolve_by_islands: the islands wholly one rank's resolved
# there, their pairs told to no other rank, the others each by its resolver, the sets' rows
# sent by Alltoallv, pack_alltoall, and the results to the ranks that hold their rows). The candidates and the comparison
# come from the replicated tables, which every process resolves.
MPI_CARRIED = r"""
import json, sys
sys.path[:0] = [sys.argv[1], sys.argv[1] + "/engine"]
import numpy as np
from mpi4py import MPI
import test_ranks as T
from lammps_agglom.engine import entry, rank_islands, ranks as rk, totals, working
from lammps_agglom.engine.contacts import touching
from lammps_agglom.engine.flight import advance
from lammps_agglom.lammps.lib import pack_alltoall, pack_gather
comm = MPI.COMM_WORLD
r, whole_up_to, divided = comm.rank, int(sys.argv[2]), sys.argv[3] == "islands"
islands = crossing = at_home = kept = 0
t, p, cand, dt = T.busy_tables(Qh=6.0)
work, rank_work = entry.Work(t, p), entry.Work(t, p)
near = np.zeros_like(cand)
owner = T.owners(t)
rank = rk.RankTables(t, np.flatnonzero(owner == r))
bodies = np.bincount(t.size[t.size >= 2], minlength=len(t.rad) + 1)
steps = tries = sent = ghosts = impacts = 0
for step in range(T.NSTEPS):
    pairs, _ = T.step_pairs(t, cand, near)
    mine = pairs[owner[pairs[:, 0]] == r]
    need = np.union1d(np.flatnonzero(owner == r), mine[:, 1])
    if step % T.REBUILD == T.REBUILD - 1:
        rank.keep(need)
    # the ghosts this rank lacks, then the id rows it lacks of their bodies, from their owners
    for lacking in (need[rk.as_rows(need, rank.rows) < 0], None):
        if lacking is None:
            lacking = rank.lacking_records()
        asked = comm.alltoall([lacking[owner[lacking] == o] for o in range(comm.size)])
        packs = comm.alltoall([rk.pack_rows(rank, tags) for tags in asked])
        ghosts += rank.take_packed([pk for pk in packs if len(pk[0])])
    assert len(rank.lacking_records()) == 0
    assert comm.allreduce(advance(rank.tables, dt), op=MPI.MAX) == advance(t, dt)
    rk.count_free_rotations(rank.tables, len(t.rad), T.members(t))
    local = rk.as_rows(mine, rank.rows)
    out = np.zeros_like(local)
    found = rank.rows[out[:touching(rank.tables, local, out)]]
    ends = found.ravel()
    a = rank.tables.agg[rk.as_rows(ends, rank.rows)]
    got = comm.allgather((found, np.column_stack([ends, rk.as_tags(a, rank.rows),
                                                  rank.tables.size[a]])))
    contacts = entry.merged_pairs([f for f, _ in got], len(t.rad))
    out = np.zeros_like(pairs)
    assert np.array_equal(contacts, out[:touching(t, pairs, out)]), step
    if len(contacts):
        known = np.vstack([a for _, a in got])
        k = rk.as_rows(contacts, known[:, 0])
        aggs, sizes = known[k, 1], known[k, 2]
        mine_rows = owner[rank.rows] == r
        if divided:
            # the pairs of islands wholly one rank's stay there (share_pairs)
            shared = rank_islands.share_pairs(
                rank, mine_rows, found, got[r][1], 0, comm, True,
                working.whole_limit(rank_work, rank.tables, whole_up_to))
            assert shared.any_pairs and len(shared.contacts) + comm.allreduce(
                len(shared.local.pairs)) == len(contacts)
            # the islands kept are whole islands of the step: every pair of theirs is kept
            whole = rank_islands.Islands(contacts, aggs, sizes, np.zeros(len(contacts), int))
            at = np.searchsorted(rank_islands.pair_keys(contacts),
                                 rank_islands.pair_keys(shared.local.pairs))
            assert np.count_nonzero(np.isin(whole.of_pair, whole.of_pair[at])) == len(at)
            kept += len(at)
            found = rank_islands.resolvers(shared.contacts, shared.finders, len(t.rad))
            res, n, took, b, _, changed, fig = rank_islands.resolve_by_islands(
                rank, mine_rows, shared.contacts, shared.aggs, shared.sizes, found, rank_work,
                p, whole_up_to, comm, pack_alltoall(comm), shared.local)
            islands, crossing = islands + fig.islands, crossing + fig.crossing
            at_home += fig.at_home
            np.add.at(bodies, np.abs(changed), np.sign(changed))
        else:
            res, n, took, b = rk.resolve_on_ranks([rank], [mine_rows], contacts, aggs, sizes,
                                                  rank_work, p, whole_up_to, pack_gather(comm))
        want = entry.resolve(t, contacts, work, p)
        assert (res.code, res.impacts) == (want.code, want.impacts), step
        if divided:  # the bodies changed, told by every resolver: the scene's by size
            by_size = np.bincount(t.size[t.size >= 2], minlength=len(t.rad) + 1)
            assert np.array_equal(bodies, by_size), step
        steps, tries, sent, impacts = steps + 1, tries + n, sent + b, impacts + want.impacts
    T.assert_rank_is_replicated(rank, t, (step, r))
    # the step's totals: each rank's own live slots summed exactly, the sums added over ranks
    own = np.flatnonzero((owner[rank.rows] == r) & (rank.tables.size[:len(rank)] > 0))
    part = totals.partial_totals(rank.tables, own)
    added = np.empty_like(part)
    comm.Allreduce(part, added, op=MPI.SUM)
    want = totals.totals_of(totals.partial_totals(t, np.flatnonzero(t.size > 0)))
    got = totals.totals_of(added)
    assert np.array_equal(got[0], want[0]) and got[1:] == want[1:], step
out = comm.gather(dict(steps=steps, tries=tries, sent=sent, ghosts=ghosts, impacts=impacts,
                       rows=len(rank), islands=islands, crossing=crossing,
                       at_home=at_home, kept=kept))
if r == 0:
    print(json.dumps(out))
"""


@pytest.mark.mpi
@pytest.mark.parametrize("whole_up_to,mode,nranks", [
    (working.WHOLE_UP_TO, "set", RANKS), (1, "set", RANKS),
    (working.WHOLE_UP_TO, "islands", RANKS), (1, "islands", RANKS),
    (working.WHOLE_UP_TO, "islands", RANKS + 1)])
def test_rank_tables_carried_in_separate_processes(tmp_path, whole_up_to, mode, nranks):
    """Under mpirun, one rank a process, each holding only its own rank's tables after step 0:
    every process's tables stay as the replicated resolution leaves them (asserted in each
    process), with the same steps, tries and impacts on every process, and the step's exact
    totals (engine/totals.py) added over the processes are those of the replicated tables.
    whole_up_to 1: the retries are collective rounds that every process takes together. mode
    "set": every process resolves the step's whole set; "islands": each island by its
    resolver (rank_islands), some of them crossing ranks, and the bodies they changed counted
    by size on every process as in the replicated tables. nranks RANKS + 1: one process owns
    no sphere (owners' slabs are RANKS), so that it holds no row."""
    tests = Path(__file__).resolve().parents[1]
    cmd = launch.mpirun([sys.executable, "-c", MPI_CARRIED, tests, whole_up_to, mode], nranks)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=launch.env(),
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(got) == nranks
    assert len({(g["steps"], g["tries"], g["impacts"]) for g in got}) == 1
    assert got[0]["steps"] > NSTEPS // 2 and got[0]["impacts"] > 50
    assert all(g["ghosts"] > 0 and g["sent"] > 0 for g in got[:RANKS])
    assert all(g["ghosts"] == 0 and g["sent"] == 0 for g in got[RANKS:])
    assert (got[0]["tries"] > got[0]["steps"]) == (whole_up_to == 1)
    if mode == "islands":
        assert len({(g["islands"], g["crossing"], g["at_home"]) for g in got}) == 1
        # pairs of islands wholly one rank's that no other rank was told of
        assert sum(g["kept"] for g in got) > 0
        assert got[0]["islands"] > got[0]["steps"] and 0 < got[0]["crossing"] < got[0]["islands"]
        # islands resolved in their resolver's own tables (rank_islands.local_islands) and
        # through sets, in the same steps
        assert 0 < got[0]["at_home"] <= got[0]["islands"] - got[0]["crossing"]
