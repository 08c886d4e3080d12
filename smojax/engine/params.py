"""The parameter PyTree of one setting and the static simulation configuration.

Everything that can be swept, perturbed or tuned is an array leaf of
:class:`Params`; everything that changes shapes or branches (controller, variant,
integrator, dt, horizon, model forms, dtype) is a field of the frozen, hashable
:class:`SimConfig`, passed to ``jit`` as a static argument.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import numpy as np

from smojax._types import DTYPES, Array, host_array
from smojax._rules import FREE, leaf_rules
from smojax.controllers import get_controller, registered
from smojax.engine.codegen import CODEGENS
from smojax.engine.metrics import Bands, accumulated, check_selection, default_bands
from smojax.physics.channel import Impairments, no_impairments
from smojax.physics.model import CORIOLIS_FORMS, GRAVITY_FORMS
from smojax.physics.observers import KinObsGains, SMOGains, default_kobs_gains, paper_smo_gains
from smojax.physics.robots import Robot, paper_robots, stack_pair
from smojax.physics.uncertainty import (
    HumanForce,
    ThetaScenario,
    Uncertainty,
    Wall,
    default_uncertainty,
    no_human_force,
    no_theta,
    no_wall,
)

INTEGRATORS = ("euler", "rk4", "semi_implicit")
ENGINES = ("components", "reference")
SIGNS = ("smooth", "exact")


@jax.tree_util.register_pytree_node_class
class GainSet:
    """The gains of every registered controller, one NamedTuple per controller key.

    A PyTree whose children are the gains in registration order (keys are static);
    read with attribute access (``p.gains.task.k4c``), change with :meth:`replace`.
    """

    __slots__ = ("_keys", "_values")

    def __init__(self, items):
        items = dict(items)
        object.__setattr__(self, "_keys", tuple(items))
        object.__setattr__(self, "_values", tuple(items.values()))

    def __getattr__(self, key):
        try:
            return self._values[self._keys.index(key)]
        except ValueError:
            raise AttributeError(
                f"GainSet has no gains {key!r}; present: {', '.join(self._keys)} (a controller registered after "
                "these parameters were built needs new ones: default_params() or scenario())"
            ) from None

    def __setattr__(self, key, value):
        raise AttributeError("GainSet is immutable; use .replace(key=gains)")

    def keys(self) -> tuple[str, ...]:
        return self._keys

    def items(self):
        return tuple(zip(self._keys, self._values))

    def replace(self, **kw) -> "GainSet":
        """A copy with the gains of the given keys replaced."""
        bad = [k for k in kw if k not in self._keys]
        if bad:
            raise AttributeError(f"GainSet has no gains {bad[0]!r}; present: {', '.join(self._keys)}")
        return GainSet({k: kw.get(k, v) for k, v in self.items()})

    def __contains__(self, key):
        return key in self._keys

    def __repr__(self):
        return "GainSet(" + ", ".join(f"{k}={v!r}" for k, v in self.items()) + ")"

    def tree_flatten(self):
        return self._values, self._keys

    @classmethod
    def tree_unflatten(cls, keys, values):
        return cls(zip(keys, values))


def default_gains() -> GainSet:
    """Every registered controller's default gains."""
    return GainSet({c.key: c.default_gains() for c in registered()})


@leaf_rules(q0=FREE, qd0=FREE)
class InitialState(NamedTuple):
    """Initial joint positions [rad] and velocities [rad/s], each (2, 2) = (robot, joint)."""

    q0: Array
    qd0: Array


