"""Tests of lammps_agglom.impact against docs/model.md sections 4 and 7 (pure numpy, no LAMMPS)."""
import math

import numpy as np
import pytest

from lammps_agglom.aggregates import body_from_spheres, random_contact_pair
from lammps_agglom.impact import (
    FIXED_POINT_K, Material, RigidBody, fixed_point_table, format_fixed_point_table, merge_bodies,
    resolve_impact, restitution, restitution_fixed_point, restitution_map, v_break, v_break_paper,
    v_min, v_min_wall, v_stick)

from helpers import A, bisect_threshold, chain_body


def sphere(centre, velocity, material, radius=A, omega=0.0):
    return body_from_spheres([centre], [radius], material.rho, velocity, omega)


# --------------------------------------------------------------------------------------------
# Material
# --------------------------------------------------------------------------------------------

def test_material_defaults_are_the_papers():
    m = Material()
    assert (m.H, m.A_o, m.A_f, m.zeta, m.mu, m.rho, m.tol_e) == (400e6, 0.1, 0.6, 4e-4, 0.3, 6000, 0.1)
    assert m.sigma_u == 200e6 and m.Q_h == 0.5
    assert m.restitution == "exact" and m.friction_cap is True
    assert Material(H=1e9).sigma_u == 0.5e9
    assert Material(sigma_u=math.inf).sigma_u == math.inf
    assert Material(sigma_u=0.0, mu=0.0, A_o=0.0).sigma_u == 0.0


@pytest.mark.parametrize("field, value, fragment", [
    ("H", -1.0, "Material.H = -1.0 is invalid: must be > 0"),
    ("H", 0.0, "Material.H = 0.0 is invalid"),
    ("H", math.nan, "Material.H = nan is invalid"),
    ("A_o", -0.1, "Material.A_o = -0.1 is invalid: must be >= 0"),
    ("A_o", 0.6, "Material.A_o = 0.6 is invalid: must satisfy 0 <= A_o < A_f = 0.6"),
    ("A_f", 0.0, "Material.A_f = 0.0 is invalid: must be in (0, 1]"),
    ("zeta", 0.0, "Material.zeta = 0.0 is invalid: must be > 0"),
    ("mu", -0.3, "Material.mu = -0.3 is invalid: must be >= 0"),
    ("sigma_u", -1.0, "Material.sigma_u = -1.0 is invalid: must be >= 0 (Pa)"),
    ("rho", -6000.0, "Material.rho = -6000.0 is invalid: must be > 0"),
    ("tol_e", 0.0, "Material.tol_e = 0.0 is invalid: must be in (0, 1)"),
    ("restitution", "newton", "Material.restitution = 'newton' is invalid: must be exact or fixed-point"),
    ("friction_cap", "yes", "Material.friction_cap = 'yes' is invalid"),
    ("fixed_point_relaxation", 1.5, "Material.fixed_point_relaxation = 1.5 is invalid"),
    ("fixed_point_max_iter", 0, "Material.fixed_point_max_iter = 0 is invalid"),
])
def test_material_rejects_non_physical_values(field, value, fragment):
    with pytest.raises(ValueError) as err:
        Material(**{field: value})
    assert fragment in str(err.value)
    # Mutation is validated too, and a rejected value leaves the field as it was.
    m = Material()
    old = getattr(m, field)
    with pytest.raises(ValueError):
        setattr(m, field, value)
    assert getattr(m, field) == old


def test_material_error_message_style_exact():
    with pytest.raises(ValueError, match=r"^Material\.H = -1\.0 is invalid: must be > 0 \(Pa\)$"):
        Material(H=-1.0)
    with pytest.raises(ValueError, match="A_f"):
        Material(A_o=0.5, A_f=0.4)


