"""The decomposed engine carrying the run (AGGLOM_DECOMPOSED=1; lammps/rank_driver.py; issue 19,
stage 1): under mpirun each rank holds only its own rank's tables from the first flight on (no
replicated tables), flies its rows and writes its local atoms' x, finds its touching pairs
among its own candidates, resolves each step island by island (each island's working set by
one rank, its resolver: engine/rank_islands.py; for contacts prestep every rank the step's
whole set), passes its spheres' image-flag changes on, and writes the outputs from its rows:
history rows, thermo columns and the stop test from the totals as printed (every rank's live
slots added in slot order on rank 0), the summary, dumps and restarts. They must be the
replicated run's, byte for byte."""
import json
import shutil
import subprocess

import pytest

from lammps_agglom.engine.decomposed import DECOMPOSED_RUN_ENV

from helpers import (GOLDEN, assert_recorded_summary, golden_scenes, lmp_command, lmp_env,
                     restart_files, results_of, run_lmp)

SCENES = golden_scenes()

pytestmark = [pytest.mark.lammps, pytest.mark.mpi]

# not results of the run: its time, memory, how the ranks divided the work (the replicated
# run's island tally, the decomposed engine's figures)
NOT_RESULTS = {"wall_seconds", "memory", "islands", "decomposed"}


@pytest.mark.parametrize("name,np_", [("qh6", 4), ("default", 2), ("restructure_step", 2),
                                      ("contacts_prestep", 2)])
def test_the_decomposed_run_gives_the_recorded_history(tmp_path, monkeypatch, name, np_):
    """qh6 at np 4 grows a giant that spans every rank; restructure_step is a reading (every
    body held whole in the sets), contacts_prestep the prestep kernel."""
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    _, s = run_lmp(tmp_path, "agglom.in", SCENES[name], np=np_)
    assert (tmp_path / "history.csv").read_bytes() == (GOLDEN / f"{name}.history.csv").read_bytes()
    want = json.loads((GOLDEN / f"{name}.summary.json").read_text())
    assert_recorded_summary(s, want, {"wall_seconds", "ranks"})
    d = s["decomposed"]
    assert d["steps"] == s["steps"] and 0 < d["resolved_steps"] and 0 < d["tries"]
    if name == "contacts_prestep":  # every step's whole set on every rank: a try at least
        assert d["resolved_steps"] <= d["tries"]
    assert d["ghosts_taken"] > 0 and d["rows_asked_by_others"] > 0
    assert d["rows_max"] < s["scene"]["N_s"]  # no rank held every sphere
    assert d["set_up"] == "own atoms"  # and none at the set-up either
    assert s["islands"]["divided_steps"] == 0  # no replicated resolution ran
    # island by island (engine/rank_islands.py), but for contacts prestep (its clusters are
    # its own order): every rank resolves the whole set
    isl = d["islands"]
    if name == "contacts_prestep":
        assert isl["divided_steps"] == 0 and isl["islands"] == 0
    else:
        assert isl["divided_steps"] == d["resolved_steps"] <= isl["islands"]
        assert 0 < isl["crossing_share"] < 1 and isl["largest_spheres"] >= 2
        # most islands need no set: their resolver owns them whole (local_islands)
        assert 0 < isl["at_home_share"] <= 1 - isl["crossing_share"]
        assert isl["largest_pairs"] >= 1 and isl["tries_max"] >= 1
        # to each other rank: the touching pairs (those with a ghost end, then those of the
        # islands that they join), the sets' rows at each try, the tags of its logged rows,
        # the tags of the rows it takes and the rows taken of it
        assert 0 < isl["messages_per_rank_step_max"] <= (5 + isl["tries_max"]) * (np_ - 1)
    assert 0 < isl["bytes_per_rank_step_mean"] < isl["bytes_per_rank_step_max"]


