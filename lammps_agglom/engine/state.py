"""Filled replicated tables: built from free spheres, chains, reference aggregates or LAMMPS's
atoms, and the per-atom record of a body (the layout itself is in tables.py).

Tables, empty_tables, as_ref and the counter indices are importable from here too (they are
defined in tables.py).
"""
import numpy as np

from .flight import place_all, update_frame
from .records import free_records, member_masses
from .tables import (ADHESIONS, BONDS_BROKEN, FREE_SPHERE_ROTATIONS,  # noqa: F401
                     FRICTION_SKIPPED, IMPACTS, MEMBERS_TOUCHED, MEMBERS_VISITED, NCOUNT,
                     NEAR_PAIRS_LEFT_OUT, REBOUNDS, RESTRUCTURE_SCANS, RESTRUCTURE_SKIPPED,
                     FRAME_POOL, FRAME_ROWS, SMALLER_PARTS, SPLITS, Tables, TablesRef, as_ref,
                     empty_tables, mass_unit_of)
from .topology import set_body_from_members


def free_spheres(pos, rad, vel, omega, rho, box, max_bonds, rows=None, capacity=None):
    """Tables of free spheres (every sphere its own aggregate). SI units; omega None: no
    sphere spins. rows: the tables of these spheres only (tag - 1, in their order; a rank's
    own, ranks.RankTables), row k holding sphere rows[k], with the mass unit of every
    sphere's mass, as the tables of all would have it: their rows are those tables' rows,
    field for field. capacity: tables of this many rows (at least the spheres'), the rows
    past the spheres' holding none (size 0, as RankTables leaves its unused rows): room
    for a decomposed rank's ghosts to come without growing its tables."""
    mass = 4.0 / 3.0 * np.pi * np.asarray(rad) ** 3 * rho
    unit = mass_unit_of(mass)
    if rows is not None:
        pos, rad, vel, mass = (np.asarray(a)[rows] for a in (pos, rad, vel, mass))
        omega = None if omega is None else np.asarray(omega)[rows]
    n = len(rad)
    t = empty_tables(n if capacity is None else max(n, int(capacity)), max_bonds, box, unit)
    t.size[n:] = 0  # no sphere: free_records leaves them
    t.pos[:n] = pos
    t.rad[:n] = rad
    t.mass[:n] = mass
    t.X[:n] = pos
    t.V[:n] = vel
    if omega is not None:  # None: at rest (the tables' zeros)
        t.W[:n] = omega
    t.Ib[:n] = (0.4 * t.mass[:n] * rad ** 2)[:, None]
    t.L[:n] = t.Ib[:n] * t.W[:n]
    free_records(t)
    return t


def _link(t, a, members):
    """Slot a lists `members` in this order (agg, head, tail, nxt, prv); the other slots of
    those spheres are emptied."""
    members = [int(s) for s in members]
    for k, s in enumerate(members):
        t.agg[s] = a
        t.nxt[s] = members[k + 1] if k + 1 < len(members) else -1
        t.prv[s] = members[k - 1] if k > 0 else -1
        if s != a:
            t.size[s] = 0
            t.head[s] = t.tail[s] = -1
    t.head[a], t.tail[a] = members[0], members[-1]


def _add_bond(t, s, b):
    row = sorted(list(t.bonds[s, :t.nbond[s]]) + [b])
    t.bonds[s, :len(row)] = row
    t.nbond[s] = len(row)


def bond_chain(t, members):
    """Bond consecutive spheres of `members` (increasing indices) into one rigid aggregate
    that keeps the motion of its first sphere."""
    members = np.asarray(members, dtype=np.int64)
    a = int(members[0])
    for s, b in zip(members[:-1], members[1:]):
        _add_bond(t, int(s), int(b))
        _add_bond(t, int(b), int(s))
    _link(t, a, members)
    set_body_from_members(t, a, t.V[a].copy(), t.W[a].copy(), t.X[a].copy())


