"""The controller protocol: what a controller reads, what it returns, and the registry.

A controller is a :class:`Controller` record: a name, the space it regulates, its
variants, whether the step adds the dynamics observer's estimate ``Theta_r`` to its
torque, its gains PyTree (a NamedTuple whose every field declares a rule with
:func:`smojax.leaf_rules`) and two pure functions of one signature for all::

    init(gains, m: Measurements, ctx: Context) -> z0                 (controller state, a PyTree)
    torque(gains, m: Measurements, z, ctx: Context) -> (tau, dz/dt)   (tau: (2, 2) [N m])

``m`` holds the instant's signals of both robots (axis 0 = ``[local, remote]``) and
``ctx`` the static choices (variant, sign) and the nominal models. The step runs
``torque`` once for the pair; with a delayed link it runs it once per side, each
seeing the other robot's received packet. The controller state ``z`` is integrated
by the step's integrator like the plant's.

A controller may also give its law in **component form** (:class:`ComponentLaw`): the same
law for one robot ``i``, written on :class:`Side` records of 2-vectors and 2x2 matrices held
as scalar components (:mod:`smojax._algebra`). The default engine
(``SimConfig.engine = "components"``) runs that form; a controller without it runs there
through an adapter around ``torque`` (correct, slower), and ``engine = "reference"`` always
runs ``torque``.

Registering makes the controller usable by name everywhere (``SimConfig``, sweep,
tuning and robustness files, the CLI)::

    smojax.register_controller(smojax.Controller(name="my_pid", key="my_pid", ...))

The gains live in ``Params.gains`` under ``key``; leaf paths in files read
``key.field``, e.g. ``my_pid.Kp``.
"""

from __future__ import annotations

import dataclasses
import difflib
import keyword
import re
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from smojax._rules import rules_of
from smojax._types import Array

SPACES = ("joint", "task")
# Params groups that are not controller gains: a controller's key may not shadow them.
RESERVED_KEYS = ("robot", "unc", "theta", "human", "wall", "smo", "kobs", "init", "bands", "imp", "gains", "config")


class Measurements(NamedTuple):
    """What a controller may use at one instant (nominal model quantities only).

    Attributes:
      t: time [s]. q, qd: joint positions [rad] and velocities [rad/s], (2, 2).
      x: measured task positions [m], (2, 2).
      H, C: nominal inertia and Coriolis matrices, (2, 2, 2).
      jbar, jbar_dot: nominal Jacobian and its derivative, (2, 2, 2).
      xhat_dot: kinematic-observer velocity estimate [m/s], (2, 2).
      kin_inj: kinematic-observer injection (estimate of ``Delta J qd``) [m/s], (2, 2).
      xtilde: ``Xhat - X`` [m], (2, 2). qd_norm: ``|qd_i|`` (2,).
      f_sensed: sensed external task forces [N], (2, 2).
    """

    t: Array
    q: Array
    qd: Array
    x: Array
    H: Array
    C: Array
    jbar: Array
    jbar_dot: Array
    xhat_dot: Array
    kin_inj: Array
    xtilde: Array
    qd_norm: Array
    f_sensed: Array


class Context(NamedTuple):
    """Static choices and nominal models a controller may use besides its gains.

    Attributes:
      variant: the controller variant (a Python string, static).
      exact_sign: ``True`` for the exact signum, ``False`` for the smooth sign (static).
      robot: the nominal dynamic model of the pair (Table 1; leaves with a leading
        robot axis of 2; see :class:`smojax.Robot`).
      nominal: the nominal kinematic model (link lengths with ``unc.rel_l1/2`` applied).
      kobs: the kinematic-observer gains (:class:`~smojax.physics.observers.KinObsGains`).
    """

    variant: str
    exact_sign: bool
    robot: Any
    nominal: Any
    kobs: Any


