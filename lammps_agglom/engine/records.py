"""A body's record and the arithmetic on it that no order of events or partition can change.

A body (an aggregate of two or more spheres) is its record: the mass M, kept exactly (Mq, an
integer of Tables.mass_unit), the centre of mass X, V, W, L about X, the principal axes Q and
moments Ib, and its reference frame: a member s sits at c_s = h + G off_s with G = Q P and
h = X - G c (docs/model.md section 1). This module holds what builds or reads a record:
  - exact masses (sphere_mq, mq_add, mq_sub, mq_value): the mass of any set of spheres, in any
    order of sums and differences, is the same integer, so M is the correctly rounded sum of
    the member masses whatever the history of merges and splits that made the body;
  - the lab-frame inertia tensor of a record, the parallel-axis term, the principal axes
    (sym_eig3, written out: LAPACK's eigenvectors for degenerate moments depend on its
    threading);
  - a record from its members (fresh_record), summed in the order given (increasing tag order
    wherever the engine calls it), in a new frame: the principal frame at the centre of mass;
  - the bounds the restructuring test reads (extent_bound, edge_ratio).
Merges and splits (topology.py) combine records with these; engine/audit.py rebuilds records
from their members with them and compares.
"""
import numpy as np

from .jit import inline, kernel
from .tables import drop_frame, frame_row, log_slot, log_sphere

WORK_RECORD = 45  # doubles of scratch fresh_record needs

_TWO64 = 18446744073709551616.0  # 2^64


@inline
def sphere_mq(t, s):
    """The mass of sphere s as an exact integer of t.mass_unit[0]: (low, high) 64-bit words."""
    x = t.mass[s] * t.mass_unit[1]  # exact: 2^-E, the unit a power of 2 below every last bit
    if x < _TWO64:
        return np.uint64(x), np.uint64(0)
    hi = np.floor(x / _TWO64)
    return np.uint64(x - hi * _TWO64), np.uint64(hi)


@inline
def mq_add(lo1, hi1, lo2, hi2):
    """(lo1, hi1) + (lo2, hi2), 128-bit unsigned, exact."""
    lo = lo1 + lo2
    carry = np.uint64(1) if lo < lo1 else np.uint64(0)
    return lo, hi1 + hi2 + carry


@inline
def mq_sub(lo1, hi1, lo2, hi2):
    """(lo1, hi1) - (lo2, hi2), 128-bit unsigned, exact (the first is the larger)."""
    borrow = np.uint64(1) if lo1 < lo2 else np.uint64(0)
    return lo1 - lo2, hi1 - hi2 - borrow


@inline
def mq_value(t, lo, hi):
    """The exact mass (lo, hi) in kg, correctly rounded to a double."""
    if hi == np.uint64(0):
        return float(lo) * t.mass_unit[0]  # uint64 -> double rounds to nearest; 2^E exact
    # top 64 bits of the 128-bit value, the bits shifted out kept as a sticky bit so that the
    # one rounding to 53 bits is the correct one
    k = 0
    h = hi
    while h > np.uint64(0):
        h = h >> np.uint64(1)
        k += 1
    top = (hi << np.uint64(64 - k)) | (lo >> np.uint64(k))
    if lo & ((np.uint64(1) << np.uint64(k)) - np.uint64(1)) != np.uint64(0):
        top = top | np.uint64(1)
    return float(top) * (t.mass_unit[0] * 2.0 ** k)


@kernel
def sym_eig3(A):
    """Eigenvalues (ascending) and right-handed orthonormal eigenvectors (columns) of a
    symmetric 3x3 matrix by cyclic Jacobi rotations. Written out rather than LAPACK: LAPACK's
    result for degenerate moments (every dimer) depends on its threading, and the tables
    must come out bit-identical on every rank and every launch."""
    w = np.empty(3)
    vec = np.empty((3, 3))
    _sym_eig3(A, np.empty((3, 3)), np.empty((3, 3)), w, vec)
    return w, vec


