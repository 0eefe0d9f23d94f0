"""The checks agglom_setup makes before the box exists (docs/reliability.md section 3,
"Checked before the box exists"): every case stops with exactly the one ERROR line its row
of CASES gives (the catalogue in the docs shows each, test_the_catalogue_shows_every_case), no
traceback, no hang (timeout) at np 2 (the output-path cases also serially), and leaves the
files already in the folder byte for byte (an existing history.csv is not truncated when the
summary path is bad). Plus the library-level checks without LAMMPS."""
import json
import os
import shutil
import subprocess
import types
import zlib

import pytest

from helpers import ROOT, doc_catalogue, matches, one_error_line, restart_files, run_lmp

SMALL = dict(Ns=200, Tmax=0.5)
RESTART = "restart.agglom.20"
_OPEN = "give a file in a writable folder"
_LOCKED = ("wait for it to end, or give this run files of its own (another folder, or other "
           "-var history, summary, dump_file and -log)")
_SAME = "one would overwrite the other; give each output its own file, e.g."
_MEMORY = ("of the run's 2 rank(s) here, each 450 MB and 0.696 kB a sphere, and 0.72 kB an atom "
           "shared out over the ranks) and this machine has … GB available (MemAvailable); give "
           "at most about … spheres here, fewer ranks on this node, or a machine with more "
           "memory")
_SIDECAR = "resume from an earlier restart (or one written by this version)"

