"""The README's performance table and the engine targets' ratios from a throughput run's JSON.

Usage::

    python benchmarks/throughput.py --json bench.json
    python benchmarks/table.py bench.json

Prints a Markdown table of setting-steps per second (one row per dtype, integrator and
implementation, one column per batch size), then, for the semi-implicit scheme, the fastest
smojax row against the NumPy batch and against numba's parallel loop at each batch size, and
the same for the component form with every parameter repeated per setting. Reads the records
only; runs nothing.
"""

from __future__ import annotations

import argparse
import json

_IMPLS = (  # (impl, devices or None, label)
    ("smojax", 1, "default engine, 1 device"),
    ("smojax", "n", "default engine, {n} devices"),
    ("smojax_components", 1, "components, 1 device"),
    ("smojax_components", "n", "components, {n} devices"),
    ("smojax_components_shared", 1, "components, shared parameters, 1 device"),
    ("smojax_components_shared", "n", "components, shared parameters, {n} devices"),
    ("numpy", None, "numpy"),
    ("numba", None, "numba (parallel)"),
)
_SHORT = {"float64": "f64", "float32": "f32", "semi_implicit": "semi-implicit"}


def _rate(records, dtype, integ, batch, impl, devices):
    for r in records:
        if (r["impl"], r["dtype"], r["integrator"], r["batch"]) == (impl, dtype, integ, batch) and \
                (devices is None or r.get("devices") == devices):
            return r["setting_steps_per_s"]
    return None


def table(records) -> str:
    """The Markdown table of a run's records."""
    batches = sorted({r["batch"] for r in records if r["impl"] != "scipy"})
    n = max([r.get("devices", 1) for r in records if r["impl"].startswith("smojax")] + [1])
    head = "| dtype, integrator | impl | " + " | ".join(f"B = {b}" for b in batches) + " |"
    lines = [head, "|" + "---|" * (len(batches) + 2)]
    for dtype in ("float64", "float32"):
        for integ in ("semi_implicit", "euler", "rk4"):
            if not any(r["dtype"] == dtype and r["integrator"] == integ for r in records):
                continue
            for impl, dev, label in _IMPLS:
                if dev == "n" and n == 1:
                    continue
                d = n if dev == "n" else dev
                cells = [_rate(records, dtype, integ, b, impl, d) for b in batches]
                if all(c is None for c in cells):
                    continue
                text = ["-" if c is None else f"{c:.1e}".replace("e+0", "e").replace("e+", "e") for c in cells]
                lines.append(f"| {_SHORT[dtype]}, {_SHORT.get(integ, integ)} | {label.format(n=n)} | "
                             + " | ".join(text) + " |")
    return "\n".join(lines)


def ratios(records) -> str:
    """The semi-implicit ratios that the engine targets name."""
    out = []
    batches = sorted({r["batch"] for r in records if r["impl"] != "scipy"})
    for dtype in ("float64", "float32"):
        for b in batches:
            smo = [r for r in records if r["impl"].startswith("smojax") and r["dtype"] == dtype
                   and r["integrator"] == "semi_implicit" and r["batch"] == b]
            npy = _rate(records, dtype, "semi_implicit", b, "numpy", None)
            nba = _rate(records, dtype, "semi_implicit", b, "numba", None)
            if not smo or npy is None:
                continue
            best = max(smo, key=lambda r: r["setting_steps_per_s"])
            every = [r for r in smo if r["impl"] == "smojax_components"]
            every = max(every, key=lambda r: r["setting_steps_per_s"]) if every else None
            line = (f"{_SHORT[dtype]} B = {b}: fastest {best['impl']} on {best['devices']} device(s) "
                    f"{best['setting_steps_per_s']:.3g}, {best['setting_steps_per_s'] / npy:.2f}x numpy")
            if nba:
                line += f", {best['setting_steps_per_s'] / nba:.2f}x numba"
            if every:
                line += (f"; every parameter repeated {every['setting_steps_per_s'] / npy:.2f}x numpy"
                         + (f", {every['setting_steps_per_s'] / nba:.2f}x numba" if nba else ""))
            out.append(line + f" (numpy {npy:.3g}" + (f", numba {nba:.3g})" if nba else ")"))
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", help="the file of `python benchmarks/throughput.py --json FILE`")
    args = ap.parse_args()
    with open(args.json) as f:
        records = json.load(f)
    print(table(records))
    print()
    print(ratios(records))


if __name__ == "__main__":
    main()