@kernel
def _sym_eig3(A, a, v, w, vec):
    """sym_eig3 into w (3,) and vec (3, 3); a and v are (3, 3) scratch."""
    for r in range(3):
        for c in range(3):
            a[r, c] = A[r, c]
            v[r, c] = 0.0
        v[r, r] = 1.0
    for sweep in range(50):
        off = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
        scale = a[0, 0] ** 2 + a[1, 1] ** 2 + a[2, 2] ** 2
        if off <= 1e-36 * scale:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if a[p, q] == 0.0:
                continue
            theta = (a[q, q] - a[p, p]) / (2.0 * a[p, q])
            tt = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
            c = 1.0 / np.sqrt(tt * tt + 1.0)
            sn = tt * c
            for k in range(3):
                akp = a[k, p]
                akq = a[k, q]
                a[k, p] = c * akp - sn * akq
                a[k, q] = sn * akp + c * akq
            for k in range(3):
                apk = a[p, k]
                aqk = a[q, k]
                a[p, k] = c * apk - sn * aqk
                a[q, k] = sn * apk + c * aqk
            for k in range(3):
                vkp = v[k, p]
                vkq = v[k, q]
                v[k, p] = c * vkp - sn * vkq
                v[k, q] = sn * vkp + c * vkq
    # ascending order of the diagonal, ties kept in index order (as a stable argsort)
    d0, d1, d2 = a[0, 0], a[1, 1], a[2, 2]
    i0, i1, i2 = 0, 1, 2
    if d1 < d0:
        d0, d1, i0, i1 = d1, d0, i1, i0
    if d2 < d1:
        d1, d2, i1, i2 = d2, d1, i2, i1
        if d1 < d0:
            d0, d1, i0, i1 = d1, d0, i1, i0
    w[0], w[1], w[2] = d0, d1, d2
    for r in range(3):
        vec[r, 0] = v[r, i0]
        vec[r, 1] = v[r, i1]
        vec[r, 2] = v[r, i2]
    det = (vec[0, 0] * (vec[1, 1] * vec[2, 2] - vec[1, 2] * vec[2, 1])
           - vec[0, 1] * (vec[1, 0] * vec[2, 2] - vec[1, 2] * vec[2, 0])
           + vec[0, 2] * (vec[1, 0] * vec[2, 1] - vec[1, 1] * vec[2, 0]))
    if det < 0.0:
        for r in range(3):
            vec[r, 2] = -vec[r, 2]


@inline
def lab_inertia(t, a, I):
    """The inertia tensor of slot a about its centre of mass in the lab frame, kg m^2:
    Q diag(Ib) Q^T (the isotropic 0.4 m a^2 of a free sphere)."""
    if t.size[a] == 1:
        for r in range(3):
            for c in range(3):
                I[r, c] = 0.0
            I[r, r] = t.Ib[a, 0]
        return
    f = t.frame[a]
    for r in range(3):
        for c in range(3):
            I[r, c] = (t.Q[f, r, 0] * t.Ib[a, 0] * t.Q[f, c, 0] + t.Q[f, r, 1] * t.Ib[a, 1]
                       * t.Q[f, c, 1] + t.Q[f, r, 2] * t.Ib[a, 2] * t.Q[f, c, 2])


@inline
def add_parallel_axis(I, M, d, sign):
    """I += sign M (|d|^2 1 - d d^T): the parallel-axis term of mass M (kg) at offset d (m)."""
    d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    for r in range(3):
        I[r, r] += sign * M * d2
        for c in range(3):
            I[r, c] -= sign * M * d[r] * d[c]


@inline
def edge_ratio(t, s, b):
    """min(a_s, a_b)^2 / max(m_s, m_b) of the bond (s, b), m^2/kg: for either sphere x of it,
    no more than (its bonds' area A_x) / (A_f pi m_x), whether A_x sums all the bonds of x
    or takes one (docs/model.md section 10). Tables.bond_ratio bounds its minimum over an
    aggregate from below."""
    amin = min(t.rad[s], t.rad[b])
    return (amin * amin) / max(t.mass[s], t.mass[b])


@inline
def extent_bound(t, a):
    """An upper bound of max |c_s - X| + a_s over the members of slot a, m: every member is
    within |off_s| + a_s <= reach of the reference origin, which is |c| from the centre of
    mass (the frame's rotation is exact up to round-off, which the radius in reach outweighs)."""
    if t.size[a] == 1:
        return t.rad[t.head[a]]
    if t.plain[a]:
        return t.reach[a]  # c = 0
    f = t.frame[a]
    return t.reach[a] + np.sqrt(t.c[f, 0] ** 2 + t.c[f, 1] ** 2 + t.c[f, 2] ** 2)


@inline
def set_free_frame(t, a):
    """The frame of a body built from its members (and of a free sphere): the principal frame
    at the centre of mass, P = 1, c = 0, so G = Q and h = X: Tables.plain, nothing else written
    (flight.update_frame and flight.frame_of fill the rest where it is read). A body (size
    already set) holds a frame pool row, a free sphere none (Tables.frame)."""
    t.plain[a] = True
    if t.size[a] >= 2:
        frame_row(t, a)
    else:
        drop_frame(t, a)


