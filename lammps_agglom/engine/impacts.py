"""One impact between two rigid bodies, compiled: the engine's hot path.

The same law as lammps_agglom.impact.resolve_impact (docs/model.md section 4, paper eqs. 1-8),
written over plain arrays so that a step's contacts can be resolved in one compiled loop.
tests/engine/test_kernels.py checks that the two agree to round-off.
"""
import numpy as np

from . import params as P_
from .jit import inline, kernel
from .tables import ADHESION, NOT_APPROACHING, REBOUND

WORK_IMPACT = 36  # doubles of scratch solve_impact needs


@inline
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@kernel
def restitution_exact(k, A_o, A_f):
    """e for the impact number k: the root in (0, 1) of the quadratic of docs/model.md section 4,
    or 0 when k >= A_f. Written as 2(A_f - k)/(b + sqrt(D)), which never cancels."""
    if k >= A_f:
        return 0.0
    a = k - A_f + A_o
    b = 2.0 * A_f - A_o + 2.0 * k
    c = k - A_f
    return 2.0 * (A_f - k) / (b + np.sqrt(b * b - 4.0 * a * c))


@kernel
def restitution_fixed_point(k, A_o, A_f, tol, relax, max_iter):
    """The paper's iteration for e (eqs. 6-8), relaxed: e <- e + w (g(e) - e) from e = 1,
    stopping at the first |g(e) - e| <= tol (then |e - e*| <= tol since g is non-increasing);
    e is returned as 0 when g(e) = 0 there. Same as lammps_agglom.impact's fixed point.
    Returns (e, iterations)."""
    e = 1.0
    for it in range(1, max_iter + 1):
        g = 1.0 - k * (1.0 + e) ** 2 / (A_f - (A_f - A_o) * e)
        if g < 0.0:
            g = 0.0
        if abs(g - e) <= tol:
            return (0.0 if g == 0.0 else e), it
        e = e + relax * (g - e)
    return e, max_iter


@kernel
def _restitution(k, p):
    if p[P_.MODE] == 0.0:
        return restitution_exact(k, p[P_.A_O], p[P_.A_F])
    e, _ = restitution_fixed_point(k, p[P_.A_O], p[P_.A_F], p[P_.TOL_E], p[P_.FP_RELAX],
                                   int(p[P_.FP_MAXIT]))
    return e


@inline
def _apply_K(K, v, out):
    for r in range(3):
        out[r] = K[r, 0] * v[0] + K[r, 1] * v[1] + K[r, 2] * v[2]


@kernel
def _law(mu, n, t, K, un, ut_mag, scale_k, p, d, Kd):
    """Restitution law at friction coefficient mu: returns (e, P_n, slip after, k), or
    e = -1 and slip = -inf when n.K(n + mu t) <= 0 (the rigid-body Painleve case, possible
    for aggregates at mu > 2/sqrt(3): no impulse of that direction stops the approach)."""
    for r in range(3):
        d[r] = n[r] + mu * t[r]
    _apply_K(K, d, Kd)
    denom = n[0] * Kd[0] + n[1] * Kd[1] + n[2] * Kd[2]
    if not denom > 0.0:
        return -1.0, 0.0, -np.inf, 0.0
    meff = 1.0 / denom
    k = un * un * meff * scale_k
    e = _restitution(k, p)
    Pn = -(1.0 + e) * un * meff
    slip = ut_mag + Pn * (t[0] * Kd[0] + t[1] * Kd[1] + t[2] * Kd[2])
    return e, Pn, slip, k


@kernel
def collision_matrix(M1, Iinv1, R1, M2, Iinv2, R2, K, wk):
    """K = (1/M1 + 1/M2) 1 - [R1]x I1^-1 [R1]x - [R2]x I2^-1 [R2]x (impulse on body 1 at C
    changes the relative contact velocity by K P). wk: 9 doubles of scratch."""
    e = wk[0:3]
    c = wk[3:6]
    w = wk[6:9]
    inv_m = 1.0 / M1 + 1.0 / M2
    for col in range(3):
        for r in range(3):
            e[r] = 0.0
        e[col] = 1.0
        for r in range(3):
            K[r, col] = inv_m * e[r]
        # column of R x (Iinv (R x e)) for both bodies
        _cross(R1, e, c)
        _apply_K(Iinv1, c, w)
        _cross(R1, w, c)
        for r in range(3):
            K[r, col] -= c[r]
        _cross(R2, e, c)
        _apply_K(Iinv2, c, w)
        _cross(R2, w, c)
        for r in range(3):
            K[r, col] -= c[r]


