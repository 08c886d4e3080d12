"""What the parts of the component-form step cost, measured in one process.

Usage::

    python benchmarks/step_costs.py [--part P ...] [--rounds R]

Parts (all by default), on the benchmark workload of ``benchmarks/throughput.py`` (joint SMOBC,
semi-implicit, dt = 1 ms, float64 unless named), each variant compiled side by side and timed
in interleaved rounds (best round reported, as setting-steps per second and as a ratio to the
first variant):

* ``costs``: the step with its transcendentals replaced by cheap arithmetic (timing only: the
  numerics are wrong): no joint-angle sines and cosines, no powers ``exp(a log x)``, neither;
* ``elementary``: nanoseconds per element of XLA's and the polynomial (``smojax/_elementary.py``)
  ``sin`` and ``log``, XLA's ``exp`` alone and at the end of a longer kernel, in a ``lax.scan`` at B = 8192, under XLA's fusion emitters and under the
  element-wise loop emitters of ``codegen = "reproducible"``; and the component step with the
  polynomial functions under ``codegen = "xla"``;
* ``kinds``: the component form as smojax compiles it (fusion emitters, rows of one width;
  S1 and the joint workload, B = 64 / 1024 / 8192) with XLA's or the polynomial sines/cosines
  and logarithm, each combination, and each program's build time;
* ``options``: XLA per-program options on top of the reproducible code generation;
* ``rates``: the component form alone at B = 1024 and 8192 (run it once as it is and once
  under ``taskset -c 0`` for the per-core rate);
* ``bits``: which settings' final angles differ, bit for bit, between a batch of B and one of
  1024 under ``codegen = "xla"`` (the batch dependence the reproducible default removes);
* ``metrics``: all metrics against ``SimConfig.metrics`` set to ``sweep_10k``'s ``[metrics] keep``
  and to the settling time alone, on sweep_10k's step (S1) and the joint workload, both step forms;
* ``devices``: one program per host device (one compilation each) against the batch sharded over
  all host devices in one ``shard_map`` program (one compilation): first call, bits, rates;
* ``build``: where building a program goes: tracing (unbatched, one ``vmap``, the rows' two),
  lowering and XLA's compilation with rows, on one axis and with shared parameters (and the
  compiled programs' sizes), and one traced operation's cost;
* ``optlevel``: XLA's backend (LLVM) optimisation levels 3 to 0: compile time and rate;
* ``simulate``: ``simulate``'s eager per-leaf batch of two against two small jitted helpers;
* ``outputs``: a loop whose carry is 64 scalar leaves per setting, each updated from three
  others, written as 64 arrays (one kernel each), as eight stacks of eight (one kernel per
  stack: XLA's CPU backend fuses a concatenation of at most eight operands), on batched arrays
  and in per-setting code under ``vmap``, and as 32 complex arrays that each hold two leaves
  (one kernel per pair); timings and whether the results agree bit for bit;
* ``tiles``: B = 8192 in the component form in one pass and in tiles of rows (S1 and the joint
  workload, f64 and f32; on all devices of the process, sharded, when ``XLA_FLAGS`` gives
  several), and S1's rate in one pass against the batch size;
* ``segments``: one 5000-setting chunk of ``benchmarks/sweep_10k_components.toml`` on all host
  devices in one piece and in 20 and 5 time segments (what the progress bar's segments cost);
* ``shared``: every parameter leaf batched against only the swept ones (``in_axes``,
  :func:`smojax.batch_axes`): S1 with ``task.k4c`` and ``task.k5`` batched (sweep_10k's axes, its
  ``[metrics] keep``, dt = 2 ms) and the joint workload with its initial state batched, both step
  forms, B = 64 / 2560 / 8192, as smojax compiles them (rows, tiles); and whether the two agree
  to rounding;
* ``bookkeeping``: sweep_10k's step (S1 with its eight metrics, its two axes batched and the rest
  shared, as a sweep compiles it) with and without its metric accumulator and its status stage,
  at B = 64 and 2560 (a device's share of one of its chunks);
* ``logs``: the component step with its powers' float64 logarithms held in kernels of their own
  against left inside their powers' kernels, B = 64 to 2048 (S1 as sweep_10k runs it and the
  joint workload), as smojax compiles them (rows), and whether the two give the same bits.

Every part but ``segments`` and ``devices`` runs on one host device (unless ``XLA_FLAGS`` says otherwise).
The parts other than ``kinds``, ``tiles``, ``segments``, ``devices``, ``shared``, ``logs`` and ``bookkeeping`` compile the step on one
batch axis (``jit(vmap(run))``) with the options they name, not in the engine's rows.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(__file__))
import _kernels  # noqa: E402

KERNELS = _kernels.setup()  # --cpu-kernels and --cpu-loops, before any JAX computation
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import lax  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from smojax import _elementary as el  # noqa: E402
import elementary as elx  # noqa: E402

from smojax import broadcast_params, scenario, use_host_devices  # noqa: E402
from smojax.engine import simulate as sim  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
REPRO = {"xla_cpu_use_fusion_emitters": False}


def _workload(dtype: str, batch: int, engine: str = "components"):
    n = int(min(3000, max(200, 2e6 // batch)))
    p, cfg = scenario("joint", horizon=n * 1e-3, dt=1e-3, integrator="semi_implicit", dtype=dtype,
                      plant_errors=False, saturation=False, engine=engine)
    return broadcast_params(p, batch), cfg, n


def _compile(cfg, bp, options):
    f = jax.jit(jax.vmap(functools.partial(sim.run, cfg=cfg)))
    return f.lower(bp).compile(compiler_options=options) if options else f.lower(bp).compile()


def _race(fns: dict, args, work: float, rounds: int) -> dict:
    """Best setting-steps per second of each compiled function, rounds interleaved."""
    for f in fns.values():
        jax.block_until_ready(f(*args))
    best = {k: 0.0 for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            best[k] = max(best[k], work / (time.perf_counter() - t0))
    return best


def _print(title: str, rates: dict):
    base = next(iter(rates.values()))
    print(title + ":  " + "  ".join(f"{k} {v:.3g} ({v / base:.2f}x)" for k, v in rates.items()), flush=True)


def _cheap_trig(q):
    return elx.pc.Trig(q.x * 0.9, q.x * 0.8 + 1, q.y * 0.9, q.y * 0.7 + 1, q.x + q.y, q.x - q.y + 1)


def _install(trig: str, power: str):
    """Rebind the component form's joint trig and powers: "xla", "poly" or "cheap"."""
    elx._install(trig == "poly", power == "poly")
    if trig == "cheap":
        elx.pc.trig = _cheap_trig
    if power == "cheap":
        for m in elx._POW_USERS:
            m.pow_explog = lambda x, a: x * a + 0.1
    sim._cached.cache_clear()


