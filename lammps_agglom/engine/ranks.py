"""A rank's tables in the decomposed engine (issue 19, stage 1), and a step's working set
selected, packed and made from them and written back into them: numpy around compiled
copies (a row's fields gathered into and scattered from packed matrices, _gather_columns and
_scatter_columns; the lookups of tags among a rank's rows, as_rows). A rank's first rows come
from the replicated tables here (RankTables: transitional), and the decomposed engine is to
build them from LAMMPS's per-atom arrays and the bodies' records.

    rank_set         the rows of a rank's tables (its own and ghost spheres and their
                     bodies' id spheres), from the replicated tables
    RankTables       one rank's tables carried from step to step: rows taken from another
                     rank (ghosts), a set's logged rows written back, new bodies' id rows
                     taken as their events make them, rows no longer needed dropped
    own_members      the spheres of a step's working set that a rank owns, selected from its
                     own tables: the union over the ranks is working.members_of's
    pack_rows, set_from_packed   a rank's rows of a step's set packed for one allgatherv
                     (indices as tags), and the set's tables made from every rank's
    fill_from_ranks  a step's working set filled from the ranks' packed rows: gather's from
                     the replicated tables, field for field
    resolve_on_ranks a step resolved through a set the ranks select and fill, with
                     WorkingSet's tries, and written back into every rank
    as_tags, as_rows an index of a rank's (or a set's) tables as tag - 1, and back
    tags_in_place    indices plus one in LAMMPS's per-atom arrays turned into tags

Free flight (flight.advance) and the touching test (contacts.touching) run on a rank's tables
unchanged and give the replicated tables' values on its rows, bit for bit: flight rotates
every body the rank holds from its record and places each member from its body's frame row
by row, never walking a member list, and the touching test reads the two spheres and their
aggregates' id rows (tests/engine/test_ranks.py).

Index fields of a rank's tables (SPHERE_INDICES, SLOT_INDICES) hold the row where the rank
holds that sphere, and -2 - s where it does not; -1 stays -1 (as_rows). Rows are in tag order
where RankTables.keep last made the tables, then in the order they were taken: flight and
the touching test are order-free, touching pairs are merged by tag (entry.merged_pairs), and
only the resolution needs tag order: a working set gets it through the tags
(fill_from_ranks), and an island is resolved in a rank's own tables only where its rows are
in it (rank_islands.local_islands).
"""
import functools
from typing import NamedTuple

import numpy as np
from numba import literal_unroll

from .jit import kernel
from .tables import FRAME_POOL, FREE_SPHERE_ROTATIONS, INDEX, Tables, empty_tables
from . import totals as exact
from .working import bonds_in_tag_order, gather, whole_limit

# The fields a set's rows carry between a rank's tables and the set: per sphere and per slot,
# those whose values are indices (translated through tags) and the rest; and a body's frame,
# by slot. working._move copies the same fields (tests/engine/test_ranks.py compares the two).
SPHERE_VALUES = ("pos", "rad", "mass", "off", "nbond", "imgdelta")
SPHERE_INDICES = ("agg", "nxt", "prv", "bonds")
SLOT_VALUES = ("size", "Mq", "M", "X", "V", "W", "L", "Ib", "plain", "reach", "bond_ratio")
SLOT_INDICES = ("head", "tail")
FRAME_FIELDS = FRAME_POOL
# Tables' fields by what they are sized by, for RankTables' growth: a row (sphere or slot, and
# the work arrays by row), a frame pool row, neither (copied whole)
WORK_FIELDS = ("scratch", "search", "logged", "sphere_log", "slot_log")  # the kernels' scratch
ROW_FIELDS = (SPHERE_VALUES + SPHERE_INDICES + SLOT_VALUES + SLOT_INDICES + ("frame",)
              + WORK_FIELDS)
POOL_FIELDS = FRAME_POOL + ("frame_free",)
WHOLE_FIELDS = tuple(f for f in Tables._fields if f not in ROW_FIELDS + POOL_FIELDS)

_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


def rank_set(t, spheres):
    """The rows of one rank's tables, from the replicated tables t: (the spheres `spheres`
    (tag - 1: a rank's owned and ghost atoms) and the id sphere of each body they hold a
    member of, sorted; the bodies that these hold in part, sorted). gather(t, rows, no_pairs,
    partial) gives the rank's tables: those bodies' records, frames and id rows, and the rows
    of its spheres. A transitional builder: it reads the replicated tables (O(N_s))."""
    spheres = np.asarray(spheres, dtype=np.int64)
    size = t.size
    rows = np.union1d(spheres, t.agg[spheres])
    bodies = rows[size[rows] >= 2]
    held = np.bincount(t.agg[rows], minlength=len(size))
    partial = bodies[held[bodies] < size[bodies]]
    return rows, partial.astype(np.int64)


def as_tags(v, rows):
    """Indices of tables whose rows are the spheres `rows` (tag - 1, in any order) as
    tag - 1: -1 stays -1, and an index outside them (-2 - s) is s."""
    v = np.asarray(v, dtype=np.int64)
    out = np.empty(v.shape, dtype=np.int64)
    _tags_of(np.ascontiguousarray(v).reshape(-1), np.ascontiguousarray(rows, dtype=np.int64),
             out.reshape(-1))
    return out


def row_index(rows):
    """What as_rows looks tags up in: (np.argsort(rows), rows sorted, bucket starts, bucket
    shift: the sorted rows cut into at most len(rows) buckets of 2^shift tags each, so that
    a lookup bisects one bucket, at most about two rows for tags spread over their range,
    not all of them). The three arrays are INDEX (32 bits, as the tables' indices: a row,
    a tag - 1 and a bucket's start all fit), 6 MB a rank less than 64 bits at 10^6 spheres
    and np 2."""
    order = np.argsort(rows, kind="stable").astype(INDEX)
    return order, *_buckets(np.asarray(rows, dtype=INDEX)[order])


