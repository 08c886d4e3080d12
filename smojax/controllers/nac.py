"""NAC baseline: task-space adaptive bilateral control with uncertain kinematics and dynamics.

A reconstruction in the adaptive-Jacobian, passivity-based family (Slotine-Li
reference velocities; Cheah-style kinematic adaptation), labelled as such in
docs/baselines.md. Per robot ``i``, with the reference of :mod:`._taskref` built on the
*estimated* Jacobian ``Jhat = J(q; theta_k_hat)``::

    tau_i        = Y_d(q, qd, qd_r, qdd_r) theta_d_hat + b_hat - Kd s + Jhat^T Kp eps_i
    theta_d_hat' = -gamma_d Y_d^T s                       (dynamics: d1..d4, grav eps2)
    theta_k_hat' =  gamma_k Y_k(q, qd)^T Kp eps_i          (kinematics: link lengths)
    b_hat'       = -gamma_b s                              (variant "bias" only)

Variant ``"bias"`` adds a constant-torque column per joint (integral action), which
rejects S1's constant lumped torque; ``"default"`` has none. Initial estimates are the
nominal model (the same prior knowledge SMOBC has: Table 1 dynamics, nominal lengths).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from smojax._types import Array
from smojax._rules import NONNEG, POSITIVE, leaf_rules
from smojax.controllers._common import matvec, transpose
from smojax.controllers._taskref import task_reference
from smojax.controllers.protocol import Context, Controller, Measurements
from smojax.physics.model import (
    dynamic_parameters_ext,
    dynamic_regressor,
    jacobian,
    jacobian_dot,
    kinematic_regressor,
    mass_matrix,
)
from smojax.physics.robots import with_link_lengths

VARIANTS = ("default", "bias")


@leaf_rules(
    lam=POSITIVE, Kd=POSITIVE, Kp=POSITIVE, gamma_d=NONNEG, gamma_k=NONNEG, gamma_b=NONNEG,
    rho=NONNEG,
)
class NACGains(NamedTuple):
    """NAC gains; per-robot leaves (2,).

    Attributes:
      lam: reference gain [1/s]. Kd: damping [N m s/rad]. Kp: task spring [N/m].
      gamma_d: dynamic adaptation gain. gamma_k: kinematic adaptation gain.
      gamma_b: bias adaptation gain. rho: DLS damping [m] (scalar).
    """

    lam: Array
    Kd: Array
    Kp: Array
    gamma_d: Array
    gamma_k: Array
    gamma_b: Array
    rho: Array


class NACState(NamedTuple):
    """Estimates: ``theta_d`` (2, 5), ``theta_k`` = link lengths (2, 2), ``bias`` (2, 2) [N m]."""

    theta_d: Array
    theta_k: Array
    bias: Array


def default_gains() -> NACGains:
    """smojax's NAC gains (docs/baselines.md): lam = 3, Kd = 20, Kp = 100, gamma_d = 5, gamma_k = 0.01, gamma_b = 20."""
    f = lambda v: jnp.full(2, v)  # noqa: E731
    return NACGains(f(3.0), f(20.0), f(100.0), f(5.0), f(0.01), f(20.0), jnp.asarray(1e-3))


def init(g: NACGains, m: Measurements, ctx: Context) -> NACState:
    """Nominal estimates: Table 1 dynamics, the nominal link lengths."""
    if ctx.variant not in VARIANTS:
        raise ValueError(f"nac variant: got {ctx.variant!r}; allowed: {', '.join(VARIANTS)}")
    theta_d = jax.vmap(dynamic_parameters_ext)(ctx.robot)
    theta_k = jnp.stack([ctx.nominal.l1, ctx.nominal.l2], axis=-1)
    return NACState(theta_d, theta_k, jnp.zeros_like(theta_k))


def torque(g: NACGains, m: Measurements, st: NACState, ctx: Context) -> tuple[Array, NACState]:
    """NAC torque (2, 2) and the estimates' time derivatives."""
    robot, variant = ctx.robot, ctx.variant
    est = with_link_lengths(robot, st.theta_k[:, 0], st.theta_k[:, 1])
    jh = jax.vmap(jacobian)(est, m.q)
    jh_dot = jax.vmap(jacobian_dot)(est, m.q, m.qd)
    ref = task_reference(m.x, m.qd, jh, jh_dot, g.lam, g.rho)
    Y = jax.vmap(dynamic_regressor)(robot.grav, m.q, m.qd, ref.qd_r, ref.qdd_r)  # (2, 2, 5)
    Yk = jax.vmap(kinematic_regressor)(m.q, m.qd)
    spring = g.Kp[:, None] * ref.eps
    use_bias = 1.0 if variant == "bias" else 0.0
    tau = jnp.einsum("rjp,rp->rj", Y, st.theta_d) + use_bias * st.bias - g.Kd[:, None] * ref.s
    tau = tau + matvec(transpose(jh), spring)
    d_theta_d = -g.gamma_d[:, None] * jnp.einsum("rjp,rj->rp", Y, ref.s)
    d_theta_k = g.gamma_k[:, None] * jnp.einsum("rjp,rj->rp", Yk, spring)
    d_bias = -use_bias * g.gamma_b[:, None] * ref.s
    return tau, NACState(d_theta_d, d_theta_k, d_bias)


CONTROLLER = Controller(
    name="nac",
    default_gains=default_gains,
    init=init,
    torque=torque,
    variants=VARIANTS,
    space="task",
    label="NAC",
    description="adaptive-Jacobian, passivity-based baseline (a reconstruction, docs/baselines.md)",
)


def lyapunov(g: NACGains, robot, q, qd, x, st: NACState, theta_true: Array) -> Array:
    """``V = sum_i s_i^T H_i s_i / 2 + Kp |eps_a|^2 / 2 + sum_i |theta_d - theta_hat|^2 / (2 gamma_d)``.

    Non-increasing along the closed loop when the kinematics are exact and not adapted
    (``gamma_k = 0``, ``rho = 0``) and there is no uncertainty (docs/baselines.md).
    """
    est = with_link_lengths(robot, st.theta_k[:, 0], st.theta_k[:, 1])
    jh = jax.vmap(jacobian)(est, q)
    ref = task_reference(x, qd, jh, jnp.zeros_like(jh), g.lam, g.rho)
    H = jax.vmap(mass_matrix)(robot, q)
    kin = 0.5 * jnp.sum(ref.s * matvec(H, ref.s))
    err = theta_true - st.theta_d
    return kin + 0.5 * g.Kp[0] * jnp.sum(ref.eps[0] ** 2) + 0.5 * jnp.sum(err**2 / g.gamma_d[:, None])