# --------------------------------------------------------------------------------------------
# Restitution in closed form
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mat", [Material(), Material(A_o=0.0, A_f=1.0), Material(A_o=0.59, A_f=0.6)])
def test_restitution_is_the_root_of_the_papers_equation(mat):
    ks = np.concatenate([np.linspace(0.0, mat.A_f, 301)[:-1], [mat.A_f * (1 - 1e-12)]])
    prev = 1.0 + 1e-15
    for k in ks:
        e = restitution(k, mat)
        assert 0.0 < e <= 1.0
        assert e <= prev  # harder impacts rebound less
        prev = e
        # e solves eq. 6-7: e = 1 - k(1+e)^2/(A_f - (A_f - A_o) e), with e > 0
        assert abs(restitution_map(e, k, mat) - e) <= 1e-14
        # and it is the root of the quadratic that lies in (0, 1] (numpy's companion matrix)
        coeffs = [k - mat.A_f + mat.A_o, 2 * mat.A_f - mat.A_o + 2 * k, k - mat.A_f]
        roots = np.roots(coeffs) if coeffs[0] != 0 else np.array([-coeffs[2] / coeffs[1]])
        inside = [r.real for r in roots if abs(r.imag) < 1e-12 and 0 < r.real <= 1 + 1e-12]
        if k > 0:  # at k = 0, A_o = 0 the root e = 1 is double
            assert len(inside) == 1
        assert max(abs(r - e) for r in inside) <= 1e-12
    assert restitution(0.0, mat) == 1.0
    for k in (mat.A_f, mat.A_f * (1 + 1e-15), 2 * mat.A_f, 1e6):
        assert restitution(k, mat) == 0.0


def test_restitution_where_the_quadratic_is_linear():
    m = Material()
    k_lin = m.A_f - m.A_o  # leading coefficient zero: (2A_f - A_o + 2k) e + (k - A_f) = 0
    e_lin = (m.A_f - k_lin) / (2 * m.A_f - m.A_o + 2 * k_lin)
    assert restitution(k_lin, m) == pytest.approx(e_lin, rel=1e-15)
    de_dk = (restitution(k_lin + 1e-6, m) - restitution(k_lin - 1e-6, m)) / 2e-6
    for d in (1e-8, 1e-10, 1e-12, 1e-14, 1e-16):
        for kk in (k_lin - d, k_lin + d):
            # smooth through a = 0: no blow-up from dividing by the tiny leading coefficient
            assert abs(restitution(kk, m) - (e_lin + de_dk * (kk - k_lin))) <= 1e-13


def test_restitution_rejects_negative_k():
    with pytest.raises(ValueError):
        restitution(-1e-3, Material())


# --------------------------------------------------------------------------------------------
# Closed-form thresholds (docs/model.md section 7) by bisection through resolve_impact
# --------------------------------------------------------------------------------------------

MATERIALS = [Material(), Material(H=1.1e9, A_o=0.05, A_f=0.45, zeta=1e-3, rho=2500.0, mu=0.0)]


@pytest.mark.parametrize("mat", MATERIALS)
def test_v_min_two_equal_spheres_head_on(mat):
    assert v_min(mat) == pytest.approx(math.sqrt(3 * mat.zeta * mat.H * mat.A_f / (4 * mat.rho)), rel=1e-15)
    if mat == Material():
        assert v_min(mat) == pytest.approx(math.sqrt(12.0), rel=1e-15)  # 3.4641 m/s

    def sticks(V):
        imp = resolve_impact(sphere([0, 0, 0], [V, 0, 0], mat), sphere([2 * A, 0, 0], [-V, 0, 0], mat),
                             [0, 0, 0], A, [2 * A, 0, 0], A, mat)
        return imp.adhered

    V = bisect_threshold(sticks, 1e-3, 1e3)
    assert V == pytest.approx(v_min(mat), rel=1e-9)


