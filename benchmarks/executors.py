"""Wall time of one sweep file run locally on all cores and on a 2-worker Dask LocalCluster.

Usage::

    python benchmarks/executors.py [FILE] [--json OUT]

Runs, one after the other in fresh processes (compile cache off, so both compile):
``smojax sweep FILE --out TMP --quiet --no-plot --no-compile-cache`` (local executor, one host
device per core) and the same with ``--dask`` (a LocalCluster of one worker process per
core, one thread each). Reports each wall time (start-up, compilation, results and exports
included) and the cluster's overhead over the local run; checks that the results are equal.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def _run(file: str, out: str, *extra: str) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", file, "--out", out, "--quiet", "--no-plot",
                        "--no-compile-cache", *extra], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode:
        raise SystemExit(r.stderr)
    return wall


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", default=os.path.join(HERE, "sweep_10k.toml"))
    ap.add_argument("--json", help="write the figures to this file")
    args = ap.parse_args()
    import numpy as np
    import xarray as xr

    with tempfile.TemporaryDirectory() as tmp:
        local = _run(args.file, os.path.join(tmp, "local"))
        dask = _run(args.file, os.path.join(tmp, "dask"), "--dask")
        a = xr.open_dataset(os.path.join(tmp, "local", "results.nc"), engine="scipy")
        b = xr.open_dataset(os.path.join(tmp, "dask", "results.nc"), engine="scipy")
        same = all(np.array_equal(a[k].values, b[k].values, equal_nan=True) for k in a.data_vars)
        size = int(a["status"].size)
    rec = {"file": os.path.relpath(args.file), "settings": size, "cores": os.cpu_count(), "local_all_cores_s": round(local, 1),
           "dask_localcluster_s": round(dask, 1), "overhead": round(dask / local - 1, 3), "identical": same}
    print(json.dumps(rec, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rec, f, indent=2)


if __name__ == "__main__":
    main()
