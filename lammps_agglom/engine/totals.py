"""A step's totals (momentum, kinetic energy, mass) as exact sums, the same double in whatever
order and whatever partition over ranks the terms are summed (issue 19: once no table holds
every slot, no rank can sum them in slot order as flight.kinetic_totals does).

Every double is an integer multiple of 2^-OFFSET (2^-1126 leaves room for the trailing zeros
of a subnormal's 53-bit integer mantissa). A sum is kept as NLIMBS int64 limbs of LIMB_BITS
bits each, Σ limb_i 2^(LIMB_BITS i - OFFSET), every term adding at most 2^32 to each of
three limbs: integer additions, so the limbs of any partition add up (an allreduce SUM) to
the same integers, which `rounded` turns into the correctly rounded double of the exact sum
(math.fsum's result). The limbs hold 2^30 terms before they could overflow.

The terms are those of flight._sums, each computed in the same operations: a slot's
momentum M V, its kinetic energy 0.5 M |V|^2 + 0.5 L . W (docs/model.md section 2) and its
mass M. Only the order of the additions differs, so the exact sum differs from the slot-order
sum by that sum's round-off (tests/engine/test_totals.py measures it).
"""
import math

import numpy as np

from .jit import kernel

LIMB_BITS = 32
OFFSET = 1126
NLIMBS = (1024 - 53 + OFFSET) // LIMB_BITS + 3
_MASK = (1 << LIMB_BITS) - 1
_LIMB_SHIFT = LIMB_BITS.bit_length() - 1  # E >> _LIMB_SHIFT is E // LIMB_BITS (E >= 0)
assert 1 << _LIMB_SHIFT == LIMB_BITS
_FRACTION = (1 << 52) - 1  # a double's 52 fraction bits (IEEE 754 binary64)
NTOTALS = 5  # P (3 components), kinetic energy, mass
KE = 3       # the kinetic energy's row of slot_terms
NANGULAR = NTOTALS + 4  # with angular: the angular momentum (3 components), M |V|


def rounded(limbs):
    """The correctly rounded double of the sum the limbs hold (Python's integer division
    rounds correctly)."""
    value = 0
    for i in range(len(limbs) - 1, -1, -1):
        value = (value << LIMB_BITS) + int(limbs[i])
    return value / (1 << OFFSET)


def slot_terms(t, slots, angular=False, rows=None):
    """(NTOTALS, n) the terms of the slots `slots` of tables t (live slots: size > 0), as
    flight._sums computes them: M V (3 rows), 0.5 M |V|^2 + 0.5 L . W, M; with angular
    (NANGULAR rows) also the angular momentum about the origin, M X x V + L (3 rows), and
    the momentum scale's M |V| (flight.totals'). rows (first, end): those rows alone.
    Compiled, one pass (_terms_into): no gathered copy of the arrays it reads."""
    slots = np.ascontiguousarray(slots, dtype=np.int64)
    first, end = rows if rows is not None else (0, NANGULAR if angular else NTOTALS)
    out = np.empty((end - first, len(slots)))
    _terms_into(t.M, t.V, t.W, t.L, t.X, slots, first, end, out)
    return out


def ke_terms(t, slots):
    """(n,) slot_terms' kinetic-energy row alone, 0.5 M |V|^2 + 0.5 L . W (J) of each of
    `slots`, the same doubles (flight leaves the bodies' other terms as they were:
    RankEngine's snapshot of them)."""
    return slot_terms(t, slots, rows=(KE, KE + 1))[0]


@kernel
def _terms_into(M, V, W, L, X, slots, first, end, out):
    """Rows first..end - 1 of slot_terms of each of `slots` into out[r - first, q], in
    flight._sums' operations (the same doubles): the one place these terms are made, for
    slot_terms, ke_terms and the exact sums (_add_slot_terms). Compiled: numpy's gathers of
    the four arrays cost 0.56 against 0.08 ms for the kinetic energy of 9 558 bodies, and
    0.70 against 0.15 ms for slot_terms of 20 685 slots (measured); the angular rows in numpy
    held gathered copies of M, V, L and X and a stacked copy of every slot's terms (about 40
    and 36 MB a rank at 10^6 spheres and np 2, from their sizes). Returns whether every term
    is finite."""
    finite = True
    for q in range(len(slots)):
        k = slots[q]
        for r in range(first, end):
            if r < 3:
                x = M[k] * V[k, r]
            elif r == KE:
                v2 = V[k, 0] * V[k, 0] + V[k, 1] * V[k, 1] + V[k, 2] * V[k, 2]
                x = 0.5 * M[k] * v2 + 0.5 * (L[k, 0] * W[k, 0] + L[k, 1] * W[k, 1]
                                             + L[k, 2] * W[k, 2])
            elif r == KE + 1:
                x = M[k]
            elif r == NTOTALS:
                x = M[k] * (X[k, 1] * V[k, 2] - X[k, 2] * V[k, 1]) + L[k, 0]
            elif r == NTOTALS + 1:
                x = M[k] * (X[k, 2] * V[k, 0] - X[k, 0] * V[k, 2]) + L[k, 1]
            elif r == NTOTALS + 2:
                x = M[k] * (X[k, 0] * V[k, 1] - X[k, 1] * V[k, 0]) + L[k, 2]
            else:
                x = M[k] * np.sqrt(V[k, 0] * V[k, 0] + V[k, 1] * V[k, 1] + V[k, 2] * V[k, 2])
            finite = finite and math.isfinite(x)
            out[r - first, q] = x
    return finite


