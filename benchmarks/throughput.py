"""Throughput of the smojax engine against hand-written baselines on the same step mathematics.

Usage::

    python benchmarks/throughput.py [--quick] [--json FILE]

Workload: Section 4.1's closed loop (joint-space passive SMOBC, dynamics observer,
default uncertainty) at each integrator's working step: ``dt = 1 ms`` for the
semi-implicit scheme, ``0.1 ms`` for Euler and RK4 (their measured stability limit is
0.2 ms, docs/integrators.md). Compared, in one process:

* ``smojax``: the batched run (one ``jit(vmap(scan))``, metrics and status included),
  at B = 1, 64, 1024, 8192, float32 and float64, each integrator, with the default engine
  (the step in pair arrays) and with ``engine="components"`` (the step in component form),
  each on one host device and, the batch sharded over them in one program as the sweep
  executor runs it, on all; and the component form with the parameters shared by the batch
  (``smojax_components_shared``: only the initial state batched, ``in_axes`` of
  :func:`smojax.batch_axes`, as the NumPy and numba references hold one parameter set for
  the whole batch and as a sweep shares the leaves its axes do not vary);
* ``numpy``: the same step written out by hand and vectorised over the batch
  (``benchmarks/_reference.py``; no metrics);
* ``numba``: that code compiled with ``numba.njit(parallel=True)``, when numba is installed
  (``pip install -e ".[bench]"`` installs it, with SciPy);
* ``scipy``: ``solve_ivp`` (LSODA, rtol 1e-6, atol 1e-9) on one setting of the same
  continuous vector field, reported as equivalent 1 ms steps per second.

Reported: setting-steps per second, ratios to numpy at the same batch size and dtype,
compile time, peak resident memory, and XLA's cost analysis of one vmapped step
(FLOPs and transcendentals per setting-step). The numpy and smojax trajectories are
checked against each other before timing.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(__file__))
import _kernels  # noqa: E402

from smojax import use_host_devices  # noqa: E402

N_HOST = use_host_devices()  # one host device per core, before any JAX computation
KERNELS = _kernels.setup()  # --cpu-kernels and --cpu-loops, likewise before any JAX computation
LOOPS = _kernels.loops()
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import _reference as ref  # noqa: E402

from smojax import batch_axes, broadcast_params, scenario, simulate  # noqa: E402
from smojax.engine.axes import take_shared  # noqa: E402
from smojax.engine.simulate import _ENGINES, shard  # noqa: E402
from smojax.engine.simulate import compile as sim_compile  # noqa: E402
from smojax.studies.chunks import write_json_atomic  # noqa: E402


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


DT = {"semi_implicit": 1e-3, "euler": 1e-4, "rk4": 1e-4}


def _steps_for(batch: int, quick: bool) -> int:
    work = 2e6 if quick else 8e6  # setting-steps per timed run
    return int(min(5000, max(200, work // batch)))


def check_reference():
    """numpy reference == smojax (each integrator) over 200 steps."""
    p, cfg = scenario("joint", horizon=0.2)
    P = ref.params_from(p)
    out = {}
    for integ, scheme in ref.SCHEMES.items():
        dt = DT[integ]
        _, c = scenario("joint", horizon=200 * dt, integrator=integ, dt=dt)
        q = np.asarray(simulate(p, c).final.q)
        s = ref.run_numpy(P, ref.initial_state(p, 1), dt, 200, scheme)
        qn = np.array([[s[0][0], s[1][0]], [s[6][0], s[7][0]]])
        out[integ] = float(np.max(np.abs(q - qn)))
    return out


CODEGEN = "reproducible"  # SimConfig.codegen of every smojax row (--codegen)


SHARED_BATCHED = ("init.q0", "init.qd0")  # the leaves batched in the shared rows: the initial state


def bench_smojax(batch, dtype, integrator, quick, all_devices=False, engine="reference", shared=False):
    n = _steps_for(batch, quick)
    # as a sweep compiles it when the file never sets the plant-error or saturation leaves
    p, cfg = scenario("joint", horizon=n * DT[integrator], dt=DT[integrator], integrator=integrator, dtype=dtype,
                      plant_errors=False, saturation=False, engine=engine, codegen=CODEGEN)
    if shared:  # one parameter set for the batch, as the references hold it; the initial states batched
        in_axes = batch_axes(p, SHARED_BATCHED)
        bp = take_shared(broadcast_params(p, batch), in_axes)
    else:
        in_axes, bp = 0, broadcast_params(p, batch)
    # all devices: the sweep executor's layout, the batch sharded over every host device in one
    # program (smojax.compile(..., devices=...)), each device running the single-device arithmetic
    devices = tuple(jax.devices()) if all_devices and len(jax.devices()) > 1 else None
    f = sim_compile(cfg, True, devices, in_axes)
    x = shard(bp, devices or (jax.devices()[0],), in_axes)
    run = lambda: jax.block_until_ready(f(x))  # noqa: E731
    t0 = time.perf_counter()
    run()
    compile_s = time.perf_counter() - t0
    reps, best = (1 if quick else 2), float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - t0)
    cost = step_cost(p, cfg, min(batch, 256))
    return dict(setting_steps_per_s=batch * n / best, compile_s=compile_s - best, n_steps=n, **cost)


def step_cost(p, cfg, batch):
    """XLA cost analysis of one vmapped step (per setting-step)."""
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, cfg.dtype), p)
    eng = _ENGINES[cfg.engine]
    step = eng.make_step(p, cfg)
    carry = eng.initial_carry(p, cfg, jnp.dtype(cfg.dtype))
    cb = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), carry)
    # the step index as an argument, as in the scan (a constant would fold the materialisation points away)
    f = jax.jit(lambda c, i: jax.vmap(lambda cc: step(cc, i)[0])(c))
    ca = f.lower(cb, jnp.zeros((), jnp.int32)).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return {"flops_per_step": ca.get("flops", float("nan")) / batch,
            "transcendentals_per_step": ca.get("transcendentals", float("nan")) / batch}


def bench_numpy(batch, dtype, integrator, quick):
    n = max(20, _steps_for(batch, quick) // 10)
    p, _ = scenario("joint")
    P = tuple(np.asarray(x, dtype=dtype) for x in ref.params_from(p))
    s = ref.initial_state(p, batch, dtype)
    t0 = time.perf_counter()
    ref.run_numpy(P, s, dtype(DT[integrator]), n, ref.SCHEMES[integrator])
    return dict(setting_steps_per_s=batch * n / (time.perf_counter() - t0), n_steps=n)


_NUMBA = None


def bench_numba(batch, dtype, integrator, quick):
    global _NUMBA
    if _NUMBA is None:
        _NUMBA = ref.numba_runner() or False
    if not _NUMBA:
        return None
    n = _steps_for(batch, quick)
    p, _ = scenario("joint")
    P = tuple(np.asarray(x, dtype=dtype) for x in ref.params_from(p))
    S = np.stack(ref.initial_state(p, batch, dtype))
    scheme = ref.SCHEMES[integrator]
    t0 = time.perf_counter()
    _NUMBA(P, S.copy(), dtype(DT[integrator]), 2, scheme)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    _NUMBA(P, S.copy(), dtype(DT[integrator]), n, scheme)
    return dict(setting_steps_per_s=batch * n / (time.perf_counter() - t0), compile_s=compile_s, n_steps=n)


def bench_scipy(horizon=0.5):
    from scipy.integrate import solve_ivp

    from smojax.engine.integrators import full_derivative
    from smojax.engine.state import State
    from smojax.engine.step import init_state, vector_field

    p, cfg = scenario("joint", horizon=horizon)
    x0 = init_state(p, cfg)
    flat0, unravel = jax.flatten_util.ravel_pytree(x0)

    # the same continuous vector field, evaluated through numpy-side calls of a jitted function
    @jax.jit
    def f(t, y):
        x = unravel(y)
        dx, st, _ = vector_field(t, x, p, cfg)
        return jax.flatten_util.ravel_pytree(full_derivative(x, dx, st))[0]

    f(0.0, flat0)
    t0 = time.perf_counter()
    sol = solve_ivp(lambda t, y: np.asarray(f(t, y)), (0.0, horizon), np.asarray(flat0), method="LSODA", rtol=1e-6, atol=1e-9)
    wall = time.perf_counter() - t0
    assert isinstance(x0, State) and sol.success
    return dict(setting_steps_per_s=(horizon / 1e-3) / wall, n_steps=int(horizon / 1e-3), nfev=int(sol.nfev))


def main():
    import jax.flatten_util  # noqa: F401

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer sizes and steps (under 3 minutes)")
    ap.add_argument("--json", help="write the records to this file (rewritten after every row)")
    ap.add_argument("--no-reference", action="store_true", help="time smojax only (e.g. on a GPU)")
    _kernels.add_option(ap)
    ap.add_argument("--codegen", default="reproducible", choices=("reproducible", "xla"),
                    help="SimConfig.codegen of the smojax rows (default reproducible, the engine's default)")
    args = ap.parse_args()
    global CODEGEN
    CODEGEN = args.codegen
    batches = [1, 64, 8192] if args.quick else [1, 64, 1024, 8192]
    integrators = ["semi_implicit", "euler"] if args.quick else ["semi_implicit", "euler", "rk4"]
    dev = jax.devices()[0]
    print(f"device: {dev.platform} {dev.device_kind} x{len(jax.devices())}, cores: {os.cpu_count()}, "
          f"codegen: {CODEGEN}, cpu kernels: {KERNELS}, loops: {LOOPS}")
    if not args.no_reference:
        chk = check_reference()
        print("reference check (max |q_smojax - q_numpy| after 200 steps):", chk)
        if not all(v < 1e-9 for v in chk.values()):
            raise SystemExit("the numpy reference does not match smojax; timings would compare different mathematics")
    n_dev = len(jax.devices())
    records = []
    t_start = time.perf_counter()
    for dtype_name in ("float64", "float32"):
        dtype = np.dtype(dtype_name).type
        for integ in integrators:
            for B in batches:
                row = {"dtype": dtype_name, "batch": B, "integrator": integ}
                s = bench_smojax(B, dtype_name, integ, args.quick)
                records.append({"impl": "smojax", "devices": 1, "codegen": CODEGEN, "cpu_kernels": KERNELS, "cpu_loops": LOOPS, **row, **s, "peak_rss_mb": _peak_mb()})
                sc = bench_smojax(B, dtype_name, integ, args.quick, engine="components")
                records.append({"impl": "smojax_components", "devices": 1, "codegen": CODEGEN, "cpu_kernels": KERNELS, "cpu_loops": LOOPS, **row, **sc,
                                "peak_rss_mb": _peak_mb()})
                ss = bench_smojax(B, dtype_name, integ, args.quick, engine="components", shared=True)
                records.append({"impl": "smojax_components_shared", "devices": 1, "codegen": CODEGEN, "cpu_kernels": KERNELS, "cpu_loops": LOOPS, **row, **ss,
                                "peak_rss_mb": _peak_mb()})
                alls = ""
                if n_dev > 1 and B % n_dev == 0:
                    sa = bench_smojax(B, dtype_name, integ, args.quick, all_devices=True)
                    records.append({"impl": "smojax", "devices": n_dev, "codegen": CODEGEN, "cpu_kernels": KERNELS, "cpu_loops": LOOPS, **row, **sa,
                                    "peak_rss_mb": _peak_mb()})
                    sca = bench_smojax(B, dtype_name, integ, args.quick, all_devices=True, engine="components")
                    records.append({"impl": "smojax_components", "devices": n_dev, "codegen": CODEGEN, "cpu_kernels": KERNELS, "cpu_loops": LOOPS, **row, **sca,
                                    "peak_rss_mb": _peak_mb()})
                    ssa = bench_smojax(B, dtype_name, integ, args.quick, all_devices=True, engine="components",
                                       shared=True)
                    records.append({"impl": "smojax_components_shared", "devices": n_dev, "codegen": CODEGEN, "cpu_kernels": KERNELS, "cpu_loops": LOOPS, **row,
                                    **ssa, "peak_rss_mb": _peak_mb()})
                    alls = (f", on {n_dev} devices {sa['setting_steps_per_s']:.3g} / {sca['setting_steps_per_s']:.3g}"
                            f" / shared {ssa['setting_steps_per_s']:.3g}")
                if args.no_reference:
                    base, nb = float("nan"), None
                else:
                    nres = bench_numpy(B, dtype, integ, args.quick)
                    base = nres["setting_steps_per_s"]
                    records.append({"impl": "numpy", **row, **nres})
                    nb = bench_numba(B, dtype, integ, args.quick)
                    if nb:
                        records.append({"impl": "numba", **row, **nb})
                ratio = f"{s['setting_steps_per_s'] / base:6.2f}x numpy"
                nbs = f", numba {nb['setting_steps_per_s']:.3g}" if nb else ""
                cratio = (f"{sc['setting_steps_per_s'] / base:.2f}x; shared {ss['setting_steps_per_s']:.3g}, "
                          f"{ss['setting_steps_per_s'] / base:.2f}x")
                print(f"{dtype_name} {integ:13s} B={B:5d}: smojax {s['setting_steps_per_s']:.3g} setting-steps/s "
                      f"({ratio}{nbs}; components {sc['setting_steps_per_s']:.3g}, {cratio}{alls}), "
                      f"compile {s['compile_s']:.1f} / {sc['compile_s']:.1f} s, "
                      f"{s['flops_per_step']:.0f} flops and {s['transcendentals_per_step']:.0f} transcendentals per setting-step",
                      flush=True)
                if args.json:
                    write_json_atomic(args.json, records)  # a run stopped by a time limit keeps its rows
    if not args.no_reference:
        sc = bench_scipy()
        records.append({"impl": "scipy", "dtype": "float64", "batch": 1, "integrator": "LSODA", **sc})
        one = next(r for r in records if r["impl"] == "smojax" and r["batch"] == max(batches)
                   and r["dtype"] == "float64" and r["integrator"] == "semi_implicit" and r["devices"] == 1)
        print(f"scipy solve_ivp (LSODA) one setting: {sc['setting_steps_per_s']:.3g} equivalent steps/s; smojax at "
              f"B={one['batch']} per setting-step is {one['setting_steps_per_s'] / sc['setting_steps_per_s']:.0f}x faster")
    print(f"peak RSS {_peak_mb():.0f} MB, total {time.perf_counter() - t_start:.0f} s")
    if args.json:
        write_json_atomic(args.json, records)


if __name__ == "__main__":
    main()