class Side(NamedTuple):
    """One robot's signals in component form (what :class:`Measurements` holds for it).

    Vectors are :class:`~smojax._algebra.Vec2`, matrices :class:`~smojax._algebra.Mat2`, with
    scalar components (``(B,)`` arrays under ``vmap``).

    Attributes:
      q, qd, x: joint positions [rad], velocities [rad/s], task position [m].
      trig: :class:`~smojax.physics.components.Trig` of ``q`` (its sines and cosines).
      H, C, jbar, jbar_dot: nominal inertia, Coriolis, Jacobian and its derivative.
      xhat_dot, kin_inj, xtilde: kinematic-observer velocity, injection and error.
      qd_norm: ``|qd|``. f_sensed: sensed external task force [N].
    """

    q: Any
    qd: Any
    x: Any
    trig: Any
    H: Any
    C: Any
    jbar: Any
    jbar_dot: Any
    xhat_dot: Any
    kin_inj: Any
    xtilde: Any
    qd_norm: Any
    f_sensed: Any


class View(NamedTuple):
    """What robot ``i``'s controller sees: time [s], its own :class:`Side` and the other
    robot's, whose transmitted entries (``q``, ``qd``, ``x``, ``xhat_dot``, and ``trig``) are
    the received packet's when the link is delayed."""

    t: Any
    own: Side
    other: Side


def _vec_to_array(z):
    return z.array()


def _vec_from_array(a):
    from smojax._algebra import vec

    return vec(a)


@dataclasses.dataclass(frozen=True)
class ComponentLaw:
    """A controller's law for one robot in component form.

    Attributes:
      torque: ``(gains, i, view: View, z, ctx) -> (tau_i, dz_i)``: robot ``i``'s torque
        (a Vec2, without ``Theta_r``) and the derivative of its controller state; ``z`` is
        the pair ``(z_local, z_remote)`` of per-robot states; gains and ``ctx`` hold both
        robots (index per-robot leaves with ``i``).
      init: ``(gains, i, view, ctx) -> z_i``.
      to_array: ``z_i ->`` robot ``i``'s slice of the reference-form controller state
        (the arrays :attr:`Controller.init` returns, without the robot axis).
      from_array: the inverse of ``to_array``. Both default to a Vec2 state (``(2, 2)``
        arrays in the reference form).
    """

    torque: Callable[..., Any]
    init: Callable[..., Any]
    to_array: Callable[[Any], Any] = _vec_to_array
    from_array: Callable[[Any], Any] = _vec_from_array


def zero_state(gains, m: Measurements, ctx: Context) -> Array:
    """The default ``init``: a (2, 2) zero controller state (a stateless controller)."""
    return jnp.zeros_like(m.q)


@dataclasses.dataclass(frozen=True)
class Controller:
    """A controller's identity and its two pure functions.

    Attributes:
      name: the name files and ``SimConfig.controller`` use (an identifier).
      key: the leaf-path prefix of its gains in ``Params.gains`` (``"task"`` for
        ``smobc_task``: paths read ``task.k4c``); defaults to ``name``.
      default_gains: ``() -> gains`` NamedTuple of arrays; every field declares a rule
        (:func:`smojax.leaf_rules`).
      torque: ``(gains, m, z, ctx) -> (tau, dz)``, ``tau`` (2, 2) [N m] without
        ``Theta_r``, ``dz`` the controller-state derivative (same tree as ``z``).
      init: ``(gains, m, ctx) -> z0``; default :func:`zero_state`.
      variants: its variants, the first being the default.
      space: ``"joint"`` or ``"task"``, or ``{variant: space}``: the space whose error
        defines ``t_settle_s`` and the regions.
      adds_observer: the step adds the dynamics observer's ``Theta_r`` to the torque
        (SMOBC); otherwise the observer runs as a monitor only.
      kinematic_observer: the step runs the kinematic observer (46) (its injection and
        estimate reach the controller through ``m.kin_inj``, ``m.xhat_dot``).
      label: a short display name (plots, tables). description: one line.
      components: the law in component form (:class:`ComponentLaw`), or ``None``: the
        component-form engine then runs ``torque`` through an adapter.
    """

    name: str
    default_gains: Callable[[], Any]
    torque: Callable[..., tuple[Array, Any]]
    init: Callable[..., Any] = zero_state
    key: str = ""
    variants: tuple[str, ...] = ("default",)
    space: str | Mapping[str, str] = "task"
    adds_observer: bool = False
    kinematic_observer: bool = False
    label: str = ""
    description: str = ""
    components: ComponentLaw | None = None

    def __post_init__(self):
        if not self.key:
            object.__setattr__(self, "key", self.name)
        if not self.label:
            object.__setattr__(self, "label", self.name)
        object.__setattr__(self, "variants", tuple(self.variants))
        if isinstance(self.space, Mapping):
            object.__setattr__(self, "space", tuple(sorted(dict(self.space).items())))

    def space_of(self, variant: str) -> str:
        """``"joint"`` or ``"task"`` for ``variant``."""
        return self.space if isinstance(self.space, str) else dict(self.space)[variant]


