"""What drawing the trajectory figures costs, with and without their lines' envelopes.

Usage::

    python benchmarks/figures.py [--rounds R] [--samples T]

Builds and saves (PNG, as ``smojax reproduce`` does) the five trajectory figures of Figs. 2-7
from a synthetic chattering trajectory of ``T`` samples (default 25001: Section 4.2's 25 s at
dt = 1 ms), once with every sample drawn and once with each line reduced to its envelope
(``smojax.studies.plots.envelope``, the default), alternating in one process, and prints the
seconds per round and the ratio of the medians. No physics runs: the figures only see arrays.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

from smojax.studies import plots  # noqa: E402


def _trajectory(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3

    def leaf():
        return np.sin(t)[:, None, None] * np.ones((1, 2, 2)) + 0.01 * rng.standard_normal((n, 2, 2))

    tr = {k: leaf() for k in ("q", "qd", "e", "x", "xhat", "theta_r", "theta_err", "eps", "xtilde", "tau")}
    tr["t"] = t
    tr["f_ext"] = np.zeros((n, 2, 2))
    return tr


def _draw_all(tr: dict, out: str) -> float:
    t0 = time.perf_counter()
    figs = (plots.fig_joint(tr), plots.fig_observer(tr), plots.fig_observer_error(tr, 1.0), plots.fig_task(tr),
            plots.fig_kinematic_observer(tr))
    for k, fig in enumerate(figs):
        plots.save(fig, os.path.join(out, f"fig{k}.png"))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--samples", type=int, default=25001)
    a = ap.parse_args()
    tr = _trajectory(a.samples)
    default = plots.MAX_POINTS
    times = {"every sample": [], "envelope": []}
    with tempfile.TemporaryDirectory() as out:
        _draw_all(tr, out)  # fonts and caches warm
        for r in range(a.rounds):
            for name in (("every sample", "envelope") if r % 2 == 0 else ("envelope", "every sample")):
                plots.MAX_POINTS = a.samples + 1 if name == "every sample" else default
                times[name].append(_draw_all(tr, out))
        plots.MAX_POINTS = default
    for name, ts in times.items():
        print(f"{name:>13}: " + ", ".join(f"{x:.2f}" for x in ts) + " s per five figures")
    print(f"envelope / every sample (medians): {statistics.median(times['envelope']) / statistics.median(times['every sample']):.2f}")


if __name__ == "__main__":
    main()
