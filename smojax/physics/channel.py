"""Channel and sensor impairments: delays, packet loss, sensor noise, quantisation, saturation.

Beyond the paper (which assumes an ideal link and ideal sensors), smojax models what a
teleoperator lives with. Every magnitude is an array leaf of :class:`Impairments`
(sweepable, samplable); the structure is static (``SimConfig.channel``,
``SimConfig.sensors``, ``SimConfig.max_delay``).

**Link.** Each robot sends a :class:`Packet` of its measured ``q``, ``qd`` [rad, rad/s],
task position ``X`` [m] and estimated task velocity ``Xhat_dot`` [m/s] every step
``dt``. The packets of the last ``L = round(max_delay / dt) + 1`` steps live in a ring
buffer in the scan carry. The packet from robot ``j`` that the other robot uses at step
``n`` is the one sent at step ``n - k_j(t)`` with
``k_j(t) = round(d_j(t) / dt)``, clipped to ``[0, L - 1]``, and
``d_j(t) = delay_j + jitter_amp * sin(2 pi jitter_freq t)`` (so a time-varying delay
stays within ``delay_j +- jitter_amp``; ``max_delay`` must cover it). Before the first
packet arrives the receiver holds the initial packet. Packet loss: each step, the
packet due from robot ``j`` is dropped with probability ``loss_j`` (independent
Bernoulli draws from the setting's ``seed``); the receiver then holds the last packet
it used (zero-order hold). ``j = 0`` is local -> remote, ``j = 1`` remote -> local.

**Sensors.** The controllers read ``q_m = Q(q + noise_q w)``, ``qd_m = Q(qd + noise_qd w')``
(``w, w'`` standard normal per step and joint, ``Q`` rounding to the resolution
``quant_q`` / ``quant_qd``, 0 = off), and ``X_m = FK(q_m)``, ``Xhat_dot_m = Jbar qd_m +
injection``; the plant, the dynamics observer and the kinematic observer run on the
true signals (encoder-side observers). The controllers' model terms ``H``, ``C``,
``Jbar`` stay at the true configuration.

**Actuators.** The applied torque is ``clip(tau, -tau_max, tau_max)`` per joint
(``tau_max = inf``: off); metrics see the applied torque. ``SimConfig.saturation = False``
compiles the clip out (what sweeps that never set ``imp.tau_max`` do).

With every magnitude zero (and ``tau_max = inf``) the impaired loop computes exactly
the nominal one (tested bit for bit).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from smojax._types import Array, host_array
from smojax._rules import NONNEG, POSITIVE, PROBABILITY, leaf_rules


@leaf_rules(
    delay=NONNEG, jitter_amp=NONNEG, jitter_freq=NONNEG, loss=PROBABILITY, noise_q=NONNEG,
    noise_qd=NONNEG, quant_q=NONNEG, quant_qd=NONNEG, tau_max=POSITIVE, seed=NONNEG,
)
class Impairments(NamedTuple):
    """Channel, sensor and actuator impairments (array leaves; (2,) = per direction or robot).

    Attributes:
      delay: transport delay of the packets from robot j (j = 0 local, 1 remote) [s], (2,).
      jitter_amp: amplitude of the sinusoidal delay variation [s], (2,).
      jitter_freq: its frequency [Hz], (2,).
      loss: probability that a packet from robot j is lost [-], (2,).
      noise_q: standard deviation of the position noise [rad]. noise_qd: of the velocity noise [rad/s].
      quant_q: position quantisation step [rad] (0 = off). quant_qd: velocity step [rad/s].
      tau_max: actuator saturation per joint [N m] (inf = off).
      seed: seed of the setting's loss and noise draws (an integer-valued float).
    """

    delay: Array
    jitter_amp: Array
    jitter_freq: Array
    loss: Array
    noise_q: Array
    noise_qd: Array
    quant_q: Array
    quant_qd: Array
    tau_max: Array
    seed: Array


def no_impairments() -> Impairments:
    z2 = host_array([0.0, 0.0])
    z = host_array(0.0)
    return Impairments(z2, z2, z2, z2, z, z, z, z, host_array(float("inf")), z)


class Packet(NamedTuple):
    """What one robot sends per step (leading axis: the robot, or the buffer slot then the robot)."""

    q: Array
    qd: Array
    x: Array
    xhat_dot: Array


class Link(NamedTuple):
    """Per-step link record: the packets sent (by robot) and used (by sender) at this step."""

    sent: Packet
    used: Packet


class ChannelState(NamedTuple):
    """The ring buffer ``buf`` (L, 2, 2) per packet field and the last used packets (2, 2)."""

    buf: Packet
    last: Packet


class LinkInput(NamedTuple):
    """What the step hands the vector field: the buffered packets due now, per sender,
    whether each sender's delay is zero steps (use the packet being sent), whether each
    is lost (hold ``last``), and the sensor-noise draws (2, 2) for q and qd."""

    due: Packet
    immediate: Array
    lost: Array
    last: Packet
    w_q: Array
    w_qd: Array


def init_channel(pkt0: Packet, n_slots: int) -> ChannelState:
    """A buffer filled with the initial packet (what a receiver holds before the first arrival)."""
    buf = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(v, (n_slots,) + v.shape), pkt0)
    return ChannelState(buf, pkt0)


def delay_steps(imp: Impairments, t, dt: float, n_slots: int) -> Array:
    """``k_j(t)`` (2,) int32: the delay of each sender's packets in steps."""
    d = imp.delay + imp.jitter_amp * jnp.sin(2.0 * math.pi * imp.jitter_freq * t)
    k = jnp.round(d / dt)
    return jnp.clip(k, 0, n_slots - 1).astype(jnp.int32)


