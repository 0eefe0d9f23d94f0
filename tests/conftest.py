"""Shared fixtures: running lmp on an input in a temporary folder, serial or under mpirun."""
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INPUTS = ROOT / "inputs"
HAVE_LMP = shutil.which("lmp") is not None
HAVE_MPI = shutil.which("mpirun") is not None


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    skip_slow = pytest.mark.skip(reason="slow: run with --run-slow")
    skip_lmp = pytest.mark.skip(reason="lmp not found: run scripts/setup.sh")
    skip_mpi = pytest.mark.skip(reason="mpirun not found")
    for item in items:
        if "slow" in item.keywords and not config.getoption("--run-slow"):
            item.add_marker(skip_slow)
        if "lammps" in item.keywords and not HAVE_LMP:
            item.add_marker(skip_lmp)
        if "mpi" in item.keywords and not HAVE_MPI:
            item.add_marker(skip_mpi)


def run_lmp(workdir, input_name, variables=None, np=1, timeout=600, check=True):
    """Run lmp -in inputs/<input_name> in workdir; returns (CompletedProcess, summary or None)."""
    cmd = ["lmp", "-in", str(INPUTS / input_name), "-log", "log.lammps"]
    for k, v in (variables or {}).items():
        cmd += ["-var", k, str(v)]
    if np > 1:
        cmd = ["mpirun", "-np", str(np), "--oversubscribe"] + cmd
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=timeout,
                          env=env)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}")
    summary = Path(workdir, (variables or {}).get("summary", "summary.json"))
    return proc, (json.loads(summary.read_text()) if summary.exists() else None)


@pytest.fixture
def lmp_run(tmp_path):
    def _run(input_name="agglom.in", variables=None, np=1, **kw):
        return run_lmp(tmp_path, input_name, variables, np, **kw)
    _run.dir = tmp_path
    return _run
