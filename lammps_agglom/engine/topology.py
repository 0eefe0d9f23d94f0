"""Merges (paper eq. 9), restructuring (section 5, docs/model.md section 5) and splits, compiled,
each at the cost of the smaller part.

- A merge builds the merged record from the two records alone (masses and momenta summed, L
  about the new centre, the inertia by the parallel-axis theorem), O(1). The larger body keeps
  its id and its reference frame, so its members' offsets do not change; only the smaller
  body's members get offsets in that frame, its slot, and new image flags where it moves by a
  box vector (docs/model.md section 4).
- A split searches the bond graph from the ends of the broken bonds at once and stops as soon
  as one part is left unexplored (the part that stays, the largest) or every search has met:
  its cost is the size of the parts that leave. Each part that leaves gets its record from its
  members, summed in increasing tag order; the part that stays keeps the frame and gets its
  record by subtracting them (mass, momentum, angular momentum and inertia about the old centre
  of mass), so that the totals are conserved by construction.
Reference: lammps_agglom.aggregates (numpy + scipy.sparse.csgraph); tests check the two agree.
"""
import numpy as np

from . import params as P_
from .audit import audit_slot
from .flight import frame_of, omega_from_L, update_frame
from .jit import NONE, ONE, TWO, ZERO, inline, kernel
from .records import (WORK_RECORD, _sym_eig3, add_parallel_axis, edge_ratio, extent_bound,
                      fresh_record, lab_inertia, mq_add, mq_sub, mq_value, sym_eig3)  # noqa: F401
from .tables import (AUDIT_ON, BONDS_BROKEN, MEMBERS_TOUCHED, MEMBERS_VISITED, NEED,
                     NEED_MERGE, NEED_SCAN, NEED_SPLIT, NEED_WHY, REIMAGED, RESTRUCTURE_SCANS,
                     RESTRUCTURE_SKIPPED, SMALLER_PARTS, SPLITS, drop_frame, frame_row,
                     held_in_part, log_slot, log_sphere)

# Round-off margins of the restructuring bound (docs/model.md section 10): a relative one on the bound
# and on the threshold, and an absolute one, in units of the magnitudes the velocity change is
# computed from. Both are far above what the scan's own rounding can reach.
BOUND_REL = 1e-9
BOUND_ABS = 16.0 * np.finfo(np.float64).eps

WORK_OWN = 96  # doubles of scratch merge and split use themselves
SPLIT_SMALL = 32  # bodies of at most this many spheres split by labelling them all
WORK_TOPOLOGY = WORK_OWN + WORK_RECORD  # merge / restructure / split: their own, then fresh_record's


@kernel
def set_body_from_members(t, a, Vref, Wref, Xref):
    """The record of slot a from its spheres (already listed under t.head[a]), summed in
    increasing tag order (records.fresh_record: a new frame, rigid motion inherited from (Vref,
    Wref) about Xref); the list keeps its order. Positions t.pos are unchanged. For the
    builders of tables (state.py)."""
    n = 0
    s = t.head[a]
    while s >= 0:
        n += 1
        s = t.nxt[s]
    listed = np.empty(n, dtype=np.int64)
    s = t.head[a]
    for q in range(n):
        listed[q] = s
        s = t.nxt[s]
    fresh_record(t, a, np.sort(listed), n, Vref, Wref, Xref, np.empty(WORK_RECORD))
    update_frame(t, a)
    for q in range(n):
        t.prv[listed[q]] = listed[q - 1] if q > 0 else -1
        t.nxt[listed[q]] = listed[q + 1] if q + 1 < n else -1
    t.head[a] = listed[0]
    t.tail[a] = listed[n - 1]


@inline
def insert_bond(t, s, b):
    """Add b to the bond list of s, kept in increasing order (the order is then a function of
    the bonds alone, whatever the order in which they were made and broken)."""
    log_sphere(t, s)
    k = t.nbond[s]
    while k > 0 and t.bonds[s, k - 1] > b:
        t.bonds[s, k] = t.bonds[s, k - 1]
        k -= 1
    t.bonds[s, k] = b
    t.nbond[s] += 1


@inline
def remove_bond(t, s, b):
    """Remove b from the bond list of s, keeping it in order."""
    log_sphere(t, s)
    n = t.nbond[s]
    k = 0
    while k < n and t.bonds[s, k] != b:
        k += 1
    if k == n:
        return
    for q in range(k, n - 1):
        t.bonds[s, q] = t.bonds[s, q + 1]
    t.bonds[s, n - 1] = -1
    t.nbond[s] = n - 1