@pytest.mark.parametrize("mat", MATERIALS)
def test_v_min_wall(mat):
    assert v_min_wall(mat) == pytest.approx(math.sqrt(2.0) * v_min(mat), rel=1e-15)
    assert v_min_wall(Material()) == pytest.approx(4.898979, rel=1e-6)
    huge = 1e30
    wall = RigidBody(huge, huge * np.eye(3), [2 * A, 0, 0], [0, 0, 0], [0, 0, 0])

    def sticks(V):
        imp = resolve_impact(sphere([0, 0, 0], [V, 0, 0], mat), wall, [0, 0, 0], A, [2 * A, 0, 0], A, mat)
        return imp.adhered

    V = bisect_threshold(sticks, 1e-3, 1e3)
    assert V == pytest.approx(v_min_wall(mat), rel=1e-9)


def test_v_stick_chain_of_1_to_64():
    mat = Material()
    for N in range(1, 65):
        def sticks(V):
            chain = chain_body(N, 2 * A, [-V, 0, 0], mat)
            imp = resolve_impact(sphere([0, 0, 0], [V, 0, 0], mat), chain, [0, 0, 0], A,
                                 [2 * A, 0, 0], A, mat)
            return imp.adhered

        V = bisect_threshold(sticks, 1e-3, 1e3)
        assert V == pytest.approx(v_stick(N, mat), rel=1e-9), N
        assert v_stick(N, mat) == pytest.approx(math.sqrt((N + 1) / (2 * N)) * v_min(mat), rel=1e-15)
    assert v_stick(1, mat) == pytest.approx(v_min(mat), rel=1e-15)


def test_v_break_model_versus_paper_print():
    for Q_h in (0.25, 0.5, 2.0):
        m = Material(sigma_u=Q_h * 400e6)
        for N in (2, 4, 16):
            assert v_break(N, m) == pytest.approx(math.sqrt((N + 1) * Q_h / 4) * v_min(m), rel=1e-15)
            assert v_break_paper(N, m) == pytest.approx(math.sqrt((N + 1) / 4) * Q_h * v_min(m), rel=1e-15)
            assert abs(v_break_paper(N, m) / v_break(N, m) - math.sqrt(Q_h)) < 1e-15
    # critical size N' = 2/Q_h where V_break = V_stick (4 at Q_h = 1/2)
    m = Material()
    assert v_break(4, m) == pytest.approx(v_stick(4, m), rel=1e-15)
    assert Material(sigma_u=math.inf).Q_h == math.inf and v_break(3, Material(sigma_u=math.inf)) == math.inf


# --------------------------------------------------------------------------------------------
# Single impacts with known answers
# --------------------------------------------------------------------------------------------

def test_head_on_equal_spheres_rebound():
    m = Material()
    V = 0.5 * v_min(m)
    imp = resolve_impact(sphere([0, 0, 0], [V, 0, 0], m), sphere([2 * A, 0, 0], [-V, 0, 0], m),
                         [0, 0, 0], A, [2 * A, 0, 0], A, m)
    mass = 4 / 3 * math.pi * A ** 3 * m.rho
    k = (2 * V) ** 2 * (mass / 2) / (2 * m.H * math.pi * A ** 2 * m.zeta * A)
    assert imp.k == pytest.approx(k, rel=1e-14) and imp.e == pytest.approx(restitution(k, m), rel=1e-14)
    assert not imp.adhered and imp.mu_eff == 0.0
    assert imp.duration == pytest.approx(2 * m.zeta * A / ((1 + imp.e) * 2 * V), rel=1e-14)
    np.testing.assert_allclose(imp.body1.velocity, [-imp.e * V, 0, 0], rtol=0, atol=1e-14 * V)
    np.testing.assert_allclose(imp.body2.velocity, [imp.e * V, 0, 0], rtol=0, atol=1e-14 * V)
    # separating: no impact
    assert resolve_impact(sphere([0, 0, 0], [-V, 0, 0], m), sphere([2 * A, 0, 0], [V, 0, 0], m),
                          [0, 0, 0], A, [2 * A, 0, 0], A, m) is None


