"""Peak memory of a tuning gradient: 256 settings, a 20 s horizon, the default dt.

Usage::

    python benchmarks/tune_memory.py [--settings 256] [--horizon 20] [--json FILE]

Each gradient mode runs in its own fresh process (so one's peak cannot hide the
other's) and reports

* ``xla_temp_bytes`` + ``xla_arg_bytes`` + ``xla_out_bytes``: XLA's memory analysis of
  the compiled ``value_and_grad`` (what the device must hold), and
* ``peak_rss_bytes``: the process's peak resident set (everything: the Python
  interpreter, JAX, the compiled code and the buffers),
* ``compile_s`` (lowering and XLA's compilation) and the compiled program's size
  (``hlo_lines``, ``hlo_loops``: its lines of HLO text and its while loops),

for forward mode (``jax.jacfwd``, three trainables: no tape) and reverse mode
(``jax.grad`` through the segment-checkpointed scan of :mod:`smojax.engine.gradients`, tape
``O(sqrt(N))`` carries), and for contrast reverse mode without checkpointing when
``--no-remat-too`` is not given and its analysis fits (it is only compiled, not run).

``--segments`` instead compares, in this one process, the reverse-mode program under the
segmentation the library chooses (``smojax.engine.simulate._segmentation``: segments that
divide the horizon where a divisor allows) and under segments of ``round(sqrt(N))`` steps
with a remainder loop (the rule before it): each compiled once (HLO lines, loops, compile
time, XLA's temporaries), then run ``--rounds`` times, alternated, with the loss and gradient
printed::

    python benchmarks/tune_memory.py --segments --settings 64 --rounds 3
    python benchmarks/tune_memory.py --segments --settings 1 --horizon 0.05 --dt 2e-4
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from smojax import scenario
from smojax.engine.simulate import broadcast_params
from smojax.engine import gradients as tune

mode, S, horizon, run = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4] == "run"
p, cfg = scenario("s1", horizon=horizon)  # default integrator and dt
rng = np.random.default_rng(0)
batch = broadcast_params(p, S)
batch = batch._replace(unc=batch.unc._replace(rel_H=jnp.asarray(rng.uniform(-.2, .2, (S, 2)))))
ts = (tune.Trainable("task.k4c"), tune.Trainable("task.k5"), tune.Trainable("smo.mu"))
remat = mode == "reverse"
loss = tune.make_batch_loss(batch, cfg, ts, {"t_out_smooth_s": 1.0, "iae_task_mm_s": 0.01}, remat=remat)
m = "reverse" if mode.startswith("reverse") else "forward"
f = jax.jit(lambda u: tune.value_and_grad(loss, u, m))
u = jnp.asarray(tune.initial_u(p, ts))
t0 = time.perf_counter()
comp = f.lower(u).compile()
t_compile = time.perf_counter() - t0
ma = comp.memory_analysis()
out = {"mode": mode, "settings": S, "horizon_s": horizon, "dt": cfg.dt, "integrator": cfg.integrator,
       "steps": cfg.n_steps, "compile_s": t_compile,
       "xla_temp_bytes": int(ma.temp_size_in_bytes), "xla_arg_bytes": int(ma.argument_size_in_bytes),
       "xla_out_bytes": int(ma.output_size_in_bytes)}
hlo = comp.as_text()  # the program's size: its lines of HLO and its loops (one per scan, forward or backward)
out["hlo_lines"], out["hlo_loops"] = hlo.count("\n"), hlo.count(" while(")
if run:
    t0 = time.perf_counter()
    val, g = comp(u)
    g = np.asarray(g)
    out["run_s"] = time.perf_counter() - t0
    out["grad_finite"] = bool(np.all(np.isfinite(g)))
    out["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print("RESULT " + json.dumps(out))
"""


def measure(mode: str, settings: int, horizon: float, run: bool) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, mode, str(settings), str(horizon), "run" if run else "compile"],
                       capture_output=True, text=True)
    for line in r.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    return {"mode": mode, "error": (r.stderr or r.stdout)[-2000:]}


def _sqrt_rule(n: int) -> tuple[int, int, int]:
    seg = max(1, int(round(n ** 0.5)))
    return (seg,) + divmod(n, seg)


