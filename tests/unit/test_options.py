"""RunOptions is the one table of the options: the input files' defaults, inputs/README.md's
tables, Scene's and Material's defaults and the dump columns agree with it; every class of bad
value is refused with one line naming the -var, the value and the valid range."""
import math
import re

import numpy as np
import pytest

from lammps_agglom import formats
from lammps_agglom.scene import scene_of
from lammps_agglom.options import (CHAIN_DEFAULTS, INT, OptionError, RunOptions, readme_table,
                                   specs)

from helpers import INPUTS, ROOT


def index_lines(path):
    """{name: text} of the `variable NAME index VALUE` lines of an input file."""
    out = {}
    for line in path.read_text().splitlines():
        m = re.match(r"variable\s+(\S+)\s+index\s+(\S+)", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def same(spec, text, value):
    return text == value if isinstance(value, str) else float(text) == value


def test_agglom_in_defaults_are_the_options_defaults():
    lines = index_lines(INPUTS / "agglom.in")
    table = specs()
    assert set(lines) <= set(table), set(lines) - set(table)
    for name, spec in table.items():
        if spec.group == "chain":
            assert name not in lines
            continue
        assert name in lines, f"inputs/agglom.in has no index line for {name}"
        assert same(spec, lines[name], spec.default), (name, lines[name], spec.default)


def test_chain_impact_in_defaults_are_the_chain_scenes_defaults():
    lines = index_lines(INPUTS / "chain_impact.in")
    opts = RunOptions.of(scene="chain")
    assert lines["scene"] == "chain"
    for name, text in lines.items():
        assert same(specs()[name], text, getattr(opts, name)), (name, text, getattr(opts, name))
    for name in CHAIN_DEFAULTS:  # every chain default is the input's (Tmax: it has none)
        if name in lines:
            assert same(specs()[name], lines[name], CHAIN_DEFAULTS[name])


@pytest.mark.parametrize("group", ["volume", "chain"])
def test_inputs_readme_holds_the_generated_table(group):
    text = (INPUTS / "README.md").read_text()
    table = readme_table(group)
    assert table in text, f"inputs/README.md's {group} table differs; it should read:\n{table}"


def test_scene_and_material_defaults_are_the_options_defaults():
    from lammps_agglom.impact import Material
    from lammps_agglom.scene import Scene
    scene, mat = Scene(), Material()
    for name, spec in specs().items():
        if spec.scene_field:
            assert getattr(scene, spec.scene_field) == spec.default, name
    for name, attr in (("H", "H"), ("Ao", "A_o"), ("Af", "A_f"), ("zeta", "zeta"), ("mu", "mu"),
                       ("rho", "rho"), ("tol_e", "tol_e"), ("restitution", "restitution")):
        assert getattr(mat, attr) == specs()[name].default, name
    assert mat.friction_cap == bool(specs()["friction_cap"].default)
    assert mat.sigma_u == specs()["Qh"].default * mat.H


def test_material_and_scene_are_checked_by_the_options_rules():
    """One validation: a value its -var refuses, Material and Scene refuse, with the -var's
    rule; Ao < Af is one rule for all three."""
    from lammps_agglom.material import OPTION_OF, Material
    from lammps_agglom.scene import Scene
    bad = {"H": 0.0, "Ao": -0.1, "Af": 1.5, "zeta": -1.0, "mu": math.inf, "rho": 0.0,
           "tol_e": 1.0, "restitution": "newton"}
    for field, option in OPTION_OF.items():
        spec = specs()[option]
        with pytest.raises(OptionError, match=re.escape(spec.must(bad[option]))):
            RunOptions(**{option: bad[option]})
        with pytest.raises(ValueError) as exc:
            Material(**{field: bad[option]})
        assert str(exc.value) == f"Material.{field} = {bad[option]!r} is invalid: " \
            f"{spec.must(bad[option])}"
    with pytest.raises(ValueError, match=r"must satisfy 0 <= A_o < A_f = 0.5$"):
        Material(A_o=0.7, A_f=0.5)
    with pytest.raises(OptionError, match=r"^-var Ao 0.7 is invalid: it must satisfy 0 <= Ao < "
                       r"Af = 0.5$") as exc:
        RunOptions(Ao=0.7, Af=0.5)
    with pytest.raises(OptionError) as again:
        Scene(A_o=0.7, A_f=0.5).validate()
    assert str(again.value) == str(exc.value)


def test_every_option_has_a_doc_and_a_valid_default_of_its_type():
    opts = RunOptions()
    for name, spec in specs().items():
        assert spec.doc, name
        value = getattr(opts, name)
        assert isinstance(value, {"int": int, "float": float}.get(spec.kind, str)), name


def test_dump_columns_are_defined_once():
    from lammps_agglom.analysis import ENGINE_DUMP_COLUMNS
    cols = formats.dump_columns_text()
    assert ENGINE_DUMP_COLUMNS == cols
    for name in ("agglom.in", "chain_impact.in"):
        text = (INPUTS / name).read_text()
        assert "${agglom_dump_columns}" in text and cols not in text, name
    assert "id i_agg" not in (ROOT / "lammps_agglom" / "lammps" / "commands.py").read_text()


@pytest.mark.parametrize("values,message", [
    # range
    (dict(Qv=0.5), "-var Qv 0.5 is invalid: it must be in (0, 0.35]: random packing"),
    (dict(Ns=1), "-var Ns 1 is invalid: it must be an integer >= 2"),
    (dict(contact_skin=5), "-var contact_skin 5.0 is invalid: it must be in (0, 4]"),
    # int against float
    (dict(max_bonds=1.5), "-var max_bonds 1.5 is invalid: it must be an integer in [1, 64]"),
    (dict(thermo_every=100.5), "-var thermo_every 100.5 is invalid: it must be an integer >= 1"),
    # finite
    (dict(Qo=math.inf), "-var Qo inf is invalid: it must be finite and > 0"),
    (dict(mu=math.inf), "-var mu inf is invalid: it must be finite and >= 0"),
    (dict(dump_every=math.inf), "-var dump_every inf is invalid: it must be an integer >= 0"),
    (dict(Qh=math.nan), "-var Qh nan is invalid: it must be >= 0"),
    # choices
    (dict(restitution="closed"), "-var restitution 'closed' is invalid: it must be exact or fixed-point"),
    (dict(friction_cap=2), "-var friction_cap 2 is invalid: it must be 0 or 1"),
    # several options together
    (dict(Ao=0.7, Af=0.5), "-var Ao 0.7 is invalid: it must satisfy 0 <= Ao < Af = 0.5"),
    (dict(check_energy=1, contacts="prestep"), "-var check_energy 1 checks the literal"),
    # not a number
    (dict(Qo="fast"), "-var Qo 'fast' is not a number; give e.g. -var Qo 4"),
    # unknown names, with the closest known one
    (dict(Qoo=9), "-var Qoo is unknown: no option has that name; did you mean -var Qo?"),
    (dict(Tmx=0.001), "-var Tmx is unknown: no option has that name; did you mean -var Tmax?"),
])
def test_bad_values_raise_one_line_naming_the_option(values, message):
    with pytest.raises(OptionError) as err:
        RunOptions.of(**values)
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)


