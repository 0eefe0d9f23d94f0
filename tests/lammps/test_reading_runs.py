"""docs/model.md section 9's readings in whole LAMMPS runs: a reading run conserves momentum
and reports its readings, a bad value stops it with one ERROR line, and np 1 and np 2 give the
same history (the kernels: tests/engine/test_readings.py)."""
import pytest

from helpers import run_lmp


@pytest.mark.lammps
def test_reading_run_in_lammps_conserves_and_reports(lmp_run):
    _, s = lmp_run("agglom.in", dict(Ns=200, L=2e-3 * 0.2 ** (1 / 3), Tmax=5, Qh=2,
                                     contacts="prestep", stress_area="one"))
    assert s["readings"]["contacts"] == "prestep" and s["readings"]["stress_area"] == "one"
    assert s["impacts"] > 100 and s["adhesions"] > 0
    assert s["momentum_drift"] <= 1e-13 and s["angular_momentum_drift"] <= 1e-13
    proc, s = lmp_run("agglom.in", dict(Ns=200, contacts="jacobi", summary="bad.json"), check=False)
    assert proc.returncode != 0 and s is None
    assert "ERROR: -var contacts 'jacobi' is invalid" in proc.stdout


@pytest.mark.lammps
@pytest.mark.mpi
def test_reading_run_does_not_depend_on_rank_count(tmp_path):
    """The readings path replicates the same events on every rank too: np 1 and np 2 give the
    same history, bit for bit."""
    runs = []
    for np_ in (1, 2):
        d = tmp_path / f"np{np_}"
        d.mkdir()
        _, s = run_lmp(d, "agglom.in", dict(Ns=300, Qh=4, Tmax=6, contacts="prestep",
                                            stress_dt="step", stress_factor=20), np=np_)
        runs.append((s, (d / "history.csv").read_text()))
    (s1, h1), (s2, h2) = runs
    assert s1["adhesions"] > 50 and s1["bonds_broken"] > 0 and s2["ranks"] == 2
    assert h1 == h2
    for k in ("impacts", "adhesions", "rebounds", "bonds_broken", "Q_a", "Q_b", "ke_ratio",
              "prestep_fallbacks"):
        assert s1[k] == s2[k], k
