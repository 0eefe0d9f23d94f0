"""The working set of a step's resolution: the spheres of every aggregate that the step's
touching pairs join, copied into tables of their own, resolved there by the run's kernel, and
written back (issue 19, stage 1: the resolution on the gathered touching pairs only).

A step's impacts read and write only the aggregates of its touching pairs and their members
(a merge joins two of them, a split divides one, restructuring and the readings of
docs/model.md section 9 walk their members and bonds), so tables that hold just those spheres
and slots give every event the state it reads. The working set's spheres take compact indices
in increasing tag order, so that every order the kernels take from indices (pairs in
(min tag, max tag) order, bonds in increasing order, a split's new id the smallest tag of its
part, its leaving spheres by part and then by tag) is the order they take from tags: the same
floating-point operations in the same order, so the same bits (tests/engine/test_working.py).

    members_of   the working set of a step's touching pairs: its spheres, by tag - 1, sorted,
                 and the bodies it holds in part
    gather       the working set's tables from a rank's tables
    scatter      their state written back
    WorkingSet   a run's resolutions through working sets: entry.resolve's StepResult, and
                 the tries and spheres held

Indices that point outside the working set (a stale head or tail of an unused slot) travel
encoded as -2 - s and come back unchanged, so that every field round-trips bit for bit; no
event reads them (an unused slot's fields are not read). The frame pool's rows are each
tables' own: a frame is carried by slot, never by row (tables.FRAME_POOL).

Today the source is a rank's replicated tables; the decomposed engine gathers the same rows
from the ranks that hold them. Small bodies are held whole; a large one (WorkingSet.whole_up_to)
only in part, its record and the spheres the events read without walking it: a giant in
contact is not copied each step. An event that must walk a body held in part (its
restructuring scan when the bound does not rule it out, a split, a merge in which it is the
smaller body) stops the try (tables.held_in_part, ERR_NEED_BODY) and the set is gathered again
with that body whole: nothing of a stopped try is written back, so the retry starts from the
same state (docs/engine.md, The working set).
"""
import numpy as np

from .jit import inline, kernel
from .tables import AUDIT_ON, ERR_NEED_BODY, NEED, drop_frame, empty_tables, frame_row


@kernel
def members_of(t, contacts, m, whole_up_to, whole):
    """The working set of a step whose touching pairs are contacts[:m]: (its spheres, tag - 1
    in increasing order; the slots it holds in part, in increasing order). An aggregate of a
    pair's sphere is held whole when it has at most whole_up_to spheres or is in `whole` (a
    sorted array of slots: bodies an earlier try needed whole); else in part: the sphere of
    its id (its slot), its tail (a merge appends to it) and its spheres in the pairs.
    t.scratch marks the aggregates and spheres met (kept at -1 between uses)."""
    slots = np.empty(2 * m, dtype=np.int64)
    nslots = 0
    total = 0
    for q in range(m):
        for e in range(2):
            a = t.agg[contacts[q, e]]
            if t.scratch[a] < 0:
                t.scratch[a] = 0
                slots[nslots] = a
                nslots += 1
                if t.size[a] <= whole_up_to or _listed(whole, a):
                    total += t.size[a]
                else:
                    total += 2
    spheres = np.empty(total + 2 * m, dtype=np.int64)
    partial = np.empty(nslots, dtype=np.int64)
    npart = 0
    k = 0
    for u in range(nslots):
        a = slots[u]
        if t.size[a] <= whole_up_to or _listed(whole, a):
            t.scratch[a] = -1
            s = t.head[a]
            while s >= 0:
                spheres[k] = s
                k += 1
                s = t.nxt[s]
        else:
            partial[npart] = a
            npart += 1
            spheres[k] = a
            k += 1
            b = t.tail[a]
            if b != a:
                t.scratch[b] = 0
                spheres[k] = b
                k += 1
    # a held-in-part body's spheres in the pairs: those not listed yet (scratch still -1)
    for q in range(m):
        for e in range(2):
            s = contacts[q, e]
            if t.scratch[s] < 0 and t.scratch[t.agg[s]] == 0:
                t.scratch[s] = 0
                spheres[k] = s
                k += 1
    for u in range(npart):
        a = partial[u]
        t.scratch[a] = -1
        t.scratch[t.tail[a]] = -1
    for q in range(m):
        for e in range(2):
            t.scratch[contacts[q, e]] = -1
    out = spheres[:k].copy()
    out.sort()
    held = partial[:npart].copy()
    held.sort()
    return out, held


