"""One impact between two rigid aggregates: Temizer & Zohdi eqs. 1-9, solved exactly.

Everything here follows docs/model.md section 4 (conventions, friction cap) and
section 7 (closed-form thresholds). SI units throughout: m, s, kg, Pa.

Conventions (docs/model.md section 4)
    n  = (c2 - c1)/|c2 - c1|                 unit normal from sphere 1 to sphere 2
    C  = c1 + a1/(a1 + a2) (c2 - c1)        contact point (symmetric in the two spheres)
    R_k = C - X_k                           lever arm of body k
    u  = (V1 + W1 x R1) - (V2 + W2 x R2)    relative contact velocity; u_n = u.n > 0: approaching
    K  = (1/M1 + 1/M2) 1 - [R1]x I1^-1 [R1]x - [R2]x I2^-1 [R2]x      so that du = K P
    P  = P_n (n + mu t),  P_n = -(1 + e) u_n m_eff,  m_eff = 1/(n.K(n + mu t))   (on body 1)

Pure numpy: no LAMMPS here. ``python -m lammps_agglom.impact --fixed-point-table`` prints the
fixed-point-versus-closed-form table quoted in docs/physics-core.md.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .material import RESTITUTION_METHODS, Material  # noqa: F401  (public here: the reference API)

# Slip below this fraction of |u| has no defined direction: no friction (docs/model.md section 4).
SLIP_EPS = 1e-12
# |n.K t| below this fraction of sqrt(n.K n  t.K t) counts as "no n-t coupling" (two free
# spheres, or a sphere on a wall): e is then independent of mu and the cap is closed-form.
DECOUPLED_EPS = 1e-12


# --------------------------------------------------------------------------------------------
# Rigid bodies
# --------------------------------------------------------------------------------------------

def _vec3(x, name):
    a = np.array(x, dtype=float).reshape(-1) if np.ndim(x) else np.full(3, float(x))
    if a.shape != (3,):
        raise ValueError(f"{name} must be a length-3 vector, got shape {np.shape(x)}")
    return a


@dataclass
class RigidBody:
    """State of one aggregate (docs/model.md section 1).

    mass [kg]; inertia [kg m^2] 3x3 lab-frame tensor about com; com [m]; velocity [m/s] of
    the com; omega [rad/s] angular velocity.
    """

    mass: float
    inertia: np.ndarray
    com: np.ndarray
    velocity: np.ndarray
    omega: np.ndarray

    def __post_init__(self):
        self.mass = float(self.mass)
        if not (math.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"RigidBody.mass = {self.mass!r} is invalid: must be > 0 (kg)")
        self.inertia = np.array(self.inertia, dtype=float)
        if self.inertia.shape != (3, 3):
            raise ValueError(f"RigidBody.inertia must be 3x3, got {self.inertia.shape}")
        self.com = _vec3(self.com, "RigidBody.com")
        self.velocity = _vec3(self.velocity, "RigidBody.velocity")
        self.omega = _vec3(self.omega, "RigidBody.omega")

    def momentum(self) -> np.ndarray:
        """Linear momentum M V [kg m/s]."""
        return self.mass * self.velocity

    def angular_momentum(self, about=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Angular momentum about a fixed point: I W + M (X - about) x V [kg m^2/s]."""
        return self.inertia @ self.omega + self.mass * cross(self.com - _vec3(about, "about"),
                                                                self.velocity)

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy [J]."""
        return 0.5 * self.mass * float(self.velocity @ self.velocity) \
            + 0.5 * float(self.omega @ (self.inertia @ self.omega))

    def velocity_at(self, point) -> np.ndarray:
        """Velocity of the material point at `point` [m/s]: V + W x (point - X)."""
        return self.velocity + cross(self.omega, np.asarray(point, dtype=float) - self.com)

    def inverse_inertia(self) -> np.ndarray:
        return inverse3(self.inertia)

    def copy(self, velocity=None, omega=None) -> "RigidBody":
        return RigidBody(self.mass, self.inertia.copy(), self.com.copy(),
                         self.velocity.copy() if velocity is None else velocity,
                         self.omega.copy() if omega is None else omega)


def cross(a, b) -> np.ndarray:
    """a x b for length-3 vectors (np.cross costs ~10x more at this size)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def inverse3(M) -> np.ndarray:
    """Inverse of a 3x3 matrix by its adjugate (np.linalg.inv has ~50x the call overhead here)."""
    (a, b, c), (d, e, f), (g, h, i) = M
    co = np.array([[e * i - f * h, c * h - b * i, b * f - c * e],
                   [f * g - d * i, a * i - c * g, c * d - a * f],
                   [d * h - e * g, b * g - a * h, a * e - b * d]])
    det = a * co[0, 0] + b * co[1, 0] + c * co[2, 0]
    if not (det != 0 and math.isfinite(det)):
        raise np.linalg.LinAlgError("singular 3x3 matrix (inertia)")
    return co / det