def test_qh_may_be_infinite_and_numbers_keep_their_type():
    o = RunOptions.of(Qh=math.inf, Ns=400.0, Qo=5)
    assert o.Qh == math.inf and o.Ns == 400 and isinstance(o.Ns, int)
    assert o.Qo == 5.0 and isinstance(o.Qo, float)


def test_integer_options_are_parsed_as_integers():
    """A seed beyond 2^53 keeps its last digit (float text would round it to ...992), and
    integer options read and print as integers; 1e7 is still an integer."""
    o = RunOptions.from_vars({"seed": "9007199254740993", "Ns": "1e7", "dump_every": "20"})
    assert o.seed == 9007199254740993 and isinstance(o.seed, int)
    assert o.Ns == 10 ** 7 and isinstance(o.Ns, int)
    assert o.as_vars()["seed"] == "9007199254740993" and o.as_vars()["dump_every"] == "20"
    assert RunOptions.of(seed=9007199254740993).seed == 9007199254740993
    assert RunOptions.of(Ns=np.int64(400)).Ns == 400 and isinstance(RunOptions.of(Ns=np.int64(400)).Ns, int)
    with pytest.raises(OptionError, match=r"^-var seed 1.5 is invalid: it must be an integer >= 0"):
        RunOptions.from_vars({"seed": "1.5"})
    from lammps_agglom.scene import Scene
    assert Scene(seed=9007199254740993).validate().seed == 9007199254740993


def test_a_repeated_var_and_a_bad_callback_are_refused():
    from lammps_agglom.lammps.checks import repeated_var
    from lammps_agglom.options import check_callback, repeated_message
    assert repeated_var(["lmp", "-var", "Qo", "5", "-v", "Qo", "6"]) == repeated_message(
        "Qo", ["5", "6"]) == ("-var Qo is given twice (5 and 6): LAMMPS would take the first "
                              "value and lammps-agglom run the last; give each -var once")
    assert repeated_var(["lmp", "-var", "Qo", "5", "-var", "Ns", "6"]) is None
    with pytest.raises(OptionError, match=r"^callback 'foo' is invalid: it must be auto, "
                                          r"python or external"):
        check_callback("foo")


def test_qk_is_a_run_control_that_a_resume_may_change():
    """Qk is recorded with the scene (as Tmax is) but, like Tmax, is a stopping rule: a resume
    may lower it, and its doc (inputs/README.md's table) says so."""
    from lammps_agglom.lammps.restart import scene_id
    import types
    spec = specs()["Qk"]
    assert not spec.defines_scene and "a resume may change" in spec.doc
    o = RunOptions.of(Qk=1e-6)
    assert "Qk" not in scene_id(types.SimpleNamespace(opts=o, scene=scene_of(o)))


def test_lammps_texts_and_keywords_give_the_same_options():
    texts = {"Qo": "5", "Ns": "400", "seed": "11", "steps": "2000", "contacts": "prestep"}
    assert RunOptions.from_vars(texts) == RunOptions.of(Qo=5, Ns=400, seed=11, steps=2000,
                                                         contacts="prestep")
    # the input files define variables of their own (agglom_*): from_vars ignores them
    assert RunOptions.from_vars({"agglom_in": "x"}) == RunOptions()


def test_as_vars_round_trips():
    o = RunOptions.of(Qo=5.5, Ns=300, restructure="step", Qh=math.inf)
    assert RunOptions.from_vars(o.as_vars()) == o
    assert o.changed() == dict(Qo=5.5, Ns=300, restructure="step", Qh=math.inf)


def test_chain_scene_derives_box_count_and_speed():
    from lammps_agglom.chain import CHAIN_RADIUS
    o = RunOptions.of(scene="chain", N=8, V=3.0)
    s = scene_of(o)
    assert s.N_s == 9 and s.derived["r"] == pytest.approx(CHAIN_RADIUS, rel=1e-12)
    assert s.derived["V_o"] == pytest.approx(3.0, rel=1e-12)
    assert o.Tmax == 1e9 and o.steps == 60 and o.seed == 1
    assert specs()["steps"].kind == INT
