"""The restructuring bound (docs/model.md section 10, topology.cannot_break) never skips a scan that
would have broken a bond, and skipping changes nothing: kernel level, impact by impact, over
whole aggregating scenes (whole LAMMPS runs: tests/lammps/test_bound_runs.py)."""
import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lammps_agglom.engine import params, state
from lammps_agglom.engine.contacts import minimum_image, touching
from lammps_agglom.engine.flight import advance
from lammps_agglom.engine.step import resolve_contacts
from lammps_agglom.engine.records import extent_bound
from lammps_agglom.engine.topology import cannot_break, edge_ratio
from lammps_agglom.impact import Material
from lammps_agglom.scene import Scene, generate


def _copy(t):
    return state.Tables(*(np.copy(a) for a in t))


def _resolve(t, pair, p):
    n = len(t.rad)
    log = np.zeros((1, 6))
    code, nimp, _ = resolve_contacts(t, pair, 1, p, np.zeros(n, dtype=np.bool_), log, 1)
    assert code == 0
    return nimp, log[0]


def _audit(t0, pair, p_on, p_off, p_rigid, tally):
    """One contact resolved three ways from the state t0: without restructuring (the state the
    bound is evaluated on), with the full scan (which bonds break) and with the bound (the
    engine's path, which must equal the full scan bit for bit). Returns the bound's tables."""
    i, j = int(pair[0, 0]), int(pair[0, 1])
    A, B = int(t0.agg[i]), int(t0.agg[j])
    d = t0.pos[j] - t0.pos[i]
    sh = np.zeros(3, dtype=np.int64)
    minimum_image(d, t0.box, sh)
    rigid, full, fast = _copy(t0), _copy(t0), _copy(t0)
    nimp, row = _resolve(rigid, pair, p_rigid)
    assert _resolve(full, pair, p_off)[0] == nimp and _resolve(fast, pair, p_on)[0] == nimp
    by_full, by_fast = state.by_slot(full), state.by_slot(fast)
    for name in by_full:
        a, b = by_full[name], by_fast[name]
        if name == "search":  # the splits' work array: any content between uses
            continue
        if name == "count":  # all but the restructuring counters
            a, b = a[:state.RESTRUCTURE_SCANS], b[:state.RESTRUCTURE_SCANS]
        assert np.array_equal(a, b), f"{name} differs with and without the bound"
    bonded = t0.nbond[i] > 0 or t0.nbond[j] > 0 or t0.size[A] > 1 or t0.size[B] > 1
    if nimp == 0 or not bonded:
        return fast
    merged = row[2] == 2
    test_all = p_on[params.BONDS_ALL] != 0.0
    Vb = np.array([t0.V[A], t0.V[B]])
    Wb = np.array([t0.W[A], t0.W[B]])
    # as step.py: after a merge the pre-impact centres in the image of the merged body (the
    # smaller body moved into the larger one's), each body's own after a rebound
    keep = int(rigid.agg[i])
    if merged and keep == B:
        Xb = np.array([t0.X[A] + sh * t0.box, t0.X[B]])
    else:
        Xb = np.array([t0.X[A], t0.X[B] - sh * t0.box if merged else t0.X[B]])
    # bonds lost in the full scan: a pre-existing bond joins two members of one body and is
    # lost only if one of them broke; the bond this impact made (tested with bonds_tested=all)
    # is lost only if i (body 0) or j (body 1) broke
    new_kept = merged and j in full.bonds[i, :full.nbond[i]]
    new_lost = merged and not new_kept
    skip = [False, False]
    for o, a0 in enumerate((A, B)):
        members = np.flatnonzero(t0.agg == a0)
        ratio = t0.bond_ratio[a0]
        if merged and test_all:
            ratio = min(ratio, edge_ratio(rigid, i, j))
        if ratio == np.inf:
            skip[o] = True  # no bond to test: not scanned
            continue
        a = keep if merged else a0
        skip[o] = bool(cannot_break(rigid, a, Vb, Wb, Xb, o, extent_bound(t0, a0), ratio,
                                    row[4], p_on))
        post = full.nbond[members].sum() - (new_kept and np.isin((i, j), members).sum())
        broke = bool(post < t0.nbond[members].sum())
        tally[(skip[o], broke)] += 1
    tally[(True, True)] += new_lost and skip[0] and skip[1]
    return fast


