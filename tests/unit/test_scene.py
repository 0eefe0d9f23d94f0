"""The scene (lammps_agglom/scene.py): every sphere at speed V_o and zero total momentum, also
for polydisperse scenes (unequal masses), reproducible by seed; scenes whose scales a double
cannot carry are refused; the packing grid is bounded by the number of spheres."""
import numpy as np
import pytest

from lammps_agglom.scene import Scene, SceneError, generate, polydisperse_velocities


def _speeds_and_momentum(scene):
    pos, rad, vel = generate(scene)
    V_o = scene.derived["V_o"]
    m = scene.rho * 4.0 / 3.0 * np.pi * rad ** 3  # the engine's sphere masses, kg
    speed_err = np.abs(np.linalg.norm(vel, axis=1) / V_o - 1.0)
    momentum = np.linalg.norm((m[:, None] * vel).sum(axis=0)) / (m.sum() * V_o)
    return rad, speed_err, momentum


@pytest.mark.parametrize("ratio, ns, qv, seed", [
    (3.0, 1000, 0.2, 12345),   # the case: -var radius_ratio 3, default scene
    (4.0, 1000, 0.2, 12345),   # the stress run's 1:4
    (3.0, 1001, 0.2, 7),       # odd N
    (1.5, 31, 0.01, 2),        # few spheres: groups of 3 with a remainder
    (3.0, 28, 0.01, 5),        # the smallest N that radius_ratio 3 allows
])
def test_polydisperse_speeds_are_V_o_and_momentum_is_zero(ratio, ns, qv, seed):
    rad, speed_err, momentum = _speeds_and_momentum(
        Scene(radius_ratio=ratio, N_s=ns, Q_v=qv, seed=seed))
    assert rad.max() / rad.min() > 1.0 + 0.5 * (ratio - 1.0)  # really polydisperse
    assert speed_err.max() <= 1e-14  # every sphere's speed, to round-off
    assert momentum <= 1e-14


def test_equal_spheres_speeds_and_momentum():
    rad, speed_err, momentum = _speeds_and_momentum(Scene())
    assert np.all(rad == rad[0])
    assert speed_err.max() <= 1e-14
    assert momentum <= 1e-14


def test_polydisperse_velocities_are_reproducible_and_isotropic():
    a = generate(Scene(radius_ratio=3.0))[2]
    b = generate(Scene(radius_ratio=3.0))[2]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, generate(Scene(radius_ratio=3.0, seed=1))[2])
    rng = np.random.default_rng(0)
    m = np.exp(rng.uniform(0.0, np.log(27.0), 30000))  # masses of radius_ratio 3
    u = polydisperse_velocities(m, 1.0, rng)
    # directions uniform on the sphere: <u> = 0 and <u u^T> = I/3 (statistical, 30000 draws)
    assert np.abs(u.mean(axis=0)).max() < 0.02
    assert np.abs(u.T @ u / len(u) - np.eye(3) / 3.0).max() < 0.02


def test_a_sphere_outweighing_all_others_is_refused():
    with pytest.raises(SceneError, match="outweighs all the others"):
        polydisperse_velocities(np.array([1.0, 1.0, 27.0]), 1.0, np.random.default_rng(0))


def test_radius_ratio_needs_enough_spheres():
    with pytest.raises(SceneError) as exc:
        Scene(radius_ratio=3.0, N_s=27, Q_v=0.01).validate()
    assert str(exc.value) == (
        "-var radius_ratio 3.0 is invalid with -var Ns 27: it must satisfy radius_ratio^3 <= "
        "Ns - 1 = 26, or the heaviest sphere may outweigh all the others and equal speeds V_o "
        "cannot sum to zero momentum; raise Ns or lower radius_ratio")
    Scene(radius_ratio=3.0, N_s=28, Q_v=0.01).validate()


@pytest.mark.parametrize("kw,message,default", [
    (dict(Q_o=1e300), "-var Qo 1e+300 is too extreme: it makes the speed V_o = Qo V'_min = "
                      "4.9e+300 m/s, outside 1e-100 to 1e+100 (SI units)", "4"),
    (dict(L=1e-300), "-var L 1e-300 is too extreme: it makes the box side L = 1e-300 m", "0.002"),
    (dict(L=1e-100), "-var L 1e-100 is too extreme: it makes the sphere radius r = 3.63e-102 m",
     "0.002"),
    (dict(rho=1e-300), "-var rho 1e-300 is too extreme: it makes the speed V_o = Qo V'_min = "
                       "1.52e+153 m/s", "6000"),
    (dict(rho=1e-90), "-var rho 1e-90 is too extreme: it makes a sphere's mass = ", "6000"),
    (dict(dt_factor=1e-200), "-var dt_factor 1e-200 is too extreme: it makes the time step",
     "0.05"),
])
def test_a_scene_whose_scales_leave_double_precision_is_refused(kw, message, default):
    """Before the box exists: an overflow (V_o, the kinetic energy) or an underflow to 0 (the
    radius, the mass, which derive would divide by) names the option most likely to blame."""
    with pytest.raises(SceneError) as exc:
        Scene(**kw).derive()
    text = str(exc.value)
    assert text.startswith(message), text
    assert text.endswith(f"give -var {message.split()[1]} nearer its default {default}"), text


def test_every_scale_of_the_default_scenes_is_inside_the_range():
    for kw in (dict(), dict(N_s=2, Q_v=0.01), dict(Q_v=1e-9), dict(radius_ratio=4, N_s=1000),
               dict(N_s=100000, L=9.28e-3)):
        Scene(**kw).derive()


def test_a_box_too_narrow_names_ns_and_qv_not_l():
    """L/r depends on Ns and Qv alone: raising L cannot help, so the message does not say it."""
    for L in (2e-3, 0.02):
        with pytest.raises(SceneError) as exc:
            Scene(N_s=2, L=L).derive()
        assert str(exc.value) == (
            "-var Ns 2 is too few for -var Qv 0.2: the box must be wider than 9 sphere radii, and "
            "L/r = (4 pi Ns / (3 Qv))^(1/3) = 3.47 here whatever L is; give -var Ns 35 or more, "
            "or -var Qv 0.0114 or less")
    Scene(N_s=35).derive()
    Scene(N_s=2, Q_v=0.0114).derive()


def test_the_packing_grid_follows_the_spheres_not_the_box():
    """-var Qv 1e-9 asked for a grid of (L / 2r)^3 = 5e11 cells (a MemoryError); the grid now
    has at most GRID_CELLS_PER_SPHERE cells a sphere, and a coarser grid packs the same."""
    from lammps_agglom.scene import GRID_CELLS_PER_SPHERE, _pack, grid_cells
    s = Scene(Q_v=1e-9)
    s.derive()
    assert grid_cells(s.N_s, s.L, s.derived["r"]) ** 3 <= GRID_CELLS_PER_SPHERE * s.N_s
    pos, rad, _ = generate(s)
    d = pos[:, None, :] - pos[None, :, :]
    d -= s.L * np.round(d / s.L)
    dist = np.sqrt((d ** 2).sum(-1)) + np.eye(len(pos)) * s.L
    assert dist.min() >= 2 * rad[0]  # no overlap
    dense = Scene(N_s=500)
    dense.derive()
    rad = np.full(500, dense.derived["r"])
    natural = grid_cells(500, dense.L, rad[0])
    a = _pack(rad, dense.L, natural, 7, 20000)
    b = _pack(rad, dense.L, 2, 7, 20000)
    assert natural > 2 and a[1] == b[1] == 500 and np.array_equal(a[0], b[0])
