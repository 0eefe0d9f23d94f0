"""A step's resolution divided among the ranks by contact islands (docs/engine.md, Islands).

An island is a connected component of the graph whose nodes are the aggregates at the start of
the step and whose edges are the step's touching pairs. Each contact reads and writes only its
two current aggregates, a merge joins two aggregates of one island and a split divides one, so
islands touch disjoint state: resolving each island's contacts in their (min tag, max tag)
order performs the floating-point operations of the one global sequence (docs/model.md
section 6), whatever rank resolves it and in whatever order the islands go. The two things the
contacts of different islands share are made order-free here:
  - the event counters (Tables.count): integers, summed over the ranks;
  - Tables.dL_img, the angular momentum booked for periodic images: a float sum in contact
    order. Each contact adds one term at most; the divided loop records each contact's term
    (step._book_image_momentum) and every rank adds all terms in the global contact order.

Each rank resolves the islands dealt to it (island_owners: the largest first, each to the rank
with the fewest contacts so far; a function of the contacts alone, so every rank deals the
same). Its events log what they write (tables.log_sphere, log_slot); the rows logged are what
it sends (resolve_own, pack_share: two flat buffers), and every other rank writes them into its
own tables (apply_shares).
The tables then hold the same state on every rank, bit for bit, and the same as one rank
resolving every contact (the frame pool's rows aside: frames are sent by slot).
"""
import numpy as np

from .jit import ZERO, inline, kernel
from .step import resolve_contacts
from .tables import LOG_ON, clear_log, drop_frame, frame_row
from .topology import _find

# The arrays an event can write, by what they are indexed by, and their widths: what a rank
# sends for every sphere or slot its events logged (tables.Tables describes each field), packed
# by pack_share into one int64 and one float64 buffer in this order. A slot's Q, P, c, G and h
# are those of its frame pool row (Tables.frame; zeros for a slot without a body): the rows are
# each rank's own, so the frame travels by slot.
SPHERE_INTS = (("agg", 1), ("nxt", 1), ("prv", 1), ("nbond", 1), ("imgdelta", 3), ("bonds", None))
SPHERE_FLOATS = (("pos", 3), ("off", 3))
SLOT_INTS = (("size", 1), ("head", 1), ("tail", 1), ("Mq", 2), ("plain", 1))
SLOT_FLOATS = (("M", 1), ("X", 3), ("V", 3), ("W", 3), ("L", 3), ("Q", 9), ("Ib", 3), ("P", 9),
               ("c", 3), ("G", 9), ("h", 3), ("reach", 1), ("bond_ratio", 1))
SPHERE_FIELDS = tuple(f for f, _ in SPHERE_INTS + SPHERE_FLOATS)
SLOT_FIELDS = tuple(f for f, _ in SLOT_INTS + SLOT_FLOATS)
NSPHERE_FLOATS = sum(w for _, w in SPHERE_FLOATS)
NSLOT_INTS = 1 + sum(w for _, w in SLOT_INTS)  # with the slot's index
NSLOT_FLOATS = sum(w for _, w in SLOT_FLOATS)
# the int buffer's header: status code, impacts, spheres, slots, dL_img terms; then the
# NCOUNT counter increments, the sphere rows (index, 7 + max_bonds), the slot rows, the terms'
# contact indices. The float buffer: sphere rows, slot rows, terms (3 each).
H_CODE, H_IMPACTS, H_SPHERES, H_SLOTS, H_TERMS, NHEAD = range(6)


