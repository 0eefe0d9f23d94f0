"""Restart without loss (docs/reliability.md): -var restart_every / -var resume, the kill test and the
write_data / read_data round trip (the per-atom rebuild of the tables, tables_from_atoms, is
tested without LAMMPS in tests/engine/test_state.py)."""
import csv
import json
import math
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from lammps_agglom.analysis import dump_frames
from lammps_agglom.engine.tables import NEAR_PAIRS_LEFT_OUT

from helpers import INPUTS, restart_files, run_lmp

# sticky and strong enough to grow aggregates of many spheres, weak enough to break some bonds
SCENE = dict(Ns=200, Qo=10, Qh=100, Tmax=5, seed=7, thermo_every=50)
# not results; near_pairs (in `skipped`): how many candidates the near-pair lists left out
# depends on the steps the lists were made at, which a resume changes (docs/engine.md, Skips)
UNCOMPARED = {"wall_seconds", "candidate_rebuilds", "ranks", "memory", "near_pairs", "islands"}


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
    assert kept == sorted(restart_files(f"restart.agglom.{last - 100}") +
                          restart_files(f"restart.agglom.{last}"))
    side = json.loads((d / f"restart.agglom.{last}.json").read_text())
    assert side["step"] == last and side["bytes"] == (d / f"restart.agglom.{last}").stat().st_size
    # the bodies file: one record of every aggregate, in increasing id, at full precision
    bodies = np.load(d / f"restart.agglom.{last}.bodies")
    assert side["bodies_bytes"] == (d / f"restart.agglom.{last}.bodies").stat().st_size
    frame = dict(dump_frames(d / "dump.agglom"))[last]
    assert bodies.dtype == np.float64
    assert bodies.shape == (len(np.unique(frame["i_agg"])), 38)
    assert np.all(bodies[:, 21:24] > 0) and np.all(bodies[:, 36] > 0)  # moments, reach
    assert s["largest_aggregates"][0] >= 10 and s["bonds_broken"] > 0  # a scene worth restarting


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_resumed_run_equals_uninterrupted(uninterrupted, tmp_path, np_):
    """Stopped at step k (here: its restart and history as the killed run left them, with
    rows after k), resumed: same events, same history, summary floats to 1e-12 relative.
    The serial restart resumed at np 2 also checks rank independence across a restart."""
    d, ref = uninterrupted
    k = (ref["steps"] // 100) * 100 - 100
    for f in restart_files(f"restart.agglom.{k}"):
        shutil.copy(d / f, tmp_path / f)
    rows = read_rows(d / "history.csv")
    # the history as a run killed well after k leaves it: rows after k, a torn last line
    (tmp_path / "history.csv").write_text((d / "history.csv").read_text()[:-7])
    shutil.copy(d / "dump.agglom", tmp_path / "dump.agglom")
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, dump_every=50, restart_every=100,
                                               resume=f"restart.agglom.{k}"), np=np_)
    assert_same_summary(ref, s)
    # the counters go on from the sidecar's, near_pairs too (not compared: UNCOMPARED)
    at_k = json.loads((d / f"restart.agglom.{k}.json").read_text())["count"][NEAR_PAIRS_LEFT_OUT]
    assert s["skipped"]["near_pairs"] > at_k > 0
    # the restart the resumed run writes carries the same run state as the reference's
    a, b = (json.loads((p / f"restart.agglom.{k + 100}.json").read_text()) for p in (d, tmp_path))
    for key in ("wall_seconds", "bytes", "crc32", "rebuilds"):  # bodies_crc32 compared
        a.pop(key), b.pop(key)
    for side in (a, b):  # the one counter that is not a result (UNCOMPARED)
        side["count"][NEAR_PAIRS_LEFT_OUT] = None
    assert a == b
    assert read_rows(tmp_path / "history.csv") == rows
    assert_history_continuous(rows, json.loads((d / f"restart.agglom.{k}.json").read_text())["hist_every"])
    # the dump continues without duplicated frames; a frame's wrap (x, image) may differ
    # where the restart re-wrapped an atom: compare unwrapped positions, at dump precision
    fa, fb = dump_frames(d / "dump.agglom"), dump_frames(tmp_path / "dump.agglom")
    assert [f[0] for f in fa] == [f[0] for f in fb] == sorted({f[0] for f in fa})
    for (_, x), (_, y) in zip(fa, fb):
        for c in ("id", "i_agg", "vx", "vy", "vz", "radius"):
            assert np.array_equal(x[c], y[c]), c
        assert np.abs(unwrap(x) - unwrap(y)).max() < 1e-8


