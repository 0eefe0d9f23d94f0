"""The pip-only path: `lammps-agglom run` on the PyPI `lammps` wheel (22 Jul 2025, no PYTHON
package, so the engine is called back through fix external) gives the results that Debian's
`lmp -in inputs/agglom.in` (29 Sep 2021, fix python/move) recorded.

These tests run only in a venv made with pip alone (scripts/test-pip.sh makes one and runs
them with --run-pip); anywhere else they are skipped, with the reason. The last test runs the
same command in scripts/setup.sh's venv, where it runs inputs/agglom.in through fix
python/move. Which LAMMPS this is, is asked once, when the first of these tests runs."""
import functools
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import GOLDEN, assert_recorded_summary, restart_files, results_of, signal_mid_run
from lammps_agglom import launch

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.prefix) / "bin"
API = ["-var", "Qo", "5", "-var", "Ns", "400", "-var", "seed", "11", "-var", "steps", "2000"]
# time, layout, a perf counter, the machine; near_pairs (in `skipped`): the near-pair lists are
# made at other steps after a resume (docs/engine.md, Skips)
NOT_RESULTS = {"wall_seconds", "ranks", "candidate_rebuilds", "memory", "near_pairs",
               "islands"}

PROBE = ("from lammps_agglom.lammps.external import preload_mpi; preload_mpi(); import lammps; "
         "l = lammps.lammps(cmdargs=['-log', 'none', '-screen', 'none', '-nocite']); "
         "print(int('PYTHON' in l.installed_packages), l.version())")


@functools.lru_cache(maxsize=None)
def _probe():
    """("pip" | "python" | None, why not the pip path). Asked in a child process: a LAMMPS
    instance here would initialise MPI in pytest's own process."""
    if not (BIN / "lammps-agglom").exists():
        return None, f"no lammps-agglom in {BIN}: not a pip-path venv (scripts/test-pip.sh makes one)"
    try:
        out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                             timeout=60).stdout.split()
    except subprocess.TimeoutExpired:
        return None, "the LAMMPS python module hangs on start"
    if len(out) != 2:
        return None, "the LAMMPS python module does not start here (scripts/test-pip.sh makes a venv)"
    if out[0] == "1":
        return "python", (f"this LAMMPS ({out[1]}) has the PYTHON package: not the pip-only path "
                          "(scripts/test-pip.sh runs these tests in a venv made with pip alone)")
    return "pip", ""


@pytest.fixture
def pip_path():
    kind, why = _probe()
    if kind != "pip":
        pytest.skip(why)


@pytest.fixture
def python_path():
    if _probe()[0] != "python":
        pytest.skip("needs a LAMMPS with the PYTHON package (scripts/setup.sh's venv)")


def PIP(test):
    """A test of the pip-only path: marked `pip`, skipped elsewhere with the reason."""
    return pytest.mark.pip(pytest.mark.usefixtures("pip_path")(test))


def run(workdir, args, np=1, check=True, env=None):
    cmd = [str(BIN / "lammps-agglom"), "run", *args]
    if np > 1:
        cmd = [str(BIN / "mpiexec"), "-n", str(np)] + cmd
    env = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True, timeout=600,
                          env=env)
    if check:
        assert proc.returncode == 0, f"{' '.join(cmd)}: {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-2000:]}"
    return proc


def thermo(text):
    """{column: [values]} of a log's first thermo block (LAMMPS 2025 indents its header)."""
    lines = [line.strip() for line in text.splitlines()]
    start = next(k for k, line in enumerate(lines) if line.startswith("Step "))
    cols, rows = lines[start].split(), []
    for line in lines[start + 1:]:
        if line.startswith("Loop time") or not line:
            break
        rows.append(line.split())
    return {c: [r[k] for r in rows if len(r) == len(cols)] for k, c in enumerate(cols)}


def assert_same_as_recorded(workdir, name):
    assert (workdir / "history.csv").read_bytes() == (GOLDEN / f"{name}.history.csv").read_bytes()
    got = json.loads((workdir / "summary.json").read_text())
    want = json.loads((GOLDEN / f"{name}.summary.json").read_text())
    assert_recorded_summary(got, want, NOT_RESULTS)
    assert thermo((workdir / "log.lammps").read_text()) == thermo(
        (GOLDEN / f"{name}.thermo.txt").read_text())


