"""The replicated tables and the codes the kernels return: the engine's shared vocabulary.

Every rank holds the same state in its tables and applies the same events; only the rows a
body's frame takes in the frame pool (Tables.frame) are each rank's own. Spheres are
indexed by LAMMPS tag - 1; an aggregate lives in the slot of its id - 1, its id being the tag
of one of its spheres (docs/model.md section 1: a free sphere is its own aggregate; a merge
keeps the larger body's id, a split leaves the id with the part that holds its sphere and gives
every other part its smallest tag). Ids are thus unique, need no counter, do not depend on the
number of ranks, and are reproducible after a restart.

A leaf: it imports nothing from the package except the compilation flags (jit.py, which
imports nothing either), so that every kernel module can import it without a cycle. The
builders of filled tables (free spheres, chains, from LAMMPS's atoms) are in state.py.
"""
from collections import namedtuple

import numpy as np
from numba import types
from numba.experimental import structref

from .jit import inline, kernel

# The integer type of the tables' sphere and slot indices and of every per-sphere or per-slot
# count (agg, nxt, prv, bonds, nbond, imgdelta, size, head, tail, the work arrays and the
# Workspace's): LAMMPS's own tagint (32 bits unless LAMMPS is built with -DLAMMPS_BIGBIG), so
# every tag - 1 fits, and half the bytes of int64: 108 B a sphere and rank at max_bonds 12.
# Arithmetic on them is done in 64 bits (numba widens narrower integers), so no sum of them
# overflows; the event counters (count) and the share buffers stay int64.
INDEX = np.int32

# Counters in Tables.count. RESTRUCTURE_SCANS / RESTRUCTURE_SKIPPED: pre-impact bodies whose
# members docs/model.md section 5 tested / whose test the bound of docs/model.md section 10
# ruled out (bodies without a bond to test are neither); MEMBERS_VISITED: members those scans
# visited. MEMBERS_TOUCHED: spheres whose per-sphere state merges and splits read or wrote
# (the smaller part of a merge; at a split the spheres its search labelled and, where the part
# that stays changes its id, its members); SMALLER_PARTS: the sum of the smaller parts' sizes
# (a merge: the smaller body; a split: the parts that leave), so that their ratio says what a
# merge or a split costs against the smaller side (docs/engine.md). REIMAGED: spheres a merge
# moved by a box vector (Tables.imgdelta written), so that the driver passes image changes to
# LAMMPS after the steps that made some, without scanning imgdelta (O(N)) after every adhesion.
# FRICTION_SKIPPED, FREE_SPHERE_ROTATIONS, NEAR_PAIRS_LEFT_OUT: work skipped because the scene
# does not need it (SKIPS below: what each counts, why the skip changes no result, its summary
# key). New counters go before NCOUNT: a restart sidecar stores the array, and one from before
# a counter was added leaves it at 0 (lammps/restart.py resume).
IMPACTS, ADHESIONS, REBOUNDS, BONDS_BROKEN, SPLITS, RESTRUCTURE_SCANS, RESTRUCTURE_SKIPPED, \
    MEMBERS_VISITED, MEMBERS_TOUCHED, SMALLER_PARTS, REIMAGED, FRICTION_SKIPPED, \
    FREE_SPHERE_ROTATIONS, NEAR_PAIRS_LEFT_OUT, NCOUNT = range(15)