@kernel
def merge(t, A, B, i, j, shift, frame_shift, wk):
    """Adhesion of aggregates A and B through spheres i (of A) and j (of B), paper eq. 9, from
    the two records (module docstring). The spheres touch with B seen at X_B - shift box; the
    smaller body is moved by a box vector into the larger one's image (its spheres' image flags
    with it), and frame_shift (3,) receives what was added to A's positions (zero unless A is
    the one moved), so that a caller holding centres in A's image can follow. Returns the
    merged slot (the larger body's; at equal sizes the smaller id) or -1 if sphere i or j has
    no room for another bond. wk: WORK_TOPOLOGY doubles of scratch."""
    K = t.bonds.shape[1]
    if t.nbond[i] >= K or t.nbond[j] >= K:
        return -1
    nA = t.size[A]
    nB = t.size[B]
    if nA > nB or (nA == nB and A < B):
        keep = A
        other = B
    else:
        keep = B
        other = A
    if held_in_part(t, other, NEED_MERGE):  # a working set without its members: nothing written
        return -1
    log_slot(t, keep)
    log_slot(t, other)
    for r in range(3):
        frame_shift[r] = 0.0
    if shift[0] != 0 or shift[1] != 0 or shift[2] != 0:
        sign = -1 if other == B else 1
        sv = wk[0:3]
        for r in range(3):
            sv[r] = sign * shift[r] * t.box[r]
        s = t.head[other]
        while s >= 0:
            log_sphere(t, s)
            for r in range(3):
                t.pos[s, r] += sv[r]
                t.imgdelta[s, r] += sign * shift[r]
            s = t.nxt[s]
        t.count[REIMAGED] += t.size[other]
        Mo = t.M[other]
        # re-imaging changes sum X x MV by sv x M_o V_o: book it, it is not a physical change
        t.dL_img[0] += (sv[1] * t.V[other, 2] - sv[2] * t.V[other, 1]) * Mo
        t.dL_img[1] += (sv[2] * t.V[other, 0] - sv[0] * t.V[other, 2]) * Mo
        t.dL_img[2] += (sv[0] * t.V[other, 1] - sv[1] * t.V[other, 0]) * Mo
        for r in range(3):
            t.X[other, r] += sv[r]
        if other == A:
            for r in range(3):
                frame_shift[r] = sv[r]
    M1 = t.M[A]
    M2 = t.M[B]
    lo, hi = mq_add(t.Mq[A, 0], t.Mq[A, 1], t.Mq[B, 0], t.Mq[B, 1])
    M3 = mq_value(t, lo, hi)
    X3 = wk[3:6]
    V3 = wk[6:9]
    for r in range(3):
        X3[r] = (M1 * t.X[A, r] + M2 * t.X[B, r]) / M3
        V3[r] = (M1 * t.V[A, r] + M2 * t.V[B, r]) / M3
    L3 = wk[9:12]
    d1 = wk[12:15]
    d2 = wk[15:18]
    for r in range(3):
        d1[r] = t.X[A, r] - X3[r]
        d2[r] = t.X[B, r] - X3[r]
    for r in range(3):
        p = (r + 1) % 3
        q = (r + 2) % 3
        L3[r] = (t.L[A, r] + t.L[B, r] + M1 * (d1[p] * t.V[A, q] - d1[q] * t.V[A, p])
                 + M2 * (d2[p] * t.V[B, q] - d2[q] * t.V[B, p]))
    n_other = nB if other == B else nA
    if nA == 1 and nB == 1:
        # two free spheres: neither has a frame to keep, so the dimer's record is built from
        # its two spheres in tag order, in its principal frame (records.fresh_record); its
        # centre of mass and velocity are X3 and V3 to the last bit
        insert_bond(t, i, j)
        insert_bond(t, j, i)
        pair = t.search[0:2, 1]  # split's work array, free here
        pair[0] = min(i, j)
        pair[1] = max(i, j)
        zero = wk[18:21]
        for r in range(3):
            zero[r] = 0.0
        fresh_record(t, keep, pair, TWO, V3, zero, X3, wk[WORK_OWN:WORK_OWN + WORK_RECORD])
        for r in range(3):
            t.L[keep, r] = L3[r]
        omega_from_L(t, keep)
        t.size[other] = 0
        t.head[other] = -1
        t.tail[other] = -1
        drop_frame(t, other)  # a free sphere: none (uniform with the body merge below)
        t.count[MEMBERS_TOUCHED] += n_other
        t.count[SMALLER_PARTS] += n_other
        if t.audit[AUDIT_ON] != 0.0:
            audit_slot(t, keep)
        return keep
    # the inertia about X3 from the two lab tensors (parallel-axis theorem), then its axes
    I3 = wk[18:27].reshape((3, 3))
    Ik = wk[27:36].reshape((3, 3))
    lab_inertia(t, A, I3)
    add_parallel_axis(I3, M1, d1, 1.0)
    lab_inertia(t, B, Ik)
    add_parallel_axis(Ik, M2, d2, 1.0)
    for r in range(3):
        for c in range(3):
            I3[r, c] += Ik[r, c]
    w = wk[36:39]
    vec = wk[39:48].reshape((3, 3))
    _sym_eig3(I3, wk[48:57].reshape((3, 3)), wk[57:66].reshape((3, 3)), w, vec)
    # the larger body's frame is kept: G = Q P of keep (current), its origin h = X - G c
    fk = frame_of(t, keep)  # current: flight updates a plain frame's G and h not at all
    hK = wk[66:69]
    for r in range(3):
        hK[r] = t.X[keep, r] - (t.G[fk, r, 0] * t.c[fk, 0] + t.G[fk, r, 1] * t.c[fk, 1]
                                + t.G[fk, r, 2] * t.c[fk, 2])
    dd = wk[69:72]
    reach = t.reach[keep]
    s = t.head[other]
    while s >= 0:
        log_sphere(t, s)
        for r in range(3):
            dd[r] = t.pos[s, r] - hK[r]
        for k in range(3):
            t.off[s, k] = t.G[fk, 0, k] * dd[0] + t.G[fk, 1, k] * dd[1] + t.G[fk, 2, k] * dd[2]
        e = np.sqrt(t.off[s, 0] ** 2 + t.off[s, 1] ** 2 + t.off[s, 2] ** 2) + t.rad[s]
        if e > reach:
            reach = e
        t.agg[s] = keep
        s = t.nxt[s]
    # P = Q3^T G_keep and the centre in the kept frame, c = c_keep + G_keep^T (X3 - X_keep)
    for r in range(3):
        dd[r] = X3[r] - t.X[keep, r]
    for k in range(3):
        t.c[fk, k] += t.G[fk, 0, k] * dd[0] + t.G[fk, 1, k] * dd[1] + t.G[fk, 2, k] * dd[2]
    for r in range(3):
        for k in range(3):
            t.P[fk, r, k] = (vec[0, r] * t.G[fk, 0, k] + vec[1, r] * t.G[fk, 1, k]
                               + vec[2, r] * t.G[fk, 2, k])
    # splice the lists: keep's members, then other's
    log_sphere(t, t.tail[keep])
    t.nxt[t.tail[keep]] = t.head[other]
    t.prv[t.head[other]] = t.tail[keep]
    t.tail[keep] = t.tail[other]
    insert_bond(t, i, j)
    insert_bond(t, j, i)
    t.bond_ratio[keep] = min(t.bond_ratio[A], t.bond_ratio[B], edge_ratio(t, i, j))
    t.reach[keep] = reach
    t.Mq[keep, 0] = lo
    t.Mq[keep, 1] = hi
    t.M[keep] = M3
    t.size[keep] = nA + nB
    for r in range(3):
        t.X[keep, r] = X3[r]
        t.V[keep, r] = V3[r]
        t.L[keep, r] = L3[r]
        t.Ib[keep, r] = w[r]
        for c in range(3):
            t.Q[fk, r, c] = vec[r, c]
    t.size[other] = 0
    t.head[other] = -1
    t.tail[other] = -1
    drop_frame(t, other)
    t.plain[keep] = False
    omega_from_L(t, keep)
    update_frame(t, keep)
    t.count[MEMBERS_TOUCHED] += n_other
    t.count[SMALLER_PARTS] += n_other
    if t.audit[AUDIT_ON] != 0.0:
        audit_slot(t, keep)
    return keep