def test_oblique_sphere_on_wall_friction_and_cap():
    """A sphere without spin hits a wall obliquely. Small mu: Coulomb impulse mu |P_n| along -t.
    Large mu: the cap stops the contact point slipping, the classic v_t' = 5/7 v_t."""
    huge = 1e30
    wall = RigidBody(huge, huge * np.eye(3), [2 * A, 0, 0], [0, 0, 0], [0, 0, 0])
    vn, vt = 2.0, 3.0
    for mu, capped in ((0.05, False), (10.0, True)):
        m = Material(mu=mu)
        imp = resolve_impact(sphere([0, 0, 0], [vn, vt, 0], m), wall, [0, 0, 0], A, [2 * A, 0, 0], A, m)
        assert not imp.adhered
        v, w = imp.body1.velocity, imp.body1.omega
        assert v[0] == pytest.approx(-imp.e * vn, rel=1e-12)
        if capped:
            assert 0 < imp.mu_eff < mu
            assert v[1] == pytest.approx(5 / 7 * vt, rel=1e-12)
            slip = v[1] + np.cross(w, [A, 0, 0])[1]
            assert abs(slip) <= 1e-12 * vt
        else:
            assert imp.mu_eff == mu
            assert v[1] == pytest.approx(vt - mu * (1 + imp.e) * vn, rel=1e-12)
        np.testing.assert_allclose(imp.body2.velocity, 0, atol=1e-20)


def test_mu_zero_and_cap_off():
    m0 = Material(mu=0.0)
    b1 = sphere([0, 0, 0], [2.0, 3.0, 0], m0)
    b2 = sphere([2 * A, 0, 0], [0, 0, 0], m0)
    imp = resolve_impact(b1, b2, [0, 0, 0], A, [2 * A, 0, 0], A, m0)
    assert imp.mu_eff == 0.0 and imp.slip_dir is None
    assert imp.body1.velocity[1] == 3.0 and np.all(imp.body1.omega == 0)
    # cap off: the full mu even where it reverses the slip
    m = Material(mu=10.0, friction_cap=False)
    imp = resolve_impact(b1, b2, [0, 0, 0], A, [2 * A, 0, 0], A, m)
    assert imp.mu_eff == 10.0


def _collision_matrix(b, C):
    R = C - b.com
    S = np.array([[0, -R[2], R[1]], [R[2], 0, -R[0]], [-R[1], R[0], 0]])
    return np.eye(3) / b.mass - S @ np.linalg.inv(b.inertia) @ S


@pytest.mark.parametrize("vy", [1.0, -1.0])
def test_chain_on_wall_cap_and_painleve(vy):
    """A straight 8-chain hits a wall end-on at 30 degrees, mu = 2. vy = -1: n.K(n + mu t) < 0
    (the rigid-body Painleve case: no impulse of that direction can stop the approach); the
    uncapped option then falls back to the cap. vy = +1: the uncapped impulse gains kinetic
    energy (docs/model.md: 'without the cap ... can gain energy'); the cap prevents it."""
    N, th = 8, math.radians(150)
    axis = np.array([math.cos(th), math.sin(th), 0.0])
    huge = 1e30
    wall = RigidBody(huge, huge * np.eye(3), [2 * A, 0, 0], [0, 0, 0], [0, 0, 0])
    out = {}
    for cap in (True, False):
        m = Material(mu=2.0, friction_cap=cap)
        b1 = body_from_spheres([k * 2 * A * axis for k in range(N)], np.full(N, A), m.rho, [1.0, vy, 0])
        imp = resolve_impact(b1, wall, [0, 0, 0], A, [2 * A, 0, 0], A, m)
        K = _collision_matrix(b1, imp.contact)
        denom = imp.normal @ K @ (imp.normal + m.mu * imp.slip_dir)
        slip = imp.body1.velocity_at(imp.contact) @ imp.slip_dir
        out[cap] = (imp, denom, slip, imp.body1.kinetic_energy() / b1.kinetic_energy())
    (ic, dc, sc, kc), (iu, du, su, ku) = out[True], out[False]
    assert kc < 1 and (ic.mu_eff == 0 or abs(sc) <= 1e-12)
    if vy < 0:
        assert du < 0
        assert iu.mu_eff == ic.mu_eff and 0 < iu.mu_eff < 2.0 and abs(su) <= 1e-12 and ku < 1
    else:
        assert du > 0 and iu.mu_eff == 2.0 and su < 0 and ku > 1.1
        assert ic.mu_eff == 0.0  # even mu = 0 reverses the slip here: s(0) <= 0


