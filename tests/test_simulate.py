"""simulate / simulate_batch: vmap == loop, jit == no-jit, caching, status isolation, dtypes."""

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

import smojax
from smojax import STATUS_DIVERGED, STATUS_NONFINITE, STATUS_OK, SimConfig, scenario, simulate, simulate_batch
from smojax.engine.scenarios import stack_params
from smojax.engine.simulate import run


def _close(a, b, rtol=1e-12, atol=1e-14):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


def _variants(base, key, values):
    out = []
    for v in values:
        out.append(smojax.set_leaf(base, f"task.{key}", jnp.full(2, v)))
    return out


def _identical(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _s1(engine):
    """S1 for 0.3 s and three gain settings: the batch of three and ``simulate``'s batch of two
    that the vmap and the failure-isolation tests compile, once for both."""
    p, cfg = scenario("s1", horizon=0.3, engine=engine)
    return _variants(p, "k4c", [0.5, 1.0, 2.0]), cfg


@pytest.mark.parametrize("engine", ["reference", "components"])
def test_vmap_equals_loop_bit_for_bit(engine):
    items, cfg = _s1(engine)
    batch = simulate_batch(stack_params(items), cfg)
    for i, it in enumerate(items):
        _identical(jax.tree_util.tree_map(lambda x: x[i], batch), simulate(it, cfg))
    assert len({float(x) for x in batch.metrics.eps_final_mm}) == 3  # the settings really differ


def test_jit_equals_no_jit():
    p, cfg = scenario("joint", horizon=0.005)  # 50 steps: the eager run dispatches every operation
    jitted = simulate(p, cfg)
    with jax.disable_jit():
        eager = run(p, cfg)
    _close(jitted.metrics, eager.metrics, rtol=1e-10)
    _close(jitted.final, eager.final, rtol=1e-10)


def test_second_call_with_new_values_does_not_recompile():
    p, cfg = scenario("s2", horizon=0.05, dt=1e-3)
    cfg = SimConfig(**{**cfg.__dict__, "horizon": 0.051})  # a config no other test uses
    simulate(p, cfg)
    fn = smojax.compile(cfg, batched=True)  # simulate runs a setting in the batched program
    n0 = fn._cache_size()
    p2 = smojax.set_leaf(p, "task.k5", jnp.full(2, 33.0))._replace(init=p.init._replace(qd0=p.init.qd0 + 0.1))
    r2 = simulate(p2, cfg)
    assert fn._cache_size() == n0 == 1
    assert np.isfinite(float(r2.metrics.eps_final_mm))


def test_leaves_written_weakly_typed_share_the_compiled_program():
    """S1 and S2 differ in values only; with S1's disturbance leaves written ``jnp.asarray(0.4)``
    (weakly typed, as a user may write them; the scenarios build strongly typed leaves) where
    S2's are strongly typed zeros: one compiled program for both, and for a leaf set from a
    Python float, a weak array or a NumPy float."""
    _, cfg = scenario("s1", horizon=0.052)  # a config no other test uses
    fn = smojax.compile(cfg, batched=True)
    p1, p2 = scenario("s1")[0], scenario("s2")[0]
    p1 = p1._replace(theta=p1.theta._replace(step_amp=jnp.asarray(0.4), step_time=jnp.asarray(2.0)))
    assert {bool(getattr(x, "weak_type", False)) for x in (p1.theta.step_amp, p2.theta.step_amp)} == {True, False}
    r1, r2 = simulate(p1, cfg), simulate(p2, cfg)
    assert fn._cache_size() == 1
    for mu in (0.05, jnp.asarray(0.05), np.float64(0.05)):
        p = p1._replace(smo=p1.smo._replace(mu=mu))
        simulate(p, cfg)
        simulate_batch(stack_params([p, p2]), cfg)
        assert fn._cache_size() == 1, type(mu)
    assert float(r1.metrics.eps_final_mm) != float(r2.metrics.eps_final_mm)  # two settings, not one


@pytest.mark.parametrize("save_every", [None, 1, 5])
def test_a_run_traces_the_step_once(monkeypatch, save_every):
    """The step's Python runs once per program, with or without a trajectory (its record's
    types come from the same trace the loop runs)."""
    from smojax.engine import simulate as sim

    eng, calls = sim._ENGINES["reference"], []

    def make_step(p, cfg):
        step = eng.make_step(p, cfg)
        return lambda c, i: (calls.append(i), step(c, i))[1]

    monkeypatch.setitem(sim._ENGINES, "reference", eng._replace(make_step=make_step))
    p, cfg = scenario("s1", horizon=0.02, save_every=save_every)
    jax.make_jaxpr(lambda q: sim.run(q, cfg))(p)
    assert len(calls) == 1


def _scan_carry(jaxpr):
    """The carry operands of the (one) ``scan`` in ``jaxpr`` (searched through nested jaxprs)."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "scan":
            if "num_consts" in eqn.params:
                k, n = eqn.params["num_consts"], eqn.params["num_carry"]
            else:  # JAX 0.11 and later: the operands' flat trees, (consts, carry, xs)
                k, n = (len(list(t.vals)) for t in eqn.params["ft_in"].unpack()[:2])
            return eqn.invars[k:k + n]
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            found = _scan_carry(sub)
            if found is not None:
                return found
    return None


@pytest.mark.parametrize("engine", ["reference", "components"])
def test_shared_parameters_start_every_carry_leaf_batched(engine):
    """With one swept leaf and every other parameter shared, each carry leaf but the step counter
    (and the component form's step index, carried last: ``simulate._scan_steps``) enters the
    time loop with the batch axis (tied to the setting), so ``lax.scan`` batches its body once;
    among them the component form's exogenous sines, which depend on shared parameters alone."""
    from smojax.engine import axes
    from smojax.engine import simulate as sim

    p, cfg = scenario("s1", horizon=0.01, engine=engine)
    ia = smojax.batch_axes(p, ["task.k5"])
    shared = axes.take_shared(smojax.broadcast_params(p, 3), ia)
    fn = jax.vmap(lambda q: sim.run(q, cfg), in_axes=(axes.tree(axes.normalise(ia)),))
    carry = _scan_carry(jax.make_jaxpr(fn)(shared).jaxpr)
    shapes = [v.aval.shape for v in carry]
    assert shapes[0] == () and len(shapes) > 20
    if engine == "components":
        assert shapes[-1] == () and carry[-1].aval.dtype == jnp.int32  # the step index
        shapes = shapes[:-1]
    assert all(s[:1] == (3,) for s in shapes[1:]), shapes


def test_the_tie_to_the_setting_compiles_to_nothing():
    """``_tie`` makes the initial carry depend on every parameter leaf (for ``vmap``) without
    computing anything: with 200 parameter leaves, the compiled program of a tied carry holds no
    arithmetic, only the carry's values."""
    from smojax.engine import simulate as sim

    params = {"w": [jnp.full((2,), float(i)) for i in range(150)], "n": [jnp.arange(3) + i for i in range(40)],
              "flag": [jnp.asarray(True)] * 10}
    carry = (jnp.int32(0), jnp.array([1.0, jnp.inf]), (jnp.float32(2.0), jnp.zeros((), jnp.int32)))
    tied = jax.jit(jax.vmap(lambda c, q: sim._tie(c, q), in_axes=(None, 0)))
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), params)
    out = tied(carry, batch)
    np.testing.assert_array_equal(out[1], np.array([[1.0, np.inf]] * 2))
    assert out[2][0].shape == out[2][1].shape == (2,)
    txt = tied.lower(carry, batch).compile().as_text()
    ops = {op for op in ("multiply", "add", "compare", "select", "bitcast-convert") if f" {op}(" in txt}
    assert not ops, ops


