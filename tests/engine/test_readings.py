"""docs/model.md section 9's reading options (-var restructure, stress_dt, stress_area, contacts,
tol_e): options of the default path's kernels (lammps_agglom.engine.step, topology), except
contacts prestep (lammps_agglom.engine.prestep). Each does what inputs/README.md says,
conserves momentum and angular momentum, never raises the kinetic energy, and with every
option at its literal value the workspace variant of step.resolve_contacts reproduces the
literal one (no workspace) bit for bit."""
import math

import numpy as np
import pytest

from lammps_agglom.engine import params, state
from lammps_agglom.engine.contacts import touching
from lammps_agglom.engine.flight import advance, totals
from lammps_agglom.engine import prestep
from lammps_agglom.engine.step import resolve_contacts
from lammps_agglom.engine.tables import empty_workspace
from lammps_agglom.impact import Material
from lammps_agglom.material import material_of
from lammps_agglom.options import OptionError, RunOptions
from lammps_agglom.scene import Scene, generate

R = 7.255663357195624e-05  # m, the paper scene's radius
RHO = 6000.0


def packed(readings=None, sigma_u=200e6, dt=1e-7, mu=0.3, **opts):
    return params.pack_params(Material(sigma_u=sigma_u, mu=mu), readings=readings, dt=dt, **opts)


def resolve_reading(t, c, m, p, ws, broken):
    """contacts[:m] under the readings of p, dispatched as engine/entry.py does: contacts prestep
    to engine.prestep, every other reading to step.resolve_contacts with the workspace.
    Returns (code, impacts, fallbacks)."""
    if p[params.CONTACTS] != 0.0:
        return prestep.resolve_contacts(t, c, m, p, broken, ws)
    code, nimp, _ = resolve_contacts(t, c, m, p, broken, np.zeros((1, 6)), 0, ws)
    return code, nimp, 0


def resolve(t, contacts, p, ws=None):
    """Resolve the contacts with the readings path; returns (impacts, fallbacks)."""
    ws = ws or empty_workspace(len(t.rad))
    n = len(t.rad)
    c = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    code, nimp, nfall = resolve_reading(t, c, len(c), p, ws, np.zeros(n, dtype=np.bool_))
    assert code == 0
    # scratch arrays are handed back clean
    assert not ws.touched.any() and np.all(ws.slot_mark == -1) and np.all(np.isinf(ws.dur))
    assert not ws.n.any()
    return nimp, nfall


def resolve_default(t, contacts, p):
    n = len(t.rad)
    c = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    code, nimp, _ = resolve_contacts(t, c, len(c), p, np.zeros(n, dtype=np.bool_),
                                     np.zeros((1, 6)), 0)
    assert code == 0
    return nimp


# ----------------------------------------------------------------- chain experiments
def chain_tables(N, V_sphere, V_chain, second=None):
    """Sphere 0 at V_sphere (x) touching (1e-6 r overlap) a straight chain 1..N moving at
    V_chain; with second, sphere N+1 at `second` touches the chain's far end."""
    n = N + 1 + (second is not None)
    box = [1.0] * 3
    pos = np.full((n, 3), 0.5)
    pos[1:N + 1, 0] = 0.5 + 2 * R * np.arange(N)
    pos[0, 0] = 0.5 - 2 * R * (1 - 1e-6)
    vel = np.zeros((n, 3))
    vel[0, 0] = V_sphere
    vel[1:N + 1, 0] = V_chain
    if second is not None:
        pos[N + 1, 0] = pos[N, 0] + 2 * R * (1 - 1e-6)
        vel[N + 1, 0] = second
    t = state.free_spheres(pos, np.full(n, R), vel, np.zeros((n, 3)), RHO, box, 12)
    state.bond_chain(t, np.arange(1, N + 1))
    return t


def end_stress(N, V, duration_or_dt):
    """Stress on the chain's end sphere (one pre-existing bond) after sphere-chain adhesion
    head-on, both at V: |dv| = 2V/(N+1) (docs/model.md section 7), F = 2 m |dv| / dt."""
    m = 4 / 3 * math.pi * R ** 3 * RHO
    return 2 * m * (2 * V / (N + 1)) / duration_or_dt / (0.6 * math.pi * R * R)