@kernel
def island_labels(agg, contacts, m, parent, label):
    """The contact islands of contacts[:m] (touching pairs, rows): union-find over the slots
    agg of the pairs' spheres. Returns (island of each contact, numbered 0.. in the order of
    their first contacts; contacts of each island; the number of islands). parent and label:
    scratch indexed by slot, -1 on entry and on exit."""
    for q in range(m):
        for e in range(2):
            a = agg[contacts[q, e]]
            if parent[a] < 0:
                parent[a] = a
        ra = _find(parent, agg[contacts[q, 0]])
        rb = _find(parent, agg[contacts[q, 1]])
        if ra != rb:  # the smaller root's index becomes the root: any rule would do
            if ra < rb:
                parent[rb] = ra
            else:
                parent[ra] = rb
    island = np.empty(m, dtype=np.int64)
    ncontacts = np.zeros(m, dtype=np.int64)
    nisl = 0
    for q in range(m):
        r = _find(parent, agg[contacts[q, 0]])
        if label[r] < 0:
            label[r] = nisl
            nisl += 1
        island[q] = label[r]
        ncontacts[label[r]] += 1
    for q in range(m):
        for e in range(2):
            a = agg[contacts[q, e]]
            label[a] = -1
            parent[a] = -1
    return island, ncontacts[:nisl], nisl


@kernel
def island_owners(agg, contacts, m, nranks, parent, label, owner):
    """owner[q] (q < m): the rank that resolves contact q of contacts[:m] (touching pairs,
    rows of tag - 1). The islands (island_labels) are dealt largest first (by contacts; ties:
    the island of the earlier first contact), each to the rank with the fewest contacts so far
    (ties: the lowest rank). parent and label: (N,) tables.INDEX scratch, -1 on entry and on
    exit. Returns the number of islands and the contacts of the largest."""
    island, ncontacts, nisl = island_labels(agg, contacts, m, parent, label)
    order = np.argsort(-ncontacts, kind="mergesort")  # stable: ties by first contact
    rank_of = np.empty(nisl, dtype=np.int64)
    load = np.zeros(nranks, dtype=np.int64)
    for k in range(nisl):
        g = order[k]
        best = 0
        for r in range(1, nranks):
            if load[r] < load[best]:
                best = r
        rank_of[g] = best
        load[best] += ncontacts[g]
    for q in range(m):
        owner[q] = rank_of[island[q]]
    largest = ncontacts[order[0]] if nisl > 0 else 0
    return nisl, largest


@inline
def _own_contacts(contacts, owner, rank):
    """The rows of contacts dealt to rank, in their order, and their indices."""
    k = 0
    for q in range(owner.shape[0]):
        if owner[q] == rank:
            k += 1
    own = np.empty((k, 2), dtype=np.int64)
    at = np.empty(k, dtype=np.int64)
    k = 0
    for q in range(owner.shape[0]):
        if owner[q] == rank:
            own[k, 0] = contacts[q, 0]
            own[k, 1] = contacts[q, 1]
            at[k] = q
            k += 1
    return own, at


@kernel
def resolve_own(t, contacts, m, nranks, rank, parent, label, p, broken, log, ws):
    """This rank's islands among contacts[:m] (the step's touching pairs, the same on every
    rank) resolved in their order by step.resolve_contacts (ws: the readings' Workspace, or
    None for the literal rules), the change log on. Returns (ints, floats, islands, contacts of
    the largest): the Share every other rank writes (pack_share); the log is left clean."""
    owner = np.empty(m, dtype=np.int64)
    nisl, largest = island_owners(t.agg, contacts, m, nranks, parent, label, owner)
    own, at = _own_contacts(contacts, owner, rank)
    count0 = t.count.copy()
    code, nimp, dlog = resolve_logged(t, own, own.shape[0], p, broken, log, ws)
    ints, floats = pack_share(t, code, nimp, count0, dlog, at)
    clear_log(t)
    return ints, floats, nisl, largest


@kernel
def resolve_logged(t, contacts, m, p, broken, log, ws):
    """contacts[:m] resolved in their order by step.resolve_contacts (ws: the readings'
    Workspace, or None for the literal rules) with the change log on (t.changes: what the
    events wrote, left for the caller, which clears it), each contact's term of Tables.dL_img
    booked apart and t.dL_img left as it was. Returns (status code, impacts, the terms: (m, 3),
    zero for a contact that added none), for the ranks to add in the order of all contacts."""
    dL0 = t.dL_img.copy()
    for r in range(3):
        t.dL_img[r] = 0.0
    dlog = np.zeros((m, 3))
    t.changes[0] = 0
    t.changes[1] = 0
    t.changes[LOG_ON] = 1
    code, nimp, _ = resolve_contacts(t, contacts, m, p, broken, log, ZERO, ws, dlog)
    t.changes[LOG_ON] = 0
    for r in range(3):
        t.dL_img[r] = dL0[r]
    return code, nimp, dlog