@kernel
def _break_marked(t, marked, nmarked, test_all, new_i, new_j, newb, nnew, broken, brk):
    """Remove every bond of the marked spheres except the untested ones: the bond (new_i,
    new_j) and the newb[:nnew] pairs, unless test_all. The removed bonds go to brk (rows
    (min, max)) for the splits. Returns the number removed."""
    nbroken = 0
    for q in range(nmarked):
        s = marked[q]
        k = 0
        while k < t.nbond[s]:
            b = t.bonds[s, k]
            if not test_all and ((s == new_i and b == new_j) or (s == new_j and b == new_i)
                                 or (nnew > 0 and _is_new(s, b, newb, nnew))):
                k += 1
                continue
            remove_bond(t, s, b)
            remove_bond(t, b, s)
            brk[nbroken, 0] = min(s, b)
            brk[nbroken, 1] = max(s, b)
            nbroken += 1
    for q in range(nmarked):
        broken[marked[q]] = False
    t.count[BONDS_BROKEN] += nbroken
    return nbroken


@kernel
def _is_new(s, b, newb, nnew):
    for q in range(nnew):
        if (newb[q, 0] == s and newb[q, 1] == b) or (newb[q, 0] == b and newb[q, 1] == s):
            return True
    return False


@kernel
def cannot_break(t, a, Vb, Wb, Xb, o, R_pre, ratio, dt, p):
    """The restructuring bound (docs/model.md section 10): True when no member of the pre-impact body
    o (rigid motion Vb[o], Wb[o] about Xb[o]), now in slot a, can have a bond broken by this
    impact. Its velocity change is affine in d = c - X_a: dv = c_o + dW_o x d with
    c_o = V_a - V_o - W_o x (X_a - X_o) and dW_o = W_a - W_o, so |dv| <= |c_o| + |dW_o| R, where
    R = min(extent bound of a, R_pre + |X_a - X_o|) bounds every member's |d| (R_pre: the
    body's extent bound before the impact; inf where it is not known). A member s breaks when
    f m_s |dv| / dt / A_s > sigma_u, and A_s / m_s >= A_f pi ratio for every member with a tested
    bond. The bound carries the margins BOUND_REL and BOUND_ABS, so that True is returned only
    where the scan, rounding included, could not break a bond. dt: the stress time, s."""
    x0 = t.X[a, 0] - Xb[o, 0]
    x1 = t.X[a, 1] - Xb[o, 1]
    x2 = t.X[a, 2] - Xb[o, 2]
    c0 = t.V[a, 0] - Vb[o, 0] - (Wb[o, 1] * x2 - Wb[o, 2] * x1)
    c1 = t.V[a, 1] - Vb[o, 1] - (Wb[o, 2] * x0 - Wb[o, 0] * x2)
    c2 = t.V[a, 2] - Vb[o, 2] - (Wb[o, 0] * x1 - Wb[o, 1] * x0)
    w0 = t.W[a, 0] - Wb[o, 0]
    w1 = t.W[a, 1] - Wb[o, 1]
    w2 = t.W[a, 2] - Wb[o, 2]
    dX = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    R = min(extent_bound(t, a), R_pre + dX)
    Va = np.sqrt(t.V[a, 0] ** 2 + t.V[a, 1] ** 2 + t.V[a, 2] ** 2)
    Vo = np.sqrt(Vb[o, 0] ** 2 + Vb[o, 1] ** 2 + Vb[o, 2] ** 2)
    Wa = np.sqrt(t.W[a, 0] ** 2 + t.W[a, 1] ** 2 + t.W[a, 2] ** 2)
    Wo = np.sqrt(Wb[o, 0] ** 2 + Wb[o, 1] ** 2 + Wb[o, 2] ** 2)
    rounding = BOUND_ABS * (Va + Vo + (Wa + Wo) * (R + dX))
    bound = (np.sqrt(c0 * c0 + c1 * c1 + c2 * c2) + np.sqrt(w0 * w0 + w1 * w1 + w2 * w2) * R
             + rounding) * (1.0 + BOUND_REL)
    threshold = p[P_.SIGMA_U] * dt * p[P_.A_F] * np.pi * ratio * (1.0 - BOUND_REL)
    # written so that NaN anywhere means "scan"
    return p[P_.STRESS_FACTOR] * bound < threshold