def test_a_chains_decomposed_run_is_its_replicated_run(tmp_path, monkeypatch):
    """A chain's set-up still builds replicated tables (its bonds), dropped at the first
    flight: the 16-sphere chain struck above its breaking speed, a merge then splits, ends
    as the replicated run (summary, history) at np 2."""
    from lammps_agglom import impact
    v = 1.01 * impact.v_break(16, impact.Material(sigma_u=0.5 * impact.Material().H))
    scene = dict(N=16, V=v, Qh=0.5)
    for d in ("replicated", "decomposed"):
        (tmp_path / d).mkdir()
    _, ref = run_lmp(tmp_path / "replicated", "chain_impact.in", scene, np=2)
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    _, s = run_lmp(tmp_path / "decomposed", "chain_impact.in", scene, np=2)
    assert s["decomposed"]["set_up"] == "replicated tables"
    assert (s["adhesions"], s["bonds_broken"]) == (1, 2)
    assert results_of(s, NOT_RESULTS) == results_of(ref, NOT_RESULTS)
    assert (tmp_path / "decomposed/history.csv").read_bytes() == \
        (tmp_path / "replicated/history.csv").read_bytes()


# sticky and strong enough to grow aggregates of many spheres, weak enough to break some bonds
# (tests/lammps/test_restart.py's scene)
SCENE = dict(Ns=200, Qo=10, Qh=100, Tmax=5, seed=7, thermo_every=50)


@pytest.fixture(scope="module")
def replicated(tmp_path_factory):
    """The replicated run at np 2, with restarts and a dump."""
    d = tmp_path_factory.mktemp("replicated")
    _, s = run_lmp(d, "agglom.in", dict(SCENE, restart_every=100, dump_every=50), np=2)
    return d, s


def test_the_decomposed_run_writes_the_replicated_runs_files(replicated, tmp_path, monkeypatch):
    """Same summary (every key but time, memory and the ranks' figures), history, dump and
    restarts (sidecars and bodies files) as the replicated run, byte for byte; its restart
    resumed serially (replicated tables, rebuilt from it) ends as the replicated run."""
    ref_dir, ref = replicated
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, restart_every=100, dump_every=50), np=2)
    assert results_of(s, NOT_RESULTS) == results_of(ref, NOT_RESULTS)
    assert s["largest_aggregates"][0] >= 10 and s["bonds_broken"] > 0  # bodies span the ranks
    for f in ("history.csv", "dump.agglom", "dump.agglom.json"):
        assert (tmp_path / f).read_bytes() == (ref_dir / f).read_bytes(), f
    assert thermo_rows(tmp_path / "log.lammps") == thermo_rows(ref_dir / "log.lammps")
    last = (s["steps"] // 100) * 100
    for k in (last - 100, last):
        assert (tmp_path / f"restart.agglom.{k}.bodies").read_bytes() == \
            (ref_dir / f"restart.agglom.{k}.bodies").read_bytes()
        a, b = (json.loads((p / f"restart.agglom.{k}.json").read_text())
                for p in (ref_dir, tmp_path))
        for side in (a, b):
            side.pop("wall_seconds")
        assert a == b, k
    # resumed at np 1 from the decomposed run's restart: the replicated run's history
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    for f in restart_files(f"restart.agglom.{last - 100}"):
        shutil.copy(tmp_path / f, resumed / f)
    shutil.copy(tmp_path / "history.csv", resumed / "history.csv")
    monkeypatch.delenv(DECOMPOSED_RUN_ENV)
    _, s1 = run_lmp(resumed, "agglom.in", dict(SCENE, restart_every=100,
                                               resume=f"restart.agglom.{last - 100}"))
    assert (resumed / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()


def thermo_rows(log):
    """The thermo rows of a LAMMPS log (between its header line and the loop time)."""
    lines = log.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:1] == ["Step"])
    end = next(i for i, line in enumerate(lines) if line.startswith("Loop time"))
    return lines[start:end]


def test_the_stop_test_halts_at_the_replicated_step(tmp_path, monkeypatch):
    """KE/KE0 <= Qk = 0.05 stops the run mid-way: the decomposed run's stop test (from the
    exact totals, the printed ones gathered near the threshold) halts it at the replicated
    run's step, with the same history, summary and thermo rows."""
    scene = dict(SCENE, Qk=0.05)
    (tmp_path / "r").mkdir()
    (tmp_path / "d").mkdir()
    _, ref = run_lmp(tmp_path / "r", "agglom.in", scene, np=2)
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    _, s = run_lmp(tmp_path / "d", "agglom.in", scene, np=2)
    assert ref["ke_ratio"] <= 0.05 and ref["T"] < 4.0  # stopped by the test, not Tmax
    assert results_of(s, NOT_RESULTS) == results_of(ref, NOT_RESULTS)
    for f in ("history.csv",):
        assert (tmp_path / "d" / f).read_bytes() == (tmp_path / "r" / f).read_bytes()
    assert thermo_rows(tmp_path / "d" / "log.lammps") == thermo_rows(tmp_path / "r" / "log.lammps")
    # the printed totals were gathered where printed and near the threshold, not every step
    assert 0 < s["decomposed"]["printed_totals_gathered"] < s["steps"] // 2


