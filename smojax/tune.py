"""Gradient-based tuning of gains, mu, lambda and exponents through the simulated closed loop.

The simulator is differentiable end to end (safe powers and signs, smooth metric
surrogates), so a weighted objective of differentiable metrics can be minimised
with optax. Constraints are handled by reparameterisation: every trainable leaf is
``value = transform(u)`` with ``u`` unconstrained:

* ``"log"``: ``exp(u)`` (positive gains);
* ``"softplus"``: ``softplus(u)`` (positive gains, linear growth);
* ``"sigmoid"``: ``lo + (hi - lo) sigmoid(u)`` (bounded leaves; exponents use ``(0, 1)``).

Gradients are taken in forward mode (``jax.jacfwd``: one tangent per trainable
scalar, no tape, memory independent of the horizon) when there are few trainables,
and in reverse mode (``jax.grad`` through a rematerialised scan body) otherwise;
``mode="auto"`` picks forward mode up to :data:`FORWARD_MAX` trainables.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from smojax._types import Array
from smojax.metrics import Metrics
from smojax.metrics import init as metrics_init
from smojax.params import Params, SimConfig
from smojax.step import initial_carry, make_step

TRANSFORMS = ("log", "softplus", "sigmoid")
FORWARD_MAX = 16
DIFFERENTIABLE = (
    "iae_task_mm_s",
    "itae_task_mm_s2",
    "iae_joint_rad_s",
    "itae_joint_rad_s2",
    "t_out_smooth_s",
    "tv_smooth_Nm",
    "effort_N2m2s",
    "obs_err_mean_Nm",
    "eps_d_mm",
    "e_d_rad",
)


@dataclasses.dataclass(frozen=True)
class Trainable:
    """One trainable leaf (``index == ()`` trains all its entries together, e.g. both robots)."""

    leaf: str
    index: tuple = ()
    transform: str = "log"
    lo: float = 0.0
    hi: float = 1.0

    def __post_init__(self):
        if self.transform not in TRANSFORMS:
            raise ValueError(f"Trainable.transform: got {self.transform!r}; allowed: {', '.join(TRANSFORMS)}")
        if self.transform == "sigmoid" and not self.lo < self.hi:
            raise ValueError(f"Trainable {self.leaf}: got lo={self.lo}, hi={self.hi}; need lo < hi")


def constrain(t: Trainable, u):
    if t.transform == "log":
        return jnp.exp(u)
    if t.transform == "softplus":
        return jax.nn.softplus(u)
    return t.lo + (t.hi - t.lo) * jax.nn.sigmoid(u)


def unconstrain(t: Trainable, v) -> float:
    v = float(v)
    if t.transform == "log":
        return float(np.log(v))
    if t.transform == "softplus":
        return float(np.log(np.expm1(v)))
    if not t.lo < v < t.hi:
        raise ValueError(f"Trainable {t.leaf}: start value {v} outside ({t.lo}, {t.hi})")
    z = (v - t.lo) / (t.hi - t.lo)
    return float(np.log(z / (1.0 - z)))


def get_leaf(p: Params, t: Trainable):
    g, name = t.leaf.split(".")
    x = jnp.asarray(getattr(getattr(p, g), name))
    return x[t.index] if t.index else x


def set_leaf(p: Params, t: Trainable, value) -> Params:
    g, name = t.leaf.split(".")
    group = getattr(p, g)
    x = jnp.asarray(getattr(group, name))
    x = x.at[t.index].set(value) if t.index else jnp.broadcast_to(value, x.shape).astype(x.dtype)
    return p._replace(**{g: group._replace(**{name: x})})


def apply(p: Params, trainables: tuple[Trainable, ...], u: Array) -> Params:
    """Parameters with every trainable set from the unconstrained vector ``u``."""
    for i, t in enumerate(trainables):
        p = set_leaf(p, t, constrain(t, u[i]))
    return p


def initial_u(p: Params, trainables: tuple[Trainable, ...]) -> np.ndarray:
    """The unconstrained vector of the current values (the first entry of a multi-entry leaf)."""
    return np.array([unconstrain(t, np.ravel(np.asarray(get_leaf(p, t)))[0]) for t in trainables])


def run_metrics(p: Params, cfg: SimConfig, remat: bool = False) -> Metrics:
    """Metrics of one run, optionally with a rematerialised (checkpointed) scan body."""
    from smojax._types import cast_tree
    from smojax.metrics import finalize

    dtype = jnp.dtype(cfg.dtype)
    p = cast_tree(p, dtype)
    step = make_step(p, cfg)
    body = jax.checkpoint(lambda c, _: (step(c, None)[0], None)) if remat else (lambda c, _: (step(c, None)[0], None))
    carry, _ = jax.lax.scan(body, initial_carry(p, cfg, metrics_init(dtype)), None, length=cfg.n_steps)
    return finalize(carry[2], cfg.dt, cfg.space)


def objective(weights: dict[str, float]) -> Callable[[Metrics], Array]:
    """``sum_k w_k metric_k`` over differentiable metrics.

    Raises:
      ValueError: naming a metric that is unknown or not differentiable.
    """
    for k in weights:
        if k not in DIFFERENTIABLE:
            raise ValueError(f"objective: got metric {k!r}; differentiable metrics: {', '.join(DIFFERENTIABLE)}")
    return lambda m: sum(w * getattr(m, k) for k, w in weights.items())


def make_loss(base: Params, cfg: SimConfig, trainables, weights: dict[str, float], remat: bool = False):
    """``loss(u)`` for one setting; vmap it over uncertainty samples or restarts outside."""
    obj = objective(weights)

    def loss(u, p=base):
        return obj(run_metrics(apply(p, trainables, u), cfg, remat))

    return loss


def value_and_grad(loss, u, mode: str = "auto", n_trainables: int | None = None):
    """Loss and gradient in forward (``jacfwd``) or reverse (``grad``) mode."""
    n = len(u) if n_trainables is None else n_trainables
    if mode == "auto":
        mode = "forward" if n <= FORWARD_MAX else "reverse"
    if mode == "forward":
        return loss(u), jax.jacfwd(loss)(u)
    if mode == "reverse":
        return jax.value_and_grad(loss)(u)
    raise ValueError(f"mode: got {mode!r}; allowed: auto, forward, reverse")


class TuneResult(NamedTuple):
    """``u`` (R, n) final unconstrained values per restart, ``history`` (steps, R) losses."""

    u: np.ndarray
    history: np.ndarray
    best: int


def optimise(base: Params, cfg: SimConfig, trainables, weights, *, steps: int = 50, restarts: int = 1,
             optimizer: str = "adam", learning_rate: float = 0.05, clip: float = 1.0, seed: int = 0,
             spread: float = 0.3, mode: str = "auto") -> TuneResult:
    """Minimise the objective with an optax chain (clip, optimiser, apply_if_finite).

    Restarts start from the current values perturbed by ``spread`` (normal, in the
    unconstrained space, from ``seed``; restart 0 is unperturbed) and run vmapped.
    """
    loss = make_loss(base, cfg, tuple(trainables), weights, remat=mode == "reverse")
    opt = optax.apply_if_finite(optax.chain(optax.clip_by_global_norm(clip), getattr(optax, optimizer)(learning_rate)), 5)
    u0 = initial_u(base, tuple(trainables))
    rng = np.random.default_rng(seed)
    U = np.stack([u0] + [u0 + spread * rng.standard_normal(u0.shape) for _ in range(restarts - 1)])

    @jax.jit
    def update(U, state):
        val, grad = jax.vmap(lambda u: value_and_grad(loss, u, mode, len(u0)))(U)
        with jax.numpy_dtype_promotion("standard"):  # optax mixes Python scalars and int32 counters
            upd, state = jax.vmap(opt.update)(grad, state, U)
        return optax.apply_updates(U, upd), state, val

    with jax.numpy_dtype_promotion("standard"):
        state = jax.vmap(opt.init)(jnp.asarray(U))
    U = jnp.asarray(U)
    hist = []
    for _ in range(steps):
        U, state, val = update(U, state)
        hist.append(np.asarray(val))
    final = np.asarray(jax.jit(jax.vmap(loss))(U))
    hist.append(final)
    history = np.stack(hist)
    return TuneResult(np.asarray(U), history, int(np.nanargmin(final)))