Skip = namedtuple("Skip", ["key", "counter", "skips", "why"])
# The skips of the engine, each once: the summary's `skipped` block has one key per row
# (lammps/output.py summary) and docs/engine.md's Skips table is skips_table() (tested).
SKIPS = (
    Skip("friction_solves", FRICTION_SKIPPED,
         "impacts resolved without their friction solve (impacts.solve_impact): no slip "
         "direction t, no friction cap (closed form or bisection), the law evaluated once along "
         "n, because mu = 0 or the tangential relative velocity at the contact is at most "
         "1e-12 times the relative speed",
         "the model has no friction term there (docs/model.md section 4: no slip direction), "
         "and the reference lammps_agglom.impact.resolve_impact takes the same branch; the "
         "impulse is along n, as the full solve gives it at mu = 0"),
    Skip("free_sphere_rotations", FREE_SPHERE_ROTATIONS,
         "orientation updates free flight does not do: one per free sphere per step "
         "(flight.advance moves a free sphere's centre only; the tables hold no Q for it, "
         "Tables.frame)",
         "the model gives a free sphere no orientation (docs/model.md section 2): its "
         "position is its centre, which rotation does not move, its spin stays constant and "
         "its inertia is isotropic (step.inverse_inertia and records.lab_inertia take Ib "
         "alone), so nothing the engine computes needs a free sphere's Q"),
    Skip("restructure_scans", RESTRUCTURE_SKIPPED,
         "restructuring scans of pre-impact bodies the bound ruled out (docs/model.md "
         "section 10; the summary's restructure_skipped; per-impact restructuring only: "
         "restructure step and contacts prestep have no bound)",
         "the bound shows that no member of the body can reach the breaking threshold, so "
         "the scan would mark no sphere (docs/model.md section 10.5)"),
    Skip("near_pairs", NEAR_PAIRS_LEFT_OUT,
         "candidate pairs the near-pair filter left out of a step's touching test "
         "(contacts.NearPairs), summed over steps; depends on when the lists are made, so "
         "not on the results alone: a resumed run or one of several `run` commands counts "
         "differently",
         "a pair left out had a gap of at least the margin when the list was made, and no "
         "sphere has moved 0.45 margin since: it cannot touch, so the touching pairs and "
         "their order are those of all candidates"),
)

# Tables.audit: the bookkeeping audit (engine/audit.py; AGGLOM_AUDIT_RECORDS=1 in a run's
# environment). AUDIT_ON: 1 = audit every record an event changes; AUDIT_RECORDS: records
# audited; AUDIT_FAILURES: exact checks failed (members, ids, bonds, mass, the bounds); then the
# largest relative deviations of the incremental record from the one rebuilt from its members.
AUDIT_ON, AUDIT_RECORDS, AUDIT_FAILURES, AUDIT_POS, AUDIT_X, AUDIT_P, AUDIT_L, AUDIT_I, \
    AUDIT_IB, AUDIT_EXTENT, NAUDIT = range(11)
AUDIT_NAMES = ("on", "records", "failures", "position", "centre", "momentum",
               "angular_momentum", "inertia", "principal_moments", "extent_over_bound")

# The change log (Tables.logged, sphere_log, slot_log, changes)
LOGGED_SPHERE, LOGGED_SLOT = 1, 2
LOG_ON = 2
# Tables.changes[NEED]: in a working set (engine/working.py), 1 + the slot of a body held in
# part (its head stored as -2 - head) whose members an event had to walk: the resolution stops
# with ERR_NEED_BODY, and the working set is gathered again with that body whole. 0 otherwise.
# Tables.changes[NEED_WHY]: which event needed it (NEED_MERGE: a merge in which it is the
# smaller body; NEED_SCAN: a restructuring scan the bound did not rule out; NEED_SPLIT).
NEED, NEED_WHY = 3, 4
NEED_MERGE, NEED_SCAN, NEED_SPLIT = 1, 2, 3
NEED_NAMES = ("merge", "scan", "split")  # by NEED_WHY - 1

# Status of one impact (impacts.solve_impact)
NOT_APPROACHING, REBOUND, ADHESION = 0, 1, 2

# Error codes of the contact kernels (step.contact_step, prestep.contact_step).
# ERR_NEED_BODY only from tables of a working set that hold a body in part (Tables.changes
# NEED); working.WorkingSet.resolve answers it, so it never reaches a driver.
OK, ERR_BONDS_FULL, ERR_NEED_BODY = 0, 1, 2