def test_resumed_energy_check_goes_on_from_its_restart(tmp_path):
    """-var check_energy 1 across a restart: the resumed run's energy check continues the
    totals of its sidecar (engine/entry.py Work), so that its summary is the uninterrupted
    run's, every impact checked once."""
    full, resumed = tmp_path / "full", tmp_path / "resumed"
    full.mkdir()
    resumed.mkdir()
    scene = dict(SCENE, check_energy=1, restart_every=100)
    _, ref = run_lmp(full, "agglom.in", scene)
    k = (ref["steps"] // 100) * 100 - 100
    side = json.loads((full / f"restart.agglom.{k}.json").read_text())
    assert 0 < side["energy"][0] < ref["energy_checked_impacts"] == ref["impacts"]
    for f in restart_files(f"restart.agglom.{k}") + ("history.csv",):
        shutil.copy(full / f, resumed / f)
    _, s = run_lmp(resumed, "agglom.in", dict(scene, resume=f"restart.agglom.{k}"))
    assert_same_summary(ref, s)


def unwrap(frame, L=2e-3):
    """Unwrapped positions (n, 3) [m] of a dump frame from x y z and the image flags."""
    return np.stack([frame[c] + frame["i" + c] * L for c in "xyz"], axis=1)


def test_resumed_contacts_prestep_run_counts_its_fallbacks_on(tmp_path):
    """contacts prestep: the clusters the run resolved sequentially before its restart
    (prestep_fallbacks) are in the sidecar, and the resumed run counts on from them: the
    uninterrupted run's summary."""
    scene = dict(Ns=300, Qh=4, Qv=0.3, Tmax=6, contacts="prestep", restart_every=100)
    full, d = tmp_path / "full", tmp_path / "resumed"
    full.mkdir()
    d.mkdir()
    _, ref = run_lmp(full, "agglom.in", scene)
    k = 300
    side = json.loads((full / f"restart.agglom.{k}.json").read_text())
    assert 0 < side["fallbacks"] <= ref["prestep_fallbacks"]
    for f in restart_files(f"restart.agglom.{k}"):
        shutil.copy(full / f, d / f)
    _, s = run_lmp(d, "agglom.in", dict(scene, resume=f"restart.agglom.{k}"))
    assert_same_summary(ref, s)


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


def test_an_input_with_the_old_per_atom_records_runs_as_before(tmp_path):
    """An input written for sidecar formats 1 to 3 still defines fix agglom_body, agglom_axes
    and agglom_frame (the records on every atom): it runs with the same history, one line
    naming the fixes and the memory they take, and its restart resumes with today's input."""
    scene = dict(Ns=200, Tmax=1, seed=3, restart_every=20)
    old = (INPUTS / "agglom.in").read_text().replace(
        "python agglom_scene input", "fix             agglom_body all property/atom d2_body 12\n"
        "fix             agglom_axes all property/atom d2_axes 12\n"
        "fix             agglom_frame all property/atom d2_frame 14\n"
        "python agglom_scene input", 1)
    (tmp_path / "old.in").write_text(old)
    new_dir, old_dir = tmp_path / "new", tmp_path / "old"
    new_dir.mkdir()
    old_dir.mkdir()
    run_lmp(new_dir, "agglom.in", scene)
    proc, _ = run_lmp(old_dir, str(tmp_path / "old.in"), scene)
    lines = [l for l in proc.stdout.splitlines() if "no longer read" in l]
    assert lines == ["agglom: fix agglom_body, agglom_axes, agglom_frame (property/atom): no "
                     "longer read, the aggregates' records are kept in the restart's bodies "
                     "file (restart.agglom.<step>.bodies), not on every atom; remove them from "
                     "the input to save 304 bytes an atom"]
    assert (old_dir / "history.csv").read_bytes() == (new_dir / "history.csv").read_bytes()
    k = min(int(p.name.split(".")[2]) for p in old_dir.glob("restart.agglom.*.json"))
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    for f in restart_files(f"restart.agglom.{k}"):
        shutil.copy(old_dir / f, resumed / f)
    run_lmp(resumed, "agglom.in", dict(scene, resume=f"restart.agglom.{k}"))
    assert (resumed / "history.csv").read_bytes() == (new_dir / "history.csv").read_bytes()
