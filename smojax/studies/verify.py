"""Step-size certificates: rerun a stratified sample of a finished sweep at a refined step.

A region map or a success rate is only as good as the time step behind it. After a run,
``verify`` takes every setting next to the region's boundary plus a seeded random share of
the rest, reruns them with ``dt / refine`` (and optionally another integrator), and compares:

* per kept metric, the relative change ``|m_ref - m| / max(|m_ref|, |m|)`` (0 when both
  are equal, including both infinite or both NaN; 1 when only one is finite), its maximum
  and median over the checked settings that are ok at both steps;
* ``status_changes``: settings ok at one step and not at the other;
* ``region_flips``: settings whose success (status ok, ``t_settle_s <= t_max_s``,
  ``err_metric <= err_max``) differs between the steps.

The verdict is ``"ok"`` when no setting flips (a robustness study allows ``max_flips``, by
default 0.1 % of its samples, below its confidence intervals' resolution) and the median change
of every judged metric is below ``tolerance`` (default :data:`TOLERANCE`, 5 %), else ``"refine"``. Judged are the
metrics the map is drawn from, the region's settling time and error (without a region:
every kept metric except :data:`STEP_DEPENDENT`); ``[verify] metrics`` names them explicitly.
Every kept metric's change is reported. Residual-chattering metrics (final errors, observer
errors, the torque's total variation) scale with dt in a discretised sliding mode, so their
relative change under dt / 2 stays of order one however small dt is: judging them would
never certify any step. A setting is *next to the
boundary* when a neighbour along a grid dimension (values, linspace, logspace axes; not the
static ``config.*`` axes such as the controller) has the other success value, or when its settling time or error lies within :data:`MARGIN` (relative)
of its threshold; random dimensions have no neighbours, so the margin finds them there.

The main results are never touched: the sample's results go to ``DIR/verify.json``,
``DIR/verify.md`` and ``DIR/verify.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from smojax._types import STATUS_OK
from smojax.engine.params import INTEGRATORS
from smojax.studies.chunks import write_json_atomic, write_npz_atomic
from smojax.studies.files import check_number, did_you_mean, rule_error
from smojax.studies.plan import Sweep, config_for

VERIFY_KEYS = ("fraction", "refine", "integrator", "tolerance", "metrics", "max_flips")
# Metrics that measure the discretisation itself (the total variation of a chattering torque
# grows as dt shrinks): reported, never judged unless a file names them in [verify] metrics.
STEP_DEPENDENT = ("tv_tau_Nm", "tv_smooth_Nm")
TOLERANCE = 0.05
MARGIN = 0.05
JSON, MARKDOWN, ARRAYS = "verify.json", "verify.md", "verify.npz"


@dataclasses.dataclass(frozen=True)
class VerifySpec:
    """What to check: ``fraction`` of the settings away from the boundary (all next to it are
    checked), the step divisor ``refine``, the reference ``integrator`` (``None``: the run's),
    the median-change ``tolerance``, the sampling ``seed`` and the ``metrics`` the verdict
    judges (``None``: the region's and every kept metric but :data:`STEP_DEPENDENT`)."""

    fraction: float
    refine: int = 2
    integrator: str | None = None
    tolerance: float = TOLERANCE
    seed: int = 0
    metrics: tuple[str, ...] | None = None
    max_flips: float = 0.0


def parse_verify(file: str, tab, seed: int, fraction: float | None = None, max_flips: float = 0.0) -> VerifySpec | None:
    """The ``[verify]`` table of a file, with ``fraction`` (``--verify``) overriding its own.

    Returns ``None`` when there is nothing to check (no table and no ``fraction``, or 0).

    Raises:
      ConfigError: naming the file, key, value and rule.
    """
    tab = {} if tab is None else tab
    if not isinstance(tab, dict):
        raise rule_error(file, "verify", tab, "a table with fraction, refine, integrator, tolerance")
    for k in tab:
        if k not in VERIFY_KEYS:
            raise rule_error(file, f"verify.{k}", tab[k],
                             f"unknown key{did_you_mean(k, VERIFY_KEYS)}; allowed: {', '.join(VERIFY_KEYS)}")
    key = "--verify" if fraction is not None else "verify.fraction"
    frac = fraction if fraction is not None else tab.get("fraction")
    if frac is None:
        return None
    frac = float(check_number(file, key, frac))
    if not 0 <= frac <= 1:
        raise rule_error(file, key, frac, "a fraction in [0, 1] of the settings away from the region's boundary")
    if frac == 0:
        return None
    refine = int(check_number(file, "verify.refine", tab.get("refine", 2), positive=True, integer=True))
    if refine < 2:
        raise rule_error(file, "verify.refine", refine, "the dt divisor, an integer >= 2")
    integ = tab.get("integrator")
    if integ is not None and integ not in INTEGRATORS:
        raise rule_error(file, "verify.integrator", integ,
                         f"allowed: {', '.join(INTEGRATORS)}{did_you_mean(str(integ), INTEGRATORS)}")
    tol = float(check_number(file, "verify.tolerance", tab.get("tolerance", TOLERANCE), positive=True))
    judged = tab.get("metrics")
    if judged is not None:
        from smojax.engine.metrics import METRICS

        if not isinstance(judged, list) or not judged:
            raise rule_error(file, "verify.metrics", judged, "a non-empty list of metric names")
        for m in judged:
            if m not in METRICS:
                raise rule_error(file, "verify.metrics", m, f"unknown metric{did_you_mean(str(m), METRICS)}")
        judged = tuple(judged)
    flips = float(check_number(file, "verify.max_flips", tab.get("max_flips", max_flips)))
    if not 0 <= flips < 1:
        raise rule_error(file, "verify.max_flips", flips, "a share of the settings in [0, 1)")
    return VerifySpec(frac, refine, integ, tol, int(seed), judged, flips)


def success(status, t_settle, err, region) -> np.ndarray:
    """The region's success per setting: ok, settled within ``t_max_s``, error within ``err_max``."""
    with np.errstate(invalid="ignore"):
        return (np.asarray(status) == STATUS_OK) & (np.asarray(t_settle) <= region.t_max_s) & (
            np.asarray(err) <= region.err_max)


def _flat(ds, name) -> np.ndarray:
    return np.asarray(ds[name].values).reshape(-1)


def boundary(sw: Sweep, ds) -> np.ndarray:
    """Boolean (N,): settings next to the region's boundary (none without a region)."""
    region = sw.spec.region
    n = sw.size
    if region is None or "t_settle_s" not in ds or region.err_metric not in ds:
        return np.zeros(n, bool)
    t, err = _flat(ds, "t_settle_s"), _flat(ds, region.err_metric)
    good = success(_flat(ds, "status"), t, err, region)
    near = np.zeros(n, bool)
    with np.errstate(invalid="ignore"):
        near |= np.isfinite(t) & (np.abs(t - region.t_max_s) <= MARGIN * region.t_max_s)
        near |= np.isfinite(err) & (np.abs(err - region.err_max) <= MARGIN * region.err_max)
    shape = sw.spec.shape or (1,)
    g = good.reshape(shape)
    edge = np.zeros(shape, bool)
    kinds = {a.group: ("static" if a.static else a.kind) for a in sw.spec.axes}
    for d, (group, length) in enumerate(sw.spec.groups):
        # random draws have no neighbours; static axes (controllers, variants) are not a continuum
        if kinds.get(group) in ("random", "static") or length < 2:
            continue
        lo = [slice(None)] * len(shape)
        hi = [slice(None)] * len(shape)
        lo[d], hi[d] = slice(0, -1), slice(1, None)
        differ = g[tuple(lo)] != g[tuple(hi)]
        edge[tuple(lo)] |= differ
        edge[tuple(hi)] |= differ
    return near | edge.reshape(-1)


def sample(sw: Sweep, ds, spec: VerifySpec) -> tuple[np.ndarray, np.ndarray]:
    """The settings to check (sorted) and which of them are next to the boundary.

    Every boundary setting, plus ``round(fraction * rest)`` of the others drawn without
    replacement from a generator seeded by ``(seed, 'verify')``: the same seed gives the
    same sample.
    """
    edge = boundary(sw, ds)
    rest = np.flatnonzero(~edge)
    k = min(rest.size, max(1, int(round(spec.fraction * rest.size))))  # at least one setting is checked
    rng = np.random.default_rng([spec.seed, 0x766572])  # explicit stream: (seed, "ver")
    pick = rng.choice(rest, size=k, replace=False) if k else np.zeros(0, int)
    rows = np.sort(np.concatenate([np.flatnonzero(edge), pick])).astype(np.int64)
    return rows, edge[rows]


def default_judged(keep: tuple[str, ...], region) -> list[str]:
    """The metrics the verdict judges unless ``[verify] metrics`` names them: the region's two
    (what the map is drawn from), or, without a region, every kept one but :data:`STEP_DEPENDENT`."""
    if region is not None:
        return [k for k in ("t_settle_s", region.err_metric) if k in keep]
    return [k for k in keep if k not in STEP_DEPENDENT]


def reference_config(cfg, spec: VerifySpec):
    """``cfg`` at the refined step (and reference integrator), without trajectories."""
    return dataclasses.replace(cfg, dt=cfg.dt / spec.refine, integrator=spec.integrator or cfg.integrator,
                               save_every=None)


def rel_change(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``|a - b| / max(|a|, |b|)``: 0 for equal values (also both inf or both NaN), 1 when one only is finite."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.abs(a - b) / np.maximum(np.abs(a), np.abs(b))
    r = np.where(np.isfinite(a) != np.isfinite(b), 1.0, r)
    r = np.where(np.isnan(a) != np.isnan(b), 1.0, r)
    return np.where(same, 0.0, r)


def _rerun(sw: Sweep, rows: np.ndarray, spec: VerifySpec, keep: tuple[str, ...], chunk_size: int) -> dict:
    from smojax.studies.executor import run_chunk

    parts = []
    combos = rows // sw.combo_size
    for combo in np.unique(combos):
        cfg = reference_config(config_for(sw, int(combo)), spec)
        sel = rows[combos == combo]
        for i in range(0, sel.size, chunk_size):
            parts.append(run_chunk(sw, sel[i:i + chunk_size], chunk_size, int(combo), config=cfg, keep=keep))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else {}


def run(sw: Sweep, ds, spec: VerifySpec, out: str, progress: bool = False) -> dict:
    """Check a finished sweep's step size; write ``verify.json``, ``verify.md``, ``verify.npz``.

    Args:
      sw: the loaded sweep. ds: its assembled dataset (from the main run; never changed).
      spec: what to check. out: the sweep's output directory.

    Returns:
      The report (the content of ``verify.json``).
    """
    import jax

    from smojax.studies.executor import device_chunk_size

    region = sw.spec.region
    keep = tuple(dict.fromkeys(list(sw.spec.keep) + (["t_settle_s", region.err_metric] if region else [])
                               + list(spec.metrics or ())))
    keep_here = tuple(k for k in keep if k in ds)
    rows, on_edge = sample(sw, ds, spec)
    n_dev = len(jax.devices())
    chunk = device_chunk_size(min(max(rows.size, 1), 4096), n_dev)
    if progress:
        print(f"verify: rechecking {rows.size} of {sw.size} settings at dt / {spec.refine}", flush=True)
    ref = _rerun(sw, rows, spec, keep_here, chunk)
    cfg = sw.config
    base = {k: _flat(ds, k)[rows] for k in keep_here}
    st0, st1 = _flat(ds, "status")[rows], ref.get("status", np.zeros(0, np.int32))
    both_ok = (st0 == STATUS_OK) & (st1 == STATUS_OK)
    metrics = {}
    for k in keep_here:
        r = rel_change(ref[f"metric.{k}"], base[k])[both_ok]
        metrics[k] = {"max_rel_change": float(r.max()) if r.size else 0.0,
                      "median_rel_change": float(np.median(r)) if r.size else 0.0}
    flips = np.zeros(rows.size, bool)
    if region and "t_settle_s" in base and region.err_metric in base:
        s0 = success(st0, base["t_settle_s"], base[region.err_metric], region)
        s1 = success(st1, ref["metric.t_settle_s"], ref[f"metric.{region.err_metric}"], region)
        flips = s0 != s1
        per_combo = _success_by_combo(sw, rows, s0, s1)
    else:
        per_combo = {}
    status_changes = int(((st0 == STATUS_OK) != (st1 == STATUS_OK)).sum())
    judged = [k for k in (spec.metrics or default_judged(keep_here, region)) if k in metrics]
    verdict = "ok" if flips.sum() <= spec.max_flips * sw.size and all(
        metrics[k]["median_rel_change"] < spec.tolerance for k in judged) else "refine"
    report = {
        "verdict": verdict,
        "fraction": spec.fraction,
        "n_settings": int(sw.size),
        "n_checked": int(rows.size),
        "n_boundary": int(on_edge.sum()),
        "dt": cfg.dt,
        "dt_ref": cfg.dt / spec.refine,
        "refine": spec.refine,
        "integrator": cfg.integrator,
        "integrator_ref": spec.integrator or cfg.integrator,
        "tolerance": spec.tolerance,
        "max_flips": spec.max_flips,
        "seed": spec.seed,
        "metrics": metrics,
        "judged_metrics": judged,
        "status_changes": status_changes,
        "region_flips": int(flips.sum()),
        "flipped_settings": [int(r) for r in rows[flips]],
        "success_by_combo": per_combo,
    }
    if sw.configs:
        report["dt_by_combo"] = [c.dt for c in sw.configs]
    write_json_atomic(os.path.join(out, JSON), report)
    arrays = {"rows": rows, "on_boundary": on_edge, "status": st1, "flipped": flips}
    arrays.update({f"metric.{k}": ref[f"metric.{k}"] for k in keep_here})
    write_npz_atomic(os.path.join(out, ARRAYS), arrays)
    with open(os.path.join(out, MARKDOWN), "w") as f:
        f.write(markdown(report))
    return report


def _success_by_combo(sw: Sweep, rows, s0, s1) -> dict:
    """Success rate on the checked sample at both steps, per static combination (e.g. controller)."""
    names = _combo_names(sw)
    out = {}
    combos = rows // sw.combo_size
    for c, name in enumerate(names):
        m = combos == c
        if m.any():
            out[name] = {"n": int(m.sum()), "success_rate": float(s0[m].mean()), "success_rate_ref": float(s1[m].mean())}
    return out


def _combo_names(sw: Sweep) -> list[str]:
    static = [a for a in sw.spec.axes if a.static]
    if not static:
        return ["all"]
    dims = [g for g, _ in sw.spec.groups][: len(sw.spec.static_shape)]
    names = []
    for combo in np.ndindex(*sw.spec.static_shape):
        names.append(", ".join(str(a.values[combo[dims.index(a.group)]]) for a in static))
    return names


def markdown(r: dict) -> str:
    """A page a person reads in ten seconds."""
    word = "fine enough" if r["verdict"] == "ok" else "NOT fine enough: refine dt"
    lines = [
        f"# Step-size check: {r['verdict']}",
        "",
        f"dt = {r['dt']:g} s ({r['integrator']}) against dt = {r['dt_ref']:g} s ({r['integrator_ref']}) on "
        f"{r['n_checked']} of {r['n_settings']} settings ({r['n_boundary']} next to the region's boundary, "
        f"{100 * r['fraction']:g} % of the rest, seed {r['seed']}): the step is **{word}**.",
        "",
        f"- region flips (success changed): **{r['region_flips']}**",
        f"- status changes (ok <-> not ok): {r['status_changes']}",
        f"- verdict rule: at most {100 * r['max_flips']:g} % of the settings flip and the median relative change "
        f"of every judged metric is below {100 * r['tolerance']:g} %",
        "",
        "| metric | median change | max change |",
        "|---|---|---|",
    ]
    for k, m in r["metrics"].items():
        name = k if k in r["judged_metrics"] else f"{k} (not judged)"
        lines.append(f"| {name} | {100 * m['median_rel_change']:.3g} % | {100 * m['max_rel_change']:.3g} % |")
    if r.get("success_by_combo"):
        lines += ["", "| | checked | success at dt | success at dt_ref |", "|---|---|---|---|"]
        for name, v in r["success_by_combo"].items():
            lines.append(f"| {name} | {v['n']} | {100 * v['success_rate']:.1f} % | {100 * v['success_rate_ref']:.1f} % |")
    return "\n".join(lines) + "\n"


def load_report(out: str) -> dict | None:
    """``DIR/verify.json``, or ``None`` when the sweep was not verified."""
    path = os.path.join(out, JSON)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def one_line(r: dict) -> str:
    """The verdict in one line (CLI and reports)."""
    judged = {k: v for k, v in r["metrics"].items() if k in r["judged_metrics"]}
    worst = max(judged.items(), key=lambda kv: kv[1]["median_rel_change"], default=(None, None))
    med = f", largest median change {100 * worst[1]['median_rel_change']:.2g} % ({worst[0]})" if worst[0] else ""
    return (f"step-size check {r['verdict']}: dt = {r['dt']:g} s vs {r['dt_ref']:g} s on {r['n_checked']} settings, "
            f"{r['region_flips']} region flips, {r['status_changes']} status changes{med}")


