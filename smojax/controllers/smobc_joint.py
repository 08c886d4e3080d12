"""Joint-space SMOBC, eqs. (19)-(24), in three named variants.

The observer compensation ``Theta_r`` is added by the step (it is the stiff term
the semi-implicit integrator handles); a controller returns the rest of the torque.
With ``e_a = q_b - q_a`` and ``sigma = p2/q2``:

``"passive"`` (default; docs/paper-notes.md, J6)
    Reference velocity without the other robot's velocity feed-forward::

        qhat_i = k1 Phi(e_i),   s_i = qhat_i - qd_i,   dqhat_i/dt = k1 Phi'(e_i) de_i/dt
        tau_i  = H_i dqhat_i/dt + C_i qhat_i + k3 [s_i]^sigma + k2 e_i  (+ Theta_r)

    ``dqhat/dt`` contains velocities only, so the law is explicit. With exact
    ``Theta_r`` the closed loop is ``H s' + C s + k3 [s]^sigma + k2 e = 0`` and
    ``V = sum_i s_i^T H_i s_i / 2 + k2 |e_a|^2 / 2`` has
    ``dV/dt = -sum_i (k3 s_i^T [s_i]^sigma + k1 k2 e_i^T Phi(e_i)) <= 0`` (Property 2).

``"feedforward"``
    Keeps the printed mutual feed-forward ``qhat_a = qd_b + k1 Phi(e_a)`` and drops
    the acceleration ``qdd_b`` from ``dqhat/dt``; spring ``+k2 e``.

``"printed"``
    (21)-(24) as printed: the algebraic loop solved exactly,
    ``qhat_a = ((k2 + 1) qd_a - qd_b - k1 Phi(e_a)) / k2``; ``dqhat/dt`` realised
    causally by a first-order filtered derivative (time constant ``Tf``, the
    controller state); spring ``-k2 e``. It is expected to diverge and end with a
    non-ok status (docs/paper-notes.md, J6).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from smojax._algebra import Vec2, zeros_vec
from smojax._math import phi, phi_and_prime, pow_explog, spow
from smojax._types import Array, host_array
from smojax._rules import EXPONENT, NONNEG, POSITIVE, leaf_rules
from smojax.controllers._common import matvec, other, phi_and_prime_c, spow_c
from smojax.controllers.protocol import ComponentLaw, Context, Controller, Measurements, View

VARIANTS = ("passive", "feedforward", "printed")


@leaf_rules(k1=POSITIVE, k2=NONNEG, k3=POSITIVE, sigma2=EXPONENT, lam=POSITIVE, Tf=POSITIVE)
class JointGains(NamedTuple):
    """Joint-space controller gains; per-robot leaves have shape (2,).

    Attributes:
      k1: reference gain [rad^(1-sigma2)/s]. k2: spring [N m/rad]. k3: damping gain.
      sigma2: exponent ``p2/q2`` in (0, 1). lam: ``lambda`` of Phi (19) [rad].
      Tf: derivative-filter time constant of the ``"printed"`` variant [s].
    """

    k1: Array
    k2: Array
    k3: Array
    sigma2: Array
    lam: Array
    Tf: Array


def paper_gains() -> JointGains:
    """Section 4.1's k1 = 0.05, k2 = 6, k3 = 4, p2/q2 = 17/47; lambda = 0.01 rad, Tf = 1 ms (smojax's)."""
    return JointGains(
        host_array([0.05, 0.05]), host_array([6.0, 6.0]), host_array([4.0, 4.0]), host_array(17.0 / 47.0), host_array(0.01),
        host_array(1e-3),
    )


def _printed_qhat(g: JointGains, m: Measurements) -> Array:
    e = other(m.q) - m.q
    k1, k2 = g.k1[:, None], g.k2[:, None]
    return ((k2 + 1.0) * m.qd - other(m.qd) - k1 * phi(e, g.sigma2, g.lam)) / k2


def init(g: JointGains, m: Measurements, ctx: Context) -> Array:
    """Controller state: the derivative-filter state (2, 2) (used by ``"printed"``)."""
    if ctx.variant == "printed":
        return _printed_qhat(g, m)
    return jnp.zeros_like(m.q)


def torque(g: JointGains, m: Measurements, z: Array, ctx: Context) -> tuple[Array, Array]:
    """Control torque without ``Theta_r`` and the controller-state derivative.

    Returns:
      ``(tau, dz/dt)``, both (2, 2).
    """
    variant = ctx.variant
    e = other(m.q) - m.q
    ed = other(m.qd) - m.qd
    k1, k2, k3 = g.k1[:, None], g.k2[:, None], g.k3[:, None]
    dz = jnp.zeros_like(z)
    if variant in ("passive", "feedforward"):
        ph, php = phi_and_prime(e, g.sigma2, g.lam)
        qhat = k1 * ph + (other(m.qd) if variant == "feedforward" else 0.0)
        qhat_dot = k1 * php * ed
        spring = k2 * e
    elif variant == "printed":
        qhat = _printed_qhat(g, m)
        qhat_dot = (qhat - z) / g.Tf
        dz = qhat_dot
        spring = -k2 * e
    else:
        raise ValueError(f"smobc_joint variant: got {variant!r}; allowed: {', '.join(VARIANTS)}")
    s = qhat - m.qd
    tau = matvec(m.H, qhat_dot) + matvec(m.C, qhat) + k3 * spow(s, g.sigma2) + spring
    return tau, dz


# ----------------------------------------------------------------------------- component form


def _printed_qhat_c(g: JointGains, i: int, v: View) -> Vec2:
    e = v.other.q - v.own.q
    k1, k2 = g.k1[i], g.k2[i]
    ph = e.map(lambda c: phi(c, g.sigma2, g.lam, pow_explog))
    return ((k2 + 1.0) * v.own.qd - v.other.qd - k1 * ph) / k2


def init_c(g: JointGains, i: int, v: View, ctx: Context) -> Vec2:
    """:func:`init` for robot ``i`` in component form."""
    if ctx.variant == "printed":
        return _printed_qhat_c(g, i, v)
    return zeros_vec(v.own.q.x)


def torque_c(g: JointGains, i: int, v: View, z, ctx: Context):
    """:func:`torque` for robot ``i`` in component form: ``(tau_i, dz_i)``."""
    own, oth = v.own, v.other
    variant = ctx.variant
    e = oth.q - own.q
    k1, k2, k3 = g.k1[i], g.k2[i], g.k3[i]
    dz = zeros_vec(e.x)
    if variant in ("passive", "feedforward"):
        ph, php = phi_and_prime_c(e, g.sigma2, g.lam)
        qhat = k1 * ph + oth.qd if variant == "feedforward" else k1 * ph
        qhat_dot = (k1 * php) * (oth.qd - own.qd)
        spring = k2 * e
    elif variant == "printed":
        qhat = _printed_qhat_c(g, i, v)
        qhat_dot = (qhat - z[i]) / g.Tf
        dz = qhat_dot
        spring = -k2 * e
    else:
        raise ValueError(f"smobc_joint variant: got {variant!r}; allowed: {', '.join(VARIANTS)}")
    s = qhat - own.qd
    tau = own.H @ qhat_dot + own.C @ qhat + k3 * spow_c(s, g.sigma2) + spring
    return tau, dz


CONTROLLER = Controller(
    name="smobc_joint",
    key="joint",
    default_gains=paper_gains,
    init=init,
    torque=torque,
    variants=VARIANTS,
    space="joint",
    adds_observer=True,
    label="SMOBC",
    description="joint-space SMOBC, eqs. (19)-(24)",
    components=ComponentLaw(torque=torque_c, init=init_c),
)