@pytest.mark.parametrize("side", [0.99, 1.01])
def test_stress_dt_step_uses_the_time_step(side):
    """-var stress_dt step: F_s = 2 m |dv| / Delta t; both ends debond iff sigma_u < stress."""
    N, V, dt = 4, 5.0, 1e-7
    crit = end_stress(N, V, dt)
    t = chain_tables(N, V, -V)
    resolve(t, [(0, 1)], packed({"stress_dt": "step"}, sigma_u=side * crit, dt=dt))
    assert t.count[state.ADHESIONS] == 1
    assert t.count[state.BONDS_BROKEN] == (2 if side < 1 else 0)
    # the literal delta t (eq. 8, zeta a / V here) is ~1e-4 of dt: every bond breaks there
    t = chain_tables(N, V, -V)
    resolve(t, [(0, 1)], packed(None, sigma_u=side * crit, dt=dt))
    assert t.count[state.BONDS_BROKEN] == N - 1


def test_stress_area_one_treats_every_sphere_as_singly_bonded():
    """-var stress_area one: interior spheres (2 bonds) feel the end spheres' stress."""
    N, V = 4, 5.0
    duration = 2 * 4e-4 * R / (2 * V)  # eq. 8 with e = 0, u_n = 2V
    crit_end = end_stress(N, V, duration)
    p_lit = packed(None, sigma_u=0.75 * crit_end)  # interior stress is crit_end / 2
    p_one = packed({"stress_area": "one"}, sigma_u=0.75 * crit_end)
    t = chain_tables(N, V, -V)
    resolve(t, [(0, 1)], p_lit)
    assert t.count[state.BONDS_BROKEN] == 2           # ends only: bond 2-3 survives
    t = chain_tables(N, V, -V)
    resolve(t, [(0, 1)], p_one)
    assert t.count[state.BONDS_BROKEN] == N - 1       # every chain bond
    assert np.all(t.nbond[2:N + 1] == 0) and t.nbond[1] == 1  # only the new bond 0-1 is left


@pytest.mark.parametrize("reading", ["literal", "step"])
def test_restructure_step_equals_per_impact_for_one_impact(reading):
    N, V = 4, 5.0
    duration = 2 * 4e-4 * R / (2 * V)
    crit = end_stress(N, V, duration)
    for side in (0.99, 1.01):
        a = chain_tables(N, V, -V)
        b = chain_tables(N, V, -V)
        resolve(a, [(0, 1)], packed(None, sigma_u=side * crit))
        resolve(b, [(0, 1)], packed({"restructure": "step"} if reading == "step" else None,
                                    sigma_u=side * crit))
        for f in ("agg", "nbond", "V", "W", "X"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        # the event counters (per-step restructuring has no restructuring-scan counters)
        np.testing.assert_array_equal(a.count[:state.RESTRUCTURE_SCANS], b.count[:state.RESTRUCTURE_SCANS])
        assert a.count[state.BONDS_BROKEN] == (2 if side < 1 else 0)


def test_restructure_step_tests_the_net_change_over_the_step():
    """A resting chain hit at both ends at once by spheres at +V and -V: per impact, the
    first adhesion alone shakes the chain apart; per step the chain's net velocity change
    is zero (to round-off) and every bond holds."""
    N, V = 4, 10.0
    weak = 400.0  # Pa: far below the per-impact stress (~1e8 Pa), far above round-off
    contacts = [(0, 1), (N, N + 1)]
    a = chain_tables(N, V, 0.0, second=-V)
    resolve(a, contacts, packed(None, sigma_u=weak))
    assert a.count[state.BONDS_BROKEN] > 0
    b = chain_tables(N, V, 0.0, second=-V)
    P0, L0, ke0, _, ps = totals(b)
    nimp, _ = resolve(b, contacts, packed({"restructure": "step"}, sigma_u=weak))
    assert nimp == 2 and b.count[state.ADHESIONS] == 2 and b.count[state.BONDS_BROKEN] == 0
    assert b.size[b.agg[0]] == N + 2  # one body (its id: the chain's, the larger part's)
    P1, L1, ke1, _, _ = totals(b)
    np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-14 * ps)
    assert ke1 <= ke0


