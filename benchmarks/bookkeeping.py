"""What the component step's bookkeeping costs: the step against the hand-written ceiling.

Usage::

    taskset -c 1 python benchmarks/bookkeeping.py [--batch B ...] [--dtype D ...] [--rounds R] [--unheld] [--cpu-kernels KIND]

The ceiling of ``benchmarks/ceiling.py`` (``xla_scalar_tuned[2B,shared,poly]`` and
``[B,shared,poly]``) computes the mathematics of the step and nothing else: no metrics, no
status. This script compiles, in one process and on the workload of ``ceiling.py``'s engine
row (joint SMOBC, semi-implicit, dt = 1 ms, one parameter set for the batch, the initial state
batched), the component form as smojax compiles it (rows, fusion emitters) and variants of it,
runs them in interleaved rounds and prints the best round of each as setting-steps per second
and as a fraction of the ``[2B,shared,poly]`` ceiling of the same process:

* ``step``: the component step as it is;
* ``without metrics``, ``without status``, ``without both``: ``components.make_step``'s
  ``without`` (the metric accumulator left at its initial value; the status test, the
  selections that keep a failed setting's last state and the metrics' gate dropped);
* ``status of the state alone``: the finiteness test read on the new state only, not on the
  step's diagnostics (a candidate change, measured);
* ``metrics in blocks of K``: the step without its metric accumulator, emitting the
  diagnostics the metrics read (20 per setting-step) for blocks of ``K`` steps that are then
  reduced over time (sums, maxima, the settling snapshot by a cumulative sum, the smoothed
  time outside the band, the total variations): an accumulator updated once per block instead
  of every step (a candidate design, measured; its metrics are not returned);
* ``step, sweep_10k's metrics``: the component step with ``SimConfig.metrics`` set to the eight
  metrics ``benchmarks/sweep_10k.toml`` keeps (the accumulator's other fields left out of the
  step, as a sweep compiles it); ``without status, sweep_10k's metrics``: the same without the
  status stage;
* ``by hand``: the ceiling's ``[2B,shared,poly]`` step with the same bookkeeping written by
  hand (``_reference_bookkeeping.py``: the kinematic observer's estimate, all 28 metrics, the
  status test; its metrics and status are smojax's, a test holds them), the step and the
  status code each computed into buffers of their own as the component step holds its
  stages; ``by hand, metrics held too``: with the metric update in a conditional too;
  ``by hand, one array per robot``: in the component step's layout (the ``[B,shared,poly]``
  ceiling's), each robot's values in arrays of their own; with
  ``--unheld`` also ``by hand, status not held`` and ``by hand, nothing held`` (what XLA makes
  of the same code without the conditionals: slow, ~5 minutes for five rounds at B = 8192).

The last column is each row's fraction of ``by hand``: how the engine compares with the same
work written out under XLA, where the ceiling's fraction compares it with the step alone.

``--cpu-kernels`` and ``--cpu-loops`` compile every program, the ceilings' too, with XLA's CPU
kernels and loops as the CLI's options of those names do (``benchmarks/_kernels.py``).

The fractions, not the absolute rates, are the result: run it on one core (``taskset``), and
never beside another benchmark.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import re
import sys
import time
import tomllib

import jax

sys.path.insert(0, os.path.dirname(__file__))
import _kernels  # noqa: E402

KERNELS = _kernels.setup()  # --cpu-kernels and --cpu-loops, before any JAX computation
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ceiling  # noqa: E402
import _reference_bookkeeping as handwritten  # noqa: E402

from smojax import batch_axes, broadcast_params, scenario  # noqa: E402
from smojax import compile as compile_run  # noqa: E402
from smojax._types import cast_tree  # noqa: E402
from smojax.engine import components as C  # noqa: E402
from smojax.engine import simulate as sim  # noqa: E402
from smojax.engine.axes import take_shared  # noqa: E402
from smojax.engine.metrics import finalize  # noqa: E402

DT = 1e-3
with open(os.path.join(os.path.dirname(__file__), "sweep_10k.toml"), "rb") as _f:
    SWEEP_METRICS = tuple(tomllib.load(_f)["metrics"]["keep"])  # the eight metrics sweep_10k keeps
BLOCKS = (8, 16)
HAND = "by hand"  # the ceiling's step with the bookkeeping written by hand (_reference_bookkeeping.py)
HELD = ("step", "status")
HANDS = {HAND: (HELD, "2B"), "by hand, metrics held too": (HELD + ("metrics",), "2B"),
         "by hand, one array per robot": (HELD, "B")}  # name -> (hold, layout)
UNHELD = {"by hand, status not held": (("step",), "2B"), "by hand, nothing held": ((), "2B")}  # --unheld (slow)


def _err_block(a, cx, cy, k, t, dt, band, temp):
    """One error signal's accumulator (9 values) folded over a block of samples ``(K,)``."""
    err = jnp.sqrt(cx * cx + cy * cy + jnp.finfo(cx.dtype).tiny)
    total, c_x, c_y, iae, itae, peak, last_out, total_at_out, t_out = a
    running = total + jnp.cumsum(err)
    out = err > band
    return (running[-1], c_x + jnp.sum(jnp.abs(cx)), c_y + jnp.sum(jnp.abs(cy)), iae + jnp.sum(err * dt),
            itae + jnp.sum(t * err * dt), jnp.maximum(peak, jnp.max(err)),
            jnp.maximum(last_out, jnp.max(jnp.where(out, (k + 1).astype(err.dtype), 0.0))),
            jnp.maximum(total_at_out, jnp.max(jnp.where(out, running, -jnp.inf))),
            t_out + dt * jnp.sum(jax.nn.sigmoid((err - band) / temp)))


