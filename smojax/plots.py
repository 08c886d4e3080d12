"""Figures (matplotlib only). Functions take plain numpy arrays / dicts; no physics runs here.

Each ``fig_*`` function returns a ``matplotlib.figure.Figure``; :func:`save` writes it.
Trajectory dicts hold numpy arrays keyed like :class:`~smojax.simulate.Trajectory`:
``t`` (T,), ``q``, ``qd``, ``x``, ``xhat``, ``tau``, ``theta_r``, ``theta_err``, ``e``,
``eps``, ``xtilde``, ``f_ext`` (T, 2, 2).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROBOTS = ("local", "remote")
COLORS = ("tab:blue", "tab:red")


def save(fig, path, dpi: int = 110) -> None:
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)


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
            ax[0, j].plot(t, tr["q"][:, r, j], color=COLORS[r], label=f"{ROBOTS[r]} $q_{{{j + 1}}}$")
        ax[0, j].set_ylabel(f"joint {j + 1} [rad]")
        ax[0, j].set_title(f"({'ab'[j]}) joint {j + 1} position")
        ax[0, j].legend()
    for j in range(2):
        ax[1, 0].plot(t, tr["e"][:, 0, j], label=f"$e_{{a,{j + 1}}}$")
    ax[1, 0].set_ylabel("$e_a = q_b - q_a$ [rad]")
    ax[1, 0].set_title("(c) position errors")
    ax[1, 0].legend()
    for r in range(2):
        for j in range(2):
            ax[1, 1].plot(t, tr["qd"][:, r, j], color=COLORS[r], ls=("-", "--")[j], label=f"{ROBOTS[r]} $\\dot q_{{{j + 1}}}$")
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
            a.plot(t[sel], theta[sel, r, j], color="k", lw=2, label=r"$\Theta$")
            a.plot(t[sel], tr["theta_r"][sel, r, j], color=COLORS[r], ls="--", label=r"$\Theta_r$")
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
        ax.plot(t[sel], tr["theta_err"][sel, 0, j], label=f"joint {j + 1}")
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
            ax[c].plot(t, tr["x"][:, r, c], color=COLORS[r], label=ROBOTS[r])
        ax[c].set_ylabel(f"{name} [m]")
        ax[c].set_title(f"({'ab'[c]}) position on {name}-axis")
        ax[c].legend()
    for c in range(2):
        ax[2].plot(t, tr["eps"][:, 0, c] * 1e3, label=f"$\\varepsilon_{{a,{'xy'[c]}}}$")
    ax[2].set_ylabel(r"$\varepsilon_a = X_b - X_a$ [mm]")
    ax[2].set_title("(c) position errors")
    ax[2].legend()
    late = t >= t_zoom
    for c in range(2):
        ax[3].plot(t[late], tr["eps"][late, 0, c] * 1e3, label=f"$\\varepsilon_{{a,{'xy'[c]}}}$")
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
                a.plot(t[sel], tr["xtilde"][sel, r, c] * 1e3, color=COLORS[r], ls=("-", "--")[c],
                       label=f"{ROBOTS[r]} {'xy'[c]}")
        a.set_title(title)
        a.set_xlabel("t [s]")
        a.set_ylabel(r"$\tilde X$ [mm]")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_scenarios(runs: dict) -> plt.Figure:
    """Fig. 8: position errors per controller (columns) and scenario (rows).

    Args:
      runs: ``{(scenario, controller): trajectory dict}``.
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
            for k in range(2):
                a.plot(tr["t"], tr["eps"][:, 0, k] * 1e3, label=f"$\\varepsilon_{{{'xy'[k]}}}$")
            a.set_title(f"{c}, {s.upper()}")
            a.set_xlabel("t [s]")
            a.set_ylabel("position error [mm]")
            a.legend()
    fig.tight_layout()
    return fig
