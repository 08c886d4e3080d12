"""``simulate``: run one setting (or a batch, vmapped once at the outside) over a horizon.

A run returns the metrics accumulated inside the scan, a per-setting status and,
if asked (``SimConfig.save_every = k``), the trajectory decimated to every k-th
step. Compiled functions are cached per static :class:`~smojax.params.SimConfig`,
so a second call with new parameter values does not recompile.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from smojax._types import Array, cast_tree, resolve_dtype, strong_floats
from smojax.engine import axes, chunks, codegen, components, rows, runtime, step as reference
from smojax.engine._tracing import traced_once, zeros_of
from smojax.engine.metrics import Metrics, finalize
from smojax.engine.metrics import init as metrics_init
from smojax.engine.metrics import init_c as metrics_init_c
from smojax.engine.params import Params, SimConfig
from smojax.engine.state import Diagnostics, State


class _Engine(NamedTuple):
    make_step: Callable
    initial_carry: Callable
    unpack: Callable  # final carry -> (reference state, acc, status, t_fail)
    record: Callable  # one recorded (state, diag) -> reference (State, Diagnostics)


def _reference_unpack(carry, cfg):
    n, x, acc, status, t_fail, _ = carry
    return x, acc, status, t_fail


_ENGINES = {
    "reference": _Engine(reference.make_step, lambda p, cfg, dtype: reference.initial_carry(p, cfg, metrics_init(dtype)),
                         _reference_unpack, lambda rec, cfg: rec),
    "components": _Engine(components.make_step,
                          lambda p, cfg, dtype: components.initial_carry(p, cfg, metrics_init_c(dtype)),
                          components.unpack,
                          lambda rec, cfg: (components.to_reference(rec[0], cfg), components.diag_to_reference(rec[1]))),
}


class Trajectory(NamedTuple):
    """Decimated trajectory: ``t`` (T,) [s], ``state`` and ``diag`` with a leading T axis."""

    t: Array
    state: State
    diag: Diagnostics


class SimResult(NamedTuple):
    """Outcome of :func:`simulate`.

    Attributes:
      metrics: :class:`~smojax.metrics.Metrics` (scalars, or (B,) for a batch).
      status: int32 status code (0 ok, 1 nonfinite, 2 diverged), see ``smojax.STATUS_NAMES``.
      t_fail: time of failure [s], ``inf`` when ok.
      final: the final :class:`~smojax.state.State` (last good state if failed).
      traj: :class:`Trajectory` or ``None``.
    """

    metrics: Metrics
    status: Array
    t_fail: Array
    final: State
    traj: Trajectory | None


def _segmentation(n: int) -> tuple[int, int, int]:
    """How :func:`scan_checkpointed` splits ``n`` steps: ``(segment, segments, rest)``.

    Every segment is the same loop where a divisor of ``n`` allows: the segment length is the
    largest divisor not above ``sqrt(n)`` if it is at least ``sqrt(n) / 2`` (the tape is mostly
    the segment's per-step residuals, so the shorter side holds less), else the smallest
    divisor up to ``2 sqrt(n)``. Otherwise ``round(sqrt(n))`` steps and a remainder of ``rest``.
    A remainder is a second checkpointed loop, with its own backward pass, in the program:
    S1's 256-setting reverse-mode loss of 20 000 steps compiled to 8 loops and 33 950 lines of
    HLO with segments of 141 and a remainder of 119, to 5 loops and 18 742 lines with 160
    segments of 125, and took 27.7-31.5 s to build against 17.4-20.5 s (docs/tuning.md). The
    tape holds at most ``2.5 sqrt(n)`` entries.
    """
    root = math.sqrt(n)
    below = max(d for d in range(1, math.isqrt(n) + 1) if n % d == 0)
    if below >= root / 2:
        return below, n // below, 0
    above = n // below  # the smallest divisor >= sqrt(n)
    if above <= 2 * root:
        return above, below, 0
    seg = max(1, int(round(root)))
    return (seg,) + divmod(n, seg)


def _scan_steps(body, carry, n: int, indexed: bool = True):
    """``lax.scan(body, carry, ..., length=n)``: ``n`` steps of ``body(c, i) -> (c, y)``.

    With ``indexed`` (the component engine), ``i`` is the step's index ``0 .. n-1`` (int32,
    unbatched under ``vmap``) for the materialisation points' always-true predicate, carried
    in the loop as a counter rather than read from an ``xs`` array: an array of ``n`` indices
    (over 512 bytes from 129 steps on) makes XLA's CPU runtime dispatch the loop body's
    kernels through its dependency graph instead of in sequence, 1.2x (float64) and 1.3x
    (float32) slower at 64 settings, the same bits (docs/performance.md, "The step index
    carried, not read"). Without ``indexed`` (the reference engine, which reads no index),
    ``i`` is ``None``.
    """
    if not indexed:
        return jax.lax.scan(body, carry, None, length=n)

    def counted(c, _):
        c, i = c
        c, y = body(c, i)
        return (c, i + 1), y

    (carry, _), ys = jax.lax.scan(counted, (carry, jnp.zeros((), jnp.int32)), None, length=n)
    return carry, ys


def _zero_of(x) -> jax.Array:
    """An int32 zero computed from ``x``'s first element: batched under ``vmap`` where ``x`` is.

    The element's bits (floating point) or value (integer, bool) times zero. XLA folds an
    integer product with zero to the constant, so the compiled program computes nothing for
    it; ``0.0 * x`` would stay (it is NaN where ``x`` is infinite or NaN), and in a program
    that ties every carry leaf to every parameter leaf that was a chain of ~300 operations
    fused into each initial-carry kernel: 14000 of S1's 32000 lines of compiled HLO and 1-2 s of
    XLA's compilation (docs/performance.md).
    """
    x = jnp.reshape(x, (-1,))[0]
    if jnp.issubdtype(x.dtype, jnp.floating):
        x = jax.lax.bitcast_convert_type(x, jnp.dtype(f"int{8 * x.dtype.itemsize}"))
    return x.astype(jnp.int32) * 0


def _per_setting(tree, zero):
    """``tree`` unchanged in value, tied to ``zero`` (:func:`_zero_of` of the setting's leaves).

    ``where(zero == 0, x, x)`` is ``x``, and XLA folds it away with ``zero``: the compiled
    program holds none of it; it only makes ``tree``'s leaves depend on the setting. Under ``vmap``
    the constant initial values (metric accumulators, status, failure time, an empty record)
    then start batched, as the loop makes them after one step, and ``lax.scan``'s batching rule,
    which batches the loop body again until the set of batched carry leaves stops changing,
    batches it once instead of twice: 0.2-0.4 s less to build a batched program
    (``python benchmarks/step_costs.py --part build``).
    """
    same = zero == 0
    return jax.tree_util.tree_map(lambda x: jnp.where(same, x, x), tree)


def _tie(carry, p: Params):
    """The initial carry with every leaf but the step counter (``carry[0]``, shared by all
    settings) tied to the setting's state (``carry[1]``) and parameters, see :func:`_per_setting`.

    With parameters shared by the batch (``in_axes``, :mod:`.axes`) the state may start
    shared too, and a carry leaf that depends on shared parameters alone (the component form's
    exogenous sines) would stay unbatched in the loop, computed in scalar code; a run cut into
    segments (:func:`compile_segmented`) passes every leaf between its calls batched. Tied to
    every parameter leaf, each carry leaf is batched from the start in both, and the two give
    the same bits (tests/test_progress.py)."""
    zero = _zero_of(jax.tree_util.tree_leaves(carry[1])[0])
    for x in jax.tree_util.tree_leaves(p):
        if jnp.size(x):
            zero = zero + _zero_of(x)
    return (carry[0],) + tuple(_per_setting(c, zero) for c in carry[1:])


def scan_checkpointed(body, carry, n: int, indexed: bool = True):
    """``n`` steps of ``lax.scan(body, ...)``, the final carry, with the reverse-mode tape kept
    at O(sqrt(n)) entries.

    An outer scan over rematerialised (``jax.checkpoint``) inner scans of about ``sqrt(n)`` steps
    (:func:`_segmentation`). With ``indexed``, ``body`` receives each step's index within its
    segment (the component form reads only its sign).
    """
    seg, outer, rest = _segmentation(n)

    @jax.checkpoint
    def block(c, _):
        return _scan_steps(body, c, seg, indexed)[0], None

    carry, _ = jax.lax.scan(block, carry, None, length=outer)
    if rest:
        carry = jax.checkpoint(lambda c: _scan_steps(body, c, rest, indexed)[0])(carry)
    return carry


def run(p: Params, cfg: SimConfig, *, remat: bool = False) -> SimResult:
    """The one run core: one setting over the horizon (traceable; ``vmap`` it for a batch).

    :func:`simulate`, :func:`simulate_batch`, the tuner's objectives
    (:mod:`smojax.engine.gradients`) and the sweep executor all run through this function.

    Args:
      p: unbatched :class:`~smojax.engine.params.Params` (cast to ``cfg.dtype``).
      cfg: static :class:`~smojax.engine.params.SimConfig`.
      remat: checkpoint the scan in segments (reverse-mode gradients in O(sqrt(N)) memory);
        only without trajectories (``cfg.save_every is None``).
    """
    dtype = jnp.dtype(cfg.dtype)
    p = cast_tree(p, dtype)
    eng = _ENGINES[cfg.engine]
    indexed = cfg.engine == "components"
    step = eng.make_step(p, cfg)
    carry = _tie(eng.initial_carry(p, cfg, dtype), p)
    k = cfg.save_every
    if k is None:
        body = lambda c, i: (step(c, i)[0], None)  # noqa: E731
        if remat:
            carry = scan_checkpointed(body, carry, cfg.n_steps, indexed)
        else:
            carry, _ = _scan_steps(body, carry, cfg.n_steps, indexed)
        traj = None
    else:
        if remat:
            raise ValueError("run: remat=True needs SimConfig.save_every = None (no trajectory)")

        def block(c, _):
            # The step traced once: its record's types give the recorder's initial value, and
            # the inner loop evaluates the same jaxpr (a second trace of the step cost as much
            # as the first).
            # The inner loop's step indices 0 .. k-1 (int32, carried: _scan_steps).
            step_once, (_, rec_shapes) = traced_once(step, c, jax.ShapeDtypeStruct((), jnp.int32))

            def inner(ci, i):
                c2, rec = ci
                c3, out = step_once(c2, i)
                rec = jax.tree_util.tree_map(lambda r, o: jnp.where(i == 0, o, r), rec, out)
                return (c3, rec), None

            rec0 = zeros_of(rec_shapes)
            rec0 = _per_setting(rec0, _zero_of(jax.tree_util.tree_leaves(c[1])[0]))
            (c, rec), _ = _scan_steps(inner, (c, rec0), k)
            return c, rec

        if k == 1:  # every step: the body itself (a one-step inner loop would be inlined and fused differently)
            carry, rec = _scan_steps(step, carry, cfg.n_steps, indexed)
        else:
            carry, rec = jax.lax.scan(block, carry, None, length=cfg.n_steps // k)
        xs, ds = jax.vmap(lambda r: eng.record(r, cfg))(rec)
        t = jnp.arange(cfg.n_steps // k, dtype=dtype) * (k * cfg.dt)
        traj = Trajectory(t, xs, ds)
    x, acc, status, t_fail = eng.unpack(carry, cfg)
    return SimResult(finalize(acc, cfg.dt, cfg.space, cfg.metrics), status, t_fail, x, traj)


BATCH_AXIS = "settings"  # the mesh axis a batch is sharded along (:func:`shard`)


def _mesh(devices: tuple):
    """The one-axis mesh of ``devices`` and the spec that splits the batch axis over it."""
    from jax.sharding import Mesh, PartitionSpec

    return Mesh(list(devices), (BATCH_AXIS,)), PartitionSpec(BATCH_AXIS)


def device_batch_size(size: int, n_devices: int) -> int:
    """``size`` settings rounded up to a multiple of ``n_devices`` with :data:`SINGLE_AS_BATCH` or
    more per device (the sweep executor pads its chunks so, and ``simulate_batch`` its batch).

    In the component form XLA compiles a batch of one setting differently from a larger one
    (its last bits differ), so every device always gets two or more: then, with
    ``codegen = "reproducible"``, a setting's results do not depend on the batch size or on
    the number of devices, bit for bit (:mod:`smojax.engine.codegen`).
    """
    return int(max(SINGLE_AS_BATCH, -(-size // n_devices)) * n_devices)


def _specs(ax: axes.Axes | None, spec):
    """The ``shard_map`` specs of parameters under ``ax``: ``spec`` for batched leaves, the
    replicated spec for shared ones."""
    if ax is None:
        return spec
    from jax.sharding import PartitionSpec

    return jax.tree_util.tree_unflatten(ax.treedef, [spec if b else PartitionSpec() for b in ax.batched])


def _over_devices(fn: Callable, devices: tuple | None, in_axes: tuple | None = None) -> Callable:
    """``fn`` (batched) run on every device of ``devices`` on its slice of the batch axis.

    ``shard_map`` compiles one program whose every device runs ``fn`` on its own slice,
    the single-device arithmetic (bit for bit, with ``codegen = "reproducible"``), compiled
    once for all devices where one program per device would be compiled once per device.
    ``in_axes``: per argument, ``0`` or the parameters' :class:`~smojax.engine.axes.Axes`
    (shared leaves replicated on every device); default every leaf batched.
    """
    if devices is None or len(devices) < 2:
        return fn
    mesh, spec = _mesh(devices)
    in_specs = spec if in_axes is None else tuple(spec if a == 0 else _specs(a, spec) for a in in_axes)
    try:
        from jax import shard_map

        return shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=spec, check_vma=False)
    except (ImportError, TypeError):  # an older JAX: the experimental module and its argument name
        from jax.experimental.shard_map import shard_map

        return shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=spec, check_rep=False)


def shard(batch, devices: tuple, in_axes=0):
    """``batch`` (leading axis: settings, a multiple of ``len(devices)``) placed on ``devices``,
    one equal slice each: the input of a program from ``compile(..., devices=devices)``.

    ``in_axes``: ``0`` (every leaf batched) or the batch's axes specification
    (:mod:`smojax.engine.axes`): shared leaves are copied whole to every device.

    Raises:
      ValueError: if the batch does not divide evenly over the devices.
    """
    ax = axes.normalise(in_axes)
    size = axes.batch_size(batch, ax)
    if size % len(devices):
        raise ValueError(f"shard: a batch of {size} settings does not divide over {len(devices)} devices")
    if len(devices) < 2:
        return jax.device_put(batch, devices[0])
    from jax.sharding import NamedSharding

    mesh, spec = _mesh(devices)
    specs = _specs(ax, spec) if ax is not None else jax.tree_util.tree_map(lambda _: spec, batch)
    return jax.device_put(batch, jax.tree_util.tree_map(lambda s: NamedSharding(mesh, s), specs))


@functools.lru_cache(maxsize=64)
def _cached(cfg: SimConfig, batched: bool, devices: tuple | None = None, ax: axes.Axes | None = None):
    fn = functools.partial(run, cfg=cfg)
    if batched:
        spec = (ax,) if ax is not None else None
        fn = _over_devices(_batch(fn, cfg, devices, spec), devices, spec)
    return codegen.jit(fn, cfg.codegen, _codegen_engine(cfg, batched))


def _codegen_engine(cfg: SimConfig, batched: bool) -> str:
    """The engine whose code generation a program gets: a component-form batch in rows gets
    the component form's, an unbatched run the loop emitters (:mod:`.codegen`)."""
    return cfg.engine if batched and rows.applies(cfg.engine, cfg.codegen) else "reference"


def _batch(fn: Callable, cfg: SimConfig, devices: tuple | None = None, in_axes: tuple | None = None) -> Callable:
    """``fn`` over a batch: ``vmap``, or in rows where the batch's layout decides bits (:mod:`.rows`),
    in tiles sized for the cores each of the ``devices`` (default: one) has to itself.
    ``in_axes``: per argument, ``0`` (batched), ``None`` (shared) or an :class:`~smojax.engine.axes.Axes`;
    default every leaf of every argument batched. The default engine runs in chunks of one size
    where its code generation needs them for the same guarantee (:mod:`.chunks`)."""
    if codegen.in_fixed_chunks(cfg.codegen, cfg.engine):
        return chunks.in_chunks(fn, in_axes=in_axes)
    if not rows.applies(cfg.engine, cfg.codegen):
        if in_axes is None:
            return jax.vmap(fn)
        return jax.vmap(fn, in_axes=tuple(axes.tree(a) if isinstance(a, axes.Axes) else a for a in in_axes))
    threads = max(1, runtime.available_cores() // len(devices or (None,)))
    return rows.in_rows(fn, threads, jnp.dtype(cfg.dtype).itemsize, in_axes=in_axes)


def compile(config: SimConfig, batched: bool = False, devices: tuple | None = None,
            in_axes=0) -> Callable[[Params], SimResult]:
    """The jitted run of ``config``: ``f(params) -> SimResult`` (``vmap``-ped once when ``batched``).

    Cached per static configuration, so asking twice (or calling the result with new
    parameter values of the same shapes) does not recompile.

    Args:
      devices: with ``batched``, run the batch over these devices (two or more), each on
        its slice, in one program compiled once; its input comes from :func:`shard`. The
        results equal those on one device bit for bit.
      in_axes: with ``batched``, which parameter leaves carry the batch axis: ``0`` (all) or
        a pytree of ``0``/``None`` (:func:`smojax.batch_axes`); shared leaves are one
        setting's values, computed on once per step for the whole batch.

    Raises:
      ValueError: if ``config.dtype`` is float64 and JAX x64 is off, or ``in_axes`` is not
        ``0``/``None`` leaves.
    """
    resolve_dtype(config.dtype)
    if devices is not None and not batched:
        raise ValueError("compile: devices needs batched=True")
    ax = axes.normalise(in_axes)
    if ax is not None and not batched:
        raise ValueError("compile: in_axes needs batched=True")
    return _cached(config, bool(batched), tuple(devices) if devices is not None else None, ax)


class Segmented(NamedTuple):
    """A run cut into time segments, each a compiled call (progress inside a long run).

    ``carry = start(params)``; ``carry = advance(params, carry)`` ``n_segments`` times (each
    ``segment_steps`` steps); ``finish(carry) -> SimResult``. The steps are the same as in
    :func:`run`, so the result is the same.
    """

    start: Callable
    advance: Callable
    finish: Callable
    n_segments: int
    segment_steps: int


def segment_steps(n_steps: int, target: int = 20) -> int:
    """Steps per segment: a divisor of ``n_steps`` giving about ``target`` segments (5 to 100),
    or ``n_steps`` (one segment) when there is none."""
    best = n_steps
    for k in range(5, 101):
        if n_steps % k == 0 and abs(k - target) < abs(n_steps // best - target):
            best = n_steps // k
    return best


def compile_segmented(config: SimConfig, batched: bool = True, target: int = 20, devices=None,
                      in_axes=0) -> Segmented:
    """The run of ``config`` as jitted segments (no trajectories: ``save_every`` must be ``None``).

    ``devices``, ``in_axes``: with ``batched``, every segment runs over these devices, with these
    parameter leaves batched, as :func:`compile` does. Cached per arguments, as :func:`compile` is.

    Raises:
      ValueError: with ``save_every`` set, or float64 without x64.
    """
    return _segmented(config, bool(batched), target, tuple(devices) if devices is not None else None,
                      axes.normalise(in_axes))


@functools.lru_cache(maxsize=64)
def _segmented(config: SimConfig, batched: bool, target: int, devices: tuple | None,
               ax: axes.Axes | None = None) -> Segmented:
    resolve_dtype(config.dtype)
    if config.save_every is not None:
        raise ValueError("compile_segmented: needs SimConfig.save_every = None (use compile() for trajectories)")
    seg = segment_steps(config.n_steps, target)
    dtype = jnp.dtype(config.dtype)

    eng = _ENGINES[config.engine]
    indexed = config.engine == "components"

    def start(p):
        p = cast_tree(p, dtype)
        return eng.initial_carry(p, config, dtype)

    def advance(p, carry):
        p = cast_tree(p, dtype)
        step = eng.make_step(p, config)
        return _scan_steps(lambda c, i: (step(c, i)[0], None), carry, seg, indexed)[0]

    def advance_rest(p, rest, n):
        out = advance(p, (n,) + tuple(rest))
        return out[1:], out[0]

    def finish(carry):
        x, acc, status, t_fail = eng.unpack(carry, config)
        return SimResult(finalize(acc, config.dt, config.space, config.metrics), status, t_fail, x, None)

    fns = (start, advance, finish)
    if batched:
        # The step counter (carry[0]) is one for the whole batch, as in the unsegmented loop:
        # each segment takes it from the batched carry's first setting, so that the time and
        # what depends on it and on shared parameters alone is computed once, as there.
        in_rest = _batch(advance_rest, config, devices, (ax or 0, 0, None))

        def advance_batch(p, carry):
            rest, n = in_rest(p, carry[1:], carry[0][0])
            return (n,) + tuple(rest)

        advance_batch.__name__ = advance_batch.__qualname__ = "advance"  # the program's name, batched or not
        specs = ((ax,), (ax, 0), (0,)) if ax is not None else (None,) * 3
        fns = (_batch(start, config, devices, specs[0]), advance_batch, _batch(finish, config, devices, specs[2]))
        fns = tuple(_over_devices(f, devices, a) for f, a in zip(fns, specs))
    elif devices is not None:
        raise ValueError("compile_segmented: devices needs batched=True")
    engine = _codegen_engine(config, batched)
    return Segmented(*(codegen.jit(f, config.codegen, engine) for f in fns), config.n_steps // seg, seg)


SINGLE_AS_BATCH = 2  # the smallest batch whose bits match any larger one's (also the executor's per device)


def simulate(params: Params, config: SimConfig = SimConfig()) -> SimResult:
    """Simulate one setting.

    The setting runs as a batch of :data:`SINGLE_AS_BATCH` copies in the program
    :func:`simulate_batch` uses, so its results equal, bit for bit, those it gets inside any
    batch (with ``config.codegen = "reproducible"``; XLA compiles an unbatched program, and in
    the component form a batch of one, with other last bits). For a truly unbatched program,
    ``compile(config)``.

    Args:
      params: :class:`~smojax.engine.params.Params` with unbatched leaves.
      config: static :class:`~smojax.engine.params.SimConfig`.

    Returns:
      :class:`SimResult` with scalar metrics.

    Raises:
      ValueError: if ``config.dtype`` is float64 and JAX x64 is off.
    """
    out = compile(config, True)(broadcast_params(params, SINGLE_AS_BATCH))
    return jax.tree_util.tree_map(lambda x: x[0], out)


def simulate_batch(params: Params, config: SimConfig = SimConfig(), devices=None, in_axes=0) -> SimResult:
    """Simulate a batch: every batched leaf of ``params`` carries a leading batch axis B.

    One ``jit(vmap(scan))``; a failing setting never affects the others.

    Args:
      devices: ``None`` (the default device), ``"all"`` (every device of the default backend:
        one per core after :func:`smojax.use_host_devices`) or a sequence of devices. The
        batch is padded with copies of its last setting to :data:`SINGLE_AS_BATCH` or more
        settings per device, run over them in one program (:func:`compile`), and the padding
        dropped: the results equal one device's bit for bit.
      in_axes: ``0`` (every leaf batched) or a pytree of ``0``/``None`` of the parameters'
        structure (:func:`smojax.batch_axes`): leaves marked ``None`` hold one setting's value,
        shared by the whole batch, and what depends on them alone is computed once per step
        (faster; the last bits differ from a batch that repeats them: :mod:`smojax.engine.axes`).

    Raises:
      ValueError: for an ``in_axes`` of another structure or with leaves other than
        ``0``/``None``, or batched leaves of different leading sizes (the leaf named).
    """
    params = strong_floats(params)  # one compiled program whether a leaf was written weakly typed or not
    ax = axes.normalise(in_axes)
    size = axes.batch_size(params, ax)
    if devices is None:
        return compile(config, True, in_axes=ax or 0)(params)
    if isinstance(devices, str) and devices != "all":
        raise ValueError(f"simulate_batch: devices: got {devices!r}; allowed: None, 'all' or a sequence of devices")
    devices = tuple(jax.devices()) if isinstance(devices, str) else tuple(devices)
    if not devices:
        raise ValueError("simulate_batch: devices: got an empty sequence; allowed: None, 'all' or devices")
    pad = device_batch_size(size, len(devices)) - size
    if pad:
        marks = iter(axes.flags(params, ax or 0))
        params = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if next(marks) else x, params)
    out = compile(config, True, devices if len(devices) > 1 else None, ax or 0)(shard(params, devices, ax or 0))
    return jax.tree_util.tree_map(lambda x: x[:size], out) if pad else out


def broadcast_params(params: Params, batch: int) -> Params:
    """Give every leaf of ``params`` a leading batch axis of size ``batch`` (floating leaves
    strongly typed, so that settings written with Python floats or ``jnp.asarray`` share one
    compiled program: :func:`smojax._types.strong_floats`)."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (batch,) + jnp.shape(x)),
                                  strong_floats(params))
