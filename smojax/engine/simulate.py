"""``simulate``: run one setting (or a batch, vmapped once at the outside) over a horizon.

A run returns the metrics accumulated inside the scan, a per-setting status and,
if asked (``SimConfig.save_every = k``), the trajectory decimated to every k-th
step. Compiled functions are cached per static :class:`~smojax.params.SimConfig`,
so a second call with new parameter values does not recompile.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from smojax._types import Array, cast_tree, resolve_dtype
from smojax.engine.metrics import Metrics, finalize
from smojax.engine.metrics import init as metrics_init
from smojax.engine.params import Params, SimConfig
from smojax.engine.state import Diagnostics, State
from smojax.engine.step import initial_carry, make_step


class Trajectory(NamedTuple):
    """Decimated trajectory: ``t`` (T,) [s], ``state`` and ``diag`` with a leading T axis."""

    t: Array
    state: State
    diag: Diagnostics


class SimResult(NamedTuple):
    """Outcome of :func:`simulate`.

    Attributes:
      metrics: :class:`~smojax.metrics.Metrics` (scalars, or (B,) for a batch).
      status: int32 status code (0 ok, 1 nonfinite, 2 diverged), see ``smojax.STATUS_NAMES``.
      t_fail: time of failure [s], ``inf`` when ok.
      final: the final :class:`~smojax.state.State` (last good state if failed).
      traj: :class:`Trajectory` or ``None``.
    """

    metrics: Metrics
    status: Array
    t_fail: Array
    final: State
    traj: Trajectory | None


def _run(p: Params, cfg: SimConfig) -> SimResult:
    dtype = jnp.dtype(cfg.dtype)
    p = cast_tree(p, dtype)
    step = make_step(p, cfg)
    carry = initial_carry(p, cfg, metrics_init(dtype))
    k = cfg.save_every
    if k is None:
        carry, _ = jax.lax.scan(lambda c, _: (step(c, None)[0], None), carry, None, length=cfg.n_steps)
        traj = None
    else:

        def block(c, _):
            def inner(ci, i):
                c2, rec = ci
                c3, out = step(c2, None)
                rec = jax.tree_util.tree_map(lambda r, o: jnp.where(i == 0, o, r), rec, out)
                return (c3, rec), None

            rec0 = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(lambda: step(c, None)[1]))
            (c, rec), _ = jax.lax.scan(inner, (c, rec0), jnp.arange(k))
            return c, rec

        carry, (xs, ds) = jax.lax.scan(block, carry, None, length=cfg.n_steps // k)
        t = jnp.arange(cfg.n_steps // k, dtype=dtype) * (k * cfg.dt)
        traj = Trajectory(t, xs, ds)
    n, x, acc, status, t_fail, _ = carry
    return SimResult(finalize(acc, cfg.dt, cfg.space), status, t_fail, x, traj)


@functools.lru_cache(maxsize=64)
def _compiled(cfg: SimConfig, batched: bool):
    fn = functools.partial(_run, cfg=cfg)
    if batched:
        fn = jax.vmap(fn)
    return jax.jit(fn)


def simulate(params: Params, config: SimConfig = SimConfig()) -> SimResult:
    """Simulate one setting.

    Args:
      params: :class:`~smojax.params.Params` with unbatched leaves.
      config: static :class:`~smojax.params.SimConfig`.

    Returns:
      :class:`SimResult` with scalar metrics.

    Raises:
      ValueError: if ``config.dtype`` is float64 and JAX x64 is off.
    """
    resolve_dtype(config.dtype)
    return _compiled(config, False)(params)


def simulate_batch(params: Params, config: SimConfig = SimConfig()) -> SimResult:
    """Simulate a batch: every leaf of ``params`` carries a leading batch axis B.

    One ``jit(vmap(scan))``; a failing setting never affects the others.
    """
    resolve_dtype(config.dtype)
    return _compiled(config, True)(params)


def broadcast_params(params: Params, batch: int) -> Params:
    """Give every leaf of ``params`` a leading batch axis of size ``batch``."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (batch,) + jnp.shape(x)), params)
