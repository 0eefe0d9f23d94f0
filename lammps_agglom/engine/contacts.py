"""Contacts of one step: candidate pairs from LAMMPS -> touching pairs of different bodies.

The candidates are LAMMPS's own neighbor list (pair cutoff 2 a_max plus the neighbor skin,
read with compute property/local natom1 natom2, which lists each pair of the box on one rank),
each rank's part made unique and sorted by (min tag, max tag). They are read again after every
rebuild of that list (thermo keyword nbuild); LAMMPS rebuilds it before any sphere has moved
half the skin, so every pair within 2 a_max is in it. Each rank finds the touching pairs among
its own candidates, from the replicated tables; merged (entry.merged_pairs) they are the
touching pairs of all candidates in (min tag, max tag) order: the fixed, rank-independent
order of docs/model.md section 6.
"""
import numpy as np

from .jit import inline, kernel
from .tables import NEAR_PAIRS_LEFT_OUT

#: candidate_pairs counts by tag (O(m + n) time, an (n + 1) array) where the n spheres are
#: at most this many times the m pairs, and sorts the pairs' keys (O(m log m), no array of
#: n) where they are more: a rank of a large box lists the pairs of its own few spheres
DENSE_PAIRS = 4


def candidate_pairs(pairs, n):
    """(m, 2) tag pairs (any order, duplicates, 1-based floats from LAMMPS; tags <= n) ->
    sorted unique (k, 2) int64 pairs of 0-based indices with i < j. The same pairs by either
    path (DENSE_PAIRS)."""
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.asarray(pairs, dtype=np.float64)
    if n <= DENSE_PAIRS * len(pairs):
        return _unique_pairs(pairs, n)
    return _unique_pair_keys(pairs)


@kernel
def _unique_pair_keys(pairs):
    """candidate_pairs by sorting one int64 key a pair, (i << 32) | j (tags < 2^31, as
    LAMMPS's 32-bit tags are): memory O(m), whatever the number of spheres."""
    m = pairs.shape[0]
    keys = np.empty(m, dtype=np.int64)
    for q in range(m):
        a = np.int64(pairs[q, 0]) - 1
        b = np.int64(pairs[q, 1]) - 1
        keys[q] = (min(a, b) << 32) | max(a, b)
    keys.sort()
    out = np.empty((m, 2), dtype=np.int64)
    k = 0
    for q in range(m):
        i = keys[q] >> 32
        j = keys[q] & 0xFFFFFFFF
        if i == j or (q > 0 and keys[q] == keys[q - 1]):  # i == j and repeats dropped
            continue
        out[k, 0] = i
        out[k, 1] = j
        k += 1
    if k == m:
        return out
    return out[:k].copy()


@kernel
def _unique_pairs(pairs, n):
    # counting sort on the smaller index, then a short insertion sort of each row: O(m),
    # where np.unique's sort cost 5x more at 10^4 spheres (measured)
    m = pairs.shape[0]
    lo = np.empty(m, dtype=np.int64)
    hi = np.empty(m, dtype=np.int64)
    start = np.zeros(n + 1, dtype=np.int64)
    for q in range(m):
        a = np.int64(pairs[q, 0]) - 1
        b = np.int64(pairs[q, 1]) - 1
        lo[q] = min(a, b)
        hi[q] = max(a, b)
        start[lo[q] + 1] += 1
    for k in range(n):
        start[k + 1] += start[k]
    fill = start[:n].copy()
    row = np.empty(m, dtype=np.int64)
    for q in range(m):
        row[fill[lo[q]]] = hi[q]
        fill[lo[q]] += 1
    out = np.empty((m, 2), dtype=np.int64)
    k = 0
    for i in range(n):
        a, b = start[i], start[i + 1]
        for x in range(a + 1, b):
            v = row[x]
            y = x - 1
            while y >= a and row[y] > v:
                row[y + 1] = row[y]
                y -= 1
            row[y + 1] = v
        last = i  # drops i == j and repeats
        for x in range(a, b):
            if row[x] != last:
                out[k, 0] = i
                out[k, 1] = row[x]
                k += 1
                last = row[x]
    if k == m:  # LAMMPS lists each pair once (newton on): no copy of the whole list
        return out
    return out[:k].copy()


@inline
def minimum_image(d, box, shift):
    """Wrap the separation d into the nearest image in place; shift gets the box vectors
    removed (integers)."""
    for r in range(3):
        if -0.5 * box[r] <= d[r] < 0.5 * box[r]:
            shift[r] = 0  # the common case, without the division
        else:
            s = np.floor(d[r] / box[r] + 0.5)
            shift[r] = np.int64(s)
            d[r] -= s * box[r]


@inline
def _closer_than(t, i, j, margin, d, sh):
    """Is the gap |d| - (a_i + a_j) between spheres i and j (minimum image) below margin (m)?
    d (3,) and sh (3,) int are scratch."""
    for r in range(3):
        d[r] = t.pos[j, r] - t.pos[i, r]
    minimum_image(d, t.box, sh)
    reach = t.rad[i] + t.rad[j] + margin
    return d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < reach * reach


@kernel
def touching(t, cand, out):
    """Rows of cand (sorted) whose spheres overlap and belong to different aggregates;
    writes them to out in the same order and returns their number."""
    d = np.empty(3)
    sh = np.empty(3, dtype=np.int64)
    m = 0
    for q in range(cand.shape[0]):
        i = cand[q, 0]
        j = cand[q, 1]
        if t.agg[i] != t.agg[j] and _closer_than(t, i, j, 0.0, d, sh):
            out[m, 0] = i
            out[m, 1] = j
            m += 1
    return m