class Params(NamedTuple):
    """All array parameters of one setting.

    Attributes:
      robot: the robot pair (leaves with a leading axis of 2), Table 1 + bases.
      unc: model uncertainty. theta: S1/S2 lumped-torque term.
      human: operator force on the local robot. wall: remote environment.
      smo: dynamics-observer gains. kobs: kinematic-observer gains.
      init: initial state. bands: metric bands and divergence limit.
      imp: channel, sensor and actuator impairments (:mod:`smojax.physics.channel`).
      gains: the gains of every registered controller (:class:`GainSet`), by key:
        ``gains.joint`` (smobc_joint), ``gains.task`` (smobc_task), ``gains.nac``,
        ``gains.afc``, ``gains.pd`` and those of user controllers (docs/extending.md).
    """

    robot: Robot
    unc: Uncertainty
    theta: ThetaScenario
    human: HumanForce
    wall: Wall
    smo: SMOGains
    kobs: KinObsGains
    init: InitialState
    bands: Bands
    imp: Impairments
    gains: GainSet


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static configuration of a simulation (hashable; a change recompiles).

    Attributes:
      controller: a registered controller: ``"smobc_joint"``, ``"smobc_task"``, a baseline
        (``"nac"``, ``"afc"``, ``"pd"``) or a user's (:func:`smojax.register_controller`).
      variant: controller variant (see the controller modules); ``None`` picks the
        controller's default (``"passive"`` for SMOBC).
      integrator: ``"semi_implicit"`` (default), ``"rk4"`` or ``"euler"``.
      dt: step [s]. horizon: simulated time [s]; ``horizon / dt`` must be an integer.
      save_every: keep every k-th sample of the trajectory, or ``None`` for none.
      coriolis: the controller's/observer's C factorisation, ``"christoffel"`` or ``"printed"``.
      gravity: the plant's gravity, ``"printed"`` or ``"physical"``.
      sign: ``"smooth"`` (``x/(|x|+mu)``) or ``"exact"`` signum in the observers.
      force_feedback: feed the sensed external torque ``J^T f`` to the dynamics observer.
      dtype: ``"float64"`` (needs x64 enabled) or ``"float32"``.
      channel: run the delayed, lossy link of :mod:`smojax.channel` (a ring buffer in
        the carry); ``False`` is the paper's ideal link.
      max_delay: the largest delay the buffer holds [s] (``delay + jitter_amp`` of every
        setting must not exceed it).
      sensors: add sensor noise and quantisation to what the controllers read.
      plant_errors: apply ``unc.rel_m``, ``unc.rel_I``, ``unc.rel_lc2`` to the plant.
        ``False`` skips that computation and is exact only when they are all zero
        (the sweep loader switches it off for files that never set them).
      saturation: clip the applied torque at ``imp.tau_max``; ``False`` is exact only
        when ``tau_max`` is infinite (switched off the same way).
      engine: ``"reference"`` (default): the step in pair arrays as the equations are
        written (:mod:`smojax.engine.step`). ``"components"``: the step in component form
        (:mod:`smojax.engine.components`; 2-vectors and 2x2 matrices as scalar components),
        on a CPU 1.0-1.7x as fast at 64 settings, 1.5-2.6x at 8192, about 10x slower for one;
        it agrees with the reference to 1e-12 per step, not bit for bit, and the sliding
        modes grow that difference. Its batched programs run in rows of 64 settings
        (:mod:`smojax.engine.rows`; a batch is padded to whole rows), so that a setting's bits do not depend on its place in the batch either
        (docs/performance.md).
      codegen: ``"reproducible"`` (default): on a CPU, a setting's results do not depend,
        bit for bit, on the batch it runs in (:mod:`smojax.engine.codegen`): the default
        engine is compiled with XLA's element-wise loop emitters; the component form keeps
        XLA's fusion emitters, runs its batches in rows of one width and uses vectorisable
        float64 sines, cosines and logarithms (the sweep executor's chunks and devices give
        each device two settings or more; an unbatched program differs from a batch).
        ``"xla"``: XLA's default code generation and functions on one batch axis, whose last
        bits change with the batch size.
      metrics: the metrics to accumulate (names of :data:`smojax.METRICS`, in any order), or
        ``None`` (default) for all. The others come back NaN, and the arithmetic that only
        they need is left out of the step (a sweep accumulates its ``[metrics] keep``); the
        metrics selected are bit for bit those of a run with all.
    """

    controller: str = "smobc_task"
    variant: str | None = None
    integrator: str = "semi_implicit"
    dt: float = 1e-3
    horizon: float = 20.0
    save_every: int | None = None
    coriolis: str = "christoffel"
    gravity: str = "printed"
    sign: str = "smooth"
    force_feedback: bool = True
    dtype: str = "float64"
    channel: bool = False
    max_delay: float = 0.0
    sensors: bool = False
    plant_errors: bool = True
    saturation: bool = True
    engine: str = "reference"
    codegen: str = "reproducible"
    metrics: tuple[str, ...] | None = None

    def __post_init__(self):
        def bad(field, value, allowed):
            raise ValueError(f"SimConfig.{field}: got {value!r}; allowed: {allowed}")

        try:
            ctrl = get_controller(self.controller)
        except ValueError as e:
            raise ValueError(f"SimConfig.{e}") from None
        if self.variant is None:
            object.__setattr__(self, "variant", ctrl.variants[0])
        if self.variant not in ctrl.variants:
            bad("variant", self.variant, f"for {self.controller}: " + ", ".join(ctrl.variants))
        if self.engine not in ENGINES:
            bad("engine", self.engine, ", ".join(ENGINES))
        if self.codegen not in CODEGENS:
            bad("codegen", self.codegen, ", ".join(CODEGENS))
        if self.integrator not in INTEGRATORS:
            bad("integrator", self.integrator, ", ".join(INTEGRATORS))
        if not (isinstance(self.dt, (int, float)) and self.dt > 0 and math.isfinite(self.dt)):
            bad("dt", self.dt, "a finite number > 0 [s]")
        if not (isinstance(self.horizon, (int, float)) and self.horizon > 0 and math.isfinite(self.horizon)):
            bad("horizon", self.horizon, "a finite number > 0 [s]")
        n = self.horizon / self.dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n):
            bad("horizon", self.horizon, f"a whole multiple of dt = {self.dt} s")
        if self.save_every is not None:
            if not (isinstance(self.save_every, int) and self.save_every >= 1):
                bad("save_every", self.save_every, "None or an integer >= 1")
            if round(n) % self.save_every:
                bad("save_every", self.save_every, f"a divisor of the step count {round(n)}")
        if self.coriolis not in CORIOLIS_FORMS:
            bad("coriolis", self.coriolis, ", ".join(CORIOLIS_FORMS))
        if self.gravity not in GRAVITY_FORMS:
            bad("gravity", self.gravity, ", ".join(GRAVITY_FORMS))
        if self.sign not in SIGNS:
            bad("sign", self.sign, ", ".join(SIGNS))
        if not isinstance(self.force_feedback, bool):
            bad("force_feedback", self.force_feedback, "true or false")
        if self.dtype not in DTYPES:
            bad("dtype", self.dtype, ", ".join(DTYPES))
        for f in ("channel", "sensors", "plant_errors", "saturation"):
            if not isinstance(getattr(self, f), bool):
                bad(f, getattr(self, f), "true or false")
        if not (isinstance(self.max_delay, (int, float)) and 0 <= self.max_delay < math.inf):
            bad("max_delay", self.max_delay, "a finite number >= 0 [s]")
        if self.max_delay > 0 and not self.channel:
            bad("max_delay", self.max_delay, "0 unless channel = true")
        object.__setattr__(self, "metrics", check_selection(self.metrics))

    def decimated(self, points: int = 2000) -> "SimConfig":
        """This configuration saving about ``points`` trajectory samples (``save_every``
        the largest divisor of the step count not above ``n_steps // points``)."""
        keep = max(1, self.n_steps // points)
        while self.n_steps % keep:
            keep -= 1
        return dataclasses.replace(self, save_every=keep)

    @property
    def n_slots(self) -> int:
        """Ring-buffer length of the link (1 when ``max_delay = 0``)."""
        return int(round(self.max_delay / self.dt)) + 1

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))

    @property
    def ctrl(self):
        """The registered :class:`~smojax.controllers.protocol.Controller` record."""
        return get_controller(self.controller)

    @property
    def space(self) -> str:
        """``"joint"`` or ``"task"``: the space the controller regulates."""
        return self.ctrl.space_of(self.variant)

    @property
    def accumulated(self) -> frozenset[str] | None:
        """The metric accumulator's fields the step updates (``None``: all; :attr:`metrics`)."""
        return accumulated(self.metrics, self.space)

    @property
    def uses_observer(self) -> bool:
        """Whether the controller adds the dynamics observer's estimate (SMOBC) to its torque."""
        return self.ctrl.adds_observer


def default_params() -> Params:
    """Paper gains where printed, smojax's documented defaults elsewhere (zero initial state).

    ``gains`` holds the defaults of every controller registered at the time of the call.
    """
    local, remote = paper_robots()
    z = host_array(np.zeros((2, 2)))
    return Params(
        robot=stack_pair(local, remote),
        unc=default_uncertainty(),
        theta=no_theta(),
        human=no_human_force(),
        wall=no_wall(),
        smo=paper_smo_gains(),
        kobs=default_kobs_gains(),
        init=InitialState(z, z),
        bands=default_bands(),
        imp=no_impairments(),
        gains=default_gains(),
    )
