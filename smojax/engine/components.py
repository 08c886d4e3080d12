"""The closed loop in component form: an engine option (``SimConfig.engine = "components"``).

The same plant, observers, controllers, channel and metrics as :mod:`smojax.engine.step`
(the documented reference, in pair arrays; the tests hold the two to 1e-12 per step),
written for XLA's CPU backend:

* every 2-vector and 2x2 matrix is held as its scalar components
  (:mod:`smojax._algebra`) and the two robots are separate values, so that the outer
  ``vmap`` gives flat ``(B,)`` arrays and element-wise work (no 2-element minor axes, no
  batched 2x2 ``dot``s, no ``stack`` concatenations in the loop);
* the joint angles' sines and cosines (:class:`~smojax.physics.components.Trig`) are
  computed once per step, at its end, and carried to the next step in the scan carry, so
  XLA cannot re-evaluate them inside every fusion that reads them;
* powers are ``exp(a log |x|)``, and in large batches (:data:`HELD_LOGS_ROWS` rows or more
  per kernel) or with time loops compiled whole each logarithm is a kernel of its own
  (:func:`holds_logs`).

The carry is ``(n, state, trig, acc, status, t_fail, channel)``; :func:`to_reference`
turns the component state into the reference :class:`~smojax.engine.state.State`
(final states and trajectories are reported in that form). The channel's ring buffer keeps
the reference's array form (it is indexed by the delay), packed and unpacked once per step.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from smojax import _elementary
from smojax._algebra import Mat2, Vec2, vec, zeros_vec
from smojax._types import STATUS_DIVERGED, STATUS_NONFINITE, STATUS_OK
from smojax.controllers.protocol import ComponentLaw, Measurements, Side, View
from smojax.engine import _parts, cintegrators, rows, runtime
from smojax.engine._tracing import traced_split, zeros_of
from smojax.engine.metrics import Acc
from smojax.engine.metrics import update_c as metrics_update
from smojax.engine.params import Params, SimConfig
from smojax.engine.state import Diagnostics, State
from smojax.engine.step import _context, _gains, nominal_robot
from smojax.physics import channel as chan
from smojax.physics import components as pc
from smojax.physics.uncertainty import theta_extra

ROBOTS = (0, 1)


class CState(NamedTuple):
    """The state in component form: per-robot pairs ``(local, remote)`` of Vec2, and the
    controller states ``(z_local, z_remote)``."""

    q: tuple
    qd: tuple
    delta: tuple
    xhat: tuple
    ctrl: tuple


class CStiff(NamedTuple):
    """Per robot: the coupling matrix ``M`` (``Ht^-1`` when the controller adds the observer's
    ``Theta_r``, where ``qdd -= M G chi``; ``H^-1`` otherwise, where ``ddelta += M G chi``),
    the frozen gains ``G``, ``Gx``, ``Xtilde`` and the true task velocity."""

    M: tuple
    G: tuple
    Gx: tuple
    xtilde: tuple
    xdot: tuple


class CDiag(NamedTuple):
    """:class:`~smojax.engine.state.Diagnostics` in component form (pairs of Vec2)."""

    tau: tuple
    theta_r: tuple
    theta_err: tuple
    e: tuple
    eps: tuple
    x: tuple
    xtilde: tuple
    f_ext: tuple
    link: object = None


# ----------------------------------------------------------------------------- controller adapter


def _pair_measurements(v: View, i: int) -> Measurements:
    """The reference-form record of a view (robot ``i``'s own side at index ``i``)."""
    s = (v.own, v.other) if i == 0 else (v.other, v.own)
    st = lambda f: _stack((getattr(s[0], f), getattr(s[1], f)))  # noqa: E731
    return Measurements(v.t, st("q"), st("qd"), st("x"), st("H"), st("C"), st("jbar"), st("jbar_dot"),
                        st("xhat_dot"), st("kin_inj"), st("xtilde"), jnp.stack([s[0].qd_norm, s[1].qd_norm]),
                        st("f_sensed"))


def _adapter(ctrl) -> ComponentLaw:
    """A controller without a component form, run per robot through its reference ``torque``
    (per-robot state: robot ``i``'s slice of the reference state)."""

    def init(g, i, v, ctx):
        return jax.tree_util.tree_map(lambda a: a[i], ctrl.init(_parts.join(g), _pair_measurements(v, i), _parts.join(ctx)))

    def torque(g, i, v, z, ctx):
        zz = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), *z)
        tau, dz = ctrl.torque(_parts.join(g), _pair_measurements(v, i), zz, _parts.join(ctx))  # array code: whole leaves
        return vec(tau[i]), jax.tree_util.tree_map(lambda a: a[i], dz)

    return ComponentLaw(torque=torque, init=init, to_array=lambda z: z, from_array=lambda a: a)


