"""The energy checker behind -var check_energy (lammps_agglom.engine.checks) and the near-pair
list (contacts.NearPairs) on a busy scene, without LAMMPS: the checked resolution is the
engine's bit for bit and sees every impact."""
import copy
import math

import numpy as np

from lammps_agglom.engine import params as kparams
from lammps_agglom.engine import state as kstate
from lammps_agglom.engine.checks import members_energy, resolve_checked
from lammps_agglom.engine.contacts import NearPairs, candidate_pairs, minimum_image, touching
from lammps_agglom.engine.flight import advance, totals
from lammps_agglom.engine.step import resolve_contacts
from lammps_agglom.options import RunOptions
from lammps_agglom.impact import material_of
from lammps_agglom.scene import generate, scene_of

from helpers import ROUNDOFF


def _busy_tables():
    """A dense, sticky, breakable scene advanced until many pairs touch."""
    opts = RunOptions(Ns=300, Qv=0.3, Qo=10.0, Qh=2.0)
    scene = scene_of(opts)
    pos, rad, vel = generate(scene)
    t = kstate.free_spheres(pos, rad, vel, np.zeros_like(pos), scene.rho, [scene.L] * 3, 12)
    p = kparams.pack_params(material_of(opts, scene))
    n = len(rad)
    allpairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64)
    return t, p, candidate_pairs(allpairs + 1, n), scene.derived["dt"]


def test_checked_resolution_equals_the_engine_and_sees_every_impact():
    t, p, cand, dt = _busy_tables()
    n = len(t.rad)
    u = kstate.Tables(*[copy.deepcopy(a) for a in t])
    buf = np.zeros((len(cand), 2), dtype=np.int64)
    en = np.array([0.0, 0.0, -np.inf])
    nimp = 0
    for _ in range(40):
        advance(t, dt)
        advance(u, dt)
        m = touching(t, cand, buf)
        assert touching(u, cand, buf.copy()) == m
        if m:
            code, k, _ = resolve_contacts(t, buf, m, p, np.zeros(n, dtype=np.int64),
                                          np.zeros(n, dtype=np.bool_), np.zeros((1, 6)), 0)
            code2, k2 = resolve_checked(u, buf, m, p, np.zeros(n, dtype=np.int64),
                                        np.zeros(n, dtype=np.bool_), np.zeros((1, 6)),
                                        np.empty(n, dtype=np.int64), np.zeros(n, dtype=np.bool_),
                                        en, ROUNDOFF)
            assert (code, k) == (code2, k2)
            nimp += k
    assert nimp > 50 and en[0] == nimp and t.count[kstate.ADHESIONS] > 0
    for k in ("agg", "nxt", "bonds", "pos", "X", "V", "W", "L", "Q", "M"):
        assert np.array_equal(getattr(t, k), getattr(u, k)), k
    assert en[1] == 0 and en[2] <= ROUNDOFF


def test_members_energy_is_the_kinetic_energy():
    t, p, cand, dt = _busy_tables()
    n = len(t.rad)
    members = np.arange(n, dtype=np.int64)
    ke = members_energy(t, members, n, np.zeros(n, dtype=np.bool_))
    assert math.isclose(ke, totals(t)[2], rel_tol=1e-13)


def test_near_pairs_see_every_contact_while_the_bound_holds():
    """contacts.NearPairs as the glue drives it: advance's bound on the distance a sphere
    moved is never below the true largest move, and touching on the pairs NearPairs gives
    finds exactly the pairs, in the same order, that touching on all candidates finds; through
    impacts, merges and splits, with the list made again whenever the summed bound demands."""
    t, p, cand, dt = _busy_tables()
    n = len(t.rad)
    near = NearPairs(0.2 * t.rad.max())
    near.new_candidates(len(cand))
    buf = np.zeros_like(cand)
    ref = np.zeros_like(cand)
    builds, reused, sizes, d, sh = 0, 0, [], np.empty(3), np.empty(3, dtype=np.int64)
    for step in range(300):
        before = t.pos.copy()
        moved = advance(t, dt)
        true_move = 0.0
        for s in range(n):
            d[:] = t.pos[s] - before[s]
            minimum_image(d, t.box, sh)
            true_move = max(true_move, float(np.linalg.norm(d)))
        assert moved >= true_move * (1 - 1e-12)
        near.moved(moved)
        had = near.n
        pairs = near.pairs(t, cand)
        if near.n >= 0:
            builds += near.drift == 0.0
            reused += near.drift > 0.0 and had >= 0
            sizes.append(near.n)
        m = touching(t, pairs, buf)
        m_ref = touching(t, cand, ref)
        assert m == m_ref and np.array_equal(buf[:m], ref[:m]), step
        if m:
            code, _, _ = resolve_contacts(t, buf, m, p, np.zeros(n, dtype=np.int64),
                                          np.zeros(n, dtype=np.bool_), np.zeros((1, 6)), 0)
            assert code == 0
    assert t.count[kstate.ADHESIONS] > 0 and t.count[kstate.BONDS_BROKEN] > 0
    # the list was made many times, used in between, and much smaller than the candidates
    assert reused > builds > 1 and max(sizes) < len(cand) // 4
