"""Every option of a run, once: its -var name, default, type, valid range, unit and doc.

`RunOptions` is the only place these facts live. inputs/agglom.in's `index` lines,
inputs/README.md's table and `lammps-agglom run --help` (`readme_table`, `help_text`) are
checked against it (tests/unit/test_options.py) or made from it; `scene.Scene` and
`material.Material` take their defaults from it and are checked by its rules (Scene.validate
is RunOptions'; Material applies the Specs and `ao_below_af` to its fields). The LAMMPS layer reads the -vars as text and
hands them to `RunOptions.from_vars`; the Python API (`lammps_agglom.Simulation`) passes its
keywords to `RunOptions.of`. Either way a bad value raises `OptionError` with one line:

    -var NAME VALUE is invalid: it must be RANGE[ (NOTE)]

Validation runs in three layers, each a loop over data rather than code per option:
  1. text -> value (`_parse`): a number where one is expected;
  2. each option alone (`Spec.check`): type (int vs float), finiteness, range or choices;
  3. options together (`CROSS_CHECKS`): e.g. Ao < Af.
Unknown names (`RunOptions.of(..., strict=True)`) are refused with the closest known name.

Imports: engine/params.py's table of the §9 reading choices (so that the kernels' index of each
choice and the accepted -var values are one list; params.py loads numpy only) and formats.py's
columns; chain.py inside `scene_values`. Nothing here loads numba or LAMMPS.
"""
from __future__ import annotations

import difflib
import functools
import math
import numbers
from dataclasses import dataclass, field, fields
from typing import Callable, Optional, Tuple

from .engine.params import READING_CHOICES
from .formats import DUMP_COLUMNS, HISTORY_COLUMNS

INT, FLOAT, CHOICE, TEXT = "int", "float", "choice", "text"
# How LAMMPS calls the engine back (lammps/backend.py): Simulation's and the command line's
# `callback`, not a -var of the input.
CALLBACKS = ("auto", "python", "external")
QV_MAX = 0.35  # random sequential addition jams near 0.38; beyond 0.35 it is impractically slow
# Characters a file -var cannot hold: LAMMPS's variable and dump commands split words at
# blanks, strip quotes, expand $ and cut at #, & continues a line, and in a dump or restart
# name * is the step and % the rank.
FILE_NAME_BAD = " \t\n\"'$&#*%"


class OptionError(ValueError):
    """An invalid option; the message names the -var, the value, the valid range and the fix."""


@dataclass(frozen=True)
class Spec:
    """What one option is. lo/hi bound numbers (open or closed ends); choices list the values
    of a CHOICE (or of an INT such as a 0/1 switch); inf_ok allows an infinite FLOAT; note
    follows the range in messages and docs; scene_field is the `scene.Scene` field it sets;
    defines_scene: a resumed run must repeat it (restart sidecar)."""
    name: str
    default: object
    kind: str
    doc: str
    unit: str = ""
    lo: Optional[float] = None
    hi: Optional[float] = None
    lo_open: bool = False
    hi_open: bool = False
    choices: Tuple = ()
    inf_ok: bool = False
    note: str = ""
    scene_field: Optional[str] = None
    defines_scene: bool = False
    group: str = "run"

    def range_text(self):
        """`must be ...` without the note: 'an integer >= 2', 'in (0, 0.35]', 'exact or ...'."""
        if self.choices:
            return " or ".join(_fmt(c) for c in self.choices)
        if self.kind == TEXT:
            return ("a file name without blanks, quotes or any of $ & # * % (LAMMPS's "
                    "commands split or expand them)")
        head = "an integer " if self.kind == INT else ""
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            return (f"{head}in {'(' if self.lo_open else '['}{_fmt(lo)}, {_fmt(hi)}"
                    f"{')' if self.hi_open else ']'}")
        if lo is not None:
            return f"{head}{'>' if self.lo_open else '>='} {_fmt(lo)}"
        if hi is not None:
            return f"{head}{'<' if self.hi_open else '<='} {_fmt(hi)}"
        return head.strip() or "a number"

    def must(self, value=None):
        """The full rule, as messages and inputs/README.md state it."""
        text = self.range_text()
        if value is not None and self.kind == FLOAT and not self.inf_ok and \
                isinstance(value, float) and not math.isfinite(value):
            text = "finite and " + text
        if self.note:
            text += self.note if self.note[0] in ":;" else f" {self.note}"
        return f"must be {text}"

    def ok(self, value):
        if self.kind == TEXT:
            return isinstance(value, str) and value != "" and \
                not any(c in FILE_NAME_BAD for c in value)
        if self.kind == CHOICE:
            return isinstance(value, str) and (not self.choices or value in self.choices)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if isinstance(value, float) and (math.isnan(value) or (
                math.isinf(value) and not (self.kind == FLOAT and self.inf_ok))):
            return False
        if self.kind == INT and not isinstance(value, int):
            return False
        if self.choices:
            return value in self.choices
        if self.lo is not None and not (value > self.lo if self.lo_open else value >= self.lo):
            return False
        if self.hi is not None and not (value < self.hi if self.hi_open else value <= self.hi):
            return False
        return True

    def check(self, value):
        if not self.ok(value):
            fix = ""
            if self.kind == TEXT and isinstance(value, str) and value:
                fix = "; rename it, e.g. " + "".join("_" if c in FILE_NAME_BAD else c
                                                    for c in value)
            raise OptionError(f"-var {self.name} {value!r} is invalid: it {self.must(value)}{fix}")


