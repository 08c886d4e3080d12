"""The benchmarks' CPU kernels and loops, as the CLI forms them (a helper).

A benchmark calls :func:`setup` before its first JAX computation, so that it measures the
programs the CLI compiles: ``smojax.use_cpu_kernels`` with ``--cpu-kernels KIND`` and
``--cpu-loops LOOPS`` from its command line (defaults ``plain`` and ``split``, the CLI's;
the flags are process-wide).
"""

from __future__ import annotations

import argparse
import sys

from smojax.engine.runtime import CPU_KERNELS as KINDS, CPU_LOOPS as LOOPS  # noqa: E402  (no computation)


def _option(argv: list[str], name: str, default: str) -> str:
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return default


def setup(argv: list[str] | None = None) -> str:
    """``smojax.use_cpu_kernels`` of the ``--cpu-kernels`` and ``--cpu-loops`` in ``argv``
    (default ``sys.argv``); returns the kind in effect (the loops: :func:`loops`)."""
    from smojax import use_cpu_kernels

    argv = sys.argv if argv is None else argv
    kind, loops_ = _option(argv, "--cpu-kernels", "plain"), _option(argv, "--cpu-loops", "split")
    if kind not in KINDS:
        raise SystemExit(f"--cpu-kernels: got {kind!r}; allowed: {', '.join(KINDS)}")
    if loops_ not in LOOPS:
        raise SystemExit(f"--cpu-loops: got {loops_!r}; allowed: {', '.join(LOOPS)}")
    return use_cpu_kernels(kind, loops_)


def loops() -> str:
    """The loops in effect after :func:`setup` (``"split"`` or ``"whole"``)."""
    from smojax.engine.runtime import cpu_loops

    return cpu_loops()


def add_option(ap: argparse.ArgumentParser) -> None:
    """The benchmark's command-line options for :func:`setup` (read before argparse runs)."""
    ap.add_argument("--cpu-kernels", choices=KINDS, default="plain",
                    help="XLA's CPU kernels, as the CLI's option of that name (default: plain)")
    ap.add_argument("--cpu-loops", choices=LOOPS, default="split",
                    help="how XLA compiles time loops, as the CLI's option of that name (default: split)")
