"""The step's totals as exact sums (engine/totals.py): the correctly rounded exact sum
(math.fsum's), the same double whatever the order and the partition of the terms; against
flight.kinetic_totals' slot-order sums, the difference is that sum's round-off."""
import math

import numpy as np
import pytest

from lammps_agglom.engine import totals
from lammps_agglom.engine.flight import kinetic_totals

from helpers import busy_tables


def wide_doubles(rng, n):
    """Doubles of both signs over the whole exponent range, with zeros and subnormals."""
    x = rng.standard_normal(n) * np.exp2(rng.integers(-1070, 1000, n).astype(float))
    x[rng.random(n) < 0.05] = 0.0
    x[:3] = [5e-324, -2.5e-322, 1.5e-310]
    return x


@pytest.mark.parametrize("scale", ["wide", "narrow"])
def test_the_sum_is_the_correctly_rounded_exact_sum_in_any_order_and_partition(scale):
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = wide_doubles(rng, 500) if scale == "wide" else rng.standard_normal(2000)
        want = math.fsum(x)
        assert totals.rounded(totals.limbs_of(x[None, :])[0]) == want
        cut = np.sort(rng.integers(0, len(x), 3))
        order = rng.permutation(len(x))
        parts = [totals.limbs_of(p[None, :])[0] for p in np.split(x[order], cut)]
        assert totals.rounded(np.sum(parts, axis=0)) == want


def test_cancellation_is_exact():
    x = np.array([1e300, 1.0, -1e300, 2.0 ** -1000, 3.0])
    assert totals.rounded(totals.limbs_of(x[None, :])[0]) == 4.0 + 2.0 ** -1000 == math.fsum(x)


def test_the_totals_of_a_busy_scene_split_over_ranks():
    """The terms are kinetic_totals': added one by one in slot order they give its totals bit
    for bit. The exact totals of all slots equal the sum of three ranks' partial totals, bit
    for bit, and differ from the slot-order sums within those sums' round-off bound,
    (n - 1) 2^-53 sum |term|."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    t.V[:] *= np.random.default_rng(3).standard_normal(t.V.shape)  # terms of both signs
    live = np.flatnonzero(t.size > 0)
    terms = totals.slot_terms(t, live)
    Pk, kek, mtk = kinetic_totals(t)
    in_order = [0.0] * totals.NTOTALS
    for row in terms.T:
        in_order = [a + b for a, b in zip(in_order, row)]
    assert in_order == [*Pk, kek, mtk]
    P, ke, mt = totals.totals_of(totals.partial_totals(t, live))
    parts = [totals.partial_totals(t, live[r::3]) for r in range(3)]
    P3, ke3, mt3 = totals.totals_of(np.sum(parts, axis=0))
    assert np.array_equal(P, P3) and ke == ke3 and mt == mt3
    exact = [*P, ke, mt]
    for q, row in enumerate(terms):
        assert exact[q] == math.fsum(row)
        bound = (len(row) - 1) * 2.0 ** -53 * math.fsum(np.abs(row))
        assert abs(exact[q] - in_order[q]) <= bound, q


def test_slot_order_sums_from_any_partition_are_kinetic_totals():
    """The printed totals of the decomposed engine (docs/engine.md, Decisions): the live slots'
    terms from three "ranks", gathered in any order, added in slot order: kinetic_totals'
    values bit for bit."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    t.V[:] *= np.random.default_rng(5).standard_normal(t.V.shape)
    live = np.flatnonzero(t.size > 0)
    Pk, kek, mtk = kinetic_totals(t)
    order = np.random.default_rng(6).permutation(len(live))
    parts = [live[order][r::3] for r in range(3)]
    slots = np.concatenate(parts)
    terms = np.hstack([totals.slot_terms(t, s) for s in parts])
    P, ke, mt = totals.slot_order_sums(slots, terms)
    assert np.array_equal(P, Pk) and ke == kek and mt == mtk
    assert totals.slot_order_sums(np.zeros(0, dtype=np.int64), np.zeros((5, 0)))[1] == 0.0


