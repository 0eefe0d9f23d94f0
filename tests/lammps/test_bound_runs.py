"""The restructuring bound (docs/model.md section 10) in whole LAMMPS runs: with the bound and
with it turned off (AGGLOM_NO_BOUND=1) a run gives the same history and summary (the kernel
level: tests/engine/test_restructure_bound.py)."""
import pytest

from lammps_agglom.engine import params

SCENES = {
    "qh6": dict(Qh=6, Tmax=10),
    "stress_factor": dict(stress_factor=0.22, Tmax=10),
    "stress_area_one": dict(Qh=6, stress_area="one", Tmax=5),  # the readings path
}


@pytest.mark.lammps
@pytest.mark.parametrize("name,np_", [("qh6", 1), ("stress_factor", 1), ("stress_area_one", 1),
                                      pytest.param("qh6", 2, marks=pytest.mark.mpi)])
def test_whole_runs_are_identical_with_and_without_the_bound(lmp_run, monkeypatch, name, np_):
    """The same scene with the bound and with AGGLOM_NO_BOUND=1: the same history byte for
    byte and the same summary, but for the restructuring counters, which show the skips."""
    variables = SCENES[name]
    out = {}
    for bound in (True, False):
        monkeypatch.setenv(params.NO_BOUND_ENV, "0" if bound else "1")
        _, summary = lmp_run("agglom.in", variables, np=np_)
        out[bound] = (summary, (lmp_run.dir / "history.csv").read_bytes())
    (on, h_on), (off, h_off) = out[True], out[False]
    assert h_on == h_off
    counters = {"restructure_scans", "restructure_skipped", "members_visited"}
    for key in set(on) - counters - {"wall_seconds", "memory", "skipped"}:  # memory: the machine's
        assert on[key] == off[key], key
    assert on["skipped"] == dict(off["skipped"], restructure_scans=on["restructure_skipped"])
    assert off["restructure_skipped"] == 0
    assert on["restructure_skipped"] > 0
    assert on["members_visited"] < off["members_visited"]
    assert on["restructure_scans"] + on["restructure_skipped"] <= off["restructure_scans"]
    assert on["bonds_broken"] > 0
