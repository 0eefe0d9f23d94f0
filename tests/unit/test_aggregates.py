"""Tests of lammps_agglom.aggregates: bodies of spheres, merge/split, restructuring (docs/model.md
section 5) and the reference pipeline ``collide`` (pure numpy + scipy, no LAMMPS)."""
import math

import numpy as np
import pytest

from lammps_agglom.aggregates import (
    Aggregate, body_from_spheres, canonical_bond, collide, merge, random_cluster,
    random_contact_pair, restructure, split)
from lammps_agglom.impact import (
    Material, RigidBody, restitution, v_break, v_break_paper, v_min, v_stick)

from helpers import A, bisect_threshold, chain_aggregate as chain


def connected(agg):
    """Breadth-first search over the bonds, independent of scipy's connected_components."""
    nbr = {int(i): [] for i in agg.ids}
    for i, j in agg.bonds:
        nbr[i].append(j)
        nbr[j].append(i)
    seen, todo = {int(agg.ids[0])}, [int(agg.ids[0])]
    while todo:
        for j in nbr[todo.pop()]:
            if j not in seen:
                seen.add(j)
                todo.append(j)
    return len(seen) == agg.n_spheres


def rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


# --------------------------------------------------------------------------------------------
# Rigid bodies of spheres
# --------------------------------------------------------------------------------------------

def test_single_sphere_body():
    rho = 6000.0
    b = body_from_spheres([[1e-3, 2e-3, 3e-3]], [A], rho, [1, 2, 3], [4, 5, 6])
    m = 4 / 3 * math.pi * A ** 3 * rho
    assert b.mass == pytest.approx(m, rel=1e-15)
    np.testing.assert_allclose(b.inertia, 0.4 * m * A * A * np.eye(3), rtol=1e-15, atol=0)
    np.testing.assert_array_equal(b.com, [1e-3, 2e-3, 3e-3])
    assert b.kinetic_energy() == pytest.approx(0.5 * m * 14 + 0.5 * 0.4 * m * A * A * 77, rel=1e-14)


def test_polydisperse_dimer_inertia_by_hand():
    rho, a, c = 2500.0, 50e-6, 80e-6
    ma, mc = 4 / 3 * math.pi * a ** 3 * rho, 4 / 3 * math.pi * c ** 3 * rho
    d = a + c
    b = body_from_spheres([[0, 0, 0], [d, 0, 0]], [a, c], rho)
    assert b.com[0] == pytest.approx(mc * d / (ma + mc), rel=1e-15)
    spin = 0.4 * (ma * a * a + mc * c * c)
    reduced = ma * mc / (ma + mc)
    np.testing.assert_allclose(np.diag(b.inertia), [spin, spin + reduced * d * d, spin + reduced * d * d],
                               rtol=1e-14)
    assert np.abs(b.inertia - np.diag(np.diag(b.inertia))).max() <= 1e-14 * spin


def test_inertia_rotates_with_the_cluster():
    rng = np.random.default_rng(3)
    agg = random_cluster(rng, 7, rho=6000.0)
    Q = rotation(rng)
    rotated = body_from_spheres(agg.centres @ Q.T, agg.radii, 6000.0)
    np.testing.assert_allclose(rotated.inertia, Q @ agg.body.inertia @ Q.T, rtol=0,
                               atol=1e-13 * np.abs(agg.body.inertia).max())
    np.testing.assert_allclose(rotated.com, Q @ agg.body.com, rtol=0, atol=1e-16)
    assert agg.is_connected() and len(agg.bonds) == 6


def test_aggregate_basics():
    agg = Aggregate.from_spheres([7, 3, 5], [[2 * A, 0, 0], [0, 0, 0], [4 * A, 0, 0]], [A, A, A], 6000.0,
                                 [(7, 3), (5, 7)], velocity=[1, 0, 0], omega=[0, 0, 1e4])
    assert agg.ids.tolist() == [3, 5, 7]  # canonical order
    assert agg.bonds == {(3, 7), (5, 7)}
    v = agg.sphere_velocities()
    np.testing.assert_allclose(v[agg.index_of(7)], [1, 0, 0], atol=1e-15)  # the middle sphere is the com
    np.testing.assert_allclose(v[agg.index_of(3)], [1, -2 * A * 1e4, 0], rtol=1e-14)
    with pytest.raises(ValueError):
        Aggregate.from_spheres([1, 2], [[0, 0, 0], [2 * A, 0, 0]], [A, A], 6000.0, [(1, 3)])
    with pytest.raises(ValueError):
        Aggregate.from_spheres([1, 1], [[0, 0, 0], [2 * A, 0, 0]], [A, A], 6000.0)
    with pytest.raises(ValueError):
        canonical_bond(4, 4)


