"""The same step mathematics as smojax's joint-space passive SMOBC, written out by hand.

Section 4.1's closed loop (plant with the default uncertainty, dynamics observer,
passive joint law) with the semi-implicit scheme, explicit Euler or classical RK4, in
scalar components. The one function works on NumPy arrays of shape (B,) (a
hand-vectorised batch) and, compiled by numba, on floats inside a parallel loop over
the batch. It omits smojax's metric accumulation and status checks (smojax does more
work per step).
"""

from __future__ import annotations

import numpy as np

FLOOR = 1e-30


def _pow(x, a):
    """``x ** a`` for ``x >= 0`` (replaceable: ``benchmarks/ceiling.py`` tries ``exp(a log x)``)."""
    return x**a


def _phi(x, sig, lam):
    ax = np.abs(x)
    outer = (ax >= lam) * 1.0
    axo = outer * ax + (1.0 - outer) * lam
    p = _pow(axo, sig)
    i1 = (2.0 - sig) * lam ** (sig - 1.0)
    i2 = (sig - 1.0) * lam ** (sig - 2.0)
    val = outer * np.sign(x) * p + (1.0 - outer) * (i1 * x + i2 * x * ax)
    der = outer * sig * p / axo + (1.0 - outer) * (i1 + 2.0 * i2 * ax)
    return val, der


def _terms_full(t, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2, trig):
    """One robot's explicit accelerations, inverse inertia and observer gains at ``t``, then the
    quantities the metrics read besides (:func:`_terms`' eleven values first; then the joint law's
    torque ``tc1, tc2``, the mass matrix ``h11, h12, h22`` and the Coriolis matrix ``C11, C12, C21``).

    ``P`` is a tuple of per-robot parameter arrays indexed by ``r``. ``trig``: ``None``, or
    ``(cos q1, sin q1, cos q2, sin q2)`` computed elsewhere (then ``q1 + q2``'s by the
    angle-sum formulas).
    """
    (d1, d2, d3, d4, grav, eps2, rH, rC, vis1, vis2, cou1, cou2, vc, da1, da2, dw1, dw2, dp1, dp2,
     K, b1, b2, s1, mu, k1, k2, k3, s2, lam) = P
    if trig is None:
        c1, c2, s2_ = np.cos(q1), np.cos(q2), np.sin(q2)
        c12, s12 = np.cos(q1 + q2), np.sin(q1 + q2)
    else:
        c1, s1_, c2, s2_ = trig
        c12, s12 = c1 * c2 - s1_ * s2_, s1_ * c2 + c1 * s2_
    h11 = d1[r] + 2.0 * d3[r] * c2 + 2.0 * d4[r] * s2_
    h12 = d2[r] + d3[r] * c2 + d4[r] * s2_
    h22 = d2[r]
    h = d3[r] * s2_ - d4[r] * c2
    C11, C12, C21 = -h * w2, -h * (w1 + w2), h * w1
    g2 = grav[r] * (d3[r] * c12 + d4[r] * s12)
    g1 = g2 + grav[r] * (d1[r] - d2[r] + eps2[r]) * c1
    f1 = vis1[r] * w1 + cou1[r] * np.tanh(w1 / vc[r])
    f2 = vis2[r] * w2 + cou2[r] * np.tanh(w2 / vc[r])
    dist1 = da1[r] * np.sin(dw1[r] * t + dp1[r])
    dist2 = da2[r] * np.sin(dw2[r] * t + dp2[r])
    rest1 = -(1.0 + rC[r]) * (C11 * w1 + C12 * w2) - g1 - f1 + dist1
    rest2 = -(1.0 + rC[r]) * (C21 * w1) - g2 - f2 + dist2
    # passive joint law
    e1, e2 = o1 - q1, o2 - q2
    ed1, ed2 = ow1 - w1, ow2 - w2
    ph1, pp1 = _phi(e1, s2[r], lam[r])
    ph2, pp2 = _phi(e2, s2[r], lam[r])
    qh1, qh2 = k1[r] * ph1, k1[r] * ph2
    qhd1, qhd2 = k1[r] * pp1 * ed1, k1[r] * pp2 * ed2
    sv1, sv2 = qh1 - w1, qh2 - w2
    tc1 = h11 * qhd1 + h12 * qhd2 + C11 * qh1 + C12 * qh2 + k3[r] * np.sign(sv1) * _pow(np.abs(sv1), s2[r]) + k2[r] * e1
    tc2 = h12 * qhd1 + h22 * qhd2 + C21 * qh1 + k3[r] * np.sign(sv2) * _pow(np.abs(sv2), s2[r]) + k2[r] * e2
    # dynamics observer
    x1, x2 = w1 - dl1, w2 - dl2
    a1, a2 = np.abs(x1), np.abs(x2)
    p1, p2 = _pow(a1, s1[r]), _pow(a2, s1[r])
    G1 = K[r] + b1[r] / (a1 + mu[r]) + b2[r] * ((a1 > 0) * p1 / np.maximum(a1, FLOOR) + (a1 == 0) * FLOOR ** (s1[r] - 1.0))
    G2 = K[r] + b1[r] / (a2 + mu[r]) + b2[r] * ((a2 > 0) * p2 / np.maximum(a2, FLOOR) + (a2 == 0) * FLOOR ** (s1[r] - 1.0))
    tn1 = -(C11 * x1 + C12 * x2)
    tn2 = -(C21 * x1)
    det = h11 * h22 - h12 * h12
    sc = 1.0 + rH[r]
    i11, i12, i22 = h22 / (det * sc), -h12 / (det * sc), h11 / (det * sc)  # inverse of (1 + rH) H
    u1, u2 = tc1 + tn1 + rest1, tc2 + tn2 + rest2
    aq1, aq2 = i11 * u1 + i12 * u2, i12 * u1 + i22 * u2
    v1 = tc1 + tn1 - (C11 * dl1 + C12 * dl2)
    v2 = tc2 + tn2 - C21 * dl1
    ad1, ad2 = (h22 * v1 - h12 * v2) / det, (h11 * v2 - h12 * v1) / det
    return aq1, aq2, ad1, ad2, i11, i12, i22, G1, G2, x1, x2, tc1, tc2, h11, h12, h22, C11, C12, C21


