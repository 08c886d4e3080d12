"""The Dask executor: one task per chunk on a Dask cluster, with Dask's retries and dashboard.

``smojax sweep FILE --out DIR --dask [ADDRESS]``: without an address a
``distributed.LocalCluster`` of worker *processes* sized to the machine is started; with one
the driver joins an existing scheduler (``dask scheduler`` / ``dask worker``, or
dask-jobqueue's ``SLURMCluster``). Every task runs the same chunk function as the local
executor and writes its own region of ``DIR/results.zarr`` and its chunk file, so results
are identical whichever way they were computed, and ``--resume`` works across executors.
Workers need the output directory and the sweep file on a shared filesystem.

Each worker process loads the sweep file once (validating it, importing its plug-ins),
enables float64, gives JAX one host device per worker thread, and compiles once per static
configuration. Progress inside chunks reaches the driver as Dask events.
"""

from __future__ import annotations

import functools
import os

from smojax.studies.chunks import chunk_path, manifest, remove_stale_tmp
from smojax.studies.plan import Sweep, chunk_rows, default_chunk_size

TOPIC = "smojax-progress"


@functools.lru_cache(maxsize=8)
def _worker_sweep(kind: str, path: str, plugins: tuple[str, ...], digest: str, kernels: str = "plain",
                  loops: str = "split") -> Sweep:
    """The sweep in this worker process (loaded once per file; x64, devices and the submitting
    process's CPU kernels and loops set first)."""
    import jax

    from smojax.engine.runtime import use_cpu_kernels, use_host_devices

    try:
        from distributed import get_worker

        threads = get_worker().state.nthreads
    except (ImportError, ValueError, AttributeError):
        threads = None
    if threads == 1 and "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
        # one worker per core: XLA's own thread pool would oversubscribe the cores
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()
    use_host_devices(threads)
    use_cpu_kernels(kernels, loops)  # the submitting process's (a worker started elsewhere has its own XLA_FLAGS)
    jax.config.update("jax_enable_x64", True)
    if kind == "robustness":
        from smojax.studies import robustness

        sw = robustness.load(path, plugins=plugins).sweep
    else:
        from smojax.studies import plan

        sw = plan.load(path, plugins=plugins)
    if sw.digest != digest:
        raise RuntimeError(f"{path}: the file changed since the sweep started (digest {sw.digest}, expected {digest})")
    return sw


def run_chunk_task(kind: str, path: str, plugins: tuple[str, ...], digest: str, out: str, c: int,
                   chunk_size: int, report: bool, kernels: str = "plain", loops: str = "split") -> int:
    """One chunk on a worker: simulate, write its region and its chunk file; returns ``c``.
    ``kernels``, ``loops``: the submitting process's CPU kernels and loops
    (:func:`smojax.engine.runtime.cpu_kernels`, :func:`~smojax.engine.runtime.cpu_loops`), so
    that the worker compiles the same."""
    import jax

    from smojax.studies.executor import device_chunk_size, finish_chunk, run_chunk

    sw = _worker_sweep(kind, path, plugins, digest, kernels, loops)
    size = device_chunk_size(chunk_size, len(jax.devices()))
    combo, rows = chunk_rows(sw, c, chunk_size)
    on_progress = None
    if report:
        from distributed import get_worker

        worker = get_worker()
        on_progress = lambda n: worker.log_event(TOPIC, {"n": float(n)})  # noqa: E731
    res = run_chunk(sw, rows, size, combo, on_progress=on_progress)
    finish_chunk(sw, out, c, chunk_size, res)
    return c


def client_for(address: str | None):
    """A ``distributed.Client``: on ``address``, or on a new LocalCluster of worker processes,
    one per core with one thread each (so that XLA's threads do not oversubscribe the cores)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError("--dask: needs the Dask extra; install it with: pip install 'smojax[dask]'") from None
    if address:
        return Client(address, timeout="30s")
    from smojax.engine.runtime import available_cores

    cluster = LocalCluster(n_workers=available_cores(), threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address="127.0.0.1:0")
    return Client(cluster)


def run_sweep(sw: Sweep, out: str, *, kind: str = "sweep", address: str | None = None, resume: bool = False,
              shard: tuple[int, int] = (0, 1), chunk_size: int | None = None, progress: bool = True,
              retries: int = 3, client=None) -> dict:
    """Run (this shard of) a sweep on Dask; the same outputs as :func:`smojax.studies.executor.run_sweep`.

    Args:
      kind: ``"sweep"`` or ``"robustness"`` (how workers load ``sw.spec.file``).
      address: a scheduler address (``tcp://host:port``), or ``None`` for a LocalCluster.
      retries: Dask retries per chunk (a worker lost mid-chunk is rerun elsewhere).
      client: an existing ``distributed.Client`` (then ``address`` is ignored).
    """
    from smojax.studies.executor import prepare_output, progress_bar

    own = client is None
    client = client or client_for(address)
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        size = chunk_size or default_chunk_size(sw, 1)
        man = manifest(sw, size)
        prepare_output(sw, out, man, resume)
        i, n = shard
        todo = [c for c in range(man["n_chunks"]) if c % n == i and not (resume and os.path.exists(chunk_path(out, c)))]
        remove_stale_tmp(out, todo)
        path = os.path.abspath(sw.spec.file)
        if progress:
            import sys

            print(f"dask: {n_workers} worker(s); dashboard {client.dashboard_link}", file=sys.stderr, flush=True)
        bar = progress_bar(sum(len(chunk_rows(sw, c, size)[1]) for c in todo), sw.spec.name) if progress else None
        if bar is not None:
            client.subscribe_topic(TOPIC, lambda event: bar.update(event[1]["n"]))
        from distributed import as_completed

        from smojax.engine.runtime import cpu_kernels, cpu_loops

        kernels, loops = cpu_kernels(), cpu_loops()
        futures = [client.submit(run_chunk_task, kind, path, tuple(sw.plugins), sw.digest, os.path.abspath(out), c, size,
                                 bar is not None, kernels, loops, key=f"smojax-{sw.digest}-{size}-{c}", retries=retries, pure=False)
                   for c in todo]
        try:
            for fut in as_completed(futures):
                fut.result()  # a chunk that failed every retry raises here, naming its exception
        finally:
            if bar is not None:
                client.unsubscribe_topic(TOPIC)
                bar.close()
        man["missing"] = [c for c in range(man["n_chunks"]) if not os.path.exists(chunk_path(out, c))]
        return man
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()