def law(cfg: SimConfig) -> ComponentLaw:
    """The component-form law of ``cfg``'s controller (its own, or the adapter)."""
    c = cfg.ctrl
    return c.components if c.components is not None else _adapter(c)


# ----------------------------------------------------------------------------- conversions


def _pairs(a) -> tuple:
    return (vec(a[0]), vec(a[1]))


def _stack(pair) -> Any:
    return jnp.stack([pair[0].array(), pair[1].array()])


def from_reference(x: State, cfg: SimConfig) -> CState:
    """A reference :class:`State` of one setting in component form."""
    lw = law(cfg)
    ctrl = tuple(lw.from_array(jax.tree_util.tree_map(lambda a: a[i], x.ctrl)) for i in ROBOTS)
    return CState(_pairs(x.q), _pairs(x.qd), _pairs(x.delta), _pairs(x.xhat), ctrl)


def to_reference(x: CState, cfg: SimConfig) -> State:
    """The reference :class:`State` of one setting (``vmap`` it over time or settings)."""
    lw = law(cfg)
    ctrl = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), lw.to_array(x.ctrl[0]), lw.to_array(x.ctrl[1]))
    return State(_stack(x.q), _stack(x.qd), _stack(x.delta), _stack(x.xhat), ctrl)


def diag_to_reference(d: CDiag) -> Diagnostics:
    """The reference :class:`Diagnostics` of one sample."""
    return Diagnostics(*(_stack(getattr(d, f)) for f in CDiag._fields[:-1]), link=d.link)


# ----------------------------------------------------------------------------- measurements


def _human_force(h, t) -> Vec2:
    """The operator's force at ``t`` (reference :func:`smojax.physics.uncertainty.human_force`)
    by component: each window's force where it is on, the windows added first to last."""
    comps = []
    for j in (0, 1):
        acc = None
        for k in range(len(h.t_on)):
            on = (t >= h.t_on[k]) & (t < h.t_off[k])
            f = h.force[k, j]
            f = jnp.where(on, f, jnp.zeros_like(f))
            acc = f if acc is None else acc + f
        comps.append(acc)
    return Vec2(*comps)


def _wall_force(w, x: Vec2, xd: Vec2) -> Vec2:
    pen = w.normal[0] * x.x + w.normal[1] * x.y - w.offset
    push = jnp.maximum(w.stiffness * pen + w.damping * (w.normal[0] * xd.x + w.normal[1] * xd.y), 0.0)
    f = jnp.where((pen > 0) & (w.enabled > 0), -push, 0.0)
    return Vec2(f * w.normal[0], f * w.normal[1])


class Derived(NamedTuple):
    """Parameter-only model quantities, per robot: computed once per run, outside the scan
    (:func:`make_step` closes over them), instead of once per step inside XLA's fusions.

    Attributes:
      robot: each robot's Table 1 entries. dyn: their ``d1..d4``. nominal: the controller's
      link lengths ``(l1, l2)``. plant, plant_dyn: the plant's entries and ``d1..d4`` (with
      ``unc.rel_m``, ``rel_I``, ``rel_lc2`` when ``SimConfig.plant_errors``). context: what the
      controllers read besides the measurements (:class:`smojax.controllers.protocol.Context`).
    """

    robot: tuple
    dyn: tuple
    nominal: tuple
    plant: tuple
    plant_dyn: tuple
    context: object


