"""Per-atom arrays in and out of LAMMPS, and the candidate pairs from its neighbor list."""
from __future__ import annotations

import numpy as np

from ..engine import state as kstate
from ..engine.contacts import candidate_pairs
from ..engine.exchange import decode_images, write_atoms
from ..formats import RESTART_BODIES, RESTART_FILE
from .lib import AgglomError, comm_of, gather_rows
from .wiring import OLD_RECORD_FIXES, PAIRS_COMPUTE, per_atom_fixes

FIX_PROPERTY = "agglom"          # fix property/atom ID holding the durable per-atom state


def atom_views(lmp):
    """(x, tag, image, nlocal) of the local atoms as numpy views of LAMMPS's arrays. Atoms
    migrate, are sorted and are reallocated only when LAMMPS rebuilds its neighbor lists, so
    the views are kept until then (post_force drops them): fetching image alone costs 30 us."""
    npy = lmp.numpy
    return (npy.extract_atom("x"), npy.extract_atom("id"), npy.extract_atom("image"),
            lmp.extract_global("nlocal"))


def owned_and_ghosts(lmp):
    """(own, ghosts) as tag - 1: LAMMPS's local and ghost atoms (the decomposed engine's)."""
    nlocal, nghost = lmp.extract_global("nlocal"), lmp.extract_global("nghost")
    # the numpy view is sized nlocal unless told: the ghosts follow the local atoms
    tag = lmp.numpy.extract_atom("id", nelem=nlocal + nghost)
    tag = np.asarray(tag[:nlocal + nghost], dtype=np.int64) - 1
    return tag[:nlocal], tag[nlocal:]


def atom_arrays(lmp, nlocal, max_bonds):
    from lammps import LAMMPS_DOUBLE_2D
    npy = lmp.numpy
    arr = dict(tag=npy.extract_atom("id"), x=npy.extract_atom("x"), v=npy.extract_atom("v"),
               omega=npy.extract_atom("omega"), radius=npy.extract_atom("radius"),
               rmass=npy.extract_atom("rmass"), image=npy.extract_atom("image"))
    for name in ("radius", "rmass", "omega"):
        if arr[name] is None:
            raise AgglomError(f"atom_style has no '{name}': use atom_style sphere")
    arr["agg"] = npy.extract_atom("i_agg")
    arr["off"] = npy.extract_atom("d2_off", LAMMPS_DOUBLE_2D, nlocal, 3)
    arr["bonds"] = _int_columns(lmp, "i2_bond", nlocal, max_bonds)
    arr["nxt"] = npy.extract_atom("i_nxt")
    if any(arr[k] is None for k in ("agg", "off", "bonds", "nxt")):
        raise AgglomError(f"fix property/atom is missing or incomplete: {fix_hint(max_bonds)}")
    return arr


def _int_columns(lmp, name, nlocal, ncols):
    """An int per-atom array of fix property/atom as an (nlocal, ncols) view. The numpy
    wrapper of LAMMPS reads a one-column 2D array (-var max_bonds 1) as a 1D one through
    the row-pointer array itself, so that case is read from the first row's data."""
    from lammps import LAMMPS_INT_2D
    if ncols > 1:
        return lmp.numpy.extract_atom(name, LAMMPS_INT_2D, nlocal, ncols)
    import ctypes
    raw = lmp.extract_atom(name, LAMMPS_INT_2D)
    if not raw or nlocal == 0:
        return None if not raw else np.zeros((0, 1), dtype=np.int32)
    data = ctypes.cast(raw[0], ctypes.POINTER(ctypes.c_int32 * nlocal)).contents
    return np.frombuffer(data, dtype=np.int32).reshape(nlocal, 1)


def fix_hint(max_bonds):
    return (f"define '{' '.join(per_atom_fixes(max_bonds).split())}' before agglom_scene, as "
            "inputs/agglom.in does")


def check_input(lmp, max_bonds):
    """The parts of a user's own input the layer relies on: atom style and durable storage.
    Returns a line naming the per-atom record fixes of versions before sidecar format 4 that
    the input still defines (no longer read: they only take memory), or None."""
    for flag in ("radius_flag", "rmass_flag", "omega_flag"):
        if not lmp.extract_setting(flag):
            raise AgglomError("the atom style has no per-atom radius, mass and spin: use "
                              "'atom_style sphere' (inputs/agglom.in)")
    if not lmp.has_id("fix", FIX_PROPERTY):
        raise AgglomError(f"fix {FIX_PROPERTY} (property/atom) is missing: {fix_hint(max_bonds)}")
    old = [name for name in OLD_RECORD_FIXES if lmp.has_id("fix", name)]
    if not old:
        return None
    nbytes = 8 * sum(OLD_RECORD_FIXES[name] for name in old)
    return (f"agglom: fix {', '.join(old)} (property/atom): no longer read, the aggregates' "
            f"records are kept in the restart's bodies file ({RESTART_FILE}.<step>"
            f"{RESTART_BODIES}), not on every atom; remove {'them' if len(old) > 1 else 'it'} "
            f"from the input to save {nbytes} bytes an atom")


