"""Step-size certificates: --verify reruns a stratified sample at dt / refine and says whether the map holds."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from smojax.studies import plan, verify
from smojax.studies.files import ConfigError
from smojax.studies.store import open_results

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

COARSE = """
[sweep]
name = "coarse"
scenario = "s1"
[config]
horizon = 4.0
dt = {dt}
[[axes]]
path = "task.k4c"
name = "k4c"
logspace = [0.3, 5.0, 5]
[[axes]]
path = "task.k5"
name = "k5"
logspace = [3.0, 100.0, 4]
[metrics]
keep = ["t_settle_s", "eps_ss_mm", "tv_tau_Nm"]
[region]
t_max_s = 3.0
err_metric = "eps_ss_mm"
err_max = 0.05
"""


def _cli(*args, cwd=None):
    r = subprocess.run([sys.executable, "-m", "smojax.cli", *args], capture_output=True, text=True, timeout=900, cwd=cwd)
    return r


def test_coarse_step_near_the_stability_limit_asks_to_refine(tmp_path):
    f = tmp_path / "coarse.toml"
    f.write_text(COARSE.format(dt=4e-3))  # the semi-implicit scheme's measured limit is 5 ms
    r = _cli("sweep", str(f), "--out", str(tmp_path / "o"), "--verify", "0.5", "--quiet", "--no-plot")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "o" / "verify.json").read_text())
    assert rep["verdict"] == "refine" and rep["region_flips"] > 0
    assert rep["dt"] == 4e-3 and rep["dt_ref"] == 2e-3 and rep["integrator_ref"] == "semi_implicit"
    assert set(rep["metrics"]) == {"t_settle_s", "eps_ss_mm", "tv_tau_Nm"} and "tv_tau_Nm" not in rep["judged_metrics"]
    assert len(rep["flipped_settings"]) == rep["region_flips"] and rep["n_checked"] >= rep["n_boundary"]
    assert "step-size check refine" in r.stdout
    assert "NOT fine enough" in (tmp_path / "o" / "verify.md").read_text()


@pytest.mark.slow  # a study of a shipped file (the README's verdict); the verdicts' logic stays in the default run
def test_shipped_quickstart_at_its_step_is_fine_enough(tmp_path):
    r = _cli("sweep", os.path.join(ROOT, "sweeps", "quickstart.toml"), "--out", str(tmp_path / "q"), "--verify", "0.1",
             "--quiet", "--no-plot")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "q" / "verify.json").read_text())
    assert rep["verdict"] == "ok", rep
    assert rep["region_flips"] == 0 and rep["n_boundary"] > 0


def test_verify_never_changes_the_main_results_and_its_sample_is_seeded(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text(COARSE.format(dt=2e-3).replace("horizon = 4.0", "horizon = 1.0").replace("t_max_s = 3.0", "t_max_s = 0.8"))
    assert _cli("sweep", str(f), "--out", str(tmp_path / "plain"), "--quiet", "--no-plot").returncode == 0
    r = _cli("sweep", str(f), "--out", str(tmp_path / "v1"), "--verify", "0.3", "--quiet", "--no-plot")
    assert r.returncode == 0, r.stderr
    plain, v1 = open_results(str(tmp_path / "plain")), open_results(str(tmp_path / "v1"))
    for k in plain.data_vars:
        np.testing.assert_array_equal(plain[k].values, v1[k].values)
    assert (tmp_path / "plain" / "results.csv").read_bytes() == (tmp_path / "v1" / "results.csv").read_bytes()
    a = np.load(tmp_path / "v1" / "verify.npz")
    # the CLI's sample is the one its seed (0 by default) draws; another seed draws another share
    # of the rest (the boundary settings stay)
    sw = plan.load(str(f))
    ds = open_results(str(tmp_path / "plain"))
    rows0, edge0 = verify.sample(sw, ds, verify.VerifySpec(0.3, seed=0))
    rows1, edge1 = verify.sample(sw, ds, verify.VerifySpec(0.3, seed=1))
    np.testing.assert_array_equal(rows0, a["rows"])
    assert set(rows0[edge0]) == set(rows1[edge1]) and not np.array_equal(rows0, rows1)


def test_relative_change_handles_infinite_and_missing_values():
    a = np.array([1.0, np.inf, np.inf, np.nan, np.nan, 2.0])
    b = np.array([1.1, np.inf, 3.0, np.nan, 1.0, 0.0])
    np.testing.assert_allclose(verify.rel_change(a, b), [0.1 / 1.1, 0.0, 1.0, 0.0, 1.0, 1.0])


@pytest.mark.parametrize("table, needle", [
    ("fraction = 2.0", "verify.fraction: got 2.0; a fraction in [0, 1]"),
    ("fraction = 0.1\nrefine = 1", "verify.refine: got 1; the dt divisor, an integer >= 2"),
    ("fraction = 0.1\nintegrator = \"rk5\"", "verify.integrator: got 'rk5'"),
    ("fraction = 0.1\nmetrics = [\"t_setle_s\"]", "did you mean 't_settle_s'"),
    ("fractoin = 0.1", "unknown key (did you mean 'fraction'?)"),
    ("fraction = 0.1\nmax_flips = 1.5", "verify.max_flips: got 1.5; a share of the settings in [0, 1)"),
])
def test_bad_verify_tables_are_refused_before_running(tmp_path, table, needle):
    f = tmp_path / "v.toml"
    f.write_text(COARSE.format(dt=2e-3) + f"\n[verify]\n{table}\n")
    sw = plan.load(str(f))
    with pytest.raises(ConfigError) as ei:
        verify.parse_verify(sw.spec.file, sw.spec.extra.get("verify"), 0)
    assert needle in str(ei.value)


def test_cli_verify_refuses_a_bad_fraction(tmp_path):
    r = _cli("sweep", "x.toml", "--out", str(tmp_path), "--verify", "1.5")
    assert r.returncode == 2 and "--verify: got 1.5; a fraction in [0, 1]" in r.stderr
