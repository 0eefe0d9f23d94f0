"""The examples' reference logs, in the LAMMPS examples' manner: the default scene run again
and its thermo output compared with inputs/log.29Sep21.agglom.default, within tolerances.

The run is deterministic on one machine and bit-identical across rank counts, but another
machine's libm or compiler may change the last bits of a step and with them, impacts later,
the sequence of events: hence tolerances on the end state rather than equality."""
import pytest

from helpers import ROOT


def thermo_rows(text):
    """{step: {column: value}} from the last thermo block of a LAMMPS log."""
    lines = text.splitlines()
    start = max(k for k, l in enumerate(lines) if l.split()[:1] == ["Step"])
    cols = lines[start].split()
    rows = {}
    for l in lines[start + 1:]:
        parts = l.split()
        if len(parts) != len(cols) or not parts[0].isdigit():
            break
        rows[int(parts[0])] = dict(zip(cols, map(float, parts)))
    return rows


@pytest.mark.lammps
def test_default_scene_matches_reference_log(lmp_run):
    proc, s = lmp_run("agglom.in")
    ref = thermo_rows((ROOT / "inputs/log.29Sep21.agglom.default").read_text())
    new = thermo_rows((lmp_run.dir / "log.lammps").read_text())
    assert len(ref) > 5 and len(new) > 5
    last_ref, last_new = ref[max(ref)], new[max(new)]
    assert last_new["Step"] == pytest.approx(last_ref["Step"], rel=0.02)
    assert last_new["v_impacts"] == pytest.approx(last_ref["v_impacts"], rel=0.03)
    assert last_new["v_KE"] == pytest.approx(last_ref["v_KE"], rel=0.05)
    for step in sorted(set(ref) & set(new)):
        assert abs(new[step]["v_Qa"] - ref[step]["v_Qa"]) <= 0.02, step
        assert abs(new[step]["v_Qb"] - ref[step]["v_Qb"]) <= 0.01, step
    # the summary agrees with the log's last row
    assert s["impacts"] == last_new["v_impacts"] and s["steps"] == last_new["Step"]
