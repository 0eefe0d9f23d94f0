"""Issue 13's second round of bad input (docs/reliability.md section 3, "Checked before the
box exists"): every case stops with exactly the one ERROR line that the catalogue's table
gives (read from docs/reliability.md, so that the docs and the code cannot drift apart), no
traceback, no hang (timeout) at np 2 (the output-path cases also serially), and leaves the
files already in the folder byte for byte (an existing history.csv is not truncated when the
summary path is bad). Plus the library-level checks without LAMMPS."""
import json
import os
import re
import shutil
import types
from pathlib import Path

import pytest

from helpers import ROOT, one_error_line, run_lmp

SMALL = dict(Ns=200, Tmax=0.5)
RESTART = "restart.agglom.20"
DOC = ROOT / "docs" / "reliability.md"

# id: (input, -vars); the message is the catalogue's (docs/reliability.md), where `…` stands
# for text that depends on the machine (memory)
CASES = {
    "history_unwritable": ("agglom.in", dict(history="/nonexistent/dir/h.csv")),
    "summary_unwritable": ("agglom.in", dict(summary="/nonexistent/dir/s.json")),
    "dump_unwritable": ("agglom.in", dict(dump_file="/nonexistent/dir/d.agglom", dump_every=10)),
    "dump_file_is_a_folder": ("agglom.in", dict(dump_file="out", dump_every=10)),
    "dump_file_blank": ("agglom.in", dict(dump_file="my dump.agglom", dump_every=10)),
    "dump_every_infinite": ("agglom.in", dict(dump_every="inf")),
    "Qo_infinite": ("agglom.in", dict(Qo="inf")),
    "radius_ratio_against_L": ("agglom.in", dict(radius_ratio=4)),
    "radius_ratio_against_Ns": ("agglom.in", dict(radius_ratio=100)),
    "unknown_var": ("agglom.in", dict(Tmx=0.001)),
    "memory_Ns": ("agglom.in", dict(Ns=2000000000)),
    "memory_chain_N": ("chain_impact.in", dict(N="1e8")),
    "sidecar_lacks_key": ("agglom.in", dict(resume=RESTART)),
    "sidecar_wrong_type": ("agglom.in", dict(resume=RESTART)),
    "sidecar_old_format": ("agglom.in", dict(resume=RESTART)),
    "resume_past_Tmax": ("agglom.in", dict(resume=RESTART, Tmax=0.1)),
    "resume_other_dump_every": ("agglom.in", dict(resume=RESTART, dump_every=20)),
}
SERIAL_TOO = ("summary_unwritable",)


def catalogue():
    """{case: message} of the tables of docs/reliability.md section 3."""
    out = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\| (\w+) \| .* \| \d \| `(ERROR: .*)` \|$", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def matches(line, message):
    pieces = message.split("…")
    if len(pieces) == 1:
        return line == message
    pos = 0
    for k, piece in enumerate(pieces):
        at = line.find(piece, pos)
        if at < 0 or (k == 0 and at != 0):
            return False
        pos = at + len(piece)
    return pieces[-1] == "" or line.endswith(pieces[-1])


@pytest.fixture(scope="module")
def restart_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("restart2")
    run_lmp(d, "agglom.in", dict(SMALL, restart_every=20, dump_every=10), timeout=120)
    assert (d / RESTART).exists() and (d / f"{RESTART}.json").exists()
    return d


def prepare(case, tmp_path, restart_dir):
    for name in ("summary.json", "history.csv", "dump.agglom"):
        (tmp_path / name).write_text(f'{{"earlier": "{name}"}}\n')
    if case == "dump_file_is_a_folder":
        (tmp_path / "out").mkdir()
    if case.startswith(("sidecar_", "resume_")):
        shutil.copy(restart_dir / RESTART, tmp_path / RESTART)
        shutil.copy(restart_dir / "dump.agglom", tmp_path / "dump.agglom")
        side = json.loads((restart_dir / f"{RESTART}.json").read_text())
        if case == "sidecar_lacks_key":
            del side["bytes"]
        elif case == "sidecar_wrong_type":
            side["history"] = 12
        elif case == "sidecar_old_format":
            side["format"] = "lammps-agglom restart sidecar 1"
        (tmp_path / f"{RESTART}.json").write_text(json.dumps(side))


@pytest.mark.lammps
@pytest.mark.mpi
@pytest.mark.parametrize("case,np_", [(c, 2) for c in CASES] + [(c, 1) for c in SERIAL_TOO])
def test_round2_bad_input_one_catalogued_error_line(case, np_, tmp_path, restart_dir):
    message = catalogue().get(case)
    assert message, f"{case} is not in docs/reliability.md's catalogue"
    input_name, variables = CASES[case]
    prepare(case, tmp_path, restart_dir)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    proc, _ = run_lmp(tmp_path, input_name, dict(SMALL, **variables), np=np_, timeout=60,
                      check=False)
    line, out = one_error_line(proc)
    assert matches(line, message), f"\n{line}\n{message}"
    for name, content in before.items():
        assert (tmp_path / name).read_bytes() == content, f"{name} was changed"
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".agglom-probe")]
    log = tmp_path / "log.lammps"
    assert not log.exists() or not log.read_text().count("Step "), "a run started"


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
    cat = catalogue()
    assert "ERROR: " + unknown_vars(["lmp", "-var", "zzz", "1"]) == cat["unknown_var_far"]
    with pytest.raises(OptionError) as exc:
        RunOptions.of(dump_file="dump.*", dump_every=10)
    assert "ERROR: " + str(exc.value) == cat["dump_file_star"]


def test_memory_estimate_refuses_what_does_not_fit():
    from lammps_agglom.lammps import checks
    from lammps_agglom.options import RunOptions
    opts = RunOptions.of(Ns=1000)
    assert checks.too_much_memory(opts, 1000, available=8e9) is None
    msg = checks.too_much_memory(opts, 10 ** 8, ranks_here=2, available=8e9)
    assert msg.startswith("-var Ns 1000 needs about 159 GB of memory")
    assert "x 2 rank(s) on this node" in msg and "8 GB available (MemAvailable)" in msg
    assert checks.memory_needed(10 ** 6, 12, 2) == 2 * (checks.BASE_BYTES + 10 ** 6 * 792)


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