def angular_scale_terms(t, slots=slice(None)):
    """(n,) M |X - c| |V| of the slots `slots` (all rows by default; c the box's centre): the
    terms of the angular momentum drift's scale, summed (np.sum) over every slot at the start
    of a run."""
    c = 0.5 * t.box
    return t.M[slots] * np.linalg.norm(t.X[slots] - c, axis=1) * np.linalg.norm(t.V[slots], axis=1)


def partial_totals(t, slots, rows=(0, NTOTALS)):
    """(NTOTALS, NLIMBS) int64: the exact sums of slot_terms over `slots`, to be added over
    the ranks (each slot on one of them) and turned into totals by totals_of; None where a
    term is not finite. rows (first, end): only those rows of slot_terms' (KE, KE + 1: the
    kinetic energy's alone). limbs_of(slot_terms(t, slots)[first:end]), limb for limb, in one
    compiled call that makes no terms array of all the slots, only a block's
    (_add_slot_terms)."""
    slots = np.ascontiguousarray(slots, dtype=np.int64)
    out = np.zeros((rows[1] - rows[0], NLIMBS), dtype=np.int64)
    if not _add_slot_terms(t.M, t.V, t.W, t.L, t.X, slots, rows[0], rows[1], out):
        return None
    return out


def logged_change(t, live, before, logged):
    """(NTOTALS, NLIMBS) int64: the exact change of partial_totals over a resolution's slots
    from `before` (slot_terms of the live slots `live`, increasing, taken before its events)
    to tables t after them, summed over the slots the events wrote alone (`logged`: the
    change log's slots, each once; every slot whose terms changed is among them, and no other
    slot's terms changed, so they add nothing): their terms now where live, less their terms
    before where they were live. The same limbs as partial_totals after less before over
    every live slot (integer limbs: exact), without a second pass over the unchanged ones.
    None where a term before or after is not finite."""
    if not np.all(np.isfinite(before)):
        return None
    logged = np.asarray(logged, dtype=np.int64)
    after = partial_totals(t, logged[t.size[logged] > 0])
    if after is None:
        return None
    if len(live) == 0:
        return after
    k = np.minimum(np.searchsorted(live, logged), len(live) - 1)
    return after - limbs_of(before[:, k[live[k] == logged]])


def limbs_of(terms):
    """(rows, NLIMBS) int64: the exact sum of each row of terms (one compiled pass:
    _add_rows), or None where a term is not finite (the totals are then not finite: the
    driver's error)."""
    terms = np.ascontiguousarray(terms, dtype=np.float64)
    if terms.ndim != 2:
        raise ValueError("totals.limbs_of: terms must be (rows, n)")
    if not np.all(np.isfinite(terms)):
        return None
    out = np.zeros((terms.shape[0], NLIMBS), dtype=np.int64)
    _add_rows(terms, out)
    return out


@kernel
def _add_rows(terms, out):
    """Each row of terms added into the row's limbs of out (_add_columns)."""
    _add_columns(terms, terms.shape[1], out)


#: slots whose terms _add_slot_terms computes before it adds them (a scratch of 5 x 1024
#: doubles, 40 kB: in cache, and no terms array of every slot)
_BLOCK = 1024


@kernel
def _add_slot_terms(M, V, W, L, X, slots, first, end, out):
    """slot_terms' rows first..end - 1 of each of `slots` (_terms_into) added into out's rows
    0..end - first, a block of slots at a time (_add_columns). Returns False where a term is
    not finite (nothing more is added then)."""
    block = np.empty((end - first, _BLOCK))
    for b0 in range(0, len(slots), _BLOCK):
        m = min(_BLOCK, len(slots) - b0)
        if not _terms_into(M, V, W, L, X, slots[b0:b0 + m], first, end, block):
            return False
        _add_columns(block, m, out)
    return True