def test_adhesion_is_eq_9():
    m = Material()
    b1 = body_from_spheres([[0, 0, 0], [0, 2 * A, 0]], [A, A], m.rho, [4.0, 0.5, 0], [1e3, -2e4, 5e3])
    b2 = body_from_spheres([[2 * A, 0, 0]], [0.8 * A], m.rho, [-4.0, 0, 1.0], [0, 0, 3e4])
    c2 = [A + 0.8 * A, 0, 0]
    b2 = RigidBody(b2.mass, b2.inertia, c2, b2.velocity, b2.omega)
    imp = resolve_impact(b1, b2, [0, 0, 0], A, c2, 0.8 * A, m)
    assert imp.adhered and imp.e == 0.0 and imp.impulse is None and imp.body1 is imp.body2
    merged = imp.body1
    ref = body_from_spheres([[0, 0, 0], [0, 2 * A, 0], c2], [A, A, 0.8 * A], m.rho)
    assert merged.mass == pytest.approx(ref.mass, rel=1e-15)
    np.testing.assert_allclose(merged.com, ref.com, rtol=0, atol=1e-15 * A)
    np.testing.assert_allclose(merged.inertia, ref.inertia, rtol=0, atol=1e-13 * np.abs(ref.inertia).max())
    np.testing.assert_allclose(merged.momentum(), b1.momentum() + b2.momentum(), rtol=1e-14)
    L = b1.angular_momentum([1e-3, 2e-3, -1e-3]) + b2.angular_momentum([1e-3, 2e-3, -1e-3])
    np.testing.assert_allclose(merged.angular_momentum([1e-3, 2e-3, -1e-3]), L, rtol=1e-12)
    assert merged.kinetic_energy() < b1.kinetic_energy() + b2.kinetic_energy()
    assert imp.duration == pytest.approx(2 * m.zeta * 0.8 * A / imp.u_n, rel=1e-15)
    assert merge_bodies(b1, b2).omega == pytest.approx(merged.omega)


# --------------------------------------------------------------------------------------------
# The fixed-point option
# --------------------------------------------------------------------------------------------

def test_undamped_fixed_point_diverges_where_model_says():
    m = Material()

    def gprime_at_root(k):
        e = restitution(k, m)
        D = m.A_f - (m.A_f - m.A_o) * e
        return k * (2 * (1 + e) * D + (1 + e) ** 2 * (m.A_f - m.A_o)) / D ** 2

    k1 = bisect_threshold(lambda k: gprime_at_root(k) > 1.0, 1e-4, 0.5)
    assert 0.029 < k1 < 0.031 and 0.67 < restitution(k1, m) < 0.69  # docs/model.md: k > ~0.03, e < ~0.68
    for k in (0.05, 0.1, 0.3, 0.5):
        e, it, err = restitution_fixed_point(k, m, relax=1.0, max_iter=500, tol=1e-4)
        assert it == 500 and err > 1e-2  # never settles
    e, it, err = restitution_fixed_point(0.001, m, relax=1.0, tol=1e-4)
    assert it < 50 and err <= 1e-4


