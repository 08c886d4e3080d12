"""Monte Carlo robustness studies: determinism, the nominal limit, statistics, the report."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from smojax import scenario
from smojax._types import STATUS_NAMES
from smojax.studies import robustness
from smojax.studies import executor
from smojax.studies.files import ConfigError
from smojax.studies.store import assemble
from smojax.engine.simulate import broadcast_params, simulate_batch

SMALL = """
[sweep]
name = "tiny_rob"
scenario = "s1"
seed = 5
[config]
horizon = 0.4
[robustness]
n = 6
controllers = ["smobc_task", "pd"]
worst = 3
bins = 2
[region]
t_max_s = 0.3
err_metric = "eps_final_mm"
err_max = 50.0
[[axes]]
path = "unc.rel_H"
name = "rel_H"
group = "sample"
random = { dist = "uniform", low = -0.3, high = 0.3, n = 1 }
[[axes]]
path = "imp.delay[0]"
name = "delay_lr_s"
group = "sample"
random = { dist = "uniform", low = 0.0, high = 0.02, n = 1 }
[[axes]]
path = "imp.loss[1]"
name = "loss_rl"
group = "sample"
random = { dist = "uniform", low = 0.0, high = 0.3, n = 1 }
"""


def _write(tmp_path, text, name="r.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _run(study, out, chunk_size):
    man = executor.run_sweep(study.sweep, str(out), chunk_size=chunk_size, progress=False)
    ds = assemble(study.sweep, str(out), man)
    return robustness.write_report(study, ds, str(out))


@pytest.mark.slow  # three full studies (one in a 4-device subprocess): the suite's longest; the sweep-level
# chunk-size and device-count invariance stay in the default run (test_sweep.py, test_devices.py)
def test_same_seed_same_summary_whatever_the_chunk_size_and_device_count(tmp_path):
    path = _write(tmp_path, SMALL)
    study = robustness.load(path)
    assert study.sweep.config.channel and study.sweep.config.max_delay == pytest.approx(max(study.sweep.spec.axes[2].values))
    _run(study, tmp_path / "a", 4)
    _run(robustness.load(path), tmp_path / "b", 5)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "robustness", path, "--out", str(tmp_path / "c"), "--quiet",
                        "--chunk-size", "4"], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    a, b, c = (json.loads((tmp_path / d / "summary.json").read_text()) for d in "abc")
    assert c.pop("verify")["n_checked"] >= 1  # the CLI checks 2 % of the samples at dt / 2 by default
    assert a == b == c
    s = a
    assert set(s["controllers"]) == {"smobc_task", "pd"} and s["n_samples"] == 6


@pytest.mark.slow  # a whole robustness run against the nominal one; the default run holds zero impairments
# to the unimpaired step bit for bit (test_channel.py) and the study's plumbing (the report test below)
def test_zero_impairments_reproduce_the_nominal_simulation_exactly(tmp_path):
    text = SMALL.replace("[config]\nhorizon = 0.4", "[config]\nhorizon = 0.4\nchannel = true\nmax_delay = 0.01\nsensors = true")
    text = text.split("[[axes]]\npath = \"imp.delay[0]\"")[0]  # only rel_H is sampled; every impairment is zero
    study = robustness.load(_write(tmp_path, text))
    assert study.sweep.config.channel and study.sweep.config.sensors
    man = executor.run_sweep(study.sweep, str(tmp_path / "o"), chunk_size=6, progress=False)
    ds = assemble(study.sweep, str(tmp_path / "o"), man)
    p, cfg = scenario("s1", horizon=0.4)
    rel = np.asarray(study.sweep.spec.axes[1].values)
    batch = broadcast_params(p, len(rel))
    batch = batch._replace(unc=batch.unc._replace(rel_H=np.broadcast_to(rel[:, None], (len(rel), 2)).copy()))
    nominal = simulate_batch(batch, cfg)
    for k in ("t_settle_s", "eps_final_mm", "eps_ss_mm", "eps_d_mm"):
        np.testing.assert_array_equal(ds[k].values[0], np.asarray(getattr(nominal.metrics, k)), err_msg=k)


def test_wilson_interval_and_spearman():
    lo, hi = robustness.wilson(8, 10)
    assert lo == pytest.approx(0.4901625, abs=1e-6) and hi == pytest.approx(0.9433178, abs=1e-6)
    assert robustness.wilson(0, 50)[0] == pytest.approx(0.0, abs=1e-12) and robustness.wilson(50, 50)[1] == pytest.approx(1.0)
    x = np.array([0.1, 0.5, 0.2, 0.9])
    assert robustness.spearman(x, x**3) == pytest.approx(1.0)
    assert robustness.spearman(x, -x) == pytest.approx(-1.0)
    assert robustness.spearman(x, np.array([1.0, 2.0, np.inf, 3.0])) == pytest.approx(0.4)  # inf ranks last
    assert np.isnan(robustness.spearman(x, np.ones(4)))


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("[robustness]\nn = 6", "[robustness]\nn = 0", "robustness.n: got 0; must be > 0"),
        ('controllers = ["smobc_task", "pd"]', 'controllers = ["smobc", "pd"]', "robustness.controllers: got 'smobc'"),
        ("worst = 3", "wosrt = 3", "did you mean 'worst'"),
        ('random = { dist = "uniform", low = -0.3, high = 0.3, n = 1 }', "values = [0.1]", "every axis of a robustness file is random"),
        ('high = 0.3, n = 1 }\n[[axes]]\npath = "imp.delay[0]"\nname = "delay_lr_s"\ngroup = "sample"',
         'high = 0.3, n = 1 }\n[[axes]]\npath = "imp.delay[0]"\nname = "delay_lr_s"\ngroup = "other"', "share one group"),
    ],
)
def test_bad_robustness_files(tmp_path, old, new, message):
    assert old in SMALL
    with pytest.raises(ConfigError, match=message):
        robustness.load(_write(tmp_path, SMALL.replace(old, new)))


def test_bad_impairment_values_are_rejected(tmp_path):
    text = SMALL.replace("low = 0.0, high = 0.3, n = 1 }", "low = 0.0, high = 1.5, n = 1 }")
    with pytest.raises(ConfigError, match=r"imp.loss is a probability in \[0, 1\]"):
        robustness.load(_write(tmp_path, text))
    text = SMALL.replace("[config]\nhorizon = 0.4", "[config]\nhorizon = 0.4\nmax_delay = 0.005")
    with pytest.raises(ConfigError, match="config.max_delay: got 0.005; must be >= the largest delay"):
        robustness.load(_write(tmp_path, text))


def test_report_is_self_contained_and_a_sample_can_be_rerun(tmp_path):
    path = _write(tmp_path, SMALL)
    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "robustness", path, "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 2 and "http" not in html and "<table>" in html
    md = (out / "report.md").read_text()
    for needle in ("95 % CI (Wilson)", "What drives failure", "Worst settings", "smobc_task vs pd"):
        assert needle in md
    worst_rows = re.findall(r"^\| (\d+) \| (\w+) \|", md.split("## Worst settings")[1], re.M)
    assert worst_rows and all(st in STATUS_NAMES.values() for _, st in worst_rows), worst_rows
    s = json.loads((out / "summary.json").read_text())
    assert s["verify"]["n_checked"] >= 1  # the CLI checks 2 % of the samples at dt / 2 by default
    w = s["controllers"]["pd"]["worst"][0]
    assert set(w) >= {"sample", "status", "t_settle_s", "rel_H", "delay_lr_s", "loss_rl"}
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "robustness", path, "--out", str(out), "--rerun", str(w["sample"])],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert (out / f"rerun_{w['sample']}.png").stat().st_size > 0
