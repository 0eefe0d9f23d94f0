"""The summary's `skipped` block (engine/tables.py SKIPS, lammps/output.py summary): what the
engine skipped because the scene did not need it, counted in whole runs and checked against
what can be counted independently; the same at np 1 and np 2; docs/engine.md holds its table.
(A skip changing no result: the golden histories, tests/golden/, and for the restructuring
bound tests/lammps/test_bound_runs.py.)"""
import csv

import pytest

from lammps_agglom.engine.tables import SKIPS
from lammps_agglom.lammps.output import skips_table

from helpers import HAVE_MPI, ROOT, run_lmp

# slow spheres (dt_factor 0.01: a step moves a sphere 0.01 r |V| / V_o), so that near-pair lists
# are made from the first steps; Qh 6: bonds that hold and restructuring scans; 150 steps,
# so that history.csv has a row at every step
SCENE = dict(Ns=300, Qh=6, mu=0, dt_factor=0.01, steps=150)


def free_spheres_flown(history, n):
    """The free spheres each step's free flight moved, summed over the steps, from history.csv:
    step s flies the state of the end of step s - 1, whose row gives Q_a (the fraction of
    spheres in aggregates of two or more)."""
    with open(history) as fh:
        rows = list(csv.DictReader(fh))
    steps = [int(r["step"]) for r in rows]
    assert steps == list(range(steps[0], steps[-1] + 1)), "a history row at every step"
    return sum(n - round(float(r["Q_a"]) * n) for r in rows[:-1])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """SCENE's summary and folder at np 1 and, with mpirun, at np 2 (for the tests marked
    lammps, which conftest skips without lmp)."""
    out = {}
    for np_ in (1, 2) if HAVE_MPI else (1,):
        d = tmp_path_factory.mktemp(f"np{np_}")
        _, s = run_lmp(d, "agglom.in", SCENE, np=np_)
        out[np_] = (s, d)
    return out


@pytest.mark.lammps
def test_skipped_block_counts_what_was_skipped(runs):
    s, d = runs[1]
    k = s["skipped"]
    assert list(k) == [x.key for x in SKIPS]
    assert s["impacts"] > 100 and s["adhesions"] > 50 and s["bonds_broken"] > 0
    # mu = 0: no impact has a friction term, so every one skipped its friction solve
    assert k["friction_solves"] == s["impacts"]
    # one skipped orientation update per free sphere per step, free spheres from the history
    flown = free_spheres_flown(d / "history.csv", SCENE["Ns"])
    assert k["free_sphere_rotations"] == flown
    assert SCENE["Ns"] * s["steps"] > flown > 0  # aggregates formed: not every sphere is free
    # the restructuring bound's skips are the existing counter
    assert k["restructure_scans"] == s["restructure_skipped"] > 0
    # the near-pair lists left out candidates (the spheres are slow from the start)
    assert k["near_pairs"] > 0


@pytest.mark.lammps
@pytest.mark.mpi
def test_skipped_block_is_the_same_at_np_1_and_2(runs):
    (s1, _), (s2, _) = runs[1], runs[2]
    assert s2["ranks"] == 2
    assert s1["skipped"] == s2["skipped"]
    assert s1["impacts"] == s2["impacts"]


@pytest.mark.lammps
def test_friction_solves_with_friction_are_the_impacts_without_slip(lmp_run):
    """With mu > 0 the friction solve is skipped only where the contact does not slip: never
    in the volume scene's random impacts, always in the chain scene's head-on one (striker
    and chain on one line: no tangential velocity)."""
    _, s = lmp_run("agglom.in", dict(SCENE, mu=0.1, steps=60))
    assert s["impacts"] > 50 and s["skipped"]["friction_solves"] == 0
    _, s = lmp_run("chain_impact.in", dict(N=4, mu=0.3, b=0))
    k = s["skipped"]
    assert s["impacts"] >= 1 and k["friction_solves"] == s["impacts"]
    assert k["free_sphere_rotations"] == free_spheres_flown(lmp_run.dir / "history.csv", 5)


def test_engine_md_holds_the_generated_skips_table():
    text = (ROOT / "docs" / "engine.md").read_text()
    table = skips_table()
    assert table in text, f"docs/engine.md's Skips table differs; it should read:\n{table}"