def _run_audited(scene, steps, stress_factor=2.0, bonds_tested="pre-existing"):
    pos, rad, vel = generate(scene)
    d = scene.derived
    t = state.free_spheres(pos, rad, vel, np.zeros_like(vel), scene.rho, [scene.L] * 3, 12)
    mat = Material(H=scene.H, A_o=scene.A_o, A_f=scene.A_f, zeta=scene.zeta, mu=scene.mu,
                   sigma_u=scene.Q_h * scene.H, rho=scene.rho)
    kw = dict(stress_factor=stress_factor, bonds_tested=bonds_tested)
    p_on = params.pack_params(mat, no_bound=False, **kw)
    p_off = params.pack_params(mat, no_bound=True, **kw)
    p_rigid = params.pack_params(dataclasses.replace(mat, sigma_u=np.inf), **kw)
    tally = {(s, b): 0 for s in (False, True) for b in (False, True)}
    cut = 2 * rad.max()
    out = np.zeros((20 * len(rad), 2), dtype=np.int64)
    for _ in range(steps):
        advance(t, d["dt"])
        tree = cKDTree(np.mod(t.pos, scene.L), boxsize=scene.L)
        cand = np.array(sorted(tree.query_pairs(cut)), dtype=np.int64).reshape(-1, 2)
        m = touching(t, cand, out) if len(cand) else 0
        for q in range(m):
            t = _audit(t, out[q:q + 1].copy(), p_on, p_off, p_rigid, tally)
    return t, tally


@pytest.mark.parametrize("case", [
    dict(scene=dict(Q_h=6.0)),
    dict(scene=dict(Q_h=0.5), stress_factor=0.22),
    dict(scene=dict(Q_h=6.0, radius_ratio=2.0), bonds_tested="all"),
], ids=["Qh6", "stress_factor_0.22", "polydisperse_bonds_all"])
def test_the_bound_never_skips_a_scan_that_breaks_a_bond(case):
    """Every impact of an aggregating scene (500 spheres, 600 steps) resolved with the bound,
    with the full scan and without restructuring: the bound's state equals the full scan's
    bit for bit after every impact, and no body the bound ruled out lost a bond in the full
    scan. Both outcomes of each test occur many times, so the check is not vacuous."""
    N = 500
    scene = Scene(N_s=N, L=2e-3 * (N / 1000) ** (1 / 3), seed=3, **case["scene"])
    t, tally = _run_audited(scene, 600, **{k: v for k, v in case.items() if k != "scene"})
    print(f"\n(skipped, broke): {tally}; largest aggregate {t.size.max()}")
    assert tally[(True, True)] == 0, "the bound skipped a body whose scan broke a bond"
    assert tally[(True, False)] > 300 and tally[(False, True)] > 50 and tally[(False, False)] > 50
    assert t.size.max() >= 20


def test_bond_ratio_bounds_the_minimum_over_each_aggregate_and_the_lists_are_whole():
    """Tables.bond_ratio kept through merges and splits is a lower bound of the value
    recomputed from the bonds (state.bond_ratios, what a data file's rebuild uses): exact after
    a merge and for a part that leaves a split, a bound for the part that stays; and every
    member list runs from head to tail, linked both ways."""
    scene = Scene(N_s=300, L=2e-3 * 0.3 ** (1 / 3), seed=5, Q_h=6.0, radius_ratio=2.0)
    t, _ = _run_audited(scene, 250)
    live = np.flatnonzero(t.size > 0)
    exact = state.bond_ratios(t)[live]
    assert np.all(t.bond_ratio[live] <= exact)
    assert np.isinf(t.bond_ratio[live[t.size[live] == 1]]).all()
    assert (t.size[live] > 1).sum() > 10
    assert np.count_nonzero(t.bond_ratio[live] == exact) > 10
    for a in live:
        s, prev, n = t.head[a], -1, 0
        while s >= 0:
            assert t.agg[s] == a and t.prv[s] == prev
            prev, s, n = s, t.nxt[s], n + 1
        assert t.tail[a] == prev and n == t.size[a]

