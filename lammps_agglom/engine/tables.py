"""The replicated tables and the codes the kernels return: the engine's shared vocabulary.

Every rank holds the same copy of the tables and applies the same events. Spheres are
indexed by LAMMPS tag - 1; an aggregate lives in the slot of its id - 1, its id being the
smallest tag among its spheres (a free sphere is its own aggregate). Ids are thus unique,
independent of the number of ranks, and reproducible after a restart.

A leaf: it imports nothing from the package except the compilation flags (jit.py, which
imports nothing either), so that every kernel module can import it without a cycle. The
builders of filled tables (free spheres, chains, from LAMMPS's atoms) are in state.py.
"""
from collections import namedtuple

import numpy as np
from numba import types
from numba.experimental import structref

from .jit import kernel

# Counters in Tables.count
IMPACTS, ADHESIONS, REBOUNDS, BONDS_BROKEN, SPLITS, NCOUNT = range(6)

# Status of one impact (impacts.solve_impact)
NOT_APPROACHING, REBOUND, ADHESION = 0, 1, 2

# Error codes of the contact kernels (step.contact_step, prestep.contact_step)
OK, ERR_BONDS_FULL = 0, 1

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
    "dirty",    # (N,) sphere changed aggregate/offset/bonds/images since last write-back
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


@kernel
def as_ref(t):
    """Tables -> TablesRef over the same arrays (no copy). Kernels pass this on to their
    helpers: handing a 24-array tuple to a compiled function costs 24 reference-count
    updates each way (about 0.4 us a call, measured), a struct reference costs one."""
    return TablesRef(t.pos, t.rad, t.mass, t.agg, t.off, t.nxt, t.bonds, t.nbond, t.imgdelta,
                     t.dirty, t.size, t.head, t.M, t.X, t.V, t.W, t.L, t.Q, t.Ib, t.extent,
                     t.count, t.dL_img, t.box, t.scratch)


def empty_tables(n, max_bonds, box):
    """Allocate tables for n spheres; O(n) memory (about 60 doubles per sphere)."""
    q = np.zeros((n, 3, 3))
    q[:, 0, 0] = q[:, 1, 1] = q[:, 2, 2] = 1.0
    return Tables(
        pos=np.zeros((n, 3)), rad=np.zeros(n), mass=np.zeros(n),
        agg=np.arange(n, dtype=np.int64), off=np.zeros((n, 3)),
        nxt=np.full(n, -1, dtype=np.int64), bonds=np.full((n, max_bonds), -1, dtype=np.int64),
        nbond=np.zeros(n, dtype=np.int64), imgdelta=np.zeros((n, 3), dtype=np.int64),
        dirty=np.zeros(n, dtype=np.bool_),
        size=np.ones(n, dtype=np.int64), head=np.arange(n, dtype=np.int64), M=np.zeros(n),
        X=np.zeros((n, 3)), V=np.zeros((n, 3)), W=np.zeros((n, 3)), L=np.zeros((n, 3)),
        Q=q, Ib=np.zeros((n, 3)), extent=np.zeros(n),
        count=np.zeros(NCOUNT, dtype=np.int64), dL_img=np.zeros(3),
        box=np.asarray(box, dtype=np.float64).copy(), scratch=np.full(n, -1, dtype=np.int64))


Workspace = namedtuple("Workspace", [
    # scratch of the per-step readings of docs/model.md section 9 (restructure step, contacts
    # prestep); kept clean between steps
    "v0",         # (N,3) velocity of a recorded sphere before its first impact of the step, m/s
    "dur",        # (N,) shortest impact duration the sphere took part in this step, s (inf idle)
    "touched",    # (N,) bool: sphere recorded this step
    "tlist",      # (N,) int64 the recorded spheres, in the order first met
    "newb",       # (N,2) int64 bonds made during the step (not tested unless bonds_tested all)
    "n",          # (2,) int64 recorded spheres, bonds made (lengths of tlist and newb)
    "slot_mark",  # (N,) int64 aggregate flags / union-find parents (prestep), -1 idle
    "body0",      # (N,9) V, W, L of a body at the start of the step (prestep), SI units
])


def empty_workspace(n):
    """A Workspace for n spheres, O(n) memory; allocated once per run."""
    return Workspace(v0=np.zeros((n, 3)), dur=np.full(n, np.inf),
                     touched=np.zeros(n, dtype=np.bool_), tlist=np.zeros(n, dtype=np.int64),
                     newb=np.zeros((n, 2), dtype=np.int64), n=np.zeros(2, dtype=np.int64),
                     slot_mark=np.full(n, -1, dtype=np.int64), body0=np.zeros((n, 9)))
