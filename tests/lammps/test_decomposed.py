"""The decomposed engine checked in LAMMPS runs (AGGLOM_CHECK_DECOMPOSED=1; engine/decomposed.py,
lammps/check_ranks.py; issue 19, stage 1): under mpirun each rank carries only its own
rank's tables (its LAMMPS atoms and ghosts, every body's record) through LAMMPS's own
decomposition, migration and neighbor lists, flies them, finds its touching pairs and
resolves every step through them; at each step every row it holds, the bound on the distance
moved, the touching pairs, the impacts and the image-flag changes must be the replicated
tables', bit for bit, or the run stops with one ERROR line. The check reads only: the run's
outputs stay the recorded ones, byte for byte."""
import json

import pytest

from lammps_agglom.engine.decomposed import DECOMPOSED_ENV

from helpers import GOLDEN, assert_recorded_summary, golden_scenes

SCENES = golden_scenes()

pytestmark = [pytest.mark.lammps, pytest.mark.mpi]


@pytest.mark.parametrize("name,np_", [("qh6", 4), ("default", 2), ("restructure_step", 2)])
def test_the_decomposed_engine_reproduces_the_replicated_run(lmp_run, monkeypatch, name, np_):
    """qh6 at np 4 grows a giant that spans every rank; restructure_step is a reading (every
    body held whole in the sets)."""
    monkeypatch.setenv(DECOMPOSED_ENV, "1")
    _, s = lmp_run("agglom.in", SCENES[name], np=np_)
    assert (lmp_run.dir / "history.csv").read_bytes() == \
        (GOLDEN / f"{name}.history.csv").read_bytes()
    want = json.loads((GOLDEN / f"{name}.summary.json").read_text())
    assert_recorded_summary(s, want, {"wall_seconds", "ranks"})
    d = s["decomposed_check"]
    assert d["steps"] == s["steps"]  # every step checked
    # a step whose islands are each wholly one rank's makes no set: no try
    assert 0 < d["resolved_steps"] and 0 < d["tries"]
    # rows came from other ranks at reneighbourings (ghosts, migrated atoms), and went to them
    assert d["ghosts_taken"] > 0 and d["rows_asked_by_others"] > 0
    assert d["rows_max"] < s["scene"]["N_s"]  # no rank held every sphere
    assert d["packed_bytes"] > 0
    # the totals as printed (every rank's live slots added on rank 0 in slot order) are the
    # replicated ones bit for bit at every step with impacts; the exact totals differ from them
    # by the slot-order sum's round-off only
    assert d["slot_order_totals_checked"] > d["steps"] // 2
    assert 0.0 <= d["ke_rel_diff_max"] < 1e-12 and 0.0 <= d["mass_rel_diff_max"] < 1e-12


def test_a_difference_stops_the_run_with_one_error_line(lmp_run, monkeypatch):
    """One velocity of rank 1's decomposed tables changed by one ulp at step 40 (the test
    hook): the check finds it at that step and the run ends with its ERROR line."""
    monkeypatch.setenv(DECOMPOSED_ENV, "1")
    monkeypatch.setenv("AGGLOM_FAULT", "decomposed:1:40")
    proc, _ = lmp_run("agglom.in", SCENES["default"], np=2, check=False)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("ERROR")]
    assert len(lines) == 1, proc.stdout[-3000:]
    # it names what differs: the velocity, or where a merge's rounding absorbed the ulp, the
    # exact totals kept up to date (their set's terms before the step held it)
    assert "decomposed check at step 40" in lines[0], lines[0]
    assert " V" in lines[0] or "exact totals kept up to date" in lines[0], lines[0]
    assert "Traceback" not in proc.stdout + proc.stderr
