"""One rank's part of the decomposed engine (issue 19, stage 1): the rank's tables carried
under LAMMPS's own decomposition (its owned and ghost atoms, its migration at each
reneighbouring, its neighbor list's candidates), each step flown, its touching pairs found
and the step resolved through resolve_on_ranks, with every process holding only its own
rank's tables. It runs either beside the replicated tables, checked against them at every
step (every row it holds, the bound on the distance moved, the touching pairs of all ranks,
the step's impacts, the counters and both totals must be the replicated tables', bit for
bit: docs/engine.md, "The decomposed engine checked in the run"), or carrying the run
itself (lammps/rank_driver.py), with the replicated tables gone.

    DECOMPOSED_ENV       =1 in a run's environment turns the check on (np > 1)
    DECOMPOSED_RUN_ENV   =1 makes the decomposed engine carry the run (np > 1)
    RankEngine           the rank's tables and its calls: start, reneighbour, fly and
                         fly_local, step; the run's outputs from them (local_rows,
                         write_atoms, body_sizes, largest_sizes, counts, exact_totals,
                         printed_totals, above_for_sure, totals, records, nonfinite); the
                         figures of the summary's `decomposed_check` / `decomposed` block
    differences          the fields in which a rank's tables differ from the replicated ones

The collectives are mpi4py's on the communicator given; the packed rows of a step's set go
through the `pack_allgather` given (lammps/lib.py pack_gather: Allgatherv, no pickling).
"""
import numpy as np

from . import ranks as rk
from . import totals as exact
from .contacts import touching
from .exchange import fly as fly_and_write
from .exchange import write_atoms
from .flight import advance
from .rank_islands import resolve_by_islands, resolvers, share_pairs
from .tables import INDEX, NEAR_PAIRS_LEFT_OUT
from .working import WHOLE_UP_TO, whole_limit

DECOMPOSED_ENV = "AGGLOM_CHECK_DECOMPOSED"
# =1 in an np > 1 run: the decomposed engine carries the run (lammps/rank_driver.py) and no
# rank keeps the replicated tables after the first flight
DECOMPOSED_RUN_ENV = "AGGLOM_DECOMPOSED"
# a reneighbouring drops the rows no sphere needs any more, and puts the rows in tag order
# again, only when those rows, or those taken after the ordered ones, are more than this share
# of the rank's rows (RankTables.keep: in place, O(rows))
KEEP_SLACK = 0.1


# the slot ids of one part of sums_to_root's slot-order sums: rank 0 holds the slots, their
# order and a row of terms of about this many slots at a time (6 MB)
SUM_CHUNK = 1 << 18


def first_rows(n):
    """Rows of a rank's first tables for its n own spheres (state.free_spheres' capacity):
    room for the ghosts its first reneighbouring brings (12 % more at 10^6 and np 2), so that
    the tables do not grow then: a growth holds the old and the new tables at once, which
    set the run's peak (docs/engine.md, "Memory per sphere")."""
    return rk.roomy(n)


