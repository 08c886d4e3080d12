"""smojax: a JAX-vectorised batch simulator for SMOBC bilateral teleoperation.

Importing smojax has no side effects (in particular it does not enable float64;
the CLI and the tests do, and library calls asking for float64 without it fail
with a clear message).
"""

from smojax._types import STATUS_DIVERGED, STATUS_NAMES, STATUS_NONFINITE, STATUS_OK
from smojax.physics.channel import Impairments, no_impairments
from smojax.engine.metrics import Bands, Metrics
from smojax.engine.params import InitialState, Params, SimConfig, default_params
from smojax.physics.robots import Robot, dynamic_params, paper_robots, stack_pair
from smojax.engine.scenarios import SCENARIOS, scenario
from smojax.engine.simulate import SimResult, Trajectory, broadcast_params, simulate, simulate_batch

__version__ = "0.1.0"

__all__ = [
    "STATUS_OK",
    "STATUS_NONFINITE",
    "STATUS_DIVERGED",
    "STATUS_NAMES",
    "Bands",
    "Metrics",
    "InitialState",
    "Params",
    "SimConfig",
    "default_params",
    "Robot",
    "dynamic_params",
    "paper_robots",
    "stack_pair",
    "SCENARIOS",
    "scenario",
    "SimResult",
    "Trajectory",
    "broadcast_params",
    "simulate",
    "simulate_batch",
    "Impairments",
    "no_impairments",
]