def _index_appended(index, tags, n):
    """row_index of rows whose first n have the row_index `index` and the rest are the
    spheres `tags` (none among the first): the same arrays as row_index would make (the
    rows are distinct, so their sorted order is one), the tags merged into the sorted
    rows rather than all sorted again."""
    order, srt = index[:2]
    add = np.argsort(tags, kind="stable")
    out_order = np.empty(len(srt) + len(tags), dtype=INDEX)
    out_srt = np.empty_like(out_order)
    _merge_rows(order, srt, (n + add).astype(INDEX), np.asarray(tags, dtype=INDEX)[add],
                out_order, out_srt)
    return (out_order, *_buckets(out_srt))


@kernel
def _merge_rows(order, srt, more_order, more_srt, out_order, out_srt):
    """The sorted rows srt (their rows order) and the sorted new ones more_srt (rows
    more_order), none the same, merged in one pass into out_srt and out_order (two
    np.insert after a searchsorted gave the same arrays at about twice the cost)."""
    i = j = 0
    for k in range(len(out_srt)):
        if j == len(more_srt) or (i < len(srt) and srt[i] < more_srt[j]):
            out_srt[k], out_order[k] = srt[i], order[i]
            i += 1
        else:
            out_srt[k], out_order[k] = more_srt[j], more_order[j]
            j += 1


def sorted_index(srt):
    """row_index of rows that are sorted already."""
    return np.arange(len(srt), dtype=INDEX), *_buckets(np.asarray(srt, dtype=INDEX))


def _buckets(srt):
    """(srt, starts, shift) of the sorted rows srt: the smallest shift that cuts their tag
    range into at most len(srt) buckets of 2^shift tags (bucket (s - srt[0]) >> shift: a
    shift, where a division of the tag range into len(srt) equal buckets cost an integer
    division per row and per lookup: 0.54 ms for 55 000 rows, measured), and starts[b], the
    first row in bucket b or later (one more entry than there are buckets)."""
    n = len(srt)
    if n == 0:
        return srt, np.zeros(1, dtype=INDEX), np.int64(0)
    span = int(srt[-1]) - int(srt[0])
    shift = 0
    while (span >> shift) + 1 > n:
        shift += 1
    starts = np.empty((span >> shift) + 2, dtype=INDEX)
    _bucket_starts(srt, shift, starts)
    return srt, starts, np.int64(shift)


def as_rows(tags, rows, index=None):
    """tag - 1 as indices of tables whose rows are `rows` (in any order): -1 stays -1, a tag
    not among them is encoded -2 - s. index: row_index(rows), where the caller keeps it
    (RankTables.index)."""
    tags = np.asarray(tags, dtype=np.int64)
    order, srt, starts, shift = row_index(rows) if index is None else index
    out = np.empty(tags.shape, dtype=np.int64)
    _rows_of(np.ascontiguousarray(tags).reshape(-1), order, srt, starts, shift,
             out.reshape(-1))
    return out


@kernel
def _tags_of(v, rows, out):
    """as_tags of v (flat) into out."""
    for k in range(len(v)):
        i = v[k]
        out[k] = rows[i] if i >= 0 else (-1 if i == -1 else -2 - i)