class RankEngine:
    """One rank's tables (ranks.RankTables) carried through a LAMMPS run, and what they cost.

    comm            the run's mpi4py communicator; pack_allgather: the packs' collective
    work            an entry.Work of the run's kernel: its kind and the energy check's totals
    rank            the RankTables (None before start)
    own             (sorted) the spheres (tag - 1) this rank owns as of LAMMPS's last
                    reneighbouring: its local atoms
    moved           the bound on the distance this rank's rows moved in the step's flight
                    (None: no flight since the start or the last step)
    full_totals     True (the check): at each step with touching pairs both totals summed
                    over every live slot (exact: one Allreduce; printed: gathered on rank 0);
                    False (the run's path): the exact totals kept up to date from each set's
                    and the flight's changes (limbs), the printed ones gathered where needed
                    (printed_totals, from the bodies' kinetic-energy terms of the last step
                    with impacts, each body's kept by the rank that owned it then: snap_tags,
                    snap_ke)
    Figures (this rank's): steps, resolved (steps with touching pairs), tries (of the sets: a
    step whose islands were each wholly one rank's has none), ghosts (rows
    taken at reneighbourings), new_bodies (id rows taken from sets), rows_max, packed
    (bytes of this rank's packed rows over the tries), packed_max (one step's), asked
    (rows this rank packed for others at reneighbourings), ke_rel_max and mass_rel_max (the
    largest relative difference of the exact totals from the replicated slot-order ones),
    printed_checked (steps whose slot-order totals gathered on rank 0 were compared),
    printed_gathers (printed_totals' gathers: the steps that printed a value after impacts),
    set_up (where the first rows came from: "replicated tables", start, or "own atoms",
    start_rows: a new scene's set-up that built no replicated tables).
    """

    def __init__(self, comm, pack_allgather, pack_alltoall, work, n_spheres,
                 whole_up_to=WHOLE_UP_TO):
        self.comm, self.pack_allgather, self.work = comm, pack_allgather, work
        self.pack_alltoall = pack_alltoall
        self.n_spheres = int(n_spheres)  # N_s of the scene: the free spheres' count
        self.whole_up_to = int(whole_up_to)
        self.rank = None
        self.own = np.zeros(0, dtype=np.int64)
        self._mine = None  # (the rows it is of, own_mask)
        self.moved = None
        self.steps = self.resolved = self.tries = self.ghosts = self.new_bodies = 0
        self.rows_max = self.packed = self.packed_max = self.asked = 0
        self.ke_rel_max = self.mass_rel_max = 0.0
        self.printed_checked = 0  # steps whose gathered slot-order totals were compared
        self.exact = None  # the exact totals (P, ke, mass) of the last step with touching pairs
        # The run's exact totals kept up to date without a sum over the slots (Decisions):
        # the limbs of every live slot's terms as of the last step with impacts (None: a term
        # was not finite; unset before the first step), and the kinetic-energy term then of
        # each body this rank owned then (flight changes only the bodies' W, so only their
        # 0.5 L . W terms): tags in increasing order, terms, and their limbs; and the counts
        # of every rank's bodies and their members then
        self.limbs = self._unset = object()
        self.snap_tags = np.zeros(0, dtype=np.int64)
        self.snap_ke = np.zeros(0)
        self.snap_limbs = None
        self._snap_at = (None, self.snap_tags)  # (the rows they were found in, their rows)
        self.snap_bodies = 0
        self.snap_members = 0
        # the scene's bodies by size (bodies[s]: how many of s >= 2 spheres), the same on
        # every rank: a body's record is only on the ranks that hold a member, and each step's
        # resolvers tell every rank the bodies they changed (ranks.body_change)
        self.bodies = np.zeros(2, dtype=np.int64)
        self._rounded = None  # (limbs, exact_totals' values of them)
        self.full_totals = True  # the check's way: both totals summed over the slots each step
        self.impacted = False    # a step with impacts since the start (the snapshot is its)
        self.printed_gathers = 0  # printed_totals' gathers
        self.set_up = None  # where the first rows came from: start's or start_rows'
        # the islands' figures (rank_islands.StepIslands summed and maxed over the divided
        # steps), the same on every rank
        self.isl = dict(divided_steps=0, islands=0, crossing=0, at_home=0, largest_spheres=0,
                        largest_pairs=0, tries_max=0)
        # the bytes and messages this rank sent the others in a step (the touching pairs'
        # allgather every step, the islands' collectives): the most of one step and the sum
        # over the steps, each; over every rank once share_traffic has added them
        self.traffic = dict(bytes_max=0, bytes_total=0, messages_max=0, messages_total=0)
        self.traffic_all = None

    def start(self, t, own, ghosts):
        """The first rows, from the replicated tables t (transitional: own and ghost spheres,
        tag - 1, and the id spheres of their bodies)."""
        self.own = np.unique(np.asarray(own, dtype=np.int64))
        self.rank = rk.RankTables(t, np.union1d(self.own, np.asarray(ghosts, dtype=np.int64)))
        self.rows_max = max(self.rows_max, len(self.rank))
        self.bodies = np.bincount(t.size[t.size >= 2], minlength=2).astype(np.int64)
        self.set_up = "replicated tables"

    def start_rows(self, own, tables):
        """The first rows: the rank's own spheres (tag - 1, sorted), held by `tables` in that
        order (RankTables.from_rows; the set-up's free spheres). Its ghosts' rows come with
        the first reneighbour, from their owners. No sphere is in a body yet."""
        self.own = np.asarray(own, dtype=np.int64)
        self.bodies = np.zeros(2, dtype=np.int64)
        self.rank = rk.RankTables.from_rows(self.own, tables)
        self.rows_max = max(self.rows_max, len(self.rank))
        self.set_up = "own atoms"

    def reneighbour(self, own, ghosts):
        """After LAMMPS's reneighbouring (collective): the spheres this rank now owns and its
        ghosts (tag - 1). The rows it lacks are asked of the rank that owned each sphere
        before (it holds the row, current: every rank writes every set's rows it holds),
        one allgather of the asks and, where any rank lacks one, one alltoallv of the packed
        rows (_ask); then, in the same way, the id rows it lacks of those spheres' bodies (a
        body's record is on every rank that holds a member);
        then the rows no sphere needs any more are dropped once they are more than KEEP_SLACK
        of the rows (RankTables.keep; the bodies of the snapshot are kept, _flight_change
        reads them). Returns the rows taken."""
        own = np.unique(np.asarray(own, dtype=np.int64))
        need = np.union1d(own, np.asarray(ghosts, dtype=np.int64))
        got = self._ask(need[rk.as_rows(need, self.rank.rows, self.rank.index) < 0])
        got += self._ask(self.rank.lacking_records())
        self.rank.keep(np.union1d(need, self.snap_tags), KEEP_SLACK)
        self.own = own
        self._mine = None
        self.ghosts += got
        self.rows_max = max(self.rows_max, len(self.rank))
        return got

    def _ask(self, lacking):
        """(collective) The rows `lacking` (tag - 1, sorted) taken from the ranks that owned
        them before this reneighbouring (every sphere has one), one allgather of the asks and,
        where some rank asks (every rank sees the same asks), one alltoallv of the packed rows
        (pack_alltoall: no pickling). Returns how many."""
        asks = self.comm.allgather(lacking)
        if not any(len(a) for a in asks):
            return 0
        answers = [rk.pack_rows(self.rank, a[np.isin(a, self.own)]) for a in asks]
        self.asked += sum(len(pk[0]) for q, pk in enumerate(answers) if q != self.comm.rank)
        packs = [pk for pk in self.pack_alltoall(answers) if len(pk[0])]
        got = sum(len(pk[0]) for pk in packs)
        if got != len(lacking):
            raise RuntimeError(f"decomposed engine: {len(lacking) - got} of the rows a rank "
                               "lacked after a reneighbouring had no owner to give them")
        self.rank.take_packed(packs)
        return got

    def fly(self, dt):
        """Free flight of every row over dt (s), as the replicated flight (flight.advance);
        this rank's bound on the distance moved is kept for step's reduction."""
        t = self.rank.tables
        self.moved = advance(t, dt)
        self._count_free_rotations(t)

    def fly_local(self, dt, x, rowtag, image, nlocal):
        """initial_integrate on the run's path: fly (every row) and the local atoms' x written
        from their rows (exchange.fly; rowtag: local_rows'). Returns (this rank's bound on the
        distance moved, m; whether every x written is finite)."""
        t = self.rank.tables
        self.moved, finite = fly_and_write(t, dt, x, rowtag, image, nlocal)
        self._count_free_rotations(t)
        return self.moved, finite

    def _count_free_rotations(self, t):
        rk.count_free_rotations(t, self.n_spheres, self.members())

    def local_rows(self, tags, dtype):
        """The row of each of LAMMPS's local atoms (tags, 1-based) plus one, in `dtype` (the
        tag array's): what the kernels that index by tag - 1 (exchange.fly, write_atoms)
        take as tags to reach the rows (valid until the next reneighbouring)."""
        rows = rk.as_rows(np.asarray(tags, dtype=np.int64) - 1, self.rank.rows, self.rank.index)
        if np.any(rows < 0):
            raise RuntimeError("decomposed engine: a local atom the rank holds no row of")
        return (rows + 1).astype(dtype)

    def write_atoms(self, rowtag, nlocal, v, omega, agg, off, bonds, nxt):
        """The durable per-atom state of the local atoms (rowtag: local_rows') into LAMMPS's
        arrays, as atoms.write_back writes it from replicated tables: exchange.write_atoms
        from the rows, its indices (aggregate id, bond partners, member-list order) then
        turned into tags."""
        rows, t = self.rank.rows, self.rank.tables
        write_atoms(t, rowtag, nlocal, v, omega, agg, off, bonds)
        # in place (no (nlocal, max_bonds) temporaries: the set-up's peak)
        rk.tags_in_place(agg[:nlocal].reshape(nlocal, 1), rows)
        rk.tags_in_place(bonds[:nlocal], rows)
        nxt[:nlocal] = rk.as_tags(t.nxt[rowtag[:nlocal].astype(np.int64) - 1], rows) + 1

    def own_mask(self):
        """The bool over the rank's rows of the spheres it owns, kept until the rows change
        (reneighbour; a set's write-back only appends rows of spheres the rank does not own,
        step)."""
        rows = self.rank.rows
        if self._mine is None or self._mine[0] is not rows:
            self._mine = (rows, np.isin(rows, self.own))
        return self._mine[1]

    def live_own(self):
        """The rows of the live slots this rank owns (the slot of an aggregate is its id
        sphere's row, and its owner the id sphere's)."""
        t, n = self.rank.tables, len(self.rank)
        return np.flatnonzero(self.own_mask() & (t.size[:n] > 0))

    def body_sizes(self):
        """The sizes of every body (aggregate of >= 2 spheres), in increasing size: every rank
        counts the scene's bodies by size (self.bodies), so no message."""
        return np.repeat(np.arange(len(self.bodies)), self.bodies)

    def members(self):
        """The spheres in bodies, all of the scene's."""
        return int(np.dot(np.arange(len(self.bodies)), self.bodies))

    def _bodies_changed(self, change):
        """The bodies a step changed (ranks.body_change's: + size of a body now, - size of
        one before) into the count by size."""
        size = np.abs(change)
        if len(size) and size.max() >= len(self.bodies):
            self.bodies = np.concatenate(
                [self.bodies, np.zeros(size.max() + 1 - len(self.bodies), dtype=np.int64)])
        np.add.at(self.bodies, size, np.sign(change))
        if np.any(self.bodies < 0):
            raise RuntimeError("decomposed engine: the bodies' count by size went negative")

    def counts(self):
        """The event and skip counters (tables.count): the same on every rank."""
        return self.rank.tables.count

    def dL_img(self):
        return self.rank.tables.dL_img

    def totals(self):
        """(collective) flight.totals' five values of every live slot, bit for bit, on rank 0
        (the live slots' terms gathered there and added in slot order: transient I/O of a
        summary); None on the other ranks."""
        live = self.live_own()
        v = sums_to_root(self.comm, self.rank.rows[live],
                         exact.slot_terms(self.rank.tables, live, angular=True))
        if self.comm.rank != 0:
            return None
        return exact.totals_of_sums(v)

    def angular_scale(self):
        """(collective) np.sum of totals.angular_scale_terms over every live slot in slot
        order, on rank 0 (the replicated tables' sum over their rows where every slot is live,
        as in a new scene); None on the other ranks."""
        live = self.live_own()
        slots, terms = terms_to_root(self.comm, self.rank.rows[live],
                                     exact.angular_scale_terms(self.rank.tables, live)[None, :])
        if self.comm.rank != 0:
            return None
        return float(np.sum(terms[0][np.argsort(slots)]))

    def largest_sizes(self, k=10):
        """The k largest aggregates' sizes, largest first, free spheres as aggregates of one
        (stats.aggregate_stats' sizes[:k])."""
        sizes = self.body_sizes()
        bodies = np.sort(sizes)[::-1][:k]
        free = self.n_spheres - int(sizes.sum())
        return np.concatenate([bodies, np.ones(min(free, k - len(bodies)), dtype=bodies.dtype)])

    def records(self):
        """(collective) Every aggregate's record (state.body_record's columns, free spheres
        too) in increasing aggregate id, on rank 0, for a restart's bodies file: each rank's
        live slots sent there by their owner (transient I/O); None on the other ranks."""
        from .state import body_record
        live = self.live_own()
        got = self.comm.gather((self.rank.rows[live], body_record(self.rank.tables, live)),
                               root=0)
        if self.comm.rank != 0:
            return None
        slots = np.concatenate([s for s, _ in got])
        return np.vstack([x for _, x in got])[np.argsort(slots, kind="stable")]

    def nonfinite(self):
        """(collective) The non-finite values of the live rigid state (output.nonfinite's
        count), each live slot counted by its owner."""
        t = self.rank.tables
        live = self.live_own()
        bad = sum(int(np.count_nonzero(~np.isfinite(a[live]))) for a in (t.X, t.V, t.W, t.L))
        f = t.frame[live]
        bad += int(np.count_nonzero(~np.isfinite(t.Q[f[f >= 0]])))
        return self.comm.allreduce(bad)

    def reduce_moved(self):
        """(collective) The bound on the distance any sphere moved in the step's flight, the
        largest of every rank's (m; each sphere is some rank's own row, so it is the
        replicated flight's bound bit for bit), or None where no rank has flown since the
        start or the last step."""
        from mpi4py import MPI
        moved = self.comm.allreduce(-1.0 if self.moved is None else self.moved, op=MPI.MAX)
        self.moved = None
        return None if moved < 0.0 else moved

    def rows_of(self, tags):
        """Tag - 1 (candidate pairs, any shape) as rows of the rank's tables; every one must
        be held (LAMMPS's owned and ghost atoms are, after reneighbour)."""
        rows = rk.as_rows(np.asarray(tags, dtype=np.int64), self.rank.rows, self.rank.index)
        if np.any(rows < 0):
            raise RuntimeError("decomposed engine: a candidate pair names a sphere the rank "
                               "holds no row of")
        # 32-bit, as the tables' indices (step, touching and the near-pair list keep them
        # so): 7 MB a rank less at 10^6 spheres and np 2, and as much again in the near-pair
        # list once it is made
        return rows.astype(INDEX)

    def step(self, pairs, p, local=False, left_out=0):
        """The step (collective): the bound on the distance moved reduced over the ranks, the
        touching pairs among this rank's candidate `pairs` (tag - 1, rows it holds) found in
        its tables, those every rank must know gathered with their spheres' aggregates and
        merged (rank_islands.share_pairs: the islands wholly this rank's kept here), and
        resolved island by island (rank_islands.resolve_by_islands) or, for the kernels
        entry.divides does not admit, through resolve_on_ranks (every rank resolves the same
        set of every pair) under the packed parameters p (local: the pairs are rows of the
        rank's tables, rows_of's, and the caller reduced the bound, reduce_moved, before it
        picked them; left_out: the
        candidates this rank's near-pair list left out, gathered with the pairs and their sum
        over the ranks counted, tables.NEAR_PAIRS_LEFT_OUT); at a step with touching pairs also
        the totals of the live slots: exact (totals.py, each slot summed by the rank that owns
        its id sphere and added over the ranks; kept as self.exact) and in slot order on rank
        0 (totals.slot_order_sums), as they are to be printed, unless full_totals is off (the
        run's path: the exact totals are then kept up to date from the step's changes, and
        the printed ones gathered by printed_totals where needed). Returns (moved, None where
        the rows have not flown since they started;
        contacts, tag - 1: the shared pairs, and with full_totals (the check) every rank's;
        the set's StepResult or None; the image-flag changes of the rank's
        own spheres, (tag - 1, (k, 3) changes) in row order; the slot-order totals or None)."""
        from . import entry
        from mpi4py import MPI
        rank, comm = self.rank, self.comm
        if local:  # the run's path: pairs are rows, and the bound was reduced before
            moved = None
        else:
            moved = self.reduce_moved()
            local = rk.as_rows(np.asarray(pairs, dtype=np.int64), rank.rows, rank.index)
            if np.any(local < 0):
                raise RuntimeError("decomposed check: a candidate pair names a sphere the "
                                   "rank holds no row of")
            pairs = local
        # rows as rows_of gives them (INDEX): one compiled touching test, no 64-bit copy
        local = np.ascontiguousarray(pairs, dtype=INDEX)
        out = np.zeros_like(local)
        # the touching pairs' rows in 64 bits again, as every kernel after this takes them
        # (a few thousand a step: one loaded specialization of each, the one warm_up loads)
        at = out[:touching(rank.tables, local, out)].astype(np.int64)
        found = rank.rows[at]
        ends = found.ravel()
        # each end's aggregate and that aggregate's size (the finder holds its record: a
        # body's record is on every rank that holds a member)
        a = rank.tables.agg[at.ravel()]
        known = np.column_stack([ends, rk.as_tags(a, rank.rows), rank.tables.size[a]])
        mine = self.own_mask()
        t = rank.tables
        divided = comm.size > 1 and entry.divides(t, self.work)
        # the pairs every rank must know gathered, the islands wholly this rank's kept here
        shared = share_pairs(rank, mine, found, known, left_out, comm, divided,
                             whole_limit(self.work, t, self.whole_up_to), at)
        contacts = shared.contacts
        if self.full_totals:  # the check compares every rank's pairs with the replicated
            contacts = entry.merged_pairs([contacts] + comm.allgather(shared.local.pairs), 0)
        self.steps += 1
        sent, told = shared.bytes_sent, shared.messages_sent  # this rank's (the figures)
        t.count[NEAR_PAIRS_LEFT_OUT] += shared.left_out
        if self.limbs is self._unset:
            self._start_totals()
        res, printed = None, None
        images = (np.zeros(0, dtype=np.int64), t.imgdelta[:0].copy())
        if not shared.any_pairs:
            self._count_traffic(sent, told)
        else:  # only a step with touching pairs changes rows, images and totals
            aggs, sizes = shared.aggs, shared.sizes
            flown = self._flight_change()
            if divided:
                res, tries, took, sent_set, change, bodies, fig = resolve_by_islands(
                    rank, mine, shared.contacts, aggs, sizes,
                    resolvers(shared.contacts, shared.finders, self.n_spheres),
                    self.work, p, self.whole_up_to, comm, self.pack_alltoall, shared.local)
                self._count_islands(fig)
                sent, told = sent + fig.bytes_sent, told + fig.messages_sent
            else:
                res, tries, took, sent_set, change, bodies = rk.resolve_on_ranks(
                    [rank], [mine], shared.contacts, aggs, sizes, self.work, p,
                    self.whole_up_to, self.pack_allgather, with_totals=True)
            self._bodies_changed(bodies)
            t, n = rank.tables, len(rank)  # the write-back may have grown the tables
            # rows it took are new bodies' id rows the rank lacked: none is its own sphere
            # (kept before the snapshot below reads it)
            own = np.concatenate([mine, np.zeros(n - len(mine), dtype=bool)])
            self._mine = (rank.rows, own)
            if res.impacts and res.code == entry.OK:
                self._advance_totals(flown, change)
                self.impacted = True
            self.resolved += 1
            self.tries += tries
            self.new_bodies += took
            self.packed += sent_set
            self.packed_max = max(self.packed_max, sent_set)
            self.rows_max = max(self.rows_max, len(rank))
            self._count_traffic(sent, told)
            # the image-flag changes of the step's merges (Tables.imgdelta): the rank's own
            # spheres' are what it passes on to LAMMPS; every row's are cleared, as the driver
            # clears the replicated tables'
            moved_img, deltas = rk.take_image_changes(t, own, n)
            images = (rank.rows[moved_img], deltas)
            if not self.full_totals:
                return moved, contacts, res, images, None
            live = np.flatnonzero(own & (t.size[:n] > 0))
            part = exact.partial_totals(t, live)
            added = np.empty_like(part)
            comm.Allreduce(part, added, op=MPI.SUM)
            self.exact = exact.totals_of(added)
            # the printed totals' way (docs/engine.md, Decisions): every rank's live slots and
            # their terms to rank 0, added there in slot order
            v = sums_to_root(comm, rank.rows[live], exact.slot_terms(t, live))
            if comm.rank == 0:
                printed = exact.kinetic_of_sums(v)
            printed = comm.bcast(printed, root=0)
        return moved, contacts, res, images, printed

    def _count_islands(self, fig):
        """A divided step's figures (rank_islands.StepIslands) into self.isl."""
        f = self.isl
        f["divided_steps"] += 1
        f["islands"] += fig.islands
        f["crossing"] += fig.crossing
        f["at_home"] += fig.at_home
        for k in ("largest_spheres", "largest_pairs", "tries_max"):
            f[k] = max(f[k], int(getattr(fig, k)))

    def _count_traffic(self, sent, told):
        """A step's bytes and messages this rank sent to the others."""
        f = self.traffic
        f["bytes_max"] = max(f["bytes_max"], int(sent))
        f["bytes_total"] += int(sent)
        f["messages_max"] = max(f["messages_max"], int(told))
        f["messages_total"] += int(told)

    def share_traffic(self):
        """(collective, at the run's end) Every rank's traffic figures maxed (the most of one
        step) and added (the totals) over the ranks, for island_figures: two Allreduces."""
        from mpi4py import MPI
        f = self.traffic
        most = np.array([f["bytes_max"], f["messages_max"]], dtype=np.int64)
        total = np.array([f["bytes_total"], f["messages_total"]], dtype=np.int64)
        self.comm.Allreduce(MPI.IN_PLACE, most, op=MPI.MAX)
        self.comm.Allreduce(MPI.IN_PLACE, total, op=MPI.SUM)
        self.traffic_all = dict(bytes_max=int(most[0]), messages_max=int(most[1]),
                                bytes_total=int(total[0]), messages_total=int(total[1]))

    def _start_totals(self):
        """(collective, the first step) The exact totals of every live slot, each summed by
        its owner and added over the ranks (one Allreduce), and the bodies' terms."""
        from mpi4py import MPI
        part = exact.partial_totals(self.rank.tables, self.live_own())
        bad = self.comm.allreduce(part is None)
        if bad:
            self.limbs = None
        else:
            self.limbs = np.empty_like(part)
            self.comm.Allreduce(part, self.limbs, op=MPI.SUM)
        self._snapshot_bodies()

    def _own_bodies(self):
        """The rows of the bodies (aggregates of >= 2 spheres) whose id sphere this rank owns,
        in increasing tag."""
        rows, t, n = self.rank.rows, self.rank.tables, len(self.rank)
        b = np.flatnonzero(self.own_mask() & (t.size[:n] >= 2))
        return b[np.argsort(rows[b])]

    def _snapshot_bodies(self):
        """The kinetic-energy terms of the bodies this rank owns, kept (each body by one rank:
        its id sphere's owner)."""
        b = self._own_bodies()
        self.snap_tags = self.rank.rows[b]
        self._snap_at = (self.rank.rows, b)  # their rows, until the rows change
        self.snap_ke = exact.ke_terms(self.rank.tables, b)
        self.snap_limbs = exact.limbs_of(self.snap_ke[None, :])
        self.snap_bodies, self.snap_members = int(self.bodies.sum()), self.members()

    def _snapshot_rows(self):
        """The rows of the bodies of this rank's snapshot (they are the bodies still, and no
        other is: no event since changed one), or an error where that does not hold. Their
        rows as the snapshot found them while the rank's rows stay those (an append or a keep
        makes them again), looked up otherwise."""
        rows, at = self._snap_at
        j = at if rows is self.rank.rows else rk.as_rows(self.snap_tags, self.rank.rows,
                                                         self.rank.index)
        if (np.any(j < 0) or np.any(self.rank.tables.size[j] < 2)
                or int(self.bodies.sum()) != self.snap_bodies):
            raise RuntimeError("decomposed engine: the bodies changed since the last step "
                               "with impacts")
        return j

    def _flight_change(self):
        """(collective) The change of the exact totals since the last step with impacts that
        is not the step's events: the bodies' kinetic-energy terms, which their rotation in
        flight changes by round-off (their W), against the snapshot, each rank's bodies of
        the snapshot summed there (limbs: exact) and added over the ranks (one Allreduce).
        The same on every rank; None where a term is not finite."""
        from mpi4py import MPI
        now = exact.partial_totals(self.rank.tables, self._snapshot_rows(),
                                   (exact.KE, exact.KE + 1))
        part = np.zeros(exact.NLIMBS + 1, dtype=np.int64)
        if now is None or self.snap_limbs is None:
            part[-1] = 1
        else:
            part[:-1] = now[0] - self.snap_limbs[0]
        added = np.empty_like(part)
        self.comm.Allreduce(part, added, op=MPI.SUM)
        if added[-1]:
            return None
        change = np.zeros((exact.NTOTALS, exact.NLIMBS), dtype=np.int64)
        change[exact.KE] = added[:-1]
        return change

    def _advance_totals(self, flown, change):
        """After a step with impacts: the exact totals moved on by the flight's and the set's
        changes (integer limbs: exact), and the bodies' terms snapshot again."""
        if self.limbs is None or flown is None or change is None:
            self.limbs = None
        else:
            self.limbs = self.limbs + flown + change
        self._snapshot_bodies()

    def exact_totals(self):
        """(P (3,), kinetic energy, mass) of the live slots as of the last step with impacts,
        each the correctly rounded exact sum of its terms (NaN where a term was not finite):
        the same on every rank, with no message."""
        if self._rounded is None or self._rounded[0] is not self.limbs:
            self._rounded = (self.limbs, exact.totals_of(self.limbs))
        return self._rounded[1]

    def above_for_sure(self, threshold):
        """Is the kinetic energy as printed (printed_totals: KE - 0.5 |P|^2 / M of the
        slot-order sums) above `threshold` (J), told from the exact totals alone? Each
        slot-order total is within (n - 1) 2^-53 sum |terms| of the exact one (n live slots);
        the kinetic-energy terms are positive and 0.5 |P|^2 / M <= KE (Cauchy-Schwarz), so a
        margin of 16 n 2^-53 KE holds the difference of the two with room to spare."""
        P, ke, mass = self.exact_totals()
        slots = self.snap_bodies + self.n_spheres - self.snap_members
        value = ke - 0.5 * np.dot(P, P) / mass
        return bool(value > threshold + 16 * slots * 2.0 ** -53 * abs(ke))

    def printed_totals(self):
        """(collective) (P (3,), kinetic energy, mass) as the replicated tables print them
        (flight.kinetic_totals at the last step with impacts, bit for bit), on every rank:
        each rank's own free spheres' terms (unchanged since, by flight) and its snapshot's
        bodies' terms (their kinetic-energy terms as the snapshot holds them) sent to rank 0,
        which sums all in slot order (totals.slot_order_sums). Transient: called where a value
        is printed or the stop test needs it."""
        self.printed_gathers += 1
        rows, t = self.rank.rows, self.rank.tables
        live = self.live_own()
        free = live[t.size[live] == 1]
        b = self._snapshot_rows()
        terms = exact.slot_terms(t, np.concatenate([free, b]))
        terms[exact.KE, len(free):] = self.snap_ke
        v = sums_to_root(self.comm, np.concatenate([rows[free], self.snap_tags]), terms)
        printed = None
        if self.comm.rank == 0:
            printed = exact.kinetic_of_sums(v)
        return self.comm.bcast(printed, root=0)

    def compare_totals(self, P, ke, mass):
        """The replicated slot-order totals of the step (flight.kinetic_totals) against the
        exact ones: their relative difference kept (the figures)."""
        _, eke, emass = self.exact
        self.ke_rel_max = max(self.ke_rel_max, abs(eke - ke) / abs(ke) if ke else 0.0)
        self.mass_rel_max = max(self.mass_rel_max, abs(emass - mass) / mass if mass else 0.0)

    def figures(self):
        """The summary's `decomposed_check` block (this rank's figures)."""
        return dict(steps=self.steps, resolved_steps=self.resolved, tries=self.tries,
                    ghosts_taken=self.ghosts, new_body_rows=self.new_bodies,
                    rows_asked_by_others=self.asked, rows_max=self.rows_max,
                    rows=len(self.rank) if self.rank is not None else 0,
                    packed_bytes=self.packed, packed_bytes_max=self.packed_max,
                    ke_rel_diff_max=self.ke_rel_max, mass_rel_diff_max=self.mass_rel_max,
                    slot_order_totals_checked=self.printed_checked,
                    printed_totals_gathered=self.printed_gathers, set_up=self.set_up,
                    islands=self.island_figures())

    def island_figures(self):
        """The summary's `decomposed.islands` block (the same on every rank): the divided
        steps (rank_islands), their islands, the share that crossed ranks, the share resolved
        in their resolver's own tables without a set (rank_islands.local_islands), the largest
        island's spheres and touching pairs, the most tries of one resolver; the bytes and
        messages a rank sent the others in a step (max over ranks and steps, mean over both;
        the packed rows of the touching pairs, the sets and the results, and the tags that
        name the results' rows: share_traffic's, or this rank's alone before it)."""
        f = dict(self.isl, **(self.traffic_all or self.traffic))
        per = max(1, self.steps * (self.comm.size if self.traffic_all else 1))
        return dict(divided_steps=f["divided_steps"], islands=f["islands"],
                    crossing_share=f["crossing"] / f["islands"] if f["islands"] else 0.0,
                    at_home_share=f["at_home"] / f["islands"] if f["islands"] else 0.0,
                    largest_spheres=f["largest_spheres"], largest_pairs=f["largest_pairs"],
                    tries_max=f["tries_max"],
                    bytes_per_rank_step_max=f["bytes_max"],
                    bytes_per_rank_step_mean=f["bytes_total"] / per,
                    messages_per_rank_step_max=f["messages_max"],
                    messages_per_rank_step_mean=f["messages_total"] / per)


