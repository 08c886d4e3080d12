"""Metric accumulators on synthetic signals, and the exogenous input models."""

import jax.numpy as jnp
import numpy as np

from smojax import STATUS_OK, scenario, simulate
from smojax.engine.metrics import Bands, finalize, init, update
from smojax.engine.state import Diagnostics
from smojax.physics.uncertainty import HumanForce, Wall, human_force, theta_extra, theta_s1, theta_s2, wall_force


def _run_metrics(err_mm, dt, bands, tau=None):
    """Fold a scalar task-error sequence (mm, along x) through the accumulator."""
    acc = init(jnp.float64)
    z = jnp.zeros((2, 2))
    for k, e in enumerate(err_mm):
        eps = jnp.array([[e * 1e-3, 0.0], [-e * 1e-3, 0.0]])
        t_k = tau[k] if tau is not None else z
        d = Diagnostics(tau=t_k, theta_r=z, theta_err=z, e=z, eps=eps, x=z, xtilde=z, f_ext=z)
        acc = update(acc, d, k * dt, dt, bands)
    return finalize(acc, dt, "task")


def _bands(abs_mm=1.0, rel=0.0):
    return Bands(jnp.asarray(abs_mm), jnp.asarray(1e-3), jnp.asarray(rel), jnp.asarray(0.0), jnp.asarray(200.0))


def test_settling_time_is_the_first_sample_after_the_last_exit():
    err = [10.0, 5.0, 0.5, 2.0, 0.9, 0.5, 0.2, 0.1]  # last outside the 1 mm band: sample 3
    m = _run_metrics(err, 0.1, _bands())
    np.testing.assert_allclose(float(m.t_settle_s), 0.4)
    np.testing.assert_allclose(float(m.eps_ss_mm), np.mean([0.9, 0.5, 0.2, 0.1]))
    np.testing.assert_allclose(float(m.eps_d_mm), np.mean(err))
    np.testing.assert_allclose(float(m.eps_peak_mm), 10.0)
    np.testing.assert_allclose(float(m.iae_task_mm_s), 0.1 * sum(err))
    np.testing.assert_allclose(float(m.itae_task_mm_s2), sum(0.1 * k * 0.1 * e for k, e in enumerate(err)))


def test_relative_band_and_never_settling():
    err = [10.0, 4.0, 3.0, 2.5]
    m = _run_metrics(err, 0.1, _bands(abs_mm=0.1, rel=0.3))  # band = max(0.1, 3.0) mm
    np.testing.assert_allclose(float(m.t_settle_s), 0.2)
    m = _run_metrics(err, 0.1, _bands(abs_mm=0.1, rel=0.0))
    assert np.isinf(float(m.t_settle_s)) and np.isnan(float(m.eps_ss_mm))


def test_chattering_is_total_variation_of_tau():
    taus = [jnp.full((2, 2), v) for v in (0.0, 1.0, -1.0, -1.0)]
    m = _run_metrics([1.0] * 4, 0.1, _bands(), tau=taus)
    np.testing.assert_allclose(float(m.tv_tau_Nm), 4 * (1.0 + 2.0 + 0.0))
    np.testing.assert_allclose(float(m.effort_N2m2s), 0.1 * 4 * (0 + 1 + 1 + 1))
    np.testing.assert_allclose(float(m.tau_peak_Nm), 1.0)


def test_human_force_windows_and_theta_terms():
    h = HumanForce(jnp.array([1.0, 3.0]), jnp.array([2.0, 4.0]), jnp.array([[1.0, 0.0], [0.0, -2.0]]))
    np.testing.assert_allclose(human_force(h, 0.5), [0, 0])
    np.testing.assert_allclose(human_force(h, 1.0), [1, 0])
    np.testing.assert_allclose(human_force(h, 3.5), [0, -2])
    np.testing.assert_allclose(human_force(h, 4.0), [0, 0])
    assert float(theta_extra(theta_s1(), 1.99)) == 0.0 and float(theta_extra(theta_s1(), 2.0)) == 0.4
    np.testing.assert_allclose(float(theta_extra(theta_s2(), 1.0)), 0.03 * np.sin(0.5 * np.pi + 0.7))


def test_wall_pushes_back_only_inside():
    w = Wall(jnp.asarray(1.0), jnp.array([1.0, 0.0]), jnp.asarray(0.5), jnp.asarray(1000.0), jnp.asarray(10.0))
    np.testing.assert_allclose(wall_force(w, jnp.array([0.4, 0.0]), jnp.array([1.0, 0.0])), [0, 0])
    np.testing.assert_allclose(wall_force(w, jnp.array([0.51, 0.0]), jnp.array([0.2, 0.0])), [-12.0, 0.0])
    np.testing.assert_allclose(wall_force(w, jnp.array([0.51, 0.0]), jnp.array([-5.0, 0.0])), [0, 0])  # no pulling
    off = w._replace(enabled=jnp.asarray(0.0))
    np.testing.assert_allclose(wall_force(off, jnp.array([0.6, 0.0]), jnp.zeros(2)), [0, 0])


def test_remote_stops_at_a_stiff_wall():
    """Theorem 3 set-up: a wall between the remote and the meeting point holds the remote back."""
    p, cfg = scenario("s1", horizon=4.0, save_every=100)
    wall = Wall(jnp.asarray(1.0), jnp.array([1.0, 0.0]), jnp.asarray(0.3), jnp.asarray(5000.0), jnp.asarray(50.0))
    r = simulate(p._replace(wall=wall), cfg)
    assert int(r.status) == STATUS_OK
    xb = np.asarray(r.traj.diag.x)[:, 1, 0]
    assert xb.max() < 0.3 + 0.01  # penetration below 1 cm
    free = simulate(p, cfg)
    assert float(np.asarray(free.traj.diag.x)[-1, 1, 0]) > 0.4  # without the wall it goes further


def test_exact_sign_option_runs():
    p, cfg = scenario("s1", sign="exact", horizon=4.0)
    r = simulate(p, cfg)
    assert int(r.status) == STATUS_OK and float(r.metrics.t_settle_s) < 5.0