@kernel
def tags_in_place(a, rows):
    """Indices plus one (exchange.write_atoms' aggregate ids and bond partners: 0 none) of
    tables whose rows are the spheres `rows`, in the (n, k) array a, turned into tags (tag =
    tag - 1 plus one; 0 stays 0, an index outside the rows, -2 - s plus one, becomes s + 1)."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            v = a[i, j]
            if v >= 1:
                a[i, j] = rows[v - 1] + 1
            elif v < 0:
                a[i, j] = -v


@kernel
def _bucket_starts(srt, shift, starts):
    """starts[b]: the first of the sorted rows srt (n > 0) in bucket b or later, bucket
    (s - srt[0]) >> shift, i.e. the number of rows in the buckets before b; its last entry,
    after the last bucket, n. Counted and summed, with no branch on the rows (a walk that
    filled the starts bucket by bucket cost 0.23 against 0.08 ms for 55 000 rows, measured:
    a bucket holds 0, 1 or 2 rows at random)."""
    for b in range(len(starts)):
        starts[b] = 0
    lo = srt[0]
    for k in range(len(srt)):
        starts[((srt[k] - lo) >> shift) + 1] += 1
    acc = 0
    for b in range(len(starts)):
        acc += starts[b]
        starts[b] = acc


@kernel
def _rows_of(tags, order, srt, starts, shift, out):
    """as_rows of tags (flat) into out (row_index's order, srt, starts, shift): the row of each
    sphere s >= 0 (tag - 1) found by bisecting its bucket (_bucket_starts) in srt (the rows
    sorted; order, their rows), -2 - s where it has none, -1 for -1. The lookup is written
    out in the loop: as an inlined helper called for each tag it cost twice as much (61
    against 29 ms for 10^6 tags in 55 000 rows, measured; likely numba's reference counts of
    the arrays at every call)."""
    n = len(srt)
    for k in range(len(tags)):
        s = tags[k]
        if s < 0:
            out[k] = -1
            continue
        r = -1
        if n > 0 and srt[0] <= s <= srt[n - 1]:
            b = (s - srt[0]) >> shift
            lo, hi = starts[b], starts[b + 1]
            while lo < hi:
                mid = (lo + hi) >> 1
                if srt[mid] < s:
                    lo = mid + 1
                else:
                    hi = mid
            if lo < n and srt[lo] == s:
                r = order[lo]
        out[k] = r if r >= 0 else -2 - s


@kernel
def _recoded(v, order, srt, starts, shift):
    """The encoded indices -2 - s of v (flat, in place) whose sphere s has a row now
    (row_index's order, srt, starts, shift): that row (_rows_of, which leaves the others as
    they are: a sphere without a row is -2 - s again)."""
    # one pass over v: `at` is sized for all of v but only its first m entries are written
    # (the memory of the rest is never touched); counting first cost a second pass
    at = np.empty(len(v), dtype=np.int64)
    m = 0
    for k in range(len(v)):
        if v[k] < -1:
            at[m] = k
            m += 1
    tags = np.empty(m, dtype=np.int64)
    for q in range(m):
        tags[q] = -2 - v[at[q]]
    rows = np.empty(m, dtype=np.int64)
    _rows_of(tags, order, srt, starts, shift, rows)
    for q in range(m):
        v[at[q]] = rows[q]


def _frame_rows(t, slots):
    """tables.frame_row for each of the distinct slots `slots` (numpy, in their order: the
    same pool rows as one call after another). Returns their frame pool rows."""
    f = t.frame[slots].copy()
    need = np.flatnonzero(f < 0)
    free = int(t.frames[1])
    take = min(free, len(need))
    f[need[:take]] = t.frame_free[free - take:free][::-1]
    t.frames[1] = free - take
    rest = need[take:]
    f[rest] = int(t.frames[0]) + np.arange(len(rest))
    t.frames[0] += len(rest)
    t.frame[slots] = f
    return f


def _drop_frames(t, slots):
    """tables.drop_frame for each of the distinct slots `slots` (numpy, in their order)."""
    f = t.frame[slots]
    has = f >= 0
    g = f[has]
    m = int(t.frames[1])
    t.frame_free[m:m + len(g)] = g
    t.frames[1] = m + len(g)
    t.frame[slots[has]] = -1


@kernel
def _through(v, to_new, rows, out):
    """Indices v (flat) of tables whose rows are the spheres `rows` through to_new (each
    row's new row, -1 where it is dropped) into out: a dropped row's becomes -2 - s, and -1
    and the encoded ones (-2 - s) stay."""
    for k in range(len(v)):
        x = v[k]
        if x >= 0:
            y = to_new[x]
            out[k] = y if y >= 0 else -2 - rows[x]
        else:
            out[k] = x


class RankTables:
    """One rank's tables, carried from step to step.

    rows     (n,) int64: the sphere (tag - 1) of each row: in tag order as keep leaves them,
             then in the order they were taken.
             They hold the rank's own and ghost spheres and the id sphere of every body
             they hold a member of (a body's record is on the ranks that hold a member),
             and rows no longer needed until keep drops them
    tables   Tables of at least n rows. The rows past n are as gather or empty_tables leave
             them, a free sphere at rest (flight moves it by nothing, its bound is 0); index
             fields as as_rows gives them (the module's docstring)
    taken    rows taken after the first: ghosts (take) and new bodies' id rows (write)
    work     the entry.Work of these tables, for the islands a rank resolves in them
             (rank_islands.local_islands; made again when the tables are), or None
    ordered  the first rows known to be in increasing tag order: keep puts them all in it
             again once more than its slack have been taken after them (an island is
             resolved in these tables only where its rows are in tag order)
    """

    def __init__(self, t, spheres):
        """From the replicated tables t, with the rows rank_set gives for `spheres` (a
        transitional start: the decomposed engine builds them from LAMMPS's arrays)."""
        rows, partial = rank_set(t, spheres)
        self.rows = rows
        self.tables = gather(t, rows, _NO_PAIRS, partial)[0]
        self.taken = 0
        self.work = None
        self.ordered = len(rows)
        self._recode()  # the heads of the bodies held in part as the rows give them

    @classmethod
    def from_rows(cls, rows, tables):
        """The rank's tables as they are: `tables` holding the spheres `rows` (tag - 1) in
        rows 0..len(rows) - 1, index fields as as_rows gives them (tables of free spheres,
        state.free_spheres(rows=): each its own aggregate)."""
        self = cls.__new__(cls)
        self.rows = np.asarray(rows, dtype=np.int64)
        self.tables = tables
        self.taken = 0
        self.work = None
        self.ordered = len(rows) if np.all(np.diff(self.rows) > 0) else 0
        return self

    def __len__(self):
        return len(self.rows)

    @property
    def rows(self):
        return self._rows

    @rows.setter
    def rows(self, rows):
        self._rows = rows
        self._index = None

    @property
    def index(self):
        """row_index(rows), kept until the rows change (as_rows' lookups)."""
        if self._index is None:
            self._index = row_index(self._rows)
        return self._index

    def take(self, tags, src):
        """The spheres `tags` (tag - 1) that this rank lacks, and the id rows it lacks of
        their bodies, from the rank tables src that hold them (their owner's), packed and
        taken as take_packed takes them. Returns how many rows were taken."""
        tags = np.unique(np.asarray(tags, dtype=np.int64))
        j = as_rows(tags, src.rows, src.index)
        if np.any(j < 0):
            raise ValueError("RankTables.take: a sphere that the source tables do not hold")
        tags = np.union1d(tags, as_tags(src.tables.agg[j], src.rows))
        tags = tags[as_rows(tags, self.rows, self.index) < 0]
        return self.take_packed([pack_rows(src, tags)])

    def lacking_records(self):
        """The id spheres (tag - 1, sorted) of the bodies that a row here is a member of whose
        id row this rank lacks: what it must take next (every body whose member a rank holds
        has its record there). Empty after take (which takes them with the spheres), keep and
        write_packed; after take_packed of spheres alone, the ids to ask their owners for."""
        a = self.tables.agg[:len(self.rows)]
        return np.unique(-2 - a[a < -1])

    def take_packed(self, packs):
        """Rows packed by other ranks (pack_rows' triples, of spheres this rank lacks: what
        LAMMPS's ghost exchange and the engine's per-atom values are to bring) taken as new
        rows: their per-sphere fields, their slots' records and frames. Returns how many
        rows were taken."""
        tags = np.concatenate([pk[0][:, 0] for pk in packs]) if packs else np.zeros(0, int)
        if len(tags) == 0:
            return 0
        if len(np.unique(tags)) != len(tags) or np.any(as_rows(tags, self.rows, self.index) >= 0):
            raise ValueError("RankTables.take_packed: rows of spheres held already, or twice")
        self._append(tags, sum(int(np.count_nonzero(pk[0][:, -1])) for pk in packs))
        _unpack(packs, self.tables, self.rows, self.index)
        self._recode()
        return len(tags)

    def write(self, w, spheres):
        """A working set's rows that its events logged (w after them, with its change log on;
        spheres: the set's, tag - 1) written into these tables where they hold the row
        (write_packed of logged_rows), and the set's counters, dL_img and audit in place of
        the rank's: every rank resolved the same set, so they stay the same on all. Returns
        how many rows were taken."""
        took = self.write_packed([logged_rows(w, spheres)])
        for f in ("count", "dL_img", "audit"):
            getattr(self.tables, f)[:] = getattr(w, f)
        return took

    def wanted(self, told):
        """Of the rows a resolver's events wrote (Logged.told's three arrays, tag - 1), those
        this rank takes, as write_packed takes them: the logged spheres and slots it holds a
        row of, and the bodies whose id row it lacks that a logged sphere it holds joined;
        as their places in each of told's arrays (increasing: Logged.packed takes them so,
        with no search of the tags)."""
        spheres, slots, bodies = told
        held = as_rows(spheres[:, 0], self.rows, self.index) >= 0
        lacking = ((as_rows(bodies, self.rows, self.index) < 0)
                   & np.isin(bodies, spheres[held, 1]))
        return (np.flatnonzero(held), np.flatnonzero(as_rows(slots, self.rows, self.index) >= 0),
                np.flatnonzero(lacking))

    def write_packed(self, shares):
        """What sets' events wrote (logged_rows' triples of packs, one for each set, of
        disjoint sets) written into these tables where they hold the row, indices translated
        through tags: the spheres' fields of the logged spheres, the slots' records of the
        logged slots. A logged body whose id row the rank lacks and that a logged sphere it
        holds is now a member of (a merge, a split) is taken first, whole from the set's row:
        a body's record is on every rank that holds a member. Returns how many rows were
        taken."""
        if not shares:
            return 0
        spheres, slots, bodies = ([sh[q] for sh in shares] for q in range(3))
        bodies = _joined(bodies)
        ints = _joined(spheres)[0]
        # the aggregates (column 1: agg as tag - 1, _layout) of the logged spheres held here
        joins = ints[as_rows(ints[:, 0], self.rows, self.index) >= 0, 1]
        ids = bodies[0][:, 0]
        lacking = (as_rows(ids, self.rows, self.index) < 0) & np.isin(ids, joins)
        # room for a frame for every logged body: one the rank holds as a free sphere may
        # have become a body's id
        frames = sum(int(np.count_nonzero(pk[0][:, -1])) for pk in slots)
        j = self._append(bodies[0][lacking, 0], frames)
        if len(j):
            _unpack_at(*_some(bodies, lacking), self.tables, self.rows, self.index, j)
            self._recode()
        for packs, sph in ((spheres, True), (slots, False)):
            ints, floats, framed = _joined(packs)
            k = as_rows(ints[:, 0], self.rows, self.index)
            has = k >= 0
            _unpack_at(*_some((ints, floats, framed), has, slots=not sph), self.tables,
                       self.rows, self.index, k[has], spheres=sph, slots=not sph)
        return len(j)

    def keep(self, spheres, slack=0.0):
        """Only the rows of the spheres `spheres` (tag - 1: the rank's own and ghost atoms, as
        LAMMPS's reneighbouring leaves them, and any the caller still reads) and the id rows
        of their bodies kept, in increasing tag order, in the tables' own arrays (one field's
        copy at a time; tables made again with room to grow, roomy, only where they have more
        than twice that): ghosts that no candidate needs any more are dropped, and the
        records of bodies no sphere kept is a member of, their frames given back to the pool.
        The rows no longer used are left blank (blank_rows), and every row's work arrays as
        new tables have them. slack: the rows are put in order again only when more than this
        share of them could be dropped, or were taken after the ordered ones (at O(rows) cost;
        a row held beyond need is kept current as every row is, by flight and by every set's
        write-back, so holding it changes no value). Returns how many rows were dropped."""
        t, n = self.tables, len(self.rows)
        keep = np.isin(self.rows, spheres)
        a = t.agg[:n][keep]
        keep[a[a >= 0]] = True  # their bodies' id rows (every member's is held)
        keep = np.flatnonzero(keep)
        if n - len(keep) <= slack * n and n - self.ordered <= slack * n:
            return 0
        dropped = np.ones(n, dtype=np.bool_)
        dropped[keep] = False
        _drop_frames(t, np.flatnonzero(dropped))
        keep = keep[np.argsort(self.rows[keep], kind="stable")]
        rows, m = self.rows[keep], len(keep)
        # in place while the tables are not much larger than the rows kept need: one field's
        # copy at a time, no second tables beside these (made again, old and new would be held
        # at once, the run's peak at a first reneighbouring: engine.md "Memory per sphere")
        here = len(t.rad) <= 2 * roomy(m)
        g = t if here else empty_tables(roomy(m), t.bonds.shape[1], t.box, t.mass_unit[0],
                                        pool=1)
        # field by field: the values and each slot's pool row as they are, the indices
        # through the old row -> new row map (a row dropped becomes -2 - s); the frame pool is
        # the old tables' own, the dropped bodies' rows given back
        to_new = np.full(n, -1, dtype=np.int64)
        to_new[keep] = np.arange(m)
        for f in SPHERE_VALUES + SLOT_VALUES + ("frame",):
            getattr(g, f)[:m] = getattr(t, f)[keep]
        for f in SPHERE_INDICES + SLOT_INDICES:
            a = getattr(t, f)[keep]
            out = np.empty_like(a)
            _through(a.reshape(-1), to_new, self.rows, out.reshape(-1))
            getattr(g, f)[:m] = out
        if here:  # the rows no longer used, and every row's work arrays, as made afresh
            blank_rows(t, m, n, ROW_FIELDS)
            blank_rows(t, 0, m, WORK_FIELDS)
        else:
            g = g._replace(**{f: getattr(t, f) for f in POOL_FIELDS + ("frames",)})
            for f in ("count", "dL_img", "mass_unit", "audit"):
                getattr(g, f)[:] = getattr(t, f)
            self.work = None  # its Work holds the old tables
        g.size[m:] = 0
        self.rows, self.tables = rows, g
        self.ordered = len(rows)
        return n - len(rows)

    def frame_room(self, frames):
        """Room in the frame pool for `frames` more bodies (tables.frame_row: rows given back
        first, then new ones), the pool grown where it lacks it (its arrays alone: the rows'
        are kept, not copied): the kernels that resolve islands in these tables take pool
        rows unchecked."""
        t = self.tables
        need = int(t.frames[0]) - int(t.frames[1]) + frames
        if need > len(t.Q):
            self.tables = _grown(t, len(t.rad), roomy(need))
            self.work = None  # its Work holds the old tables: they go once the caller's do

    def _append(self, tags, frames):
        """Rows for the spheres `tags` after the last, the tables grown to hold them and
        `frames` more frames (tables.frame_row: a row given back, or the next new one).
        Returns the new rows."""
        tags = np.asarray(tags, dtype=np.int64)
        n, m = len(self.rows), len(tags)
        t = self.tables
        cap, pool = len(t.rad), len(t.Q)
        need = int(t.frames[0]) + frames  # pool rows in use at most after the frames
        if n + m > cap or need > pool:
            self.tables = _grown(t, max(cap, roomy(n + m)) if n + m > cap else cap,
                                 max(pool, roomy(need)) if need > pool else pool)
            self.work = None  # its Work holds the old tables: they go once the caller's do
        if m == 0:  # the rows, and so their index and what is kept of them, stay
            return np.arange(n, n)
        index = self._index
        self.rows = np.concatenate([self.rows, tags])
        if index is not None:  # the new tags merged into the sorted ones: no sort of all
            self._index = _index_appended(index, tags, n)
        self.taken += m
        return np.arange(n, n + m)

    def _recode(self):
        """Every index field of the rows in use as as_rows gives it for the rows now held: an
        index encoded -2 - s before s was taken becomes s's row."""
        n, t = len(self.rows), self.tables
        for f in SPHERE_INDICES + SLOT_INDICES:
            # rows are only appended between recodes, so an index of a held row stays right:
            # only the encoded ones (-2 - s) are looked up, in one compiled pass a field
            a = getattr(t, f)[:n]
            if not a.flags.c_contiguous:
                raise ValueError(f"RankTables: {f} is not one block of memory")
            _recoded(a.reshape(-1), *self.index)


class Logged(NamedTuple):
    """What a set's events wrote (w after them, its change log on; spheres: its rows'
    spheres, tag - 1), chosen as `logged` chooses it and kept unpacked until the ranks
    that hold its rows have said which they take (rank_islands: a resolver packs for each
    rank only those): the rows of the logged spheres (ks), of the logged slots (ka) and of
    the bodies that go whole (kb)."""
    w: object
    spheres: np.ndarray
    ks: np.ndarray
    ka: np.ndarray
    kb: np.ndarray

    def told(self):
        """What the ranks are told of these rows (RankTables.wanted reads it), tag - 1: the
        logged spheres' tags and their aggregates' now ((k, 2)), the logged slots' tags, the
        tags of the bodies that go whole."""
        s = self.spheres
        return (np.stack([s[self.ks], as_tags(self.w.agg[self.ks], s)], axis=1),
                s[self.ka], s[self.kb])

    def counts(self):
        """How many rows of each kind told names (logged spheres, slots, bodies)."""
        return len(self.ks), len(self.ka), len(self.kb)

    def packed(self, want=None):
        """logged_rows' three packs, of the rows `want` names (RankTables.wanted's three
        arrays: places in told's spheres, slots, bodies) or, None, of all."""
        w, s = self.w, self.spheres
        ks, ka, kb = self.ks, self.ka, self.kb
        if want is not None:
            ks, ka, kb = (k[at] for k, at in zip((ks, ka, kb), want))
        return (_pack(w, s, ks, s[ks], slots=False), _pack(w, s, ka, s[ka], spheres=False),
                _pack(w, s, kb, s[kb]))


def logged(w, spheres, agg=None):
    """What a working set's events wrote (w after them, its change log on; spheres: the set's,
    tag - 1), as Logged: the logged spheres, the logged slots, and the bodies that go whole,
    those that a rank holding a member of one now may lack. agg: the aggregates of the set's
    rows before its events; then only the bodies that a logged sphere joined (its aggregate
    changed to them: a merge's id, a split's new ones), as a rank that held a member before
    holds the record; None: every logged body."""
    ks = w.sphere_log[:int(w.changes[0])].astype(np.int64)
    ka = w.slot_log[:int(w.changes[1])].astype(np.int64)
    if agg is None:
        kb = ka[w.size[ka] >= 2]
    else:
        now = w.agg[ks].astype(np.int64)
        kb = np.unique(now[now != agg[ks]])
        kb = kb[w.size[kb] >= 2]
    return Logged(w, np.asarray(spheres, dtype=np.int64), ks, ka, kb)


def logged_rows(w, spheres, agg=None):
    """What a working set's events wrote (logged's rows), packed for the ranks that hold its
    rows (RankTables.write_packed), indices as tags: (the logged spheres' per-sphere fields,
    the logged slots' records and frames, the whole rows of the bodies that go whole)."""
    return logged(w, spheres, agg).packed()


def nothing_logged(t):
    """A Logged of no rows, of tables like t (a rank that resolved no island)."""
    e = np.zeros(0, dtype=np.int64)
    return Logged(t, e, e, e, e)


def _joined(packs):
    """Packs of the same layout as one."""
    if len(packs) == 1:
        return packs[0]
    return tuple(np.concatenate([pk[q] for pk in packs]) for q in range(3))


def _some(pack, keep, slots=True):
    """The rows `keep` (bool) of a pack, with the frames of those of them whose frame flag is
    set (a pack without slots has no frames)."""
    ints, floats, frames = pack
    if not slots:
        return ints[keep], floats[keep], frames
    flag = ints[:, -1] != 0
    at = np.cumsum(flag) - 1
    return ints[keep], floats[keep], frames[at[keep & flag]]


def roomy(n):
    """Rows for tables that hold n and grow: a quarter more (geometric, so that the copies of
    growth stay O(1) a row, without the doubling's idle half of the largest tables)."""
    return n + n // 4 + 16


def count_free_rotations(t, n_spheres, members):
    """After a flight of a rank's tables t (flight.advance): it counted the free spheres whose
    rotation it skipped as its rows outside the bodies it holds (tables.SKIPS); the scene's
    are its n_spheres less the `members` of all its bodies. Corrects the count to the
    replicated flight's, the same on every rank."""
    size = t.size
    held = int(size[size >= 2].sum())
    t.count[FREE_SPHERE_ROTATIONS] += n_spheres - members - (len(t.agg) - held)


def body_change(t, size):
    """The bodies a resolution changed in tables t (their change log on; size: t.size before
    it): the sizes of the logged slots that are bodies now, and minus those that were bodies
    before (aggregates of >= 2 spheres; int64): what every rank's count of bodies by size
    takes from the ranks that resolved (RankEngine)."""
    ka = t.slot_log[:int(t.changes[1])].astype(np.int64)
    now, was = t.size[ka].astype(np.int64), size[ka].astype(np.int64)
    return np.concatenate([now[now >= 2], -was[was >= 2]])


def take_image_changes(t, own, n):
    """The image-flag changes a step's merges left in tables t (Tables.imgdelta) of the rows
    0..n - 1: (the rows of them that `own` (bool over the rows) marks, their changes
    ((k, 3) copies)), every row's cleared, as the driver clears the replicated tables'.
    One compiled pass over the rows (_image_rows)."""
    rows = np.empty(n, dtype=np.int64)
    rows = rows[:_image_rows(t.imgdelta, own, n, rows)]
    return rows, t.imgdelta[:0].copy() if len(rows) == 0 else _cleared(t.imgdelta, rows)


def _cleared(imgdelta, rows):
    out = imgdelta[rows].copy()
    imgdelta[rows] = 0
    return out


@kernel
def _image_rows(imgdelta, own, n, out):
    """The rows 0..n - 1 of imgdelta with a change that `own` marks into out (their count
    returned); every other row's change cleared."""
    k = 0
    for i in range(n):
        if imgdelta[i, 0] != 0 or imgdelta[i, 1] != 0 or imgdelta[i, 2] != 0:
            if own[i]:
                out[k] = i
                k += 1
            else:
                for r in range(3):
                    imgdelta[i, r] = 0
    return k


# the rows blank_rows makes at a time: tables of 22 MB at most (338 B a row at max_bonds 12),
# of which the fields that are not zeros are written
BLANK_ROWS = 1 << 16


def blank_rows(t, first, end, fields):
    """Rows first..end - 1 of the per-row `fields` of t as empty_tables makes them (a free
    sphere at rest, its own aggregate), in place: from tables of BLANK_ROWS rows at a time
    (empty_tables makes every field, so a chunk at a time keeps that transient small)."""
    for lo in range(first, end, BLANK_ROWS):
        hi = min(end, lo + BLANK_ROWS)
        e = empty_tables(hi - lo, t.bonds.shape[1], t.box, pool=1, first=lo)
        for f in fields:
            getattr(t, f)[lo:hi] = getattr(e, f)


def _grown(t, cap, pool):
    """Tables of `cap` rows and `pool` frame pool rows holding t's rows and frame pool rows
    unchanged; the rows past t's a free sphere at rest (size 0), as gather leaves unused
    rows. A group whose size stays (the rows', the pool's) keeps t's arrays, not copied: a
    pool grown alone copies no row."""
    n, had = len(t.rad), len(t.Q)
    rows, rooms = cap != n, pool != had
    g = empty_tables(cap if rows else 0, t.bonds.shape[1], t.box, t.mass_unit[0],
                     pool=pool if rooms else 0)
    kept = {}
    for fields, grows, size in ((ROW_FIELDS, rows, n), (POOL_FIELDS, rooms, had)):
        for f in fields:
            if grows:
                getattr(g, f)[:size] = getattr(t, f)
            else:
                kept[f] = getattr(t, f)
    for f in WHOLE_FIELDS:
        getattr(g, f)[...] = getattr(t, f)
    g = g._replace(**kept)
    g.size[n:] = 0
    return g


def own_members(rank, mine, contacts, aggs, sizes, whole_up_to, whole):
    """The spheres of a step's working set that this rank owns, from its own tables:
    working.members_of's selection made by each rank for its spheres (the union over the
    ranks is members_of's, and each sphere has one owner). contacts: the step's touching pairs
    (tag - 1, merged), aggs: their spheres' aggregates (slots; what the gathered pairs carry
    from the ranks that found them; sizes: those aggregates' sizes, from the same ranks, which
    hold their records); mine: the bool over the rank's rows of the spheres it owns;
    whole_up_to and whole (sorted slots) as members_of's. A body named by the pairs is held
    whole when it has at most whole_up_to spheres or is in `whole`. Held whole, the rank gives
    the members it owns, found by their aggregate, not by walking the member list, which
    crosses ranks; held in part, those it owns of its id sphere, its tail and its spheres in
    the pairs (a rank without the body's record holds none of its members). Returns (the
    rank's spheres, sorted; the slots held in part, sorted: the same on every rank)."""
    rows, t, n = rank.rows, rank.tables, len(rank)
    named, first = np.unique(np.asarray(aggs, dtype=np.int64), return_index=True)
    j = as_rows(named, rows, rank.index)
    size = np.asarray(sizes).ravel()[first]
    held_whole = (size <= whole_up_to) | np.isin(named, whole)
    partial = named[~held_whole]
    # the bodies held whole that have a row here (a free sphere without one is no sphere of
    # this rank's), and the rank's spheres whose aggregate is one of them: one compiled pass
    flag = np.zeros(n, dtype=np.bool_)
    jw = j[held_whole]
    flag[jw[jw >= 0]] = True
    picked = np.empty(n, dtype=np.int64)
    picked = rows[picked[:owned_members(t.agg, mine, flag, n, picked)]]
    contacts = np.asarray(contacts, dtype=np.int64).ravel()
    jp = j[~held_whole]
    reads = np.concatenate([partial, as_tags(t.tail[jp[jp >= 0]], rows),
                            contacts[np.isin(np.asarray(aggs).ravel(), partial)]])
    k = as_rows(reads, rows, rank.index)
    return np.union1d(picked, reads[k >= 0][mine[k[k >= 0]]]), partial


@kernel
def owned_members(agg, mine, flag, n, out):
    """The rows i < n with mine[i] whose aggregate's row agg[i] is flagged, into out, in
    order. Returns how many."""
    c = 0
    for i in range(n):
        a = agg[i]
        if mine[i] and a >= 0 and flag[a]:
            out[c] = i
            c += 1
    return c


def resolve_on_ranks(ranks, owned, contacts, aggs, sizes, work, p, whole_up_to,
                     allgather=None, with_totals=False):
    """A step's touching pairs resolved through a working set that the ranks select
    (own_members), pack (pack_rows) and make (set_from_packed), with its change log on, and
    written back into every rank (RankTables.write): WorkingSet.resolve's tries, with each
    try's selection made by the ranks. ranks, owned: the RankTables this process holds and
    the bool over each one's rows of its own spheres; aggs, sizes: the aggregates of the
    pairs' spheres and their sizes (own_members'); allgather: None when the process holds
    every rank (the packs are all here), or a collective that gives every process the list of
    each one's packs (mpi4py's comm.allgather): each try is then one collective round, and
    every process resolves the same set. work: the run's entry.Work (its kernel and the energy
    check's totals, which go on from the set's); whole_up_to as WorkingSet's (every body whole
    under the other rules and the audit). A try whose events need a body held in part is
    followed by one that holds it whole. Returns (the set's StepResult, its totals aside;
    tries; rows the ranks here took; bytes they packed over the tries, packed_bytes); with
    with_totals also the change the step made to the exact totals of the live slots
    (totals.limbs_of's (NTOTALS, NLIMBS) limbs, the set's live slots after less before: the
    slots outside it did not change; None where a term is not finite) and the bodies it
    changed (body_change), the same on every process."""
    from . import entry
    from .tables import ERR_NEED_BODY, LOG_ON, NEED
    whole_up_to = whole_limit(work, ranks[0].tables, whole_up_to)
    whole = np.zeros(0, dtype=np.int64)
    tries = sent = 0
    while True:
        picks = [own_members(rank, mine, contacts, aggs, sizes, whole_up_to, whole)
                 for rank, mine in zip(ranks, owned)]
        here = [pack_rows(rank, s) for rank, (s, _) in zip(ranks, picks)]
        sent += packed_bytes(here)
        packs = here if allgather is None else [pk for got in allgather(here) for pk in got]
        partial = picks[0][1]  # the same on every rank
        spheres = np.sort(np.concatenate([pk[0][:, 0] for pk in packs]))
        w = set_from_packed(packs, spheres, partial, ranks[0].tables)
        w.changes[LOG_ON] = 1
        sub = entry.Work(w, p, work.kind == entry.CHECKED)
        sub.energy[:] = work.energy
        if with_totals:  # the set's live slots as the try found them
            old = exact.partial_totals(w, np.flatnonzero(w.size > 0))
            size = w.size.copy()
        got = entry.resolve(w, np.searchsorted(spheres, contacts), sub, p)
        tries += 1
        if got.code != ERR_NEED_BODY:
            break
        slot = spheres[w.changes[NEED] - 1]
        if slot in whole or slot not in partial:  # as WorkingSet.resolve: no endless retry
            raise RuntimeError(f"resolve_on_ranks: a try needed slot {slot} whole, which it "
                               "held whole already")
        whole = np.sort(np.append(whole, slot))
    work.energy[:] = sub.energy
    bonds_in_tag_order(w, spheres, w.sphere_log[:int(w.changes[0])])
    took = sum(rank.write(w, spheres) for rank in ranks)
    if not with_totals:
        return got, tries, took, sent
    new = exact.partial_totals(w, np.flatnonzero(w.size > 0))
    return (got, tries, took, sent, (None if old is None or new is None else new - old),
            body_change(w, size))


@functools.lru_cache(maxsize=None)
def _layout(max_bonds, spheres=True, slots=True):
    """The packed layout of a row (pack_rows) of tables with max_bonds bonds a sphere (no
    other width varies), for its per-sphere fields (spheres) and its slot's record and frame
    (slots): (index fields, the other integer fields, float fields, frame fields), each a
    tuple of (field, width). The integer columns are the tag, the index fields (as tags), the
    other integer fields (Mq's two words as int64 bit patterns, plain as 0 or 1) and, with
    slots, the frame flag; the float columns the float fields."""
    like = empty_tables(1, max_bonds, np.ones(3))
    width = lambda f: int(np.prod(getattr(like, f).shape[1:], dtype=np.int64))
    values = (SPHERE_VALUES if spheres else ()) + (SLOT_VALUES if slots else ())
    indices = (SPHERE_INDICES if spheres else ()) + (SLOT_INDICES if slots else ())
    kind = lambda f: getattr(like, f).dtype.kind
    return (tuple((f, width(f)) for f in indices),
            tuple((f, width(f)) for f in values if kind(f) != "f"),
            tuple((f, width(f)) for f in values if kind(f) == "f"),
            tuple((f, width(f)) for f in FRAME_FIELDS) if slots else ())


def _views(t, fields):
    """The tables' arrays of `fields` ((field, width) pairs) as (rows, width) views of the
    same memory, the kernels' types: Mq's words as int64, plain's bools as bytes."""
    out = []
    for f, width in fields:
        a = getattr(t, f)
        if f == "Mq":
            a = a.view(np.int64)
        elif a.dtype == np.bool_:
            a = a.view(np.uint8)
        out.append(a.reshape(len(a), width))
    return tuple(out)


def _width(fields):
    return sum(width for _, width in fields)


_BLOCK = 256  # rows a copy pass takes at a time: the packed block stays in cache across fields


def _gather_columns(fields, i, out, c):
    """Rows i of each array of the tuple `fields` ((rows, width) each) side by side into out
    from column c on."""
    _copy_columns(fields, i, out, c, True)


def _scatter_columns(fields, k, src, c):
    """_gather_columns undone: the columns of src from c on into rows k of each array of
    `fields`."""
    _copy_columns(fields, k, src, c, False)


@kernel
def _copy_columns(fields, rows, packed, c, into_packed):
    """Between rows `rows` of each array of `fields` and the columns of packed from c on, one
    field after another, _BLOCK rows at a time (into_packed: from the fields to packed)."""
    for r0 in range(0, len(rows), _BLOCK):
        r1 = min(r0 + _BLOCK, len(rows))
        col = c
        for a in literal_unroll(fields):
            w = a.shape[1]
            for r in range(r0, r1):
                s = rows[r]
                for q in range(w):
                    if into_packed:
                        packed[r, col + q] = a[s, q]
                    else:
                        a[s, q] = packed[r, col + q]
            col += w


def _pack(t, rows, i, tags, spheres=True, slots=True):
    """Rows i of tables t (whose rows are the spheres `rows`) packed as pack_rows packs them,
    tags their spheres' tag - 1; the fields of _layout(spheres, slots)."""
    idx, ints, floats, frames = _layout(t.bonds.shape[1], spheres, slots)
    n, nidx = len(i), _width(idx)
    packed = np.empty((n, 1 + nidx + _width(ints) + (1 if slots else 0)), dtype=np.int64)
    packed[:, 0] = tags
    if n:
        _gather_columns(_views(t, idx), i, packed, 1)
        packed[:, 1:1 + nidx] = as_tags(packed[:, 1:1 + nidx], rows)
        _gather_columns(_views(t, ints), i, packed, 1 + nidx)
    f = np.empty((n, _width(floats)))
    if n and floats:
        _gather_columns(_views(t, floats), i, f, 0)
    if not slots:
        return packed, f, np.zeros((0, 0))
    has = t.frame[i] >= 0
    packed[:, -1] = has
    g = t.frame[i[has]].astype(np.int64)
    framed = np.empty((len(g), _width(frames)))
    if len(g):
        _gather_columns(_views(t, frames), g, framed, 0)
    return packed, f, framed


def _unpack_at(packed, floats, frames, w, rows, index, k, spheres=True, slots=True):
    """Rows packed by _pack (the fields of _layout(spheres, slots)) written into rows k of
    tables w, whose rows are the spheres `rows` (index: their row_index), indices translated
    to w's (as_rows); with slots each row's frame taken or
    given back (the frame flag)."""
    idx, ints, fl, fr = _layout(w.bonds.shape[1], spheres, slots)
    nidx = _width(idx)
    if len(k) == 0:
        return
    block = packed[:, 1:1 + nidx]
    _scatter_columns(_views(w, idx), k, as_rows(block, rows, index), 0)
    _scatter_columns(_views(w, ints), k, packed, 1 + nidx)
    if fl:
        _scatter_columns(_views(w, fl), k, floats, 0)
    if slots:
        has = packed[:, -1] != 0
        _drop_frames(w, k[~has])
        g = _frame_rows(w, k[has]).astype(np.int64)
        if len(g):
            _scatter_columns(_views(w, fr), g, frames, 0)


def pack_rows(rank, tags):
    """The rows of the spheres `tags` (tag - 1, rows the rank holds: the spheres of a step's
    set it owns) packed for the set's one allgatherv: (ints (n, columns) int64, floats
    (n, columns) float64, frames (bodies, columns) float64, the frames of the rows whose frame
    flag is set, in their order). Each row carries its sphere's fields and its slot's record,
    indices as tags (_layout), copied by compiled passes (_gather_columns)."""
    tags = np.asarray(tags, dtype=np.int64)
    return _pack(rank.tables, rank.rows, as_rows(tags, rank.rows, rank.index), tags)


def packed_bytes(packs):
    """The bytes of packed rows (pack_rows' triples)."""
    return sum(a.nbytes for pack in packs for a in pack)


def _unpack(packs, w, rows, index=None):
    """Packed rows (pack_rows' triples) written into tables w, whose rows are the spheres
    `rows` (tag - 1), each at its sphere's row, indices translated to w's (as_rows). Returns
    the rows written, in the packs' order."""
    # one pack (a resolver's own rows alone): no copy
    ints, floats, frames = (packs[0][q] if len(packs) == 1 else
                            np.vstack([pk[q] for pk in packs]) for q in range(3))
    if index is None:
        index = row_index(rows)
    k = as_rows(ints[:, 0], rows, index)
    if np.any(k < 0):
        raise ValueError("ranks: packed rows of spheres that the tables have no row for")
    _unpack_at(ints, floats, frames, w, rows, index, k)
    return k


def set_from_packed(packs, spheres, partial, like):
    """The working set's tables from the packed rows of every rank (pack_rows; together one
    row for each of `spheres`, tag - 1, sorted): the bodies `partial` held in part get their
    head as -2 - head (tables.held_in_part). The counters, dL_img and the audit come from the
    tables `like` (a rank's)."""
    n = len(spheres)
    w = empty_tables(n + len(partial), like.bonds.shape[1], like.box, like.mass_unit[0])
    w.mass_unit[:] = like.mass_unit
    w.size[n:] = 0
    k = _unpack(packs, w, spheres, sorted_index(spheres))
    if len(k) != n or len(np.unique(k)) != n:
        raise ValueError("set_from_packed: the packed rows are not the set's spheres, once each")
    held = as_rows(partial, spheres)
    w.head[held] = -2 - as_tags(w.head[held], spheres)
    w.count[:] = like.count
    w.dL_img[:] = like.dL_img
    w.audit[:] = like.audit
    return w


def fill_from_ranks(ranks, owned, spheres, partial, contacts):
    """The working set `spheres`, `partial` of the pairs `contacts` (working.members_of's,
    tag - 1) filled from the ranks' tables instead of from replicated ones: ranks, the
    RankTables of each rank; owned, per rank a bool over its rows (the spheres it owns). Each
    rank packs the rows it owns of the set (pack_rows), and the set is made from all of them
    (set_from_packed), as resolve_on_ranks makes it. Returns (tables, contacts in the set's
    indices): gather's from the replicated tables, field for field
    (tests/engine/test_ranks.py)."""
    packs = [pack_rows(rank, rank.rows[mine & (as_rows(rank.rows, spheres) >= 0)])
             for rank, mine in zip(ranks, owned)]
    w = set_from_packed(packs, spheres, partial, ranks[0].tables)
    return w, np.searchsorted(spheres, contacts)


__all__ = ["rank_set", "RankTables", "own_members", "count_free_rotations", "resolve_on_ranks",
           "fill_from_ranks", "row_index",
           "pack_rows", "set_from_packed", "packed_bytes", "logged_rows", "logged", "Logged",
           "nothing_logged",
           "body_change", "take_image_changes",
           "as_tags", "as_rows", "tags_in_place",
           "SPHERE_VALUES", "SPHERE_INDICES", "SLOT_VALUES", "SLOT_INDICES", "FRAME_FIELDS"]