@inline
def _listed(sorted_slots, a):
    """Is a in the sorted array sorted_slots?"""
    k = np.searchsorted(sorted_slots, a)
    return k < sorted_slots.shape[0] and sorted_slots[k] == a


@inline
def _to_set(t, s):
    """Index s of the source tables as an index of the working set: t.scratch holds the
    map (-1 outside the set); -1 stays -1, a sphere outside the set is encoded -2 - s."""
    if s < 0:
        return s
    k = t.scratch[s]
    if k >= 0:
        return k
    return -2 - s


@inline
def _from_set(spheres, k):
    """The inverse of _to_set: a working-set index k as an index of the source tables."""
    if k >= 0:
        return spheres[k]
    if k == -1:
        return -1
    return -2 - k


@inline
def _index(t, spheres, v, into_set):
    """Index v of one side's tables as an index of the other's (_to_set or _from_set)."""
    if into_set:
        return _to_set(t, v)
    return _from_set(spheres, v)


@kernel
def _move(src, dst, spheres, into_set):
    """Every field of the working set's spheres and of their slots, from src into dst: the
    source tables into the working set's (into_set; src.scratch holds the map meanwhile), or
    back. A slot's frame goes by slot: the row dst gives it (tables.frame_row), or none
    (tables.drop_frame, nothing for the fresh tables of a working set)."""
    n = spheres.shape[0]
    K = src.bonds.shape[1]
    if into_set:
        for k in range(n):
            src.scratch[spheres[k]] = k
    for k in range(n):
        i = spheres[k] if into_set else k
        o = k if into_set else spheres[k]
        dst.rad[o] = src.rad[i]
        dst.mass[o] = src.mass[i]
        dst.nbond[o] = src.nbond[i]
        dst.agg[o] = _index(src, spheres, src.agg[i], into_set)
        dst.nxt[o] = _index(src, spheres, src.nxt[i], into_set)
        dst.prv[o] = _index(src, spheres, src.prv[i], into_set)
        for b in range(K):
            dst.bonds[o, b] = _index(src, spheres, src.bonds[i, b], into_set)
        # the slot of the same index (aggregate id + 1, or unused)
        dst.size[o] = src.size[i]
        dst.head[o] = _index(src, spheres, src.head[i], into_set)
        dst.tail[o] = _index(src, spheres, src.tail[i], into_set)
        dst.Mq[o, 0] = src.Mq[i, 0]
        dst.Mq[o, 1] = src.Mq[i, 1]
        dst.M[o] = src.M[i]
        dst.plain[o] = src.plain[i]
        dst.reach[o] = src.reach[i]
        dst.bond_ratio[o] = src.bond_ratio[i]
        for r in range(3):
            dst.pos[o, r] = src.pos[i, r]
            dst.off[o, r] = src.off[i, r]
            dst.imgdelta[o, r] = src.imgdelta[i, r]
            dst.X[o, r] = src.X[i, r]
            dst.V[o, r] = src.V[i, r]
            dst.W[o, r] = src.W[i, r]
            dst.L[o, r] = src.L[i, r]
            dst.Ib[o, r] = src.Ib[i, r]
        f = src.frame[i]
        if f >= 0:
            _copy_frame(src, f, dst, frame_row(dst, o))
        else:
            drop_frame(dst, o)
    if into_set:
        for k in range(n):
            src.scratch[spheres[k]] = -1
    _copy_globals(src, dst)


@inline
def _copy_frame(src, f, dst, g):
    """Frame pool row f of src into row g of dst (Q, P, c, G, h)."""
    for r in range(3):
        dst.c[g, r] = src.c[f, r]
        dst.h[g, r] = src.h[f, r]
        for c in range(3):
            dst.Q[g, r, c] = src.Q[f, r, c]
            dst.P[g, r, c] = src.P[f, r, c]
            dst.G[g, r, c] = src.G[f, r, c]