def _slots_to_root(comm, slots):
    """(collective) Every rank's slots (n,) on rank 0 in rank order (one small gather of the
    counts, one Gatherv of the slots): (slots, counts, displacements) there, the counts and
    displacements those of every Gatherv of a row of their terms; (None, None, None) on the
    other ranks."""
    from mpi4py import MPI
    slots = np.ascontiguousarray(slots, dtype=np.int64)
    counts = comm.gather(len(slots), root=0)
    root = comm.rank == 0
    if root:
        counts = np.asarray(counts, dtype=np.int64)
        displs = np.concatenate([[0], np.cumsum(counts)[:-1]])
        every = np.empty(int(counts.sum()), dtype=np.int64)
    comm.Gatherv([slots, MPI.INT64_T], [every, counts, displs, MPI.INT64_T] if root else None,
                 root=0)
    return (every, counts, displs) if root else (None, None, None)


def terms_to_root(comm, slots, terms):
    """(collective) Every rank's slots (n,) and their terms (rows, n) on rank 0, in rank order,
    as one array of slots and one (rows, N) array of terms; (None, None) on the other ranks.
    The slots (_slots_to_root), then one Gatherv of each row of terms straight into rank 0's
    array: no pickled copy on either side and no joining copy (a pickled gather of every
    live slot's nine terms at 10^6 spheres raised rank 0's peak by about 120 MB over the
    run's)."""
    from mpi4py import MPI
    terms = np.ascontiguousarray(terms, dtype=np.float64)
    every, counts, displs = _slots_to_root(comm, slots)
    root = every is not None
    if root:
        rows = np.empty((terms.shape[0], len(every)))
    for r in range(terms.shape[0]):
        comm.Gatherv([terms[r], MPI.DOUBLE],
                     [rows[r], counts, displs, MPI.DOUBLE] if root else None, root=0)
    return (every, rows) if root else (None, None)


