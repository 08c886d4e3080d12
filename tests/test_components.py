"""The component-form engine (`engine = "components"`) against the reference step in pair arrays.

One step from random states (every controller and variant, the three integrators, the model
forms, the impaired link, a plug-in without a component form) agrees to 1e-12; the paper's
scenarios (S1 and S2 by default, 4.1 and 4.2 with ``-m slow``) agree in settling time to the
step and in steady-state error to 1e-6 or to within the spread that one ulp of the initial
state causes in the reference itself.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import smojax
from smojax._algebra import Mat2, Vec2, mat, vec
from smojax._types import cast_tree
from smojax.controllers import get_controller, pd
from smojax.physics.model import end_effector
from smojax.engine import components as comp
from smojax.engine import step as ref
from smojax.engine.metrics import init as acc_init
from smojax.engine.metrics import init_c as acc_init_c
from smojax.engine.params import SimConfig

TOL = 1e-12


def test_algebra_matches_numpy():
    rng = np.random.default_rng(0)
    A, Bm = rng.normal(size=(2, 2)), rng.normal(size=(2, 2))
    v = rng.normal(size=2)
    MA, MB, V = mat(jnp.asarray(A)), mat(jnp.asarray(Bm)), vec(jnp.asarray(v))
    np.testing.assert_allclose((MA @ V).array(), A @ v, rtol=1e-14)
    np.testing.assert_allclose((MA @ MB).array(), A @ Bm, rtol=1e-14)
    np.testing.assert_allclose(MA.T.array(), A.T)
    np.testing.assert_allclose(MA.inv().array(), np.linalg.inv(A), rtol=1e-13)
    np.testing.assert_allclose(MA.solve(V).array(), np.linalg.solve(A, v), rtol=1e-13)
    np.testing.assert_allclose((2.0 * V - V / 4.0 + V * V).array(), 2 * v - v / 4 + v * v, rtol=1e-15)
    np.testing.assert_allclose((-(MA - MB) * 3.0).array(), -(A - Bm) * 3, rtol=1e-15)
    assert isinstance(jnp.asarray(2.0) * V, Vec2) and isinstance(jnp.asarray(2.0) * MA, Mat2)


def test_a_materialisation_point_traces_its_stage_once_and_returns_its_values():
    traced = []

    def stage(x):
        traced.append(1)
        return {"a": jnp.sin(x) * 2.0, "b": (x > 0.5, jnp.arange(3.0) * x)}

    def f(x, i):
        return comp._materialize(lambda: stage(x), i >= 0)

    x = jnp.asarray(0.7)
    got = jax.jit(f)(x, jnp.int32(3))
    assert len(traced) == 1  # the zero branch's types come from the same trace
    want = stage(x)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.dtype == w.dtype and g.shape == w.shape
        np.testing.assert_array_equal(g, w)
    # under grad the stage's derivative flows through the conditional
    d = jax.grad(lambda x: f(x, jnp.int32(0))["a"])(x)
    np.testing.assert_allclose(d, 2.0 * np.cos(0.7), rtol=1e-15)


def test_a_materialisation_point_returns_only_what_its_stage_computes():
    """Outputs passed through from the closure, constants and repeated outputs come back, but
    the conditional returns each computed value once and nothing else."""

    def f(x, y, i):
        def stage():
            s = jnp.sin(x)
            return {"s": s, "y": y, "zero": jnp.zeros(()), "again": s, "t": s * y}

        return comp._materialize(stage, i >= 0)

    x, y = jnp.asarray(0.3), jnp.asarray(-1.5)
    got = jax.jit(f)(x, y, jnp.int32(1))
    want = {"s": jnp.sin(x), "y": y, "zero": jnp.zeros(()), "again": jnp.sin(x), "t": jnp.sin(x) * y}
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for k in want:
        assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    conds = [e for e in jax.make_jaxpr(f)(x, y, jnp.int32(1)).jaxpr.eqns if e.primitive.name == "cond"]
    assert len(conds) == 1 and len(conds[0].outvars) == 2  # sin(x) and sin(x) * y
    # a stage that computes nothing needs no conditional
    g = lambda y, i: comp._materialize(lambda: (y, jnp.ones(())), i >= 0)  # noqa: E731
    assert not [e for e in jax.make_jaxpr(g)(y, jnp.int32(1)).jaxpr.eqns if e.primitive.name == "cond"]
    np.testing.assert_array_equal(jax.jit(g)(y, jnp.int32(1))[0], y)
    # the split keeps derivatives: through the conditional and through the passed-through value
    dy = jax.grad(lambda y: sum(jax.tree_util.tree_leaves(f(x, y, jnp.int32(0)))))(y)
    np.testing.assert_allclose(dy, 1.0 + np.sin(0.3), rtol=1e-15)


def test_a_materialisation_point_falls_back_to_every_output_where_jaxprs_cannot_be_rebuilt(monkeypatch):
    """On a JAX whose jaxprs do not take new outputs the stage's outputs are all computed."""
    from smojax.engine import _tracing

    monkeypatch.setattr(_tracing, "_with_outputs", lambda *a: None)
    x = jnp.asarray(0.3)

    def f(i):
        return comp._materialize(lambda: (jnp.sin(x), x, jnp.zeros(())), i >= 0)

    got = jax.jit(f)(jnp.int32(1))
    for g, w in zip(got, (jnp.sin(x), x, jnp.zeros(()))):
        np.testing.assert_array_equal(g, w)
    conds = [e for e in jax.make_jaxpr(f)(jnp.int32(1)).jaxpr.eqns if e.primitive.name == "cond"]
    assert len(conds[0].outvars) == 3