def _skew(r):
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def parallel_axis(mass, offset) -> np.ndarray:
    """Parallel-axis term M(|d|^2 1 - d d^T) [kg m^2] for a mass at offset d from the axis point."""
    d = np.asarray(offset, dtype=float)
    return mass * (float(d @ d) * np.eye(3) - np.outer(d, d))


def merge_bodies(body1: RigidBody, body2: RigidBody) -> RigidBody:
    """The single rigid body two adhering bodies become (paper eq. 9).

    M3 = M1 + M2; X3 the joint com; M3 V3 = M1 V1 + M2 V2;
    I3 = sum_k (I_k + M_k(|d_k|^2 1 - d_k d_k^T)), d_k = X_k - X3;
    I3 W3 = sum_k (I_k W_k + M_k d_k x V_k).
    """
    M3 = body1.mass + body2.mass
    X3 = (body1.mass * body1.com + body2.mass * body2.com) / M3
    V3 = (body1.momentum() + body2.momentum()) / M3
    I3 = np.zeros((3, 3))
    L3 = np.zeros(3)
    for b in (body1, body2):
        d = b.com - X3
        I3 += b.inertia + parallel_axis(b.mass, d)
        L3 += b.inertia @ b.omega + b.mass * cross(d, b.velocity)
    return RigidBody(M3, I3, X3, V3, inverse3(I3) @ L3)


# --------------------------------------------------------------------------------------------
# Restitution (eqs. 6-7)
# --------------------------------------------------------------------------------------------

def restitution(k: float, material: Material) -> float:
    """Coefficient of restitution e(k) in closed form (eqs. 6-8, docs/model.md section 4).

    k = u_n^2 m_eff / (2 H phi zeta a_min) [-]. e = 0 exactly for k >= A_f; otherwise the unique
    root in (0, 1] of (k - A_f + A_o) e^2 + (2 A_f - A_o + 2 k) e + (k - A_f) = 0.
    """
    k = float(k)
    if not k >= 0:
        raise ValueError(f"restitution: k = {k!r} must be >= 0")
    A_o, A_f = material.A_o, material.A_f
    if k >= A_f:
        return 0.0
    a = k - A_f + A_o
    b = 2.0 * A_f - A_o + 2.0 * k          # > 0 always, since A_f > A_o >= 0
    c = k - A_f                            # < 0 here
    disc = max(b * b - 4.0 * a * c, 0.0)
    # c/q form of the quadratic formula: no division by a (linear when a = 0) and no
    # cancellation (b and sqrt(disc) are both >= 0). It is the smaller positive root when
    # a < 0 (the other one is > 1) and the only positive one when a > 0.
    e = -2.0 * c / (b + math.sqrt(disc))
    return min(e, 1.0)


def restitution_map(e: float, k: float, material: Material) -> float:
    """The paper's map g(e) = max(1 - k(1+e)^2 / (A_f - (A_f - A_o) e), 0) (eqs. 6-7)."""
    A_o, A_f = material.A_o, material.A_f
    if k == 0.0:
        return 1.0  # no load, elastic (also where the area vanishes: A_o = 0 at e = 1)
    area = A_f - (A_f - A_o) * e
    if area <= 0.0:
        return 0.0  # A_o = 0, e = 1: zero area, unbounded pressure
    return max(1.0 - k * (1.0 + e) ** 2 / area, 0.0)


def _fixed_point(k, material, tol, relax, max_iter):
    """Relaxed iteration e <- e + omega (g(e) - e) from e = 1; returns (e, n_evals, converged).

    Stops at the first iterate with |g(e) - e| <= tol. Because g is non-increasing, F(e) = e - g(e)
    has slope >= 1, so that test guarantees |e - e*| <= tol for any omega. If g(e) = 0 there, e is
    returned as 0 (the paper's max{., 0}: adhesion); that is also within tol of e*.
    """
    e = 1.0
    for it in range(1, max_iter + 1):
        g = restitution_map(e, k, material)
        if abs(g - e) <= tol:
            return (0.0 if g == 0.0 else e), it, True
        e = e + relax * (g - e)
    return e, max_iter, False


