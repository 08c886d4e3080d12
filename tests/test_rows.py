"""The component form's batches in rows (``smojax.engine.rows``): shapes, equality with ``vmap``,
and a setting's bits the same in every place of a padded batch."""

from __future__ import annotations

import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import smojax
from smojax.engine import rows


@pytest.mark.parametrize("size", [1, 2, 15, 16, 17, 63, 64, 65, 129, 200, 1000, 8192, 10_001])
def test_row_shape_is_one_width_for_every_batch_in_the_fewest_rows(size):
    n, width = rows.row_shape(size)
    assert width == rows.WIDTH == 64  # one width: the fusion emitters' code for a row depends on it
    assert n == -(-size // rows.WIDTH)  # a row per WIDTH settings: XLA splits loops over rows
    assert n * width >= size > (n - 1) * width


def test_row_shape_rejects_an_empty_batch():
    with pytest.raises(ValueError, match=r"row_shape: got a batch of 0 settings; allowed: 1 or more"):
        rows.row_shape(0)


def test_rows_apply_to_the_component_form_with_reproducible_code_only():
    assert rows.applies("components", "reproducible") == (jax.default_backend() == "cpu")
    assert not rows.applies("components", "xla")
    assert not rows.applies("reference", "reproducible")
    with pytest.raises(ValueError, match="allowed: reference, components"):
        rows.applies("pairs", "reproducible")


def _one(x, k, flag):
    """A setting's function with float, int and bool leaves, and an output tree with a None."""
    return {"y": jnp.sin(x) * k.astype(x.dtype), "n": k + 1, "f": ~flag, "none": None, "pair": (x[0] - x[1], k * 2)}


@pytest.mark.parametrize("size", [1, 5, 64, 67, 130])
def test_in_rows_equals_vmap(size):
    rng = np.random.default_rng(size)
    x = rng.normal(size=(size, 2))
    k = rng.integers(-5, 5, size=size)
    flag = rng.random(size) < 0.5
    got = rows.in_rows(_one)(x, k, flag)
    want = jax.vmap(_one)(x, k, flag)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-15, atol=0)


