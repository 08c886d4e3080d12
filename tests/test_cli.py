"""The command line, run as a user would (a real subprocess)."""

import csv
import os
import subprocess
import sys


def _smojax(*args, cwd=None, env=None):
    return subprocess.run([sys.executable, "-m", "smojax.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600, env=env)


def test_reproduce_writes_figures_and_table2(tmp_path):
    out = tmp_path / "paper"
    r = _smojax("reproduce", "--out", str(out))
    assert r.returncode == 0, r.stderr
    for name in (
        "fig2_joint_space.png",
        "fig3_observer.png",
        "fig4_observer_detail.png",
        "fig5_observer_error.png",
        "fig6_task_space.png",
        "fig7_kinematic_observer.png",
        "fig8_scenarios.png",
    ):
        assert (out / name).stat().st_size > 10_000, name
    with open(out / "table2.csv") as f:
        rows = list(csv.DictReader(f))
    assert {"scenario", "controller", "eps_d_mm", "eps_ss_mm", "t_settle_s"} <= set(rows[0])
    smobc = {r["scenario"]: r for r in rows if r["controller"] == "SMOBC"}
    assert set(smobc) == {"s1", "s2"}
    for r in smobc.values():
        assert r["status"] == "ok" and float(r["t_settle_s"]) < 5.0
    md = (out / "table2.md").read_text()
    assert "0.00287" in md  # the paper's SMOBC value sits beside ours


def test_unknown_command_fails_without_traceback():
    r = _smojax("frobnicate")
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "invalid choice" in r.stderr


def test_version_names_smojax_and_the_libraries_its_results_depend_on():
    from importlib import metadata

    import smojax

    r = _smojax("--version", env={**os.environ, "COLUMNS": "40"})  # argparse wraps its text to COLUMNS
    assert r.returncode == 0 and r.stderr == "", r.stderr
    line = r.stdout.strip()
    assert "\n" not in line  # one line, to paste into a report, however narrow the terminal
    assert line.startswith(f"smojax {smojax.__version__} (")
    for lib in ("jax", "jaxlib", "numpy", "optax", "xarray", "zarr"):
        assert f"{lib} {metadata.version(lib)}" in line, lib
    assert _smojax("--version", "sweep").returncode == 0  # exits before any command runs
