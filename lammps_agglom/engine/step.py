"""Sequential resolution of one step's contacts (docs/model.md section 6), compiled.

The one resolver: the literal rules, and the readings of docs/model.md section 9 as options
read from the parameter vector p (params.py):

  p[STRESS_DT]         0 the impact duration, eq. 8   1 the time step Delta t (p[SIM_DT])
  p[STRESS_AREA]       0 sum over the tested bonds of A_f pi min(a_s, a_b)^2
                       1 one bond's area (the largest), whatever the number of bonds
  p[RESTRUCTURE_WHEN]  0 per impact (section 5)   1 once per step: each sphere touched by the
                       step's impacts is tested with its velocity change over the whole step,
                       bonds made during the step not tested (unless bonds_tested all), over
                       the shortest impact its aggregate took part in during the step

The first two are read by topology.restructure. Per-step restructuring needs the scratch of a
tables.Workspace: the kernels take it as their last argument, ws, None on the literal path.
numba compiles a separate variant for ws None, with the workspace code pruned at compile
time, so the literal path does exactly the arithmetic it did before the options existed.
contacts prestep, a different algorithm, is prestep.py; it reuses this loop.
"""
import numpy as np

from . import params as P_
from .contacts import minimum_image, touching
from .flight import kinetic_totals
from .impacts import WORK_IMPACT, contact_velocity, solve_impact
from .jit import NONE, inline, kernel
from .audit import audit_slot
from .records import extent_bound
from .tables import (ADHESIONS, AUDIT_ON, ERR_BONDS_FULL, ERR_NEED_BODY, FRICTION_SKIPPED,
                     IMPACTS, NEED, NOT_APPROACHING, OK, REBOUND, REBOUNDS, as_ref, log_slot)
from .topology import (WORK_TOPOLOGY, clear_touched, merge, record_touch, restructure,
                       restructure_step)


@inline
def inverse_inertia(t, a, out):
    """Lab-frame I^-1 of slot a: Q diag(1/Ib) Q^T (isotropic for a free sphere)."""
    if t.size[a] == 1:
        for r in range(3):
            for c in range(3):
                out[r, c] = 0.0
            out[r, r] = 1.0 / t.Ib[a, 0]
        return
    f = t.frame[a]
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for k in range(3):
                acc += t.Q[f, r, k] * t.Q[f, c, k] / t.Ib[a, k]
            out[r, c] = acc


@inline
def apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2, R, tq):
    """Impulse P (N s) on body A at the contact point C, -P on body B seen at X2 (its image
    touching A); V, L and W updated (W = I^-1 L change, lab frame). R, tq: (3,) scratch."""
    log_slot(t, A)
    log_slot(t, B)
    for body in range(2):
        a = A if body == 0 else B
        sign = 1.0 if body == 0 else -1.0
        Xa = t.X[A] if body == 0 else X2
        Iinv = Iinv1 if body == 0 else Iinv2
        for r in range(3):
            R[r] = C[r] - Xa[r]
        tq[0] = R[1] * P[2] - R[2] * P[1]
        tq[1] = R[2] * P[0] - R[0] * P[2]
        tq[2] = R[0] * P[1] - R[1] * P[0]
        for r in range(3):
            t.V[a, r] += sign * P[r] / t.M[a]
            t.L[a, r] += sign * tq[r]
        for r in range(3):
            t.W[a, r] += sign * (Iinv[r, 0] * tq[0] + Iinv[r, 1] * tq[1] + Iinv[r, 2] * tq[2])
    if sh[0] != 0 or sh[1] != 0 or sh[2] != 0:
        # B was pushed in the image touching A: sum X x MV books (sh box) x (-P) that the
        # periodic images, not the impact, account for (docs/engine.md: conservation)
        for r in range(3):
            R[r] = sh[r] * t.box[r]
        t.dL_img[0] -= R[1] * P[2] - R[2] * P[1]
        t.dL_img[1] -= R[2] * P[0] - R[0] * P[2]
        t.dL_img[2] -= R[0] * P[1] - R[1] * P[0]