def derive(p: Params, cfg: SimConfig) -> Derived:
    """:class:`Derived` of one setting."""
    nom = nominal_robot(p)
    unc = p.unc
    robots = tuple(pc.robot_of(p.robot, i) for i in ROBOTS)
    dyns = tuple(pc.dyn(r) for r in robots)
    if cfg.plant_errors:
        plant = tuple(r._replace(m1=r.m1 * (1.0 + unc.rel_m[i, 0]), m2=r.m2 * (1.0 + unc.rel_m[i, 1]),
                                 I1=r.I1 * (1.0 + unc.rel_I[i, 0]), I2=r.I2 * (1.0 + unc.rel_I[i, 1]),
                                 l3=r.l3 * (1.0 + unc.rel_lc2[i])) for i, r in enumerate(robots))
        plant_dyn = tuple(pc.dyn(r) for r in plant)
    else:
        plant, plant_dyn = robots, dyns
    return Derived(robots, dyns, tuple((nom.l1[i], nom.l2[i]) for i in ROBOTS), plant, plant_dyn, _context(p, cfg))


class _Robot(NamedTuple):
    side: Side  # the true signals (plant, observers)
    J: Mat2
    xdot: Vec2
    Gx: Vec2
    d: pc.Dyn


def _measure(t, x: CState, trig, p: Params, cfg: SimConfig, dv: Derived) -> tuple[_Robot, _Robot]:
    """Per robot: model quantities and the true measurement record at (t, x)."""
    exact = cfg.sign == "exact"
    out = []
    xs = []
    for i in ROBOTS:
        r, d = dv.robot[i], dv.dyn[i]
        tr, q, qd = trig[i], x.q[i], x.qd[i]
        X = pc.end_effector(r, tr)
        J = pc.jacobian(r.l1, r.l2, tr)
        xs.append((X, J @ qd))
        out.append((r, tr, q, qd, d, X, J))
    f_ext = (_human_force(p.human, t), _wall_force(p.wall, *xs[1]))
    robots = []
    for i, (r, tr, q, qd, d, X, J) in enumerate(out):
        nl1, nl2 = dv.nominal[i]
        jbar = pc.jacobian(nl1, nl2, tr)
        xtilde = x.xhat[i] - X
        qd_norm = pc.smooth_norm(qd)
        if cfg.ctrl.kinematic_observer:
            k = p.kobs
            inj, Gx = pc.kobs_terms(k.k4[i], k.c4[i], k.sigma3, k.mu, xtilde, qd_norm, exact)
        else:
            inj, Gx = zeros_vec(q.x), zeros_vec(q.x)
        side = Side(q, qd, X, tr, pc.mass_matrix(d, tr), pc.coriolis_matrix(d, tr, qd, cfg.coriolis), jbar,
                    pc.jacobian_dot(nl1, nl2, tr, qd), jbar @ qd + inj, inj, xtilde, qd_norm, f_ext[i])
        robots.append(_Robot(side, J, xs[i][1], Gx, d))
    return tuple(robots)


def _sensed(side: Side, p: Params, li, i: int, dv: Derived) -> Side:
    """What the controllers read: the noisy, quantised record (reference ``_controller_measurements``)."""
    w_q, w_qd, imp = li.w_q[i], li.w_qd[i], p.imp
    q_m = Vec2(*(chan.quantise(c + imp.noise_q * w_q[j], imp.quant_q) for j, c in enumerate(side.q)))
    qd_m = Vec2(*(chan.quantise(c + imp.noise_qd * w_qd[j], imp.quant_qd) for j, c in enumerate(side.qd)))
    tr = pc.trig(q_m)
    x_m = pc.end_effector(dv.robot[i], tr)
    return side._replace(q=q_m, qd=qd_m, x=x_m, trig=tr, xhat_dot=side.jbar @ qd_m + side.kin_inj)


def _packet(sides) -> chan.Packet:
    """The packets the two robots send (the reference's array form, for the ring buffer)."""
    return chan.Packet(*(_stack((getattr(sides[0], k), getattr(sides[1], k))) for k in ("q", "qd", "x", "xhat_dot")))


def _received(side: Side, used, j: int) -> Side:
    q = vec(used.q[j])
    return side._replace(q=q, qd=vec(used.qd[j]), x=vec(used.x[j]), xhat_dot=vec(used.xhat_dot[j]), trig=pc.trig(q))


