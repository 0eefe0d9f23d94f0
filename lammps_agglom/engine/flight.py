"""Free flight of every aggregate over one time step (docs/model.md section 2)."""
import numpy as np

from .jit import inline, kernel
from .tables import FREE_SPHERE_ROTATIONS, frame_row

@inline
def place_sphere(t, a, s):
    """Centre of sphere s of aggregate slot a from its body's frame: c = h + G off (G = Q P,
    h = X - G c, kept by update_frame; in its frame pool row; for a plain frame G = Q and
    h = X). Returns the squared distance it moved, m^2. One formula and no branch: a second
    one for plain frames (X + Q off, which gives the same bits), chosen per sphere, made the
    placement sweep of _rotate_bodies cost 1.35 against 0.46 ms at 55 000 rows (measured)."""
    f = t.frame[a]
    moved = 0.0
    for r in range(3):
        c = t.h[f, r] + (t.G[f, r, 0] * t.off[s, 0] + t.G[f, r, 1] * t.off[s, 1]
                         + t.G[f, r, 2] * t.off[s, 2])
        moved += (c - t.pos[s, r]) ** 2
        t.pos[s, r] = c
    return moved


@inline
def update_frame(t, a):
    """The body's affine map from its reference frame to the lab, from its record: G = Q P and
    h = X - G c; for a plain frame (Tables.plain: the principal frame at the centre of mass,
    whose P = 1 and c = 0 are not written) G = Q and h = X, which the general form gives to
    the last bit. A free sphere has no frame (Tables.frame): nothing to update."""
    f = t.frame[a]
    if f < 0:
        return
    if t.plain[a]:
        for r in range(3):
            for k in range(3):
                t.G[f, r, k] = t.Q[f, r, k]
            t.h[f, r] = t.X[a, r]
        return
    for r in range(3):
        for k in range(3):
            t.G[f, r, k] = t.Q[f, r, 0] * t.P[f, 0, k] + t.Q[f, r, 1] * t.P[f, 1, k] \
                + t.Q[f, r, 2] * t.P[f, 2, k]
    for r in range(3):
        t.h[f, r] = t.X[a, r] - (t.G[f, r, 0] * t.c[f, 0] + t.G[f, r, 1] * t.c[f, 1]
                                 + t.G[f, r, 2] * t.c[f, 2])


@inline
def frame_of(t, a):
    """Make every part of body a's frame current before code reads it as a whole (P, c, G, h,
    in its frame pool row): a plain frame gets its P = 1 and c = 0 written (it stays plain),
    then G and h. Returns the row (taken now if the body has none yet)."""
    f = frame_row(t, a)
    if t.plain[a]:
        for r in range(3):
            for k in range(3):
                t.P[f, r, k] = 0.0
            t.P[f, r, r] = 1.0
            t.c[f, r] = 0.0
    update_frame(t, a)
    return f


@inline
def place_members(t, a):
    """Sphere centres of aggregate slot a from its rigid state (place_sphere), its frame
    updated first. Returns the largest squared distance a centre moved, m^2."""
    update_frame(t, a)
    worst = 0.0
    s = t.head[a]
    while s >= 0:
        moved = place_sphere(t, a, s)
        if moved > worst:
            worst = moved
        s = t.nxt[s]
    return worst


@kernel
def place_all(t):
    for a in range(t.size.shape[0]):
        if t.size[a] == 1:
            for r in range(3):
                t.pos[t.head[a], r] = t.X[a, r]
        elif t.size[a] > 1:
            place_members(t, a)


@inline
def _rotate_body(Qall, a, Lb, axis, theta):
    """Rotate the body of frame pool row a by theta about its principal axis `axis`:
    Q <- Q R, Lb <- R^T Lb."""
    c = np.cos(theta)
    s = np.sin(theta)
    i = (axis + 1) % 3
    j = (axis + 2) % 3
    for r in range(3):
        qi = Qall[a, r, i]
        qj = Qall[a, r, j]
        Qall[a, r, i] = c * qi + s * qj
        Qall[a, r, j] = -s * qi + c * qj
    li = Lb[i]
    lj = Lb[j]
    Lb[i] = c * li + s * lj
    Lb[j] = -s * li + c * lj


@inline
def omega_from_L(t, a):
    """W = Q diag(1/Ib) Q^T L for body a (its Q in its frame pool row)."""
    f = t.frame[a]
    for r in range(3):
        acc = 0.0
        for k in range(3):
            lb = t.Q[f, 0, k] * t.L[a, 0] + t.Q[f, 1, k] * t.L[a, 1] + t.Q[f, 2, k] * t.L[a, 2]
            acc += t.Q[f, r, k] * lb / t.Ib[a, k]
        t.W[a, r] = acc


