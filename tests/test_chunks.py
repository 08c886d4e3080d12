"""The default engine's batches in chunks (``smojax.engine.chunks``): shapes, equality with
``vmap``, and a setting's bits the same in every batch size where XLA has no loop emitters.

Under a jaxlib with the loop emitters (0.10) the chunks are off by default; these tests switch
them on (``codegen.in_fixed_chunks``), so that the path a later jaxlib takes is the one tested.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import smojax
from smojax.engine import chunks, codegen, simulate


@pytest.mark.parametrize("size, n", [(1, 1), (15, 1), (16, 1), (17, 2), (257, 17)])
def test_a_batch_runs_in_whole_chunks_of_one_size(size, n):
    assert chunks.WIDTH == 16
    assert chunks.n_chunks(size) == n


def test_an_empty_batch_is_refused():
    with pytest.raises(ValueError, match=r"n_chunks: got a batch of 0 settings; allowed: 1 or more"):
        chunks.n_chunks(0)


def _one(x, k, flag, s):
    """One setting's function with float, int and bool leaves, a shared argument, and an
    output tree with a None."""
    return {"y": jnp.sin(x) * k.astype(x.dtype) + s, "n": k + 1, "f": ~flag, "none": None, "pair": (x[0] - x[1], k * 2)}


@pytest.mark.parametrize("size", [1, 5, 16, 17, 40])
def test_in_chunks_equals_vmap(size):
    rng = np.random.default_rng(size)
    x = rng.normal(size=(size, 2))
    k = rng.integers(-5, 5, size=size)
    flag = rng.random(size) < 0.5
    s = jnp.asarray(0.25)
    got = chunks.in_chunks(_one, in_axes=(0, 0, 0, None))(x, k, flag, s)
    want = jax.vmap(_one, in_axes=(0, 0, 0, None))(x, k, flag, s)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-15, atol=0)
    # a shared leaf is repeated for every setting: the bits of the batch that repeats it
    rep = chunks.in_chunks(_one)(x, k, flag, jnp.full(size, s))
    for g, r in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(rep)):
        assert np.array_equal(np.asarray(g), np.asarray(r))


def test_chunks_are_used_exactly_where_the_loop_emitters_are_missing():
    on_cpu = jax.default_backend() == "cpu"
    assert codegen.in_fixed_chunks("reproducible", "reference") == (on_cpu and not codegen.loop_emitters())
    assert not codegen.in_fixed_chunks("xla", "reference")
    assert not codegen.in_fixed_chunks("reproducible", "components")  # rows instead (smojax.engine.rows)
    with pytest.raises(ValueError, match="allowed: reference, components"):
        codegen.in_fixed_chunks("reproducible", "pairs")


def _setting0(batch: int, **cfg):
    """The task-space setting 0's results (every leaf) when it runs among ``batch`` different
    settings (tests/test_codegen.py's check, in chunks)."""
    p, c = smojax.scenario("task")
    c = dataclasses.replace(c, horizon=0.5, **cfg)
    pb = simulate.broadcast_params(p, batch)
    scale = 1.0 + 0.01 * jnp.arange(batch, dtype=jnp.float64)[:, None, None] / batch
    pb = pb._replace(init=pb.init._replace(q0=pb.init.q0 * scale))
    return [np.asarray(x)[0] for x in jax.tree_util.tree_leaves(simulate.simulate_batch(pb, c))]


def _same(a, b) -> bool:
    return all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))


def test_a_setting_in_chunks_gives_the_same_bits_in_every_batch_size(monkeypatch):
    """Batches of 1, 3 (one chunk) and 17 (two, the second padded) settings: setting 0 the same
    bits. Under the loop emitters (jaxlib 0.10) the chunks also change no bit of the same batch
    run as one ``vmap``."""
    plain = _setting0(3) if codegen.loop_emitters() else None
    monkeypatch.setattr(codegen, "in_fixed_chunks", lambda c, e: c == "reproducible" and e == "reference")
    simulate._cached.cache_clear()
    try:
        runs = [_setting0(b) for b in (1, 3, 17)]
    finally:
        simulate._cached.cache_clear()
    assert _same(runs[0], runs[1]) and _same(runs[0], runs[2])
    if plain is not None:
        assert _same(plain, runs[1])
