"""docs/model.md section 9's alternative readings of the rules, compiled; off the default path.

The default (docs/model.md sections 5-6 as written) is step.resolve_contacts, which the glue
calls unless a -var below asks for another reading. resolve_contacts_readings reproduces it
exactly when every option has its literal value (tests/engine/test_readings.py checks that, bit
for bit), and otherwise changes only what its option says:

  p[RESTRUCTURE_WHEN]  0 per impact (section 5)   1 once per step: each sphere's velocity
                       change over the whole step's contacts, bonds made during the step not
                       tested (unless bonds_tested=all), delta t = the shortest impact its
                       aggregate took part in during the step
  p[STRESS_DT]         0 the impact duration, eq. 8   1 the time step Delta t
  p[STRESS_AREA]       0 sum over the tested bonds of A_f pi min(a_s, a_b)^2
                       1 one bond's area, A_f pi min(a_s, a_b)^2 (largest), whatever the number of bonds
  p[CONTACTS]          0 sequential, each contact from the current states (section 6)
                       1 every contact from the pre-step states: rebound impulses are all
                       computed from the states at the start of the step and applied
                       together, adhesions (decided from the pre-step states) are merged in
                       contact order afterwards, and restructuring runs once per step as
                       above. Where the summed impulses of one cluster of touching bodies
                       would raise its kinetic energy (simultaneous impulses can), that
                       cluster is reset and its contacts resolved sequentially instead; the
                       count of such fallbacks is returned.

Momentum and angular momentum are conserved by every path (impulses are applied in equal
and opposite pairs at the contact point; merges and splits conserve both).
"""
import numpy as np
from numba import njit

from . import params as P_
from .contacts import minimum_image
from .impacts import NOT_APPROACHING, REBOUND, WORK_IMPACT, solve_impact
from .state import ADHESIONS, IMPACTS, REBOUNDS
from .step import ERR_BONDS_FULL, OK, _mark_owner, apply_rebound, inverse_inertia
from .topology import WORK_TOPOLOGY, _break_marked, _is_new, merge, split


class Workspace:
    """Scratch arrays for resolve_contacts_readings (allocated once per run, N spheres)."""

    def __init__(self, n):
        self.owner = np.zeros(n, dtype=np.int64)
        self.broken = np.zeros(n, dtype=np.bool_)
        self.v0 = np.zeros((n, 3))         # pre-step sphere velocity (per-step restructuring)
        self.dur = np.full(n, np.inf)      # shortest impact duration touching the sphere
        self.touched = np.zeros(n, dtype=np.bool_)
        self.tlist = np.zeros(n, dtype=np.int64)
        self.slot_mark = np.full(n, -1, dtype=np.int64)  # union-find / slot flags, -1 idle
        self.body0 = np.zeros((n, 9))      # V, W, L of a body at the start of the step


@njit(cache=True)
def _sphere_velocity(t, s, out):
    a = t.agg[s]
    dx = t.pos[s, 0] - t.X[a, 0]
    dy = t.pos[s, 1] - t.X[a, 1]
    dz = t.pos[s, 2] - t.X[a, 2]
    out[0] = t.V[a, 0] + t.W[a, 1] * dz - t.W[a, 2] * dy
    out[1] = t.V[a, 1] + t.W[a, 2] * dx - t.W[a, 0] * dz
    out[2] = t.V[a, 2] + t.W[a, 0] * dy - t.W[a, 1] * dx


@njit(cache=True)
def _touch(t, a, duration, v0, dur, touched, tlist, nt):
    """Record the members of slot a for per-step restructuring: the velocity of each sphere
    first met (from the current, pre-impact state) and the shortest impact duration.
    Returns the new length of tlist."""
    v = np.empty(3)
    s = t.head[a]
    while s >= 0:
        if not touched[s]:
            touched[s] = True
            _sphere_velocity(t, s, v)
            for r in range(3):
                v0[s, r] = v[r]
            tlist[nt] = s
            nt += 1
        if duration < dur[s]:
            dur[s] = duration
        s = t.nxt[s]
    return nt


@njit(cache=True)
def _bond_area(t, s, A_f, test_all, new_i, new_j, newb, nnew, one):
    """Area A_s of the tested bonds of sphere s (0 when none is tested), summed in the
    same order and form as topology.restructure so that the literal path is bit-identical."""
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


