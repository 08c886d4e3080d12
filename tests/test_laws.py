"""Analytic properties of the observers and the well-posed control laws."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import scenario
from smojax._math import phi, spow
from smojax.controllers import smobc_joint, smobc_task
from smojax.controllers._common import matvec
from smojax.engine.integrators import full_derivative
from smojax.physics.model import coriolis_matrix, end_effector, gravity, jacobian, mass_matrix
from smojax.physics.observers import smo_delta_dot
from smojax.engine.state import State
from smojax.engine.step import _context, _measure, vector_field
from smojax.physics.uncertainty import no_uncertainty

_pair = jax.vmap


def _random_state(seed, n=8):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = jnp.asarray(rng.uniform(-1.5, 1.5, (2, 2)))
        qd = jnp.asarray(rng.normal(0, 1, (2, 2)))
        yield q, qd


def test_observer_error_identity_and_plant_equation():
    """H chi' = Theta_r - Theta (eq. (34)) and the plant equation, at random states."""
    p, cfg = scenario("task")
    rng = np.random.default_rng(1)
    for q, qd in _random_state(2):
        delta = qd + jnp.asarray(rng.normal(0, 0.05, (2, 2)))
        x = State(q, qd, delta, jnp.zeros((2, 2)), jnp.zeros((2, 2)))
        t = jnp.asarray(6.0)  # human force on
        dx, st, d = vector_field(t, x, p, cfg)
        full = full_derivative(x, dx, st)
        H = _pair(mass_matrix)(p.robot, q)
        chi_dot = full.qd - full.delta
        np.testing.assert_allclose(matvec(H, chi_dot), d.theta_err, rtol=1e-9, atol=1e-9)
        # the split used by the integrators recombines to eq. (17) exactly
        J_true = _pair(jacobian)(p.robot, q)
        tau_in = d.tau + jnp.einsum("rji,rj->ri", J_true, d.f_ext)
        C_obs = _pair(coriolis_matrix)(p.robot, q, qd)
        np.testing.assert_allclose(full.delta, smo_delta_dot(p.smo, H, C_obs, qd - delta, delta, tau_in), rtol=1e-9, atol=1e-9)
        # plant: (1+rH) H qdd + (1+rC) C qd + g + Fc + theta_s - d = tau + J^T f
        unc = p.unc
        C = _pair(coriolis_matrix)(p.robot, q, qd)
        g = _pair(gravity)(p.robot, q)
        J = _pair(jacobian)(p.robot, q)
        fric = unc.viscous * qd + unc.coulomb * jnp.tanh(qd / unc.coulomb_vel[:, None])
        dist = unc.dist_amp * jnp.sin(unc.dist_freq * t + unc.dist_phase)
        lhs = (1 + unc.rel_H)[:, None] * matvec(H, full.qd) + (1 + unc.rel_C)[:, None] * matvec(C, qd) + g + fric - dist
        rhs = d.tau + jnp.einsum("rji,rj->ri", J, d.f_ext)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-9)


def _exact_closed_loop(p, cfg, torque_fn):
    """qdd with exact compensation: nominal plant, no gravity/uncertainty, Theta_r == Theta == 0."""

    def qdd(q, qd):
        x = State(q, qd, qd, _pair(end_effector)(p.robot, q), jnp.zeros((2, 2)))  # Xtilde = 0
        m, _, _, _ = _measure(jnp.zeros(()), x, p, cfg)
        tau, _ = torque_fn(m)
        return jnp.linalg.solve(m.H, (tau - matvec(m.C, qd))[..., None])[..., 0]

    return qdd