@kernel
def advance(t, dt):
    """X += V dt for every aggregate; rigid bodies also rotate (torque-free, L fixed in the lab)
    by the symmetric splitting 1(dt/2) 2(dt/2) 3(dt) 2(dt/2) 1(dt/2) about the principal axes,
    each sub-rotation exact, so |L| and L are exact and the energy error stays bounded.
    Free spheres need no orientation: their position is their centre of mass (the updates not
    done are counted, tables.SKIPS).
    Returns a bound on the distance any sphere moved (m): the largest |V| dt, or the largest
    move of a body's member, measured (contacts.near_pairs relies on it)."""
    # two passes: the translation loop stays tight (5x faster, measured) when the rotation
    # code is not in its body
    v2max = 0.0
    for a in range(t.size.shape[0]):
        n = t.size[a]
        if n == 0:
            continue
        V0, V1, V2 = t.V[a, 0], t.V[a, 1], t.V[a, 2]
        t.X[a, 0] += V0 * dt
        t.X[a, 1] += V1 * dt
        t.X[a, 2] += V2 * dt
        v2 = V0 * V0 + V1 * V1 + V2 * V2
        if v2 > v2max:
            v2max = v2
        if n == 1:
            for r in range(3):
                t.pos[a, r] = t.X[a, r]
    return max(np.sqrt(v2max) * dt, _rotate_bodies(t, dt))


@kernel
def _rotate_bodies(t, dt):
    """The rotation half of advance, each body's frame updated (G, h: one affine map per body;
    a plain frame's is its Q and X copied, so that one formula places every member) and its
    members placed; returns the largest distance a member moved in this placement (m),
    measured, not bounded. The members are placed in sphere order, not by walking each
    body's member list: each centre is h + G off on its own, so the order changes no bit,
    and the sweep through the sphere arrays is cache-friendly (measured 232 against 317 us a
    step on a 3e4-sphere aggregating state). No body, no pass. Counts the free spheres,
    which are not rotated, as the spheres outside the bodies (tables.SKIPS): no work in the
    translation loop."""
    Lb = np.empty(3)
    nbodies = 0
    members = 0
    for a in range(t.size.shape[0]):
        if t.size[a] < 2:
            continue
        nbodies += 1
        members += t.size[a]
        if t.L[a, 0] != 0.0 or t.L[a, 1] != 0.0 or t.L[a, 2] != 0.0:
            f = t.frame[a]
            for k in range(3):
                Lb[k] = t.Q[f, 0, k] * t.L[a, 0] + t.Q[f, 1, k] * t.L[a, 1] + t.Q[f, 2, k] * t.L[a, 2]
            _rotate_body(t.Q, f, Lb, 0, 0.5 * dt * Lb[0] / t.Ib[a, 0])
            _rotate_body(t.Q, f, Lb, 1, 0.5 * dt * Lb[1] / t.Ib[a, 1])
            _rotate_body(t.Q, f, Lb, 2, dt * Lb[2] / t.Ib[a, 2])
            _rotate_body(t.Q, f, Lb, 1, 0.5 * dt * Lb[1] / t.Ib[a, 1])
            _rotate_body(t.Q, f, Lb, 0, 0.5 * dt * Lb[0] / t.Ib[a, 0])
            omega_from_L(t, a)
        update_frame(t, a)
    t.count[FREE_SPHERE_ROTATIONS] += t.agg.shape[0] - members
    worst = 0.0
    if nbodies == 0:
        return worst
    for s in range(t.agg.shape[0]):
        a = t.agg[s]
        if t.size[a] < 2:
            continue
        moved = place_sphere(t, a, s)
        if moved > worst:
            worst = moved
    return np.sqrt(worst)


@kernel
def totals(t):
    """(momentum (3,), angular momentum about the origin (3,), kinetic energy, total mass,
    momentum scale sum M|V|) over all aggregates, SI units."""
    return _sums(t, True)


@kernel
def kinetic_totals(t):
    """(momentum (3,), kinetic energy, total mass) as totals gives them, bit for bit, without
    the angular momentum and the momentum scale: what the per-step energy test needs (half the
    cost)."""
    P, Lt, ke, mt, pscale = _sums(t, False)
    return P, ke, mt


@inline
def _sums(t, angular):
    P = np.zeros(3)
    Lt = np.zeros(3)
    ke = 0.0
    mt = 0.0
    pscale = 0.0
    for a in range(t.size.shape[0]):
        if t.size[a] == 0:
            continue
        M = t.M[a]
        V0, V1, V2 = t.V[a, 0], t.V[a, 1], t.V[a, 2]
        mt += M
        P[0] += M * V0
        P[1] += M * V1
        P[2] += M * V2
        v2 = V0 * V0 + V1 * V1 + V2 * V2
        if angular:
            X0, X1, X2 = t.X[a, 0], t.X[a, 1], t.X[a, 2]
            pscale += M * np.sqrt(v2)
            Lt[0] += M * (X1 * V2 - X2 * V1) + t.L[a, 0]
            Lt[1] += M * (X2 * V0 - X0 * V2) + t.L[a, 1]
            Lt[2] += M * (X0 * V1 - X1 * V0) + t.L[a, 2]
        ke += 0.5 * M * v2 + 0.5 * (t.L[a, 0] * t.W[a, 0] + t.L[a, 1] * t.W[a, 1]
                                    + t.L[a, 2] * t.W[a, 2])
    return P, Lt, ke, mt, pscale
