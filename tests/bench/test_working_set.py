"""bench/working_set.py: a LAMMPS run resolved through working sets (engine/working.py) writes
the history of the same run resolved as always, byte for byte, on a scene whose giant is held
in part (WorkingSet.whole_up_to) and needed whole by some tries. No time is asserted."""
import json
import sys

import pytest

from helpers import ROOT


@pytest.mark.lammps
def test_a_run_through_working_sets_writes_the_same_history(tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    import working_set
    from lammps_agglom.engine.working import WHOLE_UP_TO
    out = tmp_path / "ws.json"
    working_set.main(["--size", "10000", "--steps", "500", "--var", "Qh", "6", "--rep", "1",
                      "--json", str(out)])  # exits 1 when the histories differ
    got = json.loads(out.read_text())
    assert got["identical"]
    late = got["windows"][-1]
    assert late["largest"] > 10 * WHOLE_UP_TO  # a giant, held in part
    assert late["held"] < late["largest"]
    assert any(w["tries"] > 1.0 for w in got["windows"])  # some tries needed a body whole
    assert sum(got["stops"].values()) > 0  # and were counted by the event that stopped them
    # written back: the rows logged, a sphere's and a slot's at most for each sphere held
    assert any(w["written"] > 0 for w in got["windows"])
    assert all(w["written"] <= 2 * w["held"] for w in got["windows"])
