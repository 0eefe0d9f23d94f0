"""docs/model.md section 9's contacts prestep: every contact of a step from the pre-step states.

A different algorithm from the sequential one of section 6 (step.py), and the only reading
that is not an option of step.py's kernels (the others are: p[STRESS_DT], p[STRESS_AREA],
p[RESTRUCTURE_WHEN]; step.py's docstring). With p[CONTACTS] = 1 the engine's entry (entry.py)
calls contact_step here instead of step.contact_step:

  1. every touching pair's impact is solved from the states at the start of the step
     (nothing applied yet);
  2. the rebound impulses are applied together;
  3. where the summed impulses of one cluster of bodies joined by rebounds would raise its
     kinetic energy (simultaneous impulses can), that cluster is reset and its contacts are
     resolved sequentially instead, by step.py's loop (the count of such fallbacks is
     returned);
  4. the adhesions (decided from the pre-step states) are merged in contact order;
  5. restructuring runs once per step (topology.restructure_step), as with restructure step.

Momentum and angular momentum are conserved (impulses are applied in equal and opposite
pairs at the contact point; merges and splits conserve both).
"""
import numpy as np

from . import params as P_
from .contacts import minimum_image, touching
from .flight import kinetic_totals
from .jit import ZERO, kernel
from .step import (_resolve_contacts, apply_rebound, approaches, contact_geometry, impact_of,
                   contact_scratch, end_step, inverse_inertia, record_bond)
from .tables import (ADHESIONS, ERR_BONDS_FULL, FRICTION_SKIPPED, IMPACTS, NOT_APPROACHING, OK,
                     REBOUND, REBOUNDS, as_ref)
from .topology import _find, merge, record_touch


@kernel
def _body_ke(t, a):
    ke = 0.5 * t.M[a] * (t.V[a, 0] ** 2 + t.V[a, 1] ** 2 + t.V[a, 2] ** 2)
    return ke + 0.5 * (t.L[a, 0] * t.W[a, 0] + t.L[a, 1] * t.W[a, 1] + t.L[a, 2] * t.W[a, 2])