def test_one_setting_gives_the_same_bits_in_every_place_of_a_padded_batch():
    """Setting 19 of benchmarks/batch_places.py's grid, whose bits on one axis differed in the last
    one to four places of a batch, copied into all 67 places (two rows, the last one padded)."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    from batch_places import s1_grid

    pb, c = s1_grid()
    c = dataclasses.replace(c, engine="components")
    out = smojax.compile(c, batched=True)(jax.tree_util.tree_map(lambda x: x[np.full(67, 19)], pb))
    for name in out.metrics._fields:
        v = np.asarray(getattr(out.metrics, name))
        assert np.array_equal(v, np.broadcast_to(v[:1], v.shape), equal_nan=True), name
    assert np.all(np.asarray(out.status) == np.asarray(out.status)[0])


@pytest.mark.parametrize("n_rows", [1, 40, 48, 49, 64, 100, 128, 157, 1563])
def test_tile_shape_covers_the_rows_in_equal_tiles_of_bounded_size(n_rows):
    n, per = rows.tile_shape(n_rows)
    assert n * per >= n_rows > (n - 1) * per  # every row in a tile, no tile only padding
    assert rows.spread(per)
    if n_rows <= 48:  # a small batch is one pass, one row longer where its arrays would collide
        m = max(n_rows, rows.MIN_ROWS)  # and two rows at the least under jaxlib 0.12
        assert (n, per) == (1, m if rows.spread(m) else m + 1)
    else:
        assert 24 <= per <= 40
        best = min(-(-n_rows // q) * q for q in range(24, 41) if rows.spread(q))
        assert n * per == best  # the fewest padded rows any allowed size gives
    assert rows.tile_shape(128) == (5, 26)  # not 4 x 32: 32 rows of float64 are 4 x 4096 bytes


def test_rows_whose_arrays_are_multiples_of_4096_bytes_are_not_spread():
    assert [r for r in range(1, 49) if not rows.spread(r)] == [8, 16, 24, 32, 40, 48]  # float64: 512 bytes a row
    assert [r for r in range(1, 49) if not rows.spread(r, 4)] == [16, 32, 48]  # float32: 256
    assert rows.tile_shape(8) == (1, 9) and rows.tile_shape(16, 1, 4) == (1, 17) and rows.tile_shape(8, 1, 4) == (1, 8)


def test_tiles_grow_with_the_threads_and_for_narrower_floats(monkeypatch):
    assert rows.tile_shape(128, 2) == (2, 65) and rows.tile_shape(95, 2) == (1, 95) and rows.tile_shape(96, 2) == (1, 97)
    seen = []  # the scale in_rows asks tile_shape for
    tile_shape = rows.tile_shape
    monkeypatch.setattr(rows, "tile_shape",
                        lambda n, scale=1, float_bytes=8: seen.append((scale, float_bytes)) or tile_shape(n, scale, float_bytes))
    k, flag = np.arange(3), np.ones(3, bool)
    x = np.ones((3, 2))
    rows.in_rows(_one, threads=3)(x, k, flag)
    rows.in_rows(_one, threads=3, float_bytes=4)(x, k, flag)
    rows.in_rows(_one, float_bytes=4)(x, k, flag)
    assert seen == [(3, 8), (6, 4), (2, 4)]  # a thread's share of a tile holds about the same bytes


def test_in_rows_in_tiles_equals_one_pass(monkeypatch):
    rng = np.random.default_rng(7)
    size = 5 * rows.WIDTH + 3  # six rows
    x = rng.normal(size=(size, 2))
    k = rng.integers(-5, 5, size=size)
    flag = rng.random(size) < 0.5
    one = rows.in_rows(_one)(x, k, flag)
    monkeypatch.setattr(rows, "_ONE_TILE", 2)
    monkeypatch.setattr(rows, "_TILE_RANGE", (4, 4))
    monkeypatch.setattr(rows, "TILE_ROWS", 4)
    assert rows.tile_shape(6) == (2, 4)  # two tiles, two padded rows
    tiled = rows.in_rows(_one)(x, k, flag)
    for g, w in zip(jax.tree_util.tree_leaves(tiled), jax.tree_util.tree_leaves(one)):
        assert g.shape == w.shape and g.dtype == w.dtype
        assert np.array_equal(np.asarray(g), np.asarray(w))


@pytest.fixture(scope="module")
def s1_rows():
    """S1 in the component form (float64, 0.05 s) over three rows (six under jaxlib 0.12), its
    two gains spread, run in one pass; and the compiled batched program, whose own cache keeps
    the programs of the smaller batches the tests run after it (the tests that patch the rows
    clear smojax's cache of programs, not this function's)."""
    from smojax.engine import simulate

    pb, c = _spread_s1((3 * rows.MIN_ROWS - 1) * rows.WIDTH + 5, "float64")
    simulate._cached.cache_clear()  # no program built under another test's patched rows
    fn = smojax.compile(c, batched=True)
    return pb, c, fn, jax.tree_util.tree_leaves(fn(pb))


def test_a_run_in_tiles_gives_the_bits_of_one_pass(monkeypatch, s1_rows):
    """The component form's batch of three rows, as one pass and as three tiles of one row
    (under jaxlib 0.12, where a tile holds two rows at the least, six rows and tiles of two)."""
    m = rows.MIN_ROWS
    pb, c, _, one = s1_rows  # a different setting in every place
    assert rows.tile_shape(3 * m) == (1, 3 * m)  # the fixture's batch: one pass
    monkeypatch.setattr(smojax.engine.runtime, "available_cores", lambda: 1)  # tiles of TILE_ROWS rows
    monkeypatch.setattr(rows, "_ONE_TILE", m)
    monkeypatch.setattr(rows, "_TILE_RANGE", (m, m))
    monkeypatch.setattr(rows, "TILE_ROWS", m)
    assert rows.tile_shape(3 * m) == (3, m)
    smojax.engine.simulate._cached.cache_clear()  # the programs above were built in one pass
    try:
        tiled = smojax.simulate_batch(pb, c)
    finally:
        smojax.engine.simulate._cached.cache_clear()
    for a, b in zip(jax.tree_util.tree_leaves(tiled), one, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def test_a_batch_gets_tiles_for_the_cores_each_device_has_and_its_float_size(monkeypatch):
    from smojax.engine import simulate

    got = []
    monkeypatch.setattr(smojax.engine.runtime, "available_cores", lambda: 8)
    monkeypatch.setattr(rows, "in_rows", lambda fn, threads=1, float_bytes=8, in_axes=None: got.append((threads, float_bytes)))
    c = smojax.SimConfig(engine="components", dtype="float32")
    simulate._batch(_one, c)
    simulate._batch(_one, c, devices=("d0", "d1"))
    simulate._batch(_one, dataclasses.replace(c, dtype="float64"), devices=tuple(range(16)))
    assert got == [(8, 4), (4, 4), (1, 8)]


def test_the_rows_per_kernel_are_known_while_the_batch_is_traced(monkeypatch):
    seen = []

    def fn(x):
        seen.append(rows.rows_per_kernel())
        return x * 2.0

    assert rows.rows_per_kernel() is None
    rows.in_rows(fn)(jnp.ones(3 * rows.WIDTH))
    monkeypatch.setattr(rows, "_ONE_TILE", 1)
    monkeypatch.setattr(rows, "_TILE_RANGE", (1, 1))
    monkeypatch.setattr(rows, "TILE_ROWS", 1)
    rows.in_rows(fn)(jnp.ones(3 * rows.WIDTH + 1))  # four tiles of one row (two of two under jaxlib 0.12)
    assert seen == [3, rows.MIN_ROWS] and rows.rows_per_kernel() is None


def test_held_logarithms_keep_every_bit(monkeypatch):
    """The component step evaluates each power's float64 logarithm in a kernel of its own (a
    conditional) from ``HELD_LOGS_ROWS`` rows per kernel. Held or not, every result has the same
    bits, so the batch size at which the step switches never shows in a setting's bits."""
    from smojax.engine import components, simulate

    p, c = smojax.scenario("s1", horizon=0.03, dt=1e-3, engine="components")
    rng = np.random.default_rng(4)
    pb = smojax.broadcast_params(p, 5)
    pb = pb._replace(init=pb.init._replace(q0=pb.init.q0 + 0.05 * rng.normal(size=pb.init.q0.shape)))
    out, conds = {}, {}
    for name, from_rows in (("held", 1), ("not held", 10**9)):
        monkeypatch.setattr(components, "HELD_LOGS_ROWS", from_rows)
        simulate._cached.cache_clear()
        fn = smojax.compile(c, batched=True)
        conds[name] = fn.lower(pb).compile().as_text().count(" conditional(")
        out[name] = fn(pb)
    simulate._cached.cache_clear()
    assert conds["held"] > conds["not held"] + 8, conds  # S1's step has more than eight powers
    for a, b in zip(jax.tree_util.tree_leaves(out["held"]), jax.tree_util.tree_leaves(out["not held"]), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    assert len({float(x) for x in out["held"].metrics.eps_final_mm}) == 5


def test_rows_are_laid_out_without_spare_places():
    x = jnp.arange(130.0)
    assert rows.row_shape(130) == (3, rows.WIDTH)
    laid = rows._to_rows(x, 130, 3, rows.WIDTH)
    assert laid.shape == (3, rows.WIDTH)
    np.testing.assert_array_equal(np.asarray(laid[2, 130 - 128:]), np.full(rows.WIDTH - 2, 129.0))  # padding: the last setting
    np.testing.assert_array_equal(np.asarray(rows._from_rows(laid, 130)), np.asarray(x))
    assert rows._to_rows(x[:10], 10, 1, rows.WIDTH).shape == (1, rows.WIDTH)


def _spread_s1(n: int, dtype: str, horizon: float = 0.05):
    """S1 in the component form with ``task.k4c``, ``task.k5`` spread over ``n`` settings."""
    p, c = smojax.scenario("s1", horizon=horizon, dt=1e-3, engine="components", dtype=dtype)
    rng = np.random.default_rng(11)
    pb = smojax.broadcast_params(p, n)
    for leaf in ("task.k4c", "task.k5"):
        x = np.asarray(smojax.get_leaf(pb, leaf))
        pb = smojax.set_leaf(pb, leaf, jnp.asarray(x * rng.uniform(0.5, 1.5, x.shape)))
    return pb, c


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_a_batch_of_one_row_gives_the_bits_of_a_batch_of_many(dtype, s1_rows):
    """133 settings run in three rows; 64 and 24 of them, in another order, in one row: every
    result the same bits."""
    from smojax.engine import simulate

    if dtype == "float64":
        pb, c, fn, many = s1_rows
    else:
        pb, c = _spread_s1(len(s1_rows[0].init.q0), dtype)
        simulate._cached.cache_clear()
        fn = smojax.compile(c, batched=True)
        many = jax.tree_util.tree_leaves(fn(pb))
    for idx in (np.arange(129, 65, -1), np.arange(0, 130, 5)[:24]):
        one = jax.tree_util.tree_leaves(fn(jax.tree_util.tree_map(lambda x: x[idx], pb)))
        for a, b in zip(one, many, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b)[idx], equal_nan=True)


