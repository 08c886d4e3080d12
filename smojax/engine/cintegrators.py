"""The three integrators of :mod:`smojax.engine.integrators` for the component-form state.

Same schemes, same order of operations where it matters (the tests hold each to the
reference to 1e-12 per step). A vector field here is ``vf(t, x, known) -> (dx, stiff, diag)``
with ``known`` the sines and cosines of ``x.q`` and the exogenous inputs at ``t`` (carried by
the step, so each is evaluated once); an integrator is
``integ(vf, t, x, known, dt, adds, known_fn) -> (x_next, diag)``, ``known_fn(t, x)`` computing
them for intermediate stages, and the static ``adds`` says whether the stiff coupling acts on ``qd`` (the controller adds the
observer's ``Theta_r``) or on ``delta``.
"""

from __future__ import annotations

import jax

from smojax._algebra import identity_plus
from smojax.engine._tracing import traced_once


def full_derivative(x, dx, st, adds: bool):
    """The full time derivative from explicit parts and stiff terms."""
    mg = tuple(st.M[i] @ (st.G[i] * (x.qd[i] - x.delta[i])) for i in (0, 1))
    qd = tuple(dx.qd[i] - mg[i] for i in (0, 1)) if adds else dx.qd
    delta = dx.delta if adds else tuple(dx.delta[i] + mg[i] for i in (0, 1))
    xhat = tuple(dx.xhat[i] - st.Gx[i] * st.xtilde[i] for i in (0, 1))
    return dx._replace(qd=qd, delta=delta, xhat=xhat)


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def euler(vf, t, x, kn, dt, adds: bool, known=None):
    """Explicit Euler."""
    dx, st, diag = vf(t, x, kn)
    return _axpy(dt, full_derivative(x, dx, st, adds), x), diag


def rk4(vf, t, x, kn, dt, adds: bool, known=None):
    """Classical RK4; the intermediate stages evaluate their own sines (``known(t, x)``)."""

    def f(tt, xx, kk):
        dx, st, diag = vf(tt, xx, kk)
        return full_derivative(xx, dx, st, adds), diag

    f, _ = traced_once(f, t, x, kn)  # four stages, one trace of the vector field
    k1, diag = f(t, x, kn)
    x2 = _axpy(0.5 * dt, k1, x)
    k2, _ = f(t + 0.5 * dt, x2, known(t + 0.5 * dt, x2))
    x3 = _axpy(0.5 * dt, k2, x)
    k3, _ = f(t + 0.5 * dt, x3, known(t + 0.5 * dt, x3))
    x4 = _axpy(dt, k3, x)
    k4, _ = f(t + dt, x4, known(t + dt, x4))
    incr = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2.0 * b + 2.0 * c + d) / 6.0, k1, k2, k3, k4)
    return _axpy(dt, incr, x), diag


def semi_implicit(vf, t, x, kn, dt, adds: bool, known=None):
    """Linearly implicit Euler for the observers' stiff terms (frozen gains)."""
    dx, st, diag = vf(t, x, kn)
    q, qd, delta, xhat = [], [], [], []
    for i in (0, 1):
        chi = x.qd[i] - x.delta[i]
        A = identity_plus((dt * st.M[i]).scale_columns(st.G[i]))
        chi_new = A.solve(chi + dt * (dx.qd[i] - dx.delta[i]))
        mg = st.M[i] @ (st.G[i] * chi_new)
        if adds:
            qd_i = x.qd[i] + dt * (dx.qd[i] - mg)
            delta.append(x.delta[i] + dt * dx.delta[i])
        else:
            qd_i = x.qd[i] + dt * dx.qd[i]
            delta.append(x.delta[i] + dt * (dx.delta[i] + mg))
        qd.append(qd_i)
        gx, xt = st.Gx[i], st.xtilde[i]
        xt_new = (xt + dt * (dx.xhat[i] - st.xdot[i])) / gx.map(lambda g: 1.0 + dt * g)
        xhat.append(x.xhat[i] + dt * (dx.xhat[i] - gx * xt_new))
        q.append(x.q[i] + dt * qd_i)
    ctrl = jax.tree_util.tree_map(lambda c, dc: c + dt * dc, x.ctrl, dx.ctrl)
    return type(x)(tuple(q), tuple(qd), tuple(delta), tuple(xhat), ctrl), diag


INTEGRATORS = {"euler": euler, "rk4": rk4, "semi_implicit": semi_implicit}