# id: (input, -vars: a dict, or (name, value) pairs where a name repeats, the ERROR line);
# `…` stands for text that depends on the machine (memory, process ids, times)
CASES = {
    "history_unwritable": ("agglom.in", dict(history="/nonexistent/dir/h.csv"),
        "ERROR: -var history /nonexistent/dir/h.csv cannot be written: /nonexistent/dir/h.csv: "
        f"its folder /nonexistent/dir does not exist; {_OPEN} (e.g. -var history h.csv)"),
    "summary_unwritable": ("agglom.in", dict(summary="/nonexistent/dir/s.json"),
        "ERROR: -var summary /nonexistent/dir/s.json cannot be written: /nonexistent/dir/s.json:"
        f" its folder /nonexistent/dir does not exist; {_OPEN} (e.g. -var summary s.json)"),
    "dump_unwritable": ("agglom.in", dict(dump_file="/nonexistent/dir/d.agglom", dump_every=10),
        "ERROR: -var dump_file /nonexistent/dir/d.agglom cannot be written: "
        "/nonexistent/dir/d.agglom: its folder /nonexistent/dir does not exist; "
        f"{_OPEN} (e.g. -var dump_file d.agglom)"),
    "dump_file_is_a_folder": ("agglom.in", dict(dump_file="out", dump_every=10),
        f"ERROR: -var dump_file out cannot be written: out: it is a folder; {_OPEN} "
        "(e.g. -var dump_file out/dump.agglom)"),
    "dump_file_blank": ("agglom.in", dict(dump_file="my dump.agglom", dump_every=10),
        "ERROR: -var dump_file 'my dump.agglom' is invalid: it must be a file name without "
        "blanks, quotes or any of $ & # * % (LAMMPS's commands split or expand them); rename "
        "it, e.g. my_dump.agglom"),
    "dump_every_infinite": ("agglom.in", dict(dump_every="inf"),
        "ERROR: -var dump_every inf is invalid: it must be an integer >= 0 (0 = no dump)"),
    "Qo_infinite": ("agglom.in", dict(Qo="inf"),
        "ERROR: -var Qo inf is invalid: it must be finite and > 0 (V_o = Qo * V'_min)"),
    "radius_ratio_against_L": ("agglom.in", dict(radius_ratio=4),
        "ERROR: -var radius_ratio 4.0 is invalid with -var L 0.002 and -var Ns 200: the largest "
        "radius r * radius_ratio^(2/3) = 0.000313 m must be below L/9 = 0.000222 m, i.e. "
        "radius_ratio <= 2.4 here; lower radius_ratio, or raise L or Ns"),
    "radius_ratio_against_Ns": ("agglom.in", dict(radius_ratio=100),
        "ERROR: -var radius_ratio 100.0 is invalid with -var Ns 200: it must satisfy "
        "radius_ratio^3 <= Ns - 1 = 199, or the heaviest sphere may outweigh all the others "
        "and equal speeds V_o cannot sum to zero momentum; raise Ns or lower radius_ratio"),
    "unknown_var": ("agglom.in", dict(Tmx=0.001),
        "ERROR: -var Tmx is unknown: no option has that name; did you mean -var Tmax? (an "
        "input that takes -vars of its own names them in variable agglom_own_vars: "
        "inputs/README.md)"),
    "repeated_var": ("agglom.in", [("Qo", 5), ("Qo", 6)],
        "ERROR: -var Qo is given twice (5 and 6): LAMMPS would take the first value and "
        "lammps-agglom run the last; give each -var once"),
    "memory_Ns": ("agglom.in", dict(Ns=2000000000),
        f"ERROR: -var Ns 2000000000 needs about … GB of memory on this node (2 {_MEMORY}"),
    "box_too_dilute": ("agglom.in", dict(Qv=1e-9),
        "ERROR: -var Qv 1e-09 with -var Ns 200 makes a box of 4.77e+10 neighbor bins (one "
        "neighbor cutoff wide; their number grows as Ns / Qv), over LAMMPS's limit of "
        "2147483647; give -var Qv 2.2e-08 or more, or at most about 9 spheres"),
    "memory_chain_N": ("chain_impact.in", dict(N="1e8"),
        f"ERROR: -var N 100000000 needs about … GB of memory on this node (2 {_MEMORY}"),
    "history_is_summary": ("agglom.in", dict(history="x.csv", summary="x.csv"),
        f"ERROR: -var history x.csv and -var summary x.csv are the same file x.csv: {_SAME} "
        "-var summary summary.json"),
    "dump_is_history": ("agglom.in", dict(dump_file="history.csv", dump_every=10),
        "ERROR: -var history history.csv and -var dump_file history.csv are the same file "
        f"history.csv: {_SAME} -var dump_file dump.agglom"),
    "dump_is_summary": ("agglom.in", dict(dump_file="summary.json", dump_every=10),
        "ERROR: -var summary summary.json and -var dump_file summary.json are the same file "
        f"summary.json: {_SAME} -var dump_file dump.agglom"),
    "dump_json_is_summary": ("agglom.in", dict(dump_file="summary", dump_every=10),
        "ERROR: -var summary summary.json and the dump's scene file summary.json (-var "
        f"dump_file summary) are the same file summary.json: {_SAME} -var dump_file dump.agglom"),
    "summary_is_log": ("agglom.in", dict(summary="log.lammps"),
        "ERROR: -var summary log.lammps and LAMMPS's log file log.lammps (-log log.lammps) are "
        f"the same file log.lammps: {_SAME} -var summary summary.json"),
    "history_named_like_restarts": ("agglom.in", dict(history="restart.agglom.5"),
        "ERROR: -var history restart.agglom.5 is named like the restart files "
        "restart.agglom.<step> (and their .json, .bodies and .part) that a run writes in this "
        "folder with -var restart_every and at an interrupt; give another name, e.g. -var "
        "history history.csv"),
    "another_run_writes_here": ("agglom.in", {},
        "ERROR: history.csv is being written by another run: process … on … since … (lmp -in "
        f"other.in); {_LOCKED}"),
    "sidecar_lacks_key": ("agglom.in", dict(resume=RESTART),
        f"ERROR: -var resume {RESTART}: sidecar {RESTART}.json lacks the key 'bytes'; {_SIDECAR}"),
    "sidecar_wrong_type": ("agglom.in", dict(resume=RESTART),
        f"ERROR: -var resume {RESTART}: sidecar {RESTART}.json has a wrong 'history': int '12', "
        f"expected str; {_SIDECAR}"),
    "sidecar_old_format": ("agglom.in", dict(resume=RESTART),
        f"ERROR: -var resume {RESTART}: sidecar {RESTART}.json has format 'lammps-agglom "
        "restart sidecar 1', and this version reads 'lammps-agglom restart sidecar 4'; "
        f"{_SIDECAR}"),
    "resume_newer_lammps": ("agglom.in", dict(resume=RESTART),
        f"ERROR: -var resume {RESTART} was written by LAMMPS 22 Jul 2025, newer than this "
        "LAMMPS (29 Sep 2021), which cannot read its restart files; resume it with the LAMMPS "
        "that wrote it (lammps-agglom run in the pip path's venv, for instance)"),
    "resume_past_Tmax": ("agglom.in", dict(resume=RESTART, Tmax=0.1),
        f"ERROR: -var resume {RESTART} is at step 20, already at or past this run's limit of 10 "
        "steps (-var Tmax 0.1, -var steps 100000000): nothing would run and the summary and "
        "history would be overwritten; give a larger -var Tmax or -var steps to continue it"),
    "resume_other_dump_every": ("agglom.in", dict(resume=RESTART, dump_every=20),
        f"ERROR: -var resume {RESTART} continues a dump written every 10 steps, and -var "
        "dump_every is 20: give -var dump_every 10, or a new -var dump_file to start a fresh "
        "dump"),
}
SERIAL_TOO = ("summary_unwritable", "history_is_summary", "another_run_writes_here")
# checked without a LAMMPS launch of their own (the same code path as a launched case)
LIBRARY_CASES = {
    "unknown_var_far": ("agglom.in", dict(zzz=1),
        "ERROR: -var zzz is unknown: no option has that name; inputs/README.md lists them (an "
        "input that takes -vars of its own names them in variable agglom_own_vars: "
        "inputs/README.md)"),
    "dump_file_star": ("agglom.in", dict(dump_file="dump.*", dump_every=10),
        "ERROR: -var dump_file 'dump.*' is invalid: it must be a file name without blanks, "
        "quotes or any of $ & # * % (LAMMPS's commands split or expand them); rename it, e.g. "
        "dump._"),
}