# --------------------------------------------------------------------------------------------
# Merge and split
# --------------------------------------------------------------------------------------------

def totals(aggs, about):
    P = sum(a.body.momentum() for a in aggs)
    L = sum(a.body.angular_momentum(about) for a in aggs)
    KE = sum(a.body.kinetic_energy() for a in aggs)
    return P, L, KE


def spun(agg, rng, speed=3.0):
    return agg.with_body(agg.body.copy(velocity=rng.normal(size=3) * speed,
                                       omega=rng.normal(size=3) * speed / A))


def test_merge_is_eq_9_and_the_union_of_spheres():
    rng = np.random.default_rng(5)
    A1 = spun(random_cluster(rng, 4, first_id=0), rng)
    A2 = spun(random_cluster(rng, 3, first_id=10), rng).translated([1e-3, 0, 0])
    m = merge(A1, A2, (12, 1))
    assert m.ids.tolist() == [0, 1, 2, 3, 10, 11, 12]
    assert m.bonds == A1.bonds | A2.bonds | {(1, 12)}
    ref = body_from_spheres(m.centres, m.radii, 6000.0)
    assert m.body.mass == pytest.approx(ref.mass, rel=1e-15)
    np.testing.assert_allclose(m.body.com, ref.com, rtol=1e-14)
    np.testing.assert_allclose(m.body.inertia, ref.inertia, rtol=0, atol=1e-12 * np.abs(ref.inertia).max())
    P0, L0, KE0 = totals([A1, A2], [0, 0, 0])
    P1, L1, KE1 = totals([m], [0, 0, 0])
    np.testing.assert_allclose(P1, P0, rtol=1e-13)
    np.testing.assert_allclose(L1, L0, rtol=1e-12)
    assert KE1 <= KE0
    with pytest.raises(ValueError):
        merge(A1, A2, (1, 2))  # both ends in A1
    with pytest.raises(ValueError):
        merge(A1, A1.translated([1, 0, 0]), (0, 1))  # shared ids


def test_split_keeps_every_sphere_velocity_and_conserves():
    rng = np.random.default_rng(11)
    for _ in range(200):
        agg = spun(random_cluster(rng, int(rng.integers(2, 9)), first_id=100), rng).translated(
            rng.uniform(0, 2e-3, 3))
        bonds = sorted(agg.bonds)
        broken = [bonds[k] for k in np.flatnonzero(rng.random(len(bonds)) < 0.4)]
        pieces = split(agg, broken)
        assert sorted(np.concatenate([p.ids for p in pieces]).tolist()) == agg.ids.tolist()
        assert set().union(*(p.bonds for p in pieces)) == agg.bonds - set(broken)
        assert len(pieces) == 1 + len(broken)  # a tree: every broken bond makes a piece
        v_before = dict(zip(agg.ids.tolist(), agg.sphere_velocities()))
        for p in pieces:
            assert connected(p) and p.is_connected()
            ref = body_from_spheres(p.centres, p.radii, 6000.0)
            np.testing.assert_allclose(p.body.com, ref.com, rtol=1e-13)
            np.testing.assert_allclose(p.body.inertia, ref.inertia, rtol=0, atol=1e-12 * np.abs(ref.inertia).max())
            np.testing.assert_array_equal(p.body.omega, agg.body.omega)
            for i, v in zip(p.ids.tolist(), p.sphere_velocities()):
                np.testing.assert_allclose(v, v_before[i], rtol=0, atol=1e-13 * np.linalg.norm(v_before[i]))
        P0, L0, KE0 = totals([agg], [0, 0, 0])
        P1, L1, KE1 = totals(pieces, [0, 0, 0])
        assert np.linalg.norm(P1 - P0) <= 1e-13 * agg.body.mass * np.linalg.norm(agg.body.velocity)
        L_scale = np.linalg.norm(agg.body.inertia @ agg.body.omega) + agg.body.mass * np.linalg.norm(
            agg.body.com) * np.linalg.norm(agg.body.velocity)
        assert np.linalg.norm(L1 - L0) <= 1e-13 * L_scale
        assert abs(KE1 - KE0) <= 1e-13 * KE0


# --------------------------------------------------------------------------------------------
# Restructuring rules
# --------------------------------------------------------------------------------------------

