"""Every core busy: the CLI's host devices, and results that do not depend on their number."""

import os
import subprocess
import sys

import numpy as np
import pytest

import smojax
from smojax.studies.store import open_results

SWEEP = """
[config]
horizon = 0.2
[[axes]]
path = "task.k4c"
values = [0.5, 1.0, 2.0]
[[axes]]
path = "unc.rel_H"
random = { dist = "uniform", low = -0.3, high = 0.3, n = 3 }
"""


def _env(**extra):
    """This process's environment without its ``XLA_FLAGS`` (the suite's one device), plus ``extra``."""
    return dict({k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}, **extra)


def _run(tmp_path, name, *extra, env=None, chunk=3):
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", str(tmp_path / "s.toml"), "--out", str(out),
                        "--quiet", "--no-plot", "--chunk-size", str(chunk), *extra], capture_output=True, text=True,
                       timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    return open_results(str(out))


@pytest.fixture(scope="module")
def one_device(tmp_path_factory):
    """The sweep on one host device with a compile cache of its own: ``(folder, results, cache files)``."""
    tmp = tmp_path_factory.mktemp("one_device")
    (tmp / "s.toml").write_text(SWEEP)
    cache = tmp / "cache"
    one = _run(tmp, "one", "--devices", "1", env=_env(SMOJAX_CACHE_DIR=str(cache)))
    return tmp, one, _cache_files(cache)


def test_one_and_several_host_devices_give_identical_sweeps(tmp_path, one_device):
    (tmp_path / "s.toml").write_text(SWEEP)
    env = _env()
    one = one_device[1]
    off = tmp_path / "off"  # --no-compile-cache: nothing is written to the cache directory
    flag = "--xla_force_host_platform_device_count=3"  # an XLA_FLAGS device count is respected
    # three devices and --chunk-size 1: nine chunks of one setting, each run padded to two
    # settings per device, against one device's three chunks of three
    three = _run(tmp_path, "three", "--no-compile-cache", env=dict(env, SMOJAX_CACHE_DIR=str(off), XLA_FLAGS=flag),
                 chunk=1)
    assert not off.exists() or not _cache_files(off)
    default = _run(tmp_path, "default", env=env)
    assert one.attrs["device"].endswith("x1") and three.attrs["device"].endswith("x3")
    assert len(list((tmp_path / "three" / "chunks").glob("*.npz"))) == 9
    n_cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert default.attrs["device"].endswith(f"x{n_cores}")  # one host device per core by default
    for k in one.data_vars:
        np.testing.assert_array_equal(one[k].values, three[k].values)
        np.testing.assert_array_equal(one[k].values, default[k].values)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_use_host_devices_refuses_bad_counts(bad):
    with pytest.raises(ValueError, match=r"devices: got"):
        smojax.use_host_devices(bad)


def test_cli_refuses_a_bad_device_count(tmp_path):
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", "x.toml", "--out", str(tmp_path), "--devices", "0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--devices: got 0; must be >= 1" in r.stderr


def test_importing_smojax_runs_no_jax_computation():
    code = ("import smojax, smojax.cli, jax\n"
            "assert smojax.use_host_devices(3) == 3\n"
            "print(len(jax.devices()))\n")
    env = _env()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "3"


def _cache_files(d):
    return sorted(p for p in d.rglob("*") if p.is_file())


def test_the_same_sweep_twice_compiles_once(one_device):
    tmp, _, first = one_device  # the first run, with a cache of its own
    cache = tmp / "cache"
    assert first, "the first run stores its compiled programs"
    _run(tmp, "second", "--devices", "1", env=_env(SMOJAX_CACHE_DIR=str(cache)))
    assert _cache_files(cache) == first  # the second run found them: nothing new compiled
    # --no-compile-cache writes nothing: checked in test_one_and_several_host_devices_give_identical_sweeps


_SHARDED = r"""
import sys
import jax
import smojax
assert smojax.use_host_devices(3) == 3
jax.config.update("jax_enable_x64", True)
import numpy as np
from smojax import broadcast_params, scenario, simulate_batch
from smojax.engine.simulate import compile as compile_run, compile_segmented, shard

cases = {"s1": ("s1", "components", "smobc_task"),
         "afc": ("joint", "reference", "afc"),  # AFC: a division XLA once rewrote per device count
         "segmented": ("s1", "components", "smobc_task")}  # the segmented run against the whole run
for name in sys.argv[1].split(","):
    scen, engine, ctrl = cases[name]
    p, cfg = scenario(scen, horizon=0.1, engine=engine, controller=ctrl)
    if name == "segmented":
        six = broadcast_params(p, 6)
        devs = tuple(jax.devices())
        x = shard(six, devs)
        assert len(x.init.q0.sharding.device_set) == 3
        seg = compile_segmented(cfg, True, devices=devs)
        c = seg.start(x)
        for _ in range(seg.n_segments):
            c = seg.advance(x, c)
        whole, parts = compile_run(cfg, True, devs)(x), seg.finish(c)
        for a, b in zip(jax.tree_util.tree_leaves(whole.metrics), jax.tree_util.tree_leaves(parts.metrics)):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), name
        continue
    bp = broadcast_params(p, 5)
    q0 = np.asarray(bp.init.q0).copy()
    q0[:, 0, 0] += np.arange(5) * 1e-3
    bp = bp._replace(init=bp.init._replace(q0=q0))
    one = simulate_batch(bp, cfg)
    three = simulate_batch(bp, cfg, devices="all")  # 5 settings padded to 2 per device
    assert len(jax.tree_util.tree_leaves(three)[0]) == 5
    for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(three)):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes(), name
print("ok")
"""


@pytest.mark.parametrize("cases", [
    "s1",
    # AFC in the default engine and the segmented run: slow, for the suite's time budget (the
    # default engine's sharding is held by the device-count test above, through the executor)
    pytest.param("afc,segmented", marks=pytest.mark.slow),
])
def test_a_batch_sharded_over_host_devices_equals_one_device(cases):
    """``simulate_batch(..., devices="all")`` (one program over three host devices, padded) gives the
    one-device results bit for bit: S1 in the component form by default; AFC in the default
    engine, and the segmented run on three devices against the whole run, with ``-m slow``."""
    env = _env()
    r = subprocess.run([sys.executable, "-c", _SHARDED, cases], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-3000:]


def test_devices_need_a_batched_program():
    p, cfg = smojax.scenario("joint", horizon=0.01)
    with pytest.raises(ValueError, match="devices needs batched=True"):
        smojax.compile(cfg, False, devices=(None, None))
    with pytest.raises(ValueError, match="devices: got an empty sequence"):
        smojax.simulate_batch(smojax.broadcast_params(p, 2), cfg, devices=())
    with pytest.raises(ValueError, match="devices: got 'gpu'; allowed: None, 'all'"):
        smojax.simulate_batch(smojax.broadcast_params(p, 2), cfg, devices="gpu")
