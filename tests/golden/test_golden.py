"""The recorded outputs, byte for byte: every scene of tests/data/golden/scenes.txt (README.md
there says when and how each was recorded) must give the same history (byte-identical), the
same thermo values and the same summary at np 1 and np 2.

New summary keys and new keys in the summary's `scene` block are allowed; every recorded
key must keep its value. wall_seconds and ranks are not results."""
import json

import pytest

from helpers import ROOT, assert_recorded_summary

GOLDEN = ROOT / "tests" / "data" / "golden"
SCENES = [line.split() for line in (GOLDEN / "scenes.txt").read_text().splitlines() if line.strip()]
NOT_RESULTS = {"wall_seconds", "ranks"}

pytestmark = pytest.mark.lammps


def _vars(args):
    out = {}
    for k in range(0, len(args), 3):
        assert args[k] == "-var", args
        out[args[k + 1]] = args[k + 2]
    return out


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
@pytest.mark.parametrize("scene", SCENES, ids=[s[0] for s in SCENES])
def test_outputs_are_byte_identical_to_the_recorded_ones(lmp_run, scene, np_):
    name, variables = scene[0], _vars(scene[1:])
    _, summary = lmp_run("agglom.in", variables, np=np_)
    history = (lmp_run.dir / "history.csv").read_bytes()
    assert history == (GOLDEN / f"{name}.history.csv").read_bytes()
    want = json.loads((GOLDEN / f"{name}.summary.json").read_text())
    assert_recorded_summary(summary, want, NOT_RESULTS)
    got = _thermo((lmp_run.dir / "log.lammps").read_text())
    ref = _thermo((GOLDEN / f"{name}.thermo.txt").read_text())
    for col, values in ref.items():
        assert got[col] == values, col
