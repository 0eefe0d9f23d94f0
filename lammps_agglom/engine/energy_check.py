"""Debug checks for stress runs (-var check_energy 1): the kinetic energy of the bodies one
impact touches, before and after it. Not on the hot path of a normal run."""
from .jit import ONE, ZERO, kernel
from .step import resolve_contacts


@kernel
def pair_members(t, A, B, out):
    """Spheres of aggregate slots A and B (A != B) into out; returns their number."""
    n = 0
    for a in (A, B):
        s = t.head[a]
        while s >= 0:
            out[n] = s
            n += 1
            s = t.nxt[s]
    return n


@kernel
def members_energy(t, members, n, mark):
    """Kinetic energy (J), 0.5 M V^2 + 0.5 L.W, of the distinct aggregates that hold
    members[:n]; mark is a bool scratch array (N,), False on entry and on exit."""
    ke = 0.0
    for q in range(n):
        a = t.agg[members[q]]
        if mark[a]:
            continue
        mark[a] = True
        ke += 0.5 * t.M[a] * (t.V[a, 0] ** 2 + t.V[a, 1] ** 2 + t.V[a, 2] ** 2) + 0.5 * (
            t.L[a, 0] * t.W[a, 0] + t.L[a, 1] * t.W[a, 1] + t.L[a, 2] * t.W[a, 2])
    for q in range(n):
        mark[t.agg[members[q]]] = False
    return ke


@kernel
def resolve_checked(t, contacts, ncontacts, p, broken, log, members, mark, en, roundoff):
    """step.resolve_contacts one contact at a time (the same operations in the same order,
    hence the same results), with the kinetic energy of the bodies each impact touches
    before and after it. en: [impacts checked, rises above roundoff (relative), largest
    relative change]. Returns (error code, number of impacts)."""
    nimp = 0
    for q in range(ncontacts):
        A = t.agg[contacts[q, 0]]
        B = t.agg[contacts[q, 1]]
        if A == B:
            continue
        n = pair_members(t, A, B, members)
        before = members_energy(t, members, n, mark)
        code, k, _ = resolve_contacts(t, contacts[q:q + 1], ONE, p, broken, log, ZERO)
        nimp += k
        if code != 0:
            return code, nimp
        if k > 0:
            change = (members_energy(t, members, n, mark) - before) / before
            en[0] += 1.0
            if change > roundoff:
                en[1] += 1.0
            if change > en[2]:
                en[2] = change
    return 0, nimp
