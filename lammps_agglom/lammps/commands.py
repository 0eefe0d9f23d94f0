"""The three `python ... invoke` commands of inputs/agglom.in: agglom_setup (options, the
run begun, agglom_* variables), agglom_scene (atoms created or restored) and agglom_finish
(per-atom state back, summary)."""
from __future__ import annotations

import signal

import numpy as np

from ..chain import chain_scene
from ..engine import entry
from ..engine import state as kstate
from ..engine.decomposed import first_rows
from ..formats import RESTART_FILE, RESTART_PART, dump_columns_text
from ..options import OptionError, RunOptions, specs
from ..scene import generate, scene_of
from . import checks, lock, output, rank_driver, restart
from . import run as runs
from .atoms import check_input, new_atoms, owned_and_ghosts, sync_atoms
from .fix import error_text
from .lib import (AgglomError, comm_of, fail_setup, give_back_large_blocks, lmp_of,
                  peak_resident, rank, read_vars, say, string_variable)


def _api_run(lmp):
    """The Run that Simulation began for this instance (it passes -var agglom_api 1)."""
    r = runs.current()
    if string_variable(lmp, "agglom_api") == "1" and r is not None and r.api:
        return r
    return None


def setup(ptr):
    """`python agglom_setup invoke`: validate every -var and define the agglom_* variables."""
    lmp = lmp_of(ptr)
    give_back_large_blocks()  # before the scene's arrays: the run's peak memory
    r = _api_run(lmp)
    api = r is not None
    err = None
    try:
        if not api:
            err = (checks.repeated_var() or
                   checks.unknown_vars(own_vars_text=string_variable(lmp, "agglom_own_vars")))
        if err is None:
            if r is None:
                opts = RunOptions.from_vars(read_vars(lmp, specs()))
                r = runs.Run(opts, scene_of(opts))
                r.log_file = checks.command_line_log()
            err = _run_checks(lmp, r)
    except (OptionError, ValueError, OverflowError) as exc:
        err = str(exc)
    except Exception as exc:  # a bug: still one line, on every rank
        err = error_text(exc)
    # every rank checked (the file system or memory of a node may differ): all stop together
    err = _agreed(lmp, err)
    if err is None:
        err = _agreed(lmp, _take_lock(lmp, r))
    if err is not None:
        fail_setup(lmp, err, r)
        return
    runs.begin(r)
    r.install_hook()
    r.install_signals()
    opts, scene, d = r.opts, r.scene, r.scene.derived
    for name, value in [("agglom_dt", d["dt"]), ("agglom_cut", r.cut),
                        ("agglom_skin", opts.contact_skin * r.rmax),
                        ("agglom_bin", checks.lammps_bin(r)), ("agglom_nsteps", r.nsteps),
                        ("agglom_dump_every", opts.dump_every), ("agglom_Vo", d["V_o"]),
                        ("agglom_r", d["r"]), ("agglom_thermo", opts.thermo_every),
                        ("agglom_L", scene.L)]:
        lmp.command(f"variable {name} equal {value!r}")
    lmp.command(f"variable agglom_dump_file string {opts.dump_file}")
    lmp.command(f'variable agglom_dump_columns string "{dump_columns_text()}"')
    lmp.command(f"variable agglom_restart_every equal {opts.restart_every}")
    lmp.command(f"variable agglom_restart_file string {RESTART_FILE}")
    lmp.command(f"variable agglom_restart_part string {RESTART_PART}")
    lmp.command(f"variable agglom_resume equal {0 if r.resume is None else 1}")
    lmp.command(f"variable agglom_resume_file string {opts.resume}")
    lmp.command(f"variable agglom_dump_append string {'no' if r.resume is None else 'yes'}")
    if rank(lmp) == 0:
        say(f"agglom: Ns={scene.N_s} r={d['r']:.6g} m V_o={d['V_o']:.6g} m/s dt={d['dt']:.6g} s "
            f"d_o={d['d_o']:.6g} m, {r.nsteps} steps at most (T <= {opts.Tmax})", r)


def _run_checks(lmp, r):
    """The checks before the box exists (lammps/checks.py): memory, output paths, outputs
    that are one file, resume."""
    opts = r.opts
    here, ranks = _ranks_on_node(lmp)
    r.compiling = not entry.compiled()  # numba's compilation counts where it will happen
    r.memory_estimate = checks.memory_needed(r.scene.N_s, opts.max_bonds, here, ranks,
                                             checks.lammps_bins(r), r.compiling)
    err = checks.too_big(r, here, ranks)
    if err is None:
        err = checks.unwritable_output(opts, rank(lmp))
    if err is None:
        err = checks.colliding_outputs(opts, r.log_file)
    if err is None and opts.resume != "none":
        r.resume = restart.read_sidecar(opts.resume, restart.scene_id(r))
        err = (checks.resume_from_newer_lammps(opts, lmp.version())
               or checks.resume_past_limit(opts, r.resume, r.nsteps)
               or checks.resume_dump_every(opts, r.resume))
    return err


