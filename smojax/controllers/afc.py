"""AFC baseline: adaptive fuzzy approximation of the unknown dynamics, task-space bilateral.

A reconstruction (docs/baselines.md) in the adaptive-fuzzy family: the unknown
``H qdd_r + C qd_r + g`` of each joint is approximated by ``W_j^T xi(q)`` with
normalised Gaussian memberships on a fixed grid over ``(q1, q2)`` (``N_MF`` per joint,
``N_MF**2`` rules), adapted with sigma-modification; a boundary-layer robust term
covers the approximation error. The reference is :mod:`._taskref` on the *nominal*
Jacobian (no kinematic adaptation)::

    tau_i = W_i xi(q_i) - Kd s - k_r sat(s / phi) + Jbar^T Kp eps_i
    W_i'  = -gamma (s xi^T + sigma W_i)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from smojax._math import ordered_sum
from smojax._types import Array, host_array
from smojax._rules import NONNEG, POSITIVE, leaf_rules
from smojax.controllers._common import matvec, transpose
from smojax._algebra import Vec2
from smojax.controllers._taskref import task_reference, task_reference_c
from smojax.controllers.protocol import ComponentLaw, Context, Controller, Measurements, View

N_MF = 5  # memberships per joint angle: 25 rules per robot
VARIANTS = ("default",)
# membership centres over (-pi, pi), float32 as they have always been; NumPy, so that importing
# smojax runs no JAX computation (host devices are configured before the first one)
_CENTERS = np.linspace(-np.pi, np.pi, N_MF).astype(np.float32)


@leaf_rules(
    lam=POSITIVE, Kd=POSITIVE, Kp=POSITIVE, gamma=NONNEG, sigma=NONNEG, k_r=NONNEG, phi=POSITIVE,
    width=POSITIVE, rho=NONNEG,
)
class AFCGains(NamedTuple):
    """AFC gains; per-robot leaves (2,).

    Attributes:
      lam: reference gain [1/s]. Kd: damping [N m s/rad]. Kp: task spring [N/m].
      gamma: adaptation gain. sigma: sigma-modification [1/s]. k_r: robust gain [N m].
      phi: boundary-layer width [rad/s] (scalar). width: membership width [rad] (scalar).
      rho: DLS damping [m] (scalar).
    """

    lam: Array
    Kd: Array
    Kp: Array
    gamma: Array
    sigma: Array
    k_r: Array
    phi: Array
    width: Array
    rho: Array


def default_gains() -> AFCGains:
    """smojax's AFC gains (docs/baselines.md): lam = 3, Kd = 20, Kp = 100, gamma = 1000, sigma = 1e-4, k_r = 5."""
    f = lambda v: host_array([v, v])  # noqa: E731  (built on the host: no XLA program to compile)
    return AFCGains(f(3.0), f(20.0), f(100.0), f(1000.0), f(1e-4), f(5.0), host_array(0.05),
                    host_array(2 * np.pi / (N_MF - 1)), host_array(1e-3))


def basis(q: Array, width) -> Array:
    """Normalised Gaussian memberships xi(q), shape (N_MF**2,) for one robot (sum 1)."""
    return _basis(q[0], q[1], width)


def _basis(q1, q2, width) -> Array:
    c = jnp.asarray(_CENTERS, jnp.result_type(q1))  # exact: float32 values widened
    # times the reciprocal, written out: XLA rewrites a division by a broadcast width into this
    # product, but under shard_map (several devices) it left one of the two divisions as it was
    # (a last-bit difference between device counts)
    inv = 1.0 / width
    g1 = jnp.exp(-0.5 * ((q1 - c) * inv) ** 2)
    g2 = jnp.exp(-0.5 * ((q2 - c) * inv) ** 2)
    w = (g1[:, None] * g2[None, :]).reshape(-1)
    return w / ordered_sum(w)


def init(g: AFCGains, m: Measurements, ctx: Context) -> Array:
    """Weights W (2 robots, 2 joints, N_MF**2 rules), zero."""
    if ctx.variant not in VARIANTS:
        raise ValueError(f"afc variant: got {ctx.variant!r}; allowed: {', '.join(VARIANTS)}")
    return jnp.zeros(m.q.shape + (N_MF * N_MF,), m.q.dtype)


def torque(g: AFCGains, m: Measurements, W: Array, ctx: Context) -> tuple[Array, Array]:
    """AFC torque (2, 2) and dW/dt."""
    ref = task_reference(m.x, m.qd, m.jbar, m.jbar_dot, g.lam, g.rho)
    xi = jax.vmap(basis, in_axes=(0, None))(m.q, g.width)  # (2, R)
    sat = jnp.clip(ref.s / g.phi, -1.0, 1.0)
    tau = ordered_sum(W * xi[:, None, :]) - g.Kd[:, None] * ref.s - g.k_r[:, None] * sat
    tau = tau + matvec(transpose(m.jbar), g.Kp[:, None] * ref.eps)
    dW = -g.gamma[:, None, None] * (ref.s[:, :, None] * xi[:, None, :] + g.sigma[:, None, None] * W)
    return tau, dW


# ----------------------------------------------------------------------------- component form
# Robot i's weights are a Vec2 of the two joints' (N_MF**2,) weight vectors.


def init_c(g: AFCGains, i: int, v: View, ctx: Context) -> Vec2:
    if ctx.variant not in VARIANTS:
        raise ValueError(f"afc variant: got {ctx.variant!r}; allowed: {', '.join(VARIANTS)}")
    z = jnp.zeros(jnp.shape(v.own.q.x) + (N_MF * N_MF,), v.own.q.x.dtype)
    return Vec2(z, z)


def torque_c(g: AFCGains, i: int, v: View, W: Vec2, ctx: Context):
    """:func:`torque` for robot ``i`` in component form: ``(tau_i, dW_i)``."""
    own, oth = v.own, v.other
    ref = task_reference_c(own.x, oth.x, own.qd, own.jbar, own.jbar_dot, oth.jbar @ oth.qd, g.lam[i], g.rho)
    xi = _basis(own.q.x, own.q.y, g.width)
    Wi = W[i]
    sat = ref.s.map(lambda c: jnp.clip(c / g.phi, -1.0, 1.0))
    wxi = Vec2(ordered_sum(Wi.x * xi), ordered_sum(Wi.y * xi))
    tau = wxi - g.Kd[i] * ref.s - g.k_r[i] * sat + own.jbar.T @ (g.Kp[i] * ref.eps)
    dW = -g.gamma[i] * (Vec2(ref.s.x * xi, ref.s.y * xi) + g.sigma[i] * Wi)
    return tau, dW


def _to_array(W: Vec2):
    return jnp.stack([W.x, W.y], -2)


def _from_array(a) -> Vec2:
    return Vec2(a[..., 0, :], a[..., 1, :])


CONTROLLER = Controller(
    name="afc",
    default_gains=default_gains,
    init=init,
    torque=torque,
    variants=VARIANTS,
    space="task",
    label="AFC",
    description="adaptive fuzzy baseline, 25 rules, sigma-modification (a reconstruction, docs/baselines.md)",
    components=ComponentLaw(torque=torque_c, init=init_c, to_array=_to_array, from_array=_from_array),
)
