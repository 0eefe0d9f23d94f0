"""The step's islands as every rank of the decomposed engine sees them
(lammps_agglom.engine.rank_islands): the resolver of each island and the islands' figures,
from the touching pairs and their aggregates alone. The divided resolution across processes,
against the replicated tables at every step, is tests/engine/test_ranks.py
(test_rank_tables_carried_in_separate_processes, mode "islands"); in LAMMPS runs,
tests/lammps/test_rank_driver.py; the islands a resolver resolves at home, which those
compare with the replicated tables too, are chosen here. No MPI here."""
import numpy as np
import pytest

from lammps_agglom.engine import ranks as rk, state
from lammps_agglom.engine.islands import island_labels, island_owners
from lammps_agglom.engine.rank_islands import Islands, local_islands, resolvers


def test_a_pair_is_resolved_by_the_lowest_rank_that_found_it():
    contacts = np.array([[0, 5], [1, 2], [3, 9], [4, 7]])
    finders = [np.array([[3, 9]]), np.array([[0, 5], [3, 9]]), np.array([[1, 2], [4, 7], [0, 5]])]
    assert resolvers(contacts, finders, 10).tolist() == [1, 2, 0, 2]
    with pytest.raises(RuntimeError, match="no rank found"):
        resolvers(contacts, finders[:2], 10)


def test_island_labels_number_islands_by_their_first_pair():
    agg = np.array([0, 0, 2, 3, 4, 5, 6])  # spheres 0 and 1 one body (slot 0)
    contacts = np.array([[2, 3], [0, 4], [5, 6], [1, 3], [4, 5]])
    parent, label = np.full(7, -1), np.full(7, -1)
    island, pairs, n = island_labels(agg, contacts, len(contacts), parent, label)
    # 2-3 and 0-4 meet through body 0 (spheres 0, 1) and then 5-6 through 4-5: one island
    assert n == 1 and island.tolist() == [0] * 5 and pairs.tolist() == [5]
    assert (parent == -1).all() and (label == -1).all()
    island, pairs, n = island_labels(agg, contacts[:3], 3, parent, label)
    assert n == 3 and island.tolist() == [0, 1, 2] and pairs.tolist() == [1, 1, 1]
    # island_owners deals the same islands
    owner = np.empty(3, dtype=np.int64)
    assert island_owners(agg, contacts[:3], 3, 2, parent, label, owner) == (3, 1)


def test_every_rank_names_the_same_resolvers_and_sizes():
    """Islands from the pairs, their aggregates' slots and sizes (as the gathered pairs carry
    them from their finders) and the finders: each island's resolver is the finder of its
    first pair; its spheres are its aggregates' sizes, each aggregate counted once."""
    contacts = np.array([[0, 1], [2, 6], [3, 4], [6, 7]])
    aggs = np.array([[0, 1], [2, 2], [3, 4], [2, 7]])  # sphere 6 is a member of slot 2
    sizes = np.array([[1, 1], [3, 3], [1, 1], [3, 1]])  # a body of three at slot 2
    isl = Islands(contacts, aggs, sizes, np.array([1, 0, 1, 1]))
    assert isl.nodes.tolist() == [0, 1, 2, 3, 4, 7]
    assert isl.of_pair.tolist() == [0, 1, 2, 1] and isl.resolver.tolist() == [1, 0, 1]
    assert isl.spheres.tolist() == [2, 4, 2] and isl.pairs.tolist() == [1, 2, 1]
    assert isl.resolver_of_slots(np.array([7, 0, 2])).tolist() == [0, 1, 0]


def _body_of_three(rows):
    """A rank's tables of the spheres 0..7 (tag - 1) in the rows `rows`, with one body at slot
    2 of the spheres 2, 5 and 6 (only what local_islands reads: aggregates and sizes)."""
    t = state.free_spheres(np.arange(8.0)[:, None] * np.ones(3), np.full(8, 0.5),
                           np.zeros((8, 3)), None, 2500.0, np.full(3, 100.0), 4)
    rank = rk.RankTables.from_rows(np.asarray(rows), t)
    at = rk.as_rows(np.arange(8), rank.rows)
    t.agg[:8] = at
    t.agg[at[[5, 6]]] = at[2]
    t.size[at[2]], t.size[at[[5, 6]]] = 3, 0
    return rank


@pytest.mark.parametrize("case", ["all", "member elsewhere", "too big", "rows out of order",
                                  "another resolver"])
