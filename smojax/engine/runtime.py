"""Runtime set-up of a process: host devices (every core busy), kernels with several outputs,
time loops compiled whole, and the persistent compile cache.

XLA's CPU backend runs one program on one device largely on one core; a batch sharded
over several host devices runs them in parallel. The number of host devices is fixed
when JAX initialises its backends, so :func:`use_host_devices` must run before the
first JAX computation (the CLI calls it first thing). So must :func:`use_cpu_kernels`, which
can let XLA's CPU backend compute several outputs in one kernel (the CLI's ``--cpu-kernels``)
and compile a whole time loop as one function (``--cpu-loops``). :func:`use_compile_cache` keeps
compiled programs on disk, so that running the same sweep file twice compiles once.
These functions change JAX's process-wide configuration; library code never calls them.
"""

from __future__ import annotations

import os
import platform
import re
import warnings

import jax
import jaxlib

_FLAG = re.compile(r"--xla_force_host_platform_device_count=(\d+)")
_EXTRA = re.compile(r"--xla_backend_extra_options=(\S*)")
_ISA = re.compile(r"--xla_cpu_max_isa=(\S+)")
MULTI_OUTPUT_FUSION = "xla_cpu_use_multi_output_fusion"  # an entry of XLA's backend extra options
SMALL_LOOP_BYTES = "xla_cpu_small_while_loop_byte_threshold"  # another: loops below it are compiled whole
WHOLE_LOOP_BYTES = 1 << 50  # the threshold of ``loops="whole"``: every loop (its bytes accessed per pass are below)
SPLIT_LOOP_BYTES = 1024  # the threshold of ``loops="split"`` where XLA's own is higher (jaxlib 0.12 and later)
CPU_KERNELS = ("fused", "fused-fma", "plain")
CPU_LOOPS = ("split", "whole")
_NO_FMA_ISAS = ("SSE4_2", "AVX")  # XLA's x86 ISA levels below AVX2, which brings FMA
_X86 = ("x86_64", "amd64", "x86", "i686", "i386")


def jaxlib_version() -> tuple[int, int]:
    """jaxlib's ``(major, minor)`` version."""
    major, minor = (re.match(r"\d*", p).group() or "0" for p in (jaxlib.__version__.split(".") + ["0"])[:2])
    return int(major), int(minor)


def _xla_hoists_large_loops() -> bool:
    """Whether XLA's own small-loop threshold compiles large loops whole: from jaxlib 0.12 a
    time loop of 16 MiB is (tests/test_cpu_kernels.py); before, loops of 1 KiB and more were split."""
    return jaxlib_version() >= (0, 12)


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def use_host_devices(n: int | None = None) -> int:
    """Ask for ``n`` host (CPU) devices, one per available core when ``n`` is ``None``.

    An ``XLA_FLAGS`` that already sets ``--xla_force_host_platform_device_count`` wins when
    ``n`` is ``None`` (the user said how many). Results do not depend on the count: a batch
    is split along its setting axis and every setting is computed alone.

    Args:
      n: the device count (>= 1), or ``None`` for the available cores.

    Returns:
      The number of host devices in effect after the call.

    Raises:
      ValueError: if ``n`` is not an integer >= 1.
    """
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise ValueError(f"devices: got {n!r}; an integer >= 1")
    flagged = _FLAG.search(os.environ.get("XLA_FLAGS", ""))
    if n is None and flagged:
        return int(flagged.group(1))
    want = n or available_cores()
    try:
        jax.config.update("jax_num_cpu_devices", want)
    except AttributeError:  # a JAX without that option: the XLA flag, read when the backend starts
        flags = _FLAG.sub("", os.environ.get("XLA_FLAGS", "")).strip()
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={want}".strip()
        return want
    except RuntimeError:  # JAX has computed already: the count is fixed for this process
        have = len(jax.devices("cpu"))
        if n is not None and have != n:
            warnings.warn(f"devices: JAX is already initialised with {have} host device(s); {n} takes effect only "
                          "when requested before the first JAX computation", stacklevel=2)
        return have
    if flagged:  # an explicit n overrides the environment's flag
        os.environ["XLA_FLAGS"] = _FLAG.sub(f"--xla_force_host_platform_device_count={want}", os.environ["XLA_FLAGS"])
    return want


def _backends_started() -> bool:
    """Whether JAX has created its backends (after which XLA has read ``XLA_FLAGS``)."""
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - a JAX without that module: assume the worst
        return True
    probe = getattr(xla_bridge, "backends_are_initialized", None)
    return True if probe is None else bool(probe())