def _params(cfg: SimConfig):
    """Task-scenario parameters with every term switched on (plant errors, wall contact, noise)."""
    p, _ = smojax.scenario("task")
    if cfg.space == "joint":
        p = p._replace(init=smojax.scenario("joint")[0].init)
    unc = p.unc._replace(rel_m=jnp.full((2, 2), 0.1), rel_I=jnp.full((2, 2), -0.05), rel_lc2=jnp.full(2, 0.03))
    x_remote = end_effector(jax.tree_util.tree_map(lambda a: a[1], p.robot), p.init.q0[1])
    wall = p.wall._replace(enabled=jnp.asarray(1.0), offset=x_remote[0] - 0.02)
    imp = p.imp._replace(delay=jnp.array([0.004, 0.002]), loss=jnp.array([0.3, 0.5]), noise_q=jnp.asarray(1e-4),
                         noise_qd=jnp.asarray(1e-3), quant_q=jnp.asarray(1e-5), tau_max=jnp.asarray(30.0),
                         seed=jnp.asarray(3.0))
    return cast_tree(p._replace(unc=unc, wall=wall, imp=imp), jnp.float64)


def _perturbed(tree, key, scale):
    leaves, tdef = jax.tree_util.tree_flatten(tree)
    keys = jax.random.split(key, len(leaves))
    return tdef.unflatten([a + scale * (jnp.abs(a) + 0.1) * jax.random.normal(k, a.shape, a.dtype)
                           for a, k in zip(leaves, keys)])


def _reference_carry(p, cfg, key):
    """A reference carry at step n = 6000 (inside a human-force window) from a random state."""
    n, x, acc, status, t_fail, ch = ref.initial_carry(p, cfg, acc_init(jnp.float64))
    k = jax.random.split(key, 6)
    x = x._replace(q=x.q + 0.3 * jax.random.normal(k[0], (2, 2)), qd=0.5 * jax.random.normal(k[1], (2, 2)),
                   xhat=x.xhat + 1e-3 * jax.random.normal(k[3], (2, 2)), ctrl=_perturbed(x.ctrl, k[4], 0.2))
    x = x._replace(delta=x.qd + 0.05 * jax.random.normal(k[2], (2, 2)))
    acc = acc._replace(n=jnp.asarray(7, jnp.int32), tau_prev=jax.random.normal(k[5], (2, 2)))
    if ch is not None:
        ch = _perturbed(ch, k[5], 0.1)
    return (jnp.asarray(6000, jnp.int32), x, acc, status, t_fail, ch)


