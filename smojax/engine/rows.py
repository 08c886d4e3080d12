"""The component form's batch laid out in rows of one width (:func:`in_rows`).

In the component form a setting's last bits depended on its *place* in a one-axis batch
(docs/performance.md, "A setting's place in its batch"): XLA's CPU kernels loop over the
batch axis, LLVM vectorises each loop and leaves its last elements to a remainder loop, and a
sum of two products becomes a fused multiply-add one way in the vectorised body and the other
way in the remainder. Which settings landed in a remainder depended on the batch size, on
where XLA split a loop for its threads, and so on the chunk size and the device count.

Laid out as ``(rows, width)`` with :data:`WIDTH` = 64 places per row, a multiple of every
vector width of XLA's CPU code, every kernel loops over whole
rows and leaves no remainder: every setting is computed by the vectorised body whatever the
batch size, its place and the device count. The width is the same for every batch: with
XLA's fusion emitters, which the component form's programs are compiled with
(:mod:`smojax.engine.codegen`), the code generated for a row depends on its width (measured:
S1's 24-setting grid gave other bits in rows of 16 than of 32 places, and the same bits in
rows of 64 for batches of 8 to 8192 settings and any permutation; docs/performance.md, "Rows
of one width"). Rows used to carry a spare 65th place, a copy of a setting whose result was
dropped, for XLA's loop emitters, which left the last one to four elements of every loop to a
remainder whatever the length; under the fusion emitters rows of 64 give the same bits as
rows of 65 (docs/performance.md, "Rows without spare places"), so the batch has none: 1/65 less
work, and a float32 batch of up to 128 settings keeps its arrays within 512 bytes, the size up
to which XLA's CPU runtime runs a loop body's kernels one after another without its dataflow
bookkeeping ("The loop body's kernels at small batches"; a float64 batch of up to 64).

XLA splits a kernel's loop for its threads into ``min(CPUs, cost / 1e5)`` parts (its cost
model: flops, transcendentals and bytes, about 150-780 per setting for the component step's
costliest kernels, the most with the AFC baseline), over the outermost axis alone while that
axis has as many entries as parts, over a row too otherwise. Rows of 64 settings give ``B / 64`` rows, as
many as parts for any number of CPUs while no kernel costs more than ``1e5 / 64`` (about
1560) per setting. A batch is padded to whole rows with copies of its last setting.

A large batch runs as tiles of rows, one tile's whole run after another (``lax.map`` over
the tiles; :func:`tile_shape`): the component step writes ~300 buffers per step, and at 8192
settings they outgrow the caches (on one core, joint SMOBC ran at 1.82e6 setting-steps/s at
B = 1024 and 1.51e6 at 8192; docs/performance.md, "Large batches in tiles"). A tile holds
about :data:`TILE_ROWS` = 32 rows of float64 per thread that XLA splits its kernels over
(:func:`in_rows`); a batch of up to 48 such rows is one pass. A tile's rows (and a one-pass
batch's) are never a number whose arrays are a multiple of 4096 bytes (:func:`spread`: 8, 16,
24, ... rows of float64 would put every operand of a kernel in one L1 cache set; such a batch
runs one padded row more). A row's bits do not depend on the number of rows beside it, so the
tiles and the padded rows give the same bits as one pass.

Under jaxlib 0.12 and later, XLA generates a kernel over one row, ``(1, 64)``, otherwise than
over two rows or more, and the bits of a one-row batch differ from those of the same settings
among more (docs/performance.md, "JAX 0.11 and 0.12"). There every batch and tile holds at
least :data:`MIN_ROWS` = 2 rows (a batch of up to 64 settings runs a padded second row), which
restores the guarantee at twice the work for such batches; under earlier jaxlibs one row gives
the bits of many and :data:`MIN_ROWS` is 1.

Applies to the component form with ``codegen = "reproducible"`` on a CPU
(:func:`applies`); the reference form's bits do not depend on places (its pairs sit in the
minor axes), and off the CPU or with ``codegen = "xla"`` no bit-for-bit claim is made.
"""

from __future__ import annotations

import contextvars
import functools
from typing import Callable

import jax
import jax.numpy as jnp

from smojax.engine import axes, codegen, runtime

WIDTH = 64  # real places per row, every row of every batch (a multiple of every vector width of XLA's CPU code)
TILE_ROWS = 32  # rows per tile (2048 settings) that a large batch is run in, one tile after another
_TILE_RANGE = (24, 40)  # the rows per tile allowed around TILE_ROWS, to pad as few rows as possible
_ONE_TILE = 48  # up to this many rows (3072 settings), a batch is one tile
_WAY_BYTES = 4096  # one way of a 32 KiB, 8-way L1 data cache (64 sets of 64-byte lines): arrays of a multiple collide
_KERNEL_ROWS = contextvars.ContextVar("smojax_rows_per_kernel", default=None)
MIN_ROWS = 2 if runtime.jaxlib_version() >= (0, 12) else 1  # rows a batch or tile holds at least (see above)


def rows_per_kernel() -> int | None:
    """The rows that each kernel of the batch being traced by :func:`in_rows` loops over (a
    tile's rows), or ``None`` outside such a trace. The component step reads it to choose its
    kernels by batch size (:mod:`smojax.engine.components`)."""
    return _KERNEL_ROWS.get()


def applies(engine: str, codegen_mode: str) -> bool:
    """Whether the programs of ``engine`` with ``codegen_mode`` run their batches in rows."""
    return codegen.in_fixed_rows(codegen_mode, engine)


