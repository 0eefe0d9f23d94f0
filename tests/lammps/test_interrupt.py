"""Ctrl-C and SIGTERM (docs/reliability.md section 2): a run stops at the end of the current
step on every rank, writes the restart of that step (committed like the periodic ones), the
final history row and the summary marked `interrupted`, prints one line naming the restart
to resume from, and exits with 128 + the signal; the run resumed from that restart gives the
uninterrupted run's history byte for byte and its summary. In-process, Simulation.run()
raises SimulationInterrupted (a KeyboardInterrupt) once the files are written. A second
signal ends the process at once."""
import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

from helpers import lmp_env, lmp_command, restart_files, results_of, run_lmp, signal_mid_run

pytestmark = pytest.mark.lammps
# 18854 steps, long enough (a few seconds) to be interrupted in its loop
SCENE = dict(Ns=3000, Tmax=200, Qk=1e-12, restart_every=500, dump_every=1000)
# near_pairs (in `skipped`): made at other steps after a resume (docs/engine.md, Skips)
NOT_RESULTS = {"wall_seconds", "ranks", "candidate_rebuilds", "memory", "interrupted",
               "near_pairs", "islands"}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    d = tmp_path_factory.mktemp("whole")
    _, s = run_lmp(d, "agglom.in", SCENE)
    assert s["interrupted"] is None
    return d, s


def rows(path):
    return path.read_text().splitlines()


