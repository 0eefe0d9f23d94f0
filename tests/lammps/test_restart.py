"""Restart without loss (issue 6): -var restart_every / -var resume, the kill test, the
per-atom rebuild of the tables (tables_from_atoms) and the write_data / read_data round trip."""
import csv
import json
import math
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import INPUTS, run_lmp
from lammps_agglom.engine import state as kstate
from lammps_agglom.engine.exchange import write_atoms
from lammps_agglom.engine.topology import set_body_from_members

# sticky and strong enough to grow aggregates of many spheres, weak enough to break some bonds
SCENE = dict(Ns=200, Qo=10, Qh=100, Tmax=5, seed=7, thermo_every=50)
UNCOMPARED = {"wall_seconds", "candidate_rebuilds", "ranks"}  # not results


def read_rows(path):
    with open(path) as fh:
        return list(csv.reader(fh))


def assert_same_summary(a, b, rel=1e-12):
    """Equal event counts and aggregate sizes, floats equal to `rel` relative."""
    assert set(a) == set(b)
    for k in a:
        if k in UNCOMPARED:
            continue
        x, y = a[k], b[k]
        if isinstance(x, float):
            assert math.isclose(x, y, rel_tol=rel, abs_tol=0.0) or x == y, (k, x, y)
        elif isinstance(x, dict):
            assert_same_summary(x, y, rel)
        else:
            assert x == y, (k, x, y)


def assert_history_continuous(rows, every):
    steps = [int(r[0]) for r in rows[1:]]
    assert steps == sorted(set(steps)), "duplicated or unordered rows"
    gaps = np.diff(steps)
    # every `every` steps, except the final row of a run that stopped in between
    assert np.all(gaps[:-1] == every) and 0 < gaps[-1] <= every, steps


# ---------------------------------------------------------------- tables_from_atoms, no LAMMPS
def _scrambled_tables():
    """Six spheres: a chain {0, 1, 4} with member list 0, 4, 1 (not in tag order, as merges
    leave it), a dimer {2, 5}, a free sphere 3; spinning bodies."""
    rng = np.random.default_rng(3)
    n, r = 6, 1e-4
    pos = np.array([[0, 0, 0], [4.1, 0, 0], [0, 3, 0], [9, 9, 9], [2, 0, 0], [0, 5, 0]]) * r
    t = kstate.free_spheres(pos + 1e-3, np.full(n, r), rng.normal(size=(n, 3)),
                            rng.normal(size=(n, 3)) * 1e3, 6000.0, [0.01] * 3, 4)
    kstate.bond_chain(t, [0, 1, 4])
    kstate.bond_chain(t, [2, 5])
    # the member order a merge of {0, 4} with {1} leaves: 0, 4, 1
    t.nxt[0], t.nxt[4], t.nxt[1] = 4, 1, -1
    set_body_from_members(t, 0, t.V[0].copy(), t.W[0].copy(), t.X[0].copy())
    return t


def _per_atom(t, perm):
    """What the glue writes to the per-atom arrays (write_atoms + i_nxt), in atom order perm."""
    n, K = len(t.rad), t.bonds.shape[1]
    tag = (perm + 1).astype(np.int64)
    v, om, off = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    agg, bonds = np.zeros(n, dtype=np.int32), np.zeros((n, K), dtype=np.int32)
    body = np.zeros((n, kstate.BODY_FIELDS))
    write_atoms(t, tag, n, v, om, agg, off, bonds, body)
    nxt = t.nxt[perm] + 1
    return tag, agg, off, bonds, body, nxt, v, om


def test_tables_from_atoms_rebuilds_the_tables_bit_for_bit():
    t = _scrambled_tables()
    assert list(_members(t, 0)) == [0, 4, 1]  # the case that needs i_nxt
    perm = np.array([3, 5, 0, 2, 4, 1])
    tag, agg, off, bonds, body, nxt, _, _ = _per_atom(t, perm)
    u = kstate.tables_from_atoms(tag, None, t.rad[perm], t.mass[perm], agg, off, bonds, body,
                                 t.box, 4, nxt=nxt)
    live = t.size > 0
    for k in ("agg", "nxt", "bonds", "nbond", "size", "pos", "rad", "mass", "off"):
        assert np.array_equal(getattr(t, k), getattr(u, k)), k
    for k in ("head", "M", "X", "V", "W", "L", "Q", "Ib"):
        assert np.array_equal(getattr(t, k)[live], getattr(u, k)[live]), k
    assert np.allclose(t.extent[live], u.extent[live], rtol=1e-14, atol=0)


