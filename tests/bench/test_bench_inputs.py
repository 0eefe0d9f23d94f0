"""The benchmarks' own LAMMPS inputs still run (their figures live in docs/, never here):
bench/baseline.in, and bench/late.in with its three runs (the engine to step S, the engine's
late window, plain LAMMPS from the state the engine left). No time is measured."""
import json
import re
import subprocess

import pytest

from helpers import ROOT
from lammps_agglom import launch



def run_bench_input(tmp_path, name, **variables):
    cmd = launch.lmp(ROOT / "bench" / name, variables, extra=("-var", "agglom_root", ROOT))
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=launch.env())
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-1000:]
    return re.findall(r"Loop time of [0-9.eE+-]+ on \d+ procs for (\d+) steps", proc.stdout)


@pytest.mark.lammps
def test_baseline_input_runs_the_same_atoms_without_the_engine(tmp_path):
    assert run_bench_input(tmp_path, "baseline.in", Ns=200, steps=20) == ["20"]
    assert not (tmp_path / "summary.json").exists()  # no engine, no summary


@pytest.mark.lammps
def test_late_input_runs_engine_then_plain_lammps_from_its_state(tmp_path):
    loops = run_bench_input(tmp_path, "late.in", Ns=200, steps=30, window=10, Tmax=1e9)
    assert loops == ["30", "10", "10"]
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["steps"] == 40 and s["impacts"] > 0  # the engine ran both of its runs


@pytest.mark.lammps
def test_callbacks_bench_wraps_every_step_of_both_callbacks(tmp_path):
    """bench/callbacks.py times the fix's two callbacks in-process: it must see each of the
    run's steps once in each (a wrapper the input did not pick up would see none)."""
    import sys
    sys.path.insert(0, str(ROOT / "bench"))
    import callbacks
    got = callbacks.measure(ROOT, 200, 2 * callbacks.WINDOW, [("Tmax", "1e9")], tmp_path)
    assert got["steps"] == 2 * callbacks.WINDOW and got["impacts"] > 0
    assert all(got[k] > 0 for k in ("early_fly", "early_post_force", "late_fly",
                                    "late_post_force"))


@pytest.mark.lammps
@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_setup_input_runs_the_set_up_alone_and_prints_each_ranks_peak(tmp_path, np_):
    """bench/setup.in (bench/memory.py): the scene is made, no step is run, and rank 0 prints
    one line with a peak per rank, the line bench/memory.py reads."""
    cmd = launch.lmp(ROOT / "bench" / "setup.in", dict(Ns=200), np_)
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=launch.env())
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-1000:]
    lines = re.findall(r"agglom-bench: set-up peaks ([0-9 ]+)", proc.stdout)
    assert len(lines) == 1 and len(lines[0].split()) == np_
    assert "Loop time" not in proc.stdout