def _controllers(p: Params, cfg: SimConfig, t, sides, z, li, ctx):
    """Each robot's torque and controller-state derivative, and the link record (``ctx``: the
    controllers' context, :attr:`Derived.context`)."""
    lw, g = law(cfg), _gains(p, cfg)
    link = None
    views = (View(t, sides[0], sides[1]), View(t, sides[1], sides[0]))
    if cfg.channel:
        sent = _packet(sides)
        used = chan.received(li, sent)
        link = chan.Link(sent, used)
        views = (View(t, sides[0], _received(sides[1], used, 1)), View(t, sides[1], _received(sides[0], used, 0)))
    outs = [lw.torque(g, i, views[i], z, ctx) for i in ROBOTS]
    return tuple(o[0] for o in outs), tuple(o[1] for o in outs), link


# ----------------------------------------------------------------------------- vector field


def _materialize(fn, token):
    """``fn()``, computed once, into buffers.

    ``fn()`` is evaluated inside a conditional on ``token`` (always true at run time, unknown to
    the compiler; unbatched, so ``vmap`` keeps the conditional), whose results are buffers.
    Without it XLA fuses the flat element-wise graph into every consumer below and evaluates it
    there again: the finiteness test of ~50 leaves once per carry leaf, the vector field once
    per state component (measured: 3.5x the instructions and 0.3x the speed;
    docs/performance.md). ``lax.optimization_barrier`` does not stop that fusion on the CPU.
    The computation sits inside the branch, not in front of an identity branch, so that its
    results are written once into the conditional's buffers instead of being copied there leaf
    by leaf. ``fn`` is traced once: the zero branch needs its output types, and the taken
    branch evaluates the traced jaxpr again instead of tracing ``fn`` a second time (the same
    program; a second trace of the vector field took a fifth of lowering S1's batched program).
    The conditional returns each value the stage computes once; what it passes through from
    its inputs, its constants and repeated outputs are put back after it
    (:func:`~smojax.engine._tracing.traced_split`), so that they cost no copy or buffer.

    Where the process compiles with XLA's multi-output fusion (``smojax.use_cpu_kernels``
    ``"fused"`` or ``"fused-fma"``), XLA no longer duplicates work into several kernels and the
    conditional only costs: ``fn()`` is returned as it is (measured on one core, S1 in f64:
    1.05-1.23x with ``"fused"``, 1.09-1.13x with ``"fused-fma"``; docs/performance.md).
    """
    if token is None or runtime.cpu_kernels() != "plain":
        return fn()
    split = traced_split(fn)
    if not split.shapes:  # nothing computed: the stage passes values through
        return split.rebuild([])
    return split.rebuild(jax.lax.cond(token, split.computed, lambda: zeros_of(split.shapes)))


HELD_LOGS_ROWS = 4  # rows per kernel (256 settings) from which the powers' logarithms are held


def holds_logs() -> bool:
    """Whether the step being traced evaluates each power's float64 logarithm in a kernel of its own.

    A power ``exp(a log x)`` is one kernel: the logarithm's polynomial (about 40 operations;
    :mod:`smojax._elementary`) and ``exp`` in one long dependency chain per element, which
    LLVM vectorises but does not interleave. Held at a materialisation point
    (:func:`_materialize`), the logarithm is a kernel of its own and the power a short one: the
    same bits, and on one core (``taskset -c 1 python benchmarks/step_costs.py --part logs``)
    S1 and the joint workload 1.07-1.10x faster at 1024-2048 settings per kernel and
    1.02-1.03x at 256, but 0.94-0.98x at 64, where the extra kernels' dispatch (about 0.1 us
    each; XLA's runtime dispatches the kernels of a loop one by one) costs more than it saves.
    So: from :data:`HELD_LOGS_ROWS` rows per kernel
    (:func:`smojax.engine.rows.rows_per_kernel`), and at any batch when the process compiles
    its time loops whole (``smojax.use_cpu_kernels(..., loops="whole")``: no dispatch;
    1.06-1.14x from 64 settings). Under XLA's multi-output fusion the materialisation points
    are off, so holding changes nothing there (docs/performance.md, "Each power's logarithm in
    a kernel of its own").
    """
    if runtime.cpu_loops() == "whole":
        return True
    k = rows.rows_per_kernel()
    return k is not None and k >= HELD_LOGS_ROWS


class Exo(NamedTuple):
    """The time-dependent inputs' transcendentals at one instant: each robot's disturbance
    ``d(t)`` (Vec2) and the S1/S2 lumped torque ``theta_s(t)``. Carried like :class:`Trig`."""

    dist: tuple
    theta: object


