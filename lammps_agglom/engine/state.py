"""Filled replicated tables: built from free spheres, chains, reference aggregates or LAMMPS's
atoms, and the per-atom record of a body (the layout itself is in tables.py).

Tables, empty_tables, as_ref and the counter indices are importable from here too (they are
defined in tables.py).
"""
import numpy as np

from .flight import place_all
from .tables import (ADHESIONS, BONDS_BROKEN, IMPACTS, NCOUNT, REBOUNDS, SPLITS,  # noqa: F401
                     Tables, TablesRef, as_ref, empty_tables)
from .topology import set_body_from_members

def free_spheres(pos, rad, vel, omega, rho, box, max_bonds):
    """Tables of free spheres (every sphere its own aggregate). SI units."""
    n = len(rad)
    t = empty_tables(n, max_bonds, box)
    t.pos[:] = pos
    t.rad[:] = rad
    t.mass[:] = 4.0 / 3.0 * np.pi * rad ** 3 * rho
    t.M[:] = t.mass
    t.X[:] = pos
    t.V[:] = vel
    t.W[:] = omega
    t.Ib[:] = (0.4 * t.mass * rad ** 2)[:, None]
    t.L[:] = t.Ib * t.W
    t.extent[:] = rad
    return t


def bond_chain(t, members):
    """Bond consecutive spheres of `members` (increasing indices) into one rigid aggregate
    that keeps the motion of its first sphere."""
    members = np.asarray(members, dtype=np.int64)
    a = members[0]
    for s, b in zip(members[:-1], members[1:]):
        t.bonds[s, t.nbond[s]] = b
        t.nbond[s] += 1
        t.bonds[b, t.nbond[b]] = s
        t.nbond[b] += 1
    t.head[a] = members[0]
    for s, nxt in zip(members, list(members[1:]) + [-1]):
        t.agg[s] = a
        t.nxt[s] = nxt
        if s != a:
            t.size[s] = 0
            t.head[s] = -1
    set_body_from_members(t, a, t.V[a].copy(), t.W[a].copy(), t.X[a].copy())


def tables_from_aggregates(placed, max_bonds, box):
    """Tables holding reference aggregates (lammps_agglom.aggregates.Aggregate).

    placed: (aggregate, first_index, shift) triples; sphere k of an aggregate with ids
    [0..n) goes to table index first_index + id and is moved by the vector shift (m). Used
    by the kernel tests and benchmarks that compare the engine with the reference core."""
    placed = [(a, int(first), np.asarray(shift, dtype=float) + np.zeros(3))
              for a, first, shift in placed]
    n = max(first + int(np.max(a.ids)) + 1 for a, first, _ in placed)
    t = empty_tables(n, max_bonds, box)
    for a, first, shift in placed:
        ids = np.sort(np.asarray(a.ids))
        order = [a.index_of(i) for i in ids]
        idx = ids + first
        t.pos[idx] = a.centres[order] + shift
        t.rad[idx] = a.radii[order]
        t.mass[idx] = a.masses[order]
        root = idx[0]
        t.size[idx] = 0
        t.head[idx] = -1
        t.head[root] = root
        for s, nxt in zip(idx, list(idx[1:]) + [-1]):
            t.agg[s] = root
            t.nxt[s] = nxt
        for (i, j) in a.bonds:
            i, j = i + first, j + first
            t.bonds[i, t.nbond[i]] = j
            t.nbond[i] += 1
            t.bonds[j, t.nbond[j]] = i
            t.nbond[j] += 1
        b = a.body
        set_body_from_members(t, root, b.velocity.copy(), b.omega.copy(), b.com + shift)
    return t


# Per-atom durable copy: the body state of each aggregate is stored on its root atom (the
# sphere whose tag is the aggregate id) so that a restart rebuilds the tables bit for bit.
BODY_FIELDS = 3 + 3 + 3 + 3 + 9 + 3  # X, V, W, L, Q, Ib


