"""smojax: a JAX-vectorised batch simulator for SMOBC bilateral teleoperation.

The public API, in the order of the data flow::

    params, config = smojax.scenario("s1")           # Params PyTree + static SimConfig
    res = smojax.simulate(params, config)              # one setting (compile(config) once)
    ds = smojax.run_sweep("sweeps/quickstart.toml")    # a sweep file -> labelled xarray Dataset

Controllers are plug-ins: :func:`register_controller` with a :class:`Controller`
record makes a user's law usable by name in ``SimConfig``, sweep, tuning and
robustness files (docs/extending.md); a :class:`ComponentLaw` adds the law in the
component form that ``engine = "components"`` runs (:class:`Vec2`, :class:`Mat2`, :class:`Side`).

Importing smojax has no side effects beyond registering the built-in controllers; in
particular it does not enable float64 (the CLI and the tests do, and library calls
asking for float64 without it fail with a clear message).
"""

from smojax._algebra import Mat2, Vec2
from smojax._rules import EXPONENT, FREE, NONNEG, POSITIVE, PROBABILITY, RELATIVE, leaf_rules
from smojax._types import STATUS_DIVERGED, STATUS_NAMES, STATUS_NONFINITE, STATUS_OK
from smojax.controllers import (
    ComponentLaw,
    Context,
    Controller,
    Measurements,
    Side,
    View,
    controllers,
    get_controller,
    register_controller,
)
from smojax.engine.axes import batch_axes
from smojax.engine.runtime import use_compile_cache, use_cpu_kernels, use_host_devices
from smojax.engine.metrics import DIFFERENTIABLE, METRICS, Bands, MetricInfo, Metrics
from smojax.engine.params import GainSet, InitialState, Params, SimConfig, default_params
from smojax.engine.paths import get_leaf, leaf_table, set_leaf
from smojax.engine.scenarios import SCENARIOS, scenario
from smojax.engine.simulate import SimResult, Trajectory, broadcast_params, compile, simulate, simulate_batch
from smojax.physics.channel import Impairments, no_impairments
from smojax.physics.robots import Robot, dynamic_params, paper_robots, stack_pair

__version__ = "0.2.0"


def load_sweep(path, plugins=()):
    """Read and validate a sweep file (no compilation): a :class:`smojax.studies.plan.Sweep`.

    Args:
      path: the TOML file. plugins: extra plug-in modules to import first (as ``--plugin``).

    Raises:
      smojax.studies.files.ConfigError: naming the file, key, value and rule.
    """
    from smojax.studies import plan

    return plan.load(path, plugins=tuple(plugins))


def run_sweep(sweep, out=None, *, resume=False, progress=False, chunk_size=None, plugins=()):
    """Run a sweep file (or a loaded sweep) and return its labelled ``xarray.Dataset``.

    Args:
      sweep: a path to a sweep file, or the result of :func:`load_sweep`.
      out: the output directory (chunk files, ``results.nc``, ``results.csv``); a temporary
        directory, removed afterwards, when ``None``.
      resume: skip chunks already in ``out``. progress: print a progress line per chunk.
      chunk_size: settings per compiled call (default: from the file or its memory budget).
      plugins: extra plug-in modules to import before loading a path.

    Returns:
      The dataset: one dimension per axis group, one variable per kept metric (with
      ``units`` and ``long_name``), ``status`` and ``t_fail``.
    """
    from smojax.studies import executor

    return executor.run_file(sweep, out, resume=resume, progress=progress, chunk_size=chunk_size,
                             plugins=tuple(plugins))


__all__ = [
    "STATUS_OK",
    "STATUS_NONFINITE",
    "STATUS_DIVERGED",
    "STATUS_NAMES",
    "Bands",
    "Metrics",
    "MetricInfo",
    "METRICS",
    "DIFFERENTIABLE",
    "InitialState",
    "Params",
    "GainSet",
    "SimConfig",
    "default_params",
    "get_leaf",
    "set_leaf",
    "leaf_table",
    "Robot",
    "dynamic_params",
    "paper_robots",
    "stack_pair",
    "SCENARIOS",
    "scenario",
    "SimResult",
    "Trajectory",
    "broadcast_params",
    "batch_axes",
    "compile",
    "simulate",
    "simulate_batch",
    "Impairments",
    "no_impairments",
    "Controller",
    "Context",
    "Measurements",
    "ComponentLaw",
    "Side",
    "View",
    "Vec2",
    "Mat2",
    "register_controller",
    "get_controller",
    "controllers",
    "leaf_rules",
    "POSITIVE",
    "NONNEG",
    "EXPONENT",
    "PROBABILITY",
    "RELATIVE",
    "FREE",
    "load_sweep",
    "run_sweep",
    "use_host_devices",
    "use_compile_cache",
    "use_cpu_kernels",
]