def _fmt(v):
    if isinstance(v, str):
        return v
    if isinstance(v, float) and v == int(v) and abs(v) < 1e6:
        return str(int(v))
    return f"{v:g}"


def _opt(default, kind, doc, **kw):
    return field(default=default, metadata=dict(kind=kind, doc=doc, **kw))


_READINGS_DOC = {
    "restructure": "§9 reading: `impact` = bonds tested after every impact (docs/model.md §5); "
                   "`step` = once per step, each sphere's velocity change over all of the step's "
                   "contacts, δt the shortest impact its aggregate had in the step, bonds made in "
                   "the step not tested (unless `bonds_tested all`)",
    "stress_dt": "§9 reading: δt of F_s = 2m|Δv|/δt; `impact` = eq. 8's impact duration, "
                 "`step` = the time step Δt",
    "stress_area": "§9 reading: `bonds` = A_s summed over the tested bonds (docs/model.md §5); "
                   "`one` = one bond's area A_f π a², whatever the number of bonds",
    "contacts": "§9 reading: `sequential` (docs/model.md §6); `prestep` = every impulse from the "
                "pre-step states, applied together, adhesions merged afterwards in contact order, "
                "restructuring once per step as `restructure step`; a cluster of bodies whose "
                "summed impulses would gain energy is resolved sequentially instead (count: "
                "summary `prestep_fallbacks`)",
}


