"""Merges and splits from records alone, through whole LAMMPS runs: the bookkeeping audit
(AGGLOM_AUDIT_RECORDS=1, engine/audit.py) rebuilds every record an event changes from its
members and compares, through thousands of merges and splits; momentum and angular momentum
are kept to 1e-13 relative (box-vector terms booked as they are, docs/engine.md)."""
import pytest

from lammps_agglom.engine.audit import AUDIT_ENV

pytestmark = pytest.mark.lammps

DRIFT = 1e-13
# docs/engine.md: the audit's tolerances. Exact: members, ids, bonds, mass, the bounds, image
# flags; to 1e-12 relative: positions from the frame, centre, momentum, angular momentum,
# inertia and principal moments; the true extent within its bound (to round-off).
ROUND = ("position", "centre", "momentum", "angular_momentum", "inertia", "principal_moments")


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
def test_every_record_equals_the_one_rebuilt_from_its_members(lmp_run, monkeypatch, np_):
    monkeypatch.setenv(AUDIT_ENV, "1")
    _, s = lmp_run("agglom.in", dict(Ns=3000, L=2.884e-3, stress_factor=0.22, Tmax=10), np=np_)
    a = s["record_audit"]
    assert s["adhesions"] > 3000 and s["bonds_broken"] > 1500  # thousands of merges and splits
    assert s["largest_aggregates"][0] > 300
    assert a["records"] > s["impacts"]  # every changed record, not a sample
    assert a["failures"] == 0
    for key in ROUND:
        assert a[key] <= 1e-12, key
    assert a["extent_over_bound"] <= 1 + 1e-12
    assert s["momentum_drift"] <= DRIFT and s["angular_momentum_drift"] <= DRIFT


def test_the_audit_changes_no_result(lmp_run, monkeypatch):
    """The audit only reads: the same history with it and without it."""
    out = []
    for on in ("1", "0"):
        monkeypatch.setenv(AUDIT_ENV, on)
        lmp_run("agglom.in", dict(Qh=6, Tmax=5))
        out.append((lmp_run.dir / "history.csv").read_bytes())
    assert out[0] == out[1]


@pytest.mark.parametrize("variables", [
    pytest.param(dict(Ns=3000, L=2.884e-3, Qh=6, Tmax=50), id="qh6_3000"),
    pytest.param(dict(Ns=10000, L=4.309e-3, Qh=6, Tmax=50), id="qh6_10000",
                 marks=pytest.mark.slow),
])
def test_an_aggregating_run_keeps_momentum_and_angular_momentum(lmp_run, variables):
    _, s = lmp_run("agglom.in", variables, timeout=1800)
    assert s["T"] >= 50 or s["ke_ratio"] <= 1e-4
    assert s["largest_aggregates"][0] > 0.2 * variables["Ns"]
    assert s["momentum_drift"] <= DRIFT and s["angular_momentum_drift"] <= DRIFT