def write_back(t, arr, nlocal):
    """The tables' per-atom state into LAMMPS's arrays (dump, restart, end of run): v, omega,
    aggregate id, offset, bonds and the member-list order. The aggregates' records are not
    per atom (a restart's bodies file keeps them: lammps/restart.py)."""
    tag = arr["tag"][:nlocal]
    write_atoms(t, tag, nlocal, arr["v"], arr["omega"], arr["agg"], arr["off"], arr["bonds"])
    arr["nxt"][:nlocal] = t.nxt[tag - 1] + 1  # member-list order, for a bit-exact rebuild


def sync_atoms(lmp, run, new=False):
    """Write the durable per-atom state of the local atoms (dump, restart, end of run): from
    the replicated tables, or in a decomposed run from the rank's (lammps/rank_driver.py);
    new: freshly created atoms, whose radius and mass come from the tables too."""
    nlocal = lmp.extract_global("nlocal")
    arr = atom_arrays(lmp, nlocal, run.opts.max_bonds)
    tag = arr["tag"][:nlocal]
    if run.tables is not None:
        t, rows = run.tables, tag - 1
        write_back(t, arr, nlocal)
    else:
        d = run.decomposed  # the rank's rows: the replicated tables' write_back, bit for bit
        rowtag = d.local_rows(tag, arr["tag"].dtype)
        t, rows = d.rank.tables, rowtag[:nlocal] - 1
        d.write_atoms(rowtag, nlocal, arr["v"], arr["omega"], arr["agg"], arr["off"],
                      arr["bonds"], arr["nxt"])
    if new:
        arr["radius"][:nlocal] = t.rad[rows]
        arr["rmass"][:nlocal] = t.mass[rows]


def new_atoms(lmp, run):
    """Radius, mass and durable state of freshly created atoms, from the run's tables (the
    replicated ones, or the rank's in a decomposed run's new scene)."""
    sync_atoms(lmp, run, new=True)


def tables_from_lammps(lmp, max_bonds, box, records=None):
    """Per-atom durable state of all ranks -> rebuilt replicated tables (tables_from_atoms).
    A restart (-var resume) continues bit for bit from its aggregates' `records` (the bodies
    file, state.body_record rows in increasing aggregate id). Without records (read_data) the
    bodies are rebuilt from x, image, v and omega, to round-off, since write_data keeps the
    custom doubles to 6 digits; topology (i_agg, i2_bond, i_nxt) is exact."""
    nlocal = lmp.extract_global("nlocal")
    arr = atom_arrays(lmp, nlocal, max_bonds)
    img = decode_images(np.ascontiguousarray(arr["image"][:nlocal]))
    arr["unwrapped"] = arr["x"][:nlocal] + img * np.asarray(box)
    keys = ("tag", "radius", "rmass", "agg", "off", "bonds", "nxt", "unwrapped", "v", "omega")
    # gathered one array at a time straight from LAMMPS's storage (Allgatherv): no pickled
    # copies of every rank's arrays (about three times the gathered 530 bytes a sphere)
    comm = comm_of(lmp) if lmp.extract_setting("world_size") > 1 else None
    got = [np.ascontiguousarray(arr[k][:nlocal]) for k in keys]
    if comm is not None:
        got = [gather_rows(comm, a) for a in got]
    tag, rad, mass, agg, off, bonds, nxt, pos, vel, omega = got
    if records is None:
        return kstate.tables_from_atoms(tag, pos, rad, mass, agg, off, bonds, None, box,
                                        max_bonds, nxt=nxt, vel=vel, omega=omega)
    return kstate.tables_from_atoms(tag, None, rad, mass, agg, off, bonds, records, box,
                                    max_bonds, nxt=nxt)


def rebuild_candidates(lmp, run):
    """Candidate pairs from this rank's part of LAMMPS's neighbor list, after each of its
    rebuilds. compute property/local lists each pair of the whole box on one rank only, so the
    ranks' candidates together are the box's (fix.post_force merges their touching pairs).
    Memory: the previous list is dropped first, and the rows are read from LAMMPS's own
    storage of the compute, so that a rebuild holds the new list and the rows (plus the
    sort's scratch), not also the old list."""
    from lammps import LMP_SIZE_ROWS, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY
    run.cand = None
    nrows = lmp.extract_compute(PAIRS_COMPUTE, LMP_STYLE_LOCAL, LMP_SIZE_ROWS)
    if nrows:
        local = np.ascontiguousarray(
            lmp.numpy.extract_compute(PAIRS_COMPUTE, LMP_STYLE_LOCAL, LMP_TYPE_ARRAY),
            dtype=np.float64)
    else:
        local = np.zeros((0, 2))
    cand = candidate_pairs(local, run.scene.N_s)
    del local
    run.cand = cand
    run.work.reserve(len(cand))
    run.near.new_candidates(len(cand))
    run.rebuilds += 1