def _component_carry(p, cfg, rc):
    n, x, acc, status, t_fail, ch = rc
    xc = comp.from_reference(x, cfg)
    t = n.astype(jnp.float64) * cfg.dt
    return (n, xc, comp.known(p, t, xc), comp._acc_from_reference(acc), status, t_fail, ch)


def _close(a, b, what):
    for (path, u), v in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)):
        u, v = np.asarray(u), np.asarray(v)
        assert u.shape == v.shape, (what, path)
        if u.dtype.kind in "biu":
            np.testing.assert_array_equal(u, v, err_msg=f"{what}{jax.tree_util.keystr(path)}")
            continue
        scale = max(float(np.max(np.abs(u[np.isfinite(u)]), initial=0.0)), 1e-300)
        err = float(np.max(np.where(np.isfinite(u), np.abs(u - v), 0.0), initial=0.0)) / scale
        assert err <= TOL, f"{what}{jax.tree_util.keystr(path)}: relative difference {err:.3g}"
        np.testing.assert_array_equal(np.isfinite(u), np.isfinite(v))


def _compare_one_step(cfg: SimConfig, seed: int = 0):
    p = _params(cfg)
    rc = _reference_carry(p, cfg, jax.random.PRNGKey(seed))
    cc = _component_carry(p, cfg, rc)
    (_, x_r, acc_r, st_r, tf_r, ch_r), (_, d_r) = ref.make_step(p, cfg)(rc, None)
    (_, x_c, _, acc_c, st_c, tf_c, ch_c), (_, d_c) = comp.make_step(p, cfg)(cc, jnp.asarray(0, jnp.int32))
    assert int(st_r) == 0 and int(st_c) == 0
    _close(x_r, comp.to_reference(x_c, cfg), "state")
    _close(d_r, comp.diag_to_reference(d_c), "diag")
    _close(acc_r, comp._acc_to_reference(acc_c), "acc")
    _close(ch_r, ch_c, "channel")


BUILTIN = ("smobc_joint", "smobc_task", "nac", "afc", "pd")
CASES = [(name, v) for name in BUILTIN for v in get_controller(name).variants]


@pytest.mark.parametrize("controller,variant", CASES, ids=[f"{c}-{v}" for c, v in CASES])
def test_step_equals_reference(controller, variant):
    _compare_one_step(SimConfig(controller=controller, variant=variant, horizon=10.0))


@pytest.mark.parametrize("overrides", [
    dict(controller="smobc_task", integrator="rk4"),
    dict(controller="nac", variant="bias", integrator="euler"),
    dict(controller="smobc_joint", coriolis="printed", gravity="physical", sign="exact"),
    dict(controller="smobc_task", variant="mutual", channel=True, max_delay=0.01, sensors=True),
    dict(controller="afc", channel=True, max_delay=0.005, force_feedback=False),
    dict(controller="pd", plant_errors=False, saturation=False, sensors=True),
], ids=["rk4", "euler", "forms", "link-sensors", "afc-link", "pd-plain"])
def test_step_equals_reference_options(overrides):
    _compare_one_step(SimConfig(horizon=10.0, **overrides), seed=1)


def test_plugin_without_component_form_runs_through_the_adapter():
    c = dataclasses.replace(pd.CONTROLLER, name="pd_reference_only", key="pd_reference_only", components=None)
    smojax.register_controller(c, replace=True)
    _compare_one_step(SimConfig(controller="pd_reference_only", variant="joint", horizon=10.0, channel=True,
                                max_delay=0.004), seed=2)


def _one_ulp_moves(p):
    """``p`` with its initial joint angles moved by one ulp: all four up, then each one up and down."""
    q0 = p.init.q0
    moved = [jnp.nextafter(q0, jnp.inf)]
    moved += [q0.at[i, j].set(jnp.nextafter(q0[i, j], d * jnp.inf)) for i in range(2) for j in range(2) for d in (1, -1)]
    return [p._replace(init=p.init._replace(q0=q)) for q in moved]


