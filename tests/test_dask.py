"""Past one machine: a real Dask scheduler and workers on 127.0.0.1, a worker killed with SIGKILL,
the driver killed and resumed, and the Zarr store reopened by xarray."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr

pytest.importorskip("distributed")

from smojax.studies.store import open_results  # noqa: E402

SWEEP = """
[sweep]
name = "dask_test"
scenario = "s1"
[config]
horizon = {horizon}
[[axes]]
path = "task.k4c"
values = [0.5, 1.0, 2.0, 4.0]
[[axes]]
path = "task.k5"
values = [10.0, 20.0, 40.0, 80.0, 160.0, 320.0]
[metrics]
keep = ["t_settle_s", "eps_final_mm", "iae_task_mm_s"]
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "smojax.cli", *args], capture_output=True, text=True, timeout=600, **kw)


def _same(a, b):
    assert set(a.data_vars) == set(b.data_vars)
    for k in a.data_vars:
        np.testing.assert_array_equal(a[k].values, b[k].values)


def _wait_for(pred, timeout_s, what):
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    f = tmp_path_factory.mktemp("sweep") / "s.toml"
    f.write_text(SWEEP.format(horizon=1.5))
    return f


@pytest.fixture(scope="module")
def local_run(tmp_path_factory, sweep_file):
    """The local executor's results, which every Dask route must equal (one run for the module)."""
    out = tmp_path_factory.mktemp("local") / "local"
    r = _cli("sweep", str(sweep_file), "--out", str(out), "--chunk-size", "2", "--quiet", "--no-plot")
    assert r.returncode == 0, r.stderr
    return open_results(str(out))


def test_scheduler_and_workers_survive_a_killed_worker(tmp_path, sweep_file, local_run):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="10s")
    procs = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                       "--port", str(port), "--dashboard-address", "127.0.0.1:0"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads", "1",
                                     "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env) for _ in range(2)]
        procs += workers
        out = tmp_path / "dask"
        driver = subprocess.Popen([sys.executable, "-m", "smojax.cli", "sweep", str(sweep_file), "--out", str(out),
                                   "--chunk-size", "2", "--dask", addr, "--quiet", "--no-plot"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        procs.append(driver)
        chunks = out / "chunks"
        _wait_for(lambda: chunks.exists() and any(p.suffix == ".npz" for p in chunks.iterdir()), 240, "a first chunk")
        done_before = len([p for p in chunks.iterdir() if p.suffix == ".npz"])
        workers[0].send_signal(signal.SIGKILL)  # mid-sweep: 12 chunks, the first ones done
        stdout, stderr = driver.communicate(timeout=480)
        assert driver.returncode == 0, stderr
        assert done_before < 12
        assert workers[0].wait(timeout=10) == -signal.SIGKILL and workers[1].poll() is None
        _same(open_results(str(out)), local_run)
        xr.testing.assert_identical(xr.open_zarr(out / "results.zarr").load(),
                                    xr.open_dataset(out / "results.nc", engine="scipy").load())
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)


def test_dask_without_an_address_starts_a_local_cluster(tmp_path, sweep_file, local_run):
    r = _cli("sweep", str(sweep_file), "--out", str(tmp_path / "lc"), "--chunk-size", "2", "--dask", "--no-plot")
    assert r.returncode == 0, r.stderr
    assert "dask: " in r.stderr and "dashboard http://127.0.0.1:" in r.stderr
    _same(open_results(str(tmp_path / "lc")), local_run)


def test_killed_driver_resumes_without_rewriting_finished_regions(tmp_path, local_run):
    f = tmp_path / "long.toml"
    f.write_text(SWEEP.format(horizon=1.5))
    out = tmp_path / "resume"
    driver = subprocess.Popen([sys.executable, "-m", "smojax.cli", "sweep", str(f), "--out", str(out), "--chunk-size", "2",
                               "--quiet", "--no-plot", "--devices", "1"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        chunks = out / "chunks"
        _wait_for(lambda: chunks.exists() and len([p for p in chunks.iterdir() if p.suffix == ".npz"]) >= 3, 300,
                  "three chunks")
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=30)
    finally:
        if driver.poll() is None:
            driver.kill()
    done = sorted(p.stem for p in chunks.iterdir() if p.suffix == ".npz")
    assert 3 <= len(done) < 12
    # the storage chunks those finished chunks wrote, with their modification times
    store = out / "results.zarr" / "iae_task_mm_s"  # (all-ok status chunks equal the fill and are not stored)
    written = {p.name: p.stat().st_mtime_ns for p in store.iterdir() if not p.name.startswith(".")}
    r = _cli("sweep", str(f), "--out", str(out), "--chunk-size", "2", "--quiet", "--no-plot", "--devices", "1", "--resume")
    assert r.returncode == 0, r.stderr
    _same(open_results(str(out)), local_run)
    after = {p.name: p.stat().st_mtime_ns for p in store.iterdir() if not p.name.startswith(".")}
    assert len(after) == 12
    kept = [k for k in written if after[k] == written[k]]
    assert len(kept) >= len(done)  # no finished region was written again
    xr.testing.assert_identical(xr.open_zarr(out / "results.zarr").load(),
                                xr.open_dataset(out / "results.nc", engine="scipy").load())