Tables = namedtuple("Tables", [
    # spheres, by tag-1
    "pos",      # (N,3) unwrapped centre, m
    "rad",      # (N,) radius, m
    "mass",     # (N,) mass, kg
    "agg",      # (N,) aggregate slot (= id-1)
    "off",      # (N,3) position in its aggregate's reference frame, m (c = h + G off)
    "nxt",      # (N,) next sphere of the same aggregate (-1 ends the list)
    "prv",      # (N,) previous sphere of the same aggregate (-1 starts the list)
    "bonds",    # (N,K) bond partners (tag-1) in increasing order, then -1
    "nbond",    # (N,) number of bonds
    "imgdelta", # (N,3) image-flag changes not yet written to LAMMPS
    # aggregates, by slot
    "size",     # (N,) number of spheres, 0 = slot unused
    "head",     # (N,) first sphere of the aggregate
    "tail",     # (N,) last sphere of the aggregate's member list
    "Mq",       # (N,2) uint64 the mass exactly, as an integer of mass_unit[0] (low, high word)
    "M",        # (N,) mass, kg: Mq correctly rounded (a function of the member set alone)
    "X",        # (N,3) unwrapped centre of mass, m
    "V",        # (N,3) velocity, m/s
    "W",        # (N,3) angular velocity, rad/s
    "L",        # (N,3) angular momentum about X, kg m^2/s
    "Ib",       # (N,3) principal moments of inertia, kg m^2
    # a body's orientation and reference frame, in the frame pool: the rows of the slots of
    # size >= 2 only (frame[a]; a free sphere has neither: its inertia is isotropic and its
    # position its centre, docs/model.md section 2), at most N // 2 of them, so that the 264 B
    # of a frame are not spent on every sphere (zero pages count once touched)
    "frame",    # (N,) INDEX the pool row of slot a's frame, -1 for none (size < 2)
    "Q",        # (R,3,3) by pool row: orientation, lab = Q @ principal
    "P",        # (R,3,3) by pool row: fixed rotation of the reference frame,
                # principal = P @ reference
    "c",        # (R,3) by pool row: centre of mass in the reference frame, m
    "G",        # (R,3,3) by pool row, derived, Q @ P: lab = G @ reference (kept current by
                # flight, merges)
    "h",        # (R,3) by pool row, derived, X - G c: where the reference origin is, m
    "frame_free",  # (R,) INDEX pool rows given back (a stack), frames[1] of them
    "frames",   # (2,) int64: pool rows ever taken (the next new row), rows on frame_free
    "plain",    # (N,) bool: the frame is the principal frame at the centre of mass (a body
                # built from its members): P = 1, c = 0, G = Q and h = X, none of them kept
                # up to date (flight places its members from Q and X; flight.frame_of writes
                # them where they are read); True for a free sphere
    "reach",    # (N,) upper bound of |off| + radius over the members, m: the extent about X
                # is at most reach + |c| (docs/model.md section 10)
    "bond_ratio",  # (N,) lower bound of the min over the aggregate's bonds (s, b) of
                   # min(a_s, a_b)^2 / max(m_s, m_b), m^2/kg; inf without bonds (section 10)
    # global
    "count",    # (NCOUNT,) int64 event counters
    "dL_img",   # (3,) angular momentum moved by re-imaging a body by a box vector
    "box",      # (3,) periodic box lengths, m
    "mass_unit",  # (2,) 2^E, kg, and 2^-E: every sphere mass is an integer multiple of 2^E
                  # (exact sums)
    "audit",    # (NAUDIT,) the bookkeeping audit's switch and results (AUDIT_*)
    "scratch",  # (N,) INDEX work array, kept at -1 between uses
    "search",   # (N,2) INDEX work array of splits: visited list, queue links (any content)
    # the change log of a divided resolution (engine/islands.py): what a rank's events wrote,
    # so that it can send exactly that to the other ranks. Off (changes[LOG_ON] = 0) outside
    # it: log_sphere and log_slot then return at once
    "logged",   # (N,) uint8: LOGGED_SPHERE set when sphere s is in the log, LOGGED_SLOT slot s
    "sphere_log",  # (N,) INDEX the spheres whose per-sphere state (pos .. imgdelta) was written
    "slot_log",    # (N,) INDEX the slots whose record (size .. bond_ratio) was written
    "changes",  # (5,) int64: spheres logged, slots logged, LOG_ON, NEED, NEED_WHY
])


@structref.register
class TablesRefType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class TablesRef(structref.StructRefProxy):
    """The same arrays as a Tables, behind one reference: what kernels hand their helpers,
    and what the driver hands the kernels it calls every step (engine/calls.py)."""


# boxed too: a Python caller keeps one (entry.Work.ref) and passes it to compiled code
structref.define_proxy(TablesRef, TablesRefType, list(Tables._fields))


@kernel
def as_ref(t):
    """Tables -> TablesRef over the same arrays (no copy). Kernels pass this on to their
    helpers: handing a 35-array tuple to a compiled function costs 35 reference-count
    updates each way (about 0.4 us a call for 24, measured), a struct reference costs one."""
    return TablesRef(t.pos, t.rad, t.mass, t.agg, t.off, t.nxt, t.prv, t.bonds, t.nbond,
                     t.imgdelta, t.size, t.head, t.tail, t.Mq, t.M, t.X, t.V, t.W, t.L,
                     t.Ib, t.frame, t.Q, t.P, t.c, t.G, t.h, t.frame_free, t.frames, t.plain,
                     t.reach, t.bond_ratio, t.count, t.dL_img, t.box,
                     t.mass_unit, t.audit, t.scratch, t.search, t.logged, t.sphere_log,
                     t.slot_log, t.changes)


