"""Robot parameter PyTrees (Table 1) and the derived dynamic parameters of Section 4.

Every physical parameter is an array leaf, so any of them can be swept, perturbed
or differentiated. A :class:`Robot` describes one arm; the pair used by the
simulator stacks two robots leaf-wise (leading axis 2 = ``[local, remote]``, see
:func:`stack_pair`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from smojax._types import Array, host_array, is_concrete
from smojax._rules import FREE, POSITIVE, leaf_rules


@leaf_rules(
    m1=POSITIVE, m2=POSITIVE, l1=POSITIVE, l2=POSITIVE, l3=POSITIVE, I1=POSITIVE, I2=POSITIVE,
    eps1=FREE, eps2=FREE, grav=POSITIVE, base=FREE,
)
class Robot(NamedTuple):
    """Physical parameters of one planar 2-DOF arm (Table 1 of the paper).

    Attributes:
      m1, m2: link masses [kg].
      l1: link-1 length [m].
      l2: Table 1's ``l_{i,2}``: link-1 centre-of-mass distance in ``d1`` *and*
        link-2 length in the Jacobian (the paper uses it for both, see
        docs/paper-notes.md, item M3) [m].
      l3: link-2 centre-of-mass distance [m].
      I1, I2: link inertias about their centres of mass [kg m^2].
      eps1: angular offset of the link-2 centre of mass [rad] (Table 1's
        ``epsilon_{i,1}``).
      eps2: Table 1's ``epsilon_{i,2}``, the constant in the printed gravity [-].
      grav: gravitational acceleration (Table 1's ``epsilon_{i,3}``) [m/s^2].
      base: (2,) position of the arm's base in the common task frame [m].
    """

    m1: Array
    m2: Array
    l1: Array
    l2: Array
    l3: Array
    I1: Array
    I2: Array
    eps1: Array
    eps2: Array
    grav: Array
    base: Array


def _robot(m1, m2, l1, l2, l3, I1, I2, eps1, eps2, grav, base=(0.0, 0.0)) -> Robot:
    f = host_array
    return Robot(f(m1), f(m2), f(l1), f(l2), f(l3), f(I1), f(I2), f(eps1), f(eps2), f(grav), f(base))


def paper_robots() -> tuple[Robot, Robot]:
    """The local and remote robots of Table 1, bases at the origin.

    Returns:
      ``(local, remote)``.
    """
    local = _robot(1.0, 3.0, 1.0, 0.5, 0.4, 1.0 / 12.0, 0.4, 0.0, -7.0 / 12.0, 9.81)
    remote = _robot(1.82, 3.14, 0.84, 1.28, 0.4, 1.0 / 7.0, 0.25, 0.0, -0.5, 9.81)
    return local, remote


def stack_pair(local: Robot, remote: Robot) -> Robot:
    """Stack two robots leaf-wise into one PyTree with a leading axis of size 2.

    Concrete leaves are stacked by NumPy (the same values and dtype as ``jnp.stack``, without
    compiling an XLA program per shape: :func:`smojax._types.host_array`); traced ones by JAX.
    """

    def stack(a, b):
        if not is_concrete(a, b):
            return jnp.stack([jnp.asarray(a), jnp.asarray(b)])
        return host_array(np.stack([np.asarray(a), np.asarray(b)]), jnp.result_type(a, b))

    return jax.tree_util.tree_map(stack, local, remote)


def unstack_pair(pair: Robot) -> tuple[Robot, Robot]:
    """Inverse of :func:`stack_pair` (concrete leaves sliced by NumPy, as there)."""

    def take(i):
        return lambda x: host_array(np.asarray(x)[i], x.dtype) if is_concrete(x) else x[i]

    return (jax.tree_util.tree_map(take(0), pair), jax.tree_util.tree_map(take(1), pair))


def dynamic_params(robot: Robot) -> Array:
    """The dynamic parameters ``d = [d1, d2, d3, d4]`` of Section 4.

    ``d1 = I1 + m1 l2^2 + I2 + m2 l3^2 + m2 l1^2``, ``d2 = I2 + m2 l3^2``,
    ``d3 = m2 l1 l3 cos(eps1)``, ``d4 = m2 l1 l3 sin(eps1)``.

    Returns:
      (4,) array [kg m^2].
    """
    r = robot
    d2 = r.I2 + r.m2 * r.l3**2
    d1 = r.I1 + r.m1 * r.l2**2 + d2 + r.m2 * r.l1**2
    d3 = r.m2 * r.l1 * r.l3 * jnp.cos(r.eps1)
    d4 = r.m2 * r.l1 * r.l3 * jnp.sin(r.eps1)
    return jnp.stack([d1, d2, d3, d4])


def with_link_lengths(robot: Robot, l1, l2) -> Robot:
    """A copy of ``robot`` with other kinematic link lengths (for the nominal model)."""
    return robot._replace(l1=jnp.asarray(l1, dtype=robot.l1.dtype), l2=jnp.asarray(l2, dtype=robot.l2.dtype))
