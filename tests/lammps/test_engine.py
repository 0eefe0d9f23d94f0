"""The engine inside LAMMPS: lmp -in inputs/agglom.in and inputs/chain_impact.in."""
import csv
import math

import numpy as np
import pytest

from lammps_agglom import impact
from lammps_agglom.analysis import dump_frames
from lammps_agglom.impact import Material, RigidBody

from helpers import run_lmp

pytestmark = pytest.mark.lammps
MAT = Material()


def read_history(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def chain(lmp_run, N, V, Qh=0.5, **extra):
    _, s = lmp_run("chain_impact.in", dict(N=N, V=V, Qh=Qh, **extra))
    return s


@pytest.mark.parametrize("N,Qh", [(2, 2.0), pytest.param(4, 1.0, marks=pytest.mark.slow),
                                  pytest.param(8, 0.5, marks=pytest.mark.slow), (16, 0.5)])
def test_chain_reproduces_v_stick_and_v_break_within_1_percent(lmp_run, N, Qh):
    """docs/model.md section 7 through the whole engine (V_break > V_stick needs Qh > 2/N)."""
    mat = Material(sigma_u=Qh * MAT.H)
    vs, vb = impact.v_stick(N, mat), impact.v_break(N, mat)
    assert vb > 1.02 * vs
    below = chain(lmp_run, N, 0.99 * vs, Qh)
    above = chain(lmp_run, N, 1.01 * vs, Qh)
    assert (below["impacts"], below["adhesions"], below["rebounds"]) == (1, 0, 1)
    assert (above["impacts"], above["adhesions"], above["bonds_broken"]) == (1, 1, 0)
    assert above["aggregates"] == 1
    holds = chain(lmp_run, N, 0.99 * vb, Qh)
    breaks = chain(lmp_run, N, 1.01 * vb, Qh)
    assert (holds["adhesions"], holds["bonds_broken"]) == (1, 0)
    # a merge then a split in one run: both end spheres of the chain debond (for N = 2 they
    # share their one bond)
    nb = 1 if N == 2 else 2
    assert (breaks["adhesions"], breaks["bonds_broken"], breaks["aggregates"]) == (1, nb, nb + 1)
    for s in (below, above, holds, breaks):
        assert s["momentum_drift"] <= 1e-14 and s["angular_momentum_drift"] <= 1e-14


@pytest.mark.parametrize("V", [2.0, 5.0])
def test_two_sphere_impact_in_lammps_equals_pure_core(lmp_run, V):
    """N = 1: two free spheres head-on, with the dump read back against resolve_impact."""
    s = chain(lmp_run, 1, V, dump_every=20, steps=20)
    frame = dump_frames(lmp_run.dir / "dump.chain")[-1][1]
    r = s["scene"]["r"]
    m = 4 / 3 * math.pi * r ** 3 * MAT.rho
    I = 0.4 * m * r * r * np.eye(3)
    b1 = RigidBody(m, I, np.zeros(3), np.array([V, 0, 0]), np.zeros(3))
    b2 = RigidBody(m, I, np.array([2 * r, 0, 0]), np.array([-V, 0, 0]), np.zeros(3))
    ref = impact.resolve_impact(b1, b2, b1.com, r, b2.com, r, MAT)
    assert s["adhesions"] == int(ref.adhered)
    order = np.argsort(frame["id"])
    vx = frame["vx"][order]
    np.testing.assert_allclose(vx, [ref.body1.velocity[0], ref.body2.velocity[0]],
                               rtol=1e-5, atol=1e-6 * V)  # dump text keeps 6 digits
    assert frame["i_agg"][order].tolist() == ([1, 1] if ref.adhered else [1, 2])


@pytest.mark.parametrize("V", [1.0, 6.0])
def test_two_aggregate_impact_in_lammps_equals_pure_core(lmp_run, V):
    """A 3-chain strikes a 4-chain end to end, offset sideways by half a radius (an
    aggregate-aggregate impact with rotation): the dump frame of the impact step against
    aggregates.collide on the same pre-impact state (rebound at V = 1 m/s, adhesion at 6)."""
    from lammps_agglom.aggregates import Aggregate, collide
    from lammps_agglom.chain import CHAIN_RADIUS
    M, N, b, Qh = 3, 4, 0.5, 0.5
    r = CHAIN_RADIUS
    dt = 0.05 * r / V
    # first step whose free flight brings the striker's front sphere into contact
    k = 1
    while (2.2 * r - 2 * V * k * dt) ** 2 + (b * r) ** 2 >= 4 * r * r:
        k += 1
    s = chain(lmp_run, N, V, Qh=Qh, M=M, b=b, dump_every=1, steps=k)
    assert s["impacts"] == 1
    L = 4.0 * (N + M + 2) * 2 * r
    c = 0.5 * L
    pos = np.full((M + N, 3), c)
    pos[M:, 0] = c + 2 * r * np.arange(N)
    pos[:M, 0] = c - 2 * r - 0.2 * r - 2 * r * np.arange(M - 1, -1, -1)
    pos[:M, 1] = c + b * r
    vel = np.zeros((M + N, 3))
    vel[:M, 0], vel[M:, 0] = V, -V
    pos = pos + vel * (k * dt)
    mat = Material(sigma_u=Qh * MAT.H)
    A = Aggregate.from_spheres(np.arange(M), pos[:M], np.full(M, r), mat.rho,
                               [(q, q + 1) for q in range(M - 1)], velocity=[V, 0, 0])
    B = Aggregate.from_spheres(np.arange(M, M + N), pos[M:], np.full(N, r), mat.rho,
                               [(q, q + 1) for q in range(M, M + N - 1)], velocity=[-V, 0, 0])
    col = collide(A, B, M - 1, M, mat)
    assert s["adhesions"] == int(col.adhered) and col.adhered == (V > 3)
    v_ref = np.zeros((M + N, 3))
    for agg in col.aggregates:
        v_ref[agg.ids] = agg.sphere_velocities()
    f = dict(dump_frames(lmp_run.dir / "dump.chain"))[k]
    order = np.argsort(f["id"])
    v = np.stack([f[c][order] for c in ("vx", "vy", "vz")], axis=1)
    assert np.abs(v_ref).max() > 0.05 * V and np.abs(v_ref[:, 1]).max() > 1e-3 * V  # it spins
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=2e-5 * V)  # the dump keeps 6 digits
    # the same aggregates; each one's id is the tag of one of its spheres (docs/model.md 1)
    i_agg = f["i_agg"][order].astype(int)
    for agg in col.aggregates:
        ids = set(i_agg[agg.ids].tolist())
        assert len(ids) == 1 and ids.pop() - 1 in agg.ids
    assert len(set(i_agg.tolist())) == len(col.aggregates)


