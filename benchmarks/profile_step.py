"""Where does one engine step spend its time? XLA kernels, attributed to smojax functions.

Usage::

    python benchmarks/profile_step.py [--batch B] [--steps N] [--scenario joint|s1] [--engine reference|components] [--top K]

Runs the lean joint (or S1) configuration of ``benchmarks/throughput.py`` under
``jax.profiler`` (a Perfetto trace in a temporary folder), sums the duration of each XLA
kernel (fusion, dot, copy, ...) over the run, and attributes each fusion's time to the
innermost smojax function of the operations it contains (in proportion to their count).
Kernels run concurrently on the available cores, so the per-kernel sums add up to more
than the wall time. Also prints the compiled step's op statistics, and how many arithmetic
operations XLA evaluates more than once: XLA's CPU kernels have one output each, so a value
that several materialised outputs need is recomputed inside each of their kernels unless it
is expensive (a division, ``exp``, ``log``, ...) or a materialisation point holds it. Counted
per smojax function (the innermost one outside the 2x2 algebra), the compiled program's
element-wise operations against the traced program's (whole program, both counted the same
way; approximate per row, as JAX records some call stacks, e.g. ``jnp.where``'s, differently
in the two). Last, the time loop's kernels by where they sit: outside the conditionals (among
them the carry's bookkeeping: selections and copies that run as kernels of their own) and in
the taken branch of each conditional (the component form's materialisation points).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

import jax

sys.path.insert(0, os.path.dirname(__file__))
import _kernels  # noqa: E402

KERNELS = _kernels.setup()  # --cpu-kernels and --cpu-loops, before any JAX computation
jax.config.update("jax_enable_x64", True)

from smojax import broadcast_params, scenario, simulate_batch  # noqa: E402
from smojax import compile as compile_run  # noqa: E402


def _section(txt: str, name: str) -> str:
    key = "\n" + name + "\n"
    return txt.split(key, 1)[1].split("\n\n", 1)[0] if key in txt else ""


def _frames(txt: str):
    """stack_frame_id -> list of (file, line, function), innermost first."""
    files = {int(a): b.strip('"') for a, b in re.findall(r"^(\d+) (\".*\")$", _section(txt, "FileNames"), re.M)}
    funcs = {int(a): b.strip('"') for a, b in re.findall(r"^(\d+) (\".*\")$", _section(txt, "FunctionNames"), re.M)}
    locs, frames = {}, {}
    for a, b in re.findall(r"^(\d+) \{(.*)\}$", _section(txt, "FileLocations"), re.M):
        d = dict(kv.split("=") for kv in b.split())
        locs[int(a)] = (files.get(int(d.get("file_name_id", 0)), "?"), funcs.get(int(d.get("function_name_id", 0)), "?"))
    for a, b in re.findall(r"^(\d+) \{(.*)\}$", _section(txt, "StackFrames"), re.M):
        d = dict(kv.split("=") for kv in b.split())
        frames[int(a)] = (int(d["file_location_id"]), int(d.get("parent_frame_id", 0)))

    def chain(fid):
        out = []
        while fid in frames:
            loc, parent = frames[fid]
            out.append(locs.get(loc, ("?", "?")))
            if parent == fid or parent == 0:
                break
            fid = parent
        return out

    return chain


_ARITH = ("multiply", "add", "subtract", "divide", "negate", "abs", "sign", "maximum", "minimum", "select", "compare",
          "and", "or", "not", "is-finite", "sine", "cosine", "log", "exponential", "power", "tanh", "sqrt")
_ALGEBRA = ("_algebra.py", "_math.py")


def _ops_by_function(txt: str) -> collections.Counter:
    """Element-wise operations of an HLO module's text, by the innermost smojax function
    outside the algebra helpers that traced them (or the algebra helper, where the recorded
    call stack ends there)."""
    chain = _frames(txt)
    out = collections.Counter()
    for op, fid in re.findall(r"= \S+ ([a-z][\w-]*)\(.*?stack_frame_id=(\d+)", txt):
        if op not in _ARITH:
            continue
        ours = [(f, fn) for f, fn in chain(int(fid)) if "smojax" in f]
        best = next(((f, fn) for f, fn in ours if not f.endswith(_ALGEBRA)), ours[0] if ours else None)
        out[f"{best[0].split('smojax' + os.sep)[-1]}:{best[1]}" if best else "(unattributed)"] += 1
    return out


def recomputation(lowered, compiled_text: str, top: int) -> None:
    """Print the compiled program's element-wise operations against the traced program's."""
    traced = _ops_by_function(lowered.as_text(dialect="hlo", debug_info=True))
    compiled = _ops_by_function(compiled_text)
    t, c = sum(traced.values()), sum(compiled.values())
    print(f"\nelement-wise operations, whole program: traced {t}, compiled {c} ({c / max(t, 1):.2f}x); "
          "evaluated more than once, by smojax function (compiled - traced):")
    extra = sorted(((compiled[k] - traced.get(k, 0), k) for k in compiled), reverse=True)
    for d, k in extra[:top]:
        if d > 0:
            print(f"  {d:5d}  ({traced.get(k, 0)} traced)  {k}")


_NOT_KERNELS = ("parameter", "get-tuple-element", "tuple", "constant", "bitcast")


def _computations(txt: str) -> dict:
    """Computation name -> its instruction lines, from an HLO module's text."""
    comps, cur = {}, None
    for ln in txt.splitlines():
        m = re.match(r"^(?:ENTRY )?%(\S+) .*\{$", ln)
        if m:
            cur = m.group(1)
            comps[cur] = []
        elif ln.startswith("}"):
            cur = None
        elif cur is not None:
            comps[cur].append(ln)
    return comps


