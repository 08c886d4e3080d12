"""How fast can XLA on this CPU run the step at all? The engine against its own mathematics
written out in scalar components, in several data layouts.

Usage::

    python benchmarks/ceiling.py [--steps N] [--json FILE]

Same workload as ``benchmarks/throughput.py`` (Section 4.1's closed loop, joint-space
passive SMOBC, semi-implicit scheme at dt = 1 ms), at B = 64 and 8192, float64 and float32.
Compared in one process:

* ``engine``: ``simulate_batch`` with the default engine (pair arrays ``(robot, joint)`` per
  setting, one outer ``vmap``; metrics and status included), and ``engine_components``: the
  step in component form (``SimConfig(engine="components")``), both with the default
  ``codegen = "reproducible"``; ``engine_components[xla]`` with XLA's default code generation;
  ``engine_components[shared]``: the component form with one parameter set for the batch
  (only the initial state batched: ``in_axes``, :func:`smojax.batch_axes`; the hand-written
  rows below broadcast their parameters to the batch, so this row can pass their ceiling);
* ``xla_scalar``: the hand-written step of ``benchmarks/_reference.py`` (scalar components,
  no metrics) traced with ``jax.numpy`` instead of NumPy and run in one ``jit(scan)``, in
  three layouts of each component: ``(B,)`` per robot (struct of arrays), ``(B, 2)`` (the
  robot axis minor, which is what an outer ``vmap`` over settings of per-robot components
  gives), ``(2, B)`` (robot axis major);
* ``xla_scalar_tuned``: the ``(B,)`` layout with ``|x|^a`` as ``exp(a log|x|)`` and the
  joint angles' sines and cosines carried from the previous step (so XLA evaluates each
  once instead of once per consuming fusion), with XLA's default code generation and with
  ``codegen = "reproducible"`` (``[B,reproducible]``); and the same in the ``(2, B)`` layout
  (``[2B]``: both robots in every kernel); ``[...,poly]``: with the vectorisable float64 ``sin``,
  ``cos`` and ``log`` of :mod:`smojax._elementary` that the component form runs, in place of
  XLA's float64 functions (library calls per element; in float32 the same functions);
  ``[2Bv,...]``: the ``(2, B)`` arrays again, written as one robot's code ``vmap``-ped over a
  named robot axis outside the batch, the other robot's values taken by ``lax.all_gather``
  and a selection by lane (a form in which a component step could hold both robots in every
  kernel; the same step: tests/test_benchmark_reference.py);
* ``numpy``: the same hand-written step on NumPy arrays (single-threaded).

Each row also reports its fraction of the ceiling: the fastest of the tuned rows. The tuned
rows ``[2B,shared]`` and ``[B,shared]`` hold one parameter set for the batch (``(2, 1)`` per
parameter, broadcast by the arithmetic); the rows named ``shared`` are measured against the
fastest of every tuned row, shared or not (the shared-parameter ceiling).
Also printed: XLA's op statistics of the optimised step (fusions, batched dots,
reductions, and the number of sine/cosine/power ops after fusion, i.e. with XLA's
duplication into consumer fusions).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import time
import types

import jax

sys.path.insert(0, os.path.dirname(__file__))
import _kernels  # noqa: E402

KERNELS = _kernels.setup()  # --cpu-kernels and --cpu-loops, before any JAX computation
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
import _reference as ref  # noqa: E402

from smojax import batch_axes, broadcast_params, scenario, simulate_batch  # noqa: E402
from smojax.engine.axes import take_shared  # noqa: E402
from smojax import compile as compile_run  # noqa: E402
from smojax.engine.codegen import jit as jit_codegen  # noqa: E402
from smojax.engine.simulate import _scan_steps  # noqa: E402  (the step index carried, as the engine's loops do)
from smojax import _elementary  # noqa: E402

DT = 1e-3


def _numpy_like(poly: bool):
    """``jax.numpy`` with smojax's elementary functions of kind ``"vectorised"`` (with ``poly``)
    or ``"xla"`` for ``sin``/``cos``/``log`` (:mod:`smojax._elementary`), and ``sincos``."""
    kind = "vectorised" if poly else "xla"
    ns = types.SimpleNamespace(**{k: getattr(jnp, k) for k in dir(jnp) if not k.startswith("_")})
    ns.sincos = lambda x: _elementary.sincos(x, kind)
    ns.sin = lambda x: _elementary.sin(x, kind)
    ns.cos = lambda x: _elementary.sincos(x, kind)[1]
    ns.log = lambda x: _elementary.log(x, kind)
    return ns


def _jax_reference(pow_explog: bool, poly: bool = False) -> types.ModuleType:
    """``_reference`` re-executed with ``np`` bound to ``jax.numpy`` (:func:`_numpy_like`)."""
    with open(ref.__file__) as f:
        src = f.read()
    mod = types.ModuleType("_reference_jax")
    exec(compile(src, ref.__file__, "exec"), mod.__dict__)
    xp = _numpy_like(poly)
    mod.np = xp
    if pow_explog:
        mod._pow = lambda x, a: jnp.where(x > 0, jnp.exp(a * xp.log(jnp.where(x > 0, x, 1.0))), 0.0)
    return mod


def _hlo_stats(compiled) -> dict:
    txt = compiled.as_text()
    ops = collections.Counter(re.findall(r"= \S+ ([a-z][\w-]*)\(", txt))
    return {"fusions": ops["fusion"], "dots": ops["dot"], "reduces": ops["reduce"],
            "concatenates": ops["concatenate"], "sin_cos_ops": ops["sine"] + ops["cosine"],
            "power_ops": ops["power"]}


def _best(f, args, reps=3) -> float:
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def bench_engine(B, dtype, n, engine="reference", codegen="reproducible", shared=False):
    p, cfg = scenario("joint", horizon=n * DT, dt=DT, integrator="semi_implicit", dtype=dtype,
                      plant_errors=False, saturation=False, engine=engine, codegen=codegen)
    bp = broadcast_params(p, B)
    in_axes = 0
    if shared:
        in_axes = batch_axes(p, ("init.q0", "init.qd0"))
        bp = take_shared(bp, in_axes)
    w = _best(lambda q: simulate_batch(q, cfg, in_axes=in_axes), (bp,))
    return B * n / w, _hlo_stats(compile_run(cfg, batched=True, in_axes=in_axes).lower(bp).compile())


def scalar_program(B, dtype, n, layout, tuned=False, codegen="xla", shared=False, poly=False):
    """``(f, (S, P))``: the hand-written step's ``n``-step run in ``layout`` (``"B"``, ``"B2"``,
    ``"2B"``; ``"2Bv"`` needs ``tuned``), compiled, and its arguments for ``B`` settings."""
    if layout == "2Bv" and not tuned:
        raise ValueError("scalar_program: layout '2Bv' carries the sines (tuned=True); got tuned=False")
    m = _jax_reference(pow_explog=tuned, poly=poly)
    p, _ = scenario("joint")
    P = [np.asarray(x, dtype) for x in ref.params_from(p)]
    s = [np.asarray(x, dtype) for x in ref.initial_state(p, B, dtype)]
    if shared:  # one parameter set for the batch: (2, 1) per parameter, broadcast by the arithmetic
        P = tuple(jnp.asarray(x)[:, None] for x in P)
        S = tuple(jnp.asarray(x) for x in s) if layout == "B" else tuple(
            jnp.stack([jnp.asarray(s[i]), jnp.asarray(s[i + 6])], 0) for i in range(6))
    elif layout == "B":
        P = tuple(jnp.broadcast_to(jnp.asarray(x)[:, None], (2, B)) for x in P)
        S = tuple(jnp.asarray(x) for x in s)
    elif layout == "B2":
        P = tuple(jnp.broadcast_to(jnp.asarray(x)[None, :], (B, 2)) for x in P)
        S = tuple(jnp.stack([jnp.asarray(s[i]), jnp.asarray(s[i + 6])], 1) for i in range(6))
    else:  # "2B", "2Bv": the robot axis leading
        P = tuple(jnp.broadcast_to(jnp.asarray(x)[:, None], (2, B)) for x in P)
        S = tuple(jnp.stack([jnp.asarray(s[i]), jnp.asarray(s[i + 6])], 0) for i in range(6))
    def trig(a, b):
        (sa, ca), (sb, cb) = m.np.sincos(a), m.np.sincos(b)
        return ca, sa, cb, sb

    def run(S, P):
        def body(c, k):
            t = k.astype(dtype) * DT
            if layout == "B":
                st, ta, tb = c if tuned else (c, None, None)
                qa1, qa2, wa1, wa2, dla1, dla2, qb1, qb2, wb1, wb2, dlb1, dlb2 = st
                a = m._semi_implicit(t, DT, P, 0, qa1, qa2, wa1, wa2, qb1, qb2, wb1, wb2, dla1, dla2, ta)
                b = m._semi_implicit(t, DT, P, 1, qb1, qb2, wb1, wb2, qa1, qa2, wa1, wa2, dlb1, dlb2, tb)
                new = a + b
                return ((new, trig(new[0], new[1]), trig(new[6], new[7])) if tuned else new), None
            o = (lambda x: x[:, ::-1]) if layout == "B2" else (lambda x: x[::-1])
            st, tr = c if tuned else (c, None)
            q1, q2, w1, w2, d1, d2 = st
            new = m._semi_implicit(t, DT, P, slice(None), q1, q2, w1, w2, o(q1), o(q2), o(w1), o(w2), d1, d2, tr)
            return ((new, trig(new[0], new[1])) if tuned else new), None

        if tuned:
            c0 = (S, trig(S[0], S[1]), trig(S[6], S[7])) if layout == "B" else (S, trig(S[0], S[1]))
        else:
            c0 = S
        return _scan_steps(body, c0, n)[0]

    def run_lanes(S, P):
        """``2Bv``: one robot's code, ``vmap``-ped over a named robot axis of 2 (outermost, so
        leading in memory as in ``2B``), the other robot's values exchanged by ``all_gather``
        and a selection by lane (under ``vmap``, ``lax.ppermute`` becomes a ``gather`` per
        exchanged value, which XLA's CPU kernels ran at 0.90-0.96x)."""
        def lane(S, P):
            Pl = tuple(x[None] for x in P)  # indexed by robot 0: this lane's parameters

            def swap(x):
                both = jax.lax.all_gather(x, "robot")
                return jnp.where(jax.lax.axis_index("robot") == 0, both[1], both[0])

            def body(c, k):
                (q1, q2, w1, w2, d1, d2), tr = c
                new = m._semi_implicit(k.astype(dtype) * DT, DT, Pl, 0, q1, q2, w1, w2, swap(q1), swap(q2), swap(w1), swap(w2),
                                       d1, d2, tr)
                return (new, trig(new[0], new[1])), None

            return _scan_steps(body, (S, trig(S[0], S[1])), n)[0]

        return jax.vmap(lane, axis_name="robot")(S, P)

    return jit_codegen(run_lanes if layout == "2Bv" else run, codegen), (S, P)


def bench_xla_scalar(B, dtype, n, layout, tuned=False, codegen="xla", shared=False, poly=False):
    f, args = scalar_program(B, dtype, n, layout, tuned, codegen, shared, poly)
    w = _best(f, args)
    return B * n / w, _hlo_stats(f.lower(*args).compile())


def bench_numpy(B, dtype, n):
    p, _ = scenario("joint")
    P = tuple(np.asarray(x, dtype=dtype) for x in ref.params_from(p))
    s = ref.initial_state(p, B, dtype)
    n = max(20, n // 10)
    t0 = time.perf_counter()
    ref.run_numpy(P, s, dtype(DT), n, ref.SCHEMES["semi_implicit"])
    return B * n / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300, help="steps per timed run (default 300)")
    ap.add_argument("--json", help="write the records to this file")
    _kernels.add_option(ap)
    args = ap.parse_args()
    print(f"device: {jax.devices()[0].platform} x{len(jax.devices())}, cores: {os.cpu_count()}")
    records = []
    for dtype_name in ("float64", "float32"):
        dtype = np.dtype(dtype_name).type
        for B in (64, 8192):
            base = bench_numpy(B, dtype, args.steps)
            rows = [("numpy", base, {})]
            rows.append(("engine",) + bench_engine(B, dtype_name, args.steps))
            rows.append(("engine_components",) + bench_engine(B, dtype_name, args.steps, "components"))
            rows.append(("engine_components[xla]",) + bench_engine(B, dtype_name, args.steps, "components", "xla"))
            rows.append(("engine_components[shared]",) + bench_engine(B, dtype_name, args.steps, "components",
                                                                      shared=True))
            for layout in ("B", "B2", "2B"):
                rows.append((f"xla_scalar[{layout}]",) + bench_xla_scalar(B, dtype, args.steps, layout))
            rows.append(("xla_scalar_tuned[2B]",) + bench_xla_scalar(B, dtype, args.steps, "2B", tuned=True))
            rows.append(("xla_scalar_tuned[B]",) + bench_xla_scalar(B, dtype, args.steps, "B", tuned=True))
            rows.append(("xla_scalar_tuned[B,reproducible]",)
                        + bench_xla_scalar(B, dtype, args.steps, "B", tuned=True, codegen="reproducible"))
            poly = dtype_name == "float64"  # float32: the polynomial kind is XLA's functions anyway
            if poly:
                rows.append(("xla_scalar_tuned[2B,poly]",) + bench_xla_scalar(B, dtype, args.steps, "2B", tuned=True,
                                                                              poly=True))
                rows.append(("xla_scalar_tuned[B,poly]",) + bench_xla_scalar(B, dtype, args.steps, "B", tuned=True,
                                                                             poly=True))
                rows.append(("xla_scalar_tuned[2Bv,poly]",) + bench_xla_scalar(B, dtype, args.steps, "2Bv", tuned=True,
                                                                               poly=True))
            ceiling = max(r[1] for r in rows if r[0].startswith("xla_scalar_tuned"))  # the fastest tuned row
            rows.append(("xla_scalar_tuned[2B,shared]",) + bench_xla_scalar(B, dtype, args.steps, "2B", tuned=True,
                                                                             shared=True))
            rows.append(("xla_scalar_tuned[B,shared]",) + bench_xla_scalar(B, dtype, args.steps, "B", tuned=True,
                                                                           shared=True))
            if poly:
                rows.append(("xla_scalar_tuned[2B,shared,poly]",) + bench_xla_scalar(
                    B, dtype, args.steps, "2B", tuned=True, shared=True, poly=True))
                rows.append(("xla_scalar_tuned[B,shared,poly]",) + bench_xla_scalar(
                    B, dtype, args.steps, "B", tuned=True, shared=True, poly=True))
                rows.append(("xla_scalar_tuned[2Bv,shared,poly]",) + bench_xla_scalar(
                    B, dtype, args.steps, "2Bv", tuned=True, shared=True, poly=True))
            # rows with one parameter set for the batch against the fastest such hand-written row
            ceiling_shared = max(ceiling, max(r[1] for r in rows if "tuned" in r[0] and "shared" in r[0]))
            for impl, rate, stats in rows:
                top = ceiling_shared if "shared" in impl else ceiling
                records.append({"impl": impl, "dtype": dtype_name, "batch": B, "integrator": "semi_implicit",
                                "setting_steps_per_s": rate, "ratio_to_numpy": rate / base,
                                "fraction_of_ceiling": rate / top, "ceiling_params": "shared" if "shared" in impl
                                else "batched", **stats})
                st = ", ".join(f"{k} {v}" for k, v in stats.items())
                print(f"{dtype_name} B={B:5d} {impl:20s} {rate:9.3g} setting-steps/s  {rate / base:5.2f}x numpy  "
                      f"{rate / top:4.2f} of the {'shared-parameter ' if 'shared' in impl else ''}ceiling  {st}",
                      flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f, indent=2)


if __name__ == "__main__":
    main()