def _agreed(lmp, err):
    """The first rank's error of all ranks' (None if none failed)."""
    if lmp.extract_setting("world_size") > 1:
        comm = comm_of(lmp)
        if comm is not None:
            return next((e for e in comm.allgather(err) if e), None)
    return err


def _take_lock(lmp, r):
    """Rank 0: the run lock of every file the run writes (lammps/lock.py); the message if
    another live run holds one."""
    if rank(lmp) != 0:
        return None
    files = [p for _, _, p in checks.output_files(r.opts, r.log_file)] + [checks.restart_glob()]
    try:
        r.lock, err = lock.acquire(files, " ".join(checks.command_line()))
    except Exception as exc:  # a bug: still one line, on every rank
        return error_text(exc)
    return err


def _ranks_on_node(lmp):
    """(ranks on this node, ranks of the run)."""
    ranks = lmp.extract_setting("world_size")
    if ranks == 1:
        return 1, 1
    try:
        from mpi4py import MPI
        node = comm_of(lmp).Split_type(MPI.COMM_TYPE_SHARED)
        here = node.Get_size()
        node.Free()
        return here, ranks
    except Exception:  # no mpi4py or no shared-memory split: assume every rank here
        return ranks, ranks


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
        unread = check_input(lmp, opts.max_bonds)
        if unread and r.rank == 0:
            say(unread, r)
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
    own_only = rank_driver.scene_path(lmp, r)
    if not own_only:
        # the tables first: they copy pos and vel exactly (t.pos, and t.V of the free
        # spheres), so the scene's own arrays (56 bytes a sphere) are dropped before LAMMPS's
        # atoms exist, and the set-up never holds both with the tables
        t = kstate.free_spheres(pos, rad, vel, np.zeros((n, 3)), scene.rho, [scene.L] * 3,
                                opts.max_bonds)
        pos, rad, vel = t.pos, None, t.V
    _create_atoms(lmp, pos, vel)
    if lmp.get_natoms() != n:
        fail_setup(lmp, f"created {lmp.get_natoms()} of {n} atoms: box and scene disagree", r)
        return
    if own_only:
        # a decomposed run's new scene: the tables of the rank's own atoms alone, made after
        # LAMMPS placed them (no rank holds a table of every sphere at any point)
        r.radius_range = (float(rad.min()), float(rad.max()))
        own = np.sort(owned_and_ghosts(lmp)[0])
        t = kstate.free_spheres(pos, rad, vel, None, scene.rho, [scene.L] * 3,
                                opts.max_bonds, rows=own, capacity=first_rows(len(own)))
        del pos, rad, vel
        rank_driver.start_scene(lmp, r, own, t)
    else:
        del pos, vel
        if opts.scene == "chain":
            M = opts.M
            if M > 1:
                kstate.bond_chain(t, np.arange(0, M))
            if n - M > 1:
                kstate.bond_chain(t, np.arange(M, n))
        r.tables = t
    try:
        new_atoms(lmp, r)
    except AgglomError as exc:
        fail_setup(lmp, str(exc), r)
        return
    output.write_meta(r)


CREATE_CHUNK = 100_000  # tags per create_atoms call: its ctypes copies, 56 bytes an atom
FACE_MARGIN = 1e-6      # of the box side: atoms this near a sub-box face go to both ranks


def _create_atoms(lmp, pos, vel):
    """The scene's atoms, tags 1..n for rows 0..n-1, in the same order on every rank count.

    Each rank hands LAMMPS only the atoms in (or within FACE_MARGIN of) its own sub-box, not
    all n: LAMMPS's create_atoms keeps an atom on the one rank whose half-open sub-box holds
    it after its periodic remap (Domain::ownatom), so an atom on a face that two ranks pass
    is created once, and the margin makes sure the owner is among those that pass it (the
    caller checks get_natoms() == n). The atoms go as numpy memory (memoryview), not as
    Python lists of every atom (about 250 bytes an atom on every rank, the set-up's largest
    allocation before). The chunks run over the same tag ranges on every rank, and every
    rank calls create_atoms for each, also with no atoms of its own: the call is collective
    (it sums natoms over the ranks). Within a chunk the atoms keep tag order, so LAMMPS's
    local arrays are the same as when every rank passed all atoms."""
    n = len(pos)
    mine = _near_subbox(lmp, pos)
    ones = np.ones(CREATE_CHUNK, dtype=np.int32)
    for a in range(0, n, CREATE_CHUNK):
        b = min(n, a + CREATE_CHUNK)
        rows = a + np.flatnonzero(mine[a:b])
        k = len(rows)
        if k == 0:
            # n = 0 with non-empty data: LAMMPS 2021's wrapper reads an empty id list as
            # "no ids" and would then make ids (tag_extend, collective) on this rank alone
            lmp.create_atoms(0, [1], [1], [0.0] * 3, [0.0] * 3)
            continue
        tags = rows + 1  # int64, converted to tagint by the wrapper
        lmp.create_atoms(k, memoryview(tags), memoryview(ones[:k]),
                         memoryview(pos[rows].ravel()), memoryview(vel[rows].ravel()))


