"""``smojax robustness FILE --out DIR``: Monte Carlo robustness studies and their reports.

A robustness file is a sweep file whose random ``[[axes]]`` (all in one group, the
*sample* dimension) describe the uncertainty and impairment distributions, plus a
``[robustness]`` section::

    [robustness]
    n = 10000                                  # samples (overrides every random axis' n)
    controllers = ["smobc_task", "nac", "afc"] # run on the same samples
    worst = 10                                 # rows of the worst-settings table
    bins = 5                                   # quantile bins of the failure-rate table
    [region]                                   # success: settled within T, error below E
    t_max_s = 3.0
    err_metric = "eps_ss_mm"
    err_max = 0.5

The samples come from the file's seed (one stream per axis), so every controller sees
the same draws, and the sweep engine runs them (chunked, resumable, sharded). The
report numbers are computed from the stored results only, so they are bit-identical
whatever the chunk size or device count.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import math
import os
import re

import numpy as np

from smojax.studies import plan as sweepmod
from smojax.studies.files import check_number, did_you_mean, rule_error
from smojax._types import STATUS_NAMES, STATUS_OK
from smojax.controllers import controllers

ROBUSTNESS_KEYS = ("n", "controllers", "worst", "bins")
VERIFY_DEFAULT = 0.02  # share of the samples away from the boundary rechecked at dt / 2 unless told otherwise
VERIFY_MAX_FLIPS = 0.001  # samples allowed to change sides: 0.1 %, below a 10^4-sample Wilson interval's width
_Z95 = 1.959963984540054


@dataclasses.dataclass(frozen=True)
class Study:
    sweep: sweepmod.Sweep
    controllers: tuple[str, ...]
    worst: int
    bins: int
    sample_dim: str


def load(path: str, plugins: tuple[str, ...] = ()) -> Study:
    """Read and validate a robustness file (nothing is compiled).

    Raises:
      ConfigError: naming the file, key, value and rule.
    """
    found = {}

    def edit(file, data):
        """Check [robustness] and turn the file into its sweep: n samples per axis, controllers as a static axis."""
        rb = data.get("robustness")
        if not isinstance(rb, dict):
            raise rule_error(file, "robustness", rb, "a robustness file needs a [robustness] table (see sweeps/robustness_paper.toml)")
        for k in rb:
            if k not in ROBUSTNESS_KEYS:
                raise rule_error(file, f"robustness.{k}", rb[k], f"unknown key{did_you_mean(k, ROBUSTNESS_KEYS)}; allowed: {', '.join(ROBUSTNESS_KEYS)}")
        n = int(check_number(file, "robustness.n", rb.get("n", 10000), positive=True, integer=True))
        found["worst"] = int(check_number(file, "robustness.worst", rb.get("worst", 10), positive=True, integer=True))
        found["bins"] = int(check_number(file, "robustness.bins", rb.get("bins", 5), positive=True, integer=True))
        ctrls = rb.get("controllers", [data.get("config", {}).get("controller", "smobc_task")])
        if not isinstance(ctrls, list) or not ctrls:
            raise rule_error(file, "robustness.controllers", ctrls, "a non-empty list of controller names")
        for c in ctrls:
            if c not in controllers():
                raise rule_error(file, "robustness.controllers", c,
                                 f"allowed: {', '.join(controllers())}{did_you_mean(str(c), controllers())}")
        if len(set(ctrls)) != len(ctrls):
            raise rule_error(file, "robustness.controllers", ctrls, "names must be unique")
        if "region" not in data:
            raise rule_error(file, "region", None, "a robustness file needs [region] (t_max_s, err_metric, err_max): the success criterion")
        axes = data.get("axes", [])
        if not isinstance(axes, list) or not axes:
            raise rule_error(file, "axes", axes, "at least one random [[axes]] table: the sampled factors")
        groups = set()
        for i, ax in enumerate(axes):
            if not isinstance(ax, dict) or "random" not in ax:
                raise rule_error(file, f"axes[{i}]", ax.get("path") if isinstance(ax, dict) else ax,
                           "every axis of a robustness file is random (a sampled factor)")
            if "config.controller" == ax.get("path"):
                raise rule_error(file, f"axes[{i}].path", ax["path"], "list controllers in robustness.controllers")
            groups.add(ax.get("group", ax.get("name", ax.get("path"))))
        if len(groups) != 1:
            raise rule_error(file, "axes", sorted(map(str, groups)), "all sampled factors share one group (one sample dimension)")
        for ax in axes:
            if isinstance(ax.get("random"), dict):
                ax["random"]["n"] = n
        data.get("config", {}).pop("controller", None)
        axes.insert(0, {"path": "config.controller", "name": "controller", "values": list(ctrls)})
        found["controllers"], found["group"] = tuple(ctrls), next(iter(groups))
        return data

    sw = sweepmod.load(path, edit, plugins=plugins)
    return Study(sw, found["controllers"], found["worst"], found["bins"], found["group"])


# ----------------------------------------------------------------------------- statistics


def wilson(k: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (95 % by default)."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def _rank(x: np.ndarray) -> np.ndarray:
    """Average ranks (ties share their mean rank); +inf ranks last."""
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x), float)
    r[order] = np.arange(len(x), dtype=float)
    xs = x[order]
    i = 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[i]:
            j += 1
        if j > i:
            r[order[i:j + 1]] = 0.5 * (i + j)
        i = j + 1
    return r


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (NaN when either side is constant)."""
    rx, ry = _rank(np.asarray(x, float)), _rank(np.asarray(y, float))
    sx, sy = rx.std(), ry.std()
    if sx == 0 or sy == 0:
        return math.nan
    return float(np.mean((rx - rx.mean()) * (ry - ry.mean())) / (sx * sy))