def restitution_fixed_point(k: float, material: Material, relax: Optional[float] = None,
                            max_iter: Optional[int] = None, tol: Optional[float] = None):
    """The paper's fixed-point solution of e(k), relaxed and capped (docs/model.md section 4).

    relax (omega), max_iter and tol default to material.fixed_point_relaxation,
    material.fixed_point_max_iter and material.tol_e. relax = 1 is the paper's undamped
    iteration, which oscillates without converging for k > ~0.03.
    Returns (e, iterations, |e - restitution(k)|); iterations == max_iter without convergence.
    """
    relax = material.fixed_point_relaxation if relax is None else float(relax)
    max_iter = material.fixed_point_max_iter if max_iter is None else int(max_iter)
    tol = material.tol_e if tol is None else float(tol)
    e, it, _ = _fixed_point(float(k), material, tol, relax, max_iter)
    return e, it, abs(e - restitution(k, material))


def _solve_e(k, material):
    if material.restitution == "exact":
        return restitution(k, material), None
    e, it, _ = _fixed_point(k, material, material.tol_e, material.fixed_point_relaxation,
                            material.fixed_point_max_iter)
    return e, it


# --------------------------------------------------------------------------------------------
# The impact
# --------------------------------------------------------------------------------------------

@dataclass
class Impact:
    """Outcome of one impact.

    e         coefficient of restitution used [-] (eq. 1)
    adhered   e == 0: the bodies merged (eq. 9); body1 and body2 are then the same merged body
    duration  impact duration delta t [s] (eq. 8)
    impulse   impulse P on body 1 at the contact point [N s]; None when adhered
    body1, body2  post-impact states
    mu_eff    friction coefficient actually used (after the cap) [-]
    k         dimensionless impact severity of eq. 6-8 at mu_eff [-]
    normal, contact, u_n, m_eff, slip_dir: n, C [m], approach speed [m/s], 1/(n.K(n+mu t)) [kg],
              t (None without friction)
    iterations  fixed-point evaluations of g (None with the closed form)
    """

    e: float
    adhered: bool
    duration: float
    impulse: Optional[np.ndarray]
    body1: RigidBody
    body2: RigidBody
    mu_eff: float
    k: float
    normal: np.ndarray
    contact: np.ndarray
    u_n: float
    m_eff: float
    slip_dir: Optional[np.ndarray] = None
    iterations: Optional[int] = None


