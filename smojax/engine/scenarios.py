"""The paper's Section 4 scenarios as ready-made ``(Params, SimConfig)`` pairs.

* ``"joint"`` (4.1): ``q_a(0) = [-pi/3, pi/3]``, ``q_b(0) = 0``, no force, 20 s.
* ``"task"`` (4.2): ``X_a(0) = [-1, 1]``, ``X_b(0) = [0, 0]``, operator force on the
  local robot during 5-10, 15-17, 20-22 s, 25 s.
* ``"s1"``: ``X_a(0) = [1.1, -0.1732]``, ``X_b(0) = 0``, ``Theta_s1 = 0.4`` for ``t >= 2``.
* ``"s2"``: ``X_a(0) = [0.8, -0.4]``, ``X_b(0) = 0``, ``Theta_s2 = 0.03 sin(0.5 pi t + 0.7)``.

The printed task-space initial positions are unreachable from bases at the origin
(``X_b(0) = 0`` lies inside both arms' inner reach radius). smojax keeps the
printed numbers and places each base so that ``X_i(0)`` is reached from a
well-conditioned configuration (docs/paper-notes.md, T12): both bases lie on the
perpendicular bisector of ``X_a(0) X_b(0)``, on opposite sides, at the distance
that puts both initial positions at the radius ``sqrt(l1^2 + l2^2)`` of maximal
manipulability (``q2 = pi/2``); the meeting point is then well inside the annulus.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from smojax._types import strong_floats
from smojax.physics.model import inverse_kinematics
from smojax.engine.params import InitialState, Params, SimConfig, default_params
from smojax.physics.robots import Robot, stack_pair, unstack_pair
from smojax.physics.uncertainty import paper_human_force, theta_s1, theta_s2

SCENARIOS = ("joint", "task", "s1", "s2")

TASK_X0 = {
    "task": ((-1.0, 1.0), (0.0, 0.0)),
    "s1": ((1.1, -0.1732), (0.0, 0.0)),
    "s2": ((0.8, -0.4), (0.0, 0.0)),
}
HORIZON = {"joint": 20.0, "task": 25.0, "s1": 10.0, "s2": 10.0}
HUMAN_FORCE_N = 4.0


def place_bases(local: Robot, remote: Robot, xa0, xb0) -> tuple[np.ndarray, np.ndarray]:
    """Base positions by the bisector rule of the module docstring (host-side, numpy)."""
    xa0, xb0 = np.asarray(xa0, float), np.asarray(xb0, float)
    mid, d = 0.5 * (xa0 + xb0), xb0 - xa0
    half = 0.5 * float(np.linalg.norm(d))
    n = np.array([-d[1], d[0]]) / max(2.0 * half, 1e-12)
    bases = []
    for rob, side in ((local, 1.0), (remote, -1.0)):
        r_star2 = float(rob.l1) ** 2 + float(rob.l2) ** 2
        h = math.sqrt(max(r_star2 - half**2, 0.0))
        bases.append(mid + side * h * n)
    return bases[0], bases[1]


def task_initial_state(robot: Robot, xa0, xb0, elbow=(1.0, 1.0)) -> tuple[Robot, InitialState]:
    """Robots with bases placed and the joint configuration that reaches ``X_i(0)``."""
    local, remote = unstack_pair(robot)
    ba, bb = place_bases(local, remote, xa0, xb0)
    local = local._replace(base=jnp.asarray(ba))
    remote = remote._replace(base=jnp.asarray(bb))
    qa = inverse_kinematics(local, jnp.asarray(xa0, float), elbow[0])
    qb = inverse_kinematics(remote, jnp.asarray(xb0, float), elbow[1])
    return stack_pair(local, remote), InitialState(jnp.stack([qa, qb]), jnp.zeros((2, 2)))


def scenario(name: str, **config_overrides) -> tuple[Params, SimConfig]:
    """Parameters and configuration of one Section 4 scenario.

    Args:
      name: one of :data:`SCENARIOS`.
      **config_overrides: fields of :class:`~smojax.params.SimConfig` to change.

    Raises:
      ValueError: for an unknown scenario name.
    """
    if name not in SCENARIOS:
        raise ValueError(f"scenario: got {name!r}; allowed: {', '.join(SCENARIOS)}")
    p = default_params()
    if name == "joint":
        q0 = jnp.array([[-jnp.pi / 3, jnp.pi / 3], [0.0, 0.0]])
        p = p._replace(init=InitialState(q0, jnp.zeros((2, 2))))
        cfg = dict(controller="smobc_joint")
    else:
        xa0, xb0 = TASK_X0[name]
        robot, init = task_initial_state(p.robot, xa0, xb0)
        p = p._replace(robot=robot, init=init)
        cfg = dict(controller="smobc_task")
        if name == "task":
            p = p._replace(human=paper_human_force(HUMAN_FORCE_N))
        elif name == "s1":
            p = p._replace(theta=theta_s1())
        else:
            p = p._replace(theta=theta_s2())
    cfg.update(horizon=HORIZON[name])
    cfg.update(config_overrides)
    return p, SimConfig(**cfg)


def stack_params(items: list[Params]) -> Params:
    """Stack unbatched ``Params`` into one batch along a new leading axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *map(strong_floats, items))
