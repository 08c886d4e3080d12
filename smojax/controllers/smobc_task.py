"""Task-space SMOBC, eqs. (46)-(51), in three named variants.

With ``eps_a = X_b - X_a``, ``sigma = p4/q4``, the kinematic-observer injection
``w_i`` (an estimate of ``Delta J_i qd_i``, see :mod:`smojax.observers`) and its
velocity estimate ``vhat_i = Jbar_i qd_i + w_i``:

``"passive"`` (default; docs/paper-notes.md, T10-T11)
    ::

        Xr_i   = k4c Phi(eps_i)                    (task reference velocity)
        qhat_i = Jbar_i^+ (Xr_i - w_i),            S_i = qd_i - qhat_i
        dqhat_i/dt = d(Jbar_i^+)/dt (Xr_i - w_i) + Jbar_i^+ k4c Phi'(eps_i) (vhat_j - vhat_i)
        tau_i  = -k5 [S_i]^sigma + H_i dqhat_i/dt + C_i qhat_i + k6 Jbar_i^T eps_i  (+ Theta_r)

    ``Jbar^+`` is the damped-least-squares inverse (damping ``rho``; exact inverse
    for ``rho = 0``). ``dw/dt`` (which holds ``qdd``) is dropped from
    ``dqhat/dt``. With exact ``Theta_r`` and ``w = Delta J qd``,
    ``V = sum_i S_i^T H_i S_i / 2 + k6 |eps_a|^2 / 2`` has
    ``dV/dt = -sum_i (k5 S_i^T [S_i]^sigma + k6 k4c eps_i^T Phi(eps_i))``.

``"mutual"``
    The typo-corrected printed law: ``qhat_a = Jbar_a^+ (vhat_b + k4c Phi(eps_a) - w_a)``
    (other robot's estimate, ``+c4`` sign, ``Jbar^T eps``); ``dqhat/dt`` as in
    ``"passive"`` (the terms holding ``qdd_b`` and ``dw/dt`` dropped). Its common
    mode is undamped (both references contain each other's velocity).

``"printed"``
    (48)-(51) as printed: own ``vhat_a``, ``-c4 |qd| sgn(Xtilde)``, the observer's
    ``k4`` as the control gain, ``Jbar eps`` (no transpose), filtered derivative.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from smojax._algebra import zeros_vec
from smojax._math import phi_and_prime, spow, ssign
from smojax._types import Array, host_array
from smojax._rules import EXPONENT, NONNEG, POSITIVE, leaf_rules
from smojax.controllers._common import (
    dls_inverse,
    dls_inverse_c,
    inv_dot,
    inv_dot_c,
    matvec,
    other,
    phi_and_prime_c,
    spow_c,
    transpose,
)
from smojax.physics.observers import KinObsGains
from smojax.controllers.protocol import ComponentLaw, Context, Controller, Measurements, View

VARIANTS = ("passive", "mutual", "printed")


@leaf_rules(k4c=POSITIVE, k5=POSITIVE, k6=NONNEG, sigma4=EXPONENT, lam=POSITIVE, rho=NONNEG, Tf=POSITIVE)
class TaskGains(NamedTuple):
    """Task-space controller gains; per-robot leaves have shape (2,).

    Attributes:
      k4c: reference-velocity gain of (48)-(49) [m^(1-sigma4)/s].
      k5: velocity-error gain of (51) [N m (s/rad)^sigma4]. k6: task spring [N/m]
      (1 in the printed law). sigma4: ``p4/q4`` in (0, 1). lam: ``lambda`` of Phi [m].
      rho: damped-least-squares damping of the Jacobian inverse [m].
      Tf: derivative-filter time constant of ``"printed"`` [s].
    """

    k4c: Array
    k5: Array
    k6: Array
    sigma4: Array
    lam: Array
    rho: Array
    Tf: Array


def default_gains() -> TaskGains:
    """smojax's task gains (the paper gives none): k4c = 1, k5 = 20, k6 = 1, 3/5, 1 cm, rho = 1e-3 m."""
    return TaskGains(
        host_array([1.0, 1.0]),
        host_array([20.0, 20.0]),
        host_array([1.0, 1.0]),
        host_array(3.0 / 5.0),
        host_array(0.01),
        host_array(1e-3),
        host_array(1e-3),
    )


def _reference(g: TaskGains, kobs: KinObsGains, m: Measurements, variant: str, exact_sign: bool):
    eps = other(m.x) - m.x
    jinv = dls_inverse(m.jbar, g.rho)
    ph, php = phi_and_prime(eps, g.sigma4, g.lam)
    if variant == "passive":
        k = g.k4c[:, None]
        w = k * ph - m.kin_inj
    elif variant == "mutual":
        k = g.k4c[:, None]
        w = other(m.xhat_dot) + k * ph - m.kin_inj
    elif variant == "printed":
        k = kobs.k4[:, None]
        sw = kobs.c4[:, None] * m.qd_norm[:, None] * ssign(m.xtilde, kobs.mu, exact_sign)
        w = m.xhat_dot + k * ph - sw
    else:
        raise ValueError(f"smobc_task variant: got {variant!r}; allowed: {', '.join(VARIANTS)}")
    return eps, jinv, w, k, php