def tables_from_aggregates(placed, max_bonds, box):
    """Tables holding reference aggregates (lammps_agglom.aggregates.Aggregate).

    placed: (aggregate, first_index, shift) triples; sphere k of an aggregate with ids
    [0..n) goes to table index first_index + id and is moved by the vector shift (m). Used
    by the kernel tests and benchmarks that compare the engine with the reference core."""
    placed = [(a, int(first), np.asarray(shift, dtype=float) + np.zeros(3))
              for a, first, shift in placed]
    n = max(first + int(np.max(a.ids)) + 1 for a, first, _ in placed)
    masses = np.concatenate([np.asarray(a.masses, dtype=float) for a, _, _ in placed])
    t = empty_tables(n, max_bonds, box, mass_unit_of(masses))
    for a, first, shift in placed:
        ids = np.sort(np.asarray(a.ids))
        order = [a.index_of(i) for i in ids]
        idx = ids + first
        t.pos[idx] = a.centres[order] + shift
        t.rad[idx] = a.radii[order]
        t.mass[idx] = a.masses[order]
        root = int(idx[0])
        _link(t, root, idx)
        for (i, j) in a.bonds:
            _add_bond(t, i + first, j + first)
            _add_bond(t, j + first, i + first)
        b = a.body
        set_body_from_members(t, root, b.velocity.copy(), b.omega.copy(), b.com + shift)
    return t


# The record of each aggregate as a restart keeps it (body_record's columns), so that a restart
# rebuilds the tables bit for bit: the LAMMPS layer writes the records of all aggregates, in
# increasing id order (aggregate_slots), into the restart's bodies file. M is not stored: the
# exact mass is a function of the members (records.py).
BODY_FIELDS = 3 + 3 + 3 + 3 + 9 + 3 + 9 + 3 + 1 + 1  # X, V, W, L, Q, Ib, P, c, reach, bond_ratio


def frames_of(t, slots, field, plain=0.0):
    """The frame pool's `field` (tables.FRAME_POOL) of the given slots, one row each: a body's
    Q; for P, c, G and h a body's own where its frame is not plain, else `plain` (a plain
    frame's are not kept, tables.Tables.plain: P = 1, c = 0 for a restart's record, zeros
    where tables are compared); a slot without a body: the identity for Q, `plain` else."""
    slots = np.asarray(slots)
    rows = t.frame[slots]
    pool = getattr(t, field)
    kept = rows >= 0
    if field != "Q":
        kept &= ~t.plain[slots]
    out = np.empty((len(slots),) + pool.shape[1:])
    out[:] = np.eye(3) if field == "Q" else plain
    out[kept] = pool[rows[kept]]
    return out


def by_slot(t):
    """Every field of the tables by name, the frame pool's (tables.FRAME_POOL) by slot
    (frames_of: each body's Q, the identity for a slot without a body; the P, c, G and h of
    each body whose frame is not plain, zeros elsewhere); the pool's own bookkeeping
    (tables.FRAME_ROWS) left out. Two tables that hold the same state give equal arrays,
    whatever rows their frames took."""
    out = {f: getattr(t, f) for f in Tables._fields if f not in FRAME_POOL + FRAME_ROWS}
    slots = np.arange(len(t.frame))
    for f in FRAME_POOL:
        out[f] = frames_of(t, slots, f)
    return out


def aggregate_slots(t):
    """The slots that hold an aggregate (a free sphere or a body), in increasing order: the
    rows of a restart's records, which tables_from_atoms reads back in the same order."""
    return np.flatnonzero(t.size > 0)


def body_record(t, slots):
    """(len(slots), BODY_FIELDS) rows of X, V, W, L, Q, Ib, P, c, reach and bond_ratio (0
    where a body has no bond: inf does not survive every reader) for the given slots."""
    slots = np.asarray(slots)
    ratio = np.where(np.isfinite(t.bond_ratio[slots]), t.bond_ratio[slots], 0.0)
    Q = frames_of(t, slots, "Q")
    P = frames_of(t, slots, "P", np.eye(3))
    c = frames_of(t, slots, "c")
    return np.concatenate([t.X[slots], t.V[slots], t.W[slots], t.L[slots],
                           Q.reshape(-1, 9), t.Ib[slots], P.reshape(-1, 9),
                           c, t.reach[slots, None], ratio[:, None]], axis=1)


