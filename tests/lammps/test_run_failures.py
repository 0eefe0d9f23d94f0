"""Failures after the checks of set-up (docs/reliability.md section 3, "During the run"): a
state that goes non-finite, a full disk, a read-only run folder for Simulation, a dump torn
before a resume. Each ends with one ERROR line (or, for the torn dump, one line saying what
was cut), no traceback and no hang at np 2, and keeps what was written."""
import json
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

from helpers import doc_catalogue, lmp_command, lmp_env, matches, one_error_line, run_lmp

pytestmark = pytest.mark.lammps
SMALL = dict(Ns=200, Tmax=0.5)
DISK_FULL = ("the disk is full (No space left on device); free space on that disk or write to "
             "another: the files written so far are kept, and a run that wrote restarts "
             "continues from its last one (-var resume)")
_NAN = ("went non-finite (nan) at step 5: the run cannot go on; the likely option is -var Qo 8 "
        "(default 4); its files hold the steps before")
# case: the ERROR line (docs/reliability.md section 3, "During the run", shows each)
MESSAGES = {
    "nonfinite_positions": f"ERROR: the positions {_NAN}",
    "nonfinite_kinetic_energy": f"ERROR: the kinetic energy {_NAN}",
    "disk_full_history": f"ERROR: cannot write /dev/full (-var history): {DISK_FULL}",
    "disk_full_summary": f"ERROR: cannot write /dev/full (-var summary): {DISK_FULL}",
    "disk_fills": f"ERROR: cannot write restart.agglom.… (-var restart_every): {DISK_FULL}",
    "read_only_folder": "ERROR: the run folder … cannot hold LAMMPS's log log.lammps: it is not "
                        "writable (…); run in a writable folder (workdir=)",
}


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_a_state_gone_non_finite_stops_the_run_with_one_line(tmp_path, np_):
    """AGGLOM_FAULT=nan makes a speed NaN at step 5: the run stops there, before LAMMPS sees
    a NaN coordinate (its "Non-numeric atom coords" would abort every rank), names the
    quantity and the likely option, and keeps the history of steps 0 to 4."""
    env = lmp_env(AGGLOM_FAULT="nan:0:5")
    cmd = lmp_command("agglom.in", dict(SMALL, Qo=8, thermo_every=1), np_)
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=60, env=env)
    line, out = one_error_line(proc)
    assert proc.returncode == 1
    # the flight's finding, at any rank count: the rank that owns the sphere finds its
    # position, and the ranks agree on it before they resolve the step's contacts
    assert line == MESSAGES["nonfinite_positions"]
    assert "Non-numeric" not in out
    steps = [int(r.split(",")[0]) for r in (tmp_path / "history.csv").read_text().splitlines()[1:]]
    assert steps == [0, 1, 2, 3, 4]
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize("option,np_", [("history", 1),
                                        pytest.param("summary", 2, marks=pytest.mark.mpi)])
def test_a_full_disk_names_the_file(tmp_path, option, np_):
    """/dev/full fails every write with ENOSPC: the history at its header (before the first
    step), the summary at the end, where the history written so far is kept whole."""
    proc, _ = run_lmp(tmp_path, "agglom.in", dict(SMALL, **{option: "/dev/full"}), np=np_,
                      timeout=60, check=False)
    line, _ = one_error_line(proc)
    assert line == MESSAGES[f"disk_full_{option}"]
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)  # written in place, never replaced
    if option == "summary":
        rows = (tmp_path / "history.csv").read_text().splitlines()
        assert int(rows[-1].split(",")[0]) == 48 and len(rows) == 50


def _mount_tmpfs(path, size):
    path.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       check=True, capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        pytest.skip("cannot mount a small tmpfs here (needs root)")


def test_a_disk_that_fills_during_the_run(tmp_path):
    """A 400 kB file system that the restarts fill: one line naming the file that did not
    fit; the restarts committed before it stay resumable, no half-written file stays."""
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "400k")
    try:
        proc, _ = run_lmp(disk, "agglom.in", dict(Ns=200, Tmax=5, restart_every=50),
                          timeout=120, check=False)
        line, _ = one_error_line(proc)
        assert matches(line, MESSAGES["disk_fills"]), line
        names = sorted(p.name for p in disk.iterdir())
        assert not [n for n in names if ".tmp" in n or n.endswith(".part")], names
        sides = [n for n in names if n.endswith(".json")]
        assert sides and all(n[:-5] in names for n in sides)
        for side in sides:
            got = json.loads((disk / side).read_text())
            assert (disk / side[:-5]).stat().st_size == got["bytes"]
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True, timeout=30)