@pytest.mark.parametrize("relax", [None, 0.1, 0.2])
@pytest.mark.parametrize("tol", [0.1, 0.01, 1e-4])
def test_relaxed_fixed_point_meets_tol_e(relax, tol):
    """|g(e) - e| <= tol_e implies |e - e*| <= tol_e because g is non-increasing: the promise."""
    m = Material(tol_e=tol)
    for k in np.concatenate([np.linspace(0.0, 1.0, 401), FIXED_POINT_K]):
        e, it, err = restitution_fixed_point(k, m, relax=relax)
        assert it < m.fixed_point_max_iter, (k, relax, tol)
        assert 0.0 <= e <= 1.0 and err <= tol, (k, relax, tol, err)
        if k >= m.A_f:
            assert e == 0.0  # adhesion decided exactly, as the paper's max{., 0}


def test_fixed_point_table_and_resolve_impact_option():
    rows = fixed_point_table()
    text = format_fixed_point_table(rows)
    assert text.count("\n") == 1 + len(FIXED_POINT_K) * 3
    for k, e_exact, w, tol, e, it, ok, err in rows:
        if w == Material().fixed_point_relaxation:
            assert ok and err <= tol
    m = Material(restitution="fixed-point", tol_e=1e-3)
    V = 0.7 * v_min(m)
    args = (sphere([0, 0, 0], [V, 0, 0], m), sphere([2 * A, 0, 0], [-V, 0, 0], m), [0, 0, 0], A, [2 * A, 0, 0], A)
    fp, ex = resolve_impact(*args, m), resolve_impact(*args, Material())
    assert fp.iterations > 1 and ex.iterations is None
    assert abs(fp.e - ex.e) <= 1e-3 and fp.e != ex.e


# --------------------------------------------------------------------------------------------
# Invariants on 10^4 random pairs of aggregates
# --------------------------------------------------------------------------------------------

RANDOM_MATERIALS = [
    Material(),
    Material(mu=0.0),
    Material(mu=1.0),
    Material(restitution="fixed-point"),
    Material(A_o=0.0, A_f=0.3),
    Material(friction_cap=False),
]


def contact_velocity(b1, b2, C):
    return b1.velocity_at(C) - b2.velocity_at(C)