def _extra_options(flags: str) -> dict[str, str]:
    """The entries of ``--xla_backend_extra_options`` in ``XLA_FLAGS`` text ``flags`` (name -> value)."""
    m = _EXTRA.search(flags)
    if not m:
        return {}
    return dict((o.split("=", 1) + [""])[:2] for o in m.group(1).split(",") if o)


def _flag_kernels(flags: str) -> str:
    """The CPU kernels that ``XLA_FLAGS`` text ``flags`` asks for (one of :data:`CPU_KERNELS`)."""
    if MULTI_OUTPUT_FUSION not in _extra_options(flags):
        return "plain"
    isa = _ISA.search(flags)
    return "fused" if isa and isa.group(1).upper() in _NO_FMA_ISAS else "fused-fma"


def _flag_loops(flags: str) -> str:
    """The time loops that ``XLA_FLAGS`` text ``flags`` asks for (one of :data:`CPU_LOOPS`)."""
    value = _extra_options(flags).get(SMALL_LOOP_BYTES)
    if value is None:  # XLA's own threshold: 1 KiB before jaxlib 0.12 (only the tiniest loops), above any loop from 0.12
        return "whole" if _xla_hoists_large_loops() else "split"
    try:
        return "whole" if int(value) >= WHOLE_LOOP_BYTES else "split"
    except ValueError:  # not a number
        return "split"


def cpu_kernels() -> str:
    """The CPU kernels this process's ``XLA_FLAGS`` ask for (one of :data:`CPU_KERNELS`;
    :func:`use_cpu_kernels`)."""
    return _flag_kernels(os.environ.get("XLA_FLAGS", ""))


def cpu_loops() -> str:
    """How this process's ``XLA_FLAGS`` have XLA compile loops (one of :data:`CPU_LOOPS`;
    :func:`use_cpu_kernels`)."""
    return _flag_loops(os.environ.get("XLA_FLAGS", ""))