@kernel
def fresh_record(t, a, members, n, Vref, Wref, Xref, wk):
    """The record of slot a from its n spheres members[:n], summed in that order (increasing
    tag order wherever the engine builds one), in a new frame (set_free_frame): Mq and M, the
    centre of mass from the positions t.pos, the inertia about it, the principal axes, the
    offsets, reach and bond_ratio exactly; rigid motion inherited from (Vref, Wref) about Xref:
    V = Vref + Wref x (X - Xref), W = Wref, L = I W. Sets size, agg and the member list in that
    order; positions are not moved. wk: WORK_RECORD doubles of scratch."""
    log_slot(t, a)
    lo = np.uint64(0)
    hi = np.uint64(0)
    for q in range(n):
        klo, khi = sphere_mq(t, members[q])
        lo, hi = mq_add(lo, hi, klo, khi)
    t.Mq[a, 0] = lo
    t.Mq[a, 1] = hi
    M = mq_value(t, lo, hi)
    t.M[a] = M
    t.size[a] = n
    set_free_frame(t, a)  # its frame pool row (a body) before Q is written, or none
    prev = -1
    for q in range(n):
        s = members[q]
        log_sphere(t, s)
        t.agg[s] = a
        t.prv[s] = prev
        if prev >= 0:
            t.nxt[prev] = s
        prev = s
    t.nxt[prev] = -1
    t.head[a] = members[0]
    t.tail[a] = prev
    X = wk[0:3]
    if n == 1:
        s = members[0]
        for r in range(3):
            X[r] = t.pos[s, r]  # a free sphere's centre of mass is its centre, exactly
    else:
        for r in range(3):
            X[r] = 0.0
        for q in range(n):
            s = members[q]
            m = t.mass[s]
            for r in range(3):
                X[r] += m * t.pos[s, r]
        for r in range(3):
            X[r] /= M
    d = wk[3:6]
    for r in range(3):
        d[r] = X[r] - Xref[r]
    t.V[a, 0] = Vref[0] + (Wref[1] * d[2] - Wref[2] * d[1])
    t.V[a, 1] = Vref[1] + (Wref[2] * d[0] - Wref[0] * d[2])
    t.V[a, 2] = Vref[2] + (Wref[0] * d[1] - Wref[1] * d[0])
    for r in range(3):
        t.X[a, r] = X[r]
        t.W[a, r] = Wref[r]
    if n == 1:
        s = members[0]
        iso = 0.4 * t.mass[s] * t.rad[s] ** 2
        for r in range(3):
            t.Ib[a, r] = iso
            t.L[a, r] = iso * Wref[r]
            t.off[s, r] = 0.0
        t.reach[a] = t.rad[s]
        t.bond_ratio[a] = np.inf
        return
    I = wk[6:15].reshape((3, 3))
    for r in range(3):
        for c in range(3):
            I[r, c] = 0.0
    ratio = np.inf
    for q in range(n):
        s = members[q]
        m = t.mass[s]
        iso = 0.4 * m * t.rad[s] ** 2
        for r in range(3):
            d[r] = t.pos[s, r] - X[r]
        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        for r in range(3):
            I[r, r] += iso + m * d2
            for c in range(3):
                I[r, c] -= m * d[r] * d[c]
        for k in range(t.nbond[s]):
            e = edge_ratio(t, s, t.bonds[s, k])
            if e < ratio:
                ratio = e
    t.bond_ratio[a] = ratio
    w = wk[15:18]
    vec = wk[18:27].reshape((3, 3))
    _sym_eig3(I, wk[27:36].reshape((3, 3)), wk[36:45].reshape((3, 3)), w, vec)
    f = t.frame[a]
    for r in range(3):
        for c in range(3):
            t.Q[f, r, c] = vec[r, c]
    for r in range(3):
        t.Ib[a, r] = w[r]
        t.L[a, r] = I[r, 0] * Wref[0] + I[r, 1] * Wref[1] + I[r, 2] * Wref[2]
    reach = 0.0
    for q in range(n):
        s = members[q]
        for r in range(3):
            d[r] = t.pos[s, r] - X[r]
        for k in range(3):
            t.off[s, k] = vec[0, k] * d[0] + vec[1, k] * d[1] + vec[2, k] * d[2]
        e = np.sqrt(t.off[s, 0] ** 2 + t.off[s, 1] ** 2 + t.off[s, 2] ** 2) + t.rad[s]
        if e > reach:
            reach = e
    t.reach[a] = reach


@kernel
def free_records(t):
    """The record of every free sphere (a slot of size 1 holding the sphere of its own tag)
    from its sphere: Mq, M = its mass exactly, reach = its radius, the identity frame."""
    for a in range(t.size.shape[0]):
        if t.size[a] != 1:
            continue
        s = t.head[a]
        lo, hi = sphere_mq(t, s)
        t.Mq[a, 0] = lo
        t.Mq[a, 1] = hi
        t.M[a] = mq_value(t, lo, hi)
        t.reach[a] = t.rad[s]
        set_free_frame(t, a)


@kernel
def member_masses(t):
    """Mq and M of every live slot from its members (restarts: the exact mass is a function of
    the member set, so it is not stored)."""
    for a in range(t.size.shape[0]):
        if t.size[a] == 0:
            continue
        lo = np.uint64(0)
        hi = np.uint64(0)
        s = t.head[a]
        while s >= 0:
            klo, khi = sphere_mq(t, s)
            lo, hi = mq_add(lo, hi, klo, khi)
            s = t.nxt[s]
        t.Mq[a, 0] = lo
        t.Mq[a, 1] = hi
        t.M[a] = mq_value(t, lo, hi)
