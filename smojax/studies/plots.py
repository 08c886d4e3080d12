"""Figures (matplotlib only). Functions take plain numpy arrays / dicts; no physics runs here.

Each ``fig_*`` function returns a ``matplotlib.figure.Figure``; :func:`save` writes it.
Importing this module does not choose a backend (notebooks keep theirs); the CLI selects
the non-interactive Agg backend before drawing.
Trajectory dicts hold numpy arrays keyed like :class:`~smojax.simulate.Trajectory`:
``t`` (T,), ``q``, ``qd``, ``x``, ``xhat``, ``tau``, ``theta_r``, ``theta_err``, ``e``,
``eps``, ``xtilde``, ``f_ext`` (T, 2, 2).
"""

from __future__ import annotations

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patheffects

from smojax._types import STATUS_OK
from smojax.engine.metrics import label

ROBOTS = ("local", "remote")
COLORS = ("tab:blue", "tab:red")


def save(fig, path, dpi: int = 110) -> None:
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)


# withTickedStroke's ticks at +135 degrees point to the side of a contour line where the field is
# higher (contour lines keep the higher values on one side): for the region's fraction, inside.
_TICKS_INSIDE = 135

MAX_POINTS = 4000  # per trajectory line; an axes here is at most ~1000 pixels wide


