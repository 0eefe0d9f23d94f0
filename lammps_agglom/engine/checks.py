"""Debug checks for stress runs (-var check_energy 1): the kinetic energy of the bodies one
impact touches, before and after it. Not on the hot path of a normal run."""
from numba import njit


@njit(cache=True)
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


@njit(cache=True)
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
