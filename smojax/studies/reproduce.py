"""``smojax reproduce``: Section 4 of the paper with smojax's documented defaults.

Runs 4.1 (joint space), 4.2 (task space with the operator force), S1 and S2, and
writes Figs. 2-8 as PNG, ``table2.csv`` (one row per scenario and controller),
``table2.md`` (the same beside the paper's Table 2) and ``metrics.json``.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time

import jax
import numpy as np

from smojax.studies import plots
from smojax._types import STATUS_NAMES
from smojax.engine.scenarios import scenario
from smojax.engine.simulate import simulate

# Table 2 of the paper: |eps|_d(1), |eps|_d(2) [mm] and |t|_d [s].
PAPER_TABLE2 = {
    "SMOBC": (2.87e-3, 1.96e-3, 9.46),
    "AFC": (0.245, 0.229, 23.5),
    "NAC": (4.56e-2, 4.37e-2, 18.63),
}
TABLE_COLUMNS = (
    "scenario",
    "controller",
    "variant",
    "status",
    "eps_d_mm",
    "eps_d_x_mm",
    "eps_d_y_mm",
    "eps_ss_mm",
    "eps_ss_x_mm",
    "eps_ss_y_mm",
    "t_settle_s",
)
TABLE_CONTROLLERS = ("smobc_task", "nac", "afc", "pd")


def _traj_dict(res) -> dict:
    tr = res.traj
    d = {"t": np.asarray(tr.t)}
    for k in ("q", "qd", "xhat"):
        d[k] = np.asarray(getattr(tr.state, k))
    for k, v in tr.diag._asdict().items():
        d[k] = np.asarray(v)
    return d


def run_scenario(name: str, **overrides):
    """Simulate one scenario with a saved trajectory; returns ``(params, config, result)``."""
    p, cfg = scenario(name, save_every=overrides.pop("save_every", 1), **overrides)
    res = jax.block_until_ready(simulate(p, cfg))
    return p, cfg, res


def _row(scen: str, cfg, res) -> dict:
    m = res.metrics
    row = dict(
        scenario=scen,
        controller=cfg.ctrl.label,
        variant=cfg.variant,
        status=STATUS_NAMES[int(res.status)],
    )
    for k in TABLE_COLUMNS[4:]:
        row[k] = float(getattr(m, k))
    return row


def _fmt(x) -> str:
    if isinstance(x, str):
        return x
    if math.isnan(x):
        return "n/a"
    if math.isinf(x):
        return "not settled"
    return f"{x:.3g}"


def write_table(rows: list[dict], out: str) -> None:
    """Write ``table2.csv`` and ``table2.md`` (ours beside the paper's values)."""
    with open(os.path.join(out, "table2.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TABLE_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in TABLE_COLUMNS})
    lines = [
        "# Table 2: smojax beside the paper",
        "",
        "`eps_d` is eq. (71), the mean of |eps_a| = |X_b - X_a| over the whole run; `eps_ss` the same",
        "mean over the samples after settling; `t_settle` the time after which |eps_a| stays within",
        "the 1 mm band. The paper's `|eps|_d(1)`, `|eps|_d(2)` are read as scenarios S1, S2 (its",
        "`|t|_d` is one number for both); see docs/paper-notes.md, P14 for the other readings.",
        "NAC, AFC and P+d are smojax's reconstructions (docs/baselines.md), not the cited papers' code.",
        "",
        "| scenario | controller | status | eps_d [mm] | eps_ss [mm] | t_settle [s] | paper eps_d [mm] | paper t_d [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = PAPER_TABLE2.get(r["controller"])
        idx = {"s1": 0, "s2": 1}.get(r["scenario"])
        p_eps = _fmt(paper[idx]) if paper and idx is not None else ""
        p_t = _fmt(paper[2]) if paper else ""
        lines.append(
            f"| {r['scenario'].upper()} | {r['controller']} ({r['variant']}) | {r['status']} | {_fmt(r['eps_d_mm'])} |"
            f" {_fmt(r['eps_ss_mm'])} | {_fmt(r['t_settle_s'])} | {p_eps} | {p_t} |"
        )
    with open(os.path.join(out, "table2.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def reproduce(out: str, verbose: bool = True) -> list[dict]:
    """Run the Section 4 scenarios and write figures and tables into ``out``."""
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    log = print if verbose else (lambda *a, **k: None)
    summary = {}

    _, cfg, res = run_scenario("joint")
    tr = _traj_dict(res)
    plots.save(plots.fig_joint(tr), os.path.join(out, "fig2_joint_space.png"))
    plots.save(plots.fig_observer(tr, title="dynamics observer (4.1)"), os.path.join(out, "fig3_observer.png"))
    plots.save(plots.fig_observer(tr, t_max=0.1, title="detail, t <= 0.1 s"), os.path.join(out, "fig4_observer_detail.png"))
    plots.save(plots.fig_observer_error(tr, 1.0), os.path.join(out, "fig5_observer_error.png"))
    summary["joint"] = {k: float(v) for k, v in res.metrics._asdict().items()} | {"status": STATUS_NAMES[int(res.status)]}
    log(f"4.1 joint space: status {STATUS_NAMES[int(res.status)]}, |e| settles (1e-3 rad) at "
        f"{float(res.metrics.t_settle_joint_s):.2f} s, observer error after 1 s <= {float(res.metrics.obs_err_max_Nm):.3g} N m")

    _, cfg, res = run_scenario("task")
    tr = _traj_dict(res)
    plots.save(plots.fig_task(tr), os.path.join(out, "fig6_task_space.png"))
    plots.save(plots.fig_kinematic_observer(tr), os.path.join(out, "fig7_kinematic_observer.png"))
    summary["task"] = {k: float(v) for k, v in res.metrics._asdict().items()} | {"status": STATUS_NAMES[int(res.status)]}
    log(f"4.2 task space: status {STATUS_NAMES[int(res.status)]}, final |eps| {float(res.metrics.eps_final_mm):.3g} mm")

    rows, runs = [], {}
    for scen in ("s1", "s2"):
        for ctrl in TABLE_CONTROLLERS:
            _, cfg, res = run_scenario(scen, controller=ctrl, save_every=10)
            rows.append(_row(scen, cfg, res))
            label = rows[-1]["controller"]
            runs[(scen, label)] = _traj_dict(res)
            summary[f"{scen}/{label}"] = {k: float(v) for k, v in res.metrics._asdict().items()} | {
                "status": STATUS_NAMES[int(res.status)]}
            log(f"{scen.upper()} {label}: status {rows[-1]['status']}, eps_d {rows[-1]['eps_d_mm']:.3g} mm, "
                f"eps_ss {rows[-1]['eps_ss_mm']:.3g} mm, final {float(res.metrics.eps_final_mm):.3g} mm, "
                f"t_settle {rows[-1]['t_settle_s']:.3g} s")
    plots.save(plots.fig_scenarios(runs), os.path.join(out, "fig8_scenarios.png"))
    plots.save(plots.fig_scenarios(runs, log=True), os.path.join(out, "fig8_scenarios_log.png"))
    write_table(rows, out)
    with open(os.path.join(out, "metrics.json"), "w") as f:
        json.dump(summary, f, indent=2, allow_nan=True)
    log(f"wrote {out} in {time.perf_counter() - t0:.1f} s")
    return rows
