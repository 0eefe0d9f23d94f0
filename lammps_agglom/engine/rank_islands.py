"""A decomposed step's resolution divided among the ranks by contact islands (issue 19, stage 2;
docs/engine.md, "Islands across ranks").

An island is a connected component of the graph whose nodes are the aggregates at the start of
the step and whose edges are the step's touching pairs (engine/islands.py): islands touch
disjoint state, so resolving each island's pairs in their (min tag, max tag) order on whichever
rank gives the floating-point operations of the one global sequence (docs/model.md section 6).
Here each island is resolved by one rank, its resolver: the lowest rank that found its first
pair (an island wholly on one rank is found there alone, so it is resolved where its spheres
are). The pairs of the islands that a rank holds and owns wholly stay there (share_pairs);
every rank knows every other pair and its aggregates (gathered), so every rank labels the
other islands and names their resolvers alike, with no further message.

    share_pairs        the step's pairs that every rank must know gathered, and the rank's
                       own islands (LocalIslands) kept
    resolvers          each shared island's resolver, from the ranks that found each pair
    resolve_by_islands the step's islands resolved by their resolvers, and what they wrote
                       sent to the ranks that hold it
    local_islands      the islands a rank can resolve at home, in its own tables

A step, for every rank (each arrow one collective):
  0. (share_pairs) the pairs with an end the rank does not own -> an allgather; the
     islands of its other pairs that it can resolve at home (local_islands: every aggregate
     held whole, every member its own, their rows in tag order) and that no gathered pair
     names an aggregate of are kept; the pairs of the rest -> an allgather. The islands kept
     are resolved in the rank's own tables by the same kernel, in their pairs' order: what a
     set of the same rows would do, bit for bit, with no row copied but the logged ones. No
     other rank owns a row of them or knows their pairs; the shared islands go through sets:
  1. the spheres of each island's working set that the rank owns (ranks.own_members, as the
     stage 1 set) packed for the island's resolver -> an alltoallv (`exchange`: the row
     counts, then one buffer of words);
  2. each resolver makes one working set of its islands from what it got and resolves their
     pairs in their order (entry.resolve_logged: the rows written logged, each pair's term of
     Tables.dL_img booked apart), and keeps what its events wrote (ranks.logged: the logged
     spheres' and slots' rows, and the whole rows of the bodies a rank may lack) -> one
     allgather of each rank's ask (the slot a try needed whole: a body held in part that an
     event must walk) or, where it asks nothing, its head: status, impacts, counter
     increments, dL_img terms (keyed by their pairs' tags: pair_keys), the change of
     the exact totals, the bodies changed, and the tags of the rows it logged, its sets' and
     its islands' at home (Logged.told). A resolver that asked makes its set again with the
     body whole, and steps 1-2 repeat for the resolvers that asked: the ranks send only the
     rows those sets lack (a stopped try writes nothing), and the set is made from every
     try's;
  3. when none asks: each rank names, of every other resolver's rows told, those it takes
     (RankTables.wanted: the rows it holds, and the records it lacks of bodies a sphere it
     holds joined; their places in the tags told) -> an alltoallv; each resolver packs for each rank those rows alone
     (Logged.packed) -> an alltoallv (both skipped where no rank logged a row).
Every rank then writes the rows it took, and a resolver those of its set that it holds
(RankTables.write_packed), adds the counter increments, and adds every term to Tables.dL_img
in the order of their pairs (pair_keys: a rank does not know the places of the pairs kept
elsewhere): the state of one rank resolving every pair, bit for bit, on every row a rank
holds. A row goes only to the ranks that hold it (or, a body's record, that hold a
member of it), and every rank reads only the tags of the others' logged rows.

Only the kernels entry.divides admits are divided (the literal rules and the readings but
contacts prestep; not the energy check or the bookkeeping audit); the others resolve the whole
set on every rank (ranks.resolve_on_ranks), and share_pairs then gathers every pair.
"""
from functools import reduce
from typing import NamedTuple

import numpy as np

from . import totals as exact
from .jit import kernel
from .islands import island_labels
from .ranks import (as_rows, as_tags, body_change, logged, nothing_logged, own_members,
                    owned_members, pack_rows, packed_bytes, set_from_packed)
from .working import bonds_in_tag_order, whole_limit


