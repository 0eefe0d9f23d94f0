"""Merges (paper eq. 9), restructuring (section 5, docs/model.md section 5) and splits, compiled.

Reference: lammps_agglom.aggregates (numpy + scipy.sparse.csgraph). The split here walks the
bond graph of the one aggregate an impact touched, which is what makes it cheap enough to run
after every impact; tests check it against the reference.
"""
import numpy as np

from . import params as P_
from .flight import omega_from_L, place_members
from .jit import inline, kernel
from .tables import BONDS_BROKEN, SPLITS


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


WORK_BODY = 45  # doubles of scratch _set_body needs
WORK_TOPOLOGY = 32 + WORK_BODY  # merge / restructure / split: their own 32, then _set_body's


@kernel
def set_body_from_members(t, a, Vref, Wref, Xref):
    """Mass, centre of mass, principal axes, offsets and extent of slot a from its spheres
    (already listed under t.head[a]); rigid motion inherited from (Vref, Wref) about Xref:
    V = Vref + Wref x (X - Xref), W = Wref, L = I W. Positions t.pos are unchanged."""
    _set_body(t, a, Vref, Wref, Xref, np.empty(WORK_BODY))


@kernel
def _set_body(t, a, Vref, Wref, Xref, wk):
    """set_body_from_members with WORK_BODY doubles of scratch wk."""
    M = 0.0
    X = wk[0:3]
    for r in range(3):
        X[r] = 0.0
    s = t.head[a]
    n = 0
    while s >= 0:
        m = t.mass[s]
        M += m
        for r in range(3):
            X[r] += m * t.pos[s, r]
        n += 1
        s = t.nxt[s]
    for r in range(3):
        X[r] /= M
    t.M[a] = M
    t.size[a] = n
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
        s = t.head[a]
        for r in range(3):
            for c in range(3):
                t.Q[a, r, c] = 0.0
            t.Q[a, r, r] = 1.0
        iso = 0.4 * t.mass[s] * t.rad[s] ** 2
        for r in range(3):
            t.Ib[a, r] = iso
            t.L[a, r] = iso * Wref[r]
            t.off[s, r] = 0.0
            t.pos[s, r] = X[r]  # identical, not just close: free flight places it at X
        t.extent[a] = t.rad[s]
        return
    I = wk[6:15].reshape((3, 3))
    for r in range(3):
        for c in range(3):
            I[r, c] = 0.0
    s = t.head[a]
    while s >= 0:
        m = t.mass[s]
        iso = 0.4 * m * t.rad[s] ** 2
        for r in range(3):
            d[r] = t.pos[s, r] - X[r]
        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        for r in range(3):
            I[r, r] += iso + m * d2
            for c in range(3):
                I[r, c] -= m * d[r] * d[c]
        s = t.nxt[s]
    w = wk[15:18]
    vec = wk[18:27].reshape((3, 3))
    _sym_eig3(I, wk[27:36].reshape((3, 3)), wk[36:45].reshape((3, 3)), w, vec)
    for r in range(3):
        for c in range(3):
            t.Q[a, r, c] = vec[r, c]
    for r in range(3):
        t.Ib[a, r] = w[r]
        t.L[a, r] = I[r, 0] * Wref[0] + I[r, 1] * Wref[1] + I[r, 2] * Wref[2]
    ext = 0.0
    s = t.head[a]
    while s >= 0:
        for r in range(3):
            d[r] = t.pos[s, r] - X[r]
        for k in range(3):
            t.off[s, k] = vec[0, k] * d[0] + vec[1, k] * d[1] + vec[2, k] * d[2]
        e = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) + t.rad[s]
        if e > ext:
            ext = e
        s = t.nxt[s]
    t.extent[a] = ext
    # Positions are re-placed from the new rigid state so that later free flight continues
    # from exactly what place_members computes (the change is round-off).
    place_members(t, a)