def body_record(t, slots):
    """(len(slots), BODY_FIELDS) rows of X, V, W, L, Q, Ib for the given slots."""
    return np.concatenate([t.X[slots], t.V[slots], t.W[slots], t.L[slots],
                           t.Q[slots].reshape(-1, 9), t.Ib[slots]], axis=1)


def tables_from_atoms(tag, pos, rad, mass, agg_id, off, bonds, body, box, max_bonds, nxt=None,
                      vel=None, omega=None):
    """Rebuild the tables from gathered per-atom data (global, any order): the inverse of
    what the glue writes back. tag, agg_id, bonds and nxt are 1-based LAMMPS tags (0 = none).
    nxt (the next sphere of each aggregate's member list) restores the list order, which
    fixes the order of the sums over members (M, centre of mass, inertia) and so makes the
    rebuilt tables continue bit for bit; without it the lists are in increasing tag order.
    With body (a restart: d2_body holds X, V, W, L, Q, Ib at full precision) pos is not used:
    positions follow from the rigid state exactly as free flight places them. With body None
    (a data file: write_data keeps custom doubles to 6 digits only) each aggregate is rebuilt
    from its members' unwrapped positions pos, velocities vel and spins omega, to round-off."""
    n = len(tag)
    order = np.argsort(tag)
    tag = tag[order]
    if not np.array_equal(tag, np.arange(1, n + 1)):
        raise ValueError("atom ids must be exactly 1..N (use reset_atom_ids)")
    t = empty_tables(n, max_bonds, box)
    t.rad[:] = rad[order]
    t.mass[:] = mass[order]
    t.agg[:] = agg_id[order] - 1
    if t.agg.min() < 0 or t.agg.max() >= n:
        raise ValueError("aggregate ids must be atom ids (i_agg is unset or corrupt)")
    t.off[:] = off[order]
    b = bonds[order] - 1
    if b.shape[1] > max_bonds:
        raise ValueError(f"the atoms hold {b.shape[1]} bond slots, more than max_bonds {max_bonds}")
    t.bonds[:, :b.shape[1]] = b
    t.nbond[:] = (b >= 0).sum(axis=1)
    body = None if body is None else body[order]
    t.size[:] = 0
    slots, counts = np.unique(t.agg, return_counts=True)
    t.size[slots] = counts
    if np.any(t.agg[slots] != slots):
        raise ValueError("aggregate ids must be the smallest atom id of each aggregate")
    t.head[:] = -1
    if nxt is None:
        # linked lists in increasing tag order, built backwards
        for s in range(n - 1, -1, -1):
            a = t.agg[s]
            t.nxt[s] = t.head[a]
            t.head[a] = s
    else:
        t.nxt[:] = np.asarray(nxt)[order] - 1
        t.head[slots] = slots  # an aggregate's list starts at its id sphere (merge keeps it)
    if body is None:
        return _bodies_from_members(t, slots, counts, pos[order], vel[order], omega[order])
    rec = body[slots]
    t.X[slots], t.V[slots], t.W[slots], t.L[slots] = rec[:, 0:3], rec[:, 3:6], rec[:, 6:9], rec[:, 9:12]
    t.Q[slots] = rec[:, 12:21].reshape(-1, 3, 3)
    t.Ib[slots] = rec[:, 21:24]
    ext = np.linalg.norm(t.off, axis=1) + t.rad
    t.M[:] = 0.0
    t.extent[:] = 0.0
    single = slots[counts == 1]
    t.M[single] = t.mass[single]
    t.extent[single] = t.rad[single]
    for a in slots[counts > 1]:
        # M summed in list order, as topology.set_body_from_members sums it
        M, e, k, s = 0.0, 0.0, 0, t.head[a]
        while s >= 0 and k <= n:
            if t.agg[s] != a:
                raise ValueError(f"member list of aggregate {a + 1} is corrupt (i_nxt)")
            M += t.mass[s]
            e = max(e, ext[s])
            k += 1
            s = t.nxt[s]
        if k != t.size[a]:
            raise ValueError(f"member list of aggregate {a + 1} is corrupt (i_nxt)")
        t.M[a] = M
        t.extent[a] = e
    place_all(t)  # positions exactly as free flight computes them
    return t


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
