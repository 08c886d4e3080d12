"""Leaf paths: ``"group.leaf"`` names of the array leaves of :class:`~smojax.engine.params.Params`.

A group is a field of ``Params`` (``robot``, ``unc``, ``smo`` ...) or a controller's gains
key in ``Params.gains`` (``joint``, ``task``, ``nac``, ``afc``, ``pd``, or a user
controller's key), so ``task.k4c`` is ``p.gains.task.k4c`` and ``smo.mu`` is ``p.smo.mu``.
Each leaf carries the rule its NamedTuple declares (:func:`smojax.leaf_rules`). These
functions work on parameters with array or NumPy leaves, batched or not.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from smojax._rules import rules_of
from smojax.engine.params import Params


class LeafInfo(NamedTuple):
    """One leaf: its (unbatched) ``shape``, ``rule`` and the ``group`` it belongs to."""

    shape: tuple[int, ...]
    rule: str
    group: str


def groups(p: Params) -> dict[str, Any]:
    """``{group name: NamedTuple}``: the ``Params`` fields, then every controller's gains."""
    out = {f: getattr(p, f) for f in Params._fields if f != "gains"}
    out.update(p.gains.items())
    return out


def gain_keys(p: Params) -> tuple[str, ...]:
    """The group names that are controller gains."""
    return p.gains.keys()


def leaf_table(p: Params) -> dict[str, LeafInfo]:
    """``{"group.leaf": LeafInfo}`` of every array leaf of an unbatched ``p``.

    Raises:
      TypeError: if a group's NamedTuple declares no rules (every group must).
    """
    import numpy as np

    out = {}
    for g, sub in groups(p).items():
        rules = rules_of(type(sub))
        if rules is None:
            raise TypeError(f"parameter group {g!r} ({type(sub).__name__}) declares no leaf rules")
        for leaf in sub._fields:
            out[f"{g}.{leaf}"] = LeafInfo(tuple(np.shape(getattr(sub, leaf))), rules[leaf], g)
    return out


def _split(path: str) -> tuple[str, str]:
    g, _, name = path.partition(".")
    if not name or "." in name:
        raise ValueError(f"leaf path: got {path!r}; expected 'group.leaf', e.g. 'task.k4c'")
    return g, name


def get_leaf(p: Params, path: str):
    """The leaf ``path`` (``"task.k4c"``) of ``p``."""
    g, name = _split(path)
    if g in Params._fields and g != "gains":
        return getattr(getattr(p, g), name)
    return getattr(getattr(p.gains, g), name)


def set_leaf(p: Params, path: str, value) -> Params:
    """``p`` with the leaf ``path`` replaced by ``value`` (no broadcasting, no casting)."""
    g, name = _split(path)
    if g in Params._fields and g != "gains":
        return p._replace(**{g: getattr(p, g)._replace(**{name: value})})
    sub = getattr(p.gains, g)
    return p._replace(gains=p.gains.replace(**{g: sub._replace(**{name: value})}))