def _q(v, p: float) -> float:
    """A sample quantile that never interpolates (so ``inf`` samples stay ``inf``, without warnings)."""
    return float(np.quantile(np.asarray(v, float), p, method="inverted_cdf"))


def analyse(study: Study, ds) -> dict:
    """Every number of the report, from the labelled results ``ds``."""
    region = study.sweep.spec.region
    sdim = study.sample_dim
    factors = [a.name for a in study.sweep.spec.axes if not a.static]
    out = {"n_samples": int(ds.sizes[sdim]), "seed": study.sweep.spec.seed, "controllers": {},
           "region": dataclasses.asdict(region), "factors": factors}
    succ_by = {}
    for i, c in enumerate(study.controllers):
        sub = ds.isel(controller=i)
        status = sub["status"].values
        ts = np.where(status == STATUS_OK, sub["t_settle_s"].values, np.inf)
        err = np.where(status == STATUS_OK, sub[region.err_metric].values, np.inf)
        err = np.where(np.isnan(err), np.inf, err)
        ok = (ts <= region.t_max_s) & (err <= region.err_max)
        succ_by[c] = ok
        k, n = int(ok.sum()), int(ok.size)
        lo, hi = wilson(k, n)
        fin = np.isfinite(ts)
        # worst: failures first (not ok status, then unsettled), then by settling time and error
        key = np.lexsort((-np.nan_to_num(err, posinf=1e300), -np.nan_to_num(ts, posinf=1e300), ok))
        worst = []
        for j in key[: study.worst]:
            worst.append({"sample": int(j), "status": int(status[j]), "t_settle_s": float(ts[j]),
                          region.err_metric: float(err[j]), "success": bool(ok[j]),
                          **{f: float(ds[f].values[j]) for f in factors}})
        sens = []
        fail = (~ok).astype(float)
        for f in factors:
            v = ds[f].values
            edges = np.quantile(v, np.linspace(0, 1, study.bins + 1), method="inverted_cdf")
            idx = np.clip(np.searchsorted(edges, v, side="right") - 1, 0, study.bins - 1)
            rates = [float(fail[idx == b].mean()) if np.any(idx == b) else math.nan for b in range(study.bins)]
            sens.append({"factor": f, "spearman_t_settle": spearman(v, np.where(fin, ts, np.inf)),
                         "spearman_failure": spearman(v, fail), "failure_rate_by_bin": rates,
                         "bin_edges": [float(e) for e in edges],
                         "spread": float(np.nanmax(rates) - np.nanmin(rates)) if np.isfinite(rates).any() else math.nan})
        # strongest association with failure first; where nothing fails, with the settling time
        sens.sort(key=lambda s: tuple(-abs(s[k]) if np.isfinite(s[k]) else 1.0
                                      for k in ("spearman_failure", "spearman_t_settle")))
        out["controllers"][c] = {
            "success_rate": k / n, "success_ci95": [lo, hi], "n_success": k,
            "status_counts": {name: int((status == code).sum()) for code, name in STATUS_NAMES.items()},
            "settled_fraction": float(fin.mean()),
            "t_settle_median_s": _q(ts, 0.5), "t_settle_p90_s": _q(ts, 0.9),
            f"{region.err_metric}_median": _q(err, 0.5),
            f"{region.err_metric}_p90": _q(err, 0.9),
            "worst": worst, "sensitivity": sens,
        }
    pairs = {}
    for ia, a in enumerate(study.controllers):
        for b in study.controllers[ia + 1:]:
            pairs[f"{a} vs {b}"] = {"only_" + a: int((succ_by[a] & ~succ_by[b]).sum()),
                                    "only_" + b: int((succ_by[b] & ~succ_by[a]).sum()),
                                    "both": int((succ_by[a] & succ_by[b]).sum())}
    out["paired"] = pairs
    return out