def tables_from_atoms(tag, pos, rad, mass, agg_id, off, bonds, records, box, max_bonds,
                      nxt=None, vel=None, omega=None):
    """Rebuild the tables from gathered per-atom data (global, any order): the inverse of
    what the layer writes back. tag, agg_id, bonds and nxt are 1-based LAMMPS tags (0 = none).
    nxt (the next sphere of each aggregate's member list) restores the list order (nothing
    computed depends on it: sums over members run in tag order); without it the lists are in
    increasing tag order. With records (a restart: one row of body_record's columns per
    aggregate, in increasing aggregate id order, at full precision) pos is not used: positions
    follow from the records exactly as free flight places them. With records None (a data
    file: write_data keeps custom doubles to 6 digits only) each aggregate is rebuilt from its
    members' unwrapped positions pos, velocities vel and spins omega, to round-off, in a new
    frame."""
    n = len(tag)
    order = np.argsort(tag)
    tag = tag[order]
    if not np.array_equal(tag, np.arange(1, n + 1)):
        raise ValueError("atom ids must be exactly 1..N (use reset_atom_ids)")
    mass = np.asarray(mass, dtype=float)[order]
    t = empty_tables(n, max_bonds, box, mass_unit_of(mass))
    t.rad[:] = rad[order]
    t.mass[:] = mass
    t.agg[:] = agg_id[order] - 1
    if t.agg.min() < 0 or t.agg.max() >= n:
        raise ValueError("aggregate ids must be atom ids (i_agg is unset or corrupt)")
    t.off[:] = off[order]
    b = bonds[order] - 1
    if b.shape[1] > max_bonds:
        raise ValueError(f"the atoms hold {b.shape[1]} bond slots, more than max_bonds {max_bonds}")
    # bond lists in increasing order, empty slots last (the engine keeps them so)
    b = np.sort(np.where(b >= 0, b, n), axis=1)
    t.bonds[:, :b.shape[1]] = np.where(b < n, b, -1)
    t.nbond[:] = (b < n).sum(axis=1)
    t.size[:] = 0
    slots, counts = np.unique(t.agg, return_counts=True)
    t.size[slots] = counts
    if np.any(t.agg[slots] != slots):
        raise ValueError("aggregate ids must be the atom id of one of the aggregate's atoms")
    t.head[:] = -1
    t.tail[:] = -1
    if nxt is None:
        # linked lists in increasing tag order, built backwards
        for s in range(n - 1, -1, -1):
            a = t.agg[s]
            if t.head[a] < 0:
                t.tail[a] = s
            else:
                t.prv[t.head[a]] = s
            t.nxt[s] = t.head[a]
            t.head[a] = s
    else:
        _lists_from_nxt(t, np.asarray(nxt)[order] - 1)
    if records is None:
        t.bond_ratio[:] = bond_ratios(t)
        return _bodies_from_members(t, slots, counts, pos[order], vel[order], omega[order])
    if records.shape != (len(slots), BODY_FIELDS):
        raise ValueError(f"the bodies file holds {records.shape[0]} records of "
                         f"{records.shape[1] if records.ndim == 2 else '?'} values, and the "
                         f"atoms {len(slots)} aggregates of {BODY_FIELDS}")
    rec = np.asarray(records, dtype=np.float64)
    t.X[slots], t.V[slots], t.W[slots], t.L[slots] = rec[:, 0:3], rec[:, 3:6], rec[:, 6:9], rec[:, 9:12]
    t.Ib[slots] = rec[:, 21:24]
    t.reach[slots] = rec[:, 36]
    t.bond_ratio[slots] = np.where(rec[:, 37] > 0, rec[:, 37], np.inf)
    member_masses(t)
    # the bodies' frames in the frame pool, in slot order; a free sphere has none
    is_body = counts > 1
    bodies = slots[is_body]
    rows = np.arange(len(bodies))
    t.frame[bodies] = rows
    t.frames[0] = len(bodies)
    t.Q[rows] = rec[is_body, 12:21].reshape(-1, 3, 3)
    t.P[rows] = rec[is_body, 24:33].reshape(-1, 3, 3)
    t.c[rows] = rec[is_body, 33:36]
    # plain: the frame is exactly the principal frame at the centre of mass (P = 1, c = 0)
    t.plain[:] = True
    t.plain[bodies] = np.all(t.P[rows] == np.eye(3), axis=(1, 2)) & np.all(t.c[rows] == 0.0,
                                                                         axis=1)
    for a in bodies:
        update_frame(t, a)
    place_all(t)  # positions exactly as free flight computes them
    free_records(t)
    return t