def free(i, x, v, mat, radius=A):
    return Aggregate.from_spheres([i], [[x, 0, 0]], [radius], mat.rho, (), [v, 0, 0])


def test_stress_per_sphere_by_hand():
    """Polydisperse bent 3-chain hit off-axis by a sphere that sticks: compare every sphere's
    F_s/A_s with the formula written out here."""
    mat = Material(sigma_u=math.inf)
    radii = np.array([A, 0.6 * A, 0.9 * A])
    cen = np.array([[0, 0, 0], [A + 0.6 * A, 0, 0], [A + 1.2 * A, 1.5 * A, 0]])
    cen[2] = cen[1] + (0.6 * A + 0.9 * A) * (cen[2] - cen[1]) / np.linalg.norm(cen[2] - cen[1])
    target = Aggregate.from_spheres([1, 2, 3], cen, radii, mat.rho, [(1, 2), (2, 3)], [0, 0, 0], [0, 0, 2e4])
    d = np.array([-1.0, 0.3, 0.2]) / np.linalg.norm([-1.0, 0.3, 0.2])
    proj = Aggregate.from_spheres([0], [cen[0] + 1.7 * A * d], [0.7 * A], mat.rho, (), -8.0 * d)
    out = collide(proj, target, 0, 1, mat)
    assert out.adhered and out.bonds_broken == 0
    imp = out.impact
    v0 = dict(zip(target.ids.tolist(), target.sphere_velocities()))
    merged = out.aggregates[0]
    v1 = dict(zip(merged.ids.tolist(), merged.sphere_velocities()))
    m = 4 / 3 * math.pi * radii ** 3 * mat.rho
    area_1 = mat.A_f * math.pi * min(A, 0.6 * A) ** 2
    area_3 = mat.A_f * math.pi * min(0.9 * A, 0.6 * A) ** 2
    expect = {1: 2 * m[0] * np.linalg.norm(v1[1] - v0[1]) / imp.duration / area_1,
              2: 2 * m[1] * np.linalg.norm(v1[2] - v0[2]) / imp.duration / (area_1 + area_3),
              3: 2 * m[2] * np.linalg.norm(v1[3] - v0[3]) / imp.duration / area_3}
    assert set(out.stress) == {1, 2, 3}  # sphere 0 has no pre-existing bond
    for s in (1, 2, 3):
        assert out.stress[s] == pytest.approx(expect[s], rel=1e-13)
    # the same impact with sigma_u just below / above sphere 3's stress breaks exactly bond (2, 3)
    mid = sorted(out.stress.values())
    s3 = out.stress[3]
    lower = max([x for x in mid if x < s3], default=0.0)
    mat2 = Material(sigma_u=0.5 * (lower + s3))
    out2 = collide(proj, target, 0, 1, mat2)
    broken_spheres = {s for s, x in out2.stress.items() if x > mat2.sigma_u}
    assert 3 in broken_spheres
    expect_broken = {b for b in [(1, 2), (2, 3)] if set(b) & broken_spheres}
    assert set(out2.broken_bonds) == expect_broken and (0, 1) not in out2.broken_bonds


def test_new_bond_is_not_tested_unless_asked():
    """Two free spheres stick just above V_min. The new bond is not tested by default; the
    paper's literal reading tests it, and it breaks at once (stress 2H > sigma_u = H/2)."""
    mat = Material()
    V = 1.01 * v_min(mat)
    s1, s2 = free(0, 0.0, V, mat), free(1, 2 * A, -V, mat)
    default = collide(s1, s2, 0, 1, mat)
    assert default.adhered and default.bonds_broken == 0 and len(default.aggregates) == 1
    literal = collide(s1, s2, 0, 1, mat, bonds_tested="all")
    assert literal.adhered and literal.broken_bonds == [(0, 1)] and len(literal.aggregates) == 2
    assert literal.stress[0] == pytest.approx(2 * mat.H * 1.01 ** 2, rel=1e-12)
    with pytest.raises(ValueError):
        collide(s1, s2, 0, 1, mat, bonds_tested="some")


