"""Rigid-body model of one planar 2-DOF arm (Section 4): H, Hdot, C, g, FK, J, Jdot.

All functions take a single :class:`~smojax.robots.Robot` and a single
configuration; batches come from ``jax.vmap``. Angles in rad, velocities in rad/s,
torques in N m, positions in m.

Two factorisations of the Coriolis matrix are offered:

* ``"christoffel"`` (default): Christoffel symbols of the first kind; satisfies
  Property 2 (``Hdot - 2C`` skew-symmetric).
* ``"printed"``: the matrix printed in Section 4; it gives the same ``C qd`` but
  ``Hdot - 2C`` has diagonal ``(2 h qd2, 0)``, so Property 2 fails.

Two gravity vectors are offered:

* ``"printed"`` (default, as in the paper): ``g = dP/dq`` of
  ``P = eps3 (d3 s12 - d4 c12 + (d1 - d2 + eps2) s1)``.
* ``"physical"``: a planar arm in a vertical plane,
  ``P = grav ((m1 l2 + m2 l1) s1 + m2 l3 sin(q1 + q2 + eps1))``.
"""

from __future__ import annotations

import jax.numpy as jnp

from smojax._types import Array
from smojax.physics.robots import Robot, dynamic_params

CORIOLIS_FORMS = ("christoffel", "printed")
GRAVITY_FORMS = ("printed", "physical")


def _h(robot: Robot, q: Array) -> Array:
    d = dynamic_params(robot)
    return d[2] * jnp.sin(q[1]) - d[3] * jnp.cos(q[1])


def mass_matrix(robot: Robot, q: Array) -> Array:
    """Inertia matrix H(q), shape (2, 2) [kg m^2]."""
    d = dynamic_params(robot)
    c2, s2 = jnp.cos(q[1]), jnp.sin(q[1])
    h12 = d[1] + d[2] * c2 + d[3] * s2
    h11 = d[0] + 2.0 * d[2] * c2 + 2.0 * d[3] * s2
    return jnp.array([[h11, h12], [h12, d[1] * jnp.ones_like(h11)]])


def mass_matrix_dot(robot: Robot, q: Array, qd: Array) -> Array:
    """Time derivative dH/dt along (q, qd), shape (2, 2)."""
    hq = -_h(robot, q) * qd[1]  # d/dt (d3 c2 + d4 s2)
    z = jnp.zeros_like(hq)
    return jnp.array([[2.0 * hq, hq], [hq, z]])


def coriolis_matrix(robot: Robot, q: Array, qd: Array, form: str = "christoffel") -> Array:
    """Coriolis/centrifugal matrix C(q, qd), shape (2, 2).

    Args:
      form: ``"christoffel"`` (Property 2 holds) or ``"printed"`` (Section 4 as printed).
    """
    h = _h(robot, q)
    z = jnp.zeros_like(h)
    if form == "christoffel":
        return jnp.array([[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], z]])
    if form == "printed":
        return jnp.array([[-2.0 * h * qd[1], -h * qd[1]], [h * qd[0], z]])
    raise ValueError(f"coriolis form: got {form!r}; allowed: {', '.join(CORIOLIS_FORMS)}")


def potential_energy(robot: Robot, q: Array, form: str = "printed") -> Array:
    """Potential whose gradient is :func:`gravity` [J]."""
    s1, s12, c12 = jnp.sin(q[0]), jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
    if form == "printed":
        d = dynamic_params(robot)
        return robot.grav * (d[2] * s12 - d[3] * c12 + (d[0] - d[1] + robot.eps2) * s1)
    if form == "physical":
        r = robot
        return r.grav * ((r.m1 * r.l2 + r.m2 * r.l1) * s1 + r.m2 * r.l3 * jnp.sin(q[0] + q[1] + r.eps1))
    raise ValueError(f"gravity form: got {form!r}; allowed: {', '.join(GRAVITY_FORMS)}")


def gravity(robot: Robot, q: Array, form: str = "printed") -> Array:
    """Gravity torque g(q), shape (2,) [N m]; see the module docstring for the forms."""
    c1, c12, s12 = jnp.cos(q[0]), jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])
    if form == "printed":
        d = dynamic_params(robot)
        g2 = robot.grav * (d[2] * c12 + d[3] * s12)
        return jnp.stack([g2 + robot.grav * (d[0] - d[1] + robot.eps2) * c1, g2])
    if form == "physical":
        r = robot
        g2 = r.grav * r.m2 * r.l3 * jnp.cos(q[0] + q[1] + r.eps1)
        return jnp.stack([g2 + r.grav * (r.m1 * r.l2 + r.m2 * r.l1) * c1, g2])
    raise ValueError(f"gravity form: got {form!r}; allowed: {', '.join(GRAVITY_FORMS)}")


def kinetic_energy(robot: Robot, q: Array, qd: Array) -> Array:
    """``0.5 qd^T H(q) qd`` [J]."""
    return 0.5 * qd @ mass_matrix(robot, q) @ qd