def sums_to_root(comm, slots, terms, chunk=None):
    """(collective) Each row of every rank's terms (rows, n) of its slots `slots` (n,) added
    over every rank's slots in increasing slot order (totals.slot_order, add_in_order:
    flight._sums' order, bit for bit), on rank 0: (rows,) sums, None where no rank has a
    slot; None on the other ranks. The slots are taken in parts by slot id (chunk ids a
    part, SUM_CHUNK by default), each part's slots first (_slots_to_root), then each row in
    turn into one buffer of rank 0's, added there onto the parts before: rank 0 holds the
    slots, their order and one row of terms of one part at a time, however many slots the
    ranks have (all of them at once were 24 B a slot on rank 0, its peak at 10^6 spheres
    np 2 by some 37 MB)."""
    from mpi4py import MPI
    terms = np.ascontiguousarray(terms, dtype=np.float64)
    slots = np.ascontiguousarray(slots, dtype=np.int64)
    chunk = SUM_CHUNK if chunk is None else int(chunk)
    top = comm.allreduce(int(slots.max()) + 1 if len(slots) else 0, op=MPI.MAX)
    root = comm.rank == 0
    sums = np.zeros(terms.shape[0]) if root else None
    found = False
    for lo in range(0, top, chunk):
        take = np.flatnonzero((slots >= lo) & (slots < lo + chunk))
        every, counts, displs = _slots_to_root(comm, slots[take])
        if root:
            order = exact.slot_order(every)
            found = found or order is not None
            row = np.empty(len(every))
        for r in range(terms.shape[0]):
            comm.Gatherv([np.ascontiguousarray(terms[r, take]), MPI.DOUBLE],
                         [row, counts, displs, MPI.DOUBLE] if root else None, root=0)
            if root and order is not None:
                sums[r] = exact.add_in_order(row, order, sums[r])
    return sums if root and found else None


