"""The paper's representative volume (section 6, docs/model.md section 8): pure numpy/numba.

Builds the scene from the user's parameters (validated), packs the spheres randomly without
overlap, and gives every sphere a speed of exactly V_o with zero total momentum.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .engine.jit import kernel

from .options import OptionError
from .options import default as _default
from .options import specs as _specs

# An invalid scene parameter; the message names it and the fix (one class for every option).
SceneError = OptionError


@dataclass
class Scene:
    """Scene parameters in SI units; Q_o, Q_h, Q_v, Q_k dimensionless (paper section 6).
    Defaults and valid ranges are lammps_agglom.options.RunOptions' (field -> -var name)."""
    Q_o: float = _default("Qo")
    Q_h: float = _default("Qh")
    N_s: int = _default("Ns")
    Q_v: float = _default("Qv")
    L: float = _default("L")
    mu: float = _default("mu")
    seed: int = _default("seed")
    Q_k: float = _default("Qk")
    dt_factor: float = _default("dt_factor")
    H: float = _default("H")
    A_o: float = _default("Ao")
    A_f: float = _default("Af")
    zeta: float = _default("zeta")
    rho: float = _default("rho")
    radius_ratio: float = _default("radius_ratio")  # largest / smallest radius; 1 = the paper
    derived: dict = field(default_factory=dict)

    def validate(self):
        """RunOptions' validation (the one there is) of these fields as the -vars they are:
        OptionError (SceneError) with the -var's message."""
        from .options import RunOptions
        values = {}
        for spec in _specs().values():
            if spec.scene_field:
                # as given: RunOptions checks each number as its option's type (as_kind)
                values[spec.name] = getattr(self, spec.scene_field)
        RunOptions(**values)
        self.N_s = int(self.N_s)
        self.seed = int(self.seed)
        return self

    def derive(self, validate=True):
        """r, V'_min, V_o, dt, d_o (paper section 6). validate=False: the fields come from a
        RunOptions, which has checked them (scene_of)."""
        if validate:
            self.validate()
        self._check_scales()
        v_min_wall = math.sqrt(3 * self.zeta * self.H * self.A_f / (2 * self.rho))
        # equal volume fraction: mean of r^3 sets the radius scale for polydisperse scenes
        r = (3 * self.Q_v * self.L ** 3 / (4 * math.pi * self.N_s)) ** (1 / 3)
        V_o = self.Q_o * v_min_wall
        d_o = self.L / (self.N_s * self.Q_v) ** (1 / 3)
        dt = self.dt_factor * r / V_o
        if 4.5 * r * self.radius_ratio ** (2 / 3) > self.L / 2:
            if self.radius_ratio != 1:
                raise SceneError(
                    f"-var radius_ratio {self.radius_ratio!r} is invalid with -var L {self.L!r} "
                    f"and -var Ns {self.N_s!r}: the largest radius r * radius_ratio^(2/3) = "
                    f"{r * self.radius_ratio ** (2 / 3):.3g} m must be below L/9 = "
                    f"{self.L / 9:.3g} m, i.e. radius_ratio <= "
                    f"{(self.L / (9 * r)) ** 1.5:.3g} here; lower radius_ratio, or raise L or Ns")
            raise SceneError(self._box_too_narrow())
        self.derived = dict(r=r, V_o=V_o, v_min_wall=v_min_wall, d_o=d_o, dt=dt,
                            T_per_step=dt * V_o / d_o, sigma_u=self.Q_h * self.H)
        return self.derived

    def _box_too_narrow(self):
        """The box is narrower than 9 radii: L/r = (4 pi Ns / (3 Qv))^(1/3) depends on Ns and
        Qv alone (L scales r with it), so the fix is more spheres or a lower fraction."""
        ratio = (4 * math.pi * self.N_s / (3 * self.Q_v)) ** (1 / 3)
        per = 9 ** 3 * 3 / (4 * math.pi)  # Ns / Qv at L/r = 9
        n_min = max(2, math.ceil(per * self.Q_v))
        while (4 * math.pi * n_min / (3 * self.Q_v)) ** (1 / 3) < 9:
            n_min += 1
        return (f"-var Ns {self.N_s} is too few for -var Qv {self.Q_v!r}: the box must be wider "
                f"than 9 sphere radii, and L/r = (4 pi Ns / (3 Qv))^(1/3) = {ratio:.3g} here "
                f"whatever L is; give -var Ns {n_min} or more, or -var Qv "
                f"{_down(self.N_s / per)} or less")

    def _check_scales(self):
        """Every scale the run computes with lies in SCALE_RANGE, or the one line naming the
        quantity and the option that most likely put it there (SceneError). Before derive
        divides by any of them: an underflow to 0 would be a ZeroDivisionError there."""
        ratio, rho, n = self.radius_ratio, self.rho, self.N_s
        size, speed = ("L", "Ns", "Qv", "radius_ratio"), ("Qo", "H", "zeta", "Af", "rho")

        def r(k):  # the mean-cube radius; the bounds of the smallest and the largest (k -1, 1)
            return (3 * self.Q_v * self.L ** 3 / (4 * math.pi * n)) ** (1 / 3) * \
                (1 / ratio if k < 0 else ratio ** (2 / 3) if k > 0 else 1.0)

        def v():
            return self.Q_o * math.sqrt(3 * self.zeta * self.H * self.A_f / (2 * rho))

        def m(k):
            return rho * 4 / 3 * math.pi * r(k) ** 3

        scales = [
            ("the box side L", "m", lambda k: self.L, ("L",)),
            ("the sphere radius r", "m", r, size),
            ("the spacing d_o = L / (Ns Qv)^(1/3)", "m",
             lambda k: self.L / (n * self.Q_v) ** (1 / 3), size),
            ("the speed V_o = Qo V'_min", "m/s", lambda k: v(), speed),
            ("the time step dt = dt_factor r / V_o", "s",
             lambda k: self.dt_factor * r(0) / v(), ("dt_factor",) + size + speed),
            ("a sphere's mass", "kg", m, ("rho",) + size),
            ("a sphere's moment of inertia 0.4 m r^2", "kg m^2",
             lambda k: 0.4 * m(k) * r(k) ** 2, ("rho",) + size),
            ("a sphere's kinetic energy 0.5 m V_o^2", "J",
             lambda k: 0.5 * m(k) * v() ** 2, ("rho",) + size + speed),
            ("the total kinetic energy 0.5 Ns m V_o^2", "J",
             lambda k: 0.5 * n * m(k) * v() ** 2, ("Ns", "rho") + size + speed),
            ("a sphere's angular momentum scale m r V_o", "kg m^2/s",
             lambda k: m(k) * r(k) * v(), ("rho",) + size + speed)]
        lo, hi = SCALE_RANGE
        for what, unit, value_of, deps in scales:
            for k in (-1, 1):
                try:
                    q = value_of(k)
                except (OverflowError, ZeroDivisionError):
                    q = math.inf
                if lo <= q <= hi:
                    continue
                name, value, dflt = likely_option(self, deps)
                raise SceneError(
                    f"-var {name} {value!r} is too extreme: it makes {what} = {q:.3g} {unit}, "
                    f"outside {lo:g} to {hi:g} (SI units), the range in which the run's "
                    f"products of scales stay finite in double precision; give -var {name} "
                    f"nearer its default {_fmt_default(dflt)}")


