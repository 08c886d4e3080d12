"""What drawing the trajectory figures costs, with and without their lines' envelopes.

Usage::

    python benchmarks/figures.py [--rounds R]

Simulates Sections 4.1 and 4.2 as ``smojax reproduce`` does (every step saved: 20000 and 25000
samples per line), then builds and saves as PNG the six figures drawn from them (Figs. 2-7),
once with every sample drawn and once with each line reduced to its envelope
(``smojax.studies.plots.envelope``, the default), alternating in one process, and prints the
seconds per round and the ratio of the medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import jax
import matplotlib

matplotlib.use("Agg")
jax.config.update("jax_enable_x64", True)

from smojax.studies import plots, reproduce  # noqa: E402


def _draw_all(joint: dict, task: dict, out: str) -> float:
    t0 = time.perf_counter()
    figs = (plots.fig_joint(joint), plots.fig_observer(joint), plots.fig_observer(joint, t_max=0.1),
            plots.fig_observer_error(joint, 1.0), plots.fig_task(task), plots.fig_kinematic_observer(task))
    for k, fig in enumerate(figs):
        plots.save(fig, os.path.join(out, f"fig{k}.png"))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    if a.rounds < 1:
        ap.error(f"--rounds: got {a.rounds}; allowed: an integer >= 1")
    joint = reproduce._traj_dict(reproduce.run_scenario("joint")[2])
    task = reproduce._traj_dict(reproduce.run_scenario("task")[2])
    default = plots.MAX_POINTS
    times = {"every sample": [], "envelope": []}
    with tempfile.TemporaryDirectory() as out:
        _draw_all(joint, task, out)  # fonts and caches warm
        for r in range(a.rounds):
            for name in (("every sample", "envelope") if r % 2 == 0 else ("envelope", "every sample")):
                plots.MAX_POINTS = 10**12 if name == "every sample" else default
                times[name].append(_draw_all(joint, task, out))
        plots.MAX_POINTS = default
    print(f"samples per line: {len(joint['t'])} (4.1), {len(task['t'])} (4.2)")
    for name, ts in times.items():
        print(f"{name:>13}: " + ", ".join(f"{x:.2f}" for x in ts) + " s for six figures")
    ratio = statistics.median(times["envelope"]) / statistics.median(times["every sample"])
    print(f"envelope / every sample (medians): {ratio:.2f}")


if __name__ == "__main__":
    main()
