"""Array aliases, per-setting status codes and dtype policy.

Shapes are written in the aliases' docstrings: ``Pair`` arrays carry a leading
axis of size 2 that indexes the robots ``[local, remote]``; ``PairVec`` arrays are
``(2, 2)`` = ``(robot, joint)`` or ``(robot, task coordinate)``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
Scalar = Any  # 0-d array or python float
Pair = Array  # (2,): one value per robot [local, remote]
PairVec = Array  # (2, 2): (robot, joint) or (robot, task coordinate)
PairMat = Array  # (2, 2, 2): (robot, row, column)

# Per-setting status codes, carried through a scan and reported per setting.
STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_DIVERGED = 2
STATUS_NAMES = {STATUS_OK: "ok", STATUS_NONFINITE: "nonfinite", STATUS_DIVERGED: "diverged"}

DTYPES = ("float64", "float32")


def resolve_dtype(name: str) -> jnp.dtype:
    """Return the JAX dtype for ``name``, failing clearly if f64 is not enabled.

    Library code never flips ``jax_enable_x64``; the CLI and the tests do.

    Args:
      name: ``"float64"`` or ``"float32"``.

    Raises:
      ValueError: for an unknown name, or for ``"float64"`` without x64 enabled.
    """
    if name not in DTYPES:
        raise ValueError(f"dtype: got {name!r}; allowed: {', '.join(DTYPES)}")
    if name == "float64" and not jax.config.jax_enable_x64:
        raise ValueError(
            "dtype: 'float64' was requested but JAX x64 mode is off; call "
            "jax.config.update('jax_enable_x64', True) at program start (the smojax "
            "CLI does this) or ask for dtype='float32'"
        )
    return jnp.dtype(name)


def host_array(value: Any, dtype: Any = float) -> Array:
    """``value`` as a JAX array of ``dtype``, built by NumPy and put on the default device.

    The parameter constructors (:func:`smojax.default_params`, :func:`smojax.scenario`, the
    controllers' default gains) use it for their constants. ``jnp.zeros``, ``jnp.full``,
    ``jnp.stack`` or ``jnp.asarray(v, dtype)`` on concrete values each compile a one-operation
    XLA program the first time a process meets their shape (10-50 ms each, about 30 of them to
    build a scenario); ``jax.device_put`` of a NumPy array compiles none. The values are the
    same: these are exact operations (conversions, fills, stacks and slices).

    Args:
      value: anything ``np.asarray`` takes (Python numbers, nested lists, arrays).
      dtype: the dtype; ``float`` (the default) is JAX's default floating dtype, float64 with
        x64 enabled and float32 otherwise, as for ``jnp.asarray(value, dtype=float)``.

    Returns:
      A strongly typed ``jax.Array`` of ``np.shape(value)``.
    """
    return jax.device_put(np.asarray(value, dtype=jax.dtypes.canonicalize_dtype(dtype)))


def is_concrete(*values: Any) -> bool:
    """Whether none of ``values`` is a JAX tracer (so NumPy may compute with them)."""
    return not any(isinstance(v, jax.core.Tracer) for v in values)


def strong_floats(tree: Any) -> Any:
    """``tree`` with every weakly typed floating leaf (a Python float, ``jnp.asarray(0.4)``) made
    a strongly typed array of the same dtype and value; other leaves untouched.

    A compiled program is cached per argument type, and weak and strong types differ there:
    without this, two settings that differ only in how a leaf was written (``jnp.asarray(0.4)``
    or ``np.float64(0.4)``) would each compile the same program.
    """

    def _strong(x):
        if isinstance(x, float) or (getattr(x, "weak_type", False) and jnp.issubdtype(x.dtype, jnp.floating)):
            return jnp.asarray(x, dtype=jnp.result_type(x))
        return x

    return jax.tree_util.tree_map(_strong, tree)


def cast_tree(tree: Any, dtype: jnp.dtype) -> Any:
    """Cast every floating leaf of ``tree`` to ``dtype`` (other leaves untouched)."""

    def _cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(_cast, tree)