def test_random_impacts_conserve_and_dissipate():
    rng = np.random.default_rng(20240601)
    n_pairs = 10_000
    origin = np.array([1e-3, -2e-3, 0.5e-3])
    counts = dict(adhered=0, rebound=0, uncapped=0, capped=0, zero=0, gained_without_cap=0,
                  mirror_skipped=0)
    worst = dict(P=0.0, L=0.0, KE=0.0, eq1=0.0, mirror=0.0)
    for s in range(n_pairs):
        mat = RANDOM_MATERIALS[s % len(RANDOM_MATERIALS)]
        mode = ("head-on", "glancing", "random")[(s // len(RANDOM_MATERIALS)) % 3]
        speed = v_min(mat) * 10 ** rng.uniform(-1.0, 1.0)
        A1, A2, i, j = random_contact_pair(rng, speed, mode=mode)
        b1, b2 = A1.body, A2.body
        c1, a1 = A1.centres[A1.index_of(i)], A1.radii[A1.index_of(i)]
        c2, a2 = A2.centres[A2.index_of(j)], A2.radii[A2.index_of(j)]
        imp = resolve_impact(b1, b2, c1, a1, c2, a2, mat)
        assert imp is not None
        assert 0.0 <= imp.e <= 1.0 and 0.0 <= imp.mu_eff <= mat.mu
        R1, R2 = imp.contact - b1.com, imp.contact - b2.com
        P_scale = b1.mass * np.linalg.norm(b1.velocity) + b2.mass * np.linalg.norm(b2.velocity)
        L_scale = sum(np.linalg.norm(b.inertia @ b.omega) + b.mass * np.linalg.norm(b.com - origin)
                      * np.linalg.norm(b.velocity) for b in (b1, b2))
        u_scale = sum(np.linalg.norm(b.velocity) + np.linalg.norm(b.omega) * np.linalg.norm(R)
                      for b, R in ((b1, R1), (b2, R2)))
        KE0 = b1.kinetic_energy() + b2.kinetic_energy()
        if imp.adhered:
            counts["adhered"] += 1
            after = [imp.body1]
        else:
            counts["rebound"] += 1
            after = [imp.body1, imp.body2]
            u_scale += sum(np.linalg.norm(b.velocity) + np.linalg.norm(b.omega) * np.linalg.norm(R)
                           for b, R in ((imp.body1, R1), (imp.body2, R2)))
            # eq. 1 exactly: post normal approach = -e u_n
            u_post = contact_velocity(imp.body1, imp.body2, imp.contact)
            worst["eq1"] = max(worst["eq1"], abs(u_post @ imp.normal + imp.e * imp.u_n) / u_scale)
            # eq. 4: each body's angular momentum about C
            for b, bb in ((b1, imp.body1), (b2, imp.body2)):
                Lc = b.angular_momentum(imp.contact)
                assert np.linalg.norm(bb.angular_momentum(imp.contact) - Lc) <= 1e-12 * L_scale
            if imp.mu_eff > 0 and (mat.friction_cap or imp.mu_eff < mat.mu):
                # capped friction never reverses the slip (at mu_eff = 0 the normal impulse
                # alone may, through K's n-t coupling: docs/model.md section 4)
                assert u_post @ imp.slip_dir >= -1e-12 * u_scale
        if mat.mu > 0 and imp.slip_dir is not None:
            counts["uncapped" if imp.mu_eff == mat.mu else "capped" if imp.mu_eff > 0 else "zero"] += 1
        dP = np.linalg.norm(sum(b.momentum() for b in after) - b1.momentum() - b2.momentum())
        dL = np.linalg.norm(sum(b.angular_momentum(origin) for b in after)
                            - b1.angular_momentum(origin) - b2.angular_momentum(origin))
        dKE = sum(b.kinetic_energy() for b in after) - KE0
        worst["P"] = max(worst["P"], dP / P_scale)
        worst["L"] = max(worst["L"], dL / L_scale)
        if mat.friction_cap:
            worst["KE"] = max(worst["KE"], dKE / KE0)
        elif dKE > 1e-12 * KE0:
            counts["gained_without_cap"] += 1

        # mirrored: swap bodies 1 and 2
        mir = resolve_impact(b2, b1, c2, a2, c1, a1, mat)
        if abs(imp.k / mat.A_f - 1.0) < 1e-9:
            counts["mirror_skipped"] += 1  # adhesion decided within round-off of k = A_f
            continue
        assert mir.adhered == imp.adhered
        assert abs(mir.e - imp.e) <= 1e-12 and abs(mir.mu_eff - imp.mu_eff) <= 1e-12 * max(mat.mu, 1)
        assert abs(mir.duration - imp.duration) <= 1e-12 * imp.duration
        V_scale = P_scale / min(b1.mass, b2.mass)
        pairs = [(mir.body1, imp.body2), (mir.body2, imp.body1)]
        if not imp.adhered:
            np.testing.assert_allclose(mir.impulse, -imp.impulse, rtol=0,
                                       atol=1e-12 * np.linalg.norm(imp.impulse))
        for bm, bi in pairs:
            dv = np.linalg.norm(bm.velocity - bi.velocity) / V_scale
            dw = np.linalg.norm(bm.omega - bi.omega) * min(a1, a2) / u_scale
            worst["mirror"] = max(worst["mirror"], dv, dw)

    print(f"\nresolve_impact over {n_pairs} random pairs: {counts}; worst relative errors {worst}")
    assert worst["P"] <= 1e-12 and worst["L"] <= 1e-12
    assert worst["KE"] <= 1e-12
    assert worst["eq1"] <= 1e-12
    assert worst["mirror"] <= 1e-12
    # the sample exercises every branch
    assert counts["adhered"] > 1000 and counts["rebound"] > 1000
    assert counts["uncapped"] > 100 and counts["capped"] > 100
    assert counts["mirror_skipped"] <= 5