@inline
def contact_geometry(t, i, j, d, sh, n, C, X2):
    """Contact of spheres i and j (minimum image): False when they do not overlap; else the
    separation d (m), the box vectors sh removed from it, the unit normal n (i to j), the
    contact point C (m) and X2, the centre of j's body in the image where j touches i."""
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
        # body B seen in the image where sphere j touches sphere i
        X2[r] = t.X[B, r] - sh[r] * t.box[r]
    return True


@inline
def contact_scratch():
    """The scratch arrays of one contact's work, allocated once per loop over contacts:
    (Iinv1, Iinv2, d, sh, C, n, X2, P, R1, R2, u, R, tq, wk_impact, wk_topology, fs)."""
    return (np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3, dtype=np.int64),
            np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3),
            np.empty(3), np.empty(3), np.empty(3), np.empty(WORK_IMPACT),
            np.empty(WORK_TOPOLOGY), np.empty(3))


@inline
def approaches(t, A, B, C, n, X2, R1, R2, u):
    """Does the contact at C (normal n, body B seen at X2) still approach (u_n > 0, docs/model.md
    section 3)? Most touching pairs are separating after an earlier impact, so this is tested
    first, before the inertia work of impact_of."""
    return contact_velocity(t.X[A], t.V[A], t.W[A], X2, t.V[B], t.W[B], C, n, R1, R2, u) > 0.0


@inline
def impact_of(t, i, j, A, B, C, n, X2, p, P, Iinv1, Iinv2, wk_impact):
    """The impact of the touching, approaching spheres i (of slot A) and j (of B), from the
    current states and contact_geometry's C, n, X2: impacts.solve_impact, with the inverse
    inertias into Iinv1, Iinv2 and the impulse on A into P. Returns (status, e, duration,
    mu_used, no_friction: the friction solve skipped, tables.SKIPS). Two helpers rather than
    one with an early return: the loop's `continue` on a separating pair is then a plain
    branch (the combined helper measured 12 % slower on the sphere-sphere hot path)."""
    inverse_inertia(t, A, Iinv1)
    inverse_inertia(t, B, Iinv2)
    free_pair = t.size[A] == 1 and t.size[B] == 1
    status, e, duration, mu_used, k, no_friction = solve_impact(
        t.M[A], Iinv1, t.X[A], t.V[A], t.W[A], t.M[B], Iinv2, X2, t.V[B], t.W[B],
        C, n, min(t.rad[i], t.rad[j]), free_pair, p, P, wk_impact)
    return status, e, duration, mu_used, no_friction


@kernel
def resolve_contacts(t, contacts, ncontacts, p, broken, log, nlog_max, ws=None, dlog=None):
    """Resolve contacts[:ncontacts] of the tables t in order: see _resolve_contacts. With
    p[RESTRUCTURE_WHEN] (and a Workspace ws) the step's restructuring follows the loop."""
    tr = as_ref(t)
    if ws is None:
        return _resolve_contacts(tr, contacts, ncontacts, p, broken, log, nlog_max, ws, dlog)
    else:
        ws.n[0] = 0
        ws.n[1] = 0
        code, nimp, nlog = _resolve_contacts(tr, contacts, ncontacts, p, broken, log, nlog_max,
                                             ws, dlog)
        end_step(tr, ws, p, broken, code)
        return code, nimp, nlog


@kernel
def end_step(t, ws, p, broken, code):
    """After a step's impacts under per-step restructuring: restructure (unless the step
    failed or nothing can break), then clear the workspace's records."""
    if p[P_.RESTRUCTURE_WHEN] != 0.0 and p[P_.RESTRUCTURE] != 0.0 and code == OK:
        restructure_step(t, ws, p, broken, np.empty(WORK_TOPOLOGY))
    else:
        clear_touched(ws)


