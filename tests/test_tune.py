"""Gradients through the closed loop, and the optax tuning loop (core of gradient tuning)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import scenario, set_leaf
from smojax.engine import codegen
from smojax.engine.gradients import Trainable, apply, initial_u, make_loss, optimise, value_and_grad

SMOOTH = {"iae_task_mm_s": 1.0, "t_out_smooth_s": 10.0, "tv_smooth_Nm": 1e-4}
LAM_BLEND = 0.5  # [m]: S1's task errors are 0.96-1.1 m along x, 0.17 m along y in 0.15 s: y inside the blend


def _fd(loss, u, h=1e-5):
    g = np.zeros_like(u)
    for i in range(len(u)):
        e = np.zeros_like(u)
        e[i] = h
        g[i] = (float(loss(u + e)) - float(loss(u - e))) / (2 * h)
    return g


def _problem(integrator="euler", dt=1e-4, leaves=None, engine="reference"):
    # an explicit scheme at a small step: the semi-implicit scheme's frozen power gains make the
    # discrete map rough at chi ~ 0 (see docs/tuning.md), the explicit schemes keep it smooth.
    # Euler by default: its program compiles in a third of RK4's time, and what is checked,
    # the derivative of the discrete map, does not depend on the scheme's order
    p, cfg = scenario("s1", horizon=0.15, integrator=integrator, dt=dt, engine=engine)
    p = p._replace(smo=p.smo._replace(mu=jnp.asarray(0.05)), kobs=p.kobs._replace(mu=jnp.asarray(0.01)))
    for path, value in (leaves or {}).items():
        p = set_leaf(p, path, jnp.asarray(value))
    return p, cfg


def _gradients(trainables, modes, **problem):
    """``(u, central differences, {mode: (value, gradient)})`` of the problem's loss at ``u``."""
    p, cfg = _problem(**problem)
    loss = jax.jit(make_loss(p, cfg, trainables, SMOOTH))
    u = initial_u(p, trainables)
    fd = _fd(loss, u)
    assert np.all(np.abs(fd) > 1e-6 * abs(float(loss(jnp.asarray(u))))), fd  # every entry is a real check
    out = {}
    for mode in modes:
        val, g = jax.jit(lambda v: value_and_grad(loss, v, mode))(jnp.asarray(u))
        out[mode] = (float(val), np.asarray(g))
    return u, fd, out


def _assert_equal_to_fd(fd, grads):
    for mode, (val, g) in grads.items():
        assert np.all(np.isfinite(g)), mode
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-9 * abs(val), err_msg=mode)


def _fd_check(trainables, modes, **problem):
    _, fd, grads = _gradients(trainables, modes, **problem)
    _assert_equal_to_fd(fd, grads)


# a gain (softplus), the smooth-sign width (log) and an exponent (sigmoid) in one parameter vector
THREE = (Trainable("task.k5", transform="softplus"), Trainable("smo.mu"),
         Trainable("task.sigma4", transform="sigmoid", lo=0.0, hi=1.0))


@pytest.fixture(scope="module")
def three():
    """THREE's loss in the default engine: central differences and both modes' gradients (one
    loss compiled for all three leaves; the component-form test compares with them)."""
    return _gradients(THREE, ("forward", "reverse"))


def test_gradient_equals_central_finite_differences_in_both_modes(three):
    """Forward and reverse mode each equal central differences, entry by entry."""
    _, fd, grads = three
    assert set(grads) == {"forward", "reverse"}
    _assert_equal_to_fd(fd, grads)


@pytest.mark.slow
@pytest.mark.parametrize(
    "trainable",
    [
        Trainable("task.k4c"),  # a gain
        Trainable("task.lam"),  # lambda of Phi, with an error inside its blend (LAM_BLEND)
        Trainable("kobs.k4", index=(1,)),  # one robot's entry
    ],
    ids=lambda t: f"{t.leaf}{list(t.index) or ''}:{t.transform}",
)
def test_gradient_equals_central_finite_differences_for_more_leaves(trainable):
    # the log transform on three more leaves, one at a time, through RK4's four stages.
    # Phi(x) = [x]^sigma for |x| >= lambda does not depend on lambda, and at the default
    # lambda = 1 cm S1's task errors stay outside the blend in this 0.15 s run (central
    # differences exactly 0, which the check's first assertion refuses): lambda = LAM_BLEND
    # puts the y error inside it
    leaves = {"task.lam": LAM_BLEND} if trainable.leaf == "task.lam" else None
    _fd_check((trainable,), ("forward",), integrator="rk4", dt=2e-4, leaves=leaves)


def test_reparameterisation_round_trip_and_bounds():
    p, _ = scenario("s1")
    ts = (Trainable("task.k5"), Trainable("task.k6", transform="softplus"),
          Trainable("task.sigma4", transform="sigmoid", lo=0.1, hi=0.9))
    u = initial_u(p, ts)
    q = apply(p, ts, jnp.asarray(u))
    np.testing.assert_allclose(q.gains.task.k5, p.gains.task.k5, rtol=1e-12)
    np.testing.assert_allclose(q.gains.task.k6, p.gains.task.k6, rtol=1e-12)
    np.testing.assert_allclose(q.gains.task.sigma4, p.gains.task.sigma4, rtol=1e-12)
    far = apply(p, ts, jnp.asarray([50.0, -50.0, 1e3]))
    assert float(far.gains.task.k5[0]) > 0 and float(far.gains.task.k6[0]) > 0 and 0.1 < float(far.gains.task.sigma4) <= 0.9
    with pytest.raises(ValueError, match="transform"):
        Trainable("task.k5", transform="exp")


def test_optimise_reduces_the_objective():
    p, cfg = scenario("s1", horizon=1.5)
    ts = (Trainable("task.k4c"), Trainable("task.k5"))
    res = optimise(p, cfg, ts, {"iae_task_mm_s": 1.0}, steps=8, restarts=2, learning_rate=0.2, seed=1)
    assert res.history.shape == (9, 2)
    assert np.all(np.isfinite(res.history))
    assert res.history[-1, 0] < 0.9 * res.history[0, 0]


@pytest.mark.parametrize("mode", ["forward", pytest.param("reverse", marks=pytest.mark.slow)])
def test_component_form_gradient_equals_finite_differences_and_the_reference(mode, three):
    # the component form differentiates through its materialisation conditionals (reverse
    # mode: slow, for the suite's time budget); on the same problem as the default engine's
    # check, its gradient must equal the reference's to 1e-8, which equals central differences.
    # Under XLA's loop emitters the two gradients agree to 1e-12-4e-12 relative (jaxlib 0.10.2,
    # forward mode); without them (jaxlib 0.12.1) XLA contracts multiply-adds per fusion, in
    # neither form the same way, and the chattering torque amplifies that to 6e-8-2.1e-7: 1e-6
    # there, still well inside both gradients' 1e-4 agreement with central differences
    rtol = 1e-8 if codegen.loop_emitters() else 1e-6
    u, fd, grads = three
    p, cfg = _problem(engine="components")
    loss = jax.jit(make_loss(p, cfg, THREE, SMOOTH))
    val, g = jax.jit(lambda v: value_and_grad(loss, v, mode))(jnp.asarray(u))
    assert np.all(np.isfinite(np.asarray(g)))
    assert float(val) == pytest.approx(grads[mode][0], rel=1e-10)
    np.testing.assert_allclose(np.asarray(g), grads[mode][1], rtol=rtol)
    _assert_equal_to_fd(fd, {f"components {mode}": (float(val), np.asarray(g))})
