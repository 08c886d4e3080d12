"""Controllers from outside the package: the worked example of docs/extending.md, run as a user would."""

import json
import os
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import smojax
from smojax.engine import gradients
from smojax.studies.plugins import load_plugins

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOC = os.path.join(ROOT, "docs", "extending.md")


def _doc_files() -> dict[str, str]:
    """``{file name: text}`` of the fenced blocks of docs/extending.md that start with ``# file: NAME``."""
    with open(DOC) as f:
        text = f.read()
    out = {}
    for body in re.findall(r"```(?:python|toml)\n(.*?)```", text, flags=re.S):
        first = body.splitlines()[0]
        m = re.fullmatch(r"# file: (\S+)", first)
        if m:
            out[m.group(1)] = body
    return out


def _smojax_cmd() -> list[str]:
    exe = os.path.join(os.path.dirname(sys.executable), "smojax")
    return [exe] if os.path.exists(exe) else [sys.executable, "-m", "smojax.cli"]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The two blocks of the doc, copied into an empty folder."""
    d = tmp_path_factory.mktemp("user")
    files = _doc_files()
    assert set(files) == {"my_controller.py", "my_controller_sweep.toml"}
    for name, body in files.items():
        (d / name).write_text(body)
    return d


@pytest.fixture(scope="module")
def my_pid(example):
    load_plugins("test", "plugins", ["my_controller"], str(example))
    return smojax.get_controller("my_pid")


def test_the_documented_example_runs_from_an_empty_folder(example):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run(_smojax_cmd() + ["sweep", "my_controller_sweep.toml", "--out", "out", "--quiet"],
                       cwd=example, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    with xr.open_dataset(example / "out" / "results.nc", engine="scipy") as ds:
        assert ds["status"].shape == (3, 2)
        assert (ds["status"].values == smojax.STATUS_OK).all()
        assert ds["t_settle_s"].attrs["units"] == "s"
        assert json.loads(ds.attrs["config"])["controller"] == "my_pid"
        # a stiffer, better damped PID settles sooner: the results depend on the plug-in's gains
        t = ds["t_settle_s"].values
        assert np.isfinite(t).all() and len(np.unique(t)) == t.size
    assert (example / "out" / "region_t_settle_s.png").exists()


def test_plugin_gains_are_validated_by_their_declared_rules(example, tmp_path):
    bad = (example / "my_controller_sweep.toml").read_text().replace("values = [20.0, 40.0]", "values = [-1.0, 40.0]")
    (example / "bad.toml").write_text(bad)
    r = subprocess.run(_smojax_cmd() + ["sweep", "bad.toml", "--out", str(tmp_path / "o")], cwd=example,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert "axes[1].values: got -1.0; my_pid.Kd must be > 0" in r.stderr
    assert "Traceback" not in r.stderr


def test_a_missing_plugin_module_is_named(tmp_path):
    (tmp_path / "x.toml").write_text('[sweep]\nplugins = ["no_such_controller_module"]\n')
    r = subprocess.run(_smojax_cmd() + ["sweep", "x.toml", "--out", "o"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2
    assert "sweep.plugins: got 'no_such_controller_module'; cannot import it" in r.stderr


def test_forward_mode_gradient_through_plugin_gain_matches_finite_differences(my_pid):
    p, cfg = smojax.scenario("joint", controller="my_pid", horizon=0.3)
    tr = (gradients.Trainable("my_pid.Kp"),)
    loss = jax.jit(gradients.make_loss(p, cfg, tr, {"iae_joint_rad_s": 1.0}))  # jitted, as the tuner runs it
    u0 = jnp.asarray(gradients.initial_u(p, tr))
    val, grad = jax.jit(lambda v: gradients.value_and_grad(loss, v, mode="forward"))(u0)
    h = 1e-5
    fd = (loss(u0 + h) - loss(u0 - h)) / (2 * h)
    assert abs(float(grad[0])) > 1e-6  # the gain matters
    np.testing.assert_allclose(float(grad[0]), float(fd), rtol=1e-6)
    # the trained leaf is the plug-in's: changing it changes the run
    assert float(loss(u0 + 0.5)) != pytest.approx(float(val))


def test_robustness_file_with_plugin_beside_smobc(example, tmp_path):
    rob = """
[sweep]
name = "pid_vs_smobc"
scenario = "joint"
plugins = ["my_controller"]
[config]
horizon = 2.0
[robustness]
n = 4
controllers = ["smobc_joint", "my_pid"]
[[axes]]
path = "unc.rel_H"
group = "sample"
random = { dist = "uniform", low = -0.2, high = 0.2 }
[region]
t_max_s = 2.0
err_metric = "e_ss_rad"
err_max = 0.01
"""
    (example / "rob.toml").write_text(rob)
    out = tmp_path / "rob"
    r = subprocess.run(_smojax_cmd() + ["robustness", "rob.toml", "--out", str(out), "--quiet"], cwd=example,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert set(s["controllers"]) == {"smobc_joint", "my_pid"}
    assert s["n_samples"] == 4


def test_register_controller_refuses_gains_without_rules():
    from typing import NamedTuple

    class G(NamedTuple):
        k: jax.Array

    c = smojax.Controller(name="norules", default_gains=lambda: G(jnp.ones(2)), torque=lambda g, m, z, ctx: (m.q, z))
    with pytest.raises(ValueError, match=r"declare a rule for every field"):
        smojax.register_controller(c)
    assert "norules" not in smojax.controllers()


def test_register_controller_refuses_a_reserved_key_and_a_second_name():
    with pytest.raises(ValueError, match=r"key: got 'smo'"):
        smojax.register_controller(smojax.Controller(name="x1", key="smo", default_gains=smojax.get_controller("pd").default_gains,
                                                     torque=smojax.get_controller("pd").torque))
    pd = smojax.get_controller("pd")
    with pytest.raises(ValueError, match=r"name: got 'pd'; already registered"):
        smojax.register_controller(smojax.Controller(name="pd", key="pd2", default_gains=pd.default_gains, torque=pd.torque))