@pytest.mark.parametrize("names, err", [
    (("s1", "s2"), "eps_ss_mm"),
    # 4.1 and 4.2 (two programs each, 15 and 25 s horizons): slow, for the suite's time budget;
    # the default run holds S1 and S2 (Table 2), the per-step equality above every controller
    pytest.param(("joint",), "e_ss_rad", marks=pytest.mark.slow),
    pytest.param(("task",), "eps_ss_mm", marks=pytest.mark.slow),
], ids=["s1-s2", "joint", "task"])
def test_paper_scenarios_match_reference(names, err):
    """Settling times to the step; steady-state errors to 1e-6, or within twice the most that one
    ulp of the initial joint angles changes them in either engine. The discrete sliding mode
    amplifies rounding (docs/performance.md): in 4.1 one ulp moves e_ss by 3.8e-3 relative, and
    in 4.2 the two engines differ by 4.8e-5 while one ulp moves the reference by up to 1.1e-5 and
    the component form by up to 3.4e-4, so the envelope is taken from both. S1 and S2 share one
    configuration, so one batch each way."""
    stack = lambda ps: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ps)  # noqa: E731
    ps = [smojax.scenario(n)[0] for n in names]
    cfg = smojax.scenario(names[0])[1]
    m = 1 + len(_one_ulp_moves(ps[0]))
    batch = stack([q for p in ps for q in [p] + _one_ulp_moves(p)])
    r = smojax.simulate_batch(batch, dataclasses.replace(cfg, engine="reference")).metrics
    c = smojax.simulate_batch(batch, dataclasses.replace(cfg, engine="components")).metrics
    for k, name in enumerate(names):
        assert float(c.t_settle_s[m * k]) == float(r.t_settle_s[m * k]), name
        er, ec = (np.asarray(getattr(x, err)[m * k:m * (k + 1)]) for x in (r, c))
        spread = max(np.max(np.abs(er[1:] - er[0])), np.max(np.abs(ec[1:] - ec[0])))
        assert abs(ec[0] - er[0]) <= max(1e-6 * abs(er[0]), 2.0 * spread), (name, err, ec[0], er[0], spread)


def test_a_step_without_its_bookkeeping_keeps_the_state_path():
    """``make_step(..., without=...)`` (the bookkeeping benchmark's variants): for a setting that
    does not fail, the state's path is the step's own, to rounding; without the metrics the
    accumulator stays at its initial value, without the status the status stays ok even where
    the step would flag a failure; an unknown name is refused with the allowed ones."""
    p, cfg = smojax.scenario("joint", horizon=0.05, engine="components", plant_errors=False, saturation=False)
    p = cast_tree(p, jnp.float64)
    carry0 = comp.initial_carry(p, cfg, acc_init_c(jnp.float64))

    def final(without, p=p, carry=carry0):
        step = comp.make_step(p, cfg, without=without)
        return jax.lax.scan(lambda c, i: (step(c, i)[0], None), carry, jnp.arange(50, dtype=jnp.int32))[0]

    full = final(())
    for without in (("metrics",), ("status",)):
        c = final(without)
        for a, b in zip(jax.tree_util.tree_leaves(full[1]), jax.tree_util.tree_leaves(c[1])):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=TOL, atol=TOL)
        acc = c[3]
        if "metrics" in without:
            for a, b in zip(jax.tree_util.tree_leaves(acc), jax.tree_util.tree_leaves(carry0[3])):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        else:  # the metrics accumulated as the full step's
            for a, b in zip(jax.tree_util.tree_leaves(acc), jax.tree_util.tree_leaves(full[3])):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=TOL, atol=TOL)
    # a setting that diverges at once (the band on |qd| below the initial speeds' next values)
    tight = p._replace(bands=p.bands._replace(qd_max=jnp.asarray(1e-9)))
    flagged = final((), tight, comp.initial_carry(tight, cfg, acc_init_c(jnp.float64)))
    unflagged = final(("status",), tight, comp.initial_carry(tight, cfg, acc_init_c(jnp.float64)))
    assert int(flagged[4]) == smojax.STATUS_DIVERGED and int(unflagged[4]) == smojax.STATUS_OK
    with pytest.raises(ValueError, match=r"without=\('timing',\).*allowed.*'metrics', 'status'"):
        comp.make_step(p, cfg, without="timing")