@kernel
def _prestep(t, contacts, ncontacts, p, broken, ws):
    """Steps 1-4 of the module docstring over contacts[:ncontacts]; the spheres the impacts
    touch and the bonds they make are recorded in ws. Returns (code, impacts, fallbacks)."""
    m = ncontacts
    parent = ws.slot_mark
    body0 = ws.body0
    status = np.zeros(m, dtype=np.int64)
    Pq = np.zeros((m, 3))
    Cq = np.zeros((m, 3))
    X2q = np.zeros((m, 3))
    shq = np.zeros((m, 3), dtype=np.int64)
    durq = np.zeros(m)
    # 1 where the impact's friction solve was skipped: counted where the impact is (tables.SKIPS)
    nofq = np.zeros(m, dtype=np.int64)
    Iinv1, Iinv2, d, sh, C, n, X2, P, R1, R2, u, R, tq, wk_impact, wk_topology, fs = \
        contact_scratch()
    # 1. every impact from the pre-step states (nothing is applied yet)
    nimp = 0
    slots_used = np.empty(2 * m, dtype=np.int64)
    nslots = 0
    for q in range(m):
        i, j = contacts[q, 0], contacts[q, 1]
        A, B = t.agg[i], t.agg[j]
        if A == B or not contact_geometry(t, i, j, d, sh, n, C, X2):
            continue
        if not approaches(t, A, B, C, n, X2, R1, R2, u):
            continue
        st, e, duration, mu_used, no_friction = impact_of(t, i, j, A, B, C, n, X2, p, P,
                                                          Iinv1, Iinv2, wk_impact)
        if st == NOT_APPROACHING:
            continue
        status[q] = st
        durq[q] = duration
        nofq[q] = 1 if no_friction else 0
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
    restructuring = p[P_.RESTRUCTURE] != 0.0
    if restructuring:
        for q in range(m):
            if status[q] != 0:
                record_touch(t, t.agg[contacts[q, 0]], durq[q], ws, R)
                record_touch(t, t.agg[contacts[q, 1]], durq[q], ws, R)
    # 2. all rebound impulses together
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
            t.count[FRICTION_SKIPPED] += nofq[q]
            nimp += 1
            apply_rebound(t, A, B, X2q[q], Cq[q], Pq[q], shq[q], Iinv1, Iinv2, R, tq)
    # 3. energy guard per cluster of bodies joined by rebounds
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
                        for r in range(3):
                            R[r] = shv[r] * t.box[r]
                        Pv = Pq[q]
                        t.dL_img[0] += R[1] * Pv[2] - R[2] * Pv[1]
                        t.dL_img[1] += R[2] * Pv[0] - R[0] * Pv[2]
                        t.dL_img[2] += R[0] * Pv[1] - R[1] * Pv[0]
                    t.count[IMPACTS] -= 1
                    t.count[REBOUNDS] -= 1
                    t.count[FRICTION_SKIPPED] -= nofq[q]  # counted again where resolved
                    nimp -= 1
    for u in range(nslots):
        parent[slots_used[u]] = -1
    # the fallback contacts, sequentially (step.py's loop, impacts recorded for step 5)
    nq = 0
    for q in range(m):
        if fallback[q]:
            nq += 1
    if nq > 0:
        sub = np.empty((nq, 2), dtype=np.int64)
        nq = 0
        for q in range(m):
            if fallback[q]:
                sub[nq, 0] = contacts[q, 0]
                sub[nq, 1] = contacts[q, 1]
                nq += 1
        per_step = p.copy()
        per_step[P_.RESTRUCTURE_WHEN] = 1.0
        code, k2, _ = _resolve_contacts(t, sub, nq, per_step, broken, np.empty((1, 6)), ZERO, ws,
                                        None)
        nimp += k2
        if code != OK:
            return code, nimp, nfall
    # 4. the adhesions, in contact order
    for q in range(m):
        if status[q] != 0 and status[q] != REBOUND:
            i = contacts[q, 0]
            j = contacts[q, 1]
            A = t.agg[i]
            B = t.agg[j]
            nimp += 1
            t.count[IMPACTS] += 1
            t.count[ADHESIONS] += 1
            t.count[FRICTION_SKIPPED] += nofq[q]
            if A == B:
                continue  # already joined through an earlier merge this step
            for r in range(3):
                d[r] = t.pos[j, r] - t.pos[i, r]
            minimum_image(d, t.box, sh)
            if merge(t, A, B, i, j, sh, fs, wk_topology) < 0:
                return ERR_BONDS_FULL, nimp, nfall
            record_bond(ws, i, j)
            if restructuring:
                record_touch(t, t.agg[i], durq[q], ws, R)
    return OK, nimp, nfall


@kernel
def resolve_contacts(t, contacts, ncontacts, p, broken, ws):
    """contacts[:ncontacts] resolved as the module docstring says; broken: scratch as for
    step.resolve_contacts, ws: a tables.Workspace. Returns (error code, impacts,
    fallbacks)."""
    tr = as_ref(t)
    ws.n[0] = 0
    ws.n[1] = 0
    code, nimp, nfall = _prestep(tr, contacts, ncontacts, p, broken, ws)
    per_step = p.copy()
    per_step[P_.RESTRUCTURE_WHEN] = 1.0
    end_step(tr, ws, per_step, broken, code)
    return code, nimp, nfall


@kernel
def contact_step(t, cand, out, p, broken, ws):
    """step.contact_step for contacts prestep: the touching pairs among the candidates (into
    out), resolved by resolve_contacts. Returns (code, impacts, touching pairs, total
    momentum (3,), kinetic energy, total mass, fallbacks); momentum and energy only after
    an impact."""
    m = touching(t, cand, out) if cand.shape[0] > 0 else 0
    code, nimp, P, ke, mt, nfall = resolve_step(t, out, m, p, broken, ws)
    return code, nimp, m, P, ke, mt, nfall


@kernel
def resolve_step(t, contacts, m, p, broken, ws):
    """contact_step after its touching pairs are known (contacts[:m], in (min tag, max tag)
    order): (code, impacts, total momentum (3,), kinetic energy, total mass, fallbacks)."""
    zero = np.zeros(3)
    if m == 0:
        return OK, 0, zero, 0.0, 0.0, 0
    code, nimp, nfall = resolve_contacts(t, contacts, m, p, broken, ws)
    if code != OK or nimp == 0:
        return code, nimp, zero, 0.0, 0.0, nfall
    P, ke, mt = kinetic_totals(t)
    return code, nimp, P, ke, mt, nfall
