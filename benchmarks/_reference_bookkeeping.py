"""smojax's status test and metric accumulator, written by hand beside the hand-written step.

The ceiling of ``ceiling.py`` (``xla_scalar_tuned[2B,shared,poly]``: both robots on a leading
axis of every ``(2, B)`` array, one parameter set for the batch, the joint angles' sines
carried, the vectorisable sines and logarithm) computes the step's mathematics and nothing
else. :func:`program` adds, in the same layout and by hand, the work the component step does
besides:

* the kinematic observer's estimate ``xhat`` (integrated with the nominal Jacobian, as the
  joint workload's engine carries it);
* the diagnostics the metrics read (torque, dynamics observer error, joint and task errors,
  kinematic observer error);
* the accumulator of all 28 metrics of :mod:`smojax.engine.metrics` (38 values per setting
  updated every step, and the two initial errors);
* the status test (finiteness of the new state and of the read diagnostics, the bound on
  ``|qd|``, a failed setting's last state kept, the accumulator gated).

It measures what XLA makes of the step and its bookkeeping together, written the way a
hand-coder would (the band's initial error computed once before the loop, the diagnostics from
the step's own intermediate values); not a bound. ``layout="B"`` runs the same program in the
component step's layout (one array per robot, the ``[B,shared,poly]`` ceiling's).
``benchmarks/bookkeeping.py`` reports the engine against it, and
``tests/test_benchmark_reference.py`` holds its metrics and status to the engine's.

Workload: Section 4.1's closed loop (joint-space passive SMOBC, semi-implicit), as
``_reference.py`` computes it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import _reference as ref
import ceiling

from smojax import scenario
from smojax._types import STATUS_DIVERGED, STATUS_NONFINITE, STATUS_OK
from smojax.engine import metrics as M
from smojax.engine.simulate import _scan_steps


def kinematics(p) -> tuple:
    """``(l1, l2, nominal l1, nominal l2, base x, base y)`` per robot, each ``(2,)`` [m]."""
    r, u = p.robot, p.unc
    f = lambda x: np.asarray(x, dtype=float)  # noqa: E731
    base = f(r.base)
    return (f(r.l1), f(r.l2), f(r.l1) * (1.0 + f(u.rel_l1)), f(r.l2) * (1.0 + f(u.rel_l2)), base[:, 0], base[:, 1])


def _ee(K, tr):
    """End-effector position and the link sines: one robot's, or both robots' in the ``(2, B)`` layout."""
    l1, l2, _, _, bx, by = K
    c1, s1, c2, s2 = tr
    c12, s12 = c1 * c2 - s1 * s2, s1 * c2 + c1 * s2
    return bx + (l1 * c1 + l2 * c12), by + (l1 * s1 + l2 * s12), c1, s1, c12, s12


def _err_update(a, cx, cy, na, t, dt, band, temp):
    """One error signal's 12 running values (:func:`smojax.engine.metrics._err_update`; ``e0`` is
    outside the loop) after the sample with components ``cx, cy``."""
    total, cpx, cpy, iae, itae, peak, last_out, tot_out, cxo, cyo, _, t_out = a
    err = jnp.sqrt(cx * cx + cy * cy + jnp.finfo(cx.dtype).tiny)
    total, cpx, cpy = total + err, cpx + jnp.abs(cx), cpy + jnp.abs(cy)
    out = err > band
    return (total, cpx, cpy, iae + err * dt, itae + t * err * dt, jnp.maximum(peak, err),
            jnp.where(out, na + 1, last_out), jnp.where(out, total, tot_out), jnp.where(out, cpx, cxo),
            jnp.where(out, cpy, cyo), err, t_out + dt * jax.nn.sigmoid((err - band) / temp))


def _errors(q1, q2, X1, X2):
    """Per setting ``(B,)``: the joint error's and the task error's components (the latter in mm)."""
    return (q1[1] - q1[0], q2[1] - q2[0]), ((X1[1] - X1[0]) * 1e3, (X2[1] - X2[0]) * 1e3)


HOLDS = ("step", "status", "metrics")
LAYOUTS = ("2B", "B")
ROBOTS = (0, 1)


def _diagnostics(dt, T, w1, w2, K, tr, xh):
    """The next ``xhat`` and the diagnostics ``(u1, u2, te1, te2)`` of the step's start, from the
    step's :func:`_reference._terms_full` ``T``: one robot's, or both robots' in the ``(2, B)``
    layout. ``Theta_r = -C chi - G chi``, the torque ``u = tau_c + Theta_r``, ``Theta = u - H qdd -
    C qd`` with the explicit ``qdd``, the observer error ``Theta_r - Theta``; ``xhat`` integrated with
    the nominal Jacobian."""
    aq1, aq2, _, _, i11, i12, i22, G1, G2, x1, x2, tc1, tc2, h11, h12, h22, C11, C12, C21 = T
    r1, r2 = -(C11 * x1 + C12 * x2) - G1 * x1, -(C21 * x1) - G2 * x2
    u1, u2 = tc1 + r1, tc2 + r2
    a1, a2 = aq1 - (i11 * G1 * x1 + i12 * G2 * x2), aq2 - (i12 * G1 * x1 + i22 * G2 * x2)
    te1 = r1 - (u1 - (h11 * a1 + h12 * a2) - (C11 * w1 + C12 * w2))
    te2 = r2 - (u2 - (h12 * a1 + h22 * a2) - C21 * w1)
    _, _, c1, s1, c12, s12 = _ee(K, tr)
    nl1, nl2 = K[2], K[3]
    xh_new = (xh[0] + dt * ((-nl1 * s1 - nl2 * s12) * w1 - nl2 * s12 * w2),
              xh[1] + dt * ((nl1 * c1 + nl2 * c12) * w1 + nl2 * c12 * w2))
    return xh_new, (u1, u2, te1, te2)


def _held(fn, token, hold: bool):
    """``fn()``, in buffers of its own when ``hold``: computed inside a conditional on ``token``
    (always true, unknown to the compiler), so that XLA does not fuse it into each consumer and
    compute it there again (as smojax's component step holds its stages: without the status
    test's conditional, its 24 finiteness tests are fused into every selection of the carry,
    606 ``is-finite`` in the program at B = 64 against 18)."""
    if not hold:
        return fn()
    shapes = jax.eval_shape(fn)
    return lax.cond(token, fn, lambda: jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shapes))


def program(B: int, dtype, n: int, poly: bool = True, hold: tuple[str, ...] = ("step", "status"), layout: str = "2B"):
    """``(f, args)``: ``n`` steps of ``B`` settings with the bookkeeping, compiled by ``jax.jit``.

    ``args = (S, P, K, bands)``: the state ``(q1, q2, w1, w2, d1, d2)`` as ``(2, B)`` arrays, or
    pairs in the ``"B"`` layout (replace them to vary the settings), the step's and the
    kinematics' parameters (``(2, 1)`` each) and the metric settings (:class:`smojax.engine.metrics.Bands`, scalars). ``f(*args)``
    returns ``(state, xhat, acc, e0, status, t_fail)``: :func:`metrics` turns them into
    smojax's metrics.

    ``hold``: the stages computed into buffers of their own (:func:`_held`): ``"step"`` (the
    new state and the diagnostics), ``"status"`` (the status code), ``"metrics"`` (the
    accumulator's update). The same arithmetic in every case; only what XLA fuses differs.

    ``layout``: ``"2B"``, both robots in every ``(2, B)`` array (``ceiling.py``'s fastest), or
    ``"B"``, one ``(B,)`` array per robot, as the component step holds them (then each value of
    ``S``, the state and ``xhat`` is a pair ``(robot 0, robot 1)``). The same results.
    """
    for h in hold:
        if h not in HOLDS:
            raise ValueError(f"program: got hold={hold!r}; allowed: names from {HOLDS}")
    if layout not in LAYOUTS:
        raise ValueError(f"program: got layout={layout!r}; allowed: one of {LAYOUTS}")
    m = ceiling._jax_reference(pow_explog=True, poly=poly)
    xp = m.np
    p, _ = scenario("joint")
    dt, fdt = ceiling.DT, jnp.dtype(dtype)
    P = tuple(jnp.asarray(np.asarray(x, dtype))[:, None] for x in ref.params_from(p))
    K = tuple(jnp.asarray(np.asarray(x, dtype))[:, None] for x in kinematics(p))
    bands = M.Bands(*(jnp.asarray(np.asarray(x, dtype)) for x in p.bands))
    s = [jnp.asarray(x) for x in ref.initial_state(p, B, dtype)]
    S = tuple(jnp.stack([s[i], s[i + 6]], 0) if layout == "2B" else (s[i], s[i + 6]) for i in range(6))
    o = lambda x: x[::-1]  # noqa: E731  (the other robot's values)

    def trig(a, b):
        (sa, ca), (sb, cb) = xp.sincos(a), xp.sincos(b)
        return ca, sa, cb, sb

    pair = lambda a, b: jax.tree_util.tree_map(lambda x, y: (x, y), a, b)  # noqa: E731  ("B": a value per robot)

    def each(f, *xs):
        """``f`` of each robot's values: one operation on ``(2, B)`` arrays, or one per robot."""
        return f(*xs) if layout == "2B" else tuple(f(*(x[r] for x in xs)) for r in ROBOTS)

    def trig_of(q1, q2):
        return trig(q1, q2) if layout == "2B" else pair(*(trig(q1[r], q2[r]) for r in ROBOTS))

    def ee(tr):
        if layout == "2B":
            return _ee(K, tr)
        return pair(*(_ee(tuple(k[r] for k in K), tuple(c[r] for c in tr)) for r in ROBOTS))

    def run(S, P, K, bands):
        tiny = jnp.finfo(fdt).tiny
        tr0 = trig_of(S[0], S[1])
        X1, X2 = ee(tr0)[:2]
        (ex, ey), (px, py) = _errors(S[0], S[1], X1, X2)
        e0 = (jnp.sqrt(px * px + py * py + tiny), jnp.sqrt(ex * ex + ey * ey + tiny))  # task, joint
        band_task, band_joint = (jnp.maximum(b, bands.rel * e) for b, e in zip((bands.task_abs_mm, bands.joint_abs_rad), e0))
        zero = jnp.zeros((B,), fdt)
        err0 = (zero,) * 6 + (jnp.zeros((B,), jnp.int32),) + (zero,) * 5
        acc0 = (jnp.zeros((B,), jnp.int32), err0, err0, (zero,) * 9, (jax.tree_util.tree_map(jnp.zeros_like, S[0]),) * 2)

        def body(c, k):
            (st, xh, tr), acc, status, t_fail = c
            q1, q2, w1, w2, d1, d2 = st
            t = k.astype(fdt) * dt
            token = k >= 0  # true at run time, unknown to the compiler

            def stage():
                if layout == "2B":  # both robots in every operation
                    T = m._terms_full(t, P, slice(None), q1, q2, w1, w2, o(q1), o(q2), o(w1), o(w2), d1, d2, tr)
                    new = m._advance(dt, q1, q2, w1, w2, d1, d2, T)
                    return (new,) + _diagnostics(dt, T, w1, w2, K, tr, xh) + (trig(new[0], new[1]),)
                outs = []
                for r in ROBOTS:  # "B": each robot's own operations
                    own, oth = tuple(v[r] for v in st), tuple(v[1 - r] for v in st)
                    tr_r = tuple(c[r] for c in tr)
                    T = m._terms_full(t, P, r, *own[:4], *oth[:4], own[4], own[5], tr_r)
                    new = m._advance(dt, *own, T)
                    outs.append((new,) + _diagnostics(dt, T, own[2], own[3], tuple(k[r] for k in K), tr_r,
                                                      tuple(c[r] for c in xh)) + (trig(new[0], new[1]),))
                return pair(*outs)

            new, xh_new, (u1, u2, te1, te2), tr_new = _held(stage, token, "step" in hold)

            def health():
                """The new state's status code."""
                fin = bnd = None
                for v in jax.tree_util.tree_leaves(new + xh_new + (u1, u2, te1, te2)):
                    f = jnp.isfinite(v)
                    fin = f if fin is None else fin & f
                for v in jax.tree_util.tree_leaves((new[2], new[3])):
                    b = jnp.abs(v) <= bands.qd_max
                    bnd = b if bnd is None else bnd & b
                if layout == "2B":  # a setting's robots in a column
                    fin, bnd = fin[0] & fin[1], bnd[0] & bnd[1]
                return jnp.where(~fin, STATUS_NONFINITE, jnp.where(~bnd, STATUS_DIVERGED, STATUS_OK)).astype(jnp.int32)

            code = _held(health, token, "status" in hold)
            X1, X2 = ee(tr)[:2]
            ok_before = status == STATUS_OK
            fail_now = ok_before & (code != STATUS_OK)
            keep, counted = ok_before & ~fail_now, ok_before & (code != STATUS_NONFINITE)
            status = jnp.where(ok_before, code, status)
            t_fail = jnp.where(fail_now, t + dt, t_fail)
            sel = lambda a, b: jnp.where(keep, a, b)  # noqa: E731
            carry = jax.tree_util.tree_map(sel, (new, xh_new, tr_new), (st, xh, tr))
            # the metrics of the sample
            def fold():
                na, task, joint, rest, (p1, p2) = acc
                (ex, ey), (px, py) = _errors(q1, q2, X1, X2)
                task = _err_update(task, px, py, na, t, dt, band_task, bands.smooth_mm)
                joint = _err_update(joint, ex, ey, na, t, dt, band_joint, bands.smooth_rad)
                late = t >= bands.t_obs
                obs = jnp.maximum(jnp.sqrt(te1[0] ** 2 + te2[0] ** 2), jnp.sqrt(te1[1] ** 2 + te2[1] ** 2))
                kt1, kt2 = each(jnp.subtract, xh[0], X1), each(jnp.subtract, xh[1], X2)
                kin = jnp.maximum(jnp.sqrt(kt1[0] ** 2 + kt2[0] ** 2), jnp.sqrt(kt1[1] ** 2 + kt2[1] ** 2)) * 1e3
                du1, du2 = each(jnp.subtract, u1, p1), each(jnp.subtract, u2, p2)
                s4 = lambda f: (f(du1[0]) + f(du2[0])) + (f(du1[1]) + f(du2[1]))  # noqa: E731  (smojax's order)
                first = na > 0
                obs_sum, obs_n, obs_max, kin_sum, kin_max, effort, tv, tv_s, peak = rest
                lz = lambda v: jnp.where(late, v, 0.0)  # noqa: E731
                rest = (obs_sum + lz(obs), obs_n + lz(1.0), jnp.maximum(obs_max, lz(obs)), kin_sum + lz(kin),
                        jnp.maximum(kin_max, lz(kin)), effort + ((u1[0] ** 2 + u2[0] ** 2) + (u1[1] ** 2 + u2[1] ** 2)) * dt,
                        tv + jnp.where(first, s4(jnp.abs), 0.0),
                        tv_s + jnp.where(first, s4(lambda v: jnp.sqrt(v * v + bands.tv_eps ** 2) - bands.tv_eps), 0.0),
                        jnp.maximum(peak, jnp.maximum(jnp.maximum(jnp.abs(u1[0]), jnp.abs(u2[0])),
                                                      jnp.maximum(jnp.abs(u1[1]), jnp.abs(u2[1])))))
                return na + 1, task, joint, rest, (u1, u2)

            new_acc = _held(fold, token, "metrics" in hold)
            acc = jax.tree_util.tree_map(lambda a, b: jnp.where(counted, a, b), new_acc, acc)
            return (carry, acc, status, t_fail), None

        c0 = ((S, (X1, X2), tr0), acc0, jnp.full((B,), STATUS_OK, jnp.int32), jnp.full((B,), jnp.inf, fdt))
        st, acc, status, t_fail = _scan_steps(body, c0, n)[0]
        return st[0], st[1], acc, e0, status, t_fail

    return jax.jit(run), (S, P, K, bands)


def metrics(acc, e0, dt: float = ceiling.DT) -> M.Metrics:
    """smojax's :class:`~smojax.engine.metrics.Metrics` of each setting ``(B,)`` from :func:`program`'s
    accumulator (:func:`smojax.engine.metrics.finalize` of the same fields)."""
    na, task, joint, rest, (p1, p2) = acc

    def err(a, e):
        total, cpx, cpy, iae, itae, peak, last_out, tot_out, cxo, cyo, final, t_out = a
        return M.ErrAcc(e, total, jnp.stack([cpx, cpy], -1), iae, itae, peak, last_out, tot_out,
                        jnp.stack([cxo, cyo], -1), final, t_out)

    tau_prev = jnp.stack([jnp.stack([p1[0], p2[0]], -1), jnp.stack([p1[1], p2[1]], -1)], -2)  # (B, robot, joint)
    a = M.Acc(na, err(task, e0[0]), err(joint, e0[1]), *rest, tau_prev)
    return jax.vmap(lambda x: M.finalize(x, dt, "joint"))(a)
