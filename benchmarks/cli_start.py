"""What a short CLI command costs besides its engine program: a small sweep, run again and again.

Usage::

    python benchmarks/cli_start.py [--rounds R] [--min-compile-s A,B] [--settings N] [--horizon H]

Writes a sweep of 9 settings (S1, a grid of one gain, 0.2 s horizon, the default engine) into a temporary folder
and runs ``smojax sweep FILE --out DIR --quiet --no-plot --devices 1`` as fresh processes, each
with its own compile cache directory that it has filled in a first, untimed run; the runs
differ only in the cache's ``min_compile_s`` (``smojax.use_compile_cache``), alternated in each
round. Below the threshold a program is not kept: the engine's programs compile for seconds
and are kept either way; one-operation programs compile for 10-50 ms each (building a
scenario's parameters compiled about 30 of them until they were built on the host,
docs/performance.md, "A scenario's parameters built on the host"). Prints each run's wall time and, per threshold, the median; and
the time of ``smojax.scenario("s1")`` in a fresh process without and with a warm cache of
them. The machine is shared and its speed drifts within minutes: compare the alternated
medians, not absolute times across runs of this script.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

def _sweep_text(n: int, horizon: float) -> str:
    """A grid of ``n`` task-space gains on S1 (the files' default scenario) for ``horizon`` seconds."""
    return f'[config]\nhorizon = {horizon}\n[[axes]]\npath = "task.k4c"\nlinspace = [0.5, 2.0, {n}]\n'


# the CLI's main with the compile cache's threshold replaced (the CLI passes no threshold)
_CLI = ("import sys, smojax.engine.runtime as r; r.use_compile_cache.__defaults__ = (None, float(sys.argv[1]));"
        "import smojax.cli; sys.exit(smojax.cli.main(sys.argv[2:]))")
_SCENARIO = ("import sys, time, jax; jax.config.update('jax_enable_x64', True); import smojax\n"
             "if sys.argv[1] != 'off': smojax.use_compile_cache(sys.argv[2], min_compile_s=0.0)\n"
             "t = time.perf_counter(); smojax.scenario('s1'); print(time.perf_counter() - t)")


def _sweep(tmp: str, threshold: str, tag: str) -> float:
    out = os.path.join(tmp, f"out_{tag}")
    env = dict(os.environ, SMOJAX_CACHE_DIR=os.path.join(tmp, f"cache_{threshold}"))
    cmd = [sys.executable, "-c", _CLI, threshold, "sweep", os.path.join(tmp, "s.toml"), "--out", out,
           "--quiet", "--no-plot", "--devices", "1"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"sweep failed ({threshold}):\n{r.stderr[-2000:]}")
    return wall


def _scenario(cache: str, mode: str) -> float:
    r = subprocess.run([sys.executable, "-c", _SCENARIO, mode, cache], capture_output=True, text=True, check=True)
    return float(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternated rounds (default 3)")
    ap.add_argument("--min-compile-s", default="0.5,0.0", help="the two thresholds compared [s] (default 0.5,0.0)")
    ap.add_argument("--settings", type=int, default=9, help="settings of the sweep (default 9)")
    ap.add_argument("--horizon", type=float, default=0.2, help="simulated time per setting [s] (default 0.2)")
    ns = ap.parse_args()
    if ns.rounds < 1:
        ap.error(f"--rounds: got {ns.rounds}; must be >= 1")
    pair = [str(float(x)) for x in ns.min_compile_s.split(",")]
    if len(pair) != 2:
        ap.error(f"--min-compile-s: got {ns.min_compile_s!r}; two thresholds, comma-separated")
    with tempfile.TemporaryDirectory(prefix="smojax-cli-start-") as tmp:
        with open(os.path.join(tmp, "s.toml"), "w") as f:
            f.write(_sweep_text(ns.settings, ns.horizon))
        for th in pair:  # fill each cache once, untimed
            _sweep(tmp, th, f"fill_{th}")
        times = {th: [] for th in pair}
        for r in range(ns.rounds):
            for th in (pair if r % 2 == 0 else pair[::-1]):
                times[th].append(_sweep(tmp, th, f"{r}_{th}"))
                print(f"round {r}: min_compile_s {th}: {times[th][-1]:.2f} s", flush=True)
        for th in pair:
            print(f"min_compile_s {th}: median {statistics.median(times[th]):.2f} s over {ns.rounds}")
        a, b = (statistics.median(times[th]) for th in pair)
        print(f"ratio {pair[1]} / {pair[0]}: {b / a:.3f}")
        cache = os.path.join(tmp, "cache_scenario")
        _scenario(cache, "on")  # fill
        off = [_scenario(cache, "off") for _ in range(2)]
        on = [_scenario(cache, "on") for _ in range(2)]
        print(f"smojax.scenario('s1') in a fresh process: {min(off):.2f} s without a cache, "
              f"{min(on):.2f} s with its operations cached (best of 2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