@inline
def tables_of(r):
    """TablesRef -> Tables over the same arrays (no copy), inside compiled code: the inverse
    of as_ref. A hot loop reads the tuple's arrays from registers; through the reference each
    read reloads the array from the struct (free flight at 10^4 took 170 against 80 us)."""
    return Tables(r.pos, r.rad, r.mass, r.agg, r.off, r.nxt, r.prv, r.bonds, r.nbond,
                  r.imgdelta, r.size, r.head, r.tail, r.Mq, r.M, r.X, r.V, r.W, r.L,
                  r.Ib, r.frame, r.Q, r.P, r.c, r.G, r.h, r.frame_free, r.frames, r.plain,
                  r.reach, r.bond_ratio, r.count, r.dL_img,
                  r.box, r.mass_unit, r.audit, r.scratch, r.search, r.logged, r.sphere_log,
                  r.slot_log, r.changes)


def mass_unit_of(masses):
    """2^E (kg) with E the exponent of the last mantissa bit of the smallest mass: every mass
    is then an integer multiple of it, so that sums of masses can be kept exactly."""
    masses = np.asarray(masses, dtype=np.float64)
    if masses.size == 0 or not np.all(masses > 0):
        return 1.0
    _, e = np.frexp(masses.min())
    return float(np.ldexp(1.0, int(e) - 53))


def empty_tables(n, max_bonds, box, mass_unit=1.0, pool=None, first=0):
    """Allocate tables for n free spheres; O(n) memory (338 B a sphere at max_bonds 12, and
    the frame pool's 264 B a body, touched as bodies form). pool: the frame pool's rows, by
    default n // 2 + 1, room for every body that n spheres can make (a decomposed rank's
    tables, which hold bodies by their id row alone, size it themselves: engine/ranks.py).
    first: the rows are rows first..first + n - 1 of larger tables (each its own aggregate:
    agg, head and tail name that row), for a caller that blanks rows in place."""
    rows = n // 2 + 1 if pool is None else int(pool)  # a body has two spheres or more
    audit = np.zeros(NAUDIT)
    own = np.arange(first, first + n, dtype=INDEX)
    return Tables(
        pos=np.zeros((n, 3)), rad=np.zeros(n), mass=np.zeros(n),
        agg=own, off=np.zeros((n, 3)),
        nxt=np.full(n, -1, dtype=INDEX), prv=np.full(n, -1, dtype=INDEX),
        bonds=np.full((n, max_bonds), -1, dtype=INDEX),
        nbond=np.zeros(n, dtype=INDEX), imgdelta=np.zeros((n, 3), dtype=INDEX),
        size=np.ones(n, dtype=INDEX), head=own.copy(), tail=own.copy(),
        Mq=np.zeros((n, 2), dtype=np.uint64),
        M=np.zeros(n), X=np.zeros((n, 3)), V=np.zeros((n, 3)), W=np.zeros((n, 3)),
        L=np.zeros((n, 3)), Ib=np.zeros((n, 3)),
        frame=np.full(n, -1, dtype=INDEX), Q=np.zeros((rows, 3, 3)),
        P=np.zeros((rows, 3, 3)), c=np.zeros((rows, 3)),
        G=np.zeros((rows, 3, 3)), h=np.zeros((rows, 3)), frame_free=np.zeros(rows, dtype=INDEX),
        frames=np.zeros(2, dtype=np.int64), plain=np.ones(n, dtype=np.bool_),
        reach=np.zeros(n),
        bond_ratio=np.full(n, np.inf), count=np.zeros(NCOUNT, dtype=np.int64),
        dL_img=np.zeros(3), box=np.asarray(box, dtype=np.float64).copy(),
        mass_unit=np.array([float(mass_unit), 1.0 / float(mass_unit)]), audit=audit,
        scratch=np.full(n, -1, dtype=INDEX), search=np.zeros((n, 2), dtype=INDEX),
        logged=np.zeros(n, dtype=np.uint8), sphere_log=np.zeros(n, dtype=INDEX),
        slot_log=np.zeros(n, dtype=INDEX), changes=np.zeros(5, dtype=np.int64))


