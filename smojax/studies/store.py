"""Sweep results on disk: chunk files -> one labelled dataset (netCDF) and a tidy CSV.

The dataset has one dimension per swept axis group, one coordinate per axis, one
variable per metric plus ``status`` (0 ok, 1 nonfinite, 2 diverged) and
``t_fail``; its attributes hold the sweep file, the resolved configuration, the
package versions, the device and the dtype. Host side only: no physics here.
"""

from __future__ import annotations

import glob
import json
import os
import platform
import shutil

import numpy as np

from smojax._types import STATUS_NAMES
from smojax.studies.files import ConfigError
from smojax.engine.metrics import METRICS
from smojax.studies.chunks import chunk_path, load_chunks, write_json_atomic
from smojax.studies.plan import Sweep, setting_values

DATASET = "results.nc"
TABLE = "results.csv"


def _versions() -> dict:
    import jax
    import xarray

    import smojax

    return {"smojax": smojax.__version__, "jax": jax.__version__, "numpy": np.__version__,
            "xarray": xarray.__version__, "python": platform.python_version()}


def _attrs(sw: Sweep, man: dict) -> dict:
    import jax

    from smojax.engine.runtime import cpu_kernels, cpu_loops

    spec = sw.spec
    dev = jax.devices()
    return {
        "sweep_name": spec.name,
        "sweep_file": spec.text,
        "sweep_digest": sw.digest,
        "scenario": spec.scenario,
        "config": json.dumps({k: getattr(sw.config, k) for k in sw.config.__dataclass_fields__}),
        "region": json.dumps(spec.region.__dict__ if spec.region else None),
        "plot": json.dumps(spec.plot),
        "versions": json.dumps(_versions()),
        "device": f"{dev[0].platform}:{dev[0].device_kind} x{len(dev)}",
        "cpu_kernels": cpu_kernels(),
        "cpu_loops": cpu_loops(),
        "dtype": sw.config.dtype,
        "chunk_size": man["chunk_size"],
    }


