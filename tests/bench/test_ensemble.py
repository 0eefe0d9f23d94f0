"""The physics as an ensemble (bench/ensemble.py): the engine's means over 16 seeds of Q_a, Q_b,
the largest aggregate and the impacts, at T = 10 and at the end, for -var Qh 6, -var
stress_factor 0.22 and the literal scene at N_s = 3000, against the ensembles recorded before
merges and splits were rebuilt from records: Welch's t within the seed-to-seed scatter. Against
the same seeds (bench/results/ensemble-e06a882.json) the two ensembles start from the same
scenes and part only as round-off grows, so that comparison is lenient; against 16 other seeds
(ensemble-e06a882-seeds101.json) they are independent samples, as Welch's t assumes. The
comparison itself is checked to see a change of physics."""
import json

import pytest

from helpers import ROOT, load_script

ensemble = load_script("ensemble", "bench_ensemble", folder="bench")
BEFORE = ROOT / "bench" / "results" / "ensemble-e06a882.json"
OTHER_SEEDS = ROOT / "bench" / "results" / "ensemble-e06a882-seeds101.json"


def test_the_comparison_sees_a_change_of_physics_and_passes_the_same_one():
    """Recorded data only: the Qh 6 ensemble against the stress_factor 0.22 one (another
    physics) fails; an ensemble against itself passes; so does a split of one ensemble's seeds
    into halves."""
    before = json.loads(BEFORE.read_text())
    other = json.loads(BEFORE.read_text())
    other["scenes"] = {"qh6": before["scenes"]["sf022"]}
    _, ok = ensemble.compare(before, other, 3.5)
    assert not ok
    _, ok = ensemble.compare(before, before, 3.5)
    assert ok
    halves = [dict(before, scenes={n: {w: s[w][k::2] for w in ensemble.TIMES}
                                   for n, s in before["scenes"].items()}) for k in (0, 1)]
    rows, ok = ensemble.compare(*halves, 3.5)
    assert ok and len(rows) == 24


def test_welch_t():
    assert ensemble.welch([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) == 0.0
    assert ensemble.welch([2.0, 2.0], [2.0, 2.0]) == 0.0
    assert ensemble.welch([2.0, 2.0], [3.0, 3.0]) == float("inf")  # two different constants
    t = ensemble.welch([0.0, 1.0, 2.0, 3.0], [10.0, 11.0, 12.0, 13.0])
    assert t == pytest.approx(-10.0 / (2 * (5 / 3 / 4)) ** 0.5)


@pytest.mark.slow
@pytest.mark.lammps
def test_the_engine_has_the_recorded_physics(tmp_path):
    after = tmp_path / "ensemble.json"
    ensemble.main(["record", "--json", str(after)])
    for before in (BEFORE, OTHER_SEEDS):
        rows, ok = ensemble.compare(json.loads(before.read_text()),
                                    json.loads(after.read_text()), 3.5)
        assert len(rows) == 24
        assert ok, (before.name, [r for r in rows if abs(r[-1]) > 3.5])