@inline
def _book_image_momentum(t, dlog, q):
    """A divided resolution (dlog given): what contact q added to Tables.dL_img, into dlog[q],
    and dL_img zeroed for the next. Each contact adds one term at most (a rebound across an
    image or a merge's re-imaging), so starting it from zero gives the term itself, bit for
    bit, and the ranks add the terms of all contacts in their order (islands.apply_shares):
    the sum the one sequence makes."""
    for r in range(3):
        dlog[q, r] = t.dL_img[r]
        t.dL_img[r] = 0.0


@kernel
def _resolve_contacts(t, contacts, ncontacts, p, broken, log, nlog_max, ws, dlog):
    """Resolve contacts[:ncontacts] one after another, each from the current states (a
    contact that no longer approaches, or whose spheres now share an aggregate, is skipped).
    broken (bool, N) is restructuring's scratch: the spheres found over strength, False on
    entry and on exit. log receives one row per impact (i, j, status, e, duration, mu_used)
    while fewer than nlog_max rows; returns (error code, number of impacts, number of rows
    logged). With a Workspace ws and p[RESTRUCTURE_WHEN] the impacts are not followed by
    restructuring: the spheres they touch and the bonds they make are recorded in ws for
    topology.restructure_step. dlog: None, or (ncontacts, 3) for a divided resolution, which
    receives each contact's term of Tables.dL_img (_book_image_momentum) instead of their sum;
    None compiles the loop without it."""
    Iinv1, Iinv2, d, sh, C, n, X2, P, R1, R2, u, R, tq, wk_impact, wk_topology, fs = \
        contact_scratch()
    Vb = np.empty((2, 3))
    Wb = np.empty((2, 3))
    Xb = np.empty((2, 3))
    Rb = np.empty(2)
    ratio_b = np.empty(2)
    head_b = np.empty(2, dtype=np.int64)
    size_b = np.empty(2, dtype=np.int64)
    restructuring = p[P_.RESTRUCTURE] != 0.0
    per_step = False
    if ws is not None:
        per_step = p[P_.RESTRUCTURE_WHEN] != 0.0
    nimp = 0
    nlog = 0
    for q in range(ncontacts):
        if t.changes[NEED] != 0:  # the contact before needed a body held in part
            return ERR_NEED_BODY, nimp, nlog
        if dlog is not None and q > 0:
            _book_image_momentum(t, dlog, q - 1)
        i = contacts[q, 0]
        j = contacts[q, 1]
        A = t.agg[i]
        B = t.agg[j]
        if A == B:
            continue
        if not contact_geometry(t, i, j, d, sh, n, C, X2):
            continue
        if not approaches(t, A, B, C, n, X2, R1, R2, u):
            continue
        status, e, duration, mu_used, no_friction = impact_of(t, i, j, A, B, C, n, X2, p, P,
                                                              Iinv1, Iinv2, wk_impact)
        if status == NOT_APPROACHING:
            continue
        nimp += 1
        t.count[IMPACTS] += 1
        if no_friction:
            t.count[FRICTION_SKIPPED] += 1
        if nlog < nlog_max:
            log[nlog, 0] = i
            log[nlog, 1] = j
            log[nlog, 2] = status
            log[nlog, 3] = e
            log[nlog, 4] = duration
            log[nlog, 5] = mu_used
            nlog += 1
        if ws is not None:
            if per_step:
                if restructuring:
                    record_touch(t, A, duration, ws, R)
                    record_touch(t, B, duration, ws, R)
                if status == REBOUND:
                    t.count[REBOUNDS] += 1
                    apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2, R, tq)
                    if t.audit[AUDIT_ON] != 0.0:
                        audit_slot(t, A)
                        audit_slot(t, B)
                else:
                    t.count[ADHESIONS] += 1
                    if merge(t, A, B, i, j, sh, fs, wk_topology) < 0:
                        return _merge_failed(t), nimp, nlog
                    record_bond(ws, i, j)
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
            # what restructure's bound and its walk of each body need from before the impact
            for o in range(2):
                a = A if o == 0 else B
                Rb[o] = extent_bound(t, a)
                ratio_b[o] = t.bond_ratio[a]
                head_b[o] = t.head[a]
                size_b[o] = t.size[a]
        if status == REBOUND:
            t.count[REBOUNDS] += 1
            apply_rebound(t, A, B, X2, C, P, sh, Iinv1, Iinv2, R, tq)
            if t.audit[AUDIT_ON] != 0.0:
                audit_slot(t, A)
                audit_slot(t, B)
            if check:
                # positions of B's spheres are in B's own image: use B's unshifted centre
                for r in range(3):
                    Xb[1, r] = t.X[B, r]
                restructure(t, A, B, Vb, Wb, Xb, Rb, ratio_b, head_b, size_b, NONE, NONE,
                            duration, p, broken, wk_topology)
        else:
            t.count[ADHESIONS] += 1
            keep = merge(t, A, B, i, j, sh, fs, wk_topology)
            if keep < 0:
                return _merge_failed(t), nimp, nlog
            if check:
                # the merge moved the smaller body into the larger one's image: the pre-impact
                # centres follow the positions (fs is nonzero only when A was the one moved)
                for r in range(3):
                    Xb[0, r] += fs[r]
                    Xb[1, r] += fs[r]
                restructure(t, keep, NONE, Vb, Wb, Xb, Rb, ratio_b, head_b, size_b, i, j,
                            duration, p, broken, wk_topology)
    if t.changes[NEED] != 0:
        return ERR_NEED_BODY, nimp, nlog
    if dlog is not None and ncontacts > 0:
        _book_image_momentum(t, dlog, ncontacts - 1)
    return OK, nimp, nlog


