"""Plant + observers + controller composed into one vector field and one scan step.

For robot ``i`` (nominal model ``H, C`` = Table 1 with the chosen C form; plant
``(1 + rel_H) H``, ``(1 + rel_C) C``, see :mod:`smojax.uncertainty`)::

    plant     (1+rel_H) H qdd = tau + J^T f_ext - (1+rel_C) C qd - g - F_c - theta_s + d
    observer  eq. (17) with tau_in = tau (+ J^T f_sensed if force_feedback)
    control   tau = tau_ctrl(measurements) + Theta_r       (SMOBC)

The stiff part of ``Theta_r`` (``-G chi``) is returned separately so that the
semi-implicit integrator can treat it implicitly (:mod:`smojax.integrators`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from smojax.physics import channel as chan
from smojax._math import inv2
from smojax._types import STATUS_DIVERGED, STATUS_NONFINITE, STATUS_OK
from smojax.controllers.protocol import Context, Measurements
from smojax.controllers._common import matvec, transpose
from smojax.engine.integrators import INTEGRATORS
from smojax.engine.metrics import Acc
from smojax.engine.metrics import update as metrics_update
from smojax.physics.model import coriolis_matrix, end_effector, gravity, jacobian, jacobian_dot, mass_matrix
from smojax.physics.observers import kobs_terms, smo_terms, smooth_norm
from smojax.engine.params import Params, SimConfig
from smojax.physics.robots import with_link_lengths
from smojax.engine.state import Diagnostics, State, Stiff
from smojax.physics.uncertainty import disturbance, human_force, theta_extra, wall_force

_pair = jax.vmap  # single-robot model functions mapped over the robot axis


def nominal_robot(p: Params):
    """The controller's kinematic model: link lengths ``(1 + rel_l) l``."""
    r = p.robot
    return with_link_lengths(r, r.l1 * (1.0 + p.unc.rel_l1), r.l2 * (1.0 + p.unc.rel_l2))


def plant_robot(p: Params):
    """The plant's physical parameters: Table 1's with the relative errors ``unc.rel_m``,
    ``unc.rel_I``, ``unc.rel_lc2`` applied (equal to ``p.robot`` when they are zero)."""
    r, u = p.robot, p.unc
    return r._replace(m1=r.m1 * (1.0 + u.rel_m[:, 0]), m2=r.m2 * (1.0 + u.rel_m[:, 1]),
                      I1=r.I1 * (1.0 + u.rel_I[:, 0]), I2=r.I2 * (1.0 + u.rel_I[:, 1]), l3=r.l3 * (1.0 + u.rel_lc2))


def _measure(t, x: State, p: Params, cfg: SimConfig):
    """Model quantities and the measurement record at (t, x)."""
    rob = p.robot
    nom = nominal_robot(p)
    exact = cfg.sign == "exact"
    H = _pair(mass_matrix)(rob, x.q)
    C = _pair(functools.partial(coriolis_matrix, form=cfg.coriolis))(rob, x.q, x.qd)
    X = _pair(end_effector)(rob, x.q)
    J = _pair(jacobian)(rob, x.q)
    Xd = matvec(J, x.qd)
    jbar = _pair(jacobian)(nom, x.q)
    jbar_dot = _pair(jacobian_dot)(nom, x.q, x.qd)
    xtilde = x.xhat - X
    qd_norm = smooth_norm(x.qd)
    if cfg.ctrl.kinematic_observer:
        inj, Gx = kobs_terms(p.kobs, xtilde, qd_norm, exact)
    else:  # only controllers that declare it (task-space SMOBC) run the kinematic observer
        inj, Gx = jnp.zeros_like(xtilde), jnp.zeros_like(xtilde)
    f_ext = jnp.stack([human_force(p.human, t), wall_force(p.wall, X[1], Xd[1])])
    m = Measurements(t, x.q, x.qd, X, H, C, jbar, jbar_dot, matvec(jbar, x.qd) + inj, inj, xtilde, qd_norm, f_ext)
    return m, J, Xd, Gx


def _context(p: Params, cfg: SimConfig) -> Context:
    return Context(cfg.variant, cfg.sign == "exact", p.robot, nominal_robot(p), p.kobs)


def _gains(p: Params, cfg: SimConfig):
    return getattr(p.gains, cfg.ctrl.key)


