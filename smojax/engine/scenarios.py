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

from smojax._types import host_array, strong_floats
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


def initial_joint_angles(l1, l2, base, x, elbow=1.0) -> np.ndarray:
    """The joint angles that put an arm's end effector at ``x``, computed on the host by NumPy.

    :func:`smojax.physics.model.inverse_kinematics`'s formula, for the initial states that
    :func:`task_initial_state` and a sweep's initial-position axes build: run by JAX on
    concrete values it compiled its dozen operations one by one, each an XLA program of its own
    (about 0.5 s of a fresh process's ``scenario("s1")``). Always evaluated on one-axis
    batches, so that a scenario's initial state and a sweep setting's with the same ``x`` get
    the same bits (NumPy's vectorised loops and its scalar path may round differently).

    Args:
      l1, l2: (n,) link lengths [m].
      base: (n, 2) base positions [m].
      x: (n, 2) end-effector targets in the common task frame [m].
      elbow: +1 or -1, the sign of ``q2``.

    Returns:
      (n, 2) joint angles [rad], float64; NaN where ``x`` lies outside the reach annulus.
    """
    l1, l2 = (np.ascontiguousarray(np.asarray(v, np.float64).reshape(-1)) for v in (l1, l2))
    p = np.asarray(x, np.float64).reshape(-1, 2) - np.asarray(base, np.float64).reshape(-1, 2)
    px, py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])  # every operand contiguous, for one code path
    r2 = px * px + py * py
    with np.errstate(invalid="ignore"):
        q2 = elbow * np.arccos((r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2))
    q1 = np.arctan2(py, px) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return np.stack([q1, q2], axis=-1)


def initial_positions(l1, l2, base, q) -> np.ndarray:
    """The end-effector positions at joint angles ``q``, computed on the host by NumPy
    (:func:`smojax.physics.model.end_effector`'s formula; see :func:`initial_joint_angles`).

    Args:
      l1, l2: (n,) link lengths [m]. base: (n, 2) base positions [m]. q: (n, 2) joint angles [rad].

    Returns:
      (n, 2) positions in the common task frame [m], float64.
    """
    l1, l2 = (np.ascontiguousarray(np.asarray(v, np.float64).reshape(-1)) for v in (l1, l2))
    q = np.asarray(q, np.float64).reshape(-1, 2)
    a, b = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 0] + q[:, 1])
    fk = np.stack([l1 * np.cos(a) + l2 * np.cos(b), l1 * np.sin(a) + l2 * np.sin(b)], axis=-1)
    return np.asarray(base, np.float64).reshape(-1, 2) + fk


def task_initial_state(robot: Robot, xa0, xb0, elbow=(1.0, 1.0)) -> tuple[Robot, InitialState]:
    """Robots with bases placed and the joint configuration that reaches ``X_i(0)`` (host-side)."""
    local, remote = unstack_pair(robot)
    ba, bb = place_bases(local, remote, xa0, xb0)
    q0 = np.concatenate([initial_joint_angles(r.l1, r.l2, b, x, e)
                         for r, b, x, e in ((local, ba, xa0, elbow[0]), (remote, bb, xb0, elbow[1]))])
    local = local._replace(base=host_array(ba))
    remote = remote._replace(base=host_array(bb))
    return stack_pair(local, remote), InitialState(host_array(q0), host_array(np.zeros((2, 2))))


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
        q0 = host_array([[-np.pi / 3, np.pi / 3], [0.0, 0.0]])
        p = p._replace(init=InitialState(q0, host_array(np.zeros((2, 2)))))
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
