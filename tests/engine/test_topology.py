"""Merges and splits at the cost of the smaller part (lammps_agglom.engine.topology), their
records against the ones rebuilt from the members (engine/audit.py) and against the reference
core (lammps_agglom.aggregates.split), the id rules, and the exact masses (engine/records.py).
No LAMMPS."""
from fractions import Fraction

import numpy as np
import pytest

from lammps_agglom import aggregates as ref
from lammps_agglom.engine import state
from lammps_agglom.engine.audit import audit_slot
from lammps_agglom.engine.flight import advance, totals
from lammps_agglom.engine.records import mq_add, mq_sub, mq_value, sphere_mq
from lammps_agglom.engine.tables import (AUDIT_FAILURES, AUDIT_I, AUDIT_IB, AUDIT_L, AUDIT_ON,
                                         AUDIT_P, AUDIT_POS, AUDIT_X, MEMBERS_TOUCHED,
                                         SMALLER_PARTS)
from lammps_agglom.engine.topology import WORK_TOPOLOGY, merge, remove_bond, split
from lammps_agglom.testing import tables_of

RHO = 6000.0


def _tree(rng, n, first=0, spin=3e3):
    return ref.random_cluster(rng, n, first_id=first, velocity=rng.normal(size=3),
                              omega=rng.normal(size=3) * spin)


def _audited(t):
    t.audit[:] = 0.0
    t.audit[AUDIT_ON] = 1.0
    return t


def _assert_clean(t, tol=1e-12):
    assert t.audit[AUDIT_FAILURES] == 0
    for k in (AUDIT_POS, AUDIT_X, AUDIT_P, AUDIT_L, AUDIT_I, AUDIT_IB):
        assert t.audit[k] <= tol, k


def _members(t, a):
    out, s = [], t.head[a]
    while s >= 0:
        out.append(int(s))
        s = t.nxt[s]
    return out


def test_a_merge_moves_only_the_smaller_body_and_keeps_the_larger_ones_id_and_frame():
    rng = np.random.default_rng(1)
    big = _tree(rng, 40, first=0)
    small = ref.place_in_contact(big, _tree(rng, 3, first=40), 17, 40, rng.normal(size=3))
    # the larger body has the larger id: the merged id is its id, not the smallest tag
    t = state.tables_from_aggregates([(big, 3, 0.0), (small, -40, 0.0)], 12, [1.0] * 3)
    A, B = t.agg[0], t.agg[3]  # small (ids 0..2) and big (ids 3..42)
    assert (t.size[A], t.size[B]) == (3, 40)
    advance(t, 1e-7)  # frames current, as in a run
    _audited(t)
    off_big = t.off[3:43].copy()
    P0, L0, _, _, pscale = totals(t)
    fs = np.zeros(3)
    keep = merge(t, A, B, 0, 3 + 17, np.zeros(3, dtype=np.int64), fs,
                 np.empty(WORK_TOPOLOGY))
    assert keep == B and t.size[B] == 43 and t.size[A] == 0
    assert np.array_equal(t.off[3:43], off_big)  # the larger body's offsets: not a bit changed
    assert sorted(_members(t, keep)) == list(range(43))
    assert t.count[MEMBERS_TOUCHED] == 3 and t.count[SMALLER_PARTS] == 3
    _assert_clean(t)
    P1, L1, _, _, _ = totals(t)
    np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-14 * pscale)
    np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-14 * (pscale + np.abs(L0).sum()))