def test_no_cascade_and_stress_factor():
    """A 6-chain hit head-on above V_break: only the two end spheres (one bond each) debond; the
    interior spheres see half the stress and are not retested after the ends go."""
    mat = Material()
    N = 6
    V = 1.0001 * v_break(N, mat)
    out = collide(free(0, 0.0, V, mat), chain(N, 1, 2 * A, -V, mat), 0, 1, mat)
    assert out.adhered and out.broken_bonds == [(1, 2), (5, 6)]
    assert [a.ids.tolist() for a in out.aggregates] == [[0, 1], [2, 3, 4, 5], [6]]
    assert out.stress[2] == pytest.approx(out.stress[1] / 2, rel=1e-12)
    # doubling the stress factor lowers the threshold by sqrt(2)
    V2 = 1.0001 * v_break(N, mat) / math.sqrt(2)
    assert collide(free(0, 0.0, V2, mat), chain(N, 1, 2 * A, -V2, mat), 0, 1, mat).bonds_broken == 0
    assert collide(free(0, 0.0, V2, mat), chain(N, 1, 2 * A, -V2, mat), 0, 1, mat,
                   stress_factor=4.0).bonds_broken == 2
    unbreakable = Material(sigma_u=math.inf)
    assert collide(free(0, 0.0, 50.0, mat), chain(N, 1, 2 * A, -50.0, mat), 0, 1,
                   unbreakable).bonds_broken == 0


def test_self_contact_is_ignored_and_separating_pairs_untouched():
    mat = Material()
    agg = chain(3, 0, 0.0, 1.0, mat)
    out = collide(agg, agg, 0, 2, mat)
    assert out.impact is None and out.aggregates == [agg]
    out = collide(free(0, 0.0, -1.0, mat), free(1, 2 * A, 1.0, mat), 0, 1, mat)
    assert out.impact is None and not out.adhered and not out.rebound and len(out.aggregates) == 2


# --------------------------------------------------------------------------------------------
# V_break(N) through the restructuring code
# --------------------------------------------------------------------------------------------

def break_threshold(N, mat):
    def breaks(V):
        return collide(free(0, 0.0, V, mat), chain(N, 1, 2 * A, -V, mat), 0, 1, mat).bonds_broken > 0
    return bisect_threshold(breaks, 1e-2, 1e3)


def rebound_break_threshold(N, mat):
    """Below V_stick the sphere rebounds with e(V) and the stress is (1+e)^2 times the adhered
    one (Delta v and 1/delta t both scale with 1+e): breaks iff V (1 + e(V)) > V_break.
    Here k(V) = A_f (V/V_stick)^2 for this geometry."""
    vs, vb = v_stick(N, mat), v_break(N, mat)
    return bisect_threshold(lambda V: V * (1 + restitution(mat.A_f * (V / vs) ** 2, mat)) > vb, 1e-2, vs)


def test_v_break_chain_2_to_16():
    rows = []
    for Q_h in (0.5, 1.5):
        mat = Material(sigma_u=Q_h * 400e6)
        for N in range(2, 17):
            found = break_threshold(N, mat)
            model, paper, stick = v_break(N, mat), v_break_paper(N, mat), v_stick(N, mat)
            rows.append((Q_h, N, found, model, paper, stick))
            if model >= stick:  # N >= N' = 2/Q_h: the sphere sticks, then the ends debond
                assert found == pytest.approx(model, rel=1e-9), (Q_h, N)
            else:  # N < N': the chain already breaks in rebound, below V_stick
                assert found < stick
                assert found == pytest.approx(rebound_break_threshold(N, mat), rel=1e-9), (Q_h, N)
            assert abs(paper / model - 1) > 0.1  # the paper's printed value is not the model's
    print("\nQ_h  N  bisection   model V_break  paper V_break  V_stick  [m/s]")
    for r in rows:
        print(f"{r[0]:.1f} {r[1]:2d}  {r[2]:.9f}  {r[3]:.9f}  {r[4]:.9f}  {r[5]:.6f}")
    assert sum(1 for r in rows if r[3] >= r[5]) == 13 + 15


# --------------------------------------------------------------------------------------------
# Invariants of the whole pipeline on 10^4 random pairs
# --------------------------------------------------------------------------------------------

PIPELINE_CASES = [
    (Material(), {}),
    (Material(sigma_u=0.1 * 400e6), {}),
    (Material(sigma_u=4 * 400e6), {}),
    (Material(sigma_u=math.inf), {}),
    (Material(mu=0.0), {"bonds_tested": "all"}),
    (Material(restitution="fixed-point"), {"stress_factor": 0.5}),
    (Material(mu=1.0, sigma_u=0.02 * 400e6), {}),
]


def outcome_key(out):
    return {tuple(a.ids.tolist()): a for a in out.aggregates}


