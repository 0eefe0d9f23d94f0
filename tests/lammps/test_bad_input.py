"""The bad-input catalogue of option values (docs/reliability.md section 3): every case stops
within seconds (the timeout guards hangs) with a non-zero exit and exactly the one ERROR line
its row of CASES gives (the docs' catalogue shows each), no Python traceback, serial and under
mpirun -np 2, and leaves the files already in the folder as they were."""
import shutil

import pytest

from helpers import doc_catalogue, one_error_line, restart_files, run_lmp

pytestmark = pytest.mark.lammps
SMALL = dict(Ns=200, Tmax=0.5)
RESTART = "restart.agglom.20"

_EXTREME = "outside 1e-100 to 1e+100 (SI units), the range in which the run's products of " \
    "scales stay finite in double precision; give -var"
# id: (input, -vars, the ERROR line)
CASES = {
    'atom_style_atomic': ('../tests/inputs/user_atomic.in', dict(),
        "ERROR: the atom style has no per-atom radius, mass and spin: use 'atom_style sphere' (inputs/agglom.in)"),
    'no_fix_property_atom': ('../tests/inputs/user_nofix.in', dict(),
        "ERROR: fix agglom (property/atom) is missing: define 'fix agglom all property/atom i_agg d2_off 3 i2_bond 12 i_nxt' before agglom_scene, as inputs/agglom.in does"),
    'H_zero': ('agglom.in', dict(H=0),
        'ERROR: -var H 0.0 is invalid: it must be > 0 (Pa)'),
    'H_negative': ('agglom.in', dict(H=-400000000.0),
        'ERROR: -var H -400000000.0 is invalid: it must be > 0 (Pa)'),
    'zeta_zero': ('agglom.in', dict(zeta=0),
        'ERROR: -var zeta 0.0 is invalid: it must be > 0 (yield strain)'),
    'zeta_negative': ('agglom.in', dict(zeta=-0.0004),
        'ERROR: -var zeta -0.0004 is invalid: it must be > 0 (yield strain)'),
    'Af_zero': ('agglom.in', dict(Af=0),
        'ERROR: -var Af 0.0 is invalid: it must be in (0, 1] (fully plastic contact-area fraction)'),
    'Af_negative': ('agglom.in', dict(Af=-0.6),
        'ERROR: -var Af -0.6 is invalid: it must be in (0, 1] (fully plastic contact-area fraction)'),
    'rho_zero': ('agglom.in', dict(rho=0),
        'ERROR: -var rho 0.0 is invalid: it must be > 0 (kg/m^3)'),
    'rho_negative': ('agglom.in', dict(rho=-6000),
        'ERROR: -var rho -6000.0 is invalid: it must be > 0 (kg/m^3)'),
    'Ao_equals_Af': ('agglom.in', dict(Ao=0.6),
        'ERROR: -var Ao 0.6 is invalid: it must satisfy 0 <= Ao < Af = 0.6'),
    'Ao_above_Af': ('agglom.in', dict(Ao=0.7, Af=0.5),
        'ERROR: -var Ao 0.7 is invalid: it must satisfy 0 <= Ao < Af = 0.5'),
    'mu_negative': ('agglom.in', dict(mu=-0.1),
        'ERROR: -var mu -0.1 is invalid: it must be >= 0'),
    'Qv_too_dense': ('agglom.in', dict(Qv=0.5),
        'ERROR: -var Qv 0.5 is invalid: it must be in (0, 0.35]: random packing cannot place spheres denser than that'),
    'Ns_zero': ('agglom.in', dict(Ns=0),
        'ERROR: -var Ns 0 is invalid: it must be an integer >= 2'),
    'Ns_one': ('agglom.in', dict(Ns=1),
        'ERROR: -var Ns 1 is invalid: it must be an integer >= 2'),
    'non_numeric': ('agglom.in', dict(Qo='fast'),
        "ERROR: -var Qo 'fast' is not a number; give e.g. -var Qo 4"),
    'dump_every_negative': ('agglom.in', dict(dump_every=-10),
        'ERROR: -var dump_every -10 is invalid: it must be an integer >= 0 (0 = no dump)'),
    'restart_every_negative': ('agglom.in', dict(restart_every=-1),
        'ERROR: -var restart_every -1 is invalid: it must be an integer >= 0 (0 = no restart files)'),
    'Tmax_infinite': ('agglom.in', dict(Tmax='inf'),
        'ERROR: -var Tmax inf is invalid: it must be finite and > 0 (T = t V_o / d_o)'),
    'resume_missing': ('agglom.in', dict(resume='restart.agglom.999'),
        'ERROR: -var resume restart.agglom.999: no such file; give a restart file written by -var restart_every (restart.agglom.<step>)'),
    'resume_other_scene': ('agglom.in', dict(resume=RESTART, Qo=5),
        "ERROR: -var resume restart.agglom.20 is from another scene: Qo is 4.0 there and 5.0 here; resume with that run's -var values"),
    'resume_no_sidecar': ('agglom.in', dict(resume=RESTART),
        'ERROR: -var resume restart.agglom.20 has no sidecar restart.agglom.20.json: it was not written by -var restart_every, or its run was killed while writing it; resume from an earlier restart'),
    'restart_corrupt': ('agglom.in', dict(resume=RESTART),
        'ERROR: -var resume restart.agglom.20 is corrupt: its size or checksum differs from restart.agglom.20.json; resume from an earlier restart'),
    'restart_truncated': ('agglom.in', dict(resume=RESTART),
        'ERROR: -var resume restart.agglom.20 is corrupt: its size or checksum differs from restart.agglom.20.json; resume from an earlier restart'),
    'restart_no_bodies': ('agglom.in', dict(resume=RESTART),
        "ERROR: -var resume restart.agglom.20 has no bodies file restart.agglom.20.bodies (its aggregates' records): it was moved or removed without it; copy it beside the restart file, or resume from an earlier restart"),
    'restart_bodies_corrupt': ('agglom.in', dict(resume=RESTART),
        'ERROR: -var resume restart.agglom.20 is corrupt: the size or checksum of its bodies file restart.agglom.20.bodies differs from restart.agglom.20.json; resume from an earlier restart'),
    'Qo_overflows': ('agglom.in', dict(Qo=1e300),
        "ERROR: -var Qo 1e+300 is too extreme: it makes the speed V_o = Qo V'_min = 4.9e+300 "
        f"m/s, {_EXTREME} Qo nearer its default 4"),
    'rho_underflows': ('agglom.in', dict(rho=1e-300),
        "ERROR: -var rho 1e-300 is too extreme: it makes the speed V_o = Qo V'_min = 1.52e+153 "
        f"m/s, {_EXTREME} rho nearer its default 6000"),
    'L_underflows': ('agglom.in', dict(L=1e-300),
        f"ERROR: -var L 1e-300 is too extreme: it makes the box side L = 1e-300 m, {_EXTREME} L "
        "nearer its default 0.002"),
    'L_tiny': ('agglom.in', dict(L=1e-100),
        "ERROR: -var L 1e-100 is too extreme: it makes the sphere radius r = 6.2e-102 m, "
        f"{_EXTREME} L nearer its default 0.002"),
    'box_too_narrow': ('agglom.in', dict(Ns=2, L=0.02),
        "ERROR: -var Ns 2 is too few for -var Qv 0.2: the box must be wider than 9 sphere radii, "
        "and L/r = (4 pi Ns / (3 Qv))^(1/3) = 3.47 here whatever L is; give -var Ns 35 or more, "
        "or -var Qv 0.0114 or less"),
    'chain_striker_zero': ('chain_impact.in', dict(M=0),
        'ERROR: -var M 0 is invalid: it must be an integer >= 1 (spheres in the striker)'),
    'chain_offset_misses': ('chain_impact.in', dict(b=2),
        "ERROR: -var b 2.0 is invalid: it must be in [0, 2) radii (the striker's sideways offset; 2 or more would miss the chain)"),
}