READ_ONLY = r"""
import json, sys
from lammps_agglom import Simulation, SimulationError
out = {}
try:
    Simulation(workdir=sys.argv[1], Ns=200, Tmax=0.5).run()
except SimulationError as exc:
    out["error"] = str(exc)
out["next"] = Simulation(workdir="next", Ns=200, Tmax=0.5, screen=False).run()["steps"]
json.dump(out, open("out.json", "w"))
"""


def _read_only_folder(tmp_path):
    """A folder this process cannot write in: chmod 555, or (root ignores modes) /proc."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        (d / "probe").write_text("")
    except OSError:
        return d
    (d / "probe").unlink()
    return "/proc/self/fdinfo"


def test_simulation_refuses_a_read_only_folder_before_lammps_starts(tmp_path):
    """LAMMPS's own "Cannot open logfile" ended the interpreter (MPI_Abort); now run() raises
    SimulationError naming the folder, and the process goes on to the next run, whose
    screen=False keeps LAMMPS's screen output off stdout."""
    ro = _read_only_folder(tmp_path)
    proc = subprocess.run([sys.executable, "-c", READ_ONLY, str(ro)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, env=lmp_env())
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["error"].startswith("the run folder ") and \
        "cannot hold LAMMPS's log log.lammps" in out["error"] and \
        out["error"].endswith("; run in a writable folder (workdir=)"), out["error"]
    assert out["next"] == 48
    assert proc.stdout == ""  # the failed run printed nothing, the quiet one nothing either
    assert (tmp_path / "next" / "summary.json").exists()


def test_the_command_line_refuses_a_read_only_folder(tmp_path):
    ro = _read_only_folder(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "lammps_agglom.cli", "run", "-var", "Ns", "200"],
                          cwd=ro, capture_output=True, text=True, timeout=300, env=lmp_env())
    line, _ = one_error_line(proc)
    assert proc.returncode == 1
    assert matches(line, MESSAGES["read_only_folder"]), line


def test_a_dump_torn_before_the_restart_is_cut_on_resume(tmp_path):
    """A dump cut (head -c) in the middle of its frame of step 400, the run
    resumed from restart.agglom.600. The dump is cut after its last whole frame (380) and
    said so in one line; the resumed frames follow, and the analysis reads all of them."""
    from lammps_agglom.analysis import dump_frames
    scene = dict(Ns=200, Qo=10, Qh=100, seed=7, Tmax=9, dump_every=20, restart_every=200)
    _, ref = run_lmp(tmp_path, "agglom.in", scene)
    data = (tmp_path / "dump.agglom").read_bytes()
    at = data.index(b"ITEM: TIMESTEP\n400\n")
    (tmp_path / "dump.agglom").write_bytes(data[:at + 3000])
    proc, s = run_lmp(tmp_path, "agglom.in", dict(scene, resume="restart.agglom.600"))
    cut = [l for l in proc.stdout.splitlines() if "cut after" in l]
    assert cut == ["agglom: resume: dump.agglom cut after its frame of step 380, its last "
                   "complete frame up to the restart step 600 (removed a torn frame (step "
                   "400)); the resumed run appends from step 600"], proc.stdout[-2000:]
    frames = dump_frames(tmp_path / "dump.agglom")  # a tear would raise here
    want = list(range(0, 400, 20)) + list(range(600, ref["steps"] + 1, 20)) + [ref["steps"]]
    assert [f[0] for f in frames] == want
    assert s["impacts"] == ref["impacts"]
    assert all(np.array_equal(f[1]["id"], np.arange(1, 201)) for f in frames)


def test_the_catalogue_shows_every_case():
    shown = doc_catalogue()
    for case, message in MESSAGES.items():
        assert shown.get(case) == message, f"docs/reliability.md's row of {case}:\n{message}"