_REGISTRY: dict[str, Controller] = {}


def _fail(field: str, value, allowed: str):
    raise ValueError(f"register_controller: {field}: got {value!r}; {allowed}")


def _check(c: Controller) -> None:
    ident = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
    for field in ("name", "key"):
        v = getattr(c, field)
        if not isinstance(v, str) or not ident.fullmatch(v) or keyword.iskeyword(v):
            _fail(field, v, "a Python identifier (letters, digits, '_')")
    if c.key in RESERVED_KEYS:
        _fail("key", c.key, f"not one of the parameter groups {', '.join(RESERVED_KEYS)}")
    if not c.variants or not all(isinstance(v, str) and v for v in c.variants):
        _fail("variants", c.variants, "a non-empty tuple of names")
    for v in c.variants:
        if c.space_of(v) not in SPACES:
            _fail("space", c.space, "'joint' or 'task' (or a mapping of every variant to one)")
    for f in ("torque", "init", "default_gains"):
        if not callable(getattr(c, f)):
            _fail(f, getattr(c, f), "a function")
    if c.components is not None and not isinstance(c.components, ComponentLaw):
        _fail("components", c.components, "a ComponentLaw or None")
    # abstractly: registering (at import, for the built-ins) must run no JAX computation
    gains = jax.eval_shape(c.default_gains)
    fields = getattr(type(gains), "_fields", None)
    if fields is None:
        _fail("default_gains", type(gains).__name__, "must return a NamedTuple of arrays")
    rules = rules_of(type(gains))
    if rules is None:
        _fail("default_gains", type(gains).__name__,
              "its NamedTuple must declare a rule for every field with @smojax.leaf_rules(...)")
    for f in fields:
        leaf = getattr(gains, f)
        if not hasattr(leaf, "shape"):
            _fail(f"default_gains().{f}", leaf, "an array or a number")


def register_controller(controller: Controller, *, replace: bool = False) -> Controller:
    """Make ``controller`` usable by name everywhere.

    Args:
      controller: the :class:`Controller` record.
      replace: allow replacing a controller of the same name (e.g. re-running a
        notebook cell); otherwise a second registration of a name is an error.

    Returns:
      The controller (so a module can write ``CONTROLLER = register_controller(...)``).

    Raises:
      ValueError: naming the field, the value and what is allowed.
    """
    _check(controller)
    old = _REGISTRY.get(controller.name)
    if old is not None and not replace:
        if old == controller:
            return old
        _fail("name", controller.name, "already registered (pass replace=True to replace it)")
    for other in _REGISTRY.values():
        if other.name != controller.name and other.key == controller.key:
            _fail("key", controller.key, f"already the gains key of {other.name!r}")
    _REGISTRY[controller.name] = controller
    return controller


def get_controller(name: str) -> Controller:
    """The registered controller ``name``.

    Raises:
      ValueError: for an unknown name, with the registered names.
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        close = difflib.get_close_matches(str(name), list(_REGISTRY), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"controller: got {name!r}{hint}; allowed: {', '.join(_REGISTRY)} (the registered controllers)") from None


def controllers() -> tuple[str, ...]:
    """Names of the registered controllers, in registration order."""
    return tuple(_REGISTRY)


def registered() -> tuple[Controller, ...]:
    """The registered :class:`Controller` records, in registration order."""
    return tuple(_REGISTRY.values())