@njit(cache=True)
def restructure_impact(t, slots, nslots, Vb, Wb, Xb, owner, new_i, new_j, duration, p, broken):
    """topology.restructure with the STRESS_DT and STRESS_AREA options (identical to it for
    their literal values): docs/model.md section 5 after one impact."""
    sigma_u = p[P_.SIGMA_U]
    factor = p[P_.STRESS_FACTOR]
    A_f = p[P_.A_F]
    test_all = p[P_.BONDS_ALL] != 0.0
    one = p[P_.STRESS_AREA] != 0.0
    dt = p[P_.SIM_DT] if p[P_.STRESS_DT] != 0.0 else duration
    newb = np.empty((0, 2), dtype=np.int64)
    count = 0
    for q in range(nslots):
        count += t.size[slots[q]]
    marked = np.empty(count, dtype=np.int64)
    nmarked = 0
    dv = np.empty(3)
    for q in range(nslots):
        a = slots[q]
        s = t.head[a]
        while s >= 0:
            if t.nbond[s] > 0:
                area = _bond_area(t, s, A_f, test_all, new_i, new_j, newb, 0, one)
                if area > 0.0:
                    o = owner[s]
                    for r in range(3):
                        p1 = (r + 1) % 3
                        p2 = (r + 2) % 3
                        dpa1 = t.pos[s, p1] - t.X[a, p1]
                        dpa2 = t.pos[s, p2] - t.X[a, p2]
                        dpb1 = t.pos[s, p1] - Xb[o, p1]
                        dpb2 = t.pos[s, p2] - Xb[o, p2]
                        va = t.V[a, r] + t.W[a, p1] * dpa2 - t.W[a, p2] * dpa1
                        vb = Vb[o, r] + Wb[o, p1] * dpb2 - Wb[o, p2] * dpb1
                        dv[r] = va - vb
                    F = factor * t.mass[s] * np.sqrt(dv[0] ** 2 + dv[1] ** 2 + dv[2] ** 2) / dt
                    if F / area > sigma_u:
                        broken[s] = True
                        marked[nmarked] = s
                        nmarked += 1
            s = t.nxt[s]
    if nmarked == 0:
        return 0
    nbroken = _break_marked(t, marked, nmarked, test_all, new_i, new_j, newb, 0, broken)
    for q in range(nslots):
        split(t, slots[q], np.empty(WORK_TOPOLOGY))
    return nbroken


@njit(cache=True)
def restructure_step(t, ws_v0, ws_dur, ws_touched, tlist, nt, newb, nnew, p, broken,
                     slot_mark):
    """Per-step restructuring: every sphere touched by this step's impacts is tested once,
    with its velocity change over the step. Returns the number of bonds broken."""
    sigma_u = p[P_.SIGMA_U]
    factor = p[P_.STRESS_FACTOR]
    A_f = p[P_.A_F]
    test_all = p[P_.BONDS_ALL] != 0.0
    one = p[P_.STRESS_AREA] != 0.0
    step_dt = p[P_.STRESS_DT] != 0.0
    marked = np.empty(nt, dtype=np.int64)
    nmarked = 0
    v = np.empty(3)
    for q in range(nt):
        s = tlist[q]
        if t.nbond[s] == 0:
            continue
        area = _bond_area(t, s, A_f, test_all, -1, -1, newb, nnew, one)
        if area <= 0.0:
            continue
        _sphere_velocity(t, s, v)
        dv2 = 0.0
        for r in range(3):
            dv2 += (v[r] - ws_v0[s, r]) ** 2
        dt = p[P_.SIM_DT] if step_dt else ws_dur[s]
        F = factor * t.mass[s] * np.sqrt(dv2) / dt
        if F / area > sigma_u:
            broken[s] = True
            marked[nmarked] = s
            nmarked += 1
    nbroken = 0
    if nmarked > 0:
        nbroken = _break_marked(t, marked, nmarked, test_all, -1, -1, newb, nnew, broken)
        # split each aggregate that holds a touched sphere, once
        for q in range(nt):
            a = t.agg[tlist[q]]
            if slot_mark[a] < 0:
                slot_mark[a] = 1
        for q in range(nt):
            a = t.agg[tlist[q]]
            if slot_mark[a] > 0:
                slot_mark[a] = -1
                split(t, a, np.empty(WORK_TOPOLOGY))
    for q in range(nt):
        s = tlist[q]
        ws_touched[s] = False
        ws_dur[s] = np.inf
    return nbroken