def forward_kinematics(robot: Robot, q: Array) -> Array:
    """End-effector position relative to the base, ``[l1 c1 + l2 c12, l1 s1 + l2 s12]`` [m]."""
    c1, s1 = jnp.cos(q[0]), jnp.sin(q[0])
    c12, s12 = jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])
    return jnp.stack([robot.l1 * c1 + robot.l2 * c12, robot.l1 * s1 + robot.l2 * s12])


def end_effector(robot: Robot, q: Array) -> Array:
    """End-effector position in the common task frame (with the base offset) [m]."""
    return robot.base + forward_kinematics(robot, q)


def jacobian(robot: Robot, q: Array) -> Array:
    """Task Jacobian dX/dq of Section 4.2, shape (2, 2) [m/rad]."""
    c1, s1 = jnp.cos(q[0]), jnp.sin(q[0])
    c12, s12 = jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])
    l1, l2 = robot.l1, robot.l2
    return jnp.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])


def jacobian_dot(robot: Robot, q: Array, qd: Array) -> Array:
    """Time derivative dJ/dt along (q, qd), shape (2, 2)."""
    c1, s1 = jnp.cos(q[0]), jnp.sin(q[0])
    c12, s12 = jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])
    l1, l2 = robot.l1, robot.l2
    w1, w12 = qd[0], qd[0] + qd[1]
    return jnp.array(
        [[-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12], [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12]]
    )


def inverse_kinematics(robot: Robot, x: Array, elbow: float = 1.0) -> Array:
    """Joint angles that put the end effector at task position ``x`` (base included).

    Args:
      x: (2,) target in the common task frame [m].
      elbow: +1 or -1, the sign of ``q2`` (branch of the solution).

    Returns:
      (2,) joint angles [rad]; NaN if ``x`` lies outside the reach annulus.
    """
    p = x - robot.base
    r2 = p @ p
    c2 = (r2 - robot.l1**2 - robot.l2**2) / (2.0 * robot.l1 * robot.l2)
    q2 = elbow * jnp.arccos(c2)
    q1 = jnp.arctan2(p[1], p[0]) - jnp.arctan2(robot.l2 * jnp.sin(q2), robot.l1 + robot.l2 * jnp.cos(q2))
    return jnp.stack([q1, q2])


def reach(robot: Robot) -> tuple[Array, Array]:
    """Inner and outer radius of the reachable annulus, ``|l1 - l2|`` and ``l1 + l2`` [m]."""
    return jnp.abs(robot.l1 - robot.l2), robot.l1 + robot.l2


# ----------------------------------------------------------------------------- regressors
# Linear parameterisations used by the adaptive baselines (docs/baselines.md).


def dynamic_parameters_ext(robot: Robot) -> Array:
    """``theta_d = [d1, d2, d3, d4, grav * eps2]``: the parameters of :func:`dynamic_regressor`.

    The printed gravity holds the constant ``grav * eps2 * c1``, so a fifth parameter
    makes ``H qdd_r + C qd_r + g`` exactly linear (printed gravity form).
    """
    return jnp.concatenate([dynamic_params(robot), jnp.stack([robot.grav * robot.eps2])])


def dynamic_regressor(grav, q: Array, qd: Array, v: Array, a: Array) -> Array:
    """``Y_d`` (2, 5) with ``Y_d theta_d = H a + C(q, qd) v + g(q)`` (Christoffel C, printed g).

    Args:
      grav: gravitational acceleration [m/s^2]. q, qd: joint state. v, a: reference
        velocity and acceleration (2,).
    """
    c1, c2, s2 = jnp.cos(q[0]), jnp.cos(q[1]), jnp.sin(q[1])
    c12, s12 = jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])
    w = qd[1] * v[0] + (qd[0] + qd[1]) * v[1]
    z = jnp.zeros_like(c1)
    row1 = jnp.stack([
        a[0] + grav * c1,
        a[1] - grav * c1,
        2 * c2 * a[0] + c2 * a[1] - s2 * w + grav * c12,
        2 * s2 * a[0] + s2 * a[1] + c2 * w + grav * s12,
        c1,
    ])
    row2 = jnp.stack([
        z,
        a[0] + a[1],
        c2 * a[0] + s2 * qd[0] * v[0] + grav * c12,
        s2 * a[0] - c2 * qd[0] * v[0] + grav * s12,
        z,
    ])
    return jnp.stack([row1, row2])


def kinematic_regressor(q: Array, qd: Array) -> Array:
    """``Y_k`` (2, 2) with ``Y_k [l1, l2] = J(q) qd`` (the task velocity is linear in the lengths)."""
    s1, c1 = jnp.sin(q[0]), jnp.cos(q[0])
    s12, c12 = jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
    w12 = qd[0] + qd[1]
    return jnp.array([[-s1 * qd[0], -s12 * w12], [c1 * qd[0], c12 * w12]])
