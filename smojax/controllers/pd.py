"""P+d baseline: the classical passivity-based bilateral coordination, no observers.

Variant ``"task"`` (default; for the task-space scenarios) is the transpose-Jacobian
form, ``"joint"`` the joint-space form (Nuno-Ortega style), both with gravity
compensation from the nominal model (printed gravity)::

    task:   tau_i = Jbar_i^T Kp eps_i - Kd qd_i + g_nom(q_i)
    joint:  tau_i = Kp_j e_i        - Kd qd_i + g_nom(q_i)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from smojax._types import Array, host_array
from smojax._rules import NONNEG, POSITIVE, leaf_rules
from smojax.controllers._common import matvec, other, transpose
from smojax._algebra import zeros_vec
from smojax.controllers.protocol import ComponentLaw, Context, Controller, Measurements, View
from smojax.physics import components as pc
from smojax.physics.model import gravity

VARIANTS = ("task", "joint")


@leaf_rules(Kp=NONNEG, Kp_joint=NONNEG, Kd=POSITIVE)
class PDGains(NamedTuple):
    """P+d gains; per-robot leaves (2,): ``Kp`` task spring [N/m], ``Kp_joint`` [N m/rad], ``Kd`` [N m s/rad]."""

    Kp: Array
    Kp_joint: Array
    Kd: Array


def default_gains() -> PDGains:
    """Kp = 1000 N/m (task), Kp_joint = 50 N m/rad, Kd = 50 N m s/rad (docs/baselines.md)."""
    return PDGains(host_array([1000.0, 1000.0]), host_array([50.0, 50.0]), host_array([50.0, 50.0]))


def torque(g: PDGains, m: Measurements, z: Array, ctx: Context) -> tuple[Array, Array]:
    """P+d torque (2, 2); the controller is stateless (``dz = 0``)."""
    variant = ctx.variant
    g_nom = jax.vmap(gravity)(ctx.robot, m.q)
    if variant == "task":
        spring = matvec(transpose(m.jbar), g.Kp[:, None] * (other(m.x) - m.x))
    elif variant == "joint":
        spring = g.Kp_joint[:, None] * (other(m.q) - m.q)
    else:
        raise ValueError(f"pd variant: got {variant!r}; allowed: {', '.join(VARIANTS)}")
    return spring - g.Kd[:, None] * m.qd + g_nom, jnp.zeros_like(z)


def init_c(g: PDGains, i: int, v: View, ctx: Context):
    return zeros_vec(v.own.q.x)


def torque_c(g: PDGains, i: int, v: View, z, ctx: Context):
    """:func:`torque` for robot ``i`` in component form."""
    own, oth = v.own, v.other
    r = pc.robot_of(ctx.robot, i)
    g_nom = pc.gravity(r, pc.dyn(r), own.trig)
    if ctx.variant == "task":
        spring = own.jbar.T @ (g.Kp[i] * (oth.x - own.x))
    elif ctx.variant == "joint":
        spring = g.Kp_joint[i] * (oth.q - own.q)
    else:
        raise ValueError(f"pd variant: got {ctx.variant!r}; allowed: {', '.join(VARIANTS)}")
    return spring - g.Kd[i] * own.qd + g_nom, zeros_vec(own.q.x)


CONTROLLER = Controller(
    name="pd",
    default_gains=default_gains,
    torque=torque,
    variants=VARIANTS,
    space={"task": "task", "joint": "joint"},
    label="P+d",
    description="passivity-based P+d coordination with gravity compensation, no observers",
    components=ComponentLaw(torque=torque_c, init=init_c),
)
