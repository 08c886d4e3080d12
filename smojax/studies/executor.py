"""The local executor: chunks of a sweep plan -> compiled batched runs on the local devices.

Each chunk is spread over all local devices along the batch axis and run through the
one run core (:func:`smojax.engine.simulate.compile`); its metrics and status are
written atomically to ``DIR/chunks/chunk_NNNNN.npz``. ``resume`` skips chunks already
on disk; ``shard = (i, n)`` runs chunks ``c`` with ``c % n == i`` so that array jobs or
hosts split one sweep (join them with ``smojax merge``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import warnings
from typing import Callable

import jax
import numpy as np

from smojax.engine import axes, codegen
from smojax.engine.params import Params
from smojax.engine.simulate import compile as compile_run
from smojax.engine.simulate import compile_segmented, device_batch_size, shard
from smojax.studies.chunks import chunk_path, manifest, remove_stale_tmp, write_json_atomic, write_npz_atomic
from smojax.studies.files import ConfigError
from smojax.studies.plan import Sweep, build_batch, chunk_rows, config_for, default_chunk_size, param_axes
from smojax.studies.store import init_zarr, write_region

# each call's batch: the chunk padded to a multiple of the devices, two settings or more each
device_chunk_size = device_batch_size


def _shared(batch: Params, in_axes) -> Params:
    """``batch`` with each leaf that ``in_axes`` shares reduced to its one value
    (:func:`smojax.engine.axes.take_shared`).

    Raises:
      RuntimeError: if such a leaf differs between the settings (the plan and the batch disagree).
    """
    try:
        return axes.take_shared(batch, in_axes)
    except ValueError as e:
        raise RuntimeError(f"sweep batch: the plan shares a leaf its settings vary: {e}") from None


def _on_devices(batch: Params, dtype, in_axes=0) -> tuple[Params, tuple]:
    """``batch`` (host arrays, floats in ``dtype``) sharded along its setting axis over the local
    devices, one equal slice each (the leaves ``in_axes`` shares copied whole to each), and
    those devices.

    The program that runs it (``compile(..., devices=...)``) runs on every device the
    single-device program on its slice, so a setting's results do not depend on the device
    count; it is compiled once, not once per device.
    """
    devices = tuple(jax.devices())
    batch = jax.tree_util.tree_map(
        lambda x: np.asarray(x, dtype=dtype) if np.issubdtype(np.asarray(x).dtype, np.floating) else np.asarray(x), batch)
    return shard(_shared(batch, in_axes), devices, in_axes), (devices if len(devices) > 1 else None)


def _always_segmented(cfg) -> bool:
    """Whether a chunk runs in time segments without a progress callback too.

    Where the default engine's batches run in chunks of one size (a jaxlib without XLA's loop
    emitters, :func:`smojax.engine.codegen.in_fixed_chunks`), XLA compiles a run in one call and
    the same run in segments to programs whose last bits differ (under jaxlib 0.12.1 its fusion
    emitters contract multiply-adds per fusion, and the fusions differ with what the program
    holds: S1's task positions 1e-16 apart after one step, 1e-5 relative after 2000). Every
    chunk is then segmented, so that its results do not depend on whether progress is shown,
    nor on the executor (a Dask worker reports progress). Under the loop emitters both forms
    give the same bits, and a chunk without progress runs in one call.
    """
    return codegen.in_fixed_chunks(cfg.codegen, cfg.engine)


def run_chunk(sw: Sweep, rows: np.ndarray, chunk_size: int, combo: int = 0, config=None,
              keep: tuple[str, ...] | None = None,
              on_progress: Callable[[float], None] | None = None) -> dict[str, np.ndarray]:
    """Simulate the settings ``rows`` (padded to ``chunk_size``); returns numpy results.

    Args:
      config: run with this :class:`~smojax.engine.params.SimConfig` instead of the
        combination's (the step-size check reruns settings at a refined step this way).
      keep: the metrics to return (default: the file's ``[metrics] keep``); only these are
        accumulated (``SimConfig.metrics``).
      on_progress: called with the settings' worth of simulated time done after each time
        segment (the run is then cut into segments, with the same results); a run with
        trajectories runs in one piece. Where :func:`_always_segmented` holds, the run is cut
        into segments without a callback too.
    """
    n = len(rows)
    keep = tuple(keep or sw.spec.keep)
    # only the metrics returned are accumulated (the same values, less work per step)
    cfg = dataclasses.replace(config or config_for(sw, combo), metrics=keep)
    padded = np.concatenate([rows, np.full(chunk_size - n, rows[-1], dtype=rows.dtype)])
    in_axes = param_axes(sw)  # the leaves no axis varies: shared, computed once per step for the batch
    batch, devices = _on_devices(build_batch(sw, padded), np.dtype(cfg.dtype), in_axes)
    if (on_progress is not None or _always_segmented(cfg)) and cfg.save_every is None:
        seg = compile_segmented(cfg, batched=True, devices=devices, in_axes=in_axes)
        carry = seg.start(batch)
        for _ in range(seg.n_segments):
            carry = seg.advance(batch, carry)
            if on_progress is not None:  # waited for only to be reported; otherwise dispatched ahead
                jax.block_until_ready(carry)
                on_progress(n / seg.n_segments)
        res = seg.finish(carry)
    else:
        res = compile_run(cfg, batched=True, devices=devices, in_axes=in_axes)(batch)
        if on_progress is not None:
            jax.block_until_ready(res)
            on_progress(float(n))
    res = jax.tree_util.tree_map(np.asarray, res)
    out = {f"metric.{k}": np.asarray(getattr(res.metrics, k))[:n] for k in keep}
    out["status"] = np.asarray(res.status)[:n].astype(np.int32)
    out["t_fail"] = np.asarray(res.t_fail)[:n]
    out["rows"] = rows
    if res.traj is not None:
        out["traj.t"] = np.asarray(res.traj.t)[0]
        out["traj.eps"] = np.asarray(res.traj.diag.eps)[:n, :, 0]
        out["traj.e"] = np.asarray(res.traj.diag.e)[:n, :, 0]
        out["traj.q"] = np.asarray(res.traj.state.q)[:n]
    return out


def finish_chunk(sw: Sweep, out: str, c: int, chunk_size: int, res: dict) -> None:
    """Store chunk ``c``: its region of ``results.zarr``, then its chunk file (which marks it done)."""
    write_region(sw, out, c, chunk_size, res)
    write_npz_atomic(chunk_path(out, c), res)


def progress_bar(total: float, desc: str, unit: str = "setting"):
    """A progress bar on stderr (tqdm) that shows settings per second and the time left."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, smoothing=0.1,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:,.0f}/{total:,.0f} {unit}s "
                           "[{elapsed}<{remaining}, {rate_fmt}]")


def prepare_output(sw: Sweep, out: str, man: dict, resume: bool) -> None:
    """Check ``out`` against ``man`` (same sweep and chunking to resume), then write the manifest,
    the sweep file, the plug-in list and the empty results store (every executor does this)."""
    os.makedirs(os.path.join(out, "chunks"), exist_ok=True)
    mpath = os.path.join(out, "manifest.json")
    if os.path.exists(mpath):
        with open(mpath) as f:
            old = json.load(f)
        if old != man:
            if not resume:
                raise ConfigError(f"{out}: holds results of another sweep or chunking ({old.get('name')}, "
                                  f"digest {old.get('digest')}); use a new --out directory")
            raise ConfigError(f"{out}: --resume needs the same sweep file and chunk size "
                              f"(stored digest {old.get('digest')}, chunk {old.get('chunk_size')}; "
                              f"now {man['digest']}, chunk {man['chunk_size']})")
    write_json_atomic(mpath, man)
    with open(os.path.join(out, "sweep.toml"), "w") as f:
        f.write(sw.spec.text)
    if sw.plugins:  # so that merge, plot and resume in another folder find the plug-ins again
        write_json_atomic(os.path.join(out, "plugins.json"), list(sw.plugins))
    init_zarr(sw, out, man)


def run_sweep(
    sw: Sweep,
    out: str,
    resume: bool = False,
    shard: tuple[int, int] = (0, 1),
    chunk_size: int | None = None,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
) -> dict:
    """Run (this shard of) a sweep, writing one file per chunk into ``out/chunks``.

    Args:
      sw: a loaded :class:`Sweep`.
      out: output directory.
      resume: skip chunks already written (the sweep file must be unchanged).
      shard: ``(i, n)``: run only chunks ``c`` with ``c % n == i``.
      chunk_size: override the chunk size (else from the file or the memory budget).

    Returns:
      The manifest (with ``"missing"``: chunks not yet on disk).

    Raises:
      ConfigError: if ``out`` holds results of a different sweep file or chunking.
    """
    for w in sw.warnings:
        warnings.warn(w, stacklevel=2)
    size = chunk_size or default_chunk_size(sw, 1)  # the blocks: independent of the devices
    compiled = device_chunk_size(size, len(jax.devices()))  # each call padded for the devices
    man = manifest(sw, size)
    prepare_output(sw, out, man, resume)
    i, n = shard
    mine = [c for c in range(man["n_chunks"]) if c % n == i]
    todo = [c for c in mine if not (resume and os.path.exists(chunk_path(out, c)))]
    remove_stale_tmp(out, todo)
    plan_rows = [chunk_rows(sw, c, size) for c in todo]
    bar = progress_bar(sum(len(r) for _, r in plan_rows), sw.spec.name) if progress else None
    try:
        for c, (combo, rows) in zip(todo, plan_rows):
            res = run_chunk(sw, rows, compiled, combo, on_progress=bar.update if bar else None)
            finish_chunk(sw, out, c, size, res)
            if on_chunk:
                on_chunk(c)
    finally:
        if bar is not None:
            bar.close()
    man["missing"] = [c for c in range(man["n_chunks"]) if not os.path.exists(chunk_path(out, c))]
    return man


def run_file(sweep, out: str | None = None, *, resume: bool = False, progress: bool = False,
             chunk_size: int | None = None, plugins: tuple[str, ...] = ()):
    """A sweep file (or a loaded :class:`Sweep`) -> its labelled ``xarray.Dataset``.

    Runs every chunk locally, assembles ``results.nc`` / ``results.csv`` in ``out`` (a
    temporary directory, removed afterwards, when ``None``) and returns the dataset
    loaded into memory.
    """
    import tempfile

    from smojax.studies.plan import load
    from smojax.studies.store import assemble

    sw = sweep if isinstance(sweep, Sweep) else load(sweep, plugins=plugins)
    if out is None:
        with tempfile.TemporaryDirectory(prefix="smojax-") as tmp:
            return run_file(sw, tmp, progress=progress, chunk_size=chunk_size).load()
    man = run_sweep(sw, out, resume=resume, chunk_size=chunk_size, progress=progress)
    return assemble(sw, out, man)