@dataclass
class RunOptions:
    """The options of one run, by -var name; defaults are inputs/agglom.in's (the paper's
    section 6 scene). Numbers are stored as the type of their Spec (int or float)."""
    # --- the scene (docs/model.md section 8)
    Qo: float = _opt(4.0, FLOAT, "V_o / V'_min, V'_min = √(3ζHA_f/(2ρ)) = 4.90 m/s", lo=0,
                     lo_open=True, note="(V_o = Qo * V'_min)", scene_field="Q_o",
                     defines_scene=True, group="scene")
    Qh: float = _opt(0.5, FLOAT, "σ_u / H (inf: bonds never break)", lo=0, inf_ok=True,
                     note="(sigma_u = Qh * H; inf for unbreakable)", scene_field="Q_h",
                     defines_scene=True, group="scene")
    Ns: int = _opt(1000, INT, "number of spheres", lo=2, scene_field="N_s", defines_scene=True,
                   group="scene")
    Qv: float = _opt(0.2, FLOAT, "volume fraction (random packing)", lo=0, hi=QV_MAX,
                     lo_open=True, note=": random packing cannot place spheres denser than that",
                     scene_field="Q_v", defines_scene=True, group="scene")
    L: float = _opt(2e-3, FLOAT, "box side; the radius follows from Qv = 4/3 π r³ Ns / L³",
                    unit="m", lo=0, lo_open=True, note="(m)", scene_field="L", defines_scene=True,
                    group="scene")
    mu: float = _opt(0.3, FLOAT, "friction coefficient (0 skips all friction work)", lo=0,
                     scene_field="mu", defines_scene=True, group="scene")
    seed: int = _opt(12345, INT, "packing and velocity seed (the scene is reproducible by seed)",
                     lo=0, scene_field="seed", defines_scene=True, group="scene")
    Tmax: float = _opt(50.0, FLOAT, "limit of T = t V_o / d_o, d_o = L/(Ns Qv)^(1/3)", lo=0,
                       lo_open=True, note="(T = t V_o / d_o)")
    steps: int = _opt(100000000, INT, "step limit", lo=1)
    dt_factor: float = _opt(0.05, FLOAT, "Δt = dt_factor · r / V_o (the paper's 1/20)", lo=0,
                            hi=0.5, lo_open=True, note="(dt = dt_factor r / V_o)", scene_field="dt_factor",
                            defines_scene=True, group="scene")
    Qk: float = _opt(1e-4, FLOAT, "stop when the centre-of-mass-frame KE ≤ Qk · KE₀ (`fix halt`); "
                     "a stopping rule like Tmax, which a resume may change",
                     lo=0, hi=1, lo_open=True, hi_open=True, scene_field="Q_k", group="scene")
    summary: str = _opt("summary.json", TEXT, "JSON run summary written at the end",
                        group="output")
    history: str = _opt("history.csv", TEXT, f"columns `{','.join(HISTORY_COLUMNS)}`, one row "
                        "every 1 % of the run", group="output")
    dump_every: int = _opt(0, INT, "dump period in steps, 0 = no dump; columns "
                           f"`{' '.join(DUMP_COLUMNS)}`, plus `DUMP.json` with the scene",
                           lo=0, note="(0 = no dump)", group="output")
    dump_file: str = _opt("dump.agglom", TEXT, "dump file name", group="output")
    thermo_every: int = _opt(100, INT, "thermo period in steps; columns step, T, Q_a, Q_b, "
                             "aggregates, KE/KE₀, impacts", lo=1, group="output")
    contact_skin: float = _opt(0.6, FLOAT, "LAMMPS's neighbor skin: the candidate pairs are "
                               "LAMMPS's neighbor list, pair cutoff 2 a_max plus this skin (speed "
                               "knob; results do not depend on it). Keep the input's `neigh_modify "
                               "every 1 delay 0 check yes`: the engine relies on LAMMPS rebuilding "
                               "the list before any sphere has moved half the skin. Its "
                               "neighbor and atom-sort bins are one neighbor cutoff (2 a_max + "
                               "skin) wide, not LAMMPS's default of half: eight times fewer "
                               "bins, the same pairs",
                               unit="largest radii", lo=0, hi=4, lo_open=True,
                               note="(in largest radii)")
    max_bonds: int = _opt(12, INT, "bond slots per sphere (an ERROR says when to raise it)", lo=1,
                          hi=64, defines_scene=True)
    radius_ratio: float = _opt(1.0, FLOAT, "largest/smallest radius, log-uniform (1 = the paper); every speed is still V_o with zero total momentum, which needs radius_ratio^3 <= Ns - 1",
                               lo=1, scene_field="radius_ratio", defines_scene=True, group="scene")
    stress_factor: float = _opt(2.0, FLOAT, "the 2 of F_s = 2 m|Δv|/δt (docs/model.md §5, §9 "
                                "option)", lo=0, lo_open=True, defines_scene=True, group="model")
    bonds_tested: str = _opt("pre-existing", CHOICE, "bonds tested after an impact: `pre-existing` "
                             "(docs/model.md §5) or `all` (§9 option)",
                             choices=("pre-existing", "all"), defines_scene=True, group="model")
    friction_cap: int = _opt(1, INT, "1 = docs/model.md's cap, 0 = the paper's uncapped friction",
                             choices=(0, 1), defines_scene=True, group="model")
    restitution: str = _opt("exact", CHOICE, "`exact` closed form or the paper's `fixed-point` "
                            "(relaxed, TOL_e = `tol_e`)", choices=("exact", "fixed-point"),
                            defines_scene=True, group="model")
    # --- material (paper section 6)
    H: float = _opt(400e6, FLOAT, "hardness", unit="Pa", lo=0, lo_open=True, note="(Pa)",
                    scene_field="H", defines_scene=True, group="material")
    zeta: float = _opt(4e-4, FLOAT, "yield strain ζ", lo=0, lo_open=True, note="(yield strain)",
                       scene_field="zeta", defines_scene=True, group="material")
    Ao: float = _opt(0.1, FLOAT, "contact-area fraction A_o where plasticity starts, Ao < Af",
                     lo=0, scene_field="A_o", defines_scene=True, group="material")
    Af: float = _opt(0.6, FLOAT, "fully plastic contact-area fraction A_f", lo=0, hi=1,
                     lo_open=True, note="(fully plastic contact-area fraction)", scene_field="A_f",
                     defines_scene=True, group="material")
    rho: float = _opt(6000.0, FLOAT, "density", unit="kg/m³", lo=0, lo_open=True,
                      note="(kg/m^3)", scene_field="rho", defines_scene=True, group="material")
    # --- long jobs and checks
    restart_every: int = _opt(0, INT, "write `restart.agglom.<step>` with its sidecar `.json` "
                              "and bodies file `.bodies` every K steps (0 = none); a run keeps "
                              "its last two", lo=0,
                              note="(0 = no restart files)", group="output")
    resume: str = _opt("none", TEXT, "continue from this restart file; give the same scene -vars "
                       "(docs/reliability.md)", group="output")
    check_energy: int = _opt(0, INT, "1 = check every impact's energy balance (stress runs; "
                             "summary keys `energy_*`)", choices=(0, 1))
    tol_e: float = _opt(0.1, FLOAT, "TOL_e of the fixed point (the paper's 0.1; no effect with "
                        "`exact`)", lo=0, hi=1, lo_open=True, hi_open=True,
                        note="(used by -var restitution fixed-point)", group="model")
    # --- docs/model.md section 9 readings; the first choice is the literal rule
    restructure: str = _opt("impact", CHOICE, _READINGS_DOC["restructure"],
                            choices=READING_CHOICES["restructure"], group="reading",
                            note="(docs/model.md section 9; inputs/README.md)")
    stress_dt: str = _opt("impact", CHOICE, _READINGS_DOC["stress_dt"],
                          choices=READING_CHOICES["stress_dt"], group="reading",
                          note="(docs/model.md section 9; inputs/README.md)")
    stress_area: str = _opt("bonds", CHOICE, _READINGS_DOC["stress_area"],
                            choices=READING_CHOICES["stress_area"], group="reading",
                            note="(docs/model.md section 9; inputs/README.md)")
    contacts: str = _opt("sequential", CHOICE, _READINGS_DOC["contacts"],
                         choices=READING_CHOICES["contacts"], group="reading",
                         note="(docs/model.md section 9; inputs/README.md)")
    # --- inputs/chain_impact.in: docs/model.md section 7's experiment (lammps_agglom/chain.py)
    scene: str = _opt("volume", CHOICE, "`volume` (agglom.in) or `chain` (chain_impact.in)",
                      choices=("volume", "chain"), defines_scene=True, group="chain")
    N: int = _opt(4, INT, "chain scene: spheres in the chain", lo=1, group="chain")
    V: float = _opt(5.0, FLOAT, "chain scene: speed of striker and chain", unit="m/s", lo=0,
                    lo_open=True, note="(m/s)", group="chain")
    M: int = _opt(1, INT, "chain scene: spheres in the striker", lo=1,
                  note="(spheres in the striker)", group="chain")
    b: float = _opt(0.0, FLOAT, "chain scene: striker's sideways offset (0 = head-on)",
                    unit="radii", lo=0, hi=2, hi_open=True,
                    note="radii (the striker's sideways offset; 2 or more would miss the chain)",
                    group="chain")

    def __post_init__(self):
        # numbers are checked as their option's type (an integral float is an INT option's
        # int, an int a FLOAT option's float), so that a message reads the same from the input
        # file and from the API and an integer keeps every digit (a seed beyond 2^53)
        for spec in specs().values():
            setattr(self, spec.name, as_kind(spec, getattr(self, spec.name)))
        self.validate()

    # ------------------------------------------------------------------ construction
    @classmethod
    def of(cls, strict=True, **values):
        """Options from -var names as keywords (numbers or text). The chain scene starts
        from CHAIN_DEFAULTS. strict: an unknown name is an OptionError naming the closest."""
        known = specs()
        for name in values:
            if name not in known:
                if strict:
                    raise OptionError(unknown_message(name))
        values = {k: _parse(known[k], v) if isinstance(v, str) else v
                  for k, v in values.items() if k in known}
        if values.get("scene") == "chain":
            values = dict(CHAIN_DEFAULTS, **values)
        return cls(**values)

    @classmethod
    def from_vars(cls, raw, strict=False):
        """Options from the -var texts of a LAMMPS input ({name: text}; absent = default)."""
        known = specs()
        values = {}
        for name, text in raw.items():
            if name in known:
                values[name] = _parse(known[name], text)
            elif strict:
                raise OptionError(unknown_message(name))
        return cls.of(strict=False, **values)

    def validate(self):
        for spec in specs().values():
            spec.check(getattr(self, spec.name))
        for check in CROSS_CHECKS:
            check(self)
        return self

    # ------------------------------------------------------------------ views
    def as_vars(self):
        """{-var name: text} that gives these options to inputs/agglom.in."""
        return {s.name: _text(getattr(self, s.name)) for s in specs().values()}

    def changed(self):
        """{-var name: value} of the options that differ from their default."""
        return {n: getattr(self, n) for n, s in specs().items() if getattr(self, n) != s.default}

    @property
    def readings(self):
        """The §9 readings {name: value}, in engine/params.py's order."""
        return {k: getattr(self, k) for k in READING_CHOICES}

    def recorded(self):
        """The options that define the run, as the summary's and the dump sidecar's `scene`
        block records them: every option but the output ones (and the chain scene's own only
        in that scene). (spec, key): key is the scene.Scene field where the option sets one,
        else the -var name."""
        out = []
        for s in specs().values():
            if s.group == "output" or (s.group == "chain" and self.scene != "chain"):
                continue
            out.append((s, s.scene_field or s.name))
        return out

    def scene_values(self):
        """{scene.Scene field: value}; the chain scene's derived box, count and speed."""
        out = {s.scene_field: getattr(self, s.name) for s in specs().values() if s.scene_field}
        if self.scene == "chain":
            from .chain import chain_values
            out.update(chain_values(self))
        return out