@njit(cache=True)
def _geometry(t, i, j, d, sh, n, C, X2):
    """Contact geometry of spheres i, j: returns False when they do not overlap."""
    B = t.agg[j]
    for r in range(3):
        d[r] = t.pos[j, r] - t.pos[i, r]
    minimum_image(d, t.box, sh)
    dist = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    ai = t.rad[i]
    aj = t.rad[j]
    if dist >= ai + aj:
        return False
    f = ai / (ai + aj)
    for r in range(3):
        n[r] = d[r] / dist
        C[r] = t.pos[i, r] + f * d[r]
        X2[r] = t.X[B, r] - sh[r] * t.box[r]
    return True


@njit(cache=True)
def _apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2):
    """step.apply_rebound with its own scratch."""
    apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2, np.empty(3), np.empty(3))


@njit(cache=True)
def _sequential(t, contacts, qlist, nq, p, ws_owner, ws_broken, per_step, v0, dur, touched,
                tlist, nt, newb, nnew):
    """The sequential loop (docs/model.md section 6) over contacts[qlist[:nq]]. With per_step the
    per-impact restructuring is replaced by recording for restructure_step. Returns
    (error code, impacts, nt, nnew)."""
    Iinv1 = np.empty((3, 3))
    Iinv2 = np.empty((3, 3))
    d = np.empty(3)
    sh = np.empty(3, dtype=np.int64)
    C = np.empty(3)
    n = np.empty(3)
    X2 = np.empty(3)
    P = np.empty(3)
    Vb = np.empty((2, 3))
    Wb = np.empty((2, 3))
    Xb = np.empty((2, 3))
    slots = np.empty(2, dtype=np.int64)
    restructuring = p[P_.RESTRUCTURE] != 0.0
    nimp = 0
    for qq in range(nq):
        q = qlist[qq]
        i = contacts[q, 0]
        j = contacts[q, 1]
        A = t.agg[i]
        B = t.agg[j]
        if A == B:
            continue
        if not _geometry(t, i, j, d, sh, n, C, X2):
            continue
        inverse_inertia(t, A, Iinv1)
        inverse_inertia(t, B, Iinv2)
        free_pair = t.size[A] == 1 and t.size[B] == 1
        status, e, duration, mu_used, k = solve_impact(
            t.M[A], Iinv1, t.X[A], t.V[A], t.W[A], t.M[B], Iinv2, X2, t.V[B], t.W[B],
            C, n, min(t.rad[i], t.rad[j]), free_pair, p, P, np.empty(WORK_IMPACT))
        if status == NOT_APPROACHING:
            continue
        nimp += 1
        t.count[IMPACTS] += 1
        if per_step:
            if restructuring:
                nt = _touch(t, A, duration, v0, dur, touched, tlist, nt)
                nt = _touch(t, B, duration, v0, dur, touched, tlist, nt)
            if status == REBOUND:
                t.count[REBOUNDS] += 1
                _apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2)
            else:
                t.count[ADHESIONS] += 1
                if merge(t, A, B, i, j, sh, np.empty(WORK_TOPOLOGY)) < 0:
                    return ERR_BONDS_FULL, nimp, nt, nnew
                newb[nnew, 0] = i
                newb[nnew, 1] = j
                nnew += 1
            continue
        bonded = t.nbond[i] > 0 or t.nbond[j] > 0 or t.size[A] > 1 or t.size[B] > 1
        check = restructuring and (bonded or p[P_.BONDS_ALL] != 0.0)
        if check:
            for r in range(3):
                Vb[0, r] = t.V[A, r]
                Wb[0, r] = t.W[A, r]
                Xb[0, r] = t.X[A, r]
                Vb[1, r] = t.V[B, r]
                Wb[1, r] = t.W[B, r]
                Xb[1, r] = X2[r]
            _mark_owner(t, A, ws_owner, 0)
            _mark_owner(t, B, ws_owner, 1)
        if status == REBOUND:
            t.count[REBOUNDS] += 1
            _apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2)
            if check:
                for r in range(3):
                    Xb[1, r] = t.X[B, r]
                slots[0] = A
                slots[1] = B
                restructure_impact(t, slots, 2, Vb, Wb, Xb, ws_owner, -1, -1, duration, p,
                                   ws_broken)
        else:
            t.count[ADHESIONS] += 1
            keep = merge(t, A, B, i, j, sh, np.empty(WORK_TOPOLOGY))
            if keep < 0:
                return ERR_BONDS_FULL, nimp, nt, nnew
            if check:
                slots[0] = keep
                restructure_impact(t, slots, 1, Vb, Wb, Xb, ws_owner, i, j, duration, p,
                                   ws_broken)
    return OK, nimp, nt, nnew


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _body_ke(t, a):
    ke = 0.5 * t.M[a] * (t.V[a, 0] ** 2 + t.V[a, 1] ** 2 + t.V[a, 2] ** 2)
    return ke + 0.5 * (t.L[a, 0] * t.W[a, 0] + t.L[a, 1] * t.W[a, 1] + t.L[a, 2] * t.W[a, 2])