def three_spheres(angle_deg, V):
    """Sphere 1 at rest, touched (1e-6 r overlap) by spheres 0 and 2 at +-angle from -x,
    both moving at +V x."""
    pos = np.full((3, 3), 0.5)
    d = 2 * R * (1 - 1e-6)
    th = math.radians(angle_deg)
    pos[0, :2] = 0.5 - d * math.cos(th), 0.5 - d * math.sin(th)
    pos[2, :2] = 0.5 - d * math.cos(th), 0.5 + d * math.sin(th)
    vel = np.zeros((3, 3))
    vel[0, 0] = vel[2, 0] = V
    return state.free_spheres(pos, np.full(3, R), vel, np.zeros((3, 3)), RHO, [1.0] * 3, 12)


def test_contacts_prestep_is_order_free_and_symmetric():
    """Head-on from both sides (angle 0 and 180 deg): pre-step impulses leave the middle
    sphere at rest and the outer two mirror images; sequential contacts do not."""
    def line():
        pos = np.full((3, 3), 0.5)
        d = 2 * R * (1 - 1e-6)
        pos[0, 0], pos[2, 0] = 0.5 - d, 0.5 + d
        vel = np.zeros((3, 3))
        vel[0, 0], vel[2, 0] = 1.0, -1.0
        return state.free_spheres(pos, np.full(3, R), vel, np.zeros((3, 3)), RHO, [1.0] * 3, 12)
    a = line()
    ke0 = totals(a)[2]
    nimp, nfall = resolve(a, [(0, 1), (1, 2)], packed({"contacts": "prestep"}))
    assert nimp == 2 and nfall == 0 and a.count[state.REBOUNDS] == 2
    assert np.all(a.V[1] == 0.0)
    np.testing.assert_array_equal(a.V[0], -a.V[2])
    assert totals(a)[2] <= ke0
    b = line()
    resolve(b, [(0, 1), (1, 2)], packed(None))
    assert abs(b.V[1, 0]) > 0.1  # sequential: the second impact sees the first's result


def test_contacts_prestep_falls_back_when_summed_impulses_would_gain_energy():
    """Two spheres at +-30 deg hitting a resting one: independent impulses would raise the
    kinetic energy by ~1/3 (e ~ 1 at 0.1 m/s); the guard resolves them sequentially."""
    p_pre = packed({"contacts": "prestep"}, mu=0.0)
    p_seq = packed(None, mu=0.0)
    a = three_spheres(30, 0.1)
    ke0 = totals(a)[2]
    _, nfall = resolve(a, [(0, 1), (1, 2)], p_pre)
    b = three_spheres(30, 0.1)
    resolve_default(b, [(0, 1), (1, 2)], p_seq)
    assert nfall == 1
    np.testing.assert_array_equal(a.V, b.V)
    assert totals(a)[2] <= ke0
    # at 90 deg the impulses do not couple: no fallback, and energy still falls
    c = three_spheres(90 - 1e-9, 0.1)
    c.V[2] = [0.0, -0.1, 0.0]
    c.L[2] = 0.0
    _, nfall = resolve(c, [(0, 1), (1, 2)], p_pre)
    assert nfall == 0


# ----------------------------------------------------------------- many-body scene
def scene_tables(n=150, seed=3, Q_o=4.0):
    sc = Scene(N_s=n, L=2e-3 * (n / 1000) ** (1 / 3), Q_o=Q_o, seed=seed)
    sc.derive()
    pos, rad, vel = generate(sc)
    t = state.free_spheres(pos, rad, vel, np.zeros((n, 3)), sc.rho, [sc.L] * 3, 12)
    ii, jj = np.triu_indices(n, 1)
    return t, np.stack([ii, jj], 1).astype(np.int64), sc.derived["dt"]