@pytest.fixture(scope="module")
def restart_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("restart2")
    run_lmp(d, "agglom.in", dict(SMALL, restart_every=20, dump_every=10), timeout=120)
    assert all((d / f).exists() for f in restart_files(RESTART))
    return d


def prepare(case, tmp_path, restart_dir):
    """The folder of a case: what an earlier run left, and the case's bad file. Returns what
    must be undone after the run (another run's lock), or None."""
    for name in ("summary.json", "history.csv", "dump.agglom"):
        (tmp_path / name).write_text(f'{{"earlier": "{name}"}}\n')
    if case == "dump_file_is_a_folder":
        (tmp_path / "out").mkdir()
    if case == "another_run_writes_here":
        # this test process is the other run, alive: it holds the folder's history.csv
        from lammps_agglom.lammps import lock
        held, err = lock.acquire([str(tmp_path / "history.csv")], "lmp -in other.in")
        assert err is None
        return held
    if case.startswith(("sidecar_", "resume_")):
        for f in restart_files(RESTART)[::2]:  # the restart and its bodies file
            shutil.copy(restart_dir / f, tmp_path / f)
        shutil.copy(restart_dir / "dump.agglom", tmp_path / "dump.agglom")
        side = json.loads((restart_dir / f"{RESTART}.json").read_text())
        if case == "sidecar_lacks_key":
            del side["bytes"]
        elif case == "sidecar_wrong_type":
            side["history"] = 12
        elif case == "sidecar_old_format":
            side["format"] = "lammps-agglom restart sidecar 1"
        elif case == "resume_newer_lammps":
            # the header of a restart the pip path's LAMMPS writes; size and CRC recorded anew
            data = (tmp_path / RESTART).read_bytes().replace(b"29 Sep 2021", b"22 Jul 2025", 1)
            (tmp_path / RESTART).write_bytes(data)
            side.update(bytes=len(data), crc32=zlib.crc32(data))
        (tmp_path / f"{RESTART}.json").write_text(json.dumps(side))
    return None


@pytest.mark.lammps
@pytest.mark.mpi
@pytest.mark.parametrize("case,np_", [(c, 2) for c in CASES] + [(c, 1) for c in SERIAL_TOO])
def test_a_setup_check_stops_with_one_error_line(case, np_, tmp_path, restart_dir):
    input_name, variables, message = CASES[case]
    held = prepare(case, tmp_path, restart_dir)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()
              if p.is_file() and p.name != ".lammps-agglom.lock"}  # the other run's lock
    pairs = (dict(SMALL, **variables) if isinstance(variables, dict) else
             [(k, v) for k, v in SMALL.items() if k not in dict(variables)] + variables)
    try:
        proc, _ = run_lmp(tmp_path, input_name, pairs, np=np_, timeout=60, check=False)
    finally:
        if held is not None:
            held.release()
    line, out = one_error_line(proc)
    assert matches(line, message), f"\n{line}\n{message}"
    for name, content in before.items():
        assert (tmp_path / name).read_bytes() == content, f"{name} was changed"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".agglom-probe")]
    assert not (tmp_path / ".lammps-agglom.lock").exists()  # a refused run holds no lock
    log = tmp_path / "log.lammps"
    assert not log.exists() or not log.read_text().count("Step "), "a run started"