def use_cpu_kernels(kind: str = "plain", loops: str = "split") -> str:
    """Choose how XLA's CPU backend forms its kernels, for this process (the CLI's
    ``--cpu-kernels`` and ``--cpu-loops``).

    By default XLA's CPU kernels have one output each, and a cheap value that several outputs
    need (a sine, a product of gains, a whole sub-expression) is computed again inside every
    kernel that writes one of them. XLA's multi-output fusion (a CPU compiler pass, switched on
    through ``XLA_FLAGS``) computes such values once and merges kernels that read the same
    inputs. Which values a kernel shares then depends on the whole program (the metrics
    selected, the batch per device), and with it which products and sums the compiler contracts
    into fused multiply-adds (FMA); without FMA instructions the rounding no longer depends on
    how the operations are grouped. The kinds:

    * ``"plain"`` (the default): XLA's defaults, one output per kernel.
    * ``"fused"``: multi-output fusion, and XLA's code for x86-64 capped at AVX (no FMA
      instructions). A setting's bits do not depend on its batch, its place, the device count or
      the metrics selected, as with ``"plain"``. Measured on one core against ``"plain"``
      (``python benchmarks/fusion.py --cpu 1``): the default engine 1.6-2.2x faster, the
      component form 1.5-1.6x in float32 but only 1.03-1.09x in float64, where it loses FMA in
      its polynomials (``benchmarks/sweep_10k.toml``: 0.91x). On other CPUs, where FMA cannot
      be switched off this way, it falls back to ``"plain"``.
    * ``"fused-fma"``: multi-output fusion with FMA, the fastest (the component form 1.3-1.4x
      ``"plain"`` in float64, 1.8-1.9x in float32; the default engine 1.6-2.0x;
      ``sweep_10k`` 1.13x), but a sweep's last bits then change with the number of host devices
      and a metric's with the selection of the others (1e-16..2e-11 relative, before the
      sliding modes grow them).

    Programs compile in 0.6-0.9x the time with either fused kind.

    ``loops`` says how a time loop (the ``lax.scan`` over the steps) is compiled:

    * ``"split"`` (the default): XLA's runtime runs each step's kernels one by one, a few
      microseconds of dispatch each (30-50 us per step of the component form), and splits a
      large kernel over the device's threads. XLA's own threshold did this for loops of 1 KiB
      and more before jaxlib 0.12; from 0.12 its threshold compiles them whole, and ``"split"``
      sets it to 1 KiB (:data:`SPLIT_LOOP_BYTES`).
    * ``"whole"``: every loop is compiled as one function (XLA's small-loop hoisting with its
      byte threshold raised above any loop): no dispatch inside the loop, the same kernels, the
      same bits (every shipped sweep and ``benchmarks/sweep_10k.toml`` compared, and
      tests/test_cpu_kernels.py). Measured on one core against ``"split"`` (docs/performance.md,
      "Time loops compiled whole"): the component form 2.2x faster in float64 and 2.8x in
      float32 at 64 settings, 1.2-1.4x at 1024-8192; the default engine 1.2-1.4x at 64
      settings and 3.7x for a single setting (unpinned). A loop then runs on one thread,
      so it suits one host device per core (the CLI's default), and its program compiles on one
      thread: 1.5-2x the compilation time, which small sweeps do not win back
      (``sweeps/quickstart.toml`` 7.6 -> 8.1 s).

    ``XLA_FLAGS`` is read once, when JAX creates its backends, so this must run before the
    first JAX computation. An ``XLA_FLAGS`` that already sets ``--xla_backend_extra_options``
    or ``--xla_cpu_max_isa`` wins (the user said what they want; XLA hands the extra options
    other than its own to LLVM). The flags concern the CPU backend only.

    Args:
      kind: one of :data:`CPU_KERNELS`.
      loops: one of :data:`CPU_LOOPS`.

    Returns:
      The kind in effect for the programs this process compiles (:func:`cpu_kernels`; the
      loops in effect: :func:`cpu_loops`).

    Raises:
      ValueError: for an unknown ``kind`` or ``loops``.

    Warns:
      UserWarning: when JAX's backends have started without these flags (the choice cannot
      take effect any more).
    """
    if kind not in CPU_KERNELS:
        raise ValueError(f"cpu kernels: got {kind!r}; allowed: {', '.join(CPU_KERNELS)}")
    if loops not in CPU_LOOPS:
        raise ValueError(f"cpu loops: got {loops!r}; allowed: {', '.join(CPU_LOOPS)}")
    flags = os.environ.get("XLA_FLAGS", "")
    if _EXTRA.search(flags) or _ISA.search(flags):
        return _flag_kernels(flags)
    if kind == "fused" and platform.machine().lower() not in _X86:
        kind = "plain"  # FMA stays on elsewhere, and with it the dependence on how kernels group
    threshold = WHOLE_LOOP_BYTES if loops == "whole" else SPLIT_LOOP_BYTES if _xla_hoists_large_loops() else None
    options = ([MULTI_OUTPUT_FUSION] if kind != "plain" else []) + (
        [f"{SMALL_LOOP_BYTES}={threshold}"] if threshold is not None else [])
    if not options:
        return "plain"
    if _backends_started():
        if kind == "plain" and loops == "split":  # XLA's own loops; nothing asked beyond the defaults
            return "plain"
        asked = ", ".join(f"{a}={v!r}" for a, v in (("kind", kind), ("loops", loops)) if v not in ("plain", "split"))
        warnings.warn(f"cpu kernels: JAX's backends have started, so XLA_FLAGS are read already; "
                      f"call smojax.use_cpu_kernels({asked}) before the first JAX computation", stacklevel=2)
        return "plain"
    add = f"--xla_backend_extra_options={','.join(options)}" + (" --xla_cpu_max_isa=AVX" if kind == "fused" else "")
    os.environ["XLA_FLAGS"] = f"{flags} {add}".strip()
    return kind


def default_cache_dir() -> str:
    """``$SMOJAX_CACHE_DIR``, else ``$XDG_CACHE_HOME/smojax/jax``, else ``~/.cache/smojax/jax``."""
    if os.environ.get("SMOJAX_CACHE_DIR"):
        return os.environ["SMOJAX_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "smojax", "jax")


def use_compile_cache(path: str | None = None, min_compile_s: float = 0.0) -> str:
    """Keep compiled XLA programs in ``path`` (default :func:`default_cache_dir`) across runs.

    JAX keys every entry by the program, the JAX/jaxlib versions and the device, so one
    directory serves several machines of different kinds without mixing them up. By default
    every program is kept, the small ones too: a one-operation program (``jnp`` on concrete
    values outside ``jit``) takes 10-50 ms to compile, which a fresh process otherwise pays
    again every time. smojax's own parameter constructors compile none (they build on the
    host: :func:`smojax._types.host_array`); a user's eager ``jnp`` code may.

    Args:
      path: the cache directory (created if needed).
      min_compile_s: programs that compile faster than this are not stored [s].

    Returns:
      The directory in use.
    """
    path = path or default_cache_dir()
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
