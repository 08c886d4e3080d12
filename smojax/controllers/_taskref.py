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

from smojax._types import Array
from smojax.controllers._common import dls_inverse, inv_dot, matvec, other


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