# ----------------------------------------------------------------------------- report


def _png(fig) -> bytes:
    from smojax.studies import plots

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plots.plt.close(fig)
    return buf.getvalue()


def write_report(study: Study, ds, out: str, verify: dict | None = None) -> dict:
    """Write ``summary.json``, ``report.md`` (+ PNGs) and a self-contained ``report.html``.

    ``verify``: the step-size check's report (:func:`smojax.studies.verify.run`), whose
    per-controller success rates at both steps the report states.
    """
    from smojax.studies import plots

    s = analyse(study, ds)
    if verify is not None:
        s["verify"] = {k: verify[k] for k in ("verdict", "dt", "dt_ref", "n_checked", "n_boundary", "region_flips",
                                              "status_changes", "success_by_combo")}
    region = study.sweep.spec.region
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(s, f, indent=2, allow_nan=True)
    data = {}
    for i, c in enumerate(study.controllers):
        sub = ds.isel(controller=i)
        st = sub["status"].values
        data[c] = (np.where(st == STATUS_OK, sub["t_settle_s"].values, np.inf),
                   np.where(st == STATUS_OK, sub[region.err_metric].values, np.inf))
    figs = {"distributions": plots.fig_robustness_distributions(data, region, plots.metric_label(region.err_metric))}
    top = s["controllers"][study.controllers[0]]["sensitivity"]
    figs["sensitivity"] = plots.fig_failure_by_factor(
        {c: s["controllers"][c]["sensitivity"] for c in study.controllers}, [t["factor"] for t in top[:4]])
    images = {}
    for name, fig in figs.items():
        png = _png(fig)
        with open(os.path.join(out, f"{name}.png"), "wb") as f:
            f.write(png)
        images[name] = png
    md = _markdown(study, s)
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write(md.replace("IMG:distributions", "distributions.png").replace("IMG:sensitivity", "sensitivity.png"))
    html = _html(md, images)
    with open(os.path.join(out, "report.html"), "w") as f:
        f.write(html)
    return s


def _f(x) -> str:
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float) and not math.isfinite(x):
        return "inf" if x > 0 else ("nan" if math.isnan(x) else "-inf")
    return f"{x:.4g}"


