"""Time integrators for the closed loop: explicit Euler, classical RK4, semi-implicit Euler.

Each integrator advances a :class:`~smojax.state.State` by one step ``dt`` given a
vector field ``vf(t, x) -> (dx, stiff, diag)`` whose ``dx`` holds the explicit
parts and ``stiff`` the observers' stiff terms (:class:`~smojax.state.Stiff`).
Each returns ``(x_next, diag)`` with ``diag`` evaluated at ``(t, x)``.

``semi_implicit`` (the default) is a linearly implicit (IMEX) Euler step: the
observers' switching, power and linear terms are treated implicitly with their
gains frozen at ``t`` (``K + b1/(|chi| + mu) + b2 |chi|^(sigma1 - 1)`` and
``c4 |qd|/(|Xt| + mu) + k4 |Xt|^(sigma3 - 1)``), everything else explicitly, and the
positions are advanced with the new velocities (symplectic Euler). It is
first-order accurate and stays stable at steps ~50x larger than the explicit
schemes at the paper's gains (docs/integrators.md).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from smojax._math import solve2
from smojax.controllers._common import matvec
from smojax.engine._tracing import traced_once
from smojax.engine.state import Diagnostics, State, Stiff

VectorField = Callable[[object, State], tuple[State, Stiff, Diagnostics]]


def full_derivative(x: State, dx: State, st: Stiff) -> State:
    """Recombine explicit parts and stiff terms into the full time derivative."""
    gchi = st.G * (x.qd - x.delta)
    return dx._replace(
        qd=dx.qd - matvec(st.P, gchi),
        delta=dx.delta + matvec(st.R, gchi),
        xhat=dx.xhat - st.Gx * st.xtilde,
    )


def _axpy(a, x: State, y: State) -> State:
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def euler(vf: VectorField, t, x: State, dt) -> tuple[State, Diagnostics]:
    """Explicit (forward) Euler, order 1."""
    dx, st, diag = vf(t, x)
    return _axpy(dt, full_derivative(x, dx, st), x), diag


def rk4(vf: VectorField, t, x: State, dt) -> tuple[State, Diagnostics]:
    """Classical fourth-order Runge-Kutta."""

    def f(tt, xx):
        dx, st, diag = vf(tt, xx)
        return full_derivative(xx, dx, st), diag

    f, _ = traced_once(f, t, x)  # four stages, one trace of the vector field
    k1, diag = f(t, x)
    k2, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k1, x))
    k3, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k2, x))
    k4, _ = f(t + dt, _axpy(dt, k3, x))
    incr = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2.0 * b + 2.0 * c + d) / 6.0, k1, k2, k3, k4)
    return _axpy(dt, incr, x), diag


def semi_implicit(vf: VectorField, t, x: State, dt) -> tuple[State, Diagnostics]:
    """Linearly implicit Euler for the observers' stiff terms (frozen gains), order 1."""
    dx, st, diag = vf(t, x)
    chi = x.qd - x.delta
    eye = jnp.eye(2, dtype=chi.dtype)
    A = eye + dt * (st.P + st.R) * st.G[:, None, :]
    chi_new = solve2(A, chi + dt * (dx.qd - dx.delta))
    gchi = st.G * chi_new
    qd_new = x.qd + dt * (dx.qd - matvec(st.P, gchi))
    delta_new = x.delta + dt * (dx.delta + matvec(st.R, gchi))
    xt_new = (st.xtilde + dt * (dx.xhat - st.xdot)) / (1.0 + dt * st.Gx)
    xhat_new = x.xhat + dt * (dx.xhat - st.Gx * xt_new)
    ctrl_new = jax.tree_util.tree_map(lambda c, dc: c + dt * dc, x.ctrl, dx.ctrl)
    return State(q=x.q + dt * qd_new, qd=qd_new, delta=delta_new, xhat=xhat_new, ctrl=ctrl_new), diag


INTEGRATORS = {"euler": euler, "rk4": rk4, "semi_implicit": semi_implicit}
