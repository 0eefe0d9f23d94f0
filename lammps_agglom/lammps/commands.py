"""The three `python ... invoke` commands of inputs/agglom.in: agglom_setup (options, the
run begun, agglom_* variables), agglom_scene (atoms created or restored) and agglom_finish
(per-atom state back, summary)."""
from __future__ import annotations

import numpy as np

from ..chain import chain_scene
from ..engine import state as kstate
from ..formats import RESTART_FILE, dump_columns_text
from ..options import OptionError, RunOptions, specs
from ..scene import generate, scene_of
from . import output, restart
from . import run as runs
from .atoms import check_input, new_atoms, sync_atoms
from .lib import AgglomError, fail_setup, lmp_of, rank, read_vars, string_variable


def _api_run(lmp):
    """The Run that Simulation began for this instance (it passes -var agglom_api 1)."""
    r = runs.current()
    if string_variable(lmp, "agglom_api") == "1" and r is not None and r.api:
        return r
    return None


def setup(ptr):
    """`python agglom_setup invoke`: validate every -var and define the agglom_* variables."""
    lmp = lmp_of(ptr)
    r = _api_run(lmp)
    try:
        if r is None:
            opts = RunOptions.from_vars(read_vars(lmp, specs()))
            r = runs.Run(opts, scene_of(opts))
        if r.opts.resume != "none":
            r.resume = restart.read_sidecar(r.opts.resume, restart.scene_id(r))
    except (OptionError, ValueError, OverflowError) as exc:
        fail_setup(lmp, str(exc), r)
        return
    runs.begin(r)
    r.install_hook()
    opts, scene, d = r.opts, r.scene, r.scene.derived
    if r.resume is not None:
        r.nsteps = max(r.nsteps, r.resume["step"])
    for name, value in [("agglom_dt", d["dt"]), ("agglom_cut", r.cut),
                        ("agglom_skin", opts.contact_skin * r.rmax), ("agglom_nsteps", r.nsteps),
                        ("agglom_dump_every", opts.dump_every), ("agglom_Vo", d["V_o"]),
                        ("agglom_r", d["r"]), ("agglom_thermo", opts.thermo_every),
                        ("agglom_L", scene.L)]:
        lmp.command(f"variable {name} equal {value!r}")
    lmp.command(f"variable agglom_dump_file string {opts.dump_file}")
    lmp.command(f'variable agglom_dump_columns string "{dump_columns_text()}"')
    lmp.command(f"variable agglom_restart_every equal {opts.restart_every}")
    lmp.command(f"variable agglom_restart_file string {RESTART_FILE}")
    lmp.command(f"variable agglom_resume equal {0 if r.resume is None else 1}")
    lmp.command(f"variable agglom_resume_file string {opts.resume}")
    lmp.command(f"variable agglom_dump_append string {'no' if r.resume is None else 'yes'}")
    if rank(lmp) == 0:
        print(f"agglom: Ns={scene.N_s} r={d['r']:.6g} m V_o={d['V_o']:.6g} m/s dt={d['dt']:.6g} s "
              f"d_o={d['d_o']:.6g} m, {r.nsteps} steps at most (T <= {opts.Tmax})", flush=True)


def create_scene(ptr):
    """`python agglom_scene invoke`: create the scene's atoms and their durable state, or
    with -var resume rebuild them from the restart file and its sidecar."""
    lmp = lmp_of(ptr)
    r = runs.current()
    if r is None or r.failed:
        fail_setup(lmp, "agglom_setup was not run before agglom_scene: use inputs/agglom.in "
                        "as the template", r)
        return
    r.rank = rank(lmp)
    opts, scene = r.opts, r.scene
    try:
        check_input(lmp, opts.max_bonds)
        if r.resume is not None:
            restart.resume(lmp, r)
            output.write_meta(r)
            return
    except AgglomError as exc:
        fail_setup(lmp, str(exc), r)
        return
    try:
        pos, rad, vel = (chain_scene(scene, opts.M, opts.b) if opts.scene == "chain"
                         else generate(scene))
    except OptionError as exc:
        fail_setup(lmp, str(exc), r)
        return
    n = scene.N_s
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, pos.ravel().tolist(),
                     vel.ravel().tolist())
    if lmp.get_natoms() != n:
        fail_setup(lmp, f"created {lmp.get_natoms()} of {n} atoms: box and scene disagree", r)
        return
    t = kstate.free_spheres(pos, rad, vel, np.zeros((n, 3)), scene.rho, [scene.L] * 3,
                            opts.max_bonds)
    if opts.scene == "chain":
        M = opts.M
        if M > 1:
            kstate.bond_chain(t, np.arange(0, M))
        if n - M > 1:
            kstate.bond_chain(t, np.arange(M, n))
    r.tables = t
    try:
        new_atoms(lmp, t, opts.max_bonds)
    except AgglomError as exc:
        fail_setup(lmp, str(exc), r)
        return
    output.write_meta(r)


def finish(ptr):
    """`python agglom_finish invoke` after the run: per-atom state back, summary JSON."""
    lmp = lmp_of(ptr)
    r = runs.current()
    if r.failed:
        # the ERROR line is printed; what was written (history rows, dump frames) stays
        if r.api:
            return
        lmp.command("quit 1")
        return
    sync_atoms(lmp, r)
    step = lmp.extract_global("ntimestep")
    output.history_row(r, step)
    every = r.opts.dump_every
    if every and step % every:
        # a run stopped by the energy test: its final state still ends the dump
        lmp.command(f"write_dump all custom {r.opts.dump_file} {dump_columns_text()} "
                    "modify sort id append yes")
    if r.rank == 0:
        restart.commit_restart(r)
        r.summary = output.summary(r, step)
        output.write_summary(r, r.summary)
    # the run stays live: an input may run on after agglom_finish (bench/late.in); the next
    # agglom_setup, or Simulation.run(), ends it

