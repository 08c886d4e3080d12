"""The simulator's state, stiff-term and diagnostics PyTrees (shared by step and integrators).

The record a controller reads, :class:`~smojax.controllers.protocol.Measurements`, belongs
to the controller protocol.

All ``(2, 2)`` arrays are ``(robot, joint)`` or ``(robot, task coordinate)`` with the
robot axis ordered ``[local, remote]``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from smojax._types import Array


class State(NamedTuple):
    """Continuous state of the closed loop.

    Attributes:
      q, qd: joint positions [rad] and velocities [rad/s], (2, 2).
      delta: dynamics-observer state ``delta`` of eq. (17) [rad/s], (2, 2).
      xhat: kinematic-observer estimate ``Xhat`` of eq. (46) [m], (2, 2).
      ctrl: controller-specific state (a PyTree; see each controller's ``init``).
    """

    q: Array
    qd: Array
    delta: Array
    xhat: Array
    ctrl: Any


class Stiff(NamedTuple):
    """The stiff observer terms, split off for the semi-implicit integrator.

    The full vector field is, per robot,
    ``qdd = a_q - P (G chi)``, ``ddelta = a_delta + R (G chi)``,
    ``dXhat = a_x - Gx Xtilde`` where ``a_*`` are the explicit parts returned in the
    derivative :class:`State`.

    Attributes:
      P, R: (2, 2, 2) coupling matrices. G: (2, 2) observer frozen gains.
      Gx: (2, 2) kinematic-observer frozen gains. xtilde: (2, 2).
      xdot: true task velocity ``J qd`` (2, 2) used to advance ``Xtilde`` implicitly.
    """

    P: Array
    R: Array
    G: Array
    Gx: Array
    xtilde: Array
    xdot: Array


class Diagnostics(NamedTuple):
    """Signals evaluated with the vector field, for metrics and trajectories.

    Attributes:
      tau: total control torque [N m]. theta_r: observer estimate [N m].
      theta_err: ``Theta_r - Theta`` [N m]. e: joint error ``q_j - q_i`` [rad].
      eps: task error ``X_j - X_i`` [m]. x: true task positions [m].
      xtilde: kinematic-observer error [m]. f_ext: external task forces [N].
      All (2, 2). link: the :class:`~smojax.channel.Link` record (packets sent and
      used this step) when ``SimConfig.channel`` is on, else ``None``.
    """

    tau: Array
    theta_r: Array
    theta_err: Array
    e: Array
    eps: Array
    x: Array
    xtilde: Array
    f_ext: Array
    link: object = None