def _members(t, a):
    s = t.head[a]
    while s >= 0:
        yield s
        s = t.nxt[s]


def test_tables_from_atoms_rejects_corrupt_member_lists():
    t = _scrambled_tables()
    perm = np.arange(6)
    tag, agg, off, bonds, body, nxt, _, _ = _per_atom(t, perm)
    nxt[4] = 0  # list 0 -> 4 ends early: sphere 1 is lost
    with pytest.raises(ValueError, match="member list of aggregate 1 is corrupt"):
        kstate.tables_from_atoms(tag, None, t.rad, t.mass, agg, off, bonds, body, t.box, 4,
                                 nxt=nxt)


# ---------------------------------------------------------------- restart in LAMMPS
pytestmark = pytest.mark.lammps


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The reference: one run, serial, writing restarts every 100 steps."""
    d = tmp_path_factory.mktemp("full")
    _, s = run_lmp(d, "agglom.in", dict(SCENE, restart_every=100, dump_every=50))
    return d, s


def test_restart_files_and_sidecars_are_written_and_pruned(uninterrupted):
    d, s = uninterrupted
    last = (s["steps"] // 100) * 100
    kept = sorted(p.name for p in d.glob("restart.agglom.*"))
    assert kept == sorted([f"restart.agglom.{last - 100}", f"restart.agglom.{last - 100}.json",
                           f"restart.agglom.{last}", f"restart.agglom.{last}.json"])
    side = json.loads((d / f"restart.agglom.{last}.json").read_text())
    assert side["step"] == last and side["bytes"] == (d / f"restart.agglom.{last}").stat().st_size
    assert s["largest_aggregates"][0] >= 10 and s["bonds_broken"] > 0  # a scene worth restarting


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_resumed_run_equals_uninterrupted(uninterrupted, tmp_path, np_):
    """Stopped at step k (here: its restart and history as the killed run left them, with
    rows after k), resumed: same events, same history, summary floats to 1e-12 relative.
    The serial restart resumed at np 2 also checks rank independence across a restart."""
    d, ref = uninterrupted
    k = (ref["steps"] // 100) * 100 - 100
    for f in (f"restart.agglom.{k}", f"restart.agglom.{k}.json"):
        shutil.copy(d / f, tmp_path / f)
    rows = read_rows(d / "history.csv")
    # the history as a run killed well after k leaves it: rows after k, a torn last line
    (tmp_path / "history.csv").write_text((d / "history.csv").read_text()[:-7])
    shutil.copy(d / "dump.agglom", tmp_path / "dump.agglom")
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, dump_every=50, restart_every=100,
                                               resume=f"restart.agglom.{k}"), np=np_)
    assert_same_summary(ref, s)
    # the restart the resumed run writes carries the same run state as the reference's
    a, b = (json.loads((p / f"restart.agglom.{k + 100}.json").read_text()) for p in (d, tmp_path))
    for key in ("wall_seconds", "bytes", "crc32", "rebuilds"):
        a.pop(key), b.pop(key)
    assert a == b
    assert read_rows(tmp_path / "history.csv") == rows
    assert_history_continuous(rows, json.loads((d / f"restart.agglom.{k}.json").read_text())["hist_every"])
    # the dump continues without duplicated frames; a frame's wrap (x, image) may differ
    # where the restart re-wrapped an atom: compare unwrapped positions, at dump precision
    fa, fb = dump_frames(d / "dump.agglom"), dump_frames(tmp_path / "dump.agglom")
    assert [f[0] for f in fa] == [f[0] for f in fb] == sorted({f[0] for f in fa})
    for (_, x), (_, y) in zip(fa, fb):
        assert np.array_equal(x[:, [0, 1, 5, 6, 7, 8]], y[:, [0, 1, 5, 6, 7, 8]])
        assert np.abs(unwrap(x) - unwrap(y)).max() < 1e-8


def dump_frames(path):
    """[(step, rows)] of a dump with columns id i_agg x y z vx vy vz radius ix iy iz."""
    lines = Path(path).read_text().splitlines()
    out = []
    for i, line in enumerate(lines):
        if line == "ITEM: TIMESTEP":
            n = int(lines[i + 3])
            rows = np.array([[float(v) for v in l.split()] for l in lines[i + 9:i + 9 + n]])
            out.append((int(lines[i + 1]), rows))
    return out


def unwrap(rows, L=2e-3):
    return rows[:, 2:5] + rows[:, 9:12] * L


def test_kill_mid_run_then_resume(tmp_path):
    """SIGKILL a run after its first restart is committed: the last restart, its sidecar and
    the history are valid, and resuming gives the uninterrupted run's results."""
    scene = dict(SCENE, Tmax=150, Qk=1e-12)
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    _, ref = run_lmp(ref_dir, "agglom.in", scene)
    run = tmp_path / "killed"
    run.mkdir()
    cmd = ["lmp", "-in", str(INPUTS / "agglom.in"), "-log", "log.lammps"]
    for key, v in dict(scene, restart_every=200).items():
        cmd += ["-var", key, str(v)]
    proc = subprocess.Popen(cmd, cwd=run, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not list(run.glob("restart.agglom.*.json")) and time.time() < deadline:
        assert proc.poll() is None, "the run ended before its first restart: lengthen it"
        time.sleep(0.05)
    time.sleep(0.3)
    assert proc.poll() is None, "the run ended before it could be killed: lengthen it"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    sides = sorted(run.glob("restart.agglom.*.json"), key=lambda p: int(p.name.split(".")[2]))
    last = sides[-1]
    side = json.loads(last.read_text())
    restart = run / last.name[:-5]
    assert restart.stat().st_size == side["bytes"]
    assert side["step"] < ref["steps"]
    rows = read_rows(run / "history.csv")
    assert rows[0] == read_rows(ref_dir / "history.csv")[0]
    assert all(len(r) == len(rows[0]) for r in rows[:-1])  # only the last line may be torn
    assert not (run / "summary.json").exists()
    _, s = run_lmp(run, "agglom.in", dict(scene, resume=restart.name))
    assert_same_summary(ref, s)
    assert read_rows(run / "history.csv") == read_rows(ref_dir / "history.csv")


def test_write_data_read_data_round_trip(tmp_path):
    """Aggregates, bonds and list order exactly; the rigid state rebuilt from x, image, v,
    omega to round-off (write_data keeps fix property/atom doubles to 6 digits only)."""
    run_lmp(tmp_path, "../tests/inputs/write_data.in",
            dict(SCENE, Tmax=2, agglom_in=INPUTS / "agglom.in"))
    run_lmp(tmp_path, "../tests/inputs/read_data.in", dict(L=2e-3))
    a, b = np.load(tmp_path / "tables_run.npz"), np.load(tmp_path / "tables_data.npz")
    live = a["size"] > 0
    assert live.sum() < 0.2 * len(live)  # aggregates, not free spheres
    for k in ("agg", "nxt", "bonds", "nbond", "size", "rad", "mass"):
        assert np.array_equal(a[k], b[k]), k
    for k in ("M", "X", "V", "W", "L", "Ib", "head"):
        x, y = a[k][live], b[k][live]
        assert np.abs(x - y).max() <= 1e-13 * np.abs(x).max(), k
    inertia = [np.einsum("nij,nj,nkj->nik", t["Q"][live], t["Ib"][live], t["Q"][live]) for t in (a, b)]
    assert np.abs(inertia[0] - inertia[1]).max() <= 1e-13 * np.abs(inertia[0]).max()
    assert np.abs(a["pos"] - b["pos"]).max() <= 1e-13 * 2e-3