@kernel
def _add_columns(terms, m, out):
    """The first m terms of each row of terms (finite) added into that row's limbs of out
    (integer additions: the order changes no limb's value). A finite x is +-M 2^(b - 1075)
    exactly, read from its bits (buf: a (1,) float64 scratch, bits its int64 view; no libm
    call): M the 52 fraction bits with the implicit leading 1 of a normal number, b its
    biased exponent (1 for a subnormal's). E = b - 1075 + OFFSET >= 52, so the limb and the
    shift are the shifts of a non-negative integer. M 2^shift = lo 2^shift + hi 2^(32 +
    shift), lo < 2^32 and hi < 2^21: each shifted part fits an int64 and is split at the
    limb boundary, so each limb takes the bits of |x| in its range, whatever the
    representation of x. Written out in the loop: as an inlined helper called for each term
    the same code cost 14 times as much (4.0 against 0.28 ms for 95 000 terms, measured;
    likely numba's reference counts of the arrays at every call)."""
    buf = np.empty(1)
    bits = buf.view(np.int64)
    for r in range(terms.shape[0]):
        for k in range(m):
            x = terms[r, k]
            if x == 0.0:
                continue
            buf[0] = x
            b = bits[0]
            biased = (b >> 52) & 0x7ff
            M = b & _FRACTION
            if biased == 0:  # a subnormal: no implicit bit, the smallest exponent
                biased = 1
            else:
                M |= np.int64(1) << 52
            E = biased - 1075 + OFFSET
            limb = E >> _LIMB_SHIFT
            shift = E & (LIMB_BITS - 1)
            sign = np.int64(-1) if b < 0 else np.int64(1)
            lo = (M & _MASK) << shift
            hi = (M >> LIMB_BITS) << shift
            out[r, limb] += sign * (lo & _MASK)
            out[r, limb + 1] += sign * (lo >> LIMB_BITS)
            out[r, limb + 1] += sign * (hi & _MASK)
            out[r, limb + 2] += sign * (hi >> LIMB_BITS)


def slot_order(slots):
    """The order that takes the slots `slots` (any order, each once) in increasing slot
    order, as flight._sums adds their terms, or None where there are none."""
    slots = np.asarray(slots, dtype=np.int64)
    return np.argsort(slots, kind="stable") if len(slots) else None


def add_in_order(row, order, start=0.0):
    """The terms `row` (n,) added one after another from zero in `order` (slot_order's), as
    flight._sums adds them (not pairwise, as np.sum would): one compiled pass along the
    order, no permuted copy. start: the sum so far of terms before these in slot order (a
    sum taken in parts, each part's slots after the last's: the same bits as in one pass)."""
    out = np.array([float(start)])
    _add_in_order(np.ascontiguousarray(row, dtype=np.float64).reshape(1, -1), order, out)
    return float(out[0])


def _in_slot_order(slots, terms):
    """Each row of terms (rows, n) over the slots `slots` (any order) added in increasing
    slot order (add_in_order), or None where there are no slots."""
    order = slot_order(slots)
    if order is None:
        return None
    out = np.zeros(len(terms))
    _add_in_order(np.ascontiguousarray(terms, dtype=np.float64), order, out)
    return out


@kernel
def _add_in_order(terms, order, out):
    """Each row of terms added in `order` onto out's value for it."""
    for r in range(terms.shape[0]):
        acc = out[r]
        for k in order:
            acc += terms[r, k]
        out[r] = acc


def kinetic_of_sums(v):
    """(P (3,), kinetic energy, mass) from the slot-order sums v of slot_terms' rows (None:
    no slots)."""
    if v is None:
        return np.zeros(3), 0.0, 0.0
    return np.array(v[:3], dtype=np.float64), float(v[3]), float(v[4])


def totals_of_sums(v):
    """(P (3,), angular momentum about the origin (3,), kinetic energy, mass, momentum scale)
    from the slot-order sums v of slot_terms(..., angular=True)'s rows (None: no slots)."""
    if v is None:
        return np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0
    return (np.array(v[:3], dtype=np.float64), np.array(v[5:8], dtype=np.float64),
            float(v[3]), float(v[4]), float(v[8]))


def slot_order_sums(slots, terms):
    """(P (3,), kinetic energy, mass): the terms (slot_terms' rows, (NTOTALS, n)) of the live
    slots `slots` (in any order: every rank's, gathered where a value is printed) added in
    increasing slot order, as flight.kinetic_totals adds them: its values bit for bit,
    whatever partition the terms came from."""
    return kinetic_of_sums(_in_slot_order(slots, terms))


def slot_order_totals(slots, terms):
    """(P (3,), angular momentum about the origin (3,), kinetic energy, mass, momentum scale):
    flight.totals' values bit for bit from the terms of slot_terms(..., angular=True) of the
    live slots `slots` (any order, any partition), added in increasing slot order."""
    return totals_of_sums(_in_slot_order(slots, terms))


def totals_of(limbs):
    """(P (3,), kinetic energy, mass) from the added partial_totals: flight.kinetic_totals'
    quantities, each the correctly rounded exact sum of its terms (NaN where limbs is None:
    a term was not finite)."""
    if limbs is None:
        return np.full(3, np.nan), np.nan, np.nan
    v = [rounded(row) for row in limbs]
    return np.array(v[:3]), v[3], v[4]


__all__ = ["rounded", "slot_terms", "ke_terms", "angular_scale_terms", "partial_totals", "limbs_of", "totals_of",
           "slot_order_sums", "slot_order_totals", "slot_order", "add_in_order",
           "kinetic_of_sums", "totals_of_sums", "logged_change", "NLIMBS"]
