"""The two sliding-mode observers of the paper (one robot or the stacked pair).

Dynamics observer, eqs. (16)-(18)::

    chi    = qd - delta
    H ddelta/dt = K chi + tau_in - C delta + b1 sgn(chi) + b2 [chi]^sigma1
    Theta_r = -K chi - C chi - b1 sgn(chi) - b2 [chi]^sigma1

With the plant ``H qdd = tau_in - C qd - Theta`` this gives ``H dchi/dt = Theta_r - Theta``,
so ``Theta_r -> Theta`` once ``chi`` slides (eq. (34)). ``tau_in`` is the torque the
observer is told about: the control torque, plus the sensed external torque
``J^T f`` when force feedback is on (docs/paper-notes.md, P13).

Kinematic observer, eq. (46)::

    dXhat/dt = Jbar qd - c4 |qd| sgn(Xtilde) - k4 [Xtilde]^sigma3,  Xtilde = Xhat - X

Its injection (the last two terms) converges to ``Delta J qd`` on the sliding surface.

The ``*_gain`` helpers return the frozen diagonal gains ``G`` with
``(switching + power terms)(x) == G * x``; the semi-implicit integrator treats those
terms implicitly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from smojax._math import solve2, spow, spow_and_gain, ssign, ssign_gain
from smojax._types import Array, host_array
from smojax._rules import EXPONENT, NONNEG, POSITIVE, leaf_rules

_GAIN_FLOOR = 1e-30  # floor of |x| inside frozen gains of power/sign terms


@leaf_rules(K=POSITIVE, b1=POSITIVE, b2=POSITIVE, sigma1=EXPONENT, mu=POSITIVE)
class SMOGains(NamedTuple):
    """Dynamics-observer gains (eqs. (17)-(18)); per-robot leaves have shape (2,).

    Attributes:
      K: linear gain [N m s/rad]. b1: switching gain [N m]. b2: power gain.
      sigma1: exponent ``p1/q1`` in (0, 1). mu: smooth-sign width [rad/s].
    """

    K: Array
    b1: Array
    b2: Array
    sigma1: Array
    mu: Array


@leaf_rules(k4=POSITIVE, c4=NONNEG, sigma3=EXPONENT, mu=POSITIVE)
class KinObsGains(NamedTuple):
    """Kinematic-observer gains (eq. (46)).

    Attributes:
      k4: power gain (2,) [m^(1-sigma3)/s]. c4: switching gain (2,), a bound on
      ``|Delta J|`` [m/rad]. sigma3: exponent ``p3/q3``. mu: smooth-sign width [m].
    """

    k4: Array
    c4: Array
    sigma3: Array
    mu: Array


def paper_smo_gains() -> SMOGains:
    """Section 4.1: K = 1700, b1 = 18, b2 = 3.5, p1/q1 = 17/23; mu = 1e-3 (smojax's)."""
    return SMOGains(host_array([1700.0, 1700.0]), host_array([18.0, 18.0]), host_array([3.5, 3.5]), host_array(17.0 / 23.0),
                    host_array(1e-3))


def default_kobs_gains() -> KinObsGains:
    """smojax's kinematic-observer gains (not given in the paper): k4 = 10, c4 = 0.5, 3/5."""
    return KinObsGains(host_array([10.0, 10.0]), host_array([0.5, 0.5]), host_array(3.0 / 5.0), host_array(1e-3))


def _col(x):
    """Per-robot gain as a column, broadcasting against ``(..., joint)`` arrays."""
    return jnp.asarray(x)[..., None]


def _mv(M, v):
    return jnp.einsum("...ij,...j->...i", M, v)


def smo_terms(g: SMOGains, C: Array, chi: Array, exact_sign: bool = False) -> tuple[Array, Array]:
    """``(Theta_r, G)``: :func:`smo_output` and :func:`smo_stiff_gain` sharing one power."""
    pw, pgain = spow_and_gain(chi, g.sigma1, _GAIN_FLOOR)
    theta_r = -_col(g.K) * chi - _mv(C, chi) - _col(g.b1) * ssign(chi, g.mu, exact_sign) - _col(g.b2) * pw
    G = _col(g.K) + _col(g.b1) * ssign_gain(chi, g.mu, exact_sign, _GAIN_FLOOR) + _col(g.b2) * pgain
    return theta_r, G


def kobs_terms(g: KinObsGains, xtilde: Array, qd_norm, exact_sign: bool = False) -> tuple[Array, Array]:
    """``(injection, Gx)``: :func:`kobs_injection` and :func:`kobs_stiff_gain` sharing one power."""
    pw, pgain = spow_and_gain(xtilde, g.sigma3, _GAIN_FLOOR)
    c = _col(g.c4 * qd_norm)
    inj = -c * ssign(xtilde, g.mu, exact_sign) - _col(g.k4) * pw
    Gx = c * ssign_gain(xtilde, g.mu, exact_sign, _GAIN_FLOOR) + _col(g.k4) * pgain
    return inj, Gx


def smo_output(g: SMOGains, C: Array, chi: Array, exact_sign: bool = False) -> Array:
    """Observer estimate ``Theta_r`` (eq. (18)), shape ``(..., 2)`` [N m].

    Works for one robot (scalar gains, ``chi`` (2,)) or the pair (gains (2,), ``chi`` (2, 2)).
    """
    return smo_terms(g, C, chi, exact_sign)[0]


def smo_stiff_gain(g: SMOGains, chi: Array, exact_sign: bool = False) -> Array:
    """Frozen gain ``G`` with ``K chi + b1 sgn(chi) + b2 [chi]^sigma1 == G * chi``, (2,)."""
    return smo_terms(g, jnp.zeros(chi.shape + chi.shape[-1:], chi.dtype), chi, exact_sign)[1]


def smo_delta_dot(g: SMOGains, H: Array, C: Array, chi: Array, delta: Array, tau_in: Array, exact_sign: bool = False):
    """``d delta/dt`` of eq. (17), shape ``(..., 2)`` [rad/s^2]."""
    inj = _col(g.K) * chi + _col(g.b1) * ssign(chi, g.mu, exact_sign) + _col(g.b2) * spow(chi, g.sigma1)
    return solve2(H, inj + tau_in - _mv(C, delta))


def kobs_injection(g: KinObsGains, xtilde: Array, qd_norm, exact_sign: bool = False) -> Array:
    """Output injection ``-c4 |qd| sgn(Xt) - k4 [Xt]^sigma3`` (estimate of ``Delta J qd``) [m/s]."""
    return kobs_terms(g, xtilde, qd_norm, exact_sign)[0]


def kobs_stiff_gain(g: KinObsGains, xtilde: Array, qd_norm, exact_sign: bool = False) -> Array:
    """Frozen gain ``G`` with ``-injection == G * Xtilde``, shape (2,) [1/s]."""
    return kobs_terms(g, xtilde, qd_norm, exact_sign)[1]


def smooth_norm(v: Array, eps: float = 1e-12) -> Array:
    """``sqrt(|v|^2 + eps^2)`` over the last axis: the norm with a finite gradient at 0."""
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + eps**2)