def exogenous(p: Params, t) -> Exo:
    """:class:`Exo` at time ``t`` [s] (sines of the functions in effect: :mod:`smojax._elementary`)."""
    unc = p.unc
    dist = tuple(Vec2(*(unc.dist_amp[i, j] * _elementary.sin(unc.dist_freq[i, j] * t + unc.dist_phase[i, j]) for j in (0, 1)))
                 for i in ROBOTS)
    return Exo(dist, theta_extra(p.theta, t))


class Known(NamedTuple):
    """What the step hands the vector field besides the state: the sines and cosines of ``q``
    (:class:`Trig` per robot) and the exogenous inputs at ``t`` (:class:`Exo`)."""

    trig: tuple
    exo: Exo


def _trig_pair(x: CState):
    return (pc.trig(x.q[0]), pc.trig(x.q[1]))


def known(p: Params, t, x) -> Known:
    return Known(_trig_pair(x), exogenous(p, t))


def vector_field(t, x: CState, kn: Known, p: Params, cfg: SimConfig, li=None, token=None, dv: Derived | None = None):
    """``(dx, stiff, diag)`` at (t, x) in component form (reference :func:`smojax.engine.step.vector_field`).

    ``kn``: the sines and cosines of ``x.q`` and the exogenous inputs at ``t`` (:func:`known`).
    ``token``: the step's materialisation predicate (:func:`_materialize`), or ``None``.
    ``dv``: :func:`derive` of ``p`` (computed here when ``None``).
    """
    exact = cfg.sign == "exact"
    dv = derive(p, cfg) if dv is None else dv
    trig = kn.trig
    rob = _measure(t, x, trig, p, cfg, dv)
    sides = tuple(r.side for r in rob)
    csides = tuple(_sensed(s, p, li, i, dv) for i, s in enumerate(sides)) if cfg.sensors else sides
    tau_ctrl, dz, link = _materialize(lambda: _controllers(p, cfg, t, csides, x.ctrl, li, dv.context), token)
    adds = cfg.uses_observer
    unc, smo = p.unc, p.smo
    th = kn.exo.theta
    dq, dqd, ddelta, dxhat, stiff, diag = [], [], [], [], [], []
    for i in ROBOTS:
        s, rb, tr, qd = sides[i], rob[i], trig[i], x.qd[i]
        rp, dp = dv.plant[i], dv.plant_dyn[i]
        Hp = pc.mass_matrix(dp, tr) if cfg.plant_errors else s.H
        Ct = pc.coriolis_matrix(dp, tr, qd, "christoffel")
        g = pc.gravity(rp, dp, tr, cfg.gravity)
        Ht = (1.0 + unc.rel_H[i]) * Hp
        fric = Vec2(*(unc.viscous[i, j] * qd[j] + unc.coulomb[i, j] * jnp.tanh(qd[j] / unc.coulomb_vel[i]) for j in (0, 1)))
        dist = kn.exo.dist[i]
        tau_ext = rb.J.T @ s.f_sensed
        rest = tau_ext - (1.0 + unc.rel_C[i]) * (Ct @ qd) - g - fric - Vec2(th, th) + dist
        chi = qd - x.delta[i]
        theta_r, G = pc.smo_terms(smo.K[i], smo.b1[i], smo.b2[i], smo.sigma1, smo.mu, s.C, chi, exact)
        theta_ns = -(s.C @ chi)
        tc = tau_ctrl[i]
        tau_cmd = tc + theta_r if adds else tc
        if cfg.saturation:
            tau = tau_cmd.map(lambda v: chan.saturate(p.imp, v))
            rest = rest + (tau - tau_cmd)
        else:
            tau = tau_cmd
        Ht_inv, H_inv = Ht.inv(), s.H.inv()
        feed = tau_ext if cfg.force_feedback else zeros_vec(qd.x)
        u = tc + theta_ns if adds else tc
        a_q = Ht_inv @ (u + rest)
        a_delta = H_inv @ (u + feed - s.C @ x.delta[i])
        M = Ht_inv if adds else H_inv
        qdd = a_q - M @ (G * chi) if adds else a_q
        theta_true = tau_cmd + feed - s.H @ qdd - s.C @ qd
        dq.append(qd)
        dqd.append(a_q)
        ddelta.append(a_delta)
        dxhat.append(s.jbar @ qd)
        stiff.append((M, G, rb.Gx, s.xtilde, rb.xdot))
        diag.append((tau, theta_r, theta_r - theta_true, s.x))
    e0, eps0 = x.q[1] - x.q[0], sides[1].x - sides[0].x
    d = CDiag(
        tau=(diag[0][0], diag[1][0]),
        theta_r=(diag[0][1], diag[1][1]),
        theta_err=(diag[0][2], diag[1][2]),
        e=(e0, -e0),
        eps=(eps0, -eps0),
        x=(diag[0][3], diag[1][3]),
        xtilde=(sides[0].xtilde, sides[1].xtilde),
        f_ext=(sides[0].f_sensed, sides[1].f_sensed),
        link=link,
    )
    dx = CState(tuple(dq), tuple(dqd), tuple(ddelta), tuple(dxhat), dz)
    return dx, CStiff(*(tuple(s[k] for s in stiff) for k in range(5))), d


