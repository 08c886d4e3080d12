"""Which parameter leaves of a batch vary per setting, and which all its settings share.

A sweep over two gains varies two leaves; the other ~150 leaves of :class:`Params` (the
robots, the uncertainty, the observers' gains, the human force, ...) are the same for every
setting. Given a batch axis, ``vmap`` computes everything that depends on them once per
setting and per step; unbatched (``in_axes=None`` for those leaves, as :func:`jax.vmap`
takes it), what depends on shared leaves alone (the disturbances' and the S1/S2 torque's
sines of ``t``, the derived dynamic parameters, products of gains) is computed once per step
for the whole batch. Measured on S1 in the component form (sweep_10k's step, one core,
B = 2560): 1.41x the setting-steps per second with ``task.k4c`` and ``task.k5`` batched and
the rest shared, against every leaf batched (``python benchmarks/step_costs.py --part
shared``; docs/performance.md, "Shared parameters, and the sweeps' engine").

The last bits of a setting's results depend on which leaves are shared (a shared value is
computed in scalar code, a batched one in the vector loop), not on the batch size, the
setting's place or the device count: a sweep shares the leaves none of its axes touch
(:func:`smojax.studies.plan.param_axes`), the same for every chunk, shard and device.

An axes specification is ``0`` (every leaf batched) or a pytree of the parameters' structure
whose every leaf is ``0`` (batched: a leading axis of the batch size) or ``None`` (shared:
one setting's shape), as :func:`batch_axes` builds from leaf names.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np


class Axes(NamedTuple):
    """A normalised (hashable) axes specification: the parameters' structure and, per leaf in
    flattening order, whether it is batched."""

    treedef: object
    batched: tuple


def _is_none(x) -> bool:
    return x is None


def normalise(in_axes) -> Axes | None:
    """``in_axes`` (``0``, an :class:`Axes` or a pytree of ``0``/``None``) as :class:`Axes`, or
    ``None`` when every leaf is batched.

    Raises:
      ValueError: for a leaf that is neither ``0`` nor ``None``, or no batched leaf at all.
    """
    if isinstance(in_axes, Axes):
        ax = in_axes
    elif isinstance(in_axes, int) and not isinstance(in_axes, bool):
        if in_axes != 0:
            raise ValueError(f"in_axes: got {in_axes!r}; allowed: 0 or a parameter pytree of 0 / None")
        return None
    elif in_axes is None:
        raise ValueError("in_axes: got None (every leaf shared); at least one leaf must carry the batch axis (0)")
    else:
        flat, treedef = jax.tree_util.tree_flatten_with_path(in_axes, is_leaf=_is_none)
        for path, a in flat:
            if a is not None and (isinstance(a, bool) or a != 0):
                raise ValueError(f"in_axes: leaf {jax.tree_util.keystr(path)}: got {a!r}; allowed: 0 (batched) or None (shared)")
        ax = Axes(treedef, tuple(a is not None for _, a in flat))
    if not any(ax.batched):
        raise ValueError("in_axes: every leaf is None (shared); at least one leaf must carry the batch axis (0)")
    return None if all(ax.batched) else ax


def tree(ax: Axes | None):
    """The ``vmap`` ``in_axes`` pytree of ``ax`` (``0`` when ``ax`` is ``None``)."""
    if ax is None:
        return 0
    return jax.tree_util.tree_unflatten(ax.treedef, [0 if b else None for b in ax.batched])


def flags(arg, spec) -> list[bool]:
    """Per leaf of ``arg``: whether it is batched under ``spec`` (``0``, ``None``, :class:`Axes`
    or a pytree of ``0``/``None`` of ``arg``'s structure).

    Raises:
      ValueError: if a pytree ``spec`` does not have ``arg``'s structure.
    """
    leaves, treedef = jax.tree_util.tree_flatten(arg)
    if spec is None or (isinstance(spec, int) and not isinstance(spec, bool)):
        return [spec is not None] * len(leaves)
    ax = spec if isinstance(spec, Axes) else normalise(spec)
    if ax is None:
        return [True] * len(leaves)
    if ax.treedef != treedef:
        raise ValueError(f"in_axes: its structure ({ax.treedef.num_leaves} leaves) is not the parameters' "
                         f"({treedef.num_leaves} leaves); build it with smojax.batch_axes(params, leaves)")
    return list(ax.batched)


def split_args(args: tuple, in_axes: tuple | None = None) -> tuple:
    """The leaves of a batched function's ``args``, split by ``in_axes`` (one entry per
    argument, as :func:`jax.vmap` takes it; default every leaf batched).

    Returns:
      ``(leaves, treedef, marks, batched, shared)``: every leaf of ``args`` and their tree,
      ``marks[i]`` whether leaf ``i`` is batched, and the batched and the shared leaves in order.
    """
    specs = in_axes if in_axes is not None else (0,) * len(args)
    leaves, treedef = jax.tree_util.tree_flatten(args)
    marks = [b for a, s in zip(args, specs) for b in flags(a, s)]
    return (leaves, treedef, marks, [x for x, b in zip(leaves, marks) if b],
            [x for x, b in zip(leaves, marks) if not b])


def batch_size(params, ax: Axes | None) -> int:
    """The leading size of the batched leaves of ``params`` under ``ax`` (``None``: every leaf batched).

    Raises:
      ValueError: if the batched leaves disagree, or one has no leading axis (the first such
        leaf named).
    """
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    marks = flags(params, 0 if ax is None else ax)
    size, first = None, None
    for (path, x), b in zip(flat, marks):
        if not b:
            continue
        shape = getattr(x, "shape", ())
        if not shape:
            raise ValueError(f"batch: leaf {jax.tree_util.keystr(path)} is batched (in_axes 0) but has no leading axis")
        if size is None:
            size, first = shape[0], jax.tree_util.keystr(path)
        elif shape[0] != size:
            raise ValueError(f"batch: leaf {jax.tree_util.keystr(path)} has {shape[0]} settings on its leading axis, "
                             f"{first} has {size}; batched leaves (in_axes 0) must agree")
    return int(size)


def batch_axes(params, leaves) -> object:
    """An ``in_axes`` pytree for ``params``: ``0`` at the named leaves, ``None`` elsewhere.

    Args:
      params: a :class:`~smojax.engine.params.Params` (its structure; values unused).
      leaves: leaf names, ``"group.leaf"`` as in sweep files (``"task.k4c"``, ``"init.q0"``).

    Raises:
      ValueError: for a name that is no leaf of ``params``.
    """
    from smojax.engine import paths

    marks = jax.tree_util.tree_map(lambda _: None, params)
    for name in leaves:
        try:
            paths.get_leaf(params, name)
        except (AttributeError, KeyError, ValueError) as e:
            raise ValueError(f"batch_axes: {name!r} is not a parameter leaf ({e})") from None
        marks = paths.set_leaf(marks, name, 0)
    return marks


def take_shared(batch, in_axes):
    """``batch`` (every leaf with the batch axis) with each leaf that ``in_axes`` shares (``None``)
    reduced to its first setting's value: the input of a program compiled with ``in_axes``.

    Raises:
      ValueError: if such a leaf differs between the settings (it is not shared; named).
    """
    ax = normalise(in_axes)
    if ax is None:
        return batch
    flat, treedef = jax.tree_util.tree_flatten_with_path(batch)
    out = []
    for (path, x), b in zip(flat, flags(batch, ax)):
        if not b:
            host = np.asarray(x)
            if not np.array_equal(host, np.broadcast_to(host[:1], host.shape), equal_nan=True):
                raise ValueError(f"batch: leaf {jax.tree_util.keystr(path)} is shared (in_axes None) "
                                 "but differs between settings")
            x = x[0]
        out.append(x)
    return jax.tree_util.tree_unflatten(treedef, out)