@inline
def held_in_part(t, a, why):
    """Is slot a a body that these tables (a working set) hold in part? Then its members
    cannot be walked: Tables.changes[NEED] is set to name it and [NEED_WHY] to why (the event:
    NEED_MERGE, NEED_SCAN or NEED_SPLIT), and the caller stops."""
    if t.head[a] < -1:
        t.changes[NEED] = a + 1
        t.changes[NEED_WHY] = why
        return True
    return False


@inline
def _log(t, k, flag, rows, which):
    """Row k into the change log rows (t.changes[which] long), once: flag marks it in
    t.logged. Nothing while the log is off."""
    if t.changes[LOG_ON] != 0 and not (t.logged[k] & flag):
        t.logged[k] |= flag
        rows[t.changes[which]] = k
        t.changes[which] += 1


@kernel
def clear_log(t):
    """The change log emptied: the flags of its rows cleared (Tables.logged), its counts zero
    (it stays on or off as it was)."""
    for q in range(t.changes[0]):
        t.logged[t.sphere_log[q]] = 0
    for q in range(t.changes[1]):
        t.logged[t.slot_log[q]] = 0
    t.changes[0] = 0
    t.changes[1] = 0


@inline
def log_sphere(t, s):
    """Sphere s's per-sphere state is being written: into the change log, once (log on)."""
    _log(t, s, LOGGED_SPHERE, t.sphere_log, 0)


@inline
def log_slot(t, a):
    """Slot a's record is being written: into the change log, once (log on)."""
    _log(t, a, LOGGED_SLOT, t.slot_log, 1)


# The frame pool (Tables.frame): the frames by pool row, and the rows' bookkeeping, which is
# each rank's own (a rank takes rows in the order of its events): what is compared or sent
# between ranks is a slot's frame, never a row.
FRAME_POOL = ("Q", "P", "c", "G", "h")
FRAME_ROWS = ("frame", "frame_free", "frames")


@inline
def frame_row(t, a):
    """The frame pool row of slot a (a body: size >= 2), taken for it if it has none: a row
    given back first (last given, first taken), else the next new one. Its Q, P, c, G and h
    are what the previous holder left: whatever makes a body writes its Q, a plain frame's P,
    c, G and h are not read (Tables.plain), and every other frame is written whole before it
    is read."""
    f = t.frame[a]
    if f >= 0:
        return f
    if t.frames[1] > 0:
        t.frames[1] -= 1
        f = t.frame_free[t.frames[1]]
    else:
        f = t.frames[0]
        t.frames[0] += 1
    t.frame[a] = f
    return f


@inline
def drop_frame(t, a):
    """Slot a holds no body any more (a free sphere, or unused): its frame pool row, if any,
    is given back."""
    f = t.frame[a]
    if f >= 0:
        t.frame_free[t.frames[1]] = f
        t.frames[1] += 1
        t.frame[a] = -1


Workspace = namedtuple("Workspace", [
    # scratch of the per-step readings of docs/model.md section 9 (restructure step, contacts
    # prestep); kept clean between steps
    "v0",         # (N,3) velocity of a recorded sphere before its first impact of the step, m/s
    "dur",        # (N,) shortest impact duration the sphere took part in this step, s (inf idle)
    "touched",    # (N,) bool: sphere recorded this step
    "tlist",      # (N,) INDEX the recorded spheres, in the order first met
    "newb",       # (N,2) INDEX bonds made during the step (not tested unless bonds_tested all)
    "n",          # (2,) int64 recorded spheres, bonds made (lengths of tlist and newb)
    "slot_mark",  # (N,) INDEX aggregate flags / union-find parents (prestep), -1 idle
    "body0",      # (N,9) V, W, L of a body at the start of the step (prestep), SI units
])


def empty_workspace(n):
    """A Workspace for n spheres, O(n) memory; allocated once per run."""
    return Workspace(v0=np.zeros((n, 3)), dur=np.full(n, np.inf),
                     touched=np.zeros(n, dtype=np.bool_), tlist=np.zeros(n, dtype=INDEX),
                     newb=np.zeros((n, 2), dtype=INDEX), n=np.zeros(2, dtype=np.int64),
                     slot_mark=np.full(n, -1, dtype=INDEX), body0=np.zeros((n, 9)))