@inline
def _copy_globals(src, dst):
    """What is not per sphere or per slot: the event counters, the angular momentum moved by
    re-imaging, the bookkeeping audit."""
    for i in range(src.count.shape[0]):
        dst.count[i] = src.count[i]
    for r in range(3):
        dst.dL_img[r] = src.dL_img[r]
    for i in range(src.audit.shape[0]):
        dst.audit[i] = src.audit[i]


@kernel
def _to_contacts(t, spheres, contacts, m, out):
    """contacts[:m] (tag - 1) as working-set indices, into out (m, 2)."""
    for k in range(spheres.shape[0]):
        t.scratch[spheres[k]] = k
    for q in range(m):
        out[q, 0] = t.scratch[contacts[q, 0]]
        out[q, 1] = t.scratch[contacts[q, 1]]
    for k in range(spheres.shape[0]):
        t.scratch[spheres[k]] = -1


def gather(t, spheres, contacts, partial=None):
    """(tables of the working set `spheres` (members_of's), contacts in its indices) from the
    tables t: every field of its spheres and of their slots, their frames by slot, the
    counters, dL_img and the audit. The slots `partial` (members_of's) are held in part: their
    head is stored as -2 - head, which tables.held_in_part reads."""
    w = empty_tables(len(spheres), t.bonds.shape[1], t.box, t.mass_unit[0])
    w.mass_unit[:] = t.mass_unit
    _move(t, w, spheres, True)
    if partial is not None and len(partial):
        w.head[np.searchsorted(spheres, partial)] = -2 - t.head[partial]
    local = np.empty((len(contacts), 2), dtype=np.int64)
    if len(contacts):
        _to_contacts(t, spheres, contacts, len(contacts), local)
    return w, local


def scatter(w, spheres, t):
    """The working set's state (gather's tables w, after its events) written back into t."""
    _move(w, t, spheres, False)


WHOLE_UP_TO = 64  # bodies of at most this many spheres are held whole


class WorkingSet:
    """A run's resolutions through working sets, and what they held.

    whole_up_to  bodies of at most this many spheres are held whole, larger ones in part
                 (members_of); the literal rules only: the readings and the energy check walk
                 the bodies they touch, so every body is held whole under them, and under the
                 bookkeeping audit
    steps, held, tries   steps resolved, spheres their working sets held (the last try's),
                 and tries (a try that needed a body held in part is followed by another)
    """

    def __init__(self, whole_up_to=WHOLE_UP_TO):
        self.whole_up_to = int(whole_up_to)
        self.steps = self.held = self.tries = 0

    def resolve(self, tables, contacts, work, p):
        """entry.resolve on a step's touching pairs `contacts`, through a working set:
        gathered from `tables`, resolved by a Work of the same kernel, written back, and the
        step's totals taken over all of `tables`. A try whose events need a body held in part
        (ERR_NEED_BODY) wrote nothing back: the set is gathered again with that body whole.
        The same StepResult and tables as entry.resolve, bit for bit (frames by slot)."""
        from . import entry  # entry imports the kernels; none of them imports this module
        from .flight import kinetic_totals
        contacts = np.ascontiguousarray(contacts, dtype=np.int64)
        if len(contacts) == 0:
            return entry.StepResult(entry.OK, 0, np.zeros(3), 0.0, 0.0, 0)
        up_to = self.whole_up_to
        if work.kind != entry.LITERAL or tables.audit[AUDIT_ON] != 0.0:
            up_to = len(tables.rad)
        whole = np.zeros(0, dtype=np.int64)
        while True:
            spheres, partial = members_of(tables, contacts, len(contacts), up_to, whole)
            w, local = gather(tables, spheres, contacts, partial)
            sub = entry.Work(w, p, work.kind == entry.CHECKED, work.energy)
            got = entry.resolve(w, local, sub, p)
            self.tries += 1
            if got.code != ERR_NEED_BODY:
                break
            whole = np.sort(np.append(whole, spheres[w.changes[NEED] - 1]))
        self.steps += 1
        self.held += len(spheres)
        work.energy[:] = sub.energy
        scatter(w, spheres, tables)
        if got.code != entry.OK or got.impacts == 0:
            return got
        P, ke, mt = kinetic_totals(tables)
        return got._replace(P=P, ke=ke, mass=mt)


__all__ = ["members_of", "gather", "scatter", "WorkingSet", "WHOLE_UP_TO"]