def test_an_island_is_resolved_at_home_only_where_its_resolver_holds_it_whole_in_tag_order(case):
    """local_islands admits an island of this resolver's whose aggregates are all held whole
    (at most whole_up_to spheres), all their members owned here, and whose members' rows are
    in increasing tag order; the free spheres' island beside it stays at home in every case
    but where another rank resolves it."""
    rows = [0, 1, 2, 3, 4, 6, 5, 7] if case == "rows out of order" else list(range(8))
    rank = _body_of_three(rows)
    mine = np.ones(8, dtype=bool)
    if case == "member elsewhere":
        mine[rk.as_rows([5], rank.rows)[0]] = False
    contacts = np.array([[0, 1], [2, 7]])  # two islands: free spheres 0 and 1, body 2 and 7
    aggs = np.array([[0, 1], [2, 7]])
    found = np.array([0, 1 if case == "another resolver" else 0])
    isl = Islands(contacts, aggs, rank.tables.size[rk.as_rows(aggs, rank.rows)], found)
    local, spheres = local_islands(rank, mine, isl, 0, 2 if case == "too big" else 64)
    want = [True, case == "all"]
    assert local.tolist() == want
    at_home = [[0, 1], [2, 5, 6, 7]]
    assert sorted(rank.rows[spheres].tolist()) == sorted(
        sum((a for a, w in zip(at_home, want) if w), []))


@pytest.mark.parametrize("case", ["all", "member elsewhere", "too big", "rows out of order"])
def test_the_islands_at_home_from_rows_are_the_islands_from_tags(case):
    """Islands.at_home (a finder's own pairs as rows of its tables, nodes met through the rows'
    aggregates, no sort) gives the islands of Islands from the tags, node for node in another
    order, and local_islands the same answer from either."""
    rows = [0, 1, 2, 3, 4, 6, 5, 7] if case == "rows out of order" else list(range(8))
    rank = _body_of_three(rows)
    mine = np.ones(8, dtype=bool)
    if case == "member elsewhere":
        mine[rk.as_rows([5], rank.rows)[0]] = False
    contacts = np.array([[0, 1], [1, 3], [2, 7], [4, 6]])  # free 0, 1, 3; body 2 with 7 and 4
    at = rk.as_rows(contacts, rank.rows)
    aggs = rank.rows[rank.tables.agg[at]]
    whole_up_to = 2 if case == "too big" else 64
    by_tags = Islands(contacts, aggs, rank.tables.size[rk.as_rows(aggs, rank.rows)],
                      np.zeros(len(contacts), dtype=np.int64))
    by_rows = Islands.at_home(rank, at, 0)
    for f in ("of_pair", "pairs", "resolver", "spheres"):
        assert getattr(by_rows, f).tolist() == getattr(by_tags, f).tolist(), f
    assert sorted(zip(by_rows.nodes.tolist(), by_rows.of_node.tolist())) == \
        list(zip(by_tags.nodes.tolist(), by_tags.of_node.tolist()))
    assert by_rows.node_rows.tolist() == rk.as_rows(by_rows.nodes, rank.rows).tolist()
    a = local_islands(rank, mine, by_rows, 0, whole_up_to)
    b = local_islands(rank, mine, by_tags, 0, whole_up_to)
    assert a[0].tolist() == b[0].tolist() and a[1].tolist() == b[1].tolist()
    assert a[0].tolist() == [True, case == "all"]


def test_the_islands_at_home_of_random_bodies_are_the_islands_from_tags():
    """The same over random bodies and pairs (300 spheres in 200 aggregates, rows shuffled)."""
    rng = np.random.default_rng(7)
    n = 300
    rows = rng.permutation(n)
    t = state.free_spheres(np.zeros((n, 3)), np.full(n, 0.5), np.zeros((n, 3)), None, 2500.0,
                           np.full(3, 100.0), 4)
    rank = rk.RankTables.from_rows(rows, t)
    body = rng.integers(0, 200, n)  # sphere -> body; the body's id its smallest sphere
    ids = np.array([np.flatnonzero(body == b).min() if np.any(body == b) else -1
                    for b in range(200)])
    at = rk.as_rows(np.arange(n), rank.rows)
    t.agg[at] = at[ids[body]]
    t.size[at] = 0
    t.size[at[ids[ids >= 0]]] = np.bincount(body, minlength=200)[ids >= 0]
    pairs = np.sort(rng.integers(0, n, (80, 2)), axis=1)
    pairs = np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)
    prow = rk.as_rows(pairs, rank.rows)
    aggs = rank.rows[t.agg[prow]]
    by_tags = Islands(pairs, aggs, t.size[rk.as_rows(aggs, rank.rows)],
                      np.zeros(len(pairs), dtype=np.int64))
    by_rows = Islands.at_home(rank, prow, 0)
    assert np.all(t.scratch == -1)  # the tables' scratch, its labels, left as it found it
    assert len(by_tags.resolver) > 5  # several islands
    for f in ("of_pair", "pairs", "spheres"):
        assert getattr(by_rows, f).tolist() == getattr(by_tags, f).tolist(), f
    assert sorted(zip(by_rows.nodes.tolist(), by_rows.of_node.tolist())) == \
        list(zip(by_tags.nodes.tolist(), by_tags.of_node.tolist()))