# ----------------------------------------------------------------------------- scan body


def _finite(tree) -> jax.Array:
    ok = None
    for leaf in jax.tree_util.tree_leaves(tree):
        f = jnp.all(jnp.isfinite(leaf))
        ok = f if ok is None else ok & f
    return ok


_WITHOUT = ("metrics", "status")


def make_step(p: Params, cfg: SimConfig, *, without: tuple[str, ...] = ()):
    """The scan body ``step(carry, i) -> (carry, (state, diag))`` of one setting, in component form.

    ``carry = (n, state, known, acc, status, t_fail, channel)``; failure handling as in
    :func:`smojax.engine.step.make_step`. ``i`` is the step's index (an unbatched int32
    scalar, as :func:`smojax.engine.simulate._scan_steps` carries it), whose only use is the
    always-true runtime predicate of the materialisation points.

    ``without``: for measurements of what the step's bookkeeping costs (``python
    benchmarks/bookkeeping.py``), not for runs: ``"metrics"`` leaves the
    metric accumulator at its initial value; ``"status"`` drops the status test, the selections
    that keep a failed setting's last state and the gate on the metrics (the status stays ok).
    The state's path is the same for a setting that does not fail.

    Raises:
      ValueError: for a name in ``without`` outside ``("metrics", "status")``.
    """
    without = (without,) if isinstance(without, str) else tuple(without)
    for w in without:
        if w not in _WITHOUT:
            raise ValueError(f"make_step: got without={tuple(without)!r}; allowed: names from {_WITHOUT}")
    integ = cintegrators.INTEGRATORS[cfg.integrator]
    dt = cfg.dt
    adds = cfg.uses_observer
    linked = cfg.channel or cfg.sensors
    # Outside the body, once: the parameter-only quantities and every parameter leaf's
    # components, so that the body holds no array of a leaf's whole shape (smojax.engine._parts);
    # the channel's link input, array code, reads its impairments whole.
    dv = _parts.split(derive(p, cfg))
    imp = p.imp
    p = _parts.split(p)
    fields = cfg.accumulated
    hold_logs = holds_logs()  # read while the batch is traced (the rows per kernel)

    def step(carry, i):
        n, x, kn, acc, status, t_fail, ch = carry
        token = i >= 0
        dtype = x.q[0].x.dtype
        t = n.astype(dtype) * dt
        li = chan.link_input(ch, imp, n, t, dt, cfg.n_slots, cfg.sensors, dtype) if linked else None
        hold = (lambda fn: _materialize(fn, token)) if hold_logs else None

        def vf(tt, xx, kk):
            with _elementary.held(hold):
                return _materialize(lambda: vector_field(tt, xx, kk, p, cfg, li, token, dv), token)

        x_new, diag = integ(vf, t, x, kn, dt, adds, lambda tt, xx: known(p, tt, xx))
        kn_new = known(p, (n + 1).astype(dtype) * dt, x_new)

        def health():
            """The new state's status code (one kernel runs the finiteness test of every leaf)."""
            finite = _finite(x_new) & _finite(diag)
            bounded = None
            for v in x_new.qd:
                for c in v:
                    b = jnp.abs(c) <= p.bands.qd_max
                    bounded = b if bounded is None else bounded & b
            code = jnp.where(~finite, STATUS_NONFINITE, jnp.where(~bounded, STATUS_DIVERGED, STATUS_OK))
            return code.astype(jnp.int32)

        def flags(status, t_fail, new_status):
            ok_before = status == STATUS_OK
            fail_now = ok_before & (new_status != STATUS_OK)
            return (ok_before & ~fail_now, ok_before & (new_status != STATUS_NONFINITE),
                    jnp.where(ok_before, new_status, status), jnp.where(fail_now, t + dt, t_fail))

        if "status" in without:
            sel = lambda a, b: a  # noqa: E731
        else:
            # Two materialisation points: XLA's kernels have one output each, so a single stage
            # that returned the four flags would run the finiteness test of ~50 leaves four times.
            new_status = _materialize(health, token)
            keep, counted, status, t_fail = _materialize(functools.partial(flags, status, t_fail, new_status), token)
            sel = lambda a, b: jnp.where(keep, a, b)  # noqa: E731
        x_out = jax.tree_util.tree_map(sel, x_new, x)
        kn_out = jax.tree_util.tree_map(sel, kn_new, kn)
        acc_out = acc if "metrics" in without else metrics_update(acc, diag, t, dt, p.bands, fields)
        if "status" not in without:  # a sample counts while the setting is ok
            acc_out = jax.tree_util.tree_map(lambda a, b: jnp.where(counted, a, b), acc_out, acc)
        if cfg.channel:
            ch_new = chan.push(ch, n, diag.link, cfg.n_slots)
            ch = jax.tree_util.tree_map(sel, ch_new, ch)
        return (n + 1, x_out, kn_out, acc_out, status, t_fail, ch), (x, diag)

    return step