@njit(cache=True)
def _prestep(t, contacts, ncontacts, p, ws_owner, ws_broken, v0, dur, touched, tlist,
             newb, parent, body0):
    """contacts=prestep: see the module docstring. Returns (code, impacts, nt, nnew,
    fallbacks)."""
    m = ncontacts
    status = np.zeros(m, dtype=np.int64)
    Pq = np.zeros((m, 3))
    Cq = np.zeros((m, 3))
    X2q = np.zeros((m, 3))
    shq = np.zeros((m, 3), dtype=np.int64)
    durq = np.zeros(m)
    Iinv1 = np.empty((3, 3))
    Iinv2 = np.empty((3, 3))
    d = np.empty(3)
    sh = np.empty(3, dtype=np.int64)
    C = np.empty(3)
    n = np.empty(3)
    X2 = np.empty(3)
    P = np.empty(3)
    restructuring = p[P_.RESTRUCTURE] != 0.0
    # phase 1: every impact from the pre-step states (nothing is applied yet)
    nimp = 0
    slots_used = np.empty(2 * m, dtype=np.int64)
    nslots = 0
    for q in range(m):
        i = contacts[q, 0]
        j = contacts[q, 1]
        A = t.agg[i]
        B = t.agg[j]
        if A == B or not _geometry(t, i, j, d, sh, n, C, X2):
            continue
        inverse_inertia(t, A, Iinv1)
        inverse_inertia(t, B, Iinv2)
        free_pair = t.size[A] == 1 and t.size[B] == 1
        st, e, duration, mu_used, k = solve_impact(
            t.M[A], Iinv1, t.X[A], t.V[A], t.W[A], t.M[B], Iinv2, X2, t.V[B], t.W[B],
            C, n, min(t.rad[i], t.rad[j]), free_pair, p, P, np.empty(WORK_IMPACT))
        if st == NOT_APPROACHING:
            continue
        status[q] = st
        durq[q] = duration
        for r in range(3):
            Pq[q, r] = P[r]
            Cq[q, r] = C[r]
            X2q[q, r] = X2[r]
            shq[q, r] = sh[r]
        for a in (A, B):
            if parent[a] < 0:
                parent[a] = a
                slots_used[nslots] = a
                nslots += 1
                for r in range(3):
                    body0[a, r] = t.V[a, r]
                    body0[a, 3 + r] = t.W[a, r]
                    body0[a, 6 + r] = t.L[a, r]
        if st == REBOUND:
            ra = _find(parent, A)
            rb = _find(parent, B)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    nt = 0
    if restructuring:
        for q in range(m):
            if status[q] != 0:
                nt = _touch(t, t.agg[contacts[q, 0]], durq[q], v0, dur, touched, tlist, nt)
                nt = _touch(t, t.agg[contacts[q, 1]], durq[q], v0, dur, touched, tlist, nt)
    # phase 2: all rebound impulses together
    ke_before = np.zeros(nslots)
    root_of = np.empty(nslots, dtype=np.int64)
    for u in range(nslots):
        a = slots_used[u]
        root_of[u] = _find(parent, a)
        ke_before[u] = _body_ke(t, a)
    for q in range(m):
        if status[q] == REBOUND:
            A = t.agg[contacts[q, 0]]
            B = t.agg[contacts[q, 1]]
            inverse_inertia(t, A, Iinv1)
            inverse_inertia(t, B, Iinv2)
            t.count[IMPACTS] += 1
            t.count[REBOUNDS] += 1
            nimp += 1
            _apply_rebound(t, A, B, X2q[q], Cq[q], Pq[q], shq[q], Iinv1, Iinv2)
    # energy guard per cluster of bodies joined by rebounds
    fallback = np.zeros(m, dtype=np.bool_)
    nfall = 0
    for u in range(nslots):
        ru = root_of[u]
        before = 0.0
        after = 0.0
        for w in range(nslots):
            if root_of[w] == ru:
                before += ke_before[w]
                after += _body_ke(t, slots_used[w])
        if after > before:
            # undo this cluster (its rebounds) and resolve its contacts sequentially
            for w in range(nslots):
                if root_of[w] == ru:
                    a = slots_used[w]
                    for r in range(3):
                        t.V[a, r] = body0[a, r]
                        t.W[a, r] = body0[a, 3 + r]
                        t.L[a, r] = body0[a, 6 + r]
                    root_of[w] = -1 - ru  # done with this cluster
            nfall += 1
            for q in range(m):
                if status[q] == REBOUND and _find(parent, t.agg[contacts[q, 0]]) == ru:
                    fallback[q] = True
                    # undo the image bookkeeping of the reverted impulse
                    shv = shq[q]
                    if shv[0] != 0 or shv[1] != 0 or shv[2] != 0:
                        R = np.empty(3)
                        for r in range(3):
                            R[r] = shv[r] * t.box[r]
                        Pv = Pq[q]
                        t.dL_img[0] += R[1] * Pv[2] - R[2] * Pv[1]
                        t.dL_img[1] += R[2] * Pv[0] - R[0] * Pv[2]
                        t.dL_img[2] += R[0] * Pv[1] - R[1] * Pv[0]
                    t.count[IMPACTS] -= 1
                    t.count[REBOUNDS] -= 1
                    nimp -= 1
    for u in range(nslots):
        parent[slots_used[u]] = -1
    # phase 3: fallback contacts sequentially, then adhesions in contact order
    qlist = np.empty(m, dtype=np.int64)
    nq = 0
    for q in range(m):
        if fallback[q]:
            qlist[nq] = q
            nq += 1
    nnew = 0
    code, k2, nt, nnew = _sequential(t, contacts, qlist, nq, p, ws_owner, ws_broken, True,
                                     v0, dur, touched, tlist, nt, newb, nnew)
    nimp += k2
    if code != OK:
        return code, nimp, nt, nnew, nfall
    for q in range(m):
        if status[q] != 0 and status[q] != REBOUND:
            i = contacts[q, 0]
            j = contacts[q, 1]
            A = t.agg[i]
            B = t.agg[j]
            nimp += 1
            t.count[IMPACTS] += 1
            t.count[ADHESIONS] += 1
            if A == B:
                continue  # already joined through an earlier merge this step
            for r in range(3):
                d[r] = t.pos[j, r] - t.pos[i, r]
            minimum_image(d, t.box, sh)
            if merge(t, A, B, i, j, sh, np.empty(WORK_TOPOLOGY)) < 0:
                return ERR_BONDS_FULL, nimp, nt, nnew, nfall
            newb[nnew, 0] = i
            newb[nnew, 1] = j
            nnew += 1
            if restructuring:
                nt = _touch(t, t.agg[i], durq[q], v0, dur, touched, tlist, nt)
    return OK, nimp, nt, nnew, nfall


