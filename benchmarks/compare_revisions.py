"""Before and after a change: the engine's throughput at two git revisions, interleaved.

Usage::

    python benchmarks/compare_revisions.py BEFORE [AFTER] [--rounds R] [--engine E] [--json FILE]
    python benchmarks/compare_revisions.py BEFORE [AFTER] --sweep FILE [--progress] [--rounds R]

``BEFORE`` and ``AFTER`` are git revisions of this repository (``AFTER`` defaults to the working
tree). Each is checked out into a temporary worktree; then, ``R`` times (default 4), one
process per revision runs the benchmark workload of ``benchmarks/throughput.py`` (joint SMOBC,
semi-implicit, dt = 1 ms, one host device) at B = 64, 1024 and 8192 (``--batches``) in float64 and float32,
the two revisions alternating so that the machine's drift falls on both. Printed: each
round's ratio after / before per row, and their median. On a shared machine a single pair can
be off by 30 % or more; read the medians, and the spread.

With ``--cpu N`` every process runs on CPU ``N`` alone (its affinity set before Python starts,
so XLA's threads share that core): a per-core comparison whose rounds spread by a few per
cent (most within 2 %) where unpinned ones spread by 10 % or more, since neither the other
tenants' load on the other cores nor the way XLA splits a kernel over threads moves it
(docs/performance.md, "Measuring on one core").

Both revisions run XLA's default CPU kernels, as the CLI does by default; ``--cpu-kernels KIND``
gives both another kind, through the ``XLA_FLAGS`` that ``smojax.use_cpu_kernels`` sets (so a
revision without that function gets the same kernels).

With ``--sweep FILE`` each process runs a whole sweep instead, ``smojax sweep FILE --out DIR
--no-plot --no-compile-cache`` (with ``--quiet`` unless ``--progress``), on the host devices
the CLI picks; printed: the wall times, their ratio before / after, and whether the two
revisions' ``results.nc`` agree bit for bit in every variable.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BATCHES = (64, 1024, 8192)


def _rows(batches) -> list:
    return [(dtype, batch) for dtype in ("float64", "float32") for batch in batches]

_CHILD = r"""
import json, sys, time
import jax
engine, rows = sys.argv[1], json.loads(sys.argv[2])
jax.config.update("jax_enable_x64", True)
from smojax import broadcast_params, scenario, simulate_batch
out = {}
for dtype, batch in rows:
    n = int(min(3000, max(200, 2e6 // batch)))
    p, cfg = scenario("joint", horizon=n * 1e-3, dt=1e-3, integrator="semi_implicit", dtype=dtype,
                      plant_errors=False, saturation=False, engine=engine)
    bp = broadcast_params(p, batch)
    jax.block_until_ready(simulate_batch(bp, cfg))
    best = float("inf")
    for _ in range(2):
        t0 = time.perf_counter()
        jax.block_until_ready(simulate_batch(bp, cfg))
        best = min(best, time.perf_counter() - t0)
    out[f"{dtype} B={batch}"] = batch * n / best
print("RESULT " + json.dumps(out))
"""


def _pinned(cpu: int | None):
    """A ``preexec_fn`` that restricts the child to CPU ``cpu`` (``None``: no restriction)."""
    if cpu is None:
        return None
    return lambda: os.sched_setaffinity(0, {cpu})


KERNEL_CHOICES = ("cli", "plain", "fused", "fused-fma", "whole", "fused+whole", "fused-fma+whole")


def _kernel_flags(kernels: str) -> str:
    """The ``XLA_FLAGS`` of a kind of CPU kernels and loops (``smojax.use_cpu_kernels``), which
    every revision's processes honour, with the options or without them; ``""`` for XLA's
    defaults. ``kernels`` is one of :data:`KERNEL_CHOICES`: a kind, ``"whole"`` (XLA's kernels,
    time loops compiled whole) or ``"KIND+whole"``."""
    kind, _, loops = kernels.partition("+")
    if kind == "whole":
        kind, loops = "plain", "whole"
    from smojax.engine.runtime import MULTI_OUTPUT_FUSION, SMALL_LOOP_BYTES, WHOLE_LOOP_BYTES  # this tree's names

    options = ([MULTI_OUTPUT_FUSION] if kind in ("fused", "fused-fma") else []) + (
        [f"{SMALL_LOOP_BYTES}={WHOLE_LOOP_BYTES}"] if loops == "whole" else [])
    if not options:
        return ""
    return f"--xla_backend_extra_options={','.join(options)}" + (" --xla_cpu_max_isa=AVX" if kind == "fused" else "")


def _rates(src: str, engine: str, rows: list, cpu: int | None = None, kernels: str = "cli") -> dict:
    flags = f"--xla_force_host_platform_device_count=1 {_kernel_flags(kernels)}".strip()
    env = dict(os.environ, PYTHONPATH=src, XLA_FLAGS=flags)
    res = subprocess.run([sys.executable, "-c", _CHILD, engine, json.dumps(rows)], env=env, cwd=src,
                         capture_output=True, text=True, timeout=1800, check=True, preexec_fn=_pinned(cpu))
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


_SAME = r"""
import sys
import numpy as np, xarray as xr
a, b = (xr.open_dataset(f) for f in sys.argv[1:3])
diff = [v for v in a.data_vars if not np.array_equal(a[v].values, b[v].values, equal_nan=a[v].dtype.kind == "f")]
print(f"{len(a.data_vars)} variables, bit for bit the same" if not diff else "differ: " + ", ".join(diff))
"""


def _sweep_wall(src: str, file: str, out: str, progress: bool, kernels: str = "cli") -> float:
    """Wall seconds of ``smojax sweep FILE`` run from the tree ``src`` into ``out``."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=src)
    env.pop("XLA_FLAGS", None)  # the CLI's own choice of host devices
    if _kernel_flags(kernels):  # the CLI leaves XLA_FLAGS that name the options as they are
        env["XLA_FLAGS"] = _kernel_flags(kernels)
    cmd = [sys.executable, "-m", "smojax.cli", "sweep", file, "--out", out, "--no-plot", "--no-compile-cache"]
    t0 = time.perf_counter()
    subprocess.run(cmd + ([] if progress else ["--quiet"]), env=env, cwd=src, check=True, timeout=3600,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _compare_sweeps(before: str, after: str, args, tmp: str) -> None:
    file = os.path.abspath(args.sweep)
    walls = {"before": [], "after": []}
    outs = {k: os.path.join(tmp, f"out_{k}") for k in walls}
    for r in range(args.rounds):
        for k, src in (("before", before), ("after", after)):
            walls[k].append(_sweep_wall(src, file, outs[k], args.progress, args.cpu_kernels))
        print(f"round {r + 1}: before {walls['before'][-1]:.1f} s, after {walls['after'][-1]:.1f} s, "
              f"before / after {walls['before'][-1] / walls['after'][-1]:.2f}", flush=True)
    same = subprocess.run([sys.executable, "-c", _SAME] + [os.path.join(outs[k], "results.nc") for k in walls],
                          capture_output=True, text=True, check=True).stdout.strip()
    ratios = [b / a for b, a in zip(walls["before"], walls["after"])]
    print(f"\n{os.path.relpath(file)}: before / after {statistics.median(ratios):.2f} at the median ("
          + ", ".join(f"{x:.2f}" for x in ratios) + f"); results: {same}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"before": args.before, "after": args.after, "sweep": args.sweep, "progress": args.progress,
                       "wall_s": walls, "same": same}, f, indent=1)


def _worktree(rev: str, tmp: str) -> str:
    path = os.path.join(tmp, rev.replace("/", "_"))
    subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", "--quiet", path, rev], check=True)
    return path


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before")
    ap.add_argument("after", nargs="?", default=None, help="a revision; default: the working tree")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--engine", default="components", choices=["reference", "components"])
    ap.add_argument("--json", default=None)
    ap.add_argument("--sweep", default=None, metavar="FILE", help="time this sweep file instead of the engine")
    ap.add_argument("--progress", action="store_true", help="with --sweep: show the progress bar (no --quiet)")
    ap.add_argument("--cpu-kernels", default="cli", choices=KERNEL_CHOICES,
                    help="XLA's CPU kernels and loops at both revisions: the CLI's defaults (cli, XLA's own), or "
                         "one kind, 'whole' (time loops compiled whole) or 'KIND+whole' (smojax.use_cpu_kernels; "
                         "at a revision without it, the same XLA_FLAGS)")
    ap.add_argument("--batches", type=int, nargs="+", default=list(BATCHES), metavar="B",
                    help="batch sizes of the engine's rows (default: 64 1024 8192)")
    ap.add_argument("--cpu", type=int, default=None, metavar="N",
                    help="run every engine process on CPU N alone (per-core rates, a few %% spread)")
    args = ap.parse_args()
    if args.sweep is not None and not os.path.isfile(args.sweep):
        ap.error(f"--sweep: got {args.sweep!r}; allowed: an existing sweep file")
    if args.rounds < 1:
        ap.error(f"--rounds: got {args.rounds}; allowed: an integer >= 1")
    if any(b < 1 for b in args.batches):
        ap.error(f"--batches: got {args.batches}; allowed: integers >= 1")
    if args.cpu is not None:
        if args.sweep is not None:
            ap.error("--cpu: not with --sweep (a sweep uses one host device per core)")
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if args.cpu not in cpus:
            ap.error(f"--cpu: got {args.cpu}; allowed: one of this process's CPUs {cpus}")
    with tempfile.TemporaryDirectory(prefix="smojax-revisions-") as tmp:
        trees = []
        try:
            before = _worktree(args.before, tmp)
            trees.append(before)
            after = ROOT if args.after is None else _worktree(args.after, tmp)
            if args.after is not None:
                trees.append(after)
            if args.sweep is not None:
                _compare_sweeps(before, after, args, tmp)
                return
            rows = _rows(args.batches)
            ratios = {f"{d} B={b}": [] for d, b in rows}
            for r in range(args.rounds):
                b, a = (_rates(before, args.engine, rows, args.cpu, args.cpu_kernels),
                        _rates(after, args.engine, rows, args.cpu, args.cpu_kernels))
                for k in ratios:
                    ratios[k].append(a[k] / b[k])
                print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in ratios.items()), flush=True)
        finally:
            for t in trees:
                subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", t], check=False)
    where = "" if args.cpu is None else f", on CPU {args.cpu} alone"
    print(f"\n{args.engine}, after / before ({args.after or 'working tree'} / {args.before}), {args.rounds} rounds{where}:")
    for k, v in ratios.items():
        print(f"  {k:16s} median {statistics.median(v):.2f}  (" + ", ".join(f"{x:.2f}" for x in v) + ")")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"before": args.before, "after": args.after, "engine": args.engine, "cpu": args.cpu,
                       "ratios": ratios}, f, indent=1)


if __name__ == "__main__":
    main()