@kernel
def near_pairs(t, cand, margin, out):
    """Rows of cand (in order) whose spheres' gap |d| - (a_i + a_j) is below margin (m),
    written to out; returns their number. Until the spheres have moved less than margin / 2
    each since (flight.advance's bound), every touching pair of cand is among them, in the
    same order, so touching on them gives the same pairs. Pairs within one aggregate are
    kept: a split can separate them."""
    d = np.empty(3)
    sh = np.empty(3, dtype=np.int64)
    m = 0
    for q in range(cand.shape[0]):
        i = cand[q, 0]
        j = cand[q, 1]
        if _closer_than(t, i, j, margin, d, sh):
            out[m, 0] = i
            out[m, 1] = j
            m += 1
    return m


class NearPairs:
    """The near-pair list of a run: the candidates whose gaps are below margin (m), tested
    instead of all candidates while no sphere can have moved 0.45 margin since the list was
    made (the sum of flight.advance's per-step bounds), so that the touching pairs found and
    their order are the same as from all candidates. When spheres are fast (early on) a list
    would last a step or two and cost more than it saves: then none is made and all
    candidates are tested, judged from the last step's bound, the same on every rank.

    The candidates it leaves out are counted (tables.SKIPS) in `left`, a Python int (one
    addition a step, a fifth of the cost of an increment of a numpy counter), which
    flush() moves into the tables' counter: the driver flushes before it reads or stores the
    counters and before it drops the list. With candidates per rank each rank's list leaves
    out its own: the driver sends take() with the step's gather and adds every rank's to the
    tables (gathered), so that the counter is the same on every rank and at any rank count
    (the lists are made at the same steps on every rank: the bound and the rebuilds are)."""

    def __init__(self, margin, min_life=3):
        self.margin = margin
        self.limit = 0.45 * margin  # under margin / 2: room for round-off
        self.min_life = min_life    # steps a list must be expected to last to be worth making
        self.drift = 0.0            # summed bound since the list was made, m
        self.last = np.inf          # the last step's bound, m
        self.n = -1                 # pairs in the list, -1: no list
        self.rows = np.zeros((0, 2), dtype=np.int64)
        self.gap = 0                # candidates the list leaves out (while n >= 0)
        self.left = 0               # candidates left out since the last flush

    def new_candidates(self, ncand):
        """The candidates changed: the list is void (pairs makes the next one, in an array of
        the candidates' own integer type: the decomposed run's rows are 32-bit)."""
        self.n = -1

    def moved(self, bound):
        """A step's free flight moved no sphere more than bound (m)."""
        self.drift += bound
        self.last = bound

    def pairs(self, t, cand):
        """The pairs of cand to look for this step's contacts in."""
        if self.n >= 0 and self.drift < self.limit:
            self.left += self.gap
            return self.rows[:self.n]
        if self.last * self.min_life > self.limit or len(cand) == 0:
            self.n = -1
            return cand
        if self.rows.shape[0] < len(cand) or self.rows.dtype != cand.dtype:
            self.rows = np.zeros((len(cand), 2), dtype=cand.dtype)
        self.n = near_pairs(t, cand, self.margin, self.rows)
        self.drift = 0.0
        self.gap = len(cand) - self.n
        self.left += self.gap
        return self.rows[:self.n]

    def take(self):
        """The candidates left out since the last take or flush (this rank's), now 0."""
        left, self.left = self.left, 0
        return left

    def flush(self, t):
        """Add the candidates left out since the last flush to t.count[NEAR_PAIRS_LEFT_OUT]."""
        t.count[NEAR_PAIRS_LEFT_OUT] += self.take()

    @staticmethod
    def gathered(t, lefts):
        """Add every rank's take() of a step (gathered) to t.count[NEAR_PAIRS_LEFT_OUT]."""
        t.count[NEAR_PAIRS_LEFT_OUT] += sum(lefts)


@kernel
def merge_pair_runs(pairs, bounds):
    """The union of sorted runs of pairs (rows (i, j); run r is pairs[bounds[r]:bounds[r+1]],
    in (i, j) order, no pair twice within a run) in (i, j) order, each pair once: two-way merges
    of neighbouring runs until one is left, O(m log runs). What entry.merged_pairs returns."""
    src = pairs.copy()
    dst = np.empty_like(src)
    b = bounds.copy()
    nb = b.shape[0]
    while nb > 2:
        out = 0
        k = 0
        for r in range(0, nb - 1, 2):
            lo = b[r]
            mid = b[r + 1]
            hi = b[r + 2] if r + 2 < nb else mid
            start = out
            p, q = lo, mid
            while p < mid or q < hi:
                if q >= hi or (p < mid and (src[p, 0] < src[q, 0] or (
                        src[p, 0] == src[q, 0] and src[p, 1] <= src[q, 1]))):
                    take = p
                    p += 1
                    if q < hi and src[q, 0] == src[take, 0] and src[q, 1] == src[take, 1]:
                        q += 1  # the same pair in both runs (periodic images): once
                else:
                    take = q
                    q += 1
                dst[out, 0] = src[take, 0]
                dst[out, 1] = src[take, 1]
                out += 1
            b[k] = start
            k += 1
        b[k] = out
        nb = k + 1
        src, dst = dst, src
    return src[:b[nb - 1]].copy()