@PIP
@pytest.mark.parametrize("np_", [1, 2])
def test_api_scene_gives_debians_history_and_summary(tmp_path, np_):
    """The issue's scene, recorded by Debian's lmp (tests/data/golden/api.*), at np 1 and 2."""
    run(tmp_path, API, np=np_)
    assert_same_as_recorded(tmp_path, "api")
    assert json.loads((tmp_path / "summary.json").read_text())["ranks"] == np_


# sha256 of dump files written by Debian's `lmp -in inputs/agglom.in` (LAMMPS 29Sep2021,
# fix python/move) with these -vars: each frame at step n holds x(n), as there.
DEBIAN_DUMPS = {
    # ends at the step limit; frames every 50 steps
    "steps": (API[:-1] + ["200", "-var", "dump_every", "50"],
              "77d19ae134dc2bbe7fbf0729401ba29200e750032a75f7d19d3cde7ee4ad0bfc"),
    # the energy test (-var Qk) stops it at step 269, between two frames: the final state
    # ends the dump (write_dump after the run)
    "energy": (API[:-3] + ["-var", "Qk", "0.07", "-var", "dump_every", "50"],
               "0cf57c4fd4f4cc65f882ba840d0520d855841ee322380fda5d8dce15777fd134"),
}


@PIP
@pytest.mark.parametrize("case", list(DEBIAN_DUMPS))
def test_dump_is_debians_byte_for_byte(tmp_path, case):
    args, sha = DEBIAN_DUMPS[case]
    run(tmp_path, args)
    assert hashlib.sha256((tmp_path / "dump.agglom").read_bytes()).hexdigest() == sha


@PIP
def test_the_decomposed_run_on_this_path_gives_debians_files(tmp_path):
    """AGGLOM_DECOMPOSED=1 at np 2 through fix external's callback (its flight after the
    contacts of the step before): the recorded history, summary and thermo block of the
    issue's scene, and Debian's dump, with no table of every sphere at any point."""
    env = {"AGGLOM_DECOMPOSED": "1"}
    run(tmp_path, API, np=2, env=env)
    assert_same_as_recorded(tmp_path, "api")
    assert json.loads((tmp_path / "summary.json").read_text())["decomposed"]["set_up"] == \
        "own atoms"
    dumps = tmp_path / "dumps"
    dumps.mkdir()
    args, sha = DEBIAN_DUMPS["energy"]
    run(dumps, args, np=2, env=env)
    assert hashlib.sha256((dumps / "dump.agglom").read_bytes()).hexdigest() == sha


@PIP
def test_resume_continues_bit_for_bit(tmp_path):
    """Restart files of this path hold x(n+1) (the callback has flown ahead when LAMMPS writes
    them); a run resumed from one rewrites x from the rigid state and ends as the whole run."""
    scene = ["-var", "Qo", "10", "-var", "Qh", "100", "-var", "Ns", "200", "-var", "seed", "7",
             "-var", "steps", "300", "-var", "thermo_every", "50", "-var", "restart_every", "100"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    whole.mkdir()
    part.mkdir()
    run(whole, scene)
    for name in restart_files("restart.agglom.200"):
        (part / name).write_bytes((whole / name).read_bytes())
    run(part, scene + ["-var", "resume", "restart.agglom.200"])
    assert (part / "history.csv").read_bytes() == (whole / "history.csv").read_bytes()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (whole, part))
    assert a["adhesions"] > 0 and a["bonds_broken"] > 0  # a scene with merges and splits
    assert results_of(a, NOT_RESULTS) == results_of(b, NOT_RESULTS)


INTERRUPTED = ["-var", "Ns", "3000", "-var", "Tmax", "200", "-var", "Qk", "1e-12", "-var",
               "restart_every", "500"]  # docs/reliability.md's interrupt scene