def test_random_collisions_conserve_and_split_consistently():
    rng = np.random.default_rng(777)
    n_pairs = 10_000
    origin = np.array([-1e-3, 1e-3, 2e-3])
    counts = dict(adhered=0, rebound=0, broke=0, pieces_max=0, mirror_skipped=0)
    worst = dict(P=0.0, L=0.0, KE=0.0, mirror=0.0, body=0.0)
    for s in range(n_pairs):
        mat, opts = PIPELINE_CASES[s % len(PIPELINE_CASES)]
        mode = ("head-on", "glancing", "random")[(s // len(PIPELINE_CASES)) % 3]
        A1, A2, i, j = random_contact_pair(rng, v_min(mat) * 10 ** rng.uniform(-1.0, 1.0), mode=mode)
        out = collide(A1, A2, i, j, mat, **opts)
        imp = out.impact
        assert imp is not None and 0.0 <= imp.e <= 1.0
        counts["adhered"] += out.adhered
        counts["rebound"] += out.rebound
        counts["broke"] += out.bonds_broken > 0
        counts["pieces_max"] = max(counts["pieces_max"], len(out.aggregates))
        assert out.adhered != out.rebound
        # every sphere exactly once; bonds = old (+ new) - broken; pieces connected
        ids = np.sort(np.concatenate([a.ids for a in out.aggregates]))
        assert ids.tolist() == sorted(A1.ids.tolist() + A2.ids.tolist())
        bonds_after = set().union(*(a.bonds for a in out.aggregates))
        expected = (A1.bonds | A2.bonds | ({out.new_bond} if out.adhered else set())) - set(out.broken_bonds)
        assert bonds_after == expected
        assert (out.new_bond in bonds_after) or opts.get("bonds_tested") == "all" or not out.adhered
        for a in out.aggregates:
            assert connected(a)
            ref = body_from_spheres(a.centres, a.radii, mat.rho)
            worst["body"] = max(worst["body"], abs(a.body.mass / ref.mass - 1),
                                np.linalg.norm(a.body.com - ref.com) / a.radii.max(),
                                np.abs(a.body.inertia - ref.inertia).max() / np.abs(ref.inertia).max())
        # conservation through impact, merge and split; energy never rises
        P0, L0, KE0 = totals([A1, A2], origin)
        P1, L1, KE1 = totals(out.aggregates, origin)
        # momentum scale: sum of |m_i v_i| over the spheres (spin makes them exceed |M V|)
        P_scale = sum(float(a.masses @ np.linalg.norm(a.sphere_velocities(), axis=1)) for a in (A1, A2))
        L_scale = sum(np.linalg.norm(a.body.inertia @ a.body.omega) + a.body.mass * np.linalg.norm(
            a.body.com - origin) * np.linalg.norm(a.body.velocity) for a in (A1, A2))
        worst["P"] = max(worst["P"], np.linalg.norm(P1 - P0) / P_scale)
        worst["L"] = max(worst["L"], np.linalg.norm(L1 - L0) / L_scale)
        worst["KE"] = max(worst["KE"], (KE1 - KE0) / KE0)

        # mirrored: swap the two aggregates
        mir = collide(A2, A1, j, i, mat, **opts)
        near = abs(imp.k / mat.A_f - 1) < 1e-9 or any(
            abs(x / mat.sigma_u - 1) < 1e-9 for x in list(out.stress.values()) + list(mir.stress.values()))
        if near:
            counts["mirror_skipped"] += 1
            continue
        assert mir.adhered == out.adhered and mir.broken_bonds == out.broken_bonds
        ko, km = outcome_key(out), outcome_key(mir)
        assert set(ko) == set(km)
        v_scale = max(np.abs(a.sphere_velocities()).max() for a in (A1, A2))
        for key, a in ko.items():
            b = km[key]
            assert a.bonds == b.bonds
            worst["mirror"] = max(worst["mirror"], np.abs(a.sphere_velocities() - b.sphere_velocities()).max()
                                  / v_scale)
    print(f"\ncollide over {n_pairs} random pairs: {counts}; worst relative errors {worst}")
    assert worst["P"] <= 1e-12 and worst["L"] <= 1e-12 and worst["KE"] <= 1e-12
    assert worst["mirror"] <= 1e-12 and worst["body"] <= 1e-12
    assert counts["adhered"] > 1000 and counts["rebound"] > 1000 and counts["broke"] > 1000
    assert counts["pieces_max"] >= 4 and counts["mirror_skipped"] <= 5