@kernel
def merge(t, A, B, i, j, shift, wk):
    """Adhesion of aggregates A and B through spheres i (of A) and j (of B), paper eq. 9.
    B is first moved by the box vector -shift into the image where j touches i. Returns the
    merged slot (the smaller id) or -1 if sphere i or j has no room for another bond.
    wk: WORK_TOPOLOGY doubles of scratch."""
    K = t.bonds.shape[1]
    if t.nbond[i] >= K or t.nbond[j] >= K:
        return -1
    if shift[0] != 0 or shift[1] != 0 or shift[2] != 0:
        sv = wk[0:3]
        for r in range(3):
            sv[r] = shift[r] * t.box[r]
        s = t.head[B]
        while s >= 0:
            for r in range(3):
                t.pos[s, r] -= sv[r]
                t.imgdelta[s, r] -= shift[r]
            t.dirty[s] = True
            s = t.nxt[s]
        MB = t.M[B]
        VB = t.V[B]
        # re-imaging changes sum X x MV by (-sv) x M_B V_B: book it, it is not a physical change
        t.dL_img[0] += -(sv[1] * VB[2] - sv[2] * VB[1]) * MB
        t.dL_img[1] += -(sv[2] * VB[0] - sv[0] * VB[2]) * MB
        t.dL_img[2] += -(sv[0] * VB[1] - sv[1] * VB[0]) * MB
        for r in range(3):
            t.X[B, r] -= sv[r]
    M1 = t.M[A]
    M2 = t.M[B]
    M3 = M1 + M2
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
    keep = min(A, B)
    gone = max(A, B)
    # splice the lists: walk to the tail of `keep`
    s = t.head[keep]
    while t.nxt[s] >= 0:
        s = t.nxt[s]
    t.nxt[s] = t.head[gone]
    s = t.head[gone]
    while s >= 0:
        t.agg[s] = keep
        s = t.nxt[s]
    t.size[gone] = 0
    t.head[gone] = -1
    t.bonds[i, t.nbond[i]] = j
    t.nbond[i] += 1
    t.bonds[j, t.nbond[j]] = i
    t.nbond[j] += 1
    s = t.head[keep]
    while s >= 0:
        t.dirty[s] = True
        s = t.nxt[s]
    zero = wk[18:21]
    for r in range(3):
        zero[r] = 0.0
    _set_body(t, keep, V3, zero, X3, wk[32:32 + WORK_BODY])  # sets M, X (= X3), axes, offsets
    for r in range(3):
        t.L[keep, r] = L3[r]
    omega_from_L(t, keep)
    return keep


@kernel
def _remove_bond(t, s, b):
    n = t.nbond[s]
    for k in range(n):
        if t.bonds[s, k] == b:
            t.bonds[s, k] = t.bonds[s, n - 1]
            t.bonds[s, n - 1] = -1
            t.nbond[s] = n - 1
            return


@kernel
def _is_new(s, b, newb, nnew):
    for q in range(nnew):
        if (newb[q, 0] == s and newb[q, 1] == b) or (newb[q, 0] == b and newb[q, 1] == s):
            return True
    return False


@kernel
def _break_marked(t, marked, nmarked, test_all, new_i, new_j, newb, nnew, broken):
    """Remove every bond of the marked spheres except the untested ones: the bond (new_i,
    new_j) and the newb[:nnew] pairs, unless test_all. Returns the number removed."""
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
            _remove_bond(t, s, b)
            _remove_bond(t, b, s)
            t.dirty[b] = True
            nbroken += 1
        t.dirty[s] = True
    for q in range(nmarked):
        broken[marked[q]] = False
    t.count[BONDS_BROKEN] += nbroken
    return nbroken


