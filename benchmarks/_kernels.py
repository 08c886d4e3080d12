"""The benchmarks' CPU kernels, as the CLI forms them (a helper).

A benchmark calls :func:`setup` before its first JAX computation, so that it measures the
programs the CLI compiles: ``smojax.use_cpu_kernels`` with ``--cpu-kernels KIND`` from its
command line (default ``plain``, the CLI's default; the flags are process-wide).
"""

from __future__ import annotations

import argparse
import sys

KINDS = ("fused", "fused-fma", "plain")


def _kind(argv: list[str]) -> str:
    for i, a in enumerate(argv):
        if a == "--cpu-kernels" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--cpu-kernels="):
            return a.split("=", 1)[1]
    return "plain"


def setup(argv: list[str] | None = None) -> str:
    """``smojax.use_cpu_kernels`` of the ``--cpu-kernels`` in ``argv`` (default ``sys.argv``);
    returns the kind in effect."""
    from smojax import use_cpu_kernels

    kind = _kind(sys.argv if argv is None else argv)
    if kind not in KINDS:
        raise SystemExit(f"--cpu-kernels: got {kind!r}; allowed: {', '.join(KINDS)}")
    return use_cpu_kernels(kind)


def add_option(ap: argparse.ArgumentParser) -> None:
    """The benchmark's command-line option for :func:`setup` (read before argparse runs)."""
    ap.add_argument("--cpu-kernels", choices=KINDS, default="plain",
                    help="XLA's CPU kernels, as the CLI's option of that name (default: plain)")