def resolvers(contacts, finders, n_spheres):
    """The lowest rank that found each of the step's touching pairs: contacts (m, 2), tag - 1,
    in (min tag, max tag) order (entry.merged_pairs of every rank's); finders: each rank's
    own pairs, in rank order (every pair of contacts is among them)."""
    keys = contacts[:, 0] * np.int64(n_spheres) + contacts[:, 1]
    found = np.full(len(contacts), -1, dtype=np.int64)
    for q in range(len(finders) - 1, -1, -1):  # the lowest rank last: it stays
        f = np.asarray(finders[q], dtype=np.int64).reshape(-1, 2)
        if len(f):
            found[np.searchsorted(keys, f[:, 0] * np.int64(n_spheres) + f[:, 1])] = q
    if np.any(found < 0):
        raise RuntimeError("rank_islands: a touching pair no rank found")
    return found


class Islands:
    """The step's islands as every rank sees them: nodes (the aggregates' slots, tag - 1,
    sorted), island of each node and of each pair, each island's resolver, pairs and
    spheres (its aggregates' sizes at the start of the step, `sizes`: those of `aggs`, which
    the gathered pairs carry from the ranks that found them)."""

    def __init__(self, contacts, aggs, sizes, found):
        m = len(contacts)
        self.nodes, at, inv = np.unique(np.asarray(aggs, dtype=np.int64), return_index=True,
                                        return_inverse=True)
        nn = len(self.nodes)
        pairs = inv.reshape(m, 2).astype(np.int64)
        scratch = np.full(nn, -1, dtype=np.int64)
        self.of_pair, self.pairs, n = island_labels(np.arange(nn, dtype=np.int64), pairs, m,
                                                    scratch, scratch.copy())
        self.of_node = np.empty(nn, dtype=np.int64)
        self.of_node[pairs[:, 0]] = self.of_pair
        self.of_node[pairs[:, 1]] = self.of_pair
        # islands are numbered in the order of their first pairs (island_labels), so island
        # k's first pair is where the running largest label reaches k: no sort
        first = np.flatnonzero(np.diff(np.maximum.accumulate(self.of_pair), prepend=-1) > 0)
        self.resolver = found[first]
        size = np.asarray(sizes).ravel()[at]
        self.spheres = np.bincount(self.of_node, weights=size, minlength=n).astype(np.int64)
        self.node_rows = None  # the nodes' rows in a rank's tables: Islands.at_home's alone

    @classmethod
    def at_home(cls, rank, rows, me):
        """The islands of this rank's (me) touching pairs `rows` ((k, 2), rows of its tables,
        (min tag, max tag) order), every one resolved by it, from its own tables: the nodes
        found through the rows' aggregates (_row_islands, scratch indexed by row: no sort),
        in the order first met; node_rows their rows. The same islands, pairs and spheres as
        Islands(tags, aggregates, sizes, [me] * k), node for node but in another order (which
        local_islands, the one reader, does not depend on); resolver_of_slots is not for
        them (nodes unsorted)."""
        t = rank.tables
        n = len(t.agg)
        self = cls.__new__(cls)
        rows = np.ascontiguousarray(rows, dtype=np.int64).reshape(-1, 2)
        if np.any(t.agg[rows] < 0):  # the finder holds every record it holds a member of
            raise RuntimeError("rank_islands: a pair's sphere whose body's record the rank "
                               "lacks")
        # the union-find's parents in a row array of the tables' index type, the labels in
        # the tables' own scratch (-1 between uses): a step allocated 16 B a row before
        self.of_pair, self.pairs, nisl, self.node_rows, self.of_node = _row_islands(
            t.agg, rows, len(rows), np.full(n, -1, dtype=t.scratch.dtype), t.scratch)
        self.nodes = rank.rows[self.node_rows]
        self.resolver = np.full(nisl, me, dtype=np.int64)
        self.spheres = np.bincount(self.of_node, weights=t.size[self.node_rows],
                                   minlength=nisl).astype(np.int64)
        return self

    def resolver_of_slots(self, slots):
        """The resolver of the island of each of `slots` (nodes, tag - 1)."""
        return self.resolver[self.of_node[np.searchsorted(self.nodes, slots)]]


@kernel
def _row_islands(agg, pairs, m, parent, label):
    """island_labels of pairs[:m] (rows; agg: each row's aggregate row) and their nodes, the
    aggregates' rows in the order first met, with the island of each. parent and label:
    scratch indexed by row, -1 on entry and on exit. Returns (island of each pair, pairs of
    each island, islands, nodes, island of each node)."""
    island, npairs, nisl = island_labels(agg, pairs, m, parent, label)
    nodes = np.empty(2 * m, dtype=np.int64)
    of_node = np.empty(2 * m, dtype=np.int64)
    nn = 0
    for q in range(m):
        for e in range(2):
            a = agg[pairs[q, e]]
            if label[a] < 0:
                label[a] = nn
                nodes[nn] = a
                of_node[nn] = island[q]
                nn += 1
    for k in range(nn):
        label[nodes[k]] = -1
    return island, npairs, nisl, nodes[:nn], of_node[:nn]


