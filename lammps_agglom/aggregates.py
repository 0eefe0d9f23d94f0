"""Aggregates of bonded spheres: merging (eq. 9), restructuring (paper section 5) and splitting.

This is the reference ("oracle") pipeline for one contact, ``collide``, that the compiled
LAMMPS engine is tested against. It follows docs/model.md sections 1, 4 and 5 exactly;
the section 9 ambiguities are options whose defaults are the literal rules. SI units.
Pure numpy + scipy.sparse.csgraph: no LAMMPS here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, List, Optional, Sequence, Tuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .impact import Impact, Material, RigidBody, cross, merge_bodies, resolve_impact

BONDS_TESTED = ("pre-existing", "all")

Bond = Tuple[int, int]


def canonical_bond(i, j) -> Bond:
    """A bond as the sorted pair of global sphere ids."""
    i, j = int(i), int(j)
    if i == j:
        raise ValueError(f"a bond joins two different spheres, got ({i}, {j})")
    return (i, j) if i < j else (j, i)


def sphere_masses(radii, rho: float) -> np.ndarray:
    """m = 4/3 pi a^3 rho [kg] for radii a [m] and density rho [kg/m^3]."""
    a = np.asarray(radii, dtype=float)
    return (4.0 / 3.0) * math.pi * a ** 3 * float(rho)


def inertia_about(centres, radii, masses, point) -> np.ndarray:
    """Lab-frame inertia [kg m^2] of solid spheres about `point`:
    sum_i (2/5 m_i a_i^2 1 + m_i(|d_i|^2 1 - d_i d_i^T)), d_i = c_i - point."""
    d = np.asarray(centres, dtype=float) - np.asarray(point, dtype=float)
    m = np.asarray(masses, dtype=float)
    a = np.asarray(radii, dtype=float)
    spin = 0.4 * float(np.sum(m * a * a))
    dd = np.einsum("i,ij,ik->jk", m, d, d)
    return (spin + np.trace(dd)) * np.eye(3) - dd


def _body(centres, radii, masses, velocity, omega) -> RigidBody:
    M = float(np.sum(masses))
    X = (masses @ centres) / M
    return RigidBody(M, inertia_about(centres, radii, masses, X), X, velocity, omega)


def body_from_spheres(centres, radii, rho: float, velocity=0.0, omega=0.0) -> RigidBody:
    """Rigid body of solid spheres (centres [m], radii [m], density rho [kg/m^3]) moving with
    com velocity `velocity` [m/s] and angular velocity `omega` [rad/s]. Polydisperse allowed."""
    c = np.atleast_2d(np.asarray(centres, dtype=float))
    a = np.atleast_1d(np.asarray(radii, dtype=float))
    if c.shape != (a.size, 3):
        raise ValueError(f"centres must be N x 3 for N = {a.size} radii, got {c.shape}")
    if not np.all(a > 0):
        raise ValueError("radii must be > 0 (m)")
    return _body(c, a, sphere_masses(a, rho), velocity, omega)


class Aggregate:
    """One connected component of the bond graph moving as a rigid body (docs/model.md section 1).

    ids      global sphere ids (int), kept sorted so that an aggregate has one canonical form
    centres  N x 3 sphere centres [m], unwrapped into one periodic image
    radii    sphere radii [m];  masses  sphere masses [kg]
    bonds    frozenset of sorted (id, id) pairs
    body     the RigidBody (mass, com, lab inertia about com, V, Omega)
    """

    __slots__ = ("ids", "centres", "radii", "masses", "bonds", "body", "_index")

    def __init__(self, ids, centres, radii, masses, bonds: Iterable = (), body: RigidBody = None):
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        order = np.argsort(ids, kind="stable")
        self.ids = ids[order]
        if np.any(self.ids[1:] == self.ids[:-1]):
            raise ValueError("Aggregate: duplicate sphere ids")
        self.centres = np.asarray(centres, dtype=float).reshape(-1, 3)[order]
        self.radii = np.asarray(radii, dtype=float).reshape(-1)[order]
        self.masses = np.asarray(masses, dtype=float).reshape(-1)[order]
        if not (self.centres.shape[0] == self.radii.size == self.masses.size == self.ids.size):
            raise ValueError("Aggregate: ids, centres, radii and masses differ in length")
        self._index = {int(i): k for k, i in enumerate(self.ids)}
        bs = frozenset(canonical_bond(i, j) for i, j in bonds)
        for i, j in bs:
            if i not in self._index or j not in self._index:
                raise ValueError(f"Aggregate: bond ({i}, {j}) names a sphere not in it")
        self.bonds = bs
        if body is None:
            body = _body(self.centres, self.radii, self.masses, 0.0, 0.0)
        self.body = body

    @classmethod
    def from_spheres(cls, ids, centres, radii, rho: float, bonds: Iterable = (),
                     velocity=0.0, omega=0.0) -> "Aggregate":
        """Aggregate of solid spheres of density rho [kg/m^3] with the given rigid motion."""
        c = np.atleast_2d(np.asarray(centres, dtype=float))
        a = np.atleast_1d(np.asarray(radii, dtype=float))
        m = sphere_masses(a, rho)
        return cls(ids, c, a, m, bonds, _body(c, a, m, velocity, omega))

    @property
    def n_spheres(self) -> int:
        return int(self.ids.size)

    def index_of(self, sphere_id) -> int:
        """Local index of global sphere id (KeyError if absent)."""
        return self._index[int(sphere_id)]

    def __contains__(self, sphere_id) -> bool:
        return int(sphere_id) in self._index

    def sphere_velocities(self) -> np.ndarray:
        """N x 3 sphere centre velocities V + Omega x (c - X) [m/s]."""
        b = self.body
        w, r = b.omega, self.centres - b.com
        return b.velocity + np.stack([w[1] * r[:, 2] - w[2] * r[:, 1], w[2] * r[:, 0] - w[0] * r[:, 2],
                                      w[0] * r[:, 1] - w[1] * r[:, 0]], axis=1)

    def with_body(self, body: RigidBody) -> "Aggregate":
        """Same spheres and bonds, new rigid-body state (positions are unchanged by an impact)."""
        new = object.__new__(Aggregate)
        new.ids, new.centres, new.radii, new.masses = self.ids, self.centres, self.radii, self.masses
        new._index, new.bonds, new.body = self._index, self.bonds, body
        return new

    def translated(self, shift) -> "Aggregate":
        """The aggregate moved rigidly by `shift` [m] (e.g. to another periodic image)."""
        s = np.asarray(shift, dtype=float)
        b = self.body
        return Aggregate(self.ids, self.centres + s, self.radii, self.masses, self.bonds,
                         RigidBody(b.mass, b.inertia, b.com + s, b.velocity, b.omega))

    def bond_graph(self, exclude: Iterable = ()):
        """Symmetric sparse adjacency (local indices) of the bonds, minus `exclude`."""
        ex = {canonical_bond(i, j) for i, j in exclude}
        pairs = [(self._index[i], self._index[j]) for i, j in self.bonds if (i, j) not in ex]
        n = self.n_spheres
        if not pairs:
            return coo_matrix((n, n), dtype=np.int8).tocsr()
        p = np.asarray(pairs)
        rows = np.concatenate([p[:, 0], p[:, 1]])
        cols = np.concatenate([p[:, 1], p[:, 0]])
        return coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n, n)).tocsr()

    def is_connected(self) -> bool:
        return connected_components(self.bond_graph(), directed=False)[0] <= 1

    def __repr__(self):
        return (f"Aggregate(n={self.n_spheres}, ids={self.ids.tolist()}, bonds={sorted(self.bonds)}, "
                f"M={self.body.mass:.3e} kg)")


# --------------------------------------------------------------------------------------------
# Merge and split
# --------------------------------------------------------------------------------------------

def merge(agg1: Aggregate, agg2: Aggregate, bond, impact_or_bodies=None) -> Aggregate:
    """The aggregate two adhering aggregates become: their spheres, their bonds plus `bond`,
    and the merged rigid body of eq. 9.

    impact_or_bodies: an adhered Impact (its merged body is used), an already merged RigidBody,
    a pair of pre-impact RigidBodies, or None (merge agg1.body and agg2.body).
    """
    if np.intersect1d(agg1.ids, agg2.ids).size:
        raise ValueError("merge: the aggregates share spheres")
    b = canonical_bond(*bond)
    if not ((b[0] in agg1 and b[1] in agg2) or (b[0] in agg2 and b[1] in agg1)):
        raise ValueError(f"merge: bond {b} must join a sphere of each aggregate")
    if impact_or_bodies is None:
        body = merge_bodies(agg1.body, agg2.body)
    elif isinstance(impact_or_bodies, Impact):
        if not impact_or_bodies.adhered:
            raise ValueError("merge: the impact rebounded (e > 0); nothing to merge")
        body = impact_or_bodies.body1
    elif isinstance(impact_or_bodies, RigidBody):
        body = impact_or_bodies
    else:
        b1, b2 = impact_or_bodies
        body = merge_bodies(b1, b2)
    return Aggregate(np.concatenate([agg1.ids, agg2.ids]),
                     np.concatenate([agg1.centres, agg2.centres]),
                     np.concatenate([agg1.radii, agg2.radii]),
                     np.concatenate([agg1.masses, agg2.masses]),
                     agg1.bonds | agg2.bonds | {b}, body)


def split(agg: Aggregate, broken: Iterable = ()) -> List[Aggregate]:
    """Remove `broken` bonds and make each connected component its own aggregate (section 5).

    Each piece keeps the rigid motion: V_new = V + Omega x (X_new - X), Omega_new = Omega, with
    mass, com and inertia recomputed from its spheres. Every sphere keeps its velocity and spin,
    so momentum, angular momentum and kinetic energy are unchanged (to round-off).
    Pieces come ordered by their smallest sphere id.
    """
    broken = {canonical_bond(i, j) for i, j in broken}
    bonds = agg.bonds - broken
    n_comp, labels = connected_components(agg.bond_graph(exclude=broken), directed=False)
    if n_comp == 1:
        return [Aggregate(agg.ids, agg.centres, agg.radii, agg.masses, bonds, agg.body)
                if broken else agg]
    b = agg.body
    pieces = []
    for c in range(n_comp):
        sel = labels == c
        ids, cen, rad, mas = agg.ids[sel], agg.centres[sel], agg.radii[sel], agg.masses[sel]
        M = float(np.sum(mas))
        X = (mas @ cen) / M
        body = RigidBody(M, inertia_about(cen, rad, mas, X), X,
                         b.velocity + cross(b.omega, X - b.com), b.omega.copy())
        idset = set(int(i) for i in ids)
        pieces.append(Aggregate(ids, cen, rad, mas, [p for p in bonds if p[0] in idset], body))
    return pieces


# --------------------------------------------------------------------------------------------
# Restructuring (paper section 5, docs/model.md section 5)
# --------------------------------------------------------------------------------------------

@dataclass
class Restructuring:
    """aggregates: the pieces after splitting; broken_bonds: sorted list of broken bonds;
    stress: {sphere id: F_s/A_s [Pa]} for every tested sphere; debonded: ids whose bonds broke."""

    aggregates: List[Aggregate]
    broken_bonds: List[Bond]
    stress: dict
    debonded: List[int]


def restructure(before: Sequence[Aggregate], after: Sequence[Aggregate], duration: float,
                material: Material, stress_factor: float = 2.0,
                bonds_tested: str = "pre-existing") -> Restructuring:
    """Debond after one impact of duration delta t [s] (docs/model.md section 5), then split.

    before: the aggregates involved, pre-impact; after: the same spheres post-impact (two
    rebounded aggregates or one merged one). For each sphere s with tested bonds B_s:
    F_s = stress_factor m_s |v_s(after) - v_s(before)| / delta t,
    A_s = sum_{beta in B_s} A_f pi min(a_s, a_beta)^2; if F_s/A_s > sigma_u every bond in B_s
    breaks. All spheres are decided at once from the pre-break state (no cascade).
    bonds_tested: 'pre-existing' (default: bonds that existed before this impact; the bond the
    impact made is not tested) or 'all' (the paper's literal text: every bond, the new one too).
    stress_factor: the 2 of F = 2 F_avg; it also stands in for any constant factor on A_s or on
    delta t, since the test depends only on stress_factor/(A_s delta t).
    """
    if bonds_tested not in BONDS_TESTED:
        raise ValueError(f"restructure: bonds_tested = {bonds_tested!r} must be one of {BONDS_TESTED}")
    if not (stress_factor > 0 and duration > 0):
        raise ValueError("restructure: stress_factor and duration must be > 0")
    v_before = {}
    pre_existing = set()
    for agg in before:
        for i, v in zip(agg.ids.tolist(), agg.sphere_velocities()):
            v_before[i] = v
        pre_existing |= agg.bonds

    broken = set()
    stress = {}
    debonded = []
    for agg in after:
        tested = list(agg.bonds) if bonds_tested == "all" else [b for b in agg.bonds
                                                                  if b in pre_existing]
        if not tested:
            continue
        ends = np.array([(agg.index_of(i), agg.index_of(j)) for i, j in tested])
        a_min = np.minimum(agg.radii[ends[:, 0]], agg.radii[ends[:, 1]])
        bond_area = material.A_f * math.pi * a_min * a_min
        area = np.zeros(agg.n_spheres)
        np.add.at(area, ends[:, 0], bond_area)
        np.add.at(area, ends[:, 1], bond_area)
        dv = agg.sphere_velocities() - np.array([v_before[i] for i in agg.ids.tolist()])
        force = stress_factor * agg.masses * np.sqrt(np.einsum("ij,ij->i", dv, dv)) / duration
        has = area > 0
        sig = np.zeros(agg.n_spheres)
        sig[has] = force[has] / area[has]
        breaks = has & (sig > material.sigma_u)
        for k in np.flatnonzero(has):
            stress[int(agg.ids[k])] = float(sig[k])
        for k in np.flatnonzero(breaks):
            debonded.append(int(agg.ids[k]))
        hit = breaks[ends[:, 0]] | breaks[ends[:, 1]]
        broken.update(tested[m] for m in np.flatnonzero(hit))

    pieces = []
    for agg in after:
        mine = [b for b in broken if b in agg.bonds]
        pieces.extend(split(agg, mine) if mine else [agg])
    return Restructuring(pieces, sorted(broken), stress, sorted(debonded))


# --------------------------------------------------------------------------------------------
# The reference pipeline for one contact
# --------------------------------------------------------------------------------------------

@dataclass
class Collision:
    """Outcome of ``collide``: the resulting aggregates, the Impact (None when the spheres do not
    approach or belong to one aggregate), and counts."""

    aggregates: List[Aggregate]
    impact: Optional[Impact]
    adhered: bool
    rebound: bool
    bonds_broken: int
    broken_bonds: List[Bond]
    new_bond: Optional[Bond]
    stress: dict


def collide(agg1: Aggregate, agg2: Aggregate, sphere_id1, sphere_id2, material: Material,
            stress_factor: float = 2.0, bonds_tested: str = "pre-existing") -> Collision:
    """One contact between sphere_id1 of agg1 and sphere_id2 of agg2, end to end:
    resolve_impact (eqs. 1-8, friction cap), merge with a new bond if e == 0 (eq. 9),
    restructure (section 5) and split into connected components.

    Centres must already be in one periodic image. A contact of an aggregate with itself (same
    sphere ids, e.g. its own periodic image) is ignored, as contacts inside a rigid body are
    (docs/model.md section 3): the aggregate is returned unchanged.
    """
    i = agg1.index_of(sphere_id1)
    j = agg2.index_of(sphere_id2)
    if agg1 is agg2 or np.array_equal(agg1.ids, agg2.ids):
        return Collision([agg1], None, False, False, 0, [], None, {})
    if np.intersect1d(agg1.ids, agg2.ids).size:
        raise ValueError("collide: the two aggregates share some but not all spheres")
    imp = resolve_impact(agg1.body, agg2.body, agg1.centres[i], agg1.radii[i],
                         agg2.centres[j], agg2.radii[j], material)
    if imp is None:
        return Collision([agg1, agg2], None, False, False, 0, [], None, {})
    if imp.adhered:
        new_bond = canonical_bond(sphere_id1, sphere_id2)
        after = [merge(agg1, agg2, new_bond, imp)]
    else:
        new_bond = None
        after = [agg1.with_body(imp.body1), agg2.with_body(imp.body2)]
    r = restructure([agg1, agg2], after, imp.duration, material, stress_factor, bonds_tested)
    return Collision(r.aggregates, imp, imp.adhered, not imp.adhered, len(r.broken_bonds),
                     r.broken_bonds, new_bond, r.stress)


# --------------------------------------------------------------------------------------------
# Test and benchmark scenes
# --------------------------------------------------------------------------------------------

def random_cluster(rng: np.random.Generator, n_spheres: int, radius_range=(50e-6, 100e-6),
                   rho: float = 6000.0, first_id: int = 0, velocity=0.0, omega=0.0,
                   max_tries: int = 200) -> Aggregate:
    """A random bonded tree of touching, non-overlapping spheres (radii uniform in
    radius_range [m]): each new sphere touches a randomly chosen earlier one and is bonded to it."""
    radii = rng.uniform(radius_range[0], radius_range[1], n_spheres)
    centres = np.zeros((n_spheres, 3))
    bonds = []
    for s in range(1, n_spheres):
        for _ in range(max_tries):
            p = int(rng.integers(s))
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            c = centres[p] + (radii[p] + radii[s]) * d
            gap = np.linalg.norm(centres[:s] - c, axis=1) - (radii[:s] + radii[s])
            gap[p] = 0.0
            if np.all(gap >= 0):
                break
        else:
            raise RuntimeError("random_cluster: could not place a sphere without overlap")
        centres[s] = c
        bonds.append((first_id + p, first_id + s))
    return Aggregate.from_spheres(np.arange(first_id, first_id + n_spheres), centres, radii, rho,
                                  bonds, velocity, omega)


def place_in_contact(fixed: Aggregate, moving: Aggregate, id_fixed, id_moving, normal,
                     overlap: float = 0.0) -> Aggregate:
    """`moving` translated so that its sphere id_moving sits along unit `normal` from sphere
    id_fixed of `fixed`, at centre distance (a_f + a_m)(1 - overlap)."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    i, j = fixed.index_of(id_fixed), moving.index_of(id_moving)
    target = fixed.centres[i] + (fixed.radii[i] + moving.radii[j]) * (1.0 - overlap) * n
    return moving.translated(target - moving.centres[j])


def min_gap_between(agg1: Aggregate, agg2: Aggregate, skip: Optional[Tuple[int, int]] = None) -> float:
    """Smallest surface gap [m] between a sphere of agg1 and one of agg2, skipping pair `skip`."""
    d = np.linalg.norm(agg1.centres[:, None, :] - agg2.centres[None, :, :], axis=2)
    gap = d - (agg1.radii[:, None] + agg2.radii[None, :])
    if skip is not None:
        gap[agg1.index_of(skip[0]), agg2.index_of(skip[1])] = np.inf
    return float(gap.min()) if gap.size else math.inf


def random_contact_pair(rng: np.random.Generator, speed: float, max_spheres: int = 8,
                        radius_range=(40e-6, 100e-6), rho: float = 6000.0, mode: str = "random",
                        overlap_max: float = 1e-3, box: float = 2e-3):
    """Two random bonded clusters of 1..max_spheres spheres, one sphere of each touching (or
    overlapping by up to overlap_max of the radius sum) the other, approaching (u_n > 0).

    mode 'head-on': no spin, com velocities along the contact normal; 'glancing': random
    velocities (scale `speed` [m/s]) and spins with a small normal approach, 1-20 % of |u|;
    'random': random velocities and spins, the normal part of u made approaching.
    The scene is shifted by a random offset in [0, box)^3 [m]. Returns (agg1, agg2, id1, id2).
    """
    n1, n2 = (int(x) for x in rng.integers(1, max_spheres + 1, 2))
    A = random_cluster(rng, n1, radius_range, rho, first_id=0)
    B = random_cluster(rng, n2, radius_range, rho, first_id=n1)
    i, j = int(rng.choice(A.ids)), int(rng.choice(B.ids))
    ii, jj = A.index_of(i), B.index_of(j)
    reach = A.radii[ii] + B.radii[jj]
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        shift_b = A.centres[ii] + reach * (1.0 - rng.uniform(0.0, overlap_max)) * n - B.centres[jj]
        gap = np.linalg.norm(A.centres[:, None, :] - (B.centres + shift_b)[None, :, :], axis=2) \
            - (A.radii[:, None] + B.radii[None, :])
        gap[ii, jj] = np.inf
        if gap.min() >= 0:
            break
    Bp = B.translated(shift_b)
    shift = rng.uniform(0.0, box, 3)
    A, B = A.translated(shift), Bp.translated(shift)
    a_mean = float(np.mean(np.concatenate([A.radii, B.radii])))

    def unit():
        v = rng.normal(size=3)
        return v / np.linalg.norm(v)

    if mode == "head-on":
        V1, V2 = speed * rng.uniform(0.2, 1.0) * n, -speed * rng.uniform(0.0, 1.0) * n
        W1 = W2 = np.zeros(3)
    elif mode in ("glancing", "random"):
        V1, V2 = speed * rng.uniform(0, 1) * unit(), speed * rng.uniform(0, 1) * unit()
        W1 = speed / a_mean * rng.uniform(0, 1) * unit()
        W2 = speed / a_mean * rng.uniform(0, 1) * unit()
    else:
        raise ValueError(f"random_contact_pair: unknown mode {mode!r}")
    ci, cj = A.centres[A.index_of(i)], B.centres[B.index_of(j)]
    ai, aj = A.radii[A.index_of(i)], B.radii[B.index_of(j)]
    nn = (cj - ci) / np.linalg.norm(cj - ci)
    C = ci + ai / (ai + aj) * (cj - ci)
    u = (V1 + cross(W1, C - A.body.com)) - (V2 + cross(W2, C - B.body.com))
    u_n = float(u @ nn)
    if mode == "glancing":
        want = rng.uniform(0.01, 0.2) * np.linalg.norm(u - u_n * nn)
        V1 = V1 + (want - u_n) * nn
    elif u_n <= 0:
        V1 = V1 + (rng.uniform(0.05, 1.0) * speed - u_n) * nn
    A = A.with_body(A.body.copy(velocity=V1, omega=W1))
    B = B.with_body(B.body.copy(velocity=V2, omega=W2))
    return A, B, i, j