def test_small_paper_scene_conserves_and_never_gains_energy(lmp_run):
    proc, s = lmp_run("agglom.in", dict(Ns=300, Tmax=10, Qh=4))
    assert s["impacts"] > 500 and s["adhesions"] > 0 and s["bonds_broken"] > 0
    assert s["momentum_drift"] <= 1e-12
    assert s["angular_momentum_drift"] <= 1e-12
    h = read_history(lmp_run.dir / "history.csv")
    ke = np.array([float(r["ke_ratio"]) for r in h])
    assert ke[0] == 1.0 and np.all(np.diff(ke) <= 1e-12)
    assert s["Q_b"] > 0.01  # strong bonds: aggregates beyond dimers


def test_below_v_min_no_bond_can_form(lmp_run):
    """Q_o = 0.6: 2 V_o < 2 V_min, so no impact can reach e = 0."""
    _, s = lmp_run("agglom.in", dict(Ns=300, Qo=0.6, Tmax=20))
    h = read_history(lmp_run.dir / "history.csv")
    assert s["impacts"] > 100 and s["adhesions"] == 0
    assert all(float(r["Q_a"]) == 0.0 for r in h)


@pytest.mark.mpi
def test_results_do_not_depend_on_rank_count(tmp_path):
    """np 1, 2, 4 and 8 (oversubscribed): identical event counts and history, bit for bit,
    on a scene where aggregates form across rank and periodic boundaries, and the largest
    spans every rank of np 8 (LAMMPS's 2 x 2 x 2 grid: a member in each octant of the box):
    its merges and the contacts that made it crossed every rank."""
    runs = []
    for np_ in (1, 2, 4, 8):
        d = tmp_path / f"np{np_}"
        d.mkdir()
        _, s = run_lmp(d, "agglom.in", dict(Ns=400, Qh=6, Tmax=8, dump_every=200), np=np_)
        runs.append((s, (d / "history.csv").read_text(), dump_frames(d / "dump.agglom")[-1][1]))
    s1, h1, f1 = runs[0]
    assert s1["adhesions"] > 50
    # some aggregate straddles the periodic box: its spheres carry different image flags
    straddle = False
    for a in np.unique(f1["i_agg"]):
        sel = f1["i_agg"] == a
        if sel.sum() > 1 and any(len(np.unique(f1[c][sel])) > 1 for c in ("ix", "iy", "iz")):
            straddle = True
    assert straddle
    sizes = np.bincount(f1["i_agg"].astype(np.int64))
    giant = f1["i_agg"] == np.argmax(sizes)
    L = float(s1["scene"]["L"])
    octant = sum((np.mod(f1[c][giant], L) >= 0.5 * L).astype(int) << k
                 for k, c in enumerate(("x", "y", "z")))
    assert len(np.unique(octant)) == 8, (sizes.max(), np.unique(octant))
    assert s1["islands"]["divided_steps"] == 0  # serially nothing is divided
    isl = runs[1][0]["islands"]
    assert isl["divided_steps"] > 100 and isl["largest_island_contacts"] > 1
    assert isl["islands"] > isl["divided_steps"] and isl["share_bytes_max"] > 0
    for s, h, f in runs[1:]:
        assert h == h1
        # the islands are a function of the contacts: the same at np 2, 4 and 8
        for k in ("divided_steps", "islands", "largest_island_contacts"):
            assert s["islands"][k] == isl[k], k
        for k in ("impacts", "adhesions", "rebounds", "bonds_broken", "aggregates", "Q_a", "Q_b",
                  "ke_ratio", "skipped"):
            assert s[k] == s1[k], k
        assert s["ranks"] > 1
        for c in f1:  # the last frame, every column: each rank's tables stayed the others'
            np.testing.assert_array_equal(f[c], f1[c], err_msg=c)