def compare_segments(settings: int, horizon: float, dt: float | None, rounds: int) -> list[dict]:
    """The reverse-mode program under both segmentations, in this process (see the module doc)."""
    import time

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import smojax.engine.simulate as sim
    from smojax import scenario
    from smojax.engine import gradients as tune

    p, cfg = scenario("s1", horizon=horizon, **({} if dt is None else {"dt": dt}))
    rng = np.random.default_rng(0)
    batch = sim.broadcast_params(p, settings)
    batch = batch._replace(unc=batch.unc._replace(rel_H=jnp.asarray(rng.uniform(-.2, .2, (settings, 2)))))
    ts = (tune.Trainable("task.k4c"), tune.Trainable("task.k5"), tune.Trainable("smo.mu"))
    u = jnp.asarray(tune.initial_u(p, ts))
    library = sim._segmentation
    rows, compiled = [], []
    for name, rule in (("divisor (library)", library), ("sqrt + remainder", _sqrt_rule)):
        sim._segmentation = rule  # read when the loss is traced, below
        try:
            loss = tune.make_batch_loss(batch, cfg, ts, {"t_out_smooth_s": 1.0, "iae_task_mm_s": 0.01}, remat=True)
            t0 = time.perf_counter()
            comp = jax.jit(lambda v: tune.value_and_grad(loss, v, "reverse")).lower(u).compile()
            t_compile = time.perf_counter() - t0
        finally:
            sim._segmentation = library
        hlo = comp.as_text()
        rows.append({"segmentation": name, "split": list(rule(cfg.n_steps)), "steps": cfg.n_steps,
                     "settings": settings, "compile_s": t_compile, "hlo_lines": hlo.count("\n"),
                     "hlo_loops": hlo.count(" while("), "xla_temp_bytes": int(comp.memory_analysis().temp_size_in_bytes),
                     "run_s": []})
        compiled.append(comp)
    for _ in range(rounds):
        for row, comp in zip(rows, compiled):
            t0 = time.perf_counter()
            val, g = comp(u)
            g = np.asarray(g)
            row["run_s"].append(time.perf_counter() - t0)
            row["loss"], row["grad"] = repr(float(val)), [repr(float(x)) for x in g]
    for r in rows:
        print(f"{r['segmentation']:>18} split {r['split']} of {r['steps']} steps: {r['hlo_lines']} HLO lines,"
              f" {r['hlo_loops']} loops, compile {r['compile_s']:.1f} s, temporaries {r['xla_temp_bytes'] / 1e6:.1f} MB,"
              f" runs {', '.join(f'{t:.1f}' for t in r['run_s'])} s; loss {r['loss']}, gradient {', '.join(r['grad'])}")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--settings", type=int, default=256)
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-remat-too", action="store_true", help="skip the un-checkpointed reverse-mode analysis")
    ap.add_argument("--segments", action="store_true", help="compare the checkpoint segmentations (module doc)")
    ap.add_argument("--dt", type=float, default=None, help="with --segments: the step [s] (default: the scenario's)")
    ap.add_argument("--rounds", type=int, default=3, help="with --segments: runs of each program, alternated")
    a = ap.parse_args()
    if a.segments:
        rows = compare_segments(a.settings, a.horizon, a.dt, a.rounds)
        if a.json:
            with open(a.json, "w") as f:
                json.dump(rows, f, indent=2)
        return
    rows = [measure("forward", a.settings, a.horizon, True), measure("reverse", a.settings, a.horizon, True)]
    if not a.no_remat_too:
        rows.append(measure("reverse_no_remat", a.settings, a.horizon, False))
    gib = 2.0**30
    print(f"{'mode':>18} {'XLA total [GiB]':>16} {'peak RSS [GiB]':>15} {'compile [s]':>12} {'run [s]':>8} {'HLO lines':>10} {'loops':>6}")
    for r in rows:
        if "error" in r:
            print(f"{r['mode']:>18} failed: {r['error'].splitlines()[-1] if r['error'] else ''}")
            continue
        xla = (r["xla_temp_bytes"] + r["xla_arg_bytes"] + r["xla_out_bytes"]) / gib
        rss = r.get("peak_rss_bytes", float("nan")) / gib
        print(f"{r['mode']:>18} {xla:16.3f} {rss:15.3f} {r['compile_s']:12.1f} {r.get('run_s', float('nan')):8.1f}"
              f" {r.get('hlo_lines', 0):10d} {r.get('hlo_loops', 0):6d}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
