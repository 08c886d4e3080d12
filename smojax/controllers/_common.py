"""Helpers shared by the controllers: pair algebra and a guarded Jacobian inverse."""

from __future__ import annotations

import jax.numpy as jnp

from smojax._math import inv2
from smojax._types import Array


def other(x: Array) -> Array:
    """The other robot's value: swaps the leading robot axis of a pair array."""
    return x[::-1]


def matvec(M: Array, v: Array) -> Array:
    """Per-robot matrix-vector product, (2, n, n) x (2, n) -> (2, n)."""
    return jnp.einsum("rij,rj->ri", M, v)


def matmul(A: Array, B: Array) -> Array:
    """Per-robot matrix product, (2, n, n) x (2, n, n) -> (2, n, n)."""
    return jnp.einsum("rij,rjk->rik", A, B)


def transpose(M: Array) -> Array:
    return jnp.swapaxes(M, -1, -2)


def dls_inverse(J: Array, damping) -> Array:
    """Damped-least-squares inverse ``J^T (J J^T + rho^2 I)^-1`` per robot.

    With ``damping = 0`` this is the exact inverse of a square, non-singular ``J``;
    with ``damping > 0`` it stays bounded (by ``1 / (2 rho)``) through singularities.

    Args:
      J: (2, n, n). damping: ``rho`` [m], scalar or (2,).
    """
    rho2 = jnp.broadcast_to(jnp.asarray(damping) ** 2, J.shape[:1])
    JJt = matmul(J, transpose(J)) + rho2[:, None, None] * jnp.eye(J.shape[-1], dtype=J.dtype)
    return matmul(transpose(J), inv2(JJt))


def inv_dot(Jinv: Array, J_dot: Array) -> Array:
    """``d(J^-1)/dt = -J^-1 Jdot J^-1``."""
    return -matmul(matmul(Jinv, J_dot), Jinv)