@kernel
def restructure(t, slot0, slot1, Vb, Wb, Xb, Rb, ratio_b, head_b, size_b, new_i, new_j,
                duration, p, broken, wk):
    """docs/model.md section 5 after one impact, for the two pre-impact bodies o = 0, 1 (rigid
    motion Vb[o], Wb[o] about Xb[o], extent bound Rb[o], Tables.bond_ratio ratio_b[o], member list
    from head_b[o], size_b[o] members).
    Rebound (slot1 >= 0): body 0 is now slot0, body 1 slot1. Adhesion (slot1 < 0): both are in
    slot0, whose list is the members of the body that kept its slot, then the other's; the bond
    (new_i, new_j) it made is not tested unless p[BONDS_ALL].
    A body whose members the bound (cannot_break) rules out is not visited, unless
    p[NO_BOUND]; the spheres tested, their order and the bonds broken are those of a scan of
    every member. broken: scratch bool (N,); wk: WORK_TOPOLOGY doubles. Returns the number of
    bonds broken; the aggregates that lost bonds are split into their connected components."""
    sigma_u = p[P_.SIGMA_U]
    factor = p[P_.STRESS_FACTOR]
    A_f = p[P_.A_F]
    test_all = p[P_.BONDS_ALL] != 0.0
    one = p[P_.STRESS_AREA] != 0.0  # docs/model.md section 9: stress_area one
    dt = p[P_.SIM_DT] if p[P_.STRESS_DT] != 0.0 else duration  # section 9: stress_dt step
    no_newb = t.bonds[:0]  # no bonds made earlier in the step are exempt here
    use_bound = p[P_.NO_BOUND] == 0.0
    merged = slot1 < 0
    # bodies in list order: after an adhesion the one that kept its slot comes first
    first = 1 if merged and head_b[1] == t.head[slot0] else 0
    nmarked = 0
    marked = np.empty(0, dtype=np.int64)
    marked_in = np.zeros(2, dtype=np.bool_)
    for q in range(2):
        o = first if q == 0 else 1 - first
        a = slot0 if merged or o == 0 else slot1
        stop = head_b[1 - first] if merged and q == 0 else -1
        if use_bound:
            ratio = ratio_b[o]
            if test_all and new_i >= 0:
                ratio = min(ratio, edge_ratio(t, new_i, new_j))
            if ratio == np.inf:
                continue  # no bond among its members to test
            if cannot_break(t, a, Vb, Wb, Xb, o, Rb[o], ratio, dt, p):
                t.count[RESTRUCTURE_SKIPPED] += 1
                continue
        if head_b[o] < -1:  # held in part by a working set (tables.held_in_part)
            t.changes[NEED] = a + 1
            t.changes[NEED_WHY] = NEED_SCAN
            return 0
        t.count[RESTRUCTURE_SCANS] += 1
        t.count[MEMBERS_VISITED] += size_b[o]
        if marked.shape[0] == 0:
            # the marked spheres, then room for the bonds they can lose (one allocation)
            marked = np.empty((size_b[0] + size_b[1]) * (1 + 2 * t.bonds.shape[1]),
                              dtype=np.int64)
        before = nmarked
        s = head_b[o]
        while s != stop:
            nb = t.nbond[s]
            if nb > 0:
                area = tested_area(t, s, A_f, test_all, new_i, new_j, no_newb, 0, one)
                if area > 0.0:
                    dv = wk[0:3]
                    dpb = wk[3:6]
                    dpa = wk[6:9]
                    for r in range(3):
                        dpb[r] = t.pos[s, r] - Xb[o, r]
                        dpa[r] = t.pos[s, r] - t.X[a, r]
                    for r in range(3):
                        p1 = (r + 1) % 3
                        p2 = (r + 2) % 3
                        va = t.V[a, r] + t.W[a, p1] * dpa[p2] - t.W[a, p2] * dpa[p1]
                        vb = Vb[o, r] + Wb[o, p1] * dpb[p2] - Wb[o, p2] * dpb[p1]
                        dv[r] = va - vb
                    dv2 = dv[0] ** 2 + dv[1] ** 2 + dv[2] ** 2
                    if over_strength(factor, t.mass[s], dv2, dt, area, sigma_u):
                        broken[s] = True
                        marked[nmarked] = s
                        nmarked += 1
            s = t.nxt[s]
        marked_in[o] = nmarked > before
    if nmarked == 0:
        return 0
    room = size_b[0] + size_b[1]
    brk = marked[room:room + 2 * nmarked * t.bonds.shape[1]].reshape((-1, 2))
    nbroken = _break_marked(t, marked, nmarked, test_all, new_i, new_j,
                            no_newb, ZERO, broken, brk)
    # bonds join members of one aggregate only, so a slot none of whose members broke a bond
    # keeps its one component: splitting it would change nothing
    if merged:
        split(t, slot0, brk, nbroken, wk)
    else:
        for o in range(2):
            if marked_in[o]:
                split(t, slot0 if o == 0 else slot1, brk, nbroken, wk)
    return nbroken