def _loop_counts(comps: dict, name: str, rows: list, depth: int = 0) -> collections.Counter:
    """The kernel-like instructions of computation ``name``, each conditional counted by its
    taken branch (the component form's other branch returns zeros); one row per conditional."""
    own = collections.Counter()
    for ln in comps.get(name, []):
        m = re.match(r"\s+(?:ROOT )?%(\S+) = .*?[\]}\)] ([\w-]+)\(", ln)
        if not m or m.group(2) in _NOT_KERNELS:
            continue
        if m.group(2) == "conditional":
            branches = re.findall(r"%([\w.\-]+)", ln.split("branch_computations={")[-1].split("}")[0])
            at = len(rows)
            rows.append(None)
            # the taken branch: the one with more kernels that are not broadcasts (the zero branch's)
            sub = max((_loop_counts(comps, b, rows, depth + 1) for b in branches),
                      key=lambda c: (sum(c.values()) - c["broadcast"], sum(c.values())))
            rows[at] = (depth + 1, m.group(1), sub)
            own["conditional"] += 1
            own.update(sub)
        else:
            own[m.group(2)] += 1
    return own


def loop_kernels(txt: str) -> None:
    """Print the time loop's kernels: the whole body, its conditionals, and what lies outside them."""
    comps = _computations(txt)
    for body in re.findall(r"body=%([\w.\-]+)", txt):
        rows = []
        total = _loop_counts(comps, body, rows)
        inside = collections.Counter()
        for depth, _, c in rows:
            if depth == 1:
                inside.update(c)
                inside["conditional"] += 1
        outside = total - inside

        def fmt(c):
            return f"{sum(c.values())} (" + ", ".join(f"{k} {v}" for k, v in c.most_common(6)) + ")"

        print(f"\ntime loop {body}: {fmt(total)}\n  outside the conditionals: {fmt(outside)}")
        for depth, nm, c in rows:
            print("  " * depth + f"in conditional {nm}: {fmt(c)}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=8192)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--scenario", default="joint", choices=["joint", "s1"])
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    ap.add_argument("--engine", default="reference", choices=["reference", "components"])
    ap.add_argument("--top", type=int, default=20)
    _kernels.add_option(ap)
    args = ap.parse_args()
    p, cfg = scenario(args.scenario, horizon=args.steps * 1e-3, dt=1e-3, dtype=args.dtype,
                      plant_errors=False, saturation=False, engine=args.engine)
    bp = broadcast_params(p, args.batch)
    jax.block_until_ready(simulate_batch(bp, cfg))
    t0 = time.perf_counter()
    jax.block_until_ready(simulate_batch(bp, cfg))
    wall = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            jax.block_until_ready(simulate_batch(bp, cfg))
        trace = json.load(gzip.open(glob.glob(os.path.join(tmp, "**", "*.json.gz"), recursive=True)[0]))
    kernel_us = collections.Counter()
    for e in trace["traceEvents"]:
        if e.get("ph") == "X" and not e["name"].startswith(("$", "ThunkExecutor")):
            kernel_us[e["name"]] += e["dur"]
    lowered = compile_run(cfg, batched=True).lower(bp)
    txt = lowered.compile().as_text()
    calls = dict(re.findall(r"^\s*%(\S+) = .*? calls=(%[\w.]+)", txt, re.M))
    chain = _frames(txt)
    by_fn = collections.Counter()
    for name, us in kernel_us.items():
        body = ""
        if name in calls:
            m = re.search(r"^" + re.escape(calls[name]) + r" .*?^}", txt, re.M | re.S)
            body = m.group(0) if m else ""
        owners = collections.Counter()
        for fid in re.findall(r"stack_frame_id=(\d+)", body):
            for file, fn in chain(int(fid)):
                if "smojax" in file:
                    owners[f"{file.split('smojax' + os.sep)[-1]}:{fn}"] += 1
                    break
        if not owners:
            by_fn[f"({name.split('.')[0]})"] += us
        for k, v in owners.items():
            by_fn[k] += us * v / sum(owners.values())
    total = sum(kernel_us.values())
    per_step = 1e3 * wall / args.steps
    print(f"{args.scenario}, B = {args.batch}, {args.dtype}: {per_step:.3f} ms per step (wall, unprofiled), "
          f"{args.batch * args.steps / wall:.3g} setting-steps/s; kernel time {total / 1e3 / args.steps:.3f} ms per step")
    ops = collections.Counter(re.findall(r"= \S+ ([a-z][\w-]*)\(", txt))
    print("compiled step: " + ", ".join(f"{k} {ops[k]}" for k in
                                        ("fusion", "dot", "reduce", "concatenate", "copy", "sine", "cosine", "power", "is-finite")))
    print(f"\ntop {args.top} kernels (share of kernel time):")
    for k, v in kernel_us.most_common(args.top):
        print(f"  {100 * v / total:5.1f} %  {k}")
    print("\nby smojax function (share of kernel time):")
    for k, v in by_fn.most_common(args.top):
        print(f"  {100 * v / total:5.1f} %  {k}")
    recomputation(lowered, txt, args.top)
    loop_kernels(txt)


if __name__ == "__main__":
    main()
