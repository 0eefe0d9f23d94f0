"""Numerical stress runs (issue 6, docs/reliability.md): extreme scenes through the whole
engine in LAMMPS, each asserting conservation (momentum and angular-momentum drift <= 1e-10
relative), an energy that never rises at any impact (-var check_energy 1 checks every
impact's bodies before and after, engine/checks.py), and no NaN. The slow ones (a) and (i)
run with ./scripts/test.sh --run-slow."""
import copy
import math

import numpy as np
import pytest

from conftest import run_lmp
from lammps_agglom.engine import params as kparams
from lammps_agglom.engine import state as kstate
from lammps_agglom.engine.checks import members_energy, resolve_checked
from lammps_agglom.engine.contacts import NearPairs, candidate_pairs, minimum_image, touching
from lammps_agglom.engine.flight import advance, totals
from lammps_agglom.engine.step import resolve_contacts
from lammps_agglom.options import RunOptions
from lammps_agglom.impact import material_of
from lammps_agglom.scene import generate, scene_of

DRIFT = 1e-10        # momentum and angular momentum, relative (the bar)
ROUNDOFF = 1e-12     # an impact's relative energy change that would count as a rise

# (a)-(i) of the issue: -vars, and what the scene must have done for the run to test anything
CASES = {
    "b_Qo_50": dict(Ns=500, Qo=50, Tmax=10),
    "c_dense_Qv_0.35": dict(Ns=1000, Qv=0.35, Tmax=5),
    "d_polydisperse_1_to_4": dict(Ns=1000, radius_ratio=4, Tmax=5, dump_every=100000),
    "e_spanning_aggregate": dict(Ns=200, Qo=4, Qh="inf", Tmax=5, dump_every=100000),
    "f_mu_0": dict(Ns=500, mu=0, Qo=10, Qh=2, Tmax=5),
    "f_mu_1": dict(Ns=500, mu=1, Qo=10, Qh=2, Tmax=5),
    "g_sigma_u_infinite": dict(Ns=500, Qo=10, Qh=1e12, Tmax=5),
    "g_sigma_u_zero": dict(Ns=500, Qo=10, Qh=1e-12, Tmax=5),
    "h_two_spheres": dict(Ns=2, Qv=0.01, Qo=1, Tmax=50),
    "a_long_1e5_impacts": dict(Ns=4000, Qo=50, Tmax=40),
}
SLOW = {
    "a_long_1e6_impacts": dict(Ns=30000, Qo=50, Tmax=90, thermo_every=1000),
    "h_two_spheres_long": dict(Ns=2, Qv=0.01, Qo=1, Tmax=1000, thermo_every=100000),
    "i_1e5_spheres_np2": dict(Ns=100000, steps=200, thermo_every=20),
}
PARAMS = [pytest.param(k, v, id=k) for k, v in CASES.items()] + [
    pytest.param(k, v, id=k, marks=[pytest.mark.slow] + ([pytest.mark.mpi] if "np2" in k else []))
    for k, v in SLOW.items()]


def frames(path):
    """[(step, {column: values})] of a dump file, sorted by id."""
    lines = open(path).read().splitlines()
    out = []
    for k, line in enumerate(lines):
        if line == "ITEM: TIMESTEP":
            n = int(lines[k + 3])
            cols = lines[k + 8].split()[2:]
            rows = np.array([[float(v) for v in l.split()] for l in lines[k + 9:k + 9 + n]])
            out.append((int(lines[k + 1]), {c: rows[:, i] for i, c in enumerate(cols)}))
    return out


def check_scene(name, s, d):
    """What each scene must have produced, so that its run stresses what it says."""
    if name == "a_long_1e5_impacts":
        assert s["impacts"] >= 100000
    if name == "a_long_1e6_impacts":
        assert s["impacts"] >= 1000000
    if name.startswith("b_"):
        assert s["adhesions"] > 0 and s["bonds_broken"] > 0
    if name.startswith(("c_", "f_", "d_")):
        assert s["impacts"] > s["scene"]["N_s"]
    if name.startswith("d_"):
        rad = frames(d / "dump.agglom")[0][1]["radius"]
        assert rad.max() / rad.min() > 3.5
    if name.startswith("e_"):
        assert s["largest_aggregates"][0] == s["scene"]["N_s"]
        last = frames(d / "dump.agglom")[-1][1]
        L = s["scene"]["L"]
        u = np.stack([last[c] + last["i" + c] * L for c in "xyz"], axis=1)
        dd = u[:, None, :] - u[None, :, :]
        image = dd - L * np.round(dd / L)
        touch = np.linalg.norm(image, axis=2) < 2 * last["radius"][0] * (1 - 1e-4)
        through = np.any(np.abs(dd - image) > 0.5 * L, axis=2)
        assert np.any(touch & through), "the aggregate does not touch its own image"
    if name == "g_sigma_u_infinite":
        assert s["adhesions"] > 0 and s["bonds_broken"] == 0
    if name == "g_sigma_u_zero":
        assert s["bonds_broken"] >= 0.5 * s["adhesions"] > 0
    if name.startswith("h_"):
        assert s["impacts"] >= 2
    if name.startswith("i_"):
        assert s["steps"] == 200 and s["ranks"] == 2


@pytest.mark.lammps
@pytest.mark.parametrize("name,variables", PARAMS)
def test_stress_run(name, variables, tmp_path):
    np_ = 2 if name.endswith("np2") else 1
    _, s = run_lmp(tmp_path, "agglom.in", dict(variables, check_energy=1), np=np_, timeout=3000)
    assert s["momentum_drift"] <= DRIFT and s["angular_momentum_drift"] <= DRIFT
    assert s["energy_checked_impacts"] == s["impacts"] > 0
    assert s["energy_rises"] == 0 and s["max_energy_change"] <= ROUNDOFF
    assert s["nonfinite"] == 0
    assert all(math.isfinite(v) for v in s.values() if isinstance(v, float))
    check_scene(name, s, tmp_path)


# ---------------------------------------------------------------- the checker itself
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
