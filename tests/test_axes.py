"""Batches whose settings share parameter leaves (``in_axes``, :mod:`smojax.engine.axes`)."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import smojax
from smojax import batch_axes, broadcast_params, scenario, simulate_batch
from smojax.engine import axes
from smojax.engine import simulate as sim
from smojax.studies import executor, plan
from smojax.studies.store import open_results

B = 6


def _leaves(res):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(res)]


def _k4c(p, n=B):
    return jnp.asarray(np.linspace(0.5, 2.0, n)[:, None] * np.asarray(p.gains.task.k4c)[None])


@pytest.mark.parametrize("engine", ["reference", "components"])
def test_shared_leaves_give_the_batch_that_repeats_them(engine):
    """Only ``task.k4c`` batched, the rest one setting's: the same results as every leaf
    repeated, to rounding (a shared value is computed in scalar code), over a horizon short
    enough that the sliding modes have not grown the last bits."""
    p, cfg = scenario("s1", horizon=0.02, dt=2e-3, engine=engine)
    full = simulate_batch(smojax.set_leaf(broadcast_params(p, B), "task.k4c", _k4c(p)), cfg)
    shared = simulate_batch(smojax.set_leaf(p, "task.k4c", _k4c(p)), cfg, in_axes=batch_axes(p, ["task.k4c"]))
    assert np.asarray(shared.status).shape == (B,)
    for a, b in zip(_leaves(full), _leaves(shared)):
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    assert not all(np.array_equal(a, b) for a, b in zip(_leaves(full)[:3], _leaves(full)[3:6]))  # settings differ


def test_a_shared_batch_gives_each_setting_the_same_bits_at_any_size_and_place():
    p, cfg = scenario("s1", horizon=0.1, dt=2e-3, engine="components")
    ax = batch_axes(p, ["task.k4c"])
    k = _k4c(p, 70)  # two rows of the layout
    whole = _leaves(simulate_batch(smojax.set_leaf(p, "task.k4c", k), cfg, in_axes=ax))
    part = _leaves(simulate_batch(smojax.set_leaf(p, "task.k4c", k[63:66]), cfg, in_axes=ax))
    for a, b in zip(whole, part):
        np.testing.assert_array_equal(a[63:66], b)


def test_a_shared_batch_compiles_once():
    p, cfg = scenario("s1", horizon=0.012, dt=2e-3, engine="components")  # a horizon no other test uses
    ax = batch_axes(p, ["task.k4c"])
    simulate_batch(smojax.set_leaf(p, "task.k4c", _k4c(p)), cfg, in_axes=ax)
    before = sim._cached.cache_info().misses
    fn = sim.compile(cfg, True, in_axes=ax)
    n0 = fn._cache_size()
    p2 = smojax.set_leaf(p, "task.k4c", 1.1 * _k4c(p))._replace(init=p.init._replace(qd0=p.init.qd0 + 0.1))
    out = simulate_batch(p2, cfg, in_axes=batch_axes(p, ["task.k4c"]))  # new values, an equal in_axes
    assert sim._cached.cache_info().misses == before
    assert fn._cache_size() == n0 == 1 and np.asarray(out.status).shape == (B,)


def test_in_axes_mistakes_are_named():
    p, cfg = scenario("s1", horizon=0.01, dt=2e-3)
    ax = batch_axes(p, ["task.k4c", "task.k5"])
    with pytest.raises(ValueError, match=r"leaf .*k5 has 2 settings on its leading axis, .*k4c has 6"):
        simulate_batch(smojax.set_leaf(p, "task.k4c", _k4c(p)), cfg, in_axes=ax)
    bad = jax.tree_util.tree_map(lambda a: a, ax, is_leaf=lambda x: x is None)
    bad = smojax.set_leaf(bad, "task.k5", 1)
    with pytest.raises(ValueError, match=r"in_axes: leaf .*k5.*: got 1; allowed: 0 \(batched\) or None \(shared\)"):
        simulate_batch(p, cfg, in_axes=bad)
    with pytest.raises(ValueError, match=r"every leaf is None"):
        simulate_batch(p, cfg, in_axes=batch_axes(p, []))
    with pytest.raises(ValueError, match=r"in_axes: got 1; allowed: 0"):
        simulate_batch(p, cfg, in_axes=1)
    with pytest.raises(ValueError, match=r"its structure .* is not the parameters'"):
        simulate_batch(p.gains.task, cfg, in_axes=ax)
    with pytest.raises(ValueError, match=r"batch_axes: 'task.nope' is not a parameter leaf"):
        batch_axes(p, ["task.nope"])
    with pytest.raises(ValueError, match=r"compile: in_axes needs batched=True"):
        sim.compile(cfg, False, in_axes=ax)


SWEEP = """
[sweep]
scenario = "s1"
[config]
horizon = 0.04
dt = 2e-3
engine = "components"
[[axes]]
path = "task.k4c"
values = [0.5, 1.0, 2.0]
[[axes]]
path = "init.x_a[0]"
values = [0.9, 1.1]
"""


def test_a_sweep_shares_the_leaves_no_axis_varies(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(SWEEP)
    sw = plan.load(str(f))
    assert plan.varied_leaves(sw) == ("task.k4c", "init.q0")  # x_a sets q0 by inverse kinematics
    ax = axes.normalise(plan.param_axes(sw))
    assert sum(ax.batched) == 2
    batch = plan.build_batch(sw, np.arange(sw.size))
    shared = executor._shared(batch, plan.param_axes(sw))
    assert np.shape(shared.gains.task.k4c) == (6, 2) and np.shape(shared.init.q0) == (6, 2, 2)
    assert np.shape(shared.gains.task.k5) == np.shape(sw.base.gains.task.k5)
    broken = batch._replace(unc=batch.unc._replace(rel_H=batch.unc.rel_H + np.arange(6)[:, None]))
    with pytest.raises(RuntimeError, match=r"the plan shares a leaf its settings vary: .*leaf .*rel_H is shared .* but differs between settings"):
        executor._shared(broken, plan.param_axes(sw))


def test_a_shared_sweep_in_the_component_form_is_the_same_on_one_and_three_devices(tmp_path):
    (tmp_path / "s.toml").write_text(SWEEP)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = {}
    for name, flag, chunk in (("one", "1", "6"), ("three", "3", "1")):
        r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", str(tmp_path / "s.toml"), "--out",
                            str(tmp_path / name), "--quiet", "--no-plot", "--no-compile-cache", "--chunk-size", chunk],
                           capture_output=True, text=True, timeout=600,
                           env=dict(env, XLA_FLAGS=f"--xla_force_host_platform_device_count={flag}"))
        assert r.returncode == 0, r.stderr
        out[name] = open_results(str(tmp_path / name))
    assert out["three"].attrs["device"].endswith("x3")
    for k in out["one"].data_vars:
        np.testing.assert_array_equal(out["one"][k].values, out["three"][k].values)


def _engine_of(tmp_path, config, axes_text='[[axes]]\npath = "task.k4c"\nlogspace = [0.1, 10.0, 100]\n'):
    f = tmp_path / "e.toml"
    f.write_text(f'[sweep]\nscenario = "s1"\n[config]\n{config}\n{axes_text}')
    sw = plan.load(str(f))
    return sw.config.engine, tuple(c.engine for c in sw.configs)


def test_a_sweep_file_runs_the_component_form_where_its_work_repays_the_compilation(tmp_path):
    """``config.engine = "auto"`` (the default): settings x steps >= 1e7 -> the component form."""
    assert plan.AUTO_COMPONENTS_WORK == 1e7
    assert _engine_of(tmp_path, "horizon = 100.0\ndt = 1e-3") == ("components", ())  # 100 x 1e5 steps = 1e7
    assert _engine_of(tmp_path, "horizon = 99.0\ndt = 1e-3") == ("reference", ())  # 9.9e6
    assert _engine_of(tmp_path, 'horizon = 99.0\ndt = 1e-3\nengine = "auto"') == ("reference", ())
    assert _engine_of(tmp_path, 'horizon = 100.0\ndt = 1e-3\nengine = "reference"') == ("reference", ())
    assert _engine_of(tmp_path, 'horizon = 1.0\nengine = "components"') == ("components", ())
    static = '[[axes]]\npath = "config.engine"\nvalues = ["reference", "components"]\n'
    assert _engine_of(tmp_path, "horizon = 100.0\ndt = 1e-3", static)[1] == ("reference", "components")
    with pytest.raises(plan.ConfigError, match=r"engine.*'fast'.*auto"):
        _engine_of(tmp_path, 'horizon = 1.0\nengine = "fast"')
