"""XLA's CPU kernels and loops of each kind (``smojax.use_cpu_kernels``) against its defaults, in this tree.

Usage::

    python benchmarks/fusion.py [--kinds K ...] [--rounds R] [--cpu N] [--engine E ...] [--json FILE]
    python benchmarks/fusion.py --sweep FILE [--kinds K ...] [--rounds R] [--progress]

The kinds are process-wide (``XLA_FLAGS``, read when JAX starts), so each runs in its own
processes, in turn, as ``benchmarks/compare_revisions.py`` runs two revisions: its workload
(joint SMOBC, semi-implicit, dt = 1 ms, one host device, B = 64 / 1024 / 8192, float64 and
float32) for each step form, ``R`` rounds (default 2), with ``--cpu N`` every process on CPU
``N`` alone. Printed: each round's ratio to ``plain`` (XLA's defaults) per row, and their
medians. A kind is a kind of kernels (``fused``, ``fused-fma``), ``whole`` (XLA's kernels, time
loops compiled whole: ``--cpu-loops whole``) or both (``fused-fma+whole``). With ``--sweep
FILE`` each process runs ``smojax sweep FILE`` under that kind's ``XLA_FLAGS`` (compile cache
off) and each kind's ``results.nc`` is compared with ``plain``'s: wall times, and per variable
whether they agree bit for bit, else how far they differ.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compare_revisions as cr  # noqa: E402

_DIFF = r"""
import sys
import numpy as np, xarray as xr
a, b = (xr.open_dataset(f) for f in sys.argv[1:3])
for v in a.data_vars:
    x, y = a[v].values, b[v].values
    if np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
        print(f"  {v}: bit for bit the same")
        continue
    if x.dtype.kind != "f":
        print(f"  {v}: {int(np.sum(x != y))} of {x.size} differ")
        continue
    both = np.isfinite(x) & np.isfinite(y)
    rel = np.abs(x - y)[both] / np.maximum(np.abs(x[both]), 1e-300)
    print(f"  {v}: {int(np.sum(x != y) - np.sum(np.isnan(x) & np.isnan(y)))} of {x.size} differ; relative "
          f"p50 {np.median(rel):.2g}, p90 {np.quantile(rel, 0.9):.2g}, max {rel.max():.2g}; "
          f"finite in one only: {int(np.sum(np.isfinite(x) != np.isfinite(y)))}")
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--kinds", nargs="+", default=["fused", "fused-fma"],
                    choices=[k for k in cr.KERNEL_CHOICES if k not in ("cli", "plain")],
                    help="the kinds compared with plain (default: fused and fused-fma)")
    ap.add_argument("--engine", nargs="+", default=["reference", "components"], choices=["reference", "components"])
    ap.add_argument("--cpu", type=int, default=None, metavar="N", help="every process on CPU N alone")
    ap.add_argument("--sweep", default=None, metavar="FILE", help="time this sweep file instead of the engine")
    ap.add_argument("--progress", action="store_true", help="with --sweep: show the progress bar (no --quiet)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = {}
    kinds = ["plain"] + args.kinds
    if args.sweep:
        file = os.path.abspath(args.sweep)
        with tempfile.TemporaryDirectory(prefix="smojax-kernels-") as tmp:
            dirs = {k: os.path.join(tmp, k) for k in kinds}
            walls = {k: [] for k in kinds}
            for r in range(args.rounds):
                for k in kinds:
                    walls[k].append(cr._sweep_wall(cr.ROOT, file, dirs[k], args.progress, k))
                print(f"round {r + 1}: " + ", ".join(f"{k} {walls[k][-1]:.1f} s" for k in kinds), flush=True)
            for k in args.kinds:
                ratio = statistics.median(a / b for a, b in zip(walls["plain"], walls[k]))
                print(f"{os.path.relpath(file)}: plain / {k} {ratio:.2f} at the median; results against plain's:",
                      flush=True)
                subprocess.run([sys.executable, "-c", _DIFF, os.path.join(dirs["plain"], "results.nc"),
                                os.path.join(dirs[k], "results.nc")], check=True)
        out = {"sweep": args.sweep, "wall_s": walls}
    else:
        for engine in args.engine:
            ratios = {k: {} for k in args.kinds}
            for r in range(args.rounds):
                rates = {k: cr._rates(cr.ROOT, engine, cr._rows(cr.BATCHES), args.cpu, k) for k in kinds}
                for k in args.kinds:
                    for row, v in rates[k].items():
                        ratios[k].setdefault(row, []).append(v / rates["plain"][row])
                    print(f"{engine}, round {r + 1}, {k} / plain: " + ", ".join(
                        f"{row} {v / rates['plain'][row]:.2f} ({rates['plain'][row]:.3g} -> {v:.3g})"
                        for row, v in rates[k].items()), flush=True)
            for k in args.kinds:
                print(f"{engine}, {k} / plain, median: "
                      + ", ".join(f"{row} {statistics.median(v):.2f}" for row, v in ratios[k].items()), flush=True)
            out[engine] = ratios
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