def resolve_impact(body1: RigidBody, body2: RigidBody, c1, a1: float, c2, a2: float,
                   material: Material) -> Optional[Impact]:
    """Resolve the impact of sphere 1 (centre c1, radius a1, part of body1) on sphere 2 (of body2).

    Eqs. 1-8 with the friction cap of docs/model.md section 4; eq. 9 on adhesion (e == 0).
    Returns None when the spheres do not approach (u_n <= 0).
    """
    c1 = np.asarray(c1, dtype=float)
    c2 = np.asarray(c2, dtype=float)
    a1, a2 = float(a1), float(a2)
    if not (a1 > 0 and a2 > 0):
        raise ValueError(f"resolve_impact: radii must be > 0 (m), got {a1!r}, {a2!r}")
    d = c2 - c1
    dist = math.sqrt(float(d @ d))
    if not dist > 0:
        raise ValueError("resolve_impact: coincident sphere centres, the normal is undefined")
    n = d / dist
    C = c1 + (a1 / (a1 + a2)) * d
    R1 = C - body1.com
    R2 = C - body2.com
    u = (body1.velocity + cross(body1.omega, R1)) - (body2.velocity + cross(body2.omega, R2))
    u_n = float(u @ n)
    if not u_n > 0:
        return None

    I1inv = body1.inverse_inertia()
    I2inv = body2.inverse_inertia()
    S1, S2 = _skew(R1), _skew(R2)
    K = (1.0 / body1.mass + 1.0 / body2.mass) * np.eye(3) - S1 @ I1inv @ S1 - S2 @ I2inv @ S2

    a_min = min(a1, a2)
    phi = math.pi * a_min * a_min
    k_per_mass = u_n * u_n / (2.0 * material.H * phi * material.zeta * a_min)  # k = this * m_eff
    Knn = float(n @ K @ n)

    t = None
    mu_eff = 0.0
    if material.mu > 0:
        u_t = u - u_n * n
        ut_norm = math.sqrt(float(u_t @ u_t))
        if ut_norm > SLIP_EPS * math.sqrt(float(u @ u)):
            t = u_t / ut_norm

    if t is None:
        m_eff = 1.0 / Knn
        k = k_per_mass * m_eff
        e, iters = _solve_e(k, material)
    else:
        Knt = float(n @ K @ t)
        Ktn = float(t @ K @ n)
        Ktt = float(t @ K @ t)
        slip0 = float(t @ u)

        def at(mu):
            """(m_eff, k, e, iterations, P_n, slip after) for friction coefficient mu, or None
            when n.K(n + mu t) <= 0 (rigid-body Painleve inconsistency: no impulse opposes u_n)."""
            denom = Knn + mu * Knt
            if not denom > 0:
                return None
            m = 1.0 / denom
            kk = k_per_mass * m
            ee, it = _solve_e(kk, material)
            Pn = -(1.0 + ee) * u_n * m
            return m, kk, ee, it, Pn, slip0 + Pn * (Ktn + mu * Ktt)

        mu = float(material.mu)
        full = at(mu)
        # Without the cap the paper's equations have no solution when denom <= 0; the cap is then
        # applied to this impact (the slip would reverse without bound as denom -> 0+).
        if full is not None and (not material.friction_cap or full[5] >= 0):
            mu_eff = mu
        else:
            decoupled = (abs(Knt) <= DECOUPLED_EPS * math.sqrt(Knn * Ktt)
                         and abs(Ktn) <= DECOUPLED_EPS * math.sqrt(Knn * Ktt))
            if decoupled and full is not None:
                # e and P_n do not depend on mu: slip(mu) is linear, zero at mu*.
                Pn = full[4]
                mu_eff = min(max((slip0 + Pn * Ktn) / (-Pn * Ktt), 0.0), mu)
            else:
                zero = at(0.0)
                if zero[5] <= 0:
                    mu_eff = 0.0
                else:
                    # Bisection to adjacent doubles; keep the end whose slip is >= 0.
                    lo, hi = 0.0, mu
                    while True:
                        mid = 0.5 * (lo + hi)
                        if not lo < mid < hi:
                            break
                        s = at(mid)
                        if s is None or s[5] < 0:
                            hi = mid
                        else:
                            lo = mid
                    mu_eff = lo
        m_eff, k, e, iters, _, _ = full if (full is not None and mu_eff == mu) else at(mu_eff)

    duration = 2.0 * material.zeta * a_min / ((1.0 + e) * u_n)

    if e == 0.0:
        merged = merge_bodies(body1, body2)
        return Impact(e=0.0, adhered=True, duration=duration, impulse=None, body1=merged,
                      body2=merged, mu_eff=mu_eff, k=k, normal=n, contact=C, u_n=u_n,
                      m_eff=m_eff, slip_dir=t, iterations=iters)

    direction = n if t is None else n + mu_eff * t
    P = -(1.0 + e) * u_n * m_eff * direction
    new1 = body1.copy(velocity=body1.velocity + P / body1.mass,
                      omega=body1.omega + I1inv @ cross(R1, P))
    new2 = body2.copy(velocity=body2.velocity - P / body2.mass,
                      omega=body2.omega - I2inv @ cross(R2, P))
    return Impact(e=e, adhered=False, duration=duration, impulse=P, body1=new1, body2=new2,
                  mu_eff=mu_eff, k=k, normal=n, contact=C, u_n=u_n, m_eff=m_eff, slip_dir=t,
                  iterations=iters)


# --------------------------------------------------------------------------------------------
# Closed-form thresholds (docs/model.md section 7): equal spheres of density rho, head-on.
# --------------------------------------------------------------------------------------------

def v_min(material: Material) -> float:
    """Two equal spheres head-on, each at V, bond iff V >= V_min = sqrt(3 zeta H A_f/(4 rho)) [m/s]."""
    return math.sqrt(3.0 * material.zeta * material.H * material.A_f / (4.0 * material.rho))


def v_min_wall(material: Material) -> float:
    """A sphere hitting a wall at V bonds iff V >= V'_min = sqrt(3 zeta H A_f/(2 rho)) = sqrt(2) V_min."""
    return math.sqrt(3.0 * material.zeta * material.H * material.A_f / (2.0 * material.rho))


