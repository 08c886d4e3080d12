"""How much of the test suite's time is JAX compiling: pytest run in this process with a
listener on JAX's compile-duration events.

Usage::

    python benchmarks/suite_compile.py [PYTEST ARGS ...]   # e.g. tests/test_simulate.py -k grad

Prints the wall time of the run, the seconds each of JAX's compile events added up to (tracing
to a jaxpr, lowering to MLIR, XLA's backend compilation; nested traces counted at every level)
and the tests that spent the most in XLA's backend compilation.
"""

from __future__ import annotations

import collections
import sys
import time

import jax
import pytest


class _Listener:
    def __init__(self):
        self.events = collections.Counter()
        self.per_test = collections.Counter()
        self.test = None
        jax.monitoring.register_event_duration_secs_listener(self._on_event)

    def _on_event(self, event, duration, **_):
        if "/jax/core/compile/" in event:
            self.events[event.rsplit("/", 1)[-1]] += duration
            if event.endswith("backend_compile_duration") and self.test:
                self.per_test[self.test] += duration

    def pytest_runtest_setup(self, item):
        self.test = item.nodeid


def main() -> int:
    listener = _Listener()
    t0 = time.perf_counter()
    code = pytest.main(["-q", "-p", "no:cacheprovider", *sys.argv[1:]], plugins=[listener])
    wall = time.perf_counter() - t0
    print(f"\nwall {wall:.1f} s")
    for name, secs in listener.events.most_common():
        print(f"{name:40s} {secs:8.1f} s  ({secs / wall:.0%} of the wall time)")
    print("\nmost backend compilation:")
    for test, secs in listener.per_test.most_common(15):
        print(f"{secs:7.1f} s  {test}")
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