@pytest.mark.mpi
def test_results_do_not_depend_on_the_neighbor_skin(tmp_path):
    """The candidates are LAMMPS's neighbor list, read again after each of its rebuilds: a
    skin of 0.1 radii (rebuilt every step or two), the default 0.6 and 3 radii give the same
    history bit for bit, also at np 2 where pairs cross ranks, and the engine re-read the list
    exactly as often as LAMMPS rebuilt it."""
    runs = {}
    for skin, np_ in ((0.6, 1), (0.1, 1), (3.0, 1), (0.1, 2)):
        d = tmp_path / f"skin{skin}_np{np_}"
        d.mkdir()
        _, s = run_lmp(d, "agglom.in", dict(Ns=400, Qh=4, Tmax=8, contact_skin=skin), np=np_)
        log = (d / "log.lammps").read_text()
        builds = int(log.split("Neighbor list builds =")[-1].split()[0])
        # one read per rebuild during the run, plus the list built at setup unless LAMMPS
        # rebuilt it again at the first step
        assert builds <= s["candidate_rebuilds"] <= builds + 1
        runs[skin, np_] = (s, (d / "history.csv").read_text(), builds)
    s0, h0, b0 = runs[0.6, 1]
    assert s0["adhesions"] > 50
    assert runs[0.1, 1][2] > 3 * b0 > 3 * runs[3.0, 1][2]  # the skins did change the rebuilds
    for key, (s, h, _) in runs.items():
        assert h == h0, key
        for k in ("impacts", "adhesions", "rebounds", "bonds_broken", "Q_a", "Q_b", "ke_ratio"):
            assert s[k] == s0[k], (key, k)


@pytest.mark.mpi
@pytest.mark.parametrize("where,rank", [("post_force", 1), ("move", 1), ("post_force", 0)])
def test_exception_on_one_rank_ends_every_rank(tmp_path, where, rank):
    """A Python exception on one rank (injected by the AGGLOM_FAULT test hook, in the contact
    callback or in the free-flight callback) stops all ranks within seconds: exit status 1,
    one ERROR line, no traceback, and the history rows written before it stay."""
    import os
    os.environ["AGGLOM_FAULT"] = f"{where}:{rank}:20"
    try:
        proc, summary = run_lmp(tmp_path, "agglom.in", dict(Ns=200, L=1.17e-3, Tmax=2), np=2,
                                timeout=120, check=False)
    finally:
        del os.environ["AGGLOM_FAULT"]
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    errors = [l for l in out.splitlines() if "ERROR" in l]
    assert len(errors) == 1 and "fault injected" in errors[0], errors
    assert "Traceback" not in out
    assert summary is None
    rows = (tmp_path / "history.csv").read_text().splitlines()
    assert len(rows) >= 2 and rows[0].startswith("step,")
