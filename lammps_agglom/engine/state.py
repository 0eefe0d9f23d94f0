"""The replicated tables: every rank holds the same copy and applies the same events.

Spheres are indexed by LAMMPS tag - 1; an aggregate lives in the slot of its id - 1, its id
being the smallest tag among its spheres (a free sphere is its own aggregate). Ids are thus
unique, independent of the number of ranks, and reproducible after a restart.
"""
from collections import namedtuple

import numpy as np
from numba import njit, types
from numba.experimental import structref

# Counters in Tables.count. RESTRUCTURE_SCANS / RESTRUCTURE_SKIPPED: pre-impact bodies whose
# members docs/model.md section 5 tested / whose test the bound of docs/model-bound.md ruled out
# (bodies without a bond to test are neither); MEMBERS_VISITED: members those scans visited.
IMPACTS, ADHESIONS, REBOUNDS, BONDS_BROKEN, SPLITS, RESTRUCTURE_SCANS, RESTRUCTURE_SKIPPED, \
    MEMBERS_VISITED, NCOUNT = range(9)

Tables = namedtuple("Tables", [
    # spheres, by tag-1
    "pos",      # (N,3) unwrapped centre, m
    "rad",      # (N,) radius, m
    "mass",     # (N,) mass, kg
    "agg",      # (N,) aggregate slot (= id-1)
    "off",      # (N,3) body-frame offset from the aggregate's centre of mass, m
    "nxt",      # (N,) next sphere of the same aggregate (-1 ends the list)
    "bonds",    # (N,K) bond partners (tag-1), -1 empty
    "nbond",    # (N,) number of bonds
    "imgdelta", # (N,3) image-flag changes not yet written to LAMMPS
    # aggregates, by slot
    "size",     # (N,) number of spheres, 0 = slot unused
    "head",     # (N,) first sphere of the aggregate
    "M",        # (N,) mass, kg
    "X",        # (N,3) unwrapped centre of mass, m
    "V",        # (N,3) velocity, m/s
    "W",        # (N,3) angular velocity, rad/s
    "L",        # (N,3) angular momentum about X, kg m^2/s
    "Q",        # (N,3,3) orientation: lab = Q @ body (principal axes)
    "Ib",       # (N,3) principal moments of inertia, kg m^2
    "extent",   # (N,) largest |offset| + radius, m
    "bond_ratio",  # (N,) min over the aggregate's bonds (s, b) of min(a_s, a_b)^2 / max(m_s, m_b),
                   # m^2/kg; inf without bonds (docs/model-bound.md: the restructuring bound)
    "tail",     # (N,) last sphere of the aggregate's member list
    # global
    "count",    # (NCOUNT,) int64 event counters
    "dL_img",   # (3,) angular momentum moved by re-imaging a body by a box vector
    "box",      # (3,) periodic box lengths, m
    "scratch",  # (N,) int64 work array, kept at -1 between uses
])


@structref.register
class TablesRefType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class TablesRef(structref.StructRefProxy):
    """The same arrays as a Tables, behind one reference, for use inside the kernels only."""


structref.define_constructor(TablesRef, TablesRefType, list(Tables._fields))


@njit(cache=True)
def as_ref(t):
    """Tables -> TablesRef over the same arrays (no copy). Kernels pass this on to their
    helpers: handing a 25-array tuple to a compiled function costs 25 reference-count
    updates each way (about 0.4 us a call, measured), a struct reference costs one."""
    return TablesRef(t.pos, t.rad, t.mass, t.agg, t.off, t.nxt, t.bonds, t.nbond, t.imgdelta,
                     t.size, t.head, t.M, t.X, t.V, t.W, t.L, t.Q, t.Ib, t.extent,
                     t.bond_ratio, t.tail, t.count, t.dL_img, t.box, t.scratch)


def empty_tables(n, max_bonds, box):
    """Allocate tables for n spheres; O(n) memory (about 60 doubles per sphere)."""
    q = np.zeros((n, 3, 3))
    q[:, 0, 0] = q[:, 1, 1] = q[:, 2, 2] = 1.0
    return Tables(
        pos=np.zeros((n, 3)), rad=np.zeros(n), mass=np.zeros(n),
        agg=np.arange(n, dtype=np.int64), off=np.zeros((n, 3)),
        nxt=np.full(n, -1, dtype=np.int64), bonds=np.full((n, max_bonds), -1, dtype=np.int64),
        nbond=np.zeros(n, dtype=np.int64), imgdelta=np.zeros((n, 3), dtype=np.int64),
        size=np.ones(n, dtype=np.int64), head=np.arange(n, dtype=np.int64), M=np.zeros(n),
        X=np.zeros((n, 3)), V=np.zeros((n, 3)), W=np.zeros((n, 3)), L=np.zeros((n, 3)),
        Q=q, Ib=np.zeros((n, 3)), extent=np.zeros(n), bond_ratio=np.full(n, np.inf),
        tail=np.arange(n, dtype=np.int64), count=np.zeros(NCOUNT, dtype=np.int64), dL_img=np.zeros(3),
        box=np.asarray(box, dtype=np.float64).copy(), scratch=np.full(n, -1, dtype=np.int64))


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
    from .topology import set_body_from_members
    members = np.asarray(members, dtype=np.int64)
    a = members[0]
    for s, b in zip(members[:-1], members[1:]):
        t.bonds[s, t.nbond[s]] = b
        t.nbond[s] += 1
        t.bonds[b, t.nbond[b]] = s
        t.nbond[b] += 1
    t.head[a] = members[0]
    t.tail[a] = members[-1]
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
    from .topology import set_body_from_members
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
        t.tail[root] = idx[-1]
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
            if t.head[a] < 0:
                t.tail[a] = s
            t.nxt[s] = t.head[a]
            t.head[a] = s
    else:
        t.nxt[:] = np.asarray(nxt)[order] - 1
        t.head[slots] = slots  # an aggregate's list starts at its id sphere (merge keeps it)
        ends = np.flatnonzero(t.nxt < 0)
        t.tail[t.agg[ends]] = ends
    t.bond_ratio[:] = bond_ratios(t)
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
    from .flight import place_all
    place_all(t)  # positions exactly as free flight computes them
    return t


def bond_ratios(t):
    """Tables.bond_ratio of every slot from the bonds (m^2/kg): per bond (s, b),
    min(a_s, a_b)^2 / max(m_s, m_b), the same operations as topology.edge_ratio, and the
    minimum per aggregate; inf where an aggregate has no bond (docs/model-bound.md)."""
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
    from .topology import set_body_from_members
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
