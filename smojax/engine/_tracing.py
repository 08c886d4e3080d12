"""Tracing a function once and evaluating the traced program again (:func:`traced_once`).

Where the engine needs a function's output types before it runs the function inside a loop
or a conditional (an initial value of the right shape, a never-taken zero branch),
``jax.eval_shape`` followed by the call traces the function's Python twice; for the step or
the vector field that is as much work as the first trace (docs/performance.md, "Building a
program"). :func:`traced_once` traces it once and hands back a function that binds the
traced operations again, in the same order, so the compiled program is the same;
:func:`zeros_of` builds the initial value from the output types it returns.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp


def traced_once(fn: Callable, *args) -> tuple[Callable, Any]:
    """``fn`` traced once on the types of ``args``.

    Args:
      fn: a function of array PyTrees.
      *args: arguments (arrays or tracers) whose types ``fn`` is traced on.

    Returns:
      ``(g, shapes)``: ``g(*args2)``, for arguments of the same structure and types, evaluates
      the traced jaxpr (without running ``fn``'s Python again) and returns what ``fn(*args2)``
      would; ``shapes`` is ``fn``'s output as ``jax.ShapeDtypeStruct`` leaves.
    """
    closed, shapes = jax.make_jaxpr(fn, return_shape=True)(*args)
    out_tree = jax.tree_util.tree_structure(shapes)

    def g(*args2):
        outs = jax.core.eval_jaxpr(closed.jaxpr, closed.consts, *jax.tree_util.tree_leaves(args2))
        return jax.tree_util.tree_unflatten(out_tree, outs)

    return g, shapes


def zeros_of(shapes):
    """Zeros of the shapes and dtypes of a PyTree of ``jax.ShapeDtypeStruct`` leaves."""
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