def _variants(dtype, batch, variants, rounds):
    """``variants``: name -> (trig, power, compiler options)."""
    bp, cfg, n = _workload(dtype, batch)
    fns = {}
    for name, (trig, power, opts) in variants.items():
        _install(trig, power)
        try:
            fns[name] = _compile(cfg, bp, opts)
        except Exception as e:  # noqa: BLE001 - an option this jaxlib does not know
            print(f"  {name}: not compiled ({str(e).splitlines()[0][:100]})")
    _install("xla", "xla")
    return _race(fns, (bp,), batch * n, rounds)


def part_costs(rounds):
    v = {"step": ("xla", "xla", REPRO), "no joint trig": ("cheap", "xla", REPRO),
         "no powers": ("xla", "cheap", REPRO), "neither": ("cheap", "cheap", REPRO)}
    for b in (64, 8192):
        _print(f"costs, float64 B={b}", _variants("float64", b, v, rounds))


def part_elementary(rounds):
    fns = {"sin, XLA": jnp.sin, "sin, polynomial": lambda x: el.sin(x, "vectorised"),
           "log, XLA": lambda x: jnp.log(jnp.abs(x) + 1.0),
           "log, polynomial": lambda x: el.log(jnp.abs(x) + 1.0, "vectorised"),
           "multiply-add": lambda x: x * 1.0000001 + 1e-9,
           "16-term polynomial": _poly16,
           "16-term polynomial + XLA's log, one kernel": lambda x: _poly16(x) + 0.01 * jnp.log(jnp.abs(x) + 1.0),
           "exp": jnp.exp, "exp of a 16-term polynomial, one kernel": lambda x: jnp.exp(_poly16(x) * 0.1),
           "a power exp(0.7 log x), polynomial log": lambda x: jnp.exp(0.7 * el.log(jnp.abs(x) + 1.0, "vectorised"))}
    x, steps = jnp.linspace(0.1, 1.0, 8192), 2000
    for label, opts in (("fusion emitters", None), ("loop emitters", REPRO)):
        cells = []
        for name, f in fns.items():
            g = jax.jit(lambda c, f=f: lax.scan(lambda a, _: (f(a) * 0.5 + 0.3, None), c, None, length=steps)[0])
            c = g.lower(x).compile(compiler_options=opts) if opts else g.lower(x).compile()
            rate = _race({name: c}, (x,), steps * 8192, rounds)[name]
            cells.append(f"{name} {1e9 / rate:.2f} ns")
        print(f"elementary, {label}: " + ", ".join(cells), flush=True)
    v = {"reproducible": ("xla", "xla", REPRO), "xla": ("xla", "xla", {}), "xla + polynomial": ("poly", "poly", {})}
    for b in (64, 1024, 8192):
        _print(f"elementary in the step, float64 B={b}", _variants("float64", b, v, rounds))


