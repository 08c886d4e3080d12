"""The ``smojax`` command line. Enables float64 before any JAX computation."""

from __future__ import annotations

import argparse
import sys


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="smojax", description="Batch simulator for SMOBC bilateral teleoperation.")
    sub = ap.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("reproduce", help="run the paper's Section 4 scenarios; write figures and Table 2")
    rp.add_argument("--out", required=True, help="output directory")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    if args.command == "reproduce":
        from smojax.reproduce import reproduce

        reproduce(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