def _block_fold(a, tau_prev, ys, k0, dt):
    """The accumulator (26 values) and the last torque folded over one block's diagnostics."""
    eps, e, theta_err, xtilde, tau = ys
    k = k0 + jnp.arange(eps[0].shape[0])
    t = k.astype(eps[0].dtype) * dt
    task = _err_block(a[0:9], eps[0] * 1e3, eps[1] * 1e3, k, t, dt, 1.0, 0.1)
    joint = _err_block(a[9:18], e[0], e[1], k, t, dt, 1e-3, 1e-4)
    late = t >= 1.0
    norm2 = lambda v: jnp.maximum(jnp.sqrt(v[0] ** 2 + v[1] ** 2), jnp.sqrt(v[2] ** 2 + v[3] ** 2))  # noqa: E731
    obs, kin = jnp.where(late, norm2(theta_err), 0.0), jnp.where(late, norm2(xtilde) * 1e3, 0.0)
    s_obs, m_obs, s_kin, m_kin, effort, tv, tv_s, peak = a[18:26]
    diff = [x - jnp.concatenate([p[None], x[:-1]]) for x, p in zip(tau, tau_prev)]
    first = k > 0
    rest = (s_obs + jnp.sum(obs), jnp.maximum(m_obs, jnp.max(obs)), s_kin + jnp.sum(kin),
            jnp.maximum(m_kin, jnp.max(kin)), effort + dt * jnp.sum(sum(x * x for x in tau)),
            tv + jnp.sum(jnp.where(first, sum(jnp.abs(d) for d in diff), 0.0)),
            tv_s + jnp.sum(jnp.where(first, sum(jnp.sqrt(d * d + 1e-6) - 1e-3 for d in diff), 0.0)),
            jnp.maximum(peak, jnp.max(sum(jnp.abs(x) for x in tau))))
    return task + joint + rest, tuple(x[-1] for x in tau)