@pytest.mark.parametrize("smaller", ["A", "B"])
def test_a_merge_across_the_boundary_reimages_the_smaller_body_only(smaller):
    """Sphere i (of A) touches sphere j (of B) through the periodic boundary: whichever of the
    two is smaller moves by the box vector, with its image flags, and dL_img books it."""
    rng = np.random.default_rng(2)
    L = 0.01
    nA, nB = (2, 12) if smaller == "A" else (12, 2)
    a = _tree(rng, nA, first=0, spin=1e3)
    b = _tree(rng, nB, first=nA, spin=1e3)
    # A near x = 0, B near x = L: they touch through the boundary
    a = a.translated([0.0005, 0.005, 0.005] - a.centres[0])
    b = ref.place_in_contact(a, b, 0, nA, [-1.0, 0.0, 0.0]).translated([L, 0.0, 0.0])
    t = state.tables_from_aggregates([(a, 0, 0.0), (b, 0, 0.0)], 12, [L] * 3)
    A, B = t.agg[0], t.agg[nA]
    pos0 = t.pos.copy()
    _audited(t)
    shift = np.array([1, 0, 0], dtype=np.int64)  # B seen at X_B - L x from A
    fs = np.zeros(3)
    keep = merge(t, A, B, 0, nA, shift, fs, np.empty(WORK_TOPOLOGY))
    moved = range(nA) if smaller == "A" else range(nA, nA + nB)
    still = range(nA, nA + nB) if smaller == "A" else range(nA)
    assert keep == (B if smaller == "A" else A)
    for s in still:
        assert np.array_equal(t.pos[s], pos0[s]) and not t.imgdelta[s].any()
    sign = 1 if smaller == "A" else -1
    for s in moved:
        np.testing.assert_array_equal(t.imgdelta[s], sign * shift)
        np.testing.assert_allclose(t.pos[s], pos0[s] + sign * shift * L, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(fs, shift * L if smaller == "A" else 0.0)
    assert np.any(t.dL_img != 0.0)
    _assert_clean(t)


def _break(t, bonds):
    brk = np.array([(min(i, j), max(i, j)) for i, j in bonds], dtype=np.int64)
    for i, j in bonds:
        remove_bond(t, i, j)
        remove_bond(t, j, i)
    return brk


@pytest.mark.parametrize("trial", range(12))
def test_a_split_matches_the_reference_and_costs_the_parts_that_leave(trial):
    """A random 150-sphere tree loses 1-4 random bonds at once: the parts are the reference's
    components with the same rigid motions (to round-off), the largest stays, every record
    audits clean, the totals are kept, the ids follow the rules, and the search labels about as
    many spheres as leave (plus the seeds' share of the part that stays)."""
    rng = np.random.default_rng(100 + trial)
    n = 150
    agg = _tree(rng, n)
    t = tables_of([agg])
    advance(t, 1e-7)
    a = int(t.agg[0])
    _audited(t)
    P0, L0, ke0, _, pscale = totals(t)
    body = ref.RigidBody(t.M[a], np.eye(3), t.X[a].copy(), t.V[a].copy(), t.W[a].copy())
    before = ref.Aggregate(np.arange(n), t.pos[:n].copy(), t.rad[:n], t.mass[:n], agg.bonds,
                           body)
    bonds = sorted(agg.bonds)
    cut = [bonds[k] for k in rng.choice(len(bonds), rng.integers(1, 5), replace=False)]
    brk = _break(t, cut)
    parts = split(t, a, brk, len(brk), np.empty(WORK_TOPOLOGY))
    pieces = ref.split(before, cut)
    assert parts == len(pieces) == len(cut) + 1  # a tree: every broken bond disconnects
    largest = max(p.n_spheres for p in pieces)
    vs = np.linalg.norm(body.velocity) + np.linalg.norm(body.omega) * 1e-3
    for p in pieces:
        slot = int(t.agg[p.ids[0]])
        assert sorted(_members(t, slot)) == sorted(int(x) for x in p.ids)
        # the part holding the id's sphere keeps the id; every other part takes its smallest tag
        assert slot == (a if a in p.ids else int(np.min(p.ids)))
        np.testing.assert_allclose(t.V[slot], p.body.velocity, rtol=0, atol=1e-12 * vs)
        np.testing.assert_allclose(t.W[slot], p.body.omega, rtol=0,
                                   atol=1e-11 * np.linalg.norm(body.omega))
        np.testing.assert_allclose(t.X[slot], p.body.com, rtol=0, atol=1e-15)
    _assert_clean(t)
    P1, L1, ke1, _, _ = totals(t)
    np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-13 * pscale)
    np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-13 * (pscale + np.abs(L0).sum()))
    assert abs(ke1 - ke0) <= 1e-12 * ke0
    leaving = n - largest
    assert t.count[SMALLER_PARTS] == leaving
    # every search (one per end of a broken bond) runs about as long as the largest part that
    # leaves, one sphere a round, labelling its bonded neighbours; the part that stays is
    # walked only where it gives up the id (twice: its smallest tag, then the relabelling)
    stays = next(p for p in pieces if p.n_spheres == largest)
    relabelled = 2 * largest if a not in stays.ids else 0
    biggest_leaving = max(p.n_spheres for p in pieces if p is not stays)
    seeds = 2 * len(cut)
    assert t.count[MEMBERS_TOUCHED] <= seeds * 3 * (biggest_leaving + 1) + relabelled
    COST.append((t.count[MEMBERS_TOUCHED] - relabelled, n))


COST = []