def _poly16(x):
    """A 16-term polynomial by Horner's rule: 32 vectorisable operations."""
    y = x * 0.0 + 0.1
    for k in range(16):
        y = y * x + (0.5 + 0.01 * k)
    return y


def part_kinds(rounds):
    """The component form as smojax compiles it (XLA's fusion emitters, batches in rows of one
    width) with each combination of XLA's and the polynomial sines/cosines and logarithm."""
    from smojax.physics import components as pc

    trig, log = pc.trig, el.log

    def install(trig_kind, log_kind):
        pc.trig = elx._trig(trig_kind)
        el.log = lambda x, kind=None: log(x, log_kind)
        sim._cached.cache_clear()

    kinds = {"XLA's functions": ("xla", "xla"), "polynomial sin/cos": ("vectorised", "xla"),
             "polynomial log": ("xla", "vectorised"), "both (smojax)": ("vectorised", "vectorised")}
    for name in ("s1", "joint"):
        p, c = scenario(name, horizon=0.2, engine="components")
        for b in (64, 1024, 8192):
            bp = broadcast_params(p, b)
            fns, build = {}, {}
            try:
                for k, (tk, lk) in kinds.items():
                    install(tk, lk)
                    t0 = time.perf_counter()
                    fns[k] = sim.compile(c, batched=True).lower(bp).compile()
                    build[k] = time.perf_counter() - t0
            finally:
                pc.trig, el.log = trig, log
                sim._cached.cache_clear()
            _print(f"kinds, {name} float64 B={b}", _race(fns, (bp,), b * c.n_steps, rounds))
            print("  build (lower + compile): " + ", ".join(f"{k} {v:.1f} s" for k, v in build.items()), flush=True)


def part_options(rounds):
    v = {"reproducible": ("xla", "xla", REPRO),
         "vector width 512": ("xla", "xla", {**REPRO, "xla_cpu_prefer_vector_width": 512}),
         "region analysis": ("xla", "xla", {**REPRO, "xla_cpu_copy_insertion_use_region_analysis": True}),
         "concurrency scheduler": ("xla", "xla", {**REPRO, "xla_cpu_enable_concurrency_optimized_scheduler": True}),
         "max isa AVX": ("xla", "xla", {**REPRO, "xla_cpu_max_isa": "AVX"}),
         "multi-output fusion": ("xla", "xla", {**REPRO, "xla_cpu_use_multi_output_fusion": True})}
    for dtype, b in (("float64", 64), ("float64", 8192), ("float32", 8192)):
        _print(f"options, {dtype} B={b}", _variants(dtype, b, v, rounds))


def part_rates(rounds):
    for b in (1024, 8192):
        bp, cfg, n = _workload("float64", b)
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
        _print(f"rate, float64 B={b}, cpus {cpus}",
               _race({"components": _compile(cfg, bp, REPRO)}, (bp,), b * n, rounds))


def part_bits(rounds):
    p, cfg = scenario("joint", horizon=0.5, dt=1e-3, integrator="semi_implicit", engine="components", codegen="xla")

    def batch(B):
        bp = broadcast_params(p, B)
        q0 = np.asarray(bp.init.q0).copy()
        q0[:, 0, 0] += np.arange(B) * 1e-3  # setting k is the same in every batch
        return bp._replace(init=bp.init._replace(q0=jnp.asarray(q0)))

    ref = np.asarray(sim.simulate_batch(batch(1024), cfg).final.q)
    for B in (2, 3, 4, 7, 8, 12, 15, 16, 17, 24, 31, 32, 33, 64, 128, 1000):
        x = np.asarray(sim.simulate_batch(batch(B), cfg).final.q)
        print(f"bits, codegen xla, B={B}: settings differing from B=1024: "
              f"{[k for k in range(B) if not np.array_equal(x[k], ref[k])]}", flush=True)


def part_segments(rounds):
    from smojax.studies import executor as ex
    from smojax.studies.plan import load

    sw = load(os.path.join(HERE, "sweep_10k_components.toml"))
    rows = np.arange(5000)
    orig = sim.compile_segmented

    def run(segments):
        if segments is None:
            return ex.run_chunk(sw, rows, 5000)
        ex.compile_segmented = lambda cfg, batched=True, devices=None: orig(cfg, batched, segments, devices)
        try:
            return ex.run_chunk(sw, rows, 5000, on_progress=lambda _: None)
        finally:
            ex.compile_segmented = orig

    modes = {"one piece": None, "20 segments": 20, "5 segments": 5}
    for s in modes.values():
        run(s)
    best = {k: float("inf") for k in modes}
    for _ in range(rounds):
        for k, s in modes.items():
            t0 = time.perf_counter()
            run(s)
            best[k] = min(best[k], time.perf_counter() - t0)
    print("segments, one 5000-setting chunk: " + ", ".join(f"{k} {v:.2f} s" for k, v in best.items()), flush=True)