@inline
def contact_velocity(X1, V1, W1, X2, V2, W2, C, n, R1, R2, u):
    """Relative velocity u of body 1 to body 2 at the contact point C (R = C - X written to
    R1, R2) and its normal component u.n, m/s: > 0 means approaching."""
    for r in range(3):
        R1[r] = C[r] - X1[r]
        R2[r] = C[r] - X2[r]
    u[0] = V1[0] + (W1[1] * R1[2] - W1[2] * R1[1]) - (V2[0] + (W2[1] * R2[2] - W2[2] * R2[1]))
    u[1] = V1[1] + (W1[2] * R1[0] - W1[0] * R1[2]) - (V2[1] + (W2[2] * R2[0] - W2[0] * R2[2]))
    u[2] = V1[2] + (W1[0] * R1[1] - W1[1] * R1[0]) - (V2[2] + (W2[0] * R2[1] - W2[1] * R2[0]))
    return u[0] * n[0] + u[1] * n[1] + u[2] * n[2]


@kernel
def solve_impact(M1, Iinv1, X1, V1, W1, M2, Iinv2, X2, V2, W2, C, n, a_min, free_pair, p,
                 P_out, wk):
    """Impulse of one impact (docs/model.md section 4).

    Units SI. X are the centres of mass (in the image of the contact point C), V, W the
    velocities and angular velocities, Iinv the lab-frame inverse inertia tensors, n the unit
    normal from sphere 1 to sphere 2, a_min the smaller radius. free_pair: both bodies are
    single spheres (K has no normal-tangential coupling, so the friction cap is closed form).
    Writes the impulse on body 1 into P_out (zero for adhesion) and returns
    (status, e, duration, mu_used, k, no_friction): no_friction is True when the friction
    solve was skipped (mu = 0 or no slip direction: no tangential term, no cap; tables.SKIPS).
    wk: WORK_IMPACT doubles of scratch (the engine resolves ~10^5 impacts a second: no
    allocation here).
    """
    R1 = wk[0:3]
    R2 = wk[3:6]
    u = wk[6:9]
    un = contact_velocity(X1, V1, W1, X2, V2, W2, C, n, R1, R2, u)
    if un <= 0.0:
        return NOT_APPROACHING, 1.0, 0.0, 0.0, 0.0, False
    K = wk[9:18].reshape((3, 3))
    collision_matrix(M1, Iinv1, R1, M2, Iinv2, R2, K, wk[18:27])
    t = wk[27:30]
    ut_mag = 0.0
    for r in range(3):
        t[r] = u[r] - un * n[r]
        ut_mag += t[r] * t[r]
    ut_mag = np.sqrt(ut_mag)
    u_mag = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    mu = p[P_.MU]
    no_friction = not (mu > 0.0 and ut_mag > 1e-12 * u_mag)
    if not no_friction:
        for r in range(3):
            t[r] /= ut_mag
    else:
        mu = 0.0
        for r in range(3):
            t[r] = 0.0
    scale_k = 1.0 / (2.0 * p[P_.H] * np.pi * a_min * a_min * p[P_.ZETA] * a_min)
    d = wk[30:33]
    Kd = wk[33:36]
    e, Pn, slip, k = _law(mu, n, t, K, un, ut_mag, scale_k, p, d, Kd)
    # the cap, and in the Painleve case (e < 0) the cap even when it is switched off, as the
    # reference does (lammps_agglom.impact.resolve_impact; docs/physics-core.md)
    if mu > 0.0 and (e < 0.0 or (p[P_.FRICTION_CAP] != 0.0 and slip < 0.0)):
        if free_pair:
            # No n-t coupling: e and P_n do not depend on mu and the slip is linear in mu.
            e0, Pn0, slip0, k0 = _law(0.0, n, t, K, un, ut_mag, scale_k, p, d, Kd)
            _apply_K(K, t, Kd)
            Ktt = t[0] * Kd[0] + t[1] * Kd[1] + t[2] * Kd[2]
            mu = ut_mag / (-Pn0 * Ktt)
        else:
            e0, Pn0, slip0, k0 = _law(0.0, n, t, K, un, ut_mag, scale_k, p, d, Kd)
            if slip0 <= 0.0:
                mu = 0.0
            else:
                lo = 0.0
                hi = mu
                for _ in range(200):
                    mid = 0.5 * (lo + hi)
                    if mid <= lo or mid >= hi:
                        break
                    em, Pm, sm, km = _law(mid, n, t, K, un, ut_mag, scale_k, p, d, Kd)
                    if sm >= 0.0:
                        lo = mid
                    else:
                        hi = mid
                mu = lo
        e, Pn, slip, k = _law(mu, n, t, K, un, ut_mag, scale_k, p, d, Kd)
    duration = 2.0 * p[P_.ZETA] * a_min / ((1.0 + e) * un)
    if e <= 0.0:
        for r in range(3):
            P_out[r] = 0.0
        return ADHESION, 0.0, duration, mu, k, no_friction
    for r in range(3):
        P_out[r] = Pn * (n[r] + mu * t[r])
    return REBOUND, e, duration, mu, k, no_friction