def test_splits_cost_far_less_than_the_bodies():
    """Over the trials above: the spheres the splits touched (the id's relabelling aside), in
    all, against the spheres of the bodies split."""
    assert len(COST) == 12
    touched, whole = map(sum, zip(*COST))
    assert touched < 0.4 * whole, (touched, whole)


def test_a_split_of_a_body_that_stays_connected_stops_within_a_few_bonds():
    """A ladder of 400 spheres, two chains joined at every rung (a user's data file can hold
    cycles; the engine's own bonds form trees), loses one rung: still one body, found after a
    few labelled spheres, not 400."""
    n = 200
    r = 1e-4
    pos = np.zeros((2 * n, 3))
    pos[:n, 0] = pos[n:, 0] = np.arange(n) * 2 * r
    pos[n:, 1] = 2 * r
    pos += 0.1
    mass = np.full(2 * n, 4.0 / 3.0 * np.pi * r ** 3 * RHO)
    agg = ref.Aggregate(np.arange(2 * n), pos, np.full(2 * n, r), mass,
                        [(k, k + 1) for k in range(n - 1)] + [(n + k, n + k + 1) for k in range(n - 1)]
                        + [(k, n + k) for k in range(n)])
    t = tables_of([agg], max_bonds=4)
    _audited(t)
    brk = _break(t, [(100, n + 100)])
    assert split(t, 0, brk, 1, np.empty(WORK_TOPOLOGY)) == 1
    assert t.size[0] == 2 * n
    assert t.count[MEMBERS_TOUCHED] <= 20
    assert (t.scratch == -1).all()


def test_exact_masses_are_correctly_rounded_and_independent_of_the_order_of_sums():
    rng = np.random.default_rng(4)
    rad = np.exp(rng.uniform(np.log(30e-6), np.log(300e-6), 400))  # 1000x in mass
    t = state.free_spheres(np.zeros((400, 3)), rad, np.zeros((400, 3)), np.zeros((400, 3)),
                           RHO, [1.0] * 3, 12)
    unit = Fraction(t.mass_unit[0])
    exact = sum(Fraction(float(m)) for m in t.mass)
    totals_ = []
    for trial in range(5):
        u = np.uint64  # the kernels' words are uint64; Python ints would be typed int64
        lo, hi = u(0), u(0)
        order = rng.permutation(400)
        part_lo, part_hi = u(0), u(0)
        for k, s in enumerate(order):
            klo, khi = map(u, sphere_mq(t, s))
            assert Fraction(int(klo) + (int(khi) << 64)) * unit == Fraction(float(t.mass[s]))
            if k % 3 == 0:
                part_lo, part_hi = map(u, mq_add(part_lo, part_hi, klo, khi))
            lo, hi = map(u, mq_add(lo, hi, klo, khi))
        # a sum, a difference and a sum again: the same integer
        rest_lo, rest_hi = map(u, mq_sub(lo, hi, part_lo, part_hi))
        lo2, hi2 = map(u, mq_add(rest_lo, rest_hi, part_lo, part_hi))
        assert (lo2, hi2) == (lo, hi)
        totals_.append((int(lo), int(hi), mq_value(t, lo, hi)))
    assert len(set(totals_)) == 1
    assert Fraction(totals_[0][0] + (totals_[0][1] << 64)) * unit == exact
    assert totals_[0][2] == float(exact)  # Fraction -> float rounds to nearest
    # above 2^64 units: the high word and the sticky bit
    for _ in range(200):
        big = int(rng.integers(1, 2 ** 62)) << int(rng.integers(1, 60)) | int(rng.integers(0, 2 ** 62))
        lo, hi = u(big & (2 ** 64 - 1)), u(big >> 64)
        assert mq_value(t, lo, hi) == float(Fraction(big) * unit)


def test_the_audit_sees_a_slip_in_a_record():
    """The audit is not vacuous: a record changed behind the bookkeeping's back fails it."""
    rng = np.random.default_rng(5)
    for slip in ("mass", "offset", "spin", "member"):
        t = _audited(tables_of([_tree(rng, 20)]))
        advance(t, 1e-7)
        assert audit_slot(t, 0) == 0
        _assert_clean(t)
        if slip == "mass":
            t.M[0] *= 1 + 1e-15
        elif slip == "offset":
            t.off[7, 1] += 1e-9
        elif slip == "spin":
            t.L[0] *= 1 + 1e-9
        else:
            t.agg[5] = 5
        bad = audit_slot(t, 0) > 0 or t.audit[AUDIT_POS] > 1e-6 or t.audit[AUDIT_L] > 1e-12
        assert bad, slip
