"""The bookkeeping audit: a body's record rebuilt from its members and compared (a debug switch).

Merges and splits keep a body's record from records alone (topology.py): the merged record
from the two, the part that stays at a split by subtracting the parts that leave. Every slip
of that bookkeeping shows as a difference from the record rebuilt from the members. With
Tables.audit[AUDIT_ON] set (AGGLOM_AUDIT_RECORDS=1 in a run's environment, or by a test), every
record an event changes is audited right after the event (topology.merge, topology.split, and
step.py after a rebound), in O(its size):
  - exact: the member list (size, links, every member's slot), the id (the sphere whose tag is
    the id is a member), the frame pool row (a body holds one, a free sphere none), the bond
    graph (the members are one connected component, no bond leaves it, every bond list
    increasing and symmetric), the mass (the exact integer Mq is the
    sum of the members' and M its correct rounding), reach (no member beyond it) and bond_ratio
    (no bond below it); a failure counts in AUDIT_FAILURES;
  - to round-off, as the largest relative deviation seen: the members' positions from the
    frame (h + G off) against t.pos, the centre of mass, the momentum, the angular momentum,
    the inertia tensor and the principal moments against the ones rebuilt from the members,
    and the true extent over its bound (AUDIT_EXTENT; at most 1).
The scales of the relative deviations: R = the body's true extent; positions and the centre
by R; momentum by M (|V| + |W| R); angular momentum by |I| |W| + M |V| R; the inertia tensor
and the moments by the largest moment. Not on the path of a normal run: one flag read per
event.
"""
import numpy as np

from .exchange import decode_image
from .flight import frame_of
from .jit import kernel
from .records import _sym_eig3, lab_inertia, mq_add, mq_value, sphere_mq, edge_ratio, extent_bound
from .tables import (AUDIT_EXTENT, AUDIT_FAILURES, AUDIT_I, AUDIT_IB, AUDIT_L, AUDIT_P,
                     AUDIT_POS, AUDIT_RECORDS, AUDIT_X)

AUDIT_ENV = "AGGLOM_AUDIT_RECORDS"  # =1 in the environment of a run turns the audit on