def test_the_catalogue_shows_every_case():
    shown = doc_catalogue()
    for case, (_, _, message) in {**CASES, **LIBRARY_CASES}.items():
        assert shown.get(case) == message, f"docs/reliability.md's row of {case}:\n{message}"


# ----------------------------------------------------------------- without LAMMPS
def test_unknown_vars_of_the_command_line_and_an_inputs_own(tmp_path):
    from lammps_agglom.lammps.checks import unknown_vars
    own = tmp_path / "own.in"
    own.write_text('variable window index 3\nvariable agglom_own_vars string "tag"\n'
                   "include ${agglom_root}/inputs/agglom.in\n")
    base = ["lmp", "-in", str(own), "-var", "Qo", "5", "-var", "window", "9", "-var",
            "agglom_root", "/x", "-var", "tag", "a"]
    assert unknown_vars(base) is None
    msg = unknown_vars(base + ["-v", "Qoo", "9"])
    assert msg.startswith("-var Qoo is unknown: no option has that name; did you mean -var Qo?")
    assert unknown_vars(["lmp", "-var", "Tmx", "1", "2"]).startswith("-var Tmx is unknown")


def test_catalogued_messages_of_the_library_checks():
    """The catalogue's rows that need no LAMMPS launch of their own (the same code path as
    the launched cases of their class)."""
    from lammps_agglom.lammps.checks import unknown_vars
    from lammps_agglom.options import OptionError, RunOptions
    assert "ERROR: " + unknown_vars(["lmp", "-var", "zzz", "1"]) == \
        LIBRARY_CASES["unknown_var_far"][2]
    with pytest.raises(OptionError) as exc:
        RunOptions.of(dump_file="dump.*", dump_every=10)
    assert "ERROR: " + str(exc.value) == LIBRARY_CASES["dump_file_star"][2]


def test_memory_estimate_refuses_what_does_not_fit():
    """Every rank on the node counts: its base and replicated tables, and the node's share of
    LAMMPS's per-atom storage. Ns 1e7 at np 2 was estimated 16.6 GB, passed on a machine with
    20 GB free, and the kernel killed a rank at 12.3 GB; the estimate became 42.7 GB, and since
    the tables shrank and the records left the atoms it is 22 GB, fitted to measured runs with
    room for the pages later events touch (lammps/checks.py); the largest Ns that fits is
    named."""
    from lammps_agglom.lammps import checks
    from lammps_agglom.options import RunOptions
    opts = RunOptions.of(Ns=10 ** 7)
    assert checks.memory_needed(10 ** 7, 12, 2, 2) == \
        2 * (checks.BASE_BYTES + 10 ** 7 * (checks.SPHERE_BYTES + 12 * checks.BOND_BYTES)) + \
        10 ** 7 * checks.ATOM_BYTES
    msg = checks.too_much_memory(opts, 10 ** 7, ranks_here=2, ranks=2, available=20e9)
    assert msg.startswith("-var Ns 10000000 needs about 22 GB of memory on this node (2 of "
                          "the run's 2 rank(s) here"), msg
    fit = int(msg.split("give at most about ")[1].split()[0])
    assert checks.memory_needed(fit, 12, 2, 2) <= 20e9 < checks.memory_needed(fit + 1, 12, 2, 2)
    assert checks.too_much_memory(RunOptions.of(Ns=fit), fit, 2, 2, available=20e9) is None
    # two nodes of one rank each hold half of LAMMPS's atoms each, all of the tables
    assert checks.memory_needed(10 ** 7, 12, 1, 2) < checks.memory_needed(10 ** 7, 12, 1, 1)
    # a dilute box: LAMMPS's bins dominate, and the message says so and names Qv
    dilute = RunOptions.of(Ns=1000, Qv=1e-6)
    msg = checks.too_much_memory(dilute, 1000, 1, 1, available=4e9, bins=1.9e9)
    assert "and 19 GB for LAMMPS's 1.9e+09 neighbor and sort bins of the box at -var Qv 1e-06)" \
        in msg and "spheres here, a larger -var Qv, fewer ranks" in msg, msg


@pytest.mark.lammps
@pytest.mark.parametrize("variables,np_", [
    pytest.param(dict(Ns=300000, steps=2, restart_every=2), 2, marks=pytest.mark.mpi),
    (dict(Ns=1000, Qv=1e-5, steps=2), 1)])