@pytest.mark.parametrize("engine", ["reference", "components"])
def test_failing_setting_does_not_leak_into_the_batch(engine):
    """A good setting between a diverging and a non-finite one: the two fail at the first step,
    with their own status, and the good one's results are those it has alone."""
    items, cfg = _s1(engine)
    good = items[1]
    diverging = good._replace(init=good.init._replace(qd0=jnp.full((2, 2), 500.0)))  # |qd| > qd_max = 200
    nonfinite = good._replace(smo=good.smo._replace(K=jnp.full(2, jnp.nan)))
    batch = simulate_batch(stack_params([diverging, good, nonfinite]), cfg)
    assert list(np.asarray(batch.status)) == [STATUS_DIVERGED, STATUS_OK, STATUS_NONFINITE]
    _close(jax.tree_util.tree_map(lambda x: x[1], batch.metrics), simulate(good, cfg).metrics)
    assert np.all(np.isfinite(np.asarray(batch.final.q)))  # frozen at the last good state
    for i in (0, 2):
        assert np.isfinite(float(batch.t_fail[i])) and float(batch.t_fail[i]) <= cfg.dt + 1e-12
    assert np.isinf(float(batch.t_fail[1]))


@pytest.mark.parametrize("name,variant", [("joint", "printed"), ("task", "printed"), ("s1", "printed"), ("task", "mutual")])
def test_printed_laws_run_and_end_with_a_non_ok_status(name, variant):
    p, cfg = scenario(name, variant=variant)
    r = simulate(p, cfg)
    assert int(r.status) in (STATUS_DIVERGED, STATUS_NONFINITE)
    assert np.isfinite(float(r.t_fail))
    assert np.all(np.isfinite(np.asarray(r.final.q)))