_LEAVES = 64


def _coupled(xs):
    """Each new leaf from three others: a small affine-bilinear map of ``_LEAVES`` leaves."""
    return [xs[k] + 1e-3 * (xs[(7 * k + 1) % _LEAVES] * xs[(13 * k + 5) % _LEAVES] - 0.5 * xs[k])
            for k in range(_LEAVES)]


def _grouped(xs):
    return tuple(jnp.stack(xs[i:i + 8]) for i in range(0, _LEAVES, 8))


def part_outputs(rounds):
    steps = 2000

    def separate(x0):
        return lax.scan(lambda c, _: (tuple(_coupled(list(c))), None), x0, None, length=steps)[0]

    def groups(g0):  # eight (8, ...) stacks
        return lax.scan(lambda g, _: (_grouped(_coupled([a[r] for a in g for r in range(8)])), None), g0, None,
                        length=steps)[0]

    def pairs(z0):  # 32 complex leaves, each holding two real ones (real and imaginary part: exact)
        def body(z, _):
            new = _coupled([part for c in z for part in (lax.real(c), lax.imag(c))])
            return tuple(lax.complex(new[i], new[i + 1]) for i in range(0, _LEAVES, 2)), None
        return lax.scan(body, z0, None, length=steps)[0]

    for b in (64, 1024):
        x = jnp.asarray(np.random.default_rng(0).uniform(-1.0, 1.0, (_LEAVES, b)))
        args = {"64 arrays": (tuple(x), separate, False), "8 stacks of 8": (tuple(x.reshape(8, 8, b)), groups, False),
                "8 stacks of 8, per setting under vmap": (tuple(g.T for g in x.reshape(8, 8, b)), groups, True),
                "32 complex pairs": (tuple(lax.complex(x[i], x[i + 1]) for i in range(0, _LEAVES, 2)), pairs, False)}
        fns, outs = {}, {}
        for name, (a, f, per_setting) in args.items():
            fn = jax.vmap(f) if per_setting else f
            fns[name] = jax.jit(fn).lower(a).compile(compiler_options=REPRO)
            out = jax.block_until_ready(fns[name](a))
            flat = np.stack([np.asarray(v) for v in out])  # (8 or 64, ...) or per setting (8, B, 8)
            if np.iscomplexobj(flat):  # (32, B) complex -> (64, B): real and imaginary parts interleaved
                flat = np.stack([flat.real, flat.imag], axis=1)
            outs[name] = flat.transpose(0, 2, 1).reshape(_LEAVES, b) if per_setting else flat.reshape(_LEAVES, b)
        bound = {name: functools.partial(f, args[name][0]) for name, f in fns.items()}
        best = _race(bound, (), b * steps, rounds)
        same = all(np.array_equal(outs[k], outs["64 arrays"]) for k in outs)
        _print(f"outputs, float64 B={b} (results {'bit for bit the same' if same else 'DIFFER'})", best)


SWEEP_10K_KEEP = ("t_settle_s", "eps_ss_mm", "eps_d_mm", "eps_peak_mm", "iae_task_mm_s", "tv_tau_Nm",
                  "obs_err_max_Nm", "effort_N2m2s")  # benchmarks/sweep_10k.toml's [metrics] keep