def test_slot_order_totals_from_any_partition_are_flight_totals():
    """The summary's totals of the decomposed run: with the angular terms, the live slots'
    terms from three "ranks" added in slot order are flight.totals' five values bit for bit
    (momentum, angular momentum about the origin, kinetic energy, mass, momentum scale)."""
    from lammps_agglom.engine.flight import totals as flight_totals
    t, p, cand, dt = busy_tables(Qh=6.0)
    rng = np.random.default_rng(8)
    t.V[:] *= rng.standard_normal(t.V.shape)
    t.L[:] = rng.standard_normal(t.L.shape) * 1e-20
    live = np.flatnonzero(t.size > 0)
    order = rng.permutation(len(live))
    parts = [live[order][r::3] for r in range(3)]
    terms = np.hstack([totals.slot_terms(t, s, angular=True) for s in parts])
    got = totals.slot_order_totals(np.concatenate(parts), terms)
    want = flight_totals(t)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    assert got[2:] == tuple(float(x) for x in want[2:])


def test_the_limbs_of_rows_are_each_rows_exact_sum():
    """limbs_of (one compiled pass over rows of terms) gives each row's exact sum (math.fsum's
    after rounding) over the whole exponent range, zeros and subnormals, the same limbs as the
    row alone, and None where a term is not finite."""
    rng = np.random.default_rng(11)
    rows = np.vstack([wide_doubles(rng, 400), rng.standard_normal(400)])
    got = totals.limbs_of(rows)
    for r, row in enumerate(rows):
        assert totals.rounded(got[r]) == math.fsum(row)
        assert np.array_equal(got[r], totals.limbs_of(row[None, :])[0])
    bad = rows.copy()
    bad[1, 7] = np.inf
    assert totals.limbs_of(bad) is None
    assert totals.limbs_of(np.zeros((2, 0))).shape == (2, totals.NLIMBS)


