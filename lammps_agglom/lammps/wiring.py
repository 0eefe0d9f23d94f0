"""The LAMMPS commands that set a run up and run it, written once, for each scene and backend.

A run is the same sequence on both callback mechanisms (lammps/backend.py): the box, the
per-atom storage, the scene, the neighbor list the engine reads its candidate pairs from, the
callbacks, the thermo columns and the stop test, the dump and restarts, the run, the summary.
`commands(scene, backend)` gives that sequence:
- `python` (fix python/move): the text of inputs/agglom.in (scene `volume`) and
  inputs/chain_impact.in (scene `chain`) from their `units` line on, comments included;
  `input_body()` joins it. The input files are readable LAMMPS inputs that hold this text, and
  tests/lammps/test_wiring.py checks them against it (`python -m lammps_agglom.lammps.wiring
  --write` rewrites them), as it checks bench/baseline.in and tests/inputs/*.in for the blocks
  they share (`per_atom_fixes`, ...).
- `external` (fix external): the same commands, one line each (an `if` with its commands on one
  line), and in place of the input's `python ... invoke` lines the names of the layer's Python
  steps (`Hook`), which lammps/external.py calls.
The variables the commands use (`${agglom_*}`) are defined by agglom_setup (lammps/commands.py);
`${max_bonds}` is the -var.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..formats import dump_columns_text
from .backend import EXTERNAL, PYTHON, input_file

PAIRS_COMPUTE = "agglom_pairs"  # compute property/local natom1 natom2 (the neighbor list)
MOVE_FIX = "agglom_move"        # the fix that calls the engine back (python/move or external)
END_LABEL = "agglom_end"        # the label that ends the input files (lammps/lib.py fail_setup)
XN = "agglom_xn"                # fix external: d2 per-atom copy of x(n) on dump steps
# thermo columns: (variable, function of lammps/fix.py); the stop test (fix halt) reads "done"
THERMO = (("T", "v_T"), ("Qa", "v_Qa"), ("Qb", "v_Qb"), ("Nagg", "v_aggregates"),
          ("KE", "v_ke_ratio"), ("impacts", "v_impacts"))
STOP = ("done", "v_done")


class Hook(str):
    """A step of the layer in Python (external backend): setup, scene, callback, fix, finish."""


class If:
    """LAMMPS's `if "COND" then "..." [else "..."]`: one line, or continued with & in a file."""

    def __init__(self, cond, then, orelse=()):
        self.cond, self.then, self.orelse = cond, tuple(then), tuple(orelse)

    def line(self):
        out = f'if "{self.cond}" then ' + " ".join(f'"{c}"' for c in self.then)
        if self.orelse:
            out += " else " + " ".join(f'"{c}"' for c in self.orelse)
        return out

    def text(self):
        """The input-file form: a lone `then` command stays on the first line, the others go
        on continuation lines."""
        if len(self.then) == 1 and not self.orelse:
            return self.line()
        first = f'if "{self.cond}" then'
        rest = []
        if len(self.then) == 1:
            first += f' "{self.then[0]}"'
        else:
            rest += self.then
        if self.orelse:
            first += " else"
            rest += self.orelse
        return " &\n".join([first] + [f'  "{c}"' for c in rest])


# The per-atom copies of the aggregates' records of sidecar formats 1 to 3 (d2_body 12,
# d2_axes 12, d2_frame 14): no longer defined or read; atoms.check_input names them where a
# user's input still defines them.
OLD_RECORD_FIXES = dict(agglom_body=12, agglom_axes=12, agglom_frame=14)  # ID: doubles


def per_atom_fixes(max_bonds="${max_bonds}"):
    """The per-atom storage: aggregate id, offset in the body's frame, bond partners,
    member-list order (docs/engine.md). The aggregates' records are not per atom."""
    return f"fix             agglom all property/atom i_agg d2_off 3 i2_bond {max_bonds} i_nxt"


BOX = """units           si
atom_style      sphere
atom_modify     map array
boundary        p p p"""

NEW_BOX = ("region          box block 0 ${agglom_L} 0 ${agglom_L} 0 ${agglom_L}",
           "create_box      1 box")

NEIGHBOR = """pair_style      zero ${agglom_cut}
pair_coeff      * *
neighbor        ${agglom_skin} bin
neigh_modify    every 1 delay 0 check yes binsize ${agglom_bin}
atom_modify     sort 1000 ${agglom_bin}
timestep        ${agglom_dt}"""

PAIRS = f"compute         {PAIRS_COMPUTE} all property/local natom1 natom2"


def python_functions():
    """The input's `python ... here` block: the layer's functions that LAMMPS calls, by the
    names the input gives them, then agglom_setup invoked."""
    funcs = ", ".join(f for _, f in THERMO + (STOP,))
    return ('python agglom_setup input 1 SELF format p here """\n'
            "from lammps_agglom.lammps import setup as agglom_setup, create_scene as agglom_scene\n"
            "from lammps_agglom.lammps import post_force as agglom_post_force, finish as "
            "agglom_finish\n"
            f"from lammps_agglom.lammps import {funcs}\n"
            '"""\n'
            "python agglom_setup invoke")


def _invoke(name):
    return f"python {name} input 1 SELF format p exists\npython {name} invoke"


