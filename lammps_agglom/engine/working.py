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
    scatter      their state written back; scatter_logged: only the rows its events wrote
    WorkingSet   a run's resolutions through working sets: entry.resolve's StepResult, and
                 the tries and spheres held

Indices that point outside the working set (a stale head or tail of an unused slot) travel
encoded as -2 - s and come back unchanged, so that every field round-trips bit for bit; no
event reads them (an unused slot's fields are not read). The frame pool's rows are each
tables' own: a frame is carried by slot, never by row (tables.FRAME_POOL).

Today the source is a rank's replicated tables; the decomposed engine fills the same rows
from the ranks that hold them (engine/ranks.py). Small bodies are held whole; a large one (WorkingSet.whole_up_to)
only in part, its record and the spheres the events read without walking it: a giant in
contact is not copied each step. An event that must walk a body held in part (its
restructuring scan when the bound does not rule it out, a split, a merge in which it is the
smaller body) stops the try (tables.held_in_part, ERR_NEED_BODY) and the set is gathered again
with that body whole: nothing of a stopped try is written back, so the retry starts from the
same state (docs/engine.md, The working set).
"""
import numpy as np

from .jit import inline, kernel
from .flight import kinetic_totals
from .tables import (AUDIT_ON, ERR_NEED_BODY, LOG_ON, NEED, NEED_NAMES, NEED_WHY, as_ref,
                     clear_log, drop_frame, empty_tables, frame_row, tables_of)


@kernel
def members_of(t, contacts, m, whole_up_to, whole):
    """The working set of a step whose touching pairs are contacts[:m]: (its spheres, tag - 1
    in increasing order; the slots it holds in part, in increasing order). An aggregate of a
    pair's sphere is held whole when it has at most whole_up_to spheres or is in `whole` (a
    sorted array of slots: bodies an earlier try needed whole); else in part: the sphere of
    its id (its slot), its tail (a merge appends to it) and its spheres in the pairs.
    t.scratch marks the aggregates and spheres met (kept at -1 between uses)."""
    # the arrays read inside branches, taken before them (tables.frame_row)
    scratch, agg, size, head, nxt, tail = t.scratch, t.agg, t.size, t.head, t.nxt, t.tail
    slots = np.empty(2 * m, dtype=np.int64)
    nslots = 0
    total = 0
    for q in range(m):
        for e in range(2):
            a = agg[contacts[q, e]]
            if scratch[a] < 0:
                scratch[a] = 0
                slots[nslots] = a
                nslots += 1
                if size[a] <= whole_up_to or _listed(whole, a):
                    total += size[a]
                else:
                    total += 2
    spheres = np.empty(total + 2 * m, dtype=np.int64)
    partial = np.empty(nslots, dtype=np.int64)
    npart = 0
    k = 0
    for u in range(nslots):
        a = slots[u]
        if size[a] <= whole_up_to or _listed(whole, a):
            scratch[a] = -1
            s = head[a]
            while s >= 0:
                spheres[k] = s
                k += 1
                s = nxt[s]
        else:
            partial[npart] = a
            npart += 1
            spheres[k] = a
            k += 1
            b = tail[a]
            if b != a:
                scratch[b] = 0
                spheres[k] = b
                k += 1
    # a held-in-part body's spheres in the pairs: those not listed yet (scratch still -1)
    for q in range(m):
        for e in range(2):
            s = contacts[q, e]
            if scratch[s] < 0 and scratch[agg[s]] == 0:
                scratch[s] = 0
                spheres[k] = s
                k += 1
    for u in range(npart):
        a = partial[u]
        scratch[a] = -1
        scratch[tail[a]] = -1
    for q in range(m):
        for e in range(2):
            scratch[contacts[q, e]] = -1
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
def _to_set(scratch, s):
    """Index s of the source tables as an index of the working set: scratch (the source's
    Tables.scratch) holds the map (-1 outside the set); -1 stays -1, a sphere outside the set
    is encoded -2 - s."""
    if s < 0:
        return s
    k = scratch[s]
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
def _index(scratch, spheres, v, into_set):
    """Index v of one side's tables as an index of the other's (_to_set or _from_set).
    Given the map's array, not the Tables: an inlined helper handed the Tables inside a
    branch made numba count references to all of its arrays at every call (300 against
    13 ns a call, measured)."""
    if into_set:
        return _to_set(scratch, v)
    return _from_set(spheres, v)


@kernel
def _move(src, dst, spheres, into_set, sphere_rows, slot_rows, contacts, local):
    """Fields of the working set's spheres and slots, from src into dst (both TablesRef): the
    source tables into the working set's (into_set; src.scratch holds the map meanwhile, and
    the pairs `contacts` (tag - 1) are written into `local` in its indices), or back.
    sphere_rows: the set's indices whose per-sphere fields go (pos .. imgdelta,
    tables.Tables), slot_rows: those whose slot record goes (size .. bond_ratio, and the frame
    by slot: the row dst gives it, tables.frame_row, or none, tables.drop_frame); all of them,
    or the change log's rows (scatter_logged). Then the counters, dL_img and the audit
    (_copy_globals)."""
    # The loops read the arrays of Tables tuples (tables_of: from registers; through the
    # reference each read reloads the array). Inside a branch, an inlined helper handed a
    # Tables tuple makes numba count the references of all its arrays at every call
    # (docs/engine.md, Kernels): the index helper gets the map's array, the frame pool's
    # helpers the reference.
    s, d = tables_of(src), tables_of(dst)
    K = s.bonds.shape[1]
    scratch = s.scratch
    sQ, sP, sc, sG, sh = s.Q, s.P, s.c, s.G, s.h
    dQ, dP, dc, dG, dh = d.Q, d.P, d.c, d.G, d.h
    if into_set:
        for k in range(spheres.shape[0]):
            scratch[spheres[k]] = k
    for q in range(sphere_rows.shape[0]):
        k = sphere_rows[q]
        i = spheres[k] if into_set else k
        o = k if into_set else spheres[k]
        d.rad[o] = s.rad[i]
        d.mass[o] = s.mass[i]
        d.nbond[o] = s.nbond[i]
        d.agg[o] = _index(scratch, spheres, s.agg[i], into_set)
        d.nxt[o] = _index(scratch, spheres, s.nxt[i], into_set)
        d.prv[o] = _index(scratch, spheres, s.prv[i], into_set)
        for b in range(K):
            d.bonds[o, b] = _index(scratch, spheres, s.bonds[i, b], into_set)
        for r in range(3):
            d.pos[o, r] = s.pos[i, r]
            d.off[o, r] = s.off[i, r]
            d.imgdelta[o, r] = s.imgdelta[i, r]
    for q in range(slot_rows.shape[0]):
        # the slot of the same index (aggregate id - 1, or unused)
        k = slot_rows[q]
        i = spheres[k] if into_set else k
        o = k if into_set else spheres[k]
        d.size[o] = s.size[i]
        d.head[o] = _index(scratch, spheres, s.head[i], into_set)
        d.tail[o] = _index(scratch, spheres, s.tail[i], into_set)
        d.Mq[o, 0] = s.Mq[i, 0]
        d.Mq[o, 1] = s.Mq[i, 1]
        d.M[o] = s.M[i]
        d.plain[o] = s.plain[i]
        d.reach[o] = s.reach[i]
        d.bond_ratio[o] = s.bond_ratio[i]
        for r in range(3):
            d.X[o, r] = s.X[i, r]
            d.V[o, r] = s.V[i, r]
            d.W[o, r] = s.W[i, r]
            d.L[o, r] = s.L[i, r]
            d.Ib[o, r] = s.Ib[i, r]
        f = s.frame[i]
        if f >= 0:
            g = frame_row(dst, o)
            for r in range(3):
                dc[g, r] = sc[f, r]
                dh[g, r] = sh[f, r]
                for c in range(3):
                    dQ[g, r, c] = sQ[f, r, c]
                    dP[g, r, c] = sP[f, r, c]
                    dG[g, r, c] = sG[f, r, c]
        else:
            drop_frame(dst, o)
    if into_set:
        for q in range(contacts.shape[0]):
            local[q, 0] = scratch[contacts[q, 0]]
            local[q, 1] = scratch[contacts[q, 1]]
        for k in range(spheres.shape[0]):
            scratch[spheres[k]] = -1
    _copy_globals(s, d)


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
def _gather(src, dst, spheres, partial, contacts, local):
    """gather's copy, src and dst TablesRef (one call: each Tables handed to a kernel from
    Python costs about 8 us to unbox, a reference 1 us): dst reset (_reset), every field of
    the set's spheres and slots moved in (_move), the heads of the slots `partial` stored as
    -2 - head (tables.held_in_part)."""
    n = spheres.shape[0]
    _reset(dst, n)
    every = np.arange(n)
    _move(src, dst, spheres, True, every, every, contacts, local)
    head, source_head = dst.head, src.head
    for u in range(partial.shape[0]):
        a = partial[u]
        head[np.searchsorted(spheres, a)] = -2 - source_head[a]


def gather(t, spheres, contacts, partial=None, into=None):
    """(tables of the working set `spheres` (members_of's), contacts in its indices) from the
    tables t: every field of its spheres and of their slots, their frames by slot, the
    counters, dL_img and the audit. The slots `partial` (members_of's) are held in part: their
    head is stored as -2 - head, which tables.held_in_part reads.
    into: tables to fill instead of new ones (capacity(spheres, partial) rows at least, their
    change log clear): the set takes their first len(spheres) rows, and the rows after them
    are not reachable from those (no index points there)."""
    partial = np.zeros(0, dtype=np.int64) if partial is None else partial
    if into is None:
        w = empty_tables(capacity(spheres, partial), t.bonds.shape[1], t.box, t.mass_unit[0])
        w.mass_unit[:] = t.mass_unit
    else:
        w = into
        if len(w.rad) < capacity(spheres, partial):
            raise ValueError("working.gather: `into` has too few rows for this working set")
    local = np.empty((len(contacts), 2), dtype=np.int64)
    _gather(as_ref(t), as_ref(w), spheres, partial, contacts, local)
    return w, local


def bonds_in_tag_order(w, spheres, rows):
    """The bond lists of the rows `rows` of a working set w (whose rows are the spheres
    `spheres`, tag - 1, sorted) put in increasing tag order, the order tables keep them in
    (topology.insert_bond), before they are written back. insert_bond orders a list by index,
    which in a set is the tag order only among the spheres the set holds: a sphere of a body
    held in part keeps partners outside the set, encoded -2 - s, which sort before every row,
    so a bond a merge adds to it may land before a partner of a smaller tag. Which bonds a
    list holds is the same; only their order needs this (every walk of a list in order is of
    a body held whole, whose partners are all in the set)."""
    rows = np.asarray(rows, dtype=np.int64)
    rows = rows[w.nbond[rows] > 1]
    if len(rows) == 0:
        return
    b = w.bonds[rows].astype(np.int64)
    key = np.where(b >= 0, spheres[np.clip(b, 0, len(spheres) - 1)], -2 - b)
    key[b == -1] = np.iinfo(np.int64).max  # the unused slots stay last
    w.bonds[rows] = np.take_along_axis(w.bonds[rows], np.argsort(key, axis=1, kind="stable"),
                                       axis=1)


def whole_limit(work, tables, whole_up_to):
    """The largest body a step's working set holds whole (members_of's whole_up_to): the
    given whole_up_to for the literal rules; every body for the readings, whose scans walk
    bodies, and under the bookkeeping audit, which rebuilds each record from its members
    (work: the run's entry.Work; tables: those the step resolves)."""
    from . import entry
    if work.kind != entry.LITERAL or tables.audit[AUDIT_ON] != 0.0:
        return np.iinfo(np.int64).max
    return whole_up_to


def capacity(spheres, partial):
    """Rows a working set's tables need: one a sphere, and a frame pool of rows // 2 + 1
    (tables.empty_tables) that holds every body in the set. A body held whole has two spheres
    or more there, but one held in part may have just one (its id sphere), and its split or
    merge cannot happen in the set: len(spheres) + len(partial) rows give the frames room."""
    return len(spheres) + (0 if partial is None else len(partial))


@inline
def _reset(w, n):
    """Tables w made ready to take a working set of n spheres in their first rows: no frame
    pool row in use (the set's bodies take rows again), the rows after the set's unused slots
    (size 0: what a loop over all slots, such as the totals the kernels take after a step,
    passes over), the change log's counts, NEED and NEED_WHY zero (its flags are cleared after
    each try, tables.clear_log)."""
    frame, size, changes = w.frame, w.size, w.changes
    for k in range(n):
        frame[k] = -1
    for k in range(n, size.shape[0]):
        size[k] = 0
    w.frames[0] = 0
    w.frames[1] = 0
    for i in range(changes.shape[0]):
        changes[i] = 0


def scatter(w, spheres, t):
    """The working set's state (gather's tables w, after its events) written back into t."""
    _scatter(as_ref(w), as_ref(t), spheres)


def _scatter(wref, tref, spheres):
    """scatter, w and t TablesRef. Returns the rows written (spheres and slots)."""
    none = np.zeros((0, 2), dtype=np.int64)
    every = np.arange(len(spheres), dtype=np.int64)
    _move(wref, tref, spheres, False, every, every, none, none)
    return 2 * len(spheres)


@kernel
def _scatter_logged(w, t, spheres):
    """scatter_logged, w and t TablesRef: the logged rows moved back, the log cleared
    (tables.clear_log); (spheres, slots) written."""
    ns, nsl = w.changes[0], w.changes[1]
    none = np.zeros((0, 2), dtype=np.int64)
    _move(w, t, spheres, False, w.sphere_log[:ns].astype(np.int64),
          w.slot_log[:nsl].astype(np.int64), none, none)
    clear_log(w)
    return ns, nsl


def scatter_logged(w, spheres, t):
    """scatter for a working set whose events ran with the change log on (Tables.changes
    LOG_ON; the kernels entry.divides admits, whose log islands.py relies on to be every row
    written): only the logged spheres and slots are written back, with the counters, dL_img
    and the audit, and the log is emptied. Returns the rows written (spheres, slots)."""
    ns, nsl = _scatter_logged(as_ref(w), as_ref(t), spheres)
    return int(ns), int(nsl)


@kernel
def _totals(tr):
    """flight.kinetic_totals of the tables behind the reference tr."""
    return kinetic_totals(tables_of(tr))


WHOLE_UP_TO = 64  # bodies of at most this many spheres are held whole
KEPT_ROWS = 4096  # a set's kept tables are made smaller only above this many rows


class WorkingSet:
    """A run's resolutions through working sets, and what they held.

    whole_up_to  bodies of at most this many spheres are held whole, larger ones in part
                 (members_of); the literal rules only: the readings and the energy check walk
                 the bodies they touch, so every body is held whole under them, and under the
                 bookkeeping audit
    steps, held, tries   steps resolved, spheres their working sets held (the last try's),
                 and tries (a try that needed a body held in part is followed by another)
    written      rows written back (spheres and slots: the change log's where the kernel
                 keeps one, scatter_logged; else every row held)
    stops        the stopped tries by the event that needed a body whole (tables.NEED_NAMES:
                 merge, scan, split)
    """

    def __init__(self, whole_up_to=WHOLE_UP_TO):
        self.whole_up_to = int(whole_up_to)
        self.steps = self.held = self.tries = self.written = 0
        self.stops = dict.fromkeys(NEED_NAMES, 0)
        # the set's tables, the same behind one reference, and a Work over them: kept
        self._w = self._wref = self._sub = self._of = None

    def _tables(self, tables, need, work, p):
        """The working set's tables (at least `need` rows, capacity), their TablesRef and a
        Work of the run's kernel over them: kept between tries and steps, so that neither their
        allocation nor their pages' first touch is paid each try; made again, twice as large,
        when a set outgrows them, or for other tables or parameters, and at twice the set when
        they have eight times its rows and more than KEPT_ROWS (the kernels' totals pass over
        every row: a set's tables sized by an early peak would cost that pass each step)."""
        of = (id(tables), work.kind, p.tobytes())
        rows = 0 if self._w is None else len(self._w.rad)
        if rows < need or self._of != of or (rows > 8 * need and rows > KEPT_ROWS):
            from . import entry
            rows = max(need, 2 * rows) if rows < need else 2 * need
            w = empty_tables(rows, tables.bonds.shape[1], tables.box, tables.mass_unit[0])
            w.mass_unit[:] = tables.mass_unit
            self._w, self._wref, self._of = w, as_ref(w), of
            self._sub = entry.Work(w, p, work.kind == entry.CHECKED)
        return self._w, self._wref, self._sub

    def resolve(self, tables, contacts, work, p):
        """entry.resolve on a step's touching pairs `contacts`, through a working set:
        gathered from `tables`, resolved by a Work of the same kernel, written back, and the
        step's totals taken over all of `tables`. A try whose events need a body held in part
        (ERR_NEED_BODY) wrote nothing back: the set is gathered again with that body whole.
        The same StepResult and tables as entry.resolve, bit for bit (frames by slot).
        The kernels are handed the tables behind references (work.ref, where `work` was made
        from `tables`), not the Tables: 1 against 8 us a call."""
        from . import entry  # entry imports the kernels; none of them imports this module
        contacts = np.ascontiguousarray(contacts, dtype=np.int64)
        if len(contacts) == 0:
            return entry.StepResult(entry.OK, 0, np.zeros(3), 0.0, 0.0, 0)
        tref = work.ref if tables is work.tables else as_ref(tables)
        up_to = whole_limit(work, tables, self.whole_up_to)
        whole = np.zeros(0, dtype=np.int64)
        local = np.empty((len(contacts), 2), dtype=np.int64)
        while True:
            spheres, partial = members_of(tref, contacts, len(contacts), up_to, whole)
            w, wref, sub = self._tables(tables, capacity(spheres, partial), work, p)
            _gather(tref, wref, spheres, partial, contacts, local)
            sub.energy[:] = work.energy
            logged = entry.divides(w, sub)  # its events log the rows they write
            w.changes[LOG_ON] = 1 if logged else 0
            got = entry.resolve(w, local, sub, p)
            self.tries += 1
            if got.code != ERR_NEED_BODY:
                break
            slot = spheres[w.changes[NEED] - 1]
            # each retry must hold one more body whole: a try that names a body it held whole
            # (members_of not holding what `whole` lists) would repeat itself for ever
            if slot in whole or slot not in partial:
                raise RuntimeError(f"working set: a try needed slot {slot} whole, which it held"
                                   " whole already")
            self.stops[NEED_NAMES[w.changes[NEED_WHY] - 1]] += 1
            whole = np.sort(np.append(whole, slot))
            # a stopped try may leave restructuring's marks (a scan before the stop): cleared
            sub.broken[:len(spheres)] = False
            clear_log(wref)
        self.steps += 1
        self.held += len(spheres)
        work.energy[:] = sub.energy
        bonds_in_tag_order(w, spheres, w.sphere_log[:int(w.changes[0])] if logged
                           else np.arange(len(spheres)))
        if logged:
            self.written += sum(_scatter_logged(wref, tref, spheres))
        else:
            self.written += _scatter(wref, tref, spheres)
        clear_log(wref)
        if got.code != entry.OK or got.impacts == 0:
            return got
        P, ke, mt = _totals(tref)
        return got._replace(P=P, ke=ke, mass=mt)


__all__ = ["members_of", "gather", "scatter", "scatter_logged", "capacity", "WorkingSet",
           "bonds_in_tag_order",
           "WHOLE_UP_TO"]