@pytest.fixture(scope="module")
def restart_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("restart")
    run_lmp(d, "agglom.in", dict(SMALL, restart_every=20))
    assert all((d / f).exists() for f in restart_files(RESTART))
    return d


def prepare(case, tmp_path, restart_dir):
    if case.startswith(("resume_other", "resume_no", "restart_")):
        restart, sidecar, bodies = restart_files(RESTART)
        for f in (restart, sidecar, bodies):
            if not (f == sidecar and case == "resume_no_sidecar" or
                    f == bodies and case == "restart_no_bodies"):
                shutil.copy(restart_dir / f, tmp_path / f)
        hurt = bodies if case == "restart_bodies_corrupt" else restart
        data = bytearray((tmp_path / hurt).read_bytes())
        if case in ("restart_corrupt", "restart_bodies_corrupt"):
            data[len(data) // 2] ^= 0xFF
        elif case == "restart_truncated":
            data = data[: len(data) * 2 // 3]
        (tmp_path / hurt).write_bytes(bytes(data))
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
    assert line == message
    assert "not reached" not in out
    for name, content in before.items():
        assert (tmp_path / name).read_bytes() == content, f"{name} was changed"
    assert not (tmp_path / "log.lammps").read_text().count("Step "), "a run started"


def test_the_catalogue_shows_every_case():
    shown = doc_catalogue()
    for case, (_, _, message) in CASES.items():
        assert shown.get(case) == message, f"docs/reliability.md's row of {case}:\n{message}"