def pair_keys(pairs):
    """One int64 a pair ((k, 2), tag - 1 < 2^31), increasing in (min tag, max tag) order:
    the order of the step's pairs, which dL_img's terms are added in."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return (pairs[:, 0] << 32) | pairs[:, 1]


class LocalIslands(NamedTuple):
    """The islands a rank resolves at home whose pairs no other rank is told of (share_pairs):
    their touching pairs (tag - 1, (min tag, max tag) order) and the same pairs as rows of the
    rank's tables (the finder's: no lookup again), their spheres' rows, how many, and the
    largest one's spheres and pairs."""
    pairs: np.ndarray
    rows: np.ndarray
    spheres: np.ndarray
    islands: int
    largest_spheres: int
    largest_pairs: int


def no_local_islands():
    """LocalIslands of none (a rank that kept no pair)."""
    e = np.zeros(0, dtype=np.int64)
    return LocalIslands(np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2), dtype=np.int64), e,
                        0, 0, 0)


class SharedPairs(NamedTuple):
    """What share_pairs gives every rank: the step's pairs that are not in any rank's local
    islands (contacts, tag - 1, merged), their spheres' aggregates and sizes, each rank's
    part of them (in rank order: resolvers' finders), the rank's own LocalIslands, whether
    any rank found a touching pair, the candidates every rank's near-pair list left out
    (summed), and the bytes and sends this rank's gathers cost it."""
    contacts: np.ndarray
    aggs: np.ndarray
    sizes: np.ndarray
    finders: list
    local: LocalIslands
    any_pairs: bool
    left_out: int
    bytes_sent: int
    messages_sent: int


def share_pairs(rank, mine, found, known, left_out, comm, divided, whole_up_to, at=None):
    """(collective) The step's touching pairs that every rank must know, gathered; the rest
    kept where they were found. found: this rank's touching pairs (tag - 1, (min tag, max
    tag) order); known: each of their ends' (tag - 1, aggregate tag - 1, aggregate's size),
    (2 m, 3), read here (the finder holds every body's record it holds a member of); mine:
    the bool over the rank's rows of the spheres it owns; divided: the step is resolved by
    islands (else every pair is shared: every rank resolves the whole set).
      1. each rank sends every rank its pairs with an end it does not own (a ghost), their
         ends' rows of known, and how many it kept -> one allgather;
      2. each rank labels the islands of the pairs it kept (both ends its own) and keeps
         those it can resolve at home (local_islands: every aggregate owned whole and held
         whole, rows in tag order) that no pair of step 1 names an aggregate of; the pairs of
         the others -> one allgather (skipped where no rank kept a pair).
    An island kept is a whole island of the step: a pair of another rank that touched one of
    its aggregates would have an end that rank does not own (every member is this rank's),
    so would be sent in step 1 and name it; a pair of this rank's own that did is either of
    step 1 too or, both ends its own, in the same island. So every other island's pairs are
    all shared, and every rank labels those alike, with their resolvers (the lowest rank
    that found their first pair) as if every pair had been gathered. at: the rows of found's
    ends in the rank's tables, where the caller has them (else looked up)."""
    from .entry import merged_pairs
    nranks, me = comm.size, comm.rank
    found = np.asarray(found, dtype=np.int64).reshape(-1, 2)
    m = len(found)
    ends = known.reshape(m, 2, 3)
    if divided:
        j = as_rows(found, rank.rows, rank.index) if at is None else at.reshape(m, 2)
        inner = mine[j[:, 0]] & mine[j[:, 1]]
    else:
        inner = np.zeros(m, dtype=np.bool_)
    outer = ~inner
    first = comm.allgather((found[outer], ends[outer].reshape(-1, 3), int(left_out),
                            int(np.count_nonzero(inner))))
    sent = (found[outer].nbytes + ends[outer].nbytes) * (nranks - 1)
    told = nranks - 1 if np.any(outer) else 0
    kept = [n for _, _, _, n in first]
    local = no_local_islands()
    parts = [f for f, _, _, _ in first]
    rows = [k for _, k, _, _ in first]
    if any(kept):
        named = np.unique(np.concatenate([k[:, 1] for k in rows]))
        promoted = inner.copy()
        if np.any(inner):
            local, keep = _keep_local(rank, mine, found[inner], j[inner], named, me,
                                      whole_up_to)
            promoted[np.flatnonzero(inner)[keep]] = False
        second = comm.allgather((found[promoted], ends[promoted].reshape(-1, 3)))
        sent += (found[promoted].nbytes + ends[promoted].nbytes) * (nranks - 1)
        told += nranks - 1 if np.any(promoted) else 0
        # each rank's part: its pairs of both gathers, in (min tag, max tag) order again
        parts = [merged_pairs([f, g], 0) for f, (g, _) in zip(parts, second)]
        rows += [k for _, k in second]
    contacts = merged_pairs(parts, 0)
    every = np.vstack(rows)  # a part for every rank
    k = as_rows(contacts, every[:, 0])
    return SharedPairs(contacts, every[k, 1], every[k, 2], parts, local,
                       bool(len(contacts) or any(kept)), sum(n for _, _, n, _ in first),
                       int(sent), int(told))