def _traj_time(sw: Sweep) -> np.ndarray:
    """The trajectory sample times, computed as the run computes them (same bits)."""
    import jax.numpy as jnp

    cfg = sw.config
    k = cfg.save_every
    return np.asarray(jnp.arange(cfg.n_steps // k, dtype=jnp.dtype(cfg.dtype)) * (k * cfg.dt))


def layout(sw: Sweep) -> dict:
    """``{variable: (chunk-file key, extra dims, extra shape, dtype, attrs)}`` of the results."""
    float_t = np.dtype(sw.config.dtype)
    out = {}
    for k in sw.spec.keep:
        info = METRICS[k]
        out[k] = (f"metric.{k}", [], (), float_t, {"units": info.units, "long_name": info.long_name})
    out["status"] = ("status", [], (), np.dtype(np.int32),
                     {"flag_values": " ".join(map(str, STATUS_NAMES)), "flag_meanings": " ".join(STATUS_NAMES.values()),
                      "long_name": "per-setting status"})
    out["t_fail"] = ("t_fail", [], (), float_t, {"units": "s", "long_name": "time of failure (inf when ok)"})
    if sw.config.save_every:
        n_t = sw.config.n_steps // sw.config.save_every
        out["traj_eps_m"] = ("traj.eps", ["time", "coord"], (n_t, 2), float_t, {})
        out["traj_e_rad"] = ("traj.e", ["time", "coord"], (n_t, 2), float_t, {})
    return out


def _dataset(sw: Sweep, man: dict, arrays: dict):
    """The labelled dataset from ``{chunk-file key: (N, ...) array}`` (or full-shape dask arrays)."""
    import xarray as xr

    spec = sw.spec
    dims = [g for g, _ in spec.groups]
    shape = spec.shape or ()
    coords = {}
    for ax in spec.axes:
        coords[ax.name] = ((ax.group,), np.asarray(ax.values), {"path": ax.path, "kind": ax.kind, "log": int(ax.log)})
    variables = {}
    for name, (key, extra_dims, extra_shape, _, attrs) in layout(sw).items():
        a = arrays[key]
        variables[name] = (dims + extra_dims, a.reshape(shape + tuple(extra_shape)), attrs)
    if sw.config.save_every:
        coords["time"] = (("time",), _traj_time(sw), {"units": "s"})
    return xr.Dataset(variables, coords=coords, attrs=_attrs(sw, man))


def assemble(sw: Sweep, out: str, man: dict):
    """Build the dataset from complete chunks, write the exports ``results.nc`` and ``results.csv``."""
    data = load_chunks(out, man["n_chunks"])
    rows = data["rows"]
    if not np.array_equal(rows, np.arange(sw.size)):
        raise ConfigError(f"{out}: chunk files do not cover settings 0..{sw.size - 1} exactly")
    data = {k: (v.astype(np.int32) if k == "status" else v) for k, v in data.items()}
    ds = _dataset(sw, man, data)
    tmp = os.path.join(out, f".{DATASET}.tmp")
    ds.to_netcdf(tmp, engine="scipy")
    os.replace(tmp, os.path.join(out, DATASET))
    write_table(sw, data, os.path.join(out, TABLE))
    return ds


# ----------------------------------------------------------------------------- the Zarr store

ZARR = "results.zarr"


def _fill(dtype):
    return np.iinfo(dtype).min if np.issubdtype(dtype, np.integer) else np.nan


def init_zarr(sw: Sweep, out: str, man: dict, wait_s: float = 120.0) -> str:
    """Write the store's layout once (dimensions, coordinates, attributes, empty variables).

    Its storage chunks are the sweep's chunk blocks, so every chunk owns whole storage chunks
    and writers never overlap. Shard jobs sharing ``out`` race here: one creates it (an
    exclusive lock file decides who), the others wait for it, at most ``wait_s`` seconds.
    """
    import time

    import dask.array as da

    from smojax.studies.plan import chunk_block

    path = os.path.join(out, ZARR)
    done = os.path.join(out, f".{ZARR}.ready")
    if os.path.exists(done):
        return path
    lock = os.path.join(out, f".{ZARR}.lock")
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        t0 = time.monotonic()
        while not os.path.exists(done):
            if time.monotonic() - t0 > wait_s:
                raise ConfigError(f"{out}: {lock} exists but the store was not finished within {wait_s:g} s; "
                                  "if no other job is writing it, delete the lock and rerun") from None
            time.sleep(0.2)
        return path
    os.close(fd)
    block = tuple(chunk_block(sw, man["chunk_size"]))
    shape = tuple(sw.spec.shape)
    arrays, encoding = {}, {}
    for name, (key, _, extra_shape, dtype, _) in layout(sw).items():
        full, chunks = shape + tuple(extra_shape), block + tuple(extra_shape)
        arrays[key] = da.full(full, _fill(dtype), dtype=dtype, chunks=chunks or -1)
        encoding[name] = {"chunks": chunks} if chunks else {}
    ds = _dataset(sw, man, arrays)  # reshapes to the same shape: the dask chunks stay the blocks
    ds.to_zarr(path, mode="w", compute=False, encoding=encoding, consolidated=True, zarr_format=2)
    with open(done, "w") as f:
        f.write("ready\n")
    return path


def write_region(sw: Sweep, out: str, c: int, chunk_size: int, res: dict) -> None:
    """Write chunk ``c``'s results (a chunk file's arrays) into its region of the store."""
    import xarray as xr

    from smojax.studies.plan import chunk_region

    region = chunk_region(sw, c, chunk_size)
    dims = [g for g, _ in sw.spec.groups]
    block = tuple(s.stop - s.start for s in region)
    variables = {}
    for name, (key, extra_dims, extra_shape, dtype, _) in layout(sw).items():
        a = np.asarray(res[key]).astype(dtype, copy=False)
        variables[name] = (dims + extra_dims, a.reshape(block + tuple(extra_shape)))
    ds = xr.Dataset(variables)
    ds.to_zarr(os.path.join(out, ZARR), region={d: s for d, s in zip(dims, region)} if dims else "auto",
               consolidated=False, zarr_format=2)


def open_zarr(out: str):
    """Open ``out/results.zarr`` as an xarray Dataset (lazy)."""
    import xarray as xr

    return xr.open_zarr(os.path.join(out, ZARR))


def _cell(v) -> str:
    """A CSV cell: floats with full precision (repr), anything else as text."""
    try:
        return repr(float(v))
    except (TypeError, ValueError):
        return str(v)


def write_table(sw: Sweep, data: dict, path: str) -> None:
    """Tidy CSV: one row per setting with its index, axis values, metrics and status name."""
    import csv

    rows = data["rows"]
    vals = setting_values(sw, rows)
    cols = ["setting"] + list(vals) + list(sw.spec.keep) + ["status", "t_fail"]
    tmp = f"{path}.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for j, r in enumerate(rows):
            line = [int(r)] + [_cell(vals[a][j]) for a in vals]
            line += [repr(float(data[f"metric.{k}"][j])) for k in sw.spec.keep]
            line += [STATUS_NAMES[int(data["status"][j])], repr(float(data["t_fail"][j]))]
            w.writerow(line)
    os.replace(tmp, path)


def open_results(out: str):
    """Open ``out/results.nc`` as an xarray Dataset (loaded into memory)."""
    import xarray as xr

    with xr.open_dataset(os.path.join(out, DATASET), engine="scipy") as ds:
        return ds.load()


def merge(sources: list[str], out: str) -> dict:
    """Copy the chunk files of several shard directories into ``out`` (same sweep only).

    Returns:
      The merged manifest with ``"missing"`` chunks.
    """
    mans = []
    for s in sources:
        p = os.path.join(s, "manifest.json")
        if not os.path.exists(p):
            raise ConfigError(f"{s}: no manifest.json; not a sweep output directory")
        with open(p) as f:
            mans.append(json.load(f))
    first = mans[0]
    for s, m in zip(sources[1:], mans[1:]):
        if m != first:
            raise ConfigError(f"{s}: belongs to another sweep or chunking (digest {m.get('digest')} vs {first.get('digest')})")
    os.makedirs(os.path.join(out, "chunks"), exist_ok=True)
    write_json_atomic(os.path.join(out, "manifest.json"), first)
    for s in sources:
        if os.path.abspath(s) != os.path.abspath(out):
            if not os.path.exists(os.path.join(out, "sweep.toml")) and os.path.exists(os.path.join(s, "sweep.toml")):
                shutil.copyfile(os.path.join(s, "sweep.toml"), os.path.join(out, "sweep.toml"))
            for src in sorted(glob.glob(os.path.join(s, "chunks", "chunk_*.npz"))):
                dst = os.path.join(out, "chunks", os.path.basename(src))
                if not os.path.exists(dst):
                    shutil.copyfile(src, dst + ".tmp")
                    os.replace(dst + ".tmp", dst)
    first["missing"] = [c for c in range(first["n_chunks"]) if not os.path.exists(chunk_path(out, c))]
    return first


def fill_zarr(sw: Sweep, out: str, man: dict) -> None:
    """Write every chunk file of ``out`` into its region of ``out/results.zarr`` (after a merge)."""
    init_zarr(sw, out, man)
    for c in range(man["n_chunks"]):
        if os.path.exists(chunk_path(out, c)):
            with np.load(chunk_path(out, c)) as z:
                write_region(sw, out, c, man["chunk_size"], {k: z[k] for k in z.files})