@functools.lru_cache(maxsize=None)
def _spec_table():
    return tuple(Spec(name=f.name, default=f.default, **f.metadata) for f in fields(RunOptions))


def specs():
    """{-var name: Spec} in RunOptions' field order (the order of inputs/agglom.in)."""
    return {s.name: s for s in _spec_table()}


def default(name):
    return specs()[name].default


def as_kind(spec, value):
    """A number as its option's type where that loses nothing: an INT option's integral
    float becomes an int (1e7 -> 10000000), a FLOAT option's int a float. Anything else
    (1.5 for an INT, inf, text) stays as it is, for Spec.check to refuse."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return value
    if isinstance(value, numbers.Integral):
        value = int(value)  # numpy integers too
    elif not isinstance(value, float):
        value = float(value)
    if spec.kind == INT:
        return int(value) if isinstance(value, float) and value.is_integer() else value
    if spec.kind == FLOAT and isinstance(value, int):
        return float(value)
    return value


def _parse(spec, text):
    """A -var's text as a value: an integer literal of an INT option exactly (int(), not
    through a float, which keeps 53 bits), any other number as a float."""
    text = str(text).strip()
    if spec.kind in (CHOICE, TEXT):
        return text
    if spec.kind == INT:
        try:
            return int(text)
        except ValueError:
            pass
    try:
        return float(text)
    except ValueError:
        raise OptionError(f"-var {spec.name} {text!r} is not a number; give e.g. "
                          f"-var {spec.name} {_fmt(spec.default)}") from None


def _text(v):
    return v if isinstance(v, str) else repr(v)


def check_callback(callback):
    """Simulation's and the command line's callback choice (lammps/backend.py)."""
    if callback not in CALLBACKS:
        raise OptionError(f"callback {callback!r} is invalid: it must be "
                          f"{', '.join(CALLBACKS[:-1])} or {CALLBACKS[-1]} (how LAMMPS calls the "
                          "engine back: python = fix python/move, external = fix external, "
                          "auto = python where LAMMPS has its PYTHON package)")


def repeated_message(name, values):
    """A -var given more than once (lmp keeps the first value, argparse the last)."""
    shown = " and ".join(repr(v) if not v or " " in v else v for v in values)
    times = "twice" if len(values) == 2 else f"{len(values)} times"
    return (f"-var {name} is given {times} ({shown}): LAMMPS would take the first "
            f"value and lammps-agglom run the last; give each -var once")


def unknown_message(name):
    close = difflib.get_close_matches(name, list(specs()), n=1, cutoff=0.5)
    hint = f"did you mean -var {close[0]}?" if close else "inputs/README.md lists them"
    return f"-var {name} is unknown: no option has that name; {hint}"


# ---------------------------------------------------------------------- cross-option checks
def ao_below_af(ao, af, names=("Ao", "Af")):
    """The rule 0 <= Ao < Af, as a message's end ("must satisfy ..."), or None where it holds.
    impact.Material applies it to its fields A_o, A_f (names)."""
    if 0 <= ao < af:
        return None
    return f"must satisfy 0 <= {names[0]} < {names[1]} = {af!r}"


def _ao_below_af(o):
    rule = ao_below_af(o.Ao, o.Af)
    if rule:
        raise OptionError(f"-var Ao {o.Ao!r} is invalid: it {rule}")


def _radius_ratio_against_ns(o):
    # masses a^3 span at most radius_ratio^3: with Ns - 1 >= that no sphere outweighs all the
    # others together, so speeds V_o with zero momentum exist (scene.generate)
    n = int(o.N + o.M if o.scene == "chain" else o.Ns)  # the chain scene's count is N + M
    if o.radius_ratio != 1 and o.radius_ratio ** 3 > n - 1:
        raise OptionError(
            f"-var radius_ratio {o.radius_ratio!r} is invalid with -var Ns {n!r}: "
            f"it must satisfy radius_ratio^3 <= Ns - 1 = {n - 1}, or the "
            "heaviest sphere may outweigh all the others and equal speeds V_o cannot sum "
            "to zero momentum; raise Ns or lower radius_ratio")


def _energy_check_literal(o):
    if o.check_energy and any(v != READING_CHOICES[k][0] for k, v in o.readings.items()):
        raise OptionError("-var check_energy 1 checks the literal (default) readings only: "
                          "leave restructure, stress_dt, stress_area and contacts at their defaults")


# Checks that involve several options, run after every option passed alone. radius_ratio
# against L is not here: it needs the derived radius (scene.Scene.derive).
CROSS_CHECKS: Tuple[Callable[[RunOptions], None], ...] = (_ao_below_af, _energy_check_literal,
                                                          _radius_ratio_against_ns)

# inputs/chain_impact.in's own defaults (the rest are RunOptions'); Tmax is no limit there.
CHAIN_DEFAULTS = dict(seed=1, steps=60, Qk=1e-12, thermo_every=20, dump_file="dump.chain",
                      Tmax=1e9)


def readme_table(group="volume"):
    """inputs/README.md's table of the variables of agglom.in (group "volume") or of the
    chain scene's own ones (group "chain"); tests/unit/test_options.py checks the README holds it
    (its failure message prints the table to paste)."""
    rows = ["| variable | default | type | valid | unit | meaning |", "|---|---|---|---|---|---|"]
    for s in specs().values():
        if (s.group == "chain") != (group == "chain"):
            continue
        if s.kind == TEXT:
            rule = "file name" if s.name != "resume" else "none or a restart file"
        elif s.name == "Ao":
            rule = "≥ 0 and < Af"
        else:
            rule = s.range_text().replace(">=", "≥").replace("<=", "≤")
            rule = rule.replace("an integer ", "").replace("in ", "")
        rows.append(f"| `{s.name}` | {_fmt_default(s.default)} | {s.kind} | {_md(rule)} | "
                    f"{s.unit} | {_md(s.doc)} |")
    return "\n".join(rows)


GROUP_TITLES = {"scene": "the scene (docs/model.md section 8)", "run": "the run",
                "output": "outputs and long jobs", "model": "model options",
                "material": "material (paper section 6)",
                "reading": "docs/model.md section 9 readings (the first value is the literal rule)",
                "chain": "the chain scene (-var scene chain, inputs/chain_impact.in)"}


def help_text(width=92):
    """The -vars as `lammps-agglom run --help` lists them: by group, each with its default,
    its valid values and its meaning."""
    import textwrap
    groups = {}
    for s in specs().values():
        groups.setdefault(s.group, []).append(s)
    out = []
    for group, members in groups.items():
        out.append(f"{GROUP_TITLES.get(group, group)}:")
        for s in members:
            unit = f" {s.unit}" if s.unit and s.unit not in s.must() else ""
            head = f"  -var {s.name} (default {_fmt_default(s.default)}{unit}): {s.must()}"
            out += textwrap.wrap(head, width, subsequent_indent="      ",
                                 break_on_hyphens=False)
            out += textwrap.wrap(s.doc, width, initial_indent="      ",
                                 subsequent_indent="      ", break_on_hyphens=False)
    return "\n".join(out)


def _fmt_default(v):
    if isinstance(v, str):
        return v
    text = f"{v:g}"
    return text.replace("e+0", "e").replace("e-0", "e-").replace("e+", "e")


def _md(text):
    return text.replace("|", "\\|")