def _run_in_blocks(p, cfg, *, remat=False, block=8):
    """``simulate.run``'s place: the step without its metrics, the diagnostics reduced per block."""
    del remat
    dtype = jnp.dtype(cfg.dtype)
    p = cast_tree(p, dtype)
    eng = sim._ENGINES["components"]
    step = C.make_step(p, cfg, without=("metrics",))
    carry = sim._tie(eng.initial_carry(p, cfg, dtype), p)
    zero = sim._zero_of(jax.tree_util.tree_leaves(carry[1])[0]).astype(dtype)

    def comps(vs):
        return tuple(w for v in vs for w in (v.x, v.y))

    def one_block(c, b):
        state, a, tau_prev = c

        def inner(ci, i):
            ci, (_, d) = step(ci, i)
            return ci, ((d.eps[0].x, d.eps[0].y), (d.e[0].x, d.e[0].y), comps(d.theta_err), comps(d.xtilde),
                        comps(d.tau))

        state, ys = sim._scan_steps(inner, state, block)
        a, tau_prev = _block_fold(a, tau_prev, ys, b * block, cfg.dt)
        return (state, a, tau_prev), None

    init = (carry, (zero,) * 26, (zero,) * 4)
    (carry, a, _), _ = sim._scan_steps(one_block, init, cfg.n_steps // block)
    x, acc, status, t_fail = eng.unpack(carry, cfg)
    m = finalize(acc, cfg.dt, cfg.space, cfg.metrics)
    return sim.SimResult(m._replace(eps_d_mm=m.eps_d_mm + sum(a)), status, t_fail, x, None)  # every value kept live


_FINITE = C._finite


def _fusions(compiled) -> int:
    """The fusions (kernels of fused operations) in a compiled program."""
    return len(re.findall(r"= \S+ fusion\(", compiled.as_text()))


def _finite_of_state(tree):
    return _FINITE(tree) if isinstance(tree, C.CState) else jnp.asarray(True)


def _variants():
    """name -> (make_step, run, the components module's finiteness test, the metrics asked for)."""
    without = lambda *w: functools.partial(C.make_step, without=w)  # noqa: E731
    out = {"step": (C.make_step, sim.run, C._finite, None)}
    for w in (("metrics",), ("status",), ("metrics", "status")):
        out["without " + ("both" if len(w) == 2 else w[0])] = (without(*w), sim.run, C._finite, None)
    out["status of the state alone"] = (C.make_step, sim.run, _finite_of_state, None)
    for k in BLOCKS:
        out[f"metrics in blocks of {k}"] = (C.make_step, functools.partial(_run_in_blocks, block=k), C._finite, None)
    out["step, sweep_10k's metrics"] = (C.make_step, sim.run, C._finite, SWEEP_METRICS)
    out["without status, sweep_10k's metrics"] = (without("status"), sim.run, C._finite, SWEEP_METRICS)
    return out


def measure(B: int, dtype: str, rounds: int, hands: dict = HANDS) -> dict:
    """Setting-steps per second of each variant and of the two ceilings, best of ``rounds``."""
    n = 64 * max(1, round(min(3000, max(200, 2e6 // B)) / 64))  # a multiple of every block
    p, cfg = scenario("joint", horizon=n * DT, dt=DT, integrator="semi_implicit", dtype=dtype,
                      plant_errors=False, saturation=False, engine="components")
    in_axes = batch_axes(p, ("init.q0", "init.qd0"))
    bp = take_shared(broadcast_params(p, B), in_axes)
    eng, run, finite = sim._ENGINES["components"], sim.run, C._finite
    progs = {}
    try:
        for name, (make_step, r, fin, metrics) in _variants().items():
            sim._ENGINES["components"], sim.run, C._finite = eng._replace(make_step=make_step), r, fin
            sim._cached.cache_clear()
            cf = cfg if metrics is None else dataclasses.replace(cfg, metrics=metrics)
            c = compile_run(cf, batched=True, in_axes=in_axes).lower(bp).compile()
            progs[name] = (c, (bp,), _fusions(c))
    finally:
        sim._ENGINES["components"], sim.run, C._finite = eng, run, finite
        sim._cached.cache_clear()
    for lay in ("2B", "B"):
        f, args = ceiling.scalar_program(B, np.dtype(dtype), n, lay, tuned=True, shared=True, poly=True)
        c = f.lower(*args).compile()  # timed as compiled, like the engine's programs
        progs[f"ceiling [{lay},shared,poly]"] = (c, args, _fusions(c))
    for name, (hold, layout) in hands.items():
        f, args = handwritten.program(B, np.dtype(dtype), n, poly=True, hold=hold, layout=layout)
        c = f.lower(*args).compile()
        progs[name] = (c, args, _fusions(c))
    for f, args, _ in progs.values():
        jax.block_until_ready(f(*args))
    best = dict.fromkeys(progs, 0.0)
    for _ in range(rounds):
        for k, (f, args, _) in progs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            best[k] = max(best[k], B * n / (time.perf_counter() - t0))
    return {k: (v, progs[k][2]) for k, v in best.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[64, 8192])
    ap.add_argument("--dtype", nargs="+", default=["float64", "float32"], choices=["float64", "float32"])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--unheld", action="store_true",
                    help="also the bookkeeping by hand with the status code, or nothing, held (slow)")
    _kernels.add_option(ap)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error(f"--rounds: got {args.rounds}; allowed: an integer >= 1")
    for b in args.batch:
        if b < 1:
            ap.error(f"--batch: got {b}; allowed: integers >= 1")
    print(f"devices: {len(jax.devices())} x {jax.devices()[0].platform}, cores: {os.cpu_count()}, "
          f"CPU kernels: {KERNELS}, loops: {_kernels.loops()}")
    for dtype in args.dtype:
        for B in args.batch:
            res = measure(B, dtype, args.rounds, {**HANDS, **UNHELD} if args.unheld else HANDS)
            top, hand = res["ceiling [2B,shared,poly]"][0], res[HAND][0]
            print(f"\n{dtype}, B = {B}: setting-steps/s, fraction of the [2B,shared,poly] ceiling, fusions in the "
                  "program, fraction of 'by hand' (the same work written out)")
            for k, (v, nf) in res.items():
                print(f"  {k:38s} {v:9.3g}  {v / top:5.2f}  {nf:4d}  {v / hand:5.2f}", flush=True)


if __name__ == "__main__":
    main()
