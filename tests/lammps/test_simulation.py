"""The Python API's runs: Simulation runs inputs/agglom.in in this process and gives what
`lmp -in inputs/agglom.in` gives with the same -vars: the same summary (every key but
wall_seconds) and the same history, bytes for bytes; serially and under mpirun -np 2, several
runs one after another in one process, errors as exceptions that end cleanly."""
import json
import subprocess
import sys

import pytest

from helpers import GOLDEN, assert_recorded_summary, run_lmp
from lammps_agglom import launch

API = dict(Qo=5, Ns=400, seed=11, steps=2000)   # the README's example (golden scene "api")
NOT_RESULTS = {"wall_seconds", "ranks", "memory"}  # memory: the machine's

# Runs in a fresh interpreter (LAMMPS's PYTHON package executes the input's Python in
# __main__): the API scene, a run that fails in set-up (resume of a missing file), one that
# fails in the time loop (an exception on the last rank at step 5), then a small run.
SCRIPT = r"""
import json, os, sys
from mpi4py import MPI
from lammps_agglom import Simulation, SimulationError
out = dict(hook_before=sys.excepthook is sys.__excepthook__)
s = Simulation(workdir="api", **json.loads(sys.argv[1])).run()
try:
    Simulation(workdir="bad", Ns=200, Tmax=0.5, resume="restart.agglom.999").run()
except SimulationError as exc:
    out["error"] = str(exc)
os.environ["AGGLOM_FAULT"] = f"post_force:{MPI.COMM_WORLD.size - 1}:5"
try:
    Simulation(workdir="fault", Ns=200, Tmax=0.5).run()
except SimulationError as exc:
    out["fault"] = str(exc)
del os.environ["AGGLOM_FAULT"]
s2 = Simulation(workdir="small", Ns=200, Tmax=0.5).run()
out.update(summary=s, small=s2, hook_after=sys.excepthook is sys.__excepthook__)
if MPI.COMM_WORLD.rank == 0:
    json.dump(out, open("out.json", "w"))
"""

def _python_api(tmp_path, np=1):
    cmd = launch.mpirun([sys.executable, "-c", SCRIPT, json.dumps(API)], np)
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=launch.env())
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr
    return json.loads((tmp_path / "out.json").read_text()), proc.stdout


def _same_results(a, b):
    for key in set(a) | set(b):
        if key not in NOT_RESULTS:
            assert a[key] == b[key], (key, a.get(key), b.get(key))


@pytest.mark.lammps
@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_simulation_gives_what_lmp_gives(tmp_path, np_):
    out, stdout = _python_api(tmp_path, np_)
    (tmp_path / "lmp").mkdir()
    _, by_lmp = run_lmp(tmp_path / "lmp", "agglom.in", API, np=np_)
    _same_results(out["summary"], by_lmp)
    assert out["summary"]["ranks"] == np_
    recorded = json.loads((GOLDEN / "api.summary.json").read_text())
    assert_recorded_summary(out["summary"], recorded)
    history = (tmp_path / "api" / "history.csv").read_bytes()
    assert history == (tmp_path / "lmp" / "history.csv").read_bytes()
    assert history == (GOLDEN / "api.history.csv").read_bytes()
    assert json.loads((tmp_path / "api" / "summary.json").read_text()) == out["summary"]
    assert (tmp_path / "api" / "log.lammps").exists()
    # a failed run raises with the ERROR line's text, on every rank, and the next run runs
    assert out["error"].startswith("-var resume restart.agglom.999: no such file")
    assert stdout.count("ERROR: -var resume restart.agglom.999") == 1
    assert out["fault"] == "internal error RuntimeError: fault injected by AGGLOM_FAULT=" \
        f"post_force:{np_ - 1}:5"
    assert stdout.count("ERROR: internal error") == 1
    assert out["small"]["steps"] == 48 and out["small"]["impacts"] > 0
    # the excepthook is LAMMPS-run state: untouched before and after
    assert out["hook_before"] and out["hook_after"]
