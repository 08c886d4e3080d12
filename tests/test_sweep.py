"""Sweep files, validation, the chunked/sharded engine, resume and labelled results."""

import glob
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from smojax.studies import chunks, executor, plan
from smojax.engine.metrics import METRICS
from smojax.studies.files import ConfigError
from smojax.studies.store import assemble, merge, open_results

HERE = os.path.dirname(__file__)
ROOT = os.path.dirname(HERE)
BAD = sorted(glob.glob(os.path.join(HERE, "data", "bad_sweeps", "*.toml")))
SHIPPED = sorted(glob.glob(os.path.join(ROOT, "sweeps", "*.toml")))

SMALL = """
[sweep]
name = "small"
scenario = "s1"
[config]
horizon = 0.2
dt = 1e-3
[[axes]]
path = "task.k4c"
name = "k4c"
logspace = [0.5, 2.0, 3]
[[axes]]
path = "task.k5"
name = "k5"
values = [10.0, 20.0, 40.0, 80.0]
[[axes]]
path = "unc.rel_H"
name = "rel_H"
group = "sample"
random = { dist = "uniform", low = -0.1, high = 0.1, n = 2 }
[[axes]]
path = "unc.rel_C"
name = "rel_C"
group = "sample"
random = { dist = "normal", mean = 0.0, std = 0.05, n = 2 }
[metrics]
keep = ["t_settle_s", "eps_final_mm", "eps_d_mm"]
[region]
t_max_s = 0.1
err_metric = "eps_final_mm"
err_max = 500.0
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _expect(path):
    with open(path) as f:
        first = f.readline()
    assert first.startswith("# expect: ")
    return first[len("# expect: "):].strip()


@pytest.mark.parametrize("path", BAD, ids=[os.path.basename(p) for p in BAD])
def test_bad_sweep_files_are_rejected_with_the_expected_message(path):
    with pytest.raises(ConfigError) as ei:
        plan.load(path)
    msg = str(ei.value)
    assert msg.startswith(path + ": "), msg
    assert _expect(path) in msg, msg


def test_bad_file_from_the_cli_exits_2_without_traceback():
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", BAD[0], "--out", os.devnull + "_x"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.startswith("smojax: error: ")


def test_dt_beyond_the_stability_limit_warns_with_the_limit(tmp_path):
    sw = plan.load(_write(tmp_path, '[config]\nintegrator = "euler"\ndt = 0.002\nhorizon = 1.0\n'))
    assert any("5e-04" in w or "0.0005" in w for w in sw.warnings), sw.warnings


@pytest.mark.parametrize("path", SHIPPED, ids=[os.path.basename(p) for p in SHIPPED])
def test_shipped_sweep_files_load(path):
    if "[robustness]" in open(path).read():  # robustness files set every axis' n in [robustness]
        from smojax.studies import robustness

        sw = robustness.load(path).sweep
    else:
        sw = plan.load(path)
    assert sw.size >= 2
    assert open(path).read().startswith("#")  # documented in a comment header


def test_grid_zip_and_random_axes(tmp_path):
    sw = plan.load(_write(tmp_path, SMALL))
    assert sw.spec.shape == (3, 4, 2) and sw.size == 24
    vals = plan.setting_values(sw, np.arange(sw.size))
    np.testing.assert_allclose(np.unique(vals["k4c"]), [0.5, 1.0, 2.0])
    b = plan.build_batch(sw, np.arange(sw.size))
    np.testing.assert_allclose(b.gains.task.k4c[:, 0], vals["k4c"])
    np.testing.assert_allclose(b.gains.task.k4c[:, 1], vals["k4c"])  # broadcast to both robots
    np.testing.assert_allclose(b.unc.rel_H[:, 1], vals["rel_H"])
    # the same seed gives the same random values; another seed does not
    again = plan.load(_write(tmp_path, SMALL, "t.toml"))
    assert plan.setting_values(again, np.arange(24))["rel_C"].tolist() == vals["rel_C"].tolist()
    other = plan.load(_write(tmp_path, SMALL.replace('name = "small"', 'name = "small"\nseed = 3'), "u.toml"))
    assert plan.setting_values(other, np.arange(24))["rel_C"].tolist() != vals["rel_C"].tolist()


def test_initial_position_axis_goes_through_inverse_kinematics(tmp_path):
    sw = plan.load(_write(tmp_path, '[[axes]]\npath = "init.x_a[0]"\nname = "xa"\nvalues = [0.9, 1.1]\n'))
    b = plan.build_batch(sw, np.arange(2))
    import jax

    from smojax.physics.model import end_effector

    x = np.asarray(jax.vmap(end_effector)(jax_free_robot(b.robot, 0), b.init.q0[:, 0]))
    np.testing.assert_allclose(x[:, 0], [0.9, 1.1], atol=1e-12)
    np.testing.assert_allclose(x[:, 1], -0.1732, atol=1e-12)


def jax_free_robot(robot, i):
    import jax

    return jax.tree_util.tree_map(lambda v: v[:, i], robot)


def _run(sw, out, **kw):
    man = executor.run_sweep(sw, str(out), progress=False, **kw)
    assert not man["missing"]
    return assemble(sw, str(out), man)


def test_labelled_results_and_chunk_size_invariance(tmp_path):
    sw = plan.load(_write(tmp_path, SMALL))
    a = _run(sw, tmp_path / "a", chunk_size=5)
    b = _run(sw, tmp_path / "b", chunk_size=24)
    assert list(a["t_settle_s"].dims) == ["k4c", "k5", "sample"]
    np.testing.assert_allclose(a.coords["k5"].values, [10, 20, 40, 80])
    assert a.coords["rel_H"].dims == ("sample",)
    for k in ("config", "versions", "device", "sweep_file", "dtype"):
        assert k in a.attrs
    for v in ("t_settle_s", "eps_final_mm", "eps_d_mm", "status", "t_fail"):
        np.testing.assert_array_equal(a[v].values, b[v].values)
    disk = open_results(str(tmp_path / "a"))
    np.testing.assert_array_equal(disk["eps_d_mm"].values, a["eps_d_mm"].values)
    lines = (tmp_path / "a" / "results.csv").read_text().splitlines()
    assert len(lines) == 25 and lines[0].startswith("setting,k4c,k5,rel_H,rel_C,t_settle_s")


def test_the_component_form_gives_the_same_bits_in_every_chunk_size(tmp_path):
    """The sweep that failed (2 of 24 settings' eps_final_mm, 3.8e-11 relative) while the component
    form's bits depended on a setting's place in its batch (smojax.engine.rows)."""
    sw = plan.load(_write(tmp_path, SMALL.replace("dt = 1e-3", 'dt = 1e-3\nengine = "components"')))
    assert sw.config.engine == "components"
    a = _run(sw, tmp_path / "a", chunk_size=5)
    b = _run(sw, tmp_path / "b", chunk_size=24)
    for v in ("t_settle_s", "eps_final_mm", "eps_d_mm", "status", "t_fail"):
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)


def test_shards_merge_to_the_full_run(tmp_path):
    sw = plan.load(_write(tmp_path, SMALL))
    full = _run(sw, tmp_path / "full", chunk_size=5)  # chunk sizes of the checks around: their programs
    for i in range(3):
        man = executor.run_sweep(sw, str(tmp_path / f"s{i}"), shard=(i, 3), chunk_size=5, progress=False)
        assert man["missing"]  # one shard alone is incomplete
    man = merge([str(tmp_path / f"s{i}") for i in range(3)], str(tmp_path / "m"))
    assert not man["missing"]
    merged = assemble(sw, str(tmp_path / "m"), man)
    np.testing.assert_array_equal(merged["eps_d_mm"].values, full["eps_d_mm"].values)


def test_resume_needs_the_same_sweep(tmp_path):
    sw = plan.load(_write(tmp_path, SMALL))
    executor.run_sweep(sw, str(tmp_path / "o"), chunk_size=8, progress=False)
    other = plan.load(_write(tmp_path, SMALL.replace("horizon = 0.2", "horizon = 0.3"), "v.toml"))
    with pytest.raises(ConfigError, match="same sweep file"):
        executor.run_sweep(other, str(tmp_path / "o"), resume=True, chunk_size=8, progress=False)


def test_resume_removes_half_written_chunk_files(tmp_path):
    sw = plan.load(_write(tmp_path, SMALL))
    out = str(tmp_path / "o")
    executor.run_sweep(sw, out, chunk_size=8, progress=False)
    os.remove(chunks.chunk_path(out, 1))
    stale = chunks.chunk_path(out, 1) + ".999999.tmp"
    with open(stale, "wb") as f:
        f.write(b"PK\x03\x04 truncated")  # what a SIGKILL mid-write leaves
    man = executor.run_sweep(sw, out, resume=True, chunk_size=8, progress=False)
    assert not man["missing"] and not os.path.exists(stale)
    assert not glob.glob(os.path.join(out, "chunks", "*.tmp"))


def test_static_axes_compile_once_per_combination(tmp_path):
    text = SMALL.replace('[[axes]]\npath = "task.k4c"', '[[axes]]\npath = "config.variant"\nname = "variant"\nvalues = ["passive", "printed"]\n[[axes]]\npath = "task.k4c"', 1)
    sw = plan.load(_write(tmp_path, text))
    assert sw.spec.shape[0] == 2 and sw.n_combos == 2
    ds = _run(sw, tmp_path / "o", chunk_size=8)
    status = ds["status"].values
    assert np.all(status[0] == 0) and np.all(status[1] != 0)  # passive ok, printed diverges


def test_multi_device_run_equals_single_device(tmp_path):
    path = _write(tmp_path, SMALL)
    code = (
        "import jax, sys; jax.config.update('jax_enable_x64', True)\n"
        "from smojax.studies import executor, plan; from smojax.studies.store import assemble\n"
        "sw = plan.load(sys.argv[1]); man = executor.run_sweep(sw, sys.argv[2], chunk_size=8, progress=False)\n"
        "assemble(sw, sys.argv[2], man); print(len(jax.devices()))\n"
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    r = subprocess.run([sys.executable, "-c", code, path, str(tmp_path / "multi")], env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("4")
    single = _run(plan.load(path), tmp_path / "single", chunk_size=8)
    multi = open_results(str(tmp_path / "multi"))
    assert "x4" in multi.attrs["device"]
    for v in ("t_settle_s", "eps_final_mm", "eps_d_mm", "status"):
        np.testing.assert_array_equal(multi[v].values, single[v].values)


def test_killed_sweep_resumes_to_identical_results(tmp_path):
    text = SMALL.replace("horizon = 0.2", "horizon = 3.0")  # ~0.1 s a chunk: time to kill mid-way
    path = _write(tmp_path, text)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "smojax.cli", "sweep", path, "--out", str(out), "--chunk-size", "1", "--quiet", "--no-plot"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and len(glob.glob(str(out / "chunks" / "chunk_*.npz"))) < 3:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = len(glob.glob(str(out / "chunks" / "chunk_*.npz")))
    assert 3 <= n_before < 24, n_before  # really killed mid-way
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert not glob.glob(str(out / "chunks" / "*.tmp"))
    resumed = open_results(str(out))
    clean = _run(plan.load(path), tmp_path / "clean", chunk_size=1)
    for v in ("t_settle_s", "eps_final_mm", "eps_d_mm", "status", "t_fail"):
        np.testing.assert_array_equal(resumed[v].values, clean[v].values)


def test_region_map_marks_non_ok_settings(tmp_path):
    from smojax.studies import plots

    text = SMALL.replace('values = [10.0, 20.0, 40.0, 80.0]', 'values = [10.0, 20.0, 40.0, 1e9]')
    sw = plan.load(_write(tmp_path, text))
    ds = _run(sw, tmp_path / "o", chunk_size=24)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarnings from all-NaN slices leak out
        fig = plots.fig_region(ds, "eps_d_mm", "k4c", "k5", "median", {"t_max_s": 0.1, "err_metric": "eps_final_mm", "err_max": 500.0})
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    n_bad_cells = int((ds["status"].values != 0).all(axis=-1).sum())
    assert n_bad_cells > 0
    crosses = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
    assert crosses and len(crosses[0].get_xdata()) == n_bad_cells
    info = METRICS["eps_d_mm"]  # labels come from the metric's declared name and units
    assert fig.axes[1].get_ylabel().startswith(f"{info.long_name} [{info.units}]") and "settling" not in ax.get_title()


@pytest.mark.parametrize("progress", [False, True])
def test_a_sweep_compiles_each_program_once(tmp_path, progress):
    """Every chunk has the same shapes, so the sweep compiles its run (or, with the progress
    bar, its three segment programs) once. Where the default engine runs in chunks (a jaxlib
    without the loop emitters) every chunk runs in segments, progress or not."""
    import logging

    import jax

    horizon = "0.013" if progress else "0.017"  # programs no other test has compiled in this process
    sw = plan.load(_write(tmp_path, SMALL.replace("horizon = 0.2", f"horizon = {horizon}")))
    seen = []

    class Compiles(logging.Handler):
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Finished XLA compilation of jit("):
                seen.append(msg[len("Finished XLA compilation of jit("):].split(")")[0])

    handler = Compiles()
    logging.getLogger("jax").addHandler(handler)
    try:
        with jax.log_compiles(True):
            man = executor.run_sweep(sw, str(tmp_path / "o"), chunk_size=6, progress=progress)
    finally:
        logging.getLogger("jax").removeHandler(handler)
    assert not man["missing"] and os.path.isdir(tmp_path / "o" / "results.zarr")
    programs = sorted(s for s in seen if s in ("run", "start", "advance", "finish"))
    segmented = progress or executor._always_segmented(plan.config_for(sw, 0))
    assert programs == (["advance", "finish", "start"] if segmented else ["run"]), seen


def test_a_failure_writing_the_results_store_is_raised(tmp_path, monkeypatch):
    def broken(*args):
        raise OSError("disk full")

    monkeypatch.setattr(executor, "init_zarr", broken)
    sw = plan.load(_write(tmp_path, SMALL))
    with pytest.raises(OSError, match="disk full"):
        executor.run_sweep(sw, str(tmp_path / "o"), chunk_size=12, progress=False)
    assert not os.listdir(tmp_path / "o" / "chunks")  # no chunk is marked done