def _lists_from_nxt(t, nxt):
    """Member lists from nxt (0-based, -1 ends a list), checked: every list starts at the one
    member no other member points to, visits exactly its aggregate's members and ends."""
    n = len(nxt)
    pointed = np.zeros(n, dtype=bool)
    ok = nxt >= 0
    if np.any(nxt[ok] >= n) or np.any(t.agg[nxt[ok]] != t.agg[ok]):
        bad = int(t.agg[np.flatnonzero(ok)[0]]) + 1 if ok.any() else 1
        raise ValueError(f"member list of aggregate {bad} is corrupt (i_nxt)")
    pointed[nxt[ok]] = True
    t.nxt[:] = nxt
    for s in np.flatnonzero(~pointed):
        a = t.agg[s]
        if t.head[a] >= 0:
            raise ValueError(f"member list of aggregate {a + 1} is corrupt (i_nxt)")
        t.head[a] = s
    for a in np.flatnonzero(t.size > 0):
        k, prev, s = 0, -1, t.head[a]
        while s >= 0 and k <= t.size[a]:
            t.prv[s] = prev
            prev, s, k = s, t.nxt[s], k + 1
        if s >= 0 or k != t.size[a]:
            raise ValueError(f"member list of aggregate {a + 1} is corrupt (i_nxt)")
        t.tail[a] = prev


def bond_ratios(t):
    """Tables.bond_ratio of every slot from the bonds (m^2/kg): per bond (s, b),
    min(a_s, a_b)^2 / max(m_s, m_b), the same operations as topology.edge_ratio, and the
    minimum per aggregate; inf where an aggregate has no bond (docs/model.md section 10)."""
    n = len(t.rad)
    b = t.bonds
    has = b >= 0
    bb = np.where(has, b, 0)
    amin = np.minimum(t.rad[:, None], t.rad[bb])
    e = np.where(has, (amin * amin) / np.maximum(t.mass[:, None], t.mass[bb]), np.inf)
    ratio = np.full(n, np.inf)
    np.minimum.at(ratio, t.agg, e.min(axis=1) if b.shape[1] else np.full(n, np.inf))
    return ratio


def _bodies_from_members(t, slots, counts, pos, vel, omega):
    """Rigid state of every aggregate from its spheres (data files): mass, centre, axes and
    offsets as a merge computes them, V = sum m v / M, W = the spheres' common spin."""
    t.pos[:] = pos
    for a, n in zip(slots, counts):
        s, members = t.head[a], []
        while s >= 0:
            members.append(s)
            s = t.nxt[s]
        if len(members) != n:
            raise ValueError(f"member list of aggregate {a + 1} is corrupt (i_nxt)")
        m = t.mass[members]
        M = m.sum()
        Xref = (m[:, None] * pos[members]).sum(0) / M
        Vref = (m[:, None] * vel[members]).sum(0) / M
        set_body_from_members(t, a, Vref, omega[a].copy(), Xref)
    return t
