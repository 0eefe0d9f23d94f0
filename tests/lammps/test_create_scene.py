"""commands.create_scene: each rank creates only the atoms of its own sub-box, and the scene
is the same at any rank count."""
import re

import pytest

from helpers import run_lmp

pytestmark = pytest.mark.lammps

# tests/inputs/scene_dump.in: agglom.in's set-up to the end of agglom_scene, then every atom's
# id, position, velocity, spin, radius, mass, image flags and durable state (%.17g: bit for bit)
SCENES = {
    "volume": dict(Ns=2000, L=2e-3 * 2 ** (1 / 3), seed=7),
    # the chain lies on the lines y = z = L/2, the sub-box faces of np 4's 1 x 2 x 2 grid:
    # atoms exactly on a face are created once, by the rank LAMMPS gives them to
    "chain": dict(scene="chain", N=8, M=3, b=0.5),
}


@pytest.mark.mpi
@pytest.mark.parametrize("name", list(SCENES))
def test_the_scene_is_the_same_at_any_rank_count(tmp_path, name):
    """np 1, 2 and 4 (oversubscribed) create the same atoms: same tags, positions,
    velocities and durable state, byte for byte in a full-precision dump sorted by id."""
    dumps = {}
    for np_ in (1, 2, 4):
        d = tmp_path / f"np{np_}"
        d.mkdir()
        proc, _ = run_lmp(d, "../tests/inputs/scene_dump.in", SCENES[name], np=np_)
        grid = re.search(r"(\d+) by (\d+) by (\d+) MPI processor grid", proc.stdout)
        assert int(grid[1]) * int(grid[2]) * int(grid[3]) == np_  # np_ sub-boxes
        dumps[np_] = (d / "scene.dump").read_bytes()
    n = len(dumps[1].splitlines()) - 9
    assert n == (2000 if name == "volume" else 11)
    assert dumps[2] == dumps[1]
    assert dumps[4] == dumps[1]
