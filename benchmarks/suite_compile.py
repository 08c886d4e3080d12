"""How much of the test suite's time is JAX compiling: pytest run in this process with a
listener on JAX's compile-duration events.

Usage::

    python benchmarks/suite_compile.py [--persistent-cache] [PYTEST ARGS ...]

Prints the wall time of the run, the seconds each of JAX's compile events added up to (tracing
to a jaxpr, lowering to MLIR, XLA's backend compilation; nested traces counted at every level)
and the tests that spent the most in XLA's backend compilation.

``--persistent-cache`` turns on JAX's on-disk compilation cache (a fresh temporary directory,
every program stored) for the tests run in this process and counts its hits: a hit is a program
that some earlier test had already compiled, so the count and the seconds saved say how much of
the suite's compilation is the same program built twice.
"""

from __future__ import annotations

import collections
import sys
import tempfile
import time

import jax
import pytest


class _Listener:
    def __init__(self):
        self.events = collections.Counter()
        self.per_test = collections.Counter()
        self.test = None
        self.counts = collections.Counter()
        jax.monitoring.register_event_duration_secs_listener(self._on_event)
        jax.monitoring.register_event_listener(self._on_count)

    def _on_count(self, event, **_):
        if event.startswith("/jax/compilation_cache/"):
            self.counts[event.rsplit("/", 1)[-1]] += 1

    def _on_event(self, event, duration, **_):
        if event == "/jax/compilation_cache/compile_time_saved_sec":
            self.events["persistent cache: compile time saved"] += duration
        if "/jax/core/compile/" in event:
            self.events[event.rsplit("/", 1)[-1]] += duration
            if event.endswith("backend_compile_duration") and self.test:
                self.per_test[self.test] += duration

    def pytest_runtest_setup(self, item):
        self.test = item.nodeid


def main() -> int:
    args = sys.argv[1:]
    if "--persistent-cache" in args:
        args.remove("--persistent-cache")
        from smojax import use_compile_cache

        use_compile_cache(tempfile.mkdtemp(prefix="smojax-suite-cache-"), min_compile_s=0.0)
    listener = _Listener()
    t0 = time.perf_counter()
    # -n 0: the tests run in this process (the suite's default spreads them over worker
    # processes, whose compile events this listener would not see).
    code = pytest.main(["-q", "-p", "no:cacheprovider", "-n", "0", *args], plugins=[listener])
    wall = time.perf_counter() - t0
    print(f"\nwall {wall:.1f} s")
    for name, secs in listener.events.most_common():
        print(f"{name:40s} {secs:8.1f} s  ({secs / wall:.0%} of the wall time)")
    if listener.counts:
        print("persistent cache: " + ", ".join(f"{k} {v}" for k, v in sorted(listener.counts.items())))
    print("\nmost backend compilation:")
    for test, secs in listener.per_test.most_common(15):
        print(f"{secs:7.1f} s  {test}")
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