@inline
def _merge_failed(t):
    """The code of a merge that returned -1: a body held in part (tables.held_in_part), or
    a sphere without a free bond slot."""
    return ERR_NEED_BODY if t.changes[NEED] != 0 else ERR_BONDS_FULL


@inline
def record_bond(ws, i, j):
    """Per-step restructuring: the bond (i, j) was made during this step."""
    k = ws.n[1]
    ws.newb[k, 0] = i
    ws.newb[k, 1] = j
    ws.n[1] = k + 1


@kernel
def contact_step(t, cand, out, p, broken, log, nlog_max):
    """A step's contact work in one compiled call (each call from Python costs ~10-30 us):
    the touching pairs among the candidates (into out), resolved by resolve_contacts.
    Returns (code, impacts, touching pairs, total momentum (3,), kinetic energy, total
    mass); the last three only after an impact. The literal rules: no workspace."""
    return _contact_step(t, cand, out, p, broken, log, nlog_max, None)


@kernel
def reading_contact_step(t, cand, out, p, broken, log, nlog_max, ws):
    """contact_step under the section 9 readings of p (module docstring; not contacts
    prestep, which is prestep.contact_step), with the scratch of the Workspace ws."""
    return _contact_step(t, cand, out, p, broken, log, nlog_max, ws)


@kernel
def _contact_step(t, cand, out, p, broken, log, nlog_max, ws):
    m = touching(t, cand, out) if cand.shape[0] > 0 else 0
    code, nimp, P, ke, mt = resolve_step(t, out, m, p, broken, log, nlog_max, ws)
    return code, nimp, m, P, ke, mt


@kernel
def resolve_step(t, contacts, m, p, broken, log, nlog_max, ws=None):
    """The part of a contact step after its touching pairs are known: contacts[:m] (touching
    pairs in (min tag, max tag) order, e.g. gathered from the ranks) resolved by
    resolve_contacts. Returns (code, impacts, total momentum (3,), kinetic energy, total
    mass); the last three only after an impact."""
    zero = np.zeros(3)
    if m == 0:
        return OK, 0, zero, 0.0, 0.0
    code, nimp, nlog = resolve_contacts(t, contacts, m, p, broken, log, nlog_max, ws)
    if code != OK or nimp == 0:
        return code, nimp, zero, 0.0, 0.0
    P, ke, mt = kinetic_totals(t)
    return code, nimp, P, ke, mt
