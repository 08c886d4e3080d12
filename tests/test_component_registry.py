"""One home per concept: leaf rules, metric metadata, the controller registry, and bad input as a new user meets it."""

import os
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import smojax
from smojax._rules import RULES, rules_of
from smojax.engine import paths
from smojax.engine.metrics import METRICS, Metrics
from smojax.studies import plan
from smojax.studies.files import ConfigError
from smojax.studies.store import open_results

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _groups(p):
    return paths.groups(p)


def test_every_parameter_leaf_declares_a_rule():
    p, _ = smojax.scenario("s1")
    missing = []
    for g, sub in _groups(p).items():
        rules = rules_of(type(sub)) or {}
        missing += [f"{g}.{f}" for f in sub._fields if rules.get(f) not in RULES]
    assert not missing, f"leaves without a rule: {missing}"
    # and the table the file validator uses covers every array leaf of the PyTree
    n_leaves = len(jax.tree_util.tree_leaves(p))
    assert len(paths.leaf_table(p)) == n_leaves


@pytest.mark.parametrize("path, value, needle", [
    ("nac.Kd", -1.0, "nac.Kd must be > 0"),
    ("afc.gamma", -5.0, "afc.gamma must be >= 0"),
    ("pd.Kp", -100.0, "pd.Kp must be >= 0"),
    ("pd.Kd", 0.0, "pd.Kd must be > 0"),
    ("imp.loss", 1.5, "imp.loss is a probability in [0, 1]"),
    ("unc.rel_H", -1.0, "unc.rel_H is relative and must be > -1"),
    ("bands.tv_eps", -1e-3, "bands.tv_eps must be > 0"),
])
def test_file_validation_follows_the_declared_rules(tmp_path, path, value, needle):
    f = tmp_path / "x.toml"
    f.write_text(f'[params]\n"{path}" = {value}\n')
    with pytest.raises(ConfigError) as ei:
        plan.load(str(f))
    assert f"params.{path}: got {value!r}" in str(ei.value) and needle in str(ei.value)


def test_metric_metadata_covers_every_metric_and_reaches_the_results(tmp_path):
    assert tuple(METRICS) == Metrics._fields
    assert METRICS["iae_task_mm_s"].units == "mm s"  # not "s", as guessing from the name gave
    assert set(smojax.DIFFERENTIABLE) <= set(METRICS)
    assert "t_settle_s" not in smojax.DIFFERENTIABLE and "t_out_smooth_s" in smojax.DIFFERENTIABLE
    f = tmp_path / "m.toml"
    f.write_text('[config]\nhorizon = 0.05\n[[axes]]\npath = "task.k5"\nvalues = [10.0, 20.0]\n'
                 '[metrics]\nkeep = ["iae_task_mm_s", "effort_N2m2s"]\n')
    ds = smojax.run_sweep(str(f))
    assert ds["iae_task_mm_s"].attrs == {"units": "mm s", "long_name": METRICS["iae_task_mm_s"].long_name}
    assert ds["effort_N2m2s"].attrs["units"] == "N2 m2 s"
    assert ds.sizes["task.k5"] == 2 and (ds["status"].values == 0).all()


def test_registry_answers_what_the_copies_used_to():
    assert smojax.controllers()[:5] == ("smobc_joint", "smobc_task", "nac", "afc", "pd")
    assert smojax.SimConfig(controller="pd", variant="joint").space == "joint"
    assert smojax.SimConfig(controller="pd").space == "task"
    assert smojax.SimConfig(controller="smobc_joint").space == "joint"
    assert [c for c in smojax.controllers() if smojax.get_controller(c).adds_observer][:2] == ["smobc_joint", "smobc_task"]
    p = smojax.default_params()
    for c in smojax.controllers():
        assert smojax.get_controller(c).key in p.gains.keys()


def test_public_sweep_call_equals_the_cli_results(tmp_path):
    f = tmp_path / "q.toml"
    f.write_text('[config]\nhorizon = 0.1\n[[axes]]\npath = "task.k4c"\nvalues = [0.5, 2.0]\n')
    a = smojax.run_sweep(str(f), str(tmp_path / "a"))
    r = subprocess.run([sys.executable, "-m", "smojax.cli", "sweep", str(f), "--out", str(tmp_path / "b"), "--quiet",
                        "--no-plot"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    b = open_results(str(tmp_path / "b"))
    for k in a.data_vars:
        np.testing.assert_array_equal(a[k].values, b[k].values)


def test_empty_sweep_file_is_refused(tmp_path):
    f = tmp_path / "empty.toml"
    f.write_text("# nothing here\n")
    with pytest.raises(ConfigError, match=r"the file is empty"):
        plan.load(str(f))


def test_a_huge_grid_fails_within_a_second_with_its_size_and_the_limit(tmp_path):
    f = tmp_path / "huge.toml"
    f.write_text("".join(f'[[axes]]\npath = "task.{k}"\nlinspace = [1.0, 2.0, 100000]\n' for k in ("k4c", "k5", "k6")))
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as ei:
        plan.load(str(f))
    assert time.perf_counter() - t0 < 1.0
    msg = str(ei.value)
    assert "10,000,000,000 settings" in msg and "limit of 100,000,000 settings" in msg


def test_a_grid_over_the_limit_names_its_size(tmp_path):
    f = tmp_path / "big.toml"
    f.write_text("[sweep]\nmax_settings = 1000\n" + "".join(
        f'[[axes]]\npath = "task.{k}"\nlinspace = [1.0, 2.0, 40]\n' for k in ("k4c", "k5")))
    with pytest.raises(ConfigError, match=r"axes\[1\].linspace: got 40; 40 values make 1,600 settings with the axes "
                                          r"before it, more than the limit of 1,000 settings"):
        plan.load(str(f))
    # zipped axes add no settings; a third group of 1 fits
    f.write_text("[sweep]\nmax_settings = 1000\n" + "".join(
        f'[[axes]]\npath = "task.{k}"\ngroup = "g"\nlinspace = [1.0, 2.0, 40]\n' for k in ("k4c", "k5")))
    assert plan.load(str(f)).size == 40


@pytest.mark.parametrize("cmd", [["sweep", os.path.join(ROOT, "sweeps", "quickstart.toml")], ["reproduce"]])
def test_out_naming_an_existing_file_is_a_clear_error(tmp_path, cmd):
    target = tmp_path / "a_file"
    target.write_text("x")
    r = subprocess.run([sys.executable, "-m", "smojax.cli"] + cmd + ["--out", str(target)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2
    assert "--out: got" in r.stderr and "existing file, not a directory" in r.stderr
    assert "Traceback" not in r.stderr