def _keep_local(rank, mine, pairs, rows, named, me, whole_up_to):
    """Of this rank's touching pairs with both ends its own (pairs; rows: the same as rows of
    its tables), those of the islands it resolves at home without telling another rank
    (share_pairs' step 2): local_islands' islands of them whose aggregates no shared pair
    names (`named`, tag - 1). Returns (LocalIslands, bool over the pairs kept)."""
    isl = Islands.at_home(rank, rows, me)
    elsewhere = np.zeros(len(isl.resolver), dtype=np.bool_)
    elsewhere[isl.of_node[np.isin(isl.nodes, named)]] = True
    ok, spheres = local_islands(rank, mine, isl, me, whole_up_to, elsewhere)
    keep = ok[isl.of_pair]
    return LocalIslands(
        pairs[keep], rows[keep], spheres, int(np.count_nonzero(ok)),
        int(isl.spheres[ok].max()) if np.any(ok) else 0,
        int(isl.pairs[ok].max()) if np.any(ok) else 0), keep


def resolve_by_islands(rank, mine, contacts, aggs, sizes, found, work, p, whole_up_to, comm,
                       exchange, local):
    """The step's touching pairs `contacts` (tag - 1, merged, the same on every rank; aggs:
    their spheres' aggregates, slots, and sizes theirs; found: resolvers') resolved island by
    island, each by its resolver through a set, and this rank's LocalIslands `local`
    (share_pairs: their pairs are not among contacts) in its own tables, and
    written into this rank's tables `rank` (the module's docstring; mine: the bool over its
    rows of the spheres it owns; work: the run's entry.Work, whose kind entry.divides
    admits; whole_up_to as WorkingSet's). exchange: the packs' alltoallv (lammps/lib.py
    pack_alltoall). Collective: a try is the alltoallv's two calls (row counts, words; none
    where no island is shared) and one allgather (asks or heads); then the results' two
    alltoallvs (the rows each rank takes, the rows), two calls each.
    Returns (the step's StepResult, its totals aside: the first status code not OK in rank
    order, or OK, and the impacts of all; tries, the largest number of any resolver; rows
    this rank took; bytes it packed over the tries; the change of the exact totals of the
    live slots, totals.limbs_of's limbs summed over the resolvers, None where a term is not
    finite; the bodies changed, ranks.body_change's of every resolver; the step's figures,
    StepIslands)."""
    from .tables import ERR_NEED_BODY, NEED
    whole_up_to = whole_limit(work, rank.tables, whole_up_to)
    nranks, me = comm.size, comm.rank
    isl = Islands(contacts, aggs, sizes, found)
    of_pair = isl.resolver[isl.of_pair]
    # the islands this rank resolves in its own tables (no other rank owns a row of them, or
    # knows their pairs): resolved once, before the first try's sets. The shared islands
    # have a sphere of two ranks or fail local_islands (share_pairs), so all go through sets
    home, home_rows = _resolve_at_home(rank, local, work, p)
    mine_pairs = np.flatnonzero(of_pair == me)
    pending = np.unique(isl.resolver)
    whole = np.zeros(0, dtype=np.int64)
    tries = sent = exchanged = messages = 0
    result = done = head = None
    selected = np.zeros(0, dtype=np.int64)  # the spheres this rank sent in the step's tries
    kept = [[] for _ in range(nranks)]  # the packs this rank got, by source, over the tries
    while True:
        if len(pending):  # (the same on every rank: no shared island, no set)
            asked = np.isin(of_pair, pending)
            spheres, partial = own_members(rank, mine, contacts[asked], aggs[asked],
                                           sizes[asked], whole_up_to, whole)
            # a retry's set is the last one's and the members of the bodies now held whole:
            # only those go (the rows have not changed: a stopped try writes nothing)
            spheres = np.setdiff1d(spheres, selected, assume_unique=True)
            selected = np.union1d(selected, spheres)
            # each sphere goes to the resolver of its aggregate's island
            a = as_tags(rank.tables.agg[as_rows(spheres, rank.rows, rank.index)], rank.rows)
            dest = isl.resolver_of_slots(a)
            packs = [pack_rows(rank, spheres[dest == q]) for q in range(nranks)]
            sent += packed_bytes(packs)
            away = [pk for q, pk in enumerate(packs) if q != me and len(pk[0])]
            exchanged += packed_bytes(away)
            messages += len(away)
            # a resolver's own rows stay here as packed: only the other ranks' go through the
            # collective
            got = exchange([pk if q != me else _no_rows(pk) for q, pk in enumerate(packs)])
            got[me] = packs[me]
            for q in range(nranks):
                kept[q].append(got[q])
        need = -1
        if me in pending:
            tries += 1
            held = partial[isl.resolver_of_slots(partial) == me]
            result = None if len(mine_pairs) == 0 else _resolve_set(
                kept, held, contacts[mine_pairs], rank, work, p, me, isl)
            done = head = None  # this try's results replace the last one's
            if result is not None and result.code == ERR_NEED_BODY:
                slot = result.spheres[result.w.changes[NEED] - 1]
                if slot in whole or slot not in held:  # as resolve_on_ranks: no endless retry
                    raise RuntimeError(f"rank_islands: a try needed slot {slot} whole, which "
                                       "it held whole already")
                need = int(slot)
        if need < 0 and done is None:
            done, head = _results(rank.tables, result, contacts[mine_pairs])
            head = _sum_heads(head, home)._replace(tries=tries)
        # the asks and the results' heads in one collective: when no resolver asks, every
        # rank's head is its last try's
        told = comm.allgather((need, None if need >= 0 else head))
        asks = np.array([n for n, _ in told], dtype=np.int64)
        if np.all(asks < 0):
            break
        whole = np.union1d(whole, asks[asks >= 0])
        pending = np.flatnonzero(asks >= 0)
    # what this rank told the others of its rows in the heads (their tags)
    said = sum(a.nbytes for a in head.told)
    exchanged += said * (nranks - 1)
    messages += nranks - 1 if said else 0
    return _share(rank, isl, done, home_rows, [h for _, h in told], sent, exchange, me,
                  exchanged, messages)