def _key(imp: Impairments, n):
    return jax.random.fold_in(jax.random.PRNGKey(imp.seed.astype(jnp.uint32)), n)


def link_input(ch: ChannelState | None, imp: Impairments, n, t, dt: float, n_slots: int, sensors: bool,
               dtype) -> LinkInput:
    """Everything random or buffered that step ``n`` needs, drawn before the integrator runs."""
    key = _key(imp, n)
    kq, kqd, kl = jax.random.split(key, 3)
    if sensors:
        w_q = jax.random.normal(kq, (2, 2), dtype)
        w_qd = jax.random.normal(kqd, (2, 2), dtype)
    else:
        w_q = w_qd = jnp.zeros((2, 2), dtype)
    if ch is None:
        z = jnp.zeros((2, 2), dtype)
        pz = Packet(z, z, z, z)
        return LinkInput(pz, jnp.ones(2, bool), jnp.zeros(2, bool), pz, w_q, w_qd)
    k = delay_steps(imp, t, dt, n_slots)
    # slot (n - k) mod L; before the first arrival (n < k) that slot still holds the
    # initial packet the buffer was filled with, since only slots 0 .. n - 1 are written
    idx = jnp.mod(n - k, n_slots)
    due = jax.tree_util.tree_map(lambda b: b[idx, jnp.arange(2)], ch.buf)
    lost = jax.random.uniform(kl, (2,), dtype) < imp.loss
    return LinkInput(due, k == 0, lost, ch.last, w_q, w_qd)


def received(li: LinkInput, sent: Packet) -> Packet:
    """The packet each sender's receiver uses now (by sender)."""
    def pick(due, cur, last):
        use = jnp.where(li.immediate[:, None], cur, due)
        return jnp.where(li.lost[:, None], last, use)

    return Packet(*(pick(d, c, h) for d, c, h in zip(li.due, sent, li.last)))


def push(ch: ChannelState, n, link: Link, n_slots: int) -> ChannelState:
    """Write this step's sent packets into slot ``n mod L`` and remember the used ones."""
    i = jnp.mod(n, n_slots)
    buf = jax.tree_util.tree_map(lambda b, v: b.at[i].set(v), ch.buf, link.sent)
    return ChannelState(buf, link.used)


def quantise(v, step):
    """Round to a multiple of ``step`` (``step = 0``: unchanged)."""
    safe = jnp.where(step > 0, step, 1.0)
    return jnp.where(step > 0, safe * jnp.round(v / safe), v)


def sense(imp: Impairments, q, qd, li: LinkInput):
    """Measured ``(q_m, qd_m)`` (2, 2) from the true ones."""
    return quantise(q + imp.noise_q * li.w_q, imp.quant_q), quantise(qd + imp.noise_qd * li.w_qd, imp.quant_qd)


def saturate(imp: Impairments, tau):
    return jnp.clip(tau, -imp.tau_max, imp.tau_max)
