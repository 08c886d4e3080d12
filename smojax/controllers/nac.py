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

from smojax._math import ordered_sum
from smojax._types import Array, host_array
from smojax._rules import NONNEG, POSITIVE, leaf_rules
from smojax.controllers._common import matvec, transpose
from smojax._algebra import Vec2, vec, zeros_vec
from smojax.controllers._taskref import task_reference, task_reference_c
from smojax.controllers.protocol import ComponentLaw, Context, Controller, Measurements, View
from smojax.physics import components as pc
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
    f = lambda v: host_array([v, v])  # noqa: E731  (built on the host: no XLA program to compile)
    return NACGains(f(3.0), f(20.0), f(100.0), f(5.0), f(0.01), f(20.0), host_array(1e-3))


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
    tau = ordered_sum(Y * st.theta_d[:, None, :]) + use_bias * st.bias - g.Kd[:, None] * ref.s
    tau = tau + matvec(transpose(jh), spring)
    d_theta_d = -g.gamma_d[:, None] * jnp.einsum("rjp,rj->rp", Y, ref.s)
    d_theta_k = g.gamma_k[:, None] * jnp.einsum("rjp,rj->rp", Yk, spring)
    d_bias = -use_bias * g.gamma_b[:, None] * ref.s
    return tau, NACState(d_theta_d, d_theta_k, d_bias)


# ----------------------------------------------------------------------------- component form


class NACStateC(NamedTuple):
    """One robot's estimates in component form: ``theta_d`` (five scalars), ``theta_k`` and ``bias`` (Vec2)."""

    theta_d: tuple
    theta_k: Vec2
    bias: Vec2


def init_c(g: NACGains, i: int, v: View, ctx: Context) -> NACStateC:
    """:func:`init` for robot ``i`` in component form."""
    if ctx.variant not in VARIANTS:
        raise ValueError(f"nac variant: got {ctx.variant!r}; allowed: {', '.join(VARIANTS)}")
    r = pc.robot_of(ctx.robot, i)
    d = pc.dyn(r)
    theta_d = (d.d1, d.d2, d.d3, d.d4, r.grav * r.eps2)
    return NACStateC(theta_d, Vec2(ctx.nominal.l1[i], ctx.nominal.l2[i]), zeros_vec(v.own.q.x))


def torque_c(g: NACGains, i: int, v: View, z, ctx: Context):
    """:func:`torque` for robot ``i`` in component form: ``(tau_i, dz_i)``."""
    own, oth = v.own, v.other
    st, st_j = z[i], z[1 - i]
    lk, lk_j = st.theta_k, st_j.theta_k
    jh = pc.jacobian(lk.x, lk.y, own.trig)
    jh_dot = pc.jacobian_dot(lk.x, lk.y, own.trig, own.qd)
    vhat_j = pc.jacobian(lk_j.x, lk_j.y, oth.trig) @ oth.qd
    ref = task_reference_c(own.x, oth.x, own.qd, jh, jh_dot, vhat_j, g.lam[i], g.rho)
    row1, row2 = pc.dynamic_regressor(ctx.robot.grav[i], own.trig, own.qd, ref.qd_r, ref.qdd_r)
    Yk = pc.kinematic_regressor(own.trig, own.qd)
    spring = g.Kp[i] * ref.eps
    use_bias = 1.0 if ctx.variant == "bias" else 0.0
    yth = Vec2(sum(y * t for y, t in zip(row1, st.theta_d)), sum(y * t for y, t in zip(row2, st.theta_d)))
    tau = yth + use_bias * st.bias - g.Kd[i] * ref.s + jh.T @ spring
    d_theta_d = tuple(-g.gamma_d[i] * (a * ref.s.x + b * ref.s.y) for a, b in zip(row1, row2))
    d_theta_k = g.gamma_k[i] * (Yk.T @ spring)
    d_bias = (-use_bias * g.gamma_b[i]) * ref.s
    return tau, NACStateC(d_theta_d, d_theta_k, d_bias)


def _to_array(z: NACStateC) -> NACState:
    return NACState(jnp.stack(z.theta_d, -1), z.theta_k.array(), z.bias.array())


def _from_array(a: NACState) -> NACStateC:
    return NACStateC(tuple(a.theta_d[..., k] for k in range(a.theta_d.shape[-1])), vec(a.theta_k), vec(a.bias))


CONTROLLER = Controller(
    name="nac",
    default_gains=default_gains,
    init=init,
    torque=torque,
    variants=VARIANTS,
    space="task",
    label="NAC",
    description="adaptive-Jacobian, passivity-based baseline (a reconstruction, docs/baselines.md)",
    components=ComponentLaw(torque=torque_c, init=init_c, to_array=_to_array, from_array=_from_array),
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