@kernel
def restructure(t, slots, nslots, Vb, Wb, Xb, owner, new_i, new_j, duration, p, broken, wk):
    """docs/model.md section 5 after one impact. slots[:nslots]: the aggregate slots that now hold
    the spheres involved; owner[s] in {0, 1} tells which pre-impact body (Vb, Wb, Xb rows)
    sphere s belonged to; (new_i, new_j) is the bond this impact made (-1 if none), not tested
    unless p[BONDS_ALL]. broken: scratch bool (N,); wk: WORK_TOPOLOGY doubles. Returns the number of bonds broken; the
    aggregates that lost bonds are split into their connected components."""
    sigma_u = p[P_.SIGMA_U]
    factor = p[P_.STRESS_FACTOR]
    A_f = p[P_.A_F]
    test_all = p[P_.BONDS_ALL] != 0.0
    one = p[P_.STRESS_AREA] != 0.0  # docs/model.md section 9: stress_area one
    dt = p[P_.SIM_DT] if p[P_.STRESS_DT] != 0.0 else duration  # section 9: stress_dt step
    no_newb = t.bonds[:0]  # no bonds made earlier in the step are exempt here
    nmarked = 0
    count = 0
    for q in range(nslots):
        count += t.size[slots[q]]
    marked = np.empty(count, dtype=np.int64)
    for q in range(nslots):
        a = slots[q]
        s = t.head[a]
        while s >= 0:
            if t.nbond[s] > 0:
                area = tested_area(t, s, A_f, test_all, new_i, new_j, no_newb, 0, one)
                if area > 0.0:
                    o = owner[s]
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
    if nmarked == 0:
        return 0
    nbroken = _break_marked(t, marked, nmarked, test_all, new_i, new_j, no_newb, 0, broken)
    for q in range(nslots):
        split(t, slots[q], wk)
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
        nbroken = _break_marked(t, marked, nmarked, test_all, -1, -1, ws.newb, nnew, broken)
        # split each aggregate that holds a touched sphere, once
        for q in range(nt):
            a = t.agg[ws.tlist[q]]
            if ws.slot_mark[a] < 0:
                ws.slot_mark[a] = 1
        for q in range(nt):
            a = t.agg[ws.tlist[q]]
            if ws.slot_mark[a] > 0:
                ws.slot_mark[a] = -1
                split(t, a, wk)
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


@kernel
def split(t, a, wk):
    """Split slot a into the connected components of its bond graph; each keeps the rigid
    motion of a (V + W x (X_new - X), W). Component ids are their smallest tags.
    wk: WORK_TOPOLOGY doubles of scratch."""
    label = t.scratch  # -1 everywhere on entry and on exit
    members = np.empty(t.size[a], dtype=np.int64)
    n = 0
    s = t.head[a]
    while s >= 0:
        members[n] = s
        n += 1
        s = t.nxt[s]
    stack = np.empty(n, dtype=np.int64)
    ncomp = 0
    for q in range(n):
        s0 = members[q]
        if label[s0] >= 0:
            continue
        label[s0] = ncomp
        top = 0
        stack[top] = s0
        top += 1
        while top > 0:
            top -= 1
            s = stack[top]
            for k in range(t.nbond[s]):
                b = t.bonds[s, k]
                if label[b] < 0:
                    label[b] = ncomp
                    stack[top] = b
                    top += 1
        ncomp += 1
    if ncomp == 1:
        for q in range(n):
            label[members[q]] = -1
        return 1
    Vref = wk[21:24]
    Wref = wk[24:27]
    Xref = wk[27:30]
    for r in range(3):
        Vref[r] = t.V[a, r]
        Wref[r] = t.W[a, r]
        Xref[r] = t.X[a, r]
    # members are in increasing tag order within each component list built below, so the
    # first member met of each component is its smallest tag (members is a sorted list? no:
    # take the minimum explicitly).
    root = np.full(ncomp, t.size.shape[0], dtype=np.int64)
    for q in range(n):
        c = label[members[q]]
        if members[q] < root[c]:
            root[c] = members[q]
    for c in range(ncomp):
        t.head[root[c]] = -1
    # rebuild lists in decreasing tag order so that each list ends up increasing
    order = np.sort(members)[::-1]
    for q in range(n):
        s = order[q]
        c = label[s]
        r = root[c]
        t.nxt[s] = t.head[r]
        t.head[r] = s
        t.agg[s] = r
        t.dirty[s] = True
    for c in range(ncomp):
        _set_body(t, root[c], Vref, Wref, Xref, wk[32:32 + WORK_BODY])
    for q in range(n):
        label[members[q]] = -1
    t.count[SPLITS] += ncomp - 1
    return ncomp