def local_islands(rank, mine, isl, me, whole_up_to, elsewhere=None):
    """The islands this rank (me) resolves in its own tables, at home: those it is the
    resolver of whose every aggregate is held whole (at most whole_up_to spheres: no event
    can need a body held in part, so no try stops, which would leave rows written) and owned
    by it, every member (so no other rank sends a row of them), and whose members' rows are
    in increasing tag order (the kernels take the tags' order from the rows': a merge's id,
    the member lists and bond lists; rows are taken in any order, RankTables), but those
    `elsewhere` marks (bool over the islands, or None). Returns (bool over the islands, the
    rows of their spheres)."""
    rows, t, n = rank.rows, rank.tables, len(rank)
    ours = isl.resolver[isl.of_node] == me
    nodes = isl.nodes[ours]
    j = as_rows(nodes, rows, rank.index) if isl.node_rows is None else isl.node_rows[ours]
    size = np.where(j >= 0, t.size[np.maximum(j, 0)], 0).astype(np.int64)
    bad = (j < 0) | (size > whole_up_to)
    flag = np.zeros(n, dtype=np.bool_)
    flag[j[~bad]] = True
    picked = np.empty(n, dtype=np.int64)
    members = picked[:owned_members(t.agg, mine, flag, n, picked)]
    node_at = np.full(n, -1, dtype=np.int64)
    node_at[j[~bad]] = np.flatnonzero(~bad)
    node = node_at[t.agg[members]]
    # every member owned here: as many of them as the record's size
    bad |= np.bincount(node, minlength=len(nodes)) != size
    island = isl.of_node[ours]
    at = island[node]
    out = np.zeros(len(isl.resolver), dtype=np.bool_)
    unordered = np.zeros(len(isl.resolver), dtype=np.bool_)
    _tags_fall(rows[members], at, unordered)
    out[isl.resolver == me] = True
    out[island[bad]] = False
    out[unordered] = False
    if elsewhere is not None:
        out &= ~elsewhere
    return out, members[out[at]]


