"""A non-editable install beside an existing LAMMPS, as the README's "Your own LAMMPS" route
takes it: `/usr/bin/python3 -m venv --system-site-packages` (Debian's lammps, mpi4py 3.1.4 and
OpenMPI in sight), then `pip install /path/to/lammps-agglom` (not -e) and OVITO for the
pictures. From a folder outside the checkout, `Simulation(Ns=300, steps=200).run()`,
`lammps-agglom run`, `stats` and `render` work, with Debian's mpi4py and lammps the ones
imported: pip added neither a second mpi4py nor MPICH.

Marked `pip` (a fresh venv, a pip install and the kernels compiled anew: 34 s on the
development machine, more where pip downloads): scripts/test-pip.sh runs it (--run-pip). The numba cache and pip's go to a temporary
folder, so that nothing of this venv stays in ~/.cache."""
import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from helpers import ROOT
from lammps_agglom import launch
from lammps_agglom.analysis.render import OVITO_PINS

pytestmark = pytest.mark.pip

SYSTEM_PY = "/usr/bin/python3"   # Debian's, with python3-lammps and python3-mpi4py
SYSTEM_SITE = "/usr/lib/python3/dist-packages"
SCENE = dict(Ns=300, steps=200)
NOT_RESULTS = {"wall_seconds", "memory"}  # memory: the machine's, not a result
# what a checkout holds besides the package's sources: not copied into the folder pip builds
NOT_SOURCES = shutil.ignore_patterns(".git", ".venv", ".pipvenv", "build", "runs", "*.egg-info",
                                     "__pycache__", ".pytest_cache")


def _system_lammps():
    """Why Debian's LAMMPS cannot be used here, or None."""
    if not os.path.exists(SYSTEM_PY):
        return f"no {SYSTEM_PY}"
    proc = subprocess.run([SYSTEM_PY, "-c", "import lammps, mpi4py, venv"], capture_output=True,
                          text=True, timeout=120)
    return None if proc.returncode == 0 else f"{SYSTEM_PY} lacks lammps, mpi4py or venv " \
        "(scripts/setup.sh installs them)"


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    """(venv, environment, work folder): the venv with the package installed from a copy of
    this checkout, and an environment without this checkout on the path."""
    why = _system_lammps()
    if why:
        pytest.skip(why)
    base = tmp_path_factory.mktemp("install")
    src, venv, work = base / "lammps-agglom", base / "venv", base / "work"
    shutil.copytree(ROOT, src, ignore=NOT_SOURCES)
    work.mkdir()
    env = launch.env(XDG_CACHE_HOME=str(base / "cache"))
    for name in ("PYTHONPATH", "VIRTUAL_ENV", "NUMBA_CACHE_DIR"):
        env.pop(name, None)
    py = venv / "bin" / "python"
    for cmd in ([SYSTEM_PY, "-m", "venv", "--system-site-packages", venv],
                [py, "-m", "pip", "install", "-q", src],
                [py, "-m", "pip", "install", "-q", "--no-deps", *OVITO_PINS]):
        proc = subprocess.run([str(c) for c in cmd], cwd=work, env=env, capture_output=True,
                              text=True, timeout=900)
        assert proc.returncode == 0, f"{cmd}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return venv, env, work


def _run(install, cmd, folder, timeout=600):
    venv, env, work = install
    (work / folder).mkdir(exist_ok=True)
    proc = subprocess.run([str(c) for c in cmd], cwd=work / folder, env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stdout + proc.stderr
    return proc, work / folder


IMPORTED = """
import json, sys
from lammps_agglom import Simulation
summary = Simulation(**json.loads(sys.argv[1])).run()
import lammps, lammps_agglom, mpi4py
json.dump(dict(summary=summary, package=lammps_agglom.__file__, mpi4py=mpi4py.__file__,
               mpi4py_version=mpi4py.__version__, lammps=lammps.__file__,
               inputs=lammps_agglom.lammps.backend.INPUTS.as_posix()), open("out.json", "w"))
"""


@pytest.fixture(scope="module")
def simulation(install):
    venv = install[0]
    _, d = _run(install, [venv / "bin" / "python", "-c", IMPORTED, json.dumps(SCENE)], "api")
    return json.loads((d / "out.json").read_text()), d


def test_simulation_runs_with_debians_lammps_and_mpi4py(install, simulation):
    out, d = simulation
    venv = install[0]
    assert out["package"].startswith(str(venv)) and not out["package"].startswith(str(ROOT))
    assert out["inputs"].startswith(str(venv))  # the installed input files, not the checkout's
    assert out["mpi4py"].startswith(SYSTEM_SITE) and out["mpi4py_version"].startswith("3.")
    assert out["lammps"].startswith(SYSTEM_SITE)
    assert not list(venv.glob("lib/python3*/site-packages/mpi4py*"))
    assert not list(venv.glob("lib/python3*/site-packages/mpich*"))
    assert out["summary"]["steps"] == SCENE["steps"] and out["summary"]["impacts"] > 0
    assert (d / "history.csv").exists() and (d / "log.lammps").exists()


def test_cli_run_stats_and_render_outside_the_checkout(install, simulation):
    venv = install[0]
    cli = venv / "bin" / "lammps-agglom"
    args = [a for k, v in SCENE.items() for a in ("-var", k, str(v))]
    _, d = _run(install, [cli, "run", *args, "-var", "dump_every", "50"], "cli")
    summary = json.loads((d / "summary.json").read_text())
    by_api, api_dir = simulation[0]["summary"], simulation[1]
    for key in set(summary) | set(by_api):
        if key not in NOT_RESULTS:
            assert summary[key] == by_api[key], key
    assert (d / "history.csv").read_bytes() == (api_dir / "history.csv").read_bytes()

    _run(install, [cli, "stats", d / "dump.agglom", "--csv", d / "stats.csv", "--plot",
                   d / "stats.png"], "cli")
    rows = (d / "stats.csv").read_text().splitlines()
    assert len(rows) == 1 + 5  # the header, frames at steps 0, 50, ..., 200
    for name in ("stats.png", "stats_sizes.png", "stats_largest.png", "stats_aggregates.csv"):
        assert (d / name).stat().st_size > 0, name

    _run(install, [cli, "render", d / "dump.agglom", "-o", d / "render.png", "--size", 96, 80],
         "cli")
    head = (d / "render.png").read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24]) == (96, 80)


def test_run_help_lists_every_var_without_a_checkout(install):
    from lammps_agglom.options import specs
    venv = install[0]
    proc, _ = _run(install, [venv / "bin" / "lammps-agglom", "run", "--help"], "help")
    for name, spec in specs().items():
        assert f"-var {name} (default " in proc.stdout, name
        assert spec.must() in " ".join(proc.stdout.split()), name
