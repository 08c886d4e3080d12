"""``SimConfig.metrics``: only the selected metrics are accumulated, with unchanged values."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from smojax import METRICS, SimConfig, broadcast_params, scenario, simulate
from smojax.engine import metrics as M
from smojax.engine.simulate import compile_segmented
from smojax.engine.state import Diagnostics

SWEEP_KEEP = ("t_settle_s", "eps_ss_mm", "eps_d_mm", "eps_peak_mm", "iae_task_mm_s", "tv_tau_Nm", "obs_err_max_Nm",
              "effort_N2m2s")  # benchmarks/sweep_10k.toml


def _random_acc(rng, n_max=50) -> M.Acc:
    r = lambda *s: jnp.asarray(rng.uniform(0.1, 2.0, s))  # noqa: E731
    i = lambda: jnp.asarray(rng.integers(0, n_max), jnp.int32)  # noqa: E731
    err = lambda: M.ErrAcc(r(), r(), r(2), r(), r(), r(), i(), r(), r(2), r(), r())  # noqa: E731
    return M.Acc(jnp.asarray(n_max, jnp.int32), err(), err(), r(), r(), r(), r(), r(), r(), r(), r(), r(), r(2, 2))


def _random_diag(rng) -> Diagnostics:
    return Diagnostics(*(jnp.asarray(rng.normal(size=(2, 2))) for _ in range(8)))


def _get(acc: M.Acc, field: str):
    group, _, name = field.rpartition(".")
    return getattr(getattr(acc, group), name) if group else getattr(acc, name)


def test_every_metric_declares_what_it_reads():
    assert tuple(M._READS) == tuple(METRICS)


@pytest.mark.parametrize("space", ["task", "joint"])
def test_finaliser_and_update_read_only_the_declared_fields(space):
    """Each metric, from an accumulator that holds other values in every field it does not declare,
    is what it is from the true one; and one update of the declared fields reads only declared
    fields. Random accumulators, so a missing field changes the value."""
    rng = np.random.default_rng(3)
    bands = M.default_bands()._replace(rel=jnp.asarray(0.3))
    for name in METRICS:
        fields = M.accumulated((name,), space)
        true, other = _random_acc(rng), _random_acc(rng)
        mixed = M.keep_fields(true, other, fields)  # true on the declared fields, other elsewhere
        for f in fields:
            np.testing.assert_array_equal(_get(mixed, f), _get(true, f))
        a = getattr(M.finalize(true, 1e-3, space), name)
        b = getattr(M.finalize(mixed, 1e-3, space), name)
        np.testing.assert_array_equal(a, b, err_msg=name)
        d = _random_diag(rng)
        up_true = M.update(true, d, 0.5, 1e-3, bands)
        up_mixed = M.update(mixed, d, 0.5, 1e-3, bands, fields)
        for f in fields:
            np.testing.assert_array_equal(_get(up_mixed, f), _get(up_true, f), err_msg=f"{name}: {f}")
        np.testing.assert_array_equal(getattr(M.finalize(up_mixed, 1e-3, space, (name,)), name),
                                      getattr(M.finalize(up_true, 1e-3, space), name), err_msg=name)


def test_fields_outside_the_selection_stay_as_they_were():
    rng = np.random.default_rng(0)
    acc = _random_acc(rng)
    fields = M.accumulated(("eps_peak_mm",), "task")
    new = M.update(acc, _random_diag(rng), 0.5, 1e-3, M.default_bands(), fields)
    assert fields == {"task.peak"}
    assert int(new.n) == int(acc.n) + 1
    np.testing.assert_array_equal(new.joint.total, acc.joint.total)
    np.testing.assert_array_equal(new.effort, acc.effort)
    np.testing.assert_array_equal(new.tau_prev, acc.tau_prev)
    np.testing.assert_array_equal(new.task.total, acc.task.total)


# each step form once, and each space (joint, task) once: the selection is the same code in both forms
@pytest.mark.parametrize("engine, scen", [("reference", "joint"), ("components", "s1")])
def test_selected_metrics_equal_a_full_run_bit_for_bit(engine, scen):
    p, cfg = scenario(scen, horizon=0.6, engine=engine)
    full = simulate(p, cfg)
    sel = simulate(p, dataclasses.replace(cfg, metrics=SWEEP_KEEP))
    for k in METRICS:
        a, b = np.asarray(getattr(full.metrics, k)), np.asarray(getattr(sel.metrics, k))
        if k in SWEEP_KEEP:
            assert a.tobytes() == b.tobytes(), k
        else:
            assert np.isnan(b), k
    assert int(sel.status) == int(full.status)
    np.testing.assert_array_equal(sel.final.q, full.final.q)


# the component form: slow, for the suite's time budget (its selection is held bit for bit to a
# full run above; the accumulators are the same code in both forms)
@pytest.mark.parametrize("engine", ["reference", pytest.param("components", marks=pytest.mark.slow)])
def test_unselected_metrics_are_left_out_of_the_compiled_step(engine):
    """The arithmetic only unselected metrics need is gone from the program that returns the
    carry (a time segment: XLA cannot drop accumulators it must return), fewer operations and
    fewer logistic functions once the smoothed times outside the band are not asked for."""
    p, cfg = scenario("joint", horizon=0.2, engine=engine)  # segments of 10 steps
    bp = broadcast_params(p, 4)

    def hlo(c):
        seg = compile_segmented(c, batched=True)
        return seg.advance.lower(bp, jax.eval_shape(seg.start, bp)).compile().as_text()

    full, sel = hlo(cfg), hlo(dataclasses.replace(cfg, metrics=("t_settle_s", "eps_ss_mm")))
    count = lambda text: sum(1 for line in text.splitlines() if " = " in line)  # noqa: E731
    assert count(sel) < 0.95 * count(full)
    assert "logistic" in full or "exponential" in full
    assert full.count("logistic") + full.count("exponential(") > sel.count("logistic") + sel.count("exponential(")


def test_selection_is_canonical_and_checked():
    a = SimConfig(metrics=["tv_tau_Nm", "eps_ss_mm"])
    b = SimConfig(metrics=("eps_ss_mm", "tv_tau_Nm", "eps_ss_mm"))
    assert a.metrics == b.metrics == ("eps_ss_mm", "tv_tau_Nm")
    assert hash(a) == hash(b) and a == b  # one compiled program for both
    assert SimConfig(metrics="eps_ss_mm").metrics == ("eps_ss_mm",)
    with pytest.raises(ValueError, match=r"SimConfig.metrics: got 'eps_ss'; allowed: eps_d_mm"):
        SimConfig(metrics=["eps_ss"])
    with pytest.raises(ValueError, match=r"SimConfig.metrics: got an empty list"):
        SimConfig(metrics=[])
    with pytest.raises(ValueError, match=r"SimConfig.metrics: got 3"):
        SimConfig(metrics=3)


def test_a_sweep_accumulates_only_its_kept_metrics(tmp_path):
    """The executor runs a chunk with ``metrics`` = the file's keep: the same values as all."""
    from smojax.studies.executor import run_chunk
    from smojax.studies.plan import config_for, load

    text = """
[sweep]
name = "sel"
scenario = "s1"
[config]
horizon = 0.4
dt = 2e-3
[[axes]]
path = "task.k5"
name = "k5"
values = [20.0, 80.0]
[metrics]
keep = ["eps_ss_mm", "tv_tau_Nm"]
"""
    path = tmp_path / "sel.toml"
    path.write_text(text)
    sw = load(str(path))
    rows = np.arange(2)
    res = run_chunk(sw, rows, 2)
    assert sorted(k for k in res if k.startswith("metric.")) == ["metric.eps_ss_mm", "metric.tv_tau_Nm"]
    full = run_chunk(sw, rows, 2, config=config_for(sw, 0), keep=tuple(METRICS))
    for k in ("eps_ss_mm", "tv_tau_Nm"):
        assert res[f"metric.{k}"].tobytes() == full[f"metric.{k}"].tobytes()
