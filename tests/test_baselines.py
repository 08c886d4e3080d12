"""Baseline controllers: regressor identities, NAC's Lyapunov function, batching and status."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import STATUS_OK, paper_robots, scenario, simulate, simulate_batch
from smojax.controllers import afc, nac
from smojax.physics.model import (
    coriolis_matrix,
    dynamic_parameters_ext,
    dynamic_regressor,
    gravity,
    jacobian,
    kinematic_regressor,
    mass_matrix,
)
from smojax.engine.scenarios import stack_params
from smojax.physics.uncertainty import no_uncertainty

ROBOTS = pytest.mark.parametrize("robot", paper_robots(), ids=["local", "remote"])


@ROBOTS
def test_regressor_identities(robot):
    rng = np.random.default_rng(0)
    for _ in range(30):
        q, qd, v, a = (jnp.asarray(rng.normal(0, 2, 2)) for _ in range(4))
        lhs = dynamic_regressor(robot.grav, q, qd, v, a) @ dynamic_parameters_ext(robot)
        rhs = mass_matrix(robot, q) @ a + coriolis_matrix(robot, q, qd) @ v + gravity(robot, q)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(rhs))))
        np.testing.assert_allclose(kinematic_regressor(q, qd) @ jnp.stack([robot.l1, robot.l2]), jacobian(robot, q) @ qd,
                                   rtol=1e-12, atol=1e-13)


def test_afc_basis_is_normalised_and_bounded():
    xi = jax.vmap(lambda q: afc.basis(q, 2 * jnp.pi / (afc.N_MF - 1)))(jnp.asarray(np.random.default_rng(1).uniform(-4, 4, (50, 2))))
    assert xi.shape == (50, afc.N_MF**2)
    np.testing.assert_allclose(xi.sum(-1), 1.0, rtol=1e-12)
    assert float(xi.min()) >= 0.0


def test_nac_lyapunov_non_increasing_with_exact_parameters():
    """No uncertainty, exact estimates, no kinematic adaptation, rho = 0: V(t) is non-increasing."""
    p, cfg = scenario("s1", controller="nac", horizon=3.0, save_every=10)
    z = jnp.zeros(2)
    p = p._replace(
        unc=no_uncertainty(),
        theta=p.theta._replace(step_amp=jnp.zeros(())),
        gains=p.gains.replace(nac=p.gains.nac._replace(gamma_k=z, rho=jnp.asarray(0.0))),
    )
    r = simulate(p, cfg)
    assert int(r.status) == STATUS_OK
    theta_true = jax.vmap(dynamic_parameters_ext)(p.robot)
    V = jax.vmap(lambda q, qd, x, st: nac.lyapunov(p.gains.nac, p.robot, q, qd, x, st, theta_true))(
        r.traj.state.q, r.traj.state.qd, r.traj.diag.x, r.traj.state.ctrl
    )
    V = np.asarray(V)
    assert V[0] > 1.0 and V[-1] < 0.2 * V[0]
    assert np.all(np.diff(V) <= 1e-6 * V[0]), np.max(np.diff(V))


def test_nac_estimates_stay_bounded_over_60s():
    p, cfg = scenario("s2", controller="nac", horizon=60.0)
    r = simulate(p, cfg)
    assert int(r.status) == STATUS_OK
    th = np.asarray(r.final.ctrl.theta_d)
    assert np.all(np.isfinite(th)) and np.max(np.abs(th)) < 100.0
    assert np.all(np.abs(np.asarray(r.final.ctrl.theta_k) - 1.0) < 1.0)


@pytest.mark.parametrize("controller,variant", [("nac", "default"), ("nac", "bias"), ("afc", "default"), ("pd", "task"), ("pd", "joint")])
def test_baselines_run_under_vmap_with_status(controller, variant):
    # S1 whole (10 s) in a batch of two: simulate's own batch size, and for the default
    # variants the program test_s1_s2_are_bounded_for_every_controller runs too (compiled once)
    p, cfg = scenario("s1", controller=controller, variant=variant)
    bad = p._replace(init=p.init._replace(qd0=jnp.full((2, 2), 500.0)))
    batch = simulate_batch(stack_params([p, bad]), cfg)
    assert list(np.asarray(batch.status)) == [0, 2]
    single = simulate(p, cfg)
    for k in single.metrics._fields:  # every metric, bit for bit (NaN where a run never settles)
        np.testing.assert_array_equal(np.asarray(getattr(batch.metrics, k))[0], np.asarray(getattr(single.metrics, k)), k)


@pytest.mark.parametrize("name", ["s1", "s2"])
@pytest.mark.parametrize("controller", ["smobc_task", "nac", "afc", "pd"])
def test_s1_s2_are_bounded_for_every_controller(name, controller):
    p, cfg = scenario(name, controller=controller)
    r = simulate(p, cfg)
    assert int(r.status) == STATUS_OK
    assert float(r.metrics.eps_final_mm) < 100.0
    assert float(np.max(np.abs(np.asarray(r.final.qd)))) < 10.0
