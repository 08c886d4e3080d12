"""The ``smojax`` command line: one small function per command. Enables float64 first.

Bad input (files, flags) ends with one line on stderr naming the file, key, value
and rule, and exit status 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard: got {text!r}; expected i/n with integers, e.g. 0/4") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard: got {text!r}; need 0 <= i < n")
    return i, n


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}; expected an integer >= 1") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"got {v}; must be >= 1")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}; expected a fraction in [0, 1]") from None
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"got {v:g}; a fraction in [0, 1]")
    return v


def _devices_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--devices", type=_positive_int, default=None, metavar="N",
                   help="host (CPU) devices to shard batches over (default: one per core, or XLA_FLAGS' count)")
    p.add_argument("--cpu-kernels", choices=("plain", "fused", "fused-fma"), default="plain",
                   help="how XLA forms its CPU kernels (smojax.use_cpu_kernels): plain (default, XLA's own), fused "
                        "(several outputs per kernel, no FMA: the default engine 1.6-2.2x faster, results still "
                        "independent of devices and metrics), fused-fma (the component form 1.3-1.9x faster, last "
                        "bits depend on the device count); XLA_FLAGS naming --xla_backend_extra_options or "
                        "--xla_cpu_max_isa win")
    p.add_argument("--cpu-loops", choices=("split", "whole"), default="split",
                   help="how XLA compiles a time loop (smojax.use_cpu_kernels): split (default: each "
                        "step's kernels dispatched one by one), whole (the loop as one function: the same results, "
                        "the component form up to 2.2x faster at small batches per device, 1.5-2x the "
                        "compilation time)")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not keep compiled programs on disk (default: in ~/.cache/smojax/jax, or $SMOJAX_CACHE_DIR)")


def _plugin_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import a plug-in module (name or .py path) that registers controllers (repeatable)")


def _engine_args(p: argparse.ArgumentParser) -> None:
    """The options of every command that runs the sweep engine."""
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--resume", action="store_true", help="skip chunks already written")
    p.add_argument("--shard", type=_shard, default=(0, 1), metavar="i/n", help="run the i-th of n slices")
    p.add_argument("--chunk-size", type=_positive_int, default=None, help="settings per compiled call (default: from the file)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--dask", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run one task per chunk on Dask: a scheduler address (tcp://host:port), or none to start a "
                        "LocalCluster of one worker process per core")
    _devices_arg(p)
    _plugin_arg(p)


def _version_line() -> str:
    """``smojax X (jax ..., jaxlib ..., numpy ..., python ...)``, from the installed metadata
    (nothing imported: the line a bug report should quote)."""
    import platform
    from importlib import metadata

    def v(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    libs = ", ".join(f"{n} {v(n)}" for n in ("jax", "jaxlib", "numpy", "optax", "xarray", "zarr"))
    return f"smojax {v('smojax')} ({libs}, python {platform.python_version()})"


class _Version(argparse.Action):
    """``--version``: the line as it is (argparse's own action would wrap it to the terminal)."""

    def __call__(self, parser, namespace, values, option_string=None):
        print(_version_line())
        parser.exit()


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="smojax", description="Batch simulator for SMOBC bilateral teleoperation.")
    ap.add_argument("--version", action=_Version, nargs=0,
                    help="print the versions of smojax and of the libraries its results depend on, and exit")
    sub = ap.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("reproduce", help="run the paper's Section 4 scenarios; write figures and Table 2")
    rp.add_argument("--out", required=True, help="output directory")
    _devices_arg(rp)
    rp.set_defaults(run=cmd_reproduce)

    sp = sub.add_parser("sweep", help="run a sweep file; write labelled results and region maps")
    sp.add_argument("file", help="sweep file (TOML), e.g. sweeps/quickstart.toml")
    _engine_args(sp)
    sp.add_argument("--no-plot", action="store_true", help="do not draw region maps at the end")
    sp.add_argument("--verify", type=_fraction, default=None, metavar="FRACTION",
                    help="after the run, recheck the settings next to the region's boundary and this fraction of the "
                         "rest at dt / refine (default: the file's [verify], else no check)")
    sp.set_defaults(run=cmd_sweep)

    pp = sub.add_parser("plot", help="draw region maps of a finished sweep")
    pp.add_argument("dir", help="sweep output directory")
    pp.add_argument("--x", default=None, help="dimension on the x axis")
    pp.add_argument("--y", default=None, help="dimension on the y axis")
    pp.add_argument("--reduce", default=None, choices=["min", "median", "max", "mean"])
    pp.add_argument("--metric", action="append", default=None, help="metric to map (repeatable)")
    pp.set_defaults(run=cmd_plot)

    tp = sub.add_parser("tune", help="tune gains and mu by gradient on a tuning file; write tuned.toml and a report")
    tp.add_argument("file", help="tuning file (TOML with a [tune] section), e.g. sweeps/tune_joint.toml")
    tp.add_argument("--out", required=True, help="output directory")
    tp.add_argument("--quiet", action="store_true", help="no per-step progress")
    _devices_arg(tp)
    _plugin_arg(tp)
    tp.set_defaults(run=cmd_tune)

    rb = sub.add_parser("robustness", help="Monte Carlo robustness study; write report.html, report.md, summary.json")
    rb.add_argument("file", help="robustness file (TOML with [robustness]), e.g. sweeps/robustness_paper.toml")
    _engine_args(rb)
    rb.add_argument("--rerun", type=int, default=None, metavar="SAMPLE", help="re-simulate one sample with trajectories")
    rb.add_argument("--verify", type=_fraction, default=None, metavar="FRACTION",
                    help="share of the samples away from the boundary rechecked at a refined step (default: the "
                         "file's [verify] fraction, else 0.02); 0 turns the check off")
    rb.set_defaults(run=cmd_robustness)

    mp = sub.add_parser("merge", help="join the slices of a sharded sweep")
    mp.add_argument("dirs", nargs="+", help="shard output directories")
    mp.add_argument("--out", required=True, help="merged output directory")
    mp.add_argument("--no-plot", action="store_true")
    _devices_arg(mp)
    _plugin_arg(mp)
    mp.set_defaults(run=cmd_merge)
    return ap


