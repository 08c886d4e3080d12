"""The task-space reference shared by the baselines (NAC, AFC, task-space P+d).

With ``eps_i = X_j - X_i`` (measured task positions), a Jacobian model ``Jm`` (estimated
for NAC, nominal for AFC) and its damped-least-squares inverse ``Jm^+``::

    qd_r  = Jm^+ lam eps_i
    qdd_r = d(Jm^+)/dt lam eps_i + Jm^+ lam (Jm_j qd_j - Jm_i qd_i)
    s     = qd - qd_r

The estimated task velocities ``Jm qd`` replace the unmeasured ``Xdot``, so ``qdd_r``
holds no accelerations (the adaptive-Jacobian construction).
"""

from __future__ import annotations

from typing import NamedTuple

from smojax._algebra import Mat2, Vec2
from smojax._types import Array
from smojax.controllers._common import dls_inverse, dls_inverse_c, inv_dot, inv_dot_c, matvec, other


class TaskRef(NamedTuple):
    eps: Array
    qd_r: Array
    qdd_r: Array
    s: Array


def task_reference(x: Array, q_dot: Array, jm: Array, jm_dot: Array, lam: Array, rho) -> TaskRef:
    """Reference velocity/acceleration and sliding variable for the pair, each (2, 2).

    Args:
      x: measured task positions (2, 2). q_dot: joint velocities (2, 2).
      jm, jm_dot: Jacobian model and its time derivative (2, 2, 2).
      lam: per-robot reference gain (2,) [1/s]. rho: DLS damping [m].
    """
    eps = other(x) - x
    jinv = dls_inverse(jm, rho)
    xr = lam[:, None] * eps
    vhat = matvec(jm, q_dot)
    qd_r = matvec(jinv, xr)
    qdd_r = matvec(inv_dot(jinv, jm_dot), xr) + matvec(jinv, lam[:, None] * (other(vhat) - vhat))
    return TaskRef(eps, qd_r, qdd_r, q_dot - qd_r)


def task_reference_c(own_x: Vec2, other_x: Vec2, qd: Vec2, jm: Mat2, jm_dot: Mat2, other_vhat: Vec2, lam,
                     rho) -> TaskRef:
    """:func:`task_reference` for one robot in component form (:mod:`smojax._algebra`).

    Args:
      own_x, other_x: the robot's and the other robot's task positions [m].
      qd: the robot's joint velocities. jm, jm_dot: its Jacobian model and derivative.
      other_vhat: the other robot's estimated task velocity ``Jm_j qd_j`` [m/s].
      lam: the robot's reference gain [1/s]. rho: DLS damping [m].
    """
    eps = other_x - own_x
    jinv = dls_inverse_c(jm, rho)
    xr = lam * eps
    vhat = jm @ qd
    qd_r = jinv @ xr
    qdd_r = inv_dot_c(jinv, jm_dot) @ xr + jinv @ (lam * (other_vhat - vhat))
    return TaskRef(eps, qd_r, qdd_r, qd - qd_r)