def assert_interrupted(d, screen, sig):
    """The files and the one line of a run stopped by `sig`; returns its last step."""
    lines = [l for l in screen.splitlines() if "interrupted at step" in l]
    assert len(lines) == 1, screen[-3000:]
    assert "ERROR" not in screen and "Traceback" not in screen and "Exception ignored" not in screen
    summary = json.loads((d / "summary.json").read_text())
    assert summary["interrupted"] == sig
    step = summary["steps"]
    restart = f"restart.agglom.{step}"
    assert lines[0] == (f"agglom: {sig}: interrupted at step {step} (T = {summary['T']:.6g}); "
                        f"resume with -var resume {restart} and the same -vars")
    side = json.loads((d / f"{restart}.json").read_text())
    assert side["step"] == step and side["bytes"] == (d / restart).stat().st_size
    assert not list(d.glob("*.part")) and not list(d.glob("*.tmp*"))
    assert int(rows(d / "history.csv")[-1].split(",")[0]) == step  # the final row
    return step, restart


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_interrupted_run_resumes_to_the_uninterrupted_history(uninterrupted, tmp_path, np_):
    """Serial: SIGINT to lmp. np 2: SIGINT to mpirun, as Ctrl-C would, which OpenMPI passes on
    to the ranks as SIGTERM (a second later)."""
    ref_dir, ref = uninterrupted
    rc, screen = signal_mid_run(lmp_command("agglom.in", SCENE, np_), tmp_path, signal.SIGINT)
    sig = "SIGINT" if np_ == 1 else "SIGTERM"
    step, restart = assert_interrupted(tmp_path, screen, sig)
    assert 0 < step < ref["steps"]
    assert rc == (130 if np_ == 1 else 1)  # mpirun's own status when it passed a signal on
    # up to the interrupted step the history is the uninterrupted one's, bit for bit
    want = [r for r in rows(ref_dir / "history.csv") if r[0].isalpha() or int(r.split(",")[0]) < step]
    assert rows(tmp_path / "history.csv")[:-1] == want
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, resume=restart), np=np_)
    assert (tmp_path / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()
    assert results_of(s, NOT_RESULTS) == results_of(ref, NOT_RESULTS)
    assert s["interrupted"] is None
    # the dump goes on without a duplicated or missing frame
    steps = [int(l) for l, prev in zip(rows(tmp_path / "dump.agglom")[1:],
                                        rows(tmp_path / "dump.agglom")) if prev == "ITEM: TIMESTEP"]
    assert steps == list(range(0, ref["steps"] + 1, 1000)) + [ref["steps"]]


@pytest.mark.mpi
def test_a_signal_to_one_rank_stops_every_rank_at_the_same_step(uninterrupted, tmp_path):
    """SIGTERM to rank 1 alone (a scheduler may signal the ranks one by one): the ranks agree
    on it at the end of the step, rank 0 writes the files and prints the line."""
    ref_dir, ref = uninterrupted
    rc, screen = signal_mid_run(lmp_command("agglom.in", SCENE, 2), tmp_path, signal.SIGTERM,
                                target=1)
    step, restart = assert_interrupted(tmp_path, screen, "SIGTERM")
    assert rc == 143
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, resume=restart), np=2)
    assert (tmp_path / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()


@pytest.mark.mpi
@pytest.mark.parametrize("at", [500, 730])
def test_a_stop_at_a_chosen_step_on_one_rank_stops_every_rank_there(uninterrupted, tmp_path, at):
    """A SIGTERM noted on rank 1 alone at step `at` (AGGLOM_FAULT=signal:1:<at>, as its handler
    would note it). At 500, a restart step, LAMMPS has written that step's restart on every
    rank and no rank writes it again: write_restart is collective, and a rank alone in it
    once crossed rank 0's next collective (CI: a TypeError in finish). At 730 every rank
    writes it in finish."""
    ref_dir, ref = uninterrupted
    proc = subprocess.run(lmp_command("agglom.in", SCENE, 2), cwd=tmp_path, capture_output=True,
                          text=True, timeout=300, env=lmp_env(AGGLOM_FAULT=f"signal:1:{at}"))
    step, restart = assert_interrupted(tmp_path, proc.stdout + proc.stderr, "SIGTERM")
    assert step == at and proc.returncode == 143
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, resume=restart), np=2)
    assert (tmp_path / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()
    assert results_of(s, NOT_RESULTS) == results_of(ref, NOT_RESULTS)


def test_restarts_off_an_interrupt_still_writes_one(uninterrupted, tmp_path):
    """Without -var restart_every the interrupted run still leaves a restart to resume from."""
    ref_dir, ref = uninterrupted
    scene = {k: v for k, v in SCENE.items() if k != "restart_every"}
    rc, screen = signal_mid_run(lmp_command("agglom.in", scene), tmp_path, signal.SIGTERM)
    assert rc == 143
    step, restart = assert_interrupted(tmp_path, screen, "SIGTERM")
    assert sorted(p.name for p in tmp_path.glob("restart.agglom.*")) == sorted(restart_files(restart))
    _, s = run_lmp(tmp_path, "agglom.in", dict(scene, resume=restart))
    assert (tmp_path / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()


API = r"""
import json, sys
from lammps_agglom import Simulation, SimulationInterrupted
out = {}
try:
    Simulation(**json.loads(sys.argv[1])).run()
except KeyboardInterrupt as exc:
    import os
    out = dict(kind=type(exc).__name__, text=str(exc), step=exc.step, restart=exc.restart,
               status=exc.status, files=sorted(os.listdir(".")),
               summary=json.load(open("summary.json"))["interrupted"],
               handler=str(__import__("signal").getsignal(__import__("signal").SIGINT)))
json.dump(out, open("out.json", "w"))
"""


def test_simulation_raises_keyboard_interrupt_after_the_files(uninterrupted, tmp_path):
    ref_dir, ref = uninterrupted
    cmd = [sys.executable, "-c", API, json.dumps(SCENE)]
    rc, screen = signal_mid_run(cmd, tmp_path, signal.SIGINT)
    assert rc == 0, screen[-3000:]
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["kind"] == "SimulationInterrupted" and out["status"] == 130
    assert out["summary"] == "SIGINT" and out["restart"] == f"restart.agglom.{out['step']}"
    assert set(restart_files(out["restart"])) <= set(out["files"])
    assert out["text"].startswith(f"SIGINT: interrupted at step {out['step']}; resume with")
    assert "default_int_handler" in out["handler"]  # the caller's handler is back
    _, s = run_lmp(tmp_path, "agglom.in", dict(SCENE, resume=out["restart"]))
    assert (tmp_path / "history.csv").read_bytes() == (ref_dir / "history.csv").read_bytes()


SECOND = r"""
import os, signal, sys
from lammps_agglom.lammps import run as runs
from lammps_agglom.options import RunOptions
from lammps_agglom.scene import scene_of
o = RunOptions.of(Ns=200)
r = runs.begin(runs.Run(o, scene_of(o)))
r.install_signals()
os.kill(os.getpid(), signal.SIGINT)      # the first: noted, the run goes on
print(r.signal, signal.getsignal(signal.SIGINT) is signal.SIG_DFL, flush=True)
os.kill(os.getpid(), signal.SIGINT)      # the second: the default action, at once
print("not reached", flush=True)
"""


def test_a_second_signal_ends_the_process_at_once(tmp_path):
    proc = subprocess.run([sys.executable, "-c", SECOND], capture_output=True, text=True,
                          timeout=120, env=lmp_env(), cwd=tmp_path)
    assert proc.stdout.splitlines() == ["SIGINT True"], proc.stdout + proc.stderr
    assert proc.returncode == -signal.SIGINT
