"""Validation rules of parameter leaves, declared beside each PyTree's definition.

Every NamedTuple that is a group of :class:`~smojax.engine.params.Params` (the robot,
the uncertainty, each controller's gains ...) carries one rule per field, set with
:func:`leaf_rules`. The file validator (:mod:`smojax.studies.files`) derives its checks
from these declarations, so a built-in and a user's controller are checked alike::

    @leaf_rules(Kp=POSITIVE, Ki=NONNEG, sigma=EXPONENT)
    class MyGains(NamedTuple):
        Kp: jax.Array
        Ki: jax.Array
        sigma: jax.Array

Standard library only (the file layer uses it without JAX).
"""

from __future__ import annotations

import math

POSITIVE = "positive"
NONNEG = "nonneg"
EXPONENT = "exponent"
PROBABILITY = "probability"
RELATIVE = "relative"
FREE = "free"

RULES = {
    POSITIVE: "must be > 0",
    NONNEG: "must be >= 0",
    EXPONENT: "is an exponent in (0, 1), a number or a string 'p/q' with odd p < q",
    PROBABILITY: "is a probability in [0, 1]",
    RELATIVE: "is relative and must be > -1",
    FREE: "is any finite number",
}

_ATTR = "__leaf_rules__"


def leaf_rules(**rules: str):
    """Class decorator: declare the rule of every field of a NamedTuple.

    Args:
      **rules: ``field=rule`` for each field, ``rule`` one of :data:`RULES`.

    Raises:
      TypeError: if a field has no rule, a rule names no field, or a rule is unknown.
    """

    def deco(cls):
        fields = getattr(cls, "_fields", None)
        if fields is None:
            raise TypeError(f"leaf_rules: {cls.__name__} is not a NamedTuple")
        missing = [f for f in fields if f not in rules]
        extra = [f for f in rules if f not in fields]
        bad = {f: r for f, r in rules.items() if r not in RULES}
        if missing or extra or bad:
            raise TypeError(
                f"leaf_rules({cls.__name__}): "
                + "; ".join(
                    s
                    for s in (
                        f"fields without a rule: {', '.join(missing)}" if missing else "",
                        f"rules for no field: {', '.join(extra)}" if extra else "",
                        f"unknown rules {bad}; allowed: {', '.join(RULES)}" if bad else "",
                    )
                    if s
                )
            )
        setattr(cls, _ATTR, dict(rules))
        return cls

    return deco


def rules_of(cls) -> dict[str, str] | None:
    """The declared ``{field: rule}`` of a NamedTuple class, or ``None`` if it declares none."""
    return getattr(cls, _ATTR, None)


def violation(rule: str, x: float) -> str | None:
    """What is wrong with the finite number ``x`` under ``rule`` (``None`` when it holds).

    ``EXPONENT`` values given as ``'p/q'`` strings are parsed by the file layer first.
    """
    if not math.isfinite(x):
        return "expected a finite number"
    ok = {
        POSITIVE: x > 0,
        NONNEG: x >= 0,
        EXPONENT: 0 < x < 1,
        PROBABILITY: 0 <= x <= 1,
        RELATIVE: x > -1,
        FREE: True,
    }[rule]
    return None if ok else RULES[rule]