@njit(cache=True)
def resolve_contacts_readings(t, contacts, ncontacts, p, owner, broken, v0, dur, touched,
                              tlist, slot_mark, body0):
    """step.resolve_contacts under the reading options of p (module docstring). The scratch
    arrays come from a Workspace. Returns (error code, impacts, fallbacks)."""
    restructuring = p[P_.RESTRUCTURE] != 0.0
    per_step = p[P_.RESTRUCTURE_WHEN] != 0.0
    newb = np.empty((ncontacts, 2), dtype=np.int64)
    nfall = 0
    if p[P_.CONTACTS] != 0.0:
        code, nimp, nt, nnew, nfall = _prestep(t, contacts, ncontacts, p, owner, broken, v0,
                                               dur, touched, tlist, newb, slot_mark, body0)
        per_step = True
    else:
        qlist = np.arange(ncontacts)
        code, nimp, nt, nnew = _sequential(t, contacts, qlist, ncontacts, p, owner, broken,
                                           per_step, v0, dur, touched, tlist, 0, newb, 0)
    if per_step and restructuring and code == OK:
        restructure_step(t, v0, dur, touched, tlist, nt, newb, nnew, p, broken, slot_mark)
    elif per_step:
        for q in range(nt):
            touched[tlist[q]] = False
            dur[tlist[q]] = np.inf
    return code, nimp, nfall