@kernel
def _tags_fall(tags, at, out):
    """out[i] set for each island i in which the tags of its members, taken in row order
    (tags, at: each member's tag - 1 and island, the members in increasing row), do not
    increase: where its rows are not in tag order."""
    last = np.full(len(out), -1, dtype=np.int64)
    for k in range(len(tags)):
        i = at[k]
        if tags[k] <= last[i]:
            out[i] = True
        last[i] = tags[k]


def _resolve_at_home(rank, local, work, p):
    """The pairs of the rank's LocalIslands `local` (tag - 1: whole islands that
    local_islands admitted, whose spheres are the rows local.spheres) resolved in the rank's
    own tables, in their order, by entry.resolve_logged: what a set made of the same rows
    would do, bit for bit, without the set (no row is copied but the logged ones, packed for
    the other ranks that hold them). The tables' counters are left as they were (the caller
    adds every rank's increments alike). Returns (their _Head: none crossing, all at home, no
    tries; their logged rows, ranks.Logged, packed later for the ranks that hold them:
    _share)."""
    from . import entry
    from .tables import clear_log
    t = rank.tables
    spheres, pairs = local.spheres, local.pairs
    if len(pairs) == 0:
        return _no_head(t), nothing_logged(t)
    # room in the frame pool for every body the islands may make: they hold at most half
    # as many bodies as spheres (one more for a frame taken before another is given back)
    rank.frame_room(len(spheres) // 2 + 1)
    t = rank.tables
    if rank.work is None or rank.work.tables is not t or rank.work.kind != work.kind:
        rank.work = entry.Work(t, p)
    live = spheres[t.size[spheres] > 0]
    before = exact.slot_terms(t, live)
    size, agg = t.size.copy(), t.agg.copy()
    count0 = t.count.copy()
    code, nimp, dlog = entry.resolve_logged(t, local.rows, rank.work, p)
    # the change of the exact totals from the slots the events wrote alone (the log's)
    change = exact.logged_change(t, live, before, t.slot_log[:int(t.changes[1])])
    bonds_in_tag_order(t, rank.rows, t.sphere_log[:int(t.changes[0])])
    rows = logged(t, rank.rows, agg)
    bodies = body_change(t, size)
    counts = t.count - count0
    t.count[:] = count0
    clear_log(t)
    terms = np.flatnonzero(np.any(dlog != 0.0, axis=1))
    return _Head(code=int(code), impacts=int(nimp), counts=counts,
                 term_key=pair_keys(pairs[terms]), terms=dlog[terms], crossing=0,
                 at_home=local.islands, largest_spheres=local.largest_spheres,
                 largest_pairs=local.largest_pairs, tries=0, resolved=True,
                 change=change, bodies=bodies, told=rows.told()), rows


def _no_head(t):
    """The _Head of a rank that resolved nothing (tables like t)."""
    from . import entry
    e = np.zeros(0, dtype=np.int64)
    return _Head(code=entry.OK, impacts=0, counts=np.zeros_like(t.count), term_key=e,
                 terms=np.zeros((0, 3)), crossing=0, at_home=0, largest_spheres=0,
                 largest_pairs=0, tries=0, resolved=False, change=None, bodies=e,
                 told=(np.zeros((0, 2), dtype=np.int64), e, e))


def _sum_heads(a, b):
    """Two heads as one, as if one rank had resolved both's islands, a's pairs first: the
    first status not OK, impacts, counter increments and islands summed, dL_img terms, bodies
    changed and rows told of one after the other, the largest islands and the most tries, the
    exact totals' changes summed (None where either resolved and is None)."""
    from . import entry
    if not (a.resolved and b.resolved):
        change = a.change if a.resolved else b.change
    else:
        change = None if a.change is None or b.change is None else a.change + b.change
    return _Head(
        code=a.code if a.code != entry.OK else b.code, impacts=a.impacts + b.impacts,
        counts=a.counts + b.counts, term_key=np.concatenate([a.term_key, b.term_key]),
        terms=np.concatenate([a.terms, b.terms]), crossing=a.crossing + b.crossing,
        at_home=a.at_home + b.at_home,
        largest_spheres=max(a.largest_spheres, b.largest_spheres),
        largest_pairs=max(a.largest_pairs, b.largest_pairs), tries=max(a.tries, b.tries),
        resolved=a.resolved or b.resolved, change=change,
        bodies=np.concatenate([a.bodies, b.bodies]),
        told=tuple(np.concatenate([x, y]) for x, y in zip(a.told, b.told)))


def _no_rows(pack):
    """A pack of the same layout without rows."""
    return tuple(a[:0] for a in pack)


class StepIslands(NamedTuple):
    """A divided step's figures, the same on every rank."""
    islands: int            # islands of the step
    crossing: int           # islands whose set took rows from a rank other than its resolver
    at_home: int            # islands resolved in their resolver's own tables (no set, and
                            # their pairs told to no other rank: share_pairs)
    largest_spheres: int    # spheres of the largest island (its aggregates' at the start)
    largest_pairs: int      # touching pairs of the island with the most
    tries_max: int          # the most tries of any resolver
    bytes_sent: int         # bytes this rank sent to other ranks: the packed rows of the sets,
                            # the tags of its logged rows (to every other rank), the tags it
                            # takes (to their resolvers) and the rows taken (to the takers)
    messages_sent: int      # the non-empty arrays' sends of those, one to each rank


class _Head(NamedTuple):
    """What a rank tells every other of its islands' resolution beside the packed rows."""
    code: int              # status (entry.OK for a rank that resolved nothing)
    impacts: int
    counts: np.ndarray     # counter increments (Tables.count)
    term_key: np.ndarray   # the pair_keys of the pairs of its dL_img terms
    terms: np.ndarray      # (k, 3) those terms
    crossing: int          # its islands whose set took rows from another rank
    at_home: int           # its islands resolved in its own tables (LocalIslands)
    largest_spheres: int   # of those, the largest one's spheres and pairs
    largest_pairs: int
    tries: int
    resolved: bool         # it resolved islands (change is then its set's)
    change: object         # the exact totals' change (limbs), None where not finite
    bodies: np.ndarray     # the bodies changed (ranks.body_change)
    told: tuple            # its logged rows, what every rank is told of them (Logged.told)


class _Resolved:
    """A resolver's working set after its try: w, its spheres (tag - 1), status, impacts,
    the pairs' dL_img terms, the exact totals' change, the bodies changed
    (ranks.body_change), the set's aggregates before its events, and how many of its islands
    crossed ranks."""

    def __init__(self, w, spheres, code, nimp, dlog, change, bodies, agg, crossing):
        self.w, self.spheres, self.code, self.nimp = w, spheres, code, nimp
        self.dlog, self.change, self.bodies, self.agg = dlog, change, bodies, agg
        self.crossing = crossing


def _resolve_set(got, partial, contacts, rank, work, p, me, isl):
    """One try of a resolver: its set made from the packs it got (a list of them for each
    source rank, over the step's tries; the bodies `partial` held in part) and its islands'
    pairs `contacts` resolved in their order."""
    from . import entry
    tags = [np.concatenate([pk[0][:, 0] for pk in by_source]) for by_source in got]
    spheres = np.sort(np.concatenate(tags))
    # the packs with rows (often the resolver's own alone: made without a copy)
    packs = [pk for by_source in got for pk in by_source if len(pk[0])] or [got[me][0]]
    w = set_from_packed(packs, spheres, partial, rank.tables)
    # the islands that took rows from other ranks: those of the rows' aggregates as the set
    # was made (a split's new ids are no island's nodes)
    away = np.concatenate([t for q, t in enumerate(tags) if q != me] + [np.zeros(0, int)])
    crossing = len(np.unique(isl.of_node[np.searchsorted(
        isl.nodes, spheres[w.agg[np.searchsorted(spheres, away)]])]))
    size, agg = w.size.copy(), w.agg.copy()
    before = exact.partial_totals(w, np.flatnonzero(w.size > 0))
    local = np.searchsorted(spheres, contacts)
    if len(spheres) == 0 or np.any(spheres[np.minimum(local, len(spheres) - 1)] != contacts):
        raise RuntimeError("rank_islands: a resolver's set lacks a sphere of its pairs")
    sub = entry.Work(w, p)
    code, nimp, dlog = entry.resolve_logged(w, local, sub, p)
    after = exact.partial_totals(w, np.flatnonzero(w.size > 0))
    change = None if before is None or after is None else after - before
    return _Resolved(w, spheres, code, nimp, dlog, change, body_change(w, size), agg,
                     crossing)


def _results(t, result, pairs):
    """What a resolver tells every rank of its last try (`result`, None for a rank that
    resolved nothing; t: its tables as the step found them; pairs: its set's, tag - 1): its
    logged rows (ranks.Logged, packed later for the ranks that hold them) and _Head, its tries
    left for the caller to fill in."""
    if result is None:
        return nothing_logged(t), _no_head(t)
    w, spheres = result.w, result.spheres
    bonds_in_tag_order(w, spheres, w.sphere_log[:int(w.changes[0])])
    terms = np.flatnonzero(np.any(result.dlog != 0.0, axis=1))
    rows = logged(w, spheres, result.agg)
    return rows, _Head(
        code=int(result.code), impacts=int(result.nimp), counts=w.count - t.count,
        term_key=pair_keys(pairs[terms]), terms=result.dlog[terms], crossing=result.crossing,
        at_home=0, largest_spheres=0, largest_pairs=0, tries=0, resolved=True,
        change=result.change, bodies=result.bodies, told=rows.told())


def _share(rank, isl, done, home, heads, sent, exchange, me, exchanged, messages):
    """Step 3 (the module's docstring): every resolver's logged rows (this rank's: done, its
    set's, and home, its islands' at home; ranks.Logged) to the ranks that hold them, and
    with every rank's head written into this rank's tables. Every rank has every head's tags
    of the rows logged: it names the rows it takes of each resolver (RankTables.wanted) ->
    one alltoallv; each resolver packs those alone for each rank -> one alltoallv (none where
    no rank logged a row). exchanged, messages: this rank's bytes and sends so far."""
    from . import entry
    every = reduce(_sum_heads, heads)
    took = 0
    if any(len(a) for a in every.told):
        wants = [rank.wanted(h.told) if q != me else _NONE_TAKEN for q, h in enumerate(heads)]
        asked = exchange(wants)
        exchanged += sum(a.nbytes for q, w in enumerate(wants) if q != me for a in w)
        messages += sum(1 for q, w in enumerate(wants) if q != me and any(len(a) for a in w))
        # none for itself (its own set's rows are written below, its islands' at home are
        # written already): an empty pack of the same layout
        packs = [_joined_logged(done, home, w if q != me else _NONE_TAKEN)
                 for q, w in enumerate(asked)]
        # the rows of this rank's own set that it holds: written from the set, not sent
        mine = done.packed(rank.wanted(done.told()))
        exchanged += sum(packed_bytes([pk]) for q, pk in enumerate(packs) if q != me)
        messages += sum(1 for q, pk in enumerate(packs) if q != me and any(len(a) for a in pk))
        got = exchange(packs)
        took = rank.write_packed([mine if q == me else (g[0:3], g[3:6], g[6:9])
                                  for q, g in enumerate(got)])
    t = rank.tables  # the write may have grown them
    t.count[:] += every.counts
    for q in np.argsort(every.term_key):  # in the order of the step's pairs (keys differ)
        t.dL_img[:] += every.terms[q]
    figures = StepIslands(
        islands=len(isl.resolver) + every.at_home, crossing=every.crossing,
        at_home=every.at_home,
        largest_spheres=max(int(isl.spheres.max()) if len(isl.spheres) else 0,
                            every.largest_spheres),
        largest_pairs=max(int(isl.pairs.max()) if len(isl.pairs) else 0,
                          every.largest_pairs), tries_max=every.tries,
        bytes_sent=int(exchanged), messages_sent=int(messages))
    res = entry.StepResult(every.code, every.impacts, np.zeros(3), 0.0, 0.0, 0)
    return (res, every.tries, took, sent, every.change if every.resolved else 0, every.bodies,
            figures)


# RankTables.wanted's three arrays when a rank takes nothing (of itself, in _share)
_NONE_TAKEN = (np.zeros(0, dtype=np.int64),) * 3


def _joined_logged(done, home, want):
    """The rows of a set's and the islands' at home's (ranks.Logged) that `want` names
    (RankTables.wanted's places in their heads' told, the set's rows first: _sum_heads) as
    one pack of nine arrays (logged_rows' three packs, each of both)."""
    cut = [np.searchsorted(at, n) for at, n in zip(want, done.counts())]
    first = done.packed(tuple(at[:c] for at, c in zip(want, cut)))
    then = home.packed(tuple(at[c:] - n for at, c, n in zip(want, cut, done.counts())))
    return tuple(np.concatenate([x, y]) for a, b in zip(first, then) for x, y in zip(a, b))