@kernel
def audit_slot(t, a):
    """Audit the record of slot a (module docstring); returns the number of exact checks that
    failed (also added to t.audit[AUDIT_FAILURES])."""
    fails = 0
    n = t.size[a]
    t.audit[AUDIT_RECORDS] += 1.0
    # members, links and the id
    k = 0
    prev = -1
    s = t.head[a]
    while s >= 0 and k <= n:
        if t.agg[s] != a or t.prv[s] != prev:
            fails += 1
        prev = s
        k += 1
        s = t.nxt[s]
    if k != n or t.tail[a] != prev or t.agg[a] != a:
        fails += 1
    if (n >= 2) != (t.frame[a] >= 0):  # a body holds a frame pool row, a free sphere none
        fails += 1
    if fails > 0:
        t.audit[AUDIT_FAILURES] += fails
        return fails
    members = np.empty(n, dtype=np.int64)
    s = t.head[a]
    for q in range(n):
        members[q] = s
        s = t.nxt[s]
    # the bond graph: increasing, symmetric lists; one component; no bond leaving it
    label = t.scratch
    for q in range(n):
        s = members[q]
        for j in range(t.nbond[s]):
            b = t.bonds[s, j]
            if b < 0 or t.agg[b] != a or (j > 0 and b <= t.bonds[s, j - 1]):
                fails += 1
            else:
                found = False
                for jj in range(t.nbond[b]):
                    if t.bonds[b, jj] == s:
                        found = True
                if not found:
                    fails += 1
        for j in range(t.nbond[s], t.bonds.shape[1]):
            if t.bonds[s, j] != -1:
                fails += 1
    if fails == 0:
        stack = np.empty(n, dtype=np.int64)
        label[members[0]] = 1
        stack[0] = members[0]
        top = 1
        reached = 1
        while top > 0:
            top -= 1
            s = stack[top]
            for j in range(t.nbond[s]):
                b = t.bonds[s, j]
                if label[b] < 0:
                    label[b] = 1
                    reached += 1
                    stack[top] = b
                    top += 1
        for q in range(n):
            label[members[q]] = -1
        if reached != n:
            fails += 1
    # the exact mass
    lo = np.uint64(0)
    hi = np.uint64(0)
    for q in range(n):
        klo, khi = sphere_mq(t, members[q])
        lo, hi = mq_add(lo, hi, klo, khi)
    if lo != t.Mq[a, 0] or hi != t.Mq[a, 1] or mq_value(t, lo, hi) != t.M[a]:
        fails += 1
    M = t.M[a]
    if n == 1:
        s = members[0]
        for r in range(3):
            if t.X[a, r] != t.pos[s, r]:
                fails += 1
        t.audit[AUDIT_FAILURES] += fails
        return fails
    # the members from the frame, the rebuilt centre of mass and the true extent
    f = frame_of(t, a)  # current: flight updates a plain frame's G and h not at all
    cs = np.empty((n, 3))
    X = np.zeros(3)
    dpos = 0.0
    for q in range(n):
        s = members[q]
        for r in range(3):
            cs[q, r] = t.h[f, r] + (t.G[f, r, 0] * t.off[s, 0] + t.G[f, r, 1] * t.off[s, 1]
                                    + t.G[f, r, 2] * t.off[s, 2])
            X[r] += t.mass[s] * cs[q, r]
            dpos = max(dpos, abs(cs[q, r] - t.pos[s, r]))
        if np.sqrt(t.off[s, 0] ** 2 + t.off[s, 1] ** 2 + t.off[s, 2] ** 2) + t.rad[s] > t.reach[a]:
            fails += 1
        for j in range(t.nbond[s]):
            if edge_ratio(t, s, t.bonds[s, j]) < t.bond_ratio[a]:
                fails += 1
    for r in range(3):
        X[r] /= M
    R = 0.0
    for q in range(n):
        s = members[q]
        d = np.sqrt((cs[q, 0] - X[0]) ** 2 + (cs[q, 1] - X[1]) ** 2 + (cs[q, 2] - X[2]) ** 2)
        R = max(R, d + t.rad[s])
    # momentum, angular momentum and inertia rebuilt from the members (velocities from the
    # record's rigid motion, positions from its frame)
    Pm = np.zeros(3)
    Lm = np.zeros(3)
    I = np.zeros((3, 3))
    v = np.empty(3)
    d = np.empty(3)
    for q in range(n):
        s = members[q]
        m = t.mass[s]
        for r in range(3):
            d[r] = cs[q, r] - t.X[a, r]
        v[0] = t.V[a, 0] + t.W[a, 1] * d[2] - t.W[a, 2] * d[1]
        v[1] = t.V[a, 1] + t.W[a, 2] * d[0] - t.W[a, 0] * d[2]
        v[2] = t.V[a, 2] + t.W[a, 0] * d[1] - t.W[a, 1] * d[0]
        for r in range(3):
            Pm[r] += m * v[r]
            d[r] = cs[q, r] - X[r]
        iso = 0.4 * m * t.rad[s] ** 2
        Lm[0] += iso * t.W[a, 0] + m * (d[1] * v[2] - d[2] * v[1])
        Lm[1] += iso * t.W[a, 1] + m * (d[2] * v[0] - d[0] * v[2])
        Lm[2] += iso * t.W[a, 2] + m * (d[0] * v[1] - d[1] * v[0])
        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        for r in range(3):
            I[r, r] += iso + m * d2
            for c in range(3):
                I[r, c] -= m * d[r] * d[c]
    Vn = np.sqrt(t.V[a, 0] ** 2 + t.V[a, 1] ** 2 + t.V[a, 2] ** 2)
    Wn = np.sqrt(t.W[a, 0] ** 2 + t.W[a, 1] ** 2 + t.W[a, 2] ** 2)
    Irec = np.empty((3, 3))
    lab_inertia(t, a, Irec)
    w = np.empty(3)
    vec = np.empty((3, 3))
    _sym_eig3(I, np.empty((3, 3)), np.empty((3, 3)), w, vec)
    Imax = max(w[2], t.Ib[a, 0], t.Ib[a, 1], t.Ib[a, 2])
    dX = 0.0
    dP = 0.0
    dL = 0.0
    dI = 0.0
    dIb = 0.0
    for r in range(3):
        dX = max(dX, abs(X[r] - t.X[a, r]))
        dP = max(dP, abs(Pm[r] - M * t.V[a, r]))
        dL = max(dL, abs(Lm[r] - t.L[a, r]))
        dIb = max(dIb, abs(w[r] - t.Ib[a, r]))
        for c in range(3):
            dI = max(dI, abs(I[r, c] - Irec[r, c]))
    _worst(t, AUDIT_POS, dpos / R)
    _worst(t, AUDIT_X, dX / R)
    _worst(t, AUDIT_P, dP / (M * (Vn + Wn * R)) if Vn + Wn > 0.0 else dP)
    _worst(t, AUDIT_L, dL / (Imax * Wn + M * Vn * R) if Vn + Wn > 0.0 else dL)
    _worst(t, AUDIT_I, dI / Imax)
    _worst(t, AUDIT_IB, dIb / Imax)
    _worst(t, AUDIT_EXTENT, R / extent_bound(t, a))
    t.audit[AUDIT_FAILURES] += fails
    return fails


@kernel
def _worst(t, k, x):
    # NaN counts as the worst deviation
    if not x <= t.audit[k]:
        t.audit[k] = x if x == x else np.inf


@kernel
def audit_images(t, x, tag, image, nlocal):
    """The image flags of the local atoms against the unwrapped centres: x + image L must be
    t.pos, up to the rounding of x = pos - image L (a wrong flag is off by a box length).
    Called after a step's image changes reached LAMMPS; returns the number of atoms off (also
    added to t.audit[AUDIT_FAILURES])."""
    bad = 0
    for k in range(nlocal):
        s = tag[k] - 1
        ix, iy, iz = decode_image(image[k])
        u0 = x[k, 0] + ix * t.box[0] - t.pos[s, 0]
        u1 = x[k, 1] + iy * t.box[1] - t.pos[s, 1]
        u2 = x[k, 2] + iz * t.box[2] - t.pos[s, 2]
        if max(abs(u0) / t.box[0], abs(u1) / t.box[1], abs(u2) / t.box[2]) > 1e-9:
            bad += 1
    t.audit[AUDIT_FAILURES] += bad
    return bad
