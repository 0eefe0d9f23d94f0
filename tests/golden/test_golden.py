"""The recorded outputs, byte for byte: every scene of tests/data/golden/scenes.txt (README.md
there says when and how each was recorded) must give the same history (byte-identical), the
same thermo values and the same summary at np 1 and np 2.

New summary keys and new keys in the summary's `scene` block are allowed; every recorded
key must keep its value. wall_seconds and ranks are not results."""
import json

import pytest

from helpers import GOLDEN, assert_recorded_summary, golden_scenes

SCENES = golden_scenes()
NOT_RESULTS = {"wall_seconds", "ranks"}

pytestmark = pytest.mark.lammps


def _thermo(text):
    """{column: [values as printed]} of the first thermo block of a LAMMPS log."""
    lines = text.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("Step "))
    cols = lines[start].split()
    rows = []
    for line in lines[start + 1:]:
        if line.startswith("Loop time") or not line.strip():
            break
        rows.append(line.split())
    return {c: [r[k] for r in rows if len(r) == len(cols)] for k, c in enumerate(cols)}


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
@pytest.mark.parametrize("name", list(SCENES))
def test_outputs_are_byte_identical_to_the_recorded_ones(lmp_run, name, np_):
    variables = SCENES[name]
    _, summary = lmp_run("agglom.in", variables, np=np_)
    history = (lmp_run.dir / "history.csv").read_bytes()
    assert history == (GOLDEN / f"{name}.history.csv").read_bytes()
    want = json.loads((GOLDEN / f"{name}.summary.json").read_text())
    assert_recorded_summary(summary, want, NOT_RESULTS)
    got = _thermo((lmp_run.dir / "log.lammps").read_text())
    ref = _thermo((GOLDEN / f"{name}.thermo.txt").read_text())
    for col, values in ref.items():
        assert got[col] == values, col
