import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import dynamic_params, paper_robots
from smojax.physics.model import (
    coriolis_matrix,
    end_effector,
    forward_kinematics,
    gravity,
    inverse_kinematics,
    jacobian,
    jacobian_dot,
    kinetic_energy,
    mass_matrix,
    mass_matrix_dot,
    potential_energy,
)

LOCAL, REMOTE = paper_robots()
ROBOTS = pytest.mark.parametrize("robot", [LOCAL, REMOTE], ids=["local", "remote"])


def _states(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-np.pi, np.pi, (n, 2))), jnp.asarray(rng.normal(0, 3, (n, 2)))


def test_derived_dynamic_parameters():
    np.testing.assert_allclose(dynamic_params(LOCAL), [316 / 75, 0.88, 1.2, 0.0], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(dynamic_params(REMOTE), [6.0927, 0.7524, 1.0550, 0.0], atol=1e-4)


@ROBOTS
def test_christoffel_coriolis_satisfies_property2(robot):
    qs, qds = _states()
    for q, qd in zip(qs, qds):
        N = mass_matrix_dot(robot, q, qd) - 2 * coriolis_matrix(robot, q, qd, form="christoffel")
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-12)


@ROBOTS
def test_printed_coriolis_breaks_property2_but_gives_same_Cqd(robot):
    qs, qds = _states()
    worst = 0.0
    for q, qd in zip(qs, qds):
        Cc = coriolis_matrix(robot, q, qd, form="christoffel")
        Cp = coriolis_matrix(robot, q, qd, form="printed")
        np.testing.assert_allclose(Cc @ qd, Cp @ qd, rtol=1e-12, atol=1e-12)
        N = mass_matrix_dot(robot, q, qd) - 2 * Cp
        d = dynamic_params(robot)
        h = d[2] * jnp.sin(q[1]) - d[3] * jnp.cos(q[1])
        np.testing.assert_allclose(jnp.diag(N), [2 * h * qd[1], 0.0], atol=1e-12)
        worst = max(worst, float(jnp.max(jnp.abs(N + N.T))))
    assert worst > 1.0


@ROBOTS
def test_mass_matrix_spd_over_workspace(robot):
    q2 = jnp.linspace(-np.pi, np.pi, 721)
    Hs = jax.vmap(lambda a: mass_matrix(robot, jnp.stack([jnp.zeros(()), a])))(q2)
    np.testing.assert_allclose(Hs, jnp.swapaxes(Hs, 1, 2), atol=0)
    assert float(jnp.min(jnp.linalg.eigvalsh(Hs))) > 0.05


@ROBOTS
def test_mass_matrix_dot_is_the_time_derivative(robot):
    qs, qds = _states(10)
    for q, qd in zip(qs, qds):
        _, jv = jax.jvp(lambda qq: mass_matrix(robot, qq), (q,), (qd,))
        np.testing.assert_allclose(mass_matrix_dot(robot, q, qd), jv, atol=1e-12)


@ROBOTS
@pytest.mark.parametrize("form", ["printed", "physical"])
def test_gravity_is_gradient_of_potential(robot, form):
    qs, _ = _states(20)
    for q in qs:
        np.testing.assert_allclose(
            gravity(robot, q, form=form), jax.grad(lambda qq: potential_energy(robot, qq, form=form))(q), atol=1e-12
        )


def test_gravity_magnitudes_exceed_b1():
    q = jnp.zeros(2)
    assert abs(float(gravity(LOCAL, q)[0])) == pytest.approx(38.75, abs=0.05)
    assert abs(float(gravity(REMOTE, q)[0])) == pytest.approx(57.6, abs=0.5)


@ROBOTS
def test_jacobian_and_its_derivative(robot):
    qs, qds = _states(10)
    for q, qd in zip(qs, qds):
        np.testing.assert_allclose(jacobian(robot, q), jax.jacfwd(lambda qq: forward_kinematics(robot, qq))(q), atol=1e-13)
        _, jv = jax.jvp(lambda qq: jacobian(robot, qq), (q,), (qd,))
        np.testing.assert_allclose(jacobian_dot(robot, q, qd), jv, atol=1e-12)


def test_forward_kinematics_formula_and_base():
    q = jnp.array([0.3, -0.7])
    l1, l2 = float(LOCAL.l1), float(LOCAL.l2)
    expect = [l1 * np.cos(0.3) + l2 * np.cos(-0.4), l1 * np.sin(0.3) + l2 * np.sin(-0.4)]
    np.testing.assert_allclose(forward_kinematics(LOCAL, q), expect, rtol=1e-14)
    moved = LOCAL._replace(base=jnp.array([1.0, -2.0]))
    np.testing.assert_allclose(end_effector(moved, q), np.add(expect, [1.0, -2.0]), rtol=1e-14)


@ROBOTS
def test_inverse_kinematics_round_trip(robot):
    for elbow in (1.0, -1.0):
        q = jnp.array([0.4, elbow * 1.1])
        np.testing.assert_allclose(inverse_kinematics(robot, end_effector(robot, q), elbow), q, atol=1e-12)


@ROBOTS
def test_free_plant_conserves_energy(robot):
    """tau = 0, g = 0, no friction: RK4 at dt = 1e-4 s keeps the energy to 1e-9 (relative) over 2 s."""

    def f(x):
        q, qd = x[:2], x[2:]
        qdd = jnp.linalg.solve(mass_matrix(robot, q), -coriolis_matrix(robot, q, qd) @ qd)
        return jnp.concatenate([qd, qdd])

    def rk4(x, _):
        dt = 1e-4
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    x0 = jnp.array([0.2, 0.9, 1.5, -2.0])
    x1, _ = jax.lax.scan(rk4, x0, None, length=20000)
    E0 = kinetic_energy(robot, x0[:2], x0[2:])
    E1 = kinetic_energy(robot, x1[:2], x1[2:])
    assert abs(float(E1 - E0) / float(E0)) < 1e-9
    assert float(jnp.max(jnp.abs(x1 - x0))) > 0.5  # it really moved