def run_scene(p, nsteps, use_default=False, seed=3):
    """nsteps of free flight + contacts (all pairs as candidates). Returns the tables and the
    largest relative KE change over a contact resolution (must be <= round-off)."""
    t, cand, dt = scene_tables(seed=seed)
    buf = np.zeros_like(cand)
    ws = empty_workspace(len(t.rad))
    worst = -np.inf
    n = len(t.rad)
    broken, log = np.zeros(n, dtype=np.bool_), np.zeros((1, 6))
    P0, L0, _, _, ps = totals(t)
    for _ in range(nsteps):
        advance(t, dt)
        m = touching(t, cand, buf)
        if not m:
            continue
        ke_a = totals(t)[2]
        if use_default:
            code, _, _ = resolve_contacts(t, buf, m, p, broken, log, 0)
        else:
            code, _, _ = resolve_reading(t, buf, m, p, ws, broken)
        assert code == 0
        worst = max(worst, (totals(t)[2] - ke_a) / ke_a)
    P1, L1, _, _, _ = totals(t)
    np.testing.assert_allclose(P1, P0, rtol=0, atol=1e-13 * ps)
    np.testing.assert_allclose(L1 - t.dL_img, L0, rtol=0, atol=1e-12 * ps * t.box[0])
    return t, worst


@pytest.mark.parametrize("bonds_tested", ["pre-existing", "all"])
def test_literal_options_reproduce_the_default_path_bit_for_bit(bonds_tested):
    p = packed(None, sigma_u=400e6, dt=1.0, bonds_tested=bonds_tested)
    a, _ = run_scene(p, 400, use_default=True)
    b, _ = run_scene(p, 400)
    assert a.count[state.ADHESIONS] > 20 and a.count[state.BONDS_BROKEN] > 0
    sa, sb = state.by_slot(a), state.by_slot(b)
    for f in sa:
        x, y = sa[f], sb[f]
        if f == "count":  # the paths skip restructuring scans per body / per impact
            x, y = x[:state.RESTRUCTURE_SCANS], y[:state.RESTRUCTURE_SCANS]
        np.testing.assert_array_equal(x, y, err_msg=f)


@pytest.mark.parametrize("readings", [{"restructure": "step"}, {"stress_dt": "step"},
                                      {"stress_area": "one"}, {"contacts": "prestep"},
                                      {"contacts": "prestep", "stress_dt": "step"}])
def test_each_reading_conserves_and_never_gains_energy(readings):
    sc = Scene(N_s=150, L=2e-3 * 0.15 ** (1 / 3))
    sc.derive()
    # sigma_u = 5 H: aggregates beyond dimers form, so every option has bonds to act on
    p = packed(readings, sigma_u=2e9, dt=sc.derived["dt"])
    t, worst = run_scene(p, 400)
    assert worst <= 1e-12
    lit, _ = run_scene(packed(None, sigma_u=2e9, dt=sc.derived["dt"]), 400)
    assert lit.size.max() >= 3
    assert t.count[state.IMPACTS] > 100
    # the option changes the run (otherwise this test would test nothing)
    assert not np.array_equal(t.V, lit.V)


# ----------------------------------------------------------------- -var plumbing
def test_vars_reach_the_parameter_vector():
    o = RunOptions(restructure="step", stress_dt="step", stress_area="one",
                   contacts="prestep", tol_e=1e-4, restitution="fixed-point")
    p = params.pack_params(material_of(o), o.stress_factor, o.bonds_tested,
                           o.readings, 2e-7)
    assert [p[params.RESTRUCTURE_WHEN], p[params.STRESS_DT], p[params.STRESS_AREA],
            p[params.CONTACTS]] == [1.0, 1.0, 1.0, 1.0]
    assert p[params.TOL_E] == 1e-4 and p[params.SIM_DT] == 2e-7 and p[params.MODE] == 1.0
    assert not params.literal_reading(p)
    o = RunOptions()
    p = params.pack_params(material_of(o), o.stress_factor, o.bonds_tested,
                           o.readings, 2e-7)
    assert params.literal_reading(p) and p[params.TOL_E] == 0.1


@pytest.mark.parametrize("name,value", [("restructure", "later"), ("contacts", "all"),
                                        ("tol_e", 0.0), ("stress_area", "none")])
def test_bad_reading_value_names_the_variable(name, value):
    with pytest.raises(OptionError, match=f"-var {name} .* is invalid"):
        RunOptions(**{name: value})
