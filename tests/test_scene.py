"""The scene's initial velocities (lammps_agglom/scene.py): every sphere at speed V_o and zero
total momentum, also for polydisperse scenes (unequal masses), reproducible by seed."""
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