def init_state(p: Params, cfg: SimConfig) -> CState:
    """Initial state (reference :func:`smojax.engine.step.init_state`) in component form."""
    q0, qd0 = _pairs(p.init.q0), _pairs(p.init.qd0)
    dv = derive(p, cfg)
    xhat0 = tuple(pc.end_effector(dv.robot[i], pc.trig(q0[i])) for i in ROBOTS)
    z = tuple(zeros_vec(q0[0].x) for _ in ROBOTS)
    x0 = CState(q0, qd0, qd0, xhat0, z)
    sides = tuple(r.side for r in _measure(jnp.zeros((), q0[0].x.dtype), x0, _trig_pair(x0), p, cfg, dv))
    lw, g, ctx = law(cfg), _gains(p, cfg), dv.context
    t0 = jnp.zeros((), q0[0].x.dtype)
    ctrl = (lw.init(g, 0, View(t0, sides[0], sides[1]), ctx), lw.init(g, 1, View(t0, sides[1], sides[0]), ctx))
    return x0._replace(ctrl=ctrl)


def initial_carry(p: Params, cfg: SimConfig, acc: Acc):
    """``(n, state, trig, acc, status, t_fail, channel)``."""
    x0 = init_state(p, cfg)
    dtype = x0.q[0].x.dtype
    t0 = jnp.zeros((), dtype)
    kn = known(p, t0, x0)
    ch = None
    if cfg.channel:
        sides = tuple(r.side for r in _measure(t0, x0, kn.trig, p, cfg, derive(p, cfg)))
        ch = chan.init_channel(_packet(sides), cfg.n_slots)
    return (jnp.zeros((), jnp.int32), x0, kn, acc, jnp.asarray(STATUS_OK, jnp.int32), jnp.asarray(jnp.inf, dtype), ch)


def _acc_to_reference(acc: Acc) -> Acc:
    """The accumulator with its Vec2 leaves as the reference's arrays."""
    err = lambda a: a._replace(comp=a.comp.array(), comp_at_out=a.comp_at_out.array())  # noqa: E731
    return acc._replace(task=err(acc.task), joint=err(acc.joint), tau_prev=_stack(acc.tau_prev))


def _acc_from_reference(acc: Acc) -> Acc:
    """The inverse of :func:`_acc_to_reference`."""
    err = lambda a: a._replace(comp=vec(a.comp), comp_at_out=vec(a.comp_at_out))  # noqa: E731
    return acc._replace(task=err(acc.task), joint=err(acc.joint), tau_prev=_pairs(acc.tau_prev))


def unpack(carry, cfg: SimConfig):
    """``(reference state, acc, status, t_fail)`` of a final carry (one setting)."""
    n, x, kn, acc, status, t_fail, ch = carry
    return to_reference(x, cfg), _acc_to_reference(acc), status, t_fail