def _terms(t, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2, trig):
    """What the integrators read of :func:`_terms_full`: ``(aq, ad, H_inv, G, x)`` in components."""
    return _terms_full(t, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2, trig)[:11]


def _semi_implicit(t, dt, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2, trig=None):
    """One robot's semi-implicit update (observer terms implicit with frozen gains)."""
    return _advance(dt, q1, q2, w1, w2, dl1, dl2, _terms(t, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2, trig))


def _advance(dt, q1, q2, w1, w2, dl1, dl2, terms):
    """:func:`_semi_implicit` from the step's :func:`_terms` (computed once when the metrics read them too)."""
    aq1, aq2, ad1, ad2, i11, i12, i22, G1, G2, x1, x2 = terms[:11]
    A11, A12 = 1.0 + dt * i11 * G1, dt * i12 * G2
    A21, A22 = dt * i12 * G1, 1.0 + dt * i22 * G2
    r1, r2 = x1 + dt * (aq1 - ad1), x2 + dt * (aq2 - ad2)
    dA = A11 * A22 - A12 * A21
    y1, y2 = (A22 * r1 - A12 * r2) / dA, (A11 * r2 - A21 * r1) / dA
    nw1 = w1 + dt * (aq1 - (i11 * G1 * y1 + i12 * G2 * y2))
    nw2 = w2 + dt * (aq2 - (i12 * G1 * y1 + i22 * G2 * y2))
    return q1 + dt * nw1, q2 + dt * nw2, nw1, nw2, dl1 + dt * ad1, dl2 + dt * ad2


def _rate(t, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2):
    """One robot's full time derivative ``(q', qd', delta')`` (for the explicit schemes)."""
    aq1, aq2, ad1, ad2, i11, i12, i22, G1, G2, x1, x2 = _terms(t, P, r, q1, q2, w1, w2, o1, o2, ow1, ow2, dl1, dl2, None)
    return w1, w2, aq1 - (i11 * G1 * x1 + i12 * G2 * x2), aq2 - (i12 * G1 * x1 + i22 * G2 * x2), ad1, ad2


def _pair_rate(t, P, s):
    qa1, qa2, wa1, wa2, dla1, dla2, qb1, qb2, wb1, wb2, dlb1, dlb2 = s
    return (_rate(t, P, 0, qa1, qa2, wa1, wa2, qb1, qb2, wb1, wb2, dla1, dla2)
            + _rate(t, P, 1, qb1, qb2, wb1, wb2, qa1, qa2, wa1, wa2, dlb1, dlb2))


def _axpy(s, k, h):
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3], s[4] + h * k[4], s[5] + h * k[5],
            s[6] + h * k[6], s[7] + h * k[7], s[8] + h * k[8], s[9] + h * k[9], s[10] + h * k[10], s[11] + h * k[11])


