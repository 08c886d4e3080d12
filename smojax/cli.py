"""The ``smojax`` command line. Enables float64 before any JAX computation.

Bad input (files, flags) ends with one line on stderr naming the file, key, value
and rule, and exit status 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard: got {text!r}; expected i/n with integers, e.g. 0/4") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard: got {text!r}; need 0 <= i < n")
    return i, n


def _chunk_size(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}; expected an integer >= 1") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"got {v}; must be >= 1")
    return v


def _engine_args(p: argparse.ArgumentParser) -> None:
    """The options of every command that runs the sweep engine."""
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--resume", action="store_true", help="skip chunks already written")
    p.add_argument("--shard", type=_shard, default=(0, 1), metavar="i/n", help="run the i-th of n slices")
    p.add_argument("--chunk-size", type=_chunk_size, default=None, help="settings per compiled call (default: from the file)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="smojax", description="Batch simulator for SMOBC bilateral teleoperation.")
    sub = ap.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("reproduce", help="run the paper's Section 4 scenarios; write figures and Table 2")
    rp.add_argument("--out", required=True, help="output directory")

    sp = sub.add_parser("sweep", help="run a sweep file; write labelled results and region maps")
    sp.add_argument("file", help="sweep file (TOML), e.g. sweeps/quickstart.toml")
    _engine_args(sp)
    sp.add_argument("--no-plot", action="store_true", help="do not draw region maps at the end")

    pp = sub.add_parser("plot", help="draw region maps of a finished sweep")
    pp.add_argument("dir", help="sweep output directory")
    pp.add_argument("--x", default=None, help="dimension on the x axis")
    pp.add_argument("--y", default=None, help="dimension on the y axis")
    pp.add_argument("--reduce", default=None, choices=["min", "median", "max", "mean"])
    pp.add_argument("--metric", action="append", default=None, help="metric to map (repeatable)")

    tp = sub.add_parser("tune", help="tune gains and mu by gradient on a tuning file; write tuned.toml and a report")
    tp.add_argument("file", help="tuning file (TOML with a [tune] section), e.g. sweeps/tune_joint.toml")
    tp.add_argument("--out", required=True, help="output directory")
    tp.add_argument("--quiet", action="store_true", help="no per-step progress")

    rb = sub.add_parser("robustness", help="Monte Carlo robustness study; write report.html, report.md, summary.json")
    rb.add_argument("file", help="robustness file (TOML with [robustness]), e.g. sweeps/robustness_paper.toml")
    _engine_args(rb)
    rb.add_argument("--rerun", type=int, default=None, metavar="SAMPLE", help="re-simulate one sample with trajectories")

    mp = sub.add_parser("merge", help="join the slices of a sharded sweep")
    mp.add_argument("dirs", nargs="+", help="shard output directories")
    mp.add_argument("--out", required=True, help="merged output directory")
    mp.add_argument("--no-plot", action="store_true")
    return ap


def _plot(out: str, x=None, y=None, reduce=None, metrics=None) -> list[str]:
    from smojax.studies import plots
    from smojax.studies.store import open_results

    ds = open_results(out)
    pcfg = json.loads(ds.attrs.get("plot", "{}"))
    region = json.loads(ds.attrs.get("region", "null"))
    dims = list(ds["status"].dims)
    if not dims:
        return []
    for d in (x, y):
        if d is not None and d not in dims:
            raise ValueError(f"--x/--y: got {d!r}; allowed: {', '.join(dims)}")
    config = json.loads(ds.attrs["config"])
    default_err = "e_ss_rad" if config["controller"] == "smobc_joint" else "eps_ss_mm"
    metrics = metrics or pcfg.get("metrics") or [m for m in ("t_settle_s", default_err) if m in ds]
    written = []
    for m in metrics:
        if m not in ds:
            raise ValueError(f"--metric: got {m!r}; not stored in this sweep (metrics.keep)")
        fig = plots.fig_region(ds, m, x or pcfg.get("x"), y or pcfg.get("y"), reduce or pcfg.get("reduce", "median"), region)
        path = os.path.join(out, f"region_{m}.png")
        plots.save(fig, path)
        written.append(path)
    return written


def _finish(sw, out, man, no_plot: bool) -> None:
    from smojax.studies.store import assemble

    if man["missing"]:
        print(f"{len(man['missing'])} of {man['n_chunks']} chunks not in {out} yet (other shards); "
              f"join the shard directories with: smojax merge DIR... --out DIR", file=sys.stderr)
        return
    ds = assemble(sw, out, man)
    n_ok = int((ds["status"].values == 0).sum())
    print(f"{sw.size} settings: {n_ok} ok, {sw.size - n_ok} not ok; wrote {os.path.join(out, 'results.nc')} and results.csv")
    if not no_plot:
        for p in _plot(out):
            print(f"wrote {p}")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")  # files only, no display needed
    import jax

    jax.config.update("jax_enable_x64", True)
    from smojax.studies.files import ConfigError

    try:
        if args.command == "reproduce":
            from smojax.studies.reproduce import reproduce

            reproduce(args.out)
        elif args.command == "sweep":
            from smojax.studies import sweep

            sw = sweep.load(args.file)  # validation happens here, before any compilation
            man = sweep.run_sweep(sw, args.out, resume=args.resume, shard=args.shard,
                                  chunk_size=args.chunk_size, progress=not args.quiet)
            _finish(sw, args.out, man, args.no_plot)
        elif args.command == "plot":
            for p in _plot(args.dir, args.x, args.y, args.reduce, args.metric):
                print(f"wrote {p}")
        elif args.command == "tune":
            from smojax.studies import tuning as tune_job

            job = tune_job.load(args.file)  # validation happens here, before any compilation
            s = tune_job.run(job, args.out, progress=not args.quiet)
            val = {r["candidate"]: r for r in s["metrics"] if r["samples"] == "validation"}
            for name, r in val.items():
                print(f"{name:>14}: validation objective {r['objective']:.4g}, median settling {r['t_settle_median_s']:.4g} s, "
                      f"settled {100 * r['settled_fraction']:.0f}%")
            if s["winner"]:
                print(f"gradient vs random search (same number of simulations): {s['winner'].replace('_', ' ')} wins")
            print(f"wrote {os.path.join(args.out, 'tuned.toml')}, report.md, summary.json, loss.csv, metrics.csv")
        elif args.command == "robustness":
            from smojax.studies import robustness
            from smojax.studies import sweep as sweepmod
            from smojax.studies.store import assemble

            study = robustness.load(args.file)  # validation happens here, before any compilation
            if args.rerun is not None:
                os.makedirs(args.out, exist_ok=True)
                print(f"wrote {robustness.rerun(study, args.rerun, args.out)}")
                return 0
            man = sweepmod.run_sweep(study.sweep, args.out, resume=args.resume, shard=args.shard,
                                     chunk_size=args.chunk_size, progress=not args.quiet)
            if man["missing"]:
                print(f"{len(man['missing'])} of {man['n_chunks']} chunks not in {args.out} yet (other shards); "
                      f"join them with: smojax merge DIR... --out DIR, then rerun with --resume", file=sys.stderr)
                return 0
            ds = assemble(study.sweep, args.out, man)
            s = robustness.write_report(study, ds, args.out)
            for c, v in s["controllers"].items():
                lo, hi = v["success_ci95"]
                print(f"{c:>12}: success {100 * v['success_rate']:.2f}% (95% CI {100 * lo:.2f}-{100 * hi:.2f}%), "
                      f"median settling {v['t_settle_median_s']:.3g} s")
            print(f"wrote {os.path.join(args.out, 'report.html')}, report.md, summary.json")
        elif args.command == "merge":
            from smojax.studies import sweep
            from smojax.studies.store import merge

            man = merge(args.dirs, args.out)
            sw = sweep.load(os.path.join(args.out, "sweep.toml"))
            _finish(sw, args.out, man, args.no_plot)
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"smojax: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