def _controller(p: Params, m: Measurements, z, cfg: SimConfig):
    """The registered controller's ``(tau, dz/dt)``."""
    return cfg.ctrl.torque(_gains(p, cfg), m, z, _context(p, cfg))


def init_state(p: Params, cfg: SimConfig) -> State:
    """Initial state: plant at ``p.init``, ``delta(0) = qd(0)``, ``Xhat(0) = X(0)``, the controller's ``init``."""
    q0, qd0 = p.init.q0, p.init.qd0
    x0 = State(q0, qd0, qd0, _pair(end_effector)(p.robot, q0), jnp.zeros_like(q0))
    m, _, _, _ = _measure(jnp.zeros((), q0.dtype), x0, p, cfg)
    return x0._replace(ctrl=cfg.ctrl.init(_gains(p, cfg), m, _context(p, cfg)))


def _controller_measurements(m: Measurements, p: Params, cfg: SimConfig, li) -> Measurements:
    """What the controllers read: the true record, or the noisy, quantised one."""
    if not cfg.sensors:
        return m
    q_m, qd_m = chan.sense(p.imp, m.q, m.qd, li)
    x_m = _pair(end_effector)(p.robot, q_m)
    return m._replace(q=q_m, qd=qd_m, x=x_m, xhat_dot=matvec(m.jbar, qd_m) + m.kin_inj)


def _view(m: Measurements, other: int, pkt) -> Measurements:
    """``m`` with robot ``other``'s transmitted entries replaced by the packet used."""
    return m._replace(q=m.q.at[other].set(pkt.q[other]), qd=m.qd.at[other].set(pkt.qd[other]),
                      x=m.x.at[other].set(pkt.x[other]), xhat_dot=m.xhat_dot.at[other].set(pkt.xhat_dot[other]))


def _linked_controller(p: Params, m: Measurements, z, cfg: SimConfig, li):
    """Each robot's controller on its own signals and the other robot's received packet."""
    sent = chan.Packet(m.q, m.qd, m.x, m.xhat_dot)
    used = chan.received(li, sent)
    tau_a, dz_a = _controller(p, _view(m, 1, used), z, cfg)  # the local side receives robot 1's packet
    tau_b, dz_b = _controller(p, _view(m, 0, used), z, cfg)
    pick = lambda a, b: jnp.stack([a[0], b[1]])  # noqa: E731
    return pick(tau_a, tau_b), jax.tree_util.tree_map(pick, dz_a, dz_b), chan.Link(sent, used)


def vector_field(t, x: State, p: Params, cfg: SimConfig, li=None) -> tuple[State, Stiff, Diagnostics]:
    """Explicit parts of ``dx/dt``, the stiff observer terms, and diagnostics at (t, x).

    ``li``: the step's :class:`~smojax.channel.LinkInput` (buffered packets, losses,
    noise draws) when ``cfg.channel`` or ``cfg.sensors`` is on.
    """
    exact = cfg.sign == "exact"
    m, J, Xd, Gx = _measure(t, x, p, cfg)
    unc = p.unc
    H, C = m.H, m.C
    plant = plant_robot(p) if cfg.plant_errors else p.robot
    Ct = _pair(functools.partial(coriolis_matrix, form="christoffel"))(plant, x.q, x.qd)
    g = _pair(functools.partial(gravity, form=cfg.gravity))(plant, x.q)
    Ht = (1.0 + unc.rel_H)[:, None, None] * (_pair(mass_matrix)(plant, x.q) if cfg.plant_errors else H)
    fric = unc.viscous * x.qd + unc.coulomb * jnp.tanh(x.qd / unc.coulomb_vel[:, None])
    dist = _pair(disturbance, in_axes=(0, None))(unc, t)
    tau_ext = matvec(transpose(J), m.f_sensed)
    rest = tau_ext - (1.0 + unc.rel_C)[:, None] * matvec(Ct, x.qd) - g - fric - theta_extra(p.theta, t) + dist

    mc = _controller_measurements(m, p, cfg, li)
    if cfg.channel:
        tau_ctrl, dz, link = _linked_controller(p, mc, x.ctrl, cfg, li)
    else:
        (tau_ctrl, dz), link = _controller(p, mc, x.ctrl, cfg), None
    alpha = 1.0 if cfg.uses_observer else 0.0  # SMOBC adds Theta_r; baselines only monitor it
    chi = x.qd - x.delta
    theta_r, G = smo_terms(p.smo, C, chi, exact)
    theta_ns = -matvec(C, chi)  # non-stiff part of Theta_r
    Ht_inv = inv2(Ht)
    H_inv = inv2(H)
    tau_cmd = tau_ctrl + alpha * theta_r
    if cfg.saturation:
        # the clipped excess enters the plant explicitly (exactly 0 when nothing clips); the
        # observer is fed the commanded torque, so Theta absorbs the saturation
        tau = chan.saturate(p.imp, tau_cmd)
        rest = rest + (tau - tau_cmd)
    else:
        tau = tau_cmd
    a_q = matvec(Ht_inv, tau_ctrl + alpha * theta_ns + rest)
    feed = tau_ext if cfg.force_feedback else jnp.zeros_like(tau_ext)
    a_delta = matvec(H_inv, tau_ctrl + alpha * theta_ns + feed - matvec(C, x.delta))
    P, R = alpha * Ht_inv, (1.0 - alpha) * H_inv

    qdd = a_q - matvec(P, G * chi)
    theta_true = tau_cmd + feed - matvec(H, qdd) - matvec(C, x.qd)
    diag = Diagnostics(
        tau=tau,
        theta_r=theta_r,
        theta_err=theta_r - theta_true,
        e=x.q[::-1] - x.q,
        eps=m.x[::-1] - m.x,
        x=m.x,
        xtilde=m.xtilde,
        f_ext=m.f_sensed,
        link=link,
    )
    dx = State(q=x.qd, qd=a_q, delta=a_delta, xhat=matvec(m.jbar, x.qd), ctrl=dz)
    return dx, Stiff(P=P, R=R, G=G, Gx=Gx, xtilde=m.xtilde, xdot=Xd), diag


