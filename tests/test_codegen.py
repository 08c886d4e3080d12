"""``SimConfig.codegen``: a setting's bits do not depend on the batch it runs in.

With XLA's default CPU fusion emitters they do (measured in docs/performance.md): these tests
fail with ``codegen = "xla"`` for the component form at every batch size tried, and for the
reference form between one setting and three. The AFC baseline's rule sums also changed with
the batch size until they were written in one fixed order (``smojax._math.ordered_sum``).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import smojax
from smojax.engine import codegen
from smojax.engine.simulate import broadcast_params, simulate_batch


def _setting0(name: str, batch: int, **cfg):
    """Setting 0's results (every leaf) when it runs among ``batch`` different settings."""
    p, c = smojax.scenario(name)
    c = dataclasses.replace(c, horizon=0.5, **cfg)
    pb = broadcast_params(p, batch)
    scale = 1.0 + 0.01 * jnp.arange(batch, dtype=jnp.float64)[:, None, None] / batch  # setting 0: scale 1
    pb = pb._replace(init=pb.init._replace(q0=pb.init.q0 * scale))
    return [np.asarray(x)[0] for x in jax.tree_util.tree_leaves(simulate_batch(pb, c))]


def _same(a, b) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))


@pytest.mark.parametrize("name, cfg, sizes", [
    ("task", dict(engine="reference"), (1, 3, 257)),
    ("task", dict(engine="reference", controller="afc", variant=None), (3, 257)),
    ("task", dict(engine="components"), (3, 257)),  # 2 against 3: test_simulate's vmap == loop
    # AFC in the component form: slow, for the suite's time budget (the component form's sizes
    # are checked on the SMOBC above, AFC's on the default engine)
    pytest.param("task", dict(engine="components", controller="afc", variant=None), (3, 257), marks=pytest.mark.slow),
])
def test_a_setting_gives_the_same_bits_in_every_batch_size(name, cfg, sizes):
    runs = [_setting0(name, b, **cfg) for b in sizes]
    for b, r in zip(sizes[1:], runs[1:]):
        assert _same(runs[0], r), f"{cfg}: batch of {b} differs from a batch of {sizes[0]}"


def test_codegen_is_checked_before_compiling():
    with pytest.raises(ValueError, match=r"SimConfig.codegen: got 'fast'; allowed: reproducible, xla"):
        smojax.SimConfig(codegen="fast")
    with pytest.raises(ValueError, match=r"codegen: got 'fast'"):
        codegen.compiler_options("fast")


def test_compiler_options_per_codegen_and_engine():
    assert codegen.compiler_options("xla") is None
    on_cpu = jax.default_backend() == "cpu"
    # the loop emitters where this jaxlib has them (0.10), else XLA's defaults and chunks (tests/test_chunks.py)
    emitters = on_cpu and codegen.loop_emitters()
    assert codegen.compiler_options("reproducible") == ({"xla_cpu_use_fusion_emitters": False} if emitters else None)
    assert codegen.in_fixed_chunks("reproducible", "reference") == (on_cpu and not emitters)
    # the component form keeps the fusion emitters and gets its reproducibility from rows of one width
    assert codegen.compiler_options("reproducible", "components") is None
    assert codegen.in_fixed_rows("reproducible", "components") == on_cpu
    assert not codegen.in_fixed_rows("xla", "components")


def test_an_option_this_xla_does_not_know_falls_back_silently(monkeypatch):
    # as the loop emitters' option under jaxlib 0.11 and later, where the chunks are the supported path
    monkeypatch.setattr(codegen, "REPRODUCIBLE_CPU", {"xla_cpu_no_such_option_for_smojax": True})
    codegen._cpu_accepts.cache_clear()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert codegen.compiler_options("reproducible") is None
            assert not codegen.loop_emitters()
            assert float(codegen.jit(lambda x: 2.0 * x)(1.5)) == 3.0
    finally:
        codegen._cpu_accepts.cache_clear()


def test_an_option_xla_fails_on_otherwise_falls_back_with_a_warning(monkeypatch):
    # an option XLA knows but cannot compile with: the fallback is taken, and what XLA said quoted
    monkeypatch.setattr(codegen, "REPRODUCIBLE_CPU", {"xla_cpu_enable_fast_min_max": "not a bool"})
    codegen._cpu_accepts.cache_clear()
    try:
        with pytest.warns(UserWarning, match="does not accept"):
            assert codegen.compiler_options("reproducible") is None
    finally:
        codegen._cpu_accepts.cache_clear()


@pytest.mark.parametrize("engine, cfg", [
    ("reference", {}),
    ("components", {}),  # in rows (smojax.engine.rows); on one axis 25 metric values differed here
    pytest.param("components", dict(integrator="rk4"), marks=pytest.mark.slow),  # ~20 s of compiling: slow
])
def test_a_setting_gives_the_same_bits_wherever_it_sits_in_its_batch(engine, cfg):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    from batch_places import s1_grid  # the grid benchmarks/batch_places.py measures

    pb, c = s1_grid()
    fn = smojax.compile(dataclasses.replace(c, engine=engine, **cfg), batched=True)
    ref = jax.tree_util.tree_map(np.asarray, fn(pb).metrics)
    for seed in range(3):
        perm = np.random.default_rng(seed).permutation(len(pb.init.q0))
        got = jax.tree_util.tree_map(np.asarray, fn(jax.tree_util.tree_map(lambda x: x[perm], pb)).metrics)
        for k in ref._fields:
            np.testing.assert_array_equal(getattr(got, k), getattr(ref, k)[perm],
                                          err_msg=f"{engine} {cfg}: {k}, permutation {seed}")
