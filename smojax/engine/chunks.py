"""The default engine's batches in chunks of one fixed size, where XLA has no loop emitters.

With ``codegen = "reproducible"`` the default engine (pair arrays) gets its batch-size
independence from XLA's element-wise loop emitters (:mod:`smojax.engine.codegen`). jaxlib 0.11
retired them, and with XLA's fusion emitters the code generated for a batch depends on the
batch's size: one setting's last bits differed between batches of 1 and 3 (docs/performance.md,
"JAX 0.11 and 0.12"). Rows of one width (:mod:`smojax.engine.rows`) do not fix it for this
form, whose minor axes are its pairs, not the batch.

What does fix it is running every batch as a loop over chunks of :data:`WIDTH` settings, each
chunk one ``vmap``: every chunk of every batch is then the same compiled computation, over the
same shapes, so a setting's results do not depend on the batch's size, on the chunk it falls in
or on the number of devices. A batch is padded with copies of its last setting to a whole
number of chunks, and the padding dropped again.

The width is a trade (measured under jaxlib 0.12.1, one core, the joint workload, float64):
chunks of 16 settings run batches of 64 and 1024 at 0.95-0.97x the speed of one ``vmap`` and a
batch of two (what :func:`smojax.simulate` runs) at 0.2x; chunks of 64 at 0.98x and 0.04x; of 8,
0.61-0.63x and 0.36x. A run in time segments still differs from the same run in one call there
(the fusions of the two programs differ, and with them which multiply-adds are contracted), so a
sweep runs every chunk in segments on such a jaxlib (docs/performance.md, "A run in segments and
in one call, under 0.11 and 0.12").
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp

from smojax.engine import axes, rows  # rows: the same padded layout, (chunks, WIDTH, ...)

WIDTH = 16  # settings per chunk, in every batch


def n_chunks(size: int) -> int:
    """The chunks a batch of ``size`` settings runs in (the last one padded).

    Raises:
      ValueError: for an empty batch.
    """
    if size < 1:
        raise ValueError(f"n_chunks: got a batch of {size} settings; allowed: 1 or more")
    return -(-size // WIDTH)


def in_chunks(fn: Callable, in_axes: tuple | None = None) -> Callable:
    """``fn`` (one setting's function) as a function of batches run in chunks of :data:`WIDTH`.

    Args:
      fn: a function of one setting's arguments (every leaf unbatched).
      in_axes: one entry per argument, as :func:`jax.vmap` takes it: ``0`` (every leaf
        batched), ``None`` (shared by every setting) or an axes specification of the argument
        (:mod:`smojax.engine.axes`). Default: every leaf of every argument batched.

    Returns:
      ``g(*args)``: every batched leaf carries a leading batch axis of one size B; ``g`` runs
      ``vmap(fn)`` over each chunk in turn (``lax.map``), the shared leaves repeated for every
      setting (so a batch that shares leaves gives the bits of one that repeats them, and
      computes on them once per setting, not once per batch), and returns its outputs with a
      leading axis of B, equal to ``vmap(fn)(*args)`` up to rounding and bit for bit the same
      for every batch size, place and device count.
    """

    @functools.wraps(fn)
    def batched(*args):
        leaves, treedef, marks, per, shared = axes.split_args(args, in_axes)

        size = per[0].shape[0]
        n = n_chunks(size)
        # The shared leaves are repeated for every setting: computed on once for the batch, XLA
        # fused them otherwise in a batch of one chunk (no loop) than in a loop over several.
        it_p, it_s = iter(per), iter(shared)
        tiled = [rows._to_rows(next(it_p), size, n, WIDTH) if b
                 else jnp.broadcast_to(next(it_s), (n, WIDTH) + jnp.shape(x)) for x, b in zip(leaves, marks)]
        out = jax.lax.map(jax.vmap(lambda ls: fn(*jax.tree_util.tree_unflatten(treedef, ls))), tiled)
        return jax.tree_util.tree_map(lambda y: rows._from_rows(y, size), out)

    name = getattr(fn, "__name__", None) or getattr(getattr(fn, "func", None), "__name__", "batched")
    batched.__name__ = batched.__qualname__ = name  # a partial's name, as jax.vmap gives it
    return batched