@inline
def tested_area(t, s, A_f, test_all, new_i, new_j, newb, nnew, one):
    """Area A_s of the tested bonds of sphere s, m^2 (0 when none is tested): the sum of
    A_f pi min(a_s, a_b)^2 over them (docs/model.md section 5), or with `one` the largest
    single term (section 9, stress_area one). Untested unless test_all: the bond (new_i,
    new_j) and the newb[:nnew] pairs (bonds made earlier in the step)."""
    area = 0.0
    big = 0.0
    for k in range(t.nbond[s]):
        b = t.bonds[s, k]
        if not test_all:
            if (s == new_i and b == new_j) or (s == new_j and b == new_i):
                continue
            if nnew > 0 and _is_new(s, b, newb, nnew):
                continue
        amin = min(t.rad[s], t.rad[b])
        a2 = A_f * np.pi * amin * amin
        area += a2
        if a2 > big:
            big = a2
    return big if one else area


@inline
def over_strength(factor, m, dv2, dt, area, sigma_u):
    """Does sphere s of mass m (kg), whose velocity changed by sqrt(dv2) (m/s) over dt (s),
    break its bonds? Its stress F_s / A_s with F_s = factor m |dv| / dt (paper eq. 10 with
    the stress factor of docs/model.md section 9), against sigma_u (Pa)."""
    F = factor * m * np.sqrt(dv2) / dt
    return F / area > sigma_u


@inline
def sphere_velocity(t, s, out):
    """Velocity of sphere s from its aggregate's rigid motion, V + W x (c - X), m/s."""
    a = t.agg[s]
    dx = t.pos[s, 0] - t.X[a, 0]
    dy = t.pos[s, 1] - t.X[a, 1]
    dz = t.pos[s, 2] - t.X[a, 2]
    out[0] = t.V[a, 0] + t.W[a, 1] * dz - t.W[a, 2] * dy
    out[1] = t.V[a, 1] + t.W[a, 2] * dx - t.W[a, 0] * dz
    out[2] = t.V[a, 2] + t.W[a, 0] * dy - t.W[a, 1] * dx


@inline
def record_touch(t, a, duration, ws, v):
    """Per-step restructuring (docs/model.md section 9, restructure step): record the members
    of slot a in the workspace ws before an impact changes them: the velocity of each sphere
    first met this step (v: (3,) scratch) and the shortest impact duration (s) it took part
    in."""
    s = t.head[a]
    while s >= 0:
        if not ws.touched[s]:
            ws.touched[s] = True
            sphere_velocity(t, s, v)
            for r in range(3):
                ws.v0[s, r] = v[r]
            ws.tlist[ws.n[0]] = s
            ws.n[0] += 1
        if duration < ws.dur[s]:
            ws.dur[s] = duration
        s = t.nxt[s]


@kernel
def restructure_step(t, ws, p, broken, wk):
    """Per-step restructuring (docs/model.md section 9, restructure step): every sphere recorded
    in ws this step is tested once, with its velocity change over the step, over the
    shortest impact it took part in (or the time step, with stress_dt step); bonds made
    during the step are not tested unless bonds_tested all. The aggregates that lost bonds
    are split. The records are cleared. broken: scratch bool (N,); wk: WORK_TOPOLOGY
    doubles. Returns the number of bonds broken."""
    sigma_u = p[P_.SIGMA_U]
    factor = p[P_.STRESS_FACTOR]
    A_f = p[P_.A_F]
    test_all = p[P_.BONDS_ALL] != 0.0
    one = p[P_.STRESS_AREA] != 0.0
    step_dt = p[P_.STRESS_DT] != 0.0
    nt = ws.n[0]
    nnew = ws.n[1]
    marked = np.empty(nt, dtype=np.int64)
    nmarked = 0
    v = wk[0:3]
    for q in range(nt):
        s = ws.tlist[q]
        if t.nbond[s] == 0:
            continue
        area = tested_area(t, s, A_f, test_all, -1, -1, ws.newb, nnew, one)
        if area <= 0.0:
            continue
        sphere_velocity(t, s, v)
        dv2 = 0.0
        for r in range(3):
            dv2 += (v[r] - ws.v0[s, r]) ** 2
        dt = p[P_.SIM_DT] if step_dt else ws.dur[s]
        if over_strength(factor, t.mass[s], dv2, dt, area, sigma_u):
            broken[s] = True
            marked[nmarked] = s
            nmarked += 1
    nbroken = 0
    if nmarked > 0:
        brk = np.empty((nmarked * t.bonds.shape[1], 2), dtype=np.int64)
        nbroken = _break_marked(t, marked, nmarked, test_all, NONE, NONE, ws.newb, nnew, broken,
                                brk)
        # split each aggregate that lost a bond, once
        for q in range(nbroken):
            a = t.agg[brk[q, 0]]
            if ws.slot_mark[a] < 0:
                ws.slot_mark[a] = 1
        for q in range(nbroken):
            a = t.agg[brk[q, 0]]
            if ws.slot_mark[a] > 0:
                ws.slot_mark[a] = -1
                split(t, a, brk, nbroken, wk)
    clear_touched(ws)
    return nbroken


@kernel
def clear_touched(ws):
    """Forget the step's records in ws (they are kept clean between steps)."""
    for q in range(ws.n[0]):
        s = ws.tlist[q]
        ws.touched[s] = False
        ws.dur[s] = np.inf
    ws.n[0] = 0
    ws.n[1] = 0



@inline
def _find(parent, g):
    """The root of g in the union-find forest parent (paths halved on the way): split's
    searches here, the clusters of bodies of contacts prestep, the contact islands."""
    while parent[g] != g:
        parent[g] = parent[parent[g]]
        g = parent[g]
    return g


