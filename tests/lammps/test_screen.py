"""The screen of a run (inputs/README.md, "The screen"): with stdout a file, every
thermo row parses and each line of ours is whole; progress lines sit beside the thermo rows
and change neither them nor the history; the run ends with its readable summary; the summary
and the dump sidecar record every option of the run. And failures outside the time loop:
AgglomFix.init (np 2, and in-process), -var max_bonds 1."""
import json
import os
import re
import subprocess

import pytest

from helpers import INPUTS, run_lmp
from lammps_agglom import launch

pytestmark = pytest.mark.lammps
VARS = dict(Ns=200, Tmax=0.5, thermo_every=10, dump_every=20)
NUM = r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
PROGRESS = re.compile(rf"agglom: progress step \d+ of \d+ \({NUM} %\), wall {NUM} s elapsed, "
                      rf"about {NUM} s left$")


def _lmp_to_file(workdir, variables, np_, env):
    cmd = launch.lmp(INPUTS / "agglom.in", variables, np_)
    with open(workdir / "screen.txt", "w") as fh:
        proc = subprocess.run(cmd, cwd=workdir, stdout=fh, stderr=subprocess.STDOUT,
                              env=launch.env(**env),
                              timeout=120)
    assert proc.returncode == 0, (workdir / "screen.txt").read_text()[-3000:]
    return (workdir / "screen.txt").read_text().splitlines()


def _thermo_rows(lines):
    start = next(i for i, l in enumerate(lines) if l.startswith("Step v_T"))
    end = next(i for i, l in enumerate(lines) if l.startswith("Loop time"))
    return lines[start + 1:end]


@pytest.mark.mpi
def test_screen_lines_whole_progress_beside_thermo_and_the_end_summary(tmp_path):
    a, b = tmp_path / "progress", tmp_path / "quiet"
    a.mkdir(), b.mkdir()
    screen = _lmp_to_file(a, VARS, 2, dict(AGGLOM_PROGRESS_SECONDS="0"))
    quiet = _lmp_to_file(b, VARS, 1, dict(AGGLOM_PROGRESS_SECONDS="1e9"))
    rows, progress = [], []
    for line in _thermo_rows(screen):
        if line.startswith("agglom: progress"):
            assert PROGRESS.match(line), line
            progress.append(line)
        else:
            fields = line.split()
            assert len(fields) == 7 and all(re.fullmatch(NUM, f) for f in fields), line
            rows.append(line)
    assert len(progress) >= 3
    assert rows == _thermo_rows(quiet)  # the columns and values are the same
    assert not any(l.startswith("agglom: progress") for l in quiet)
    assert (a / "history.csv").read_bytes() == (b / "history.csv").read_bytes()
    for lines in (screen, quiet):
        ours = [l for l in lines if "agglom:" in l]
        assert all(l.startswith("agglom: ") for l in ours), ours  # never inside a row
    tail = [l for l in screen if l.startswith("agglom: ")
            and not l.startswith("agglom: progress")][-4:]
    assert re.match(r"agglom: done in 48 steps, T = 0\.5092, KE/KE0 = ", tail[0]), tail
    assert re.match(rf"agglom: reached T = 0\.5092 \(stopped by -var Tmax\); Q_a = {NUM}, "
                    rf"Q_b = {NUM}; \d+ aggregates, the largest( \d+)+ spheres$", tail[1]), tail
    assert tail[2] == (f"agglom: files in {a}: summary summary.json; history history.csv; "
                       "dump dump.agglom (+ dump.agglom.json)")
    assert tail[3].startswith("agglom: note: no aggregate grew past 2 spheres") and \
        "-var stress_factor 0.22" in tail[3]

    # the scene block records every option of the run (options.RunOptions.recorded)
    from lammps_agglom.options import RunOptions
    summary = json.loads((a / "summary.json").read_text())
    meta = json.loads((a / "dump.agglom.json").read_text())
    keys = [k for _, k in RunOptions.of(Ns=200).recorded()] + ["r_min", "r_max"]
    for block in (summary["scene"], meta):
        assert set(keys) <= set(block), set(keys) - set(block)
        assert block["r_min"] <= block["r"] <= block["r_max"]
        assert block["Tmax"] == 0.5 and block["max_bonds"] == 12 and block["A_f"] == 0.6
    assert {k: v for k, v in summary["scene"].items() if k in meta} == \
        {k: v for k, v in meta.items() if k in summary["scene"]}


@pytest.mark.mpi
def test_init_failure_on_one_rank_stops_every_rank_with_one_error_line(tmp_path):
    env_before = os.environ.get("AGGLOM_FAULT")
    os.environ["AGGLOM_FAULT"] = "init:1:0"
    try:
        proc, _ = run_lmp(tmp_path, "agglom.in", dict(Ns=200, Tmax=0.5), np=2, timeout=60,
                          check=False)
    finally:
        if env_before is None:
            del os.environ["AGGLOM_FAULT"]
        else:
            os.environ["AGGLOM_FAULT"] = env_before
    out = proc.stdout + proc.stderr
    errors = [l for l in out.splitlines() if "ERROR" in l]
    assert proc.returncode != 0
    assert errors == ["ERROR: internal error RuntimeError: fault injected by "
                      "AGGLOM_FAULT=init:1:0"], out[-3000:]
    assert "Traceback" not in out and not (tmp_path / "summary.json").exists()


def test_init_failure_in_process_raises_and_the_next_run_runs(tmp_path, monkeypatch):
    from lammps_agglom import Simulation, SimulationError
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("AGGLOM_FAULT", "init:0:0")
    with pytest.raises(SimulationError, match="fault injected by AGGLOM_FAULT=init:0:0"):
        Simulation(workdir=tmp_path / "a", Ns=200, Tmax=0.1).run()
    monkeypatch.delenv("AGGLOM_FAULT")
    assert Simulation(workdir=tmp_path / "b", Ns=200, Tmax=0.1).run()["steps"] == 10


@pytest.mark.mpi
def test_max_bonds_1_runs_to_the_engines_own_limit(tmp_path):
    """The one-column bond array reaches the engine (it once failed with a numba typing
    error); Ns 200 makes a sphere need a second bond at step 1, which the engine refuses
    with its one ERROR line."""
    proc, _ = run_lmp(tmp_path, "agglom.in", dict(Ns=200, Tmax=0.5, max_bonds=1), np=2,
                      timeout=60, check=False)
    out = proc.stdout + proc.stderr
    errors = [l for l in out.splitlines() if "ERROR" in l]
    assert errors == ["ERROR: a sphere reached -var max_bonds 1 bonds; raise -var max_bonds "
                      "(polydisperse scenes need more)"], out[-3000:]
    assert "Traceback" not in out and "TypingError" not in out
    assert len((tmp_path / "history.csv").read_text().splitlines()) >= 2
