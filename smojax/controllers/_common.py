"""Helpers shared by the controllers: pair algebra and a guarded Jacobian inverse."""

from __future__ import annotations

import jax.numpy as jnp

from smojax._algebra import Mat2, Vec2
from smojax._math import inv2, phi_and_prime, pow_explog, spow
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


# ----------------------------------------------------------------------------- component form


def dls_inverse_c(J: Mat2, damping) -> Mat2:
    """:func:`dls_inverse` of one robot's Jacobian in component form."""
    JJt = J @ J.T
    rho2 = damping**2
    return J.T @ Mat2(JJt.a + rho2, JJt.b, JJt.c, JJt.d + rho2).inv()


def inv_dot_c(Jinv: Mat2, J_dot: Mat2) -> Mat2:
    """:func:`inv_dot` in component form."""
    return -((Jinv @ J_dot) @ Jinv)


def phi_and_prime_c(x: Vec2, sigma, lam) -> tuple[Vec2, Vec2]:
    """``(phi(x), phi'(x))`` per component (powers as ``exp(a log x)``)."""
    (vx, dx), (vy, dy) = (phi_and_prime(c, sigma, lam, pow_explog) for c in x)
    return Vec2(vx, vy), Vec2(dx, dy)


def spow_c(x: Vec2, a) -> Vec2:
    """``[x]^a`` per component."""
    return x.map(lambda c: spow(c, a, pow_explog))