def test_memory_estimate_holds_for_a_run(tmp_path, variables, np_):
    """The summary's `memory`: the estimate against the sum of the largest resident sizes
    the ranks reached, set-up (packing, create_atoms) and a restart included. The packing grid
    was (L / 2 a)^3 cells of 64 slots in every rank, uncounted: 1.3 kB a sphere at Qv 0.2, and
    6.6 GB at Qv 1e-5 (where LAMMPS's bins of the dilute box now take 1.5 GB, counted)."""
    _, s = run_lmp(tmp_path, "agglom.in", variables, np=np_, timeout=300)
    mem = s["memory"]
    assert 0 < mem["peak_bytes"] <= mem["estimate_bytes"], mem


def test_run_sh_refuses_a_bad_rank_count_before_any_set_up(tmp_path):
    for bad in ("abc", "0", "-2", "2x"):
        proc = subprocess.run([str(ROOT / "scripts" / "run.sh")], capture_output=True,
                              text=True, timeout=60, env=dict(os.environ, AGGLOM_NP=bad,
                                                              AGGLOM_RUN_DIR=str(tmp_path)))
        assert proc.returncode == 2 and proc.stdout == ""
        assert proc.stderr.splitlines() == [
            f"ERROR: AGGLOM_NP={bad} is invalid: it must be an integer >= 1 (the MPI ranks of "
            "the run); e.g. AGGLOM_NP=2 ./scripts/run.sh"]
    assert not list(tmp_path.iterdir())


def test_sidecar_schema_names_the_key():
    from lammps_agglom.formats import SIDECAR_FORMAT
    from lammps_agglom.lammps.restart import SIDECAR_SCHEMA, schema_error
    side = {k: (t[0]() if t[0] is not type(None) else None) for k, t in SIDECAR_SCHEMA.items()}
    side["format"] = SIDECAR_FORMAT
    assert schema_error(side) is None
    for key in SIDECAR_SCHEMA:
        if key != "format":
            assert schema_error({k: v for k, v in side.items() if k != key}) == \
                f"lacks the key {key!r}"
    assert schema_error(dict(side, step=1.5)).startswith("has a wrong 'step': float")
    assert schema_error(dict(side, step=True)).startswith("has a wrong 'step': bool")
    assert schema_error([]) == "is not a JSON object"


def test_file_names_lammps_cannot_take_are_refused_with_a_fix():
    from lammps_agglom.options import OptionError, RunOptions
    for bad in ("a b.csv", "h$x.csv", "d#.csv", "x'y", "s%.json", ""):
        with pytest.raises(OptionError, match="-var history .* is invalid: it must be a file "
                                              "name without blanks"):
            RunOptions.of(history=bad)
    assert RunOptions.of(history="runs/a-b_1.csv").history == "runs/a-b_1.csv"


def _fake_run(**opts):
    from lammps_agglom.options import RunOptions
    o = RunOptions.of(**dict(dict(Ns=200), **opts))
    return types.SimpleNamespace(opts=o, nsteps=48, step0=0, max_size=2, committed=[])


def test_end_lines_explain_the_dimers_of_the_literal_scene_only():
    from lammps_agglom.lammps.output import _shown, end_lines
    out = dict(steps=48, T=0.5092, ke_ratio=-3.45e-16, impacts=326, Q_a=0.24, Q_b=0.01,
               aggregates=176, largest_aggregates=[2, 2, 1])
    lines = end_lines(_fake_run(), out)
    assert lines[0].startswith("agglom: done in 48 steps, T = 0.5092, KE/KE0 = 0, ")
    assert lines[1] == ("agglom: reached T = 0.5092 (stopped by -var Tmax); Q_a = 0.24, "
                        "Q_b = 0.01; 176 aggregates, the largest 2 2 1 spheres")
    assert lines[2] == f"agglom: files in {os.getcwd()}: summary summary.json; history history.csv"
    assert "-var stress_factor 0.22 shows the paper's trends" in lines[3]
    assert len(end_lines(_fake_run(stress_factor=0.22), out)) == 3
    big = _fake_run()
    big.max_size = 3
    assert len(end_lines(big, out)) == 3
    assert _shown(-3.45e-16) == 0.0 and _shown(-0.5) == -0.5 and out["ke_ratio"] < 0