def differences(rank, t):
    """The fields in which the rank's tables differ from the replicated tables t on the rows
    the rank holds (index fields as as_rows gives them for its rows; an unused slot's fields
    are not compared; a plain frame keeps Q alone, Tables.plain), and whether it holds the
    record of every body it holds a member of: a list of names, empty when they agree bit
    for bit."""
    rows, r = rank.rows, rank.tables
    n = len(rows)
    bad = []
    for f in rk.SPHERE_VALUES:
        if not np.array_equal(getattr(r, f)[:n], getattr(t, f)[rows]):
            bad.append(f)
    for f in rk.SPHERE_INDICES:
        if not np.array_equal(getattr(r, f)[:n], rk.as_rows(getattr(t, f)[rows], rows)):
            bad.append(f)
    live = t.size[rows] > 0
    for f in rk.SLOT_VALUES:
        if not np.array_equal(getattr(r, f)[:n][live], getattr(t, f)[rows][live]):
            bad.append(f)
    for f in rk.SLOT_INDICES:
        if not np.array_equal(getattr(r, f)[:n][live],
                              rk.as_rows(getattr(t, f)[rows], rows)[live]):
            bad.append(f)
    # the counters but the near-pair list's (the driver's, counted into whichever tables it
    # flushes to) and the angular momentum moved by re-imaging
    counted = np.arange(len(t.count)) != NEAR_PAIRS_LEFT_OUT
    if not np.array_equal(r.count[counted], t.count[counted]):
        bad.append("count")
    if not np.array_equal(r.dL_img, t.dL_img):
        bad.append("dL_img")
    bodies = np.flatnonzero(t.size[rows] >= 2)
    if not np.all(np.isin(t.agg[rows], rows)):
        bad.append("bodies held")
    for f in rk.FRAME_FIELDS:
        b = bodies if f == "Q" else bodies[~t.plain[rows[bodies]]]
        if not np.array_equal(getattr(r, f)[r.frame[b]], getattr(t, f)[t.frame[rows[b]]]):
            bad.append(f)
    return bad


__all__ = ["DECOMPOSED_ENV", "DECOMPOSED_RUN_ENV", "RankEngine", "differences",
           "terms_to_root", "sums_to_root"]
