"""Metrics accumulated inside the scan (no trajectory needed) and their finalisers.

Error signals: the task error ``|eps_a| = |X_b - X_a|`` (reported in mm) and the
joint error ``|e_a| = |q_b - q_a|`` (rad), Euclidean norms over the two coordinates.
Samples are taken at ``t_k = k dt``, ``k = 0 .. N-1`` (before each step).

Settling: the band is ``max(abs_band, rel * |err(0)|)``; the settling time is the
time of the first sample after the *last* sample outside the band (``inf`` when
the final sample is still outside). The steady-state mean is the mean error over
the samples after settling, computed exactly in one pass by snapshotting the
running sum whenever the error leaves the band (NaN when not settled).

Differentiable surrogates (for gradient-based tuning): ``t_out_smooth_s`` is the
smoothed time spent outside the band, ``sum_k dt * logistic((|err_k| - band) / T)``
with temperature ``T`` (``Bands.smooth_mm`` / ``smooth_rad``): as ``T -> 0`` it tends to
the total time outside the band, which equals the settling time when the error
leaves the band once. ``tv_smooth_Nm`` is the total variation of ``tau`` with
``|x|`` replaced by ``sqrt(x^2 + tv_eps^2) - tv_eps``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from smojax._algebra import Vec2
from smojax._types import Array, host_array
from smojax._rules import NONNEG, POSITIVE, leaf_rules
from smojax.engine.state import Diagnostics


@leaf_rules(
    task_abs_mm=POSITIVE, joint_abs_rad=POSITIVE, rel=NONNEG, t_obs=NONNEG, qd_max=POSITIVE,
    smooth_mm=POSITIVE, smooth_rad=POSITIVE, tv_eps=POSITIVE,
)
class Bands(NamedTuple):
    """Metric settings (array leaves, sweepable).

    Attributes:
      task_abs_mm: absolute task settling band [mm]. joint_abs_rad: joint band [rad].
      rel: relative band, a fraction of the initial error [-].
      t_obs: observer-error metrics are taken over ``t >= t_obs`` [s].
      qd_max: a setting is ``diverged`` once any ``|qd|`` exceeds this [rad/s].
      smooth_mm, smooth_rad: temperatures of the smoothed time outside the band [mm], [rad].
      tv_eps: smoothing of the total variation of tau [N m].
    """

    task_abs_mm: Array
    joint_abs_rad: Array
    rel: Array
    t_obs: Array
    qd_max: Array
    smooth_mm: Array = 0.1
    smooth_rad: Array = 1e-4
    tv_eps: Array = 1e-3


def default_bands() -> Bands:
    return Bands(
        host_array(1.0), host_array(1e-3), host_array(0.0), host_array(1.0), host_array(200.0),
        host_array(0.1), host_array(1e-4), host_array(1e-3),
    )


class ErrAcc(NamedTuple):
    e0: Array
    total: Array
    comp: Array
    iae: Array
    itae: Array
    peak: Array
    last_out: Array
    total_at_out: Array
    comp_at_out: Array
    final: Array
    t_out: Array


class Acc(NamedTuple):
    n: Array
    task: ErrAcc
    joint: ErrAcc
    obs_sum: Array
    obs_n: Array
    obs_max: Array
    kin_sum: Array
    kin_max: Array
    effort: Array
    tv: Array
    tv_smooth: Array
    tau_peak: Array
    tau_prev: Array


class Metrics(NamedTuple):
    """Finalised metrics of one run (units in the names).

    ``eps_*`` are task-space, ``e_*`` joint-space; ``t_settle_s`` is the settling
    time of the controller's own space (joint for ``smobc_joint``, task otherwise).
    ``eps_d_x_mm``/``eps_d_y_mm`` are the per-coordinate means of (71).
    """

    eps_d_mm: Array
    eps_d_x_mm: Array
    eps_d_y_mm: Array
    eps_ss_mm: Array
    eps_ss_x_mm: Array
    eps_ss_y_mm: Array
    eps_final_mm: Array
    eps_peak_mm: Array
    iae_task_mm_s: Array
    itae_task_mm_s2: Array
    t_settle_task_s: Array
    e_d_rad: Array
    e_ss_rad: Array
    e_final_rad: Array
    e_peak_rad: Array
    iae_joint_rad_s: Array
    itae_joint_rad_s2: Array
    t_settle_joint_s: Array
    t_settle_s: Array
    obs_err_mean_Nm: Array
    obs_err_max_Nm: Array
    xtilde_mean_mm: Array
    xtilde_max_mm: Array
    effort_N2m2s: Array
    tv_tau_Nm: Array
    t_out_smooth_s: Array
    tv_smooth_Nm: Array
    tau_peak_Nm: Array


class MetricInfo(NamedTuple):
    """What a metric is: its ``units`` (CF/UDUNITS spelling), ``long_name`` and whether it is
    ``differentiable`` in the parameters (usable in tuning objectives and constraints)."""

    units: str
    long_name: str
    differentiable: bool


# One entry per field of Metrics (a test checks they match), in the same order.
METRICS: dict[str, MetricInfo] = {
    "eps_d_mm": MetricInfo("mm", "whole-run mean task error |X_b - X_a|, eq. (71)", True),
    "eps_d_x_mm": MetricInfo("mm", "whole-run mean |x error|, eq. (71)", True),
    "eps_d_y_mm": MetricInfo("mm", "whole-run mean |y error|, eq. (71)", True),
    "eps_ss_mm": MetricInfo("mm", "mean task error after settling", False),
    "eps_ss_x_mm": MetricInfo("mm", "mean |x error| after settling", False),
    "eps_ss_y_mm": MetricInfo("mm", "mean |y error| after settling", False),
    "eps_final_mm": MetricInfo("mm", "final task error", True),
    "eps_peak_mm": MetricInfo("mm", "peak task error", False),
    "iae_task_mm_s": MetricInfo("mm s", "integral of the absolute task error", True),
    "itae_task_mm_s2": MetricInfo("mm s2", "integral of time times the absolute task error", True),
    "t_settle_task_s": MetricInfo("s", "task-space settling time", False),
    "e_d_rad": MetricInfo("rad", "whole-run mean joint error |q_b - q_a|", True),
    "e_ss_rad": MetricInfo("rad", "mean joint error after settling", False),
    "e_final_rad": MetricInfo("rad", "final joint error", True),
    "e_peak_rad": MetricInfo("rad", "peak joint error", False),
    "iae_joint_rad_s": MetricInfo("rad s", "integral of the absolute joint error", True),
    "itae_joint_rad_s2": MetricInfo("rad s2", "integral of time times the absolute joint error", True),
    "t_settle_joint_s": MetricInfo("s", "joint-space settling time", False),
    "t_settle_s": MetricInfo("s", "settling time in the controller's space", False),
    "obs_err_mean_Nm": MetricInfo("N m", "mean dynamics-observer error |Theta_r - Theta| after t_obs", True),
    "obs_err_max_Nm": MetricInfo("N m", "largest dynamics-observer error after t_obs", False),
    "xtilde_mean_mm": MetricInfo("mm", "mean kinematic-observer error |Xhat - X| after t_obs", True),
    "xtilde_max_mm": MetricInfo("mm", "largest kinematic-observer error after t_obs", False),
    "effort_N2m2s": MetricInfo("N2 m2 s", "control effort, integral of |tau|^2", True),
    "tv_tau_Nm": MetricInfo("N m", "total variation of the torque (chattering)", False),
    "t_out_smooth_s": MetricInfo("s", "smoothed time outside the settling band (differentiable surrogate)", True),
    "tv_smooth_Nm": MetricInfo("N m", "smoothed total variation of the torque (differentiable surrogate)", True),
    "tau_peak_Nm": MetricInfo("N m", "peak absolute torque", True),
}

DIFFERENTIABLE: tuple[str, ...] = tuple(k for k, v in METRICS.items() if v.differentiable)

# ----------------------------------------------------------------------------- metric selection

# The accumulator fields each metric's finaliser reads ("task.last_out" is a field of an ErrAcc;
# "space" stands for the controller's own space, task or joint). One entry per metric (a test
# checks them against METRICS and against the finaliser).
_READS: dict[str, tuple[str, ...]] = {
    "eps_d_mm": ("task.total",),
    "eps_d_x_mm": ("task.comp",),
    "eps_d_y_mm": ("task.comp",),
    "eps_ss_mm": ("task.total_at_out",),
    "eps_ss_x_mm": ("task.comp_at_out",),
    "eps_ss_y_mm": ("task.comp_at_out",),
    "eps_final_mm": ("task.final",),
    "eps_peak_mm": ("task.peak",),
    "iae_task_mm_s": ("task.iae",),
    "itae_task_mm_s2": ("task.itae",),
    "t_settle_task_s": ("task.last_out",),
    "e_d_rad": ("joint.total",),
    "e_ss_rad": ("joint.total_at_out",),
    "e_final_rad": ("joint.final",),
    "e_peak_rad": ("joint.peak",),
    "iae_joint_rad_s": ("joint.iae",),
    "itae_joint_rad_s2": ("joint.itae",),
    "t_settle_joint_s": ("joint.last_out",),
    "t_settle_s": ("space.last_out",),
    "obs_err_mean_Nm": ("obs_sum", "obs_n"),
    "obs_err_max_Nm": ("obs_max",),
    "xtilde_mean_mm": ("kin_sum", "obs_n"),
    "xtilde_max_mm": ("kin_max",),
    "effort_N2m2s": ("effort",),
    "tv_tau_Nm": ("tv", "tau_prev"),
    "t_out_smooth_s": ("space.t_out",),
    "tv_smooth_Nm": ("tv_smooth", "tau_prev"),
    "tau_peak_Nm": ("tau_peak",),
}
# What an error accumulator's fields are updated from, besides themselves (the band needs e0).
_ERR_NEEDS = {"total_at_out": ("total", "last_out"), "comp_at_out": ("comp", "last_out"), "last_out": ("e0",),
              "t_out": ("e0",)}


def check_selection(metrics) -> tuple[str, ...] | None:
    """``metrics`` as the canonical selection: ``None`` (all) or the names in :data:`METRICS` order.

    Raises:
      ValueError: for an empty selection, a non-string or an unknown name.
    """
    if metrics is None:
        return None
    names = (metrics,) if isinstance(metrics, str) else metrics
    try:
        names = tuple(names)
    except TypeError:
        raise ValueError(f"SimConfig.metrics: got {metrics!r}; allowed: None (all) or a list of metric names") from None
    if not names:
        raise ValueError("SimConfig.metrics: got an empty list; allowed: None (all) or one metric name or more")
    for m in names:
        if m not in METRICS:
            raise ValueError(f"SimConfig.metrics: got {m!r}; allowed: {', '.join(METRICS)}")
    return tuple(k for k in METRICS if k in names)


def accumulated(metrics: tuple[str, ...] | None, space: str) -> frozenset[str] | None:
    """The accumulator fields the metrics ``metrics`` need (``None``: all fields).

    Args:
      metrics: a selection as :func:`check_selection` returns it.
      space: ``"task"`` or ``"joint"``, the controller's space (for ``t_settle_s``, ``t_out_smooth_s``).
    """
    if metrics is None:
        return None
    fields = set()
    for m in metrics:
        for f in _READS[m]:
            group, _, name = f.rpartition(".")
            group = space if group == "space" else group
            todo = [name]
            while todo:
                leaf = todo.pop()
                fields.add(f"{group}.{leaf}" if group else leaf)
                todo += [d for d in _ERR_NEEDS.get(leaf, ()) if group and f"{group}.{d}" not in fields]
    return frozenset(fields)


def keep_fields(new: Acc, old: Acc, fields: frozenset[str] | None) -> Acc:
    """``new`` with every field outside ``fields`` left at its value in ``old``.

    Inside the scan this leaves those fields unchanged from the initial accumulator, so the
    compiler drops the arithmetic that would update them (exact for the fields kept: their
    updates read no dropped field).
    """
    if fields is None:
        return new

    def err(name):
        a, b = getattr(new, name), getattr(old, name)
        return a._replace(**{f: getattr(b, f) for f in ErrAcc._fields if f"{name}.{f}" not in fields})

    top = {f: getattr(old, f) for f in Acc._fields if f not in ("n", "task", "joint") and f not in fields}
    return new._replace(task=err("task"), joint=err("joint"), **top)


def label(name: str) -> str:
    """An axis label for metric ``name``: its long name and units, e.g. ``settling time [s]``."""
    info = METRICS.get(name)
    if info is None:
        return name
    return f"{info.long_name} [{info.units}]" if info.units else info.long_name


def _err_init(dtype) -> ErrAcc:
    z = jnp.zeros((), dtype)
    return ErrAcc(z, z, jnp.zeros(2, dtype), z, z, z, jnp.zeros((), jnp.int32), z, jnp.zeros(2, dtype), z, z)


def init(dtype) -> Acc:
    z = jnp.zeros((), dtype)
    return Acc(jnp.zeros((), jnp.int32), _err_init(dtype), _err_init(dtype), z, z, z, z, z, z, z, z, z, jnp.zeros((2, 2), dtype))


def _err_update(a: ErrAcc, err, comp, n, t, dt, abs_band, rel, temp) -> ErrAcc:
    """Fold one sample of an error signal (its norm ``err`` and components' magnitudes ``comp``)."""
    e0 = jnp.where(n == 0, err, a.e0)
    band = jnp.maximum(abs_band, rel * e0)
    total = a.total + err
    comp_t = a.comp + comp
    out = err > band
    return ErrAcc(
        e0=e0,
        total=total,
        comp=comp_t,
        iae=a.iae + err * dt,
        itae=a.itae + t * err * dt,
        peak=jnp.maximum(a.peak, err),
        last_out=jnp.where(out, n + 1, a.last_out),
        total_at_out=jnp.where(out, total, a.total_at_out),
        comp_at_out=jax.tree_util.tree_map(lambda u, w: jnp.where(out, u, w), comp_t, a.comp_at_out),
        final=err,
        t_out=a.t_out + dt * jax.nn.sigmoid((err - band) / temp),
    )


def _norm_and_abs(vec: Array):
    return jnp.sqrt(vec @ vec + jnp.finfo(vec.dtype).tiny), jnp.abs(vec)


def _sum4(x: Array) -> Array:
    """The sum of a (2, 2) array in one fixed order. ``jnp.sum`` leaves the order to XLA, which
    can change it with the batch size or the device partitioning (a last-bit difference)."""
    return (x[0, 0] + x[0, 1]) + (x[1, 0] + x[1, 1])


def update(acc: Acc, d: Diagnostics, t, dt, bands: Bands, fields: frozenset[str] | None = None) -> Acc:
    """Fold the diagnostics of one sample (time ``t``) into the accumulator.

    ``fields``: the accumulator fields to update (:func:`accumulated`), ``None`` for all.
    """
    n = acc.n
    task = _err_update(acc.task, *_norm_and_abs(d.eps[0] * 1e3), n, t, dt, bands.task_abs_mm, bands.rel, bands.smooth_mm)
    joint = _err_update(acc.joint, *_norm_and_abs(d.e[0]), n, t, dt, bands.joint_abs_rad, bands.rel, bands.smooth_rad)
    late = t >= bands.t_obs
    obs = jnp.max(jnp.sqrt(jnp.sum(d.theta_err**2, axis=-1)))
    kin = jnp.max(jnp.sqrt(jnp.sum(d.xtilde**2, axis=-1))) * 1e3
    zero = jnp.zeros_like(obs)
    diff = d.tau - acc.tau_prev
    dtau = jnp.where(n > 0, _sum4(jnp.abs(diff)), zero)
    dtau_s = jnp.where(n > 0, _sum4(jnp.sqrt(diff**2 + bands.tv_eps**2) - bands.tv_eps), zero)
    new = _fold(acc, task, joint, late, obs, kin, _sum4(d.tau**2) * dt, dtau, dtau_s, jnp.max(jnp.abs(d.tau)), d.tau)
    return keep_fields(new, acc, fields)


def _fold(acc: Acc, task, joint, late, obs, kin, effort, dtau, dtau_s, peak, tau) -> Acc:
    """The accumulator after one sample, from its per-sample quantities (both step forms)."""
    zero = jnp.zeros_like(obs)
    return Acc(
        n=acc.n + 1,
        task=task,
        joint=joint,
        obs_sum=acc.obs_sum + jnp.where(late, obs, zero),
        obs_n=acc.obs_n + jnp.where(late, 1.0, 0.0).astype(obs.dtype),
        obs_max=jnp.maximum(acc.obs_max, jnp.where(late, obs, zero)),
        kin_sum=acc.kin_sum + jnp.where(late, kin, zero),
        kin_max=jnp.maximum(acc.kin_max, jnp.where(late, kin, zero)),
        effort=acc.effort + effort,
        tv=acc.tv + dtau,
        tv_smooth=acc.tv_smooth + dtau_s,
        tau_peak=jnp.maximum(acc.tau_peak, peak),
        tau_prev=tau,
    )


# ----------------------------------------------------------------------------- component form


def init_c(dtype) -> Acc:
    """:func:`init` for the component-form step (per-coordinate sums and the previous torque as Vec2)."""
    z = jnp.zeros((), dtype)
    zv = Vec2(z, z)
    err = ErrAcc(z, z, zv, z, z, z, jnp.zeros((), jnp.int32), z, zv, z, z)
    return Acc(jnp.zeros((), jnp.int32), err, err, z, z, z, z, z, z, z, z, z, (zv, zv))


def _norm_and_abs_c(v: Vec2, dtype):
    return jnp.sqrt(v.dot(v) + jnp.finfo(dtype).tiny), v.map(jnp.abs)


def update_c(acc: Acc, d, t, dt, bands: Bands, fields: frozenset[str] | None = None) -> Acc:
    """:func:`update` for the component-form diagnostics (:class:`~smojax.engine.components.CDiag`)."""
    n = acc.n
    dtype = d.tau[0].x.dtype
    task = _err_update(acc.task, *_norm_and_abs_c(d.eps[0] * 1e3, dtype), n, t, dt, bands.task_abs_mm, bands.rel,
                       bands.smooth_mm)
    joint = _err_update(acc.joint, *_norm_and_abs_c(d.e[0], dtype), n, t, dt, bands.joint_abs_rad, bands.rel,
                        bands.smooth_rad)
    late = t >= bands.t_obs
    obs = jnp.maximum(*(jnp.sqrt(v.dot(v)) for v in d.theta_err))
    kin = jnp.maximum(*(jnp.sqrt(v.dot(v)) for v in d.xtilde)) * 1e3
    zero = jnp.zeros_like(obs)
    diff = [d.tau[i] - acc.tau_prev[i] for i in (0, 1)]
    s4 = lambda f: (f(diff[0].x) + f(diff[0].y)) + (f(diff[1].x) + f(diff[1].y))  # noqa: E731  (_sum4's order)
    dtau = jnp.where(n > 0, s4(jnp.abs), zero)
    dtau_s = jnp.where(n > 0, s4(lambda v: jnp.sqrt(v**2 + bands.tv_eps**2) - bands.tv_eps), zero)
    tau = d.tau
    sq = (tau[0].x ** 2 + tau[0].y ** 2) + (tau[1].x ** 2 + tau[1].y ** 2)
    peak = jnp.maximum(jnp.maximum(jnp.abs(tau[0].x), jnp.abs(tau[0].y)), jnp.maximum(jnp.abs(tau[1].x), jnp.abs(tau[1].y)))
    return keep_fields(_fold(acc, task, joint, late, obs, kin, sq * dt, dtau, dtau_s, peak, tau), acc, fields)


def _err_final(a: ErrAcc, n, dt):
    nf = jnp.maximum(n, 1).astype(a.total.dtype)
    settled = a.last_out < n
    t_settle = jnp.where(settled, a.last_out.astype(a.total.dtype) * dt, jnp.inf)
    n_ss = jnp.maximum(n - a.last_out, 1).astype(a.total.dtype)
    ss = jnp.where(settled, (a.total - a.total_at_out) / n_ss, jnp.nan)
    ss_comp = jnp.where(settled, (a.comp - a.comp_at_out) / n_ss, jnp.nan)
    return a.total / nf, a.comp / nf, ss, ss_comp, t_settle


def finalize(acc: Acc, dt, primary: str, metrics: tuple[str, ...] | None = None) -> Metrics:
    """Metrics from the accumulator; ``primary`` is ``"task"`` or ``"joint"``.

    ``metrics``: the selection the run accumulated (``SimConfig.metrics``); the others are NaN.
    """
    m = _finalize(acc, dt, primary)
    if metrics is None:
        return m
    return m._replace(**{k: jnp.full_like(getattr(m, k), jnp.nan) for k in METRICS if k not in metrics})


def _finalize(acc: Acc, dt, primary: str) -> Metrics:
    n = acc.n
    td, tcomp, tss, tss_comp, tt = _err_final(acc.task, n, dt)
    jd, _, jss, _, jt = _err_final(acc.joint, n, dt)
    obs_n = jnp.maximum(acc.obs_n, 1.0)
    return Metrics(
        eps_d_mm=td,
        eps_d_x_mm=tcomp[0],
        eps_d_y_mm=tcomp[1],
        eps_ss_mm=tss,
        eps_ss_x_mm=tss_comp[0],
        eps_ss_y_mm=tss_comp[1],
        eps_final_mm=acc.task.final,
        eps_peak_mm=acc.task.peak,
        iae_task_mm_s=acc.task.iae,
        itae_task_mm_s2=acc.task.itae,
        t_settle_task_s=tt,
        e_d_rad=jd,
        e_ss_rad=jss,
        e_final_rad=acc.joint.final,
        e_peak_rad=acc.joint.peak,
        iae_joint_rad_s=acc.joint.iae,
        itae_joint_rad_s2=acc.joint.itae,
        t_settle_joint_s=jt,
        t_settle_s=jt if primary == "joint" else tt,
        obs_err_mean_Nm=acc.obs_sum / obs_n,
        obs_err_max_Nm=acc.obs_max,
        xtilde_mean_mm=acc.kin_sum / obs_n,
        xtilde_max_mm=acc.kin_max,
        effort_N2m2s=acc.effort,
        tv_tau_Nm=acc.tv,
        t_out_smooth_s=acc.joint.t_out if primary == "joint" else acc.task.t_out,
        tv_smooth_Nm=acc.tv_smooth,
        tau_peak_Nm=acc.tau_peak,
    )
