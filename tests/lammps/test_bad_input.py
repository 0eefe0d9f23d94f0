"""The bad-input catalogue (docs/reliability.md section 3): every case stops within seconds
(the timeout guards hangs) with a non-zero exit and exactly one ERROR line naming the problem
and the fix, no Python traceback, serial and under mpirun -np 2, and leaves the files already
in the folder as they were."""
import shutil

import pytest

from helpers import one_error_line, run_lmp

pytestmark = pytest.mark.lammps
SMALL = dict(Ns=200, Tmax=0.5)
RESTART = "restart.agglom.20"

# id: (input, -vars, what the ERROR line must say)
CASES = {
    "atom_style_atomic": ("../tests/inputs/user_atomic.in", {}, "use 'atom_style sphere'"),
    "no_fix_property_atom": ("../tests/inputs/user_nofix.in", {},
                             "fix agglom (property/atom) is missing: define 'fix agglom all property/atom"),
    "H_zero": ("agglom.in", dict(H=0), "-var H 0.0 is invalid: it must be > 0"),
    "H_negative": ("agglom.in", dict(H=-4e8), "-var H -400000000.0 is invalid: it must be > 0"),
    "zeta_zero": ("agglom.in", dict(zeta=0), "-var zeta 0.0 is invalid: it must be > 0"),
    "zeta_negative": ("agglom.in", dict(zeta=-4e-4), "-var zeta -0.0004 is invalid"),
    "Af_zero": ("agglom.in", dict(Af=0), "-var Af 0.0 is invalid: it must be in (0, 1]"),
    "Af_negative": ("agglom.in", dict(Af=-0.6), "-var Af -0.6 is invalid"),
    "rho_zero": ("agglom.in", dict(rho=0), "-var rho 0.0 is invalid: it must be > 0"),
    "rho_negative": ("agglom.in", dict(rho=-6000), "-var rho -6000.0 is invalid"),
    "Ao_equals_Af": ("agglom.in", dict(Ao=0.6), "-var Ao 0.6 is invalid: it must satisfy 0 <= Ao < Af = 0.6"),
    "Ao_above_Af": ("agglom.in", dict(Ao=0.7, Af=0.5), "-var Ao 0.7 is invalid: it must satisfy 0 <= Ao < Af = 0.5"),
    "mu_negative": ("agglom.in", dict(mu=-0.1), "-var mu -0.1 is invalid: it must be >= 0"),
    "Qv_too_dense": ("agglom.in", dict(Qv=0.5), "-var Qv 0.5 is invalid: it must be in (0, 0.35]: random packing"),
    "Ns_zero": ("agglom.in", dict(Ns=0), "-var Ns 0.0 is invalid: it must be an integer >= 2"),
    "Ns_one": ("agglom.in", dict(Ns=1), "-var Ns 1.0 is invalid: it must be an integer >= 2"),
    "non_numeric": ("agglom.in", dict(Qo="fast"), "-var Qo 'fast' is not a number; give e.g. -var Qo 4"),
    "dump_every_negative": ("agglom.in", dict(dump_every=-10), "-var dump_every -10.0 is invalid: it must be an integer >= 0"),
    "restart_every_negative": ("agglom.in", dict(restart_every=-1), "-var restart_every -1.0 is invalid"),
    "Tmax_infinite": ("agglom.in", dict(Tmax="inf"), "-var Tmax inf is invalid: it must be finite and > 0"),
    "resume_missing": ("agglom.in", dict(resume="restart.agglom.999"), "-var resume restart.agglom.999: no such file"),
    "resume_other_scene": ("agglom.in", dict(resume=RESTART, Qo=5), "is from another scene: Qo is 4.0 there and 5.0 here"),
    "resume_no_sidecar": ("agglom.in", dict(resume=RESTART), "has no sidecar restart.agglom.20.json"),
    "restart_corrupt": ("agglom.in", dict(resume=RESTART), f"-var resume {RESTART} is corrupt"),
    "restart_truncated": ("agglom.in", dict(resume=RESTART), f"-var resume {RESTART} is corrupt"),
    "chain_striker_zero": ("chain_impact.in", dict(M=0), "-var M 0.0 is invalid: it must be an integer >= 1"),
    "chain_offset_misses": ("chain_impact.in", dict(b=2), "-var b 2.0 is invalid: it must be in [0, 2) radii"),
}


@pytest.fixture(scope="module")
def restart_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("restart")
    run_lmp(d, "agglom.in", dict(SMALL, restart_every=20))
    assert (d / RESTART).exists() and (d / f"{RESTART}.json").exists()
    return d


def prepare(case, tmp_path, restart_dir):
    if case.startswith(("resume_other", "resume_no", "restart_")):
        shutil.copy(restart_dir / RESTART, tmp_path / RESTART)
        if case != "resume_no_sidecar":
            shutil.copy(restart_dir / f"{RESTART}.json", tmp_path / f"{RESTART}.json")
        data = bytearray((tmp_path / RESTART).read_bytes())
        if case == "restart_corrupt":
            data[len(data) // 2] ^= 0xFF
        elif case == "restart_truncated":
            data = data[: len(data) * 2 // 3]
        (tmp_path / RESTART).write_bytes(bytes(data))
    # what a previous run left: a failed start must not touch it
    for name in ("summary.json", "history.csv", "dump.agglom"):
        (tmp_path / name).write_text(f'{{"earlier": "{name}"}}\n')


@pytest.mark.parametrize("np_", [1, pytest.param(2, marks=pytest.mark.mpi)])
@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_stops_with_one_error_line(case, np_, tmp_path, restart_dir):
    input_name, variables, message = CASES[case]
    prepare(case, tmp_path, restart_dir)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    proc, _ = run_lmp(tmp_path, input_name, dict(SMALL, **variables), np=np_, timeout=60,
                      check=False)
    line, out = one_error_line(proc)
    assert line.startswith("ERROR: ") and message in line, line
    assert "not reached" not in out
    for name, content in before.items():
        assert (tmp_path / name).read_bytes() == content, f"{name} was changed"
    assert not (tmp_path / "log.lammps").read_text().count("Step "), "a run started"
