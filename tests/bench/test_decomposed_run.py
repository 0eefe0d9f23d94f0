"""bench/decomposed_run.py: the decomposed run at np 2 writes the replicated run's history at
np 1 and np 2, byte for byte (it exits 1 otherwise), and reports its figures. No time is
asserted."""
import json
import sys

import pytest

from helpers import ROOT


@pytest.mark.lammps
@pytest.mark.mpi
def test_the_decomposed_run_writes_the_replicated_history(tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    import decomposed_run
    out = tmp_path / "d.json"
    assert decomposed_run.main(["--size", "1000", "--steps", "200", "--rep", "1", "--var", "Qh",
                                "6", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["identical"] and set(got["seconds"]) == {m[0] for m in decomposed_run.MODES}
    assert 0 < got["decomposed"]["rows_max"] < 1000