def _loop_arrays(hlo: str) -> dict:
    """Every array shape in the compiled text's time loop (its body and the conditionals and
    loops inside it), with its size in bytes."""
    import re

    comps, cur = {}, None
    for line in hlo.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            cur = re.match(r"^(?:ENTRY )?%?([\w.\-]+)", line).group(1)
            comps[cur] = []
        elif cur:
            comps[cur].append(line)
    size = {"f64": 8, "s64": 8, "u64": 8, "f32": 4, "s32": 4, "u32": 4, "pred": 1, "u8": 1, "s8": 1}
    found, todo, done = {}, [], set()
    for lines in comps.values():
        todo += [m.group(1) for ln in lines if " while(" in ln for m in [re.search(r"body=%?([\w.\-]+)", ln)]]
    while todo:
        name = todo.pop()
        if name in done:
            continue
        done.add(name)
        for ln in comps[name]:
            for m in re.finditer(r"\b(f64|f32|s64|u64|s32|u32|pred|u8|s8)\[([\d,]*)\]", ln.split(" metadata=")[0]):
                found[m.group(0)] = size[m.group(1)] * int(np.prod([int(d) for d in m.group(2).split(",") if d]))
            for key in ("body", "condition", "branch_computations", "true_computation", "false_computation"):
                for m in re.finditer(key + r"=\{?([^}\s]*)", ln):
                    todo += [b.strip().lstrip("%") for b in m.group(1).rstrip(",").split(",") if b.strip()]
    return found