@kernel
def split(t, a, brk, nbrk, wk):
    """Split slot a into the connected components of its bond graph after the bonds brk[:nbrk]
    (rows (min, max) tags - 1; those of other slots are ignored) broke. Returns the number of
    parts (1: still one body).

    The search: a breadth-first search from every end of a broken bond (the seeds, in
    increasing tag order), one node per active search per round; searches that meet join.
    A search whose queue empties has found a whole part. The k bonds that broke make at most
    k + 1 parts (exactly that many in a tree, and the engine's bonds form trees: docs/model.md
    section 10.3), so once k parts are found, or one search is left, the active searches are
    all in the last part; the search stops there as soon as they have labelled at least as
    many spheres as the largest part found (or when no search is active). That part, or else
    the largest part found (at equal sizes the one of the smaller seed), is the part that
    stays; every other part leaves. Every part holds a seed when the body falls apart, so the
    cost is about the size of the parts that leave, and a body that is still connected (a
    cycle: only a user's data file makes them) is usually found so within a few bonds.
    Each part that leaves gets its record from its members in increasing tag order
    (records.fresh_record: a new frame, the rigid motion of a). The part that stays keeps a's
    frame and its record is a's minus the parts that leave: mass exactly; first moment,
    momentum, angular momentum and inertia about a's centre of mass X. Its reach and
    bond_ratio stay a's (bounds of a subset). Ids: the part holding the sphere a keeps the id;
    every other part takes its smallest tag (the part that stays finds it by walking its
    members, as likely as the id's sphere is to leave).
    wk: WORK_TOPOLOGY doubles of scratch."""
    if held_in_part(t, a, NEED_SPLIT):  # a working set without its members (tables.held_in_part)
        return 1
    kbr = 0  # bonds of slot a that broke: a cut can add one part at most
    for q in range(nbrk):
        if t.agg[brk[q, 0]] == a:
            kbr += 1
    if kbr == 0:
        return 1
    if t.size[a] <= SPLIT_SMALL:
        return _split_small(t, a, wk)
    seeds = np.empty(2 * kbr, dtype=np.int64)
    ns = 0
    for q in range(nbrk):
        if t.agg[brk[q, 0]] == a:
            for e in range(2):
                seeds[ns] = brk[q, e]
                ns += 1
    seeds = np.sort(seeds)
    k = 0
    for q in range(ns):
        if q == 0 or seeds[q] != seeds[k - 1]:
            seeds[k] = seeds[q]
            k += 1
    ns = k
    label = t.scratch  # -1 everywhere on entry and on exit
    vis = t.search[:, 0]
    link = t.search[:, 1]
    iw = np.empty(5 * ns, dtype=np.int64)  # one allocation for the searches' bookkeeping
    parent = iw[0:ns]
    qh = iw[ns:2 * ns]
    qt = iw[2 * ns:3 * ns]
    cnt = iw[3 * ns:4 * ns]
    part_of = iw[4 * ns:5 * ns]
    for g in range(ns):
        parent[g] = g
        cnt[g] = 1
    done = np.zeros(ns, dtype=np.bool_)
    nv = 0
    for g in range(ns):
        s = seeds[g]
        label[s] = g
        vis[nv] = s
        nv += 1
        link[s] = -1
        qh[g] = s
        qt[g] = s
    active = ns
    ndone = 0
    biggest = 0
    while True:
        for g in range(ns):
            if parent[g] != g or done[g]:
                continue
            s = qh[g]
            qh[g] = link[s]
            if qh[g] < 0:
                qt[g] = -1
            root = g
            for k in range(t.nbond[s]):
                b = t.bonds[s, k]
                lb = label[b]
                if lb < 0:
                    label[b] = root
                    vis[nv] = b
                    nv += 1
                    link[b] = -1
                    if qt[root] < 0:
                        qh[root] = b
                    else:
                        link[qt[root]] = b
                    qt[root] = b
                    cnt[root] += 1
                else:
                    r2 = _find(parent, lb)
                    if r2 != root:  # two searches met: one search from now on
                        lo = min(root, r2)
                        hi = max(root, r2)
                        parent[hi] = lo
                        if qh[hi] >= 0:
                            if qt[lo] < 0:
                                qh[lo] = qh[hi]
                            else:
                                link[qt[lo]] = qh[hi]
                            qt[lo] = qt[hi]
                        cnt[lo] += cnt[hi]
                        active -= 1
                        root = lo
            if qh[root] < 0:
                done[root] = True
                active -= 1
                ndone += 1
                if cnt[root] > biggest:
                    biggest = cnt[root]
        if active == 0:
            break
        if active == 1 or ndone == kbr:
            # the active searches are all in one part: the only one left (kbr cuts make at
            # most kbr + 1 parts, exactly that many in a tree); it stays once it is known to be
            # at least as large as every part found
            explored = 0
            for g in range(ns):
                if parent[g] == g and not done[g]:
                    explored += cnt[g]
                    root = g
            if explored >= biggest:
                break
    # the part that stays: the active searches' (one part), or else the largest part found
    stay = -1
    if active > 0:
        for g in range(ns):
            if parent[g] == g and not done[g]:
                if stay < 0:
                    stay = g
                else:  # one part: its searches become one
                    parent[g] = stay
    else:
        for g in range(ns):
            if parent[g] == g and (stay < 0 or cnt[g] > cnt[stay]):
                stay = g
    nparts = 0
    for g in range(ns):
        part_of[g] = -1
    for g in range(ns):
        if parent[g] == g and g != stay:
            part_of[g] = nparts
            nparts += 1
    t.count[MEMBERS_TOUCHED] += nv
    if nparts == 0:
        for q in range(nv):
            label[vis[q]] = -1
        return 1
    # the spheres that leave, by part and then by tag
    nleave = 0
    for q in range(nv):
        if _find(parent, label[vis[q]]) != stay:
            nleave += 1
    key = np.empty(nleave, dtype=np.int64)
    N = t.agg.shape[0]
    k = 0
    for q in range(nv):
        s = vis[q]
        r = _find(parent, label[s])
        if r != stay:
            key[k] = part_of[r] * N + s
            k += 1
    key.sort()
    holder = _find(parent, label[a]) if label[a] >= 0 else stay  # the part of the id's sphere
    for q in range(nv):
        label[vis[q]] = -1
    # a's record before any slot is written: a part may take the slot a
    log_slot(t, a)
    fa = frame_of(t, a)  # current: flight updates a plain frame's G and h not at all
    old = wk[0:48]
    Mold = t.M[a]
    lo_old = t.Mq[a, 0]
    hi_old = t.Mq[a, 1]
    for r in range(3):
        old[r] = t.X[a, r]
        old[3 + r] = t.V[a, r]
        old[6 + r] = t.W[a, r]
        old[9 + r] = t.L[a, r]
        old[12 + r] = t.c[fa, r]
        old[15 + r] = t.Ib[a, r]
        for c in range(3):
            old[18 + 3 * r + c] = t.G[fa, r, c]
            old[27 + 3 * r + c] = t.Q[fa, r, c]
    reach_old = t.reach[a]
    ratio_old = t.bond_ratio[a]
    n_old = t.size[a]
    Xo = old[0:3]
    Vo = old[3:6]
    Wo = old[6:9]
    # the leaving spheres out of a's member list
    for q in range(nleave):
        s = key[q] % N
        p_ = t.prv[s]
        n_ = t.nxt[s]
        log_sphere(t, s)
        if p_ >= 0:
            log_sphere(t, p_)
            t.nxt[p_] = n_
        else:
            t.head[a] = n_
        if n_ >= 0:
            log_sphere(t, n_)
            t.prv[n_] = p_
        else:
            t.tail[a] = p_
    s_head = t.head[a]
    s_tail = t.tail[a]
    # each part that leaves, from its members; the sums the part that stays subtracts
    sum_lo = np.uint64(0)
    sum_hi = np.uint64(0)
    first_moment = wk[48:51]
    momentum = wk[51:54]
    ang = wk[54:57]
    Isum = wk[57:66].reshape((3, 3))
    Ik = wk[66:75].reshape((3, 3))
    dk = wk[75:78]
    for r in range(3):
        first_moment[r] = 0.0
        momentum[r] = 0.0
        ang[r] = 0.0
        for c in range(3):
            Isum[r, c] = 0.0
    slots = np.empty(nparts, dtype=np.int64)
    q0 = 0
    n_leave = 0
    for part in range(nparts):
        q1 = q0
        while q1 < nleave and key[q1] // N == part:
            q1 += 1
        members = np.empty(q1 - q0, dtype=np.int64)
        for q in range(q0, q1):
            members[q - q0] = key[q] % N
        r_part = -1
        for g in range(ns):
            if part_of[g] == part:
                r_part = g
        slot = a if r_part == holder else members[0]
        slots[part] = slot
        n = q1 - q0
        n_leave += n
        fresh_record(t, slot, members, n, Vo, Wo, Xo, wk[WORK_OWN:WORK_OWN + WORK_RECORD])
        update_frame(t, slot)
        sum_lo, sum_hi = mq_add(sum_lo, sum_hi, t.Mq[slot, 0], t.Mq[slot, 1])
        Mk = t.M[slot]
        for r in range(3):
            dk[r] = t.X[slot, r] - Xo[r]
            first_moment[r] += Mk * dk[r]
            momentum[r] += Mk * t.V[slot, r]
        ang[0] += t.L[slot, 0] + Mk * (dk[1] * t.V[slot, 2] - dk[2] * t.V[slot, 1])
        ang[1] += t.L[slot, 1] + Mk * (dk[2] * t.V[slot, 0] - dk[0] * t.V[slot, 2])
        ang[2] += t.L[slot, 2] + Mk * (dk[0] * t.V[slot, 1] - dk[1] * t.V[slot, 0])
        lab_inertia(t, slot, Ik)
        add_parallel_axis(Ik, Mk, dk, 1.0)
        for r in range(3):
            for c in range(3):
                Isum[r, c] += Ik[r, c]
        q0 = q1
    # the part that stays: its id, then its record
    n_stay = n_old - n_leave
    sS = a
    if holder != stay:
        sS = s_head
        s = s_head
        while s >= 0:
            if s < sS:
                sS = s
            s = t.nxt[s]
        s = s_head
        while s >= 0:
            log_sphere(t, s)
            t.agg[s] = sS
            s = t.nxt[s]
        t.count[MEMBERS_TOUCHED] += 2 * n_stay
    log_slot(t, sS)
    t.head[sS] = s_head
    t.tail[sS] = s_tail
    if n_stay == 1:
        single = np.empty(1, dtype=np.int64)
        single[0] = s_head
        fresh_record(t, sS, single, ONE, Vo, Wo, Xo, wk[WORK_OWN:WORK_OWN + WORK_RECORD])
        update_frame(t, sS)
    else:
        lo, hi = mq_sub(lo_old, hi_old, sum_lo, sum_hi)
        MS = mq_value(t, lo, hi)
        t.Mq[sS, 0] = lo
        t.Mq[sS, 1] = hi
        t.M[sS] = MS
        t.size[sS] = n_stay
        dS = wk[78:81]
        for r in range(3):
            dS[r] = -first_moment[r] / MS
            t.X[sS, r] = Xo[r] + dS[r]
            t.V[sS, r] = (Mold * Vo[r] - momentum[r]) / MS
        VS0, VS1, VS2 = t.V[sS, 0], t.V[sS, 1], t.V[sS, 2]
        t.L[sS, 0] = old[9] - ang[0] - MS * (dS[1] * VS2 - dS[2] * VS1)
        t.L[sS, 1] = old[10] - ang[1] - MS * (dS[2] * VS0 - dS[0] * VS2)
        t.L[sS, 2] = old[11] - ang[2] - MS * (dS[0] * VS1 - dS[1] * VS0)
        # a's lab inertia about X, minus the parts about X, moved to X_S
        IS = wk[57:66].reshape((3, 3))  # over Isum, element by element
        for r in range(3):
            for c in range(3):
                IS[r, c] = (old[27 + 3 * r] * old[15] * old[27 + 3 * c]
                            + old[27 + 3 * r + 1] * old[16] * old[27 + 3 * c + 1]
                            + old[27 + 3 * r + 2] * old[17] * old[27 + 3 * c + 2]) - Isum[r, c]
        add_parallel_axis(IS, MS, dS, -1.0)
        w = wk[81:84]
        vec = wk[84:93].reshape((3, 3))
        _sym_eig3(IS, wk[WORK_OWN:WORK_OWN + 9].reshape((3, 3)),
                  wk[WORK_OWN + 9:WORK_OWN + 18].reshape((3, 3)), w, vec)
        # the kept frame: P = Q_S^T G_a, c = c_a + G_a^T (X_S - X), and Q_S, in sS's frame
        # pool row (a's, or a new one where the part that stays changes its id)
        fs = frame_row(t, sS)
        for r in range(3):
            t.Ib[sS, r] = w[r]
            for c in range(3):
                t.Q[fs, r, c] = vec[r, c]
        for r in range(3):
            for k in range(3):
                t.P[fs, r, k] = (vec[0, r] * old[18 + k] + vec[1, r] * old[21 + k]
                                 + vec[2, r] * old[24 + k])
        for k in range(3):
            t.c[fs, k] = old[12 + k] + (old[18 + k] * dS[0] + old[21 + k] * dS[1]
                                        + old[24 + k] * dS[2])
        t.reach[sS] = reach_old
        t.bond_ratio[sS] = ratio_old
        t.plain[sS] = False
        omega_from_L(t, sS)
        update_frame(t, sS)
    t.count[SPLITS] += nparts
    t.count[SMALLER_PARTS] += n_leave
    if t.audit[AUDIT_ON] != 0.0:
        audit_slot(t, sS)
        for part in range(nparts):
            audit_slot(t, slots[part])
    return nparts + 1