@kernel
def pack_share(t, code, nimp, count0, dlog, at):
    """(ints, floats): the status, impacts, counter increments (t.count - count0), the logged
    rows as they are now (SPHERE_INTS .. SLOT_FLOATS) and the nonzero dL_img terms of dlog
    (rows of the contacts at[q])."""
    K = t.bonds.shape[1]
    ns = t.changes[0]
    nsl = t.changes[1]
    nterm = 0
    for q in range(dlog.shape[0]):
        if dlog[q, 0] != 0.0 or dlog[q, 1] != 0.0 or dlog[q, 2] != 0.0:
            nterm += 1
    nc = t.count.shape[0]
    ints = np.empty(NHEAD + nc + ns * (8 + K) + nsl * NSLOT_INTS + nterm, dtype=np.int64)
    floats = np.empty(ns * NSPHERE_FLOATS + nsl * NSLOT_FLOATS + 3 * nterm)
    ints[H_CODE] = code
    ints[H_IMPACTS] = nimp
    ints[H_SPHERES] = ns
    ints[H_SLOTS] = nsl
    ints[H_TERMS] = nterm
    for c in range(nc):
        ints[NHEAD + c] = t.count[c] - count0[c]
    i = NHEAD + nc
    f = 0
    for q in range(ns):
        s = t.sphere_log[q]
        ints[i] = s
        ints[i + 1] = t.agg[s]
        ints[i + 2] = t.nxt[s]
        ints[i + 3] = t.prv[s]
        ints[i + 4] = t.nbond[s]
        for r in range(3):
            ints[i + 5 + r] = t.imgdelta[s, r]
        for b in range(K):
            ints[i + 8 + b] = t.bonds[s, b]
        i += 8 + K
        for r in range(3):
            floats[f + r] = t.pos[s, r]
            floats[f + 3 + r] = t.off[s, r]
        f += NSPHERE_FLOATS
    for q in range(nsl):
        a = t.slot_log[q]
        ints[i] = a
        ints[i + 1] = t.size[a]
        ints[i + 2] = t.head[a]
        ints[i + 3] = t.tail[a]
        ints[i + 4] = np.int64(t.Mq[a, 0])  # the same 64 bits
        ints[i + 5] = np.int64(t.Mq[a, 1])
        ints[i + 6] = 1 if t.plain[a] else 0
        i += NSLOT_INTS
        floats[f] = t.M[a]
        fr = t.frame[a]  # a body's frame pool row; a free sphere's or unused slot's: zeros
        for r in range(3):
            floats[f + 1 + r] = t.X[a, r]
            floats[f + 4 + r] = t.V[a, r]
            floats[f + 7 + r] = t.W[a, r]
            floats[f + 10 + r] = t.L[a, r]
            floats[f + 22 + r] = t.Ib[a, r]
            floats[f + 34 + r] = t.c[fr, r] if fr >= 0 else 0.0
            floats[f + 46 + r] = t.h[fr, r] if fr >= 0 else 0.0
            for c in range(3):
                floats[f + 13 + 3 * r + c] = t.Q[fr, r, c] if fr >= 0 else 0.0
                floats[f + 25 + 3 * r + c] = t.P[fr, r, c] if fr >= 0 else 0.0
                floats[f + 37 + 3 * r + c] = t.G[fr, r, c] if fr >= 0 else 0.0
        floats[f + 49] = t.reach[a]
        floats[f + 50] = t.bond_ratio[a]
        f += NSLOT_FLOATS
    for q in range(dlog.shape[0]):
        if dlog[q, 0] != 0.0 or dlog[q, 1] != 0.0 or dlog[q, 2] != 0.0:
            ints[i] = at[q]
            i += 1
            for r in range(3):
                floats[f + r] = dlog[q, r]
            f += 3
    return ints, floats