def test_an_interrupted_decomposed_run_resumes_to_the_same_history(replicated, tmp_path,
                                                                     monkeypatch):
    """A SIGTERM noted on rank 1 at step 150 (the test hook): every rank stops there, the
    restart of that step is written from the rank tables, and the run resumed from it (the
    decomposed run again, np 2) ends with the replicated run's history, byte for byte."""
    ref_dir, ref = replicated
    scene = dict(SCENE, restart_every=100)
    proc = subprocess.run(lmp_command("agglom.in", scene, 2), cwd=tmp_path, capture_output=True,
                          text=True, timeout=300,
                          env=lmp_env(AGGLOM_FAULT="signal:1:150", **{DECOMPOSED_RUN_ENV: "1"}))
    assert proc.returncode == 143, proc.stdout[-3000:]
    assert "interrupted at step 150" in proc.stdout and "Traceback" not in proc.stdout + proc.stderr
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    _, s = run_lmp(tmp_path, "agglom.in", dict(scene, resume="restart.agglom.150"), np=2)
    assert (tmp_path / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()
    assert s["interrupted"] is None and s["impacts"] == ref["impacts"]


def test_the_bookkeeping_audit_in_a_decomposed_run_is_the_replicated_runs(tmp_path,
                                                                          monkeypatch):
    """The audit (every body whole in the sets, the local atoms' image flags checked against
    their rows' centres) gives the replicated run's record_audit, no failure, and changes no
    result."""
    from lammps_agglom.engine.audit import AUDIT_ENV
    monkeypatch.setenv(AUDIT_ENV, "1")
    got = {}
    for mode in ("0", "1"):
        monkeypatch.setenv(DECOMPOSED_RUN_ENV, mode)
        d = tmp_path / mode
        d.mkdir()
        _, got[mode] = run_lmp(d, "agglom.in", SCENE, np=2)
    a, b = got["0"]["record_audit"], got["1"]["record_audit"]
    assert a == b and b["failures"] == 0 and b["records"] > got["1"]["impacts"]
    assert got["1"]["bonds_broken"] > 0 and got["1"]["decomposed"]["set_up"] == "own atoms"
    assert (tmp_path / "1/history.csv").read_bytes() == (tmp_path / "0/history.csv").read_bytes()


def test_the_check_beside_a_decomposed_run_is_one_error_line(tmp_path, monkeypatch):
    """The check compares with the replicated tables, which a decomposed run drops: refused
    before the first step."""
    from lammps_agglom.engine.decomposed import DECOMPOSED_ENV
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    monkeypatch.setenv(DECOMPOSED_ENV, "1")
    proc, _ = run_lmp(tmp_path, "agglom.in", SCENES["default"], np=2, check=False)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("ERROR")]
    assert proc.returncode != 0 and len(lines) == 1, proc.stdout[-3000:]
    assert f"{DECOMPOSED_RUN_ENV}=1 does not run with {DECOMPOSED_ENV}=1" in lines[0]
    assert "Traceback" not in proc.stdout + proc.stderr


def test_an_error_inside_the_steps_collectives_on_one_rank_ends_every_rank(tmp_path,
                                                                          monkeypatch):
    """An exception on rank 1 alone inside the decomposed step (the test hook, step 40): rank 0
    is already in a collective, so the run ends at once with rank 1's one ERROR line and exit
    status 1, not a hang; the history rows written before stay."""
    monkeypatch.setenv(DECOMPOSED_RUN_ENV, "1")
    monkeypatch.setenv("AGGLOM_FAULT", "ranks_step:1:40")
    proc, _ = run_lmp(tmp_path, "agglom.in", SCENES["default"], np=2, check=False, timeout=120)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("ERROR")]
    assert proc.returncode != 0 and len(lines) == 1, proc.stdout[-3000:]
    assert "AGGLOM_FAULT=ranks_step:1:40" in lines[0] and "on rank 1" in lines[0], lines[0]
    assert "Traceback" not in proc.stdout + proc.stderr
    rows = (tmp_path / "history.csv").read_text().splitlines()
    assert len(rows) > 2 and int(rows[-1].split(",")[0]) < 40