def commands(scene="volume", backend=PYTHON):
    """The run's commands in order (see the module docstring): text (python), or one-line
    commands and Hooks (external)."""
    py = backend == PYTHON
    if backend not in (PYTHON, EXTERNAL):
        raise ValueError(f"backend {backend!r}: it must be {PYTHON} or {EXTERNAL}")
    volume = scene != "chain"

    def block(*items):  # a python-input paragraph, or its commands one by one
        for item in items:
            if isinstance(item, If):
                yield item.text() if py else item.line()
            elif py or isinstance(item, Hook):
                yield item
            else:
                yield from (c for c in item.splitlines() if c and not c.startswith("#"))

    yield from block(BOX)
    yield "" if py else Hook("setup")
    if py:
        yield python_functions()
        yield ""
    if volume:
        yield from block(If("${agglom_resume} > 0", ["read_restart ${agglom_resume_file}"],
                            NEW_BOX))
        comment = ("# durable per-atom state: aggregate id, body-frame offset, bond partners, "
                   "member-list order\n# (defined after read_restart with the same ID, its "
                   "values come back; the aggregates' records\n# come from the restart's "
                   "bodies file)")
    else:
        yield from block("\n".join(NEW_BOX))
        comment = ("# durable per-atom state: aggregate id, body-frame offset, bond partners, "
                   "member-list order")
    yield from block(comment, per_atom_fixes(), _invoke("agglom_scene") if py else Hook("scene"))
    yield from block("", NEIGHBOR, PAIRS, "")
    if py:
        yield ("fix             agglom_move all python/move lammps_agglom.lammps.AgglomFix\n"
               "fix             agglom_contacts all python/invoke 1 post_force "
               "agglom_post_force\n")
        yield "\n".join(f"python {f} return v_{v} format f exists" for v, f in THERMO + (STOP,))
        yield "\n".join(f"variable        {v} python {f}" for v, f in THERMO + (STOP,))
    else:
        yield f"fix             {MOVE_FIX} all external pf/callback 1 1"
        yield Hook("callback")
        yield from (f"variable        {v} internal 0" for v, _ in THERMO + (STOP,))
    yield from block("thermo_style    custom step " + " ".join(f"v_{v}" for v, _ in THERMO),
                     "thermo_modify   norm no",
                     "thermo          ${agglom_thermo}",
                     "fix             agglom_stop all halt 1 v_done > 0.5 error continue", "")
    append = " append ${agglom_dump_append}" if volume else ""
    if py:
        dump = [f"dump agglom_dump all custom ${{agglom_dump_every}} ${{agglom_dump_file}} "
                "${agglom_dump_columns}", f"dump_modify agglom_dump sort id{append}"]
    else:
        # the dump writes x(n), kept by the callback in d2_agglom_xn (lammps/external.py)
        xn = " ".join(f"d2_{XN}[{k}]" for k in (1, 2, 3))
        dump = [f"fix             agglom_dumpx all property/atom d2_{XN} 3",
                "dump agglom_dump all custom ${agglom_dump_every} ${agglom_dump_file} "
                + dump_columns_text().replace("x y z", xn),
                f"dump_modify agglom_dump sort id{append}",
                "dump_modify agglom_dump " + " ".join(
                    f"colname d2_{XN}[{k}] {c}" for k, c in ((1, "x"), (2, "y"), (3, "z")))]
    yield from block(If("${agglom_dump_every} > 0", dump), "")
    if volume:
        yield from block("# restart files go to restart.agglom.<step>.part and are renamed once "
                         "LAMMPS has closed them",
                         If("${agglom_restart_every} > 0",
                            ["restart ${agglom_restart_every} ${agglom_restart_file}.*"
                             "${agglom_restart_part}"]))
    if not py:
        yield Hook("fix")
    yield from block("run             ${agglom_nsteps}" + (" upto" if volume else ""), "")
    yield from block(_invoke("agglom_finish") if py else Hook("finish"))
    if py:
        yield ("\n# the end of the input: a failure in agglom_setup or agglom_scene of an "
               "in-process run\n# (lammps_agglom.Simulation) jumps here instead of quitting "
               f"the caller's process\nlabel           {END_LABEL}")


def input_body(scene="volume"):
    """The text of the scene's input file from its `units` line to its end."""
    return "\n".join(commands(scene, PYTHON)) + "\n"


def head_of(text):
    """An input file's text before its `units` line: comments and `variable ... index` lines."""
    return text[:text.index(BOX.split("\n")[0])]


def _main(argv=None):
    p = argparse.ArgumentParser(prog="python -m lammps_agglom.lammps.wiring",
                                description="Check, or rewrite, the commands of the input "
                                "files (inputs/ and lammps_agglom/inputs/) against this module.")
    p.add_argument("--write", action="store_true", help="rewrite the files that differ")
    args = p.parse_args(argv)
    root = Path(__file__).resolve().parents[2]
    differ = []
    for scene in ("volume", "chain"):
        name = input_file(PYTHON, scene).name
        for path in (root / "inputs" / name, input_file(PYTHON, scene)):
            text = path.read_text()
            want = head_of(text) + input_body(scene)
            if text != want:
                differ.append(path)
                if args.write:
                    path.write_text(want)
    for path in differ:
        print(f"{path}: {'rewritten' if args.write else 'differs'}")
    return 1 if differ and not args.write else 0


if __name__ == "__main__":
    sys.exit(_main())