def part_metrics(rounds):
    """All metrics against ``SimConfig.metrics`` = sweep_10k's keep and = the settling time alone, on
    sweep_10k's step (S1, task SMOBC, dt = 2 ms) and on the joint workload, both step forms."""
    sel = {"all metrics": None, "sweep_10k keep": SWEEP_10K_KEEP, "t_settle_s only": ("t_settle_s",)}
    for engine in ("components", "reference"):
        for work in ("s1", "joint"):
            for b in (64, 2500):
                if work == "joint":
                    bp, cfg, n = _workload("float64", b, engine)
                else:
                    n = int(min(3000, max(200, 2e6 // b)))
                    p, cfg = scenario("s1", horizon=n * 2e-3, dt=2e-3, engine=engine, plant_errors=False,
                                      saturation=False)
                    bp = broadcast_params(p, b)
                fns = {k: _compile(dataclasses.replace(cfg, metrics=m), bp, REPRO) for k, m in sel.items()}
                _print(f"metrics, {engine}, {work}, float64 B={b}", _race(fns, (bp,), b * n, rounds))


def part_devices(rounds):
    """One program per host device (a ``jit`` program compiled for each device, the sweep
    executor's layout until it moved to one program) against the batch sharded over all of them
    in one ``shard_map`` program (``smojax.compile(..., devices=...)``, compiled once): the first
    call's time (compilation included), whether the bits agree, and the rates."""
    devs = tuple(jax.devices())

    def per_device(tree):
        per = jax.tree_util.tree_leaves(tree)[0].shape[0] // len(devs)
        return [jax.device_put(jax.tree_util.tree_map(lambda x, i=i: x[i * per:(i + 1) * per], tree), d)
                for i, d in enumerate(devs)]
    for engine in ("components", "reference"):
        for b in (64, 256, 1024, 5000):
            n = int(min(3000, max(200, 4e6 // b)))
            p, cfg = scenario("s1", horizon=n * 2e-3, dt=2e-3, engine=engine, plant_errors=False, saturation=False)
            bp = broadcast_params(p, b)
            q0 = np.asarray(bp.init.q0).copy()
            q0[:, 0, 0] += np.arange(b) * 1e-4  # every setting different
            bp = bp._replace(init=bp.init._replace(q0=q0))
            sim._cached.cache_clear()
            f, g = sim.compile(cfg, True), sim.compile(cfg, True, devs)
            parts, whole = per_device(bp), sim.shard(bp, devs)
            runs = {"per-device programs": lambda: [f(x) for x in parts], "one shard_map program": lambda: g(whole)}
            first = {}
            for k, r in runs.items():
                t0 = time.perf_counter()
                out = jax.block_until_ready(r())
                first[k] = time.perf_counter() - t0
                if k.startswith("per"):
                    ref = jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(v) for v in a]), *out)
                else:
                    same = all(np.asarray(u).tobytes() == np.asarray(v).tobytes()
                               for u, v in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)))
            best = {k: 0.0 for k in runs}
            for _ in range(rounds):
                for k, r in runs.items():
                    t0 = time.perf_counter()
                    jax.block_until_ready(r())
                    best[k] = max(best[k], b * n / (time.perf_counter() - t0))
            _print(f"devices {len(devs)}, {engine}, S1, float64 B={b} (first calls "
                   + ", ".join(f"{v:.2f} s" for v in first.values()) + f"; bits {'equal' if same else 'DIFFER'})", best)


def _timed(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


@contextlib.contextmanager
def _counting_batch_passes():
    """Counts the jaxprs JAX's batching interpreter batches, by the rule that asks (``lax.scan``'s
    body, ``lax.cond``'s branches): a wrapper around JAX's internal ``batch_jaxpr`` (benchmark only)."""
    from jax._src.interpreters import batching

    counts, orig = {"scan": 0, "cond": 0}, batching.batch_jaxpr

    def counted(closed_jaxpr, axis_data, in_batched, instantiate):
        caller = sys._getframe(1)
        rule = "scan" if caller.f_code.co_name == "_scan_batching_rule" else (
            "cond" if caller.f_code.co_filename.endswith("conditionals.py") else None)
        if rule:
            counts[rule] += 1
        return orig(closed_jaxpr, axis_data, in_batched, instantiate)

    batching.batch_jaxpr = counted
    try:
        yield counts
    finally:
        batching.batch_jaxpr = orig


def part_build(rounds):
    """Where building a program goes, S1 and the joint workload in both step forms (B = 64,
    float64, 0.2 s horizon; best of ``rounds``, every cache cleared before each): tracing the
    single-setting run to a jaxpr, then under one ``vmap`` (one axis) and under two (the
    component form's rows, ``smojax.engine.rows``); ``lower`` and XLA's ``compile`` of the
    batched program with its rows, with one axis, and with its rows and ``task.k5`` the only
    batched leaf (``shared``: the others shared, as in a sweep; ``in_axes``), and each of those
    programs' lines of compiled HLO; and what tracing one operation costs
    written with ``jax.Array`` operators (``jnp``'s jitted ufuncs) or with ``lax`` directly."""
    from smojax import batch_axes
    from smojax.engine import rows
    from smojax.engine.axes import take_shared

    applies = rows.applies
    for scen in ("s1", "joint"):
        for engine in ("reference", "components"):
            p, cfg = scenario(scen, horizon=0.2, engine=engine)
            g = lambda q, cfg=cfg: sim.run(q, cfg).metrics  # noqa: E731
            bp = broadcast_params(p, 64)
            bp2 = jax.tree_util.tree_map(lambda x: x.reshape((4, 16) + x.shape[1:]), bp)
            best, counts, lines = {}, {}, {}
            for _ in range(rounds):
                for name, fn, arg in (("trace", g, p), ("vmap", jax.vmap(g), bp),
                                      ("vmap(vmap)", jax.vmap(jax.vmap(g)), bp2)):
                    jax.clear_caches()
                    with _counting_batch_passes() as passes:
                        best[name] = min(best.get(name, 1e9), _timed(lambda: jax.make_jaxpr(fn)(arg)))
                    if name != "trace":
                        counts[name] = passes
                for layout in ("rows", "one axis", "shared"):
                    rows.applies = applies if layout != "one axis" else (lambda *a: False)
                    sim._cached.cache_clear()
                    jax.clear_caches()
                    ia = batch_axes(p, ["task.k5"]) if layout == "shared" else 0
                    fn = sim.compile(cfg, True, in_axes=ia)
                    t0 = time.perf_counter()
                    lo = fn.lower(take_shared(bp, ia) if layout == "shared" else bp)
                    t1 = time.perf_counter()
                    lines[layout] = lo.compile().as_text().count("\n")
                    t2 = time.perf_counter()
                    best[f"lower[{layout}]"] = min(best.get(f"lower[{layout}]", 1e9), t1 - t0)
                    best[f"compile[{layout}]"] = min(best.get(f"compile[{layout}]", 1e9), t2 - t1)
            rows.applies = applies
            sim._cached.cache_clear()
            print(f"build {scen} {engine}: " + "  ".join(f"{k} {v:.2f} s" for k, v in best.items()), flush=True)
            print(f"build {scen} {engine}, lines of compiled HLO: "
                  + "  ".join(f"{k} {v}" for k, v in lines.items()), flush=True)
            print(f"build {scen} {engine}, jaxprs batched (scan bodies, cond branches): "
                  + "  ".join(f"{k} {c['scan']}, {c['cond']}" for k, c in counts.items()), flush=True)

    def ops(x, y):
        for _ in range(2000):
            x = x * y + y
        return x

    def prims(x, y):
        for _ in range(2000):
            x = lax.add(lax.mul(x, y), y)
        return x

    for name, f, shape in (("operators", ops, ()), ("lax", prims, ()), ("operators, vmap", jax.vmap(ops), (8,)),
                           ("lax, vmap", jax.vmap(prims), (8,))):
        t = min(_timed(lambda: (jax.clear_caches(), jax.make_jaxpr(f)(jnp.ones(shape), jnp.ones(shape))))
                for _ in range(rounds))
        print(f"build: tracing one operation, {name}: {t / 4000 * 1e6:.0f} us", flush=True)


def part_optlevel(rounds):
    """XLA's backend (LLVM) optimisation level 3 (its default), 2, 1 and 0 on top of the
    reproducible code generation: XLA's compile time (wall and process CPU; best of ``rounds``)
    and the rate, both step forms, the benchmark workload at B = 1024."""
    for engine in ("reference", "components"):
        bp, cfg, n = _workload("float64", 1024, engine)
        compiled, line = {}, []
        for level in (3, 2, 1, 0):
            opts = {**REPRO, "xla_backend_optimization_level": level}
            lo = jax.jit(jax.vmap(functools.partial(sim.run, cfg=cfg))).lower(bp)
            best = (1e9, 1e9)
            for _ in range(rounds):
                c0, t0 = time.process_time(), time.perf_counter()
                compiled[f"O{level}"] = lo.compile(compiler_options=opts)
                best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
            line.append(f"O{level} {best[0]:.2f} s ({best[1]:.2f} s CPU)")
        print(f"optlevel {engine}, XLA compile: " + "  ".join(line), flush=True)
        _print(f"optlevel {engine}, rate B=1024", _race(compiled, (bp,), 1024 * n, rounds))


def part_simulate(rounds):
    """``simulate``'s batch of two made and taken apart by one eager operation per leaf (as it
    is) against two small jitted functions: the first and a second call of seven configurations
    whose programs are compiled beforehand, the two ways alternated (``rounds`` is not used)."""
    from smojax.engine import simulate as S

    def eager(p, cfg):
        out = S.compile(cfg, True)(S.broadcast_params(p, S.SINGLE_AS_BATCH))
        return jax.tree_util.tree_map(lambda x: x[0], out)

    as_batch = jax.jit(lambda p: S.broadcast_params(p, S.SINGLE_AS_BATCH))
    first_row = jax.jit(lambda out: jax.tree_util.tree_map(lambda x: x[0], out))

    def jitted(p, cfg):
        return first_row(S.compile(cfg, True)(as_batch(p)))

    ways = {"eager (as it is)": eager, "jitted helpers": jitted}
    first, second = dict.fromkeys(ways, 0.0), dict.fromkeys(ways, 0.0)
    cases = [("s1", {}), ("joint", {}), ("joint", dict(horizon=0.2, save_every=10)), ("s2", dict(horizon=0.15)),
             ("task", dict(save_every=5)), ("joint", dict(controller="nac")), ("s1", dict(controller="pd"))]
    for k, (name, kw) in enumerate(cases):
        p, cfg = scenario(name, **{"horizon": 0.1, **kw})
        jax.block_until_ready(S.compile(cfg, True)(S.broadcast_params(p, S.SINGLE_AS_BATCH)))
        for way in (list(ways) if k % 2 else list(ways)[::-1]):
            for acc in (first, second):
                acc[way] += _timed(lambda: jax.block_until_ready(ways[way](p, cfg)))
        a, b = (jax.tree_util.tree_leaves(f(p, cfg)) for f in ways.values())
        assert all(np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(a, b))
    for way in ways:
        print(f"simulate, {way}: first calls {first[way]:.3f} s, second calls {second[way]:.3f} s "
              f"(seven configurations)", flush=True)


def part_tiles(rounds):
    """A large batch in one pass and in tiles (:mod:`smojax.engine.rows`), as smojax compiles the
    component form, on every device this process has (shard over them when there are several);
    then, one pass, the rate against the batch size (the caches)."""
    from smojax.engine import rows

    devices = tuple(jax.devices()) if len(jax.devices()) > 1 else None
    one_tile = rows._ONE_TILE

    def build(c, bp, tiles):
        rows._ONE_TILE = one_tile if tiles else 10**9
        sim._cached.cache_clear()
        try:
            return sim.compile(c, batched=True, devices=devices).lower(bp).compile()
        finally:
            rows._ONE_TILE = one_tile
            sim._cached.cache_clear()

    def batch(p, b):
        bp = broadcast_params(p, b)
        return sim.shard(bp, devices) if devices else bp

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"tiles: {len(devices or (0,))} device(s), {cores} core(s) for this process", flush=True)
    for name in ("s1", "joint"):
        for dtype in ("float64", "float32"):
            p, c = scenario(name, horizon=0.2, dtype=dtype, engine="components")
            bp = batch(p, 8192)
            fns = {"one pass": build(c, bp, False), "tiles": build(c, bp, True)}
            a, b = (jax.tree_util.tree_leaves(f(bp)) for f in fns.values())
            same = all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in zip(a, b))
            _print(f"tiles, {name} {dtype} B=8192 (bits {'the same' if same else 'DIFFER'})",
                   _race(fns, (bp,), 8192 * c.n_steps, rounds))
    p, c = scenario("s1", horizon=0.2, engine="components")
    rates = {}
    for b in (256, 1024, 2560, 4096, 8192):
        bp = batch(p, b)
        rates[f"B={b}"] = _race({"x": build(c, bp, False)}, (bp,), b * c.n_steps, rounds)["x"]
    _print("one pass, s1 float64, by batch size", rates)