@PIP
@pytest.mark.parametrize("np_", [1, 2])
def test_interrupted_run_resumes_to_the_uninterrupted_history(tmp_path, np_):
    """Ctrl-C (SIGINT; MPICH's mpiexec passes it on to the ranks) stops the run at the end of
    a step, writes its restart there and exits 130; resumed, it gives the uninterrupted run's
    history byte for byte. It was: a KeyboardInterrupt inside the fix external callback,
    ignored, the run went on and exited 0 with other results."""
    whole, part = tmp_path / "whole", tmp_path / "part"
    whole.mkdir()
    part.mkdir()
    run(whole, INTERRUPTED)
    cmd = [str(BIN / "lammps-agglom"), "run", *INTERRUPTED]
    if np_ > 1:
        cmd = [str(BIN / "mpiexec"), "-n", str(np_)] + cmd
    rc, screen = signal_mid_run(cmd, part, signal.SIGINT, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert rc == 130, screen[-3000:]
    lines = [l for l in screen.splitlines() if "interrupted at step" in l]
    assert len(lines) == 1 and "Traceback" not in screen and "Exception ignored" not in screen
    restart = lines[0].split("-var resume ")[1].split()[0]
    # LAMMPS's warning about time integration is expected here, and said so just before it
    at = screen.splitlines().index("WARNING: No fixes with time integration, atoms won't move")
    assert screen.splitlines()[at - 1].startswith("agglom: fix external's callback moves the atoms")
    run(part, INTERRUPTED + ["-var", "resume", restart], np=np_)
    assert (part / "history.csv").read_bytes() == (whole / "history.csv").read_bytes()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (whole, part))
    assert results_of(a, NOT_RESULTS) == results_of(b, NOT_RESULTS)


@PIP
@pytest.mark.parametrize("np_", [1, 2])
def test_bad_var_stops_with_one_error_line(tmp_path, np_):
    """As with lmp: one ERROR line (LAMMPS 2025's print refuses the ' of V'_min), status 1;
    a repeated -var too (argparse took the last value, lmp takes the first)."""
    for args, message in ((["-var", "Qo", "-1"],
                           "ERROR: -var Qo -1.0 is invalid: it must be > 0 (V_o = Qo * V'_min)"),
                          (["-var", "Qo", "5", "-var", "Qo", "6"],
                           "ERROR: -var Qo is given twice (5 and 6): LAMMPS would take the first "
                           "value and lammps-agglom run the last; give each -var once")):
        proc = run(tmp_path, args, np=np_, check=False)
        out = proc.stdout + proc.stderr
        assert proc.returncode != 0
        assert [line for line in out.splitlines() if line.startswith("ERROR")] == [message]
        assert "Traceback" not in out


@PIP
def test_python_callback_is_refused_without_the_python_package(tmp_path):
    proc = run(tmp_path, ["--callback", "python"], check=False)
    errors = [line for line in proc.stdout.splitlines() if line.startswith("ERROR")]
    assert proc.returncode == 1
    assert len(errors) == 1 and errors[0].startswith(
        "ERROR: --callback python needs LAMMPS's PYTHON package"), errors


@pytest.mark.lammps
@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_cli_runs_agglom_in_where_python_exists(tmp_path, np_, python_path):
    """The other path of the same command: inputs/agglom.in in-process (fix python/move)."""
    cmd = launch.mpirun([BIN / "lammps-agglom", "run", *API], np_)
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                          env=launch.env(), stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert_same_as_recorded(tmp_path, "api")


def test_collecting_these_tests_starts_no_lammps():
    """Which LAMMPS this is, is asked only when a test needs it: importing this module (what
    pytest's collection does) starts no LAMMPS process."""
    code = ("import importlib.util, sys; sys.path.insert(0, sys.argv[2]); "
            "spec = importlib.util.spec_from_file_location('pip_path', sys.argv[1]); "
            "mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod); "
            "print(mod._probe.cache_info().currsize)")
    proc = subprocess.run([sys.executable, "-c", code, __file__, str(ROOT / "tests")],
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.strip() == "0", proc.stdout + proc.stderr