@kernel
def _split_small(t, a, wk):
    """split of a body of at most SPLIT_SMALL spheres: its members labelled by component
    (depth-first from each member in increasing tag order), and every piece's record from its
    members in tag order (records.fresh_record: a new frame, the body's rigid motion), the
    piece that stays included: for a body this small the search's bookkeeping would cost more
    than the body. Ids as split gives them: the piece holding the sphere a keeps the id, every
    other piece takes its smallest tag. No allocation (the dimers of the literal scene split
    at every other impact)."""
    n = t.size[a]
    label = t.scratch  # -1 everywhere on entry and on exit
    mem = t.search[:, 0]
    stk = t.search[:, 1]
    s = t.head[a]
    for q in range(n):
        mem[q] = s
        s = t.nxt[s]
    for q in range(1, n):  # increasing tag order (insertion sort: n is small)
        v = mem[q]
        k = q - 1
        while k >= 0 and mem[k] > v:
            mem[k + 1] = mem[k]
            k -= 1
        mem[k + 1] = v
    ncomp = 0
    for q in range(n):
        s0 = mem[q]
        if label[s0] >= 0:
            continue
        label[s0] = ncomp
        stk[0] = s0
        top = 1
        while top > 0:
            top -= 1
            s = stk[top]
            for k in range(t.nbond[s]):
                b = t.bonds[s, k]
                if label[b] < 0:
                    label[b] = ncomp
                    stk[top] = b
                    top += 1
        ncomp += 1
    t.count[MEMBERS_TOUCHED] += n
    if ncomp > 1:
        old = wk[0:9]
        for r in range(3):
            old[r] = t.V[a, r]
            old[3 + r] = t.W[a, r]
            old[6 + r] = t.X[a, r]
        largest = 0
        for c in range(ncomp):
            nc = 0
            slot = -1
            for q in range(n):
                if label[mem[q]] == c:
                    stk[nc] = mem[q]
                    nc += 1
                    if mem[q] == a:
                        slot = a
            if slot < 0:
                slot = stk[0]  # its smallest tag
            largest = max(largest, nc)
            fresh_record(t, slot, stk[0:nc], nc, old[0:3], old[3:6], old[6:9],
                         wk[WORK_OWN:WORK_OWN + WORK_RECORD])
        t.count[SPLITS] += ncomp - 1
        t.count[SMALLER_PARTS] += n - largest
    for q in range(n):
        label[mem[q]] = -1
    if ncomp > 1 and t.audit[AUDIT_ON] != 0.0:
        # after the labels are cleared: the audit's own search uses them
        for q in range(n):
            a2 = t.agg[mem[q]]
            if t.head[a2] == mem[q]:
                audit_slot(t, a2)
    return ncomp
