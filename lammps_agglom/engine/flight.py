"""Free flight of every aggregate over one time step (MODEL.md section 2)."""
import numpy as np
from numba import njit


@njit(cache=True)
def place_members(t, a):
    """Sphere centres of aggregate slot a from its rigid state: c = X + Q off."""
    Q = t.Q[a]
    s = t.head[a]
    while s >= 0:
        o = t.off[s]
        for r in range(3):
            t.pos[s, r] = t.X[a, r] + (Q[r, 0] * o[0] + Q[r, 1] * o[1] + Q[r, 2] * o[2])
        s = t.nxt[s]


@njit(cache=True)
def place_all(t):
    for a in range(t.size.shape[0]):
        if t.size[a] == 1:
            for r in range(3):
                t.pos[a, r] = t.X[a, r]
        elif t.size[a] > 1:
            place_members(t, a)


@njit(cache=True)
def _rotate_body(Q, Lb, Ib, axis, theta):
    """Rotate the body by theta about its principal axis `axis`: Q <- Q R, Lb <- R^T Lb."""
    c = np.cos(theta)
    s = np.sin(theta)
    i = (axis + 1) % 3
    j = (axis + 2) % 3
    for r in range(3):
        qi = Q[r, i]
        qj = Q[r, j]
        Q[r, i] = c * qi + s * qj
        Q[r, j] = -s * qi + c * qj
    li = Lb[i]
    lj = Lb[j]
    Lb[i] = c * li + s * lj
    Lb[j] = -s * li + c * lj


@njit(cache=True)
def omega_from_L(t, a):
    """W = Q diag(1/Ib) Q^T L for aggregate slot a."""
    Q = t.Q[a]
    for r in range(3):
        acc = 0.0
        for k in range(3):
            lb = Q[0, k] * t.L[a, 0] + Q[1, k] * t.L[a, 1] + Q[2, k] * t.L[a, 2]
            acc += Q[r, k] * lb / t.Ib[a, k]
        t.W[a, r] = acc


@njit(cache=True)
def advance(t, dt):
    """X += V dt for every aggregate; rigid bodies also rotate (torque-free, L fixed in the lab)
    by the symmetric splitting 1(dt/2) 2(dt/2) 3(dt) 2(dt/2) 1(dt/2) about the principal axes,
    each sub-rotation exact, so |L| and L are exact and the energy error stays bounded.
    Free spheres need no orientation: their position is their centre of mass."""
    Lb = np.empty(3)
    for a in range(t.size.shape[0]):
        n = t.size[a]
        if n == 0:
            continue
        for r in range(3):
            t.X[a, r] += t.V[a, r] * dt
        if n == 1:
            for r in range(3):
                t.pos[a, r] = t.X[a, r]
            continue
        if t.L[a, 0] != 0.0 or t.L[a, 1] != 0.0 or t.L[a, 2] != 0.0:
            Q = t.Q[a]
            for k in range(3):
                Lb[k] = Q[0, k] * t.L[a, 0] + Q[1, k] * t.L[a, 1] + Q[2, k] * t.L[a, 2]
            _rotate_body(Q, Lb, t.Ib[a], 0, 0.5 * dt * Lb[0] / t.Ib[a, 0])
            _rotate_body(Q, Lb, t.Ib[a], 1, 0.5 * dt * Lb[1] / t.Ib[a, 1])
            _rotate_body(Q, Lb, t.Ib[a], 2, dt * Lb[2] / t.Ib[a, 2])
            _rotate_body(Q, Lb, t.Ib[a], 1, 0.5 * dt * Lb[1] / t.Ib[a, 1])
            _rotate_body(Q, Lb, t.Ib[a], 0, 0.5 * dt * Lb[0] / t.Ib[a, 0])
            omega_from_L(t, a)
        place_members(t, a)


@njit(cache=True)
def max_sphere_speed(t):
    """Upper bound of any sphere's speed, m/s: |V| + |L|/I_min * extent for bodies."""
    vmax = 0.0
    for a in range(t.size.shape[0]):
        n = t.size[a]
        if n == 0:
            continue
        v = np.sqrt(t.V[a, 0] ** 2 + t.V[a, 1] ** 2 + t.V[a, 2] ** 2)
        if n > 1:
            lmag = np.sqrt(t.L[a, 0] ** 2 + t.L[a, 1] ** 2 + t.L[a, 2] ** 2)
            v += lmag / min(t.Ib[a, 0], min(t.Ib[a, 1], t.Ib[a, 2])) * t.extent[a]
        if v > vmax:
            vmax = v
    return vmax


@njit(cache=True)
def totals(t):
    """(momentum (3,), angular momentum about the origin (3,), kinetic energy, total mass,
    momentum scale sum M|V|) over all aggregates, SI units."""
    P = np.zeros(3)
    Lt = np.zeros(3)
    ke = 0.0
    mt = 0.0
    pscale = 0.0
    for a in range(t.size.shape[0]):
        if t.size[a] == 0:
            continue
        M = t.M[a]
        X = t.X[a]
        V = t.V[a]
        mt += M
        v2 = 0.0
        for r in range(3):
            P[r] += M * V[r]
            v2 += V[r] * V[r]
        pscale += M * np.sqrt(v2)
        Lt[0] += M * (X[1] * V[2] - X[2] * V[1]) + t.L[a, 0]
        Lt[1] += M * (X[2] * V[0] - X[0] * V[2]) + t.L[a, 1]
        Lt[2] += M * (X[0] * V[1] - X[1] * V[0]) + t.L[a, 2]
        ke += 0.5 * M * v2 + 0.5 * (t.L[a, 0] * t.W[a, 0] + t.L[a, 1] * t.W[a, 1]
                                    + t.L[a, 2] * t.W[a, 2])
    return P, Lt, ke, mt, pscale
