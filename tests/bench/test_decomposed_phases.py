"""bench/decomposed_phases.py: the phase timers, installed from outside the package, time
every phase it names on every rank of a decomposed run, and a phase is never shorter than
the ones it calls. No time is asserted against a figure."""
import json
import sys

import pytest

from helpers import ROOT


@pytest.mark.lammps
@pytest.mark.mpi
def test_every_phase_is_timed_on_every_rank(tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    import decomposed_phases
    out = tmp_path / "p.json"
    assert decomposed_phases.main(["--size", "1000", "--steps", "40", "--var", "Qh", "6",
                                   "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert sorted(got["ms_per_step"]) == ["0", "1"]
    labels = [label for label, _, _ in decomposed_phases.PHASES]
    for rank in got["ms_per_step"].values():
        assert set(rank) == set(labels)  # every wrapper was called
        assert rank["post_force"] >= rank["  step"] >= rank["    resolve_by_islands"]
        assert rank["    resolve_by_islands"] >= rank["      at home"]
