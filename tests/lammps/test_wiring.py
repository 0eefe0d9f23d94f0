"""The one LAMMPS wiring (lammps_agglom/lammps/wiring.py): the input files hold its commands
(inputs/ and the package's copy, lammps_agglom/inputs/, are the same files), the benchmark and
test inputs share its blocks, and the fix external path issues the same commands. No LAMMPS."""
import pytest

from helpers import ROOT
from lammps_agglom.lammps import wiring
from lammps_agglom.lammps.backend import EXTERNAL, INPUTS, PYTHON, input_file

INPUT_FILES = [("volume", "agglom.in"), ("chain", "chain_impact.in")]
REWRITE = "python -m lammps_agglom.lammps.wiring --write rewrites it"


@pytest.mark.parametrize("scene,name", INPUT_FILES)
def test_input_files_hold_the_wiring(scene, name):
    assert input_file(PYTHON, scene) == INPUTS / name
    for path in (ROOT / "inputs" / name, INPUTS / name):
        text = path.read_text()
        head = wiring.head_of(text)
        assert text == head + wiring.input_body(scene), f"{path} differs: {REWRITE}"
        for line in head.splitlines():  # before the wiring: only the -var defaults
            words = line.split()
            assert not words or words[0].startswith("#") or words[0:3:2] == ["variable", "index"]


@pytest.mark.parametrize("scene,name", INPUT_FILES)
def test_installed_inputs_are_the_top_level_files(scene, name):
    assert (INPUTS / name).read_bytes() == (ROOT / "inputs" / name).read_bytes()


def test_bench_and_test_inputs_share_the_wiring_blocks():
    baseline = (ROOT / "bench" / "baseline.in").read_text()
    for block in (wiring.BOX, wiring.python_functions(), "\n".join(wiring.NEW_BOX),
                  wiring.per_atom_fixes("12"), wiring.NEIGHBOR):
        assert block in baseline, block
    assert wiring.per_atom_fixes() in (ROOT / "tests" / "inputs" / "read_data.in").read_text()
    assert wiring.per_atom_fixes("12") in (ROOT / "tests" / "inputs" / "user_atomic.in").read_text()
    # the set-up alone: bench/memory.py's and tests/lammps/test_create_scene.py's inputs
    for path in (ROOT / "bench" / "setup.in", ROOT / "tests" / "inputs" / "scene_dump.in"):
        text = path.read_text()
        for block in (wiring.BOX, "\n".join(wiring.NEW_BOX), wiring.per_atom_fixes()):
            assert block in text, (path, block)


def _lines(text):
    return [line for line in text.splitlines() if line and not line.startswith("#")]


@pytest.mark.parametrize("scene", ["volume", "chain"])
def test_fix_external_issues_the_inputs_commands(scene):
    """The external backend: one line per command, the layer's steps in order, and the
    commands of the box, the per-atom storage, the neighbor list and the thermo columns as
    the input file has them."""
    ext = list(wiring.commands(scene, EXTERNAL))
    assert [c for c in ext if isinstance(c, wiring.Hook)] == \
        ["setup", "scene", "callback", "fix", "finish"]
    assert all("\n" not in c for c in ext)
    body = wiring.input_body(scene)
    for block in (wiring.BOX, wiring.per_atom_fixes(), wiring.NEIGHBOR, wiring.PAIRS):
        for line in _lines(block):
            assert line in ext and line in body, line
    thermo = [c for c in ext if c.startswith(("thermo", "fix             agglom_stop"))]
    assert thermo and all(c in body for c in thermo)
    assert ext.index("run             ${agglom_nsteps}" + (" upto" if scene == "volume" else "")) \
        < ext.index("finish")
