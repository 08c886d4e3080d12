"""The test suite in one process against one worker per core, alternated in one run.

Usage::

    python benchmarks/suite_workers.py [--rounds R] [--workers N] [PYTEST ARGS ...]
    # e.g. tests/test_simulate.py tests/test_codegen.py tests/test_components.py

Runs ``python -m pytest -q -p no:cacheprovider -n 0 ARGS`` and the same with ``-n N`` (default
``auto``: one worker per usable core) as subprocesses, alternating which goes first in each
round, and prints each run's wall time and return code, and the ratio of the medians. The
machine is shared and its speed drifts within minutes, so only the alternated ratio means
anything; absolute times do not carry from one run of this script to another.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time


def _run(workers: str, args: list[str]) -> tuple[float, int]:
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", workers, *args]
    t0 = time.perf_counter()
    code = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
    return time.perf_counter() - t0, code


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=1, help="pairs of runs (default 1)")
    ap.add_argument("--workers", default="auto", help="the -n of the parallel run (default auto)")
    ns, rest = ap.parse_known_args()
    if ns.rounds < 1:
        ap.error(f"--rounds: got {ns.rounds}; must be >= 1")
    times: dict[str, list[float]] = {"0": [], ns.workers: []}
    failed = 0
    for r in range(ns.rounds):
        order = ("0", ns.workers) if r % 2 == 0 else (ns.workers, "0")
        for w in order:
            secs, code = _run(w, rest)
            failed |= code
            times[w].append(secs)
            print(f"round {r + 1}: -n {w:>4s}  {secs:7.1f} s  (pytest exit {code})", flush=True)
    one, many = statistics.median(times["0"]), statistics.median(times[ns.workers])
    print(f"one process / -n {ns.workers}: {one / many:.2f}x (medians {one:.1f} s / {many:.1f} s)")
    return int(failed != 0)


if __name__ == "__main__":
    sys.exit(main())
