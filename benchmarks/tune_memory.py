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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--settings", type=int, default=256)
    ap.add_argument("--horizon", type=float, default=20.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-remat-too", action="store_true", help="skip the un-checkpointed reverse-mode analysis")
    a = ap.parse_args()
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
