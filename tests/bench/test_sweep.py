"""bench/sweep.py: the points of Figures 3 and 4, reading names, and which runs count as
finished (the runner's resume logic). No LAMMPS run here."""
import json

import pytest

from helpers import load_script

sweep = load_script("sweep", folder="bench")


def test_points_are_the_papers():
    assert [p["Qo"] for p in sweep.FIGURES["3"]] == [1, 2, 3, 4, 5, 6, 8]
    assert {p["Qh"] for p in sweep.FIGURES["3"]} == {0.5}
    assert [p["Qh"] for p in sweep.FIGURES["4"]] == [1, 0.75, 0.5, 0.35, 0.25]
    assert {p["Qo"] for p in sweep.FIGURES["4"]} == {4}


def test_readings_parse():
    assert sweep.parse_reading("literal") == ("literal", {})
    assert sweep.parse_reading("bonds-all") == ("bonds-all", {"bonds_tested": "all"})
    assert sweep.parse_reading("mine:stress_factor=0.3,contacts=prestep") == (
        "mine", {"stress_factor": "0.3", "contacts": "prestep"})
    with pytest.raises(SystemExit, match="unknown"):
        sweep.parse_reading("nonsense")


def test_runs_are_laid_out_per_reading_figure_point_seed(tmp_path):
    rows = sweep.run_dirs(tmp_path, ("r", {"stress_factor": 0.2}), ["3", "4"], 3)
    assert len(rows) == (7 + 5) * 3
    d, v = rows[0]
    assert d == tmp_path / "r" / "fig3" / "Qo1_Qh0.5" / "seed1"
    assert v == {"stress_factor": 0.2, "Qo": 1, "Qh": 0.5, "seed": 1}
    assert len({d for d, _ in rows}) == len(rows)


def test_finished_needs_both_files_and_the_same_vars(tmp_path):
    v = {"Qo": 4, "Qh": 0.5, "seed": 1, "Tmax": 40.0}
    assert not sweep.finished(tmp_path, v)
    (tmp_path / "summary.json").write_text("{}")
    assert not sweep.finished(tmp_path, v)  # history missing: a killed run
    (tmp_path / "history.csv").write_text("step\n")
    assert not sweep.finished(tmp_path, v)  # no vars.json: unknown settings
    (tmp_path / "vars.json").write_text(json.dumps(v))
    assert sweep.finished(tmp_path, v)
    assert not sweep.finished(tmp_path, dict(v, Tmax=20.0))
    assert sweep.finished(tmp_path)