def init(g: TaskGains, m: Measurements, ctx: Context) -> Array:
    """Controller state: the derivative-filter state (2, 2) (used by the filtered variants)."""
    if ctx.variant in ("passive", "mutual"):
        return jnp.zeros_like(m.q)
    _, jinv, w, _, _ = _reference(g, ctx.kobs, m, ctx.variant, ctx.exact_sign)
    return matvec(jinv, w)


def torque(g: TaskGains, m: Measurements, z: Array, ctx: Context) -> tuple[Array, Array]:
    """Control torque without ``Theta_r`` and the controller-state derivative, (2, 2) each."""
    variant = ctx.variant
    eps, jinv, w, k, php = _reference(g, ctx.kobs, m, variant, ctx.exact_sign)
    qhat = matvec(jinv, w)
    dz = jnp.zeros_like(z)
    if variant in ("passive", "mutual"):
        eps_dot = other(m.xhat_dot) - m.xhat_dot
        qhat_dot = matvec(inv_dot(jinv, m.jbar_dot), w) + matvec(jinv, k * php * eps_dot)
    else:
        qhat_dot = (qhat - z) / g.Tf
        dz = qhat_dot
    S = m.qd - qhat
    if variant == "printed":
        spring = matvec(m.jbar, eps)
    else:
        spring = g.k6[:, None] * matvec(transpose(m.jbar), eps)
    tau = -g.k5[:, None] * spow(S, g.sigma4) + matvec(m.H, qhat_dot) + matvec(m.C, qhat) + spring
    return tau, dz


# ----------------------------------------------------------------------------- component form


def _reference_c(g: TaskGains, kobs: KinObsGains, i: int, v: View, variant: str, exact_sign: bool):
    own, oth = v.own, v.other
    eps = oth.x - own.x
    jinv = dls_inverse_c(own.jbar, g.rho)
    ph, php = phi_and_prime_c(eps, g.sigma4, g.lam)
    if variant == "passive":
        k = g.k4c[i]
        w = k * ph - own.kin_inj
    elif variant == "mutual":
        k = g.k4c[i]
        w = oth.xhat_dot + k * ph - own.kin_inj
    elif variant == "printed":
        k = kobs.k4[i]
        c = kobs.c4[i] * own.qd_norm
        sw = c * own.xtilde.map(lambda x: ssign(x, kobs.mu, exact_sign))
        w = own.xhat_dot + k * ph - sw
    else:
        raise ValueError(f"smobc_task variant: got {variant!r}; allowed: {', '.join(VARIANTS)}")
    return eps, jinv, w, k, php


def init_c(g: TaskGains, i: int, v: View, ctx: Context):
    """:func:`init` for robot ``i`` in component form."""
    if ctx.variant in ("passive", "mutual"):
        return zeros_vec(v.own.q.x)
    _, jinv, w, _, _ = _reference_c(g, ctx.kobs, i, v, ctx.variant, ctx.exact_sign)
    return jinv @ w


def torque_c(g: TaskGains, i: int, v: View, z, ctx: Context):
    """:func:`torque` for robot ``i`` in component form: ``(tau_i, dz_i)``."""
    own, oth = v.own, v.other
    variant = ctx.variant
    eps, jinv, w, k, php = _reference_c(g, ctx.kobs, i, v, variant, ctx.exact_sign)
    qhat = jinv @ w
    dz = zeros_vec(eps.x)
    if variant in ("passive", "mutual"):
        eps_dot = oth.xhat_dot - own.xhat_dot
        qhat_dot = inv_dot_c(jinv, own.jbar_dot) @ w + jinv @ ((k * php) * eps_dot)
    else:
        qhat_dot = (qhat - z[i]) / g.Tf
        dz = qhat_dot
    S = own.qd - qhat
    spring = own.jbar @ eps if variant == "printed" else g.k6[i] * (own.jbar.T @ eps)
    tau = -g.k5[i] * spow_c(S, g.sigma4) + own.H @ qhat_dot + own.C @ qhat + spring
    return tau, dz


CONTROLLER = Controller(
    name="smobc_task",
    key="task",
    default_gains=default_gains,
    init=init,
    torque=torque,
    variants=VARIANTS,
    space="task",
    adds_observer=True,
    kinematic_observer=True,
    label="SMOBC",
    description="task-space SMOBC with the kinematic observer, eqs. (46)-(51)",
    components=ComponentLaw(torque=torque_c, init=init_c),
)