def test_trajectory_decimation():
    p, cfg = scenario("s2", horizon=0.1, save_every=5)
    r = simulate(p, cfg)
    assert r.traj.t.shape == (20,)
    np.testing.assert_allclose(np.diff(np.asarray(r.traj.t)), 5e-3, rtol=1e-12)
    np.testing.assert_allclose(r.traj.state.q[0], p.init.q0)
    full = simulate(p, SimConfig(**{**cfg.__dict__, "save_every": 1}))
    np.testing.assert_allclose(full.traj.state.q[::5], r.traj.state.q, rtol=1e-13)
    np.testing.assert_allclose(full.traj.diag.tau[::5], r.traj.diag.tau, rtol=1e-13)
    _close(full.metrics, r.metrics)


def test_float32_runs_and_is_close_to_float64():
    p, cfg = scenario("s1", horizon=2.0)
    r64 = simulate(p, cfg)
    r32 = simulate(p, SimConfig(**{**cfg.__dict__, "dtype": "float32"}))
    assert r32.final.q.dtype == jnp.float32
    assert int(r32.status) == STATUS_OK
    np.testing.assert_allclose(float(r32.metrics.eps_d_mm), float(r64.metrics.eps_d_mm), rtol=1e-3)


def test_float64_without_x64_fails_clearly():
    p, cfg = scenario("s1", horizon=0.01)
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ValueError, match="x64"):
            simulate(p, cfg)
    finally:
        jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize(
    "field,value,needle",
    [
        ("controller", "pid", "allowed: smobc_joint"),
        ("variant", "fancy", "variant"),
        ("integrator", "rk45", "allowed: euler, rk4, semi_implicit"),
        ("dt", -1.0, "dt"),
        ("horizon", 1.00005, "whole multiple of dt"),
        ("save_every", 7, "divisor"),
        ("coriolis", "cross", "christoffel"),
        ("dtype", "float16", "float64"),
    ],
)
def test_bad_config_names_field_value_and_rule(field, value, needle):
    with pytest.raises(ValueError) as ei:
        SimConfig(**{field: value})
    msg = str(ei.value)
    assert f"SimConfig.{field}" in msg and repr(value) in msg and needle in msg