def _swept_batch(p, batched, b: int):
    """``(in_axes, full, shared)`` for ``b`` distinct settings of ``p``: each leaf named in
    ``batched`` scaled by 0.5-1.5 per setting (seed 0), ``full`` with every leaf batched and
    ``shared`` the same batch with the other leaves shared (``in_axes``)."""
    from smojax import batch_axes, get_leaf, set_leaf
    from smojax.engine.axes import take_shared

    axes = batch_axes(p, batched)
    rng = np.random.default_rng(0)
    full = broadcast_params(p, b)
    for leaf in batched:
        x = np.asarray(get_leaf(full, leaf))
        full = set_leaf(full, leaf, jnp.asarray(x * rng.uniform(0.5, 1.5, (b,) + (1,) * (x.ndim - 1))))
    return axes, full, take_shared(full, axes)


def part_shared(rounds):
    """Every leaf batched against the swept leaves alone, shared parameters (``in_axes``)."""
    for name, batched in (("s1", ("task.k4c", "task.k5")), ("joint", ("init.q0", "init.qd0"))):
        for engine in ("components", "reference"):
            for b in (64, 2560, 8192):
                kw = dict(dt=2e-3, metrics=SWEEP_10K_KEEP) if name == "s1" else dict(dt=1e-3)
                n = int(min(1000, max(100, 4e6 // b)))
                p, c = scenario(name, horizon=n * kw["dt"], engine=engine, plant_errors=False, saturation=False, **kw)
                axes, full, shared = _swept_batch(p, batched, b)
                sim._cached.cache_clear()
                f_full, f_shared = sim.compile(c, True), sim.compile(c, True, in_axes=axes)
                a, s_ = (jax.tree_util.tree_leaves(f(x).final) for f, x in ((f_full, full), (f_shared, shared)))
                rel = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))) / (np.max(np.abs(np.asarray(x))) + 1e-300))
                          for x, y in zip(a, s_))  # per leaf, relative to the leaf's largest magnitude
                best = {}
                for _ in range(rounds):
                    for k, f, x in (("every leaf batched", f_full, full), ("shared", f_shared, shared)):
                        t0 = time.perf_counter()
                        jax.block_until_ready(f(x))
                        best[k] = max(best.get(k, 0.0), b * n / (time.perf_counter() - t0))
                _print(f"shared, {name} {engine} B={b} (final state: largest difference {rel:.1e} of a leaf's scale)", best)
                sim._cached.cache_clear()