def v_stick(N: int, material: Material) -> float:
    """A sphere and a straight N-chain meeting head-on along its axis, both at V, bond iff
    V >= V_stick = sqrt((N+1)/(2N)) V_min [m/s] (paper section 6)."""
    return math.sqrt((N + 1) / (2.0 * N)) * v_min(material)


def v_break(N: int, material: Material) -> float:
    """The model's debonding speed of the chain's end sphere after the sphere stuck:
    V_break = sqrt((N+1) Q_h / 4) V_min, Q_h = sigma_u/H [m/s] (docs/model.md section 7).
    Valid where V_break >= V_stick (N >= 2/Q_h); below that the break happens in rebound."""
    return math.sqrt((N + 1) * material.Q_h / 4.0) * v_min(material)


def v_break_paper(N: int, material: Material) -> float:
    """The paper's printed V_break = sqrt((N+1)/4) Q_h V_min [m/s], with Q_h outside the root.
    Kept for comparison only: the model's equations give v_break()."""
    return math.sqrt((N + 1) / 4.0) * material.Q_h * v_min(material)


# --------------------------------------------------------------------------------------------
# Fixed-point benchmark table
# --------------------------------------------------------------------------------------------

FIXED_POINT_K = (0.001, 0.01, 0.03, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.59, 0.6, 0.8)
FIXED_POINT_TOLS = (0.1, 0.01, 1e-4)


def fixed_point_table(material: Optional[Material] = None, k_values=FIXED_POINT_K,
                      tols=FIXED_POINT_TOLS, relaxations=(1.0, 0.5, None)):
    """Rows (k, e_exact, relax, tol, e_fp, iterations, converged, |error|) for the benchmark.
    relax None means material.fixed_point_relaxation."""
    material = Material() if material is None else material
    rows = []
    for k in k_values:
        e_exact = restitution(k, material)
        for relax in relaxations:
            w = material.fixed_point_relaxation if relax is None else relax
            for tol in tols:
                e, it, ok = _fixed_point(k, material, tol, w, material.fixed_point_max_iter)
                rows.append((k, e_exact, w, tol, e, it, ok, abs(e - e_exact)))
    return rows


def format_fixed_point_table(rows) -> str:
    """Markdown: one line per (k, omega); per tol the iterations (* = hit the cap) and |error|."""
    tols = sorted({r[3] for r in rows}, reverse=True)
    head = "| k | e exact | omega | " + " | ".join(f"tol {t:g}: iters, abs err" for t in tols) + " |"
    sep = "|" + "---|" * (3 + len(tols))
    lines = [head, sep]
    keyed = {}
    for r in rows:
        keyed.setdefault((r[0], r[2]), {})[r[3]] = r
    for (k, w), by_tol in keyed.items():
        cells = []
        for t in tols:
            r = by_tol[t]
            cells.append(f"{r[5]}{'' if r[6] else '*'}, {r[7]:.2e}")
        lines.append(f"| {k:g} | {by_tol[tols[0]][1]:.6f} | {w:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _main(argv=None):
    p = argparse.ArgumentParser(prog="python -m lammps_agglom.impact",
                                description="Physics-core diagnostics (pure numpy).")
    p.add_argument("--fixed-point-table", action="store_true",
                   help="print the fixed-point vs closed-form restitution table (markdown)")
    p.add_argument("--thresholds", action="store_true",
                   help="print V_min, V'_min, V_stick(N), V_break(N) for the default material")
    args = p.parse_args(argv)
    m = Material()
    if args.fixed_point_table:
        print(f"Material defaults (A_o={m.A_o}, A_f={m.A_f}), start e=1, "
              f"max_iter={m.fixed_point_max_iter}; '*' = not converged within max_iter.\n")
        print(format_fixed_point_table(fixed_point_table(m)))
    if args.thresholds:
        print(f"V_min = {v_min(m):.9g} m/s, V'_min = {v_min_wall(m):.9g} m/s, Q_h = {m.Q_h:g}")
        print("| N | V_stick | V_break (model) | V_break (paper, printed) |")
        print("|---|---|---|---|")
        for N in range(1, 17):
            print(f"| {N} | {v_stick(N, m):.6f} | {v_break(N, m):.6f} | {v_break_paper(N, m):.6f} |")
    if not (args.fixed_point_table or args.thresholds):
        p.print_help()


if __name__ == "__main__":
    _main()