def test_partial_totals_are_the_limbs_of_slot_terms():
    """partial_totals (terms made a block of slots at a time and added in one compiled pass)
    gives limbs_of(slot_terms) limb for limb, over slots in any order and several blocks, for the kinetic energy's row alone, over the
    whole exponent range (values of both signs, subnormals, zeros), and None where a term
    of the rows asked for is not finite."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    rng = np.random.default_rng(5)
    # factors of 2^-340..2^340: their products of three span the whole range, subnormals too
    spread = lambda n: rng.standard_normal(n) * np.exp2(rng.integers(-340, 340, n).astype(float))
    for f in ("V", "W", "L"):
        a = getattr(t, f)
        a[:] = spread(a.size).reshape(a.shape)
        a[rng.random(a.shape) < 0.05] = 0.0
    t.M[:] = np.abs(spread(len(t.M)))
    slots = rng.permutation(np.flatnonzero(t.size > 0))
    want = totals.limbs_of(totals.slot_terms(t, slots))
    assert want is not None and np.any(want != 0)
    assert np.array_equal(totals.partial_totals(t, slots), want)
    ke = totals.partial_totals(t, slots, (totals.KE, totals.KE + 1))
    assert np.array_equal(ke, want[totals.KE:totals.KE + 1])
    # the compiled terms (slot_terms, ke_terms) against flight._sums' formulas in numpy
    M, V, W, L = t.M[slots], t.V[slots], t.W[slots], t.L[slots]
    v2 = V[:, 0] * V[:, 0] + V[:, 1] * V[:, 1] + V[:, 2] * V[:, 2]
    ke_numpy = 0.5 * M * v2 + 0.5 * (L[:, 0] * W[:, 0] + L[:, 1] * W[:, 1] + L[:, 2] * W[:, 2])
    terms_numpy = np.vstack([M * V[:, 0], M * V[:, 1], M * V[:, 2], ke_numpy, M])
    assert np.array_equal(totals.slot_terms(t, slots), terms_numpy)
    assert np.array_equal(totals.ke_terms(t, slots), ke_numpy)
    assert totals.partial_totals(t, slots[:0]).shape == (totals.NTOTALS, totals.NLIMBS)
    # terms are made a block of slots at a time: slots over several blocks, the last part
    many = np.tile(slots, 3 * totals._BLOCK // len(slots) + 1)[:3 * totals._BLOCK + 17]
    assert np.array_equal(totals.partial_totals(t, many),
                          totals.limbs_of(totals.slot_terms(t, many)))
    t.M[slots[3]] = np.nan  # no row is finite for this slot
    assert totals.partial_totals(t, slots) is None
    assert totals.partial_totals(t, np.concatenate([many, slots[3:4]])) is None  # a late block
    t.M[slots[3]] = 1.0
    t.W[slots[4], 1] = np.inf  # only the kinetic energy is not finite
    assert totals.partial_totals(t, slots, (0, 3)) is not None
    assert totals.partial_totals(t, slots, (totals.KE, totals.KE + 1)) is None


def test_the_change_from_the_logged_slots_is_the_change_over_every_live_slot():
    """logged_change (terms before of every live slot kept, summed after over the slots the
    events wrote alone) gives partial_totals after less before over every live slot, limb for
    limb: a slot changed, one killed (size 0), one made live (a split's new id), and None
    where a term before or after is not finite."""
    t, p, cand, dt = busy_tables(Qh=6.0)
    rng = np.random.default_rng(11)
    born = np.flatnonzero(t.size > 0)[9]
    t.size[born] = 0  # unused before the events
    live = np.flatnonzero(t.size > 0)
    before = totals.slot_terms(t, live)
    full_before = totals.partial_totals(t, live)
    changed, killed = live[[2, 7, 40]], live[5]
    t.V[changed] += rng.standard_normal((3, 3))
    t.W[changed[0]] *= 1.5
    t.size[killed] = 0
    t.size[born], t.M[born], t.V[born] = 1, 2.0, (1.0, -2.0, 0.5)
    logged = np.array([born, changed[1], killed, changed[0], changed[2]])
    now = np.flatnonzero(t.size > 0)
    want = totals.partial_totals(t, now) - full_before
    assert np.any(want != 0)
    assert np.array_equal(totals.logged_change(t, live, before, logged), want)
    assert np.array_equal(totals.logged_change(t, live, before, logged[:0]),
                          np.zeros_like(want))
    t.V[changed[1], 0] = np.nan  # after
    assert totals.logged_change(t, live, before, logged) is None
    t.V[changed[1], 0] = 0.0
    before[0, 3] = np.inf  # before
    assert totals.logged_change(t, live, before, logged) is None


@pytest.mark.parametrize("chunk", [1, 3, 17, None])
def test_slot_order_sums_in_parts_are_the_sums_in_one_pass(chunk):
    """decomposed.sums_to_root adds the slots in parts by slot id, each part onto the parts
    before (add_in_order's start): the same doubles as one pass in slot order (every part
    size, one slot a part included), and None where there are no slots."""
    from mpi4py import MPI
    from lammps_agglom.engine.decomposed import sums_to_root
    rng = np.random.default_rng(11)
    slots = rng.permutation(200)[:120] * 3  # any order, gaps between the ids
    terms = np.stack([wide_doubles(rng, len(slots)), rng.standard_normal(len(slots))])
    want = totals._in_slot_order(slots, terms)
    got = sums_to_root(MPI.COMM_SELF, slots, terms, chunk)
    assert got.tobytes() == want.tobytes()
    order = totals.slot_order(slots)
    half = order[:50]
    part = totals.add_in_order(terms[1], half)
    assert totals.add_in_order(terms[1], order[50:], part) == want[1]
    assert sums_to_root(MPI.COMM_SELF, np.zeros(0, dtype=np.int64), np.zeros((2, 0)), chunk) is None