def _check_out(out: str) -> None:
    """``--out`` must be a directory or not exist yet (checked before any work)."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"--out: got {out!r}; it is an existing file, not a directory (name a new or existing folder)")


def _plot(out: str, x=None, y=None, reduce=None, metrics=None) -> list[str]:
    from smojax.controllers import get_controller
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
    try:
        space = get_controller(config["controller"]).space_of(config["variant"])
    except (ValueError, KeyError):  # a plug-in not imported in this process
        space = "task"
    default_err = "e_ss_rad" if space == "joint" else "eps_ss_mm"
    metrics = metrics or pcfg.get("metrics") or [m for m in ("t_settle_s", default_err) if m in ds]
    from smojax.studies import verify

    report = verify.load_report(out)
    flipped = None
    if report is not None:
        flipped = np.zeros(ds["status"].size, bool)
        flipped[report["flipped_settings"]] = True
        flipped = flipped.reshape(ds["status"].shape)
    written = []
    for m in metrics:
        if m not in ds:
            raise ValueError(f"--metric: got {m!r}; not stored in this sweep (metrics.keep)")
        fig = plots.fig_region(ds, m, x or pcfg.get("x"), y or pcfg.get("y"), reduce or pcfg.get("reduce", "median"), region,
                               flipped=flipped)
        path = os.path.join(out, f"region_{m}.png")
        plots.save(fig, path)
        written.append(path)
    return written


def _check_verify(sw, fraction) -> None:
    """A bad ``[verify]`` table or ``--verify`` fails here, before anything runs."""
    from smojax.studies.verify import parse_verify

    parse_verify(sw.spec.file, sw.spec.extra.get("verify"), sw.spec.seed, fraction)


def _verify(sw, ds, out, fraction, default=None, max_flips=0.0) -> dict | None:
    """The step-size check of a finished run, when asked for (``--verify``, ``[verify]`` or ``default``)."""
    from smojax.studies import verify

    tab = sw.spec.extra.get("verify")
    if fraction is None and (tab is None or "fraction" not in tab) and default is not None:
        fraction = default
    spec = verify.parse_verify(sw.spec.file, tab, sw.spec.seed, fraction, max_flips)
    if spec is None:
        return None
    report = verify.run(sw, ds, spec, out)
    print(verify.one_line(report) + f"; wrote {os.path.join(out, verify.JSON)} and {verify.MARKDOWN}")
    return report


def _finish(sw, out, man, no_plot: bool, verify_fraction=None) -> None:
    from smojax._types import STATUS_OK
    from smojax.studies.store import assemble

    if man["missing"]:
        print(f"{len(man['missing'])} of {man['n_chunks']} chunks not in {out} yet (other shards); "
              f"join the shard directories with: smojax merge DIR... --out DIR", file=sys.stderr)
        return
    ds = assemble(sw, out, man)
    n_ok = int((ds["status"].values == STATUS_OK).sum())
    what = "" if sw.spec.axes else (f" (the file has no [[axes]]: one setting, scenario {sw.spec.scenario!r} "
                                    "with its [config] and [params])")
    print(f"{sw.size} setting{'s' if sw.size != 1 else ''}{what}: {n_ok} ok, {sw.size - n_ok} not ok; "
          f"wrote {os.path.join(out, 'results.nc')} and results.csv")
    _verify(sw, ds, out, verify_fraction)
    if not no_plot:
        for p in _plot(out):
            print(f"wrote {p}")


def _run_engine(sw, args, kind: str) -> dict:
    """The sweep's chunks on the local devices, or on Dask with ``--dask``."""
    if args.dask is None:
        from smojax.studies import executor

        return executor.run_sweep(sw, args.out, resume=args.resume, shard=args.shard, chunk_size=args.chunk_size,
                                  progress=not args.quiet)
    from smojax.studies import dask_executor

    return dask_executor.run_sweep(sw, args.out, kind=kind, address=None if args.dask == "local" else args.dask,
                                   resume=args.resume, shard=args.shard, chunk_size=args.chunk_size,
                                   progress=not args.quiet)


