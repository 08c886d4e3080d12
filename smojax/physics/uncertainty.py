"""Exogenous inputs and model uncertainty, all as sweepable array leaves.

Where each term enters the plant of robot ``i`` (eqs. (4)-(5), (9)-(10))::

    (1 + rel_H) H(q) qdd + (1 + rel_C) C(q, qd) qd + g(q) + F_c(qd)
        + theta_s(t) 1 - d(t) = tau + J(q)^T f_ext

* ``rel_H``, ``rel_C``: relative inertia/Coriolis uncertainty (``Delta H = rel_H H``).
* ``F_c``: viscous plus smooth Coulomb friction ``b qd + f_c tanh(qd / v_c)``.
* ``d(t)``: sinusoidal disturbance per joint.
* ``theta_s(t)``: the S1 step / S2 sinusoid of Section 4.3, added to the lumped
  unknown torque Theta of *both* robots on *every* joint (the paper says only that
  "the teleoperators undergo the dynamic uncertainty"; docs/paper-notes.md, P14).
* ``f_ext``: the human force on the local end effector (piecewise constant,
  Section 4.2) and the environment force of a spring-damper wall on the remote one.
* Kinematic uncertainty: the controller's nominal link lengths are
  ``(1 + rel_l) l``, so ``Delta J = J - Jbar`` (eq. (12)).

All leaves carry a leading robot axis of size 2 where per-robot values make sense.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from smojax import _elementary
from smojax._math import ordered_sum
from smojax._types import Array, host_array, is_concrete
from smojax._rules import FREE, NONNEG, POSITIVE, RELATIVE, leaf_rules


@leaf_rules(
    rel_H=RELATIVE, rel_C=RELATIVE, viscous=NONNEG, coulomb=NONNEG, coulomb_vel=POSITIVE,
    dist_amp=NONNEG, dist_freq=NONNEG, dist_phase=FREE, rel_l1=RELATIVE, rel_l2=RELATIVE,
    rel_m=RELATIVE, rel_I=RELATIVE, rel_lc2=RELATIVE,
)
class Uncertainty(NamedTuple):
    """Per-robot model uncertainty (leading axis = robot).

    Attributes:
      rel_H: (2,) relative inertia error of the plant vs the nominal model [-].
      rel_C: (2,) relative Coriolis error [-].
      viscous: (2, 2) viscous friction per joint [N m s/rad].
      coulomb: (2, 2) Coulomb friction level per joint [N m].
      coulomb_vel: (2,) velocity scale of the tanh-smoothed Coulomb term [rad/s].
      dist_amp, dist_freq, dist_phase: (2, 2) disturbance ``amp sin(freq t + phase)``
        [N m], [rad/s], [rad].
      rel_l1, rel_l2: (2,) relative error of the controller's nominal link lengths [-].
      rel_m: (2, 2) relative error of the plant's link masses ``(m1, m2)`` vs Table 1 [-].
      rel_I: (2, 2) relative error of the plant's link inertias ``(I1, I2)`` [-].
      rel_lc2: (2,) relative error of the plant's link-2 centre-of-mass distance ``l3`` [-].
        These three perturb the plant only (its H, C and g); the controllers and the
        observers keep Table 1's values, so they act as parametric uncertainty.
    """

    rel_H: Array
    rel_C: Array
    viscous: Array
    coulomb: Array
    coulomb_vel: Array
    dist_amp: Array
    dist_freq: Array
    dist_phase: Array
    rel_l1: Array
    rel_l2: Array
    rel_m: Array = np.zeros((2, 2))  # NumPy defaults: importing smojax computes nothing with JAX
    rel_I: Array = np.zeros((2, 2))
    rel_lc2: Array = np.zeros(2)


@leaf_rules(step_amp=FREE, step_time=FREE, sin_amp=FREE, sin_freq=FREE, sin_phase=FREE)
class ThetaScenario(NamedTuple):
    """Extra lumped torque of Section 4.3 (S1 step and S2 sinusoid) [N m].

    ``theta_s(t) = step_amp 1[t >= step_time] + sin_amp sin(sin_freq t + sin_phase)``.
    """

    step_amp: Array
    step_time: Array
    sin_amp: Array
    sin_freq: Array
    sin_phase: Array


@leaf_rules(t_on=FREE, t_off=FREE, force=FREE)
class HumanForce(NamedTuple):
    """Piecewise-constant operator force on the local end effector (Section 4.2).

    Attributes:
      t_on, t_off: (W,) window start/end times [s].
      force: (W, 2) task-space force in each window [N].
    """

    t_on: Array
    t_off: Array
    force: Array


@leaf_rules(enabled=FREE, normal=FREE, offset=FREE, stiffness=NONNEG, damping=NONNEG)
class Wall(NamedTuple):
    """Spring-damper wall in the remote robot's environment (Theorem 3).

    The wall occupies ``normal . X > offset``; inside it the robot feels
    ``-normal * max(0, stiffness * pen + damping * pen_rate)``.

    Attributes:
      enabled: 0 or 1 (a leaf, so it can be swept).
      normal: (2,) unit normal [-]. offset: [m]. stiffness: [N/m]. damping: [N s/m].
    """

    enabled: Array
    normal: Array
    offset: Array
    stiffness: Array
    damping: Array


def no_uncertainty() -> Uncertainty:
    """All uncertainty terms zero (the nominal plant)."""
    z2, z22 = host_array(np.zeros(2)), host_array(np.zeros((2, 2)))
    return Uncertainty(z2, z2, z22, z22, host_array(np.full(2, 0.01)), z22, z22, z22, z2, z2, z22, z22, z2)


def default_uncertainty() -> Uncertainty:
    """smojax's default uncertainty (the paper gives none; docs/paper-notes.md, P14).

    5 % inertia/Coriolis error, viscous 0.2 N m s/rad, Coulomb 0.1 N m,
    a 0.5 N m disturbance at 1 rad/s, nominal link lengths +5 % (l1) and -5 % (l2).
    """
    return Uncertainty(
        rel_H=host_array(np.full(2, 0.05)),
        rel_C=host_array(np.full(2, 0.05)),
        viscous=host_array(np.full((2, 2), 0.2)),
        coulomb=host_array(np.full((2, 2), 0.1)),
        coulomb_vel=host_array(np.full(2, 0.01)),
        dist_amp=host_array(np.full((2, 2), 0.5)),
        dist_freq=host_array(np.full((2, 2), 1.0)),
        dist_phase=host_array([[0.0, 0.5], [1.0, 1.5]]),
        rel_l1=host_array(np.full(2, 0.05)),
        rel_l2=host_array(np.full(2, -0.05)),
        rel_m=host_array(np.zeros((2, 2))),
        rel_I=host_array(np.zeros((2, 2))),
        rel_lc2=host_array(np.zeros(2)),
    )


def no_theta() -> ThetaScenario:
    z = host_array(0.0)
    return ThetaScenario(z, z, z, z, z)


def theta_s1() -> ThetaScenario:
    """S1: ``Theta_s1 = 0.4`` for ``t >= 2`` s."""
    h = host_array
    return ThetaScenario(h(0.4), h(2.0), h(0.0), h(0.0), h(0.0))


def theta_s2() -> ThetaScenario:
    """S2: ``Theta_s2 = 0.03 sin(0.5 pi t + 0.7)``."""
    h = host_array
    return ThetaScenario(h(0.0), h(0.0), h(0.03), h(0.5 * np.pi), h(0.7))


def no_human_force(windows: int = 3) -> HumanForce:
    return HumanForce(host_array(np.zeros(windows)), host_array(np.zeros(windows)), host_array(np.zeros((windows, 2))))


def paper_human_force(magnitude: float = 1.0) -> HumanForce:
    """The windows of Section 4.2 (5-10 s, 15-17 s, 20-22 s); directions are smojax's.

    The paper gives neither magnitude nor direction; see docs/paper-notes.md, P14.
    """
    t_on = host_array([5.0, 15.0, 20.0])
    t_off = host_array([10.0, 17.0, 22.0])
    dirs = [[1.0, 0.0], [0.0, -1.0], [-1.0, 1.0]]
    if not is_concrete(magnitude):
        return HumanForce(t_on, t_off, magnitude * jnp.asarray(dirs))
    return HumanForce(t_on, t_off, host_array(np.asarray(magnitude, t_on.dtype) * np.asarray(dirs, t_on.dtype)))


def no_wall() -> Wall:
    h = host_array
    return Wall(h(0.0), h([1.0, 0.0]), h(10.0), h(1000.0), h(10.0))


def friction(unc: Uncertainty, qd: Array) -> Array:
    """Friction torque of one robot (leaves indexed for that robot), shape (2,) [N m]."""
    return unc.viscous * qd + unc.coulomb * jnp.tanh(qd / unc.coulomb_vel)


def disturbance(unc: Uncertainty, t) -> Array:
    """Disturbance ``d(t)`` of one robot, shape (2,) [N m] (the sine of the functions in
    effect: :func:`smojax._elementary.functions`)."""
    return unc.dist_amp * _elementary.sin(unc.dist_freq * t + unc.dist_phase)


def theta_extra(th: ThetaScenario, t) -> Array:
    """The S1/S2 lumped torque at time ``t`` (scalar, added to every joint) [N m] (the sine
    of the functions in effect: :func:`smojax._elementary.functions`)."""
    step = jnp.where(t >= th.step_time, th.step_amp, jnp.zeros_like(th.step_amp))
    return step + th.sin_amp * _elementary.sin(th.sin_freq * t + th.sin_phase)


def human_force(h: HumanForce, t) -> Array:
    """Operator force on the local end effector at time ``t``, shape (2,) [N]."""
    on = (t >= h.t_on) & (t < h.t_off)
    return ordered_sum(jnp.where(on[:, None], h.force, jnp.zeros_like(h.force)), axis=0)


def wall_force(w: Wall, x: Array, xd: Array) -> Array:
    """Force of the wall on the remote end effector at position ``x``, velocity ``xd`` [N]."""
    pen = w.normal @ x - w.offset
    push = jnp.maximum(w.stiffness * pen + w.damping * (w.normal @ xd), 0.0)
    return jnp.where((pen > 0) & (w.enabled > 0), -push, 0.0) * w.normal
