"""The simulator's state, measurement and stiff-term PyTrees (shared by step and integrators).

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


class Measurements(NamedTuple):
    """What a controller may use at one instant (nominal model quantities only).

    Attributes:
      t: time [s]. q, qd: (2, 2). x: measured task positions [m], (2, 2).
      H, C: nominal inertia and Coriolis matrices, (2, 2, 2).
      jbar, jbar_dot: nominal Jacobian and its derivative, (2, 2, 2).
      xhat_dot: kinematic-observer velocity estimate [m/s], (2, 2).
      kin_inj: kinematic-observer injection (estimate of ``Delta J qd``) [m/s], (2, 2).
      xtilde: ``Xhat - X`` [m], (2, 2). qd_norm: ``|qd_i|`` (2,).
      f_sensed: sensed external task forces [N], (2, 2).
    """

    t: Array
    q: Array
    qd: Array
    x: Array
    H: Array
    C: Array
    jbar: Array
    jbar_dot: Array
    xhat_dot: Array
    kin_inj: Array
    xtilde: Array
    qd_norm: Array
    f_sensed: Array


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