def row_shape(size: int) -> tuple[int, int]:
    """``(rows, width)`` for a batch of ``size`` settings: ``ceil(size / WIDTH)`` rows of
    :data:`WIDTH` real places (the last padded).

    Raises:
      ValueError: for an empty batch.
    """
    if size < 1:
        raise ValueError(f"row_shape: got a batch of {size} settings; allowed: 1 or more")
    return -(-size // WIDTH), WIDTH


def spread(rows: int, float_bytes: int = 8) -> bool:
    """Whether arrays of ``rows`` rows of floats of ``float_bytes`` bytes lie spread over the
    CPU's L1 cache sets: their size in bytes is not a multiple of 4096, one way of the cache.

    A kernel of the step streams its dozens of operands in lockstep, element by element. XLA's
    buffers of one size lie one after another, so where that size is a multiple of 4096 bytes
    every operand's element ``k`` falls in the same cache set, which holds 8 lines: the loads
    evict each other (S1 on one core, 64-wide rows of float64: 0.70-0.77 us per setting-step at
    8, 16, 32 and 40 rows, 0.44-0.48 at 9, 17, 31, 33, 34 and 38; docs/performance.md, "Rows
    without spare places").
    """
    return (rows * WIDTH * float_bytes) % _WAY_BYTES != 0


def tile_shape(rows: int, scale: int = 1, float_bytes: int = 8) -> tuple[int, int]:
    """``(tiles, rows per tile)`` for a batch of ``rows`` rows.

    Up to ``48 * scale`` rows, one tile, of one padded row more where the rows' arrays would
    not be :func:`spread`. Above, tiles of ``24 * scale`` to ``40 * scale`` rows whose arrays are
    spread (about ``TILE_ROWS * scale``), all of one size: the size that pads the fewest rows,
    then the one closest to ``TILE_ROWS * scale``. No tile holds fewer than :data:`MIN_ROWS`.

    Args:
      rows: rows of the batch (:func:`row_shape`).
      scale: how many times :data:`TILE_ROWS` a tile holds (:func:`in_rows`: the threads that
        share a tile's kernels, times 8 bytes over the batch's float size).
      float_bytes: the size of the batch's floats (8 for float64, 4 for float32).
    """
    rows = max(rows, MIN_ROWS)
    if rows <= _ONE_TILE * scale:
        return 1, rows if spread(rows, float_bytes) else rows + 1
    lo, hi = (max(r * scale, MIN_ROWS) for r in _TILE_RANGE)
    sizes = [per for per in range(lo, hi + 1) if spread(per, float_bytes)]
    return min(((-(-rows // per), per) for per in sizes),
               key=lambda t: (t[0] * t[1] - rows, abs(t[1] - TILE_ROWS * scale)))


def _to_rows(x, size: int, rows: int, width: int):
    """``(size, ...)`` -> ``(rows, width, ...)``: padded with copies of the last setting."""
    fill = rows * width - size
    if fill:
        x = jnp.concatenate([x, jnp.broadcast_to(x[-1:], (fill,) + x.shape[1:])])
    return x.reshape((rows, width) + x.shape[1:])


def _from_rows(y, size: int):
    """``(rows, width, ...)`` -> ``(size, ...)``: the padding dropped."""
    return y.reshape((-1,) + y.shape[2:])[:size]


def in_rows(fn: Callable, threads: int = 1, float_bytes: int = 8, in_axes: tuple | None = None) -> Callable:
    """``fn`` (one setting's function) as a function of batches laid out in rows.

    Args:
      fn: a function of one setting's arguments (every leaf unbatched).
      threads: the CPU threads that XLA may split one of the batch's kernels over (the
        cores per device it runs on).
      float_bytes: the size of the run's floats (8 for float64, 4 for float32). A tile holds
        ``threads * 8 / float_bytes`` times :data:`TILE_ROWS` rows, so that each thread's
        share of it stays about 32 rows of float64 in bytes (measured: docs/performance.md,
        "Large batches in tiles").
      in_axes: one entry per argument, as :func:`jax.vmap` takes it: ``0`` (every leaf
        batched), ``None`` (shared by every setting) or an axes specification of the argument
        (:mod:`smojax.engine.axes`). Default: every leaf of every argument batched.

    Returns:
      ``g(*args)``: every batched leaf carries a leading batch axis of one size B;
      ``g`` runs ``vmap(vmap(fn))`` on them in ``(rows, width)`` (:func:`row_shape`), a
      large batch in tiles of rows one after another (:func:`tile_shape`), the shared leaves
      as they are, and returns its outputs with a leading axis of B again, equal to
      ``vmap(fn)(*args)`` up to rounding, and bit for bit the same for every place, batch size
      and device count.
    """
    scale = max(1, int(threads)) * max(1, 8 // int(float_bytes))

    @functools.wraps(fn)
    def batched(*args):
        leaves, treedef, marks, per, shared = axes.split_args(args, in_axes)

        def one(p_leaves, s_leaves):
            it_p, it_s = iter(p_leaves), iter(s_leaves)
            return fn(*jax.tree_util.tree_unflatten(treedef, [next(it_p) if b else next(it_s) for b in marks]))

        mapped = jax.vmap(jax.vmap(one, in_axes=(0, None)), in_axes=(0, None))
        size = per[0].shape[0]
        rows, width = row_shape(size)
        n, k = tile_shape(rows, scale, float_bytes)
        laid = [_to_rows(x, size, n * k, width) for x in per]
        token = _KERNEL_ROWS.set(k)
        try:
            if n == 1:
                out = mapped(laid, shared)
            else:
                tiled = [x.reshape((n, k) + x.shape[1:]) for x in laid]
                out = jax.lax.map(lambda a: mapped(a, shared), tiled)
                out = jax.tree_util.tree_map(lambda y: y.reshape((n * k,) + y.shape[2:]), out)
        finally:
            _KERNEL_ROWS.reset(token)
        return jax.tree_util.tree_map(lambda y: _from_rows(y, size), out)

    return batched