# The range every derived scale of a run must lie in (SI units): a double then carries the
# products of up to three of them (a mass times a speed squared, a moment of inertia times an
# angular velocity squared) without overflow or underflow. Physical scenes lie far inside it
# (r ~ 1e-4 m, m ~ 1e-8 kg, I ~ 1e-17 kg m^2).
SCALE_RANGE = (1e-100, 1e100)


def likely_option(scene, names):
    """(-var name, value, default) of the option among `names` furthest from its default
    (decades, by the Scene field each sets); the first name if none was changed."""
    best, far = None, -1.0
    for name in names:
        spec = _specs()[name]
        value = getattr(scene, spec.scene_field)
        try:
            d = abs(math.log10(abs(value) / abs(spec.default))) if value != spec.default else 0.0
        except (ValueError, ZeroDivisionError, OverflowError):
            d = math.inf
        if d > far:
            best, far = (name, value, spec.default), d
    return best


def _fmt_default(v):
    return f"{v:g}" if isinstance(v, float) else str(v)


def _down(x):
    """x rounded down to 3 significant digits (a bound that is still inside)."""
    if x <= 0:
        return 0.0
    m = 10.0 ** (math.floor(math.log10(x)) - 2)
    return float(f"{math.floor(x / m) * m:.3g}")


