import atexit
import os
import shutil
import tempfile

import jax

from smojax.engine import runtime

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

# The CLI keeps compiled programs on disk; the suite's subprocesses share one cache of their
# own (never the user's), which also spares them recompiling the same small sweeps. The process
# that makes the folder (pytest itself; its xdist workers inherit the variable) removes it at exit.
if "SMOJAX_CACHE_DIR" not in os.environ:
    _CACHE_DIR = tempfile.mkdtemp(prefix="smojax-test-cache-")
    os.environ["SMOJAX_CACHE_DIR"] = _CACHE_DIR
    atexit.register(shutil.rmtree, _CACHE_DIR, ignore_errors=True)
# Subprocesses run on one host device unless a test asks for more (tests/test_devices.py checks
# the default of one per core, and that the count changes no result): every extra device
# compiles the same program once more, which the suite's many small runs would pay each time.
# From jaxlib 0.12 XLA compiles large time loops whole by default; the suite runs them split, as
# the CLI does ("split", smojax.engine.runtime.SPLIT_LOOP_BYTES), so that it tests what users run.
_SPLIT = (f" --xla_backend_extra_options={runtime.SMALL_LOOP_BYTES}={runtime.SPLIT_LOOP_BYTES}"
          if runtime.jaxlib_version() >= (0, 12) else "")
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1" + _SPLIT)


def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (the suite's default): one worker per core this process may use, at most 8.

    The suite is compile-bound and one test process keeps about 1.3 cores busy (tracing runs
    on one thread, XLA's compilation partly on both), so a second worker uses what would sit
    idle (1.27x on five heavy files on 2 cores, ``benchmarks/suite_workers.py``). The count is
    the affinity mask's (what a container or CI runner grants), not the machine's; ``-n 0`` runs everything in this process.
    """
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(n, 8))
