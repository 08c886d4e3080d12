"""Sweep plans: a sweep file -> the base setting, static configurations and batched parameters.

Settings are numbered ``0 .. N-1`` in row-major order over the sweep's dimensions
(one per axis group; zipped axes share one); static (``config.*``) dimensions lead, so
each compiled combination is one contiguous block. A chunk is a run of settings of one
combination, padded to a fixed size so that one compilation serves all chunks.
Nothing here compiles or runs the simulation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os

import jax
import numpy as np

from smojax._rules import FREE
from smojax._types import DTYPES
from smojax.controllers import controllers, registered
from smojax.engine import paths
from smojax.engine.metrics import METRICS
from smojax.engine.codegen import CODEGENS
from smojax.engine.params import ENGINES, INTEGRATORS, SIGNS, Params, SimConfig
from smojax.engine.paths import LeafInfo, get_leaf, set_leaf
from smojax.engine.scenarios import SCENARIOS, initial_joint_angles, initial_positions, scenario
from smojax.physics.model import CORIOLIS_FORMS, GRAVITY_FORMS
from smojax.studies import files as cfgmod
from smojax.studies.files import ConfigError, SweepSpec
from smojax.studies.plugins import load_plugins

VIRTUAL_LEAVES = {"init.x_a": (2,), "init.x_b": (2,)}  # task-space initial positions [m]
# config.engine = "auto" (a sweep file's default): the component form from this many
# setting-steps (settings x steps, all combinations) up, the pair-array form below, where the
# component form's longer compilation costs more than its faster steps save (measured:
# docs/performance.md, "Shared parameters, and the sweeps' engine")
AUTO_COMPONENTS_WORK = 1e7
_MARGIN = 1e-3  # required distance of an initial position from the reach boundary [m]


def leaf_table() -> dict[str, LeafInfo]:
    """``{"group.leaf": LeafInfo(shape, rule, group)}`` of every array leaf of the parameters
    (every registered controller's gains included), plus the virtual task-space initial positions."""
    p, _ = scenario("s1")
    out = paths.leaf_table(p)
    out.update({k: LeafInfo(shape, FREE, "init") for k, shape in VIRTUAL_LEAVES.items()})
    return out


def allowed_config() -> dict:
    """``{config key: allowed values}`` for the string-valued keys (controllers from the registry)."""
    variants = sorted({v for c in registered() for v in c.variants})
    return {
        "controller": controllers(),
        "variant": tuple(variants),
        "integrator": INTEGRATORS,
        "coriolis": CORIOLIS_FORMS,
        "gravity": GRAVITY_FORMS,
        "sign": SIGNS,
        "dtype": DTYPES,
        "engine": ENGINES + ("auto",),
        "codegen": CODEGENS,
    }


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A loaded sweep: the validated file, the base setting and the static config."""

    spec: SweepSpec
    base: Params  # numpy leaves
    config: SimConfig
    warnings: tuple[str, ...]
    configs: tuple[SimConfig, ...] = ()  # one per static combination (row-major over static dims)
    plugins: tuple[str, ...] = ()  # files of the plug-in modules imported for it

    @property
    def size(self) -> int:
        return self.spec.size

    @property
    def n_combos(self) -> int:
        return max(1, len(self.configs))

    @property
    def combo_size(self) -> int:
        """Settings per static combination."""
        return self.size // self.n_combos

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.spec.text.encode()).hexdigest()[:16]


def _to_numpy(tree):
    return jax.tree_util.tree_map(lambda x: np.array(x, dtype=np.float64 if np.issubdtype(np.asarray(x).dtype, np.floating) else None), tree)


def _apply(arr: np.ndarray, index: tuple, value, batched: bool) -> np.ndarray:
    """Write ``value`` into ``arr[index]`` (``arr[:, index]`` when batched), broadcasting."""
    arr = np.array(arr, copy=True)
    sl = (slice(None),) + index if batched else index
    if batched:
        v = np.asarray(value, dtype=arr.dtype)
        arr[sl] = v.reshape(v.shape + (1,) * (arr[sl].ndim - v.ndim))
    else:
        arr[sl] = np.asarray(value, dtype=arr.dtype)
    return arr


def _file_plugins(path: str) -> list:
    """The ``[sweep] plugins`` list of a file (the file's own problems are reported later)."""
    import tomllib

    try:
        with open(path, "rb") as f:
            data = tomllib.loads(f.read().decode("utf-8", errors="replace"))
    except (OSError, tomllib.TOMLDecodeError):
        return []
    sw = data.get("sweep", {})
    return sw.get("plugins", []) if isinstance(sw, dict) else []


def load(path: str, edit=None, plugins: tuple[str, ...] = ()) -> Sweep:
    """Read, validate and resolve a sweep file (no compilation happens here).

    The plug-in modules named by ``plugins`` (relative to the working directory) and by
    the file's ``[sweep] plugins`` (relative to the file) are imported first, so that
    their controllers, gains and rules are known to the validator.

    Args:
      path: the TOML file.
      edit: optional ``edit(file, data) -> data`` applied to the parsed TOML first
        (see :func:`smojax.studies.files.load_sweep`).
      plugins: extra plug-in modules (the CLI's ``--plugin``).

    Raises:
      ConfigError: with the file, key, value and rule of the first problem found.
    """
    file = str(path)
    found = load_plugins(file, "--plugin", list(plugins)) if plugins else ()
    found += load_plugins(file, "sweep.plugins", _file_plugins(path), os.path.dirname(os.path.abspath(file)))
    spec = cfgmod.load_sweep(path, leaf_table(), SCENARIOS, tuple(METRICS), allowed_config(), edit)
    return dataclasses.replace(resolve(spec), plugins=tuple(dict.fromkeys(found)))


_LINK_LEAVES = ("imp.delay", "imp.jitter_amp", "imp.loss")
_SENSOR_LEAVES = ("imp.noise_q", "imp.noise_qd", "imp.quant_q", "imp.quant_qd")


def _impairment_config(spec: SweepSpec) -> dict:
    """Switch the link / sensor models on when the file sets or samples their leaves.

    ``max_delay`` defaults to the largest ``delay + jitter_amp`` any setting can have;
    a smaller explicit ``config.max_delay`` is an error.
    """
    over = dict(spec.config)
    used = {leaf for leaf, _, _ in spec.params} | {a.leaf for a in spec.axes}
    if used & set(_LINK_LEAVES):
        over.setdefault("channel", True)
    if used & set(_SENSOR_LEAVES):
        over.setdefault("sensors", True)

    def top(leaf):
        vals = [0.0]
        vals += [float(np.max(v)) for lf, _, v in spec.params if lf == leaf]
        vals += [max(a.values) for a in spec.axes if a.leaf == leaf]
        return max(vals)

    # structure that the file never uses is compiled out (exact: those leaves keep their
    # neutral defaults, 0 and inf)
    if not used & {"unc.rel_m", "unc.rel_I", "unc.rel_lc2"}:
        over.setdefault("plant_errors", False)
    if "imp.tau_max" not in used:
        over.setdefault("saturation", False)
    need = top("imp.delay") + top("imp.jitter_amp")
    if over.get("channel") and need > 0:
        if "max_delay" in spec.config and spec.config["max_delay"] + 1e-12 < need:
            raise ConfigError(f"{spec.file}: config.max_delay: got {spec.config['max_delay']!r}; must be >= the largest "
                              f"delay + jitter_amp of the sweep ({need:g} s)")
        over.setdefault("max_delay", need)
    if not over.get("channel") and "max_delay" in over and over["max_delay"] > 0:
        raise ConfigError(f"{spec.file}: config.max_delay: got {over['max_delay']!r}; needs config.channel = true")
    return over


def _auto_engine(sw: Sweep) -> Sweep:
    """``sw`` with ``config.engine = "auto"`` (or unset) resolved: ``"components"`` when its
    settings times steps reach :data:`AUTO_COMPONENTS_WORK`, else ``"reference"``. Decided by
    the file alone, so every chunk, shard and device count of a sweep runs the same engine."""
    cfgs = sw.configs or (sw.config,)
    work = sum(sw.combo_size * c.n_steps for c in cfgs)
    engine = "components" if work >= AUTO_COMPONENTS_WORK else "reference"
    pick = lambda c: dataclasses.replace(c, engine=engine)  # noqa: E731
    return dataclasses.replace(sw, config=pick(sw.config), configs=tuple(pick(c) for c in sw.configs))


def resolve(spec: SweepSpec) -> Sweep:
    """Build the base setting and static config of a validated spec; check reachability."""
    file = spec.file
    spec = dataclasses.replace(spec, config=_impairment_config(spec))
    auto = spec.config.get("engine", "auto") == "auto" and not any(a.path == "config.engine" for a in spec.axes)
    if auto:
        spec = dataclasses.replace(spec, config={k: v for k, v in spec.config.items() if k != "engine"})
    try:
        p, cfg = scenario(spec.scenario, **spec.config)
    except ValueError as e:
        raise ConfigError(f"{file}: config: {e}") from None
    base = _to_numpy(p)
    for leaf, index, value in spec.params:
        if leaf in VIRTUAL_LEAVES:
            continue
        base = set_leaf(base, leaf, _apply(get_leaf(base, leaf), index, value, batched=False))
    warn, configs = [], []
    static_axes = [a for a in spec.axes if a.static]
    combos = list(np.ndindex(*spec.static_shape)) if static_axes else [()]
    sdims = [g for g, _ in spec.groups][: len(spec.static_shape)]
    for combo in combos:
        over = dict(spec.config)
        for a in static_axes:
            over[a.path[len("config."):]] = a.values[combo[sdims.index(a.group)]]
        try:
            c = scenario(spec.scenario, **over)[1]
        except ValueError as e:
            where = ", ".join(f"{a.name} = {a.values[combo[sdims.index(a.group)]]!r}" for a in static_axes)
            raise ConfigError(f"{file}: config{' (' + where + ')' if where else ''}: {e}") from None
        configs.append(c)
        w = cfgmod.stability_warning(over, c.integrator, c.dt)
        if w and w not in warn:
            warn.append(w)
    if cfg.save_every and any(a.path in ("config.dt", "config.horizon", "config.save_every") for a in static_axes):
        raise ConfigError(f"{file}: config.save_every: got {cfg.save_every!r}; trajectories need one dt and horizon "
                          "for the whole sweep (remove the config.dt/config.horizon axis or save_every)")
    sw = Sweep(spec, base, cfg, tuple(warn), tuple(configs) if static_axes else ())
    _check_reachable(sw)
    return _auto_engine(sw) if auto else sw


def config_for(sw: Sweep, combo: int) -> SimConfig:
    """The static configuration of static combination ``combo``."""
    return sw.configs[combo] if sw.configs else sw.config


def _virtual_x(sw: Sweep, rows: np.ndarray, values: dict) -> dict:
    """Task initial positions for ``rows``: base scenario's, then [params], then axes."""
    base = sw.base
    r = base.robot
    x0 = initial_positions(r.l1, r.l2, r.base, base.init.q0)  # (2, 2): robot axis first
    xs = {"init.x_a": np.broadcast_to(x0[0], (len(rows), 2)).copy(), "init.x_b": np.broadcast_to(x0[1], (len(rows), 2)).copy()}
    for leaf, index, value in sw.spec.params:
        if leaf in VIRTUAL_LEAVES:
            xs[leaf] = _apply(xs[leaf], index, value, batched=True) if index else np.broadcast_to(np.asarray(value, float), xs[leaf].shape).copy()
    for ax in sw.spec.axes:
        if ax.leaf in VIRTUAL_LEAVES:
            xs[ax.leaf] = _apply(xs[ax.leaf], ax.index, values[ax.name], batched=True)
    return xs


def _uses_x(sw: Sweep) -> bool:
    return any(a.leaf in VIRTUAL_LEAVES for a in sw.spec.axes) or any(p[0] in VIRTUAL_LEAVES for p in sw.spec.params)


def _check_reachable(sw: Sweep):
    """Reject task-space initial positions outside an arm's reach annulus (whole grid)."""
    if not _uses_x(sw):
        return
    rows = np.arange(sw.size)
    xs = _virtual_x(sw, rows, setting_values(sw, rows))
    r = sw.base.robot
    for i, leaf in enumerate(("init.x_a", "init.x_b")):
        d = np.linalg.norm(xs[leaf] - r.base[i], axis=-1)
        lo, hi = abs(r.l1[i] - r.l2[i]) + _MARGIN, r.l1[i] + r.l2[i] - _MARGIN
        bad = np.flatnonzero((d < lo) | (d > hi))
        if bad.size:
            k = int(bad[0])
            who = ("local", "remote")[i]
            raise ConfigError(
                f"{sw.spec.file}: {leaf}: got {xs[leaf][k].tolist()!r} (setting {k}); unreachable for the {who} arm "
                f"with base {r.base[i].tolist()}: distance {d[k]:.4g} m must lie in [{lo:.4g}, {hi:.4g}] m"
            )


def setting_values(sw: Sweep, rows: np.ndarray) -> dict[str, np.ndarray]:
    """``{axis name: values}`` of the settings numbered ``rows``."""
    spec = sw.spec
    if not spec.axes:
        return {}
    dims = [g for g, _ in spec.groups]
    idx = np.unravel_index(rows, spec.shape)
    return {ax.name: np.asarray(ax.values)[idx[dims.index(ax.group)]] for ax in spec.axes}


def build_batch(sw: Sweep, rows: np.ndarray) -> Params:
    """Batched parameters (numpy, leading axis ``len(rows)``) of the settings ``rows``."""
    values = setting_values(sw, rows)
    n = len(rows)
    batch = jax.tree_util.tree_map(lambda x: np.broadcast_to(x, (n,) + np.shape(x)).copy(), sw.base)
    for ax in sw.spec.axes:
        if ax.leaf in VIRTUAL_LEAVES or ax.static:
            continue
        batch = set_leaf(batch, ax.leaf, _apply(get_leaf(batch, ax.leaf), ax.index, values[ax.name], batched=True))
    if _uses_x(sw):
        xs = _virtual_x(sw, rows, values)
        r = batch.robot
        q0 = np.array(batch.init.q0, copy=True)
        for i, leaf in enumerate(("init.x_a", "init.x_b")):
            elbow = 1.0 if sw.base.init.q0[i, 1] >= 0 else -1.0
            q0[:, i] = initial_joint_angles(r.l1[:, i], r.l2[:, i], r.base[:, i], xs[leaf], elbow)
        batch = batch._replace(init=batch.init._replace(q0=q0))
    return batch


def varied_leaves(sw: Sweep) -> tuple[str, ...]:
    """The parameter leaves that differ between the settings of ``sw`` (``"group.leaf"``): those its
    array axes write, and ``init.q0`` where an axis sets a task-space initial position. Every
    other leaf holds the base setting's value in every setting."""
    out = [ax.leaf for ax in sw.spec.axes if not (ax.leaf in VIRTUAL_LEAVES or ax.static)]
    if _uses_x(sw):
        out.append("init.q0")
    return tuple(dict.fromkeys(out))


def param_axes(sw: Sweep):
    """The ``in_axes`` of ``sw``'s batches (:func:`smojax.batch_axes`): ``0`` at the leaves its
    settings vary (:func:`varied_leaves`), ``None`` (shared by the whole batch) elsewhere; ``0``
    everywhere for a sweep that varies none. The same for every chunk, so a setting's bits do
    not depend on the chunking, the shard or the device count."""
    from smojax.engine.axes import batch_axes

    varied = varied_leaves(sw)
    return batch_axes(sw.base, varied) if varied else 0


def default_chunk_size(sw: Sweep, n_devices: int) -> int:
    """Settings per chunk from the memory budget (a multiple of the device count)."""
    if sw.spec.chunk_size:
        size = sw.spec.chunk_size
    else:
        per_setting = 64 * 1024  # working set of one setting in the scan, generous [bytes]
        if sw.config.save_every:
            per_setting += (sw.config.n_steps // sw.config.save_every) * 48 * 8
        size = int(sw.spec.memory_budget_mb * 2**20 // per_setting)
        size = max(1, min(size, 8192, sw.combo_size))
        # balance the chunks so that padding the last one wastes little
        size = math.ceil(sw.combo_size / math.ceil(sw.combo_size / size))
    return int(math.ceil(size / n_devices) * n_devices)  # the executor adds its per-device minimum


def chunk_block(sw: Sweep, chunk_size: int) -> tuple[int, ...]:
    """The shape of one chunk over the sweep's dimensions: a rectangular block of at most
    ``chunk_size`` settings, whole in the trailing dimensions, within one static combination.

    Blocks tile the grid, so every chunk owns a rectangular region of the results store
    (:mod:`smojax.studies.store`), which writers fill without overlapping.
    """
    shape = tuple(sw.spec.shape)
    if not shape:
        return ()
    m = len(sw.spec.static_shape)
    for k in range(m, len(shape) + 1):
        trail = math.prod(shape[k:])
        if trail <= chunk_size:
            break
    if k == m:  # a whole static combination fits
        return (1,) * m + shape[m:]
    j = k - 1
    return (1,) * j + (min(chunk_size // trail, shape[j]),) + shape[k:]


def chunk_grid(sw: Sweep, chunk_size: int) -> tuple[int, ...]:
    """How many blocks tile each dimension."""
    return tuple(math.ceil(n / b) for n, b in zip(sw.spec.shape, chunk_block(sw, chunk_size)))


def n_chunks(sw: Sweep, chunk_size: int) -> int:
    return math.prod(chunk_grid(sw, chunk_size))


def chunk_region(sw: Sweep, c: int, chunk_size: int) -> tuple[slice, ...]:
    """The index ranges (one slice per dimension) of chunk ``c``'s block."""
    block, grid = chunk_block(sw, chunk_size), chunk_grid(sw, chunk_size)
    idx = np.unravel_index(c, grid) if grid else ()
    return tuple(slice(int(i) * b, min((int(i) + 1) * b, n)) for i, b, n in zip(idx, block, sw.spec.shape))


def chunk_rows(sw: Sweep, c: int, chunk_size: int) -> tuple[int, np.ndarray]:
    """The static combination and the setting numbers (row-major, ascending) of chunk ``c``."""
    region = chunk_region(sw, c, chunk_size)
    if not region:
        return 0, np.arange(1)
    grids = np.meshgrid(*[np.arange(s.start, s.stop) for s in region], indexing="ij")
    rows = np.ravel_multi_index([g.reshape(-1) for g in grids], sw.spec.shape)
    return int(rows[0] // sw.combo_size), rows.astype(np.int64)