@kernel
def apply_shares(t, ints, floats, ioff, foff, rank):
    """Every other rank's Share (ranks' int and float buffers concatenated, rank r's from
    ioff[r] and foff[r]) written into t: their rows and counter increments, and every rank's
    dL_img terms added in the order of the contacts. Returns (first status code not OK, or
    OK; impacts of all ranks)."""
    K = t.bonds.shape[1]
    nc = t.count.shape[0]
    nranks = ioff.shape[0] - 1
    code = 0
    nimp = 0
    nterms = 0
    for rk in range(nranks):
        nterms += ints[ioff[rk] + H_TERMS]
    term_at = np.empty(nterms, dtype=np.int64)
    terms = np.empty((nterms, 3))
    k = 0
    for rk in range(nranks):
        i = ioff[rk]
        f = foff[rk]
        if code == 0:
            code = ints[i + H_CODE]
        nimp += ints[i + H_IMPACTS]
        ns = ints[i + H_SPHERES]
        nsl = ints[i + H_SLOTS]
        nterm = ints[i + H_TERMS]
        mine = rk == rank
        if not mine:
            for c in range(nc):
                t.count[c] += ints[i + NHEAD + c]
        i += NHEAD + nc
        for q in range(ns):
            if not mine:
                s = ints[i]
                t.agg[s] = ints[i + 1]
                t.nxt[s] = ints[i + 2]
                t.prv[s] = ints[i + 3]
                t.nbond[s] = ints[i + 4]
                for r in range(3):
                    t.imgdelta[s, r] = ints[i + 5 + r]
                for b in range(K):
                    t.bonds[s, b] = ints[i + 8 + b]
                for r in range(3):
                    t.pos[s, r] = floats[f + r]
                    t.off[s, r] = floats[f + 3 + r]
            i += 8 + K
            f += NSPHERE_FLOATS
        for q in range(nsl):
            if not mine:
                a = ints[i]
                t.size[a] = ints[i + 1]
                t.head[a] = ints[i + 2]
                t.tail[a] = ints[i + 3]
                t.Mq[a, 0] = np.uint64(ints[i + 4])
                t.Mq[a, 1] = np.uint64(ints[i + 5])
                t.plain[a] = ints[i + 6] != 0
                t.M[a] = floats[f]
                for r in range(3):
                    t.X[a, r] = floats[f + 1 + r]
                    t.V[a, r] = floats[f + 4 + r]
                    t.W[a, r] = floats[f + 7 + r]
                    t.L[a, r] = floats[f + 10 + r]
                    t.Ib[a, r] = floats[f + 22 + r]
                # a body's frame into its frame pool row (taken here where the slot just
                # became a body); a free sphere or unused slot gives its row back
                if t.size[a] >= 2:
                    fr = frame_row(t, a)
                    for r in range(3):
                        t.c[fr, r] = floats[f + 34 + r]
                        t.h[fr, r] = floats[f + 46 + r]
                        for c in range(3):
                            t.Q[fr, r, c] = floats[f + 13 + 3 * r + c]
                            t.P[fr, r, c] = floats[f + 25 + 3 * r + c]
                            t.G[fr, r, c] = floats[f + 37 + 3 * r + c]
                else:
                    drop_frame(t, a)
                t.reach[a] = floats[f + 49]
                t.bond_ratio[a] = floats[f + 50]
            i += NSLOT_INTS
            f += NSLOT_FLOATS
        for q in range(nterm):
            term_at[k] = ints[i + q]
            for r in range(3):
                terms[k, r] = floats[f + 3 * q + r]
            k += 1
    order = np.argsort(term_at, kind="mergesort")
    for q in range(nterms):
        for r in range(3):
            t.dL_img[r] += terms[order[q], r]
    return code, nimp