def part_logs(rounds):
    """The powers' float64 logarithms held in kernels of their own (the default from
    ``components.HELD_LOGS_ROWS`` rows per kernel) against left in their powers' kernels, at
    every batch size: S1 as sweep_10k runs it (``task.k4c``, ``task.k5`` batched, its metrics,
    dt = 2 ms) and the joint workload (``init.q0`` batched), B = 64 / 256 / 1024 / 2048, both
    variants compiled side by side; and whether the two give the same bits. Run it under
    ``taskset -c 1`` for per-core rates, and with ``--cpu-loops whole`` for loops compiled whole."""
    from smojax.engine import components, rows, runtime

    decide = components.holds_logs
    whole = runtime.cpu_loops() == "whole"
    for name, batched in (("s1", ("task.k4c", "task.k5")), ("joint", ("init.q0",))):
        for b in (64, 256, 1024, 2048):
            kw = dict(dt=2e-3, metrics=SWEEP_10K_KEEP) if name == "s1" else dict(dt=1e-3)
            n = int(min(1000, max(100, 4e6 // b)))
            p, c = scenario(name, horizon=n * kw["dt"], engine="components", **kw)
            axes, _, arg = _swept_batch(p, batched, b)
            fns, outs = {}, {}
            for k, held in (("in their powers", False), ("held", True)):
                components.holds_logs = lambda held=held: held
                sim._cached.cache_clear()
                fns[k] = sim.compile(c, True, in_axes=axes)
                outs[k] = jax.tree_util.tree_leaves(fns[k](arg))
            components.holds_logs = decide
            sim._cached.cache_clear()
            same = all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in zip(*outs.values()))
            best = {}
            for _ in range(rounds):
                for k, f in fns.items():
                    t0 = time.perf_counter()
                    jax.block_until_ready(f(arg))
                    best[k] = max(best.get(k, 0.0), b * n / (time.perf_counter() - t0))
            default = "held" if whole or b >= components.HELD_LOGS_ROWS * rows.WIDTH else "in their powers"
            _print(f"logs, {name} B={b} (default: {default}; "
                   f"bits {'the same' if same else 'differ'})", best)


def part_bookkeeping(rounds):
    """sweep_10k's step as a sweep compiles it (S1, task SMOBC, dt = 2 ms, its eight metrics,
    ``task.k4c`` and ``task.k5`` batched, every other leaf shared; rows, tiles) with and without
    its metric accumulator and its status stage (``components.make_step``'s ``without``, as
    ``benchmarks/bookkeeping.py`` measures the joint workload): what sweep_10k's run would gain
    without its bookkeeping."""
    from smojax.engine import components

    eng = sim._ENGINES["components"]
    variants = {"step": (), "without metrics": ("metrics",), "without status": ("status",),
                "without both": ("metrics", "status")}
    for b in (64, 2560):
        n = int(min(1000, max(100, 4e6 // b)))
        p, c = scenario("s1", horizon=n * 2e-3, dt=2e-3, metrics=SWEEP_10K_KEEP, engine="components",
                        plant_errors=False, saturation=False)  # as the sweep file compiles them out
        axes, _, shared = _swept_batch(p, ("task.k4c", "task.k5"), b)
        fns = {}
        try:
            for name, without in variants.items():
                sim._ENGINES["components"] = eng._replace(
                    make_step=functools.partial(components.make_step, without=without))
                sim._cached.cache_clear()
                fns[name] = sim.compile(c, True, in_axes=axes)
                jax.block_until_ready(fns[name](shared))  # compiled now, with this variant's step
        finally:
            sim._ENGINES["components"] = eng
            sim._cached.cache_clear()
        _print(f"bookkeeping, sweep_10k's step (s1), float64 B={b}", _race(fns, (shared,), b * n, rounds))


PARTS = {"costs": part_costs, "elementary": part_elementary, "kinds": part_kinds, "options": part_options, "rates": part_rates,
         "bits": part_bits, "segments": part_segments, "outputs": part_outputs, "metrics": part_metrics, "devices": part_devices,
         "build": part_build, "optlevel": part_optlevel, "simulate": part_simulate, "tiles": part_tiles,
         "shared": part_shared, "logs": part_logs, "bookkeeping": part_bookkeeping}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", nargs="+", choices=list(PARTS), default=list(PARTS))
    ap.add_argument("--rounds", type=int, default=3)
    _kernels.add_option(ap)
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error(f"--rounds: got {args.rounds}; allowed: an integer >= 1")
    if {"segments", "devices"} & set(args.part):
        use_host_devices()  # the sweep executor's devices; the other parts run on one device
    print(f"devices: {len(jax.devices())} x {jax.devices()[0].platform}, cores: {os.cpu_count()}")
    for name in args.part:
        PARTS[name](args.rounds)


if __name__ == "__main__":
    main()