def _finite(tree) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(leaf)) for leaf in leaves])


def make_step(p: Params, cfg: SimConfig):
    """The scan body ``step(carry, _) -> (carry, diag)`` of one setting.

    ``carry = (n, state, acc, status, t_fail, channel)``. Once a setting fails (non-finite
    state or ``|qd| > bands.qd_max``) its state is frozen at the last good value,
    its status records why, and its metrics stop accumulating; the other
    settings of a batch are untouched.
    """
    integ = INTEGRATORS[cfg.integrator]
    dt = cfg.dt

    linked = cfg.channel or cfg.sensors
    fields = cfg.accumulated

    def step(carry, _):
        n, x, acc, status, t_fail, ch = carry
        t = n.astype(x.q.dtype) * dt
        li = chan.link_input(ch, p.imp, n, t, dt, cfg.n_slots, cfg.sensors, x.q.dtype) if linked else None
        x_new, diag = integ(lambda tt, xx: vector_field(tt, xx, p, cfg, li), t, x, dt)
        ok_before = status == STATUS_OK
        finite = _finite(x_new) & _finite(diag)
        bounded = jnp.all(jnp.abs(x_new.qd) <= p.bands.qd_max)
        new_status = jnp.where(~finite, STATUS_NONFINITE, jnp.where(~bounded, STATUS_DIVERGED, STATUS_OK))
        fail_now = ok_before & (new_status != STATUS_OK)
        status = jnp.where(ok_before, new_status, status)
        t_fail = jnp.where(fail_now, t + dt, t_fail)
        keep = ok_before & ~fail_now
        x_out = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), x_new, x)
        acc_new = metrics_update(acc, diag, t, dt, p.bands, fields)
        acc_out = jax.tree_util.tree_map(lambda a, b: jnp.where(ok_before & finite, a, b), acc_new, acc)
        if cfg.channel:
            ch_new = chan.push(ch, n, diag.link, cfg.n_slots)
            ch = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), ch_new, ch)
        return (n + 1, x_out, acc_out, status, t_fail, ch), (x, diag)

    return step


def initial_carry(p: Params, cfg: SimConfig, acc: Acc):
    """``(n, state, acc, status, t_fail, channel)``; ``channel`` is ``None`` on the ideal link."""
    x0 = init_state(p, cfg)
    dtype = x0.q.dtype
    ch = None
    if cfg.channel:
        m, _, _, _ = _measure(jnp.zeros((), dtype), x0, p, cfg)
        ch = chan.init_channel(chan.Packet(m.q, m.qd, m.x, m.xhat_dot), cfg.n_slots)
    return (jnp.zeros((), jnp.int32), x0, acc, jnp.asarray(STATUS_OK, jnp.int32), jnp.asarray(jnp.inf, dtype), ch)