def test_passive_joint_law_lyapunov_identity():
    """dV/dt = -sum(k3 s^T [s]^sigma + k1 k2 e^T Phi(e)) for V = sum s^T H s / 2 + k2 |e_a|^2 / 2."""
    p, cfg = scenario("joint")
    p = p._replace(unc=no_uncertainty())
    g = p.gains.joint
    qdd = _exact_closed_loop(p, cfg, lambda m: smobc_joint.torque(g, m, jnp.zeros((2, 2)), _context(p, cfg)))
    k1, k2, k3 = float(g.k1[0]), float(g.k2[0]), float(g.k3[0])

    def V(q, qd):
        e = q[::-1] - q
        s = k1 * phi(e, g.sigma2, g.lam) - qd
        H = _pair(mass_matrix)(p.robot, q)
        return 0.5 * jnp.sum(s * matvec(H, s)) + 0.5 * k2 * jnp.sum(e[0] ** 2)

    for q, qd in _random_state(3):
        _, vdot = jax.jvp(V, (q, qd), (qd, qdd(q, qd)))
        e = q[::-1] - q
        s = k1 * phi(e, g.sigma2, g.lam) - qd
        expect = -jnp.sum(k3 * s * spow(s, g.sigma2)) - k1 * k2 * jnp.sum(e * phi(e, g.sigma2, g.lam))
        np.testing.assert_allclose(vdot, expect, rtol=1e-9, atol=1e-10)
        assert float(vdot) <= 0.0


def test_passive_task_law_lyapunov_identity():
    """dV/dt = -sum(k5 S^T [S]^sigma + k6 k4c eps^T Phi(eps)), V = sum S^T H S / 2 + k6 |eps_a|^2 / 2.

    Exact kinematics (no Delta J), exact compensation, rho = 0.
    """
    p, cfg = scenario("s1")
    p = p._replace(unc=no_uncertainty(), gains=p.gains.replace(task=p.gains.task._replace(rho=jnp.asarray(0.0))))
    g = p.gains.task
    qdd = _exact_closed_loop(p, cfg, lambda m: smobc_task.torque(g, m, jnp.zeros((2, 2)), _context(p, cfg)))
    k4c, k5, k6 = float(g.k4c[0]), float(g.k5[0]), float(g.k6[0])

    def V(q, qd):
        X = _pair(end_effector)(p.robot, q)
        eps = X[::-1] - X
        J = _pair(jacobian)(p.robot, q)
        qhat = jnp.linalg.solve(J, (k4c * phi(eps, g.sigma4, g.lam))[..., None])[..., 0]
        S = qd - qhat
        H = _pair(mass_matrix)(p.robot, q)
        return 0.5 * jnp.sum(S * matvec(H, S)) + 0.5 * k6 * jnp.sum(eps[0] ** 2), (S, eps)

    for q, qd in _random_state(4):
        q = q.at[:, 1].set(jnp.clip(q[:, 1], 0.4, 2.5))  # away from singular elbows
        (_, (S, eps)), (vdot, _) = jax.jvp(V, (q, qd), (qd, qdd(q, qd)))
        expect = -jnp.sum(k5 * S * spow(S, g.sigma4)) - k6 * k4c * jnp.sum(eps * phi(eps, g.sigma4, g.lam))
        np.testing.assert_allclose(vdot, expect, rtol=1e-8, atol=1e-9)
        assert float(vdot) <= 0.0


@pytest.mark.parametrize("exact", [False, True])
def test_smo_frozen_gain_matches_output(exact):
    from smojax.physics.observers import (
        default_kobs_gains,
        kobs_injection,
        kobs_stiff_gain,
        kobs_terms,
        paper_smo_gains,
        smo_output,
        smo_stiff_gain,
        smo_terms,
    )

    g = paper_smo_gains()
    chi = jnp.array([[0.3, -1e-4], [2e-6, -0.02]])
    C = jnp.zeros((2, 2, 2))
    np.testing.assert_allclose(-smo_stiff_gain(g, chi, exact) * chi, smo_output(g, C, chi, exact), rtol=1e-12)
    th, G = smo_terms(g, C, chi, exact)
    np.testing.assert_allclose(th, smo_output(g, C, chi, exact), rtol=1e-12)
    np.testing.assert_allclose(G, smo_stiff_gain(g, chi, exact), rtol=1e-12)
    k = default_kobs_gains()
    xt, nq = jnp.array([[1e-3, -2e-7], [0.0, 5e-5]]), jnp.array([0.7, 1.3])
    inj, Gx = kobs_terms(k, xt, nq, exact)
    np.testing.assert_allclose(inj, kobs_injection(k, xt, nq, exact), rtol=1e-12)
    np.testing.assert_allclose(Gx * xt, -inj, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(Gx, kobs_stiff_gain(k, xt, nq, exact), rtol=1e-12)