@pytest.mark.parametrize("n, dtype, row", [(64, "float64", "f64[1,64]"), (128, "float32", "f32[2,64]")])
def test_the_loop_of_a_small_batch_holds_no_array_over_512_bytes(n, dtype, row):
    """64 settings in float64 (one row), 128 in float32 (two), two (2,)-shaped leaves swept: the
    time loop's arrays are the components of the batch's rows (512 bytes), within the size up
    to which XLA's CPU runtime runs a loop body's kernels one after another
    (smojax.engine._parts; rows without spare places, smojax.engine.rows). 300 steps: an array
    of the step indices read in the loop would be 1200 bytes (the index is carried instead:
    simulate._scan_steps)."""
    from smojax.engine import simulate

    width = 8 if dtype == "float64" else 4
    if rows.MIN_ROWS * rows.WIDTH * width > 512:
        pytest.skip(f"under this jaxlib a batch runs {rows.MIN_ROWS} rows at the least (rows.MIN_ROWS): "
                    f"{rows.MIN_ROWS * rows.WIDTH * width} bytes per array")
    pb, c = _spread_s1(n, dtype, horizon=0.3)
    simulate._cached.cache_clear()
    shapes = _loop_arrays(smojax.compile(c, batched=True).lower(pb).compile().as_text())
    assert row in shapes
    big = {s: b for s, b in shapes.items() if b > 512}
    assert not big, big


def test_a_batch_of_eight_rows_runs_in_nine(s1_rows):
    """512 settings in float64: eight rows' arrays would be 4096 bytes each, so the loop runs
    nine rows (rows.spread), and a setting's results are those of a batch of one row (the
    program of 64 settings that the one-row test compiles)."""
    pb, c = _spread_s1(512, "float64")
    fn = s1_rows[2]
    assert c == s1_rows[1]
    shapes = _loop_arrays(fn.lower(pb).compile().as_text())
    assert "f64[9,64]" in shapes and "f64[8,64]" not in shapes
    idx = np.arange(3, 512, 8)  # 64 of them, one row
    many = jax.tree_util.tree_leaves(fn(pb))
    one = jax.tree_util.tree_leaves(fn(jax.tree_util.tree_map(lambda x: x[idx], pb)))
    for a, b in zip(one, many, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)[idx], equal_nan=True)
