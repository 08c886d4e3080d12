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


def assemble(sw: Sweep, out: str, man: dict):
    """Build the dataset from complete chunks, write ``results.nc`` and ``results.csv``."""
    import jax
    import xarray as xr

    data = load_chunks(out, man["n_chunks"])
    rows = data["rows"]
    if not np.array_equal(rows, np.arange(sw.size)):
        raise ConfigError(f"{out}: chunk files do not cover settings 0..{sw.size - 1} exactly")
    spec = sw.spec
    dims = [g for g, _ in spec.groups]
    shape = spec.shape or ()
    coords = {}
    for ax in spec.axes:
        vals = np.asarray(ax.values)
        coords[ax.name] = ((ax.group,), vals, {"path": ax.path, "kind": ax.kind, "log": int(ax.log)})
    variables = {}
    for k in spec.keep:
        info = METRICS[k]
        variables[k] = (dims, data[f"metric.{k}"].reshape(shape), {"units": info.units, "long_name": info.long_name})
    variables["status"] = (dims, data["status"].reshape(shape).astype(np.int32),
                           {"flag_values": " ".join(map(str, STATUS_NAMES)),
                            "flag_meanings": " ".join(STATUS_NAMES.values()), "long_name": "per-setting status"})
    variables["t_fail"] = (dims, data["t_fail"].reshape(shape), {"units": "s", "long_name": "time of failure (inf when ok)"})
    if "traj.eps" in data:
        t = data["traj.t"]
        variables["traj_eps_m"] = (dims + ["time", "coord"], data["traj.eps"].reshape(shape + data["traj.eps"].shape[1:]))
        variables["traj_e_rad"] = (dims + ["time", "coord"], data["traj.e"].reshape(shape + data["traj.e"].shape[1:]))
        coords["time"] = (("time",), t, {"units": "s"})
    dev = jax.devices()
    attrs = {
        "sweep_name": spec.name,
        "sweep_file": spec.text,
        "sweep_digest": sw.digest,
        "scenario": spec.scenario,
        "config": json.dumps({k: getattr(sw.config, k) for k in sw.config.__dataclass_fields__}),
        "region": json.dumps(spec.region.__dict__ if spec.region else None),
        "plot": json.dumps(spec.plot),
        "versions": json.dumps(_versions()),
        "device": f"{dev[0].platform}:{dev[0].device_kind} x{len(dev)}",
        "dtype": sw.config.dtype,
        "chunk_size": man["chunk_size"],
    }
    ds = xr.Dataset(variables, coords={k: v for k, v in coords.items()}, attrs=attrs)
    tmp = os.path.join(out, f".{DATASET}.tmp")
    ds.to_netcdf(tmp, engine="scipy")
    os.replace(tmp, os.path.join(out, DATASET))
    write_table(sw, data, os.path.join(out, TABLE))
    return ds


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