def _rk4_step(t, dt, P, s):
    k1 = _pair_rate(t, P, s)
    k2 = _pair_rate(t + 0.5 * dt, P, _axpy(s, k1, 0.5 * dt))
    k3 = _pair_rate(t + 0.5 * dt, P, _axpy(s, k2, 0.5 * dt))
    k4 = _pair_rate(t + dt, P, _axpy(s, k3, dt))
    inc = _axpy(_axpy(_axpy(k1, k2, 2.0), k3, 2.0), k4, 1.0)
    return _axpy(s, inc, dt / 6.0)


SCHEMES = {"semi_implicit": 0, "euler": 1, "rk4": 2}


def step(t, dt, scheme, P, s):
    """Advance the pair by ``dt`` with ``scheme`` (``SCHEMES``: 0 semi-implicit, 1 Euler, 2 RK4);
    ``s`` = (qa1, qa2, wa1, wa2, da1, da2, qb1, qb2, wb1, wb2, db1, db2)."""
    if scheme == 2:
        return _rk4_step(t, dt, P, s)
    if scheme == 1:
        return _axpy(s, _pair_rate(t, P, s), dt)
    qa1, qa2, wa1, wa2, dla1, dla2, qb1, qb2, wb1, wb2, dlb1, dlb2 = s
    a = _semi_implicit(t, dt, P, 0, qa1, qa2, wa1, wa2, qb1, qb2, wb1, wb2, dla1, dla2)
    b = _semi_implicit(t, dt, P, 1, qb1, qb2, wb1, wb2, qa1, qa2, wa1, wa2, dlb1, dlb2)
    return a + b


def params_from(p) -> tuple:
    """The parameter tuple from an (unbatched) smojax ``Params`` (joint scenario)."""
    from smojax.physics.robots import dynamic_params

    d = np.stack([np.asarray(dynamic_params(type(p.robot)(*[np.asarray(x)[i] for x in p.robot]))) for i in range(2)], 1)
    u, sm, j = p.unc, p.smo, p.gains.joint
    f = lambda x: np.asarray(x, dtype=float)  # noqa: E731
    two = lambda x: np.broadcast_to(f(x), (2,)).copy()  # noqa: E731
    return (
        d[0], d[1], d[2], d[3], f(p.robot.grav), f(p.robot.eps2), f(u.rel_H), f(u.rel_C),
        f(u.viscous)[:, 0], f(u.viscous)[:, 1], f(u.coulomb)[:, 0], f(u.coulomb)[:, 1], f(u.coulomb_vel),
        f(u.dist_amp)[:, 0], f(u.dist_amp)[:, 1], f(u.dist_freq)[:, 0], f(u.dist_freq)[:, 1],
        f(u.dist_phase)[:, 0], f(u.dist_phase)[:, 1],
        f(sm.K), f(sm.b1), f(sm.b2), two(sm.sigma1), two(sm.mu), f(j.k1), f(j.k2), f(j.k3), two(j.sigma2), two(j.lam),
    )


def initial_state(p, batch: int, dtype=np.float64) -> tuple:
    q0, qd0 = np.asarray(p.init.q0), np.asarray(p.init.qd0)
    comps = [q0[0, 0], q0[0, 1], qd0[0, 0], qd0[0, 1], qd0[0, 0], qd0[0, 1],
             q0[1, 0], q0[1, 1], qd0[1, 0], qd0[1, 1], qd0[1, 0], qd0[1, 1]]
    return tuple(np.full(batch, c, dtype=dtype) for c in comps)


def run_numpy(P, s, dt, n_steps, scheme):
    for k in range(n_steps):
        s = step(k * dt, dt, scheme, P, s)
    return s


def numba_runner():
    """A numba-compiled parallel batch runner, or ``None`` when numba is not installed."""
    try:
        import numba
    except ImportError:
        return None
    g = dict(step.__globals__)
    for name in ("_pow", "_phi", "_terms_full", "_terms", "_advance", "_semi_implicit", "_rate", "_pair_rate", "_axpy", "_rk4_step", "step"):
        fn = globals()[name]
        g[name] = numba.njit(type(fn)(fn.__code__, g, name, fn.__defaults__))
    stepj = g["step"]

    @numba.njit(parallel=True)
    def run(P, S, dt, n_steps, scheme):
        B = S.shape[1]
        for b in numba.prange(B):
            s = (S[0, b], S[1, b], S[2, b], S[3, b], S[4, b], S[5, b], S[6, b], S[7, b], S[8, b], S[9, b], S[10, b], S[11, b])
            for k in range(n_steps):
                s = stepj(k * dt, dt, scheme, P, s)
            for i in range(12):
                S[i, b] = s[i]
        return S

    return run