def _markdown(study: Study, s: dict) -> str:
    r = study.sweep.spec.region
    cfg = study.sweep.config
    L = [f"# Robustness report: {study.sweep.spec.name}", "",
         f"{s['n_samples']} samples (seed {s['seed']}) of {', '.join(s['factors'])}; scenario "
         f"`{study.sweep.spec.scenario}`, horizon {cfg.horizon:g} s, dt {cfg.dt:g} s, {cfg.integrator}"
         f"{', delayed/lossy link (max delay ' + format(cfg.max_delay, 'g') + ' s)' if cfg.channel else ''}"
         f"{', sensor noise/quantisation' if cfg.sensors else ''}.", "",
         f"**Success**: status ok, settled (t_settle_s <= {r.t_max_s:g} s) and {r.err_metric} <= {r.err_max:g}.", "",
         "## Controllers side by side (same samples)", "",
         f"| controller | success rate | 95 % CI (Wilson) | settled | median t_settle [s] | p90 t_settle [s] | median {r.err_metric} | p90 {r.err_metric} | diverged | nonfinite |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for c, v in s["controllers"].items():
        L.append(f"| {c} | {_f(v['success_rate'])} | [{_f(v['success_ci95'][0])}, {_f(v['success_ci95'][1])}] | "
                 f"{_f(v['settled_fraction'])} | {_f(v['t_settle_median_s'])} | {_f(v['t_settle_p90_s'])} | "
                 f"{_f(v[r.err_metric + '_median'])} | {_f(v[r.err_metric + '_p90'])} | {v['status_counts']['diverged']} | "
                 f"{v['status_counts']['nonfinite']} |")
    v = s.get("verify")
    if v:
        fine = "fine enough" if v["verdict"] == "ok" else "not fine enough (refine dt)"
        L += ["", f"**Step size**: {fine}: {v['n_checked']} samples ({v['n_boundary']} next to the success boundary) "
              f"rerun at dt = {v['dt_ref']:g} s changed the success of {v['region_flips']} and the status of "
              f"{v['status_changes']} (`verify.md`).", "",
              f"| controller | checked | success at dt = {v['dt']:g} s | success at dt = {v['dt_ref']:g} s |",
              "|---|---|---|---|"]
        for c, w in v["success_by_combo"].items():
            L.append(f"| {c} | {w['n']} | {_f(w['success_rate'])} | {_f(w['success_rate_ref'])} |")
    if s["paired"]:
        L += ["", "| pair | successes only of the first | only of the second | both |", "|---|---|---|---|"]
        for k, v in s["paired"].items():
            vals = list(v.values())
            L.append(f"| {k} | {vals[0]} | {vals[1]} | {vals[2]} |")
    L += ["", "![distributions](IMG:distributions)", "", "## What drives failure", "",
          "Spearman rank correlation of each factor with failure (1 = failed) and with the settling time, and the "
          f"failure rate in {study.bins} quantile bins of the factor (low to high); ranked by |rho(failure)|, "
          "then by |rho(t_settle)| (rho(failure) is nan when no sample, or every sample, failed).", ""]
    for c, v in s["controllers"].items():
        L += [f"### {c}", "", "| factor | rho(failure) | rho(t_settle) | failure rate by bin |", "|---|---|---|---|"]
        for t in v["sensitivity"]:
            L.append(f"| {t['factor']} | {_f(t['spearman_failure'])} | {_f(t['spearman_t_settle'])} | "
                     + ", ".join(_f(x) for x in t["failure_rate_by_bin"]) + " |")
        L.append("")
    L += ["![failure rate by factor](IMG:sensitivity)", "", "## Worst settings", "",
          f"Re-run one with `smojax robustness {study.sweep.spec.file} --out DIR --rerun SAMPLE` "
          "(writes its trajectories for every controller).", ""]
    for c, v in s["controllers"].items():
        keys = list(v["worst"][0]) if v["worst"] else []
        L += [f"### {c}", "", "| " + " | ".join(keys) + " |", "|---" * len(keys) + "|"]
        for w in v["worst"]:  # the status by name: a reader of the report has no table of codes
            L.append("| " + " | ".join(STATUS_NAMES.get(w[k], _f(w[k])) if k == "status" else _f(w[k])
                                       for k in keys) + " |")
        L.append("")
    return "\n".join(L)


def _html(md: str, images: dict) -> str:
    """A minimal Markdown-to-HTML rendering (headings, tables, images, paragraphs), images inlined."""
    import html as _h

    def inline(t):
        t = _h.escape(t)
        t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
        return re.sub(r"`(.+?)`", r"<code>\1</code>", t)

    body, table = [], []

    def flush():
        if table:
            rows = [r.strip().strip("|").split("|") for r in table if not set(r.replace("|", "").strip()) <= {"-"}]
            h = "".join(f"<th>{inline(c.strip())}</th>" for c in rows[0])
            b = "".join("<tr>" + "".join(f"<td>{inline(c.strip())}</td>" for c in r) + "</tr>" for r in rows[1:])
            body.append(f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>")
            table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush()
        if line.startswith("!["):
            name = line[line.index("(") + 1: line.index(")")].replace("IMG:", "")
            b64 = base64.b64encode(images[name]).decode()
            body.append(f'<p><img alt="{name}" src="data:image/png;base64,{b64}"></p>')
        elif line.startswith("#"):
            lvl = len(line) - len(line.lstrip("#"))
            body.append(f"<h{lvl}>{inline(line.lstrip('#').strip())}</h{lvl}>")
        elif line.strip():
            body.append(f"<p>{inline(line)}</p>")
    flush()
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:1em 0;font-size:90%}td,th{border:1px solid #bbb;padding:3px 8px}"
             "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}")
    return f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>smojax robustness</title><style>{style}</style></head><body>{''.join(body)}</body></html>"


def rerun(study: Study, sample: int, out: str) -> str:
    """Simulate one sample for every controller with trajectories; write ``rerun_SAMPLE.png``."""
    import jax

    from smojax.studies import plots
    from smojax.engine.simulate import simulate

    n = study.sweep.combo_size
    if not 0 <= sample < n:
        raise ValueError(f"--rerun: got {sample}; a sample index in [0, {n - 1}]")
    trajs = {}
    for i, c in enumerate(study.controllers):
        cfg = sweepmod.config_for(study.sweep, i).decimated()
        p = jax.tree_util.tree_map(lambda x: x[0], sweepmod.build_batch(study.sweep, np.array([i * n + sample])))
        res = simulate(p, cfg)
        trajs[c] = {"t": np.asarray(res.traj.t), "eps": np.asarray(res.traj.diag.eps), "e": np.asarray(res.traj.diag.e),
                    "status": int(res.status)}
    path = os.path.join(out, f"rerun_{sample}.png")
    plots.save(plots.fig_rerun(trajs, study.sweep.config.space, sample), path)
    return path