def envelope(t, y, max_points: int | None = None):
    """The points of a long line that its picture needs: per bucket of samples, the smallest
    and the largest value in time order (so a chattering signal keeps its band), plus both ends.

    Args:
      t: times, shape (T,).
      y: values, shape (T,); NaN stays NaN (a gap).
      max_points: lines with at most this many samples are returned as they are (default
        :data:`MAX_POINTS`).

    Returns:
      ``(t, y)`` with at most ``max_points + 2`` samples, a subsequence of the input.
    """
    t, y = np.asarray(t), np.asarray(y)
    n = len(t)
    max_points = MAX_POINTS if max_points is None else max_points
    if n <= max_points:
        return t, y
    buckets = max(1, max_points // 2)
    width = -(-n // buckets)
    pad = buckets * width - n
    lo = np.concatenate([np.where(np.isnan(y), np.inf, y), np.full(pad, np.inf)]).reshape(buckets, width)
    hi = np.concatenate([np.where(np.isnan(y), -np.inf, y), np.full(pad, -np.inf)]).reshape(buckets, width)
    start = np.arange(buckets) * width
    a, b = start + lo.argmin(axis=1), start + hi.argmax(axis=1)
    idx = np.concatenate([[0], np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1).ravel(), [n - 1]])
    idx = idx[idx < n]  # never a padding place: a bucket's first sample wins every tie
    return t[idx], y[idx]


def _line(plot, t, y, *args, **kwargs):
    """``plot(t, y, ...)`` (an axes' ``plot`` or ``semilogy``) with the line's :func:`envelope`."""
    return plot(*envelope(t, y), *args, **kwargs)


def _shade_force(ax, tr):
    if "f_ext" not in tr:
        return
    on = np.linalg.norm(tr["f_ext"][:, 0], axis=-1) > 0
    if not on.any():
        return
    t = tr["t"]
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.9", zorder=0)


def fig_joint(tr) -> plt.Figure:
    """Fig. 2: joint positions, position errors and velocities (joint space)."""
    fig, ax = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    t = tr["t"]
    for j in range(2):
        for r in range(2):
            _line(ax[0, j].plot, t, tr["q"][:, r, j], color=COLORS[r], label=f"{ROBOTS[r]} $q_{{{j + 1}}}$")
        ax[0, j].set_ylabel(f"joint {j + 1} [rad]")
        ax[0, j].set_title(f"({'ab'[j]}) joint {j + 1} position")
        ax[0, j].legend()
    for j in range(2):
        _line(ax[1, 0].plot, t, tr["e"][:, 0, j], label=f"$e_{{a,{j + 1}}}$")
    ax[1, 0].set_ylabel("$e_a = q_b - q_a$ [rad]")
    ax[1, 0].set_title("(c) position errors")
    ax[1, 0].legend()
    for r in range(2):
        for j in range(2):
            _line(ax[1, 1].plot, t, tr["qd"][:, r, j], color=COLORS[r], ls=("-", "--")[j], label=f"{ROBOTS[r]} $\\dot q_{{{j + 1}}}$")
    ax[1, 1].set_ylabel("velocity [rad/s]")
    ax[1, 1].set_title("(d) velocities")
    ax[1, 1].legend(fontsize=8)
    for a in ax[1]:
        a.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def fig_observer(tr, t_max: float | None = None, title: str = "") -> plt.Figure:
    """Figs. 3-4: lumped unknown torque Theta and its estimate Theta_r per robot and joint."""
    t = tr["t"]
    sel = slice(None) if t_max is None else t <= t_max
    theta = tr["theta_r"] - tr["theta_err"]
    fig, ax = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for r in range(2):
        for j in range(2):
            a = ax[r, j]
            _line(a.plot, t[sel], theta[sel, r, j], color="k", lw=2, label=r"$\Theta$")
            _line(a.plot, t[sel], tr["theta_r"][sel, r, j], color=COLORS[r], ls="--", label=r"$\Theta_r$")
            a.set_title(f"{ROBOTS[r]}, joint {j + 1}")
            a.set_ylabel("[N m]")
            a.legend()
    for a in ax[1]:
        a.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_observer_error(tr, t_min: float = 1.0) -> plt.Figure:
    """Fig. 5: steady observer estimation error Theta_e,a = Theta_r,a - Theta_a for t >= t_min."""
    t = tr["t"]
    sel = t >= t_min
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for j in range(2):
        _line(ax.plot, t[sel], tr["theta_err"][sel, 0, j], label=f"joint {j + 1}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$\Theta_{e,a}$ [N m]")
    ax.set_title(f"local observer estimation error, t >= {t_min:g} s")
    ax.legend()
    fig.tight_layout()
    return fig


def fig_task(tr, t_zoom: float = 3.0) -> plt.Figure:
    """Fig. 6: task-space positions and errors under the operator force (shaded)."""
    t = tr["t"]
    fig, ax = plt.subplots(1, 4, figsize=(18, 4))
    for c, name in enumerate("XY"):
        for r in range(2):
            _line(ax[c].plot, t, tr["x"][:, r, c], color=COLORS[r], label=ROBOTS[r])
        ax[c].set_ylabel(f"{name} [m]")
        ax[c].set_title(f"({'ab'[c]}) position on {name}-axis")
        ax[c].legend()
    for c in range(2):
        _line(ax[2].plot, t, tr["eps"][:, 0, c] * 1e3, label=f"$\\varepsilon_{{a,{'xy'[c]}}}$")
    ax[2].set_ylabel(r"$\varepsilon_a = X_b - X_a$ [mm]")
    ax[2].set_title("(c) position errors")
    ax[2].legend()
    late = t >= t_zoom
    for c in range(2):
        _line(ax[3].plot, t[late], tr["eps"][late, 0, c] * 1e3, label=f"$\\varepsilon_{{a,{'xy'[c]}}}$")
    ax[3].set_ylabel(r"$\varepsilon_a$ [mm]")
    ax[3].set_title(f"(d) position errors, t >= {t_zoom:g} s")
    for a in ax:
        a.set_xlabel("t [s]")
        _shade_force(a, tr)
    fig.tight_layout()
    return fig


def fig_kinematic_observer(tr, t_detail: float = 0.5, t_steady: float = 5.0) -> plt.Figure:
    """Fig. 7: kinematic-observer errors Xtilde (whole run, detail, steady state), in mm."""
    t = tr["t"]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for a, sel, title in (
        (ax[0], slice(None), "(a) estimation errors"),
        (ax[1], t <= t_detail, f"(b) detail, t <= {t_detail:g} s"),
        (ax[2], t >= t_steady, f"(c) steady state, t >= {t_steady:g} s"),
    ):
        for r in range(2):
            for c in range(2):
                _line(a.plot, t[sel], tr["xtilde"][sel, r, c] * 1e3, color=COLORS[r], ls=("-", "--")[c],
                       label=f"{ROBOTS[r]} {'xy'[c]}")
        a.set_title(title)
        a.set_xlabel("t [s]")
        a.set_ylabel(r"$\tilde X$ [mm]")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_scenarios(runs: dict, log: bool = False, band_mm: float = 1.0) -> plt.Figure:
    """Fig. 8: position errors per controller (columns) and scenario (rows).

    Args:
      runs: ``{(scenario, controller): trajectory dict}``.
      log: plot ``|eps_a|`` on a log scale (with the settling band) instead of its components.
    """
    scenarios = sorted({k[0] for k in runs})
    controllers = list(dict.fromkeys(k[1] for k in runs))
    fig, ax = plt.subplots(len(scenarios), len(controllers), figsize=(4.5 * len(controllers), 3.2 * len(scenarios)),
                           squeeze=False)
    for i, s in enumerate(scenarios):
        for j, c in enumerate(controllers):
            a = ax[i, j]
            tr = runs.get((s, c))
            if tr is None:
                a.set_visible(False)
                continue
            if log:
                _line(a.semilogy, tr["t"], np.linalg.norm(tr["eps"][:, 0], axis=-1) * 1e3, label=r"$|\varepsilon_a|$")
                a.axhline(band_mm, color="0.5", ls="--", label=f"{band_mm:g} mm band")
                a.set_ylim(1e-5, 2e3)
            else:
                for k in range(2):
                    _line(a.plot, tr["t"], tr["eps"][:, 0, k] * 1e3, label=f"$\\varepsilon_{{{'xy'[k]}}}$")
            a.set_title(f"{c}, {s.upper()}")
            a.set_xlabel("t [s]")
            a.set_ylabel("position error [mm]")
            a.legend()
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- region maps

_REDUCE = {"min": np.nanmin, "max": np.nanmax, "median": np.nanmedian, "mean": np.nanmean}


def metric_label(name: str) -> str:
    """Axis label of a metric from its declared long name and units (:data:`smojax.METRICS`)."""
    return label(name)


def _axis_coord(ds, dim):
    """The values along ``dim`` (its first axis coordinate) and whether it is log-spaced."""
    along = [(name, c) for name, c in ds.coords.items() if c.dims == (dim,) and name != "time"]
    if not along:
        return dim, np.arange(ds.sizes[dim], dtype=float), False, None
    name, c = along[0]
    v = np.asarray(c.values)
    if not np.issubdtype(v.dtype, np.number):  # categorical: label with every zipped coordinate
        labels = ["/".join(str(np.asarray(cc.values)[i]) for _, cc in along) for i in range(len(v))]
        return (dim if len(along) > 1 else name), np.arange(len(v), dtype=float), False, labels
    return name, v.astype(float), bool(int(c.attrs.get("log", 0))), None


def _reduce_to(arr: np.ndarray, dims: list, keep: list, how: str):
    axes = tuple(i for i, d in enumerate(dims) if d not in keep)
    if axes:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            arr = _REDUCE[how](arr, axis=axes)
    order = [d for d in dims if d in keep]
    return np.transpose(arr, [order.index(k) for k in keep])


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    if len(v) == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    w = np.log(v) if log else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if log else e


def fig_region(ds, metric: str, x: str | None = None, y: str | None = None, reduce: str = "median",
               region: dict | None = None, title: str = "", flipped: np.ndarray | None = None) -> plt.Figure:
    """Heatmap of ``metric`` over two swept dimensions; others reduced by ``reduce``.

    Non-ok settings are excluded; cells where none is ok are drawn grey with an ``x``;
    cells that never settle (``inf``) are drawn dark with a dot. With ``region``
    (``t_max_s``, ``err_metric``, ``err_max``) the contour of "settles within
    ``t_max_s`` with error below ``err_max``" (in at least half of the reduced
    settings) is drawn in red, with ticks on its inner side; where the map holds no boundary,
    the legend says how many of its cells lie inside. ``flipped`` (bool, the shape of
    ``ds["status"]``) marks the cells holding a setting whose success changed under the
    step-size check (an orange ring).
    """
    dims = list(ds[metric].dims)
    if not dims:
        raise ValueError("fig_region: the sweep has no swept dimension")
    x = x or dims[0]
    y = y or (dims[1] if len(dims) > 1 else None)
    ok = np.asarray(ds["status"].values) == STATUS_OK
    val = np.where(ok, np.asarray(ds[metric].values, dtype=float), np.nan)
    keep = [x] + ([y] if y else [])
    settle = np.asarray(ds["t_settle_s"].values, dtype=float) if "t_settle_s" in ds else val
    never = _reduce_to(np.where(ok, np.isinf(settle), np.nan).astype(float), dims, keep, "mean")
    finite = np.where(np.isinf(val), np.nan, val)
    z = _reduce_to(finite, dims, keep, reduce)
    anyok = _reduce_to(ok.astype(float), dims, keep, "max") > 0
    xname, xv, xlog, xlab = _axis_coord(ds, x)
    fig, ax = plt.subplots(figsize=(6.8, 5.2))
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.75")
    if y is None:
        ax.plot(xv, z, "o-")
        ax.set_ylabel(metric_label(metric))
        bad = ~anyok
        ax.plot(xv[bad], np.zeros(bad.sum()), "kx", label="no ok setting")
    else:
        yname, yv, ylog, ylab = _axis_coord(ds, y)
        zz = np.ma.masked_invalid(z.T)
        positive = np.nanmin(z) > 0 if np.isfinite(z).any() else False
        span = np.nanmax(z) / np.nanmin(z) if positive else 0
        norm = matplotlib.colors.LogNorm() if positive and span > 100 else None
        m = ax.pcolormesh(_edges(xv, xlog), _edges(yv, ylog), zz, cmap=cmap, norm=norm, shading="flat")
        cb = fig.colorbar(m, ax=ax)
        cb.set_label(f"{metric_label(metric)} ({reduce} over other axes)" if len(dims) > 2 else metric_label(metric))
        XX, YY = np.meshgrid(xv, yv, indexing="ij")
        nok = ~anyok
        if nok.any():
            ax.plot(XX[nok], YY[nok], "kx", ms=7, label="no ok setting (nonfinite/diverged)")
        nev = (never > 0.5) & anyok
        if nev.any():
            ax.plot(XX[nev], YY[nev], "k.", ms=6, label="does not settle")
        if flipped is not None and np.any(flipped):
            fl = _reduce_to(np.asarray(flipped, float), dims, keep, "max") > 0
            ax.plot(XX[fl], YY[fl], "o", mfc="none", mec="orange", mew=2, ms=11,
                    label="success changes at dt / refine (--verify)")
        if region and region.get("err_metric") in ds and "t_settle_s" in ds:
            t = np.where(ok, np.asarray(ds["t_settle_s"].values, dtype=float), np.inf)
            err = np.where(ok, np.asarray(ds[region["err_metric"]].values, dtype=float), np.inf)
            good = ((t <= region["t_max_s"]) & (err <= region["err_max"])).astype(float)
            frac = _reduce_to(good, dims, keep, "mean")
            rule = f"settles < {region['t_max_s']:g} s, {region['err_metric']} < {region['err_max']:g}"
            if 0 < frac.max() and frac.min() < 1 and min(frac.shape) > 1:
                ticks = [patheffects.withTickedStroke(angle=_TICKS_INSIDE, spacing=7, length=0.7)]
                cs = ax.contour(xv, yv, frac.T, levels=[0.5], colors="red", linewidths=2)
                cs.set(path_effects=ticks, label="")
                ax.plot([], [], color="red", lw=2, path_effects=ticks, label=f"region (ticks inside): {rule}")
            else:  # no boundary to draw (one side only, or a single row): say how much lies inside
                k, n = int((frac >= 0.5).sum()), frac.size
                where = "every cell" if k == n else "no cell" if k == 0 else f"{k} of {n} cells"
                ax.plot([], [], color="red", lw=2, ls=":", label=f"region: {rule} ({where} of this map)")
        ax.set_ylabel(yname)
        if ylog:
            ax.set_yscale("log")
        if ylab:
            ax.set_yticks(yv, ylab)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    ax.set_xlabel(xname)
    if xlog:
        ax.set_xscale("log")
    if xlab:
        ax.set_xticks(xv, xlab)
    n_bad = int((~ok).sum())
    ax.set_title(title or f"{metric_label(metric)}\n{ok.sum()} ok, {n_bad} not ok of {ok.size} settings")
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- tuning


def fig_loss_history(history: np.ndarray, best: int = 0) -> plt.Figure:
    """Objective per optimiser step, one line per restart (``history`` (steps + 1, R))."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    steps = np.arange(history.shape[0])
    for r in range(history.shape[1]):
        ax.plot(steps, history[:, r], lw=2.0 if r == best else 1.0, alpha=1.0 if r == best else 0.6,
                label=f"restart {r}" + (" (best)" if r == best else ""))
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("objective (training samples)")
    if np.all(history[np.isfinite(history)] > 0) and np.nanmax(history) / max(np.nanmin(history), 1e-300) > 20:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_before_after(before: dict, after: dict, space: str = "joint") -> plt.Figure:
    """Error norm and torques of one held-out sample before and after tuning.

    ``before``/``after``: dicts with ``t`` (T,), ``e`` and ``eps`` (T, 2, 2), ``tau`` (T, 2, 2).
    """
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for tr, name, style in ((before, "start", "--"), (after, "tuned", "-")):
        if space == "joint":
            err, unit = np.linalg.norm(tr["e"][:, 0], axis=-1), "|e_a| [rad]"
        else:
            err, unit = 1e3 * np.linalg.norm(tr["eps"][:, 0], axis=-1), "|eps_a| [mm]"
        _line(ax[0].semilogy, tr["t"], np.maximum(err, 1e-12), style, label=name)
        for i, c in enumerate(COLORS):
            _line(ax[1].plot, tr["t"], tr["tau"][:, i, 0], style, color=c, lw=1,
                       label=f"{name}: {ROBOTS[i]} joint 1")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel(unit)
    ax[0].set_title("tracking error, first held-out sample")
    ax[0].grid(alpha=0.3, which="both")
    ax[0].legend()
    ax[1].set_xlabel("t [s]")
    ax[1].set_ylabel("tau, joint 1 [N m]")
    ax[1].set_title("control torque")
    ax[1].grid(alpha=0.3)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------- robustness


def _ecdf(ax, v, label):
    v = np.sort(np.asarray(v, float))
    fin = np.isfinite(v)
    y = np.arange(1, len(v) + 1) / max(len(v), 1)
    ax.step(v[fin], y[fin], where="post", label=f"{label} ({100 * fin.mean():.0f}% finite)")


def fig_robustness_distributions(data: dict, region, err_label: str) -> plt.Figure:
    """ECDFs and histograms of settling time and error per controller.

    ``data``: ``{controller: (t_settle_s (N,), err (N,))}`` with ``inf`` for unsettled/failed.
    ``region``: success thresholds (``t_max_s``, ``err_max``), drawn as lines.
    """
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    for c, (ts, err) in data.items():
        _ecdf(ax[0, 0], ts, c)
        _ecdf(ax[0, 1], err, c)
        for k, v in ((0, ts), (1, err)):
            v = np.asarray(v, float)
            v = v[np.isfinite(v) & (v > 0)]
            if v.size:
                bins = np.geomspace(v.min(), v.max() * 1.0001, 40) if v.max() / v.min() > 20 else 40
                ax[1, k].hist(v, bins=bins, histtype="step", lw=1.5, label=c)
                if not np.isscalar(bins):
                    ax[1, k].set_xscale("log")
    for k, (thr, lab) in enumerate(((region.t_max_s, "settling time [s]"), (region.err_max, err_label))):
        for r in (0, 1):
            ax[r, k].axvline(thr, color="k", ls="--", lw=1, label="success threshold" if r == 0 else None)
            ax[r, k].set_xlabel(lab)
            ax[r, k].grid(alpha=0.3)
        ax[0, k].set_ylabel("fraction of samples (ECDF)")
        ax[1, k].set_ylabel("samples")
        ax[0, k].legend(fontsize=8)
    if any(np.isfinite(np.asarray(e, float)).any() and np.nanmax(np.where(np.isfinite(e), e, np.nan)) /
           max(np.nanmin(np.where(np.isfinite(e) & (np.asarray(e) > 0), e, np.nan)), 1e-300) > 20 for _, e in data.values()):
        ax[0, 1].set_xscale("log")
    if ax[1, 0].get_legend_handles_labels()[0]:
        ax[1, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_failure_by_factor(sens: dict, factors: list[str]) -> plt.Figure:
    """Failure rate in quantile bins of each factor (one panel per factor, one line per controller).

    ``sens``: ``{controller: [ {factor, failure_rate_by_bin, bin_edges}, ...]}``.
    """
    n = max(1, len(factors))
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.4), squeeze=False)
    for ax, f in zip(axes[0], factors):
        for c, rows in sens.items():
            row = next(r for r in rows if r["factor"] == f)
            e = np.asarray(row["bin_edges"])
            mid = 0.5 * (e[:-1] + e[1:])
            ax.plot(mid, row["failure_rate_by_bin"], "o-", label=c)
        ax.set_xlabel(f)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("failure rate [-]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_rerun(trajs: dict, space: str, sample: int) -> plt.Figure:
    """Error norm of one re-run sample for each controller."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for c, tr in trajs.items():
        if space == "joint":
            err, unit = np.linalg.norm(tr["e"][:, 0], axis=-1), "|e_a| [rad]"
        else:
            err, unit = 1e3 * np.linalg.norm(tr["eps"][:, 0], axis=-1), "|eps_a| [mm]"
        _line(ax.semilogy, tr["t"], np.maximum(err, 1e-12), label=f"{c} (status {tr['status']})")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(unit)
    ax.set_title(f"sample {sample}")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    return fig