def _near_subbox(lmp, pos):
    """(n,) bool: the rows of pos (m) in this rank's sub-box widened by FACE_MARGIN of the box
    side on every face, also through the periodic boundaries (an atom at the box's upper
    face is remapped by LAMMPS to its lower one)."""
    if lmp.extract_setting("world_size") == 1:
        return np.ones(len(pos), dtype=bool)
    lo, hi = np.asarray(lmp.extract_global("sublo")), np.asarray(lmp.extract_global("subhi"))
    boxlo, boxhi = lmp.extract_box()[:2]
    prd = np.asarray(boxhi) - np.asarray(boxlo)
    m = FACE_MARGIN * prd
    mine = np.ones(len(pos), dtype=bool)
    for d in range(3):
        x = pos[:, d]
        near = np.zeros(len(pos), dtype=bool)
        for shift in (0.0, -prd[d], prd[d]):
            y = x + shift
            near |= (y >= lo[d] - m[d]) & (y < hi[d] + m[d])
        mine &= near
    return mine


def finish(ptr):
    """`python agglom_finish invoke` after the run: per-atom state back, summary JSON; after
    an interrupt also the restart of the last step. The collective steps come first, then
    rank 0's writes; their errors (a full disk) are agreed over the ranks, so that all end
    with the one ERROR line."""
    lmp = lmp_of(ptr)
    r = runs.current()
    if r.failed:
        # the ERROR line is printed; what was written (history rows, dump frames) stays
        _release_lock(r)
        if r.api:
            return
        lmp.command("quit 1")
        return
    sync_atoms(lmp, r)
    rank_driver.refresh_printed(r)  # collective in a decomposed run: r.ke as printed
    step = r.stop_step = lmp.extract_global("ntimestep")
    err = None
    if r.interrupted:
        err = _interrupt_restart(lmp, r, step)
        r.restart_file = f"{RESTART_FILE}.{step}"
    every = r.opts.dump_every
    if every and step % every and not r.interrupted:
        # a run stopped by the energy test: its final state still ends the dump (not an
        # interrupted one: its resumed run goes on to the dump's next period)
        lmp.command(f"write_dump all custom {r.opts.dump_file} {dump_columns_text()} "
                    "modify sort id append yes")
    r.memory_peak = _node_peak(lmp, r)
    final = rank_driver.final(r)  # collective in a decomposed run
    if r.rank == 0 and err is None:
        try:
            restart.commit_restart(r)
            output.history_row(r, step)
            r.summary = output.summary(r, step, final)
            output.write_summary(r, r.summary)
        except Exception as exc:
            err = error_text(exc)
    err = _agreed(lmp, err)
    if err is not None:
        if r.rank == 0:
            say(f"ERROR: {err}", r)
        r.failed = err
    _release_lock(r)
    if r.api:
        return
    if r.failed:
        lmp.command("quit 1")
    elif r.interrupted:
        lmp.command(f"quit {128 + signal.Signals[r.interrupted].value}")
    # the run stays live: an input may run on after agglom_finish (bench/late.in); the next
    # agglom_setup, or Simulation.run(), ends it


def _interrupt_restart(lmp, r, step):
    """Every rank: the restart of an interrupted run at its last step. LAMMPS wrote it at
    this step's end when that was a restart step (rank 0's r.pending holds its sidecar);
    otherwise it is written now like the periodic ones (to .part, committed by rank 0 in
    finish). Its sidecar's history ends before the final row finish appends, so that a
    resumed history is the uninterrupted one. Returns rank 0's error of the snapshot, or
    None."""
    err = None
    every = r.opts.restart_every
    # decided from the step, the same on every rank: write_restart is collective, and only
    # rank 0 holds r.pending (a rank-0-only test once left rank 1 alone in write_restart)
    if not (every and step % every == 0):
        records = rank_driver.records(r)  # collective in a decomposed run
        if r.rank == 0:
            try:
                r.pending = restart.snapshot(r, step, records)
            except Exception as exc:
                err = error_text(exc)
        lmp.command(f"write_restart {RESTART_FILE}.{step}{RESTART_PART}")
    return err


def _node_peak(lmp, r):
    """Every rank: the sum of the largest resident sizes of the ranks on rank 0's node."""
    import socket
    peak = peak_resident()
    if r.nranks == 1:
        return peak
    got = comm_of(lmp).allgather((socket.gethostname(), peak))
    return sum(p for host, p in got if host == got[0][0])


def _release_lock(r):
    if r.lock is not None:
        r.lock.release()
        r.lock = None