def radii(scene: Scene, rng):
    """Sphere radii, m: all r, or log-uniform in [r_s, ratio r_s] with the same total volume."""
    r = scene.derived["r"]
    if scene.radius_ratio == 1.0:
        return np.full(scene.N_s, r)
    a = np.exp(rng.uniform(0.0, math.log(scene.radius_ratio), scene.N_s))
    a *= r / np.mean(a ** 3) ** (1 / 3)
    return a


# The packing grid has at most GRID_CELLS_PER_SPHERE cells a sphere: its memory follows N_s,
# not the box volume (a dilute scene, -var Qv 1e-5, would otherwise ask for a grid of
# (L / 2 a_max)^3 cells, 10^8 at N_s = 1000). A coarser grid gives the same packing: a cell
# is never narrower than 2 a_max, so the 27 cells around a point hold every sphere that can
# touch it, and the overlap test is exact whatever the cells.
GRID_CELLS_PER_SPHERE = 4


def grid_cells(n, L, rmax):
    """Cells per side of the packing grid of n spheres of largest radius rmax in a box L."""
    return max(1, min(int(L / (2.0 * rmax)), int((GRID_CELLS_PER_SPHERE * n) ** (1 / 3))))


@kernel
def _pack(rad, L, ncell, seed_u, max_tries):
    """Random sequential addition in a periodic cube with a cell grid (ncell per side, cells
    of side >= 2 a_max, each a linked list of its spheres); largest first. Returns
    (positions, number placed)."""
    n = rad.shape[0]
    h = L / ncell
    head = np.full((ncell, ncell, ncell), -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    pos = np.zeros((n, 3))
    ci = np.empty(3, dtype=np.int64)
    np.random.seed(seed_u)
    for i in range(n):
        placed = False
        for _ in range(max_tries):
            p = np.random.random(3) * L
            for r in range(3):
                ci[r] = min(int(p[r] / h), ncell - 1)
            ok = True
            for dx in range(-1, 2):
                for dy in range(-1, 2):
                    for dz in range(-1, 2):
                        cx = (ci[0] + dx) % ncell
                        cy = (ci[1] + dy) % ncell
                        cz = (ci[2] + dz) % ncell
                        j = head[cx, cy, cz]
                        while j >= 0:
                            d2 = 0.0
                            for r in range(3):
                                d = p[r] - pos[j, r]
                                d -= L * np.floor(d / L + 0.5)
                                d2 += d * d
                            if d2 < (rad[i] + rad[j]) ** 2:
                                ok = False
                                break
                            j = nxt[j]
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[i] = p
                nxt[i] = head[ci[0], ci[1], ci[2]]
                head[ci[0], ci[1], ci[2]] = i
                placed = True
                break
        if not placed:
            return pos, i
    return pos, n


@kernel
def _relax(pos, rad, L, placed, seed_u, max_sweeps):
    """Finish a packing that random sequential addition could not: put spheres placed..n-1
    at random points, then push every overlapping pair apart along its line of centres
    (half the overlap each, plus a margin), sweep after sweep, until no pair overlaps.
    Returns True on success. Used only above the density RSA reaches (about 0.3)."""
    n = rad.shape[0]
    np.random.seed(seed_u)
    for i in range(placed, n):
        for r in range(3):
            pos[i, r] = np.random.random() * L
    rmax = rad.max()
    ncell = max(1, int(L / (2.0 * rmax)))
    h = L / ncell
    head = np.empty(ncell * ncell * ncell, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    cell = np.empty((n, 3), dtype=np.int64)
    disp = np.zeros((n, 3))
    d = np.empty(3)
    for sweep in range(max_sweeps):
        head[:] = -1
        for i in range(n):
            for r in range(3):
                cell[i, r] = min(int(pos[i, r] / h), ncell - 1)
            c = (cell[i, 0] * ncell + cell[i, 1]) * ncell + cell[i, 2]
            nxt[i] = head[c]
            head[c] = i
        disp[:] = 0.0
        overlaps = 0
        for i in range(n):
            for dx in range(-1, 2):
                for dy in range(-1, 2):
                    for dz in range(-1, 2):
                        if ncell < 3 and (dx != 0 or dy != 0 or dz != 0):
                            continue  # a small grid: every sphere is in the one cell walk below
                        cx = (cell[i, 0] + dx) % ncell
                        cy = (cell[i, 1] + dy) % ncell
                        cz = (cell[i, 2] + dz) % ncell
                        j = head[(cx * ncell + cy) * ncell + cz] if ncell >= 3 else -2
                        while j != -1:
                            if j == -2:  # ncell < 3: test against all spheres
                                for k in range(n):
                                    if k != i:
                                        overlaps += _push(pos, rad, L, i, k, d, disp)
                                break
                            if j != i:
                                overlaps += _push(pos, rad, L, i, j, d, disp)
                            j = nxt[j]
        if overlaps == 0:
            return True
        for i in range(n):
            for r in range(3):
                pos[i, r] = (pos[i, r] + disp[i, r]) % L
    return False


@kernel
def _push(pos, rad, L, i, j, d, disp):
    """Half of the overlap of spheres i and j (plus 1e-6 of their radii) as a move of i."""
    d2 = 0.0
    for r in range(3):
        d[r] = pos[i, r] - pos[j, r]
        d[r] -= L * np.floor(d[r] / L + 0.5)
        d2 += d[r] * d[r]
    s = rad[i] + rad[j]
    if d2 >= s * s:
        return 0
    dist = np.sqrt(d2)
    if dist == 0.0:
        d[0] = 1.0
        dist = 1.0
    f = 0.5 * (s - dist + 1e-6 * s) / dist
    for r in range(3):
        disp[i, r] += f * d[r]
    return 1


def pack(scene: Scene, rad, rng, max_tries=20000, max_sweeps=20000):
    """Non-overlapping random positions (m) in [0, L)^3, reproducible by seed: random
    sequential addition, finished by overlap relaxation where RSA stalls (Q_v above ~0.3)."""
    order = np.argsort(-rad, kind="stable")
    ncell = grid_cells(len(rad), scene.L, float(rad.max()))
    pos, placed = _pack(rad[order], scene.L, ncell, int(rng.integers(2 ** 31 - 1)), max_tries)
    if placed < len(rad) and not _relax(pos, rad[order], scene.L, placed,
                                        int(rng.integers(2 ** 31 - 1)), max_sweeps):
        raise SceneError(f"-var Qv {scene.Q_v} could not be packed: random packing placed only "
                         f"{placed} of {len(rad)} spheres and relaxation did not remove the "
                         "overlaps; lower Qv")
    out = np.empty_like(pos)
    out[order] = pos
    return out


def velocities(n, V_o, rng):
    """Speeds exactly V_o (m/s), random directions, zero total momentum for equal masses:
    opposite pairs, and for odd n one triangle of three velocities 120 degrees apart."""
    def unit(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    v = np.empty((n, 3))
    npairs = n // 2 if n % 2 == 0 else (n - 3) // 2
    u = unit(npairs) * V_o
    v[0:2 * npairs:2] = u
    v[1:2 * npairs:2] = -u
    if n % 2 == 1:
        a, b = unit(2)
        b = b - a * np.dot(a, b)
        b /= np.linalg.norm(b)
        for k, ang in enumerate((0.0, 2 * math.pi / 3, 4 * math.pi / 3)):
            v[2 * npairs + k] = V_o * (math.cos(ang) * a + math.sin(ang) * b)
    return v


def _close_polygon(m, rng):
    """Unit vectors u (k, 3), random in direction, with sum m_i u_i = 0 to round-off: the sides
    m_i u_i of a closed polygon. Needs k >= 3 and max(m) <= sum of the others.

    The sides are laid one after the other from the origin. Side j turns by an angle whose
    cosine is drawn uniformly from the range that keeps the remaining sides able to close the
    polygon (gap g to the origin in [max(0, 2 max(rest) - sum(rest)), sum(rest)], law of
    cosines), about an axis drawn uniformly; the last side runs back to the origin."""
    k = len(m)
    u = np.empty((k, 3))
    P = np.zeros(3)
    for j in range(k - 1):
        rest = m[j + 1:]
        lo, hi = max(0.0, 2.0 * rest.max() - rest.sum()), rest.sum()
        p = float(np.linalg.norm(P))
        d = rng.normal(size=3)
        if j == 0:
            w = d / np.linalg.norm(d)
        else:
            e = P / p
            g_lo, g_hi = max(lo, abs(p - m[j])), min(hi, p + m[j])
            # |P + m_j w|^2 = p^2 + m_j^2 + 2 p m_j c for c = cos(angle between w and P)
            c_lo, c_hi = ((g * g - p * p - m[j] * m[j]) / (2.0 * p * m[j]) for g in (g_lo, g_hi))
            c = min(1.0, max(-1.0, c_lo + (c_hi - c_lo) * rng.random()))
            f = d - e * np.dot(d, e)
            f /= np.linalg.norm(f)
            w = c * e + math.sqrt(max(0.0, 1.0 - c * c)) * f
            w /= np.linalg.norm(w)
        u[j] = w
        P = P + m[j] * w
    u[k - 1] = -P / np.linalg.norm(P)
    return u


def polydisperse_velocities(m, V_o, rng):
    """Velocities (m/s) of speed exactly V_o (to round-off) with sum m_i v_i = 0 for unequal
    masses m (pairs of opposite velocities need equal masses): the spheres, heaviest first,
    are cut into groups of at least three in which no mass exceeds the sum of the others
    (a group that cannot close takes the next lighter spheres; the lightest left over join the
    last group), and each group's velocities are V_o times the sides of a random closed
    polygon (_close_polygon). Reproducible by rng. Raises SceneError if the heaviest sphere
    outweighs all the others together (then no such velocities exist)."""
    order = np.argsort(-m, kind="stable")
    groups, cur = [], []
    for i in order:
        cur.append(i)
        mc = m[cur]
        if len(cur) >= 3 and mc.max() <= mc.sum() - mc.max():
            groups.append(cur)
            cur = []
    if cur:
        if not groups:
            raise SceneError("the heaviest sphere outweighs all the others together: spheres "
                             "of one speed V_o cannot have zero total momentum; raise Ns or "
                             "lower radius_ratio")
        groups[-1] += cur  # lighter than that group's heaviest: it still closes
    v = np.empty((len(m), 3))
    for g in groups:
        v[g] = V_o * _close_polygon(m[g], rng)
    return v


def generate(scene: Scene):
    """(positions, radii, velocities) of the scene, reproducible by scene.seed. Every speed
    is V_o and the total momentum is zero (to round-off): equal masses by opposite pairs
    (velocities), unequal ones by closed polygons (polydisperse_velocities)."""
    if not scene.derived:
        scene.derive()
    rng = np.random.default_rng(scene.seed)
    rad = radii(scene, rng)
    pos = pack(scene, rad, rng)
    if scene.radius_ratio == 1.0:
        vel = velocities(scene.N_s, scene.derived["V_o"], rng)
    else:
        vel = polydisperse_velocities(rad ** 3, scene.derived["V_o"], rng)
    return pos, rad, vel


def scene_of(opts):
    """The derived Scene of a RunOptions (the chain scene's derived box, count and speed
    included). The options are checked already; derive() adds the check that needs the
    radius (the largest sphere against L). Here rather than on RunOptions: scene.py compiles
    kernels (numba), which options.py does not load."""
    scene = Scene(**opts.scene_values())
    scene.derive(validate=False)
    return scene