def cmd_reproduce(args) -> int:
    from smojax.studies.reproduce import reproduce

    _check_out(args.out)
    reproduce(args.out)
    return 0


def cmd_sweep(args) -> int:
    from smojax.studies import plan

    _check_out(args.out)
    sw = plan.load(args.file, plugins=tuple(args.plugin))  # validation happens here, before any compilation
    _check_verify(sw, args.verify)
    man = _run_engine(sw, args, "sweep")
    _finish(sw, args.out, man, args.no_plot, args.verify)
    return 0


def cmd_plot(args) -> int:
    for p in _plot(args.dir, args.x, args.y, args.reduce, args.metric):
        print(f"wrote {p}")
    return 0


def cmd_tune(args) -> int:
    from smojax.studies import tuning

    _check_out(args.out)
    job = tuning.load(args.file, plugins=tuple(args.plugin))  # validation happens here, before any compilation
    s = tuning.run(job, args.out, progress=not args.quiet)
    val = {r["candidate"]: r for r in s["metrics"] if r["samples"] == "validation"}
    for name, r in val.items():
        print(f"{name:>14}: validation objective {r['objective']:.4g}, median settling {r['t_settle_median_s']:.4g} s, "
              f"settled {100 * r['settled_fraction']:.0f}%")
    if s["winner"]:
        print(f"gradient vs random search (same number of simulations): {s['winner'].replace('_', ' ')} wins")
    print(f"wrote {os.path.join(args.out, 'tuned.toml')}, report.md, summary.json, loss.csv, metrics.csv")
    return 0


def cmd_robustness(args) -> int:
    from smojax.studies import robustness
    from smojax.studies.store import assemble

    _check_out(args.out)
    study = robustness.load(args.file, plugins=tuple(args.plugin))  # validation happens here, before any compilation
    _check_verify(study.sweep, args.verify)
    if args.rerun is not None:
        os.makedirs(args.out, exist_ok=True)
        print(f"wrote {robustness.rerun(study, args.rerun, args.out)}")
        return 0
    man = _run_engine(study.sweep, args, "robustness")
    if man["missing"]:
        print(f"{len(man['missing'])} of {man['n_chunks']} chunks not in {args.out} yet (other shards); "
              f"join them with: smojax merge DIR... --out DIR, then rerun with --resume", file=sys.stderr)
        return 0
    ds = assemble(study.sweep, args.out, man)
    report = _verify(study.sweep, ds, args.out, args.verify, default=robustness.VERIFY_DEFAULT,
                     max_flips=robustness.VERIFY_MAX_FLIPS)
    s = robustness.write_report(study, ds, args.out, verify=report)
    for c, v in s["controllers"].items():
        lo, hi = v["success_ci95"]
        print(f"{c:>12}: success {100 * v['success_rate']:.2f}% (95% CI {100 * lo:.2f}-{100 * hi:.2f}%), "
              f"median settling {v['t_settle_median_s']:.3g} s")
    print(f"wrote {os.path.join(args.out, 'report.html')}, report.md, summary.json")
    return 0


def cmd_merge(args) -> int:
    from smojax.studies import plan
    from smojax.studies.store import merge

    _check_out(args.out)
    man = merge(args.dirs, args.out)
    recorded = []
    for d in args.dirs:
        path = os.path.join(d, "plugins.json")
        if os.path.exists(path):
            with open(path) as f:
                recorded += [p for p in json.load(f) if os.path.exists(p)]
    sw = plan.load(os.path.join(args.out, "sweep.toml"), plugins=tuple(dict.fromkeys(recorded + args.plugin)))
    from smojax.studies.store import fill_zarr

    fill_zarr(sw, args.out, man)
    _finish(sw, args.out, man, args.no_plot)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")  # files only, no display needed
    import jax

    from smojax.engine.runtime import use_compile_cache, use_cpu_kernels, use_host_devices

    use_host_devices(getattr(args, "devices", None))  # before any JAX computation
    use_cpu_kernels(getattr(args, "cpu_kernels", "plain"), getattr(args, "cpu_loops", "split"))  # likewise
    if not getattr(args, "no_compile_cache", True):
        use_compile_cache()
    jax.config.update("jax_enable_x64", True)
    from smojax.studies.files import ConfigError

    try:
        return args.run(args)
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"smojax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
